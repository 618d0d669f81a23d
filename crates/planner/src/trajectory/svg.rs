//! SVG picture of a plan: patrol disks, fibre paths, start and end arms.

use tessera_geometry::{JointAngles, Layout, SvgDoc};

use crate::trajectory::{AxisTrajectory, Plan};

fn at(a: &AxisTrajectory, t: f64) -> f64 {
    let mut prev = (0.0, a.start_deg);
    for w in &a.waypoints {
        if t <= w.time_s {
            return prev.1 + (w.angle_deg - prev.1) * (t - prev.0) / (w.time_s - prev.0);
        }
        prev = (w.time_s, w.angle_deg);
    }
    prev.1
}

/// Patrol disks (grey), each fibre's path sampled every 20 ms (blue), the beta arm at the start
/// (light) and at the end (red), fiducials (black).
pub fn plan_svg(layout: &Layout, plan: &Plan) -> String {
    let mut svg = SvgDoc::around(layout);
    for r in &layout.robots {
        let c = &r.calibration;
        svg.circle(
            c.centre_mm,
            c.alpha_arm_mm + c.beta_arm_mm,
            "#f4f4f8",
            "#bbb",
            0.04,
        );
    }
    for f in &layout.fiducials {
        svg.circle(f.keepout.centre, f.keepout.radius_mm, "#222", "none", 0.0);
    }
    let end = plan.duration_s();
    let steps = ((end / 0.02).ceil() as usize).clamp(1, 2000);
    for (r, t) in layout.robots.iter().zip(&plan.trajectories) {
        let pose = |s: f64| JointAngles::new(at(&t.alpha, s), at(&t.beta, s));
        let pts: Vec<_> = (0..=steps)
            .map(|k| r.calibration.forward(pose(end * k as f64 / steps as f64)))
            .collect();
        svg.polyline(&pts, "#2358c4", 0.05);
        svg.capsule(
            &layout.instrument.beta_capsule(&r.calibration, pose(0.0)),
            "#888",
            0.35,
        );
        svg.capsule(
            &layout.instrument.beta_capsule(&r.calibration, pose(end)),
            "#c03",
            0.6,
        );
    }
    svg.finish()
}
