//! The scenario, in order, each step on the flash file the previous one left:
//!
//! 0. a bare board from the factory (bootloader and node id, no application): the bootloader
//!    waits in update mode; a broadcast update installs `app_v1` (every page copied);
//! 1. cold boot: the boot window, the jump (registers checked against the packed image),
//!    version 1.0.0 over the link and by `identify`, the boot path's meter; the flash is then
//!    kept as the power cuts' starting point;
//! 2. a broadcast update to `app_v2` from the running application (the driver reboots it into
//!    the bootloader), verified, installed and booted; 2.0.0 reported by the new code; the
//!    slot and the boot status read back from the file;
//! 3. power cycle: 2.0.0 boots from the file alone;
//! 4. an invalid image (one body byte flipped: the header's body CRC-32 no longer matches)
//!    refused at `update_end`, `boot_application` starts 2.0.0 again, and so does a power cycle;
//! 5. a stalled application: the watchdog resets the MCU, the bootloader sees the watchdog
//!    reset and starts the application, which comes up braked with the watchdog flag and
//!    stays running;
//! 6. power cuts from the flash of step 1 (see [`crate::scenario::cuts`]).

mod cuts;
mod meter;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use tessera_firmware::boot::status::Activity;
use tessera_firmware::boot::{NodeOutcome, UpdateReport};
use tessera_firmware::layout::APPLICATION_VECTOR_TABLE;
use tessera_protocol::{FirmwareVersion, NodeId, Reply, ReplyCode, Request, Status};

use crate::Failure;
use crate::flash_file::{self, FlashFile};
use crate::machine::{Machine, Setup};
use crate::node::{self, UpdateEnd};

/// The compiled version of `app_v1` (`bootchain/src/bin/app_v1.rs`).
pub const V1: FirmwareVersion = FirmwareVersion::new(1, 0, 0);
/// The compiled version of `app_v2`.
pub const V2: FirmwareVersion = FirmwareVersion::new(2, 0, 0);

/// Longest wait for the application after power-on: the 200 ms boot window, an image check
/// and, after a cut, the resumed install, in virtual time, on a loaded host.
const BOOT_TIMEOUT: Duration = Duration::from_secs(10);

/// Everything the scenario uses.
pub struct Bench {
    setup: Setup,
    boot: Vec<u8>,
    v1_body: Vec<u8>,
    v2_body: Vec<u8>,
    v1: Vec<u8>,
    v2: Vec<u8>,
    node: NodeId,
    bare: FlashFile,
}

impl Bench {
    /// Reads the binaries, packs the images, builds the bare board's flash.
    pub fn new(bins: &Path, work: &Path, qemu: &Path) -> Result<Self, Failure> {
        let read = |name: &str| {
            let p = bins.join(name);
            std::fs::read(&p).map_err(|e| Failure::new(format!("{}: {e}", p.display())))
        };
        let (boot, v1_body, v2_body) =
            (read("boot.bin")?, read("app_v1.bin")?, read("app_v2.bin")?);
        if v1_body == v2_body {
            return Err(Failure::new(
                "app_v1.bin and app_v2.bin are the same binary",
            ));
        }
        std::fs::create_dir_all(work)
            .map_err(|e| Failure::new(format!("{}: {e}", work.display())))?;
        let v1 = flash_file::pack(&v1_body, V1)?;
        let v2 = flash_file::pack(&v2_body, V2)?;
        let node = NodeId::new(3, 1, 17).map_err(|e| Failure::new(format!("node id: {e:?}")))?;
        let bare = FlashFile::factory(&boot, node)?;
        let alias = work.join("boot-alias.bin");
        std::fs::write(&alias, &boot)
            .map_err(|e| Failure::new(format!("{}: {e}", alias.display())))?;
        Ok(Self {
            setup: Setup {
                qemu: qemu.to_path_buf(),
                flash: work.join("flash.bin"),
                alias,
                work: work.to_path_buf(),
            },
            boot,
            v1_body,
            v2_body,
            v1,
            v2,
            node,
            bare,
        })
    }

