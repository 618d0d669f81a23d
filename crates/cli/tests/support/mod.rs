//! Shared by the CLI's interoperability tests: whether an outside tool (python-can, cantools,
//! can-utils, tshark) is there, and what to do when it is not.
//!
//! `.ci/run` installs every one of them, so under `CI=true` a missing tool fails the test
//! instead of skipping it: a green CI always means the tools really ran.

#![allow(dead_code, clippy::panic)]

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
