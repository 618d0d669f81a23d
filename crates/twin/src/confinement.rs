//! Fault confinement of one CAN node (ISO 11898-1:2015, clause 12): the transmit and receive
//! error counters, the error-active / error-passive / bus-off states, the error-passive
//! transmitter's suspend-transmission time and the bus-off recovery, which counts occurrences
//! of 11 consecutive recessive bits on the bus ([`RecessiveRuns`]).
//!
//! The rules the twin applies (numbering of ISO 11898-1, 12.1.4.2):
//!
//! | rule | event | counter |
//! |---|---|---|
//! | 1 | a receiver detects an error | REC + 1 |
//! | 3 | a transmitter sends an error flag | TEC + 8 |
//! | 3 a | ... except an error-passive transmitter whose only error is a missing ACK | TEC unchanged |
//! | 7 | a frame transmitted without error | TEC - 1 |
//! | 8 | a frame received without error, REC 1..=127 | REC - 1 |
//! | 8 | ... REC above 127 | REC set within 119..=127 (the twin: 127) |
//! | 9 | TEC above 255 | bus-off |
//! | 10 / 11 | TEC or REC at least 128 / both at most 127 | error-passive / error-active |
//! | 12 | bus-off and 128 occurrences of 11 recessive bits | error-active, TEC = REC = 0 |
//!
//! Rule 2 (REC + 8 when a receiver sees a dominant bit right after its own error flag) and the
//! error-flag bit errors of rules 4-6 need a per-node view of a disturbed error frame; the twin's
//! errors are seen by every node at the same bit, so they never arise.

/// Bits of bus idle a bus-off node must see before it rejoins (ISO 11898-1: 128 x 11).
pub const BUS_OFF_RECOVERY_BITS: u64 = 128 * 11;

/// Occurrences of 11 recessive bits that end bus-off (ISO 11898-1, 12.1.4.2 rule 12).
pub const BUS_OFF_RECOVERY_RUNS: u64 = 128;

/// Bits of a recessive run counted once (ISO 11898-1: "11 consecutive recessive bits").
pub const RECESSIVE_RUN_BITS: u64 = 11;

/// Extra bits an error-passive node waits after its own transmission before it may start
/// another (ISO 11898-1, 10.4.6 "suspend transmission").
pub const SUSPEND_TRANSMISSION_BITS: u64 = 8;

/// REC after a successful reception when it was above 127 (ISO 11898-1 allows any value in
/// 119..=127; ASSUMPTION: the top, which keeps a node passive-prone the longest).
pub const REC_AFTER_PASSIVE_RECEPTION: u16 = 127;

/// Error-confinement state of one node (ISO 11898-1, 12.1.4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ErrorState {
    /// TEC and REC below 128.
    #[default]
    Active,
    /// TEC or REC at least 128: sends passive error flags, waits 8 extra bits after sending.
    Passive,
    /// TEC above 255: disconnected until recovery.
    BusOff,
}

/// Counts the occurrences of 11 consecutive recessive bits on one bus (what a bus-off node
/// watches). A frame or error frame ends with exactly 11 recessive bits (ACK delimiter, 7 of
/// EOF and 3 of intermission; or the 8-bit error delimiter and the intermission), and every
/// further 11 bits of idle bus are one more.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RecessiveRuns {
    /// Occurrences completed before the current recessive stretch.
    done: u64,
    /// Start of the current recessive stretch, ns.
    from_ns: u64,
}

impl RecessiveRuns {
    fn run_ns(bit_ns: u64) -> u64 {
        RECESSIVE_RUN_BITS * bit_ns.max(1)
    }

    /// Occurrences counted up to `t_ns` (the current stretch included).
    pub fn at(&self, t_ns: u64, bit_ns: u64) -> u64 {
        self.done + t_ns.saturating_sub(self.from_ns) / Self::run_ns(bit_ns)
    }

    /// The instant the count reaches `n` if the bus stays idle (now if it already has).
    pub fn reached_at(&self, n: u64, bit_ns: u64) -> u64 {
        self.from_ns + n.saturating_sub(self.done) * Self::run_ns(bit_ns)
    }

    /// A frame (or error frame) occupied the bus from `start_ns` to `end_ns`: the stretch
    /// before it closes, and a new one starts with its 11-bit recessive tail.
    pub fn frame(&mut self, start_ns: u64, end_ns: u64, bit_ns: u64) {
        self.done = self.at(start_ns, bit_ns);
        self.from_ns = end_ns.saturating_sub(Self::run_ns(bit_ns)).max(start_ns);
    }
}

