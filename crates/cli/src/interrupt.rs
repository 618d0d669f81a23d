//! Ctrl-C and SIGTERM.
//!
//! Outside a stoppable section a signal ends the program at once, as it would without a
//! handler (exit status 128 + signal number). Inside one ([`stoppable`]), held by a command
//! that moves robots or updates firmware, the first signal only raises a flag: the command
//! polls [`requested`] (or hands [`flag`] to the host code, which polls it between bus
//! exchanges), sends `stop` to every segment, and returns [`Interrupted`], which `main` turns
//! into the same exit status. A second signal ends the program at once, so a command that
//! does not poll can never hold the terminal hostage.

use std::fmt;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};

use signal_hook::consts::{SIGINT, SIGTERM};

/// The shared state of the handlers.
struct State {
    /// True outside a stoppable section, and after the first signal inside one: the next
    /// signal ends the program.
    exit_now: Arc<AtomicBool>,
    /// The signal received inside a stoppable section (0: none).
    received: Arc<AtomicUsize>,
    /// Raised with `received`, for host code that takes an `AtomicBool`.
    raised: Arc<AtomicBool>,
}

static STATE: OnceLock<State> = OnceLock::new();

/// Registers the handlers. Call once, first thing in `main`.
pub(crate) fn install() -> std::io::Result<()> {
    let state = State {
        exit_now: Arc::new(AtomicBool::new(true)),
        received: Arc::new(AtomicUsize::new(0)),
        raised: Arc::new(AtomicBool::new(false)),
    };
    for signal in [SIGINT, SIGTERM] {
        let status = 128 + signal;
        // Registration order is execution order: the exit check sees `exit_now` as it was
        // before this signal; the later actions then arm it for the next one.
        signal_hook::flag::register_conditional_shutdown(
            signal,
            status,
            Arc::clone(&state.exit_now),
        )?;
        signal_hook::flag::register(signal, Arc::clone(&state.exit_now))?;
        signal_hook::flag::register(signal, Arc::clone(&state.raised))?;
        // `received` records which signal: `register_usize` stores the value given.
        signal_hook::flag::register_usize(signal, Arc::clone(&state.received), signal as usize)?;
    }
    // A second install keeps the first state; the handlers it registered also act on it.
    let _ = STATE.set(state);
    Ok(())
}

/// A section during which the first signal is a request to stop, not the end of the program.
pub(crate) struct Stoppable(());

/// Enters a stoppable section (until the guard is dropped). Only code that polls
/// [`requested`] or [`flag`] may hold one: inside it the first signal does not end the program.
/// `what` says what the section does, for the info line (`-v`) that says a signal now stops
/// the robots.
pub(crate) fn stoppable(what: &str) -> Stoppable {
    if let Some(s) = STATE.get()
        && s.received.load(Ordering::SeqCst) == 0
    {
        s.exit_now.store(false, Ordering::SeqCst);
        tracing::info!("{what}: Ctrl-C or SIGTERM now sends stop to every segment");
    }
    Stoppable(())
}

impl Drop for Stoppable {
    fn drop(&mut self) {
        if let Some(s) = STATE.get() {
            s.exit_now.store(true, Ordering::SeqCst);
        }
    }
}

/// The signal received inside a stoppable section, if any.
pub(crate) fn requested() -> Option<Signal> {
    let n = STATE.get()?.received.load(Ordering::SeqCst);
    match i32::try_from(n).ok()? {
        SIGINT => Some(Signal::Interrupt),
        SIGTERM => Some(Signal::Terminate),
        _ => None,
    }
}

/// The flag raised by a signal inside a stoppable section, for code that polls an
/// `AtomicBool` (a never-raised flag if the handlers are not installed).
pub(crate) fn flag() -> Arc<AtomicBool> {
    STATE.get().map_or_else(
        || Arc::new(AtomicBool::new(false)),
        |s| Arc::clone(&s.raised),
    )
}

/// Makes `fp`'s waits for motion end as soon as a signal arrives inside a stoppable section
/// (see `FocalPlane::watch_stop_request`), so that [`stop_if_requested`] runs at once.
pub(crate) fn watch(fp: &mut tessera_host::fleet::FocalPlane) {
    fp.watch_stop_request(flag());
}

/// If a stop was requested: `stop` on every segment of `fp` (the highest-priority broadcast,
/// then each silent robot asked again), and the [`Interrupted`] error saying how many robots
/// acknowledged it. The one call a motion or update loop makes between its bus exchanges.
pub(crate) fn stop_if_requested(
    fp: &mut tessera_host::fleet::FocalPlane,
) -> Result<(), Interrupted> {
    let Some(signal) = requested() else {
        return Ok(());
    };
    let acks = fp.stop_all();
    let ok = acks.values().filter(|r| r.is_ok()).count();
    Err(Interrupted {
        signal,
        what: format!(
            "stop sent to every segment, {ok} of {} robots acknowledged it",
            acks.len()
        ),
    })
}

/// The signals handled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Signal {
    /// SIGINT: Ctrl-C at the terminal.
    Interrupt,
    /// SIGTERM: a service manager or `kill`.
    Terminate,
}

impl Signal {
    /// The exit status of a program ended by this signal (shell convention, 128 + number).
    pub(crate) fn exit_status(self) -> u8 {
        match self {
            Self::Interrupt => 130,
            Self::Terminate => 143,
        }
    }
}

impl fmt::Display for Signal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Interrupt => "Ctrl-C (SIGINT)",
            Self::Terminate => "SIGTERM",
        })
    }
}

/// A command ended early by a signal: `main` prints it and exits with the signal's status.
#[derive(Debug)]
pub(crate) struct Interrupted {
    /// Which signal.
    pub(crate) signal: Signal,
    /// What was done about it (e.g. "stop sent to every segment, 63 of 63 robots acknowledged").
    pub(crate) what: String,
}

impl fmt::Display for Interrupted {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "interrupted by {}", self.signal)?;
        if !self.what.is_empty() {
            write!(f, ": {}", self.what)?;
        }
        Ok(())
    }
}

impl std::error::Error for Interrupted {}
