//! The mock CAN peripheral: CAN frames as fixed records over UART0, whose QEMU chardev is a
//! Unix socket the harness holds. QEMU hands the UART one byte at a time and only when its
//! receive buffer is empty, so nothing is lost: when the ring below is full the interrupt
//! stops reading and the bytes wait in QEMU (the harness's writes block), as frames would
//! wait in a CAN controller's FIFO, except that none overflows.
//!
//! Records (all integers little-endian):
//!
//! | first byte | then | direction | meaning |
//! |---|---|---|---|
//! | `C` | id (4), length (1), data (8, zero padded) | both | one CAN frame |
//! | `X` | kind (1: 0 erase, 1 program), first page (2), page count (2), n (4) | to the MCU | cut the power before the `n`-th (from 0) such flash operation in those pages |
//! | `H` | nothing | to the MCU | stall the running program (interrupts masked, endless loop): the watchdog's case |
//! | `T` | length (1), UTF-8 text | from the MCU | a line for the harness (boot checks, measurements) |

use core::cell::RefCell;
use core::fmt;

use critical_section::Mutex;
use tessera_protocol::Frame;

use crate::flash::{CutPoint, OpKind};
use crate::mps2::{self, uart0};

/// Bytes of a `C` record.
pub const FRAME_RECORD: usize = 14;
/// Bytes of an `X` record.
pub const CUT_RECORD: usize = 10;

/// Receive ring between the interrupt and the main loop.
struct Ring {
    buf: [u8; 512],
    head: usize,
    len: usize,
}

static RX: Mutex<RefCell<Ring>> = Mutex::new(RefCell::new(Ring {
    buf: [0; 512],
    head: 0,
    len: 0,
}));

/// A record from the harness.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Record {
    /// A CAN frame for the node.
    Frame(Frame),
    /// A power cut to arm.
    Cut(CutPoint),
    /// Stall: a control loop that stopped (the watchdog must reset the MCU).
    Hang,
}

/// Enables UART0 (receive interrupt included) and its NVIC line.
pub fn init() {
    mps2::write(uart0::BAUDDIV, 16);
    mps2::write(uart0::CTRL, uart0::TX_EN | uart0::RX_EN | uart0::RX_INT_EN);
    enable_irq();
}

#[allow(unsafe_code)]
fn enable_irq() {
    // SAFETY: the handler (`on_rx_interrupt`) only touches the ring through a critical section,
    // so unmasking it cannot break a critical section of the main loop.
    unsafe { cortex_m::peripheral::NVIC::unmask(Irq(uart0::RX_IRQ)) };
}

/// Disables the UART and its interrupt (the bootloader's hand-over).
pub fn shut_down() {
    mps2::write(uart0::CTRL, 0);
    mps2::write(uart0::INTCLEAR, 0xF);
    cortex_m::peripheral::NVIC::mask(Irq(uart0::RX_IRQ));
}

/// An NVIC line number.
#[derive(Clone, Copy)]
pub struct Irq(pub u16);

// SAFETY: `Irq` only carries lines below `mps2::NVIC_WORDS * 32`, all implemented by the AN386.
#[allow(unsafe_code)]
unsafe impl cortex_m::interrupt::InterruptNumber for Irq {
    fn number(self) -> u16 {
        self.0
    }
}

/// The UART0 receive interrupt: moves bytes into the ring until it is full.
pub fn on_rx_interrupt() {
    critical_section::with(|cs| {
        let mut r = RX.borrow_ref_mut(cs);
        while mps2::read(uart0::STATE) & uart0::RX_FULL != 0 {
            if r.len == r.buf.len() {
                // Full: stop taking bytes; `poll` re-enables the interrupt when it made room.
                mps2::write(uart0::CTRL, uart0::TX_EN | uart0::RX_EN);
                break;
            }
            let at = (r.head + r.len) % r.buf.len();
            if let Some(b) = r.buf.get_mut(at) {
                *b = mps2::read(uart0::DATA) as u8;
            }
            r.len += 1;
        }
        mps2::write(uart0::INTCLEAR, uart0::RX_INT);
    });
}

