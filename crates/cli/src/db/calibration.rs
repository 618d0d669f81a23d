//! `tessera db calibration`: calibration versions (list, show, tag, diff, export, import).

use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Subcommand, ValueEnum};
use tessera_store::{
    Calibration, NewVersion, PARAMS, Store, StoredCalibration, Timestamp, VersionDiff, VersionId,
};

use super::{robot_index, with_output};

#[derive(Debug, Subcommand)]
pub(super) enum CalibrationCmd {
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

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(super) enum Format {
    Csv,
    Json,
}

pub(super) fn print_params(c: &Calibration) {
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

pub(super) fn run(db: &mut Store, cmd: CalibrationCmd) -> Result<()> {
    match cmd {
        CalibrationCmd::List => list(db)?,
        CalibrationCmd::Show {
            version,
            robot,
            limit,
        } => show(db, &version, robot.as_deref(), limit)?,
        CalibrationCmd::Tag {
            version,
            tag,
            remove,
        } => set_tag(db, &version, tag, remove)?,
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
        } => import_nominal(db, calibration_seed, tag)?,
    }
    Ok(())
}

fn list(db: &Store) -> Result<()> {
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
    Ok(())
}

fn show(db: &Store, version: &str, robot: Option<&str>, limit: usize) -> Result<()> {
    let v = db.resolve_version(version)?;
    match robot {
        Some(r) => {
            let i = robot_index(db, r)?;
            let c = db.calibrations_at(v)?.into_iter().find(|c| c.robot == i);
            let Some(c) = c else {
                bail!("robot {i} has no calibration at {v}");
            };
            println!("robot {i} at {v}: from {}", c.version);
            print_params(&c.calibration);
        }
        None => show_version(db, v, limit)?,
    }
    Ok(())
}

fn set_tag(db: &mut Store, version: &str, tag: Option<String>, remove: bool) -> Result<()> {
    let v = db.resolve_version(version)?;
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
    Ok(())
}

fn import_nominal(
    db: &mut Store,
    calibration_seed: Option<u64>,
    tag: Option<String>,
) -> Result<()> {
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
