//! The signal layout of every Tessera message, for standard CAN tools: the DBC export
//! ([`write_dbc`], for cantools, SavvyCAN, CANalyzer, canmatrix) and the Wireshark dissector
//! ([`crate::wireshark`]) are both generated from [`MESSAGES`], so the two never disagree.
//!
//! A DBC file matches frames by exact identifier, but a Tessera identifier also carries the
//! address, the sequence number and the reply code. Two kinds of file are written:
//!
//! * **masked** (the default): one address (node `m0.b0.p0`), sequence 0, and a message for
//!   every reply code. Tools that can mask the identifier before the look-up decode every
//!   node's traffic: cantools with `load_file(path, frame_id_mask=0x1FE0000F)` ([`DBC_MASK`]:
//!   command, direction and reply code);
//! * **exact** ([`DbcOptions::addresses`] and [`DbcOptions::seqs`]): every listed address times
//!   every listed sequence number times every reply code, for tools that only match exact
//!   identifiers (cantools' plain decoder, SavvyCAN, CANalyzer). Such a file grows by about
//!   500 messages per address and sequence number.
//!
//! Firmware chunks (`update_data`) carry a 16-bit chunk index in the identifier; the file holds
//! chunks 0-15 of session 0 (all that the masked look-up needs); the dissector decodes every
//! chunk.
//!
//! [`MESSAGES`] is checked against the codecs by the crate's tests: every bit a codec writes is
//! covered by a signal, and signals never overlap.

mod write;

pub use write::{DEFAULT_ADDRESS, DbcOptions, write_dbc, write_dbc_with};

use core::fmt::{self, Write};

use crate::command::{CommandCode, Origin};
use crate::id::{Address, BulkId, Direction, Header, Seq};
use crate::msg::reply::Reply;
use crate::reply_code::ReplyCode;
use crate::status::Status;

/// Mask of the identifier bits (command and direction) that name a message.
pub const MESSAGE_ID_MASK: u32 = 0x1FE0_0000;
/// Mask of the identifier bits that a masked DBC look-up keeps: command, direction and reply
/// code (a refusal is its own message).
pub const DBC_MASK: u32 = MESSAGE_ID_MASK | crate::id::REPLY_MASK;

/// A value table attached to an enumerated signal.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Values {
    /// No table.
    None,
    /// [`crate::AxisDrive`].
    AxisDrive,
    /// [`crate::Axes`].
    Axes,
    /// [`crate::Trigger`].
    Trigger,
    /// [`crate::ConfigKey`].
    ConfigKey,
    /// [`crate::AxisSel`].
    AxisSel,
    /// [`crate::IdentifyPage`].
    IdentifyPage,
    /// [`crate::LowPowerMode`].
    LowPowerMode,
    /// [`crate::FaultKind`].
    FaultKind,
    /// [`crate::UpdateState`].
    UpdateState,
    /// [`crate::Program`].
    Program,
}

/// Multiplexing role of a signal.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mux {
    /// Always present.
    Plain,
    /// The multiplexer switch.
    Switch,
    /// Present when the switch equals this value.
    Case(u8),
}

/// One signal: little-endian (Intel) bit field.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Signal {
    /// Name.
    pub name: &'static str,
    /// LSB position.
    pub start: u8,
    /// Width in bits.
    pub len: u8,
    /// Two's complement.
    pub signed: bool,
    /// Physical value = raw x factor.
    pub factor: f64,
    /// Unit.
    pub unit: &'static str,
    /// Multiplexing.
    pub mux: Mux,
    /// Value table.
    pub values: Values,
}

const fn sig(name: &'static str, start: u8, len: u8) -> Signal {
    Signal {
        name,
        start,
        len,
        signed: false,
        factor: 1.0,
        unit: "",
        mux: Mux::Plain,
        values: Values::None,
    }
}

const fn signed(mut s: Signal) -> Signal {
    s.signed = true;
    s
}

