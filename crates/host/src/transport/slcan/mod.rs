//! slcan: the Lawicel ASCII protocol spoken by common USB-CAN adapters (CANable, CANtact,
//! CANUSB, USBtin, ...) over a serial device.
//!
//! Commands end with a carriage return; the adapter answers `\r` (done) or BEL `\x07` (error,
//! or a command the firmware does not implement):
//!
//! | command | meaning | Lawicel CANUSB | CANable / CANtact slcan firmware |
//! |---|---|---|---|
//! | `S8` | bit rate 1 Mbit/s (`S0`..`S8` = 10 k, 20 k, 50 k, 100 k, 125 k, 250 k, 500 k, 800 k, 1 M) | yes | yes (`S7` = 750 k) |
//! | `O` / `C` | open / close the CAN channel | yes (`C` refused when closed) | yes |
//! | `Z1` / `Z0` | append / do not append a 16-bit millisecond timestamp to received frames | yes | BEL |
//! | `F` | read status flags: answer `Fxx\r` | yes | BEL |
//! | `V` | version | `Vhhss\r` | `<git hash> <remote>\r` then `\r` |
//! | `T iiiiiiii l dd..` | send an extended frame (8 hex id digits, length, data) | answer `Z\r` | answer `\r` |
//! | `t iii l dd..` | send a standard frame | answer `z\r` | answer `\r` |
//!
//! Sources: the Lawicel CANUSB manual ("ASCII commands"); the CANable firmware's
//! `slcan_parse_str` (normaldotcom/canable-fw), which answers every command it does not know,
//! `Z` and `F` among them, with BEL.
//!
//! Received frames arrive as the same `T`/`t` lines, with 4 more hex digits when timestamps
//! are on (milliseconds, wrapping at 60,000). Tessera uses extended frames only; standard
//! frames from other equipment on the bus are skipped and counted.
//!
//! [`Slcan::open`] sends `C` (an adapter left open refuses `S`), `V`, `S<rate>`, `Z0`, `O`:
//! `S` and `O` must succeed; `V` and `Z0` are optional and a refusal is kept as a note
//! ([`Slcan::notes`]). `C` is sent again when the transport is dropped, so that a normal exit
//! and an unwinding Ctrl-C leave the adapter off the bus. A transmission the adapter refuses
//! (its channel closed, its buffer full, bus-off) is an error of the next call, naming the
//! adapter and the frame.
//!
//! [`SlcanCodec`] is the pure text codec, [`Slcan`] the transport over any [`SerialIo`]
//! ([`PosixSerial`] for `/dev/ttyACM0`), and [`emulator`] an adapter in software: it bridges a
//! serial device (the far side of a pseudo-terminal) to any [`Transport`], in the dialect of a
//! Lawicel or a CANable adapter.

mod codec;
pub mod emulator;
mod exit_guard;
pub mod serial;

use std::collections::VecDeque;
use std::time::Duration;

use tessera_protocol::Frame;

pub use codec::{SlcanCodec, SlcanEvent, bitrate_code};
pub use serial::{DEFAULT_BAUD, PosixSerial, SERIAL_BAUDS, SerialIo};

use super::{TimedFrame, Transport, TransportError, WallClock};
use crate::time::BusTime;

/// How an slcan adapter is set up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SlcanConfig {
    /// CAN bit rate, bit/s (Tessera: 1,000,000).
    pub bitrate: u32,
    /// Serial rate of the device, baud (UART adapters; USB CDC adapters ignore it).
    pub serial_baud: u32,
}

impl Default for SlcanConfig {
    fn default() -> Self {
        Self {
            bitrate: tessera_protocol::timing::BITRATE,
            serial_baud: DEFAULT_BAUD,
        }
    }
}

