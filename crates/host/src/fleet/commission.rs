//! Commissioning a focal plane after power-up: backlash compensation, then a datum of every
//! robot in an order that keeps the arms clear of each other.
//!
//! # Why the datum is sequenced
//!
//! A datum drives an axis toward its hard stop at -360 deg (paper, "Datum"). The beta stop
//! is the *extended* pose (beta 0), so a beta datum unfolds the arm to the full 3.6 mm patrol
//! radius, while neighbours sit 6.2 mm apart: two arms extended toward each other touch
//! (4.2 mm capsule reach each). Datuming every axis at once from random alphas therefore
//! collides (the twin showed it: a beta sweep blocked by a neighbour takes the contact's pole
//! slips for its stop and datums tens of degrees off). The sequence here is:
//!
//! 1. robots whose beta is known and unfolded are folded by a planned (collision-checked)
//!    move; robots that know nothing are taken as folded (as delivered and as parked);
//! 2. alpha datum of every robot: a folded beta arm stays within 2.4 mm of its centre, so
//!    alpha sweeps cannot touch;
//! 3. every alpha now stands at the datum back-off (1 deg): all alpha arms point the same
//!    focal-plane direction (to within the 0.5 deg zero spread), so the elbows form a
//!    translated copy of the lattice, 6.2 mm apart, and each beta arm stays within 2.4 mm of
//!    its elbow: **no two beta arms can touch whatever their beta angles**;
//! 4. beta datum of every robot whose neighbours all have their alpha datum (a neighbour with
//!    an unknown alpha could point its folded arm at an extended one): those are held and
//!    named.
//!
//! Backlash compensation (`ConfigKey::Backlash`) is written first, because the firmware's
//! datum takes the axis as moving negative and uses it to place alpha_hs0 (firmware
//! `AxisState::finish_datum`); without it every move falls one backlash short (the twin's
//! 1 deg gear play is 63 um at the fibre).

use std::collections::BTreeMap;
use std::time::Duration;

use tessera_geometry::JointAngles;
use tessera_planner::{PlanRequest, PlannerConfig, RobotStatus, WireGrid, plan};
use tessera_protocol::{Axes, AxisSel, ConfigKey, JointAngle, Status};

use super::{FocalPlane, PerRobot};
use crate::engine::CommandError;

/// A beta arm at or above this joint angle counts as folded, deg (folded within 2.4 mm of the
/// centre at 170 deg, the twin's delivery pose).
pub const FOLDED_BETA_DEG: f64 = 150.0;

/// What to do at commissioning.
#[derive(Debug, Clone, PartialEq)]
pub struct CommissionConfig {
    /// Backlash compensation per axis (alpha, beta), deg; `None` leaves the firmware's value.
    /// On the twin this is the gear's play (the instrument would take it from the gear's
    /// specification or measure it once per robot type).
    pub backlash_deg: Option<[f64; 2]>,
    /// Longest wait for each datum phase (virtual or bus time). The firmware sweeps at
    /// 30 deg/s, so a full 370 deg alpha sweep takes ~12.5 s.
    pub datum_wait: Duration,
    /// Planner settings of the fold move (step 1).
    pub planner: PlannerConfig,
}

impl Default for CommissionConfig {
    fn default() -> Self {
        Self {
            backlash_deg: None,
            datum_wait: Duration::from_secs(30),
            planner: PlannerConfig::default(),
        }
    }
}

/// Outcome of commissioning, per robot: the first thing that failed, if anything did.
#[derive(Debug, Default)]
pub struct CommissionReport {
    /// Per robot: `Ok` when both axes have their datum, else the failure (stage and reason).
    pub robots: BTreeMap<usize, Result<(), (String, String)>>,
    /// Robots folded by a planned move before the datum.
    pub folded: usize,
    /// Bus clock at the end, s.
    pub end_s: f64,
}

impl CommissionReport {
    /// Robots with both datums.
    pub fn ok_count(&self) -> usize {
        self.robots.values().filter(|r| r.is_ok()).count()
    }

    /// `(robot, stage, reason)` of every robot that failed.
    pub fn failures(&self) -> Vec<(usize, &str, &str)> {
        self.robots
            .iter()
            .filter_map(|(r, x)| x.as_ref().err().map(|(s, w)| (*r, s.as_str(), w.as_str())))
            .collect()
    }

