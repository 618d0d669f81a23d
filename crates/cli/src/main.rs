//! `tessera`: the command-line front end of the Tessera focal-plane software.
//!
//! Each subcommand group lives in its own module; `main` only parses and dispatches.

use clap::{Parser, Subcommand};

mod args;
mod bus_load;
mod db;
mod firmware;
mod firmware_update;
mod fleet;
mod fvc;
mod host_bus;
mod layout;
mod plan;
mod protocol;
mod reconfigure;
mod twin;
mod update_model;

#[derive(Parser)]
#[command(
    name = "tessera",
    version,
    about = "Tessera focal-plane software: firmware, twin, planning, metrology and fleet control"
)]
struct Cli {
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
    /// Fleet control: status, discovery, datum, go-to, stop, telemetry, config, low power.
    Fleet(fleet::FleetArgs),
    /// Segment capacity analysis from the protocol's real frame sizes.
    BusLoad(bus_load::BusLoadArgs),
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

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Protocol(cmd) => protocol::run(cmd),
        Command::Firmware(FirmwareGroup::Logic(cmd)) => firmware::run(cmd),
        Command::Firmware(FirmwareGroup::Update(a)) => firmware_update::update(a),
        Command::Firmware(FirmwareGroup::Pack(a)) => firmware_update::pack(a),
        Command::Reconfigure(a) => reconfigure::run(a),
        Command::Fleet(a) => fleet::run(a),
        Command::BusLoad(a) => bus_load::run(a),
        Command::Layout(a) => layout::run(a),
        Command::Db(a) => db::run(a),
        Command::Plan(a) => plan::run(a),
        Command::Bench(BenchCmd::Plan(a)) => plan::bench(a),
        Command::Fvc(cmd) => fvc::run(cmd),
        Command::Twin(cmd) => twin::run(cmd),
        Command::Bench(BenchCmd::UpdateModel(a)) => update_model::run(a),
    }
}
