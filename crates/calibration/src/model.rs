//! The measurement model of one robot: where its fibre is for commanded joint angles, given
//! its kinematics, its gear scales and the offset each axis shows after a positive approach.
//!
//! # The model
//!
//! ```text
//! A = alpha_zero + s_alpha * alpha_cmd + [alpha approached positive] * p_alpha
//! B = beta_zero  + s_beta  * beta_cmd  + [beta approached positive]  * p_beta
//! fibre = centre + l_alpha (cos A, sin A) + l_beta (cos(A + B), sin(A + B))
//! ```
//!
//! `alpha_cmd`, `beta_cmd` are the joint angles the firmware was commanded (and reports), as
//! counted from its datum. The gear scale `s` is the joint's motion per commanded motion
//! (the true gear ratio against the nominal one the firmware converts with). `p` is the
//! direction-dependent offset of the gear's play: the firmware's datum leaves the axis as
//! moving negative (`tessera_firmware` `AxisState::finish_datum`), so the frame of a negative
//! approach does not depend on the backlash compensation `c` the firmware applies, and a
//! positive approach lands `p = c - b` away from it, `b` the gear's true play. The zeros are
//! therefore those of a negative approach; once the compensation equals the play (`c = b`),
//! both approaches land there.

use tessera_geometry::{JointAngles, RobotCalibration};

/// Number of model parameters.
pub const MODEL_PARAMS: usize = 10;

/// The model's parameters, in fit order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotModel {
    /// Alpha axis centre, mm.
    pub centre_mm: [f64; 2],
    /// Alpha arm length, mm.
    pub alpha_arm_mm: f64,
    /// Beta arm length, mm.
    pub beta_arm_mm: f64,
    /// Focal-plane direction of alpha's joint zero (negative approach), deg.
    pub alpha_zero_deg: f64,
    /// Beta relative angle at beta's joint zero (negative approach), deg.
    pub beta_zero_deg: f64,
    /// Joint motion per commanded motion, (alpha, beta).
    pub gear_scale: [f64; 2],
    /// Offset of a positive approach from a negative one, (alpha, beta), deg.
    pub positive_offset_deg: [f64; 2],
}

/// Parameter names in fit order (for messages and tables).
pub const PARAM_NAMES: [&str; MODEL_PARAMS] = [
    "centre_x_mm",
    "centre_y_mm",
    "alpha_arm_mm",
    "beta_arm_mm",
    "alpha_zero_deg",
    "beta_zero_deg",
    "alpha_gear_scale",
    "beta_gear_scale",
    "alpha_positive_offset_deg",
    "beta_positive_offset_deg",
];

impl RobotModel {
    /// The model of a robot known only by its kinematics: unit gear scales, no offset.
    pub fn from_geometry(g: &RobotCalibration) -> Self {
        Self {
            centre_mm: [g.centre_mm.x_mm, g.centre_mm.y_mm],
            alpha_arm_mm: g.alpha_arm_mm,
            beta_arm_mm: g.beta_arm_mm,
            alpha_zero_deg: g.alpha_zero_deg,
            beta_zero_deg: g.beta_zero_deg,
            gear_scale: [1.0, 1.0],
            positive_offset_deg: [0.0, 0.0],
        }
    }

    /// The kinematic part.
    pub fn geometry(&self) -> RobotCalibration {
        RobotCalibration {
            centre_mm: tessera_geometry::Point2::new(self.centre_mm[0], self.centre_mm[1]),
            alpha_arm_mm: self.alpha_arm_mm,
            beta_arm_mm: self.beta_arm_mm,
            alpha_zero_deg: self.alpha_zero_deg,
            beta_zero_deg: self.beta_zero_deg,
        }
    }

    /// The parameters in fit order.
    pub fn to_array(&self) -> [f64; MODEL_PARAMS] {
        [
            self.centre_mm[0],
            self.centre_mm[1],
            self.alpha_arm_mm,
            self.beta_arm_mm,
            self.alpha_zero_deg,
            self.beta_zero_deg,
            self.gear_scale[0],
            self.gear_scale[1],
            self.positive_offset_deg[0],
            self.positive_offset_deg[1],
        ]
    }

    /// From parameters in fit order.
    pub fn from_array(a: [f64; MODEL_PARAMS]) -> Self {
        Self {
            centre_mm: [a[0], a[1]],
            alpha_arm_mm: a[2],
            beta_arm_mm: a[3],
            alpha_zero_deg: a[4],
            beta_zero_deg: a[5],
            gear_scale: [a[6], a[7]],
            positive_offset_deg: [a[8], a[9]],
        }
    }

    /// The arm directions `(A, A + B)` of the module docs, radians.
    fn directions_rad(&self, j: JointAngles, positive: [bool; 2]) -> (f64, f64) {
        let off = |k: usize| {
            if positive[k] {
                self.positive_offset_deg[k]
            } else {
                0.0
            }
        };
        let a = self.alpha_zero_deg + self.gear_scale[0] * j.alpha_deg + off(0);
        let b = self.beta_zero_deg + self.gear_scale[1] * j.beta_deg + off(1);
        (a.to_radians(), (a + b).to_radians())
    }

