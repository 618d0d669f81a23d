//! Bad input at every entry point of `tessera`, run through the built binary: each case names
//! its arguments, the exit status expected (2: refused by the option parser before anything
//! runs; 1: refused by the command) and a fragment of the message on standard error. No input
//! may make a command panic.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};

use common::{case, check, tessera, workdir};

#[test]
fn numeric_options_are_refused_outside_their_range() {
    let dir = workdir("numbers");
    #[rustfmt::skip]
    let cases = [
        // reconfigure
        case(&["reconfigure", "--exposures", "0"], 2, "0 is not a count of at least 1"),
        case(&["reconfigure", "--final-exposures", "0"], 2, "at least 1"),
        case(&["reconfigure", "--tolerance-um=-1"], 2, "-1 is negative"),
        case(&["reconfigure", "--tolerance-um", "nan"], 2, "not a finite number"),
        case(&["reconfigure", "--correct-above-um=-0.5"], 2, "negative"),
        case(&["reconfigure", "--fvc-time-s", "0"], 2, "not positive"),
        case(&["reconfigure", "--fvc-time-s=-2"], 2, "not positive"),
        case(&["reconfigure", "--fvc-time-s", "inf"], 2, "not a finite number"),
        case(&["reconfigure", "--turbulence-um=-4"], 2, "negative"),
        case(&["reconfigure", "--turbulence-corr-mm", "0"], 2, "not positive"),
        case(&["reconfigure", "--fibre-flux", "0"], 2, "not positive"),
        case(&["reconfigure", "--fit-rms-um=-1"], 2, "negative"),
        case(&["reconfigure", "--fit-corr-mm", "0"], 2, "not positive"),
        case(&["reconfigure", "--move-sigma-um", "NaN"], 2, "not a finite number"),
        case(&["reconfigure", "--corrections=-1"], 2, "invalid value"),
        case(&["reconfigure", "--exposures", "two"], 2, "`two` is not a whole number"),
        // the buses' simulated error sources (reconfigure, fleet, firmware update)
        case(&["reconfigure", "--error-rate", "2"], 2, "2 is not a probability"),
        case(&["reconfigure", "--bus", "sim", "--rx-drop-rate=-0.1"], 2, "not a probability"),
        case(&["fleet", "--error-rate", "2", "status"], 2, "not a probability"),
        case(&["fleet", "--error-rate", "1.5", "status"], 2, "must be in [0, 1]"),
        case(&["fleet", "--centre-tolerance-um=-20", "status"], 2, "negative"),
        case(&["fleet", "--arm-tolerance-um", "inf", "status"], 2, "not a finite"),
        case(&["fleet", "--zero-tolerance-deg=-1", "status"], 2, "negative"),
        case(&["fleet", "--alpha-hs0-elec-deg=-40", "status"], 2, "negative"),
        case(&["fleet", "--backlash-deg", "nan", "status"], 2, "not a finite"),
        case(&["fleet", "--backlash-comp-deg=-1", "status"], 2, "negative"),
        case(&["firmware", "update", "x.tsfw", "--error-rate", "2"], 2, "not a probability"),
        // bus-load
        case(&["bus-load", "--cycle-s", "0"], 2, "not positive"),
        case(&["bus-load", "--cycle-s=-40"], 2, "not positive"),
        case(&["bus-load", "--budget-fraction", "0"], 2, "must be in (0, 1]"),
        case(&["bus-load", "--budget-fraction", "1.5"], 2, "must be in (0, 1]"),
        case(&["bus-load", "--telemetry-hz=-1"], 2, "negative"),
        // twin
        case(&["twin", "datum", "--limit-s", "0"], 2, "not positive"),
        case(&["twin", "datum", "--choke-mh=-1"], 2, "negative"),
        case(&["twin", "datum", "--start-deg", "nan"], 2, "not a finite"),
        case(&["twin", "datum", "--datum-threshold-ma", "0"], 2, "DatumThresholdMa = 0 is out of range"),
        case(&["twin", "datum", "--datum-threshold-ma", "9000"], 2, "1 to 8000 (mA)"),
        case(&["twin", "datum", "--positioner", "21"], 1, "--positioner must be 0-20"),
        case(&["twin", "datum", "--preset", "nope"], 1, "nope"),
        case(&["twin", "power", "--seconds=-1"], 2, "not positive"),
        case(&["twin", "power", "--seconds", "1000"], 1, "(0, 60]"),
        case(&["twin", "bus", "--corrupt", "2"], 2, "not a probability"),
        case(&["twin", "bus", "--seconds", "0"], 2, "not positive"),
        case(&["twin", "bench", "--seconds", "0"], 2, "not positive"),
        case(&["twin", "bench", "--settle-ms=-5"], 2, "negative"),
        // fvc
        case(&["fvc", "render", "-o", "x.fits", "--dark-fraction", "2"], 2, "not a probability"),
        case(&["fvc", "render", "-o", "x.fits", "--fwhm-px", "0"], 2, "not positive"),
        case(&["fvc", "render", "-o", "x.fits", "--exposure-s=-1"], 2, "not positive"),
        case(&["fvc", "render", "-o", "x.fits", "--pixel-scale-mm", "0"], 2, "not positive"),
        case(&["fvc", "render", "-o", "x.fits", "--moffat-fraction", "1.5"], 2, "not a probability"),
        case(&["fvc", "render", "-o", "x.fits", "--read-noise-e=-3"], 2, "negative"),
        case(&["fvc", "render", "-o", "x.fits", "--rotation-deg", "nan"], 2, "not a finite"),
        case(&["fvc", "render", "-o", "x.fits", "--date-obs", "2026-13-45"], 2, "month 13 does not exist"),
        case(&["fvc", "render", "-o", "x.fits", "--date-obs", "2026-02-29"], 2, "day 29 does not exist"),
        case(&["fvc", "render", "-o", "x.fits", "--date-obs", "2026-01-01T25:00:00",], 2, "hour 25"),
        case(&["fvc", "render", "-o", "x.fits", "--date-obs", "yesterday"], 2, "ISO 8601"),
        case(&["fvc", "bench", "--repeat", "0"], 2, "at least 1"),
        case(&["fvc", "spots", "x.fits", "--gain", "0"], 2, "not positive"),
        case(&["fvc", "spots", "x.fits", "--bias=-1"], 2, "negative"),
        case(&["fvc", "spots", "x.fits", "--fwhm-px", "0"], 2, "not positive"),
        case(&["fvc", "spots", "x.fits", "--threshold-sigma", "0"], 2, "not positive"),
        case(&["fvc", "measure", "x.fits", "--gain=-2"], 2, "not positive"),
    ];
    check(&dir, &cases);
    // A negative number where one is meaningful is accepted by the parser.
    let ok = tessera(&dir, &["fvc", "camera", "--rotation-deg", "-2.5"]);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
}

