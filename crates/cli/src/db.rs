//! `tessera db`: the robot database (one SQLite file, docs/database.md): robots and their
//! states, calibration versions, the move history.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use tessera_store::{
    RobotKey, RobotRecord, RobotState, SCHEMA_VERSION, Store, StoreError, Timestamp, Uid,
    default_path,
};

mod calibration;
pub(crate) mod record;

/// `tessera db` options.
#[derive(Debug, Args)]
pub(crate) struct DbArgs {
    /// Database file. Default: $TESSERA_DB, else $XDG_DATA_HOME/tessera/robots.sqlite, else
    /// $HOME/.local/share/tessera/robots.sqlite.
    #[arg(long, global = true, value_name = "PATH")]
    db: Option<PathBuf>,
    #[command(subcommand)]
    cmd: DbCmd,
}

#[derive(Debug, Subcommand)]
enum DbCmd {
    /// Create the database for a layout: its robots, all enabled, and calibration v1 `nominal`.
    Init {
        /// Layout: module, segment, must, wst or sdss-v.
        #[arg(long)]
        layout: String,
    },
    /// File, schema version, layout, robots by state, calibration versions, moves recorded.
    Info,
    /// List and show robots, set and clear their states, replace a unit.
    #[command(subcommand)]
    Robots(RobotsCmd),
    /// Calibration versions: list, show, tag, diff, export, import.
    #[command(subcommand, alias = "calib")]
    Calibration(calibration::CalibrationCmd),
    /// The move history.
    #[command(subcommand)]
    History(HistoryCmd),
    /// SQLite's full integrity check of the file, and its foreign keys.
    Check,
    /// A consistent copy of the database into a new file, safe while others read and write.
    Backup {
        /// The copy (must not exist).
        dest: PathBuf,
    },
}

#[derive(Debug, Subcommand)]
enum RobotsCmd {
    /// One line per robot (index, address, UID, state, calibration version).
    List {
        /// Only robots in this state.
        #[arg(long, value_parser = parse_state)]
        state: Option<RobotState>,
        /// Only robots that need a calibration campaign (never measured, replaced, or their
        /// last fit failed).
        #[arg(long)]
        needs_campaign: bool,
    },
    /// Everything stored about one robot (index, address s0.m1.b2.p3, or UID).
    Show {
        /// Robot.
        robot: String,
    },
    /// Set a robot's state: enabled, disabled, offline, open-loop, no-collision-detection,
    /// broken-fibre.
    SetState {
        /// Robot.
        robot: String,
        /// New state.
        #[arg(value_parser = parse_state)]
        state: RobotState,
        /// Why (kept with the state and in its history).
        #[arg(long)]
        reason: String,
    },
    /// Put a robot back to `enabled`.
    ClearState {
        /// Robot.
        robot: String,
        /// Why.
        #[arg(long, default_value = "cleared by operator")]
        reason: String,
    },
    /// Store the UIDs of a commissioning map (`tessera fleet discover --write-map`: lines
    /// `uid_hex,segment,module,board,positioner`): unknown ones are learned, a different UID at
    /// a known address is reported (confirm it with `replace`).
    ImportUids {
        /// The map file.
        map: PathBuf,
    },
    /// A new unit at a robot's address: archives the old calibration and health counters;
    /// the robot needs a calibration campaign.
    Replace {
        /// Robot.
        robot: String,
        /// The new unit's MCU UID (24 hex digits).
        #[arg(long)]
        uid: String,
        /// Why.
        #[arg(long)]
        reason: String,
    },
}

#[derive(Debug, Subcommand)]
enum HistoryCmd {
    /// The move history as CSV, oldest first.
    Export {
        /// Only this robot.
        #[arg(long)]
        robot: Option<String>,
        /// Only this field.
        #[arg(long)]
        field: Option<String>,
        /// Output file (default: standard output).
        #[arg(long, short)]
        output: Option<PathBuf>,
    },
    /// The latest reconfigurations: per iteration the accuracy and the time split.
    Reconfigurations {
        /// At most this many, newest first.
        #[arg(long, default_value_t = 5)]
        limit: usize,
    },
}

