//! The digital twin as the host's simulated focal plane (the default everywhere).
//!
//! [`TwinFocalPlane`] builds a `tessera_twin::FocalPlane` whose robots carry the *true*
//! calibration (the layout's nominal one perturbed by [`TwinConfig::calibration`]) and, in the
//! adversarial [`World`], each their own motor, gear and stops (drawn by
//! `tessera_twin::manufacturing`), while the host keeps the nominal layout and the firmware
//! its nominal factory configuration; it boots every board (bootloader, then the application)
//! and hands out one [`TwinTransport`] per segment. Every MCU runs the unmodified firmware on
//! the twin's motor, gear, sensing and bus physics, in virtual time.
//!
//! # First light
//!
//! The MCUs boot without node ids (their UIDs are the STM32's wafer, lot and die coordinates,
//! which say nothing about where a board is mounted), so before anything else the host runs
//! the UID discovery of [`crate::fleet::discovery`] on every segment and gives each node its id
//! from the board-test record ([`TwinFocalPlane::board_test_record`]: the commissioning map a
//! factory writes), exactly as at the telescope: [`TwinFocalPlane::first_light`].
//! [`TwinConfig::preassigned_ids`] skips it (ids written into the firmware as a finished
//! discovery leaves them) when a test or an experiment is not about discovery.
//!
//! # The truth firewall
//!
//! What the host may use is the catalogue ([`TwinFocalPlane::nominal_backlash_deg`] is the gear
//! preset's play, not any robot's), the board-test record, CAN frames and camera pixels. The
//! truth (true joints, fibres, parts, calibrations) is reachable only through
//! [`tessera_twin::Oracle`] ([`TwinFocalPlane::with_oracle`]), for reports, plots, the camera
//! renderer and tests; `tests/truth_firewall.rs` fails if a control-path module names it.
//!
//! The robots boot as delivered: no datum, alpha anywhere, beta folded at 170 deg (the twin's
//! starting pose). [`crate::fleet::FocalPlane::commission`] then writes the backlash
//! compensation and runs the sequenced datum, after which the fleet commands and the
//! reconfiguration loop work as on hardware.

use std::collections::{BTreeSet, HashMap};
use std::time::Duration;

use tessera_geometry::{CalibrationSpread, Layout};
use tessera_protocol::NodeId;
use tessera_twin::{BoardConfig, Oracle, Tolerance, World};

use crate::engine::{CommandError, EngineConfig};
use crate::fleet::FocalPlane;
use crate::fleet::discovery::{DiscoveryReport, discover_segment};
use crate::transport::Transport;
use crate::transport::twin::{SharedTwin, TwinTransport, lock};

/// Error sources and options of a twin focal plane. Defaults: PARAMETERS.md where it has a
/// figure, else the twin's own presets (their sources are in `tessera_twin::params`).
#[derive(Debug, Clone, PartialEq)]
pub struct TwinConfig {
    /// True calibration minus the host's nominal model. Default:
    /// `CalibrationSpread::default()` (20 um centres, 10 um arms, 0.5 deg zeros, 1 sigma).
    pub calibration: CalibrationSpread,
    /// Largest error of each rotor's alpha_hs0 before its datum, electrical degrees (paper:
    /// +/- 40 deg).
    pub hs0_uncertainty_elec_deg: f64,
    /// True gear backlash at the joint of both axes of every robot, deg; `None` keeps the
    /// world's: the preset's (ASSUMPTION of `tessera_twin::params`: 1 deg) in the ideal
    /// world, each robot's own draw in the adversarial one. The host is not told either.
    pub backlash_deg: Option<f64>,
    /// Ideal (every robot the nominal part) or adversarial (each robot its own part).
    /// Default: ideal, so the library's tests keep their world; `tessera` defaults to
    /// adversarial.
    pub world: World,
    /// Seed of the calibration truth, the rotor offsets, the sensing noise and the start
    /// poses.
    pub seed: u64,
    /// Board physics (motor preset, sensing, supply); `None` = `BoardConfig::default()`. Its
    /// `spread`, when not none, replaces the world's; its `preassign_ids` is replaced by
    /// [`Self::preassigned_ids`].
    pub board: Option<BoardConfig>,
    /// Boot the nodes with their ids already in the firmware, skipping first-light discovery
    /// (default off: the nodes boot unassigned and [`TwinFocalPlane::focal_plane`] discovers
    /// them).
    pub preassigned_ids: bool,
}

