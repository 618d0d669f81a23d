//! Motion results that are true, on the protocol-level simulation: a plan is verified from the
//! robots' read-back positions before anything is uploaded, and after every motion each robot
//! is judged on its collision reports, status bits and read-back pose; lost replies do not
//! drop robots that moved.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::time::Duration;

use tessera_geometry::{InstrumentConfig, JointAngles, Layout};
use tessera_host::Transport;
use tessera_host::engine::{CommandError, EngineConfig};
use tessera_host::fleet::FocalPlane;
use tessera_host::fleet::motion::{PlayRefused, Problem};
use tessera_host::sim::{SimConfig, SimFocalPlane};
use tessera_planner::{
    AxisTrajectory, Plan, PlanFile, PlanRequest, PlannerConfig, Waypoint, plan, random_targets,
};

fn plane(layout: &Layout, cfg: &SimConfig) -> (SimFocalPlane, FocalPlane) {
    let sim = SimFocalPlane::new(layout, cfg);
    let transports: Vec<Box<dyn Transport>> = sim
        .transports()
        .into_iter()
        .map(|t| Box::new(t) as Box<dyn Transport>)
        .collect();
    (
        sim,
        FocalPlane::new(layout.clone(), transports, EngineConfig::default()),
    )
}

fn module() -> Layout {
    Layout::module(InstrumentConfig::tessera()).unwrap()
}

/// Every robot's true joint angles in the simulation.
fn truth(sim: &SimFocalPlane) -> BTreeMap<usize, JointAngles> {
    let mut out = BTreeMap::new();
    for s in 0..sim.segments.len() {
        out.extend(sim.segment(s).unwrap().true_joints());
    }
    out
}

/// Every robot's joint angles as its (simulated) firmware counts them: where a completed move
/// ends exactly.
fn commanded(sim: &SimFocalPlane) -> BTreeMap<usize, JointAngles> {
    let mut out = BTreeMap::new();
    for s in 0..sim.segments.len() {
        let seg = sim.segment(s).unwrap();
        let t = seg.now_s();
        for (n, r) in seg.nodes.iter().zip(seg.robots()) {
            let (a, b) = n.commanded(t);
            out.insert(*r, JointAngles::new(a, b));
        }
    }
    out
}

/// A verified plan from where the robots stand to random targets, as a plan file.
fn good_plan(layout: &Layout, fp: &mut FocalPlane, seed: u64) -> PlanFile {
    let current = fp.read_poses().unwrap();
    let targets = random_targets(layout, seed, &[]).targets;
    let req = PlanRequest {
        current: current.clone(),
        targets,
        disabled: vec![false; layout.robots.len()],
    };
    let out = plan(layout, &req, &PlannerConfig::default()).unwrap();
    PlanFile::new(layout, None, &current, &req.disabled, out.plan)
}

#[test]
fn goto_into_a_collision_is_reported_and_not_ok() {
    let layout = module();
    let (sim, mut fp) = plane(&layout, &SimConfig::default());
    sim.with_robot(12, |n| n.collision_after_s = Some(0.05))
        .unwrap();
    let target = JointAngles::new(120.0, 90.0);
    let rep = fp.goto_and_check(&[(12, target)], Duration::from_secs(10));
    assert_eq!(rep.asked(), 1);
    assert_eq!(rep.ok_count(), 0, "{rep:?}");
    let p = &rep.robots[&12].problems;
    assert!(
        p.iter().any(|x| matches!(x, Problem::Collided { .. })),
        "{p:?}"
    );
    assert!(p.iter().any(|x| matches!(x, Problem::Bits(_))), "{p:?}");
    assert!(
        p.iter().any(|x| matches!(x, Problem::OffPose { .. })),
        "{p:?}"
    );
    // The same move without the collision ends where commanded.
    let (_sim, mut fp) = plane(&layout, &SimConfig::default());
    let rep = fp.goto_and_check(&[(12, target)], Duration::from_secs(10));
    assert!(rep.is_clean(), "{rep:?}");
    assert_eq!(rep.ok_count(), 1);
}

