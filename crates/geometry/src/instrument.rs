//! Instrument configuration: arm lengths, pitch, joint ranges and collision shapes.
//!
//! Nothing here is a constant of the code: [`InstrumentConfig::tessera`] and
//! [`InstrumentConfig::sdss_v`] are presets, and any other instrument is a value of this struct
//! (JSON-serialisable, so it can live in a file).

use serde::{Deserialize, Serialize};

use crate::error::GeometryError;
use crate::kinematics::{Elbow, JointAngles, JointRanges, RobotCalibration};
use crate::shapes::Capsule;

/// Where the beta arm's collision capsule lies along the arm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BetaArmShape {
    /// Capsule axis starts this far from the elbow along the beta arm, mm (0 = at the elbow).
    pub start_from_elbow_mm: f64,
    /// Capsule axis ends this far beyond the fibre along the beta arm, mm (0 = at the fibre).
    pub end_beyond_fibre_mm: f64,
    /// Capsule radius around the axis, mm (half the arm width plus any safety buffer).
    pub radius_mm: f64,
}

/// Geometry of one kind of positioner array.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InstrumentConfig {
    /// Short name, e.g. `"tessera"`.
    pub name: String,
    /// Distance between neighbouring positioner centres, mm.
    pub pitch_mm: f64,
    /// Nominal alpha arm length, mm.
    pub alpha_arm_mm: f64,
    /// Nominal beta arm length (beta axis to fibre), mm.
    pub beta_arm_mm: f64,
    /// Usable joint ranges.
    pub joint_ranges: JointRanges,
    /// Inverse-kinematics solution used for targets.
    pub elbow: Elbow,
    /// Beta-arm collision capsule.
    pub beta_arm: BetaArmShape,
    /// Radius of the keep-out disk around each fiducial, mm.
    pub fiducial_keepout_radius_mm: f64,
}

impl InstrumentConfig {
    /// Tessera / MUST / WST positioners.
    ///
    /// * Arms 1.8 / 1.8 mm (paper: patrol disk 7.2 mm diameter), pitch 6.2 mm (public MUST
    ///   description, PARAMETERS.md).
    /// * Joint ranges: alpha [0, 360] deg, beta [0, 180] deg. ASSUMPTION: the paper datums both
    ///   axes on a hard stop reached toward -360 deg, so joint zero sits at a stop; one turn of
    ///   alpha and a half turn of beta is the usual theta-phi range.
    /// * Beta capsule radius 0.6 mm, from the elbow to the fibre. ASSUMPTION (the paper gives no
    ///   arm width): a 1.0 mm wide beta arm carrying the fibre ferrule, plus 0.1 mm a side for
    ///   calibration and tracking error (paper: uncalibrated end-effector error 5-13 um, datum
    ///   repeatability <= 50 um).
    /// * Fiducial keep-out radius 1.0 mm. ASSUMPTION: a back-lit fibre in a ~1 mm ferrule plus
    ///   margin. At 6.2 mm pitch a beta arm can reach no closer than 2.0 mm to a neighbouring
    ///   site, so fiducials at lattice sites never constrain this instrument.
    pub fn tessera() -> Self {
        Self {
            name: "tessera".into(),
            pitch_mm: 6.2,
            alpha_arm_mm: 1.8,
            beta_arm_mm: 1.8,
            joint_ranges: JointRanges {
                alpha_min_deg: 0.0,
                alpha_max_deg: 360.0,
                beta_min_deg: 0.0,
                beta_max_deg: 180.0,
            },
            elbow: Elbow::Positive,
            beta_arm: BetaArmShape {
                start_from_elbow_mm: 0.0,
                end_beyond_fibre_mm: 0.0,
                radius_mm: 0.6,
            },
            fiducial_keepout_radius_mm: 1.0,
        }
    }

