//! The serial device under an slcan adapter.

use std::fs::{File, OpenOptions};
use std::io::{self, Read, Write};
use std::os::fd::{AsFd, AsRawFd, OwnedFd, RawFd};
use std::time::Duration;

use nix::poll::{PollFd, PollFlags, PollTimeout, poll};
use nix::sys::termios::{self, BaudRate, SetArg};

/// The serial rate used unless told otherwise (the rate of the Lawicel CANUSB's UART and what
/// python-can assumes; USB CDC adapters such as the CANable ignore it).
pub const DEFAULT_BAUD: u32 = 115_200;

/// Serial rates a POSIX serial device can be set to here, baud.
pub const SERIAL_BAUDS: &[u32] = &[
    9_600, 19_200, 38_400, 57_600, 115_200, 230_400, 460_800, 500_000, 921_600, 1_000_000,
    2_000_000, 3_000_000,
];

fn baud_rate(baud: u32) -> io::Result<BaudRate> {
    Ok(match baud {
        9_600 => BaudRate::B9600,
        19_200 => BaudRate::B19200,
        38_400 => BaudRate::B38400,
        57_600 => BaudRate::B57600,
        115_200 => BaudRate::B115200,
        230_400 => BaudRate::B230400,
        #[cfg(target_os = "linux")]
        460_800 => BaudRate::B460800,
        #[cfg(target_os = "linux")]
        500_000 => BaudRate::B500000,
        #[cfg(target_os = "linux")]
        921_600 => BaudRate::B921600,
        #[cfg(target_os = "linux")]
        1_000_000 => BaudRate::B1000000,
        #[cfg(target_os = "linux")]
        2_000_000 => BaudRate::B2000000,
        #[cfg(target_os = "linux")]
        3_000_000 => BaudRate::B3000000,
        _ => {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!("no serial rate of {baud} baud: use one of {SERIAL_BAUDS:?}"),
            ));
        }
    })
}

/// A byte stream with a read timeout: what an slcan link needs from a serial port.
pub trait SerialIo: Send {
    /// Reads what is available, waiting at most `timeout` (`None`: forever) for the first
    /// byte. Returns 0 on timeout.
    fn read_until(&mut self, buf: &mut [u8], timeout: Option<Duration>) -> io::Result<usize>;
    /// Writes every byte.
    fn write_all(&mut self, bytes: &[u8]) -> io::Result<()>;
    /// The operating-system descriptor, if there is one: it lets an interrupted process take
    /// the adapter off the bus (see `exit_guard`).
    fn raw_fd(&self) -> Option<RawFd> {
        None
    }
}

/// A POSIX serial device (`/dev/ttyACM0`, `/dev/ttyUSB0`, a pseudo-terminal) in raw mode.
pub struct PosixSerial {
    file: File,
}

impl PosixSerial {
    /// Opens `path` and puts it in raw 8N1 mode at 115200 baud (USB CDC adapters ignore the
    /// baud rate; UART adapters such as the CANUSB need it).
    pub fn open(path: &str) -> io::Result<Self> {
        Self::open_at(path, DEFAULT_BAUD)
    }

    /// Opens `path` in raw 8N1 mode at `baud` (one of [`SERIAL_BAUDS`]).
    pub fn open_at(path: &str, baud: u32) -> io::Result<Self> {
        let rate = baud_rate(baud)?;
        let file = OpenOptions::new().read(true).write(true).open(path)?;
        Self::configure(file, rate)
    }

    /// Wraps an already open descriptor (one side of a pseudo-terminal) and sets raw mode.
    pub fn from_fd(fd: OwnedFd) -> io::Result<Self> {
        Self::configure(File::from(fd), BaudRate::B115200)
    }

    fn configure(file: File, rate: BaudRate) -> io::Result<Self> {
        let mut t = termios::tcgetattr(file.as_fd()).map_err(io::Error::from)?;
        termios::cfmakeraw(&mut t);
        termios::cfsetspeed(&mut t, rate).map_err(io::Error::from)?;
        termios::tcsetattr(file.as_fd(), SetArg::TCSANOW, &t).map_err(io::Error::from)?;
        Ok(Self { file })
    }

    /// Wraps a descriptor without touching its terminal settings.
    pub fn from_fd_raw(fd: OwnedFd) -> Self {
        Self {
            file: File::from(fd),
        }
    }
}

fn poll_timeout(t: Option<Duration>) -> PollTimeout {
    match t {
        None => PollTimeout::NONE,
        Some(d) => {
            let ms = d.as_millis().min(i32::MAX as u128) as i32;
            // Round sub-millisecond waits up so a short deadline still waits a little.
            let ms = if ms == 0 && !d.is_zero() { 1 } else { ms };
            PollTimeout::try_from(ms).unwrap_or(PollTimeout::MAX)
        }
    }
}

impl SerialIo for PosixSerial {
    fn read_until(&mut self, buf: &mut [u8], timeout: Option<Duration>) -> io::Result<usize> {
        let mut fds = [PollFd::new(self.file.as_fd(), PollFlags::POLLIN)];
        let ready = loop {
            match poll(&mut fds, poll_timeout(timeout)) {
                Ok(n) => break n,
                Err(nix::errno::Errno::EINTR) => continue,
                Err(e) => return Err(e.into()),
            }
        };
        if ready == 0 {
            return Ok(0);
        }
        let revents = fds[0].revents().unwrap_or(PollFlags::empty());
        if revents.intersects(PollFlags::POLLHUP | PollFlags::POLLERR)
            && !revents.contains(PollFlags::POLLIN)
        {
            return Err(io::Error::new(
                io::ErrorKind::BrokenPipe,
                "serial device hung up (adapter unplugged?)",
            ));
        }
        match self.file.read(buf) {
            Ok(0) => Err(io::Error::new(
                io::ErrorKind::UnexpectedEof,
                "serial device closed",
            )),
            Ok(n) => Ok(n),
            Err(e) if e.kind() == io::ErrorKind::Interrupted => Ok(0),
            Err(e) if e.raw_os_error() == Some(nix::libc::EIO) => Err(io::Error::new(
                io::ErrorKind::BrokenPipe,
                "serial device hung up (EIO)",
            )),
            Err(e) => Err(e),
        }
    }

    fn write_all(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.file.write_all(bytes)?;
        self.file.flush()
    }

    fn raw_fd(&self) -> Option<RawFd> {
        Some(self.file.as_raw_fd())
    }
}
