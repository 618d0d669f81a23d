//! `tessera fvc`: render Fiber View Camera images of a layout, measure them, find the spots of
//! any image, benchmark.

mod bench;
mod spots;

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use tessera_geometry::{CalibrationSpread, JointAngles, Layout, Point2};
use tessera_metrology::crb::{BoundInputs, centroid_bound_phase_averaged};
use tessera_metrology::fits::{FitsFormat, read_fits, write_fits};
use tessera_metrology::pipeline::{
    MeasureConfig, MeasureRequest, Measurement, RobotStatus, SpotRole, measure,
};
use tessera_metrology::psf::MoffatWings;
use tessera_metrology::scene::{Scene, SceneConfig, fiducial_points, random_scene};
use tessera_metrology::{Camera, Image};

use crate::args;

/// `tessera fvc` subcommands.
#[derive(Subcommand)]
pub(crate) enum FvcCmd {
    /// Render an FVC image of a layout (given or random fibre positions) to FITS.
    Render(Box<RenderArgs>),
    /// Measure an FVC image: spots, centroids, fiducial transform, per-robot positions (CSV).
    Measure(Box<MeasureArgs>),
    /// Spot centroids of any FITS image, with their uncertainties in pixels (no layout needed).
    Spots(Box<spots::SpotsArgs>),
    /// Benchmark pixels -> per-robot positions on a full focal plane (time per stage, memory).
    Bench(Box<bench::BenchArgs>),
    /// Print the camera model, PSF, noise and the centroid Cramer-Rao bound.
    Camera(Box<CameraOnlyArgs>),
}

/// Layout selection shared by the subcommands.
#[derive(Args, Clone)]
pub(crate) struct LayoutOpts {
    /// Layout preset (module, segment, must, wst, sdss-v) or a layout JSON file
    /// (`tessera layout NAME --json FILE`).
    #[arg(long, default_value = "module")]
    pub(super) layout: String,
    /// Perturb the robot calibrations with this seed (the same seed at render and measure).
    #[arg(long)]
    calibration_seed: Option<u64>,
}

/// Camera settings; defaults are the metrology crate's (see `tessera fvc camera`).
#[derive(Args, Clone, Default)]
pub(crate) struct CameraOpts {
    /// Focal-plane mm per pixel.
    #[arg(long, value_parser = args::positive_f64)]
    pixel_scale_mm: Option<f64>,
    /// Spot FWHM, pixels.
    #[arg(long, value_parser = args::positive_f64)]
    fwhm_px: Option<f64>,
    /// Fraction of the spot flux in a Moffat halo (beta 3, twice the core FWHM).
    #[arg(long, value_parser = args::probability)]
    moffat_fraction: Option<f64>,
    /// Exposure time, s.
    #[arg(long, value_parser = args::positive_seconds)]
    exposure_s: Option<f64>,
    /// Camera rotation, degrees.
    #[arg(long, value_parser = args::finite_f64, allow_negative_numbers = true)]
    rotation_deg: Option<f64>,
    /// Read noise, electrons.
    #[arg(long, value_parser = args::non_negative_f64)]
    read_noise_e: Option<f64>,
    /// No hot pixels and no cosmic rays.
    #[arg(long)]
    no_defects: bool,
}

/// Arguments of `tessera fvc camera`.
#[derive(Args)]
pub(crate) struct CameraOnlyArgs {
    #[command(flatten)]
    layout: LayoutOpts,
    #[command(flatten)]
    camera: CameraOpts,
}

