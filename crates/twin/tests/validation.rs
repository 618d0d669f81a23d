//! Validation against the paper's figures ("Performance Analysis"). The quick checks run by
//! default; the long ones are ignored (`cargo test -p tessera-twin --release -- --ignored`).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use tessera_geometry::{JointAngles, Point2, RobotCalibration};
use tessera_protocol::msg::types::{Axes, AxisSel, ConfigKey};
use tessera_protocol::{JointAngle, Request};
use tessera_twin::BoardConfig;
use tessera_twin::scenario::Bench;

fn fibre(j: [f64; 2]) -> Point2 {
    RobotCalibration::nominal(Point2::new(0.0, 0.0), 1.8, 1.8).forward(JointAngles::new(j[0], j[1]))
}

/// Moves every robot of a board to `targets` (firmware angles) and returns, per robot, the
/// distance between the fibre where the firmware believes it is and where it truly is, um.
/// 21 deterministic joint targets (alpha 20-340 deg, beta 10-170 deg) for board `seed`.
fn board_targets(seed: u64) -> Vec<[f64; 2]> {
    (0..21)
        .map(|p| {
            let h = (seed * 7919 + p as u64 * 104_729) % 1000;
            [
                20.0 + 320.0 * h as f64 / 1000.0,
                10.0 + 160.0 * ((h * 37) % 1000) as f64 / 1000.0,
            ]
        })
        .collect()
}

fn end_effector_errors(b: &mut Bench, targets: &[[f64; 2]]) -> Vec<f64> {
    for (p, t) in targets.iter().enumerate() {
        let u = |d: f64| Some(JointAngle((d * 2000.0).round() as i32));
        b.ok(
            p,
            Request::GoToAbsolute {
                alpha: u(t[0]),
                beta: u(t[1]),
            },
        )
        .unwrap();
    }
    b.advance_ticks(2000 * 12);
    (0..21)
        .map(|p| {
            let m = b.board().mcu(p).unwrap();
            let fw = [
                f64::from(m.fw.axes[0].position) / 2000.0,
                f64::from(m.fw.axes[1].position) / 2000.0,
            ];
            fibre(fw).distance(fibre(m.joints_deg())) * 1000.0
        })
        .collect()
}

/// Monte Carlo of the uncalibrated rotor offset: each robot's true alpha_hs0 is uniform in
/// +/- 40 deg electrical around the firmware's estimate (paper), the gear has no backlash (to
/// isolate the offset, as the paper's analysis does), the firmware is told the true joint
/// angles, then every robot goes to random targets across the workspace.
fn uncalibrated_monte_carlo(seeds: std::ops::Range<u64>) -> Vec<f64> {
    uncalibrated_monte_carlo_in(seeds, BoardConfig::default())
}

/// As [`uncalibrated_monte_carlo`], on boards built from `base` (its spread draws each robot's
/// parts).
fn uncalibrated_monte_carlo_in(seeds: std::ops::Range<u64>, base: BoardConfig) -> Vec<f64> {
    let mut errors = Vec::new();
    for seed in seeds {
        let mut cfg = base.clone();
        for a in &mut cfg.axes {
            a.gear.backlash_deg = 0.0;
        }
        let mut b = Bench::uniform(cfg, 180.0, 90.0, seed).unwrap();
        b.declare_true_positions(1000).unwrap();
        let targets = board_targets(seed);
        errors.extend(end_effector_errors(&mut b, &targets));
    }
    errors
}

#[test]
fn uncalibrated_rotor_offset_gives_errors_of_a_few_microns() {
    let mut e = uncalibrated_monte_carlo(0..2);
    e.sort_by(f64::total_cmp);
    let max = e[e.len() - 1];
    let median = e[e.len() / 2];
    eprintln!(
        "uncalibrated end-effector error: median {median:.2} um, max {max:.2} um over {} moves",
        e.len()
    );
    // Paper: worst case 5-13 um across the workspace.
    assert!(max > 5.0 && max < 13.0, "worst case {max:.2} um");
    assert!(median > 1.0, "median {median:.2} um");
}

#[test]
#[ignore = "slow: .ci/run runs it with the suite"]
fn uncalibrated_monte_carlo_over_ten_boards() {
    let mut e = uncalibrated_monte_carlo(0..10);
    e.sort_by(f64::total_cmp);
    let p95 = e[e.len() * 95 / 100];
    eprintln!(
        "uncalibrated: median {:.2} um, p95 {p95:.2} um, max {:.2} um over {} moves",
        e[e.len() / 2],
        e[e.len() - 1],
        e.len()
    );
    assert!(e[e.len() - 1] < 13.0 && p95 > 4.0);
}

