//! A smooth random displacement field on the focal plane as a finite sum of Gaussian bumps,
//! the representation the turbulence estimator ([`super::estimate`]) solves in.
//!
//! A stationary Gaussian random field with covariance `s^2 exp(-d^2 / 2 L^2)` is white noise
//! convolved with a Gaussian of width `L / sqrt(2)`. Putting that convolution kernel on a square
//! grid of spacing `h` with independent weights of variance `w^2` gives the covariance
//! `w^2 pi sigma^2 / h^2 exp(-d^2 / 4 sigma^2)` (sum ~ integral for `h <= sigma`), so
//! `sigma = L / sqrt(2)` and `w^2 = s^2 h^2 / (pi sigma^2)` reproduce the field's prior with a
//! few thousand unknowns for a whole MUST focal plane instead of one per point (the exact
//! Gaussian process would be a dense 60,000-square system). Each bump is cut at 3 sigma
//! (1.1 % of its peak), so a point touches ~28 bumps and the normal equations are sparse.
//!
//! Two shapes ([`FieldShape`]): `CurlFree`, the displacement is the gradient of one scalar
//! wavefront so expanded (the physics of dome turbulence, `tessera_metrology::turbulence`, and
//! desimeter's `gradwavefront` model: half the unknowns, and the two axes inform each other);
//! `Independent`, one expansion per axis (desimeter's `independent` model).

/// Grid spacing in units of the bump width (`h = sigma`: the sum matches the integral to ~1 %
/// of the variance, tests below; 0.75 sigma changes the loop's result by < 0.01 um and costs
/// 1.8 times the unknowns).
const SPACING_PER_SIGMA: f64 = 1.0;
/// Bumps are cut beyond this many widths.
const CUT_SIGMAS: f64 = 3.0;

/// Shape of the fitted field.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FieldShape {
    /// Gradient of a scalar wavefront (curl-free).
    #[default]
    CurlFree,
    /// Independent fields per axis.
    Independent,
}

/// The grid of Gaussian bumps covering a region.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldBasis {
    shape: FieldShape,
    origin_mm: [f64; 2],
    spacing_mm: f64,
    sigma_mm: f64,
    nx: usize,
    ny: usize,
    /// Prior variance of each weight (mm^2, curl-free: of the wavefront, mm^4).
    pub weight_variance: f64,
}

/// How one displacement component at a point depends on the weights: `(index, value)`.
pub type BasisRow = Vec<(u32, f32)>;

