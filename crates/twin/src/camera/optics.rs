//! The true camera geometry: the lens's distortion as it is, not as the metrology models it,
//! and the small movements of the camera between exposures.
//!
//! The metrology maps pixels to the focal plane with its nominal camera model (radial `k1`,
//! `k2`) and then fits a similarity plus Zhao-Burge terms up to `S6` / `T4` on the fiducials
//! (fewer with few fiducials: a module's three allow a similarity only). The true lens differs
//! in three ways, none of which that fit can take out entirely:
//!
//! * its `k1` is not the model's (a lens made to a tolerance; the model is the design value);
//! * it has an `r^5` term the model sets to zero;
//! * it has a residual of higher order (Zhao-Burge `S7`, `S8`, `T5`, `T6`: the terms just
//!   beyond what the transform fits), with random coefficients of a given total RMS.
//!
//! Between exposures the camera moves by a small similarity (offset, rotation, scale: the
//! mount's flexure and the air's temperature in a few seconds), drawn afresh per exposure.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use tessera_metrology::MetrologyError;
use tessera_metrology::optics::{CameraOptics, Projector};
use tessera_metrology::vector_poly::VectorTerm;

use super::invalid;

/// How the true lens differs from the nominal model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrueOptics {
    /// Relative error of the model's `k1`. ASSUMPTION: 0.05 (5 % of the design distortion:
    /// an optician's tolerance on a lens's distortion is typically quoted at 5-10 % of it).
    pub radial_k1_error: f64,
    /// True `k2` (coefficient of `r^5`, normalised radius), absent from the model.
    /// ASSUMPTION: 2e-4, a fifth of the model's `k1`, the order of a fifth-order term of a
    /// corrected lens.
    pub radial_k2: f64,
    /// RMS over the camera's field of the distortion beyond the transform's terms, um.
    /// ASSUMPTION: 1 um, a small part of the 11 um RMS (2-D) that DESI's online system
    /// budgets for the whole chain from the sky to the fibre (Kent et al. 2023, AJ,
    /// doi:10.3847/1538-3881/acf7c3); no published figure isolates it.
    pub residual_um: f64,
}

impl Default for TrueOptics {
    fn default() -> Self {
        Self {
            radial_k1_error: 0.05,
            radial_k2: 2e-4,
            residual_um: 1.0,
        }
    }
}

impl TrueOptics {
    /// The lens the model describes.
    pub fn nominal() -> Self {
        Self {
            radial_k1_error: 0.0,
            radial_k2: 0.0,
            residual_um: 0.0,
        }
    }

    /// Check the values are usable.
    pub fn validate(&self) -> Result<(), MetrologyError> {
        if !(self.radial_k1_error.is_finite() && self.radial_k1_error.abs() <= 1.0) {
            return Err(invalid(
                "optics.radial_k1_error",
                self.radial_k1_error,
                "|e| <= 1",
            ));
        }
        if !(self.radial_k2.is_finite() && self.radial_k2.abs() < 0.01) {
            return Err(invalid("optics.radial_k2", self.radial_k2, "|k2| < 0.01"));
        }
        if !(self.residual_um.is_finite() && (0.0..=1000.0).contains(&self.residual_um)) {
            return Err(invalid(
                "optics.residual_um",
                self.residual_um,
                "0..=1000 um",
            ));
        }
        Ok(())
    }

    /// The true optics of a camera whose nominal model is `nominal`, the residual's
    /// coefficients drawn from `seed`.
    pub fn apply(&self, nominal: &CameraOptics, seed: u64) -> CameraOptics {
        let mut o = nominal.clone();
        o.radial_k1 *= 1.0 + self.radial_k1_error;
        o.radial_k2 += self.radial_k2;
        if self.residual_um > 0.0 {
            let terms = residual_terms();
            let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0D15_7041_0000_0001);
            let draws: Vec<f64> = terms
                .iter()
                .map(|_| rng.sample::<f64, _>(rand_distr::StandardNormal))
                .collect();
            // Zhao-Burge terms are normalised to unit RMS over the disk (and orthogonal), so
            // the total RMS is the root sum of squares of the coefficients.
            let norm = draws.iter().map(|d| d * d).sum::<f64>().sqrt().max(1e-12);
            let scale_mm = self.residual_um * 1e-3 / norm;
            for (t, d) in terms.into_iter().zip(draws) {
                o.distortion_terms.push((t, d * scale_mm));
            }
        }
        o
    }
}

/// `S7`, `S8`, `T5`, `T6`: every term of the orders just beyond the default transform.
fn residual_terms() -> Vec<VectorTerm> {
    let mut terms = Vec::new();
    for n in [7u8, 8] {
        for m in (-(i16::from(n))..=i16::from(n)).step_by(2) {
            terms.push(VectorTerm::S { n, m: m as i8 });
        }
    }
    for n in [5u8, 6] {
        for m in (-(i16::from(n) - 2)..=(i16::from(n) - 2)).step_by(2) {
            terms.push(VectorTerm::T { n, m: m as i8 });
        }
    }
    terms
}

