//! One simulated STM32G4: the firmware's hardware traits implemented on the twin's physics,
//! sensing chain, flash, clock, watchdog and CAN mailboxes, and the unmodified
//! [`tessera_firmware::Positioner`] running on it.
//!
//! Timing follows the contract of [`tessera_firmware::hw`]: duties written during tick `k`
//! drive the bridge for the ten PWM periods until tick `k + 1`, whose ADC read returns the CDS
//! pair taken in the last of those periods. Flash operations stall the CPU (single bank): while
//! the CPU is stalled the tick interrupt cannot run (the tick is lost, as on the chip) and CAN
//! frames wait in the 3-element receive FIFO (a fourth is lost).

use tessera_firmware::Positioner;
use tessera_firmware::boot::status::{Activity, BootRecord, ImageStamp, StatusLog};
use tessera_firmware::boot::{BootAction, BootConfig, BootControl, Bootloader};
use tessera_firmware::config::{AxisConfig, Config};
use tessera_firmware::flash::{Flash, FlashError};
use tessera_firmware::hw::{
    Axis, BridgeMode, CanTx, CanTxError, CdsSample, Clock, CurrentAdc, Monitors, PhaseDuties,
    PhasePwm, ResetCause, System, TickRate, Watchdog,
};
use tessera_firmware::layout::APPLICATION_DATA;
use tessera_firmware::layout::{APPLICATION, PAGE_COUNT, PageRange};
use tessera_firmware::units::ANGLE_UNITS_PER_DEG;
use tessera_protocol::image::TESSERA_G431_HARDWARE_ID;
use tessera_protocol::{Frame, NodeId};

use crate::axis::{AxisModel, JointLoad, TickOutput};
use crate::can::{ErrorCounters, Pending};
use crate::cpu::{Cpu, CpuCost, TickLoad, TickSlot};
use crate::electrical::BridgeDrive;
use crate::flash::McuFlash;
use crate::params::AxisParams;
use crate::sensing::{SensingChain, SensingParams};

/// FDCAN transmit buffers (STM32G4: 3-element TX FIFO/queue, RM0440 44.3).
pub const TX_DEPTH: usize = 3;
/// FDCAN receive FIFO 0 elements (RM0440: 3 per FIFO).
pub const RX_DEPTH: usize = 3;
/// Independent watchdog timeout, microseconds (firmware hw docs: 50 ms suggested).
pub const WATCHDOG_TIMEOUT_US: u64 = 50_000;
/// Control tick period, microseconds.
pub const TICK_US: u64 = 500;

/// The hardware side of one MCU, as the firmware sees it through its traits.
#[derive(Debug, Clone)]
pub struct McuHw {
    /// Bridge mode per axis as last commanded.
    pub bridge: [BridgeMode; 2],
    /// Last duties written per axis.
    pub duties: [PhaseDuties; 2],
    /// CDS pairs of the tick that just ended.
    pub adc: [CdsSample; 2],
    /// Transmit mailboxes.
    pub tx: Vec<Pending>,
    /// Frames refused because the mailboxes were full.
    pub tx_full: u64,
    /// Virtual time, microseconds.
    pub now_us: u64,
    /// Requested tick rate.
    pub tick_rate: TickRate,
    /// Supply, millivolts.
    pub vdd_mv: u16,
    /// Driver temperature, 0.1 degC.
    pub driver_temp_decic: i16,
    /// MCU temperature, 0.1 degC.
    pub mcu_temp_decic: i16,
    /// Last watchdog feed, microseconds.
    pub last_feed_us: u64,
    /// Why the MCU last reset.
    pub reset_cause: ResetCause,
    /// 96-bit unique id.
    pub uid: [u8; 12],
    /// The firmware asked to reboot into the bootloader.
    pub bootloader_requested: bool,
    /// Flash (kept across power cycles).
    pub flash: McuFlash,
    /// The application's boot request (`TAMP_BKP0R`: survives a system reset, not a power loss).
    pub boot_request: bool,
    /// Frames the running handler transmits are queued at its end, ns (0: at `now_us`).
    pub tx_at_ns: u64,
}

