//! `tessera calibrate`: a calibration campaign (docs/calibration.md). Every robot goes
//! through a pattern of poses in parallel, the Fiber View Camera images each step, and each
//! robot's calibration is fitted and written to the robot database as a new version; robots
//! whose fit fails are flagged for a campaign there, not silently kept.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use tessera_host::calibrate::{
    CampaignConfig, CampaignProgress, CampaignReport, CampaignRobots, PatternConfig, RobotOutcome,
    run_campaign,
};
use tessera_host::reconfig::{FiberViewCamera, FvcModel, SimFvc, TwinFvc};
use tessera_store::{NewVersion, Timestamp};

use crate::args;
use crate::host_bus::{BusArgs, Simulated};

mod plane;
pub(crate) mod refine;
mod truth;

pub(crate) use plane::{RobotDb, commission_with};

/// Options of `tessera calibrate`.
#[derive(Debug, Args)]
pub(crate) struct CalibrateArgs {
    /// Buses, layout and simulated error sources.
    #[command(flatten)]
    pub(crate) bus: BusArgs,
    /// Robot database (`tessera db init` creates it). Default: $TESSERA_DB, else
    /// $XDG_DATA_HOME/tessera/robots.sqlite, else $HOME/.local/share/tessera/robots.sqlite.
    #[arg(long, value_name = "PATH")]
    pub(crate) db: Option<PathBuf>,
    /// Poses of the pattern (one FVC image each per exposure).
    #[arg(long, default_value_t = 36, value_parser = args::positive_count::<usize>)]
    pub(crate) poses: usize,
    /// FVC exposures per pose.
    #[arg(long, default_value_t = 1, value_parser = args::positive_count::<usize>)]
    pub(crate) exposures: usize,
    /// FVC exposure plus readout, s.
    #[arg(long, default_value_t = 2.0, value_parser = args::positive_seconds)]
    pub(crate) fvc_time_s: f64,
    /// Simulation: electrons per second from one back-lit fibre (fiducials get 4x). Default:
    /// the world's, as `tessera reconfigure` (adversarial: DESI's 10,000 through the twin's
    /// true camera; ideal: 100,000 through the metrology's model).
    #[arg(long, value_parser = args::positive_f64)]
    pub(crate) fibre_flux: Option<f64>,
    /// Tag of the new calibration version.
    #[arg(long)]
    pub(crate) tag: Option<String>,
    /// Note kept with the new version.
    #[arg(long, default_value = "")]
    pub(crate) note: String,
    /// Write the version without making it the robots' current calibration.
    #[arg(long)]
    pub(crate) no_current: bool,
    /// Fit and report, write nothing to the database.
    #[arg(long)]
    pub(crate) dry_run: bool,
    /// Twin only: also print each parameter's fit error against the twin's truth (read
    /// through its oracle, for the report; the fit never sees it).
    #[arg(long)]
    pub(crate) truth: bool,
    /// Online refinement instead of a campaign: refit every robot from the moves its
    /// reconfigurations logged since its current calibration (`tessera reconfigure --db`),
    /// no robot moves and no bus is opened. The new version's provenance is `history`;
    /// robots whose fit fails are flagged for a campaign.
    #[arg(long)]
    pub(crate) from_history: bool,
}

struct Bars {
    bar: ProgressBar,
    start: Instant,
}

impl CampaignProgress for Bars {
    fn phase(&mut self, step: usize, steps: usize, phase: &str) {
        self.bar.set_message(format!(
            "pose {} of {steps}: {phase} ({:.1} s wall)",
            (step + 1).min(steps),
            self.start.elapsed().as_secs_f64()
        ));
        self.bar.tick();
    }
    fn stop_requested(&mut self) -> bool {
        crate::interrupt::requested().is_some()
    }
}

/// The camera of the simulated plane: the reconfiguration loop's for the world (its own
/// noise seed), with the command's flux.
fn camera(a: &CalibrateArgs, layout: &tessera_geometry::Layout) -> FvcModel {
    let mut camera = FvcModel::for_world(layout, a.bus.seed ^ 0xCA1B_0000, a.bus.world);
    camera.set_fibre_flux(
        a.fibre_flux
            .unwrap_or_else(|| tessera_host::reconfig::default_fibre_flux(a.bus.world)),
    );
    camera
}

/// What `tessera reconfigure --db` takes from the robot database for the loop.
pub(crate) struct FromDatabase {
    /// Fixed obstacles (disabled, offline).
    pub(crate) fixed: Vec<bool>,
    /// Fitted gear scales.
    pub(crate) gear_scale: Vec<[f64; 2]>,
    /// The backlash compensation written to every robot at commissioning, deg (`None`: not
    /// written, the robots keep theirs), for the move history.
    pub(crate) compensation: Option<Vec<[f64; 2]>>,
}

