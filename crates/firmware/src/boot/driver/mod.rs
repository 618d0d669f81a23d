//! The host side of an update, as a transport-agnostic, allocation-free state machine: it says
//! which frame to send next or how long to wait, and is told every frame the bus delivers.
//! The segment simulator ([`super::sim`]) and `tessera bench update-model` drive it against
//! simulated nodes; `tessera firmware update` uses the host crate's driver
//! (`tessera_host::fleet::update`) over real transports and the digital twin.
//!
//! Flow, designed so that a whole segment costs little more than one stream of the image:
//!
//! 1. `update_begin` to the group (every node answers); unicast retries to the silent ones.
//! 2. The 8 header chunks, then a pause of [`DriverConfig::erase_wait_us`] while every node
//!    checks the header and pre-erases its staging pages (they stall and drop frames meanwhile).
//! 3. Every body chunk once, back to back. Nodes program each as it arrives (82 us < the
//!    ~140 us frame), so no per-chunk acknowledgement is needed.
//! 4. `update_end` to the group: each node verifies and answers `Ok` (installing),
//!    `Incomplete` with its missing count, or a refusal.
//! 5. Repair, one node at a time, only for nodes that are not done: unicast
//!    `update_query_missing` gives the next missing run; the run is re-sent (to the session, so
//!    other nodes just ignore duplicates); then `update_end` again. Nodes found in the
//!    application are rebooted into the bootloader and restarted; refused checksums restart.
//! 6. `boot_application` to the group (or to each verified node if some failed); a node still
//!    copying starts when its copy is done.

use tessera_protocol::timing::frame_bits;
use tessera_protocol::{
    Address, CommandCode, Frame, Message, NodeId, ReplyCode, Request, Seq, crc::crc32,
};

mod replies;

use super::slot;
use crate::layout::PAGE_ERASE_MAX_US;

/// Settings of one update run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriverConfig {
    /// Update session number (0-31) the chunks carry.
    pub session: u8,
    /// Address of the group requests (segment, module, board; a node for a unicast update).
    pub group: Address,
    /// Wait for a reply before counting it lost, microseconds. It must exceed the longest
    /// flash stall of a node, during which its CPU does not run and frames wait in the receive
    /// FIFO: one install step, a page erase and 256 programs, 24.5 + 256 x 0.091 = 48 ms at
    /// the DS12589 maxima. Default 50 ms; it costs time only when a node stays silent.
    pub reply_timeout_us: u32,
    /// Extra wait per expected reply of a group request (replies queue up behind each other:
    /// an 8-byte reply takes up to 160 us at 1 Mbit/s).
    pub per_reply_us: u32,
    /// Pause after the header for the pre-erase (default: the image's staging pages at the
    /// maximum erase time, DS12589).
    pub erase_wait_us: u32,
    /// Wait after `reboot_to_bootloader` to a node found in its application, microseconds.
    /// ASSUMPTION: 50 ms (reset, clock start-up, boot-status scan).
    pub reboot_wait_us: u32,
    /// Tries per request and node before giving up on the node.
    pub retries: u8,
    /// Send `boot_application` at the end.
    pub boot: bool,
    /// Times the 8 header chunks are sent before the pre-erase pause. A node that misses one
    /// stays in `WaitingHeader` and drops the whole stream (it cannot program before its
    /// staging is erased), so repeating 8 frames (~1.1 ms) saves a full re-stream per such
    /// node. Default 2.
    pub header_repeats: u8,
}

impl DriverConfig {
    /// Defaults for an image of `image_len` bytes to `group`.
    pub fn new(session: u8, group: Address, image_len: u32) -> Self {
        Self {
            session,
            group,
            reply_timeout_us: 50_000,
            per_reply_us: 200,
            erase_wait_us: u32::from(slot::pages_for(image_len)) * PAGE_ERASE_MAX_US + 2_000,
            reboot_wait_us: 50_000,
            retries: 4,
            boot: true,
            header_repeats: 2,
        }
    }
}

