//! The bootloader's board: FDCAN1, the flash, a microsecond clock, the IWDG and the boot
//! request (`tessera_firmware::boot::BootHardware`), and the hand-over to the application.
//!
//! The bootloader runs from the 24 MHz crystal without the PLL and never touches the motor
//! pins: the bridges stay in their reset state, braked by the PCB pulls (see the pin table in
//! the crate docs). Its CAN filters add the bulk `update_data` chunks (FIFO 1) to the node's
//! addresses (FIFO 0).
//!
//! # Starting the application ([`BootBoard::start_application`])
//!
//! Only after `Bootloader::poll` returned `StartApplication`, i.e. after the bootloader
//! verified the image in the slot (header, hardware id, link address, both CRC-32s):
//!
//! 1. wait (feeding the IWDG) until the transmit queue is empty or 20 ms passed, so the last
//!    acknowledgement reaches the host;
//! 2. mask interrupts; leave the bus (FDCAN1 to configuration mode);
//! 3. reset every peripheral the bootloader used through RCC (`FDCAN1`, `TIM2`, `GPIOA`) and
//!    stop their clocks, disable and un-pend every NVIC line, stop SysTick;
//! 4. switch the core back to HSI16 and stop the PLL and the crystal (the reset clock state,
//!    which the application's clock setup starts from);
//! 5. `VTOR` = the application's vector table, `MSP` = its first word, branch to its reset
//!    vector with interrupts enabled again (nothing is left that could interrupt).
//!
//! The IWDG keeps running (it cannot be stopped); the application re-times it within
//! microseconds of its reset handler. The reset flags in RCC_CSR are left for the application.

use cortex_m::peripheral::SCB;
use stm32g4xx_hal::can::CanExt;
use stm32g4xx_hal::gpio::GpioExt;
use stm32g4xx_hal::rcc::{Rcc, RccExt};
use stm32g4xx_hal::stm32::{CorePeripherals, Peripherals};
use tessera_firmware::boot::BootControl;
use tessera_firmware::flash::{Flash, FlashError};
use tessera_firmware::hw::{CanTx, CanTxError, Clock, ResetCause, System, TickRate, Watchdog};
use tessera_firmware::layout::APPLICATION_VECTOR_TABLE;
use tessera_protocol::{Frame, NodeId};

use crate::can::{Acceptance, CanPort};
use crate::config::{BOOT_SYSCLK_HZ, BOOT_US_PRESCALER, HARDWARE_ID, REBOOT_DRAIN_US};
use crate::flash::{InternalFlash, Writable};
use crate::handover::{clear_nvic_word, jump};
use crate::system::{self, BackupRegister, Iwdg, Reboot};
use crate::timebase::MicroClock;

/// NVIC enable/pending words covering the G431's 102 interrupt lines.
const NVIC_WORDS: usize = 102_usize.div_ceil(32);

/// Every peripheral the bootloader uses.
pub struct BootBoard {
    can: Option<CanPort>,
    flash: InternalFlash,
    clock: Option<MicroClock>,
    iwdg: Iwdg,
    backup: BackupRegister,
    reboot: Reboot,
    uid: [u8; 12],
    reset: ResetCause,
    rcc: Rcc,
    scb: SCB,
}

impl BootBoard {
    /// Brings the bootloader's peripherals up: IWDG first, then the crystal as core clock,
    /// the microsecond clock and FDCAN1 (unassigned address and bulk chunks until
    /// [`Self::follow_node_id`]).
    pub fn new(dp: Peripherals, cp: CorePeripherals) -> Self {
        let iwdg = Iwdg::start(dp.IWDG);
        dp.DBGMCU
            .apb1l_fz()
            .modify(|_, w| w.dbg_iwdg_stop().set_bit());
        // Read, not cleared: the application reports the same cause.
        let reset = system::reset_cause(&dp.RCC);
        let backup = BackupRegister::new(dp.TAMP, &dp.PWR, &dp.RCC);
        // The crystal as SYSCLK, set by hand: the HAL's `freeze` also programs the PLL and
        // the voltage scaling, which the bootloader does not need (and which cost flash).
        // 24 MHz needs no flash wait state in range 1 (RM0440 "Read access latency"); the
        // FDCAN kernel clock is HSE by reset default (RCC_CCIPR.FDCANSEL = 00).
        dp.RCC.cr().modify(|_, w| w.hseon().set_bit());
        while dp.RCC.cr().read().hserdy().bit_is_clear() {}
        #[allow(unsafe_code)]
        // SAFETY: SW = 10 selects HSE, a defined clock switch (RM0440 RCC_CFGR), and HSE is
        // ready.
        dp.RCC.cfgr().modify(|_, w| unsafe { w.sw().bits(0b10) });
        while dp.RCC.cfgr().read().sws().bits() != 0b10 {}
        let mut rcc = dp.RCC.constrain();
        let clock = MicroClock::new(dp.TIM2, BOOT_US_PRESCALER, &rcc);
        let gpioa = dp.GPIOA.split(&mut rcc);
        let can_tx = gpioa.pa12.into_alternate::<9>();
        let can_rx = gpioa.pa11.into_alternate::<9>();
        let fdcan = dp.FDCAN1.fdcan(can_tx, can_rx, &mut rcc);
        let can = CanPort::new(
            fdcan,
            Acceptance {
                id: None,
                bulk_chunks: true,
            },
        );
        Self {
            can: Some(can),
            flash: InternalFlash::new(dp.FLASH, Writable::BOOTLOADER),
            clock: Some(clock),
            iwdg,
            backup,
            reboot: Reboot::new(cp.SYST),
            uid: system::unique_id(),
            reset,
            rcc,
            scb: cp.SCB,
        }
    }

