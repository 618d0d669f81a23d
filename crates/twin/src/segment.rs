//! One CAN segment: up to 12 modules (36 boards, 756 positioners) and one host interface on a
//! 1 Mbit/s bus, in virtual time. This is the transport the host drives: [`Segment::send`] a
//! frame, [`Segment::advance`] the clock, [`Segment::take_received`] what came back, with
//! end-of-frame timestamps.
//!
//! Within one 500 us slice the bus runs event by event (arbitration, frames, error frames, sync
//! pulses), each delivered frame reaching every MCU's CAN-receive handler at its end of frame;
//! at the slice boundary every board ticks (all MCUs of the twin tick in phase: ASSUMPTION, one
//! clock per board distributed to its MCUs; the paper says nothing). A frame no node's
//! acceptance filter would pass is not handed to the firmware (the FDCAN filters of the board
//! drop it in hardware; the firmware's own check drops the same frames).

use std::collections::VecDeque;

use rayon::prelude::*;
use tessera_protocol::timing::frame_bits;
use tessera_protocol::{Address, Direction, Frame, Id};

use crate::board::Board;
use crate::can::{Attempt, BusStats, CanBus, ErrorCounters, ErrorState, Pending, highest_priority};
use crate::error::TwinError;
use crate::mcu::{Mcu, RunState, TICK_US};

/// Nanoseconds per control tick.
pub const TICK_NS: u64 = TICK_US * 1000;

/// A frame the host interface received.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Received {
    /// End of frame, ns of virtual time.
    pub at_ns: u64,
    /// The frame.
    pub frame: Frame,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Who {
    Host,
    Mcu { board: usize, pos: usize },
}

/// One segment.
#[derive(Debug, Clone)]
pub struct Segment {
    /// Segment number.
    pub index: usize,
    /// Boards, in (module, board) order.
    pub boards: Vec<Board>,
    /// The wire.
    pub bus: CanBus,
    /// The host interface's error counters.
    pub host_errors: ErrorCounters,
    /// Tick boards in parallel (rayon) when advancing the segment alone.
    pub parallel: bool,
    host_tx: VecDeque<Pending>,
    /// Within an advance window the boards' pending-frame notes are kept up to date and the
    /// arbitration skips boards with nothing to send; outside, every MCU is looked at.
    tx_notes_valid: bool,
    received: Vec<Received>,
    /// The host's frames with their end of frame, once asked for (recordings).
    host_sent: Option<Vec<Received>>,
    syncs: Vec<(u64, usize)>,
    now_ns: u64,
}

fn accepts(m: &Mcu, addr: Address) -> bool {
    match m.fw.node.id {
        Some(id) => addr.reaches(id),
        None => addr == Address::Unassigned,
    }
}

impl Segment {
    /// A segment of `boards` (powered off) at virtual time 0.
    pub fn new(index: usize, boards: Vec<Board>, seed: u64) -> Self {
        Self {
            index,
            boards,
            bus: CanBus::new(tessera_protocol::timing::BITRATE, seed),
            host_errors: ErrorCounters::default(),
            parallel: true,
            host_tx: VecDeque::new(),
            tx_notes_valid: false,
            received: Vec::new(),
            host_sent: None,
            syncs: Vec::new(),
            now_ns: 0,
        }
    }

    /// Virtual time, ns.
    pub fn now_ns(&self) -> u64 {
        self.now_ns
    }

    /// Powers every board now.
    pub fn power_on(&mut self) {
        let t = self.now_ns / 1000;
        for b in &mut self.boards {
            b.power_on(t);
        }
    }

    /// Queues `frame` at the host interface (sent in order, each when it wins arbitration).
    pub fn send(&mut self, frame: Frame) {
        self.host_tx.push_back(Pending {
            frame,
            queued_at_ns: self.now_ns,
        });
    }

    /// Frames queued at the host interface and not yet on the wire.
    pub fn host_pending(&self) -> usize {
        self.host_tx.len()
    }

    /// Removes and returns what the host interface received, oldest first.
    pub fn take_received(&mut self) -> Vec<Received> {
        std::mem::take(&mut self.received)
    }

    /// From now on, keeps every host frame with its end-of-frame time for
    /// [`Self::take_host_transmitted`] (a recording stamps host frames when on the wire).
    pub fn report_host_transmissions(&mut self) {
        self.host_sent.get_or_insert_with(Vec::new);
    }

