//! The host on the digital twin (the real firmware in every MCU on motor, gear, sensing and bus
//! physics): commissioning, the closed loop, correction-move accuracy, collision reports.
//!
//! `cargo test -p tessera-host --test twin_loop` (about a minute on the 2-core sandbox); the
//! full-segment run: `cargo test -p tessera-host --release --test twin_loop --
//! --ignored`.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::time::Duration;

use tessera_geometry::{JointAngles, Layout, Point2};
use tessera_host::engine::{EngineConfig, EventKind};
use tessera_host::fleet::FocalPlane;
use tessera_host::fleet::commission::CommissionConfig;
use tessera_host::reconfig::{
    CorrectionConfig, FvcModel, Quiet, ReconfigConfig, TwinFvc, correct, reconfigure, targets,
};
use tessera_host::twin::{TwinConfig, TwinFocalPlane};
use tessera_planner::{Plan, PlanRequest, PlannerConfig, WireGrid, plan};

fn twin(layout: &Layout, seed: u64) -> (TwinFocalPlane, FocalPlane) {
    let tw = TwinFocalPlane::new(
        layout,
        &TwinConfig {
            seed,
            ..TwinConfig::default()
        },
    )
    .unwrap();
    let fp = tw.focal_plane(layout.clone(), EngineConfig::default());
    (tw, fp)
}

/// The main job with the twin's camera (`camera_seed` draws its noise), printing the report.
fn reconfigure_on_twin(
    tw: &TwinFocalPlane,
    fp: &mut FocalPlane,
    layout: &Layout,
    targets: &[Option<Point2>],
    camera_seed: u64,
) -> tessera_host::reconfig::ReconfigReport {
    let mut fvc = TwinFvc {
        plane: tw.plane.clone(),
        camera: FvcModel::covering_layout(layout, camera_seed),
    };
    let out = reconfigure(
        fp,
        &mut fvc,
        targets,
        &ReconfigConfig::default(),
        &mut Quiet,
    )
    .unwrap();
    println!("{}", out.text());
    out
}

/// The main job on a twin module, with a robot that has died and a target no robot reaches:
/// commissioning (backlash compensation, sequenced datum), blind move, two corrections.
#[test]
fn a_module_reconfigures_on_the_twin_around_a_dead_robot_and_an_unreachable_target() {
    let layout = Layout::preset("module").unwrap();
    let (tw, mut fp) = twin(&layout, 3);
    let dead = 20;
    {
        let mut p = tessera_host::transport::twin::lock(&tw.plane);
        let now_us = p.now_ns() / 1000;
        let (board, i) = p.board_of(dead).unwrap();
        board.mcus[i].power_off(now_us);
    }
    let rep = fp.commission(&CommissionConfig {
        backlash_deg: Some(tw.nominal_backlash_deg),
        ..CommissionConfig::default()
    });
    let f = rep.failures();
    // The dead robot, and its neighbours' beta datums are held (its arm could be anywhere).
    assert!(
        f.iter()
            .any(|(r, _, why)| *r == dead && why.contains("no reply")),
        "{f:?}"
    );
    let nb = layout.neighbours().robots[dead].clone();
    assert!(
        f.iter().all(|(r, _, _)| *r == dead || nb.contains(r)),
        "{f:?}"
    );
    assert_eq!(rep.ok_count(), 63 - 1 - nb.len());
    // Every other robot now knows where it is: firmware and twin agree to the datum's error.
    let pos = fp.positions();
    let truth = tw.with_oracle(|o| o.joints_deg());
    for r in (0..63).filter(|r| *r != dead && !nb.contains(r)) {
        let j = pos[&r].as_ref().unwrap();
        assert!(
            (j.alpha_deg - truth[r][0]).abs() < 0.1 && (j.beta_deg - truth[r][1]).abs() < 0.1,
            "robot {r}: firmware {j:?}, twin {:?}",
            truth[r]
        );
    }
    // The neighbours without a beta datum do not know where their arms are: they hold, and so
    // do their own neighbours. The unreachable target goes to a robot clear of all that.
    let ring2: Vec<usize> = nb
        .iter()
        .flat_map(|&n| layout.neighbours().robots[n].clone())
        .chain(nb.iter().copied())
        .collect();
    let far = (0..63)
        .rev()
        .find(|r| *r != dead && !ring2.contains(r))
        .unwrap();
    let mut t = targets::random_targets(&layout, 5);
    t[far] = Some(layout.robots[far].calibration.centre_mm + Point2::new(4.0, 0.0));
    let out = reconfigure_on_twin(&tw, &mut fp, &layout, &t, 9);
    let stage = |r: usize| {
        out.failures
            .iter()
            .find(|f| f.robot == r)
            .map(|f| f.stage.clone())
    };
    assert_eq!(stage(dead).as_deref(), Some("position"));
    assert_eq!(stage(far).as_deref(), Some("target"));
    let blind = out.iterations[0].truth.unwrap();
    let last = out.final_accuracy().unwrap();
    assert!(blind.rms_um > 20.0 && blind.within < 0.1, "{blind:?}");
    // A module has only its 3 fiducials to pin each image's turbulence (BENCHMARKS.md): the
    // loop ends at a few um, most fibres within 5 um.
    assert!(last.rms_um < 6.0 && last.within > 0.6, "{last:?}");
    assert!(last.count >= 63 - 2 - ring2.len(), "{last:?}");
    // The estimate knows it is not perfect, but is far better than one raw image.
    let it = out.iterations.last().unwrap();
    assert!(it.measurement.unwrap().rms_um < it.raw_measurement.unwrap().rms_um);
}

