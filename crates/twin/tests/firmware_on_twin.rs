//! The unmodified firmware on the twin's boards, driven over CAN: boot, sync-line start,
//! watchdog, brown-out, bus faults, determinism.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use tessera_firmware::hw::BridgeMode;
use tessera_protocol::trajectory::{TrajectoryUpload, Waypoint};
use tessera_protocol::{JointAngle, Reply, Request, Ticks};
use tessera_twin::BoardConfig;
use tessera_twin::scenario::Bench;
use tessera_twin::supply::PvdSource;

fn bench(seed: u64) -> Bench {
    Bench::uniform(BoardConfig::default(), 120.0, 150.0, seed).unwrap()
}

#[test]
fn every_node_answers_status_over_can() {
    let mut b = bench(1);
    for p in 0..21 {
        match b.ok(p, Request::Status).unwrap() {
            Reply::Status(s) => assert_eq!(s.last_fault, 0, "node {p}"),
            other => panic!("node {p}: {other:?}"),
        }
    }
    let s = b.seg.stats();
    assert_eq!(s.delivered.requests, 21);
    assert_eq!(s.delivered.replies, 21);
    assert_eq!(s.error_frames, 0);
}

#[test]
fn sync_line_starts_all_21_in_the_same_tick() {
    let mut b = bench(2);
    b.declare_true_positions(1000).unwrap();
    for p in 0..21 {
        let j = b
            .board()
            .mcu(p)
            .unwrap()
            .fw
            .axes
            .iter()
            .map(|a| a.position.round() as i32)
            .collect::<Vec<_>>();
        let up = TrajectoryUpload::new(
            3,
            JointAngle(j[0]),
            &[Waypoint {
                t: Ticks(400),
                angle: JointAngle(j[0] + 6000),
            }],
            JointAngle(j[1]),
            &[Waypoint {
                t: Ticks(400),
                angle: JointAngle(j[1] - 6000),
            }],
        )
        .unwrap();
        b.upload(p, &up).unwrap();
        b.arm_sync(p, 3).unwrap();
    }
    let before: Vec<[f64; 2]> = b.board().joints_deg();
    // The pulse falls 137 us after a tick.
    let t = b.seg.now_ns() + 137_000;
    b.seg.sync_pulse(0, t).unwrap();
    let mut first_tick = [None; 21];
    for k in 0..20 {
        b.advance_ticks(1);
        for (p, f) in first_tick.iter_mut().enumerate() {
            if f.is_none() && b.board().mcu(p).unwrap().fw.axes[0].is_moving() {
                *f = Some(k);
            }
        }
    }
    assert!(
        first_tick
            .iter()
            .all(|f| *f == first_tick[0] && f.is_some()),
        "{first_tick:?}"
    );
    b.advance_ticks(600);
    for (p, (a, z)) in b.board().joints_deg().iter().zip(&before).enumerate() {
        assert!(
            (a[0] - z[0] - 3.0).abs() < 0.7,
            "robot {p} alpha moved {:.3}",
            a[0] - z[0]
        );
        assert!(
            (a[1] - z[1] + 3.0).abs() < 0.7,
            "robot {p} beta moved {:.3}",
            a[1] - z[1]
        );
    }
    assert_eq!(b.board().sync_pulses, 1);
}

#[test]
fn a_stalled_control_loop_trips_the_watchdog_and_the_axes_come_back_braked() {
    let mut b = bench(3);
    b.declare_true_positions(1000).unwrap();
    assert_eq!(
        b.board().mcu(7).unwrap().hw.bridge,
        [BridgeMode::Driving; 2]
    );
    b.board_mut().hang(7).unwrap();
    // 49 ms: not yet.
    b.advance_ticks(97);
    assert_eq!(b.board().mcu(7).unwrap().stats.watchdog_resets, 0);
    b.advance_ticks(10);
    let m = b.board().mcu(7).unwrap();
    assert_eq!(m.stats.watchdog_resets, 1);
    // The bootloader runs first (200 ms boot window), bridges braked from reset on.
    assert!(!m.in_application());
    assert_eq!(m.hw.bridge, [BridgeMode::Brake; 2]);
    b.advance_ticks(500);
    let m = b.board().mcu(7).unwrap();
    assert!(m.in_application());
    assert!(m.fw.flags.watchdog_reset);
    assert_eq!(m.hw.bridge, [BridgeMode::Brake; 2]);
    // Its neighbours never noticed.
    assert_eq!(b.board().mcu(6).unwrap().stats.watchdog_resets, 0);
    assert_eq!(
        b.board().mcu(6).unwrap().hw.bridge,
        [BridgeMode::Driving; 2]
    );
    // The host hears about it.
    match b.ok(7, Request::Status).unwrap() {
        Reply::Status(s) => assert!(s.flags.contains(tessera_protocol::Status::WATCHDOG_RESET)),
        other => panic!("{other:?}"),
    }
}

