//! Where the fibres are, from every FVC image of one reconfiguration: a joint estimate of each
//! exposure's dome-turbulence field and of each robot's position.
//!
//! # Why jointly
//!
//! One image cannot tell a robot's own error from the turbulence at its place: both move its
//! spot. DESI's answer (desimeter `turbulence.py`; Schlafly et al. 2024, AJ 168, 263) is to fit
//! the smooth, spatially correlated part of the residuals as a Gaussian process, from
//! references whose positions are known (fiducials, stationary positioners) and from the
//! positioners' own residuals, whose errors are independent from robot to robot. Here the same
//! is done over all images of the loop at once, which is what makes the robots themselves good
//! references after the blind move: a correction move is commanded, so between two images a
//! robot's position changes by a known amount (to the move error), and the *difference* of its
//! two measurements is the difference of the two turbulence fields plus noise, densely sampled
//! everywhere; the fiducials pin each field absolutely.
//!
//! # Model (per axis; both axes share the operator)
//!
//! For robot `i` seen in exposure `k` at `m_ik`, with the host's nominal model putting the
//! commanded joints at `f_ik`: `y_ik = m_ik - f_ik = d_i + e_ik + t_k(x_i) + n_ik`, where `d_i`
//! is the robot's own error at the blind move (calibration, datum; prior variance `v_b`,
//! estimated from the first image), `e_ik` the sum of the errors of the correction moves made
//! before exposure `k` (each with its own variance, [`EstimatorConfig::move_sigma_um`]), `t_k`
//! the turbulence of exposure `k` and `n_ik` the centroid noise (metrology's 1-sigma). For a
//! fiducial, `y = t_k(x) + n` (its catalogue position is known). Each `t_k` is a Gaussian
//! random field of RMS [`EstimatorConfig::turbulence_rms_um`] and correlation length
//! [`EstimatorConfig::correlation_mm`], represented on a grid of Gaussian bumps
//! ([`super::field`]). Marginalising each robot's `d_i + e_ik` leaves, per robot, a precision
//! block `Q_i = C_i^-1` over its exposures (`C_i = v_b 11' + M + diag(n^2)`, `M_kl` the summed
//! variance of the moves made before both exposures `k` and `l`);
//! the bump weights of all exposures then solve one sparse, positive-definite system
//! (preconditioned conjugate gradients), and each robot's current offset is its Gaussian
//! conditional mean given its turbulence-corrected residuals.
//!
//! With the fit off ([`EstimatorConfig::turbulence_fit`] = false) the same conditional mean is
//! taken with `t_k = 0`: the exposures are combined, the turbulence is not removed.

mod normal;
mod track;

use normal::{Member, NormalEquations};
use track::{chi2, conditional_offset, precision};

use super::field::{FieldBasis, FieldShape, Run, Tap, field_at_runs, runs};

