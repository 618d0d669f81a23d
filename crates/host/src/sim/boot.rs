//! The virtual positioner's bootloader and node management: identification, LSS-style UID
//! discovery and id assignment, and the broadcast firmware update (protocol crate docs of
//! `UpdateBegin`, `UpdateData`, `UpdateQueryMissing`, `UpdateEnd`).
//!
//! Flash timing follows the STM32G431 figures the firmware crate uses
//! (`tessera_firmware::layout`): the image is staged in up to 23 pages of 2 KiB, erased once
//! the 8 header chunks are in and accepted (22 ms typical per page, DS12589 t_ERASE), as the
//! firmware's bootloader does (`tessera_firmware::boot`); every 8-byte chunk is
//! one double-word program (82 us typical), shorter than the ~130 us a chunk frame takes on a
//! 1 Mbit/s bus, so programming keeps up with a saturated bus.

use tessera_protocol::image::{IMAGE_HEADER_LEN, ImageHeader, parse_image};
use tessera_protocol::msg::reply::{join_uid, uid_words};
use tessera_protocol::{
    Address, FirmwareVersion, Header, IdentifyPage, Identity, Program, Reply, ReplyCode, Request,
    StatusReport, UpdateProgress, UpdateState,
};

use super::node::{Out, VirtualPositioner};

/// Version the virtual bootloader reports.
pub const BOOTLOADER_VERSION: FirmwareVersion = FirmwareVersion::new(1, 0, 0);
/// Application slot start (the image header's address).
pub const APP_IMAGE_ADDRESS: u32 = tessera_protocol::image::TESSERA_G431_IMAGE_ADDRESS;
/// Largest image, header included.
pub const APP_IMAGE_MAX: u32 = tessera_protocol::image::TESSERA_G431_IMAGE_MAX;
/// Hardware id of the Tessera board.
pub const HARDWARE_ID: u16 = tessera_protocol::image::TESSERA_G431_HARDWARE_ID;
/// Page erase time, s (STM32G4 datasheet typical 22 ms).
pub const PAGE_ERASE_S: f64 = 0.022;
/// Pages of the application slot.
pub const APP_PAGES: usize = 23;
/// Reboot time (bootloader start to listening), s. ASSUMPTION: 5 ms.
pub const REBOOT_S: f64 = 0.005;

/// One node's firmware update session.
#[derive(Debug, Clone, Default)]
pub struct UpdateSession {
    /// Session number and its announced image.
    pub open: Option<(u8, u32, u32)>,
    /// Image bytes received.
    pub image: Vec<u8>,
    /// One bit per chunk received.
    pub have: Vec<u64>,
    /// Chunks still missing.
    pub missing: usize,
    /// Erasing until this time, s.
    pub erase_until: f64,
    /// Refusal (wrong hardware, too large, bad header).
    pub refused: Option<ReplyCode>,
    /// Verified and bootable.
    pub verified: bool,
}

impl UpdateSession {
    /// A session is open and not finished.
    pub fn active(&self) -> bool {
        self.open.is_some() && !self.verified
    }

    fn chunks(&self) -> usize {
        self.have.len() * 64
    }

    fn has(&self, chunk: usize) -> bool {
        self.have
            .get(chunk / 64)
            .is_some_and(|w| w & (1 << (chunk % 64)) != 0)
    }

    fn state(&self, t: f64) -> UpdateState {
        match (&self.open, self.refused, self.verified) {
            (None, _, _) => UpdateState::Idle,
            (_, Some(_), _) => UpdateState::Refused,
            (_, _, true) => UpdateState::Verified,
            _ if !(0..IMAGE_HEADER_LEN / 8).all(|c| self.has(c)) => UpdateState::WaitingHeader,
            _ if t < self.erase_until => UpdateState::Erasing,
            _ if self.missing == 0 => UpdateState::Complete,
            _ => UpdateState::Receiving,
        }
    }

    /// The first missing run at or after `from`.
    fn next_missing(&self, from: usize, total: usize) -> (u16, u16) {
        let mut c = from;
        while c < total && self.has(c) {
            c += 1;
        }
        if c >= total {
            return (0xFFFF, 0);
        }
        let start = c;
        while c < total && !self.has(c) && c - start < 0xFFFF {
            c += 1;
        }
        (start.min(0xFFFE) as u16, (c - start) as u16)
    }
}

impl VirtualPositioner {
    /// Commands both programs handle. Returns true if `req` was one.
    pub(super) fn on_common_request(
        &mut self,
        t: f64,
        h: &Header,
        req: &Request,
        out: &mut Out,
    ) -> bool {
        match *req {
            Request::Status => {
                let r = Reply::Status(self.status_report(t));
                self.reply(h, ReplyCode::Ok, r, out);
            }
            Request::Identify { page } => {
                let r = Reply::Identity(self.identity(page));
                self.reply(h, ReplyCode::Ok, r, out);
            }
            Request::UidSearch { word, bits, value } => self.uid_search(h, word, bits, value, out),
            Request::UidAssign { node } => {
                if self.node.is_none() && self.selected {
                    self.node = Some(node);
                    self.selected = false;
                    self.uid_confirmed = 0;
                    self.reply(h, ReplyCode::Ok, Reply::Ack, out);
                }
            }
            Request::RebootToBootloader => {
                if self.moving(t) {
                    self.reject(t, h, ReplyCode::WrongState, out);
                } else {
                    self.reply(h, ReplyCode::Ok, Reply::Ack, out);
                    if self.program == Program::Application {
                        self.reboot_at = Some((t + REBOOT_S, Program::Bootloader));
                    }
                }
            }
            Request::Stop if self.program == Program::Bootloader || self.node.is_none() => {
                self.reply(h, ReplyCode::Ok, Reply::Ack, out);
            }
            _ => return false,
        }
        true
    }

