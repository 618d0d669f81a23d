//! The plan: per robot, per axis, a start angle and timed waypoints.
//!
//! # Interpolation contract (what the firmware plays)
//!
//! An axis starts at `start_deg` at `t = 0` (the sync pulse). Between consecutive points of
//! `(0, start_deg), (t_1, a_1), ..., (t_n, a_n)` the joint angle is **linear in time**; after
//! `t_n` it holds `a_n`. Times strictly increase. This is the protocol crate's trajectory
//! encoding (start angle plus up to 50 waypoints per axis), and it is what the verifier checks
//! exactly. Plans returned by the planner are already on the wire grid (times whole 0.5 ms
//! ticks, angles whole 0.0005 deg units); [`Plan::quantize`] puts any plan there and
//! [`Plan::to_wire`] gives the integers.

pub mod file;
pub mod svg;

use serde::{Deserialize, Serialize};
use tessera_geometry::JointAngles;

use tessera_protocol::trajectory::{self as wire, TrajectoryUpload};
use tessera_protocol::{JointAngle, Ticks};

use crate::error::PlanError;
use crate::limits::WireGrid;

/// One timed waypoint of one axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Waypoint {
    /// Time after the sync pulse, s.
    pub time_s: f64,
    /// Joint angle reached at that time, deg.
    pub angle_deg: f64,
}

/// One axis: start angle at t = 0, then waypoints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AxisTrajectory {
    /// Joint angle at t = 0, deg.
    pub start_deg: f64,
    /// Waypoints after t = 0, strictly increasing in time.
    pub waypoints: Vec<Waypoint>,
}

impl AxisTrajectory {
    /// An axis that does not move.
    pub fn hold(angle_deg: f64) -> Self {
        Self {
            start_deg: angle_deg,
            waypoints: Vec::new(),
        }
    }

    /// Final angle.
    pub fn end_deg(&self) -> f64 {
        self.waypoints
            .last()
            .map_or(self.start_deg, |w| w.angle_deg)
    }

    /// Time of the last waypoint (0 if none).
    pub fn end_time_s(&self) -> f64 {
        self.waypoints.last().map_or(0.0, |w| w.time_s)
    }
}

/// Both axes of one robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotTrajectory {
    /// Robot index in the layout.
    pub robot: usize,
    /// Alpha axis.
    pub alpha: AxisTrajectory,
    /// Beta axis.
    pub beta: AxisTrajectory,
}

impl RobotTrajectory {
    /// A robot that holds `pose`.
    pub fn hold(robot: usize, pose: JointAngles) -> Self {
        Self {
            robot,
            alpha: AxisTrajectory::hold(pose.alpha_deg),
            beta: AxisTrajectory::hold(pose.beta_deg),
        }
    }

    /// Pose at t = 0.
    pub fn start(&self) -> JointAngles {
        JointAngles::new(self.alpha.start_deg, self.beta.start_deg)
    }

    /// Pose after the last waypoint.
    pub fn end(&self) -> JointAngles {
        JointAngles::new(self.alpha.end_deg(), self.beta.end_deg())
    }

    /// The trajectory on `grid` ([`Plan::quantize`]).
    pub fn quantize(&self, grid: &WireGrid) -> RobotTrajectory {
        RobotTrajectory {
            robot: self.robot,
            alpha: quantize_axis(&self.alpha, grid),
            beta: quantize_axis(&self.beta, grid),
        }
    }

    /// Whether either axis has a waypoint (a robot that holds has none).
    pub fn moves(&self) -> bool {
        !self.alpha.waypoints.is_empty() || !self.beta.waypoints.is_empty()
    }

