//! Commitments of the stepwise simulation and their continuous-time collision test.
//!
//! A robot's *commitment* is what it will do if it changes nothing from now on: the step it
//! has chosen, then braking one velocity level per step on each axis until it rests, then
//! resting for ever. Every step, every robot's commitment is collision-free against every
//! other's; a robot may only adopt a new commitment that keeps this true, and braking (the
//! rest of its previous commitment) always does. So the simulation can never collide, and
//! never needs to look further ahead than one braking distance.
//!
//! All robots share one step grid, so between step boundaries every joint angle of every robot
//! in a pair is linear in time. The test evaluates the exact clearance at the boundaries and
//! bounds it in between with the point-speed (Lipschitz) bound of both capsules, bisecting
//! where the bound is not enough.

use tessera_geometry::{Capsule, Disk, JointAngles};

use crate::motion::collide::Body;

/// Most steps in a commitment: the chosen step, braking from the top velocity level (at most
/// 12, as the planner's ramps), and a spare.
pub(crate) const MAX_STEPS: usize = 14;

/// Clearance below which a pair counts as touching, beyond the planner margin, mm (as the
/// planner's conservative advancement).
const FLOOR_MM: f64 = 1e-4;

/// Smallest fraction of a step bisected before a near-contact is declared a contact.
const MIN_FRACTION: f64 = 1.0 / 4096.0;

/// Joint angles in whole wire angle units: alpha, beta.
pub(crate) type Units = [i64; 2];

/// One robot's commitment from the current step on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Commit {
    /// Pose at the start of the current step.
    pub(crate) start: Units,
    /// Increment of each step, units; rest after the last.
    pub(crate) incs: [Units; MAX_STEPS],
    /// Steps used in `incs`.
    pub(crate) len: usize,
}

impl Commit {
    /// Resting at `start` for ever.
    pub(crate) fn rest(start: Units) -> Self {
        Self {
            start,
            incs: [[0; 2]; MAX_STEPS],
            len: 0,
        }
    }

    /// First step `first`, then on each axis braking from velocity level `level` (one level of
    /// `unit` increments fewer per step) to rest. An axis whose first step is not a whole level
    /// (a final "snap" onto the goal) passes level 0 and rests after it.
    pub(crate) fn new(start: Units, first: Units, level: [i32; 2], unit: Units) -> Self {
        let mut c = Self::rest(start);
        c.incs[0] = first;
        c.len = usize::from(first != [0, 0]);
        let mut lv = level;
        let mut k = 1;
        while lv != [0, 0] && k < MAX_STEPS {
            for l in &mut lv {
                *l -= l.signum();
            }
            c.incs[k] = [i64::from(lv[0]) * unit[0], i64::from(lv[1]) * unit[1]];
            k += 1;
            if c.incs[k - 1] != [0, 0] {
                c.len = k;
            }
        }
        c
    }

    /// The same first step, then `extra` more steps at `level` before braking: a look-ahead
    /// (what the robot could do next if nothing changed), not a commitment.
    pub(crate) fn held(
        start: Units,
        first: Units,
        level: [i32; 2],
        unit: Units,
        extra: usize,
    ) -> Self {
        let step = [i64::from(level[0]) * unit[0], i64::from(level[1]) * unit[1]];
        let tail = Self::new(start, step, level, unit);
        let mut c = Self::rest(start);
        c.incs[0] = first;
        let mut k = 1;
        for _ in 0..extra {
            if k < MAX_STEPS {
                c.incs[k] = step;
                k += 1;
            }
        }
        for inc in tail.incs.iter().take(tail.len).skip(1) {
            if k < MAX_STEPS {
                c.incs[k] = *inc;
                k += 1;
            }
        }
        c.len = (0..k)
            .rev()
            .find(|&m| c.incs[m] != [0, 0])
            .map_or(0, |m| m + 1);
        c
    }

    /// Pose after `k` whole steps.
    pub(crate) fn pose_after(&self, k: usize) -> Units {
        let mut p = self.start;
        for inc in &self.incs[..k.min(self.len)] {
            p[0] += inc[0];
            p[1] += inc[1];
        }
        p
    }

    /// Where it comes to rest.
    pub(crate) fn end(&self) -> Units {
        self.pose_after(self.len)
    }