#[test]
fn goto_to_nan_or_out_of_range_is_not_sent() {
    let layout = module();
    let (sim, mut fp) = plane(&layout, &SimConfig::default());
    let before = truth(&sim);
    let r = fp.goto(&[
        (5, JointAngles::new(f64::NAN, 30.0)),
        (6, JointAngles::new(10.0, 1.0e6)),
    ]);
    for robot in [5, 6] {
        assert!(
            matches!(r[&robot], Err(CommandError::Encode { .. })),
            "{:?}",
            r[&robot]
        );
    }
    let rep = fp.goto_and_check(
        &[(5, JointAngles::new(f64::NAN, 30.0))],
        Duration::from_secs(2),
    );
    assert_eq!(rep.ok_count(), 0);
    assert_eq!(truth(&sim), before, "nothing moved");
}

#[test]
fn play_of_a_verified_plan_reports_every_robot_ok() {
    let layout = module();
    let (sim, mut fp) = plane(&layout, &SimConfig::default());
    let file = good_plan(&layout, &mut fp, 3);
    let (rep, _) = fp.play(&file, 0).unwrap();
    assert_eq!(rep.asked(), 63);
    assert_eq!(rep.ok_count(), 63, "{:?}", rep.failures());
    let t = commanded(&sim);
    let ends = file.plan.final_poses();
    let moved = (0..63)
        .filter(|&r| (t[&r].alpha_deg - file.start[r].alpha_deg).abs() > 1.0)
        .count();
    assert!(moved > 30, "the plan moves most robots ({moved})");
    for r in 0..63 {
        assert!(
            (t[&r].alpha_deg - ends[r].alpha_deg).abs() < 0.01,
            "robot {r}"
        );
        let read = rep.robots[&r].position.unwrap();
        assert!((read.beta_deg - ends[r].beta_deg).abs() < 0.01, "robot {r}");
    }
}

#[test]
fn play_with_a_collision_fails_that_robot_and_counts_all() {
    let layout = module();
    let (sim, mut fp) = plane(&layout, &SimConfig::default());
    let file = good_plan(&layout, &mut fp, 3);
    let victim = (0..63)
        .find(|&r| !file.plan.trajectories[r].alpha.waypoints.is_empty())
        .unwrap();
    sim.with_robot(victim, |n| n.collision_after_s = Some(0.1))
        .unwrap();
    let (rep, _) = fp.play(&file, 0).unwrap();
    assert_eq!(rep.asked(), 63);
    assert_eq!(rep.ok_count(), 62);
    let f = rep.failures();
    assert_eq!(f.len(), 1);
    assert_eq!(f[0].0, victim);
}

