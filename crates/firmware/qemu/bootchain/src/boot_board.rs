//! The bootloader's board: [`tessera_firmware::boot::BootHardware`] on the mock CAN, the flash
//! model, the dual-timer clock and the backup words, and the hand-over to the application.
//!
//! # Starting the application ([`BootBoard::start_application`])
//!
//! As `board-g4`'s `BootBoard::start_application`, for this machine's peripherals:
//! 1. the transmit side is synchronous (nothing to drain);
//! 2. mask interrupts; disable the mock CAN UART and its interrupt;
//! 3. stop SysTick and clear its pending bit; disable and un-pend every NVIC line
//!    (`handover::clear_nvic_word`);
//! 4. `handover::jump`: `VTOR`, `MSP`, branch to the reset vector (the same source as on the G4).
//!
//! The dual timer is left running: it is the meter of the boot path, which the application
//! reads on its first instructions (the G4 resets its TIM2 instead). The watchdog keeps
//! running, as the G4's IWDG does (it cannot be stopped); the application re-times it. The
//! reset cause is left in its backup word for the application, as the G4 leaves `RCC_CSR`.

use cortex_m::peripheral::{SCB, SYST, syst::SystClkSource};
use tessera_firmware::boot::{BOOT_REQUEST_MAGIC, BootControl};
use tessera_firmware::flash::{Flash, FlashError};
use tessera_firmware::hw::{CanTx, CanTxError, Clock, ResetCause, System, TickRate, Watchdog};
use tessera_firmware::layout::{APPLICATION, APPLICATION_VECTOR_TABLE, PAGE_COUNT, PageRange};
use tessera_protocol::Frame;

use crate::flash::FlashModel;
use crate::handover::{clear_nvic_word, jump};
use crate::link::{self, Irq};
use crate::mps2::{self, NVIC_WORDS, RESET_SOFTWARE, backup, uart0};

/// SysTick period of the bootloader: a 1 kHz wake-up, so that the boot window ends on time
/// while the main loop sleeps (25 MHz / 1 kHz).
const WAKE_RELOAD: u32 = mps2::SYSCLK_HZ / 1000 - 1;

/// Every peripheral the bootloader uses.
pub struct BootBoard {
    flash: FlashModel,
    scb: SCB,
    syst: SYST,
    reset: ResetCause,
    reboot: bool,
}

impl BootBoard {
    /// Starts the watchdog, the clock, the mock CAN and the 1 kHz wake-up; reads the reset
    /// cause (without clearing it).
    pub fn new(scb: SCB, mut syst: SYST) -> Self {
        mps2::start_watchdog();
        mps2::start_clock();
        let reset = mps2::reset_cause();
        link::init();
        syst.set_clock_source(SystClkSource::Core);
        syst.set_reload(WAKE_RELOAD);
        syst.clear_current();
        syst.enable_interrupt();
        syst.enable_counter();
        Self {
            // What the bootloader may change: every page after its own.
            flash: FlashModel::new(PageRange {
                first: APPLICATION.first,
                count: PAGE_COUNT - APPLICATION.first,
            }),
            scb,
            syst,
            reset,
            reboot: false,
        }
    }

    /// A reboot was requested: reset now that the reply went out.
    pub fn reboot_due(&self) -> bool {
        self.reboot
    }

    /// Hands the MCU to the verified application (module docs), after `idle` clocks asleep.
    /// Never returns.
    pub fn start_application(mut self, idle: u32) -> ! {
        mps2::write(backup::BOOT_HANDOVER, mps2::now_clocks());
        mps2::write(backup::BOOT_IDLE, idle);
        cortex_m::interrupt::disable();
        // Instrumentation: leave the mock CAN line pending, as a frame arriving now would, so
        // that the application's check that the hand-over un-pended every line is not vacuous.
        cortex_m::peripheral::NVIC::pend(Irq(uart0::RX_IRQ));
        link::shut_down();
        self.syst.disable_interrupt();
        self.syst.disable_counter();
        SCB::clear_pendst();
        for word in 0..NVIC_WORDS {
            clear_nvic_word(word);
        }
        jump(&mut self.scb, APPLICATION_VECTOR_TABLE)
    }
}

/// Resets the MCU with `cause` left for the next program.
pub fn system_reset(request_bootloader: bool) -> ! {
    if request_bootloader {
        mps2::write(backup::BOOT_REQUEST, BOOT_REQUEST_MAGIC);
    }
    mps2::write(backup::RESET_CAUSE, RESET_SOFTWARE);
    SCB::sys_reset()
}

impl CanTx for BootBoard {
    fn transmit(&mut self, frame: &Frame) -> Result<(), CanTxError> {
        link::send_frame(frame);
        Ok(())
    }
}

impl Clock for BootBoard {
    fn now_us(&self) -> u32 {
        mps2::now_us()
    }
    /// The bootloader has no control tick.
    fn set_tick_rate(&mut self, _rate: TickRate) {}
}

impl Watchdog for BootBoard {
    fn feed(&mut self) {
        mps2::feed_watchdog();
    }
}

impl System for BootBoard {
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

impl BootControl for BootBoard {
    fn take_boot_request(&mut self) -> bool {
        let requested = mps2::read(backup::BOOT_REQUEST) == BOOT_REQUEST_MAGIC;
        mps2::write(backup::BOOT_REQUEST, 0);
        requested
    }
}

impl Flash for BootBoard {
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
