//! End-to-end planning scenarios, each checked by the independent verifier.
#![allow(clippy::expect_used, clippy::unwrap_used, clippy::panic)]

use tessera_geometry::{CalibrationSpread, InstrumentConfig, JointAngles, Layout};
use tessera_planner::{
    PhaseEngine, PlanRequest, PlannerConfig, RobotStatus, Strategy, VerifyConfig, count_on_target,
    plan, random_configuration, random_targets, verify,
};

fn run(
    layout: &Layout,
    seed: u64,
    disabled: Vec<bool>,
    cfg: &PlannerConfig,
) -> (f64, tessera_planner::PlanOutcome) {
    let current = random_configuration(layout, seed);
    let fixed: Vec<Option<JointAngles>> = disabled
        .iter()
        .zip(&current)
        .map(|(&d, &p)| d.then_some(p))
        .collect();
    let targets = random_targets(layout, seed + 1000, &fixed).targets;
    let req = PlanRequest {
        current: current.clone(),
        targets: targets.clone(),
        disabled: disabled.clone(),
    };
    let out = plan(layout, &req, cfg).expect("plan");
    let report = verify(
        layout,
        &out.plan,
        &current,
        &disabled,
        &VerifyConfig::default(),
    );
    assert!(
        report.is_clean(),
        "findings: {:?}",
        &report.findings[..report.findings.len().min(5)]
    );
    let on = count_on_target(&out.plan, &targets, 1e-3);
    assert_eq!(
        on,
        out.reached(),
        "planner's Reached count must match the verifier's"
    );
    assert!(out.stats.max_waypoints <= 50);
    (out.success_rate(), out)
}

#[test]
fn module_reaches_every_target() {
    let l = Layout::module(InstrumentConfig::tessera()).unwrap();
    for seed in 0..4 {
        let (s, out) = run(&l, seed, vec![false; 63], &PlannerConfig::default());
        assert!(s >= 0.98, "seed {seed}: success {s}");
        assert!(out.stats.motion_s < 10.0);
    }
}

#[test]
fn calibrated_segment_with_disabled_robots() {
    let mut l = Layout::segment(InstrumentConfig::tessera()).unwrap();
    l.perturb_calibration(5, &CalibrationSpread::default());
    let mut disabled = vec![false; l.robots.len()];
    for i in (0..l.robots.len()).step_by(97) {
        disabled[i] = true;
    }
    let (s, out) = run(&l, 11, disabled.clone(), &PlannerConfig::default());
    assert!(s >= 0.98, "success {s}");
    for (i, st) in out.status.iter().enumerate() {
        assert_eq!(disabled[i], *st == RobotStatus::Disabled);
    }
}

#[test]
fn small_correction_moves_go_direct() {
    let l = Layout::module(InstrumentConfig::tessera()).unwrap();
    let current = random_configuration(&l, 21);
    let targets: Vec<Option<JointAngles>> = current
        .iter()
        .map(|p| {
            Some(JointAngles::new(
                (p.alpha_deg + 0.05).min(360.0),
                (p.beta_deg - 0.03).max(0.0),
            ))
        })
        .collect();
    let req = PlanRequest {
        current: current.clone(),
        targets,
        disabled: vec![false; 63],
    };
    let out = plan(&l, &req, &PlannerConfig::default()).unwrap();
    assert!(out.stats.direct);
    assert_eq!(out.reached(), 63);
    assert!(out.stats.motion_s < 0.2, "{}", out.stats.motion_s);
}

#[test]
fn via_fold_strategy_and_sdss_geometry() {
    let cfg = PlannerConfig {
        strategy: Strategy::ViaFold,
        ..PlannerConfig::default()
    };
    let l = Layout::hexagon("sdss-small", InstrumentConfig::sdss_v(), 5).unwrap();
    let (s, out) = run(&l, 3, vec![false; l.robots.len()], &cfg);
    // SDSS-V arms reach past a neighbour's axis: its phases are simulated.
    assert!(out.stats.simulated);
    assert!(s >= 0.97, "success {s}");
}

