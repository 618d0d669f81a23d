//! Collision detection against the twin's physics: free moves at the planner's speeds must not
//! trip it, a beta arm blocked by a neighbour must, and an arm that pushes a neighbour aside
//! shows what current-based detection cannot see. The firmware runs with its default
//! thresholds throughout.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tessera_geometry::{InstrumentConfig, JointAngles, Layout};
use tessera_protocol::msg::types::{AxisDrive, AxisSel, ConfigKey};
use tessera_protocol::trajectory::{TrajectoryUpload, Waypoint};
use tessera_protocol::{Address, JointAngle, Message, NodeId, Request, Seq, Ticks};
use tessera_twin::BoardConfig;
use tessera_twin::plane::FocalPlane;
use tessera_twin::scenario::Bench;

/// The firmware's default collision threshold, mA.
fn threshold_ma() -> u16 {
    tessera_firmware::config::AxisConfig::default().collision_threshold_ma
}

/// Robot `p` goes to a random pose inside both joint ranges (away from the hard stops).
fn goto_random(b: &mut Bench, p: usize, rng: &mut ChaCha8Rng) {
    let t = [rng.random_range(40.0..320.0), rng.random_range(20.0..160.0)];
    let u = |d: f64| Some(JointAngle((d * 2000.0f64).round() as i32));
    b.ok(
        p,
        Request::GoToAbsolute {
            alpha: u(t[0]),
            beta: u(t[1]),
        },
    )
    .unwrap();
}

/// The free-motion margin seen over a board's moving axes: the largest rise of the per-tick
/// current above the collision detector's baseline, the most ticks above the threshold within
/// any 64-tick window counted from outside (every moving tick, the hold-offs after velocity
/// steps ignored), and the most the detector itself counted (it fires at `collision_ticks`).
#[derive(Debug, Default)]
struct Margin {
    max_rise_ma: f64,
    max_window_count: u32,
    max_detector_count: u32,
    windows: Vec<u64>,
}

/// Runs `ticks` and returns whether any axis latched a collision.
fn watch(b: &mut Bench, ticks: u64, margin: &mut Margin) -> bool {
    let threshold = f32::from(threshold_ma());
    margin.windows.resize(42, 0);
    let mut latched = false;
    for _ in 0..ticks {
        b.advance_ticks(1);
        for (k, m) in b.board().mcus.iter().enumerate() {
            for (n, a) in m.fw.axes.iter().enumerate() {
                latched |= a.collision;
                let w = &mut margin.windows[2 * k + n];
                if a.is_moving() && a.collision_baseline_ma() > 1.0 {
                    let rise = a.current.raw_ma() - a.collision_baseline_ma();
                    margin.max_rise_ma = margin.max_rise_ma.max(f64::from(rise));
                    *w = (*w << 1) | u64::from(rise > threshold);
                } else {
                    *w = 0;
                }
                margin.max_window_count = margin.max_window_count.max(w.count_ones());
                if a.is_moving() {
                    margin.max_detector_count =
                        margin.max_detector_count.max(a.collision_window_count());
                }
            }
        }
    }
    latched
}

