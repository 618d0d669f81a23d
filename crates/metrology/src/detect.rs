//! Spot detection: local maxima above `background + k sigma`, sharp artefacts (hot pixels,
//! cosmic rays) flagged by their profile, duplicate maxima on saturated plateaus merged.
//!
//! A local maximum is a pixel greater than its four raster-earlier neighbours and not less
//! than its four later ones, so a flat top yields one peak. Two spots are separated as long as
//! each keeps its own maximum, which holds for a 3 px FWHM spot down to ~1.5 FWHM separation;
//! close pairs are flagged and fitted jointly afterwards (see [`crate::centroid`]).

use rayon::prelude::*;

use crate::background::BackgroundMap;
use crate::error::{Result, check};
use crate::image::Image;

/// Quality flags of a spot (bit set).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub struct SpotFlags(pub u16);

impl SpotFlags {
    /// Stamp clipped by the image border.
    pub const EDGE: SpotFlags = SpotFlags(1);
    /// Saturated pixels in the stamp (excluded from the fit).
    pub const SATURATED: SpotFlags = SpotFlags(1 << 1);
    /// Fitted jointly with a neighbouring spot.
    pub const BLENDED: SpotFlags = SpotFlags(1 << 2);
    /// Too sharp for the PSF: a hot pixel or a cosmic-ray track. Not fitted.
    pub const SHARP: SpotFlags = SpotFlags(1 << 3);
    /// The fit did not converge or left its stamp.
    pub const FIT_FAILED: SpotFlags = SpotFlags(1 << 4);
    /// Fitted width far from the PSF's (extended artefact or merged pair).
    pub const BAD_SHAPE: SpotFlags = SpotFlags(1 << 5);
    /// Signal-to-noise ratio below the configured minimum.
    pub const FAINT: SpotFlags = SpotFlags(1 << 6);
    /// Artefact pixels (hot pixel, cosmic ray) inside the stamp were excluded from the fit.
    pub const MASKED: SpotFlags = SpotFlags(1 << 7);

    /// Flags that make a spot unusable as a position measurement.
    pub const UNUSABLE: SpotFlags =
        SpotFlags(Self::SHARP.0 | Self::FIT_FAILED.0 | Self::BAD_SHAPE.0 | Self::FAINT.0);

    /// True if any bit of `other` is set.
    pub fn intersects(self, other: SpotFlags) -> bool {
        self.0 & other.0 != 0
    }

    /// Set the bits of `other`.
    pub fn insert(&mut self, other: SpotFlags) {
        self.0 |= other.0;
    }

    /// True if no flag of [`UNUSABLE`](Self::UNUSABLE) is set.
    pub fn usable(self) -> bool {
        !self.intersects(Self::UNUSABLE)
    }

    /// Comma-separated names, e.g. `edge,blended` (empty if none).
    pub fn names(self) -> String {
        const NAMES: [(SpotFlags, &str); 8] = [
            (SpotFlags::EDGE, "edge"),
            (SpotFlags::SATURATED, "saturated"),
            (SpotFlags::BLENDED, "blended"),
            (SpotFlags::SHARP, "sharp"),
            (SpotFlags::FIT_FAILED, "fit_failed"),
            (SpotFlags::BAD_SHAPE, "bad_shape"),
            (SpotFlags::FAINT, "faint"),
            (SpotFlags::MASKED, "masked"),
        ];
        NAMES
            .iter()
            .filter(|(f, _)| self.intersects(*f))
            .map(|(_, n)| *n)
            .collect::<Vec<_>>()
            .join(",")
    }
}

/// Detection parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectConfig {
    /// Threshold above the local background, in background sigma. 5 sigma gives ~10 noise
    /// peaks on a 38 Mpx image (Gaussian tail 2.9e-7), all rejected later as faint.
    pub threshold_sigma: f64,
    /// Peaks closer than this (px) are one spot (the brighter is kept).
    pub min_separation_px: f64,
    /// Minimum ratio of the mean of the two horizontal (and of the two vertical) neighbours
    /// to the peak, above background. A 3 px FWHM spot gives ~0.7; a hot pixel ~0; a
    /// cosmic-ray track ~0 across the track.
    pub min_sharpness: f64,
    /// Refuse images with more peaks than this (a light leak or a wrong exposure).
    pub max_peaks: usize,
    /// A peak less than this fraction as high (above background) as a peak within
    /// `satellite_radius_px` is a bump on that spot's wing (a scattered-light halo, photon
    /// noise on a bright spot), not a spot, and is dropped; 0 keeps every peak. The idea of
    /// SExtractor's deblending contrast (Bertin & Arnouts 1996, A&AS 117, 393: a branch must
    /// hold `DEBLEND_MINCONT` = 0.5 % of the flux); 2 % of the peak height keeps a fibre next
    /// to a fiducial (25 %) and a fibre of a tenth of its neighbour's throughput.
    pub min_contrast: f64,
    /// Radius of the contrast rule, px: the centroid's joint-fit radius plus a margin.
    pub satellite_radius_px: f64,
}