impl McuHw {
    fn new(uid: [u8; 12]) -> Self {
        Self {
            bridge: [BridgeMode::Brake; 2],
            duties: [PhaseDuties::default(); 2],
            adc: [CdsSample::default(); 2],
            tx: Vec::with_capacity(TX_DEPTH),
            tx_full: 0,
            now_us: 0,
            tick_rate: TickRate::Normal,
            vdd_mv: 3300,
            driver_temp_decic: 250,
            mcu_temp_decic: 250,
            last_feed_us: 0,
            reset_cause: ResetCause::PowerOn,
            uid,
            bootloader_requested: false,
            flash: McuFlash::new(APPLICATION_DATA),
            boot_request: false,
            tx_at_ns: 0,
        }
    }

    /// What the bridge of `axis` applies until the next tick.
    pub fn drive(&self, axis: usize) -> BridgeDrive {
        match self.bridge.get(axis).copied().unwrap_or(BridgeMode::Brake) {
            BridgeMode::Brake => BridgeDrive::Brake,
            BridgeMode::Off => BridgeDrive::Off,
            BridgeMode::Driving => {
                let d = self.duties.get(axis).copied().unwrap_or_default();
                BridgeDrive::Pwm {
                    duty: d.duty.map(|x| f64::from(x.fraction())),
                    signal_at: f64::from(d.signal_at.fraction()),
                }
            }
        }
    }
}

impl PhasePwm for McuHw {
    fn set_duties(&mut self, axis: Axis, duties: PhaseDuties) {
        if let (Some(d), Some(b)) = (
            self.duties.get_mut(axis.index()),
            self.bridge.get_mut(axis.index()),
        ) {
            *d = duties;
            *b = BridgeMode::Driving;
        }
    }
    fn brake(&mut self, axis: Axis) {
        if let Some(b) = self.bridge.get_mut(axis.index()) {
            *b = BridgeMode::Brake;
        }
    }
    fn outputs_off(&mut self, axis: Axis) {
        if let Some(b) = self.bridge.get_mut(axis.index()) {
            *b = BridgeMode::Off;
        }
    }
}

impl CurrentAdc for McuHw {
    fn dc_link(&mut self, axis: Axis) -> CdsSample {
        self.adc.get(axis.index()).copied().unwrap_or_default()
    }
}

impl CanTx for McuHw {
    fn transmit(&mut self, frame: &Frame) -> Result<(), CanTxError> {
        if self.tx.len() >= TX_DEPTH {
            self.tx_full += 1;
            return Err(CanTxError::QueueFull);
        }
        self.tx.push(Pending {
            frame: *frame,
            queued_at_ns: self.tx_at_ns.max(self.now_us * 1000),
        });
        Ok(())
    }
}

impl Monitors for McuHw {
    fn vdd_mv(&mut self) -> u16 {
        self.vdd_mv
    }
    fn driver_temperature_decic(&mut self) -> i16 {
        self.driver_temp_decic
    }
    fn mcu_temperature_decic(&mut self) -> i16 {
        self.mcu_temp_decic
    }
}

impl Watchdog for McuHw {
    fn feed(&mut self) {
        self.last_feed_us = self.now_us;
    }
}

impl Clock for McuHw {
    fn now_us(&self) -> u32 {
        self.now_us as u32
    }
    fn set_tick_rate(&mut self, rate: TickRate) {
        self.tick_rate = rate;
    }
}

impl System for McuHw {
    fn unique_id(&self) -> [u8; 12] {
        self.uid
    }
    fn hardware_id(&self) -> u16 {
        TESSERA_G431_HARDWARE_ID
    }
    fn reset_cause(&self) -> ResetCause {
        self.reset_cause
    }
    fn request_bootloader(&mut self) {
        self.bootloader_requested = true;
    }
}

impl BootControl for McuHw {
    fn take_boot_request(&mut self) -> bool {
        std::mem::take(&mut self.boot_request)
    }
}

impl Flash for McuHw {
    fn read(&mut self, offset: u32, buf: &mut [u8]) -> Result<(), FlashError> {
        self.flash.read(offset, buf)
    }
    fn erase_page(&mut self, page: u16) -> Result<(), FlashError> {
        self.flash.erase_page(page)
    }
    fn program(&mut self, offset: u32, double_word: [u8; 8]) -> Result<(), FlashError> {
        self.flash.program(offset, double_word)
    }
}

/// Whether the MCU executes code.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunState {
    /// Unpowered (Vdd below the brown-out reset).
    Off,
    /// Running the application.
    Running,
    /// Injected fault: the CPU executes nothing (a stalled control loop) until reset.
    Hung,
}

/// The program the CPU runs.
#[derive(Debug, Clone)]
pub enum Program {
    /// The bootloader (boot window, or update mode).
    Bootloader(Box<Bootloader>),
    /// The application.
    Application,
}

