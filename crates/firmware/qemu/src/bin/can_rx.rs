//! Instructions per CAN-receive handler call (`Positioner::on_can_frame`) on a Cortex-M4 (QEMU
//! mps2-an386, `-icount shift=0`: one instruction per virtual ns, SysTick at 25 MHz = one count
//! per 40 instructions). Each request kind is sent `REPEAT` times through the real entry point
//! of a positioner on the mock board, metered between two SysTick reads; the reply (if any)
//! is queued in the mock's transmit buffer inside the metered call, as on the chip. The
//! digital twin charges these figures to its MCUs' CPU time.
//!
//! Run: `cd crates/firmware/qemu && cargo run --release --bin can_rx` (the runner of
//! `.cargo/config.toml` starts QEMU).
#![no_std]
#![no_main]

use core::fmt::Write as _;

use cortex_m::peripheral::{SYST, syst::SystClkSource};
use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hio};
use tessera_firmware::scenarios::Bench;
use tessera_protocol::msg::types::{AxisDrive, IdentifyPage};
use tessera_protocol::trajectory::{TrajectoryUpload, Waypoint};
use tessera_protocol::{Address, Frame, JointAngle, Message, NodeId, Request, Seq, Ticks};

/// Instructions per SysTick step (icount shift 0, 25 MHz SYSCLK).
const INSNS_PER_COUNT: u64 = 40;
/// Calls metered per request kind.
const REPEAT: u32 = 200;

fn out(args: core::fmt::Arguments<'_>) {
    if let Ok(mut h) = hio::hstdout() {
        let _ = h.write_fmt(args);
        let _ = h.write_str("\n");
    }
}

macro_rules! say { ($($t:tt)*) => { out(format_args!($($t)*)) } }

#[panic_handler]
fn panic(info: &core::panic::PanicInfo<'_>) -> ! {
    say!("PANIC: {}", info);
    debug::exit(debug::EXIT_FAILURE);
    loop {}
}

fn meter() -> u32 {
    (0x00FF_FFFF - SYST::get_current()) << 8
}

fn fail(what: &str) -> ! {
    say!("FAILED: {what}");
    debug::exit(debug::EXIT_FAILURE);
    loop {}
}

fn frame(to: Address, seq: u32, req: Request) -> Frame {
    match Message::request(to, Seq::wrapping(seq), req) {
        Ok(m) => m.to_frame(),
        Err(_) => fail("request does not encode"),
    }
}

/// Meters `REPEAT` calls with the frame `make(i)`; `between` runs unmetered after each (to
/// drain the transmit buffer or reset state). Returns (mean, max) instructions.
fn measure(
    b: &mut Bench,
    overhead: u64,
    make: &dyn Fn(u32) -> Frame,
    between: &dyn Fn(&mut Bench),
) -> (u64, u64) {
    let (mut total, mut max) = (0u64, 0u64);
    for i in 0..REPEAT {
        let f = make(i);
        let t0 = meter();
        b.pos.on_can_frame(&mut b.hw, &f);
        let dt = u64::from(meter().wrapping_sub(t0)) / 256 * INSNS_PER_COUNT;
        let dt = dt.saturating_sub(overhead);
        total += dt;
        max = max.max(dt);
        between(b);
    }
    (total / u64::from(REPEAT), max)
}

fn drain(b: &mut Bench) {
    while b.hw.pop_tx().is_some() {}
}

fn report(name: &str, m: (u64, u64)) {
    say!(
        "can_rx instructions: {name:<44} mean {:>5}  max {:>5}",
        m.0,
        m.1
    );
}

