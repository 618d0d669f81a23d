//! The request engine of one segment, and [`Fleet`], which drives all segments at once.
//!
//! * Every request gets the next 6-bit sequence number of its destination
//!   (`tessera_protocol::Seq`); a reply matches a request by command, sender and sequence.
//! * Unanswered requests are retried up to [`EngineConfig::retries`] times with a fresh
//!   sequence number, as the protocol's command table allows ([`Repeat`]): never those that
//!   must not run twice (`goto_relative`, `start`, data frames). A repeat refused because the
//!   lost first attempt already took effect (already armed, already in its datum, the
//!   application already booted: [`CommandCode::already_done`]) counts as success
//!   ([`Answer::repeat_done`]). A reply to an abandoned attempt is reported as a late-reply
//!   event, never silently dropped.
//! * Group requests collect the answer of every node of the expected set; nodes that stay
//!   silent are asked again one by one, and still-silent ones are reported by name.
//! * Collision and fault reports are delivered as [`Event`]s and update the [`Safety`] state
//!   that every request is checked against before it is sent.
//! * Many unicast requests are pipelined ([`SegmentEngine::request_many`], window
//!   [`EngineConfig::window`]), which keeps the bus busy while each node answers.

pub mod error;
pub mod fleet;
pub mod safety;
mod types;

use std::collections::{HashMap, VecDeque};
use std::time::Duration;

use tessera_protocol::{
    Address, CommandCode, Frame, Message, NodeId, Origin, Repeat, Reply, ReplyCode, Request, Seq,
    Status,
};

pub use error::{CommandError, RobotRef, Target};
pub use fleet::Fleet;
pub use safety::Safety;
pub use types::{Answer, EngineConfig, EngineStats, Event, EventKind, GroupResult};

use crate::time::BusTime;
use crate::transport::{TimedFrame, Transport, TransportError};

/// Whether the protocol's command table allows repeating `cmd` after a lost reply.
fn retry_safe(cmd: CommandCode) -> bool {
    cmd.info().repeat != Repeat::Never
}

/// The answer to a repeat (`attempt > 0`): a refusal that shows the earlier attempt took
/// effect becomes success, marked [`Answer::repeat_done`].
fn settle_repeat(command: CommandCode, attempt: u32, a: Answer) -> Answer {
    if attempt == 0 || a.code.is_ok() || command.info().repeat != Repeat::IfDone {
        return a;
    }
    let status = match a.reply {
        Reply::Rejected(s) => s,
        _ => Status::EMPTY,
    };
    if command.already_done(a.code, status) {
        Answer {
            code: ReplyCode::Ok,
            repeat_done: true,
            ..a
        }
    } else {
        a
    }
}

/// The request engine of one segment.
pub struct SegmentEngine<T> {
    /// Segment number (for names in errors).
    pub segment: u16,
    transport: T,
    /// Policy.
    pub config: EngineConfig,
    seqs: HashMap<Address, Seq>,
    /// Safety state.
    pub safety: Safety,
    events: Vec<Event>,
    /// Counters.
    pub stats: EngineStats,
    /// Submitted tickets not collected yet, and answers that arrived for them early.
    outstanding: std::collections::HashSet<Key>,
    stash: HashMap<Key, Answer>,
}

type Key = (CommandCode, Address, u8);

/// A request sent with [`SegmentEngine::submit`], waiting for its answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Ticket {
    key: Key,
}

impl Ticket {
    /// A ticket that never matches (a request that could not be sent).
    pub fn none() -> Self {
        Self {
            key: (CommandCode::UpdateData, Address::Segment, 0),
        }
    }
}

impl<T: Transport> SegmentEngine<T> {
    /// An engine for `transport`, segment number `segment`.
    pub fn new(segment: u16, transport: T, config: EngineConfig) -> Self {
        Self {
            segment,
            transport,
            config,
            seqs: HashMap::new(),
            safety: Safety::default(),
            events: Vec::new(),
            stats: EngineStats::default(),
            outstanding: Default::default(),
            stash: HashMap::new(),
        }
    }

