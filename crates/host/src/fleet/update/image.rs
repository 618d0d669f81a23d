//! Making images for tests, benchmarks and `tessera firmware pack`.

use tessera_protocol::FirmwareVersion;
use tessera_protocol::image::ImageHeader;

/// Wraps an application binary `body` in the Tessera image header (for the virtual
/// positioners' slot: link address right after the 64-byte header at the slot start).
pub fn pack_image(body: &[u8], hardware_id: u16, version: FirmwareVersion) -> Vec<u8> {
    let link = tessera_protocol::image::TESSERA_G431_IMAGE_ADDRESS
        + tessera_protocol::image::IMAGE_HEADER_LEN as u32;
    let h = ImageHeader::for_body(body, hardware_id, version, link);
    let mut v = h.to_bytes().to_vec();
    v.extend_from_slice(body);
    v
}

/// A deterministic pseudo-random application body of `len` bytes (benchmarks and tests).
pub fn synthetic_body(len: usize, seed: u64) -> Vec<u8> {
    use rand::{RngCore, SeedableRng};
    let mut v = vec![0u8; len];
    rand_chacha::ChaCha8Rng::seed_from_u64(seed).fill_bytes(&mut v);
    v
}
