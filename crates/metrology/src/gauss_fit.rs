//! Levenberg-Marquardt fit of `N` pixel-integrated circular Gaussians sharing one width and
//! one flat background to a stamp, with Poisson + read-noise weights.
//!
//! The model of pixel `(i, j)` is `B + sum_k F_k Ex_k(i) Ey_k(j)` where `Ex_k(i)` is the
//! fraction of a unit Gaussian centred at `x_k` falling in column `i` (a difference of normal
//! CDFs, so the pixel integration is exact and separable). Weights are `1 / (m + r^2 + g^2/12)`
//! in electrons, re-evaluated from the model after every accepted step (iteratively reweighted
//! least squares, which approaches the Poisson maximum-likelihood estimate). The inverse of
//! `J^T W J` at the solution is the covariance: for this model it is the Fisher information,
//! so the reported uncertainty is the Cramer-Rao bound at the fitted parameters.

use crate::linalg;
use crate::psf::{normal_cdf, normal_pdf};

/// A stamp in electrons: `data[j * width + i]` is pixel `(x0 + i, y0 + j)`.
#[derive(Debug, Clone)]
pub(crate) struct Stamp {
    pub(crate) x0: f64,
    pub(crate) y0: f64,
    pub(crate) width: usize,
    pub(crate) height: usize,
    pub(crate) data: Vec<f64>,
    /// `false` for pixels excluded from the fit (saturated, NaN).
    pub(crate) valid: Vec<bool>,
}

/// Noise of a pixel: `variance = max(model, 0) + read_noise^2 + gain^2 / 12` (electrons^2).
#[derive(Debug, Clone, Copy)]
pub(crate) struct PixelNoise {
    pub(crate) read_var_e2: f64,
}

impl PixelNoise {
    pub(crate) fn new(read_noise_e: f64, gain_e_per_adu: f64) -> Self {
        PixelNoise {
            read_var_e2: read_noise_e * read_noise_e + gain_e_per_adu * gain_e_per_adu / 12.0,
        }
    }
    fn variance(&self, model: f64) -> f64 {
        model.max(0.0) + self.read_var_e2
    }
}

/// Parameters: per source `[x, y, flux]`, then the shared `sigma` (if fitted) and background.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Params {
    pub(crate) sources: Vec<[f64; 3]>,
    pub(crate) sigma: f64,
    pub(crate) background: f64,
}

/// Outcome of a fit.
#[derive(Debug, Clone)]
pub(crate) struct FitOutcome {
    pub(crate) params: Params,
    /// Per source `[var_x, var_y, var_flux]`.
    pub(crate) variances: Vec<[f64; 3]>,
    pub(crate) chi2: f64,
    pub(crate) dof: usize,
    pub(crate) iterations: usize,
    pub(crate) converged: bool,
}

/// Per-axis profile of one source over a stamp axis: fraction, d/dcentre, d/dsigma.
#[derive(Default)]
struct Profile {
    e: Vec<f64>,
    dc: Vec<f64>,
    ds: Vec<f64>,
}

#[cfg(test)]
fn profile(origin: f64, n: usize, centre: f64, sigma: f64) -> Profile {
    let mut p = Profile::default();
    p.fill(origin, n, centre, sigma);
    p
}

impl Profile {
    /// Fill in place (buffers are reused across evaluations: no allocation in the fit loop).
    fn fill(&mut self, origin: f64, n: usize, centre: f64, sigma: f64) {
        let Profile { e, dc, ds } = self;
        e.clear();
        dc.clear();
        ds.clear();
        let edge = |i: usize| (origin + i as f64 - 0.5 - centre) / sigma;
        let mut t0 = edge(0);
        let (mut c0, mut p0) = (normal_cdf(t0), normal_pdf(t0));
        for i in 0..n {
            let t1 = edge(i + 1);
            let (c1, p1) = (normal_cdf(t1), normal_pdf(t1));
            e.push(c1 - c0);
            dc.push((p0 - p1) / sigma);
            ds.push((p0 * t0 - p1 * t1) / sigma);
            (t0, c0, p0) = (t1, c1, p1);
        }
    }
}

