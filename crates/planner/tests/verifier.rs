//! The verifier must reject plans that are wrong in each way it checks.
#![allow(clippy::expect_used, clippy::unwrap_used, clippy::panic)]

use tessera_geometry::{InstrumentConfig, JointAngles, Layout};
use tessera_planner::{
    AxisTrajectory, Finding, Obstacle, Plan, PlanRequest, PlannerConfig, RobotTrajectory,
    VerifyConfig, Waypoint, WireGrid, plan, random_configuration, random_targets, verify,
};
use tessera_protocol::trajectory::{EndOutcome, TrajectoryAssembler};

fn module() -> Layout {
    Layout::module(InstrumentConfig::tessera()).unwrap()
}

/// Two neighbours, everyone else folded; returns (layout, a, b, poses).
fn pair_setup() -> (Layout, usize, usize, Vec<JointAngles>) {
    let l = module();
    let nb = l.neighbours();
    let (a, b) = nb.pairs().next().unwrap();
    let poses: Vec<JointAngles> = (0..63).map(|_| JointAngles::new(180.0, 180.0)).collect();
    (l, a, b, poses)
}

fn swing(robot: usize, from: JointAngles, to_alpha: f64, beta: f64, t: f64) -> RobotTrajectory {
    RobotTrajectory {
        robot,
        alpha: AxisTrajectory {
            start_deg: from.alpha_deg,
            waypoints: vec![Waypoint {
                time_s: t,
                angle_deg: to_alpha,
            }],
        },
        beta: AxisTrajectory {
            start_deg: from.beta_deg,
            waypoints: vec![Waypoint {
                time_s: t,
                angle_deg: beta,
            }],
        },
    }
}

#[test]
fn finds_the_first_contact_of_two_arms_driven_into_each_other() {
    let (l, a, b, mut poses) = pair_setup();
    let ca = l.robots[a].calibration.centre_mm;
    let cb = l.robots[b].calibration.centre_mm;
    let toward = (cb - ca).angle_deg().rem_euclid(360.0);
    poses[a] = JointAngles::new((toward + 90.0).rem_euclid(360.0), 0.0);
    poses[b] = JointAngles::new((toward + 180.0).rem_euclid(360.0), 0.0);
    let mut p = Plan::hold(&poses);
    // a swings its extended arm onto the line toward b, where b's extended arm points back.
    p.trajectories[a] = swing(a, poses[a], toward, 0.0, 2.0);
    let cfg = VerifyConfig {
        grid: None,
        limits: Default::default(),
        clearance_mm: 0.0,
    };
    let rep = verify(&l, &p, &poses, &[false; 63], &cfg);
    let c = rep.first_contact.expect("contact");
    assert!(matches!(c.other, Obstacle::Robot(_)));
    assert!(c.clearance_mm < 1e-3);
    assert!(c.time_s > 0.5 && c.time_s < 2.0, "contact at {}", c.time_s);
    // Slow enough not to break limits: 90 deg in 2 s; only the contact is wrong.
    assert!(
        rep.findings
            .iter()
            .all(|f| matches!(f, Finding::Contact(_))),
        "{:?}",
        rep.findings
    );
}

#[test]
fn rejects_limit_grid_count_and_start_violations() {
    let (l, a, _, poses) = pair_setup();
    let grid = WireGrid::default();
    let cfg = VerifyConfig::default();
    let disabled = [false; 63];
    let check = |p: &Plan| verify(&l, p, &poses, &disabled, &cfg).findings;

    let mut fast = Plan::hold(&poses);
    fast.trajectories[a].alpha.waypoints = vec![Waypoint {
        time_s: 0.1,
        angle_deg: 230.0,
    }];
    assert!(
        check(&fast)
            .iter()
            .any(|f| matches!(f, Finding::Limit { .. }))
    );

    let mut off = Plan::hold(&poses);
    off.trajectories[a].alpha.waypoints = vec![Waypoint {
        time_s: 1.00013,
        angle_deg: 181.0,
    }];
    assert!(
        check(&off)
            .iter()
            .any(|f| matches!(f, Finding::Wire { .. }))
    );
    assert!(
        verify(&l, &off.quantize(&grid), &poses, &disabled, &cfg)
            .findings
            .iter()
            .all(|f| !matches!(f, Finding::Wire { .. }))
    );

    let mut many = Plan::hold(&poses);
    many.trajectories[a].beta.waypoints = (1..=51)
        .map(|k| Waypoint {
            time_s: 0.05 * f64::from(k),
            angle_deg: 180.0,
        })
        .collect();
    assert!(
        check(&many)
            .iter()
            .any(|f| matches!(f, Finding::TooManyWaypoints { .. }))
    );

    let mut wrong_start = Plan::hold(&poses);
    wrong_start.trajectories[a].alpha.start_deg = 170.0;
    assert!(
        check(&wrong_start)
            .iter()
            .any(|f| matches!(f, Finding::StartMismatch { .. }))
    );

    let mut range = Plan::hold(&poses);
    range.trajectories[a].beta.waypoints = vec![Waypoint {
        time_s: 2.0,
        angle_deg: 185.0,
    }];
    assert!(
        check(&range)
            .iter()
            .any(|f| matches!(f, Finding::OutOfRange { .. }))
    );

    let mut moving = Plan::hold(&poses);
    moving.trajectories[a].alpha.waypoints = vec![Waypoint {
        time_s: 2.0,
        angle_deg: 190.0,
    }];
    let mut dis = [false; 63];
    dis[a] = true;
    assert!(
        verify(&l, &moving, &poses, &dis, &cfg)
            .findings
            .iter()
            .any(|f| matches!(f, Finding::DisabledMoves { .. }))
    );
    assert!(check(&Plan::hold(&poses)).is_empty());
}

