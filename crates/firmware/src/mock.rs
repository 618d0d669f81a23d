//! A small, allocation-free implementation of every hardware trait, for the host tests, the
//! QEMU harness and as a starting point for the twin. It records what the logic wrote and
//! lets the caller script what the logic reads.

use tessera_protocol::Frame;

use crate::flash::mem::MemFlash;
use crate::flash::{Flash, FlashError};
use crate::hw::{
    Axis, BridgeMode, CanTx, CanTxError, CdsSample, Clock, CurrentAdc, Monitors, PhaseDuties,
    PhasePwm, ResetCause, System, TickRate, Watchdog,
};
use crate::layout::APPLICATION_DATA;

/// Transmit queue depth of the mock (the FDCAN of the G4 has 3 buffers; tests drain often).
pub const TX_DEPTH: usize = 16;

/// Pages of the application data region.
pub const DATA_PAGES: usize = APPLICATION_DATA.count as usize;

/// The mock MCU.
#[derive(Clone)]
pub struct MockHardware {
    /// Flash covering the application's data pages.
    pub flash: MemFlash<DATA_PAGES>,
    /// Last duties written per axis.
    pub duties: [PhaseDuties; 2],
    /// Bridge mode per axis as last commanded.
    pub bridge: [BridgeMode; 2],
    /// Signal-sample ADC code the next `dc_link` returns, per axis.
    pub signal_code: [u16; 2],
    /// Reference-sample ADC code, per axis.
    pub reference_code: [u16; 2],
    /// Frames queued for transmission (oldest first).
    pub tx: [Option<Frame>; TX_DEPTH],
    /// Microsecond clock.
    pub now_us: u32,
    /// Tick rate asked for.
    pub tick_rate: TickRate,
    /// Supply reading, mV.
    pub vdd_mv: u16,
    /// Driver temperature, 0.1 degC.
    pub driver_temp_decic: i16,
    /// Watchdog feeds counted.
    pub feeds: u32,
    /// Reset cause reported.
    pub reset_cause: ResetCause,
    /// MCU unique id.
    pub uid: [u8; 12],
    /// Bootloader reboot requested.
    pub bootloader_requested: bool,
}

impl MockHardware {
    /// Erased flash, 3.3 V, 25 degC, zero current (mid-scale codes).
    pub fn new(uid: [u8; 12]) -> Self {
        Self {
            flash: MemFlash::new(APPLICATION_DATA.first),
            duties: [PhaseDuties::default(); 2],
            bridge: [BridgeMode::Brake; 2],
            signal_code: [2048; 2],
            reference_code: [2048; 2],
            tx: [None; TX_DEPTH],
            now_us: 0,
            tick_rate: TickRate::Normal,
            vdd_mv: 3300,
            driver_temp_decic: 250,
            feeds: 0,
            reset_cause: ResetCause::PowerOn,
            uid,
            bootloader_requested: false,
        }
    }

    /// Sets the DC-link current both CDS samples will show, in ADC codes above the reference.
    pub fn set_current_codes(&mut self, axis: Axis, codes: u16) {
        if let Some(s) = self.signal_code.get_mut(axis.index()) {
            *s = 2048 + codes;
        }
    }

    /// Removes and returns the oldest queued frame.
    pub fn pop_tx(&mut self) -> Option<Frame> {
        let first = self.tx.first().copied().flatten();
        self.tx.rotate_left(1);
        if let Some(last) = self.tx.last_mut() {
            *last = None;
        }
        first
    }
}

impl PhasePwm for MockHardware {
    fn set_duties(&mut self, axis: Axis, duties: PhaseDuties) {
        if let Some(d) = self.duties.get_mut(axis.index()) {
            *d = duties;
        }
        if let Some(b) = self.bridge.get_mut(axis.index()) {
            *b = BridgeMode::Driving;
        }
    }
    fn brake(&mut self, axis: Axis) {
        if let Some(b) = self.bridge.get_mut(axis.index()) {
            *b = BridgeMode::Brake;
        }
    }
    fn outputs_off(&mut self, axis: Axis) {
        if let Some(b) = self.bridge.get_mut(axis.index()) {
            *b = BridgeMode::Off;
        }
    }
}

impl CurrentAdc for MockHardware {
    fn dc_link(&mut self, axis: Axis) -> CdsSample {
        let i = axis.index();
        let s = self.signal_code.get(i).copied().unwrap_or(0);
        let r = self.reference_code.get(i).copied().unwrap_or(0);
        CdsSample {
            signal_sum: u32::from(s),
            reference_sum: u32::from(r),
            pairs: 1,
        }
    }
}

impl CanTx for MockHardware {
    fn transmit(&mut self, frame: &Frame) -> Result<(), CanTxError> {
        let slot = self
            .tx
            .iter_mut()
            .find(|f| f.is_none())
            .ok_or(CanTxError::QueueFull)?;
        *slot = Some(*frame);
        Ok(())
    }
}

impl Monitors for MockHardware {
    fn vdd_mv(&mut self) -> u16 {
        self.vdd_mv
    }
    fn driver_temperature_decic(&mut self) -> i16 {
        self.driver_temp_decic
    }
    fn mcu_temperature_decic(&mut self) -> i16 {
        self.driver_temp_decic - 20
    }
}

impl Watchdog for MockHardware {
    fn feed(&mut self) {
        self.feeds = self.feeds.wrapping_add(1);
    }
}

impl Clock for MockHardware {
    fn now_us(&self) -> u32 {
        self.now_us
    }
    fn set_tick_rate(&mut self, rate: TickRate) {
        self.tick_rate = rate;
    }
}

impl System for MockHardware {
    fn unique_id(&self) -> [u8; 12] {
        self.uid
    }
    fn hardware_id(&self) -> u16 {
        tessera_protocol::image::TESSERA_G431_HARDWARE_ID
    }
    fn reset_cause(&self) -> ResetCause {
        self.reset_cause
    }
    fn request_bootloader(&mut self) {
        self.bootloader_requested = true;
    }
}

impl Flash for MockHardware {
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