/// Datums both axes of every robot of a board at once and waits until every datum has ended.
fn datum_board(b: &mut Bench) {
    for p in 0..21 {
        b.ok(p, Request::Datum { axes: Axes::Both }).unwrap();
    }
    // 370 deg at 30 deg/s is the longest a datum can run.
    for _ in 0..2000 * 14 {
        if !b.datum_running() {
            break;
        }
        b.advance_ticks(10);
    }
    // Let the back-off moves end.
    b.advance_ticks(1000);
}

/// No hard stop within the datum's travel (a broken stop, or an arm that is not where it is
/// believed): the sweep runs its 370 deg, the datum fails, the fault is reported, and the axis
/// keeps its old frame (not datumed).
#[test]
fn a_datum_without_a_stop_fails_and_reports() {
    let mut cfg = BoardConfig::default();
    cfg.axes[0].joint.stop_min_deg = -1000.0;
    let mut b = Bench::uniform(cfg, 10.0, 90.0, 5).unwrap();
    let t = b.datum(0, 0, 20.0).unwrap();
    let m = b.board().mcu(0).unwrap();
    assert!(!t.found);
    let a = &m.fw.axes[0];
    assert!(a.datum_failed && !a.datumed);
    assert_eq!(
        m.fw.last_fault,
        tessera_protocol::msg::types::FaultKind::DatumFailed as u8
    );
    // It swept the whole travel (plus the retreat): ~360 deg below the start.
    assert!(
        m.joints_deg()[0] < 10.0 - 355.0,
        "joint {}",
        m.joints_deg()[0]
    );
}

/// A datum started with the arm already against its stop (the retreat takes it away first, so
/// the detector is ready before the stop is met again) finds the same zero as one started
/// further away: every robot of a board, both axes, from 0 deg.
#[test]
fn a_datum_started_against_the_stop_finds_it() {
    let mut cfg = BoardConfig::default();
    for a in &mut cfg.axes {
        a.gear.backlash_deg = 0.0;
    }
    let mut b = Bench::uniform(cfg, 0.0, 0.0, 3).unwrap();
    datum_board(&mut b);
    let mut worst = 0.0f64;
    for p in 0..21 {
        let m = b.board().mcu(p).unwrap();
        for (axis, lever_mm) in [(0, 3.6), (1, 1.8)] {
            let a = &m.fw.axes[axis];
            assert!(a.datumed && !a.datum_failed, "robot {p} axis {axis}");
            let err = (f64::from(a.position) / 2000.0 - m.joints_deg()[axis]).to_radians();
            worst = worst.max(err.abs() * lever_mm * 1000.0);
        }
    }
    eprintln!("datum from against the stop: worst joint-zero error at the tip {worst:.2} um");
    assert!(worst < 5.0, "{worst:.2} um");
}

/// Monte Carlo after calibration: the same +/-40 deg electrical spread of the true alpha_hs0
/// (no backlash, as above), but each robot datums both axes (from 10 deg above the stops,
/// with the sensing chain's noise and part spread) instead of being told its angles, then
/// goes to the same kind of random targets. Returns the end-effector errors, um.
fn calibrated_monte_carlo(seeds: std::ops::Range<u64>) -> Vec<f64> {
    let mut errors = Vec::new();
    for seed in seeds {
        let mut cfg = BoardConfig::default();
        for a in &mut cfg.axes {
            a.gear.backlash_deg = 0.0;
        }
        let mut b = Bench::uniform(cfg, 10.0, 10.0, seed).unwrap();
        datum_board(&mut b);
        for p in 0..21 {
            let m = b.board().mcu(p).unwrap();
            assert!(
                m.fw.axes.iter().all(|a| a.datumed && !a.datum_failed),
                "board {seed} robot {p}: datum not found"
            );
        }
        let targets = board_targets(seed);
        errors.extend(end_effector_errors(&mut b, &targets));
    }
    errors
}

/// With the gear's real backlash (1 deg) and the firmware's backlash compensation set to it,
/// the datum's frame holds for both approach directions: random targets reached after the
/// back-off (positive) and from further up (negative) are within the 5 um requirement.
#[test]
fn after_datum_with_backlash_compensation_both_directions_are_within_5_um() {
    let cfg = BoardConfig::default();
    let backlash = (cfg.axes[0].gear.backlash_deg * 2000.0).round() as i32;
    let mut b = Bench::uniform(cfg, 10.0, 10.0, 7).unwrap();
    for p in 0..21 {
        for axis in [AxisSel::Alpha, AxisSel::Beta] {
            b.ok(
                p,
                Request::ConfigWrite {
                    key: ConfigKey::Backlash,
                    axis,
                    value: backlash,
                },
            )
            .unwrap();
        }
    }
    datum_board(&mut b);
    // Up to the middle of the range (a positive approach), then to random targets.
    let up = end_effector_errors(&mut b, &[[200.0, 120.0]; 21]);
    let targets = board_targets(1);
    let mixed = end_effector_errors(&mut b, &targets);
    let worst = |e: &[f64]| e.iter().cloned().fold(0.0, f64::max);
    eprintln!(
        "backlash 1 deg, compensated: positive approach worst {:.2} um, random targets (either direction) worst {:.2} um",
        worst(&up),
        worst(&mixed)
    );
    assert!(worst(&up) < 5.0 && worst(&mixed) < 5.0);
}

