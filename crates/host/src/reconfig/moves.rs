//! The loop's decisions between images: who takes part, where each robot must go, and the
//! correction moves (small ones as short verified trajectories, wraps across the alpha range
//! end as planned moves).

use tessera_geometry::{JointAngles, Layout, Point2};
use tessera_planner::{Plan, VerifyConfig};

use super::estimate::Estimator;
use super::execute::Loop;
use super::observe::Observation;
use super::part::Part;
use super::{correct, wrap};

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
                    let short = wrap::clamped_at_range_end(model, self.current[r], j);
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

    /// The plan of one correction iteration: small corrections as short verified trajectories
    /// (robots the verifier flags hold), wraps across the alpha range end planned by the
    /// planner with every other robot still, both merged and verified together. Also returns
    /// the robots whose correction the verifier held (they keep their pose this iteration) and
    /// the number of wraps executed.
    pub(super) fn correction_moves(
        &mut self,
        model: &Layout,
        to: &[(usize, JointAngles)],
    ) -> (Plan, Vec<usize>, usize) {
        let disabled = self.disabled();
        let (wraps, small): (Vec<_>, Vec<_>) = to
            .iter()
            .copied()
            .partition(|(r, j)| correct::is_wrap(self.current[*r], *j));
        let (plan, held) = correct::correction_plan_among(
            model,
            &self.nb,
            &self.current,
            &small,
            &mut self.last_dir,
            &disabled,
            &self.cfg.correction,
        );
        let mut held = held;
        if wraps.is_empty() {
            return (plan, held, 0);
        }
        // Each wrap first as the robot's own shallow-fold turn with the fold overlapping the
        // turn (~2.3 s), then half overlapping; those the verifier flags, or that no fold
        // clears, go to the planner (~3.5 s); those it cannot bring round get a last try as
        // fold, turn, unfold one after the other.
        let (mut plan, direct, wraps) =
            self.direct_wraps(model, plan, &wraps, &disabled, &[1.0, 0.5]);
        if wraps.is_empty() {
            return (plan, held, direct);
        }
        // Planned on the nominal layout the blind move was planned on (the learned offsets
        // shift whole robots and can show contacts the real arms do not have, which the
        // planner refuses to start from); the learned model if the nominal one has a contact.
        let nominal = &self.fp.layout;
        let wrap = wrap::wrap_plan_around(
            nominal,
            &self.nb,
            &self.current,
            &wraps,
            &disabled,
            &self.cfg.planner,
        )
        .or_else(|_| {
            wrap::wrap_plan_around(
                model,
                &self.nb,
                &self.current,
                &wraps,
                &disabled,
                &self.cfg.planner,
            )
        });
        let (wplan, blocked) = match wrap {
            Ok(x) => x,
            Err(e) => (
                Plan::hold(&self.current),
                wraps
                    .iter()
                    .map(|w| (w.0, format!("wrap across the alpha range end: {e}")))
                    .collect(),
            ),
        };
        let blocked_wraps: Vec<(usize, JointAngles)> = wraps
            .iter()
            .filter(|w| blocked.iter().any(|b| b.0 == w.0))
            .copied()
            .collect();
        let (p, sequential, still) =
            self.direct_wraps(model, plan, &blocked_wraps, &disabled, &[0.0]);
        plan = p;
        for (r, why) in blocked {
            if still.iter().any(|w| w.0 == r) {
                self.fail(r, "correct", why);
            }
        }
        let direct = direct + sequential;
        let mut ok: Vec<usize> = wraps
            .iter()
            .map(|w| w.0)
            .filter(|r| !self.failures.contains_key(r) && !blocked_wraps.iter().any(|b| b.0 == *r))
            .collect();
        // The wraps were planned around still neighbours; with the small corrections in, the
        // verifier has the last word (a flagged wrap holds and is retried next iteration).
        let vcfg = VerifyConfig::default();
        let mut plan_has_wraps = false;
        for _ in 0..3 {
            if ok.is_empty() {
                break;
            }
            let merged = wrap::merge_wraps(&plan, &wplan, &ok);
            let involved = Part::around(model, &self.nb, &ok).flagged(
                &merged,
                &self.current,
                &disabled,
                &vcfg,
            );
            if !ok.iter().any(|r| involved.contains(r)) {
                plan = merged;
                plan_has_wraps = true;
                break;
            }
            for r in ok.iter().filter(|r| involved.contains(r)) {
                held.push(*r);
            }
            ok.retain(|r| !involved.contains(r));
        }
        for r in &held {
            tracing::info!(robot = r, "correction held by the verifier");
        }
        let wrapped = if plan_has_wraps { ok.len() } else { 0 };
        (plan, held, direct + wrapped)
    }

    /// `plan` with the wraps that [`wrap::direct_wrap`] can make, with each of `overlaps` in
    /// turn, and the verifier passes; returns it, their count, and the wraps left.
    fn direct_wraps(
        &self,
        model: &Layout,
        plan: Plan,
        wraps: &[(usize, JointAngles)],
        disabled: &[bool],
        overlaps: &[f64],
    ) -> (Plan, usize, Vec<(usize, JointAngles)>) {
        if wraps.is_empty() {
            return (plan, 0, Vec::new());
        }
        let nb = &self.nb;
        let vcfg = VerifyConfig::default();
        let mut merged = plan.clone();
        let mut todo = wraps.to_vec();
        let mut kept = 0;
        for &overlap in overlaps {
            let mut tried = Vec::new();
            let mut rest = Vec::new();
            for &(r, to) in &todo {
                match wrap::direct_wrap(
                    model,
                    nb,
                    &self.current,
                    r,
                    to,
                    &self.cfg.correction,
                    overlap,
                ) {
                    Some(t) => {
                        merged.trajectories[r] = t;
                        tried.push(r);
                    }
                    None => rest.push((r, to)),
                }
            }
            let flagged = if tried.is_empty() {
                Vec::new()
            } else {
                Part::around(model, nb, &tried).flagged(&merged, &self.current, disabled, &vcfg)
            };
            // A finding names both robots of a contact; the part holds the tried wraps and their
            // neighbours, whose own pairs the small plan's verification already cleared, so
            // every finding has a tried wrap in it. Those wraps go back to holding.
            for &(r, to) in todo.iter().filter(|w| tried.contains(&w.0)) {
                if flagged.contains(&r) {
                    merged.trajectories[r] = plan.trajectories[r].clone();
                    rest.push((r, to));
                } else {
                    kept += 1;
                }
            }
            todo = rest;
            if todo.is_empty() {
                break;
            }
        }
        (merged, kept, todo)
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
