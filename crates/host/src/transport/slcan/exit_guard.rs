//! Takes open slcan adapters off the bus when the process is interrupted (Ctrl-C, `kill`).
//!
//! A normal exit drops the [`super::Slcan`] transport, which sends `C`. SIGINT and SIGTERM end
//! the process without running destructors, and an adapter left open keeps acknowledging
//! frames on the bus (it is a CAN node) until it is unplugged. So while at least one adapter is
//! open, a handler for both signals writes `C\r` to every registered serial descriptor, then
//! restores the default action and raises the signal again: the process ends exactly as it
//! would have, with the adapters closed.
//!
//! The handler is installed only where the signal still has its default action: a program that
//! handles SIGINT itself keeps its handler (and should drop its transports on the way out).

use std::os::fd::RawFd;
use std::sync::Once;
use std::sync::atomic::{AtomicI32, Ordering};

use nix::libc;

/// How many adapters one process can have registered at once (a segment per adapter; a focal
/// plane has at most ~45 segments). Beyond, adapters still work but are not closed on a signal.
const SLOTS: usize = 64;

/// Registered descriptors; -1 marks a free slot.
static FDS: [AtomicI32; SLOTS] = [const { AtomicI32::new(-1) }; SLOTS];

static INSTALL: Once = Once::new();

/// The close command of the Lawicel protocol.
const CLOSE: &[u8; 2] = b"C\r";

/// Keeps one descriptor registered; dropping it unregisters.
#[derive(Debug)]
pub(super) struct ExitGuard {
    slot: Option<usize>,
}

impl ExitGuard {
    /// Registers `fd` so that a SIGINT or SIGTERM writes `C\r` to it.
    pub(super) fn register(fd: RawFd) -> Self {
        INSTALL.call_once(install);
        let slot = FDS.iter().position(|s| {
            s.compare_exchange(-1, fd, Ordering::SeqCst, Ordering::SeqCst)
                .is_ok()
        });
        if slot.is_none() {
            tracing::warn!(
                "more than {SLOTS} slcan adapters open: this one is not closed on Ctrl-C"
            );
        }
        Self { slot }
    }
}

impl Drop for ExitGuard {
    fn drop(&mut self) {
        if let Some(s) = self.slot.and_then(|i| FDS.get(i)) {
            s.store(-1, Ordering::SeqCst);
        }
    }
}

// The handler must call the C library: see the SAFETY notes.
#[allow(unsafe_code)]
extern "C" fn on_signal(sig: libc::c_int) {
    for s in &FDS {
        let fd = s.load(Ordering::SeqCst);
        if fd >= 0 {
            // SAFETY: write(2) is async-signal-safe; the buffer is a static of 2 bytes and
            // the length passed is 2. A descriptor closed concurrently makes write fail with
            // EBADF, which is ignored (the transport unregisters before it closes, so the
            // window is the instant between those two steps, and nothing is corrupted by a
            // failed or misdirected 2-byte write).
            let _ = unsafe { libc::write(fd, CLOSE.as_ptr().cast(), CLOSE.len()) };
        }
    }
    // SAFETY: signal(2) and raise(3) are async-signal-safe; restoring SIG_DFL and raising the
    // same signal ends the process the way it would have ended without this handler.
    unsafe {
        libc::signal(sig, libc::SIG_DFL);
        libc::raise(sig);
    }
}

#[allow(unsafe_code)]
fn install() {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: sigaction with a null new action only reads the current one into `old`, a
        // zero-initialised plain C struct (all-zero is a valid `sigaction`).
        let mut old: libc::sigaction = unsafe { std::mem::zeroed() };
        let read = unsafe { libc::sigaction(sig, std::ptr::null(), &mut old) };
        if read != 0 || old.sa_sigaction != libc::SIG_DFL {
            continue;
        }
        // SAFETY: `on_signal` is an `extern "C" fn(c_int)` that only calls async-signal-safe
        // functions and reads atomics, so it is a valid handler for signal(2).
        unsafe {
            libc::signal(
                sig,
                on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t,
            );
        }
    }
}
