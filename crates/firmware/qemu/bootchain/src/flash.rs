//! The flash model: the G431 flash map of `tessera_firmware::layout`, at `FLASH_BASE`
//! (0x2100_0000), in QEMU's PSRAM, which the harness backs with a shared file: every store is in
//! the file at once, so killing QEMU is a power cut and the next QEMU starts from the flash
//! as it was. Semantics of the STM32G4 controller that the logic relies on (RM0440 5.3):
//! page erase to `0xFF`, one program per erased double word (`NotErased` otherwise),
//! double-word alignment, write protection of what the running program does not own.
//!
//! Not modelled: program and erase times (QEMU's RAM is instant; the harness measures
//! instructions, and the in-memory tests of `tessera-firmware` cover timing and torn words).
//!
//! A power cut can be armed ([`CutPoint`]): before the chosen operation the model reports
//! `CUT` to the harness and stops ([`crate::mps2::power_down`]) until QEMU is killed. The
//! model counts every operation by region since reset ([`OpCounts`]), so that the harness can
//! place cuts at the boundaries the bootloader reports (see `bin/boot.rs`).

use core::cell::Cell;

use critical_section::Mutex;
use tessera_firmware::flash::{Flash, FlashError};
use tessera_firmware::layout::{
    self, DOUBLE_WORD, FLASH_BASE, FLASH_SIZE, PAGE_COUNT, PAGE_SIZE, PageRange,
};

use crate::{link, mps2};

/// Erases and programs since reset, by region of `tessera_firmware::layout`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct OpCounts {
    /// Application slot: erases, programs.
    pub app: (u32, u32),
    /// Boot-status pages.
    pub status: (u32, u32),
    /// Staging area (the trajectory store).
    pub staging: (u32, u32),
    /// Configuration and position logs.
    pub logs: (u32, u32),
}

impl core::fmt::Display for OpCounts {
    /// `app E/P status E/P staging E/P logs E/P`, the line format the harness parses.
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "app {}/{} status {}/{} staging {}/{} logs {}/{}",
            self.app.0,
            self.app.1,
            self.status.0,
            self.status.1,
            self.staging.0,
            self.staging.1,
            self.logs.0,
            self.logs.1
        )
    }
}

static COUNTS: Mutex<Cell<OpCounts>> = Mutex::new(Cell::new(OpCounts {
    app: (0, 0),
    status: (0, 0),
    staging: (0, 0),
    logs: (0, 0),
}));

/// The operations counted since reset.
pub fn counts() -> OpCounts {
    critical_section::with(|cs| COUNTS.borrow(cs).get())
}

fn count(kind: OpKind, page: u16) {
    critical_section::with(|cs| {
        let cell = COUNTS.borrow(cs);
        let mut c = cell.get();
        let slot = if layout::APPLICATION.contains(page) {
            &mut c.app
        } else if layout::BOOT_STATUS.contains(page) {
            &mut c.status
        } else if layout::STAGING.contains(page) {
            &mut c.staging
        } else {
            &mut c.logs
        };
        match kind {
            OpKind::Erase => slot.0 += 1,
            OpKind::Program => slot.1 += 1,
        }
        cell.set(c);
    });
}

/// Kind of flash operation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OpKind {
    /// Page erase.
    Erase,
    /// Double-word program.
    Program,
}

/// Where to cut the power: before the `nth` (from 0) operation of `kind` in `pages` pages
/// from `first_page`, counted from the moment the cut was armed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CutPoint {
    /// Operation kind.
    pub kind: OpKind,
    /// First page of the range.
    pub first_page: u16,
    /// Pages in the range.
    pub pages: u16,
    /// Index of the operation to cut before.
    pub nth: u32,
}

/// The armed cut and the operations counted so far.
static ARMED: Mutex<Cell<Option<(CutPoint, u32)>>> = Mutex::new(Cell::new(None));

