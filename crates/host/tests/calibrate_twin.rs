//! The calibration campaign on the digital twin's adversarial module (every robot its own
//! gear play, gear ratio, stops and geometry; the host knows the catalogue part only): the
//! fitted parameters against the twin's truth, read through its oracle.
//!
//! `cargo test -p tessera-host --release --test calibrate_twin -- --include-ignored
//! --nocapture` prints the per-parameter errors and the loop's figures that BENCHMARKS.md
//! ("Calibration") quotes for seed 1.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use tessera_calibration::RobotFit;
use tessera_geometry::Layout;
use tessera_host::calibrate::{
    CampaignConfig, CampaignReport, CampaignRobots, QuietCampaign, RobotOutcome, run_campaign,
    write_backlash_compensation,
};
use tessera_host::engine::EngineConfig;
use tessera_host::fleet::FocalPlane;
use tessera_host::fleet::commission::CommissionConfig;
use tessera_host::reconfig::{FvcModel, Quiet, ReconfigConfig, TwinFvc, reconfigure, targets};
use tessera_host::twin::{TwinConfig, TwinFocalPlane};
use tessera_twin::World;

/// The catalogue compensation the campaign runs with (the gear preset's play).
const COMPENSATION_DEG: [f64; 2] = [1.0, 1.0];

fn campaign(seed: u64) -> (TwinFocalPlane, FocalPlane, CampaignReport) {
    let layout = Layout::preset("module").unwrap();
    let tw = TwinFocalPlane::new(
        &layout,
        &TwinConfig {
            seed,
            world: World::Adversarial,
            ..TwinConfig::default()
        },
    )
    .unwrap();
    let mut fp = tw.focal_plane(layout.clone(), EngineConfig::default());
    let rep = fp.commission(&CommissionConfig {
        backlash_deg: Some(COMPENSATION_DEG),
        ..CommissionConfig::default()
    });
    assert_eq!(rep.ok_count(), 63, "{:?}", rep.failures());
    let mut fvc = TwinFvc {
        plane: tw.plane.clone(),
        camera: FvcModel::for_world(&layout, seed ^ 0xCA1B, World::Adversarial),
    };
    let robots = CampaignRobots::all(63, COMPENSATION_DEG);
    let out = run_campaign(
        &mut fp,
        &mut fvc,
        &robots,
        &CampaignConfig::default(),
        &mut QuietCampaign,
    )
    .unwrap();
    (tw, fp, out)
}

fn fitted(out: &CampaignReport) -> Vec<(usize, &RobotFit)> {
    out.robots
        .iter()
        .enumerate()
        .filter_map(|(r, o)| match o {
            RobotOutcome::Fitted(f) => Some((r, f.as_ref())),
            _ => None,
        })
        .collect()
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt()
}

/// Per-parameter errors of the fits against the twin's truth (module docs).
struct Errors {
    centre_um: Vec<f64>,
    arm_um: Vec<f64>,
    backlash_deg: Vec<f64>,
    scale_ppm: Vec<f64>,
}

fn errors(tw: &TwinFocalPlane, fits: &[(usize, &RobotFit)]) -> Errors {
    let nominal = tessera_twin::BoardConfig::default().axes;
    let (truth, parts, play) =
        tw.with_oracle(|o| (o.calibrations(), o.axis_params(), o.backlash_deg()));
    let mut e = Errors {
        centre_um: Vec::new(),
        arm_um: Vec::new(),
        backlash_deg: Vec::new(),
        scale_ppm: Vec::new(),
    };
    for &(r, f) in fits {
        let t = truth[r];
        let m = &f.model;
        e.centre_um.push((m.centre_mm[0] - t.centre_mm.x_mm) * 1e3);
        e.centre_um.push((m.centre_mm[1] - t.centre_mm.y_mm) * 1e3);
        e.arm_um.push((m.alpha_arm_mm - t.alpha_arm_mm) * 1e3);
        e.arm_um.push((m.beta_arm_mm - t.beta_arm_mm) * 1e3);
        for k in 0..2 {
            let fitted = COMPENSATION_DEG[k] - m.positive_offset_deg[k];
            e.backlash_deg.push(fitted - play[r][k]);
            let scale = nominal[k].gear.ratio / parts[r][k].gear.ratio;
            e.scale_ppm.push((m.gear_scale[k] - scale) * 1e6);
        }
    }
    e
}

