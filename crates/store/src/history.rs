//! What the robots did: move history and health counters.
//!
//! The types are this crate's own, in plain geometry and protocol types, because the store
//! does not depend on the host: the host fills them from its reconfiguration loop and fleet
//! commands.

use std::io::Write;

use rusqlite::{OptionalExtension, params};
use serde::Serialize;
use tessera_geometry::{JointAngles, Point2};

use crate::error::{Result, StoreError};
use crate::open::Store;
use crate::types::{Timestamp, usize_at};

/// Header of [`Store::export_moves_csv`].
pub const MOVES_CSV_HEADER: [&str; 19] = [
    "batch",
    "at",
    "at_ms",
    "source",
    "field",
    "iteration",
    "robot",
    "target_x_mm",
    "target_y_mm",
    "alpha_deg",
    "beta_deg",
    "measured_x_mm",
    "measured_y_mm",
    "residual_x_um",
    "residual_y_um",
    "alpha_approach",
    "beta_approach",
    "alpha_compensation_deg",
    "beta_compensation_deg",
];

/// Stored approach: +1 positive, -1 negative.
fn approach_sql(p: Option<bool>) -> Option<i64> {
    p.map(|p| if p { 1 } else { -1 })
}

/// Who played a batch of moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum MoveSource {
    /// A closed-loop reconfiguration.
    Reconfiguration,
    /// A calibration campaign.
    Campaign,
    /// A manual move (fleet command).
    Manual,
}

impl MoveSource {
    /// Stored name.
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Reconfiguration => "reconfiguration",
            Self::Campaign => "campaign",
            Self::Manual => "manual",
        }
    }

    fn parse(s: &str) -> Result<Self> {
        match s {
            "reconfiguration" => Ok(Self::Reconfiguration),
            "campaign" => Ok(Self::Campaign),
            "manual" => Ok(Self::Manual),
            other => Err(StoreError::invalid(
                "move source",
                format!("stored `{other}`"),
            )),
        }
    }
}

/// A batch of moves played together (one sync start): one iteration of one field.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MoveBatch {
    /// When the moves started.
    pub at: Timestamp,
    /// Who played them.
    pub source: MoveSource,
    /// Field (or campaign step) name.
    pub field: String,
    /// 0 = blind move, then corrections (or the campaign's step number).
    pub iteration: u32,
    /// The reconfiguration it belongs to, if it was recorded first.
    pub reconfiguration: Option<i64>,
}

/// One robot's move.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MoveRecord {
    /// Robot index.
    pub robot: usize,
    /// Requested fibre target, mm.
    pub target_mm: Point2,
    /// Joint angles commanded.
    pub commanded: JointAngles,
    /// Fibre position the FVC measured (`None`: not seen).
    pub measured_mm: Option<Point2>,
    /// The loop's estimate of the fibre minus the target, um (`None`: no estimate).
    pub residual_um: Option<[f64; 2]>,
    /// Per axis (alpha, beta): whether its last motion before the image was positive
    /// (`None`: not known). A gear's play makes the two approaches of one pose land apart.
    pub approach_positive: [Option<bool>; 2],
    /// The backlash compensation the firmware applied, (alpha, beta), deg (`None`: not known).
    pub compensation_deg: Option<[f64; 2]>,
}

/// A stored move with its batch.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StoredMove {
    /// Batch id.
    pub batch: i64,
    /// When.
    pub at: Timestamp,
    /// Who played it.
    pub source: MoveSource,
    /// Field name.
    pub field: String,
    /// Iteration.
    pub iteration: u32,
    /// The move.
    pub record: MoveRecord,
}

/// Increments of a robot's health counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct HealthDelta {
    /// Moves played.
    pub moves: u32,
    /// Direction reversals (each crosses the gear's backlash).
    pub reversals: u32,
    /// Collisions detected by the firmware.
    pub collisions: u32,
    /// Commands not answered in time.
    pub timeouts: u32,
    /// Datums that found the hard stop.
    pub datum_ok: u32,
    /// Datums that failed.
    pub datum_failed: u32,
    /// Fault reports.
    pub faults: u32,
}

