//! Standard CAN tools on a recorded twin session (`tessera protocol sample`): can-utils'
//! `log2asc`/`asc2log`, Wireshark's tshark with the generated dissector, cantools with an exact
//! DBC. Each tool's absence skips its test with a SKIPPED line, and fails it under `CI=true`
//! (`.ci/run` installs them all).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod support;

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use tessera_host::transport::candump::{Record, parse};
use tessera_protocol::dbc::{self, Entry};
use tessera_protocol::timing::frame_bits;
use tessera_protocol::{
    Address, CommandCode, Direction, Frame, Identity, Message, NodeId, Reply, ReplyCode, Request,
    Seq, decode,
};

const TESSERA: &str = env!("CARGO_BIN_EXE_tessera");
/// Bus-time zero of the sample (2023-11-14 22:13:20 UTC).
const EPOCH_S: u64 = 1_700_000_000;

fn dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("tessera-can-tools-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn tessera(args: &[&str]) -> String {
    let out = Command::new(TESSERA).args(args).output().unwrap();
    assert!(
        out.status.success(),
        "tessera {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// The recorded session, once per test process.
fn sample() -> &'static Path {
    static LOG: OnceLock<PathBuf> = OnceLock::new();
    LOG.get_or_init(|| {
        let p = dir().join("sample.log");
        let epoch = EPOCH_S.to_string();
        tessera(&[
            "protocol",
            "sample",
            "-o",
            p.to_str().unwrap(),
            "--epoch",
            &epoch,
        ]);
        p
    })
}

fn records(path: &Path) -> Vec<Record> {
    std::fs::read(path)
        .unwrap()
        .split(|c| *c == b'\n')
        .filter(|l| !l.is_empty())
        .map(|l| parse(l).unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(l))))
        .collect()
}

fn frames(path: &Path) -> Vec<(u64, Frame)> {
    records(path)
        .iter()
        .map(|r| (r.time_us, r.tessera_frame().unwrap()))
        .collect()
}

fn on_path(tool: &str) -> bool {
    support::runs("sh", &["-c", &format!("command -v {tool}")])
}

#[test]
fn the_recording_is_stamped_on_the_wire_on_its_epoch() {
    let f = frames(sample());
    assert!(f.len() > 300, "{} frames", f.len());
    let first = f[0].0;
    assert!(
        (EPOCH_S * 1_000_000..EPOCH_S * 1_000_000 + 2_000_000).contains(&first),
        "first line at {first} us, the epoch is {EPOCH_S} s"
    );
    // Two frames cannot end closer together than the second one's length on the wire: lines
    // stamped when queued (many host frames at one instant) would fail this.
    for w in f.windows(2) {
        let (a, b) = (w[0].0, w[1].0);
        let bits = u64::from(frame_bits(&w[1].1).frame());
        assert!(
            b >= a + bits - 1,
            "{} then {}: {a} -> {b} us",
            w[0].1,
            w[1].1
        );
    }
}