    /// The transport.
    pub fn transport(&mut self) -> &mut T {
        &mut self.transport
    }

    /// The transport, shared.
    pub fn transport_ref(&self) -> &T {
        &self.transport
    }

    /// The segment's clock.
    pub fn now(&self) -> BusTime {
        self.transport.now()
    }

    /// Events received so far (collisions, faults, late replies), removed from the engine.
    pub fn take_events(&mut self) -> Vec<Event> {
        std::mem::take(&mut self.events)
    }

    /// Events received so far, kept.
    pub fn events(&self) -> &[Event] {
        &self.events
    }

    fn robot(&self, a: Address) -> Option<RobotRef> {
        match a {
            Address::Node(node) => Some(RobotRef {
                segment: self.segment,
                node,
            }),
            _ => None,
        }
    }

    fn target(&self, address: Address) -> Target {
        Target {
            segment: self.segment,
            address,
        }
    }

    fn next_seq(&mut self, a: Address) -> Seq {
        let s = self.seqs.entry(a).or_default();
        *s = s.next();
        *s
    }

    fn encode(&mut self, address: Address, req: Request) -> Result<(Frame, Seq), CommandError> {
        let command = req.command();
        if let Err(reason) = self.safety.check(address, &req) {
            return Err(CommandError::Unsafe {
                target: self.target(address),
                command,
                reason,
            });
        }
        let seq = self.next_seq(address);
        let msg = Message::request(address, seq, req).map_err(|e| CommandError::Encode {
            target: self.target(address),
            command,
            reason: e.to_string(),
        })?;
        Ok((msg.to_frame(), seq))
    }

    fn send(
        &mut self,
        frame: &Frame,
        address: Address,
        command: CommandCode,
    ) -> Result<(), CommandError> {
        self.stats.requests += 1;
        if command == CommandCode::Stop && address.is_group() {
            self.safety.stopped = true;
        }
        self.transport
            .send(frame)
            .map_err(|source| CommandError::Transport {
                target: Target {
                    segment: self.segment,
                    address,
                },
                command,
                source,
            })
    }

    /// Sends a frame that expects no answer (trajectory data, firmware chunks).
    pub fn send_data(&mut self, frame: &Frame) -> Result<(), TransportError> {
        self.stats.data_frames += 1;
        self.transport.send(frame)
    }

    /// Decodes one received frame: reports become events, replies are returned.
    fn dispatch(&mut self, f: TimedFrame) -> Option<(Key, Answer)> {
        match Message::decode(&f.frame) {
            Ok(Message::Reply { header, reply }) => {
                let robot = self.robot(header.address);
                if header.command.info().origin == Origin::Node {
                    if let Address::Node(n) = header.address {
                        self.safety.saw_fault(n);
                    }
                    let kind = match reply {
                        Reply::Collision {
                            axes,
                            current_ma,
                            angle,
                        } => EventKind::Collision {
                            axes,
                            current_ma,
                            angle,
                        },
                        Reply::Fault {
                            kind,
                            status,
                            detail,
                        } => EventKind::Fault {
                            kind,
                            status,
                            detail,
                        },
                        other => EventKind::Undecodable(format!("{other:?}")),
                    };
                    tracing::warn!(segment = self.segment, robot = ?robot, event = ?kind, "report");
                    self.events.push(Event {
                        time: f.time,
                        robot,
                        kind,
                    });
                    return None;
                }
                if let (Address::Node(n), Reply::Status(s)) = (header.address, reply) {
                    self.safety.saw_status(n, s.flags);
                }
                if let (Address::Node(n), Reply::Rejected(s)) = (header.address, reply) {
                    self.safety.saw_status(n, s);
                }
                Some((
                    (header.command, header.address, header.seq.get()),
                    Answer {
                        code: header.reply,
                        reply,
                        time: f.time,
                        from: header.address,
                        repeat_done: false,
                    },
                ))
            }
            Ok(_) => None, // another host's traffic on a shared bus
            Err(e) => {
                self.events.push(Event {
                    time: f.time,
                    robot: None,
                    kind: EventKind::Undecodable(format!("{}: {e}", f.frame)),
                });
                None
            }
        }
    }

