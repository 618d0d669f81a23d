//! Refining a robot's calibration from its logged move history (online refinement): every
//! reconfiguration's moves (commanded joints, the approach of each axis, the backlash
//! compensation in force, and where the loop saw the fibre) are observations of the same
//! [`RobotModel`] a campaign fits, so the same fitter ([`fit_robot`]) learns from them, with
//! no campaign. DESI refits its positioners from their logged moves the same way
//! (desimeter's `fit_positioner`).
//!
//! # What the history can and cannot determine
//!
//! A reconfiguration moves each robot to a few random poses a night (the blind move, then
//! corrections of tens of um next to it), not through a designed pattern, and the approach
//! of each axis is whatever the plan's last segment did, not both ways at every pose. So the
//! refit is a Bayesian update rather than a fresh fit: a base calibration is a Gaussian prior
//! on every parameter ([`FitConfig::prior_sigma`]: its fitted 1-sigma, or
//! [`HistoryConfig::nominal_sigma`] for a parameter never fitted), and the moves logged after
//! it are the data. A parameter the moves do not see stays at its base value; one they see
//! moves toward what they say. The caller picks the base: `tessera calibrate --from-history`
//! takes the robot's last calibration that was not itself a refit (a campaign, an import, the
//! nominal one) and every move since, so each refit is one fit over all the fields so far
//! (an earlier refit as the prior would count its moves twice, and a chain of refits would
//! lose the correlations between the parameters, which the stored 1-sigmas do not keep).
//!
//! The positive-approach offset of each axis (the play against the compensation) is fitted
//! when both approaches occur in the data, and always from the compensation logged with each
//! move: the firmware's negative-approach frame does not depend on the compensation, a
//! positive approach lands `compensation - play` from it, so moves made under different
//! compensations (before and after an earlier refit wrote a new one) are one model.

use tessera_store::{Calibration, MoveRecord};

use crate::fit::{FitConfig, FitFailure, Observation, RobotFit, fit_robot};
use crate::model::{MODEL_PARAMS, RobotModel};
use crate::to_calibration;

/// Settings of a refit from history.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HistoryConfig {
    /// The fitter's settings. Default: [`FitConfig::default`] with `min_points` 3 and
    /// `min_direction_points` 1 (the prior regularises what few moves do not pin) and
    /// `extra_sigma_um` 2 um (the loop's estimate has the turbulence fit subtracted).
    pub fit: FitConfig,
    /// Fewest measured moves (distinct poses) for a refit. Default 3.
    pub min_moves: usize,
    /// Fewest moves for outlier rejection: below it every move is kept (the rejection's
    /// robust scale is the median residual, meaningless over a handful of points; one
    /// field's three moves would lose one whenever one residual is twice the others).
    /// Default 10.
    pub min_moves_for_rejection: usize,
    /// Newest moves of a robot used at most. Default 2,000 (a year of fields).
    pub max_moves: usize,
    /// Two logged moves whose commanded joints differ by less than this on both axes are the
    /// same pose (a robot the loop did not correct is logged again each iteration): the
    /// newest measurement of it is kept, deg. Default 1e-4 (below the wire's angle unit).
    pub same_pose_deg: f64,
    /// 1-sigma per axis of a logged measured position, um. ASSUMPTION: 3 um, DESI's
    /// centroiding floor (PARAMETERS.md), which the loop's estimate (turbulence fitted, two
    /// exposures) is of the order of.
    pub measurement_sigma_um: f64,
    /// Prior 1-sigma of a parameter that was never fitted, fit order
    /// ([`crate::model::PARAM_NAMES`]). Default: 20 um centres, 10 um arms, 0.5 deg zeros
    /// (`tessera_geometry::CalibrationSpread::default`, the manufacturing tolerances the
    /// nominal calibration is off by; ASSUMPTION there), gear scales 3e-4
    /// ([`FitConfig::gear_scale_prior_sigma`]), positive-approach offsets 0.5 deg.
    /// ASSUMPTION for the last: the catalogue compensation is off a gear's play by a few
    /// tenths of a degree (a small planetary's play depends on how its stages meshed).
    pub nominal_sigma: [f64; MODEL_PARAMS],
}

