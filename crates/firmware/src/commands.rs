//! The application's commands as state transitions, independent of their wire form: each
//! checks the state first and returns the protocol's [`ReplyCode`] when it refuses. All the
//! safety rules (datum before moves, no upload while moving, faults, temperature, low power)
//! live here, in one place.

use tessera_protocol::msg::types::{Axes, AxisDrive, ConfigKey, LowPowerMode, Trigger};
use tessera_protocol::trajectory::{EndOutcome, TrajectoryAssembler, TrajectoryBegin};
use tessera_protocol::{ReplyCode, Status};

use crate::axis::Motion;
use crate::config::{Config, Modulation};
use crate::flash::Flash;
use crate::hw::{Axis, BridgeMode, Hardware, TickRate};
use crate::layout::TRAJECTORY_SLOTS;
use crate::persist::{self, Persistence};
use crate::playback::{AxisPlayback, Trajectory};
use crate::positioner::{PlaybackState, Positioner};
use crate::record_log::LogError;

/// The trajectory held by a completed upload.
pub fn assembled(up: &TrajectoryAssembler) -> Trajectory {
    let begin = up.header().unwrap_or_default();
    let mut t = Trajectory {
        begin,
        ..Trajectory::default()
    };
    let steps = up.steps(0).chain(up.steps(1));
    for (w, s) in t.words.iter_mut().zip(steps) {
        *w = s.pack();
    }
    t
}

/// Writes the whole configuration (three records).
pub(crate) fn save_config<F: Flash + ?Sized>(
    p: &mut Persistence,
    flash: &mut F,
    c: &Config,
) -> Result<(), LogError> {
    let mut f = flash;
    p.save_config_record(
        &mut f,
        persist::key::AXIS_ALPHA,
        &persist::encode_axis(&c.axes[0]),
    )?;
    p.save_config_record(
        &mut f,
        persist::key::AXIS_BETA,
        &persist::encode_axis(&c.axes[1]),
    )?;
    p.save_config_record(&mut f, persist::key::NODE, &persist::encode_node(&c.node))
}

fn axes_of(axes: Axes) -> [bool; 2] {
    [axes.alpha(), axes.beta()]
}

impl Positioner {
    /// The status bitfield.
    pub fn status(&self) -> Status {
        let mut s = Status::EMPTY;
        let [a, b] = &self.axes;
        let f = &self.flags;
        for (flag, on) in [
            (Status::DATUM_ALPHA, a.datumed),
            (Status::DATUM_BETA, b.datumed),
            (Status::MOVING_ALPHA, a.is_moving()),
            (Status::MOVING_BETA, b.is_moving()),
            (
                Status::TRAJECTORY_LOADED,
                self.stored_slots & (1u64 << (self.selected_slot & 63)) != 0,
            ),
            (
                Status::ARMED,
                matches!(self.playback.state, PlaybackState::Armed(_)),
            ),
            (Status::COLLISION_ALPHA, a.collision),
            (Status::COLLISION_BETA, b.collision),
            (Status::DATUM_FAULT_ALPHA, a.datum_failed),
            (Status::DATUM_FAULT_BETA, b.datum_failed),
            (Status::OVER_TEMPERATURE, f.over_temperature),
            (Status::UNDERVOLTAGE, f.undervoltage),
            (Status::FLASH_FAULT, f.flash_fault),
            (Status::LOW_POWER, self.low_power.is_some()),
            (Status::POSITION_RESTORED, f.position_restored),
            (Status::WATCHDOG_RESET, f.watchdog_reset),
            (Status::BRAKED_ALPHA, a.bridge == BridgeMode::Brake),
            (Status::BRAKED_BETA, b.bridge == BridgeMode::Brake),
            (Status::CONFIG_UNSAVED, f.config_unsaved),
            (Status::NODE_ID_ASSIGNED, self.node.id.is_some()),
            (
                Status::DATUM_RUNNING,
                matches!(a.motion, Motion::Datum { .. })
                    || matches!(b.motion, Motion::Datum { .. }),
            ),
            (Status::TICK_OVERRUN, f.tick_overrun),
            (
                Status::POSITION_UNCERTAIN,
                a.position_uncertain || b.position_uncertain,
            ),
        ] {
            s.set(flag, on);
        }
        s
    }

