//! Fleet commands on a whole focal plane: the layout (the host's model of where every robot
//! is and how it maps onto the buses) together with the engines of every segment.
//!
//! Every command runs on all segments at once ([`Fleet::each`]) and returns, per robot, either
//! its result or a [`CommandError`] that names the robot and the command; robots that fail
//! never stop the others.

pub mod commission;
pub mod discovery;
pub mod motion;
pub mod trajectory;
pub mod update;

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use tessera_geometry::{JointAngles, Layout};
use tessera_protocol::{
    Address, Axes, AxisSel, ConfigKey, JointAngle, LowPowerMode, NodeId, Reply, Request, Status,
    StatusReport, Telemetry,
};

use crate::engine::{CommandError, EngineConfig, Fleet, GroupResult, RobotRef, Target};
use crate::time::BusTime;
use crate::transport::Transport;

/// A focal plane under control.
pub struct FocalPlane {
    /// The host's model (nominal or fitted calibration).
    pub layout: Layout,
    /// One engine per segment.
    pub fleet: Fleet,
    /// Per segment: `(robot index, node id)`.
    nodes: Vec<Vec<(usize, NodeId)>>,
    /// Raised (by a Ctrl-C handler) to end waits for motion early: the caller then stops
    /// every robot ([`Self::stop_all`]) instead of waiting for the motion to end.
    stop_request: Option<Arc<AtomicBool>>,
}

/// Per-robot outcome of a fleet command.
pub type PerRobot<T> = BTreeMap<usize, Result<T, CommandError>>;

/// Node ids of a layout, per segment.
pub fn nodes_by_segment(layout: &Layout) -> Vec<Vec<(usize, NodeId)>> {
    let mut out = vec![Vec::new(); layout.segment_count().max(1)];
    for r in &layout.robots {
        let Some(a) = r.node else { continue };
        if let (Ok(n), Some(v)) = (
            NodeId::new(a.module_in_segment, a.board, a.positioner),
            out.get_mut(usize::from(a.segment)),
        ) {
            v.push((r.index, n));
        }
    }
    out
}

impl FocalPlane {
    /// Controls `layout` through `transports` (one per segment, in segment order).
    pub fn new(layout: Layout, transports: Vec<Box<dyn Transport>>, config: EngineConfig) -> Self {
        let nodes = nodes_by_segment(&layout);
        Self {
            layout,
            fleet: Fleet::new(transports, config),
            nodes,
            stop_request: None,
        }
    }

    /// Waits for motion ([`Self::wait_idle`], the reconfiguration loop) end early once `flag`
    /// is raised, so that the caller can send stop at once.
    pub fn watch_stop_request(&mut self, flag: Arc<AtomicBool>) {
        self.stop_request = Some(flag);
    }

    /// The flag given to [`Self::watch_stop_request`], if any.
    pub fn stop_request(&self) -> Option<Arc<AtomicBool>> {
        self.stop_request.clone()
    }

    /// True once the watched stop request is raised.
    pub fn stop_requested(&self) -> bool {
        self.stop_request
            .as_ref()
            .is_some_and(|f| f.load(Ordering::SeqCst))
    }

    /// `(robot, node)` pairs of segment `s`.
    pub fn segment_nodes(&self, s: usize) -> &[(usize, NodeId)] {
        self.nodes.get(s).map_or(&[], Vec::as_slice)
    }

    /// The bus address of robot `robot`.
    pub fn robot_ref(&self, robot: usize) -> Option<RobotRef> {
        let a = self.layout.robots.get(robot)?.node?;
        Some(RobotRef {
            segment: a.segment,
            node: NodeId::new(a.module_in_segment, a.board, a.positioner).ok()?,
        })
    }

    /// Robot index of a bus address.
    pub fn robot_of(&self, r: RobotRef) -> Option<usize> {
        self.segment_nodes(usize::from(r.segment))
            .iter()
            .find(|(_, n)| *n == r.node)
            .map(|(i, _)| *i)
    }

    /// The latest clock over all segments.
    pub fn now(&self) -> BusTime {
        self.fleet
            .segments
            .iter()
            .map(|e| e.now())
            .max()
            .unwrap_or_default()
    }

