//! Per-axis checks of the verifier: shape, grid, ranges, limits.

use tessera_geometry::{JointAngles, Layout};

use super::{Axis, Finding, VerifyConfig};
use crate::limits::AxisLimits;
use crate::trajectory::{AxisTrajectory, RobotTrajectory};

/// Relative slack on limits (floating-point only; plans are built well inside the limits).
const REL: f64 = 1e-9;

pub(super) fn check_robot(
    layout: &Layout,
    i: usize,
    t: &RobotTrajectory,
    current: JointAngles,
    disabled: bool,
    cfg: &VerifyConfig,
) -> Vec<Finding> {
    let r = &layout.instrument.joint_ranges;
    let mut out = Vec::new();
    let axes = [
        (
            Axis::Alpha,
            &t.alpha,
            current.alpha_deg,
            &cfg.limits.alpha,
            r.alpha_min_deg,
            r.alpha_max_deg,
        ),
        (
            Axis::Beta,
            &t.beta,
            current.beta_deg,
            &cfg.limits.beta,
            r.beta_min_deg,
            r.beta_max_deg,
        ),
    ];
    for (axis, a, cur, lim, lo, hi) in axes {
        check_axis(&mut out, i, axis, a, cur, lim, (lo, hi), cfg);
        if disabled && a.waypoints.iter().any(|w| w.angle_deg != a.start_deg) {
            out.push(Finding::DisabledMoves { robot: i });
        }
    }
    out
}

#[allow(clippy::too_many_arguments)]
fn check_axis(
    out: &mut Vec<Finding>,
    robot: usize,
    axis: Axis,
    a: &AxisTrajectory,
    current: f64,
    lim: &AxisLimits,
    range: (f64, f64),
    cfg: &VerifyConfig,
) {
    if !a.start_deg.is_finite()
        || a.waypoints
            .iter()
            .any(|w| !(w.time_s.is_finite() && w.angle_deg.is_finite()))
    {
        out.push(Finding::NotFinite { robot, axis });
        return;
    }
    let half_unit = cfg.grid.map_or(1e-9, |g| 0.5 * g.angle_unit_deg + 1e-12);
    if (a.start_deg - current).abs() > half_unit {
        out.push(Finding::StartMismatch {
            robot,
            axis,
            plan_deg: a.start_deg,
            current_deg: current,
        });
    }
    if let Some(g) = cfg.grid
        && a.waypoints.len() > g.max_waypoints_per_axis
    {
        out.push(Finding::TooManyWaypoints {
            robot,
            axis,
            count: a.waypoints.len(),
        });
    }
    let pts: Vec<(f64, f64)> = std::iter::once((0.0, a.start_deg))
        .chain(a.waypoints.iter().map(|w| (w.time_s, w.angle_deg)))
        .collect();
    for (k, &(_, ang)) in pts.iter().enumerate() {
        let tol = 1e-9;
        if ang < range.0 - tol || ang > range.1 + tol {
            out.push(Finding::OutOfRange {
                robot,
                axis,
                index: k,
                angle_deg: ang,
            });
        }
    }
    let mut v = vec![0.0; pts.len() + 1]; // v[k] = velocity of segment ending at point k; v[0] and v[last] = rest
    let mut dt = vec![f64::INFINITY; pts.len() + 1];
    for k in 1..pts.len() {
        let d = pts[k].0 - pts[k - 1].0;
        if d <= 0.0 {
            out.push(Finding::TimeNotIncreasing {
                robot,
                axis,
                index: k - 1,
            });
            return;
        }
        dt[k] = d;
        v[k] = (pts[k].1 - pts[k - 1].1) / d;
        if v[k].abs() > lim.max_speed_deg_s * (1.0 + REL) {
            out.push(Finding::Limit {
                robot,
                axis,
                index: k - 1,
                what: format!("speed {:.4} deg/s > {}", v[k].abs(), lim.max_speed_deg_s),
            });
        }
        if let Some(g) = cfg.grid {
            let ticks = pts[k].0 / g.tick_s;
            if (ticks - ticks.round()).abs() > 1e-6 {
                out.push(Finding::Wire {
                    robot,
                    axis,
                    index: k - 1,
                    what: format!("time {} s is not a whole tick", pts[k].0),
                });
            }
            if d / g.tick_s > f64::from(g.max_step_ticks) + 1e-6 {
                out.push(Finding::Wire {
                    robot,
                    axis,
                    index: k - 1,
                    what: format!("step of {d} s is longer than {} ticks", g.max_step_ticks),
                });
            }
            if (pts[k].1 - pts[k - 1].1).abs() > g.max_step_angle_deg + 1e-9 {
                out.push(Finding::Wire {
                    robot,
                    axis,
                    index: k - 1,
                    what: format!(
                        "step of {} deg is larger than {}",
                        (pts[k].1 - pts[k - 1].1).abs(),
                        g.max_step_angle_deg
                    ),
                });
            }
        }
    }
    if let Some(g) = cfg.grid {
        for (k, &(_, ang)) in pts.iter().enumerate() {
            let u = ang / g.angle_unit_deg;
            if (u - u.round()).abs() > 1e-6 {
                out.push(Finding::Wire {
                    robot,
                    axis,
                    index: k,
                    what: format!("angle {ang} deg is not a whole angle unit"),
                });
            }
        }
    }
    // Runs of equal velocity (a hold split by a waypoint, or a hold from t = 0 that continues
    // the rest before the sync pulse) count as one segment: run_in[k] / run_out[k] are the
    // durations of the constant-velocity runs ending / starting at point k.
    let m = v.len();
    let mut run_in = vec![f64::INFINITY; m];
    for k in 1..m {
        run_in[k] = if v[k] == v[k - 1] {
            run_in[k - 1] + dt[k]
        } else {
            dt[k]
        };
    }
    let mut run_out = vec![f64::INFINITY; m];
    for k in (0..m - 1).rev() {
        run_out[k] = if v[k] == v[k + 1] {
            run_out[k + 1] + dt[k]
        } else {
            dt[k]
        };
    }
    // Junctions: between rest (index 0) and the first segment, each pair of segments, and the
    // last segment and rest (index len).
    for k in 0..pts.len() {
        let (v_in, v_out) = (v[k], v[k + 1]);
        let (d_in, d_out) = (run_in[k], run_out[k + 1]);
        let dv = (v_out - v_in).abs();
        if dv > lim.max_speed_step_deg_s * (1.0 + REL) + 1e-12 {
            out.push(Finding::Limit {
                robot,
                axis,
                index: k,
                what: format!("velocity step {dv:.4} deg/s > {}", lim.max_speed_step_deg_s),
            });
        }
        let allowed = lim.max_accel_deg_s2 * d_in.min(d_out);
        if dv > allowed * (1.0 + REL) + 1e-12 {
            out.push(Finding::Limit {
                robot,
                axis,
                index: k,
                what: format!(
                    "velocity step {dv:.4} deg/s over a {:.4} s segment exceeds {} deg/s^2",
                    d_in.min(d_out),
                    lim.max_accel_deg_s2
                ),
            });
        }
    }
}
