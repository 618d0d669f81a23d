//! The few registers of QEMU's `mps2-an386` the boot chain uses, and the RAM words that play
//! the STM32G4's backup registers.
//!
//! Sources: ARM "Application Note AN386" (the FPGA image's memory map), the Cortex-M System
//! Design Kit TRM (ARM DDI 0479: APB UART, dual timer) and QEMU `hw/arm/mps2.c` (addresses,
//! IRQ numbers, the 25 MHz system clock), `hw/char/cmsdk-apb-uart.c`, `hw/timer/cmsdk-apb-dualtimer.c`.

use core::ptr::{read_volatile, write_volatile};

/// System clock of the FPGA image, Hz (QEMU `mps2.c`: `sysclk_frq = 25 MHz`). With
/// `-icount shift=0` one instruction is one virtual nanosecond, so one clock = 40 instructions.
pub const SYSCLK_HZ: u32 = 25_000_000;

/// CMSDK APB UART0 (DDI 0479 4.3; QEMU connects `-serial`'s first chardev to it).
pub mod uart0 {
    /// Base address.
    pub const BASE: u32 = 0x4000_4000;
    /// Data register.
    pub const DATA: u32 = BASE;
    /// State: bit 0 TX buffer full, bit 1 RX buffer full.
    pub const STATE: u32 = BASE + 0x04;
    /// Control: bit 0 TX enable, bit 1 RX enable, bit 2 TX interrupt, bit 3 RX interrupt.
    pub const CTRL: u32 = BASE + 0x08;
    /// Interrupt status / clear (write 1): bit 0 TX, bit 1 RX.
    pub const INTCLEAR: u32 = BASE + 0x0C;
    /// Baud divider (QEMU refuses to transmit below 16).
    pub const BAUDDIV: u32 = BASE + 0x10;
    /// STATE bit: transmit buffer full.
    pub const TX_FULL: u32 = 1 << 0;
    /// STATE bit: receive buffer full.
    pub const RX_FULL: u32 = 1 << 1;
    /// CTRL bits.
    pub const TX_EN: u32 = 1 << 0;
    /// CTRL: receive enable.
    pub const RX_EN: u32 = 1 << 1;
    /// CTRL: receive interrupt enable.
    pub const RX_INT_EN: u32 = 1 << 3;
    /// INTCLEAR: receive interrupt.
    pub const RX_INT: u32 = 1 << 1;
    /// NVIC line of the receive interrupt (QEMU `mps2.c`: UART0 RX = 0, TX = 1).
    pub const RX_IRQ: u16 = 0;
}

/// CMSDK APB dual timer, timer 1: the free-running microsecond clock (DDI 0479 4.5).
pub mod dualtimer {
    /// Timer 1 load register.
    pub const LOAD: u32 = 0x4000_2000;
    /// Timer 1 current value (counts down).
    pub const VALUE: u32 = 0x4000_2004;
    /// Timer 1 control: bit 7 enable, bit 1 32-bit counter; free-running, no interrupt.
    pub const CONTROL: u32 = 0x4000_2008;
    /// CONTROL value: enabled, free-running, 32-bit, prescale 1, interrupt off.
    pub const FREE_RUNNING_32: u32 = (1 << 7) | (1 << 1);
}