impl Default for HistoryConfig {
    fn default() -> Self {
        let spread = tessera_geometry::CalibrationSpread::default();
        Self {
            fit: FitConfig {
                min_points: 3,
                min_direction_points: 1,
                extra_sigma_um: 2.0,
                ..FitConfig::default()
            },
            min_moves: 3,
            min_moves_for_rejection: 10,
            max_moves: 2000,
            same_pose_deg: 1e-4,
            measurement_sigma_um: 3.0,
            nominal_sigma: [
                spread.centre_mm,
                spread.centre_mm,
                spread.arm_mm,
                spread.arm_mm,
                spread.alpha_zero_deg,
                spread.beta_zero_deg,
                3e-4,
                3e-4,
                0.5,
                0.5,
            ],
        }
    }
}

/// Why a robot was not refitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HistoryError {
    /// Nothing new was logged for the robot since its calibration (or its last refit).
    #[error("no moves logged since its calibration")]
    NoMoves,
    /// Too few measured poses.
    #[error("{have} measured moves since its calibration, at least {need} needed")]
    TooFewMoves {
        /// Distinct measured poses.
        have: usize,
        /// Needed.
        need: usize,
    },
    /// The fit failed.
    #[error("the fit failed: {0}")]
    Fit(#[from] FitFailure),
}

/// A refitted robot.
#[derive(Debug, Clone, PartialEq)]
pub struct HistoryFit {
    /// The fit.
    pub fit: RobotFit,
    /// Its database row (the play from the compensation in force now).
    pub calibration: Calibration,
    /// Distinct measured poses used.
    pub moves: usize,
}

/// The prior of a refit: the model of `current` (whose compensation in force is
/// `compensation_deg`) and its prior 1-sigma per parameter. A calibration without a fit
/// (nominal, imported) says nothing of the play: the compensation is taken as right (offset
/// 0) with [`HistoryConfig::nominal_sigma`].
pub fn prior_of(
    current: &Calibration,
    compensation_deg: [f64; 2],
    cfg: &HistoryConfig,
) -> (RobotModel, [f64; MODEL_PARAMS]) {
    let fitted = current.fit.is_some();
    let mut model = crate::model_of(current, compensation_deg);
    if !fitted {
        model.positive_offset_deg = [0.0, 0.0];
    }
    let s = &current.sigma;
    let stored = [
        s.centre_x_mm,
        s.centre_y_mm,
        s.alpha_arm_mm,
        s.beta_arm_mm,
        s.alpha_zero_deg,
        s.beta_zero_deg,
        s.alpha_gear_scale,
        s.beta_gear_scale,
        s.alpha_backlash_deg,
        s.beta_backlash_deg,
    ];
    let mut sigma = cfg.nominal_sigma;
    for (out, st) in sigma.iter_mut().zip(stored) {
        if let (true, Some(v)) = (fitted, st.filter(|v| v.is_finite() && *v > 0.0)) {
            *out = v;
        }
    }
    (model, sigma)
}

