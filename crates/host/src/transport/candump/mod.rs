//! `candump -L` recording and replay, so any session can be inspected with can-utils
//! (`canplayer`, `log2asc`, `cansniffer`), python-can, SavvyCAN, Wireshark or
//! `tessera protocol decode`.
//!
//! A recording looks like a capture: each line's time is the frame's bus time (for a host frame,
//! when it was on the wire, where the transport can tell) on an epoch base (by default the wall
//! clock when the recording began), and lines never go back in time. Lines have no direction
//! field (python-can writes ` R`/` T`; Wireshark 4.0's candump reader refuses it, and a Tessera
//! identifier's direction bit already says who sent the frame).

mod line;

pub use line::{
    Body, CAN_ERR_FLAG, LineError, LogDirection, NotTessera, Record, error_class_names, parse,
    seconds_to_us,
};

use std::cmp::Reverse;
use std::collections::{BinaryHeap, VecDeque};
use std::io::{BufRead, Write};
use std::time::SystemTime;

use tessera_protocol::Frame;
use tessera_protocol::candump::Line;

use super::{BusStats, TimedFrame, Transport, TransportError};
use crate::time::BusTime;

/// A frame waiting for every earlier frame to be known before it is written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Pending {
    time: BusTime,
    order: u64,
    frame: Frame,
}

impl Ord for Pending {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        (self.time, self.order).cmp(&(o.time, o.order))
    }
}

impl PartialOrd for Pending {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}

/// Microseconds since the Unix epoch now (zero if the clock is before 1970).
pub fn wall_clock_us() -> u64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_micros()).unwrap_or(u64::MAX))
}

/// Wraps a transport and writes every frame sent and received as a `candump -L` line.
///
/// Host frames are stamped when the transport reports them on the wire
/// ([`Transport::report_transmissions`]: the twin, the simulation, SocketCAN); a transport that
/// cannot tell (an slcan adapter) has them stamped when they were queued. Lines are held until
/// every frame before them is known, then written in bus-time order.
pub struct Recorder<T, W: Write> {
    inner: T,
    out: Option<W>,
    interface: String,
    epoch_us: u64,
    wire_times: bool,
    pending: BinaryHeap<Reverse<Pending>>,
    order: u64,
    last_us: u64,
}

impl<T: Transport, W: Write + Send> Recorder<T, W> {
    /// Records `inner` into `out`, naming the interface `interface` in each line, on the
    /// wall-clock epoch: the transport's present moment is written as the wall clock now.
    pub fn new(inner: T, out: W, interface: &str) -> Self {
        let epoch_us = wall_clock_us().saturating_sub(inner.now().as_micros());
        Self::with_epoch_us(inner, out, interface, epoch_us)
    }

    /// Records with each line's time `epoch_us` + the frame's bus time, microseconds.
    pub fn with_epoch_us(mut inner: T, out: W, interface: &str, epoch_us: u64) -> Self {
        let wire_times = inner.report_transmissions();
        Self {
            inner,
            out: Some(out),
            interface: interface.to_owned(),
            epoch_us,
            wire_times,
            pending: BinaryHeap::new(),
            order: 0,
            last_us: 0,
        }
    }

    /// The wrapped transport.
    pub fn inner(&self) -> &T {
        &self.inner
    }

    /// The epoch of the lines, microseconds since the Unix epoch.
    pub fn epoch_us(&self) -> u64 {
        self.epoch_us
    }

    /// Whether host frames are stamped with their time on the wire (else when queued).
    pub fn stamps_host_frames_on_the_wire(&self) -> bool {
        self.wire_times
    }

    /// Writes what is still held, flushes and returns the writer.
    pub fn finish(mut self) -> Result<W, TransportError> {
        self.collect_transmitted();
        self.write_up_to(BusTime::NEVER)?;
        let mut out = self
            .out
            .take()
            .ok_or_else(|| self.io_error("already finished"))?;
        out.flush().map_err(|source| TransportError::Io {
            what: self.interface.clone(),
            source,
        })?;
        Ok(out)
    }

