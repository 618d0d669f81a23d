//! The bus and the boards as ISO 11898-1 and the chip make them: identical frames from several
//! nodes are one frame on the wire, different data under one identifier is a bit error,
//! fault-confinement counters follow the error rate, and the CPU time of the tick and the
//! receive interrupt delays replies and can overrun the tick.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use tessera_protocol::msg::types::FaultKind;
use tessera_protocol::timing::frame_duration_ns;
use tessera_protocol::{Address, Message, NodeId, Reply, Request, Seq, Status, decode};
use tessera_twin::board::POSITIONERS;
use tessera_twin::can::ErrorState;
use tessera_twin::scenario::Bench;
use tessera_twin::segment::TICK_NS;
use tessera_twin::{Board, BoardConfig, CpuCost, Received, Segment};

/// One board of unassigned nodes (as they boot at first light), in the application.
fn unassigned_segment(seed: u64) -> Segment {
    let board = Board::new(
        BoardConfig::default(),
        0,
        0,
        &[[120.0, 150.0]; POSITIONERS],
        seed,
    )
    .unwrap();
    let mut seg = Segment::new(0, vec![board], seed);
    seg.power_on();
    for _ in 0..1000 {
        seg.advance(TICK_NS);
        if seg.boards[0].mcus.iter().all(|m| m.in_application()) {
            return seg;
        }
    }
    panic!("the board did not start its application");
}

fn frame(to: Address, seq: u32, req: Request) -> tessera_protocol::Frame {
    Message::request(to, Seq::wrapping(seq), req)
        .unwrap()
        .to_frame()
}

fn replies(r: &[Received]) -> Vec<Reply> {
    r.iter()
        .filter_map(|f| match decode(&f.frame) {
            Ok(Message::Reply { reply, .. }) => Some(reply),
            _ => None,
        })
        .collect()
}

#[test]
fn twenty_one_identical_answers_are_one_frame_on_the_wire() {
    let mut seg = unassigned_segment(1);
    assert!(seg.boards[0].mcus.iter().all(|m| m.fw.node.id.is_none()));
    let probe = Request::UidSearch {
        word: 0,
        bits: 0,
        value: 0,
    };
    seg.send(frame(Address::Unassigned, 1, probe));
    seg.advance(4 * TICK_NS);
    let got = seg.take_received();
    assert_eq!(got.len(), 1, "one answer on the wire: {got:?}");
    let s = seg.stats();
    assert_eq!((s.merged_frames, s.merged_transmitters), (1, 20));
    assert_eq!((s.error_frames, s.data_collisions), (0, 0));
    assert_eq!(s.delivered.replies, 1);
    // Every transmitter saw its frame acknowledged and took it off its mailbox.
    for m in &seg.boards[0].mcus {
        assert!(m.hw.tx.is_empty());
        assert_eq!(m.can.tec, 0);
    }
    // The bus carried the request and one answer, nothing more.
    let answer = got[0].frame;
    let busy = s.busy_ns;
    let expected = frame_duration_ns(&frame(Address::Unassigned, 1, probe), 1_000_000)
        + frame_duration_ns(&answer, 1_000_000);
    assert_eq!(busy, expected);
}

