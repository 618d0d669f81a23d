//! Findings a plan causes, on a model that may already show contacts.
//!
//! The reconfiguration loop verifies its moves on its working model of the plane: the
//! calibration with each robot moved to where the camera sees its fibre. That model knows each
//! arm only through its calibration (tens of um), so it can show two arms overlapping whose
//! fibres the camera sees well apart, before anything moves. [`new_findings`] keeps every
//! finding except such a pre-existing contact that the plan does not take deeper.

use tessera_geometry::{JointAngles, Layout};

use super::{Finding, Obstacle, VerificationReport};
use crate::trajectory::{AxisTrajectory, Plan, RobotTrajectory};

/// Slack on a contact the model already shows at the start: a plan may not take it deeper than
/// this, mm.
const PRE_EXISTING_SLACK_MM: f64 = 0.001;

/// The findings of `report` that the plan causes. The host's model knows each arm only through
/// its calibration (tens of um, and the learned offsets shift whole robots), so it can show two
/// arms overlapping whose fibres the camera sees well apart; a contact the model already shows
/// at the start is tolerated when no sampled instant of the plan takes it more than 1 um
/// deeper. Every other finding stands.
pub fn new_findings(
    report: &VerificationReport,
    layout: &Layout,
    plan: &Plan,
    current: &[JointAngles],
) -> Vec<Finding> {
    report
        .findings
        .iter()
        .filter(|f| {
            let Finding::Contact(c) = f else {
                return true;
            };
            let start = pair_clearance(layout, c.robot, c.other, |r| current.get(r).copied());
            if start.is_none_or(|s| s >= 0.0) {
                return true;
            }
            let start = start.unwrap_or(0.0);
            let worst = sample_times(plan, c.robot, c.other)
                .into_iter()
                .filter_map(|t| {
                    pair_clearance(layout, c.robot, c.other, |r| {
                        plan.trajectories.get(r).map(|x| pose_at(x, t))
                    })
                })
                .fold(start, f64::min);
            worst < start - PRE_EXISTING_SLACK_MM
        })
        .cloned()
        .collect()
}

fn pair_clearance(
    layout: &Layout,
    robot: usize,
    other: Obstacle,
    pose: impl Fn(usize) -> Option<JointAngles>,
) -> Option<f64> {
    let cap = layout.beta_capsule(robot, pose(robot)?).ok()?;
    match other {
        Obstacle::Robot(o) => Some(cap.clearance_to(&layout.beta_capsule(o, pose(o)?).ok()?)),
        Obstacle::Fiducial(f) => Some(cap.clearance_to_disk(&layout.fiducials.get(f)?.keepout)),
    }
}

/// Every waypoint time of the pair and 16 even instants of the plan.
fn sample_times(plan: &Plan, robot: usize, other: Obstacle) -> Vec<f64> {
    let d = plan.duration_s();
    let mut t: Vec<f64> = (0..=16).map(|i| d * f64::from(i) / 16.0).collect();
    let mut add = |r: usize| {
        if let Some(x) = plan.trajectories.get(r) {
            for w in x.alpha.waypoints.iter().chain(&x.beta.waypoints) {
                t.push(w.time_s);
            }
        }
    };
    add(robot);
    if let Obstacle::Robot(o) = other {
        add(o);
    }
    t
}

/// The pose of a trajectory at `t` (linear between waypoints, as the firmware plays it).
pub(crate) fn pose_at(t: &RobotTrajectory, time_s: f64) -> JointAngles {
    let axis = |a: &AxisTrajectory| {
        let (mut t0, mut a0) = (0.0, a.start_deg);
        for w in &a.waypoints {
            if time_s <= w.time_s {
                let f = if w.time_s > t0 {
                    (time_s - t0) / (w.time_s - t0)
                } else {
                    1.0
                };
                return a0 + (w.angle_deg - a0) * f.clamp(0.0, 1.0);
            }
            (t0, a0) = (w.time_s, w.angle_deg);
        }
        a0
    };
    JointAngles::new(axis(&t.alpha), axis(&t.beta))
}
