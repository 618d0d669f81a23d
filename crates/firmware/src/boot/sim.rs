//! A segment simulator for updates: one host running [`BroadcastUpdate`] and many nodes
//! running the real [`Bootloader`] on [`MockBootHardware`], on one CAN bus whose time is the
//! exact stuffed length of every frame ([`tessera_protocol::timing`]). It is the model behind
//! `tessera bench update-model` and the broadcast tests; the digital twin (`tessera-twin`)
//! models the same bus with bit-timed arbitration, error frames and whole MCUs.
//!
//! What it models:
//! - bus time: every frame (host requests, chunks, every node's reply) occupies the bus for
//!   its exact bit count; frames do not overlap (a reply burst delays the host's next frame);
//! - flash stalls: the G431 has one flash bank, so while a node erases (22 ms typical) or
//!   programs (82 us) its CPU stalls; frames arriving meanwhile wait in the FDCAN receive FIFO
//!   (3 elements, RM0440 44.3.3) and further ones are lost for that node (counted as overruns);
//! - per-node losses: a caller's function decides, per node and frame, whether the node misses
//!   it (CAN itself retransmits corrupted frames, so real losses are overruns, nodes off the
//!   bus and resets; random independent loss is a pessimistic stress case);
//! - outages: a node can be unpowered for a window and reboot at its end (late joiners,
//!   resets mid-transfer);
//! - the application: a node that started its application answers bootloader commands with
//!   `UnknownCommand` and `reboot_to_bootloader` with `Ok` followed by a reset into the
//!   bootloader, as the real application does.
//!
//! Not modelled: arbitration interleaving of replies with host frames, CPU time of the CRC
//! check at `update_end` (about 6 ms for 48 KB on the chip), error frames.

use tessera_protocol::timing::{BITRATE, frame_bits};
use tessera_protocol::{Direction, Frame, Id, Message, Reply, ReplyCode, Request, Status, decode};

use super::driver::{BroadcastUpdate, DriverStep};
use super::mock::MockBootHardware;
use super::{BootAction, BootConfig, Bootloader, PAGE_ERASE_TYP_US};
use crate::flash::mem::FlashCounters;
use crate::hw::CanTx;
use crate::layout::DOUBLE_WORD_PROGRAM_TYP_US;

/// Time resolution of the simulator's waits, microseconds.
const WAIT_STEP_US: u32 = 500;

/// Receive FIFO depth of the STM32G4 FDCAN (RX FIFO 0: 3 elements, RM0440).
pub const RX_FIFO_DEPTH: usize = 3;

/// One simulated node.
#[derive(Clone)]
pub struct SimNode {
    /// Its bootloader.
    pub bl: Bootloader,
    /// Its MCU.
    pub hw: MockBootHardware,
    /// The application is running (started by the bootloader).
    pub running_app: bool,
    /// Unpowered from `.0` to `.1` (microseconds of simulated time); reboots at `.1`.
    pub outage: Option<(u32, u32)>,
    /// Frames lost to the loss function.
    pub lost: u32,
    /// Frames lost because the receive FIFO was full during a flash stall.
    pub overruns: u32,
    free_at_us: u32,
    fifo: [Option<Frame>; RX_FIFO_DEPTH],
    counters: FlashCounters,
    rebooted: bool,
}

impl SimNode {
    /// A node on `hw`, booted at time 0.
    pub fn new(hw: MockBootHardware) -> Self {
        let mut n = Self {
            bl: Bootloader::new(BootConfig::default()),
            counters: hw.flash.counters(),
            hw,
            running_app: false,
            outage: None,
            lost: 0,
            overruns: 0,
            free_at_us: 0,
            fifo: [None; RX_FIFO_DEPTH],
            rebooted: false,
        };
        n.bl.boot(&mut n.hw);
        n.account(0);
        n
    }

    fn powered(&self, now_us: u32) -> bool {
        !self
            .outage
            .is_some_and(|(from, to)| now_us >= from && now_us < to)
    }