#[test]
fn after_datum_the_end_effector_error_is_within_5_um() {
    let mut e = calibrated_monte_carlo(0..1);
    e.sort_by(f64::total_cmp);
    let max = e[e.len() - 1];
    eprintln!(
        "after datum: median {:.2} um, max {max:.2} um over {} moves",
        e[e.len() / 2],
        e.len()
    );
    // Paper: within the 5 um requirement after calibration.
    assert!(max < 5.0, "worst case {max:.2} um");
}

#[test]
#[ignore = "slow: .ci/run runs it with the suite"]
fn after_datum_monte_carlo_over_ten_boards() {
    let mut e = calibrated_monte_carlo(0..10);
    e.sort_by(f64::total_cmp);
    let p95 = e[e.len() * 95 / 100];
    eprintln!(
        "after datum: median {:.2} um, p95 {p95:.2} um, max {:.2} um over {} moves",
        e[e.len() / 2],
        e[e.len() - 1],
        e.len()
    );
    assert!(e[e.len() - 1] < 5.0);
}

/// Datum repeatability: `cycles` datums of alpha on positioner 0 with the default board (1 deg
/// of backlash, noise, part spread), each from a random start 0.5-30 deg above the stop (so
/// the approach, the backlash crossing and the electrical angle at the stop differ); after
/// each, the offset between the firmware's joint zero and the true stop, converted to the
/// fibre tip (3.6 mm lever, the worst case), measured 3 deg above the stop. Every datum must
/// find the stop.
fn datum_offsets(cycles: usize, seed: u64) -> Vec<f64> {
    datum_offsets_in(cycles, seed, BoardConfig::default())
}

/// As [`datum_offsets`], on a board built from `cfg`.
fn datum_offsets_in(cycles: usize, seed: u64, cfg: BoardConfig) -> Vec<f64> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut b = Bench::uniform(cfg, 3.0, 90.0, seed).unwrap();
    let mut out = Vec::new();
    for cycle in 0..cycles {
        // The first datum from the initial 3 deg (no move is allowed before a datum).
        let start: f64 = if cycle == 0 {
            3.0
        } else {
            rng.random_range(0.5..30.0)
        };
        if cycle > 0 {
            b.ok(
                0,
                Request::GoToAbsolute {
                    alpha: Some(JointAngle((start * 2000.0).round() as i32)),
                    beta: None,
                },
            )
            .unwrap();
            b.advance_ticks(2200);
        }
        let t = b.datum(0, 0, 45.0).unwrap();
        assert!(
            t.found,
            "cycle {cycle} from {start:.1} deg: datum not found"
        );
        // Measure 3 deg above the (believed) stop.
        b.ok(
            0,
            Request::GoToAbsolute {
                alpha: Some(JointAngle(6000)),
                beta: None,
            },
        )
        .unwrap();
        b.advance_ticks(1000);
        let m = b.board().mcu(0).unwrap();
        let fw_deg = f64::from(m.fw.axes[0].position) / 2000.0;
        out.push((fw_deg - m.joints_deg()[0]).to_radians() * 3.6 * 1000.0);
    }
    out
}

/// The zero is the stop, not an arbitrary point of the sweep: measured after a positive
/// approach, the offset is the gear's backlash (1 deg = 62.8 um at 3.6 mm: the datum presses
/// the gear's other flank, and the firmware's `backlash` compensation is 0 by default) plus
/// the load angle (~10 deg electrical = 1.9 um), within 5 um.
fn assert_at_the_stop(mean_um: f64) {
    let backlash_um = BoardConfig::default().axes[0]
        .gear
        .backlash_deg
        .to_radians()
        * 3600.0;
    assert!(
        (mean_um - backlash_um).abs() < 5.0,
        "mean offset {mean_um:.1} um, backlash {backlash_um:.1} um"
    );
}

fn spread_and_mean(o: &[f64]) -> (f64, f64) {
    let (lo, hi) = o
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), x| (a.min(*x), b.max(*x)));
    (hi - lo, o.iter().sum::<f64>() / o.len() as f64)
}

