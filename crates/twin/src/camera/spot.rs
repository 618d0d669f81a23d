//! The true image of one back-lit fibre: not the Gaussian the metrology fits.
//!
//! What the FVC records of a fibre is the fibre's lit core (107 um at DESI, 0.5 px at the
//! default 0.2 mm/px) blurred by the camera's defocus for that fibre's tip (each tip sits at its
//! own height on the focal surface, so each has its own blur circle), then by the lens's
//! aberrations and the sensor's charge diffusion; light scattered by the ferrule and the lens
//! adds a faint, wide halo whose centre follows the fibre's tilt rather than its core. So:
//!
//! ```text
//! spot = (1 - f) * (uniform disk of radius R) (x) Gaussian(s)  +  f * Moffat(fwhm_w, beta) at offset o
//! ```
//!
//! with `R`, `f` and `o` drawn for each fibre (seeded, the same in every exposure: they belong
//! to the fibre). The disk (x) Gaussian is integrated over pixels exactly for the Gaussian and
//! by a 32-point equal-area (sunflower) quadrature of the disk, whose spacing (~0.3 R) is far
//! below `s`, so the quadrature error is below 1e-6 of the flux; the halo is sampled at pixel
//! centres (it varies over ~10 px) on a stamp enclosing 95 % of its flux.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use tessera_metrology::MetrologyError;

use super::invalid;

/// Rings of the disk quadrature (equal-area annuli, each at its mid-area radius).
const DISK_RINGS: usize = 4;
/// Points per ring, evenly spaced (alternate rings staggered by half a step).
const DISK_SPOKES: usize = 8;
/// Fraction of the halo flux its stamp encloses.
const HALO_ENCLOSED: f64 = 0.95;

/// Distribution of the fibre images (module docs for the model).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpotConfig {
    /// Mean radius `R` of the disk (fibre core plus defocus blur circle), px. ASSUMPTION: 1.0
    /// px, a tip ~1 depth of focus off the camera's best focus; the core alone is 0.27 px.
    pub disk_radius_px: f64,
    /// Fibre-to-fibre RMS of `R`, px (tip height spread). ASSUMPTION: 0.3 px. Draws below the
    /// core's 0.27 px are raised to it.
    pub disk_radius_spread_px: f64,
    /// Gaussian blur `s` (aberrations, charge diffusion), px. Default: the value that gives the
    /// mean spot the second moment of the metrology's nominal 3 px FWHM Gaussian
    /// (`s^2 = sigma_model^2 - R^2 / 4`), set by [`SpotConfig::matching`].
    pub blur_sigma_px: f64,
    /// Mean fraction of the flux in the halo. ASSUMPTION: 3 % (faint wings of a good lens).
    pub halo_fraction: f64,
    /// Relative fibre-to-fibre spread of the halo fraction (log-normal width). ASSUMPTION: 0.5.
    pub halo_fraction_spread: f64,
    /// Halo FWHM, px. ASSUMPTION: 12 px, four times the core.
    pub halo_fwhm_px: f64,
    /// Moffat `beta` of the halo. ASSUMPTION: 2.5 (the heavy wings of scattered light).
    pub halo_beta: f64,
    /// RMS per axis of the halo centre's offset from the core, px (fibre tilt). ASSUMPTION:
    /// 0.5 px: a fibre tilted by ~1 deg, a DESI-like ferrule tolerance.
    pub halo_offset_px: f64,
}

impl SpotConfig {
    /// The default spot, its blur matched to a nominal Gaussian core of `fwhm_px`.
    pub fn matching(fwhm_px: f64) -> Self {
        let sigma = fwhm_px / tessera_metrology::psf::FWHM_PER_SIGMA;
        let disk_radius_px = 1.0;
        Self {
            disk_radius_px,
            disk_radius_spread_px: 0.3,
            blur_sigma_px: (sigma * sigma - disk_radius_px * disk_radius_px / 4.0)
                .max(0.25)
                .sqrt(),
            halo_fraction: 0.03,
            halo_fraction_spread: 0.5,
            halo_fwhm_px: 4.0 * fwhm_px,
            halo_beta: 2.5,
            halo_offset_px: 0.5,
        }
    }

