//! How long the robot database takes for a whole WST plane (32,004 robots) on this machine:
//! creating it, one iteration's move batch, a full calibration version, reading the current
//! calibrations back, and exporting them as CSV.
//!
//! `cargo run --release -p tessera-store --example wst_write_rate`

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Instant;

use tessera_geometry::{JointAngles, Layout, Point2};
use tessera_store::{Calibration, MoveBatch, MoveRecord, MoveSource, NewVersion, Store, Timestamp};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("robots.sqlite");
    let layout = Layout::wst()?;
    let n = layout.robots.len();
    let t = Instant::now();
    let mut db = Store::create(&path)?;
    db.init_layout(&layout, Timestamp::now())?;
    println!(
        "init {n} robots (nominal version):     {:>8.3} s",
        t.elapsed().as_secs_f64()
    );

    let moves: Vec<MoveRecord> = layout
        .robots
        .iter()
        .map(|r| MoveRecord {
            robot: r.index,
            target_mm: r.calibration.centre_mm,
            commanded: JointAngles::new(30.0, 150.0),
            measured_mm: Some(Point2::new(r.calibration.centre_mm.x_mm + 1e-3, 0.0)),
            residual_um: Some([1.0, -1.0]),
            approach_positive: [Some(false), Some(true)],
            compensation_deg: Some([0.9, 0.9]),
        })
        .collect();
    let mut worst = 0.0_f64;
    for it in 0..5 {
        let b = MoveBatch {
            at: Timestamp::now(),
            source: MoveSource::Reconfiguration,
            field: "bench".into(),
            iteration: it,
            reconfiguration: None,
        };
        let t = Instant::now();
        db.append_moves(&b, &moves)?;
        worst = worst.max(t.elapsed().as_secs_f64());
    }
    println!("one move batch of {n} (worst of 5):    {worst:>8.3} s");

    let rows: Vec<(usize, Calibration)> = layout
        .robots
        .iter()
        .map(|r| (r.index, Calibration::from_geometry(&r.calibration, 0.3)))
        .collect();
    let v = NewVersion {
        created: Timestamp::now(),
        provenance: "bench".into(),
        tag: None,
        note: String::new(),
    };
    let t = Instant::now();
    let id = db.add_calibration_version(&v, &rows, true)?;
    println!(
        "calibration version of {n}:           {:>8.3} s",
        t.elapsed().as_secs_f64()
    );
    let t = Instant::now();
    let cur = db.current_calibrations(&layout)?;
    assert_eq!(cur.len(), n);
    println!(
        "read current calibrations:             {:>8.3} s",
        t.elapsed().as_secs_f64()
    );
    let t = Instant::now();
    let mut csv = Vec::new();
    db.export_calibrations_csv(id, &mut csv)?;
    println!(
        "export CSV ({} kB):                    {:>8.3} s",
        csv.len() / 1024,
        t.elapsed().as_secs_f64()
    );
    drop(db);
    let size = std::fs::metadata(&path)?.len();
    println!("file size: {:.1} MB", size as f64 / 1e6);
    Ok(())
}
