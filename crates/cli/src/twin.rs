//! `tessera twin ...`: run the digital twin of a board or a focal plane.

use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use tessera_protocol::msg::types::{AxisDrive, AxisSel, ConfigKey, LowPowerMode};
use tessera_protocol::{Address, JointAngle, Message, Request, Seq};
use tessera_twin::BoardConfig;
use tessera_twin::params::AxisParams;
use tessera_twin::scenario::Bench;

use crate::args;

/// The `twin` subcommands.
#[derive(Subcommand)]
pub(crate) enum TwinCmd {
    /// Datum one axis of one robot on a board and write the DC-link current trace (CSV, SVG).
    Datum(DatumArgs),
    /// Report a board's power budget in the static, moving, low-power and gated regimes.
    Power(PowerArgs),
    /// Poll every robot of a board over CAN for a while and print the bus statistics.
    Bus(BusArgs),
    /// Benchmark positioner-ticks per wall-second (firmware tick + physics) on a layout.
    Bench(BenchArgs),
}

/// Options shared by the board commands.
#[derive(Args, Clone)]
pub(crate) struct BoardOpts {
    /// Motor and gear parameter set.
    #[arg(long, default_value = "orbray")]
    preset: String,
    /// Series choke per phase, mH (0 = none, as on the prototype).
    #[arg(long, default_value_t = 0.0, value_parser = args::non_negative_f64)]
    choke_mh: f64,
    /// Seed of every random draw (part spread, noise, rotor offsets).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// `adversarial` (each robot its own part, docs/twin.md) or `ideal` (the nominal part).
    #[arg(long, default_value = "adversarial")]
    world: tessera_twin::World,
}

impl BoardOpts {
    fn config(&self) -> Result<BoardConfig> {
        if !(self.choke_mh.is_finite() && self.choke_mh >= 0.0) {
            bail!("--choke-mh must be zero or positive, got {}", self.choke_mh);
        }
        let mut c = BoardConfig {
            axes: AxisParams::preset(&self.preset)?,
            spread: self.world.axis_spread(),
            ..BoardConfig::default()
        };
        for a in &mut c.axes {
            a.drive.choke_h = self.choke_mh * 1e-3;
        }
        Ok(c)
    }
}

/// Which joint.
#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum AxisName {
    /// Theta.
    Alpha,
    /// Phi.
    Beta,
}

/// `twin datum`.
#[derive(Args)]
pub(crate) struct DatumArgs {
    #[command(flatten)]
    board: BoardOpts,
    /// Positioner on the board (0-20).
    #[arg(long, default_value_t = 0)]
    positioner: usize,
    /// Axis to datum.
    #[arg(long, value_enum, default_value = "alpha")]
    axis: AxisName,
    /// Start angle of the axis above its stop, degrees.
    #[arg(long, default_value_t = 3.0, value_parser = args::finite_f64)]
    start_deg: f64,
    /// Longest virtual time to wait, seconds.
    #[arg(long, default_value_t = 40.0, value_parser = args::positive_seconds)]
    limit_s: f64,
    /// Override the firmware's datum threshold (config_write over CAN), mA; e.g. 5000 to
    /// watch the whole stall and pole-slip trace without the detector stopping it.
    #[arg(long, value_parser = datum_threshold_ma)]
    datum_threshold_ma: Option<i32>,
    /// CSV output.
    #[arg(long, default_value = "datum_trace.csv")]
    csv: String,
    /// SVG output.
    #[arg(long, default_value = "datum_trace.svg")]
    svg: String,
}

/// `--datum-threshold-ma`: the protocol's range of the key it writes.
fn datum_threshold_ma(s: &str) -> Result<i32, String> {
    args::config_value(ConfigKey::DatumThresholdMa, s)
}

/// `twin power`.
#[derive(Args)]
pub(crate) struct PowerArgs {
    #[command(flatten)]
    board: BoardOpts,
    /// Virtual seconds per regime.
    #[arg(long, default_value_t = 0.5, value_parser = args::positive_seconds)]
    seconds: f64,
}

/// `twin bus`.
#[derive(Args)]
pub(crate) struct BusArgs {
    #[command(flatten)]
    board: BoardOpts,
    /// Virtual seconds of polling.
    #[arg(long, default_value_t = 1.0, value_parser = args::positive_seconds)]
    seconds: f64,
    /// Probability that a frame is corrupted on the wire.
    #[arg(long, default_value_t = 0.0, value_parser = args::probability)]
    corrupt: f64,
}