impl Default for DetectConfig {
    fn default() -> Self {
        DetectConfig {
            threshold_sigma: 5.0,
            min_separation_px: 1.5,
            min_sharpness: 0.3,
            max_peaks: 2_000_000,
            min_contrast: 0.02,
            satellite_radius_px: 12.0,
        }
    }
}

impl DetectConfig {
    /// Check the values are usable.
    pub fn validate(&self) -> Result<()> {
        check(
            self.threshold_sigma.is_finite() && self.threshold_sigma >= 2.0,
            "detect.threshold_sigma",
            self.threshold_sigma,
            "must be >= 2",
        )?;
        check(
            (0.0..10.0).contains(&self.min_separation_px),
            "detect.min_separation_px",
            self.min_separation_px,
            "0..10 px",
        )?;
        check(
            (0.0..1.0).contains(&self.min_sharpness),
            "detect.min_sharpness",
            self.min_sharpness,
            "0..1",
        )?;
        check(
            (0.0..1.0).contains(&self.min_contrast),
            "detect.min_contrast",
            self.min_contrast,
            "0..1",
        )?;
        check(
            self.satellite_radius_px.is_finite()
                && (0.0..=100.0).contains(&self.satellite_radius_px),
            "detect.satellite_radius_px",
            self.satellite_radius_px,
            "0..=100 px",
        )
    }
}

/// A detected local maximum.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Peak {
    /// Column of the maximum.
    pub x: usize,
    /// Row of the maximum.
    pub y: usize,
    /// Pixel value, ADU.
    pub value: f32,
    /// Local background, ADU.
    pub background: f32,
    /// Flags set at detection ([`SpotFlags::SHARP`]).
    pub flags: SpotFlags,
}

/// Find the peaks of an image. `saturation_adu`: pixels at or above it count as saturated:
/// they are not tested for sharpness (a flat saturated top is not sharp) and each connected
/// saturated region gives one peak.
pub fn find_peaks(
    image: &Image,
    background: &BackgroundMap,
    config: &DetectConfig,
    saturation_adu: f64,
) -> Result<Vec<Peak>> {
    config.validate()?;
    let (w, h) = (image.width(), image.height());
    let k = config.threshold_sigma as f32;
    let mut peaks: Vec<Peak> = (0..h)
        .into_par_iter()
        .flat_map_iter(|y| {
            let mut found = Vec::new();
            let row = image.row(y);
            let up = (y > 0).then(|| image.row(y - 1));
            let down = (y + 1 < h).then(|| image.row(y + 1));
            let cell = background.cell_px();
            let mut x = 0;
            while x < w {
                let (level, sigma) = background.cell_at(x, y);
                let thr = level + k * sigma;
                let end = ((x / cell + 1) * cell).min(w);
                for xi in x..end {
                    let v = row[xi];
                    if v.partial_cmp(&thr) != Some(std::cmp::Ordering::Greater) {
                        continue;
                    }
                    if is_local_max(row, up, down, xi, v) {
                        found.push(Peak {
                            x: xi,
                            y,
                            value: v,
                            background: level,
                            flags: SpotFlags::default(),
                        });
                    }
                }
                x = end;
            }
            found
        })
        .collect();
    if peaks.len() > config.max_peaks {
        return Err(crate::error::MetrologyError::InvalidInput(format!(
            "{} peaks above {} sigma (limit {}): the image looks over-exposed or flooded with light",
            peaks.len(),
            config.threshold_sigma,
            config.max_peaks
        )));
    }
    for p in &mut peaks {
        if f64::from(p.value) < saturation_adu && sharpness(image, p) < config.min_sharpness {
            p.flags.insert(SpotFlags::SHARP);
        }
    }
    let uncovered = uncover_spots(image, &peaks, background, k);
    peaks.extend(uncovered);
    let peaks = merge_saturated(image, peaks, saturation_adu as f32);
    let peaks = merge_close(peaks, config.min_separation_px, w, h);
    Ok(drop_satellites(
        peaks,
        config.satellite_radius_px,
        config.min_contrast,
    ))
}

