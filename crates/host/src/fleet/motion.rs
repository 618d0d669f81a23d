//! What really happened in a motion: after every move (a played plan, a go-to, a datum) the
//! host collects the collision and fault reports that came in, each robot's status bits and
//! its read-back joint angles, and judges every robot it asked to move, and every robot that
//! reported a collision, on them.
//!
//! A robot is fine only when it answered, reported no collision or fault, has no collision,
//! fault or brake bit set, is not moving any more, and (where a pose was commanded) stands
//! within [`POSE_TOLERANCE_DEG`] of it. The firmware brakes an axis on a collision and
//! latches it (paper, "Collision detection"), so a collision that stopped a robot short shows
//! up three ways: the report, the brake bits, and a pose off its command.

use std::collections::BTreeMap;
use std::fmt;
use std::time::Duration;

use tessera_geometry::JointAngles;
use tessera_protocol::Status;

use super::{FocalPlane, MOVING, PerRobot};
use crate::engine::{Event, EventKind};

/// Largest difference between a commanded and a read-back joint angle of a robot that
/// completed its move, deg: 20 of the protocol's 0.0005 deg angle units
/// (`tessera_protocol::units::ANGLE_UNITS_PER_DEG`), room for rounding a plan to the wire grid
/// and the firmware's float position, far below a collision's stop (degrees short).
pub const POSE_TOLERANCE_DEG: f64 = 0.01;

/// Status bits that mean a robot did not end a motion well.
const BAD_BITS: Status = Status(
    Status::COLLISION_ALPHA.0
        | Status::COLLISION_BETA.0
        | Status::BRAKED_ALPHA.0
        | Status::BRAKED_BETA.0
        | Status::DATUM_FAULT_ALPHA.0
        | Status::DATUM_FAULT_BETA.0
        | Status::OVER_TEMPERATURE.0
        | Status::FLASH_FAULT.0,
);

/// One thing wrong with a robot after a motion.
#[derive(Debug, Clone, PartialEq)]
pub enum Problem {
    /// A command of the motion failed (upload, arm, start, go-to, datum): the message.
    Command(String),
    /// It reported a collision.
    Collided {
        /// Which axes braked (`alpha`, `beta`, `both`).
        axes: String,
        /// Commanded angle of the braked axis at detection, deg.
        at_deg: f64,
        /// Bus time of the report, s.
        time_s: f64,
    },
    /// It reported a fault.
    Fault(String),
    /// Collision, brake or fault bits are set at the end.
    Bits(Status),
    /// Still moving when the wait ended.
    StillMoving,
    /// Status or position could not be read back: the message.
    NoReadBack(String),
    /// It stands elsewhere than commanded.
    OffPose {
        /// Commanded, deg.
        commanded: JointAngles,
        /// Read back, deg.
        actual: JointAngles,
    },
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Command(m) => f.write_str(m),
            Self::Collided {
                axes,
                at_deg,
                time_s,
            } => write!(
                f,
                "collision reported on {axes} at {at_deg:.3} deg, t = {time_s:.3} s; the axis was braked"
            ),
            Self::Fault(m) => write!(f, "fault reported: {m}"),
            Self::Bits(s) => write!(f, "ended with {s}"),
            Self::StillMoving => f.write_str("still moving when the wait ended"),
            Self::NoReadBack(m) => write!(f, "no read-back: {m}"),
            Self::OffPose { commanded, actual } => write!(
                f,
                "ended at alpha {:.4} / beta {:.4} deg, commanded {:.4} / {:.4} deg (off by {:.4} / {:.4} deg)",
                actual.alpha_deg,
                actual.beta_deg,
                commanded.alpha_deg,
                commanded.beta_deg,
                actual.alpha_deg - commanded.alpha_deg,
                actual.beta_deg - commanded.beta_deg
            ),
        }
    }
}

/// The end of a motion for one robot.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RobotMotion {
    /// The host asked it to take part (otherwise it is here because it reported a collision).
    pub asked: bool,
    /// The pose it was to end at, if one was commanded.
    pub commanded: Option<JointAngles>,
    /// Its read-back joint angles.
    pub position: Option<JointAngles>,
    /// Its status bits at the end.
    pub status: Option<Status>,
    /// Everything wrong (empty: it ended where commanded, unharmed).
    pub problems: Vec<Problem>,
}

impl RobotMotion {
    /// Nothing wrong.
    pub fn ok(&self) -> bool {
        self.problems.is_empty()
    }
}

/// Every robot's end of a motion.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MotionReport {
    /// Per robot index.
    pub robots: BTreeMap<usize, RobotMotion>,
}

impl MotionReport {
    /// Robots asked to take part.
    pub fn asked(&self) -> usize {
        self.robots.values().filter(|r| r.asked).count()
    }

    /// Robots asked that ended well.
    pub fn ok_count(&self) -> usize {
        self.robots.values().filter(|r| r.asked && r.ok()).count()
    }

