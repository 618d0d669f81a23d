//! One retraction phase: move every robot from a collision-free start to its fold, in
//! priority order, choosing for each robot a route and the earliest start delay that is
//! collision-free against everything already scheduled.
//!
//! Rules that make the result collision-free by construction (then checked by the verifier):
//!
//! 1. A robot may be scheduled only on a route that never touches the *start* pose of any
//!    robot not yet scheduled ("its blockers"): unscheduled robots are, for all the planner
//!    knows, standing still at their starts, and when they are scheduled later their start
//!    rest is then already known to be clear of everyone scheduled before.
//! 2. Its delay is the smallest multiple of the delay step at which its whole motion (rest,
//!    move, rest at the fold) is clear of every scheduled neighbour's whole motion.
//! 3. Robots that block many others go first (they free the most routes); ties by larger
//!    fibre radius (the most intrusive), then index.
//! 4. When no robot is ready (a cycle of mutual blocking), a robot and its blockers are
//!    scheduled together (a "star"): for each delay of the robot, each blocker searches its
//!    own delay against the robot's motion. A robot that cannot be scheduled at all stays
//!    where it is and becomes a fixed obstacle.

use std::collections::BinaryHeap;

use tessera_geometry::{Disk, JointAngles, JointRanges, Neighbours};

use crate::limits::{MotionLimits, WireGrid};
use crate::motion::collide::{Body, Mover, first_contact, first_contact_disk, first_contact_fixed};
use crate::motion::{Motion, Route, build_move};

/// Everything a phase needs.
#[derive(Clone)]
pub(crate) struct PhaseInput<'a> {
    pub(crate) bodies: &'a [Body],
    pub(crate) neighbours: &'a Neighbours,
    pub(crate) fiducials: &'a [Disk],
    pub(crate) start: Vec<JointAngles>,
    pub(crate) goal: Vec<JointAngles>,
    /// Robots that never move in this phase (disabled, or frozen earlier).
    pub(crate) fixed: Vec<bool>,
    pub(crate) limits: MotionLimits,
    pub(crate) grid: WireGrid,
    pub(crate) margin_mm: f64,
    pub(crate) delay_step_ticks: u32,
    pub(crate) max_delay_ticks: u32,
    /// Robots whose motion is already decided (kept from an earlier run of the same phase).
    pub(crate) preplanned: Vec<Option<Motion>>,
    /// Other acceptable goals per robot, tried only when the robot is stuck.
    pub(crate) escapes: Vec<Vec<JointAngles>>,
    /// Deadlock effort `e`: `e` star centres per deadlock, `3 e` options and delays per member.
    pub(crate) effort: usize,
    /// Joint ranges (the simulation keeps every commitment inside them).
    pub(crate) ranges: JointRanges,
    /// Robots whose goal alpha must be met exactly; for the others (simulation only) the goal
    /// alpha is a preference and any fold alpha will do.
    pub(crate) exact_alpha: Vec<bool>,
    /// Waypoints per axis (alpha, beta) each robot may use in this phase (simulation only;
    /// the schedule's single ramps always fit).
    pub(crate) budget: Vec<[usize; 2]>,
    /// Robots whose pre-planned motion ends in end-game legs (simulation only).
    pub(crate) untangled: Vec<bool>,
    /// Simulation only: 0 for the plain rules; any other value reshuffles the order in which
    /// robots decide and breaks right-of-way ties differently (a re-try of a region that
    /// stayed locked explores another outcome of the same rules).
    pub(crate) variant: u64,
}

/// What a phase produced.
pub(crate) struct PhaseResult {
    /// Motion of every robot (hold for fixed and failed ones).
    pub(crate) motions: Vec<Motion>,
    /// Robots that could not reach their goal and stayed at their start.
    pub(crate) failed: Vec<bool>,
    /// Robots scheduled through deadlock resolution.
    pub(crate) stars: usize,
    /// Robots whose motion ends in end-game legs planned against their neighbours' final
    /// poses (simulation only): a re-plan that moves a neighbour must re-plan them too.
    pub(crate) untangled: Vec<bool>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    Waiting,
    Queued,
    Planned,
    Failed,
}

struct Opt {
    motion: Motion,
    blockers: Vec<usize>,
    valid: bool,
}

