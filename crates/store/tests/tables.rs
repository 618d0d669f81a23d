//! Every table through the public API: robots and their states, versioned calibrations with
//! tags and provenance, replacements, move history, health counters, reconfiguration
//! records, firmware. Bad input is a typed error and writes nothing.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use tessera_geometry::{InstrumentConfig, JointAngles, Layout, Point2};
use tessera_protocol::{FirmwareVersion, Program};
use tessera_store::{
    AccuracyStats, Calibration, FitQuality, HealthDelta, IterationRecord, MoveBatch, MoveRecord,
    MoveSource, NewVersion, NodeFirmware, ReconfigurationRecord, RobotKey, RobotState, Store,
    StoreError, TimeSplit, Timestamp, Uid, VersionId,
};

fn module() -> Layout {
    Layout::module(InstrumentConfig::tessera()).unwrap()
}

fn fresh() -> (tempfile::TempDir, Store, Layout) {
    let dir = tempfile::tempdir().unwrap();
    let mut db = Store::create(dir.path().join("robots.sqlite")).unwrap();
    let layout = module();
    db.init_layout(&layout, Timestamp(1_000)).unwrap();
    (dir, db, layout)
}

fn uid(last: u8) -> Uid {
    Uid([0x10, 0x20, 0x30, 0x40, 0, 0, 0, 0, 0, 0, 0, last])
}

fn version(provenance: &str, tag: Option<&str>, at: i64) -> NewVersion {
    NewVersion {
        created: Timestamp(at),
        provenance: provenance.into(),
        tag: tag.map(Into::into),
        note: String::new(),
    }
}

/// A fitted calibration of `layout`'s robot `i`: shifted centre, play, scale, sigmas.
fn fitted(layout: &Layout, i: usize, shift_um: f64) -> Calibration {
    let mut c = Calibration::from_geometry(&layout.robots[i].calibration, 0.4);
    c.value.centre_x_mm += shift_um * 1e-3;
    c.value.beta_gear_scale = 1.003;
    c.sigma.centre_x_mm = Some(2e-3);
    c.sigma.beta_gear_scale = Some(5e-4);
    c.fit = Some(FitQuality {
        rms_um: 3.5,
        points: 40,
    });
    c
}

#[test]
fn init_stores_the_layouts_robots_and_nominal_calibration() {
    let (_d, mut db, layout) = fresh();
    let robots = db.robots().unwrap();
    assert_eq!(robots.len(), 63);
    for (r, l) in robots.iter().zip(&layout.robots) {
        assert_eq!((r.index, r.node, r.site), (l.index, l.node, l.site));
        assert_eq!(r.state, RobotState::Enabled);
        assert_eq!(r.current_version, Some(VersionId(1)));
        assert!(r.needs_campaign, "a nominal calibration is not a campaign");
        assert_eq!(r.uid, None);
    }
    let cals = db.current_calibrations(&layout).unwrap();
    for (c, l) in cals.iter().zip(&layout.robots) {
        assert_eq!(c.map(|c| c.geometry()), Some(l.calibration));
    }
    let v = db.versions().unwrap();
    assert_eq!(v.len(), 1);
    assert_eq!(v[0].tag.as_deref(), Some("nominal"));
    assert_eq!(v[0].robots, 63);
    assert!(v[0].provenance.contains("module"), "{}", v[0].provenance);
    let e = db.init_layout(&layout, Timestamp(2)).unwrap_err();
    assert!(
        matches!(e, StoreError::AlreadyInitialised { robots: 63, .. }),
        "{e}"
    );
    db.check_layout(&layout).unwrap();
    let other = Layout::segment(InstrumentConfig::tessera()).unwrap();
    assert!(matches!(
        db.check_layout(&other),
        Err(StoreError::LayoutMismatch(_))
    ));
    assert!(db.current_calibrations(&other).is_err());
}

