//! Calibration exchange files: CSV and JSON, written from and read into a calibration version.
//!
//! The CSV has one row per robot, like SDSS-V's `positionerTable` in `fps_calibrations`
//! (github.com/sdss/fps_calibrations, columns `positionerID, holeID, alphaArmLen, alphaOffset,
//! betaOffset, dx, dy`), so that teams can compare tables side by side. The columns, in order:
//!
//! | column | meaning | SDSS-V |
//! |---|---|---|
//! | `robot` | layout robot index (required on import) | `positionerID` |
//! | `address` | bus address `s0.m1.b2.p3`, empty for module-less layouts | `holeID` |
//! | `uid` | the measured unit's UID (24 hex digits), empty if unknown | `robotailID` |
//! | `dx_mm`, `dy_mm` | alpha-axis centre minus the layout's nominal centre | `dx`, `dy` |
//! | the twelve [`PARAMS`] | values (`alpha_arm_mm` is `alphaArmLen`, `alpha_zero_deg` is `alphaOffset`, `beta_zero_deg` is `betaOffset`) | |
//! | the twelve `*_sigma` | 1-sigma uncertainties, empty if not fitted | |
//! | `fit_rms_um`, `fit_points` | fit residual and points used, empty if not a fit | |
//!
//! On import `robot` and every value column are required, except that the centre may be given
//! as `dx_mm`/`dy_mm` instead of `centre_x_mm`/`centre_y_mm` (both: they must agree to 1 nm).
//! A non-empty `address` or `uid` must be the database's for that robot, so a table of
//! another focal plane, or a replaced unit's calibration, is refused. Unknown columns are refused (a misspelt `sigma` column
//! would otherwise be dropped silently). Nothing is written unless the whole file is good.

use std::collections::{HashMap, HashSet};
use std::io::{Read, Write};

use serde::{Deserialize, Serialize};

use crate::calibration::{Calibration, CalibrationParams, FitQuality, PARAM_COUNT, PARAMS};
use crate::error::{Result, StoreError};
use crate::open::Store;
use crate::robots::RobotRecord;
use crate::versions::VersionId;

/// `format` field of the JSON document.
pub const JSON_FORMAT: &str = "tessera-calibration";

/// Largest disagreement accepted between `centre_*` and nominal + `d*` on import, mm (1 nm:
/// far below any fit uncertainty, far above the rounding of a 17-digit decimal).
const CENTRE_AGREEMENT_MM: f64 = 1e-6;

/// The JSON exchange document of one calibration state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationDocument {
    /// Always [`JSON_FORMAT`].
    pub format: String,
    /// The database's layout name.
    pub layout: String,
    /// The version exported (the state in effect when it was the newest).
    pub version: i64,
    /// Its tag.
    pub tag: Option<String>,
    /// Its provenance.
    pub provenance: String,
    /// One entry per robot with a calibration.
    pub robots: Vec<RobotCalibrationEntry>,
}

/// One robot in the JSON document.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotCalibrationEntry {
    /// Layout robot index.
    pub robot: usize,
    /// Bus address, if any.
    #[serde(default)]
    pub address: Option<String>,
    /// UID, if known.
    #[serde(default)]
    pub uid: Option<String>,
    /// The calibration.
    pub calibration: Calibration,
}

fn header() -> Vec<String> {
    let mut h: Vec<String> = ["robot", "address", "uid", "dx_mm", "dy_mm"]
        .iter()
        .map(|s| (*s).to_string())
        .collect();
    h.extend(PARAMS.iter().map(|p| p.name.to_string()));
    h.extend(PARAMS.iter().map(|p| format!("{}_sigma", p.name)));
    h.push("fit_rms_um".into());
    h.push("fit_points".into());
    h
}