    /// SDSS-V robotic focal plane (as modelled by its planner, kaiju): 7.4 mm alpha arm, ~15 mm
    /// from the beta axis to the fibre, 22.4 mm pitch, 2 mm collision buffer around the beta arm.
    /// Joint ranges alpha [0, 360], beta [0, 180] deg. Fiducial keep-out 1.5 mm is an
    /// ASSUMPTION.
    pub fn sdss_v() -> Self {
        Self {
            name: "sdss-v".into(),
            pitch_mm: 22.4,
            alpha_arm_mm: 7.4,
            beta_arm_mm: 15.0,
            joint_ranges: JointRanges {
                alpha_min_deg: 0.0,
                alpha_max_deg: 360.0,
                beta_min_deg: 0.0,
                beta_max_deg: 180.0,
            },
            elbow: Elbow::Positive,
            beta_arm: BetaArmShape {
                start_from_elbow_mm: 0.0,
                end_beyond_fibre_mm: 0.0,
                radius_mm: 2.0,
            },
            fiducial_keepout_radius_mm: 1.5,
        }
    }

    /// Check every length is positive and finite and the ranges are ordered.
    pub fn validate(&self) -> Result<(), GeometryError> {
        let pos = [
            ("pitch_mm", self.pitch_mm),
            ("alpha_arm_mm", self.alpha_arm_mm),
            ("beta_arm_mm", self.beta_arm_mm),
            ("beta_arm.radius_mm", self.beta_arm.radius_mm),
        ];
        for (name, v) in pos {
            if !(v.is_finite() && v > 0.0) {
                return Err(GeometryError::InvalidConfig(format!(
                    "{name} must be positive, got {v}"
                )));
            }
        }
        let nonneg = [
            (
                "beta_arm.start_from_elbow_mm",
                self.beta_arm.start_from_elbow_mm,
            ),
            (
                "beta_arm.end_beyond_fibre_mm",
                self.beta_arm.end_beyond_fibre_mm,
            ),
            (
                "fiducial_keepout_radius_mm",
                self.fiducial_keepout_radius_mm,
            ),
        ];
        for (name, v) in nonneg {
            if !(v.is_finite() && v >= 0.0) {
                return Err(GeometryError::InvalidConfig(format!(
                    "{name} must be >= 0, got {v}"
                )));
            }
        }
        if self.beta_arm.start_from_elbow_mm >= self.beta_arm_mm + self.beta_arm.end_beyond_fibre_mm
        {
            return Err(GeometryError::InvalidConfig(
                "beta capsule starts beyond its end".into(),
            ));
        }
        self.joint_ranges.validate()
    }

    /// Outer patrol radius, mm.
    pub fn patrol_radius_mm(&self) -> f64 {
        self.alpha_arm_mm + self.beta_arm_mm
    }

    /// Farthest any part of a robot's collision shape can be from its centre, mm (nominal arms).
    pub fn envelope_radius_mm(&self) -> f64 {
        self.alpha_arm_mm
            + self.beta_arm_mm
            + self.beta_arm.end_beyond_fibre_mm
            + self.beta_arm.radius_mm
    }

    /// The beta arm's collision capsule for a robot at joint angles `j`.
    pub fn beta_capsule(&self, cal: &RobotCalibration, j: JointAngles) -> Capsule {
        beta_capsule(&self.beta_arm, cal, j)
    }
}

/// The beta arm's collision capsule for calibration `cal` at joint angles `j`.
pub fn beta_capsule(shape: &BetaArmShape, cal: &RobotCalibration, j: JointAngles) -> Capsule {
    let elbow = cal.elbow(j);
    let dir = crate::point::Point2::polar(1.0, cal.beta_direction_deg(j));
    Capsule {
        a: elbow + dir * shape.start_from_elbow_mm,
        b: elbow + dir * (cal.beta_arm_mm + shape.end_beyond_fibre_mm),
        radius_mm: shape.radius_mm,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::point::Point2;

    #[test]
    fn presets_validate() {
        InstrumentConfig::tessera().validate().unwrap();
        InstrumentConfig::sdss_v().validate().unwrap();
        let mut bad = InstrumentConfig::tessera();
        bad.pitch_mm = -1.0;
        assert!(bad.validate().is_err());
    }

    #[test]
    fn capsule_runs_from_elbow_to_fibre() {
        let ins = InstrumentConfig::tessera();
        let cal = RobotCalibration::nominal(Point2::ORIGIN, 1.8, 1.8);
        let c = ins.beta_capsule(&cal, JointAngles::new(0.0, 90.0));
        assert!(c.a.distance(Point2::new(1.8, 0.0)) < 1e-12);
        assert!(c.b.distance(Point2::new(1.8, 1.8)) < 1e-12);
        assert!((ins.envelope_radius_mm() - 4.2).abs() < 1e-12);
    }
}
