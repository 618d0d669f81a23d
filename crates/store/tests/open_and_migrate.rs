//! The database file: migrations from empty and from every earlier schema, idempotent open,
//! and every kind of bad file refused with a typed error and left byte for byte as it was.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};

use rusqlite::Connection;
use tessera_geometry::{InstrumentConfig, Layout};
use tessera_store::migrate::{self, MIGRATIONS};
use tessera_store::{
    APPLICATION_ID, HealthDelta, RobotState, SCHEMA_VERSION, Store, StoreError, Timestamp,
};

fn module() -> Layout {
    Layout::module(InstrumentConfig::tessera()).unwrap()
}

fn db_path(dir: &tempfile::TempDir) -> PathBuf {
    dir.path().join("robots.sqlite")
}

/// Names of the tables, indexes and their SQL, to compare two schemas.
fn schema(path: &Path) -> Vec<(String, String)> {
    let c = Connection::open(path).unwrap();
    let mut s = c
        .prepare("SELECT name, sql FROM sqlite_master WHERE sql IS NOT NULL ORDER BY name")
        .unwrap();
    s.query_map([], |r| Ok((r.get(0)?, r.get(1)?)))
        .unwrap()
        .collect::<rusqlite::Result<_>>()
        .unwrap()
}

#[test]
fn create_from_empty_reaches_the_newest_schema() {
    let dir = tempfile::tempdir().unwrap();
    let p = db_path(&dir);
    let db = Store::create(&p).unwrap();
    assert_eq!(db.schema_version().unwrap(), SCHEMA_VERSION);
    db.check().unwrap();
    drop(db);
    let c = Connection::open(&p).unwrap();
    assert_eq!(migrate::application_id(&c).unwrap(), APPLICATION_ID);
    let tables: Vec<String> = schema(&p).into_iter().map(|(n, _)| n).collect();
    for t in [
        "meta",
        "robots",
        "state_changes",
        "calibration_versions",
        "calibrations",
        "reconfigurations",
        "reconfiguration_iterations",
        "move_batches",
        "moves",
        "health",
        "node_firmware",
        "replacements",
        "health_archive",
    ] {
        assert!(
            tables.iter().any(|n| n == t),
            "table {t} missing: {tables:?}"
        );
    }
}

#[test]
fn every_earlier_schema_migrates_with_its_data_kept() {
    let fresh = tempfile::tempdir().unwrap();
    Store::create(db_path(&fresh)).unwrap();
    let newest = schema(&db_path(&fresh));
    let layout = module();
    for from in 1..SCHEMA_VERSION {
        let dir = tempfile::tempdir().unwrap();
        let p = db_path(&dir);
        {
            let mut old = Store::create_at_version(&p, from).unwrap();
            assert_eq!(old.schema_version().unwrap(), from);
            // Version 1 already has robots, states and calibrations.
            old.init_layout(&layout, Timestamp(1_000)).unwrap();
            old.set_state(7, RobotState::Offline, "no answer", Timestamp(2_000))
                .unwrap();
        }
        let mut db = Store::open(&p).unwrap();
        assert_eq!(db.schema_version().unwrap(), SCHEMA_VERSION, "from {from}");
        assert_eq!(schema(&p), newest, "schema after migrating from {from}");
        let r = db.robot("7".parse().unwrap()).unwrap();
        assert_eq!(
            (r.state, r.state_reason.as_str()),
            (RobotState::Offline, "no answer")
        );
        assert_eq!(db.versions().unwrap().len(), 1);
        // The tables the migration added work.
        db.add_health(
            Timestamp(3_000),
            &[(
                7,
                HealthDelta {
                    timeouts: 1,
                    ..Default::default()
                },
            )],
        )
        .unwrap();
        assert_eq!(db.health(7).unwrap().unwrap().totals.timeouts, 1);
        db.check().unwrap();
    }
}