/// Drop PSF-like peaks far fainter than a PSF-like peak near them ([`DetectConfig::min_contrast`]).
fn drop_satellites(peaks: Vec<Peak>, radius: f64, contrast: f64) -> Vec<Peak> {
    if contrast <= 0.0 || radius <= 0.0 || peaks.len() < 2 {
        return peaks;
    }
    let height = |p: &Peak| f64::from(p.value) - f64::from(p.background);
    let spots: Vec<&Peak> = peaks
        .iter()
        .filter(|p| !p.flags.intersects(SpotFlags::SHARP))
        .collect();
    let cell = radius.ceil().max(1.0) as i64;
    let key = |p: &Peak| (p.x as i64 / cell, p.y as i64 / cell);
    let mut grid: std::collections::HashMap<(i64, i64), Vec<&Peak>> =
        std::collections::HashMap::new();
    for p in &spots {
        grid.entry(key(p)).or_default().push(p);
    }
    let r2 = radius * radius;
    let satellite = |p: &Peak| -> bool {
        if p.flags.intersects(SpotFlags::SHARP) {
            return false;
        }
        let (cx, cy) = key(p);
        let h = height(p);
        (cy - 1..=cy + 1)
            .flat_map(|y| (cx - 1..=cx + 1).map(move |x| (x, y)))
            .filter_map(|k| grid.get(&k))
            .flatten()
            .any(|q| {
                let (dx, dy) = (q.x as f64 - p.x as f64, q.y as f64 - p.y as f64);
                dx * dx + dy * dy <= r2 && contrast * height(q) > h
            })
    };
    let drop: Vec<bool> = peaks.iter().map(satellite).collect();
    peaks
        .into_iter()
        .zip(drop)
        .filter(|(_, d)| !d)
        .map(|(p, _)| p)
        .collect()
}

/// A hot pixel or cosmic ray on a spot hides the spot's own maximum. For every sharp peak,
/// the brightest of its 8 neighbours becomes a peak if it is above threshold and a local
/// maximum once the sharp pixel is ignored; the fit then masks the sharp pixel.
fn uncover_spots(image: &Image, peaks: &[Peak], background: &BackgroundMap, k: f32) -> Vec<Peak> {
    let mut out = Vec::new();
    for p in peaks
        .iter()
        .filter(|p| p.flags.intersects(SpotFlags::SHARP))
    {
        let mut best: Option<(usize, usize, f32)> = None;
        for (dx, dy) in [
            (-1, -1),
            (0, -1),
            (1, -1),
            (-1, 0),
            (1, 0),
            (-1, 1),
            (0, 1),
            (1, 1),
        ] {
            let (Some(x), Some(y)) = (p.x.checked_add_signed(dx), p.y.checked_add_signed(dy))
            else {
                continue;
            };
            if let Some(v) = image.get(x, y).filter(|v| v.is_finite())
                && best.is_none_or(|b| v > b.2)
            {
                best = Some((x, y, v));
            }
        }
        let Some((x, y, v)) = best else { continue };
        let (level, sigma) = background.cell_at(x, y);
        if v <= level + k * sigma {
            continue;
        }
        let mut is_max = true;
        for dy in -1..=1isize {
            for dx in -1..=1isize {
                let (Some(nx), Some(ny)) = (x.checked_add_signed(dx), y.checked_add_signed(dy))
                else {
                    continue;
                };
                if (nx, ny) == (p.x, p.y) || (dx, dy) == (0, 0) {
                    continue;
                }
                if image.get(nx, ny).is_some_and(|n| n > v) {
                    is_max = false;
                }
            }
        }
        // the neighbour must itself look like part of a spot, not the tail of a track
        let probe = Peak {
            x,
            y,
            value: v,
            background: level,
            flags: SpotFlags::default(),
        };
        if is_max && sharpness_excluding(image, &probe, (p.x, p.y)) >= 0.3 {
            out.push(probe);
        }
    }
    out
}

/// [`sharpness`] with one pixel (the artefact) left out.
fn sharpness_excluding(image: &Image, p: &Peak, skip: (usize, usize)) -> f64 {
    let b = f64::from(p.background);
    let peak = f64::from(p.value) - b;
    if peak <= 0.0 {
        return 0.0;
    }
    let at = |dx: isize, dy: isize| -> Option<f64> {
        let x = p.x.checked_add_signed(dx)?;
        let y = p.y.checked_add_signed(dy)?;
        if (x, y) == skip {
            return None;
        }
        image.get(x, y).map(f64::from).filter(|v| v.is_finite())
    };
    let pair = |a: Option<f64>, c: Option<f64>| -> Option<f64> {
        match (a, c) {
            (Some(a), Some(c)) => Some(0.5 * (a + c) - b),
            (Some(a), None) | (None, Some(a)) => Some(a - b),
            (None, None) => None,
        }
    };
    let h = pair(at(-1, 0), at(1, 0));
    let v = pair(at(0, -1), at(0, 1));
    match (h, v) {
        (Some(h), Some(v)) => h.min(v) / peak,
        (Some(x), None) | (None, Some(x)) => x / peak,
        (None, None) => 0.0,
    }
}