    /// A group request on every segment, expecting every robot of the layout; answers keyed
    /// by robot index, silent robots as timeouts. Robots silent after the engine's retries are
    /// asked again [`REASKS`] times more where the command table allows a repeat.
    pub fn broadcast(&mut self, req: Request) -> PerRobot<crate::engine::Answer> {
        let mut out = self.broadcast_once(req);
        if req.command().info().repeat == tessera_protocol::Repeat::Never {
            return out;
        }
        for _ in 0..REASKS {
            let silent: Vec<(usize, Request)> = out
                .iter()
                .filter(|(_, a)| matches!(a, Err(CommandError::Timeout { .. })))
                .map(|(r, _)| (*r, req))
                .collect();
            if silent.is_empty() {
                break;
            }
            out.extend(self.unicast_repeat(&silent));
        }
        out
    }

    fn broadcast_once(&mut self, req: Request) -> PerRobot<crate::engine::Answer> {
        let nodes = self.nodes.clone();
        let results = self.fleet.each(|e| {
            let expected: Vec<NodeId> = nodes
                .get(usize::from(e.segment))
                .map_or(Vec::new(), |v| v.iter().map(|x| x.1).collect());
            (e.segment, e.broadcast(Address::Segment, req, &expected))
        });
        let mut out = BTreeMap::new();
        for (seg, r) in results {
            let list = nodes.get(usize::from(seg)).cloned().unwrap_or_default();
            match r {
                Ok(GroupResult {
                    answers, missing, ..
                }) => {
                    for (robot, node) in list {
                        let res = match answers.get(&node) {
                            Some(a) => Ok(*a),
                            None => Err(CommandError::Timeout {
                                target: Target {
                                    segment: seg,
                                    address: Address::Node(node),
                                },
                                command: req.command(),
                                attempts: 1 + u32::from(missing.contains(&node)),
                                timeout_ms: 0,
                            }),
                        };
                        out.insert(robot, res);
                    }
                }
                Err(e) => {
                    let msg = e.to_string();
                    for (robot, node) in list {
                        out.insert(
                            robot,
                            Err(CommandError::Unsafe {
                                target: Target {
                                    segment: seg,
                                    address: Address::Node(node),
                                },
                                command: req.command(),
                                reason: msg.clone(),
                            }),
                        );
                    }
                }
            }
        }
        out
    }

    /// Per-robot unicast requests on all segments at once (pipelined inside each segment).
    pub fn unicast(&mut self, reqs: &[(usize, Request)]) -> PerRobot<crate::engine::Answer> {
        self.unicast_as(reqs, false)
    }

    /// [`Self::unicast`] of requests that may already have reached their robots (their replies
    /// were lost): `SegmentEngine::request_many_repeat`.
    pub fn unicast_repeat(&mut self, reqs: &[(usize, Request)]) -> PerRobot<crate::engine::Answer> {
        self.unicast_as(reqs, true)
    }

    fn unicast_as(
        &mut self,
        reqs: &[(usize, Request)],
        repeat: bool,
    ) -> PerRobot<crate::engine::Answer> {
        let mut per_seg: Vec<Vec<(usize, NodeId, Request)>> = vec![Vec::new(); self.fleet.len()];
        let mut out = BTreeMap::new();
        for &(robot, req) in reqs {
            match self.robot_ref(robot) {
                Some(r) if usize::from(r.segment) < per_seg.len() => {
                    per_seg[usize::from(r.segment)].push((robot, r.node, req));
                }
                _ => {
                    out.insert(
                        robot,
                        Err(CommandError::Unsafe {
                            target: Target {
                                segment: 0,
                                address: Address::Segment,
                            },
                            command: req.command(),
                            reason: format!("robot {robot} has no bus address in this layout"),
                        }),
                    );
                }
            }
        }
        let results = self.fleet.each(|e| {
            let mine = per_seg
                .get(usize::from(e.segment))
                .cloned()
                .unwrap_or_default();
            let reqs: Vec<(NodeId, Request)> = mine.iter().map(|x| (x.1, x.2)).collect();
            let answers = if repeat {
                e.request_many_repeat(&reqs)
            } else {
                e.request_many(&reqs)
            };
            mine.iter().map(|x| x.0).zip(answers).collect::<Vec<_>>()
        });
        for (robot, r) in results.into_iter().flatten() {
            out.insert(robot, r);
        }
        out
    }

    /// Status of every robot.
    pub fn status(&mut self) -> PerRobot<StatusReport> {
        self.broadcast(Request::Status)
            .into_iter()
            .map(|(r, a)| {
                (
                    r,
                    a.and_then(|a| {
                        self.expect(r, Request::Status, a, |x| match x {
                            Reply::Status(s) => Some(s),
                            _ => None,
                        })
                    }),
                )
            })
            .collect()
    }

