//! What to correct after an FVC measurement.
//!
//! For a robot measured at `p_m` with target `p_t` and commanded joints `j`: the host's model
//! puts the fibre at `f(j)`, the camera sees it at `p_m`; the difference is taken as locally
//! constant (calibration and datum errors change slowly over a few tens of um), so the joints
//! that put the *real* fibre on `p_t` are those that put the *model* fibre on
//! `p_t + gain (f(j) - p_m)` (`gain` 1 by default).
//!
//! The trajectories that take the robots there, and their verification, are the planner's
//! ([`tessera_planner::moves`]).

use tessera_geometry::{JointAngles, Layout, Point2};

pub use tessera_planner::moves::{CorrectionConfig, correction_plan, is_wrap, last_directions};

/// Moves robot `robot`'s centre in the working model `layout` by `gain` times the offset
/// the camera saw, so that the model puts the fibre where it was measured; the verifier and
/// the next corrections then use a model that matches this robot's reality locally.
pub fn learn_offset(
    layout: &mut Layout,
    robot: usize,
    commanded: JointAngles,
    measured: Point2,
    gain: f64,
) {
    if let Some(r) = layout.robots.get_mut(robot) {
        let seen = measured - r.calibration.forward(commanded);
        r.calibration.centre_mm = r.calibration.centre_mm + seen * gain;
    }
}

/// The joints that should bring the real fibre onto `target`.
pub fn corrected_joints(
    layout: &Layout,
    robot: usize,
    commanded: JointAngles,
    measured: Point2,
    target: Point2,
    gain: f64,
) -> Result<JointAngles, tessera_geometry::GeometryError> {
    let r = layout.robot(robot)?;
    let model = r.calibration.forward(commanded);
    let mut aim = target + (model - measured) * gain;
    // A target at the edge of the patrol disk can put the aim just outside the model's reach
    // (the real arms are a little longer): aim at the nearest reachable point instead, the
    // best this robot can do.
    let c = r.calibration.centre_mm;
    let (rmin, rmax) = r.calibration.patrol_radii_mm();
    let d = aim - c;
    let dist = d.norm();
    if dist > rmax - 1e-6 && dist > 0.0 {
        aim = c + d * ((rmax - 1e-6) / dist);
    } else if dist < rmin + 1e-6 && dist > 0.0 {
        aim = c + d * ((rmin + 1e-6) / dist);
    }
    let ins = &layout.instrument;
    // Alpha is solved inside its range, closest to where the robot is
    // (`tessera_geometry::wrap_alpha_into`): a correction that points past an end of the
    // [0, 360] deg range comes back as the same direction a full turn the other way. That is
    // a large move through the neighbours' space, which the planner makes as a
    // collision-checked move ([`is_wrap`], [`tessera_planner::moves::wrap`]) instead of
    // dropping it.
    r.calibration
        .inverse(aim, &ins.joint_ranges, ins.elbow, Some(commanded.alpha_deg))
}

/// The short-way alternative of a wrap: alpha stopped at the range end it would cross, beta as
/// solved.
pub fn clamped_at_range_end(layout: &Layout, from: JointAngles, to: JointAngles) -> JointAngles {
    let r = &layout.instrument.joint_ranges;
    let d = (to.alpha_deg - from.alpha_deg + 180.0).rem_euclid(360.0) - 180.0;
    JointAngles::new(
        (from.alpha_deg + d).clamp(r.alpha_min_deg, r.alpha_max_deg),
        to.beta_deg,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use tessera_geometry::InstrumentConfig;

    #[test]
    fn correction_aims_at_the_offset_target() {
        let l = Layout::module(InstrumentConfig::tessera()).unwrap();
        let c = &l.robots[10].calibration;
        let j = JointAngles::new(100.0, 90.0);
        let target = c.forward(j);
        // Seen 10 um off in x: aim 10 um the other way.
        let measured = target + Point2::new(0.010, 0.0);
        let jn = corrected_joints(&l, 10, j, measured, target, 1.0).unwrap();
        let moved = c.forward(jn) - c.forward(j);
        assert!(
            (moved.x_mm + 0.010).abs() < 1e-9 && moved.y_mm.abs() < 1e-9,
            "{moved:?}"
        );
    }
}
