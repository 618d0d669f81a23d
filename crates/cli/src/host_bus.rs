//! Shared options of the fleet commands: which focal plane, which buses, and the simulated
//! hardware's error sources.

use std::fs::File;
use std::io::BufWriter;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use tessera_geometry::{CalibrationSpread, Layout};
use tessera_host::Transport;
use tessera_host::engine::EngineConfig;
use tessera_host::fleet::FocalPlane;
use tessera_host::fleet::commission::CommissionConfig;
use tessera_host::sim::{ErrorSources, SimConfig, SimFocalPlane};
use tessera_host::transport::candump::Recorder;
use tessera_host::transport::slcan::Slcan;
use tessera_host::transport::socketcan::SocketCan;
use tessera_host::twin::{FirstLight, TwinConfig, TwinFocalPlane};

use crate::args;

/// Focal-plane presets.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub(crate) enum LayoutName {
    /// One 63-robot module.
    Module,
    /// One full CAN segment (12 modules, 756 robots).
    Segment,
    /// MUST: 318 modules, 20,034 robots, 27 segments.
    Must,
    /// WST: 508 modules, 32,004 robots, 43 segments.
    Wst,
    /// WST as the paper counts it: 476 modules, 1,428 boards, 29,988 robots, 40 segments.
    WstPaper,
}

impl LayoutName {
    /// The layout.
    pub(crate) fn build(self) -> Result<Layout> {
        if self == Self::WstPaper {
            // Paper, "Scalability": ~476 modules and 1,428 boards for WST.
            let mut l = Layout::tiled(
                tessera_geometry::InstrumentConfig::tessera(),
                tessera_geometry::TilingSpec::MinRobots(476 * 63),
            )
            .map_err(|e| anyhow::anyhow!("{e}"))?;
            l.name = "wst-paper".into();
            return Ok(l);
        }
        let name = match self {
            Self::Module => "module",
            Self::Segment => "segment",
            Self::Must => "must",
            Self::Wst | Self::WstPaper => "wst",
        };
        Layout::preset(name).map_err(|e| anyhow::anyhow!("{e}"))
    }
}