#[test]
fn missing_and_malformed_files_are_errors_naming_the_file() {
    let dir = workdir("files");
    std::fs::write(dir.join("text.fits"), "this is not FITS").unwrap();
    std::fs::write(dir.join("bad.csv"), "robot,x_mm,y_mm\n0,abc,1\n").unwrap();
    std::fs::write(dir.join("far.csv"), "robot,x_mm,y_mm\n9999,0,0\n").unwrap();
    #[rustfmt::skip]
    let cases = [
        case(&["fvc", "measure", "missing.fits"], 1, "missing.fits"),
        case(&["fvc", "measure", "text.fits"], 1, "not a FITS file"),
        case(&["fvc", "spots", "missing.fits"], 1, "missing.fits"),
        case(&["fvc", "spots", "text.fits"], 1, "not a FITS file"),
        case(&["fvc", "render", "-o", "x.fits", "--positions", "bad.csv"], 1, "bad.csv:2"),
        case(&["fvc", "render", "-o", "x.fits", "--positions", "far.csv"], 1, "robot 9999 is not in the layout"),
        case(&["fvc", "render", "-o", "x.fits", "--layout", "nowhere"], 1, "nowhere"),
        case(&["fvc", "render", "-o", "x.fits", "--layout", "missing.json"], 1, "missing.json"),
        case(&["layout", "nowhere"], 1, "nowhere"),
        case(&["layout", "module", "--csv", "no/such/dir/x.csv"], 1, "no/such/dir/x.csv"),
        case(&["reconfigure", "--bus", "socketcan:can9"], 1, "Fiber View Camera"),
        case(&["fleet", "--bus", "nobus", "status"], 1, "unknown --bus `nobus`"),
        case(&["fleet", "--bus", "sim", "--layout", "segment", "play", "missing.json",], 1, "missing.json"),
        case(&["firmware", "update", "missing.tsfw", "--bus", "sim"], 1, "missing.tsfw"),
        case(&["protocol", "decode", "missing.log"], 1, "missing.log"),
    ];
    check(&dir, &cases);
}