/// Estimator settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimatorConfig {
    /// Fit and remove the turbulence fields (off: combine the exposures only).
    pub turbulence_fit: bool,
    /// Shape of the fitted field. Default curl-free: dome turbulence displaces spots by the
    /// gradient of the optical path (`tessera_metrology::turbulence`).
    pub shape: FieldShape,
    /// Prior RMS of the turbulence per axis, um. Default 4 um: the simulated dome's
    /// (`tessera_metrology::turbulence`); on an instrument, from repeated images of
    /// stationary fibres.
    pub turbulence_rms_um: f64,
    /// Correlation length of the prior, mm (of the wavefront for the curl-free shape).
    /// Default 30 mm, the simulated dome's; BENCHMARKS.md ("Host") gives the loop's accuracy
    /// when the prior and the dome disagree.
    pub correlation_mm: f64,
    /// The blind move's error, 1 sigma per axis, um; `None`: from the spread of the first
    /// image's residuals (robust).
    pub blind_sigma_um: Option<f64>,
    /// Error of one correction move at the fibre, 1 sigma per axis, um, for a correction that
    /// follows a correction. Default 0.35 um, measured on the twin (slow same-direction
    /// approaches, `CorrectionConfig`; `tests/twin_loop.rs`).
    pub move_sigma_um: f64,
    /// The same for the first correction after a planned (blind) move, um. Default 1.0 um,
    /// measured on the twin: the blind move ends with a velocity step that leaves the rotor in
    /// a different friction-limited lag than the slow correction's approach.
    pub first_move_sigma_um: f64,
    /// Part of a move's error proportional to its length (the host's nominal model against
    /// the robot's true arms and zeros). Default 0.01 (1 %: the 0.5 deg zero and 10 um arm
    /// tolerances; the twin shows 0.4 um on 45 um moves).
    pub move_scale_error: f64,
    /// Observations farther than this many sigmas from the fit are left out of the field fit.
    pub outlier_sigmas: f64,
    /// Relative residual at which the solver stops.
    pub tolerance: f64,
    /// Most solver iterations.
    pub max_iterations: usize,
    /// Threads of the solver; 0: one per core (`std::thread::available_parallelism`). The
    /// result does not depend on it beyond floating-point summation order.
    pub threads: usize,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            turbulence_fit: true,
            shape: FieldShape::CurlFree,
            turbulence_rms_um: 4.0,
            correlation_mm: 30.0,
            blind_sigma_um: None,
            move_sigma_um: 0.35,
            first_move_sigma_um: 1.0,
            move_scale_error: 0.01,
            outlier_sigmas: 5.0,
            tolerance: 1e-3,
            max_iterations: 400,
            threads: 0,
        }
    }
}

/// One robot's spot in one image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotSighting {
    /// Robot index.
    pub robot: usize,
    /// Measured position, mm.
    pub measured_mm: [f64; 2],
    /// Its 1-sigma uncertainty per axis (metrology), mm.
    pub sigma_mm: f64,
    /// Where the host's nominal model puts the commanded joints, mm.
    pub model_mm: [f64; 2],
}

/// One fiducial in one image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FiducialSighting {
    /// Catalogue position, mm.
    pub at_mm: [f64; 2],
    /// Measured minus catalogue position after the camera transform, mm.
    pub residual_mm: [f64; 2],
    /// 1-sigma uncertainty per axis, mm.
    pub sigma_mm: f64,
}

#[derive(Debug, Clone)]
struct Obs {
    exposure: usize,
    moves: u32,
    y: [f64; 2],
    sigma2: f64,
    model: [f64; 2],
    /// Range of its taps in [`Estimator::taps`].
    taps: std::ops::Range<usize>,
    /// Range of its runs in [`Estimator::runs`].
    runs: std::ops::Range<usize>,
}

#[derive(Debug, Clone, Default)]
struct Track {
    obs: Vec<Obs>,
    moves: u32,
    /// Summed variance of the first `m` moves, mm^2 (index `m`; entry 0 is 0).
    move_var: Vec<f64>,
    excluded: bool,
    outlier: bool,
}

#[derive(Debug, Clone)]
struct FidObs {
    exposure: usize,
    y: [f64; 2],
    sigma2: f64,
    taps: std::ops::Range<usize>,
    runs: std::ops::Range<usize>,
    outlier: bool,
}

/// One robot's estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotEstimate {
    /// Estimated true fibre position at its latest image, mm.
    pub position_mm: [f64; 2],
    /// 1-sigma uncertainty per axis (turbulence-fit uncertainty not included), um.
    pub sigma_um: f64,
    /// The exposure the estimate refers to (the robot's latest image).
    pub exposure: usize,
    /// Images of this robot used.
    pub observations: usize,
}

/// What one solve found.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimateReport {
    /// Per robot (layout order); `None` for robots never seen or excluded.
    pub robots: Vec<Option<RobotEstimate>>,
    /// Solver iterations (both passes).
    pub iterations: usize,
    /// Blind-move error used, 1 sigma per axis, um.
    pub blind_sigma_um: f64,
    /// Observations (robots and fiducials) left out as outliers.
    pub outliers: usize,
    /// RMS of the fitted turbulence at the robots of the latest image, per axis, um.
    pub field_rms_um: f64,
}