/// The main loop's half: assembles records from the ring.
pub struct Link {
    rec: [u8; FRAME_RECORD],
    have: usize,
}

impl Default for Link {
    fn default() -> Self {
        Self::new()
    }
}

impl Link {
    /// No partial record.
    pub const fn new() -> Self {
        Self {
            rec: [0; FRAME_RECORD],
            have: 0,
        }
    }

    fn pop(&mut self) -> Option<u8> {
        critical_section::with(|cs| {
            let mut r = RX.borrow_ref_mut(cs);
            if r.len == 0 {
                return None;
            }
            let b = r.buf.get(r.head).copied();
            r.head = (r.head + 1) % r.buf.len();
            r.len -= 1;
            if r.len == r.buf.len() - 1 {
                mps2::write(uart0::CTRL, uart0::TX_EN | uart0::RX_EN | uart0::RX_INT_EN);
            }
            b
        })
    }

    /// The next complete record, if the ring holds one. An unknown leading byte is skipped
    /// (reported once per byte as text).
    pub fn poll(&mut self) -> Option<Record> {
        while let Some(b) = self.pop() {
            if let Some(slot) = self.rec.get_mut(self.have) {
                *slot = b;
            }
            self.have += 1;
            let need = match self.rec[0] {
                b'C' => FRAME_RECORD,
                b'X' => CUT_RECORD,
                b'H' => 1,
                other => {
                    self.have = 0;
                    say(format_args!(
                        "link: unknown record byte {other:#04x} skipped"
                    ));
                    continue;
                }
            };
            if self.have < need {
                continue;
            }
            self.have = 0;
            if let Some(r) = decode(&self.rec) {
                return Some(r);
            }
            say(format_args!("link: malformed record skipped"));
        }
        None
    }
}

fn le16(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

fn le32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn decode(rec: &[u8; FRAME_RECORD]) -> Option<Record> {
    match rec[0] {
        b'C' => {
            let len = usize::from(rec[5]);
            let data = rec.get(6..6 + len)?;
            Frame::new(le32(rec, 1), data).ok().map(Record::Frame)
        }
        b'X' => {
            let kind = match rec[1] {
                0 => OpKind::Erase,
                1 => OpKind::Program,
                _ => return None,
            };
            Some(Record::Cut(CutPoint {
                kind,
                first_page: le16(rec, 2),
                pages: le16(rec, 4),
                nth: le32(rec, 6),
            }))
        }
        b'H' => Some(Record::Hang),
        _ => None,
    }
}

fn put(b: u8) {
    while mps2::read(uart0::STATE) & uart0::TX_FULL != 0 {}
    mps2::write(uart0::DATA, u32::from(b));
}

/// Sends one CAN frame to the harness (the transmit side of the mock CAN: never full).
pub fn send_frame(frame: &Frame) {
    put(b'C');
    frame.id().to_le_bytes().into_iter().for_each(put);
    put(frame.len() as u8);
    let mut data = [0u8; 8];
    for (d, s) in data.iter_mut().zip(frame.data()) {
        *d = *s;
    }
    data.into_iter().for_each(put);
}

/// A text line for the harness, cut at 200 bytes.
pub fn say(args: fmt::Arguments<'_>) {
    let mut line = Line {
        buf: [0; 200],
        len: 0,
    };
    let _ = fmt::write(&mut line, args);
    put(b'T');
    put(line.len as u8);
    line.buf.iter().take(line.len).copied().for_each(put);
}

struct Line {
    buf: [u8; 200],
    len: usize,
}

impl fmt::Write for Line {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        for b in s.bytes() {
            if let Some(slot) = self.buf.get_mut(self.len) {
                *slot = b;
                self.len += 1;
            }
        }
        Ok(())
    }
}