/// Transmit and receive error counters of one node, with its confinement state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ErrorCounters {
    /// Transmit error counter.
    pub tec: u16,
    /// Receive error counter.
    pub rec: u16,
    /// State.
    pub state: ErrorState,
    /// When the node last went bus-off, ns.
    pub bus_off_at_ns: u64,
    /// The bus's recessive-run count when it went bus-off (recovery needs 128 more).
    pub bus_off_runs: u64,
    /// Times this node went bus-off.
    pub bus_off_count: u32,
    /// Times this node became error-passive.
    pub passive_count: u32,
    /// An error-passive node may not start a transmission before this instant, ns.
    pub suspend_until_ns: u64,
    /// Largest TEC reached.
    pub max_tec: u16,
    /// Largest REC reached.
    pub max_rec: u16,
}

impl ErrorCounters {
    fn update_state(&mut self, now_ns: u64, runs: u64) {
        self.max_tec = self.max_tec.max(self.tec);
        self.max_rec = self.max_rec.max(self.rec);
        let before = self.state;
        self.state = if self.tec > 255 {
            ErrorState::BusOff
        } else if self.tec >= 128 || self.rec >= 128 {
            ErrorState::Passive
        } else {
            ErrorState::Active
        };
        if self.state == ErrorState::BusOff && before != ErrorState::BusOff {
            self.bus_off_count += 1;
            self.bus_off_at_ns = now_ns;
            self.bus_off_runs = runs;
        }
        if self.state == ErrorState::Passive && before == ErrorState::Active {
            self.passive_count += 1;
        }
    }

    /// Whether the node takes part in bus traffic (not bus-off).
    pub fn on_bus(&self) -> bool {
        self.state != ErrorState::BusOff
    }

    /// The node's transmission ended in an error frame at `end_ns` (`runs`: the bus's
    /// recessive-run count then). Rule 3: TEC + 8, except rule 3 a (an error-passive
    /// transmitter that only missed the ACK).
    pub fn on_tx_error(&mut self, end_ns: u64, ack_error: bool, runs: u64) {
        if !(ack_error && self.state == ErrorState::Passive) {
            self.tec = self.tec.saturating_add(8);
        }
        self.update_state(end_ns, runs);
    }

    /// A frame transmitted without error (rule 7): TEC - 1.
    pub fn on_tx_ok(&mut self, end_ns: u64, runs: u64) {
        self.tec = self.tec.saturating_sub(1);
        self.update_state(end_ns, runs);
    }

    /// An error detected while receiving (rule 1): REC + 1. ISO sets no ceiling; the twin
    /// stops at 255 (the width of the FDCAN's REC field, RM0440 FDCAN_ECR).
    pub fn on_rx_error(&mut self, end_ns: u64, runs: u64) {
        self.rec = self.rec.saturating_add(1).min(255);
        self.update_state(end_ns, runs);
    }

    /// A frame received without error (rule 8).
    pub fn on_rx_ok(&mut self, end_ns: u64, runs: u64) {
        if self.rec > 127 {
            self.rec = REC_AFTER_PASSIVE_RECEPTION;
        } else {
            self.rec = self.rec.saturating_sub(1);
        }
        self.update_state(end_ns, runs);
    }

    /// After the node's own transmission ended at `end_ns`: an error-passive node suspends
    /// transmission for 8 bits.
    pub fn after_transmission(&mut self, end_ns: u64, bit_ns: u64) {
        if self.state == ErrorState::Passive {
            self.suspend_until_ns = end_ns + SUSPEND_TRANSMISSION_BITS * bit_ns;
        }
    }

    /// The earliest instant the node may start a transmission if the bus stays idle: the end
    /// of its suspension, or of its bus-off recovery.
    pub fn ready_at(&self, runs: &RecessiveRuns, bit_ns: u64) -> u64 {
        match self.state {
            ErrorState::BusOff => {
                runs.reached_at(self.bus_off_runs + BUS_OFF_RECOVERY_RUNS, bit_ns)
            }
            _ => self.suspend_until_ns,
        }
    }

    /// Ends bus-off if 128 recessive runs have passed by `now_ns` (rule 12: error-active with
    /// both counters zero); true if the node is on the bus afterwards.
    pub fn recover(&mut self, now_ns: u64, runs: &RecessiveRuns, bit_ns: u64) -> bool {
        if self.state == ErrorState::BusOff
            && runs.at(now_ns, bit_ns) >= self.bus_off_runs + BUS_OFF_RECOVERY_RUNS
        {
            *self = self.fresh();
        }
        self.on_bus()
    }