    fn uid_search(&mut self, h: &Header, word: u8, bits: u8, value: u32, out: &mut Out) {
        if self.node.is_some() || h.address != Address::Unassigned {
            return;
        }
        if word == 0 && bits == 0 {
            self.uid_confirmed = 0;
            self.selected = false;
            return self.reply(h, ReplyCode::Ok, Reply::Ack, out);
        }
        if word != self.uid_confirmed || word > 2 {
            return;
        }
        let mine = uid_words(&self.uid)[usize::from(word)];
        let mask = if bits >= 32 {
            u32::MAX
        } else {
            !(u32::MAX >> bits)
        };
        if mine & mask != value & mask {
            return;
        }
        if bits >= 32 {
            self.uid_confirmed = word + 1;
            self.selected = word == 2;
        }
        self.reply(h, ReplyCode::Ok, Reply::Ack, out);
    }

    /// Bootloader-only commands (and refusals of application commands).
    pub(super) fn on_bootloader_request(
        &mut self,
        t: f64,
        h: &Header,
        req: &Request,
        out: &mut Out,
    ) {
        match *req {
            Request::UpdateBegin {
                session,
                image_len,
                image_crc32,
            } => {
                if image_len > APP_IMAGE_MAX {
                    return self.reject(t, h, ReplyCode::ImageTooLarge, out);
                }
                if (image_len as usize) < IMAGE_HEADER_LEN {
                    return self.reject(t, h, ReplyCode::BadImage, out);
                }
                let chunks = (image_len as usize).div_ceil(8);
                let s = &mut self.update;
                if s.open == Some((session, image_len, image_crc32)) && s.refused.is_none() {
                    // Same session announced again (the host resumes): keep what we have.
                    return self.reply(h, ReplyCode::Ok, Reply::Ack, out);
                }
                *s = UpdateSession {
                    open: Some((session, image_len, image_crc32)),
                    image: vec![0xFF; chunks * 8],
                    have: vec![0; chunks.div_ceil(64)],
                    missing: chunks,
                    // Erased once the header is in and accepted (see `on_update_data`).
                    erase_until: f64::INFINITY,
                    refused: None,
                    verified: false,
                };
                // The image is staged beside the application (firmware `layout::STAGING`), so
                // the running application stays valid until the new one verifies.
                self.reply(h, ReplyCode::Ok, Reply::Ack, out);
            }
            Request::UpdateQueryMissing { from_chunk } => {
                let s = &self.update;
                let Some((session, len, _)) = s.open else {
                    let p = UpdateProgress {
                        state: UpdateState::Idle,
                        session: 0,
                        missing: 0,
                        next_missing: 0xFFFF,
                        run_len: 0,
                    };
                    return self.reply(h, ReplyCode::WrongState, Reply::UpdateProgress(p), out);
                };
                let total = (len as usize).div_ceil(8);
                let (next, run) = s.next_missing(usize::from(from_chunk), total);
                let state = s.state(t);
                let p = UpdateProgress {
                    state,
                    session,
                    missing: s.missing.min(0xFFFF) as u16,
                    next_missing: next,
                    run_len: run,
                };
                let code = match (state, s.refused) {
                    (_, Some(c)) => c,
                    (UpdateState::Erasing, _) => ReplyCode::Busy,
                    _ => ReplyCode::Ok,
                };
                self.reply(h, code, Reply::UpdateProgress(p), out);
            }
            Request::UpdateEnd => self.update_end(t, h, out),
            Request::BootApplication => {
                if self.app_valid {
                    self.reply(h, ReplyCode::Ok, Reply::Ack, out);
                    self.reboot_at = Some((t + REBOOT_S, Program::Application));
                } else {
                    self.reject(t, h, ReplyCode::WrongState, out);
                }
            }
            Request::Telemetry => self.reject(t, h, ReplyCode::UnknownCommand, out),
            _ => self.reject(t, h, ReplyCode::UnknownCommand, out),
        }
    }