/// Problem definition: which parameters are free and their count.
struct Layout {
    n_sources: usize,
    fit_sigma: bool,
}

impl Layout {
    fn n(&self) -> usize {
        3 * self.n_sources + usize::from(self.fit_sigma) + 1
    }
    /// Sets `out` (shaped like the fit's parameters) from the vector `v`.
    fn unpack_into(&self, v: &[f64], out: &mut Params) {
        for (k, s) in out.sources.iter_mut().enumerate() {
            *s = [v[3 * k], v[3 * k + 1], v[3 * k + 2]];
        }
        let mut i = 3 * self.n_sources;
        if self.fit_sigma {
            out.sigma = v[i];
            i += 1;
        }
        out.background = v[i];
    }
    /// Writes `p` as a vector into `v` (length `n()`).
    fn pack_into(&self, p: &Params, v: &mut [f64]) {
        for (k, s) in p.sources.iter().enumerate() {
            v[3 * k..3 * k + 3].copy_from_slice(s);
        }
        let mut i = 3 * self.n_sources;
        if self.fit_sigma {
            v[i] = p.sigma;
            i += 1;
        }
        v[i] = p.background;
    }
}

/// Buffers of one evaluation: per-pixel weights and the normal equations.
struct Workspace {
    weights: Vec<f64>,
    a: Vec<f64>,
    g: Vec<f64>,
    px: Vec<Profile>,
    py: Vec<Profile>,
    jac: Vec<f64>,
}

impl Workspace {
    fn new(n: usize) -> Self {
        Workspace {
            weights: Vec::new(),
            a: vec![0.0; n * n],
            g: vec![0.0; n],
            px: Vec::new(),
            py: Vec::new(),
            jac: vec![0.0; n],
        }
    }
}

/// Normal equations `A = J^T W J`, `g = J^T W r`, `chi2`; `weights` are used if given,
/// otherwise computed from the model and stored.
fn normal_equations(
    stamp: &Stamp,
    layout: &Layout,
    p: &Params,
    noise: PixelNoise,
    ws: &mut Workspace,
    reuse_weights: bool,
) -> f64 {
    let n = layout.n();
    let Workspace {
        weights, px, py, ..
    } = ws;
    px.resize_with(p.sources.len(), Profile::default);
    py.resize_with(p.sources.len(), Profile::default);
    for (k, src) in p.sources.iter().enumerate() {
        px[k].fill(stamp.x0, stamp.width, src[0], p.sigma);
        py[k].fill(stamp.y0, stamp.height, src[1], p.sigma);
    }
    if !reuse_weights {
        weights.clear();
        weights.resize(stamp.data.len(), 0.0);
    }
    // The accumulation is the fit's inner loop: with the parameter count known at compile time
    // (one source: 4 or 5 parameters, the common case) it runs on fixed-size arrays the
    // compiler unrolls; the sums and their order are the same on both paths.
    match n {
        4 => accumulate::<4>(stamp, layout, p, noise, ws, reuse_weights),
        5 => accumulate::<5>(stamp, layout, p, noise, ws, reuse_weights),
        _ => accumulate_any(stamp, layout, p, noise, ws, reuse_weights),
    }
}

/// The model and its Jacobian at pixel `(i, j)` into `jac` (length `layout.n()`).
#[inline(always)]
fn model_and_jacobian(
    layout: &Layout,
    p: &Params,
    px: &[Profile],
    py: &[Profile],
    i: usize,
    j: usize,
    jac: &mut [f64],
) -> f64 {
    let mut m = p.background;
    let mut dsig = 0.0;
    for (s, src) in p.sources.iter().enumerate() {
        let (ex, ey) = (px[s].e[i], py[s].e[j]);
        let f = src[2];
        m += f * ex * ey;
        jac[3 * s] = f * px[s].dc[i] * ey;
        jac[3 * s + 1] = f * ex * py[s].dc[j];
        jac[3 * s + 2] = ex * ey;
        dsig += f * (px[s].ds[i] * ey + ex * py[s].ds[j]);
    }
    let mut idx = 3 * layout.n_sources;
    if layout.fit_sigma {
        jac[idx] = dsig;
        idx += 1;
    }
    jac[idx] = 1.0;
    m
}