fn run(fp: &mut FocalPlane, p: &Plan, slot: u8) {
    let grid = WireGrid::default();
    let ups: Vec<_> = p
        .trajectories
        .iter()
        .filter(|t| !t.alpha.waypoints.is_empty() || !t.beta.waypoints.is_empty())
        .map(|t| {
            (
                t.robot,
                tessera_host::fleet::trajectory::upload_of(t, slot, &grid).unwrap(),
            )
        })
        .collect();
    let (res, _) = fp.upload(&ups);
    let ok: Vec<usize> = res.iter().filter(|x| x.1.is_ok()).map(|x| *x.0).collect();
    assert_eq!(ok.len(), ups.len());
    let st = fp.arm_and_start(&ok, slot);
    assert!(st.values().all(Result::is_ok), "{st:?}");
    let idle = fp.wait_idle(Duration::from_secs_f64(p.duration_s() + 3.0));
    assert!(idle.values().all(Result::is_ok));
}

/// Per-axis RMS error (um) of three 30 um correction moves after a blind move: the true fibre
/// displacement on the twin against the displacement the host's nominal model commanded.
///
/// The robots are commissioned (backlash compensation, datum), as in the loop: the datum puts
/// the firmware's joint frame on the joint. Declaring the true joints instead
/// (`TwinFocalPlane::declare_true_positions`) leaves the frame half the gear's play off (the
/// joint sits on a flank once a move has taken up the play), which near the folded pose
/// alone moves a fibre by up to 3 um on such a correction.
fn correction_error_um(cfg: &CorrectionConfig) -> Vec<f64> {
    let layout = Layout::preset("module").unwrap();
    let (tw, mut fp) = twin(&layout, 4);
    let rep = fp.commission(&CommissionConfig {
        backlash_deg: Some(tw.nominal_backlash_deg),
        ..CommissionConfig::default()
    });
    assert_eq!(rep.ok_count(), layout.robots.len(), "{:?}", rep.failures());
    let n = layout.robots.len();
    let current: Vec<JointAngles> = (0..n)
        .map(|r| *fp.positions()[&r].as_ref().unwrap())
        .collect();
    let t = targets::random_targets(&layout, 7);
    let ins = &layout.instrument;
    let jt: Vec<Option<JointAngles>> = (0..n)
        .map(|r| {
            let c = layout.robots[r].calibration;
            t[r].and_then(|p| {
                c.inverse(p, &ins.joint_ranges, ins.elbow, Some(current[r].alpha_deg))
                    .ok()
            })
        })
        .collect();
    let req = PlanRequest {
        current,
        targets: jt,
        disabled: vec![false; n],
    };
    let blind = plan(&layout, &req, &PlannerConfig::default())
        .unwrap()
        .plan
        .quantize(&WireGrid::default());
    run(&mut fp, &blind, 0);
    let mut current = blind.final_poses();
    let mut last_dir: Vec<[f64; 2]> = blind
        .trajectories
        .iter()
        .map(correct::last_directions)
        .collect();
    let mut out = Vec::new();
    for k in 1..4 {
        let before = tw.with_oracle(|o| o.fibre_xy_mm());
        let mut moves = Vec::new();
        let mut want = Vec::new();
        for (r, j) in current.iter().enumerate() {
            let c = layout.robots[r].calibration;
            let th = (r as f64 * 2.4 + k as f64).sin() * std::f64::consts::PI;
            let d = Point2::new(0.03 * th.cos(), 0.03 * th.sin());
            let p = c.forward(*j);
            if let Ok(j1) = correct::corrected_joints(&layout, r, *j, p, p + d, 1.0) {
                moves.push((r, j1));
                want.push((r, d));
            }
        }
        let (cp, held) = correct::correction_plan(
            &layout,
            &current,
            &moves,
            &mut last_dir,
            &vec![false; n],
            cfg,
        );
        run(&mut fp, &cp, k as u8);
        let after = tw.with_oracle(|o| o.fibre_xy_mm());
        let (mut e2, mut m) = (0.0, 0);
        for (r, d) in want.iter().filter(|w| !held.contains(&w.0)) {
            let moved = [after[*r][0] - before[*r][0], after[*r][1] - before[*r][1]];
            e2 += (moved[0] - d.x_mm).powi(2) + (moved[1] - d.y_mm).powi(2);
            m += 1;
        }
        out.push((e2 / (2.0 * m as f64)).sqrt() * 1e3);
        current = cp.final_poses();
    }
    out
}