#[test]
fn log2asc_and_asc2log_round_trip_the_recording() {
    let present = on_path("log2asc") && on_path("asc2log");
    if !support::tool_present(
        present,
        "can-utils log2asc/asc2log",
        "apt-get install can-utils",
    ) {
        return;
    }
    let d = dir();
    let (asc, back) = (d.join("sample.asc"), d.join("back.log"));
    let run = |args: &[&str]| {
        let o = Command::new(args[0]).args(&args[1..]).output().unwrap();
        assert!(
            o.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    };
    let log = sample().to_str().unwrap();
    run(&["log2asc", "-I", log, "-O", asc.to_str().unwrap(), "twin0"]);
    let text = std::fs::read_to_string(&asc).unwrap();
    // log2asc writes its banner once for a log whose times start on an epoch (it repeated it on
    // every line of a log starting at 0 s).
    assert_eq!(text.lines().filter(|l| l.starts_with("date ")).count(), 1);
    assert_eq!(
        text.lines().filter(|l| l.starts_with("base hex")).count(),
        1
    );
    run(&[
        "asc2log",
        "-I",
        asc.to_str().unwrap(),
        "-O",
        back.to_str().unwrap(),
    ]);
    let (orig, round) = (frames(sample()), frames(&back));
    assert_eq!(orig.len(), round.len());
    for (a, b) in orig.iter().zip(&round) {
        assert_eq!(a.1, b.1);
        // asc2log re-bases the times on the banner's date; the intervals come back exactly.
        assert_eq!(a.0 - orig[0].0, b.0 - round[0].0, "{}", a.1);
    }
    // asc2log writes the direction field; every line still decodes.
    let notes = tessera(&["protocol", "decode", back.to_str().unwrap()]);
    let want = format!(
        "{} messages decoded, 0 error frames, 0 lines skipped",
        orig.len()
    );
    assert!(notes.contains(&want), "{notes}");
}

/// The name the DBC and the dissector give a routed frame's message.
fn message_name(m: &Message, qualified: bool) -> String {
    let (header, dir) = match m {
        Message::Request { header, .. } => (header, Direction::ToNode),
        Message::Reply { header, .. } => (header, Direction::ToHost),
        Message::UpdateData { id, .. } => {
            let base = "update_data".to_owned();
            return if qualified && id.chunk != 0 {
                format!("{base}_{}", id.chunk)
            } else {
                base
            };
        }
    };
    let message = dbc::message(header.command, dir).unwrap();
    let (dlc, signals) = match dir {
        Direction::ToNode => (message.dlc, message.signals),
        Direction::ToHost => dbc::reply_layout(header.command, header.reply).unwrap(),
    };
    let e = Entry {
        message,
        code: header.reply,
        address: Some(header.address),
        seq: u16::from(header.seq.get()),
        dlc,
        signals,
    };
    let mut s = String::new();
    e.name(qualified, &mut s).unwrap();
    s
}

/// A collision report as a node would send it (a short session provokes none; see the
/// sample's documentation), encoded by the protocol crate.
fn collision_report() -> Frame {
    Message::reply_from(
        NodeId::new(0, 2, 20).unwrap(),
        CommandCode::CollisionReport,
        Seq::default(),
        ReplyCode::Ok,
        Reply::Collision {
            axes: tessera_protocol::Axes::Beta,
            current_ma: 412,
            angle: tessera_protocol::JointAngle::from_deg(-12.5),
        },
    )
    .unwrap()
    .to_frame()
}

/// Fields asked of tshark, in column order.
const FIELDS: &[&str] = &[
    "tessera.message",
    "tessera.kind",
    "tessera.command",
    "tessera.direction",
    "tessera.address",
    "tessera.seq",
    "tessera.reply_code",
    "tessera.session",
    "tessera.chunk",
    "tessera.status_rep.temperature",
    "tessera.status_rep.NODE_ID_ASSIGNED",
    "tessera.get_position_rep.alpha",
    "tessera.identify_rep.firmware_major",
    "tessera.identify_rep.firmware_minor",
    "tessera.identify_rep.hardware_id",
    "tessera.config_read_rep.value",
    "tessera.telemetry_rep.supply",
    "tessera.refusal.status",
    "tessera.status.NODE_ID_ASSIGNED",
    "tessera.trajectory_end_rep.received",
    "tessera.update_end_rep.missing",
    "tessera.fault_report.kind",
    "tessera.fault_report.detail",
    "tessera.collision_report.current",
    "tessera.collision_report.angle",
    "tessera.update_data.chunk_data",
    "tessera.goto_absolute_req.beta",
    "tessera.update_begin_req.image_len",
    "tessera.low_power_enter_req.tick_divider",
];

fn int(s: &str) -> u64 {
    match s.strip_prefix("0x") {
        Some(h) => u64::from_str_radix(h, 16).unwrap(),
        None => s
            .parse()
            .unwrap_or_else(|_| panic!("{s:?} is not a number")),
    }
}

fn truthy(s: &str) -> bool {
    matches!(s, "1" | "True" | "true")
}

/// Checks the payload fields tshark gave one frame against the codec's own decoding; returns
/// the name of what was checked.
fn check_payload(msg: &Message, col: &HashMap<&str, &str>) -> &'static str {
    let f = |k: &str| *col.get(k).unwrap();
    let deg = |k: &str| f(k).parse::<f64>().unwrap();
    let close = |a: f64, b: f64| assert!((a - b).abs() < 1e-9, "{a} != {b}");
    match msg {
        Message::Reply { reply, .. } => match reply {
            Reply::Status(s) => {
                let t: i64 = f("tessera.status_rep.temperature").parse().unwrap();
                assert_eq!(t, i64::from(s.temperature_c));
                let assigned = s.flags.contains(tessera_protocol::Status::NODE_ID_ASSIGNED);
                assert_eq!(int(f("tessera.status_rep.NODE_ID_ASSIGNED")) == 1, assigned);
                "status"
            }
            Reply::Position { alpha, .. } => {
                close(deg("tessera.get_position_rep.alpha"), alpha.to_deg());
                "position"
            }
            Reply::Identity(Identity::Version { firmware, .. }) => {
                assert_eq!(
                    int(f("tessera.identify_rep.firmware_major")),
                    u64::from(firmware.major)
                );
                assert_eq!(
                    int(f("tessera.identify_rep.firmware_minor")),
                    u64::from(firmware.minor)
                );
                "firmware version"
            }
            Reply::Identity(Identity::Uid1 { hardware_id, .. }) => {
                assert_eq!(
                    int(f("tessera.identify_rep.hardware_id")),
                    u64::from(*hardware_id)
                );
                "hardware id"
            }
            Reply::ConfigValue { value, .. } => {
                assert_eq!(f("tessera.config_read_rep.value"), value.to_string());
                "configuration value"
            }
            Reply::Telemetry(t) => {
                assert_eq!(
                    int(f("tessera.telemetry_rep.supply")),
                    u64::from(t.supply_mv)
                );
                "telemetry"
            }
            Reply::Rejected(s) => {
                assert_eq!(int(f("tessera.refusal.status")), u64::from(s.0));
                let assigned = s.contains(tessera_protocol::Status::NODE_ID_ASSIGNED);
                assert_eq!(truthy(f("tessera.status.NODE_ID_ASSIGNED")), assigned);
                "refusal status"
            }
            Reply::TrajectoryReceipt { received } => {
                assert_eq!(int(f("tessera.trajectory_end_rep.received")), *received);
                "trajectory receipt"
            }
            Reply::UpdateVerify { missing, .. } => {
                assert_eq!(
                    int(f("tessera.update_end_rep.missing")),
                    u64::from(*missing)
                );
                "update verification"
            }
            Reply::Fault { kind, detail, .. } => {
                assert_eq!(int(f("tessera.fault_report.kind")), u64::from(kind.to_u8()));
                assert_eq!(int(f("tessera.fault_report.detail")), u64::from(*detail));
                "fault report"
            }
            Reply::Collision {
                current_ma, angle, ..
            } => {
                assert_eq!(
                    int(f("tessera.collision_report.current")),
                    u64::from(*current_ma)
                );
                close(deg("tessera.collision_report.angle"), angle.to_deg());
                "collision report"
            }
            _ => "",
        },
        Message::Request { request, .. } => match request {
            Request::GoToAbsolute { beta: Some(b), .. } => {
                close(deg("tessera.goto_absolute_req.beta"), b.to_deg());
                "go-to target"
            }
            Request::UpdateBegin { image_len, .. } => {
                assert_eq!(
                    int(f("tessera.update_begin_req.image_len")),
                    u64::from(*image_len)
                );
                "update begin"
            }
            Request::LowPowerEnter { tick_divider, .. } => {
                assert_eq!(
                    int(f("tessera.low_power_enter_req.tick_divider")),
                    u64::from(*tick_divider)
                );
                "low power"
            }
            _ => "",
        },
        Message::UpdateData { id, data } => {
            assert_eq!(int(f("tessera.session")), u64::from(id.session));
            assert_eq!(int(f("tessera.chunk")), u64::from(id.chunk));
            assert_eq!(
                int(f("tessera.update_data.chunk_data")),
                u64::from_le_bytes(*data)
            );
            "firmware chunk"
        }
    }
}

