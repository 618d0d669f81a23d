//! The true camera against the metrology that measures it: FVC centroid and position accuracy
//! in both worlds, on the module (the figures BENCHMARKS.md "Two worlds" quotes; run with
//! `cargo test -p tessera-twin --release --lib camera::tests -- --nocapture` to print them).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use tessera_geometry::Layout;
use tessera_metrology::pipeline::{MeasureConfig, MeasureRequest, RobotStatus, measure};
use tessera_metrology::scene::{SceneConfig, fiducial_points, random_scene};
use tessera_metrology::turbulence::{Turbulence, TurbulenceField};
use tessera_metrology::{Camera, Image};

use super::*;

/// Accuracy of one camera over several scenes and exposures.
#[derive(Debug, Clone, Copy)]
struct Accuracy {
    /// RMS per axis of fitted spot centre minus the true pixel position of the fibre, um on
    /// the focal plane (the spot measurement alone).
    centroid_um: f64,
    /// RMS per axis of measured focal-plane position minus the true fibre position, um (the
    /// whole FVC: centroid, air, lens, drift, fiducials).
    position_um: f64,
    /// Worst 2-D position error, um.
    worst_um: f64,
    /// Robots measured of those asked for.
    measured: usize,
    asked: usize,
}

/// The module camera as the loop builds it (`FvcModel::covering_layout`).
fn module_camera(layout: &Layout, flux: f64) -> Camera {
    let mut c = Camera::covering(layout.outer_radius_mm() + 10.0);
    c.exposure.fibre_flux_e_per_s = flux;
    c.exposure.fiducial_flux_e_per_s = 4.0 * flux;
    c
}

/// Render through the model (ideal world) or the true camera; the true pixel positions too.
fn render(
    model: &Camera,
    truth: Option<&TrueCamera>,
    fibres: &[[f64; 2]],
    fiducials: &[[f64; 2]],
    seed: u64,
) -> (Image, Vec<[f64; 2]>) {
    match truth {
        Some(t) => {
            let (px, _) = t.pixel_positions(fibres, fiducials, seed).unwrap();
            (t.expose(fibres, fiducials, seed).unwrap(), px)
        }
        None => {
            let field = TurbulenceField::new(&Turbulence::default(), seed).unwrap();
            let (f, d) = (field.displace(fibres), field.displace(fiducials));
            let pr = model.optics.projector();
            let px = f.iter().map(|p| pr.focal_to_pixel(*p)).collect();
            (model.render(&f, &d, seed).unwrap(), px)
        }
    }
}

fn accuracy(flux: f64, truth: Option<TrueCameraConfig>, seeds: std::ops::Range<u64>) -> Accuracy {
    let layout = Layout::preset("module").unwrap();
    let model = module_camera(&layout, flux);
    let scale_um = model.optics.pixel_scale_mm * 1e3;
    let (mut c2, mut p2, mut nc, mut np, mut worst) = (0.0, 0.0, 0.0, 0.0, 0.0f64);
    let (mut measured, mut asked) = (0, 0);
    for seed in seeds {
        let camera =
            truth.map(|cfg| TrueCamera::new(&model, cfg, Turbulence::default(), seed).unwrap());
        let scene = random_scene(&layout, &SceneConfig::default(), seed).unwrap();
        let fibres = scene.lit_fibres_mm();
        let request =
            MeasureRequest::from_layout(&layout, Some(&scene.truth), Some(&scene.commanded))
                .unwrap();
        for k in 0..3 {
            let exposure = seed.wrapping_mul(1000) + k;
            let (image, px) = render(
                &model,
                camera.as_ref(),
                &fibres,
                &fiducial_points(&layout),
                exposure,
            );
            let m = measure(&image, &model, &request, &MeasureConfig::default()).unwrap();
            asked += m.robots.len();
            for r in &m.robots {
                if r.status != RobotStatus::Measured {
                    continue;
                }
                measured += 1;
                let (Some(p), Some(s)) = (r.position_mm, r.spot) else {
                    continue;
                };
                let t = scene.truth[r.robot];
                let e = [(p[0] - t.x_mm) * 1e3, (p[1] - t.y_mm) * 1e3];
                p2 += e[0] * e[0] + e[1] * e[1];
                np += 2.0;
                worst = worst.max(e[0].hypot(e[1]));
                let c = m.spots[s].spot.position_px;
                let q = px[r.robot];
                c2 += ((c[0] - q[0]) * scale_um).powi(2) + ((c[1] - q[1]) * scale_um).powi(2);
                nc += 2.0;
            }
        }
    }
    Accuracy {
        centroid_um: (c2 / nc).sqrt(),
        position_um: (p2 / np).sqrt(),
        worst_um: worst,
        measured,
        asked,
    }
}

fn adversarial() -> TrueCameraConfig {
    TrueCameraConfig::adversarial(3.0, 4.0)
}