/// A robot's counters since `since`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Health {
    /// Counting started (first record, or the unit's replacement).
    pub since: Timestamp,
    /// Last increment.
    pub updated: Timestamp,
    /// The totals.
    pub totals: HealthTotals,
}

/// Counter totals (64-bit: a robot's lifetime of moves does not overflow).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct HealthTotals {
    /// Moves.
    pub moves: u64,
    /// Reversals.
    pub reversals: u64,
    /// Collisions.
    pub collisions: u64,
    /// Timeouts.
    pub timeouts: u64,
    /// Successful datums.
    pub datum_ok: u64,
    /// Failed datums.
    pub datum_failed: u64,
    /// Faults.
    pub faults: u64,
}

fn robot_id(r: usize) -> i64 {
    i64::try_from(r).unwrap_or(i64::MAX)
}

fn finite(what: &str, robot: usize, v: f64) -> Result<f64> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(StoreError::invalid(
            what,
            format!("robot {robot}: {v} is not finite"),
        ))
    }
}

impl Store {
    /// Appends one batch of moves (typically every robot of one iteration: 32,004 rows on
    /// WST) in one transaction; returns the batch id. Non-finite numbers are refused and
    /// nothing is written.
    pub fn append_moves(&mut self, batch: &MoveBatch, moves: &[MoveRecord]) -> Result<i64> {
        let tx = self.write_tx()?;
        tx.execute(
            "INSERT INTO move_batches (at_ms, source, field, iteration, reconfiguration) \
             VALUES (?1, ?2, ?3, ?4, ?5)",
            params![
                batch.at.0,
                batch.source.as_str(),
                batch.field,
                batch.iteration,
                batch.reconfiguration
            ],
        )?;
        let id = tx.last_insert_rowid();
        {
            let mut ins = tx.prepare_cached(
                "INSERT INTO moves (batch, robot, target_x_mm, target_y_mm, alpha_deg, beta_deg, \
                 measured_x_mm, measured_y_mm, residual_x_um, residual_y_um, alpha_approach, \
                 beta_approach, alpha_compensation_deg, beta_compensation_deg) \
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14)",
            )?;
            for m in moves {
                let r = m.robot;
                let opt = |what: &str, v: Option<f64>| v.map(|v| finite(what, r, v)).transpose();
                ins.execute(params![
                    id,
                    robot_id(r),
                    finite("target x", r, m.target_mm.x_mm)?,
                    finite("target y", r, m.target_mm.y_mm)?,
                    finite("alpha", r, m.commanded.alpha_deg)?,
                    finite("beta", r, m.commanded.beta_deg)?,
                    opt("measured x", m.measured_mm.map(|p| p.x_mm))?,
                    opt("measured y", m.measured_mm.map(|p| p.y_mm))?,
                    opt("residual x", m.residual_um.map(|d| d[0]))?,
                    opt("residual y", m.residual_um.map(|d| d[1]))?,
                    approach_sql(m.approach_positive[0]),
                    approach_sql(m.approach_positive[1]),
                    opt("compensation alpha", m.compensation_deg.map(|c| c[0]))?,
                    opt("compensation beta", m.compensation_deg.map(|c| c[1]))?,
                ])
                .map_err(|e| match e.sqlite_error_code() {
                    Some(rusqlite::ErrorCode::ConstraintViolation) => StoreError::invalid(
                        "move",
                        format!("robot {r}: unknown robot, or twice in one batch ({e})"),
                    ),
                    _ => e.into(),
                })?;
            }
        }
        tx.commit()?;
        Ok(id)
    }

    /// A robot's moves, newest first, at most `limit` (what an online refinement fits).
    pub fn moves_of(&self, robot: usize, limit: usize) -> Result<Vec<StoredMove>> {
        self.query_moves(
            "WHERE m.robot = ?1 ORDER BY m.batch DESC LIMIT ?2",
            params![robot_id(robot), robot_id(limit)],
        )
    }

