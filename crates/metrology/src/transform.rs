//! The camera-to-focal-plane transform, fitted on fiducials of known position.
//!
//! Pixels first go through the nominal camera model (its calibrated scale, rotation, parity
//! and lens distortion, [`CameraOptics::pixel_to_focal`]), so that even a bench with three
//! fiducials, which only constrain a similarity, keeps the known distortion. Then, as in DESI's
//! `desimeter` and SDSS-V's `coordio`, a similarity (scale, rotation, offset) and Zhao-Burge
//! vector polynomials (see [`crate::vector_poly`]) in coordinates normalised by the fiducial
//! field radius absorb whatever the nominal model got wrong (camera moved, focus changed,
//! distortion drifted). Both stages are linear least squares. Outliers (a misidentified fiducial, a fibre parked on one) are
//! rejected iteratively at `clip_sigma` times the residual sigma.
//!
//! With too few fiducials for the requested order the fit either lowers the order (default,
//! down to a plain similarity) or fails with [`MetrologyError::TooFewFiducials`].

use crate::error::{MetrologyError, Result, check};
use crate::linalg;
use crate::optics::{CameraOptics, Projector};
use crate::vector_poly::VectorBasis;

/// Transform-fit parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TransformConfig {
    /// Highest radial order of the curl-free `S` terms. 6 captures a radial distortion up to
    /// `r^5` (the default lens model's inverse needs it to stay below 0.1 um).
    pub s_order: u8,
    /// Highest radial order of the divergence-free `T` terms.
    pub t_order: u8,
    /// Lower the orders when the fiducials are too few, instead of failing.
    pub auto_reduce: bool,
    /// Required equations (2 per fiducial) per fitted term. 4 keeps the transform's own noise
    /// at the fiducials' centroid noise times sqrt(1/4) or better; DESI fits 13 terms on ~120
    /// fiducials (redundancy ~18).
    pub min_redundancy: f64,
    /// Outlier threshold, in residual sigma (per axis).
    pub clip_sigma: f64,
    /// Residuals below this (mm) are never rejected, so a near-perfect fit does not clip noise.
    pub clip_floor_mm: f64,
}

impl Default for TransformConfig {
    fn default() -> Self {
        TransformConfig {
            s_order: 6,
            t_order: 4,
            auto_reduce: true,
            min_redundancy: 4.0,
            clip_sigma: 4.0,
            clip_floor_mm: 0.002,
        }
    }
}

impl TransformConfig {
    /// Check the values are usable.
    pub fn validate(&self) -> Result<()> {
        check(
            (1..=12).contains(&self.s_order),
            "transform.s_order",
            f64::from(self.s_order),
            "1..=12",
        )?;
        check(
            self.t_order <= 12,
            "transform.t_order",
            f64::from(self.t_order),
            "0..=12",
        )?;
        check(
            self.min_redundancy >= 1.0 && self.min_redundancy < 100.0,
            "transform.min_redundancy",
            self.min_redundancy,
            "1..100",
        )?;
        check(
            self.clip_sigma > 2.0,
            "transform.clip_sigma",
            self.clip_sigma,
            "must be > 2",
        )
    }
}

/// Linear similarity pixel -> mm: `q = (p * x, y)`, `X = a qx - b qy + tx`, `Y = b qx + a qy + ty`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    /// `scale * cos(rotation)`.
    pub a: f64,
    /// `scale * sin(rotation)`.
    pub b: f64,
    /// Offset, mm.
    pub t_mm: [f64; 2],
    /// `true` if pixel x is mirrored before rotating.
    pub mirrored: bool,
}

impl Similarity {
    /// Apply to a pixel position.
    pub fn apply(&self, p: [f64; 2]) -> [f64; 2] {
        let qx = if self.mirrored { -p[0] } else { p[0] };
        [
            self.a * qx - self.b * p[1] + self.t_mm[0],
            self.b * qx + self.a * p[1] + self.t_mm[1],
        ]
    }

