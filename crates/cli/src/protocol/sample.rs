//! `tessera protocol sample`: a short recorded session of a twin module that carries every
//! kind of traffic a Tessera bus has (requests to a node, a board and the segment, replies,
//! refusals with their status, typed replies with a non-Ok code, bootloader traffic and
//! firmware chunks), as a `candump -L` log to try the standard tools on.
//!
//! The frames are real: the twin's MCUs run the firmware, and each request is one a host may
//! send. Unsolicited collision and fault reports need a robot driven into a neighbour or a
//! failing axis, which a short session does not provoke.

use std::collections::HashMap;
use std::io::Write;
use std::time::Duration;

use anyhow::{Context, Result};
use tessera_geometry::Layout;
use tessera_host::Transport;
use tessera_host::transport::candump::Recorder;
use tessera_host::transport::twin::TwinTransport;
use tessera_host::twin::{TwinConfig, TwinFocalPlane};
use tessera_protocol::trajectory::TrajectoryBegin;
use tessera_protocol::{
    Accel, Address, Axes, AxisDrive, AxisSel, ConfigKey, IdentifyPage, JointAngle, LowPowerMode,
    Message, NodeId, Request, Seq, Speed, Trigger,
};

/// A recording session on segment 0 of a twin module.
struct Session<W: Write + Send> {
    bus: Recorder<TwinTransport, W>,
    /// The last sequence number used for each address (a host numbers requests per address).
    seqs: HashMap<Address, Seq>,
    frames: usize,
}

impl<W: Write + Send> Session<W> {
    /// Sends one request and lets the bus run for `wait_ms` of virtual time.
    fn ask(&mut self, address: Address, request: Request, wait_ms: u64) -> Result<()> {
        let seq = self.seqs.entry(address).or_default();
        *seq = seq.next();
        let m = Message::request(address, *seq, request)
            .with_context(|| format!("building {request:?} for {address}"))?;
        self.send(&m)?;
        self.run(wait_ms)
    }

    fn send(&mut self, m: &Message) -> Result<()> {
        self.bus.send(&m.to_frame())?;
        self.frames += 1;
        Ok(())
    }

    fn run(&mut self, wait_ms: u64) -> Result<()> {
        let until = self.bus.now() + Duration::from_millis(wait_ms);
        while self.bus.recv_until(until)?.is_some() {
            self.frames += 1;
        }
        Ok(())
    }
}

fn node(m: u8, b: u8, p: u8) -> Result<Address> {
    Ok(Address::Node(NodeId::new(m, b, p)?))
}

/// Records the sample session into `out` (line times `epoch_us` + bus time, or on the wall
/// clock when `None`); returns the number of frames on the bus.
pub(crate) fn record(out: impl Write + Send, epoch_us: Option<u64>) -> Result<usize> {
    let layout = Layout::preset("module").map_err(|e| anyhow::anyhow!("{e}"))?;
    let twin = TwinFocalPlane::new(
        &layout,
        &TwinConfig {
            preassigned_ids: true,
            ..TwinConfig::default()
        },
    )?;
    let segment = twin
        .transports()
        .into_iter()
        .next()
        .context("the module twin has no segment")?;
    let name = segment.name().to_owned();
    let bus = match epoch_us {
        Some(us) => Recorder::with_epoch_us(segment, out, &name, us),
        None => Recorder::new(segment, out, &name),
    };
    let mut s = Session {
        bus,
        seqs: HashMap::new(),
        frames: 0,
    };
    // Let the boot windows end and every node reach its application.
    s.run(600)?;
    queries(&mut s)?;
    refusals(&mut s)?;
    trajectory(&mut s)?;
    bootloader(&mut s)?;
    let frames = s.frames;
    s.bus.finish()?;
    Ok(frames)
}