    /// A robot's moves in batches stamped after `after`, newest first, at most `limit`: what
    /// a refit takes on top of the calibration version created at `after` (the moves before
    /// it are in that version already).
    pub fn moves_after(
        &self,
        robot: usize,
        after: Timestamp,
        limit: usize,
    ) -> Result<Vec<StoredMove>> {
        self.query_moves(
            "WHERE m.robot = ?1 AND b.at_ms > ?2 ORDER BY m.batch DESC LIMIT ?3",
            params![robot_id(robot), after.0, robot_id(limit)],
        )
    }

    /// Every move of one batch, by robot.
    pub fn batch_moves(&self, batch: i64) -> Result<Vec<StoredMove>> {
        self.query_moves("WHERE m.batch = ?1 ORDER BY m.robot", params![batch])
    }

    /// Number of stored moves.
    pub fn move_count(&self) -> Result<u64> {
        let n: i64 = self
            .conn
            .query_row("SELECT count(*) FROM moves", [], |r| r.get(0))?;
        Ok(u64::try_from(n).unwrap_or(0))
    }

    fn query_moves<P: rusqlite::Params>(&self, tail: &str, p: P) -> Result<Vec<StoredMove>> {
        let mut out = Vec::new();
        self.scan_moves(tail, p, |m| {
            out.push(m);
            Ok(())
        })?;
        Ok(out)
    }

    /// Calls `f` on each selected move in turn without holding them all in memory (a WST
    /// night is millions of rows).
    fn scan_moves<P: rusqlite::Params>(
        &self,
        tail: &str,
        p: P,
        mut f: impl FnMut(StoredMove) -> Result<()>,
    ) -> Result<()> {
        let sql = format!(
            "SELECT m.batch, b.at_ms, b.source, b.field, b.iteration, m.robot, m.target_x_mm, \
             m.target_y_mm, m.alpha_deg, m.beta_deg, m.measured_x_mm, m.measured_y_mm, \
             m.residual_x_um, m.residual_y_um, m.alpha_approach, m.beta_approach, \
             m.alpha_compensation_deg, m.beta_compensation_deg \
             FROM moves m JOIN move_batches b ON b.id = m.batch {tail}"
        );
        let mut stmt = self.conn.prepare_cached(&sql)?;
        let mut rows = stmt.query(p)?;
        while let Some(r) = rows.next()? {
            let pt = |a: Option<f64>, b: Option<f64>| a.zip(b);
            let source: String = r.get(2)?;
            f(StoredMove {
                batch: r.get(0)?,
                at: Timestamp(r.get(1)?),
                source: MoveSource::parse(&source)?,
                field: r.get(3)?,
                iteration: r.get(4)?,
                record: MoveRecord {
                    robot: usize_at(r, 5)?,
                    target_mm: Point2::new(r.get(6)?, r.get(7)?),
                    commanded: JointAngles::new(r.get(8)?, r.get(9)?),
                    measured_mm: pt(r.get(10)?, r.get(11)?).map(|(x, y)| Point2::new(x, y)),
                    residual_um: pt(r.get(12)?, r.get(13)?).map(|(x, y)| [x, y]),
                    approach_positive: [
                        r.get::<_, Option<i64>>(14)?.map(|d| d > 0),
                        r.get::<_, Option<i64>>(15)?.map(|d| d > 0),
                    ],
                    compensation_deg: pt(r.get(16)?, r.get(17)?).map(|(a, b)| [a, b]),
                },
            })?;
        }
        Ok(())
    }

