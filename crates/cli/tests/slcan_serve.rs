//! `tessera slcan serve` reached by standard tools: python-can's `slcan` interface with a
//! status request encoded by cantools from Tessera's own DBC, and Tessera's own slcan host.
//!
//! The python part needs `python3 -c "import can, cantools, serial"` (`pip install python-can
//! cantools pyserial`, which `.ci/run` does); without it that part says it is skipped (under
//! `CI=true` it fails) and the Tessera part still runs.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};

mod support;

const TESSERA: &str = env!("CARGO_BIN_EXE_tessera");

/// A running `tessera slcan serve`, killed when dropped.
struct Server {
    child: Child,
    device: String,
    /// The server's standard output, kept open so that its banner does not hit a closed pipe.
    _banner: BufReader<std::process::ChildStdout>,
}

impl Server {
    fn start(bus: &str, extra: &[&str]) -> Self {
        let mut child = Command::new(TESSERA)
            .args(["slcan", "serve", "--bus", bus])
            .args(extra)
            .stdout(Stdio::piped())
            .spawn()
            .unwrap();
        let mut banner = BufReader::new(child.stdout.take().unwrap());
        let mut first = String::new();
        banner.read_line(&mut first).unwrap();
        // "slcan adapter (Lawicel) on /dev/pts/3 serving ..."
        let device = first
            .split_whitespace()
            .skip_while(|w| *w != "on")
            .nth(1)
            .unwrap_or_else(|| panic!("no device in {first:?}"))
            .to_owned();
        Self {
            child,
            device,
            _banner: banner,
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn temp_path(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("tessera-{}-{name}", std::process::id()))
}

#[test]
fn python_can_and_cantools_drive_the_served_segment() {
    if !support::tool_present(
        support::python_has(&["can", "cantools", "serial"]),
        "python3 with python-can, cantools and pyserial",
        "pip install python-can cantools pyserial",
    ) {
        return;
    }
    let dbc = temp_path("status.dbc");
    let ok = Command::new(TESSERA)
        .args(["protocol", "dbc", "-o"])
        .arg(&dbc)
        .status()
        .unwrap();
    assert!(ok.success());
    // The digital twin: the real firmware answers.
    let server = Server::start("twin", &[]);
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/interop/slcan_status.py");
    let out = Command::new("python3")
        .arg(script)
        .arg(&server.device)
        .arg(&dbc)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains("'NODE_ID_ASSIGNED': 1"), "{text}");
    let _ = std::fs::remove_file(&dbc);
}

#[test]
fn tessera_reaches_the_served_segment_as_either_adapter() {
    for dialect in ["lawicel", "canable"] {
        let link = temp_path(&format!("slcan-{dialect}"));
        let args = ["--dialect", dialect, "--link", link.to_str().unwrap()];
        let server = Server::start("sim", &args);
        for device in [server.device.as_str(), link.to_str().unwrap()] {
            let out = Command::new(TESSERA)
                .args(["fleet", "--bus", &format!("slcan:{device}"), "status"])
                .output()
                .unwrap();
            let text = String::from_utf8_lossy(&out.stdout);
            assert!(
                out.status.success() && text.contains("63 of 63 robots ok"),
                "{dialect} {device}: {text}{}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        drop(server);
        let _ = std::fs::remove_file(&link);
    }
}