/// A configuration value or a go-to the robots would refuse is refused before the buses open,
/// with the range the protocol declares (the firmware checks the same ranges).
#[test]
fn fleet_commands_are_checked_before_anything_is_sent() {
    let dir = workdir("robots");
    #[rustfmt::skip]
    let cases = [
        case(&["fleet", "--bus", "sim", "config", "MaxSpeed", "alpha", "0"], 1, "MaxSpeed = 0 is out of range: it must be 1 to 65500"),
        case(&["fleet", "--bus", "sim", "config", "BrownoutMv", "node", "5000"], 1, "1700 to 3600 (mV)"),
        case(&["fleet", "--bus", "sim", "config", "MaxSpeed", "node", "100"], 1, "MaxSpeed is a per-axis (alpha or beta) value"),
        case(&["fleet", "--bus", "sim", "config", "BrownoutMv", "alpha", "3000"], 1, "BrownoutMv is a node-wide (node) value"),
        case(&["fleet", "--bus", "sim", "config", "NoSuchKey", "alpha", "1"], 2, "unknown config key `NoSuchKey`"),
        case(&["fleet", "--bus", "sim", "config", "MaxSpeed", "alpha", "99999999999"], 2, "invalid value"),
        case(&["fleet", "--bus", "sim", "config", "MaxSpeed", "alpha", "fast"], 2, "invalid value"),
        case(&["fleet", "--bus", "sim", "goto", "5", "nan", "30"], 2, "`nan` is not a finite number"),
        case(&["fleet", "--bus", "sim", "goto", "5", "10", "inf"], 2, "`inf` is not a finite number"),
        case(&["fleet", "--bus", "sim", "goto", "5", "-10", "30"], 1, "alpha -10 deg: outside the joint range [0, 360] deg"),
        case(&["fleet", "--bus", "sim", "goto", "5", "10", "200"], 1, "outside the joint range"),
        case(&["fleet", "--bus", "sim", "goto", "99999", "10", "30"], 1, "robot 99999: the layout `module` has robots 0..63"),
        case(&["fleet", "--bus", "sim", "goto", "-1", "10", "30"], 2, "invalid value"),
    ];
    check(&dir, &cases);
}

/// A small FITS file: one 16-bit primary HDU with the given extra cards and pixels (ADU).
fn fits(width: usize, height: usize, cards: &[(&str, String)], pixels: &[u16]) -> Vec<u8> {
    let card = |k: &str, v: &str| format!("{k:<8}= {v:>20}").into_bytes();
    let mut header: Vec<Vec<u8>> = vec![
        card("SIMPLE", "T"),
        card("BITPIX", "16"),
        card("NAXIS", "2"),
        card("NAXIS1", &width.to_string()),
        card("NAXIS2", &height.to_string()),
        card("BZERO", "32768.0"),
    ];
    for (k, v) in cards {
        header.push(card(k, v));
    }
    header.push(b"END".to_vec());
    let mut out = Vec::new();
    for mut c in header {
        c.resize(80, b' ');
        out.extend_from_slice(&c);
    }
    out.resize(out.len().div_ceil(2880) * 2880, b' ');
    for &p in pixels {
        out.extend_from_slice(&((i32::from(p) - 32768) as i16).to_be_bytes());
    }
    out.resize(out.len().div_ceil(2880) * 2880, 0);
    out
}

