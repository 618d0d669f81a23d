//! The flash file on the host side: the factory image a programmer would write through the
//! debug port (bootloader, a stamped application, the node id), and the read-back after a run
//! (which image the slot holds, what the boot status says). The same `tessera-firmware` code
//! writes and reads the records as the bootloader does, with the `qemu-mps2` layout.

use std::path::Path;

use tessera_firmware::boot::status::{BootRecord, ImageStamp, StatusLog};
use tessera_firmware::flash::{Flash, FlashError};
use tessera_firmware::layout::{
    self, APPLICATION, APPLICATION_IMAGE_MAX, APPLICATION_IMAGE_OFFSET, APPLICATION_VECTOR_TABLE,
    BOOTLOADER, DOUBLE_WORD, FLASH_SIZE, PAGE_SIZE,
};
use tessera_firmware::persist;
use tessera_firmware::record_log::RecordLog;
use tessera_protocol::image::{IMAGE_HEADER_LEN, ImageHeader};
use tessera_protocol::{FirmwareVersion, NodeId, crc::crc32};

use crate::Failure;

/// Size of the file QEMU maps: the whole 16 MiB PSRAM (`mps2.c`: the machine RAM must be
/// exactly that); the flash map is its first 128 KB, the rest stays sparse.
const FILE_LEN: u64 = 16 * 1024 * 1024;

/// The 128 KB flash map in host memory, with the STM32G4's program and erase rules.
#[derive(Clone)]
pub struct FlashFile {
    bytes: Vec<u8>,
}

impl FlashFile {
    /// Erased flash.
    pub fn erased() -> Self {
        Self {
            bytes: vec![0xFF; FLASH_SIZE as usize],
        }
    }

    /// A board as it leaves the factory programmer: `boot` in the bootloader pages and `node`
    /// in the configuration log (commissioning), no application: the bootloader waits in
    /// update mode for its first image.
    pub fn factory(boot: &[u8], node: NodeId) -> Result<Self, Failure> {
        if boot.len() > BOOTLOADER.len_bytes() as usize {
            return Err(Failure::new(format!(
                "bootloader binary is {} B, its pages hold {}",
                boot.len(),
                BOOTLOADER.len_bytes()
            )));
        }
        let mut f = Self::erased();
        f.bytes[..boot.len()].copy_from_slice(boot);
        let flash_err = |e: FlashError| Failure::new(format!("factory flash: {e:?}"));
        let mut log = RecordLog::open(&mut f, layout::CONFIG_LOG, layout::CONFIG_FRAME as u16, 1)
            .map_err(flash_err)?;
        log.append(
            &mut f,
            persist::key::NODE_ID,
            &[node.module(), node.board(), node.positioner()],
        )
        .map_err(|e| Failure::new(format!("factory node id: {e:?}")))?;
        Ok(f)
    }

    /// Writes the file QEMU maps.
    pub fn save(&self, path: &Path) -> Result<(), Failure> {
        let io = |e: std::io::Error| Failure::new(format!("{}: {e}", path.display()));
        std::fs::write(path, &self.bytes).map_err(io)?;
        let file = std::fs::OpenOptions::new()
            .write(true)
            .open(path)
            .map_err(io)?;
        file.set_len(FILE_LEN).map_err(io)
    }

    /// Reads the flash map back from the file.
    pub fn load(path: &Path) -> Result<Self, Failure> {
        use std::io::Read;
        let io = |e: std::io::Error| Failure::new(format!("{}: {e}", path.display()));
        let mut bytes = vec![0u8; FLASH_SIZE as usize];
        std::fs::File::open(path)
            .and_then(|mut f| f.read_exact(&mut bytes))
            .map_err(io)?;
        Ok(Self { bytes })
    }