const fn scaled(mut s: Signal, factor: f64, unit: &'static str) -> Signal {
    s.factor = factor;
    s.unit = unit;
    s
}

const fn vals(mut s: Signal, values: Values) -> Signal {
    s.values = values;
    s
}

const fn case(mut s: Signal, k: u8) -> Signal {
    s.mux = Mux::Case(k);
    s
}

const DEG: f64 = 0.0005;
const fn angle(name: &'static str, start: u8) -> Signal {
    scaled(signed(sig(name, start, 32)), DEG, "deg")
}

/// One DBC message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Message {
    /// Command.
    pub command: CommandCode,
    /// Direction.
    pub direction: Direction,
    /// Payload length.
    pub dlc: u8,
    /// Signals.
    pub signals: &'static [Signal],
}

const fn req(command: CommandCode, dlc: u8, signals: &'static [Signal]) -> Message {
    Message {
        command,
        direction: Direction::ToNode,
        dlc,
        signals,
    }
}

const fn rep(command: CommandCode, dlc: u8, signals: &'static [Signal]) -> Message {
    Message {
        command,
        direction: Direction::ToHost,
        dlc,
        signals,
    }
}

use CommandCode as C;

const TWO_ANGLES: &[Signal] = &[angle("alpha", 0), angle("beta", 32)];
const AXES: &[Signal] = &[vals(sig("axes", 0, 8), Values::Axes)];

// Compile-time loop over the 25 defined flags; an out-of-range index would fail the build.
#[allow(clippy::indexing_slicing)]
const STATUS_SIGNALS: [Signal; 30] = {
    let mut out = [sig("", 0, 1); 30];
    let mut i = 0;
    while i < 25 {
        let (flag, name) = Status::FLAGS[i];
        out[i] = sig(name, flag.0.trailing_zeros() as u8, 1);
        i += 1;
    }
    out[25] = sig("reserved_flags", 25, 7);
    out[26] = sig("selected_slot", 32, 8);
    out[27] = sig("stored_trajectories", 40, 8);
    out[28] = scaled(signed(sig("temperature", 48, 8)), 1.0, "degC");
    out[29] = vals(sig("last_fault", 56, 8), Values::FaultKind);
    out
};

