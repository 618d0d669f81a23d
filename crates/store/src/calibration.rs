//! One robot's stored calibration: the kinematic parameters of `tessera-geometry`'s
//! [`RobotCalibration`], the drive parameters the firmware and the host compensate
//! (backlash, gear scale, datum offset per axis), and a fit uncertainty for each.
//!
//! The twelve parameters are listed once, in [`PARAMS`]; the SQL columns, the CSV and JSON
//! exchange formats and the diff all walk that list.

use serde::{Deserialize, Serialize};
use tessera_geometry::{Point2, RobotCalibration};

use crate::error::{Result, StoreError};

/// Number of calibrated parameters.
pub const PARAM_COUNT: usize = 12;

/// Description of one calibrated parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamInfo {
    /// Field and SQL column name (its `_sigma` column holds the uncertainty).
    pub name: &'static str,
    /// Unit, for tables.
    pub unit: &'static str,
    /// Smallest and largest value accepted (physical sanity, not a fit bound).
    pub range: (f64, f64),
}

/// The parameters, in storage order. Ranges: ASSUMPTION, wide physical sanity bounds (a
/// focal plane up to 10 m across, arms up to 100 mm, play up to 20 deg, gear scale within
/// 50 %): a value outside them is a unit or typing error, not a measurement.
pub const PARAMS: [ParamInfo; PARAM_COUNT] = [
    p("centre_x_mm", "mm", -5000.0, 5000.0),
    p("centre_y_mm", "mm", -5000.0, 5000.0),
    p("alpha_arm_mm", "mm", 1e-3, 100.0),
    p("beta_arm_mm", "mm", 1e-3, 100.0),
    p("alpha_zero_deg", "deg", -720.0, 720.0),
    p("beta_zero_deg", "deg", -720.0, 720.0),
    p("alpha_backlash_deg", "deg", 0.0, 20.0),
    p("beta_backlash_deg", "deg", 0.0, 20.0),
    p("alpha_gear_scale", "", 0.5, 1.5),
    p("beta_gear_scale", "", 0.5, 1.5),
    p("alpha_datum_offset_deg", "deg", -360.0, 360.0),
    p("beta_datum_offset_deg", "deg", -360.0, 360.0),
];

const fn p(name: &'static str, unit: &'static str, lo: f64, hi: f64) -> ParamInfo {
    ParamInfo {
        name,
        unit,
        range: (lo, hi),
    }
}

/// The twelve calibrated parameters of one robot, as values (`T = f64`) or as 1-sigma
/// uncertainties (`T = Option<f64>`, `None`: not fitted).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct CalibrationParams<T> {
    /// Alpha axis centre x on the focal plane, mm ([`RobotCalibration::centre_mm`]).
    pub centre_x_mm: T,
    /// Alpha axis centre y, mm.
    pub centre_y_mm: T,
    /// Alpha arm length, mm ([`RobotCalibration::alpha_arm_mm`]).
    pub alpha_arm_mm: T,
    /// Beta arm length (beta axis to fibre), mm ([`RobotCalibration::beta_arm_mm`]).
    pub beta_arm_mm: T,
    /// Focal-plane direction of alpha's joint zero, deg ([`RobotCalibration::alpha_zero_deg`]).
    pub alpha_zero_deg: T,
    /// Beta relative angle at beta's joint zero, deg ([`RobotCalibration::beta_zero_deg`]).
    pub beta_zero_deg: T,
    /// Alpha gear play at the joint (full width), deg: what the firmware's `Backlash`
    /// configuration key compensates.
    pub alpha_backlash_deg: T,
    /// Beta gear play at the joint, deg.
    pub beta_backlash_deg: T,
    /// Alpha joint motion per commanded motion (1 = the nominal gear ratio).
    pub alpha_gear_scale: T,
    /// Beta joint motion per commanded motion.
    pub beta_gear_scale: T,
    /// Where the alpha datum leaves the joint relative to the hard stop, deg: the datum's
    /// repeatable error. Not kinematic (alpha_zero carries the direction); it sets how close
    /// to the stop the usable range may start.
    pub alpha_datum_offset_deg: T,
    /// Where the beta datum leaves the joint relative to the hard stop, deg.
    pub beta_datum_offset_deg: T,
}

impl<T: Copy> CalibrationParams<T> {
    /// The values in [`PARAMS`] order.
    pub fn to_array(&self) -> [T; PARAM_COUNT] {
        [
            self.centre_x_mm,
            self.centre_y_mm,
            self.alpha_arm_mm,
            self.beta_arm_mm,
            self.alpha_zero_deg,
            self.beta_zero_deg,
            self.alpha_backlash_deg,
            self.beta_backlash_deg,
            self.alpha_gear_scale,
            self.beta_gear_scale,
            self.alpha_datum_offset_deg,
            self.beta_datum_offset_deg,
        ]
    }

    /// From values in [`PARAMS`] order.
    pub fn from_array(a: [T; PARAM_COUNT]) -> Self {
        let [
            centre_x_mm,
            centre_y_mm,
            alpha_arm_mm,
            beta_arm_mm,
            alpha_zero_deg,
            beta_zero_deg,
            alpha_backlash_deg,
            beta_backlash_deg,
            alpha_gear_scale,
            beta_gear_scale,
            alpha_datum_offset_deg,
            beta_datum_offset_deg,
        ] = a;
        Self {
            centre_x_mm,
            centre_y_mm,
            alpha_arm_mm,
            beta_arm_mm,
            alpha_zero_deg,
            beta_zero_deg,
            alpha_backlash_deg,
            beta_backlash_deg,
            alpha_gear_scale,
            beta_gear_scale,
            alpha_datum_offset_deg,
            beta_datum_offset_deg,
        }
    }
}

