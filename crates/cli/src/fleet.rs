//! `tessera fleet ...`: fleet commands on every segment at once.

use std::collections::BTreeMap;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use tessera_geometry::JointAngles;
use tessera_host::engine::CommandError;
use tessera_host::fleet::motion::{MotionReport, PlayRefused};
use tessera_host::fleet::{FocalPlane, PerRobot};
use tessera_protocol::{Axes, AxisSel, ConfigKey, LowPowerMode};

use crate::host_bus::BusArgs;
use crate::interrupt;
use crate::{args, discovery};

/// `tessera fleet` options.
#[derive(Debug, Args)]
pub(crate) struct FleetArgs {
    /// Buses and layout.
    #[command(flatten)]
    pub(crate) bus: BusArgs,
    /// Robot database (docs/database.md): `goto`, `play` and `datum` add to each robot's
    /// health counters there, `status` records each node's firmware version.
    #[arg(long, value_name = "PATH", global = true)]
    pub(crate) db: Option<std::path::PathBuf>,
    /// What to do.
    #[command(subcommand)]
    pub(crate) cmd: FleetCmd,
}

/// Fleet subcommands.
#[derive(Debug, Subcommand)]
pub(crate) enum FleetCmd {
    /// Status bits of every robot (summary; `--all` lists each).
    Status {
        /// One line per robot.
        #[arg(long)]
        all: bool,
    },
    /// First boot: find unassigned nodes by MCU UID and give them their ids.
    Discover {
        /// Commissioning map: `uid_hex,segment,module,board,positioner` lines.
        #[arg(long)]
        uid_map: Option<String>,
        /// Write the ids given as a commissioning map here.
        #[arg(long)]
        write_map: Option<String>,
    },
    /// Datum (hard-stop calibration) of every robot.
    Datum {
        /// Axes.
        #[arg(long, value_enum, default_value = "both")]
        axes: AxesArg,
    },
    /// Move one robot to joint angles (no plan: only for a robot whose neighbours are clear);
    /// fails if it collides, ends braked or ends off the target.
    #[command(allow_negative_numbers = true)]
    Goto {
        /// Robot index in the layout.
        robot: usize,
        /// Alpha joint angle, deg.
        #[arg(value_parser = args::finite_f64)]
        alpha_deg: f64,
        /// Beta joint angle, deg.
        #[arg(value_parser = args::finite_f64)]
        beta_deg: f64,
    },
    /// Play a plan (JSON from `tessera plan --out`): refused unless it was made for this
    /// focal plane and the independent verifier passes it from the positions read back from
    /// the robots; then upload, start every robot together, and check every robot's end.
    Play {
        /// The plan file.
        plan: std::path::PathBuf,
        /// Trajectory slot to store it in (0-49).
        #[arg(long, default_value_t = 0, value_parser = args::slot)]
        slot: u8,
    },
    /// Emergency stop: broadcast stop on every segment.
    Stop,
    /// Joint angles of every robot as the firmware reports them, as CSV
    /// `robot,alpha_deg,beta_deg` (the form `tessera plan --current` reads).
    Positions {
        /// Write the CSV here instead of standard output.
        #[arg(short, long)]
        out: Option<std::path::PathBuf>,
    },
    /// Currents, supply and temperatures of every robot.
    Telemetry,
    /// Write one configuration value on every robot (checked against the key's range, as the
    /// firmware checks it, before anything is sent).
    #[command(allow_negative_numbers = true)]
    Config {
        /// Key, e.g. MaxSpeed (see `tessera protocol commands` and the protocol docs).
        #[arg(value_parser = args::config_key)]
        key: ConfigKey,
        /// Axis: alpha, beta or node.
        #[arg(value_enum)]
        axis: AxisArg,
        /// Value in the key's unit.
        value: i32,
        /// Also save to flash.
        #[arg(long)]
        save: bool,
    },
    /// Enter or leave the static low-power mode (science exposures).
    LowPower {
        /// `enter` or `leave`.
        #[arg(value_enum)]
        what: EnterLeave,
    },
}

