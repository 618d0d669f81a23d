//! The true dome turbulence: the gradient of a wavefront with a von Karman spectrum.
//!
//! The estimator's prior (`tessera-host`'s field basis) and the metrology's simulated dome
//! (`tessera_metrology::turbulence`) both assume a wavefront with a *Gaussian* covariance,
//! whose spectrum falls off as `exp(-k^2 l^2 / 2)`: there is almost no structure finer than the
//! correlation length. Air is not like that. Kolmogorov turbulence has a power-law spectrum
//! of the optical path, `k^(-11/3)` in two dimensions, bounded by an outer scale `L0` (the
//! largest eddies) and an inner scale `l0` (below which viscosity, or here the averaging of
//! each fibre's ray bundle over the camera's aperture, smooths it). The modified von Karman
//! form (Andrews & Phillips, *Laser Beam Propagation through Random Media*, 2nd ed., 2005,
//! section 3.3) is
//!
//! ```text
//! P_W(k) ~ (k^2 + k0^2)^(-11/6) exp(-k^2 / km^2),   k0 = 2 pi / L0,  km = 5.92 / l0
//! ```
//!
//! and the apparent displacement of a spot is `grad W`, whose spectrum is `k^2 P_W(k)`: far
//! more of its variance sits at scales of a few robot pitches than the Gaussian prior allows.
//!
//! # Realisation
//!
//! A sum of `M` random Fourier features of the displacement itself: wave vectors drawn
//! isotropically with `|k|` from the radial density `k^3 P_W(k)` (tabulated and inverted),
//! uniform phases, each feature pointing along its wave vector, `d(x) = b sum k_hat sin(k.x +
//! phi)` with `b = 2 sigma / sqrt(M)`. Each feature is the gradient of `-(b / |k|) cos(k.x +
//! phi)`, so the field is curl-free exactly, and its covariance is the von Karman gradient
//! covariance in expectation, with `sigma` per axis.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use tessera_metrology::MetrologyError;

use super::invalid;

/// Statistics of the true dome turbulence.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VonKarman {
    /// RMS displacement per axis, um. Default 4 um, the amplitude DESI measured (3-8 um,
    /// PARAMETERS.md; Schlafly et al. 2024, AJ 168, 263: 7.3 um positioning error with ~3 um of
    /// centroid noise), the same as the estimator's prior: the spectrum differs, not the RMS.
    pub rms_um: f64,
    /// Outer scale `L0`, mm. ASSUMPTION: 300 mm, the scale of the air column between the
    /// focal plane and the corrector's last lens that a dome's thermal plumes fill.
    pub outer_scale_mm: f64,
    /// Inner scale `l0`, mm. ASSUMPTION: 30 mm, the width over which one fibre's ray bundle
    /// averages the air on its way to a camera aperture of ~10 cm (the bundle narrows to the
    /// fibre at the focal plane, so finer air still contributes a little). With these scales
    /// the displacements of two fibres one module pitch (6.2 mm) apart correlate at 0.87
    /// (trace covariance), 20 mm apart at 0.35, where the estimator's Gaussian 30 mm prior
    /// says 0.96 and 0.62.
    pub inner_scale_mm: f64,
    /// Random Fourier features summed per field.
    pub modes: usize,
}

impl Default for VonKarman {
    fn default() -> Self {
        Self {
            rms_um: 4.0,
            outer_scale_mm: 300.0,
            inner_scale_mm: 30.0,
            modes: 1024,
        }
    }
}

