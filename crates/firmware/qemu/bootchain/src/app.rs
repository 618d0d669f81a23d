//! The application: [`Positioner`] on the mock CAN and the flash model, started by the
//! bootloader. Its first instruction ([`entry_probe`], before the runtime touches RAM or the
//! stack) records `MSP`, `PRIMASK` and the clock; `main` then checks the hand-over as the CPU
//! saw it (`VTOR`, `MSP` = word 0 of the table `VTOR` points at, the reset vector there = this
//! binary's, no enabled or pending interrupt, SysTick stopped) and announces the version
//! compiled into this binary, so the harness knows which code runs, not only which header the
//! slot holds (`identify` reports the header's version).

use core::sync::atomic::{AtomicBool, Ordering};

use cortex_m::peripheral::{NVIC, SYST, syst::SystClkSource};
use tessera_firmware::flash::{Flash, FlashError};
use tessera_firmware::hw::{
    Axis, CanTx, CanTxError, CdsSample, Clock, CurrentAdc, Monitors, PhaseDuties, PhasePwm,
    ResetCause, System, TickRate, Watchdog,
};
use tessera_firmware::layout::{self, APPLICATION_DATA, APPLICATION_VECTOR_TABLE};
use tessera_firmware::{Config, Positioner};
use tessera_protocol::{FirmwareVersion, Frame};

use crate::boot_board::system_reset;
use crate::flash::{self, FlashModel};
use crate::link::{self, Link, Record};
use crate::mps2::{self, NVIC_WORDS, backup};

/// 2 kHz control tick from the 25 MHz SysTick (paper, "Application firmware").
const TICK_RELOAD: u32 = mps2::SYSCLK_HZ / 2000 - 1;

static TICK: AtomicBool = AtomicBool::new(false);

/// The SysTick handler's work: one control tick is due.
pub fn on_systick() {
    TICK.store(true, Ordering::Release);
}

/// What the CPU shows right after the jump.
#[derive(Debug, Clone, Copy)]
pub struct Handover {
    /// `SCB.VTOR`.
    pub vtor: u32,
    /// `MSP` at the first instruction of the reset handler.
    pub msp: u32,
    /// Word 0 of the table `VTOR` points at (initial stack pointer).
    pub table_sp: u32,
    /// Word 1 (reset vector).
    pub table_reset: u32,
    /// This binary's reset handler (thumb bit set).
    pub own_reset: u32,
    /// `NVIC.ISER` and `ISPR` ORed over every word.
    pub nvic_enabled: u32,
    /// As above, pending.
    pub nvic_pending: u32,
    /// `SYST.CSR` enable and interrupt bits, and `ICSR.PENDSTSET`.
    pub systick_live: bool,
    /// `PRIMASK` was clear at the first instruction (the jump re-enabled interrupts, with
    /// nothing left that could fire).
    pub interrupts_enabled: bool,
}

impl Handover {
    /// Reads the state; call first thing in `main` (`MSP` and `PRIMASK` come from the
    /// probe's backup words).
    #[allow(unsafe_code)]
    pub fn read() -> Self {
        unsafe extern "C" {
            fn Reset() -> !;
        }
        let vtor = mps2::read(0xE000_ED08);
        let nvic = NVIC::PTR;
        let (mut en, mut pend) = (0, 0);
        for w in 0..NVIC_WORDS {
            // SAFETY: reads of NVIC registers (always mapped, no side effect).
            unsafe {
                en |= (*nvic).iser[w].read();
                pend |= (*nvic).ispr[w].read();
            }
        }
        let csr = mps2::read(0xE000_E010);
        let icsr = mps2::read(0xE000_ED04);
        // SAFETY: VTOR points at a vector table (checked against the slot address below
        // before anything else relies on it); reading its first two words has no side effect.
        let (table_sp, table_reset) = unsafe {
            (
                core::ptr::read_volatile(vtor as *const u32),
                core::ptr::read_volatile((vtor + 4) as *const u32),
            )
        };
        Self {
            vtor,
            msp: mps2::read(backup::ENTRY_MSP),
            table_sp,
            table_reset,
            own_reset: Reset as *const () as u32,
            nvic_enabled: en,
            nvic_pending: pend,
            systick_live: csr & 0b11 != 0 || icsr & (1 << 26) != 0,
            interrupts_enabled: mps2::read(backup::ENTRY_PRIMASK) & 1 == 0,
        }
    }