    /// The metrology's own spot: a pure Gaussian of `fwhm_px`, the same for every fibre.
    pub fn gaussian(fwhm_px: f64) -> Self {
        Self {
            disk_radius_px: 0.0,
            disk_radius_spread_px: 0.0,
            blur_sigma_px: fwhm_px / tessera_metrology::psf::FWHM_PER_SIGMA,
            halo_fraction: 0.0,
            halo_fraction_spread: 0.0,
            halo_fwhm_px: 4.0 * fwhm_px,
            halo_beta: 2.5,
            halo_offset_px: 0.0,
        }
    }

    /// Check the values are usable.
    pub fn validate(&self) -> Result<(), MetrologyError> {
        let range = |what, v: f64, lo: f64, hi: f64, why| {
            if v.is_finite() && (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(invalid(what, v, why))
            }
        };
        range(
            "spot.disk_radius_px",
            self.disk_radius_px,
            0.0,
            20.0,
            "0..=20 px",
        )?;
        range(
            "spot.disk_radius_spread_px",
            self.disk_radius_spread_px,
            0.0,
            10.0,
            "0..=10 px",
        )?;
        range(
            "spot.blur_sigma_px",
            self.blur_sigma_px,
            0.2,
            20.0,
            "0.2..=20 px",
        )?;
        range(
            "spot.halo_fraction",
            self.halo_fraction,
            0.0,
            0.5,
            "0..=0.5",
        )?;
        range(
            "spot.halo_fraction_spread",
            self.halo_fraction_spread,
            0.0,
            2.0,
            "0..=2",
        )?;
        range(
            "spot.halo_fwhm_px",
            self.halo_fwhm_px,
            0.5,
            100.0,
            "0.5..=100 px",
        )?;
        range("spot.halo_beta", self.halo_beta, 1.5, 50.0, "1.5..=50")?;
        range(
            "spot.halo_offset_px",
            self.halo_offset_px,
            0.0,
            10.0,
            "0..=10 px",
        )
    }

    /// The spot of fibre (or fiducial) number `index` of a camera seeded `seed`.
    pub fn draw(&self, seed: u64, index: u64) -> FibreSpot {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let gauss = |rng: &mut ChaCha8Rng, sd: f64| {
            Normal::new(0.0, sd.max(0.0))
                .map(|n| n.sample(rng))
                .unwrap_or(0.0)
        };
        let r = self.disk_radius_px + gauss(&mut rng, self.disk_radius_spread_px);
        // The fibre core: 107 um at 0.2 mm/px (DESI's fibre, desimodel `fibers.diameter_um`).
        let disk_radius_px = if self.disk_radius_px > 0.0 {
            r.max(0.27)
        } else {
            0.0
        };
        let w = self.halo_fraction_spread;
        let halo_fraction =
            (self.halo_fraction * (gauss(&mut rng, w) - 0.5 * w * w).exp()).min(0.5);
        let halo_offset_px = [
            gauss(&mut rng, self.halo_offset_px),
            gauss(&mut rng, self.halo_offset_px),
        ];
        FibreSpot {
            disk_radius_px,
            blur_sigma_px: self.blur_sigma_px,
            halo_fraction,
            halo_fwhm_px: self.halo_fwhm_px,
            halo_beta: self.halo_beta,
            halo_offset_px,
            rotation: rng.random_range(0.0..std::f64::consts::TAU),
        }
    }
}

/// One fibre's image profile.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FibreSpot {
    /// Disk radius, px.
    pub disk_radius_px: f64,
    /// Gaussian blur, px.
    pub blur_sigma_px: f64,
    /// Fraction of the flux in the halo.
    pub halo_fraction: f64,
    /// Halo FWHM, px.
    pub halo_fwhm_px: f64,
    /// Halo Moffat beta.
    pub halo_beta: f64,
    /// Halo centre relative to the core, px.
    pub halo_offset_px: [f64; 2],
    /// Rotation of the disk quadrature, rad (no fixed pattern between fibres).
    rotation: f64,
}

impl FibreSpot {
    /// Moffat `alpha`, px.
    fn halo_alpha_px(&self) -> f64 {
        self.halo_fwhm_px / (2.0 * (2f64.powf(1.0 / self.halo_beta) - 1.0).sqrt())
    }

    /// Add `electrons` of this spot centred at `centre` (px) to `image` (row-major,
    /// `width` x `height`, expected electrons).
    pub fn add_to(&self, image: &mut [f32], width: usize, centre: [f64; 2], electrons: f64) {
        let height = image.len() / width.max(1);
        let core = electrons * (1.0 - self.halo_fraction);
        self.add_core(image, width, height, centre, core);
        if self.halo_fraction > 0.0 {
            let c = [
                centre[0] + self.halo_offset_px[0],
                centre[1] + self.halo_offset_px[1],
            ];
            self.add_halo(image, width, height, c, electrons * self.halo_fraction);
        }
    }