/// The estimator's state over one reconfiguration.
#[derive(Debug, Clone)]
pub struct Estimator {
    cfg: EstimatorConfig,
    basis: Option<FieldBasis>,
    tracks: Vec<Track>,
    fiducials: Vec<FidObs>,
    exposures: usize,
    blind_var: Option<f64>,
    /// The last solve's weights (the next solve starts from them).
    warm: Vec<f64>,
    /// The basis taps of every sighting, one arena (each sighting keeps its range).
    taps: Vec<Tap>,
    /// The runs of consecutive weights of those taps, one arena.
    runs: Vec<Run>,
}

impl Estimator {
    /// An estimator for `robots` robots whose fields cover `region_mm` (robot centres and
    /// fiducials).
    pub fn new(robots: usize, region_mm: &[[f64; 2]], cfg: EstimatorConfig) -> Self {
        let basis = if cfg.turbulence_fit {
            FieldBasis::covering(
                region_mm,
                cfg.shape,
                cfg.turbulence_rms_um * 1e-3,
                cfg.correlation_mm,
            )
        } else {
            None
        };
        Self {
            cfg,
            basis,
            tracks: vec![Track::default(); robots],
            fiducials: Vec::new(),
            exposures: 0,
            blind_var: None,
            warm: Vec::new(),
            taps: Vec::new(),
            runs: Vec::new(),
        }
    }

    /// Images added so far.
    pub fn exposures(&self) -> usize {
        self.exposures
    }

    /// Adds one image; returns its index.
    pub fn add_exposure(
        &mut self,
        robots: &[RobotSighting],
        fiducials: &[FiducialSighting],
    ) -> usize {
        let k = self.exposures;
        self.exposures += 1;
        for s in robots {
            let Some(t) = self.tracks.get(s.robot) else {
                continue;
            };
            let ok = s
                .measured_mm
                .iter()
                .chain(&s.model_mm)
                .all(|v| v.is_finite())
                && s.sigma_mm.is_finite();
            if !ok || t.excluded {
                continue;
            }
            let moves = t.moves;
            let (taps, runs) = self.add_taps(s.measured_mm);
            let obs = Obs {
                exposure: k,
                moves,
                y: [
                    s.measured_mm[0] - s.model_mm[0],
                    s.measured_mm[1] - s.model_mm[1],
                ],
                sigma2: s.sigma_mm.max(1e-5).powi(2),
                model: s.model_mm,
                taps,
                runs,
            };
            if let Some(t) = self.tracks.get_mut(s.robot) {
                t.obs.push(obs);
            }
        }
        for f in fiducials {
            if f.residual_mm.iter().chain(&f.at_mm).all(|v| v.is_finite()) {
                let (taps, runs) = self.add_taps(f.at_mm);
                self.fiducials.push(FidObs {
                    exposure: k,
                    y: f.residual_mm,
                    sigma2: f.sigma_mm.max(1e-5).powi(2),
                    taps,
                    runs,
                    outlier: false,
                });
            }
        }
        k
    }

    /// Appends the basis taps at `p` and their runs to the arenas; returns their ranges.
    fn add_taps(&mut self, p: [f64; 2]) -> (std::ops::Range<usize>, std::ops::Range<usize>) {
        let (start, run_start) = (self.taps.len(), self.runs.len());
        if let Some(b) = &self.basis {
            b.taps(p, &mut self.taps);
            runs(&self.taps[start..], start, &mut self.runs);
        }
        (start..self.taps.len(), run_start..self.runs.len())
    }

    /// Robot `robot` was commanded a correction move of `length_mm` at the fibre after the
    /// latest image; `first` for the first correction after a planned move.
    pub fn robot_moved(&mut self, robot: usize, length_mm: f64, first: bool) {
        let base = if first {
            self.cfg.first_move_sigma_um
        } else {
            self.cfg.move_sigma_um
        } * 1e-3;
        let var = base * base + (self.cfg.move_scale_error * length_mm).powi(2);
        if let Some(t) = self.tracks.get_mut(robot) {
            if t.move_var.is_empty() {
                t.move_var.push(0.0);
            }
            let last = t.move_var.last().copied().unwrap_or(0.0);
            t.move_var.push(last + var);
            t.moves += 1;
        }
    }