/// Layouts for the benchmark.
#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum BenchLayout {
    /// One 63-robot module.
    Module,
    /// One 756-robot segment.
    Segment,
    /// The MUST plane (~20,000 robots).
    Must,
}

/// `twin bench`.
#[derive(Args)]
pub(crate) struct BenchArgs {
    /// Layout.
    #[arg(long, value_enum, default_value = "module")]
    layout: BenchLayout,
    /// Virtual seconds to measure with every robot moving (the go-to accelerates for 0.1 s,
    /// then cruises at 30 deg/s for ~6 s).
    #[arg(long, default_value_t = 0.5, value_parser = args::positive_seconds)]
    seconds: f64,
    /// Virtual milliseconds run after the go-to command before measuring.
    #[arg(long, default_value_t = 20.0, value_parser = args::non_negative_f64)]
    settle_ms: f64,
    /// Parallel split of each tick.
    #[arg(long, value_enum, default_value = "auto")]
    split: BenchSplit,
    /// Run the full axis model on every tick (no cruise reduction).
    #[arg(long)]
    full_model: bool,
    /// Seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

/// `twin bench --split`.
#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum BenchSplit {
    /// Serial for small planes, segments or boards in parallel otherwise.
    Auto,
    /// Segments in parallel.
    Segments,
    /// Boards of each segment in parallel.
    Boards,
    /// One thread.
    Serial,
}

/// Runs a `twin` subcommand.
pub(crate) fn run(cmd: TwinCmd) -> Result<()> {
    match cmd {
        TwinCmd::Datum(a) => datum(a),
        TwinCmd::Power(a) => power(a),
        TwinCmd::Bus(a) => bus(a),
        TwinCmd::Bench(a) => bench(a),
    }
}

fn datum(a: DatumArgs) -> Result<()> {
    if a.positioner >= 21 {
        bail!("--positioner must be 0-20, got {}", a.positioner);
    }
    if !(a.limit_s > 0.0 && a.limit_s <= 600.0) {
        bail!("--limit-s must be in (0, 600], got {}", a.limit_s);
    }
    let axis = match a.axis {
        AxisName::Alpha => 0,
        AxisName::Beta => 1,
    };
    let start = [
        if axis == 0 { a.start_deg } else { 90.0 },
        if axis == 1 { a.start_deg } else { 90.0 },
    ];
    let mut b = Bench::uniform(a.board.config()?, start[0], start[1], a.board.seed)?;
    if let Some(th) = a.datum_threshold_ma {
        let axis_sel = if axis == 0 {
            AxisSel::Alpha
        } else {
            AxisSel::Beta
        };
        b.ok(
            a.positioner,
            Request::ConfigWrite {
                key: ConfigKey::DatumThresholdMa,
                axis: axis_sel,
                value: th,
            },
        )?;
    }
    let t = b.datum(a.positioner, axis, a.limit_s)?;
    std::fs::write(&a.csv, t.to_csv()).with_context(|| format!("writing {}", a.csv))?;
    std::fs::write(&a.svg, t.to_svg()).with_context(|| format!("writing {}", a.svg))?;
    let m = b.board().mcu(a.positioner)?;
    println!(
        "datum {}: {}",
        if axis == 0 { "alpha" } else { "beta" },
        if t.found { "found" } else { "NOT found" }
    );
    println!("  peak current (firmware)  {:.1} mA", t.peak_ma);
    println!(
        "  ticks to detection       {}",
        t.done_tick.map_or("-".into(), |k| k.to_string())
    );
    println!(
        "  true joint at the end    {:.4} deg (stop at 0)",
        m.axes[axis].joint_deg()
    );
    println!(
        "  firmware position        {:.4} deg",
        f64::from(m.fw.axes[axis].position) / 2000.0
    );
    println!(
        "  wrote {} and {} ({} points)",
        a.csv,
        a.svg,
        t.points.len()
    );
    Ok(())
}

