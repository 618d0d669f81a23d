//! The closed loop on a simulated 63-robot module, end to end.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use tessera_geometry::{InstrumentConfig, Layout};
use tessera_host::Transport;
use tessera_host::engine::EngineConfig;
use tessera_host::fleet::FocalPlane;
use tessera_host::reconfig::{FvcModel, Quiet, ReconfigConfig, SimFvc, reconfigure, targets};
use tessera_host::sim::{SimConfig, SimFocalPlane};

fn run(
    cfg: SimConfig,
    seed: u64,
    tweak: impl FnOnce(&SimFocalPlane),
) -> tessera_host::reconfig::ReconfigReport {
    let layout = Layout::module(InstrumentConfig::tessera()).unwrap();
    let sim = SimFocalPlane::new(&layout, &cfg);
    tweak(&sim);
    let transports: Vec<Box<dyn Transport>> = sim
        .transports()
        .into_iter()
        .map(|t| Box::new(t) as Box<dyn Transport>)
        .collect();
    let mut fp = FocalPlane::new(layout.clone(), transports, EngineConfig::default());
    let mut fvc = SimFvc {
        plane: &sim,
        camera: FvcModel::covering_layout(&sim.truth, seed),
    };
    let t = targets::random_targets(&layout, seed);
    reconfigure(
        &mut fp,
        &mut fvc,
        &t,
        &ReconfigConfig::default(),
        &mut Quiet,
    )
    .unwrap()
}

#[test]
fn module_converges_within_two_corrections() {
    let rep = run(SimConfig::default(), 11, |_| {});
    println!("{}", rep.text());
    assert!(rep.iterations.len() >= 2);
    let blind = rep.iterations[0].truth.unwrap();
    let last = rep.final_accuracy().unwrap();
    // The blind move is tens of um off (calibration and datum errors); corrections bring it
    // to the noise floor of the FVC (centroids ~2.5 um, turbulence 3 um per axis).
    assert!(blind.rms_um > 10.0, "{blind:?}");
    assert!(
        last.rms_um < 0.5 * blind.rms_um && last.rms_um < 8.0,
        "{last:?}"
    );
    assert!(rep.failures.is_empty(), "{:?}", rep.failures);
    assert!(rep.total_s() < 40.0, "{}", rep.total_s());
}

fn run_layout(layout: Layout, seed: u64) -> tessera_host::reconfig::ReconfigReport {
    let sim = SimFocalPlane::new(&layout, &SimConfig::default());
    let transports: Vec<Box<dyn Transport>> = sim
        .transports()
        .into_iter()
        .map(|t| Box::new(t) as Box<dyn Transport>)
        .collect();
    let mut fp = FocalPlane::new(layout.clone(), transports, EngineConfig::default());
    let mut fvc = SimFvc {
        plane: &sim,
        camera: FvcModel::covering_layout(&sim.truth, seed),
    };
    let t = targets::random_targets(&layout, seed);
    reconfigure(
        &mut fp,
        &mut fvc,
        &t,
        &ReconfigConfig::default(),
        &mut Quiet,
    )
    .unwrap()
}

/// A full segment (756 robots): `cargo test -p tessera-host --release --test reconfigure -- --ignored`.
#[test]
#[ignore = "slow: a full segment; .ci/run runs it with the suite"]
fn full_segment_reconfigures() {
    let rep = run_layout(Layout::segment(InstrumentConfig::tessera()).unwrap(), 7);
    println!("{}", rep.text());
    assert!(
        rep.failures.len() < 20,
        "{:?}",
        &rep.failures[..rep.failures.len().min(5)]
    );
}