    fn fail(&mut self, robot: usize, stage: &str, reason: String) {
        let e = self.robots.entry(robot).or_insert(Ok(()));
        if e.is_ok() {
            *e = Err((stage.into(), reason));
        }
    }
}

impl FocalPlane {
    /// Writes the backlash compensation of both axes on every robot (not saved to flash).
    pub fn set_backlash_compensation(&mut self, deg: [f64; 2]) -> PerRobot<()> {
        let mut out = BTreeMap::new();
        for (axis, d) in [(AxisSel::Alpha, deg[0]), (AxisSel::Beta, deg[1])] {
            let units = JointAngle::from_deg(d).0;
            for (r, res) in self.configure(ConfigKey::Backlash, axis, units, false) {
                if res.is_err() || !out.contains_key(&r) {
                    out.insert(r, res);
                }
            }
        }
        out
    }

    /// Backlash compensation, then the sequenced datum of every robot (module docs).
    pub fn commission(&mut self, cfg: &CommissionConfig) -> CommissionReport {
        let mut rep = CommissionReport::default();
        for r in 0..self.layout.robots.len() {
            rep.robots.insert(r, Ok(()));
        }
        if let Some(b) = cfg.backlash_deg {
            for (r, res) in self.set_backlash_compensation(b) {
                if let Err(e) = res {
                    rep.fail(r, "backlash", e.to_string());
                }
            }
        }
        rep.folded = self.fold_known_unfolded(cfg, &mut rep);
        // Alpha datum of everyone still in.
        let alpha_ok = if self.stop_requested() {
            Vec::new()
        } else {
            self.datum_phase(Axes::Alpha, cfg.datum_wait, &mut rep)
        };
        if self.stop_requested() {
            for r in 0..self.layout.robots.len() {
                rep.fail(r, "datum", "not finished: a stop was requested".into());
            }
            rep.end_s = self.now().as_secs_f64();
            return rep;
        }
        // Beta datum of robots whose neighbours all know their alpha.
        let nb = self.layout.neighbours();
        let mut beta_robots = Vec::new();
        for r in 0..self.layout.robots.len() {
            if !alpha_ok.contains(&r) {
                continue;
            }
            if let Some(&bad) = nb.robots[r].iter().find(|n| !alpha_ok.contains(n)) {
                rep.fail(
                    r,
                    "datum beta",
                    format!(
                        "held: neighbour robot {bad} has no alpha datum, its folded arm could \
                         point at this robot's extended one"
                    ),
                );
            } else {
                beta_robots.push(r);
            }
        }
        self.datum_some(&beta_robots, Axes::Beta, cfg.datum_wait, &mut rep);
        rep.end_s = self.now().as_secs_f64();
        rep
    }