    /// Removes and returns the host frames that completed since the last call, oldest first.
    pub fn take_host_transmitted(&mut self) -> Vec<Received> {
        self.host_sent
            .as_mut()
            .map(std::mem::take)
            .unwrap_or_default()
    }

    /// Schedules a sync-line pulse (falling edge) on `board` at `at_ns` (now if in the past).
    pub fn sync_pulse(&mut self, board: usize, at_ns: u64) -> Result<(), TwinError> {
        if board >= self.boards.len() {
            return Err(TwinError::NoSuchPositioner {
                index: board,
                count: self.boards.len(),
            });
        }
        self.syncs.push((at_ns.max(self.now_ns), board));
        self.syncs.sort_by_key(|s| s.0);
        Ok(())
    }

    /// Statistics, with the nodes' queue and FIFO losses folded in.
    pub fn stats(&self) -> BusStats {
        let mut s = self.bus.stats;
        s.elapsed_ns = self.now_ns;
        for b in &self.boards {
            for m in &b.mcus {
                s.tx_queue_full += m.hw.tx_full;
                s.rx_overflows += m.stats.rx_overflows;
            }
        }
        s
    }

    /// Advances virtual time by `duration_ns`.
    pub fn advance(&mut self, duration_ns: u64) {
        let end = self.now_ns + duration_ns;
        self.begin_window();
        while self.now_ns < end {
            let next_tick = (self.now_ns / TICK_NS + 1) * TICK_NS;
            let until = next_tick.min(end);
            self.run_bus(until);
            if until == next_tick {
                self.tick(next_tick);
            }
        }
        self.end_window();
    }

    /// Starts an advance window: every board notes whether it has frames to send (the MCUs
    /// may have been changed from outside since the last window), and the notes are kept up to
    /// date until [`Self::end_window`].
    pub(crate) fn begin_window(&mut self) {
        for b in &mut self.boards {
            b.note_tx();
        }
        self.tx_notes_valid = true;
    }

    /// Ends an advance window (the notes are not trusted until the next one starts).
    pub(crate) fn end_window(&mut self) {
        self.tx_notes_valid = false;
    }

    /// Ticks every board at `at_ns` (a multiple of the tick period).
    pub fn tick(&mut self, at_ns: u64) {
        let t = at_ns / 1000;
        if self.parallel {
            self.boards.par_iter_mut().for_each(|b| b.tick(t));
        } else {
            self.boards.iter_mut().for_each(|b| b.tick(t));
        }
        self.now_ns = self.now_ns.max(at_ns);
    }

    /// Records that every board was ticked at `at_ns` by the caller (the plane ticks the
    /// boards of all its segments as one parallel pass); the same bookkeeping as [`Self::tick`].
    pub(crate) fn mark_ticked(&mut self, at_ns: u64) {
        self.now_ns = self.now_ns.max(at_ns);
    }

    fn apply_syncs(&mut self, up_to_ns: u64) {
        while let Some(&(t, b)) = self.syncs.first() {
            if t > up_to_ns {
                break;
            }
            self.syncs.remove(0);
            if let Some(board) = self.boards.get_mut(b) {
                board.sync_pulse(t / 1000);
            }
        }
    }

    /// The earliest pending frame's time and the candidates at the start instant.
    fn candidates(&mut self, free_at: u64) -> Option<(u64, Vec<(Who, Pending)>)> {
        let bit = self.bus.bit_ns();
        let mut all: Vec<(Who, Pending)> = Vec::new();
        if let Some(p) = self.host_tx.front()
            && self
                .host_errors
                .may_transmit(free_at.max(p.queued_at_ns), bit)
        {
            all.push((Who::Host, *p));
        }
        for (bi, b) in self.boards.iter_mut().enumerate() {
            if !b.transceiver_ok || (self.tx_notes_valid && !b.may_have_tx()) {
                continue;
            }
            for (pi, m) in b.mcus.iter().enumerate() {
                if m.hw.tx.is_empty() || m.run == RunState::Off {
                    continue;
                }
                let Some(k) = highest_priority(&m.hw.tx) else {
                    continue;
                };
                let p = m.hw.tx[k];
                if b.can_errors[pi].may_transmit(free_at.max(p.queued_at_ns), bit) {
                    all.push((Who::Mcu { board: bi, pos: pi }, p));
                }
            }
        }
        let start = all.iter().map(|(_, p)| p.queued_at_ns).min()?.max(free_at);
        all.retain(|(_, p)| p.queued_at_ns <= start);
        Some((start, all))
    }