#[test]
fn identical_seeds_give_bit_identical_runs() {
    let run = |parallel: bool| {
        let mut b = bench(9);
        b.seg.parallel = parallel;
        b.declare_true_positions(1000).unwrap();
        for p in 0..21 {
            b.ok(
                p,
                Request::GoToRelative {
                    alpha: JointAngle(4000),
                    beta: JointAngle(-3000),
                },
            )
            .unwrap();
        }
        b.advance_ticks(800);
        let joints: Vec<[u64; 2]> = b
            .board()
            .joints_deg()
            .iter()
            .map(|j| [j[0].to_bits(), j[1].to_bits()])
            .collect();
        let adc: Vec<_> = b.board().mcus.iter().map(|m| m.hw.adc).collect();
        (joints, adc, b.seg.stats())
    };
    let a = run(true);
    let c = run(false);
    assert_eq!(a, c);
}

/// Cuts the 12 V input `cut_after_ticks` into a 6 deg go-to of every robot, restores it 40 ms
/// later, and returns per robot the change of (firmware position - true joint) across the
/// power cycle in degrees (before the cut the difference is the gear's backlash and the load
/// angle), whether the firmware reports the position restored, and the torn flash operations.
pub fn brownout_during_move(
    seed: u64,
    cut_after_ticks: u64,
    pvd: PvdSource,
) -> Vec<([f64; 2], bool, u64)> {
    let mut cfg = BoardConfig::default();
    cfg.supply.pvd_source = pvd;
    let mut b = Bench::uniform(cfg, 120.0, 150.0, seed).unwrap();
    b.declare_true_positions(1000).unwrap();
    for p in 0..21 {
        b.ok(
            p,
            Request::GoToRelative {
                alpha: JointAngle(12_000),
                beta: JointAngle(-12_000),
            },
        )
        .unwrap();
    }
    b.advance_ticks(cut_after_ticks);
    let diff = |m: &tessera_twin::Mcu| {
        let j = m.joints_deg();
        [
            m.fw.axes[0].position as f64 / 2000.0 - j[0],
            m.fw.axes[1].position as f64 / 2000.0 - j[1],
        ]
    };
    let t = b.seg.now_ns() / 1000;
    b.board_mut().set_supply_profile(vec![
        (t, 12.0),
        (t + 100, 0.0),
        (t + 40_000, 0.0),
        (t + 40_500, 12.0),
    ]);
    // The state at the instant the firmware saves: one tick later at most.
    b.advance_ticks(1);
    let before: Vec<[f64; 2]> = b.board().mcus.iter().map(diff).collect();
    b.advance_ticks(800);
    (0..21)
        .map(|p| {
            let m = b.board().mcu(p).unwrap();
            let d = diff(m);
            (
                [d[0] - before[p][0], d[1] - before[p][1]],
                m.fw.flags.position_restored,
                m.hw.flash.stats.torn_ops,
            )
        })
        .collect()
}

/// Restored-position error at the fibre tip for a joint error pair, um (3.6 mm lever for
/// alpha, 1.8 mm for beta: the worst case).
fn tip_um(err: [f64; 2]) -> f64 {
    err[0].abs().to_radians() * 3600.0 + err[1].abs().to_radians() * 1800.0
}

/// Brown-outs at `instants` random instants (seeded) of the 6 deg move, 5-450 ticks after it
/// started (the move takes ~400): per instant, the worst robot's restored-position error at
/// the tip (um), how many robots restored a position, and how many saves were torn.
fn brownouts_at_random_instants(
    pvd: PvdSource,
    instants: usize,
    seed: u64,
) -> Vec<(u64, f64, usize, u64)> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..instants)
        .map(|k| {
            let at = rng.random_range(5..450u64);
            let r = brownout_during_move(seed + k as u64, at, pvd);
            let worst = r.iter().map(|(e, _, _)| tip_um(*e)).fold(0.0, f64::max);
            let restored = r.iter().filter(|(_, ok, _)| *ok).count();
            let torn = r.iter().map(|(_, _, t)| *t).sum();
            (at, worst, restored, torn)
        })
        .collect()
}

#[test]
fn brownout_with_a_power_fail_warning_restores_the_position() {
    // The default design: PVD fed from the 12 V bulk at 9 V, ~1.9 ms of hold-up for the
    // 4-double-word save.
    assert!(matches!(
        tessera_twin::supply::SupplyParams::default().pvd_source,
        PvdSource::InputBulk(_)
    ));
    let r = brownout_during_move(4, 150, PvdSource::InputBulk(9.0));
    for (p, (err, restored, torn)) in r.iter().enumerate() {
        assert!(*restored, "robot {p} did not restore its position");
        assert_eq!(*torn, 0, "robot {p}: torn flash operations");
        // Tolerance: the rotor's coast after the brake plus the save's rounding to 1/2000 deg.
        assert!(
            err[0].abs() < 0.02 && err[1].abs() < 0.02,
            "robot {p}: {err:?}"
        );
    }
    for (at, worst, restored, torn) in
        brownouts_at_random_instants(PvdSource::InputBulk(9.0), 3, 40)
    {
        eprintln!(
            "input-bulk warning, cut {at} ticks into the move: worst tip error {worst:.2} um, {restored}/21 restored, {torn} torn"
        );
        assert!(restored == 21 && torn == 0 && worst < 1.5, "cut at {at}");
    }
}

