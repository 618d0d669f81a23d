//! The transfer of one segment: open the session, stream the chunks, find what each node
//! lacks, repair, and let every node verify the image.

use std::collections::BTreeSet;
use std::time::Duration;

use tessera_protocol::timing::{BITRATE, frame_duration_ns};
use tessera_protocol::{
    Address, CommandCode, Frame, IdentifyPage, Identity, Message, NodeId, Program, Reply,
    ReplyCode, Request, UpdateProgress, UpdateState,
};

use super::{Ctx, SegmentUpdate};
use crate::engine::{CommandError, GroupResult, SegmentEngine, Target};
use crate::transport::Transport;

/// Chunk `i` of `image` as the bulk frame of `session` (the last chunk padded with `0xFF`,
/// the erased-flash value).
pub(super) fn chunk_frame(session: u8, i: usize, image: &[u8]) -> Option<Frame> {
    let mut d = [0xFFu8; 8];
    let src = image.get(i * 8..(i * 8 + 8).min(image.len()))?;
    d[..src.len()].copy_from_slice(src);
    Message::update_data(session, u16::try_from(i).ok()?, d)
        .ok()
        .map(|m| m.to_frame())
}

/// How a transfer ended.
pub(super) enum Transfer {
    /// These nodes verified the image (the others are in `SegmentUpdate::failed`).
    Verified(Vec<NodeId>),
    /// The abort flag was raised.
    Interrupted,
}

/// Streams the chunks of `list`, paced to the bus; returns false if aborted.
fn stream<T: Transport>(
    e: &mut SegmentEngine<T>,
    ctx: &Ctx<'_>,
    list: &[usize],
    sent: &mut u64,
) -> Result<bool, CommandError> {
    let total = list.len() as u64;
    let mut done = 0u64;
    let start = e.now();
    let mut queued_ns = 0u64;
    for batch in list.chunks(ctx.opts.batch.max(1)) {
        if ctx.aborted() {
            return Ok(false);
        }
        let before = queued_ns;
        for &i in batch {
            let Some(f) = chunk_frame(ctx.session, i, ctx.image) else {
                continue;
            };
            queued_ns += frame_duration_ns(&f, BITRATE);
            e.send_data(&f).map_err(|source| CommandError::Transport {
                target: Target {
                    segment: e.segment,
                    address: Address::Segment,
                },
                command: CommandCode::UpdateData,
                source,
            })?;
            *sent += 1;
        }
        done += batch.len() as u64;
        // Pace on the schedule of a bus that carried every chunk back to back: wait until the
        // batches before this one would be on the wire, so about one batch stays queued (the
        // bus never idles, no adapter queue overflows, a query sent later is not stuck behind
        // a long backlog).
        let _ = e.wait_until(start + Duration::from_nanos(before));
        ctx.progress.chunks(e.segment, done, total);
    }
    let _ = e.wait_until(start + Duration::from_nanos(queued_ns));
    Ok(true)
}

/// What a round of queries found.
#[derive(Default)]
struct Missing {
    /// Union of the chunks the asked nodes lack.
    chunks: BTreeSet<usize>,
    /// Nodes that failed, with the reason.
    failed: Vec<(NodeId, String)>,
    /// Nodes without the session (rebooted mid-transfer, or never began): to be begun again.
    restart: Vec<NodeId>,
    /// Nodes that did not answer the query.
    silent: Vec<NodeId>,
}

/// Asks every node of `pending` what it lacks: one group query when `all`, else one query
/// per node (a few stragglers need not cost a whole segment's answers).
fn missing<T: Transport>(
    e: &mut SegmentEngine<T>,
    ctx: &Ctx<'_>,
    pending: &[NodeId],
    all: bool,
) -> Result<Missing, CommandError> {
    let q = Request::UpdateQueryMissing { from_chunk: 0 };
    let g = if all {
        e.broadcast(Address::Segment, q, pending)?
    } else {
        let reqs: Vec<(NodeId, Request)> = pending.iter().map(|n| (*n, q)).collect();
        let mut g = GroupResult::default();
        for (n, r) in pending.iter().zip(e.request_many(&reqs)) {
            match r {
                Ok(a) => {
                    g.answers.insert(*n, a);
                }
                Err(_) => g.missing.push(*n),
            }
        }
        g
    };
    let mut m = Missing {
        silent: g.missing,
        ..Missing::default()
    };
    for (n, a) in &g.answers {
        let Reply::UpdateProgress(p) = a.reply else {
            m.failed
                .push((*n, format!("unexpected answer {:?} ({})", a.reply, a.code)));
            continue;
        };
        match (p.state, a.code) {
            (UpdateState::Refused, code) => m
                .failed
                .push((*n, format!("image refused by the node: {code}"))),
            (UpdateState::Idle, _) => m.restart.push(*n),
            _ if p.session != ctx.session => m.restart.push(*n),
            _ if p.missing == 0 => {}
            _ if usize::from(p.missing) >= ctx.chunks => m.chunks.extend(0..ctx.chunks),
            _ => runs(e, ctx, *n, p, &mut m.chunks),
        }
    }
    Ok(m)
}