    /// An axis moves or a trajectory plays (an armed one does not count).
    fn busy(&self) -> bool {
        self.axes.iter().any(|a| a.is_moving())
            || matches!(self.playback.state, PlaybackState::Running { .. })
    }

    /// Why axis `i` may not move, if it may not.
    fn move_refusal(&self, i: usize) -> Option<ReplyCode> {
        let a = self.axes.get(i)?;
        if self.flags.over_temperature {
            Some(ReplyCode::OverTemperature)
        } else if a.collision || a.datum_failed {
            Some(ReplyCode::Faulted)
        } else if !a.datumed {
            Some(ReplyCode::NotDatumed)
        } else if self.low_power.is_some() {
            Some(ReplyCode::WrongState)
        } else {
            None
        }
    }

    /// Stop: abort moves, datums and playback at once; hold the rotors where commanded.
    pub fn cmd_stop(&mut self) {
        self.abort_playback();
        for a in &mut self.axes {
            if a.is_moving() {
                a.stop();
                self.pending.position = true;
            }
        }
    }

    /// Go to absolute targets (`None` leaves an axis).
    pub fn cmd_goto(&mut self, targets: [Option<i32>; 2]) -> Result<(), ReplyCode> {
        for (((t, a), c), i) in targets
            .iter()
            .zip(&self.axes)
            .zip(&self.config.axes)
            .zip(0..)
        {
            let Some(t) = t else { continue };
            if let Some(r) = self.move_refusal(i) {
                return Err(r);
            }
            if a.motion == Motion::Trajectory || matches!(a.motion, Motion::Datum { .. }) {
                return Err(ReplyCode::WrongState);
            }
            if *t < c.joint_min || *t > c.joint_max {
                return Err(ReplyCode::OutOfRange);
            }
        }
        for ((t, a), c) in targets.iter().zip(&mut self.axes).zip(&self.config.axes) {
            if let Some(t) = t {
                a.start_move(c, *t as f32);
            }
        }
        Ok(())
    }

    /// Go by increments (FVC corrections) from the commanded angles.
    pub fn cmd_goto_relative(&mut self, delta: [i32; 2]) -> Result<(), ReplyCode> {
        let mut t = [None, None];
        for ((slot, d), a) in t.iter_mut().zip(delta).zip(&self.axes) {
            if d != 0 {
                *slot = Some(crate::positioner::round_units(a.position).saturating_add(d));
            }
        }
        self.cmd_goto(t)
    }

    /// Datum the chosen axes.
    pub fn cmd_datum(&mut self, axes: Axes) -> Result<(), ReplyCode> {
        let sel = axes_of(axes);
        for (a, _) in self.axes.iter().zip(sel).filter(|(_, s)| *s) {
            if self.flags.over_temperature {
                return Err(ReplyCode::OverTemperature);
            }
            if a.collision {
                return Err(ReplyCode::Faulted);
            }
            if a.is_moving()
                || self.low_power.is_some()
                || self.playback.state != PlaybackState::Idle
            {
                return Err(ReplyCode::WrongState);
            }
        }
        for ((a, c), _) in self
            .axes
            .iter_mut()
            .zip(&self.config.axes)
            .zip(sel)
            .filter(|(_, s)| *s)
        {
            a.start_datum(c);
        }
        Ok(())
    }

    /// Clear latched collision and datum faults; the bridge of a braked axis stays braked
    /// until a drive-mode or move command.
    pub fn cmd_clear_fault(&mut self, axes: Axes) {
        let sel = axes_of(axes);
        for (a, _) in self.axes.iter_mut().zip(sel).filter(|(_, s)| *s) {
            a.collision = false;
            a.datum_failed = false;
        }
        self.flags.watchdog_reset = false;
        self.flags.undervoltage = false;
        self.flags.tick_overrun = false;
        self.flags.flash_fault = false;
        self.last_fault = 0;
    }

    /// Set the bridge mode of each axis.
    pub fn cmd_drive_mode(&mut self, modes: [AxisDrive; 2]) -> Result<(), ReplyCode> {
        for (i, m) in modes.iter().enumerate() {
            let Some(a) = self.axes.get(i) else { continue };
            let engage = matches!(m, AxisDrive::Hold);
            if engage && a.collision {
                return Err(ReplyCode::Faulted);
            }
            if !matches!(m, AxisDrive::Keep) && a.is_moving() {
                return Err(ReplyCode::WrongState);
            }
        }
        for (i, m) in modes.iter().enumerate() {
            if let Some(a) = self.axes.get_mut(i) {
                match m {
                    AxisDrive::Keep => {}
                    AxisDrive::Hold => a.set_bridge(BridgeMode::Driving),
                    AxisDrive::Brake => a.set_bridge(BridgeMode::Brake),
                    AxisDrive::Off => a.set_bridge(BridgeMode::Off),
                }
            }
        }
        Ok(())
    }

