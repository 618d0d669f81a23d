//! The calibration campaign: every robot through a pattern of poses in parallel, the Fiber
//! View Camera imaging each step, and each robot's calibration fitted from what the camera
//! saw ([`tessera_calibration::fit_robot`]).
//!
//! ```text
//! pose k of the pattern (the same joint angles for every robot)
//!   -> plan from where the robots stand (tessera-planner) -> independent verifier
//!   -> upload, synchronised start, end-of-motion check of every robot (collisions, faults,
//!      read-back pose)
//!   -> FVC exposure(s) -> measurement (tessera-metrology): one observation per robot
//!      (commanded joints, the direction each axis last moved, measured fibre position)
//! after the last pose: per robot, nonlinear least squares with outlier rejection
//! ```
//!
//! Only what a real focal plane offers is used: the CAN replies (read-back joints, status,
//! collision reports) and the camera's pixels through the same measurement the
//! reconfiguration loop runs. The poses' approach directions are known from the planned
//! trajectories (each axis's last motion), which is what makes the gear play observable: the
//! pattern ([`pattern`]) approaches every angle range from both sides.
//!
//! A robot that fails anywhere (plan blocked, verifier finding, collision, fault, off its
//! pose, not found in the images, a fit that fails its checks) is reported with the stage
//! and the reason, is held still for the rest of the campaign, and gets no calibration: the
//! command flags it in the robot database instead of keeping a doubtful fit.
//!
//! The time counted is the reconfiguration loop's: bus time of uploads and motions (longest
//! segment), the FVC's exposure and readout per image, and the host's CPU time for planning,
//! measurement and fitting.

pub mod backlash;
pub mod pattern;
mod step;

use std::time::Instant;

use tessera_calibration::{FitConfig, Observation, RobotFit, RobotModel, fit_robot};
use tessera_geometry::JointAngles;
use tessera_metrology::pipeline::MeasureConfig;
use tessera_planner::PlannerConfig;

pub use backlash::{PerRobotResult, read_backlash_compensation, write_backlash_compensation};
pub use pattern::PatternConfig;

use crate::fleet::FocalPlane;
use crate::reconfig::FiberViewCamera;

/// Settings of a campaign.
#[derive(Debug, Clone)]
pub struct CampaignConfig {
    /// The poses.
    pub pattern: PatternConfig,
    /// FVC exposures per pose. Default 1: each exposure has its own dome turbulence, so more
    /// poses beat more exposures of one pose (they also spread the poses the fit sees).
    pub exposures: usize,
    /// Exposure plus readout of one image, s (PARAMETERS.md ASSUMPTION: ~2 s).
    pub fvc_time_s: f64,
    /// Planner settings.
    pub planner: PlannerConfig,
    /// Measurement settings.
    pub measure: MeasureConfig,
    /// Fit settings.
    pub fit: FitConfig,
    /// Longest wait for the robots to be idle beyond a plan's duration, s.
    pub motion_margin_s: f64,
}

impl Default for CampaignConfig {
    fn default() -> Self {
        Self {
            pattern: PatternConfig::default(),
            exposures: 1,
            fvc_time_s: 2.0,
            planner: PlannerConfig::default(),
            measure: MeasureConfig::default(),
            fit: FitConfig::default(),
            motion_margin_s: 5.0,
        }
    }
}

/// Which robots take part, and how the firmware compensates their play meanwhile.
#[derive(Debug, Clone, PartialEq)]
pub struct CampaignRobots {
    /// Per robot: moved through the pattern and fitted.
    pub calibrate: Vec<bool>,
    /// Per robot: a fixed obstacle, never commanded (disabled or offline).
    pub fixed: Vec<bool>,
    /// Per robot: the backlash compensation (alpha, beta) its firmware applies during the
    /// campaign, deg. The fitted play is measured against it
    /// ([`tessera_calibration::to_calibration`]).
    pub compensation_deg: Vec<[f64; 2]>,
}

