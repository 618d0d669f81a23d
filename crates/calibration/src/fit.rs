//! Fitting one robot's [`RobotModel`] to the camera's measurements of its poses: weighted
//! nonlinear least squares (Levenberg-Marquardt, the `levenberg-marquardt` crate, a port of
//! MINPACK's `lmder`), 1-sigma uncertainties from the covariance `s^2 (J^T J)^-1` at the
//! solution (`s^2` the reduced chi-square, so they follow the scatter actually seen), and
//! outlier rejection on the robust scale of the residuals.
//!
//! A parameter the poses cannot pin is held at its prior and reported without an
//! uncertainty: a gear scale needs commanded angles spread over [`FitConfig::min_span_deg`], a
//! positive-approach offset needs [`FitConfig::min_direction_points`] poses approached each
//! way. A fit that fails any of its checks ([`FitFailure`]) is an error: the caller flags the
//! robot instead of keeping a doubtful calibration.

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::{DMatrix, DVector, Dyn, Owned};
use tessera_geometry::JointAngles;

use crate::model::{MODEL_PARAMS, PARAM_NAMES, RobotModel};

/// One camera measurement of one robot at one pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// The joint angles the robot was commanded (and reports), deg.
    pub commanded: JointAngles,
    /// Whether each axis (alpha, beta) made its last motion before the image in the positive
    /// direction.
    pub positive: [bool; 2],
    /// Measured fibre position on the focal plane, mm.
    pub measured_mm: [f64; 2],
    /// The measurement's own 1-sigma per axis (centroid and fiducial transform), mm.
    pub sigma_mm: f64,
}

/// Settings of the fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitConfig {
    /// Error added in quadrature to every measurement's own sigma, per axis, um: what the
    /// centroid's sigma does not include. Default 4 um, the dome turbulence the twin's camera
    /// renders (`tessera_metrology::turbulence::Turbulence::default()`; DESI sees 3-8 um).
    /// It sets the relative weights only: the uncertainties are scaled by the scatter seen.
    pub extra_sigma_um: f64,
    /// A point farther than this many robust sigmas (per axis) from the fit is rejected and
    /// the fit repeated. Default 4: a 2-D Gaussian point lies beyond it with probability
    /// `exp(-8)` = 3e-4.
    pub outlier_sigmas: f64,
    /// Rounds of rejection and refit at most. Default 3.
    pub rejection_rounds: usize,
    /// Fewest points (after rejection) for a fit. Default 12: 24 equations for at most 10
    /// parameters.
    pub min_points: usize,
    /// Largest fraction of the points that may be rejected. Default 0.25.
    pub max_rejected_fraction: f64,
    /// Fewest poses approached in each direction for an axis's positive-approach offset to
    /// be fitted. Default 3.
    pub min_direction_points: usize,
    /// Smallest spread of an axis's commanded angles for its gear scale to be fitted, deg.
    /// Default 90.
    pub min_span_deg: f64,
    /// A fit whose RMS residual exceeds this fails, um. Default 15 um: three times the
    /// turbulence plus centroid noise of one image, so only a robot the model does not
    /// describe (slipping, colliding, misidentified spots) fails it.
    pub max_rms_um: f64,
    /// Largest departure of an arm length from its prior, mm. Default 0.2 mm (20 times the
    /// 10 um manufacturing tolerance).
    pub max_arm_change_mm: f64,
    /// Largest departure of the centre from its prior, mm. Default 0.5 mm.
    pub max_centre_change_mm: f64,
    /// Largest departure of a gear scale from 1. Default 0.01 (1 %, 50 times the twin's
    /// assumed ratio tolerance).
    pub max_scale_change: f64,
    /// Largest positive-approach offset, deg. Default 5.
    pub max_offset_deg: f64,
    /// Prior 1-sigma of each gear scale around the prior model's value (a Gaussian prior term
    /// of the least squares; `f64::INFINITY`: none). Default 3e-4. ASSUMPTION: the gear's
    /// transmission error seen as a ratio error is a few 1e-4 (a tooth-count ratio is exact;
    /// the twin draws +/- 2e-4). A campaign pins the alpha scale to ~1e-4 on its own (3.6 mm
    /// lever over 340 deg) but the beta scale only to ~1e-3 (1.8 mm over 150 deg, 4 um of
    /// turbulence per image): without the prior, the noise of the beta fit would be written
    /// into the calibration.
    pub gear_scale_prior_sigma: f64,
    /// Prior 1-sigma of every parameter around the prior model's value, fit order
    /// ([`crate::model::PARAM_NAMES`]); `f64::INFINITY`: none (the default for all ten: a
    /// campaign's poses determine every parameter they free). A refit from a short move
    /// history sets them ([`crate::history`]): the result is then the most probable
    /// calibration given the earlier one and the new moves, and a parameter the moves barely
    /// see stays near its earlier value instead of taking the noise. The gear scales take the
    /// smaller of this and [`Self::gear_scale_prior_sigma`].
    pub prior_sigma: [f64; MODEL_PARAMS],
}