/// 30 um correction moves on the twin land within the host's nominal model's own error of
/// what it commanded (per axis, RMS; seed 4: 0.86, 0.31, 0.31 um). The first correction also
/// carries the change of the rotors' rest lag from the end of the blind move (its trajectories
/// end at speed) to the end of a slow final approach (~0.03 deg at the joint, ~0.8 um); the
/// later ones start and end the same way and are left with the calibration error alone (20 um
/// centres, 10 um arms, 0.5 deg zeros: ~0.3 um on a 30 um move). Without the hold at the
/// overshoot of reversed approaches ([`CorrectionConfig::reversal_dwell_s`]) the firmware's
/// backlash compensation is still ramping when the move turns back, the joint is left in the
/// gear's play and every correction is ~1.1 um off.
#[test]
fn correction_moves_land_on_the_model_to_its_calibration_error() {
    let err = correction_error_um(&CorrectionConfig::default());
    println!("per-axis move error of three 30 um corrections: {err:.3?} um");
    assert!(err[0] < 1.2, "{err:?}");
    assert!(err[1..].iter().all(|e| *e < 0.45), "{err:?}");
}

/// A robot driven into its neighbour's arm on the twin: the contact blocks it, its firmware
/// detects the pole slips, brakes and reports the collision with the current it saw.
#[test]
fn a_blocked_arm_is_braked_and_reported_with_its_current() {
    let layout = Layout::preset("module").unwrap();
    let (tw, mut fp) = twin(&layout, 5);
    fp.set_backlash_compensation(tw.nominal_backlash_deg);
    tw.declare_true_positions(&mut fp);
    let a = 31;
    let b = layout.neighbours().robots[a][0];
    let ca = layout.robots[a].calibration.centre_mm;
    let cb = layout.robots[b].calibration.centre_mm;
    let dir = (cb - ca).angle_deg().rem_euclid(360.0);
    let alpha = |d: f64| d.rem_euclid(360.0);
    // B extends toward A; A points its folded arm away, then turns toward B folded.
    let _ = fp.goto(&[
        (b, JointAngles::new(alpha(dir + 180.0), 0.0)),
        (a, JointAngles::new(alpha(dir + 180.0), 170.0)),
    ]);
    fp.wait_idle(Duration::from_secs(15));
    let _ = fp.goto(&[(a, JointAngles::new(alpha(dir), 170.0))]);
    fp.wait_idle(Duration::from_secs(15));
    for e in &mut fp.fleet.segments {
        e.take_events();
    }
    // A unfolds straight into B's arm.
    let _ = fp.goto(&[(a, JointAngles::new(alpha(dir), 0.0))]);
    let idle = fp.wait_idle(Duration::from_secs(15));
    assert!(idle.values().all(Result::is_ok));
    let events: Vec<_> = fp
        .fleet
        .segments
        .iter_mut()
        .flat_map(|e| e.take_events())
        .collect();
    let hit = events
        .iter()
        .find_map(|e| match e.kind {
            EventKind::Collision { current_ma, .. } if e.robot == fp.robot_ref(a) => {
                Some(current_ma)
            }
            _ => None,
        })
        .unwrap_or_else(|| panic!("no collision report from robot {a}: {events:?}"));
    // The DC-link current of a 150 mA drive is tens of mA (BENCHMARKS.md, "Sensing").
    assert!(hit > 10 && hit < 500, "reported {hit} mA");
    let st = fp.status();
    let flags = st[&a].as_ref().unwrap().flags;
    assert!(
        flags.contains(tessera_protocol::Status::COLLISION_BETA),
        "{flags}"
    );
    // Braked where it was blocked, short of the commanded full extension, and the firmware
    // says so.
    let j = tw.with_oracle(|o| o.joints_deg())[a];
    assert!(j[1] > 3.0, "beta {:.1} deg", j[1]);
    let fw = fp.positions()[&a].as_ref().unwrap().beta_deg;
    assert!(
        (fw - j[1]).abs() < 5.0,
        "firmware {fw:.1} deg, twin {:.1} deg",
        j[1]
    );
}

/// A full segment (756 robots) on the twin: `cargo test -p tessera-host --release --test
/// twin_loop -- --ignored`.
#[test]
#[ignore = "slow: .ci/run runs it with the suite"]
fn a_segment_reconfigures_on_the_twin() {
    let layout = Layout::preset("segment").unwrap();
    let (tw, mut fp) = twin(&layout, 1);
    let rep = fp.commission(&CommissionConfig {
        backlash_deg: Some(tw.nominal_backlash_deg),
        ..CommissionConfig::default()
    });
    assert_eq!(rep.ok_count(), 756, "{:?}", rep.failures());
    let t = targets::random_targets(&layout, 7);
    let out = reconfigure_on_twin(&tw, &mut fp, &layout, &t, 1);
    let last = out.final_accuracy().unwrap();
    assert!(last.within > 0.95 && last.p90_um < 5.0, "{last:?}");
}
