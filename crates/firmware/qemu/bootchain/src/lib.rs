//! The Tessera boot chain on QEMU's `mps2-an386` Cortex-M4: the unmodified bootloader
//! ([`tessera_firmware::boot::Bootloader`]) and application ([`tessera_firmware::Positioner`])
//! bound to a mock CAN peripheral ([`link`], [`mailbox`]) and a file-backed flash model
//! ([`flash`]) placed where `tessera_firmware::layout` (feature `qemu-mps2`) puts the G431's
//! flash. The hand-over
//! to the application is `board-g4`'s own code ([`handover`], the same source file).
//!
//! See docs/bootchain.md for the scenario the harness runs.
#![no_std]

pub mod app;
pub mod boot_board;
pub mod flash;
#[path = "../../../../board-g4/src/handover.rs"]
pub mod handover;
pub mod link;
pub mod mailbox;
pub mod mps2;

/// The interrupt vectors after the 16 exceptions: the AN386's 32 lines (QEMU `mps2.c`
/// `num-irq`). Line 0 is UART0 receive (the mock CAN's doorbell); the others go to the default
/// handler.
/// 16 + 32 vectors = 192 bytes, so the table needs 256-byte alignment for `VTOR` (ARMv7-M ARM
/// B3.2.5), which the application's 512-byte aligned slot address gives.
#[unsafe(link_section = ".vector_table.interrupts")]
#[unsafe(no_mangle)]
pub static __INTERRUPTS: [unsafe extern "C" fn(); 32] = {
    unsafe extern "C" {
        fn UART0RX();
        fn DefaultHandler();
    }
    let mut v: [unsafe extern "C" fn(); 32] = [DefaultHandler; 32];
    v[0] = UART0RX;
    v
};

/// Identity of the emulated MCU (a fixed UID: one node).
pub const UID: [u8; 12] = *b"QEMU-AN386-0";

/// Hardware id the emulated board reports: the G431's, because the images are G431 images
/// (same layout, same code) linked for this memory map; the link address tells them apart.
pub const HARDWARE_ID: u16 = tessera_protocol::image::TESSERA_G431_HARDWARE_ID;
