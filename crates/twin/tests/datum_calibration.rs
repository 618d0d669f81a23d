//! The datum's lead (`DatumPeakLead`: field angle at the detected first pole slip minus the
//! rotor's angle at the unloaded stop) measured against the twin's true rotor offsets: the
//! firmware default must match the twin's calibration, and the slow test prints how the lead
//! moves with the motor, the stop, the supply, the speed and the noise (the table of
//! BENCHMARKS.md "Datum and collision detection: design figures").
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use tessera_protocol::Request;
use tessera_protocol::msg::types::{Axes, AxisSel, ConfigKey};
use tessera_twin::BoardConfig;
use tessera_twin::scenario::Bench;

fn wrap(d: f64) -> f64 {
    let x = d.rem_euclid(360.0);
    if x > 180.0 { x - 360.0 } else { x }
}

/// Leads of every datum (both axes of every robot, `boards` boards, from 12 deg), electrical
/// degrees, at `speed_deg_s` (0: the firmware's default), and the number of failed datums.
fn leads(cfg: &BoardConfig, boards: u64, speed_deg_s: f64) -> (Vec<f64>, usize) {
    let mut out = Vec::new();
    let mut failed = 0;
    for seed in 0..boards {
        let mut b = Bench::uniform(cfg.clone(), 12.0, 12.0, seed).unwrap();
        for p in 0..21 {
            if speed_deg_s > 0.0 {
                for axis in [AxisSel::Alpha, AxisSel::Beta] {
                    let value = (speed_deg_s * 100.0).round() as i32;
                    let key = ConfigKey::DatumSpeed;
                    b.ok(p, Request::ConfigWrite { key, axis, value }).unwrap();
                }
            }
            b.ok(p, Request::Datum { axes: Axes::Both }).unwrap();
        }
        for _ in 0..2000 * 16 {
            if !b.datum_running() {
                break;
            }
            b.advance_ticks(5);
        }
        for p in 0..21 {
            let m = b.board().mcu(p).unwrap();
            for axis in 0..2 {
                let a = &m.fw.axes[axis];
                if !a.datumed {
                    failed += 1;
                    continue;
                }
                let configured = f64::from(m.fw.config.axes[axis].datum_peak_lead_deg);
                let detected = f64::from(a.hs0.to_deg()) - configured;
                let truth = m.axes[axis].electrical_offset_rad.to_degrees();
                out.push(wrap(truth - detected));
            }
        }
    }
    (out, failed)
}

