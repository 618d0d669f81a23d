//! The calibration campaign on the digital twin's adversarial module (every robot its own
//! gear play, gear ratio, stops and geometry; the host knows the catalogue part only): the
//! fitted parameters against the twin's truth, read through its oracle.
//!
//! `cargo test -p tessera-host --test calibrate_twin -- --nocapture` prints the per-parameter
//! errors that BENCHMARKS.md ("Calibration") quotes.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use tessera_calibration::RobotFit;
use tessera_geometry::Layout;
use tessera_host::calibrate::{
    CampaignConfig, CampaignReport, CampaignRobots, QuietCampaign, RobotOutcome, run_campaign,
};
use tessera_host::engine::EngineConfig;
use tessera_host::fleet::FocalPlane;
use tessera_host::fleet::commission::CommissionConfig;
use tessera_host::reconfig::{FvcModel, TwinFvc};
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

#[test]
fn a_campaign_on_the_adversarial_module_learns_every_robot() {
    let (tw, _fp, out) = campaign(1);
    let fits: Vec<(usize, &RobotFit)> = out
        .robots
        .iter()
        .enumerate()
        .filter_map(|(r, o)| match o {
            RobotOutcome::Fitted(f) => Some((r, f.as_ref())),
            _ => None,
        })
        .collect();
    println!(
        "campaign: {} poses, {} images ({} refused), {} of 63 fitted, failures {:?}",
        out.steps.len(),
        out.images,
        out.failed_images.len(),
        fits.len(),
        out.failures()
    );
    let t = out.time;
    println!(
        "time: planning {:.1} s, upload {:.1} s, motion {:.1} s, FVC {:.1} s, processing {:.1} s, total {:.1} s",
        t.planning_s,
        t.upload_s,
        t.motion_s,
        t.fvc_s,
        t.processing_s,
        t.total_s()
    );
    let e = errors(&tw, &fits);
    let fit_rms: Vec<f64> = fits.iter().map(|(_, f)| f.rms_um).collect();
    println!(
        "fit error vs truth (RMS): centre {:.2} um, arms {:.2} um, backlash {:.3} deg, gear scale {:.0} ppm; fit residual {:.2} um RMS",
        rms(&e.centre_um),
        rms(&e.arm_um),
        rms(&e.backlash_deg),
        rms(&e.scale_ppm),
        rms(&fit_rms)
    );
    let nominal = tessera_twin::BoardConfig::default().axes;
    let (parts, play) = tw.with_oracle(|o| (o.axis_params(), o.backlash_deg()));
    for &(r, f) in fits.iter().take(12) {
        let m = &f.model;
        println!(
            "robot {r}: play a {:.3}+-{:.3} (true {:.3}) b {:.3}+-{:.3} (true {:.3}); scale a {:.6}+-{:.6} (true {:.6}) b {:.6}+-{:.6} (true {:.6})",
            COMPENSATION_DEG[0] - m.positive_offset_deg[0],
            f.sigma[8].unwrap_or(0.0),
            play[r][0],
            COMPENSATION_DEG[1] - m.positive_offset_deg[1],
            f.sigma[9].unwrap_or(0.0),
            play[r][1],
            m.gear_scale[0],
            f.sigma[6].unwrap_or(0.0),
            nominal[0].gear.ratio / parts[r][0].gear.ratio,
            m.gear_scale[1],
            f.sigma[7].unwrap_or(0.0),
            nominal[1].gear.ratio / parts[r][1].gear.ratio,
        );
    }
    assert_eq!(fits.len(), 63);
}
