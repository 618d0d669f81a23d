//! `tessera bus-load`: the segment capacity analysis from the protocol's real frame sizes.

use anyhow::Result;
use clap::Args;
use tessera_geometry::{InstrumentConfig, Layout};
use tessera_host::busload::{BusLoadConfig, analyse};

use crate::args;

/// `tessera bus-load` options.
#[derive(Debug, Args)]
pub(crate) struct BusLoadArgs {
    /// Reconfiguration cycle, s (paper: < 40 s).
    #[arg(long, default_value_t = 40.0, value_parser = args::positive_seconds)]
    pub(crate) cycle_s: f64,
    /// Fraction of the cycle the reconfiguration traffic may use (the rest is margin).
    #[arg(long, default_value_t = 0.1, value_parser = args::positive_fraction)]
    pub(crate) budget_fraction: f64,
    /// Correction iterations.
    #[arg(long, default_value_t = 2)]
    pub(crate) corrections: usize,
    /// Telemetry polling rate, Hz (0: no telemetry).
    #[arg(long, default_value_t = 1.0, value_parser = args::non_negative_f64)]
    pub(crate) telemetry_hz: f64,
    /// Seed of the module reconfiguration planned for the waypoint counts.
    #[arg(long, default_value_t = 1)]
    pub(crate) seed: u64,
}

/// Runs `tessera bus-load`.
pub(crate) fn run(a: BusLoadArgs) -> Result<()> {
    let module = Layout::module(InstrumentConfig::tessera()).map_err(|e| anyhow::anyhow!("{e}"))?;
    let cfg = BusLoadConfig {
        cycle_s: a.cycle_s,
        budget_fraction: a.budget_fraction,
        corrections: a.corrections,
        telemetry_hz: a.telemetry_hz,
        seed: a.seed,
    };
    let r = analyse(&module, &cfg)?;
    let p = r.per_robot;
    println!(
        "bus time per robot and reconfiguration (1 Mbit/s, exact stuffed frames, answers included):"
    );
    println!(
        "  status + position reads        {:>8.3} ms",
        p.reads_s * 1e3
    );
    println!(
        "  blind trajectory upload        {:>8.3} ms  ({:.1} waypoints per axis, planned module)",
        p.upload_s * 1e3,
        p.mean_waypoints
    );
    println!("  arm                            {:>8.3} ms", p.arm_s * 1e3);
    println!(
        "  {} corrections (upload + arm)   {:>8.3} ms",
        a.corrections,
        p.corrections_s * 1e3
    );
    println!(
        "  critical path (sum)            {:>8.3} ms",
        p.total_s() * 1e3
    );
    println!(
        "  telemetry at {} Hz             {:>8.3} ms of bus per second (continuous load)",
        a.telemetry_hz,
        p.telemetry_load * 1e3
    );
    println!();
    println!(
        "{:>8} {:>8} {:>14} {:>10} {:>16}",
        "modules", "robots", "critical bus s", "of cycle", "telemetry load"
    );
    for (m, s, f, tl) in &r.rows {
        let mark = if *m == r.max_modules {
            "  <- most within the budget"
        } else if *m == 12 {
            "  (paper: 12)"
        } else {
            ""
        };
        println!(
            "{m:>8} {:>8} {s:>14.3} {:>9.1}% {:>15.1}%{mark}",
            m * 63,
            100.0 * f,
            100.0 * tl
        );
    }
    println!(
        "budget (ASSUMPTION, --budget-fraction): critical-path bus time <= {:.0} % of a {} s reconfiguration = {:.1} s; the rest is margin for retries, firmware-update frames and diagnostics",
        100.0 * a.budget_fraction,
        a.cycle_s,
        a.cycle_s * a.budget_fraction
    );
    println!(
        "most modules per 1 Mbit/s segment within the budget: {} (paper: 12; the protocol's module field holds 0-11)",
        r.max_modules
    );
    Ok(())
}