    /// Whether the node is bus-off at `now_ns` (a recovery that is due counts as done).
    pub fn bus_off_at(&self, now_ns: u64, runs: &RecessiveRuns, bit_ns: u64) -> bool {
        self.state == ErrorState::BusOff
            && runs.at(now_ns, bit_ns) < self.bus_off_runs + BUS_OFF_RECOVERY_RUNS
    }

    /// The counters of a controller just reset (error-active, both counters zero), keeping the
    /// history the twin reports (events, largest values).
    pub fn fresh(&self) -> Self {
        Self {
            bus_off_count: self.bus_off_count,
            passive_count: self.passive_count,
            max_tec: self.max_tec,
            max_rec: self.max_rec,
            ..Self::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const BIT: u64 = 1000;

    #[test]
    fn transmit_errors_escalate_by_eight_and_recover_after_128_runs() {
        let runs = RecessiveRuns::default();
        let mut c = ErrorCounters::default();
        for _ in 0..15 {
            c.on_tx_error(0, false, 0);
        }
        assert_eq!((c.tec, c.state), (120, ErrorState::Active));
        c.on_tx_error(0, false, 0);
        assert_eq!((c.tec, c.state), (128, ErrorState::Passive));
        assert_eq!(c.passive_count, 1);
        for _ in 0..16 {
            c.on_tx_error(5_000, false, runs.at(5_000, BIT));
        }
        assert_eq!(c.tec, 256);
        assert_eq!(c.state, ErrorState::BusOff);
        assert_eq!(c.bus_off_count, 1);
        let due = c.ready_at(&runs, BIT);
        assert_eq!(due, 128 * 11 * BIT);
        assert!(!c.recover(due - 1, &runs, BIT));
        assert!(c.recover(due, &runs, BIT));
        assert_eq!((c.tec, c.rec, c.state), (0, 0, ErrorState::Active));
        assert_eq!((c.bus_off_count, c.max_tec), (1, 256));
    }

    #[test]
    fn a_passive_transmitter_without_ack_stays_passive() {
        // Rule 3 a: a lone node never goes bus-off for want of an acknowledgement.
        let mut c = ErrorCounters::default();
        for _ in 0..100 {
            c.on_tx_error(0, true, 0);
        }
        assert_eq!((c.tec, c.state), (128, ErrorState::Passive));
        c.on_tx_error(0, false, 0);
        assert_eq!(c.tec, 136);
    }

    #[test]
    fn receive_errors_make_a_node_passive_and_one_good_frame_brings_it_back() {
        let mut c = ErrorCounters::default();
        for _ in 0..127 {
            c.on_rx_error(0, 0);
        }
        assert_eq!(c.state, ErrorState::Active);
        c.on_rx_error(0, 0);
        assert_eq!((c.rec, c.state), (128, ErrorState::Passive));
        for _ in 0..500 {
            c.on_rx_error(0, 0);
        }
        assert_eq!(c.rec, 255, "REC stops at the register width");
        c.on_rx_ok(0, 0);
        assert_eq!((c.rec, c.state), (127, ErrorState::Active));
        c.on_rx_ok(0, 0);
        assert_eq!(c.rec, 126);
        // Receive errors never take a node bus-off.
        assert_eq!(c.bus_off_count, 0);
    }

    #[test]
    fn an_error_passive_transmitter_suspends_for_eight_bits() {
        let mut c = ErrorCounters {
            tec: 200,
            state: ErrorState::Passive,
            ..ErrorCounters::default()
        };
        c.after_transmission(10_000, BIT);
        assert_eq!(c.ready_at(&RecessiveRuns::default(), BIT), 18_000);
        let mut a = ErrorCounters::default();
        a.after_transmission(10_000, BIT);
        assert_eq!(a.ready_at(&RecessiveRuns::default(), BIT), 0);
    }

    #[test]
    fn busy_bus_frames_each_count_one_recessive_run() {
        let mut r = RecessiveRuns::default();
        // 200 back-to-back 100-bit frames: each ends with one 11-bit recessive tail.
        let mut t = 0;
        for _ in 0..200 {
            r.frame(t, t + 100 * BIT, BIT);
            t += 100 * BIT;
        }
        assert_eq!(r.at(t, BIT), 200);
        // 22 more idle bits: two more.
        assert_eq!(r.at(t + 22 * BIT, BIT), 202);
        assert_eq!(r.reached_at(205, BIT), t + 5 * 11 * BIT);
    }
}
