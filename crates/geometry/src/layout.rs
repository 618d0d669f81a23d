//! Focal-plane layouts: where every robot and fiducial is, and how robots map to the bus.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::GeometryError;
use crate::instrument::InstrumentConfig;
use crate::kinematics::{JointAngles, RobotCalibration};
use crate::module::{ROBOTS_PER_MODULE, corner_sites, module_slots};
use crate::node::{MODULES_PER_SEGMENT, NodeAddress};
use crate::point::Point2;
use crate::shapes::{Capsule, Disk};
use crate::tiling::{LatticeSite, Orientation, TilePlacement, placements_within, serpentine_order};

/// One positioner of a layout.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Robot {
    /// Index in [`Layout::robots`]; every other crate refers to robots by this index.
    pub index: usize,
    /// Bus address; `None` for layouts without modules (e.g. the SDSS-V hexagon).
    pub node: Option<NodeAddress>,
    /// Lattice site.
    pub site: LatticeSite,
    /// Calibration used for every position of this robot (nominal unless perturbed or fitted).
    pub calibration: RobotCalibration,
}

/// One fiducial (fixed back-lit fibre) with its keep-out disk.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Fiducial {
    /// Index in [`Layout::fiducials`].
    pub index: usize,
    /// Global module index it belongs to, if any.
    pub module: Option<usize>,
    /// Module corner 0 (A), 1 (B) or 2 (C), if it sits in one.
    pub corner: Option<u8>,
    /// Lattice site.
    pub site: LatticeSite,
    /// Keep-out disk.
    pub keepout: Disk,
}

/// One module of a tiled layout.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ModuleInfo {
    /// Global module index (`segment * 12 + module_in_segment`).
    pub index: usize,
    /// CAN segment.
    pub segment: u16,
    /// Position on the segment's daisy chain, 0-11.
    pub module_in_segment: u8,
    /// Placement on the lattice.
    pub placement: TilePlacement,
    /// Centroid of its 66 sites.
    pub centroid: Point2,
    /// Positions of its corners A, B, C (the fiducials).
    pub corners: [Point2; 3],
}

/// How many modules to tile.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum TilingSpec {
    /// The fewest modules nearest the centre holding at least this many robots.
    MinRobots(usize),
    /// Every module whose centroid lies within this radius of the centre, mm.
    Radius(f64),
}

/// A focal plane: instrument geometry, robots, fiducials and modules.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Layout {
    /// Layout name (`module`, `segment`, `must`, `wst`, `sdss-v`, ...).
    pub name: String,
    /// The instrument's arms, pitch and collision shapes.
    pub instrument: InstrumentConfig,
    /// Robots, index = position.
    pub robots: Vec<Robot>,
    /// Fiducials, index = position.
    pub fiducials: Vec<Fiducial>,
    /// Modules (empty for module-less layouts).
    pub modules: Vec<ModuleInfo>,
}

/// Spread of a random calibration perturbation (one standard deviation each).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CalibrationSpread {
    /// Centre position error per axis, mm.
    pub centre_mm: f64,
    /// Arm length error, mm.
    pub arm_mm: f64,
    /// Alpha zero error, deg.
    pub alpha_zero_deg: f64,
    /// Beta zero error, deg.
    pub beta_zero_deg: f64,
}

impl Default for CalibrationSpread {
    /// ASSUMPTION: 20 um centres, 10 um arms, 0.5 deg zeros (of the order of the paper's
    /// 5-13 um uncalibrated end-effector errors and 50 um datum repeatability).
    fn default() -> Self {
        Self {
            centre_mm: 0.02,
            arm_mm: 0.01,
            alpha_zero_deg: 0.5,
            beta_zero_deg: 0.5,
        }
    }
}

