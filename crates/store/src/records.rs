//! What the focal plane reported: reconfiguration records (per-iteration accuracy and time
//! split) and each node's firmware version.
//!
//! The record types mirror the host's own (its reconfiguration report, its identify replies)
//! field for field, in this crate's words, because the store does not depend on the host; the
//! host converts its reports into them.

use rusqlite::{OptionalExtension, params};
use serde::Serialize;
use tessera_protocol::{FirmwareVersion, Program};

use crate::error::{Result, StoreError};
use crate::open::Store;
use crate::types::Timestamp;

fn count(n: usize) -> i64 {
    i64::try_from(n).unwrap_or(i64::MAX)
}
/// Accuracy of one set of fibre errors (the host's `Accuracy`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct AccuracyStats {
    /// Robots counted.
    pub count: u32,
    /// RMS, um.
    pub rms_um: f64,
    /// 90th percentile, um.
    pub p90_um: f64,
    /// Largest, um.
    pub max_um: f64,
    /// Fraction within the tolerance.
    pub within: f64,
}

/// Time of one iteration (the host's `TimeSplit`), s.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct TimeSplit {
    /// Planning.
    pub planning_s: f64,
    /// Trajectory upload.
    pub upload_s: f64,
    /// Motion.
    pub motion_s: f64,
    /// FVC exposure and readout.
    pub fvc_s: f64,
    /// Measurement and corrections.
    pub processing_s: f64,
}

/// One iteration of a reconfiguration (the host's `IterationReport`, without residuals:
/// those go to the move history).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct IterationRecord {
    /// 0 = blind move.
    pub index: u32,
    /// Robots moved.
    pub moved: u32,
    /// Corrections held by the verifier.
    pub held: u32,
    /// Wrapping corrections.
    pub wraps: u32,
    /// Failures so far.
    pub failures: u32,
    /// Accuracy the loop believes.
    pub measured: AccuracyStats,
    /// True accuracy (simulations only).
    pub truth: Option<AccuracyStats>,
    /// Time split.
    pub time: TimeSplit,
}

/// A whole reconfiguration (the host's `ReconfigReport`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReconfigurationRecord {
    /// Start.
    pub started: Timestamp,
    /// Layout name.
    pub layout: String,
    /// Field name.
    pub field: String,
    /// Robots in the layout.
    pub robots: u32,
    /// Robots with a target.
    pub targeted: u32,
    /// Tolerance, um.
    pub tolerance_um: f64,
    /// Robots that dropped out.
    pub failures: u32,
    /// Preloaded blind plan and upload, s (planning, upload).
    pub preload_s: Option<(f64, f64)>,
    /// Iterations.
    pub iterations: Vec<IterationRecord>,
}

/// A node's firmware as it reported it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct NodeFirmware {
    /// Running program's version.
    #[serde(serialize_with = "ser_version")]
    pub firmware: FirmwareVersion,
    /// Its protocol version.
    pub protocol: u8,
    /// Application or bootloader.
    #[serde(serialize_with = "ser_program")]
    pub program: Program,
    /// Board/MCU hardware id, if read.
    pub hardware_id: Option<u16>,
    /// When.
    pub seen: Timestamp,
}

fn ser_version<S: serde::Serializer>(v: &FirmwareVersion, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(&v.to_string())
}

fn ser_program<S: serde::Serializer>(p: &Program, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(program_name(*p))
}

fn program_name(p: Program) -> &'static str {
    match p {
        Program::Application => "application",
        Program::Bootloader => "bootloader",
    }
}

impl Store {
    /// Records a reconfiguration and its iterations in one transaction; returns its id (to
    /// put in the [`MoveBatch::reconfiguration`] of its moves).
    pub fn record_reconfiguration(&mut self, rec: &ReconfigurationRecord) -> Result<i64> {
        let tx = self.write_tx()?;
        tx.execute(
            "INSERT INTO reconfigurations (started_ms, layout, field, robots, targeted, \
             tolerance_um, failures, preload_planning_s, preload_upload_s) \
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)",
            params![
                rec.started.0,
                rec.layout,
                rec.field,
                rec.robots,
                rec.targeted,
                rec.tolerance_um,
                rec.failures,
                rec.preload_s.map(|p| p.0),
                rec.preload_s.map(|p| p.1)
            ],
        )?;
        let id = tx.last_insert_rowid();
        {
            let mut ins = tx.prepare_cached(
                "INSERT INTO reconfiguration_iterations (reconfiguration, iteration, moved, held, \
                 wraps, failures, count, rms_um, p90_um, max_um, within, true_count, true_rms_um, \
                 true_p90_um, true_max_um, true_within, planning_s, upload_s, motion_s, fvc_s, \
                 processing_s) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, \
                 ?14, ?15, ?16, ?17, ?18, ?19, ?20, ?21)",
            )?;
            for it in &rec.iterations {
                let (m, t, tr) = (&it.measured, &it.time, it.truth.as_ref());
                ins.execute(params![
                    id,
                    it.index,
                    it.moved,
                    it.held,
                    it.wraps,
                    it.failures,
                    m.count,
                    m.rms_um,
                    m.p90_um,
                    m.max_um,
                    m.within,
                    tr.map(|a| a.count),
                    tr.map(|a| a.rms_um),
                    tr.map(|a| a.p90_um),
                    tr.map(|a| a.max_um),
                    tr.map(|a| a.within),
                    t.planning_s,
                    t.upload_s,
                    t.motion_s,
                    t.fvc_s,
                    t.processing_s
                ])?;
            }
        }
        tx.commit()?;
        Ok(id)
    }

