//! Continuous-time contact test of the verifier: interval bisection with exact Lipschitz
//! bounds.
//!
//! Between consecutive breakpoints (waypoint times of any of the four axes of a pair) every
//! joint angle is linear in time, so on that interval each capsule point moves at most at
//! `|w_alpha| (l_alpha + s) + |w_beta| s` (`s` its distance from the elbow, rates exact for the
//! interval) and the clearance `g(t)` between the two shapes is Lipschitz with `L` = the sum of
//! both robots' bounds. On `[a, b]`, if `g(m) - c > L (b - a) / 2` at the midpoint `m`, no
//! contact is possible there; otherwise split. Intervals are searched earliest first, so the
//! first contact found is the earliest to within [`RESOLUTION_S`]. A near-contact that cannot be
//! excluded at that resolution (possible overlap under `L x 1 us`, about 0.02 um here) is
//! reported too: the verifier never passes a plan it cannot prove clear.

use rayon::prelude::*;
use tessera_geometry::{Capsule, Disk, JointAngles, Layout, RobotCalibration, beta_capsule};

use super::{Contact, Obstacle};
use crate::trajectory::{AxisTrajectory, Plan, RobotTrajectory};

/// Time resolution of the bisection, s.
pub const RESOLUTION_S: f64 = 2e-6;

/// Angle of `a` at time `t` under the firmware contract.
fn angle_at(a: &AxisTrajectory, t: f64) -> f64 {
    let w = &a.waypoints;
    let k = w.partition_point(|p| p.time_s <= t);
    if k >= w.len() {
        return w.last().map_or(a.start_deg, |p| p.angle_deg);
    }
    let (t0, a0) = if k == 0 {
        (0.0, a.start_deg)
    } else {
        (w[k - 1].time_s, w[k - 1].angle_deg)
    };
    let (t1, a1) = (w[k].time_s, w[k].angle_deg);
    a0 + (a1 - a0) * ((t - t0) / (t1 - t0))
}

struct Arm<'a> {
    traj: &'a RobotTrajectory,
    cal: &'a RobotCalibration,
    layout: &'a Layout,
    /// Sorted, distinct waypoint times of both axes (from 0).
    times: Vec<f64>,
    /// Per interval `times[k]..times[k + 1]` (and the rest after the last): reach, speed.
    bounds: Vec<(f64, f64)>,
}

impl Arm<'_> {
    fn pose(&self, t: f64) -> JointAngles {
        JointAngles::new(angle_at(&self.traj.alpha, t), angle_at(&self.traj.beta, t))
    }

    fn capsule(&self, t: f64) -> Capsule {
        beta_capsule(&self.layout.instrument.beta_arm, self.cal, self.pose(t))
    }

    /// Point-speed bound on `[a, b]`, mm/s (angles are linear there).
    fn speed(&self, a: f64, b: f64) -> f64 {
        let (pa, pb) = (self.pose(a), self.pose(b));
        let wa = ((pb.alpha_deg - pa.alpha_deg) / (b - a)).abs().to_radians();
        let wb = ((pb.beta_deg - pa.beta_deg) / (b - a)).abs().to_radians();
        let s = self.cal.beta_arm_mm + self.layout.instrument.beta_arm.end_beyond_fibre_mm;
        wa * (self.cal.alpha_arm_mm + s) + wb * s
    }

    fn far_end(&self) -> f64 {
        self.cal.beta_arm_mm + self.layout.instrument.beta_arm.end_beyond_fibre_mm
    }

    /// Largest distance from the centre of any point of the shape while beta stays between
    /// the values it has at `a` and `b` (beta is linear on a breakpoint interval), mm.
    fn reach(&self, a: f64, b: f64) -> f64 {
        let z = self.cal.beta_zero_deg;
        let (x, y) = (
            angle_at(&self.traj.beta, a) + z,
            angle_at(&self.traj.beta, b) + z,
        );
        let (lo, hi) = (x.min(y), x.max(y));
        // Relative beta angle closest to 0 (mod 360) within [lo, hi].
        let k = (lo / 360.0).ceil() * 360.0;
        let near = if k <= hi {
            0.0
        } else {
            (lo - 360.0 * (lo / 360.0).round())
                .abs()
                .min((hi - 360.0 * (hi / 360.0).round()).abs())
        };
        let (la, l) = (self.cal.alpha_arm_mm, self.far_end());
        (la * la + l * l + 2.0 * la * l * near.to_radians().cos())
            .max(0.0)
            .sqrt()
            .max(la)
            + self.layout.instrument.beta_arm.radius_mm
    }
}