    /// Pose a fraction `s` into step `k` (angles in deg).
    fn pose_in(&self, k: usize, s: f64, unit_deg: f64) -> JointAngles {
        let p = self.pose_after(k);
        let inc = if k < self.len { self.incs[k] } else { [0, 0] };
        JointAngles::new(
            (p[0] as f64 + s * inc[0] as f64) * unit_deg,
            (p[1] as f64 + s * inc[1] as f64) * unit_deg,
        )
    }
}

/// Angles in deg of a pose in units.
pub(crate) fn deg(p: Units, unit_deg: f64) -> JointAngles {
    JointAngles::new(p[0] as f64 * unit_deg, p[1] as f64 * unit_deg)
}

/// A commitment with its capsules at the step boundaries and its per-step speed bounds cached.
#[derive(Debug, Clone)]
pub(crate) struct Track {
    pub(crate) commit: Commit,
    caps: [Capsule; MAX_STEPS + 1],
    /// Largest distance any capsule point moves in each step, mm.
    speed: [f64; MAX_STEPS],
    /// Sum of `speed`.
    travel: f64,
}

impl Track {
    pub(crate) fn new(body: &Body, commit: Commit, unit_deg: f64) -> Self {
        let c0 = body.capsule(deg(commit.start, unit_deg));
        let mut t = Self {
            commit,
            caps: [c0; MAX_STEPS + 1],
            speed: [0.0; MAX_STEPS],
            travel: 0.0,
        };
        let mut p = commit.start;
        for k in 0..commit.len {
            let inc = commit.incs[k];
            p[0] += inc[0];
            p[1] += inc[1];
            t.caps[k + 1] = body.capsule(deg(p, unit_deg));
            t.speed[k] = body.point_speed(
                (inc[0] as f64 * unit_deg).abs(),
                (inc[1] as f64 * unit_deg).abs(),
            );
            t.travel += t.speed[k];
        }
        for k in commit.len + 1..=MAX_STEPS {
            t.caps[k] = t.caps[commit.len];
        }
        t
    }

    /// Capsule at the boundary before step `k`.
    fn cap(&self, k: usize) -> &Capsule {
        &self.caps[k.min(MAX_STEPS)]
    }

    fn speed_in(&self, k: usize) -> f64 {
        if k < self.commit.len {
            self.speed[k]
        } else {
            0.0
        }
    }

    /// Capsule where the commitment comes to rest.
    pub(crate) fn end_capsule(&self) -> Capsule {
        self.caps[self.commit.len]
    }

    /// Capsule now.
    pub(crate) fn start_capsule(&self) -> Capsule {
        self.caps[0]
    }
}

/// Earliest-first search of `[0, 1]` of one step for a clearance below `limit`, given the
/// clearances at both ends and the bound `v` on how fast the clearance changes over the step.
fn step_clear(gap: &mut impl FnMut(f64) -> f64, g0: f64, g1: f64, v: f64, limit: f64) -> bool {
    let mut stack = [(0.0f64, 1.0f64, g0, g1); 48];
    let mut top = 1;
    while top > 0 {
        top -= 1;
        let (lo, hi, glo, ghi) = stack[top];
        if glo < limit || ghi < limit {
            return false;
        }
        let w = hi - lo;
        if 0.5 * (glo + ghi - v * w) >= limit {
            continue;
        }
        if w < MIN_FRACTION || top + 2 > stack.len() {
            return false;
        }
        let m = 0.5 * (lo + hi);
        let gm = gap(m);
        stack[top] = (m, hi, gm, ghi);
        stack[top + 1] = (lo, m, glo, gm);
        top += 2;
    }
    true
}

/// Are two robots' commitments (from the same step) clear of each other for ever?
pub(crate) fn tracks_clear(
    bi: &Body,
    ti: &Track,
    bj: &Body,
    tj: &Track,
    unit_deg: f64,
    margin_mm: f64,
) -> bool {
    let limit = margin_mm + FLOOR_MM;
    let g0 = ti.cap(0).clearance_to(tj.cap(0));
    if g0 - ti.travel - tj.travel >= limit {
        return true;
    }
    let steps = ti.commit.len.max(tj.commit.len);
    let mut ga = g0;
    for k in 0..steps {
        let gb = ti.cap(k + 1).clearance_to(tj.cap(k + 1));
        let v = ti.speed_in(k) + tj.speed_in(k);
        let mut gap = |s: f64| {
            bi.capsule(ti.commit.pose_in(k, s, unit_deg))
                .clearance_to(&bj.capsule(tj.commit.pose_in(k, s, unit_deg)))
        };
        if !step_clear(&mut gap, ga, gb, v, limit) {
            return false;
        }
        ga = gb;
    }
    ga >= limit
}

