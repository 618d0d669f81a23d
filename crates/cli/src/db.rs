//! `tessera db`: the robot database (one SQLite file, docs/database.md): robots and their
//! states, calibration versions, the move history.

use std::fs::File;
use std::io::{BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use tessera_store::{
    Calibration, NewVersion, PARAMS, RobotKey, RobotRecord, RobotState, SCHEMA_VERSION, Store,
    StoredCalibration, Timestamp, Uid, VersionDiff, VersionId, default_path,
};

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
    Calibration(CalibrationCmd),
    /// The move history.
    #[command(subcommand)]
    History(HistoryCmd),
}

#[derive(Debug, Subcommand)]
enum RobotsCmd {
    /// One line per robot (index, address, UID, state, calibration version).
    List {
        /// Only robots in this state.
        #[arg(long, value_parser = parse_state)]
        state: Option<RobotState>,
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
enum CalibrationCmd {
    /// Every version: number, time, tag, robots, provenance.
    List,
    /// A version's calibrations (or one robot's, with its uncertainties).
    Show {
        /// Version number (3, v3) or tag.
        version: String,
        /// Only this robot, every parameter with its uncertainty.
        #[arg(long)]
        robot: Option<String>,
        /// At most this many robots in the table.
        #[arg(long, default_value_t = 20)]
        limit: usize,
    },
    /// Tag a version (or `--remove` its tag).
    Tag {
        /// Version number or current tag.
        version: String,
        /// The new tag.
        tag: Option<String>,
        /// Remove the version's tag.
        #[arg(long, conflicts_with = "tag")]
        remove: bool,
    },
    /// What changed from version A to version B, parameter by parameter.
    Diff {
        /// First version.
        a: String,
        /// Second version.
        b: String,
        /// At most this many robots listed.
        #[arg(long, default_value_t = 20)]
        limit: usize,
    },
    /// Write the calibration every robot had at a version, as CSV or JSON.
    Export {
        /// Version number or tag.
        version: String,
        /// File format.
        #[arg(long, value_enum, default_value = "csv")]
        format: Format,
        /// Output file (default: standard output).
        #[arg(long, short)]
        output: Option<PathBuf>,
    },
    /// Read a CSV or JSON calibration table into a new version (current for its robots).
    Import {
        /// The file (`.json` is JSON, anything else CSV unless --format says).
        file: PathBuf,
        /// File format.
        #[arg(long, value_enum)]
        format: Option<Format>,
        /// Tag of the new version.
        #[arg(long)]
        tag: Option<String>,
        /// Store it without making it current.
        #[arg(long)]
        no_current: bool,
    },
    /// A new version holding the layout's own calibration (nominal, or perturbed with a seed
    /// as `tessera layout --calibration-seed` does), current for every robot.
    ImportNominal {
        /// Perturb every robot's calibration with this seed (default spread).
        #[arg(long)]
        calibration_seed: Option<u64>,
        /// Tag of the new version.
        #[arg(long)]
        tag: Option<String>,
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
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Format {
    Csv,
    Json,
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
        DbCmd::Robots(cmd) => robots(&mut Store::open(&path)?, cmd),
        DbCmd::Calibration(cmd) => calibration(&mut Store::open(&path)?, cmd),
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
    }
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
        RobotsCmd::List { state } => {
            println!(
                "{:>6}  {:<14} {:<24} {:<22} {:>4}  reason",
                "robot", "address", "uid", "state", "cal"
            );
            for r in db
                .robots()?
                .iter()
                .filter(|r| state.is_none_or(|s| r.state == s))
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
            print_params(&c.calibration);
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

fn print_params(c: &Calibration) {
    for ((p, v), s) in PARAMS
        .iter()
        .zip(c.value.to_array())
        .zip(c.sigma.to_array())
    {
        let sigma = s.map_or("(not fitted)".into(), |s| format!("+/- {s:.6}"));
        println!("  {:<24} {v:>14.6} {sigma:<18} {}", p.name, p.unit);
    }
    if let Some(f) = c.fit {
        println!("  fit: {:.2} um RMS over {} points", f.rms_um, f.points);
    }
}

fn calibration(db: &mut Store, cmd: CalibrationCmd) -> Result<()> {
    match cmd {
        CalibrationCmd::List => {
            println!(
                "{:>5}  {:<24} {:<16} {:>7}  provenance",
                "ver", "created (UTC)", "tag", "robots"
            );
            for v in db.versions()? {
                println!(
                    "{:>5}  {:<24} {:<16} {:>7}  {}",
                    v.id.to_string(),
                    v.created.to_string(),
                    v.tag.as_deref().unwrap_or("-"),
                    v.robots,
                    v.provenance
                );
            }
        }
        CalibrationCmd::Show {
            version,
            robot,
            limit,
        } => {
            let v = db.resolve_version(&version)?;
            match robot {
                Some(r) => {
                    let i = robot_index(db, &r)?;
                    let c = db.calibrations_at(v)?.into_iter().find(|c| c.robot == i);
                    let Some(c) = c else {
                        bail!("robot {i} has no calibration at {v}");
                    };
                    println!("robot {i} at {v}: from {}", c.version);
                    print_params(&c.calibration);
                }
                None => show_version(db, v, limit)?,
            }
        }
        CalibrationCmd::Tag {
            version,
            tag,
            remove,
        } => {
            let v = db.resolve_version(&version)?;
            match (tag, remove) {
                (Some(t), false) => {
                    db.set_tag(v, Some(&t))?;
                    println!("{v} tagged `{t}`");
                }
                (None, true) => {
                    db.set_tag(v, None)?;
                    println!("{v}: tag removed");
                }
                _ => bail!("give a TAG or --remove"),
            }
        }
        CalibrationCmd::Diff { a, b, limit } => {
            let (a, b) = (db.resolve_version(&a)?, db.resolve_version(&b)?);
            print_diff(&db.diff_versions(a, b)?, limit);
        }
        CalibrationCmd::Export {
            version,
            format,
            output,
        } => {
            let v = db.resolve_version(&version)?;
            let n = with_output(output.as_deref(), |w| match format {
                Format::Csv => Ok(db.export_calibrations_csv(v, w)?),
                Format::Json => Ok(db.export_calibrations_json(v, w)?),
            })?;
            eprintln!("{n} robots of {v} exported");
        }
        CalibrationCmd::Import {
            file,
            format,
            tag,
            no_current,
        } => {
            import(db, &file, format, tag, !no_current)?;
        }
        CalibrationCmd::ImportNominal {
            calibration_seed,
            tag,
        } => {
            let (name, _) = db
                .layout_info()?
                .context("the database holds no focal plane")?;
            let layout = crate::layout::load(&name, calibration_seed)?;
            db.check_layout(&layout)?;
            let rows: Vec<(usize, Calibration)> = layout
                .robots
                .iter()
                .map(|r| (r.index, Calibration::nominal(&r.calibration)))
                .collect();
            let provenance = match calibration_seed {
                None => format!("nominal calibration of layout `{name}`"),
                Some(s) => {
                    format!("layout `{name}` calibration perturbed with seed {s} (default spread)")
                }
            };
            let v = new_version(db, provenance, tag, &rows, true)?;
            println!("{v}: {} robots from layout {name}, current", rows.len());
        }
    }
    Ok(())
}

fn import(
    db: &mut Store,
    file: &Path,
    format: Option<Format>,
    tag: Option<String>,
    current: bool,
) -> Result<()> {
    let name = file.display().to_string();
    let input = BufReader::new(File::open(file).with_context(|| format!("opening {name}"))?);
    let json = file
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("json"));
    let rows = match format.unwrap_or(if json { Format::Json } else { Format::Csv }) {
        Format::Csv => db.parse_calibrations_csv(&name, input)?,
        Format::Json => db.parse_calibrations_json(&name, input)?,
    };
    let v = new_version(db, format!("import {name}"), tag, &rows, current)?;
    println!(
        "{v}: {} robots imported from {name}{}",
        rows.len(),
        if current {
            ", current"
        } else {
            " (not current)"
        }
    );
    Ok(())
}

fn new_version(
    db: &mut Store,
    provenance: String,
    tag: Option<String>,
    rows: &[(usize, Calibration)],
    current: bool,
) -> Result<VersionId> {
    let v = NewVersion {
        created: Timestamp::now(),
        provenance,
        tag,
        note: String::new(),
    };
    Ok(db.add_calibration_version(&v, rows, current)?)
}

fn show_version(db: &Store, v: VersionId, limit: usize) -> Result<()> {
    let info = db
        .versions()?
        .into_iter()
        .find(|i| i.id == v)
        .context("version vanished")?;
    println!(
        "{v}{} created {}: {} ({} robots)",
        info.tag
            .as_ref()
            .map_or(String::new(), |t| format!(" `{t}`")),
        info.created,
        info.provenance,
        info.robots
    );
    let rows: Vec<StoredCalibration> = db.calibrations_in(v)?;
    let nominal: Vec<_> = db
        .robots()?
        .into_iter()
        .map(|r| r.nominal_centre_mm)
        .collect();
    println!(
        "{:>6} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>7} {:>7} {:>8}",
        "robot",
        "dx um",
        "dy um",
        "alpha mm",
        "beta mm",
        "a0 deg",
        "b0 deg",
        "a bl",
        "b bl",
        "fit um"
    );
    for s in rows.iter().take(limit) {
        let c = &s.calibration.value;
        let n = nominal
            .get(s.robot)
            .copied()
            .unwrap_or(tessera_geometry::Point2::ORIGIN);
        println!(
            "{:>6} {:>9.2} {:>9.2} {:>9.4} {:>9.4} {:>9.3} {:>9.3} {:>7.3} {:>7.3} {:>8}",
            s.robot,
            (c.centre_x_mm - n.x_mm) * 1e3,
            (c.centre_y_mm - n.y_mm) * 1e3,
            c.alpha_arm_mm,
            c.beta_arm_mm,
            c.alpha_zero_deg,
            c.beta_zero_deg,
            c.alpha_backlash_deg,
            c.beta_backlash_deg,
            s.calibration
                .fit
                .map_or("-".into(), |f| format!("{:.2}", f.rms_um))
        );
    }
    if rows.len() > limit {
        println!(
            "... {} more (--limit, or `tessera db calibration export {v}`)",
            rows.len() - limit
        );
    }
    Ok(())
}

fn print_diff(d: &VersionDiff, limit: usize) {
    println!(
        "{} -> {}: {} robots compared, {} changed; only at {}: {}, only at {}: {}",
        d.a,
        d.b,
        d.compared,
        d.robots.len(),
        d.a,
        d.only_in_a.len(),
        d.b,
        d.only_in_b.len()
    );
    println!(
        "{:<24} {:>8} {:>14} {:>14} {:>6}",
        "parameter", "changed", "rms delta", "max |delta|", "robot"
    );
    for s in d.summary.iter().filter(|s| s.changed > 0) {
        println!(
            "{:<24} {:>8} {:>14.6} {:>14.6} {:>6}",
            s.param,
            s.changed,
            s.rms_delta,
            s.max_abs_delta,
            s.max_robot.map_or("-".into(), |r| r.to_string())
        );
    }
    for r in d.robots.iter().take(limit) {
        println!("robot {} ({} -> {}):", r.robot, r.from.0, r.from.1);
        for c in &r.changes {
            let sig = c
                .significance
                .map_or(String::new(), |s| format!(", {s:.1} sigma"));
            println!(
                "  {:<24} {:.6} -> {:.6} ({:+.6}{sig})",
                c.param, c.before, c.after, c.delta
            );
        }
    }
    if d.robots.len() > limit {
        println!("... {} more robots (--limit)", d.robots.len() - limit);
    }
}

/// Runs `f` on the output file (created; an existing file is refused) or standard output.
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
            let out = f(&mut w)?;
            w.flush()
                .with_context(|| format!("writing {}", p.display()))?;
            Ok(out)
        }
        None => {
            let stdout = std::io::stdout();
            let mut w = stdout.lock();
            f(&mut w)
        }
    }
}