    fn flash_path(&self) -> PathBuf {
        self.setup.flash.clone()
    }

    fn power_on(&self, name: &str) -> Result<Machine, Failure> {
        Machine::power_on(&self.setup, name)
    }

    /// The packed image and the body of `version`.
    fn image_of(&self, version: FirmwareVersion) -> Option<(&[u8], &[u8])> {
        if version == V1 {
            Some((&self.v1, &self.v1_body))
        } else if version == V2 {
            Some((&self.v2, &self.v2_body))
        } else {
            None
        }
    }
}

/// Runs every step; the first failure ends the run.
pub fn run_all(b: &Bench) -> Result<(), Failure> {
    println!(
        "boot chain: bootloader {} B, app_v1 image {} B, app_v2 image {} B, node {:?}",
        b.boot.len(),
        b.v1.len(),
        b.v2.len(),
        b.node
    );
    let t = Instant::now();
    b.bare.save(&b.flash_path())?;
    let mut m = b.power_on("bare board")?;
    let first = first_install(b, &mut m)?;
    m.power_cut();
    check_file(b, V1)?;
    pass(
        "bare board",
        t,
        &format!("update mode, {V1} installed and booted"),
    );

    let t = Instant::now();
    let mut m = b.power_on("cold boot")?;
    let cold = cold_boot(b, &mut m)?;
    m.power_cut();
    let before_update = FlashFile::load(&b.flash_path())?;
    pass("cold boot", t, &format!("{V1} running, jump checked"));

    let t = Instant::now();
    let mut m = b.power_on("update")?;
    expect_version(b, &mut m, V1)?;
    let (marks, report) = update_to_v2(b, &mut m)?;
    m.power_cut();
    check_file(b, V2)?;
    pass(
        "broadcast update",
        t,
        &format!(
            "{V1} -> {V2} from the application, booted by the new code ({} chunk frames, {} requests)",
            report.chunk_frames, report.requests
        ),
    );

    let t = Instant::now();
    let mut m = b.power_on("power cycle")?;
    expect_version(b, &mut m, V2)?;
    pass("power cycle", t, &format!("{V2} boots from the flash file"));

    let t = Instant::now();
    invalid_image(b, &mut m)?;
    m.power_cut();
    let mut m = b.power_on("after refusal")?;
    expect_version(b, &mut m, V2)?;
    check_file(b, V2)?;
    pass("invalid image", t, &format!("refused, {V2} still boots"));

    let t = Instant::now();
    watchdog(b, &mut m)?;
    m.power_cut();
    pass(
        "watchdog reset",
        t,
        "braked in the application, stays there",
    );

    let t = Instant::now();
    let cut_count = cuts::run(b, &before_update, &marks)?;
    pass(
        "power cuts",
        t,
        &format!("{cut_count} cut points, each old or new"),
    );

    meter::print(
        &cold,
        &[
            ("first install", &first, b.v1.len()),
            ("update", &marks, b.v2.len()),
        ],
    );
    Ok(())
}

fn pass(name: &str, since: Instant, what: &str) {
    println!(
        "PASS {name}: {what} ({:.1} s)",
        since.elapsed().as_secs_f64()
    );
}

/// Step 0: returns the bootloader's phase marks of the first install.
fn first_install(b: &Bench, m: &mut Machine) -> Result<Vec<cuts::PhaseMark>, Failure> {
    let boot = m.wait_line("boot: decided ", BOOT_TIMEOUT)?;
    if !(boot.contains("Update") && boot.contains("app_ok false")) {
        return Err(m.failure(format!("bare board decided '{boot}', not update mode")));
    }
    let (_, in_bootloader) = node::identify(m, b.node, 1)?;
    if !in_bootloader {
        return Err(m.failure("bare board: identify names the application".into()));
    }
    let (marks, _) = update(b, m, &b.v1, 4)?;
    expect_version(b, m, V1)?;
    Ok(marks)
}

