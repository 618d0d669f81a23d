//! `boot`: the bootloader on QEMU mps2-an386, at the flash model's pages 0-11.
//!
//! `Bootloader::boot` decides at reset; the main loop hands every mock-CAN frame to
//! `Bootloader::on_can_frame`, runs `Bootloader::poll` (erases, the install copy, the boot
//! window) and sleeps with `WFI` (the UART interrupt or the 1 kHz SysTick wakes it); when
//! `poll` returns `StartApplication`, `BootBoard::start_application` jumps.
//!
//! Instrumentation for the harness (text lines over the mock CAN link): the reset decision,
//! and at every change of the update phase the flash operations so far, the busy clocks since
//! the clock started (elapsed minus asleep), and the frames handled and the clocks spent in
//! `on_can_frame`, from which the harness places its power cuts and measures the install.
#![no_std]
#![no_main]

use core::mem::discriminant;

use cortex_m_rt::{entry, exception};
use tessera_bootchain_qemu::boot_board::{BootBoard, system_reset};
use tessera_bootchain_qemu::link::{self, Link, Record};
use tessera_bootchain_qemu::{flash, mps2};
use tessera_firmware::boot::{BootAction, BootConfig, Bootloader, Phase};

#[panic_handler]
fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
    system_reset(false)
}

#[exception]
fn SysTick() {}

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

/// The phase's name (the `Debug` text of the variant without its fields).
fn phase_name(p: Phase) -> &'static str {
    match p {
        Phase::Idle => "Idle",
        Phase::WaitingHeader => "WaitingHeader",
        Phase::Erasing { .. } => "Erasing",
        Phase::Receiving => "Receiving",
        Phase::Complete => "Complete",
        Phase::Installing { .. } => "Installing",
        Phase::Cleaning { .. } => "Cleaning",
        Phase::Verified => "Verified",
        Phase::Refused(_) => "Refused",
    }
}

/// What the main loop measured so far.
#[derive(Default)]
struct Meter {
    /// Clocks asleep.
    idle: u32,
    /// Frames handed to `on_can_frame`.
    frames: u32,
    /// Clocks spent inside `on_can_frame`.
    frame_clocks: u32,
}

/// Reports a change of the update phase (once per variant, not per page).
fn report_phase(last: &mut Phase, now: Phase, m: &Meter) {
    if discriminant(last) == discriminant(&now) {
        return;
    }
    *last = now;
    link::say(format_args!(
        "phase {} at ops {} busy {} frames {} in {} clocks",
        phase_name(now),
        flash::counts(),
        mps2::now_clocks().wrapping_sub(m.idle),
        m.frames,
        m.frame_clocks
    ));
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
    mps2::write(mps2::backup::BOOT_DECISION, decision);
    link::say(format_args!(
        "boot: decided {:?} app_ok {} reset {:?} in {decision} clocks",
        boot.mode,
        boot.app_ok,
        mps2::reset_cause()
    ));
    let mut link = Link::new();
    let mut m = Meter::default();
    let mut phase = boot.session.phase;
    loop {
        while let Some(r) = link.poll() {
            match r {
                Record::Frame(f) => {
                    let t = mps2::now_clocks();
                    boot.on_can_frame(&mut board, &f);
                    m.frame_clocks = m
                        .frame_clocks
                        .wrapping_add(mps2::now_clocks().wrapping_sub(t));
                    m.frames += 1;
                }
                Record::Cut(c) => flash::arm(c),
                Record::Hang => mps2::stall(),
            }
            report_phase(&mut phase, boot.session.phase, &m);
            if board.reboot_due() {
                system_reset(true);
            }
        }
        let action = boot.poll(&mut board);
        report_phase(&mut phase, boot.session.phase, &m);
        match action {
            BootAction::Busy => {}
            BootAction::Sleep => mps2::sleep(&mut m.idle),
            BootAction::StartApplication { .. } => board.start_application(m.idle),
        }
    }
}