fn parse_state(s: &str) -> Result<RobotState, String> {
    s.parse()
        .map_err(|e: tessera_store::StoreError| e.to_string())
}

pub(crate) fn run(a: DbArgs) -> Result<()> {
    let path = match a.db {
        Some(p) => p,
        None => default_path()?,
    };
    match a.cmd {
        DbCmd::Init { layout } => init(&path, &layout),
        DbCmd::Info => info(&Store::open(&path)?),
        DbCmd::Check => {
            Store::open(&path)?.check()?;
            println!("{}: integrity ok", path.display());
            Ok(())
        }
        DbCmd::Backup { dest } => {
            Store::open(&path)?.backup_to(&dest)?;
            println!("{} copied to {}", path.display(), dest.display());
            Ok(())
        }
        DbCmd::Robots(cmd) => robots(&mut Store::open(&path)?, cmd),
        DbCmd::Calibration(cmd) => calibration::run(&mut Store::open(&path)?, cmd),
        DbCmd::History(HistoryCmd::Export {
            robot,
            field,
            output,
        }) => {
            let db = Store::open(&path)?;
            let robot = robot.map(|r| robot_index(&db, &r)).transpose()?;
            let n = with_output(output.as_deref(), |w| {
                Ok(db.export_moves_csv(robot, field.as_deref(), w)?)
            })?;
            eprintln!("{n} moves exported");
            Ok(())
        }
        DbCmd::History(HistoryCmd::Reconfigurations { limit }) => {
            reconfigurations(&Store::open(&path)?, limit)
        }
    }
}

fn reconfigurations(db: &Store, limit: usize) -> Result<()> {
    let recs = db.reconfigurations(limit)?;
    if recs.is_empty() {
        println!("no reconfiguration recorded");
    }
    for (id, r) in recs {
        let total: f64 = r
            .iterations
            .iter()
            .map(|i| {
                let t = i.time;
                t.planning_s + t.upload_s + t.motion_s + t.fvc_s + t.processing_s
            })
            .sum();
        println!(
            "#{id} {} layout {} field {}: {} of {} robots targeted, tolerance {} um, {} failures, {total:.2} s",
            r.started, r.layout, r.field, r.targeted, r.robots, r.tolerance_um, r.failures
        );
        if let Some((plan, upload)) = r.preload_s {
            println!("  preloaded blind move: planning {plan:.2} s, upload {upload:.2} s");
        }
        println!(
            "  {:>4} {:>6} {:>9} {:>9} {:>8} {:>8} {:>8} {:>8} {:>8}",
            "iter", "moved", "rms um", "p90 um", "within", "plan s", "motion s", "fvc s", "proc s"
        );
        for i in &r.iterations {
            let (m, t) = (i.measured, i.time);
            println!(
                "  {:>4} {:>6} {:>9.2} {:>9.2} {:>7.1}% {:>8.2} {:>8.2} {:>8.2} {:>8.2}",
                i.index,
                i.moved,
                m.rms_um,
                m.p90_um,
                m.within * 100.0,
                t.planning_s + t.upload_s,
                t.motion_s,
                t.fvc_s,
                t.processing_s
            );
        }
    }
    Ok(())
}

fn init(path: &Path, layout: &str) -> Result<()> {
    let layout = crate::layout::load(layout, None)?;
    let mut db = if path.exists() {
        Store::open(path)?
    } else {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        Store::create(path)?
    };
    let v = db.init_layout(&layout, Timestamp::now())?;
    println!(
        "{}: layout {} ({} robots, all enabled), calibration {v} `nominal`",
        path.display(),
        layout.name,
        layout.robots.len()
    );
    Ok(())
}