/// How well a fit explains its measurements.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FitQuality {
    /// RMS of the fibre-position residuals after the fit, um.
    pub rms_um: f64,
    /// Measurements used (after outlier rejection).
    pub points: u32,
}

/// One robot's calibration: values, uncertainties and fit quality.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// The parameters.
    pub value: CalibrationParams<f64>,
    /// Their 1-sigma uncertainties (`None`: not fitted, e.g. nominal or imported without).
    pub sigma: CalibrationParams<Option<f64>>,
    /// The fit's residual, if this calibration came from a fit.
    pub fit: Option<FitQuality>,
}

impl Calibration {
    /// The layout's nominal kinematics with no play, unit gear scale, zero datum offset and
    /// no uncertainties (what a robot has before its first campaign).
    pub fn nominal(geometry: &RobotCalibration) -> Self {
        Self::from_geometry(geometry, 0.0)
    }

    /// Kinematics from `geometry`, the same play on both axes, unit gear scale, zero datum
    /// offsets, no uncertainties.
    pub fn from_geometry(geometry: &RobotCalibration, backlash_deg: f64) -> Self {
        Self {
            value: CalibrationParams {
                centre_x_mm: geometry.centre_mm.x_mm,
                centre_y_mm: geometry.centre_mm.y_mm,
                alpha_arm_mm: geometry.alpha_arm_mm,
                beta_arm_mm: geometry.beta_arm_mm,
                alpha_zero_deg: geometry.alpha_zero_deg,
                beta_zero_deg: geometry.beta_zero_deg,
                alpha_backlash_deg: backlash_deg,
                beta_backlash_deg: backlash_deg,
                alpha_gear_scale: 1.0,
                beta_gear_scale: 1.0,
                alpha_datum_offset_deg: 0.0,
                beta_datum_offset_deg: 0.0,
            },
            sigma: CalibrationParams::default(),
            fit: None,
        }
    }

    /// The kinematic part, as every position in Tessera is computed
    /// ([`RobotCalibration::forward`], [`RobotCalibration::inverse`]).
    pub fn geometry(&self) -> RobotCalibration {
        let v = &self.value;
        RobotCalibration {
            centre_mm: Point2::new(v.centre_x_mm, v.centre_y_mm),
            alpha_arm_mm: v.alpha_arm_mm,
            beta_arm_mm: v.beta_arm_mm,
            alpha_zero_deg: v.alpha_zero_deg,
            beta_zero_deg: v.beta_zero_deg,
        }
    }

    /// Checks every value is finite and inside its [`ParamInfo::range`], every uncertainty
    /// finite and non-negative, the fit RMS finite and non-negative.
    pub fn validate(&self) -> Result<()> {
        let values = self.value.to_array();
        let sigmas = self.sigma.to_array();
        for ((info, v), s) in PARAMS.iter().zip(values).zip(sigmas) {
            let (lo, hi) = info.range;
            if !(v.is_finite() && v >= lo && v <= hi) {
                return Err(StoreError::invalid(
                    info.name,
                    format!("{v} {} is outside [{lo}, {hi}]", info.unit),
                ));
            }
            if let Some(s) = s
                && !(s.is_finite() && s >= 0.0)
            {
                return Err(StoreError::invalid(
                    format!("{}_sigma", info.name),
                    format!("{s} must be finite and >= 0"),
                ));
            }
        }
        if let Some(f) = self.fit
            && !(f.rms_um.is_finite() && f.rms_um >= 0.0)
        {
            return Err(StoreError::invalid(
                "fit_rms_um",
                format!("{} must be finite and >= 0", f.rms_um),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn geometry_round_trips_exactly() {
        let g = RobotCalibration {
            centre_mm: Point2::new(12.5, -3.25),
            alpha_arm_mm: 1.81,
            beta_arm_mm: 1.79,
            alpha_zero_deg: 17.0,
            beta_zero_deg: -0.4,
        };
        let c = Calibration::nominal(&g);
        assert_eq!(c.geometry(), g);
        c.validate().unwrap();
        assert_eq!(c.value.alpha_gear_scale, 1.0);
        assert_eq!(
            CalibrationParams::from_array(c.value.to_array()),
            c.value,
            "array order is the field order"
        );
    }

    #[test]
    fn validation_names_the_bad_value() {
        let g = RobotCalibration::nominal(Point2::ORIGIN, 1.8, 1.8);
        let mut c = Calibration::nominal(&g);
        c.value.beta_gear_scale = f64::NAN;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("beta_gear_scale"), "{e}");
        let mut c = Calibration::nominal(&g);
        c.value.alpha_backlash_deg = -0.1;
        assert!(c.validate().is_err());
        let mut c = Calibration::nominal(&g);
        c.sigma.alpha_arm_mm = Some(-1.0);
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("alpha_arm_mm_sigma")
        );
        // The edges are accepted.
        let mut c = Calibration::nominal(&g);
        c.value.alpha_backlash_deg = 0.0;
        c.value.beta_backlash_deg = 20.0;
        c.validate().unwrap();
    }
}