/// Pages the bootloader may write: everything but itself.
pub const BOOTLOADER_WRITABLE: PageRange = PageRange {
    first: APPLICATION.first,
    count: PAGE_COUNT - APPLICATION.first,
};

/// The application image the twin's factory programs: a 64-byte header for this layout's
/// application slot and the Tessera board's hardware id, then `body_len` deterministic bytes (the twin runs
/// the firmware as Rust, so the body only has to verify, not execute).
pub fn factory_image(body_len: usize) -> Vec<u8> {
    let body: Vec<u8> = (0..body_len)
        .map(|i| (i.wrapping_mul(31) ^ (i >> 7)) as u8)
        .collect();
    let header = tessera_firmware::boot::mock::image_header(
        &body,
        TESSERA_G431_HARDWARE_ID,
        tessera_firmware::can::FIRMWARE_VERSION,
    );
    let mut image = header.to_vec();
    image.extend_from_slice(&body);
    image
}

/// Counters of one MCU.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct McuStats {
    /// Control ticks executed.
    pub ticks: u64,
    /// Ticks lost while the CPU was stalled by flash.
    pub missed_ticks: u64,
    /// CAN frames handled.
    pub frames_handled: u64,
    /// Frames lost to a full receive FIFO.
    pub rx_overflows: u64,
    /// Watchdog resets.
    pub watchdog_resets: u64,
    /// Power-on boots.
    pub power_ons: u64,
}

/// One MCU with its two axes.
#[derive(Debug, Clone)]
pub struct Mcu {
    /// The firmware.
    pub fw: Positioner,
    /// Its hardware.
    pub hw: McuHw,
    /// The physical axes (alpha, beta).
    pub axes: [AxisModel; 2],
    /// Their sensing chains.
    pub sensing: [SensingChain; 2],
    /// External (neighbour) loads applied at the next tick. A [`crate::FocalPlane`] owns them
    /// while it advances: every tick it clears the loads it set the tick before and writes the
    /// contact model's new ones.
    pub loads: [JointLoad; 2],
    /// Last tick's physics, per axis.
    pub last_output: [TickOutput; 2],
    /// Execution state.
    pub run: RunState,
    /// Counters.
    pub stats: McuStats,
    /// The program running.
    pub program: Program,
    /// Fault-confinement counters of the MCU's FDCAN controller (reset with the MCU).
    pub can: ErrorCounters,
    /// The CPU's timeline and the cost of the application's interrupts.
    pub cpu: Cpu,
    rx: Vec<Frame>,
    pending_id: Option<NodeId>,
    factory: Config,
    tick_count: u64,
}

/// The firmware's factory configuration for a board built with the `nominal` parts: the
/// firmware's own defaults with the part numbers' catalogue values (gear ratio, pole pairs,
/// phase resistance, joint range of the nominal stops) written in, as a factory programs every
/// board of one build alike. It never sees a robot's true part ([`McuParts::axes`]): the
/// spread between the two is what the host has to find out.
pub fn factory_config(nominal: &[AxisParams; 2]) -> Config {
    let mut cfg = Config::default();
    for (c, p) in cfg.axes.iter_mut().zip(nominal.iter()) {
        *c = factory_axis_config(p, *c);
    }
    cfg.node.motor_rail_v = nominal[0].drive.rail_v as f32;
    cfg
}

/// The firmware configuration of a nominal twin axis (the catalogue part).
pub fn factory_axis_config(nominal: &AxisParams, base: AxisConfig) -> AxisConfig {
    let units = |deg: f64| (deg * f64::from(ANGLE_UNITS_PER_DEG)).round() as i32;
    AxisConfig {
        gear_ratio: nominal.gear.ratio as f32,
        pole_pairs: nominal.motor.pole_pairs.min(255) as u8,
        phase_resistance_ohm: nominal.motor.phase_resistance_ohm as f32,
        joint_max: units(nominal.joint.stop_max_deg - 2.0).max(base.joint_min + 1),
        ..base
    }
}

/// What one MCU is built from: its robot's true parts and the factory configuration its
/// flash is delivered with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct McuParts {
    /// The robot's true (alpha, beta) physics.
    pub axes: [AxisParams; 2],
    /// Its current-sense chain.
    pub sensing: SensingParams,
    /// The firmware's factory configuration ([`factory_config`] of the nominal parts).
    pub factory: Config,
    /// What its CPU's interrupts cost.
    pub cpu: CpuCost,
}

