//! SocketCAN against a virtual CAN interface: kernel receive timestamps and the echo of the
//! host's own frames. Runs when the interface exists (`TESSERA_VCAN`, default `vcan0`); create
//! one with
//!
//! ```text
//! sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0
//! ```
//!
//! Without it the test prints SKIPPED and passes (containers and CI machines usually have no
//! vcan module).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::time::Duration;

use tessera_host::Transport;
use tessera_host::time::BusTime;
use tessera_host::transport::socketcan::SocketCan;
use tessera_protocol::Frame;

fn interface() -> Option<String> {
    let name = std::env::var("TESSERA_VCAN").unwrap_or_else(|_| "vcan0".to_owned());
    if std::path::Path::new("/sys/class/net").join(&name).exists() {
        Some(name)
    } else {
        eprintln!(
            "SKIPPED: no CAN interface `{name}` on this machine (sudo modprobe vcan && sudo ip \
             link add dev {name} type vcan && sudo ip link set up {name}; or set TESSERA_VCAN)"
        );
        None
    }
}

#[test]
fn frames_carry_kernel_timestamps_and_own_frames_come_back_as_transmissions() {
    let Some(name) = interface() else {
        return;
    };
    let mut host = SocketCan::open(&name).unwrap();
    let mut node = SocketCan::open(&name).unwrap();
    assert!(host.kernel_timestamps(), "SO_TIMESTAMPNS refused on {name}");
    assert!(
        host.report_transmissions(),
        "CAN_RAW_RECV_OWN_MSGS refused on {name}"
    );

    // A node frame: stamped by the kernel between the send and the read.
    let reply = Frame::new(0x0420_0010, &[1, 2, 3, 4]).unwrap();
    let before = host.now();
    node.send(&reply).unwrap();
    std::thread::sleep(Duration::from_millis(50));
    let got = host
        .recv_until(host.now() + Duration::from_secs(2))
        .unwrap()
        .expect("the node's frame");
    let read_at = host.now();
    assert_eq!(got.frame, reply);
    assert!(got.time >= before && got.time <= read_at);
    // The kernel stamped it on arrival, not when it was read 50 ms later.
    assert!(
        read_at.since(got.time) >= Duration::from_millis(40),
        "{got:?} read at {read_at}"
    );

    // The host's own frame: reported as transmitted with its echo's stamp, never returned as
    // received, and heard by the node.
    let request = Frame::new(0x0400_0010, &[]).unwrap();
    let sent_at = host.now();
    host.send(&request).unwrap();
    let none = host
        .recv_until(host.now() + Duration::from_millis(200))
        .unwrap();
    assert_eq!(none, None, "the host's own frame came back as received");
    let tx = host.take_transmitted();
    assert_eq!(tx.len(), 1);
    assert_eq!(tx[0].frame, request);
    assert!(tx[0].time >= sent_at && tx[0].time <= host.now());
    let heard = node
        .recv_until(node.now() + Duration::from_secs(2))
        .unwrap();
    assert_eq!(heard.map(|f| f.frame), Some(request));
    assert_ne!(host.now(), BusTime::ZERO);
}