fn info(db: &Store) -> Result<()> {
    println!(
        "{} (schema version {} of {SCHEMA_VERSION})",
        db.path().display(),
        db.schema_version()?
    );
    let Some((layout, n)) = db.layout_info()? else {
        println!("  empty: run `tessera db init --layout NAME`");
        return Ok(());
    };
    println!("  layout {layout}, {n} robots");
    let robots = db.robots()?;
    for s in RobotState::ALL {
        let k = robots.iter().filter(|r| r.state == s).count();
        if k > 0 {
            println!("    {s}: {k}");
        }
    }
    let due = robots.iter().filter(|r| r.needs_campaign).count();
    println!("  calibration campaign due for {due} robots");
    let versions = db.versions()?;
    if let Some(last) = versions.last() {
        println!(
            "  {} calibration versions, newest {} ({})",
            versions.len(),
            last.id,
            last.provenance
        );
    }
    println!("  {} moves recorded", db.move_count()?);
    Ok(())
}

fn robot_index(db: &Store, name: &str) -> Result<usize> {
    let key: RobotKey = name.parse()?;
    Ok(db.robot(key)?.index)
}

fn robots(db: &mut Store, cmd: RobotsCmd) -> Result<()> {
    let now = Timestamp::now();
    match cmd {
        RobotsCmd::List {
            state,
            needs_campaign,
        } => {
            println!(
                "{:>6}  {:<14} {:<24} {:<22} {:>4}  reason",
                "robot", "address", "uid", "state", "cal"
            );
            for r in db
                .robots()?
                .iter()
                .filter(|r| state.is_none_or(|s| r.state == s))
                .filter(|r| r.needs_campaign || !needs_campaign)
            {
                println!(
                    "{:>6}  {:<14} {:<24} {:<22} {:>4}  {}",
                    r.index,
                    address(r),
                    r.uid.map(|u| u.to_string()).unwrap_or_else(|| "-".into()),
                    r.state.as_str(),
                    r.current_version.map_or("-".into(), |v| v.to_string()),
                    r.state_reason
                );
            }
        }
        RobotsCmd::Show { robot } => show_robot(db, &robot)?,
        RobotsCmd::SetState {
            robot,
            state,
            reason,
        } => set_state(db, &robot, state, &reason, now)?,
        RobotsCmd::ClearState { robot, reason } => {
            set_state(db, &robot, RobotState::Enabled, &reason, now)?;
        }
        RobotsCmd::ImportUids { map } => import_uids(db, &map)?,
        RobotsCmd::Replace { robot, uid, reason } => {
            let i = robot_index(db, &robot)?;
            let uid: Uid = uid.parse()?;
            let rep = db.replace_robot(i, uid, &reason, now)?;
            println!(
                "robot {i}: unit {} replaced by {}; {} calibrations and {} archived; campaign due",
                rep.old_uid.map_or("(unknown)".into(), |u| u.to_string()),
                rep.new_uid,
                rep.archived_calibrations,
                if rep.archived_health {
                    "its health counters"
                } else {
                    "no health counters"
                }
            );
        }
    }
    Ok(())
}

fn import_uids(db: &mut Store, map: &Path) -> Result<()> {
    let text =
        std::fs::read_to_string(map).with_context(|| format!("reading {}", map.display()))?;
    let parsed = tessera_host::fleet::discovery::read_uid_map(&text)
        .map_err(|e| anyhow::anyhow!("{}: {e}", map.display()))?;
    let mut seen = Vec::new();
    for (segment, nodes) in parsed {
        for (uid, node) in nodes {
            let addr = tessera_geometry::NodeAddress {
                segment,
                module_in_segment: node.module(),
                board: node.board(),
                positioner: node.positioner(),
            };
            let robot = db
                .robot(RobotKey::Address(addr))
                .with_context(|| format!("{}: address {addr}", map.display()))?;
            seen.push((robot.index, Uid(uid)));
        }
    }
    seen.sort();
    let out = db.record_discovery(&seen)?;
    println!(
        "{} UIDs learned, {} confirmed, {} conflicts",
        out.learned.len(),
        out.confirmed,
        out.conflicts.len()
    );
    for (robot, stored, found) in out.conflicts {
        println!(
            "  robot {robot}: stored {stored}, map says {found} (if the unit was replaced: \
             tessera db robots replace {robot} --uid {found} --reason ...)"
        );
    }
    Ok(())
}