/// RMS of the camera's movement between exposures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Drift {
    /// Offset per axis, um on the focal plane. ASSUMPTION: 5 um (the mount's flexure over
    /// seconds; a 10 m camera-to-plate path moves 1 um per 0.1 urad of tilt).
    pub offset_um: f64,
    /// Rotation, urad. ASSUMPTION: 10 urad.
    pub rotation_urad: f64,
    /// Scale, parts per million. ASSUMPTION: 10 ppm (1 C of air or truss over a 10 m
    /// path changes the scale by ~1-23 ppm, from air refraction to aluminium expansion).
    pub scale_ppm: f64,
}

impl Default for Drift {
    fn default() -> Self {
        Self {
            offset_um: 5.0,
            rotation_urad: 10.0,
            scale_ppm: 10.0,
        }
    }
}

impl Drift {
    /// No movement.
    pub fn none() -> Self {
        Self {
            offset_um: 0.0,
            rotation_urad: 0.0,
            scale_ppm: 0.0,
        }
    }

    /// Check the values are usable.
    pub fn validate(&self) -> Result<(), MetrologyError> {
        for (what, v) in [
            ("drift.offset_um", self.offset_um),
            ("drift.rotation_urad", self.rotation_urad),
            ("drift.scale_ppm", self.scale_ppm),
        ] {
            if !(v.is_finite() && (0.0..=1e5).contains(&v)) {
                return Err(invalid(what, v, "0..=1e5"));
            }
        }
        Ok(())
    }

    /// The movement of one exposure, drawn from `seed`, about the pixel `centre`.
    pub fn draw(&self, pixel_scale_mm: f64, centre: [f64; 2], seed: u64) -> Pose {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xD21F_7000_0000_0001);
        let mut g = |sd: f64| {
            Normal::new(0.0, sd.max(0.0))
                .map(|n| n.sample(&mut rng))
                .unwrap_or(0.0)
        };
        let offset_px = [
            g(self.offset_um) * 1e-3 / pixel_scale_mm,
            g(self.offset_um) * 1e-3 / pixel_scale_mm,
        ];
        let rotation = g(self.rotation_urad) * 1e-6;
        let scale = 1.0 + g(self.scale_ppm) * 1e-6;
        Pose {
            centre,
            offset_px,
            cos: scale * rotation.cos(),
            sin: scale * rotation.sin(),
        }
    }
}

/// One exposure's camera pose relative to the nominal one (a similarity in pixels).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    centre: [f64; 2],
    offset_px: [f64; 2],
    cos: f64,
    sin: f64,
}

impl Pose {
    /// Pixel position of focal-plane point `p_mm` through `optics` in this pose.
    pub fn project(&self, optics: &Projector, p_mm: [f64; 2]) -> [f64; 2] {
        let q = optics.focal_to_pixel(p_mm);
        let d = [q[0] - self.centre[0], q[1] - self.centre[1]];
        [
            self.centre[0] + self.cos * d[0] - self.sin * d[1] + self.offset_px[0],
            self.centre[1] + self.sin * d[0] + self.cos * d[1] + self.offset_px[1],
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_residual_has_its_rms_and_is_beyond_the_fitted_orders() {
        let nominal = CameraOptics::covering(50.0);
        let truth = TrueOptics {
            radial_k1_error: 0.0,
            radial_k2: 0.0,
            residual_um: 1.0,
        }
        .apply(&nominal, 3);
        let (a, b) = (nominal.projector(), truth.projector());
        let r = nominal.field_radius_mm();
        let (mut acc, mut n) = (0.0, 0.0);
        for i in 0..40 {
            for j in 0..40 {
                let p = [(i as f64 / 19.5 - 1.0) * r, (j as f64 / 19.5 - 1.0) * r];
                if p[0].hypot(p[1]) >= r {
                    continue;
                }
                let (qa, qb) = (a.focal_to_pixel(p), b.focal_to_pixel(p));
                let d = [(qb[0] - qa[0]) * 0.2e3, (qb[1] - qa[1]) * 0.2e3];
                acc += d[0] * d[0] + d[1] * d[1];
                n += 1.0;
            }
        }
        let rms = (acc / n).sqrt();
        assert!((rms - 1.0).abs() < 0.15, "residual RMS {rms} um");
        assert!(truth.distortion_terms.iter().all(|(t, _)| match t {
            VectorTerm::S { n, .. } => *n > 6,
            VectorTerm::T { n, .. } => *n > 4,
        }));
    }

    #[test]
    fn drift_is_a_small_similarity_and_bad_values_are_errors() {
        let optics = CameraOptics::covering(50.0);
        let pr = optics.projector();
        let pose = Drift::default().draw(0.2, optics.centre_px, 5);
        let p = [10.0, -20.0];
        let (q0, q1) = (pr.focal_to_pixel(p), pose.project(&pr, p));
        let moved_um = (q1[0] - q0[0]).hypot(q1[1] - q0[1]) * 200.0;
        assert!(moved_um > 0.0 && moved_um < 40.0, "{moved_um} um");
        assert_eq!(
            Drift::none().draw(0.2, optics.centre_px, 5).project(&pr, p),
            q0
        );
        assert!(
            Drift {
                offset_um: -1.0,
                ..Drift::default()
            }
            .validate()
            .is_err()
        );
        assert!(
            TrueOptics {
                radial_k2: 1.0,
                ..TrueOptics::default()
            }
            .validate()
            .is_err()
        );
    }
}