/// Status, identity, position, telemetry and configuration of one node, a board and the
/// segment, and settings that are acknowledged.
fn queries<W: Write + Send>(s: &mut Session<W>) -> Result<()> {
    let n0 = node(0, 0, 0)?;
    s.ask(n0, Request::Status, 5)?;
    s.ask(Address::Segment, Request::Status, 20)?;
    s.ask(Address::board(0, 1)?, Request::GetPosition, 10)?;
    for page in IdentifyPage::ALL {
        s.ask(n0, Request::Identify { page: *page }, 5)?;
    }
    s.ask(n0, Request::Telemetry, 5)?;
    let key = ConfigKey::DriveCurrentMa;
    s.ask(
        n0,
        Request::ConfigRead {
            key,
            axis: AxisSel::Alpha,
        },
        5,
    )?;
    s.ask(
        n0,
        Request::SetSpeedLimits {
            alpha_speed: Speed::from_deg_per_s(12.5),
            beta_speed: Speed::from_deg_per_s(20.0),
            alpha_accel: Accel::from_deg_per_s2(50.0),
            beta_accel: Accel::from_deg_per_s2(80.0),
        },
        5,
    )?;
    s.ask(
        n0,
        Request::DriveMode {
            alpha: AxisDrive::Hold,
            beta: AxisDrive::Brake,
        },
        5,
    )?;
    s.ask(n0, Request::ClearFault { axes: Axes::Both }, 5)?;
    s.ask(
        Address::Module(0),
        Request::LowPowerEnter {
            mode: LowPowerMode::Hold,
            tick_divider: 4,
        },
        20,
    )?;
    s.ask(Address::Module(0), Request::LowPowerLeave, 20)
}

/// Requests the firmware refuses: each reply carries the node's status.
fn refusals<W: Write + Send>(s: &mut Session<W>) -> Result<()> {
    let n1 = node(0, 0, 1)?;
    // No datum yet.
    s.ask(
        n1,
        Request::GoToAbsolute {
            alpha: Some(JointAngle::from_deg(90.0)),
            beta: Some(JointAngle::from_deg(-45.25)),
        },
        5,
    )?;
    // Nothing stored in the slot.
    s.ask(
        n1,
        Request::Arm {
            slot: 0,
            trigger: Trigger::SyncLine,
        },
        5,
    )?;
    // Far outside the key's range.
    s.ask(
        n1,
        Request::ConfigWrite {
            key: ConfigKey::DriveCurrentMa,
            axis: AxisSel::Beta,
            value: 1_000_000,
        },
        5,
    )
}

/// A trajectory upload with a frame missing: the receipt names what arrived, under a non-Ok
/// reply code.
fn trajectory<W: Write + Send>(s: &mut Session<W>) -> Result<()> {
    let n2 = node(0, 0, 2)?;
    let begin = TrajectoryBegin {
        slot: 1,
        n_alpha: 3,
        n_beta: 3,
        alpha_start: JointAngle::from_deg(0.0),
        beta_start: JointAngle::from_deg(0.0),
    };
    let frames = begin.data_frames();
    s.ask(n2, Request::TrajectoryBegin(begin), 5)?;
    for index in 0..frames {
        if index == 1 {
            continue;
        }
        let index = u8::try_from(index).context("trajectory frame index")?;
        let word = 0x0010_0400 | u32::from(index);
        s.ask(
            n2,
            Request::TrajectoryData {
                index,
                words: [word, word],
            },
            1,
        )?;
    }
    s.ask(n2, Request::TrajectoryEnd { crc32: 0xDEAD_BEEF }, 5)
}

/// One node taken to its bootloader: an update session with two chunks, its progress, a
/// verification that finds the image incomplete, and the node sent back to its application.
fn bootloader<W: Write + Send>(s: &mut Session<W>) -> Result<()> {
    let n3 = node(0, 0, 3)?;
    s.ask(n3, Request::RebootToBootloader, 300)?;
    s.ask(
        n3,
        Request::UpdateBegin {
            session: 5,
            image_len: 4096,
            image_crc32: 0x1234_5678,
        },
        400,
    )?;
    for chunk in [0u16, 1, 7] {
        let data = [chunk as u8, 0xA5, 0x5A, 0x00, 0xFF, 0x10, 0x20, 0x30];
        s.send(&Message::update_data(5, chunk, data)?)?;
        s.run(1)?;
    }
    s.ask(n3, Request::UpdateQueryMissing { from_chunk: 0 }, 10)?;
    s.ask(n3, Request::UpdateEnd, 10)?;
    s.ask(n3, Request::BootApplication, 300)?;
    s.ask(n3, Request::Status, 5)
}