    /// Runs the bus and the sync line from now until `until_ns`.
    pub fn run_bus(&mut self, until_ns: u64) {
        loop {
            let free_at = self.bus.free_at_ns.max(self.now_ns);
            let Some((start, cands)) = self.candidates(free_at) else {
                break;
            };
            if start >= until_ns {
                break;
            }
            self.apply_syncs(start);
            let Some((who, pending)) = cands.iter().min_by_key(|(_, p)| p.frame.id()).copied()
            else {
                break;
            };
            if cands.len() > 1 {
                self.bus.stats.contended_arbitrations += 1;
            }
            let acked = match who {
                Who::Host => self
                    .boards
                    .iter()
                    .any(|b| b.transceiver_ok && b.mcus.iter().any(|m| m.run != RunState::Off)),
                Who::Mcu { .. } => true,
            };
            match self
                .bus
                .attempt(&pending.frame, start, acked, pending.queued_at_ns)
            {
                Attempt::Delivered { eof_ns, end_ns } => {
                    self.remove_sent(who, &pending);
                    self.counters(who).on_tx_ok(end_ns);
                    self.deliver(who, &pending.frame, eof_ns);
                    self.now_ns = self.now_ns.max(end_ns.min(until_ns));
                }
                Attempt::Failed { end_ns, .. } => {
                    self.bus.stats.retransmissions += 1;
                    let c = self.counters(who);
                    let was_off = c.state == ErrorState::BusOff;
                    c.on_tx_error(end_ns);
                    if !was_off && c.state == ErrorState::BusOff {
                        self.bus.stats.bus_off_events += 1;
                    }
                    self.now_ns = self.now_ns.max(end_ns.min(until_ns));
                }
            }
        }
        self.apply_syncs(until_ns.saturating_sub(1));
        self.now_ns = self.now_ns.max(until_ns);
    }

    fn counters(&mut self, who: Who) -> &mut ErrorCounters {
        match who {
            Who::Host => &mut self.host_errors,
            Who::Mcu { board, pos } => {
                // Indices come from `candidates`, which only yields existing ones.
                let b = &mut self.boards[board];
                &mut b.can_errors[pos]
            }
        }
    }

    fn remove_sent(&mut self, who: Who, p: &Pending) {
        match who {
            Who::Host => {
                self.host_tx.pop_front();
            }
            Who::Mcu { board, pos } => {
                if let Some(m) = self.boards.get_mut(board).and_then(|b| b.mcus.get_mut(pos))
                    && let Some(k) = m.hw.tx.iter().position(|q| q == p)
                {
                    m.hw.tx.remove(k);
                }
                if let Some(b) = self.boards.get_mut(board) {
                    b.tx_bits += u64::from(frame_bits(&p.frame).with_interframe());
                }
            }
        }
    }

    fn deliver(&mut self, from: Who, frame: &Frame, eof_ns: u64) {
        if let (Who::Host, Some(sent)) = (from, self.host_sent.as_mut()) {
            sent.push(Received {
                at_ns: eof_ns,
                frame: *frame,
            });
        }
        if from != Who::Host && !self.bus.host_drops() {
            self.received.push(Received {
                at_ns: eof_ns,
                frame: *frame,
            });
        }
        // The application's acceptance filter passes requests for its address; a bootloader
        // also takes the bulk image frames (and filters its requests itself).
        let addr = match Id::from_raw(frame.id()) {
            Ok(Id::Routed(h)) if h.direction == Direction::ToNode => Some(h.address),
            Ok(Id::Bulk(_)) => None,
            _ => return,
        };
        let t_us = eof_ns / 1000;
        for (bi, b) in self.boards.iter_mut().enumerate() {
            if !b.transceiver_ok {
                continue;
            }
            let mut queued = false;
            for (pi, m) in b.mcus.iter_mut().enumerate() {
                if from == (Who::Mcu { board: bi, pos: pi }) {
                    continue;
                }
                let in_boot = matches!(m.program, crate::mcu::Program::Bootloader(_));
                let wanted = match addr {
                    Some(a) => in_boot || accepts(m, a),
                    None => in_boot,
                };
                if !wanted {
                    continue;
                }
                m.receive(frame, t_us);
                queued |= !m.hw.tx.is_empty();
            }
            if queued {
                b.mark_tx();
            }
        }
    }
}