/// Every message, requests and replies, in command order.
pub const MESSAGES: &[Message] = &[
    req(C::Stop, 0, &[]),
    rep(C::Stop, 0, &[]),
    rep(
        C::CollisionReport,
        7,
        &[
            vals(sig("axes", 0, 8), Values::Axes),
            scaled(sig("current", 8, 16), 1.0, "mA"),
            angle("angle", 24),
        ],
    ),
    rep(
        C::FaultReport,
        7,
        &[
            vals(sig("kind", 0, 8), Values::FaultKind),
            sig("status", 8, 32),
            sig("detail", 40, 16),
        ],
    ),
    req(
        C::DriveMode,
        2,
        &[
            vals(sig("alpha", 0, 8), Values::AxisDrive),
            vals(sig("beta", 8, 8), Values::AxisDrive),
        ],
    ),
    rep(C::DriveMode, 0, &[]),
    req(C::Start, 0, &[]),
    rep(C::Start, 0, &[]),
    req(
        C::Arm,
        2,
        &[
            sig("slot", 0, 8),
            vals(sig("trigger", 8, 8), Values::Trigger),
        ],
    ),
    rep(C::Arm, 0, &[]),
    req(C::GoToAbsolute, 8, TWO_ANGLES),
    rep(C::GoToAbsolute, 0, &[]),
    req(C::GoToRelative, 8, TWO_ANGLES),
    rep(C::GoToRelative, 0, &[]),
    req(C::Datum, 1, AXES),
    rep(C::Datum, 0, &[]),
    req(C::ClearFault, 1, AXES),
    rep(C::ClearFault, 0, &[]),
    req(C::Status, 0, &[]),
    rep(C::Status, 8, &STATUS_SIGNALS),
    req(C::GetPosition, 0, &[]),
    rep(C::GetPosition, 8, TWO_ANGLES),
    req(C::SetPosition, 8, TWO_ANGLES),
    rep(C::SetPosition, 0, &[]),
    req(
        C::SetSpeedLimits,
        8,
        &[
            scaled(sig("alpha_speed", 0, 16), 0.01, "deg/s"),
            scaled(sig("beta_speed", 16, 16), 0.01, "deg/s"),
            scaled(sig("alpha_accel", 32, 16), 0.1, "deg/s2"),
            scaled(sig("beta_accel", 48, 16), 0.1, "deg/s2"),
        ],
    ),
    rep(C::SetSpeedLimits, 0, &[]),
    req(
        C::SetCurrentLimits,
        8,
        &[
            scaled(sig("drive", 0, 16), 1.0, "mA"),
            scaled(sig("hold", 16, 16), 1.0, "mA"),
            scaled(sig("collision", 32, 16), 1.0, "mA"),
            sig("collision_ticks", 48, 16),
        ],
    ),
    rep(C::SetCurrentLimits, 0, &[]),
    req(
        C::TrajectoryBegin,
        8,
        &[
            sig("slot", 0, 8),
            sig("n_alpha", 8, 6),
            sig("n_beta", 14, 6),
            scaled(signed(sig("alpha_start", 20, 22)), DEG, "deg"),
            scaled(signed(sig("beta_start", 42, 22)), DEG, "deg"),
        ],
    ),
    rep(C::TrajectoryBegin, 0, &[]),
    req(
        C::TrajectoryData,
        8,
        &[
            scaled(sig("dt0", 0, 12), 0.0005, "s"),
            scaled(signed(sig("dangle0", 12, 20)), DEG, "deg"),
            scaled(sig("dt1", 32, 12), 0.0005, "s"),
            scaled(signed(sig("dangle1", 44, 20)), DEG, "deg"),
        ],
    ),
    req(C::TrajectoryEnd, 4, &[sig("crc32", 0, 32)]),
    rep(C::TrajectoryEnd, 8, &[sig("received", 0, 64)]),
    req(C::SelectSlot, 1, &[sig("slot", 0, 8)]),
    rep(C::SelectSlot, 0, &[]),
    req(
        C::ConfigRead,
        2,
        &[
            vals(sig("key", 0, 8), Values::ConfigKey),
            vals(sig("axis", 8, 8), Values::AxisSel),
        ],
    ),
    rep(
        C::ConfigRead,
        6,
        &[
            vals(sig("key", 0, 8), Values::ConfigKey),
            vals(sig("axis", 8, 8), Values::AxisSel),
            signed(sig("value", 16, 32)),
        ],
    ),
    req(
        C::ConfigWrite,
        6,
        &[
            vals(sig("key", 0, 8), Values::ConfigKey),
            vals(sig("axis", 8, 8), Values::AxisSel),
            signed(sig("value", 16, 32)),
        ],
    ),
    rep(C::ConfigWrite, 0, &[]),
    req(C::ConfigSave, 0, &[]),
    rep(C::ConfigSave, 0, &[]),
    req(
        C::Identify,
        1,
        &[vals(sig("page", 0, 8), Values::IdentifyPage)],
    ),
    rep(
        C::Identify,
        8,
        &[
            Signal {
                mux: Mux::Switch,
                ..vals(sig("page", 0, 8), Values::IdentifyPage)
            },
            case(sig("uid_bytes_0_6", 8, 56), 0),
            case(sig("uid_bytes_7_11", 8, 40), 1),
            case(sig("hardware_id", 48, 16), 1),
            // FirmwareVersion::to_u32: patch in the low 16 bits, minor, then major.
            case(sig("firmware_patch", 8, 16), 2),
            case(sig("firmware_minor", 24, 8), 2),
            case(sig("firmware_major", 32, 8), 2),
            case(sig("protocol_version", 40, 8), 2),
            case(vals(sig("program", 48, 8), Values::Program), 2),
            case(sig("reserved", 56, 8), 2),
            case(sig("installed_patch", 8, 16), 3),
            case(sig("installed_minor", 24, 8), 3),
            case(sig("installed_major", 32, 8), 3),
            case(sig("installed_header_valid", 40, 1), 3),
            case(sig("installed_bootable", 41, 1), 3),
            case(sig("installed_flags_reserved", 42, 6), 3),
            case(sig("installed_reserved", 48, 16), 3),
        ],
    ),
    req(
        C::UidSearch,
        6,
        &[sig("word", 0, 8), sig("bits", 8, 8), sig("value", 16, 32)],
    ),
    rep(C::UidSearch, 0, &[]),
    req(
        C::UidAssign,
        3,
        &[
            sig("module", 0, 8),
            sig("board", 8, 8),
            sig("positioner", 16, 8),
        ],
    ),
    rep(C::UidAssign, 0, &[]),
    req(
        C::LowPowerEnter,
        2,
        &[
            vals(sig("mode", 0, 8), Values::LowPowerMode),
            sig("tick_divider", 8, 8),
        ],
    ),
    rep(C::LowPowerEnter, 0, &[]),
    req(C::LowPowerLeave, 0, &[]),
    rep(C::LowPowerLeave, 0, &[]),
    req(C::RebootToBootloader, 0, &[]),
    rep(C::RebootToBootloader, 0, &[]),
    req(
        C::UpdateBegin,
        8,
        &[
            sig("session", 0, 8),
            scaled(sig("image_len", 8, 24), 1.0, "B"),
            sig("image_crc32", 32, 32),
        ],
    ),
    rep(C::UpdateBegin, 0, &[]),
    req(C::UpdateQueryMissing, 2, &[sig("from_chunk", 0, 16)]),
    rep(
        C::UpdateQueryMissing,
        8,
        &[
            vals(sig("state", 0, 8), Values::UpdateState),
            sig("session", 8, 8),
            sig("missing", 16, 16),
            sig("next_missing", 32, 16),
            sig("run_len", 48, 16),
        ],
    ),
    req(C::UpdateEnd, 0, &[]),
    rep(
        C::UpdateEnd,
        6,
        &[sig("crc32", 0, 32), sig("missing", 32, 16)],
    ),
    req(C::BootApplication, 0, &[]),
    rep(C::BootApplication, 0, &[]),
    req(C::UpdateData, 8, &[sig("chunk_data", 0, 64)]),
    req(C::Telemetry, 0, &[]),
    rep(
        C::Telemetry,
        8,
        &[
            scaled(signed(sig("current_alpha", 0, 16)), 1.0, "mA"),
            scaled(signed(sig("current_beta", 16, 16)), 1.0, "mA"),
            scaled(sig("supply", 32, 16), 1.0, "mV"),
            scaled(signed(sig("mcu_temperature", 48, 8)), 1.0, "degC"),
            scaled(signed(sig("driver_temperature", 56, 8)), 1.0, "degC"),
        ],
    ),
];