    /// The first check that fails, or `None`.
    pub fn failure(&self) -> Option<&'static str> {
        let slot_end = layout::FLASH_BASE + layout::APPLICATION.end_offset();
        if self.vtor != APPLICATION_VECTOR_TABLE {
            Some("VTOR is not the application's vector table")
        } else if self.table_reset != self.own_reset {
            Some("reset vector at VTOR is not this binary's reset handler")
        } else if !(APPLICATION_VECTOR_TABLE..slot_end).contains(&(self.own_reset & !1)) {
            Some("reset handler outside the application slot")
        } else if self.msp != self.table_sp {
            Some("MSP at the reset handler is not word 0 of the application's vector table")
        } else if self.nvic_enabled != 0 || self.nvic_pending != 0 {
            Some("an NVIC line is still enabled or pending")
        } else if self.systick_live {
            Some("SysTick still running or pending")
        } else if !self.interrupts_enabled {
            Some("interrupts still masked")
        } else {
            None
        }
    }
}

/// Defines the application's `__pre_init` (cortex-m-rt calls it first thing in the reset
/// handler, before RAM is initialised, with `MSP` still the value the jump loaded): stores
/// `MSP`, `PRIMASK` and the dual timer's `VALUE` in backup words, in assembly, since no Rust
/// may run before RAM is initialised. Only the application binaries invoke it.
#[macro_export]
macro_rules! entry_probe {
    () => {
        core::arch::global_asm!(
            ".section .text.__pre_init,\"ax\",%progbits",
            ".global __pre_init",
            ".type __pre_init,%function",
            ".thumb_func",
            "__pre_init:",
            "mrs r0, MSP",
            "ldr r1, ={msp}",
            "str r0, [r1]",
            "mrs r0, PRIMASK",
            "ldr r1, ={primask}",
            "str r0, [r1]",
            "ldr r0, ={value}",
            "ldr r0, [r0]",
            "ldr r1, ={timer}",
            "str r0, [r1]",
            "bx lr",
            msp = const $crate::mps2::backup::ENTRY_MSP,
            primask = const $crate::mps2::backup::ENTRY_PRIMASK,
            value = const $crate::mps2::dualtimer::VALUE,
            timer = const $crate::mps2::backup::ENTRY_TIMER,
        );
    };
}

/// The application's board.
pub struct AppBoard {
    flash: FlashModel,
    reset: ResetCause,
    reboot: bool,
}

