//! Typed messages: a [`Frame`] decodes into exactly one [`Message`] or a [`DecodeError`], and
//! every message encodes back into the same frame.

pub mod reply;
pub mod request;
pub mod types;
pub(crate) mod wire;

use core::fmt;

use crate::command::{CommandCode, Origin};
use crate::frame::Frame;
use crate::id::{Address, BulkId, Direction, Header, Id, IdError, NodeId, Seq};
use crate::reply_code::ReplyCode;
use crate::trajectory::TrajectoryError;
use reply::Reply;
use request::Request;

/// Why a frame is not a valid Tessera message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DecodeError {
    /// The identifier is malformed.
    Id(IdError),
    /// The payload length is wrong for the command.
    Length {
        /// Command.
        command: CommandCode,
        /// Bytes expected.
        expected: usize,
        /// Bytes present.
        got: usize,
    },
    /// A payload field holds a value with no meaning.
    Field {
        /// Command.
        command: CommandCode,
        /// Which field.
        field: &'static str,
    },
    /// A host-to-node frame of a command only nodes send.
    NotARequest(CommandCode),
    /// A node-to-host frame of a command only the host sends.
    NotAReply(CommandCode),
    /// A group address on a command that must address one node.
    GroupNotAllowed(CommandCode),
    /// A node-to-host frame whose address is a group.
    ReplyFromGroup(CommandCode),
}

impl From<IdError> for DecodeError {
    fn from(e: IdError) -> Self {
        Self::Id(e)
    }
}

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Id(e) => write!(f, "bad identifier: {e}"),
            Self::Length {
                command,
                expected,
                got,
            } => {
                write!(f, "{command}: {got} payload bytes, expected {expected}")
            }
            Self::Field { command, field } => write!(f, "{command}: invalid {field}"),
            Self::NotARequest(c) => write!(f, "{c} is sent by nodes only, not by the host"),
            Self::NotAReply(c) => write!(f, "{c} sent by a node, but only the host sends it"),
            Self::GroupNotAllowed(c) => write!(f, "{c} must address a single node, not a group"),
            Self::ReplyFromGroup(c) => write!(f, "{c} reply with a group address as sender"),
        }
    }
}

impl core::error::Error for DecodeError {}

/// Why a message cannot be encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EncodeError {
    /// A field outside what the wire can carry.
    Field(&'static str),
    /// The trajectory fields are invalid.
    Trajectory(TrajectoryError),
    /// The command may not go to a group address.
    GroupNotAllowed(CommandCode),
    /// The reply payload kind does not belong to this command and reply code.
    WrongReply(CommandCode),
    /// A node-only command given as a request, or a host-only one given as a report.
    WrongOrigin(CommandCode),
}

impl fmt::Display for EncodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Field(s) => f.write_str(s),
            Self::Trajectory(e) => e.fmt(f),
            Self::GroupNotAllowed(c) => write!(f, "{c} must address a single node"),
            Self::WrongReply(c) => write!(f, "reply payload does not belong to {c}"),
            Self::WrongOrigin(c) => write!(f, "{c} cannot be sent in this direction"),
        }
    }
}

impl core::error::Error for EncodeError {}

/// A decoded frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Message {
    /// Host to node.
    Request {
        /// Identifier fields.
        header: Header,
        /// The request.
        request: Request,
    },
    /// Node to host: a reply (echoing a request's command and sequence) or a report.
    Reply {
        /// Identifier fields; `address` is the sender.
        header: Header,
        /// The payload.
        reply: Reply,
    },
    /// A firmware image chunk.
    UpdateData {
        /// Session and chunk index.
        id: BulkId,
        /// The 8 image bytes.
        data: [u8; 8],
    },
}

pub(crate) fn address_allowed(command: CommandCode, address: Address) -> bool {
    match address {
        Address::Node(_) => true,
        Address::Unassigned => {
            matches!(
                command,
                CommandCode::UidSearch | CommandCode::UidAssign | CommandCode::Stop
            )
        }
        _ => command.info().broadcast,
    }
}

impl Message {
    /// A request to `address` with sequence `seq` (ignored for trajectory data, whose sequence
    /// field is the frame index).
    pub fn request(address: Address, seq: Seq, request: Request) -> Result<Self, EncodeError> {
        let command = request.command();
        if command.info().origin != Origin::Host || command == CommandCode::UpdateData {
            return Err(EncodeError::WrongOrigin(command));
        }
        request.validate()?;
        if !address_allowed(command, address) {
            return Err(EncodeError::GroupNotAllowed(command));
        }
        let seq = match request {
            Request::TrajectoryData { index, .. } => {
                Seq::new(index).map_err(|_| EncodeError::Field("trajectory data index"))?
            }
            _ => seq,
        };
        Ok(Self::Request {
            header: Header::request(command, address, seq),
            request,
        })
    }