/// 128 x 128 px: a bias of 1000 ADU with deterministic noise of a few ADU and three spots.
fn spot_pixels() -> Vec<u16> {
    let (w, h) = (128usize, 128usize);
    let mut state: u64 = 0x2545_f491_4f6c_dd1d;
    let spots = [(30.3, 40.7), (90.1, 85.4), (64.6, 20.2)];
    let mut px = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let noise = (state % 9) as f64 - 4.0;
            let light: f64 = spots
                .iter()
                .map(|(sx, sy)| {
                    let r2 = (x as f64 - sx).powi(2) + (y as f64 - sy).powi(2);
                    4000.0 * (-r2 / (2.0 * 1.3f64.powi(2))).exp()
                })
                .sum();
            px.push((1000.0 + noise + light).round() as u16);
        }
    }
    px
}

#[test]
fn fits_headers_are_checked_and_spots_need_their_noise_model() {
    let dir = workdir("fits");
    let px = spot_pixels();
    let gain = ("GAIN", "1.5".to_string());
    let pedestal = ("PEDESTAL", "1000.0".to_string());
    let write = |name: &str, cards: &[(&str, String)]| {
        std::fs::write(dir.join(name), fits(128, 128, cards, &px)).unwrap();
    };
    write("no_pedestal.fits", std::slice::from_ref(&gain));
    write("no_gain.fits", std::slice::from_ref(&pedestal));
    write("bare.fits", &[]);
    write("good.fits", &[gain.clone(), pedestal.clone()]);
    write(
        "gcount.fits",
        &[("GCOUNT", format!("{}", i64::MAX)), gain.clone()],
    );
    write(
        "date.fits",
        &[gain, pedestal, ("DATE-OBS", "'2026-02-30'".into())],
    );
    #[rustfmt::skip]
    let cases = [
        case(&["fvc", "spots", "no_pedestal.fits"], 1, "does not state the bias (PEDESTAL"),
        case(&["fvc", "spots", "no_gain.fits"], 1, "does not state the gain (GAIN"),
        case(&["fvc", "spots", "bare.fits"], 1, "PEDESTAL; give --bias ADU) nor the gain"),
        case(&["fvc", "spots", "gcount.fits", "--bias", "1000"], 1, "damaged"),
        case(&["fvc", "spots", "date.fits"], 1, "day 30 does not exist"),
        case(&["fvc", "measure", "no_pedestal.fits"], 1, "camera of another geometry"),
    ];
    check(&dir, &cases);
    // The same files with the missing values given: the three spots, where they were put.
    for (file, extra) in [
        ("no_pedestal.fits", &["--bias", "1000"][..]),
        ("bare.fits", &["--bias", "1000", "--gain", "1.5"][..]),
        ("good.fits", &[][..]),
    ] {
        let mut args = vec!["fvc", "spots", file];
        args.extend_from_slice(extra);
        let out = tessera(&dir, &args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{file}: {stderr}");
        let csv = String::from_utf8_lossy(&out.stdout);
        let rows: Vec<Vec<f64>> = csv
            .lines()
            .skip(1)
            .map(|l| {
                l.split(',')
                    .take(5)
                    .map(|v| v.parse().unwrap_or(f64::NAN))
                    .collect()
            })
            .filter(|r: &Vec<f64>| r.iter().all(|v| v.is_finite()))
            .collect();
        assert_eq!(rows.len(), 3, "{file}: {csv}");
        for (sx, sy) in [(30.3, 40.7), (90.1, 85.4), (64.6, 20.2)] {
            let r = rows
                .iter()
                .find(|r| (r[1] - sx).hypot(r[2] - sy) < 0.1)
                .unwrap_or_else(|| panic!("{file}: no spot at ({sx}, {sy}):\n{csv}"));
            // A bright spot on a few ADU of noise: hundredths of a pixel.
            assert!(
                r[3] > 0.0 && r[3] < 0.05 && r[4] > 0.0 && r[4] < 0.05,
                "{r:?}"
            );
        }
    }
}

/// Renders `layout` into `dir/name` with the given extra options; panics on failure.
fn render(dir: &Path, layout: &str, name: &str, extra: &[&str]) {
    let mut args = vec![
        "fvc",
        "render",
        "--layout",
        layout,
        "--no-defects",
        "-o",
        name,
    ];
    args.extend_from_slice(extra);
    let out = tessera(dir, &args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A layout JSON of `preset` whose fiducials `moved` picks lie 5 m away (so an image rendered
/// from it lacks them) while the file keeps the preset's name.
fn without_fiducials(dir: &Path, preset: &str, name: &str, moved: impl Fn(usize) -> bool) {
    let out = tessera(dir, &["layout", preset, "--json", "full.json"]);
    assert!(out.status.success());
    let text = std::fs::read_to_string(dir.join("full.json")).unwrap();
    let mut doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    for (k, f) in doc["fiducials"]
        .as_array_mut()
        .unwrap()
        .iter_mut()
        .enumerate()
    {
        if moved(k) {
            let x = &mut f["keepout"]["centre"]["x_mm"];
            *x = serde_json::json!(x.as_f64().unwrap() + 5000.0);
        }
    }
    std::fs::write(dir.join(name), doc.to_string()).unwrap();
}

#[test]
fn the_fvc_refuses_images_it_cannot_vouch_for() {
    let dir = workdir("fvc");
    without_fiducials(&dir, "segment", "none.json", |_| true);
    without_fiducials(&dir, "segment", "third.json", |k| k % 3 != 0);
    render(&dir, "none.json", "none.fits", &[]);
    render(&dir, "third.json", "third.fits", &[]);
    render(&dir, "module", "module.fits", &[]);
    render(&dir, "module", "fine.fits", &["--pixel-scale-mm", "0.1"]);
    #[rustfmt::skip]
    let cases = [
        case(&["fvc", "measure", "none.fits", "--layout", "segment"], 1, "too few fiducials: 0 of 36"),
        case(&["fvc", "measure", "third.fits", "--layout", "segment"], 1, "only 12 of the 36 fiducials"),
        case(&["fvc", "measure", "module.fits", "--layout", "segment"], 1, "rendered for layout 'module', not 'segment'"),
        case(&["fvc", "measure", "fine.fits", "--layout", "module"], 1, "camera of another geometry"),
    ];
    check(&dir, &cases);
    // The honest image measures: exit 0 and every robot measured.
    let out = tessera(
        &dir,
        &["fvc", "measure", "module.fits", "--layout", "module"],
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("robots 63: 63 measured"), "{stderr}");
}

/// `tessera ... | head -1`: the reader goes away after one line; the command must end without
/// a panic (killed by SIGPIPE, as any Unix filter, or exiting by itself).
fn closed_pipe(dir: &Path, args: &[&str]) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_tessera"))
        .args(args)
        .current_dir(dir)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let mut first = String::new();
    BufReader::new(stdout).read_line(&mut first).unwrap();
    assert!(!first.is_empty(), "tessera {}: no output", args.join(" "));
    // The reader is dropped here: later writes meet a closed pipe.
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !stderr.contains("panicked"),
        "tessera {}: {stderr}",
        args.join(" ")
    );
    #[cfg(unix)]
    {
        use std::os::unix::process::ExitStatusExt;
        assert!(
            out.status.success() || out.status.signal() == Some(13),
            "tessera {}: {:?} {stderr}",
            args.join(" "),
            out.status
        );
    }
}

#[test]
fn a_closed_stdout_ends_the_program_quietly() {
    let dir = workdir("pipe");
    closed_pipe(&dir, &["layout", "wst"]);
    closed_pipe(&dir, &["fleet", "--bus", "sim", "status", "--all"]);
    closed_pipe(&dir, &["protocol", "commands"]);
    closed_pipe(&dir, &["firmware", "layout"]);
    closed_pipe(&dir, &["bus-load"]);
}

#[test]
fn warnings_reach_standard_error_and_rust_log_is_read() {
    let dir = workdir("log");
    let out = Command::new(env!("CARGO_BIN_EXE_tessera"))
        .args(["bus-load", "--cycle-s", "40"])
        .current_dir(&dir)
        .env("RUST_LOG", "not a filter===")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains("RUST_LOG=`not a filter===` is not a filter"),
        "{stderr}"
    );
}

/// The typed parsers of the fleet, plan, update-model and firmware commands.
#[test]
fn numeric_options_of_the_other_commands() {
    let dir = workdir("others");
    #[rustfmt::skip]
    let cases = [
        case(&["fleet", "--bus", "sim", "play", "p.json", "--slot", "50"], 2, "slot 50 does not exist"),
        case(&["fleet", "--bus", "sim", "play", "p.json", "--slot=-1"], 2, "not a slot number (0-49)"),
        case(&["bench", "update-model", "--error-rate", "2"], 2, "not a probability"),
        case(&["bench", "update-model", "--error-rate", "nan"], 2, "not a finite number"),
        case(&["bench", "update-model", "--segments", "0"], 2, "at least 1"),
        case(&["bench", "update-model", "--nodes", "0"], 2, "at least 1"),
        case(&["bench", "update-model", "--nodes", "5000", "--model-only"], 1, "--nodes 5000 outside 1-756"),
        case(&["bench", "update-model", "--image-bytes", "0", "--model-only"], 1, "it must hold a 64-byte header and fit the 46656-byte slot"),
        case(&["plan", "bench", "--seeds", "0"], 2, "at least 1"),
        case(&["bench", "plan", "--seeds", "0"], 2, "at least 1"),
        case(&["plan", "--effort", "x"], 2, "invalid value"),
        case(&["firmware", "datum", "--stop-deg", "nan"], 2, "not a finite number"),
        case(&["firmware", "datum", "--stop-deg", "0"], 1, "--stop-deg 0 outside 0.5-360"),
        case(&["firmware", "datum", "--stop-deg", "1000"], 1, "outside 0.5-360"),
        case(&["firmware", "pack", "synthetic:10", "--version", "1.0", "-o", "a.tsfw"], 2, "version `1.0` is not major.minor.patch"),
        case(&["firmware", "pack", "synthetic:10", "--version", "300.0.0", "-o", "a.tsfw"], 2, "`300` is not a number 0-255"),
        case(&["firmware", "pack", "synthetic:10", "--version", "1.0.70000", "-o", "a.tsfw"], 2, "0-65535"),
        case(&["firmware", "pack", "synthetic:10", "--version", "1.0.0", "--hardware-id", "zz", "-o", "a.tsfw"], 2, "not a 16-bit hexadecimal number"),
        case(&["firmware", "pack", "synthetic:10", "--version", "1.0.0", "--hardware-id", "0x10000", "-o", "a.tsfw"], 2, "not a 16-bit"),
        case(&["firmware", "pack", "synthetic:0", "--version", "1.0.0", "-o", "a.tsfw"], 1, "1 to 131072 bytes"),
        case(&["firmware", "pack", "synthetic:99999999999999", "--version", "1.0.0", "-o", "a.tsfw"], 1, "1 to 131072 bytes"),
        case(&["firmware", "pack", "synthetic:ten", "--version", "1.0.0", "-o", "a.tsfw"], 1, "not a whole number of bytes"),
        case(&["protocol", "frame-time", "02800010#01", "--bitrate", "0"], 1, "--bitrate must be positive"),
        case(&["slcan", "serve", "--poll-ms=-1"], 2, "invalid value"),
        case(&["db", "calibration", "diff", "1", "2", "--limit", "x"], 2, "invalid value"),
    ];
    check(&dir, &cases);
}
