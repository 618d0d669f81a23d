//! The planner's own timed motions: piecewise-linear joint paths on the tick grid, built from
//! ramped velocity profiles that respect [`AxisLimits`] by construction.
//!
//! Everything here is internal to the planner; the verifier has its own interpolation.

pub(crate) mod collide;

use tessera_geometry::JointAngles;

use crate::limits::{AxisLimits, WireGrid};
use crate::trajectory::{AxisTrajectory, RobotTrajectory, Waypoint};

/// Derating applied to the limits when building profiles, so that rounding angles to the wire
/// grid can never push a profile over a limit (the verifier checks the exact limits).
const SPEED_DERATE: f64 = 0.99;
const ACCEL_DERATE: f64 = 0.95;
/// Shortest profile segment, ticks (10 ms): keeps the quantisation noise on velocity steps far
/// below the acceleration allowance.
const MIN_SEGMENT_TICKS: u32 = 20;

/// One axis: `(tick, angle_deg)` points, the first at tick 0.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct AxisPath {
    pub(crate) pts: Vec<(u32, f64)>,
}

impl AxisPath {
    pub(crate) fn hold(angle: f64) -> Self {
        Self {
            pts: vec![(0, angle)],
        }
    }

    pub(crate) fn end_tick(&self) -> u32 {
        self.pts.last().map_or(0, |p| p.0)
    }

    pub(crate) fn end_angle(&self) -> f64 {
        self.pts.last().map_or(0.0, |p| p.1)
    }

    /// Angle at time `t` ticks (fractional allowed).
    pub(crate) fn at(&self, t: f64) -> f64 {
        let i = self.pts.partition_point(|p| f64::from(p.0) <= t);
        if i == 0 {
            return self.pts.first().map_or(0.0, |p| p.1);
        }
        if i >= self.pts.len() {
            return self.end_angle();
        }
        let (t0, a0) = self.pts[i - 1];
        let (t1, a1) = self.pts[i];
        let u = (t - f64::from(t0)) / f64::from(t1 - t0);
        a0 + (a1 - a0) * u
    }

    /// Speed (deg per tick) of the segment in force at `t`, and the tick at which it ends
    /// (`None` once the path is over).
    pub(crate) fn segment_at(&self, t: f64) -> (f64, Option<u32>) {
        let i = self.pts.partition_point(|p| f64::from(p.0) <= t);
        if i == 0 || i >= self.pts.len() {
            return (0.0, None);
        }
        let (t0, a0) = self.pts[i - 1];
        let (t1, a1) = self.pts[i];
        ((a1 - a0).abs() / f64::from(t1 - t0), Some(t1))
    }

    /// Highest speed over the whole path, deg per tick.
    pub(crate) fn max_speed(&self) -> f64 {
        self.pts
            .windows(2)
            .map(|w| (w[1].1 - w[0].1).abs() / f64::from(w[1].0 - w[0].0))
            .fold(0.0, f64::max)
    }

    /// Hold the current angle until tick `t` (no-op if already there).
    pub(crate) fn hold_until(&mut self, t: u32) {
        let (t0, a) = self.pts.last().copied().unwrap_or((0, 0.0));
        if t > t0 {
            self.pts.push((t, a));
        }
    }

    /// Append relative segments `(duration ticks, end angle)`.
    pub(crate) fn extend(&mut self, segs: &[(u32, f64)]) {
        let mut t = self.end_tick();
        for &(dt, a) in segs {
            t += dt;
            self.pts.push((t, a));
        }
    }

    /// Shifted later by `d` ticks (holding the start meanwhile).
    pub(crate) fn delayed(&self, d: u32) -> Self {
        if d == 0 {
            return self.clone();
        }
        let mut pts = Vec::with_capacity(self.pts.len() + 1);
        pts.push((0, self.pts[0].1));
        pts.extend(self.pts.iter().map(|&(t, a)| (t + d, a)));
        Self { pts }
    }