    /// The stored reconfigurations, newest first, at most `limit`, with their iterations.
    pub fn reconfigurations(&self, limit: usize) -> Result<Vec<(i64, ReconfigurationRecord)>> {
        let mut stmt = self.conn.prepare_cached(
            "SELECT id, started_ms, layout, field, robots, targeted, tolerance_um, failures, \
             preload_planning_s, preload_upload_s FROM reconfigurations ORDER BY id DESC LIMIT ?1",
        )?;
        let heads: Vec<(i64, ReconfigurationRecord)> = stmt
            .query_map([count(limit)], |r| {
                let pp: Option<f64> = r.get(8)?;
                let pu: Option<f64> = r.get(9)?;
                Ok((
                    r.get(0)?,
                    ReconfigurationRecord {
                        started: Timestamp(r.get(1)?),
                        layout: r.get(2)?,
                        field: r.get(3)?,
                        robots: r.get(4)?,
                        targeted: r.get(5)?,
                        tolerance_um: r.get(6)?,
                        failures: r.get(7)?,
                        preload_s: pp.zip(pu),
                        iterations: Vec::new(),
                    },
                ))
            })?
            .collect::<rusqlite::Result<_>>()?;
        let mut its = self.conn.prepare_cached(
            "SELECT iteration, moved, held, wraps, failures, count, rms_um, p90_um, max_um, \
             within, true_count, true_rms_um, true_p90_um, true_max_um, true_within, planning_s, \
             upload_s, motion_s, fvc_s, processing_s FROM reconfiguration_iterations \
             WHERE reconfiguration = ?1 ORDER BY iteration",
        )?;
        let mut out = Vec::with_capacity(heads.len());
        for (id, mut rec) in heads {
            rec.iterations = its
                .query_map([id], |r| {
                    let truth = match r.get::<_, Option<u32>>(10)? {
                        Some(count) => Some(AccuracyStats {
                            count,
                            rms_um: r.get(11)?,
                            p90_um: r.get(12)?,
                            max_um: r.get(13)?,
                            within: r.get(14)?,
                        }),
                        None => None,
                    };
                    Ok(IterationRecord {
                        index: r.get(0)?,
                        moved: r.get(1)?,
                        held: r.get(2)?,
                        wraps: r.get(3)?,
                        failures: r.get(4)?,
                        measured: AccuracyStats {
                            count: r.get(5)?,
                            rms_um: r.get(6)?,
                            p90_um: r.get(7)?,
                            max_um: r.get(8)?,
                            within: r.get(9)?,
                        },
                        truth,
                        time: TimeSplit {
                            planning_s: r.get(15)?,
                            upload_s: r.get(16)?,
                            motion_s: r.get(17)?,
                            fvc_s: r.get(18)?,
                            processing_s: r.get(19)?,
                        },
                    })
                })?
                .collect::<rusqlite::Result<_>>()?;
            out.push((id, rec));
        }
        Ok(out)
    }

    /// Stores what nodes reported about their firmware (latest report per robot). One
    /// transaction.
    pub fn record_firmware(&mut self, reports: &[(usize, NodeFirmware)]) -> Result<()> {
        let tx = self.write_tx()?;
        {
            let mut up = tx.prepare_cached(
                "INSERT INTO node_firmware (robot, firmware, protocol, program, hardware_id, seen_ms) \
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6) ON CONFLICT (robot) DO UPDATE SET \
                 firmware = excluded.firmware, protocol = excluded.protocol, \
                 program = excluded.program, \
                 hardware_id = coalesce(excluded.hardware_id, hardware_id), \
                 seen_ms = excluded.seen_ms",
            )?;
            for (robot, f) in reports {
                up.execute(params![
                    count(*robot),
                    f.firmware.to_u32(),
                    f.protocol,
                    program_name(f.program),
                    f.hardware_id,
                    f.seen.0
                ])?;
            }
        }
        tx.commit()?;
        Ok(())
    }

    /// A robot's last firmware report.
    pub fn firmware(&self, robot: usize) -> Result<Option<NodeFirmware>> {
        let row = self
            .conn
            .query_row(
                "SELECT firmware, protocol, program, hardware_id, seen_ms FROM node_firmware \
                 WHERE robot = ?1",
                [count(robot)],
                |r| {
                    Ok((
                        r.get::<_, u32>(0)?,
                        r.get::<_, u8>(1)?,
                        r.get::<_, String>(2)?,
                        r.get::<_, Option<u16>>(3)?,
                        r.get::<_, i64>(4)?,
                    ))
                },
            )
            .optional()?;
        let Some((fw, protocol, program, hardware_id, seen)) = row else {
            return Ok(None);
        };
        let program = match program.as_str() {
            "application" => Program::Application,
            "bootloader" => Program::Bootloader,
            other => return Err(StoreError::invalid("program", format!("stored `{other}`"))),
        };
        Ok(Some(NodeFirmware {
            firmware: FirmwareVersion::from_u32(fw),
            protocol,
            program,
            hardware_id,
            seen: Timestamp(seen),
        }))
    }
}