/// A planner-style trajectory for one axis from `start` (units): piecewise-constant speeds
/// changing by at most 45 deg/s at each waypoint, at most 180 deg/s, each run 25-75 ms (the
/// planner's `AxisLimits` defaults: steps of 45 deg/s, runs >= 45 / 1800 s), staying inside
/// `[lo, hi]` degrees (it brakes in time: a run ends no closer to a bound than the distance
/// the remaining steps need), ending at rest.
fn planner_like(rng: &mut ChaCha8Rng, start: i32, lo: f64, hi: f64) -> Vec<Waypoint> {
    const MAX_RUN_TICKS: u32 = 150;
    // Distance to rest from speed `v` with one 45 deg/s step per longest run, deg.
    let stopping = |v: f64| {
        let mut d = 0.0;
        let mut w = v.abs();
        while w > 1e-9 {
            w -= 45.0;
            d += w.max(0.0) * f64::from(MAX_RUN_TICKS) / 2000.0;
        }
        d
    };
    let mut wps = Vec::new();
    let (mut t, mut angle, mut v) = (0u32, f64::from(start) / 2000.0, 0.0f64);
    let mut push = |t: u32, angle: f64| {
        wps.push(Waypoint {
            t: Ticks(t),
            angle: JointAngle((angle * 2000.0).round() as i32),
        })
    };
    for _ in 0..40 {
        let ticks = rng.random_range(50..=MAX_RUN_TICKS);
        let mut next = (v + [-45.0, 0.0, 45.0][rng.random_range(0..3)]).clamp(-180.0, 180.0);
        let fits = |w: f64| {
            let end = angle + w * f64::from(ticks) / 2000.0;
            let reach = end + w.signum() * stopping(w);
            reach > lo && reach < hi
        };
        if !fits(next) {
            next = v - 45.0 * v.signum();
            if !fits(next) {
                next = 0.0;
            }
        }
        v = next;
        t += ticks;
        angle += v * f64::from(ticks) / 2000.0;
        push(t, angle);
    }
    while v.abs() > 1e-9 {
        v -= 45.0 * v.signum();
        t += 50;
        angle += v * 50.0 / 2000.0;
        push(t, angle);
    }
    wps
}

/// Free moves of a board's 21 robots with the default collision settings: go-to moves at the
/// firmware's default limits and at the planner's, then planner-style trajectories. Panics on a
/// collision; returns the margins of the three phases.
fn free_moves(seed: u64) -> [Margin; 3] {
    let mut b = Bench::uniform(BoardConfig::default(), 180.0, 90.0, seed).unwrap();
    b.declare_true_positions(threshold_ma()).unwrap();
    let mut slow = Margin::default();
    let mut fast = Margin::default();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // 1. Go-to moves at the firmware's default limits (30 deg/s, 300 deg/s^2).
    for p in 0..21 {
        goto_random(&mut b, p, &mut rng);
    }
    assert!(!watch(&mut b, 2000 * 11, &mut slow), "go-to at 30 deg/s");
    // 2. Go-to moves at the planner's limits (180 deg/s, 1800 deg/s^2).
    for p in 0..21 {
        for axis in [AxisSel::Alpha, AxisSel::Beta] {
            for (key, value) in [(ConfigKey::MaxSpeed, 18_000), (ConfigKey::MaxAccel, 18_000)] {
                b.ok(p, Request::ConfigWrite { key, axis, value }).unwrap();
            }
        }
        goto_random(&mut b, p, &mut rng);
    }
    assert!(!watch(&mut b, 2000 * 3, &mut fast), "go-to at 180 deg/s");
    let mut traj = Margin::default();
    // 3. Planner-style trajectories with 45 deg/s velocity steps, sync-started together.
    for p in 0..21 {
        let pos = b
            .board()
            .mcu(p)
            .unwrap()
            .fw
            .axes
            .each_ref()
            .map(|a| a.position.round() as i32);
        // Inside the joint ranges with 5 deg to the hard stops (0-360, 0-180).
        let wa = planner_like(&mut rng, pos[0], 5.0, 355.0);
        let wb = planner_like(&mut rng, pos[1], 5.0, 175.0);
        let up =
            TrajectoryUpload::new(2, JointAngle(pos[0]), &wa, JointAngle(pos[1]), &wb).unwrap();
        b.upload(p, &up).unwrap();
        b.arm_sync(p, 2).unwrap();
    }
    let t = b.seg.now_ns() + 100_000;
    b.seg.sync_pulse(0, t).unwrap();
    assert!(!watch(&mut b, 2000 * 6, &mut traj), "planner trajectories");
    assert!(
        b.board()
            .mcus
            .iter()
            .all(|m| !m.fw.axes[0].is_moving() && !m.fw.axes[1].is_moving()),
        "trajectories did not end"
    );
    [slow, fast, traj]
}

