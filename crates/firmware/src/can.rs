//! CAN receive handling: address filtering, node-id discovery, decoding with
//! `tessera-protocol`, dispatch to [`crate::commands`], and the immediate reply (paper,
//! "Application firmware": the callback decodes, updates the flags the tick reads, and
//! enqueues the answer at once, also during moves). Unsolicited reports go out from the tick.

use tessera_protocol::msg::reply::{Identity, PROTOCOL_VERSION, uid_words};
use tessera_protocol::msg::types::{Axes, AxisSel, FaultKind, IdentifyPage, Program};
use tessera_protocol::{
    Address, CommandCode, FirmwareVersion, Frame, Header, Id, JointAngle, Message, NodeId, Reply,
    ReplyCode, Request, Seq, StatusReport, Telemetry, decode,
};

use crate::hw::{Axis, CanTx, Hardware};
use crate::positioner::Positioner;

/// Version reported by `identify` (the crate version).
pub const FIRMWARE_VERSION: FirmwareVersion = FirmwareVersion::new(0, 1, 0);

/// The node's identity and the state of the UID search.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NodeIdentity {
    /// 96-bit MCU unique id.
    pub uid: [u8; 12],
    /// Assigned node id.
    pub id: Option<NodeId>,
    /// UID words confirmed by the current search (0-3; 3 = selected).
    pub confirmed_words: u8,
}

impl NodeIdentity {
    /// Takes a stored id (module, board, positioner); ignores an invalid one.
    pub fn assign_from_bytes(&mut self, b: [u8; 3]) {
        self.id = NodeId::new(b[0], b[1], b[2]).ok();
    }

    /// The id as stored bytes.
    pub fn id_bytes(&self) -> [u8; 3] {
        self.id
            .map_or([0xFF; 3], |n| [n.module(), n.board(), n.positioner()])
    }

    /// The address the node sends from.
    pub fn address(&self) -> Address {
        self.id.map_or(Address::Unassigned, Address::Node)
    }

    /// Whether a frame to `a` is for this node.
    pub fn accepts(&self, a: Address) -> bool {
        match self.id {
            Some(id) => a.reaches(id),
            None => a == Address::Unassigned,
        }
    }

    /// One UID-search probe: `true` if the node must answer.
    fn search(&mut self, word: u8, bits: u8, value: u32) -> bool {
        if self.id.is_some() || word > 2 || bits > 32 {
            return false;
        }
        if word == 0 && bits == 0 {
            self.confirmed_words = 0;
            return true;
        }
        if self.confirmed_words != word {
            return false;
        }
        let mine = uid_words(&self.uid)
            .get(usize::from(word))
            .copied()
            .unwrap_or(0);
        let mask = if bits == 0 {
            0
        } else {
            u32::MAX << (32 - u32::from(bits))
        };
        let hit = (mine ^ value) & mask == 0;
        if hit && bits == 32 {
            self.confirmed_words = word + 1;
        }
        hit
    }
}

impl Positioner {
    /// CAN-receive entry point: handles one frame and queues its reply (if it has one).
    /// Frames for other nodes and undecodable identifiers are dropped silently; a frame for
    /// this node with a bad payload gets a `BadPayload` reply.
    pub fn on_can_frame<H: Hardware>(&mut self, hw: &mut H, frame: &Frame) {
        let Ok(Id::Routed(header)) = Id::from_raw(frame.id()) else {
            return;
        };
        if header.direction != tessera_protocol::Direction::ToNode
            || !self.node.accepts(header.address)
        {
            return;
        }
        match decode(frame) {
            Ok(Message::Request { header, request }) => self.dispatch(hw, header, request),
            Ok(_) => {}
            Err(_) => self.reply(
                hw,
                header.command,
                header.seq,
                ReplyCode::BadPayload,
                Reply::Rejected(self.status()),
            ),
        }
    }

    fn reply<H: CanTx + ?Sized>(
        &mut self,
        hw: &mut H,
        command: CommandCode,
        seq: Seq,
        code: ReplyCode,
        reply: Reply,
    ) {
        let reply = if code.is_ok() || matches!(reply, Reply::TrajectoryReceipt { .. }) {
            reply
        } else {
            Reply::Rejected(self.status())
        };
        if let Ok(m) = Message::reply(command, self.node.address(), seq, code, reply) {
            // A full queue loses the reply; the host's request engine retries on time-out.
            let _ = hw.transmit(&m.to_frame());
        }
    }