/// Axes to datum.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub(crate) enum AxesArg {
    /// Alpha only.
    Alpha,
    /// Beta only.
    Beta,
    /// Both.
    Both,
}

/// Config axis selector.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub(crate) enum AxisArg {
    /// Alpha.
    Alpha,
    /// Beta.
    Beta,
    /// Node-wide value.
    Node,
}

impl AxisArg {
    /// The protocol's selector.
    fn sel(self) -> AxisSel {
        match self {
            Self::Alpha => AxisSel::Alpha,
            Self::Beta => AxisSel::Beta,
            Self::Node => AxisSel::Node,
        }
    }
}

/// Refuses a configuration write the robots would refuse (a per-axis key for the node or the
/// reverse, a value outside the key's range), before the buses open.
fn check_config(key: ConfigKey, axis: AxisArg, value: i32) -> Result<()> {
    if key.per_axis() == matches!(axis, AxisArg::Node) {
        bail!(
            "{} is {} value",
            key.name(),
            if key.per_axis() {
                "a per-axis (alpha or beta)"
            } else {
                "a node-wide (node)"
            }
        );
    }
    key.validate(value).map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(())
}

/// Enter or leave.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub(crate) enum EnterLeave {
    /// Enter.
    Enter,
    /// Leave.
    Leave,
}

fn summarize<T>(fp: &FocalPlane, what: &str, r: &PerRobot<T>) -> usize {
    let failed: Vec<(&usize, &CommandError)> = r
        .iter()
        .filter_map(|(i, x)| x.as_ref().err().map(|e| (i, e)))
        .collect();
    println!(
        "{what}: {} of {} robots ok on {} segment(s), bus clock {:.3} s",
        r.len() - failed.len(),
        r.len(),
        fp.fleet.len(),
        fp.now().as_secs_f64()
    );
    for (i, e) in failed.iter().take(40) {
        println!("  robot {i}: {e}");
    }
    if failed.len() > 40 {
        println!("  ... {} more", failed.len() - 40);
    }
    failed.len()
}

/// Prints a motion report: one line with every robot asked counted, then each robot with a
/// problem. Returns how many robots have one.
fn report_motion(fp: &FocalPlane, what: &str, rep: &MotionReport) -> usize {
    let failures = rep.failures();
    let others = failures.iter().filter(|(_, m)| !m.asked).count();
    println!(
        "{what}: {} of {} robots ended where commanded, unharmed{}; bus clock {:.3} s",
        rep.ok_count(),
        rep.asked(),
        if others > 0 {
            format!("; {others} robot(s) not moved by this command were hit")
        } else {
            String::new()
        },
        fp.now().as_secs_f64()
    );
    for (r, m) in rep.robots.iter().filter(|(_, m)| m.asked && m.ok()).take(3) {
        if rep.asked() <= 3
            && let Some(p) = m.position
        {
            println!(
                "  robot {r}: at alpha {:.4} deg, beta {:.4} deg",
                p.alpha_deg, p.beta_deg
            );
        }
    }
    for (r, m) in failures.iter().take(40) {
        let name = fp.robot_ref(*r).map_or("-".into(), |x| x.to_string());
        let why: Vec<String> = m.problems.iter().map(ToString::to_string).collect();
        println!(
            "  robot {r} ({name}){}: {}",
            if m.asked {
                ""
            } else {
                ", not moved by this command"
            },
            why.join("; ")
        );
    }
    if failures.len() > 40 {
        println!("  ... {} more", failures.len() - 40);
    }
    failures.len()
}

