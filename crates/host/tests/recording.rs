//! A `candump -L` recording looks like a capture: host frames stamped when they were on the
//! wire (a burst queued at one instant comes out one frame time apart), every line on the
//! chosen epoch, never back in time; a transport that cannot report transmissions still gives
//! a monotonic log.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::time::Duration;

use tessera_geometry::Layout;
use tessera_host::Transport;
use tessera_host::sim::{SimConfig, SimFocalPlane};
use tessera_host::transport::candump::{Recorder, parse};
use tessera_host::transport::loopback;
use tessera_host::twin::{TwinConfig, TwinFocalPlane};
use tessera_protocol::timing::frame_bits;
use tessera_protocol::{Address, Frame, Message, NodeId, Request, Seq};

const EPOCH_US: u64 = 1_700_000_000_000_000;

/// A burst of status requests to 21 nodes and 10 trajectory frames, all queued at once, then
/// the bus left to run; returns the log's (time, frame) lines.
fn record_burst(t: Box<dyn Transport>) -> Vec<(u64, Frame)> {
    let mut rec = Recorder::with_epoch_us(t, Vec::new(), "can0", EPOCH_US);
    assert!(rec.stamps_host_frames_on_the_wire());
    let start = rec.now();
    for p in 0..21 {
        let n = Address::Node(NodeId::new(0, 0, p).unwrap());
        let m = Message::request(n, Seq::new(1).unwrap(), Request::Status).unwrap();
        rec.send(&m.to_frame()).unwrap();
    }
    let n = Address::Node(NodeId::new(0, 1, 0).unwrap());
    for index in 0..10 {
        let data = Request::TrajectoryData {
            index,
            words: [1, 2],
        };
        let m = Message::request(n, Seq::default(), data).unwrap();
        rec.send(&m.to_frame()).unwrap();
    }
    let until = start + Duration::from_millis(50);
    while rec.recv_until(until).unwrap().is_some() {}
    let log = String::from_utf8(rec.finish().unwrap()).unwrap();
    log.lines()
        .map(|l| {
            let r = parse(l.as_bytes()).unwrap();
            (r.time_us, r.tessera_frame().unwrap())
        })
        .collect()
}

fn check_capture(lines: &[(u64, Frame)], start_us: u64) {
    let host: Vec<_> = lines
        .iter()
        .filter(|(_, f)| f.id() & (1 << 21) == 0)
        .collect();
    assert_eq!(host.len(), 31, "every host frame is in the log");
    assert!(
        lines.len() > 31 + 15,
        "and the replies: {} lines",
        lines.len()
    );
    // The first host frame ends one frame time after it was queued, not at the queueing.
    let first = host[0];
    let bits = u64::from(frame_bits(&first.1).frame());
    assert!(
        first.0 >= start_us + bits - 1,
        "{} us after {start_us}",
        first.0
    );
    for w in lines.windows(2) {
        let (a, b) = (w[0].0, w[1].0);
        let bits = u64::from(frame_bits(&w[1].1).frame());
        assert!(
            b + 1 >= a + bits,
            "{} then {}: {a} -> {b} us",
            w[0].1,
            w[1].1
        );
    }
}

#[test]
fn twin_recording_stamps_host_frames_on_the_wire() {
    let layout = Layout::preset("module").unwrap();
    let cfg = TwinConfig {
        preassigned_ids: true,
        ..TwinConfig::default()
    };
    let twin = TwinFocalPlane::new(&layout, &cfg).unwrap();
    let mut t = twin.transports().remove(0);
    // Past the boot windows, so the nodes answer.
    while t
        .recv_until(t.now() + Duration::from_millis(600))
        .unwrap()
        .is_some()
    {}
    let start_us = EPOCH_US + t.now().as_micros();
    check_capture(&record_burst(Box::new(t)), start_us);
}

#[test]
fn sim_recording_stamps_host_frames_on_the_wire() {
    let layout = Layout::preset("module").unwrap();
    let sim = SimFocalPlane::new(&layout, &SimConfig::default());
    let t = sim.transports().remove(0);
    let start_us = EPOCH_US + t.now().as_micros();
    check_capture(&record_burst(Box::new(t)), start_us);
}

#[test]
fn a_transport_without_reports_still_records_in_order() {
    let (host, mut peer) = loopback::pair("lo");
    let mut rec = Recorder::with_epoch_us(host, Vec::new(), "can0", EPOCH_US);
    assert!(!rec.stamps_host_frames_on_the_wire());
    let a = Frame::new(0x0400_0000, &[]).unwrap();
    let b = Frame::new(0x0420_0010, &[9]).unwrap();
    peer.send(&b).unwrap();
    std::thread::sleep(Duration::from_millis(2));
    rec.send(&a).unwrap();
    let got = rec.recv_until(rec.now() + Duration::from_secs(1)).unwrap();
    assert_eq!(got.map(|f| f.frame), Some(b));
    let log = String::from_utf8(rec.finish().unwrap()).unwrap();
    let times: Vec<u64> = log
        .lines()
        .map(|l| parse(l.as_bytes()).unwrap().time_us)
        .collect();
    assert_eq!(times.len(), 2);
    assert!(times[0] <= times[1] && times[0] >= EPOCH_US, "{log}");
}