fn report(margins: &[[Margin; 3]]) {
    let ticks = tessera_firmware::config::AxisConfig::default().collision_ticks;
    let phases = ["go-to 30 deg/s", "go-to 180 deg/s", "planner trajectories"];
    for (k, what) in phases.iter().enumerate() {
        let rise = margins.iter().map(|m| m[k].max_rise_ma).fold(0.0, f64::max);
        let outside = margins.iter().map(|m| m[k].max_window_count).max();
        let counted = margins.iter().map(|m| m[k].max_detector_count).max();
        let (outside, counted) = (outside.unwrap_or(0), counted.unwrap_or(0));
        eprintln!(
            "free moves, {} boards of 21 robots, {what}: largest rise above the baseline {rise:.2} mA; most ticks above {} mA in a 64-tick window: {outside} (every tick), {counted} (as the detector counts them, with its hold-offs); it fires at {ticks}",
            margins.len(),
            threshold_ma()
        );
        assert!(counted < u32::from(ticks), "{what}");
    }
}

#[test]
fn free_moves_at_the_planners_speeds_raise_no_collision() {
    report(&[free_moves(11)]);
}

#[test]
#[ignore = "slow: .ci/run runs it with the suite"]
fn free_moves_on_eight_boards_raise_no_collision() {
    let m: Vec<[Margin; 3]> = (0..8).map(free_moves).collect();
    report(&m);
}

fn send(plane: &mut FocalPlane, robot: usize, req: Request) {
    let s = plane.slot(robot).unwrap();
    let seg = plane.segment_mut(s.segment).unwrap();
    let b = &seg.boards[s.board];
    let id = NodeId::new(b.module, b.board, s.positioner as u8).unwrap();
    let m = Message::request(Address::Node(id), Seq::wrapping(1), req).unwrap();
    seg.send(m.to_frame());
}

/// Poses: robot `i` folded and pointing at `j`; `j` reaching towards `i` so that opening
/// `i`'s beta arm from 175 to 20 deg runs into it, the capsules overlapping by more than
/// `overlap_mm` at the end. Returns (alpha_i, alpha_j, beta_j).
fn collision_poses(layout: &Layout, i: usize, j: usize, overlap_mm: f64) -> (f64, f64, f64) {
    let (ci, cj) = (layout.robots[i].calibration, layout.robots[j].calibration);
    let u = (cj.centre_mm - ci.centre_mm).angle_deg();
    // Fibre direction is alpha + beta / 2 for equal arms: aim both fibres along the centre line.
    let ai = (u - 10.0 - ci.alpha_zero_deg).rem_euclid(360.0);
    for bj in (0..=180).rev().step_by(5).map(f64::from) {
        let aj = (u + 180.0 - bj / 2.0 - cj.alpha_zero_deg).rem_euclid(360.0);
        let cap_j = layout.beta_capsule(j, JointAngles::new(aj, bj)).unwrap();
        let start = layout
            .beta_capsule(i, JointAngles::new(ai, 175.0))
            .unwrap()
            .clearance_to(&cap_j);
        let end = layout
            .beta_capsule(i, JointAngles::new(ai, 20.0))
            .unwrap()
            .clearance_to(&cap_j);
        if start > 0.3 && end < -overlap_mm {
            return (ai, aj, bj);
        }
    }
    panic!("no colliding pose found");
}

/// What one contact run showed, ticks counted from the move command.
#[derive(Debug, Clone, Copy, PartialEq)]
struct ContactRun {
    /// First tick with the capsules in contact.
    contact: Option<u32>,
    /// First tick at which the mover's field led its rotor by more than 150 deg electrical
    /// (the first pole slip begins: the arm is blocked).
    first_slip: Option<u32>,
    /// Tick at which the firmware latched the collision.
    detected: Option<u32>,
    /// Mover's further joint travel in the move's direction after detection, deg.
    travel_after_detection_deg: f64,
    /// Mover's spring-back against the move's direction after detection, deg (the bent
    /// arms push the braked one back).
    spring_back_deg: f64,
    /// Largest rise of the mover's current above its detector's baseline after the first
    /// slip, mA.
    slip_rise_ma: f64,
    /// Neighbour's joint displacement over the run, deg.
    neighbour_pushed_deg: f64,
    /// Largest field-to-rotor lead of the mover before / during contact, electrical deg.
    free_lead_deg: f64,
    contact_lead_deg: f64,
}