#[test]
fn an_empty_database_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let db = Store::create(dir.path().join("x.sqlite")).unwrap();
    assert_eq!(db.layout_info().unwrap(), None);
    assert!(matches!(
        db.check_layout(&module()),
        Err(StoreError::NotInitialised)
    ));
}

#[test]
fn robots_are_found_by_index_address_and_uid() {
    let (_d, mut db, layout) = fresh();
    let addr = layout.robots[20].node.unwrap().to_string();
    assert_eq!(db.robot(addr.parse().unwrap()).unwrap().index, 20);
    assert_eq!(db.robot(RobotKey::Index(62)).unwrap().index, 62);
    assert!(matches!(
        db.robot(RobotKey::Index(63)),
        Err(StoreError::UnknownRobot(_))
    ));
    let out = db
        .record_discovery(&[(20, uid(20)), (21, uid(21))])
        .unwrap();
    assert_eq!(out.learned, vec![20, 21]);
    assert_eq!(db.robot(RobotKey::Uid(uid(21))).unwrap().index, 21);
    // Seen again: confirmed. A different unit at 20: reported, not written.
    let out = db
        .record_discovery(&[(21, uid(21)), (20, uid(99))])
        .unwrap();
    assert_eq!(out.confirmed, 1);
    assert_eq!(out.conflicts, vec![(20, uid(20), uid(99))]);
    assert_eq!(db.robot(RobotKey::Index(20)).unwrap().uid, Some(uid(20)));
    // One UID at two addresses is refused, and the whole batch with it.
    let e = db
        .record_discovery(&[(30, uid(30)), (31, uid(21))])
        .unwrap_err();
    assert!(matches!(e, StoreError::UidInUse { robot: 21, .. }), "{e}");
    assert_eq!(db.robot(RobotKey::Index(30)).unwrap().uid, None);
}

#[test]
fn states_keep_their_reason_time_and_history() {
    let (_d, mut db, _l) = fresh();
    db.set_state(
        5,
        RobotState::Disabled,
        "alpha motor open circuit",
        Timestamp(2_000),
    )
    .unwrap();
    db.set_state(
        5,
        RobotState::BrokenFibre,
        "fibre snapped at the ferrule",
        Timestamp(3_000),
    )
    .unwrap();
    let r = db.robot(RobotKey::Index(5)).unwrap();
    assert_eq!(r.state, RobotState::BrokenFibre);
    assert_eq!(r.state_reason, "fibre snapped at the ferrule");
    assert_eq!(r.state_since, Timestamp(3_000));
    let h = db.state_history(5, 10).unwrap();
    let states: Vec<_> = h.iter().map(|c| (c.state, c.at.0)).collect();
    assert_eq!(
        states,
        vec![
            (RobotState::BrokenFibre, 3_000),
            (RobotState::Disabled, 2_000),
            (RobotState::Enabled, 1_000)
        ]
    );
    assert_eq!(db.state_history(5, 1).unwrap().len(), 1);
    assert!(matches!(
        db.set_state(500, RobotState::Offline, "x", Timestamp(1)),
        Err(StoreError::UnknownRobot(_))
    ));
    // Every state round-trips through the schema's CHECK list.
    for (i, s) in RobotState::ALL.into_iter().enumerate() {
        db.set_state(i, s, "check", Timestamp(4_000)).unwrap();
        assert_eq!(db.robot(RobotKey::Index(i)).unwrap().state, s);
    }
}