    fn dispatch<H: Hardware>(&mut self, hw: &mut H, header: Header, request: Request) {
        let (command, seq) = (header.command, header.seq);
        if self.node.id.is_none() {
            self.unassigned(hw, header, request);
            return;
        }
        let ack = |r: Result<(), ReplyCode>| match r {
            Ok(()) => (ReplyCode::Ok, Reply::Ack),
            Err(c) => (c, Reply::Ack),
        };
        let (code, reply) = match request {
            Request::Stop => {
                self.cmd_stop();
                (ReplyCode::Ok, Reply::Ack)
            }
            Request::DriveMode { alpha, beta } => ack(self.cmd_drive_mode([alpha, beta])),
            Request::Start => ack(self.cmd_start(hw)),
            Request::Arm { slot, trigger } => ack(self.cmd_arm(hw, slot, trigger)),
            Request::GoToAbsolute { alpha, beta } => {
                ack(self.cmd_goto([alpha.map(|a| a.0), beta.map(|b| b.0)]))
            }
            Request::GoToRelative { alpha, beta } => ack(self.cmd_goto_relative([alpha.0, beta.0])),
            Request::Datum { axes } => ack(self.cmd_datum(axes)),
            Request::ClearFault { axes } => {
                self.cmd_clear_fault(axes);
                (ReplyCode::Ok, Reply::Ack)
            }
            Request::Status => (ReplyCode::Ok, Reply::Status(self.status_report())),
            Request::GetPosition => {
                let [alpha, beta] = self
                    .axes
                    .each_ref()
                    .map(|a| JointAngle(crate::positioner::round_units(a.position)));
                (ReplyCode::Ok, Reply::Position { alpha, beta })
            }
            Request::SetPosition { alpha, beta } => ack(self.cmd_set_position([alpha.0, beta.0])),
            Request::SetSpeedLimits {
                alpha_speed,
                beta_speed,
                alpha_accel,
                beta_accel,
            } => {
                let mut c = self.config;
                for (a, (s, acc)) in c
                    .axes
                    .iter_mut()
                    .zip([(alpha_speed, alpha_accel), (beta_speed, beta_accel)])
                {
                    if s.0 != 0 {
                        a.max_speed_deg_s = s.to_deg_per_s_f32();
                    }
                    if acc.0 != 0 {
                        a.max_accel_deg_s2 = acc.to_deg_per_s2_f32();
                    }
                }
                ack(self.apply_config(c))
            }
            Request::SetCurrentLimits {
                drive_ma,
                hold_ma,
                collision_ma,
                collision_ticks,
            } => {
                let mut c = self.config;
                for a in &mut c.axes {
                    let set = |dst: &mut u16, v: u16| {
                        if v != 0 {
                            *dst = v;
                        }
                    };
                    set(&mut a.drive_current_ma, drive_ma);
                    set(&mut a.hold_current_ma, hold_ma);
                    set(&mut a.collision_threshold_ma, collision_ma);
                    set(&mut a.collision_ticks, collision_ticks);
                }
                ack(self.apply_config(c))
            }
            Request::TrajectoryBegin(b) => ack(self.cmd_trajectory_begin(b)),
            Request::TrajectoryData { index, words } => {
                // Not answered: an error shows in the end frame's receipt map.
                if !self.busy_uploading_refused() {
                    let _ = self.upload.data(index, words);
                }
                return;
            }
            Request::TrajectoryEnd { crc32 } => {
                let code = self
                    .cmd_trajectory_end(crc32)
                    .err()
                    .unwrap_or(ReplyCode::Ok);
                (
                    code,
                    Reply::TrajectoryReceipt {
                        received: self.upload.received(),
                    },
                )
            }
            Request::SelectSlot { slot } => {
                if slot < crate::layout::TRAJECTORY_SLOTS {
                    self.selected_slot = slot;
                    (ReplyCode::Ok, Reply::Ack)
                } else {
                    (ReplyCode::BadSlot, Reply::Ack)
                }
            }
            Request::ConfigRead { key, axis } => match self.config_read(key, axis_index(axis)) {
                Ok(value) => (ReplyCode::Ok, Reply::ConfigValue { key, axis, value }),
                Err(c) => (c, Reply::Ack),
            },
            Request::ConfigWrite { key, axis, value } => {
                ack(self.config_write(key, axis_index(axis), value))
            }
            Request::ConfigSave => {
                self.pending.config = true;
                (ReplyCode::Ok, Reply::Ack)
            }
            Request::Identify { page } => (ReplyCode::Ok, Reply::Identity(self.identity(hw, page))),
            Request::LowPowerEnter { mode, tick_divider } => {
                ack(self.cmd_low_power(hw, mode, tick_divider))
            }
            Request::LowPowerLeave => {
                self.cmd_low_power_leave(hw);
                (ReplyCode::Ok, Reply::Ack)
            }
            Request::RebootToBootloader => {
                self.cmd_stop();
                hw.request_bootloader();
                (ReplyCode::Ok, Reply::Ack)
            }
            Request::Telemetry => (ReplyCode::Ok, Reply::Telemetry(self.telemetry(hw))),
            // Assigned nodes take no part in discovery; bootloader commands are not ours.
            Request::UidSearch { .. } | Request::UidAssign { .. } => return,
            _ => (ReplyCode::UnknownCommand, Reply::Ack),
        };
        self.reply(hw, command, seq, code, reply);
    }

    fn busy_uploading_refused(&self) -> bool {
        self.pending.trajectory
    }