    /// Smallest and largest angle visited.
    pub(crate) fn range(&self) -> (f64, f64) {
        self.pts.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| {
            (lo.min(p.1), hi.max(p.1))
        })
    }

    /// Drop interior points that add nothing (same angle before and after) and trailing holds.
    pub(crate) fn simplify(&mut self) {
        let mut out: Vec<(u32, f64)> = Vec::with_capacity(self.pts.len());
        for &p in &self.pts {
            if out.len() >= 2 {
                let (_, a1) = out[out.len() - 1];
                let (_, a0) = out[out.len() - 2];
                if a0 == a1 && a1 == p.1 {
                    out.pop();
                }
            }
            out.push(p);
        }
        while out.len() >= 2 && out[out.len() - 1].1 == out[out.len() - 2].1 {
            out.pop();
        }
        self.pts = out;
    }

    /// Split segments longer than the wire's step bounds into equal parts.
    pub(crate) fn split_long(&mut self, grid: &WireGrid) {
        let mut out = Vec::with_capacity(self.pts.len());
        out.push(self.pts[0]);
        for w in self.pts.windows(2) {
            let ((t0, a0), (t1, a1)) = (w[0], w[1]);
            let by_time = (t1 - t0).div_ceil(grid.max_step_ticks.max(1));
            let by_angle = ((a1 - a0).abs() / (0.95 * grid.max_step_angle_deg)).ceil() as u32;
            let k = by_time.max(by_angle).max(1);
            for m in 1..k {
                let t = t0 + ((u64::from(t1 - t0) * u64::from(m)) / u64::from(k)) as u32;
                let u = f64::from(t - t0) / f64::from(t1 - t0);
                out.push((t, grid.round_angle(a0 + (a1 - a0) * u)));
            }
            out.push((t1, a1));
        }
        self.pts = out;
    }

    /// Time-reversed copy mapped onto `[offset, offset + span]`: angle at `offset + span - t`.
    pub(crate) fn reversed_into(&self, offset: u32, span: u32) -> Vec<(u32, f64)> {
        self.pts
            .iter()
            .rev()
            .map(|&(t, a)| (offset + span - t.min(span), a))
            .collect()
    }

    pub(crate) fn to_axis_trajectory(&self, grid: &WireGrid) -> AxisTrajectory {
        AxisTrajectory {
            start_deg: self.pts[0].1,
            waypoints: self.pts[1..]
                .iter()
                .map(|&(t, a)| Waypoint {
                    time_s: grid.seconds(t),
                    angle_deg: a,
                })
                .collect(),
        }
    }
}

/// A robot's motion: both axes.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Motion {
    pub(crate) alpha: AxisPath,
    pub(crate) beta: AxisPath,
}

impl Motion {
    pub(crate) fn hold(p: JointAngles) -> Self {
        Self {
            alpha: AxisPath::hold(p.alpha_deg),
            beta: AxisPath::hold(p.beta_deg),
        }
    }

    pub(crate) fn at(&self, t: f64) -> JointAngles {
        JointAngles::new(self.alpha.at(t), self.beta.at(t))
    }

    pub(crate) fn end_tick(&self) -> u32 {
        self.alpha.end_tick().max(self.beta.end_tick())
    }

    pub(crate) fn end(&self) -> JointAngles {
        JointAngles::new(self.alpha.end_angle(), self.beta.end_angle())
    }

    pub(crate) fn delayed(&self, d: u32) -> Self {
        Self {
            alpha: self.alpha.delayed(d),
            beta: self.beta.delayed(d),
        }
    }

    pub(crate) fn is_still(&self) -> bool {
        self.alpha.pts.len() <= 1 && self.beta.pts.len() <= 1
    }

    pub(crate) fn to_trajectory(&self, robot: usize, grid: &WireGrid) -> RobotTrajectory {
        RobotTrajectory {
            robot,
            alpha: self.alpha.to_axis_trajectory(grid),
            beta: self.beta.to_axis_trajectory(grid),
        }
    }
}

fn ceil_ticks(s: f64, grid: &WireGrid) -> u32 {
    (s / grid.tick_s - 1e-9).ceil().max(1.0) as u32
}