#[test]
fn calibration_versions_with_tags_and_provenance() {
    let (_d, mut db, layout) = fresh();
    let rows: Vec<_> = (0..10).map(|i| (i, fitted(&layout, i, 12.0))).collect();
    let v2 = db
        .add_calibration_version(
            &version("campaign 2026-05-01", Some("may"), 2_000),
            &rows,
            true,
        )
        .unwrap();
    assert_eq!(v2, VersionId(2));
    let cur = db.current_calibrations(&layout).unwrap();
    assert_eq!(cur[3], Some(rows[3].1));
    assert_eq!(
        cur[11].map(|c| c.geometry()),
        Some(layout.robots[11].calibration)
    );
    let r3 = db.robot(RobotKey::Index(3)).unwrap();
    assert_eq!((r3.current_version, r3.needs_campaign), (Some(v2), false));
    assert!(db.robot(RobotKey::Index(11)).unwrap().needs_campaign);
    // Not made current: stored, but the current pointer stays.
    let v3 = db
        .add_calibration_version(
            &version("trial fit", None, 3_000),
            &[(3, fitted(&layout, 3, 40.0))],
            false,
        )
        .unwrap();
    assert_eq!(db.current_calibration(3).unwrap().unwrap().version, v2);
    assert_eq!(db.calibrations_in(v3).unwrap().len(), 1);
    // State at a version: its rows over the earlier ones.
    let at3 = db.calibrations_at(v3).unwrap();
    assert_eq!(at3.len(), 63);
    assert_eq!(at3[3].version, v3);
    assert_eq!(at3[4].version, v2);
    assert_eq!(at3[40].version, VersionId(1));
    assert_eq!(db.calibration_history(3).unwrap().len(), 3);
    // Names.
    assert_eq!(db.resolve_version("may").unwrap(), v2);
    assert_eq!(db.resolve_version("v3").unwrap(), v3);
    assert_eq!(db.resolve_version("1").unwrap(), VersionId(1));
    assert!(matches!(
        db.resolve_version("june"),
        Err(StoreError::UnknownVersion(_))
    ));
    db.set_tag(v3, Some("trial")).unwrap();
    assert_eq!(db.resolve_version("trial").unwrap(), v3);
    let e = db.set_tag(v3, Some("may")).unwrap_err();
    assert!(e.to_string().contains("already"), "{e}");
    for bad in ["7", "v7", "", " may "] {
        assert!(db.set_tag(v3, Some(bad)).is_err(), "{bad:?}");
    }
    db.set_tag(v3, None).unwrap();
    assert!(db.resolve_version("trial").is_err());
    assert!(matches!(
        db.set_tag(VersionId(99), Some("x")),
        Err(StoreError::UnknownVersion(_))
    ));
    let infos = db.versions().unwrap();
    assert_eq!(infos[1].provenance, "campaign 2026-05-01");
    assert_eq!(infos[1].created, Timestamp(2_000));
    assert_eq!(infos[1].robots, 10);
    // A table without fits (nominal, or imported without them) does not count as measured.
    let unfitted = Calibration::from_geometry(&layout.robots[11].calibration, 0.2);
    db.add_calibration_version(
        &version("nominal again", None, 2_500),
        &[(11, unfitted)],
        true,
    )
    .unwrap();
    let r11 = db.robot(RobotKey::Index(11)).unwrap();
    assert_eq!(
        (r11.current_version, r11.needs_campaign),
        (Some(VersionId(4)), true)
    );
}

#[test]
fn a_bad_calibration_version_writes_nothing() {
    let (_d, mut db, layout) = fresh();
    let mut bad = fitted(&layout, 2, 0.0);
    bad.value.alpha_backlash_deg = f64::NAN;
    let rows = vec![(1, fitted(&layout, 1, 5.0)), (2, bad)];
    let e = db
        .add_calibration_version(&version("x", None, 2), &rows, true)
        .unwrap_err();
    assert!(e.to_string().contains("alpha_backlash_deg"), "{e}");
    let rows = vec![(1, fitted(&layout, 1, 5.0)), (99, fitted(&layout, 1, 5.0))];
    assert!(matches!(
        db.add_calibration_version(&version("x", None, 2), &rows, true),
        Err(StoreError::UnknownRobot(_))
    ));
    let rows = vec![(1, fitted(&layout, 1, 5.0)), (1, fitted(&layout, 1, 6.0))];
    assert!(
        db.add_calibration_version(&version("x", None, 2), &rows, true)
            .is_err()
    );
    let e = db
        .add_calibration_version(&version("x", Some("nominal"), 2), &rows[..1], true)
        .unwrap_err();
    assert!(e.to_string().contains("nominal"), "{e}");
    assert_eq!(db.versions().unwrap().len(), 1, "nothing was written");
    assert_eq!(
        db.current_calibration(1).unwrap().unwrap().version,
        VersionId(1)
    );
}

