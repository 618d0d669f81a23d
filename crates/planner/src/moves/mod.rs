//! The reconfiguration loop's moves between camera images: corrections of a fraction of a
//! degree, and wraps across the alpha range end, all verified before they are returned.
//!
//! The loop decides what to correct and when (`tessera-host`); this module makes the
//! trajectories: small corrections as short ramped moves with a unidirectional final approach
//! ([`correct`]), wraps as the robot's own shallow-fold turn or the planner's via-fold move
//! ([`wrap`]), both on the ramps of [`ramp`]. [`correction_moves`] puts them together and
//! gates the result with the independent verifier ([`crate::verify()`]) on the part of the
//! plane the moves touch ([`Part`]): a robot it flags holds.

pub mod correct;
pub mod ramp;
pub mod wrap;

use tessera_geometry::{JointAngles, Layout, Neighbours};

use crate::config::PlannerConfig;
use crate::part::Part;
use crate::trajectory::{AxisTrajectory, Plan, RobotTrajectory};
use crate::verify::VerifyConfig;
pub use correct::{
    CorrectionConfig, WRAP_TRAVEL_DEG, correction_plan, correction_plan_among, is_wrap,
};

/// One correction iteration's moves.
#[derive(Debug, Clone, Copy)]
pub struct CorrectionRequest<'a> {
    /// The loop's working model of the plane (calibration with the learned offsets): the
    /// moves are made and verified on it.
    pub model: &'a Layout,
    /// The layout the blind move was planned on: wraps are planned on it first (the learned
    /// offsets shift whole robots and can show contacts the real arms do not have, which the
    /// planner refuses to start from).
    pub nominal: &'a Layout,
    /// The layout's neighbour lists.
    pub neighbours: &'a Neighbours,
    /// Where every robot is.
    pub current: &'a [JointAngles],
    /// `(robot, joints)` to move to; a move of more than [`WRAP_TRAVEL_DEG`] of alpha is a wrap.
    pub moves: &'a [(usize, JointAngles)],
    /// Robots out of the loop: fixed obstacles.
    pub disabled: &'a [bool],
}

/// The verified plan of one correction iteration.
#[derive(Debug, Clone, PartialEq)]
pub struct CorrectionPlan {
    /// Every robot's trajectory (robots without a move hold).
    pub plan: Plan,
    /// Robots whose move the verifier held (they keep their pose; retried next iteration).
    pub held: Vec<usize>,
    /// Wraps that are in the plan.
    pub wraps: usize,
    /// Wraps no way could bring round, with the reason (they hold).
    pub blocked: Vec<(usize, String)>,
}

/// The plan of one correction iteration: small corrections as short verified trajectories
/// (robots the verifier flags hold), wraps across the alpha range end first as the robot's own
/// shallow-fold turn with the fold overlapping the turn, then half overlapping, then planned by
/// the planner with every other robot still, and last as fold, turn, unfold one after the
/// other; everything merged and verified together. `last_dir` is each robot's last approach
/// direction per axis (updated for the corrections).
pub fn correction_moves(
    req: &CorrectionRequest<'_>,
    last_dir: &mut [[f64; 2]],
    cfg: &CorrectionConfig,
    planner: &PlannerConfig,
) -> CorrectionPlan {
    let (model, nb, current, disabled) = (req.model, req.neighbours, req.current, req.disabled);
    let (wraps, small): (Vec<_>, Vec<_>) = req
        .moves
        .iter()
        .copied()
        .partition(|(r, j)| is_wrap(current[*r], *j));
    let (plan, held) = correction_plan_among(model, nb, current, &small, last_dir, disabled, cfg);
    let mut out = CorrectionPlan {
        plan,
        held,
        wraps: 0,
        blocked: Vec::new(),
    };
    if !wraps.is_empty() {
        add_wraps(req, &wraps, cfg, planner, &mut out);
    }
    gate(req, &wraps, &mut out);
    out
}

