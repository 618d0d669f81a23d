//! A virtual positioner: the firmware application's behaviour at the protocol level.
//!
//! It answers every command the way the protocol crate documents (reply codes, payloads,
//! status bits), moves its axes in time (trapezoidal go-to profiles, piecewise-linear
//! trajectory playback started by the sync line or a start command) and carries the error
//! sources the closed loop must beat: the datum's rotor-angle uncertainty, gear backlash and
//! (in [`super::SimSegment`]) the robot's true calibration. It does not model motor physics:
//! that is `tessera-twin`, which runs the real firmware. This model exists so that every host
//! test is an end-to-end protocol test (as SDSS-V's jaeger does with its virtual positioner).

use tessera_protocol::trajectory::TrajectoryAssembler;
use tessera_protocol::{
    Address, AxisSel, CommandCode, ConfigKey, FirmwareVersion, Frame, Header, JointAngle, Message,
    NodeId, Program, Reply, ReplyCode, Request, Seq, Status, Telemetry, Trigger,
};

use super::boot::UpdateSession;
use super::motion::{AxisMotion, Backlash};

/// Trajectory slots, as the firmware stores them.
pub const SLOTS: usize = tessera_protocol::trajectory::TRAJECTORY_SLOTS as usize;

/// One axis of a virtual positioner.
#[derive(Debug, Clone)]
pub struct SimAxis {
    /// The commanded motion (firmware frame).
    pub motion: AxisMotion,
    /// Gear play.
    pub backlash: Backlash,
    /// True joint angle minus the firmware's angle: the datum's error.
    pub datum_offset_deg: f64,
    /// Datum done.
    pub datumed: bool,
    /// Collision latched.
    pub collision: bool,
    /// Braked.
    pub braked: bool,
    /// Go-to speed, deg/s.
    pub speed_deg_s: f64,
    /// Go-to acceleration, deg/s^2.
    pub accel_deg_s2: f64,
    /// Joint limits, deg.
    pub range_deg: (f64, f64),
}

impl SimAxis {
    /// True gear-output angle at `t`.
    pub fn true_angle(&self, t: f64) -> f64 {
        let mut b = self.backlash;
        if let Some(d) = self.motion.last_direction_before(t) {
            b.moved(d);
        }
        b.output(self.motion.angle_at(t)) + self.datum_offset_deg
    }

    /// Freezes the axis where it is at `t`, keeping the backlash side.
    pub fn halt(&mut self, t: f64) {
        if let Some(d) = self.motion.last_direction_before(t) {
            self.backlash.moved(d);
        }
        self.motion = AxisMotion::Still(self.motion.angle_at(t));
    }
}

/// A stored trajectory: start and waypoints per axis (deg, s).
#[derive(Debug, Clone, PartialEq)]
pub struct StoredTrajectory {
    /// Per axis: start angle and `(s, deg)` points.
    pub axes: [(f64, Vec<(f64, f64)>); 2],
}

/// The virtual positioner.
#[derive(Debug, Clone)]
pub struct VirtualPositioner {
    /// 96-bit MCU unique id.
    pub uid: [u8; 12],
    /// Hardware id matched against firmware images.
    pub hardware_id: u16,
    /// Assigned node id (first boot: `None`).
    pub node: Option<NodeId>,
    /// Running program.
    pub program: Program,
    /// Version of the application in flash.
    pub app_version: FirmwareVersion,
    /// The application image is valid (CRC checked).
    pub app_valid: bool,
    /// Alpha and beta.
    pub axes: [SimAxis; 2],
    /// Stored trajectories.
    pub slots: Vec<Option<StoredTrajectory>>,
    pub(super) assembler: TrajectoryAssembler,
    pub(super) selected_slot: u8,
    pub(super) armed: Option<(u8, Trigger)>,
    pub(super) low_power: bool,
    pub(super) config_unsaved: bool,
    pub(super) config: std::collections::BTreeMap<(u8, u8), i32>,
    pub(super) last_fault: u8,
    pub(super) uid_confirmed: u8,
    pub(super) selected: bool,
    /// Update session of the bootloader.
    pub update: UpdateSession,
    /// Pending program switch `(time, program)` (reboots take time).
    pub(super) reboot_at: Option<(f64, Program)>,
    /// Fault injection: the node stops answering (a dead MCU or a broken transceiver).
    pub mute: bool,
    /// Fault injection: a collision `after_s` into the next move.
    pub collision_after_s: Option<f64>,
    /// Pending collision `(time, axis)`, scheduled at a move start.
    pub(super) collision_at: Option<(f64, usize)>,
    /// Datum speed, deg/s.
    pub datum_speed_deg_s: f64,
    /// Temperature, degC.
    pub temperature_c: i8,
}

