//! Following a robot's navigation field in the end game, for a robot that no single leg
//! takes to its fold (or, in late moves, to its target).

use tessera_geometry::{Capsule, Disk, JointAngles};

use super::Search;
use crate::motion::{Motion, Route};
use crate::plan::sim::field::{CELL_DEG, Field, FieldSpec};

/// Most legs of a move along a robot's navigation field (when no single leg reaches a fold).
const MAX_PATH_LEGS: usize = 4;
/// Points of the route tried as the end of the next leg (evenly spaced back from its end).
const ROUTE_PROBES: usize = 8;
/// Weight of alpha away from the preferred fold alpha, relative to beta, in a field toward a
/// fold whose alpha is free (as the simulation's).
const FREE_ALPHA_WEIGHT: f64 = 0.25;
/// Routes of a leg along a navigation field: the fast ramps, then the straight line between
/// two points of the route (slow, but it keeps to the corridor).
const FIELD_ROUTES: [Route; 4] = [
    Route::Together,
    Route::BetaFirst,
    Route::AlphaFirst,
    Route::Straight,
];

impl Search<'_> {
    /// Robot `k`'s navigation field with everything else standing where it is: the grid
    /// route down it from where the robot stands, to its exact goal (exact alpha) or a fold.
    fn field_route(&mut self, k: usize) -> Option<Vec<JointAngles>> {
        let inp = self.inp;
        let r = self.cluster[k];
        let bits = |p: JointAngles| [p.alpha_deg.to_bits(), p.beta_deg.to_bits()];
        let key = (
            r,
            bits(self.poses[r]),
            inp.neighbours.robots[r]
                .iter()
                .map(|&j| bits(self.poses[j]))
                .collect(),
        );
        if let Some(route) = self.routes.get(&key) {
            return route.clone();
        }
        let obstacles: Vec<Capsule> = inp.neighbours.robots[r]
            .iter()
            .map(|&j| inp.bodies[j].capsule(self.poses[j]))
            .collect();
        let disks: Vec<Disk> = inp.neighbours.fiducials[r]
            .iter()
            .map(|&f| inp.fiducials[f])
            .collect();
        let (goal, exact) = (inp.goal[r], inp.exact_alpha[r]);
        let speed = [
            inp.limits.alpha.max_speed_deg_s,
            inp.limits.beta.max_speed_deg_s,
        ];
        let weight = if exact { 1.0 } else { FREE_ALPHA_WEIGHT };
        let spec = FieldSpec {
            body: &inp.bodies[r],
            obstacles: &obstacles,
            disks: &disks,
            ranges: &inp.ranges,
            goal_alpha_deg: goal.alpha_deg,
            alpha_weight_s_per_deg: weight / speed[0],
            exact_beta_deg: exact.then_some(goal.beta_deg),
            speed_deg_s: speed,
            cell_deg: CELL_DEG,
        };
        let route = Field::build(&spec).descend(self.poses[r]).map(|nodes| {
            let g = &inp.grid;
            let mut way: Vec<JointAngles> = nodes
                .iter()
                .map(|q| JointAngles::new(g.round_angle(q.alpha_deg), g.round_angle(q.beta_deg)))
                .collect();
            let last = way.last().copied().unwrap_or(self.poses[r]);
            way.push(if exact {
                goal
            } else {
                JointAngles::new(last.alpha_deg, goal.beta_deg)
            });
            way.dedup();
            way
        });
        self.routes.insert(key, route.clone());
        route
    }

    /// Fold cluster robot `k` along its navigation field ([`Self::field_route`]) in at most
    /// [`MAX_PATH_LEGS`] legs, each to the farthest point of the route a clear leg reaches.
    pub(super) fn fold_by_field(&mut self, k: usize, legs: &mut Vec<(usize, Motion)>) -> bool {
        let Some(way) = self.field_route(k) else {
            return false;
        };
        let r = self.cluster[k];
        let (mark, saved) = (legs.len(), self.poses[r]);
        let mut at = None::<usize>;
        for _ in 0..MAX_PATH_LEGS {
            let first = at.map_or(0, |i| i + 1);
            // The farthest point first, then every few points back to the next one (a leg
            // check is the costly part; the route is dense).
            let left = way.len() - first;
            let stride = left.div_ceil(ROUTE_PROBES).max(1);
            let probes = (first..way.len())
                .rev()
                .step_by(stride)
                .chain((stride > 1).then_some(first));
            let found = probes.into_iter().find_map(|j| {
                FIELD_ROUTES
                    .iter()
                    .find_map(|&route| self.leg(k, way[j], route).map(|m| (j, m)))
            });
            let Some((j, m)) = found else {
                break;
            };
            self.poses[r] = way[j];
            legs.push((k, m));
            if j + 1 == way.len() {
                return true;
            }
            at = Some(j);
        }
        legs.truncate(mark);
        self.poses[r] = saved;
        false
    }
}
