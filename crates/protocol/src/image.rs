//! The firmware image format: a 64-byte header followed by the body (the application binary,
//! starting with its vector table).
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 4 | magic `b"TSFW"` |
//! | 4 | 2 | format version (1) |
//! | 6 | 2 | header length (64) |
//! | 8 | 2 | hardware id the image is built for |
//! | 10 | 2 | flags (reserved, 0) |
//! | 12 | 4 | firmware version (`major << 24 \| minor << 16 \| patch`) |
//! | 16 | 4 | body length, bytes |
//! | 20 | 4 | CRC-32/ISO-HDLC of the body |
//! | 24 | 4 | link address of the body (the application slot it was linked for) |
//! | 28 | 32 | signature (reserved for a future Ed25519 or ECDSA-P256 signature; zero today) |
//! | 60 | 4 | CRC-32/ISO-HDLC of bytes 0..60 |
//!
//! All fields little-endian. The bootloader programs the header with the body, so the stored
//! copy is what it validates at every boot (paper: "CRC-protected firmware images preventing
//! execution of corrupted code").

use core::fmt;

use crate::crc::crc32;
use crate::units::FirmwareVersion;

/// Image magic, `b"TSFW"`.
pub const IMAGE_MAGIC: [u8; 4] = *b"TSFW";
/// Hardware id of the Tessera positioner board (STM32G431, after its part number): what the
/// board's `identify` reports and the images built for it carry.
pub const TESSERA_G431_HARDWARE_ID: u16 = 0x0431;
/// Where the Tessera board's application image starts (its header's address, which an image
/// built for the board carries): flash at 0x0800_0000 (RM0440 2.2), the application slot from
/// page 12 of 2 KiB, and the header 448 bytes in, so that the vector table after it is 512-byte
/// aligned for VTOR (ARMv7-M ARM B3.2.5). The firmware's flash layout is checked against it.
pub const TESSERA_G431_IMAGE_ADDRESS: u32 = 0x0800_0000 + 12 * 2048 + 448;
/// Largest image, header included, the Tessera board's application slot (23 pages of 2 KiB from
/// [`TESSERA_G431_IMAGE_ADDRESS`]) holds: 46,656 bytes.
pub const TESSERA_G431_IMAGE_MAX: u32 = 23 * 2048 - 448;
/// Current header format.
pub const IMAGE_FORMAT_VERSION: u16 = 1;
/// Header length in bytes.
pub const IMAGE_HEADER_LEN: usize = 64;

/// Why an image is refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageError {
    /// Fewer bytes than a header.
    TooShort {
        /// Bytes available.
        got: usize,
    },
    /// The first four bytes are not `TSFW`.
    BadMagic([u8; 4]),
    /// A header format this code does not know.
    UnsupportedFormat(u16),
    /// A header length other than 64.
    BadHeaderLength(u16),
    /// Reserved flags set.
    ReservedFlags(u16),
    /// Header CRC mismatch.
    HeaderCrc {
        /// CRC stored in the header.
        stored: u32,
        /// CRC computed over the header bytes.
        computed: u32,
    },
    /// The body length in the header differs from the bytes present.
    BodyLength {
        /// Length declared.
        declared: u32,
        /// Bytes present.
        actual: usize,
    },
    /// Body CRC mismatch.
    BodyCrc {
        /// CRC stored in the header.
        stored: u32,
        /// CRC computed over the body.
        computed: u32,
    },
    /// Built for other hardware.
    WrongHardware {
        /// Hardware id in the image.
        image: u16,
        /// Hardware id of the node.
        node: u16,
    },
    /// Does not fit the application slot.
    TooLarge {
        /// Image length, header included.
        len: u32,
        /// Slot size.
        max: u32,
    },
    /// Linked for another address.
    WrongLinkAddress {
        /// Address in the header.
        image: u32,
        /// Application slot address.
        slot: u32,
    },
}