/// Frames a node produced in answer to something.
pub type Out = Vec<Frame>;

impl VirtualPositioner {
    /// Sender address of this node's frames.
    pub fn sender(&self) -> Address {
        self.node.map_or(Address::Unassigned, Address::Node)
    }

    /// Whether a request with `address` is for this node.
    pub fn accepts(&self, address: Address) -> bool {
        match (address, self.node) {
            (Address::Unassigned, None) => true,
            (Address::Unassigned, Some(_)) => false,
            (a, Some(n)) => a.reaches(n),
            (_, None) => false,
        }
    }

    pub(super) fn reply(&self, h: &Header, code: ReplyCode, reply: Reply, out: &mut Out) {
        let keep =
            code.is_ok() || matches!(reply, Reply::Rejected(_)) || reply.fits(h.command, code);
        let reply = if keep {
            reply
        } else {
            Reply::Rejected(self.status_at(f64::NAN))
        };
        if let Ok(m) = Message::reply(h.command, self.sender(), h.seq, code, reply) {
            out.push(m.to_frame());
        }
    }

    pub(super) fn reject(&self, t: f64, h: &Header, code: ReplyCode, out: &mut Out) {
        self.reply(h, code, Reply::Rejected(self.status_at(t)), out);
    }

    /// Whether either axis moves at `t`.
    pub fn moving(&self, t: f64) -> bool {
        self.axes.iter().any(|a| a.motion.moving_at(t))
    }

    /// The status bitfield at `t` (`NaN`: state flags only).
    pub fn status_at(&self, t: f64) -> Status {
        let mut s = Status::EMPTY;
        let [a, b] = &self.axes;
        s.set(Status::DATUM_ALPHA, a.datumed);
        s.set(Status::DATUM_BETA, b.datumed);
        s.set(Status::MOVING_ALPHA, a.motion.moving_at(t));
        s.set(Status::MOVING_BETA, b.motion.moving_at(t));
        let sel = self.slots.get(usize::from(self.selected_slot));
        s.set(Status::TRAJECTORY_LOADED, matches!(sel, Some(Some(_))));
        s.set(Status::ARMED, self.armed.is_some());
        s.set(Status::COLLISION_ALPHA, a.collision);
        s.set(Status::COLLISION_BETA, b.collision);
        s.set(Status::BRAKED_ALPHA, a.braked);
        s.set(Status::BRAKED_BETA, b.braked);
        s.set(Status::LOW_POWER, self.low_power);
        s.set(Status::CONFIG_UNSAVED, self.config_unsaved);
        s.set(Status::NODE_ID_ASSIGNED, self.node.is_some());
        s.set(Status::BOOTLOADER, self.program == Program::Bootloader);
        s.set(Status::UPDATE_IN_PROGRESS, self.update.active());
        s
    }

    /// True joint angles `(alpha, beta)` at `t`, deg.
    pub fn true_joints(&self, t: f64) -> (f64, f64) {
        (self.axes[0].true_angle(t), self.axes[1].true_angle(t))
    }

    /// Commanded joint angles at `t`, deg.
    pub fn commanded(&self, t: f64) -> (f64, f64) {
        (
            self.axes[0].motion.angle_at(t),
            self.axes[1].motion.angle_at(t),
        )
    }