/// CMSDK APB watchdog (DDI 0479C 4.6; QEMU `mps2.c` maps it at 0x4000_8000, clocked by the
/// 25 MHz system clock, its interrupt on the NMI). The counter counts down from `LOAD`; at zero
/// it raises the interrupt and reloads; at zero again with the interrupt still raised and
/// `RESEN` set it resets the machine (QEMU: a system reset, as `SYSRESETREQ`). Writing
/// `INTCLR` clears the interrupt and reloads the counter: the feed.
pub mod watchdog {
    /// Reload value.
    pub const LOAD: u32 = 0x4000_8000;
    /// Control: bit 0 interrupt (and counter) enable, bit 1 reset enable.
    pub const CONTROL: u32 = 0x4000_8008;
    /// Interrupt clear: any write clears the interrupt and reloads the counter.
    pub const INTCLR: u32 = 0x4000_800C;
    /// Lock: [`UNLOCK`] enables writes to the other registers, anything else disables them.
    pub const LOCK: u32 = 0x4000_8C00;
    /// The unlock key.
    pub const UNLOCK: u32 = 0x1ACC_E551;
    /// CONTROL: interrupt and reset enabled.
    pub const INT_AND_RESET: u32 = 0b11;
    /// Half the G4's 50 ms IWDG time-out (`board-g4` `config::WATCHDOG_TIMEOUT_MS`) at 25 MHz:
    /// the CMSDK watchdog resets on its second time-out, 50 ms after the last feed, as the
    /// IWDG does on its first.
    pub const HALF_TIMEOUT_CLOCKS: u32 = super::SYSCLK_HZ / 1000 * 25;
}

/// Interrupt lines of the AN386 image that the NVIC implements (QEMU `mps2.c`: `num-irq` 32):
/// one NVIC enable/pending word.
pub const NVIC_WORDS: usize = 1;

/// RAM words above both programs' RAM (the top 256 bytes of SSRAM2, excluded by their linker
/// scripts): like the G4's `TAMP_BKPxR` they survive a system reset (QEMU does not clear RAM
/// on `SYSRESETREQ`) but not a power cut (QEMU starts with zeroed RAM).
pub mod backup {
    /// Boot request: `BOOT_REQUEST_MAGIC` asks the bootloader to stay in update mode.
    pub const BOOT_REQUEST: u32 = 0x203F_FF00;
    /// Reset cause left by the program that reset the MCU ([`super::RESET_SOFTWARE`]).
    pub const RESET_CAUSE: u32 = 0x203F_FF04;
    /// Clocks the bootloader's `Bootloader::boot` took (the reset decision).
    pub const BOOT_DECISION: u32 = 0x203F_FF08;
    /// Clock reading when the bootloader began its hand-over to the application.
    pub const BOOT_HANDOVER: u32 = 0x203F_FF0C;
    /// Clocks the bootloader spent asleep (`WFI`) before the hand-over.
    pub const BOOT_IDLE: u32 = 0x203F_FF10;
    /// `MSP` at the application's first instruction (its `__pre_init`, see `app::entry_probe`).
    pub const ENTRY_MSP: u32 = 0x203F_FF14;
    /// `PRIMASK` at the application's first instruction.
    pub const ENTRY_PRIMASK: u32 = 0x203F_FF18;
    /// The dual timer's `VALUE` at the application's first instruction.
    pub const ENTRY_TIMER: u32 = 0x203F_FF1C;
}

/// [`backup::RESET_CAUSE`] value of a software reset (`SYSRESETREQ` by either program).
pub const RESET_SOFTWARE: u32 = 0x5E5E_7001;
/// [`backup::RESET_CAUSE`] value of a watchdog reset: written by the watchdog's NMI (its first
/// time-out), which plays the G4's `RCC_CSR.IWDGRSTF`: set by the hardware path that resets,
/// kept across the reset, read by both programs, cleared by the application. Anything else
/// (zeroed RAM after a power cut) is a power-on reset.
pub const RESET_WATCHDOG: u32 = 0x5E5E_7002;

/// The reset cause the backup word holds (not cleared).
pub fn reset_cause() -> tessera_firmware::hw::ResetCause {
    use tessera_firmware::hw::ResetCause;
    match read(backup::RESET_CAUSE) {
        RESET_SOFTWARE => ResetCause::Software,
        RESET_WATCHDOG => ResetCause::Watchdog,
        _ => ResetCause::PowerOn,
    }
}

/// Starts (or re-times) the watchdog: 50 ms from the last feed to the reset. A started
/// watchdog is never stopped, except by [`power_down`].
pub fn start_watchdog() {
    write(watchdog::LOCK, watchdog::UNLOCK);
    write(watchdog::LOAD, watchdog::HALF_TIMEOUT_CLOCKS);
    write(watchdog::INTCLR, 1);
    write(watchdog::CONTROL, watchdog::INT_AND_RESET);
    write(watchdog::LOCK, 0);
}

