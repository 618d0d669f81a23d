//! `tessera bench update-model`: bus time of a firmware update of one CAN segment, unicast one
//! node at a time (with the per-chunk acknowledgement of the paper's bootloader, and without)
//! versus the broadcast of `tessera_firmware::boot`, against the raw limit, all with the exact
//! stuffed length of the real frames (`tessera_protocol::timing::frame_bits`).
//!
//! Two kinds of figures:
//! - **model**: sums of frame bits over the frames each scheme sends (every chunk frame of the
//!   image, every node's reply frame with its own identifier), plus the waits the nodes impose
//!   (page erase, double-word program) for the wall-clock time;
//! - **simulated**: the real host driver (`BroadcastUpdate`) against one real `Bootloader` per
//!   node on mock flash (`tessera_firmware::boot::sim`), with optional per-node frame loss.

use std::time::Instant;

use crate::args;

use anyhow::{Context, Result, bail};
use clap::Args;
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tessera_firmware::boot::mock::{MOCK_HARDWARE_ID, MockBootHardware, image_header};
use tessera_firmware::boot::sim::{self, SimNode, SimReport};
use tessera_firmware::boot::{BroadcastUpdate, DriverConfig, NodeOutcome, UpdateReport, slot};
use tessera_firmware::layout::{self, DOUBLE_WORD_PROGRAM_TYP_US};
use tessera_firmware::persist;
use tessera_firmware::record_log::RecordLog;
use tessera_protocol::id::POSITIONERS_PER_SEGMENT;
use tessera_protocol::timing::{BITRATE, frame_bits};
use tessera_protocol::units::FirmwareVersion;
use tessera_protocol::{
    Address, CommandCode, Frame, Id, Message, NodeId, Reply, ReplyCode, Request, Seq, crc,
};

/// Paper ("Scalability"): about 45 minutes to update about 1,500 boards over CAN.
const PAPER_FOCAL_PLANE_S: f64 = 45.0 * 60.0;
/// The broadcast update's design goals: bus time within 1.3x of the raw limit (every chunk
/// frame once); a WST focal plane updated in under 10 s of bus time.
const GOAL_RATIO: f64 = 1.3;
const GOAL_FOCAL_PLANE_S: f64 = 10.0;
/// The driver holds at most a full segment.
const CAPACITY: usize = POSITIONERS_PER_SEGMENT as usize;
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
    /// Probability that a node misses a chunk frame, independently per node and frame
    /// (pessimistic: CAN retransmits corrupted frames; real losses are resets and overruns).
    #[arg(long, default_value_t = 0.0, value_parser = args::probability)]
    loss: f64,
    /// Seed of the image bytes and of the losses.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Skip the simulations (frame-bit model only).
    #[arg(long)]
    model_only: bool,
    /// Nodes simulated for the one-at-a-time unicast figure (scaled to all nodes).
    #[arg(long, default_value_t = 2, value_parser = args::positive_count::<u16>)]
    unicast_sample: u16,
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
    let erase_wait_s =
        f64::from(DriverConfig::new(SESSION, group, image.len() as u32).erase_wait_us) * 1e-6;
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

/// `count` simulated nodes of the segment, each with an old application installed.
fn sim_nodes(ids: &[NodeId]) -> Result<Vec<SimNode>> {
    let old = make_image(1024, 99)?;
    ids.iter()
        .map(|id| {
            let mut hw = MockBootHardware::new([
                id.module(),
                id.board(),
                id.positioner(),
                0x5A,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
            ]);
            let mut log = RecordLog::open(
                &mut hw.flash,
                layout::CONFIG_LOG,
                layout::CONFIG_FRAME as u16,
                1,
            )
            .map_err(|e| anyhow::anyhow!("mock flash: {e}"))?;
            log.append(
                &mut hw.flash,
                persist::key::NODE_ID,
                &[id.module(), id.board(), id.positioner()],
            )
            .map_err(|e| anyhow::anyhow!("mock flash: {e}"))?;
            hw.install_directly(&old)
                .map_err(|e| anyhow::anyhow!("mock flash: {e}"))?;
            Ok(SimNode::new(hw))
        })
        .collect()
}

struct SimRun {
    sim: SimReport,
    driver: UpdateReport,
    booted: usize,
    host_cpu_s: f64,
}

