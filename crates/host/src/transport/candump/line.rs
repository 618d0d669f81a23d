//! Every `candump -L` line that can-utils and python-can write, read from raw bytes.
//!
//! The forms (can-utils `lib.c` and `candump`, `asc2log`; python-can `CanutilsLogWriter`):
//!
//! ```text
//! (1700000000.000100) can0 0C8A4C10#0102          extended data frame
//! (1700000000.000100) can0 123#DEAD               standard data frame
//! (1700000000.000100) can0 0C8A4C10#0102 R        with python-can's / asc2log's direction (R or T)
//! (1700000000.000100) can0 0C8A4C10#R             remote frame (optionally #R<dlc>)
//! (1700000000.000100) can0 0C8A4C10#0102030405060708_C   classic frame with a raw DLC 9-15
//! (1700000000.000100) can0 123##1112233           CAN FD: ## then a flags digit (BRS 1, ESI 2)
//! (1700000000.000100) can0 20000080#0000000000000000     error frame (CAN_ERR_FLAG in the id)
//! ```
//!
//! A line is bytes, not text: a stray non-UTF-8 byte makes that one line unreadable, never the
//! file. Only extended classic data frames of at most 8 bytes are Tessera traffic
//! ([`Record::tessera_frame`]).

use std::fmt;

use tessera_protocol::Frame;

/// `CAN_ERR_FLAG` of `<linux/can.h>`: the identifier of an error frame.
pub const CAN_ERR_FLAG: u32 = 0x2000_0000;

/// Whether a logged frame was received or sent by the logging interface (the optional last
/// field; can-utils and python-can write `R` and `T`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogDirection {
    /// `R`: received.
    Rx,
    /// `T`: transmitted by the logging interface.
    Tx,
}

/// What a line carries.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Body {
    /// A classic data frame.
    Data {
        /// Identifier (11 or 29 bits).
        id: u32,
        /// Written with 8 hex digits (extended) rather than 3.
        extended: bool,
        /// Payload, 0-8 bytes.
        data: Vec<u8>,
        /// A raw DLC of 9-15 given after `_` (payload still 8 bytes).
        len8_dlc: Option<u8>,
    },
    /// A remote-request frame.
    Remote {
        /// Identifier.
        id: u32,
        /// Extended identifier.
        extended: bool,
        /// Requested length.
        dlc: u8,
    },
    /// A CAN FD frame.
    Fd {
        /// Identifier.
        id: u32,
        /// Extended identifier.
        extended: bool,
        /// The flags digit (bit 0 bit-rate switch, bit 1 error-state indicator).
        flags: u8,
        /// Payload, 0-64 bytes.
        data: Vec<u8>,
    },
    /// An error frame: the error class bits of `<linux/can/error.h>` and the 8 detail bytes.
    Error {
        /// Error class (identifier without `CAN_ERR_FLAG`).
        class: u32,
        /// Detail bytes.
        data: Vec<u8>,
    },
}

/// One parsed line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Record {
    /// Timestamp, microseconds (the log's clock, usually since the epoch).
    pub time_us: u64,
    /// Interface name (non-UTF-8 bytes replaced).
    pub interface: String,
    /// The frame.
    pub body: Body,
    /// The optional direction field.
    pub direction: Option<LogDirection>,
}

/// Why a line is not `candump -L`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LineError {
    /// Not `(timestamp) interface frame [R|T]`.
    Shape,
    /// The timestamp is not `(seconds.fraction)`.
    Timestamp,
    /// The identifier is not 3 or 8 hex digits (or 8 digits above 29 bits without the error
    /// flag).
    Identifier,
    /// Data that is not hex digit pairs, or too long for the frame kind.
    Data,
    /// A CAN XL frame (`###`), which this reader does not take apart.
    Xl,
}