fn mean_sd(x: &[f64]) -> (f64, f64) {
    let n = x.len().max(1) as f64;
    let mean = x.iter().sum::<f64>() / n;
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

/// The twin without backlash (its true offset is defined with the gear centred).
fn no_backlash() -> BoardConfig {
    let mut c = BoardConfig::default();
    for a in &mut c.axes {
        a.gear.backlash_deg = 0.0;
    }
    c
}

#[test]
fn the_default_lead_is_the_twins_calibration() {
    let (l, failed) = leads(&no_backlash(), 1, 0.0);
    let (mean, sd) = mean_sd(&l);
    let default = f64::from(tessera_firmware::config::AxisConfig::default().datum_peak_lead_deg);
    eprintln!("lead over 42 datums: {mean:.1} deg (sd {sd:.2}); firmware default {default}");
    assert_eq!(failed, 0);
    // 2 deg electrical = 0.006 deg of joint = 0.4 um at the tip.
    assert!(
        (mean - default).abs() < 2.0,
        "recalibrate DatumPeakLead: {mean:.1}"
    );
    assert!(sd < 1.5, "spread {sd:.2}");
}

#[test]
#[ignore = "slow: .ci/run runs it with the suite"]
fn how_the_lead_moves_with_the_conditions() {
    let base = no_backlash;
    let scaled = |f: &dyn Fn(&mut tessera_twin::params::AxisParams)| {
        let mut c = base();
        for a in &mut c.axes {
            f(a);
        }
        c
    };
    let mut rows: Vec<(String, BoardConfig, f64)> = vec![
        ("orbray, default speed".into(), base(), 0.0),
        ("datum at 10 deg/s".into(), base(), 10.0),
        ("datum at 60 deg/s".into(), base(), 60.0),
        ("datum at 120 deg/s".into(), base(), 120.0),
        (
            "R +10 %".into(),
            scaled(&|a| a.motor.phase_resistance_ohm *= 1.1),
            0.0,
        ),
        (
            "R -10 %".into(),
            scaled(&|a| a.motor.phase_resistance_ohm *= 0.9),
            0.0,
        ),
        ("rail -5 %".into(), scaled(&|a| a.drive.rail_v *= 0.95), 0.0),
        (
            "friction x2".into(),
            scaled(&|a| {
                a.motor.friction_nm *= 2.0;
                a.gear.no_load_torque_nm *= 2.0;
            }),
            0.0,
        ),
        (
            "stop stiffness x2".into(),
            scaled(&|a| a.joint.stop_stiffness_nm_per_rad *= 2.0),
            0.0,
        ),
        (
            "stop stiffness x0.5".into(),
            scaled(&|a| a.joint.stop_stiffness_nm_per_rad *= 0.5),
            0.0,
        ),
    ];
    let mut maxon = BoardConfig {
        axes: tessera_twin::params::AxisParams::preset("maxon").unwrap(),
        ..BoardConfig::default()
    };
    for a in &mut maxon.axes {
        a.gear.backlash_deg = 0.0;
    }
    rows.push(("maxon preset".into(), maxon, 0.0));
    for n in [2.0, 3.0, 4.0, 5.0] {
        let mut c = base();
        c.sensing.adc_noise_lsb_rms = n;
        rows.push((format!("ADC noise {n} LSB"), c, 0.0));
    }
    let mut c = base();
    c.sensing.oversampling = 1;
    rows.push(("no oversampling".into(), c, 0.0));
    for (name, cfg, speed) in &rows {
        let (l, failed) = leads(cfg, 2, *speed);
        let (mean, sd) = mean_sd(&l);
        eprintln!(
            "lead, {name}: {mean:.1} deg electrical (sd {sd:.2}) over {} datums, {failed} failed",
            l.len()
        );
        assert_eq!(failed, 0, "{name}");
        // Every condition here is within the detector's reach: the spread stays small.
        assert!(sd < 3.0, "{name}: sd {sd:.2}");
    }
}

/// Joint-degree zero errors (firmware zero minus true zero) of every datum on `boards`
/// boards of `cfg`, with the firmware's default lead; and the failed datums.
fn zero_errors(cfg: &BoardConfig, boards: u64) -> (Vec<f64>, usize) {
    let (l, failed) = leads(cfg, boards, 0.0);
    let default = f64::from(tessera_firmware::config::AxisConfig::default().datum_peak_lead_deg);
    let ratio = tessera_twin::params::GearParams::orbray_337().ratio;
    (l.iter().map(|x| (x - default) / ratio).collect(), failed)
}

/// Absolute datum error across the manufacturing spread: every robot its own motor, gear,
/// stops and frictions (the adversarial world, without backlash so that the true zero is
/// defined), datumed with the firmware's one default lead, fitted on the nominal robot. The
/// error is the firmware's joint zero minus the true one: the lead's shift with each robot's
/// stop stiffness, load angle and friction, plus its stop's own angle (printed apart).
#[test]
fn across_the_spread_one_default_lead_leaves_a_per_robot_datum_error() {
    datum_error_across_the_spread(1);
}

/// The same over six boards (126 robots): the figure BENCHMARKS.md quotes.
#[test]
#[ignore = "slow: six boards of datums; .ci/run runs it with the suite"]
fn across_the_spread_on_six_boards() {
    datum_error_across_the_spread(6);
}

fn datum_error_across_the_spread(boards: u64) {
    let mut cfg = no_backlash();
    cfg.spread = tessera_twin::World::Adversarial.axis_spread();
    cfg.spread.backlash_deg = tessera_twin::Tolerance::Exact;
    let um = |deg: f64| deg.to_radians() * 3.6e3;
    let mut lead_only = cfg.clone();
    lead_only.spread.stop_angle_deg = tessera_twin::Tolerance::Exact;
    let mut all = None;
    for (name, c) in [("stops placed exactly", &lead_only), ("full spread", &cfg)] {
        let (joint, failed) = zero_errors(c, boards);
        let (mean, sd) = mean_sd(&joint);
        let worst = joint.iter().fold(0.0f64, |w, x| w.max(x.abs()));
        eprintln!(
            "adversarial datum zero error, {name}, over {} datums ({failed} failed): mean \
             {mean:.3} deg, sd {sd:.3} deg ({:.1} um at 3.6 mm), worst {worst:.3} deg ({:.1} um)",
            joint.len(),
            um(sd),
            um(worst)
        );
        all = Some((sd, worst, failed, joint.len()));
    }
    let (sd, worst, failed, n) = all.unwrap();
    // Bounded on both sides: the spread must show (the stops alone are +/- 0.2 deg), and the
    // datum must still find the stop (no robot a full pole pitch, 1/337 turn, off).
    assert!(sd > 0.02, "no spread: {sd:.3} deg");
    assert!(worst < 1.0, "a datum far off its stop: {worst:.3} deg");
    assert!(failed * 10 <= n + failed, "{failed} failed datums");
}