    /// The protocol's upload of this trajectory into trajectory `slot`: the encoding of
    /// [`tessera_protocol::trajectory`], on the protocol's own grid ([`WireGrid::default`]).
    /// Fails if a time or angle is off that grid or the encoding refuses the trajectory.
    pub fn to_upload(&self, slot: u8) -> Result<TrajectoryUpload, PlanError> {
        let grid = WireGrid::default();
        let (a, b) = (
            wire_axis(&self.alpha, self.robot, &grid)?,
            wire_axis(&self.beta, self.robot, &grid)?,
        );
        let points = |w: &WireAxis| -> Vec<wire::Waypoint> {
            w.waypoints
                .iter()
                .map(|&(t, u)| wire::Waypoint {
                    t: Ticks(t),
                    angle: JointAngle(u),
                })
                .collect()
        };
        TrajectoryUpload::new(
            slot,
            JointAngle(a.start_units),
            &points(&a),
            JointAngle(b.start_units),
            &points(&b),
        )
        .map_err(|e| PlanError::Encoding {
            robot: self.robot,
            message: e.to_string(),
        })
    }
}

/// `a` with every time rounded to the tick and every angle to the angle unit; waypoints that
/// collapse onto the previous time are merged (the later angle is kept), and one at t = 0 is
/// dropped.
fn quantize_axis(a: &AxisTrajectory, grid: &WireGrid) -> AxisTrajectory {
    let mut wps: Vec<Waypoint> = Vec::with_capacity(a.waypoints.len());
    for w in &a.waypoints {
        let t = grid.round_time(w.time_s);
        let v = Waypoint {
            time_s: t,
            angle_deg: grid.round_angle(w.angle_deg),
        };
        match wps.last_mut() {
            Some(last) if (last.time_s - t).abs() < 0.5 * grid.tick_s => *last = v,
            _ if t < 0.5 * grid.tick_s => {}
            _ => wps.push(v),
        }
    }
    AxisTrajectory {
        start_deg: grid.round_angle(a.start_deg),
        waypoints: wps,
    }
}

/// One axis in wire integers on `grid`; fails if a value is not on it or does not fit.
fn wire_axis(a: &AxisTrajectory, robot: usize, grid: &WireGrid) -> Result<WireAxis, PlanError> {
    let off_grid = |message: String| PlanError::Encoding { robot, message };
    let units = |deg: f64| -> Result<i32, PlanError> {
        let u = deg / grid.angle_unit_deg;
        if (u - u.round()).abs() > 1e-6 || u.abs() > f64::from(i32::MAX) {
            return Err(off_grid(format!("angle {deg} deg is not on the wire grid")));
        }
        Ok(u.round() as i32)
    };
    let ticks = |s: f64| -> Result<u32, PlanError> {
        let u = s / grid.tick_s;
        if (u - u.round()).abs() > 1e-6 || !(0.0..=f64::from(u32::MAX)).contains(&u) {
            return Err(off_grid(format!("time {s} s is not a whole tick")));
        }
        Ok(u.round() as u32)
    };
    Ok(WireAxis {
        start_units: units(a.start_deg)?,
        waypoints: a
            .waypoints
            .iter()
            .map(|w| Ok((ticks(w.time_s)?, units(w.angle_deg)?)))
            .collect::<Result<_, PlanError>>()?,
    })
}

/// A plan for every robot of a layout; `trajectories[i].robot == i`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// One trajectory per robot, in robot order.
    pub trajectories: Vec<RobotTrajectory>,
}

/// One axis in wire integers: absolute ticks and angle units.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct WireAxis {
    /// Start angle, units.
    pub start_units: i32,
    /// `(tick, angle units)` of each waypoint, absolute.
    pub waypoints: Vec<(u32, i32)>,
}

impl Plan {
    /// Every robot holds its pose.
    pub fn hold(poses: &[JointAngles]) -> Self {
        Self {
            trajectories: poses
                .iter()
                .enumerate()
                .map(|(i, p)| RobotTrajectory::hold(i, *p))
                .collect(),
        }
    }

