//! The internal-flash map of the STM32G431 (128 KB, 64 pages of 2 KB, 64-bit double-word
//! programming with ECC; RM0440 section 5.3). Both programs (bootloader and application) and the
//! board-support crate take every address from here.
//!
//! | pages | bytes | region |
//! |---|---|---|
//! | 0-11 | 24 KB | bootloader (the board-g4 binary links to ~21.3 KB with its HAL) |
//! | 12-34 | 46 KB | application slot: image (64-byte header + body) at [`APPLICATION_IMAGE_OFFSET`], so the body's vector table is 512-byte aligned; images up to 46,656 B |
//! | 35-36 | 4 KB | boot status (two pages, so that a power cut while one is erased leaves the other) |
//! | 37-59 | 46 KB | trajectory store: 4 frames of 512 B per page, 50 slots ([`TRAJECTORY_SLOTS`]); also the firmware-update staging area ([`STAGING`]), so an update erases the stored trajectories |
//! | 60-61 | 4 KB | configuration and calibration log (128 B frames) |
//! | 62-63 | 4 KB | joint-position log (32 B frames): move ends and the brown-out save |
//!
//! Timing (STM32G431 datasheet DS12589, "Flash memory characteristics"): programming one double
//! word takes 81.7 us typical, 90.8 us maximum; erasing a page 22 ms typical, 24.5 ms maximum. The
//! G431 has a single bank: the CPU stalls on instruction fetch while the flash is busy, so the
//! logic erases only from [`crate::Positioner::on_idle`] when no axis moves, and the brown-out
//! save only programs into a page that is already erased.

/// Base address of the internal flash in the Cortex-M address map (RM0440 2.2.2).
#[cfg(not(feature = "qemu-mps2"))]
pub const FLASH_BASE: u32 = 0x0800_0000;
/// Base address of the flash model of the QEMU boot-chain build (`crates/firmware/qemu`): the
/// same map placed at the 16 MB PSRAM of QEMU's `mps2-an386` (0x2100_0000, QEMU
/// `hw/arm/mps2.c`), the machine RAM that QEMU can back with a file, so the flash survives a
/// killed QEMU. Nothing else in the layout changes.
#[cfg(feature = "qemu-mps2")]
pub const FLASH_BASE: u32 = 0x2100_0000;
/// Total size of the flash in bytes.
pub const FLASH_SIZE: u32 = 128 * 1024;
/// Erase granularity.
pub const PAGE_SIZE: u32 = 2048;
/// Number of pages.
pub const PAGE_COUNT: u16 = (FLASH_SIZE / PAGE_SIZE) as u16;
/// Programming granularity: one 64-bit double word (with 8 ECC bits), written once per erase.
pub const DOUBLE_WORD: u32 = 8;

/// Typical time to program one double word, microseconds (DS12589).
pub const DOUBLE_WORD_PROGRAM_TYP_US: u32 = 82;
/// Maximum time to program one double word, microseconds (DS12589: 90.8 us).
pub const DOUBLE_WORD_PROGRAM_MAX_US: u32 = 91;
/// Maximum time to erase one page, microseconds (DS12589: 24.47 ms).
pub const PAGE_ERASE_MAX_US: u32 = 24_500;

/// A half-open range of pages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PageRange {
    /// First page.
    pub first: u16,
    /// Number of pages.
    pub count: u16,
}

impl PageRange {
    /// Byte offset (from [`FLASH_BASE`]) of the first page.
    pub const fn start_offset(self) -> u32 {
        self.first as u32 * PAGE_SIZE
    }
    /// Size in bytes.
    pub const fn len_bytes(self) -> u32 {
        self.count as u32 * PAGE_SIZE
    }
    /// Byte offset one past the end.
    pub const fn end_offset(self) -> u32 {
        self.start_offset() + self.len_bytes()
    }
    /// True if `page` lies inside.
    pub const fn contains(self, page: u16) -> bool {
        page >= self.first && page < self.first + self.count
    }
}

