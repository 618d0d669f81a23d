//! Where the mock CAN's receive ring lies in the PSRAM and how it is laid out (see
//! `link.rs`): shared, as this one file, by the guest (`bootchain`) and the host harness.

use tessera_firmware::layout::FLASH_BASE;

/// Address of the ring: 1 MB into the PSRAM, far past the 128 KB flash map.
pub const MAILBOX: u32 = FLASH_BASE + 0x0010_0000;
/// Offset of the ring in the PSRAM's file.
pub const MAILBOX_FILE_OFFSET: u64 = (MAILBOX - FLASH_BASE) as u64;
/// Word 0: records written (the harness's count).
pub const HEAD: u32 = 0;
/// Word 1: records taken (the node's count).
pub const TAIL: u32 = 4;
/// Word 2: doorbell bytes the node took (the harness rings only when none is pending, since
/// QEMU passes the socket's bytes on one per main-loop turn).
pub const DOORBELLS: u32 = 8;
/// Offset of slot 0.
pub const SLOTS_OFFSET: u32 = 16;
/// Slots in the ring.
pub const SLOTS: u32 = 4096;
/// Bytes per slot.
pub const SLOT_BYTES: u32 = 16;