impl SlcanConfig {
    /// Splits a device spec `DEVICE[?baud=N][&bitrate=N]` (as in `--bus
    /// slcan:/dev/ttyUSB0?baud=921600`) into the device path and its settings; what is not
    /// given keeps the default (115200 baud, 1 Mbit/s).
    pub fn parse_spec(spec: &str) -> Result<(&str, Self), String> {
        let (path, query) = spec.split_once('?').unwrap_or((spec, ""));
        let mut config = Self::default();
        for pair in query.split('&').filter(|p| !p.is_empty()) {
            let (key, value) = pair
                .split_once('=')
                .ok_or_else(|| format!("`{pair}` in `{spec}` is not key=value"))?;
            let n: u32 = value
                .parse()
                .map_err(|_| format!("{key}={value} in `{spec}`: not a whole number"))?;
            match key {
                "baud" if SERIAL_BAUDS.contains(&n) => config.serial_baud = n,
                "baud" => return Err(format!("baud={n}: use one of {SERIAL_BAUDS:?}")),
                "bitrate" if bitrate_code(n).is_some() => config.bitrate = n,
                "bitrate" => {
                    return Err(format!(
                        "bitrate={n}: slcan knows 10000, 20000, 50000, 100000, 125000, 250000, \
                         500000, 750000/800000 and 1000000 bit/s (Tessera runs at 1000000)"
                    ));
                }
                _ => {
                    return Err(format!(
                        "unknown setting `{key}` in `{spec}` (baud, bitrate)"
                    ));
                }
            }
        }
        if path.is_empty() {
            return Err(format!("`{spec}` names no serial device"));
        }
        Ok((path, config))
    }
}

/// A command sent and not answered yet (the adapter answers in order).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Outstanding {
    Frame(Frame),
    Flags,
}

/// How the adapter answered a setup command.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Answer {
    Done(Vec<String>),
    Refused,
    Silent,
}

/// At most this many transmissions wait for their answer; beyond, the oldest is forgotten
/// (an adapter that never answers transmissions).
const MAX_OUTSTANDING: usize = 4096;

/// How long the link must stay silent after `C` before setup goes on (an adapter answers a
/// command within a few milliseconds; USB CDC adapters batch their output every 1 ms).
const STALE_QUIET: Duration = Duration::from_millis(30);

/// How long the adapter gets to answer a setup command.
const SETUP_TIMEOUT: Duration = Duration::from_millis(500);

/// A CAN segment reached through an slcan adapter.
pub struct Slcan<S: SerialIo> {
    name: String,
    device: String,
    adapter: Option<String>,
    bitrate: u32,
    exit_guard: Option<exit_guard::ExitGuard>,
    io: Option<S>,
    codec: SlcanCodec,
    clock: WallClock,
    rx: VecDeque<TimedFrame>,
    outstanding: VecDeque<Outstanding>,
    refused: Option<Frame>,
    flags: Option<Option<u8>>,
    notes: Vec<String>,
    /// Standard and remote frames seen and skipped.
    pub standard_frames: u64,
    /// Adapter refusals (BEL) to frame transmissions.
    pub tx_refused: u64,
}

impl Slcan<PosixSerial> {
    /// Opens the serial device at `path` with `config.serial_baud` and sets the adapter up.
    pub fn open_device(
        name: &str,
        path: &str,
        config: &SlcanConfig,
    ) -> Result<Self, TransportError> {
        let io =
            PosixSerial::open_at(path, config.serial_baud).map_err(|e| TransportError::Open {
                what: format!("{name} ({path})"),
                reason: e.to_string(),
            })?;
        Self::open_with(name, path, io, config)
    }

    /// Opens a device spec `DEVICE[?baud=N][&bitrate=N]` (see [`SlcanConfig::parse_spec`]).
    pub fn open_spec(name: &str, spec: &str) -> Result<Self, TransportError> {
        let (path, config) =
            SlcanConfig::parse_spec(spec).map_err(|reason| TransportError::Open {
                what: name.to_owned(),
                reason,
            })?;
        Self::open_device(name, path, &config)
    }
}

impl<S: SerialIo> Slcan<S> {
    /// Sets the adapter up at `bitrate` and returns the transport. Fails if the adapter
    /// refuses or does not answer `S` or `O`, with a message naming the command.
    pub fn open(name: &str, io: S, bitrate: u32) -> Result<Self, TransportError> {
        let config = SlcanConfig {
            bitrate,
            ..SlcanConfig::default()
        };
        Self::open_with(name, "serial device", io, &config)
    }

