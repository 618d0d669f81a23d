//! Robots: the focal plane's positioners, their UIDs, states and replacements.

use rusqlite::{OptionalExtension, Row, params};
use serde::Serialize;
use tessera_geometry::{LatticeSite, Layout, NodeAddress, Point2};

use crate::calibration::Calibration;
use crate::error::{Result, StoreError};
use crate::open::Store;
use crate::types::{RobotKey, RobotState, Timestamp, Uid, usize_at};
use crate::versions::{NewVersion, VersionId};

/// One robot as stored.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RobotRecord {
    /// The layout's robot index (the id every crate uses).
    pub index: usize,
    /// Bus address (`None` for module-less layouts).
    pub node: Option<NodeAddress>,
    /// Lattice site.
    pub site: LatticeSite,
    /// The layout's nominal alpha-axis centre, mm (CSV `dx`/`dy` are relative to it).
    pub nominal_centre_mm: Point2,
    /// MCU UID, once discovery has seen it.
    pub uid: Option<Uid>,
    /// Operational state.
    pub state: RobotState,
    /// Why it is in that state.
    pub state_reason: String,
    /// Since when.
    pub state_since: Timestamp,
    /// Version of its current calibration (`None`: none, e.g. after a replacement).
    pub current_version: Option<VersionId>,
    /// A calibration campaign is due (replaced, or never calibrated on the sky).
    pub needs_campaign: bool,
}

/// One state change.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StateChange {
    /// When.
    pub at: Timestamp,
    /// The new state.
    pub state: RobotState,
    /// Why.
    pub reason: String,
}

/// What [`Store::record_discovery`] found.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DiscoveryOutcome {
    /// Robots whose UID was unknown and is now stored.
    pub learned: Vec<usize>,
    /// Robots whose stored UID was seen again.
    pub confirmed: usize,
    /// `(robot, stored, seen)`: a different unit answers at the address. Nothing is written
    /// for it: an operator confirms a replacement with [`Store::replace_robot`].
    pub conflicts: Vec<(usize, Uid, Uid)>,
}

/// What [`Store::replace_robot`] did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Replacement {
    /// The robot.
    pub robot: usize,
    /// The unit taken out (`None` if its UID was never seen).
    pub old_uid: Option<Uid>,
    /// The unit put in.
    pub new_uid: Uid,
    /// Calibrations archived (the old unit's).
    pub archived_calibrations: usize,
    /// The old unit's health counters were moved to the archive.
    pub archived_health: bool,
}

pub(crate) const ROBOT_COLUMNS: &str = "r.id, r.segment, r.module_in_segment, r.board, \
     r.positioner, r.site_q, r.site_r, r.nominal_x_mm, r.nominal_y_mm, r.uid, r.state, \
     r.state_reason, r.state_since_ms, c.version, r.needs_campaign";

pub(crate) const ROBOT_FROM: &str =
    "FROM robots r LEFT JOIN calibrations c ON c.id = r.current_calibration";

pub(crate) fn robot_from_row(row: &Row<'_>) -> rusqlite::Result<RobotRecord> {
    let segment: Option<u16> = row.get(1)?;
    let node = match segment {
        Some(segment) => Some(NodeAddress {
            segment,
            module_in_segment: row.get(2)?,
            board: row.get(3)?,
            positioner: row.get(4)?,
        }),
        None => None,
    };
    let uid: Option<String> = row.get(9)?;
    let state: String = row.get(10)?;
    let bad = |i: usize, what: String| {
        rusqlite::Error::FromSqlConversionFailure(
            i,
            rusqlite::types::Type::Text,
            Box::new(StoreError::invalid("stored value", what)),
        )
    };
    Ok(RobotRecord {
        index: usize_at(row, 0)?,
        node,
        site: LatticeSite {
            q: row.get(5)?,
            r: row.get(6)?,
        },
        nominal_centre_mm: Point2::new(row.get(7)?, row.get(8)?),
        uid: match uid {
            Some(u) => Some(u.parse().map_err(|_| bad(9, format!("UID `{u}`")))?),
            None => None,
        },
        state: state
            .parse()
            .map_err(|_| bad(10, format!("state `{state}`")))?,
        state_reason: row.get(11)?,
        state_since: Timestamp(row.get(12)?),
        current_version: row.get::<_, Option<i64>>(13)?.map(VersionId),
        needs_campaign: row.get(14)?,
    })
}

