//! First light on the twin: the nodes boot without ids, the host finds every one by its UID
//! over CAN (the protocol's UID search, whose simultaneous answers merge on the wire) and gives
//! it the id of the board-test record; then the robots answer at their addresses.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeSet;

use tessera_geometry::Layout;
use tessera_host::engine::EngineConfig;
use tessera_host::transport::twin::lock;
use tessera_host::twin::{TwinConfig, TwinFocalPlane};
use tessera_protocol::{Request, Status};

fn module_twin(preassigned_ids: bool) -> (Layout, TwinFocalPlane) {
    let layout = Layout::preset("module").unwrap();
    let tw = TwinFocalPlane::new(
        &layout,
        &TwinConfig {
            preassigned_ids,
            seed: 3,
            ..TwinConfig::default()
        },
    )
    .unwrap();
    (layout, tw)
}

fn all_answer_with_ids(fp: &mut tessera_host::fleet::FocalPlane) -> usize {
    fp.status()
        .values()
        .filter(|s| {
            s.as_ref()
                .is_ok_and(|s| s.flags.contains(Status::NODE_ID_ASSIGNED))
        })
        .count()
}

#[test]
fn a_module_is_discovered_by_uid_and_every_robot_answers_at_its_address() {
    let (layout, tw) = module_twin(false);
    let mut fp = tw.unassigned_focal_plane(layout, EngineConfig::default());
    // Before first light nobody answers at its address.
    let st = fp.unicast(&[(0, Request::Status)]);
    assert!(st.values().all(|r| r.is_err()), "{st:?}");
    let fl = tw.first_light(&mut fp).unwrap();
    assert!(fl.problems().is_empty(), "{:?}", fl.problems());
    let seg = &fl.segments[0];
    assert_eq!(seg.assigned.len(), 63);
    assert!(seg.assigned.iter().all(|d| d.from_map));
    let uids: BTreeSet<[u8; 12]> = seg.assigned.iter().map(|d| d.uid).collect();
    assert_eq!(uids.len(), 63, "every UID found once");
    // The ids are those of the board-test record, so each robot sits where the host thinks.
    let record = &tw.board_test_record()[0];
    assert!(
        seg.assigned
            .iter()
            .all(|d| record.get(&d.uid) == Some(&d.node))
    );
    // 1 reset probe and 32 per UID word, plus the last bit's second try when it is 1: between
    // 97 and 100 probes per node, then one more reset probe that nobody answers.
    let per_node = (seg.probes - 1) as f64 / 63.0;
    assert!(
        (97.0..=100.0).contains(&per_node),
        "{per_node} probes per node"
    );
    // Bus time: a silent probe waits out the 0.5 ms timeout; an answered one ends when the
    // twin transport next hands frames over, at its 0.5 ms step: ~6,200 x 0.5 ms.
    assert!(
        (2.5..4.0).contains(&seg.elapsed_s),
        "{} s of bus time",
        seg.elapsed_s
    );
    assert_eq!(all_answer_with_ids(&mut fp), 63);
    // The search's simultaneous answers were merged on the wire: the reset probe alone is
    // answered by every node still unassigned at once.
    let stats = lock(&tw.plane).segments[0].stats();
    assert!(stats.merged_frames >= 63, "{stats}");
    assert!(stats.merged_transmitters >= 62 * 63 / 2, "{stats}");
    assert_eq!(stats.data_collisions, 0, "{stats}");
    assert_eq!(stats.error_frames, 0, "{stats}");
}

#[test]
fn the_focal_plane_runs_first_light_itself_unless_ids_are_preassigned() {
    for preassigned in [false, true] {
        let (layout, tw) = module_twin(preassigned);
        let t0 = tw.now_s();
        let mut fp = tw.focal_plane(layout, EngineConfig::default());
        let spent = tw.now_s() - t0;
        assert_eq!(all_answer_with_ids(&mut fp), 63);
        let merged = lock(&tw.plane).segments[0].stats().merged_frames;
        if preassigned {
            assert!(spent < 0.01 && merged == 0, "{spent} s, {merged} merged");
        } else {
            assert!(spent > 2.5 && merged > 0, "{spent} s, {merged} merged");
        }
    }
}

#[test]
fn first_light_searches_again_when_the_host_interface_loses_an_answer() {
    let (layout, tw) = module_twin(false);
    lock(&tw.plane).segments[0].bus.faults.host_drop_probability = 0.002;
    let mut fp = tw.unassigned_focal_plane(layout, EngineConfig::default());
    let fl = tw.first_light(&mut fp).unwrap();
    // A lost answer makes a search bit look like 1; the word's confirmation then fails and the
    // pass ends; the next pass finds the node again. A lost confirmation leaves a node with its
    // id that the search no longer sees.
    let problems = fl.problems();
    assert!(
        !problems.is_empty(),
        "no answer was lost: raise the drop rate"
    );
    let unconfirmed = problems
        .iter()
        .filter(|p| p.contains("did not confirm"))
        .count();
    assert_eq!(fl.assigned() + unconfirmed, 63, "{problems:?}");
    let drops = lock(&tw.plane).segments[0].stats().host_drops;
    assert!(
        drops >= problems.len() as u64,
        "{drops} drops, {problems:?}"
    );
    assert_eq!(all_answer_with_ids(&mut fp), 63);
}

/// First light on a full segment (756 nodes), printed for BENCHMARKS.md "Bus and boards":
/// `cargo test --release -p tessera-host --test first_light -- --ignored --nocapture`.
#[test]
#[ignore = "slow: first light of a 756-node segment, ~37 s of virtual time on the twin"]
fn first_light_of_a_segment() {
    let layout = Layout::preset("segment").unwrap();
    let tw = TwinFocalPlane::new(&layout, &TwinConfig::default()).unwrap();
    let mut fp = tw.unassigned_focal_plane(layout, EngineConfig::default());
    let wall = std::time::Instant::now();
    let fl = tw.first_light(&mut fp).unwrap();
    let stats = lock(&tw.plane).segments[0].stats();
    println!(
        "segment first light: {} nodes, {} probes, {:.2} s of bus time, {:.1} s wall\n{stats}",
        fl.assigned(),
        fl.probes(),
        fl.elapsed_s(),
        wall.elapsed().as_secs_f64()
    );
    assert_eq!(fl.assigned(), 756, "{:?}", fl.problems());
    assert!((30.0..45.0).contains(&fl.elapsed_s()), "{}", fl.elapsed_s());
}
