//! One retraction phase as a stepwise simulation: the engine for dense instruments such as
//! SDSS-V, where the priority schedule of [`crate::plan::retract`] (one ramped move per robot with
//! a start delay) leaves cycles of robots waiting for each other.
//!
//! Every robot starts at rest at its start pose; time advances in steps of `T` (25 ms for the
//! default limits). At each step every robot not yet folded picks the velocity of each axis
//! for the step: one velocity level up, the same, or one down (levels one velocity step apart,
//! each held at least `T`, within the acceleration limit), or a last short "snap" step that
//! lands exactly on the goal. It takes the choice whose *commitment* (that step, then braking
//! to rest, [`track`]) is collision-free against every neighbour's commitment and that brings
//! the point where it would come to rest closest to the goal, in seconds at full speed:
//! greedy and bang-bang toward the fold when nothing is in the way, braking in time for
//! obstacles. A robot that stays blocked steers by its navigation field ([`field`]) instead,
//! which leads round its neighbours as they stand.
//!
//! Robots decide one after another within a step, the longest-blocked first, then those with
//! the most left to do: priorities rotate toward robots that are stuck, which claim the space
//! that frees up before their neighbours do. A robot that stays blocked asks the neighbour in
//! its way to give way; that neighbour, if it has lower priority (blocked for less time, or
//! as long but less extended), then prefers moves away from where the blocked robot wants to
//! go. A robot sets off from rest only if it could keep moving for [`MIN_RUN_STEPS`] steps.
//!
//! Why it is collision-free: braking (the rest of the previous commitment) was checked against
//! every neighbour's commitment when either was last chosen, so it is always available, and
//! every new commitment is checked against the commitments in force, continuously in time.
//! Why it fits the firmware: a waypoint is needed only where a velocity changes, each robot
//! has a waypoint budget per axis for the phase, and a choice is refused if the waypoints used
//! plus those needed to brake and snap afterwards would exceed it.
//!
//! Robots still short of their goal at the horizon brake and stop where they are (always
//! safe); the end game ([`endgame`]) then tries to untie them once everything else is at rest.
//! Phase B is the same simulation run from the targets and played backwards by the caller
//! ([`crate::plan::via_fold`]), as SDSS-V's kaiju plans from the folded lattice in reverse.

mod choice;
mod endgame;
mod field;
mod track;

pub(crate) use endgame::{groups_of, resolve, untangle};

use tessera_geometry::{Capsule, JointAngles};

use crate::limits::{MotionLimits, WireGrid};
use crate::motion::collide::{Mover, first_contact};
use crate::motion::{AxisPath, Motion};
use crate::plan::retract::{PhaseInput, PhaseResult};
use field::Field;
use track::{Commit, Track, Units, deg};

/// Derating of the limits, as for the planner's ramps ([`crate::motion`]), so that rounding
/// can never push a step over a limit.
const SPEED_DERATE: f64 = 0.99;
const ACCEL_DERATE: f64 = 0.95;
/// Shortest step, ticks (as the ramps' shortest segment).
const MIN_STEP_TICKS: u32 = 20;
/// At most this many velocity levels per axis (as the ramps).
const MAX_LEVELS: i32 = 12;
/// Steps a robot setting off from rest must be able to keep moving: creeping a step at a time
/// next to a neighbour costs two waypoints per step (SDSS-V: 98.9 % of targets reached with
/// 1 or 2, 99.3 % with 3 to 6; BENCHMARKS.md).
const MIN_RUN_STEPS: usize = 3;
/// Price of a velocity change (a waypoint) in the choice of a step, as a fraction of the
/// progress one step at the lowest velocity level is worth (25 ms at 43 deg/s, 6.3 ms of
/// full-speed time for the default limits). Below 1, so a robot at rest still sets off for
/// a step of progress; high enough that it does not spend waypoints on small gains: turning
/// alpha toward the preferred fold alpha while nothing is in the way (the middle turn does
/// that in one ramp), or creeping a little closer. SDSS-V, seeds 0-15 with 6 runs per locked
/// region (BENCHMARKS.md): a mere tie-break (0.002) leaves 0.22 % of targets unreached, 0.16
/// 0.21 %, 0.3-0.5 0.06-0.12 %, 0.64-0.8 at most 0.03 %; at 1.6 robots hardly set off and
/// plans fail.
const CHANGE_PRICE_STEPS: f64 = 0.7;

/// Step size and velocity levels of the simulation.
#[derive(Debug, Clone, Copy)]
pub(crate) struct SimParams {
    /// Step length, ticks.
    pub(crate) step_ticks: u32,
    /// Highest velocity level per axis (alpha, beta).
    pub(crate) top: [i32; 2],
    /// Angle units moved per step per velocity level, per axis.
    pub(crate) unit: Units,
    /// Degrees per angle unit.
    pub(crate) unit_deg: f64,
    /// Steps simulated before robots still short of their goal give up (and brake).
    pub(crate) horizon_steps: usize,
    /// Full speeds actually reached, deg/s, per axis.
    pub(crate) speed_deg_s: [f64; 2],
    /// What a velocity change costs in a step's score, s ([`CHANGE_PRICE_STEPS`]).
    pub(crate) change_penalty_s: f64,
}

