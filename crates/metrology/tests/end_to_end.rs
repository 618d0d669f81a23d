//! End to end on synthetic images with known truth: render the true fibre positions through a
//! camera that drifted from its nominal model, measure with the nominal model, compare.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{ideal, nominal_camera, rms, true_camera};
use tessera_geometry::{Layout, Point2};
use tessera_metrology::pipeline::{MeasureConfig, MeasureRequest, RobotStatus, measure};
use tessera_metrology::scene::{SceneConfig, fiducial_points, random_scene};

struct Outcome {
    err_um: Vec<f64>,
    pulls: Vec<f64>,
    sigma_um: Vec<f64>,
    missing: usize,
    far: usize,
    ik_um: Vec<f64>,
    fiducial_rms_um: f64,
    model: String,
}

fn run(layout: &Layout, seed: u64, defects: bool) -> Outcome {
    let nominal = nominal_camera(layout);
    let truth_cam = if defects {
        true_camera(&nominal)
    } else {
        ideal(true_camera(&nominal))
    };
    let scene = random_scene(layout, &SceneConfig::default(), seed).unwrap();
    let image = truth_cam
        .render(&scene.lit_fibres_mm(), &fiducial_points(layout), seed)
        .unwrap();
    let request =
        MeasureRequest::from_layout(layout, Some(&scene.targets), Some(&scene.commanded)).unwrap();
    let m = measure(&image, &nominal, &request, &MeasureConfig::default()).unwrap();
    let mut out = Outcome {
        err_um: Vec::new(),
        pulls: Vec::new(),
        sigma_um: Vec::new(),
        missing: m.count(RobotStatus::Missing),
        far: m.count(RobotStatus::FarFromExpected),
        ik_um: Vec::new(),
        fiducial_rms_um: m.fiducials.fit.rms_mm * 1e3,
        model: m.fiducials.fit.model.clone(),
    };
    for r in &m.robots {
        let Some(p) = r.position_mm else { continue };
        let t = scene.truth[r.robot];
        let s = r.sigma_mm.unwrap();
        for (e, axis_sigma) in [(p[0] - t.x_mm, s), (p[1] - t.y_mm, s)] {
            out.err_um.push(e * 1e3);
            out.pulls.push(e / axis_sigma);
        }
        out.sigma_um.push(s * 1e3);
        if let Some(j) = r.joint_angles {
            let back = layout.robots[r.robot].calibration.forward(j);
            out.ik_um.push(back.distance(Point2::new(p[0], p[1])) * 1e3);
        }
    }
    out
}

#[test]
fn segment_positions_come_back_at_the_noise_floor() {
    let layout = Layout::preset("segment").unwrap();
    let o = run(&layout, 42, false);
    assert_eq!(
        o.missing + o.far,
        0,
        "every lit robot is found where expected"
    );
    let err = rms(&o.err_um);
    let pull = rms(&o.pulls);
    let sigma = rms(&o.sigma_um);
    eprintln!(
        "segment: per-axis error {err:.2} um, predicted {sigma:.2} um, pull rms {pull:.3}, fiducial rms {:.2} um, model {}",
        o.fiducial_rms_um, o.model
    );
    // noise floor: the predicted per-axis sigma (centroid CRB + transform), ~2-3 um
    assert!(sigma > 1.0 && sigma < 4.0, "{sigma}");
    assert!(
        (0.8..1.25).contains(&pull),
        "error / predicted sigma = {pull}"
    );
    assert!(err < 4.0, "{err} um");
    let worst_ik = o.ik_um.iter().copied().fold(0.0, f64::max);
    assert_eq!(o.ik_um.len(), layout.robots.len());
    assert!(worst_ik < 25.0, "forward(inverse(p)) off by {worst_ik} um");
}

#[test]
fn defects_do_not_disturb_the_measurement() {
    let layout = Layout::preset("segment").unwrap();
    let o = run(&layout, 7, true);
    assert_eq!(o.missing + o.far, 0);
    let pull = rms(&o.pulls);
    assert!((0.8..1.3).contains(&pull), "{pull}");
}

/// The full WST focal plane (32,004 robots, 1,524 fiducials, 38 Mpx). Slow in debug builds:
/// `cargo test -p tessera-metrology --release --test end_to_end -- --ignored`.
#[test]
#[ignore = "slow: a 38 Mpx WST image; .ci/run runs it with the suite"]
fn wst_positions_come_back_at_the_noise_floor() {
    let layout = Layout::preset("wst").unwrap();
    let o = run(&layout, 3, true);
    let err = rms(&o.err_um);
    let pull = rms(&o.pulls);
    eprintln!(
        "wst: per-axis error {err:.2} um, pull rms {pull:.3}, missing {}, far {}, fiducial rms {:.2} um, model {}",
        o.missing, o.far, o.fiducial_rms_um, o.model
    );
    assert!(
        o.missing + o.far <= 3,
        "{} missing {} far",
        o.missing,
        o.far
    );
    assert!((0.8..1.3).contains(&pull), "{pull}");
    assert!(err < 4.0);
}