impl Layout {
    /// A named preset: `module`, `segment`, `must`, `wst` (Tessera geometry) or `sdss-v`.
    pub fn preset(name: &str) -> Result<Self, GeometryError> {
        match name {
            "module" => Self::module(InstrumentConfig::tessera()),
            "segment" => Self::segment(InstrumentConfig::tessera()),
            "must" => Self::must(),
            "wst" => Self::wst(),
            "sdss-v" | "sdss" | "sdssv" => Self::sdss_v(),
            other => Err(GeometryError::InvalidTiling(format!(
                "unknown layout '{other}': use module, segment, must, wst or sdss-v"
            ))),
        }
    }

    /// One 63-robot module, centred on its centroid.
    pub fn module(instrument: InstrumentConfig) -> Result<Self, GeometryError> {
        let t = TilePlacement::new(0, 0, Orientation::Up);
        let shift = t.centroid(instrument.pitch_mm) * -1.0;
        Self::from_tiles("module", instrument, vec![t], shift)
    }

    /// One full CAN segment: the 12 modules (756 robots) nearest the centre.
    pub fn segment(instrument: InstrumentConfig) -> Result<Self, GeometryError> {
        let mut l = Self::tiled(
            instrument,
            TilingSpec::MinRobots(MODULES_PER_SEGMENT * ROBOTS_PER_MODULE),
        )?;
        l.name = "segment".into();
        Ok(l)
    }

    /// MUST: the 318 modules nearest the centre, 20,034 robots (paper: > 20,000 positioners,
    /// ~318 modules).
    pub fn must() -> Result<Self, GeometryError> {
        let mut l = Self::tiled(InstrumentConfig::tessera(), TilingSpec::MinRobots(20_000))?;
        l.name = "must".into();
        Ok(l)
    }

    /// WST: the 508 modules nearest the centre, 32,004 robots (the requirement: ~32,000; the paper's
    /// "~476 modules" would hold 29,988).
    pub fn wst() -> Result<Self, GeometryError> {
        let mut l = Self::tiled(InstrumentConfig::tessera(), TilingSpec::MinRobots(32_000))?;
        l.name = "wst".into();
        Ok(l)
    }

    /// SDSS-V-like hexagon: 14 sites per side, 547 robots, no fiducials, on a 22.4 mm lattice.
    pub fn sdss_v() -> Result<Self, GeometryError> {
        Self::hexagon("sdss-v", InstrumentConfig::sdss_v(), 14)
    }

    /// Modules tiling a circular focal plane centred on the origin.
    pub fn tiled(instrument: InstrumentConfig, spec: TilingSpec) -> Result<Self, GeometryError> {
        instrument.validate()?;
        let p = instrument.pitch_mm;
        let module_area = 66.0 * p * p * 3f64.sqrt() / 2.0;
        let tiles = match spec {
            TilingSpec::MinRobots(n) => {
                if n == 0 || n > 10_000_000 {
                    return Err(GeometryError::InvalidTiling(format!(
                        "robot count {n} must be 1..=10,000,000"
                    )));
                }
                let k = n.div_ceil(ROBOTS_PER_MODULE);
                let r = (k as f64 * module_area / core::f64::consts::PI).sqrt() * 1.2 + 20.0 * p;
                let mut all = placements_within(r, p);
                all.truncate(k);
                all
            }
            TilingSpec::Radius(r) => {
                if !(r.is_finite() && r > 0.0 && r < 1.0e5) {
                    return Err(GeometryError::InvalidTiling(format!(
                        "radius {r} mm must be in (0, 1e5)"
                    )));
                }
                placements_within(r, p)
            }
        };
        if tiles.is_empty() {
            return Err(GeometryError::InvalidTiling("no module fits".into()));
        }
        Self::from_tiles("tiled", instrument, tiles, Point2::ORIGIN)
    }