impl CampaignRobots {
    /// Every robot of a plane of `n` takes part, with the same compensation.
    pub fn all(n: usize, compensation_deg: [f64; 2]) -> Self {
        Self {
            calibrate: vec![true; n],
            fixed: vec![false; n],
            compensation_deg: vec![compensation_deg; n],
        }
    }
}

/// What became of one robot.
#[derive(Debug, Clone, PartialEq)]
pub enum RobotOutcome {
    /// Its fit.
    Fitted(Box<RobotFit>),
    /// It failed: the stage (`plan`, `verify`, `move`, `measure`, `fit`, ...) and why.
    Failed {
        /// Where.
        stage: String,
        /// Why.
        reason: String,
    },
    /// It did not take part.
    NotCalibrated,
}

/// Where the campaign's time went, s.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CampaignTime {
    /// Planning and verification (host CPU, this machine's wall clock).
    pub planning_s: f64,
    /// Upload and arming (bus time, longest segment).
    pub upload_s: f64,
    /// From the synchronised start to every robot idle and read back (bus time).
    pub motion_s: f64,
    /// FVC exposures and readouts.
    pub fvc_s: f64,
    /// Measurement and fitting (host CPU, wall clock).
    pub processing_s: f64,
}

impl CampaignTime {
    /// Everything, one after the other (as the campaign runs), s.
    pub fn total_s(&self) -> f64 {
        self.planning_s + self.upload_s + self.motion_s + self.fvc_s + self.processing_s
    }
}

/// One step of the campaign.
#[derive(Debug, Clone, PartialEq)]
pub struct StepRecord {
    /// Step number.
    pub index: usize,
    /// The pattern's pose.
    pub pose: JointAngles,
    /// Robots that moved.
    pub moved: usize,
    /// Observations the step's images gave.
    pub measured: usize,
    /// The step's times.
    pub time: CampaignTime,
}

/// Everything a campaign found.
#[derive(Debug, Clone, PartialEq)]
pub struct CampaignReport {
    /// Per robot.
    pub robots: Vec<RobotOutcome>,
    /// Per robot: `(step, observation)` of every image it was found in.
    pub observations: Vec<Vec<(usize, Observation)>>,
    /// Per step.
    pub steps: Vec<StepRecord>,
    /// Images taken.
    pub images: usize,
    /// Images the measurement refused: `(image, reason)`.
    pub failed_images: Vec<(usize, String)>,
    /// Totals.
    pub time: CampaignTime,
    /// The campaign was stopped before its last pose.
    pub stopped: bool,
}

impl CampaignReport {
    /// Robots fitted.
    pub fn fitted(&self) -> usize {
        self.robots
            .iter()
            .filter(|o| matches!(o, RobotOutcome::Fitted(_)))
            .count()
    }

    /// `(robot, stage, reason)` of every robot that failed.
    pub fn failures(&self) -> Vec<(usize, &str, &str)> {
        self.robots
            .iter()
            .enumerate()
            .filter_map(|(r, o)| match o {
                RobotOutcome::Failed { stage, reason } => {
                    Some((r, stage.as_str(), reason.as_str()))
                }
                _ => None,
            })
            .collect()
    }
}

/// Why a campaign could not run at all (a robot's own trouble is a [`RobotOutcome::Failed`]).
#[derive(Debug, thiserror::Error)]
pub enum CampaignError {
    /// The robot lists do not match the layout, or a setting is unusable.
    #[error("calibration campaign: {0}")]
    Input(String),
    /// The planner refused a step's request.
    #[error("planning step {step}: {source}")]
    Plan {
        /// The step.
        step: usize,
        /// Why.
        source: tessera_planner::PlanError,
    },
    /// The verifier rejected a step's plan for many robots at once: the pattern or a setting
    /// is wrong for this plane, not one robot.
    #[error("the verifier rejected step {step} for {robots} robots; first finding: {first}")]
    Rejected {
        /// The step.
        step: usize,
        /// Robots named.
        robots: usize,
        /// The first finding.
        first: String,
    },
}

