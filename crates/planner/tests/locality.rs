//! A plan moves only what it must: conflicts among robots that stand on their targets are
//! resolved where they are, and robots on target stay there unless they must give way.
//!
//! The data: every SDSS-V robot's pose, and the same poses as focal-plane targets except robot
//! 276's, moved 20 um so that it overlaps robot 303 (the whole-plane plan used to send 473
//! robots through the fold, 8.6 s of motion, and leave three robots that started on target
//! 1.8-23.7 mm away).
#![allow(clippy::expect_used, clippy::unwrap_used, clippy::panic)]

use tessera_geometry::{JointAngles, Layout, Point2};
use tessera_planner::{
    BlockReason, PlanOutcome, PlanRequest, PlannerConfig, RobotStatus, VerifyConfig, plan,
    read_poses_csv, read_targets_csv, verify,
};

const CURRENT: &str = include_str!("data/locality_current.csv");
const ONE_OVERLAP: &str = include_str!("data/locality_one_overlap.csv");

fn repro() -> (Layout, Vec<JointAngles>, Vec<Option<JointAngles>>) {
    let l = Layout::sdss_v().unwrap();
    let folded = vec![JointAngles::new(180.0, 180.0); l.robots.len()];
    let current = read_poses_csv(CURRENT, &l, &folded).unwrap();
    let targets = read_targets_csv(ONE_OVERLAP, &l).unwrap();
    (l, current, targets)
}

fn fibre(l: &Layout, r: usize, j: JointAngles) -> Point2 {
    l.robots[r].calibration.forward(j)
}

/// Plans and verifies; returns the outcome and, per robot, how far its fibre ends from where
/// it started and from its target, um.
fn run(
    l: &Layout,
    current: &[JointAngles],
    targets: &[Option<JointAngles>],
) -> (PlanOutcome, Vec<f64>, Vec<Option<f64>>) {
    let n = l.robots.len();
    let req = PlanRequest {
        current: current.to_vec(),
        targets: targets.to_vec(),
        disabled: vec![false; n],
    };
    let out = plan(l, &req, &PlannerConfig::default()).unwrap();
    let report = verify(
        l,
        &out.plan,
        current,
        &req.disabled,
        &VerifyConfig::default(),
    );
    assert!(
        report.is_clean(),
        "{:?}",
        &report.findings[..report.findings.len().min(3)]
    );
    let end = out.plan.final_poses();
    let moved_um = (0..n)
        .map(|r| fibre(l, r, end[r]).distance(fibre(l, r, current[r])) * 1e3)
        .collect();
    let off_um = (0..n)
        .map(|r| targets[r].map(|t| fibre(l, r, end[r]).distance(fibre(l, r, t)) * 1e3))
        .collect();
    (out, moved_um, off_um)
}

#[test]
fn one_overlapping_target_gives_way_and_nothing_else_moves() {
    let (l, current, targets) = repro();
    let n = l.robots.len();
    let on_target: Vec<bool> = (0..n)
        .map(|r| {
            targets[r].is_some_and(|t| fibre(&l, r, t).distance(fibre(&l, r, current[r])) < 1e-3)
        })
        .collect();
    assert_eq!(on_target.iter().filter(|x| **x).count(), n - 1);
    assert!(!on_target[276]);
    let (out, moved_um, off_um) = run(&l, &current, &targets);
    // Robot 276's target overlaps robot 303, which stands on its own: 276 gives way and says
    // so; it stays where it stands.
    assert_eq!(
        out.status[276],
        RobotStatus::Blocked(BlockReason::TargetOverlapsTarget(303))
    );
    assert!(moved_um[276] < 1.0, "{}", moved_um[276]);
    // Every robot that started on target ends on it.
    for r in (0..n).filter(|&r| on_target[r]) {
        let off = off_um[r].unwrap();
        assert!(off < 2.0, "robot {r} ends {off} um off its target");
        assert_eq!(out.status[r], RobotStatus::Reached, "robot {r}");
    }
    assert_eq!(out.reached(), n - 1);
    let moving = out.plan.trajectories.iter().filter(|t| t.moves()).count();
    assert!(moving <= 2, "{moving} robots move");
    assert!(out.stats.motion_s <= 1.0, "motion {} s", out.stats.motion_s);
}

/// A pose of robot `r` at least 90 deg of alpha away that is clear of every neighbour where it
/// stands (so the move must go round them, and the target need not give way).
fn far_clear_pose(l: &Layout, current: &[JointAngles], r: usize) -> Option<JointAngles> {
    let nb = l.neighbours();
    let clear = |j: JointAngles| {
        let c = l.beta_capsule(r, j).unwrap();
        nb.robots[r]
            .iter()
            .all(|&o| c.clearance_to(&l.beta_capsule(o, current[o]).unwrap()) > 0.2)
            && nb.fiducials[r]
                .iter()
                .all(|&f| c.clearance_to_disk(&l.fiducials[f].keepout) > 0.2)
    };
    let from = current[r];
    (0..36)
        .map(|k| f64::from(k) * 10.0)
        .filter(|a| (a - from.alpha_deg).abs() >= 90.0)
        .flat_map(|a| (1..18).map(move |b| JointAngles::new(a, f64::from(b) * 10.0)))
        .find(|&j| clear(j))
}

#[test]
fn one_long_move_is_planned_on_its_part_of_the_plane() {
    let (l, current, _) = repro();
    let n = l.robots.len();
    // An inner robot (six neighbours or more) with a clear pose far from its own.
    let nb = l.neighbours();
    let (r, to) = (200..n)
        .filter(|&r| nb.robots[r].len() >= 6)
        .find_map(|r| far_clear_pose(&l, &current, r).map(|p| (r, p)))
        .unwrap();
    let mut targets: Vec<Option<JointAngles>> = current.iter().copied().map(Some).collect();
    targets[r] = Some(to);
    let (out, moved_um, off_um) = run(&l, &current, &targets);
    assert_eq!(out.status[r], RobotStatus::Reached, "robot {r}");
    assert!(off_um[r].unwrap() < 2.0);
    assert!(moved_um[r] > 1000.0);
    let part = out.stats.local_robots.expect("a local plan");
    eprintln!(
        "DBG r {r} to {to:?} from {:?} part {part} stats {:?}",
        current[r], out.stats
    );
    assert!(
        (1..=20).contains(&part),
        "{part} robots planned via the fold"
    );
    // Robots on target stay there: those outside the part do not move at all, those the part
    // re-planned come back to their targets.
    for o in (0..n).filter(|&o| o != r) {
        assert!(
            off_um[o].unwrap() < 2.0,
            "robot {o} ends {} um off",
            off_um[o].unwrap()
        );
        assert_eq!(out.status[o], RobotStatus::Reached, "robot {o}");
    }
    let moving = out.plan.trajectories.iter().filter(|t| t.moves()).count();
    assert!((1..=part).contains(&moving), "{moving} robots move");
    assert!(out.stats.motion_s < 8.0, "motion {} s", out.stats.motion_s);
}