    /// Flash time of the operations since the last call, from time `start_us`.
    fn account(&mut self, start_us: u32) {
        let c = self.hw.flash.counters();
        let busy = (c.erases - self.counters.erases) * PAGE_ERASE_TYP_US
            + (c.programs - self.counters.programs) * DOUBLE_WORD_PROGRAM_TYP_US;
        self.counters = c;
        self.free_at_us = self.free_at_us.max(start_us) + busy;
    }

    fn reboot(&mut self, now_us: u32) {
        self.hw.flash.power_cycle();
        self.hw.tx = [None; super::mock::BOOT_TX_DEPTH];
        self.fifo = [None; RX_FIFO_DEPTH];
        self.running_app = false;
        self.hw.now_us = now_us;
        self.bl = Bootloader::new(BootConfig::default());
        self.bl.boot(&mut self.hw);
        self.free_at_us = now_us;
        self.account(now_us);
    }

    fn handle(&mut self, frame: &Frame, at_us: u32) {
        self.hw.now_us = at_us;
        if self.running_app {
            self.application(frame);
        } else {
            self.bl.on_can_frame(&mut self.hw, frame);
        }
        self.account(at_us);
    }

    /// The application's answers to what the update driver sends.
    fn application(&mut self, frame: &Frame) {
        let Ok(Message::Request { header, request }) = decode(frame) else {
            return;
        };
        let Some(id) = self.bl.node.id else { return };
        if header.direction != Direction::ToNode || !header.address.reaches(id) {
            return;
        }
        // As `crate::can` does: `UnknownCommand` where the protocol can encode it; the typed
        // replies of query and end cannot carry a rejection, so those stay unanswered.
        let code = match request {
            Request::RebootToBootloader => ReplyCode::Ok,
            Request::UpdateBegin { .. } | Request::BootApplication => ReplyCode::UnknownCommand,
            _ => return,
        };
        let reply = if code.is_ok() {
            Reply::Ack
        } else {
            Reply::Rejected(Status::EMPTY)
        };
        if let Ok(m) = Message::reply_from(id, header.command, header.seq, code, reply) {
            let _ = self.hw.transmit(&m.to_frame());
        }
        if request == Request::RebootToBootloader {
            self.hw.boot_request = true;
            self.rebooted = true;
        }
    }

    /// A frame on the bus at `now_us`.
    fn receive(&mut self, frame: &Frame, now_us: u32) {
        if !self.powered(now_us) {
            self.lost += 1;
            return;
        }
        if now_us < self.free_at_us {
            match self.fifo.iter_mut().find(|f| f.is_none()) {
                Some(slot) => *slot = Some(*frame),
                None => self.overruns += 1,
            }
            return;
        }
        self.handle(frame, now_us);
    }

    /// Runs the node up to `now_us`: queued frames, deferred flash work, the boot window.
    fn service(&mut self, now_us: u32) {
        if let Some((_, to)) = self.outage
            && now_us >= to
        {
            self.outage = None;
            self.reboot(to);
        }
        if !self.powered(now_us) {
            return;
        }
        for _ in 0..10_000 {
            if self.rebooted {
                self.rebooted = false;
                self.reboot(self.free_at_us.max(now_us));
            }
            if self.free_at_us > now_us {
                return;
            }
            let at = self.free_at_us;
            if let Some(f) = self.fifo.first().copied().flatten() {
                self.fifo.rotate_left(1);
                if let Some(last) = self.fifo.last_mut() {
                    *last = None;
                }
                self.handle(&f, at);
                continue;
            }
            if self.running_app {
                return;
            }
            self.hw.now_us = now_us;
            let action = self.bl.poll(&mut self.hw);
            self.account(at);
            match action {
                BootAction::Busy => {}
                BootAction::StartApplication { .. } => {
                    self.running_app = true;
                    return;
                }
                BootAction::Sleep => return,
            }
        }
    }
}

