//! Executing a plan: upload, synchronised start, watching the motion for collisions.

use std::collections::BTreeMap;
use std::sync::atomic::Ordering;
use std::time::Duration;

use tessera_geometry::{JointAngles, Neighbours};
use tessera_planner::{PlanRequest, WireGrid};
use tessera_protocol::{NodeId, Request};

use super::{Failure, LoopProgress, ReconfigConfig, ReconfigError, correct};
use crate::BusTime;
use crate::engine::{EventKind, RobotRef};
use crate::fleet::FocalPlane;

pub(super) fn moves(t: &tessera_planner::RobotTrajectory) -> bool {
    !t.alpha.waypoints.is_empty() || !t.beta.waypoints.is_empty()
}

/// Bus time since `t0` (one instant per segment), s: the longest segment's.
fn since(fp: &FocalPlane, t0: &[BusTime]) -> f64 {
    fp.fleet
        .segments
        .iter()
        .zip(t0)
        .map(|(e, t)| e.now().since(*t).as_secs_f64())
        .fold(0.0, f64::max)
}

/// Bus time of one executed plan, s (longest segment).
pub(super) struct Motion {
    /// From the synchronised start to the plan's end.
    pub(super) motion_s: f64,
    /// Checking every robot is idle and reading back its position afterwards.
    pub(super) readback_s: f64,
}

/// Trajectories stored on the robots, ready to start.
pub(super) struct Uploaded {
    /// Robots whose upload succeeded and that armed.
    pub(super) robots: Vec<usize>,
    /// The armed nodes of each segment.
    pub(super) armed: Vec<Vec<tessera_protocol::NodeId>>,
    /// Upload and arming bus time, s (longest segment).
    pub(super) upload_s: f64,
}

pub(super) struct Loop<'a> {
    pub(super) fp: &'a mut FocalPlane,
    pub(super) cfg: &'a ReconfigConfig,
    pub(super) failures: BTreeMap<usize, Failure>,
    pub(super) current: Vec<JointAngles>,
    pub(super) last_dir: Vec<[f64; 2]>,
    /// The layout's neighbour lists (computed once: the learned offsets of a few microns do
    /// not change who can touch whom at the lattice's spacing).
    pub(super) nb: Neighbours,
}

impl<'a> Loop<'a> {
    /// The loop on `fp` for `targets` (one per robot): reads where every robot is and solves
    /// each target's joint angles with the robot's calibration.
    pub(super) fn open(
        fp: &'a mut FocalPlane,
        cfg: &'a ReconfigConfig,
        targets: &[Option<tessera_geometry::Point2>],
    ) -> Result<(Self, Vec<Option<JointAngles>>), ReconfigError> {
        let n = fp.layout.robots.len();
        if targets.len() != n {
            return Err(ReconfigError::TargetCount(targets.len(), n));
        }
        let nb = fp.layout.neighbours();
        let mut lp = Loop {
            fp,
            cfg,
            failures: BTreeMap::new(),
            current: vec![JointAngles::default(); n],
            last_dir: vec![[0.0; 2]; n],
            nb,
        };
        lp.read_state();
        let joint_targets = lp.solve_targets(targets);
        Ok((lp, joint_targets))
    }

    /// The plan request of a move from where the robots are to `joint_targets`, robots out of
    /// the loop fixed.
    pub(super) fn blind_request(&self, joint_targets: &[Option<JointAngles>]) -> PlanRequest {
        let disabled = self.disabled();
        PlanRequest {
            current: self.current.clone(),
            targets: joint_targets
                .iter()
                .zip(&disabled)
                .map(|(t, d)| if *d { None } else { *t })
                .collect(),
            disabled,
        }
    }
}