impl Store {
    /// Writes the calibration every robot had at version `v` as CSV (module docs for the
    /// columns). Returns the number of rows.
    pub fn export_calibrations_csv(&self, v: VersionId, out: impl Write) -> Result<usize> {
        let robots = self.robots()?;
        let cals = self.calibrations_at(v)?;
        let mut w = csv::Writer::from_writer(out);
        w.write_record(header())?;
        for s in &cals {
            let Some(r) = robots.get(s.robot) else {
                continue;
            };
            let c = &s.calibration;
            let mut row = vec![
                r.index.to_string(),
                r.node.map(|n| n.to_string()).unwrap_or_default(),
                s.uid.clone().unwrap_or_default(),
                num(c.value.centre_x_mm - r.nominal_centre_mm.x_mm),
                num(c.value.centre_y_mm - r.nominal_centre_mm.y_mm),
            ];
            row.extend(c.value.to_array().map(num));
            row.extend(c.sigma.to_array().map(|s| s.map(num).unwrap_or_default()));
            row.push(c.fit.map(|f| num(f.rms_um)).unwrap_or_default());
            row.push(c.fit.map(|f| f.points.to_string()).unwrap_or_default());
            w.write_record(&row)?;
        }
        w.flush().map_err(StoreError::Output)?;
        Ok(cals.len())
    }

    /// The calibration state at version `v` as a [`CalibrationDocument`].
    pub fn calibration_document(&self, v: VersionId) -> Result<CalibrationDocument> {
        let (layout, _) = self.layout_info()?.ok_or(StoreError::NotInitialised)?;
        let info = self
            .versions()?
            .into_iter()
            .find(|i| i.id == v)
            .ok_or_else(|| StoreError::UnknownVersion(v.to_string()))?;
        let robots = self.robots()?;
        let entries = self
            .calibrations_at(v)?
            .into_iter()
            .map(|s| {
                let r = robots.get(s.robot);
                RobotCalibrationEntry {
                    robot: s.robot,
                    address: r.and_then(|r| r.node).map(|n| n.to_string()),
                    uid: s.uid.clone(),
                    calibration: s.calibration,
                }
            })
            .collect();
        Ok(CalibrationDocument {
            format: JSON_FORMAT.into(),
            layout,
            version: v.0,
            tag: info.tag,
            provenance: info.provenance,
            robots: entries,
        })
    }

    /// Writes [`Store::calibration_document`] of version `v` as pretty-printed JSON.
    /// Returns the number of robots.
    pub fn export_calibrations_json(&self, v: VersionId, mut out: impl Write) -> Result<usize> {
        let doc = self.calibration_document(v)?;
        serde_json::to_writer_pretty(&mut out, &doc)?;
        out.write_all(b"\n").map_err(StoreError::Output)?;
        out.flush().map_err(StoreError::Output)?;
        Ok(doc.robots.len())
    }

    /// Reads a calibration CSV (module docs) and checks it against the database's robots;
    /// returns the rows to pass to [`Store::add_calibration_version`]. `source` names the
    /// input in errors.
    pub fn parse_calibrations_csv(
        &self,
        source: &str,
        input: impl Read,
    ) -> Result<Vec<(usize, Calibration)>> {
        let robots = self.robots()?;
        let bad = |location: String, detail: String| StoreError::Import {
            source_name: source.to_string(),
            location,
            detail,
        };
        let mut rd = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .from_reader(input);
        let head = rd
            .headers()
            .map_err(|e| bad("header".into(), e.to_string()))?
            .clone();
        let cols = Columns::new(&head).map_err(|d| bad("header".into(), d))?;
        let mut out = Vec::new();
        let mut seen = HashSet::new();
        for (i, rec) in rd.records().enumerate() {
            let line = format!("line {}", i + 2);
            let rec = rec.map_err(|e| bad(line.clone(), e.to_string()))?;
            let (robot, cal) = cols.row(&rec, &robots).map_err(|d| bad(line.clone(), d))?;
            if !seen.insert(robot) {
                return Err(bad(line, format!("robot {robot} appears twice")));
            }
            out.push((robot, cal));
        }
        if out.is_empty() {
            return Err(bad("body".into(), "no calibration rows".into()));
        }
        Ok(out)
    }