/// Arguments of `tessera fvc render`.
#[derive(Args)]
pub(crate) struct RenderArgs {
    #[command(flatten)]
    layout: LayoutOpts,
    #[command(flatten)]
    camera: CameraOpts,
    /// Fibre positions CSV `robot,x_mm,y_mm` (robots not listed are dark). Default: random.
    #[arg(long)]
    positions: Option<PathBuf>,
    /// Seed of the random positions and of the image noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Fraction of dark fibres in a random scene.
    #[arg(long, default_value_t = 0.0, value_parser = args::probability)]
    dark_fraction: f64,
    /// Render through a camera that drifted from the nominal model written in the header
    /// (0.05 deg, 1.3 px, 2e-4 scale, 10 % k1), as a real FVC does between calibrations.
    #[arg(long)]
    drift: bool,
    /// Observation date for DATE-OBS (ISO 8601 UTC, `YYYY-MM-DD[Thh:mm:ss[.sss]]`).
    #[arg(long, value_parser = date_obs)]
    date_obs: Option<String>,
    /// Write 32-bit floats instead of 16-bit integers.
    #[arg(long)]
    float: bool,
    /// Output FITS file.
    #[arg(short, long)]
    output: PathBuf,
    /// Also write the truth CSV (robot, true and target positions, commanded angles, lit).
    #[arg(long)]
    truth: Option<PathBuf>,
}

/// Arguments of `tessera fvc measure`.
#[derive(Args)]
pub(crate) struct MeasureArgs {
    /// The FITS image.
    image: PathBuf,
    #[command(flatten)]
    layout: LayoutOpts,
    #[command(flatten)]
    camera: CameraOpts,
    /// Expected positions CSV `robot,x_mm,y_mm[,...]` (e.g. a render --truth file: its target
    /// columns are used). Without it robots are looked for in their whole patrol disk.
    #[arg(long)]
    targets: Option<PathBuf>,
    #[command(flatten)]
    noise: NoiseOpts,
    /// Output CSV (default: standard output).
    #[arg(short, long)]
    output: Option<PathBuf>,
}

/// The detector's noise model where the FITS header lacks it. A measurement needs the bias
/// (`PEDESTAL`) and the gain (`GAIN`): without them every centroid uncertainty and the
/// saturation limit would rest on a guess, so a file without them is refused unless given here.
#[derive(Args, Clone, Default)]
pub(crate) struct NoiseOpts {
    /// Bias level, ADU (the FITS `PEDESTAL` keyword); overrides the header.
    #[arg(long, value_parser = args::non_negative_f64)]
    bias: Option<f64>,
    /// Detector gain, electrons per ADU (the FITS `GAIN` keyword); overrides the header.
    #[arg(long, value_parser = args::positive_f64)]
    gain: Option<f64>,
}

/// `--date-obs`: a real instant in the FITS form.
fn date_obs(s: &str) -> Result<String, String> {
    tessera_metrology::fits::validate_date_obs(s)
        .map(|()| s.to_string())
        .map_err(|e| e.to_string())
}

pub(crate) fn run(cmd: FvcCmd) -> anyhow::Result<()> {
    match cmd {
        FvcCmd::Render(a) => render(*a),
        FvcCmd::Measure(a) => measure_cmd(*a),
        FvcCmd::Spots(a) => spots::run(*a),
        FvcCmd::Bench(a) => bench::bench(*a),
        FvcCmd::Camera(a) => camera_info(*a),
    }
}

pub(super) fn load_layout(o: &LayoutOpts) -> anyhow::Result<Layout> {
    let path = Path::new(&o.layout);
    let mut l = if o.layout.ends_with(".json") || path.is_file() {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading layout {}", path.display()))?;
        Layout::from_json(&text)
            .with_context(|| format!("layout {} is not a layout JSON document", path.display()))?
    } else {
        Layout::preset(&o.layout)?
    };
    if let Some(seed) = o.calibration_seed {
        l.perturb_calibration(seed, &CalibrationSpread::default());
    }
    Ok(l)
}

/// The nominal camera for a layout: a square sensor covering it with a 10 mm margin.
pub(super) fn camera_for(layout: &Layout, o: &CameraOpts) -> anyhow::Result<Camera> {
    let mut cam = match o.pixel_scale_mm {
        Some(s) => Camera {
            optics: tessera_metrology::optics::CameraOptics::covering_with_scale(
                layout.outer_radius_mm() + 10.0,
                s,
            ),
            ..Camera::default()
        },
        None => Camera::covering(layout.outer_radius_mm() + 10.0),
    };
    apply_opts(&mut cam, o);
    cam.validate()?;
    Ok(cam)
}

