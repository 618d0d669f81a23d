//! The loop's decisions between images: who takes part, where each robot must go, and which
//! corrections to make (the planner makes and verifies their trajectories).

use tessera_geometry::{JointAngles, Layout, Point2};
use tessera_planner::Plan;
use tessera_planner::moves::{CorrectionRequest, correction_moves};

use super::correct;
use super::estimate::Estimator;
use super::execute::Loop;
use super::observe::Observation;

/// Joint travel above which a correction of a robot already within the tolerance is not
/// worth its time, deg: 10 deg is ~0.1 s of motion, where a real correction is a fraction of
/// a degree (10 um at the 3.6 mm fibre radius is 0.16 deg).
const LARGE_CORRECTION_DEG: f64 = 10.0;

fn large_move(from: JointAngles, to: JointAngles) -> bool {
    (to.alpha_deg - from.alpha_deg)
        .abs()
        .max((to.beta_deg - from.beta_deg).abs())
        > LARGE_CORRECTION_DEG
}

impl Loop<'_> {
    /// Reads where every robot is and who answers; robots with an unknown position (silent,
    /// without a datum on both axes, or reporting angles outside the range) are held with
    /// their neighbours, robots with a latched fault are failures.
    pub(super) fn read_state(&mut self) {
        for (r, p) in self.fp.positions() {
            match p {
                Ok(j) => self.current[r] = j,
                Err(e) => self.fail(r, "position", e.to_string()),
            }
        }
        let status = self.fp.status();
        let datumed = tessera_protocol::Status::DATUM_ALPHA | tessera_protocol::Status::DATUM_BETA;
        for (r, s) in &status {
            if let Ok(s) = s
                && !s.flags.contains(datumed)
            {
                self.fail(
                    *r,
                    "position",
                    format!(
                        "has no datum on both axes (status {}): position unknown",
                        s.flags
                    ),
                );
            }
        }
        let ranges = self.fp.layout.instrument.joint_ranges;
        for r in 0..self.current.len() {
            if !self.failures.contains_key(&r) && !ranges.contains(self.current[r], 1e-6) {
                let j = self.current[r];
                self.fail(
                    r,
                    "position",
                    format!(
                        "reports joint angles ({:.3}, {:.3}) deg outside its range (datum missing or failed?)",
                        j.alpha_deg, j.beta_deg
                    ),
                );
            }
        }
        // A robot whose position is unknown may be anywhere in its patrol disk: it is planned
        // as a folded obstacle (inside its own cell) and its neighbours do not move this time.
        let unknown: Vec<usize> = self.failures.keys().copied().collect();
        if !unknown.is_empty() {
            let nb = self.fp.layout.neighbours();
            for r in unknown {
                self.current[r] = JointAngles::new(ranges.alpha_min_deg, ranges.beta_max_deg);
                for &n in &nb.robots[r] {
                    self.fail(
                        n,
                        "safety",
                        format!("held: neighbour robot {r} does not report its position"),
                    );
                }
            }
        }
        for (r, s) in status {
            if let Ok(s) = s
                && s.flags.intersects(tessera_protocol::Status::FAULTS)
            {
                self.fail(r, "status", format!("latched fault ({})", s.flags));
            }
        }
    }

    /// Inverse kinematics of every target with the host's calibration (unreachable ones fail).
    pub(super) fn solve_targets(&mut self, targets: &[Option<Point2>]) -> Vec<Option<JointAngles>> {
        let ins = self.fp.layout.instrument.clone();
        let mut out = vec![None; targets.len()];
        for (r, t) in targets.iter().enumerate() {
            let Some(p) = t else { continue };
            let cal = self.fp.layout.robots[r].calibration;
            match cal.inverse(
                *p,
                &ins.joint_ranges,
                ins.elbow,
                Some(self.current[r].alpha_deg),
            ) {
                Ok(j) => out[r] = Some(j),
                Err(e) => self.fail(
                    r,
                    "target",
                    format!("unreachable target ({:.4}, {:.4}) mm: {e}", p.x_mm, p.y_mm),
                ),
            }
        }
        out
    }

    /// The corrections `(robot, joints)` the estimate asks for; learns each corrected robot's
    /// offset into `model`. Without `may_wrap`, a correction across the alpha range end takes
    /// the short way to the end.
    pub(super) fn corrections(
        &mut self,
        model: &mut Layout,
        obs: &Observation,
        targets: &[Option<Point2>],
        may_wrap: bool,
    ) -> Vec<(usize, JointAngles)> {
        let mut out = Vec::new();
        for (r, (t, p)) in targets.iter().zip(&obs.estimates).enumerate() {
            let (Some(t), Some(p)) = (*t, *p) else {
                continue;
            };
            if self.failures.contains_key(&r) || p.distance(t) * 1e3 <= self.cfg.correct_above_um {
                continue;
            }
            // The model then puts the fibre where the estimate says it is; aiming the model at
            // the target aims the fibre there.
            correct::learn_offset(model, r, self.current[r], p, self.cfg.correction.gain);
            let seen = model.robots[r].calibration.forward(self.current[r]);
            match correct::corrected_joints(model, r, self.current[r], seen, t, 1.0) {
                // A robot already within the tolerance whose correction is a large move (a
                // fibre next to its robot's axis, where microns are tens of degrees, or a wrap)
                // keeps its place: the move would set the iteration's motion time.
                Ok(j)
                    if large_move(self.current[r], j)
                        && p.distance(t) * 1e3 <= self.cfg.tolerance_um => {}
                Ok(j) if correct::is_wrap(self.current[r], j) => {
                    // A full turn is a planned move of seconds: take the short way to the range
                    // end instead when that lands well inside the tolerance.
                    let short = correct::clamped_at_range_end(model, self.current[r], j);
                    let miss_um = model.robots[r].calibration.forward(short).distance(t) * 1e3;
                    let wrap = may_wrap && miss_um > 0.5 * self.cfg.tolerance_um;
                    let to = if wrap { j } else { short };
                    // After the wrapping iterations no correction is a large alpha move (a
                    // second or more for one robot): a fibre next to its axis stays put.
                    if may_wrap || !correct::is_wrap(self.current[r], to) {
                        out.push((r, to));
                    }
                }
                Ok(j) => out.push((r, j)),
                Err(e) => self.fail(r, "correct", e.to_string()),
            }
        }
        out
    }

    /// The verified plan of one correction iteration ([`tessera_planner::moves`]): returns it,
    /// the robots whose correction the verifier held (they keep their pose this iteration) and
    /// the number of wraps in it. Wraps no way could bring round are failures.
    pub(super) fn correction_moves(
        &mut self,
        model: &Layout,
        to: &[(usize, JointAngles)],
    ) -> (Plan, Vec<usize>, usize) {
        let disabled = self.disabled();
        let req = CorrectionRequest {
            model,
            nominal: &self.fp.layout,
            neighbours: &self.nb,
            current: &self.current,
            moves: to,
            disabled: &disabled,
        };
        let out = correction_moves(
            &req,
            &mut self.last_dir,
            &self.cfg.correction,
            &self.cfg.planner,
        );
        for (r, why) in out.blocked {
            self.fail(r, "correct", why);
        }
        for r in &out.held {
            tracing::info!(robot = r, "correction held by the verifier");
        }
        (out.plan, out.held, out.wraps)
    }

    /// Robots that failed since `before` no longer follow their commands: the estimator
    /// forgets them.
    pub(super) fn forget_new_failures(&self, est: &mut Estimator, before: &[usize]) {
        for r in self.failures.keys() {
            if !before.contains(r) {
                est.exclude(*r);
            }
        }
    }
}
