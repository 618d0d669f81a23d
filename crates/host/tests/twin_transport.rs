//! The request engine against the digital twin: real firmware on motor physics.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::sync::{Arc, Mutex};
use std::time::Duration;

use tessera_geometry::{InstrumentConfig, Layout};
use tessera_host::engine::{EngineConfig, SegmentEngine};
use tessera_host::transport::twin::TwinTransport;
use tessera_protocol::{Address, NodeId, Reply, Request};

/// Nodes booted with their ids (these tests are about the engine, not discovery:
/// `first_light.rs` is).
fn preassigned() -> tessera_twin::BoardConfig {
    tessera_twin::BoardConfig {
        preassign_ids: true,
        ..tessera_twin::BoardConfig::default()
    }
}

#[test]
fn a_twin_module_answers_a_status_broadcast() {
    let layout = Layout::module(InstrumentConfig::tessera()).unwrap();
    let mut plane = tessera_twin::FocalPlane::new(layout, &preassigned(), 3).unwrap();
    plane.boot().unwrap();
    let shared = Arc::new(Mutex::new(plane));
    let t = TwinTransport::all(&shared).remove(0);
    let mut e = SegmentEngine::new(0, t, EngineConfig::default());
    let nodes: Vec<NodeId> = NodeId::all().take(63).collect();
    let r = e
        .broadcast(Address::Segment, Request::Status, &nodes)
        .unwrap();
    assert_eq!(r.answers.len(), 63, "missing {:?}", r.missing);
    let Reply::Status(s) = r.answers[&nodes[0]].reply else {
        panic!()
    };
    println!("twin node status: {}", s.flags);
    e.wait(Duration::from_millis(5)).unwrap();
}

/// A datum of every robot of a twin module through the fleet commands (8 s of wall time:
/// `cargo test -p tessera-host --release --test twin_transport -- --ignored`): every node
/// takes the command and ends with both axes datumed, none faulted, none still running.
#[test]
#[ignore = "slow: 37 s of virtual time on the twin"]
fn twin_robots_take_a_datum() {
    let layout = Layout::module(InstrumentConfig::tessera()).unwrap();
    let mut plane = tessera_twin::FocalPlane::new(layout.clone(), &preassigned(), 3).unwrap();
    plane.boot().unwrap();
    let shared = Arc::new(Mutex::new(plane));
    let transports: Vec<Box<dyn tessera_host::Transport>> = TwinTransport::all(&shared)
        .into_iter()
        .map(|t| Box::new(t) as Box<dyn tessera_host::Transport>)
        .collect();
    let mut fp = tessera_host::fleet::FocalPlane::new(layout, transports, EngineConfig::default());
    let d = fp.datum(tessera_protocol::Axes::Both, Duration::from_secs(40));
    assert_eq!(d.len(), 63);
    assert!(
        d.values().all(Result::is_ok),
        "{:?}",
        d.values().find(|r| r.is_err())
    );
    let st = fp.status();
    use tessera_protocol::Status;
    let datumed = Status(Status::DATUM_ALPHA.0 | Status::DATUM_BETA.0);
    let wrong =
        Status(Status::DATUM_FAULT_ALPHA.0 | Status::DATUM_FAULT_BETA.0 | Status::DATUM_RUNNING.0);
    assert_eq!(st.len(), 63);
    for s in st.values() {
        let s = s.as_ref().unwrap();
        assert!(
            s.flags.contains(datumed) && !s.flags.intersects(wrong),
            "{}",
            s.flags
        );
    }
}