impl Default for TwinConfig {
    fn default() -> Self {
        Self {
            calibration: CalibrationSpread::default(),
            hs0_uncertainty_elec_deg: 40.0,
            backlash_deg: None,
            world: World::Ideal,
            seed: 1,
            board: None,
            preassigned_ids: false,
        }
    }
}

/// Why a twin could not be built.
#[derive(Debug, thiserror::Error)]
pub enum TwinPlaneError {
    /// The twin refused the layout or a parameter.
    #[error("digital twin: {0}")]
    Twin(#[from] tessera_twin::TwinError),
    /// A configuration value is unusable.
    #[error("digital twin option {name} = {value}: {why}")]
    Option {
        /// Option name.
        name: &'static str,
        /// The value given.
        value: f64,
        /// The rule it breaks.
        why: &'static str,
    },
}

/// Probe timeout of first-light discovery, counted from the request's queueing: the probe
/// (~110 bits at 1 Mbit/s), the answering nodes' receive handler (840 instructions, 6.6 us at
/// 170 MHz, after at most one 9.5 us tick) and the merged empty answer (~65 bits) take ~0.19
/// ms; 0.5 ms leaves room for one retransmission of each. A silent probe costs the whole
/// timeout, and half the probes of a search are silent, so the timeout sets the discovery
/// time (`tessera fleet discover` waits 2 ms: twice as long on the twin, whose transport hands
/// frames over every 0.5 ms; BENCHMARKS.md "Bus and boards"). An answer lost all the same only
/// costs a repeated pass ([`TwinFocalPlane::first_light`]).
pub const FIRST_LIGHT_PROBE_TIMEOUT: Duration = Duration::from_micros(500);

/// Discovery passes per segment at first light beyond one per node of the board-test record
/// (a pass ends early when a node's answer is lost; the next searches the nodes still
/// unassigned).
pub const FIRST_LIGHT_PASSES: usize = 4;

/// What first light found on every segment.
#[derive(Debug, Clone, Default)]
pub struct FirstLight {
    /// Discovery of each segment, in segment order.
    pub segments: Vec<DiscoveryReport>,
}

impl FirstLight {
    /// Nodes assigned on all segments.
    pub fn assigned(&self) -> usize {
        self.segments.iter().map(|s| s.assigned.len()).sum()
    }

    /// Probes sent on all segments.
    pub fn probes(&self) -> u64 {
        self.segments.iter().map(|s| s.probes).sum()
    }

    /// Bus time of the slowest segment, s (the segments run in parallel).
    pub fn elapsed_s(&self) -> f64 {
        self.segments
            .iter()
            .map(|s| s.elapsed_s)
            .fold(0.0, f64::max)
    }