/// Ideal against adversarial at the adversarial world's flux (10,000 e-/s) and the ideal
/// world's (100,000), one image each (no turbulence fit): the true camera costs little
/// centroid accuracy once the measurement masks the dead column, and position accuracy
/// through the fiducials' errors, the lens and the air. Bounds on both sides, around the
/// figures of BENCHMARKS.md "Two worlds" (scenes 1-3, 3 exposures each, 63 fibres).
#[test]
fn fvc_accuracy_through_the_true_camera() {
    for (flux, ideal_c, adv_c, ideal_p, adv_p) in [
        // measured: ideal 3.40 / 5.10 um, adversarial 3.47 / 5.74 um (centroid / position)
        (10_000.0, (3.0, 3.8), (3.0, 4.0), (4.5, 5.7), (5.2, 6.4)),
        // measured: ideal 0.91 / 3.81 um, adversarial 0.91 / 4.62 um
        (100_000.0, (0.75, 1.1), (0.75, 1.2), (3.3, 4.3), (4.1, 5.2)),
    ] {
        let i = accuracy(flux, None, 1..4);
        let a = accuracy(flux, Some(adversarial()), 1..4);
        println!("flux {flux}: ideal {i:?}\n             adversarial {a:?}");
        for (what, v, (lo, hi)) in [
            ("ideal centroid", i.centroid_um, ideal_c),
            ("adversarial centroid", a.centroid_um, adv_c),
            ("ideal position", i.position_um, ideal_p),
            ("adversarial position", a.position_um, adv_p),
        ] {
            assert!(
                (lo..=hi).contains(&v),
                "flux {flux}: {what} {v:.2} um outside {lo}-{hi}"
            );
        }
        assert!(
            a.position_um > i.position_um + 0.3,
            "the true camera must cost position accuracy: {} vs {} um",
            a.position_um,
            i.position_um
        );
        assert_eq!(i.measured, i.asked, "ideal: every fibre measured");
        // A fibre centred on the dead column can lose its spot (the measurement masks it).
        assert!(
            a.measured * 100 >= a.asked * 98,
            "adversarial: {} of {}",
            a.measured,
            a.asked
        );
        assert!(
            i.worst_um < 30.0 && a.worst_um < 40.0,
            "worst {} / {} um",
            i.worst_um,
            a.worst_um
        );
    }
}

/// What each source costs the FVC alone (no loop), at 10,000 e-/s: printed for BENCHMARKS.md.
#[test]
#[ignore = "slow: FVC accuracy with each true-camera source removed in turn, ~60 s"]
fn fvc_accuracy_per_error_source() {
    let all = accuracy(10_000.0, Some(adversarial()), 1..6);
    println!("adversarial, all sources: {all:?}");
    for s in CameraSource::ALL {
        let a = accuracy(10_000.0, Some(adversarial().without(s, 3.0)), 1..6);
        println!("without {s}: {a:?}");
    }
    let i = accuracy(10_000.0, None, 1..6);
    println!("ideal: {i:?}");
}

#[test]
fn the_camera_without_every_source_renders_the_models_geometry() {
    let layout = Layout::preset("module").unwrap();
    let model = module_camera(&layout, 10_000.0);
    let mut cfg = adversarial();
    for s in CameraSource::ALL {
        cfg = cfg.without(s, 3.0);
    }
    let t = TrueCamera::new(&model, cfg, Turbulence::off(), 1).unwrap();
    let fibres = [[1.0, 2.0], [-10.0, 5.0]];
    let (px, fid) = t
        .pixel_positions(&fibres, &fiducial_points(&layout), 7)
        .unwrap();
    let pr = model.optics.projector();
    for (p, q) in fibres.iter().zip(&px) {
        let e = pr.focal_to_pixel(*p);
        assert!((e[0] - q[0]).abs() < 1e-9 && (e[1] - q[1]).abs() < 1e-9);
    }
    for (p, q) in fiducial_points(&layout).iter().zip(&fid) {
        let e = pr.focal_to_pixel(*p);
        assert!((e[0] - q[0]).abs() < 1e-9 && (e[1] - q[1]).abs() < 1e-9);
    }
    assert!(t.chip().dead_columns().is_empty());
    assert!(
        "distortion,spot"
            .split(',')
            .all(|s| s.parse::<CameraSource>().is_ok())
    );
    assert!("lens".parse::<CameraSource>().is_err());
}

#[test]
fn the_true_fiducials_are_a_few_um_off_and_stay_put() {
    let layout = Layout::preset("module").unwrap();
    let t = TrueCamera::new(
        &module_camera(&layout, 10_000.0),
        adversarial(),
        Turbulence::default(),
        3,
    )
    .unwrap();
    let mut acc = 0.0;
    for i in 0..300 {
        let p = [i as f64, -(i as f64)];
        let q = t.true_fiducial(i, p);
        assert_eq!(q, t.true_fiducial(i, p));
        acc += ((q[0] - p[0]) * 1e3).powi(2) + ((q[1] - p[1]) * 1e3).powi(2);
    }
    let rms = (acc / 600.0).sqrt();
    assert!((rms - 3.0).abs() < 0.4, "{rms} um per axis");
}