    fn expect<T>(
        &self,
        robot: usize,
        req: Request,
        a: crate::engine::Answer,
        pick: impl Fn(Reply) -> Option<T>,
    ) -> Result<T, CommandError> {
        let target = Target {
            segment: self.robot_ref(robot).map_or(0, |r| r.segment),
            address: a.from,
        };
        if !a.code.is_ok() {
            let status = match a.reply {
                Reply::Rejected(s) => s,
                _ => Status::EMPTY,
            };
            return Err(CommandError::Refused {
                target,
                command: req.command(),
                code: a.code,
                status,
            });
        }
        pick(a.reply).ok_or_else(|| CommandError::Encode {
            target,
            command: req.command(),
            reason: format!("unexpected reply payload {:?}", a.reply),
        })
    }

    /// Commanded joint angles of every robot (what the firmware believes).
    pub fn positions(&mut self) -> PerRobot<JointAngles> {
        self.broadcast(Request::GetPosition)
            .into_iter()
            .map(|(r, a)| {
                (
                    r,
                    a.and_then(|a| {
                        self.expect(r, Request::GetPosition, a, |x| match x {
                            Reply::Position { alpha, beta } => {
                                Some(JointAngles::new(alpha.to_deg(), beta.to_deg()))
                            }
                            _ => None,
                        })
                    }),
                )
            })
            .collect()
    }

    /// Telemetry of every robot.
    pub fn telemetry(&mut self) -> PerRobot<Telemetry> {
        self.broadcast(Request::Telemetry)
            .into_iter()
            .map(|(r, a)| {
                (
                    r,
                    a.and_then(|a| {
                        self.expect(r, Request::Telemetry, a, |x| match x {
                            Reply::Telemetry(t) => Some(t),
                            _ => None,
                        })
                    }),
                )
            })
            .collect()
    }

    /// Acknowledged group command (`req` must be answered with an ack).
    pub fn command_all(&mut self, req: Request) -> PerRobot<()> {
        self.broadcast(req)
            .into_iter()
            .map(|(r, a)| (r, a.and_then(|a| self.expect(r, req, a, |_| Some(())))))
            .collect()
    }

    /// Emergency stop: a broadcast `stop` on every segment (the highest-priority frame), then
    /// each silent robot asked again; the engines refuse moves until [`Self::release_stop`].
    pub fn stop_all(&mut self) -> PerRobot<()> {
        self.command_all(Request::Stop)
    }

    /// Allows moves again after a stop.
    pub fn release_stop(&mut self) {
        for e in &mut self.fleet.segments {
            e.release_stop();
        }
    }

    /// Datum of `axes` on every robot, then waits until no robot is datuming (at most
    /// `max_wait`). Returns each robot's final status check.
    pub fn datum(&mut self, axes: Axes, max_wait: Duration) -> PerRobot<()> {
        let mut out = self.command_all(Request::Datum { axes });
        let done = self.wait_idle(max_wait);
        for (r, res) in done {
            if let (Some(Ok(())), Err(e)) = (out.get(&r), res) {
                out.insert(r, Err(e));
            }
        }
        out
    }

    /// Absolute go-to for each `(robot, target)`; robots move independently (no plan). A
    /// target that is not a finite angle inside the layout's joint ranges is not sent.
    pub fn goto(&mut self, moves: &[(usize, JointAngles)]) -> PerRobot<()> {
        let ranges = self.layout.instrument.joint_ranges;
        let mut refused: PerRobot<()> = BTreeMap::new();
        let mut reqs: Vec<(usize, Request)> = Vec::new();
        for (r, j) in moves {
            let req = Request::GoToAbsolute {
                alpha: Some(JointAngle::from_deg(j.alpha_deg)),
                beta: Some(JointAngle::from_deg(j.beta_deg)),
            };
            let finite = j.alpha_deg.is_finite() && j.beta_deg.is_finite();
            if finite && ranges.contains(*j, 1e-9) {
                reqs.push((*r, req));
                continue;
            }
            refused.insert(
                *r,
                Err(CommandError::Encode {
                    target: self.target_of(*r),
                    command: req.command(),
                    reason: format!(
                        "target alpha {} / beta {} deg is {}: alpha must lie in [{}, {}] deg and beta in [{}, {}] deg",
                        j.alpha_deg,
                        j.beta_deg,
                        if finite { "outside the joint ranges" } else { "not a finite number" },
                        ranges.alpha_min_deg,
                        ranges.alpha_max_deg,
                        ranges.beta_min_deg,
                        ranges.beta_max_deg
                    ),
                }),
            );
        }
        let mut out: PerRobot<()> = self
            .unicast(&reqs)
            .into_iter()
            .map(|(r, a)| {
                let req = reqs
                    .iter()
                    .find(|x| x.0 == r)
                    .map_or(Request::Status, |x| x.1);
                (r, a.and_then(|a| self.expect(r, req, a, |_| Some(()))))
            })
            .collect();
        out.extend(refused);
        out
    }