    /// Sets up the adapter behind `io` (`device` names it in messages).
    pub fn open_with(
        name: &str,
        device: &str,
        io: S,
        config: &SlcanConfig,
    ) -> Result<Self, TransportError> {
        let code = bitrate_code(config.bitrate).ok_or_else(|| TransportError::Open {
            what: name.to_owned(),
            reason: format!(
                "slcan has no bit-rate code for {} bit/s (use 1000000)",
                config.bitrate
            ),
        })?;
        let mut s = Self {
            name: name.to_owned(),
            device: device.to_owned(),
            adapter: None,
            bitrate: config.bitrate,
            exit_guard: None,
            io: Some(io),
            codec: SlcanCodec::new(),
            clock: WallClock::start(),
            rx: VecDeque::new(),
            outstanding: VecDeque::new(),
            refused: None,
            flags: None,
            notes: Vec::new(),
            standard_frames: 0,
            tx_refused: 0,
        };
        // Close first (an adapter left open refuses S); a closed Lawicel refuses C: ignore it.
        s.exchange("C")?;
        s.drain_stale()?;
        s.identify()?;
        s.required(&format!("S{code}"))?;
        s.optional(
            "Z0",
            "it has no adapter timestamps; frames are stamped when they reach the host",
        )?;
        s.required("O")?;
        s.exit_guard =
            s.io.as_ref()
                .and_then(SerialIo::raw_fd)
                .map(exit_guard::ExitGuard::register);
        for n in &s.notes {
            tracing::info!(interface = %s.name, device = %s.device, "{n}");
        }
        Ok(s)
    }

    /// The adapter's version text (`V` answer), if it gave one.
    pub fn adapter(&self) -> Option<&str> {
        self.adapter.as_deref()
    }

    /// What the setup tolerated (optional commands the adapter does not implement).
    pub fn notes(&self) -> &[String] {
        &self.notes
    }

    /// Reads the adapter's status flags (`F`). Adapters without `F` (CANable) give an error
    /// saying so.
    pub fn status_flags(&mut self) -> Result<u8, TransportError> {
        self.flags = None;
        self.push_outstanding(Outstanding::Flags);
        self.write_line("F")?;
        let deadline = self.clock.now() + SETUP_TIMEOUT;
        while self.flags.is_none() {
            if !self.pump(deadline)? && self.clock.now() >= deadline {
                return Err(self.no_answer("F"));
            }
        }
        match self.flags.take().flatten() {
            Some(f) => Ok(f),
            None => Err(TransportError::Protocol {
                what: self.name.clone(),
                reason: format!(
                    "{} does not implement `F` (status flags; answered BEL)",
                    self.describe()
                ),
            }),
        }
    }

    /// Closes the channel (`C`) and returns the serial device.
    pub fn close(mut self) -> Result<S, TransportError> {
        self.write_line("C")?;
        self.exit_guard = None;
        self.io.take().ok_or_else(|| self.gone())
    }

    /// "adapter `V1013` on /dev/ttyACM0", or without a version, "the adapter on ...".
    fn describe(&self) -> String {
        match &self.adapter {
            Some(v) => format!("adapter `{v}` on {}", self.device),
            None => format!("the adapter on {} (no version reported)", self.device),
        }
    }

    fn gone(&self) -> TransportError {
        TransportError::Closed(self.name.clone())
    }

    fn no_answer(&self, cmd: &str) -> TransportError {
        TransportError::Protocol {
            what: self.name.clone(),
            reason: format!(
                "{} did not answer `{cmd}` within {} ms: is this an slcan device, is it powered, \
                 and is the serial rate right?",
                self.describe(),
                SETUP_TIMEOUT.as_millis()
            ),
        }
    }

    fn io_error(&self, source: std::io::Error) -> TransportError {
        TransportError::Io {
            what: self.name.clone(),
            source,
        }
    }

