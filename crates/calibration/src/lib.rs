//! # tessera-calibration
//!
//! Learns each robot's calibration from Fiber View Camera measurements of its own moves: the
//! alpha-axis centre, both arm lengths, both joint zeros, the gear scale of each axis and the
//! gear play of each axis, with 1-sigma uncertainties, by nonlinear least squares with
//! outlier rejection ([`fit_robot`]). The measurement model is in [`model`]; the conversion
//! to and from the robot database's [`tessera_store::Calibration`] is [`to_calibration`] and
//! [`model_of`].
//!
//! The fit knows nothing of buses or cameras: it takes, per pose, the commanded joint angles,
//! the direction each axis last moved in, and the measured fibre position. The calibration
//! campaign that produces those (`tessera_host::calibrate`) and the command
//! (`tessera calibrate`) are above it. [`history`] refits a robot from the moves the
//! reconfigurations logged ([`refit_from_history`]: `tessera calibrate --from-history`,
//! `tessera reconfigure --refine`). Real focal planes do the same: DESI fits each
//! positioner's calibration from its logged moves and FVC positions (desimeter), SDSS-V keeps
//! per-robot calibration tables.

pub mod fit;
pub mod history;
pub mod model;

pub use fit::{FitConfig, FitFailure, Observation, RobotFit, fit_robot};
pub use history::{HistoryConfig, HistoryError, HistoryFit, refit_from_history};
pub use model::{MODEL_PARAMS, PARAM_NAMES, RobotModel};

use tessera_store::{Calibration, CalibrationParams, FitQuality};

/// The database row of a fit. `compensation_deg` is the backlash compensation (alpha, beta)
/// the firmware applied while the poses were taken: the play is that minus the fitted
/// positive-approach offset ([`model`] docs). An offset that was not fitted leaves the play at
/// the compensation, without an uncertainty.
pub fn to_calibration(fit: &RobotFit, compensation_deg: [f64; 2]) -> Calibration {
    let m = &fit.model;
    let s = &fit.sigma;
    let play = |k: usize| (compensation_deg[k] - m.positive_offset_deg[k]).max(0.0);
    Calibration {
        value: CalibrationParams {
            centre_x_mm: m.centre_mm[0],
            centre_y_mm: m.centre_mm[1],
            alpha_arm_mm: m.alpha_arm_mm,
            beta_arm_mm: m.beta_arm_mm,
            alpha_zero_deg: m.alpha_zero_deg,
            beta_zero_deg: m.beta_zero_deg,
            alpha_backlash_deg: play(0),
            beta_backlash_deg: play(1),
            alpha_gear_scale: m.gear_scale[0],
            beta_gear_scale: m.gear_scale[1],
            alpha_datum_offset_deg: 0.0,
            beta_datum_offset_deg: 0.0,
        },
        sigma: CalibrationParams {
            centre_x_mm: s[0],
            centre_y_mm: s[1],
            alpha_arm_mm: s[2],
            beta_arm_mm: s[3],
            alpha_zero_deg: s[4],
            beta_zero_deg: s[5],
            alpha_backlash_deg: s[8],
            beta_backlash_deg: s[9],
            alpha_gear_scale: s[6],
            beta_gear_scale: s[7],
            alpha_datum_offset_deg: None,
            beta_datum_offset_deg: None,
        },
        fit: Some(FitQuality {
            rms_um: fit.rms_um,
            points: u32::try_from(fit.points).unwrap_or(u32::MAX),
        }),
    }
}

/// The model of a stored calibration when the firmware compensates `compensation_deg`: the
/// positive-approach offset is the compensation minus the stored play (0 once the
/// compensation written is the stored play).
pub fn model_of(c: &Calibration, compensation_deg: [f64; 2]) -> RobotModel {
    let v = &c.value;
    RobotModel {
        centre_mm: [v.centre_x_mm, v.centre_y_mm],
        alpha_arm_mm: v.alpha_arm_mm,
        beta_arm_mm: v.beta_arm_mm,
        alpha_zero_deg: v.alpha_zero_deg,
        beta_zero_deg: v.beta_zero_deg,
        gear_scale: [v.alpha_gear_scale, v.beta_gear_scale],
        positive_offset_deg: [
            compensation_deg[0] - v.alpha_backlash_deg,
            compensation_deg[1] - v.beta_backlash_deg,
        ],
    }
}

#[cfg(test)]
mod tests;
