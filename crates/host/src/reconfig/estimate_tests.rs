//! Tests of the joint turbulence and position estimator (`estimate.rs`).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use tessera_geometry::Layout;
use tessera_metrology::turbulence::{Turbulence, TurbulenceField};

use super::*;

fn sighting(robot: usize, measured_um: [f64; 2], model_um: [f64; 2]) -> RobotSighting {
    RobotSighting {
        robot,
        measured_mm: [measured_um[0] * 1e-3, measured_um[1] * 1e-3],
        sigma_mm: 1e-3,
        model_mm: [model_um[0] * 1e-3, model_um[1] * 1e-3],
    }
}

#[test]
fn without_a_fit_the_exposures_of_a_still_robot_are_averaged() {
    let cfg = EstimatorConfig {
        turbulence_fit: false,
        blind_sigma_um: Some(1000.0),
        ..EstimatorConfig::default()
    };
    let mut e = Estimator::new(1, &[[0.0, 0.0]], cfg);
    e.add_exposure(&[sighting(0, [10.0, -4.0], [0.0, 0.0])], &[]);
    e.add_exposure(&[sighting(0, [12.0, -2.0], [0.0, 0.0])], &[]);
    let r = e.solve().robots[0].unwrap();
    assert!((r.position_mm[0] * 1e3 - 11.0).abs() < 1e-3, "{r:?}");
    assert!((r.position_mm[1] * 1e3 + 3.0).abs() < 1e-3, "{r:?}");
    // Two exposures of 1 um each: 0.71 um.
    assert!((r.sigma_um - 0.5f64.sqrt()).abs() < 1e-3, "{r:?}");
    assert_eq!((r.exposure, r.observations), (1, 2));
}

#[test]
fn a_commanded_move_is_followed_and_its_error_weighs_in() {
    // Seen 30 um off, then moved by the model's +30 um (back onto 0): the second image is the
    // newer, the move error (0.35 um + 1 % of 30 um) makes it count a little more.
    let cfg = EstimatorConfig {
        turbulence_fit: false,
        blind_sigma_um: Some(1000.0),
        ..EstimatorConfig::default()
    };
    let mut e = Estimator::new(1, &[[0.0, 0.0]], cfg);
    e.add_exposure(&[sighting(0, [30.0, 0.0], [0.0, 0.0])], &[]);
    e.robot_moved(0, 0.03, false);
    e.add_exposure(&[sighting(0, [1.0, 0.0], [-30.0, 0.0])], &[]);
    let r = e.solve().robots[0].unwrap();
    // Offsets 30 and 31 um; the estimate of the current one lies between, nearer 31.
    let x = r.position_mm[0] * 1e3;
    assert!(x > 0.5 && x < 1.0, "{x}");
    e.exclude(0);
    assert!(e.solve().robots[0].is_none());
}

/// Simulates a loop (blind move, two corrections) on a segment's robots and fiducials with the
/// metrology crate's turbulence, and returns the final true error RMS per axis, um.
fn loop_error_um(cfg: EstimatorConfig, seed: u64) -> f64 {
    loop_error_with(cfg, seed, Turbulence::default())
}

fn loop_error_with(cfg: EstimatorConfig, seed: u64, turb: Turbulence) -> f64 {
    simulate_loop("segment", 1, cfg, seed, turb).final_rms_um
}

/// What [`simulate_loop`] saw.
struct LoopOutcome {
    /// Final true error RMS per axis, um.
    final_rms_um: f64,
    /// Per solve: estimate minus truth RMS per axis, um.
    estimate_rms_um: Vec<f64>,
    /// Per solve: wall time, s.
    solve_s: Vec<f64>,
    /// Per solve: process CPU time (all threads), s; empty where `/proc` is not readable.
    solve_cpu_s: Vec<f64>,
    /// Per solve: solver iterations.
    iterations: Vec<usize>,
}