/// Adds the wraps to `out` (see [`correction_moves`]).
fn add_wraps(
    req: &CorrectionRequest<'_>,
    wraps: &[(usize, JointAngles)],
    cfg: &CorrectionConfig,
    planner: &PlannerConfig,
    out: &mut CorrectionPlan,
) {
    let (model, nb, current, disabled) = (req.model, req.neighbours, req.current, req.disabled);
    let plan = std::mem::replace(
        &mut out.plan,
        Plan {
            trajectories: Vec::new(),
        },
    );
    // Each wrap first as the robot's own shallow-fold turn with the fold overlapping the
    // turn (~2.3 s), then half overlapping; those the verifier flags, or that no fold
    // clears, go to the planner (~3.5 s); those it cannot bring round get a last try as
    // fold, turn, unfold one after the other.
    let (mut plan, direct, wraps) = direct_wraps(req, plan, wraps, cfg, &[1.0, 0.5]);
    if wraps.is_empty() {
        out.plan = plan;
        out.wraps = direct;
        return;
    }
    let wrap = wrap::wrap_plan_around(req.nominal, nb, current, &wraps, disabled, planner)
        .or_else(|_| wrap::wrap_plan_around(model, nb, current, &wraps, disabled, planner));
    let (wplan, blocked) = match wrap {
        Ok(x) => x,
        Err(e) => (
            Plan::hold(current),
            wraps
                .iter()
                .map(|w| (w.0, format!("wrap across the alpha range end: {e}")))
                .collect(),
        ),
    };
    let blocked_wraps: Vec<(usize, JointAngles)> = wraps
        .iter()
        .filter(|w| blocked.iter().any(|b| b.0 == w.0))
        .copied()
        .collect();
    let (p, sequential, still) = direct_wraps(req, plan, &blocked_wraps, cfg, &[0.0]);
    plan = p;
    for (r, why) in blocked {
        if still.iter().any(|w| w.0 == r) {
            out.blocked.push((r, why));
        }
    }
    let direct = direct + sequential;
    let mut ok: Vec<usize> = wraps
        .iter()
        .map(|w| w.0)
        .filter(|r| {
            !out.blocked.iter().any(|b| b.0 == *r) && !blocked_wraps.iter().any(|b| b.0 == *r)
        })
        .collect();
    // The wraps were planned around still neighbours; with the small corrections in, the
    // verifier has the last word (a flagged wrap holds and is retried next iteration).
    let vcfg = VerifyConfig::default();
    let mut plan_has_wraps = false;
    for _ in 0..3 {
        if ok.is_empty() {
            break;
        }
        let merged = wrap::merge_wraps(&plan, &wplan, &ok);
        let involved = Part::around(model, nb, &ok).flagged(&merged, current, disabled, &vcfg);
        if !ok.iter().any(|r| involved.contains(r)) {
            plan = merged;
            plan_has_wraps = true;
            break;
        }
        for r in ok.iter().filter(|r| involved.contains(r)) {
            out.held.push(*r);
        }
        ok.retain(|r| !involved.contains(r));
    }
    let wrapped = if plan_has_wraps { ok.len() } else { 0 };
    out.plan = plan;
    out.wraps = direct + wrapped;
}

/// `plan` with the wraps that [`wrap::direct_wrap`] can make, with each of `overlaps` in
/// turn, and the verifier passes; returns it, their count, and the wraps left.
fn direct_wraps(
    req: &CorrectionRequest<'_>,
    plan: Plan,
    wraps: &[(usize, JointAngles)],
    cfg: &CorrectionConfig,
    overlaps: &[f64],
) -> (Plan, usize, Vec<(usize, JointAngles)>) {
    if wraps.is_empty() {
        return (plan, 0, Vec::new());
    }
    let (model, nb, current, disabled) = (req.model, req.neighbours, req.current, req.disabled);
    let vcfg = VerifyConfig::default();
    let mut merged = plan.clone();
    let mut todo = wraps.to_vec();
    let mut kept = 0;
    for &overlap in overlaps {
        let mut tried = Vec::new();
        let mut rest = Vec::new();
        for &(r, to) in &todo {
            match wrap::direct_wrap(model, nb, current, r, to, cfg, overlap) {
                Some(t) => {
                    merged.trajectories[r] = t;
                    tried.push(r);
                }
                None => rest.push((r, to)),
            }
        }
        let flagged = if tried.is_empty() {
            Vec::new()
        } else {
            Part::around(model, nb, &tried).flagged(&merged, current, disabled, &vcfg)
        };
        // A finding names both robots of a contact; the part holds the tried wraps and their
        // neighbours, whose own pairs the small plan's verification already cleared, so
        // every finding has a tried wrap in it. Those wraps go back to holding.
        for &(r, to) in todo.iter().filter(|w| tried.contains(&w.0)) {
            if flagged.contains(&r) {
                merged.trajectories[r] = plan.trajectories[r].clone();
                rest.push((r, to));
            } else {
                kept += 1;
            }
        }
        todo = rest;
        if todo.is_empty() {
            break;
        }
    }
    (merged, kept, todo)
}