/// Calls `f` with each wire value and name of a value table.
pub fn for_each_value(
    v: Values,
    f: &mut impl FnMut(u8, &'static str) -> fmt::Result,
) -> fmt::Result {
    use crate::msg::types::{
        Axes, AxisDrive, AxisSel, ConfigKey, FaultKind, IdentifyPage, LowPowerMode, Program,
        Trigger, UpdateState,
    };
    macro_rules! each {
        ($t:ty) => {
            for x in <$t>::ALL {
                f(x.to_u8(), x.name())?;
            }
        };
    }
    match v {
        Values::None => {}
        Values::AxisDrive => each!(AxisDrive),
        Values::Axes => each!(Axes),
        Values::Trigger => each!(Trigger),
        Values::ConfigKey => each!(ConfigKey),
        Values::AxisSel => each!(AxisSel),
        Values::IdentifyPage => each!(IdentifyPage),
        Values::LowPowerMode => each!(LowPowerMode),
        Values::FaultKind => each!(FaultKind),
        Values::UpdateState => each!(UpdateState),
        Values::Program => each!(Program),
    }
    Ok(())
}

/// The payload of a refusal ([`Reply::Rejected`]): the node's status word, so that a tool can
/// say why (the flags are [`Status::FLAGS`]; the dissector names them).
pub const REFUSAL: &[Signal] = &[sig("status", 0, 32)];

/// The request, report or Ok-reply layout of `command` in `direction`.
pub fn message(command: CommandCode, direction: Direction) -> Option<&'static Message> {
    MESSAGES
        .iter()
        .find(|m| m.command == command && m.direction == direction)
}