    /// Scale, mm per pixel.
    pub fn scale_mm_per_px(&self) -> f64 {
        self.a.hypot(self.b)
    }

    /// Rotation, degrees.
    pub fn rotation_deg(&self) -> f64 {
        self.b.atan2(self.a).to_degrees()
    }

    /// Least-squares fit on pairs (at least 2).
    pub fn fit(px: &[[f64; 2]], mm: &[[f64; 2]], mirrored: bool) -> Option<Self> {
        if px.len() < 2 || px.len() != mm.len() {
            return None;
        }
        let mut ata = [0.0; 16];
        let mut atb = [0.0; 4];
        for (p, m) in px.iter().zip(mm) {
            let qx = if mirrored { -p[0] } else { p[0] };
            let rows = [([qx, -p[1], 1.0, 0.0], m[0]), ([p[1], qx, 0.0, 1.0], m[1])];
            for (r, v) in rows {
                for i in 0..4 {
                    atb[i] += r[i] * v;
                    for j in 0..4 {
                        ata[i * 4 + j] += r[i] * r[j];
                    }
                }
            }
        }
        linalg::solve_spd(&mut ata, 4, &mut atb)?;
        Some(Similarity {
            a: atb[0],
            b: atb[1],
            t_mm: [atb[2], atb[3]],
            mirrored,
        })
    }
}

/// A fitted pixel -> focal-plane-mm transform.
#[derive(Debug, Clone, PartialEq)]
pub struct FvcTransform {
    nominal: Projector,
    similarity: Similarity,
    radius_mm: f64,
    basis: VectorBasis,
    coefficients: Vec<f64>,
    /// `(A^T A)^-1 * sigma^2`, K x K, for the mapping's own uncertainty.
    covariance: Vec<f64>,
}

impl FvcTransform {
    /// Pixel -> focal-plane mm.
    pub fn apply(&self, p_px: [f64; 2]) -> [f64; 2] {
        self.correct(self.nominal.pixel_to_focal(p_px))
    }

    /// The fitted correction applied to a nominal focal-plane position (mm -> mm).
    pub fn correct(&self, nominal_mm: [f64; 2]) -> [f64; 2] {
        let s = self.similarity.apply(nominal_mm);
        let u = [s[0] / self.radius_mm, s[1] / self.radius_mm];
        let d = self.basis.field_at(&self.coefficients, u);
        [s[0] + d[0], s[1] + d[1]]
    }

    /// 1-sigma error of the mapping itself at `p_px` (per axis, mm), propagated from the
    /// fiducial residuals through the coefficient covariance.
    pub fn uncertainty_mm(&self, p_px: [f64; 2]) -> f64 {
        let s = self.similarity.apply(self.nominal.pixel_to_focal(p_px));
        let u = [s[0] / self.radius_mm, s[1] / self.radius_mm];
        let k = self.basis.len();
        let mut all = Vec::with_capacity(k);
        self.basis.terms_at(u, &mut all);
        let [vx, vy] = linalg::quadratic_forms_2(&self.covariance, k, &all);
        (0.5 * (vx + vy)).max(0.0).sqrt()
    }

    /// Scale at the field centre, mm per pixel (nominal scale times the fitted correction).
    pub fn scale_mm_per_px(&self) -> f64 {
        self.similarity.scale_mm_per_px() * self.nominal.optics().pixel_scale_mm
    }

    /// The similarity stage (nominal mm -> mm; identity if the nominal model is exact).
    pub fn similarity(&self) -> Similarity {
        self.similarity
    }

    /// The vector-polynomial terms.
    pub fn basis(&self) -> &VectorBasis {
        &self.basis
    }

    /// Their coefficients, mm.
    pub fn coefficients(&self) -> &[f64] {
        &self.coefficients
    }

    /// Normalisation radius of the polynomial stage, mm.
    pub fn radius_mm(&self) -> f64 {
        self.radius_mm
    }
}

