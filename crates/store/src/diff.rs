//! Comparing two calibration versions: what changed, by how much, and whether the change is
//! larger than the fits' uncertainties say it could be by chance.

use serde::Serialize;

use crate::calibration::{PARAM_COUNT, PARAMS};
use crate::error::Result;
use crate::open::Store;
use crate::versions::{StoredCalibration, VersionId};

/// One parameter of one robot that differs between the two versions.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ParamChange {
    /// Parameter name ([`PARAMS`]).
    pub param: &'static str,
    /// Value in the first version.
    pub before: f64,
    /// Value in the second version.
    pub after: f64,
    /// `after - before`.
    pub delta: f64,
    /// `|delta|` over the combined 1-sigma uncertainty `sqrt(sa^2 + sb^2)`; `None` when
    /// neither version has an uncertainty for it (nominal, imported without sigmas).
    pub significance: Option<f64>,
}

/// One robot's changes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RobotDiff {
    /// Robot index.
    pub robot: usize,
    /// Version its calibration came from in the first and the second version's state.
    pub from: (VersionId, VersionId),
    /// Parameters that differ.
    pub changes: Vec<ParamChange>,
}

/// Per-parameter summary over every robot present in both versions.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ParamSummary {
    /// Parameter name.
    pub param: &'static str,
    /// Robots whose value differs.
    pub changed: usize,
    /// RMS of the change over the robots present in both, in the parameter's unit.
    pub rms_delta: f64,
    /// Largest `|delta|`.
    pub max_abs_delta: f64,
    /// Robot with the largest change (`None`: none changed).
    pub max_robot: Option<usize>,
}

/// The difference between the calibrations in effect at two versions.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VersionDiff {
    /// The first version.
    pub a: VersionId,
    /// The second version.
    pub b: VersionId,
    /// Robots with a calibration in both states.
    pub compared: usize,
    /// Robots with a calibration at `a` only.
    pub only_in_a: Vec<usize>,
    /// Robots with a calibration at `b` only.
    pub only_in_b: Vec<usize>,
    /// Robots with at least one changed parameter, by index.
    pub robots: Vec<RobotDiff>,
    /// One line per parameter, in [`PARAMS`] order.
    pub summary: Vec<ParamSummary>,
}

impl Store {
    /// Compares the calibration every robot had when `a` was the newest version with the one
    /// it had at `b` ([`Store::calibrations_at`]): a robot a version does not cover keeps its
    /// earlier calibration, so the diff of a one-robot refinement shows that robot alone.
    pub fn diff_versions(&self, a: VersionId, b: VersionId) -> Result<VersionDiff> {
        Ok(diff_states(
            a,
            b,
            &self.calibrations_at(a)?,
            &self.calibrations_at(b)?,
        ))
    }
}

/// The diff of two sets of calibrations, each sorted by robot.
pub fn diff_states(
    a: VersionId,
    b: VersionId,
    before: &[StoredCalibration],
    after: &[StoredCalibration],
) -> VersionDiff {
    let mut out = VersionDiff {
        a,
        b,
        compared: 0,
        only_in_a: Vec::new(),
        only_in_b: Vec::new(),
        robots: Vec::new(),
        summary: Vec::new(),
    };
    let mut sum_sq = [0.0_f64; PARAM_COUNT];
    let mut changed = [0_usize; PARAM_COUNT];
    let mut max = [(0.0_f64, None::<usize>); PARAM_COUNT];
    let (mut i, mut j) = (0, 0);
    while i < before.len() || j < after.len() {
        let (x, y) = (before.get(i), after.get(j));
        match (x, y) {
            (Some(x), Some(y)) if x.robot == y.robot => {
                out.compared += 1;
                let changes = param_changes(x, y);
                for c in &changes {
                    let k = PARAMS.iter().position(|p| p.name == c.param).unwrap_or(0);
                    sum_sq[k] += c.delta * c.delta;
                    changed[k] += 1;
                    if c.delta.abs() > max[k].0 {
                        max[k] = (c.delta.abs(), Some(x.robot));
                    }
                }
                if !changes.is_empty() {
                    out.robots.push(RobotDiff {
                        robot: x.robot,
                        from: (x.version, y.version),
                        changes,
                    });
                }
                i += 1;
                j += 1;
            }
            (Some(x), Some(y)) if x.robot < y.robot => {
                out.only_in_a.push(x.robot);
                i += 1;
            }
            (Some(x), None) => {
                out.only_in_a.push(x.robot);
                i += 1;
            }
            (_, Some(y)) => {
                out.only_in_b.push(y.robot);
                j += 1;
            }
            (None, None) => break,
        }
    }
    let n = out.compared.max(1) as f64;
    out.summary = PARAMS
        .iter()
        .enumerate()
        .map(|(k, p)| ParamSummary {
            param: p.name,
            changed: changed[k],
            rms_delta: (sum_sq[k] / n).sqrt(),
            max_abs_delta: max[k].0,
            max_robot: max[k].1,
        })
        .collect();
    out
}

fn param_changes(x: &StoredCalibration, y: &StoredCalibration) -> Vec<ParamChange> {
    let (vx, vy) = (
        x.calibration.value.to_array(),
        y.calibration.value.to_array(),
    );
    let (sx, sy) = (
        x.calibration.sigma.to_array(),
        y.calibration.sigma.to_array(),
    );
    let mut out = Vec::new();
    for k in 0..PARAM_COUNT {
        // Exact comparison on purpose: both values were read from the same REAL columns, and
        // an unchanged parameter is copied bit for bit.
        if vx[k] == vy[k] {
            continue;
        }
        let delta = vy[k] - vx[k];
        let var = sx[k].map_or(0.0, |s| s * s) + sy[k].map_or(0.0, |s| s * s);
        let significance = (sx[k].is_some() || sy[k].is_some()).then(|| {
            if var > 0.0 {
                delta.abs() / var.sqrt()
            } else {
                f64::INFINITY
            }
        });
        out.push(ParamChange {
            param: PARAMS[k].name,
            before: vx[k],
            after: vy[k],
            delta,
            significance,
        });
    }
    out
}