    /// Declare the current joint angles (re-zero without a datum): both axes count as datumed.
    pub fn cmd_set_position(&mut self, angles: [i32; 2]) -> Result<(), ReplyCode> {
        if self.busy() {
            return Err(ReplyCode::WrongState);
        }
        for (a, v) in self.axes.iter_mut().zip(angles) {
            a.position = v as f32;
            a.datumed = true;
            a.position_uncertain = false;
        }
        self.pending.position = true;
        self.pending.calibration = true;
        Ok(())
    }

    /// Arm a stored slot for `trigger`. The axes must stand at the trajectory's start angles.
    pub fn cmd_arm<F: Flash + ?Sized>(
        &mut self,
        flash: &mut F,
        slot: u8,
        trigger: Trigger,
    ) -> Result<(), ReplyCode> {
        if slot >= TRAJECTORY_SLOTS {
            return Err(ReplyCode::BadSlot);
        }
        if self.busy() {
            return Err(ReplyCode::WrongState);
        }
        let traj =
            if self.pending.trajectory && self.upload.header().is_some_and(|b| b.slot == slot) {
                assembled(&self.upload)
            } else {
                self.persistence
                    .and_then(|p| p.load_trajectory(flash, slot))
                    .ok_or(ReplyCode::BadSlot)?
            };
        for ((a, c), i) in self.axes.iter().zip(&self.config.axes).zip(0..) {
            if traj.steps(i) == 0 {
                continue;
            }
            if let Some(r) = self.move_refusal(i) {
                return Err(r);
            }
            if (a.position - traj.start(i) as f32).abs() > 1.0 {
                return Err(ReplyCode::WrongState);
            }
            let end = traj.end_angle(i);
            if end < c.joint_min || end > c.joint_max {
                return Err(ReplyCode::OutOfRange);
            }
        }
        self.playback.axes = [AxisPlayback::new(&traj, 0), AxisPlayback::new(&traj, 1)];
        self.playback.traj = traj;
        self.playback.state = PlaybackState::Armed(trigger);
        self.selected_slot = slot;
        Ok(())
    }

    /// Start the armed trajectory now (broadcast start).
    pub fn cmd_start<H: Hardware>(&mut self, hw: &mut H) -> Result<(), ReplyCode> {
        match self.playback.state {
            PlaybackState::Armed(Trigger::StartCommand | Trigger::Either) => {
                self.start_playback(hw.now_us());
                Ok(())
            }
            _ => Err(ReplyCode::WrongState),
        }
    }

    /// Begin an upload.
    pub fn cmd_trajectory_begin(&mut self, begin: TrajectoryBegin) -> Result<(), ReplyCode> {
        if begin.slot >= TRAJECTORY_SLOTS {
            return Err(ReplyCode::BadSlot);
        }
        if self.busy() || self.pending.trajectory {
            return Err(if self.pending.trajectory {
                ReplyCode::Busy
            } else {
                ReplyCode::WrongState
            });
        }
        self.upload.begin(begin).map_err(|_| ReplyCode::BadPayload)
    }

    /// End an upload: on success the slot is stored from the main loop.
    pub fn cmd_trajectory_end(&mut self, crc32: u32) -> Result<(), ReplyCode> {
        match self.upload.end(crc32) {
            EndOutcome::Complete => {
                self.pending.trajectory = true;
                Ok(())
            }
            EndOutcome::Incomplete => Err(ReplyCode::Incomplete),
            EndOutcome::ChecksumMismatch => Err(ReplyCode::ChecksumMismatch),
            EndOutcome::NoBegin => Err(ReplyCode::WrongState),
        }
    }

