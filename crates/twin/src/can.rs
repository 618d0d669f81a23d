//! One CAN segment at bit-level timing: arbitration, exact frame durations, acknowledgement,
//! error frames, the ISO 11898-1 fault-confinement counters, bus-off and recovery, and
//! statistics.
//!
//! The bus is a timeline in nanoseconds. When it goes idle, every node with a frame pending
//! takes part in arbitration and the lowest identifier wins (a dominant bit beats a recessive
//! one, bit by bit from the MSB: the numerically smallest 29-bit identifier). The winner holds
//! the bus for exactly [`tessera_protocol::timing::frame_bits`] bits including the 3-bit
//! intermission; a frame that nobody acknowledges (no other powered node) is an ACK error;
//! an injected corruption makes the receivers send an error frame after a random bit of the
//! frame, and the transmitter retries. Receivers get the frame, timestamped at its end of
//! frame, only if it was transmitted without error.
//!
//! All 21 MCUs of a board reach the bus through one shared transceiver (paper, "Multi-Positioner
//! Board Architecture"): electrically their controllers form one wired-AND node set, so they
//! arbitrate among themselves exactly as separate nodes would. A failed transceiver
//! ([`crate::board::Board::set_transceiver_ok`]) silences the whole board.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tessera_protocol::timing::{INTERFRAME_BITS, frame_bits};
use tessera_protocol::{Direction, Frame, Id};

pub use crate::confinement::{BUS_OFF_RECOVERY_BITS, ErrorCounters, ErrorState, RecessiveRuns};

/// Faults to inject on a segment.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FaultInjection {
    /// Probability that a frame is corrupted on the wire (every receiver flags it: error frame,
    /// retransmission).
    pub corrupt_probability: f64,
    /// Probability that a correctly transmitted frame is lost at the host interface only
    /// (its receive buffer overflowing): the nodes saw it, the host did not.
    pub host_drop_probability: f64,
    /// Corrupt exactly the next `n` frames whatever the probability (deterministic tests).
    pub corrupt_next: u32,
}

/// Frames by kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FrameCounts {
    /// Requests (host to node).
    pub requests: u64,
    /// Replies and reports (node to host).
    pub replies: u64,
    /// Bulk (firmware image) frames.
    pub bulk: u64,
    /// Identifiers outside the protocol.
    pub other: u64,
}

/// Statistics of one segment.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BusStats {
    /// Virtual time observed, ns.
    pub elapsed_ns: u64,
    /// Time the bus carried frames, error frames or intermission, ns.
    pub busy_ns: u64,
    /// Frames delivered without error.
    pub delivered: FrameCounts,
    /// Bits of delivered frames (stuffing and intermission included).
    pub delivered_bits: u64,
    /// Error frames (corruption or missing acknowledgement).
    pub error_frames: u64,
    /// Of which: no acknowledgement.
    pub ack_errors: u64,
    /// Frames retransmitted after an error.
    pub retransmissions: u64,
    /// Arbitration rounds in which more than one node competed.
    pub contended_arbitrations: u64,
    /// Frames lost at the host interface (injected).
    pub host_drops: u64,
    /// Frames a node could not queue (transmit mailboxes full).
    pub tx_queue_full: u64,
    /// Frames lost because a node's receive FIFO was full (it was busy, e.g. erasing flash).
    pub rx_overflows: u64,
    /// Bus-off events (all nodes).
    pub bus_off_events: u64,
    /// Times a node became error-passive (all nodes).
    pub passive_events: u64,
    /// Frames that several nodes transmitted at once, identical bit for bit (one frame on the
    /// wire: UID-search answers).
    pub merged_frames: u64,
    /// Transmitters beyond the first in merged frames (frames the merging saved).
    pub merged_transmitters: u64,
    /// Same identifier, different data from several nodes: a bit error after arbitration.
    pub data_collisions: u64,
    /// Nodes error-passive when the statistics were taken.
    pub nodes_passive: u64,
    /// Nodes bus-off when the statistics were taken.
    pub nodes_bus_off: u64,
    /// Largest transmit error counter any node reached.
    pub max_tec: u16,
    /// Largest receive error counter any node reached.
    pub max_rec: u16,
    /// Largest delay from queueing to end of transmission, ns.
    pub max_latency_ns: u64,
}

impl BusStats {
    /// Bus load, 0..=1.
    pub fn load(&self) -> f64 {
        if self.elapsed_ns == 0 {
            0.0
        } else {
            self.busy_ns as f64 / self.elapsed_ns as f64
        }
    }