impl Arm<'_> {
    fn with_bounds(mut self) -> Self {
        let t = &self.times;
        let mut b: Vec<(f64, f64)> = t
            .windows(2)
            .map(|w| (self.reach(w[0], w[1]), self.speed(w[0], w[1])))
            .collect();
        let end = t.last().copied().unwrap_or(0.0);
        b.push((self.reach(end, end + 1.0), 0.0));
        self.bounds = b;
        self
    }

    /// Largest reach over the whole plan.
    fn max_reach(&self) -> f64 {
        self.bounds.iter().map(|b| b.0).fold(0.0, f64::max)
    }

    /// Reach and speed bounds on any interval lying inside one of this arm's own intervals
    /// (true of every interval between merged breakpoints), looked up by its midpoint.
    fn bound(&self, mid: f64) -> (f64, f64) {
        let k = self.times.partition_point(|&x| x <= mid).saturating_sub(1);
        self.bounds
            .get(k)
            .copied()
            .unwrap_or((f64::INFINITY, f64::INFINITY))
    }
}

fn sorted_times(t: &RobotTrajectory) -> Vec<f64> {
    let mut v: Vec<f64> = t
        .alpha
        .waypoints
        .iter()
        .chain(&t.beta.waypoints)
        .map(|w| w.time_s)
        .collect();
    v.push(0.0);
    v.sort_by(f64::total_cmp);
    v.dedup();
    v
}

fn merged(a: &[f64], b: &[f64]) -> Vec<f64> {
    let mut v = Vec::with_capacity(a.len() + b.len());
    let (mut i, mut j) = (0, 0);
    while i < a.len() || j < b.len() {
        let x = match (a.get(i), b.get(j)) {
            (Some(&x), Some(&y)) if x <= y => {
                i += 1;
                if x == y {
                    j += 1;
                }
                x
            }
            (_, Some(&y)) => {
                j += 1;
                y
            }
            (Some(&x), None) => {
                i += 1;
                x
            }
            (None, None) => break,
        };
        v.push(x);
    }
    v
}

/// Earliest time in the plan at which `gap(t) < clearance`, with `speed(a, b)` the Lipschitz
/// bound of `gap` on a breakpoint interval and `apart(a, b)` true when the shapes' reach disks
/// cannot meet on that interval (then it is skipped). Returns `(time, gap there)` and the smallest gap
/// evaluated.
fn search(
    times: &[f64],
    clearance: f64,
    gap: impl Fn(f64) -> f64,
    speed: impl Fn(f64, f64) -> f64,
    apart: impl Fn(f64, f64) -> bool,
) -> (Option<(f64, f64)>, f64) {
    let mut min_gap = f64::INFINITY;
    for w in times.windows(2) {
        let (a, b) = (w[0], w[1]);
        if apart(a, b) {
            continue;
        }
        let l = speed(a, b);
        let mut stack = vec![(a, b)];
        while let Some((lo, hi)) = stack.pop() {
            let m = 0.5 * (lo + hi);
            let g = gap(m);
            min_gap = min_gap.min(g);
            if g < clearance {
                return (Some((m, g)), min_gap);
            }
            if g - clearance > l * (hi - lo) * 0.5 {
                continue;
            }
            if hi - lo < RESOLUTION_S {
                return (Some((m, g)), min_gap);
            }
            // Right half first onto the stack so the left (earlier) half is searched first.
            stack.push((m, hi));
            stack.push((lo, m));
        }
    }
    // After the last breakpoint everything holds still.
    let end = times.last().copied().unwrap_or(0.0);
    let g = gap(end);
    min_gap = min_gap.min(g);
    if g < clearance {
        (Some((end, g)), min_gap)
    } else {
        (None, min_gap)
    }
}

