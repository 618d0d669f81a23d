//! The planner's continuous-time collision test: conservative advancement.
//!
//! From time `t`, with clearance `g` between two capsules and an upper bound `v` on how fast
//! any point of either capsule moves, no contact can happen before `t + g / v`; step there and
//! repeat. Speeds are bounded per waypoint segment (a resting robot moves at 0), capped by each
//! motion's global bound, so far-apart or resting pairs take few steps. A pair is declared in
//! contact when its clearance drops below `margin + FLOOR_MM`, so the planner keeps a margin
//! beyond the exact shapes; the verifier (a different algorithm) checks the exact shapes.

use tessera_geometry::{
    BetaArmShape, Capsule, Disk, JointAngles, Point2, RobotCalibration, beta_capsule,
};

use crate::motion::Motion;

/// Clearance below which the advancement stops and reports contact, mm (beyond the margin).
const FLOOR_MM: f64 = 1e-4;

/// One robot's collision body.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Body {
    pub(crate) cal: RobotCalibration,
    pub(crate) shape: BetaArmShape,
}

impl Body {
    pub(crate) fn capsule(&self, j: JointAngles) -> Capsule {
        beta_capsule(&self.shape, &self.cal, j)
    }

    pub(crate) fn centre(&self) -> Point2 {
        self.cal.centre_mm
    }

    /// Distance from the elbow to the far end of the capsule axis, mm.
    fn far_from_elbow(&self) -> f64 {
        self.cal.beta_arm_mm + self.shape.end_beyond_fibre_mm
    }

    /// Largest distance of any capsule axis point from the centre, mm.
    fn far_from_centre(&self) -> f64 {
        self.cal.alpha_arm_mm + self.far_from_elbow()
    }

    /// Point speed bound, mm per tick, for joint speeds in deg per tick.
    pub(crate) fn point_speed(&self, w_alpha: f64, w_beta: f64) -> f64 {
        w_alpha.to_radians() * self.far_from_centre() + w_beta.to_radians() * self.far_from_elbow()
    }

    /// Largest distance of any point of the capsule (axis + radius) from the centre over every
    /// beta angle in `[beta_lo, beta_hi]`, mm.
    pub(crate) fn reach(&self, beta_lo: f64, beta_hi: f64) -> f64 {
        // The far end's distance from the centre falls as |beta_rel| grows toward 180 deg, so the
        // worst case is the relative angle closest to 0 (mod 360) within the range.
        let lo = beta_lo + self.cal.beta_zero_deg;
        let hi = beta_hi + self.cal.beta_zero_deg;
        let k = (lo / 360.0).ceil();
        let nearest = if k * 360.0 <= hi {
            0.0
        } else {
            (lo - 360.0 * (lo / 360.0).round())
                .abs()
                .min((hi - 360.0 * (hi / 360.0).round()).abs())
        };
        let (la, l) = (self.cal.alpha_arm_mm, self.far_from_elbow());
        let far = (la * la + l * l + 2.0 * la * l * nearest.to_radians().cos())
            .max(0.0)
            .sqrt();
        far.max(la) + self.shape.radius_mm
    }
}

/// A body following a motion, with its speed bound cached.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Mover<'a> {
    pub(crate) body: &'a Body,
    pub(crate) motion: &'a Motion,
    vmax: f64,
}

impl<'a> Mover<'a> {
    pub(crate) fn new(body: &'a Body, motion: &'a Motion) -> Self {
        let vmax = body.point_speed(motion.alpha.max_speed(), motion.beta.max_speed());
        Self { body, motion, vmax }
    }

    fn capsule(&self, t: f64) -> Capsule {
        self.body.capsule(self.motion.at(t))
    }

    /// Local speed bound and the tick where it stops holding.
    fn local(&self, t: f64) -> (f64, Option<u32>) {
        let (wa, na) = self.motion.alpha.segment_at(t);
        let (wb, nb) = self.motion.beta.segment_at(t);
        let next = match (na, nb) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        };
        (self.body.point_speed(wa, wb), next)
    }

    /// Reach radius over the whole motion.
    pub(crate) fn reach(&self) -> f64 {
        let (lo, hi) = self.motion.beta.range();
        self.body.reach(lo, hi)
    }
}

/// Advance over `[t0, t1]` ticks. `gap(t)` returns the clearance minus margin at `t`.
fn advance(
    t0: f64,
    t1: f64,
    vglob: f64,
    mut gap: impl FnMut(f64) -> f64,
    mut local: impl FnMut(f64) -> (f64, Option<u32>),
) -> Option<f64> {
    let mut t = t0;
    loop {
        let g = gap(t);
        if g < FLOOR_MM {
            return Some(t);
        }
        if t >= t1 {
            return None;
        }
        let (vl, next) = local(t);
        let step_g = if vglob > 0.0 {
            g / vglob
        } else {
            f64::INFINITY
        };
        let step_l = match next {
            Some(n) if vl > 0.0 => (g / vl).min(f64::from(n) - t),
            Some(n) => f64::from(n) - t,
            None if vl > 0.0 => g / vl,
            None => f64::INFINITY,
        };
        let step = step_g.max(step_l);
        if !step.is_finite() {
            return None;
        }
        t = (t + step.max(1e-9)).min(t1);
    }
}