/// [`normal_equations`]' accumulation for `N` parameters.
fn accumulate<const N: usize>(
    stamp: &Stamp,
    layout: &Layout,
    p: &Params,
    noise: PixelNoise,
    ws: &mut Workspace,
    reuse_weights: bool,
) -> f64 {
    let Workspace {
        weights,
        a,
        g,
        px,
        py,
        ..
    } = ws;
    let mut aa = [[0.0; N]; N];
    let mut gg = [0.0; N];
    let mut jac = [0.0; N];
    let mut chi2 = 0.0;
    for j in 0..stamp.height {
        for i in 0..stamp.width {
            let k = j * stamp.width + i;
            if !stamp.valid[k] {
                continue;
            }
            let m = model_and_jacobian(layout, p, px, py, i, j, &mut jac);
            if !reuse_weights {
                weights[k] = 1.0 / noise.variance(m);
            }
            let w = weights[k];
            let r = stamp.data[k] - m;
            chi2 += w * r * r;
            for r_i in 0..N {
                let wj = w * jac[r_i];
                gg[r_i] += wj * r;
                for c in 0..=r_i {
                    aa[r_i][c] += wj * jac[c];
                }
            }
        }
    }
    for r_i in 0..N {
        g[r_i] = gg[r_i];
        for c in 0..N {
            a[r_i * N + c] = if c <= r_i { aa[r_i][c] } else { aa[c][r_i] };
        }
    }
    chi2
}

/// [`normal_equations`]' accumulation for any parameter count.
fn accumulate_any(
    stamp: &Stamp,
    layout: &Layout,
    p: &Params,
    noise: PixelNoise,
    ws: &mut Workspace,
    reuse_weights: bool,
) -> f64 {
    let n = layout.n();
    let Workspace {
        weights,
        a,
        g,
        px,
        py,
        jac,
    } = ws;
    a.iter_mut().for_each(|v| *v = 0.0);
    g.iter_mut().for_each(|v| *v = 0.0);
    let mut chi2 = 0.0;
    for j in 0..stamp.height {
        for i in 0..stamp.width {
            let k = j * stamp.width + i;
            if !stamp.valid[k] {
                continue;
            }
            let m = model_and_jacobian(layout, p, px, py, i, j, jac);
            if !reuse_weights {
                weights[k] = 1.0 / noise.variance(m);
            }
            let w = weights[k];
            let r = stamp.data[k] - m;
            chi2 += w * r * r;
            for r_i in 0..n {
                let wj = w * jac[r_i];
                g[r_i] += wj * r;
                for c in 0..=r_i {
                    a[r_i * n + c] += wj * jac[c];
                }
            }
        }
    }
    for r_i in 0..n {
        for c in (r_i + 1)..n {
            a[r_i * n + c] = a[c * n + r_i];
        }
    }
    chi2
}

