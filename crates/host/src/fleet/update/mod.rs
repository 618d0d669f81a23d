//! `tessera firmware update IMAGE`: the bootloader's broadcast update, on every segment at once.
//!
//! Before anything is sent, the image is checked as a bootloader would check it (header and
//! body CRCs, size against the application slot, link address; [`check_image`]): an image
//! that no node could accept never takes a node out of its application.
//!
//! Per segment:
//! 1. identify every node (program, version, hardware id); nodes already running this image
//!    are left alone, nodes of other hardware are refused by the host before anything is sent;
//! 2. reboot the others into the bootloader; open the update session with one broadcast
//!    `update_begin` (image length and CRC-32); wait while the nodes erase (they answer `busy`);
//! 3. stream every 8-byte chunk once, paced to the bus so no adapter queue overflows; every
//!    node programs what it receives;
//! 4. ask every node what it lacks (one broadcast query, then per-node queries for the runs of
//!    nodes that lack something), re-send the union of the missing chunks; repeat;
//! 5. `update_end`: each node verifies the CRC-32 and reports; then `boot_application` and a
//!    final identify checks that every node runs the new version;
//! 6. every node taken out of its application that does not run the new image is sent
//!    `boot_application`, which cancels its session and starts the application still in its
//!    slot (the image is staged beside it, so a failed update leaves it intact); the report
//!    lists each such node with what went wrong and where it ended.
//!
//! Resumption: the session number is derived from the image CRC, so re-running the same
//! update announces the same session; a node that still holds the session keeps its chunks
//! and the host re-sends only what is missing (the protocol's `update_query_missing`).

use std::collections::BTreeMap;
use std::sync::atomic::Ordering;
use std::time::Duration;

use tessera_protocol::image::ImageHeader;
use tessera_protocol::timing::{BITRATE, frame_duration_ns};
use tessera_protocol::{Address, IdentifyPage, Identity, NodeId, Program, Reply, Request};

use super::FocalPlane;

mod check;
mod finish;
mod image;
mod transfer;
mod types;

use crate::engine::{CommandError, SegmentEngine};
use crate::transport::Transport;
pub use check::check_image;
pub use image::{pack_image, synthetic_body};
use transfer::{Transfer, chunk_frame};
pub use types::{
    NoProgress, SegmentUpdate, UpdateError, UpdateOptions, UpdateProgress, UpdateReport,
};

/// What every step of one update shares.
struct Ctx<'a> {
    image: &'a [u8],
    header: ImageHeader,
    /// CRC-32 of the whole image (what `update_begin` announces and `update_end` checks).
    crc: u32,
    session: u8,
    chunks: usize,
    opts: &'a UpdateOptions,
    progress: &'a dyn UpdateProgress,
}

impl Ctx<'_> {
    fn aborted(&self) -> bool {
        self.opts
            .abort
            .as_ref()
            .is_some_and(|a| a.load(Ordering::Relaxed))
    }
}

fn identify<T: Transport>(
    e: &mut SegmentEngine<T>,
    page: IdentifyPage,
    nodes: &[NodeId],
) -> Result<BTreeMap<NodeId, Identity>, CommandError> {
    let g = e.broadcast(Address::Segment, Request::Identify { page }, nodes)?;
    Ok(g.answers
        .into_iter()
        .filter_map(|(n, a)| match a.reply {
            Reply::Identity(i) if a.code.is_ok() => Some((n, i)),
            _ => None,
        })
        .collect())
}

/// Step 1: which nodes to update. Nodes that do not answer or are of other hardware are
/// listed as failed (nothing is sent to them), nodes that run this version are up to date.
fn select<T: Transport>(
    e: &mut SegmentEngine<T>,
    nodes: &[NodeId],
    ctx: &Ctx<'_>,
    out: &mut SegmentUpdate,
) -> Result<Vec<NodeId>, CommandError> {
    let versions = identify(e, IdentifyPage::Version, nodes)?;
    let hw = identify(e, IdentifyPage::Uid1, nodes)?;
    let mut targets = Vec::new();
    for n in nodes {
        match (versions.get(n), hw.get(n)) {
            (None, _) | (_, None) => out.failed.push((*n, "does not answer identify".into())),
            (_, Some(Identity::Uid1 { hardware_id, .. }))
                if *hardware_id != ctx.header.hardware_id =>
            {
                out.failed.push((
                    *n,
                    format!(
                        "not updated: the image is for hardware {:#06x}, the node is \
                         {hardware_id:#06x}",
                        ctx.header.hardware_id
                    ),
                ))
            }
            (
                Some(Identity::Version {
                    firmware,
                    program: Program::Application,
                    ..
                }),
                _,
            ) if *firmware == ctx.header.version && !ctx.opts.force => out.up_to_date.push(*n),
            _ => targets.push(*n),
        }
    }
    Ok(targets)
}

