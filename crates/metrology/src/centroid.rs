//! Centroids: each detected peak is fitted with a pixel-integrated 2-D Gaussian on a square
//! stamp (7x7 by default, as DESI's `desimeter` does), peaks whose stamps nearly overlap are
//! fitted jointly (shared width and background), and every spot gets its uncertainty from the
//! fit's covariance together with quality flags.

use rayon::prelude::*;

use crate::detect::{Peak, SpotFlags};
use crate::error::{Result, check};
use crate::gauss_fit::{self, Params, PixelNoise, Stamp};
use crate::image::Image;
use crate::psf::gaussian_pixel_fractions;

/// Centroiding parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CentroidConfig {
    /// Stamp half-width: the stamp is `(2h+1)^2` pixels. DESI: 7x7 (h = 3).
    pub stamp_half_px: usize,
    /// Fit the Gaussian width (true) or hold it at the PSF's.
    pub fit_sigma: bool,
    /// Levenberg-Marquardt iteration limit.
    pub max_iterations: usize,
    /// The fit stops when no centre moves by more than this, pixels.
    pub tolerance_px: f64,
    /// Peaks closer than this (px) are fitted together. Default `2h + 2`: beyond it a
    /// neighbour's light in the stamp is < 1 % of its peak.
    pub blend_radius_px: f64,
    /// Largest group fitted jointly; bigger clusters are fitted one by one (flagged blended).
    pub max_group: usize,
    /// Minimum flux / flux-uncertainty for a usable spot.
    pub min_snr: f64,
    /// Accepted fitted width, as a multiple of the PSF sigma.
    pub sigma_ratio_range: (f64, f64),
    /// Pixels within this many read-noise sigma of the saturation level are excluded.
    pub saturation_margin_sigma: f64,
    /// Mask stamp pixels more than this many times brighter than their neighbours (hot
    /// pixels, cosmic rays); 0 disables. Used only for PSFs wider than 0.8 px sigma.
    pub artefact_ratio: f64,
}

impl Default for CentroidConfig {
    fn default() -> Self {
        CentroidConfig {
            stamp_half_px: 3,
            fit_sigma: true,
            max_iterations: 30,
            tolerance_px: 1e-4,
            blend_radius_px: 8.0,
            max_group: 6,
            min_snr: 10.0,
            sigma_ratio_range: (0.6, 1.8),
            saturation_margin_sigma: 5.0,
            artefact_ratio: 2.5,
        }
    }
}

impl CentroidConfig {
    /// Check the values are usable.
    pub fn validate(&self) -> Result<()> {
        check(
            (1..=20).contains(&self.stamp_half_px),
            "centroid.stamp_half_px",
            self.stamp_half_px as f64,
            "1..=20",
        )?;
        check(
            (1..=500).contains(&self.max_iterations),
            "centroid.max_iterations",
            self.max_iterations as f64,
            "1..=500",
        )?;
        check(
            self.tolerance_px > 0.0 && self.tolerance_px < 0.1,
            "centroid.tolerance_px",
            self.tolerance_px,
            "0 < t < 0.1 px",
        )?;
        check(
            (1..=12).contains(&self.max_group),
            "centroid.max_group",
            self.max_group as f64,
            "1..=12",
        )?;
        check(
            self.blend_radius_px >= 0.0 && self.blend_radius_px < 100.0,
            "centroid.blend_radius_px",
            self.blend_radius_px,
            "0..100",
        )?;
        let (lo, hi) = self.sigma_ratio_range;
        check(
            lo > 0.0 && hi > lo,
            "centroid.sigma_ratio_range",
            lo,
            "0 < lo < hi",
        )
    }
}

/// The sensor numbers a fit needs (ADU -> electrons and the noise model).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseModel {
    /// Electrons per ADU.
    pub gain_e_per_adu: f64,
    /// Read noise, electrons.
    pub read_noise_e: f64,
    /// Bias, ADU.
    pub bias_adu: f64,
    /// Saturation, ADU.
    pub saturation_adu: f64,
}

