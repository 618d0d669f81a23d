//! Calibration exchange (CSV, JSON) and the diff of two versions; bad files are typed
//! import errors naming the line and the problem.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use tessera_geometry::{InstrumentConfig, Layout};
use tessera_store::{Calibration, FitQuality, NewVersion, Store, StoreError, Timestamp, VersionId};

fn fresh() -> (tempfile::TempDir, Store, Layout) {
    let dir = tempfile::tempdir().unwrap();
    let mut db = Store::create(dir.path().join("robots.sqlite")).unwrap();
    let layout = Layout::module(InstrumentConfig::tessera()).unwrap();
    db.init_layout(&layout, Timestamp(1_000)).unwrap();
    (dir, db, layout)
}

fn campaign(db: &mut Store, layout: &Layout, robots: usize, shift_um: f64) -> VersionId {
    let rows: Vec<_> = (0..robots)
        .map(|i| {
            let mut c = Calibration::from_geometry(&layout.robots[i].calibration, 0.35);
            c.value.centre_x_mm += shift_um * 1e-3 * (i as f64 + 1.0) / 7.0;
            c.value.alpha_arm_mm += 1e-3 / 3.0;
            c.sigma.centre_x_mm = Some(1.5e-3);
            c.sigma.alpha_arm_mm = Some(1e-3);
            c.fit = Some(FitQuality {
                rms_um: 2.25,
                points: 36,
            });
            (i, c)
        })
        .collect();
    let v = NewVersion {
        created: Timestamp(2_000),
        provenance: "campaign".into(),
        tag: None,
        note: String::new(),
    };
    db.add_calibration_version(&v, &rows, true).unwrap()
}

fn csv_of(db: &Store, v: VersionId) -> String {
    let mut out = Vec::new();
    db.export_calibrations_csv(v, &mut out).unwrap();
    String::from_utf8(out).unwrap()
}

#[test]
fn csv_round_trips_every_bit() {
    let (_d, mut db, layout) = fresh();
    let v = campaign(&mut db, &layout, 63, 10.0);
    let text = csv_of(&db, v);
    assert_eq!(text.lines().count(), 64);
    assert!(
        text.starts_with("robot,address,uid,dx_mm,dy_mm,centre_x_mm,"),
        "{text}"
    );
    let rows = db.parse_calibrations_csv("t.csv", text.as_bytes()).unwrap();
    let stored = db.calibrations_at(v).unwrap();
    assert_eq!(rows.len(), 63);
    for ((robot, cal), s) in rows.iter().zip(&stored) {
        assert_eq!((*robot, *cal), (s.robot, s.calibration));
    }
}

#[test]
fn json_round_trips_every_bit() {
    let (_d, mut db, layout) = fresh();
    let v = campaign(&mut db, &layout, 20, 7.0);
    let doc = db.calibration_document(v).unwrap();
    assert_eq!(
        (doc.layout.as_str(), doc.version, doc.robots.len()),
        ("module", 2, 63)
    );
    let text = serde_json::to_string_pretty(&doc).unwrap();
    let rows = db
        .parse_calibrations_json("t.json", text.as_bytes())
        .unwrap();
    for ((robot, cal), s) in rows.iter().zip(db.calibrations_at(v).unwrap()) {
        assert_eq!((*robot, *cal), (s.robot, s.calibration));
    }
    let e = db
        .parse_calibrations_json(
            "t.json",
            text.replace("tessera-calibration", "x").as_bytes(),
        )
        .unwrap_err();
    assert!(matches!(e, StoreError::Import { .. }), "{e}");
    let e = db
        .parse_calibrations_json("t.json", &b"{ not json"[..])
        .unwrap_err();
    assert!(e.to_string().contains("t.json"), "{e}");
}

#[test]
fn an_imported_csv_becomes_a_version() {
    let (_d, mut db, layout) = fresh();
    let v = campaign(&mut db, &layout, 63, 10.0);
    let rows = db
        .parse_calibrations_csv("may.csv", csv_of(&db, v).as_bytes())
        .unwrap();
    let nv = NewVersion {
        created: Timestamp(3_000),
        provenance: "import may.csv".into(),
        tag: Some("may-import".into()),
        note: String::new(),
    };
    let v3 = db.add_calibration_version(&nv, &rows, true).unwrap();
    let d = db.diff_versions(v, v3).unwrap();
    assert_eq!(d.compared, 63);
    assert!(
        d.robots.is_empty(),
        "an exported and re-imported table is identical"
    );
}

/// A minimal table in SDSS-V style: centre as dx/dy, no sigmas, no fit.
fn minimal(rows: &[(usize, f64)]) -> String {
    let mut t = String::from(
        "robot,dx_mm,dy_mm,alpha_arm_mm,beta_arm_mm,alpha_zero_deg,beta_zero_deg,\
         alpha_backlash_deg,beta_backlash_deg,alpha_gear_scale,beta_gear_scale,\
         alpha_datum_offset_deg,beta_datum_offset_deg\n",
    );
    for (r, dx) in rows {
        t.push_str(&format!(
            "{r},{dx},0,1.8,1.8,0,0,0.3,0.4,1,1.002,0.05,-0.05\n"
        ));
    }
    t
}

#[test]
fn a_centre_given_as_dx_dy_is_relative_to_nominal() {
    let (_d, db, layout) = fresh();
    let rows = db
        .parse_calibrations_csv("s.csv", minimal(&[(4, 0.012)]).as_bytes())
        .unwrap();
    let (robot, c) = rows[0];
    assert_eq!(robot, 4);
    let nominal = layout.robots[4].calibration.centre_mm;
    assert!((c.value.centre_x_mm - nominal.x_mm - 0.012).abs() < 1e-12);
    assert_eq!(c.value.centre_y_mm, nominal.y_mm);
    assert_eq!(c.value.beta_backlash_deg, 0.4);
    assert_eq!((c.sigma.alpha_arm_mm, c.fit), (None, None));
}