impl VonKarman {
    /// Check the values are usable.
    pub fn validate(&self) -> Result<(), MetrologyError> {
        if !(self.rms_um.is_finite() && (0.0..=1000.0).contains(&self.rms_um)) {
            return Err(invalid("von_karman.rms_um", self.rms_um, "0..=1000 um"));
        }
        if !(self.outer_scale_mm.is_finite() && self.outer_scale_mm > 0.0) {
            return Err(invalid(
                "von_karman.outer_scale_mm",
                self.outer_scale_mm,
                "must be > 0",
            ));
        }
        if !(self.inner_scale_mm.is_finite()
            && self.inner_scale_mm > 0.0
            && self.inner_scale_mm < self.outer_scale_mm)
        {
            return Err(invalid(
                "von_karman.inner_scale_mm",
                self.inner_scale_mm,
                "must be > 0 and below the outer scale",
            ));
        }
        if !(1..=1 << 16).contains(&self.modes) {
            return Err(invalid("von_karman.modes", self.modes as f64, "1..=65536"));
        }
        Ok(())
    }

    /// Radial density of the displacement's wave number (unnormalised), rad/mm.
    fn radial_density(&self, k: f64) -> f64 {
        let k0 = std::f64::consts::TAU / self.outer_scale_mm;
        let km = 5.92 / self.inner_scale_mm;
        k.powi(3) * (k * k + k0 * k0).powf(-11.0 / 6.0) * (-(k * k) / (km * km)).exp()
    }

    /// Inverse cumulative distribution of `|k|`, tabulated: `(cdf, k)` pairs.
    fn inverse_cdf(&self) -> Vec<(f64, f64)> {
        const N: usize = 4096;
        let k0 = std::f64::consts::TAU / self.outer_scale_mm;
        let km = 5.92 / self.inner_scale_mm;
        let (lo, hi) = ((1e-3 * k0).ln(), (6.0 * km).ln());
        let ks: Vec<f64> = (0..N)
            .map(|i| (lo + (hi - lo) * i as f64 / (N - 1) as f64).exp())
            .collect();
        let mut table = Vec::with_capacity(N);
        let mut acc = 0.0;
        table.push((0.0, ks[0]));
        for w in ks.windows(2) {
            acc += 0.5 * (self.radial_density(w[0]) + self.radial_density(w[1])) * (w[1] - w[0]);
            table.push((acc, w[1]));
        }
        for t in &mut table {
            t.0 /= acc;
        }
        table
    }
}

/// One exposure's true displacement field.
#[derive(Debug, Clone, PartialEq)]
pub struct VonKarmanField {
    /// Per feature: wave vector (rad/mm), phase.
    modes: Vec<([f64; 2], f64)>,
    /// Amplitude of each feature, mm.
    amplitude_mm: f64,
}

impl VonKarmanField {
    /// The field of one exposure, drawn from `seed`.
    pub fn new(cfg: &VonKarman, seed: u64) -> Result<Self, MetrologyError> {
        cfg.validate()?;
        let table = cfg.inverse_cdf();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let modes = (0..cfg.modes)
            .map(|_| {
                let u: f64 = rng.random_range(0.0..1.0);
                let i = table
                    .partition_point(|(c, _)| *c < u)
                    .clamp(1, table.len() - 1);
                let (c0, k0) = table[i - 1];
                let (c1, k1) = table[i];
                let k = if c1 > c0 {
                    k0 + (k1 - k0) * (u - c0) / (c1 - c0)
                } else {
                    k1
                };
                let theta = rng.random_range(0.0..std::f64::consts::TAU);
                let phase = rng.random_range(0.0..std::f64::consts::TAU);
                ([k * theta.cos(), k * theta.sin()], phase)
            })
            .collect();
        Ok(Self {
            modes,
            amplitude_mm: 2.0 * cfg.rms_um * 1e-3 / (cfg.modes as f64).sqrt(),
        })
    }

    /// Displacement at `p` (mm), mm.
    pub fn displacement_mm(&self, p: [f64; 2]) -> [f64; 2] {
        let mut d = [0.0; 2];
        for (k, phase) in &self.modes {
            let norm = k[0].hypot(k[1]);
            if norm == 0.0 {
                continue;
            }
            let s = (k[0] * p[0] + k[1] * p[1] + phase).sin() / norm;
            d[0] += k[0] * s;
            d[1] += k[1] * s;
        }
        [d[0] * self.amplitude_mm, d[1] * self.amplitude_mm]
    }

