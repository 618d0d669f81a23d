//! An slcan adapter in software: speaks Lawicel on a serial device and puts the frames on any
//! [`Transport`]. With a pseudo-terminal pair it lets the real [`super::Slcan`] transport run
//! end to end against a simulated segment, and it lets a CAN tool that speaks slcan
//! (python-can, SavvyCAN, `slcand`) drive the twin (`tessera serve-slcan`).
//!
//! Two dialects, after the adapters they imitate (see the table in [`super`]):
//! [`Dialect::Lawicel`] (CANUSB: every command, `S`/`O`/`Z` only while closed, `C` only while
//! open, transmissions answered `Z\r` and refused while closed) and [`Dialect::Canable`]
//! (CANable/CANtact slcan firmware: no `Z`, `F`, `N` or `L`, a free-text version, every
//! transmission answered `\r`, frames given while closed silently lost). Both answer an empty
//! line `\r`: python-can sends one for "no CAN FD data rate" and ignores the answer.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use super::{PosixSerial, SerialIo, SlcanCodec, SlcanEvent};
use crate::time::BusTime;
use crate::transport::{Transport, TransportError};

/// Which adapter's behaviour to imitate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Dialect {
    /// The Lawicel CANUSB: the reference implementation of the protocol.
    #[default]
    Lawicel,
    /// The stock CANable / CANtact slcan firmware.
    Canable,
}

/// The version text of the emulated CANable (a git hash and the firmware's remote).
pub const CANABLE_VERSION: &str = "b158aa7 github.com/normaldotcom/canable-fw.git";
/// The version answer of the emulated Lawicel adapter (hardware 1.0, software 1.3).
pub const LAWICEL_VERSION: &str = "V1013";

/// What an emulator run saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EmulatorStats {
    /// Frames taken from the serial side and sent on the bus.
    pub to_bus: u64,
    /// Frames from the bus written to the serial side.
    pub to_serial: u64,
    /// Commands refused with BEL.
    pub refused: u64,
    /// Frames the serial side gave while the channel was closed that a CANable loses.
    pub lost_closed: u64,
    /// The CAN channel was still open when the run ended (the host never sent `C`).
    pub left_open: bool,
}

/// The adapter's state between commands.
#[derive(Debug, Default)]
struct Adapter {
    dialect: Dialect,
    open: bool,
    listen_only: bool,
    timestamps: bool,
    stats: EmulatorStats,
}

impl Adapter {
    /// Executes one command line; appends the answer to `out`.
    fn command<T: Transport>(
        &mut self,
        line: &[u8],
        bus: &mut T,
        out: &mut Vec<u8>,
    ) -> Result<(), TransportError> {
        let ok = match self.dialect {
            Dialect::Lawicel => self.lawicel(line, bus, out)?,
            Dialect::Canable => self.canable(line, bus, out)?,
        };
        if ok {
            out.push(b'\r');
        } else {
            self.stats.refused += 1;
            out.push(0x07);
        }
        Ok(())
    }

    fn lawicel<T: Transport>(
        &mut self,
        line: &[u8],
        bus: &mut T,
        out: &mut Vec<u8>,
    ) -> Result<bool, TransportError> {
        let closed = !self.open;
        Ok(match (line.first(), line.len()) {
            (None, _) => true,
            (Some(b'S'), 2) => closed && matches!(line.get(1), Some(b'0'..=b'8')),
            (Some(b'O' | b'L'), 1) if closed => {
                self.open = true;
                self.listen_only = line.first() == Some(&b'L');
                true
            }
            (Some(b'C'), 1) if self.open => {
                self.open = false;
                true
            }
            (Some(b'Z'), 2) if closed && matches!(line.get(1), Some(b'0' | b'1')) => {
                self.timestamps = line.get(1) == Some(&b'1');
                true
            }
            (Some(b'F'), 1) if self.open => {
                out.extend_from_slice(b"F00");
                true
            }
            (Some(b'V'), 1) => {
                out.extend_from_slice(LAWICEL_VERSION.as_bytes());
                true
            }
            (Some(b'N'), 1) => {
                out.extend_from_slice(b"NTSRA");
                true
            }
            (Some(b'T'), _) if self.open && !self.listen_only => {
                let sent = self.transmit(line, bus)?;
                if sent {
                    out.push(b'Z');
                }
                sent
            }
            _ => false,
        })
    }