fn apply_opts(cam: &mut Camera, o: &CameraOpts) {
    if let Some(v) = o.fwhm_px {
        cam.psf.fwhm_px = v;
    }
    if let Some(f) = o.moffat_fraction {
        cam.psf.wings = Some(MoffatWings {
            flux_fraction: f,
            fwhm_px: 2.0 * cam.psf.fwhm_px,
            beta: 3.0,
        });
    }
    if let Some(v) = o.exposure_s {
        cam.exposure.exposure_s = v;
    }
    if let Some(v) = o.rotation_deg {
        cam.optics.rotation_deg = v;
    }
    if let Some(v) = o.read_noise_e {
        cam.detector.read_noise_e = v;
    }
    if o.no_defects {
        cam.detector.hot_pixel_fraction = 0.0;
        cam.detector.cosmic_rays_per_cm2_s = 0.0;
    }
}

pub(super) fn drifted(cam: &Camera) -> Camera {
    let mut c = cam.clone();
    c.optics.rotation_deg += 0.05;
    c.optics.pixel_scale_mm *= 1.0002;
    c.optics.centre_px[0] += 1.3;
    c.optics.centre_px[1] -= 0.7;
    c.optics.radial_k1 *= 1.1;
    c
}

fn camera_info(a: CameraOnlyArgs) -> anyhow::Result<()> {
    let layout = load_layout(&a.layout)?;
    let cam = camera_for(&layout, &a.camera)?;
    let o = &cam.optics;
    let d = &cam.detector;
    let e = &cam.exposure;
    println!(
        "FVC camera for layout {} (outer radius {:.1} mm)",
        layout.name,
        layout.outer_radius_mm()
    );
    println!(
        "  sensor {} x {} px, {:.3} mm/px, rotation {:.3} deg, mirrored {}, k1 {:.1e}, k2 {:.1e}",
        o.width_px,
        o.height_px,
        o.pixel_scale_mm,
        o.rotation_deg,
        o.mirrored,
        o.radial_k1,
        o.radial_k2
    );
    println!(
        "  PSF Gaussian FWHM {:.2} px (sigma {:.3} px){}",
        cam.psf.fwhm_px,
        cam.psf.sigma_px(),
        cam.psf.wings.map_or(String::new(), |w| format!(
            ", Moffat halo {:.0} % beta {}",
            100.0 * w.flux_fraction,
            w.beta
        ))
    );
    println!(
        "  detector gain {} e-/ADU, read noise {} e-, bias {} ADU, full well {} e-, saturation {} ADU",
        d.gain_e_per_adu,
        d.read_noise_e,
        d.bias_adu,
        d.full_well_e,
        d.saturation_adu()
    );
    println!(
        "  defects: hot pixels {:.1e} of the sensor, cosmic rays {} /cm2/s",
        d.hot_pixel_fraction, d.cosmic_rays_per_cm2_s
    );
    println!(
        "  exposure {} s, background {} e-/px/s, fibre {} e-/s, fiducial {} e-/s",
        e.exposure_s, e.background_e_per_px_s, e.fibre_flux_e_per_s, e.fiducial_flux_e_per_s
    );
    if let Some(b) = centroid_bound_phase_averaged(&BoundInputs::fibre_of(&cam)) {
        println!(
            "  centroid Cramer-Rao bound (7x7 stamp, free width): {:.4} px = {:.2} um per axis",
            b.sigma_x_px,
            b.sigma_x_px * o.pixel_scale_mm * 1e3
        );
    }
    println!(
        "  image memory {:.0} MB (f32)",
        (o.width_px * o.height_px * 4) as f64 / 1e6
    );
    Ok(())
}