#[test]
fn replacing_a_robot_archives_its_calibration_and_health() {
    let (_d, mut db, layout) = fresh();
    db.record_discovery(&[(8, uid(8))]).unwrap();
    db.add_calibration_version(
        &version("campaign", None, 2_000),
        &[(8, fitted(&layout, 8, 9.0))],
        true,
    )
    .unwrap();
    db.add_health(
        Timestamp(2_500),
        &[(
            8,
            HealthDelta {
                moves: 120,
                ..Default::default()
            },
        )],
    )
    .unwrap();
    let rep = db
        .replace_robot(8, uid(88), "gearbox seized", Timestamp(3_000))
        .unwrap();
    assert_eq!((rep.old_uid, rep.new_uid), (Some(uid(8)), uid(88)));
    assert_eq!(
        rep.archived_calibrations, 2,
        "nominal and campaign rows of the old unit"
    );
    assert!(rep.archived_health);
    let r = db.robot(RobotKey::Index(8)).unwrap();
    assert_eq!(
        (r.uid, r.current_version, r.needs_campaign),
        (Some(uid(88)), None, true)
    );
    assert!(db.robots_needing_campaign().unwrap().contains(&8));
    assert_eq!(db.health(8).unwrap(), None, "the new unit counts from zero");
    let hist = db.calibration_history(8).unwrap();
    assert!(hist.iter().all(|c| c.archived == Some(Timestamp(3_000))));
    assert_eq!(db.current_calibrations(&layout).unwrap()[8], None);
    assert!(
        db.state_history(8, 1).unwrap()[0]
            .reason
            .contains("gearbox seized")
    );
    // The same UID again, or another robot's UID, is refused.
    assert!(
        db.replace_robot(8, uid(88), "again", Timestamp(4_000))
            .is_err()
    );
    db.record_discovery(&[(9, uid(9))]).unwrap();
    assert!(matches!(
        db.replace_robot(8, uid(9), "swap", Timestamp(4_000)),
        Err(StoreError::UidInUse { robot: 9, .. })
    ));
}

#[test]
fn a_failed_fit_flags_the_robot_and_keeps_its_calibration() {
    let (_d, mut db, layout) = fresh();
    let rows: Vec<_> = (0..5).map(|i| (i, fitted(&layout, i, 4.0))).collect();
    let v = db
        .add_calibration_version(&version("campaign", None, 2_000), &rows, true)
        .unwrap();
    db.flag_for_campaign(&[2, 4], "fit did not converge", Timestamp(2_100))
        .unwrap();
    assert_eq!(
        db.robots_needing_campaign().unwrap(),
        [vec![2, 4], (5..63).collect()].concat()
    );
    let r2 = db.robot(RobotKey::Index(2)).unwrap();
    assert_eq!(
        (r2.current_version, r2.state),
        (Some(v), RobotState::Enabled)
    );
    let last = &db.state_history(2, 1).unwrap()[0];
    assert_eq!(last.at, Timestamp(2_100));
    assert!(
        last.reason.contains("fit did not converge"),
        "{}",
        last.reason
    );
    assert!(matches!(
        db.flag_for_campaign(&[1, 90], "x", Timestamp(3)),
        Err(StoreError::UnknownRobot(_))
    ));
    assert!(
        !db.robot(RobotKey::Index(1)).unwrap().needs_campaign,
        "nothing was written"
    );
}