    fn canable<T: Transport>(
        &mut self,
        line: &[u8],
        bus: &mut T,
        out: &mut Vec<u8>,
    ) -> Result<bool, TransportError> {
        Ok(match line.first() {
            None => true,
            Some(b'O') => {
                self.open = true;
                true
            }
            Some(b'C') => {
                self.open = false;
                true
            }
            Some(b'S') => line.len() == 2 && matches!(line.get(1), Some(b'0'..=b'8')),
            Some(b'm' | b'M' | b'a' | b'A') => true,
            Some(b'V' | b'v') => {
                // The version is a line of its own, then the command's `\r`.
                out.extend_from_slice(CANABLE_VERSION.as_bytes());
                out.push(b'\r');
                true
            }
            Some(b'T') if self.open => self.transmit(line, bus)?,
            Some(b'T') => {
                let valid = matches!(
                    SlcanCodec::parse_frame_line(line),
                    Some(SlcanEvent::Frame(_, None))
                );
                self.stats.lost_closed += u64::from(valid);
                valid
            }
            _ => false,
        })
    }

    /// Puts a `T` line on the bus; false if it is not a valid extended data frame.
    fn transmit<T: Transport>(&mut self, line: &[u8], bus: &mut T) -> Result<bool, TransportError> {
        match SlcanCodec::parse_frame_line(line) {
            Some(SlcanEvent::Frame(f, None)) => {
                bus.send(&f)?;
                self.stats.to_bus += 1;
                Ok(true)
            }
            _ => Ok(false),
        }
    }
}

/// A pseudo-terminal for the emulated adapter: the adapter speaks on `master`, a CAN tool
/// opens [`Pty::path`] as it would `/dev/ttyACM0`.
pub struct Pty {
    /// The adapter's side.
    pub master: PosixSerial,
    /// The device path of the tool's side (`/dev/pts/N`).
    pub path: String,
    /// Held open so that a tool closing the device does not hang the adapter's side up: the
    /// next tool can open it again.
    _slave: std::os::fd::OwnedFd,
}

impl Pty {
    /// Opens a pseudo-terminal pair in raw mode.
    pub fn open() -> std::io::Result<Self> {
        let pair = nix::pty::openpty(None, None).map_err(std::io::Error::from)?;
        let path = nix::unistd::ttyname(&pair.slave)
            .map_err(std::io::Error::from)?
            .to_string_lossy()
            .into_owned();
        // The line settings are the slave's; raw mode on the master sets them for both.
        let master = PosixSerial::from_fd(pair.master)?;
        Ok(Self {
            master,
            path,
            _slave: pair.slave,
        })
    }
}

/// The longest stretch of bus time one turn of the loop runs, so that a bus slower than the
/// wall clock still reads its serial input often.
const MAX_TURN: Duration = Duration::from_millis(20);

/// Runs a Lawicel adapter until `stop` is set or the serial side closes.
pub fn run<S: SerialIo, T: Transport>(
    serial: S,
    bus: T,
    stop: Arc<AtomicBool>,
    poll: Duration,
) -> Result<EmulatorStats, TransportError> {
    run_as(Dialect::Lawicel, serial, bus, stop, poll)
}