impl fmt::Display for LineError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Shape => "not a candump -L line `(seconds.micros) interface ID#DATA [R|T]`",
            Self::Timestamp => "timestamp is not (seconds.fraction)",
            Self::Identifier => "identifier is not 3 or 8 hex digits",
            Self::Data => "data is not hex digit pairs of a valid length",
            Self::Xl => "CAN XL frame: not Tessera traffic",
        })
    }
}

impl std::error::Error for LineError {}

/// Why a well-formed line holds no Tessera frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NotTessera {
    /// 11-bit identifier.
    Standard,
    /// Remote request.
    Remote,
    /// CAN FD.
    Fd,
    /// Error frame.
    Error,
    /// A raw DLC above 8.
    Len8Dlc,
}

impl fmt::Display for NotTessera {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Standard => "standard 11-bit frame: not Tessera traffic",
            Self::Remote => "remote frame: not Tessera traffic",
            Self::Fd => "CAN FD frame: Tessera uses classic CAN",
            Self::Error => "error frame",
            Self::Len8Dlc => "raw DLC above 8: not Tessera traffic",
        })
    }
}

impl Record {
    /// The Tessera frame of an extended classic data frame.
    pub fn tessera_frame(&self) -> Result<Frame, NotTessera> {
        match &self.body {
            Body::Data {
                id,
                extended: true,
                data,
                len8_dlc: None,
            } => Frame::new(*id, data).map_err(|_| NotTessera::Len8Dlc),
            Body::Data { extended: true, .. } => Err(NotTessera::Len8Dlc),
            Body::Data { .. } => Err(NotTessera::Standard),
            Body::Remote { .. } => Err(NotTessera::Remote),
            Body::Fd { .. } => Err(NotTessera::Fd),
            Body::Error { .. } => Err(NotTessera::Error),
        }
    }
}

/// The names of the error classes set in `class` (`<linux/can/error.h>`).
pub fn error_class_names(class: u32) -> Vec<&'static str> {
    const NAMES: [(u32, &str); 10] = [
        (0x001, "TX timeout"),
        (0x002, "lost arbitration"),
        (0x004, "controller problem"),
        (0x008, "protocol violation"),
        (0x010, "transceiver status"),
        (0x020, "no ACK on transmission"),
        (0x040, "bus off"),
        (0x080, "bus error"),
        (0x100, "controller restarted"),
        (0x200, "error counters"),
    ];
    NAMES
        .iter()
        .filter(|(bit, _)| class & bit != 0)
        .map(|(_, n)| *n)
        .collect()
}

fn hex(c: u8) -> Option<u8> {
    (c as char).to_digit(16).and_then(|d| u8::try_from(d).ok())
}

fn hex_u32(s: &[u8]) -> Option<u32> {
    s.iter().try_fold(0u32, |acc, &c| {
        Some(acc.checked_mul(16)? | u32::from(hex(c)?))
    })
}

fn hex_bytes(s: &[u8], max: usize) -> Result<Vec<u8>, LineError> {
    if !s.len().is_multiple_of(2) || s.len() / 2 > max {
        return Err(LineError::Data);
    }
    s.chunks_exact(2)
        .map(|p| match p {
            [hi, lo] => Some((hex(*hi)? << 4) | hex(*lo)?),
            _ => None,
        })
        .collect::<Option<Vec<u8>>>()
        .ok_or(LineError::Data)
}

/// Parses `(seconds.fraction)` into microseconds.
fn timestamp(t: &[u8]) -> Result<u64, LineError> {
    let t = t
        .strip_prefix(b"(")
        .and_then(|t| t.strip_suffix(b")"))
        .ok_or(LineError::Shape)?;
    if !t.contains(&b'.') {
        return Err(LineError::Timestamp);
    }
    seconds_to_us(t).ok_or(LineError::Timestamp)
}

