//! Planner configuration, request and outcome types.

use serde::{Deserialize, Serialize};
use tessera_geometry::JointAngles;

use crate::error::PlanError;
use crate::limits::{MotionLimits, WireGrid};
use crate::trajectory::Plan;

/// What to plan: where every robot is and where it should go.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanRequest {
    /// Current joint angles of every robot (layout order).
    pub current: Vec<JointAngles>,
    /// Target joint angles, `None` for robots without a target (they park folded).
    pub targets: Vec<Option<JointAngles>>,
    /// Robots that cannot move: fixed obstacles at their current pose.
    pub disabled: Vec<bool>,
}

/// Where robots wait between the two phases.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum FoldPolicy {
    /// `PerRobot` if folded robots cannot touch whatever their alpha, else `Common` at 180 deg.
    Auto,
    /// All folded robots point their alpha arm the same focal-plane direction (deg), as SDSS-V's
    /// folded lattice: needed when folded arms reach into neighbouring cells.
    Common {
        /// Focal-plane direction of every folded alpha arm, deg.
        alpha_direction_deg: f64,
    },
    /// Each robot folds at the alpha half-way between its current and target alpha, halving
    /// each phase's alpha travel. Only safe when folded robots stay within their own cell.
    PerRobot,
}

/// How to go from current to target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Strategy {
    /// `Direct` when every move is at most `direct_max_move_deg` and the direct plan is clear,
    /// else `ViaFold`.
    Auto,
    /// Every robot moves straight (both axes at once); fails over to `ViaFold` if not clear.
    Direct,
    /// Retract every robot to its fold, then extend to the targets (see the crate docs).
    ViaFold,
}

/// How each retraction phase is planned (crate docs, "The algorithm").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum PhaseEngine {
    /// `Simulate` when folded robots cannot touch each other and an extended arm reaches past
    /// a neighbour's alpha axis (SDSS-V), else `Schedule` (Tessera).
    Auto,
    /// Decentralised priority schedule: one ramped move per robot with a start delay.
    Schedule,
    /// Stepwise simulation: every robot picks its velocities step by step, steered to the
    /// fold by a navigation field, with rotating priorities.
    Simulate,
}

/// Planner settings. `Default` is Tessera's hardware.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlannerConfig {
    /// Speed and acceleration limits.
    pub limits: MotionLimits,
    /// Firmware wire grid; plans are produced on it.
    pub grid: WireGrid,
    /// Extra clearance the planner keeps beyond the collision shapes, mm. The verifier checks
    /// the exact shapes, so this covers rounding to the wire grid (< 0.1 um) with room to spare.
    pub margin_mm: f64,
    /// Granularity of start delays, s.
    pub delay_step_s: f64,
    /// Longest start delay tried for one robot in one phase, s.
    pub max_delay_s: f64,
    /// Beta joint angle of the fold; `None` = the top of the beta range.
    pub fold_beta_deg: Option<f64>,
    /// Fold alpha policy.
    pub fold: FoldPolicy,
    /// Direct or via the fold.
    pub strategy: Strategy,
    /// Largest joint move (deg) for which `Strategy::Auto` tries a direct plan.
    pub direct_max_move_deg: f64,
    /// Plan the two phases on two threads.
    pub parallel: bool,
    /// Run the independent verifier on the result before returning it (robots it flags are
    /// frozen and the plan redone).
    pub verify: bool,
    /// How many times a verifier finding may trigger a re-plan before every robot is held.
    pub max_repairs: usize,
    /// Work spent on cycles of mutually blocking robots: `e` robots tried as the centre of a
    /// joint schedule per deadlock, `3 e` route options and start delays per member. 0 turns
    /// joint scheduling off. Tessera's geometry rarely needs it; denser instruments (SDSS-V)
    /// gain a few percent of targets per step at a steep cost in time (BENCHMARKS.md).
    pub deadlock_effort: usize,
    /// How phases are planned.
    pub engine: PhaseEngine,
    /// Simulated phases: time after which robots still short of the fold stop trying, s.
    pub sim_horizon_s: f64,
    /// Simulated phases: how many times the neighbourhood of robots left short is simulated
    /// again, each run under another variant of the right-of-way rules (a locked cluster is
    /// often a matter of who goes first), keeping every improvement. 0 turns re-runs off.
    /// SDSS-V, seeds 0-15: no re-run leaves 0.93 % of targets unreached, 1 0.25 %, 3 0.07 %,
    /// 6 none (BENCHMARKS.md); each run re-simulates only the neighbourhood of robots left
    /// short, so it costs little when there are few.
    #[serde(default = "default_sim_runs")]
    pub sim_runs: usize,
    /// A target within this of the robot's current pose on both axes, deg, is where the robot
    /// stands: it does not move, and counts as on target. Default 0.001 deg (2 wire units,
    /// 0.4 um at SDSS-V's 22.4 mm reach), the tolerance of [`crate::count_on_target`] in the
    /// CLI and the tests. It absorbs the inverse kinematics' error at the inner edge of the
    /// patrol disk (a fully folded robot, where beta is ill-conditioned: SDSS-V's folded
    /// robots solve their own fibre position 0.0003-0.001 deg off).
    #[serde(default = "default_on_target_deg")]
    pub on_target_deg: f64,
}

