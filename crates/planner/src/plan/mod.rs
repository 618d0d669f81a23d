//! The planner's entry point: validation, the direct plan, the via-fold plan and the
//! verifier gate.

mod compact;
pub(crate) mod fold;
mod glue;
mod late;
mod local;
mod park;
pub(crate) mod retract;
pub(crate) mod sim;
mod via_fold;

use std::time::Instant;

use tessera_geometry::{Disk, JointAngles, Layout};

use crate::config::{
    BlockReason, PlanOutcome, PlanRequest, PlanStats, PlannerConfig, RobotStatus, Strategy,
};
use crate::error::PlanError;
use crate::motion::collide::{Body, Mover, first_contact, first_contact_disk};
use crate::motion::{Motion, Route, build_move};
use crate::plan::fold::{Ctx, fold_setup};
use crate::plan::via_fold::{Unsettled, plan_via_fold};
use crate::trajectory::Plan;
use crate::verify::{VerifyConfig, verify};

/// Plan collision-free trajectories from `req.current` to `req.targets`.
///
/// Never returns a plan with a collision: unless `cfg.verify` is off, the result has passed the
/// independent verifier; robots it flags are frozen and the plan is redone, and if that fails
/// `cfg.max_repairs` times every robot holds still (always safe, as the start is checked to be
/// contact-free).
pub fn plan(
    layout: &Layout,
    req: &PlanRequest,
    cfg: &PlannerConfig,
) -> Result<PlanOutcome, PlanError> {
    let t0 = Instant::now();
    cfg.validate()?;
    layout.instrument.validate()?;
    let (current, targets) = validate(layout, req, cfg)?;
    let ctx = Ctx {
        layout,
        bodies: layout
            .robots
            .iter()
            .map(|r| Body {
                cal: r.calibration,
                shape: layout.instrument.beta_arm,
            })
            .collect(),
        neighbours: layout.neighbours(),
        fiducials: layout
            .fiducials
            .iter()
            .map(|f| f.keepout)
            .collect::<Vec<Disk>>(),
        cfg,
    };
    check_start(&ctx, &current)?;
    let n = current.len();
    let mut frozen = req.disabled.clone();
    let mut stats = PlanStats::default();
    let vcfg = VerifyConfig {
        limits: cfg.limits,
        grid: Some(cfg.grid),
        clearance_mm: 0.0,
    };
    let mut repairs = 0;
    loop {
        let mut status: Vec<RobotStatus> = (0..n)
            .map(|i| {
                if req.disabled[i] {
                    RobotStatus::Disabled
                } else if frozen[i] {
                    RobotStatus::Blocked(BlockReason::HeldAfterVerification)
                } else if targets[i].is_some() {
                    RobotStatus::Reached
                } else {
                    RobotStatus::Parked
                }
            })
            .collect();
        let plan = match moves_of(&ctx, &current, &targets, &frozen, &mut status, &mut stats) {
            Step::Plan(p) => p,
            Step::Hold(robots) if !robots.is_empty() && repairs < cfg.max_repairs => {
                repairs += 1;
                for r in robots {
                    frozen[r] = true;
                }
                continue;
            }
            Step::Hold(_) => {
                fold_setup(&ctx)?;
                return Ok(held(&current, &req.disabled, stats, repairs + 1, t0));
            }
        };
        if !cfg.verify {
            return Ok(finish(plan, status, stats, t0));
        }
        let tv = Instant::now();
        let report = verify(layout, &plan, &current, &req.disabled, &vcfg);
        stats.verify_s += tv.elapsed().as_secs_f64();
        if report.is_clean() {
            stats.repairs = repairs;
            return Ok(finish(plan, status, stats, t0));
        }
        repairs += 1;
        if repairs > cfg.max_repairs {
            return Ok(held(&current, &req.disabled, stats, repairs, t0));
        }
        for r in report.robots_involved() {
            frozen[r] = true;
        }
    }
}

/// What one planning pass gives.
enum Step {
    /// A plan (still to be verified).
    Plan(Plan),
    /// Robots that kept failing: hold them and plan again (none: hold everyone).
    Hold(Vec<usize>),
}

