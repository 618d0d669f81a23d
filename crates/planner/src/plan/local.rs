//! The local plan: a conflict is resolved where it is.
//!
//! When most robots already stand where they should (one fibre re-assigned, a target that
//! touches a neighbour standing on its own), retracting the whole plane to the fold moves
//! hundreds of robots that need not move, for seconds, and can leave some of them off the
//! targets they stood on. Instead:
//!
//! 1. every robot's goal is its target, or where it stands if it has none (a robot without a
//!    target may stand anywhere safe);
//! 2. a target that touches a fixed robot, a fiducial or a robot standing still on its own
//!    target gives way: that robot stays where it stands, and its status says why
//!    ([`BlockReason::TargetOverlapsTarget`], [`BlockReason::TargetOverlapsFixed`],
//!    [`BlockReason::TargetInFiducial`]);
//! 3. small moves (at most `direct_max_move_deg` per axis) go straight when they are clear of
//!    everything around them;
//! 4. the rest, the *hard* robots (large moves, straight moves that touch something, goals
//!    that touch a moving robot's or a robot without a target), are planned via the fold on a
//!    [`Part`] of the plane: the hard robots, with every robot without a target or still to
//!    move next to them (free to go elsewhere, as in the whole-plane plan), and the robots on
//!    target within `hops` neighbour steps; the other robots of the part stand still as fixed
//!    obstacles. `hops` is 0, then 1, then 2, until every planned robot reaches its goal.
//!
//! When the part would be the whole plane (targets everywhere, a blind move from the fold)
//! the local plan steps aside and the whole-plane plan runs exactly as before.

use std::collections::BTreeSet;

use tessera_geometry::JointAngles;

use crate::config::{BlockReason, PlanStats, RobotStatus, Strategy};
use crate::motion::collide::{Mover, first_contact, first_contact_disk};
use crate::motion::{Motion, Route, build_move};
use crate::part::Part;
use crate::plan::fold::Ctx;
use crate::trajectory::Plan;

/// Neighbour steps of robots on target re-planned around the hard robots, tried in turn.
const HOPS: [usize; 3] = [0, 1, 2];

/// A plan that moves only the robots around the conflicts.
pub(crate) struct LocalPlan {
    /// Every robot's trajectory (the robots outside the part hold or move straight).
    pub(crate) plan: Plan,
    /// Every robot's status.
    pub(crate) status: Vec<RobotStatus>,
    /// Figures of the part's via-fold plan (`None` if nothing needed one).
    pub(crate) part_stats: Option<PlanStats>,
    /// Robots planned via the fold.
    pub(crate) part_robots: usize,
    /// Every planned robot reached its goal.
    pub(crate) complete: bool,
}

impl LocalPlan {
    /// Robots on their target.
    pub(crate) fn reached(&self) -> usize {
        count_reached(&self.status)
    }
}

/// Robots whose status is [`RobotStatus::Reached`].
pub(crate) fn count_reached(status: &[RobotStatus]) -> usize {
    status
        .iter()
        .filter(|s| matches!(s, RobotStatus::Reached))
        .count()
}

/// What each robot should do before any via-fold planning.
struct Goals {
    /// Target, or where it stands (no target, gave way, frozen).
    goal: Vec<JointAngles>,
    /// Why a robot gave its target up and stays where it stands.
    yielded: Vec<Option<BlockReason>>,
    /// Robots the straight moves cannot serve.
    hard: Vec<bool>,
    /// Straight moves of the robots that move and are not hard.
    straight: Vec<Option<Motion>>,
}

/// The local plan of `current -> targets` (both on the grid), `frozen` robots holding;
/// `status` is each robot's status before planning. `None` when it would be the whole-plane
/// plan, or the part could not be planned (the whole-plane plan then says why).
pub(crate) fn plan_local(
    ctx: &Ctx<'_>,
    current: &[JointAngles],
    targets: &[Option<JointAngles>],
    frozen: &[bool],
    status: &[RobotStatus],
) -> Option<LocalPlan> {
    if ctx.cfg.strategy == Strategy::ViaFold {
        return None;
    }
    let g = goals(ctx, current, targets, frozen);
    let mut best: Option<LocalPlan> = None;
    for hops in HOPS {
        let region = region(ctx, current, targets, frozen, &g, hops);
        if region.len() == frozen.iter().filter(|f| !**f).count() && !region.is_empty() {
            // The whole plane: nothing local about it.
            break;
        }
        let Some(p) = plan_part(ctx, current, targets, frozen, status, &g, &region) else {
            break;
        };
        let done = p.complete;
        if best.as_ref().is_none_or(|b| p.reached() > b.reached()) {
            best = Some(p);
        }
        if done || region.is_empty() {
            break;
        }
    }
    best
}

