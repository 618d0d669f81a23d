//! Ramped axis moves inside the planner's motion limits, for the reconfiguration loop's
//! moves (corrections and wraps across the alpha range end).
//!
//! Trajectories are piecewise linear in angle, so velocity is piecewise constant and a ramp
//! is a staircase of speeds ([`AxisLimits`]): every step at most
//! `max_speed_step_deg_s`, and each speed held at least `step / max_accel_deg_s2` so the
//! staircase averages at most the acceleration limit. A move of `D` deg climbs as many stairs
//! as it has room for, cruises, and climbs down symmetrically; a short one is a single
//! segment below one step. The verifier checks the result ([`crate::verify()`]).

use crate::limits::{AxisLimits, WireGrid};
use crate::trajectory::Waypoint;

/// Fraction of each limit the ramps use: the wire grid rounds every waypoint to 0.5 ms and
/// 0.0005 deg, which moves a 30 ms segment's speed by up to ~2 %.
const LIMIT_USE: f64 = 0.9;

/// The speed staircase of one axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Staircase {
    /// Speed step, deg/s.
    pub step_deg_s: f64,
    /// Shortest hold of one speed, s.
    pub hold_s: f64,
    /// Top speed, deg/s.
    pub top_deg_s: f64,
}

impl Staircase {
    /// Inside `lim` with a 10 % margin (the wire grid's rounding), the top speed capped at
    /// `cap_deg_s`.
    pub fn within(lim: &AxisLimits, cap_deg_s: f64, grid: &WireGrid) -> Self {
        let step = LIMIT_USE * lim.max_speed_step_deg_s;
        Self {
            step_deg_s: step,
            // At least 20 ticks, so the rounding of its ends changes a speed by <= 5 %.
            hold_s: (lim.max_speed_step_deg_s / (LIMIT_USE * lim.max_accel_deg_s2))
                .max(20.0 * grid.tick_s),
            top_deg_s: (LIMIT_USE * lim.max_speed_deg_s).min(cap_deg_s).max(step),
        }
    }

    /// The speeds climbed before `top`: `step, 2 step, ...` below it.
    fn stairs(&self) -> Vec<f64> {
        let mut v = Vec::new();
        let mut s = self.step_deg_s;
        while s < self.top_deg_s - 1e-9 && v.len() < 64 {
            v.push(s);
            s += self.step_deg_s;
        }
        v
    }

    /// `(duration s, angle deg)` segments from rest to rest over `distance_deg` (>= 0).
    pub fn segments(&self, distance_deg: f64) -> Vec<(f64, f64)> {
        let d = distance_deg.max(0.0);
        if d == 0.0 {
            return Vec::new();
        }
        if d <= self.step_deg_s * self.hold_s {
            // Below one step: a single segment, held for the shortest hold.
            return vec![(self.hold_s, d)];
        }
        let stairs = self.stairs();
        let speeds: Vec<f64> = stairs
            .iter()
            .copied()
            .chain(std::iter::once(self.top_deg_s))
            .collect();
        // The highest peak with room: climbs to speeds[m] through speeds[..m] and back.
        let ramp = |m: usize| 2.0 * self.hold_s * speeds[..m].iter().sum::<f64>();
        let m = (0..speeds.len())
            .rev()
            .find(|&m| ramp(m) + speeds[m] * self.hold_s <= d)
            .unwrap_or(0);
        let peak = speeds[m];
        let cruise_s = (d - ramp(m)) / peak;
        let mut out: Vec<(f64, f64)> = speeds[..m]
            .iter()
            .map(|v| (self.hold_s, v * self.hold_s))
            .collect();
        out.push((cruise_s, peak * cruise_s));
        out.extend(
            speeds[..m]
                .iter()
                .rev()
                .map(|v| (self.hold_s, v * self.hold_s)),
        );
        out
    }
}

/// Appends the ramped move from `*at` to `to` to `points`, starting at `*t`; splits segments
/// longer than the wire grid's step bounds. Updates `*t` and `*at`.
pub fn push_ramp(
    points: &mut Vec<Waypoint>,
    t: &mut f64,
    at: &mut f64,
    to: f64,
    stairs: &Staircase,
    grid: &WireGrid,
) {
    let dir = (to - *at).signum();
    let max_dt = 0.9 * grid.seconds(grid.max_step_ticks);
    let max_da = 0.9 * grid.max_step_angle_deg;
    let mut pos = *at;
    let segs = stairs.segments((to - *at).abs());
    let last = segs.len().saturating_sub(1);
    for (i, (dt, da)) in segs.into_iter().enumerate() {
        let parts = ((dt / max_dt).max(da / max_da).ceil() as usize).max(1);
        for p in 0..parts {
            *t = grid.round_time(*t + dt / parts as f64);
            pos += dir * da / parts as f64;
            // The last point lands exactly on the target.
            let angle = if i == last && p + 1 == parts { to } else { pos };
            points.push(Waypoint {
                time_s: *t,
                angle_deg: grid.round_angle(angle),
            });
        }
    }
    *at = to;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stairs() -> Staircase {
        Staircase::within(&AxisLimits::default(), f64::INFINITY, &WireGrid::default())
    }

    #[test]
    fn segments_cover_the_distance_inside_the_limits() {
        let s = stairs();
        let lim = AxisLimits::default();
        for d in [0.0005, 0.3, 1.0, 2.0, 5.0, 13.0, 40.0, 359.0] {
            let segs = s.segments(d);
            let total: f64 = segs.iter().map(|x| x.1).sum();
            assert!((total - d).abs() < 1e-9, "{d}: {total}");
            let mut prev = 0.0;
            for (dt, da) in segs.iter().chain(std::iter::once(&(1.0, 0.0))) {
                let v = da / dt;
                assert!(v <= lim.max_speed_deg_s, "{d}: speed {v}");
                assert!(
                    (v - prev).abs() <= lim.max_speed_step_deg_s,
                    "{d}: step {v} {prev}"
                );
                prev = v;
            }
        }
    }

    #[test]
    fn a_long_move_reaches_the_top_speed_and_is_fast() {
        let s = stairs();
        let segs = s.segments(359.0);
        let total_s: f64 = segs.iter().map(|x| x.0).sum();
        // 359 deg at 162 deg/s is 2.2 s; the ramps add about one hold per stair.
        assert!(total_s < 2.5, "{total_s}");
        let top = segs.iter().map(|(dt, da)| da / dt).fold(0.0, f64::max);
        assert!((top - s.top_deg_s).abs() < 1e-9);
    }

    #[test]
    fn push_splits_steps_the_wire_cannot_hold() {
        let grid = WireGrid::default();
        let (mut pts, mut t, mut at) = (Vec::new(), 0.0, 10.0);
        push_ramp(&mut pts, &mut t, &mut at, 369.0, &stairs(), &grid);
        let mut prev = (0.0, 10.0);
        for w in &pts {
            assert!(w.time_s - prev.0 <= grid.seconds(grid.max_step_ticks));
            assert!((w.angle_deg - prev.1).abs() <= grid.max_step_angle_deg);
            prev = (w.time_s, w.angle_deg);
        }
        assert_eq!(pts.last().map(|w| w.angle_deg), Some(369.0));
        assert_eq!(at, 369.0);
    }
}