/// Step 2: reboots `targets` into their bootloader; returns the ones that agreed.
fn enter_bootloader<T: Transport>(
    e: &mut SegmentEngine<T>,
    targets: &[NodeId],
    out: &mut SegmentUpdate,
) -> Vec<NodeId> {
    let reqs: Vec<(NodeId, Request)> = targets
        .iter()
        .map(|n| (*n, Request::RebootToBootloader))
        .collect();
    let mut in_boot = Vec::new();
    for (n, r) in targets.iter().zip(e.request_many(&reqs)) {
        match r {
            Ok(a) if a.code.is_ok() => in_boot.push(*n),
            Ok(a) => out
                .failed
                .push((*n, format!("reboot_to_bootloader refused: {}", a.code))),
            Err(err) => out.failed.push((*n, err.to_string())),
        }
    }
    // ASSUMPTION: 20 ms for the reset and the bootloader's start (clocks, boot-status scan).
    let _ = e.wait(Duration::from_millis(20));
    in_boot
}

/// Lists every node of `nodes` that has no entry in `out` yet as failed with `why`.
fn fail_rest(nodes: &[NodeId], why: &str, out: &mut SegmentUpdate) {
    for n in nodes {
        let listed = out.verified.contains(n) || out.failed.iter().any(|f| f.0 == *n);
        if !listed {
            out.failed.push((*n, why.to_owned()));
        }
    }
}

/// Steps 3-5 on nodes in their bootloader: transfer, verification, boot of the new image.
/// Returns false if interrupted.
fn install<T: Transport>(
    e: &mut SegmentEngine<T>,
    ctx: &Ctx<'_>,
    in_boot: &[NodeId],
    out: &mut SegmentUpdate,
) -> bool {
    let step = transfer::transfer(e, ctx, in_boot, out).and_then(|t| match t {
        Transfer::Verified(good) => finish::boot_new(e, ctx, good, out).map(|()| true),
        Transfer::Interrupted => Ok(false),
    });
    match step {
        Ok(done) => done,
        Err(err) => {
            fail_rest(in_boot, &format!("update stopped: {err}"), out);
            true
        }
    }
}

fn update_segment<T: Transport>(
    e: &mut SegmentEngine<T>,
    nodes: &[NodeId],
    ctx: &Ctx<'_>,
) -> SegmentUpdate {
    let start = e.now();
    let mut out = SegmentUpdate {
        segment: e.segment,
        nodes: nodes.len(),
        ..Default::default()
    };
    ctx.progress.stage(e.segment, "identify");
    let targets = match select(e, nodes, ctx, &mut out) {
        Ok(t) => t,
        Err(err) => {
            // Nothing was sent that changes a node: every one still runs what it ran.
            fail_rest(nodes, &format!("not updated: {err}"), &mut out);
            Vec::new()
        }
    };
    if !targets.is_empty() {
        ctx.progress.stage(e.segment, "bootloader");
        let in_boot = enter_bootloader(e, &targets, &mut out);
        if install(e, ctx, &in_boot, &mut out) {
            // Every node asked to leave its application, including those whose answer was
            // lost, is brought back to one or listed (with `--no-boot`, the verified nodes
            // stay in their bootloader as asked; only the others are brought back).
            finish::recover(e, ctx, &targets, &mut out);
        } else {
            out.interrupted = true;
            let why = format!(
                "interrupted: waits in its bootloader holding session {}; run the same update \
                 again to resume",
                ctx.session
            );
            fail_rest(&in_boot, &why, &mut out);
            out.stranded
                .extend(in_boot.iter().filter(|n| !out.verified.contains(n)));
        }
    }
    out.elapsed_s = e.now().since(start).as_secs_f64();
    ctx.progress.stage(e.segment, "done");
    out
}

impl FocalPlane {
    /// Updates every robot of the layout with `image` (the bytes of a `.tsfw` file).
    pub fn update_firmware(
        &mut self,
        image: &[u8],
        opts: &UpdateOptions,
        progress: &dyn UpdateProgress,
    ) -> Result<UpdateReport, UpdateError> {
        // Everything a bootloader would refuse is refused before any node leaves its
        // application.
        let header = check_image(image)?;
        let chunks = image.len().div_ceil(8);
        let crc = tessera_protocol::crc::crc32(image);
        let session = (crc % 32) as u8;
        let raw_limit_s = (0..chunks)
            .filter_map(|i| chunk_frame(session, i, image))
            .map(|f| frame_duration_ns(&f, BITRATE))
            .sum::<u64>() as f64
            * 1e-9;
        let ctx = Ctx {
            image,
            header,
            crc,
            session,
            chunks,
            opts,
            progress,
        };
        let nodes: Vec<Vec<NodeId>> = (0..self.fleet.len())
            .map(|s| self.segment_nodes(s).iter().map(|x| x.1).collect())
            .collect();
        let results = self.fleet.each(|e| {
            let mine = nodes
                .get(usize::from(e.segment))
                .cloned()
                .unwrap_or_default();
            update_segment(e, &mine, &ctx)
        });
        let report = UpdateReport {
            image_len: image.len(),
            chunks,
            version: Some(header.version),
            session,
            raw_limit_s,
            segments: results,
        };
        if report.segments.iter().any(|s| s.interrupted) {
            let chunks_sent = report.segments.iter().map(|s| s.chunks_sent).sum();
            return Err(UpdateError::Interrupted {
                chunks_sent,
                report: Box::new(report),
            });
        }
        Ok(report)
    }
}
