//! Trajectory upload and the synchronised start.
//!
//! Upload of one robot: `trajectory_begin` (answered), the data frames (two waypoints each,
//! not answered, the frame index in the identifier), `trajectory_end` with the CRC-32
//! (answered with the map of frames received). Robots are sent in windows: window `k + 1` is
//! queued before the answers of window `k` are collected, so the bus never idles while the
//! host waits. A receipt with frames missing gets only those frames again, then a new end.

use std::collections::BTreeMap;
use std::time::Duration;

use tessera_protocol::timing::frame_duration_ns;
use tessera_protocol::trajectory::{TrajectoryUpload, Waypoint};
use tessera_protocol::{
    Address, Frame, JointAngle, Message, NodeId, Reply, ReplyCode, Request, Seq, Ticks, Trigger,
};

use super::{FocalPlane, PerRobot};
use crate::engine::{Answer, CommandError, SegmentEngine, Target, Ticket};
use crate::transport::Transport;

/// Per robot of a segment: the upload's outcome.
pub type UploadResults = Vec<(usize, Result<(), CommandError>)>;

/// The tickets of one window (begin if sent, end) and the bus time queued for it, ns.
type WindowTickets = (Vec<(Option<Ticket>, Ticket)>, u64);

/// Extra arming attempts for nodes busy with their flash.
const ARM_RETRIES: usize = 3;

/// Robots per upload window.
const WINDOW: usize = 24;
/// Upload rounds (the first plus repairs). Each repair sends only what is missing: the lost
/// data frames, or only the end when just its reply was lost, so rounds are cheap (a robot
/// that never answers costs one reply timeout per round). Ten keep a robot whose receiver
/// loses 10 % of frames from giving up: a round of a 15-frame upload and its two replies fails
/// for ~80 % of robots at first, a repair for ~20 %; with six, 1 robot in ~300 still gave up
/// on the simulation.
const ROUNDS: usize = 10;

/// Bus figures of one segment's upload.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SegmentUpload {
    /// Robots uploaded.
    pub robots: usize,
    /// Frames the host sent.
    pub frames: u64,
    /// Segment clock from start to the last receipt, s.
    pub elapsed_s: f64,
    /// Sum of the exact durations of every frame of the upload if sent back to back with no
    /// answer and no gap: the raw limit, s.
    pub raw_limit_s: f64,
}

fn data_frame(node: NodeId, index: u8, payload: [u8; 8]) -> Option<Frame> {
    let words = [
        u32::from_le_bytes([payload[0], payload[1], payload[2], payload[3]]),
        u32::from_le_bytes([payload[4], payload[5], payload[6], payload[7]]),
    ];
    Message::request(
        Address::Node(node),
        Seq::default(),
        Request::TrajectoryData { index, words },
    )
    .ok()
    .map(|m| m.to_frame())
}

struct Job<'a> {
    robot: usize,
    node: NodeId,
    upload: &'a TrajectoryUpload,
    /// Data frames still to send (indices); all at first.
    todo: Vec<u8>,
    begin: bool,
}

fn send_job<T: Transport>(
    e: &mut SegmentEngine<T>,
    job: &Job<'_>,
    bits_ns: &mut u64,
    frames: &mut u64,
) -> Result<(Option<Ticket>, Ticket), CommandError> {
    let bitrate = tessera_protocol::timing::BITRATE;
    let begin = if job.begin {
        let t = e.submit(job.node, Request::TrajectoryBegin(job.upload.begin()))?;
        *frames += 1;
        *bits_ns += 130_000;
        Some(t)
    } else {
        None
    };
    for (i, p) in job.upload.data() {
        if !job.todo.contains(&i) {
            continue;
        }
        if let Some(f) = data_frame(job.node, i, p) {
            *bits_ns += frame_duration_ns(&f, bitrate);
            *frames += 1;
            e.send_data(&f).map_err(|source| CommandError::Transport {
                target: Target {
                    segment: e.segment,
                    address: Address::Node(job.node),
                },
                command: tessera_protocol::CommandCode::TrajectoryData,
                source,
            })?;
        }
    }
    let end = e.submit(
        job.node,
        Request::TrajectoryEnd {
            crc32: job.upload.crc32(),
        },
    )?;
    *frames += 1;
    *bits_ns += 130_000;
    Ok((begin, end))
}