fn idx(i: usize) -> i64 {
    // Robot counts are bounded by the layout (at most 10^7, geometry's limit).
    i64::try_from(i).unwrap_or(i64::MAX)
}

impl Store {
    /// The stored layout name and robot count (`None`: not initialised).
    pub fn layout_info(&self) -> Result<Option<(String, usize)>> {
        let name: Option<String> = self
            .conn
            .query_row("SELECT value FROM meta WHERE key = 'layout'", [], |r| {
                r.get(0)
            })
            .optional()?;
        let Some(name) = name else {
            return Ok(None);
        };
        let n: usize = self
            .conn
            .query_row("SELECT count(*) FROM robots", [], |r| usize_at(r, 0))?;
        Ok(Some((name, n)))
    }

    /// Fills an empty database with the robots of `layout` (UIDs unknown until discovery,
    /// every robot enabled) and a first calibration version, tagged `nominal`, holding the
    /// layout's calibrations, current for every robot. One transaction.
    pub fn init_layout(&mut self, layout: &Layout, at: Timestamp) -> Result<VersionId> {
        // Checked inside the write transaction: two processes initialising at once cannot
        // both pass.
        let tx = self.write_tx()?;
        let existing: Option<String> = tx
            .query_row("SELECT value FROM meta WHERE key = 'layout'", [], |r| {
                r.get(0)
            })
            .optional()?;
        if let Some(layout) = existing {
            let robots = tx.query_row("SELECT count(*) FROM robots", [], |r| usize_at(r, 0))?;
            return Err(StoreError::AlreadyInitialised { layout, robots });
        }
        tx.execute(
            "INSERT INTO meta (key, value) VALUES ('layout', ?1)",
            [&layout.name],
        )?;
        {
            let mut ins = tx.prepare(
                "INSERT INTO robots (id, segment, module_in_segment, board, positioner, site_q, \
                 site_r, nominal_x_mm, nominal_y_mm, state_since_ms) \
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)",
            )?;
            let mut change = tx.prepare(
                "INSERT INTO state_changes (robot, at_ms, state, reason) \
                 VALUES (?1, ?2, 'enabled', 'database created')",
            )?;
            for r in &layout.robots {
                let n = r.node;
                let c = r.calibration.centre_mm;
                ins.execute(params![
                    idx(r.index),
                    n.map(|n| n.segment),
                    n.map(|n| n.module_in_segment),
                    n.map(|n| n.board),
                    n.map(|n| n.positioner),
                    r.site.q,
                    r.site.r,
                    c.x_mm,
                    c.y_mm,
                    at.0
                ])?;
                change.execute(params![idx(r.index), at.0])?;
            }
        }
        let rows: Vec<(usize, Calibration)> = layout
            .robots
            .iter()
            .map(|r| (r.index, Calibration::nominal(&r.calibration)))
            .collect();
        let v = NewVersion {
            created: at,
            provenance: format!("nominal calibration of layout `{}`", layout.name),
            tag: Some("nominal".into()),
            note: String::new(),
        };
        let version = crate::versions::insert_version(&tx, &v, &rows, true)?;
        // A nominal calibration is not a campaign: every robot still needs one.
        tx.execute("UPDATE robots SET needs_campaign = 1", [])?;
        tx.commit()?;
        Ok(version)
    }

    /// Checks that `layout` is the database's focal plane: same name, same robots at the
    /// same bus addresses and lattice sites.
    pub fn check_layout(&self, layout: &Layout) -> Result<()> {
        let Some((name, n)) = self.layout_info()? else {
            return Err(StoreError::NotInitialised);
        };
        if name != layout.name || n != layout.robots.len() {
            return Err(StoreError::LayoutMismatch(format!(
                "the database holds `{name}` ({n} robots), the layout is `{}` ({} robots)",
                layout.name,
                layout.robots.len()
            )));
        }
        for (r, rec) in layout.robots.iter().zip(self.robots()?) {
            if r.index != rec.index || r.node != rec.node || r.site != rec.site {
                return Err(StoreError::LayoutMismatch(format!(
                    "robot {} is at {:?} site ({}, {}) in the layout but {:?} site ({}, {}) in the database",
                    r.index, r.node, r.site.q, r.site.r, rec.node, rec.site.q, rec.site.r
                )));
            }
        }
        Ok(())
    }