    fn from_tiles(
        name: &str,
        instrument: InstrumentConfig,
        mut tiles: Vec<TilePlacement>,
        shift: Point2,
    ) -> Result<Self, GeometryError> {
        instrument.validate()?;
        let p = instrument.pitch_mm;
        serpentine_order(&mut tiles, p);
        let slots = module_slots();
        let mut robots = Vec::with_capacity(tiles.len() * ROBOTS_PER_MODULE);
        let mut fiducials = Vec::with_capacity(tiles.len() * 3);
        let mut modules = Vec::with_capacity(tiles.len());
        for (m, t) in tiles.iter().enumerate() {
            let segment = (m / MODULES_PER_SEGMENT) as u16;
            let mis = (m % MODULES_PER_SEGMENT) as u8;
            for s in &slots {
                let site = t.site(s.site);
                robots.push(Robot {
                    index: robots.len(),
                    node: Some(NodeAddress {
                        segment,
                        module_in_segment: mis,
                        board: s.board,
                        positioner: s.positioner,
                    }),
                    site,
                    calibration: RobotCalibration::nominal(
                        site.position(p) + shift,
                        instrument.alpha_arm_mm,
                        instrument.beta_arm_mm,
                    ),
                });
            }
            let mut corners = [Point2::ORIGIN; 3];
            for (k, c) in corner_sites().into_iter().enumerate() {
                let site = t.site(c);
                corners[k] = site.position(p) + shift;
                fiducials.push(Fiducial {
                    index: fiducials.len(),
                    module: Some(m),
                    corner: Some(k as u8),
                    site,
                    keepout: Disk {
                        centre: corners[k],
                        radius_mm: instrument.fiducial_keepout_radius_mm,
                    },
                });
            }
            modules.push(ModuleInfo {
                index: m,
                segment,
                module_in_segment: mis,
                placement: *t,
                centroid: t.centroid(p) + shift,
                corners,
            });
        }
        Ok(Self {
            name: name.into(),
            instrument,
            robots,
            fiducials,
            modules,
        })
    }

    /// A hexagon of lattice sites with `side` sites per side (3 side (side - 1) + 1 robots),
    /// centred on the origin, with no modules and no fiducials.
    pub fn hexagon(
        name: &str,
        instrument: InstrumentConfig,
        side: u32,
    ) -> Result<Self, GeometryError> {
        instrument.validate()?;
        if side == 0 || side > 1000 {
            return Err(GeometryError::InvalidTiling(format!(
                "hexagon side {side} must be 1..=1000"
            )));
        }
        let n = side as i32 - 1;
        let mut robots = Vec::new();
        for r in -n..=n {
            for q in -n..=n {
                if (q + r).abs() <= n {
                    let site = LatticeSite { q, r };
                    robots.push(Robot {
                        index: robots.len(),
                        node: None,
                        site,
                        calibration: RobotCalibration::nominal(
                            site.position(instrument.pitch_mm),
                            instrument.alpha_arm_mm,
                            instrument.beta_arm_mm,
                        ),
                    });
                }
            }
        }
        Ok(Self {
            name: name.into(),
            instrument,
            robots,
            fiducials: Vec::new(),
            modules: Vec::new(),
        })
    }

    /// Number of CAN segments.
    pub fn segment_count(&self) -> usize {
        self.modules
            .iter()
            .map(|m| m.segment as usize + 1)
            .max()
            .unwrap_or(0)
    }

    /// Number of boards (3 per module).
    pub fn board_count(&self) -> usize {
        self.modules.len() * 3
    }

    /// Largest distance of any robot's patrol disk edge from the origin, mm.
    pub fn outer_radius_mm(&self) -> f64 {
        self.robots
            .iter()
            .map(|r| {
                r.calibration.centre_mm.norm()
                    + r.calibration.alpha_arm_mm
                    + r.calibration.beta_arm_mm
            })
            .fold(0.0, f64::max)
    }

    /// Robot by index, or a typed error.
    pub fn robot(&self, index: usize) -> Result<&Robot, GeometryError> {
        self.robots
            .get(index)
            .ok_or(GeometryError::UnknownRobot(index, self.robots.len()))
    }