    /// Reads a [`CalibrationDocument`] and checks it against the database's robots.
    pub fn parse_calibrations_json(
        &self,
        source: &str,
        input: impl Read,
    ) -> Result<Vec<(usize, Calibration)>> {
        let bad = |location: String, detail: String| StoreError::Import {
            source_name: source.to_string(),
            location,
            detail,
        };
        let doc: CalibrationDocument = serde_json::from_reader(input)
            .map_err(|e| bad(format!("line {}", e.line()), e.to_string()))?;
        if doc.format != JSON_FORMAT {
            return Err(bad(
                "format".into(),
                format!("`{}` is not `{JSON_FORMAT}`", doc.format),
            ));
        }
        let (layout, _) = self.layout_info()?.ok_or(StoreError::NotInitialised)?;
        if doc.layout != layout {
            return Err(bad(
                "layout".into(),
                format!(
                    "the file is of layout `{}`, the database of `{layout}`",
                    doc.layout
                ),
            ));
        }
        let robots = self.robots()?;
        let mut seen = HashSet::new();
        let mut out = Vec::with_capacity(doc.robots.len());
        for (i, e) in doc.robots.into_iter().enumerate() {
            let at = format!("robots[{i}]");
            let r = robots
                .get(e.robot)
                .ok_or_else(|| bad(at.clone(), format!("no robot {} in the database", e.robot)))?;
            check_identity(r, e.address.as_deref(), e.uid.as_deref())
                .map_err(|d| bad(at.clone(), d))?;
            e.calibration
                .validate()
                .map_err(|err| bad(at.clone(), err.to_string()))?;
            if !seen.insert(e.robot) {
                return Err(bad(at, format!("robot {} appears twice", e.robot)));
            }
            out.push((e.robot, e.calibration));
        }
        if out.is_empty() {
            return Err(bad("robots".into(), "no calibration entries".into()));
        }
        Ok(out)
    }
}

/// Shortest decimal that reads back to the same `f64` (Rust's `Display`).
fn num(v: f64) -> String {
    format!("{v}")
}

/// A non-empty address or UID in a file must be the stored robot's.
fn check_identity(r: &RobotRecord, address: Option<&str>, uid: Option<&str>) -> Result<(), String> {
    if let Some(a) = address.filter(|a| !a.is_empty()) {
        let stored = r.node.map(|n| n.to_string()).unwrap_or_default();
        if a != stored {
            return Err(format!(
                "robot {} is at address `{stored}` in the database, the file says `{a}`",
                r.index
            ));
        }
    }
    if let Some(u) = uid.filter(|u| !u.is_empty()) {
        let given: crate::types::Uid = u.parse().map_err(|e: StoreError| e.to_string())?;
        if r.uid.is_some_and(|s| s != given) {
            return Err(format!(
                "robot {} has UID {} in the database, the file says {given}",
                r.index,
                r.uid.map(|s| s.to_string()).unwrap_or_default()
            ));
        }
    }
    Ok(())
}

/// Where each known column is in a CSV header.
struct Columns {
    at: HashMap<String, usize>,
}

impl Columns {
    fn new(head: &csv::StringRecord) -> Result<Self, String> {
        let known: HashSet<String> = header().into_iter().collect();
        let mut at = HashMap::new();
        for (i, h) in head.iter().enumerate() {
            if !known.contains(h) {
                return Err(format!(
                    "unknown column `{h}` (columns: {})",
                    header().join(", ")
                ));
            }
            if at.insert(h.to_string(), i).is_some() {
                return Err(format!("column `{h}` appears twice"));
            }
        }
        let has = |c: &str| at.contains_key(c);
        let mut missing: Vec<&str> = PARAMS
            .iter()
            .map(|p| p.name)
            .filter(|n| !has(n) && !n.starts_with("centre_"))
            .collect();
        if !has("robot") {
            missing.insert(0, "robot");
        }
        for (c, d) in [("centre_x_mm", "dx_mm"), ("centre_y_mm", "dy_mm")] {
            if !has(c) && !has(d) {
                missing.push(c);
            }
        }
        if !missing.is_empty() {
            return Err(format!("missing column(s) {}", missing.join(", ")));
        }
        Ok(Self { at })
    }