    /// Fibre position for commanded joints `j` approached in the directions `positive`, mm.
    pub fn fibre_mm(&self, j: JointAngles, positive: [bool; 2]) -> [f64; 2] {
        let (a, ab) = self.directions_rad(j, positive);
        [
            self.centre_mm[0] + self.alpha_arm_mm * a.cos() + self.beta_arm_mm * ab.cos(),
            self.centre_mm[1] + self.alpha_arm_mm * a.sin() + self.beta_arm_mm * ab.sin(),
        ]
    }

    /// The commanded joints that put the fibre at the same place as the kinematics `j` of
    /// [`Self::geometry`] would (a negative approach, or any approach once the compensation
    /// equals the play): the gear scale divided out.
    pub fn commanded_for(&self, j: JointAngles) -> JointAngles {
        JointAngles::new(
            j.alpha_deg / self.gear_scale[0],
            j.beta_deg / self.gear_scale[1],
        )
    }

    /// Partial derivatives of the fibre's (x, y) with respect to each parameter, fit order.
    pub fn jacobian(&self, j: JointAngles, positive: [bool; 2]) -> [[f64; MODEL_PARAMS]; 2] {
        let (a, ab) = self.directions_rad(j, positive);
        let (la, lb) = (self.alpha_arm_mm, self.beta_arm_mm);
        let rad = 1f64.to_radians();
        // d(fibre)/dA and d(fibre)/dB (B moves only the beta arm), per radian.
        let d_a = [-la * a.sin() - lb * ab.sin(), la * a.cos() + lb * ab.cos()];
        let d_b = [-lb * ab.sin(), lb * ab.cos()];
        let mut out = [[0.0; MODEL_PARAMS]; 2];
        for k in 0..2 {
            let row = &mut out[k];
            row[0] = if k == 0 { 1.0 } else { 0.0 };
            row[1] = if k == 1 { 1.0 } else { 0.0 };
            row[2] = if k == 0 { a.cos() } else { a.sin() };
            row[3] = if k == 0 { ab.cos() } else { ab.sin() };
            row[4] = d_a[k] * rad;
            row[5] = d_b[k] * rad;
            row[6] = d_a[k] * rad * j.alpha_deg;
            row[7] = d_b[k] * rad * j.beta_deg;
            row[8] = if positive[0] { d_a[k] * rad } else { 0.0 };
            row[9] = if positive[1] { d_b[k] * rad } else { 0.0 };
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tessera_geometry::Point2;

    fn model() -> RobotModel {
        RobotModel {
            centre_mm: [3.0, -2.0],
            alpha_arm_mm: 1.81,
            beta_arm_mm: 1.79,
            alpha_zero_deg: 17.0,
            beta_zero_deg: -0.4,
            gear_scale: [1.0002, 0.9998],
            positive_offset_deg: [0.3, -0.2],
        }
    }

    #[test]
    fn nominal_model_is_the_geometry() {
        let g = RobotCalibration {
            centre_mm: Point2::new(3.0, -2.0),
            alpha_arm_mm: 1.8,
            beta_arm_mm: 1.8,
            alpha_zero_deg: 17.0,
            beta_zero_deg: -0.4,
        };
        let m = RobotModel::from_geometry(&g);
        for k in 0..20 {
            let j = JointAngles::new(k as f64 * 17.0, k as f64 * 8.0);
            let p = g.forward(j);
            for pos in [[false, false], [true, true]] {
                let q = m.fibre_mm(j, pos);
                assert!((q[0] - p.x_mm).abs() < 1e-12 && (q[1] - p.y_mm).abs() < 1e-12);
            }
        }
        assert_eq!(RobotModel::from_array(m.to_array()), m);
        assert_eq!(m.geometry(), g);
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let m = model();
        for (j, pos) in [
            (JointAngles::new(40.0, 120.0), [true, false]),
            (JointAngles::new(300.0, 30.0), [false, true]),
            (JointAngles::new(181.0, 179.0), [true, true]),
        ] {
            let jac = m.jacobian(j, pos);
            for i in 0..MODEL_PARAMS {
                let h = 1e-6;
                let mut up = m.to_array();
                let mut dn = m.to_array();
                up[i] += h;
                dn[i] -= h;
                let fu = RobotModel::from_array(up).fibre_mm(j, pos);
                let fd = RobotModel::from_array(dn).fibre_mm(j, pos);
                for k in 0..2 {
                    let num = (fu[k] - fd[k]) / (2.0 * h);
                    assert!(
                        (num - jac[k][i]).abs() < 1e-6 * (1.0 + num.abs()),
                        "{} axis {k}: {num} vs {}",
                        PARAM_NAMES[i],
                        jac[k][i]
                    );
                }
            }
        }
    }

    #[test]
    fn a_positive_approach_shifts_by_the_offset() {
        let m = model();
        let j = JointAngles::new(50.0, 90.0);
        let neg = m.fibre_mm(j, [false, false]);
        let mut shifted = m;
        shifted.alpha_zero_deg += 0.3;
        let pos = m.fibre_mm(j, [true, false]);
        let same = shifted.fibre_mm(j, [false, false]);
        assert!((pos[0] - same[0]).abs() < 1e-12 && (pos[1] - same[1]).abs() < 1e-12);
        assert!((pos[0] - neg[0]).hypot(pos[1] - neg[1]) > 0.005);
        let c = m.commanded_for(j);
        assert!((c.alpha_deg * 1.0002 - 50.0).abs() < 1e-12);
    }
}