/// One planning pass: the direct plan if wanted and clear, else the local plan if it brings
/// every planned robot to its goal, else the whole plane via the fold (or the local plan, if
/// that reaches as many).
fn moves_of(
    ctx: &Ctx<'_>,
    current: &[JointAngles],
    targets: &[Option<JointAngles>],
    frozen: &[bool],
    status: &mut [RobotStatus],
    stats: &mut PlanStats,
) -> Step {
    let grid = &ctx.cfg.grid;
    if let Some(m) = direct_if_wanted(ctx, current, targets, frozen) {
        stats.direct = true;
        stats.local_robots = None;
        return Step::Plan(plan_of(&m, grid));
    }
    let partial = match local::plan_local(ctx, current, targets, frozen, status) {
        Some(l) if l.complete => return Step::Plan(use_local(l, status, stats)),
        l => l,
    };
    let f = match plan_via_fold(ctx, current, targets, frozen, status) {
        Ok(f) => f,
        Err(Unsettled(robots)) => return Step::Hold(robots),
    };
    if let Some(l) = partial.filter(|l| l.reached() >= local::count_reached(status)) {
        // A part that left robots short is still the better plan when the whole plane does
        // no better.
        return Step::Plan(use_local(l, status, stats));
    }
    stats.direct = false;
    stats.local_robots = None;
    stats.retract_s = grid.seconds(f.retract_ticks);
    stats.deadlock_robots = f.deadlock_robots;
    stats.replans = f.replans;
    stats.untangled_robots = f.untangled_robots;
    stats.late_robots = f.late_robots;
    stats.simulated = f.simulated;
    Step::Plan(plan_of(&f.motions, grid))
}

/// The plan of every robot's motion.
fn plan_of(motions: &[Motion], grid: &crate::limits::WireGrid) -> Plan {
    Plan {
        trajectories: motions
            .iter()
            .enumerate()
            .map(|(i, m)| m.to_trajectory(i, grid))
            .collect(),
    }
}

/// Takes the local plan's statuses and figures; returns its plan.
fn use_local(l: local::LocalPlan, status: &mut [RobotStatus], stats: &mut PlanStats) -> Plan {
    status.clone_from_slice(&l.status);
    stats.direct = false;
    stats.local_robots = Some(l.part_robots);
    if let Some(s) = l.part_stats {
        stats.retract_s = s.retract_s;
        stats.deadlock_robots = s.deadlock_robots;
        stats.replans = s.replans;
        stats.untangled_robots = s.untangled_robots;
        stats.late_robots = s.late_robots;
        stats.simulated = s.simulated;
    }
    l.plan
}

/// The always-safe plan: nobody moves.
fn held(
    current: &[JointAngles],
    disabled: &[bool],
    mut stats: PlanStats,
    repairs: usize,
    t0: Instant,
) -> PlanOutcome {
    let status = (0..current.len())
        .map(|i| {
            if disabled[i] {
                RobotStatus::Disabled
            } else {
                RobotStatus::Blocked(BlockReason::HeldAfterVerification)
            }
        })
        .collect();
    stats.repairs = repairs;
    finish(Plan::hold(current), status, stats, t0)
}

fn finish(plan: Plan, status: Vec<RobotStatus>, mut stats: PlanStats, t0: Instant) -> PlanOutcome {
    stats.motion_s = plan.duration_s();
    stats.max_waypoints = plan.max_waypoints();
    stats.planning_s = t0.elapsed().as_secs_f64();
    PlanOutcome {
        plan,
        status,
        stats,
    }
}

type Poses = (Vec<JointAngles>, Vec<Option<JointAngles>>);