    fn cell<'r>(&self, rec: &'r csv::StringRecord, name: &str) -> Option<&'r str> {
        self.at
            .get(name)
            .and_then(|&i| rec.get(i))
            .filter(|s| !s.is_empty())
    }

    fn number(&self, rec: &csv::StringRecord, name: &str) -> Result<Option<f64>, String> {
        self.cell(rec, name)
            .map(|s| {
                s.parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| format!("{name} `{s}` is not a finite number"))
            })
            .transpose()
    }

    fn row(
        &self,
        rec: &csv::StringRecord,
        robots: &[RobotRecord],
    ) -> Result<(usize, Calibration), String> {
        let text = self.cell(rec, "robot").ok_or("robot is empty")?;
        let robot: usize = text
            .parse()
            .map_err(|_| format!("robot `{text}` is not an index"))?;
        let r = robots
            .get(robot)
            .ok_or_else(|| format!("no robot {robot} in the database"))?;
        check_identity(r, self.cell(rec, "address"), self.cell(rec, "uid"))?;
        let mut value = [0.0; PARAM_COUNT];
        let mut sigma = [None; PARAM_COUNT];
        for (k, p) in PARAMS.iter().enumerate() {
            sigma[k] = self.number(rec, &format!("{}_sigma", p.name))?;
            let v = self.number(rec, p.name)?;
            value[k] = match (k, v) {
                (0 | 1, v) => self.centre(rec, r, k, v)?,
                (_, Some(v)) => v,
                (_, None) => return Err(format!("{} is empty", p.name)),
            };
        }
        let fit = match (
            self.number(rec, "fit_rms_um")?,
            self.cell(rec, "fit_points"),
        ) {
            (Some(rms_um), points) => Some(FitQuality {
                rms_um,
                points: points
                    .map(|p| {
                        p.parse()
                            .map_err(|_| format!("fit_points `{p}` is not a count"))
                    })
                    .transpose()?
                    .unwrap_or(0),
            }),
            (None, Some(_)) => return Err("fit_points without fit_rms_um".into()),
            (None, None) => None,
        };
        let cal = Calibration {
            value: CalibrationParams::from_array(value),
            sigma: CalibrationParams::from_array(sigma),
            fit,
        };
        cal.validate().map_err(|e| e.to_string())?;
        Ok((robot, cal))
    }

    /// Centre coordinate `k` (0 = x, 1 = y) from `centre_*` or nominal + `d*`.
    fn centre(
        &self,
        rec: &csv::StringRecord,
        r: &RobotRecord,
        k: usize,
        absolute: Option<f64>,
    ) -> Result<f64, String> {
        let (dname, nominal) = if k == 0 {
            ("dx_mm", r.nominal_centre_mm.x_mm)
        } else {
            ("dy_mm", r.nominal_centre_mm.y_mm)
        };
        let from_delta = self.number(rec, dname)?.map(|d| nominal + d);
        match (absolute, from_delta) {
            (Some(a), Some(d)) if (a - d).abs() > CENTRE_AGREEMENT_MM => Err(format!(
                "{} {a} and nominal + {dname} {d} disagree",
                PARAMS[k].name
            )),
            (Some(a), _) => Ok(a),
            (None, Some(d)) => Ok(d),
            (None, None) => Err(format!("{} and {dname} are both empty", PARAMS[k].name)),
        }
    }
}
