//! Power cuts during an update from 1.0.0 to 2.0.0, from the flash the uncut update started
//! from, at the boundaries the bootloader reported in that update (its `phase ... at ops ...` lines count every erase
//! and program by region since its reset): in the pre-erase of the staging pages, in the
//! middle of the chunk stream, in the `Installing` record, at the first erase of the slot, in
//! the middle of the copy, in the stamp record, in the clean-up of the staging pages.
//!
//! Each run: power on that flash, `reboot_to_bootloader`, arm the cut (the counts start
//! there, from zero: checked), run the driver until the guest says `CUT`, kill QEMU, power on
//! again. The node must end in an application, the old or the new, never neither: either it
//! starts one by itself (boot window, or a resumed install), or it waits in update mode with
//! the old image verified (`app_ok true`) and `boot_application` starts that. Then the
//! running code's version, the hand-over, `identify`, and the slot and boot status in the file
//! must all name the same image, and the outcome must be the one the cut point allows.

use std::time::{Duration, Instant};

use tessera_firmware::boot::NodeOutcome;
use tessera_firmware::layout::{APPLICATION, BOOT_STATUS, PageRange, STAGING};
use tessera_protocol::{FirmwareVersion, ReplyCode, Request};

use super::{BOOT_TIMEOUT, Bench, V1, V2, check_file, check_handover, pass};
use crate::Failure;
use crate::flash_file::FlashFile;
use crate::machine::Machine;
use crate::node::{self, UpdateEnd};

/// One `phase NAME at ops app E/P status E/P staging E/P logs E/P busy N frames F in C clocks`
/// line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PhaseMark {
    /// The phase entered.
    pub name: String,
    /// Erases and programs so far: application slot.
    pub app: (u32, u32),
    /// Boot-status pages.
    pub status: (u32, u32),
    /// Staging pages.
    pub staging: (u32, u32),
    /// Busy clocks since the bootloader's clock started.
    pub busy: u32,
    /// Frames handed to `on_can_frame` so far.
    pub frames: u32,
    /// Clocks spent in `on_can_frame` so far.
    pub frame_clocks: u32,
}

impl PhaseMark {
    /// Parses a phase line (`None` for any other line).
    pub fn parse(line: &str) -> Option<Self> {
        let rest = line.strip_prefix("phase ")?;
        let name = rest.split_whitespace().next()?.to_string();
        let pair = |key: &str| {
            let v = super::word_after(line, key)?;
            let (e, p) = v.split_once('/')?;
            Some((e.parse().ok()?, p.parse().ok()?))
        };
        Some(Self {
            name,
            app: pair("app")?,
            status: pair("status")?,
            staging: pair("staging")?,
            busy: node::field(line, "busy")?,
            frames: node::field(line, "frames")?,
            frame_clocks: node::field(line, "in")?,
        })
    }
}

/// Which image may run after the cut.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Expect {
    Old,
    New,
    Either,
}

#[derive(Debug, Clone, Copy)]
struct Cut {
    name: &'static str,
    program: bool,
    pages: PageRange,
    nth: u32,
    expect: Expect,
}

fn mark<'a>(marks: &'a [PhaseMark], name: &str) -> Result<&'a PhaseMark, Failure> {
    marks
        .iter()
        .find(|m| m.name == name)
        .ok_or_else(|| Failure::new(format!("no '{name}' phase in the update")))
}

/// The cut points, from the uncut update's marks; those whose operation did not occur in it
/// (nothing to erase, say) are left out.
fn cut_points(marks: &[PhaseMark]) -> Result<Vec<Cut>, Failure> {
    let receiving = mark(marks, "Receiving")?;
    let complete = mark(marks, "Complete")?;
    let installing = mark(marks, "Installing")?;
    let cleaning = mark(marks, "Cleaning")?;
    let verified = mark(marks, "Verified")?;
    let pre_erases = receiving.staging.0;
    let cleanup_erases = verified.staging.0 - pre_erases;
    let all = [
        (
            "staging pre-erase",
            false,
            STAGING,
            pre_erases / 2,
            pre_erases,
            Expect::Old,
        ),
        (
            "chunk stream",
            true,
            STAGING,
            complete.staging.1 / 2,
            complete.staging.1,
            Expect::Old,
        ),
        (
            "installing record",
            true,
            BOOT_STATUS,
            installing.status.1.saturating_sub(1),
            installing.status.1,
            Expect::Either,
        ),
        (
            "first slot erase",
            false,
            APPLICATION,
            0,
            cleaning.app.0,
            Expect::New,
        ),
        (
            "mid-copy program",
            true,
            APPLICATION,
            cleaning.app.1 / 2,
            cleaning.app.1,
            Expect::New,
        ),
        (
            "stamp record",
            true,
            BOOT_STATUS,
            cleaning.status.1.saturating_sub(1),
            cleaning.status.1,
            Expect::New,
        ),
        (
            "staging clean-up",
            false,
            STAGING,
            pre_erases + cleanup_erases / 2,
            verified.staging.0,
            Expect::New,
        ),
    ];
    Ok(all
        .into_iter()
        .filter(|(_, _, _, nth, total, _)| nth < total)
        .map(|(name, program, pages, nth, _, expect)| Cut {
            name,
            program,
            pages,
            nth,
            expect,
        })
        .collect())
}