/// Arms `cut` (replacing any armed one).
pub fn arm(cut: CutPoint) {
    critical_section::with(|cs| ARMED.borrow(cs).set(Some((cut, 0))));
    link::say(format_args!("armed cut {cut:?} at ops {}", counts()));
}

fn before(kind: OpKind, page: u16) {
    let hit = critical_section::with(|cs| {
        let cell = ARMED.borrow(cs);
        let (cut, seen) = cell.get()?;
        let inside = page >= cut.first_page && page < cut.first_page.saturating_add(cut.pages);
        if kind != cut.kind || !inside {
            return None;
        }
        if seen == cut.nth {
            return Some(cut);
        }
        cell.set(Some((cut, seen + 1)));
        None
    });
    if let Some(cut) = hit {
        cortex_m::interrupt::disable();
        link::say(format_args!("CUT {:?} page {page} n {}", cut.kind, cut.nth));
        mps2::power_down();
    }
    count(kind, page);
}

/// The flash as one program sees it: it may erase and program only `writable`.
pub struct FlashModel {
    writable: PageRange,
}

impl FlashModel {
    /// A view that may change the pages of `writable`.
    pub const fn new(writable: PageRange) -> Self {
        Self { writable }
    }

    fn check_range(offset: u32, len: u32) -> Result<(), FlashError> {
        match offset.checked_add(len) {
            Some(end) if end <= FLASH_SIZE => Ok(()),
            _ => Err(FlashError::OutOfRange { offset, len }),
        }
    }

    fn check_writable(&self, page: u16) -> Result<(), FlashError> {
        if page < PAGE_COUNT && self.writable.contains(page) {
            Ok(())
        } else {
            Err(FlashError::Protected { page })
        }
    }
}

#[allow(unsafe_code)]
fn load(offset: u32) -> u8 {
    // SAFETY: offset < FLASH_SIZE (checked by every caller): a byte of the 128 KB flash model
    // at FLASH_BASE inside QEMU's 16 MB PSRAM, which no linker section of RAM covers. Volatile:
    // the other program or the previous QEMU wrote it.
    unsafe { core::ptr::read_volatile((FLASH_BASE + offset) as *const u8) }
}

#[allow(unsafe_code)]
fn store_word(offset: u32, word: u32) {
    // SAFETY: a word-aligned offset < FLASH_SIZE, checked by every caller, in a page the
    // program owns (write protection checked); code runs from other pages (the bootloader's or
    // the application's own, which they never erase), so no executing instruction changes.
    unsafe { core::ptr::write_volatile((FLASH_BASE + offset) as *mut u32, word) }
}

impl Flash for FlashModel {
    fn read(&mut self, offset: u32, buf: &mut [u8]) -> Result<(), FlashError> {
        Self::check_range(offset, buf.len() as u32)?;
        for (i, b) in buf.iter_mut().enumerate() {
            *b = load(offset + i as u32);
        }
        Ok(())
    }

    fn erase_page(&mut self, page: u16) -> Result<(), FlashError> {
        self.check_writable(page)?;
        before(OpKind::Erase, page);
        let start = u32::from(page) * PAGE_SIZE;
        for w in 0..PAGE_SIZE / 4 {
            store_word(start + w * 4, u32::MAX);
        }
        Ok(())
    }

    fn program(&mut self, offset: u32, double_word: [u8; 8]) -> Result<(), FlashError> {
        if !offset.is_multiple_of(DOUBLE_WORD) {
            return Err(FlashError::Misaligned { offset });
        }
        Self::check_range(offset, DOUBLE_WORD)?;
        self.check_writable((offset / PAGE_SIZE) as u16)?;
        if (0..DOUBLE_WORD).any(|i| load(offset + i) != 0xFF) {
            return Err(FlashError::NotErased { offset });
        }
        before(OpKind::Program, (offset / PAGE_SIZE) as u16);
        let [a, b, c, d, e, f, g, h] = double_word;
        store_word(offset, u32::from_le_bytes([a, b, c, d]));
        store_word(offset + 4, u32::from_le_bytes([e, f, g, h]));
        Ok(())
    }
}
