//! Broadcast firmware update of a module on the digital twin: every MCU's real bootloader takes
//! the stream, verifies and installs it, and comes back running the new image, which its
//! application then reports (the version in its slot's header). An image the slot cannot hold
//! takes no node out of its application, a bus that destroys frames costs retransmissions and
//! nothing else, and a failure mid-update leaves every node on a bootable application.
//!
//! `cargo test -p tessera-host --test twin_update`

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::sync::atomic::{AtomicBool, Ordering};

use tessera_geometry::Layout;
use tessera_host::engine::EngineConfig;
use tessera_host::fleet::FocalPlane;
use tessera_host::fleet::update::{
    NoProgress, UpdateError, UpdateOptions, UpdateProgress, UpdateReport, pack_image,
    synthetic_body,
};
use tessera_host::sim::boot::APP_IMAGE_MAX;
use tessera_host::transport::twin::SharedTwin;
use tessera_host::twin::{TwinConfig, TwinFocalPlane};
use tessera_protocol::image::ImageError;
use tessera_protocol::msg::reply::Identity;
use tessera_protocol::msg::types::{IdentifyPage, Program};
use tessera_protocol::units::FirmwareVersion;
use tessera_protocol::{Reply, Request};

const V2: FirmwareVersion = FirmwareVersion::new(2, 0, 0);

/// A module on the twin whose bus destroys `corrupt` of the frames (error frame, then the
/// transmitter retries, as CAN does).
fn module(corrupt: f64) -> (TwinFocalPlane, FocalPlane) {
    let layout = Layout::preset("module").unwrap();
    let tw = TwinFocalPlane::new(&layout, &TwinConfig::default()).unwrap();
    {
        let mut p = tessera_host::transport::twin::lock(&tw.plane);
        for s in &mut p.segments {
            s.bus.faults.corrupt_probability = corrupt;
        }
    }
    let fp = tw.focal_plane(layout, EngineConfig::default());
    (tw, fp)
}

/// What each of the 63 robots runs, asked independently of the updater.
fn running(fp: &mut FocalPlane) -> Vec<(Program, FirmwareVersion)> {
    let ids: Vec<(usize, Request)> = (0..63)
        .map(|r| {
            (
                r,
                Request::Identify {
                    page: IdentifyPage::Version,
                },
            )
        })
        .collect();
    fp.unicast(&ids)
        .into_iter()
        .map(|(r, a)| {
            let a = a.unwrap_or_else(|e| panic!("robot {r}: {e}"));
            match a.reply {
                Reply::Identity(Identity::Version {
                    firmware, program, ..
                }) => (program, firmware),
                other => panic!("robot {r}: {other:?}"),
            }
        })
        .collect()
}

fn image(len: usize) -> Vec<u8> {
    pack_image(
        &synthetic_body(len, 7),
        tessera_protocol::image::TESSERA_G431_HARDWARE_ID,
        V2,
    )
}

fn assert_all_new(rep: &UpdateReport, fp: &mut FocalPlane) {
    let f = &rep.segments[0].failed;
    assert_eq!(f.len(), 0, "{:?}", &f[..f.len().min(3)]);
    assert_eq!(rep.verified(), 63);
    for (r, v) in running(fp).into_iter().enumerate() {
        assert_eq!(v, (Program::Application, V2), "robot {r}");
    }
}

#[test]
fn a_module_on_the_twin_updates_and_every_node_reports_the_new_version() {
    // 0.1 % of frames destroyed on the wire (CAN error frames and retransmissions).
    let (_tw, mut fp) = module(0.001);
    let image = image(20_000);
    let rep = fp
        .update_firmware(&image, &UpdateOptions::default(), &NoProgress)
        .unwrap();
    assert_all_new(&rep, &mut fp);
    // A second run finds every node up to date and sends nothing.
    let again = fp
        .update_firmware(&image, &UpdateOptions::default(), &NoProgress)
        .unwrap();
    assert_eq!(again.failed(), 0);
    assert_eq!(
        again
            .segments
            .iter()
            .map(|s| s.up_to_date.len())
            .sum::<usize>(),
        63
    );
    assert_eq!(again.segments[0].chunks_sent, 0);
}

#[test]
fn with_five_percent_of_frames_destroyed_every_node_ends_verified_and_running() {
    let (tw, mut fp) = module(0.05);
    let rep = fp
        .update_firmware(&image(20_000), &UpdateOptions::default(), &NoProgress)
        .unwrap();
    assert_all_new(&rep, &mut fp);
    // The bus did destroy frames (about one in twenty), and each was sent again.
    let stats = tessera_host::transport::twin::lock(&tw.plane).segments[0]
        .bus
        .stats;
    assert!(
        stats.retransmissions * 30 > rep.chunks as u64,
        "{} retransmissions for {} chunks",
        stats.retransmissions,
        rep.chunks
    );
}