    fn write_line(&mut self, cmd: &str) -> Result<(), TransportError> {
        let mut bytes = Vec::with_capacity(cmd.len() + 1);
        bytes.extend_from_slice(cmd.as_bytes());
        bytes.push(b'\r');
        let r = match self.io.as_mut() {
            Some(io) => io.write_all(&bytes),
            None => return Err(self.gone()),
        };
        r.map_err(|e| self.io_error(e))
    }

    fn read_some(&mut self, deadline: BusTime) -> Result<Vec<SlcanEvent>, TransportError> {
        let mut buf = [0u8; 4096];
        let timeout = self.clock.until(deadline);
        let r = match self.io.as_mut() {
            Some(io) => io.read_until(&mut buf, timeout),
            None => return Err(self.gone()),
        };
        let n = r.map_err(|e| self.io_error(e))?;
        let mut evs = Vec::new();
        self.codec
            .feed(buf.get(..n).unwrap_or(&[]), |e| evs.push(e));
        Ok(evs)
    }

    /// Sends a setup command and waits for its answer. Text lines before the answer are
    /// returned with it; a Lawicel version line (`Vhhss`) is itself the answer.
    fn exchange(&mut self, cmd: &str) -> Result<Answer, TransportError> {
        self.write_line(cmd)?;
        let deadline = self.clock.now() + SETUP_TIMEOUT;
        let mut text = Vec::new();
        loop {
            if self.clock.now() >= deadline {
                return Ok(if text.is_empty() {
                    Answer::Silent
                } else {
                    Answer::Done(text)
                });
            }
            let mut answer = None;
            for e in self.read_some(deadline)? {
                if answer.is_some() {
                    // What follows the answer in the same read (received frames) is traffic.
                    self.handle(e);
                    continue;
                }
                match e {
                    SlcanEvent::Ack => answer = Some(Answer::Done(std::mem::take(&mut text))),
                    SlcanEvent::Nack => answer = Some(Answer::Refused),
                    SlcanEvent::Text(t) => {
                        let lawicel_version = cmd == "V" && t.len() == 5 && t.starts_with('V');
                        text.push(t);
                        if lawicel_version {
                            answer = Some(Answer::Done(std::mem::take(&mut text)));
                        }
                    }
                    other => self.handle(other),
                }
            }
            if let Some(a) = answer {
                return Ok(a);
            }
        }
    }

    /// Discards what the adapter still sends after `C`: frames received while a previous
    /// session left it open and answers meant for that session (a pty served by `tessera slcan
    /// serve` keeps them for the next tool), so that each setup command gets its own answer.
    fn drain_stale(&mut self) -> Result<(), TransportError> {
        let give_up = self.clock.now() + SETUP_TIMEOUT;
        let mut buf = [0u8; 4096];
        loop {
            let now = self.clock.now();
            let quiet = Some(STALE_QUIET.min(give_up.since(now)));
            let r = match self.io.as_mut() {
                Some(io) => io.read_until(&mut buf, quiet),
                None => return Err(self.gone()),
            };
            if r.map_err(|e| self.io_error(e))? == 0 || now >= give_up {
                self.codec = SlcanCodec::new();
                self.rx.clear();
                return Ok(());
            }
        }
    }

    fn required(&mut self, cmd: &str) -> Result<(), TransportError> {
        match self.exchange(cmd)? {
            Answer::Done(_) => Ok(()),
            Answer::Silent => Err(self.no_answer(cmd)),
            Answer::Refused => Err(TransportError::Protocol {
                what: self.name.clone(),
                reason: format!("{} refused `{cmd}` (BEL)", self.describe()),
            }),
        }
    }

    fn optional(&mut self, cmd: &str, consequence: &str) -> Result<(), TransportError> {
        let why = match self.exchange(cmd)? {
            Answer::Done(_) => return Ok(()),
            Answer::Refused => "answered BEL",
            Answer::Silent => "no answer",
        };
        let note = format!(
            "{} does not implement `{cmd}` ({why}): {consequence}",
            self.describe()
        );
        self.notes.push(note);
        Ok(())
    }

