//! `tessera bench update-model`: bus time of a firmware update of one CAN segment, unicast one
//! node at a time (with the per-chunk acknowledgement of the paper's bootloader, and without)
//! versus the broadcast of `tessera_firmware::boot`, against the raw limit, all with the exact
//! stuffed length of the real frames (`tessera_protocol::timing::frame_bits`).
//!
//! Two kinds of figures:
//! - **model**: sums of frame bits over the frames each scheme sends (every chunk frame of the
//!   image, every node's reply frame with its own identifier), plus the waits the nodes impose
//!   (page erase, double-word program) for the wall-clock time;
//! - **simulated**: the host's driver (`tessera_host::fleet::update`, as `tessera firmware
//!   update` runs it) on a full segment of the digital twin: every MCU runs the real bootloader
//!   and application on the twin's flash model (DS12589 timings), on a bit-timed bus with
//!   arbitration, 3-deep receive FIFOs and optional corrupted frames (error frame, then the
//!   transmitter retries, as CAN does).

use std::time::Instant;

use crate::args;

use anyhow::{Context, Result, anyhow, bail};
use clap::Args;
use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tessera_firmware::boot::mock::{MOCK_HARDWARE_ID, image_header};
use tessera_firmware::boot::slot;
use tessera_firmware::layout::{self, DOUBLE_WORD_PROGRAM_TYP_US, PAGE_ERASE_MAX_US};
use tessera_geometry::Layout;
use tessera_host::engine::EngineConfig;
use tessera_host::fleet::update::{NoProgress, UpdateOptions, UpdateReport as HostReport};
use tessera_host::twin::{TwinConfig, TwinFocalPlane};
use tessera_protocol::id::POSITIONERS_PER_SEGMENT;
use tessera_protocol::timing::{BITRATE, frame_bits};
use tessera_protocol::units::FirmwareVersion;
use tessera_protocol::{
    Address, CommandCode, Frame, IdentifyPage, Identity, Message, NodeId, Program, Reply,
    ReplyCode, Request, Seq, crc,
};
use tessera_twin::BusStats;

/// Paper ("Scalability"): about 45 minutes to update about 1,500 boards over CAN.
const PAPER_FOCAL_PLANE_S: f64 = 45.0 * 60.0;
/// The broadcast update's design goals: bus time within 1.3x of the raw limit (every chunk
/// frame once); a WST focal plane updated in under 10 s of bus time.
const GOAL_RATIO: f64 = 1.3;
const GOAL_FOCAL_PLANE_S: f64 = 10.0;
const SESSION: u8 = 7;

/// Options of `tessera bench update-model`.
#[derive(Args)]
pub(crate) struct UpdateModelArgs {
    /// Nodes on the segment (paper: at most 756 = 12 modules x 3 boards x 21).
    #[arg(long, default_value_t = 756, value_parser = args::positive_count::<u16>)]
    nodes: u16,
    /// Image size in bytes, header included (default: the largest image the application slot
    /// holds, `tessera_firmware::layout::APPLICATION_IMAGE_MAX`).
    #[arg(long)]
    image_bytes: Option<u32>,
    /// Segments updated in parallel, each on its own bus (WST: ~32,000 positioners = 40).
    #[arg(long, default_value_t = 40, value_parser = args::positive_count::<u32>)]
    segments: u32,
    /// Twin: fraction of frames corrupted on the wire (each costs an error frame and a
    /// retransmission).
    #[arg(long, default_value_t = 0.0, value_parser = args::probability)]
    error_rate: f64,
    /// Seed of the image bytes and of the twin's random draws.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Skip the twin (frame-bit model only).
    #[arg(long)]
    model_only: bool,
}

impl UpdateModelArgs {
    /// The image length to model: `--image-bytes`, or the largest image the slot holds.
    fn image_len(&self) -> usize {
        self.image_bytes.unwrap_or(layout::APPLICATION_IMAGE_MAX) as usize
    }
}

/// Bits of a frame on the bus, interframe space included.
fn bits(f: &Frame) -> u64 {
    u64::from(frame_bits(f).with_interframe())
}

fn secs(bits: u64) -> f64 {
    bits as f64 / f64::from(BITRATE)
}

fn request_bits(to: Address, req: Request) -> Result<u64> {
    Ok(bits(&Message::request(to, Seq::new(1)?, req)?.to_frame()))
}

fn reply_bits(node: NodeId, command: CommandCode, reply: Reply) -> Result<u64> {
    Ok(bits(
        &Message::reply_from(node, command, Seq::new(1)?, ReplyCode::Ok, reply)?.to_frame(),
    ))
}

