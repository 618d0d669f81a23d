//! Phase-B starting poses: targets that cannot coexist give way, robots without a target
//! (or that lost theirs) find a safe place to park.

use tessera_geometry::{JointAngles, Neighbours, wrap_alpha_into};

use crate::config::{BlockReason, RobotStatus};
use crate::plan::fold::{Ctx, fold_at};
use crate::plan::via_fold::Unsettled;

/// Where each robot stands while phase B is planned.
pub(crate) struct Poses {
    /// Robots holding a pose from the end of phase A on (frozen, or could not retract).
    pub(crate) fixed: Vec<Option<JointAngles>>,
    /// Robots without a target (or that lost it): phase B starts them at a park.
    pub(crate) park: Vec<bool>,
    /// Phase-B start (played last): target or park.
    pub(crate) bstart: Vec<JointAngles>,
    /// Phase-B fold forced to the phase-A fold (the middle turn would touch a fixed robot).
    pub(crate) forced: Vec<Option<JointAngles>>,
    /// Robots that must park folded (an unfolded park of theirs could not be reached).
    pub(crate) folded_only: Vec<bool>,
    /// Robots that could not retract but may still reach their target from where phase A
    /// left them: phase B's goal is that pose, exactly.
    pub(crate) via: Vec<Option<JointAngles>>,
    /// Robots whose target is where they stand: a target overlapping theirs gives way.
    pub(crate) stands: Vec<bool>,
}

impl Poses {
    /// Where each robot stands during the middle turn if it does not turn: fixed robots, and
    /// robots waiting where phase A left them.
    pub(crate) fn still(&self) -> Vec<Option<JointAngles>> {
        (0..self.fixed.len())
            .map(|i| self.fixed[i].or(self.via[i]))
            .collect()
    }
}

/// Spacing of the alphas and betas a park is looked for at, deg.
const PARK_STEP_DEG: f64 = 5.0;

/// Clearance an unfolded park keeps from its neighbours where it can, mm: room for them to
/// move past it.
const OPEN_PARK_CLEARANCE_MM: f64 = 0.5;

/// Alphas around `alpha` every [`PARK_STEP_DEG`], nearest first, inside the range.
fn alphas_around(ctx: &Ctx<'_>, alpha: f64) -> impl Iterator<Item = f64> + use<> {
    let r = ctx.layout.instrument.joint_ranges;
    let n = (360.0 / PARK_STEP_DEG) as i32 + 1;
    (0..n).filter_map(move |k| {
        let a =
            alpha + PARK_STEP_DEG * f64::from((k + 1) / 2) * if k % 2 == 0 { 1.0 } else { -1.0 };
        wrap_alpha_into(a, &r, Some(alpha))
    })
}

/// Smallest clearance of robot `i` at `p` to its neighbours at `poses` and to fiducials.
fn park_clearance(ctx: &Ctx<'_>, i: usize, p: JointAngles, poses: &[JointAngles]) -> f64 {
    let c = ctx.bodies[i].capsule(p);
    let robots = ctx.neighbours.robots[i]
        .iter()
        .map(|&j| c.clearance_to(&ctx.bodies[j].capsule(poses[j])));
    let fids = ctx.neighbours.fiducials[i]
        .iter()
        .map(|&f| c.clearance_to_disk(&ctx.fiducials[f]));
    robots.chain(fids).fold(f64::INFINITY, f64::min)
}

/// A park for robot `i` near `alpha` clear of its neighbours' `poses` (and fiducials): folded
/// if any fold alpha is clear; else, unless `folded_only`, the most folded clear pose (keeping
/// [`OPEN_PARK_CLEARANCE_MM`] where possible). A robot without a target may stand anywhere
/// safe; it need not fold.
pub(crate) fn clear_park(
    ctx: &Ctx<'_>,
    i: usize,
    alpha: f64,
    beta: f64,
    poses: &[JointAngles],
    folded_only: bool,
) -> Option<JointAngles> {
    let m = ctx.cfg.margin_mm;
    let folded = alphas_around(ctx, alpha)
        .map(|a| fold_at(ctx, a, beta))
        .find(|&p| park_clearance(ctx, i, p, poses) >= m);
    if folded.is_some() || folded_only {
        return folded;
    }
    let r = ctx.layout.instrument.joint_ranges;
    let rows = ((beta - r.beta_min_deg) / PARK_STEP_DEG).floor() as i32;
    let mut tight = None;
    for k in 1..=rows {
        let b = ctx
            .cfg
            .grid
            .round_angle(beta - PARK_STEP_DEG * f64::from(k));
        for a in alphas_around(ctx, alpha) {
            let p = JointAngles::new(fold_at(ctx, a, beta).alpha_deg, b);
            let c = park_clearance(ctx, i, p, poses);
            if c >= m + OPEN_PARK_CLEARANCE_MM {
                return Some(p);
            }
            if c >= m && tight.is_none() {
                tight = Some(p);
            }
        }
    }
    tight
}