fn check_header(msg: &Message, col: &HashMap<&str, &str>) {
    let f = |k: &str| *col.get(k).unwrap();
    assert_eq!(f("tessera.message"), message_name(msg, false));
    let (header, kind) = match msg {
        Message::UpdateData { .. } => {
            assert_eq!(f("tessera.kind"), "firmware chunk");
            return;
        }
        Message::Request { header, .. } => (header, "request"),
        Message::Reply { header, reply } => {
            let report = header.command.info().origin == tessera_protocol::Origin::Node;
            let refusal = matches!(reply, Reply::Rejected(_));
            (
                header,
                if report {
                    "report"
                } else if refusal {
                    "refusal"
                } else {
                    "reply"
                },
            )
        }
    };
    assert_eq!(f("tessera.kind"), kind);
    assert_eq!(int(f("tessera.command")), u64::from(header.command as u8));
    let to_host = header.direction == Direction::ToHost;
    assert_eq!(int(f("tessera.direction")), u64::from(to_host));
    assert_eq!(f("tessera.address"), header.address.to_string());
    assert_eq!(int(f("tessera.seq")), u64::from(header.seq.get()));
    assert_eq!(int(f("tessera.reply_code")), u64::from(header.reply as u8));
}

#[test]
fn tshark_with_the_generated_dissector_decodes_every_message_kind() {
    if !support::tool_present(on_path("tshark"), "tshark", "apt-get install tshark") {
        return;
    }
    let d = dir();
    let (log, pcap, lua) = (
        d.join("capture.log"),
        d.join("capture.pcap"),
        d.join("tessera.lua"),
    );
    let mut text = std::fs::read_to_string(sample()).unwrap();
    let last = frames(sample()).last().unwrap().0 + 1_000;
    text += &format!(
        "({}.{:06}) twin0 {}\n",
        last / 1_000_000,
        last % 1_000_000,
        collision_report()
    );
    std::fs::write(&log, &text).unwrap();
    tessera(&[
        "protocol",
        "pcap",
        log.to_str().unwrap(),
        "-o",
        pcap.to_str().unwrap(),
    ]);
    tessera(&["protocol", "wireshark", "-o", lua.to_str().unwrap()]);
    let mut cmd = Command::new("tshark");
    cmd.arg("-X")
        .arg(format!("lua_script:{}", lua.display()))
        .arg("-r")
        .arg(&pcap)
        .args(["-T", "fields", "-E", "separator=|", "-E", "occurrence=f"]);
    for f in FIELDS {
        cmd.args(["-e", f]);
    }
    let out = cmd.output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "tshark: {stderr}");
    let rows: Vec<String> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(str::to_owned)
        .collect();
    let want = frames(&log);
    assert_eq!(rows.len(), want.len(), "{stderr}");
    assert!(
        rows.iter().any(|r| !r.starts_with('|')),
        "tshark ran without the dissector (Lua disabled? as root Wireshark runs Lua scripts only \
         when init.lua sets run_user_scripts_when_superuser): {stderr}"
    );
    let mut checked = BTreeSet::new();
    let mut kinds = BTreeSet::new();
    for (row, (_, frame)) in rows.iter().zip(&want) {
        let col: HashMap<&str, &str> = FIELDS.iter().copied().zip(row.split('|')).collect();
        let msg = decode(frame).unwrap();
        check_header(&msg, &col);
        kinds.insert(col["tessera.kind"].to_owned());
        let what = check_payload(&msg, &col);
        if !what.is_empty() {
            checked.insert(what);
        }
    }
    let kinds: Vec<&str> = kinds.iter().map(String::as_str).collect();
    assert_eq!(
        kinds,
        ["firmware chunk", "refusal", "reply", "report", "request"]
    );
    let all = [
        "collision report",
        "configuration value",
        "fault report",
        "firmware chunk",
        "firmware version",
        "go-to target",
        "hardware id",
        "low power",
        "position",
        "refusal status",
        "status",
        "telemetry",
        "trajectory receipt",
        "update begin",
        "update verification",
    ];
    assert_eq!(checked.into_iter().collect::<Vec<_>>(), all);
}

