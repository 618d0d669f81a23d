//! Shared by the CLI's tests: whether an outside tool (python-can, cantools, can-utils, tshark)
//! is there and what to do when it is not, and a scratch directory removed on drop.
//!
//! `.ci/run` installs every one of them, so under `CI=true` a missing tool fails the test
//! instead of skipping it: a green CI always means the tools really ran.

#![allow(dead_code, clippy::panic)]

use std::path::PathBuf;
use std::process::{Command, Stdio};

/// True when `program args...` runs and exits with success (its output is discarded).
pub(crate) fn runs(program: &str, args: &[&str]) -> bool {
    Command::new(program)
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// True when python3 can import every module named.
pub(crate) fn python_has(modules: &[&str]) -> bool {
    runs(
        "python3",
        &["-c", &format!("import {}", modules.join(", "))],
    )
}

/// Whether a test that needs `what` may run: true when `present`; otherwise prints a SKIPPED
/// line naming the install command and returns false, or panics under `CI=true`.
pub(crate) fn tool_present(present: bool, what: &str, install: &str) -> bool {
    if present {
        return true;
    }
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!("{what} is missing and CI=true: .ci/run installs it ({install})");
    }
    eprintln!("SKIPPED: {what} is not installed ({install})");
    false
}

/// A scratch directory `tessera-{prefix}-{name}-{pid}` under the system's temporary directory,
/// emptied when made and removed when dropped.
pub(crate) struct TempDir(pub(crate) PathBuf);

impl TempDir {
    pub(crate) fn new(prefix: &str, name: &str) -> Self {
        let p =
            std::env::temp_dir().join(format!("tessera-{prefix}-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).expect("creating a scratch directory");
        Self(p)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