    /// Adds another segment's statistics (for plane totals).
    pub fn accumulate(&mut self, o: &BusStats) {
        self.elapsed_ns = self.elapsed_ns.max(o.elapsed_ns);
        self.busy_ns += o.busy_ns;
        self.delivered.requests += o.delivered.requests;
        self.delivered.replies += o.delivered.replies;
        self.delivered.bulk += o.delivered.bulk;
        self.delivered.other += o.delivered.other;
        self.delivered_bits += o.delivered_bits;
        self.error_frames += o.error_frames;
        self.ack_errors += o.ack_errors;
        self.retransmissions += o.retransmissions;
        self.contended_arbitrations += o.contended_arbitrations;
        self.host_drops += o.host_drops;
        self.tx_queue_full += o.tx_queue_full;
        self.rx_overflows += o.rx_overflows;
        self.bus_off_events += o.bus_off_events;
        self.passive_events += o.passive_events;
        self.merged_frames += o.merged_frames;
        self.merged_transmitters += o.merged_transmitters;
        self.data_collisions += o.data_collisions;
        self.nodes_passive += o.nodes_passive;
        self.nodes_bus_off += o.nodes_bus_off;
        self.max_tec = self.max_tec.max(o.max_tec);
        self.max_rec = self.max_rec.max(o.max_rec);
        self.max_latency_ns = self.max_latency_ns.max(o.max_latency_ns);
    }
}

impl core::fmt::Display for BusStats {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let d = &self.delivered;
        writeln!(f, "time            {:.6} s", self.elapsed_ns as f64 * 1e-9)?;
        writeln!(f, "bus load        {:.2} %", 100.0 * self.load())?;
        writeln!(
            f,
            "frames          {} requests, {} replies, {} bulk, {} other",
            d.requests, d.replies, d.bulk, d.other
        )?;
        writeln!(f, "bits            {}", self.delivered_bits)?;
        writeln!(
            f,
            "error frames    {} ({} without acknowledgement)",
            self.error_frames, self.ack_errors
        )?;
        writeln!(f, "retransmissions {}", self.retransmissions)?;
        writeln!(
            f,
            "arbitrations    {} contended",
            self.contended_arbitrations
        )?;
        writeln!(
            f,
            "losses          {} host drops, {} tx queue full, {} rx overflows",
            self.host_drops, self.tx_queue_full, self.rx_overflows
        )?;
        writeln!(
            f,
            "merged frames   {} ({} transmitters folded in), {} data collisions",
            self.merged_frames, self.merged_transmitters, self.data_collisions
        )?;
        writeln!(
            f,
            "confinement     {} error-passive and {} bus-off events; now {} nodes passive, {} bus-off; max TEC {}, max REC {}",
            self.passive_events,
            self.bus_off_events,
            self.nodes_passive,
            self.nodes_bus_off,
            self.max_tec,
            self.max_rec
        )?;
        write!(
            f,
            "max latency     {:.1} us",
            self.max_latency_ns as f64 * 1e-3
        )
    }
}

/// How one transmission attempt ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Attempt {
    /// Sent and acknowledged; the bus is free again at `end_ns` (intermission included).
    Delivered {
        /// End of frame, ns (the receive timestamp).
        eof_ns: u64,
        /// Bus free, ns.
        end_ns: u64,
    },
    /// Destroyed by an error frame; the bus is free again at `end_ns`.
    Failed {
        /// Bus free, ns.
        end_ns: u64,
        /// No acknowledgement (rather than a corrupted bit).
        ack_error: bool,
    },
}

/// The wire of one segment: timing, fault injection and statistics (the nodes keep their own
/// queues and counters).
#[derive(Debug, Clone)]
pub struct CanBus {
    /// Bit rate, bit/s (paper: 1 Mbit/s).
    pub bitrate: u32,
    /// The bus is idle from this instant, ns.
    pub free_at_ns: u64,
    /// Faults.
    pub faults: FaultInjection,
    /// Statistics.
    pub stats: BusStats,
    /// Occurrences of 11 recessive bits (what bus-off nodes count to rejoin).
    pub runs: RecessiveRuns,
    rng: ChaCha8Rng,
}

