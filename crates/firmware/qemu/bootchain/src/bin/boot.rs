//! `boot`: the bootloader on QEMU mps2-an386, at the flash model's pages 0-11.
//!
//! `Bootloader::boot` decides at reset; the main loop hands every mock-CAN frame to
//! `Bootloader::on_can_frame`, runs `Bootloader::poll` (erases, the install copy, the boot
//! window) and sleeps with `WFI` (the UART interrupt or the 1 kHz SysTick wakes it); when
//! `poll` returns `StartApplication`, `BootBoard::start_application` jumps.
#![no_std]
#![no_main]

use cortex_m_rt::{entry, exception};
use tessera_bootchain_qemu::boot_board::{BootBoard, system_reset};
use tessera_bootchain_qemu::link::{self, Link, Record};
use tessera_bootchain_qemu::{flash, mps2};
use tessera_firmware::boot::{BootAction, BootConfig, Bootloader};

#[panic_handler]
fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
    system_reset(false)
}

#[exception]
fn SysTick() {}

#[unsafe(no_mangle)]
extern "C" fn UART0RX() {
    link::on_rx_interrupt();
}

#[entry]
fn main() -> ! {
    let Some(cp) = cortex_m::Peripherals::take() else {
        system_reset(false)
    };
    let mut board = BootBoard::new(cp.SCB, cp.SYST);
    let mut boot = Bootloader::new(BootConfig::default());
    let t0 = mps2::now_clocks();
    boot.boot(&mut board);
    let decision = mps2::now_clocks().wrapping_sub(t0);
    mps2::write(mps2::backup::BOOT_STAMP, decision);
    link::say(format_args!(
        "boot: decided {:?} app_ok {} in {decision} clocks",
        boot.mode, boot.app_ok
    ));
    let mut link = Link::new();
    loop {
        while let Some(r) = link.poll() {
            match r {
                Record::Frame(f) => boot.on_can_frame(&mut board, &f),
                Record::Cut(c) => flash::arm(c),
            }
            if board.reboot_due() {
                system_reset(true);
            }
        }
        match boot.poll(&mut board) {
            BootAction::Busy => {}
            BootAction::Sleep => cortex_m::asm::wfi(),
            BootAction::StartApplication { .. } => board.start_application(),
        }
    }
}