fn moves(goal: &[JointAngles], current: &[JointAngles], i: usize) -> bool {
    goal[i] != current[i]
}

/// Goals, the targets that give way, straight moves and the hard robots (module docs).
fn goals(
    ctx: &Ctx<'_>,
    current: &[JointAngles],
    targets: &[Option<JointAngles>],
    frozen: &[bool],
) -> Goals {
    let n = current.len();
    let on_target = |i: usize| !frozen[i] && targets[i] == Some(current[i]);
    let mut goal: Vec<JointAngles> = (0..n)
        .map(|i| match targets[i] {
            Some(t) if !frozen[i] => t,
            _ => current[i],
        })
        .collect();
    // Give way to what stands still and cannot: fiducials, fixed robots, robots on target. A
    // robot that gives way is not on target, so one pass settles every such case.
    let mut yielded = vec![None; n];
    for i in 0..n {
        if !moves(&goal, current, i) {
            continue;
        }
        let reason = ctx
            .fiducial_clash(i, goal[i])
            .map(BlockReason::TargetInFiducial)
            .or_else(|| {
                ctx.neighbours.robots[i]
                    .iter()
                    .copied()
                    .filter(|&j| !moves(&goal, current, j) && (frozen[j] || on_target(j)))
                    .find(|&j| ctx.pair_clash(i, goal[i], j, goal[j]))
                    .map(|j| {
                        if frozen[j] {
                            BlockReason::TargetOverlapsFixed(j)
                        } else {
                            BlockReason::TargetOverlapsTarget(j)
                        }
                    })
            });
        if let Some(r) = reason {
            goal[i] = current[i];
            yielded[i] = Some(r);
        }
    }
    let mut hard: Vec<bool> = (0..n)
        .map(|i| {
            moves(&goal, current, i)
                && (goal[i].alpha_deg - current[i].alpha_deg)
                    .abs()
                    .max((goal[i].beta_deg - current[i].beta_deg).abs())
                    > ctx.cfg.direct_max_move_deg
        })
        .collect();
    // Goals that touch each other: at least one of the two moves (the start is clear, so two
    // robots that both stay are fine), and the pair is left to the via-fold plan.
    for (i, j) in ctx.neighbours.pairs() {
        if (moves(&goal, current, i) || moves(&goal, current, j))
            && ctx.pair_clash(i, goal[i], j, goal[j])
        {
            hard[i] = true;
            hard[j] = true;
        }
    }
    let straight = straight_moves(ctx, current, &goal, &mut hard);
    Goals {
        goal,
        yielded,
        hard,
        straight,
    }
}

/// Straight moves of the robots that move and are not hard; a move that touches a neighbour's
/// (moving or standing) or a fiducial makes its robot hard, and a moving neighbour too.
fn straight_moves(
    ctx: &Ctx<'_>,
    current: &[JointAngles],
    goal: &[JointAngles],
    hard: &mut [bool],
) -> Vec<Option<Motion>> {
    let cfg = ctx.cfg;
    let n = current.len();
    let motions: Vec<Motion> = (0..n)
        .map(|i| {
            if moves(goal, current, i) && !hard[i] {
                build_move(current[i], goal[i], Route::Together, &cfg.limits, &cfg.grid)
            } else {
                Motion::hold(current[i])
            }
        })
        .collect();
    let end = motions.iter().map(Motion::end_tick).max().unwrap_or(0);
    let moving = |i: usize, hard: &[bool]| moves(goal, current, i) && !hard[i];
    let mut touched = Vec::new();
    for (i, j) in ctx.neighbours.pairs() {
        if (moving(i, hard) || moving(j, hard)) && !hard[i] && !hard[j] {
            let (a, b) = (
                Mover::new(&ctx.bodies[i], &motions[i]),
                Mover::new(&ctx.bodies[j], &motions[j]),
            );
            if first_contact(&a, &b, 0, end, cfg.margin_mm).is_some() {
                touched.extend([i, j]);
            }
        }
    }
    for i in (0..n).filter(|&i| moving(i, hard)) {
        let a = Mover::new(&ctx.bodies[i], &motions[i]);
        if ctx.neighbours.fiducials[i]
            .iter()
            .any(|&f| first_contact_disk(&a, &ctx.fiducials[f], 0, end, cfg.margin_mm).is_some())
        {
            touched.push(i);
        }
    }
    for i in touched {
        if moves(goal, current, i) {
            hard[i] = true;
        }
    }
    motions
        .into_iter()
        .enumerate()
        .map(|(i, m)| moving(i, hard).then_some(m))
        .collect()
}