/// A loop (blind move, two corrections, `exposures` images per iteration) on the robots and
/// fiducials of `layout` with the metrology crate's turbulence.
fn simulate_loop(
    layout: &str,
    exposures: usize,
    cfg: EstimatorConfig,
    seed: u64,
    turb: Turbulence,
) -> LoopOutcome {
    let layout = Layout::preset(layout).unwrap();
    let robots: Vec<[f64; 2]> = layout
        .robots
        .iter()
        .map(|r| [r.calibration.centre_mm.x_mm, r.calibration.centre_mm.y_mm])
        .collect();
    let fids: Vec<[f64; 2]> = layout
        .fiducials
        .iter()
        .map(|f| [f.keepout.centre.x_mm, f.keepout.centre.y_mm])
        .collect();
    let region: Vec<[f64; 2]> = robots.iter().chain(&fids).copied().collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let blind = Normal::new(0.0, 0.030).unwrap();
    let centroid = Normal::new(0.0, 0.0011).unwrap();
    let fid_noise = Normal::new(0.0, 0.0005).unwrap();
    let mv = Normal::new(0.0, 0.00035).unwrap();
    // True position = target + offset; the host's model puts the commanded joints at
    // target + commanded (the sum of its corrections).
    let mut offset: Vec<[f64; 2]> = robots
        .iter()
        .map(|_| [blind.sample(&mut rng), blind.sample(&mut rng)])
        .collect();
    let mut commanded = vec![[0.0; 2]; robots.len()];
    let mut e = Estimator::new(robots.len(), &region, cfg);
    let mut out = LoopOutcome {
        final_rms_um: 0.0,
        estimate_rms_um: Vec::new(),
        solve_s: Vec::new(),
        solve_cpu_s: Vec::new(),
        iterations: Vec::new(),
    };
    let rms_um = |v: &[[f64; 2]]| {
        let s2: f64 = v
            .iter()
            .map(|o| 0.5 * (o[0] * o[0] + o[1] * o[1]))
            .sum::<f64>();
        (s2 / v.len() as f64).sqrt() * 1e3
    };
    for k in 0..3 {
        for x in 0..exposures {
            let field =
                TurbulenceField::new(&turb, seed * 10 + (k * exposures + x) as u64).unwrap();
            let sightings: Vec<RobotSighting> = robots
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    let truth = [p[0] + offset[i][0], p[1] + offset[i][1]];
                    let d = field.displacement_mm(truth);
                    RobotSighting {
                        robot: i,
                        measured_mm: [
                            truth[0] + d[0] + centroid.sample(&mut rng),
                            truth[1] + d[1] + centroid.sample(&mut rng),
                        ],
                        sigma_mm: 0.0011,
                        model_mm: [p[0] + commanded[i][0], p[1] + commanded[i][1]],
                    }
                })
                .collect();
            let fsight: Vec<FiducialSighting> = fids
                .iter()
                .map(|p| {
                    let d = field.displacement_mm(*p);
                    FiducialSighting {
                        at_mm: *p,
                        residual_mm: [
                            d[0] + fid_noise.sample(&mut rng),
                            d[1] + fid_noise.sample(&mut rng),
                        ],
                        sigma_mm: 0.0005,
                    }
                })
                .collect();
            e.add_exposure(&sightings, &fsight);
        }
        let t = std::time::Instant::now();
        let c0 = tessera_twin::bench::process_cpu_s();
        let rep = e.solve();
        out.solve_s.push(t.elapsed().as_secs_f64());
        if let (Some(c0), Some(c1)) = (c0, tessera_twin::bench::process_cpu_s()) {
            out.solve_cpu_s.push(c1 - c0);
        }
        out.iterations.push(rep.iterations);
        let err: Vec<[f64; 2]> = robots
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let est = rep.robots[i].unwrap().position_mm;
                [est[0] - p[0] - offset[i][0], est[1] - p[1] - offset[i][1]]
            })
            .collect();
        out.estimate_rms_um.push(rms_um(&err));
        if k == 2 {
            break;
        }
        for (i, p) in robots.iter().enumerate() {
            let est = rep.robots[i].unwrap().position_mm;
            // Move by target - estimate, with a move error.
            for a in 0..2 {
                let step = p[a] - est[a];
                commanded[i][a] += step;
                offset[i][a] += step + mv.sample(&mut rng);
            }
            e.robot_moved(i, 0.0, false);
        }
    }
    out.final_rms_um = rms_um(&offset);
    out
}

/// Solve time and accuracy at WST scale (32,004 robots, 1,524 fiducials), 1 and 2 exposures
/// per iteration. Prints the times (BENCHMARKS.md "Closed loop at scale"); asserts the
/// estimate errors it quotes at the default tolerance: 0.94 um after three solves with one
/// exposure per image, 0.71 um with two. Run with
/// `cargo test --release -p tessera-host --lib wst_scale -- --ignored --nocapture`.
#[test]
#[ignore = "slow: WST-scale solves (seconds in release); .ci/run runs it with the suite"]
fn wst_scale_solve_figures() {
    // `ESTIMATOR_TOLERANCES=1e-3,1e-2` sweeps the solver tolerance.
    let tolerances: Vec<f64> = std::env::var("ESTIMATOR_TOLERANCES")
        .ok()
        .map(|v| v.split(',').filter_map(|t| t.parse().ok()).collect())
        .unwrap_or_else(|| vec![EstimatorConfig::default().tolerance]);
    for tolerance in tolerances {
        for exposures in [1, 2] {
            let cfg = EstimatorConfig {
                tolerance,
                ..EstimatorConfig::default()
            };
            let o = simulate_loop("wst", exposures, cfg, 5, Turbulence::default());
            println!(
                "wst, {exposures} exposure(s), tolerance {tolerance}: solve wall s {:.3?}, \
                 CPU s {:.2?}, iterations {:?}, estimate error um {:.4?}, final {:.4} um",
                o.solve_s, o.solve_cpu_s, o.iterations, o.estimate_rms_um, o.final_rms_um
            );
            if tolerance == EstimatorConfig::default().tolerance {
                let last = *o.estimate_rms_um.last().unwrap();
                let (lo, hi) = if exposures == 1 {
                    (0.75, 1.15)
                } else {
                    (0.55, 0.9)
                };
                assert!(
                    (lo..hi).contains(&last),
                    "{exposures} exposure(s): {last:.3} um"
                );
                assert!(
                    o.estimate_rms_um.windows(2).all(|w| w[1] < w[0]),
                    "{:?}",
                    o.estimate_rms_um
                );
            }
        }
    }
}

#[test]
fn the_joint_fit_removes_most_of_the_turbulence() {
    let fit = loop_error_um(EstimatorConfig::default(), 3);
    let raw = loop_error_um(
        EstimatorConfig {
            turbulence_fit: false,
            ..EstimatorConfig::default()
        },
        3,
    );
    println!("final error per axis: fit {fit:.2} um, no fit {raw:.2} um");
    // Without the fit the exposures average the 4 um of turbulence only over three images;
    // with it the loop ends near the centroid and move noise (~1 um).
    assert!(raw > 2.0 && raw < 4.0, "{raw}");
    assert!(fit > 0.5 && fit < 1.6, "{fit}");
}