/// First tick (fractional) in `[t0, t1]` at which the two movers come within `margin_mm`, if any.
pub(crate) fn first_contact(
    a: &Mover<'_>,
    b: &Mover<'_>,
    t0: u32,
    t1: u32,
    margin_mm: f64,
) -> Option<f64> {
    if a.body.centre().distance(b.body.centre()) > a.reach() + b.reach() + margin_mm + FLOOR_MM {
        return None;
    }
    advance(
        f64::from(t0),
        f64::from(t1),
        a.vmax + b.vmax,
        |t| a.capsule(t).clearance_to(&b.capsule(t)) - margin_mm,
        |t| {
            let (va, na) = a.local(t);
            let (vb, nb) = b.local(t);
            let next = match (na, nb) {
                (Some(x), Some(y)) => Some(x.min(y)),
                (x, y) => x.or(y),
            };
            (va + vb, next)
        },
    )
}

/// First tick at which the mover comes within `margin_mm` of a fixed capsule.
pub(crate) fn first_contact_fixed(
    a: &Mover<'_>,
    fixed: &Capsule,
    t0: u32,
    t1: u32,
    margin_mm: f64,
) -> Option<f64> {
    let d = fixed.clearance_to_disk(&Disk {
        centre: a.body.centre(),
        radius_mm: a.reach(),
    });
    if d > margin_mm + FLOOR_MM {
        return None;
    }
    advance(
        f64::from(t0),
        f64::from(t1),
        a.vmax,
        |t| a.capsule(t).clearance_to(fixed) - margin_mm,
        |t| a.local(t),
    )
}

/// First tick at which the mover comes within `margin_mm` of a keep-out disk.
pub(crate) fn first_contact_disk(
    a: &Mover<'_>,
    disk: &Disk,
    t0: u32,
    t1: u32,
    margin_mm: f64,
) -> Option<f64> {
    if a.body.centre().distance(disk.centre) > a.reach() + disk.radius_mm + margin_mm + FLOOR_MM {
        return None;
    }
    advance(
        f64::from(t0),
        f64::from(t1),
        a.vmax,
        |t| a.capsule(t).clearance_to_disk(disk) - margin_mm,
        |t| a.local(t),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::limits::{MotionLimits, WireGrid};
    use crate::motion::{Route, build_move};

    fn body(x: f64) -> Body {
        Body {
            cal: RobotCalibration::nominal(Point2::new(x, 0.0), 1.8, 1.8),
            shape: BetaArmShape {
                start_from_elbow_mm: 0.0,
                end_beyond_fibre_mm: 0.0,
                radius_mm: 0.6,
            },
        }
    }

    #[test]
    fn sweeping_arm_hits_parked_neighbour() {
        let (a, b) = (body(0.0), body(6.2));
        // Robot b extended toward a, fibre at 2.6 mm from a's centre.
        let still = Motion::hold(JointAngles::new(180.0, 0.0));
        // Robot a sweeps its extended arm through +x.
        let m = build_move(
            JointAngles::new(-60.0 + 360.0, 0.0),
            JointAngles::new(360.0, 0.0),
            Route::Together,
            &MotionLimits::default(),
            &WireGrid::default(),
        );
        let m = Motion {
            alpha: m.alpha,
            beta: m.beta,
        };
        let ma = Mover::new(&a, &m);
        let mb = Mover::new(&b, &still);
        let end = m.end_tick();
        assert!(first_contact(&ma, &mb, 0, end, 0.0).is_some());
        // Same sweep with b folded away from a: clear.
        let folded = Motion::hold(JointAngles::new(0.0, 180.0));
        let mb = Mover::new(&b, &folded);
        assert!(first_contact(&ma, &mb, 0, end, 0.0).is_none());
        assert!(
            first_contact_fixed(&ma, &b.capsule(JointAngles::new(180.0, 0.0)), 0, end, 0.0)
                .is_some()
        );
    }

    #[test]
    fn reach_bounds() {
        let a = body(0.0);
        assert!((a.reach(0.0, 180.0) - 4.2).abs() < 1e-12);
        assert!((a.reach(180.0, 180.0) - 2.4).abs() < 1e-12);
        assert!((a.reach(90.0, 120.0) - (1.8f64 * 2f64.sqrt() + 0.6)).abs() < 1e-9);
    }
}
