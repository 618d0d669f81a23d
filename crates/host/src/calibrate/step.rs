//! One step of a campaign: plan, verify, move, image, measure.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use tessera_calibration::Observation;
use tessera_geometry::{JointAngles, Point2};
use tessera_metrology::pipeline::{MeasureRequest, RobotStatus as SpotStatus, measure};
use tessera_planner::{
    Plan, PlanRequest, RobotStatus as PlanStatus, VerifyConfig, Waypoint, WireGrid, plan, verify,
};

use super::{
    CampaignConfig, CampaignError, CampaignProgress, CampaignReport, CampaignRobots, CampaignTime,
    StepRecord,
};
use crate::fleet::FocalPlane;
use crate::reconfig::FiberViewCamera;
use crate::reconfig::correct::last_directions;

/// Times the verifier may take robots out and the step be planned again.
const REPLANS: usize = 3;

/// Rest before a step's final approach, s (a few of the wire grid's ticks).
const APPROACH_DWELL_S: f64 = 0.05;

/// A campaign under way.
pub(super) struct Campaign<'a> {
    pub(super) fp: &'a mut FocalPlane,
    cfg: &'a CampaignConfig,
    robots: &'a CampaignRobots,
    /// Where every robot stands (commanded and read back), deg.
    current: Vec<JointAngles>,
    /// Whether each axis last moved in the positive direction.
    positive: Vec<[bool; 2]>,
    /// Robots out of the campaign: stage and reason.
    out: BTreeMap<usize, (String, String)>,
}

impl<'a> Campaign<'a> {
    /// Reads where every robot stands. One that does not answer is taken as folded at its
    /// datum alpha, as commissioning takes a robot that knows nothing (as delivered and as
    /// parked), and is held still; the datum leaves both axes having moved positive (its
    /// back-off).
    pub(super) fn open(
        fp: &'a mut FocalPlane,
        robots: &'a CampaignRobots,
        cfg: &'a CampaignConfig,
    ) -> Self {
        let n = fp.layout.robots.len();
        let ranges = fp.layout.instrument.joint_ranges;
        let folded = JointAngles::new(ranges.alpha_min_deg, ranges.beta_max_deg);
        let mut current = vec![folded; n];
        let mut out = BTreeMap::new();
        let pos = fp.positions();
        for (r, c) in current.iter_mut().enumerate() {
            if robots.fixed[r] {
                if let Some(Ok(j)) = pos.get(&r) {
                    *c = *j;
                }
                continue;
            }
            match pos.get(&r) {
                Some(Ok(j)) => *c = *j,
                Some(Err(e)) => {
                    out.insert(r, ("position".into(), e.to_string()));
                }
                None => {
                    out.insert(r, ("position".into(), "no bus address".into()));
                }
            }
        }
        Self {
            fp,
            cfg,
            robots,
            current,
            positive: vec![[true, true]; n],
            out,
        }
    }

    /// Why robot `r` is out of the campaign, if it is.
    pub(super) fn failure(&self, r: usize) -> Option<(String, String)> {
        self.out.get(&r).cloned()
    }

    fn fail(&mut self, r: usize, stage: &str, reason: String) {
        if self.robots.calibrate[r] {
            self.out.entry(r).or_insert((stage.into(), reason));
        }
    }

    fn disabled(&self) -> Vec<bool> {
        (0..self.current.len())
            .map(|r| self.robots.fixed[r] || self.out.contains_key(&r))
            .collect()
    }

