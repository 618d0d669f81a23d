//! What one robot does in one step of the simulation: its candidate steps, how they are
//! scored (greedy estimate or navigation field, plus giving way), which is clear, and what a
//! blocked robot asks of its neighbours.

use tessera_geometry::Capsule;

use super::field::{Field, FieldSpec};
use super::track::{
    Commit, Track, Units, deg, track_clear_of_capsule, track_clear_of_disk, tracks_clear,
};
use super::{MIN_RUN_STEPS, Request, Role, Sim};
use crate::motion::collide::{Mover, first_contact};
use crate::motion::{AxisPath, Motion};

/// Cost of alpha away from the preferred fold alpha relative to beta's distance to the fold
/// when the fold alpha is free (the middle turn takes folded robots to their phase-B alpha).
const FREE_ALPHA_WEIGHT: f64 = 0.25;
/// Weight of the greedy estimate added to the field value (breaks ties on plateaus).
const FIELD_TIE_BREAK: f64 = 0.01;
/// Steps blocked before a robot steers by its navigation field.
const BLOCKED_STEPS: u32 = 3;
/// Steps after which a blocked robot's field is rebuilt (if anything around it moved).
const FIELD_REFRESH_STEPS: usize = 8;
/// Steps a robot must be blocked before it asks the neighbour in its way to give way.
const YIELD_AFTER_STEPS: u32 = 2;
/// Steps a request to give way stays in force.
const REQUEST_STEPS: usize = 6;
/// A robot giving way pays this much per mm its rest pose lies inside the clearance below.
const YIELD_WEIGHT_S_PER_MM: f64 = 0.5;
/// Clearance from the requesting robot's wished-for pose a robot giving way aims for, mm.
const YIELD_CLEARANCE_MM: f64 = 3.0;
/// Largest right-of-way head start a variant gives a robot, in steps blocked.
const VARIANT_BLOCKED_STEPS: u32 = 4;

/// One candidate step.
struct Candidate {
    first: Units,
    level: [i32; 2],
    score: f64,
}