    fn io_error(&self, why: &str) -> TransportError {
        TransportError::Io {
            what: self.interface.clone(),
            source: std::io::Error::other(why.to_owned()),
        }
    }

    fn collect_transmitted(&mut self) {
        if self.wire_times {
            for f in self.inner.take_transmitted() {
                self.hold(f.time, f.frame);
            }
        }
    }
}

impl<T, W: Write> Recorder<T, W> {
    fn hold(&mut self, time: BusTime, frame: Frame) {
        self.order += 1;
        self.pending.push(Reverse(Pending {
            time,
            order: self.order,
            frame,
        }));
    }

    /// Writes every held line at or before `watermark`, in time order.
    fn write_up_to(&mut self, watermark: BusTime) -> Result<(), TransportError> {
        while let Some(Reverse(p)) = self.pending.peek().copied() {
            if p.time > watermark {
                break;
            }
            self.pending.pop();
            // Bus times only grow; the guard keeps a file monotonic whatever a transport does.
            let time_us = self
                .epoch_us
                .saturating_add(p.time.as_micros())
                .max(self.last_us);
            self.last_us = time_us;
            let line = Line {
                time_us,
                interface: &self.interface,
                frame: &p.frame,
            };
            let Some(out) = self.out.as_mut() else {
                return Ok(());
            };
            writeln!(out, "{line}").map_err(|source| TransportError::Io {
                what: self.interface.clone(),
                source,
            })?;
        }
        Ok(())
    }
}

impl<T, W: Write> Drop for Recorder<T, W> {
    fn drop(&mut self) {
        // What is still held is written in order; a failing writer was already reported.
        if self.write_up_to(BusTime::NEVER).is_ok()
            && let Some(out) = self.out.as_mut()
        {
            let _ = out.flush();
        }
    }
}

impl<T: Transport, W: Write + Send> Transport for Recorder<T, W> {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn now(&self) -> BusTime {
        self.inner.now()
    }
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        let queued = self.inner.now();
        self.inner.send(frame)?;
        if !self.wire_times {
            self.hold(queued, *frame);
        }
        self.collect_transmitted();
        Ok(())
    }
    fn recv_until(&mut self, deadline: BusTime) -> Result<Option<TimedFrame>, TransportError> {
        let got = self.inner.recv_until(deadline)?;
        self.collect_transmitted();
        // Every frame before the watermark is now known: later receptions come after it, and
        // later transmissions after the transport's present.
        let watermark = match &got {
            Some(f) => {
                self.hold(f.time, f.frame);
                f.time
            }
            None => deadline.min(self.inner.now()),
        };
        self.write_up_to(watermark)?;
        Ok(got)
    }
    fn stats(&self) -> Option<BusStats> {
        self.inner.stats()
    }
    fn pulse_sync(&mut self) -> Result<bool, TransportError> {
        self.inner.pulse_sync()
    }
    // The recorder keeps the transmission reports for its own lines: a recorder wrapped in
    // another one reports none (the defaults).
}

/// Why a log could not be loaded.
#[derive(Debug, thiserror::Error)]
#[error("line {line}: {reason}")]
pub struct LogLoadError {
    /// 1-based line number.
    pub line: usize,
    /// What is wrong with it.
    pub reason: String,
}

/// Plays back a `candump -L` log as a receive-only transport, on the log's own clock: frames
/// come out in order and `now` is the timestamp of the last frame returned.
pub struct Replay {
    name: String,
    frames: VecDeque<TimedFrame>,
    now: BusTime,
    /// Well-formed lines that hold no Tessera frame (standard, remote, FD and error frames).
    pub skipped: usize,
}