/// Runs every cut point; returns how many.
pub fn run(b: &Bench, start: &FlashFile, marks: &[PhaseMark]) -> Result<usize, Failure> {
    let cuts = cut_points(marks)?;
    for c in &cuts {
        let t = Instant::now();
        let v = run_one(b, start, c)?;
        let kind = if c.program { "program" } else { "erase" };
        pass(
            &format!("cut at {}", c.name),
            t,
            &format!(
                "before {kind} #{} in pages {}-{}: {v} runs",
                c.nth,
                c.pages.first,
                c.pages.first + c.pages.count - 1
            ),
        );
    }
    Ok(cuts.len())
}

fn run_one(b: &Bench, start: &FlashFile, c: &Cut) -> Result<FirmwareVersion, Failure> {
    start.save(&b.flash_path())?;
    let mut m = b.power_on(c.name)?;
    super::expect_version(b, &mut m, V1)?;
    let (code, _) = node::request(&mut m, b.node, 9, Request::RebootToBootloader)?;
    if code != ReplyCode::Ok {
        return Err(m.failure(format!("reboot_to_bootloader: {code:?}")));
    }
    let boot = m.wait_line("boot: decided ", BOOT_TIMEOUT)?;
    if !boot.contains("Update") {
        return Err(m.failure(format!("reboot_to_bootloader: bootloader decided '{boot}'")));
    }
    m.arm_cut(c.program, c.pages.first, c.pages.count, c.nth)?;
    let armed = m.wait_line("armed cut", BOOT_TIMEOUT)?;
    if !armed.ends_with("at ops app 0/0 status 0/0 staging 0/0 logs 0/0") {
        return Err(m.failure(format!(
            "flash operations before the cut was armed: '{armed}'"
        )));
    }
    match node::broadcast_update(&mut m, b.node, &b.v2, 7, 4)? {
        UpdateEnd::Cut => {}
        // The driver is done once the node verified and acknowledged `boot_application`; the
        // install runs after that.
        UpdateEnd::Finished(NodeOutcome::Booted, _) => {
            if m.poll_line("CUT", BOOT_TIMEOUT).is_none() {
                return Err(m.failure("cut point not reached: the install finished".into()));
            }
        }
        other => return Err(m.failure(format!("cut point not reached: update ended {other:?}"))),
    }
    m.power_cut();
    let mut m = b.power_on(&format!("{} restart", c.name))?;
    let v = recover(b, &mut m)?;
    let allowed = match c.expect {
        Expect::Old => v == V1,
        Expect::New => v == V2,
        Expect::Either => v == V1 || v == V2,
    };
    if !allowed {
        return Err(m.failure(format!("{v} runs after the cut, {:?} expected", c.expect)));
    }
    check_file(b, v)?;
    m.power_cut();
    Ok(v)
}

/// After the restart: the version that ends up running (by itself, or by `boot_application`
/// from update mode with the old image verified).
fn recover(b: &Bench, m: &mut Machine) -> Result<FirmwareVersion, Failure> {
    let boot = m.wait_line("boot: decided ", BOOT_TIMEOUT)?;
    // The boot window is virtual time (`sleep=off`: no wall time); a resumed install is a
    // few million instructions. 1.5 s of wall time without an application means the node
    // waits in update mode for the host.
    let line = match m.poll_line("app: version ", Duration::from_millis(1500)) {
        Some(l) => l,
        None => {
            if !boot.contains("app_ok true") {
                return Err(m.failure(format!(
                    "neither image: no application started and the bootloader decided '{boot}'"
                )));
            }
            let (code, _) = node::request(m, b.node, 10, Request::BootApplication)?;
            if code != ReplyCode::Ok {
                return Err(m.failure(format!("boot_application in update mode: {code:?}")));
            }
            m.wait_line("app: version ", BOOT_TIMEOUT)?
        }
    };
    let app = node::app_started(m, line)?;
    let (_, body) = b
        .image_of(app.version)
        .ok_or_else(|| m.failure(format!("{} is neither image", app.version)))?;
    check_handover(m, &app.line, body)?;
    let (reported, in_bootloader) = node::identify(m, b.node, 11)?;
    if reported != app.version || in_bootloader {
        return Err(m.failure(format!(
            "identify says {reported}, the code {}",
            app.version
        )));
    }
    Ok(app.version)
}