fn render(a: RenderArgs) -> anyhow::Result<()> {
    let layout = load_layout(&a.layout)?;
    let mut nominal = camera_for(&layout, &a.camera)?;
    nominal.exposure.date_obs = a.date_obs.clone();
    let scene = match &a.positions {
        Some(p) => scene_from_csv(&layout, p)?,
        None => random_scene(
            &layout,
            &SceneConfig {
                dark_fraction: a.dark_fraction,
                ..SceneConfig::default()
            },
            a.seed,
        )?,
    };
    let cam = if a.drift {
        drifted(&nominal)
    } else {
        nominal.clone()
    };
    let t = Instant::now();
    let mut image = cam.render(&scene.lit_fibres_mm(), &fiducial_points(&layout), a.seed)?;
    let render_s = t.elapsed().as_secs_f64();
    nominal.record_model(&mut image.meta);
    image.meta.extra.push((
        "LAYOUT".into(),
        format!("'{}'", layout.name.replace('\'', "")),
        "Tessera layout".into(),
    ));
    let format = if a.float {
        FitsFormat::Float32
    } else {
        FitsFormat::UInt16
    };
    write_fits(&a.output, &image, format)?;
    let lit = scene.lit.iter().filter(|l| **l).count();
    println!(
        "rendered {} x {} px, {lit} lit fibres of {}, {} fiducials in {render_s:.2} s -> {}",
        image.width(),
        image.height(),
        layout.robots.len(),
        layout.fiducials.len(),
        a.output.display()
    );
    if let Some(p) = &a.truth {
        std::fs::write(p, truth_csv(&scene)).with_context(|| format!("writing {}", p.display()))?;
        println!("truth -> {}", p.display());
    }
    Ok(())
}

fn truth_csv(s: &Scene) -> String {
    let mut out = String::from("robot,x_mm,y_mm,target_x_mm,target_y_mm,alpha_deg,beta_deg,lit\n");
    for (i, ((p, t), (j, l))) in s
        .truth
        .iter()
        .zip(&s.targets)
        .zip(s.commanded.iter().zip(&s.lit))
        .enumerate()
    {
        out.push_str(&format!(
            "{i},{:.6},{:.6},{:.6},{:.6},{:.4},{:.4},{}\n",
            p.x_mm,
            p.y_mm,
            t.x_mm,
            t.y_mm,
            j.alpha_deg,
            j.beta_deg,
            u8::from(*l)
        ));
    }
    out
}

/// Rows of `robot,x_mm,y_mm,...`: (robot, x, y, all fields).
fn read_rows(path: &Path, n_robots: usize) -> anyhow::Result<Vec<(usize, Vec<f64>)>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut rows = Vec::new();
    for (k, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') || (k == 0 && line.starts_with("robot")) {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let bad = || {
            format!(
                "{}:{}: expected `robot,x_mm,y_mm[,...]`, got `{line}`",
                path.display(),
                k + 1
            )
        };
        if fields.len() < 3 {
            bail!(bad());
        }
        let robot: usize = fields[0].parse().with_context(bad)?;
        if robot >= n_robots {
            bail!(
                "{}:{}: robot {robot} is not in the layout (robots 0..{n_robots})",
                path.display(),
                k + 1
            );
        }
        let values = fields[1..]
            .iter()
            .map(|f| f.parse::<f64>())
            .collect::<Result<Vec<f64>, _>>()
            .with_context(bad)?;
        if values.iter().any(|v| !v.is_finite()) {
            bail!(bad());
        }
        rows.push((robot, values));
    }
    Ok(rows)
}

fn scene_from_csv(layout: &Layout, path: &Path) -> anyhow::Result<Scene> {
    let n = layout.robots.len();
    let mut scene = Scene {
        commanded: vec![JointAngles::default(); n],
        targets: layout
            .robots
            .iter()
            .map(|r| r.calibration.centre_mm)
            .collect(),
        truth: layout
            .robots
            .iter()
            .map(|r| r.calibration.centre_mm)
            .collect(),
        lit: vec![false; n],
    };
    for (robot, v) in read_rows(path, n)? {
        let p = Point2::new(v[0], v[1]);
        scene.truth[robot] = p;
        scene.targets[robot] = p;
        scene.lit[robot] = true;
    }
    Ok(scene)
}