/// `tessera reconfigure --db PATH`: commissions the twin with each robot's fitted backlash,
/// puts every current calibration into the host's model and takes the targets away from
/// robots that may not have one (disabled, offline, broken fibre).
pub(crate) fn use_database(
    path: &std::path::Path,
    bus: &BusArgs,
    simulated: &Simulated,
    fp: &mut tessera_host::fleet::FocalPlane,
    targets: &mut [Option<tessera_geometry::Point2>],
) -> Result<FromDatabase> {
    let db = RobotDb::open(Some(path), &fp.layout)?;
    let fixed = db.fixed();
    let mut written = None;
    if let Simulated::Twin(t) = simulated {
        let catalogue = bus
            .backlash_comp_deg
            .map_or(t.nominal_backlash_deg, |b| [b, b]);
        let compensation = db.compensation(catalogue);
        commission_with(fp, &compensation, &fixed);
        written = Some(compensation);
    } else {
        println!(
            "robot database: the robots keep the backlash compensation they have (it is written \
             at commissioning, before the datum; a compensation changed after it would move the \
             joint frame)"
        );
    }
    let fitted = db.apply(&mut fp.layout);
    let mut untargeted = 0;
    for (rec, t) in db.records.iter().zip(targets.iter_mut()) {
        if !rec.state.takes_targets() && t.is_some() {
            *t = None;
            untargeted += 1;
        }
    }
    println!(
        "robot database {}: {fitted} robots with a fitted calibration (the rest nominal), {} \
         fixed obstacles, {untargeted} targets dropped for robots that may not take one",
        path.display(),
        fixed.iter().filter(|f| **f).count()
    );
    Ok(FromDatabase {
        fixed,
        gear_scale: db.gear_scale(),
        compensation: written,
    })
}

/// `tessera calibrate --from-history`: the refinement alone, on the database only.
fn run_from_history(a: &CalibrateArgs) -> Result<()> {
    let layout = a.bus.layout.build()?;
    let mut db = RobotDb::open(a.db.as_deref(), &layout)?;
    let opts = refine::RefineOptions {
        tag: a.tag.as_deref(),
        note: &a.note,
        no_current: a.no_current,
        dry_run: a.dry_run,
    };
    let out = refine::refine(
        &mut db.store,
        layout.robots.len(),
        &tessera_calibration::HistoryConfig::default(),
        &opts,
    )?;
    refine::print(&out, &opts);
    Ok(())
}