/// The end of a datum: every robot's collision reports and status bits (no pose is
/// commanded: the datum finds it).
fn datum_outcome(
    fp: &mut FocalPlane,
    earlier: &PerRobot<()>,
    db: Option<&std::path::Path>,
) -> Result<usize> {
    interrupt::stop_if_requested(fp)?;
    let asked: BTreeMap<usize, Option<JointAngles>> =
        (0..fp.layout.robots.len()).map(|r| (r, None)).collect();
    let rep = fp.finish_motion(&asked, earlier, Duration::from_secs(30));
    interrupt::stop_if_requested(fp)?;
    count_health(db, fp, &rep, true)?;
    Ok(report_motion(fp, "datum", &rep))
}

/// The robot database of `--db`, checked to be this plane's.
fn open_db(path: &std::path::Path, fp: &FocalPlane) -> Result<tessera_store::Store> {
    let store = tessera_store::Store::open(path)
        .with_context(|| format!("robot database {}", path.display()))?;
    store
        .check_layout(&fp.layout)
        .with_context(|| format!("robot database {}", path.display()))?;
    Ok(store)
}

/// `--db`: adds a motion's counts to the robots' health counters.
fn count_health(
    db: Option<&std::path::Path>,
    fp: &FocalPlane,
    rep: &MotionReport,
    datum: bool,
) -> Result<()> {
    let Some(p) = db else { return Ok(()) };
    let deltas = crate::db::record::health_of_motion(rep, datum);
    open_db(p, fp)?.add_health(tessera_store::Timestamp::now(), &deltas)?;
    println!(
        "robot database: health counters of {} robots updated",
        deltas.len()
    );
    Ok(())
}

fn target_of(fp: &FocalPlane, robot: usize) -> tessera_host::engine::Target {
    tessera_host::engine::Target {
        segment: fp.robot_ref(robot).map_or(0, |r| r.segment),
        address: fp
            .robot_ref(robot)
            .map_or(tessera_protocol::Address::Segment, |r| {
                tessera_protocol::Address::Node(r.node)
            }),
    }
}

/// Refuses a go-to target that is not a finite pose inside the joint ranges, or a robot the
/// layout does not have, before anything is sent.
fn check_target(layout: &tessera_geometry::Layout, robot: usize, j: JointAngles) -> Result<()> {
    let n = layout.robots.len();
    if robot >= n {
        bail!(
            "robot {robot}: the layout `{}` has robots 0..{n}",
            layout.name
        );
    }
    let r = layout.instrument.joint_ranges;
    for (name, v, lo, hi) in [
        ("alpha", j.alpha_deg, r.alpha_min_deg, r.alpha_max_deg),
        ("beta", j.beta_deg, r.beta_min_deg, r.beta_max_deg),
    ] {
        if !v.is_finite() {
            bail!("{name} {v}: not a finite angle");
        }
        if v < lo || v > hi {
            bail!("{name} {v} deg: outside the joint range [{lo}, {hi}] deg");
        }
    }
    Ok(())
}

/// Writes every robot's joint angles as `robot,alpha_deg,beta_deg` CSV; robots that did not
/// answer are listed on stderr and counted as failures (and left out of the file).
fn positions(fp: &mut FocalPlane, out: Option<&std::path::Path>) -> Result<usize> {
    let pos = fp.positions();
    let mut csv = String::from("robot,alpha_deg,beta_deg\n");
    let mut failed = 0;
    for (r, p) in &pos {
        match p {
            Ok(p) => csv.push_str(&format!("{r},{},{}\n", p.alpha_deg, p.beta_deg)),
            Err(e) => {
                eprintln!("robot {r}: {e}");
                failed += 1;
            }
        }
    }
    match out {
        Some(path) => {
            std::fs::write(path, &csv).with_context(|| format!("writing {}", path.display()))?;
            println!(
                "wrote {} of {} robots' joint angles to {}",
                pos.len() - failed,
                pos.len(),
                path.display()
            );
        }
        None => print!("{csv}"),
    }
    Ok(failed)
}