/// Relative segments `(ticks, end angle)` moving one axis from `from` to `to` (both on the
/// grid) as fast as the limits allow: `n - 1` equal velocity steps up, a cruise, `n - 1` down.
pub(crate) fn ramp(from: f64, to: f64, lim: &AxisLimits, grid: &WireGrid) -> Vec<(u32, f64)> {
    let delta = (to - from).abs();
    if delta < 0.5 * grid.angle_unit_deg {
        return Vec::new();
    }
    let sign = if to >= from { 1.0 } else { -1.0 };
    let v_cap = SPEED_DERATE * lim.max_speed_deg_s;
    let a = ACCEL_DERATE * lim.max_accel_deg_s2;
    let s = ACCEL_DERATE * lim.max_speed_step_deg_s;
    let n_max = (v_cap / s).ceil().clamp(1.0, 12.0) as u32;
    let t_min = f64::from(MIN_SEGMENT_TICKS) * grid.tick_s;
    let mut best: Option<(u32, u32, u32, u32)> = None; // (total ticks, n, tau, cruise)
    for n in 1..=n_max {
        let nf = f64::from(n);
        let vc = v_cap.min(nf * s);
        let tau = ceil_ticks((vc / (nf * a)).max(t_min), grid);
        let tau_s = grid.seconds(tau);
        let cruise_s = delta / vc - tau_s * (nf - 1.0);
        let (tau, cruise) = if cruise_s >= tau_s {
            (tau, ceil_ticks(cruise_s, grid))
        } else {
            let t = (delta / a).sqrt() / nf;
            let t = t
                .max(t_min)
                .max(delta / (nf * nf * s))
                .max(delta / (nf * v_cap));
            let tau = ceil_ticks(t, grid);
            (tau, tau)
        };
        let total = 2 * (n - 1) * tau + cruise;
        if best.is_none_or(|b| total < b.0) {
            best = Some((total, n, tau, cruise));
        }
    }
    let Some((_, n, tau, cruise)) = best else {
        return Vec::new();
    };
    let nf = f64::from(n);
    let (tau_s, cruise_s) = (grid.seconds(tau), grid.seconds(cruise));
    let vc = delta / (tau_s * (nf - 1.0) + cruise_s);
    let mut segs = Vec::with_capacity(2 * n as usize - 1);
    let mut angle = from;
    let mut push = |dt: u32, v: f64, segs: &mut Vec<(u32, f64)>| {
        angle += sign * v * grid.seconds(dt);
        segs.push((dt, grid.round_angle(angle)));
    };
    for k in 1..n {
        push(tau, vc * f64::from(k) / nf, &mut segs);
    }
    push(cruise, vc, &mut segs);
    for k in (1..n).rev() {
        push(tau, vc * f64::from(k) / nf, &mut segs);
    }
    if let Some(last) = segs.last_mut() {
        last.1 = to;
    }
    segs
}

/// How the two axes are sequenced in one move.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Route {
    /// Both axes start together.
    Together,
    /// Beta first, alpha when beta has arrived.
    BetaFirst,
    /// Alpha first, beta when alpha has arrived.
    AlphaFirst,
    /// Both axes at constant speeds in proportion, one segment each: a straight line in joint
    /// space at no more than one velocity step (slow, but the cheapest in waypoints and the
    /// one that follows a narrow free corridor).
    Straight,
}

/// An undelayed motion from `from` to `to` along `route`.
pub(crate) fn build_move(
    from: JointAngles,
    to: JointAngles,
    route: Route,
    lim: &crate::limits::MotionLimits,
    grid: &WireGrid,
) -> Motion {
    if route == Route::Straight {
        return straight_move(from, to, lim, grid);
    }
    let ra = ramp(from.alpha_deg, to.alpha_deg, &lim.alpha, grid);
    let rb = ramp(from.beta_deg, to.beta_deg, &lim.beta, grid);
    let mut alpha = AxisPath::hold(from.alpha_deg);
    let mut beta = AxisPath::hold(from.beta_deg);
    match route {
        Route::Together | Route::Straight => {}
        Route::BetaFirst => alpha.hold_until(rb.iter().map(|s| s.0).sum()),
        Route::AlphaFirst => beta.hold_until(ra.iter().map(|s| s.0).sum()),
    }
    alpha.extend(&ra);
    beta.extend(&rb);
    alpha.split_long(grid);
    beta.split_long(grid);
    Motion { alpha, beta }
}