/// What the driver wants next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriverStep {
    /// Put this frame on the bus.
    Send(Frame),
    /// Nothing to send before `until_us` (or before a frame arrives): wait.
    Wait {
        /// Clock reading to call [`BroadcastUpdate::poll`] again at the latest.
        until_us: u32,
    },
    /// Finished: see [`BroadcastUpdate::report`].
    Done,
}

/// Where one node stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NodeOutcome {
    /// Not finished yet.
    Working,
    /// Verified the image (installing or installed).
    Verified,
    /// Verified and acknowledged `boot_application`.
    Booted,
    /// Refused the image (wrong hardware, too large, bad header, flash error...).
    Refused(ReplyCode),
    /// Did not answer after [`DriverConfig::retries`] tries.
    NoAnswer,
}

/// Counters of one run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct UpdateReport {
    /// Requests sent (group and unicast).
    pub requests: u32,
    /// Chunk frames sent, first stream included.
    pub chunk_frames: u32,
    /// Chunk frames re-sent by repairs.
    pub resent_chunks: u32,
    /// Replies received and matched.
    pub replies: u32,
    /// Bits of every frame the driver sent (exact stuffed length, interframe space included).
    pub sent_bits: u64,
    /// Nodes verified (or booted).
    pub verified: u16,
    /// Nodes refused or silent.
    pub failed: u16,
    /// Requests whose round ended on its deadline with replies missing.
    pub timeouts: u32,
    /// `Busy` replies (a node erasing or copying), each followed by a pause.
    pub busy_replies: u32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct NodeTrack {
    id: NodeId,
    outcome: NodeOutcome,
    begun: bool,
    tries: u8,
    restarts: u8,
    /// Given its one unicast `update_begin` retry.
    retried: bool,
    last_missing: u16,
    stalls: u16,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stage {
    BeginGroup,
    BeginRetry,
    Header,
    EraseWait,
    Stream,
    EndGroup,
    Repair,
    Boot,
    Done,
}

/// The repair of one node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Job {
    Query {
        from: u16,
    },
    /// Re-send chunks `next..end`; then `update_end` if they were all the node lacked
    /// (`last`), else query on from `end`.
    Resend {
        next: u16,
        end: u16,
        last: bool,
    },
    Header {
        next: u16,
    },
    Pause {
        until_us: u32,
        then_query: bool,
    },
    End,
    Begin,
    Reboot,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Round {
    command: CommandCode,
    seq: Seq,
    /// `None` for a group request.
    node: Option<usize>,
    deadline_us: u32,
    expected: u16,
    answered: u16,
}

/// A firmware update of up to `N` nodes of one segment (N = 756 for a full segment: 24 B per
/// node).
#[derive(Debug, Clone)]
pub struct BroadcastUpdate<'a, const N: usize> {
    cfg: DriverConfig,
    image: &'a [u8],
    image_crc: u32,
    chunks: u16,
    nodes: [Option<NodeTrack>; N],
    count: usize,
    stage: Stage,
    cursor: u16,
    until_us: u32,
    round: Option<Round>,
    seq: Seq,
    repair: Option<(usize, Job)>,
    report: UpdateReport,
}

/// Why a driver cannot be built.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriverError {
    /// More nodes than the driver holds.
    TooManyNodes {
        /// Nodes given.
        given: usize,
        /// Capacity.
        capacity: usize,
    },
    /// The image cannot be announced (shorter than a header, or longer than chunks can index).
    BadImage {
        /// Its length.
        len: usize,
    },
    /// Session above 31.
    BadSession(u8),
}

impl core::fmt::Display for DriverError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::TooManyNodes { given, capacity } => {
                write!(f, "{given} nodes given, the driver holds {capacity}")
            }
            Self::BadImage { len } => write!(
                f,
                "an image of {len} bytes cannot be sent (64 B .. 512 KiB)"
            ),
            Self::BadSession(s) => write!(f, "update session {s} is above 31"),
        }
    }
}