/// A plan that does not start where the robots stand, one that breaks a speed limit, and one
/// made for another layout are refused, and no robot moves.
#[test]
fn play_refuses_a_plan_the_verifier_rejects_and_nothing_moves() {
    let layout = module();
    let (sim, mut fp) = plane(&layout, &SimConfig::default());
    let before = truth(&sim);
    let current = fp.read_poses().unwrap();
    let no = vec![false; 63];
    // Start elsewhere.
    let mut elsewhere = current.clone();
    elsewhere[7].alpha_deg -= 30.0;
    let f = PlanFile::new(&layout, None, &elsewhere, &no, Plan::hold(&elsewhere));
    let e = fp.play(&f, 0).unwrap_err();
    let PlayRefused::Rejected(v) = &e else {
        panic!("{e}")
    };
    assert!(v.robots_involved().contains(&7));
    // Too fast: 90 deg in 10 ms.
    let mut fast = Plan::hold(&current);
    fast.trajectories[9].alpha = AxisTrajectory {
        start_deg: current[9].alpha_deg,
        waypoints: vec![Waypoint {
            time_s: 0.01,
            angle_deg: current[9].alpha_deg - 90.0,
        }],
    };
    let f = PlanFile::new(&layout, None, &current, &no, fast);
    assert!(matches!(fp.play(&f, 0), Err(PlayRefused::Rejected(_))));
    // Another plane.
    let segment = Layout::segment(InstrumentConfig::tessera()).unwrap();
    let other = vec![current[0]; segment.robots.len()];
    let f = PlanFile::new(
        &segment,
        None,
        &other,
        &vec![false; other.len()],
        Plan::hold(&other),
    );
    assert!(matches!(fp.play(&f, 0), Err(PlayRefused::Identity(_))));
    // A bare plan of the old format.
    let mut bare = PlanFile::new(&layout, None, &current, &no, Plan::hold(&current));
    bare.format = 0;
    bare.identity = None;
    assert!(matches!(fp.play(&bare, 0), Err(PlayRefused::NoIdentity)));
    assert_eq!(truth(&sim), before, "nothing moved");
    assert!(
        fp.fleet.segments.iter().all(|e| e.stats.data_frames == 0),
        "nothing uploaded"
    );
}

/// Lost replies (receivers missing 1 % and 10 % of frames): robots that moved are not
/// reported as failed, and every robot asked is counted.
#[test]
fn lost_replies_do_not_drop_robots_that_moved() {
    let layout = module();
    for (rate, seed) in [(0.01, 5), (0.1, 5), (0.1, 6)] {
        let (sim, mut fp) = plane(
            &layout,
            &SimConfig {
                rx_drop_rate: rate,
                seed,
                ..SimConfig::default()
            },
        );
        let file = good_plan(&layout, &mut fp, 3);
        let (rep, _) = fp.play(&file, 0).unwrap();
        assert_eq!(rep.asked(), 63);
        let t = commanded(&sim);
        let ends = file.plan.final_poses();
        for (r, m) in rep.failures() {
            let there = (t[&r].alpha_deg - ends[r].alpha_deg).abs() < 0.01
                && (t[&r].beta_deg - ends[r].beta_deg).abs() < 0.01;
            assert!(
                !there,
                "drop rate {rate}: robot {r} reached its end but is reported {:?}",
                m.problems
            );
        }
        let repeats: u64 = fp.fleet.segments.iter().map(|e| e.stats.repeats_done).sum();
        println!(
            "drop rate {rate} seed {seed}: {} of 63 ok, {repeats} repeats found done",
            rep.ok_count()
        );
        if rate <= 0.01 {
            assert_eq!(rep.ok_count(), 63, "{:?}", rep.failures());
        }
    }
}

/// Receivers losing 10 % of frames: every upload completes (repairs re-send what is missing).
#[test]
fn uploads_complete_when_receivers_lose_frames() {
    let layout = module();
    let grid = tessera_planner::WireGrid::default();
    for seed in 1..6 {
        let (_sim, mut fp) = plane(
            &layout,
            &SimConfig {
                rx_drop_rate: 0.1,
                seed,
                ..SimConfig::default()
            },
        );
        let file = good_plan(&layout, &mut fp, 3);
        let ups: Vec<_> = file
            .plan
            .trajectories
            .iter()
            .filter(|t| !t.alpha.waypoints.is_empty() || !t.beta.waypoints.is_empty())
            .map(|t| {
                let up = tessera_host::fleet::trajectory::upload_of(t, 0, &grid).unwrap();
                (t.robot, up)
            })
            .collect();
        let (res, _) = fp.upload(&ups);
        let bad: Vec<String> = res
            .iter()
            .filter_map(|(r, x)| x.as_ref().err().map(|e| format!("robot {r}: {e}")))
            .collect();
        assert!(bad.is_empty(), "seed {seed}: {bad:?}");
        assert_eq!(res.len(), ups.len());
    }
}
