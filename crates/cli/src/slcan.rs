//! `tessera slcan ...`: Tessera as an slcan adapter, so that standard CAN tools (python-can's
//! `slcan` interface, SavvyCAN, can-utils `slcand`) drive a simulated focal plane.
//!
//! `tessera slcan serve` opens a pseudo-terminal and answers on it as a USB-CAN adapter would,
//! with one CAN segment of the digital twin (or of the protocol-level simulation) behind it.
//! Virtual time follows the wall clock, so a tool sees the robots move at their real speed.

use std::fs::File;
use std::io::LineWriter;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use tessera_geometry::Layout;
use tessera_host::Transport;
use tessera_host::engine::EngineConfig;
use tessera_host::sim::SimFocalPlane;
use tessera_host::transport::candump::Recorder;
use tessera_host::transport::slcan::emulator::{self, Dialect, Pty};
use tessera_host::twin::TwinFocalPlane;

use crate::host_bus::{BusArgs, first_light_text};

/// The `slcan` subcommands.
#[derive(Subcommand)]
pub(crate) enum SlcanCmd {
    /// Serve one CAN segment of the twin (or the sim) as an slcan adapter on a pseudo-terminal.
    Serve(ServeArgs),
}

/// Which adapter to imitate.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub(crate) enum DialectName {
    /// Lawicel CANUSB: every command, transmissions answered `Z`.
    Lawicel,
    /// Stock CANable / CANtact slcan firmware: no `Z`, `F`, `N`; transmissions answered `\r`.
    Canable,
}

/// `tessera slcan serve` options.
#[derive(Args)]
pub(crate) struct ServeArgs {
    /// Which segment of the layout to serve (0-based).
    #[arg(long, default_value_t = 0)]
    segment: usize,
    /// Adapter behaviour to imitate.
    #[arg(long, value_enum, default_value = "lawicel")]
    dialect: DialectName,
    /// Also make the device reachable at this path (a symbolic link, replaced if it exists).
    #[arg(long)]
    link: Option<PathBuf>,
    /// How long the adapter waits for serial input before letting the bus run, ms.
    #[arg(long, default_value_t = 1)]
    poll_ms: u64,
    /// The focal plane behind the adapter: `--bus twin` (default) or `--bus sim`, and the
    /// simulation options of the fleet commands. `--record` writes the served segment's
    /// traffic as a `candump -L` log.
    #[command(flatten)]
    bus: BusArgs,
}

/// `--record-epoch`: Unix seconds with an optional fraction, as microseconds.
pub(crate) fn unix_seconds_us(text: &str) -> Result<u64, String> {
    tessera_host::transport::candump::seconds_to_us(text.trim().as_bytes()).ok_or_else(|| {
        format!("{text:?} is not Unix seconds (digits, an optional fraction: 1700000000.25)")
    })
}

pub(crate) fn run(cmd: SlcanCmd) -> Result<()> {
    match cmd {
        SlcanCmd::Serve(a) => serve(a),
    }
}

/// The served segment's transport (it holds its share of the simulated focal plane) and a
/// description for the banner.
fn open_segment(a: &ServeArgs) -> Result<(Box<dyn Transport>, String, String)> {
    let layout = a.bus.layout.build()?;
    let mut state = String::new();
    let (world, mut transports): (&str, Vec<Box<dyn Transport>>) = match a.bus.bus.as_str() {
        "twin" => {
            let twin = TwinFocalPlane::new(&layout, &a.bus.twin_config())?;
            state = power_up(&twin, &layout, a.bus.first_boot)?;
            let t = twin
                .transports()
                .into_iter()
                .map(|t| Box::new(t) as Box<dyn Transport>)
                .collect();
            ("the digital twin", t)
        }
        "sim" => {
            let sim = SimFocalPlane::new(&layout, &a.bus.sim_config());
            let t = sim
                .transports()
                .into_iter()
                .map(|t| Box::new(t) as Box<dyn Transport>)
                .collect();
            ("the protocol-level simulation", t)
        }
        other => bail!(
            "--bus {other}: `tessera slcan serve` serves a simulated segment, `--bus twin` or \
             `--bus sim` (to reach hardware, plug the adapter in instead)"
        ),
    };
    if a.segment >= transports.len() {
        bail!(
            "--segment {}: layout `{}` has {} segment(s) (0..{})",
            a.segment,
            layout.name,
            transports.len(),
            transports.len().saturating_sub(1)
        );
    }
    let segment = transports.swap_remove(a.segment);
    let what = format!(
        "segment {} of {world} ({} layout, {} robots in all)",
        a.segment,
        layout.name,
        layout.robots.len()
    );
    Ok((segment, what, state))
}