fn import_error(db: &Store, text: &str) -> String {
    match db.parse_calibrations_csv("bad.csv", text.as_bytes()) {
        Err(e @ StoreError::Import { .. }) => e.to_string(),
        Err(other) => panic!("not an Import error: {other}"),
        Ok(rows) => panic!("accepted {} rows of\n{text}", rows.len()),
    }
}

#[test]
fn bad_csv_is_refused_with_line_and_reason() {
    let (_d, mut db, layout) = fresh();
    let good = minimal(&[(1, 0.0), (2, 0.0)]);
    let cases: Vec<(String, &str)> = vec![
        (String::new(), "header"),
        (
            good.lines().next().unwrap().to_string() + "\n",
            "no calibration rows",
        ),
        (
            good.replace("alpha_gear_scale,", "alpha_gear_scal,"),
            "unknown column `alpha_gear_scal`",
        ),
        (
            good.replace(",beta_datum_offset_deg", ""),
            "missing column(s) beta_datum_offset_deg",
        ),
        (
            good.replace("robot,dx_mm,dy_mm,", "robot,dx_mm,"),
            "centre_y_mm",
        ),
        (
            good.replace("2,0,0,1.8", "2,0,0,abc"),
            "line 3: alpha_arm_mm `abc`",
        ),
        (
            good.replace("2,0,0,1.8", "2,0,0,NaN"),
            "not a finite number",
        ),
        (good.replace("2,0,0,1.8", "2,0,0,250"), "alpha_arm_mm"),
        (good.replace("1,1.002", "1,9"), "beta_gear_scale"),
        (good.replace("\n2,", "\n1,"), "robot 1 appears twice"),
        (good.replace("\n2,", "\n99,"), "no robot 99"),
        (good.replace("\n2,", "\nx,"), "`x` is not an index"),
        (good.replace("\n2,0,0,1.8", "\n2,0,0"), "line 3"),
        (
            good.replace("\n2,0,0,1.8", "\n2,0,0,"),
            "alpha_arm_mm is empty",
        ),
    ];
    for (text, want) in cases {
        let e = import_error(&db, &text);
        assert!(e.contains(want), "want `{want}` in: {e}");
        assert!(
            e.contains("bad.csv") && e.contains("nothing was imported"),
            "{e}"
        );
    }
    // A table of another focal plane: address or UID not the database's.
    let v = campaign(&mut db, &layout, 3, 1.0);
    let text = csv_of(&db, v);
    let own = layout.robots[1].node.unwrap().to_string();
    let e = import_error(&db, &text.replacen(&format!(",{own},"), ",s9.m0.b0.p0,", 1));
    assert!(e.contains("s9.m0.b0.p0"), "{e}");
    // Both a centre and dx that disagree.
    let lines: Vec<&str> = text.lines().collect();
    let mut cells: Vec<String> = lines[1].split(',').map(String::from).collect();
    cells[3] = "0.5".into();
    let e = import_error(&db, &format!("{}\n{}\n", lines[0], cells.join(",")));
    assert!(e.contains("disagree"), "{e}");
    // fit_points without fit_rms_um.
    let mut cells: Vec<String> = lines[1].split(',').map(String::from).collect();
    let n = cells.len();
    cells[n - 2] = String::new();
    let e = import_error(&db, &format!("{}\n{}\n", lines[0], cells.join(",")));
    assert!(e.contains("fit_points without fit_rms_um"), "{e}");
}

#[test]
fn diff_shows_what_changed_and_how_significant() {
    let (_d, mut db, layout) = fresh();
    let v2 = campaign(&mut db, &layout, 63, 7.0);
    let v3 = campaign(&mut db, &layout, 2, 14.0);
    // v2 -> v3: only robots 0 and 1 changed, and only their centre x.
    let d = db.diff_versions(v2, v3).unwrap();
    assert_eq!((d.compared, d.robots.len()), (63, 2));
    for r in &d.robots {
        assert_eq!(r.from, (v2, v3));
        assert_eq!(r.changes.len(), 1, "{:?}", r.changes);
        let c = r.changes[0];
        assert_eq!(c.param, "centre_x_mm");
        let want = 7e-3 * (r.robot as f64 + 1.0) / 7.0;
        assert!((c.delta - want).abs() < 1e-12, "{c:?}");
        let sig = c.significance.unwrap();
        assert!((sig - want / (1.5e-3 * 2f64.sqrt())).abs() < 1e-9, "{sig}");
    }
    let s = d.summary.iter().find(|s| s.param == "centre_x_mm").unwrap();
    assert_eq!((s.changed, s.max_robot), (2, Some(1)));
    assert!(
        d.summary
            .iter()
            .filter(|s| s.param != "centre_x_mm")
            .all(|s| s.changed == 0)
    );
    // Nominal -> v2: every robot, backlash from 0 with no sigma on either side.
    let d = db.diff_versions(VersionId(1), v2).unwrap();
    assert_eq!(d.robots.len(), 63);
    let play = d.robots[0]
        .changes
        .iter()
        .find(|c| c.param == "alpha_backlash_deg")
        .unwrap();
    assert_eq!(
        (play.before, play.after, play.significance),
        (0.0, 0.35, None)
    );
    assert!(d.only_in_a.is_empty() && d.only_in_b.is_empty());
    // Same version: nothing.
    assert!(db.diff_versions(v3, v3).unwrap().robots.is_empty());
}
