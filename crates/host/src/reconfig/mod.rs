//! The reconfiguration loop (the main job):
//!
//! ```text
//! targets -> inverse kinematics (host calibration) -> plan (tessera-planner) -> upload
//!   -> synchronised start -> wait -> FVC exposure -> measurement (tessera-metrology)
//!   -> joint estimate of the turbulence and of every fibre (all images so far)
//!   -> correction moves (verified; wraps across the alpha range end planned) -> exposure -> ...
//!      until every fibre is within tolerance or the correction limit
//! ```
//!
//! Robots that cannot take part (no answer, fault, unreachable target, blocked by the planner,
//! collision, not found in the image) are reported with the reason; the rest proceed. The
//! timeline counts, per iteration: planning (host CPU), upload (bus time, longest segment),
//! motion (bus clock from the start to the last robot idle, longest segment), exposure and
//! readout (camera), processing (host CPU: measurement, estimate and corrections).
//!
//! Where each fibre is comes from [`estimate::Estimator`]: every image is kept, and each
//! exposure's dome turbulence is fitted from the fiducials and from the robots themselves
//! (whose moves between images are known), as DESI does (see the module). Corrections aim the
//! estimated position at the target through the host's working model
//! ([`correct::learn_offset`]).

mod camera;
pub mod correct;
pub mod estimate;
mod execute;
pub mod field;
mod moves;
mod observe;
pub mod report;
pub mod targets;

use std::time::Instant;

use tessera_geometry::Point2;
use tessera_metrology::MetrologyError;
use tessera_metrology::pipeline::MeasureConfig;
use tessera_planner::{PlannerConfig, RobotStatus as PlanStatus, plan};

pub use camera::{
    DESI_FIBRE_FLUX_E_PER_S, FiberViewCamera, FvcModel, LOOP_FIBRE_FLUX_E_PER_S,
    LOOP_FIDUCIAL_FLUX_E_PER_S, SimFvc, TwinFvc, default_fibre_flux,
};
pub use correct::CorrectionConfig;
pub use estimate::EstimatorConfig;
use execute::{Loop, moves};
use observe::stats;
pub use report::{Accuracy, Failure, IterationReport, ReconfigReport, RobotPose, TimeSplit};

use crate::fleet::FocalPlane;

/// Settings of the loop.
#[derive(Debug, Clone)]
pub struct ReconfigConfig {
    /// Tolerance on the fibre position, um (paper: 5 um).
    pub tolerance_um: f64,
    /// Correction iterations after the blind move (SDSS-V stops after 2).
    pub max_corrections: usize,
    /// Exposure plus readout of one FVC image, s. ASSUMPTION (PARAMETERS.md): ~2 s.
    pub fvc_time_s: f64,
    /// FVC exposures per iteration (each costs `fvc_time_s`; each is one more image for the
    /// estimator, with its own turbulence). Default 2: the dome turbulence (4 um per axis) is
    /// independent between exposures, so a second image halves its variance in the estimate;
    /// on the twin's module (10 seeds) this takes the final fraction within 5 um from 87.5 %
    /// to 99.5 % (BENCHMARKS.md, "Host") for 4 s more per iteration.
    pub exposures: usize,
    /// FVC exposures of the image after the last correction. That image only measures (no
    /// move follows it), so its noise affects the report, not the fibres. Default 1.
    pub final_exposures: usize,
    /// Planner settings.
    pub planner: PlannerConfig,
    /// Corrections.
    pub correction: CorrectionConfig,
    /// Measurement settings.
    pub measure: MeasureConfig,
    /// Where the fibres are: turbulence and position estimate.
    pub estimator: EstimatorConfig,
    /// Longest motion wait beyond the plan's duration, s.
    pub motion_margin_s: f64,
    /// Robots estimated farther than this from their target are corrected, um. Default 1 um:
    /// a correction costs a move error (~0.5 um, [`EstimatorConfig::move_sigma_um`]), so a
    /// smaller one gains nothing, and a robot left still is a better reference for the next
    /// image's turbulence fit.
    pub correct_above_um: f64,
    /// Last correction iteration allowed to wrap a robot across the alpha range end (a planned
    /// full-turn move of ~2-3 s that sets the iteration's motion time); later corrections take
    /// the short way to the range end. Default 1: the first correction, where every robot
    /// near the seam still has the blind move's tens of um to make up.
    pub last_wrap_iteration: usize,
    /// Plan and upload the blind move before the reconfiguration starts (while the previous
    /// field is still being observed: the robots hold still and the next targets are known),
    /// so the reconfiguration starts with the sync pulse. The paper: "the on-board firmware
    /// can store up to 50 pre-computed, collision-free trajectories per positioner, enabling
    /// the host software to pipeline target assignment and correction without additional
    /// communication overhead". The preload's time is reported apart from the total.
    pub preload_blind: bool,
    /// Robots that are fixed obstacles (the robot database's disabled and offline robots):
    /// never uploaded to, armed or started, and planned around at the pose they report.
    /// Empty: none.
    pub fixed: Vec<bool>,
    /// Per robot, joint motion per commanded motion (alpha, beta), from the calibration
    /// (`tessera_calibration`'s gear scale): the blind move's joint targets are divided by it,
    /// so the true joints land where the kinematics want them. Empty: 1 for every robot.
    pub gear_scale: Vec<[f64; 2]>,
}