/// Every contact (first per pair), pairs checked, smallest clearance seen.
pub(super) fn check_all(
    layout: &Layout,
    plan: &Plan,
    clearance: f64,
) -> (Vec<Contact>, usize, f64) {
    let nb = layout.neighbours();
    let arms: Vec<Arm<'_>> = plan
        .trajectories
        .iter()
        .zip(&layout.robots)
        .map(|(traj, r)| {
            Arm {
                traj,
                cal: &r.calibration,
                layout,
                times: sorted_times(traj),
                bounds: Vec::new(),
            }
            .with_bounds()
        })
        .collect();
    let mut pairs: Vec<(usize, Obstacle)> =
        nb.pairs().map(|(i, j)| (i, Obstacle::Robot(j))).collect();
    for (i, fs) in nb.fiducials.iter().enumerate() {
        pairs.extend(fs.iter().map(|&f| (i, Obstacle::Fiducial(f))));
    }
    let results: Vec<(Option<Contact>, f64)> = pairs
        .par_iter()
        .map(|&(i, other)| {
            let a = &arms[i];
            let ca = a.cal.centre_mm;
            let (hit, min_gap) = match other {
                Obstacle::Robot(j)
                    if ca.distance(arms[j].cal.centre_mm) - a.max_reach() - arms[j].max_reach()
                        > clearance =>
                {
                    // The reach disks over the whole plan never meet.
                    (None, f64::INFINITY)
                }
                Obstacle::Robot(j) => {
                    let b = &arms[j];
                    let d = ca.distance(b.cal.centre_mm);
                    search(
                        &merged(&a.times, &b.times),
                        clearance,
                        |t| a.capsule(t).clearance_to(&b.capsule(t)),
                        |s, e| a.bound(0.5 * (s + e)).1 + b.bound(0.5 * (s + e)).1,
                        |s, e| d - a.bound(0.5 * (s + e)).0 - b.bound(0.5 * (s + e)).0 > clearance,
                    )
                }
                Obstacle::Fiducial(f) => {
                    let disk: Disk = layout.fiducials[f].keepout;
                    let d = ca.distance(disk.centre) - disk.radius_mm;
                    search(
                        &a.times,
                        clearance,
                        |t| a.capsule(t).clearance_to_disk(&disk),
                        |s, e| a.bound(0.5 * (s + e)).1,
                        |s, e| d - a.bound(0.5 * (s + e)).0 > clearance,
                    )
                }
            };
            (
                hit.map(|(time_s, clearance_mm)| Contact {
                    time_s,
                    robot: i,
                    other,
                    clearance_mm,
                }),
                min_gap,
            )
        })
        .collect();
    let min_gap = results.iter().map(|r| r.1).fold(f64::INFINITY, f64::min);
    (
        results.into_iter().filter_map(|r| r.0).collect(),
        pairs.len(),
        min_gap,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trajectory::Waypoint;

    #[test]
    fn interpolation_contract() {
        let a = AxisTrajectory {
            start_deg: 10.0,
            waypoints: vec![
                Waypoint {
                    time_s: 1.0,
                    angle_deg: 20.0,
                },
                Waypoint {
                    time_s: 3.0,
                    angle_deg: 0.0,
                },
            ],
        };
        assert_eq!(angle_at(&a, 0.0), 10.0);
        assert!((angle_at(&a, 0.5) - 15.0).abs() < 1e-12);
        assert!((angle_at(&a, 2.0) - 10.0).abs() < 1e-12);
        assert_eq!(angle_at(&a, 5.0), 0.0);
    }

    #[test]
    fn search_finds_the_earliest_dip() {
        // gap(t) = |t - 0.3| + |t - 0.7| - 0.45: below 0 only near... never; shift to dip.
        let gap = |t: f64| ((t - 0.3).abs()).min((t - 0.7).abs()) - 0.01;
        let (hit, _) = search(&[0.0, 1.0], 0.0, gap, |_, _| 1.0, |_, _| false);
        let (t, g) = hit.unwrap();
        assert!((t - 0.3).abs() < 0.011 && g < 0.0, "{t}");
        let (none, min) = search(&[0.0, 1.0], 0.0, |t| 0.5 + t, |_, _| 1.0, |_, _| false);
        assert!(none.is_none() && min >= 0.5);
    }
}