    fn add_core(&self, image: &mut [f32], w: usize, h: usize, centre: [f64; 2], flux: f64) {
        let s = self.blur_sigma_px;
        let reach = self.disk_radius_px + 5.0 * s;
        let Some((x0, y0, x1, y1)) = window(centre, reach, w, h) else {
            return;
        };
        let (nx, ny) = (x1 - x0 + 1, y1 - y0 + 1);
        let mut stamp = vec![0.0f64; nx * ny];
        let mut ex = vec![0.0; nx];
        let mut ey = vec![0.0; ny];
        let (rings, per_ring) = if self.disk_radius_px > 0.0 {
            (DISK_RINGS, DISK_SPOKES)
        } else {
            (1, 1)
        };
        let weight = flux / (rings * per_ring) as f64;
        for i in 0..rings * per_ring {
            let (ring, spoke) = (i / per_ring, i % per_ring);
            let r = self.disk_radius_px * ((ring as f64 + 0.5) / rings as f64).sqrt();
            let a = self.rotation
                + std::f64::consts::TAU * (spoke as f64 + 0.5 * (ring % 2) as f64)
                    / per_ring as f64;
            let p = [centre[0] + r * a.cos(), centre[1] + r * a.sin()];
            pixel_fractions(p[0] - x0 as f64, s, &mut ex);
            pixel_fractions(p[1] - y0 as f64, s, &mut ey);
            for (j, fy) in ey.iter().enumerate() {
                for (v, fx) in stamp[j * nx..(j + 1) * nx].iter_mut().zip(&ex) {
                    *v += weight * fx * fy;
                }
            }
        }
        for j in 0..ny {
            let row = &mut image[(y0 + j) * w + x0..(y0 + j) * w + x0 + nx];
            for (v, s) in row.iter_mut().zip(&stamp[j * nx..(j + 1) * nx]) {
                *v += *s as f32;
            }
        }
    }

    fn add_halo(&self, image: &mut [f32], w: usize, h: usize, centre: [f64; 2], flux: f64) {
        let a = self.halo_alpha_px();
        let beta = self.halo_beta;
        // enclosed(R) = 1 - (1 + R^2 / a^2)^(1 - beta)
        let reach = a * ((1.0 - HALO_ENCLOSED).powf(1.0 / (1.0 - beta)) - 1.0).sqrt();
        let Some((x0, y0, x1, y1)) = window(centre, reach.min(60.0), w, h) else {
            return;
        };
        let norm = (beta - 1.0) / (std::f64::consts::PI * a * a);
        for y in y0..=y1 {
            let dy = y as f64 - centre[1];
            for x in x0..=x1 {
                let dx = x as f64 - centre[0];
                let r2 = dx * dx + dy * dy;
                let density = norm * (1.0 + r2 / (a * a)).powf(-beta);
                image[y * w + x] += (flux * density) as f32;
            }
        }
    }
}

/// Pixel window `[x0, x1] x [y0, y1]` within `reach` of `centre`, clipped to the sensor.
fn window(
    centre: [f64; 2],
    reach: f64,
    w: usize,
    h: usize,
) -> Option<(usize, usize, usize, usize)> {
    let x0 = (centre[0] - reach).floor().max(0.0);
    let y0 = (centre[1] - reach).floor().max(0.0);
    let x1 = (centre[0] + reach).ceil().min(w as f64 - 1.0);
    let y1 = (centre[1] + reach).ceil().min(h as f64 - 1.0);
    (x1 >= x0 && y1 >= y0).then_some((x0 as usize, y0 as usize, x1 as usize, y1 as usize))
}

