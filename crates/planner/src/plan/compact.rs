//! Overlapping the phases. The phases are planned separately and most robots are done with
//! each in a fraction of its length (SDSS-V: 99 % of robots within 2 s of a 2-5 s phase); the
//! phase ends when its slowest robot does. So instead of playing phase A, the middle turn and
//! phase B one after the other, phase B (played backwards) starts at the earliest time `S`
//! at which every robot's own sequence fits (its phase A, a rest, its middle turn, a rest, its
//! phase B) and every pair of neighbours is clear for the whole motion (continuous check with
//! the planner's margin). Each robot turns in its own gap, early or, if that touches a
//! neighbour, late. If no earlier `S` works, the phases are played one after the other.
//!
//! Used with both phase engines (Tessera MUST/WST: longest move 3.1-4.1 s instead of
//! 5.1-6.3 s played serially). Only the pairs whose relative motion differs from the phases'
//! own are checked ([`conflicts`]), so it costs little even at WST scale.

use rayon::prelude::*;
use tessera_geometry::JointAngles;

use crate::motion::collide::{Mover, first_contact, first_contact_disk};
use crate::motion::{AxisPath, Motion};
use crate::plan::fold::{Ctx, FoldMode};
use crate::plan::glue::{Timeline, glue, pause_ticks, waypoints};

/// Later starts of phase B tried after the earliest, ticks after it (0.1 s to 3.2 s).
const TRIES: [u32; 6] = [200, 400, 800, 1600, 3200, 6400];

/// The glued motions with phase B overlapped as far as is safe; `None` if the phases must be
/// played one after the other (the caller glues them so). A robot's middle turn (folded
/// robots cannot touch each other) goes in the window after every neighbour has finished
/// phase A and before any starts phase B.
pub(crate) fn compact(
    ctx: &Ctx<'_>,
    a: &[Motion],
    middle: &[Motion],
    b: &[Motion],
    fixed: &[Option<JointAngles>],
    mode: FoldMode,
) -> Option<Vec<Motion>> {
    let n = a.len();
    let p = pause_ticks(ctx);
    let tb = b.iter().map(Motion::end_tick).max().unwrap_or(0);
    let serial = Timeline::new(ctx, a, middle, b);
    let serial_start = serial.ta + serial.tm;
    // Latest end of phase A and longest phase B among each robot and its neighbours.
    let around = |i: usize, f: &dyn Fn(usize) -> u32| {
        ctx.neighbours.robots[i]
            .iter()
            .copied()
            .chain([i])
            .map(f)
            .max()
            .unwrap_or(0)
    };
    let a_near: Vec<u32> = (0..n).map(|i| around(i, &|j| a[j].end_tick())).collect();
    let b_near: Vec<u32> = (0..n).map(|i| around(i, &|j| b[j].end_tick())).collect();
    let earliest = (0..n)
        .filter(|&i| fixed[i].is_none())
        .map(|i| {
            let (ai, mi, bi) = (a[i].end_tick(), middle[i].end_tick(), b[i].end_tick());
            let need = if mi > 0 {
                i64::from(a_near[i] + 2 * p + mi + b_near[i])
            } else {
                i64::from(ai + p + bi)
            };
            need - i64::from(tb)
        })
        .max()
        .unwrap_or(0)
        .max(0) as u32;
    let starts = std::iter::once(earliest).chain(TRIES.iter().map(|d| earliest + d));
    for s in starts.take_while(|&s| s < serial_start) {
        let motions: Vec<Motion> = (0..n)
            .map(|i| {
                if fixed[i].is_some() {
                    split(&a[i], ctx)
                } else {
                    one(ctx, &a[i], &middle[i], &b[i], a_near[i] + p, s, tb)
                }
            })
            .collect();
        // When each robot's phase B starts moving, and when its middle turn ends (0: none).
        let b_moves: Vec<u32> = (0..n).map(|i| s + tb - b[i].end_tick()).collect();
        let turned: Vec<u32> = (0..n)
            .map(|i| {
                if fixed[i].is_none() && !middle[i].is_still() {
                    a_near[i] + p + middle[i].end_tick()
                } else {
                    0
                }
            })
            .collect();
        // Folded robots that may touch (a common fold) are checked whenever one turns.
        let turns_touch = mode != FoldMode::Private;
        // A robot is busy with phase A or its middle turn until `busy`.
        let busy: Vec<u32> = (0..n).map(|i| turned[i].max(a[i].end_tick())).collect();
        let needs_check = |i: usize, j: usize| {
            fixed[i].is_some()
                || fixed[j].is_some()
                || busy[i] > b_moves[j]
                || busy[j] > b_moves[i]
                || (turns_touch && (turned[i] > 0 || turned[j] > 0))
        };
        if conflicts(ctx, &motions, &needs_check).is_empty() {
            return Some(motions);
        }
    }
    None
}