fn validate(layout: &Layout, req: &PlanRequest, cfg: &PlannerConfig) -> Result<Poses, PlanError> {
    let n = layout.robots.len();
    for (what, got) in [
        ("current", req.current.len()),
        ("targets", req.targets.len()),
        ("disabled", req.disabled.len()),
    ] {
        if got != n {
            return Err(PlanError::LengthMismatch {
                what,
                got,
                expected: n,
            });
        }
    }
    let r = &layout.instrument.joint_ranges;
    let g = &cfg.grid;
    let tol = g.angle_unit_deg;
    let check =
        |robot: usize, what: &'static str, j: JointAngles| -> Result<JointAngles, PlanError> {
            if !(j.alpha_deg.is_finite() && j.beta_deg.is_finite() && r.contains(j, tol)) {
                return Err(PlanError::OutOfRange {
                    robot,
                    what,
                    alpha_deg: j.alpha_deg,
                    beta_deg: j.beta_deg,
                });
            }
            let a = g.round_angle(j.alpha_deg.clamp(r.alpha_min_deg, r.alpha_max_deg));
            let b = g.round_angle(j.beta_deg.clamp(r.beta_min_deg, r.beta_max_deg));
            Ok(JointAngles::new(a, b))
        };
    let current = (0..n)
        .map(|i| check(i, "current", req.current[i]))
        .collect::<Result<Vec<_>, _>>()?;
    // A target next to where the robot stands is where it stands (`on_target_deg`).
    let near = |a: f64, b: f64| (a - b).abs() <= cfg.on_target_deg + 0.25 * tol;
    let targets = (0..n)
        .map(|i| match req.targets[i] {
            Some(t) if !req.disabled[i] => check(i, "target", t).map(|t| {
                let c = current[i];
                let stands = near(t.alpha_deg, c.alpha_deg) && near(t.beta_deg, c.beta_deg);
                Some(if stands { c } else { t })
            }),
            _ => Ok(None),
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok((current, targets))
}

fn check_start(ctx: &Ctx<'_>, current: &[JointAngles]) -> Result<(), PlanError> {
    for (i, j) in ctx.neighbours.pairs() {
        let c = ctx.bodies[i]
            .capsule(current[i])
            .clearance_to(&ctx.bodies[j].capsule(current[j]));
        if c < 0.0 {
            return Err(PlanError::StartInContact {
                robot: i,
                other: format!("robot {j}"),
                clearance_mm: c,
            });
        }
    }
    for (i, &pose) in current.iter().enumerate() {
        let cap = ctx.bodies[i].capsule(pose);
        for &f in &ctx.neighbours.fiducials[i] {
            let c = cap.clearance_to_disk(&ctx.fiducials[f]);
            if c < 0.0 {
                return Err(PlanError::StartInContact {
                    robot: i,
                    other: format!("fiducial {f}"),
                    clearance_mm: c,
                });
            }
        }
    }
    Ok(())
}

/// Straight moves for everyone, if the strategy asks for it and they are clear.
fn direct_if_wanted(
    ctx: &Ctx<'_>,
    current: &[JointAngles],
    targets: &[Option<JointAngles>],
    frozen: &[bool],
) -> Option<Vec<Motion>> {
    let cfg = ctx.cfg;
    let wanted = match cfg.strategy {
        Strategy::ViaFold => false,
        Strategy::Direct => true,
        Strategy::Auto => (0..current.len()).all(|i| {
            targets[i].is_none_or(|t| {
                (t.alpha_deg - current[i].alpha_deg)
                    .abs()
                    .max((t.beta_deg - current[i].beta_deg).abs())
                    <= cfg.direct_max_move_deg
            })
        }),
    };
    if !wanted {
        return None;
    }
    let motions: Vec<Motion> = (0..current.len())
        .map(|i| match targets[i] {
            Some(t) if !frozen[i] => {
                build_move(current[i], t, Route::Together, &cfg.limits, &cfg.grid)
            }
            _ => Motion::hold(current[i]),
        })
        .collect();
    let end = motions.iter().map(Motion::end_tick).max().unwrap_or(0);
    let clear_pairs = ctx.neighbours.pairs().all(|(i, j)| {
        let (a, b) = (
            Mover::new(&ctx.bodies[i], &motions[i]),
            Mover::new(&ctx.bodies[j], &motions[j]),
        );
        first_contact(&a, &b, 0, end, cfg.margin_mm).is_none()
    });
    let clear_fid = (0..current.len()).all(|i| {
        let a = Mover::new(&ctx.bodies[i], &motions[i]);
        ctx.neighbours.fiducials[i]
            .iter()
            .all(|&f| first_contact_disk(&a, &ctx.fiducials[f], 0, end, cfg.margin_mm).is_none())
    });
    (clear_pairs && clear_fid).then_some(motions)
}