    /// Applies pending reboots and collisions up to `t`; returns a collision report if one
    /// happened.
    pub fn advance(&mut self, t: f64, out: &mut Out) {
        if let Some((at, program)) = self.reboot_at
            && t >= at
        {
            self.reboot_at = None;
            self.program = program;
            self.armed = None;
            self.uid_confirmed = 0;
            self.selected = false;
        }
        if let Some((at, axis)) = self.collision_at
            && t >= at
        {
            self.collision_at = None;
            self.collide(at, axis, out);
        }
    }

    /// Time of the next internal event, if any.
    pub fn next_event(&self) -> Option<f64> {
        let a = self.reboot_at.map(|r| r.0);
        let b = self.collision_at.map(|c| c.0);
        match (a, b) {
            (Some(x), Some(y)) => Some(x.min(y)),
            (x, y) => x.or(y),
        }
    }

    fn collide(&mut self, t: f64, axis: usize, out: &mut Out) {
        let Some(ax) = self.axes.get_mut(axis) else {
            return;
        };
        if !ax.motion.moving_at(t) {
            return;
        }
        let angle = ax.motion.angle_at(t);
        // Paper: sustained over-current brakes the axis and raises a fault flag.
        for a in &mut self.axes {
            a.halt(t);
        }
        self.axes[axis].collision = true;
        self.axes[axis].braked = true;
        self.armed = None;
        let axes = if axis == 0 {
            tessera_protocol::Axes::Alpha
        } else {
            tessera_protocol::Axes::Beta
        };
        let report = Reply::Collision {
            axes,
            current_ma: 420,
            angle: JointAngle::from_deg(angle),
        };
        if let Ok(m) = Message::reply(
            CommandCode::CollisionReport,
            self.sender(),
            Seq::default(),
            ReplyCode::Ok,
            report,
        ) {
            out.push(m.to_frame());
        }
    }

    pub(super) fn start_moves(&mut self, t: f64) {
        if let Some(after) = self.collision_after_s.take() {
            let axis = if self.axes[0].motion.moving_at(t + after) {
                0
            } else {
                1
            };
            self.collision_at = Some((t + after, axis));
        }
    }

    pub(super) fn move_refusal(&self, t: f64) -> Option<ReplyCode> {
        let status = self.status_at(t);
        if status.intersects(Status::COLLISION_ALPHA | Status::COLLISION_BETA) {
            Some(ReplyCode::Faulted)
        } else if !(self.axes[0].datumed && self.axes[1].datumed) {
            Some(ReplyCode::NotDatumed)
        } else if self.low_power || self.armed.is_some() || self.moving(t) {
            Some(ReplyCode::WrongState)
        } else if i32::from(self.temperature_c)
            > self.config_value(ConfigKey::OverTemperatureC, 0xFF)
        {
            Some(ReplyCode::OverTemperature)
        } else {
            None
        }
    }

    fn config_value(&self, key: ConfigKey, axis: u8) -> i32 {
        self.config
            .get(&(key.to_u8(), axis))
            .copied()
            .unwrap_or(match key {
                ConfigKey::OverTemperatureC => 70,
                ConfigKey::GearRatioMilli => 337_000,
                ConfigKey::PolePairs => 1,
                ConfigKey::BrownoutMv => 2900,
                _ => 0,
            })
    }

    fn goto(&mut self, t: f64, h: &Header, targets: [Option<f64>; 2], out: &mut Out) {
        if let Some(code) = self.move_refusal(t) {
            return self.reject(t, h, code, out);
        }
        for (ax, target) in self.axes.iter().zip(targets) {
            if let Some(to) = target
                && !(to >= ax.range_deg.0 - 1e-9 && to <= ax.range_deg.1 + 1e-9)
            {
                return self.reject(t, h, ReplyCode::OutOfRange, out);
            }
        }
        for (ax, target) in self.axes.iter_mut().zip(targets) {
            if let Some(to) = target {
                let from = ax.motion.angle_at(t);
                ax.halt(t);
                ax.braked = false;
                ax.motion = AxisMotion::Profile {
                    t0: t,
                    from,
                    to,
                    speed: ax.speed_deg_s,
                    accel: ax.accel_deg_s2,
                };
            }
        }
        self.start_moves(t);
        self.reply(h, ReplyCode::Ok, Reply::Ack, out);
    }