/// The payload length and signals of a node-to-host frame of `command` with reply code `code`,
/// as the codec decodes it: the typed layout when [`Reply::decode`] reads that payload whatever
/// the code (trajectory receipts, update progress and verification, reports), otherwise
/// [`REFUSAL`] for a non-Ok code.
pub fn reply_layout(command: CommandCode, code: ReplyCode) -> Option<(u8, &'static [Signal])> {
    let m = message(command, Direction::ToHost)?;
    if code.is_ok() {
        return Some((m.dlc, m.signals));
    }
    let typed = [0u8; 8]
        .get(..usize::from(m.dlc))
        .and_then(|zeros| Reply::decode(command, code, zeros).ok())
        .is_some_and(|r| !matches!(r, Reply::Rejected(_)));
    Some(if typed {
        (m.dlc, m.signals)
    } else {
        (4, REFUSAL)
    })
}

/// The snake-case name of a reply code (`wrong_state`), for message names and dissector values.
pub fn reply_code_name(code: ReplyCode, out: &mut impl Write) -> fmt::Result {
    // The variant names are the protocol's; written out in the DBC identifier style.
    struct Snake<'a, W: Write>(&'a mut W, bool);
    impl<W: Write> Write for Snake<'_, W> {
        fn write_str(&mut self, s: &str) -> fmt::Result {
            for c in s.chars() {
                if c.is_ascii_uppercase() {
                    if self.1 {
                        self.0.write_char('_')?;
                    }
                    self.0.write_char(c.to_ascii_lowercase())?;
                } else {
                    self.0.write_char(c)?;
                }
                self.1 = true;
            }
            Ok(())
        }
    }
    write!(Snake(out, false), "{code:?}")
}

/// The short form of an address inside a message name: `m3b1p7`, `m3b1`, `m3`, `segment`,
/// `unassigned`.
pub fn address_tag(address: Address, out: &mut impl Write) -> fmt::Result {
    match address {
        Address::Node(n) => write!(out, "m{}b{}p{}", n.module(), n.board(), n.positioner()),
        Address::Board { module, board } => write!(out, "m{module}b{board}"),
        Address::Module(m) => write!(out, "m{m}"),
        Address::Segment => out.write_str("segment"),
        Address::Unassigned => out.write_str("unassigned"),
    }
}

/// One identifier a file describes: a layout with the address, sequence and reply code (or,
/// for firmware chunks, the chunk index) that its identifier carries.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Entry {
    /// The layout in [`MESSAGES`] (for a refusal: the reply it refuses).
    pub message: &'static Message,
    /// Reply code of a node-to-host frame (Ok for requests and reports).
    pub code: ReplyCode,
    /// Address (firmware chunks: none).
    pub address: Option<Address>,
    /// Sequence number, or the chunk index of a firmware chunk.
    pub seq: u16,
    /// Payload length.
    pub dlc: u8,
    /// Signals.
    pub signals: &'static [Signal],
}

/// Firmware chunks a file describes (session 0, chunks `0..BULK_ENTRIES`): the low four bits
/// of the chunk index fall inside [`DBC_MASK`].
pub const BULK_ENTRIES: u16 = 16;