    /// Every robot, by index.
    pub fn robots(&self) -> Result<Vec<RobotRecord>> {
        let mut stmt = self.conn.prepare_cached(&format!(
            "SELECT {ROBOT_COLUMNS} {ROBOT_FROM} ORDER BY r.id"
        ))?;
        let rows = stmt
            .query_map([], robot_from_row)?
            .collect::<rusqlite::Result<_>>()?;
        Ok(rows)
    }

    /// The robot a user named.
    pub fn robot(&self, key: RobotKey) -> Result<RobotRecord> {
        use rusqlite::types::Value;
        let (cond, args): (&str, Vec<Value>) = match key {
            RobotKey::Index(i) => ("r.id = ?1", vec![idx(i).into()]),
            RobotKey::Uid(u) => ("r.uid = ?1", vec![u.to_string().into()]),
            RobotKey::Address(a) => (
                "r.segment = ?1 AND r.module_in_segment = ?2 AND r.board = ?3 AND r.positioner = ?4",
                vec![
                    i64::from(a.segment).into(),
                    i64::from(a.module_in_segment).into(),
                    i64::from(a.board).into(),
                    i64::from(a.positioner).into(),
                ],
            ),
        };
        self.conn
            .query_row(
                &format!("SELECT {ROBOT_COLUMNS} {ROBOT_FROM} WHERE {cond}"),
                rusqlite::params_from_iter(args),
                robot_from_row,
            )
            .optional()?
            .ok_or_else(|| StoreError::UnknownRobot(key.to_string()))
    }

    /// Sets a robot's state with the reason, and logs the change. One transaction.
    pub fn set_state(
        &mut self,
        robot: usize,
        state: RobotState,
        reason: &str,
        at: Timestamp,
    ) -> Result<()> {
        let tx = self.write_tx()?;
        let n = tx.execute(
            "UPDATE robots SET state = ?2, state_reason = ?3, state_since_ms = ?4 WHERE id = ?1",
            params![idx(robot), state.as_str(), reason, at.0],
        )?;
        if n == 0 {
            return Err(StoreError::UnknownRobot(robot.to_string()));
        }
        tx.execute(
            "INSERT INTO state_changes (robot, at_ms, state, reason) VALUES (?1, ?2, ?3, ?4)",
            params![idx(robot), at.0, state.as_str(), reason],
        )?;
        tx.commit()?;
        Ok(())
    }

    /// The robot's state changes, newest first, at most `limit`.
    pub fn state_history(&self, robot: usize, limit: usize) -> Result<Vec<StateChange>> {
        let mut stmt = self.conn.prepare_cached(
            "SELECT at_ms, state, reason FROM state_changes WHERE robot = ?1 \
             ORDER BY id DESC LIMIT ?2",
        )?;
        let rows = stmt.query_map(params![idx(robot), idx(limit)], |r| {
            Ok((r.get::<_, i64>(0)?, r.get::<_, String>(1)?, r.get(2)?))
        })?;
        rows.map(|row| {
            let (at, state, reason) = row?;
            Ok(StateChange {
                at: Timestamp(at),
                state: state.parse()?,
                reason,
            })
        })
        .collect()
    }

    /// Stores the UIDs that discovery found at robots' addresses: unknown ones are learned,
    /// known ones confirmed, a different UID at an address is reported, not written. One
    /// transaction.
    pub fn record_discovery(&mut self, seen: &[(usize, Uid)]) -> Result<DiscoveryOutcome> {
        let tx = self.write_tx()?;
        let mut out = DiscoveryOutcome::default();
        {
            let mut get = tx.prepare("SELECT uid FROM robots WHERE id = ?1")?;
            let mut owner = tx.prepare("SELECT id FROM robots WHERE uid = ?1")?;
            let mut set = tx.prepare("UPDATE robots SET uid = ?2 WHERE id = ?1")?;
            for &(robot, uid) in seen {
                let stored: Option<String> = get
                    .query_row([idx(robot)], |r| r.get(0))
                    .optional()?
                    .ok_or_else(|| StoreError::UnknownRobot(robot.to_string()))?;
                let text = uid.to_string();
                match stored {
                    Some(s) if s == text => out.confirmed += 1,
                    Some(s) => out.conflicts.push((robot, s.parse()?, uid)),
                    None => {
                        let other: Option<usize> =
                            owner.query_row([&text], |r| usize_at(r, 0)).optional()?;
                        if let Some(o) = other {
                            return Err(StoreError::UidInUse {
                                uid: text,
                                robot: o,
                            });
                        }
                        set.execute(params![idx(robot), text])?;
                        out.learned.push(robot);
                    }
                }
            }
        }
        tx.commit()?;
        Ok(out)
    }