/// The result of fitting fiducials.
#[derive(Debug, Clone, PartialEq)]
pub struct TransformFit {
    /// The transform.
    pub transform: FvcTransform,
    /// Per input pair: kept (true) or rejected as an outlier.
    pub used: Vec<bool>,
    /// Per input pair: measured minus catalogue position after the fit, mm.
    pub residuals_mm: Vec<[f64; 2]>,
    /// RMS of the kept residuals (2-D), mm.
    pub rms_mm: f64,
    /// Description of the model actually fitted, e.g. `33 terms (27 S, 6 T): ...`.
    pub model: String,
}

impl TransformFit {
    /// Number of pairs kept.
    pub fn used_count(&self) -> usize {
        self.used.iter().filter(|u| **u).count()
    }
}

/// Fit pixel positions `px` onto catalogue positions `mm`, on top of the `nominal` camera
/// model. `catalogued` (the catalogue size) only enters error messages.
pub fn fit_transform(
    px: &[[f64; 2]],
    mm: &[[f64; 2]],
    nominal: &CameraOptics,
    config: &TransformConfig,
    catalogued: usize,
) -> Result<TransformFit> {
    config.validate()?;
    nominal.validate()?;
    let projector = nominal.projector();
    let q: Vec<[f64; 2]> = px.iter().map(|p| projector.pixel_to_focal(*p)).collect();
    if px.len() != mm.len() {
        return Err(MetrologyError::InvalidInput(format!(
            "{} pixel positions for {} catalogue positions",
            px.len(),
            mm.len()
        )));
    }
    let too_few = |found: usize, basis: &VectorBasis| MetrologyError::TooFewFiducials {
        identified: found,
        catalogued,
        needed: if config.auto_reduce {
            SIMILARITY_MIN
        } else {
            needed(basis.len(), config.min_redundancy).max(SIMILARITY_MIN)
        },
        model: basis.describe(),
        search_radius_mm: f64::NAN,
    };
    let mut used = vec![true; px.len()];
    let mut basis = VectorBasis::zhao_burge(config.s_order, config.t_order);
    for _ in 0..12 {
        let n_used = used.iter().filter(|u| **u).count();
        basis = choose_basis(basis, n_used, config)
            .ok_or_else(|| too_few(n_used, &VectorBasis::similarity()))?;
        let (kpx, kmm): (Vec<[f64; 2]>, Vec<[f64; 2]>) = q
            .iter()
            .zip(mm)
            .zip(&used)
            .filter(|(_, u)| **u)
            .map(|((p, m), _)| (*p, *m))
            .unzip();
        let t = fit_once(&kpx, &kmm, &projector, &basis).ok_or_else(|| {
            MetrologyError::DegenerateFiducials {
                model: basis.describe(),
            }
        })?;
        let residuals: Vec<[f64; 2]> = q
            .iter()
            .zip(mm)
            .map(|(p, m)| {
                let f = t.correct(*p);
                [f[0] - m[0], f[1] - m[1]]
            })
            .collect();
        let dof = (2 * n_used).saturating_sub(basis.len()).max(1);
        let rss: f64 = residuals
            .iter()
            .zip(&used)
            .filter(|(_, u)| **u)
            .map(|(r, _)| r[0] * r[0] + r[1] * r[1])
            .sum();
        let sigma = (rss / dof as f64).sqrt();
        let limit = (config.clip_sigma * sigma).max(config.clip_floor_mm);
        let next: Vec<bool> = residuals
            .iter()
            .map(|r| r[0].hypot(r[1]) <= limit)
            .collect();
        if next == used || next.iter().filter(|u| **u).count() < 3 {
            let kept: Vec<&[f64; 2]> = residuals
                .iter()
                .zip(&used)
                .filter(|(_, u)| **u)
                .map(|(r, _)| r)
                .collect();
            let rms = (kept.iter().map(|r| r[0] * r[0] + r[1] * r[1]).sum::<f64>()
                / kept.len().max(1) as f64)
                .sqrt();
            let mut t = t;
            for c in &mut t.covariance {
                *c *= sigma * sigma; // sigma is already per axis (rss over 2N equations)
            }
            return Ok(TransformFit {
                model: basis.describe(),
                transform: t,
                used,
                residuals_mm: residuals,
                rms_mm: rms,
            });
        }
        used = next;
    }
    Err(MetrologyError::DegenerateFiducials {
        model: format!("{} (outlier rejection did not settle)", basis.describe()),
    })
}

