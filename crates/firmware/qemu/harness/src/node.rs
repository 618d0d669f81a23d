//! The protocol side of the harness: requests to the emulated node, the host's broadcast
//! update driver (`tessera_firmware::boot::BroadcastUpdate`, the one the segment simulator and
//! `tessera bench update-model` run) over the mock CAN, and what a boot looked like.

use std::time::{Duration, Instant};

use tessera_firmware::boot::{
    BroadcastUpdate, DriverConfig, DriverStep, NodeOutcome, UpdateReport,
};
use tessera_protocol::{
    Address, FirmwareVersion, Id, Message, NodeId, Reply, ReplyCode, Request, Seq, decode,
};

use crate::Failure;
use crate::machine::{Event, Machine};

/// Reply wait of a single request (the node answers within microseconds of virtual time;
/// the margin is for a loaded 2-core host).
const REPLY_TIMEOUT: Duration = Duration::from_secs(3);

/// Sends `req` to `node` and returns its reply.
pub fn request(
    m: &mut Machine,
    node: NodeId,
    seq: u8,
    req: Request,
) -> Result<(ReplyCode, Reply), Failure> {
    let seq = Seq::new(seq % 64).map_err(|e| Failure::new(format!("seq: {e:?}")))?;
    let msg = Message::request(Address::Node(node), seq, req)
        .map_err(|e| Failure::new(format!("encoding {req:?}: {e:?}")))?;
    m.send_frame(&msg.to_frame())?;
    let deadline = Instant::now() + REPLY_TIMEOUT;
    loop {
        match m.next_event(deadline) {
            Some(Event::Frame(f)) => {
                if let Ok(Message::Reply { header, reply }) = decode(&f)
                    && header.seq == seq
                    && header.command == req.command()
                {
                    return Ok((header.reply, reply));
                }
            }
            Some(Event::Line(_)) => {}
            Some(Event::Closed) => return Err(m.failure(format!("link closed awaiting {req:?}"))),
            None => return Err(m.failure(format!("no reply to {req:?}"))),
        }
    }
}

/// How an update run ended.
#[derive(Debug, Clone)]
pub enum UpdateEnd {
    /// The driver finished: the node's outcome and the counters.
    Finished(NodeOutcome, UpdateReport),
    /// The armed power cut was reached (the guest said `CUT ...`).
    Cut,
}

/// Runs a whole broadcast update (to `Address::Segment`) of `image` with `node` expected to
/// answer, on host time.
pub fn broadcast_update(
    m: &mut Machine,
    node: NodeId,
    image: &[u8],
    session: u8,
    retries: u8,
) -> Result<UpdateEnd, Failure> {
    let mut cfg = DriverConfig::new(session, Address::Segment, image.len() as u32);
    cfg.retries = retries;
    // The driver's waits run on host time, and QEMU on a loaded 2-core host runs the node
    // slower than real time: a reset and the bootloader's image check (~1.6 M instructions)
    // take tens of milliseconds of wall time. The defaults assume a real MCU.
    cfg.reply_timeout_us = 500_000;
    cfg.reboot_wait_us = 200_000;
    let mut d = BroadcastUpdate::<1>::new(cfg, image, &[node])
        .map_err(|e| Failure::new(format!("driver: {e}")))?;
    let start = Instant::now();
    let now = |_: ()| start.elapsed().as_micros() as u32;
    // A stuck run ends here: the longest legitimate run (retries x streams) is far shorter.
    let give_up = start + Duration::from_secs(60);
    loop {
        if Instant::now() > give_up {
            return Err(m.failure("update driver did not finish within 60 s".into()));
        }
        let step = d.poll(now(()));
        let until = match step {
            DriverStep::Send(f) => {
                m.send_frame(&f)?;
                // Take what has arrived meanwhile without waiting.
                Instant::now()
            }
            DriverStep::Wait { until_us } => {
                let ahead = until_us.wrapping_sub(now(()));
                let ahead = if ahead > u32::MAX / 2 { 0 } else { ahead };
                Instant::now() + Duration::from_micros(u64::from(ahead))
            }
            DriverStep::Done => {
                let outcome = d
                    .outcomes()
                    .next()
                    .map_or(NodeOutcome::NoAnswer, |(_, o)| o);
                return Ok(UpdateEnd::Finished(outcome, d.report()));
            }
        };
        // Deliver every event that is there (and, for a wait, the first that comes).
        let mut first = true;
        loop {
            let deadline = if first { until } else { Instant::now() };
            first = false;
            match m.next_event(deadline) {
                Some(Event::Frame(f)) => {
                    if matches!(Id::from_raw(f.id()), Ok(Id::Routed(_))) {
                        d.on_frame(&f, now(()));
                    }
                }
                Some(Event::Line(l)) if l.starts_with("CUT") => return Ok(UpdateEnd::Cut),
                Some(Event::Line(_)) => {}
                Some(Event::Closed) => return Err(m.failure("link closed during update".into())),
                None => break,
            }
        }
    }
}