/// A deterministic image of `len` bytes: header + pseudo-random body.
fn make_image(len: usize, seed: u64) -> Result<Vec<u8>> {
    if len < 128 || len > layout::APPLICATION_IMAGE_MAX as usize {
        bail!(
            "image of {len} bytes: it must hold a 64-byte header and fit the {}-byte slot",
            layout::APPLICATION_IMAGE_MAX
        );
    }
    let mut body = vec![0u8; len - 64];
    ChaCha8Rng::seed_from_u64(seed).fill_bytes(&mut body);
    let mut img = image_header(&body, MOCK_HARDWARE_ID, FirmwareVersion::new(2, 0, 0)).to_vec();
    img.extend_from_slice(&body);
    Ok(img)
}

/// The frame-bit model of the three schemes.
struct Model {
    chunks: u32,
    raw_bits: u64,
    broadcast_bits: u64,
    broadcast_wait_s: f64,
    unicast_acked_bits: u64,
    unicast_acked_wait_s: f64,
    unicast_stream_bits: u64,
    unicast_stream_wait_s: f64,
}

fn model(image: &[u8], nodes: &[NodeId]) -> Result<Model> {
    let chunks = slot::chunk_count(image.len() as u32);
    let mut raw_bits = 0u64;
    for i in 0..chunks {
        let mut dw = [0xFF; 8];
        for (d, s) in dw.iter_mut().zip(image.iter().skip(usize::from(i) * 8)) {
            *d = *s;
        }
        raw_bits += bits(&Message::update_data(SESSION, i, dw)?.to_frame());
    }
    let begin = Request::UpdateBegin {
        session: SESSION,
        image_len: image.len() as u32,
        image_crc32: crc::crc32(image),
    };
    let verify = Reply::UpdateVerify {
        crc32: crc::crc32(image),
        missing: 0,
    };
    // Per node: its acknowledgements (each with the node's own identifier, so its own stuffing).
    let mut acks = 0u64;
    let mut verifies = 0u64;
    let mut unicast_requests = 0u64;
    let mut chunk_acks = 0u64;
    for &id in nodes {
        acks += reply_bits(id, CommandCode::UpdateBegin, Reply::Ack)?;
        acks += reply_bits(id, CommandCode::BootApplication, Reply::Ack)?;
        verifies += reply_bits(id, CommandCode::UpdateEnd, verify)?;
        let to = Address::Node(id);
        unicast_requests += request_bits(to, begin)?
            + request_bits(to, Request::UpdateEnd)?
            + request_bits(to, Request::BootApplication)?;
        // The paper's bootloader acknowledges every frame: modelled as one empty reply frame
        // from the node per chunk (the shape of this protocol's acknowledgements).
        chunk_acks += u64::from(chunks) * reply_bits(id, CommandCode::UpdateBegin, Reply::Ack)?;
    }
    let group = Address::Segment;
    let group_requests = request_bits(group, begin)?
        + request_bits(group, Request::UpdateEnd)?
        + request_bits(group, Request::BootApplication)?;
    let n = nodes.len() as f64;
    // The host waits for the erase of the staging pages at the datasheet maximum (DS12589).
    let erase_wait_s =
        f64::from(slot::pages_for(image.len() as u32)) * f64::from(PAGE_ERASE_MAX_US) * 1e-6;
    Ok(Model {
        chunks: u32::from(chunks),
        raw_bits,
        broadcast_bits: group_requests + acks + verifies + raw_bits,
        broadcast_wait_s: erase_wait_s,
        unicast_acked_bits: unicast_requests
            + acks
            + verifies
            + chunk_acks
            + raw_bits * nodes.len() as u64,
        // Each node pre-erases while the host waits, and programs each chunk before its ack.
        unicast_acked_wait_s: n
            * (erase_wait_s + f64::from(chunks) * f64::from(DOUBLE_WORD_PROGRAM_TYP_US) * 1e-6),
        unicast_stream_bits: unicast_requests + acks + verifies + raw_bits * nodes.len() as u64,
        unicast_stream_wait_s: n * erase_wait_s,
    })
}

/// One broadcast update on the twin.
struct TwinRun {
    rep: HostReport,
    /// Bus statistics of the update (segment 0).
    bus: BusStats,
    /// Nodes the host asked afterwards that run the new image.
    running_new: usize,
    host_cpu_s: f64,
}