/// Fiducials needed for the similarity fallback: 3 (6 equations, 4 unknowns, so one
/// outlier shows).
const SIMILARITY_MIN: usize = 3;

/// Fiducials needed for `terms` terms at the given redundancy (2 equations per fiducial).
fn needed(terms: usize, redundancy: f64) -> usize {
    ((terms as f64 * redundancy) / 2.0).ceil() as usize
}

/// The largest model the fiducials support, stepping down from `basis`.
fn choose_basis(basis: VectorBasis, n: usize, cfg: &TransformConfig) -> Option<VectorBasis> {
    if n >= needed(basis.len(), cfg.min_redundancy).max(3) {
        return Some(basis);
    }
    if !cfg.auto_reduce {
        return None;
    }
    let (mut s, mut t) = (cfg.s_order, cfg.t_order);
    while s > 2 || t > 2 {
        s = s.saturating_sub(1).max(2);
        t = t.saturating_sub(1).max(2);
        let b = VectorBasis::zhao_burge(s, t);
        if n >= needed(b.len(), cfg.min_redundancy).max(3) {
            return Some(b);
        }
    }
    // A similarity on top of the nominal model is what a 3-fiducial module bench can do.
    (n >= SIMILARITY_MIN).then(VectorBasis::similarity)
}

fn fit_once(
    q: &[[f64; 2]],
    mm: &[[f64; 2]],
    nominal: &Projector,
    basis: &VectorBasis,
) -> Option<FvcTransform> {
    let similarity = Similarity::fit(q, mm, false)?;
    let mapped: Vec<[f64; 2]> = q.iter().map(|p| similarity.apply(*p)).collect();
    let radius_mm = mm
        .iter()
        .map(|m| m[0].hypot(m[1]))
        .fold(0.0, f64::max)
        .max(1e-3);
    let k = basis.len();
    let mut ata = vec![0.0; k * k];
    let mut atb = vec![0.0; k];
    let mut vx = vec![0.0; k];
    let mut vy = vec![0.0; k];
    let mut all = Vec::with_capacity(k);
    for (s, m) in mapped.iter().zip(mm) {
        let u = [s[0] / radius_mm, s[1] / radius_mm];
        basis.terms_at(u, &mut all);
        for (i, v) in all.iter().enumerate() {
            vx[i] = v[0];
            vy[i] = v[1];
        }
        let d = [m[0] - s[0], m[1] - s[1]];
        for i in 0..k {
            atb[i] += vx[i] * d[0] + vy[i] * d[1];
            for j in 0..=i {
                ata[i * k + j] += vx[i] * vx[j] + vy[i] * vy[j];
            }
        }
    }
    for i in 0..k {
        for j in (i + 1)..k {
            ata[i * k + j] = ata[j * k + i];
        }
    }
    let covariance = linalg::invert_spd(&ata, k)?;
    let mut coefficients = atb;
    let mut a = ata;
    linalg::solve_spd(&mut a, k, &mut coefficients)?;
    Some(FvcTransform {
        nominal: nominal.clone(),
        similarity,
        radius_mm,
        basis: basis.clone(),
        coefficients,
        covariance,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vector_poly::VectorTerm;

    fn grid(n: usize, r: f64) -> Vec<[f64; 2]> {
        let mut v = Vec::new();
        for j in 0..n {
            for i in 0..n {
                let p = [
                    -r + 2.0 * r * i as f64 / (n - 1) as f64,
                    -r + 2.0 * r * j as f64 / (n - 1) as f64,
                ];
                if p[0].hypot(p[1]) <= r {
                    v.push(p);
                }
            }
        }
        v
    }

    /// The true camera differs from the nominal one by what a real FVC drifts by.
    fn drifted(nominal: &CameraOptics, new_terms: bool) -> CameraOptics {
        let mut o = nominal.clone();
        o.rotation_deg += 0.3;
        o.pixel_scale_mm *= 1.0005;
        o.centre_px[0] += 2.5;
        o.centre_px[1] -= 1.5;
        o.radial_k1 *= 1.2;
        if new_terms {
            o.distortion_terms = vec![
                (VectorTerm::S { n: 3, m: 1 }, 0.08),
                (VectorTerm::T { n: 2, m: 0 }, 0.02),
            ];
        }
        o
    }

    #[test]
    fn recovers_a_drifted_camera_without_noise() {
        let mut nominal = CameraOptics::covering(600.0);
        nominal.rotation_deg = 1.7;
        nominal.mirrored = true;
        let truth = drifted(&nominal, true);
        let mm = grid(30, 600.0);
        let px: Vec<[f64; 2]> = mm.iter().map(|p| truth.focal_to_pixel(*p)).collect();
        let fit = fit_transform(&px, &mm, &nominal, &TransformConfig::default(), mm.len()).unwrap();
        assert_eq!(fit.used_count(), mm.len());
        assert!(fit.rms_mm < 1e-4, "rms {} mm", fit.rms_mm);
        for p in [[12.3, -400.1], [-333.0, 222.0], [500.0, 100.0]] {
            let back = fit.transform.apply(truth.focal_to_pixel(p));
            assert!((back[0] - p[0]).hypot(back[1] - p[1]) < 1e-4);
        }
        assert!((fit.transform.scale_mm_per_px() / truth.pixel_scale_mm - 1.0).abs() < 1e-3);
    }

    #[test]
    fn rejects_a_misidentified_fiducial() {
        let o = CameraOptics::covering(300.0);
        let mm = grid(12, 300.0);
        let mut px: Vec<[f64; 2]> = mm.iter().map(|p| o.focal_to_pixel(*p)).collect();
        px[7][0] += 10.0; // 2 mm off
        let fit = fit_transform(&px, &mm, &o, &TransformConfig::default(), mm.len()).unwrap();
        assert!(!fit.used[7]);
        assert_eq!(fit.used_count(), mm.len() - 1);
        assert!(fit.residuals_mm[7][0] > 1.5);
        assert!(fit.rms_mm < 1e-3);
    }

    #[test]
    fn order_is_lowered_or_refused_for_few_fiducials() {
        let nominal = CameraOptics::covering(50.0);
        let truth = drifted(&nominal, false);
        let mm = vec![[0.0, 40.0], [35.0, -20.0], [-35.0, -20.0], [0.0, 0.0]];
        let px: Vec<[f64; 2]> = mm.iter().map(|p| truth.focal_to_pixel(*p)).collect();
        let fit = fit_transform(&px, &mm, &nominal, &TransformConfig::default(), 4).unwrap();
        assert!(fit.model.starts_with("4 terms"), "{}", fit.model);
        // the similarity on top of the nominal distortion model still lands within microns
        let p = [20.0, 10.0];
        let back = fit.transform.apply(truth.focal_to_pixel(p));
        assert!((back[0] - p[0]).hypot(back[1] - p[1]) < 0.002, "{back:?}");
        let strict = TransformConfig {
            auto_reduce: false,
            ..TransformConfig::default()
        };
        let err = fit_transform(&px, &mm, &nominal, &strict, 4)
            .unwrap_err()
            .to_string();
        assert!(err.contains("too few fiducials"), "{err}");
        let err = fit_transform(&px[..2], &mm[..2], &nominal, &TransformConfig::default(), 4)
            .unwrap_err();
        assert!(
            matches!(err, MetrologyError::TooFewFiducials { identified: 2, .. }),
            "{err}"
        );
    }
}