    /// Robot `robot` no longer follows its commands (collision, fault): forget it.
    pub fn exclude(&mut self, robot: usize) {
        if let Some(t) = self.tracks.get_mut(robot) {
            t.excluded = true;
            t.obs.clear();
        }
    }

    fn blind_variance(&mut self) -> f64 {
        if let Some(s) = self.cfg.blind_sigma_um {
            return (s * 1e-3).powi(2);
        }
        if let Some(v) = self.blind_var {
            return v;
        }
        // Robust spread (1.4826 x median absolute value) of the first image's residuals.
        let mut per_axis = [Vec::new(), Vec::new()];
        for t in &self.tracks {
            if let Some(o) = t.obs.first() {
                for (v, y) in per_axis.iter_mut().zip(o.y) {
                    v.push(y.abs());
                }
            }
        }
        let mad = |v: &mut Vec<f64>| {
            if v.is_empty() {
                return 0.0;
            }
            v.sort_by(f64::total_cmp);
            1.4826 * v[v.len() / 2]
        };
        let s2 = 0.5 * (mad(&mut per_axis[0]).powi(2) + mad(&mut per_axis[1]).powi(2));
        // Floor: a blind move is never better than 5 um (PARAMETERS.md: 5-13 um uncalibrated).
        let v = s2.max(0.005f64.powi(2));
        self.blind_var = Some(v);
        v
    }

    /// Estimates every robot's position from all images so far.
    pub fn solve(&mut self) -> EstimateReport {
        let vb = self.blind_variance();
        for t in &mut self.tracks {
            t.outlier = false;
        }
        for f in &mut self.fiducials {
            f.outlier = false;
        }
        // Each track's precision over its exposures (fixed within one solve).
        let precisions: Vec<Vec<f64>> = self
            .tracks
            .iter()
            .map(|t| {
                if t.excluded || t.obs.is_empty() {
                    Vec::new()
                } else {
                    precision(t, vb)
                }
            })
            .collect();
        let mut iterations = 0;
        let mut weights = self.fit_fields(&precisions, &mut iterations);
        let mut outliers = self.mark_outliers(&weights, &precisions);
        if outliers > 0 {
            weights = self.fit_fields(&precisions, &mut iterations);
            outliers = self.mark_outliers(&weights, &precisions);
        }
        let mut field2 = (0.0, 0usize);
        let robots = self
            .tracks
            .iter()
            .zip(&precisions)
            .map(|(t, q)| {
                if t.excluded || t.obs.is_empty() {
                    return None;
                }
                let z = self.residuals(t, &weights);
                let last = t.obs.last()?;
                if last.exposure + 1 == self.exposures && !weights.is_empty() {
                    let f = self.field_at(&last.runs, last.exposure, &weights);
                    field2.0 += 0.5 * (f[0] * f[0] + f[1] * f[1]);
                    field2.1 += 1;
                }
                let (u, var) = conditional_offset(t, q, &z, vb);
                Some(RobotEstimate {
                    position_mm: [last.model[0] + u[0], last.model[1] + u[1]],
                    sigma_um: var.max(0.0).sqrt() * 1e3,
                    exposure: last.exposure,
                    observations: t.obs.len(),
                })
            })
            .collect();
        EstimateReport {
            robots,
            iterations,
            blind_sigma_um: vb.sqrt() * 1e3,
            outliers,
            field_rms_um: if field2.1 > 0 {
                (field2.0 / field2.1 as f64).sqrt() * 1e3
            } else {
                0.0
            },
        }
    }

    /// Solver threads to use.
    fn threads(&self) -> usize {
        match self.cfg.threads {
            0 => std::thread::available_parallelism().map_or(1, usize::from),
            t => t,
        }
    }