impl Loop<'_> {
    pub(super) fn fail(&mut self, robot: usize, stage: &str, reason: String) {
        let node = self.fp.robot_ref(robot).map(|r| r.to_string());
        self.failures.entry(robot).or_insert(Failure {
            robot,
            node,
            stage: stage.into(),
            reason,
        });
    }

    pub(super) fn disabled(&self) -> Vec<bool> {
        (0..self.current.len())
            .map(|i| self.failures.contains_key(&i))
            .collect()
    }

    /// Uploads, starts and waits for `plan`'s moving robots; returns the upload time, s, and
    /// the motion.
    pub(super) fn execute(
        &mut self,
        plan: &tessera_planner::Plan,
        slot: u8,
        progress: &mut dyn LoopProgress,
        it: usize,
    ) -> (f64, Motion) {
        let up = self.upload(plan, slot, progress, it);
        let m = self.run(plan, &up, progress, it);
        (up.upload_s, m)
    }

    /// Stores `plan`'s moving robots' trajectories in trajectory `slot` of each robot. Nothing
    /// moves until [`Self::run`], so this can happen long before (a preload).
    pub(super) fn upload(
        &mut self,
        plan: &tessera_planner::Plan,
        slot: u8,
        progress: &mut dyn LoopProgress,
        it: usize,
    ) -> Uploaded {
        let grid = WireGrid::default();
        let mut ups = Vec::new();
        for t in &plan.trajectories {
            if !moves(t) || self.failures.contains_key(&t.robot) {
                continue;
            }
            match crate::fleet::trajectory::upload_of(t, slot, &grid) {
                Ok(u) => ups.push((t.robot, u)),
                Err(e) => self.fail(t.robot, "encode", e),
            }
        }
        progress.phase(it, "upload");
        let (res, seg) = self.fp.upload(&ups);
        let upload_s = seg.iter().map(|s| s.elapsed_s).fold(0.0, f64::max);
        let mut ok = Vec::new();
        for (r, res) in res {
            match res {
                Ok(()) => ok.push(r),
                Err(e) => self.fail(r, "upload", e.to_string()),
            }
        }
        // Armed right away: an armed robot waits for the sync start, so a preloaded plan is
        // ready to go the moment the reconfiguration starts.
        let t0: Vec<_> = self.fp.fleet.segments.iter().map(|e| e.now()).collect();
        let (answers, armed) = self.fp.arm(&ok, slot);
        let arm_s = since(self.fp, &t0);
        let mut robots = Vec::new();
        for (r, res) in answers {
            match res {
                Ok(()) => robots.push(r),
                Err(e) => self.fail(r, "arm", e.to_string()),
            }
        }
        Uploaded {
            robots,
            armed,
            upload_s: upload_s + arm_s,
        }
    }

    /// Starts the armed robots of `up` together (sync line or broadcast start), watches the
    /// motion for the plan's duration, then checks every robot is idle and reads back where it
    /// ended. Returns the motion time (from the start to the plan's end) and the time of the
    /// idle check and read-back, s (bus clock, longest segment): the robots are still by then,
    /// so that overlaps the FVC exposure that follows, and a robot still moving fails.
    pub(super) fn run(
        &mut self,
        plan: &tessera_planner::Plan,
        up: &Uploaded,
        progress: &mut dyn LoopProgress,
        it: usize,
    ) -> Motion {
        let ok = up.robots.clone();
        progress.phase(it, "move");
        let t0: Vec<_> = self.fp.fleet.segments.iter().map(|e| e.now()).collect();
        // No motion starts once a stop was requested (the caller stops the robots).
        let armed: &[Vec<NodeId>] = if self.fp.stop_requested() {
            &[]
        } else {
            &up.armed
        };
        for (r, res) in self.fp.start(armed) {
            if let Err(e) = res {
                self.fail(r, "start", e.to_string());
            }
        }
        // Until the plan's end counted from the start frame (its replies, if any, come in
        // while the robots move).
        let duration = plan.duration_s() + 0.01;
        self.watch_motion(&t0, duration);
        let motion_s = since(self.fp, &t0);
        let t1: Vec<_> = self.fp.fleet.segments.iter().map(|e| e.now()).collect();
        let idle = self
            .fp
            .wait_idle(Duration::from_secs_f64(self.cfg.motion_margin_s));
        for (r, res) in idle {
            if let Err(e) = res {
                self.fail(r, "move", e.to_string());
            }
        }
        // Where the firmware says every robot is now: a robot stopped because its neighbour
        // collided is short of its plan's end, and its next trajectory must start where it is
        // (the firmware refuses to arm one that does not).
        let firmware = self.fp.positions();
        let readback_s = since(self.fp, &t1);
        let finals = plan.final_poses();
        for r in ok {
            if self.failures.contains_key(&r) {
                continue;
            }
            if let (Some(c), Some(f)) = (self.current.get_mut(r), finals.get(r)) {
                *c = match firmware.get(&r) {
                    Some(Ok(j)) => *j,
                    _ => *f,
                };
            }
            if let Some(t) = plan.trajectories.get(r) {
                let d = correct::last_directions(t);
                if let Some(ld) = self.last_dir.get_mut(r) {
                    for k in 0..2 {
                        if d[k] != 0.0 {
                            ld[k] = d[k];
                        }
                    }
                }
            }
        }
        for (r, p) in firmware {
            if let Err(e) = p
                && !self.failures.contains_key(&r)
            {
                self.fail(r, "position", e.to_string());
            }
        }
        Motion {
            motion_s,
            readback_s,
        }
    }

    /// Lets every segment run until `duration` after `since` (its start), stopping a robot's same-segment neighbours at
    /// once when it reports a collision; collided robots are then failures.
    fn watch_motion(&mut self, since: &[BusTime], duration: f64) {
        let nb = &self.nb;
        let node_of: Vec<Option<RobotRef>> = (0..self.current.len())
            .map(|r| self.fp.robot_ref(r))
            .collect();
        let fp = &mut *self.fp;
        let stop = fp.stop_request();
        let stopped = || stop.as_ref().is_some_and(|f| f.load(Ordering::SeqCst));
        let robot_of: BTreeMap<RobotRef, usize> = node_of
            .iter()
            .enumerate()
            .filter_map(|(i, n)| n.map(|n| (n, i)))
            .collect();
        let hits = fp.fleet.each(|e| {
            let from = since
                .get(usize::from(e.segment))
                .copied()
                .unwrap_or(e.now());
            let end = from + Duration::from_secs_f64(duration);
            let mut hits = Vec::new();
            while e.now() < end && !stopped() {
                let step = (e.now() + Duration::from_millis(20)).min(end);
                let _ = e.wait_until(step);
                for ev in e.take_events() {
                    let (EventKind::Collision { .. } | EventKind::Fault { .. }, Some(who)) =
                        (&ev.kind, ev.robot)
                    else {
                        continue;
                    };
                    let Some(&r) = robot_of.get(&who) else {
                        continue;
                    };
                    let stops: Vec<(NodeId, Request)> = nb.robots[r]
                        .iter()
                        .filter_map(|&n| node_of[n].filter(|x| x.segment == e.segment))
                        .map(|x| (x.node, Request::Stop))
                        .collect();
                    let _ = e.request_many(&stops);
                    hits.push((
                        r,
                        format!("{} at {:.3} s", ev.kind, ev.time.as_secs_f64()),
                        stops.len(),
                    ));
                }
            }
            hits
        });
        for (r, what, stopped) in hits.into_iter().flatten() {
            self.fail(
                r,
                "move",
                format!("{what}; braked, {stopped} neighbours stopped"),
            );
        }
    }
}
