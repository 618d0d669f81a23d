//! Bad input at every entry point of `tessera` (`tessera --help` and each subcommand's): files
//! that are missing, malformed or of the wrong kind, plans made for another plane, images whose
//! header lacks the noise model, first boot. Each case names its arguments, the exit status
//! expected and a fragment of the message; no input may make a command panic.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::Path;

use common::{case, check, tessera, workdir};

/// Runs `tessera ARGS` in `dir` and fails the test unless it succeeds.
fn ok(dir: &Path, args: &[&str]) -> String {
    let out = tessera(dir, args);
    assert!(
        out.status.success(),
        "tessera {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn protocol_layout_and_bus_load_entry_points() {
    let dir = workdir("entry-protocol");
    std::fs::write(dir.join("bad.log"), "(1.0) can0 0280001#\n").unwrap();
    #[rustfmt::skip]
    let cases = [
        case(&["protocol", "id", "zz"], 1, "is not hexadecimal"),
        case(&["protocol", "id", "40000000"], 1, "does not fit in 29 bits"),
        case(&["protocol", "frame-time", "garbage"], 1, "expected `(seconds.micros) interface ID#DATA`"),
        case(&["protocol", "dbc", "--address", "m99.b0.p0"], 1, "module 99 out of range 0-11"),
        case(&["protocol", "dbc", "-o", "no/such/dir/x.dbc"], 1, "no/such/dir/x.dbc"),
        case(&["protocol", "decode", "bad.log", "--strict"], 1, "1 lines could not be decoded"),
        case(&["protocol", "commands", "extra"], 2, "unexpected argument"),
        case(&["firmware", "layout", "extra"], 2, "unexpected argument"),
        case(&["firmware", "scenarios", "--fast"], 2, "unexpected argument"),
        case(&["layout", "module", "--json", "no/such/dir/x.json"], 1, "no/such/dir/x.json"),
        case(&["layout", "module", "--svg", "no/such/dir/x.svg"], 1, "no/such/dir/x.svg"),
        case(&["layout", "sdss-v", "--calibration-seed", "x"], 2, "invalid value"),
        case(&["bus-load", "--layout", "module"], 2, "unexpected argument '--layout'"),
        case(&["bus-load", "--cycle-s", "nan"], 2, "not a finite number"),
        case(&["slcan", "serve", "--segment", "5"], 1, "--segment 5: layout `module` has 1 segment(s)"),
        case(&["slcan", "serve", "--bus", "nobus"], 1, "serves a simulated segment"),
        case(&["nosuchcommand"], 2, "unrecognized subcommand"),
    ];
    check(&dir, &cases);
}

#[test]
fn firmware_update_and_pack_refuse_unusable_images() {
    let dir = workdir("entry-firmware");
    std::fs::write(dir.join("garbage.tsfw"), "garbage").unwrap();
    ok(
        &dir,
        &[
            "firmware",
            "pack",
            "synthetic:60000",
            "--version",
            "2.0.0",
            "-o",
            "big.tsfw",
        ],
    );
    #[rustfmt::skip]
    ok(&dir, &["firmware", "pack", "synthetic:1000", "--version", "2.0.0", "--hardware-id", "0x1234", "-o", "hw.tsfw"]);
    #[rustfmt::skip]
    let cases = [
        case(&["firmware", "update", "garbage.tsfw", "--bus", "sim"], 1, "firmware image refused, no node was touched: 7 bytes is shorter than the 64-byte image header"),
        case(&["firmware", "update", "big.tsfw", "--bus", "sim"], 1, "no node was touched: image of 60064 bytes exceeds the 46656-byte application slot"),
        case(&["firmware", "update", "hw.tsfw", "--bus", "sim"], 1, "63 node(s) not updated (listed above, each with where it ended); every one of them runs its previous application"),
        case(&["firmware", "update", "hw.tsfw", "--bus", "nobus"], 1, "unknown --bus `nobus`"),
        case(&["firmware", "pack", "missing.bin", "--version", "1.0.0", "-o", "a.tsfw"], 1, "missing.bin"),
        case(&["firmware", "pack", "synthetic:10", "--version", "1.0.0", "-o", "no/such/dir/a.tsfw"], 1, "no/such/dir/a.tsfw"),
        case(&["firmware", "pack", "synthetic:10", "-o", "a.tsfw"], 2, "--version"),
    ];
    check(&dir, &cases);
}

/// Plans carry their identity: a plan for another layout or calibration is refused by `plan
/// verify` and by `fleet play` before anything moves; a file that is not a plan says so.
#[test]
fn plans_for_another_plane_and_malformed_plans_are_refused() {
    let dir = workdir("entry-plan");
    std::fs::write(dir.join("notplan.json"), r#"{"not":"a plan"}"#).unwrap();
    std::fs::write(dir.join("broken.json"), "{").unwrap();
    std::fs::write(dir.join("badt.csv"), "robot,x_mm,y_mm\n0,abc,1\n").unwrap();
    std::fs::write(dir.join("badc.csv"), "robot,alpha_deg,beta_deg\n0,nan,1\n").unwrap();
    std::fs::write(dir.join("shortc.csv"), "robot,alpha_deg,beta_deg\n0,10\n").unwrap();
    ok(&dir, &["plan", "--seed", "1", "--out", "module.json"]);
    ok(
        &dir,
        &[
            "plan",
            "--layout",
            "segment",
            "--seed",
            "1",
            "--out",
            "segment.json",
        ],
    );
    ok(
        &dir,
        &[
            "plan",
            "--seed",
            "1",
            "--calibration-seed",
            "5",
            "--out",
            "cal5.json",
        ],
    );
    #[rustfmt::skip]
    let cases = [
        case(&["plan", "--layout", "nowhere"], 1, "unknown layout 'nowhere'"),
        case(&["plan", "--disabled", "9999"], 1, "--disabled 9999: unknown robot (the layout has robots 0..63)"),
        case(&["plan", "--targets", "missing.csv"], 1, "missing.csv"),
        case(&["plan", "--targets", "badt.csv"], 1, "badt.csv: line 2: x_mm 'abc' is not a finite number"),
        case(&["plan", "--current", "badc.csv"], 1, "badc.csv: line 2: alpha_deg 'nan' is not a finite number"),
        case(&["plan", "--current", "shortc.csv"], 1, "expected 3 fields"),
        case(&["plan", "--seed", "1", "--out", "no/such/dir/p.json"], 1, "no/such/dir/p.json"),
        case(&["plan", "verify", "missing.json"], 1, "missing.json"),
        case(&["plan", "verify", "notplan.json"], 1, "notplan.json is not a plan file: missing field `trajectories`"),
        case(&["plan", "verify", "broken.json"], 1, "broken.json is not a plan file"),
        case(&["plan", "verify", "module.json", "--layout", "segment"], 1, "the plan was made for layout `module` (63 robots), not for `segment` (756 robots)"),
        case(&["plan", "verify", "module.json", "--calibration-seed", "5"], 1, "the plan was made for calibration"),
        case(&["plan", "verify", "module.json", "--current-seed", "3"], 1, "plan rejected"),
        case(&["plan", "bench", "--layouts", "nowhere", "--seeds", "1"], 1, "unknown layout 'nowhere'"),
        case(&["fleet", "--bus", "sim", "play", "notplan.json"], 1, "notplan.json is not a plan file"),
        case(&["fleet", "--bus", "sim", "play", "segment.json"], 1, "not played, nothing moved: the plan was made for layout `segment` (756 robots), not for `module` (63 robots)"),
        case(&["fleet", "--bus", "sim", "play", "cal5.json"], 1, "not played, nothing moved: the plan was made for calibration"),
        case(&["fleet", "--bus", "sim", "--layout", "segment", "play", "module.json"], 1, "not for `segment`"),
    ];
    check(&dir, &cases);
    // The plan of this plane plays.
    let out = ok(&dir, &["fleet", "--bus", "sim", "play", "module.json"]);
    assert!(
        out.contains("play: 63 of 63 robots ended where commanded"),
        "{out}"
    );
}

#[test]
fn fleet_entry_points() {
    let dir = workdir("entry-fleet");
    std::fs::write(dir.join("map.csv"), "zz\n").unwrap();
    std::fs::write(
        dir.join("wrongmod.csv"),
        "00112233445566778899aabb,0,300,0,0\n",
    )
    .unwrap();
    #[rustfmt::skip]
    let cases = [
        case(&["fleet", "--bus", "sim", "discover", "--uid-map", "missing.csv"], 1, "missing.csv"),
        case(&["fleet", "--bus", "sim", "discover", "--uid-map", "map.csv"], 1, "map.csv: line 1: expected uid,segment,module,board,positioner"),
        case(&["fleet", "--bus", "sim", "discover", "--uid-map", "wrongmod.csv"], 1, "wrongmod.csv: line 1"),
        case(&["fleet", "--bus", "sim", "positions", "-o", "no/such/dir/x.csv"], 1, "no/such/dir/x.csv"),
        case(&["fleet", "--bus", "sim", "datum", "--axes", "gamma"], 2, "invalid value 'gamma'"),
        case(&["fleet", "--bus", "sim", "low-power", "sideways"], 2, "invalid value 'sideways'"),
        case(&["fleet", "--bus", "sim", "stop", "now"], 2, "unexpected argument"),
        case(&["fleet", "--bus", "sim", "telemetry", "--all"], 2, "unexpected argument"),
        case(&["fleet", "--bus", "socketcan:nocan0", "status"], 1, "no CAN interface named `nocan0`"),
        case(&["fleet", "--bus", "slcan:/dev/nonexistent", "status"], 1, "/dev/nonexistent"),
        case(&["fleet", "--bus", "socketcan:a,b", "status"], 1, "cannot open a"),
        case(&["fleet", "--bus", "twin", "--rx-drop-rate", "0.1", "status"], 1, "--rx-drop-rate is a fault of the protocol-level simulation"),
        case(&["fleet", "--bus", "sim", "--record", "no/such/dir/x.log", "status"], 1, "no/such/dir/x.log"),
        case(&["fleet", "--bus", "sim", "--world", "dreamy", "status"], 2, "invalid value 'dreamy'"),
    ];
    check(&dir, &cases);
}

#[test]
fn reconfigure_and_database_entry_points() {
    let dir = workdir("entry-reconfigure-db");
    std::fs::write(dir.join("rt.csv"), "robot,x_mm,y_mm\n5,abc,1\n").unwrap();
    std::fs::write(dir.join("junk.sqlite"), "not sqlite").unwrap();
    std::fs::write(dir.join("notcal.json"), r#"{"not":"a calibration"}"#).unwrap();
    std::fs::write(dir.join("map.csv"), "zz\n").unwrap();
    ok(
        &dir,
        &["db", "init", "--db", "t.sqlite", "--layout", "module"],
    );
    #[rustfmt::skip]
    let cases = [
        case(&["reconfigure", "--bus", "sim", "--targets", "missing.csv"], 1, "missing.csv"),
        case(&["reconfigure", "--bus", "sim", "--targets", "rt.csv"], 1, "target file rt.csv: line 2: x_mm 'abc' is not a finite number"),
        case(&["reconfigure", "--bus", "slcan:/dev/ttyACM0"], 1, "reconfigure needs a Fiber View Camera"),
        case(&["db", "info", "--db", "missing.sqlite"], 1, "no robot database at missing.sqlite"),
        case(&["db", "info", "--db", "junk.sqlite"], 1, "junk.sqlite is not an SQLite database"),
        case(&["db", "init", "--db", "u.sqlite", "--layout", "nowhere"], 1, "unknown layout 'nowhere'"),
        case(&["db", "robots", "show", "99999", "--db", "t.sqlite"], 1, "no robot 99999 in the database"),
        case(&["db", "robots", "set-state", "1", "nosuch", "--reason", "x", "--db", "t.sqlite"], 2, "invalid robot state: `nosuch`"),
        case(&["db", "calibration", "diff", "1", "99", "--db", "t.sqlite"], 1, "no calibration version `99`"),
        case(&["db", "calibration", "import", "missing.json", "--db", "t.sqlite"], 1, "missing.json"),
        case(&["db", "calibration", "import", "notcal.json", "--db", "t.sqlite"], 1, "nothing was imported"),
        case(&["db", "robots", "import-uids", "map.csv", "--db", "t.sqlite"], 1, "map.csv: line 1"),
        case(&["db", "history", "export", "--robot", "99999", "--db", "t.sqlite"], 1, "no robot 99999 in the database"),
    ];
    check(&dir, &cases);
}

/// The card `key` of a FITS header: its value text, and the header with that card turned into
/// a blank one (as a camera that never wrote it).
fn without_card(fits: &mut [u8], key: &str) -> String {
    let header_end = fits
        .chunks(80)
        .position(|c| c.starts_with(b"END "))
        .unwrap();
    let k = fits[..header_end * 80]
        .chunks(80)
        .position(|c| c.starts_with(format!("{key:<8}=").as_bytes()))
        .unwrap_or_else(|| panic!("no {key} card"));
    let card = &mut fits[k * 80..k * 80 + 80];
    let value = String::from_utf8_lossy(&card[10..])
        .split('/')
        .next()
        .unwrap()
        .trim()
        .to_string();
    card.fill(b' ');
    value
}

/// `fvc measure` (as `fvc spots`) needs the bias and the gain: a header without them is refused
/// unless they are given, and then the image measures.
#[test]
fn fvc_measure_needs_the_bias_and_gain_unless_given() {
    let dir = workdir("entry-fvc");
    ok(&dir, &["fvc", "render", "--no-defects", "-o", "full.fits"]);
    let mut bytes = std::fs::read(dir.join("full.fits")).unwrap();
    let bias = without_card(&mut bytes, "PEDESTAL");
    std::fs::write(dir.join("no_pedestal.fits"), &bytes).unwrap();
    let gain = without_card(&mut bytes, "GAIN");
    std::fs::write(dir.join("bare.fits"), &bytes).unwrap();
    #[rustfmt::skip]
    let cases = [
        case(&["fvc", "measure", "no_pedestal.fits"], 1, "the FITS header does not state the bias (PEDESTAL; give --bias ADU)"),
        case(&["fvc", "measure", "bare.fits"], 1, "the bias (PEDESTAL; give --bias ADU) nor the gain (GAIN; give --gain E_PER_ADU)"),
        case(&["fvc", "measure", "bare.fits", "--bias", "1000"], 1, "does not state the gain (GAIN"),
        case(&["fvc", "measure", "full.fits", "--targets", "missing.csv"], 1, "missing.csv"),
        case(&["fvc", "measure", "full.fits", "-o", "no/such/dir/m.csv"], 1, "no/such/dir/m.csv"),
        case(&["fvc", "render", "-o", "no/such/dir/x.fits"], 1, "no/such/dir/x.fits"),
        case(&["fvc", "bench", "--layout", "nowhere"], 1, "nowhere"),
        case(&["fvc", "camera", "--pixel-scale-mm", "0"], 2, "not positive"),
        case(&["fvc", "camera", "--layout", "nowhere"], 1, "nowhere"),
    ];
    check(&dir, &cases);
    for (file, extra) in [
        ("no_pedestal.fits", vec!["--bias", bias.as_str()]),
        (
            "bare.fits",
            vec!["--bias", bias.as_str(), "--gain", gain.as_str()],
        ),
    ] {
        let mut args = vec!["fvc", "measure", file];
        args.extend(extra);
        let out = tessera(&dir, &args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{file}: {stderr}");
        assert!(
            stderr.contains("robots 63: 63 measured"),
            "{file}: {stderr}"
        );
    }
}

/// `--first-boot`: the nodes boot without ids; a command runs discovery and node-id assignment
/// (ids from the board-test record) and proceeds, and what still cannot work says why (no
/// datum yet), never "robot not answering".
#[test]
fn first_boot_assigns_the_ids_then_proceeds_or_says_why() {
    let dir = workdir("first-boot");
    let took = "first boot: discovery and node-id assignment: 63 of 63 robots took their ids (63 nodes found by UID, 63 ids from the board-test record)";
    for bus in ["sim", "twin"] {
        let out = ok(&dir, &["fleet", "--bus", bus, "--first-boot", "status"]);
        assert!(out.contains(took), "{bus}: {out}");
        assert!(out.contains("status: 63 of 63 robots ok"), "{bus}: {out}");
    }
    let out = tessera(
        &dir,
        &[
            "fleet",
            "--bus",
            "sim",
            "--first-boot",
            "goto",
            "5",
            "10",
            "30",
        ],
    );
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert_eq!(out.status.code(), Some(1), "{stdout}{stderr}");
    assert!(
        stdout.contains("goto: 0 of 1 robots ended where commanded"),
        "{stdout}"
    );
    assert!(
        stdout.contains("the axis has no datum yet: run a datum first"),
        "{stdout}"
    );
    assert!(!stdout.contains("robot not answering"), "{stdout}");
    // The loop datums the robots after the assignment, then runs on all of them.
    let out = ok(
        &dir,
        &["reconfigure", "--bus", "sim", "--first-boot", "--out", "r"],
    );
    assert!(out.contains(took), "{out}");
    assert!(out.contains("first boot: sequenced datum (alpha, then beta with the alphas aligned): 63 of 63 robots ready"), "{out}");
    let last = out.lines().find(|l| l.starts_with("final: ")).unwrap();
    let measured: usize = last
        .split("robots with a target within 5 um (")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("{last}"));
    assert!((55..=63).contains(&measured), "{last}");
}

/// Every "N of M" counts every robot or node asked.
#[test]
fn counts_are_over_every_robot_asked() {
    let dir = workdir("counts");
    ok(
        &dir,
        &[
            "firmware",
            "pack",
            "synthetic:4000",
            "--version",
            "9.0.0",
            "-o",
            "new.tsfw",
        ],
    );
    #[rustfmt::skip]
    ok(&dir, &["firmware", "pack", "synthetic:1000", "--version", "2.0.0", "--hardware-id", "0x1234", "-o", "hw.tsfw"]);
    let out = ok(&dir, &["firmware", "update", "new.tsfw", "--bus", "sim"]);
    assert!(out.contains("63 of 63 nodes verified"), "{out}");
    let out = tessera(&dir, &["firmware", "update", "hw.tsfw", "--bus", "sim"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("0 of 63 nodes verified (updated or already up to date), 63 failed"),
        "{stdout}"
    );
    // A go-to of one robot is one robot asked; a datum is every robot.
    let out = ok(&dir, &["fleet", "--bus", "sim", "goto", "5", "10", "30"]);
    assert!(
        out.contains("goto: 1 of 1 robots ended where commanded"),
        "{out}"
    );
    let out = ok(&dir, &["fleet", "--bus", "sim", "datum", "--axes", "alpha"]);
    assert!(out.contains("datum: 63 of 63 robots"), "{out}");
    let out = ok(&dir, &["fleet", "--bus", "sim", "positions", "-o", "p.csv"]);
    assert!(out.contains("wrote 63 of 63 robots' joint angles"), "{out}");
}