    /// Reprograms the filters for the node's current id.
    pub fn follow_node_id(&mut self, id: Option<NodeId>) {
        if let Some(can) = self.can.as_mut() {
            can.follow(Acceptance {
                id,
                bulk_chunks: true,
            });
        }
    }

    /// Acknowledges the CAN receive interrupt (before draining with [`Self::next_frame`]).
    pub fn take_can_interrupt(&mut self) {
        if let Some(can) = self.can.as_mut() {
            can.clear_rx_interrupts();
        }
    }

    /// The next received frame, if any.
    pub fn next_frame(&mut self) -> Option<Frame> {
        self.can.as_mut().and_then(CanPort::receive)
    }

    /// Called from the SysTick handler: performs a requested reboot once it is due.
    pub fn service_reboot(&mut self) {
        let now = self.now_us();
        let idle = self.can.as_ref().is_none_or(CanPort::tx_idle);
        if self.reboot.due(now, idle) {
            self.reboot.execute(&mut self.backup);
        }
    }

    /// Hands the MCU to the verified application (module docs, steps 1-5). Never returns.
    pub fn start_application(mut self) -> ! {
        let t0 = self.now_us();
        while !self.can.as_ref().is_none_or(CanPort::tx_idle)
            && self.now_us().wrapping_sub(t0) < REBOOT_DRAIN_US
        {
            self.iwdg.feed();
        }
        cortex_m::interrupt::disable();
        if let Some(can) = self.can.take() {
            can.shut_down();
        }
        if let Some(clock) = self.clock.take() {
            let _ = clock.release();
        }
        let rcc = &self.rcc;
        rcc.apb1rstr1()
            .modify(|_, w| w.fdcanrst().set_bit().tim2rst().set_bit());
        rcc.apb1rstr1()
            .modify(|_, w| w.fdcanrst().clear_bit().tim2rst().clear_bit());
        rcc.ahb2rstr().modify(|_, w| w.gpioarst().set_bit());
        rcc.ahb2rstr().modify(|_, w| w.gpioarst().clear_bit());
        rcc.apb1enr1()
            .modify(|_, w| w.fdcanen().clear_bit().tim2en().clear_bit());
        rcc.ahb2enr().modify(|_, w| w.gpioaen().clear_bit());
        for word in 0..NVIC_WORDS {
            clear_nvic_word(word);
        }
        self.reboot.stop_systick();
        // Back to the reset clock tree: HSI16 as SYSCLK, PLL and crystal off.
        rcc.cr().modify(|_, w| w.hsion().set_bit());
        while rcc.cr().read().hsirdy().bit_is_clear() {}
        #[allow(unsafe_code)]
        // SAFETY: SW = 01 selects HSI16, a defined clock switch (RM0440 RCC_CFGR); HSI16 is
        // ready and below every wait-state limit.
        rcc.cfgr().modify(|_, w| unsafe { w.sw().bits(0b01) });
        while rcc.cfgr().read().sws().bits() != 0b01 {}
        rcc.cr()
            .modify(|_, w| w.pllon().clear_bit().hseon().clear_bit());
        jump(&mut self.scb, APPLICATION_VECTOR_TABLE)
    }
}

impl CanTx for BootBoard {
    fn transmit(&mut self, frame: &Frame) -> Result<(), CanTxError> {
        match self.can.as_mut() {
            Some(can) => can.transmit(frame),
            None => Err(CanTxError::QueueFull),
        }
    }
}

impl Clock for BootBoard {
    fn now_us(&self) -> u32 {
        self.clock.as_ref().map_or(0, MicroClock::now_us)
    }
    /// The bootloader has no control tick.
    fn set_tick_rate(&mut self, _rate: TickRate) {}
}

impl Watchdog for BootBoard {
    fn feed(&mut self) {
        self.iwdg.feed();
    }
}

impl System for BootBoard {
    fn unique_id(&self) -> [u8; 12] {
        self.uid
    }
    fn hardware_id(&self) -> u16 {
        HARDWARE_ID
    }
    fn reset_cause(&self) -> ResetCause {
        self.reset
    }
    fn request_bootloader(&mut self) {
        let now = self.now_us();
        self.reboot.request(now, BOOT_SYSCLK_HZ);
    }
}

impl BootControl for BootBoard {
    fn take_boot_request(&mut self) -> bool {
        self.backup.take_boot_request()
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
