//! `tessera fvc spots IMAGE`: the spots of any FITS image, with no layout and no camera
//! geometry: background, peaks, Gaussian centroids and their uncertainties in pixels.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use tessera_metrology::centroid::Spot;
use tessera_metrology::detector::Detector;
use tessera_metrology::fits::read_fits;
use tessera_metrology::pipeline::{MeasureConfig, detect_spots};
use tessera_metrology::psf::Psf;

use super::{NoiseOpts, apply_noise};
use crate::args;

/// Arguments of `tessera fvc spots`.
#[derive(Args)]
pub(crate) struct SpotsArgs {
    /// The FITS image.
    image: PathBuf,
    #[command(flatten)]
    noise: NoiseOpts,
    /// Read noise, electrons (default: the header's RDNOISE, else the metrology default).
    #[arg(long, value_parser = args::non_negative_f64)]
    read_noise_e: Option<f64>,
    /// Expected spot FWHM, pixels (default: the header's PSFFWHM, else the metrology default).
    #[arg(long, value_parser = args::positive_f64)]
    fwhm_px: Option<f64>,
    /// Detection threshold above the local background, in background sigma.
    #[arg(long, value_parser = args::positive_f64)]
    threshold_sigma: Option<f64>,
    /// Output CSV (default: standard output).
    #[arg(short, long)]
    output: Option<PathBuf>,
}

/// Runs `tessera fvc spots`.
pub(crate) fn run(a: SpotsArgs) -> anyhow::Result<()> {
    let image = read_fits(&a.image).with_context(|| format!("reading {}", a.image.display()))?;
    let mut detector = Detector::default();
    if let Some(r) = image
        .meta
        .read_noise_e
        .filter(|r| r.is_finite() && *r >= 0.0)
    {
        detector.read_noise_e = r;
    }
    if let Some(s) = image
        .meta
        .saturation_adu
        .filter(|s| s.is_finite() && *s > 0.0)
    {
        detector.adc_max_adu = detector.adc_max_adu.max(s);
        detector.full_well_e = (s - detector.bias_adu).max(1.0) * detector.gain_e_per_adu;
    }
    if let Some(r) = a.read_noise_e {
        detector.read_noise_e = r;
    }
    apply_noise(&mut detector, &image, &a.noise)
        .with_context(|| format!("finding the spots of {}", a.image.display()))?;
    let header_fwhm = image
        .meta
        .extra
        .iter()
        .find(|(k, _, _)| k == "PSFFWHM")
        .and_then(|(_, v, _)| v.trim().replace('D', "E").parse::<f64>().ok())
        .filter(|v| v.is_finite() && *v > 0.0);
    let psf = Psf {
        fwhm_px: a.fwhm_px.or(header_fwhm).unwrap_or(Psf::default().fwhm_px),
        ..Psf::default()
    };
    psf.validate()?;
    let mut config = MeasureConfig::default();
    if let Some(t) = a.threshold_sigma {
        config.detect.threshold_sigma = t;
    }
    let found = detect_spots(&image, &detector, psf.sigma_px(), &config)
        .with_context(|| format!("finding the spots of {}", a.image.display()))?;
    let csv = spots_csv(&found.spots);
    match &a.output {
        Some(p) => std::fs::write(p, csv).with_context(|| format!("writing {}", p.display()))?,
        None => print!("{csv}"),
    }
    let usable: Vec<&Spot> = found.spots.iter().filter(|s| s.flags.usable()).collect();
    let median_sigma = median(
        usable
            .iter()
            .map(|s| s.sigma_px[0].hypot(s.sigma_px[1]) / 2f64.sqrt()),
    );
    eprintln!(
        "{}: {} x {} px, background {:.1} ADU (noise {:.2}); {} spots, {} usable, {} artefacts or unusable; median centroid uncertainty {} px per axis ({:.2} s)",
        a.image.display(),
        image.width(),
        image.height(),
        found.background_adu,
        found.background_noise_adu,
        found.spots.len(),
        usable.len(),
        found.spots.len() - usable.len(),
        median_sigma.map_or("n/a".into(), |m| format!("{m:.4}")),
        found.background_s + found.detection_s + found.centroids_s
    );
    Ok(())
}

fn median(values: impl Iterator<Item = f64>) -> Option<f64> {
    let mut v: Vec<f64> = values.filter(|v| v.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied()
}

/// One row per spot: 0-based pixel centroid, its 1-sigma uncertainty per axis, flux, width.
fn spots_csv(spots: &[Spot]) -> String {
    let mut out = String::from(
        "spot,x_px,y_px,sigma_x_px,sigma_y_px,flux_e,flux_sigma_e,width_px,chi2_per_dof,peak_x,peak_y,flags\n",
    );
    let f = |v: f64, digits: usize| {
        if v.is_finite() {
            format!("{v:.digits$}")
        } else {
            String::new()
        }
    };
    for (k, s) in spots.iter().enumerate() {
        out.push_str(&format!(
            "{k},{},{},{},{},{},{},{},{},{},{},{}\n",
            f(s.position_px[0], 4),
            f(s.position_px[1], 4),
            f(s.sigma_px[0], 5),
            f(s.sigma_px[1], 5),
            f(s.flux_e, 1),
            f(s.flux_sigma_e, 1),
            f(s.width_px, 3),
            f(s.chi2_per_dof, 3),
            s.peak_px[0],
            s.peak_px[1],
            s.flags.names().replace(',', ";"),
        ));
    }
    out
}
