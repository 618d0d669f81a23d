//! The slcan text codec: frame lines to and from [`Frame`]s, and the byte stream of a link cut
//! into events. Shared by the host transport ([`super::Slcan`]) and the software adapter
//! ([`super::emulator`]).

use tessera_protocol::Frame;

/// Longest line kept (a `T` line with a timestamp is 1 + 8 + 1 + 16 + 4 = 30 characters; a
/// version text may be longer). Longer lines are truncated.
const MAX_LINE: usize = 96;

/// One thing an slcan adapter (or host) sent, decoded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SlcanEvent {
    /// A received extended frame, with the adapter's millisecond timestamp if enabled.
    Frame(Frame, Option<u16>),
    /// A standard (11-bit) or remote frame: not Tessera traffic.
    StandardFrame,
    /// `\r`: the last command succeeded (CANable firmware also answers a transmission so).
    Ack,
    /// BEL: the last command failed or is not implemented.
    Nack,
    /// `Z\r` / `z\r`: a frame was queued for transmission (Lawicel).
    TxAck,
    /// `Fxx\r`: status flags (bit 0 receive FIFO full, 1 transmit FIFO full, 2 error warning,
    /// 3 data overrun, 5 error passive, 6 arbitration lost, 7 bus error).
    Status(u8),
    /// Any other text line: a version (`V1013`, or CANable's `<git hash> <remote>`), a serial
    /// number (`N...`), or something this code does not understand.
    Text(String),
}

/// Encodes commands and decodes the byte stream of an slcan link.
#[derive(Debug, Default)]
pub struct SlcanCodec {
    line: Vec<u8>,
}

fn hex(v: u32, digits: usize, out: &mut String) {
    for i in (0..digits).rev() {
        let d = (v >> (4 * i)) & 0xF;
        out.push(char::from_digit(d, 16).unwrap_or('0').to_ascii_uppercase());
    }
}

pub(crate) fn parse_hex(s: &[u8]) -> Option<u32> {
    if s.is_empty() || s.len() > 8 {
        return None;
    }
    s.iter().try_fold(0u32, |acc, c| {
        Some((acc << 4) | char::from(*c).to_digit(16)?)
    })
}

impl SlcanCodec {
    /// A codec with an empty line buffer.
    pub fn new() -> Self {
        Self::default()
    }

    /// The `T` command that sends `frame` (without the trailing `\r`).
    pub fn encode_frame(frame: &Frame) -> String {
        let mut s = String::with_capacity(1 + 8 + 1 + 16 + 4);
        s.push('T');
        hex(frame.id(), 8, &mut s);
        hex(frame.len() as u32, 1, &mut s);
        for b in frame.data() {
            hex(u32::from(*b), 2, &mut s);
        }
        s
    }

    /// A received-frame line with the 16-bit millisecond timestamp appended (`Z1` mode).
    pub fn encode_frame_stamped(frame: &Frame, ms: u16) -> String {
        let mut s = Self::encode_frame(frame);
        hex(u32::from(ms), 4, &mut s);
        s
    }

    /// Parses a `T`/`t`/`R`/`r` line (without `\r`): the frame and the optional timestamp.
    pub fn parse_frame_line(line: &[u8]) -> Option<SlcanEvent> {
        let (kind, rest) = line.split_first()?;
        let (id_len, extended, remote) = match kind {
            b'T' => (8, true, false),
            b't' => (3, false, false),
            b'R' => (8, true, true),
            b'r' => (3, false, true),
            _ => return None,
        };
        let id = parse_hex(rest.get(..id_len)?)?;
        let dlc = parse_hex(rest.get(id_len..id_len + 1)?)? as usize;
        if dlc > 8 {
            return None;
        }
        let data_len = if remote { 0 } else { 2 * dlc };
        let data_hex = rest.get(id_len + 1..id_len + 1 + data_len)?;
        let tail = rest.get(id_len + 1 + data_len..)?;
        let ts = match tail.len() {
            0 => None,
            4 => Some(parse_hex(tail)? as u16),
            _ => return None,
        };
        if !extended || remote {
            return Some(SlcanEvent::StandardFrame);
        }
        let mut data = [0u8; 8];
        for (d, pair) in data.iter_mut().zip(data_hex.chunks_exact(2)) {
            *d = parse_hex(pair)? as u8;
        }
        let frame = Frame::new(id, data.get(..dlc)?).ok()?;
        Some(SlcanEvent::Frame(frame, ts))
    }