    /// Solves the bump weights of every exposure (empty without a turbulence fit), from the
    /// previous solve's weights.
    fn fit_fields(&mut self, precisions: &[Vec<f64>], iterations: &mut usize) -> Vec<f64> {
        let Some(basis) = &self.basis else {
            return Vec::new();
        };
        let j = basis.len();
        let prior = 1.0 / basis.weight_variance.max(1e-300);
        let mut system = NormalEquations::new(
            &self.taps,
            &self.runs,
            basis.y_shift(),
            j,
            self.exposures,
            prior,
            self.threads(),
        );
        let mut members = Vec::new();
        for f in self.fiducials.iter().filter(|f| !f.outlier) {
            members.clear();
            members.push(Member {
                exposure: f.exposure,
                taps: f.taps.clone(),
                runs: f.runs.clone(),
                y: f.y,
            });
            system.add_group(&members, &[1.0 / f.sigma2]);
        }
        for (t, q) in self.tracks.iter().zip(precisions) {
            if t.outlier || t.obs.is_empty() || q.is_empty() {
                continue;
            }
            members.clear();
            members.extend(t.obs.iter().map(|o| Member {
                exposure: o.exposure,
                taps: o.taps.clone(),
                runs: o.runs.clone(),
                y: o.y,
            }));
            system.add_group(&members, q);
        }
        // Warm start: the previous solve's fields of the earlier exposures.
        let mut w = vec![0.0; j * self.exposures];
        for (d, s) in w.iter_mut().zip(&self.warm) {
            *d = *s;
        }
        *iterations += system.solve(&mut w, self.cfg.tolerance, self.cfg.max_iterations);
        self.warm.clone_from(&w);
        w
    }

    /// Marks robots and fiducials that disagree with the fit by more than the threshold;
    /// returns how many.
    fn mark_outliers(&mut self, w: &[f64], precisions: &[Vec<f64>]) -> usize {
        let lim2 = self.cfg.outlier_sigmas * self.cfg.outlier_sigmas;
        let flags: Vec<bool> = self
            .tracks
            .iter()
            .zip(precisions)
            .map(|(t, q)| {
                if t.excluded || t.obs.len() < 2 {
                    return false;
                }
                chi2(q, &self.residuals(t, w)) > lim2 * (2 * t.obs.len()) as f64
            })
            .collect();
        let mut count = 0;
        for (t, f) in self.tracks.iter_mut().zip(flags) {
            t.outlier = f;
            count += usize::from(f);
        }
        if !w.is_empty() {
            let flags: Vec<bool> = self
                .fiducials
                .iter()
                .map(|f| {
                    let v = self.field_at(&f.runs, f.exposure, w);
                    let r2 = ((f.y[0] - v[0]).powi(2) + (f.y[1] - v[1]).powi(2)) / f.sigma2;
                    r2 > 2.0 * lim2
                })
                .collect();
            for (f, o) in self.fiducials.iter_mut().zip(flags) {
                f.outlier = o;
                count += usize::from(o);
            }
        }
        count
    }

    /// The fitted turbulence of `exposure` at a sighting with runs `runs`.
    fn field_at(&self, runs: &std::ops::Range<usize>, exposure: usize, w: &[f64]) -> [f64; 2] {
        let Some(b) = &self.basis else {
            return [0.0; 2];
        };
        let runs = self.runs.get(runs.clone()).unwrap_or(&[]);
        field_at_runs(runs, &self.taps, w, exposure * b.len(), b.y_shift())
    }

    /// The track's residuals after the fitted turbulence.
    fn residuals(&self, t: &Track, w: &[f64]) -> Vec<[f64; 2]> {
        t.obs
            .iter()
            .map(|o| {
                if w.is_empty() {
                    o.y
                } else {
                    let f = self.field_at(&o.runs, o.exposure, w);
                    [o.y[0] - f[0], o.y[1] - f[1]]
                }
            })
            .collect()
    }
}

#[cfg(test)]
#[path = "estimate_tests.rs"]
mod tests;