/// The simulated engine on SDSS-V's geometry, several seeds (each plan verified inside `run`):
/// success within bounds, re-runs under variants of the rules never worse than without, and
/// (without re-runs and with 30 waypoints per axis, which leave it work) the end game and late
/// moves actually used.
#[test]
fn sdss_hexagon_simulated_engine() {
    let l = Layout::hexagon("sdss-6", InstrumentConfig::sdss_v(), 6).unwrap();
    let n = l.robots.len();
    let single = PlannerConfig {
        sim_runs: 0,
        ..PlannerConfig::default()
    };
    // Fewer waypoints leave more robots short in the simulation: the end game's work.
    let mut tight = single;
    tight.grid.max_waypoints_per_axis = 30;
    let (mut reached, mut reached_single, mut targeted, mut untangled) = (0, 0, 0, 0);
    for seed in 0..4 {
        let (_, out) = run(&l, 40 + seed, vec![false; n], &PlannerConfig::default());
        assert!(out.stats.simulated);
        reached += out.reached();
        targeted += out.targeted();
        let (_, one) = run(&l, 40 + seed, vec![false; n], &single);
        assert_eq!(one.targeted(), out.targeted());
        reached_single += one.reached();
        let (_, squeezed) = run(&l, 40 + seed, vec![false; n], &tight);
        untangled += squeezed.stats.untangled_robots + squeezed.stats.late_robots;
    }
    let s = reached as f64 / targeted as f64;
    assert!((0.99..=1.0).contains(&s), "success {s}");
    assert!(reached >= reached_single, "{reached} < {reached_single}");
    assert!(untangled > 0, "the end game never ran");
}

/// Both engines on both instruments give clean plans (the simulation also works for Tessera,
/// where `Auto` keeps the schedule because it is cheaper at WST scale).
#[test]
fn both_engines_on_both_instruments() {
    let layouts = [
        Layout::module(InstrumentConfig::tessera()).unwrap(),
        Layout::hexagon("sdss-4", InstrumentConfig::sdss_v(), 4).unwrap(),
    ];
    for l in &layouts {
        for engine in [PhaseEngine::Schedule, PhaseEngine::Simulate] {
            let cfg = PlannerConfig {
                engine,
                strategy: Strategy::ViaFold,
                ..PlannerConfig::default()
            };
            let (s, out) = run(l, 8, vec![false; l.robots.len()], &cfg);
            assert_eq!(out.stats.simulated, engine == PhaseEngine::Simulate);
            if l.instrument.name == "tessera" {
                assert!(s >= 0.98, "{} {engine:?}: success {s}", l.name);
            }
        }
    }
}

/// SDSS-V at full size (547 robots), several seeds: the goal, 99.9 % (BENCHMARKS.md:
/// 100 % on the benchmark's 16 seeds, 99.96 % on 16 others). `cargo test -p tessera-planner
/// --release -- --ignored`.
#[test]
#[ignore = "slow: .ci/run runs it with the suite"]
fn sdss_v_full_size() {
    let l = Layout::sdss_v().unwrap();
    let n = l.robots.len();
    let (mut reached, mut targeted) = (0, 0);
    for seed in 0..6 {
        let (_, out) = run(&l, 60 + seed, vec![false; n], &PlannerConfig::default());
        assert!(out.stats.max_waypoints <= 50);
        assert!(out.stats.motion_s < 15.0, "motion {}", out.stats.motion_s);
        reached += out.reached();
        targeted += out.targeted();
    }
    let s = reached as f64 / targeted as f64;
    assert!(s >= 0.999, "success {s}");
}

/// MUST and WST at full scale (slow in debug): `cargo test -p tessera-planner --release -- --ignored`.
#[test]
#[ignore = "slow: .ci/run runs it with the suite"]
fn must_and_wst_reach_999_per_mille() {
    for (l, seed) in [(Layout::must().unwrap(), 1), (Layout::wst().unwrap(), 2)] {
        let (s, out) = run(
            &l,
            seed,
            vec![false; l.robots.len()],
            &PlannerConfig::default(),
        );
        assert!(s >= 0.999, "{}: success {s}", l.name);
        assert!(
            out.stats.motion_s < 12.0,
            "{}: motion {}",
            l.name,
            out.stats.motion_s
        );
    }
}

/// Many seeds, disabled robots, perturbed calibration, both instruments: never an error, never
/// a verifier finding. `cargo test -p tessera-planner --release -- --ignored`.
#[test]
#[ignore = "slow: .ci/run runs it with the suite"]
fn many_seeds_never_collide() {
    let mut layouts = vec![
        Layout::segment(InstrumentConfig::tessera()).unwrap(),
        Layout::hexagon("sdss-7", InstrumentConfig::sdss_v(), 7).unwrap(),
    ];
    for (k, l) in layouts.iter_mut().enumerate() {
        l.perturb_calibration(k as u64 + 40, &CalibrationSpread::default());
    }
    for l in &layouts {
        let n = l.robots.len();
        for seed in 0..20u64 {
            let disabled: Vec<bool> = (0..n)
                .map(|i| (i as u64 * 7 + seed).is_multiple_of(53))
                .collect();
            let (s, out) = run(l, 500 + seed, disabled, &PlannerConfig::default());
            assert!(
                out.stats.repairs <= 1,
                "{} seed {seed}: {} repairs",
                l.name,
                out.stats.repairs
            );
            if l.instrument.name == "tessera" {
                assert!(s >= 0.99, "{} seed {seed}: success {s}", l.name);
            }
        }
    }
}