    fn late(&mut self, key: Key, a: Answer) {
        if self.outstanding.contains(&key) {
            // The answer of a submitted request collected later: keep it for `collect`.
            self.stash.insert(key, a);
            return;
        }
        tracing::debug!(segment = self.segment, from = %a.from, command = %key.0, "late reply");
        self.events.push(Event {
            time: a.time,
            robot: self.robot(a.from),
            kind: EventKind::LateReply {
                command: key.0,
                code: a.code,
            },
        });
    }

    /// Lets the bus run until `t`, dispatching whatever arrives (reports become events).
    pub fn wait_until(&mut self, t: BusTime) -> Result<(), TransportError> {
        while let Some(f) = self.transport.recv_until(t)? {
            if let Some((k, a)) = self.dispatch(f) {
                self.late(k, a);
            }
        }
        Ok(())
    }

    /// Lets the bus run for `d`.
    pub fn wait(&mut self, d: Duration) -> Result<(), TransportError> {
        let t = self.now() + d;
        self.wait_until(t)
    }

    /// One request to one node.
    pub fn request(&mut self, node: NodeId, req: Request) -> Result<Answer, CommandError> {
        self.request_many(&[(node, req)]).pop().unwrap_or_else(|| {
            Err(CommandError::Encode {
                target: self.target(Address::Node(node)),
                command: req.command(),
                reason: "internal: no result".into(),
            })
        })
    }

    /// One request that must succeed: a refusal becomes [`CommandError::Refused`].
    pub fn request_ok(&mut self, node: NodeId, req: Request) -> Result<Reply, CommandError> {
        let a = self.request(node, req)?;
        self.ok(Address::Node(node), req.command(), a)
    }

    /// Converts a refusal into an error naming the robot and command.
    pub fn ok(
        &self,
        address: Address,
        command: CommandCode,
        a: Answer,
    ) -> Result<Reply, CommandError> {
        if a.code.is_ok() {
            Ok(a.reply)
        } else {
            let status = match a.reply {
                Reply::Rejected(s) => s,
                _ => Status::EMPTY,
            };
            Err(CommandError::Refused {
                target: self.target(address),
                command,
                code: a.code,
                status,
            })
        }
    }

    /// Many unicast requests, pipelined; results in input order.
    pub fn request_many(
        &mut self,
        reqs: &[(NodeId, Request)],
    ) -> Vec<Result<Answer, CommandError>> {
        self.request_many_from(reqs, 0)
    }

    /// [`Self::request_many`] of requests that may already have reached their nodes (their
    /// replies were lost): each counts as a repeat, so a refusal that shows the earlier
    /// attempt took effect is success ([`Answer::repeat_done`]).
    pub fn request_many_repeat(
        &mut self,
        reqs: &[(NodeId, Request)],
    ) -> Vec<Result<Answer, CommandError>> {
        self.request_many_from(reqs, 1)
    }