/// Runs an adapter of `dialect` until `stop` is set or the serial side closes.
///
/// Each turn waits up to `poll` for serial input, executes complete commands, then lets the
/// bus run on its own clock up to where the wall clock says it should be (at most
/// [`MAX_TURN`] per turn) and forwards what it received (when the channel is open). For a
/// virtual-time segment this paces virtual time at the wall clock, as fast as the simulation
/// can follow.
pub fn run_as<S: SerialIo, T: Transport>(
    dialect: Dialect,
    mut serial: S,
    mut bus: T,
    stop: Arc<AtomicBool>,
    poll: Duration,
) -> Result<EmulatorStats, TransportError> {
    let mut adapter = Adapter {
        dialect,
        ..Adapter::default()
    };
    let mut line: Vec<u8> = Vec::new();
    let io_err = |source| TransportError::Io {
        what: "slcan emulator".into(),
        source,
    };
    let (wall0, bus0) = (Instant::now(), bus.now());
    while !stop.load(Ordering::Relaxed) {
        let mut buf = [0u8; 4096];
        let n = match serial.read_until(&mut buf, Some(poll)) {
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => break,
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => break,
            Err(e) => return Err(io_err(e)),
        };
        let mut out: Vec<u8> = Vec::new();
        for &b in buf.get(..n).unwrap_or(&[]) {
            match b {
                b'\r' => {
                    adapter.command(&line, &mut bus, &mut out)?;
                    line.clear();
                }
                b'\n' => {}
                _ if line.len() < 64 => line.push(b),
                _ => {}
            }
        }
        let target = bus0 + wall0.elapsed();
        let deadline = target.min(bus.now() + MAX_TURN).max(bus.now());
        forward(&mut adapter, &mut bus, deadline, &mut out)?;
        if !out.is_empty() {
            match serial.write_all(&out) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => break,
                Err(e) => return Err(io_err(e)),
            }
        }
    }
    adapter.stats.left_open = adapter.open;
    Ok(adapter.stats)
}

/// Lets the bus run to `deadline`, writing what it received as slcan lines while open.
fn forward<T: Transport>(
    adapter: &mut Adapter,
    bus: &mut T,
    deadline: BusTime,
    out: &mut Vec<u8>,
) -> Result<(), TransportError> {
    while let Some(f) = bus.recv_until(deadline)? {
        if !adapter.open {
            continue;
        }
        let text = if adapter.timestamps {
            let ms = (f.time.as_micros() / 1000 % 60_000) as u16;
            SlcanCodec::encode_frame_stamped(&f.frame, ms)
        } else {
            SlcanCodec::encode_frame(&f.frame)
        };
        out.extend_from_slice(text.as_bytes());
        out.push(b'\r');
        adapter.stats.to_serial += 1;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transport::loopback;
    use tessera_protocol::Frame;

    fn answers(dialect: Dialect, script: &[&str]) -> Vec<String> {
        let (mut bus, _peer) = loopback::pair("lo");
        let mut a = Adapter {
            dialect,
            ..Adapter::default()
        };
        script
            .iter()
            .map(|cmd| {
                let mut out = Vec::new();
                a.command(cmd.as_bytes(), &mut bus, &mut out).unwrap();
                String::from_utf8_lossy(&out).replace('\x07', "BEL")
            })
            .collect()
    }

    #[test]
    fn lawicel_enforces_channel_state() {
        let frame = SlcanCodec::encode_frame(&Frame::new(0x0400_0000, &[1]).unwrap());
        let got = answers(
            Dialect::Lawicel,
            &[
                "C",
                "T04000000101",
                "S8",
                "Z0",
                "O",
                "S8",
                "Z1",
                &frame,
                "F",
                "C",
                "V",
                "",
            ],
        );
        let want = [
            "BEL", "BEL", "\r", "\r", "\r", "BEL", "BEL", "Z\r", "F00\r", "\r", "V1013\r", "\r",
        ];
        assert_eq!(got, want);
    }

    #[test]
    fn canable_refuses_what_its_firmware_lacks() {
        let frame = SlcanCodec::encode_frame(&Frame::new(0x0400_0000, &[1]).unwrap());
        let got = answers(
            Dialect::Canable,
            &["C", "S8", "Z0", "F", "N", "O", &frame, "V", "S9"],
        );
        let v = format!("{CANABLE_VERSION}\r\r");
        let want = [
            "\r",
            "\r",
            "BEL",
            "BEL",
            "BEL",
            "\r",
            "\r",
            v.as_str(),
            "BEL",
        ];
        assert_eq!(got, want);
    }
}