/// Step 1: returns the meter line of the boot path.
fn cold_boot(b: &Bench, m: &mut Machine) -> Result<String, Failure> {
    let boot = m.wait_line("boot: decided ", BOOT_TIMEOUT)?;
    if !(boot.contains("Window") && boot.contains("app_ok true") && boot.contains("PowerOn")) {
        return Err(m.failure(format!("cold boot decided '{boot}', not the boot window")));
    }
    expect_version(b, m, V1)?;
    m.wait_line("meter: ", BOOT_TIMEOUT)
}

/// Waits for the application, checks the hand-over against the packed image of `version`,
/// and that `identify` over CAN gives the same version for the application program.
fn expect_version(b: &Bench, m: &mut Machine, version: FirmwareVersion) -> Result<(), Failure> {
    let app = node::expect_app(m, BOOT_TIMEOUT)?;
    if app.version != version {
        return Err(m.failure(format!("{} runs, {version} expected", app.version)));
    }
    let (_, body) = b
        .image_of(version)
        .ok_or_else(|| Failure::new(format!("no image of {version}")))?;
    check_handover(m, &app.line, body)?;
    let (reported, in_bootloader) = node::identify(m, b.node, 1)?;
    if reported != version || in_bootloader {
        return Err(m.failure(format!(
            "identify says {reported} (bootloader: {in_bootloader}), {version} expected"
        )));
    }
    Ok(())
}

/// The registers the application read on entry, against what the harness packed: `VTOR` =
/// the slot's vector table, the reset vector there = word 1 of the body = the running reset
/// handler, `MSP` just below word 0, no NVIC line enabled or pending, SysTick stopped.
fn check_handover(m: &Machine, line: &str, body: &[u8]) -> Result<(), Failure> {
    let (sp, reset) = flash_file::vector_words(body)?;
    let get = |k: &str| node::field(line, k);
    let word = |k: &str| word_after(line, k);
    let checks = [
        ("VTOR", get("VTOR") == Some(APPLICATION_VECTOR_TABLE)),
        ("table SP", get("SP") == Some(sp)),
        ("reset vector", get("reset") == Some(reset)),
        ("own reset handler", get("own") == Some(reset)),
        (
            "MSP",
            get("MSP").is_some_and(|msp| msp <= sp && sp - msp < 1024),
        ),
        ("NVIC enabled", get("en") == Some(0)),
        ("NVIC pending", get("pend") == Some(0)),
        ("SysTick", word("systick") == Some("false")),
        ("interrupts", word("irq-on") == Some("true")),
    ];
    match checks.iter().find(|(_, ok)| !ok) {
        None => Ok(()),
        Some((what, _)) => Err(m.failure(format!(
            "hand-over: {what} wrong in '{line}' (image SP {sp:#010x}, reset {reset:#010x})"
        ))),
    }
}

fn word_after<'a>(line: &'a str, key: &str) -> Option<&'a str> {
    let mut words = line.split_whitespace();
    while let Some(w) = words.next() {
        if w == key {
            return words.next();
        }
    }
    None
}

/// Step 2: returns the bootloader's phase marks of the update and the driver's counters.
fn update_to_v2(
    b: &Bench,
    m: &mut Machine,
) -> Result<(Vec<cuts::PhaseMark>, UpdateReport), Failure> {
    let r = update(b, m, &b.v2, 5)?;
    expect_version(b, m, V2)?;
    Ok(r)
}