impl Default for FitConfig {
    fn default() -> Self {
        Self {
            extra_sigma_um: 4.0,
            outlier_sigmas: 4.0,
            rejection_rounds: 3,
            min_points: 12,
            max_rejected_fraction: 0.25,
            min_direction_points: 3,
            min_span_deg: 90.0,
            max_rms_um: 15.0,
            max_arm_change_mm: 0.2,
            max_centre_change_mm: 0.5,
            max_scale_change: 0.01,
            max_offset_deg: 5.0,
            gear_scale_prior_sigma: 3e-4,
            prior_sigma: [f64::INFINITY; MODEL_PARAMS],
        }
    }
}

/// A successful fit of one robot.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotFit {
    /// The fitted model (parameters not fitted keep the prior's values).
    pub model: RobotModel,
    /// 1-sigma uncertainty of each parameter in fit order ([`crate::model::PARAM_NAMES`]);
    /// `None`: held at the prior.
    pub sigma: [Option<f64>; MODEL_PARAMS],
    /// RMS of the position residuals of the points used, um (per point, both axes).
    pub rms_um: f64,
    /// Points used.
    pub points: usize,
    /// Indices of the rejected observations.
    pub rejected: Vec<usize>,
}

/// Why a robot's fit was not accepted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitFailure {
    /// Not enough measurements.
    #[error("{have} usable measurements, at least {need} needed")]
    TooFewPoints {
        /// Points available.
        have: usize,
        /// Points needed.
        need: usize,
    },
    /// Too many points disagree with any fit.
    #[error(
        "{rejected} of {of} measurements rejected as outliers (more than the allowed fraction)"
    )]
    TooManyOutliers {
        /// Points rejected.
        rejected: usize,
        /// Points measured.
        of: usize,
    },
    /// The minimiser stopped without converging.
    #[error("the least-squares fit did not converge: {0}")]
    NotConverged(String),
    /// The poses do not determine the parameters.
    #[error("the poses do not determine the parameters (singular normal matrix)")]
    Singular,
    /// The model does not explain the measurements.
    #[error("fit residual {rms_um:.1} um RMS is above the {limit_um:.1} um limit")]
    ResidualTooLarge {
        /// The RMS residual, um.
        rms_um: f64,
        /// The limit, um.
        limit_um: f64,
    },
    /// A fitted value is physically implausible.
    #[error("fitted {param} = {value:.6} departs from its prior {prior:.6} by more than {limit}")]
    Implausible {
        /// Parameter name.
        param: &'static str,
        /// Fitted value.
        value: f64,
        /// Prior value.
        prior: f64,
        /// Allowed departure.
        limit: f64,
    },
}

/// The least-squares problem over the free parameters and the points in use.
struct Problem<'a> {
    obs: &'a [Observation],
    used: Vec<usize>,
    sigma_mm: Vec<f64>,
    base: [f64; MODEL_PARAMS],
    free: Vec<usize>,
    x: DVector<f64>,
    /// `(column, prior value, prior sigma)` of each prior term (one residual row each).
    priors: Vec<(usize, f64, f64)>,
}

