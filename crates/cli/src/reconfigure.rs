//! `tessera reconfigure`: the closed loop on a focal plane (the digital twin by default).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use tessera_host::reconfig::field::FieldShape;
use tessera_host::reconfig::{
    EstimatorConfig, FvcModel, LoopProgress, ReconfigConfig, ReconfigError, SimFvc, TwinFvc,
    reconfigure, targets,
};
use tessera_metrology::turbulence::{Turbulence, TurbulenceKind};

use crate::args;
use crate::host_bus::{BusArgs, Simulated};
use crate::interrupt;

/// Options of `tessera reconfigure`.
#[derive(Debug, Args)]
pub(crate) struct ReconfigureArgs {
    /// Buses, layout and simulated error sources.
    #[command(flatten)]
    pub(crate) bus: BusArgs,
    /// Targets: CSV of `robot,x_mm,y_mm` rows (default: random targets from --target-seed).
    #[arg(long)]
    pub(crate) targets: Option<PathBuf>,
    /// Seed of the random targets.
    #[arg(long, default_value_t = 7)]
    pub(crate) target_seed: u64,
    /// Tolerance, um.
    #[arg(long, default_value_t = 5.0, value_parser = args::tolerance)]
    pub(crate) tolerance_um: f64,
    /// Correction iterations after the blind move.
    #[arg(long, default_value_t = 2)]
    pub(crate) corrections: usize,
    /// FVC exposure plus readout, s.
    #[arg(long, default_value_t = 2.0, value_parser = args::positive_seconds)]
    pub(crate) fvc_time_s: f64,
    /// Correct robots estimated farther than this from their target, um.
    #[arg(long, default_value_t = 1.0, value_parser = args::tolerance)]
    pub(crate) correct_above_um: f64,
    /// FVC exposures per iteration (each costs --fvc-time-s and is one more image for the
    /// estimator, with its own dome turbulence). Default: 2 on a plane less than 10
    /// turbulence correlation lengths across (a module, a segment), else 1.
    #[arg(long, value_parser = args::positive_count::<usize>)]
    pub(crate) exposures: Option<usize>,
    /// FVC exposures of the image after the last correction (it only measures).
    #[arg(long, default_value_t = 1, value_parser = args::positive_count::<usize>)]
    pub(crate) final_exposures: usize,
    /// Simulation: dome turbulence, RMS um per axis (DESI: 3-8 um).
    #[arg(long, default_value_t = 4.0, value_parser = args::non_negative_f64)]
    pub(crate) turbulence_um: f64,
    /// Simulation: correlation length of the dome turbulence, mm (tens of mm at DESI).
    #[arg(long, default_value_t = 30.0, value_parser = args::positive_f64)]
    pub(crate) turbulence_corr_mm: f64,
    /// Simulation: turbulence as independent fields per axis instead of the (physical)
    /// gradient of a wavefront.
    #[arg(long)]
    pub(crate) turbulence_independent: bool,
    /// Simulation: electrons per second from one back-lit fibre (sets the centroid noise:
    /// 100,000 gives ~1.1 um per axis, 10,000 DESI's ~3 um); fiducials get 4x. Default: the
    /// world's, 10,000 (adversarial: the flux DESI's measured ~3 um centroiding implies) or
    /// 100,000 (ideal, the camera of the earlier figures).
    #[arg(long, value_parser = args::positive_f64)]
    pub(crate) fibre_flux: Option<f64>,
    /// Adversarial world: let these parts of the true camera behave as the metrology's model
    /// says, comma-separated: distortion, drift, spot, fiducials, defects, turbulence (the
    /// last: the prior's Gaussian spectrum instead of von Karman). For attributing the loss.
    #[arg(long, value_delimiter = ',')]
    pub(crate) camera_without: Vec<tessera_twin::camera::CameraSource>,
    /// Adversarial world: RMS per axis of each fiducial's true position about its catalogue
    /// position, um.
    #[arg(long, default_value_t = 3.0, value_parser = args::non_negative_f64)]
    pub(crate) fiducial_error_um: f64,
    /// Adversarial world: outer scale of the von Karman dome turbulence, mm.
    #[arg(long, default_value_t = 300.0, value_parser = args::positive_f64)]
    pub(crate) turbulence_outer_mm: f64,
    /// Adversarial world: inner scale of the von Karman dome turbulence, mm.
    #[arg(long, default_value_t = 30.0, value_parser = args::positive_f64)]
    pub(crate) turbulence_inner_mm: f64,
    /// Do not fit the turbulence (the estimator then only combines the images).
    #[arg(long)]
    pub(crate) no_turbulence_fit: bool,
    /// Estimator: prior RMS of the turbulence per axis, um (default: --turbulence-um).
    #[arg(long, value_parser = args::non_negative_f64)]
    pub(crate) fit_rms_um: Option<f64>,
    /// Estimator: prior correlation length, mm (default: --turbulence-corr-mm).
    #[arg(long, value_parser = args::positive_f64)]
    pub(crate) fit_corr_mm: Option<f64>,
    /// Estimator: error of one correction move, 1 sigma per axis, um.
    #[arg(long, default_value_t = 0.5, value_parser = args::non_negative_f64)]
    pub(crate) move_sigma_um: f64,
    /// `--bus sim`: run a datum of every robot first (the twin is always commissioned with a
    /// sequenced datum: its robots boot without one).
    #[arg(long)]
    pub(crate) datum: bool,
    /// Count the blind move's planning and upload in the reconfiguration's time instead of
    /// preloading them while the previous field is observed (the default, as the paper's
    /// on-board storage of pre-computed trajectories allows).
    #[arg(long)]
    pub(crate) no_preload: bool,
    /// Simulation: first move the plane (untimed) to the random targets of this seed, so the
    /// reconfiguration starts from a previous field's configuration, as in operations,
    /// instead of from the commissioning datum pose (the night's first field, the default).
    #[arg(long)]
    pub(crate) previous_seed: Option<u64>,
    /// Robot database (docs/calibration.md): the current calibration of every robot for the
    /// kinematics and the planner, each robot's fitted backlash written to its firmware before
    /// the datum, its gear scale on the blind move; disabled and offline robots are fixed
    /// obstacles, never commanded. Without it, the nominal calibration and the catalogue
    /// backlash.
    /// The reconfiguration is logged there too: its record (per-iteration accuracy and time
    /// split), one move batch per iteration (each robot's target, commanded joints and
    /// approach, where the loop saw its fibre, the residual) and the health counters.
    #[arg(long, value_name = "PATH")]
    pub(crate) db: Option<PathBuf>,
    /// With --db: after the loop, refit every robot's calibration from its logged moves and
    /// write it as a new version (provenance `history`), so the next field starts from it
    /// (`tessera calibrate --from-history`).
    #[arg(long, requires = "db")]
    pub(crate) refine: bool,
    /// Field name kept with the logged moves (default: the target file's name, else
    /// `random-<target seed>`).
    #[arg(long)]
    pub(crate) field: Option<String>,
    /// Directory for the report, SVG plots and the final residuals CSV.
    #[arg(long, default_value = "reconfigure-out")]
    pub(crate) out: PathBuf,
}