#[entry]
fn main() -> ! {
    let Some(mut cp) = cortex_m::Peripherals::take() else {
        fail("peripherals taken")
    };
    cp.SYST.set_clock_source(SystClkSource::Core);
    cp.SYST.set_reload(0x00FF_FFFF);
    cp.SYST.clear_current();
    cp.SYST.enable_counter();
    let (t0, t1) = (meter(), meter());
    let overhead = u64::from(t1.wrapping_sub(t0)) / 256 * INSNS_PER_COUNT;
    let Some(b) = cortex_m::singleton!(: Bench = Bench::new()) else {
        fail("bench")
    };
    let node = Address::Node(b.node);
    let other = match NodeId::new(3, 2, 20) {
        Ok(n) => Address::Node(n),
        Err(_) => fail("node id"),
    };
    if b.zero_at(20_000, 30_000).is_err() {
        fail("zero_at");
    }
    let mut worst = 0u64;
    let mut keep = |name: &str, m: (u64, u64)| {
        report(name, m);
        worst = worst.max(m.1);
    };
    keep(
        "status (answered)",
        measure(b, overhead, &|i| frame(node, i, Request::Status), &drain),
    );
    keep(
        "get position (answered)",
        measure(
            b,
            overhead,
            &|i| frame(node, i, Request::GetPosition),
            &drain,
        ),
    );
    keep(
        "telemetry (answered)",
        measure(b, overhead, &|i| frame(node, i, Request::Telemetry), &drain),
    );
    keep(
        "identify uid page 0 (answered)",
        measure(
            b,
            overhead,
            &|i| {
                frame(
                    node,
                    i,
                    Request::Identify {
                        page: IdentifyPage::Uid0,
                    },
                )
            },
            &drain,
        ),
    );
    keep(
        "go-to absolute, both axes (accepted, planned)",
        measure(
            b,
            overhead,
            &|i| {
                let a = 20_000 + 2_000 * (i as i32 % 2);
                frame(
                    node,
                    i,
                    Request::GoToAbsolute {
                        alpha: Some(JointAngle(a)),
                        beta: Some(JointAngle(30_000 - 1_000 * (i as i32 % 2))),
                    },
                )
            },
            &|b| {
                drain(b);
                let _ = b.ok(Request::Stop);
                let _ = b.ok(Request::DriveMode {
                    alpha: AxisDrive::Hold,
                    beta: AxisDrive::Hold,
                });
                drain(b);
            },
        ),
    );
    keep(
        "request for another node (dropped by the firmware)",
        measure(b, overhead, &|i| frame(other, i, Request::Status), &drain),
    );
    // A 3-waypoint-per-axis upload: its data frames and its end (CRC over the upload).
    let wp = |t: u32, a: i32| Waypoint {
        t: Ticks(t),
        angle: JointAngle(a),
    };
    let alpha = [wp(400, 24_000), wp(900, 33_000), wp(1400, 22_000)];
    let beta = [wp(300, 27_000), wp(1000, 35_000), wp(1500, 35_000)];
    let Ok(up) = TrajectoryUpload::new(3, JointAngle(20_000), &alpha, JointAngle(30_000), &beta)
    else {
        fail("trajectory")
    };
    let data: [Option<(u8, [u32; 2])>; 8] = {
        let mut d = [None; 8];
        for (k, (index, w)) in up.data().enumerate().take(8) {
            d[k] = Some((
                index,
                [
                    u32::from_le_bytes([w[0], w[1], w[2], w[3]]),
                    u32::from_le_bytes([w[4], w[5], w[6], w[7]]),
                ],
            ));
        }
        d
    };
    let frames = data.iter().flatten().count() as u32;
    let begin = frame(node, 0, Request::TrajectoryBegin(up.begin()));
    let end = frame(node, 0, Request::TrajectoryEnd { crc32: up.crc32() });
    let (mut dt_data, mut max_data, mut dt_end, mut max_end) = (0u64, 0u64, 0u64, 0u64);
    for _ in 0..REPEAT / 4 {
        b.pos.on_can_frame(&mut b.hw, &begin);
        drain(b);
        for (index, words) in data.iter().flatten() {
            let f = frame(
                node,
                u32::from(*index),
                Request::TrajectoryData {
                    index: *index,
                    words: *words,
                },
            );
            let t0 = meter();
            b.pos.on_can_frame(&mut b.hw, &f);
            let dt = (u64::from(meter().wrapping_sub(t0)) / 256 * INSNS_PER_COUNT)
                .saturating_sub(overhead);
            dt_data += dt;
            max_data = max_data.max(dt);
        }
        let t0 = meter();
        b.pos.on_can_frame(&mut b.hw, &end);
        let dt =
            (u64::from(meter().wrapping_sub(t0)) / 256 * INSNS_PER_COUNT).saturating_sub(overhead);
        dt_end += dt;
        max_end = max_end.max(dt);
        drain(b);
        b.idle();
    }
    let n = u64::from(REPEAT / 4);
    keep(
        "trajectory data (no reply)",
        (dt_data / (n * u64::from(frames.max(1))), max_data),
    );
    keep(
        "trajectory end (CRC over the upload)",
        (dt_end / n, max_end),
    );
    // Discovery on an unassigned node: the reset probe and a one-bit probe, both answered.
    b.pos.node.id = None;
    keep(
        "uid search reset (unassigned, answered)",
        measure(
            b,
            overhead,
            &|i| {
                frame(
                    Address::Unassigned,
                    i,
                    Request::UidSearch {
                        word: 0,
                        bits: 0,
                        value: 0,
                    },
                )
            },
            &drain,
        ),
    );
    keep(
        "uid search, 1 bit (unassigned)",
        measure(
            b,
            overhead,
            &|i| {
                frame(
                    Address::Unassigned,
                    i,
                    Request::UidSearch {
                        word: 0,
                        bits: 1,
                        value: 0,
                    },
                )
            },
            &drain,
        ),
    );
    say!("meter overhead subtracted: {overhead} instructions; {REPEAT} calls per kind");
    say!("can_rx worst single call: {worst} instructions");
    debug::exit(debug::EXIT_SUCCESS);
    loop {}
}