impl fmt::Display for ImageError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::TooShort { got } => write!(
                f,
                "{got} bytes is shorter than the {IMAGE_HEADER_LEN}-byte image header"
            ),
            Self::BadMagic(m) => write!(
                f,
                "magic {m:02X?} is not \"TSFW\": not a Tessera firmware image"
            ),
            Self::UnsupportedFormat(v) => write!(
                f,
                "image format {v} is not supported (this build reads {IMAGE_FORMAT_VERSION})"
            ),
            Self::BadHeaderLength(n) => write!(f, "header length {n}, expected {IMAGE_HEADER_LEN}"),
            Self::ReservedFlags(x) => write!(f, "reserved header flags {x:#06x} set"),
            Self::HeaderCrc { stored, computed } => {
                write!(
                    f,
                    "header CRC-32 {stored:#010x} but the header computes to {computed:#010x}: header corrupt"
                )
            }
            Self::BodyLength { declared, actual } => {
                write!(
                    f,
                    "header declares a {declared}-byte body but {actual} bytes follow"
                )
            }
            Self::BodyCrc { stored, computed } => {
                write!(
                    f,
                    "body CRC-32 {stored:#010x} but the body computes to {computed:#010x}: image corrupt"
                )
            }
            Self::WrongHardware { image, node } => {
                write!(
                    f,
                    "image is for hardware {image:#06x}, the node is {node:#06x}"
                )
            }
            Self::TooLarge { len, max } => write!(
                f,
                "image of {len} bytes exceeds the {max}-byte application slot"
            ),
            Self::WrongLinkAddress { image, slot } => {
                write!(
                    f,
                    "image linked at {image:#010x}, the application slot is at {slot:#010x}"
                )
            }
        }
    }
}

impl core::error::Error for ImageError {}

/// A parsed header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageHeader {
    /// Hardware the image is built for.
    pub hardware_id: u16,
    /// Firmware version.
    pub version: FirmwareVersion,
    /// Body length in bytes.
    pub body_len: u32,
    /// CRC-32 of the body.
    pub body_crc32: u32,
    /// Address the body was linked for.
    pub link_address: u32,
    /// Signature bytes (zero until signing exists).
    pub signature: [u8; 32],
}

fn le_u16(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([
        b.get(at).copied().unwrap_or(0),
        b.get(at + 1).copied().unwrap_or(0),
    ])
}

fn le_u32(b: &[u8], at: usize) -> u32 {
    let g = |k| b.get(at + k).copied().unwrap_or(0);
    u32::from_le_bytes([g(0), g(1), g(2), g(3)])
}

impl ImageHeader {
    /// A header for `body`.
    pub fn for_body(
        body: &[u8],
        hardware_id: u16,
        version: FirmwareVersion,
        link_address: u32,
    ) -> Self {
        Self {
            hardware_id,
            version,
            body_len: body.len() as u32,
            body_crc32: crc32(body),
            link_address,
            signature: [0; 32],
        }
    }

    /// The 64 header bytes.
    pub fn to_bytes(&self) -> [u8; IMAGE_HEADER_LEN] {
        let mut h = [0u8; IMAGE_HEADER_LEN];
        fn put(h: &mut [u8], at: usize, bytes: &[u8]) {
            for (d, s) in h.iter_mut().skip(at).zip(bytes) {
                *d = *s;
            }
        }
        put(&mut h, 0, &IMAGE_MAGIC);
        put(&mut h, 4, &IMAGE_FORMAT_VERSION.to_le_bytes());
        put(&mut h, 6, &(IMAGE_HEADER_LEN as u16).to_le_bytes());
        put(&mut h, 8, &self.hardware_id.to_le_bytes());
        put(&mut h, 12, &self.version.to_u32().to_le_bytes());
        put(&mut h, 16, &self.body_len.to_le_bytes());
        put(&mut h, 20, &self.body_crc32.to_le_bytes());
        put(&mut h, 24, &self.link_address.to_le_bytes());
        put(&mut h, 28, &self.signature);
        let crc = crc32(h.get(..60).unwrap_or(&[]));
        put(&mut h, 60, &crc.to_le_bytes());
        h
    }

    /// Parses and checks the first 64 bytes of `bytes` (the body is not looked at).
    pub fn parse(bytes: &[u8]) -> Result<Self, ImageError> {
        let h: &[u8; IMAGE_HEADER_LEN] = bytes
            .get(..IMAGE_HEADER_LEN)
            .and_then(|h| h.try_into().ok())
            .ok_or(ImageError::TooShort { got: bytes.len() })?;
        let magic = [h[0], h[1], h[2], h[3]];
        if magic != IMAGE_MAGIC {
            return Err(ImageError::BadMagic(magic));
        }
        let format = le_u16(h, 4);
        if format != IMAGE_FORMAT_VERSION {
            return Err(ImageError::UnsupportedFormat(format));
        }
        let hlen = le_u16(h, 6);
        if usize::from(hlen) != IMAGE_HEADER_LEN {
            return Err(ImageError::BadHeaderLength(hlen));
        }
        let stored = le_u32(h, 60);
        let computed = crc32(h.get(..60).unwrap_or(&[]));
        if stored != computed {
            return Err(ImageError::HeaderCrc { stored, computed });
        }
        let flags = le_u16(h, 10);
        if flags != 0 {
            return Err(ImageError::ReservedFlags(flags));
        }
        let mut signature = [0u8; 32];
        for (d, s) in signature.iter_mut().zip(h.iter().skip(28)) {
            *d = *s;
        }
        Ok(Self {
            hardware_id: le_u16(h, 8),
            version: FirmwareVersion::from_u32(le_u32(h, 12)),
            body_len: le_u32(h, 16),
            body_crc32: le_u32(h, 20),
            link_address: le_u32(h, 24),
            signature,
        })
    }