/// The robots planned via the fold: the hard ones, robots on target within `hops` steps of
/// them, and, until none is left, every robot next to those that moves or has no target.
fn region(
    ctx: &Ctx<'_>,
    current: &[JointAngles],
    targets: &[Option<JointAngles>],
    frozen: &[bool],
    g: &Goals,
    hops: usize,
) -> Vec<usize> {
    let n = current.len();
    let nb = &ctx.neighbours;
    let seed: Vec<usize> = (0..n).filter(|&i| g.hard[i] && !frozen[i]).collect();
    let mut inside: BTreeSet<usize> = seed.iter().copied().collect();
    let mut frontier = seed;
    for _ in 0..hops {
        let mut next = Vec::new();
        for &r in &frontier {
            for &j in &nb.robots[r] {
                if !frozen[j] && g.yielded[j].is_none() && inside.insert(j) {
                    next.push(j);
                }
            }
        }
        frontier = next;
    }
    let free = |j: usize| {
        !frozen[j] && (targets[j].is_none() || moves(&g.goal, current, j)) && g.yielded[j].is_none()
    };
    let mut todo: Vec<usize> = inside.iter().copied().collect();
    while let Some(r) = todo.pop() {
        for &j in &nb.robots[r] {
            if free(j) && inside.insert(j) {
                todo.push(j);
            }
        }
    }
    inside.into_iter().collect()
}

/// Plans `region` via the fold on its part of the plane (its neighbours fixed where they
/// stand) and puts the result together with the straight moves and the robots that stand.
fn plan_part(
    ctx: &Ctx<'_>,
    current: &[JointAngles],
    targets: &[Option<JointAngles>],
    frozen: &[bool],
    status: &[RobotStatus],
    g: &Goals,
    region: &[usize],
) -> Option<LocalPlan> {
    let mut plan = Plan::hold(current);
    let mut out: Vec<RobotStatus> = status.to_vec();
    for (i, (s, y)) in out.iter_mut().zip(&g.yielded).enumerate() {
        if let Some(m) = &g.straight[i] {
            plan.trajectories[i] = m.to_trajectory(i, &ctx.cfg.grid);
        }
        if let Some(r) = y {
            *s = RobotStatus::Blocked(r.clone());
        }
    }
    if region.is_empty() {
        return Some(LocalPlan {
            plan,
            status: out,
            part_stats: None,
            part_robots: 0,
            complete: true,
        });
    }
    let planned: BTreeSet<usize> = region.iter().copied().collect();
    let mut robots = planned.clone();
    for &r in region {
        robots.extend(ctx.neighbours.robots[r].iter().copied());
    }
    let part = Part::of(ctx.layout, robots.into_iter().collect());
    let req = crate::config::PlanRequest {
        current: part.pick(current),
        targets: part
            .robots
            .iter()
            .map(|&r| targets[r].filter(|_| planned.contains(&r) && g.yielded[r].is_none()))
            .collect(),
        disabled: part
            .robots
            .iter()
            .map(|&r| !planned.contains(&r) || frozen[r])
            .collect(),
    };
    let cfg = crate::config::PlannerConfig {
        strategy: Strategy::ViaFold,
        ..*ctx.cfg
    };
    let sub = super::plan(&part.layout, &req, &cfg).ok()?;
    part.place(&sub.plan, &mut plan);
    let mut complete = true;
    for (k, &r) in part.robots.iter().enumerate() {
        if !planned.contains(&r) || frozen[r] {
            continue;
        }
        out[r] = match (&g.yielded[r], &sub.status[k]) {
            (Some(why), _) => RobotStatus::Blocked(why.clone()),
            (None, RobotStatus::Blocked(why)) => {
                // A target that overlaps another gives way whatever the part; a robot the
                // part could not take to its goal may fare better in a larger part.
                complete &= !matches!(
                    why,
                    BlockReason::CannotRetract
                        | BlockReason::CannotExtend
                        | BlockReason::HeldAfterVerification
                );
                RobotStatus::Blocked(in_plane(why, &part))
            }
            (None, s) => s.clone(),
        };
    }
    Some(LocalPlan {
        plan,
        status: out,
        part_stats: Some(sub.stats),
        part_robots: planned.len(),
        complete,
    })
}

/// A reason given on the part, with its robots named by their plane index.
fn in_plane(why: &BlockReason, part: &Part) -> BlockReason {
    let plane = |k: usize| part.robots.get(k).copied().unwrap_or(k);
    match why {
        BlockReason::TargetOverlapsTarget(k) => BlockReason::TargetOverlapsTarget(plane(*k)),
        BlockReason::TargetOverlapsFixed(k) => BlockReason::TargetOverlapsFixed(plane(*k)),
        BlockReason::TargetBlocksPark(k) => BlockReason::TargetBlocksPark(plane(*k)),
        other => other.clone(),
    }
}
