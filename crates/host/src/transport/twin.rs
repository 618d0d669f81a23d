//! The digital twin (`tessera-twin`) as a transport: every segment of a twin focal plane,
//! whose MCUs run the real firmware on motor, gear and bus physics, in virtual time.
//!
//! All segments of a twin share one clock (neighbour contacts couple them), so each segment
//! transport advances the whole plane while it waits, one 0.5 ms control tick at a time.
//! Several segment threads advancing together see time pass faster, like a host scheduled
//! late; a one-segment run (a module) is exactly repeatable, a multi-segment one repeats its
//! physics but not the interleaving of the host threads.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, MutexGuard};

use tessera_protocol::Frame;
use tessera_twin::FocalPlane as TwinPlane;

use super::{BusStats, TimedFrame, Transport, TransportError};
use crate::time::BusTime;

/// One control tick, ns (the twin advances in ticks).
const STEP_NS: u64 = 500_000;
/// With no deadline, give up after this much silent virtual time, ns.
const NEVER_LIMIT_NS: u64 = 10_000_000_000;

/// A shared twin focal plane.
pub type SharedTwin = Arc<Mutex<TwinPlane>>;

/// One segment of a twin.
pub struct TwinTransport {
    plane: SharedTwin,
    segment: usize,
    name: String,
    rx: VecDeque<TimedFrame>,
}

/// Locks a shared twin (a panic in another thread does not make the plane unusable).
pub fn lock(p: &SharedTwin) -> MutexGuard<'_, TwinPlane> {
    p.lock().unwrap_or_else(|e| e.into_inner())
}

impl TwinTransport {
    /// The transports of every segment of `plane`.
    pub fn all(plane: &SharedTwin) -> Vec<TwinTransport> {
        let n = lock(plane).segments.len();
        (0..n)
            .map(|segment| TwinTransport {
                plane: Arc::clone(plane),
                segment,
                name: format!("twin{segment}"),
                rx: VecDeque::new(),
            })
            .collect()
    }

    fn closed(&self, why: &str) -> TransportError {
        TransportError::Closed(format!("{}: {why}", self.name))
    }

    fn pull(&mut self, p: &mut TwinPlane) -> Result<(), TransportError> {
        let seg = p
            .segment_mut(self.segment)
            .map_err(|e| self.closed(&e.to_string()))?;
        for r in seg.take_received() {
            self.rx.push_back(TimedFrame {
                time: BusTime(r.at_ns),
                frame: r.frame,
            });
        }
        Ok(())
    }
}

impl Transport for TwinTransport {
    fn name(&self) -> &str {
        &self.name
    }

    fn now(&self) -> BusTime {
        BusTime(lock(&self.plane).now_ns())
    }

    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        let mut p = lock(&self.plane);
        let seg = p
            .segment_mut(self.segment)
            .map_err(|e| self.closed(&e.to_string()))?;
        seg.send(*frame);
        Ok(())
    }

    fn recv_until(&mut self, deadline: BusTime) -> Result<Option<TimedFrame>, TransportError> {
        let plane = Arc::clone(&self.plane);
        let start = lock(&plane).now_ns();
        loop {
            if let Some(f) = self.rx.front().copied() {
                if f.time <= deadline {
                    self.rx.pop_front();
                    return Ok(Some(f));
                }
                return Ok(None);
            }
            let mut p = lock(&plane);
            self.pull(&mut p)?;
            if !self.rx.is_empty() {
                continue;
            }
            let now = p.now_ns();
            if deadline == BusTime::NEVER && now.saturating_sub(start) > NEVER_LIMIT_NS {
                return Err(self.closed("no frame for 10 s of virtual time"));
            }
            if now >= deadline.0 {
                return Ok(None);
            }
            p.advance(STEP_NS.min(deadline.0 - now));
        }
    }

    fn stats(&self) -> Option<BusStats> {
        let mut p = lock(&self.plane);
        let s = p.segment_mut(self.segment).ok()?.stats();
        Some(BusStats {
            host_frames: 0,
            node_frames: 0,
            busy: std::time::Duration::from_nanos(s.busy_ns),
            errors: s.error_frames,
        })
    }

    fn report_transmissions(&mut self) -> bool {
        let mut p = lock(&self.plane);
        p.segment_mut(self.segment)
            .map(|seg| seg.report_host_transmissions())
            .is_ok()
    }

    fn take_transmitted(&mut self) -> Vec<TimedFrame> {
        let mut p = lock(&self.plane);
        p.segment_mut(self.segment)
            .map(|seg| {
                seg.take_host_transmitted()
                    .into_iter()
                    .map(|r| TimedFrame {
                        time: BusTime(r.at_ns),
                        frame: r.frame,
                    })
                    .collect()
            })
            .unwrap_or_default()
    }

    fn pulse_sync(&mut self) -> Result<bool, TransportError> {
        let mut p = lock(&self.plane);
        let now = p.now_ns();
        let seg = p
            .segment_mut(self.segment)
            .map_err(|e| self.closed(&e.to_string()))?;
        for b in 0..seg.boards.len() {
            seg.sync_pulse(b, now)
                .map_err(|e| TransportError::Protocol {
                    what: format!("twin{}", self.segment),
                    reason: e.to_string(),
                })?;
        }
        Ok(true)
    }
}