    /// Whole image length, header included.
    pub fn image_len(&self) -> u32 {
        self.body_len.saturating_add(IMAGE_HEADER_LEN as u32)
    }

    /// Checks that the image suits a node: hardware id, slot size, link address.
    pub fn check_target(
        &self,
        hardware_id: u16,
        slot_address: u32,
        slot_len: u32,
    ) -> Result<(), ImageError> {
        if self.hardware_id != hardware_id {
            return Err(ImageError::WrongHardware {
                image: self.hardware_id,
                node: hardware_id,
            });
        }
        if self.image_len() > slot_len {
            return Err(ImageError::TooLarge {
                len: self.image_len(),
                max: slot_len,
            });
        }
        if self.link_address != slot_address.wrapping_add(IMAGE_HEADER_LEN as u32) {
            return Err(ImageError::WrongLinkAddress {
                image: self.link_address,
                slot: slot_address.wrapping_add(IMAGE_HEADER_LEN as u32),
            });
        }
        Ok(())
    }
}

/// Parses a whole image and checks the body against the header. Returns the header and body.
pub fn parse_image(bytes: &[u8]) -> Result<(ImageHeader, &[u8]), ImageError> {
    let header = ImageHeader::parse(bytes)?;
    let body = bytes.get(IMAGE_HEADER_LEN..).unwrap_or(&[]);
    if body.len() != header.body_len as usize {
        return Err(ImageError::BodyLength {
            declared: header.body_len,
            actual: body.len(),
        });
    }
    let computed = crc32(body);
    if computed != header.body_crc32 {
        return Err(ImageError::BodyCrc {
            stored: header.body_crc32,
            computed,
        });
    }
    Ok((header, body))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(body: &[u8]) -> ([u8; 64], ImageHeader) {
        let h = ImageHeader::for_body(
            body,
            TESSERA_G431_HARDWARE_ID,
            FirmwareVersion::new(1, 2, 3),
            0x0800_4040,
        );
        (h.to_bytes(), h)
    }

    #[test]
    fn round_trip_and_errors() {
        let body = [7u8; 100];
        let (hb, h) = image(&body);
        let mut img = [0u8; 164];
        img[..64].copy_from_slice(&hb);
        img[64..].copy_from_slice(&body);
        assert_eq!(parse_image(&img), Ok((h, &body[..])));
        assert_eq!(
            h.check_target(TESSERA_G431_HARDWARE_ID, 0x0800_4000, 48 * 1024),
            Ok(())
        );
        assert!(matches!(
            h.check_target(TESSERA_G431_HARDWARE_ID + 1, 0x0800_4000, 48 * 1024),
            Err(ImageError::WrongHardware { .. })
        ));
        assert!(matches!(
            h.check_target(TESSERA_G431_HARDWARE_ID, 0x0800_4000, 100),
            Err(ImageError::TooLarge { .. })
        ));
        assert!(matches!(
            h.check_target(TESSERA_G431_HARDWARE_ID, 0x0800_8000, 48 * 1024),
            Err(ImageError::WrongLinkAddress { .. })
        ));

        assert_eq!(
            parse_image(&img[..10]),
            Err(ImageError::TooShort { got: 10 })
        );
        assert!(matches!(
            parse_image(&img[..163]),
            Err(ImageError::BodyLength {
                declared: 100,
                actual: 99
            })
        ));
        let mut bad = img;
        bad[100] ^= 1;
        assert!(matches!(parse_image(&bad), Err(ImageError::BodyCrc { .. })));
        let mut bad = img;
        bad[9] ^= 1;
        assert!(matches!(
            parse_image(&bad),
            Err(ImageError::HeaderCrc { .. })
        ));
        let mut bad = img;
        bad[0] = b'X';
        assert!(matches!(parse_image(&bad), Err(ImageError::BadMagic(_))));
    }
}
