//! Calibration versions: writing a new version, the current calibration of every robot, the
//! calibration in effect at an earlier version, a robot's calibration history.

use rusqlite::{OptionalExtension, Row, Transaction, params};
use serde::Serialize;
use tessera_geometry::Layout;

use crate::calibration::{Calibration, CalibrationParams, FitQuality, PARAM_COUNT, PARAMS};
use crate::error::{Result, StoreError};
use crate::open::Store;
use crate::types::{Timestamp, usize_at};

/// A calibration version's number (1, 2, ...; version 1 is the nominal one `init` writes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
pub struct VersionId(pub i64);

impl std::fmt::Display for VersionId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "v{}", self.0)
    }
}

/// What a new version says about itself.
#[derive(Debug, Clone, PartialEq)]
pub struct NewVersion {
    /// When it was made.
    pub created: Timestamp,
    /// Where it came from (`campaign`, `online refinement`, `import calib.csv`, ...).
    pub provenance: String,
    /// Optional unique name (`nominal`, `2026-05-campaign`).
    pub tag: Option<String>,
    /// Free text.
    pub note: String,
}

/// A stored version.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VersionInfo {
    /// Its number.
    pub id: VersionId,
    /// When it was made.
    pub created: Timestamp,
    /// Where it came from.
    pub provenance: String,
    /// Its tag.
    pub tag: Option<String>,
    /// Free text.
    pub note: String,
    /// Robots it holds a calibration for.
    pub robots: usize,
}

/// One robot's calibration in one version, as stored.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StoredCalibration {
    /// The robot.
    pub robot: usize,
    /// The version it belongs to.
    pub version: VersionId,
    /// UID of the unit measured (`None`: not known then).
    pub uid: Option<String>,
    /// When it was archived by a replacement (`None`: it belongs to the unit in place).
    pub archived: Option<Timestamp>,
    /// The calibration.
    pub calibration: Calibration,
}

/// SQL column list of the twelve values, their sigmas and the fit.
fn calib_columns(prefix: &str) -> String {
    let mut cols: Vec<String> = PARAMS
        .iter()
        .map(|p| format!("{prefix}{}", p.name))
        .collect();
    cols.extend(PARAMS.iter().map(|p| format!("{prefix}{}_sigma", p.name)));
    cols.push(format!("{prefix}fit_rms_um"));
    cols.push(format!("{prefix}fit_points"));
    cols.join(", ")
}

/// Reads a calibration from `row` starting at column `at` (the order of [`calib_columns`]).
fn calibration_from_row(row: &Row<'_>, at: usize) -> rusqlite::Result<Calibration> {
    let mut value = [0.0; PARAM_COUNT];
    let mut sigma = [None; PARAM_COUNT];
    for i in 0..PARAM_COUNT {
        value[i] = row.get(at + i)?;
        sigma[i] = row.get(at + PARAM_COUNT + i)?;
    }
    let rms: Option<f64> = row.get(at + 2 * PARAM_COUNT)?;
    let points: Option<u32> = row.get(at + 2 * PARAM_COUNT + 1)?;
    Ok(Calibration {
        value: CalibrationParams::from_array(value),
        sigma: CalibrationParams::from_array(sigma),
        fit: rms.map(|rms_um| FitQuality {
            rms_um,
            points: points.unwrap_or(0),
        }),
    })
}

const STORED_HEAD: &str = "c.robot, c.version, c.uid, c.archived_ms";

fn stored_from_row(row: &Row<'_>) -> rusqlite::Result<StoredCalibration> {
    Ok(StoredCalibration {
        robot: usize_at(row, 0)?,
        version: VersionId(row.get(1)?),
        uid: row.get(2)?,
        archived: row.get::<_, Option<i64>>(3)?.map(Timestamp),
        calibration: calibration_from_row(row, 4)?,
    })
}

/// A tag must not read as a version number (`3`, `v3`), which `resolve_version` tries first.
fn check_tag(t: &str) -> Result<()> {
    let looks_numeric = t.strip_prefix('v').unwrap_or(t).parse::<i64>().is_ok();
    if t.trim().is_empty() || t.trim() != t || looks_numeric {
        return Err(StoreError::invalid(
            "tag",
            format!("`{t}` cannot be told from a version number (or is blank); use a name"),
        ));
    }
    Ok(())
}

/// The UNIQUE constraint on `tag` as a typed error.
fn tag_conflict(e: rusqlite::Error, tag: Option<&str>) -> StoreError {
    match e.sqlite_error_code() {
        Some(rusqlite::ErrorCode::ConstraintViolation) => StoreError::invalid(
            "tag",
            format!("`{}` is already another version's tag", tag.unwrap_or("")),
        ),
        _ => e.into(),
    }
}