impl PhasePwm for AppBoard {
    fn set_duties(&mut self, _axis: Axis, _duties: PhaseDuties) {}
    fn brake(&mut self, _axis: Axis) {}
    fn outputs_off(&mut self, _axis: Axis) {}
}
impl CurrentAdc for AppBoard {
    /// No conversion (pairs = 0): the logic keeps its last value; there is no motor here.
    fn dc_link(&mut self, _axis: Axis) -> CdsSample {
        CdsSample::default()
    }
}
impl CanTx for AppBoard {
    fn transmit(&mut self, frame: &Frame) -> Result<(), CanTxError> {
        link::send_frame(frame);
        Ok(())
    }
}
impl Monitors for AppBoard {
    /// Nominal 3.3 V rail.
    fn vdd_mv(&mut self) -> u16 {
        3300
    }
    /// 25.0 C.
    fn driver_temperature_decic(&mut self) -> i16 {
        250
    }
    /// 25.0 C.
    fn mcu_temperature_decic(&mut self) -> i16 {
        250
    }
}
impl Watchdog for AppBoard {
    fn feed(&mut self) {
        mps2::feed_watchdog();
    }
}
impl Clock for AppBoard {
    fn now_us(&self) -> u32 {
        mps2::now_us()
    }
    fn set_tick_rate(&mut self, _rate: TickRate) {}
}
impl System for AppBoard {
    fn unique_id(&self) -> [u8; 12] {
        crate::UID
    }
    fn hardware_id(&self) -> u16 {
        crate::HARDWARE_ID
    }
    fn reset_cause(&self) -> ResetCause {
        self.reset
    }
    fn request_bootloader(&mut self) {
        self.reboot = true;
    }
}
impl Flash for AppBoard {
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

/// The application's `main`: checks the hand-over, announces `version`, runs the positioner.
pub fn run(version: FirmwareVersion) -> ! {
    let entry_clocks = u32::MAX - mps2::read(backup::ENTRY_TIMER);
    let h = Handover::read();
    // Re-time the watchdog the bootloader started (as board-g4 re-times the IWDG).
    mps2::start_watchdog();
    let Some(mut cp) = cortex_m::Peripherals::take() else {
        system_reset(false)
    };
    link::init();
    link::say(format_args!(
        "app: version {version} running; VTOR {:#010x} MSP {:#010x} table SP {:#010x} reset {:#010x} own {:#010x} NVIC en {:#x} pend {:#x} systick {} irq-on {}",
        h.vtor,
        h.msp,
        h.table_sp,
        h.table_reset,
        h.own_reset,
        h.nvic_enabled,
        h.nvic_pending,
        h.systick_live,
        h.interrupts_enabled
    ));
    match h.failure() {
        None => link::say(format_args!("jump check: pass")),
        Some(why) => link::say(format_args!("jump check: FAIL: {why}")),
    }
    // The reset flags: read, then cleared (the application owns them, as on the G4).
    let reset = mps2::reset_cause();
    mps2::write(backup::RESET_CAUSE, 0);
    let mut board = AppBoard {
        flash: FlashModel::new(APPLICATION_DATA),
        reset,
        reboot: false,
    };
    let mut p = Positioner::new(Config::default());
    let t = mps2::now_clocks();
    p.boot(&mut board);
    let positioner_boot = mps2::now_clocks().wrapping_sub(t);
    link::say(format_args!(
        "app: reset {reset:?} status {:#010x}",
        p.status().0
    ));
    start_tick(&mut cp.SYST);
    main_loop(&mut p, &mut board, (entry_clocks, positioner_boot))
}

fn start_tick(syst: &mut SYST) {
    syst.set_clock_source(SystClkSource::Core);
    syst.set_reload(TICK_RELOAD);
    syst.clear_current();
    syst.enable_interrupt();
    syst.enable_counter();
}

/// `meter` = (clock at the first instruction, clocks of `Positioner::boot`).
fn main_loop(p: &mut Positioner, board: &mut AppBoard, meter: (u32, u32)) -> ! {
    let mut link = Link::new();
    let mut first_tick = true;
    let mut idle = 0u32;
    loop {
        while let Some(r) = link.poll() {
            match r {
                Record::Frame(f) => p.on_can_frame(board, &f),
                Record::Cut(c) => flash::arm(c),
                Record::Hang => mps2::stall(),
            }
            if board.reboot {
                system_reset(true);
            }
        }
        if TICK.swap(false, Ordering::Acquire) {
            let t = mps2::now_clocks();
            p.on_tick(board);
            if first_tick {
                first_tick = false;
                report_boot_path(meter, mps2::now_clocks().wrapping_sub(t), idle);
            }
        }
        if !p.on_idle(board) {
            mps2::sleep(&mut idle);
        }
    }
}

/// The boot path's meter, at the end of the first control tick: clock readings (25 MHz, from
/// the bootloader's clock start) of the hand-over, of this program's first instruction and of
/// now; the lengths of the reset decision, of `Positioner::boot` and of the first `on_tick`;
/// the clocks each program spent asleep.
fn report_boot_path((entry, positioner_boot): (u32, u32), first_on_tick: u32, app_idle: u32) {
    link::say(format_args!(
        "meter: decision {} handover {} boot-idle {} entry {} first-tick {} app-idle {} positioner-boot {positioner_boot} on-tick {first_on_tick} clocks",
        mps2::read(backup::BOOT_DECISION),
        mps2::read(backup::BOOT_HANDOVER),
        mps2::read(backup::BOOT_IDLE),
        entry,
        mps2::now_clocks(),
        app_idle
    ));
}
