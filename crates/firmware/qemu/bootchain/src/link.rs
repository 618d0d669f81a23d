//! The mock CAN peripheral. To the node (host frames, and the harness's controls): a ring of
//! 16-byte records in the PSRAM beyond the flash map ([`MAILBOX`]), which the harness writes
//! through the same shared file, plus a doorbell byte on UART0 whose receive interrupt wakes
//! the node, as a CAN controller's receive interrupt would. From the node (its frames, and text
//! lines for the harness): records on UART0's transmit side, whose QEMU chardev is a Unix
//! socket the harness holds. The ring gives flow control without loss: the harness waits when
//! it is full, as frames would wait in a CAN controller's FIFO, except that none overflows.
//! (One byte per QEMU main-loop turn, the UART alone carried a chunk stream at ~2 KB/s.)
//!
//! Ring: word 0 `head` (records written, by the harness), word 1 `tail` (records taken, by the
//! node), word 2 doorbells taken (by the node), then `SLOTS` slots from byte 16 (`mailbox.rs`). A slot, integers little-endian:
//!
//! | byte 0 | 1 | 2-3 | 4-7 | 8-15 | meaning |
//! |---|---|---|---|---|---|
//! | `C` | length | 0 | CAN id | data (zero padded) | one CAN frame for the node |
//! | `X` | 0 erase, 1 program | 0 | first page (16 bits), page count (16 bits) | n (4 bytes) | cut the power before the `n`-th (from 0) such flash operation in those pages |
//! | `H` | 0 | 0 | 0 | 0 | stall the running program (interrupts masked, endless loop): the watchdog's case |
//!
//! From the node, on UART0: `C`, id (4), length (1), data (8, zero padded): a CAN frame;
//! `T`, length (1), UTF-8 text: a line for the harness (boot checks, measurements, `CUT`).

use core::fmt;

use tessera_protocol::Frame;

use crate::flash::{CutPoint, OpKind};
use crate::mailbox::{DOORBELLS, HEAD, MAILBOX, SLOT_BYTES, SLOTS, SLOTS_OFFSET, TAIL};
use crate::mps2::{self, uart0};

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

/// Enables UART0 (the doorbell's receive interrupt included) and its NVIC line.
pub fn init() {
    mps2::write(uart0::BAUDDIV, 16);
    mps2::write(uart0::CTRL, uart0::TX_EN | uart0::RX_EN | uart0::RX_INT_EN);
    enable_irq();
}

#[allow(unsafe_code)]
fn enable_irq() {
    // SAFETY: the handler (`on_rx_interrupt`) only reads UART registers, so unmasking it cannot
    // break a critical section of the main loop.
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

/// The UART0 receive interrupt: takes the doorbell byte(s); the wake-up is the point (the
/// main loop then reads the ring).
pub fn on_rx_interrupt() {
    while mps2::read(uart0::STATE) & uart0::RX_FULL != 0 {
        let _ = mps2::read(uart0::DATA);
        let taken = mps2::read(MAILBOX + DOORBELLS);
        mps2::write(MAILBOX + DOORBELLS, taken.wrapping_add(1));
    }
    mps2::write(uart0::INTCLEAR, uart0::RX_INT);
}

/// The main loop's side of the ring.
#[derive(Debug, Default)]
pub struct Link;

impl Link {
    /// The reader.
    pub const fn new() -> Self {
        Self
    }

    /// The next record the harness wrote, if any. A slot of unknown kind is skipped (and
    /// reported as text).
    pub fn poll(&mut self) -> Option<Record> {
        loop {
            let head = mps2::read(MAILBOX + HEAD);
            let tail = mps2::read(MAILBOX + TAIL);
            if head == tail {
                return None;
            }
            let at = MAILBOX + SLOTS_OFFSET + (tail % SLOTS) * SLOT_BYTES;
            let words = [
                mps2::read(at),
                mps2::read(at + 4),
                mps2::read(at + 8),
                mps2::read(at + 12),
            ];
            mps2::write(MAILBOX + TAIL, tail.wrapping_add(1));
            match decode(words) {
                Some(r) => return Some(r),
                None => say(format_args!("link: malformed slot {words:08x?} skipped")),
            }
        }
    }
}

fn decode(w: [u32; 4]) -> Option<Record> {
    let [kind, arg, ..] = w[0].to_le_bytes();
    match kind {
        b'C' => {
            let mut data = [0u8; 8];
            data[..4].copy_from_slice(&w[2].to_le_bytes());
            data[4..].copy_from_slice(&w[3].to_le_bytes());
            let len = usize::from(arg);
            Frame::new(w[1], data.get(..len)?).ok().map(Record::Frame)
        }
        b'X' => {
            let kind = match arg {
                0 => OpKind::Erase,
                1 => OpKind::Program,
                _ => return None,
            };
            Some(Record::Cut(CutPoint {
                kind,
                first_page: (w[1] & 0xFFFF) as u16,
                pages: (w[1] >> 16) as u16,
                nth: w[2],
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
