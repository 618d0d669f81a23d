//! A part of the focal plane: some robots and every robot within reach of them, re-indexed as
//! a layout of their own, so that planning or checking a change costs what the change is, not
//! what the plane is (32,004 robots on WST).
//!
//! Why it is exact for checking: a change to robot `r`'s trajectory can only create a finding
//! about `r` itself or about `r` and a robot (or fiducial) within reach of it, and those are
//! all in the part. Pairs of robots outside the change keep whatever verdict the last full
//! check gave them. For planning, the robots of the part that are not planned are fixed
//! obstacles where they stand; that is exact when they do stand still.

use std::collections::BTreeSet;

use tessera_geometry::{JointAngles, Layout, Neighbours};

use crate::trajectory::{Plan, RobotTrajectory};
use crate::verify::{Finding, VerifyConfig, new_findings, verify};

/// Robots of a plane, as a layout of their own.
#[derive(Debug, Clone)]
pub struct Part {
    /// The part's layout: its robots re-indexed `0..`, every fiducial of the plane.
    pub layout: Layout,
    /// Part index -> plane index, ascending.
    pub robots: Vec<usize>,
}

impl Part {
    /// `changed` and every robot within reach of one of them.
    pub fn around(layout: &Layout, nb: &Neighbours, changed: &[usize]) -> Self {
        let mut set = BTreeSet::new();
        for &r in changed {
            if r < layout.robots.len() {
                set.insert(r);
                set.extend(nb.robots[r].iter().copied());
            }
        }
        Self::of(layout, set.into_iter().collect())
    }

    /// Exactly `robots` (ascending, in range).
    pub(crate) fn of(layout: &Layout, robots: Vec<usize>) -> Self {
        let part_robots = robots
            .iter()
            .enumerate()
            .map(|(i, &r)| {
                let mut robot = layout.robots[r];
                robot.index = i;
                robot
            })
            .collect();
        Self {
            layout: Layout {
                name: format!("{} (part of {} robots)", layout.name, robots.len()),
                instrument: layout.instrument.clone(),
                robots: part_robots,
                fiducials: layout.fiducials.clone(),
                modules: Vec::new(),
            },
            robots,
        }
    }

    /// The part index of plane robot `r`.
    pub fn local(&self, r: usize) -> Option<usize> {
        self.robots.binary_search(&r).ok()
    }

    /// The part's entries of a per-robot vector of the plane.
    pub fn pick<T: Clone>(&self, plane: &[T]) -> Vec<T> {
        self.robots.iter().map(|&r| plane[r].clone()).collect()
    }

    /// The part's trajectories of a plane's plan, re-indexed.
    pub fn plan(&self, plane: &Plan) -> Plan {
        Plan {
            trajectories: self
                .robots
                .iter()
                .enumerate()
                .map(|(i, &r)| RobotTrajectory {
                    robot: i,
                    ..plane.trajectories[r].clone()
                })
                .collect(),
        }
    }

    /// `plane` with the trajectories of the part's plan `part` put in place.
    pub fn place(&self, part: &Plan, plane: &mut Plan) {
        for (i, t) in part.trajectories.iter().enumerate() {
            if let Some(slot) = self
                .robots
                .get(i)
                .and_then(|&r| plane.trajectories.get_mut(r))
            {
                *slot = RobotTrajectory {
                    robot: slot.robot,
                    ..t.clone()
                };
            }
        }
    }

    /// Verifies the part of `plan` (independent verifier) and returns the plane robots named
    /// by a finding the plan causes ([`crate::verify::new_findings`]), ascending.
    pub fn flagged(
        &self,
        plan: &Plan,
        current: &[JointAngles],
        disabled: &[bool],
        cfg: &VerifyConfig,
    ) -> Vec<usize> {
        let (p, c, d) = (self.plan(plan), self.pick(current), self.pick(disabled));
        let report = verify(&self.layout, &p, &c, &d, cfg);
        let mut out: Vec<usize> = new_findings(&report, &self.layout, &p, &c)
            .iter()
            .flat_map(Finding::robots)
            .filter_map(|i| self.robots.get(i).copied())
            .collect();
        out.sort_unstable();
        out.dedup();
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trajectory::{AxisTrajectory, Waypoint};
    use tessera_geometry::InstrumentConfig;

    #[test]
    fn a_part_finds_the_contact_a_full_check_finds() {
        let l = Layout::module(InstrumentConfig::tessera()).unwrap();
        let nb = l.neighbours();
        let n = l.robots.len();
        let cur = vec![JointAngles::new(180.0, 180.0); n];
        let mut plan = Plan::hold(&cur);
        // Robot 30 unfolds towards its first neighbour until the arms overlap.
        let (r, j) = (30, nb.robots[30][0]);
        let cr = l.robots[r].calibration;
        let towards = (l.robots[j].calibration.centre_mm - cr.centre_mm).angle_deg();
        let a = (towards - cr.alpha_zero_deg).rem_euclid(360.0);
        plan.trajectories[r] = RobotTrajectory {
            robot: r,
            alpha: AxisTrajectory {
                start_deg: 180.0,
                waypoints: vec![Waypoint {
                    time_s: 2.0,
                    angle_deg: a,
                }],
            },
            beta: AxisTrajectory {
                start_deg: 180.0,
                waypoints: vec![
                    Waypoint {
                        time_s: 2.0,
                        angle_deg: 180.0,
                    },
                    Waypoint {
                        time_s: 4.0,
                        angle_deg: 0.0,
                    },
                ],
            },
        };
        // The neighbour reaches out towards robot 30 too.
        let cj = l.robots[j].calibration;
        let back = (towards + 180.0 - cj.alpha_zero_deg).rem_euclid(360.0);
        let mut cur2 = cur.clone();
        cur2[j] = JointAngles::new(back, 0.0);
        plan.trajectories[j] = RobotTrajectory::hold(j, cur2[j]);
        let lax = VerifyConfig {
            limits: crate::limits::MotionLimits {
                alpha: crate::limits::AxisLimits {
                    max_speed_deg_s: 1e9,
                    max_accel_deg_s2: 1e9,
                    max_speed_step_deg_s: 1e9,
                },
                beta: crate::limits::AxisLimits {
                    max_speed_deg_s: 1e9,
                    max_accel_deg_s2: 1e9,
                    max_speed_step_deg_s: 1e9,
                },
            },
            grid: None,
            clearance_mm: 0.0,
        };
        let disabled = vec![false; n];
        let full = verify(&l, &plan, &cur2, &disabled, &lax);
        let mut full_robots = full.robots_involved();
        full_robots.sort_unstable();
        assert!(
            full_robots.contains(&r) && full_robots.contains(&j),
            "{full_robots:?}"
        );
        let part = Part::around(&l, &nb, &[r]);
        assert!(part.robots.len() < n);
        assert_eq!(part.flagged(&plan, &cur2, &disabled, &lax), full_robots);
        // A part around robots that did not change finds nothing.
        let far = (0..n)
            .find(|&x| x != r && !nb.robots[r].contains(&x) && !nb.robots[j].contains(&x) && x != j)
            .unwrap();
        let quiet = Part::around(&l, &nb, &[far]);
        assert!(quiet.flagged(&plan, &cur2, &disabled, &lax).is_empty());
    }
}