fn moves(n: usize, shift: f64) -> Vec<MoveRecord> {
    (0..n)
        .map(|i| MoveRecord {
            robot: i,
            target_mm: Point2::new(i as f64, shift),
            commanded: JointAngles::new(10.0 + i as f64, 150.0),
            measured_mm: (i % 3 != 0).then(|| Point2::new(i as f64 + 0.001, shift)),
            residual_um: (i % 3 != 0).then_some([1.0, -0.5]),
            approach_positive: [(i % 2 == 0).then_some(i % 4 == 0), Some(true)],
            compensation_deg: (i % 5 != 0).then_some([0.9, 0.75]),
        })
        .collect()
}

#[test]
fn move_history_keeps_target_joints_measurement_and_residual() {
    let (_d, mut db, _l) = fresh();
    let batch = |it: u32| MoveBatch {
        at: Timestamp(5_000 + i64::from(it)),
        source: MoveSource::Reconfiguration,
        field: "field-17".into(),
        iteration: it,
        reconfiguration: None,
    };
    let b0 = db.append_moves(&batch(0), &moves(63, 0.0)).unwrap();
    let b1 = db.append_moves(&batch(1), &moves(63, 1.0)).unwrap();
    assert_eq!(db.move_count().unwrap(), 126);
    let of4 = db.moves_of(4, 10).unwrap();
    assert_eq!(of4.len(), 2);
    assert_eq!((of4[0].batch, of4[0].iteration), (b1, 1), "newest first");
    assert_eq!(of4[0].record, moves(63, 1.0)[4]);
    assert_eq!(of4[1].field, "field-17");
    let all = db.batch_moves(b0).unwrap();
    assert_eq!(all.len(), 63);
    assert_eq!(all[3].record.measured_mm, None);
    assert_eq!(all[3].source, MoveSource::Reconfiguration);
    // A non-finite number or a robot twice: the batch is refused whole.
    let mut bad = moves(63, 2.0);
    bad[40].commanded.beta_deg = f64::INFINITY;
    assert!(
        db.append_moves(&batch(2), &bad)
            .unwrap_err()
            .to_string()
            .contains("robot 40")
    );
    let mut twice = moves(3, 2.0);
    twice[2].robot = 1;
    assert!(db.append_moves(&batch(2), &twice).is_err());
    let mut unknown = moves(3, 2.0);
    unknown[2].robot = 77;
    assert!(db.append_moves(&batch(2), &unknown).is_err());
    assert_eq!(db.move_count().unwrap(), 126, "nothing was written");
    // CSV export: one header line and one line per move, filters apply.
    let mut out = Vec::new();
    assert_eq!(db.export_moves_csv(None, None, &mut out).unwrap(), 126);
    let text = String::from_utf8(out).unwrap();
    assert_eq!(text.lines().count(), 127);
    assert!(text.starts_with("batch,at,at_ms,source,field,iteration,robot,"));
    let mut out = Vec::new();
    assert_eq!(
        db.export_moves_csv(Some(4), Some("field-17"), &mut out)
            .unwrap(),
        2
    );
    assert_eq!(
        db.export_moves_csv(Some(4), Some("other"), Vec::new())
            .unwrap(),
        0
    );
}