    /// Time of the last waypoint of any axis, s.
    pub fn duration_s(&self) -> f64 {
        self.trajectories
            .iter()
            .map(|t| t.alpha.end_time_s().max(t.beta.end_time_s()))
            .fold(0.0, f64::max)
    }

    /// Final poses.
    pub fn final_poses(&self) -> Vec<JointAngles> {
        self.trajectories.iter().map(RobotTrajectory::end).collect()
    }

    /// Most waypoints on any axis.
    pub fn max_waypoints(&self) -> usize {
        self.trajectories
            .iter()
            .map(|t| t.alpha.waypoints.len().max(t.beta.waypoints.len()))
            .max()
            .unwrap_or(0)
    }

    /// The plan with every time rounded to the tick and every angle to the angle unit. Waypoints
    /// that collapse onto the previous time are merged (the later angle is kept).
    pub fn quantize(&self, grid: &WireGrid) -> Plan {
        Plan {
            trajectories: self.trajectories.iter().map(|t| t.quantize(grid)).collect(),
        }
    }

    /// Wire integers of every robot's `(alpha, beta)`, for the protocol's trajectory upload.
    /// Fails if a value is not on the grid (quantize first) or does not fit.
    pub fn to_wire(&self, grid: &WireGrid) -> Result<Vec<(WireAxis, WireAxis)>, PlanError> {
        self.trajectories
            .iter()
            .map(|t| {
                Ok((
                    wire_axis(&t.alpha, t.robot, grid)?,
                    wire_axis(&t.beta, t.robot, grid)?,
                ))
            })
            .collect()
    }

    /// JSON text of the plan.
    pub fn to_json(&self) -> Result<String, PlanError> {
        serde_json::to_string(self).map_err(|e| PlanError::InvalidConfig(format!("plan JSON: {e}")))
    }

    /// Plan from JSON text (as written by [`Self::to_json`]).
    pub fn from_json(text: &str) -> Result<Self, PlanError> {
        let p: Plan = serde_json::from_str(text)
            .map_err(|e| PlanError::InvalidConfig(format!("plan JSON: {e}")))?;
        if let Some((i, _)) = p
            .trajectories
            .iter()
            .enumerate()
            .find(|(i, t)| t.robot != *i)
        {
            return Err(PlanError::InvalidConfig(format!(
                "plan JSON: trajectory {i} is not for robot {i}"
            )));
        }
        Ok(p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantize_rounds_and_merges() {
        let grid = WireGrid::default();
        let p = Plan {
            trajectories: vec![RobotTrajectory {
                robot: 0,
                alpha: AxisTrajectory {
                    start_deg: 10.00011,
                    waypoints: vec![
                        Waypoint {
                            time_s: 0.10002,
                            angle_deg: 12.00026,
                        },
                        Waypoint {
                            time_s: 0.10004,
                            angle_deg: 12.5,
                        },
                        Waypoint {
                            time_s: 0.2,
                            angle_deg: 13.0,
                        },
                    ],
                },
                beta: AxisTrajectory::hold(90.0),
            }],
        };
        let q = p.quantize(&grid);
        let a = &q.trajectories[0].alpha;
        assert_eq!(a.waypoints.len(), 2);
        assert!((a.start_deg - 10.0).abs() < 1e-12);
        assert!((a.waypoints[0].angle_deg - 12.5).abs() < 1e-12);
        let wire = q.to_wire(&grid).unwrap();
        assert_eq!(wire[0].0.start_units, 20_000);
        assert_eq!(wire[0].0.waypoints, vec![(200, 25_000), (400, 26_000)]);
        assert!(p.to_wire(&grid).is_err());
    }

    #[test]
    fn json_round_trip() {
        let p = Plan::hold(&[JointAngles::new(1.0, 2.0), JointAngles::new(3.0, 4.0)]);
        assert_eq!(Plan::from_json(&p.to_json().unwrap()).unwrap(), p);
        assert!(Plan::from_json("[").is_err());
    }
}
