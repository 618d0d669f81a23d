//! One QEMU `mps2-an386` run: the flash file as its PSRAM (`memory-backend-file`, shared, so
//! every store is in the file at once), the bootloader's pages aliased at address 0 (a
//! `-device loader` copy: the G4 boots from flash aliased at 0), UART0 on a Unix socket the
//! harness holds (the node's side of the mock CAN, records of `bootchain/src/link.rs`), the
//! host's side being the ring in the same file (`bootchain/src/mailbox.rs`), written with
//! `pwrite` (the page cache is QEMU's shared mapping) and rung with a doorbell byte on the
//! socket; `-icount shift=0,sleep=off`: one instruction is one virtual nanosecond, and idle
//! time jumps to the next timer (the boot window costs no wall time, no host stall shows as
//! virtual time).
//!
//! [`Machine::power_cut`] is `SIGKILL`: QEMU gets no chance to write anything more, the file
//! keeps what the guest had stored.

use std::collections::VecDeque;
use std::fs::File;
use std::io::{Read, Write};
use std::os::unix::fs::FileExt;
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::thread;
use std::time::{Duration, Instant};

use tessera_protocol::Frame;

use crate::Failure;
use crate::mailbox::{DOORBELLS, HEAD, MAILBOX_FILE_OFFSET, SLOT_BYTES, SLOTS, SLOTS_OFFSET, TAIL};

/// What the guest sent.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Event {
    /// A CAN frame.
    Frame(Frame),
    /// A text line (boot checks, meters, phases, `CUT`).
    Line(String),
    /// The link closed (QEMU exited or was killed).
    Closed,
}

/// Files and programs of one run.
#[derive(Debug, Clone)]
pub struct Setup {
    /// `qemu-system-arm`.
    pub qemu: PathBuf,
    /// The flash file (16 MiB, the PSRAM's size; the flash map is its first 128 KB).
    pub flash: PathBuf,
    /// The bootloader's bytes, loaded at address 0 (its vector table is the reset vector).
    pub alias: PathBuf,
    /// Directory for the socket.
    pub work: PathBuf,
}

/// A running QEMU and its mock CAN link.
pub struct Machine {
    child: Child,
    link: UnixStream,
    events: Receiver<Event>,
    /// Events taken from the channel while waiting for ring space, not yet handed out.
    pending: VecDeque<Event>,
    /// The flash file (the ring's side of the mock CAN).
    file: File,
    /// Records written to the ring.
    head: u32,
    /// Doorbell bytes sent.
    doorbells: u32,
    /// Every line so far (for the failure report).
    pub lines: Vec<String>,
    name: String,
}

/// Records the harness lets wait in the ring: it blocks the sender until the node took the
/// rest, so that a request waits behind at most this many chunks (a few tens of microseconds
/// of the node's time) and the driver's reply timeouts start when it is nearly on the bus, not
/// when it was queued behind a whole stream. 64 keeps the host's polling (a sleep per batch on
/// a loaded 2-core machine can take a millisecond) from pacing the stream.
const IN_FLIGHT: u32 = 64;

/// Longest wait for QEMU to connect to the socket.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(10);

