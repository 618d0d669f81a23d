//! The plan file: a [`Plan`] together with what it was made for.
//!
//! A plan is only safe on the focal plane, the calibration and the start poses it was planned
//! for: the same joint angles put a fibre elsewhere under another calibration, and a plan that
//! does not start where the robots stand sweeps paths nobody checked. The file therefore
//! carries its identity, so that `tessera plan verify` and `tessera fleet play` need no flags
//! repeated from the planning run and can refuse a plan made for another plane:
//!
//! ```json
//! {"format": 1,
//!  "identity": {"layout": "module", "robots": 63, "calibration": "fnv1a64:...", "calibration_seed": null},
//!  "start": [{"alpha_deg": ..., "beta_deg": ...}, ...],
//!  "disabled": [4, 17],
//!  "trajectories": [...]}
//! ```
//!
//! A file with only `trajectories` (written before the format had a version) reads as format 0
//! with no identity; commands that need the identity say so.

use serde::{Deserialize, Serialize};
use tessera_geometry::{JointAngles, Layout};

use crate::error::PlanError;
use crate::trajectory::Plan;

/// The plan file format written by this version ([`PlanFile::to_json`]).
pub const PLAN_FORMAT: u32 = 1;

/// What a plan was made for.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct PlanIdentity {
    /// Layout name (`Layout::name`: `module`, `segment`, `must`, `wst`, `sdss-v`, ...).
    pub layout: String,
    /// Robots in the layout.
    pub robots: usize,
    /// Identity of every robot's calibration and bus address ([`calibration_id`]).
    pub calibration: String,
    /// Seed the layout's calibration was perturbed with when planned (`None`: nominal), so a
    /// verifier can rebuild the same model.
    #[serde(default)]
    pub calibration_seed: Option<u64>,
}

impl PlanIdentity {
    /// The identity of `layout` (whose calibration was perturbed with `calibration_seed`).
    pub fn of(layout: &Layout, calibration_seed: Option<u64>) -> Self {
        Self {
            layout: layout.name.clone(),
            robots: layout.robots.len(),
            calibration: calibration_id(layout),
            calibration_seed,
        }
    }

    /// Why a plan of this identity may not run on `layout`, as a sentence; `None` if it may.
    pub fn mismatch(&self, layout: &Layout) -> Option<String> {
        if self.layout != layout.name || self.robots != layout.robots.len() {
            return Some(format!(
                "the plan was made for layout `{}` ({} robots), not for `{}` ({} robots)",
                self.layout,
                self.robots,
                layout.name,
                layout.robots.len()
            ));
        }
        let here = calibration_id(layout);
        if self.calibration != here {
            return Some(format!(
                "the plan was made for calibration {}{}, but this focal plane's model is {here}: \
                 plan again with this calibration",
                self.calibration,
                self.calibration_seed
                    .map_or(String::new(), |s| format!(" (calibration seed {s})"))
            ));
        }
        None
    }
}

/// FNV-1a 64-bit offset basis and prime (Fowler, Noll, Vo; IETF draft-eastlake-fnv, "FNV
/// Constants").
const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
const FNV_PRIME: u64 = 0x0000_0100_0000_01b3;

fn fnv1a(mut h: u64, bytes: &[u8]) -> u64 {
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(FNV_PRIME);
    }
    h
}

/// Identity of a layout's robot models: FNV-1a 64 over the exact bits of every robot's
/// calibration and its bus address, as `fnv1a64:` and 16 hex digits. Two layouts with the same
/// identity put every joint angle at the same focal-plane point.
pub fn calibration_id(layout: &Layout) -> String {
    let mut h = FNV_OFFSET;
    for r in &layout.robots {
        // serde_json writes every f64 exactly (shortest round-trip form), so equal
        // calibrations give equal text.
        let c = serde_json::to_string(&r.calibration).unwrap_or_default();
        h = fnv1a(h, c.as_bytes());
        let n = serde_json::to_string(&r.node).unwrap_or_default();
        h = fnv1a(h, n.as_bytes());
    }
    format!("fnv1a64:{h:016x}")
}

/// A plan with its identity, start poses and disabled robots.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanFile {
    /// File format ([`PLAN_FORMAT`]; 0 = a bare plan without identity).
    #[serde(default)]
    pub format: u32,
    /// What the plan was made for (`None` only in format 0).
    #[serde(default)]
    pub identity: Option<PlanIdentity>,
    /// The poses the plan starts from, per robot (empty in format 0).
    #[serde(default)]
    pub start: Vec<JointAngles>,
    /// Robots held fixed (obstacles), ascending.
    #[serde(default)]
    pub disabled: Vec<usize>,
    /// The plan.
    #[serde(flatten)]
    pub plan: Plan,
}