/// Progress of a campaign, and the operator's stop.
pub trait CampaignProgress {
    /// Step `step` of `steps` entered `phase` (`plan`, `upload`, `move`, `expose`, `fit`).
    fn phase(&mut self, step: usize, steps: usize, phase: &str);
    /// Whether to stop before the next step (Ctrl-C); the robots already measured are fitted.
    fn stop_requested(&mut self) -> bool {
        false
    }
}

/// No progress output, no stop.
pub struct QuietCampaign;
impl CampaignProgress for QuietCampaign {
    fn phase(&mut self, _: usize, _: usize, _: &str) {}
}

/// Runs a campaign on `fp` (commissioned: every robot taking part has its datum) with the
/// camera `fvc`, then fits every robot that took part.
pub fn run_campaign(
    fp: &mut FocalPlane,
    fvc: &mut dyn FiberViewCamera,
    robots: &CampaignRobots,
    cfg: &CampaignConfig,
    progress: &mut dyn CampaignProgress,
) -> Result<CampaignReport, CampaignError> {
    let n = fp.layout.robots.len();
    for (what, len) in [
        ("calibrate", robots.calibrate.len()),
        ("fixed", robots.fixed.len()),
        ("compensation_deg", robots.compensation_deg.len()),
    ] {
        if len != n {
            return Err(CampaignError::Input(format!(
                "{len} entries in `{what}` for a layout of {n} robots"
            )));
        }
    }
    cfg.pattern.validate().map_err(CampaignError::Input)?;
    if !(cfg.fvc_time_s.is_finite() && cfg.fvc_time_s >= 0.0) || cfg.exposures == 0 {
        return Err(CampaignError::Input(format!(
            "fvc_time_s {} and exposures {} must be >= 0 and >= 1",
            cfg.fvc_time_s, cfg.exposures
        )));
    }
    let poses = cfg.pattern.poses();
    let mut c = step::Campaign::open(fp, robots, cfg);
    let mut report = CampaignReport {
        robots: vec![RobotOutcome::NotCalibrated; n],
        observations: vec![Vec::new(); n],
        steps: Vec::new(),
        images: 0,
        failed_images: Vec::new(),
        time: CampaignTime::default(),
        stopped: false,
    };
    for (k, pose) in poses.iter().enumerate() {
        if progress.stop_requested() {
            report.stopped = true;
            break;
        }
        let rec = c.step(k, poses.len(), *pose, fvc, &mut report, progress)?;
        add_time(&mut report.time, &rec.time);
        report.steps.push(rec);
    }
    progress.phase(poses.len(), poses.len(), "fit");
    let t_fit = Instant::now();
    for r in 0..n {
        if !robots.calibrate[r] {
            continue;
        }
        report.robots[r] = match c.failure(r) {
            Some((stage, reason)) => RobotOutcome::Failed { stage, reason },
            None => fit_one(
                &c.fp.layout.robots[r].calibration,
                &report.observations[r],
                cfg,
            ),
        };
    }
    report.time.processing_s += t_fit.elapsed().as_secs_f64();
    Ok(report)
}

fn fit_one(
    prior: &tessera_geometry::RobotCalibration,
    obs: &[(usize, Observation)],
    cfg: &CampaignConfig,
) -> RobotOutcome {
    let points: Vec<Observation> = obs.iter().map(|(_, o)| *o).collect();
    match fit_robot(&RobotModel::from_geometry(prior), &points, &cfg.fit) {
        Ok(f) => RobotOutcome::Fitted(Box::new(f)),
        Err(e) => RobotOutcome::Failed {
            stage: "fit".into(),
            reason: e.to_string(),
        },
    }
}

fn add_time(total: &mut CampaignTime, t: &CampaignTime) {
    total.planning_s += t.planning_s;
    total.upload_s += t.upload_s;
    total.motion_s += t.motion_s;
    total.fvc_s += t.fvc_s;
    total.processing_s += t.processing_s;
}