#[test]
fn health_counters_add_up() {
    let (_d, mut db, _l) = fresh();
    assert_eq!(db.health(3).unwrap(), None);
    let d = HealthDelta {
        moves: 2,
        reversals: 1,
        collisions: 1,
        timeouts: 0,
        datum_ok: 1,
        datum_failed: 0,
        faults: 1,
    };
    db.add_health(Timestamp(10), &[(3, d), (4, d)]).unwrap();
    db.add_health(Timestamp(20), &[(3, d)]).unwrap();
    let h = db.health(3).unwrap().unwrap();
    assert_eq!((h.since, h.updated), (Timestamp(10), Timestamp(20)));
    let t = h.totals;
    assert_eq!(
        (
            t.moves,
            t.reversals,
            t.collisions,
            t.timeouts,
            t.datum_ok,
            t.datum_failed,
            t.faults
        ),
        (4, 2, 2, 0, 2, 0, 2)
    );
    assert_eq!(db.health(4).unwrap().unwrap().totals.moves, 2);
    // An unknown robot fails the whole update.
    assert!(db.add_health(Timestamp(30), &[(3, d), (700, d)]).is_err());
    assert_eq!(db.health(3).unwrap().unwrap().totals.moves, 4);
}

#[test]
fn reconfiguration_records_and_firmware_round_trip() {
    let (_d, mut db, _l) = fresh();
    let acc = |rms_um| AccuracyStats {
        count: 63,
        rms_um,
        p90_um: rms_um * 1.5,
        max_um: rms_um * 3.0,
        within: 0.9,
    };
    let time = TimeSplit {
        planning_s: 0.4,
        upload_s: 0.2,
        motion_s: 6.0,
        fvc_s: 2.0,
        processing_s: 0.3,
    };
    let rec = ReconfigurationRecord {
        started: Timestamp(7_000),
        layout: "module".into(),
        field: "f1".into(),
        robots: 63,
        targeted: 60,
        tolerance_um: 5.0,
        failures: 1,
        preload_s: Some((0.5, 0.1)),
        iterations: (0..3)
            .map(|i| IterationRecord {
                index: i,
                moved: 60,
                held: i,
                wraps: 0,
                failures: 1,
                measured: acc(45.0 / f64::from(i + 1)),
                truth: (i > 0).then(|| acc(40.0)),
                time,
            })
            .collect(),
    };
    let id = db.record_reconfiguration(&rec).unwrap();
    let back = db.reconfigurations(5).unwrap();
    assert_eq!(back, vec![(id, rec)]);
    let fw = NodeFirmware {
        firmware: FirmwareVersion::new(1, 4, 2),
        protocol: 3,
        program: Program::Application,
        hardware_id: Some(0x0468),
        seen: Timestamp(8_000),
    };
    db.record_firmware(&[(12, fw)]).unwrap();
    assert_eq!(db.firmware(12).unwrap(), Some(fw));
    // A later report without a hardware id keeps the one known.
    let boot = NodeFirmware {
        program: Program::Bootloader,
        hardware_id: None,
        seen: Timestamp(9_000),
        ..fw
    };
    db.record_firmware(&[(12, boot)]).unwrap();
    let got = db.firmware(12).unwrap().unwrap();
    assert_eq!(
        (got.program, got.hardware_id),
        (Program::Bootloader, Some(0x0468))
    );
    assert_eq!(db.firmware(13).unwrap(), None);
}

/// `moves_after` returns a robot's moves of batches stamped after the time, newest first,
/// with the approach and compensation as written.
#[test]
fn moves_after_a_time_are_the_newer_batches_only() {
    let (_d, mut db, _l) = fresh();
    for (k, at) in [(0_u32, 100_i64), (1, 200), (2, 300)] {
        let batch = MoveBatch {
            at: Timestamp(at),
            source: MoveSource::Reconfiguration,
            field: "f".into(),
            iteration: k,
            reconfiguration: None,
        };
        db.append_moves(&batch, &moves(3, f64::from(k))).unwrap();
    }
    let after = db.moves_after(1, Timestamp(100), 10).unwrap();
    assert_eq!(after.len(), 2);
    assert_eq!((after[0].iteration, after[1].iteration), (2, 1));
    assert_eq!(after[0].record, moves(3, 2.0)[1]);
    assert!(db.moves_after(1, Timestamp(300), 10).unwrap().is_empty());
    assert_eq!(db.moves_after(1, Timestamp(0), 1).unwrap().len(), 1);
}
