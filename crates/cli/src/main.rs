//! `tessera`: the command-line front end of the Tessera focal-plane software.
//!
//! Each subcommand group lives in its own module; `main` only parses and dispatches, and sets
//! up what every command shares: the default action of a closed pipe, the Ctrl-C/SIGTERM
//! handlers ([`interrupt`]), the log subscriber (`-v`, `RUST_LOG`) and the exit status.

use std::process::ExitCode;

use clap::{ArgAction, Parser, Subcommand};

mod args;
mod bus_load;
mod calibrate;
mod db;
mod discovery;
mod firmware;
mod firmware_update;
mod fleet;
mod fvc;
mod host_bus;
mod interrupt;
mod layout;
mod plan;
mod protocol;
mod reconfigure;
mod slcan;
mod twin;
mod update_model;

#[derive(Parser)]
#[command(
    name = "tessera",
    version,
    about = "Tessera focal-plane software: firmware, twin, planning, metrology and fleet control"
)]
struct Cli {
    /// More log output on standard error: -v info, -vv debug, -vvv trace (default: warnings;
    /// RUST_LOG, e.g. `tessera_host=debug`, overrides).
    #[arg(short, long, action = ArgAction::Count, global = true)]
    verbose: u8,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Inspect the CAN protocol, export a DBC file, decode candump logs.
    #[command(subcommand)]
    Protocol(protocol::ProtocolCmd),
    /// Run the positioner firmware logic on the host: flash layout, scenario checks, datum.
    #[command(subcommand)]
    Firmware(FirmwareGroup),
    /// Build a focal-plane layout (module, segment, must, wst, sdss-v); export CSV/JSON/SVG.
    Layout(layout::LayoutArgs),
    /// Plan collision-free trajectories; `plan verify` checks a plan; `plan bench` benchmarks.
    Plan(plan::PlanArgs),
    /// Fiber View Camera: render FVC images to FITS, measure them, benchmark.
    #[command(subcommand)]
    Fvc(fvc::FvcCmd),
    /// Digital twin: datum traces, board power budget, bus statistics, speed benchmark.
    #[command(subcommand)]
    Twin(twin::TwinCmd),
    /// The main job: reconfigure the focal plane in closed loop (simulated by default).
    Reconfigure(reconfigure::ReconfigureArgs),
    /// Calibration campaign: every robot through a pattern of poses, the FVC imaging each
    /// step; each robot's fit written to the robot database as a new calibration version.
    Calibrate(calibrate::CalibrateArgs),
    /// Fleet control: status, discovery, datum, go-to, stop, telemetry, config, low power.
    Fleet(fleet::FleetArgs),
    /// Segment capacity analysis from the protocol's real frame sizes.
    BusLoad(bus_load::BusLoadArgs),
    /// Tessera as an slcan USB-CAN adapter on a pseudo-terminal, for standard CAN tools.
    #[command(subcommand)]
    Slcan(slcan::SlcanCmd),
    /// Benchmarks and models whose figures BENCHMARKS.md records.
    #[command(subcommand)]
    Bench(BenchCmd),
    /// The robot database: robots and states, calibration versions, move history.
    Db(db::DbArgs),
}

/// `tessera firmware`: the firmware logic on the host, and fleet updates.
#[derive(Subcommand)]
enum FirmwareGroup {
    #[command(flatten)]
    Logic(firmware::FirmwareCmd),
    /// Broadcast firmware update of every node (progress per segment, every node verified).
    Update(firmware_update::UpdateArgs),
    /// Wrap an application binary in the Tessera image header (.tsfw).
    Pack(firmware_update::PackArgs),
}

#[derive(Subcommand)]
enum BenchCmd {
    /// Bus time of a firmware update of one segment: unicast vs broadcast vs the raw limit.
    UpdateModel(update_model::UpdateModelArgs),
    /// Planner: success, planning, motion and verifier time over seeds (same as `plan bench`).
    Plan(plan::BenchArgs),
}

fn main() -> ExitCode {
    restore_sigpipe();
    let cli = Cli::parse();
    init_logging(cli.verbose);
    if let Err(e) = interrupt::install() {
        tracing::warn!("Ctrl-C will end the program without stopping the robots: {e}");
    }
    match dispatch(cli.command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // Sentences, outermost first: `context: cause: cause`.
            eprintln!("error: {e:#}");
            match e.downcast_ref::<interrupt::Interrupted>() {
                Some(i) => ExitCode::from(i.signal.exit_status()),
                None => ExitCode::FAILURE,
            }
        }
    }
}

fn dispatch(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Protocol(cmd) => protocol::run(cmd),
        Command::Firmware(FirmwareGroup::Logic(cmd)) => firmware::run(cmd),
        Command::Firmware(FirmwareGroup::Update(a)) => firmware_update::update(a),
        Command::Firmware(FirmwareGroup::Pack(a)) => firmware_update::pack(a),
        Command::Reconfigure(a) => reconfigure::run(a),
        Command::Calibrate(a) => calibrate::run(a),
        Command::Fleet(a) => fleet::run(a),
        Command::BusLoad(a) => bus_load::run(a),
        Command::Layout(a) => layout::run(a),
        Command::Db(a) => db::run(a),
        Command::Plan(a) => plan::run(a),
        Command::Bench(BenchCmd::Plan(a)) => plan::bench(a),
        Command::Fvc(cmd) => fvc::run(cmd),
        Command::Twin(cmd) => twin::run(cmd),
        Command::Slcan(cmd) => slcan::run(cmd),
        Command::Bench(BenchCmd::UpdateModel(a)) => update_model::run(a),
    }
}

/// Warnings and errors of every crate reach standard error; `-v` or `RUST_LOG` show more.
fn init_logging(verbose: u8) {
    use tracing_subscriber::filter::{LevelFilter, Targets};
    use tracing_subscriber::prelude::*;
    let level = match verbose {
        0 => LevelFilter::WARN,
        1 => LevelFilter::INFO,
        2 => LevelFilter::DEBUG,
        _ => LevelFilter::TRACE,
    };
    let filter = match std::env::var("RUST_LOG") {
        Ok(spec) if !spec.trim().is_empty() => spec.parse::<Targets>().unwrap_or_else(|e| {
            eprintln!("warning: RUST_LOG=`{spec}` is not a filter ({e}); using the default");
            Targets::new().with_default(level)
        }),
        _ => Targets::new().with_default(level),
    };
    let layer = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_target(true)
        .without_time();
    let _ = tracing_subscriber::registry()
        .with(layer.with_filter(filter))
        .try_init();
}

/// A write to a closed pipe (`tessera layout wst | head -1`) ends the program quietly, as it
/// does any Unix filter, instead of making `println!` panic: the Rust runtime ignores SIGPIPE,
/// this puts back the default action.
#[cfg(unix)]
fn restore_sigpipe() {
    // SAFETY: `signal` is called with a valid signal number and the predefined SIG_DFL
    // disposition, which installs no handler code; it runs first in `main`, before any thread
    // exists, so no other code observes the disposition changing. This process writes to no
    // socket or pipe whose EPIPE it must handle: serial ports, CAN sockets and files do not
    // raise SIGPIPE.
    #[allow(unsafe_code)]
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

#[cfg(not(unix))]
fn restore_sigpipe() {}
