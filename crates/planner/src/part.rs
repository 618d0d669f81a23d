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

use tessera_geometry::{Layout, Neighbours};

use crate::trajectory::{Plan, RobotTrajectory};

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
}
