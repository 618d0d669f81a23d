//! slcan end to end: the real `Slcan` transport opens one side of a pseudo-terminal pair by
//! its path; on the other side the software adapter bridges to a simulated 63-robot module.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use tessera_geometry::{InstrumentConfig, Layout};
use tessera_host::engine::{EngineConfig, SegmentEngine};
use tessera_host::sim::{SimConfig, SimFocalPlane};
use tessera_host::transport::slcan::{PosixSerial, Slcan, emulator};
use tessera_protocol::{Address, JointAngle, NodeId, Reply, Request};

#[test]
fn slcan_over_a_pty_reaches_a_simulated_module() {
    let layout = Layout::module(InstrumentConfig::tessera()).unwrap();
    let fp = SimFocalPlane::new(&layout, &SimConfig::default());
    let bus = fp.transports().remove(0);
    let pty = nix::pty::openpty(None, None).unwrap();
    let path = nix::unistd::ttyname(&pty.slave).unwrap();
    let adapter_side = PosixSerial::from_fd(pty.master).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let stop2 = Arc::clone(&stop);
    let adapter = std::thread::spawn(move || {
        emulator::run(adapter_side, bus, stop2, Duration::from_millis(1))
    });

    let host_side = PosixSerial::open(path.to_str().unwrap()).unwrap();
    let mut slcan = Slcan::open("slcan0", host_side, 1_000_000).unwrap();
    assert_eq!(slcan.status_flags().unwrap(), 0);
    let config = EngineConfig {
        reply_timeout: Duration::from_millis(500),
        ..EngineConfig::default()
    };
    let mut e = SegmentEngine::new(0, slcan, config);
    let nodes: Vec<NodeId> = NodeId::all().take(63).collect();
    let r = e
        .broadcast(Address::Segment, Request::Status, &nodes)
        .unwrap();
    assert_eq!(r.answers.len(), 63, "missing {:?}", r.missing);

    let n = nodes[10];
    let go = Request::GoToAbsolute {
        alpha: Some(JointAngle::from_deg(170.0)),
        beta: None,
    };
    e.request_ok(n, go).unwrap();
    // Virtual time on the far side follows the wall clock, as fast as this machine lets the
    // adapter thread run: wait until the node no longer reports motion (no timed assertion;
    // the bound only keeps a broken bridge from hanging the test).
    for _ in 0..200 {
        e.wait(Duration::from_millis(100)).unwrap();
        let Reply::Status(s) = e.request_ok(n, Request::Status).unwrap() else {
            panic!("not a status")
        };
        let moving = tessera_protocol::Status::MOVING_ALPHA | tessera_protocol::Status::MOVING_BETA;
        if !s.flags.intersects(moving) {
            break;
        }
    }
    let Reply::Position { alpha, .. } = e.request_ok(n, Request::GetPosition).unwrap() else {
        panic!("not a position")
    };
    assert!((alpha.to_deg() - 170.0).abs() < 1e-3, "{alpha:?}");
    assert!(e.now() > tessera_host::BusTime::ZERO);

    stop.store(true, Ordering::Relaxed);
    let stats = adapter.join().unwrap().unwrap();
    assert!(stats.to_bus >= 3 && stats.to_serial >= 65, "{stats:?}");
    drop(pty.slave);
}

#[test]
fn a_silent_serial_device_is_a_clear_error() {
    // A pty with nothing on the other side behaves like a device that is not an slcan adapter.
    let pty = nix::pty::openpty(None, None).unwrap();
    let path = nix::unistd::ttyname(&pty.slave).unwrap();
    let io = PosixSerial::open(path.to_str().unwrap()).unwrap();
    let err = Slcan::open("slcan0", io, 1_000_000)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("did not answer"), "{err}");
    assert!(Slcan::open("x", PosixSerial::open(path.to_str().unwrap()).unwrap(), 333).is_err());
    drop(pty);
}

/// A pty pair with an emulated adapter of `dialect` on one side bridging to a 63-robot module;
/// returns the host side's path, the slave descriptor, the stop flag and the adapter thread.
fn adapter_on_a_pty(
    dialect: emulator::Dialect,
) -> (
    String,
    std::os::fd::OwnedFd,
    Arc<AtomicBool>,
    std::thread::JoinHandle<
        Result<emulator::EmulatorStats, tessera_host::transport::TransportError>,
    >,
) {
    let layout = Layout::module(InstrumentConfig::tessera()).unwrap();
    let fp = SimFocalPlane::new(&layout, &SimConfig::default());
    let bus = fp.transports().remove(0);
    let pty = nix::pty::openpty(None, None).unwrap();
    let path = nix::unistd::ttyname(&pty.slave).unwrap();
    let adapter_side = PosixSerial::from_fd(pty.master).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let stop2 = Arc::clone(&stop);
    let adapter = std::thread::spawn(move || {
        emulator::run_as(dialect, adapter_side, bus, stop2, Duration::from_millis(1))
    });
    (path.to_str().unwrap().to_owned(), pty.slave, stop, adapter)
}