/// The adversarial world's true-camera options (refused in the ideal world, whose camera is
/// the model itself).
fn true_camera_options(a: &ReconfigureArgs, camera: &mut FvcModel) -> Result<()> {
    let fwhm = camera.camera.psf.fwhm_px;
    let Some(truth) = camera.truth.as_mut() else {
        if !a.camera_without.is_empty() {
            bail!(
                "--camera-without applies to the adversarial world's true camera; the ideal \
                 world's camera is the metrology's model already"
            );
        }
        return Ok(());
    };
    if let Some(vk) = truth.turbulence.as_mut() {
        vk.rms_um = a.turbulence_um;
        vk.outer_scale_mm = a.turbulence_outer_mm;
        vk.inner_scale_mm = a.turbulence_inner_mm;
    }
    truth.fiducial_error_um = a.fiducial_error_um;
    for s in &a.camera_without {
        *truth = truth.without(*s, fwhm);
    }
    truth.validate()?;
    Ok(())
}

struct Bars {
    bar: ProgressBar,
    start: Instant,
}

impl LoopProgress for Bars {
    fn phase(&mut self, iteration: usize, phase: &str) {
        let it = if iteration == 0 {
            "blind move".to_string()
        } else {
            format!("correction {iteration}")
        };
        self.bar.set_message(format!(
            "{it}: {phase} ({:.1} s wall)",
            self.start.elapsed().as_secs_f64()
        ));
        self.bar.tick();
    }
}

/// The error of a loop that ended early: if a signal asked for the stop, the robots are
/// stopped and the error says so (and carries the signal's exit status).
fn stopped(fp: &mut tessera_host::fleet::FocalPlane, e: ReconfigError) -> anyhow::Error {
    match interrupt::stop_if_requested(fp) {
        Err(i) => anyhow::Error::new(i).context(e.to_string()),
        Ok(()) => e.into(),
    }
}

