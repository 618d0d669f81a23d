//! Wraps across the alpha range end: a correction whose alpha target lies past an end of the
//! [0, 360] deg range is a full turn the other way (the hard stop sits at the seam).
//!
//! [`super::correction_moves`] tries, in order:
//!
//! * [`direct_wrap`] with the fold overlapping the turn, then half overlapping: the robot's
//!   own move with its neighbours still; beta folds only as far as the turn needs to clear the
//!   neighbours' arms and the fiducials where they stand ([`shallowest_fold`]), alpha turns at
//!   full speed, beta unfolds to its target. About 2.3 s;
//! * [`wrap_plan_around`]: the planner's collision-free via-fold move with every other robot
//!   fixed, on the part of the plane around the wraps. About 3 s;
//! * [`direct_wrap`] with fold, turn and unfold one after the other, for what the planner
//!   could not bring round. Up to ~3.8 s.
//!
//! Whatever the way, the independent verifier checks the merged plan; a flagged wrap holds.

use tessera_geometry::{Disk, JointAngles, Layout, Neighbours, Point2};

use super::correct::{CorrectionConfig, axis_move};
use crate::config::{PlanRequest, PlannerConfig, RobotStatus};
use crate::error::PlanError;
use crate::limits::WireGrid;
use crate::part::Part;
use crate::trajectory::{AxisTrajectory, Plan, RobotTrajectory, Waypoint};

/// Clearance kept beyond the exact shapes by [`direct_wrap`], mm: the neighbours' own small
/// corrections in the same iteration (microns) and the verifier's exactness.
pub const DIRECT_WRAP_MARGIN_MM: f64 = 0.008;

/// Beta step of the search for the shallowest fold, deg.
const FOLD_SEARCH_STEP_DEG: f64 = 1.0;

/// Radius around robot `r`'s centre that its beta arm's capsule reaches at beta `beta_deg`,
/// whatever alpha: what a full alpha turn at that beta sweeps.
fn swept_radius_mm(layout: &Layout, r: usize, beta_deg: f64) -> f64 {
    let cal = &layout.robots[r].calibration;
    let c = layout
        .instrument
        .beta_capsule(cal, JointAngles::new(0.0, beta_deg));
    c.a.distance(cal.centre_mm).max(c.b.distance(cal.centre_mm)) + c.radius_mm
}

/// The shallowest beta, at or above `from_beta` (towards the fold), at which a full alpha
/// turn of robot `r` clears every neighbour where it stands (`current`) and every fiducial by
/// `margin_mm`; `None` if even the fold does not.
pub fn shallowest_fold(
    layout: &Layout,
    nb: &Neighbours,
    current: &[JointAngles],
    r: usize,
    from_beta: f64,
    margin_mm: f64,
) -> Option<f64> {
    let centre: Point2 = layout.robots.get(r)?.calibration.centre_mm;
    let ins = &layout.instrument;
    let mut room = f64::INFINITY;
    for &j in nb.robots.get(r)? {
        let cap = ins.beta_capsule(&layout.robots.get(j)?.calibration, *current.get(j)?);
        room = room.min(cap.clearance_to_disk(&Disk {
            centre,
            radius_mm: 0.0,
        }));
    }
    for &f in nb.fiducials.get(r)? {
        let d = &layout.fiducials.get(f)?.keepout;
        room = room.min(d.centre.distance(centre) - d.radius_mm);
    }
    let top = ins.joint_ranges.beta_max_deg;
    let mut b = from_beta.clamp(ins.joint_ranges.beta_min_deg, top);
    loop {
        if swept_radius_mm(layout, r, b) + margin_mm <= room {
            return Some(b);
        }
        if b >= top {
            return None;
        }
        b = (b + FOLD_SEARCH_STEP_DEG).min(top);
    }
}