#[test]
fn planned_module_survives_wire_round_trip() {
    let l = module();
    let current = random_configuration(&l, 4);
    let targets = random_targets(&l, 5, &[]).targets;
    let req = PlanRequest {
        current: current.clone(),
        targets,
        disabled: vec![false; 63],
    };
    let out = plan(&l, &req, &PlannerConfig::default()).unwrap();
    let grid = WireGrid::default();
    assert_eq!(
        out.plan.quantize(&grid),
        out.plan,
        "planner output is already on the wire grid"
    );
    let wire = out.plan.to_wire(&grid).unwrap();
    assert!(
        wire.iter()
            .all(|(a, b)| a.waypoints.len() <= 50 && b.waypoints.len() <= 50)
    );
    // Every trajectory goes through the protocol's encoding and the node's assembler and comes
    // back as the planner's waypoints, to the bit of the grid.
    let mut moving = 0;
    for t in out.plan.trajectories.iter().filter(|t| t.moves()) {
        moving += 1;
        let up = t.to_upload(7).unwrap();
        let mut asm = TrajectoryAssembler::new();
        asm.begin(up.begin()).unwrap();
        for (i, p) in up.data() {
            let w = |k: usize| u32::from_le_bytes([p[k], p[k + 1], p[k + 2], p[k + 3]]);
            asm.data(i, [w(0), w(4)]).unwrap();
        }
        assert_eq!(asm.end(up.crc32()), EndOutcome::Complete);
        assert!((up.begin().alpha_start.to_deg() - t.alpha.start_deg).abs() < 1e-12);
        assert!((up.begin().beta_start.to_deg() - t.beta.start_deg).abs() < 1e-12);
        for (axis, a) in [(0, &t.alpha), (1, &t.beta)] {
            let back: Vec<(f64, f64)> = asm
                .waypoints(axis)
                .map(|w| (w.t.to_secs(), w.angle.to_deg()))
                .collect();
            let sent: Vec<(f64, f64)> = a
                .waypoints
                .iter()
                .map(|w| (w.time_s, w.angle_deg))
                .collect();
            assert_eq!(back.len(), sent.len());
            for (b, s) in back.iter().zip(&sent) {
                assert!(
                    (b.0 - s.0).abs() < 1e-12 && (b.1 - s.1).abs() < 1e-12,
                    "{b:?} {s:?}"
                );
            }
        }
    }
    assert!(moving > 50, "only {moving} robots move");
    // Off the grid, the upload is refused with the robot named.
    let mut off = out.plan.trajectories[0].clone();
    off.alpha.start_deg += 0.0001;
    assert!(matches!(
        off.to_upload(0),
        Err(tessera_planner::PlanError::Encoding { robot: 0, .. })
    ));
    assert!(
        verify(
            &l,
            &out.plan,
            &current,
            &req.disabled,
            &VerifyConfig::default()
        )
        .is_clean()
    );
}

#[test]
fn bad_requests_are_typed_errors() {
    let l = module();
    let current = random_configuration(&l, 4);
    let cfg = PlannerConfig::default();
    let short = PlanRequest {
        current: current[..10].to_vec(),
        targets: vec![None; 63],
        disabled: vec![false; 63],
    };
    assert!(plan(&l, &short, &cfg).is_err());
    let mut bad = PlanRequest {
        current: current.clone(),
        targets: vec![None; 63],
        disabled: vec![false; 63],
    };
    bad.targets[3] = Some(JointAngles::new(10.0, 250.0));
    assert!(plan(&l, &bad, &cfg).is_err());
    let mut nan = PlanRequest {
        current,
        targets: vec![None; 63],
        disabled: vec![false; 63],
    };
    nan.current[0].alpha_deg = f64::NAN;
    assert!(plan(&l, &nan, &cfg).is_err());
}