impl NoiseModel {
    /// From a detector description.
    pub fn from_detector(d: &crate::detector::Detector) -> Self {
        NoiseModel {
            gain_e_per_adu: d.gain_e_per_adu,
            read_noise_e: d.read_noise_e,
            bias_adu: d.bias_adu,
            saturation_adu: d.saturation_adu(),
        }
    }
}

/// A measured spot, in pixel coordinates. Unmeasured quantities (sharp artefacts are not
/// fitted) are NaN.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spot {
    /// Centroid, pixels.
    pub position_px: [f64; 2],
    /// 1-sigma uncertainty of the centroid per axis, pixels (fit covariance = Cramer-Rao
    /// bound at the fitted parameters).
    pub sigma_px: [f64; 2],
    /// Total flux, electrons.
    pub flux_e: f64,
    /// 1-sigma flux uncertainty, electrons.
    pub flux_sigma_e: f64,
    /// Fitted Gaussian sigma, pixels.
    pub width_px: f64,
    /// Fitted background, electrons per pixel.
    pub background_e: f64,
    /// Reduced chi-square of the (group) fit.
    pub chi2_per_dof: f64,
    /// Levenberg-Marquardt iterations of its fit that evaluated the model (0 if not fitted).
    pub fit_iterations: usize,
    /// Number of spots fitted together with this one (1 if isolated).
    pub group_size: usize,
    /// Pixel of the detected maximum.
    pub peak_px: [usize; 2],
    /// Quality flags.
    pub flags: SpotFlags,
}

/// Fit every peak. Sharp peaks are returned unfitted (flagged).
pub fn fit_spots(
    image: &Image,
    peaks: &[Peak],
    psf_sigma_px: f64,
    noise: &NoiseModel,
    config: &CentroidConfig,
) -> Result<Vec<Spot>> {
    config.validate()?;
    check(
        psf_sigma_px.is_finite() && psf_sigma_px > 0.1,
        "psf sigma",
        psf_sigma_px,
        "must be > 0.1 px",
    )?;
    let fit_idx: Vec<usize> = (0..peaks.len())
        .filter(|&k| !peaks[k].flags.intersects(SpotFlags::SHARP))
        .collect();
    let groups = group_peaks(peaks, &fit_idx, config.blend_radius_px, image.width());
    let mut spots: Vec<Spot> = peaks.iter().map(unfitted).collect();
    let fitted: Vec<Vec<(usize, Spot)>> = groups
        .par_iter()
        .map(|g| {
            if g.len() > config.max_group {
                g.iter()
                    .flat_map(|&k| {
                        fit_group(image, peaks, &[k], psf_sigma_px, noise, config, g.len())
                    })
                    .collect()
            } else {
                fit_group(image, peaks, g, psf_sigma_px, noise, config, g.len())
            }
        })
        .collect();
    for (k, s) in fitted.into_iter().flatten() {
        spots[k] = s;
    }
    Ok(spots)
}

fn unfitted(p: &Peak) -> Spot {
    Spot {
        position_px: [p.x as f64, p.y as f64],
        sigma_px: [f64::NAN; 2],
        flux_e: f64::NAN,
        flux_sigma_e: f64::NAN,
        width_px: f64::NAN,
        background_e: f64::NAN,
        chi2_per_dof: f64::NAN,
        fit_iterations: 0,
        group_size: 1,
        peak_px: [p.x, p.y],
        flags: p.flags,
    }
}