impl SimParams {
    /// Derive the step from the limits: velocity levels one (derated) velocity step apart,
    /// each held for at least the time the acceleration limit needs for that step, and
    /// per-step angles whole wire units.
    pub(crate) fn new(limits: &MotionLimits, grid: &WireGrid, horizon_s: f64) -> Self {
        let axes = [limits.alpha, limits.beta];
        let dv = axes.map(|l| ACCEL_DERATE * l.max_speed_step_deg_s);
        let t_s = (0..2)
            .map(|x| dv[x] / (ACCEL_DERATE * axes[x].max_accel_deg_s2))
            .fold(f64::from(MIN_STEP_TICKS) * grid.tick_s, f64::max);
        let step_ticks = (t_s / grid.tick_s - 1e-9).ceil().max(1.0) as u32;
        let t_s = grid.seconds(step_ticks);
        let unit = dv.map(|v| ((v * t_s / grid.angle_unit_deg).floor() as i64).max(1));
        let level_speed = |x: usize| unit[x] as f64 * grid.angle_unit_deg / t_s;
        let top = [0, 1].map(|x| {
            ((SPEED_DERATE * axes[x].max_speed_deg_s / level_speed(x)).floor() as i32)
                .clamp(1, MAX_LEVELS)
        });
        // One step at the lowest beta level, in seconds at full speed (the unit of a score).
        let slow_step_s = t_s / f64::from(top[1]);
        Self {
            step_ticks,
            top,
            unit,
            unit_deg: grid.angle_unit_deg,
            horizon_steps: (horizon_s / t_s).ceil() as usize,
            speed_deg_s: [0, 1].map(|x| f64::from(top[x]) * level_speed(x)),
            change_penalty_s: CHANGE_PRICE_STEPS * slow_step_s,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Role {
    /// Simulated.
    Free,
    /// Holds its start for the whole phase.
    Fixed,
    /// Follows its pre-planned motion.
    Replayed,
}

/// A request to give way: who asks, where it wants to be, the last step it stands.
#[derive(Debug, Clone, Copy)]
struct Request {
    from: usize,
    wish: Capsule,
    until: usize,
}

struct Sim<'a> {
    inp: &'a PhaseInput<'a>,
    p: SimParams,
    role: Vec<Role>,
    pose: Vec<Units>,
    /// Increment of the previous step.
    last: Vec<Units>,
    /// Commitment in force (from the start of the current step).
    track: Vec<Track>,
    goal: Vec<Units>,
    done: Vec<bool>,
    /// Steps in a row without progress.
    blocked: Vec<u32>,
    /// Navigation field and the step it was built at.
    field: Vec<Option<(Field, usize)>>,
    /// Waypoints used per axis.
    used: Vec<[usize; 2]>,
    /// Points of the motion so far, per axis.
    pts: Vec<[Vec<(u32, f64)>; 2]>,
    fields_built: usize,
    /// Requests to give way in force this step.
    request: Vec<Option<Request>>,
    /// Requests made this step, in force from the next.
    next_request: Vec<Option<Request>>,
}

/// Run one phase, then the end game for the robots left short of their goal.
pub(crate) fn run(inp: &PhaseInput<'_>, p: &SimParams) -> PhaseResult {
    let mut sim = Sim::new(inp, *p);
    sim.simulate();
    let mut r = sim.finish();
    resolve(inp, &mut r);
    r
}

impl<'a> Sim<'a> {
    fn new(inp: &'a PhaseInput<'a>, p: SimParams) -> Self {
        let n = inp.start.len();
        let u = p.unit_deg;
        let to_units = |j: JointAngles| {
            [
                (j.alpha_deg / u).round() as i64,
                (j.beta_deg / u).round() as i64,
            ]
        };
        let role: Vec<Role> = (0..n)
            .map(|i| {
                if inp.fixed[i] {
                    Role::Fixed
                } else if inp.preplanned[i].is_some() {
                    Role::Replayed
                } else {
                    Role::Free
                }
            })
            .collect();
        let pose: Vec<Units> = inp.start.iter().map(|&j| to_units(j)).collect();
        let track = (0..n)
            .map(|i| Track::new(&inp.bodies[i], Commit::rest(pose[i]), u))
            .collect();
        let mut sim = Self {
            inp,
            p,
            role,
            pose,
            last: vec![[0; 2]; n],
            track,
            goal: inp.goal.iter().map(|&j| to_units(j)).collect(),
            done: vec![false; n],
            blocked: vec![0; n],
            field: vec![None; n],
            used: vec![[0; 2]; n],
            pts: inp
                .start
                .iter()
                .map(|j| [vec![(0, j.alpha_deg)], vec![(0, j.beta_deg)]])
                .collect(),
            fields_built: 0,
            request: vec![None; n],
            next_request: vec![None; n],
        };
        sim.release_conflicting_replays();
        for i in 0..n {
            sim.done[i] = sim.role[i] != Role::Free || sim.at_goal(i);
        }
        sim
    }

    /// A replayed robot whose motion would pass through a simulated robot's start pose is
    /// simulated too (the simulated robot might rest there), until no such robot is left.
    fn release_conflicting_replays(&mut self) {
        let inp = self.inp;
        loop {
            let mut changed = false;
            for i in 0..self.role.len() {
                if self.role[i] != Role::Free {
                    continue;
                }
                let rest = Motion::hold(deg(self.pose[i], self.p.unit_deg));
                let a = Mover::new(&inp.bodies[i], &rest);
                for &j in &inp.neighbours.robots[i] {
                    let Some(m) = inp.preplanned[j]
                        .as_ref()
                        .filter(|_| self.role[j] == Role::Replayed)
                    else {
                        continue;
                    };
                    let b = Mover::new(&inp.bodies[j], m);
                    if first_contact(&a, &b, 0, m.end_tick(), inp.margin_mm).is_some() {
                        self.role[j] = Role::Free;
                        changed = true;
                    }
                }
            }
            if !changed {
                break;
            }
        }
    }

    fn at_goal(&self, i: usize) -> bool {
        self.last[i] == [0, 0]
            && self.pose[i][1] == self.goal[i][1]
            && (!self.inp.exact_alpha[i] || self.pose[i][0] == self.goal[i][0])
    }

    fn simulate(&mut self) {
        let n = self.role.len();
        let mut step = 0usize;
        loop {
            let braking_only = step >= self.p.horizon_steps;
            for i in 0..n {
                if let Some(r) = self.next_request[i].take() {
                    self.request[i] = Some(r);
                }
                if self.request[i].is_some_and(|r| step > r.until) {
                    self.request[i] = None;
                }
            }
            let active: Vec<usize> = (0..n)
                .filter(|&i| {
                    self.role[i] == Role::Free && (!self.done[i] || self.request[i].is_some())
                })
                .collect();
            let moving = (0..n).any(|i| self.last[i] != [0, 0]);
            if (active.is_empty() || braking_only) && !moving {
                break;
            }
            let t0 = step as u32 * self.p.step_ticks;
            for i in 0..n {
                if self.role[i] == Role::Free && self.last[i] != [0, 0] {
                    let c = self.brake(i);
                    self.track[i] = Track::new(&self.inp.bodies[i], c, self.p.unit_deg);
                }
            }
            if !braking_only {
                let mut order: Vec<(u32, f64, usize)> = active
                    .iter()
                    .map(|&i| {
                        let blocked = self.blocked[i] + self.head_start(i);
                        (blocked, self.phi(i, self.pose[i]), i)
                    })
                    .collect();
                order.sort_by(|a, b| b.0.cmp(&a.0).then(b.1.total_cmp(&a.1)).then(a.2.cmp(&b.2)));
                for &(_, _, i) in &order {
                    self.decide(i, step, t0);
                }
            }
            self.apply(t0);
            step += 1;
        }
    }

    /// Execute the current step of every simulated robot's commitment.
    fn apply(&mut self, t0: u32) {
        for i in 0..self.role.len() {
            if self.role[i] != Role::Free {
                continue;
            }
            let c = &self.track[i].commit;
            let inc = if c.len > 0 { c.incs[0] } else { [0, 0] };
            for (x, &v) in inc.iter().enumerate() {
                // A velocity change is a waypoint (at t = 0 the start angle is the point).
                if v != self.last[i][x] && t0 > 0 {
                    let a = self.pose[i][x] as f64 * self.p.unit_deg;
                    self.pts[i][x].push((t0, a));
                    self.used[i][x] += 1;
                }
            }
            self.pose[i][0] += inc[0];
            self.pose[i][1] += inc[1];
            self.last[i] = inc;
            if inc != [0, 0] {
                self.done[i] = false;
            } else if !self.done[i] && self.at_goal(i) {
                self.done[i] = true;
                self.field[i] = None;
                self.blocked[i] = 0;
            }
        }
    }

    fn finish(self) -> PhaseResult {
        let n = self.role.len();
        let mut motions = Vec::with_capacity(n);
        let mut failed = vec![false; n];
        for (i, [a, b]) in self.pts.into_iter().enumerate() {
            motions.push(match self.role[i] {
                Role::Fixed => Motion::hold(self.inp.start[i]),
                Role::Replayed => self.inp.preplanned[i]
                    .clone()
                    .unwrap_or_else(|| Motion::hold(self.inp.start[i])),
                Role::Free => {
                    failed[i] = !self.done[i];
                    let mut m = Motion {
                        alpha: AxisPath { pts: a },
                        beta: AxisPath { pts: b },
                    };
                    m.alpha.simplify();
                    m.beta.simplify();
                    m
                }
            });
        }
        PhaseResult {
            untangled: vec![false; n],
            motions,
            failed,
            stars: self.fields_built,
        }
    }
}