/// Parses `seconds[.fraction]` (digits past the sixth decimal are dropped) into microseconds.
pub fn seconds_to_us(t: &[u8]) -> Option<u64> {
    let (s, frac) = match t.iter().position(|&c| c == b'.') {
        Some(dot) => (&t[..dot], &t[dot + 1..]),
        None => (t, &b"0"[..]),
    };
    let digits = |d: &[u8]| !d.is_empty() && d.iter().all(u8::is_ascii_digit);
    if !digits(s) || !digits(frac) {
        return None;
    }
    let secs = s.iter().try_fold(0u64, |a, &c| {
        a.checked_mul(10)?.checked_add(u64::from(c - b'0'))
    });
    let micros = (0..6).fold(0u64, |a, i| {
        a * 10 + frac.get(i).map_or(0, |c| u64::from(c - b'0'))
    });
    secs.and_then(|s| s.checked_mul(1_000_000))
        .and_then(|s| s.checked_add(micros))
}

fn body(frame: &[u8]) -> Result<Body, LineError> {
    let hash = frame
        .iter()
        .position(|&c| c == b'#')
        .ok_or(LineError::Shape)?;
    let (id_text, rest) = (&frame[..hash], &frame[hash + 1..]);
    if rest.starts_with(b"##") {
        return Err(LineError::Xl);
    }
    let extended = match id_text.len() {
        3 => false,
        8 => true,
        _ => return Err(LineError::Identifier),
    };
    let raw = hex_u32(id_text).ok_or(LineError::Identifier)?;
    if extended && raw & CAN_ERR_FLAG != 0 {
        return Ok(Body::Error {
            class: raw & !CAN_ERR_FLAG,
            data: hex_bytes(rest, 8)?,
        });
    }
    if raw > 0x1FFF_FFFF {
        return Err(LineError::Identifier);
    }
    if let Some(fd) = rest.strip_prefix(b"#") {
        let (&flags, data) = fd.split_first().ok_or(LineError::Data)?;
        return Ok(Body::Fd {
            id: raw,
            extended,
            flags: hex(flags).ok_or(LineError::Data)?,
            data: hex_bytes(data, 64)?,
        });
    }
    if let Some(r) = rest.strip_prefix(b"R").or_else(|| rest.strip_prefix(b"r")) {
        let dlc = match r {
            [] => 0,
            [d] => hex(*d).filter(|d| *d <= 15).ok_or(LineError::Data)?,
            _ => return Err(LineError::Data),
        };
        return Ok(Body::Remote {
            id: raw,
            extended,
            dlc,
        });
    }
    let (data, len8_dlc) = match rest.iter().position(|&c| c == b'_') {
        Some(u) => {
            let dlc = match &rest[u + 1..] {
                [d] => hex(*d).filter(|d| *d > 8).ok_or(LineError::Data)?,
                _ => return Err(LineError::Data),
            };
            let data = hex_bytes(&rest[..u], 8)?;
            if data.len() != 8 {
                return Err(LineError::Data);
            }
            (data, Some(dlc))
        }
        None => (hex_bytes(rest, 8)?, None),
    };
    Ok(Body::Data {
        id: raw,
        extended,
        data,
        len8_dlc,
    })
}

