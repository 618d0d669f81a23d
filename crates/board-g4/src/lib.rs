//! # tessera-board-g4
//!
//! The Tessera positioner on an STM32G431: two binaries, `tessera-boot` (the bootloader, pages
//! 0-11) and `tessera-app` (the application, in the slot of `tessera_firmware::layout`), and
//! the peripheral bindings of every hardware trait of `tessera_firmware::hw`. All decisions
//! live in `tessera-firmware`; this crate only moves bits between registers and the entry
//! points (`Positioner::*`, `Bootloader::*`). Built for `thumbv7em-none-eabihf` only:
//! `cd crates/board-g4 && cargo build --release`.
//!
//! ## Pin assignment (LQFP48 / UFQFPN48; the single table of the board)
//!
//! | pin | function | to | notes |
//! |---|---|---|---|
//! | PA8, PA9, PA10 | TIM1_CH1-3 (AF6) | alpha DRV8316 INHA, INHB, INHC | PCB pull-downs: low at reset |
//! | PB6 | TIM8_CH1 (AF5) | beta DRV8316 INHA | pull-down |
//! | PB8 | TIM8_CH2 (AF10) | beta DRV8316 INHB | pull-down; PB8 is also BOOT0: keep the pull-down or clear nSWBOOT0 |
//! | PB9 | TIM8_CH3 (AF10) | beta DRV8316 INHC | pull-down |
//! | PB10 | GPIO out | alpha DRV8316 INLA+INLB+INLC (tied) | PCB pull-up: enabled at reset, so INH low = brake |
//! | PB11 | GPIO out | beta DRV8316 INLA+INLB+INLC (tied) | pull-up |
//! | PB12 | GPIO out | both DRV8316 nSLEEP | driven high (awake) |
//! | PA0 | ADC1_IN1 (analog) | alpha DC-link INA output through the RC filter (1.5 kOhm, 100 nF) | injected rank 1, TIM1 TRGO2, x16 |
//! | PA1 | ADC12_IN2 (analog) | alpha INA REF net | injected rank 2, x16 |
//! | PA6 | ADC2_IN3 (analog) | beta DC-link INA output through the RC filter | injected rank 1, TIM8 TRGO2, x16 |
//! | PA7 | ADC2_IN4 (analog) | beta INA REF net | injected rank 2, x16 |
//! | PA11, PA12 | FDCAN1_RX, FDCAN1_TX (AF9) | the board's shared CAN transceiver | |
//! | PB0 | EXTI0, pull-up | board sync line (active low) | falling edge = `on_sync_edge` |
//! | PF0, PF1 | OSC_IN, OSC_OUT | 24 MHz crystal (ASSUMPTION) | FDCAN kernel clock, PLL input |
//! | PA13, PA14 | SWDIO, SWCLK | programming header / bed of nails | probe-rs |
//! | internal | ADC1_IN16, ADC1_IN18 | temperature sensor, VREFINT | monitors |
//! | PB7 | PVD_IN (analog) | 12 V input through 130 kOhm / 20 kOhm (ASSUMPTION) | PVD, trips below ~9.1 V |
//! | internal | PVD (EXTI16) | PVD_IN < VREFINT (input < ~9.1 V) | `on_brownout` |
//!
//! The reset state is the contract's "braked, never driving": every INH pin is an input held
//! low by its pull-down and every INL pin high by its pull-up until the timers take over with
//! duties 0. The bootloader never touches these pins.
//!
//! ## Clocks and timing
//!
//! 24 MHz crystal -> PLL 170 MHz (range 1 boost) for core, buses and timers; FDCAN from the
//! crystal (24 MHz: prescaler 1, 24 quanta, 1 + 17 + 6: 1 Mbit/s at 75.0 %); ADC at HCLK/4 =
//! 42.5 MHz synchronous. TIM1/TIM8 centre-aligned 20 kHz (ARR 4250), TIM3 counts 10 TIM1
//! underflows per 2 kHz tick, TIM2 counts microseconds. The bootloader runs at 24 MHz from the
//! crystal. Every figure is derived and checked at compile time in [`config`].
//!
//! ## Interrupts (one priority, as `Positioner` requires)
//!
//! | vector | source | calls |
//! |---|---|---|
//! | TIM3 | tick (update) | `Positioner::on_tick` |
//! | FDCAN1_IT0 | new frame in RX FIFO 0 or 1 | `on_can_frame` for every frame waiting |
//! | EXTI0 | sync falling edge | `on_sync_edge` |
//! | PVD_PVM | 12 V input below ~9.1 V (PVD_IN) | `on_brownout` |
//! | SysTick | only after `request_bootloader` | reset once the TX queue drained |
//! | NMI | flash ECC double error | [`flash::on_nmi`] |
//!
//! All four application sources run at NVIC priority 1 (RTIC tasks sharing the node), so no
//! entry point preempts another; the main loop calls `on_idle` with them masked, then sleeps
//! with `WFI` (race-free: interrupts are disabled across the check and the `WFI`).
//!
//! ## Targeting a larger G4
//!
//! The flash map is `tessera_firmware::layout` (the linker scripts are generated from it by
//! `build.rs`) and the RAM size is `RAM_BYTES` in `build.rs`. For a G474 (512 KB, 128 KB RAM)
//! or G491 (512 KB, 112 KB): change the `stm32g431` HAL feature in `Cargo.toml`, the flash size
//! and region sizes in `layout.rs` (the pages stay 2 KB in single-bank mode; the application
//! slot and staging area can grow to the 48 KB goal and beyond), `RAM_BYTES`, and check the pin
//! table against the part's package. Nothing else here depends on the size.

#![no_std]
#![deny(unsafe_code)]
#![warn(missing_docs)]
#![deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

pub mod adc;
pub mod app_board;
pub mod boot_board;
pub mod can;
pub mod config;
pub mod flash;
pub mod handover;
pub mod pwm;
pub mod system;
pub mod timebase;

/// Panic handler of both binaries: a panic means the loop can no longer be trusted, so stop
/// feeding the watchdog. The IWDG resets the MCU within 50 ms and the application boots with
/// `ResetCause::Watchdog`: both axes braked, a watchdog fault reported (paper, "Reliability").
/// The PWM keeps the last voltage vector until then (the hold state).
#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    cortex_m::interrupt::disable();
    loop {
        cortex_m::asm::nop();
    }
}