fn run_with(
    tweak: impl FnOnce(&SimFocalPlane),
    edit_targets: impl FnOnce(&mut Vec<Option<tessera_geometry::Point2>>, &Layout),
) -> tessera_host::reconfig::ReconfigReport {
    let layout = Layout::module(InstrumentConfig::tessera()).unwrap();
    let sim = SimFocalPlane::new(&layout, &SimConfig::default());
    tweak(&sim);
    let transports: Vec<Box<dyn Transport>> = sim
        .transports()
        .into_iter()
        .map(|t| Box::new(t) as Box<dyn Transport>)
        .collect();
    let mut fp = FocalPlane::new(layout.clone(), transports, EngineConfig::default());
    let mut fvc = SimFvc {
        plane: &sim,
        camera: FvcModel::covering_layout(&sim.truth, 5),
    };
    let mut t = targets::random_targets(&layout, 5);
    edit_targets(&mut t, &layout);
    reconfigure(
        &mut fp,
        &mut fvc,
        &t,
        &ReconfigConfig::default(),
        &mut Quiet,
    )
    .unwrap()
}

#[test]
fn an_unreachable_target_is_reported_and_the_rest_proceed() {
    let rep = run_with(
        |_| {},
        |t, l| {
            t[12] =
                Some(l.robots[12].calibration.centre_mm + tessera_geometry::Point2::new(4.0, 0.0));
        },
    );
    let f: Vec<_> = rep.failures.iter().filter(|f| f.robot == 12).collect();
    assert_eq!(f.len(), 1, "{:?}", rep.failures);
    assert_eq!(f[0].stage, "target");
    assert!(f[0].reason.contains("unreachable"), "{}", f[0].reason);
    assert!(rep.text().contains("robot 12"));
    let last = rep.iterations.last().unwrap();
    assert!(last.residuals.iter().all(|r| r.0 != 12));
    assert!(last.truth.unwrap().count >= 55);
}

#[test]
fn a_silent_robot_is_reported_and_the_rest_proceed() {
    let rep = run_with(
        |sim| {
            sim.with_robot(20, |n| n.mute = true);
        },
        |_, _| {},
    );
    let f: Vec<_> = rep.failures.iter().filter(|f| f.robot == 20).collect();
    assert_eq!(f.len(), 1, "{:?}", rep.failures);
    assert!(
        f[0].reason.contains("no reply") && f[0].reason.contains("s0.m0.b0.p20"),
        "{}",
        f[0].reason
    );
    // Its neighbours are held (its arm could be anywhere), the others converge.
    let held = rep.failures.iter().filter(|f| f.stage == "safety").count();
    assert!((1..=6).contains(&held), "{:?}", rep.failures);
    let last = rep.iterations.last().unwrap();
    assert!(last.truth.unwrap().count >= 61 - 1 - held);
}

#[test]
fn a_collision_brakes_the_robot_stops_its_neighbours_and_the_rest_proceed() {
    let layout = Layout::module(InstrumentConfig::tessera()).unwrap();
    let victim = 31;
    let neighbours = layout.neighbours().robots[victim].clone();
    let rep = run_with(
        |sim| {
            sim.with_robot(victim, |n| n.collision_after_s = Some(0.2));
        },
        |_, _| {},
    );
    let f: Vec<_> = rep.failures.iter().filter(|f| f.robot == victim).collect();
    assert_eq!(f.len(), 1, "{:?}", rep.failures);
    assert_eq!(f[0].stage, "move");
    assert!(
        f[0].reason.contains("collision on") && f[0].reason.contains("neighbours stopped"),
        "{}",
        f[0].reason
    );
    // Robots that are neither the victim nor its neighbours converge as usual.
    let last = rep.iterations.last().unwrap();
    let others: Vec<f64> = last
        .residuals
        .iter()
        .filter(|r| r.0 != victim && !neighbours.contains(&r.0))
        .map(|r| (r.2 - r.1).norm() * 1e3)
        .collect();
    assert!(others.len() > 40);
    let rms = (others.iter().map(|e| e * e).sum::<f64>() / others.len() as f64).sqrt();
    assert!(rms < 10.0, "{rms}");
}