    /// Writes the move history as CSV, oldest first, optionally of one robot and one field
    /// only; returns the number of rows. Columns: `batch, at, at_ms, source, field,
    /// iteration, robot, target_x_mm, target_y_mm, alpha_deg, beta_deg, measured_x_mm,
    /// measured_y_mm, residual_x_um, residual_y_um, alpha_approach, beta_approach,
    /// alpha_compensation_deg, beta_compensation_deg` (empty cell: not measured or not known;
    /// approach +1 positive, -1 negative).
    pub fn export_moves_csv(
        &self,
        robot: Option<usize>,
        field: Option<&str>,
        out: impl Write,
    ) -> Result<u64> {
        let mut w = csv::Writer::from_writer(out);
        w.write_record(MOVES_CSV_HEADER)?;
        let mut n = 0_u64;
        let opt = |v: Option<f64>| v.map(|v| v.to_string()).unwrap_or_default();
        self.scan_moves(
            "WHERE (?1 IS NULL OR m.robot = ?1) AND (?2 IS NULL OR b.field = ?2) \
             ORDER BY m.batch, m.robot",
            params![robot.map(robot_id), field],
            |m| {
                let r = &m.record;
                w.write_record([
                    m.batch.to_string(),
                    m.at.to_string(),
                    m.at.0.to_string(),
                    m.source.as_str().to_string(),
                    m.field,
                    m.iteration.to_string(),
                    r.robot.to_string(),
                    r.target_mm.x_mm.to_string(),
                    r.target_mm.y_mm.to_string(),
                    r.commanded.alpha_deg.to_string(),
                    r.commanded.beta_deg.to_string(),
                    opt(r.measured_mm.map(|p| p.x_mm)),
                    opt(r.measured_mm.map(|p| p.y_mm)),
                    opt(r.residual_um.map(|d| d[0])),
                    opt(r.residual_um.map(|d| d[1])),
                    approach_sql(r.approach_positive[0])
                        .map_or_else(String::new, |d| d.to_string()),
                    approach_sql(r.approach_positive[1])
                        .map_or_else(String::new, |d| d.to_string()),
                    opt(r.compensation_deg.map(|c| c[0])),
                    opt(r.compensation_deg.map(|c| c[1])),
                ])?;
                n += 1;
                Ok(())
            },
        )?;
        w.flush().map_err(StoreError::Output)?;
        Ok(n)
    }

    /// Adds `deltas` to the robots' health counters (creating them at `at`). One
    /// transaction: a fleet command's counts are stored whole or not at all.
    pub fn add_health(&mut self, at: Timestamp, deltas: &[(usize, HealthDelta)]) -> Result<()> {
        let tx = self.write_tx()?;
        {
            let mut up = tx.prepare_cached(
                "INSERT INTO health (robot, since_ms, updated_ms, moves, reversals, collisions, \
                 timeouts, datum_ok, datum_failed, faults) \
                 VALUES (?1, ?2, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9) \
                 ON CONFLICT (robot) DO UPDATE SET updated_ms = excluded.updated_ms, \
                 moves = moves + excluded.moves, reversals = reversals + excluded.reversals, \
                 collisions = collisions + excluded.collisions, \
                 timeouts = timeouts + excluded.timeouts, datum_ok = datum_ok + excluded.datum_ok, \
                 datum_failed = datum_failed + excluded.datum_failed, \
                 faults = faults + excluded.faults",
            )?;
            for (robot, d) in deltas {
                up.execute(params![
                    robot_id(*robot),
                    at.0,
                    d.moves,
                    d.reversals,
                    d.collisions,
                    d.timeouts,
                    d.datum_ok,
                    d.datum_failed,
                    d.faults
                ])?;
            }
        }
        tx.commit()?;
        Ok(())
    }

    /// A robot's health counters (`None`: nothing counted yet).
    pub fn health(&self, robot: usize) -> Result<Option<Health>> {
        let h = self
            .conn
            .query_row(
                "SELECT since_ms, updated_ms, moves, reversals, collisions, timeouts, datum_ok, \
                 datum_failed, faults FROM health WHERE robot = ?1",
                [robot_id(robot)],
                |r| {
                    let n = |i: usize| -> rusqlite::Result<u64> {
                        Ok(u64::try_from(r.get::<_, i64>(i)?).unwrap_or(0))
                    };
                    Ok(Health {
                        since: Timestamp(r.get(0)?),
                        updated: Timestamp(r.get(1)?),
                        totals: HealthTotals {
                            moves: n(2)?,
                            reversals: n(3)?,
                            collisions: n(4)?,
                            timeouts: n(5)?,
                            datum_ok: n(6)?,
                            datum_failed: n(7)?,
                            faults: n(8)?,
                        },
                    })
                },
            )
            .optional()?;
        Ok(h)
    }
}