/// Fraction of a 1-D Gaussian (centre `c` in window pixels, `sigma`) in each pixel
/// `[i - 0.5, i + 0.5]` of the window.
fn pixel_fractions(c: f64, sigma: f64, out: &mut [f64]) {
    let cdf = |t: f64| 0.5 * libm::erfc(-t * std::f64::consts::FRAC_1_SQRT_2);
    let mut lo = cdf((-0.5 - c) / sigma);
    for (i, o) in out.iter_mut().enumerate() {
        let hi = cdf((i as f64 + 0.5 - c) / sigma);
        *o = hi - lo;
        lo = hi;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn render(spot: &FibreSpot, centre: [f64; 2], n: usize) -> Vec<f32> {
        let mut img = vec![0.0f32; n * n];
        spot.add_to(&mut img, n, centre, 1.0);
        img
    }

    fn moments(img: &[f32], n: usize) -> (f64, [f64; 2], f64) {
        let total: f64 = img.iter().map(|&v| f64::from(v)).sum();
        let (mut mx, mut my) = (0.0, 0.0);
        for (k, &v) in img.iter().enumerate() {
            mx += (k % n) as f64 * f64::from(v);
            my += (k / n) as f64 * f64::from(v);
        }
        let c = [mx / total, my / total];
        let var: f64 = img
            .iter()
            .enumerate()
            .map(|(k, &v)| ((k % n) as f64 - c[0]).powi(2) * f64::from(v))
            .sum::<f64>()
            / total;
        (total, c, var)
    }

    #[test]
    fn the_core_holds_its_flux_and_the_second_moment_of_the_nominal_gaussian() {
        let cfg = SpotConfig {
            halo_fraction: 0.0,
            disk_radius_spread_px: 0.0,
            ..SpotConfig::matching(3.0)
        };
        let spot = cfg.draw(1, 0);
        let n = 41;
        let (total, c, var) = moments(&render(&spot, [20.3, 19.8], n), n);
        assert!((total - 1.0).abs() < 1e-5, "flux {total}");
        assert!(
            (c[0] - 20.3).abs() < 1e-4 && (c[1] - 19.8).abs() < 1e-4,
            "{c:?}"
        );
        // pixel integration adds 1/12 px^2 to the continuous variance
        let sigma = 3.0 / tessera_metrology::psf::FWHM_PER_SIGMA;
        assert!(
            (var - sigma * sigma - 1.0 / 12.0).abs() < 0.01,
            "variance {var}"
        );
    }

    #[test]
    fn the_halo_holds_its_share_and_is_displaced() {
        let cfg = SpotConfig {
            halo_fraction: 0.1,
            halo_fraction_spread: 0.0,
            halo_offset_px: 1.0,
            ..SpotConfig::matching(3.0)
        };
        let spot = cfg.draw(7, 3);
        assert!((spot.halo_fraction - 0.1).abs() < 1e-12);
        let n = 161;
        let (total, c, _) = moments(&render(&spot, [80.0, 80.0], n), n);
        assert!(
            (total - (0.9 + 0.1 * HALO_ENCLOSED)).abs() < 2e-3,
            "flux {total}"
        );
        // the first moment moves by the halo's share of its offset (truncated symmetric stamp)
        let shift = c[0] - 80.0;
        let expected = 0.1 * HALO_ENCLOSED * spot.halo_offset_px[0] / total;
        assert!((shift - expected).abs() < 0.01, "{shift} vs {expected}");
    }

    #[test]
    fn fibres_differ_but_each_fibre_stays_itself() {
        let cfg = SpotConfig::matching(3.0);
        assert_eq!(cfg.draw(5, 10), cfg.draw(5, 10));
        assert_ne!(cfg.draw(5, 10), cfg.draw(5, 11));
        let radii: Vec<f64> = (0..200).map(|i| cfg.draw(5, i).disk_radius_px).collect();
        let mean = radii.iter().sum::<f64>() / 200.0;
        assert!((mean - 1.0).abs() < 0.08, "{mean}");
        assert!(radii.iter().all(|r| *r >= 0.27));
        let bad = SpotConfig {
            halo_fraction: 0.9,
            ..cfg
        };
        assert!(bad.validate().is_err());
    }

    #[test]
    fn the_gaussian_spot_is_the_metrologys() {
        let spot = SpotConfig::gaussian(3.0).draw(1, 1);
        let n = 31;
        let img = render(&spot, [15.2, 14.7], n);
        let psf = tessera_metrology::psf::Psf::default();
        let peak = img.iter().copied().fold(0.0f32, f32::max);
        let sigma = psf.sigma_px();
        // peak pixel of a pixel-integrated Gaussian near a pixel centre
        let f = |c: f64| {
            let cdf = |t: f64| 0.5 * libm::erfc(-t / std::f64::consts::SQRT_2);
            cdf((0.5 - c) / sigma) - cdf((-0.5 - c) / sigma)
        };
        let expected_peak = f(0.2) * f(-0.3);
        assert!(
            (f64::from(peak) - expected_peak).abs() < 1e-6,
            "{peak} {expected_peak}"
        );
    }
}
