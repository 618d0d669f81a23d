//! The speed work's guarantees at plane level: the parallel split never changes a result,
//! and the cruise reduction agrees with the full model on firmware-driven moves of a module.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use tessera_geometry::{InstrumentConfig, Layout};
use tessera_twin::bench::{moving_plane, moving_robots};
use tessera_twin::{BoardConfig, FocalPlane, ParallelSplit};

fn module_plane(cruise: bool) -> FocalPlane {
    let layout = Layout::module(InstrumentConfig::tessera()).unwrap();
    let cfg = BoardConfig {
        cruise,
        ..BoardConfig::default()
    };
    moving_plane(layout, &cfg, 5, 40).unwrap()
}

fn bits(joints: &[[f64; 2]]) -> Vec<[u64; 2]> {
    joints.iter().map(|j| j.map(f64::to_bits)).collect()
}

#[test]
fn the_parallel_split_does_not_change_the_result() {
    let mut runs = Vec::new();
    for split in [
        ParallelSplit::Serial,
        ParallelSplit::Boards,
        ParallelSplit::Segments,
    ] {
        let mut p = module_plane(true);
        p.split = split;
        p.advance(200 * 500_000);
        runs.push((bits(&p.oracle().joints_deg()), p.contact_stats));
    }
    assert_eq!(runs[0], runs[1]);
    assert_eq!(runs[0], runs[2]);
    // On one thread too (rayon's pool of one).
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let one = pool.install(|| {
        let mut p = module_plane(true);
        p.advance(200 * 500_000);
        (bits(&p.oracle().joints_deg()), p.contact_stats)
    });
    assert_eq!(runs[0], one);
}

/// The plane's robots start at random true angles while their firmware believes them at
/// (90, 170) deg, so some of the go-tos run into a hard stop: a stall with pole slips is
/// chaotic (two runs that differ by 1e-5 deg before the stop leave it in different slip
/// phases, as would the full model with different rounding), and the full model runs there
/// anyway. Axes that come within 2 deg of a stop during the window are therefore compared
/// only until then.
#[test]
fn cruise_agrees_with_the_full_model_on_a_module_of_firmware_moves() {
    let mut full = module_plane(false);
    let mut fast = module_plane(true);
    let axes = BoardConfig::default().axes;
    let near_stop = |k: usize, deg: f64| {
        let j = &axes[k].joint;
        deg < j.stop_min_deg + 2.0 || deg > j.stop_max_deg - 2.0
    };
    let n = full.robot_count();
    let mut excluded = vec![[false; 2]; n];
    let mut worst: f64 = 0.0;
    // The go-to lasts ~6.5 s; compare over 1 s of it, every 50 ms.
    for _ in 0..20 {
        full.advance(100 * 500_000);
        fast.advance(100 * 500_000);
        for (r, (a, b)) in full
            .oracle()
            .joints_deg()
            .iter()
            .zip(fast.oracle().joints_deg())
            .enumerate()
        {
            for k in 0..2 {
                excluded[r][k] |= near_stop(k, a[k]) || near_stop(k, b[k]);
                if !excluded[r][k] {
                    worst = worst.max((a[k] - b[k]).abs());
                }
            }
        }
    }
    let (cruised, ticks) = fast
        .segments
        .iter()
        .flat_map(|s| &s.boards)
        .flat_map(|b| &b.mcus)
        .flat_map(|m| &m.axes)
        .fold((0, 0), |(c, t), a| {
            (
                c + a.cruise_ticks,
                t + a.cruise_ticks + a.full_ticks + a.fast_ticks,
            )
        });
    let stopped = excluded.iter().flatten().filter(|x| **x).count();
    eprintln!(
        "cruise {cruised} of {ticks} axis-ticks; worst joint difference {worst:.2e} deg over \
         {} axes ({stopped} reached a stop)",
        2 * n - stopped
    );
    assert_eq!(moving_robots(&fast), 63);
    assert!(cruised * 2 > ticks, "cruise took {cruised} of {ticks}");
    assert!(stopped < n, "most axes stay clear of the stops");
    // Stated tolerance: 5e-4 deg (0.07 um at the fibre), as on the axis alone.
    assert!(worst < 5e-4, "joints differ by {worst:.2e} deg");
}