impl ReconfigConfig {
    /// FVC exposures of iteration `k`'s image (0 = after the blind move): `final_exposures`
    /// after the last correction, else `exposures`; at least 1.
    pub fn exposures_at(&self, k: usize) -> usize {
        if k >= self.max_corrections {
            self.final_exposures.max(1)
        } else {
            self.exposures.max(1)
        }
    }
}

impl Default for ReconfigConfig {
    fn default() -> Self {
        Self {
            tolerance_um: 5.0,
            max_corrections: 2,
            fvc_time_s: 2.0,
            exposures: 2,
            final_exposures: 1,
            planner: PlannerConfig::default(),
            correction: CorrectionConfig::default(),
            measure: MeasureConfig::default(),
            estimator: EstimatorConfig::default(),
            motion_margin_s: 2.0,
            correct_above_um: 1.0,
            last_wrap_iteration: 1,
            preload_blind: true,
            fixed: Vec::new(),
            gear_scale: Vec::new(),
        }
    }
}

/// Why the loop could not run at all.
#[derive(Debug, thiserror::Error)]
pub enum ReconfigError {
    /// The target list does not match the layout.
    #[error("{0} targets for a layout of {1} robots")]
    TargetCount(usize, usize),
    /// The planner refused the request.
    #[error("planning failed: {0}")]
    Plan(#[from] tessera_planner::PlanError),
    /// The camera or measurement failed.
    #[error("FVC: {0}")]
    Fvc(#[from] MetrologyError),
    /// A stop was requested ([`FocalPlane::watch_stop_request`]) during iteration `.0`: the
    /// loop ended before its next move; the caller stops the robots.
    #[error("stopped on request during iteration {0}")]
    StopRequested(usize),
}

/// Progress of the loop's long phases.
pub trait LoopProgress {
    /// A phase started (`"plan"`, `"upload"`, `"move"`, `"expose"`, `"measure"`).
    fn phase(&mut self, iteration: usize, phase: &str);
}

/// No progress output.
pub struct Quiet;
impl LoopProgress for Quiet {
    fn phase(&mut self, _: usize, _: &str) {}
}

/// Runs the loop on `fp` with `targets` (one optional focal-plane target per robot).
pub fn reconfigure(
    fp: &mut FocalPlane,
    fvc: &mut dyn FiberViewCamera,
    targets: &[Option<Point2>],
    cfg: &ReconfigConfig,
    progress: &mut dyn LoopProgress,
) -> Result<ReconfigReport, ReconfigError> {
    let n = fp.layout.robots.len();
    let (mut lp, joint_targets) = Loop::open(fp, cfg, targets)?;
    let joint_targets = from_database(&mut lp, cfg, joint_targets);
    // The host's working model: the layout's calibration, with each robot's centre moved to
    // where the estimate says its fibre is (see `correct::learn_offset`).
    let mut model = lp.fp.layout.clone();
    let region: Vec<[f64; 2]> = model
        .robots
        .iter()
        .map(|r| r.calibration.centre_mm)
        .chain(model.fiducials.iter().map(|f| f.keepout.centre))
        .map(|p| [p.x_mm, p.y_mm])
        .collect();
    let mut est = estimate::Estimator::new(n, &region, cfg.estimator);
    // Blind move.
    progress.phase(0, "plan");
    let t_plan = Instant::now();
    let req = lp.blind_request(&joint_targets);
    let out = plan(&lp.fp.layout, &req, &cfg.planner)?;
    let planning_s = t_plan.elapsed().as_secs_f64();
    let before: Vec<usize> = lp.failures.keys().copied().collect();
    // A robot the planner could not take to its target still has its part of the plan (out of
    // its neighbours' way, or as far as it got): it runs, then the robot counts as failed.
    let up = lp.upload(&out.plan, 0, progress, 0);
    let preload = cfg.preload_blind.then_some(TimeSplit {
        planning_s,
        upload_s: up.upload_s,
        ..TimeSplit::default()
    });
    let m = lp.run(&out.plan, &up, progress, 0);
    if lp.fp.stop_requested() {
        return Err(ReconfigError::StopRequested(0));
    }
    for (r, s) in out.status.iter().enumerate() {
        if let PlanStatus::Blocked(why) = s
            && targets[r].is_some()
        {
            lp.fail(
                r,
                "plan",
                format!("planner could not reach the target: {why}"),
            );
        }
    }
    lp.forget_new_failures(&mut est, &before);
    let mut time = TimeSplit {
        planning_s: if preload.is_some() { 0.0 } else { planning_s },
        upload_s: if preload.is_some() { 0.0 } else { up.upload_s },
        motion_s: m.motion_s,
        fvc_s: fvc_s(cfg, 0, m.readback_s),
        processing_s: 0.0,
    };
    let mut moved_now = out.plan.trajectories.iter().filter(|t| moves(t)).count();
    let mut held_now = 0;
    let mut wraps_now = 0;
    let mut iterations = Vec::new();
    // A robot's first correction after the blind move starts from the blind move's end state
    // (a larger move error, `EstimatorConfig::first_move_sigma_um`).
    let mut corrected_once = vec![false; n];
    let mut k = 0;
    loop {
        let t_proc = Instant::now();
        let last = k >= cfg.max_corrections;
        let obs = lp.observe(fvc, &mut est, targets, k, progress)?;
        let to_correct = if last {
            Vec::new()
        } else {
            lp.corrections(&mut model, &obs, targets, k < cfg.last_wrap_iteration)
        };
        time.processing_s += (t_proc.elapsed().as_secs_f64() - obs.camera_s).max(0.0);
        let tol = cfg.tolerance_um;
        iterations.push(IterationReport {
            index: k,
            moved: moved_now,
            held: held_now,
            wraps: wraps_now,
            measured: Accuracy::of(&obs.estimated_err, tol),
            truth: stats(&obs.true_err, tol),
            measurement: stats(&obs.estimate_minus_true, tol),
            raw_measurement: stats(&obs.raw_minus_true, tol),
            turbulence_fit_rms_um: cfg.estimator.turbulence_fit.then_some(obs.fit.field_rms_um),
            estimator_iterations: obs.fit.iterations,
            time,
            residuals: obs.residuals,
            failures: lp.failures.len(),
            poses: RobotPose::all(&lp.current, &lp.last_dir, &obs.estimates),
        });
        if to_correct.is_empty() || last {
            break;
        }
        k += 1;
        if lp.fp.stop_requested() {
            return Err(ReconfigError::StopRequested(k));
        }
        progress.phase(k, "plan");
        let t_plan = Instant::now();
        let (cplan, held, wrapped) = lp.correction_moves(&model, &to_correct);
        held_now = held.len();
        wraps_now = wrapped;
        let planning_s = t_plan.elapsed().as_secs_f64();
        moved_now = cplan.trajectories.iter().filter(|t| moves(t)).count();
        let before: Vec<usize> = lp.failures.keys().copied().collect();
        let before_pose = lp.current.clone();
        let (upload_s, m) = lp.execute(
            &cplan,
            (k % usize::from(tessera_protocol::trajectory::TRAJECTORY_SLOTS)) as u8,
            progress,
            k,
        );
        for t in cplan.trajectories.iter().filter(|t| moves(t)) {
            let r = t.robot;
            let (Some(a), Some(b)) = (before_pose.get(r), lp.current.get(r)) else {
                continue;
            };
            let cal = lp.fp.layout.robots[r].calibration;
            let length_mm = cal.forward(*a).distance(cal.forward(*b));
            est.robot_moved(r, length_mm, !corrected_once[r]);
            corrected_once[r] = true;
        }
        lp.forget_new_failures(&mut est, &before);
        if lp.fp.stop_requested() {
            return Err(ReconfigError::StopRequested(k));
        }
        time = TimeSplit {
            planning_s,
            upload_s,
            motion_s: m.motion_s,
            fvc_s: fvc_s(cfg, k, m.readback_s),
            processing_s: 0.0,
        };
    }
    let targeted = targets.iter().filter(|t| t.is_some()).count();
    Ok(ReconfigReport {
        layout: lp.fp.layout.name.clone(),
        robots: n,
        targeted,
        tolerance_um: cfg.tolerance_um,
        preload,
        iterations,
        failures: lp.failures.into_values().collect(),
    })
}

/// The default exposures per image for `layout` under turbulence of correlation length
/// `correlation_mm`: 2 when the plane is less than 10 correlation lengths across (the shorter
/// side of its bounding box), else 1.
///
/// Why: each exposure's turbulence is fitted from the fiducials and the robots around each
/// fibre, within about a correlation length. On a plane only a few correlation lengths
/// across most fibres are that close to an edge, the fit is poorly pinned, and a second
/// exposure (independent turbulence) is what halves the error: on the twin's module (2
/// correlation lengths) it takes the final fraction within 5 um from 87.5 % to 99.5 %. On
/// MUST and WST (30-37 across) one exposure already gives 99.7 % (BENCHMARKS.md, "Host").
pub fn default_exposures(layout: &tessera_geometry::Layout, correlation_mm: f64) -> usize {
    let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
    for r in &layout.robots {
        let c = r.calibration.centre_mm;
        lo = [lo[0].min(c.x_mm), lo[1].min(c.y_mm)];
        hi = [hi[0].max(c.x_mm), hi[1].max(c.y_mm)];
    }
    let across_mm = (hi[0] - lo[0]).min(hi[1] - lo[1]).max(0.0);
    if across_mm < 10.0 * correlation_mm {
        2
    } else {
        1
    }
}

/// Exposure and readout of iteration `k`'s images, s. The positions are read back over the
/// bus while the first exposure runs (the robots are still); only a read-back longer than
/// that exposure adds to the time.
fn fvc_s(cfg: &ReconfigConfig, k: usize, readback_s: f64) -> f64 {
    cfg.fvc_time_s * cfg.exposures_at(k) as f64 + (readback_s - cfg.fvc_time_s).max(0.0)
}

/// One planned move of the whole plane to `targets`, without camera or corrections: how a
/// benchmark puts the plane in the previous field's configuration before a timed
/// reconfiguration (operations start from the last field, not from the datum pose).
#[derive(Debug, Clone, PartialEq)]
pub struct BlindMove {
    /// Robots that moved.
    pub moved: usize,
    /// Motion bus time, s (longest segment).
    pub motion_s: f64,
    /// Robots left out, with the reason.
    pub failures: Vec<Failure>,
}

/// Plans and executes one move of `fp` to `targets` (see [`BlindMove`]).
pub fn blind_move(
    fp: &mut FocalPlane,
    targets: &[Option<Point2>],
    cfg: &ReconfigConfig,
) -> Result<BlindMove, ReconfigError> {
    let (mut lp, joint_targets) = Loop::open(fp, cfg, targets)?;
    let joint_targets = from_database(&mut lp, cfg, joint_targets);
    let req = lp.blind_request(&joint_targets);
    let out = plan(&lp.fp.layout, &req, &cfg.planner)?;
    let (_, m) = lp.execute(&out.plan, 0, &mut Quiet, 0);
    if lp.fp.stop_requested() {
        return Err(ReconfigError::StopRequested(0));
    }
    Ok(BlindMove {
        moved: out.plan.trajectories.iter().filter(|t| moves(t)).count(),
        motion_s: m.motion_s,
        failures: lp.failures.into_values().collect(),
    })
}

/// What the robot database asks of the loop ([`ReconfigConfig::fixed`],
/// [`ReconfigConfig::gear_scale`]): fixed robots leave the loop before anything moves; every
/// joint target is divided by its axis's gear scale (kept inside the joint range).
fn from_database(
    lp: &mut Loop<'_>,
    cfg: &ReconfigConfig,
    mut joint_targets: Vec<Option<tessera_geometry::JointAngles>>,
) -> Vec<Option<tessera_geometry::JointAngles>> {
    for (r, fixed) in cfg.fixed.iter().enumerate() {
        if *fixed && r < joint_targets.len() {
            lp.fail(
                r,
                "database",
                "a fixed obstacle (disabled or offline in the robot database): not commanded"
                    .into(),
            );
            joint_targets[r] = None;
        }
    }
    let ranges = lp.fp.layout.instrument.joint_ranges;
    for (t, s) in joint_targets.iter_mut().zip(&cfg.gear_scale) {
        if let (Some(j), true) = (t.as_mut(), s.iter().all(|x| x.is_finite() && *x > 0.0)) {
            j.alpha_deg = (j.alpha_deg / s[0]).clamp(ranges.alpha_min_deg, ranges.alpha_max_deg);
            j.beta_deg = (j.beta_deg / s[1]).clamp(ranges.beta_min_deg, ranges.beta_max_deg);
        }
    }
    joint_targets
}

/// Emergency stop of the whole focal plane (for a Ctrl-C during a reconfiguration).
pub fn emergency_stop(fp: &mut FocalPlane) -> Vec<String> {
    fp.stop_all()
        .into_iter()
        .filter_map(|(r, res)| res.err().map(|e| format!("robot {r}: {e}")))
        .collect()
}