    /// Problems met, with their segment.
    pub fn problems(&self) -> Vec<String> {
        self.segments
            .iter()
            .enumerate()
            .flat_map(|(i, s)| s.problems.iter().map(move |p| format!("segment {i}: {p}")))
            .collect()
    }
}

/// A booted twin focal plane.
pub struct TwinFocalPlane {
    /// The twin, shared by the segment transports and the camera.
    pub plane: SharedTwin,
    /// Catalogue backlash of the (alpha, beta) gear preset, deg: what a host knows from the
    /// datasheet (the default compensation), not any robot's play.
    pub nominal_backlash_deg: [f64; 2],
    /// The world the twin was built in.
    pub world: World,
    /// The nodes booted with their ids (no first-light discovery).
    pub preassigned_ids: bool,
}

impl TwinFocalPlane {
    /// Builds and boots a twin of `layout` (which must have bus addresses).
    pub fn new(layout: &Layout, cfg: &TwinConfig) -> Result<Self, TwinPlaneError> {
        if !(cfg.hs0_uncertainty_elec_deg.is_finite() && cfg.hs0_uncertainty_elec_deg >= 0.0) {
            return Err(TwinPlaneError::Option {
                name: "hs0_uncertainty_elec_deg",
                value: cfg.hs0_uncertainty_elec_deg,
                why: "must be finite and >= 0",
            });
        }
        let mut board = cfg.board.clone().unwrap_or_default();
        board.hs0_uncertainty_deg = cfg.hs0_uncertainty_elec_deg;
        board.preassign_ids = cfg.preassigned_ids;
        if board.spread.is_none() {
            board.spread = cfg.world.axis_spread();
        }
        let nominal_backlash_deg = [
            board.axes[0].gear.backlash_deg,
            board.axes[1].gear.backlash_deg,
        ];
        if let Some(b) = cfg.backlash_deg {
            if !(b.is_finite() && (0.0..=10.0).contains(&b)) {
                return Err(TwinPlaneError::Option {
                    name: "backlash_deg",
                    value: b,
                    why: "must be within 0..=10 deg",
                });
            }
            for a in &mut board.axes {
                a.gear.backlash_deg = b;
            }
            board.spread.backlash_deg = Tolerance::Exact;
        }
        let mut truth = layout.clone();
        truth.perturb_calibration(cfg.seed ^ 0xCA11_B8A7, &cfg.calibration);
        let mut plane = tessera_twin::FocalPlane::new(truth.clone(), &board, cfg.seed)?;
        plane.boot()?;
        Ok(Self {
            plane: std::sync::Arc::new(std::sync::Mutex::new(plane)),
            nominal_backlash_deg,
            world: cfg.world,
            preassigned_ids: cfg.preassigned_ids,
        })
    }

    /// One transport per segment.
    pub fn transports(&self) -> Vec<TwinTransport> {
        TwinTransport::all(&self.plane)
    }

    /// The host's focal plane on this twin: `layout` is the host's (nominal) model. Nodes that
    /// booted without ids are discovered and assigned first ([`Self::first_light`]); a
    /// discovery problem leaves those robots unanswering (call `first_light` on a plane from
    /// [`Self::unassigned_focal_plane`] for its report).
    pub fn focal_plane(&self, layout: Layout, config: EngineConfig) -> FocalPlane {
        let mut fp = self.unassigned_focal_plane(layout, config);
        if !self.preassigned_ids {
            // Errors and problems show as robots that do not answer.
            let _ = self.first_light(&mut fp);
        }
        fp
    }

    /// The host's focal plane on this twin, without running first light.
    pub fn unassigned_focal_plane(&self, layout: Layout, config: EngineConfig) -> FocalPlane {
        let t: Vec<Box<dyn Transport>> = self
            .transports()
            .into_iter()
            .map(|t| Box::new(t) as Box<dyn Transport>)
            .collect();
        FocalPlane::new(layout, t, config)
    }

    /// The board-test record of every segment: UID -> node id (the commissioning map a factory
    /// writes when it tests the boards; `tessera_twin::FocalPlane::board_test_record`).
    pub fn board_test_record(&self) -> Vec<HashMap<[u8; 12], NodeId>> {
        lock(&self.plane)
            .board_test_record()
            .into_iter()
            .map(|s| s.into_iter().collect())
            .collect()
    }

    /// First light: UID discovery and node-id assignment on every segment at once, the ids
    /// from the board-test record, over the segments' CAN buses (transports of `fp`). A
    /// search that lost a node (an answer the host interface missed makes a bit look like 1,
    /// and the word's confirmation then fails) ends its pass early: the segment searches again
    /// for the nodes still unassigned, until every node of the record is assigned or two
    /// passes in a row find none (at most one pass per node of the record plus
    /// [`FIRST_LIGHT_PASSES`]). A node whose confirmation was lost has its id all the same.
    pub fn first_light(&self, fp: &mut FocalPlane) -> Result<FirstLight, CommandError> {
        let maps = self.board_test_record();
        let reports = fp.fleet.each(|e| {
            let map = maps
                .get(usize::from(e.segment))
                .cloned()
                .unwrap_or_default();
            let mut all = DiscoveryReport::default();
            let mut taken = BTreeSet::new();
            let mut empty = 0;
            for _ in 0..map.len() + FIRST_LIGHT_PASSES {
                let r = discover_segment(e, &map, &taken, FIRST_LIGHT_PROBE_TIMEOUT)?;
                taken.extend(r.assigned.iter().map(|d| d.node));
                empty = if r.assigned.is_empty() { empty + 1 } else { 0 };
                all.assigned.extend(r.assigned);
                all.probes += r.probes;
                all.elapsed_s += r.elapsed_s;
                all.problems.extend(r.problems);
                // One silent pass may be a lost answer to its first probe; two are the end.
                if empty >= 2 || all.assigned.len() >= map.len() {
                    break;
                }
            }
            Ok::<DiscoveryReport, CommandError>(all)
        });
        let segments = reports.into_iter().collect::<Result<Vec<_>, _>>()?;
        Ok(FirstLight { segments })
    }