/// Connected components of peaks closer than `radius` (grid-hashed union-find).
fn group_peaks(peaks: &[Peak], idx: &[usize], radius: f64, width: usize) -> Vec<Vec<usize>> {
    let mut parent: Vec<usize> = (0..idx.len()).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    if radius > 0.0 {
        let cell = radius.ceil().max(1.0) as usize;
        let gx = width.div_ceil(cell) + 1;
        let mut grid: std::collections::HashMap<usize, Vec<usize>> =
            std::collections::HashMap::new();
        for (n, &k) in idx.iter().enumerate() {
            let p = &peaks[k];
            grid.entry((p.y / cell) * gx + p.x / cell)
                .or_default()
                .push(n);
        }
        let r2 = radius * radius;
        for (n, &k) in idx.iter().enumerate() {
            let p = &peaks[k];
            let (cx, cy) = (p.x / cell, p.y / cell);
            for ny in cy.saturating_sub(1)..=cy + 1 {
                for nx in cx.saturating_sub(1)..=cx + 1 {
                    let Some(list) = grid.get(&(ny * gx + nx)) else {
                        continue;
                    };
                    for &m in list {
                        if m <= n {
                            continue;
                        }
                        let q = &peaks[idx[m]];
                        let dx = q.x as f64 - p.x as f64;
                        let dy = q.y as f64 - p.y as f64;
                        if dx * dx + dy * dy < r2 {
                            let (a, b) = (root(&mut parent, n), root(&mut parent, m));
                            parent[a.max(b)] = a.min(b);
                        }
                    }
                }
            }
        }
    }
    let mut groups: std::collections::BTreeMap<usize, Vec<usize>> =
        std::collections::BTreeMap::new();
    for (n, &k) in idx.iter().enumerate() {
        let r = root(&mut parent, n);
        groups.entry(r).or_default().push(k);
    }
    groups.into_values().collect()
}

/// Cut the union of the members' stamps, fit, and turn the outcome into spots.
fn fit_group(
    image: &Image,
    peaks: &[Peak],
    members: &[usize],
    sigma0: f64,
    noise: &NoiseModel,
    cfg: &CentroidConfig,
    cluster_size: usize,
) -> Vec<(usize, Spot)> {
    let h = cfg.stamp_half_px as isize;
    let (w_img, h_img) = (image.width() as isize, image.height() as isize);
    let mut bx = (isize::MAX, isize::MAX, isize::MIN, isize::MIN);
    for &k in members {
        let (x, y) = (peaks[k].x as isize, peaks[k].y as isize);
        bx = (
            bx.0.min(x - h),
            bx.1.min(y - h),
            bx.2.max(x + h),
            bx.3.max(y + h),
        );
    }
    let clipped = bx.0 < 0 || bx.1 < 0 || bx.2 >= w_img || bx.3 >= h_img;
    let (x0, y0) = (bx.0.max(0) as usize, bx.1.max(0) as usize);
    let (x1, y1) = (bx.2.min(w_img - 1) as usize, bx.3.min(h_img - 1) as usize);
    let (w, ht) = (x1 - x0 + 1, y1 - y0 + 1);
    let sat_limit = noise.saturation_adu
        - cfg.saturation_margin_sigma * noise.read_noise_e / noise.gain_e_per_adu;
    let mut data = Vec::with_capacity(w * ht);
    let mut valid = Vec::with_capacity(w * ht);
    let mut saturated = false;
    for y in y0..=y1 {
        for &v in &image.row(y)[x0..=x1] {
            let ok = v.is_finite() && f64::from(v) < sat_limit;
            saturated |= v.is_finite() && f64::from(v) >= sat_limit;
            valid.push(ok);
            data.push(if v.is_finite() {
                (f64::from(v) - noise.bias_adu) * noise.gain_e_per_adu
            } else {
                0.0
            });
        }
    }
    let mut stamp = Stamp {
        x0: x0 as f64,
        y0: y0 as f64,
        width: w,
        height: ht,
        data,
        valid,
    };
    let init = initial_guess(&stamp, peaks, members, sigma0, noise);
    let masked = cfg.artefact_ratio > 0.0
        && sigma0 >= 0.8
        && mask_artefacts(&mut stamp, init.background, noise, cfg.artefact_ratio) > 0;
    let outcome = gauss_fit::fit(
        &stamp,
        &init,
        cfg.fit_sigma,
        PixelNoise::new(noise.read_noise_e, noise.gain_e_per_adu),
        cfg.max_iterations,
        cfg.tolerance_px,
    );
    let mut common = SpotFlags::default();
    if clipped {
        common.insert(SpotFlags::EDGE);
    }
    if saturated {
        common.insert(SpotFlags::SATURATED);
    }
    if cluster_size > 1 {
        common.insert(SpotFlags::BLENDED);
    }
    if masked {
        common.insert(SpotFlags::MASKED);
    }
    members
        .iter()
        .enumerate()
        .map(|(s, &k)| {
            let p = &peaks[k];
            let mut spot = unfitted(p);
            spot.group_size = cluster_size;
            spot.flags.insert(common);
            let Some(out) = &outcome else {
                spot.flags.insert(SpotFlags::FIT_FAILED);
                return (k, spot);
            };
            let [x, y, f] = out.params.sources[s];
            let var = out.variances[s];
            spot.position_px = [x, y];
            spot.sigma_px = [var[0].max(0.0).sqrt(), var[1].max(0.0).sqrt()];
            spot.flux_e = f;
            spot.flux_sigma_e = var[2].max(0.0).sqrt();
            spot.width_px = out.params.sigma;
            spot.background_e = out.params.background;
            spot.chi2_per_dof = out.chi2 / out.dof as f64;
            spot.fit_iterations = out.iterations;
            let moved = (x - p.x as f64).abs().max((y - p.y as f64).abs());
            let inside = x >= stamp.x0 - 0.5
                && y >= stamp.y0 - 0.5
                && x <= x1 as f64 + 0.5
                && y <= y1 as f64 + 0.5;
            if !out.converged || moved > 1.5 || !inside || !x.is_finite() || !y.is_finite() {
                spot.flags.insert(SpotFlags::FIT_FAILED);
            }
            let ratio = out.params.sigma / sigma0;
            if cfg.fit_sigma
                && !(cfg.sigma_ratio_range.0..=cfg.sigma_ratio_range.1).contains(&ratio)
            {
                spot.flags.insert(SpotFlags::BAD_SHAPE);
            }
            if f.partial_cmp(&(cfg.min_snr * spot.flux_sigma_e))
                != Some(std::cmp::Ordering::Greater)
            {
                spot.flags.insert(SpotFlags::FAINT);
            }
            (k, spot)
        })
        .collect()
}