/// Fit the stamp starting from `init`. `max_iterations` bounds the LM loop.
pub(crate) fn fit(
    stamp: &Stamp,
    init: &Params,
    fit_sigma: bool,
    noise: PixelNoise,
    max_iterations: usize,
    tolerance_px: f64,
) -> Option<FitOutcome> {
    let layout = Layout {
        n_sources: init.sources.len(),
        fit_sigma,
    };
    let n = layout.n();
    let n_valid = stamp.valid.iter().filter(|v| **v).count();
    if n_valid < n + 2 || init.sources.is_empty() {
        return None;
    }
    // Two passes of weighted least squares, each with the weights held at the model of the
    // pass's starting point (so every trial's normal equations are exact and chi2 values are
    // comparable); the second pass starts at the first's solution. This is iteratively
    // reweighted least squares, whose fixed point is the Poisson maximum-likelihood estimate.
    let mut p = init.clone();
    // Buffers reused by every iteration: the candidate parameters and their vector forms.
    let mut candidate = init.clone();
    let mut current = vec![0.0; n];
    let mut ws = Workspace::new(n);
    let mut trial = Workspace::new(n);
    let mut m = vec![0.0; n * n];
    let mut step = vec![0.0; n];
    let mut next = vec![0.0; n];
    let mut converged = false;
    let mut iterations = 0;
    let mut chi2 = f64::INFINITY;
    for pass in 0..2 {
        let tol = if pass == 0 {
            10.0 * tolerance_px
        } else {
            tolerance_px
        };
        chi2 = normal_equations(stamp, &layout, &p, noise, &mut ws, false);
        trial.weights.clone_from(&ws.weights);
        let mut lambda = 1e-3;
        converged = false;
        while iterations < max_iterations {
            m.copy_from_slice(&ws.a);
            for d in 0..n {
                m[d * n + d] += lambda * ws.a[d * n + d].max(1e-300);
            }
            step.copy_from_slice(&ws.g);
            if linalg::solve_spd(&mut m, n, &mut step).is_none() {
                iterations += 1;
                lambda *= 10.0;
                if lambda > 1e12 {
                    break;
                }
                continue;
            }
            layout.pack_into(&p, &mut current);
            for ((x, v), d) in next.iter_mut().zip(&current).zip(&step) {
                *x = v + d;
            }
            layout.unpack_into(&next, &mut candidate);
            if candidate.sigma <= 0.05 || !candidate.sigma.is_finite() {
                iterations += 1;
                lambda *= 10.0;
                continue;
            }
            let max_move = candidate
                .sources
                .iter()
                .zip(&p.sources)
                .map(|(c, o)| (c[0] - o[0]).abs().max((c[1] - o[1]).abs()))
                .fold(0.0, f64::max);
            // A step below the tolerance changes nothing measurable (1e-4 px = 0.02 um at the
            // default scale, against ~1-3 um of noise). Undamped (the Gauss-Newton step, the
            // point is at the minimum), take it without evaluating the model there: the normal
            // equations in `ws` (for the covariance and chi2) stay those of the point one
            // sub-tolerance step before, which differ by a relative ~1e-4. Damped, it is
            // evaluated, and accepted it ends the pass (a heavily damped step is short because
            // of the damping, not because the fit is done).
            let undamped = lambda <= 1e-3;
            if max_move < tol && undamped {
                std::mem::swap(&mut p, &mut candidate);
                converged = true;
                break;
            }
            iterations += 1;
            let trial_chi2 = normal_equations(stamp, &layout, &candidate, noise, &mut trial, true);
            if trial_chi2.is_finite() && trial_chi2 <= chi2 {
                std::mem::swap(&mut p, &mut candidate);
                chi2 = trial_chi2;
                std::mem::swap(&mut ws, &mut trial);
                lambda = (lambda * 0.1).max(1e-9);
                if max_move < tol {
                    converged = true;
                    break;
                }
            } else {
                lambda *= 10.0;
                if lambda > 1e12 {
                    converged = true; // no step reduces chi2: at the minimum
                    break;
                }
            }
        }
    }
    // Fisher information at the solution (weights of the second pass's start, which the
    // solution differs from by less than the tolerance): `ws` holds the normal equations and
    // `chi2` of the last evaluated accepted parameters under those weights (recomputed at each
    // pass's start, swapped in with every accepted step), within one sub-tolerance step of
    // the solution.
    let cov = linalg::invert_spd(&ws.a, n)?;
    let variances = (0..layout.n_sources)
        .map(|k| {
            [
                cov[(3 * k) * n + 3 * k],
                cov[(3 * k + 1) * n + 3 * k + 1],
                cov[(3 * k + 2) * n + 3 * k + 2],
            ]
        })
        .collect();
    Some(FitOutcome {
        params: p,
        variances,
        chi2,
        dof: n_valid.saturating_sub(n).max(1),
        iterations,
        converged,
    })
}