fn power(a: PowerArgs) -> Result<()> {
    if !(a.seconds > 0.0 && a.seconds <= 60.0) {
        bail!("--seconds must be in (0, 60], got {}", a.seconds);
    }
    let ticks = (a.seconds * 2000.0) as u64;
    let cfg = a.board.config()?;
    let mut rows = Vec::new();
    for regime in [
        "static (hold)",
        "static (outputs off)",
        "moving (all 42 axes)",
        "low-power (tick stopped, off)",
        "gated (drivers asleep)",
    ] {
        let mut c = cfg.clone();
        c.power.drv_sleep_when_off = regime.starts_with("gated");
        let mut b = Bench::uniform(c, 90.0, 90.0, a.board.seed)?;
        for p in 0..21 {
            b.ok(
                p,
                Request::SetPosition {
                    alpha: JointAngle(180_000),
                    beta: JointAngle(180_000),
                },
            )?;
            b.ok(
                p,
                Request::DriveMode {
                    alpha: AxisDrive::Hold,
                    beta: AxisDrive::Hold,
                },
            )?;
            b.ok(
                p,
                Request::SetCurrentLimits {
                    drive_ma: 0,
                    hold_ma: 0,
                    collision_ma: 1000,
                    collision_ticks: 0,
                },
            )?;
        }
        match regime {
            "static (outputs off)" => broadcast(
                &mut b,
                Request::DriveMode {
                    alpha: AxisDrive::Off,
                    beta: AxisDrive::Off,
                },
            )?,
            "moving (all 42 axes)" => {
                for p in 0..21 {
                    b.ok(
                        p,
                        Request::GoToAbsolute {
                            alpha: Some(JointAngle(300_000)),
                            beta: Some(JointAngle(20_000)),
                        },
                    )?;
                }
            }
            r if r.starts_with("low-power") || r.starts_with("gated") => {
                // Outputs off first: the firmware (as of this writing) applies a bridge change
                // only in its tick, which low-power mode then stops.
                broadcast(
                    &mut b,
                    Request::DriveMode {
                        alpha: AxisDrive::Off,
                        beta: AxisDrive::Off,
                    },
                )?;
                broadcast(
                    &mut b,
                    Request::LowPowerEnter {
                        mode: LowPowerMode::OutputsOff,
                        tick_divider: 0,
                    },
                )?;
            }
            _ => {}
        }
        b.advance_ticks(20);
        let (p, peak) = b.measure_power(ticks);
        rows.push((regime, p, peak));
    }
    println!(
        "board power budget ({} preset, 21 robots, {} s per regime, twin component model)",
        a.board.preset, a.seconds
    );
    println!(
        "{:<32} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>9}",
        "regime", "input W", "peak W", "drivers", "copper", "switch", "MCUs", "convert"
    );
    for (r, p, peak) in &rows {
        println!(
            "{:<32} {:>8.3} {:>8.3} {:>8.3} {:>8.3} {:>8.3} {:>8.3} {:>9.3}",
            r, p.input_w, peak, p.drivers_w, p.copper_w, p.switching_w, p.mcus_w, p.conversion_w
        );
    }
    println!("paper: static ~1.5 W (target <= 0.5 W), peak ~30 W with all 42 motors (limit 50 W)");
    let th = cfg.thermal;
    println!(
        "thermal RC (board-to-frame {} K/W, {} J/K, tau {:.0} s): board rise above the frame",
        th.board_r_k_per_w,
        th.board_c_j_per_k,
        th.board_r_k_per_w * th.board_c_j_per_k
    );
    for (r, p, _) in &rows {
        let heat = (p.input_w - p.copper_w).max(0.0);
        let mut t40 = th;
        t40.step(heat, 40.0);
        println!(
            "  {:<32} board heat {:>6.2} W: +{:>5.1} C after a 40 s reconfiguration, +{:>5.1} C steady",
            r,
            heat,
            t40.board_c - th.ambient_c,
            heat * th.board_r_k_per_w
        );
    }
    Ok(())
}

fn broadcast(b: &mut Bench, req: Request) -> Result<()> {
    let m = Message::request(Address::Segment, Seq::wrapping(0), req)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    b.seg.send(m.to_frame());
    b.advance_ticks(10);
    b.seg.take_received();
    Ok(())
}

