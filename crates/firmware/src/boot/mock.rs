//! A mock MCU for the bootloader: the in-memory flash of [`crate::flash::mem`] over every page
//! the bootloader touches (application slot to the end of the flash, 112 KB), a transmit
//! queue, a settable clock and the boot-request register. Used by the host tests, the
//! segment simulator ([`super::sim`]) and the `tessera bench update-model` command.

use tessera_protocol::Frame;
use tessera_protocol::image::ImageHeader;
use tessera_protocol::units::FirmwareVersion;

use super::BootControl;
use super::status::{Activity, BootRecord, ImageStamp, StatusLog};
use crate::flash::mem::MemFlash;
use crate::flash::{Flash, FlashError};
use crate::hw::{CanTx, CanTxError, Clock, ResetCause, System, TickRate, Watchdog};
use crate::layout::{self, APPLICATION, PAGE_COUNT};

/// Pages the mock flash models: from the application slot to the last page.
pub const BOOT_MOCK_PAGES: usize = (PAGE_COUNT - APPLICATION.first) as usize;

/// Transmit queue depth (the G4's FDCAN has 3 TX buffers; the mock is deeper so that tests
/// can send bursts of requests before draining).
pub const BOOT_TX_DEPTH: usize = 8;

/// Hardware id of the mock: the Tessera STM32G431 board's.
pub const MOCK_HARDWARE_ID: u16 = tessera_protocol::image::TESSERA_G431_HARDWARE_ID;

/// The mock MCU.
#[derive(Clone)]
pub struct MockBootHardware {
    /// Flash from the application slot on.
    pub flash: MemFlash<BOOT_MOCK_PAGES>,
    /// Frames queued for transmission, oldest first.
    pub tx: [Option<Frame>; BOOT_TX_DEPTH],
    /// Microsecond clock.
    pub now_us: u32,
    /// Watchdog feeds.
    pub feeds: u32,
    /// MCU unique id.
    pub uid: [u8; 12],
    /// Hardware id reported.
    pub hardware_id: u16,
    /// Reset cause reported.
    pub reset_cause: ResetCause,
    /// The boot-request register (`TAMP_BKP0R == BOOT_REQUEST_MAGIC` on the chip).
    pub boot_request: bool,
}

impl MockBootHardware {
    /// Erased flash, empty queue, clock at zero.
    pub fn new(uid: [u8; 12]) -> Self {
        Self {
            flash: MemFlash::new(APPLICATION.first),
            tx: [None; BOOT_TX_DEPTH],
            now_us: 0,
            feeds: 0,
            uid,
            hardware_id: MOCK_HARDWARE_ID,
            reset_cause: ResetCause::PowerOn,
            boot_request: false,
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

    /// Writes `image` into the application slot and stamps it, as a factory would through the
    /// debug port (the flash operations count like any others).
    pub fn install_directly(&mut self, image: &[u8]) -> Result<(), FlashError> {
        let base = super::slot::Region::Application.image_offset();
        let pages = super::slot::pages_for(image.len() as u32);
        for p in APPLICATION.first..APPLICATION.first + pages {
            self.flash.erase_page(p)?;
        }
        for (i, c) in image.chunks(8).enumerate() {
            let mut dw = [0xFF; 8];
            dw.get_mut(..c.len()).unwrap_or(&mut []).copy_from_slice(c);
            if dw != [0xFF; 8] {
                self.flash.program(base + i as u32 * 8, dw)?;
            }
        }
        let stamp = ImageStamp {
            len: image.len() as u32,
            crc32: tessera_protocol::crc::crc32(image),
        };
        let mut log = StatusLog::open(&mut self.flash)?;
        log.write(
            &mut self.flash,
            &BootRecord {
                app: Some(stamp),
                activity: Activity::None,
            },
        )
        .map_err(|e| match e {
            crate::record_log::LogError::Flash(f) => f,
            _ => FlashError::Controller(0),
        })
    }

    /// The image bytes in the application slot (`len` bytes from the image offset).
    pub fn application_bytes(&mut self, len: u32, out: &mut [u8]) -> Result<(), FlashError> {
        let n = (len as usize).min(out.len());
        self.flash.read(
            super::slot::Region::Application.image_offset(),
            out.get_mut(..n).unwrap_or(&mut []),
        )
    }
}

/// The 64-byte header of an image whose `body` is linked for this layout's application slot.
pub fn image_header(body: &[u8], hardware_id: u16, version: FirmwareVersion) -> [u8; 64] {
    ImageHeader::for_body(body, hardware_id, version, layout::APPLICATION_VECTOR_TABLE).to_bytes()
}

impl CanTx for MockBootHardware {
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

impl Clock for MockBootHardware {
    fn now_us(&self) -> u32 {
        self.now_us
    }
    fn set_tick_rate(&mut self, _rate: TickRate) {}
}

impl Watchdog for MockBootHardware {
    fn feed(&mut self) {
        self.feeds = self.feeds.wrapping_add(1);
    }
}

impl System for MockBootHardware {
    fn unique_id(&self) -> [u8; 12] {
        self.uid
    }
    fn hardware_id(&self) -> u16 {
        self.hardware_id
    }
    fn reset_cause(&self) -> ResetCause {
        self.reset_cause
    }
    fn request_bootloader(&mut self) {
        self.boot_request = true;
    }
}

impl BootControl for MockBootHardware {
    fn take_boot_request(&mut self) -> bool {
        core::mem::take(&mut self.boot_request)
    }
}

impl Flash for MockBootHardware {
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
