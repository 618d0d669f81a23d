//! `tessera db` end to end on a real file: init, robots, states, calibration export, import,
//! tag, diff, history export, and bad input as a failing exit with a message.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;
use std::process::{Command, Output};

mod support;
use support::TempDir;

/// A fresh directory under the system temp dir, removed on drop.
fn tessera(db: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tessera"))
        .arg("db")
        .arg("--db")
        .arg(db)
        .args(args)
        .env_remove("TESSERA_DB")
        .output()
        .unwrap()
}

fn ok(db: &Path, args: &[&str]) -> String {
    let o = tessera(db, args);
    assert!(
        o.status.success(),
        "tessera db {args:?} failed:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8(o.stdout).unwrap()
}

fn fails(db: &Path, args: &[&str]) -> String {
    let o = tessera(db, args);
    assert!(!o.status.success(), "tessera db {args:?} succeeded");
    String::from_utf8(o.stderr).unwrap()
}

#[test]
fn a_session_from_init_to_diff() {
    let dir = TempDir::new("db-cli", "session");
    let db = dir.0.join("robots.sqlite");
    let e = fails(&db, &["robots", "list"]);
    assert!(e.contains("tessera db init"), "{e}");
    assert!(ok(&db, &["init", "--layout", "module"]).contains("63 robots"));
    assert!(fails(&db, &["init", "--layout", "module"]).contains("already holds layout `module`"));
    let info = ok(&db, &["info"]);
    assert!(
        info.contains("layout module, 63 robots") && info.contains("enabled: 63"),
        "{info}"
    );

    // States: set with a reason, shown, listed by state, cleared.
    let out = ok(
        &db,
        &[
            "robots",
            "set-state",
            "s0.m0.b1.p2",
            "disabled",
            "--reason",
            "alpha motor open",
        ],
    );
    assert!(out.contains("disabled (alpha motor open)"), "{out}");
    let list = ok(&db, &["robots", "list", "--state", "disabled"]);
    assert_eq!(list.lines().count(), 2, "{list}");
    assert!(
        list.contains("s0.m0.b1.p2") && list.contains("alpha motor open"),
        "{list}"
    );
    let robot = list
        .lines()
        .nth(1)
        .unwrap()
        .split_whitespace()
        .next()
        .unwrap()
        .to_string();
    let show = ok(&db, &["robots", "show", &robot]);
    assert!(show.contains("state disabled since"), "{show}");
    assert!(show.contains("calibration v1 `nominal`"), "{show}");
    assert!(
        show.contains("alpha_backlash_deg") && show.contains("(not fitted)"),
        "{show}"
    );
    ok(&db, &["robots", "clear-state", &robot]);
    assert!(
        ok(&db, &["robots", "list", "--state", "disabled"])
            .lines()
            .count()
            == 1
    );
    assert!(
        fails(
            &db,
            &["robots", "set-state", "3", "sleepy", "--reason", "x"]
        )
        .contains("open-loop")
    );
    assert!(fails(&db, &["robots", "show", "99"]).contains("no robot 99"));
    assert!(fails(&db, &["robots", "show", "s0.m0.b9.p0"]).contains("names no robot"));

    // A perturbed layout calibration as v2, exported, re-imported as v3 and tagged.
    ok(
        &db,
        &[
            "calibration",
            "import-nominal",
            "--calibration-seed",
            "7",
            "--tag",
            "seed7",
        ],
    );
    // The layout's calibration is not a measurement: every robot still needs a campaign.
    assert!(ok(&db, &["info"]).contains("campaign due for 63 robots"));
    let csv = dir.0.join("v2.csv");
    ok(
        &db,
        &[
            "calibration",
            "export",
            "seed7",
            "-o",
            csv.to_str().unwrap(),
        ],
    );
    assert!(
        fails(
            &db,
            &["calibration", "export", "v2", "-o", csv.to_str().unwrap()]
        )
        .contains("not overwritten")
    );
    let text = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(text.lines().count(), 64);
    let out = ok(
        &db,
        &[
            "calibration",
            "import",
            csv.to_str().unwrap(),
            "--tag",
            "reimport",
        ],
    );
    assert!(out.contains("v3: 63 robots imported"), "{out}");
    let json = dir.0.join("v3.json");
    ok(
        &db,
        &[
            "calibration",
            "export",
            "v3",
            "--format",
            "json",
            "-o",
            json.to_str().unwrap(),
        ],
    );
    ok(
        &db,
        &[
            "calibration",
            "import",
            json.to_str().unwrap(),
            "--no-current",
        ],
    );
    let list = ok(&db, &["calibration", "list"]);
    for want in ["nominal", "seed7", "reimport", "import "] {
        assert!(list.contains(want), "{want} in {list}");
    }
    ok(&db, &["calibration", "tag", "v4", "json-copy"]);
    assert!(
        fails(&db, &["calibration", "tag", "v4", "seed7"])
            .contains("already another version's tag")
    );
    let d = ok(&db, &["calibration", "diff", "nominal", "seed7"]);
    assert!(d.contains("63 robots compared, 63 changed"), "{d}");
    assert!(d.contains("centre_x_mm"), "{d}");
    let d = ok(&db, &["calibration", "diff", "seed7", "json-copy"]);
    assert!(d.contains("63 robots compared, 0 changed"), "{d}");
    let show = ok(&db, &["calibration", "show", "seed7", "--limit", "5"]);
    assert!(show.contains("... 58 more"), "{show}");
    let one = ok(&db, &["calibration", "show", "v3", "--robot", "4"]);
    assert!(
        one.contains("robot 4 at v3: from v3") && one.contains("beta_gear_scale"),
        "{one}"
    );
    assert!(ok(&db, &["calibration", "tag", "v4", "--remove"]).contains("tag removed"));
    ok(&db, &["calibration", "tag", "v4", "json-copy"]);
    assert!(fails(&db, &["calibration", "show", "v9"]).contains("no calibration version `v9`"));

    // A bad CSV: nothing imported.
    let bad = dir.0.join("bad.csv");
    std::fs::write(&bad, text.replacen("\n0,", "\n0x,", 1)).unwrap();
    let e = fails(&db, &["calibration", "import", bad.to_str().unwrap()]);
    assert!(
        e.contains("line 2") && e.contains("nothing was imported"),
        "{e}"
    );
    assert_eq!(
        ok(&db, &["calibration", "list"]).lines().count(),
        5,
        "header + 4 versions"
    );

    // UIDs from a commissioning map: learned, then a different unit reported, not written.
    let map = dir.0.join("uids.csv");
    std::fs::write(
        &map,
        "# uid,segment,module,board,positioner\n00112233445566778899aabb,0,0,0,1\n",
    )
    .unwrap();
    let out = ok(&db, &["robots", "import-uids", map.to_str().unwrap()]);
    assert!(
        out.contains("1 UIDs learned, 0 confirmed, 0 conflicts"),
        "{out}"
    );
    assert!(ok(&db, &["robots", "show", "00112233445566778899aabb"]).contains("robot 1 "));
    std::fs::write(&map, "ffffffffffffffffffffffff,0,0,0,1\n").unwrap();
    let out = ok(&db, &["robots", "import-uids", map.to_str().unwrap()]);
    assert!(
        out.contains("1 conflicts") && out.contains("robots replace 1"),
        "{out}"
    );
    std::fs::write(&map, "ffffffffffffffffffffffff,0,5,0,1\n").unwrap();
    let e = fails(&db, &["robots", "import-uids", map.to_str().unwrap()]);
    assert!(e.contains("s0.m5.b0.p1") && e.contains("no robot"), "{e}");

    // Replacement: the old calibration is archived, a campaign is due.
    let out = ok(
        &db,
        &[
            "robots",
            "replace",
            "5",
            "--uid",
            "0123456789abcdef01234567",
            "--reason",
            "gearbox",
        ],
    );
    assert!(out.contains("campaign due"), "{out}");
    let due = ok(&db, &["robots", "list", "--needs-campaign"]);
    assert_eq!(
        due.lines().count(),
        64,
        "header + every robot (none measured yet)\n{due}"
    );
    let show = ok(&db, &["robots", "show", "0123456789abcdef01234567"]);
    assert!(
        show.contains("robot 5") && show.contains("calibration: none"),
        "{show}"
    );

    // History export of an empty history: the header only.
    let h = ok(&db, &["history", "export", "--robot", "5"]);
    assert!(
        h.starts_with("batch,at,at_ms,source,field,iteration,robot"),
        "{h}"
    );
    assert_eq!(h.lines().count(), 1);

    assert!(ok(&db, &["history", "reconfigurations"]).contains("no reconfiguration recorded"));

    // Integrity check and a backup that is itself a good database with the same versions.
    assert!(ok(&db, &["check"]).contains("integrity ok"));
    let copy = dir.0.join("copy.sqlite");
    ok(&db, &["backup", copy.to_str().unwrap()]);
    assert!(fails(&db, &["backup", copy.to_str().unwrap()]).contains("already exists"));
    assert_eq!(
        ok(&copy, &["calibration", "list"]),
        ok(&db, &["calibration", "list"])
    );
}

#[test]
fn a_file_that_is_not_a_database_is_refused_and_kept() {
    let dir = TempDir::new("db-cli", "foreign");
    let p = dir.0.join("notes.txt");
    std::fs::write(&p, "my notes\n").unwrap();
    let e = fails(&p, &["info"]);
    assert!(
        e.contains("not an SQLite database") && e.contains("unchanged"),
        "{e}"
    );
    let e = fails(&p, &["init", "--layout", "module"]);
    assert!(e.contains("not an SQLite database"), "{e}");
    assert_eq!(std::fs::read_to_string(&p).unwrap(), "my notes\n");
}