    fn update_end(&mut self, t: f64, h: &Header, out: &mut Out) {
        let s = &self.update;
        let Some((_, len, crc)) = s.open else {
            let r = Reply::UpdateVerify {
                crc32: 0,
                missing: 0,
            };
            return self.reply(h, ReplyCode::WrongState, r, out);
        };
        let image = s.image.get(..len as usize).unwrap_or(&[]);
        let computed = tessera_protocol::crc::crc32(image);
        let missing = s.missing.min(0xFFFF) as u16;
        let r = Reply::UpdateVerify {
            crc32: computed,
            missing,
        };
        let code = if let Some(c) = s.refused {
            c
        } else if t < s.erase_until {
            ReplyCode::Busy
        } else if missing > 0 {
            ReplyCode::Incomplete
        } else if computed != crc {
            ReplyCode::ChecksumMismatch
        } else {
            match parse_image(image) {
                Err(_) => ReplyCode::BadImage,
                Ok((hdr, _)) => {
                    match hdr.check_target(HARDWARE_ID, APP_IMAGE_ADDRESS, APP_IMAGE_MAX) {
                        Err(tessera_protocol::image::ImageError::WrongHardware { .. }) => {
                            ReplyCode::WrongHardware
                        }
                        Err(tessera_protocol::image::ImageError::TooLarge { .. }) => {
                            ReplyCode::ImageTooLarge
                        }
                        Err(_) => ReplyCode::BadImage,
                        Ok(()) => {
                            self.app_version = hdr.version;
                            ReplyCode::Ok
                        }
                    }
                }
            }
        };
        if code.is_ok() {
            self.update.verified = true;
            self.app_valid = true;
        } else if !matches!(code, ReplyCode::Busy | ReplyCode::Incomplete) {
            self.update.refused = Some(code);
        }
        self.reply(h, code, r, out);
    }

    /// One firmware chunk of session `session`.
    pub fn on_update_data(&mut self, t: f64, session: u8, chunk: u16, data: [u8; 8]) {
        if self.mute || self.program != Program::Bootloader || self.reboot_at.is_some() {
            return;
        }
        let s = &mut self.update;
        let Some((open, _, _)) = s.open else {
            return;
        };
        let c = usize::from(chunk);
        let header_chunks = IMAGE_HEADER_LEN / 8;
        let header_in = (0..header_chunks).all(|k| s.has(k));
        // The header is held in RAM and checked before anything is erased; body chunks that
        // arrive before the erase is done are lost (the CPU stalls during a page erase) and
        // are reported missing later (firmware `boot` module, "Flash use").
        if open != session || s.refused.is_some() || s.verified {
            return;
        }
        if (!header_in && c >= header_chunks) || (header_in && t < s.erase_until) {
            return;
        }
        if c >= s.chunks() || s.has(c) || c * 8 >= s.image.len() {
            return;
        }
        if let Some(dst) = s.image.get_mut(c * 8..c * 8 + 8) {
            dst.copy_from_slice(&data);
        }
        if let Some(w) = s.have.get_mut(c / 64) {
            *w |= 1 << (c % 64);
        }
        s.missing = s.missing.saturating_sub(1);
        // The header is checked as soon as it is complete: an image for other hardware or
        // with a bad header is refused before anything else is written.
        if (0..IMAGE_HEADER_LEN / 8).all(|k| s.has(k)) && c < IMAGE_HEADER_LEN / 8 {
            let refusal = match ImageHeader::parse(&s.image) {
                Err(_) => Some(ReplyCode::BadImage),
                Ok(hdr) if hdr.hardware_id != HARDWARE_ID => Some(ReplyCode::WrongHardware),
                Ok(hdr) if hdr.image_len() > APP_IMAGE_MAX => Some(ReplyCode::ImageTooLarge),
                Ok(_) => None,
            };
            if refusal.is_some() {
                s.refused = refusal;
            } else {
                let pages = (s.image.len()).div_ceil(2048).min(APP_PAGES);
                s.erase_until = t + PAGE_ERASE_S * pages as f64;
            }
        }
    }
}

impl VirtualPositioner {
    /// The identity page `page`.
    pub(super) fn identity(&self, page: IdentifyPage) -> Identity {
        match page {
            IdentifyPage::Uid0 => {
                let mut b = [0u8; 7];
                b.copy_from_slice(&self.uid[..7]);
                Identity::Uid0(b)
            }
            IdentifyPage::Uid1 => {
                let mut b = [0u8; 5];
                b.copy_from_slice(&self.uid[7..]);
                Identity::Uid1 {
                    uid_tail: b,
                    hardware_id: self.hardware_id,
                }
            }
            // The version page (and any page this model does not know, such as a newer
            // protocol's): what the running program is.
            _ => Identity::Version {
                firmware: if self.program == Program::Application {
                    self.app_version
                } else {
                    super::boot::BOOTLOADER_VERSION
                },
                protocol: tessera_protocol::msg::reply::PROTOCOL_VERSION,
                program: self.program,
            },
        }
    }

    /// Status reply payload at `t`.
    pub(super) fn status_report(&self, t: f64) -> StatusReport {
        StatusReport {
            flags: self.status_at(t),
            selected_slot: self.selected_slot,
            stored_trajectories: self.slots.iter().filter(|s| s.is_some()).count() as u8,
            temperature_c: self.temperature_c,
            last_fault: self.last_fault,
        }
    }

    /// The UID as the two identify pages carry it.
    pub fn uid_pages_join(head: [u8; 7], tail: [u8; 5]) -> [u8; 12] {
        join_uid(head, tail)
    }
}
