//! The move history end to end: `tessera reconfigure --db` logs its record, one move batch
//! per iteration and the health counters; `--refine` and `tessera calibrate --from-history`
//! write a calibration version with provenance `history`; bad input fails with a message.
//! The slow test measures that a later field is better than an earlier one with no campaign.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;
use std::process::{Command, Output};

mod support;
use support::TempDir;

/// A fresh directory under the system temp dir, removed on drop.
fn tessera(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tessera"))
        .args(args)
        .env_remove("TESSERA_DB")
        .output()
        .unwrap()
}

fn ok(args: &[&str]) -> String {
    let o = tessera(args);
    assert!(
        o.status.success(),
        "tessera {args:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8(o.stdout).unwrap()
}

fn fails(args: &[&str]) -> String {
    let o = tessera(args);
    assert!(!o.status.success(), "tessera {args:?} succeeded");
    String::from_utf8(o.stderr).unwrap()
}

fn init(dir: &TempDir) -> String {
    let db = dir.0.join("r.sqlite").display().to_string();
    ok(&["db", "init", "--layout", "module", "--db", &db]);
    db
}

/// One reconfiguration on `bus` with `--db` (and `extra`), its output directory `out`.
fn reconfigure(db: &str, bus: &str, target_seed: &str, out: &Path, extra: &[&str]) -> String {
    let out = out.display().to_string();
    let mut args = vec![
        "reconfigure",
        "--bus",
        bus,
        "--db",
        db,
        "--seed",
        "1",
        "--target-seed",
        target_seed,
        "--out",
        &out,
    ];
    args.extend_from_slice(extra);
    ok(&args)
}

/// The blind move's true RMS, um, from a report.
fn blind_true_rms_um(report: &str) -> f64 {
    let line = report
        .lines()
        .find(|l| l.starts_with("blind"))
        .unwrap_or_else(|| panic!("no blind line in\n{report}"));
    // iter moved held wrap | est rms est p90 est<= | true rms ...
    let cols: Vec<&str> = line.split_whitespace().collect();
    cols[9].parse().unwrap()
}

#[test]
fn reconfigure_db_logs_every_iteration_and_refine_writes_a_history_version() {
    let dir = TempDir::new("db-history", "log");
    let db = init(&dir);
    let text = reconfigure(&db, "sim", "1", &dir.0.join("o1"), &["--refine"]);
    assert!(
        text.contains("reconfiguration 1 of field `random-1` logged: 3 move batches"),
        "{text}"
    );
    assert!(text.contains("(provenance history)"), "{text}");
    // The history: one batch per iteration (blind move and two corrections), every robot
    // with a target in each, commanded joints and approach always, a measurement for those
    // seen.
    let csv = ok(&[
        "db", "--db", &db, "history", "export", "--field", "random-1",
    ]);
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let rows: Vec<Vec<String>> = lines
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    let targeted = 57; // the random targets of seed 1 on the module (the report's count)
    assert!(
        text.contains(&format!("{targeted} with a target")),
        "{text}"
    );
    assert_eq!(rows.len(), 3 * targeted, "{csv}");
    for (k, it) in ["0", "1", "2"].iter().enumerate() {
        let n = rows.iter().filter(|r| r[col("iteration")] == *it).count();
        assert_eq!(n, targeted, "iteration {k}");
    }
    let measured = rows
        .iter()
        .filter(|r| !r[col("measured_x_mm")].is_empty())
        .count();
    assert!(
        measured >= 3 * (targeted - 3) && measured <= 3 * targeted,
        "{measured}"
    );
    for r in &rows {
        assert!(r[col("alpha_deg")].parse::<f64>().unwrap().is_finite());
        assert!(
            ["1", "-1"].contains(&r[col("alpha_approach")].as_str()),
            "{r:?}"
        );
        assert_eq!(r[col("source")], "reconfiguration");
    }
    // The residuals of the last iteration are those of the loop's estimate: a few um.
    let res: Vec<f64> = rows
        .iter()
        .filter(|r| r[col("iteration")] == "2" && !r[col("residual_x_um")].is_empty())
        .map(|r| {
            let x: f64 = r[col("residual_x_um")].parse().unwrap();
            let y: f64 = r[col("residual_y_um")].parse().unwrap();
            x.hypot(y)
        })
        .collect();
    let rms = (res.iter().map(|e| e * e).sum::<f64>() / res.len() as f64).sqrt();
    assert!(rms > 0.2 && rms < 8.0, "{rms}");
    // The record.
    let recs = ok(&["db", "--db", &db, "history", "reconfigurations"]);
    assert!(recs.contains("random-1"), "{recs}");
    // The health counters: a targeted robot moved (the blind move, and the corrections its
    // commanded joints show).
    let first = &rows[0][col("robot")];
    let moves = rows
        .iter()
        .filter(|r| r[col("robot")] == *first)
        .map(|r| (r[col("alpha_deg")].clone(), r[col("beta_deg")].clone()))
        .collect::<Vec<_>>();
    let changes = 1 + moves.windows(2).filter(|w| w[0] != w[1]).count();
    let robot = ok(&["db", "--db", &db, "robots", "show", first]);
    assert!(
        robot.contains("health since") && robot.contains(&format!(": {changes} moves")),
        "{changes} moves expected:\n{robot}"
    );
    let versions = ok(&["db", "--db", &db, "calibration", "list"]);
    assert!(versions.contains("history:"), "{versions}");
    // A second refit with nothing new logged: every robot has too few moves, no version.
    let again = ok(&[
        "calibrate",
        "--from-history",
        "--db",
        &db,
        "--layout",
        "module",
    ]);
    assert!(again.contains("0 robots refitted"), "{again}");
    assert!(again.contains("no version written"), "{again}");
}

#[test]
fn refinement_needs_a_history_and_a_database() {
    let dir = TempDir::new("db-history", "bad");
    let db = init(&dir);
    let err = fails(&[
        "calibrate",
        "--from-history",
        "--db",
        &db,
        "--layout",
        "module",
    ]);
    assert!(
        err.contains("move history") && err.contains("empty"),
        "{err}"
    );
    assert!(err.contains("tessera reconfigure --db"), "{err}");
    let err = fails(&["reconfigure", "--refine", "--bus", "sim"]);
    assert!(err.contains("--db"), "{err}");
    let missing = dir.0.join("none.sqlite").display().to_string();
    let err = fails(&["calibrate", "--from-history", "--db", &missing]);
    assert!(err.contains("none.sqlite"), "{err}");
    assert!(!dir.0.join("none.sqlite").exists());
}

/// Online refinement on the adversarial module twin: six fields with `--refine`, no
/// campaign. The blind move's true RMS falls field after field from the nominal
/// calibration's ~43 um to the README's "5.8-6.9 um by the sixth" (seed 1; measured 43.4,
/// 33.1, 19.1, 12.8, 7.4, 6.9 um, BENCHMARKS.md "Calibration"); a sixth field below ~4 um, under
/// the campaign's own figure, would be suspicious.
#[test]
#[ignore = "slow: six twin reconfigurations with refinement, ~40 s"]
fn a_later_field_is_better_than_an_earlier_one_with_no_campaign() {
    let dir = TempDir::new("db-history", "twin");
    let db = init(&dir);
    let mut blind = Vec::new();
    for k in 1..=6 {
        let out = dir.0.join(format!("o{k}"));
        reconfigure(&db, "twin", &k.to_string(), &out, &["--refine"]);
        let report = std::fs::read_to_string(out.join("report.txt")).unwrap();
        blind.push(blind_true_rms_um(&report));
    }
    eprintln!("blind true RMS per field: {blind:?} um");
    assert!(blind[0] > 35.0 && blind[0] < 55.0, "{blind:?}");
    assert!(blind[3] < 0.5 * blind[0] && blind[3] > 7.0, "{blind:?}");
    assert!((4.0..9.0).contains(&blind[5]), "sixth field: {blind:?}");
    for k in 1..4 {
        assert!(blind[k] < blind[k - 1], "{blind:?}");
    }
}