struct Phase<'a> {
    inp: &'a PhaseInput<'a>,
    state: Vec<State>,
    opts: Vec<Vec<Opt>>,
    motions: Vec<Motion>,
    /// For each robot, robots that list it as a blocker.
    dependents: Vec<Vec<usize>>,
    key: Vec<(usize, u64)>,
    heap: BinaryHeap<(usize, u64, std::cmp::Reverse<usize>)>,
    stars: usize,
    /// 0: first route only, 1: all routes to the goal, 2: escape goals too.
    escaped: Vec<u8>,
    /// Robots already un-scheduled once by a bump.
    bumped: Vec<bool>,
}

/// Start delays tried, in ticks: every step up to 8 steps, then growing by a quarter each
/// time up to the maximum, so a robot with no slot costs ~20 checks rather than ~80.
fn delays(step: u32, max: u32) -> impl Iterator<Item = u32> {
    let mut d = 0u32;
    let mut k = 0u32;
    std::iter::from_fn(move || {
        if d > max {
            return None;
        }
        let out = d;
        k += 1;
        d = if k <= 8 {
            d + step
        } else {
            (d + (d / 4).max(step)).div_ceil(step) * step
        };
        Some(out)
    })
}

const ROUTES: [Route; 3] = [Route::Together, Route::BetaFirst, Route::AlphaFirst];

pub(crate) fn run(inp: &PhaseInput<'_>) -> PhaseResult {
    let n = inp.bodies.len();
    let mut ph = Phase {
        inp,
        state: vec![State::Waiting; n],
        opts: Vec::with_capacity(n),
        motions: inp.start.iter().map(|&p| Motion::hold(p)).collect(),
        dependents: vec![Vec::new(); n],
        key: vec![(0, 0); n],
        heap: BinaryHeap::new(),
        stars: 0,
        escaped: vec![0; n],
        bumped: vec![false; n],
    };
    for i in 0..n {
        let o = if inp.fixed[i] || inp.preplanned[i].is_some() {
            Vec::new()
        } else {
            ph.options(i, inp.goal[i], &ROUTES[..1])
        };
        ph.opts.push(o);
    }
    for i in 0..n {
        if ph.opts[i]
            .first()
            .is_some_and(|o| !o.valid || !o.blockers.is_empty())
        {
            let extra = ph.options(i, inp.goal[i], &ROUTES[1..]);
            ph.opts[i].extend(extra);
            ph.escaped[i] = 1;
        }
        for o in &ph.opts[i] {
            for &b in &o.blockers {
                if !ph.dependents[b].contains(&i) {
                    ph.dependents[b].push(i);
                }
            }
        }
    }
    for i in 0..n {
        let radius = inp.bodies[i]
            .cal
            .forward(inp.start[i])
            .distance(inp.bodies[i].centre());
        ph.key[i] = (ph.dependents[i].len(), (radius * 1e6) as u64);
        if let Some(m) = &inp.preplanned[i] {
            ph.motions[i] = m.clone();
            ph.state[i] = State::Planned;
        } else if inp.fixed[i] || ph.opts[i].iter().any(|o| o.motion.is_still()) {
            ph.state[i] = State::Planned;
        }
    }
    for i in 0..n {
        if ph.state[i] == State::Waiting {
            if !ph.widen_until_valid(i) {
                ph.fail(i);
            } else {
                ph.enqueue_if_ready(i);
            }
        }
    }
    ph.drain();
    PhaseResult {
        untangled: vec![false; n],
        failed: ph.state.iter().map(|s| *s == State::Failed).collect(),
        motions: ph.motions,
        stars: ph.stars,
    }
}