/// Writes a version and its rows inside `tx`; with `make_current`, each robot's current
/// pointer moves to its new row, and a row from a fit ([`Calibration::fit`] set) clears the
/// robot's campaign flag (a nominal or unfitted table does not: the robot is still unmeasured).
pub(crate) fn insert_version(
    tx: &Transaction<'_>,
    v: &NewVersion,
    rows: &[(usize, Calibration)],
    make_current: bool,
) -> Result<VersionId> {
    if let Some(t) = &v.tag {
        check_tag(t)?;
    }
    tx.execute(
        "INSERT INTO calibration_versions (created_ms, provenance, tag, note) VALUES (?1, ?2, ?3, ?4)",
        params![v.created.0, v.provenance, v.tag, v.note],
    )
    .map_err(|e| tag_conflict(e, v.tag.as_deref()))?;
    let version = tx.last_insert_rowid();
    let marks = vec!["?"; 2 * PARAM_COUNT + 2].join(", ");
    let mut ins = tx.prepare(&format!(
        "INSERT INTO calibrations (version, robot, uid, {}) \
         SELECT ?, id, uid, {marks} FROM robots WHERE id = ?",
        calib_columns("")
    ))?;
    let mut point = tx.prepare(
        "UPDATE robots SET current_calibration = ?2, \
         needs_campaign = CASE WHEN ?3 THEN 0 ELSE needs_campaign END WHERE id = ?1",
    )?;
    for (robot, cal) in rows {
        cal.validate().map_err(|e| {
            StoreError::invalid(format!("calibration of robot {robot}"), e.to_string())
        })?;
        let robot_id = i64::try_from(*robot).unwrap_or(i64::MAX);
        let mut args: Vec<rusqlite::types::Value> = vec![version.into()];
        args.extend(cal.value.to_array().map(rusqlite::types::Value::from));
        args.extend(
            cal.sigma
                .to_array()
                .map(|s| s.map_or(rusqlite::types::Value::Null, Into::into)),
        );
        args.push(
            cal.fit
                .map_or(rusqlite::types::Value::Null, |f| f.rms_um.into()),
        );
        args.push(
            cal.fit
                .map_or(rusqlite::types::Value::Null, |f| f.points.into()),
        );
        args.push(robot_id.into());
        let n = ins.execute(rusqlite::params_from_iter(args)).map_err(|e| {
            match e.sqlite_error_code() {
                Some(rusqlite::ErrorCode::ConstraintViolation) => StoreError::invalid(
                    "calibration rows",
                    format!("robot {robot} appears twice in one version"),
                ),
                _ => e.into(),
            }
        })?;
        if n == 0 {
            return Err(StoreError::UnknownRobot(robot.to_string()));
        }
        if make_current {
            point.execute(params![robot_id, tx.last_insert_rowid(), cal.fit.is_some()])?;
        }
    }
    Ok(VersionId(version))
}

impl Store {
    /// Writes a new calibration version holding `rows` (robot index, calibration), each
    /// validated; with `make_current` it becomes those robots' current calibration, and the
    /// campaign flag of each robot whose row comes from a fit clears. All or nothing, one
    /// transaction. This is what a calibration campaign, an online refinement and
    /// `tessera db calibration import` write.
    pub fn add_calibration_version(
        &mut self,
        version: &NewVersion,
        rows: &[(usize, Calibration)],
        make_current: bool,
    ) -> Result<VersionId> {
        let tx = self.write_tx()?;
        let id = insert_version(&tx, version, rows, make_current)?;
        tx.commit()?;
        Ok(id)
    }

    /// Gives version `v` the tag `tag` (`None`: removes its tag). A tag names one version;
    /// moving a tag that another version has is refused ([`StoreError::Invalid`]).
    pub fn set_tag(&mut self, v: VersionId, tag: Option<&str>) -> Result<()> {
        if let Some(t) = tag {
            check_tag(t)?;
        }
        let n = self
            .conn
            .execute(
                "UPDATE calibration_versions SET tag = ?2 WHERE id = ?1",
                params![v.0, tag],
            )
            .map_err(|e| tag_conflict(e, tag))?;
        if n == 0 {
            return Err(StoreError::UnknownVersion(v.to_string()));
        }
        Ok(())
    }

