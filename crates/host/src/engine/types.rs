//! The engine's configuration and the values it returns.

use std::collections::BTreeMap;
use std::time::Duration;

use tessera_protocol::{Address, CommandCode, NodeId, Reply, ReplyCode, Status};

use super::RobotRef;
use crate::time::BusTime;

/// Timing and retry policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EngineConfig {
    /// How long to wait for a unicast reply, and after the last reply of a group request.
    /// Default 20 ms: a node answers within ~0.2 ms of an idle bus (paper: answers are sent at
    /// once), a full segment's 756 answers take ~0.12 s back to back; USB adapters add ~1 ms.
    pub reply_timeout: Duration,
    /// Extra attempts after the first.
    pub retries: u32,
    /// Unicast requests in flight at once on a segment.
    pub window: usize,
}

impl Default for EngineConfig {
    fn default() -> Self {
        Self {
            reply_timeout: Duration::from_millis(20),
            retries: 2,
            window: 32,
        }
    }
}

/// An answer to a request.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Answer {
    /// Reply code.
    pub code: ReplyCode,
    /// Payload.
    pub reply: Reply,
    /// When it arrived.
    pub time: BusTime,
    /// Sender.
    pub from: Address,
    /// The answer to a repeat after a lost reply was a refusal showing the first attempt had
    /// already taken effect (`tessera_protocol::CommandCode::already_done`); `code` is then
    /// `Ok` and `reply` the refusal's payload.
    pub repeat_done: bool,
}

/// Something a node said on its own, or a frame the engine could not place.
#[derive(Debug, Clone, PartialEq)]
pub enum EventKind {
    /// A collision report (the axis was braked).
    Collision {
        /// Axes braked.
        axes: tessera_protocol::Axes,
        /// Current at detection, mA.
        current_ma: u16,
        /// Joint angle at detection.
        angle: tessera_protocol::JointAngle,
    },
    /// A fault report.
    Fault {
        /// What.
        kind: tessera_protocol::FaultKind,
        /// Status at the time.
        status: Status,
        /// Detail.
        detail: u16,
    },
    /// A reply that matched no request in flight (an abandoned attempt's, or a duplicate).
    LateReply {
        /// Its command.
        command: CommandCode,
        /// Its code.
        code: ReplyCode,
    },
    /// A frame that is not a valid Tessera message.
    Undecodable(String),
}

impl std::fmt::Display for EventKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        use tessera_protocol::Axes;
        match self {
            Self::Collision {
                axes,
                current_ma,
                angle,
            } => write!(
                f,
                "collision on {} at {:.3} deg ({current_ma} mA), braked",
                match axes {
                    Axes::Alpha => "alpha",
                    Axes::Beta => "beta",
                    Axes::Both => "both axes",
                },
                angle.to_deg()
            ),
            Self::Fault {
                kind,
                status,
                detail,
            } => write!(f, "fault {kind} (detail {detail}), status {status}"),
            Self::LateReply { command, code } => {
                write!(f, "late reply to {command} ({code})")
            }
            Self::Undecodable(what) => write!(f, "undecodable frame: {what}"),
        }
    }
}

/// An event with its time and sender.
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    /// When.
    pub time: BusTime,
    /// Sender (`None` if unknown).
    pub robot: Option<RobotRef>,
    /// What.
    pub kind: EventKind,
}

/// Counters of one engine.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EngineStats {
    /// Requests sent (attempts included).
    pub requests: u64,
    /// Retries.
    pub retries: u64,
    /// Requests that got no answer at all.
    pub timeouts: u64,
    /// Frames sent that expect no answer (trajectory and firmware data).
    pub data_frames: u64,
    /// Repeats refused because the lost first attempt had taken effect, counted as success.
    pub repeats_done: u64,
}

/// The result of a group request.
#[derive(Debug, Clone, Default)]
pub struct GroupResult {
    /// The answer of every node that answered.
    pub answers: BTreeMap<NodeId, Answer>,
    /// Expected nodes that never answered (after the unicast retries).
    pub missing: Vec<NodeId>,
    /// Nodes that answered but were not expected.
    pub unexpected: Vec<NodeId>,
}