/// The bootloader.
pub const BOOTLOADER: PageRange = PageRange {
    first: 0,
    count: 12,
};
/// The application image slot.
pub const APPLICATION: PageRange = PageRange {
    first: 12,
    count: 23,
};
/// Boot-status flag pages (owned by the bootloader).
pub const BOOT_STATUS: PageRange = PageRange {
    first: 35,
    count: 2,
};
/// Stored trajectories.
pub const TRAJECTORIES: PageRange = PageRange {
    first: 37,
    count: 23,
};
/// Where the bootloader receives a new image before copying it into [`APPLICATION`]: the
/// trajectory store, page for page the same size as the slot (see `crate::boot`).
pub const STAGING: PageRange = TRAJECTORIES;

/// Byte offset of the image (its 64-byte header) inside [`APPLICATION`] and [`STAGING`]. The
/// Cortex-M4 VTOR needs the vector table aligned to its size rounded up to a power of two
/// (ARMv7-M ARM B3.2.5; the G431's 16 + 102 vectors = 472 B -> 512 B), and the image format puts
/// the table right after the header, so the header ends on a 512-byte boundary.
pub const APPLICATION_IMAGE_OFFSET: u32 = 512 - 64;
/// Largest image (header included) the slot holds.
pub const APPLICATION_IMAGE_MAX: u32 = APPLICATION.len_bytes() - APPLICATION_IMAGE_OFFSET;
/// Address of the application's vector table (the linker script's `ORIGIN` of the body and the
/// image header's link address).
pub const APPLICATION_VECTOR_TABLE: u32 =
    FLASH_BASE + APPLICATION.start_offset() + APPLICATION_IMAGE_OFFSET + 64;
// The slot the host addresses images to (a wire fact of tessera-protocol) is this layout's.
#[cfg(not(feature = "qemu-mps2"))]
const _: () = assert!(
    FLASH_BASE + APPLICATION.start_offset() + APPLICATION_IMAGE_OFFSET
        == tessera_protocol::image::TESSERA_G431_IMAGE_ADDRESS
        && APPLICATION_IMAGE_MAX == tessera_protocol::image::TESSERA_G431_IMAGE_MAX
);

/// Configuration and calibration records.
pub const CONFIG_LOG: PageRange = PageRange {
    first: 60,
    count: 2,
};
/// Last joint positions.
pub const POSITION_LOG: PageRange = PageRange {
    first: 62,
    count: 2,
};

/// Frame size of the trajectory store (one trajectory of up to 2 x 50 waypoints per frame).
pub const TRAJECTORY_FRAME: u32 = 512;
/// Frame size of the configuration log.
pub const CONFIG_FRAME: u32 = 128;
/// Frame size of the position log (4 double words: the brown-out save programs 4 x 91 us).
pub const POSITION_FRAME: u32 = 32;

/// Trajectory slots a positioner stores (a wire fact: the protocol's slot range); 23 pages x 4
/// frames = 92 frames hold them with the two erased pages the log keeps in reserve (see
/// [`crate::record_log`]).
pub use tessera_protocol::trajectory::TRAJECTORY_SLOTS;

/// Pages the application may erase and program (everything it owns is contiguous).
pub const APPLICATION_DATA: PageRange = PageRange {
    first: TRAJECTORIES.first,
    count: PAGE_COUNT - TRAJECTORIES.first,
};

const _: () = {
    assert!(BOOTLOADER.first + BOOTLOADER.count == APPLICATION.first);
    assert!(APPLICATION.first + APPLICATION.count == BOOT_STATUS.first);
    assert!(BOOT_STATUS.first + BOOT_STATUS.count == TRAJECTORIES.first);
    assert!(TRAJECTORIES.first + TRAJECTORIES.count == CONFIG_LOG.first);
    assert!(CONFIG_LOG.first + CONFIG_LOG.count == POSITION_LOG.first);
    assert!(POSITION_LOG.first + POSITION_LOG.count == PAGE_COUNT);
    assert!(APPLICATION_DATA.first + APPLICATION_DATA.count == PAGE_COUNT);
    // The staging area holds any image the slot holds, at the same offset.
    assert!(STAGING.count == APPLICATION.count);
    assert!(APPLICATION_VECTOR_TABLE.is_multiple_of(512));
    assert!(APPLICATION_IMAGE_OFFSET.is_multiple_of(DOUBLE_WORD));
    // Live slots must fit in the frames outside the two reserve pages.
    assert!(
        TRAJECTORY_SLOTS as u32 <= (TRAJECTORIES.count as u32 - 2) * (PAGE_SIZE / TRAJECTORY_FRAME)
    );
};