impl Mcu {
    /// A powered-off MCU with erased flash, axes at `joints_deg` and true rotor offsets
    /// `offsets_rad`; `seed` feeds its sensing noise.
    pub fn new(
        uid: [u8; 12],
        parts: McuParts,
        joints_deg: [f64; 2],
        offsets_rad: [f64; 2],
        seed: u64,
    ) -> Self {
        let McuParts {
            axes: params,
            sensing,
            factory: cfg,
            ..
        } = parts;
        Self {
            fw: Positioner::new(cfg),
            hw: McuHw::new(uid),
            axes: [
                AxisModel::new(params[0], joints_deg[0], offsets_rad[0]),
                AxisModel::new(params[1], joints_deg[1], offsets_rad[1]),
            ],
            sensing: [
                SensingChain::new(sensing, seed.wrapping_mul(2)),
                SensingChain::new(sensing, seed.wrapping_mul(2).wrapping_add(1)),
            ],
            loads: [JointLoad::default(); 2],
            last_output: [TickOutput::default(); 2],
            run: RunState::Off,
            stats: McuStats::default(),
            program: Program::Application,
            can: ErrorCounters::default(),
            cpu: Cpu::new(parts.cpu),
            rx: Vec::with_capacity(RX_DEPTH),
            pending_id: None,
            factory: cfg,
            tick_count: 0,
        }
    }

    /// Programs the application image and its boot-status stamp, as a factory does through the
    /// debug port (no CAN involved); the flash keeps it across power cycles.
    pub fn factory_install(&mut self, image: &[u8]) -> Result<(), FlashError> {
        let f = &mut self.hw.flash;
        f.set_writable(BOOTLOADER_WRITABLE);
        let base = tessera_firmware::boot::slot::Region::Application.image_offset();
        let pages = (image.len() as u32).div_ceil(tessera_firmware::layout::PAGE_SIZE) as u16;
        for p in APPLICATION.first..APPLICATION.first + pages {
            f.erase_page(p)?;
        }
        for (i, c) in image.chunks(8).enumerate() {
            let mut dw = [0xFF; 8];
            if let Some(d) = dw.get_mut(..c.len()) {
                d.copy_from_slice(c);
            }
            if dw != [0xFF; 8] {
                f.program(base + i as u32 * 8, dw)?;
            }
        }
        let stamp = ImageStamp {
            len: image.len() as u32,
            crc32: tessera_protocol::crc::crc32(image),
        };
        let mut log = StatusLog::open(f)?;
        log.write(
            f,
            &BootRecord {
                app: Some(stamp),
                activity: Activity::None,
            },
        )
        .map_err(|e| match e {
            tessera_firmware::record_log::LogError::Flash(x) => x,
            _ => FlashError::Controller(0),
        })?;
        f.cursor_us = 0;
        f.stats = Default::default();
        Ok(())
    }

    /// Reset with `cause` at `now_us`: RAM is lost, flash kept, the bridges come up braked (the
    /// hardware contract) and the bootloader runs first; it starts the application after its
    /// boot window if the stamped image verifies.
    pub fn reset(&mut self, cause: ResetCause, now_us: u64) {
        self.hw.bridge = [BridgeMode::Brake; 2];
        self.hw.tx.clear();
        self.hw.tick_rate = TickRate::Normal;
        self.hw.reset_cause = cause;
        self.hw.bootloader_requested = false;
        self.hw.now_us = now_us;
        self.hw.last_feed_us = now_us;
        self.hw.flash.power_restored(now_us);
        self.hw.flash.set_writable(BOOTLOADER_WRITABLE);
        self.rx.clear();
        self.can = self.can.fresh();
        self.cpu.reset(now_us * 1000);
        self.run = RunState::Running;
        if cause == ResetCause::Watchdog {
            self.stats.watchdog_resets += 1;
        } else if cause == ResetCause::PowerOn {
            self.stats.power_ons += 1;
        }
        let mut bl = Bootloader::new(BootConfig::default());
        bl.boot(&mut self.hw);
        self.program = Program::Bootloader(Box::new(bl));
        self.idle(now_us);
    }

    /// The bootloader handed over: the application boots.
    fn start_application(&mut self, now_us: u64) {
        self.program = Program::Application;
        self.fw = Positioner::new(self.factory);
        self.hw.flash.set_writable(APPLICATION_DATA);
        self.hw.now_us = now_us;
        self.hw.last_feed_us = now_us;
        self.fw.boot(&mut self.hw);
        if let Some(id) = self.pending_id.take() {
            self.assign_id(id);
        }
    }