/// Opens beta of one robot towards a neighbour on another board of a module at `speed_deg_s`
/// (acceleration 1800 deg/s^2), the capsules overlapping by `overlap_mm` at the end of the
/// move; the neighbour holds its rotors. Default firmware thresholds on both.
fn contact_run(speed_deg_s: f64, overlap_mm: f64) -> ContactRun {
    let layout = Layout::module(InstrumentConfig::tessera()).unwrap();
    let n = layout.neighbours();
    let (i, j) = n.pairs().find(|(a, b)| a / 21 != b / 21).unwrap();
    let (ai, aj, bj) = collision_poses(&layout, i, j, overlap_mm);
    // The test addresses the robots by node id: ids written as a finished discovery leaves them.
    let cfg = BoardConfig {
        preassign_ids: true,
        ..BoardConfig::default()
    };
    let mut plane = FocalPlane::new(layout, &cfg, 5).unwrap();
    for (r, a, b) in [(i, ai, 175.0), (j, aj, bj)] {
        let (board, p) = plane.board_of(r).unwrap();
        board.mcus[p].axes[0].place(a);
        board.mcus[p].axes[1].place(b);
    }
    plane.boot().unwrap();
    for r in [i, j] {
        let jt = plane.oracle().joints_deg()[r];
        send(
            &mut plane,
            r,
            Request::SetPosition {
                alpha: JointAngle((jt[0] * 2000.0).round() as i32),
                beta: JointAngle((jt[1] * 2000.0).round() as i32),
            },
        );
        send(
            &mut plane,
            r,
            Request::DriveMode {
                alpha: AxisDrive::Hold,
                beta: AxisDrive::Hold,
            },
        );
    }
    plane.advance(20_000_000);
    let v = (speed_deg_s * 100.0).round() as i32;
    for (key, value) in [(ConfigKey::MaxSpeed, v), (ConfigKey::MaxAccel, 18_000)] {
        send(
            &mut plane,
            i,
            Request::ConfigWrite {
                key,
                axis: AxisSel::Beta,
                value,
            },
        );
        plane.advance(1_000_000);
    }
    send(
        &mut plane,
        i,
        Request::GoToAbsolute {
            alpha: None,
            beta: Some(JointAngle(40_000)),
        },
    );
    let j_start = plane.oracle().joints_deg()[j];
    let mut run = ContactRun {
        contact: None,
        first_slip: None,
        detected: None,
        travel_after_detection_deg: 0.0,
        spring_back_deg: 0.0,
        slip_rise_ma: 0.0,
        neighbour_pushed_deg: 0.0,
        free_lead_deg: 0.0,
        contact_lead_deg: 0.0,
    };
    let mut at_detection = 0.0;
    for k in 0..60_000u32 {
        plane.advance(500_000);
        let touching = plane.contact_stats.contact_ticks > 0;
        let (board, p) = plane.board_of(i).unwrap();
        let m = &board.mcus[p];
        let d = (f64::from(m.fw.axes[1].last_angle.to_deg()).to_radians()
            - m.axes[1].rotor_electrical_rad())
        .to_degrees();
        let lead = (d + 180.0).rem_euclid(360.0) - 180.0;
        let moving = m.fw.axes[1].is_moving();
        if touching {
            run.contact.get_or_insert(k);
            run.contact_lead_deg = run.contact_lead_deg.max(lead.abs());
            // The rotor falling 150 deg behind the field (free motion: < 30 deg): it slips.
            if lead.abs() > 150.0 {
                run.first_slip.get_or_insert(k);
            }
        } else if k > 400 && moving {
            run.free_lead_deg = run.free_lead_deg.max(lead.abs());
        }
        if run.first_slip.is_some() && run.detected.is_none() {
            let a = &m.fw.axes[1];
            let rise = f64::from(a.current.raw_ma() - a.collision_baseline_ma());
            run.slip_rise_ma = run.slip_rise_ma.max(rise);
        }
        let joint = m.joints_deg()[1];
        if run.detected.is_none() && m.fw.axes[1].collision {
            run.detected = Some(k);
            at_detection = joint;
        }
        if run.detected.is_some() {
            // The move runs towards smaller beta.
            run.travel_after_detection_deg =
                run.travel_after_detection_deg.max(at_detection - joint);
            run.spring_back_deg = run.spring_back_deg.max(joint - at_detection);
        }
        if !moving && k > 100 && run.detected.is_none_or(|t| k > t + 200) {
            break;
        }
    }
    let j_end = plane.oracle().joints_deg()[j];
    run.neighbour_pushed_deg = (j_end[0] - j_start[0]).abs() + (j_end[1] - j_start[1]).abs();
    run
}