/// Appends holds at `angle` until `until_s` to `points` (the last point's time or 0), in
/// steps the wire grid can hold.
fn hold_until(points: &mut Vec<Waypoint>, angle: f64, until_s: f64, grid: &WireGrid) {
    let max_dt = 0.9 * grid.seconds(grid.max_step_ticks);
    let mut t = points.last().map_or(0.0, |w| w.time_s);
    while until_s - t > 1e-9 {
        t = grid.round_time((t + max_dt).min(until_s));
        points.push(Waypoint {
            time_s: t,
            angle_deg: grid.round_angle(angle),
        });
    }
}

/// `axis`'s waypoints shifted by `t0` appended to `points`.
fn append_shifted(points: &mut Vec<Waypoint>, axis: &AxisTrajectory, t0: f64, grid: &WireGrid) {
    points.extend(axis.waypoints.iter().map(|w| Waypoint {
        time_s: grid.round_time(w.time_s + t0),
        angle_deg: w.angle_deg,
    }));
}

/// Robot `r`'s wrap from `from` to `to` as its own move among still neighbours: fold to the
/// shallowest clear beta ([`shallowest_fold`]), turn alpha, unfold; each phase ramped inside
/// `cfg.limits` with the corrections' slow final approach. `overlap` (0-1) is the fraction
/// of the fold that runs during the start of the turn, and of the unfold during its end
/// (often clear: the obstacles are rarely right beside the arm's start, which is also its
/// end one turn later); 0 is one after the other. `None` when even the full fold is not clear (then [`wrap_plan`]).
/// Either way only the verifier says the move is safe.
pub fn direct_wrap(
    layout: &Layout,
    nb: &Neighbours,
    current: &[JointAngles],
    r: usize,
    to: JointAngles,
    cfg: &CorrectionConfig,
    overlap: f64,
) -> Option<RobotTrajectory> {
    let from = *current.get(r)?;
    let fold = shallowest_fold(
        layout,
        nb,
        current,
        r,
        from.beta_deg.max(to.beta_deg),
        DIRECT_WRAP_MARGIN_MM,
    )?;
    let grid = WireGrid::default();
    let straight = CorrectionConfig {
        overshoot_deg: 0.0,
        ..*cfg
    };
    let (fold_in, _) = axis_move(from.beta_deg, fold, 0.0, &straight, &cfg.limits.beta, &grid);
    let (turn, _) = axis_move(
        from.alpha_deg,
        to.alpha_deg,
        0.0,
        &straight,
        &cfg.limits.alpha,
        &grid,
    );
    let (fold_out, _) = axis_move(fold, to.beta_deg, 0.0, &straight, &cfg.limits.beta, &grid);
    let end = |a: &AxisTrajectory| a.waypoints.last().map_or(0.0, |w| w.time_s);
    let (t_in, t_turn, t_out) = (end(&fold_in), end(&turn), end(&fold_out));
    // When the turn starts, and when the unfold starts.
    let f = overlap.clamp(0.0, 1.0);
    let turn_at = grid.round_time(t_in * (1.0 - f));
    let out_at = grid.round_time((turn_at + t_turn - t_out * f).max(t_in));
    let mut beta = fold_in.waypoints.clone();
    hold_until(&mut beta, fold, out_at, &grid);
    append_shifted(&mut beta, &fold_out, out_at, &grid);
    let mut alpha = Vec::new();
    hold_until(&mut alpha, from.alpha_deg, turn_at, &grid);
    append_shifted(&mut alpha, &turn, turn_at, &grid);
    Some(RobotTrajectory {
        robot: r,
        alpha: AxisTrajectory {
            start_deg: grid.round_angle(from.alpha_deg),
            waypoints: alpha,
        },
        beta: AxisTrajectory {
            start_deg: grid.round_angle(from.beta_deg),
            waypoints: beta,
        },
    })
}