/// Runs `tessera calibrate`.
pub(crate) fn run(a: CalibrateArgs) -> Result<()> {
    if a.from_history {
        return run_from_history(&a);
    }
    if a.bus.bus != "sim" && a.bus.bus != "twin" {
        bail!(
            "calibrate needs a Fiber View Camera: only the simulated focal planes have one today \
             (--bus twin, the default, or --bus sim)"
        );
    }
    let wall = Instant::now();
    let layout = a.bus.layout.build()?;
    let db = RobotDb::open(a.db.as_deref(), &layout)?;
    let fixed = db.fixed();
    let (simulated, mut fp) = a.bus.open(false)?;
    let mut commissioned = vec![true; layout.robots.len()];
    if let (Simulated::Twin(t), false) = (&simulated, a.bus.first_boot) {
        let catalogue = a
            .bus
            .backlash_comp_deg
            .map_or(t.nominal_backlash_deg, |b| [b, b]);
        let rep = commission_with(&mut fp, &db.compensation(catalogue), &fixed);
        for (r, res) in &rep.robots {
            commissioned[*r] = res.is_ok();
        }
    }
    let fitted_before = db.apply(&mut fp.layout);
    let in_force = plane::compensation_in_force(&mut fp);
    let robots = CampaignRobots {
        calibrate: (0..layout.robots.len())
            .map(|r| {
                db.records[r].state.takes_targets() && commissioned[r] && in_force[r].is_some()
            })
            .collect(),
        fixed: fixed.clone(),
        compensation_deg: in_force.iter().map(|c| c.unwrap_or([0.0; 2])).collect(),
    };
    let cfg = CampaignConfig {
        pattern: PatternConfig {
            poses: a.poses,
            ..PatternConfig::default()
        },
        exposures: a.exposures,
        fvc_time_s: a.fvc_time_s,
        ..CampaignConfig::default()
    };
    println!(
        "{}: {} robots, {} to calibrate ({} fixed obstacles), prior: {} robots with a fitted \
         calibration, {} poses x {} exposure(s)",
        layout.name,
        layout.robots.len(),
        robots.calibrate.iter().filter(|c| **c).count(),
        fixed.iter().filter(|f| **f).count(),
        fitted_before,
        a.poses,
        a.exposures
    );
    let fvc_model = camera(&a, &layout);
    let mut sim_fvc;
    let mut twin_fvc;
    let fvc: &mut dyn FiberViewCamera = match &simulated {
        Simulated::Sim(sim) => {
            sim_fvc = SimFvc {
                plane: sim,
                camera: fvc_model,
            };
            &mut sim_fvc
        }
        Simulated::Twin(t) => {
            twin_fvc = TwinFvc {
                plane: std::sync::Arc::clone(&t.plane),
                camera: fvc_model,
            };
            &mut twin_fvc
        }
        Simulated::None => bail!("no simulated plane"),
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
    let guard = crate::interrupt::stoppable("calibrate");
    let report = run_campaign(&mut fp, fvc, &robots, &cfg, &mut progress)?;
    drop(guard);
    progress.bar.finish_and_clear();
    print_report(&report);
    if let (true, Simulated::Twin(t)) = (a.truth, &simulated) {
        truth::print(t, &report, &robots.compensation_deg);
    }
    if report.stopped {
        crate::interrupt::stop_if_requested(&mut fp)?;
    }
    if a.dry_run {
        println!("--dry-run: nothing written");
    } else {
        write(db, &a, &report, &robots)?;
    }
    println!("({:.1} s wall)", wall.elapsed().as_secs_f64());
    Ok(())
}

fn print_report(rep: &CampaignReport) {
    let t = rep.time;
    println!(
        "campaign: {} poses, {} images ({} refused by the measurement); {} robots fitted, {} failed",
        rep.steps.len(),
        rep.images,
        rep.failed_images.len(),
        rep.fitted(),
        rep.failures().len()
    );
    println!(
        "time: {:.1} s = planning {:.1} + upload {:.1} + motion {:.1} + FVC {:.1} + processing {:.1} \
         (bus and camera simulated; planning and processing this machine's CPU)",
        t.total_s(),
        t.planning_s,
        t.upload_s,
        t.motion_s,
        t.fvc_s,
        t.processing_s
    );
    let fits: Vec<&tessera_calibration::RobotFit> = rep
        .robots
        .iter()
        .filter_map(|o| match o {
            RobotOutcome::Fitted(f) => Some(f.as_ref()),
            _ => None,
        })
        .collect();
    if !fits.is_empty() {
        let median = |i: usize| {
            let mut v: Vec<f64> = fits.iter().filter_map(|f| f.sigma[i]).collect();
            v.sort_by(f64::total_cmp);
            v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
        };
        let mut rms: Vec<f64> = fits.iter().map(|f| f.rms_um).collect();
        rms.sort_by(f64::total_cmp);
        println!(
            "fits: residual median {:.2} um (worst {:.2}); median 1-sigma: centre {:.2} um, arms \
             {:.2} / {:.2} um, zeros {:.4} / {:.4} deg, play {:.4} / {:.4} deg, gear scale {:.0} / \
             {:.0} ppm; {} points rejected",
            rms[rms.len() / 2],
            rms[rms.len() - 1],
            median(0) * 1e3,
            median(2) * 1e3,
            median(3) * 1e3,
            median(4),
            median(5),
            median(8),
            median(9),
            median(6) * 1e6,
            median(7) * 1e6,
            fits.iter().map(|f| f.rejected.len()).sum::<usize>()
        );
    }
    let f = rep.failures();
    for (r, stage, why) in f.iter().take(20) {
        println!("  robot {r} failed at {stage}: {why}");
    }
    if f.len() > 20 {
        println!("  ... {} more", f.len() - 20);
    }
}

/// The new version (fitted robots) and the flags (failed robots).
fn write(
    mut db: RobotDb,
    a: &CalibrateArgs,
    rep: &CampaignReport,
    robots: &CampaignRobots,
) -> Result<()> {
    let rows: Vec<(usize, tessera_store::Calibration)> = rep
        .robots
        .iter()
        .enumerate()
        .filter_map(|(r, o)| match o {
            RobotOutcome::Fitted(f) => Some((
                r,
                tessera_calibration::to_calibration(f, robots.compensation_deg[r]),
            )),
            _ => None,
        })
        .collect();
    let now = Timestamp::now();
    let provenance = format!(
        "campaign: {} poses, {} images, {} fitted of {}; bus {} seed {}{}",
        rep.steps.len(),
        rep.images,
        rows.len(),
        robots.calibrate.iter().filter(|c| **c).count(),
        a.bus.bus,
        a.bus.seed,
        if a.bus.bus == "twin" {
            format!(", {} world", a.bus.world)
        } else {
            String::new()
        }
    );
    if !rows.is_empty() {
        let v = db.store.add_calibration_version(
            &NewVersion {
                created: now,
                provenance,
                tag: a.tag.clone(),
                note: a.note.clone(),
            },
            &rows,
            !a.no_current,
        )?;
        println!(
            "wrote calibration {v}{} for {} robots{}",
            a.tag.as_ref().map_or(String::new(), |t| format!(" `{t}`")),
            rows.len(),
            if a.no_current {
                " (not made current: --no-current)"
            } else {
                ", now their current calibration"
            }
        );
    }
    for (r, stage, why) in rep.failures() {
        db.store
            .flag_for_campaign(&[r], &format!("calibration failed at {stage}: {why}"), now)?;
    }
    if !rep.failures().is_empty() {
        println!(
            "{} robots flagged for a campaign (`tessera db robots list --needs-campaign`)",
            rep.failures().len()
        );
    }
    Ok(())
}