    /// Plans the move of every robot still in to `pose` (to its pre-approach pose, then the
    /// common final approach: [`super::pattern`]), on the wire grid, and verifies it from
    /// where the robots stand; robots the verifier names are taken out and the step planned
    /// again.
    fn verified_plan(
        &mut self,
        k: usize,
        pose: JointAngles,
    ) -> Result<(Plan, Vec<PlanStatus>), CampaignError> {
        let grid = WireGrid::default();
        for _ in 0..=REPLANS {
            let disabled = self.disabled();
            let pre = self.cfg.pattern.pre_approach(k, pose);
            let targets: Vec<Option<JointAngles>> = (0..self.current.len())
                .map(|r| (self.robots.calibrate[r] && !disabled[r]).then_some(pre))
                .collect();
            let req = PlanRequest {
                current: self.current.clone(),
                targets,
                disabled: disabled.clone(),
            };
            let out = plan(&self.fp.layout, &req, &self.cfg.planner)
                .map_err(|source| CampaignError::Plan { step: k, source })?;
            let mut p = out.plan;
            self.append_approach(&mut p, &out.status, pose);
            let p = p.quantize(&grid);
            let rep = verify(
                &self.fp.layout,
                &p,
                &self.current,
                &disabled,
                &VerifyConfig::default(),
            );
            if rep.is_clean() {
                return Ok((p, out.status));
            }
            let moving = disabled.iter().filter(|d| !**d).count();
            let involved = rep.robots_involved();
            if 4 * involved.len() > moving {
                // Not a robot's trouble: the step itself is wrong.
                return Err(CampaignError::Rejected {
                    step: k,
                    robots: involved.len(),
                    first: format!("{:?}", rep.findings.first()),
                });
            }
            let mut took_out = false;
            for f in &rep.findings {
                for r in f.robots() {
                    if !disabled[r] && self.robots.calibrate[r] {
                        self.fail(r, "verify", format!("step {k}: the verifier found {f:?}"));
                        took_out = true;
                    }
                }
            }
            if !took_out {
                break;
            }
        }
        // Nothing moves this step.
        Ok((Plan::hold(&self.current), Vec::new()))
    }

    /// Appends the final approach to `pose` after the plan's end to every robot that reached
    /// its pre-approach pose: all of them at once, so their arms stay translated copies.
    fn append_approach(&self, p: &mut Plan, status: &[PlanStatus], pose: JointAngles) {
        // Every axis rests for `APPROACH_DWELL_S` first, so the approach's velocity step is
        // from rest (the planner's own last segment may end at speed).
        let start = p.duration_s() + APPROACH_DWELL_S;
        let pat = &self.cfg.pattern;
        let end = start + pat.approach_deg / pat.approach_speed_deg_s;
        for tr in &mut p.trajectories {
            if !matches!(status.get(tr.robot), Some(PlanStatus::Reached)) {
                continue;
            }
            for (axis, to) in [
                (&mut tr.alpha, pose.alpha_deg),
                (&mut tr.beta, pose.beta_deg),
            ] {
                let from = axis.end_deg();
                axis.waypoints.push(Waypoint {
                    time_s: start,
                    angle_deg: from,
                });
                axis.waypoints.push(Waypoint {
                    time_s: end,
                    angle_deg: to,
                });
            }
        }
    }

    /// Uploads, starts and checks `p`; returns the robots that moved and the bus times.
    fn execute(
        &mut self,
        k: usize,
        p: &Plan,
        progress: &mut dyn CampaignProgress,
        steps: usize,
    ) -> (usize, f64, f64) {
        let grid = WireGrid::default();
        let slot = (k % usize::from(tessera_protocol::trajectory::TRAJECTORY_SLOTS)) as u8;
        let mut ups = Vec::new();
        for t in &p.trajectories {
            let moves = !t.alpha.waypoints.is_empty() || !t.beta.waypoints.is_empty();
            if !moves || self.robots.fixed[t.robot] {
                continue;
            }
            match crate::fleet::trajectory::upload_of(t, slot, &grid) {
                Ok(u) => ups.push((t.robot, u)),
                Err(e) => self.fail(t.robot, "encode", e),
            }
        }
        progress.phase(k, steps, "upload");
        self.fp.take_reports();
        let (mut earlier, seg) = self.fp.upload(&ups);
        let upload_s = seg.iter().map(|s| s.elapsed_s).fold(0.0, f64::max);
        let ok: Vec<usize> = earlier
            .iter()
            .filter(|(_, r)| r.is_ok())
            .map(|(r, _)| *r)
            .collect();
        progress.phase(k, steps, "move");
        let t0 = self.fp.now();
        for (r, res) in self.fp.arm_and_start(&ok, slot) {
            if res.is_err() || !earlier.contains_key(&r) {
                earlier.insert(r, res);
            }
        }
        let asked: BTreeMap<usize, Option<JointAngles>> = ups
            .iter()
            .filter_map(|(r, _)| p.trajectories.get(*r).map(|t| (*r, Some(t.end()))))
            .collect();
        let wait = Duration::from_secs_f64(p.duration_s() + self.cfg.motion_margin_s);
        let rep = self.fp.finish_motion(&asked, &earlier, wait);
        let motion_s = self.fp.now().since(t0).as_secs_f64();
        let mut moved = 0;
        for (r, m) in &rep.robots {
            if !m.ok() {
                let why: Vec<String> = m.problems.iter().map(ToString::to_string).collect();
                self.fail(*r, "move", format!("step {k}: {}", why.join("; ")));
                continue;
            }
            if !m.asked {
                continue;
            }
            moved += 1;
            if let Some(j) = m.position {
                self.current[*r] = j;
            }
            if let Some(t) = p.trajectories.get(*r) {
                let d = last_directions(t);
                for (pos, d) in self.positive[*r].iter_mut().zip(d) {
                    if d != 0.0 {
                        *pos = d > 0.0;
                    }
                }
            }
        }
        (moved, upload_s, motion_s)
    }