/// Fisher information of the single-source model at `truth` on `stamp`'s pixel grid (only the
/// `valid` mask of `stamp` is used), inverted: the Cramer-Rao covariance diagonal
/// `[var_x, var_y, var_flux]`. `None` if singular.
pub(crate) fn cramer_rao(
    stamp: &Stamp,
    truth: &Params,
    fit_sigma: bool,
    noise: PixelNoise,
) -> Option<[f64; 3]> {
    let layout = Layout {
        n_sources: 1,
        fit_sigma,
    };
    let n = layout.n();
    let mut ws = Workspace::new(n);
    normal_equations(stamp, &layout, truth, noise, &mut ws, false);
    let cov = linalg::invert_spd(&ws.a, n)?;
    Some([cov[0], cov[n + 1], cov[2 * n + 2]])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn synthetic(params: &Params, half: usize, x0: f64, y0: f64) -> Stamp {
        let n = 2 * half + 1;
        let px = profile(x0, n, params.sources[0][0], params.sigma);
        let py = profile(y0, n, params.sources[0][1], params.sigma);
        let mut data = vec![0.0; n * n];
        for j in 0..n {
            for i in 0..n {
                data[j * n + i] = params.background + params.sources[0][2] * px.e[i] * py.e[j];
            }
        }
        Stamp {
            x0,
            y0,
            width: n,
            height: n,
            data,
            valid: vec![true; n * n],
        }
    }

    #[test]
    fn noiseless_stamp_is_fitted_exactly() {
        let truth = Params {
            sources: vec![[10.31, 9.77, 12_000.0]],
            sigma: 1.3,
            background: 55.0,
        };
        let stamp = synthetic(&truth, 3, 7.0, 7.0);
        let init = Params {
            sources: vec![[10.0, 10.0, 9_000.0]],
            sigma: 1.1,
            background: 40.0,
        };
        let out = fit(&stamp, &init, true, PixelNoise::new(5.0, 1.0), 50, 1e-9).unwrap();
        assert!(out.converged);
        let s = out.params.sources[0];
        assert!(
            (s[0] - 10.31).abs() < 1e-7 && (s[1] - 9.77).abs() < 1e-7,
            "{s:?}"
        );
        assert!((s[2] - 12_000.0).abs() < 1e-3);
        assert!((out.params.sigma - 1.3).abs() < 1e-8);
        assert!(out.chi2 < 1e-10);
    }

    #[test]
    fn profile_derivatives_match_finite_differences() {
        let (c, s, h) = (3.3, 1.2, 1e-6);
        let p = profile(0.0, 7, c, s);
        let pc = profile(0.0, 7, c + h, s);
        let ps = profile(0.0, 7, c, s + h);
        for i in 0..7 {
            assert!(((pc.e[i] - p.e[i]) / h - p.dc[i]).abs() < 1e-5);
            assert!(((ps.e[i] - p.e[i]) / h - p.ds[i]).abs() < 1e-5);
        }
    }

    #[test]
    fn crb_scales_as_one_over_sqrt_flux_without_background() {
        let mk = |f: f64| Params {
            sources: vec![[10.0, 10.0, f]],
            sigma: 1.27,
            background: 0.01,
        };
        let noise = PixelNoise { read_var_e2: 0.0 };
        let big = synthetic(&mk(1e4), 10, 0.0, 0.0);
        let a = cramer_rao(&big, &mk(1e4), true, noise).unwrap()[0].sqrt();
        let b = cramer_rao(&big, &mk(4e4), true, noise).unwrap()[0].sqrt();
        assert!((a / b - 2.0).abs() < 0.02, "{a} {b}");
        // photon-limited bound for a pixelated Gaussian ~ sqrt(sigma^2 + 1/12)/sqrt(N)
        let expected = (1.27f64.powi(2) + 1.0 / 12.0).sqrt() / 100.0;
        assert!((a / expected - 1.0).abs() < 0.05, "{a} vs {expected}");
    }
}
