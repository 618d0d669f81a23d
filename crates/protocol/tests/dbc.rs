//! The DBC export parses with the `can-dbc` crate and describes every message exactly as the
//! codecs encode it.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use can_dbc::{ByteOrder, DBC, MessageId, MultiplexIndicator, ValueType};
use proptest::prelude::*;
use tessera_protocol::dbc::{self, DbcOptions, Entry, MESSAGES, Mux, write_dbc};
use tessera_protocol::*;

mod common;
use common::*;

fn node0() -> Address {
    Address::Node(NodeId::new(0, 0, 0).unwrap())
}

fn dbc_text(address: Address) -> String {
    let mut s = String::new();
    write_dbc(&mut s, address).unwrap();
    s
}

fn entries(opts: &DbcOptions<'_>) -> Vec<Entry> {
    let mut v = Vec::new();
    opts.entries(&mut |e| {
        v.push(e);
        Ok(())
    })
    .unwrap();
    v
}

fn entry_name(e: &Entry, qualified: bool) -> String {
    let mut s = String::new();
    e.name(qualified, &mut s).unwrap();
    s
}

#[test]
fn dbc_parses_and_matches_the_table() {
    let text = dbc_text(node0());
    let dbc = DBC::from_slice(text.as_bytes())
        .unwrap_or_else(|e| panic!("can-dbc refused the file: {e:?}"));
    let all = entries(&DbcOptions::masked(&[node0()]));
    assert_eq!(dbc.messages().len(), all.len());
    for e in &all {
        let id = e.id();
        let name = entry_name(e, false);
        let parsed = dbc
            .messages()
            .iter()
            .find(|p| *p.message_id() == MessageId::Extended(id))
            .unwrap_or_else(|| panic!("{name} missing (id {id:#x})"));
        assert_eq!(parsed.message_name(), &name);
        assert_eq!(*parsed.message_size(), u64::from(e.dlc), "{name} dlc");
        assert_eq!(parsed.signals().len(), e.signals.len(), "{name} signals");
        for (s, p) in e.signals.iter().zip(parsed.signals()) {
            assert_eq!(p.name(), s.name);
            assert_eq!(p.start_bit, u64::from(s.start), "{name}.{}", s.name);
            assert_eq!(p.signal_size, u64::from(s.len), "{name}.{}", s.name);
            assert_eq!(*p.byte_order(), ByteOrder::LittleEndian);
            assert_eq!(
                *p.value_type() == ValueType::Signed,
                s.signed,
                "{name}.{}",
                s.name
            );
            assert!((p.factor - s.factor).abs() < 1e-12, "{name}.{}", s.name);
            let mux = match p.multiplexer_indicator() {
                MultiplexIndicator::Plain => Mux::Plain,
                MultiplexIndicator::Multiplexor => Mux::Switch,
                MultiplexIndicator::MultiplexedSignal(k) => Mux::Case(*k as u8),
                other => panic!("unexpected {other:?}"),
            };
            assert_eq!(mux, s.mux);
        }
    }
}

#[test]
fn masked_lookup_tells_every_reply_code_apart() {
    let all = entries(&DbcOptions::masked(&[node0()]));
    let mut keys: Vec<u32> = all.iter().map(|e| e.id() & dbc::DBC_MASK).collect();
    keys.sort_unstable();
    let n = keys.len();
    keys.dedup();
    assert_eq!(keys.len(), n, "two messages share a masked identifier");
    // A refusal from any node, any sequence, finds the refusal message, not the acknowledgement.
    let other = NodeId::new(7, 2, 13).unwrap();
    let f = Message::reply_from(
        other,
        CommandCode::Arm,
        Seq::new(41).unwrap(),
        ReplyCode::NotDatumed,
        Reply::Rejected(Status::COLLISION_ALPHA),
    )
    .unwrap()
    .to_frame();
    let hit = all
        .iter()
        .find(|e| e.id() == f.id() & dbc::DBC_MASK | (e.id() & !dbc::DBC_MASK))
        .unwrap();
    assert_eq!(entry_name(hit, false), "arm_rep_not_datumed");
    assert_eq!((hit.dlc, hit.signals), (4, dbc::REFUSAL));
    // Receipts keep their typed payload whatever the code, as the codec reads them.
    let receipt = dbc::reply_layout(CommandCode::TrajectoryEnd, ReplyCode::Incomplete).unwrap();
    assert_eq!(receipt.0, 8);
    assert_eq!(receipt.1[0].name, "received");
}