/// [`Route::Straight`]: one segment per axis, both of the same duration, each speed within
/// one (derated) velocity step and reached within the acceleration limit.
fn straight_move(
    from: JointAngles,
    to: JointAngles,
    lim: &crate::limits::MotionLimits,
    grid: &WireGrid,
) -> Motion {
    let mut t_s = f64::from(MIN_SEGMENT_TICKS) * grid.tick_s;
    for (d, l) in [
        ((to.alpha_deg - from.alpha_deg).abs(), &lim.alpha),
        ((to.beta_deg - from.beta_deg).abs(), &lim.beta),
    ] {
        let v = ACCEL_DERATE * l.max_speed_step_deg_s.min(l.max_speed_deg_s);
        // Speed d / t within the step, and reached from rest within the acceleration limit
        // over the segment itself (d / t <= a t).
        t_s = t_s
            .max(d / v)
            .max((d / (ACCEL_DERATE * l.max_accel_deg_s2)).sqrt());
    }
    let ticks = ceil_ticks(t_s, grid);
    let mut m = Motion::hold(from);
    for (p, a) in [(&mut m.alpha, to.alpha_deg), (&mut m.beta, to.beta_deg)] {
        if a != p.pts[0].1 {
            p.pts.push((ticks, a));
            p.split_long(grid);
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn straight_move_is_a_line_in_joint_space_within_limits() {
        let grid = WireGrid::default();
        let lim = crate::limits::MotionLimits::default();
        let (from, to) = (JointAngles::new(10.0, 20.0), JointAngles::new(40.0, 12.5));
        let m = build_move(from, to, Route::Straight, &lim, &grid);
        assert_eq!(m.end(), to);
        let t = f64::from(m.end_tick());
        for k in 0..=10 {
            let p = m.at(t * f64::from(k) / 10.0);
            let u = f64::from(k) / 10.0;
            assert!((p.alpha_deg - (10.0 + 30.0 * u)).abs() < 1e-9);
            assert!((p.beta_deg - (20.0 - 7.5 * u)).abs() < 1e-9);
        }
        let v = 30.0 / grid.seconds(m.end_tick());
        assert!(v <= lim.alpha.max_speed_step_deg_s, "{v}");
        assert_eq!(m.alpha.pts.len(), 2);
    }

    #[test]
    fn ramp_reaches_goal_within_limits() {
        let grid = WireGrid::default();
        let lim = AxisLimits::default();
        for delta in [0.0005, 0.01, 0.3, 2.0, 15.0, 90.0, 180.0, 359.0] {
            let segs = ramp(10.0, 10.0 + delta, &lim, &grid);
            assert!((segs.last().unwrap().1 - (10.0 + delta)).abs() < 1e-12);
            let mut prev_v = 0.0;
            let mut prev_dt = f64::INFINITY;
            let mut a = 10.0;
            for &(dt, end) in &segs {
                let dts = grid.seconds(dt);
                let v = (end - a) / dts;
                assert!(v <= lim.max_speed_deg_s, "delta {delta}: v {v}");
                let dv = (v - prev_v).abs();
                assert!(
                    dv <= lim.max_speed_step_deg_s + 1e-9,
                    "delta {delta}: dv {dv}"
                );
                assert!(
                    dv <= lim.max_accel_deg_s2 * dts.min(prev_dt) + 1e-9,
                    "delta {delta}: dv {dv} dt {dts}"
                );
                prev_v = v;
                prev_dt = dts;
                a = end;
            }
            assert!(prev_v <= lim.max_speed_step_deg_s);
            assert!(prev_v <= lim.max_accel_deg_s2 * prev_dt);
        }
    }

    #[test]
    fn full_turn_takes_about_two_seconds() {
        let grid = WireGrid::default();
        let segs = ramp(0.0, 360.0, &AxisLimits::default(), &grid);
        let t: u32 = segs.iter().map(|s| s.0).sum();
        let s = grid.seconds(t);
        assert!(s > 2.0 && s < 2.2, "{s}");
    }

    #[test]
    fn eval_delay_reverse() {
        let mut p = AxisPath::hold(0.0);
        p.extend(&[(10, 1.0), (10, 1.0), (20, 3.0)]);
        assert!((p.at(5.0) - 0.5).abs() < 1e-12);
        assert!((p.at(35.0) - 2.5).abs() < 1e-12);
        assert_eq!(p.at(100.0), 3.0);
        let d = p.delayed(5);
        assert!((d.at(10.0) - 0.5).abs() < 1e-12);
        let r = p.reversed_into(100, 40);
        assert_eq!(r.first(), Some(&(100, 3.0)));
        assert_eq!(r.last(), Some(&(140, 0.0)));
        let mut s = p.clone();
        s.hold_until(90);
        s.simplify();
        assert_eq!(s.pts.len(), 4);
    }
}