/// Make the phase-B starting poses (targets and parks) pairwise clear: a park that touches a
/// neighbour moves to another alpha, or unfolds, if it can ([`clear_park`]); otherwise the
/// target it touches gives way.
/// A target touching a fixed robot, a fiducial, or another target gives way: to a robot whose
/// target is where it stands, else the higher robot index. Returns robots
/// whose pose changed, or the parks that fit nowhere (they must hold their current pose, which
/// needs a fresh plan).
pub(crate) fn settle(
    ctx: &Ctx<'_>,
    beta: f64,
    poses: &mut Poses,
    status: &mut [RobotStatus],
    fallback: Option<&[JointAngles]>,
) -> Result<Vec<usize>, Unsettled> {
    let (park, fixed_pose, bstart, folded_only, stands) = (
        &mut poses.park,
        &poses.fixed,
        &mut poses.bstart,
        &poses.folded_only,
        &poses.stands,
    );
    let n = bstart.len();
    let mut changed = Vec::new();
    for i in 0..n {
        if let Some(p) = fixed_pose[i]
            && bstart[i] != p
        {
            bstart[i] = p;
            changed.push(i);
        }
    }
    for _ in 0..n.max(1) {
        let mut any = false;
        for i in 0..n {
            if fixed_pose[i].is_some() {
                continue;
            }
            let fid = ctx.fiducial_clash(i, bstart[i]);
            let other = ctx.neighbours.robots[i]
                .iter()
                .copied()
                .find(|&j| ctx.pair_clash(i, bstart[i], j, bstart[j]));
            if fid.is_none() && other.is_none() {
                continue;
            }
            any = true;
            // Which robot gives way: a park moves if it can, else the target.
            let (loser, reason) = match (fid, other) {
                (Some(f), _) => (i, BlockReason::TargetInFiducial(f)),
                (None, Some(j)) if fixed_pose[j].is_some() => {
                    (i, BlockReason::TargetOverlapsFixed(j))
                }
                (None, Some(j)) if park[i] && !park[j] => (i, BlockReason::TargetBlocksPark(j)),
                (None, Some(j)) if park[j] && !park[i] => (j, BlockReason::TargetBlocksPark(i)),
                (None, Some(j)) if stands[j] && !stands[i] => {
                    (i, BlockReason::TargetOverlapsTarget(j))
                }
                (None, Some(j)) if stands[i] && !stands[j] => {
                    (j, BlockReason::TargetOverlapsTarget(i))
                }
                (None, Some(j)) => (i.max(j), BlockReason::TargetOverlapsTarget(i.min(j))),
                (None, None) => continue,
            };
            let winner = match reason {
                BlockReason::TargetBlocksPark(w) | BlockReason::TargetOverlapsTarget(w)
                    if w != loser =>
                {
                    Some(w)
                }
                _ => None,
            };
            changed.push(loser);
            if park[loser] {
                let only = folded_only[loser];
                if let Some(p) = clear_park(ctx, loser, bstart[loser].alpha_deg, beta, bstart, only)
                {
                    bstart[loser] = p;
                    continue;
                }
                // The park cannot move: the target beside it gives way instead.
                if let Some(w) = winner.filter(|&w| !park[w] && fixed_pose[w].is_none()) {
                    park[w] = true;
                    bstart[w] = fold_at(ctx, bstart[w].alpha_deg, beta);
                    status[w] = RobotStatus::Blocked(BlockReason::TargetBlocksPark(loser));
                    changed.push(w);
                    continue;
                }
                // Last resort: the robot's phase-A fold, clear of every fixed robot and fiducial
                // by construction; targets touching it give way on the next pass.
                if let Some(p) = fallback.map(|f| f[loser]).filter(|&p| {
                    p != bstart[loser]
                        && ctx.fiducial_clash(loser, p).is_none()
                        && ctx.neighbours.robots[loser]
                            .iter()
                            .all(|&j| fixed_pose[j].is_none_or(|q| !ctx.pair_clash(loser, p, j, q)))
                }) {
                    bstart[loser] = p;
                    continue;
                }
                // Nothing can give way (a fixed robot or a fiducial is in every fold).
                return Err(Unsettled(vec![loser]));
            }
            park[loser] = true;
            bstart[loser] = fold_at(ctx, bstart[loser].alpha_deg, beta);
            if matches!(status[loser], RobotStatus::Reached) {
                status[loser] = RobotStatus::Blocked(reason);
            }
        }
        if !any {
            break;
        }
    }
    Ok(changed)
}

/// Robots within `hops` neighbour steps of any robot in `seed`.
pub(crate) fn region(nb: &Neighbours, seed: &[usize], hops: usize) -> Vec<bool> {
    let mut inside = vec![false; nb.robots.len()];
    let mut frontier: Vec<usize> = seed.to_vec();
    for &s in seed {
        inside[s] = true;
    }
    for _ in 0..hops {
        let mut next = Vec::new();
        for &r in &frontier {
            for &j in &nb.robots[r] {
                if !inside[j] {
                    inside[j] = true;
                    next.push(j);
                }
            }
        }
        frontier = next;
    }
    inside
}