#[test]
fn exact_file_covers_every_address_sequence_and_code() {
    let n = Address::Node(NodeId::new(11, 2, 20).unwrap());
    let addrs = [node0(), n, Address::Segment, Address::Unassigned];
    let opts = DbcOptions {
        addresses: &addrs,
        seqs: 0..=63,
    };
    let mut text = String::new();
    dbc::write_dbc_with(&mut text, &opts).unwrap();
    let dbc = DBC::from_slice(text.as_bytes()).unwrap();
    let all = entries(&opts);
    assert_eq!(dbc.messages().len(), all.len());
    let mut ids: Vec<u32> = all.iter().map(Entry::id).collect();
    ids.sort_unstable();
    ids.dedup();
    assert_eq!(ids.len(), all.len(), "identifiers repeat");
    let mut names: Vec<String> = all.iter().map(|e| entry_name(e, true)).collect();
    names.sort();
    names.dedup();
    assert_eq!(names.len(), all.len(), "names repeat");
    // Every request to, and reply from, node m11.b2.p20 with sequence 37 has its identifier.
    let want = Header::reply(
        CommandCode::Status,
        n,
        Seq::new(37).unwrap(),
        ReplyCode::Busy,
    );
    assert!(ids.binary_search(&want.to_raw()).is_ok());
    let want = Header::request(CommandCode::Stop, Address::Segment, Seq::new(63).unwrap());
    assert!(ids.binary_search(&want.to_raw()).is_ok());
    // No group sends replies; the segment receives only broadcastable requests.
    assert!(all.iter().all(|e| e.address != Some(Address::Segment)
        || (e.message.direction == Direction::ToNode && e.message.command.info().broadcast)));
}

#[test]
fn ranges_are_exact_integers() {
    let text = dbc_text(node0());
    assert!(
        !text.contains("18446744073709552000"),
        "a 64-bit maximum rounded through f64"
    );
    assert!(text.contains(" SG_ received : 0|64@1+ (1,0) [0|18446744073709551615] "));
    assert!(text.contains(" SG_ alpha : 0|32@1- (0.0005,0) [-1073741.824|1073741.8235] \"deg\""));
    assert!(text.contains(" SG_ status : 0|32@1+ (1,0) [0|4294967295] "));
}

#[test]
fn firmware_version_is_major_minor_patch() {
    let n = NodeId::new(0, 0, 0).unwrap();
    let f = Message::reply_from(
        n,
        CommandCode::Identify,
        Seq::default(),
        ReplyCode::Ok,
        Reply::Identity(Identity::Version {
            firmware: FirmwareVersion::new(3, 14, 1592),
            protocol: 2,
            program: Program::Application,
        }),
    )
    .unwrap()
    .to_frame();
    let m = dbc::message(CommandCode::Identify, Direction::ToHost).unwrap();
    let get = |name: &str| {
        let s = m.signals.iter().find(|s| s.name == name).unwrap();
        extract(f.data(), s.start, s.len, s.signed)
    };
    assert_eq!(
        (
            get("firmware_major"),
            get("firmware_minor"),
            get("firmware_patch")
        ),
        (3, 14, 1592)
    );
}

#[test]
fn every_command_has_its_messages() {
    for c in COMMANDS {
        let has = |d: Direction| {
            MESSAGES
                .iter()
                .any(|m| m.command == c.code && m.direction == d)
        };
        match c.origin {
            Origin::Host => {
                assert!(has(Direction::ToNode), "{} request", c.name);
                assert_eq!(has(Direction::ToHost), c.replies, "{} reply", c.name);
            }
            Origin::Node => assert!(
                has(Direction::ToHost) && !has(Direction::ToNode),
                "{}",
                c.name
            ),
        }
    }
}

#[test]
fn dbc_for_another_node_uses_its_address() {
    let n = Address::Node(NodeId::new(11, 2, 20).unwrap());
    let text = dbc_text(n);
    let dbc = DBC::from_slice(text.as_bytes()).unwrap();
    let status_rep = Header::reply(CommandCode::Status, n, Seq::default(), ReplyCode::Ok).to_raw();
    assert!(
        dbc.messages()
            .iter()
            .any(|m| *m.message_id() == MessageId::Extended(status_rep))
    );
}

/// Extracts a little-endian bit field.
fn extract(data: &[u8], start: u8, len: u8, signed: bool) -> i128 {
    let mut v: u128 = 0;
    for (i, b) in data.iter().enumerate() {
        v |= u128::from(*b) << (8 * i);
    }
    let raw = (v >> start) & ((1u128 << len) - 1);
    if signed && raw >> (len - 1) & 1 == 1 {
        raw as i128 - (1i128 << len)
    } else {
        raw as i128
    }
}