#[test]
fn stock_canable_firmware_is_tolerated_and_closed_on_drop() {
    let (path, slave, _stop, adapter) = adapter_on_a_pty(emulator::Dialect::Canable);
    let spec = format!("{path}?baud=921600&bitrate=1000000");
    let mut slcan = Slcan::open_spec("slcan0", &spec).unwrap();
    assert_eq!(slcan.adapter(), Some(emulator::CANABLE_VERSION));
    assert!(
        slcan
            .notes()
            .iter()
            .any(|n| n.contains("`Z0`") && n.contains("BEL")),
        "{:?}",
        slcan.notes()
    );
    let err = slcan.status_flags().unwrap_err().to_string();
    assert!(err.contains("does not implement `F`"), "{err}");
    let config = EngineConfig {
        reply_timeout: Duration::from_millis(500),
        ..EngineConfig::default()
    };
    let mut e = SegmentEngine::new(0, slcan, config);
    let nodes: Vec<NodeId> = NodeId::all().take(63).collect();
    let r = e
        .broadcast(Address::Segment, Request::Status, &nodes)
        .unwrap();
    assert_eq!(r.answers.len(), 63, "missing {:?}", r.missing);
    // Dropping the engine drops the transport, which sends `C`; closing the last slave
    // descriptor then ends the adapter's run (the pty hangs up after the `C` is read).
    drop(e);
    drop(slave);
    let stats = adapter.join().unwrap().unwrap();
    assert!(!stats.left_open, "{stats:?}");
    assert_eq!(stats.lost_closed, 0, "{stats:?}");
    assert!(stats.to_bus >= 1 && stats.to_serial >= 63, "{stats:?}");
}

/// An adapter that accepts every setup command but refuses every transmission (as a Lawicel
/// CANUSB does while bus-off), scripted on the master side of a pty.
fn refusing_adapter(master: std::os::fd::OwnedFd) -> std::thread::JoinHandle<()> {
    use tessera_host::transport::slcan::SerialIo;
    let mut io = PosixSerial::from_fd(master).unwrap();
    std::thread::spawn(move || {
        let mut line = Vec::new();
        let mut buf = [0u8; 256];
        while let Ok(n) = io.read_until(&mut buf, None) {
            for &b in &buf[..n] {
                if b != b'\r' {
                    line.push(b);
                    continue;
                }
                let answer: &[u8] = match line.first() {
                    Some(b'V') => b"V1013\r",
                    Some(b'T') => b"\x07",
                    _ => b"\r",
                };
                if io.write_all(answer).is_err() {
                    return;
                }
                line.clear();
            }
        }
    })
}

#[test]
fn an_adapter_that_refuses_frames_is_named() {
    use tessera_host::transport::Transport;
    let pty = nix::pty::openpty(None, None).unwrap();
    let path = nix::unistd::ttyname(&pty.slave).unwrap();
    let adapter = refusing_adapter(pty.master);
    let config = tessera_host::transport::slcan::SlcanConfig::default();
    let mut slcan = Slcan::open_device("slcan0", path.to_str().unwrap(), &config).unwrap();
    assert!(slcan.notes().is_empty(), "{:?}", slcan.notes());
    assert_eq!(slcan.adapter(), Some("V1013"));
    let frame = tessera_protocol::Frame::new(0x0400_0000, &[1]).unwrap();
    slcan.send(&frame).unwrap();
    let err = slcan
        .recv_until(slcan.now() + Duration::from_millis(300))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("adapter `V1013`") && err.contains("refused to transmit"),
        "{err}"
    );
    assert_eq!(slcan.tx_refused, 1);
    drop(slcan);
    drop(pty.slave);
    adapter.join().unwrap();
}

#[test]
fn device_specs_are_checked() {
    use tessera_host::transport::slcan::SlcanConfig;
    let (path, c) = SlcanConfig::parse_spec("/dev/ttyUSB0?baud=921600").unwrap();
    assert_eq!(
        (path, c.serial_baud, c.bitrate),
        ("/dev/ttyUSB0", 921_600, 1_000_000)
    );
    let (_, c) = SlcanConfig::parse_spec("/dev/ttyACM0?bitrate=500000&baud=9600").unwrap();
    assert_eq!((c.serial_baud, c.bitrate), (9_600, 500_000));
    for bad in [
        "/dev/x?baud=1234",
        "/dev/x?bitrate=333",
        "/dev/x?speed=1",
        "?baud=9600",
        "/dev/x?baud",
    ] {
        assert!(SlcanConfig::parse_spec(bad).is_err(), "{bad}");
    }
}