/// A saturated core is a plateau with noise on it, hence many local maxima: keep one peak per
/// connected saturated region, placed at the region's centre.
fn merge_saturated(image: &Image, peaks: Vec<Peak>, limit: f32) -> Vec<Peak> {
    const MAX_REGION: usize = 40_000;
    let (w, h) = (image.width(), image.height());
    let mut seen: std::collections::HashSet<usize> = std::collections::HashSet::new();
    let mut out = Vec::with_capacity(peaks.len());
    for mut p in peaks {
        if p.value < limit {
            out.push(p);
            continue;
        }
        let start = p.y * w + p.x;
        if seen.contains(&start) {
            continue; // another peak of an already merged region
        }
        let mut stack = vec![start];
        seen.insert(start);
        let (mut n, mut sx, mut sy) = (0usize, 0usize, 0usize);
        while let Some(k) = stack.pop() {
            let (x, y) = (k % w, k / w);
            n += 1;
            sx += x;
            sy += y;
            if n >= MAX_REGION {
                break;
            }
            let nbrs = [
                (x > 0).then(|| k - 1),
                (x + 1 < w).then(|| k + 1),
                (y > 0).then(|| k - w),
                (y + 1 < h).then(|| k + w),
            ];
            for q in nbrs.into_iter().flatten() {
                if image.data()[q] >= limit && seen.insert(q) {
                    stack.push(q);
                }
            }
        }
        p.x = (sx as f64 / n as f64).round() as usize;
        p.y = (sy as f64 / n as f64).round() as usize;
        out.push(p);
    }
    out
}

fn is_local_max(row: &[f32], up: Option<&[f32]>, down: Option<&[f32]>, x: usize, v: f32) -> bool {
    // strictly greater than the raster-earlier neighbours, >= the later ones; NaN ignored
    let gt = |n: f32| n < v || n.is_nan();
    let ge = |n: f32| n <= v || n.is_nan();
    let left = x.checked_sub(1);
    let right = (x + 1 < row.len()).then_some(x + 1);
    if let Some(l) = left
        && !gt(row[l])
    {
        return false;
    }
    if let Some(r) = right
        && !ge(row[r])
    {
        return false;
    }
    if let Some(u) = up {
        for n in [left, Some(x), right].into_iter().flatten() {
            if !gt(u[n]) {
                return false;
            }
        }
    }
    if let Some(d) = down {
        for n in [left, Some(x), right].into_iter().flatten() {
            if !ge(d[n]) {
                return false;
            }
        }
    }
    true
}

/// `min(mean(left, right), mean(up, down)) / peak`, all above background.
fn sharpness(image: &Image, p: &Peak) -> f64 {
    let b = f64::from(p.background);
    let peak = f64::from(p.value) - b;
    if peak <= 0.0 {
        return 0.0;
    }
    let at = |dx: isize, dy: isize| -> Option<f64> {
        let x = p.x.checked_add_signed(dx)?;
        let y = p.y.checked_add_signed(dy)?;
        image.get(x, y).map(f64::from).filter(|v| v.is_finite())
    };
    let pair = |a: Option<f64>, c: Option<f64>| -> f64 {
        match (a, c) {
            (Some(a), Some(c)) => 0.5 * (a + c) - b,
            (Some(a), None) | (None, Some(a)) => a - b,
            (None, None) => peak,
        }
    };
    let horizontal = pair(at(-1, 0), at(1, 0));
    let vertical = pair(at(0, -1), at(0, 1));
    horizontal.min(vertical) / peak
}