impl Phase<'_> {
    /// Route options of robot `i` toward `to` along `routes`, with their blockers.
    fn options(&self, i: usize, to: JointAngles, routes: &[Route]) -> Vec<Opt> {
        let inp = self.inp;
        let from = inp.start[i];
        if (from.alpha_deg - to.alpha_deg).abs() < 1e-12
            && (from.beta_deg - to.beta_deg).abs() < 1e-12
        {
            return vec![Opt {
                motion: Motion::hold(from),
                blockers: Vec::new(),
                valid: true,
            }];
        }
        let mut out: Vec<Opt> = Vec::with_capacity(3);
        for &r in routes {
            let motion = build_move(from, to, r, &inp.limits, &inp.grid);
            if out.iter().any(|o| o.motion == motion) {
                continue;
            }
            let mover = Mover::new(&inp.bodies[i], &motion);
            let end = motion.end_tick();
            let mut valid = inp.neighbours.fiducials[i].iter().all(|&f| {
                first_contact_disk(&mover, &inp.fiducials[f], 0, end, inp.margin_mm).is_none()
            });
            let mut blockers = Vec::new();
            for &j in &inp.neighbours.robots[i] {
                if !valid {
                    break;
                }
                let cap = inp.bodies[j].capsule(inp.start[j]);
                if first_contact_fixed(&mover, &cap, 0, end, inp.margin_mm).is_some() {
                    if inp.fixed[j] {
                        valid = false;
                    } else {
                        blockers.push(j);
                    }
                }
            }
            out.push(Opt {
                motion,
                blockers,
                valid,
            });
        }
        out
    }

    /// Widen robot `i`'s options one level: first the other routes to its goal, then every
    /// route to each escape goal. Returns whether anything was added.
    fn add_escapes(&mut self, i: usize) -> bool {
        let mut extra = Vec::new();
        match self.escaped[i] {
            0 => {
                self.escaped[i] = 1;
                extra = self.options(i, self.inp.goal[i], &ROUTES[1..]);
                if extra.is_empty() {
                    return self.add_escapes(i);
                }
            }
            1 => {
                self.escaped[i] = 2;
                for &g in &self.inp.escapes[i] {
                    // Beta-first to an escape fold sweeps the same region as beta-first to the
                    // goal (fold in place, then turn folded), so only the other two routes.
                    extra.extend(self.options(i, g, &[Route::Together, Route::AlphaFirst]));
                }
                if extra.is_empty() {
                    return false;
                }
            }
            _ => return false,
        }
        for o in &extra {
            for &b in &o.blockers {
                if !self.dependents[b].contains(&i) {
                    self.dependents[b].push(i);
                }
            }
        }
        for o in &mut extra {
            if o.blockers.iter().any(|&b| self.state[b] == State::Failed) {
                o.valid = false;
            }
        }
        self.opts[i].extend(extra);
        true
    }

    /// Widen until some option is valid; false if none ever is.
    fn widen_until_valid(&mut self, i: usize) -> bool {
        while !self.opts[i].iter().any(|o| o.valid) {
            if !self.add_escapes(i) {
                return false;
            }
        }
        true
    }

    fn ready_options(&self, i: usize) -> Vec<usize> {
        (0..self.opts[i].len())
            .filter(|&k| {
                let o = &self.opts[i][k];
                o.valid && o.blockers.iter().all(|&b| self.state[b] == State::Planned)
            })
            .collect()
    }

    fn enqueue_if_ready(&mut self, i: usize) {
        if self.state[i] == State::Waiting && !self.ready_options(i).is_empty() {
            self.state[i] = State::Queued;
            let (a, b) = self.key[i];
            self.heap.push((a, b, std::cmp::Reverse(i)));
        }
    }

    fn drain(&mut self) {
        loop {
            while let Some((_, _, std::cmp::Reverse(i))) = self.heap.pop() {
                if self.state[i] != State::Queued {
                    continue;
                }
                if self.ready_options(i).is_empty() {
                    // A blocker was un-scheduled by a bump since it was queued.
                    self.state[i] = State::Waiting;
                    continue;
                }
                match self.schedule_alone(i) {
                    Some(m) => self.commit(i, m),
                    None => {
                        // Out of delays on every ready route: widen the options, then try to
                        // go before the one scheduled neighbour in the way.
                        self.state[i] = State::Waiting;
                        if self.add_escapes(i) {
                            self.enqueue_if_ready(i);
                        } else if !self.bump(i) {
                            self.fail(i);
                        }
                    }
                }
            }
            if !self.resolve_deadlock() {
                break;
            }
        }
    }

    fn commit(&mut self, i: usize, m: Motion) {
        self.motions[i] = m;
        self.state[i] = State::Planned;
        for d in self.dependents[i].clone() {
            self.enqueue_if_ready(d);
        }
    }

    /// Robot `i` stays at its start for good: routes through its start become invalid.
    fn fail(&mut self, i: usize) {
        self.state[i] = State::Failed;
        self.motions[i] = Motion::hold(self.inp.start[i]);
        let mut cascade = Vec::new();
        for d in self.dependents[i].clone() {
            for o in &mut self.opts[d] {
                if o.blockers.contains(&i) {
                    o.valid = false;
                }
            }
            if matches!(self.state[d], State::Waiting | State::Queued)
                && self.opts[d].iter().all(|o| !o.valid)
            {
                cascade.push(d);
            }
        }
        for d in cascade {
            if self.state[d] == State::Failed {
                continue;
            }
            if self.widen_until_valid(d) {
                self.enqueue_if_ready(d);
            } else {
                self.fail(d);
            }
        }
    }

    /// Is `m` (for robot `i`) clear of every planned neighbour, ignoring `skip`?
    fn clear_of_planned(&self, i: usize, m: &Motion, skip: Option<usize>) -> bool {
        let inp = self.inp;
        let a = Mover::new(&inp.bodies[i], m);
        inp.neighbours.robots[i].iter().all(|&j| {
            if Some(j) == skip || self.state[j] != State::Planned {
                return true;
            }
            let b = Mover::new(&inp.bodies[j], &self.motions[j]);
            let end = m.end_tick().max(self.motions[j].end_tick());
            first_contact(&a, &b, 0, end, inp.margin_mm).is_none()
        })
    }

    /// Earliest-finishing (option, delay) for `i` against planned neighbours.
    fn schedule_alone(&self, i: usize) -> Option<Motion> {
        let mut best: Option<Motion> = None;
        for k in self.ready_options(i) {
            let base = &self.opts[i][k].motion;
            for d in delays(self.inp.delay_step_ticks, self.inp.max_delay_ticks) {
                if best
                    .as_ref()
                    .is_some_and(|b| b.end_tick() <= base.end_tick() + d)
                {
                    break;
                }
                let m = base.delayed(d);
                if self.clear_of_planned(i, &m, None) {
                    best = Some(m);
                    break;
                }
            }
            if best
                .as_ref()
                .is_some_and(|b| b.end_tick() == base.end_tick())
            {
                break;
            }
        }
        best
    }

    /// Robot `i` found no delay. If on some option exactly one scheduled neighbour `j` is in the
    /// way at every delay tried first, un-schedule `j` (once per robot), schedule `i` before it
    /// (alone, or with `j` as a star if `i`'s route crosses `j`'s start), and let `j` be
    /// scheduled again around `i`. Everything re-scheduled is checked against everything
    /// scheduled, so the invariants hold.
    fn bump(&mut self, i: usize) -> bool {
        let inp = self.inp;
        for k in self.ready_options(i) {
            let m = &self.opts[i][k].motion;
            let a = Mover::new(&inp.bodies[i], m);
            let in_way: Vec<usize> = inp.neighbours.robots[i]
                .iter()
                .copied()
                .filter(|&j| {
                    self.state[j] == State::Planned
                        && !inp.fixed[j]
                        && inp.preplanned[j].is_none()
                        && !self.bumped[j]
                })
                .filter(|&j| {
                    let b = Mover::new(&inp.bodies[j], &self.motions[j]);
                    first_contact(
                        &a,
                        &b,
                        0,
                        m.end_tick().max(self.motions[j].end_tick()),
                        inp.margin_mm,
                    )
                    .is_some()
                })
                .collect();
            let [j] = in_way[..] else { continue };
            let old = std::mem::replace(&mut self.motions[j], Motion::hold(inp.start[j]));
            self.state[j] = State::Waiting;
            let alone = if self.ready_options(i).is_empty() {
                None
            } else {
                self.schedule_alone(i)
            };
            if let Some(mi) = alone {
                self.bumped[j] = true;
                self.commit(i, mi);
                self.enqueue_if_ready(j);
                return true;
            }
            if let Some(plan) = self.star(i) {
                self.bumped[j] = true;
                self.stars += plan.len();
                for (r, mr) in plan {
                    self.motions[r] = mr;
                    self.state[r] = State::Planned;
                }
                for d in self.dependents[i]
                    .clone()
                    .into_iter()
                    .chain(self.dependents[j].clone())
                {
                    self.enqueue_if_ready(d);
                }
                self.enqueue_if_ready(j);
                return true;
            }
            self.motions[j] = old;
            self.state[j] = State::Planned;
        }
        false
    }

    /// Schedule one blocked robot together with its blockers. Returns whether anything changed.
    fn resolve_deadlock(&mut self) -> bool {
        let mut waiting: Vec<usize> = (0..self.state.len())
            .filter(|&i| self.state[i] == State::Waiting)
            .collect();
        if waiting.is_empty() {
            return false;
        }
        waiting.sort_by_key(|&i| std::cmp::Reverse(self.key[i]));
        let mut escaped = false;
        for &i in &waiting {
            escaped |= self.add_escapes(i);
        }
        if escaped {
            let before = self.heap.len();
            for &i in &waiting {
                self.enqueue_if_ready(i);
            }
            if self.heap.len() > before {
                return true;
            }
        }
        for &i in waiting.iter().take(self.inp.effort) {
            if let Some(plan) = self.star(i) {
                self.stars += plan.len();
                for (r, m) in plan {
                    self.motions[r] = m;
                    self.state[r] = State::Planned;
                }
                for &r in &waiting {
                    self.enqueue_if_ready(r);
                }
                return true;
            }
        }
        // No star works: the least-blocking waiting robot stays put.
        if let Some(&i) = waiting.iter().min_by_key(|&&i| self.key[i]) {
            self.fail(i);
            for &r in &waiting {
                self.enqueue_if_ready(r);
            }
            return true;
        }
        false
    }

    /// Try robot `i` with each of its options whose blockers can each go once `i` is placed.
    fn star(&self, i: usize) -> Option<Vec<(usize, Motion)>> {
        let inp = self.inp;
        for o in self.opts[i]
            .iter()
            .filter(|o| o.valid)
            .take(3 * self.inp.effort)
        {
            let blockers: Vec<usize> = o
                .blockers
                .iter()
                .copied()
                .filter(|&b| self.state[b] != State::Planned)
                .collect();
            if blockers.len() > 2 {
                continue;
            }
            // Each blocker needs an option whose unplanned blockers are only `i` or fellow blockers.
            let group: Vec<usize> = blockers.iter().copied().chain([i]).collect();
            for d in delays(inp.delay_step_ticks, inp.max_delay_ticks).take(3 * inp.effort) {
                let mi = o.motion.delayed(d);
                if self.clear_of_planned(i, &mi, None)
                    && let Some(rest) = self.place_blockers(i, &mi, &blockers, &group)
                {
                    let mut v = vec![(i, mi)];
                    v.extend(rest);
                    return Some(v);
                }
            }
        }
        None
    }

    fn place_blockers(
        &self,
        i: usize,
        mi: &Motion,
        blockers: &[usize],
        group: &[usize],
    ) -> Option<Vec<(usize, Motion)>> {
        let inp = self.inp;
        let mut placed: Vec<(usize, Motion)> = vec![(i, mi.clone())];
        for &b in blockers {
            let mut found = None;
            'opts: for ob in self.opts[b]
                .iter()
                .filter(|ob| ob.valid)
                .take(3 * self.inp.effort)
            {
                if !ob
                    .blockers
                    .iter()
                    .all(|&x| self.state[x] == State::Planned || group.contains(&x))
                {
                    continue;
                }
                for d in delays(inp.delay_step_ticks, inp.max_delay_ticks).take(3 * inp.effort) {
                    let mb = ob.motion.delayed(d);
                    let a = Mover::new(&inp.bodies[b], &mb);
                    let clear_group = placed.iter().all(|(r, m)| {
                        let other = Mover::new(&inp.bodies[*r], m);
                        first_contact(
                            &a,
                            &other,
                            0,
                            mb.end_tick().max(m.end_tick()),
                            inp.margin_mm,
                        )
                        .is_none()
                    });
                    if clear_group && self.clear_of_planned(b, &mb, None) {
                        found = Some(mb);
                        break 'opts;
                    }
                }
            }
            placed.push((b, found?));
        }
        // Placed earlier members must also be clear of later members' start rests: covered,
        // because each later member's whole motion (including its rest) was checked above.
        placed.remove(0);
        Some(placed)
    }
}