fn bus(a: BusArgs) -> Result<()> {
    if !(0.0..=1.0).contains(&a.corrupt) {
        bail!(
            "--corrupt must be a probability in [0, 1], got {}",
            a.corrupt
        );
    }
    if !(a.seconds > 0.0 && a.seconds <= 60.0) {
        bail!("--seconds must be in (0, 60], got {}", a.seconds);
    }
    let mut b = Bench::uniform(a.board.config()?, 90.0, 90.0, a.board.seed)?;
    b.seg.bus.faults.corrupt_probability = a.corrupt;
    let ticks = (a.seconds * 2000.0) as u64;
    let (cpu0, t0) = (b.seg.cpu_stats(), b.seg.now_ns());
    let mut answered = 0usize;
    let mut asked = 0usize;
    let mut k = 0u64;
    while k < ticks {
        for p in 0..21 {
            let id = Bench::node(p)?;
            let m = Message::request(Address::Node(id), Seq::wrapping(k as u32), Request::Status)
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            b.seg.send(m.to_frame());
            asked += 1;
        }
        b.advance_ticks(10);
        k += 10;
        answered += b.seg.take_received().len();
    }
    println!("polled {asked} status requests, {answered} frames received by the host");
    println!("{}", b.seg.stats());
    // CPU over the polling window (the boot before it runs the bootloader, not metered).
    let cpu = b.seg.cpu_stats();
    let elapsed = ((b.seg.now_ns() - t0) as f64).max(1.0);
    let busy = cpu.busy_ns - cpu0.busy_ns;
    println!(
        "host interface  TEC {} REC {} ({:?}), max TEC {}",
        b.seg.host_errors.tec,
        b.seg.host_errors.rec,
        b.seg.host_errors.state,
        b.seg.host_errors.max_tec
    );
    println!(
        "CPUs            mean load {:.2} %, busiest {:.2} %; {} late ticks (max {:.1} us), {} lost",
        100.0 * busy as f64 / (elapsed * 21.0),
        100.0 * cpu.max_mcu_busy_ns as f64 / elapsed,
        cpu.late_ticks,
        cpu.max_tick_latency_ns as f64 * 1e-3,
        cpu.lost_ticks
    );
    Ok(())
}

fn bench(a: BenchArgs) -> Result<()> {
    use tessera_geometry::{InstrumentConfig, Layout};
    use tessera_twin::ParallelSplit;
    use tessera_twin::bench::{measure, moving_plane};
    if !(a.seconds > 0.0 && a.seconds <= 60.0) {
        bail!("--seconds must be in (0, 60], got {}", a.seconds);
    }
    if !(a.settle_ms >= 0.0 && a.settle_ms <= 10_000.0) {
        bail!("--settle-ms must be in [0, 10000], got {}", a.settle_ms);
    }
    let layout = match a.layout {
        BenchLayout::Module => Layout::module(InstrumentConfig::tessera())?,
        BenchLayout::Segment => Layout::segment(InstrumentConfig::tessera())?,
        BenchLayout::Must => Layout::must()?,
    };
    let config = BoardConfig {
        cruise: !a.full_model,
        ..BoardConfig::default()
    };
    let t0 = Instant::now();
    let settle_ticks = (a.settle_ms * 2.0).round() as u64;
    let mut plane = moving_plane(layout, &config, a.seed, settle_ticks)?;
    plane.split = match a.split {
        BenchSplit::Auto => ParallelSplit::Auto,
        BenchSplit::Segments => ParallelSplit::Segments,
        BenchSplit::Boards => ParallelSplit::Boards,
        BenchSplit::Serial => ParallelSplit::Serial,
    };
    let build_s = t0.elapsed().as_secs_f64();
    let ticks = (a.seconds * 2000.0).round().max(1.0) as u64;
    let f = measure(&mut plane, ticks);
    println!(
        "layout {} robots, {} threads, built, booted and started in {:.2} s",
        f.robots,
        std::thread::available_parallelism().map_or(1, |n| n.get()),
        build_s
    );
    println!(
        "moving robots: {} at the start, {} at the end of the measured window",
        f.moving.0, f.moving.1
    );
    let (hold, full, cruise) = f.mix;
    let all = (hold + full + cruise).max(1) as f64;
    println!(
        "axis-ticks: {:.1} % full model, {:.1} % cruise reduction, {:.1} % steady hold",
        100.0 * full as f64 / all,
        100.0 * cruise as f64 / all,
        100.0 * hold as f64 / all
    );
    println!(
        "{} virtual s in {:.3} wall s: {:.3e} positioner-ticks per wall-second = {:.4}x real time",
        a.seconds,
        f.wall_s,
        f.ticks_per_wall_s(),
        f.real_time()
    );
    println!(
        "CPU {:.2} s (all threads): {:.0} ns per positioner-tick; load average {:.2} -> {:.2}",
        f.cpu_s,
        f.cpu_ns_per_tick(),
        f.load.0,
        f.load.1
    );
    Ok(())
}
