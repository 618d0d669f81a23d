//! After the transfer: start the verified nodes on the new image and confirm that they run
//! it; bring every other node that was taken out of its application back to a bootable one,
//! or say why it stays in its bootloader.

use std::collections::BTreeMap;
use std::time::Duration;

use tessera_protocol::{IdentifyPage, Identity, NodeId, Program, ReplyCode, Request};

use super::{Ctx, SegmentUpdate, identify};
use crate::engine::{CommandError, SegmentEngine};
use crate::transport::Transport;

/// Longest wait for the nodes to come back running an application after `BootApplication`:
/// the bootloader copies the staged image into the application slot (23 page erases of up to
/// 24.5 ms and ~5,800 double-word writes of ~82 us for a full slot, STM32G4 datasheet DS12589,
/// ~1.05 s; the twin's flash model times them so), checks its CRC-32 and starts it; a node
/// sent back to its previous application first erases the staging pages (23 x 24.5 ms).
/// 3 s.
const BOOT_WAIT: Duration = Duration::from_secs(3);

/// Pause between two identify rounds while nodes start.
const POLL: Duration = Duration::from_millis(50);

/// Reply timeout for `boot_application`: a node that is installing answers between two
/// install steps, and one step (a page erase and 256 double-word programs, 24.5 ms + 256 x
/// 91 us = 48 ms at the DS12589 maxima) stalls its CPU; 60 ms.
const BOOT_REPLY_TIMEOUT: Duration = Duration::from_millis(60);

fn running(i: Option<&Identity>) -> bool {
    matches!(
        i,
        Some(Identity::Version {
            program: Program::Application,
            ..
        })
    )
}

/// Asks `nodes` who they are until every one answers from its application or [`BOOT_WAIT`]
/// has passed (a node still answering from its bootloader is still copying).
fn wait_running<T: Transport>(
    e: &mut SegmentEngine<T>,
    nodes: &[NodeId],
) -> Result<BTreeMap<NodeId, Identity>, CommandError> {
    let deadline = e.now() + BOOT_WAIT;
    let mut seen = BTreeMap::new();
    loop {
        let _ = e.wait(POLL);
        let waiting: Vec<NodeId> = nodes
            .iter()
            .filter(|n| !running(seen.get(*n)))
            .copied()
            .collect();
        if waiting.is_empty() || e.now() >= deadline {
            return Ok(seen);
        }
        seen.extend(identify(e, IdentifyPage::Version, &waiting)?);
    }
}

/// Sends `boot_application` to each of `nodes`; returns the ones that refused it, with the
/// reason. A node that answers `UnknownCommand` already runs its application (a repeat of a
/// request whose reply was lost, after the node started).
fn boot_each<T: Transport>(e: &mut SegmentEngine<T>, nodes: &[NodeId]) -> Vec<(NodeId, String)> {
    let reqs: Vec<(NodeId, Request)> = nodes
        .iter()
        .map(|n| (*n, Request::BootApplication))
        .collect();
    let timeout = e.config.reply_timeout;
    e.config.reply_timeout = timeout.max(BOOT_REPLY_TIMEOUT);
    let answers = e.request_many(&reqs);
    e.config.reply_timeout = timeout;
    let mut refused = Vec::new();
    for (n, r) in nodes.iter().zip(answers) {
        match r {
            Ok(a) if a.code.is_ok() || a.code == ReplyCode::UnknownCommand => {}
            Ok(a) if a.code == ReplyCode::WrongState => {
                refused.push((*n, "no bootable application in its slot".to_owned()))
            }
            Ok(a) => refused.push((*n, format!("boot_application refused: {}", a.code))),
            Err(err) => refused.push((*n, err.to_string())),
        }
    }
    refused
}

/// Starts the verified nodes `good` on the new image and checks that each runs it.
pub(super) fn boot_new<T: Transport>(
    e: &mut SegmentEngine<T>,
    ctx: &Ctx<'_>,
    good: Vec<NodeId>,
    out: &mut SegmentUpdate,
) -> Result<(), CommandError> {
    if !ctx.opts.boot || good.is_empty() {
        out.verified = good;
        return Ok(());
    }
    ctx.progress.stage(e.segment, "boot");
    let refused = boot_each(e, &good);
    let seen = wait_running(e, &good)?;
    // What each node runs now decides; a refusal or a lost answer only explains a node that
    // does not run the new image.
    for n in good {
        let why = refused.iter().find(|r| r.0 == n).map(|r| r.1.as_str());
        match (seen.get(&n), why) {
            (
                Some(Identity::Version {
                    firmware,
                    program: Program::Application,
                    ..
                }),
                _,
            ) if *firmware == ctx.header.version => out.verified.push(n),
            (_, Some(why)) => out.failed.push((n, format!("verified, but {why}"))),
            (
                Some(Identity::Version {
                    firmware, program, ..
                }),
                None,
            ) => out.failed.push((
                n,
                format!("verified, but runs {program:?} {firmware} after boot_application"),
            )),
            (_, None) => out.failed.push((
                n,
                "verified, but did not answer after boot_application".to_owned(),
            )),
        }
    }
    Ok(())
}

/// Brings the nodes of `taken` (asked to leave their application) that do not run the new
/// image back to the application in their slot: `boot_application` cancels a bootloader's
/// session and starts the previous image. Every such node is listed in `out.failed` with what
/// went wrong and where it ended; the ones that stay in their bootloader are also in
/// `out.stranded`.
pub(super) fn recover<T: Transport>(
    e: &mut SegmentEngine<T>,
    ctx: &Ctx<'_>,
    taken: &[NodeId],
    out: &mut SegmentUpdate,
) {
    let lost: Vec<NodeId> = taken
        .iter()
        .filter(|n| !out.verified.contains(n))
        .copied()
        .collect();
    if lost.is_empty() {
        return;
    }
    ctx.progress.stage(e.segment, "recover");
    let refused = boot_each(e, &lost);
    let seen = wait_running(e, &lost).unwrap_or_default();
    for n in lost {
        let ended = match (seen.get(&n), refused.iter().find(|r| r.0 == n)) {
            (
                Some(Identity::Version {
                    firmware,
                    program: Program::Application,
                    ..
                }),
                _,
            ) if *firmware == ctx.header.version && ctx.opts.boot => {
                // It started the new image after all (late, or the repeat of a lost request).
                out.failed.retain(|f| f.0 != n);
                out.verified.push(n);
                continue;
            }
            (
                Some(Identity::Version {
                    firmware,
                    program: Program::Application,
                    ..
                }),
                _,
            ) => format!("back on its application {firmware}"),
            (_, Some((_, why))) => {
                out.stranded.push(n);
                format!("left in its bootloader: {why}")
            }
            (Some(_), None) => {
                out.stranded.push(n);
                "left in its bootloader: did not start its application".to_owned()
            }
            (None, None) => {
                out.stranded.push(n);
                "state unknown: no answer after boot_application".to_owned()
            }
        };
        match out.failed.iter_mut().find(|f| f.0 == n) {
            Some(f) => {
                f.1.push_str("; ");
                f.1.push_str(&ended);
            }
            None => out.failed.push((n, ended)),
        }
    }
}