/// The field's name for the move history.
fn field_name(a: &ReconfigureArgs) -> String {
    match (&a.field, &a.targets) {
        (Some(f), _) => f.clone(),
        (None, Some(p)) => p.file_stem().map_or_else(
            || p.display().to_string(),
            |s| s.to_string_lossy().into_owned(),
        ),
        (None, None) => format!("random-{}", a.target_seed),
    }
}

/// `--db`: logs the reconfiguration, then with `--refine` refits from the history.
fn record(
    a: &ReconfigureArgs,
    path: &std::path::Path,
    from_db: &crate::calibrate::FromDatabase,
    report: &tessera_host::reconfig::ReconfigReport,
    targets: &[Option<tessera_geometry::Point2>],
    started: tessera_store::Timestamp,
) -> Result<()> {
    let mut store = tessera_store::Store::open(path)
        .with_context(|| format!("robot database {}", path.display()))?;
    let field = field_name(a);
    let logged = crate::db::record::log_reconfiguration(
        &mut store,
        report,
        targets,
        from_db.compensation.as_deref(),
        &field,
        started,
    )?;
    println!(
        "robot database: reconfiguration {} of field `{field}` logged: {} move batches, {} moves, \
         health counters of {} robots",
        logged.reconfiguration, logged.batches, logged.moves, logged.robots_counted
    );
    if a.refine {
        let opts = crate::calibrate::refine::RefineOptions {
            tag: None,
            note: "",
            no_current: false,
            dry_run: false,
        };
        let out = crate::calibrate::refine::refine(
            &mut store,
            report.robots,
            &tessera_calibration::HistoryConfig::default(),
            &opts,
        )?;
        crate::calibrate::refine::print(&out, &opts);
    }
    Ok(())
}