fn split(m: &Motion, ctx: &Ctx<'_>) -> Motion {
    let mut m = m.clone();
    m.alpha.split_long(&ctx.cfg.grid);
    m.beta.split_long(&ctx.cfg.grid);
    m
}

/// A robot's motion: `a`, the middle turn `m` from tick `start_m`, `b` reversed so that it
/// ends at `s + tb`.
fn one(ctx: &Ctx<'_>, a: &Motion, m: &Motion, b: &Motion, start_m: u32, s: u32, tb: u32) -> Motion {
    let b_moves = s + tb - b.end_tick();
    let axis = |pa: &AxisPath, pm: &AxisPath, pb: &AxisPath| {
        let mut path = pa.clone();
        let push = |q: (u32, f64), path: &mut AxisPath| {
            if path.pts.last().is_none_or(|l| l.0 < q.0) {
                path.pts.push(q);
            }
        };
        if !m.is_still() {
            path.hold_until(start_m);
            for &(t, v) in &pm.pts {
                push((start_m + t, v), &mut path);
            }
        }
        path.hold_until(b_moves);
        for q in pb.reversed_into(s, tb) {
            push(q, &mut path);
        }
        path.simplify();
        path.split_long(&ctx.cfg.grid);
        path
    };
    Motion {
        alpha: axis(&a.alpha, &m.alpha, &b.alpha),
        beta: axis(&a.beta, &m.beta, &b.beta),
    }
}

/// Robots in a pair that comes within the margin, touch a fiducial, or have too many
/// waypoints. Only the pairs `needs_check` names are checked for contact: in the others,
/// neither robot holds a fixed pose and neither is still in phase A or its middle turn when
/// the other starts phase B, so their relative motion is that of phase A (both planned clear
/// for all time, resting at the end included), then of two folded robots (which cannot touch
/// in the private fold), then of phase B (both played back on one clock, resting before
/// included): clear by construction. The verifier checks the whole plan afterwards
/// regardless.
fn conflicts(
    ctx: &Ctx<'_>,
    motions: &[Motion],
    needs_check: &(dyn Fn(usize, usize) -> bool + Sync),
) -> Vec<usize> {
    let w = ctx.cfg.grid.max_waypoints_per_axis;
    let margin = ctx.cfg.margin_mm;
    let pairs: Vec<(usize, usize)> = ctx
        .neighbours
        .pairs()
        .filter(|&(i, j)| needs_check(i, j))
        .collect();
    let mut bad: Vec<usize> = pairs
        .par_iter()
        .filter(|&&(i, j)| {
            let (x, y) = (
                Mover::new(&ctx.bodies[i], &motions[i]),
                Mover::new(&ctx.bodies[j], &motions[j]),
            );
            let end = motions[i].end_tick().max(motions[j].end_tick());
            first_contact(&x, &y, 0, end, margin).is_some()
        })
        .flat_map(|&(i, j)| [i, j])
        .collect();
    for (i, m) in motions.iter().enumerate() {
        let x = Mover::new(&ctx.bodies[i], m);
        let fid = ctx.neighbours.fiducials[i]
            .iter()
            .any(|&f| first_contact_disk(&x, &ctx.fiducials[f], 0, m.end_tick(), margin).is_some());
        let wp = waypoints(m);
        if fid || wp[0] > w || wp[1] > w {
            bad.push(i);
        }
    }
    bad.sort_unstable();
    bad.dedup();
    bad
}

/// The serial plan (phases one after the other), as before compaction.
pub(crate) fn serial(
    ctx: &Ctx<'_>,
    a: &[Motion],
    middle: &[Motion],
    b: &[Motion],
    fixed: &[Option<JointAngles>],
) -> Vec<Motion> {
    let t = Timeline::new(ctx, a, middle, b);
    (0..a.len())
        .map(|i| {
            if fixed[i].is_some() {
                let mut m = a[i].clone();
                m.alpha.split_long(&ctx.cfg.grid);
                m.beta.split_long(&ctx.cfg.grid);
                m
            } else {
                glue(ctx, &a[i], &middle[i], &b[i], t)
            }
        })
        .collect()
}