    /// Before an id is assigned: only discovery, assignment and stop.
    fn unassigned<H: Hardware>(&mut self, hw: &mut H, header: Header, request: Request) {
        match request {
            Request::UidSearch { word, bits, value } if self.node.search(word, bits, value) => {
                self.reply(hw, header.command, header.seq, ReplyCode::Ok, Reply::Ack);
            }
            Request::UidAssign { node } if self.node.confirmed_words == 3 => {
                self.node.id = Some(node);
                self.node.confirmed_words = 0;
                self.pending.node_id = true;
                self.reply(hw, header.command, header.seq, ReplyCode::Ok, Reply::Ack);
            }
            Request::Stop => self.cmd_stop(),
            _ => {}
        }
    }

    /// The status reply.
    pub fn status_report(&self) -> StatusReport {
        StatusReport {
            flags: self.status(),
            selected_slot: self.selected_slot,
            stored_trajectories: self.stored_slots.count_ones() as u8,
            temperature_c: (self.temperature_decic / 10).clamp(-128, 127) as i8,
            last_fault: self.last_fault,
        }
    }

    fn identity<H: Hardware>(&self, hw: &mut H, page: IdentifyPage) -> Identity {
        let u = self.node.uid;
        match page {
            IdentifyPage::Uid0 => Identity::Uid0([u[0], u[1], u[2], u[3], u[4], u[5], u[6]]),
            IdentifyPage::Uid1 => Identity::Uid1 {
                uid_tail: [u[7], u[8], u[9], u[10], u[11]],
                hardware_id: hw.hardware_id(),
            },
            // The version of the image this application runs from: its slot's header, which
            // the packer stamped and the bootloader verified before starting it (the compiled
            // constant only when the slot has no valid header, e.g. a debugger-flashed build).
            IdentifyPage::Version => Identity::Version {
                firmware: running_version(hw),
                protocol: PROTOCOL_VERSION,
                program: Program::Application,
            },
            // The bootloader only starts a verified, bootable slot: the running image is it.
            IdentifyPage::Installed => {
                let id = hw.hardware_id();
                let header = crate::boot::slot::installed_header(hw, id);
                Identity::Installed {
                    firmware: header.map_or(FIRMWARE_VERSION, |h| h.version),
                    header_valid: header.is_some(),
                    bootable: true,
                }
            }
        }
    }

    fn telemetry<H: Hardware>(&self, hw: &mut H) -> Telemetry {
        let [current_alpha_ma, current_beta_ma] = self
            .axes
            .each_ref()
            .map(|a| a.current.value_ma().clamp(-32768.0, 32767.0) as i16);
        let c = |d: i16| (d / 10).clamp(-128, 127) as i8;
        Telemetry {
            current_alpha_ma,
            current_beta_ma,
            supply_mv: hw.vdd_mv(),
            mcu_temp_c: c(hw.mcu_temperature_decic()),
            driver_temp_c: c(self.temperature_decic),
        }
    }

    /// Sends pending unsolicited reports (called at the end of each tick).
    pub(crate) fn send_reports<H: CanTx + ?Sized>(&mut self, hw: &mut H) {
        if self.node.id.is_none() {
            return;
        }
        for axis in Axis::BOTH {
            let i = axis.index();
            let (Some(true), Some(a)) = (
                self.pending.collision_report.get(i).copied(),
                self.axes.get(i),
            ) else {
                continue;
            };
            let reply = Reply::Collision {
                axes: if axis == Axis::Alpha {
                    Axes::Alpha
                } else {
                    Axes::Beta
                },
                current_ma: a.collision_current_ma.clamp(0.0, 65535.0) as u16,
                angle: JointAngle(crate::positioner::round_units(a.position)),
            };
            if self.send_report(hw, CommandCode::CollisionReport, reply)
                && let Some(r) = self.pending.collision_report.get_mut(i)
            {
                *r = false;
            }
        }
        if let Some((kind, detail)) = self.pending.fault_report {
            let Some(kind_enum) = FaultKind::from_u8(kind) else {
                self.pending.fault_report = None;
                return;
            };
            let reply = Reply::Fault {
                kind: kind_enum,
                status: self.status(),
                detail,
            };
            if self.send_report(hw, CommandCode::FaultReport, reply) {
                self.pending.fault_report = None;
            }
        }
    }

    /// True when queued (a full queue retries at the next tick).
    fn send_report<H: CanTx + ?Sized>(
        &mut self,
        hw: &mut H,
        command: CommandCode,
        reply: Reply,
    ) -> bool {
        match Message::reply(
            command,
            self.node.address(),
            Seq::wrapping(0),
            ReplyCode::Ok,
            reply,
        ) {
            Ok(m) => hw.transmit(&m.to_frame()).is_ok(),
            Err(_) => true,
        }
    }
}

fn axis_index(a: AxisSel) -> Option<usize> {
    match a {
        AxisSel::Alpha => Some(0),
        AxisSel::Beta => Some(1),
        AxisSel::Node => None,
    }
}

/// The version of the running image (see `identity`).
fn running_version<H: Hardware>(hw: &mut H) -> tessera_protocol::FirmwareVersion {
    let id = hw.hardware_id();
    crate::boot::slot::installed_header(hw, id).map_or(FIRMWARE_VERSION, |h| h.version)
}