/// The twin of `seed` commissioned with each robot's compensation written before the datum
/// (as `tessera reconfigure --db` does).
fn recommission(seed: u64, compensation: &[(usize, [f64; 2])]) -> (TwinFocalPlane, FocalPlane) {
    let layout = Layout::preset("module").unwrap();
    let tw = TwinFocalPlane::new(
        &layout,
        &TwinConfig {
            seed,
            world: World::Adversarial,
            ..TwinConfig::default()
        },
    )
    .unwrap();
    let mut fp = tw.focal_plane(layout, EngineConfig::default());
    let w = write_backlash_compensation(&mut fp, compensation);
    assert!(w.values().all(Result::is_ok), "{w:?}");
    let rep = fp.commission(&CommissionConfig::default());
    assert_eq!(rep.ok_count(), 63, "{:?}", rep.failures());
    (tw, fp)
}

/// The campaign on seed 1, then the loop on the same twin with the learned calibration: the
/// figures BENCHMARKS.md ("Calibration") quotes for seed 1, bounded on both sides.
#[test]
#[ignore = "slow: a 36-pose campaign and a reconfiguration on the twin module, ~35 s"]
fn a_campaign_wins_back_the_adversarial_worlds_loss() {
    let seed = 1;
    let (tw, _fp, out) = campaign(seed);
    let fits: Vec<(usize, &RobotFit)> = fitted(&out);
    assert_eq!(fits.len(), 63, "{:?}", out.failures());
    assert_eq!((out.steps.len(), out.images), (36, 36));
    let e = errors(&tw, &fits);
    println!(
        "fit error vs truth (RMS): centre {:.2} um, arms {:.2} um, play {:.3} deg (mean {:+.3}), gear scale {:.0} ppm",
        rms(&e.centre_um),
        rms(&e.arm_um),
        rms(&e.backlash_deg),
        e.backlash_deg.iter().sum::<f64>() / e.backlash_deg.len() as f64,
        rms(&e.scale_ppm)
    );
    assert!((0.2..3.0).contains(&rms(&e.centre_um)), "centre");
    assert!((0.2..3.0).contains(&rms(&e.arm_um)), "arms");
    assert!((0.02..0.2).contains(&rms(&e.backlash_deg)), "play");
    assert!((20.0..250.0).contains(&rms(&e.scale_ppm)), "gear scale");
    drop(tw);
    // The learned calibration, as the database would hand it back.
    let cals: Vec<_> = fits
        .iter()
        .map(|(r, f)| (*r, tessera_calibration::to_calibration(f, COMPENSATION_DEG)))
        .collect();
    let play: Vec<(usize, [f64; 2])> = cals
        .iter()
        .map(|(r, c)| (*r, [c.value.alpha_backlash_deg, c.value.beta_backlash_deg]))
        .collect();
    let (tw, mut fp) = recommission(seed, &play);
    let layout = fp.layout.clone();
    let targets = targets::random_targets(&layout, seed);
    for (r, c) in &cals {
        fp.layout.robots[*r].calibration = c.geometry();
    }
    let cfg = ReconfigConfig {
        gear_scale: cals
            .iter()
            .map(|(_, c)| [c.value.alpha_gear_scale, c.value.beta_gear_scale])
            .collect(),
        ..ReconfigConfig::default()
    };
    let mut fvc = TwinFvc {
        plane: tw.plane.clone(),
        camera: FvcModel::for_world(&layout, seed ^ 0xF0C5, World::Adversarial),
    };
    let rep = reconfigure(&mut fp, &mut fvc, &targets, &cfg, &mut Quiet).unwrap();
    println!("{}", rep.text());
    let truth = |k: usize| rep.iterations[k].truth.unwrap();
    let (blind, c1, c2) = (truth(0), truth(1), truth(2));
    assert!(
        (2.5..7.0).contains(&blind.rms_um),
        "blind {:.2} um",
        blind.rms_um
    );
    assert!((0.50..0.95).contains(&c1.within), "after c1: {c1:?}");
    assert!((0.75..0.98).contains(&c2.within), "after c2: {c2:?}");
    assert!((2.0..6.0).contains(&c2.rms_um), "after c2: {c2:?}");
}