/// A broadcast update of `image` that must end booted, with every update phase reported.
fn update(
    b: &Bench,
    m: &mut Machine,
    image: &[u8],
    session: u8,
) -> Result<(Vec<cuts::PhaseMark>, UpdateReport), Failure> {
    let from = m.lines.len();
    let report = match node::broadcast_update(m, b.node, image, session, 4)? {
        UpdateEnd::Finished(NodeOutcome::Booted, r) => r,
        other => return Err(m.failure(format!("update ended {other:?}"))),
    };
    // The install finishes after `boot_application` was acknowledged: wait for its end.
    m.wait_line_from("phase Verified", from, BOOT_TIMEOUT)?;
    let marks: Vec<cuts::PhaseMark> = m.lines[from..]
        .iter()
        .filter_map(|l| cuts::PhaseMark::parse(l))
        .collect();
    let names: Vec<&str> = marks.iter().map(|p| p.name.as_str()).collect();
    let wanted = [
        "Erasing",
        "Receiving",
        "Complete",
        "Installing",
        "Cleaning",
        "Verified",
    ];
    if !wanted.iter().all(|w| names.contains(w)) {
        return Err(m.failure(format!("update phases {names:?}, expected {wanted:?}")));
    }
    Ok((marks, report))
}

/// The file holds `version`'s image in the slot, stamped, with no activity.
fn check_file(b: &Bench, version: FirmwareVersion) -> Result<(), Failure> {
    let (image, _) = b
        .image_of(version)
        .ok_or_else(|| Failure::new(format!("no image of {version}")))?;
    let mut f = FlashFile::load(&b.flash_path())?;
    let rec = f.boot_record()?;
    if !f.slot_holds(image)
        || rec.app != Some(flash_file::stamp_of(image))
        || rec.activity != Activity::None
    {
        return Err(Failure::new(format!(
            "flash file: slot or boot status is not {version} installed ({rec:?})"
        )));
    }
    Ok(())
}

/// Step 4, from a running 2.0.0: an update to a corrupted 1.0.0 image.
fn invalid_image(b: &Bench, m: &mut Machine) -> Result<(), Failure> {
    let mut bad = b.v1.clone();
    let at = bad.len() / 2;
    bad[at] ^= 0x5A;
    match node::broadcast_update(m, b.node, &bad, 6, 1)? {
        UpdateEnd::Finished(NodeOutcome::Refused(ReplyCode::ChecksumMismatch), _) => {}
        other => return Err(m.failure(format!("corrupted image: update ended {other:?}"))),
    }
    let (code, _) = node::request(m, b.node, 2, Request::BootApplication)?;
    if code != ReplyCode::Ok {
        return Err(m.failure(format!("boot_application after the refusal: {code:?}")));
    }
    expect_version(b, m, V2)
}

/// Step 5, on a running application.
fn watchdog(b: &Bench, m: &mut Machine) -> Result<(), Failure> {
    m.stall()?;
    let boot = m.wait_line("boot: decided ", BOOT_TIMEOUT)?;
    if !boot.contains("reset Watchdog") || !boot.contains("Window") {
        return Err(m.failure(format!("after the stall the bootloader decided '{boot}'")));
    }
    expect_version(b, m, V2)?;
    let braked = Status::WATCHDOG_RESET
        .union(Status::BRAKED_ALPHA)
        .union(Status::BRAKED_BETA);
    let seen = m
        .lines
        .iter()
        .rev()
        .find(|l| l.starts_with("app: reset "))
        .cloned();
    if !seen
        .as_deref()
        .is_some_and(|l| l.starts_with("app: reset Watchdog"))
    {
        return Err(m.failure(format!(
            "the application saw {seen:?}, not a watchdog reset"
        )));
    }
    match node::request(m, b.node, 3, Request::Status)? {
        (ReplyCode::Ok, Reply::Status(s))
            if s.flags.contains(braked) && !s.flags.contains(Status::BOOTLOADER) => {}
        other => return Err(m.failure(format!("status after the watchdog reset: {other:?}"))),
    }
    // Still the application a while later: no reset loop.
    if let Some(l) = m.poll_line("boot: decided ", Duration::from_millis(300)) {
        return Err(m.failure(format!("reset again after the watchdog reset: '{l}'")));
    }
    let (_, in_bootloader) = node::identify(m, b.node, 4)?;
    if in_bootloader {
        return Err(m.failure("the bootloader answers after the watchdog reset".into()));
    }
    Ok(())
}
