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
use crate::can::{
    Attempt, BusStats, CanBus, ErrorCounters, ErrorState, Pending, dominant_frame,
    first_differing_bit, highest_priority,
};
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

/// A delivered frame the MCUs get at the start of the next bus slice.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Deferred {
    from: Vec<Who>,
    start: u64,
    frame: Frame,
    eof_ns: u64,
}

/// A node ready to transmit its highest-priority frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Candidate {
    who: Who,
    pending: Pending,
    /// The earliest instant it may start (bus idle, queued, not suspended or bus-off).
    ready_ns: u64,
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
    deferred: Vec<Deferred>,
    slice_end_ns: u64,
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
            deferred: Vec::new(),
            slice_end_ns: 0,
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

    /// Statistics, with the nodes' queue and FIFO losses and their fault-confinement
    /// counters folded in.
    pub fn stats(&self) -> BusStats {
        let mut s = self.bus.stats;
        s.elapsed_ns = self.now_ns;
        let mut confinement = |c: &ErrorCounters| {
            s.bus_off_events += u64::from(c.bus_off_count);
            s.passive_events += u64::from(c.passive_count);
            s.max_tec = s.max_tec.max(c.max_tec);
            s.max_rec = s.max_rec.max(c.max_rec);
            if c.bus_off_at(self.now_ns, &self.bus.runs, self.bus.bit_ns()) {
                s.nodes_bus_off += 1;
            } else if c.state == ErrorState::Passive {
                s.nodes_passive += 1;
            }
        };
        confinement(&self.host_errors);
        for b in &self.boards {
            for m in &b.mcus {
                confinement(&m.can);
            }
        }
        for b in &self.boards {
            for m in &b.mcus {
                s.tx_queue_full += m.hw.tx_full;
                s.rx_overflows += m.stats.rx_overflows;
            }
        }
        s
    }

    /// CPU counters of every MCU of the segment, summed (maxima of the maxima).
    pub fn cpu_stats(&self) -> crate::cpu::CpuStats {
        let mut s = crate::cpu::CpuStats::default();
        for m in self.boards.iter().flat_map(|b| &b.mcus) {
            s.accumulate(&m.cpu.stats);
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

    /// The earliest instant a pending frame can start, and the nodes ready to send then. A
    /// node is ready from the later of the bus going idle, its frame being queued and the end
    /// of its suspension or bus-off recovery; bus-off nodes rejoin here when that is due.
    fn candidates(&mut self, free_at: u64) -> Option<(u64, Vec<Candidate>)> {
        let bit = self.bus.bit_ns();
        let runs = self.bus.runs;
        let mut all: Vec<Candidate> = Vec::new();
        if let Some(p) = self.host_tx.front() {
            let ready_ns = free_at
                .max(p.queued_at_ns)
                .max(self.host_errors.ready_at(&runs, bit));
            all.push(Candidate {
                who: Who::Host,
                pending: *p,
                ready_ns,
            });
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
                let ready_ns = free_at.max(p.queued_at_ns).max(m.can.ready_at(&runs, bit));
                all.push(Candidate {
                    who: Who::Mcu { board: bi, pos: pi },
                    pending: p,
                    ready_ns,
                });
            }
        }
        let start = all.iter().map(|c| c.ready_ns).min()?;
        all.retain(|c| c.ready_ns <= start);
        for c in &all {
            self.counters(c.who).recover(start, &runs, bit);
        }
        Some((start, all))
    }

    /// Runs the bus and the sync line from now until `until_ns`.
    ///
    /// Arbitration leaves the nodes sending the lowest identifier. If they all send the same
    /// frame bit for bit, it is one frame on the wire, sent by all of them at once (ISO
    /// 11898-1: nothing distinguishes the transmitters; each sees its own frame acknowledged):
    /// this is what lets every unassigned node answer a UID-search probe together. If their
    /// control or data bits differ, the one sending a recessive bit under a dominant one sees
    /// a bit error ([`CanBus::data_collision`]).
    pub fn run_bus(&mut self, until_ns: u64) {
        for d in std::mem::take(&mut self.deferred) {
            self.hand_to_mcus(&d.from, d.start, &d.frame, d.eof_ns);
        }
        self.slice_end_ns = until_ns;
        loop {
            let free_at = self.bus.free_at_ns.max(self.now_ns);
            let Some((start, cands)) = self.candidates(free_at) else {
                break;
            };
            if start >= until_ns {
                break;
            }
            self.apply_syncs(start);
            let Some(id) = cands.iter().map(|c| c.pending.frame.id()).min() else {
                break;
            };
            if cands.len() > 1 {
                self.bus.stats.contended_arbitrations += 1;
            }
            let group: Vec<Candidate> = cands
                .into_iter()
                .filter(|c| c.pending.frame.id() == id)
                .collect();
            let end_ns = self.transmit_group(&group, start);
            self.now_ns = self.now_ns.max(end_ns.min(until_ns));
        }
        self.apply_syncs(until_ns.saturating_sub(1));
        self.now_ns = self.now_ns.max(until_ns);
    }

    /// The nodes of `group` (one identifier) transmit from `start`; returns when the bus is
    /// free again.
    fn transmit_group(&mut self, group: &[Candidate], start: u64) -> u64 {
        let frames: Vec<Frame> = group.iter().map(|c| c.pending.frame).collect();
        let Some(dominant) = dominant_frame(&frames) else {
            return start;
        };
        if frames.iter().all(|f| *f == dominant) {
            return self.transmit_together(group, start);
        }
        let (winners, losers): (Vec<Candidate>, Vec<Candidate>) = group
            .iter()
            .copied()
            .partition(|c| c.pending.frame == dominant);
        let active_loser = losers
            .iter()
            .any(|c| self.counters(c.who).state == ErrorState::Active);
        if active_loser {
            // An active error flag destroys the frame for everyone; every transmitter sees it.
            let Attempt::Failed { end_ns, .. } = self.bus.data_collision(&frames, start) else {
                return start;
            };
            self.bus.stats.retransmissions += 1;
            self.transmitters_failed(group, end_ns, false);
            self.receivers_saw_error(group, start, end_ns);
            return end_ns;
        }
        // Error-passive losers send recessive error flags: the dominant frame goes on; they
        // keep theirs for a later attempt.
        let seen_ns = start + first_differing_bit(&frames) * self.bus.bit_ns();
        self.bus.stats.data_collisions += 1;
        self.transmitters_failed(&losers, seen_ns, false);
        self.transmit_together(&winners, start)
    }

    /// The nodes of `group` send one identical frame from `start`.
    fn transmit_together(&mut self, group: &[Candidate], start: u64) -> u64 {
        let Some(first) = group.first() else {
            return start;
        };
        let frame = first.pending.frame;
        let queued = group
            .iter()
            .map(|c| c.pending.queued_at_ns)
            .min()
            .unwrap_or(start);
        let acked = self.has_receiver(group, start);
        match self.bus.attempt(&frame, start, acked, queued) {
            Attempt::Delivered { eof_ns, end_ns } => {
                if group.len() > 1 {
                    self.bus.stats.merged_frames += 1;
                    self.bus.stats.merged_transmitters += group.len() as u64 - 1;
                }
                let runs = self.bus.runs.at(end_ns, self.bus.bit_ns());
                let bit = self.bus.bit_ns();
                for c in group {
                    self.remove_sent(c.who, &c.pending);
                    let k = self.counters(c.who);
                    k.on_tx_ok(end_ns, runs);
                    k.after_transmission(end_ns, bit);
                }
                self.deliver(group, start, &frame, eof_ns);
                end_ns
            }
            Attempt::Failed { end_ns, ack_error } => {
                self.bus.stats.retransmissions += 1;
                self.transmitters_failed(group, end_ns, ack_error);
                if !ack_error {
                    self.receivers_saw_error(group, start, end_ns);
                }
                end_ns
            }
        }
    }

    fn transmitters_failed(&mut self, group: &[Candidate], end_ns: u64, ack_error: bool) {
        let bit = self.bus.bit_ns();
        let runs = self.bus.runs.at(end_ns, bit);
        for c in group {
            let k = self.counters(c.who);
            k.on_tx_error(end_ns, ack_error, runs);
            k.after_transmission(end_ns, bit);
        }
    }

    /// Whether a node other than the transmitters is on the bus at `start` to acknowledge.
    fn has_receiver(&mut self, group: &[Candidate], start: u64) -> bool {
        let bit = self.bus.bit_ns();
        let runs = self.bus.runs;
        let sending = |w: Who| group.iter().any(|c| c.who == w);
        if !sending(Who::Host) && self.host_errors.recover(start, &runs, bit) {
            return true;
        }
        self.boards.iter_mut().enumerate().any(|(bi, b)| {
            b.transceiver_ok
                && b.mcus.iter_mut().enumerate().any(|(pi, m)| {
                    m.run != RunState::Off
                        && !sending(Who::Mcu { board: bi, pos: pi })
                        && m.can.recover(start, &runs, bit)
                })
        })
    }

    /// Every receiving node (powered, on the bus, not a transmitter) counted a receive error.
    fn receivers_saw_error(&mut self, group: &[Candidate], start: u64, end_ns: u64) {
        let bit = self.bus.bit_ns();
        let runs = self.bus.runs;
        let n = runs.at(end_ns, bit);
        let sending = |w: Who| group.iter().any(|c| c.who == w);
        if !sending(Who::Host) && self.host_errors.recover(start, &runs, bit) {
            self.host_errors.on_rx_error(end_ns, n);
        }
        for (bi, b) in self.boards.iter_mut().enumerate() {
            if !b.transceiver_ok {
                continue;
            }
            for (pi, m) in b.mcus.iter_mut().enumerate() {
                if m.run != RunState::Off
                    && !sending(Who::Mcu { board: bi, pos: pi })
                    && m.can.recover(start, &runs, bit)
                {
                    m.can.on_rx_error(end_ns, n);
                }
            }
        }
    }

    fn counters(&mut self, who: Who) -> &mut ErrorCounters {
        match who {
            Who::Host => &mut self.host_errors,
            Who::Mcu { board, pos } => {
                // Indices come from `candidates`, which only yields existing ones.
                &mut self.boards[board].mcus[pos].can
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

    /// A frame sent by `group` from `start` ended without error at `eof_ns`: every other node
    /// on the bus received it (its REC counts the success); the host interface keeps it, the
    /// MCUs whose acceptance filter passes it hand it to their firmware.
    ///
    /// A frame whose end of frame falls after `slice_end_ns` (it started before the slice's
    /// tick boundary) reaches the MCUs after their tick, at the start of the next slice: the
    /// tick interrupt at the boundary comes first on their CPUs.
    fn deliver(&mut self, group: &[Candidate], start: u64, frame: &Frame, eof_ns: u64) {
        let bit = self.bus.bit_ns();
        let runs = self.bus.runs;
        let n = runs.at(eof_ns, bit);
        let sending = |w: Who| group.iter().any(|c| c.who == w);
        if let (true, Some(sent)) = (sending(Who::Host), self.host_sent.as_mut()) {
            sent.push(Received {
                at_ns: eof_ns,
                frame: *frame,
            });
        }
        if !sending(Who::Host) && self.host_errors.recover(start, &runs, bit) {
            self.host_errors.on_rx_ok(eof_ns, n);
            if !self.bus.host_drops() {
                self.received.push(Received {
                    at_ns: eof_ns,
                    frame: *frame,
                });
            }
        }
        let from: Vec<Who> = group.iter().map(|c| c.who).collect();
        if eof_ns > self.slice_end_ns {
            self.deferred.push(Deferred {
                from,
                start,
                frame: *frame,
                eof_ns,
            });
        } else {
            self.hand_to_mcus(&from, start, frame, eof_ns);
        }
    }

    /// Every MCU on the bus (not a sender) received `frame`: its REC counts the success, and
    /// its acceptance filter decides whether the firmware gets it.
    fn hand_to_mcus(&mut self, from: &[Who], start: u64, frame: &Frame, eof_ns: u64) {
        let bit = self.bus.bit_ns();
        let runs = self.bus.runs;
        let n = runs.at(eof_ns, bit);
        let sending = |w: Who| from.contains(&w);
        // The application's acceptance filter passes requests for its address; a bootloader
        // also takes the bulk image frames (and filters its requests itself).
        let addr = match Id::from_raw(frame.id()) {
            Ok(Id::Routed(h)) if h.direction == Direction::ToNode => Some(Some(h.address)),
            Ok(Id::Bulk(_)) => Some(None),
            _ => None,
        };
        for (bi, b) in self.boards.iter_mut().enumerate() {
            if !b.transceiver_ok {
                continue;
            }
            let mut queued = false;
            for (pi, m) in b.mcus.iter_mut().enumerate() {
                if m.run == RunState::Off
                    || sending(Who::Mcu { board: bi, pos: pi })
                    || !m.can.recover(start, &runs, bit)
                {
                    continue;
                }
                m.can.on_rx_ok(eof_ns, n);
                let Some(addr) = addr else {
                    continue;
                };
                let in_boot = matches!(m.program, crate::mcu::Program::Bootloader(_));
                let wanted = match addr {
                    Some(a) => in_boot || accepts(m, a),
                    None => in_boot,
                };
                if !wanted {
                    continue;
                }
                m.receive(frame, eof_ns);
                queued |= !m.hw.tx.is_empty();
            }
            if queued {
                b.mark_tx();
            }
        }
    }
}