/// Updates the first `nodes` robots of a twin segment with `image`, with `error_rate` of the
/// frames corrupted on the wire. The twin is one module when it holds them, else a full
/// segment (the other robots run their application and ignore the bulk frames).
fn simulate(image: &[u8], nodes: u16, error_rate: f64, seed: u64) -> Result<TwinRun> {
    let preset = if nodes <= 63 { "module" } else { "segment" };
    let layout = Layout::preset(preset).map_err(|e| anyhow!("{e}"))?;
    let cfg = TwinConfig {
        seed,
        ..TwinConfig::default()
    };
    let tw = TwinFocalPlane::new(&layout, &cfg)?;
    let before = {
        let mut p = tessera_host::transport::twin::lock(&tw.plane);
        let s = p.segments.first_mut().context("the twin has no segment")?;
        s.bus.faults.corrupt_probability = error_rate;
        s.bus.stats
    };
    let mut host_layout = layout.clone();
    host_layout.robots.truncate(usize::from(nodes));
    let mut fp = tw.focal_plane(host_layout, EngineConfig::default());
    let t0 = Instant::now();
    let rep = fp.update_firmware(image, &UpdateOptions::default(), &NoProgress)?;
    let host_cpu_s = t0.elapsed().as_secs_f64();
    let mut bus = tessera_host::transport::twin::lock(&tw.plane)
        .segments
        .first()
        .map(|s| s.bus.stats)
        .unwrap_or_default();
    bus.busy_ns -= before.busy_ns.min(bus.busy_ns);
    bus.retransmissions -= before.retransmissions.min(bus.retransmissions);
    bus.rx_overflows -= before.rx_overflows.min(bus.rx_overflows);
    let version = rep.version;
    let ask: Vec<(usize, Request)> = (0..usize::from(nodes))
        .map(|r| {
            let page = IdentifyPage::Version;
            (r, Request::Identify { page })
        })
        .collect();
    let running_new = fp
        .unicast(&ask)
        .into_values()
        .filter(|a| {
            matches!(a, Ok(a) if matches!(a.reply, Reply::Identity(Identity::Version {
                firmware, program: Program::Application, ..
            }) if Some(firmware) == version))
        })
        .count();
    Ok(TwinRun {
        rep,
        bus,
        running_new,
        host_cpu_s,
    })
}

/// Prints the model's rows; returns the broadcast's (bus, wall) time.
fn model_rows(m: &Model, row: &dyn Fn(&str, f64, f64)) -> (f64, f64) {
    let raw_s = secs(m.raw_bits);
    row("raw limit (image chunks only)", raw_s, raw_s);
    row(
        "unicast, per-chunk ack (paper's scheme), model",
        secs(m.unicast_acked_bits),
        secs(m.unicast_acked_bits) + m.unicast_acked_wait_s,
    );
    row(
        "unicast, streamed (this protocol, one node at a time), model",
        secs(m.unicast_stream_bits),
        secs(m.unicast_stream_bits) + m.unicast_stream_wait_s,
    );
    let bus = secs(m.broadcast_bits);
    row(
        "broadcast (this protocol), model",
        bus,
        bus + m.broadcast_wait_s,
    );
    (bus, bus + m.broadcast_wait_s)
}

/// Runs the twin row; returns the broadcast's (bus, wall) time.
fn twin_row(a: &UpdateModelArgs, image: &[u8], row: &dyn Fn(&str, f64, f64)) -> Result<(f64, f64)> {
    let r = simulate(image, a.nodes, a.error_rate, a.seed)?;
    let bus_s = r.bus.busy_ns as f64 * 1e-9;
    let wall_s = r.rep.elapsed_s();
    row(
        "broadcast, digital twin (host driver, real bootloaders)",
        bus_s,
        wall_s,
    );
    println!();
    let s = r.rep.segments.first().cloned().unwrap_or_default();
    println!(
        "twin: {}/{} nodes verified, {} asked afterwards run the new image; {} chunk frames \
         ({} chunks, {} repair rounds); bus: {} retransmissions of corrupted frames, {} receive-FIFO \
         overflows; host CPU {:.1} s",
        r.rep.verified(),
        a.nodes,
        r.running_new,
        s.chunks_sent,
        r.rep.chunks,
        s.rounds,
        r.bus.retransmissions,
        r.bus.rx_overflows,
        r.host_cpu_s
    );
    for (n, why) in s.failed.iter().take(10) {
        println!("  failed {n}: {why}");
    }
    if r.running_new != usize::from(a.nodes) {
        bail!(
            "the broadcast on the twin left {} nodes without the new image",
            usize::from(a.nodes) - r.running_new
        );
    }
    Ok((bus_s, wall_s))
}