/// [`wrap_plan`] on the part of the plane around the wraps ([`Part`]): the planner's cost is
/// the few wrapping robots' and their neighbours', not the plane's. Same result shape: a plan
/// for every robot of the plane (the others hold) and the robots it could not bring round.
pub fn wrap_plan_around(
    layout: &Layout,
    nb: &Neighbours,
    current: &[JointAngles],
    wraps: &[(usize, JointAngles)],
    disabled: &[bool],
    cfg: &PlannerConfig,
) -> Result<(Plan, Vec<(usize, String)>), PlanError> {
    let robots: Vec<usize> = wraps.iter().map(|w| w.0).collect();
    let part = Part::around(layout, nb, &robots);
    let local = |r: usize| part.robots.binary_search(&r).ok();
    let local_wraps: Vec<(usize, JointAngles)> = wraps
        .iter()
        .filter_map(|&(r, to)| local(r).map(|i| (i, to)))
        .collect();
    let (p, blocked) = wrap_plan(
        &part.layout,
        &part.pick(current),
        &local_wraps,
        &part.pick(disabled),
        cfg,
    )?;
    let mut plan = Plan::hold(current).quantize(&WireGrid::default());
    for (i, t) in p.trajectories.into_iter().enumerate() {
        let r = part.robots[i];
        plan.trajectories[r] = RobotTrajectory { robot: r, ..t };
    }
    let blocked = blocked
        .into_iter()
        .map(|(i, why)| (part.robots[i], why))
        .collect();
    Ok((plan, blocked))
}

/// Plans the wraps `(robot, to)` with the planner (collision-free, like a blind move) while
/// every other robot is a fixed obstacle where it stands. Returns the plan and the robots the
/// planner could not bring to their wrapped pose (they hold, with the reason).
pub fn wrap_plan(
    layout: &Layout,
    current: &[JointAngles],
    wraps: &[(usize, JointAngles)],
    disabled: &[bool],
    cfg: &PlannerConfig,
) -> Result<(Plan, Vec<(usize, String)>), PlanError> {
    let n = current.len();
    let mut targets: Vec<Option<JointAngles>> = vec![None; n];
    let mut fixed = vec![true; n];
    for &(r, to) in wraps {
        if let (Some(t), Some(f)) = (targets.get_mut(r), fixed.get_mut(r))
            && !disabled.get(r).copied().unwrap_or(true)
        {
            *t = Some(to);
            *f = false;
        }
    }
    // The planner refuses to start from any contact in the model, anywhere on the plane. A
    // contact between robots that are neither a wrapping robot nor one of its neighbours or
    // their neighbours has nothing to do with the wraps: those robots are planned as folded
    // obstacles (their real trajectories hold, below) and the planner is asked again.
    let nb = layout.neighbours();
    let mut near = vec![false; n];
    for &(r, _) in wraps {
        for &a in std::iter::once(&r).chain(&nb.robots[r]) {
            for &b in std::iter::once(&a).chain(&nb.robots[a]) {
                if let Some(x) = near.get_mut(b) {
                    *x = true;
                }
            }
        }
    }
    let fold = layout.instrument.joint_ranges.beta_max_deg;
    let mut start = current.to_vec();
    let mut tries = 0;
    let out = loop {
        let req = PlanRequest {
            current: start.clone(),
            targets: targets.clone(),
            disabled: fixed.clone(),
        };
        match crate::plan(layout, &req, cfg) {
            Err(e @ PlanError::StartInContact { .. }) if tries < 16 => {
                tries += 1;
                let PlanError::StartInContact { robot, other, .. } = &e else {
                    return Err(e);
                };
                let other = other
                    .strip_prefix("robot ")
                    .and_then(|x| x.parse::<usize>().ok());
                let pair: Vec<usize> = std::iter::once(*robot).chain(other).collect();
                if pair.iter().any(|r| near.get(*r).copied().unwrap_or(true)) {
                    return Err(e);
                }
                for r in pair {
                    if let Some(p) = start.get_mut(r) {
                        p.beta_deg = fold;
                    }
                }
            }
            x => break x?,
        }
    };
    let mut blocked = Vec::new();
    let mut plan = Plan::hold(current);
    for &(r, _) in wraps {
        match (out.status.get(r), out.plan.trajectories.get(r)) {
            (Some(RobotStatus::Blocked(why)), _) => {
                blocked.push((r, format!("wrap across the alpha range end blocked: {why}")));
            }
            (_, Some(t)) => {
                if let Some(slot) = plan.trajectories.get_mut(r) {
                    *slot = t.clone();
                }
            }
            _ => {}
        }
    }
    Ok((plan, blocked))
}