impl FieldBasis {
    /// Bumps for a displacement field of RMS `rms_mm` per axis and correlation length
    /// `correlation_mm` (of the wavefront, for `CurlFree`) covering every point of `points`
    /// (plus a margin of the cut radius). `None` if there is nothing to cover or the
    /// statistics are unusable.
    pub fn covering(
        points: &[[f64; 2]],
        shape: FieldShape,
        rms_mm: f64,
        correlation_mm: f64,
    ) -> Option<Self> {
        if !(correlation_mm.is_finite() && correlation_mm > 0.0 && rms_mm.is_finite()) {
            return None;
        }
        let sigma = correlation_mm / std::f64::consts::SQRT_2;
        let h = SPACING_PER_SIGMA * sigma;
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in points
            .iter()
            .filter(|p| p[0].is_finite() && p[1].is_finite())
        {
            for a in 0..2 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        if lo[0] > hi[0] {
            return None;
        }
        let margin = CUT_SIGMAS * sigma;
        let origin_mm = [lo[0] - margin, lo[1] - margin];
        let n = |a: usize| ((hi[a] - lo[a] + 2.0 * margin) / h).ceil() as usize + 1;
        // Field variance s^2 = w^2 pi sigma^2 / h^2 (module docs); curl-free: the wavefront's
        // s_W = rms * l, so that its gradient has `rms` per axis.
        let s = match shape {
            FieldShape::CurlFree => rms_mm * correlation_mm,
            FieldShape::Independent => rms_mm,
        };
        Some(Self {
            shape,
            origin_mm,
            spacing_mm: h,
            sigma_mm: sigma,
            nx: n(0),
            ny: n(1),
            weight_variance: s * s * h * h / (std::f64::consts::PI * sigma * sigma),
        })
    }

    /// Number of weights.
    pub fn len(&self) -> usize {
        match self.shape {
            FieldShape::CurlFree => self.nx * self.ny,
            FieldShape::Independent => 2 * self.nx * self.ny,
        }
    }

    /// Whether there are no weights.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Offset between a tap's x weight and its y weight ([`Tap`]): 0 for the curl-free shape
    /// (both components are derivatives of the same bump), the bump count for the
    /// independent one (the y field has its own weights).
    pub fn y_shift(&self) -> u32 {
        match self.shape {
            FieldShape::CurlFree => 0,
            FieldShape::Independent => (self.nx * self.ny) as u32,
        }
    }

    /// Appends to `out` the taps of the displacement at `p`, sorted by weight index (one per
    /// bump within the cut radius, ~28), and returns how many.
    pub fn taps(&self, p: [f64; 2], out: &mut Vec<Tap>) -> usize {
        let cut = CUT_SIGMAS * self.sigma_mm;
        let s2 = self.sigma_mm * self.sigma_mm;
        let range = |a: usize, n: usize| {
            let lo = ((p[a] - cut - self.origin_mm[a]) / self.spacing_mm)
                .ceil()
                .max(0.0) as usize;
            let hi = ((p[a] + cut - self.origin_mm[a]) / self.spacing_mm).floor();
            let hi = if hi < 0.0 {
                0
            } else {
                (hi as usize + 1).min(n)
            };
            lo..hi
        };
        let before = out.len();
        for iy in range(1, self.ny) {
            let dy = p[1] - (self.origin_mm[1] + iy as f64 * self.spacing_mm);
            for ix in range(0, self.nx) {
                let dx = p[0] - (self.origin_mm[0] + ix as f64 * self.spacing_mm);
                let d2 = dx * dx + dy * dy;
                if d2 > cut * cut {
                    continue;
                }
                let phi = (-0.5 * d2 / s2).exp();
                let index = (iy * self.nx + ix) as u32;
                out.push(match self.shape {
                    FieldShape::CurlFree => Tap {
                        index,
                        x: (-dx / s2 * phi) as f32,
                        y: (-dy / s2 * phi) as f32,
                    },
                    FieldShape::Independent => Tap {
                        index,
                        x: phi as f32,
                        y: phi as f32,
                    },
                });
            }
        }
        out.len() - before
    }

    /// The rows of the x and y displacement at `p` (the same as [`Self::taps`], one list per
    /// component).
    pub fn rows(&self, p: [f64; 2]) -> [BasisRow; 2] {
        let mut taps = Vec::with_capacity(60);
        self.taps(p, &mut taps);
        let ys = self.y_shift();
        [
            taps.iter().map(|t| (t.index, t.x)).collect(),
            taps.iter().map(|t| (t.index + ys, t.y)).collect(),
        ]
    }
}

/// How both displacement components at one point depend on one bump: the x component on
/// weight `index` with coefficient `x`, the y component on weight `index +`
/// [`FieldBasis::y_shift`] with coefficient `y`. One tap serves both axes, so a point's
/// basis costs one index and two `f32` per bump (12 bytes) and one pass over them evaluates
/// or scatters both components.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tap {
    /// Weight index of the x component (within one exposure's weights).
    pub index: u32,
    /// Coefficient of the x component.
    pub x: f32,
    /// Coefficient of the y component.
    pub y: f32,
}

/// Taps on consecutive weights: the `len` taps from `tap` in a tap arena act on the weights
/// `index..index + len` (a row of the bump grid; a point's ~28 taps are ~7 such runs). The
/// solver walks runs so that its weight accesses are contiguous.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Run {
    /// First tap, in the tap arena.
    pub tap: u32,
    /// Weight index of the first tap's x component.
    pub index: u32,
    /// Taps in the run.
    pub len: u32,
}

/// Appends to `out` the runs of `taps` (sorted by index, as [`FieldBasis::taps`] gives them),
/// whose first tap sits at `tap_base` in its arena; returns how many.
pub fn runs(taps: &[Tap], tap_base: usize, out: &mut Vec<Run>) -> usize {
    let before = out.len();
    for (k, t) in taps.iter().enumerate() {
        let started = out.len() > before;
        match out.last_mut() {
            Some(r) if started && r.index + r.len == t.index => r.len += 1,
            _ => out.push(Run {
                tap: (tap_base + k) as u32,
                index: t.index,
                len: 1,
            }),
        }
    }
    out.len() - before
}

/// [`field_at_taps`] over runs of the tap arena `taps`.
#[inline]
pub fn field_at_runs(
    runs: &[Run],
    taps: &[Tap],
    w: &[f64],
    offset: usize,
    y_shift: u32,
) -> [f64; 2] {
    let mut f = [0.0; 2];
    for r in runs {
        let (i, n) = (offset + r.index as usize, r.len as usize);
        let Some(t) = taps.get(r.tap as usize..r.tap as usize + n) else {
            continue;
        };
        let (Some(wx), Some(wy)) = (
            w.get(i..i + n),
            w.get(i + y_shift as usize..i + y_shift as usize + n),
        ) else {
            continue;
        };
        for ((t, a), b) in t.iter().zip(wx).zip(wy) {
            f[0] += f64::from(t.x) * a;
            f[1] += f64::from(t.y) * b;
        }
    }
    f
}