/// Uploads one segment's trajectories; per robot `Ok` once its receipt is complete.
pub fn upload_segment<T: Transport>(
    e: &mut SegmentEngine<T>,
    jobs_in: &[(usize, NodeId, &TrajectoryUpload)],
) -> (UploadResults, SegmentUpload) {
    let start = e.now();
    let mut stats = SegmentUpload {
        robots: jobs_in.len(),
        ..Default::default()
    };
    let bitrate = tessera_protocol::timing::BITRATE;
    for (_, node, up) in jobs_in {
        let req = |r| {
            Message::request(Address::Node(*node), Seq::default(), r)
                .ok()
                .map(|m| m.to_frame())
        };
        let mut ns = 0;
        for f in [
            req(Request::TrajectoryBegin(up.begin())),
            req(Request::TrajectoryEnd { crc32: up.crc32() }),
        ]
        .into_iter()
        .flatten()
        .chain(up.data().filter_map(|(i, p)| data_frame(*node, i, p)))
        {
            ns += frame_duration_ns(&f, bitrate);
        }
        stats.raw_limit_s += ns as f64 * 1e-9;
    }
    let mut results: BTreeMap<usize, Result<(), CommandError>> = BTreeMap::new();
    let mut jobs: Vec<Job<'_>> = jobs_in
        .iter()
        .map(|(robot, node, up)| Job {
            robot: *robot,
            node: *node,
            upload: up,
            todo: (0..up.begin().data_frames() as u8).collect(),
            begin: true,
        })
        .collect();
    for round in 0..ROUNDS {
        if jobs.is_empty() {
            break;
        }
        let mut next: Vec<Job<'_>> = Vec::new();
        for j in &jobs {
            results.remove(&j.robot);
        }
        let windows: Vec<&[Job<'_>]> = jobs.chunks(WINDOW).collect();
        let mut sent: Vec<WindowTickets> = Vec::new();
        let mut frames = 0;
        for (wi, w) in windows.iter().enumerate() {
            let mut bits = 0;
            let mut tickets = Vec::new();
            for job in w.iter() {
                match send_job(e, job, &mut bits, &mut frames) {
                    Ok(t) => tickets.push(t),
                    Err(err) => {
                        results.insert(job.robot, Err(err));
                        tickets.push((None, Ticket::none()));
                    }
                }
            }
            sent.push((tickets, bits));
            // Collect the previous window while this one is on the bus.
            if wi >= 1 {
                collect_window(
                    e,
                    (windows[wi - 1], &sent[wi - 1]),
                    bits,
                    round,
                    &mut results,
                    &mut next,
                );
            }
        }
        if let (Some(w), Some(s)) = (windows.last(), sent.last()) {
            collect_window(e, (w, s), s.1, round, &mut results, &mut next);
        }
        stats.frames += frames;
        jobs = next;
    }
    stats.elapsed_s = e.now().since(start).as_secs_f64();
    (results.into_iter().collect(), stats)
}

fn collect_window<'a, T: Transport>(
    e: &mut SegmentEngine<T>,
    (jobs, sent): (&[Job<'a>], &WindowTickets),
    queued_ns: u64,
    round: usize,
    results: &mut BTreeMap<usize, Result<(), CommandError>>,
    next: &mut Vec<Job<'a>>,
) {
    let mut tickets = Vec::new();
    for (b, end) in &sent.0 {
        tickets.extend(b.iter().copied());
        tickets.push(*end);
    }
    let answers = e.collect(&tickets, Duration::from_nanos(queued_ns + sent.1));
    let mut k = 0;
    for (job, (b, _)) in jobs.iter().zip(&sent.0) {
        if results.get(&job.robot).is_some_and(Result::is_err) {
            k += usize::from(b.is_some()) + 1;
            continue;
        }
        let begin_ans = if b.is_some() {
            k += 1;
            answers.get(k - 1).copied().flatten()
        } else {
            None
        };
        let end_ans = answers.get(k).copied().flatten();
        k += 1;
        let target = Target {
            segment: e.segment,
            address: Address::Node(job.node),
        };
        if let Some(a) = begin_ans
            && !a.code.is_ok()
        {
            let status = if let Reply::Rejected(s) = a.reply {
                s
            } else {
                Default::default()
            };
            results.insert(
                job.robot,
                Err(CommandError::Refused {
                    target,
                    command: tessera_protocol::CommandCode::TrajectoryBegin,
                    code: a.code,
                    status,
                }),
            );
            continue;
        }
        match end_ans {
            Some(a) if a.code.is_ok() => {
                results.insert(job.robot, Ok(()));
            }
            Some(Answer {
                code: ReplyCode::Incomplete,
                reply: Reply::TrajectoryReceipt { received },
                ..
            }) => {
                let todo: Vec<u8> = (0..job.upload.begin().data_frames() as u8)
                    .filter(|i| received & (1u64 << i) == 0)
                    .collect();
                results.insert(
                    job.robot,
                    Err(CommandError::Refused {
                        target,
                        command: tessera_protocol::CommandCode::TrajectoryEnd,
                        code: ReplyCode::Incomplete,
                        status: Default::default(),
                    }),
                );
                next.push(Job {
                    todo,
                    begin: false,
                    ..*job
                });
            }
            Some(a) => {
                results.insert(
                    job.robot,
                    Err(CommandError::Refused {
                        target,
                        command: tessera_protocol::CommandCode::TrajectoryEnd,
                        code: a.code,
                        status: Default::default(),
                    }),
                );
                if a.code == ReplyCode::ChecksumMismatch || a.code == ReplyCode::WrongState {
                    next.push(Job {
                        todo: (0..job.upload.begin().data_frames() as u8).collect(),
                        begin: true,
                        ..*job
                    });
                }
            }
            None => {
                results.insert(
                    job.robot,
                    Err(CommandError::Timeout {
                        target,
                        command: tessera_protocol::CommandCode::TrajectoryEnd,
                        attempts: round as u32 + 1,
                        timeout_ms: e.config.reply_timeout.as_millis() as u64,
                    }),
                );
                // Only the end again (harmless to repeat): its receipt says what, if anything,
                // is missing, and a node that never saw the begin answers `wrong state`,
                // which restarts the whole upload.
                next.push(Job {
                    todo: Vec::new(),
                    begin: false,
                    ..*job
                });
            }
        }
    }
}

/// The protocol upload of one planned robot trajectory (must be on the wire grid:
/// `tessera_planner::Plan::quantize`).
pub fn upload_of(
    t: &tessera_planner::RobotTrajectory,
    slot: u8,
    grid: &tessera_planner::WireGrid,
) -> Result<TrajectoryUpload, String> {
    let plan = tessera_planner::Plan {
        trajectories: vec![t.clone()],
    };
    let wire = plan.to_wire(grid).map_err(|e| e.to_string())?;
    let (a, b) = wire.first().ok_or("empty plan")?;
    let wp = |w: &[(u32, i32)]| -> Vec<Waypoint> {
        w.iter()
            .map(|(t, u)| Waypoint {
                t: Ticks(*t),
                angle: JointAngle(*u),
            })
            .collect()
    };
    TrajectoryUpload::new(
        slot,
        JointAngle(a.start_units),
        &wp(&a.waypoints),
        JointAngle(b.start_units),
        &wp(&b.waypoints),
    )
    .map_err(|e| e.to_string())
}

impl FocalPlane {
    /// Uploads `(robot, trajectory)` on every segment at once.
    pub fn upload(
        &mut self,
        uploads: &[(usize, TrajectoryUpload)],
    ) -> (PerRobot<()>, Vec<SegmentUpload>) {
        let mut per_seg: Vec<Vec<(usize, NodeId, &TrajectoryUpload)>> =
            vec![Vec::new(); self.fleet.len()];
        let mut out = BTreeMap::new();
        for (robot, up) in uploads {
            match self.robot_ref(*robot) {
                Some(r) if usize::from(r.segment) < per_seg.len() => {
                    per_seg[usize::from(r.segment)].push((*robot, r.node, up));
                }
                _ => {
                    out.insert(
                        *robot,
                        Err(CommandError::Unsafe {
                            target: Target {
                                segment: 0,
                                address: Address::Segment,
                            },
                            command: tessera_protocol::CommandCode::TrajectoryBegin,
                            reason: format!("robot {robot} has no bus address"),
                        }),
                    );
                }
            }
        }
        let res = self.fleet.each(|e| {
            let jobs = per_seg
                .get(usize::from(e.segment))
                .cloned()
                .unwrap_or_default();
            upload_segment(e, &jobs)
        });
        let mut stats = Vec::new();
        for (r, s) in res {
            out.extend(r);
            stats.push(s);
        }
        (out, stats)
    }

    /// Arms `slot` on each robot of `robots` and starts them together: the sync line where the
    /// transport drives it, else a broadcast `start` (one frame that every node of the segment
    /// receives at the same bit, so within one 0.5 ms tick of each other).
    pub fn arm_and_start(&mut self, robots: &[usize], slot: u8) -> PerRobot<()> {
        let (mut out, armed) = self.arm(robots, slot);
        out.extend(self.start(&armed));
        out
    }

    /// Arms `slot` on each robot of `robots` (an armed robot waits for [`Self::start`]).
    /// Returns each robot's answer and the armed nodes of every segment.
    pub fn arm(&mut self, robots: &[usize], slot: u8) -> (PerRobot<()>, Vec<Vec<NodeId>>) {
        let reqs: Vec<(usize, Request)> = robots
            .iter()
            .map(|r| {
                (
                    *r,
                    Request::Arm {
                        slot,
                        trigger: Trigger::Either,
                    },
                )
            })
            .collect();
        let mut out: PerRobot<()> = BTreeMap::new();
        let mut armed: Vec<Vec<NodeId>> = vec![Vec::new(); self.fleet.len()];
        // A node that has just received a trajectory may still be writing it to flash and
        // refuse to arm (busy / wrong state): ask those again a few times, 30 ms apart.
        // Robots silent after the engine's retries may have armed and lost every reply: they
        // are asked again as repeats (an armed robot's refusal then counts as armed).
        let mut answers = self.unicast(&reqs);
        for _ in 0..ARM_RETRIES {
            let silent: Vec<(usize, Request)> = answers
                .iter()
                .filter(|(_, r)| matches!(r, Err(CommandError::Timeout { .. })))
                .filter_map(|(robot, _)| reqs.iter().find(|x| x.0 == *robot).copied())
                .collect();
            if !silent.is_empty() {
                answers.extend(self.unicast_repeat(&silent));
            }
            let again: Vec<(usize, Request)> = answers
                .iter()
                .filter(|(_, r)| {
                    r.as_ref()
                        .is_ok_and(|a| matches!(a.code, ReplyCode::WrongState | ReplyCode::Busy))
                })
                .map(|(robot, _)| {
                    (
                        *robot,
                        Request::Arm {
                            slot,
                            trigger: Trigger::Either,
                        },
                    )
                })
                .collect();
            if again.is_empty() {
                break;
            }
            self.fleet.each(|e| e.wait(Duration::from_millis(30)).ok());
            answers.extend(self.unicast(&again));
        }
        for (robot, res) in answers {
            let res = res.and_then(|a| {
                if a.code.is_ok() {
                    Ok(())
                } else {
                    Err(CommandError::Refused {
                        target: Target {
                            segment: self.robot_ref(robot).map_or(0, |r| r.segment),
                            address: a.from,
                        },
                        command: tessera_protocol::CommandCode::Arm,
                        code: a.code,
                        status: if let Reply::Rejected(s) = a.reply {
                            s
                        } else {
                            Default::default()
                        },
                    })
                }
            });
            if res.is_ok()
                && let Some(r) = self.robot_ref(robot)
                && let Some(v) = armed.get_mut(usize::from(r.segment))
            {
                v.push(r.node);
            }
            out.insert(robot, res);
        }
        (out, armed)
    }

    /// Starts the armed nodes of every segment (`armed[segment]`, from [`Self::arm`]) together.
    /// A start is never repeated (a late start would move a robot out of step with its
    /// neighbours), so a robot silent to it is asked its status: one no longer armed heard the
    /// start and lost only its reply; one still armed did not hear it and is an error (and
    /// stopped, so that it does not start on a later sync pulse).
    pub fn start(&mut self, armed: &[Vec<NodeId>]) -> PerRobot<()> {
        let mut out = self.start_once(armed);
        let silent: Vec<(usize, Request)> = out
            .iter()
            .filter(|(_, r)| matches!(r, Err(CommandError::Timeout { .. })))
            .map(|(r, _)| (*r, Request::Status))
            .collect();
        if silent.is_empty() {
            return out;
        }
        let mut still_armed = Vec::new();
        for (r, a) in self.unicast(&silent) {
            match a {
                Ok(Answer {
                    reply: Reply::Status(s),
                    ..
                }) if !s.flags.contains(tessera_protocol::Status::ARMED) => {
                    out.remove(&r);
                }
                Ok(Answer {
                    reply: Reply::Status(_),
                    ..
                }) => still_armed.push((r, Request::Stop)),
                _ => {}
            }
        }
        if !still_armed.is_empty() {
            let _ = self.unicast(&still_armed);
        }
        out
    }

    fn start_once(&mut self, armed: &[Vec<NodeId>]) -> PerRobot<()> {
        let mut out: PerRobot<()> = BTreeMap::new();
        let starts = self.fleet.each(|e| {
            let mine = armed
                .get(usize::from(e.segment))
                .cloned()
                .unwrap_or_default();
            if mine.is_empty() {
                return Ok(Vec::new());
            }
            match e.transport().pulse_sync() {
                Ok(true) => Ok(Vec::new()),
                _ => e
                    .broadcast(Address::Segment, Request::Start, &mine)
                    .map(|g| g.missing),
            }
        });
        for (seg, s) in starts.into_iter().enumerate() {
            match s {
                Ok(missing) => {
                    for n in missing {
                        if let Some(r) = self.robot_of(crate::engine::RobotRef {
                            segment: seg as u16,
                            node: n,
                        }) {
                            out.insert(
                                r,
                                Err(CommandError::Timeout {
                                    target: Target {
                                        segment: seg as u16,
                                        address: Address::Node(n),
                                    },
                                    command: tessera_protocol::CommandCode::Start,
                                    attempts: 1,
                                    timeout_ms: 0,
                                }),
                            );
                        }
                    }
                }
                Err(err) => tracing::error!(segment = seg, error = %err, "start failed"),
            }
        }
        out
    }
}