/// What the application said when it started.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AppStart {
    /// The version compiled into the running code.
    pub version: FirmwareVersion,
    /// The `app: version ...` line (the hand-over registers).
    pub line: String,
}

/// Waits for the application's start and its jump check; fails on a failed check.
pub fn expect_app(m: &mut Machine, timeout: Duration) -> Result<AppStart, Failure> {
    let line = m.wait_line("app: version ", timeout)?;
    app_started(m, line)
}

/// The start announced by `line` (`app: version ...`), after its jump check passed.
pub fn app_started(m: &mut Machine, line: String) -> Result<AppStart, Failure> {
    let version = line
        .strip_prefix("app: version ")
        .and_then(|s| s.split(' ').next())
        .and_then(parse_version)
        .ok_or_else(|| m.failure(format!("unreadable version in '{line}'")))?;
    let check = m.wait_line("jump check:", Duration::from_secs(2))?;
    if check != "jump check: pass" {
        return Err(m.failure(format!("hand-over check failed: {check}")));
    }
    Ok(AppStart { version, line })
}

/// `major.minor.patch`.
pub fn parse_version(s: &str) -> Option<FirmwareVersion> {
    let mut it = s.trim_end_matches(';').split('.');
    let major = it.next()?.parse().ok()?;
    let minor = it.next()?.parse().ok()?;
    let patch = it.next()?.parse().ok()?;
    match it.next() {
        None => Some(FirmwareVersion::new(major, minor, patch)),
        Some(_) => None,
    }
}

/// The value after `key ` in a line of `key value` pairs (hex with `0x`, else decimal).
pub fn field(line: &str, key: &str) -> Option<u32> {
    let mut words = line.split_whitespace();
    while let Some(w) = words.next() {
        if w == key {
            let v = words.next()?.trim_end_matches(';');
            return match v.strip_prefix("0x") {
                Some(hex) => u32::from_str_radix(hex, 16).ok(),
                None => v.parse().ok(),
            };
        }
    }
    None
}

/// The version the running program reports over CAN (`identify`, version page) and whether it
/// is the bootloader.
pub fn identify(
    m: &mut Machine,
    node: NodeId,
    seq: u8,
) -> Result<(FirmwareVersion, bool), Failure> {
    use tessera_protocol::{IdentifyPage, Identity, Program};
    let (code, reply) = request(
        m,
        node,
        seq,
        Request::Identify {
            page: IdentifyPage::Version,
        },
    )?;
    match (code, reply) {
        (
            ReplyCode::Ok,
            Reply::Identity(Identity::Version {
                firmware, program, ..
            }),
        ) => Ok((firmware, program == Program::Bootloader)),
        other => Err(m.failure(format!("identify answered {other:?}"))),
    }
}