fn set_state(
    db: &mut Store,
    robot: &str,
    state: RobotState,
    reason: &str,
    at: Timestamp,
) -> Result<()> {
    let i = robot_index(db, robot)?;
    if reason.trim().is_empty() {
        bail!("--reason must say why robot {i} is {state}");
    }
    db.set_state(i, state, reason, at)?;
    println!("robot {i}: {state} ({reason})");
    Ok(())
}

fn address(r: &RobotRecord) -> String {
    r.node.map_or("-".into(), |n| n.to_string())
}

fn show_robot(db: &Store, name: &str) -> Result<()> {
    let r = db.robot(name.parse()?)?;
    println!(
        "robot {}  address {}  site ({}, {})  uid {}",
        r.index,
        address(&r),
        r.site.q,
        r.site.r,
        r.uid.map_or("unknown".into(), |u| u.to_string())
    );
    println!(
        "state {} since {}: {}",
        r.state, r.state_since, r.state_reason
    );
    match db.current_calibration(r.index)? {
        Some(c) => {
            let v = db.versions()?.into_iter().find(|v| v.id == c.version);
            println!(
                "calibration {}{} ({}){}",
                c.version,
                v.as_ref()
                    .and_then(|v| v.tag.as_ref())
                    .map_or(String::new(), |t| format!(" `{t}`")),
                v.map_or(String::new(), |v| v.provenance),
                if r.needs_campaign {
                    "; campaign due"
                } else {
                    ""
                }
            );
            calibration::print_params(&c.calibration);
        }
        None => println!(
            "calibration: none (replaced unit; the layout's nominal is used); campaign due"
        ),
    }
    match db.health(r.index)? {
        Some(h) => {
            let t = h.totals;
            println!(
                "health since {}: {} moves, {} reversals, {} collisions, {} timeouts, datums {} ok / {} failed, {} faults",
                h.since,
                t.moves,
                t.reversals,
                t.collisions,
                t.timeouts,
                t.datum_ok,
                t.datum_failed,
                t.faults
            );
        }
        None => println!("health: nothing counted yet"),
    }
    if let Some(f) = db.firmware(r.index)? {
        println!(
            "firmware {} (protocol {}, {:?}) seen {}",
            f.firmware, f.protocol, f.program, f.seen
        );
    }
    println!("state history (newest first):");
    for c in db.state_history(r.index, 10)? {
        println!("  {}  {:<22} {}", c.at, c.state.as_str(), c.reason);
    }
    Ok(())
}

/// Runs `f` on the output file (created; an existing file is refused; removed again if
/// writing fails, so no half file is left) or standard output (a reader that closed the
/// pipe early, as `| head` does, ends the command quietly).
fn with_output<T>(path: Option<&Path>, f: impl FnOnce(&mut dyn Write) -> Result<T>) -> Result<T> {
    match path {
        Some(p) => {
            let file = File::options()
                .write(true)
                .create_new(true)
                .open(p)
                .with_context(|| {
                    format!(
                        "creating {} (an existing file is not overwritten)",
                        p.display()
                    )
                })?;
            let mut w = BufWriter::new(file);
            let out = f(&mut w).and_then(|out| {
                w.flush()
                    .with_context(|| format!("writing {}", p.display()))?;
                Ok(out)
            });
            if out.is_err() {
                drop(w);
                let _ = std::fs::remove_file(p);
            }
            out
        }
        None => {
            let stdout = std::io::stdout();
            let mut w = stdout.lock();
            let out = f(&mut w);
            if let Err(e) = &out
                && let Some(StoreError::Output(io)) = e.downcast_ref::<StoreError>()
                && io.kind() == std::io::ErrorKind::BrokenPipe
            {
                std::process::exit(0);
            }
            out
        }
    }
}