    /// Handles one request addressed to this node at time `t` (seconds).
    pub fn on_request(&mut self, t: f64, h: &Header, req: &Request, out: &mut Out) {
        if self.mute {
            return;
        }
        self.advance(t, out);
        if self.reboot_at.is_some() {
            // Rebooting: the MCU is not listening.
            return;
        }
        if self.on_common_request(t, h, req, out) {
            return;
        }
        if self.program == Program::Bootloader {
            return self.on_bootloader_request(t, h, req, out);
        }
        match *req {
            Request::Stop => {
                for a in &mut self.axes {
                    a.halt(t);
                }
                self.armed = None;
                self.collision_at = None;
                self.reply(h, ReplyCode::Ok, Reply::Ack, out);
            }
            Request::DriveMode { alpha, beta } => {
                for (ax, d) in self.axes.iter_mut().zip([alpha, beta]) {
                    match d {
                        tessera_protocol::AxisDrive::Brake => ax.braked = true,
                        tessera_protocol::AxisDrive::Hold | tessera_protocol::AxisDrive::Off => {
                            ax.braked = false
                        }
                        tessera_protocol::AxisDrive::Keep => {}
                    }
                }
                self.reply(h, ReplyCode::Ok, Reply::Ack, out);
            }
            Request::GoToAbsolute { alpha, beta } => self.goto(
                t,
                h,
                [alpha.map(JointAngle::to_deg), beta.map(JointAngle::to_deg)],
                out,
            ),
            Request::GoToRelative { alpha, beta } => {
                let (a, b) = self.commanded(t);
                let targets = [
                    (alpha.0 != 0).then(|| a + alpha.to_deg()),
                    (beta.0 != 0).then(|| b + beta.to_deg()),
                ];
                self.goto(t, h, targets, out)
            }
            Request::Datum { axes } => self.datum(t, h, axes, out),
            Request::ClearFault { axes } => {
                for (i, ax) in self.axes.iter_mut().enumerate() {
                    if (i == 0 && axes.alpha()) || (i == 1 && axes.beta()) {
                        ax.collision = false;
                        ax.braked = false;
                    }
                }
                self.reply(h, ReplyCode::Ok, Reply::Ack, out);
            }
            Request::GetPosition => {
                let (a, b) = self.commanded(t);
                let r = Reply::Position {
                    alpha: JointAngle::from_deg(a),
                    beta: JointAngle::from_deg(b),
                };
                self.reply(h, ReplyCode::Ok, r, out);
            }
            Request::SetPosition { alpha, beta } => {
                if self.moving(t) {
                    return self.reject(t, h, ReplyCode::WrongState, out);
                }
                for (ax, v) in self.axes.iter_mut().zip([alpha, beta]) {
                    let truth = ax.true_angle(t);
                    ax.motion = AxisMotion::Still(v.to_deg());
                    ax.datum_offset_deg = truth - ax.backlash.output(v.to_deg());
                    ax.datumed = true;
                }
                self.reply(h, ReplyCode::Ok, Reply::Ack, out);
            }
            Request::SetSpeedLimits {
                alpha_speed,
                beta_speed,
                alpha_accel,
                beta_accel,
            } => {
                for (ax, (v, a)) in self
                    .axes
                    .iter_mut()
                    .zip([(alpha_speed, alpha_accel), (beta_speed, beta_accel)])
                {
                    if v.0 != 0 {
                        ax.speed_deg_s = v.to_deg_per_s();
                    }
                    if a.0 != 0 {
                        ax.accel_deg_s2 = a.to_deg_per_s2();
                    }
                }
                self.reply(h, ReplyCode::Ok, Reply::Ack, out);
            }
            Request::SetCurrentLimits { .. } => self.reply(h, ReplyCode::Ok, Reply::Ack, out),
            Request::TrajectoryBegin(b) => {
                if usize::from(b.slot) >= SLOTS {
                    return self.reject(t, h, ReplyCode::BadSlot, out);
                }
                match self.assembler.begin(b) {
                    Ok(()) => self.reply(h, ReplyCode::Ok, Reply::Ack, out),
                    Err(_) => self.reject(t, h, ReplyCode::BadPayload, out),
                }
            }
            Request::TrajectoryData { index, words } => {
                // Not answered; a bad frame shows in the end receipt.
                let _ = self.assembler.data(index, words);
            }
            Request::TrajectoryEnd { crc32 } => self.trajectory_end(t, h, crc32, out),
            Request::SelectSlot { slot } => {
                if matches!(self.slots.get(usize::from(slot)), Some(Some(_))) {
                    self.selected_slot = slot;
                    self.reply(h, ReplyCode::Ok, Reply::Ack, out);
                } else {
                    self.reject(t, h, ReplyCode::BadSlot, out);
                }
            }
            Request::Arm { slot, trigger } => self.arm(t, h, slot, trigger, out),
            Request::Start => {
                if self.armed.is_some() && self.start_armed(t, false) {
                    self.reply(h, ReplyCode::Ok, Reply::Ack, out);
                } else {
                    self.reject(t, h, ReplyCode::WrongState, out);
                }
            }
            Request::ConfigRead { key, axis } => {
                let value = self.config_value(key, axis.to_u8());
                let r = Reply::ConfigValue { key, axis, value };
                self.reply(h, ReplyCode::Ok, r, out);
            }
            Request::ConfigWrite { key, axis, value } => {
                if key.per_axis() == (axis == AxisSel::Node) {
                    return self.reject(t, h, ReplyCode::BadPayload, out);
                }
                if key.validate(value).is_err() {
                    return self.reject(t, h, ReplyCode::OutOfRange, out);
                }
                self.config.insert((key.to_u8(), axis.to_u8()), value);
                self.config_unsaved = true;
                self.reply(h, ReplyCode::Ok, Reply::Ack, out);
            }
            Request::ConfigSave => {
                self.config_unsaved = false;
                self.reply(h, ReplyCode::Ok, Reply::Ack, out);
            }
            Request::LowPowerEnter { .. } => {
                if self.moving(t) {
                    return self.reject(t, h, ReplyCode::WrongState, out);
                }
                self.low_power = true;
                self.reply(h, ReplyCode::Ok, Reply::Ack, out);
            }
            Request::LowPowerLeave => {
                self.low_power = false;
                self.reply(h, ReplyCode::Ok, Reply::Ack, out);
            }
            Request::Telemetry => {
                let current = |ax: &SimAxis| if ax.motion.moving_at(t) { 150 } else { 40 };
                let lp = self.low_power;
                let r = Reply::Telemetry(Telemetry {
                    current_alpha_ma: if lp { 0 } else { current(&self.axes[0]) },
                    current_beta_ma: if lp { 0 } else { current(&self.axes[1]) },
                    supply_mv: 3300,
                    mcu_temp_c: self.temperature_c,
                    driver_temp_c: self.temperature_c.saturating_add(3),
                });
                self.reply(h, ReplyCode::Ok, r, out);
            }
            _ => self.reject(t, h, ReplyCode::UnknownCommand, out),
        }
    }

    fn datum(&mut self, t: f64, h: &Header, axes: tessera_protocol::Axes, out: &mut Out) {
        if self.low_power || self.moving(t) || self.armed.is_some() {
            return self.reject(t, h, ReplyCode::WrongState, out);
        }
        for (i, ax) in self.axes.iter_mut().enumerate() {
            if (i == 0 && axes.alpha()) || (i == 1 && axes.beta()) {
                // Drive toward the hard stop (joint zero) at datum speed; the new zero carries
                // the datum's error, drawn by the segment when the node was built
                // (`datum_offset_deg` keeps its value: repeatability is the segment's model).
                let from = ax.motion.angle_at(t);
                ax.motion = AxisMotion::Profile {
                    t0: t,
                    from,
                    to: 0.0,
                    speed: self.datum_speed_deg_s,
                    accel: ax.accel_deg_s2,
                };
                ax.backlash.moved(-1.0);
                ax.datumed = true;
            }
        }
        self.reply(h, ReplyCode::Ok, Reply::Ack, out);
    }
}