/// Bus and time totals of a simulated run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SimReport {
    /// Simulated time at the end, microseconds (bus frames plus every wait).
    pub wall_us: u64,
    /// Bits of the host's frames (stuffed, interframe space included).
    pub host_bits: u64,
    /// Bits of the nodes' replies.
    pub reply_bits: u64,
    /// Host frames.
    pub host_frames: u32,
    /// Reply frames.
    pub reply_frames: u32,
    /// Frames nodes missed to the loss function or outages.
    pub lost: u32,
    /// Frames nodes missed to receive-FIFO overruns during flash stalls.
    pub overruns: u32,
    /// True if the driver finished (false: the step limit was hit).
    pub finished: bool,
}

impl SimReport {
    /// Bus busy time in seconds.
    pub fn bus_s(&self) -> f64 {
        (self.host_bits + self.reply_bits) as f64 / f64::from(BITRATE)
    }
}

/// Runs `driver` against `nodes` until it is done (or `max_steps` driver steps). `loss(k,
/// frame, now_us)` says whether node `k` misses a host frame.
pub fn run<const N: usize>(
    driver: &mut BroadcastUpdate<'_, N>,
    nodes: &mut [SimNode],
    mut loss: impl FnMut(usize, &Frame, u32) -> bool,
    max_steps: u32,
) -> SimReport {
    let mut r = SimReport::default();
    let mut now_ns: u64 = 0;
    let now_us = |ns: u64| (ns / 1000) as u32;
    for _ in 0..max_steps {
        match driver.poll(now_us(now_ns)) {
            DriverStep::Send(f) => {
                let bits = u64::from(frame_bits(&f).with_interframe());
                r.host_bits += bits;
                r.host_frames += 1;
                now_ns += bits * 1_000_000_000 / u64::from(BITRATE);
                let t = now_us(now_ns);
                for (k, n) in nodes.iter_mut().enumerate() {
                    n.service(t);
                    if loss(k, &f, t) {
                        n.lost += 1;
                    } else {
                        n.receive(&f, t);
                    }
                }
            }
            DriverStep::Wait { until_us } => {
                // Advance in steps of WAIT_STEP_US, so that a reply a node sends late (after a
                // flash stall) ends the wait when it comes, not at the deadline.
                let mut t = now_us(now_ns);
                let target = if until_us.wrapping_sub(t) < u32::MAX / 2 {
                    until_us
                } else {
                    t
                };
                loop {
                    t = target.min(t.saturating_add(WAIT_STEP_US));
                    now_ns = now_ns.max(u64::from(t) * 1000);
                    for n in nodes.iter_mut() {
                        n.service(t);
                    }
                    if t >= target || nodes.iter().any(|n| n.hw.tx.iter().any(Option::is_some)) {
                        break;
                    }
                }
            }
            DriverStep::Done => {
                r.finished = true;
                break;
            }
        }
        // Replies go on the bus one after the other.
        for n in nodes.iter_mut() {
            while let Some(reply) = n.hw.pop_tx() {
                let bits = u64::from(frame_bits(&reply).with_interframe());
                r.reply_bits += bits;
                r.reply_frames += 1;
                now_ns += bits * 1_000_000_000 / u64::from(BITRATE);
                if matches!(Id::from_raw(reply.id()), Ok(Id::Routed(_))) {
                    driver.on_frame(&reply, now_us(now_ns));
                }
            }
        }
    }
    // Let the nodes finish their installs (not bus time).
    let mut t = now_us(now_ns);
    for _ in 0..200 {
        t = t.wrapping_add(10_000);
        for n in nodes.iter_mut() {
            n.service(t);
        }
    }
    r.wall_us = now_ns / 1000;
    r.lost = nodes.iter().map(|n| n.lost).sum();
    r.overruns = nodes.iter().map(|n| n.overruns).sum();
    r
}