    /// [`Self::request_many`] where each request is already attempt `first_attempt` (the
    /// unicast repeats of a group request some nodes did not answer).
    fn request_many_from(
        &mut self,
        reqs: &[(NodeId, Request)],
        first_attempt: u32,
    ) -> Vec<Result<Answer, CommandError>> {
        let mut results: Vec<Option<Result<Answer, CommandError>>> =
            (0..reqs.len()).map(|_| None).collect();
        let mut queue: VecDeque<(usize, u32)> =
            (0..reqs.len()).map(|i| (i, first_attempt)).collect();
        let mut inflight: HashMap<Key, (usize, u32, BusTime)> = HashMap::new();
        let timeout = self.config.reply_timeout;
        loop {
            while inflight.len() < self.config.window.max(1) {
                let Some((i, attempt)) = queue.pop_front() else {
                    break;
                };
                let Some(&(node, req)) = reqs.get(i) else {
                    continue;
                };
                let addr = Address::Node(node);
                match self.encode(addr, req) {
                    Err(e) => results[i] = Some(Err(e)),
                    Ok((frame, seq)) => {
                        if let Err(e) = self.send(&frame, addr, req.command()) {
                            results[i] = Some(Err(e));
                            continue;
                        }
                        if !req.command().info().replies {
                            continue;
                        }
                        let deadline = self.now() + timeout;
                        inflight.insert((req.command(), addr, seq.get()), (i, attempt, deadline));
                    }
                }
            }
            if inflight.is_empty() && queue.is_empty() {
                break;
            }
            let Some(earliest) = inflight.values().map(|v| v.2).min() else {
                continue;
            };
            match self.transport.recv_until(earliest) {
                Ok(Some(f)) => {
                    if let Some((key, a)) = self.dispatch(f) {
                        match inflight.remove(&key) {
                            Some((i, attempt, _)) => {
                                if let (CommandCode::ClearFault, Address::Node(n)) = (key.0, key.1)
                                    && a.code.is_ok()
                                {
                                    self.safety.cleared(n);
                                }
                                let a = settle_repeat(key.0, attempt, a);
                                if a.repeat_done {
                                    self.stats.repeats_done += 1;
                                }
                                results[i] = Some(Ok(a));
                            }
                            None => self.late(key, a),
                        }
                    }
                }
                Ok(None) => {
                    let now = self.now();
                    let expired: Vec<Key> = inflight
                        .iter()
                        .filter(|(_, v)| v.2 <= now)
                        .map(|(k, _)| *k)
                        .collect();
                    for k in expired {
                        let Some((i, attempt, _)) = inflight.remove(&k) else {
                            continue;
                        };
                        if attempt < self.config.retries && retry_safe(k.0) {
                            self.stats.retries += 1;
                            queue.push_front((i, attempt + 1));
                        } else {
                            self.stats.timeouts += 1;
                            results[i] = Some(Err(CommandError::Timeout {
                                target: self.target(k.1),
                                command: k.0,
                                attempts: attempt + 1,
                                timeout_ms: timeout.as_millis() as u64,
                            }));
                        }
                    }
                }
                Err(source) => {
                    for (k, (i, _, _)) in inflight.drain() {
                        results[i] = Some(Err(CommandError::Transport {
                            target: Target {
                                segment: self.segment,
                                address: k.1,
                            },
                            command: k.0,
                            source: TransportError::Closed(source.to_string()),
                        }));
                    }
                    for (i, _) in queue.drain(..) {
                        let cmd = reqs.get(i).map_or(CommandCode::Status, |r| r.1.command());
                        results[i] = Some(Err(CommandError::Transport {
                            target: self.target(Address::Segment),
                            command: cmd,
                            source: TransportError::Closed(source.to_string()),
                        }));
                    }
                }
            }
        }
        results
            .into_iter()
            .zip(reqs)
            .map(|(r, (node, req))| {
                r.unwrap_or_else(|| {
                    Err(CommandError::Encode {
                        target: Target {
                            segment: self.segment,
                            address: Address::Node(*node),
                        },
                        command: req.command(),
                        reason: "internal: request never completed".into(),
                    })
                })
            })
            .collect()
    }