/// Runs the command.
pub(crate) fn run(a: UpdateModelArgs) -> Result<()> {
    if a.nodes == 0 || a.nodes > POSITIONERS_PER_SEGMENT {
        bail!(
            "--nodes {} outside 1-{POSITIONERS_PER_SEGMENT} (one segment)",
            a.nodes
        );
    }
    if a.error_rate > 0.5 {
        bail!(
            "--error-rate {} corrupts most frames: the nodes go error-passive and the host bus-off; \
             give at most 0.5",
            a.error_rate
        );
    }
    let image = make_image(a.image_len(), a.seed).context("--image-bytes")?;
    let ids: Vec<NodeId> = NodeId::all().take(usize::from(a.nodes)).collect();
    let m = model(&image, &ids)?;
    let raw_s = secs(m.raw_bits);
    println!(
        "image {} B = {} chunks; {} nodes; 1 Mbit/s; raw limit = sum of the stuffed bits of every chunk frame = {} bits = {:.3} s ({:.1} bits/frame)",
        image.len(),
        m.chunks,
        a.nodes,
        m.raw_bits,
        raw_s,
        m.raw_bits as f64 / f64::from(m.chunks)
    );
    println!();
    println!(
        "| scheme | bus time per segment | x raw | wall time per segment (bus + node waits) |"
    );
    println!("|---|---|---|---|");
    let row = |name: &str, bus_s: f64, wall_s: f64| {
        println!(
            "| {name} | {} | {:.2} | {} |",
            human(bus_s),
            bus_s / raw_s,
            human(wall_s)
        );
    };
    let (mut broadcast_bus_s, mut broadcast_wall_s) = model_rows(&m, &row);
    if !a.model_only {
        (broadcast_bus_s, broadcast_wall_s) = twin_row(&a, &image, &row)?;
    }
    println!(
        "RAM per node: size_of::<Bootloader>() = {} bytes (the chunk map is {} bytes)",
        std::mem::size_of::<tessera_firmware::boot::Bootloader>(),
        std::mem::size_of::<tessera_firmware::boot::ChunkMap>()
    );
    let ratio = broadcast_bus_s / raw_s;
    let pages = f64::from(slot::pages_for(image.len() as u32));
    let install_s = pages
        * (f64::from(tessera_firmware::boot::PAGE_ERASE_TYP_US)
            + 256.0 * f64::from(DOUBLE_WORD_PROGRAM_TYP_US))
        * 1e-6
        + f64::from(layout::STAGING.count)
            * f64::from(tessera_firmware::boot::PAGE_ERASE_TYP_US)
            * 1e-6;
    println!();
    println!(
        "broadcast / raw = {ratio:.3} (goal <= {GOAL_RATIO}): {}",
        if ratio <= GOAL_RATIO {
            "met"
        } else {
            "NOT met"
        }
    );
    println!(
        "focal plane of {} segments in parallel: {} of bus time per segment, {} wall until the host is done, + {} for the nodes' copy into the slot and staging clean-up (typical flash times); paper: {} for ~1,500 boards; goal < {GOAL_FOCAL_PLANE_S} s of bus time: {}",
        a.segments,
        human(broadcast_bus_s),
        human(broadcast_wall_s),
        human(install_s),
        human(PAPER_FOCAL_PLANE_S),
        if broadcast_bus_s < GOAL_FOCAL_PLANE_S {
            "met"
        } else {
            "NOT met"
        }
    );
    Ok(())
}

fn human(s: f64) -> String {
    if s >= 120.0 {
        format!("{:.1} min", s / 60.0)
    } else {
        format!("{s:.3} s")
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cmd {
        #[command(flatten)]
        args: UpdateModelArgs,
    }

    #[test]
    fn the_default_image_fills_the_application_slot_and_one_byte_more_is_refused() {
        let a = Cmd::try_parse_from(["update-model"]).unwrap().args;
        let len = a.image_len();
        assert_eq!(len, layout::APPLICATION_IMAGE_MAX as usize);
        let img = make_image(len, a.seed).unwrap();
        assert_eq!(img.len(), len);
        assert!(make_image(len + 1, a.seed).is_err());
    }

    #[test]
    fn the_twin_row_updates_every_node_of_a_module_through_corrupted_frames() {
        let image = make_image(8192, 3).unwrap();
        let r = simulate(&image, 63, 0.05, 1).unwrap();
        assert_eq!(r.rep.verified(), 63, "{:?}", r.rep.segments[0].failed);
        assert_eq!(r.running_new, 63);
        assert!(
            r.bus.retransmissions > 0 && r.bus.busy_ns > 0,
            "{:?}",
            r.bus
        );
    }
}