    /// A reply or report from `sender` (a node, or [`Address::Unassigned`] during discovery).
    pub fn reply(
        command: CommandCode,
        sender: Address,
        seq: Seq,
        code: ReplyCode,
        reply: Reply,
    ) -> Result<Self, EncodeError> {
        if sender.is_group() {
            return Err(EncodeError::GroupNotAllowed(command));
        }
        if !reply.fits(command, code) {
            return Err(EncodeError::WrongReply(command));
        }
        Ok(Self::Reply {
            header: Header::reply(command, sender, seq, code),
            reply,
        })
    }

    /// A reply from an assigned node.
    pub fn reply_from(
        node: NodeId,
        command: CommandCode,
        seq: Seq,
        code: ReplyCode,
        reply: Reply,
    ) -> Result<Self, EncodeError> {
        Self::reply(command, Address::Node(node), seq, code, reply)
    }

    /// A firmware chunk.
    pub fn update_data(session: u8, chunk: u16, data: [u8; 8]) -> Result<Self, EncodeError> {
        let id = BulkId::new(session, chunk)
            .map_err(|_| EncodeError::Field("update session above 31"))?;
        Ok(Self::UpdateData { id, data })
    }

    /// The frame on the bus.
    pub fn to_frame(&self) -> Frame {
        match self {
            Self::Request { header, request } => {
                let (data, len) = request.encode_payload();
                Frame::from_parts(header.to_raw(), data, len)
            }
            Self::Reply { header, reply } => {
                let (data, len) = reply.encode_payload();
                Frame::from_parts(header.to_raw(), data, len)
            }
            Self::UpdateData { id, data } => Frame::from_parts(id.to_raw(), *data, 8),
        }
    }

    /// The routed header, if the message has one.
    pub fn header(&self) -> Option<&Header> {
        match self {
            Self::Request { header, .. } | Self::Reply { header, .. } => Some(header),
            Self::UpdateData { .. } => None,
        }
    }

    /// Decodes a frame.
    pub fn decode(frame: &Frame) -> Result<Self, DecodeError> {
        decode(frame)
    }
}

/// Decodes a frame into a message. Never panics; every frame yields a message or an error.
pub fn decode(frame: &Frame) -> Result<Message, DecodeError> {
    match Id::from_raw(frame.id())? {
        Id::Bulk(id) => {
            let data: [u8; 8] = frame.data().try_into().map_err(|_| DecodeError::Length {
                command: CommandCode::UpdateData,
                expected: 8,
                got: frame.len(),
            })?;
            Ok(Message::UpdateData { id, data })
        }
        Id::Routed(header) => {
            let command = header.command;
            match header.direction {
                Direction::ToNode => {
                    if !address_allowed(command, header.address) {
                        return Err(DecodeError::GroupNotAllowed(command));
                    }
                    let request = Request::decode(command, header.seq.get(), frame.data())?;
                    Ok(Message::Request { header, request })
                }
                Direction::ToHost => {
                    if header.address.is_group() {
                        return Err(DecodeError::ReplyFromGroup(command));
                    }
                    let reply = Reply::decode(command, header.reply, frame.data())?;
                    Ok(Message::Reply { header, reply })
                }
            }
        }
    }
}

impl fmt::Display for Message {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Request { header, request } => {
                write!(
                    f,
                    "host -> {} {} seq={} {:?}",
                    header.address,
                    header.command,
                    header.seq.get(),
                    request
                )
            }
            Self::Reply { header, reply } => {
                let kind = if header.command.info().origin == Origin::Node {
                    "report"
                } else {
                    "reply"
                };
                write!(
                    f,
                    "{} -> host {} {} seq={} [{}] {:?}",
                    header.address,
                    header.command,
                    kind,
                    header.seq.get(),
                    header.reply.text(),
                    reply
                )
            }
            Self::UpdateData { id, data } => {
                write!(
                    f,
                    "host -> session {} update_data chunk {} (offset {}) {:02X?}",
                    id.session,
                    id.chunk,
                    u32::from(id.chunk) * 8,
                    data
                )
            }
        }
    }
}