impl Entry {
    /// The 29-bit identifier.
    pub fn id(&self) -> u32 {
        let seq = Seq::new((self.seq & 0x3F) as u8).unwrap_or_default();
        match (self.address, self.message.direction) {
            (None, _) => BulkId {
                session: 0,
                chunk: self.seq,
            }
            .to_raw(),
            (Some(a), Direction::ToNode) => Header::request(self.message.command, a, seq).to_raw(),
            (Some(a), Direction::ToHost) => {
                Header::reply(self.message.command, a, seq, self.code).to_raw()
            }
        }
    }

    /// The message name: `<command>_req`, `<command>_rep`, `<command>` for node reports, then
    /// `_<reply code>` for a refusal, then `_<address>_s<seq>` when `qualified`; firmware chunks
    /// are `update_data` and `update_data_<chunk>`.
    pub fn name(&self, qualified: bool, out: &mut impl Write) -> fmt::Result {
        let info = self.message.command.info();
        if self.address.is_none() {
            out.write_str(info.name)?;
            if self.seq != 0 {
                write!(out, "_{}", self.seq)?;
            }
            return Ok(());
        }
        match (info.origin, self.message.direction) {
            (Origin::Node, _) => out.write_str(info.name)?,
            (_, Direction::ToNode) => write!(out, "{}_req", info.name)?,
            (_, Direction::ToHost) => write!(out, "{}_rep", info.name)?,
        }
        if !self.code.is_ok() {
            out.write_char('_')?;
            reply_code_name(self.code, out)?;
        }
        if let (true, Some(a)) = (qualified, self.address) {
            out.write_char('_')?;
            address_tag(a, out)?;
            write!(out, "_s{}", self.seq)?;
        }
        Ok(())
    }
}

/// Calls `f` with every identifier that frames to or from `address` with sequence `seq` can
/// carry: each request the address may receive, and for a node (or the unassigned nodes in
/// discovery) each reply with every reply code and each report.
pub fn entries_for(
    address: Address,
    seq: u8,
    f: &mut impl FnMut(Entry) -> fmt::Result,
) -> fmt::Result {
    use crate::msg::address_allowed;
    let replies_from = !address.is_group();
    for m in MESSAGES {
        let command = m.command;
        let info = command.info();
        if command == CommandCode::UpdateData {
            continue;
        }
        let entry = |code, dlc, signals| Entry {
            message: m,
            code,
            address: Some(address),
            seq: u16::from(seq),
            dlc,
            signals,
        };
        match (m.direction, info.origin) {
            (Direction::ToNode, _) => {
                if address_allowed(command, address) {
                    f(entry(ReplyCode::Ok, m.dlc, m.signals))?;
                }
            }
            (Direction::ToHost, Origin::Node) => {
                if matches!(address, Address::Node(_)) {
                    f(entry(ReplyCode::Ok, m.dlc, m.signals))?;
                }
            }
            (Direction::ToHost, Origin::Host) => {
                if !replies_from || !address_allowed(command, address) {
                    continue;
                }
                for &code in ReplyCode::ALL {
                    if let Some((dlc, signals)) = reply_layout(command, code) {
                        f(entry(code, dlc, signals))?;
                    }
                }
            }
        }
    }
    Ok(())
}

/// Calls `f` with the firmware-chunk entries ([`BULK_ENTRIES`] of them).
pub fn bulk_entries(f: &mut impl FnMut(Entry) -> fmt::Result) -> fmt::Result {
    let Some(m) = message(CommandCode::UpdateData, Direction::ToNode) else {
        return Ok(());
    };
    for chunk in 0..BULK_ENTRIES {
        f(Entry {
            message: m,
            code: ReplyCode::Ok,
            address: None,
            seq: chunk,
            dlc: m.dlc,
            signals: m.signals,
        })?;
    }
    Ok(())
}
