//! Transports: one CAN segment as seen by the host.
//!
//! Every transport implements [`Transport`]: send a frame, receive the next frame (with the
//! time it was on the bus) before a deadline on the transport's own clock. Implementations:
//!
//! | transport | module | clock |
//! |---|---|---|
//! | simulated segment of virtual positioners (protocol-level) | [`crate::sim`] | virtual |
//! | in-memory pair (tests, scripted nodes) | [`loopback`] | wall |
//! | Linux SocketCAN (`can0`, `vcan0`) | [`socketcan`] | wall |
//! | slcan (Lawicel ASCII) over a serial device | [`slcan`] | wall |
//! | `candump -L` recording of any transport | [`candump::Recorder`] | the wrapped one |
//! | `candump -L` replay | [`candump::Replay`] | the log's |
//!
//! [`pcap`] writes `candump -L` records as a pcap capture for Wireshark.
//!
//! # Why blocking calls and one thread per segment (not async)
//!
//! * A simulated segment advances virtual time *inside* [`Transport::recv_until`]: waiting for
//!   a reply runs the simulation until the reply exists. An async runtime's timers run on the
//!   wall clock and would need a custom executor to do that; a blocking call does it for free.
//! * SocketCAN and serial ports are blocking file descriptors with `poll` timeouts.
//! * A focal plane has at most a few tens of segments (WST: 40), so a scoped thread per segment
//!   ([`crate::engine::Fleet`]) costs nothing and drives all segments concurrently; the
//!   per-segment engine needs no locking.

pub mod candump;
pub mod loopback;
pub mod pcap;
pub mod slcan;
pub mod socketcan;
pub mod twin;

use std::time::Duration;

use tessera_protocol::Frame;

use crate::time::BusTime;

/// A frame with the time it was on the bus: received, or (a host frame) transmitted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TimedFrame {
    /// When the frame ended on the bus, on the transport's clock.
    pub time: BusTime,
    /// The frame.
    pub frame: Frame,
}

/// What a transport could not do.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// The interface or device could not be opened.
    #[error("cannot open {what}: {reason}")]
    Open {
        /// Interface or device.
        what: String,
        /// What went wrong and what to do.
        reason: String,
    },
    /// An I/O error on an open interface.
    #[error("{what}: I/O error: {source}")]
    Io {
        /// Interface or device.
        what: String,
        /// The error.
        #[source]
        source: std::io::Error,
    },
    /// The adapter answered something this code does not understand.
    #[error("{what}: {reason}")]
    Protocol {
        /// Interface or device.
        what: String,
        /// What was wrong.
        reason: String,
    },
    /// The transport is closed (peer gone, replay finished).
    #[error("{0}: closed")]
    Closed(String),
    /// Sending is not possible on this transport (a replay).
    #[error("{0}: this transport cannot send")]
    ReadOnly(String),
}

/// One CAN segment.
///
/// Contract:
/// * `send` queues the frame for transmission and returns without waiting for the bus;
///   frames are transmitted in the order sent (CAN arbitration among the nodes decides how
///   they interleave with node traffic).
/// * `recv_until` returns the next received frame, or `Ok(None)` once the transport's clock
///   reaches `deadline`. It never drops a frame: frames arriving while nobody calls it wait in
///   a queue. Frames the host sent itself are not returned.
/// * `now` never goes backwards.
pub trait Transport: Send {
    /// Interface name used in logs and candump files (`twin0`, `can0`, `slcan0`).
    fn name(&self) -> &str;
    /// The transport's clock.
    fn now(&self) -> BusTime;
    /// Queues a frame.
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError>;
    /// The next frame, or `None` at `deadline`.
    fn recv_until(&mut self, deadline: BusTime) -> Result<Option<TimedFrame>, TransportError>;
    /// Bus occupancy statistics, where the transport can measure them.
    fn stats(&self) -> Option<BusStats> {
        None
    }
    /// Pulses the sync line of every board on the segment, if this transport drives sync
    /// lines (the simulated segment does; a plain CAN adapter does not and returns `false`,
    /// and the host starts with a broadcast `start` instead).
    fn pulse_sync(&mut self) -> Result<bool, TransportError> {
        Ok(false)
    }
    /// Asks the transport to report each host frame once it has been on the wire
    /// ([`Transport::take_transmitted`]), for recordings that stamp a frame with its bus time.
    /// Returns whether it can: a simulated bus knows, SocketCAN echoes a sent frame after it
    /// was transmitted, an slcan adapter does not say.
    fn report_transmissions(&mut self) -> bool {
        false
    }
    /// The host frames that completed on the bus since the last call, in bus order, each with
    /// its end-of-frame time. Empty unless [`Transport::report_transmissions`] returned true.
    fn take_transmitted(&mut self) -> Vec<TimedFrame> {
        Vec::new()
    }
}

impl<T: Transport + ?Sized> Transport for Box<T> {
    fn name(&self) -> &str {
        (**self).name()
    }
    fn now(&self) -> BusTime {
        (**self).now()
    }
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        (**self).send(frame)
    }
    fn recv_until(&mut self, deadline: BusTime) -> Result<Option<TimedFrame>, TransportError> {
        (**self).recv_until(deadline)
    }
    fn stats(&self) -> Option<BusStats> {
        (**self).stats()
    }
    fn pulse_sync(&mut self) -> Result<bool, TransportError> {
        (**self).pulse_sync()
    }
    fn report_transmissions(&mut self) -> bool {
        (**self).report_transmissions()
    }
    fn take_transmitted(&mut self) -> Vec<TimedFrame> {
        (**self).take_transmitted()
    }
}

/// Bus occupancy of one segment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BusStats {
    /// Frames the host sent.
    pub host_frames: u64,
    /// Frames the nodes sent.
    pub node_frames: u64,
    /// Time the bus carried bits (frames and interframe spaces).
    pub busy: Duration,
    /// Frames destroyed by injected errors (and retransmitted or lost).
    pub errors: u64,
}

/// Receives until `deadline`, handing every frame to `on_frame`; returns when the deadline is
/// reached. Used to let a bus run (for example during a move) without dropping anything.
pub fn drain_until<T: Transport + ?Sized>(
    t: &mut T,
    deadline: BusTime,
    mut on_frame: impl FnMut(TimedFrame),
) -> Result<(), TransportError> {
    while let Some(f) = t.recv_until(deadline)? {
        on_frame(f);
    }
    Ok(())
}

/// The wall clock of a hardware transport: nanoseconds since it was opened.
#[derive(Debug, Clone, Copy)]
pub struct WallClock {
    epoch: std::time::Instant,
}

impl WallClock {
    /// Starts the clock now.
    pub fn start() -> Self {
        Self {
            epoch: std::time::Instant::now(),
        }
    }

    /// Time since the clock started.
    pub fn now(&self) -> BusTime {
        BusTime(u64::try_from(self.epoch.elapsed().as_nanos()).unwrap_or(u64::MAX))
    }

    /// How long from now until `deadline` (zero if past; `None` for [`BusTime::NEVER`]).
    pub fn until(&self, deadline: BusTime) -> Option<Duration> {
        (deadline != BusTime::NEVER).then(|| deadline.since(self.now()))
    }
}