    /// True once the application runs.
    pub fn in_application(&self) -> bool {
        matches!(self.program, Program::Application) && self.run == RunState::Running
    }

    /// Gives the node its id as the host's discovery would, and lets it save it (when the
    /// application runs; until then the id waits).
    pub fn assign_id(&mut self, id: NodeId) {
        if !matches!(self.program, Program::Application) {
            self.pending_id = Some(id);
            return;
        }
        self.fw.node.id = Some(id);
        self.fw.pending.node_id = true;
        self.idle(self.hw.now_us);
    }

    /// The supply fell below the brown-out reset: the MCU stops, flash operations still in
    /// progress are torn.
    pub fn power_off(&mut self, now_us: u64) {
        if self.run == RunState::Off {
            return;
        }
        self.hw.flash.power_lost(now_us);
        self.hw.bridge = [BridgeMode::Off; 2];
        self.hw.tx.clear();
        self.run = RunState::Off;
    }

    /// Injected fault: the firmware stops executing (the watchdog will reset it).
    pub fn hang(&mut self) {
        if self.run == RunState::Running {
            self.run = RunState::Hung;
        }
    }

    fn cpu_free(&self, now_us: u64) -> bool {
        self.run == RunState::Running && self.hw.flash.cursor_us <= now_us
    }

    /// Main-loop work before WFI: pending flash writes (bounded), and queued CAN frames.
    fn idle(&mut self, now_us: u64) {
        self.hw.flash.cursor_us = self.hw.flash.cursor_us.max(now_us);
        if let Program::Bootloader(bl) = &mut self.program {
            for _ in 0..8 {
                if !(self.run == RunState::Running
                    && self.hw.flash.cursor_us <= now_us.max(self.hw.flash.cursor_us))
                {
                    break;
                }
                match bl.poll(&mut self.hw) {
                    BootAction::Sleep => break,
                    BootAction::Busy => {}
                    BootAction::StartApplication { .. } => {
                        self.start_application(self.hw.flash.cursor_us.max(now_us));
                        return;
                    }
                }
            }
            return;
        }
        for _ in 0..8 {
            if !self.cpu_free(self.hw.flash.cursor_us) || !self.fw.on_idle(&mut self.hw) {
                break;
            }
        }
    }

    /// The supervisor's PVD interrupt (Vdd fell below the brown-out threshold).
    pub fn brownout(&mut self, now_us: u64) {
        if !self.in_application() {
            return;
        }
        self.hw.now_us = now_us;
        self.hw.flash.cursor_us = self.hw.flash.cursor_us.max(now_us);
        self.fw.on_brownout(&mut self.hw);
    }

    /// The board's sync line fell.
    pub fn sync_edge(&mut self, now_us: u64) {
        if self.cpu_free(now_us) && matches!(self.program, Program::Application) {
            let start = self.cpu.sync(now_us * 1000);
            self.hw.now_us = start / 1000;
            self.fw.on_sync_edge(&mut self.hw);
        }
    }

    /// A frame arrived (end of frame at `now_ns`). The application's receive interrupt runs
    /// when the CPU is free (after the interrupt in progress: [`Cpu::frame`]), its reply queued
    /// at the handler's end; a fourth frame waiting in the 3-element FIFO is lost. While flash
    /// stalls the CPU, frames wait in the FIFO until the next tick.
    pub fn receive(&mut self, frame: &Frame, now_ns: u64) -> bool {
        match self.run {
            RunState::Off | RunState::Hung => return true,
            RunState::Running => {}
        }
        let now_us = now_ns / 1000;
        if !self.cpu_free(now_us) {
            if self.rx.len() + self.cpu.fifo_len(now_ns) < RX_DEPTH {
                self.rx.push(*frame);
                return true;
            }
            self.stats.rx_overflows += 1;
            return false;
        }
        match &mut self.program {
            Program::Bootloader(bl) => {
                // The bootloader's handlers are not metered: charged nothing.
                self.hw.now_us = now_us;
                bl.on_can_frame(&mut self.hw, frame);
            }
            Program::Application => {
                if self.cpu.fifo_len(now_ns) >= RX_DEPTH {
                    self.stats.rx_overflows += 1;
                    return false;
                }
                let (start, end) = self.cpu.frame(now_ns, frame);
                self.hw.now_us = start / 1000;
                self.hw.tx_at_ns = end;
                self.fw.on_can_frame(&mut self.hw, frame);
                self.hw.tx_at_ns = 0;
            }
        }
        self.stats.frames_handled += 1;
        true
    }