fn default_on_target_deg() -> f64 {
    0.001
}

fn default_sim_runs() -> usize {
    6
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self {
            limits: MotionLimits::default(),
            grid: WireGrid::default(),
            margin_mm: 0.005,
            delay_step_s: 0.05,
            max_delay_s: 4.0,
            fold_beta_deg: None,
            fold: FoldPolicy::Auto,
            strategy: Strategy::Auto,
            direct_max_move_deg: 10.0,
            parallel: true,
            verify: true,
            max_repairs: 3,
            deadlock_effort: 2,
            engine: PhaseEngine::Auto,
            sim_horizon_s: 6.0,
            sim_runs: default_sim_runs(),
            on_target_deg: default_on_target_deg(),
        }
    }
}

impl PlannerConfig {
    /// Check every value.
    pub fn validate(&self) -> Result<(), PlanError> {
        self.limits.alpha.validate("alpha")?;
        self.limits.beta.validate("beta")?;
        self.grid.validate()?;
        let ok = |v: f64| v.is_finite() && v >= 0.0;
        if !(ok(self.margin_mm)
            && self.delay_step_s.is_finite()
            && self.delay_step_s >= self.grid.tick_s
            && ok(self.max_delay_s))
        {
            return Err(PlanError::InvalidConfig(
                "margin_mm and max_delay_s must be >= 0 and delay_step_s at least one tick".into(),
            ));
        }
        if !(self.sim_horizon_s.is_finite()
            && self.sim_horizon_s > 0.0
            && self.sim_horizon_s <= 60.0)
        {
            return Err(PlanError::InvalidConfig(format!(
                "sim_horizon_s {} must be in (0, 60]",
                self.sim_horizon_s
            )));
        }
        if !(self.on_target_deg.is_finite() && (0.0..=0.1).contains(&self.on_target_deg)) {
            return Err(PlanError::InvalidConfig(format!(
                "on_target_deg {} must be in [0, 0.1]",
                self.on_target_deg
            )));
        }
        if self.sim_runs > 64 {
            return Err(PlanError::InvalidConfig(format!(
                "sim_runs {} must be <= 64",
                self.sim_runs
            )));
        }
        if self.max_delay_s > 60.0 || self.delay_step_s > 10.0 || self.margin_mm > 10.0 {
            return Err(PlanError::InvalidConfig(format!(
                "max_delay_s {} (<= 60), delay_step_s {} (<= 10) or margin_mm {} (<= 10) out of range",
                self.max_delay_s, self.delay_step_s, self.margin_mm
            )));
        }
        Ok(())
    }
}

/// Why a robot did not end on its target.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum BlockReason {
    /// Its target overlaps robot N's target (N keeps its own).
    TargetOverlapsTarget(usize),
    /// Its target overlaps a disabled or stuck robot N.
    TargetOverlapsFixed(usize),
    /// Its target is inside fiducial N's keep-out disk.
    TargetInFiducial(usize),
    /// Its target would block a parked neighbour N that has no other safe place.
    TargetBlocksPark(usize),
    /// No collision-free way out of its current pose was found: it stayed there.
    CannotRetract,
    /// No collision-free way to its target was found: it waits folded.
    CannotExtend,
    /// The verifier flagged its motion; it was held at its current pose.
    HeldAfterVerification,
}

/// Where each robot ends up.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum RobotStatus {
    /// On its target.
    Reached,
    /// No target: parked at a safe pose (folded where a fold alpha is clear, else the most
    /// folded clear pose; where it stopped if it could not retract).
    Parked,
    /// Disabled: did not move.
    Disabled,
    /// Did not reach its target, for this reason; it ends at a safe pose.
    Blocked(BlockReason),
}

