//! The robot database as `tessera calibrate` and `tessera reconfigure --db` use it: which
//! robots may be commanded, each robot's current calibration in the host's model, and its
//! fitted backlash written to its firmware at commissioning.

use std::path::Path;

use anyhow::{Context, Result, bail};
use tessera_geometry::Layout;
use tessera_host::calibrate::{read_backlash_compensation, write_backlash_compensation};
use tessera_host::fleet::FocalPlane;
use tessera_host::fleet::commission::{CommissionConfig, CommissionReport};
use tessera_store::{Calibration, RobotRecord, Store};

/// The database of the plane being driven, read once at the start of a command.
pub(crate) struct RobotDb {
    /// The open database.
    pub(crate) store: Store,
    /// Every robot, by index.
    pub(crate) records: Vec<RobotRecord>,
    /// Every robot's current calibration, by index.
    pub(crate) current: Vec<Option<Calibration>>,
}

impl RobotDb {
    /// Opens the database at `path` (or the default location) and checks it is `layout`'s.
    pub(crate) fn open(path: Option<&Path>, layout: &Layout) -> Result<Self> {
        let path = match path {
            Some(p) => p.to_path_buf(),
            None => tessera_store::default_path()?,
        };
        let store =
            Store::open(&path).with_context(|| format!("robot database {}", path.display()))?;
        let current = store.current_calibrations(layout).with_context(|| {
            format!(
                "robot database {} (create one for this layout with `tessera db init --layout {}`)",
                path.display(),
                layout.name
            )
        })?;
        let mut records = store.robots()?;
        records.sort_by_key(|r| r.index);
        if records.len() != layout.robots.len() {
            bail!(
                "robot database {} holds {} robots, layout `{}` has {}",
                path.display(),
                records.len(),
                layout.name,
                layout.robots.len()
            );
        }
        Ok(Self {
            store,
            records,
            current,
        })
    }

    /// Per robot: a fixed obstacle (disabled or offline), never commanded.
    pub(crate) fn fixed(&self) -> Vec<bool> {
        self.records
            .iter()
            .map(|r| r.state.is_fixed_obstacle())
            .collect()
    }

    /// The current calibration of robot `r` if it came from a fit (a nominal or imported
    /// table without one says nothing about the robot's play or gear).
    fn fitted(&self, r: usize) -> Option<&Calibration> {
        self.current
            .get(r)
            .and_then(Option::as_ref)
            .filter(|c| c.fit.is_some())
    }

    /// Per robot: the backlash compensation to write (alpha, beta), deg: the fitted play, else
    /// `catalogue`.
    pub(crate) fn compensation(&self, catalogue: [f64; 2]) -> Vec<[f64; 2]> {
        (0..self.records.len())
            .map(|r| {
                self.fitted(r).map_or(catalogue, |c| {
                    [c.value.alpha_backlash_deg, c.value.beta_backlash_deg]
                })
            })
            .collect()
    }

    /// Per robot: the fitted gear scales (alpha, beta), else 1.
    pub(crate) fn gear_scale(&self) -> Vec<[f64; 2]> {
        (0..self.records.len())
            .map(|r| {
                self.fitted(r).map_or([1.0, 1.0], |c| {
                    [c.value.alpha_gear_scale, c.value.beta_gear_scale]
                })
            })
            .collect()
    }

    /// Writes every current calibration's kinematics into `layout` (the host's model);
    /// returns how many robots had one from a fit.
    pub(crate) fn apply(&self, layout: &mut Layout) -> usize {
        let mut fitted = 0;
        for (r, robot) in layout.robots.iter_mut().enumerate() {
            if let Some(c) = self.current.get(r).and_then(Option::as_ref) {
                robot.calibration = c.geometry();
                fitted += usize::from(c.fit.is_some());
            }
        }
        fitted
    }
}

/// Commissioning with each robot's own backlash compensation: written first, over CAN, to
/// every robot that is not a fixed obstacle, then the sequenced datum (which places the joint
/// zero with it: `tessera_host::calibrate::backlash`). Prints what it did. The twin boots its
/// robots without a datum, so every robot it simulates, fixed ones included, is datumed: on
/// hardware a disabled robot keeps the datum it has.
pub(crate) fn commission_with(
    fp: &mut FocalPlane,
    compensation: &[[f64; 2]],
    fixed: &[bool],
) -> CommissionReport {
    let wall = std::time::Instant::now();
    let writes: Vec<(usize, [f64; 2])> = compensation
        .iter()
        .enumerate()
        .filter(|(r, _)| !fixed.get(*r).copied().unwrap_or(false))
        .map(|(r, c)| (r, *c))
        .collect();
    let refused: Vec<(usize, String)> = write_backlash_compensation(fp, &writes)
        .into_iter()
        .filter_map(|(r, x)| x.err().map(|e| (r, e)))
        .collect();
    let mut rep = fp.commission(&CommissionConfig {
        backlash_deg: None,
        ..CommissionConfig::default()
    });
    for (r, e) in refused {
        rep.robots.insert(r, Err(("backlash".into(), e)));
    }
    let (lo, hi) = compensation
        .iter()
        .flatten()
        .fold((f64::MAX, f64::MIN), |(l, h), c| (l.min(*c), h.max(*c)));
    println!(
        "commissioned: each robot's backlash compensation ({lo:.3}-{hi:.3} deg) then the \
         sequenced datum: {} of {} robots ready, {:.1} s of bus time ({:.1} s wall)",
        rep.ok_count(),
        rep.robots.len(),
        rep.end_s,
        wall.elapsed().as_secs_f64()
    );
    let f = rep.failures();
    for (r, stage, why) in f.iter().take(20) {
        println!("  robot {r} at {stage}: {why}");
    }
    if f.len() > 20 {
        println!("  ... {} more", f.len() - 20);
    }
    rep
}

/// Every robot's compensation as its firmware reports it (alpha, beta), deg; a robot that
/// does not answer gets `None`.
pub(crate) fn compensation_in_force(fp: &mut FocalPlane) -> Vec<Option<[f64; 2]>> {
    let n = fp.layout.robots.len();
    let mut read = read_backlash_compensation(fp);
    (0..n)
        .map(|r| read.remove(&r).and_then(Result::ok))
        .collect()
}