/// [`scatter_taps`] over runs of the tap arena `taps`.
#[inline]
pub fn scatter_runs(
    runs: &[Run],
    taps: &[Tap],
    out: &mut [f64],
    offset: usize,
    y_shift: u32,
    u: [f64; 2],
) {
    for r in runs {
        let (i, n) = (offset + r.index as usize, r.len as usize);
        let Some(t) = taps.get(r.tap as usize..r.tap as usize + n) else {
            continue;
        };
        if y_shift == 0 {
            if let Some(o) = out.get_mut(i..i + n) {
                for (t, o) in t.iter().zip(o) {
                    *o += f64::from(t.x) * u[0] + f64::from(t.y) * u[1];
                }
            }
            continue;
        }
        if let Some(o) = out.get_mut(i..i + n) {
            for (t, o) in t.iter().zip(o) {
                *o += f64::from(t.x) * u[0];
            }
        }
        let iy = i + y_shift as usize;
        if let Some(o) = out.get_mut(iy..iy + n) {
            for (t, o) in t.iter().zip(o) {
                *o += f64::from(t.y) * u[1];
            }
        }
    }
}

/// Both components `(taps . w[offset..], taps . w[offset + y_shift..])` of a field at a point.
#[inline]
pub fn field_at_taps(taps: &[Tap], w: &[f64], offset: usize, y_shift: u32) -> [f64; 2] {
    let mut f = [0.0; 2];
    let Some(w) = w.get(offset..) else {
        return f;
    };
    if y_shift == 0 {
        // Curl-free: both components read the same weight.
        for t in taps {
            if let Some(v) = w.get(t.index as usize) {
                f[0] += f64::from(t.x) * v;
                f[1] += f64::from(t.y) * v;
            }
        }
        return f;
    }
    for t in taps {
        let i = t.index as usize;
        if let (Some(a), Some(b)) = (w.get(i), w.get(i + y_shift as usize)) {
            f[0] += f64::from(t.x) * a;
            f[1] += f64::from(t.y) * b;
        }
    }
    f
}

/// `out[offset..] += u[0] * taps.x` and `out[offset + y_shift..] += u[1] * taps.y`.
#[inline]
pub fn scatter_taps(taps: &[Tap], out: &mut [f64], offset: usize, y_shift: u32, u: [f64; 2]) {
    let Some(out) = out.get_mut(offset..) else {
        return;
    };
    if y_shift == 0 {
        for t in taps {
            if let Some(o) = out.get_mut(t.index as usize) {
                *o += f64::from(t.x) * u[0] + f64::from(t.y) * u[1];
            }
        }
        return;
    }
    for t in taps {
        let i = t.index as usize;
        if let Some(o) = out.get_mut(i) {
            *o += f64::from(t.x) * u[0];
        }
        if let Some(o) = out.get_mut(i + y_shift as usize) {
            *o += f64::from(t.y) * u[1];
        }
    }
}

/// `row . weights[offset..]`.
pub fn dot_row(row: &BasisRow, weights: &[f64], offset: usize) -> f64 {
    row.iter()
        .map(|&(j, v)| {
            weights
                .get(offset + j as usize)
                .map_or(0.0, |w| f64::from(v) * w)
        })
        .sum()
}

/// `out[offset..] += value * row`.
pub fn scatter_row(row: &BasisRow, out: &mut [f64], offset: usize, value: f64) {
    for &(j, v) in row {
        if let Some(o) = out.get_mut(offset + j as usize) {
            *o += f64::from(v) * value;
        }
    }
}