    /// Every version, oldest first.
    pub fn versions(&self) -> Result<Vec<VersionInfo>> {
        let mut stmt = self.conn.prepare_cached(
            "SELECT v.id, v.created_ms, v.provenance, v.tag, v.note, \
             (SELECT count(*) FROM calibrations c WHERE c.version = v.id) \
             FROM calibration_versions v ORDER BY v.id",
        )?;
        let rows = stmt
            .query_map([], |r| {
                Ok(VersionInfo {
                    id: VersionId(r.get(0)?),
                    created: Timestamp(r.get(1)?),
                    provenance: r.get(2)?,
                    tag: r.get(3)?,
                    note: r.get(4)?,
                    robots: usize_at(r, 5)?,
                })
            })?
            .collect::<rusqlite::Result<_>>()?;
        Ok(rows)
    }

    /// A version named by number (`3`, `v3`) or tag.
    pub fn resolve_version(&self, name: &str) -> Result<VersionId> {
        let t = name.trim();
        let number = t.strip_prefix('v').unwrap_or(t).parse::<i64>().ok();
        let found: Option<i64> = match number {
            Some(n) => self
                .conn
                .query_row(
                    "SELECT id FROM calibration_versions WHERE id = ?1",
                    [n],
                    |r| r.get(0),
                )
                .optional()?,
            None => self
                .conn
                .query_row(
                    "SELECT id FROM calibration_versions WHERE tag = ?1",
                    [t],
                    |r| r.get(0),
                )
                .optional()?,
        };
        found
            .map(VersionId)
            .ok_or_else(|| StoreError::UnknownVersion(name.to_string()))
    }

    /// The current calibration of every robot of `layout`, by robot index (`None`: the robot
    /// has none, e.g. after a replacement; use the layout's nominal one). Checks first that
    /// `layout` is the database's focal plane. This is what inverse kinematics and the
    /// planner take.
    pub fn current_calibrations(&self, layout: &Layout) -> Result<Vec<Option<Calibration>>> {
        self.check_layout(layout)?;
        let mut out = vec![None; layout.robots.len()];
        for s in self.query_stored(
            "JOIN robots r ON r.current_calibration = c.id ORDER BY c.robot",
            [],
        )? {
            if let Some(slot) = out.get_mut(s.robot) {
                *slot = Some(s.calibration);
            }
        }
        Ok(out)
    }

    /// Writes the current calibrations into `layout`'s robots (kinematics only; the drive
    /// parameters are in [`Store::current_calibrations`]); robots without one keep theirs.
    /// Returns how many robots took a stored calibration.
    pub fn apply_current_calibrations(&self, layout: &mut Layout) -> Result<usize> {
        let cals = self.current_calibrations(layout)?;
        let mut n = 0;
        for (r, c) in layout.robots.iter_mut().zip(cals) {
            if let Some(c) = c {
                r.calibration = c.geometry();
                n += 1;
            }
        }
        Ok(n)
    }

    /// The current calibration of one robot with its version.
    pub fn current_calibration(&self, robot: usize) -> Result<Option<StoredCalibration>> {
        let id = i64::try_from(robot).unwrap_or(i64::MAX);
        Ok(self
            .query_stored(
                "JOIN robots r ON r.current_calibration = c.id WHERE r.id = ?1",
                [id],
            )?
            .pop())
    }

    /// The rows of version `v` only.
    pub fn calibrations_in(&self, v: VersionId) -> Result<Vec<StoredCalibration>> {
        self.query_stored("WHERE c.version = ?1 ORDER BY c.robot", [v.0])
    }

    /// The calibration each robot had when version `v` was the newest: its newest row with
    /// version <= `v` (archived rows included: this is history). Robots with none are absent.
    pub fn calibrations_at(&self, v: VersionId) -> Result<Vec<StoredCalibration>> {
        self.query_stored(
            "WHERE c.version = (SELECT max(d.version) FROM calibrations d \
             WHERE d.robot = c.robot AND d.version <= ?1) ORDER BY c.robot",
            [v.0],
        )
    }

    /// Every calibration a robot has had, oldest first (archived ones included).
    pub fn calibration_history(&self, robot: usize) -> Result<Vec<StoredCalibration>> {
        let id = i64::try_from(robot).unwrap_or(i64::MAX);
        self.query_stored("WHERE c.robot = ?1 ORDER BY c.version", [id])
    }

    fn query_stored<P: rusqlite::Params>(
        &self,
        tail: &str,
        p: P,
    ) -> Result<Vec<StoredCalibration>> {
        let sql = format!(
            "SELECT {STORED_HEAD}, {} FROM calibrations c {tail}",
            calib_columns("c.")
        );
        let mut stmt = self.conn.prepare_cached(&sql)?;
        let rows = stmt
            .query_map(p, stored_from_row)?
            .collect::<rusqlite::Result<_>>()?;
        Ok(rows)
    }
}
