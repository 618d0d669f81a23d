//! The truth firewall: the host's control path sees the twin only through CAN frames and
//! camera pixels. Ground truth is reachable only through `tessera_twin::Oracle`, whose users
//! are reports, plots, the camera renderer and tests; this source scan fails if a control-path
//! module of `tessera-host` (engine, fleet, transport, the reconfiguration loop's steps, the
//! planner's inputs) names the oracle, the twin crate or a truth accessor.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};

/// Words a control-path module must not contain (outside comments).
const FORBIDDEN: &[&str] = &[
    "Oracle",
    "oracle(",
    "with_oracle",
    "tessera_twin",
    "TwinFocalPlane",
    "crate::twin",
    "fibre_xy_mm",
    "fibre_positions",
    "joints_deg(",
    "axis_params",
    "backlash_deg()",
    "rotor_offsets",
];

/// The twin transport is the control path's one contact with the twin: it may hold the
/// plane and move frames, never read its insides.
const TRANSPORT_FORBIDDEN: &[&str] = &[
    "Oracle",
    "oracle",
    ".mcus",
    ".axes",
    ".layout",
    "calibration",
    "joints",
    "fibre",
];

/// Modules of `crates/host/src` that are not on the control path: the camera renderer, the
/// reports, the twin and simulation builders (which hold the truth to hand to reports).
const NOT_CONTROL: &[&str] = &[
    "reconfig/camera.rs",
    "reconfig/report.rs",
    "twin.rs",
    "sim",
    "lib.rs",
];

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// Source without `//` comments (line and doc comments may name what they must not use).
fn code_of(text: &str) -> String {
    text.lines()
        .map(|l| match l.find("//") {
            Some(i) => &l[..i],
            None => l,
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// The forbidden words found in `text`, with their line numbers.
fn violations(text: &str, words: &[&str]) -> Vec<(usize, String)> {
    code_of(text)
        .lines()
        .enumerate()
        .flat_map(|(i, l)| {
            words
                .iter()
                .filter(move |w| l.contains(*w))
                .map(move |w| (i + 1, (*w).to_string()))
        })
        .collect()
}

fn host_src() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("src")
}

#[test]
fn the_scanner_catches_a_control_module_that_reads_the_truth() {
    let bad = "use tessera_twin::Oracle;\nfn f(p: &P) { let x = p.oracle().fibre_xy_mm(); }\n";
    let v = violations(bad, FORBIDDEN);
    assert!(v.len() >= 3, "{v:?}");
    assert_eq!(v[0].0, 1);
    let clean = "// The control path never uses the Oracle.\nfn g() {}\n";
    assert!(violations(clean, FORBIDDEN).is_empty());
}

#[test]
fn no_control_path_module_of_the_host_uses_the_oracle() {
    let src = host_src();
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    assert!(
        files.len() > 30,
        "host sources not found under {}",
        src.display()
    );
    let mut bad = Vec::new();
    let mut scanned = 0;
    for f in &files {
        let rel = f
            .strip_prefix(&src)
            .unwrap_or(f)
            .to_string_lossy()
            .replace('\\', "/");
        // A unit-test module (`tests.rs`, `*_tests.rs`, compiled only under `cfg(test)`) is not
        // on the control path: it may meter itself with the twin's tools.
        let unit_tests = rel.ends_with("/tests.rs") || rel.ends_with("_tests.rs");
        if unit_tests
            || NOT_CONTROL
                .iter()
                .any(|n| rel == *n || rel.starts_with(&format!("{n}/")))
        {
            continue;
        }
        let text = std::fs::read_to_string(f).unwrap_or_default();
        let words = if rel == "transport/twin.rs" {
            // It names the twin's plane type (that is what a transport drives).
            TRANSPORT_FORBIDDEN
        } else {
            FORBIDDEN
        };
        for (line, w) in violations(&text, words) {
            bad.push(format!("{rel}:{line}: `{w}`"));
        }
        scanned += 1;
    }
    assert!(scanned > 30, "only {scanned} control-path files scanned");
    assert!(
        bad.is_empty(),
        "control-path modules reach the ground truth:\n{}",
        bad.join("\n")
    );
}

#[test]
fn the_planner_and_the_lower_crates_cannot_reach_the_twin() {
    // The planner's inputs come from crates that do not depend on the twin at all.
    let crates = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    for c in ["planner", "geometry", "protocol", "metrology", "store"] {
        let toml = std::fs::read_to_string(crates.join(c).join("Cargo.toml"))
            .unwrap_or_else(|e| panic!("{c}/Cargo.toml: {e}"));
        assert!(
            !toml.contains("tessera-twin"),
            "crate {c} depends on the twin"
        );
    }
}

#[test]
fn the_twin_hands_out_the_truth_only_through_its_oracle() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../twin/src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    assert!(!files.is_empty());
    let mut bad = Vec::new();
    for f in &files {
        // The true camera is the renderer itself (its true fiducials and spots are what it
        // renders); the host reaches it only by naming `tessera_twin`, which the control-path
        // scan forbids.
        let in_camera = f.components().any(|c| c.as_os_str() == "camera");
        if in_camera || f.file_name().is_some_and(|n| n == "oracle.rs") {
            continue;
        }
        let text = std::fs::read_to_string(f).unwrap_or_default();
        for (line, w) in violations(&text, &["pub fn true_"]) {
            bad.push(format!("{}:{line}: `{w}`", f.display()));
        }
    }
    assert!(
        bad.is_empty(),
        "truth accessors outside the oracle:\n{}",
        bad.join("\n")
    );
    let oracle = std::fs::read_to_string(src.join("oracle.rs")).unwrap();
    for accessor in [
        "fn joints_deg",
        "fn fibre_positions",
        "fn axis_params",
        "fn calibrations",
    ] {
        assert!(oracle.contains(accessor), "oracle lacks {accessor}");
    }
}