    /// Every robot with a problem (asked or not), ascending.
    pub fn failures(&self) -> Vec<(usize, &RobotMotion)> {
        self.robots
            .iter()
            .filter(|(_, r)| !r.ok())
            .map(|(i, r)| (*i, r))
            .collect()
    }

    /// No robot has a problem.
    pub fn is_clean(&self) -> bool {
        self.robots.values().all(RobotMotion::ok)
    }

    /// Adds `problem` to `robot` (not asked unless already listed).
    pub fn add(&mut self, robot: usize, problem: Problem) {
        self.robots.entry(robot).or_default().problems.push(problem);
    }
}

fn axes_text(a: tessera_protocol::Axes) -> &'static str {
    match a {
        tessera_protocol::Axes::Alpha => "alpha",
        tessera_protocol::Axes::Beta => "beta",
        tessera_protocol::Axes::Both => "both axes",
    }
}

impl FocalPlane {
    /// Collision and fault reports received so far on every segment, removed from the engines,
    /// with the robot index of their sender. Call before a motion to start it with a clean
    /// slate; [`Self::finish_motion`] takes the ones the motion raised.
    pub fn take_reports(&mut self) -> Vec<(usize, Event)> {
        let mut out = Vec::new();
        let events: Vec<Event> = self
            .fleet
            .segments
            .iter_mut()
            .flat_map(|e| e.take_events())
            .collect();
        for ev in events {
            if !matches!(
                ev.kind,
                EventKind::Collision { .. } | EventKind::Fault { .. }
            ) {
                continue;
            }
            if let Some(r) = ev.robot.and_then(|w| self.robot_of(w)) {
                out.push((r, ev));
            }
        }
        out
    }

    /// Ends a motion: waits until no robot moves (at most `max_wait`), then judges every robot
    /// of `asked` (robot, commanded end pose if any) on the reports that came in, its status
    /// bits and its read-back position (module docs). `earlier` are the failures of the
    /// motion's own commands (upload, arm, start, go-to). Robots not asked that reported a
    /// collision are listed too.
    pub fn finish_motion(
        &mut self,
        asked: &BTreeMap<usize, Option<JointAngles>>,
        earlier: &PerRobot<()>,
        max_wait: Duration,
    ) -> MotionReport {
        let mut rep = MotionReport::default();
        for (&r, &commanded) in asked {
            rep.robots.insert(
                r,
                RobotMotion {
                    asked: true,
                    commanded,
                    ..Default::default()
                },
            );
        }
        for (r, res) in earlier {
            if let Err(e) = res {
                rep.add(*r, Problem::Command(e.to_string()));
            }
        }
        let idle = self.wait_idle(max_wait);
        if self.stop_requested() {
            // The caller stops the robots first; judging them would only delay that.
            return rep;
        }
        for (r, ev) in self.take_reports() {
            let p = match ev.kind {
                EventKind::Collision { axes, angle, .. } => Problem::Collided {
                    axes: axes_text(axes).into(),
                    at_deg: angle.to_deg(),
                    time_s: ev.time.as_secs_f64(),
                },
                EventKind::Fault { kind, detail, .. } => {
                    Problem::Fault(format!("{kind} (detail {detail})"))
                }
                _ => continue,
            };
            rep.add(r, p);
        }
        let status = self.status();
        let positions = self.positions();
        let involved: Vec<usize> = rep.robots.keys().copied().collect();
        for r in involved {
            let Some(m) = rep.robots.get_mut(&r) else {
                continue;
            };
            if let Some(Err(_)) = idle.get(&r)
                && status
                    .get(&r)
                    .and_then(|s| s.as_ref().ok())
                    .is_some_and(|s| s.flags.intersects(MOVING))
            {
                m.problems.push(Problem::StillMoving);
            }
            match status.get(&r) {
                Some(Ok(s)) => {
                    m.status = Some(s.flags);
                    let bad = Status(s.flags.0 & BAD_BITS.0);
                    if bad != Status::EMPTY {
                        m.problems.push(Problem::Bits(bad));
                    }
                }
                Some(Err(e)) => m.problems.push(Problem::NoReadBack(e.to_string())),
                None => m
                    .problems
                    .push(Problem::NoReadBack("no status answer".into())),
            }
            match positions.get(&r) {
                Some(Ok(p)) => {
                    m.position = Some(*p);
                    if let Some(c) = m.commanded
                        && ((p.alpha_deg - c.alpha_deg).abs() > POSE_TOLERANCE_DEG
                            || (p.beta_deg - c.beta_deg).abs() > POSE_TOLERANCE_DEG)
                    {
                        m.problems.push(Problem::OffPose {
                            commanded: c,
                            actual: *p,
                        });
                    }
                }
                Some(Err(e)) => m.problems.push(Problem::NoReadBack(e.to_string())),
                None => m
                    .problems
                    .push(Problem::NoReadBack("no position answer".into())),
            }
        }
        rep
    }
}