#[test]
fn opening_again_changes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let p = db_path(&dir);
    Store::create(&p)
        .unwrap()
        .init_layout(&module(), Timestamp(5))
        .unwrap();
    let before = schema(&p);
    for _ in 0..3 {
        let db = Store::open(&p).unwrap();
        assert_eq!(db.schema_version().unwrap(), SCHEMA_VERSION);
        assert_eq!(db.robots().unwrap().len(), 63);
    }
    assert_eq!(schema(&p), before);
    let mut c = Connection::open(&p).unwrap();
    assert!(
        migrate::migrate_to(&mut c, SCHEMA_VERSION)
            .unwrap()
            .is_empty()
    );
    // open_or_create on an existing file opens it, it does not make a new one.
    let db = Store::open_or_create(&p).unwrap();
    assert_eq!(db.robots().unwrap().len(), 63);
}

#[test]
fn open_or_create_makes_the_directory() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("a/b/robots.sqlite");
    let db = Store::open_or_create(&p).unwrap();
    assert_eq!(db.schema_version().unwrap(), SCHEMA_VERSION);
    assert!(p.is_file());
}

#[test]
fn create_refuses_an_existing_file_and_open_a_missing_one() {
    let dir = tempfile::tempdir().unwrap();
    let p = db_path(&dir);
    std::fs::write(&p, b"keep me").unwrap();
    assert!(matches!(
        Store::create(&p),
        Err(StoreError::AlreadyExists { .. })
    ));
    assert_eq!(std::fs::read(&p).unwrap(), b"keep me");
    let missing = dir.path().join("nope.sqlite");
    let e = Store::open(&missing).unwrap_err();
    assert!(matches!(e, StoreError::NotFound { .. }), "{e}");
    assert!(e.to_string().contains("tessera db init"), "{e}");
    assert!(!missing.exists(), "open must not create");
    assert!(matches!(
        Store::open(dir.path()),
        Err(StoreError::NotAFile { .. })
    ));
}

/// Opens `p` with `open` and `open_read_only`; both must fail and the bytes stay.
fn refused(p: &Path) -> (StoreError, StoreError) {
    let bytes = std::fs::read(p).unwrap();
    let a = Store::open(p).unwrap_err();
    let b = Store::open_read_only(p).unwrap_err();
    assert_eq!(
        std::fs::read(p).unwrap(),
        bytes,
        "{} was modified",
        p.display()
    );
    (a, b)
}

#[test]
fn text_and_empty_files_are_not_sqlite() {
    let dir = tempfile::tempdir().unwrap();
    let p = db_path(&dir);
    std::fs::write(&p, "robot,address\n0,s0.m0.b0.p0\n").unwrap();
    let (a, b) = refused(&p);
    assert!(matches!(a, StoreError::NotSqlite { .. }), "{a}");
    assert!(matches!(b, StoreError::NotSqlite { .. }), "{b}");
    assert!(
        a.to_string().contains("robot,address"),
        "shows what it found: {a}"
    );
    std::fs::write(&p, "").unwrap();
    let (a, _) = refused(&p);
    assert!(a.to_string().contains("empty"), "{a}");
}

#[test]
fn another_programs_sqlite_file_is_foreign() {
    let dir = tempfile::tempdir().unwrap();
    let p = db_path(&dir);
    let c = Connection::open(&p).unwrap();
    c.execute_batch("CREATE TABLE photos (id INTEGER PRIMARY KEY, name TEXT);")
        .unwrap();
    drop(c);
    let (a, _) = refused(&p);
    match a {
        StoreError::Foreign { tables, .. } => assert_eq!(tables, "photos"),
        other => panic!("not Foreign: {other}"),
    }
}

