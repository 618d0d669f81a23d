//! `tessera calibrate --truth`: each fitted parameter against the digital twin's truth, read
//! through its oracle for the report (the campaign and the fit never see it).

use tessera_calibration::RobotFit;
use tessera_host::calibrate::{CampaignReport, RobotOutcome};
use tessera_host::twin::TwinFocalPlane;

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt()
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// Prints the RMS (and mean) error of each parameter over the fitted robots; the gear play
/// against the twin's true play, the gear scale against nominal / true gear ratio, and the
/// whole model's prediction of where each fibre is now.
pub(crate) fn print(tw: &TwinFocalPlane, rep: &CampaignReport, compensation: &[[f64; 2]]) {
    let nominal = tessera_twin::BoardConfig::default().axes;
    let (truth, parts, play, fibres) = tw.with_oracle(|o| {
        (
            o.calibrations(),
            o.axis_params(),
            o.backlash_deg(),
            o.fibre_xy_mm(),
        )
    });
    let mut centre = Vec::new();
    let mut arm = Vec::new();
    let mut backlash = [Vec::new(), Vec::new()];
    let mut scale = [Vec::new(), Vec::new()];
    let mut now = Vec::new();
    for (r, o) in rep.robots.iter().enumerate() {
        let RobotOutcome::Fitted(f) = o else { continue };
        let RobotFit { model: m, .. } = f.as_ref();
        let t = truth[r];
        centre.push((m.centre_mm[0] - t.centre_mm.x_mm) * 1e3);
        centre.push((m.centre_mm[1] - t.centre_mm.y_mm) * 1e3);
        arm.push((m.alpha_arm_mm - t.alpha_arm_mm) * 1e3);
        arm.push((m.beta_arm_mm - t.beta_arm_mm) * 1e3);
        for k in 0..2 {
            let fitted = compensation[r][k] - m.positive_offset_deg[k];
            backlash[k].push(fitted - play[r][k]);
            scale[k].push((m.gear_scale[k] - nominal[k].gear.ratio / parts[r][k].gear.ratio) * 1e6);
        }
        if let (Some((_, obs)), Some(p)) = (rep.observations[r].last(), fibres.get(r)) {
            let q = m.fibre_mm(obs.commanded, obs.positive);
            now.push((q[0] - p[0]).hypot(q[1] - p[1]) * 1e3);
        }
    }
    println!(
        "truth (twin oracle), RMS over {} robots: centre {:.2} um per axis, arms {:.2} um, play \
         alpha {:.3} deg (mean {:+.3}) beta {:.3} deg (mean {:+.3}), gear scale alpha {:.0} ppm \
         beta {:.0} ppm; the fitted model puts each fibre {:.2} um RMS from where it truly is now",
        centre.len() / 2,
        rms(&centre),
        rms(&arm),
        rms(&backlash[0]),
        mean(&backlash[0]),
        rms(&backlash[1]),
        mean(&backlash[1]),
        rms(&scale[0]),
        rms(&scale[1]),
        rms(&now)
    );
}
