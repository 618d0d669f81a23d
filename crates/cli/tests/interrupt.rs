//! Ctrl-C and SIGTERM while robots move or firmware streams: the command sends stop to every
//! segment, says how many robots acknowledged it, and exits with the signal's status (130 for
//! SIGINT, 143 for SIGTERM).
//!
//! Each test starts the built binary with `-v`, waits for the info line that says the command
//! entered its stoppable section (from then on the first signal is a request to stop), sends
//! one signal with `kill`, and waits for the program to end by itself. Whatever step the
//! command is at when the signal lands (building the plane, commissioning, uploading,
//! moving, between iterations), it must end this way; no test measures how fast.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// The info line of `interrupt::stoppable`.
const ARMED: &str = "Ctrl-C or SIGTERM now sends stop to every segment";

fn workdir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("tessera-interrupt-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// What the interrupted program did.
struct Ended {
    code: Option<i32>,
    stderr: String,
    stdout: String,
}

/// Runs `tessera -v ARGS` in `dir`, sends `signal` (`INT` or `TERM`) once the stoppable
/// section is entered, and waits for the end.
fn interrupt(dir: &Path, args: &[&str], signal: &str) -> Ended {
    let mut child = Command::new(env!("CARGO_BIN_EXE_tessera"))
        .arg("-v")
        .args(args)
        .current_dir(dir)
        .env_remove("RUST_LOG")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Standard output is drained on a thread so that the program never blocks on a full pipe.
    let mut out = child.stdout.take().unwrap();
    let stdout = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = out.read_to_string(&mut s);
        s
    });
    let mut err = BufReader::new(child.stderr.take().unwrap());
    let mut stderr = String::new();
    loop {
        let mut line = String::new();
        let n = err.read_line(&mut line).unwrap();
        stderr.push_str(&line);
        if n == 0 {
            panic!(
                "tessera {} ended before its stoppable section:\n{stderr}",
                args.join(" ")
            );
        }
        if line.contains(ARMED) {
            break;
        }
    }
    let kill = Command::new("kill")
        .args([format!("-{signal}"), child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success(), "kill -{signal} failed");
    err.read_to_string(&mut stderr).unwrap();
    let status = child.wait().unwrap();
    Ended {
        code: status.code(),
        stderr,
        stdout: stdout.join().unwrap(),
    }
}

/// The common checks: the signal's exit status, the stop and its acknowledgements, no panic.
fn assert_stopped(e: &Ended, status: i32, signal: &str, robots: usize) {
    assert!(!e.stderr.contains("panicked"), "{}", e.stderr);
    assert_eq!(e.code, Some(status), "{}\n{}", e.stderr, e.stdout);
    let said = format!(
        "interrupted by {signal}: stop sent to every segment, {robots} of {robots} robots acknowledged it"
    );
    assert!(e.stderr.contains(&said), "lacks `{said}`:\n{}", e.stderr);
}

/// On the twin the module is commissioned (a sequenced datum of every robot) before the go-to:
/// the signal lands while robots move, and every one of the 63 acknowledges the stop.
#[test]
fn ctrl_c_during_a_twin_goto_stops_every_robot() {
    let dir = workdir("goto");
    let e = interrupt(&dir, &["fleet", "goto", "5", "10", "30"], "INT");
    assert_stopped(&e, 130, "Ctrl-C (SIGINT)", 63);
    // The go-to's own report never claims success.
    assert!(
        !e.stdout.contains("robots ended where commanded"),
        "{}",
        e.stdout
    );
}

/// The reconfiguration loop on the protocol-level simulation, ended by SIGTERM.
#[test]
fn sigterm_during_reconfigure_stops_every_robot() {
    let dir = workdir("reconfigure");
    let e = interrupt(
        &dir,
        &["reconfigure", "--bus", "sim", "--out", "out"],
        "TERM",
    );
    assert_stopped(&e, 143, "SIGTERM", 63);
    // No report of a loop that did not finish.
    assert!(!dir.join("out").join("report.txt").exists());
}

/// A firmware update of the twin's module (the real bootloader in every node).
#[test]
fn ctrl_c_during_a_firmware_update_stops_every_segment() {
    let dir = workdir("update");
    let pack = Command::new(env!("CARGO_BIN_EXE_tessera"))
        .args([
            "firmware",
            "pack",
            "synthetic:40000",
            "--version",
            "9.9.9",
            "-o",
            "new.tsfw",
        ])
        .current_dir(&dir)
        .output()
        .unwrap();
    assert!(
        pack.status.success(),
        "{}",
        String::from_utf8_lossy(&pack.stderr)
    );
    let e = interrupt(&dir, &["firmware", "update", "new.tsfw"], "INT");
    assert!(!e.stderr.contains("panicked"), "{}", e.stderr);
    assert_eq!(e.code, Some(130), "{}\n{}", e.stderr, e.stdout);
    assert!(
        e.stderr
            .contains("interrupted by Ctrl-C (SIGINT): stop sent to every segment"),
        "{}",
        e.stderr
    );
}