/// `small` with the trajectories of `robots` taken from `wraps` (both plans cover every robot).
pub fn merge_wraps(small: &Plan, wraps: &Plan, robots: &[usize]) -> Plan {
    let mut out = small.clone();
    for &r in robots {
        if let (Some(o), Some(w)) = (out.trajectories.get_mut(r), wraps.trajectories.get(r)) {
            *o = w.clone();
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::verify::{VerificationReport, VerifyConfig, verify};
    use tessera_geometry::InstrumentConfig;

    /// Robot 30 of a module (an inner one) wraps from just above 0 deg to just below 360 deg.
    fn wrap_case(neighbour_beta: f64) -> (Layout, Vec<JointAngles>, JointAngles, usize) {
        let l = Layout::module(InstrumentConfig::tessera()).unwrap();
        let nb = l.neighbours();
        let r = 30;
        let mut cur = vec![JointAngles::new(180.0, 180.0); l.robots.len()];
        for &j in &nb.robots[r] {
            // Every neighbour's arm points at robot r.
            let c = l.robots[j].calibration;
            let towards = (l.robots[r].calibration.centre_mm - c.centre_mm).angle_deg();
            cur[j] = JointAngles::new(
                (towards - c.alpha_zero_deg).rem_euclid(360.0),
                neighbour_beta,
            );
        }
        cur[r] = JointAngles::new(0.5, 60.0);
        (l, cur, JointAngles::new(359.0, 62.0), r)
    }

    /// The verifier's report on `t` with every other robot holding at `cur`.
    fn verify_alone(l: &Layout, cur: &[JointAngles], t: RobotTrajectory) -> VerificationReport {
        let mut plan = Plan::hold(cur).quantize(&WireGrid::default());
        let r = t.robot;
        plan.trajectories[r] = t;
        verify(
            l,
            &plan,
            cur,
            &vec![false; cur.len()],
            &VerifyConfig::default(),
        )
    }

    #[test]
    fn folded_neighbours_need_no_fold_and_the_wrap_verifies() {
        let (l, cur, to, r) = wrap_case(180.0);
        let nb = l.neighbours();
        let fold = shallowest_fold(&l, &nb, &cur, r, 62.0, DIRECT_WRAP_MARGIN_MM).unwrap();
        assert_eq!(fold, 62.0);
        let t = direct_wrap(&l, &nb, &cur, r, to, &CorrectionConfig::default(), 0.0).unwrap();
        let end = t.alpha.waypoints.last().unwrap().time_s;
        assert!(end < 2.6, "a bare turn: {end} s");
        let last = t.alpha.waypoints.last().unwrap().angle_deg;
        assert!((last - 359.0).abs() < 1e-3);
        let rep = verify_alone(&l, &cur, t);
        assert!(rep.is_clean(), "{:?}", rep.findings);
    }

    #[test]
    fn reaching_neighbours_make_it_fold_deeper_and_still_verify() {
        let mut deeper = 0;
        for nb_beta in [20.0, 60.0, 90.0, 120.0, 150.0] {
            let (l, cur, to, r) = wrap_case(nb_beta);
            let nb = l.neighbours();
            let Some(fold) = shallowest_fold(&l, &nb, &cur, r, 62.0, DIRECT_WRAP_MARGIN_MM) else {
                // No clear turn at any fold: the planner's job.
                assert!(
                    direct_wrap(&l, &nb, &cur, r, to, &CorrectionConfig::default(), 0.0).is_none()
                );
                continue;
            };
            if fold > 62.0 {
                deeper += 1;
            }
            let t = direct_wrap(&l, &nb, &cur, r, to, &CorrectionConfig::default(), 0.0).unwrap();
            let rep = verify_alone(&l, &cur, t);
            assert!(rep.is_clean(), "beta {nb_beta}: {:?}", rep.findings);
        }
        assert!(deeper > 0, "no case needed a deeper fold");
    }
}
