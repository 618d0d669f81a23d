//! The application's footprint: every entry point of [`Positioner`] linked against a
//! do-nothing board (all reads opaque to the optimiser), so `arm-none-eabi-size` reports what
//! the real application costs in flash and static RAM. Running it loops forever; it is built,
//! not run.
#![no_std]
#![no_main]

use core::hint::black_box;

use cortex_m_rt::entry;
use tessera_firmware::flash::{Flash, FlashError};
use tessera_firmware::hw::{
    Axis, CanTx, CanTxError, CdsSample, Clock, CurrentAdc, Monitors, PhaseDuties, PhasePwm,
    ResetCause, System, TickRate, Watchdog,
};
use tessera_firmware::{Config, Positioner};
use tessera_protocol::Frame;

#[panic_handler]
fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
    loop {}
}

/// Stand-in peripherals: every value read goes through `black_box`.
struct Board;

impl PhasePwm for Board {
    fn set_duties(&mut self, axis: Axis, duties: PhaseDuties) {
        black_box((axis, duties));
    }
    fn brake(&mut self, axis: Axis) {
        black_box(axis);
    }
    fn outputs_off(&mut self, axis: Axis) {
        black_box(axis);
    }
}
impl CurrentAdc for Board {
    fn dc_link(&mut self, axis: Axis) -> CdsSample {
        black_box(axis);
        black_box(CdsSample::default())
    }
}
impl CanTx for Board {
    fn transmit(&mut self, frame: &Frame) -> Result<(), CanTxError> {
        black_box(frame);
        black_box(Ok(()))
    }
}
impl Monitors for Board {
    fn vdd_mv(&mut self) -> u16 {
        black_box(3300)
    }
    fn driver_temperature_decic(&mut self) -> i16 {
        black_box(250)
    }
    fn mcu_temperature_decic(&mut self) -> i16 {
        black_box(250)
    }
}
impl Watchdog for Board {
    fn feed(&mut self) {
        black_box(());
    }
}
impl Clock for Board {
    fn now_us(&self) -> u32 {
        black_box(0)
    }
    fn set_tick_rate(&mut self, rate: TickRate) {
        black_box(rate);
    }
}
impl System for Board {
    fn unique_id(&self) -> [u8; 12] {
        black_box([0; 12])
    }
    fn hardware_id(&self) -> u16 {
        black_box(tessera_protocol::image::TESSERA_G431_HARDWARE_ID)
    }
    fn reset_cause(&self) -> ResetCause {
        black_box(ResetCause::PowerOn)
    }
    fn request_bootloader(&mut self) {
        black_box(());
    }
}
impl Flash for Board {
    fn read(&mut self, offset: u32, buf: &mut [u8]) -> Result<(), FlashError> {
        buf.fill(black_box(0xFF));
        black_box(offset);
        Ok(())
    }
    fn erase_page(&mut self, page: u16) -> Result<(), FlashError> {
        black_box(page);
        black_box(Ok(()))
    }
    fn program(&mut self, offset: u32, double_word: [u8; 8]) -> Result<(), FlashError> {
        black_box((offset, double_word));
        black_box(Ok(()))
    }
}

#[entry]
fn main() -> ! {
    let mut hw = Board;
    let mut p = Positioner::new(Config::default());
    p.boot(&mut hw);
    loop {
        p.on_tick(&mut hw);
        if let Ok(f) = Frame::new(black_box(0), &black_box([0u8; 8])) {
            p.on_can_frame(&mut hw, &f);
        }
        if black_box(false) {
            p.on_sync_edge(&mut hw);
        }
        if black_box(false) {
            p.on_brownout(&mut hw);
        }
        p.on_idle(&mut hw);
        black_box(&p);
    }
}