fn measure_cmd(a: MeasureArgs) -> anyhow::Result<()> {
    let layout = load_layout(&a.layout)?;
    let image = read_fits(&a.image).with_context(|| format!("reading {}", a.image.display()))?;
    if let Some((_, v, _)) = image.meta.extra.iter().find(|(k, _, _)| k == "LAYOUT") {
        let written = v.trim().trim_matches('\'').trim();
        if written != layout.name {
            bail!(
                "{} was rendered for layout '{written}', not '{}': its fiducials and fibres are \
                 elsewhere, so nothing can be measured against this layout; give --layout {written}",
                a.image.display(),
                layout.name
            );
        }
    }
    let nominal = camera_for(&layout, &a.camera)?;
    same_geometry(&image, &nominal, &layout, a.camera.pixel_scale_mm.is_some())
        .with_context(|| format!("measuring {}", a.image.display()))?;
    let mut cam = nominal;
    cam.adopt_model(&image);
    cam.adopt_header(&image);
    apply_opts(&mut cam, &a.camera);
    if let Some(s) = a.camera.pixel_scale_mm {
        cam.optics.pixel_scale_mm = s;
    }
    apply_noise(&mut cam.detector, &image, &a.noise)
        .with_context(|| format!("measuring {}", a.image.display()))?;
    let targets = match &a.targets {
        Some(p) => Some(targets_from_csv(&layout, p)?),
        None => None,
    };
    let request = MeasureRequest::from_layout(&layout, targets.as_deref(), None)?;
    let mut config = MeasureConfig::default();
    if targets.is_none() {
        config.matching.match_radius_mm = 0.0;
    }
    let m = measure(&image, &cam, &request, &config)
        .with_context(|| format!("measuring {}", a.image.display()))?;
    let csv = measurement_csv(&m);
    match &a.output {
        Some(p) => std::fs::write(p, csv).with_context(|| format!("writing {}", p.display()))?,
        None => print!("{csv}"),
    }
    eprintln!("{}", summary(&m, &layout));
    Ok(())
}

/// Refuse an image whose sensor or scale is not the camera this layout is measured with: its
/// fiducials would be looked for where they are not. `scale_given`: the user stated the scale
/// (`--pixel-scale-mm`), so the header's is not compared.
fn same_geometry(
    image: &Image,
    nominal: &Camera,
    layout: &Layout,
    scale_given: bool,
) -> anyhow::Result<()> {
    let o = &nominal.optics;
    let size_differs = image.width() != o.width_px || image.height() != o.height_px;
    let scale = image
        .meta
        .pixel_scale_mm
        .filter(|s| s.is_finite() && *s > 0.0);
    // 1 %: a recorded scale is the model's own number, printed with every digit.
    let scale_differs =
        !scale_given && scale.is_some_and(|s| (s / o.pixel_scale_mm - 1.0).abs() > 0.01);
    if size_differs || scale_differs {
        bail!(
            "the image is from a camera of another geometry: {} x {} px{} where the camera of layout \
             '{}' is {} x {} px at {} mm/px; measure it with the layout it was taken of (or give \
             --pixel-scale-mm for a camera of another scale)",
            image.width(),
            image.height(),
            scale.map_or(String::new(), |s| format!(" at {s} mm/px")),
            layout.name,
            o.width_px,
            o.height_px,
            o.pixel_scale_mm
        );
    }
    Ok(())
}