impl PlanFile {
    /// The file of `plan` made for `layout` (calibration perturbed with `calibration_seed`)
    /// from `start`, with `disabled` robots fixed.
    pub fn new(
        layout: &Layout,
        calibration_seed: Option<u64>,
        start: &[JointAngles],
        disabled: &[bool],
        plan: Plan,
    ) -> Self {
        Self {
            format: PLAN_FORMAT,
            identity: Some(PlanIdentity::of(layout, calibration_seed)),
            start: start.to_vec(),
            disabled: disabled
                .iter()
                .enumerate()
                .filter(|(_, d)| **d)
                .map(|(i, _)| i)
                .collect(),
            plan,
        }
    }

    /// Disabled flags for a layout of `robots` robots.
    pub fn disabled_flags(&self, robots: usize) -> Vec<bool> {
        let mut v = vec![false; robots];
        for &d in &self.disabled {
            if let Some(x) = v.get_mut(d) {
                *x = true;
            }
        }
        v
    }

    /// JSON text.
    pub fn to_json(&self) -> Result<String, PlanError> {
        serde_json::to_string(self).map_err(|e| PlanError::InvalidConfig(format!("plan JSON: {e}")))
    }

    /// A plan file from JSON text, checked for consistency (not against any layout: see
    /// [`PlanIdentity::mismatch`]).
    pub fn from_json(text: &str) -> Result<Self, PlanError> {
        let bad = |m: String| PlanError::InvalidConfig(format!("plan file: {m}"));
        let f: PlanFile = serde_json::from_str(text).map_err(|e| bad(e.to_string()))?;
        if f.format > PLAN_FORMAT {
            return Err(bad(format!(
                "format {} is newer than this program reads ({PLAN_FORMAT})",
                f.format
            )));
        }
        let n = f.plan.trajectories.len();
        if let Some((i, _)) = f
            .plan
            .trajectories
            .iter()
            .enumerate()
            .find(|(i, t)| t.robot != *i)
        {
            return Err(bad(format!("trajectory {i} is not for robot {i}")));
        }
        if f.format >= 1 {
            let id = f
                .identity
                .as_ref()
                .ok_or_else(|| bad(format!("format {} needs an identity", f.format)))?;
            if id.robots != n || f.start.len() != n {
                return Err(bad(format!(
                    "{n} trajectories, {} start poses, identity of {} robots",
                    f.start.len(),
                    id.robots
                )));
            }
        }
        if let Some(d) = f.disabled.iter().find(|d| **d >= n) {
            return Err(bad(format!("disabled robot {d} of {n}")));
        }
        Ok(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tessera_geometry::CalibrationSpread;

    #[test]
    fn identity_tells_layouts_and_calibrations_apart() {
        let module = Layout::preset("module").unwrap();
        let id = PlanIdentity::of(&module, None);
        assert_eq!(id.mismatch(&module), None);
        let segment = Layout::preset("segment").unwrap();
        assert!(id.mismatch(&segment).unwrap().contains("layout `module`"));
        let mut other = module.clone();
        other.perturb_calibration(3, &CalibrationSpread::default());
        assert!(id.mismatch(&other).unwrap().contains("calibration"));
        assert_eq!(PlanIdentity::of(&other, Some(3)).mismatch(&other), None);
    }

    #[test]
    fn file_round_trip_and_legacy() {
        let layout = Layout::preset("module").unwrap();
        let start = vec![JointAngles::new(10.0, 170.0); layout.robots.len()];
        let mut disabled = vec![false; layout.robots.len()];
        disabled[5] = true;
        let f = PlanFile::new(&layout, None, &start, &disabled, Plan::hold(&start));
        let back = PlanFile::from_json(&f.to_json().unwrap()).unwrap();
        assert_eq!(back, f);
        assert_eq!(back.disabled, vec![5]);
        assert_eq!(back.disabled_flags(layout.robots.len()), disabled);
        let legacy = PlanFile::from_json(&Plan::hold(&start).to_json().unwrap()).unwrap();
        assert_eq!(legacy.format, 0);
        assert!(legacy.identity.is_none());
        let newer = f.to_json().unwrap().replace("\"format\":1", "\"format\":9");
        assert!(PlanFile::from_json(&newer).is_err());
        let short = PlanFile {
            start: start[..3].to_vec(),
            ..f
        };
        assert!(PlanFile::from_json(&short.to_json().unwrap()).is_err());
    }
}
