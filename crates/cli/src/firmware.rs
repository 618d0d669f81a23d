//! `tessera firmware ...`: the positioner firmware logic on the host.

use anyhow::{Result, anyhow};
use clap::Subcommand;
use tessera_firmware::layout::{self, PageRange};
use tessera_firmware::scenarios::{self, Bench};

use crate::args;

/// Firmware subcommands.
#[derive(Subcommand)]
pub(crate) enum FirmwareCmd {
    /// Print the STM32G431 internal-flash map shared by the bootloader and the application.
    Layout,
    /// Run the positioner scenario checks (the same ones QEMU runs on the Cortex-M4).
    Scenarios,
    /// Datum one axis on a synthetic DC-link current trace; print the calibration found.
    Datum {
        /// Hard stop position below the start angle, degrees (0.5-360).
        #[arg(long, default_value_t = 123.4, value_parser = args::finite_f64)]
        stop_deg: f64,
    },
}

/// Runs a firmware subcommand.
pub(crate) fn run(cmd: FirmwareCmd) -> Result<()> {
    match cmd {
        FirmwareCmd::Layout => {
            let row = |name: &str, r: PageRange| {
                println!(
                    "{name:<14} pages {:>2}-{:>2}  0x{:08X}-0x{:08X}  {:>3} KB",
                    r.first,
                    r.first + r.count - 1,
                    layout::FLASH_BASE + r.start_offset(),
                    layout::FLASH_BASE + r.end_offset() - 1,
                    r.len_bytes() / 1024
                )
            };
            row("bootloader", layout::BOOTLOADER);
            row("application", layout::APPLICATION);
            row("boot status", layout::BOOT_STATUS);
            row("trajectories", layout::TRAJECTORIES);
            row("config log", layout::CONFIG_LOG);
            row("position log", layout::POSITION_LOG);
            println!("trajectory slots: {}", layout::TRAJECTORY_SLOTS);
            Ok(())
        }
        FirmwareCmd::Scenarios => {
            let check = |name: &str, r: Result<(), &'static str>| -> Result<()> {
                r.map_err(|e| anyhow!("{name}: {e}"))?;
                println!("ok  {name}");
                Ok(())
            };
            check("holding", scenarios::holding(&mut Bench::new(), 100))?;
            check("go-to move", scenarios::one_axis_move(&mut Bench::new()))?;
            check(
                "trajectory from the sync edge",
                scenarios::trajectory_both(&mut Bench::new()),
            )?;
            check(
                "datum on a synthetic trace",
                scenarios::datum_on_synthetic_trace(&mut Bench::new(), 123.4),
            )?;
            let n = scenarios::collision_latency(&mut Bench::new())
                .map_err(|e| anyhow!("collision: {e}"))?;
            println!("ok  collision braked after {n} ticks ({} us)", n * 500);
            println!(
                "size_of::<Positioner>() = {} bytes",
                core::mem::size_of::<tessera_firmware::Positioner>()
            );
            Ok(())
        }
        FirmwareCmd::Datum { stop_deg } => {
            if !(0.5..=360.0).contains(&stop_deg) {
                return Err(anyhow!(
                    "--stop-deg {stop_deg} outside 0.5-360 (the datum sweeps at most 370 deg)"
                ));
            }
            let mut b = Bench::new();
            // Lossless enough: the range check above bounds it, the trace is in f32.
            scenarios::datum_on_synthetic_trace(&mut b, stop_deg as f32)
                .map_err(|e| anyhow!("datum: {e}"))?;
            let a = &b.pos.axes[0];
            println!(
                "alpha_hs0 = {:.2} electrical deg, peak current {:.1} mA",
                a.hs0.to_deg(),
                a.datum_peak_ma
            );
            println!(
                "joint angle after the back-off: {:.4} deg",
                a.position / 2000.0
            );
            Ok(())
        }
    }
}