impl Machine {
    /// Powers the machine on (starts QEMU). `name` labels its lines.
    pub fn power_on(setup: &Setup, name: &str) -> Result<Self, Failure> {
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(&setup.flash)
            .map_err(|e| Failure::new(format!("{}: {e}", setup.flash.display())))?;
        // The bus starts empty at every power-on.
        file.write_all_at(&[0u8; 12], MAILBOX_FILE_OFFSET)
            .map_err(|e| Failure::new(format!("mailbox: {e}")))?;
        let sock = setup.work.join("can.sock");
        let _ = std::fs::remove_file(&sock);
        let listener = UnixListener::bind(&sock)
            .map_err(|e| Failure::new(format!("binding {}: {e}", sock.display())))?;
        let child = Command::new(&setup.qemu)
            .args(qemu_args(setup, &sock))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| Failure::new(format!("starting {}: {e}", setup.qemu.display())))?;
        let link = accept(&listener, CONNECT_TIMEOUT)?;
        link.set_write_timeout(Some(Duration::from_secs(10)))
            .map_err(|e| Failure::new(format!("socket: {e}")))?;
        let reader = link
            .try_clone()
            .map_err(|e| Failure::new(format!("socket: {e}")))?;
        let (tx, events) = mpsc::channel();
        thread::spawn(move || read_records(reader, &tx));
        Ok(Self {
            child,
            link,
            events,
            pending: VecDeque::new(),
            file,
            head: 0,
            doorbells: 0,
            lines: Vec::new(),
            name: name.to_string(),
        })
    }

    /// Sends one CAN frame to the node.
    pub fn send_frame(&mut self, f: &Frame) -> Result<(), Failure> {
        if std::env::var_os("BOOTCHAIN_VERBOSE").is_some_and(|v| v == "2") {
            eprintln!("  [{}] host {:?}", self.name, tessera_protocol::decode(f));
        }
        let mut slot = [0u8; SLOT_BYTES as usize];
        slot[0] = b'C';
        slot[1] = f.len() as u8;
        slot[4..8].copy_from_slice(&f.id().to_le_bytes());
        slot[8..8 + f.data().len()].copy_from_slice(f.data());
        self.send_slot(slot)
    }

    /// Arms a power cut before the `nth` (from 0, counted from now) `program` (else erase) in
    /// `pages` pages from `first_page`.
    pub fn arm_cut(
        &mut self,
        program: bool,
        first_page: u16,
        pages: u16,
        nth: u32,
    ) -> Result<(), Failure> {
        let mut slot = [0u8; SLOT_BYTES as usize];
        slot[0] = b'X';
        slot[1] = u8::from(program);
        slot[4..6].copy_from_slice(&first_page.to_le_bytes());
        slot[6..8].copy_from_slice(&pages.to_le_bytes());
        slot[8..12].copy_from_slice(&nth.to_le_bytes());
        self.send_slot(slot)
    }

    /// Asks the running program to stall (interrupts masked, endless loop).
    pub fn stall(&mut self) -> Result<(), Failure> {
        let mut slot = [0u8; SLOT_BYTES as usize];
        slot[0] = b'H';
        self.send_slot(slot)
    }

    fn word(&self, at: u32) -> Result<u32, Failure> {
        let mut b = [0u8; 4];
        self.file
            .read_exact_at(&mut b, MAILBOX_FILE_OFFSET + u64::from(at))
            .map_err(|e| Failure::new(format!("mailbox: {e}")))?;
        Ok(u32::from_le_bytes(b))
    }

    /// Puts `slot` in the ring (waiting until fewer than [`IN_FLIGHT`] wait there), then rings
    /// the doorbell if the node may be asleep. A node that stopped taking records after a `CUT` is unpowered: the record is
    /// lost, as a frame on the bus is to an unpowered node.
    fn send_slot(&mut self, slot: [u8; SLOT_BYTES as usize]) -> Result<(), Failure> {
        let give_up = Instant::now() + Duration::from_secs(10);
        let tail = loop {
            let tail = self.word(TAIL)?;
            if self.head.wrapping_sub(tail) < IN_FLIGHT.min(SLOTS) {
                break tail;
            }
            while let Ok(e) = self.events.try_recv() {
                self.pending.push_back(e);
            }
            let cut = |e: &Event| matches!(e, Event::Line(l) if l.starts_with("CUT"));
            if self.pending.iter().any(cut) {
                return Ok(());
            }
            if Instant::now() > give_up {
                return Err(self.failure("the node took no record for 10 s".into()));
            }
            thread::sleep(Duration::from_micros(50));
        };
        let at = SLOTS_OFFSET + (self.head % SLOTS) * SLOT_BYTES;
        let io = |e: std::io::Error| Failure::new(format!("mailbox: {e}"));
        self.file
            .write_all_at(&slot, MAILBOX_FILE_OFFSET + u64::from(at))
            .map_err(io)?;
        self.head = self.head.wrapping_add(1);
        self.file
            .write_all_at(
                &self.head.to_le_bytes(),
                MAILBOX_FILE_OFFSET + u64::from(HEAD),
            )
            .map_err(io)?;
        // An empty ring means the node may sleep (it also polls on every timer wake-up, so a
        // doorbell still pending is enough).
        if tail.wrapping_add(1) == self.head && self.word(DOORBELLS)? == self.doorbells {
            self.doorbells = self.doorbells.wrapping_add(1);
            self.link.write_all(b"D").map_err(|e| {
                Failure::new(format!("{}: doorbell on the mock CAN: {e}", self.name))
            })?;
        }
        Ok(())
    }

    /// The next event before `deadline`, or `None` at the deadline.
    pub fn next_event(&mut self, deadline: Instant) -> Option<Event> {
        let wait = deadline.saturating_duration_since(Instant::now());
        let next = match self.pending.pop_front() {
            Some(e) => Ok(e),
            None => self.events.recv_timeout(wait),
        };
        match next {
            Ok(e) => {
                let verbose = std::env::var_os("BOOTCHAIN_VERBOSE").is_some();
                match &e {
                    Event::Line(l) => {
                        if verbose {
                            eprintln!("  [{}] {l}", self.name);
                        }
                        self.lines.push(l.clone());
                    }
                    Event::Frame(f) if verbose => {
                        eprintln!("  [{}] frame {:?}", self.name, tessera_protocol::decode(f));
                    }
                    _ => {}
                }
                Some(e)
            }
            Err(RecvTimeoutError::Timeout) => None,
            Err(RecvTimeoutError::Disconnected) => Some(Event::Closed),
        }
    }

    /// Waits up to `timeout` for a line starting with `prefix`; frames meanwhile are dropped.
    pub fn wait_line(&mut self, prefix: &str, timeout: Duration) -> Result<String, Failure> {
        let deadline = Instant::now() + timeout;
        loop {
            match self.next_event(deadline) {
                Some(Event::Line(l)) if l.starts_with(prefix) => return Ok(l),
                Some(Event::Line(_) | Event::Frame(_)) => {}
                Some(Event::Closed) => {
                    return Err(self.failure(format!("link closed waiting for '{prefix}'")));
                }
                None => {
                    return Err(self.failure(format!("no '{prefix}' line within {timeout:?}")));
                }
            }
        }
    }

    /// The first line from index `from` of [`Self::lines`] on that starts with `prefix`,
    /// waiting up to `timeout` if none has come yet (a line another loop already took counts).
    pub fn wait_line_from(
        &mut self,
        prefix: &str,
        from: usize,
        timeout: Duration,
    ) -> Result<String, Failure> {
        match self.lines.iter().skip(from).find(|l| l.starts_with(prefix)) {
            Some(l) => Ok(l.clone()),
            None => self.wait_line(prefix, timeout),
        }
    }

    /// Like [`Self::wait_line`], but `None` when no such line came (or the link closed).
    pub fn poll_line(&mut self, prefix: &str, timeout: Duration) -> Option<String> {
        let deadline = Instant::now() + timeout;
        loop {
            match self.next_event(deadline)? {
                Event::Line(l) if l.starts_with(prefix) => return Some(l),
                Event::Line(_) | Event::Frame(_) => {}
                Event::Closed => return None,
            }
        }
    }

    /// A failure with this machine's lines attached.
    pub fn failure(&self, what: String) -> Failure {
        let tail: Vec<&String> = self.lines.iter().rev().take(12).rev().collect();
        Failure::new(format!("{}: {what}; last lines: {tail:#?}", self.name))
    }

    /// Cuts the power: `SIGKILL`, then reaps the process.
    pub fn power_cut(mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Machine {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn qemu_args(setup: &Setup, sock: &Path) -> Vec<String> {
    [
        "-cpu",
        "cortex-m4",
        "-machine",
        "mps2-an386,memory-backend=flash",
        "-object",
        &format!(
            "memory-backend-file,id=flash,size=16M,share=on,mem-path={}",
            setup.flash.display()
        ),
        "-device",
        &format!("loader,file={},addr=0", setup.alias.display()),
        "-chardev",
        &format!("socket,id=can,path={}", sock.display()),
        "-serial",
        "chardev:can",
        "-display",
        "none",
        "-monitor",
        "none",
        "-icount",
        "shift=0,sleep=off",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

fn accept(listener: &UnixListener, timeout: Duration) -> Result<UnixStream, Failure> {
    listener
        .set_nonblocking(true)
        .map_err(|e| Failure::new(format!("socket: {e}")))?;
    let deadline = Instant::now() + timeout;
    loop {
        match listener.accept() {
            Ok((s, _)) => {
                s.set_nonblocking(false)
                    .map_err(|e| Failure::new(format!("socket: {e}")))?;
                return Ok(s);
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                if Instant::now() > deadline {
                    return Err(Failure::new("QEMU did not connect to the mock CAN socket"));
                }
                thread::sleep(Duration::from_millis(5));
            }
            Err(e) => return Err(Failure::new(format!("accept: {e}"))),
        }
    }
}

/// Parses the guest's records until the link closes.
fn read_records(mut s: UnixStream, tx: &mpsc::Sender<Event>) {
    let mut byte = [0u8; 1];
    let mut read_exact = |buf: &mut [u8]| s.read_exact(buf).is_ok();
    loop {
        if !read_exact(&mut byte) {
            break;
        }
        let event = match byte[0] {
            b'C' => {
                let mut r = [0u8; 13];
                if !read_exact(&mut r) {
                    break;
                }
                let len = usize::from(r[4]).min(8);
                let id = u32::from_le_bytes([r[0], r[1], r[2], r[3]]);
                match Frame::new(id, &r[5..5 + len]) {
                    Ok(f) => Event::Frame(f),
                    Err(e) => Event::Line(format!("harness: malformed frame record: {e:?}")),
                }
            }
            b'T' => {
                let mut n = [0u8; 1];
                if !read_exact(&mut n) {
                    break;
                }
                let mut text = vec![0u8; usize::from(n[0])];
                if !read_exact(&mut text) {
                    break;
                }
                Event::Line(String::from_utf8_lossy(&text).into_owned())
            }
            other => Event::Line(format!("harness: unknown record byte {other:#04x}")),
        };
        if tx.send(event).is_err() {
            return;
        }
    }
    let _ = tx.send(Event::Closed);
}