/// Exclude pixels far sharper than any PSF can make them: hot pixels and cosmic-ray hits
/// inside a stamp (the Laplacian idea of van Dokkum 2001, PASP 113, 1420, in its simplest
/// form). A pixel is masked if it is 5 sigma above the background and more than `ratio`
/// times brighter (above background) than the mean of its two horizontal or of its two
/// vertical neighbours; a 3 px FWHM spot reaches at most ~1.4. Returns the number masked.
fn mask_artefacts(stamp: &mut Stamp, background_e: f64, noise: &NoiseModel, ratio: f64) -> usize {
    let (w, h) = (stamp.width, stamp.height);
    let read_var = noise.read_noise_e * noise.read_noise_e;
    let at = |s: &Stamp, i: isize, j: isize| -> Option<f64> {
        if i < 0 || j < 0 || i as usize >= w || j as usize >= h {
            return None;
        }
        let k = j as usize * w + i as usize;
        s.valid[k].then(|| s.data[k])
    };
    let pair = |a: Option<f64>, b: Option<f64>| match (a, b) {
        (Some(a), Some(b)) => Some(0.5 * (a + b)),
        (Some(a), None) | (None, Some(a)) => Some(a),
        (None, None) => None,
    };
    let mut mask = Vec::new();
    for j in 0..h as isize {
        for i in 0..w as isize {
            let Some(v) = at(stamp, i, j) else { continue };
            let excess = v - background_e;
            if excess <= 5.0 * (v.max(0.0) + read_var).sqrt() {
                continue;
            }
            let horizontal = pair(at(stamp, i - 1, j), at(stamp, i + 1, j));
            let vertical = pair(at(stamp, i, j - 1), at(stamp, i, j + 1));
            let side = match (horizontal, vertical) {
                (Some(a), Some(b)) => a.min(b),
                (Some(a), None) | (None, Some(a)) => a,
                (None, None) => continue,
            };
            if excess > ratio * (side - background_e).max(0.0) {
                mask.push(j as usize * w + i as usize);
            }
        }
    }
    for &k in &mask {
        stamp.valid[k] = false;
    }
    mask.len()
}