    /// The newest boot-status record.
    pub fn boot_record(&mut self) -> Result<BootRecord, Failure> {
        let log = StatusLog::open(self).map_err(|e| Failure::new(format!("status: {e:?}")))?;
        log.read(self)
            .map_err(|e| Failure::new(format!("status: {e:?}")))
    }

    /// True if the application slot holds exactly `image`.
    pub fn slot_holds(&self, image: &[u8]) -> bool {
        let at = (APPLICATION.start_offset() + APPLICATION_IMAGE_OFFSET) as usize;
        self.bytes.get(at..at + image.len()) == Some(image)
    }
}

/// The stamp of a verified `image`.
pub fn stamp_of(image: &[u8]) -> ImageStamp {
    ImageStamp {
        len: image.len() as u32,
        crc32: crc32(image),
    }
}

/// `body` (an application binary linked at `APPLICATION_VECTOR_TABLE`) behind its header, for
/// the boot chain's hardware id, after checking that it starts with a vector table whose stack
/// pointer is in RAM and whose reset vector is in the slot.
pub fn pack(body: &[u8], version: FirmwareVersion) -> Result<Vec<u8>, Failure> {
    if body.len() + IMAGE_HEADER_LEN > APPLICATION_IMAGE_MAX as usize {
        return Err(Failure::new(format!(
            "application body {} B does not fit the slot ({} B with the header)",
            body.len(),
            APPLICATION_IMAGE_MAX
        )));
    }
    let (sp, reset) = vector_words(body)?;
    let slot_end = layout::FLASH_BASE + APPLICATION.end_offset();
    if !(0x2000_0000..=0x2040_0000).contains(&sp)
        || !(APPLICATION_VECTOR_TABLE..slot_end).contains(&(reset & !1))
    {
        return Err(Failure::new(format!(
            "application body does not start with its vector table (SP {sp:#x}, reset {reset:#x})"
        )));
    }
    let header = ImageHeader::for_body(
        body,
        tessera_protocol::image::TESSERA_G431_HARDWARE_ID,
        version,
        APPLICATION_VECTOR_TABLE,
    );
    let mut v = header.to_bytes().to_vec();
    v.extend_from_slice(body);
    Ok(v)
}

/// The first two words of a vector table (initial stack pointer, reset vector).
pub fn vector_words(body: &[u8]) -> Result<(u32, u32), Failure> {
    let word = |i: usize| {
        body.get(i * 4..i * 4 + 4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    };
    match (word(0), word(1)) {
        (Some(sp), Some(reset)) => Ok((sp, reset)),
        _ => Err(Failure::new("binary shorter than a vector table")),
    }
}

impl Flash for FlashFile {
    fn read(&mut self, offset: u32, buf: &mut [u8]) -> Result<(), FlashError> {
        let src = self
            .bytes
            .get(offset as usize..offset as usize + buf.len())
            .ok_or(FlashError::OutOfRange {
                offset,
                len: buf.len() as u32,
            })?;
        buf.copy_from_slice(src);
        Ok(())
    }

    fn erase_page(&mut self, page: u16) -> Result<(), FlashError> {
        let start = u32::from(page) * PAGE_SIZE;
        let p = self
            .bytes
            .get_mut(start as usize..(start + PAGE_SIZE) as usize)
            .ok_or(FlashError::Protected { page })?;
        p.fill(0xFF);
        Ok(())
    }

    fn program(&mut self, offset: u32, double_word: [u8; 8]) -> Result<(), FlashError> {
        if !offset.is_multiple_of(DOUBLE_WORD) {
            return Err(FlashError::Misaligned { offset });
        }
        let dw = self
            .bytes
            .get_mut(offset as usize..(offset + DOUBLE_WORD) as usize)
            .ok_or(FlashError::OutOfRange {
                offset,
                len: DOUBLE_WORD,
            })?;
        if dw.iter().any(|b| *b != 0xFF) {
            return Err(FlashError::NotErased { offset });
        }
        dw.copy_from_slice(&double_word);
        Ok(())
    }
}