/// Preconditioned conjugate gradients for `H x = b`, starting from `x`. `apply(x, out)` sets
/// `out = H x`; `precondition(r, z)` sets `z = M^-1 r` for a symmetric positive-definite
/// approximation `M` of `H`. Returns the iterations used.
pub fn conjugate_gradients(
    apply: &mut dyn FnMut(&[f64], &mut [f64]),
    precondition: &dyn Fn(&[f64], &mut [f64]),
    b: &[f64],
    x: &mut [f64],
    tolerance: f64,
    max_iterations: usize,
) -> usize {
    let n = b.len();
    let dot = |u: &[f64], v: &[f64]| u.iter().zip(v).map(|(a, b)| a * b).sum::<f64>();
    let mut hx = vec![0.0; n];
    apply(x, &mut hx);
    let mut r: Vec<f64> = b.iter().zip(&hx).map(|(b, h)| b - h).collect();
    let mut z = vec![0.0; n];
    precondition(&r, &mut z);
    let mut p = z.clone();
    let mut rz = dot(&r, &z);
    let target = tolerance * tolerance * dot(b, b).max(1e-300);
    let mut hp = vec![0.0; n];
    for it in 0..max_iterations {
        if dot(&r, &r) <= target {
            return it;
        }
        apply(&p, &mut hp);
        let php = dot(&p, &hp);
        if php <= 0.0 {
            return it;
        }
        let alpha = rz / php;
        for i in 0..n {
            x[i] += alpha * p[i];
            r[i] -= alpha * hp[i];
        }
        precondition(&r, &mut z);
        let rz_new = dot(&r, &z);
        let beta = if rz > 0.0 { rz_new / rz } else { 0.0 };
        rz = rz_new;
        for i in 0..n {
            p[i] = z[i] + beta * p[i];
        }
    }
    max_iterations
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Prior covariance of component `a` at `p` and component `b` at `q`: w^2 sum row row.
    fn cov(basis: &FieldBasis, p: [f64; 2], q: [f64; 2], a: usize, b: usize) -> f64 {
        let (rp, rq) = (basis.rows(p), basis.rows(q));
        let mut s = 0.0;
        for (j, x) in &rp[a] {
            if let Some((_, y)) = rq[b].iter().find(|e| e.0 == *j) {
                s += f64::from(*x) * f64::from(*y);
            }
        }
        s * basis.weight_variance
    }

    #[test]
    fn independent_bumps_reproduce_the_gaussian_covariance() {
        let l = 30.0;
        let b = FieldBasis::covering(
            &[[-200.0, -200.0], [200.0, 200.0]],
            FieldShape::Independent,
            0.004,
            l,
        )
        .unwrap_or_else(|| panic!("basis"));
        let v0 = 0.004_f64 * 0.004;
        for (p, d) in [
            ([3.0, -7.0], 0.0),
            ([10.0, 4.0], 30.0),
            ([-50.0, 20.0], 60.0),
        ] {
            let want = v0 * (-d * d / (2.0 * l * l)).exp();
            for a in 0..2 {
                let c = cov(&b, p, [p[0] + d, p[1]], a, a);
                assert!((c - want).abs() < 0.03 * v0, "d {d}: {c} vs {want}");
            }
            assert!(cov(&b, p, [p[0] + d, p[1]], 0, 1).abs() < 1e-12);
        }
    }

    #[test]
    fn curl_free_bumps_reproduce_the_gradient_covariance() {
        let l = 30.0;
        let b = FieldBasis::covering(
            &[[-200.0, -200.0], [200.0, 200.0]],
            FieldShape::CurlFree,
            0.004,
            l,
        )
        .unwrap_or_else(|| panic!("basis"));
        let v0 = 0.004_f64 * 0.004;
        let p = [7.0, -3.0];
        assert!((cov(&b, p, p, 0, 0) / v0 - 1.0).abs() < 0.05);
        assert!((cov(&b, p, p, 1, 1) / v0 - 1.0).abs() < 0.05);
        // Separation l along x: longitudinal (x-x) (1 - 1) e^-1/2 = 0, transverse (y-y) e^-1/2.
        let q = [p[0] + l, p[1]];
        assert!((cov(&b, p, q, 0, 0) / v0).abs() < 0.05);
        assert!((cov(&b, p, q, 1, 1) / v0 - 0.607).abs() < 0.05);
    }

    #[test]
    fn conjugate_gradients_solve_a_small_system() {
        // H = [[4, 1], [1, 3]].
        let h = [[4.0, 1.0], [1.0, 3.0]];
        let mut apply = |x: &[f64], out: &mut [f64]| {
            for i in 0..2 {
                out[i] = h[i][0] * x[0] + h[i][1] * x[1];
            }
        };
        let mut x = [0.0; 2];
        let jacobi = |r: &[f64], z: &mut [f64]| {
            z[0] = r[0] / 4.0;
            z[1] = r[1] / 3.0;
        };
        let it = conjugate_gradients(&mut apply, &jacobi, &[1.0, 2.0], &mut x, 1e-12, 50);
        assert!(it <= 3, "{it}");
        assert!((x[0] - 1.0 / 11.0).abs() < 1e-9 && (x[1] - 7.0 / 11.0).abs() < 1e-9);
    }
}