/// The twin's nodes boot without ids, as real boards do; a tool behind the adapter expects a
/// focal plane the host has brought up, so first light (UID discovery, ids from the board-test
/// record) runs before serving. `--first-boot` serves the nodes as they booted, for engineers
/// who drive the UID search themselves; `--preassigned-ids` boots them with their ids.
fn power_up(twin: &TwinFocalPlane, layout: &Layout, first_boot: bool) -> Result<String> {
    if twin.preassigned_ids {
        return Ok("nodes booted with their ids in the firmware (--preassigned-ids)".to_owned());
    }
    if first_boot {
        return Ok(
            "nodes booted without ids (--first-boot): they answer only the UID search \
                   until the host assigns them"
                .to_owned(),
        );
    }
    let wall = std::time::Instant::now();
    let mut fp = twin.unassigned_focal_plane(layout.clone(), EngineConfig::default());
    let fl = twin
        .first_light(&mut fp)
        .context("first light (UID discovery and node-id assignment) before serving")?;
    let text = first_light_text(&fl, layout.robots.len(), wall.elapsed().as_secs_f64());
    Ok(format!(
        "{text}\n  (--first-boot serves the nodes unassigned)"
    ))
}

fn serve(a: ServeArgs) -> Result<()> {
    let (segment, what, state) = open_segment(&a)?;
    let pty = Pty::open().context("opening a pseudo-terminal")?;
    if let Some(link) = &a.link {
        if link.symlink_metadata().is_ok() {
            std::fs::remove_file(link).with_context(|| format!("replacing {}", link.display()))?;
        }
        std::os::unix::fs::symlink(&pty.path, link)
            .with_context(|| format!("linking {} to {}", link.display(), pty.path))?;
    }
    let dialect = match a.dialect {
        DialectName::Lawicel => Dialect::Lawicel,
        DialectName::Canable => Dialect::Canable,
    };
    let device = a
        .link
        .as_ref()
        .map_or(pty.path.clone(), |l| l.display().to_string());
    println!(
        "slcan adapter ({dialect:?}) on {} serving {what}, 1 Mbit/s, virtual time at the wall clock",
        pty.path
    );
    if !state.is_empty() {
        println!("  {state}");
    }
    println!("  python-can: can.Bus(interface=\"slcan\", channel=\"{device}\", bitrate=1000000)");
    println!("  slcand:     slcand -o -c -s8 {device} slcan0 && ip link set slcan0 up");
    println!("  Tessera:    tessera fleet --bus slcan:{device} status");
    println!("Ctrl-C stops.");
    // Runs until the process is stopped: the pty's tool side is held open, so tools may come
    // and go (each opens and closes the channel).
    let stop = Arc::new(AtomicBool::new(false));
    let poll = Duration::from_millis(a.poll_ms.max(1));
    match &a.bus.record {
        Some(path) => {
            let f = File::create(path).with_context(|| format!("creating {path}"))?;
            let name = segment.name().to_owned();
            // Line by line, so that a log cut by Ctrl-C ends on a whole line.
            let out = LineWriter::new(f);
            let rec = match a.bus.record_epoch {
                Some(us) => Recorder::with_epoch_us(segment, out, &name, us),
                None => Recorder::new(segment, out, &name),
            };
            emulator::run_as(dialect, pty.master, rec, stop, poll)?;
        }
        None => {
            emulator::run_as(dialect, pty.master, segment, stop, poll)?;
        }
    }
    Ok(())
}