    /// Feeds bytes from the adapter; calls `out` for every complete event.
    pub fn feed(&mut self, bytes: &[u8], mut out: impl FnMut(SlcanEvent)) {
        for &b in bytes {
            match b {
                0x07 => {
                    self.line.clear();
                    out(SlcanEvent::Nack);
                }
                b'\r' | b'\n' => {
                    if b == b'\n' && self.line.is_empty() {
                        continue;
                    }
                    let ev = Self::decode_line(&self.line);
                    self.line.clear();
                    out(ev);
                }
                _ if self.line.len() < MAX_LINE => self.line.push(b),
                _ => {}
            }
        }
    }

    fn decode_line(line: &[u8]) -> SlcanEvent {
        match line.first() {
            None => SlcanEvent::Ack,
            Some(b'z' | b'Z') if line.len() == 1 => SlcanEvent::TxAck,
            Some(b'T' | b't' | b'R' | b'r') => {
                Self::parse_frame_line(line).unwrap_or_else(|| Self::text(line))
            }
            Some(b'F') if line.len() == 3 => line
                .get(1..3)
                .and_then(parse_hex)
                .map_or_else(|| Self::text(line), |v| SlcanEvent::Status(v as u8)),
            _ => Self::text(line),
        }
    }

    fn text(line: &[u8]) -> SlcanEvent {
        SlcanEvent::Text(String::from_utf8_lossy(line).into_owned())
    }
}

/// The `S` digit for a bit rate. `S7` is 800 kbit/s on Lawicel adapters and 750 kbit/s on
/// CANable firmware, so both rates map to it.
pub fn bitrate_code(bitrate: u32) -> Option<u8> {
    Some(match bitrate {
        10_000 => 0,
        20_000 => 1,
        50_000 => 2,
        100_000 => 3,
        125_000 => 4,
        250_000 => 5,
        500_000 => 6,
        750_000 | 800_000 => 7,
        1_000_000 => 8,
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encodes_extended_frames() {
        let f = Frame::new(0x0C8A_4C10, &[0x01, 0xAB]).unwrap();
        assert_eq!(SlcanCodec::encode_frame(&f), "T0C8A4C10201AB");
        let e = Frame::new(0x1FFF_FFFF, &[]).unwrap();
        assert_eq!(SlcanCodec::encode_frame(&e), "T1FFFFFFF0");
        assert_eq!(
            SlcanCodec::encode_frame_stamped(&e, 0xEA5F),
            "T1FFFFFFF0EA5F"
        );
    }

    #[test]
    fn decodes_a_stream() {
        let mut c = SlcanCodec::new();
        let mut evs = Vec::new();
        c.feed(
            b"\r\x07Z\rT0C8A4C10201AB\rT000000101010203\rt1230\rF08\rV1013\rXYZ\rR123456780\r",
            |e| evs.push(e),
        );
        c.feed(b"T00000001", |e| evs.push(e));
        c.feed(b"1FF\r", |e| evs.push(e));
        let f = Frame::new(0x0C8A_4C10, &[0x01, 0xAB]).unwrap();
        assert_eq!(evs[0], SlcanEvent::Ack);
        assert_eq!(evs[1], SlcanEvent::Nack);
        assert_eq!(evs[2], SlcanEvent::TxAck);
        assert_eq!(evs[3], SlcanEvent::Frame(f, None));
        // 1 data byte, then a timestamp 0x0203.
        assert_eq!(
            evs[4],
            SlcanEvent::Frame(Frame::new(0x10, &[0x01]).unwrap(), Some(0x0203))
        );
        assert_eq!(evs[5], SlcanEvent::StandardFrame);
        assert_eq!(evs[6], SlcanEvent::Status(0x08));
        assert_eq!(evs[7], SlcanEvent::Text("V1013".into()));
        assert_eq!(evs[8], SlcanEvent::Text("XYZ".into()));
        assert_eq!(evs[9], SlcanEvent::StandardFrame, "remote frame");
        assert_eq!(
            evs[10],
            SlcanEvent::Frame(Frame::new(1, &[0xFF]).unwrap(), None)
        );
    }

    #[test]
    fn timestamps_are_parsed() {
        let e = SlcanCodec::parse_frame_line(b"T000000102AABBEA5F").unwrap();
        assert_eq!(
            e,
            SlcanEvent::Frame(Frame::new(0x10, &[0xAA, 0xBB]).unwrap(), Some(0xEA5F))
        );
        assert!(
            SlcanCodec::parse_frame_line(b"T0000001090000").is_none(),
            "dlc 9"
        );
        assert!(
            SlcanCodec::parse_frame_line(b"T3000000000").is_none(),
            "id > 29 bits"
        );
        assert_eq!(bitrate_code(1_000_000), Some(8));
        assert_eq!(bitrate_code(750_000), Some(7));
        assert_eq!(bitrate_code(333), None);
    }
}