impl<'a, const N: usize> BroadcastUpdate<'a, N> {
    /// An update of `image` to `nodes` (the nodes expected to answer `cfg.group`).
    pub fn new(cfg: DriverConfig, image: &'a [u8], nodes: &[NodeId]) -> Result<Self, DriverError> {
        if nodes.len() > N {
            return Err(DriverError::TooManyNodes {
                given: nodes.len(),
                capacity: N,
            });
        }
        if image.len() < 64 || image.len() > usize::from(u16::MAX) * 8 {
            return Err(DriverError::BadImage { len: image.len() });
        }
        if cfg.session > 31 {
            return Err(DriverError::BadSession(cfg.session));
        }
        let mut tracks = [None; N];
        for (t, id) in tracks.iter_mut().zip(nodes) {
            *t = Some(NodeTrack {
                id: *id,
                outcome: NodeOutcome::Working,
                begun: false,
                tries: 0,
                restarts: 0,
                retried: false,
                last_missing: u16::MAX,
                stalls: 0,
            });
        }
        Ok(Self {
            cfg,
            image,
            image_crc: crc32(image),
            chunks: slot::chunk_count(image.len() as u32),
            nodes: tracks,
            count: nodes.len(),
            stage: Stage::BeginGroup,
            cursor: 0,
            until_us: 0,
            round: None,
            seq: Seq::default(),
            repair: None,
            report: UpdateReport::default(),
        })
    }

    /// Counters so far.
    pub fn report(&self) -> UpdateReport {
        let mut r = self.report;
        r.verified = self
            .tracks()
            .filter(|t| matches!(t.outcome, NodeOutcome::Verified | NodeOutcome::Booted))
            .count() as u16;
        r.failed = self
            .tracks()
            .filter(|t| matches!(t.outcome, NodeOutcome::Refused(_) | NodeOutcome::NoAnswer))
            .count() as u16;
        r
    }