    /// The points displaced by the field (in parallel; independent of the thread count).
    pub fn displace(&self, points_mm: &[[f64; 2]]) -> Vec<[f64; 2]> {
        points_mm
            .par_iter()
            .map(|&p| {
                let d = self.displacement_mm(p);
                [p[0] + d[0], p[1] + d[1]]
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Trace covariance `E[d(x).d(x+r)] / 2` over seeds and points, mm^2.
    fn covariance(cfg: &VonKarman, sep_mm: f64) -> f64 {
        let (mut acc, mut n) = (0.0, 0.0);
        for seed in 0..150 {
            let f = VonKarmanField::new(cfg, seed).unwrap_or_else(|e| panic!("{e}"));
            for i in 0..20 {
                let p = [i as f64 * 53.0 - 500.0, (i * 7 % 20) as f64 * 41.0 - 400.0];
                let a = f.displacement_mm(p);
                let b = f.displacement_mm([p[0] + sep_mm * 0.6, p[1] + sep_mm * 0.8]);
                acc += 0.5 * (a[0] * b[0] + a[1] * b[1]);
                n += 1.0;
            }
        }
        acc / n
    }

    #[test]
    fn the_field_has_its_rms_and_the_von_karman_correlation() {
        let cfg = VonKarman::default();
        let s2 = (cfg.rms_um * 1e-3).powi(2);
        let v = covariance(&cfg, 0.0);
        assert!((v / s2 - 1.0).abs() < 0.1, "variance ratio {}", v / s2);
        // Hankel transform of k^3 P_W(k) (module docs): 0.87 at 6.2 mm, 0.35 at 20 mm; the
        // Gaussian 30 mm prior would give 0.96 and 0.62.
        let c6 = covariance(&cfg, 6.2) / v;
        let c20 = covariance(&cfg, 20.0) / v;
        assert!((c6 - 0.87).abs() < 0.07, "correlation at 6.2 mm {c6}");
        assert!((c20 - 0.35).abs() < 0.08, "correlation at 20 mm {c20}");
    }

    #[test]
    fn the_field_is_curl_free() {
        let f = VonKarmanField::new(&VonKarman::default(), 3).unwrap_or_else(|e| panic!("{e}"));
        // Circulation around a small square ~ curl * area: zero to the quadrature's accuracy.
        let h = 0.5;
        let p = [12.0, -7.0];
        let dy = |x: f64, y: f64| f.displacement_mm([x, y])[1];
        let dx = |x: f64, y: f64| f.displacement_mm([x, y])[0];
        let curl = (dy(p[0] + h, p[1]) - dy(p[0] - h, p[1])) / (2.0 * h)
            - (dx(p[0], p[1] + h) - dx(p[0], p[1] - h)) / (2.0 * h);
        let div = (dx(p[0] + h, p[1]) - dx(p[0] - h, p[1])) / (2.0 * h);
        assert!(
            curl.abs() < 1e-3 * div.abs().max(1e-9),
            "curl {curl} div {div}"
        );
    }

    #[test]
    fn fields_are_seeded_and_bad_values_are_errors() {
        let cfg = VonKarman::default();
        let p = [[1.0, 2.0], [30.0, -4.0]];
        let a = VonKarmanField::new(&cfg, 1).unwrap_or_else(|e| panic!("{e}"));
        let b = VonKarmanField::new(&cfg, 1).unwrap_or_else(|e| panic!("{e}"));
        let c = VonKarmanField::new(&cfg, 2).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(a.displace(&p), b.displace(&p));
        assert_ne!(a.displace(&p), c.displace(&p));
        for bad in [
            VonKarman {
                rms_um: -1.0,
                ..cfg
            },
            VonKarman {
                inner_scale_mm: 400.0,
                ..cfg
            },
            VonKarman { modes: 0, ..cfg },
        ] {
            assert!(VonKarmanField::new(&bad, 1).is_err());
        }
    }
}