    /// Polls status every 50 ms of bus time until no robot moves, or `max_wait`, or a stop
    /// is requested ([`Self::watch_stop_request`]); robots still moving (or silent) then are
    /// errors.
    pub fn wait_idle(&mut self, max_wait: Duration) -> PerRobot<()> {
        let start = self.now();
        loop {
            let st = self.status();
            let moving: Vec<usize> = st
                .iter()
                .filter(|(_, s)| s.as_ref().is_ok_and(|s| s.flags.intersects(MOVING)))
                .map(|(r, _)| *r)
                .collect();
            let stop = self.stop_requested();
            if moving.is_empty() || stop || self.now().since(start) >= max_wait {
                return st
                    .into_iter()
                    .map(|(r, s)| {
                        let res = s.and_then(|s| {
                            if s.flags.intersects(MOVING) {
                                Err(CommandError::Unsafe {
                                    target: self.target_of(r),
                                    command: tessera_protocol::CommandCode::Status,
                                    reason: if stop {
                                        "still moving when a stop was requested".into()
                                    } else {
                                        format!(
                                            "still moving after {:.1} s",
                                            max_wait.as_secs_f64()
                                        )
                                    },
                                })
                            } else {
                                Ok(())
                            }
                        });
                        (r, res)
                    })
                    .collect();
            }
            self.fleet.each(|e| e.wait(Duration::from_millis(50)).ok());
        }
    }

    fn target_of(&self, robot: usize) -> Target {
        match self.robot_ref(robot) {
            Some(r) => Target {
                segment: r.segment,
                address: Address::Node(r.node),
            },
            None => Target {
                segment: 0,
                address: Address::Segment,
            },
        }
    }

    /// Writes one configuration value on every robot (and saves it to flash if `save`).
    pub fn configure(
        &mut self,
        key: ConfigKey,
        axis: AxisSel,
        value: i32,
        save: bool,
    ) -> PerRobot<()> {
        let mut out = self.command_all(Request::ConfigWrite { key, axis, value });
        if save {
            for (r, res) in self.command_all(Request::ConfigSave) {
                if let (Some(Ok(())), Err(e)) = (out.get(&r), res) {
                    out.insert(r, Err(e));
                }
            }
        }
        out
    }

    /// Enters (or leaves) the static low-power mode on every robot.
    pub fn low_power(&mut self, enter: bool, mode: LowPowerMode) -> PerRobot<()> {
        if enter {
            self.command_all(Request::LowPowerEnter {
                mode,
                tick_divider: 0,
            })
        } else {
            self.command_all(Request::LowPowerLeave)
        }
    }

    /// Bus time spent (busy) on each segment so far, where the transport measures it.
    pub fn bus_busy(&self) -> Vec<Option<Duration>> {
        self.fleet.segments.iter().map(|e| e.stats_busy()).collect()
    }
}

/// Rounds of unicast repeats to robots silent to a group request after the engine's own
/// retries (each round itself retried by the engine): with receivers losing 10 % of frames a
/// request and its reply fail together 19 % of the time, so the engine's three attempts leave
/// 0.7 % of robots silent to every group request, and two more rounds 2e-7.
const REASKS: usize = 2;

/// Either axis moving.
pub const MOVING: Status =
    Status(Status::MOVING_ALPHA.0 | Status::MOVING_BETA.0 | Status::DATUM_RUNNING.0);

impl<T: Transport> crate::engine::SegmentEngine<T> {
    /// Bus busy time so far, if the transport measures it.
    pub fn stats_busy(&self) -> Option<Duration> {
        self.transport_ref().stats().map(|s| s.busy)
    }
}