    fn identify(&mut self) -> Result<(), TransportError> {
        match self.exchange("V")? {
            Answer::Done(text) => {
                self.adapter = text.into_iter().find(|t| !t.trim().is_empty());
            }
            Answer::Refused | Answer::Silent => {}
        }
        if self.adapter.is_none() {
            self.notes.push(format!(
                "the adapter on {} reports no version (`V`)",
                self.device
            ));
        }
        Ok(())
    }

    fn push_outstanding(&mut self, o: Outstanding) {
        if self.outstanding.len() >= MAX_OUTSTANDING {
            self.outstanding.pop_front();
        }
        self.outstanding.push_back(o);
    }

    fn handle(&mut self, e: SlcanEvent) {
        match e {
            SlcanEvent::Frame(frame, _) => self.rx.push_back(TimedFrame {
                time: self.clock.now(),
                frame,
            }),
            SlcanEvent::StandardFrame => self.standard_frames += 1,
            // Lawicel answers a transmission `Z\r`, CANable a bare `\r`.
            SlcanEvent::TxAck | SlcanEvent::Ack => {
                if matches!(self.outstanding.front(), Some(Outstanding::Frame(_))) {
                    self.outstanding.pop_front();
                }
            }
            SlcanEvent::Status(s) => {
                if self.outstanding.front() == Some(&Outstanding::Flags) {
                    self.outstanding.pop_front();
                }
                self.flags = Some(Some(s));
            }
            SlcanEvent::Nack => match self.outstanding.pop_front() {
                Some(Outstanding::Frame(f)) => {
                    self.tx_refused += 1;
                    self.refused.get_or_insert(f);
                }
                Some(Outstanding::Flags) => self.flags = Some(None),
                None => tracing::warn!(interface = %self.name, "unexpected BEL from the adapter"),
            },
            SlcanEvent::Text(t) => tracing::warn!(
                interface = %self.name,
                line = %t,
                "unexpected slcan line"
            ),
        }
    }

    /// Reads what the adapter sent before `deadline`; false if nothing came.
    fn pump(&mut self, deadline: BusTime) -> Result<bool, TransportError> {
        let evs = self.read_some(deadline)?;
        let any = !evs.is_empty();
        for e in evs {
            self.handle(e);
        }
        Ok(any)
    }

    /// The error for a transmission the adapter refused, once.
    fn check_refusal(&mut self) -> Result<(), TransportError> {
        match self.refused.take() {
            None => Ok(()),
            Some(f) => Err(TransportError::Protocol {
                what: self.name.clone(),
                reason: format!(
                    "{} refused to transmit {f} (BEL; {} refusal(s) so far): its CAN channel is \
                     not open, its transmit buffer is full, or it is bus-off. Check the cabling, \
                     the 120 ohm termination and that every node runs at {} bit/s",
                    self.describe(),
                    self.tx_refused,
                    self.bitrate
                ),
            }),
        }
    }
}

impl<S: SerialIo> Drop for Slcan<S> {
    /// Takes the adapter off the bus (`C`), best effort: a normal exit and an unwinding Ctrl-C
    /// both come through here.
    fn drop(&mut self) {
        if let Some(io) = self.io.as_mut() {
            let _ = io.write_all(b"C\r");
        }
        // Unregister before the descriptor closes (the field order would too; this says so).
        self.exit_guard = None;
    }
}

impl<S: SerialIo> Transport for Slcan<S> {
    fn name(&self) -> &str {
        &self.name
    }
    fn now(&self) -> BusTime {
        self.clock.now()
    }
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        self.check_refusal()?;
        let line = SlcanCodec::encode_frame(frame);
        self.push_outstanding(Outstanding::Frame(*frame));
        self.write_line(&line)
    }
    fn recv_until(&mut self, deadline: BusTime) -> Result<Option<TimedFrame>, TransportError> {
        loop {
            self.check_refusal()?;
            if let Some(f) = self.rx.pop_front() {
                return Ok(Some(f));
            }
            if !self.pump(deadline)? && self.clock.now() >= deadline {
                self.check_refusal()?;
                return Ok(None);
            }
        }
    }
}