    /// Enter the static low-power mode.
    pub fn cmd_low_power<H: Hardware>(
        &mut self,
        hw: &mut H,
        mode: LowPowerMode,
        divider: u8,
    ) -> Result<(), ReplyCode> {
        if self.busy() {
            return Err(ReplyCode::WrongState);
        }
        for ((a, c), axis) in self.axes.iter_mut().zip(&self.config.axes).zip(Axis::BOTH) {
            match mode {
                LowPowerMode::OutputsOff => a.set_bridge(BridgeMode::Off),
                LowPowerMode::Hold if a.bridge == BridgeMode::Driving || a.collision => {}
                LowPowerMode::Hold => a.set_bridge(BridgeMode::Driving),
            }
            // Apply it now: the tick, which otherwise writes the bridge, may be stopped from
            // here on (a stopped tick left the bridges driving the hold vector).
            a.output(hw, axis, c);
        }
        self.low_power = Some(mode);
        self.last_tick_us = None;
        hw.set_tick_rate(if divider == 0 {
            TickRate::Stopped
        } else {
            TickRate::Slowed(u16::from(divider) + 1)
        });
        Ok(())
    }

    /// Leave the low-power mode (the axes keep their bridge mode; `drive_mode` re-engages).
    pub fn cmd_low_power_leave<H: Hardware>(&mut self, hw: &mut H) {
        self.wake(hw);
    }

    /// Reads one configuration value in its wire unit.
    pub fn config_read(&self, key: ConfigKey, axis: Option<usize>) -> Result<i32, ReplyCode> {
        let n = &self.config.node;
        if !key.per_axis() {
            return Ok(match key {
                ConfigKey::OverTemperatureC => i32::from(n.over_temperature_decic / 10),
                ConfigKey::LowPowerTickDivider => i32::from(n.low_power_tick_divider),
                ConfigKey::BrownoutMv => i32::from(n.brownout_mv),
                ConfigKey::CurrentFilterShift => i32::from(n.current_filter_shift),
                _ => i32::from(n.boot_window_ms),
            });
        }
        let i = axis.ok_or(ReplyCode::BadPayload)?;
        let c = self.config.axes.get(i).ok_or(ReplyCode::BadPayload)?;
        let round = |x: f32| {
            if x >= 0.0 {
                (x + 0.5) as i32
            } else {
                (x - 0.5) as i32
            }
        };
        Ok(match key {
            ConfigKey::GearRatioMilli => round(c.gear_ratio * 1000.0),
            ConfigKey::PolePairs => i32::from(c.pole_pairs),
            ConfigKey::PhaseResistanceMilliohm => round(c.phase_resistance_ohm * 1000.0),
            ConfigKey::DriveCurrentMa => i32::from(c.drive_current_ma),
            ConfigKey::HoldCurrentMa => i32::from(c.hold_current_ma),
            ConfigKey::MaxSpeed => round(c.max_speed_deg_s * 100.0),
            ConfigKey::MaxAccel => round(c.max_accel_deg_s2 * 10.0),
            ConfigKey::CollisionThresholdMa => i32::from(c.collision_threshold_ma),
            ConfigKey::CollisionTicks => i32::from(c.collision_ticks),
            ConfigKey::DatumCurrentMa => i32::from(c.datum_current_ma),
            ConfigKey::DatumSpeed => round(c.datum_speed_deg_s * 100.0),
            ConfigKey::DatumThresholdMa => i32::from(c.datum_threshold_ma),
            ConfigKey::DatumTravel => c.datum_travel,
            ConfigKey::AlphaHs0 => round(self.axes.get(i).map_or(0.0, |a| a.hs0.to_deg()) * 100.0),
            ConfigKey::JointMin => c.joint_min,
            ConfigKey::JointMax => c.joint_max,
            ConfigKey::Modulation => c.modulation as i32,
            ConfigKey::Backlash => c.backlash,
            ConfigKey::DatumPeakLead => round(c.datum_peak_lead_deg * 100.0),
            ConfigKey::DatumBackoff => c.datum_backoff,
            ConfigKey::CurrentScaleUaPerCount => round(n.current_ma_per_code * 1000.0),
            ConfigKey::CurrentOffsetCounts => i32::from(n.current_offset_codes),
            _ => return Err(ReplyCode::BadPayload),
        })
    }

