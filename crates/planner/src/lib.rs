//! Tessera collision-free trajectory planner for thousands of theta-phi robots, and an
//! independent continuous-time verifier.
//!
//! # Using it
//!
//! ```no_run
//! use tessera_geometry::Layout;
//! use tessera_planner::{PlanRequest, PlannerConfig, plan, random_configuration, random_targets, verify, VerifyConfig};
//! let layout = Layout::wst()?;
//! let current = random_configuration(&layout, 1);
//! let targets = random_targets(&layout, 2, &[]).targets;
//! let req = PlanRequest { current: current.clone(), targets, disabled: vec![false; layout.robots.len()] };
//! let out = plan(&layout, &req, &PlannerConfig::default())?;
//! println!("{:.2} % reached, motion {:.2} s", 100.0 * out.success_rate(), out.stats.motion_s);
//! let report = verify(&layout, &out.plan, &current, &req.disabled, &VerifyConfig::default());
//! assert!(report.is_clean());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! Output: a [`Plan`], per robot and axis a start angle and up to 50 `(time_s, angle_deg)`
//! [`Waypoint`]s, **piecewise linear between waypoints** (the firmware's interpolation; see
//! [`trajectory`]), already on the wire grid (0.5 ms, 0.0005 deg); [`Plan::quantize`] and
//! [`Plan::to_wire`] for other plans. Speed and acceleration limits are [`AxisLimits`]
//! (defaults and their basis documented there).
//!
//! # The algorithm
//!
//! 1. **Direct** (`Strategy::Auto` when every move is at most `direct_max_move_deg`, e.g. FVC
//!    corrections): every robot moves straight; used if that is collision-free.
//! 2. **Via the fold** otherwise, in three parts:
//!    * **A** retracts every robot from its current pose to a fold (beta at the top of its
//!      range);
//!    * **M** turns the folded robots' alpha from their phase-A fold to their phase-B fold;
//!    * **B** extends to the targets. It is planned as a retraction *from* the targets and
//!      played time-reversed (the idea of SDSS-V's kaiju: getting out of a configuration is
//!      easier than getting into it; reversal keeps limits and collision-freedom).
//!
//!    A and B are independent problems and run on two threads. When folded robots cannot touch
//!    each other at any alpha (true of Tessera's 1.8 mm arms, which fold inside their 3.1 mm
//!    cell, and of SDSS-V's), each robot prefers to fold at the alpha half-way between its
//!    current and target alpha, so A and B each turn alpha half-way and M is short
//!    ([`FoldPolicy`]). Otherwise all folded arms point the same way.
//! 3. Each of A and B is planned by one of two engines ([`PhaseEngine`]; `Auto` picks the
//!    simulation when an extended arm reaches past a neighbour's axis, as on SDSS-V, and the
//!    schedule otherwise, as on Tessera):
//!    * a **decentralised priority schedule** (the paper's "decentralized priority-based
//!      algorithm"): robots are scheduled one at a time, those that block the most neighbours
//!      first; a robot may only take a route (both axes together; beta first; alpha first)
//!      that does not touch any unscheduled neighbour standing at its start, and takes the
//!      earliest start delay at which its whole motion is clear of every scheduled neighbour's
//!      whole motion. Stuck robots widen their options (other routes, then escape folds); a
//!      robot with no free delay may go before the one scheduled neighbour in its way
//!      ("bump"); cycles of mutual blocking are broken by scheduling a robot together with its
//!      blockers ("star", [`PlannerConfig::deadlock_effort`]). One ramped move per robot:
//!      cheap at WST scale, but robots never move partly and let a neighbour pass, so on
//!      SDSS-V about 5 % of robots per phase stay stuck in cycles.
//!    * a **stepwise simulation** (kaiju's reverse simulation done so that it cannot collide
//!      and fits the firmware): every 25 ms each robot picks its velocities (one velocity step
//!      up, the same, or one down per axis), the choice whose *commitment* (that step, then
//!      braking to rest) is clear of every neighbour's commitment and brings its stopping
//!      point closest to the fold, a velocity change (a waypoint) being priced at most of a
//!      slow step's progress; blocked robots steer by a navigation field over their own
//!      joint space, have right of way by how long they have been blocked and how extended
//!      they are, and ask the neighbour in their way to give way; waypoints are spent only
//!      where a velocity changes, within a per-robot budget. Robots still locked together at
//!      the end are untied by a small search of one-robot-at-a-time ramped moves once
//!      everything else is at rest (the end game; a robot no single move folds follows its
//!      navigation field in up to 4 legs); the neighbourhood of robots still short is then
//!      simulated again under variants of the right-of-way rules
//!      ([`PlannerConfig::sim_runs`]); module `plan::sim` has the details.
//!
//!    Collision tests are continuous in time (conservative advancement, or the simulation's
//!    boundary values plus Lipschitz bound, with a 5 um margin beyond the shapes).
//! 4. Robots that cannot retract stop where they are (simulated, they may still reach their
//!    target from there in phase B); robots that cannot reach their target wait folded and the
//!    neighbourhood of phase B is re-planned; targets that overlap another target, a disabled
//!    or stuck robot or a fiducial are refused; robots without a target park at a fold alpha
//!    clear of their neighbours' targets, or unfolded where none is. With the simulation, a
//!    robot short in one phase is re-planned with the waypoints the other phase leaves it (and
//!    its neighbourhood re-simulated under variants of the rules), and robots that lost their
//!    target get a last move to it once everything stands still. With both engines the phases
//!    overlap: phase B starts as soon as every robot's own sequence fits and every pair whose
//!    relative motion differs from the phases' own checks clear (Tessera WST: longest move
//!    3.1-4.1 s instead of 5.1-6.3 s). Every robot off target is reported with a
//!    [`BlockReason`]. Disabled robots are fixed obstacles.
//! 5. The result goes through the independent [`verify()`]; robots it flags are held and the
//!    plan redone, so a colliding plan is never returned.
//!
//! Trajectories are built inside the limits on the tick grid: the schedule's moves are
//! per-axis velocity ladders (`n - 1` equal steps up, a cruise, `n - 1` down, about 30
//! waypoints per axis in all); the simulation's velocities change by at most one velocity step
//! per 25 ms step, a waypoint at each change, within a budget that keeps the whole motion at
//! <= 50 waypoints per axis. Every plan respects speed, velocity step, acceleration, the
//! waypoint count and the wire's step bounds.
//!
//! The reconfiguration loop's own moves between camera images (corrections of a fraction of a
//! degree with a unidirectional final approach, wraps across the alpha range end) are made
//! here too, in [`moves`], and gated by the same verifier before the host uploads them.
//!
//! Targets for tests and benchmarks: [`random_targets`], [`random_configuration`]; files:
//! [`read_targets_csv`], [`read_poses_csv`]. Pictures: [`plan_svg`].

pub mod config;
pub mod error;
pub mod limits;
mod motion;
pub mod moves;
pub mod part;
mod plan;
pub mod targets;
pub mod trajectory;
pub mod verify;

pub use config::{
    BlockReason, FoldPolicy, PhaseEngine, PlanOutcome, PlanRequest, PlanStats, PlannerConfig,
    RobotStatus, Strategy,
};
pub use error::{InputError, PlanError};
pub use limits::{AxisLimits, MotionLimits, WireGrid};
pub use plan::plan;
pub use targets::{
    TargetSet, benchmark_request, random_configuration, random_targets, read_poses_csv,
    read_target_points_csv, read_targets_csv,
};
pub use trajectory::file::{PLAN_FORMAT, PlanFile, PlanIdentity, calibration_id};
pub use trajectory::svg::plan_svg;
pub use trajectory::{AxisTrajectory, Plan, RobotTrajectory, Waypoint, WireAxis};
pub use verify::{
    Contact, Finding, Obstacle, VerificationReport, VerifyConfig, count_on_target, verify,
};