#[test]
fn one_identifier_with_different_data_collides_until_the_losers_turn_passive() {
    // A commissioning mistake: two nodes given one id. Their status answers differ (one has
    // declared positions), so each attempt is a bit error after arbitration.
    let mut b = Bench::uniform(BoardConfig::default(), 120.0, 150.0, 4).unwrap();
    let twin_id = NodeId::new(0, 0, 0).unwrap();
    let m1 = &mut b.board_mut().mcus[1];
    m1.fw.node.id = Some(twin_id);
    m1.fw.cmd_set_position([240_000, 300_000]).unwrap();
    b.seg
        .send(frame(Address::Node(twin_id), 9, Request::Status));
    b.advance_ticks(20);
    let got = b.seg.take_received();
    let s = b.seg.stats();
    // Both error-active: 16 destroyed attempts take both TECs to 128 (error-passive); then the
    // loser's error flag is recessive, the dominant answer goes through, and the loser sends
    // its own afterwards.
    assert_eq!(s.error_frames, 16, "{s}");
    assert_eq!(s.data_collisions, 17, "{s}");
    assert_eq!(replies(&got).len(), 2, "{got:?}");
    let (c0, c1) = (b.board().mcus[0].can, b.board().mcus[1].can);
    assert_eq!((c0.passive_count, c1.passive_count), (1, 1));
    assert_eq!(c0.max_tec.max(c1.max_tec), 136);
    assert_eq!(c0.tec.min(c1.tec), 127, "the winner is error-active again");
    assert_eq!(c0.tec.max(c1.tec), 135, "the loser stays passive");
    assert_eq!(s.bus_off_events, 0);
    // The other 19 nodes and the host counted the 16 receive errors, then 2 good frames.
    let rec = b.board().mcus[5].can;
    assert_eq!((rec.max_rec, rec.rec), (16, 14));
    assert_eq!(b.seg.host_errors.max_rec, 16);
}

/// 400 status requests at corruption probability `p`: host (TEC, REC) maxima and events.
fn poll_at_error_rate(p: f64) -> tessera_twin::BusStats {
    let mut b = Bench::uniform(BoardConfig::default(), 120.0, 150.0, 8).unwrap();
    b.seg.bus.faults.corrupt_probability = p;
    for i in 0..400u32 {
        let node = Address::Node(Bench::node((i % 21) as usize).unwrap());
        b.seg.send(frame(node, i, Request::Status));
        b.advance_ticks(1);
    }
    b.advance_ticks(40);
    b.seg.stats()
}

#[test]
fn error_counters_follow_the_error_rate() {
    // TEC rises by 8 per error and falls by 1 per success: a transmitter drifts towards
    // error-passive above 1 error in 9 attempts; REC (+1 / -1) only above 1 in 2.
    let low = poll_at_error_rate(0.02);
    assert!(low.error_frames > 2 && low.error_frames < 40, "{low}");
    assert!(low.max_tec >= 8 && low.max_tec < 128, "{low}");
    assert!(low.max_rec >= 1 && low.max_rec < 16, "{low}");
    assert_eq!((low.passive_events, low.bus_off_events), (0, 0), "{low}");
    let high = poll_at_error_rate(0.3);
    // The host sends every request: it reaches error-passive and bus-off, rejoins after
    // 128 x 11 recessive bits, and the polling goes on.
    assert!(high.passive_events >= 1, "{high}");
    assert!(high.bus_off_events >= 1, "{high}");
    assert!(high.max_tec > 255, "{high}");
    assert!(high.max_rec < 64, "receivers stay error-active: {high}");
    assert!(high.delivered.replies > 200, "{high}");
}

#[test]
fn a_reply_leaves_after_the_receive_handlers_measured_cpu_time() {
    let mut b = Bench::uniform(BoardConfig::default(), 120.0, 150.0, 2).unwrap();
    b.advance_ticks(2);
    let t0 = b.seg.now_ns();
    let req = frame(Address::Node(Bench::node(3).unwrap()), 5, Request::Status);
    b.seg.send(req);
    b.advance_ticks(2);
    let got = b.seg.take_received();
    assert_eq!(got.len(), 1);
    let req_bits = tessera_protocol::timing::frame_bits(&req).frame();
    let reply_bits = tessera_protocol::timing::frame_bits(&got[0].frame).frame();
    let req_eof = t0 + u64::from(req_bits) * 1000;
    let handler_ns = got[0].at_ns - req_eof - u64::from(reply_bits) * 1000;
    // Status: 1315 instructions x 1.3 cycles + 30 cycles of interrupt entry/exit at 170 MHz.
    let expected = CpuCost::default().frame_ns(&req);
    assert_eq!(expected, 10_232);
    assert_eq!(handler_ns, expected);
}

