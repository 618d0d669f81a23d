//! Motion limits and the firmware's wire grid.

use serde::{Deserialize, Serialize};

use tessera_protocol::{trajectory, units};

use crate::error::PlanError;

/// Speed and acceleration limits of one axis, at the joint (gear output).
///
/// Trajectories are piecewise linear in angle (the firmware interpolates linearly between
/// waypoints, protocol crate), so velocity is piecewise constant. The limits are:
///
/// * every segment's speed `<= max_speed_deg_s`;
/// * every velocity change at a waypoint (including starting from and stopping to rest)
///   `<= max_speed_step_deg_s` (what an open-loop FOC drive follows without losing its load
///   angle, like a stepper's start-stop speed);
/// * and `<= max_accel_deg_s2 x` the shorter of the two constant-velocity runs meeting there
///   (consecutive segments of equal velocity form one run; the rest before the start and after
///   the end is infinitely long, so a hold from t = 0 continues it), so a ramp of steps averages
///   at most `max_accel_deg_s2`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AxisLimits {
    /// Highest joint speed, deg/s.
    pub max_speed_deg_s: f64,
    /// Highest mean acceleration, deg/s^2.
    pub max_accel_deg_s2: f64,
    /// Largest velocity step at one waypoint, deg/s.
    pub max_speed_step_deg_s: f64,
}

impl Default for AxisLimits {
    /// ASSUMPTIONS (the paper gives no speeds):
    /// * 180 deg/s at the joint = 30 rpm = 8,400 rpm at a 4 mm motor through the paper's 280:1
    ///   gear (10,100 rpm through 337:1), within the no-load speed class of 4 mm brushless
    ///   gearmotors (DESI drives its robots with the same 4 mm, 337:1 class, Silber et al. 2022);
    /// * 1,800 deg/s^2: full speed in 0.1 s;
    /// * 45 deg/s velocity steps (2,100 motor rpm at 280:1), so a ramp to full speed takes 4
    ///   steps.
    fn default() -> Self {
        Self {
            max_speed_deg_s: 180.0,
            max_accel_deg_s2: 1800.0,
            max_speed_step_deg_s: 45.0,
        }
    }
}

impl AxisLimits {
    /// Check the values are positive and finite.
    pub fn validate(&self, axis: &str) -> Result<(), PlanError> {
        for (n, v) in [
            ("max_speed_deg_s", self.max_speed_deg_s),
            ("max_accel_deg_s2", self.max_accel_deg_s2),
            ("max_speed_step_deg_s", self.max_speed_step_deg_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(PlanError::InvalidConfig(format!(
                    "{axis}.{n} must be positive, got {v}"
                )));
            }
        }
        Ok(())
    }
}

/// Limits of both axes.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct MotionLimits {
    /// Alpha axis.
    pub alpha: AxisLimits,
    /// Beta axis.
    pub beta: AxisLimits,
}

/// The resolution and step bounds of the firmware's trajectory encoding
/// ([`tessera_protocol::trajectory`], the one place they are written): waypoint times in
/// 0.5 ms ticks (2 kHz), angles in 0.0005 deg, each step at most 4095 ticks and 262 deg, at
/// most 50 waypoints per axis after the start angle. [`WireGrid::default`] is that encoding;
/// another grid (coarser, for experiments) plans on it but cannot be uploaded
/// ([`crate::RobotTrajectory::to_upload`] checks the protocol's own grid).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WireGrid {
    /// Tick length, s.
    pub tick_s: f64,
    /// Angle unit, deg.
    pub angle_unit_deg: f64,
    /// Longest step, ticks.
    pub max_step_ticks: u32,
    /// Largest step angle, deg.
    pub max_step_angle_deg: f64,
    /// Most waypoints per axis (not counting the start angle).
    pub max_waypoints_per_axis: usize,
}

impl Default for WireGrid {
    /// The protocol's trajectory encoding.
    fn default() -> Self {
        let units_per_deg = f64::from(units::ANGLE_UNITS_PER_DEG);
        Self {
            tick_s: 1.0 / f64::from(units::TICKS_PER_SECOND),
            angle_unit_deg: 1.0 / units_per_deg,
            max_step_ticks: trajectory::MAX_STEP_TICKS,
            max_step_angle_deg: f64::from(trajectory::MAX_STEP_ANGLE) / units_per_deg,
            max_waypoints_per_axis: trajectory::MAX_WAYPOINTS_PER_AXIS,
        }
    }
}

impl WireGrid {
    /// Angle rounded to the grid.
    pub fn round_angle(&self, deg: f64) -> f64 {
        (deg / self.angle_unit_deg).round() * self.angle_unit_deg
    }

    /// Time rounded to the grid.
    pub fn round_time(&self, s: f64) -> f64 {
        (s / self.tick_s).round() * self.tick_s
    }

    /// Seconds of `ticks`.
    pub fn seconds(&self, ticks: u32) -> f64 {
        f64::from(ticks) * self.tick_s
    }

    /// Check the grid values are positive and finite.
    pub fn validate(&self) -> Result<(), PlanError> {
        if !(self.tick_s.is_finite()
            && self.tick_s > 0.0
            && self.angle_unit_deg.is_finite()
            && self.angle_unit_deg > 0.0)
        {
            return Err(PlanError::InvalidConfig(
                "wire grid tick and angle unit must be positive".into(),
            ));
        }
        if self.max_step_ticks < 2
            || self.max_waypoints_per_axis < 4
            || self.max_step_angle_deg.is_nan()
            || self.max_step_angle_deg <= 1.0
        {
            return Err(PlanError::InvalidConfig(
                "wire grid needs max_step_ticks >= 2, max_waypoints_per_axis >= 4, max_step_angle_deg > 1".into(),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The grid is the protocol's encoding, to the bit (the literals the planner used before
    /// it read them from the protocol).
    #[test]
    fn default_grid_is_the_protocol_encoding() {
        let g = WireGrid::default();
        assert_eq!(g.tick_s.to_bits(), 0.0005_f64.to_bits());
        assert_eq!(g.angle_unit_deg.to_bits(), 0.0005_f64.to_bits());
        assert_eq!(g.max_step_angle_deg.to_bits(), 262.1435_f64.to_bits());
        assert_eq!((g.max_step_ticks, g.max_waypoints_per_axis), (4095, 50));
        assert_eq!(
            tessera_protocol::JointAngle::from_deg(g.angle_unit_deg).raw(),
            1
        );
        assert_eq!(tessera_protocol::Ticks::from_secs(g.tick_s).0, 1);
    }
}