impl std::fmt::Display for BlockReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::TargetOverlapsTarget(n) => write!(f, "its target overlaps robot {n}'s target"),
            Self::TargetOverlapsFixed(n) => {
                write!(
                    f,
                    "its target overlaps robot {n}, which is disabled or stuck"
                )
            }
            Self::TargetInFiducial(n) => {
                write!(f, "its target is inside fiducial {n}'s keep-out disk")
            }
            Self::TargetBlocksPark(n) => write!(
                f,
                "its target would block parked robot {n}, which has no other safe place"
            ),
            Self::CannotRetract => f.write_str("no collision-free way out of its pose was found"),
            Self::CannotExtend => {
                f.write_str("no collision-free way to its target was found (it waits folded)")
            }
            Self::HeldAfterVerification => {
                f.write_str("the verifier flagged its motion, so it was held where it stood")
            }
        }
    }
}

impl std::fmt::Display for RobotStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Reached => f.write_str("reached"),
            Self::Parked => f.write_str("parked"),
            Self::Disabled => f.write_str("disabled"),
            Self::Blocked(why) => write!(f, "blocked: {why}"),
        }
    }
}

/// Figures of one planning run.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PlanStats {
    /// Wall time of `plan`, s (including the verifier gate).
    pub planning_s: f64,
    /// Wall time of the verifier gate, s.
    pub verify_s: f64,
    /// Duration of the motion (last waypoint), s.
    pub motion_s: f64,
    /// Duration of the retraction phase, s (0 for direct plans).
    pub retract_s: f64,
    /// Most waypoints on any axis.
    pub max_waypoints: usize,
    /// Robots scheduled through deadlock resolution (schedule) or that steered by their
    /// navigation field (simulation).
    pub deadlock_robots: usize,
    /// Robots moved by the end game of a simulated phase (locked robots untied by search,
    /// and neighbours that turned aside for them).
    pub untangled_robots: usize,
    /// Robots that reached their target only after the rest of the plan (a last move each).
    pub late_robots: usize,
    /// Whether the phases were simulated ([`PhaseEngine`]).
    pub simulated: bool,
    /// Local re-plans after robots could not extend.
    pub replans: usize,
    /// Verifier-triggered repairs.
    pub repairs: usize,
    /// Whether the plan is direct (no fold).
    pub direct: bool,
    /// A local plan (most robots stood still or moved straight): the robots it planned via
    /// the fold around the conflicts. `None` for a direct or whole-plane plan.
    #[serde(default)]
    pub local_robots: Option<usize>,
}

/// The plan with what happened to every robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanOutcome {
    /// The trajectories, on the wire grid.
    pub plan: Plan,
    /// Per robot.
    pub status: Vec<RobotStatus>,
    /// Figures.
    pub stats: PlanStats,
}

impl PlanOutcome {
    /// Robots that had a target.
    pub fn targeted(&self) -> usize {
        self.status
            .iter()
            .filter(|s| !matches!(s, RobotStatus::Parked | RobotStatus::Disabled))
            .count()
    }

    /// Robots that reached their target.
    pub fn reached(&self) -> usize {
        self.status
            .iter()
            .filter(|s| matches!(s, RobotStatus::Reached))
            .count()
    }

    /// `reached / targeted` (1 if nothing was targeted).
    pub fn success_rate(&self) -> f64 {
        let t = self.targeted();
        if t == 0 {
            1.0
        } else {
            self.reached() as f64 / t as f64
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_saved_before_sim_runs_existed_still_loads() {
        let cfg = PlannerConfig::default();
        let mut v = serde_json::to_value(cfg).unwrap();
        v.as_object_mut().unwrap().remove("sim_runs");
        let back: PlannerConfig = serde_json::from_value(v).unwrap();
        assert_eq!(back, cfg);
        assert_eq!(back.sim_runs, 6);
    }

    #[test]
    fn too_many_sim_runs_is_refused() {
        let cfg = PlannerConfig {
            sim_runs: 65,
            ..PlannerConfig::default()
        };
        assert!(matches!(cfg.validate(), Err(PlanError::InvalidConfig(_))));
        let ok = PlannerConfig {
            sim_runs: 0,
            ..PlannerConfig::default()
        };
        assert!(ok.validate().is_ok());
    }
}