/// Runs `tessera reconfigure`.
pub(crate) fn run(a: ReconfigureArgs) -> Result<()> {
    if a.bus.bus != "sim" && a.bus.bus != "twin" {
        bail!(
            "reconfigure needs a Fiber View Camera: only the simulated focal planes have one today \
             (--bus twin, the default, or --bus sim); the fleet commands (`tessera fleet ...`) work \
             on real buses"
        );
    }
    let wall = Instant::now();
    let started = tessera_store::Timestamp::now();
    // A signal stops every robot between the loop's moves (`crate::interrupt`).
    let section = interrupt::stoppable("reconfigure");
    let (simulated, mut fp) = a.bus.open(a.db.is_none())?;
    interrupt::watch(&mut fp);
    interrupt::stop_if_requested(&mut fp)?;
    if a.bus.first_boot {
        // Nodes without ids nor datum: assign them and datum them, then the loop proceeds.
        crate::discovery::first_boot(&simulated, &mut fp)?;
        crate::discovery::first_boot_datum(&simulated, &mut fp);
        interrupt::stop_if_requested(&mut fp)?;
    }
    let mut targets = match &a.targets {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            targets::read_targets_csv(&text, &fp.layout)
                .with_context(|| format!("target file {}", p.display()))?
        }
        None => targets::random_targets(&fp.layout, a.target_seed),
    };
    let mut camera = FvcModel::for_world(&fp.layout, a.bus.seed ^ 0xF0C5, a.bus.world);
    camera.turbulence = Turbulence {
        rms_um: a.turbulence_um,
        correlation_mm: a.turbulence_corr_mm,
        kind: if a.turbulence_independent {
            TurbulenceKind::Independent
        } else {
            TurbulenceKind::CurlFree
        },
        ..Turbulence::default()
    };
    camera.turbulence.validate()?;
    camera.set_fibre_flux(
        a.fibre_flux
            .unwrap_or_else(|| tessera_host::reconfig::default_fibre_flux(a.bus.world)),
    );
    true_camera_options(&a, &mut camera)?;
    // After the targets and the camera (both from the nominal model, so a run with and without
    // the database aims at the same points through the same camera).
    let from_db = match &a.db {
        Some(p) => Some(crate::calibrate::use_database(
            p,
            &a.bus,
            &simulated,
            &mut fp,
            &mut targets,
        )?),
        None => None,
    };
    let mut sim_fvc;
    let mut twin_fvc;
    let fvc: &mut dyn tessera_host::reconfig::FiberViewCamera = match &simulated {
        Simulated::Sim(sim) => {
            sim_fvc = SimFvc { plane: sim, camera };
            &mut sim_fvc
        }
        Simulated::Twin(t) => {
            twin_fvc = TwinFvc {
                plane: std::sync::Arc::clone(&t.plane),
                camera,
            };
            &mut twin_fvc
        }
        Simulated::None => bail!("no simulated plane"),
    };
    if a.datum && matches!(simulated, Simulated::Sim(_)) {
        let d = fp.datum(tessera_protocol::Axes::Both, Duration::from_secs(60));
        interrupt::stop_if_requested(&mut fp)?;
        let bad = d.values().filter(|r| r.is_err()).count();
        println!("datum: {} robots, {bad} did not answer", d.len());
    }
    let cfg = ReconfigConfig {
        tolerance_um: a.tolerance_um,
        max_corrections: a.corrections,
        fvc_time_s: a.fvc_time_s,
        exposures: a.exposures.unwrap_or_else(|| {
            tessera_host::reconfig::default_exposures(
                &fp.layout,
                a.fit_corr_mm.unwrap_or(a.turbulence_corr_mm),
            )
        }),
        final_exposures: a.final_exposures,
        correct_above_um: a.correct_above_um,
        preload_blind: !a.no_preload,
        estimator: EstimatorConfig {
            turbulence_fit: !a.no_turbulence_fit,
            shape: if a.turbulence_independent {
                FieldShape::Independent
            } else {
                FieldShape::CurlFree
            },
            turbulence_rms_um: a.fit_rms_um.unwrap_or(a.turbulence_um).max(0.01),
            correlation_mm: a.fit_corr_mm.unwrap_or(a.turbulence_corr_mm),
            move_sigma_um: a.move_sigma_um,
            ..EstimatorConfig::default()
        },
        fixed: from_db.as_ref().map_or_else(Vec::new, |d| d.fixed.clone()),
        gear_scale: from_db
            .as_ref()
            .map_or_else(Vec::new, |d| d.gear_scale.clone()),
        ..ReconfigConfig::default()
    };
    let bar = ProgressBar::new_spinner();
    bar.set_style(
        ProgressStyle::with_template("{spinner} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_spinner()),
    );
    bar.enable_steady_tick(Duration::from_millis(120));
    let mut progress = Bars {
        bar,
        start: Instant::now(),
    };
    println!(
        "{}: {} robots on {} segment(s), {}",
        fp.layout.name,
        fp.layout.robots.len(),
        fp.fleet.len(),
        if matches!(simulated, Simulated::Twin(_)) {
            "digital twin (the real firmware in every MCU, on motor, gear, sensing and bus physics)"
        } else {
            "protocol-level simulation (virtual positioners, NOT the firmware; bit-timed buses)"
        }
    );
    if let Some(seed) = a.previous_seed {
        progress.bar.set_message("previous field: blind move");
        let previous = targets::random_targets(&fp.layout, seed);
        let prev = tessera_host::reconfig::blind_move(&mut fp, &previous, &cfg)
            .map_err(|e| stopped(&mut fp, e))?;
        println!(
            "previous field (untimed): {} robots moved to random targets of seed {seed} in {:.2} s of motion, {} left out",
            prev.moved,
            prev.motion_s,
            prev.failures.len()
        );
    }
    let report =
        reconfigure(&mut fp, fvc, &targets, &cfg, &mut progress).map_err(|e| stopped(&mut fp, e));
    progress.bar.finish_and_clear();
    let report = report?;
    interrupt::stop_if_requested(&mut fp)?;
    drop(section);
    let text = report.text();
    print!("{text}");
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    std::fs::write(a.out.join("report.txt"), &text)?;
    let last = report.iterations.len().saturating_sub(1);
    for k in [0, last] {
        std::fs::write(a.out.join(format!("quiver-{k}.svg")), report.quiver_svg(k))?;
        std::fs::write(
            a.out.join(format!("histogram-{k}.svg")),
            report.histogram_svg(k),
        )?;
    }
    let mut csv = String::from("robot,target_x_mm,target_y_mm,x_mm,y_mm,error_um\n");
    if let Some(it) = report.iterations.last() {
        for (r, t, p) in &it.residuals {
            csv.push_str(&format!(
                "{r},{:.6},{:.6},{:.6},{:.6},{:.3}\n",
                t.x_mm,
                t.y_mm,
                p.x_mm,
                p.y_mm,
                (*p - *t).norm() * 1e3
            ));
        }
    }
    std::fs::write(a.out.join("residuals.csv"), csv)?;
    if let (Some(path), Some(from_db)) = (&a.db, &from_db) {
        record(&a, path, from_db, &report, &targets, started)?;
    }
    simulated.print_twin_report();
    println!(
        "wrote {}/report.txt, quiver-{{0,{last}}}.svg, histogram-{{0,{last}}}.svg, residuals.csv ({:.1} s wall)",
        a.out.display(),
        wall.elapsed().as_secs_f64()
    );
    Ok(())
}