/// Runs `tessera fleet`.
pub(crate) fn run(a: FleetArgs) -> Result<()> {
    // On the twin the robots boot without a datum: commission them (backlash compensation,
    // sequenced datum) unless this command is the datum itself or a first-boot discovery.
    let commission = !matches!(a.cmd, FleetCmd::Datum { .. } | FleetCmd::Discover { .. });
    // Before the buses open (on the twin that commissions every robot first).
    match &a.cmd {
        FleetCmd::Goto {
            robot,
            alpha_deg,
            beta_deg,
        } => check_target(
            &a.bus.layout.build()?,
            *robot,
            JointAngles::new(*alpha_deg, *beta_deg),
        )?,
        FleetCmd::Config {
            key, axis, value, ..
        } => check_config(*key, *axis, *value)?,
        _ => {}
    }
    // A signal while robots move (this command's motion, or the twin's commissioning datum)
    // stops every robot and ends the command (`crate::interrupt`).
    let moves = matches!(
        a.cmd,
        FleetCmd::Datum { .. } | FleetCmd::Goto { .. } | FleetCmd::Play { .. }
    );
    let section =
        (moves || (commission && a.bus.bus == "twin")).then(|| interrupt::stoppable("fleet"));
    // `discover` is first light itself: the twin's nodes are left unassigned for it.
    let first_light = !matches!(a.cmd, FleetCmd::Discover { .. });
    let (sim, mut fp) = a.bus.open_prepared(first_light, commission)?;
    interrupt::watch(&mut fp);
    interrupt::stop_if_requested(&mut fp)?;
    if a.bus.first_boot && first_light {
        discovery::first_boot(&sim, &mut fp)?;
    }
    let section = section.filter(|_| moves);
    let failed = match a.cmd {
        FleetCmd::Status { all } => {
            let st = fp.status();
            let mut flags: BTreeMap<String, usize> = BTreeMap::new();
            for s in st.values().flatten() {
                *flags.entry(s.flags.to_string()).or_default() += 1;
            }
            for (f, n) in &flags {
                println!("{n:>6} robots: {f}");
            }
            if all {
                for (r, s) in &st {
                    if let Ok(s) = s {
                        println!(
                            "robot {r} ({}): {} slot {} temp {} C",
                            fp.robot_ref(*r).map_or("-".into(), |x| x.to_string()),
                            s.flags,
                            s.selected_slot,
                            s.temperature_c
                        );
                    }
                }
            }
            if let Some(p) = &a.db {
                let fw = crate::db::record::firmware_of(&mut fp, tessera_store::Timestamp::now());
                open_db(p, &fp)?.record_firmware(&fw)?;
                println!(
                    "robot database: firmware versions of {} robots recorded",
                    fw.len()
                );
            }
            summarize(&fp, "status", &st)
        }
        FleetCmd::Discover { uid_map, write_map } => {
            discovery::discover(&mut fp, uid_map, write_map)?
        }
        FleetCmd::Datum {
            axes: AxesArg::Both,
        } => {
            // Both axes: the collision-free sequence (alpha, then beta with the alphas
            // aligned; `tessera_host::fleet::commission`).
            fp.take_reports();
            let rep = fp.commission(&tessera_host::fleet::commission::CommissionConfig {
                backlash_deg: a.bus.backlash_comp_deg.map(|b| [b, b]),
                ..Default::default()
            });
            println!(
                "datum (sequenced: alpha, then beta with the alphas aligned), bus clock {:.3} s",
                rep.end_s
            );
            let earlier: PerRobot<()> = rep
                .robots
                .iter()
                .map(|(r, x)| {
                    let res = x
                        .as_ref()
                        .map(|_| ())
                        .map_err(|(stage, why)| CommandError::Unsafe {
                            target: target_of(&fp, *r),
                            command: tessera_protocol::CommandCode::Datum,
                            reason: format!("at {stage}: {why}"),
                        });
                    (*r, res)
                })
                .collect();
            datum_outcome(&mut fp, &earlier, a.db.as_deref())?
        }
        FleetCmd::Datum { axes } => {
            let axes = match axes {
                AxesArg::Alpha => Axes::Alpha,
                _ => Axes::Beta,
            };
            fp.take_reports();
            let r = fp.datum(axes, Duration::from_secs(30));
            datum_outcome(&mut fp, &r, a.db.as_deref())?
        }
        FleetCmd::Goto {
            robot,
            alpha_deg,
            beta_deg,
        } => {
            let target = JointAngles::new(alpha_deg, beta_deg);
            let rep = fp.goto_and_check(&[(robot, target)], Duration::from_secs(10));
            interrupt::stop_if_requested(&mut fp)?;
            count_health(a.db.as_deref(), &fp, &rep, false)?;
            report_motion(&fp, "goto", &rep)
        }
        FleetCmd::Play { plan, slot } => play(&mut fp, &plan, slot, a.db.as_deref())?,
        FleetCmd::Stop => {
            let r = fp.stop_all();
            summarize(&fp, "stop", &r)
        }
        FleetCmd::Positions { out } => positions(&mut fp, out.as_deref())?,
        FleetCmd::Telemetry => {
            let t = fp.telemetry();
            let ok: Vec<_> = t.values().flatten().collect();
            if !ok.is_empty() {
                let mean = |f: &dyn Fn(&tessera_protocol::Telemetry) -> f64| {
                    ok.iter().map(|x| f(x)).sum::<f64>() / ok.len() as f64
                };
                println!(
                    "mean: alpha {:.0} mA, beta {:.0} mA, supply {:.0} mV, MCU {:.1} C, driver {:.1} C",
                    mean(&|x| f64::from(x.current_alpha_ma)),
                    mean(&|x| f64::from(x.current_beta_ma)),
                    mean(&|x| f64::from(x.supply_mv)),
                    mean(&|x| f64::from(x.mcu_temp_c)),
                    mean(&|x| f64::from(x.driver_temp_c))
                );
            }
            summarize(&fp, "telemetry", &t)
        }
        FleetCmd::Config {
            key,
            axis,
            value,
            save,
        } => {
            let r = fp.configure(key, axis.sel(), value, save);
            summarize(&fp, "config", &r)
        }
        FleetCmd::LowPower { what } => {
            let r = fp.low_power(matches!(what, EnterLeave::Enter), LowPowerMode::OutputsOff);
            summarize(&fp, "low-power", &r)
        }
    };
    drop(section);
    sim.print_twin_report();
    if failed > 0 {
        bail!("{failed} robot(s) failed (listed above); the others completed");
    }
    Ok(())
}

fn play(
    fp: &mut FocalPlane,
    path: &std::path::Path,
    slot: u8,
    db: Option<&std::path::Path>,
) -> Result<usize> {
    let file = crate::plan::read_plan_file(path)?;
    let played = fp.play(&file, slot);
    interrupt::stop_if_requested(fp)?;
    let (rep, upload_s) = match played {
        Ok(x) => x,
        Err(PlayRefused::Rejected(v)) => {
            for f in v.findings.iter().take(20) {
                println!("  {}", crate::plan::finding_text(f));
            }
            if v.findings.len() > 20 {
                println!("  ... and {} more", v.findings.len() - 20);
            }
            bail!(
                "{}: not played, nothing moved: the verifier rejected it from the robots' read-back positions ({} findings, listed above)",
                path.display(),
                v.findings.len()
            );
        }
        Err(e) => bail!("{}: not played, nothing moved: {e}", path.display()),
    };
    println!(
        "plan {}: verified from the read-back positions, uploaded in {upload_s:.3} s of bus time, {:.2} s of motion planned",
        path.display(),
        file.plan.duration_s()
    );
    count_health(db, fp, &rep, false)?;
    Ok(report_motion(fp, "play", &rep))
}