/// Reloads the watchdog.
pub fn feed_watchdog() {
    write(watchdog::LOCK, watchdog::UNLOCK);
    write(watchdog::INTCLR, 1);
    write(watchdog::LOCK, 0);
}

/// The watchdog NMI (first time-out): records the cause; the second time-out resets.
pub fn on_watchdog_nmi() {
    write(backup::RESET_CAUSE, RESET_WATCHDOG);
}

/// What a power cut leaves running: nothing. Masks interrupts, stops the watchdog and SysTick
/// and sleeps until QEMU is killed (the harness kills it when it reads the `CUT` line), so
/// that no reset can run code after the cut point.
pub fn power_down() -> ! {
    cortex_m::interrupt::disable();
    write(watchdog::LOCK, watchdog::UNLOCK);
    write(watchdog::CONTROL, 0);
    write(0xE000_E010, 0);
    loop {
        cortex_m::asm::wfi();
    }
}

/// Reads a device register or backup word.
#[allow(unsafe_code)]
pub fn read(addr: u32) -> u32 {
    // SAFETY: every caller passes one of the constants above or a word of the mock CAN's ring
    // (`mailbox.rs`): an aligned, always-mapped device register of the AN386 image, or a RAM
    // or PSRAM word that no linker section covers.
    unsafe { read_volatile(addr as *const u32) }
}

/// Writes a device register or backup word.
#[allow(unsafe_code)]
pub fn write(addr: u32, value: u32) {
    // SAFETY: as for `read`; writing these registers has no effect on Rust-visible memory.
    unsafe { write_volatile(addr as *mut u32, value) }
}

/// Starts the free-running clock from its top (`now_clocks` counts up from 0).
pub fn start_clock() {
    write(dualtimer::CONTROL, 0);
    write(dualtimer::LOAD, u32::MAX);
    write(dualtimer::CONTROL, dualtimer::FREE_RUNNING_32);
}

/// Clocks (25 MHz) since [`start_clock`].
pub fn now_clocks() -> u32 {
    u32::MAX - read(dualtimer::VALUE)
}

/// The microsecond clock extended past the counter's wrap: (last counter reading,
/// microseconds so far, clocks not yet a whole microsecond).
static EXTENDED: critical_section::Mutex<core::cell::Cell<(u32, u32, u32)>> =
    critical_section::Mutex::new(core::cell::Cell::new((0, 0, 0)));

/// Microseconds since [`start_clock`], wrapping at 2^32 as the firmware's clock contract says
/// (the 32-bit counter itself wraps after 171 s of virtual time). Each call adds the clocks
/// since the previous one, so it must be called at least every 171 s: both programs call it
/// on every wake-up ([`sleep`]) and every control tick.
pub fn now_us() -> u32 {
    const PER_US: u32 = SYSCLK_HZ / 1_000_000;
    critical_section::with(|cs| {
        let cell = EXTENDED.borrow(cs);
        let (last, us, rest) = cell.get();
        let now = now_clocks();
        let clocks = now.wrapping_sub(last) + rest;
        let us = us.wrapping_add(clocks / PER_US);
        cell.set((now, us, clocks % PER_US));
        us
    })
}

/// A stalled program: interrupts masked, an endless loop (only the watchdog's NMI and reset
/// still act). The harness's `H` record asks for it.
pub fn stall() -> ! {
    cortex_m::interrupt::disable();
    loop {
        cortex_m::asm::nop();
    }
}

/// `WFI`, adding the clocks spent asleep to `idle` (the busy-time meter of the boot path:
/// with `-icount shift=0` a busy clock is 40 instructions, an idle one is waiting).
pub fn sleep(idle: &mut u32) {
    let t = now_clocks();
    cortex_m::asm::wfi();
    *idle = idle.wrapping_add(now_clocks().wrapping_sub(t));
    let _ = now_us();
}