/// Buses and simulation options.
#[derive(Debug, Clone, Args)]
pub(crate) struct BusArgs {
    /// Focal plane.
    #[arg(long, value_enum, default_value = "module")]
    pub(crate) layout: LayoutName,
    /// Buses: `twin` (the default: the digital twin, the real firmware in every MCU on motor,
    /// gear, sensing and bus physics, in virtual time), `sim` (the host's protocol-level
    /// simulation: virtual positioners that answer the protocol but do NOT run the firmware;
    /// fast, for scale experiments), `socketcan:can0,can1,...` or `slcan:/dev/ttyACM0[?baud=N&bitrate=N],...`
    /// (one interface per segment of the layout, in order).
    #[arg(long, default_value = "twin")]
    pub(crate) bus: String,
    /// Record every frame of segment 0 as a `candump -L` log.
    #[arg(long)]
    pub(crate) record: Option<String>,
    /// Time of the recording's bus-time zero, Unix seconds (default: chosen so that the
    /// recording's first moment is the wall clock when it began).
    #[arg(long, value_parser = crate::slcan::unix_seconds_us)]
    pub(crate) record_epoch: Option<u64>,
    /// Seed of every random draw of the simulation.
    #[arg(long, default_value_t = 1)]
    pub(crate) seed: u64,
    /// Simulation: fraction of frames destroyed by bus errors (retransmitted).
    #[arg(long, default_value_t = 0.0, value_parser = args::probability)]
    pub(crate) error_rate: f64,
    /// Simulation (`sim` only): fraction of frames one receiver misses (FIFO overrun).
    #[arg(long, default_value_t = 0.0, value_parser = args::probability)]
    pub(crate) rx_drop_rate: f64,
    /// Simulation: nodes start unassigned and without datum (first boot): `fleet discover`
    /// assigns them itself; any other command first runs discovery with the board-test
    /// record, then proceeds without a datum (`reconfigure` datums them). Without it the
    /// twin's nodes still boot unassigned, but first light assigns them and they are datumed.
    #[arg(long)]
    pub(crate) first_boot: bool,
    /// Twin: boot the nodes with their ids already in the firmware, skipping first-light
    /// discovery (faster; the bus then never carries a UID search).
    #[arg(long, conflicts_with = "first_boot")]
    pub(crate) preassigned_ids: bool,
    /// Simulation: centre position tolerance, um (1 sigma per axis).
    #[arg(long, default_value_t = 20.0, value_parser = args::tolerance)]
    pub(crate) centre_tolerance_um: f64,
    /// Simulation: arm-length tolerance, um (1 sigma).
    #[arg(long, default_value_t = 10.0, value_parser = args::tolerance)]
    pub(crate) arm_tolerance_um: f64,
    /// Simulation: zero-angle tolerance, deg (1 sigma).
    #[arg(long, default_value_t = 0.5, value_parser = args::tolerance)]
    pub(crate) zero_tolerance_deg: f64,
    /// Simulation: datum rotor-angle uncertainty alpha_hs0, electrical deg (paper: +/-40).
    #[arg(long, default_value_t = 40.0, value_parser = args::non_negative_f64)]
    pub alpha_hs0_elec_deg: f64,
    /// Simulation: gear backlash at the joint, deg (default: the twin's gear preset, 1 deg;
    /// `sim`: 0.05 deg).
    #[arg(long, value_parser = args::non_negative_f64)]
    pub(crate) backlash_deg: Option<f64>,
    /// Twin: backlash compensation written to the firmware at commissioning, deg (default:
    /// the gear preset's catalogue play, 1 deg, whatever each robot's own play is).
    #[arg(long, value_parser = args::non_negative_f64)]
    pub(crate) backlash_comp_deg: Option<f64>,
    /// Twin: `adversarial` (every robot its own motor, gear, stops and backlash, drawn around
    /// the datasheet part the firmware and host assume; docs/twin.md) or `ideal` (every robot
    /// the nominal part: the world of the earlier figures).
    #[arg(long, default_value = "adversarial")]
    pub(crate) world: tessera_twin::World,
}

/// The simulated focal plane behind the buses, if any.
#[allow(clippy::large_enum_variant)] // one value per process, never moved in a loop
pub(crate) enum Simulated {
    /// Hardware: nothing simulated.
    None,
    /// The host's protocol-level simulation.
    Sim(SimFocalPlane),
    /// The digital twin.
    Twin(TwinFocalPlane),
}

impl Simulated {
    /// On the twin, what its buses and CPUs counted (twin-side: a host reads none of it from
    /// the nodes; its own interface's counters are the "host" figures).
    pub(crate) fn print_twin_report(&self) {
        let Self::Twin(twin) = self else {
            return;
        };
        let p = tessera_host::transport::twin::lock(&twin.plane);
        let mut bus = tessera_twin::BusStats::default();
        let mut cpu = tessera_twin::CpuStats::default();
        let mut host_max = (0u16, 0u16);
        for s in &p.segments {
            bus.accumulate(&s.stats());
            cpu.accumulate(&s.cpu_stats());
            host_max = (
                host_max.0.max(s.host_errors.max_tec),
                host_max.1.max(s.host_errors.max_rec),
            );
        }
        let mcus = p.robot_count().max(1) as f64;
        let elapsed = (bus.elapsed_ns as f64).max(1.0);
        println!(
            "twin buses ({} segment(s), totals; load is the mean over the segments):",
            p.segments.len()
        );
        let mut mean = bus;
        mean.busy_ns /= p.segments.len().max(1) as u64;
        println!("{mean}");
        println!(
            "host interfaces max TEC {}, max REC {}",
            host_max.0, host_max.1
        );
        println!(
            "twin CPUs       mean load over the run {:.2} %, busiest MCU {:.2} %; {} late ticks (max {:.1} us late), {} lost ticks (overruns)",
            100.0 * cpu.busy_ns as f64 / (elapsed * mcus),
            100.0 * cpu.max_mcu_busy_ns as f64 / elapsed,
            cpu.late_ticks,
            cpu.max_tick_latency_ns as f64 * 1e-3,
            cpu.lost_ticks
        );
    }
}