/// Parses one line (without its line end; a trailing `\r` is accepted).
pub fn parse(line: &[u8]) -> Result<Record, LineError> {
    let mut fields = line
        .split(|c| c.is_ascii_whitespace())
        .filter(|f| !f.is_empty());
    let (ts, interface, frame) = match (fields.next(), fields.next(), fields.next()) {
        (Some(a), Some(b), Some(c)) => (a, b, c),
        _ => return Err(LineError::Shape),
    };
    let direction = match (fields.next(), fields.next()) {
        (None, _) => None,
        (Some(b"R" | b"r"), None) => Some(LogDirection::Rx),
        (Some(b"T" | b"t"), None) => Some(LogDirection::Tx),
        _ => return Err(LineError::Shape),
    };
    Ok(Record {
        time_us: timestamp(ts)?,
        interface: String::from_utf8_lossy(interface).into_owned(),
        body: body(frame)?,
        direction,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(s: &str) -> Result<Record, LineError> {
        parse(s.as_bytes())
    }

    #[test]
    fn reads_every_writer_form() {
        let r = p("(1436509052.249713) can0 0C8A4C10#0102").unwrap();
        assert_eq!(r.time_us, 1_436_509_052_249_713);
        assert_eq!(r.interface, "can0");
        assert_eq!(r.direction, None);
        assert_eq!(
            r.tessera_frame(),
            Ok(Frame::new(0x0C8A_4C10, &[1, 2]).unwrap())
        );
        let r = p("(1797933779.230668) can0 0C8A4C10#0102 R").unwrap();
        assert_eq!(r.direction, Some(LogDirection::Rx));
        assert!(r.tessera_frame().is_ok());
        assert_eq!(
            p("(0.000000) vcan0 00000001#AB T\r").unwrap().direction,
            Some(LogDirection::Tx)
        );
        assert_eq!(
            p("(1.5) can0 123#DEAD").unwrap().tessera_frame(),
            Err(NotTessera::Standard)
        );
        let r = p("(1.5) can0 12345678#R R").unwrap();
        assert_eq!(
            r.body,
            Body::Remote {
                id: 0x1234_5678,
                extended: true,
                dlc: 0
            }
        );
        assert!(matches!(
            p("(1.5) can0 123#R8").unwrap().body,
            Body::Remote { dlc: 8, .. }
        ));
        let r = p("(1.5) can0 20000080#0000000000000000").unwrap();
        assert_eq!(
            r.body,
            Body::Error {
                class: 0x80,
                data: vec![0; 8]
            }
        );
        assert_eq!(error_class_names(0x80 | 0x40), ["bus off", "bus error"]);
        let r = p("(1.5) can0 123##1112233 R").unwrap();
        assert_eq!(
            r.body,
            Body::Fd {
                id: 0x123,
                extended: false,
                flags: 1,
                data: vec![0x11, 0x22, 0x33]
            }
        );
        let r = p("(1.5) can0 0C8A4C10#0102030405060708_C").unwrap();
        assert_eq!(r.tessera_frame(), Err(NotTessera::Len8Dlc));
        // Nine fractional digits (nanoseconds) and one are both read.
        assert_eq!(p("(2.123456789) can0 123#").unwrap().time_us, 2_123_456);
        assert_eq!(p("(2.5) can0 123#").unwrap().time_us, 2_500_000);
    }

    #[test]
    fn refuses_what_is_not_a_line() {
        assert_eq!(p("1.5 can0 00000001#00"), Err(LineError::Shape));
        assert_eq!(p("(x.5) can0 00000001#00"), Err(LineError::Timestamp));
        assert_eq!(p("(1.5) can0 00000123#0"), Err(LineError::Data));
        assert_eq!(p("(1.5) can0 0000012G#00"), Err(LineError::Identifier));
        assert_eq!(p("(1.5) can0 40000000#00"), Err(LineError::Identifier));
        assert_eq!(p("(1.5) can0 1234#00"), Err(LineError::Identifier));
        assert_eq!(p("(1.5) can0 00000001#00 X"), Err(LineError::Shape));
        assert_eq!(p("(1.5) can0 00000001#00 R extra"), Err(LineError::Shape));
        assert_eq!(p("(1.5) can0 123###00"), Err(LineError::Xl));
        assert_eq!(
            p("(1.5) can0 00000001#000102030405060708"),
            Err(LineError::Data)
        );
        assert_eq!(
            parse(b"(1.5) can\xff0 0C8A4C10#01").unwrap().interface,
            "can\u{fffd}0"
        );
        assert_eq!(parse(b"(1.5) can0 0C8A4C10#0\xff"), Err(LineError::Data));
        assert_eq!(
            p("(99999999999999999999.5) can0 123#"),
            Err(LineError::Timestamp)
        );
    }
}
