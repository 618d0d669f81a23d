//! Fits of synthetic robots: a known truth, the campaign's kind of pose pattern, Gaussian
//! measurement noise of the twin camera's size.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use tessera_geometry::{JointAngles, Point2, RobotCalibration};

use super::*;

fn prior() -> RobotModel {
    RobotModel::from_geometry(&RobotCalibration::nominal(Point2::new(6.2, -3.1), 1.8, 1.8))
}

/// A robot off its nominal calibration by the manufacturing tolerances, whose play (0.35 and
/// 1.25 deg) the catalogue compensation misses by 0.55 and -0.35 deg.
pub(crate) fn truth() -> RobotModel {
    RobotModel {
        centre_mm: [6.2 + 0.021, -3.1 - 0.015],
        alpha_arm_mm: 1.8 + 0.009,
        beta_arm_mm: 1.8 - 0.012,
        alpha_zero_deg: 0.45,
        beta_zero_deg: -0.62,
        gear_scale: [1.00015, 0.99985],
        positive_offset_deg: [0.55, -0.35],
    }
}

/// A triangle sweep of alpha (up then down) against a faster one of beta.
fn poses(n: usize) -> Vec<(JointAngles, [bool; 2])> {
    let mut out = Vec::new();
    let (mut a_prev, mut b_prev) = (1.0, 1.0);
    for k in 0..n {
        let t = k as f64 / n as f64;
        let a = 10.0 + 340.0 * (1.0 - (2.0 * t - 1.0).abs());
        let u = (k as f64 * 0.37).fract();
        let b = 20.0 + 150.0 * (1.0 - (2.0 * u - 1.0).abs());
        out.push((JointAngles::new(a, b), [a > a_prev, b > b_prev]));
        (a_prev, b_prev) = (a, b);
    }
    out
}

fn observe(truth: &RobotModel, n: usize, noise_um: f64, seed: u64) -> Vec<Observation> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let g = Normal::new(0.0, noise_um * 1e-3).unwrap();
    poses(n)
        .into_iter()
        .map(|(j, positive)| {
            let p = truth.fibre_mm(j, positive);
            Observation {
                commanded: j,
                positive,
                measured_mm: [p[0] + g.sample(&mut rng), p[1] + g.sample(&mut rng)],
                sigma_mm: 0.0011,
            }
        })
        .collect()
}

#[test]
fn noiseless_poses_give_the_truth() {
    let obs = observe(&truth(), 40, 0.0, 1);
    let cfg = FitConfig {
        gear_scale_prior_sigma: f64::INFINITY,
        ..FitConfig::default()
    };
    let f = fit_robot(&prior(), &obs, &cfg).unwrap();
    let (a, b) = (f.model.to_array(), truth().to_array());
    for i in 0..MODEL_PARAMS {
        assert!(
            (a[i] - b[i]).abs() < 1e-7,
            "{}: {} vs {}",
            PARAM_NAMES[i],
            a[i],
            b[i]
        );
    }
    assert!(f.rms_um < 1e-3);
    assert!(f.sigma.iter().all(Option::is_some));
}

#[test]
fn noisy_fit_is_within_its_uncertainties() {
    // 4 um of per-image noise (the turbulence), 40 poses, 20 robots: every parameter's error
    // against its own sigma has an RMS near 1 (the covariance is honest), and the positions
    // the fit predicts are ~1 um from the truth.
    let mut z2 = [0.0; MODEL_PARAMS];
    let (mut sq_um2, mut count) = (0.0, 0.0);
    let robots = 20;
    for seed in 0..robots {
        let obs = observe(&truth(), 40, 4.0, seed);
        let f = fit_robot(&prior(), &obs, &FitConfig::default()).unwrap();
        let (a, b) = (f.model.to_array(), truth().to_array());
        for i in 0..MODEL_PARAMS {
            let s = f.sigma[i].unwrap();
            z2[i] += ((a[i] - b[i]) / s).powi(2);
        }
        for (j, pos) in poses(37) {
            let p = f.model.fibre_mm(j, pos);
            let q = truth().fibre_mm(j, pos);
            sq_um2 += ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)) * 1e6;
            count += 1.0;
        }
        // 4 um per axis is 5.7 um per point, less what the 10 parameters absorb.
        assert!((3.5..7.0).contains(&f.rms_um), "rms {}", f.rms_um);
    }
    for i in 0..MODEL_PARAMS {
        let z = (z2[i] / robots as f64).sqrt();
        assert!((0.5..1.6).contains(&z), "{}: z RMS {z}", PARAM_NAMES[i]);
    }
    // 10 parameters from 40 points of 5.7 um: sqrt(10 / 40) * 5.7 = 2.8 um expected.
    let rms_um = (sq_um2 / count).sqrt();
    assert!(
        (1.5..4.0).contains(&rms_um),
        "prediction error {rms_um} um RMS"
    );
}