#[test]
fn at_170_mhz_the_board_keeps_its_tick_under_full_polling() {
    let mut b = Bench::uniform(BoardConfig::default(), 120.0, 150.0, 3).unwrap();
    let before = b.seg.cpu_stats();
    let t0 = b.seg.now_ns();
    // One status request every 310 us (a request and its answer take ~250 us of bus; the
    // 310 us step walks the answers through every 10 us phase of the tick).
    for i in 0..1000u32 {
        let node = Address::Node(Bench::node((i % 21) as usize).unwrap());
        b.seg.send(frame(node, i, Request::Status));
        b.seg.advance(310_000);
    }
    b.advance_ticks(4);
    let s = b.seg.cpu_stats();
    let elapsed = (b.seg.now_ns() - t0) as f64;
    let load = (s.busy_ns - before.busy_ns) as f64 / (elapsed * POSITIONERS as f64);
    // Holding tick 7.1 us per 500 us = 1.43 %, plus 48 status handlers of 10.2 us per node
    // in the 0.31 s: 0.16 %.
    assert!((0.0150..0.0165).contains(&load), "mean CPU load {load}");
    assert_eq!(s.lost_ticks, 0);
    // A tick waits at most for one receive handler in progress.
    assert!(s.late_ticks > 0 && s.max_tick_latency_ns <= 10_232, "{s:?}");
    assert_eq!(replies(&b.seg.take_received()).len(), 1000);
    for m in &b.board().mcus {
        assert!(!m.fw.status().contains(Status::TICK_OVERRUN));
    }
}

#[test]
fn a_request_flood_starves_the_answers_in_their_three_mailboxes() {
    // Requests outrank answers in arbitration (lower identifiers), so a host that queues 1000
    // at once gets only what the nodes' 3-deep transmit mailboxes held when it stopped.
    let mut b = Bench::uniform(BoardConfig::default(), 120.0, 150.0, 3).unwrap();
    for i in 0..1000u32 {
        let node = Address::Node(Bench::node((i % 21) as usize).unwrap());
        b.seg.send(frame(node, i, Request::Status));
    }
    b.advance_ticks(600);
    let s = b.seg.stats();
    assert_eq!(s.delivered.requests, 1000);
    assert_eq!(s.delivered.replies, 63, "{s}");
    assert_eq!(s.tx_queue_full, 1000 - 63, "{s}");
}

#[test]
fn a_cpu_too_slow_for_its_tick_overruns_and_the_host_sees_it() {
    // At 1 MHz the holding tick alone takes 1.2 ms: every tick overruns its 500 us period.
    let cfg = BoardConfig {
        cpu: CpuCost {
            clock_hz: 1e6,
            ..CpuCost::default()
        },
        ..BoardConfig::default()
    };
    let mut b = Bench::uniform(cfg, 120.0, 150.0, 6).unwrap();
    b.advance_ticks(20);
    let s = b.seg.cpu_stats();
    assert!(s.lost_ticks > 20 * 21 / 3, "{s:?}");
    assert!(s.late_ticks > 0, "{s:?}");
    let reports: Vec<Reply> = replies(&b.seg.take_received());
    let overruns = reports
        .iter()
        .filter(|r| {
            matches!(
                r,
                Reply::Fault {
                    kind: FaultKind::TickOverrun,
                    ..
                }
            )
        })
        .count();
    assert!(overruns >= 1, "no overrun report: {reports:?}");
    match b.ok(0, Request::Status).unwrap() {
        Reply::Status(st) => assert!(st.flags.contains(Status::TICK_OVERRUN), "{st:?}"),
        other => panic!("{other:?}"),
    }
    assert_eq!(b.board().mcus[0].can.state, ErrorState::Active);
}