/// Is a commitment clear of a fixed capsule for ever?
pub(crate) fn track_clear_of_capsule(
    bi: &Body,
    ti: &Track,
    fixed: &Capsule,
    unit_deg: f64,
    margin_mm: f64,
) -> bool {
    track_clear_of(bi, ti, unit_deg, margin_mm, |c| c.clearance_to(fixed))
}

/// Is a commitment clear of a keep-out disk for ever?
pub(crate) fn track_clear_of_disk(
    bi: &Body,
    ti: &Track,
    disk: &Disk,
    unit_deg: f64,
    margin_mm: f64,
) -> bool {
    track_clear_of(bi, ti, unit_deg, margin_mm, |c| c.clearance_to_disk(disk))
}

fn track_clear_of(
    bi: &Body,
    ti: &Track,
    unit_deg: f64,
    margin_mm: f64,
    clearance: impl Fn(&Capsule) -> f64,
) -> bool {
    let limit = margin_mm + FLOOR_MM;
    let g0 = clearance(ti.cap(0));
    if g0 - ti.travel >= limit {
        return true;
    }
    let mut ga = g0;
    for k in 0..ti.commit.len {
        let gb = clearance(ti.cap(k + 1));
        let mut gap = |s: f64| clearance(&bi.capsule(ti.commit.pose_in(k, s, unit_deg)));
        if !step_clear(&mut gap, ga, gb, ti.speed_in(k), limit) {
            return false;
        }
        ga = gb;
    }
    ga >= limit
}

#[cfg(test)]
mod tests {
    use super::*;
    use tessera_geometry::{BetaArmShape, Point2, RobotCalibration};

    fn body(x: f64) -> Body {
        Body {
            cal: RobotCalibration::nominal(Point2::new(x, 0.0), 7.4, 15.0),
            shape: BetaArmShape {
                start_from_elbow_mm: 0.0,
                end_beyond_fibre_mm: 0.0,
                radius_mm: 2.0,
            },
        }
    }

    const U: f64 = 0.0005;

    fn units(a: f64, b: f64) -> Units {
        [(a / U).round() as i64, (b / U).round() as i64]
    }

    #[test]
    fn braking_commitment_decays_to_rest() {
        let c = Commit::new(units(10.0, 20.0), [3000, -2000], [3, -2], [1000, 1000]);
        assert_eq!(c.len, 3);
        assert_eq!(c.incs[1], [2000, -1000]);
        assert_eq!(c.incs[2], [1000, 0]);
        assert_eq!(c.end(), [c.start[0] + 6000, c.start[1] - 3000]);
        let snap = Commit::new(units(0.0, 179.0), [0, 2000], [0, 0], [1000, 1000]);
        assert_eq!(snap.len, 1);
        assert_eq!(snap.end()[1], units(0.0, 180.0)[1]);
        assert_eq!(Commit::rest([5, 6]).end(), [5, 6]);
    }

    #[test]
    fn sweep_into_a_neighbour_is_caught_between_boundaries() {
        // Robot a (centre 0) extended along +x; robot b (centre 22.4) turns alpha so that its
        // extended arm sweeps through a's arm between two step boundaries only.
        let (a, b) = (body(0.0), body(22.4));
        let ta = Track::new(&a, Commit::rest(units(0.0, 0.0)), U);
        // b's arm pointing +y, then one alpha step of 180 deg: its arm sweeps over a's tip and
        // ends pointing -y, clear of a at both step boundaries.
        let c = Commit::new(units(90.0, 0.0), [units(180.0, 0.0)[0], 0], [0, 0], [1, 1]);
        let tb = Track::new(&b, c, U);
        assert!(
            a.capsule(JointAngles::new(0.0, 0.0))
                .clearance_to(&tb.end_capsule())
                > 3.0
        );
        assert!(!tracks_clear(&a, &ta, &b, &tb, U, 0.005));
        // Same move with a's arm pointing away: clear.
        let ta2 = Track::new(&a, Commit::rest(units(180.0, 0.0)), U);
        assert!(tracks_clear(&a, &ta2, &b, &tb, U, 0.005));
        let fixed = a.capsule(JointAngles::new(0.0, 0.0));
        assert!(!track_clear_of_capsule(&b, &tb, &fixed, U, 0.005));
    }
}