/// Follows node `n`'s missing runs from the first one `p` reports, adding them to `union`.
/// At most 256 queries per node; a node that lacks more runs is asked again next round.
fn runs<T: Transport>(
    e: &mut SegmentEngine<T>,
    ctx: &Ctx<'_>,
    n: NodeId,
    p: UpdateProgress,
    union: &mut BTreeSet<usize>,
) {
    let (mut next, mut run) = (p.next_missing, p.run_len);
    for _ in 0..256 {
        if next == 0xFFFF || usize::from(next) >= ctx.chunks {
            return;
        }
        let s = usize::from(next);
        let end = (s + usize::from(run.max(1))).min(ctx.chunks);
        union.extend(s..end);
        let Ok(from_chunk) = u16::try_from(end) else {
            return;
        };
        if end >= ctx.chunks {
            return;
        }
        match e.request_ok(n, Request::UpdateQueryMissing { from_chunk }) {
            Ok(Reply::UpdateProgress(p2)) => (next, run) = (p2.next_missing, p2.run_len),
            _ => return,
        }
    }
}

/// Looks at the nodes that did not answer a query. One found in its application (it reset
/// before its session was recorded, and its boot window expired; the application cannot
/// answer bootloader commands) is taken back to its bootloader and begun again; one that does
/// not answer at all has failed.
fn rejoin<T: Transport>(e: &mut SegmentEngine<T>, m: &mut Missing) -> Result<(), CommandError> {
    if m.silent.is_empty() {
        return Ok(());
    }
    let seen = super::identify(e, IdentifyPage::Version, &m.silent)?;
    let mut back = Vec::new();
    for n in std::mem::take(&mut m.silent) {
        match seen.get(&n) {
            Some(Identity::Version {
                program: Program::Application,
                ..
            }) => back.push((n, Request::RebootToBootloader)),
            Some(_) => m.restart.push(n),
            None => m
                .failed
                .push((n, "no answer to update_query_missing".to_owned())),
        }
    }
    for ((n, _), r) in back.iter().zip(e.request_many(&back)) {
        match r {
            Ok(a) if a.code.is_ok() => m.restart.push(*n),
            Ok(a) => m.failed.push((
                *n,
                format!(
                    "restarted in its application, reboot_to_bootloader refused: {}",
                    a.code
                ),
            )),
            Err(err) => m
                .failed
                .push((*n, format!("restarted in its application, then {err}"))),
        }
    }
    if !back.is_empty() {
        // ASSUMPTION: 20 ms for the reset and the bootloader's start, as in `enter_bootloader`.
        let _ = e.wait(Duration::from_millis(20));
    }
    Ok(())
}

/// Opens the session on `nodes` (the header first, then the wait for the erase); returns the
/// nodes that accepted it.
fn begin<T: Transport>(
    e: &mut SegmentEngine<T>,
    ctx: &Ctx<'_>,
    nodes: &[NodeId],
    out: &mut SegmentUpdate,
) -> Result<Vec<NodeId>, CommandError> {
    let req = Request::UpdateBegin {
        session: ctx.session,
        image_len: ctx.image.len() as u32,
        image_crc32: ctx.crc,
    };
    let g = e.broadcast(Address::Segment, req, nodes)?;
    let mut ok = Vec::new();
    for n in nodes {
        match g.answers.get(n) {
            Some(a) if a.code.is_ok() => ok.push(*n),
            Some(a) => out
                .failed
                .push((*n, format!("update_begin refused: {}", a.code))),
            None => out.failed.push((*n, "no answer to update_begin".into())),
        }
    }
    // The header first, twice: each node checks it, then erases the pages the image needs. A
    // node that misses a header chunk cannot erase, so it drops the whole stream; repeating 8
    // frames (~1.1 ms) saves a re-stream for each such node.
    let header_chunks = tessera_protocol::image::IMAGE_HEADER_LEN / 8;
    let header: Vec<usize> = (0..header_chunks).chain(0..header_chunks).collect();
    let mut sent = 0;
    stream(e, ctx, &header, &mut sent)?;
    out.chunks_sent += sent;
    // Wait the erase at the datasheet maximum (DS12589: 24.5 ms a page), then until no node
    // answers `busy`.
    let pages = ctx.image.len().div_ceil(2048) as u64;
    let _ = e.wait(Duration::from_micros(24_500 * pages));
    let deadline = e.now() + Duration::from_secs_f64(ctx.opts.erase_timeout_s);
    loop {
        let g = e.broadcast(
            Address::Segment,
            Request::UpdateQueryMissing { from_chunk: 0 },
            &ok,
        )?;
        let busy = g
            .answers
            .values()
            .filter(|a| a.code == ReplyCode::Busy)
            .count();
        if busy == 0 || e.now() >= deadline {
            break;
        }
        let _ = e.wait(Duration::from_millis(50));
    }
    Ok(ok)
}