impl BusArgs {
    /// The simulation configuration these options describe.
    pub(crate) fn sim_config(&self) -> SimConfig {
        SimConfig {
            error_rate: self.error_rate,
            rx_drop_rate: self.rx_drop_rate,
            seed: self.seed,
            commissioned: !self.first_boot,
            errors: ErrorSources {
                calibration: self.calibration(),
                datum_error_elec_deg: self.alpha_hs0_elec_deg,
                backlash_deg: self.backlash_deg.unwrap_or(0.05),
                ..ErrorSources::default()
            },
            ..SimConfig::default()
        }
    }

    fn calibration(&self) -> CalibrationSpread {
        CalibrationSpread {
            centre_mm: self.centre_tolerance_um * 1e-3,
            arm_mm: self.arm_tolerance_um * 1e-3,
            alpha_zero_deg: self.zero_tolerance_deg,
            beta_zero_deg: self.zero_tolerance_deg,
        }
    }

    /// The twin configuration these options describe.
    pub(crate) fn twin_config(&self) -> TwinConfig {
        TwinConfig {
            calibration: self.calibration(),
            hs0_uncertainty_elec_deg: self.alpha_hs0_elec_deg,
            backlash_deg: self.backlash_deg,
            world: self.world,
            seed: self.seed,
            board: None,
            preassigned_ids: self.preassigned_ids,
        }
    }

    /// Opens the buses. On the twin, first light runs (UID discovery and node-id assignment)
    /// unless `--preassigned-ids` or `--first-boot`, then `commission` writes the backlash
    /// compensation and runs the sequenced datum of every robot (its robots boot without one),
    /// unless `--first-boot`.
    pub(crate) fn open(&self, commission: bool) -> Result<(Simulated, FocalPlane)> {
        self.open_prepared(!self.first_boot, commission)
    }

    /// As [`Self::open`], with first light run only if `discover` (`tessera fleet discover`
    /// runs it itself).
    pub(crate) fn open_prepared(
        &self,
        discover: bool,
        commission: bool,
    ) -> Result<(Simulated, FocalPlane)> {
        if self.bus == "twin" {
            return self.open_twin(discover && !self.first_boot, commission);
        }
        let (sim, fp) = self.open_bus()?;
        Ok((sim.map_or(Simulated::None, Simulated::Sim), fp))
    }

    fn open_twin(&self, discover: bool, commission: bool) -> Result<(Simulated, FocalPlane)> {
        if self.rx_drop_rate > 0.0 {
            bail!(
                "--rx-drop-rate is a fault of the protocol-level simulation (--bus sim); the twin's \
                 receivers lose frames only when their 3-deep FIFOs really overflow"
            );
        }
        let layout = self.layout.build()?;
        let twin = TwinFocalPlane::new(&layout, &self.twin_config())?;
        if self.error_rate > 0.0 {
            let mut p = tessera_host::transport::twin::lock(&twin.plane);
            for s in &mut p.segments {
                s.bus.faults.corrupt_probability = self.error_rate;
            }
        }
        let transports: Vec<Box<dyn Transport>> = twin
            .transports()
            .into_iter()
            .map(|t| Box::new(t) as Box<dyn Transport>)
            .collect();
        let transports = self.recorded(transports)?;
        let mut fp = FocalPlane::new(layout, transports, EngineConfig::default());
        crate::interrupt::watch(&mut fp); // a signal during discovery or the datum stops it
        if discover && !twin.preassigned_ids {
            first_light(&twin, &mut fp)?;
        }
        if commission && !self.first_boot {
            let comp = self
                .backlash_comp_deg
                .map_or(twin.nominal_backlash_deg, |b| [b, b]);
            let wall = std::time::Instant::now();
            let rep = fp.commission(&CommissionConfig {
                backlash_deg: Some(comp),
                ..CommissionConfig::default()
            });
            println!(
                "twin ({} world) commissioned: backlash compensation {:.3}/{:.3} deg, sequenced \
                 datum (alpha, then beta with the alphas aligned): {} of {} robots ready, {:.1} s \
                 of virtual time ({:.1} s wall)",
                twin.world,
                comp[0],
                comp[1],
                rep.ok_count(),
                rep.robots.len(),
                rep.end_s,
                wall.elapsed().as_secs_f64()
            );
            let f = rep.failures();
            for (r, stage, why) in f.iter().take(20) {
                println!("  robot {r} at {stage}: {why}");
            }
            if f.len() > 20 {
                println!("  ... {} more", f.len() - 20);
            }
        }
        Ok((Simulated::Twin(twin), fp))
    }