#[test]
fn brownout_detected_on_vdd_alone_tears_the_save() {
    // The paper's design (PVD on Vdd at 2.9 V): the bulk is already at 3.2 V, 21 MCUs drain
    // it to the 1.7 V reset in ~130 us, less than the 4 x 82 us of programming. The firmware's
    // log survives the torn record and restores the previous one: the move is lost.
    let r = brownout_during_move(4, 150, PvdSource::Vdd);
    for (p, (err, restored, torn)) in r.iter().enumerate() {
        assert!(*torn > 0, "robot {p}: the save was not torn");
        assert!(*restored, "robot {p}: the older record must still be found");
        assert!(
            err[0] < -0.3,
            "robot {p}: restored the pre-move angle, error {err:?}"
        );
    }
}

/// Both designs at 20 random instants each (slow): the figures of BENCHMARKS.md "Validation".
#[test]
#[ignore = "slow: .ci/run runs it with the suite"]
fn brownouts_at_random_instants_both_designs() {
    for (name, pvd) in [
        (
            "input-bulk warning at 9 V (default)",
            PvdSource::InputBulk(9.0),
        ),
        ("PVD on Vdd at 2.9 V (paper)", PvdSource::Vdd),
    ] {
        let r = brownouts_at_random_instants(pvd, 20, 100);
        let worst = r.iter().map(|x| x.1).fold(0.0, f64::max);
        let restored: usize = r.iter().map(|x| x.2).sum();
        let torn: u64 = r.iter().map(|x| x.3).sum();
        let lost = r.iter().filter(|x| x.1 > 1.5).count();
        eprintln!(
            "{name}: 20 cuts x 21 robots: worst tip error {worst:.1} um, {restored}/420 restored, {torn} torn operations, {lost}/20 cuts with a robot off by > 1.5 um"
        );
        if matches!(pvd, PvdSource::InputBulk(_)) {
            assert!(worst < 1.5 && torn == 0 && restored == 420);
        } else {
            assert!(torn > 0);
        }
    }
}

#[test]
fn corrupted_frames_escalate_the_host_to_bus_off_and_it_recovers() {
    let mut b = bench(5);
    b.seg.bus.faults.corrupt_next = 40;
    // 32 errors take the host's TEC past 255 (bus-off), 128 x 11 bit times later it rejoins,
    // the last 8 corruptions pass, then the request goes through and is answered.
    let r = b.ok(3, Request::Status);
    let s = b.seg.stats();
    assert!(r.is_ok(), "{r:?}");
    assert_eq!(s.error_frames, 40);
    assert_eq!(s.retransmissions, 40);
    assert_eq!(s.bus_off_events, 1);
    assert_eq!(b.seg.host_errors.bus_off_count, 1);
}

#[test]
fn a_dead_transceiver_silences_the_board_and_the_host_sees_ack_errors() {
    let mut b = bench(6);
    b.board_mut().set_transceiver_ok(false);
    let r = b
        .request(
            tessera_protocol::Address::Node(Bench::node(0).unwrap()),
            Request::Status,
        )
        .unwrap();
    assert!(r.is_none());
    let s = b.seg.stats();
    assert!(s.ack_errors > 0 && s.ack_errors == s.error_frames);
    b.board_mut().set_transceiver_ok(true);
    b.advance_ticks(20);
    assert!(b.ok(0, Request::Status).is_ok());
}

#[test]
fn the_bootloader_runs_first_and_keeps_a_board_without_image_in_update_mode() {
    use tessera_protocol::msg::types::{IdentifyPage, Program};
    // Factory image: the application starts after the boot window (Bench waits for it).
    let mut b = bench(7);
    // The application hands over to the bootloader on request, which then stays.
    b.ok(2, Request::RebootToBootloader).unwrap();
    b.advance_ticks(1000);
    assert!(!b.board().mcu(2).unwrap().in_application());
    assert!(b.board().mcu(3).unwrap().in_application());
    // It answers as the bootloader, under the node id the application had saved.
    match b
        .ok(
            2,
            Request::Identify {
                page: IdentifyPage::Version,
            },
        )
        .unwrap()
    {
        Reply::Identity(tessera_protocol::Identity::Version { program, .. }) => {
            assert_eq!(program, Program::Bootloader)
        }
        other => panic!("{other:?}"),
    }
    // No image at all: Bench cannot get an application to start.
    let cfg = BoardConfig {
        factory_image_body: 0,
        ..BoardConfig::default()
    };
    assert!(Bench::uniform(cfg, 90.0, 90.0, 8).is_err());
}