/// The observations in `moves` (any order): measured moves with a known approach on both
/// axes, one per pose (the newest), newest first, at most [`HistoryConfig::max_moves`]. A
/// positive approach made under another compensation than `compensation_deg` has its
/// commanded angle shifted by the difference over the gear scale, so that one offset (that of
/// `compensation_deg`) describes every move (module docs).
pub fn observations(
    moves: &[(i64, MoveRecord)],
    compensation_deg: [f64; 2],
    gear_scale: [f64; 2],
    cfg: &HistoryConfig,
) -> Vec<Observation> {
    let mut sorted: Vec<&(i64, MoveRecord)> = moves.iter().collect();
    sorted.sort_by_key(|(batch, _)| std::cmp::Reverse(*batch));
    let mut kept: Vec<&MoveRecord> = Vec::new();
    for (_, m) in sorted {
        if m.measured_mm.is_none() || m.approach_positive.iter().any(Option::is_none) {
            continue;
        }
        let same = |k: &&MoveRecord| {
            (k.commanded.alpha_deg - m.commanded.alpha_deg).abs() < cfg.same_pose_deg
                && (k.commanded.beta_deg - m.commanded.beta_deg).abs() < cfg.same_pose_deg
        };
        if !kept.iter().any(same) {
            kept.push(m);
        }
        if kept.len() >= cfg.max_moves {
            break;
        }
    }
    kept.iter()
        .filter_map(|m| {
            let p = m.measured_mm?;
            let positive = [m.approach_positive[0]?, m.approach_positive[1]?];
            let c = m.compensation_deg.unwrap_or(compensation_deg);
            let mut j = m.commanded;
            if positive[0] {
                j.alpha_deg += (c[0] - compensation_deg[0]) / gear_scale[0];
            }
            if positive[1] {
                j.beta_deg += (c[1] - compensation_deg[1]) / gear_scale[1];
            }
            Some(Observation {
                commanded: j,
                positive,
                measured_mm: [p.x_mm, p.y_mm],
                sigma_mm: cfg.measurement_sigma_um * 1e-3,
            })
        })
        .collect()
}

/// Refits a robot whose calibration is `current` (the compensation in force now:
/// `compensation_deg`) from the moves logged since (`(batch id, move)`).
pub fn refit_from_history(
    current: &Calibration,
    compensation_deg: [f64; 2],
    moves: &[(i64, MoveRecord)],
    cfg: &HistoryConfig,
) -> Result<HistoryFit, HistoryError> {
    if moves.is_empty() {
        return Err(HistoryError::NoMoves);
    }
    let (prior, sigma) = prior_of(current, compensation_deg, cfg);
    let obs = observations(moves, compensation_deg, prior.gear_scale, cfg);
    if obs.len() < cfg.min_moves {
        return Err(HistoryError::TooFewMoves {
            have: obs.len(),
            need: cfg.min_moves,
        });
    }
    let fit_cfg = FitConfig {
        prior_sigma: sigma,
        outlier_sigmas: if obs.len() < cfg.min_moves_for_rejection {
            f64::INFINITY
        } else {
            cfg.fit.outlier_sigmas
        },
        ..cfg.fit
    };
    let fit = fit_robot(&prior, &obs, &fit_cfg)?;
    let mut calibration = to_calibration(&fit, compensation_deg);
    // The datum offsets are not part of the model: kept as they were.
    calibration.value.alpha_datum_offset_deg = current.value.alpha_datum_offset_deg;
    calibration.value.beta_datum_offset_deg = current.value.beta_datum_offset_deg;
    calibration.sigma.alpha_datum_offset_deg = current.sigma.alpha_datum_offset_deg;
    calibration.sigma.beta_datum_offset_deg = current.sigma.beta_datum_offset_deg;
    keep_unfitted_play(&mut calibration, current, &fit);
    Ok(HistoryFit {
        moves: obs.len(),
        fit,
        calibration,
    })
}