    /// Writes one configuration value (RAM; `config_save` persists it). Validated before use.
    pub fn config_write(
        &mut self,
        key: ConfigKey,
        axis: Option<usize>,
        v: i32,
    ) -> Result<(), ReplyCode> {
        if self.busy() {
            return Err(ReplyCode::WrongState);
        }
        // The protocol states each key's range once; the host checks it before sending.
        key.validate(v).map_err(|_| ReplyCode::OutOfRange)?;
        let mut cfg = self.config;
        let u16v = || u16::try_from(v).map_err(|_| ReplyCode::OutOfRange);
        if key.per_axis() {
            let i = axis.ok_or(ReplyCode::BadPayload)?;
            let c = cfg.axes.get_mut(i).ok_or(ReplyCode::BadPayload)?;
            match key {
                ConfigKey::GearRatioMilli => c.gear_ratio = v as f32 / 1000.0,
                ConfigKey::PolePairs => {
                    c.pole_pairs = u8::try_from(v).map_err(|_| ReplyCode::OutOfRange)?
                }
                ConfigKey::PhaseResistanceMilliohm => c.phase_resistance_ohm = v as f32 / 1000.0,
                ConfigKey::DriveCurrentMa => c.drive_current_ma = u16v()?,
                ConfigKey::HoldCurrentMa => c.hold_current_ma = u16v()?,
                ConfigKey::MaxSpeed => c.max_speed_deg_s = v as f32 / 100.0,
                ConfigKey::MaxAccel => c.max_accel_deg_s2 = v as f32 / 10.0,
                ConfigKey::CollisionThresholdMa => c.collision_threshold_ma = u16v()?,
                ConfigKey::CollisionTicks => c.collision_ticks = u16v()?,
                ConfigKey::DatumCurrentMa => c.datum_current_ma = u16v()?,
                ConfigKey::DatumSpeed => c.datum_speed_deg_s = v as f32 / 100.0,
                ConfigKey::DatumThresholdMa => c.datum_threshold_ma = u16v()?,
                ConfigKey::DatumTravel => c.datum_travel = v,
                ConfigKey::JointMin => c.joint_min = v,
                ConfigKey::JointMax => c.joint_max = v,
                ConfigKey::Backlash => c.backlash = v,
                ConfigKey::DatumPeakLead => c.datum_peak_lead_deg = v as f32 / 100.0,
                ConfigKey::DatumBackoff => c.datum_backoff = v,
                ConfigKey::Modulation => {
                    c.modulation = match v {
                        0 => Modulation::SpaceVector,
                        1 => Modulation::Sinusoidal,
                        _ => return Err(ReplyCode::OutOfRange),
                    }
                }
                ConfigKey::CurrentScaleUaPerCount => {
                    cfg.node.current_ma_per_code = v as f32 / 1000.0
                }
                ConfigKey::CurrentOffsetCounts => {
                    cfg.node.current_offset_codes =
                        i16::try_from(v).map_err(|_| ReplyCode::OutOfRange)?
                }
                ConfigKey::AlphaHs0 => {
                    // Calibration, not configuration: set directly and saved with the datum state.
                    let a = self.axes.get_mut(i).ok_or(ReplyCode::BadPayload)?;
                    a.hs0 = crate::units::ElecAngle::from_deg(v as f32 / 100.0);
                    self.pending.calibration = true;
                    return Ok(());
                }
                _ => return Err(ReplyCode::BadPayload),
            }
        } else {
            let n = &mut cfg.node;
            match key {
                ConfigKey::OverTemperatureC => {
                    n.over_temperature_decic =
                        i16::try_from(v * 10).map_err(|_| ReplyCode::OutOfRange)?
                }
                ConfigKey::LowPowerTickDivider => {
                    n.low_power_tick_divider = u8::try_from(v).map_err(|_| ReplyCode::OutOfRange)?
                }
                ConfigKey::BrownoutMv => n.brownout_mv = u16v()?,
                ConfigKey::BootWindowMs => n.boot_window_ms = u16v()?,
                ConfigKey::CurrentFilterShift => {
                    n.current_filter_shift = u8::try_from(v).map_err(|_| ReplyCode::OutOfRange)?
                }
                _ => return Err(ReplyCode::BadPayload),
            }
        }
        self.apply_config(cfg)
    }

    /// Replaces the configuration after validating it.
    pub fn apply_config(&mut self, cfg: Config) -> Result<(), ReplyCode> {
        cfg.validate().map_err(|_| ReplyCode::OutOfRange)?;
        self.config = cfg;
        for (a, c) in self.axes.iter_mut().zip(&self.config.axes) {
            a.configure(c, &self.config.node);
        }
        self.flags.config_unsaved = true;
        Ok(())
    }
}