impl Sim<'_> {
    /// Seconds to the goal from `q`: the navigation field's value if the robot has one, else
    /// the greedy estimate.
    pub(super) fn phi(&self, i: usize, q: Units) -> f64 {
        let g = self.greedy_phi(i, q);
        match &self.field[i] {
            Some((f, _)) => f
                .value(deg(q, self.p.unit_deg))
                .map_or(1.0e3 + g, |v| v + FIELD_TIE_BREAK * g),
            None => g,
        }
    }

    /// Seconds to the goal from `q` at full speed, both axes at once, ignoring obstacles.
    fn greedy_phi(&self, i: usize, q: Units) -> f64 {
        let u = self.p.unit_deg;
        let g = self.goal[i];
        (g[1] - q[1]).abs() as f64 * u / self.p.speed_deg_s[1]
            + self.alpha_weight(i) * (g[0] - q[0]).abs() as f64 * u / self.p.speed_deg_s[0]
    }

    fn alpha_weight(&self, i: usize) -> f64 {
        if self.inp.exact_alpha[i] {
            1.0
        } else {
            FREE_ALPHA_WEIGHT
        }
    }

    /// The rest of the current commitment: brake one level per step.
    pub(super) fn brake(&self, i: usize) -> Commit {
        let next = self.level_of(i).map(|l| l - l.signum());
        Commit::new(
            self.pose[i],
            [
                i64::from(next[0]) * self.p.unit[0],
                i64::from(next[1]) * self.p.unit[1],
            ],
            next,
            self.p.unit,
        )
    }

    /// Velocity level of the previous step per axis (a snap step counts as level 0 after it).
    fn level_of(&self, i: usize) -> [i32; 2] {
        [0, 1].map(|x| {
            let l = self.last[i][x];
            if l % self.p.unit[x] == 0 {
                (l / self.p.unit[x]) as i32
            } else {
                0
            }
        })
    }

    fn brake_inc(&self, i: usize, x: usize) -> i64 {
        let l = self.level_of(i)[x];
        i64::from(l - l.signum()) * self.p.unit[x]
    }

    /// Increments allowed on axis `x` this step (at most one velocity step from the last),
    /// with the level braking continues from; and a snap onto the goal when it is less than
    /// one level's step away (beta always; alpha when its goal is exact).
    fn axis_options(&self, i: usize, x: usize) -> Vec<(i64, i32)> {
        let u = self.p.unit[x];
        let last = self.last[i][x];
        let mut out = Vec::with_capacity(4);
        let l0 = if last % u == 0 {
            (last / u) as i32
        } else {
            last.signum() as i32
        };
        for l in [l0 - 1, l0, l0 + 1] {
            if l.abs() <= self.p.top[x] && (i64::from(l) * u - last).abs() <= u {
                out.push((i64::from(l) * u, l));
            }
        }
        let snaps = x == 1 || self.inp.exact_alpha[i];
        let r = self.goal[i][x] - self.pose[i][x];
        if snaps && r != 0 && r.abs() < u && (r - last).abs() <= u {
            out.push((r, 0));
        }
        out
    }

    fn in_range(&self, q: Units) -> bool {
        let r = &self.inp.ranges;
        r.contains(deg(q, self.p.unit_deg), 1e-9)
    }

    /// Candidate steps within the ranges and the waypoint budget, best first.
    fn candidates(&self, i: usize, t0: u32) -> Vec<Candidate> {
        let oa = self.axis_options(i, 0);
        let ob = self.axis_options(i, 1);
        let mut out = Vec::with_capacity(oa.len() * ob.len());
        for &(ia, la) in &oa {
            for &(ib, lb) in &ob {
                let end = Commit::new(self.pose[i], [ia, ib], [la, lb], self.p.unit).end();
                if !self.in_range(end) {
                    continue;
                }
                let mut changes = 0;
                let mut ok = true;
                for (x, (inc, l)) in [(ia, la), (ib, lb)].into_iter().enumerate() {
                    let change = usize::from(inc != self.last[i][x] && t0 > 0);
                    // Changes still to come: braking one level at a time (a snap step stops
                    // in one), then a snap onto the goal if braking ends short of it.
                    let brake = if inc % self.p.unit[x] != 0 {
                        1
                    } else {
                        l.unsigned_abs() as usize
                    };
                    let snaps = x == 1 || self.inp.exact_alpha[i];
                    let short = snaps && end[x] != self.goal[i][x];
                    let need = self.used[i][x] + change + brake + if short { 2 } else { 0 };
                    ok &= need <= self.inp.budget[i][x] || inc == self.brake_inc(i, x);
                    changes += change;
                }
                // Coming to rest on the goal is worth its waypoints whatever the progress (a
                // last snap is often a fraction of a step).
                let finishing = end[1] == self.goal[i][1]
                    && (!self.inp.exact_alpha[i] || end[0] == self.goal[i][0]);
                let price = if finishing {
                    0.0
                } else {
                    self.p.change_penalty_s * changes as f64
                };
                if ok {
                    out.push(Candidate {
                        first: [ia, ib],
                        level: [la, lb],
                        score: self.phi(i, end) + price,
                    });
                }
            }
        }
        out.sort_by(|a, b| a.score.total_cmp(&b.score));
        out
    }

    /// Is `t` (robot `i`'s candidate) clear of everything around it for ever? If not, what is
    /// in the way: `Some(robot)` or `None` (a fiducial).
    fn conflict(&self, i: usize, t: &Track, t0: u32) -> Result<(), Option<usize>> {
        let inp = self.inp;
        let (u, m) = (self.p.unit_deg, inp.margin_mm);
        let bi = &inp.bodies[i];
        for &f in &inp.neighbours.fiducials[i] {
            if !track_clear_of_disk(bi, t, &inp.fiducials[f], u, m) {
                return Err(None);
            }
        }
        for &j in &inp.neighbours.robots[i] {
            let ok = match self.role[j] {
                Role::Free => tracks_clear(bi, t, &inp.bodies[j], &self.track[j], u, m),
                Role::Fixed => track_clear_of_capsule(bi, t, &self.track[j].start_capsule(), u, m),
                Role::Replayed => self.clear_of_replay(i, t, j, t0),
            };
            if !ok {
                return Err(Some(j));
            }
        }
        Ok(())
    }

    /// Right of way between two robots: the one blocked longer, then the more extended one
    /// (its fibre farther from its axis). A nearly folded robot gives way easily (it turns
    /// its alpha and its arm stays near its own axis); an extended one has few ways out. The
    /// opposite rule leaves about 2.6 % more targets unreached on SDSS-V (BENCHMARKS.md).
    fn priority(&self, i: usize) -> (u32, u64) {
        let b = &self.inp.bodies[i];
        let reach = b
            .cal
            .forward(deg(self.pose[i], self.p.unit_deg))
            .distance(b.centre());
        (self.blocked[i] + self.head_start(i), (reach * 1.0e6) as u64)
    }

    /// Steps blocked a variant of the rules credits robot `i` with, in its right of way and
    /// its turn to decide: 0 to [`VARIANT_BLOCKED_STEPS`] - 1, a fixed reshuffle per variant
    /// (none for variant 0).
    pub(super) fn head_start(&self, i: usize) -> u32 {
        (self.salt(i) * f64::from(VARIANT_BLOCKED_STEPS)) as u32
    }

    /// Robot `i`'s share of the variant, in [0, 1) (0 for variant 0).
    fn salt(&self, i: usize) -> f64 {
        if self.inp.variant == 0 {
            return 0.0;
        }
        // SplitMix64 of the robot and the variant: a fixed, seedless reshuffle.
        let mut z = (i as u64 ^ self.inp.variant.wrapping_mul(0x9E37_79B9_7F4A_7C15))
            .wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Is commitment `t` of robot `i` clear of replayed robot `j`'s whole remaining motion?
    fn clear_of_replay(&self, i: usize, t: &Track, j: usize, t0: u32) -> bool {
        let Some(mj) = &self.inp.preplanned[j] else {
            return true;
        };
        let motion = self.track_motion(t, t0);
        let a = Mover::new(&self.inp.bodies[i], &motion);
        let b = Mover::new(&self.inp.bodies[j], mj);
        let end = motion.end_tick().max(mj.end_tick()).max(t0);
        first_contact(&a, &b, t0, end, self.inp.margin_mm).is_none()
    }

    /// A commitment as a planner motion in phase ticks (holding its start before `t0`).
    fn track_motion(&self, t: &Track, t0: u32) -> Motion {
        let u = self.p.unit_deg;
        let c = &t.commit;
        let mut axes = [
            AxisPath::hold(c.start[0] as f64 * u),
            AxisPath::hold(c.start[1] as f64 * u),
        ];
        for (x, ax) in axes.iter_mut().enumerate() {
            ax.hold_until(t0);
            for k in 0..c.len {
                let p = c.pose_after(k + 1);
                ax.pts
                    .push((t0 + (k as u32 + 1) * self.p.step_ticks, p[x] as f64 * u));
            }
        }
        let [alpha, beta] = axes;
        Motion { alpha, beta }
    }

    /// Choose robot `i`'s step and commitment for the step starting at `t0`.
    pub(super) fn decide(&mut self, i: usize, step: usize, t0: u32) {
        if self.blocked[i] >= BLOCKED_STEPS {
            let stale = self.field[i]
                .as_ref()
                .is_none_or(|(_, built)| step >= built + FIELD_REFRESH_STEPS);
            if stale {
                self.build_field(i, step, t0);
            }
        }
        let mut cands = self.candidates(i, t0);
        let brake = self.brake(i);
        let phi_now = self.phi(i, brake.end());
        // Giving way: move off where a neighbour with right of way wants to go.
        let yielding = self.request[i]
            .filter(|r| self.priority(r.from) > self.priority(i))
            .map(|r| r.wish);
        if let Some(wish) = yielding {
            for c in &mut cands {
                let end = Commit::new(self.pose[i], c.first, c.level, self.p.unit).end();
                let g = self.inp.bodies[i]
                    .capsule(deg(end, self.p.unit_deg))
                    .clearance_to(&wish);
                c.score += YIELD_WEIGHT_S_PER_MM * (YIELD_CLEARANCE_MM - g).max(0.0);
            }
            cands.sort_by(|a, b| a.score.total_cmp(&b.score));
        }
        let (k, t, in_way) = self.first_clear(i, &cands, &brake, t0);
        let progress = cands.get(k).is_some_and(|c| c.score < phi_now - 1e-9);
        let idle = t.commit.len == 0;
        if yielding.is_some() {
            // A robot giving way is not blocked itself.
        } else if (k == 0 && !idle) || progress {
            self.blocked[i] = 0;
        } else {
            self.blocked[i] += 1;
        }
        if let Some(j) = in_way
            && self.blocked[i] >= YIELD_AFTER_STEPS
        {
            self.release_if_resting(j, t0);
            if let Some(best) = cands.first().filter(|_| self.role[j] == Role::Free) {
                let end = Commit::new(self.pose[i], best.first, best.level, self.p.unit).end();
                self.next_request[j] = Some(Request {
                    from: i,
                    wish: self.inp.bodies[i].capsule(deg(end, self.p.unit_deg)),
                    until: step + REQUEST_STEPS,
                });
            }
        }
        self.track[i] = t;
    }

    /// The best candidate that is clear (braking always is): its index (`usize::MAX` if none
    /// was), its track, and what stood in the way of the best one.
    fn first_clear(
        &self,
        i: usize,
        cands: &[Candidate],
        brake: &Commit,
        t0: u32,
    ) -> (usize, Track, Option<usize>) {
        let bi = &self.inp.bodies[i];
        let mut in_way = None;
        for (k, c) in cands.iter().enumerate() {
            let commit = Commit::new(self.pose[i], c.first, c.level, self.p.unit);
            if commit == *brake {
                return (k, self.track[i].clone(), in_way);
            }
            let t = Track::new(bi, commit, self.p.unit_deg);
            let mut cf = self.conflict(i, &t, t0);
            // Setting off from rest only if the robot could keep going for a while.
            let starts = (0..2).any(|x| self.last[i][x] == 0 && c.level[x] != 0);
            if cf.is_ok() && starts {
                let ahead = Commit::held(
                    self.pose[i],
                    c.first,
                    c.level,
                    self.p.unit,
                    MIN_RUN_STEPS - 1,
                );
                if self.in_range(ahead.end()) {
                    cf = self.conflict(i, &Track::new(bi, ahead, self.p.unit_deg), t0);
                }
            }
            match cf {
                Ok(()) => return (k, t, in_way),
                Err(j) if k == 0 => in_way = j,
                Err(_) => {}
            }
        }
        (usize::MAX, self.track[i].clone(), in_way)
    }

    /// A replayed robot whose motion is over rests for ever where it is, so it can join the
    /// simulation there (and give way) without breaking any commitment.
    fn release_if_resting(&mut self, j: usize, t0: u32) {
        let Some(m) = self.inp.preplanned[j].as_ref() else {
            return;
        };
        if self.role[j] != Role::Replayed || m.end_tick() > t0 {
            return;
        }
        let u = self.p.unit_deg;
        let end = m.end();
        self.role[j] = Role::Free;
        self.pose[j] = [
            (end.alpha_deg / u).round() as i64,
            (end.beta_deg / u).round() as i64,
        ];
        self.last[j] = [0, 0];
        self.pts[j] = [m.alpha.pts.clone(), m.beta.pts.clone()];
        self.used[j] = [m.alpha.pts.len() - 1, m.beta.pts.len() - 1];
        self.track[j] = Track::new(&self.inp.bodies[j], Commit::rest(self.pose[j]), u);
        self.done[j] = self.at_goal(j);
    }

    /// (Re)build robot `i`'s navigation field around where its neighbours would come to rest.
    fn build_field(&mut self, i: usize, step: usize, t0: u32) {
        let inp = self.inp;
        let obstacles: Vec<Capsule> = inp.neighbours.robots[i]
            .iter()
            .map(|&j| match (self.role[j], &inp.preplanned[j]) {
                (Role::Replayed, Some(m)) => inp.bodies[j].capsule(m.at(f64::from(t0))),
                _ => self.track[j].end_capsule(),
            })
            .collect();
        // Nothing moved since the last field: it still holds.
        if let Some((f, built)) = self.field[i].as_mut()
            && f.obstacles == obstacles
        {
            *built = step;
            return;
        }
        let disks: Vec<_> = inp.neighbours.fiducials[i]
            .iter()
            .map(|&f| inp.fiducials[f])
            .collect();
        let spec = FieldSpec {
            body: &inp.bodies[i],
            obstacles: &obstacles,
            disks: &disks,
            ranges: &inp.ranges,
            goal_alpha_deg: self.goal[i][0] as f64 * self.p.unit_deg,
            alpha_weight_s_per_deg: self.alpha_weight(i) / self.p.speed_deg_s[0],
            exact_beta_deg: (inp.goal[i].beta_deg < inp.ranges.beta_max_deg - 1e-9)
                .then_some(inp.goal[i].beta_deg),
            speed_deg_s: self.p.speed_deg_s,
            cell_deg: super::field::CELL_DEG,
        };
        self.field[i] = Some((Field::build(&spec), step));
        self.fields_built += 1;
    }
}