#[test]
fn a_blocked_beta_arm_is_detected_and_braked() {
    // The neighbour's arm overlaps the end pose by > 1 mm: the contact force needed to bend
    // the arms that far (> 20 N) exceeds what the mover's pull-out torque can push (~5 N at
    // the arm), so the mover blocks and slips poles.
    for speed in [30.0, 180.0] {
        let r = contact_run(speed, 1.0);
        eprintln!("blocked contact at {speed} deg/s: {r:?}");
        let contact = r.contact.expect("the arms never touched");
        let detected = r.detected.expect("collision not detected");
        assert!(detected > contact, "detected before the contact");
        let slip = r.first_slip.expect("the mover never slipped");
        // Sustained: a few slips, well within the 64-tick window at 30 deg/s.
        assert!(detected >= slip && detected - slip < 80, "{r:?}");
        // Braked: the arm goes no further into the neighbour than the rotor's coast (< 0.05
        // deg at the joint); the bent arms then push it back.
        assert!(r.travel_after_detection_deg < 0.05, "{r:?}");
    }
}

/// The same at 10 deg/s (slow: 13 s of virtual time on a module): detection does not need
/// speed, only the latency grows (the field must run on to the slip).
#[test]
#[ignore = "slow: .ci/run runs it with the suite"]
fn a_blocked_beta_arm_is_detected_at_10_deg_s() {
    let r = contact_run(10.0, 1.0);
    eprintln!("blocked contact at 10 deg/s: {r:?}");
    let slip = r.first_slip.expect("the mover never slipped");
    let detected = r.detected.expect("collision not detected");
    assert!(detected >= slip && detected - slip < 80, "{r:?}");
    assert!(r.travel_after_detection_deg < 0.05, "{r:?}");
}

#[test]
fn an_arm_pushing_a_yielding_neighbour_loads_its_motor_but_stays_below_detection() {
    // The shallow overlap (0.2 mm): the mover bends the arms and pushes the held neighbour
    // with less than its pull-out torque. The load angle grows, the current does not show it
    // (BENCHMARKS.md: the physics limit of DC-link detection in open-loop drive).
    let r = contact_run(30.0, 0.2);
    eprintln!("yielding contact at 30 deg/s: {r:?}");
    assert!(r.contact.is_some(), "the arms never touched");
    assert!(
        r.contact_lead_deg > r.free_lead_deg + 5.0,
        "load angle {:.1} vs free {:.1}",
        r.contact_lead_deg,
        r.free_lead_deg
    );
    assert!(r.neighbour_pushed_deg > 0.01, "neighbour moved {r:?}");
    assert!(r.first_slip.is_none(), "the mover slipped: {r:?}");
}