/// Keep the brightest of peaks closer than `min_sep`, preferring non-sharp ones (grid-hashed).
fn merge_close(mut peaks: Vec<Peak>, min_sep: f64, w: usize, h: usize) -> Vec<Peak> {
    if min_sep <= 0.0 || peaks.len() < 2 {
        return peaks;
    }
    // PSF-like peaks first, so an artefact never suppresses the spot it sits on
    peaks.sort_by(|a, b| {
        let sharp = |p: &Peak| p.flags.intersects(SpotFlags::SHARP);
        sharp(a)
            .cmp(&sharp(b))
            .then(b.value.total_cmp(&a.value))
            .then((a.y, a.x).cmp(&(b.y, b.x)))
    });
    let cell = min_sep.ceil().max(1.0) as usize;
    let gx = w.div_ceil(cell);
    let gy = h.div_ceil(cell);
    let mut grid: std::collections::HashMap<usize, Vec<usize>> = std::collections::HashMap::new();
    let mut kept: Vec<Peak> = Vec::with_capacity(peaks.len());
    let sep2 = min_sep * min_sep;
    for p in peaks {
        let (cx, cy) = (p.x / cell, p.y / cell);
        let mut clash = false;
        'search: for ny in cy.saturating_sub(1)..=(cy + 1).min(gy - 1) {
            for nx in cx.saturating_sub(1)..=(cx + 1).min(gx - 1) {
                if let Some(list) = grid.get(&(ny * gx + nx)) {
                    for &k in list {
                        let q = &kept[k];
                        let dx = q.x as f64 - p.x as f64;
                        let dy = q.y as f64 - p.y as f64;
                        if dx * dx + dy * dy < sep2 {
                            clash = true;
                            break 'search;
                        }
                    }
                }
            }
        }
        if !clash {
            grid.entry(cy * gx + cx).or_default().push(kept.len());
            kept.push(p);
        }
    }
    kept.sort_by_key(|p| (p.y, p.x));
    kept
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::background::BackgroundConfig;
    use crate::detector::{Detector, Exposure};
    use crate::psf::Psf;
    use crate::render::{PixelSource, render_pixel_sources};

    fn detect(img: &Image) -> Vec<Peak> {
        let bkg = BackgroundMap::estimate(img, &BackgroundConfig::default()).unwrap();
        find_peaks(
            img,
            &bkg,
            &DetectConfig::default(),
            Detector::default().saturation_adu(),
        )
        .unwrap()
    }

    #[test]
    fn finds_spots_and_separates_a_close_pair() {
        let src = [
            PixelSource {
                position_px: [30.2, 40.6],
                electrons: 1e4,
            },
            PixelSource {
                position_px: [80.0, 80.0],
                electrons: 1e4,
            },
            PixelSource {
                position_px: [84.5, 80.0],
                electrons: 8e3,
            }, // 1.5 FWHM away
        ];
        let img = render_pixel_sources(
            128,
            128,
            &Psf::default(),
            &Detector::ideal(),
            &Exposure::default(),
            &src,
            2,
        )
        .unwrap();
        let peaks = detect(&img);
        assert_eq!(peaks.len(), 3, "{peaks:?}");
        assert!(peaks.iter().all(|p| p.flags.usable()));
        assert!(peaks.iter().any(|p| p.x == 30 && p.y == 41));
    }

    #[test]
    fn hot_pixels_and_cosmic_rays_are_flagged_sharp() {
        let mut img = render_pixel_sources(
            96,
            96,
            &Psf::default(),
            &Detector::ideal(),
            &Exposure::default(),
            &[],
            1,
        )
        .unwrap();
        img.data_mut()[40 * 96 + 20] += 5000.0; // hot pixel
        for x in 50..60 {
            img.data_mut()[70 * 96 + x] += 3000.0 + 10.0 * x as f32; // horizontal track
        }
        let peaks = detect(&img);
        assert!(!peaks.is_empty());
        assert!(
            peaks.iter().all(|p| p.flags.intersects(SpotFlags::SHARP)),
            "{peaks:?}"
        );
    }

    #[test]
    fn a_saturated_plateau_is_one_peak() {
        let mut img = Image::filled(40, 40, 1000.0).unwrap();
        for y in 18..22 {
            for x in 17..23 {
                img.data_mut()[y * 40 + x] = 61000.0;
            }
        }
        for (x, y) in [(16, 20), (23, 20), (20, 17), (20, 22)] {
            img.data_mut()[y * 40 + x] = 30000.0;
        }
        let peaks = detect(&img);
        assert_eq!(peaks.len(), 1, "{peaks:?}");
        assert!(!peaks[0].flags.intersects(SpotFlags::SHARP));
    }

    #[test]
    fn flag_names() {
        let mut f = SpotFlags::EDGE;
        f.insert(SpotFlags::BLENDED);
        assert_eq!(f.names(), "edge,blended");
        assert!(f.usable());
        f.insert(SpotFlags::SHARP);
        assert!(!f.usable());
    }
}
