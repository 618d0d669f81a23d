//! Putting the phases together: phase A, a rest, the middle turn of the folded robots, a rest,
//! phase B played backwards; and the waypoint accounting that keeps the result within the
//! firmware's limit per axis.

use tessera_geometry::JointAngles;

use crate::motion::collide::{Mover, first_contact_disk, first_contact_fixed};
use crate::motion::{AxisPath, Motion, Route, build_move};
use crate::plan::fold::Ctx;

/// Phase boundaries in ticks: phase A ends, the middle turn ends, phase B's span.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Timeline {
    /// Start of the middle turn (end of phase A plus a rest).
    pub(crate) ta: u32,
    /// Length of the middle turn plus a rest.
    pub(crate) tm: u32,
    /// Length of phase B.
    pub(crate) tb: u32,
}

impl Timeline {
    /// Boundaries of phases `a`, `middle`, `b`, with a rest ([`pause_ticks`]) between phases.
    pub(crate) fn new(ctx: &Ctx<'_>, a: &[Motion], middle: &[Motion], b: &[Motion]) -> Self {
        let pause = pause_ticks(ctx);
        let end = |m: &[Motion]| m.iter().map(Motion::end_tick).max().unwrap_or(0);
        Self {
            ta: end(a) + pause,
            tm: end(middle) + pause,
            tb: end(b),
        }
    }
}

/// A rest between two moves of one robot long enough that stopping from one and starting
/// the next are separate velocity steps, each within the acceleration limit, ticks.
pub(crate) fn pause_ticks(ctx: &Ctx<'_>) -> u32 {
    let lim = &ctx.cfg.limits;
    let pause_s = (lim.alpha.max_speed_step_deg_s / lim.alpha.max_accel_deg_s2)
        .max(lim.beta.max_speed_step_deg_s / lim.beta.max_accel_deg_s2);
    (pause_s / ctx.cfg.grid.tick_s).ceil() as u32 + 1
}

/// Waypoints per axis (alpha, beta) of a motion.
pub(crate) fn waypoints(m: &Motion) -> [usize; 2] {
    [m.alpha.pts.len() - 1, m.beta.pts.len() - 1]
}

/// One robot's whole motion: `a`, rest until `ta`, `middle`, rest, `b` reversed.
pub(crate) fn glue(ctx: &Ctx<'_>, a: &Motion, middle: &Motion, b: &Motion, t: Timeline) -> Motion {
    let axis = |pa: &AxisPath, pm: &AxisPath, pb: &AxisPath| {
        let mut p = pa.clone();
        p.hold_until(t.ta);
        let push = |q: (u32, f64), p: &mut AxisPath| {
            if p.pts.last().is_none_or(|l| l.0 != q.0) {
                p.pts.push(q);
            }
        };
        for &(tick, v) in &pm.pts {
            push((t.ta + tick, v), &mut p);
        }
        p.hold_until(t.ta + t.tm);
        for q in pb.reversed_into(t.ta + t.tm, t.tb) {
            push(q, &mut p);
        }
        p.simplify();
        p.split_long(&ctx.cfg.grid);
        p
    };
    Motion {
        alpha: axis(&a.alpha, &middle.alpha, &b.alpha),
        beta: axis(&a.beta, &middle.beta, &b.beta),
    }
}

/// The middle turn: each folded robot turns from its phase-A fold to its phase-B fold; robots
/// at `fixed` poses hold them.
pub(crate) fn middle_turns(
    ctx: &Ctx<'_>,
    a_end: &[JointAngles],
    b_end: &[JointAngles],
    fixed: &[Option<JointAngles>],
) -> Vec<Motion> {
    (0..a_end.len())
        .map(|i| match fixed[i] {
            Some(p) => Motion::hold(p),
            None => build_move(
                a_end[i],
                b_end[i],
                Route::Together,
                &ctx.cfg.limits,
                &ctx.cfg.grid,
            ),
        })
        .collect()
}

/// Robots whose middle turn touches a fixed neighbour or a fiducial (folded robots cannot
/// touch each other).
pub(crate) fn middle_conflicts(
    ctx: &Ctx<'_>,
    middle: &[Motion],
    fixed: &[Option<JointAngles>],
) -> Vec<usize> {
    (0..middle.len())
        .filter(|&i| fixed[i].is_none() && !middle[i].is_still())
        .filter(|&i| {
            let m = Mover::new(&ctx.bodies[i], &middle[i]);
            let end = middle[i].end_tick();
            ctx.neighbours.robots[i].iter().any(|&j| {
                fixed[j].is_some_and(|p| {
                    first_contact_fixed(&m, &ctx.bodies[j].capsule(p), 0, end, ctx.cfg.margin_mm)
                        .is_some()
                })
            }) || ctx.neighbours.fiducials[i].iter().any(|&f| {
                first_contact_disk(&m, &ctx.fiducials[f], 0, end, ctx.cfg.margin_mm).is_some()
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn waypoints_count_points_after_the_start() {
        let mut m = Motion::hold(JointAngles::new(10.0, 20.0));
        assert_eq!(waypoints(&m), [0, 0]);
        m.alpha.extend(&[(10, 11.0), (10, 12.0)]);
        assert_eq!(waypoints(&m), [2, 0]);
    }
}
