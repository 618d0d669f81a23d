//! What the bad-input suites share: a case table run through the built binary, with every
//! mismatch collected before failing.

#![allow(dead_code)] // each test file uses its own part

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// One bad input: the arguments, the exit status expected (2: refused by the option parser
/// before anything runs; 1: refused by the command) and a fragment of standard error.
pub(crate) struct Case {
    pub(crate) args: &'static [&'static str],
    pub(crate) code: i32,
    pub(crate) fragment: &'static str,
}

pub(crate) const fn case(args: &'static [&'static str], code: i32, fragment: &'static str) -> Case {
    Case {
        args,
        code,
        fragment,
    }
}

/// A fresh working directory per test (commands write their outputs to the current one).
pub(crate) fn workdir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("tessera-bad-input-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Runs `tessera ARGS` in `dir` (no RUST_LOG, no standard input).
pub(crate) fn tessera(dir: &Path, args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_tessera"))
        .args(args)
        .current_dir(dir)
        .env_remove("RUST_LOG")
        .env_remove("TESSERA_DB")
        .stdin(Stdio::null())
        .output()
        .unwrap()
}

/// Runs every case; collects every mismatch before failing, so one run lists them all. A
/// panic, a wrong exit status, a missing fragment or a Rust Debug structure in the message is
/// a mismatch.
pub(crate) fn check(dir: &Path, cases: &[Case]) {
    let mut wrong = Vec::new();
    for c in cases {
        let out = tessera(dir, c.args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        let code = out.status.code();
        let problem = if stderr.contains("panicked") {
            Some("panicked".to_string())
        } else if code != Some(c.code) {
            Some(format!("exit status {code:?}, expected {}", c.code))
        } else if !stderr.contains(c.fragment) {
            Some(format!("message lacks `{}`", c.fragment))
        } else if stderr.contains("{ ") && stderr.contains(" }") && !stderr.contains("Usage") {
            Some("message prints a Debug structure".to_string())
        } else {
            None
        };
        if let Some(p) = problem {
            wrong.push(format!(
                "tessera {}: {p}\n  stderr: {}",
                c.args.join(" "),
                stderr.trim()
            ));
        }
    }
    assert!(
        wrong.is_empty(),
        "{} case(s) wrong:\n{}",
        wrong.len(),
        wrong.join("\n")
    );
}