#[test]
fn an_image_larger_than_the_slot_is_refused_before_any_node_reboots() {
    let (_tw, mut fp) = module(0.0);
    let before = running(&mut fp);
    assert!(before.iter().all(|v| v.0 == Program::Application));
    let big = image(60 * 1024);
    let err = fp
        .update_firmware(&big, &UpdateOptions::default(), &NoProgress)
        .unwrap_err();
    let UpdateError::Image(ImageError::TooLarge { len, max }) = err else {
        panic!("{err}")
    };
    assert_eq!((len as usize, max), (big.len(), APP_IMAGE_MAX));
    assert!(err.to_string().contains("application slot"), "{err}");
    // Every node still runs the application it ran.
    assert_eq!(running(&mut fp), before);
}

/// Breaks board 1's transceiver when the stream starts (its 21 nodes are then in their
/// bootloader, holding the session) and repairs it when the updater starts recovering.
struct BoardFailsMidUpdate {
    plane: SharedTwin,
    broken: AtomicBool,
}

impl UpdateProgress for BoardFailsMidUpdate {
    fn stage(&self, _: u16, stage: &str) {
        let ok = match stage {
            "stream" if !self.broken.swap(true, Ordering::Relaxed) => false,
            "recover" => true,
            _ => return,
        };
        tessera_host::transport::twin::lock(&self.plane).segments[0].boards[1]
            .set_transceiver_ok(ok);
    }
    fn chunks(&self, _: u16, _: u64, _: u64) {}
}

#[test]
fn after_a_failure_mid_update_every_node_runs_an_application() {
    let (tw, mut fp) = module(0.0);
    let before = running(&mut fp);
    let progress = BoardFailsMidUpdate {
        plane: tw.plane.clone(),
        broken: AtomicBool::new(false),
    };
    let rep = fp
        .update_firmware(&image(20_000), &UpdateOptions::default(), &progress)
        .unwrap();
    let s = &rep.segments[0];
    assert_eq!(
        (s.verified.len(), s.failed.len()),
        (42, 21),
        "{:?}",
        s.failed
    );
    assert!(s.stranded.is_empty(), "{:?}", s.stranded);
    for (n, why) in &s.failed {
        assert!(
            why.contains(&format!("back on its application {}", before[0].1)),
            "{n}: {why}"
        );
    }
    let now = running(&mut fp);
    let updated = now
        .iter()
        .filter(|v| **v == (Program::Application, V2))
        .count();
    let previous = now.iter().filter(|v| **v == before[0]).count();
    assert_eq!((updated, previous), (42, 21), "{now:?}");
}

/// Cuts the power of board 2's MCUs once `at` chunks of the first stream are out and
/// restores it 500 chunks later (flash kept, RAM lost: each bootloader restarts from its
/// boot-status record).
struct BoardPowerCycledMidStream {
    plane: SharedTwin,
    at: u64,
    off: AtomicBool,
    done: AtomicBool,
}

impl UpdateProgress for BoardPowerCycledMidStream {
    fn stage(&self, _: u16, _: &str) {}
    fn chunks(&self, _: u16, sent: u64, _: u64) {
        let mut p = tessera_host::transport::twin::lock(&self.plane);
        let now_us = p.segments[0].now_ns() / 1000;
        let board = &mut p.segments[0].boards[2];
        if sent >= self.at && !self.off.swap(true, Ordering::Relaxed) {
            for m in &mut board.mcus {
                m.power_off(now_us);
            }
        } else if sent >= self.at + 500 && !self.done.swap(true, Ordering::Relaxed) {
            board.power_on(now_us);
        }
    }
}

#[test]
fn nodes_power_cycled_mid_stream_resume_their_session_and_every_node_ends_running() {
    let (tw, mut fp) = module(0.0);
    let progress = BoardPowerCycledMidStream {
        plane: tw.plane.clone(),
        at: 1000,
        off: AtomicBool::new(false),
        done: AtomicBool::new(false),
    };
    let rep = fp
        .update_firmware(&image(20_000), &UpdateOptions::default(), &progress)
        .unwrap();
    assert!(progress.done.load(Ordering::Relaxed));
    assert_all_new(&rep, &mut fp);
    // The outage cost board 2 what it missed while off, not a whole new stream.
    let s = &rep.segments[0];
    assert!(s.rounds >= 1, "{s:?}");
    assert!((s.chunks_sent as usize) < 2 * rep.chunks, "{s:?}");
}