    fn recorded(&self, mut transports: Vec<Box<dyn Transport>>) -> Result<Vec<Box<dyn Transport>>> {
        if let Some(path) = &self.record
            && !transports.is_empty()
        {
            let f = File::create(path).with_context(|| format!("creating {path}"))?;
            let first = transports.remove(0);
            let name = first.name().to_owned();
            let out = BufWriter::new(f);
            let rec = match self.record_epoch {
                Some(us) => Recorder::with_epoch_us(first, out, &name, us),
                None => Recorder::new(first, out, &name),
            };
            transports.insert(0, Box::new(rec));
        }
        Ok(transports)
    }

    fn open_bus(&self) -> Result<(Option<SimFocalPlane>, FocalPlane)> {
        let layout = self.layout.build()?;
        let segments = layout.segment_count().max(1);
        let (sim, transports): (Option<SimFocalPlane>, Vec<Box<dyn Transport>>) = if self.bus
            == "sim"
        {
            let sim = SimFocalPlane::new(&layout, &self.sim_config());
            let t = sim
                .transports()
                .into_iter()
                .map(|t| Box::new(t) as Box<dyn Transport>)
                .collect();
            (Some(sim), t)
        } else if let Some(list) = self.bus.strip_prefix("socketcan:") {
            let mut v: Vec<Box<dyn Transport>> = Vec::new();
            for name in list.split(',') {
                v.push(Box::new(SocketCan::open(name.trim())?));
            }
            (None, v)
        } else if let Some(list) = self.bus.strip_prefix("slcan:") {
            let mut v: Vec<Box<dyn Transport>> = Vec::new();
            for (i, spec) in list.split(',').enumerate() {
                v.push(Box::new(Slcan::open_spec(
                    &format!("slcan{i}"),
                    spec.trim(),
                )?));
            }
            (None, v)
        } else {
            bail!(
                "unknown --bus `{}`: use twin, sim, socketcan:IFACE[,IFACE...] or slcan:DEVICE[,DEVICE...]",
                self.bus
            );
        };
        if transports.len() != segments {
            bail!(
                "layout `{}` has {segments} CAN segment(s) but --bus names {} interface(s): give one per segment",
                layout.name,
                transports.len()
            );
        }
        let transports = self.recorded(transports)?;
        let fp = FocalPlane::new(layout, transports, EngineConfig::default());
        Ok((sim, fp))
    }
}

/// First light on the twin: discovery and node-id assignment on every segment, reported.
fn first_light(twin: &TwinFocalPlane, fp: &mut FocalPlane) -> Result<()> {
    let wall = std::time::Instant::now();
    let fl = twin
        .first_light(fp)
        .context("first light (UID discovery and node-id assignment)")?;
    println!(
        "{}",
        first_light_text(&fl, fp.layout.robots.len(), wall.elapsed().as_secs_f64())
    );
    Ok(())
}

/// What first light did, as the fleet commands and `slcan serve` print it: the summary line,
/// then the problems and the robots left without an id.
pub(crate) fn first_light_text(fl: &FirstLight, robots: usize, wall_s: f64) -> String {
    let mut text = format!(
        "first light: {} of {robots} nodes discovered by UID and given their ids from the \
         board-test record, {} probes, {:.2} s of bus time ({wall_s:.1} s wall)",
        fl.assigned(),
        fl.probes(),
        fl.elapsed_s(),
    );
    for p in fl.problems().iter().take(20) {
        text.push_str(&format!("\n  problem: {p}"));
    }
    if fl.assigned() < robots {
        text.push_str(&format!(
            "\n  {} robots did not take an id: they will not answer",
            robots - fl.assigned()
        ));
    }
    text
}
