//! The true sensor: the model's noise chain (Poisson charge, full well, read noise, gain,
//! bias, ADC) with the defects of a real chip that the metrology is not told about: its own
//! hot-pixel map, cosmic-ray tracks and a dead column.
//!
//! Defects are drawn from the camera's seed (hot pixels and dead columns belong to the chip,
//! the same in every exposure) and cosmic rays from the exposure's. Each row of the noise pass
//! has its own ChaCha stream, so the image does not depend on the thread count.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Poisson, StandardNormal};
use rayon::prelude::*;
use tessera_metrology::MetrologyError;
use tessera_metrology::detector::Detector;

use super::invalid;

/// Defects of the true sensor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Defects {
    /// Fraction of hot pixels. ASSUMPTION: 1e-4, five times the model's 2e-5 (a grade-2
    /// scientific CCD allows ~0.01 % blemished pixels), at places of the chip's own.
    pub hot_pixel_fraction: f64,
    /// Largest dark current of a hot pixel, e-/s (each draws 0.1-1x). ASSUMPTION: 20,000,
    /// the model's.
    pub hot_pixel_rate_e_per_s: f64,
    /// Cosmic-ray events per cm^2 of sensor per second. ASSUMPTION: 0.05, the sea-level muon
    /// flux (~1 per cm^2 per minute, PDG "Cosmic rays", 2024) raised for a 2-3 km site. The
    /// module's camera is 2.7 mm across on the chip (33x demagnification), so a track lands on
    /// it in a few exposures out of a thousand; on a WST camera, ~15 per exposure.
    pub cosmic_rays_per_cm2_s: f64,
    /// Mean charge a track leaves per pixel it crosses, e-. ASSUMPTION: 2,000 (a minimum
    /// ionising particle leaves ~80 e-/um of silicon; a 6 um pixel crossed at 30-60 deg in a
    /// ~15 um thick epitaxial layer collects 1,000-3,000 e-).
    pub cosmic_ray_e_per_px: f64,
    /// Dead columns (no charge reaches the output: bias plus read noise). ASSUMPTION: 1, as
    /// on many science CCDs; placed in the middle 80 % of the chip so it crosses the field.
    pub dead_columns: usize,
}

impl Default for Defects {
    fn default() -> Self {
        Self {
            hot_pixel_fraction: 1e-4,
            hot_pixel_rate_e_per_s: 20_000.0,
            cosmic_rays_per_cm2_s: 0.05,
            cosmic_ray_e_per_px: 2_000.0,
            dead_columns: 1,
        }
    }
}

impl Defects {
    /// A perfect chip.
    pub fn none() -> Self {
        Self {
            hot_pixel_fraction: 0.0,
            cosmic_rays_per_cm2_s: 0.0,
            dead_columns: 0,
            ..Self::default()
        }
    }

    /// Check the values are usable.
    pub fn validate(&self) -> Result<(), MetrologyError> {
        if !(0.0..=0.01).contains(&self.hot_pixel_fraction) {
            return Err(invalid(
                "defects.hot_pixel_fraction",
                self.hot_pixel_fraction,
                "0..=0.01",
            ));
        }
        for (what, v) in [
            (
                "defects.hot_pixel_rate_e_per_s",
                self.hot_pixel_rate_e_per_s,
            ),
            ("defects.cosmic_ray_e_per_px", self.cosmic_ray_e_per_px),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(invalid(what, v, "must be >= 0"));
            }
        }
        if !(self.cosmic_rays_per_cm2_s.is_finite()
            && (0.0..1e5).contains(&self.cosmic_rays_per_cm2_s))
        {
            return Err(invalid(
                "defects.cosmic_rays_per_cm2_s",
                self.cosmic_rays_per_cm2_s,
                "0..1e5",
            ));
        }
        if self.dead_columns > 64 {
            return Err(invalid(
                "defects.dead_columns",
                self.dead_columns as f64,
                "0..=64",
            ));
        }
        Ok(())
    }
}

/// The chip: its defect map, drawn once.
#[derive(Debug, Clone, PartialEq)]
pub struct Chip {
    width: usize,
    height: usize,
    /// `(pixel index, dark e-/s)` of every hot pixel.
    hot: Vec<(usize, f64)>,
    /// Dead column indices.
    dead: Vec<usize>,
    defects: Defects,
}