#[test]
fn signal_values_mean_what_the_codec_means() {
    let n = NodeId::new(3, 1, 7).unwrap();
    let f = Message::request(
        Address::Node(n),
        Seq::default(),
        Request::GoToAbsolute {
            alpha: Some(JointAngle::from_deg(123.25)),
            beta: Some(JointAngle::from_deg(-45.5)),
        },
    )
    .unwrap()
    .to_frame();
    let m = MESSAGES
        .iter()
        .find(|m| m.command == CommandCode::GoToAbsolute && m.direction == Direction::ToNode)
        .unwrap();
    let alpha = &m.signals[0];
    let beta = &m.signals[1];
    assert_eq!(
        extract(f.data(), alpha.start, alpha.len, alpha.signed) as f64 * alpha.factor,
        123.25
    );
    assert_eq!(
        extract(f.data(), beta.start, beta.len, beta.signed) as f64 * beta.factor,
        -45.5
    );

    let t = Telemetry {
        current_alpha_ma: -120,
        current_beta_ma: 45,
        supply_mv: 3300,
        mcu_temp_c: -5,
        driver_temp_c: 41,
    };
    let f = Message::reply_from(
        n,
        CommandCode::Telemetry,
        Seq::default(),
        ReplyCode::Ok,
        Reply::Telemetry(t),
    )
    .unwrap()
    .to_frame();
    let m = MESSAGES
        .iter()
        .find(|m| m.command == CommandCode::Telemetry && m.direction == Direction::ToHost)
        .unwrap();
    let got: Vec<i128> = m
        .signals
        .iter()
        .map(|s| extract(f.data(), s.start, s.len, s.signed))
        .collect();
    assert_eq!(got, vec![-120, 45, 3300, -5, 41]);

    let st = Status::MOVING_BETA | Status::POSITION_RESTORED;
    let rep = StatusReport {
        flags: st,
        selected_slot: 2,
        stored_trajectories: 9,
        temperature_c: 30,
        last_fault: 0,
    };
    let f = Message::reply_from(
        n,
        CommandCode::Status,
        Seq::default(),
        ReplyCode::Ok,
        Reply::Status(rep),
    )
    .unwrap()
    .to_frame();
    let m = MESSAGES
        .iter()
        .find(|m| m.command == CommandCode::Status && m.direction == Direction::ToHost)
        .unwrap();
    for s in m.signals {
        let v = extract(f.data(), s.start, s.len, s.signed);
        let expect = match s.name {
            "MOVING_BETA" | "POSITION_RESTORED" => 1,
            "selected_slot" => 2,
            "stored_trajectories" => 9,
            "temperature" => 30,
            _ => 0,
        };
        assert_eq!(v, expect, "{}", s.name);
    }
}

/// Bits a codec sets must be covered by the DBC signals of that message (in the active
/// multiplexer case), and signals of one case never overlap.
fn check_coverage(frame: &Frame) -> Result<(), String> {
    let id = frame.id();
    let (command, direction) = match Id::from_raw(id).unwrap() {
        Id::Routed(h) => (h.command, h.direction),
        Id::Bulk(_) => (CommandCode::UpdateData, Direction::ToNode),
    };
    let m = MESSAGES
        .iter()
        .find(|m| m.command == command && m.direction == direction)
        .ok_or("no DBC message")?;
    let data = frame.data();
    let switch = m
        .signals
        .iter()
        .find(|s| s.mux == Mux::Switch)
        .map(|s| extract(data, s.start, s.len, false) as u8);
    let mut covered = 0u64;
    for s in m.signals.iter().filter(|s| match s.mux {
        Mux::Case(k) => Some(k) == switch,
        _ => true,
    }) {
        let mask = if s.len == 64 {
            u64::MAX
        } else {
            ((1u64 << s.len) - 1) << s.start
        };
        if covered & mask != 0 {
            return Err(format!("{} overlaps", s.name));
        }
        covered |= mask;
    }
    let mut set = 0u64;
    for (i, b) in data.iter().enumerate() {
        set |= u64::from(*b) << (8 * i);
    }
    if usize::from(m.dlc) != data.len()
        && !matches!(
            Reply::decode(command, ReplyCode::BadPayload, data),
            Ok(Reply::Rejected(_))
        )
    {
        return Err(format!("dlc {} but frame has {}", m.dlc, data.len()));
    }
    if set & !covered != 0 {
        return Err(format!("bits {:#x} not described", set & !covered));
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn requests_are_fully_described(req in request()) {
        let n = NodeId::new(0, 0, 0).unwrap();
        let f = Message::request(Address::Node(n), Seq::default(), req).unwrap().to_frame();
        prop_assert_eq!(check_coverage(&f), Ok(()));
    }

    #[test]
    fn ok_replies_are_fully_described((command, code, rep) in reply()) {
        prop_assume!(code.is_ok());
        let n = NodeId::new(0, 0, 0).unwrap();
        let f = Message::reply_from(n, command, Seq::default(), code, rep).unwrap().to_frame();
        prop_assert_eq!(check_coverage(&f), Ok(()));
    }
}