    /// Runs `f` on the twin's ground truth: reports, plots and tests only.
    pub fn with_oracle<R>(&self, f: impl FnOnce(&Oracle<'_>) -> R) -> R {
        let p = lock(&self.plane);
        f(&p.oracle())
    }

    /// Virtual time of the twin, s.
    pub fn now_s(&self) -> f64 {
        lock(&self.plane).now_ns() as f64 * 1e-9
    }
}

impl TwinFocalPlane {
    /// Declares every robot's true joint angles to its firmware (`SetPosition`): the robots
    /// count as datumed without sweeping to their stops. For tests and experiments that are
    /// not about the datum. The joint frame is then off where a datum would find it: by each
    /// rotor's alpha_hs0 error (within [`TwinConfig::hs0_uncertainty_elec_deg`], < 0.12 deg
    /// at the joint) and, with backlash compensation set, by half the gear's play (the twin
    /// starts with the gear centred in its play; once a move has taken it up the joint sits on
    /// a flank, half the play from where the firmware's frame puts it: 0.5 deg for the 1 deg
    /// presets). Fine for moves, not for accuracy figures near singular poses (a 30 um
    /// correction of a nearly folded arm lands up to 3 um off). Commissioning proper is
    /// [`crate::fleet::FocalPlane::commission`].
    pub fn declare_true_positions(
        &self,
        fp: &mut FocalPlane,
    ) -> crate::fleet::PerRobot<crate::engine::Answer> {
        let joints = self.with_oracle(|o| o.joints_deg());
        let reqs: Vec<(usize, tessera_protocol::Request)> = joints
            .iter()
            .enumerate()
            .map(|(r, j)| {
                (
                    r,
                    tessera_protocol::Request::SetPosition {
                        alpha: tessera_protocol::JointAngle::from_deg(j[0]),
                        beta: tessera_protocol::JointAngle::from_deg(j[1]),
                    },
                )
            })
            .collect();
        fp.unicast(&reqs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn module() -> Layout {
        Layout::preset("module").unwrap()
    }

    #[test]
    fn the_host_gets_the_catalogue_backlash_never_a_robots_own() {
        let cfg = TwinConfig {
            world: World::Adversarial,
            ..TwinConfig::default()
        };
        let tw = TwinFocalPlane::new(&module(), &cfg).unwrap();
        assert_eq!(tw.nominal_backlash_deg, [1.0, 1.0]);
        let truth = tw.with_oracle(|o| o.backlash_deg());
        assert_eq!(truth.len(), 63);
        assert!(truth.iter().flatten().all(|b| (0.3..=1.5).contains(b)));
        assert!(truth.iter().flatten().any(|b| (b - 1.0).abs() > 0.2));
        // A true play set for every robot stays the twin's: the host still gets the catalogue.
        let cfg = TwinConfig {
            backlash_deg: Some(1.5),
            ..cfg
        };
        let tw = TwinFocalPlane::new(&module(), &cfg).unwrap();
        assert_eq!(tw.nominal_backlash_deg, [1.0, 1.0]);
        assert!(
            tw.with_oracle(|o| o.backlash_deg())
                .iter()
                .flatten()
                .all(|b| *b == 1.5)
        );
    }

    #[test]
    fn the_ideal_world_is_the_nominal_part() {
        let tw = TwinFocalPlane::new(&module(), &TwinConfig::default()).unwrap();
        assert_eq!(tw.world, World::Ideal);
        assert!(
            tw.with_oracle(|o| o.backlash_deg())
                .iter()
                .flatten()
                .all(|b| *b == 1.0)
        );
    }
}
