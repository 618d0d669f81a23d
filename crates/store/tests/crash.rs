//! A real file shared by processes: a reader while another process writes never sees half a
//! transaction, and a writer killed in the middle of its writes leaves a database that opens,
//! passes SQLite's integrity check and holds every transaction it committed.
//!
//! The writer is this test binary run again with `TESSERA_STORE_CRASH_DB` set (the
//! `writer_process` test does nothing otherwise).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::io::{BufRead, BufReader, Write};
use std::process::{Command, Stdio};

use tessera_geometry::{InstrumentConfig, JointAngles, Layout, Point2};
use tessera_store::{MoveBatch, MoveRecord, MoveSource, Store, Timestamp};

const ENV: &str = "TESSERA_STORE_CRASH_DB";

fn batch_of(layout: &Layout, i: u32) -> (MoveBatch, Vec<MoveRecord>) {
    let b = MoveBatch {
        at: Timestamp(i64::from(i)),
        source: MoveSource::Manual,
        field: format!("f{i}"),
        iteration: i,
        reconfiguration: None,
    };
    let moves = layout
        .robots
        .iter()
        .map(|r| MoveRecord {
            robot: r.index,
            target_mm: Point2::new(f64::from(i), r.index as f64),
            commanded: JointAngles::new(1.0, 2.0),
            measured_mm: None,
            residual_um: Some([0.5, 0.5]),
            approach_positive: [Some(true), None],
            compensation_deg: None,
        })
        .collect();
    (b, moves)
}

/// The child: writes batches forever, printing each committed one, until killed.
#[test]
fn writer_process() {
    let Some(path) = std::env::var_os(ENV) else {
        return;
    };
    let layout = Layout::module(InstrumentConfig::tessera()).unwrap();
    let mut db = Store::open(path).unwrap();
    let mut out = std::io::stdout();
    for i in 0.. {
        let (b, m) = batch_of(&layout, i);
        db.append_moves(&b, &m).unwrap();
        writeln!(out, "committed {i}").unwrap();
        out.flush().unwrap();
    }
}

#[test]
fn a_killed_writer_leaves_every_committed_batch_and_a_reader_never_sees_half_of_one() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("robots.sqlite");
    let layout = Layout::module(InstrumentConfig::tessera()).unwrap();
    let n = layout.robots.len() as u64;
    Store::create(&path)
        .unwrap()
        .init_layout(&layout, Timestamp(0))
        .unwrap();
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "writer_process",
            "--exact",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(ENV, &path)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let reader = Store::open(&path).unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let mut committed = None;
    let mut last_seen = 0;
    while committed.is_none_or(|c| c < 40) {
        let line = lines.next().expect("the writer stopped").unwrap();
        if let Some(i) = line.strip_prefix("committed ") {
            committed = Some(i.parse::<u64>().unwrap());
            // The reader, while the writer goes on: whole batches only, never going back.
            let seen = reader.move_count().unwrap();
            assert_eq!(seen % n, 0, "a reader saw half a batch: {seen} moves");
            assert!(seen >= last_seen && seen / n > committed.unwrap(), "{seen}");
            last_seen = seen;
        }
    }
    // Killed while it writes: it commits back to back, so the kill lands inside a
    // transaction or between two.
    child.kill().unwrap();
    child.wait().unwrap();
    drop(reader);
    let db = Store::open(&path).unwrap();
    db.check().unwrap();
    let count = db.move_count().unwrap();
    assert_eq!(count % n, 0, "a partial batch survived: {count} moves");
    let batches = count / n;
    assert!(
        batches > committed.unwrap(),
        "lost committed batches: {batches} stored"
    );
    for b in [1, batches] {
        assert_eq!(
            db.batch_moves(b as i64).unwrap().len() as u64,
            n,
            "batch {b}"
        );
    }
}

#[test]
fn two_writers_at_once_queue_instead_of_failing() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("robots.sqlite");
    let layout = Layout::module(InstrumentConfig::tessera()).unwrap();
    Store::create(&path)
        .unwrap()
        .init_layout(&layout, Timestamp(0))
        .unwrap();
    let start = std::sync::Barrier::new(2);
    std::thread::scope(|s| {
        for w in 0..2_u32 {
            let (path, layout, start) = (&path, &layout, &start);
            s.spawn(move || {
                let mut db = Store::open(path).unwrap();
                start.wait();
                let unit = tessera_store::Uid([w as u8; 12]);
                for i in 0..20 {
                    let (b, m) = batch_of(layout, w * 100 + i);
                    db.append_moves(&b, &m).unwrap();
                    // Reads, then writes, between the other writer's batches.
                    db.record_discovery(&[(w as usize, unit)]).unwrap();
                }
            });
        }
    });
    let db = Store::open(&path).unwrap();
    assert_eq!(db.move_count().unwrap(), 40 * layout.robots.len() as u64);
    db.check().unwrap();
}