    /// Folds (with a planned move) every robot whose datumed beta is unfolded; returns how many.
    fn fold_known_unfolded(&mut self, cfg: &CommissionConfig, rep: &mut CommissionReport) -> usize {
        let n = self.layout.robots.len();
        let status = self.status();
        let pos = self.positions();
        let ranges = self.layout.instrument.joint_ranges;
        let mut current = vec![JointAngles::new(ranges.alpha_min_deg, 170.0); n];
        let mut disabled = vec![true; n];
        let mut unfolded = Vec::new();
        for r in 0..n {
            let datumed = status
                .get(&r)
                .and_then(|s| s.as_ref().ok())
                .is_some_and(|s| {
                    s.flags
                        .contains(Status(Status::DATUM_ALPHA.0 | Status::DATUM_BETA.0))
                });
            if let (true, Some(Ok(j))) = (datumed, pos.get(&r)) {
                current[r] = *j;
                disabled[r] = false;
                if j.beta_deg < FOLDED_BETA_DEG {
                    unfolded.push(r);
                }
            }
        }
        if unfolded.is_empty() {
            return 0;
        }
        let targets: Vec<Option<JointAngles>> = (0..n)
            .map(|r| (!disabled[r] && !unfolded.contains(&r)).then_some(current[r]))
            .collect();
        let req = PlanRequest {
            current: current.clone(),
            targets,
            disabled,
        };
        let out = match plan(&self.layout, &req, &cfg.planner) {
            Ok(o) => o,
            Err(e) => {
                for &r in &unfolded {
                    rep.fail(
                        r,
                        "fold",
                        format!("planning the fold before the datum: {e}"),
                    );
                }
                return 0;
            }
        };
        let grid = WireGrid::default();
        let mut ups = Vec::new();
        for &r in &unfolded {
            if let Some(RobotStatus::Blocked(why)) = out.status.get(r) {
                rep.fail(r, "fold", format!("planner could not fold it: {why}"));
                continue;
            }
            if let Some(t) = out.plan.trajectories.get(r) {
                match super::trajectory::upload_of(t, 0, &grid) {
                    Ok(u) => ups.push((r, u)),
                    Err(e) => rep.fail(r, "fold", e),
                }
            }
        }
        let (res, _) = self.upload(&ups);
        let ok: Vec<usize> = res.iter().filter(|x| x.1.is_ok()).map(|x| *x.0).collect();
        for (r, x) in res {
            if let Err(e) = x {
                rep.fail(r, "fold", e.to_string());
            }
        }
        for (r, x) in self.arm_and_start(&ok, 0) {
            if let Err(e) = x {
                rep.fail(r, "fold", e.to_string());
            }
        }
        let wait = Duration::from_secs_f64(out.plan.duration_s() + 2.0);
        for (r, x) in self.wait_idle(wait) {
            if let (Err(e), true) = (x, ok.contains(&r)) {
                rep.fail(r, "fold", e.to_string());
            }
        }
        ok.len()
    }

    fn datum_phase(
        &mut self,
        axes: Axes,
        wait: Duration,
        rep: &mut CommissionReport,
    ) -> Vec<usize> {
        let robots: Vec<usize> = rep
            .robots
            .iter()
            .filter(|x| x.1.is_ok())
            .map(|x| *x.0)
            .collect();
        self.datum_some(&robots, axes, wait, rep)
    }

    /// Datum of `axes` on `robots` (unicast, so the others stay still); returns the robots
    /// whose datum of those axes succeeded.
    fn datum_some(
        &mut self,
        robots: &[usize],
        axes: Axes,
        wait: Duration,
        rep: &mut CommissionReport,
    ) -> Vec<usize> {
        let stage = match axes {
            Axes::Alpha => "datum alpha",
            Axes::Beta => "datum beta",
            _ => "datum",
        };
        let reqs: Vec<(usize, tessera_protocol::Request)> = robots
            .iter()
            .map(|&r| (r, tessera_protocol::Request::Datum { axes }))
            .collect();
        let answers = self.unicast(&reqs);
        let mut started = Vec::new();
        for (r, a) in answers {
            match a {
                Ok(a) if a.code.is_ok() => started.push(r),
                Ok(a) => rep.fail(
                    r,
                    stage,
                    CommandError::Refused {
                        target: self.target_of(r),
                        command: tessera_protocol::CommandCode::Datum,
                        code: a.code,
                        status: Status::EMPTY,
                    }
                    .to_string(),
                ),
                Err(e) => rep.fail(r, stage, e.to_string()),
            }
        }
        let idle = self.wait_idle(wait);
        let status = self.status();
        let (done, fault) = match axes {
            Axes::Alpha => (Status::DATUM_ALPHA, Status::DATUM_FAULT_ALPHA),
            _ => (Status::DATUM_BETA, Status::DATUM_FAULT_BETA),
        };
        let mut ok = Vec::new();
        for r in started {
            if let Some(Err(e)) = idle.get(&r) {
                rep.fail(r, stage, e.to_string());
                continue;
            }
            match status.get(&r) {
                Some(Ok(s)) if s.flags.contains(done) && !s.flags.intersects(fault) => ok.push(r),
                Some(Ok(s)) => rep.fail(
                    r,
                    stage,
                    format!("datum did not find the hard stop (status {})", s.flags),
                ),
                Some(Err(e)) => rep.fail(r, stage, e.to_string()),
                None => rep.fail(r, stage, "no status after the datum".into()),
            }
        }
        ok
    }
}