/// Start: peak pixel plus the 3x3 first moment, flux from the peak height, local background.
fn initial_guess(
    stamp: &Stamp,
    peaks: &[Peak],
    members: &[usize],
    sigma0: f64,
    noise: &NoiseModel,
) -> Params {
    let mut centre_fraction = [0.0; 1];
    gaussian_pixel_fractions(0.0, sigma0, &mut centre_fraction);
    let centre_fraction = centre_fraction[0] * centre_fraction[0];
    let background = members
        .iter()
        .map(|&k| (f64::from(peaks[k].background) - noise.bias_adu) * noise.gain_e_per_adu)
        .sum::<f64>()
        / members.len() as f64;
    let at = |x: isize, y: isize| -> Option<f64> {
        let i = x - stamp.x0 as isize;
        let j = y - stamp.y0 as isize;
        if i < 0 || j < 0 || i as usize >= stamp.width || j as usize >= stamp.height {
            return None;
        }
        let k = j as usize * stamp.width + i as usize;
        stamp.valid[k].then(|| stamp.data[k] - background)
    };
    let sources = members
        .iter()
        .map(|&k| {
            let p = &peaks[k];
            let (px, py) = (p.x as isize, p.y as isize);
            let (mut sum, mut sx, mut sy) = (0.0, 0.0, 0.0);
            for dy in -1..=1 {
                for dx in -1..=1 {
                    if let Some(v) = at(px + dx, py + dy) {
                        let v = v.max(0.0);
                        sum += v;
                        sx += v * dx as f64;
                        sy += v * dy as f64;
                    }
                }
            }
            let (ox, oy) = if sum > 0.0 {
                ((sx / sum).clamp(-0.5, 0.5), (sy / sum).clamp(-0.5, 0.5))
            } else {
                (0.0, 0.0)
            };
            let peak_e = (f64::from(p.value) - noise.bias_adu) * noise.gain_e_per_adu - background;
            [
                p.x as f64 + ox,
                p.y as f64 + oy,
                (peak_e / centre_fraction).max(1.0),
            ]
        })
        .collect();
    Params {
        sources,
        sigma: sigma0,
        background,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::background::{BackgroundConfig, BackgroundMap};
    use crate::detect::{DetectConfig, find_peaks};
    use crate::detector::{Detector, Exposure};
    use crate::psf::Psf;
    use crate::render::{PixelSource, render_pixel_sources};

    fn measure(src: &[PixelSource], size: usize, seed: u64) -> Vec<Spot> {
        let d = Detector::ideal();
        let img = render_pixel_sources(
            size,
            size,
            &Psf::default(),
            &d,
            &Exposure::default(),
            src,
            seed,
        )
        .unwrap();
        let bkg = BackgroundMap::estimate(&img, &BackgroundConfig::default()).unwrap();
        let peaks = find_peaks(&img, &bkg, &DetectConfig::default(), d.saturation_adu()).unwrap();
        fit_spots(
            &img,
            &peaks,
            Psf::default().sigma_px(),
            &NoiseModel::from_detector(&d),
            &CentroidConfig::default(),
        )
        .unwrap()
    }

    #[test]
    fn isolated_spot_is_centred_within_its_uncertainty() {
        let spots = measure(
            &[PixelSource {
                position_px: [40.37, 52.81],
                electrons: 2e4,
            }],
            96,
            11,
        );
        assert_eq!(spots.len(), 1);
        let s = spots[0];
        assert!(
            s.flags.usable() && s.flags == SpotFlags::default(),
            "{:?}",
            s.flags
        );
        assert!((s.position_px[0] - 40.37).abs() < 4.0 * s.sigma_px[0]);
        assert!((s.position_px[1] - 52.81).abs() < 4.0 * s.sigma_px[1]);
        assert!(
            s.sigma_px[0] > 0.003 && s.sigma_px[0] < 0.03,
            "{:?}",
            s.sigma_px
        );
        assert!((s.flux_e / 2e4 - 1.0).abs() < 0.05);
        assert!((s.width_px / Psf::default().sigma_px() - 1.0).abs() < 0.05);
    }

    #[test]
    fn close_pair_is_fitted_jointly_and_flagged() {
        let src = [
            PixelSource {
                position_px: [40.0, 40.0],
                electrons: 2e4,
            },
            PixelSource {
                position_px: [45.0, 41.0],
                electrons: 1.5e4,
            },
        ];
        let spots = measure(&src, 96, 3);
        assert_eq!(spots.len(), 2);
        for (s, t) in spots.iter().zip([[40.0, 40.0], [45.0, 41.0]]) {
            assert!(
                s.flags.intersects(SpotFlags::BLENDED) && s.flags.usable(),
                "{:?}",
                s.flags
            );
            assert_eq!(s.group_size, 2);
            assert!(
                (s.position_px[0] - t[0]).abs() < 5.0 * s.sigma_px[0],
                "{s:?}"
            );
            assert!(
                (s.position_px[1] - t[1]).abs() < 5.0 * s.sigma_px[1],
                "{s:?}"
            );
        }
    }

    #[test]
    fn hot_pixel_on_the_peak_is_masked_not_fatal() {
        let d = Detector::ideal();
        let src = [PixelSource {
            position_px: [40.3, 50.1],
            electrons: 1e4,
        }];
        let mut img =
            render_pixel_sources(96, 96, &Psf::default(), &d, &Exposure::default(), &src, 8)
                .unwrap();
        img.data_mut()[50 * 96 + 40] += 15_000.0;
        let bkg = BackgroundMap::estimate(&img, &BackgroundConfig::default()).unwrap();
        let peaks = find_peaks(&img, &bkg, &DetectConfig::default(), d.saturation_adu()).unwrap();
        let spots = fit_spots(
            &img,
            &peaks,
            Psf::default().sigma_px(),
            &NoiseModel::from_detector(&d),
            &CentroidConfig::default(),
        )
        .unwrap();
        let good: Vec<&Spot> = spots.iter().filter(|s| s.flags.usable()).collect();
        assert_eq!(good.len(), 1, "{spots:?}");
        assert!(good[0].flags.intersects(SpotFlags::MASKED));
        assert!(
            (good[0].position_px[0] - 40.3).abs() < 0.1
                && (good[0].position_px[1] - 50.1).abs() < 0.1,
            "{:?}",
            good[0]
        );
    }

    #[test]
    fn edge_and_saturation_are_flagged_but_still_measured() {
        let src = [
            PixelSource {
                position_px: [1.2, 30.0],
                electrons: 2e4,
            },
            PixelSource {
                position_px: [60.3, 60.6],
                electrons: 3e6,
            },
        ];
        let spots = measure(&src, 96, 5);
        assert_eq!(spots.len(), 2, "{spots:?}");
        let edge = spots.iter().find(|s| s.peak_px[0] < 5).unwrap();
        assert!(edge.flags.intersects(SpotFlags::EDGE));
        assert!((edge.position_px[0] - 1.2).abs() < 0.1);
        let sat = spots.iter().find(|s| s.peak_px[0] > 50).unwrap();
        assert!(
            sat.flags.intersects(SpotFlags::SATURATED),
            "{:?}",
            sat.flags
        );
        assert!(
            (sat.position_px[0] - 60.3).abs() < 0.1 && (sat.position_px[1] - 60.6).abs() < 0.1,
            "{sat:?}"
        );
    }
}