/// An offset the moves could not free (one approach only) keeps the earlier play and its
/// uncertainty instead of [`to_calibration`]'s "play = compensation" of an unfitted offset,
/// which is right only when the compensation is the stored play.
fn keep_unfitted_play(out: &mut Calibration, current: &Calibration, fit: &RobotFit) {
    if current.fit.is_none() {
        return;
    }
    if fit.sigma[8].is_none() {
        out.value.alpha_backlash_deg = current.value.alpha_backlash_deg;
        out.sigma.alpha_backlash_deg = current.sigma.alpha_backlash_deg;
    }
    if fit.sigma[9].is_none() {
        out.value.beta_backlash_deg = current.value.beta_backlash_deg;
        out.sigma.beta_backlash_deg = current.sigma.beta_backlash_deg;
    }
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};
    use tessera_geometry::{JointAngles, Point2, RobotCalibration};

    use super::*;
    use crate::tests::truth;

    /// The catalogue compensation the firmware applies to a robot never calibrated, deg.
    const CATALOGUE_DEG: [f64; 2] = [0.9, 0.9];

    fn nominal() -> Calibration {
        let g = RobotCalibration::nominal(Point2::new(6.2, -3.1), 1.8, 1.8);
        Calibration::from_geometry(&g, CATALOGUE_DEG[0])
    }

    /// `n` random fields' moves of one robot: random poses and approaches, measured with
    /// `noise_um` per axis, under the compensation `comp` (the truth's offsets are against
    /// [`CATALOGUE_DEG`]).
    fn history(n: usize, noise_um: f64, comp: [f64; 2], seed: u64) -> Vec<(i64, MoveRecord)> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let g = Normal::new(0.0, noise_um * 1e-3).unwrap();
        let t = truth();
        (0..n)
            .map(|k| {
                let j =
                    JointAngles::new(rng.random_range(0.0..360.0), rng.random_range(0.0..180.0));
                let positive = [rng.random_bool(0.5), rng.random_bool(0.5)];
                let mut model = t;
                for a in 0..2 {
                    model.positive_offset_deg[a] += comp[a] - CATALOGUE_DEG[a];
                }
                let p = model.fibre_mm(j, positive);
                let measured = Point2::new(p[0] + g.sample(&mut rng), p[1] + g.sample(&mut rng));
                let record = MoveRecord {
                    robot: 0,
                    target_mm: measured,
                    commanded: j,
                    measured_mm: Some(measured),
                    residual_um: Some([0.0, 0.0]),
                    approach_positive: [Some(positive[0]), Some(positive[1])],
                    compensation_deg: Some(comp),
                };
                (k as i64, record)
            })
            .collect()
    }

    /// RMS error, um, of `model` against the truth over fresh random poses and approaches:
    /// what a blind move would miss by.
    fn blind_rms_um(model: &RobotModel) -> f64 {
        let mut rng = ChaCha8Rng::seed_from_u64(99);
        let t = truth();
        let mut sq = 0.0;
        let n = 400;
        for _ in 0..n {
            let j = JointAngles::new(rng.random_range(0.0..360.0), rng.random_range(0.0..180.0));
            let pos = [rng.random_bool(0.5), rng.random_bool(0.5)];
            let (a, b) = (model.fibre_mm(j, pos), t.fibre_mm(j, pos));
            sq += (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2);
        }
        (sq / n as f64).sqrt() * 1e3
    }

    #[test]
    fn a_refit_from_history_moves_the_calibration_toward_the_truth() {
        let cfg = HistoryConfig::default();
        let (prior, _) = prior_of(&nominal(), CATALOGUE_DEG, &cfg);
        let before = blind_rms_um(&prior);
        let mut last = before;
        for fields in [6, 20, 60] {
            let moves = history(fields, 3.0, CATALOGUE_DEG, 7);
            let f = refit_from_history(&nominal(), CATALOGUE_DEG, &moves, &cfg).unwrap();
            let after = blind_rms_um(&f.fit.model);
            assert_eq!(f.moves, fields);
            // Better than the nominal calibration, better with more moves, and not better
            // than 3 um measurements can make it.
            assert!(
                after < 0.2 * before && after < last + 0.5,
                "{fields}: {after} vs {before}"
            );
            assert!(
                after > 0.05,
                "{fields}: {after} um is too good for 3 um noise"
            );
            last = after;
        }
        assert!(last < 3.0, "60 fields: {last} um");
        let f = refit_from_history(
            &nominal(),
            CATALOGUE_DEG,
            &history(60, 3.0, CATALOGUE_DEG, 7),
            &cfg,
        )
        .unwrap();
        let play = [
            f.calibration.value.alpha_backlash_deg,
            f.calibration.value.beta_backlash_deg,
        ];
        assert!(
            (play[0] - 0.35).abs() < 0.1 && (play[1] - 1.25).abs() < 0.15,
            "{play:?}"
        );
        assert!(before > 20.0 && before < 80.0, "{before}");
    }

    #[test]
    fn moves_under_another_compensation_are_one_model() {
        let cfg = HistoryConfig::default();
        let mut moves = history(30, 0.0, CATALOGUE_DEG, 3);
        moves.extend(
            history(30, 0.0, [0.4, 1.2], 4)
                .into_iter()
                .map(|(b, m)| (b + 100, m)),
        );
        let f = refit_from_history(&nominal(), CATALOGUE_DEG, &moves, &cfg).unwrap();
        assert!(f.fit.rms_um < 0.5, "{} um", f.fit.rms_um);
        assert!(blind_rms_um(&f.fit.model) < 0.5);
    }

    #[test]
    fn empty_or_unmeasured_history_is_a_typed_error() {
        let cfg = HistoryConfig::default();
        assert_eq!(
            refit_from_history(&nominal(), CATALOGUE_DEG, &[], &cfg),
            Err(HistoryError::NoMoves)
        );
        let mut moves = history(5, 1.0, CATALOGUE_DEG, 1);
        for (_, m) in &mut moves[1..] {
            m.measured_mm = None;
        }
        assert_eq!(
            refit_from_history(&nominal(), CATALOGUE_DEG, &moves, &cfg),
            Err(HistoryError::TooFewMoves { have: 1, need: 3 })
        );
        // The same pose logged three times (a robot left still) is one move.
        let one = moves[0].1;
        let same: Vec<(i64, MoveRecord)> = (0..3).map(|b| (b, one)).collect();
        assert!(matches!(
            refit_from_history(&nominal(), CATALOGUE_DEG, &same, &cfg),
            Err(HistoryError::TooFewMoves { have: 1, .. })
        ));
    }

    /// A campaign's calibration as the base: its 1-sigmas are the prior, and a play the
    /// moves cannot see (every move approached negatively) keeps the campaign's value.
    #[test]
    fn a_campaign_base_keeps_what_the_moves_do_not_see() {
        let cfg = HistoryConfig::default();
        let mut base = nominal();
        let t = truth();
        base.value.centre_x_mm = t.centre_mm[0] + 0.004;
        base.value.alpha_backlash_deg = 0.42;
        base.value.beta_backlash_deg = 1.1;
        base.sigma.centre_x_mm = Some(0.001);
        base.sigma.alpha_backlash_deg = Some(0.05);
        base.sigma.beta_backlash_deg = Some(0.05);
        base.fit = Some(tessera_store::FitQuality {
            rms_um: 5.0,
            points: 36,
        });
        let mut moves = history(20, 2.0, [0.42, 1.1], 11);
        for (_, m) in &mut moves {
            m.approach_positive = [Some(false), Some(false)];
        }
        let f = refit_from_history(&base, [0.42, 1.1], &moves, &cfg).unwrap();
        let v = &f.calibration.value;
        assert_eq!((v.alpha_backlash_deg, v.beta_backlash_deg), (0.42, 1.1));
        assert_eq!(f.calibration.sigma.alpha_backlash_deg, Some(0.05));
        assert!(f.fit.sigma[8].is_none() && f.fit.sigma[9].is_none());
        // The centre moves toward the truth from 4 um off, not past it.
        let off_um = (v.centre_x_mm - t.centre_mm[0]) * 1e3;
        assert!(off_um > -2.0 && off_um < 3.5, "{off_um} um");
        assert!(f.fit.sigma[0].is_some_and(|s| s < 0.001));
    }
}