impl CanBus {
    /// An idle bus at `bitrate` whose injected faults draw from `seed`.
    pub fn new(bitrate: u32, seed: u64) -> Self {
        Self {
            bitrate: bitrate.max(1),
            free_at_ns: 0,
            faults: FaultInjection::default(),
            stats: BusStats::default(),
            runs: RecessiveRuns::default(),
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// One bit time, ns.
    pub fn bit_ns(&self) -> u64 {
        1_000_000_000 / u64::from(self.bitrate)
    }

    /// Transmits `frame` from `start_ns` (the bus must be idle then). `acked` says whether
    /// any other powered node is there to acknowledge.
    pub fn attempt(
        &mut self,
        frame: &Frame,
        start_ns: u64,
        acked: bool,
        queued_at_ns: u64,
    ) -> Attempt {
        let bit = self.bit_ns();
        let bits = frame_bits(frame);
        let wire_bits = u64::from(bits.frame());
        let corrupt = if self.faults.corrupt_next > 0 {
            self.faults.corrupt_next -= 1;
            true
        } else {
            self.faults.corrupt_probability > 0.0
                && self
                    .rng
                    .random_bool(self.faults.corrupt_probability.clamp(0.0, 1.0))
        };
        if corrupt || !acked {
            // Error detected at a random bit (corruption) or at the ACK slot; then the error
            // flag (6), its echo (up to 6), the delimiter (8) and the intermission (3).
            let at_bit = if corrupt {
                self.rng.random_range(1..wire_bits.max(2))
            } else {
                wire_bits - 9
            };
            if !corrupt {
                self.stats.ack_errors += 1;
            }
            return self.error_frame(start_ns, at_bit, !corrupt);
        }
        let eof_ns = start_ns + wire_bits * bit;
        let end_ns = eof_ns + u64::from(INTERFRAME_BITS) * bit;
        self.stats.busy_ns += end_ns - start_ns;
        self.stats.delivered_bits += u64::from(bits.with_interframe());
        self.stats.max_latency_ns = self
            .stats
            .max_latency_ns
            .max(eof_ns.saturating_sub(queued_at_ns));
        match Id::from_raw(frame.id()) {
            Ok(Id::Routed(h)) if h.direction == Direction::ToNode => {
                self.stats.delivered.requests += 1
            }
            Ok(Id::Routed(_)) => self.stats.delivered.replies += 1,
            Ok(Id::Bulk(_)) => self.stats.delivered.bulk += 1,
            Err(_) => self.stats.delivered.other += 1,
        }
        self.free_at_ns = end_ns;
        self.runs.frame(start_ns, end_ns, bit);
        Attempt::Delivered { eof_ns, end_ns }
    }

    /// Several nodes sent the same identifier with different control or data bits from
    /// `start_ns`: the first transmitter sending recessive where another sends dominant sees a
    /// bit error and, error-active, destroys the frame with an error flag. `frames` are the
    /// competing frames (at least two different).
    pub fn data_collision(&mut self, frames: &[Frame], start_ns: u64) -> Attempt {
        self.stats.data_collisions += 1;
        self.error_frame(start_ns, first_differing_bit(frames), false)
    }

    /// An error detected at wire bit `at_bit` of an attempt that started at `start_ns`: the
    /// error flag (6), its echo by the nodes that see it later (up to 6), the delimiter (8) and
    /// the intermission (3).
    fn error_frame(&mut self, start_ns: u64, at_bit: u64, ack_error: bool) -> Attempt {
        let bit = self.bit_ns();
        let end_ns = start_ns + (at_bit + 6 + 6 + 8 + u64::from(INTERFRAME_BITS)) * bit;
        self.stats.busy_ns += end_ns - start_ns;
        self.stats.error_frames += 1;
        self.free_at_ns = end_ns;
        self.runs.frame(start_ns, end_ns, bit);
        Attempt::Failed { end_ns, ack_error }
    }

    /// Whether the host interface loses this delivered frame (injected).
    pub fn host_drops(&mut self) -> bool {
        let p = self.faults.host_drop_probability;
        let lost = p > 0.0 && self.rng.random_bool(p.clamp(0.0, 1.0));
        if lost {
            self.stats.host_drops += 1;
        }
        lost
    }
}

/// Bits before the data field of an extended frame: SOF, 11 + 18 identifier bits, SRR, IDE,
/// RTR, r1, r0 and the 4-bit DLC.
const BITS_BEFORE_DATA: u64 = 1 + 11 + 1 + 1 + 18 + 1 + 2 + 4;
/// Bits before the DLC.
const BITS_BEFORE_DLC: u64 = BITS_BEFORE_DATA - 4;

/// The unstuffed bit at which frames with one identifier first differ (in the DLC or the data,
/// MSB first): where the node sending recessive sees its bit error. Stuff bits before it are
/// the same in every frame (the bits before it are), so the twin counts from the unstuffed
/// position (ASSUMPTION: the error comes up to ~1 bit in 5 earlier than on the wire).
pub fn first_differing_bit(frames: &[Frame]) -> u64 {
    let Some(first) = frames.first() else {
        return BITS_BEFORE_DATA;
    };
    let mut at = u64::MAX;
    for f in &frames[1..] {
        let bit = if f.len() != first.len() {
            let d = (f.len() ^ first.len()) as u8;
            BITS_BEFORE_DLC + u64::from(d.leading_zeros().saturating_sub(4))
        } else {
            match f.data().iter().zip(first.data()).position(|(a, b)| a != b) {
                Some(k) => {
                    let d = f.data()[k] ^ first.data()[k];
                    BITS_BEFORE_DATA + 8 * k as u64 + u64::from(d.leading_zeros())
                }
                None => continue,
            }
        };
        at = at.min(bit);
    }
    if at == u64::MAX { BITS_BEFORE_DATA } else { at }
}

/// Which of the frames with one identifier survives a data collision: the one whose first
/// differing bit is dominant (0), i.e. the smallest DLC then the smallest data, MSB first.
pub fn dominant_frame(frames: &[Frame]) -> Option<Frame> {
    frames
        .iter()
        .min_by(|a, b| (a.len(), a.data()).cmp(&(b.len(), b.data())))
        .copied()
}

/// A frame waiting in a node's transmit buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pending {
    /// The frame.
    pub frame: Frame,
    /// When it was queued, ns.
    pub queued_at_ns: u64,
}

/// Index of the highest-priority (lowest identifier) frame among `pending`.
pub fn highest_priority(pending: &[Pending]) -> Option<usize> {
    pending
        .iter()
        .enumerate()
        .min_by_key(|(_, p)| (p.frame.id(), p.queued_at_ns))
        .map(|(i, _)| i)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tessera_protocol::timing::frame_duration_ns;

    fn frame(id: u32) -> Frame {
        Frame::new(id, &[1, 2, 3, 4]).unwrap()
    }

    #[test]
    fn delivered_frames_take_their_exact_stuffed_time() {
        let mut bus = CanBus::new(1_000_000, 1);
        let f = frame(0x0123_4567);
        let Attempt::Delivered { eof_ns, end_ns } = bus.attempt(&f, 1000, true, 0) else {
            panic!("not delivered")
        };
        assert_eq!(end_ns - 1000, frame_duration_ns(&f, 1_000_000));
        assert_eq!(end_ns - eof_ns, 3000);
        assert_eq!(
            bus.stats.delivered.other
                + bus.stats.delivered.requests
                + bus.stats.delivered.replies
                + bus.stats.delivered.bulk,
            1
        );
    }

    #[test]
    fn arbitration_picks_the_lowest_identifier() {
        let p = [
            Pending {
                frame: frame(0x300),
                queued_at_ns: 0,
            },
            Pending {
                frame: frame(0x100),
                queued_at_ns: 50,
            },
            Pending {
                frame: frame(0x200),
                queued_at_ns: 0,
            },
        ];
        assert_eq!(highest_priority(&p), Some(1));
        assert_eq!(highest_priority(&[]), None);
    }

    #[test]
    fn corruption_and_missing_ack_give_error_frames() {
        let mut bus = CanBus::new(1_000_000, 2);
        bus.faults.corrupt_next = 1;
        let f = frame(0x10);
        assert!(matches!(
            bus.attempt(&f, 0, true, 0),
            Attempt::Failed {
                ack_error: false,
                ..
            }
        ));
        let Attempt::Failed {
            end_ns,
            ack_error: true,
        } = bus.attempt(&f, 200_000, false, 0)
        else {
            panic!("ack")
        };
        // The ACK error is seen at the ACK slot: the frame up to it plus 23 bits of error frame.
        let wire = u64::from(frame_bits(&f).frame());
        assert_eq!(end_ns - 200_000, (wire - 9 + 23) * 1000);
        assert_eq!(bus.stats.error_frames, 2);
        assert!(matches!(
            bus.attempt(&f, 400_000, true, 0),
            Attempt::Delivered { .. }
        ));
    }
}