    /// Exposes and measures the images of step `k`; adds each robot's observations.
    fn image(
        &mut self,
        k: usize,
        fvc: &mut dyn FiberViewCamera,
        report: &mut CampaignReport,
        progress: &mut dyn CampaignProgress,
        steps: usize,
    ) -> (usize, f64) {
        let t = Instant::now();
        let layout = &self.fp.layout;
        let expected: Vec<Point2> = (0..self.current.len())
            .map(|r| layout.robots[r].calibration.forward(self.current[r]))
            .collect();
        let mut measured = 0;
        let mut camera_s = 0.0;
        let request =
            match MeasureRequest::from_layout(layout, Some(&expected), Some(&self.current)) {
                Ok(q) => q,
                Err(e) => {
                    report.failed_images.push((report.images, e.to_string()));
                    return (0, 0.0);
                }
            };
        for _ in 0..self.cfg.exposures {
            progress.phase(k, steps, "expose");
            let index = report.images;
            report.images += 1;
            let t_cam = Instant::now();
            let image = fvc.expose(index as u64);
            camera_s += t_cam.elapsed().as_secs_f64();
            let m = match image.and_then(|i| measure(&i, fvc.model(), &request, &self.cfg.measure))
            {
                Ok(m) => m,
                Err(e) => {
                    report.failed_images.push((index, e.to_string()));
                    continue;
                }
            };
            for rm in &m.robots {
                let r = rm.robot;
                if !self.robots.calibrate[r] || self.out.contains_key(&r) {
                    continue;
                }
                let (Some(p), SpotStatus::Measured) = (rm.position_mm, rm.status) else {
                    continue;
                };
                report.observations[r].push((
                    k,
                    Observation {
                        commanded: self.current[r],
                        positive: self.positive[r],
                        measured_mm: p,
                        sigma_mm: rm.sigma_mm.unwrap_or(0.002),
                    },
                ));
                measured += 1;
            }
        }
        // The camera's rendering is the simulation's time, not the host's processing.
        (measured, (t.elapsed().as_secs_f64() - camera_s).max(0.0))
    }

    /// Step `k` of `steps`: every robot still in to `pose`, then the step's images.
    pub(super) fn step(
        &mut self,
        k: usize,
        steps: usize,
        pose: JointAngles,
        fvc: &mut dyn FiberViewCamera,
        report: &mut CampaignReport,
        progress: &mut dyn CampaignProgress,
    ) -> Result<StepRecord, CampaignError> {
        progress.phase(k, steps, "plan");
        let t_plan = Instant::now();
        let (p, status) = self.verified_plan(k, pose)?;
        let planning_s = t_plan.elapsed().as_secs_f64();
        let (moved, upload_s, motion_s) = self.execute(k, &p, progress, steps);
        for (r, s) in status.iter().enumerate() {
            if let PlanStatus::Blocked(why) = s {
                self.fail(
                    r,
                    "plan",
                    format!("step {k}: the planner could not reach the pose: {why:?}"),
                );
            }
        }
        let (measured, processing_s) = self.image(k, fvc, report, progress, steps);
        Ok(StepRecord {
            index: k,
            pose,
            moved,
            measured,
            time: CampaignTime {
                planning_s,
                upload_s,
                motion_s,
                fvc_s: self.cfg.fvc_time_s * self.cfg.exposures as f64,
                processing_s,
            },
        })
    }
}