impl Problem<'_> {
    fn model(&self) -> RobotModel {
        let mut p = self.base;
        for (k, &i) in self.free.iter().enumerate() {
            p[i] = self.x[k];
        }
        RobotModel::from_array(p)
    }
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for Problem<'_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, x: &DVector<f64>) {
        self.x.copy_from(x);
    }

    fn params(&self) -> DVector<f64> {
        self.x.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        let m = self.model();
        let rows = 2 * self.used.len();
        let mut r = DVector::zeros(rows + self.priors.len());
        for (k, &i) in self.used.iter().enumerate() {
            let o = &self.obs[i];
            let f = m.fibre_mm(o.commanded, o.positive);
            r[2 * k] = (f[0] - o.measured_mm[0]) / self.sigma_mm[i];
            r[2 * k + 1] = (f[1] - o.measured_mm[1]) / self.sigma_mm[i];
        }
        for (k, &(c, value, sigma)) in self.priors.iter().enumerate() {
            r[rows + k] = (self.x[c] - value) / sigma;
        }
        Some(r)
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        let m = self.model();
        let rows = 2 * self.used.len();
        let mut j = DMatrix::zeros(rows + self.priors.len(), self.free.len());
        for (k, &(c, _, sigma)) in self.priors.iter().enumerate() {
            j[(rows + k, c)] = 1.0 / sigma;
        }
        for (k, &i) in self.used.iter().enumerate() {
            let o = &self.obs[i];
            let d = m.jacobian(o.commanded, o.positive);
            for (c, &p) in self.free.iter().enumerate() {
                j[(2 * k, c)] = d[0][p] / self.sigma_mm[i];
                j[(2 * k + 1, c)] = d[1][p] / self.sigma_mm[i];
            }
        }
        Some(j)
    }
}

/// Which parameters the poses in `obs` can determine (module docs).
fn free_parameters(obs: &[Observation], cfg: &FitConfig) -> Vec<usize> {
    let mut free = vec![0, 1, 2, 3, 4, 5];
    let span = |f: fn(&Observation) -> f64| {
        let (lo, hi) = obs
            .iter()
            .map(f)
            .fold((f64::MAX, f64::MIN), |(l, h), v| (l.min(v), h.max(v)));
        hi - lo
    };
    if span(|o| o.commanded.alpha_deg) >= cfg.min_span_deg {
        free.push(6);
    }
    if span(|o| o.commanded.beta_deg) >= cfg.min_span_deg {
        free.push(7);
    }
    for axis in 0..2 {
        let pos = obs.iter().filter(|o| o.positive[axis]).count();
        let neg = obs.len() - pos;
        if pos >= cfg.min_direction_points && neg >= cfg.min_direction_points {
            free.push(8 + axis);
        }
    }
    free
}

/// Fits `prior`'s robot to `obs`. The prior is the starting point and the value of every
/// parameter the poses cannot determine.
pub fn fit_robot(
    prior: &RobotModel,
    obs: &[Observation],
    cfg: &FitConfig,
) -> Result<RobotFit, FitFailure> {
    let good: Vec<usize> = (0..obs.len())
        .filter(|&i| {
            let o = &obs[i];
            o.measured_mm.iter().all(|v| v.is_finite())
                && o.commanded.alpha_deg.is_finite()
                && o.commanded.beta_deg.is_finite()
                && o.sigma_mm.is_finite()
                && o.sigma_mm >= 0.0
        })
        .collect();
    if good.len() < cfg.min_points {
        return Err(FitFailure::TooFewPoints {
            have: good.len(),
            need: cfg.min_points,
        });
    }
    let extra_mm = cfg.extra_sigma_um * 1e-3;
    let sigma_mm: Vec<f64> = obs
        .iter()
        .map(|o| o.sigma_mm.hypot(extra_mm).max(1e-6))
        .collect();
    let free = free_parameters(obs, cfg);
    let base = prior.to_array();
    let priors = free
        .iter()
        .enumerate()
        .filter_map(|(c, &p)| {
            let mut sigma = cfg.prior_sigma[p];
            if matches!(p, 6 | 7) {
                sigma = sigma.min(cfg.gear_scale_prior_sigma);
            }
            (sigma.is_finite() && sigma > 0.0).then_some((c, base[p], sigma))
        })
        .collect();
    let mut problem = Problem {
        obs,
        used: good.clone(),
        sigma_mm,
        base,
        x: DVector::from_iterator(free.len(), free.iter().map(|&i| base[i])),
        free,
        priors,
    };
    let mut rejected = Vec::new();
    for _ in 0..=cfg.rejection_rounds {
        problem = minimise(problem)?;
        let outliers = outliers(&problem, cfg);
        if outliers.is_empty() {
            break;
        }
        rejected.extend(outliers.iter().copied());
        problem.used.retain(|i| !outliers.contains(i));
        if rejected.len() as f64 > cfg.max_rejected_fraction * good.len() as f64 {
            return Err(FitFailure::TooManyOutliers {
                rejected: rejected.len(),
                of: good.len(),
            });
        }
        if problem.used.len() < cfg.min_points {
            return Err(FitFailure::TooFewPoints {
                have: problem.used.len(),
                need: cfg.min_points,
            });
        }
    }
    rejected.sort_unstable();
    finish(&problem, prior, rejected, cfg)
}