/// The last word before upload: the verifier on the part of the plane around every robot
/// that moves. Whatever it flags holds (a robot held at its start is clear of every robot
/// that holds too, and its moving neighbours are checked again); after three rounds, every
/// robot holds.
fn gate(req: &CorrectionRequest<'_>, wraps: &[(usize, JointAngles)], out: &mut CorrectionPlan) {
    let vcfg = VerifyConfig::default();
    for _ in 0..3 {
        let moving: Vec<usize> = out
            .plan
            .trajectories
            .iter()
            .filter(|t| t.moves())
            .map(|t| t.robot)
            .collect();
        if moving.is_empty() {
            return;
        }
        let part = Part::around(req.model, req.neighbours, &moving);
        let flagged = part.flagged(&out.plan, req.current, req.disabled, &vcfg);
        let flagged: Vec<usize> = flagged.into_iter().filter(|r| moving.contains(r)).collect();
        if flagged.is_empty() {
            return;
        }
        for r in flagged {
            out.plan.trajectories[r] = RobotTrajectory::hold(r, req.current[r])
                .quantize(&crate::limits::WireGrid::default());
            if wraps.iter().any(|w| w.0 == r) {
                out.wraps = out.wraps.saturating_sub(1);
            }
            if !out.held.contains(&r) {
                out.held.push(r);
            }
        }
    }
    for (r, t) in out.plan.trajectories.iter_mut().enumerate() {
        if t.moves() && !out.held.contains(&r) {
            out.held.push(r);
        }
        *t = RobotTrajectory::hold(r, req.current[r]).quantize(&crate::limits::WireGrid::default());
    }
    out.wraps = 0;
}