    /// The outcome of each node, in the order given.
    pub fn outcomes(&self) -> impl Iterator<Item = (NodeId, NodeOutcome)> + '_ {
        self.tracks().map(|t| (t.id, t.outcome))
    }

    fn tracks(&self) -> impl Iterator<Item = &NodeTrack> + '_ {
        self.nodes.iter().take(self.count).flatten()
    }

    fn track_mut(&mut self, i: usize) -> Option<&mut NodeTrack> {
        self.nodes.get_mut(i).and_then(|t| t.as_mut())
    }

    fn index_of(&self, addr: Address) -> Option<usize> {
        let Address::Node(id) = addr else { return None };
        self.nodes
            .iter()
            .take(self.count)
            .position(|t| t.is_some_and(|t| t.id == id))
    }

    fn frame(&mut self, m: Message) -> DriverStep {
        let f = m.to_frame();
        self.report.sent_bits += u64::from(frame_bits(&f).with_interframe());
        DriverStep::Send(f)
    }

    fn chunk(&mut self, i: u16) -> DriverStep {
        let mut dw = [0xFF; 8];
        let start = usize::from(i) * 8;
        for (d, s) in dw.iter_mut().zip(self.image.iter().skip(start)) {
            *d = *s;
        }
        self.report.chunk_frames += 1;
        match Message::update_data(self.cfg.session, i, dw) {
            Ok(m) => self.frame(m),
            Err(_) => DriverStep::Done,
        }
    }

    /// Sends `req` to the group (`node = None`) or to node `node`, opening a reply round.
    fn request(&mut self, now_us: u32, node: Option<usize>, req: Request) -> DriverStep {
        self.seq = self.seq.next();
        let (addr, expected) = match node {
            None => (
                self.cfg.group,
                self.tracks()
                    .filter(|t| {
                        t.outcome == NodeOutcome::Working || req == Request::BootApplication
                    })
                    .count() as u16,
            ),
            Some(i) => match self.nodes.get(i).copied().flatten() {
                Some(t) => (Address::Node(t.id), 1),
                None => return DriverStep::Done,
            },
        };
        let wait = u32::from(expected) * self.cfg.per_reply_us + self.cfg.reply_timeout_us;
        self.round = Some(Round {
            command: req.command(),
            seq: self.seq,
            node,
            deadline_us: now_us.wrapping_add(wait),
            expected,
            answered: 0,
        });
        self.report.requests += 1;
        match Message::request(addr, self.seq, req) {
            Ok(m) => self.frame(m),
            Err(_) => DriverStep::Done,
        }
    }

    fn begin_request(&self) -> Request {
        Request::UpdateBegin {
            session: self.cfg.session,
            image_len: self.image.len() as u32,
            image_crc32: self.image_crc,
        }
    }

    /// Next action at time `now_us`.
    pub fn poll(&mut self, now_us: u32) -> DriverStep {
        if let Some(r) = self.round {
            let all = r.answered >= r.expected;
            if !all && !reached(now_us, r.deadline_us) {
                return DriverStep::Wait {
                    until_us: r.deadline_us,
                };
            }
            self.round = None;
            if !all {
                self.report.timeouts += 1;
            }
            self.close_round(r);
        }
        match self.stage {
            Stage::BeginGroup => {
                self.stage = Stage::BeginRetry;
                let req = self.begin_request();
                self.request(now_us, None, req)
            }
            // One unicast retry each; a node still silent is visited again by the repair stage
            // (it may be rebooting or still in its application: a late joiner).
            Stage::BeginRetry => {
                match self.first(|t| !t.begun && t.outcome == NodeOutcome::Working && !t.retried) {
                    Some(i) => {
                        if let Some(t) = self.track_mut(i) {
                            t.retried = true;
                        }
                        let req = self.begin_request();
                        self.request(now_us, Some(i), req)
                    }
                    None => {
                        self.stage = Stage::Header;
                        self.poll(now_us)
                    }
                }
            }
            Stage::Header => {
                let header = slot::HEADER_CHUNKS.min(self.chunks);
                if self.cursor < header * u16::from(self.cfg.header_repeats.max(1)) {
                    self.cursor += 1;
                    return self.chunk((self.cursor - 1) % header);
                }
                self.cursor = header;
                self.stage = Stage::EraseWait;
                self.until_us = now_us.wrapping_add(self.cfg.erase_wait_us);
                DriverStep::Wait {
                    until_us: self.until_us,
                }
            }
            Stage::EraseWait => {
                if !reached(now_us, self.until_us) {
                    return DriverStep::Wait {
                        until_us: self.until_us,
                    };
                }
                self.stage = Stage::Stream;
                self.poll(now_us)
            }
            Stage::Stream => {
                if self.cursor < self.chunks {
                    self.cursor += 1;
                    return self.chunk(self.cursor - 1);
                }
                self.stage = Stage::EndGroup;
                self.poll(now_us)
            }
            Stage::EndGroup => {
                self.stage = Stage::Repair;
                if self.first(|t| t.outcome == NodeOutcome::Working).is_none() {
                    return self.poll(now_us);
                }
                self.request(now_us, None, Request::UpdateEnd)
            }
            Stage::Repair => self.repair_step(now_us),
            Stage::Boot => self.boot_step(now_us),
            Stage::Done => DriverStep::Done,
        }
    }

    fn first(&self, f: impl Fn(&NodeTrack) -> bool) -> Option<usize> {
        self.nodes
            .iter()
            .take(self.count)
            .position(|t| t.is_some_and(|t| f(&t)))
    }

    /// A round ended: nodes of a unicast round that stayed silent lose a try.
    fn close_round(&mut self, r: Round) {
        let retries = self.cfg.retries;
        let Some(i) = r.node else { return };
        if r.answered > 0 {
            return;
        }
        let Some(t) = self.track_mut(i) else { return };
        t.tries += 1;
        if t.tries >= retries {
            self.set_outcome(i, NodeOutcome::NoAnswer);
            return;
        }
        // A silent node keeps its job and is asked again, except that a query or an end
        // becomes an `update_begin`: the application cannot encode an error reply to those
        // two (their replies are typed) and stays silent, while it answers a begin with
        // `UnknownCommand`; a bootloader in the session answers a repeated begin `Ok`.
        if let Some((k, Job::Query { .. } | Job::End)) = self.repair
            && k == i
        {
            self.repair = Some((i, Job::Begin));
        }
    }

    fn repair_step(&mut self, now_us: u32) -> DriverStep {
        if self.repair.is_none() {
            match self.first(|t| t.outcome == NodeOutcome::Working) {
                Some(i) => self.repair = Some((i, Job::Query { from: 0 })),
                None => {
                    self.stage = Stage::Boot;
                    self.cursor = 0;
                    return self.poll(now_us);
                }
            }
        }
        let Some((i, job)) = self.repair else {
            return DriverStep::Done;
        };
        if self
            .nodes
            .get(i)
            .copied()
            .flatten()
            .is_none_or(|t| t.outcome != NodeOutcome::Working)
        {
            self.repair = None;
            return self.repair_step(now_us);
        }
        match job {
            Job::Query { from } => self.request(
                now_us,
                Some(i),
                Request::UpdateQueryMissing { from_chunk: from },
            ),
            Job::Resend { next, end, last } => {
                let step = self.chunk(next);
                self.report.resent_chunks += 1;
                let job = if next + 1 < end {
                    Job::Resend {
                        next: next + 1,
                        end,
                        last,
                    }
                } else if last {
                    Job::End
                } else {
                    Job::Query { from: end }
                };
                self.repair = Some((i, job));
                step
            }
            Job::Header { next } => {
                let step = self.chunk(next);
                self.report.resent_chunks += 1;
                let job = if next + 1 < slot::HEADER_CHUNKS {
                    Job::Header { next: next + 1 }
                } else {
                    Job::Pause {
                        until_us: now_us.wrapping_add(self.cfg.erase_wait_us),
                        then_query: true,
                    }
                };
                self.repair = Some((i, job));
                step
            }
            Job::Pause {
                until_us,
                then_query,
            } => {
                if !reached(now_us, until_us) {
                    return DriverStep::Wait { until_us };
                }
                self.repair = Some((
                    i,
                    if then_query {
                        Job::Query { from: 0 }
                    } else {
                        Job::Begin
                    },
                ));
                self.repair_step(now_us)
            }
            Job::End => self.request(now_us, Some(i), Request::UpdateEnd),
            Job::Begin => {
                let req = self.begin_request();
                self.request(now_us, Some(i), req)
            }
            Job::Reboot => self.request(now_us, Some(i), Request::RebootToBootloader),
        }
    }

    fn boot_step(&mut self, now_us: u32) -> DriverStep {
        if !self.cfg.boot {
            self.stage = Stage::Done;
            return DriverStep::Done;
        }
        let all_verified = self.tracks().all(|t| t.outcome == NodeOutcome::Verified);
        if all_verified && self.cursor == 0 && self.count > 1 {
            self.cursor = 1;
            return self.request(now_us, None, Request::BootApplication);
        }
        match self.first(|t| t.outcome == NodeOutcome::Verified) {
            Some(i) => self.request(now_us, Some(i), Request::BootApplication),
            None => {
                self.stage = Stage::Done;
                DriverStep::Done
            }
        }
    }
}

/// True once the wrapping clock `now` has reached `t` (within half the clock range).
fn reached(now: u32, t: u32) -> bool {
    now.wrapping_sub(t) < u32::MAX / 2
}