#[test]
fn ten_datum_cycles_find_the_stop_within_50_um() {
    let o = datum_offsets(10, 21);
    let (spread, mean) = spread_and_mean(&o);
    eprintln!("10 datum cycles: offset at the fibre mean {mean:.1} um, spread {spread:.2} um");
    // The requirement is <= 50 um; the measured spread is 0.2 um (BENCHMARKS.md). Bounded on
    // both sides near that figure: a spread of nothing would mean the sensing noise and the
    // varying approach no longer reach the datum, and one of several um a degraded detector.
    assert!(
        (0.05..=1.0).contains(&spread),
        "spread {spread:.2} um, measured 0.2 um (requirement <= 50 um)"
    );
    assert_at_the_stop(mean);
}

#[test]
#[ignore = "slow: .ci/run runs it with the suite"]
fn datum_repeatability_over_100_cycles_is_within_50_um() {
    let o = datum_offsets(100, 21);
    eprintln!(
        "datum offsets at the fibre, um: {:?}",
        o.iter()
            .map(|x| (x * 10.0).round() / 10.0)
            .collect::<Vec<_>>()
    );
    let (spread, mean) = spread_and_mean(&o);
    let sd = (o.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / o.len() as f64).sqrt();
    eprintln!(
        "100 datum cycles: offset at the fibre mean {mean:.1} um, sd {sd:.2} um, spread {spread:.2} um"
    );
    // Measured: spread 0.3 um, sd 0.06 um (BENCHMARKS.md); the requirement is <= 50 um.
    assert!(
        (0.1..=1.5).contains(&spread),
        "spread {spread:.2} um, measured 0.3 um (requirement <= 50 um)"
    );
    assert!(
        (0.02..=0.3).contains(&sd),
        "sd {sd:.2} um, measured 0.06 um"
    );
    assert_at_the_stop(mean);
}

/// The adversarial world's boards: every axis its own motor, gear ratio, drag, stops and
/// frictions (docs/twin.md, "Two worlds"), the firmware configured from nominal values.
fn adversarial_board() -> BoardConfig {
    BoardConfig {
        spread: tessera_twin::World::Adversarial.axis_spread(),
        ..BoardConfig::default()
    }
}

/// The uncalibrated rotor offset's end-effector error (paper: 5-13 um worst case) with every
/// robot its own part, side by side with the nominal figure above. The play is held at 0 as in
/// the nominal run (the paper's analysis isolates the offset).
#[test]
#[ignore = "slow: ten boards of the adversarial world, ~20 s"]
fn uncalibrated_error_across_the_spread() {
    let mut base = adversarial_board();
    base.spread.backlash_deg = tessera_twin::Tolerance::Exact;
    let mut e = uncalibrated_monte_carlo_in(0..10, base);
    e.sort_by(f64::total_cmp);
    let (median, p95, max) = (e[e.len() / 2], e[e.len() * 95 / 100], e[e.len() - 1]);
    eprintln!(
        "uncalibrated, adversarial: median {median:.2} um, p95 {p95:.2} um, max {max:.2} um over {} moves",
        e.len()
    );
    // Measured: median 3.07, p95 6.62, max 11.32 um (nominal parts: 2.8 / 6.5 / 9.7 um).
    assert!((2.0..4.5).contains(&median), "median {median:.2} um");
    assert!((7.0..16.0).contains(&max), "max {max:.2} um");
}

/// Datum repeatability with every robot its own part: 20 datums of alpha on positioner 0 of
/// each of 5 adversarial boards (5 different robots), each robot's spread of the zero at the
/// fibre tip. The requirement is <= 50 um (paper).
#[test]
#[ignore = "slow: 100 datums in the adversarial world, ~20 s"]
fn datum_repeatability_across_the_spread() {
    let mut worst: f64 = 0.0;
    let mut means = Vec::new();
    for seed in 1..=5 {
        let o = datum_offsets_in(20, seed, adversarial_board());
        let (spread, mean) = spread_and_mean(&o);
        eprintln!(
            "robot of board {seed}: 20 datums, mean offset {mean:.1} um, spread {spread:.2} um"
        );
        means.push(mean);
        worst = worst.max(spread);
    }
    eprintln!("adversarial datum repeatability: worst spread {worst:.2} um over 5 robots");
    // Measured: worst spread 0.28 um; each robot repeats its own zero, and the zeros differ by
    // the robots' plays (0.3-1.5 deg, 13.6-85.2 um at the tip), which the datum cannot see.
    assert!((0.1..=1.0).contains(&worst), "worst spread {worst:.2} um");
    let (range, _) = spread_and_mean(&means);
    assert!((20.0..100.0).contains(&range), "offsets {means:?} um");
}