    /// Robot at a bus address.
    pub fn robot_at(&self, node: NodeAddress) -> Option<&Robot> {
        // Modules are filled in order, 63 robots each, board-major.
        let i = node.module_index() * ROBOTS_PER_MODULE
            + node.board as usize * 21
            + node.positioner as usize;
        self.robots.get(i).filter(|r| r.node == Some(node))
    }

    /// Beta-arm capsule of robot `index` at joint angles `j` (with its calibration).
    pub fn beta_capsule(&self, index: usize, j: JointAngles) -> Result<Capsule, GeometryError> {
        Ok(self
            .instrument
            .beta_capsule(&self.robot(index)?.calibration, j))
    }

    /// Fibre position of robot `index` at joint angles `j`.
    pub fn fibre_position(&self, index: usize, j: JointAngles) -> Result<Point2, GeometryError> {
        Ok(self.robot(index)?.calibration.forward(j))
    }

    /// Replace every calibration with a random perturbation of the nominal one (seeded), to
    /// exercise calibration-aware code. Gaussian errors with the given spread.
    pub fn perturb_calibration(&mut self, seed: u64, spread: &CalibrationSpread) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut gauss = move || {
            // Box-Muller; u1 in (0, 1] avoids ln(0).
            let u1: f64 = 1.0 - rng.random::<f64>();
            let u2: f64 = rng.random::<f64>();
            (-2.0 * u1.ln()).sqrt() * (2.0 * core::f64::consts::PI * u2).cos()
        };
        let p = self.instrument.pitch_mm;
        for r in &mut self.robots {
            let c = &mut r.calibration;
            let nominal = r.site.position(p);
            let shift = c.centre_mm - nominal;
            c.centre_mm = nominal
                + shift
                + Point2::new(spread.centre_mm * gauss(), spread.centre_mm * gauss());
            c.alpha_arm_mm = self.instrument.alpha_arm_mm + spread.arm_mm * gauss();
            c.beta_arm_mm = self.instrument.beta_arm_mm + spread.arm_mm * gauss();
            c.alpha_zero_deg = spread.alpha_zero_deg * gauss();
            c.beta_zero_deg = spread.beta_zero_deg * gauss();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn module_has_63_robots_and_3_fiducials() {
        let l = Layout::module(InstrumentConfig::tessera()).unwrap();
        assert_eq!(l.robots.len(), 63);
        assert_eq!(l.fiducials.len(), 3);
        assert_eq!(l.board_count(), 3);
        let c: Point2 = l
            .robots
            .iter()
            .fold(Point2::ORIGIN, |a, r| a + r.calibration.centre_mm);
        // Centroid of the 63 robots coincides with the module centroid (3-fold symmetry).
        assert!((c * (1.0 / 63.0)).norm() < 1e-9);
    }

    #[test]
    fn must_and_wst_counts() {
        let must = Layout::must().unwrap();
        assert_eq!(must.modules.len(), 318);
        assert_eq!(must.robots.len(), 20_034);
        assert_eq!(must.segment_count(), 27);
        let wst = Layout::wst().unwrap();
        assert_eq!(wst.modules.len(), 508);
        assert_eq!(wst.robots.len(), 32_004);
        assert!(wst.modules.iter().all(|m| m.module_in_segment < 12));
    }

    #[test]
    fn node_addresses_round_trip() {
        let l = Layout::segment(InstrumentConfig::tessera()).unwrap();
        assert_eq!(l.robots.len(), 756);
        for r in &l.robots {
            let n = r.node.unwrap();
            assert_eq!(l.robot_at(n).unwrap().index, r.index);
            assert_eq!(n.index_in_segment() as usize, r.index);
        }
    }

    #[test]
    fn sdss_hexagon() {
        let l = Layout::sdss_v().unwrap();
        assert_eq!(l.robots.len(), 547);
        assert!(l.robots.iter().all(|r| r.node.is_none()));
        assert!(Layout::preset("nope").is_err());
    }
}
