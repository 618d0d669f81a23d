//! `tessera-bootchain-harness`: runs the boot-chain scenario on QEMU `mps2-an386` (see
//! docs/bootchain.md): cold boot, a broadcast update to another application build, a restart,
//! a refused invalid image, a watchdog reset, and power cuts at the install's boundaries.
//!
//! Usage: `tessera-bootchain-harness --bins DIR --work DIR [--qemu PATH]`, where `DIR` holds
//! `boot.bin`, `app_v1.bin` and `app_v2.bin` (`arm-none-eabi-objcopy -O binary` of the
//! `bootchain` profile's binaries; `run.sh` makes them). Exit status 0 when every check
//! passed, 1 when one failed, 2 on bad arguments or missing files.

mod flash_file;
mod machine;
#[path = "../../bootchain/src/mailbox.rs"]
#[allow(dead_code)]
mod mailbox;
mod node;
mod scenario;

use std::path::PathBuf;
use std::process::ExitCode;

/// Why a check or a step failed, in words.
#[derive(Debug, Clone)]
pub struct Failure(pub String);

impl Failure {
    /// A failure saying `what`.
    pub fn new(what: impl Into<String>) -> Self {
        Self(what.into())
    }
}

impl std::fmt::Display for Failure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

struct Args {
    bins: PathBuf,
    work: PathBuf,
    qemu: PathBuf,
}

fn parse_args() -> Result<Args, String> {
    let mut bins = None;
    let mut work = None;
    let mut qemu = PathBuf::from("qemu-system-arm");
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        let mut value = || it.next().ok_or_else(|| format!("{a} needs a value"));
        match a.as_str() {
            "--bins" => bins = Some(PathBuf::from(value()?)),
            "--work" => work = Some(PathBuf::from(value()?)),
            "--qemu" => qemu = PathBuf::from(value()?),
            other => return Err(format!("unknown argument '{other}'")),
        }
    }
    Ok(Args {
        bins: bins.ok_or("--bins DIR is required")?,
        work: work.ok_or("--work DIR is required")?,
        qemu,
    })
}

fn main() -> ExitCode {
    let args = match parse_args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("tessera-bootchain-harness: {e}");
            eprintln!("usage: tessera-bootchain-harness --bins DIR --work DIR [--qemu PATH]");
            return ExitCode::from(2);
        }
    };
    let bench = match scenario::Bench::new(&args.bins, &args.work, &args.qemu) {
        Ok(b) => b,
        Err(e) => {
            eprintln!("tessera-bootchain-harness: {e}");
            return ExitCode::from(2);
        }
    };
    match scenario::run_all(&bench) {
        Ok(()) => {
            println!("boot chain: every check passed");
            ExitCode::SUCCESS
        }
        Err(e) => {
            println!("boot chain: FAILED: {e}");
            ExitCode::from(1)
        }
    }
}