impl Replay {
    /// Loads a log. Blank lines and `#` comments are skipped, and so are well-formed lines of
    /// other traffic (counted in [`Replay::skipped`]); a line that is not `candump -L` is an
    /// error naming the line. Timestamps are taken relative to the first.
    pub fn from_reader(name: &str, mut r: impl BufRead) -> Result<Self, LogLoadError> {
        let mut frames = VecDeque::new();
        let mut epoch: Option<u64> = None;
        let mut skipped = 0;
        let mut buf = Vec::new();
        for i in 1.. {
            buf.clear();
            let n = r.read_until(b'\n', &mut buf).map_err(|e| LogLoadError {
                line: i,
                reason: e.to_string(),
            })?;
            if n == 0 {
                break;
            }
            let text = buf.trim_ascii();
            if text.is_empty() || text.starts_with(b"#") {
                continue;
            }
            let record = parse(text).map_err(|e| LogLoadError {
                line: i,
                reason: format!("{e}: `{}`", String::from_utf8_lossy(text)),
            })?;
            let Ok(frame) = record.tessera_frame() else {
                skipped += 1;
                continue;
            };
            let e = *epoch.get_or_insert(record.time_us);
            frames.push_back(TimedFrame {
                time: BusTime(record.time_us.saturating_sub(e).saturating_mul(1_000)),
                frame,
            });
        }
        Ok(Self {
            name: name.to_owned(),
            frames,
            now: BusTime::ZERO,
            skipped,
        })
    }

    /// Frames left.
    pub fn remaining(&self) -> usize {
        self.frames.len()
    }
}

impl Transport for Replay {
    fn name(&self) -> &str {
        &self.name
    }
    fn now(&self) -> BusTime {
        self.now
    }
    fn send(&mut self, _frame: &Frame) -> Result<(), TransportError> {
        Err(TransportError::ReadOnly(self.name.clone()))
    }
    fn recv_until(&mut self, deadline: BusTime) -> Result<Option<TimedFrame>, TransportError> {
        match self.frames.front() {
            Some(f) if f.time <= deadline => {
                let f = *f;
                self.frames.pop_front();
                self.now = self.now.max(f.time);
                Ok(Some(f))
            }
            Some(_) => {
                self.now = self.now.max(deadline);
                Ok(None)
            }
            None if deadline == BusTime::NEVER => Err(TransportError::Closed(self.name.clone())),
            None => {
                self.now = self.now.max(deadline);
                Ok(None)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transport::loopback;
    use std::time::Duration;

    #[test]
    fn record_then_replay() {
        let (host, mut peer) = loopback::pair("lo");
        let mut rec = Recorder::new(host, Vec::new(), "can0");
        let a = Frame::new(0x0400_0000, &[]).unwrap();
        let b = Frame::new(0x0420_0010, &[1, 2, 3, 4]).unwrap();
        rec.send(&a).unwrap();
        peer.send(&b).unwrap();
        let got = rec.recv_until(rec.now() + Duration::from_secs(5)).unwrap();
        assert_eq!(got.map(|f| f.frame), Some(b));
        let log = String::from_utf8(rec.finish().unwrap()).unwrap();
        assert_eq!(log.lines().count(), 2);
        assert!(log.lines().all(|l| l.contains(" can0 ")), "{log}");
        let mut replay = Replay::from_reader("replay", log.as_bytes()).unwrap();
        assert_eq!(replay.remaining(), 2);
        let f1 = replay.recv_until(BusTime::NEVER).unwrap().unwrap();
        let f2 = replay.recv_until(BusTime::NEVER).unwrap().unwrap();
        assert_eq!((f1.frame, f2.frame), (a, b));
        assert!(f2.time >= f1.time);
        assert!(replay.send(&a).is_err());
        assert!(replay.recv_until(BusTime::NEVER).is_err());
    }

    #[test]
    fn bad_log_names_the_line() {
        let log = "(1.000000) can0 04000000#\n\n(1.5) can0 123#00 R\n(1.6) can0 12#00\n";
        let err = Replay::from_reader("r", log.as_bytes()).err().unwrap();
        assert_eq!(err.line, 4);
        assert!(err.reason.contains("identifier"), "{err}");
        let ok = Replay::from_reader("r", &log.as_bytes()[..log.len() - 17]).unwrap();
        assert_eq!((ok.remaining(), ok.skipped), (1, 1));
    }
}