fn simulate(image: &[u8], ids: &[NodeId], group: Address, loss: f64, seed: u64) -> Result<SimRun> {
    let mut nodes = sim_nodes(ids)?;
    let cfg = DriverConfig::new(SESSION, group, image.len() as u32);
    let mut driver =
        BroadcastUpdate::<CAPACITY>::new(cfg, image, ids).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x1055);
    let t0 = Instant::now();
    let sim = sim::run(
        &mut driver,
        &mut nodes,
        |_, f, _| {
            loss > 0.0
                && matches!(Id::from_raw(f.id()), Ok(Id::Bulk(_)))
                && rng.random::<f64>() < loss
        },
        50_000_000,
    );
    let host_cpu_s = t0.elapsed().as_secs_f64();
    if !sim.finished {
        bail!(
            "the simulated update did not finish within the step limit: {} host frames and {} \
             replies sent, {} frames lost, {} receive-FIFO overruns",
            sim.host_frames,
            sim.reply_frames,
            sim.lost,
            sim.overruns
        );
    }
    let booted = driver
        .outcomes()
        .filter(|(_, o)| *o == NodeOutcome::Booted)
        .count();
    Ok(SimRun {
        sim,
        driver: driver.report(),
        booted,
        host_cpu_s,
    })
}

/// Runs the command.
pub(crate) fn run(a: UpdateModelArgs) -> Result<()> {
    if a.nodes == 0 || a.nodes > POSITIONERS_PER_SEGMENT {
        bail!(
            "--nodes {} outside 1-{POSITIONERS_PER_SEGMENT} (one segment)",
            a.nodes
        );
    }
    if a.loss >= 1.0 {
        bail!("--loss 1 loses every chunk: no update can finish; give a probability below 1");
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
    row(
        "broadcast (this protocol), model",
        secs(m.broadcast_bits),
        secs(m.broadcast_bits) + m.broadcast_wait_s,
    );
    let mut broadcast_bus_s = secs(m.broadcast_bits);
    let mut broadcast_wall_s = broadcast_bus_s + m.broadcast_wait_s;
    if !a.model_only {
        let sample: Vec<NodeId> = ids
            .iter()
            .copied()
            .take(usize::from(a.unicast_sample.max(1)))
            .collect();
        let (mut bus, mut wall) = (0.0, 0.0);
        for (k, id) in sample.iter().enumerate() {
            let r = simulate(
                &image,
                &[*id],
                Address::Node(*id),
                a.loss,
                a.seed + k as u64,
            )?;
            if r.booted != 1 {
                bail!(
                    "simulated unicast update of {id} did not complete: {} verified, {} failed \
                     after {} requests ({} timeouts, {} busy replies)",
                    r.driver.verified,
                    r.driver.failed,
                    r.driver.requests,
                    r.driver.timeouts,
                    r.driver.busy_replies
                );
            }
            bus += r.sim.bus_s();
            wall += r.sim.wall_us as f64 * 1e-6;
        }
        let scale = f64::from(a.nodes) / sample.len() as f64;
        row(
            &format!(
                "unicast, streamed, simulated ({} nodes, scaled)",
                sample.len()
            ),
            bus * scale,
            wall * scale,
        );
        let r = simulate(&image, &ids, Address::Segment, a.loss, a.seed)?;
        broadcast_bus_s = r.sim.bus_s();
        broadcast_wall_s = r.sim.wall_us as f64 * 1e-6;
        row(
            "broadcast, simulated (real driver and bootloaders)",
            broadcast_bus_s,
            broadcast_wall_s,
        );
        println!();
        println!(
            "broadcast simulation: {}/{} nodes booted the new image; {} chunk frames ({} re-sent), {} requests ({} timed out, {} busy), {} replies; frames lost {} (loss) + {} (receive-FIFO overruns during flash stalls); host CPU {:.1} s",
            r.booted,
            a.nodes,
            r.driver.chunk_frames,
            r.driver.resent_chunks,
            r.driver.requests,
            r.driver.timeouts,
            r.driver.busy_replies,
            r.sim.reply_frames,
            r.sim.lost,
            r.sim.overruns,
            r.host_cpu_s
        );
        if r.booted != usize::from(a.nodes) {
            bail!(
                "the simulated broadcast left {} nodes without the new image",
                usize::from(a.nodes) - r.booted
            );
        }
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
}