/// `update_end` to the group is the completion check: a complete node verifies and answers;
/// the ones that lack chunks are returned, the ones that failed are listed in `out`.
fn verify<T: Transport>(
    e: &mut SegmentEngine<T>,
    ctx: &Ctx<'_>,
    pending: &[NodeId],
    good: &mut Vec<NodeId>,
    out: &mut SegmentUpdate,
) -> Result<Vec<NodeId>, CommandError> {
    let crc = ctx.crc;
    let g = e.broadcast(Address::Segment, Request::UpdateEnd, pending)?;
    let mut lacking = Vec::new();
    for n in pending {
        let Some(a) = g.answers.get(n) else {
            lacking.push(*n);
            continue;
        };
        match (a.code, a.reply) {
            (ReplyCode::Ok, Reply::UpdateVerify { crc32, .. }) if crc32 == crc => good.push(*n),
            (ReplyCode::Incomplete | ReplyCode::Busy | ReplyCode::WrongState, _) => {
                lacking.push(*n)
            }
            (code, Reply::UpdateVerify { crc32, missing }) => out.failed.push((
                *n,
                format!(
                    "verification failed: {code} (node CRC {crc32:#010x}, image {crc:#010x}, \
                     {missing} chunks missing)"
                ),
            )),
            (code, r) => out
                .failed
                .push((*n, format!("verification failed: {code} {r:?}"))),
        }
    }
    Ok(lacking)
}

/// Moves the failed nodes of `m` to `out` and drops them from `pending`.
fn take_failed(m: &mut Missing, pending: &mut Vec<NodeId>, out: &mut SegmentUpdate) {
    pending.retain(|n| !m.failed.iter().any(|f| f.0 == *n));
    out.failed.append(&mut m.failed);
}

/// Asks `pending` what they lack (the group when `all`), takes the failed ones out, opens the
/// session again on the ones that lost it; returns the chunks to send.
fn reassess<T: Transport>(
    e: &mut SegmentEngine<T>,
    ctx: &Ctx<'_>,
    pending: &mut Vec<NodeId>,
    all: bool,
    out: &mut SegmentUpdate,
) -> Result<BTreeSet<usize>, CommandError> {
    let mut m = missing(e, ctx, pending, all)?;
    rejoin(e, &mut m)?;
    take_failed(&mut m, pending, out);
    let mut need = m.chunks;
    if !m.restart.is_empty() {
        // Nodes that lost the session (rebooted mid-transfer): open it again. A node that
        // holds it answers a repeated `update_begin` of the same session `Ok` and keeps its
        // chunks.
        let again = begin(e, ctx, &m.restart, out)?;
        pending.retain(|n| !m.restart.contains(n) || again.contains(n));
        if !again.is_empty() {
            need.extend(0..ctx.chunks);
        }
    }
    Ok(need)
}

/// The whole transfer to `nodes` (all in their bootloader).
pub(super) fn transfer<T: Transport>(
    e: &mut SegmentEngine<T>,
    ctx: &Ctx<'_>,
    nodes: &[NodeId],
    out: &mut SegmentUpdate,
) -> Result<Transfer, CommandError> {
    ctx.progress.stage(e.segment, "erase");
    let mut pending = begin(e, ctx, nodes, out)?;
    let stream_start = e.now();
    ctx.progress.stage(e.segment, "stream");
    // What the nodes already hold (all of it is missing for a fresh session; a resumed one
    // holds what it got before the interruption).
    let mut need = reassess(e, ctx, &mut pending, true, out)?;
    let mut good = Vec::new();
    for round in 0..=ctx.opts.max_rounds {
        out.rounds = round;
        if !need.is_empty() {
            let list: Vec<usize> = need.iter().copied().collect();
            if !stream(e, ctx, &list, &mut out.chunks_sent)? {
                out.stream_s = e.now().since(stream_start).as_secs_f64();
                return Ok(Transfer::Interrupted);
            }
        }
        ctx.progress.stage(e.segment, "verify");
        pending = verify(e, ctx, &pending, &mut good, out)?;
        if pending.is_empty() || round == ctx.opts.max_rounds {
            break;
        }
        ctx.progress.stage(e.segment, "repair");
        need = reassess(e, ctx, &mut pending, false, out)?;
    }
    for n in pending {
        out.failed.push((
            n,
            format!(
                "still incomplete after {} repair rounds",
                ctx.opts.max_rounds
            ),
        ));
    }
    out.stream_s = e.now().since(stream_start).as_secs_f64();
    Ok(Transfer::Verified(good))
}