    /// What the firmware's tick has to do now (its cost).
    fn tick_load(&self) -> TickLoad {
        let datum = self
            .fw
            .axes
            .iter()
            .any(|a| matches!(a.motion, tessera_firmware::axis::Motion::Datum { .. }));
        match self.fw.axes.iter().filter(|a| a.is_moving()).count() {
            _ if datum => TickLoad::Datum,
            0 => TickLoad::Holding,
            1 => TickLoad::OneMoving,
            _ => TickLoad::BothMoving,
        }
    }

    /// Physics of the tick interval that ends at `now_us`, then the firmware's tick.
    pub fn tick(&mut self, now_us: u64) {
        for i in 0..2 {
            let drive = if self.run == RunState::Off {
                BridgeDrive::Off
            } else {
                self.hw.drive(i)
            };
            let out = self.axes[i].step_tick(drive, self.loads[i]);
            self.hw.adc[i] = self.sensing[i].sample(out.integrals.mean_dc_link_a);
            self.last_output[i] = out;
        }
        self.hw.now_us = now_us;
        self.hw.flash.retire(now_us.saturating_sub(1));
        match self.run {
            RunState::Off => return,
            RunState::Hung => {
                if now_us.saturating_sub(self.hw.last_feed_us) >= WATCHDOG_TIMEOUT_US {
                    self.reset(ResetCause::Watchdog, now_us);
                }
                return;
            }
            RunState::Running => {}
        }
        if !self.cpu_free(now_us) {
            self.stats.missed_ticks += 1;
            return;
        }
        // Frames that waited out a flash stall: FDCAN1_IT0 has the lower vector number, so it
        // runs before the tick's TIM3 when both are pending.
        let queued = std::mem::take(&mut self.rx);
        for f in &queued {
            match &mut self.program {
                Program::Bootloader(bl) => bl.on_can_frame(&mut self.hw, f),
                Program::Application => {
                    let (start, end) = self.cpu.frame(now_us * 1000, f);
                    self.hw.now_us = start / 1000;
                    self.hw.tx_at_ns = end;
                    self.fw.on_can_frame(&mut self.hw, f);
                    self.hw.tx_at_ns = 0;
                }
            }
            self.stats.frames_handled += 1;
        }
        if self.hw.bootloader_requested && self.hw.tx.is_empty() {
            // The application asked for the bootloader: the reply has left, reset into it.
            self.hw.boot_request = true;
            self.reset(ResetCause::Software, now_us);
            return;
        }
        if let Program::Bootloader(_) = self.program {
            self.idle(now_us);
            if now_us.saturating_sub(self.hw.last_feed_us) >= WATCHDOG_TIMEOUT_US {
                self.reset(ResetCause::Watchdog, now_us);
            }
            return;
        }
        self.tick_count += 1;
        let run_tick = match self.hw.tick_rate {
            TickRate::Normal => true,
            TickRate::Slowed(n) => self.tick_count.is_multiple_of(u64::from(n.max(1))),
            TickRate::Stopped => false,
        };
        if run_tick {
            let period_ns = TICK_US * 1000;
            match self.cpu.tick(now_us * 1000, period_ns, self.tick_load()) {
                TickSlot::Runs(start) => {
                    self.hw.now_us = start / 1000;
                    self.hw.tx_at_ns = self.cpu.free_at_ns;
                    self.fw.on_tick(&mut self.hw);
                    self.hw.tx_at_ns = 0;
                    self.stats.ticks += 1;
                }
                TickSlot::Lost => {}
            }
        }
        self.idle(now_us);
        // ASSUMPTION: the IWDG is frozen in the low-power modes (option bit IWDG_STOP = 0), so
        // it only supervises the normal 2 kHz loop.
        let supervised = self.hw.tick_rate == TickRate::Normal;
        if supervised && now_us.saturating_sub(self.hw.last_feed_us) >= WATCHDOG_TIMEOUT_US {
            self.reset(ResetCause::Watchdog, now_us);
        }
    }

    /// True joint angles, degrees.
    pub fn joints_deg(&self) -> [f64; 2] {
        [self.axes[0].joint_deg(), self.axes[1].joint_deg()]
    }
}