    /// Records that a new unit `new_uid` now sits at `robot`'s address: the old unit's
    /// calibrations are archived (kept, marked with the time), its health counters move to
    /// the archive, the robot has no current calibration (the host falls back to nominal)
    /// and needs a campaign. One transaction.
    pub fn replace_robot(
        &mut self,
        robot: usize,
        new_uid: Uid,
        reason: &str,
        at: Timestamp,
    ) -> Result<Replacement> {
        let tx = self.write_tx()?;
        let (old, current): (Option<String>, Option<i64>) = tx
            .query_row(
                "SELECT uid, current_calibration FROM robots WHERE id = ?1",
                [idx(robot)],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .optional()?
            .ok_or_else(|| StoreError::UnknownRobot(robot.to_string()))?;
        let text = new_uid.to_string();
        if old.as_deref() == Some(text.as_str()) {
            return Err(StoreError::invalid(
                "replacement",
                format!("robot {robot} already has UID {text}"),
            ));
        }
        let other: Option<usize> = tx
            .query_row("SELECT id FROM robots WHERE uid = ?1", [&text], |r| {
                usize_at(r, 0)
            })
            .optional()?;
        if let Some(o) = other {
            return Err(StoreError::UidInUse {
                uid: text,
                robot: o,
            });
        }
        tx.execute(
            "INSERT INTO replacements (robot, at_ms, old_uid, new_uid, reason, archived_calibration) \
             VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
            params![idx(robot), at.0, old, text, reason, current],
        )?;
        let rep = tx.last_insert_rowid();
        let archived = tx.execute(
            "UPDATE calibrations SET archived_ms = ?2 WHERE robot = ?1 AND archived_ms IS NULL",
            params![idx(robot), at.0],
        )?;
        let health = tx.execute(
            "INSERT INTO health_archive SELECT ?2, robot, since_ms, updated_ms, moves, reversals, \
             collisions, timeouts, datum_ok, datum_failed, faults FROM health WHERE robot = ?1",
            params![idx(robot), rep],
        )?;
        tx.execute("DELETE FROM health WHERE robot = ?1", [idx(robot)])?;
        tx.execute(
            "UPDATE robots SET uid = ?2, current_calibration = NULL, needs_campaign = 1 WHERE id = ?1",
            params![idx(robot), text],
        )?;
        tx.execute(
            "INSERT INTO state_changes (robot, at_ms, state, reason) \
             SELECT id, ?2, state, ?3 FROM robots WHERE id = ?1",
            params![
                idx(robot),
                at.0,
                format!("unit replaced by {text}: {reason}")
            ],
        )?;
        tx.commit()?;
        Ok(Replacement {
            robot,
            old_uid: old.map(|s| s.parse()).transpose()?,
            new_uid,
            archived_calibrations: archived,
            archived_health: health > 0,
        })
    }

    /// Flags robots as needing a calibration campaign, with the reason logged in each one's
    /// state history (state unchanged): what a campaign does for robots whose fit failed,
    /// so that they keep their previous calibration but are not silently taken as
    /// calibrated. One transaction; an unknown robot fails it whole.
    pub fn flag_for_campaign(
        &mut self,
        robots: &[usize],
        reason: &str,
        at: Timestamp,
    ) -> Result<()> {
        let tx = self.write_tx()?;
        {
            let mut flag = tx.prepare("UPDATE robots SET needs_campaign = 1 WHERE id = ?1")?;
            let mut log = tx.prepare(
                "INSERT INTO state_changes (robot, at_ms, state, reason) \
                 SELECT id, ?2, state, ?3 FROM robots WHERE id = ?1",
            )?;
            let why = format!("campaign due: {reason}");
            for &r in robots {
                if flag.execute([idx(r)])? == 0 {
                    return Err(StoreError::UnknownRobot(r.to_string()));
                }
                log.execute(params![idx(r), at.0, why])?;
            }
        }
        tx.commit()?;
        Ok(())
    }

    /// Robots that need a calibration campaign, by index.
    pub fn robots_needing_campaign(&self) -> Result<Vec<usize>> {
        let mut stmt = self
            .conn
            .prepare_cached("SELECT id FROM robots WHERE needs_campaign = 1 ORDER BY id")?;
        let rows = stmt
            .query_map([], |r| usize_at(r, 0))?
            .collect::<rusqlite::Result<_>>()?;
        Ok(rows)
    }
}