#[test]
fn cantools_decodes_recorded_frames_by_exact_identifier() {
    let present = support::python_has(&["cantools"]);
    if !support::tool_present(present, "python3 with cantools", "pip install cantools") {
        return;
    }
    let d = dir();
    let dbc_path = d.join("exact.dbc");
    // Two nodes (one refusing, one in its bootloader) and the groups they heard, sequences 0-6.
    let addresses = "m0.b0.p1,m0.b0.p3,segment,m0";
    tessera(&[
        "protocol",
        "dbc",
        "--addresses",
        addresses,
        "--seq",
        "0-6",
        "-o",
        dbc_path.to_str().unwrap(),
    ]);
    let covered: Vec<Address> = addresses.split(',').map(|a| a.parse().unwrap()).collect();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/interop/dbc_decode.py");
    let out = Command::new("python3")
        .args([
            script,
            dbc_path.to_str().unwrap(),
            sample().to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let decoded: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let want = frames(sample());
    assert_eq!(decoded.len(), want.len());
    let mut names = BTreeSet::new();
    for (got, (_, frame)) in decoded.iter().zip(&want) {
        let msg = decode(frame).unwrap();
        let in_file = match &msg {
            Message::Request { header, .. } | Message::Reply { header, .. } => {
                covered.contains(&header.address) && header.seq.get() <= 6
            }
            Message::UpdateData { id, .. } => id.session == 0 && id.chunk < dbc::BULK_ENTRIES,
        };
        if !in_file {
            continue;
        }
        let name = message_name(&msg, true);
        assert_eq!(got["name"], name.as_str(), "{frame}: {got}");
        assert!(got["error"].is_null(), "{frame}: {got}");
        let sig = &got["signals"];
        match &msg {
            Message::Reply {
                reply: Reply::Rejected(s),
                ..
            } => assert_eq!(sig["status"], s.0),
            Message::Reply {
                reply: Reply::Status(s),
                ..
            } => {
                assert_eq!(sig["temperature"], i64::from(s.temperature_c));
            }
            Message::Reply {
                reply: Reply::Fault { detail, .. },
                ..
            } => {
                assert_eq!(sig["detail"], *detail);
            }
            Message::Reply {
                reply: Reply::UpdateVerify { missing, .. },
                ..
            } => {
                assert_eq!(sig["missing"], *missing);
            }
            _ => {}
        }
        names.insert(name.split("_m0").next().unwrap().to_owned());
    }
    for kind in [
        "status_req",
        "status_rep",
        "goto_absolute_rep_not_datumed",
        "arm_rep_bad_slot",
        "update_end_rep_incomplete",
        "fault_report",
        "low_power_enter_req",
        "reboot_to_bootloader_rep",
    ] {
        assert!(
            names.iter().any(|n| n.starts_with(kind)),
            "{kind} not decoded: {names:?}"
        );
    }
}