/// Direction (+1, -1 or 0) of the last move of each axis of a trajectory.
pub fn last_directions(t: &RobotTrajectory) -> [f64; 2] {
    let dir = |a: &AxisTrajectory| {
        let mut prev = a.start_deg;
        let mut d = 0.0;
        for w in &a.waypoints {
            if (w.angle_deg - prev).abs() > 1e-9 {
                d = (w.angle_deg - prev).signum();
            }
            prev = w.angle_deg;
        }
        d
    };
    [dir(&t.alpha), dir(&t.beta)]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::limits::WireGrid;
    use crate::verify::verify;
    use tessera_geometry::InstrumentConfig;

    /// A module with every robot folded at alpha 180 deg.
    fn folded_module() -> (Layout, Neighbours, Vec<JointAngles>) {
        let l = Layout::module(InstrumentConfig::tessera()).unwrap();
        let nb = l.neighbours();
        let cur = vec![JointAngles::new(180.0, 180.0); l.robots.len()];
        (l, nb, cur)
    }

    /// Alpha at which robot `r`'s arm points at robot `at`'s centre.
    fn alpha_towards(l: &Layout, r: usize, at: usize) -> f64 {
        let c = l.robots[r].calibration;
        let towards = (l.robots[at].calibration.centre_mm - c.centre_mm).angle_deg();
        (towards - c.alpha_zero_deg).rem_euclid(360.0)
    }

    #[test]
    fn corrections_made_for_the_loop_pass_the_verifier() {
        let (l, nb, cur) = folded_module();
        let n = cur.len();
        // The corrections of a loop iteration: a few hundredths of a degree, some reversed
        // (overshoot and come back), one robot's alpha tens of degrees.
        let mut moves: Vec<(usize, JointAngles)> = (0..n)
            .map(|r| {
                let s = if r % 2 == 0 { 1.0 } else { -1.0 };
                (r, JointAngles::new(180.0 + 0.04 * s, 180.0 - 0.03))
            })
            .collect();
        moves[7].1 = JointAngles::new(150.0, 179.0);
        let disabled = vec![false; n];
        let req = CorrectionRequest {
            model: &l,
            nominal: &l,
            neighbours: &nb,
            current: &cur,
            moves: &moves,
            disabled: &disabled,
        };
        let mut dirs = vec![[1.0, 1.0]; n];
        let out = correction_moves(
            &req,
            &mut dirs,
            &CorrectionConfig::default(),
            &PlannerConfig::default(),
        );
        assert!(out.held.is_empty() && out.blocked.is_empty(), "{out:?}");
        assert_eq!(out.wraps, 0);
        // The whole plane, not the parts the moves were checked on, on the wire grid.
        let rep = verify(&l, &out.plan, &cur, &disabled, &VerifyConfig::default());
        assert!(rep.is_clean(), "{:?}", rep.findings);
        assert!(out.plan.to_wire(&WireGrid::default()).is_ok());
        for (r, to) in &moves {
            let end = out.plan.trajectories[*r].end();
            assert!(
                (end.alpha_deg - to.alpha_deg).abs() < 1e-3,
                "robot {r}: {end:?}"
            );
            assert!(
                (end.beta_deg - to.beta_deg).abs() < 1e-3,
                "robot {r}: {end:?}"
            );
        }
        // Reversed axes overshot and kept their approach direction; the others follow theirs.
        assert_eq!(dirs[1], [1.0, 1.0]);
        assert_eq!(dirs[0], [1.0, 1.0]);
        assert_eq!(dirs[7][0], 1.0);
    }

    #[test]
    fn a_colliding_correction_is_held_and_the_plan_stays_clean() {
        let (l, nb, mut cur) = folded_module();
        let n = cur.len();
        let (r, j) = (30, nb.robots[30][0]);
        // The neighbour stands half extended towards robot 30; robot 30, folded with its
        // alpha already pointing at the neighbour, is asked to unfold: the arms would overlap
        // (not a wrap: alpha stays).
        cur[j] = JointAngles::new(alpha_towards(&l, j, r), 60.0);
        cur[r].alpha_deg = alpha_towards(&l, r, j);
        let into = JointAngles::new(cur[r].alpha_deg, 0.0);
        let ok = JointAngles::new(180.05, 179.95);
        let moves = vec![(r, into), (5, ok)];
        let disabled = vec![false; n];
        let vcfg = VerifyConfig::default();
        // The move itself collides: the verifier rejects it.
        let mut raw = Plan::hold(&cur).quantize(&WireGrid::default());
        let cfg = CorrectionConfig::default();
        let grid = WireGrid::default();
        let lim = cfg.limits;
        raw.trajectories[r] = RobotTrajectory {
            robot: r,
            alpha: correct::axis_move(
                cur[r].alpha_deg,
                into.alpha_deg,
                0.0,
                &cfg,
                &lim.alpha,
                &grid,
            )
            .0,
            beta: correct::axis_move(180.0, into.beta_deg, 0.0, &cfg, &lim.beta, &grid).0,
        };
        let start = verify(&l, &Plan::hold(&cur), &cur, &disabled, &vcfg);
        assert!(start.is_clean(), "{:?}", start.findings);
        let rep = verify(&l, &raw, &cur, &disabled, &vcfg);
        assert!(rep.robots_involved().contains(&r), "{:?}", rep.findings);
        // Made for the loop, it is held; the other correction goes ahead.
        let req = CorrectionRequest {
            model: &l,
            nominal: &l,
            neighbours: &nb,
            current: &cur,
            moves: &moves,
            disabled: &disabled,
        };
        // The last word before upload holds it too, if anything before had let it through.
        let mut unchecked = CorrectionPlan {
            plan: raw,
            held: Vec::new(),
            wraps: 0,
            blocked: Vec::new(),
        };
        gate(&req, &[], &mut unchecked);
        assert_eq!(unchecked.held, vec![r]);
        assert!(verify(&l, &unchecked.plan, &cur, &disabled, &vcfg).is_clean());
        let mut dirs = vec![[0.0, 0.0]; n];
        let out = correction_moves(&req, &mut dirs, &cfg, &PlannerConfig::default());
        assert_eq!(out.held, vec![r]);
        assert!(!out.plan.trajectories[r].moves());
        assert_eq!(
            dirs[r],
            [0.0, 0.0],
            "a held robot keeps its approach direction"
        );
        assert!(out.plan.trajectories[5].moves());
        let rep = verify(&l, &out.plan, &cur, &disabled, &vcfg);
        assert!(rep.is_clean(), "{:?}", rep.findings);
    }
}