/// Bias and gain from the options, else from the header; neither is ever assumed.
pub(super) fn apply_noise(
    detector: &mut tessera_metrology::detector::Detector,
    image: &Image,
    o: &NoiseOpts,
) -> anyhow::Result<()> {
    let m = &image.meta;
    let bias = o.bias.or(m.bias_adu.filter(|b| b.is_finite() && *b >= 0.0));
    let gain = o
        .gain
        .or(m.gain_e_per_adu.filter(|g| g.is_finite() && *g > 0.0));
    let missing: Vec<&str> = [
        (bias.is_none(), "the bias (PEDESTAL; give --bias ADU)"),
        (gain.is_none(), "the gain (GAIN; give --gain E_PER_ADU)"),
    ]
    .into_iter()
    .filter_map(|(miss, what)| miss.then_some(what))
    .collect();
    if !missing.is_empty() {
        bail!(
            "the FITS header does not state {}: the centroid uncertainties and the saturation \
             limit depend on it",
            missing.join(" nor ")
        );
    }
    if let (Some(b), Some(g)) = (bias, gain) {
        let saturation = detector.saturation_adu();
        detector.bias_adu = b;
        detector.gain_e_per_adu = g;
        // Keep the saturation level in ADU the header (or the default) gave.
        detector.full_well_e = (saturation - b).max(1.0) * g;
    }
    Ok(())
}

/// Targets from a CSV: a render --truth file (its target columns) or `robot,x_mm,y_mm`.
/// Robots not listed expect their fibre at the patrol-disk centre.
fn targets_from_csv(layout: &Layout, path: &Path) -> anyhow::Result<Vec<Point2>> {
    let header =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let truth_file = header
        .lines()
        .next()
        .is_some_and(|l| l.contains("target_x_mm"));
    let mut t: Vec<Point2> = layout
        .robots
        .iter()
        .map(|r| r.calibration.centre_mm)
        .collect();
    for (robot, v) in read_rows(path, layout.robots.len())? {
        t[robot] = if truth_file && v.len() >= 4 {
            Point2::new(v[2], v[3])
        } else {
            Point2::new(v[0], v[1])
        };
    }
    Ok(t)
}

fn measurement_csv(m: &Measurement) -> String {
    let mut out = String::from(
        "robot,status,x_mm,y_mm,sigma_um,target_x_mm,target_y_mm,err_x_um,err_y_um,alpha_deg,beta_deg,flags\n",
    );
    let f = |v: Option<f64>, scale: f64, digits: usize| {
        v.map_or(String::new(), |v| format!("{:.*}", digits, v * scale))
    };
    for r in &m.robots {
        out.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{}\n",
            r.robot,
            r.status.name(),
            f(r.position_mm.map(|p| p[0]), 1.0, 6),
            f(r.position_mm.map(|p| p[1]), 1.0, 6),
            f(r.sigma_mm, 1e3, 3),
            f(r.target_mm.map(|p| p[0]), 1.0, 6),
            f(r.target_mm.map(|p| p[1]), 1.0, 6),
            f(r.error_mm.map(|e| e[0]), 1e3, 3),
            f(r.error_mm.map(|e| e[1]), 1e3, 3),
            f(r.joint_angles.map(|j| j.alpha_deg), 1.0, 4),
            f(r.joint_angles.map(|j| j.beta_deg), 1.0, 4),
            r.flags.names().replace(',', ";"),
        ));
    }
    out
}

pub(super) fn summary(m: &Measurement, layout: &Layout) -> String {
    let artefacts = m
        .spots
        .iter()
        .filter(|s| s.role == SpotRole::Artefact)
        .count();
    let unassigned = m
        .spots
        .iter()
        .filter(|s| s.role == SpotRole::Unassigned)
        .count();
    let fid = m.fiducials.spot_of.iter().filter(|s| s.is_some()).count();
    let rejected = m.fiducials.rejected.iter().filter(|r| **r).count();
    format!(
        "{} spots ({artefacts} artefacts, {unassigned} unassigned); fiducials {fid}/{} used, {rejected} rejected, residual RMS {:.2} um, model {}\n\
         robots {}: {} measured, {} far from expected, {} missing; RMS error vs target {}; {:.3} s",
        m.spots.len(),
        layout.fiducials.len(),
        m.fiducials.fit.rms_mm * 1e3,
        m.fiducials.fit.model,
        m.robots.len(),
        m.count(RobotStatus::Measured),
        m.count(RobotStatus::FarFromExpected),
        m.count(RobotStatus::Missing),
        m.rms_error_mm()
            .map_or("n/a".into(), |e| format!("{:.2} um", e * 1e3)),
        m.timings.total_s
    )
}