/// Why a plan was not played: nothing was uploaded and nothing moved.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlayRefused {
    /// The plan file says nothing of what it was made for (format 0).
    #[error(
        "the plan file has no identity (format 0): plan it again with this version (`tessera plan --out`)"
    )]
    NoIdentity,
    /// It was made for another focal plane or calibration.
    #[error("{0}")]
    Identity(String),
    /// Some robots' positions could not be read, so the plan's start cannot be checked.
    #[error("could not read where {} robot(s) stand, first robot {}: {}", .0.len(), .0[0].0, .0[0].1)]
    Unread(Vec<(usize, String)>),
    /// The independent verifier rejected the plan from the positions read back.
    #[error("the verifier rejected the plan from the robots' read-back positions: {} finding(s)", .0.findings.len())]
    Rejected(Box<tessera_planner::VerificationReport>),
    /// A trajectory cannot be encoded for the wire.
    #[error("robot {0}: {1}")]
    Encode(usize, String),
}

impl FocalPlane {
    /// Reads where every robot stands; the robots that did not answer, with the reason.
    pub fn read_poses(&mut self) -> Result<Vec<JointAngles>, Vec<(usize, String)>> {
        let n = self.layout.robots.len();
        let pos = self.positions();
        let mut out = Vec::with_capacity(n);
        let mut unread = Vec::new();
        for r in 0..n {
            match pos.get(&r) {
                Some(Ok(p)) => out.push(*p),
                Some(Err(e)) => unread.push((r, e.to_string())),
                None => unread.push((r, "not asked: no bus address".into())),
            }
        }
        if unread.is_empty() {
            Ok(out)
        } else {
            Err(unread)
        }
    }

    /// Checks `file` before anything moves: its identity against this focal plane, and the
    /// plan (on the wire grid) with the independent verifier from the positions read back from
    /// the robots. Returns the plan to upload.
    pub fn check_plan(
        &mut self,
        file: &tessera_planner::PlanFile,
    ) -> Result<tessera_planner::Plan, PlayRefused> {
        let id = file.identity.as_ref().ok_or(PlayRefused::NoIdentity)?;
        if let Some(why) = id.mismatch(&self.layout) {
            return Err(PlayRefused::Identity(why));
        }
        let grid = tessera_planner::WireGrid::default();
        let plan = file.plan.quantize(&grid);
        let current = self.read_poses().map_err(PlayRefused::Unread)?;
        let disabled = file.disabled_flags(self.layout.robots.len());
        let rep = tessera_planner::verify(
            &self.layout,
            &plan,
            &current,
            &disabled,
            &tessera_planner::VerifyConfig::default(),
        );
        if !rep.is_clean() {
            return Err(PlayRefused::Rejected(Box::new(rep)));
        }
        Ok(plan)
    }

    /// Plays a plan file: [`Self::check_plan`] (a refused plan moves nothing), upload to
    /// trajectory `slot`, synchronised start, then [`Self::finish_motion`] of every robot of
    /// the layout against the plan's end poses (robots that hold must still hold).
    pub fn play(
        &mut self,
        file: &tessera_planner::PlanFile,
        slot: u8,
    ) -> Result<(MotionReport, f64), PlayRefused> {
        let plan = self.check_plan(file)?;
        let grid = tessera_planner::WireGrid::default();
        let mut ups = Vec::new();
        for t in &plan.trajectories {
            if t.alpha.waypoints.is_empty() && t.beta.waypoints.is_empty() {
                continue;
            }
            let up = super::trajectory::upload_of(t, slot, &grid)
                .map_err(|e| PlayRefused::Encode(t.robot, e))?;
            ups.push((t.robot, up));
        }
        self.take_reports();
        let (mut earlier, seg) = self.upload(&ups);
        let upload_s = seg.iter().map(|s| s.elapsed_s).fold(0.0, f64::max);
        let ok: Vec<usize> = earlier
            .iter()
            .filter(|(_, r)| r.is_ok())
            .map(|(r, _)| *r)
            .collect();
        // Nothing starts once a stop was requested (the caller stops the robots).
        let ok = if self.stop_requested() {
            Vec::new()
        } else {
            ok
        };
        for (r, res) in self.arm_and_start(&ok, slot) {
            if res.is_err() || !earlier.contains_key(&r) {
                earlier.insert(r, res);
            }
        }
        let asked: BTreeMap<usize, Option<JointAngles>> = plan
            .trajectories
            .iter()
            .map(|t| (t.robot, Some(t.end())))
            .collect();
        let wait = Duration::from_secs_f64(plan.duration_s() + 5.0);
        Ok((self.finish_motion(&asked, &earlier, wait), upload_s))
    }

    /// Go-to of each `(robot, joint angles)` (no plan: robots move independently), then
    /// [`Self::finish_motion`] of those robots against their targets.
    pub fn goto_and_check(
        &mut self,
        moves: &[(usize, JointAngles)],
        max_wait: Duration,
    ) -> MotionReport {
        self.take_reports();
        let earlier = self.goto(moves);
        let asked: BTreeMap<usize, Option<JointAngles>> =
            moves.iter().map(|(r, j)| (*r, Some(*j))).collect();
        self.finish_motion(&asked, &earlier, max_wait)
    }
}
