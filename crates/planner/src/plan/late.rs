//! A last chance for robots that lost their target (they could not extend to it during
//! phase B, or could not retract and stopped on the way): once the whole plan is over and
//! every robot stands still, a group of them is taken to their targets by the end-game search
//! ([`crate::plan::sim::untangle`]: one robot at a time, ramped legs, moving aside where needed),
//! checked continuously against everything standing still. It costs time only when used.

use tessera_geometry::JointAngles;

use crate::config::{BlockReason, RobotStatus};
use crate::motion::Motion;
use crate::plan::fold::Ctx;
use crate::plan::glue::pause_ticks;
use crate::plan::sim::{groups_of, untangle};

/// Extend `motions` so that robots that lost their target reach it after the plan, where the
/// search finds a way; their status becomes `Reached`. Returns how many did.
pub(crate) fn reach_late(
    ctx: &Ctx<'_>,
    motions: &mut [Motion],
    targets: &[Option<JointAngles>],
    frozen: &[bool],
    status: &mut [RobotStatus],
) -> usize {
    let n = motions.len();
    let late: Vec<usize> = (0..n)
        .filter(|&i| {
            !frozen[i]
                && targets[i].is_some()
                && matches!(
                    status[i],
                    RobotStatus::Blocked(BlockReason::CannotExtend | BlockReason::CannotRetract)
                )
        })
        .collect();
    if late.is_empty() {
        return 0;
    }
    let ends: Vec<JointAngles> = motions.iter().map(Motion::end).collect();
    let w = ctx.cfg.grid.max_waypoints_per_axis;
    let inp = ctx.phase_input(
        ends.clone(),
        (0..n).map(|i| targets[i].unwrap_or(ends[i])).collect(),
        frozen.to_vec(),
        vec![None; n],
        vec![Vec::new(); n],
        vec![true; n],
        vec![[w, w]; n],
    );
    let mut reached = 0;
    // Groups cannot touch each other, so they can all move from the same tick.
    let start = motions.iter().map(Motion::end_tick).max().unwrap_or(0) + pause_ticks(ctx);
    for group in groups_of(&ctx.neighbours, &late) {
        if let Some(found) = untangle(&inp, &group, &[], motions, start) {
            for (r, m) in found {
                motions[r] = m;
                if group.contains(&r) {
                    status[r] = RobotStatus::Reached;
                    reached += 1;
                }
            }
        }
    }
    reached
}