    /// A group request that every node of `expected` must answer. Silent nodes are asked again
    /// one by one (when the command may be repeated); still-silent ones are in `missing`.
    pub fn broadcast(
        &mut self,
        address: Address,
        req: Request,
        expected: &[NodeId],
    ) -> Result<GroupResult, CommandError> {
        let command = req.command();
        let (frame, seq) = self.encode(address, req)?;
        self.send(&frame, address, command)?;
        let mut result = GroupResult::default();
        if !command.info().replies {
            return Ok(result);
        }
        let want: std::collections::BTreeSet<NodeId> = expected.iter().copied().collect();
        let mut deadline = self.now() + self.config.reply_timeout;
        while result.answers.len() < want.len() || want.is_empty() {
            let got =
                self.transport
                    .recv_until(deadline)
                    .map_err(|source| CommandError::Transport {
                        target: self.target(address),
                        command,
                        source,
                    })?;
            let Some(f) = got else { break };
            let Some((key, a)) = self.dispatch(f) else {
                continue;
            };
            match (key.0 == command && key.2 == seq.get(), a.from) {
                (true, Address::Node(n)) => {
                    deadline = a.time + self.config.reply_timeout;
                    if want.contains(&n) {
                        if command == CommandCode::ClearFault && a.code.is_ok() {
                            self.safety.cleared(n);
                        }
                        result.answers.insert(n, a);
                    } else {
                        result.unexpected.push(n);
                    }
                }
                _ => self.late(key, a),
            }
        }
        let silent: Vec<NodeId> = want
            .iter()
            .filter(|n| !result.answers.contains_key(n))
            .copied()
            .collect();
        if !silent.is_empty() && retry_safe(command) && self.config.retries > 0 {
            // A silent node may have acted on the group request and lost its reply: the
            // unicast is its second attempt.
            let reqs: Vec<(NodeId, Request)> = silent.iter().map(|n| (*n, req)).collect();
            for (n, r) in silent.iter().zip(self.request_many_from(&reqs, 1)) {
                match r {
                    Ok(a) => {
                        result.answers.insert(*n, a);
                    }
                    Err(_) => result.missing.push(*n),
                }
            }
        } else {
            result.missing = silent;
        }
        Ok(result)
    }

    /// A request any node may answer (UID search and assignment of unassigned nodes): the
    /// first answer, or `None` after the reply timeout.
    pub fn probe(
        &mut self,
        address: Address,
        req: Request,
    ) -> Result<Option<Answer>, CommandError> {
        let command = req.command();
        let (frame, seq) = self.encode(address, req)?;
        self.send(&frame, address, command)?;
        let deadline = self.now() + self.config.reply_timeout;
        loop {
            let got =
                self.transport
                    .recv_until(deadline)
                    .map_err(|source| CommandError::Transport {
                        target: self.target(address),
                        command,
                        source,
                    })?;
            let Some(f) = got else { return Ok(None) };
            let Some((key, a)) = self.dispatch(f) else {
                continue;
            };
            if key.0 == command && key.2 == seq.get() {
                return Ok(Some(a));
            }
            self.late(key, a);
        }
    }

    /// Sends a request without waiting; its answer is picked up by [`Self::collect`].
    pub fn submit(&mut self, node: NodeId, req: Request) -> Result<Ticket, CommandError> {
        let addr = Address::Node(node);
        let (frame, seq) = self.encode(addr, req)?;
        self.send(&frame, addr, req.command())?;
        let key = (req.command(), addr, seq.get());
        self.outstanding.insert(key);
        Ok(Ticket { key })
    }

    /// Waits for the answers of `tickets`. `queued` is the bus time of frames sent but maybe
    /// not yet on the bus (the deadline starts after it); every answer extends the deadline by
    /// the reply timeout. `None` for tickets never answered (counted as timeouts).
    pub fn collect(&mut self, tickets: &[Ticket], queued: Duration) -> Vec<Option<Answer>> {
        let mut out: Vec<Option<Answer>> = vec![None; tickets.len()];
        let mut index: HashMap<Key, usize> = HashMap::new();
        for (i, t) in tickets.iter().enumerate() {
            self.outstanding.remove(&t.key);
            match self.stash.remove(&t.key) {
                Some(a) => out[i] = Some(a),
                None => {
                    index.insert(t.key, i);
                }
            }
        }
        let mut deadline = self.now() + queued + self.config.reply_timeout;
        while !index.is_empty() {
            let Ok(Some(f)) = self.transport.recv_until(deadline) else {
                break;
            };
            let Some((key, a)) = self.dispatch(f) else {
                continue;
            };
            match index.remove(&key) {
                Some(i) => {
                    deadline = deadline.max(a.time + self.config.reply_timeout);
                    out[i] = Some(a);
                }
                None => self.late(key, a),
            }
        }
        self.stats.timeouts += index.len() as u64;
        out
    }

    /// Releases the emergency-stop latch (moves allowed again).
    pub fn release_stop(&mut self) {
        self.safety.stopped = false;
    }
}
