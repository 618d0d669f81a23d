//! One simulated segment: the bit-timed bus and its nodes.

use std::cmp::{Ordering, Reverse};
use std::collections::{BinaryHeap, HashMap, VecDeque};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tessera_geometry::{JointAngles, Layout, RobotCalibration};
use tessera_protocol::timing::{INTERFRAME_BITS, frame_bits};
use tessera_protocol::{Address, Frame, Message, NodeId};

use super::SimConfig;
use super::node::VirtualPositioner;
use crate::time::BusTime;
use crate::transport::{BusStats, TimedFrame, Transport, TransportError};

/// Bits of an error flag plus delimiter after a destroyed frame (ISO 11898-1: 6 + 8, and up to
/// 6 more superposed flags; 20 taken).
const ERROR_FRAME_BITS: u64 = 20;

#[derive(Debug, Clone, Copy)]
struct Ready {
    id: u32,
    order: u64,
    frame: Frame,
}

impl PartialEq for Ready {
    fn eq(&self, o: &Self) -> bool {
        self.id == o.id && self.order == o.order
    }
}
impl Eq for Ready {}
impl PartialOrd for Ready {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Ready {
    fn cmp(&self, o: &Self) -> Ordering {
        (self.id, self.order).cmp(&(o.id, o.order))
    }
}

/// A simulated CAN segment with its virtual positioners.
pub struct SimSegment {
    name: String,
    bit_ns: u64,
    error_rate: f64,
    rx_drop_rate: f64,
    latency_ns: u64,
    now: u64,
    bus_free: u64,
    host_tx: VecDeque<Frame>,
    staged: VecDeque<(u64, Frame)>,
    ready: BinaryHeap<Reverse<Ready>>,
    order: u64,
    rx: VecDeque<TimedFrame>,
    /// Host frames with their end of frame, once a recording asks for them.
    host_sent: Option<Vec<TimedFrame>>,
    events: BinaryHeap<Reverse<u64>>,
    /// The nodes.
    pub nodes: Vec<VirtualPositioner>,
    robots: Vec<usize>,
    truth: Vec<RobotCalibration>,
    by_id: HashMap<NodeId, usize>,
    rng: ChaCha8Rng,
    stats: BusStats,
}

fn ns_to_s(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

fn s_to_ns(s: f64) -> u64 {
    if s.is_finite() && s > 0.0 {
        (s * 1e9).round() as u64
    } else {
        0
    }
}

impl SimSegment {
    pub(super) fn new(
        index: usize,
        nodes: Vec<(usize, VirtualPositioner)>,
        truth: &Layout,
        cfg: &SimConfig,
        seed: u64,
    ) -> Self {
        let robots: Vec<usize> = nodes.iter().map(|(r, _)| *r).collect();
        let truth_cal = robots
            .iter()
            .filter_map(|r| truth.robots.get(*r).map(|x| x.calibration))
            .collect();
        let nodes: Vec<VirtualPositioner> = nodes.into_iter().map(|(_, n)| n).collect();
        let mut s = Self {
            name: format!("sim{index}"),
            bit_ns: 1_000_000_000 / u64::from(cfg.bitrate.max(1)),
            error_rate: cfg.error_rate.clamp(0.0, 0.5),
            rx_drop_rate: cfg.rx_drop_rate.clamp(0.0, 0.5),
            latency_ns: s_to_ns(cfg.reply_latency_s),
            now: 0,
            bus_free: 0,
            host_tx: VecDeque::new(),
            staged: VecDeque::new(),
            ready: BinaryHeap::new(),
            order: 0,
            rx: VecDeque::new(),
            host_sent: None,
            events: BinaryHeap::new(),
            nodes,
            robots,
            truth: truth_cal,
            by_id: HashMap::new(),
            rng: ChaCha8Rng::seed_from_u64(seed),
            stats: BusStats::default(),
        };
        s.reindex();
        s
    }

    fn reindex(&mut self) {
        self.by_id = self
            .nodes
            .iter()
            .enumerate()
            .filter_map(|(i, n)| n.node.map(|id| (id, i)))
            .collect();
    }

    /// Segment name (`sim0`, ...).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Virtual time, s.
    pub fn now_s(&self) -> f64 {
        ns_to_s(self.now)
    }

    /// Robot index (in the layout) of every node, in node order.
    pub fn robots(&self) -> &[usize] {
        &self.robots
    }

    /// The node simulating robot `robot`.
    pub fn node_of_robot(&mut self, robot: usize) -> Option<&mut VirtualPositioner> {
        let i = self.robots.iter().position(|r| *r == robot)?;
        self.nodes.get_mut(i)
    }

    /// True fibre position of every node's robot now.
    pub fn true_fibres(&self) -> Vec<(usize, [f64; 2])> {
        let t = self.now_s();
        self.nodes
            .iter()
            .zip(&self.robots)
            .zip(&self.truth)
            .map(|((n, r), cal)| {
                let (a, b) = n.true_joints(t);
                let p = cal.forward(JointAngles::new(a, b));
                (*r, [p.x_mm, p.y_mm])
            })
            .collect()
    }

    /// True joint angles of every node's robot now.
    pub fn true_joints(&self) -> Vec<(usize, JointAngles)> {
        let t = self.now_s();
        self.nodes
            .iter()
            .zip(&self.robots)
            .map(|(n, r)| {
                let (a, b) = n.true_joints(t);
                (*r, JointAngles::new(a, b))
            })
            .collect()
    }

    fn stage(&mut self, at: u64, frames: Vec<Frame>) {
        for f in frames {
            self.staged.push_back((at + self.latency_ns, f));
        }
    }

    fn note_events(&mut self, i: usize) {
        if let Some(t) = self.nodes.get(i).and_then(VirtualPositioner::next_event) {
            self.events.push(Reverse(s_to_ns(t)));
        }
    }

    fn promote(&mut self, t: u64) {
        while let Some((ready, _)) = self.staged.front() {
            if *ready > t {
                break;
            }
            if let Some((_, frame)) = self.staged.pop_front() {
                self.order += 1;
                self.ready.push(Reverse(Ready {
                    id: frame.id(),
                    order: self.order,
                    frame,
                }));
            }
        }
    }

    fn run_node_events(&mut self, t: u64) {
        while let Some(Reverse(e)) = self.events.peek().copied() {
            if e > t {
                break;
            }
            self.events.pop();
            let ts = ns_to_s(e);
            let mut all = Vec::new();
            for n in &mut self.nodes {
                let mut out = Vec::new();
                n.advance(ts, &mut out);
                all.extend(out);
            }
            self.stage(e, all);
            self.reindex();
        }
    }

    fn deliver_to_nodes(&mut self, frame: &Frame, t: u64) {
        let ts = ns_to_s(t);
        let drop = self.rx_drop_rate;
        let msg = match Message::decode(frame) {
            Ok(m) => m,
            Err(_) => return, // every node ignores frames it cannot decode
        };
        let mut produced = Vec::new();
        let mut touched = Vec::new();
        match msg {
            Message::UpdateData { id, data } => {
                for n in &mut self.nodes {
                    if drop > 0.0 && self.rng.random::<f64>() < drop {
                        continue;
                    }
                    n.on_update_data(ts, id.session, id.chunk, data);
                }
            }
            Message::Request { header, request } => {
                let targets: Vec<usize> = match header.address {
                    Address::Node(id) => self.by_id.get(&id).copied().into_iter().collect(),
                    a => (0..self.nodes.len())
                        .filter(|&i| self.nodes.get(i).is_some_and(|n| n.accepts(a)))
                        .collect(),
                };
                for i in targets {
                    if drop > 0.0 && self.rng.random::<f64>() < drop {
                        continue;
                    }
                    if let Some(n) = self.nodes.get_mut(i) {
                        n.on_request(ts, &header, &request, &mut produced);
                        touched.push(i);
                    }
                }
            }
            Message::Reply { .. } => {}
        }
        self.stage(t, produced);
        for i in touched {
            self.note_events(i);
        }
        if matches!(
            msg,
            Message::Request {
                request: tessera_protocol::Request::UidAssign { .. },
                ..
            }
        ) {
            self.reindex();
        }
    }

    /// Runs the bus until a frame for the host is available or `deadline` (ns).
    fn run_until(&mut self, deadline: u64) {
        loop {
            if self.rx.front().is_some_and(|f| f.time.0 <= deadline) {
                return;
            }
            let t = self.now.max(self.bus_free);
            self.run_node_events(t);
            self.promote(t);
            let host_id = self.host_tx.front().map(Frame::id);
            let node_id = self.ready.peek().map(|r| r.0.id);
            let from_host = match (host_id, node_id) {
                (None, None) => {
                    let next_staged = self.staged.front().map(|s| s.0);
                    let next_event = self.events.peek().map(|e| e.0);
                    let next = match (next_staged, next_event) {
                        (Some(a), Some(b)) => a.min(b),
                        (a, b) => a.or(b).unwrap_or(u64::MAX),
                    };
                    let next_rx = self.rx.front().map_or(u64::MAX, |f| f.time.0);
                    if next.min(next_rx) > deadline {
                        self.now = self.now.max(deadline.min(u64::MAX - 1));
                        return;
                    }
                    if next_rx <= next {
                        self.now = self.now.max(next_rx);
                        return;
                    }
                    self.now = self.now.max(next);
                    continue;
                }
                (Some(h), Some(n)) => h < n,
                (Some(_), None) => true,
                (None, Some(_)) => false,
            };
            if t > deadline {
                self.now = self.now.max(deadline);
                return;
            }
            let frame = if from_host {
                self.host_tx.front().copied()
            } else {
                self.ready.peek().map(|r| r.0.frame)
            };
            let Some(frame) = frame else { return };
            let bits = frame_bits(&frame);
            let frame_ns = u64::from(bits.frame()) * self.bit_ns;
            let busy_ns = frame_ns + u64::from(INTERFRAME_BITS) * self.bit_ns;
            if self.error_rate > 0.0 && self.rng.random::<f64>() < self.error_rate {
                // Destroyed somewhere in the frame: on average half of it, then the error frame.
                let wasted =
                    frame_ns / 2 + (ERROR_FRAME_BITS + u64::from(INTERFRAME_BITS)) * self.bit_ns;
                self.bus_free = t + wasted;
                self.stats.errors += 1;
                self.stats.busy += Duration::from_nanos(wasted);
                continue;
            }
            let end = t + frame_ns;
            self.bus_free = t + busy_ns;
            self.stats.busy += Duration::from_nanos(busy_ns);
            if from_host {
                self.host_tx.pop_front();
                self.stats.host_frames += 1;
                if let Some(sent) = self.host_sent.as_mut() {
                    sent.push(TimedFrame {
                        time: BusTime(end),
                        frame,
                    });
                }
                self.now = self.now.max(t);
                self.deliver_to_nodes(&frame, end);
            } else {
                // Identical frames from several nodes merge (UID search answers).
                while self
                    .ready
                    .peek()
                    .is_some_and(|r| r.0.id == frame.id() && r.0.frame == frame)
                {
                    self.ready.pop();
                }
                self.stats.node_frames += 1;

                if !(self.rx_drop_rate > 0.0 && self.rng.random::<f64>() < self.rx_drop_rate) {
                    self.rx.push_back(TimedFrame {
                        time: BusTime(end),
                        frame,
                    });
                }
            }
        }
    }

    /// Queues a host frame.
    pub fn send(&mut self, frame: Frame) {
        self.host_tx.push_back(frame);
    }

    /// Receives until `deadline`.
    pub fn recv_until(&mut self, deadline: BusTime) -> Option<TimedFrame> {
        self.run_until(deadline.0);
        match self.rx.front() {
            Some(f) if f.time.0 <= deadline.0 => {
                let f = *f;
                self.rx.pop_front();
                self.now = self.now.max(f.time.0);
                Some(f)
            }
            _ => None,
        }
    }

    /// Pulses every board's sync line now.
    pub fn pulse_sync(&mut self) {
        let t = self.now_s();
        for n in &mut self.nodes {
            n.start_armed(t, true);
        }
        for i in 0..self.nodes.len() {
            self.note_events(i);
        }
    }

    /// Bus statistics.
    pub fn stats(&self) -> BusStats {
        self.stats
    }
}

/// The [`crate::Transport`] of a simulated segment (shared with the camera, hence the lock).
pub struct SimTransport {
    seg: Arc<Mutex<SimSegment>>,
    name: String,
}

impl SimTransport {
    /// A transport onto `seg`.
    pub fn new(seg: Arc<Mutex<SimSegment>>) -> Self {
        let name = seg
            .lock()
            .map(|s| s.name.clone())
            .unwrap_or_else(|e| e.into_inner().name.clone());
        Self { seg, name }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, SimSegment> {
        self.seg.lock().unwrap_or_else(|e| e.into_inner())
    }
}

impl Transport for SimTransport {
    fn name(&self) -> &str {
        &self.name
    }
    fn now(&self) -> BusTime {
        BusTime(self.lock().now)
    }
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        self.lock().send(*frame);
        Ok(())
    }
    fn recv_until(&mut self, deadline: BusTime) -> Result<Option<TimedFrame>, TransportError> {
        let mut s = self.lock();
        let got = s.recv_until(deadline);
        if got.is_none() && deadline == BusTime::NEVER {
            return Err(TransportError::Closed(format!(
                "{}: nothing more will ever arrive (simulated bus idle)",
                self.name
            )));
        }
        Ok(got)
    }
    fn stats(&self) -> Option<BusStats> {
        Some(self.lock().stats)
    }
    fn pulse_sync(&mut self) -> Result<bool, TransportError> {
        self.lock().pulse_sync();
        Ok(true)
    }
    fn report_transmissions(&mut self) -> bool {
        self.lock().host_sent.get_or_insert_with(Vec::new);
        true
    }
    fn take_transmitted(&mut self) -> Vec<TimedFrame> {
        self.lock()
            .host_sent
            .as_mut()
            .map(std::mem::take)
            .unwrap_or_default()
    }
}
