//! # tessera-protocol
//!
//! The CAN protocol spoken by every Tessera positioner, its bootloader and the host: the single
//! place where an identifier bit, a command code, a payload byte or a status bit is defined.
//! `#![no_std]`, no allocator, and no input can make it panic: every frame decodes into a
//! [`Message`] or a [`DecodeError`] that says what is wrong.
//!
//! ## Bus
//!
//! CAN 2.0B, extended (29-bit) data frames, 1 Mbit/s, sample point 75 % (paper, "Signal
//! integrity"). One segment carries up to 12 modules = 36 boards = 756 positioners; the 21 MCUs
//! of a board share one transceiver. The host addresses a positioner by (module, board,
//! positioner) inside its segment; segments are separate buses.
//!
//! ## Identifier layout (routed frames: every command, reply and report)
//!
//! | bits | width | field | values |
//! |---|---|---|---|
//! | 28..22 | 7 | command | [`CommandCode`]; lower code = higher arbitration priority |
//! | 21 | 1 | direction | 0 host to node, 1 node to host |
//! | 20..17 | 4 | module | 0-11; 15 = all modules; 14 = unassigned nodes |
//! | 16..15 | 2 | board | 0-2; 3 = all boards of the module |
//! | 14..10 | 5 | positioner | 0-20; 31 = all positioners of the board |
//! | 9..4 | 6 | sequence | echoed by the reply; frame index for trajectory data |
//! | 3..0 | 4 | reply code | [`ReplyCode`]; 0 in requests |
//!
//! Address forms ([`Address`]): node `(m, b, p)`; board `(m, b, 31)`; module `(m, 3, 31)`;
//! segment `(15, 3, 31)`; unassigned `(14, 0, 0)`. Every other combination is refused.
//! Replies carry the *sender's* address, so the replies of a group request have distinct
//! identifiers and arbitrate cleanly; the only frames several nodes send with one identifier
//! are the identical, empty answers to a UID search, which the bus merges harmlessly.
//!
//! Arbitration: the command sits in the top bits, so `stop` (0x00) beats everything, then
//! unsolicited collision (0x01) and fault (0x02) reports, motion, configuration, node
//! management, bootloader traffic, firmware chunks (0x50) and finally telemetry (0x7E).
//!
//! ## Identifier layout (bulk firmware chunks, command 0x50 only)
//!
//! | bits | width | field |
//! |---|---|---|
//! | 28..22 | 7 | 0x50 ([`CommandCode::UpdateData`]) |
//! | 21 | 1 | 0 (host to node) |
//! | 20..16 | 5 | update session, opened by [`Request::UpdateBegin`] to a node or group |
//! | 15..0 | 16 | chunk index; the 8 data bytes are image bytes `8 i .. 8 i + 8` |
//!
//! A chunk is one STM32G4 flash double-word, so a node programs each frame as it arrives. One
//! stream reaches every node of the session; each keeps a map of what it lacks and the host
//! re-sends only that ([`Request::UpdateQueryMissing`]).
//!
//! ## Commands
//!
//! [`COMMANDS`] lists every command with its flags; `tessera protocol commands` prints it.
//! Payload layouts are documented on each [`Request`] and [`Reply`] variant; wire units in
//! [`units`]; the trajectory encoding in [`trajectory`]; the firmware image in [`image`];
//! status bits in [`Status`].
//!
//! ## Also here
//!
//! * the exact stuffed bit length and bus time of a frame in [`timing`];
//! * `candump -L` log lines in [`candump`];
//! * the DBC export for standard CAN tools in [`dbc`], and a Wireshark dissector generated
//!   from the same tables in [`wireshark`];
//! * CRC-32/ISO-HDLC in [`crc`].
//!
//! Features: `embedded-can` adds conversions to and from `embedded-can` 0.4 frames.

#![no_std]
#![deny(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

#[cfg(test)]
extern crate std;

pub mod candump;
pub mod command;
pub mod crc;
pub mod dbc;
pub mod frame;
pub mod id;
pub mod image;
pub mod msg;
pub mod reply_code;
pub mod status;
pub mod timing;
pub mod trajectory;
pub mod units;
pub mod wireshark;

pub use command::{COMMANDS, CommandCode, CommandInfo, Origin, Repeat, Runs};
pub use frame::{Frame, FrameError};
pub use id::{Address, BulkId, Direction, Header, Id, IdError, NodeId, Seq};
pub use msg::reply::{Identity, Reply, StatusReport, Telemetry, UpdateProgress};
pub use msg::request::Request;
pub use msg::types::{
    Axes, AxisDrive, AxisSel, ConfigKey, FaultKind, IdentifyPage, LowPowerMode, Program, Trigger,
    UpdateState,
};
pub use msg::{DecodeError, EncodeError, Message, decode};
pub use reply_code::ReplyCode;
pub use status::Status;
pub use units::{Accel, FirmwareVersion, JointAngle, Speed, Ticks};