#[test]
fn the_gear_scale_prior_keeps_a_poorly_seen_scale_near_nominal() {
    // 10 um of noise: the beta scale alone would be known to ~2e-3; the prior holds it.
    let mut t = truth();
    t.gear_scale = [1.0, 1.0];
    let (mut with, mut without) = (0.0, 0.0);
    for seed in 0..10 {
        let obs = observe(&t, 40, 10.0, seed);
        let f = fit_robot(&prior(), &obs, &FitConfig::default()).unwrap();
        with += (f.model.gear_scale[1] - 1.0).powi(2);
        let free = FitConfig {
            gear_scale_prior_sigma: f64::INFINITY,
            ..FitConfig::default()
        };
        let g = fit_robot(&prior(), &obs, &free).unwrap();
        without += (g.model.gear_scale[1] - 1.0).powi(2);
    }
    let (with, without) = ((with / 10.0).sqrt(), (without / 10.0).sqrt());
    assert!(
        with < 3e-4 && without > 5e-4,
        "with {with}, without {without}"
    );
}

#[test]
fn outliers_are_rejected() {
    let mut obs = observe(&truth(), 40, 3.0, 7);
    obs[5].measured_mm[0] += 0.08;
    obs[22].measured_mm[1] -= 0.05;
    let f = fit_robot(&prior(), &obs, &FitConfig::default()).unwrap();
    assert!(
        f.rejected.contains(&5) && f.rejected.contains(&22),
        "{:?}",
        f.rejected
    );
    assert!(f.rejected.len() <= 3);
    let e = (f.model.centre_mm[0] - truth().centre_mm[0]).abs();
    assert!(e < 0.003, "centre error {e} mm");
}

#[test]
fn a_robot_the_model_does_not_describe_fails() {
    // Measurements of another robot's spot: the fit cannot explain them.
    let mut obs = observe(&truth(), 40, 3.0, 9);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let g = Normal::new(0.0, 0.5).unwrap();
    for o in &mut obs {
        o.measured_mm[0] += g.sample(&mut rng);
        o.measured_mm[1] += g.sample(&mut rng);
    }
    assert!(fit_robot(&prior(), &obs, &FitConfig::default()).is_err());
    let few = observe(&truth(), 5, 3.0, 9);
    assert!(matches!(
        fit_robot(&prior(), &few, &FitConfig::default()),
        Err(FitFailure::TooFewPoints { have: 5, .. })
    ));
}

#[test]
fn unobservable_parameters_are_held() {
    // Every pose approached negative on alpha: its offset cannot be seen and stays at the prior.
    let obs: Vec<Observation> = observe(&truth(), 40, 0.0, 1)
        .into_iter()
        .filter(|o| !o.positive[0])
        .collect();
    let f = fit_robot(&prior(), &obs, &FitConfig::default()).unwrap();
    assert_eq!(f.sigma[8], None);
    assert_eq!(f.model.positive_offset_deg[0], 0.0);
    assert!(f.sigma[9].is_some());
}

#[test]
fn database_rows_carry_the_play() {
    let obs = observe(&truth(), 40, 0.0, 1);
    let cfg = FitConfig {
        gear_scale_prior_sigma: f64::INFINITY,
        ..FitConfig::default()
    };
    let f = fit_robot(&prior(), &obs, &cfg).unwrap();
    let c = to_calibration(&f, [1.0, 1.0]);
    c.validate().unwrap();
    assert!((c.value.alpha_backlash_deg - 0.45).abs() < 1e-6);
    assert!((c.value.beta_backlash_deg - 1.35).abs() < 1e-6);
    assert!(c.sigma.alpha_backlash_deg.is_some() && c.sigma.alpha_datum_offset_deg.is_none());
    let back = model_of(&c, [1.0, 1.0]);
    assert!((back.positive_offset_deg[0] - 0.55).abs() < 1e-9);
    // With the play written as the compensation, no approach is offset.
    let m = model_of(&c, [c.value.alpha_backlash_deg, c.value.beta_backlash_deg]);
    assert_eq!(m.positive_offset_deg, [0.0, 0.0]);
}
