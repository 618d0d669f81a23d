//! The README's headline figure, guarded: `tessera reconfigure --world ideal` on the module twin,
//! exactly as a newcomer runs it, over the seeds BENCHMARKS.md quotes ("Closed loop on the
//! twin", seeds 1-10: 614 of 617 targeted robots within 5 um, 99.51 %, final RMS 1.34-3.19 um).
//!
//! The default world, `adversarial` (every robot its own part, the true camera at 10,000 e-/s per
//! fibre; docs/twin.md), is guarded too, at the figure BENCHMARKS.md quotes for it ("Two
//! worlds", seeds 1-5: 188 of 306, 61.44 %).
//!
//! The test runs the built binary so that every default (camera, turbulence, fibre flux,
//! estimator, commissioning) is the one the command uses; a library-level copy of those
//! defaults would drift from it. The bounds are on both sides: a figure that improves by more
//! than a point is as much a change to explain (and to re-measure in BENCHMARKS.md) as one that
//! degrades.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;
use std::process::Command;

/// The figures of one run, parsed from the report's `final:` line.
#[derive(Debug)]
struct Final {
    within_pct: f64,
    measured: u32,
    rms_um: f64,
}

fn parse_final(report: &str) -> Final {
    let line = report
        .lines()
        .find(|l| l.starts_with("final: "))
        .unwrap_or_else(|| panic!("no `final:` line in the report:\n{report}"));
    // "final: 99.50% of 62 measured robots within 5 um, RMS 1.80 um, p90 ..."
    let words: Vec<&str> = line.split_whitespace().collect();
    let within_pct = words[1].trim_end_matches('%').parse().unwrap();
    let measured = words[3].parse().unwrap();
    let rms_pos = words.iter().position(|w| *w == "RMS").unwrap();
    let rms_um = words[rms_pos + 1].parse().unwrap();
    Final {
        within_pct,
        measured,
        rms_um,
    }
}

fn reconfigure(world: &str, seed: u64, out: &Path) -> Final {
    let output = Command::new(env!("CARGO_BIN_EXE_tessera"))
        .args(["reconfigure", "--world", world, "--seed", &seed.to_string()])
        .args(["--target-seed", &seed.to_string()])
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "seed {seed}: exit {:?}\n{stdout}\n{}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    let f = parse_final(&stdout);
    println!("seed {seed}: {f:?}");
    f
}

/// Seeds 1-10 as BENCHMARKS.md: the pooled fraction within 5 um stays within one point of
/// 99.51 %, every seed measures its targeted robots, and each seed's final RMS stays near the
/// quoted 1.34-3.19 um range.
#[test]
fn module_twin_reconfiguration_matches_benchmarks() {
    let dir = std::env::temp_dir().join(format!("tessera-headline-{}", std::process::id()));
    let (mut within, mut measured) = (0.0, 0u32);
    for seed in 1..=10 {
        let f = reconfigure("ideal", seed, &dir.join(seed.to_string()));
        assert!(
            (0.9..=4.0).contains(&f.rms_um),
            "seed {seed}: final RMS {} um outside 0.9-4.0 um",
            f.rms_um
        );
        within += f.within_pct / 100.0 * f64::from(f.measured);
        measured += f.measured;
    }
    let _ = std::fs::remove_dir_all(&dir);
    let pct = 100.0 * within / f64::from(measured);
    println!("pooled: {pct:.2} % of {measured} within 5 um");
    assert_eq!(measured, 617, "targeted robots measured over seeds 1-10");
    assert!(
        (pct - 99.51).abs() <= 1.0,
        "pooled {pct:.2} % within 5 um, BENCHMARKS.md quotes 99.51 %"
    );
}

/// Seeds 1-5 in the default (adversarial) world, as BENCHMARKS.md's "Two worlds": pooled within
/// one point of 61.44 % (188 of 306), each seed's final RMS within 3.5-7 um (quoted 4.41-5.89).
#[test]
fn module_twin_reconfiguration_in_the_adversarial_world_matches_benchmarks() {
    let dir = std::env::temp_dir().join(format!("tessera-headline-adv-{}", std::process::id()));
    let (mut within, mut measured) = (0.0, 0u32);
    for seed in 1..=5 {
        let f = reconfigure("adversarial", seed, &dir.join(seed.to_string()));
        assert!(
            (3.5..=7.0).contains(&f.rms_um),
            "seed {seed}: final RMS {} um outside 3.5-7.0 um",
            f.rms_um
        );
        within += f.within_pct / 100.0 * f64::from(f.measured);
        measured += f.measured;
    }
    let _ = std::fs::remove_dir_all(&dir);
    let pct = 100.0 * within / f64::from(measured);
    println!("pooled (adversarial): {pct:.2} % of {measured} within 5 um");
    assert_eq!(measured, 306, "targeted robots over seeds 1-5");
    assert!(
        (pct - 61.44).abs() <= 1.0,
        "pooled {pct:.2} % within 5 um, BENCHMARKS.md quotes 61.44 % for the adversarial world"
    );
}