impl Chip {
    /// The chip of a camera seeded `seed`.
    pub fn new(width: usize, height: usize, defects: Defects, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xC41B_D3FE_C7A1_0001);
        let n = width * height;
        let n_hot = (defects.hot_pixel_fraction * n as f64).round() as usize;
        let hot = (0..n_hot)
            .map(|_| {
                let k = rng.random_range(0..n);
                (
                    k,
                    defects.hot_pixel_rate_e_per_s * rng.random_range(0.1..1.0),
                )
            })
            .collect();
        let (lo, hi) = (width / 10, width - width / 10);
        let dead = (0..defects.dead_columns)
            .map(|_| rng.random_range(lo..hi.max(lo + 1)))
            .collect();
        Self {
            width,
            height,
            hot,
            dead,
            defects,
        }
    }

    /// Dead column indices.
    pub fn dead_columns(&self) -> &[usize] {
        &self.dead
    }

    /// Add the hot pixels' dark charge and the cosmic-ray tracks of one exposure of
    /// `exposure_s` (drawn from `seed`) to `expected` electrons.
    pub fn add_defect_charge(
        &self,
        expected: &mut [f32],
        detector: &Detector,
        exposure_s: f64,
        seed: u64,
    ) {
        for &(k, rate) in &self.hot {
            expected[k] += (rate * exposure_s) as f32;
        }
        let pitch_cm = detector.pixel_pitch_um * 1e-4;
        let area_cm2 = (self.width * self.height) as f64 * pitch_cm * pitch_cm;
        let mean = self.defects.cosmic_rays_per_cm2_s * area_cm2 * exposure_s;
        if mean <= 0.0 {
            return;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xC05A_1C00_0000_0001);
        let count = Poisson::new(mean).map_or(0.0, |p| p.sample(&mut rng)) as usize;
        let (w, h) = (self.width as f64, self.height as f64);
        for _ in 0..count {
            let (x, y) = (rng.random_range(0.0..w), rng.random_range(0.0..h));
            let angle = rng.random_range(0.0..std::f64::consts::TAU);
            // ASSUMPTION: 1-16 px tracks (incidence up to ~80 deg through ~15 um of silicon).
            let length = rng.random_range(1.0..16.0_f64);
            let per_px = self.defects.cosmic_ray_e_per_px * rng.random_range(0.5..1.5);
            let steps = (2.0 * length).ceil() as usize;
            for s in 0..steps {
                let d = s as f64 * 0.5;
                let (px, py) = ((x + d * angle.cos()).floor(), (y + d * angle.sin()).floor());
                if px >= 0.0 && py >= 0.0 && px < w && py < h {
                    expected[py as usize * self.width + px as usize] += (0.5 * per_px) as f32;
                }
            }
        }
    }

    /// Read the chip: Poisson charge of `expected` electrons, full well, dead columns, read
    /// noise, gain, bias, ADC, in place (electrons in, ADU out).
    pub fn read_out(&self, image: &mut [f32], detector: &Detector, seed: u64) {
        let full_well = detector.full_well_e;
        let rn = detector.read_noise_e;
        let inv_gain = 1.0 / detector.gain_e_per_adu;
        let (bias, adc_max) = (detector.bias_adu, detector.adc_max_adu);
        image
            .par_chunks_mut(self.width)
            .enumerate()
            .for_each(|(y, row)| {
                let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5E45_0000_0000_0001);
                rng.set_stream(y as u64 + 1);
                for (x, v) in row.iter_mut().enumerate() {
                    let lambda = f64::from(*v);
                    let mut charge = if lambda <= 0.0 {
                        0.0
                    } else {
                        Poisson::new(lambda).map_or(lambda, |d| d.sample(&mut rng))
                    };
                    if self.dead.contains(&x) {
                        charge = 0.0;
                    }
                    let noise: f64 = rng.sample(StandardNormal);
                    let adu = bias + (charge.min(full_well) + rn * noise) * inv_gain;
                    *v = adu.round().clamp(0.0, adc_max) as f32;
                }
            });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_chip_keeps_its_defects_and_reads_its_noise() {
        let det = Detector::default();
        let chip = Chip::new(200, 150, Defects::default(), 4);
        assert_eq!(chip, Chip::new(200, 150, Defects::default(), 4));
        assert_eq!(chip.hot.len(), 3);
        let dead = chip.dead_columns()[0];
        assert!((20..180).contains(&dead));
        let mut img = vec![100.0f32; 200 * 150];
        chip.read_out(&mut img, &det, 9);
        let col: Vec<f64> = (0..150).map(|y| f64::from(img[y * 200 + dead])).collect();
        let mean_dead = col.iter().sum::<f64>() / 150.0;
        assert!(
            (mean_dead - det.bias_adu).abs() < 2.0,
            "dead column {mean_dead}"
        );
        let live = (dead + 50) % 200;
        let mean_live = (0..150)
            .map(|y| f64::from(img[y * 200 + live]))
            .sum::<f64>()
            / 150.0;
        assert!(
            (mean_live - det.bias_adu - 100.0).abs() < 3.0,
            "live column {mean_live}"
        );
    }

    #[test]
    fn cosmic_rays_follow_the_rate() {
        let det = Detector::default();
        let defects = Defects {
            cosmic_rays_per_cm2_s: 1000.0,
            hot_pixel_fraction: 0.0,
            ..Defects::default()
        };
        // 500 x 500 px of 6 um: 0.09 cm^2 -> 90 tracks per second
        let chip = Chip::new(500, 500, defects, 1);
        let mut img = vec![0.0f32; 500 * 500];
        chip.add_defect_charge(&mut img, &det, 1.0, 3);
        let lit = img.iter().filter(|v| **v > 0.0).count();
        assert!((300..3000).contains(&lit), "{lit} pixels hit");
        assert!(
            Defects {
                dead_columns: 100,
                ..Defects::default()
            }
            .validate()
            .is_err()
        );
    }
}