#[test]
fn a_newer_schema_is_refused_unchanged() {
    let dir = tempfile::tempdir().unwrap();
    let p = db_path(&dir);
    drop(Store::create(&p).unwrap());
    let c = Connection::open(&p).unwrap();
    c.pragma_update(None, "user_version", SCHEMA_VERSION + 1)
        .unwrap();
    drop(c);
    let (a, b) = refused(&p);
    for e in [a, b] {
        match e {
            StoreError::TooNew { found, known, .. } => {
                assert_eq!((found, known), (SCHEMA_VERSION + 1, SCHEMA_VERSION));
            }
            other => panic!("not TooNew: {other}"),
        }
    }
}

#[test]
fn an_older_schema_is_not_migrated_read_only() {
    let dir = tempfile::tempdir().unwrap();
    let p = db_path(&dir);
    drop(Store::create_at_version(&p, 1).unwrap());
    let e = Store::open_read_only(&p).unwrap_err();
    assert!(e.to_string().contains("read-write"), "{e}");
    assert_eq!(
        Store::open(&p).unwrap().schema_version().unwrap(),
        SCHEMA_VERSION
    );
    assert_eq!(
        Store::open_read_only(&p).unwrap().schema_version().unwrap(),
        SCHEMA_VERSION
    );
}

#[test]
fn a_damaged_file_is_corrupt_and_left_alone() {
    let dir = tempfile::tempdir().unwrap();
    let p = db_path(&dir);
    {
        let mut db = Store::create(&p).unwrap();
        db.init_layout(&module(), Timestamp(1)).unwrap();
    }
    // Make sure everything is in the main file (no WAL left) before damaging it.
    let c = Connection::open(&p).unwrap();
    c.pragma_update(None, "journal_mode", "delete").unwrap();
    drop(c);
    let mut bytes = std::fs::read(&p).unwrap();
    let page = usize::from(u16::from_be_bytes([bytes[16], bytes[17]]));
    assert!(bytes.len() > 3 * page, "{} bytes", bytes.len());
    // Overwrite page 2 onwards (the schema's table roots) with garbage, keep the header.
    for (i, b) in bytes[page..].iter_mut().enumerate() {
        *b = (i * 7 + 13) as u8;
    }
    std::fs::write(&p, &bytes).unwrap();
    let outcome = Store::open(&p).and_then(|db| db.check().map(|()| db));
    let e = outcome.expect_err("a damaged file must not open cleanly");
    assert!(matches!(e, StoreError::Corrupt { .. }), "{e}");
    assert!(e.to_string().contains("backup"), "{e}");
    assert_eq!(
        std::fs::read(&p).unwrap(),
        bytes,
        "the damaged file was modified"
    );
}

#[test]
fn a_truncated_file_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let p = db_path(&dir);
    std::fs::write(&p, b"SQLite format 3\0").unwrap();
    let (a, _) = refused(&p);
    assert!(
        matches!(a, StoreError::Corrupt { .. } | StoreError::Foreign { .. }),
        "{a}"
    );
}

#[test]
fn migrations_are_listed_in_order() {
    assert_eq!(MIGRATIONS.len() as u32, SCHEMA_VERSION);
    for m in &MIGRATIONS {
        assert!(
            m.sql.contains("CREATE TABLE") || m.sql.contains("ALTER TABLE"),
            "{}",
            m.name
        );
    }
}

#[test]
fn connections_opening_an_old_file_at_once_migrate_it_once() {
    let fresh = tempfile::tempdir().unwrap();
    drop(Store::create(db_path(&fresh)).unwrap());
    let newest = schema(&db_path(&fresh));
    let dir = tempfile::tempdir().unwrap();
    let p = db_path(&dir);
    Store::create_at_version(&p, 1)
        .unwrap()
        .init_layout(&module(), Timestamp(1))
        .unwrap();
    let start = std::sync::Barrier::new(4);
    std::thread::scope(|s| {
        for _ in 0..4 {
            s.spawn(|| {
                start.wait();
                let db = Store::open(&p).unwrap();
                assert_eq!(db.schema_version().unwrap(), SCHEMA_VERSION);
            });
        }
    });
    assert_eq!(schema(&p), newest);
    Store::open(&p).unwrap().check().unwrap();
}
