//! The checks an image passes on the host before any node is asked to leave its application:
//! everything the bootloader would refuse after the reboot is refused here, so that a bad image
//! never leaves a node waiting in its bootloader.

use tessera_protocol::image::{ImageError, ImageHeader, parse_image};

use tessera_protocol::image::{
    TESSERA_G431_IMAGE_ADDRESS as APP_IMAGE_ADDRESS, TESSERA_G431_IMAGE_MAX as APP_IMAGE_MAX,
};

/// Parses `image` and checks it against the application slot of the nodes: header and body
/// CRCs, body length, size (header included) against the slot, and link address against the
/// slot's image address. The hardware id is checked per node, against what each one reports.
pub fn check_image(image: &[u8]) -> Result<ImageHeader, ImageError> {
    let (header, _) = parse_image(image)?;
    // The node's own hardware id is not known yet: check the other two with the image's id.
    header.check_target(header.hardware_id, APP_IMAGE_ADDRESS, APP_IMAGE_MAX)?;
    Ok(header)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::fleet::update::{pack_image, synthetic_body};
    use tessera_protocol::FirmwareVersion;

    const V: FirmwareVersion = FirmwareVersion::new(2, 0, 0);
    const HW: u16 = tessera_protocol::image::TESSERA_G431_HARDWARE_ID;

    #[test]
    fn an_image_that_fills_the_slot_passes_one_byte_more_does_not() {
        let fits = pack_image(&synthetic_body(APP_IMAGE_MAX as usize - 64, 1), HW, V);
        assert_eq!(check_image(&fits).unwrap().version, V);
        let over = pack_image(&synthetic_body(APP_IMAGE_MAX as usize - 63, 1), HW, V);
        assert_eq!(
            check_image(&over),
            Err(ImageError::TooLarge {
                len: APP_IMAGE_MAX + 1,
                max: APP_IMAGE_MAX
            })
        );
    }

    #[test]
    fn an_image_linked_elsewhere_or_corrupt_is_refused() {
        let body = synthetic_body(1000, 2);
        // Linked at the start of flash, not at the slot's address.
        let h = ImageHeader::for_body(&body, HW, V, 0x0800_4000);
        let mut img = h.to_bytes().to_vec();
        img.extend_from_slice(&body);
        assert!(matches!(
            check_image(&img),
            Err(ImageError::WrongLinkAddress { .. })
        ));
        let mut bad = pack_image(&body, HW, V);
        bad[100] ^= 1;
        assert!(matches!(check_image(&bad), Err(ImageError::BodyCrc { .. })));
    }
}