fn minimise(problem: Problem<'_>) -> Result<Problem<'_>, FitFailure> {
    let (p, report) = LevenbergMarquardt::new().minimize(problem);
    if report.termination.was_successful() {
        Ok(p)
    } else {
        Err(FitFailure::NotConverged(format!(
            "{:?}",
            report.termination
        )))
    }
}

/// Points in use whose normalised residual exceeds the rejection threshold.
fn outliers(p: &Problem<'_>, cfg: &FitConfig) -> Vec<usize> {
    let Some(r) = p.residuals() else {
        return Vec::new();
    };
    // Observation rows only (the prior rows follow them).
    let norms: Vec<f64> = (0..p.used.len())
        .map(|k| r[2 * k].hypot(r[2 * k + 1]))
        .collect();
    let mut sorted = norms.clone();
    sorted.sort_by(f64::total_cmp);
    // The median of a 2-D Gaussian's radius is sqrt(2 ln 2) = 1.1774 per-axis sigmas.
    let scale = sorted.get(sorted.len() / 2).copied().unwrap_or(0.0) / (2f64.ln() * 2.0).sqrt();
    let limit = cfg.outlier_sigmas * scale.max(1e-12);
    p.used
        .iter()
        .zip(&norms)
        .filter(|(_, n)| **n > limit)
        .map(|(i, _)| *i)
        .collect()
}

/// Uncertainties, residual and plausibility checks of a converged fit.
fn finish(
    p: &Problem<'_>,
    prior: &RobotModel,
    rejected: Vec<usize>,
    cfg: &FitConfig,
) -> Result<RobotFit, FitFailure> {
    let model = p.model();
    let r = p.residuals().ok_or(FitFailure::Singular)?;
    let j = p.jacobian().ok_or(FitFailure::Singular)?;
    let m = r.len();
    let n = p.free.len();
    let chi2 = r.norm_squared();
    let dof = m.saturating_sub(n).max(1) as f64;
    let cov = (j.transpose() * &j)
        .try_inverse()
        .ok_or(FitFailure::Singular)?;
    let mut sigma = [None; MODEL_PARAMS];
    for (k, &i) in p.free.iter().enumerate() {
        let v = cov[(k, k)] * chi2 / dof;
        if !(v.is_finite() && v >= 0.0) {
            return Err(FitFailure::Singular);
        }
        sigma[i] = Some(v.sqrt());
    }
    let mut sq = 0.0;
    for &i in &p.used {
        let o = &p.obs[i];
        let f = model.fibre_mm(o.commanded, o.positive);
        sq += (f[0] - o.measured_mm[0]).powi(2) + (f[1] - o.measured_mm[1]).powi(2);
    }
    let rms_um = (sq / p.used.len().max(1) as f64).sqrt() * 1e3;
    if rms_um > cfg.max_rms_um {
        return Err(FitFailure::ResidualTooLarge {
            rms_um,
            limit_um: cfg.max_rms_um,
        });
    }
    check_plausible(&model, prior, cfg)?;
    Ok(RobotFit {
        model,
        sigma,
        rms_um,
        points: p.used.len(),
        rejected,
    })
}

fn check_plausible(m: &RobotModel, prior: &RobotModel, cfg: &FitConfig) -> Result<(), FitFailure> {
    let a = m.to_array();
    let b = prior.to_array();
    let limits = [
        cfg.max_centre_change_mm,
        cfg.max_centre_change_mm,
        cfg.max_arm_change_mm,
        cfg.max_arm_change_mm,
        180.0,
        180.0,
        cfg.max_scale_change,
        cfg.max_scale_change,
        cfg.max_offset_deg,
        cfg.max_offset_deg,
    ];
    for i in 0..MODEL_PARAMS {
        if !(a[i].is_finite() && (a[i] - b[i]).abs() <= limits[i]) {
            return Err(FitFailure::Implausible {
                param: PARAM_NAMES[i],
                value: a[i],
                prior: b[i],
                limit: limits[i],
            });
        }
    }
    Ok(())
}
