//! Dead columns found in the image itself, so a spot that falls on one is fitted on its live
//! pixels instead of being pulled towards a column of zeros.
//!
//! A dead column (a broken transfer gate of a CCD column, or an sCMOS column amplifier) reads
//! the bias with no charge. A science pipeline takes its bad-pixel mask from dark and flat
//! frames; an FVC image has enough diffuse background (50 e-/px by default) to find a dead
//! column in every exposure: its median sits at the bias while every live column's median is
//! the background. Masked pixels become NaN, which every later stage already skips.

use crate::detector::Detector;
use crate::image::Image;

/// Rows sampled per column (every `k`-th row so that at most this many are read).
const SAMPLED_ROWS: usize = 512;

/// Columns whose median charge is below half the image's median background, provided that
/// background is at least `10` read-noise sigmas of a column median above the bias (else no
/// column can be called dead). Empty for a normal image.
pub fn dead_columns(image: &Image, detector: &Detector) -> Vec<usize> {
    let (w, h) = (image.width(), image.height());
    let step = h.div_ceil(SAMPLED_ROWS).max(1);
    let mut column = Vec::with_capacity(h / step + 1);
    let medians: Vec<f64> = (0..w)
        .map(|x| {
            column.clear();
            column.extend(
                (0..h)
                    .step_by(step)
                    .filter_map(|y| image.get(x, y))
                    .filter(|v| v.is_finite()),
            );
            median(&mut column)
        })
        .collect();
    let mut all: Vec<f32> = medians.iter().map(|m| *m as f32).collect();
    let level = median(&mut all) - detector.bias_adu;
    let rows = (h / step).max(1) as f64;
    let noise_adu = detector.read_noise_e / detector.gain_e_per_adu * 1.25 / rows.sqrt();
    if level.is_nan() || level <= 10.0 * noise_adu.max(0.1) {
        return Vec::new();
    }
    medians
        .iter()
        .enumerate()
        .filter(|(_, m)| **m - detector.bias_adu < 0.5 * level)
        .map(|(x, _)| x)
        .collect()
}

/// The image with these columns set to NaN.
pub fn mask_columns(image: &Image, columns: &[usize]) -> Image {
    let mut out = image.clone();
    let w = out.width();
    for (k, v) in out.data_mut().iter_mut().enumerate() {
        if columns.contains(&(k % w)) {
            *v = f32::NAN;
        }
    }
    out
}

fn median(v: &mut [f32]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f32::total_cmp);
    f64::from(*m)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_dead_column_is_found_and_a_normal_image_has_none() {
        let d = Detector::default();
        let mut img = Image::filled(64, 48, (d.bias_adu + 50.0) as f32).unwrap();
        assert!(dead_columns(&img, &d).is_empty());
        let spot = (d.bias_adu + 20_000.0) as f32;
        for y in 0..48 {
            img.data_mut()[y * 64 + 17] = d.bias_adu as f32;
        }
        for y in 10..13 {
            img.data_mut()[y * 64 + 30] = spot; // a bright spot is not a defect
        }
        assert_eq!(dead_columns(&img, &d), vec![17]);
        let m = mask_columns(&img, &[17]);
        assert!(m.get(17, 5).unwrap().is_nan() && m.get(16, 5).unwrap().is_finite());
        // no background: nothing can be called dead
        let dark = Image::filled(64, 48, d.bias_adu as f32).unwrap();
        assert!(dead_columns(&dark, &d).is_empty());
    }
}
