//! `app_v1`: the application build whose compiled version is 1.0.0 (the boot chain's
//! update goes from `app_v1` to `app_v2`; the two differ only in this constant).
#![no_std]
#![no_main]

use cortex_m_rt::{entry, exception};
use tessera_bootchain_qemu::{app, boot_board::system_reset, link, mps2};
use tessera_protocol::FirmwareVersion;

/// The version this build reports (the harness packs its image with the same version).
const VERSION: FirmwareVersion = FirmwareVersion::new(1, 0, 0);

tessera_bootchain_qemu::entry_probe!();

#[panic_handler]
fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
    system_reset(false)
}

#[exception]
fn SysTick() {
    app::on_systick();
}

// SAFETY (cortex-m-rt asks NMI handlers to be `unsafe`, as an NMI can interrupt a critical
// section): the handler writes one backup word that no critical section protects.
#[exception]
#[allow(unsafe_code)]
unsafe fn NonMaskableInt() {
    mps2::on_watchdog_nmi();
}

#[unsafe(no_mangle)]
extern "C" fn UART0RX() {
    link::on_rx_interrupt();
}

#[entry]
fn main() -> ! {
    app::run(VERSION)
}
