//! The end game of a simulated phase: a few robots that stay locked together (a pair whose
//! arms each block the other's fold, or a "pinwheel" of three) are solved by search once
//! everything around them is at rest.
//!
//! The robots move one at a time, each move one ramped leg ([`build_move`], a handful of
//! waypoints) checked continuously against every neighbour standing still. A robot that can
//! fold (at its preferred alpha or any of the escape alphas, along any of the three routes)
//! does so at once; when none can, the search tries moving one robot aside first (alpha
//! turned, beta backed out; a folded neighbour, a "helper", may turn its alpha out of the
//! way) and recurses, up to [`MAX_ASIDE_MOVES`] moves aside, within a bounded number of
//! nodes. A robot that no single leg takes to a fold follows its navigation field instead
//! (built around everything standing where it stands, [`super::field`]): up to
//! `MAX_PATH_LEGS` ([`route`]) legs, each to the farthest point down the field that a clear leg reaches
//! (ramped, or a slow straight line in joint space that keeps to a narrow corridor). Late
//! moves to targets ([`crate::plan::late`]) use the same search with the target as an exact goal.

use std::cell::RefCell;
use std::collections::HashMap;

use crate::motion::collide::{Mover, first_contact, first_contact_disk, first_contact_fixed};
use crate::motion::{AxisPath, Motion, Route, build_move};
use crate::plan::retract::{PhaseInput, PhaseResult};
use tessera_geometry::{JointAngles, Neighbours};

/// Moves aside the search may make before every robot of the cluster has folded.
const MAX_ASIDE_MOVES: usize = 2;
/// Search nodes per cluster (bounds the time on a cluster that has no solution).
const MAX_NODES: usize = 60;
/// Rest between two legs, ticks: stopping and starting are separate velocity steps.
pub(crate) const LEG_PAUSE_TICKS: u32 = 60;
/// Alpha turns of a move aside, deg.
const ASIDE_ALPHA_DEG: [f64; 6] = [30.0, -30.0, 60.0, -60.0, 100.0, -100.0];
/// Beta back-outs of a move aside, deg.
const ASIDE_BETA_DEG: [f64; 2] = [-30.0, -60.0];
/// Escape fold alphas tried around the current and the preferred alpha, deg.
const FOLD_ALPHA_STEP_DEG: f64 = 15.0;
const FOLD_ALPHA_STEPS: i32 = 6;
const ROUTES: [Route; 3] = [Route::Together, Route::BetaFirst, Route::AlphaFirst];

/// A route's memo key: the robot, its pose and where its neighbours stand.
type RouteKey = (usize, [u64; 2], Vec<[u64; 2]>);

mod route;
/// A leg's memo key (see [`Search::leg_key`]).
type LegKey = (usize, [u64; 2], [u64; 2], u8, Vec<[u64; 2]>);

struct Search<'a> {
    inp: &'a PhaseInput<'a>,
    /// Robots that may move: the locked robots first, then folded neighbours that may turn.
    cluster: &'a [usize],
    /// Locked robots (the first `locked` of `cluster`); the others are folded helpers.
    locked: usize,
    /// Pose of every robot while the cluster moves (cluster entries are overwritten by the
    /// search state).
    poses: Vec<JointAngles>,
    nodes: usize,
    /// Legs already checked.
    seen: RefCell<HashMap<LegKey, bool>>,
    /// Field routes already followed (or found missing).
    routes: HashMap<RouteKey, Option<Vec<JointAngles>>>,
}

/// Motions for the `locked` robots and any of the `helpers` (folded neighbours that may turn
/// their alpha out of the way and stay folded) that move: each robot's motion in `motions`
/// (all at rest by `start_tick`, at `poses`), extended by the legs found; `None` if the
/// search finds no order of moves within the waypoint budgets.
pub(crate) fn untangle(
    inp: &PhaseInput<'_>,
    locked: &[usize],
    helpers: &[usize],
    motions: &[Motion],
    start_tick: u32,
) -> Option<Vec<(usize, Motion)>> {
    let poses: Vec<JointAngles> = motions.iter().map(Motion::end).collect();
    let in_way = blockers(inp, locked, &poses);
    let cluster: Vec<usize> = locked
        .iter()
        .chain(helpers.iter().filter(|h| in_way.contains(h)))
        .copied()
        .collect();
    let mut s = Search {
        inp,
        cluster: &cluster,
        locked: locked.len(),
        poses,
        nodes: 0,
        seen: RefCell::new(HashMap::new()),
        routes: HashMap::new(),
    };
    let mut folded: Vec<bool> = (0..cluster.len()).map(|k| k >= locked.len()).collect();
    let mut legs = Vec::new();
    if !s.search(&mut folded, &mut legs, 0) {
        return None;
    }
    assemble(inp, &cluster, motions, start_tick, &legs)
}

/// Robots standing in the way of some fold leg of a `locked` robot.
fn blockers(inp: &PhaseInput<'_>, locked: &[usize], poses: &[JointAngles]) -> Vec<usize> {
    let probe = Search {
        inp,
        cluster: locked,
        locked: locked.len(),
        poses: poses.to_vec(),
        nodes: 0,
        seen: RefCell::new(HashMap::new()),
        routes: HashMap::new(),
    };
    let mut out = Vec::new();
    for k in 0..locked.len() {
        let r = locked[k];
        for to in probe.folds(k) {
            for route in ROUTES {
                if poses[r] == to || !inp.ranges.contains(to, 1e-9) {
                    continue;
                }
                let m = build_move(poses[r], to, route, &inp.limits, &inp.grid);
                let mover = Mover::new(&inp.bodies[r], &m);
                let end = m.end_tick();
                let first = inp.neighbours.robots[r]
                    .iter()
                    .copied()
                    .filter(|j| !locked.contains(j))
                    .find(|&j| {
                        let cap = inp.bodies[j].capsule(poses[j]);
                        first_contact_fixed(&mover, &cap, 0, end, inp.margin_mm).is_some()
                    });
                if let Some(j) = first
                    && !out.contains(&j)
                {
                    out.push(j);
                }
            }
        }
    }
    out
}

impl Search<'_> {
    /// A leg of cluster robot `k` to `to` along `route`, if it is clear of everything standing
    /// still.
    fn leg(&self, k: usize, to: JointAngles, route: Route) -> Option<Motion> {
        let inp = self.inp;
        let r = self.cluster[k];
        let from = self.poses[r];
        let range = &inp.ranges;
        if !range.contains(to, 1e-9) || from == to {
            return None;
        }
        // The search meets the same leg from the same neighbourhood again and again.
        let key = self.leg_key(k, to, route);
        if let Some(&ok) = self.seen.borrow().get(&key) {
            return ok.then(|| build_move(from, to, route, &inp.limits, &inp.grid));
        }
        let m = self.check_leg(r, from, to, route);
        self.seen.borrow_mut().insert(key, m.is_some());
        m
    }

    /// What a leg's outcome depends on: the robot, both ends, the route, and where the other
    /// moving robots stand.
    fn leg_key(&self, k: usize, to: JointAngles, route: Route) -> LegKey {
        let bits = |p: JointAngles| [p.alpha_deg.to_bits(), p.beta_deg.to_bits()];
        let r = self.cluster[k];
        let others = self
            .cluster
            .iter()
            .filter(|&&j| j != r && self.inp.neighbours.robots[r].contains(&j))
            .map(|&j| bits(self.poses[j]))
            .collect();
        (r, bits(self.poses[r]), bits(to), route as u8, others)
    }

    fn check_leg(
        &self,
        r: usize,
        from: JointAngles,
        to: JointAngles,
        route: Route,
    ) -> Option<Motion> {
        let inp = self.inp;
        // Where it would end must be clear first (a cheap test that rejects most legs).
        let end_cap = inp.bodies[r].capsule(to);
        let end_clear = inp.neighbours.robots[r]
            .iter()
            .all(|&j| end_cap.clearance_to(&inp.bodies[j].capsule(self.poses[j])) >= inp.margin_mm);
        if !end_clear {
            return None;
        }
        let m = build_move(from, to, route, &inp.limits, &inp.grid);
        let mover = Mover::new(&inp.bodies[r], &m);
        let end = m.end_tick();
        let robots_clear = inp.neighbours.robots[r].iter().all(|&j| {
            let cap = inp.bodies[j].capsule(self.poses[j]);
            first_contact_fixed(&mover, &cap, 0, end, inp.margin_mm).is_none()
        });
        let fiducials_clear = inp.neighbours.fiducials[r].iter().all(|&f| {
            first_contact_disk(&mover, &inp.fiducials[f], 0, end, inp.margin_mm).is_none()
        });
        (robots_clear && fiducials_clear).then_some(m)
    }

    /// Fold poses for cluster robot `k`, nearest alphas first.
    fn folds(&self, k: usize) -> Vec<JointAngles> {
        let r = self.cluster[k];
        let g = self.inp.goal[r];
        if self.inp.exact_alpha[r] {
            return vec![g];
        }
        let a = self.poses[r].alpha_deg;
        let grid = &self.inp.grid;
        let mut out = vec![JointAngles::new(grid.round_angle(a), g.beta_deg), g];
        for step in 1..=FOLD_ALPHA_STEPS {
            for sign in [1.0, -1.0] {
                for base in [a, g.alpha_deg] {
                    let alpha =
                        grid.round_angle(base + sign * FOLD_ALPHA_STEP_DEG * f64::from(step));
                    out.push(JointAngles::new(alpha, g.beta_deg));
                }
            }
        }
        out.dedup();
        out
    }

    /// Poses to move cluster robot `k` aside to (helpers only turn, staying folded).
    fn asides(&self, k: usize) -> Vec<JointAngles> {
        let p = self.poses[self.cluster[k]];
        let grid = &self.inp.grid;
        let mut out: Vec<JointAngles> = ASIDE_ALPHA_DEG
            .iter()
            .map(|da| JointAngles::new(grid.round_angle(p.alpha_deg + da), p.beta_deg))
            .collect();
        if k < self.locked {
            out.extend(
                ASIDE_BETA_DEG
                    .iter()
                    .map(|db| JointAngles::new(p.alpha_deg, grid.round_angle(p.beta_deg + db))),
            );
        }
        out
    }

    /// Fold every robot that can fold straight away, in turn, until none can; with
    /// `by_field`, along its navigation field where no single leg folds it.
    fn fold_greedily(
        &mut self,
        folded: &mut [bool],
        legs: &mut Vec<(usize, Motion)>,
        by_field: bool,
    ) {
        loop {
            let mut any = false;
            for (k, done) in folded.iter_mut().enumerate() {
                if *done {
                    continue;
                }
                let found = self.folds(k).into_iter().find_map(|to| {
                    ROUTES
                        .iter()
                        .find_map(|&route| self.leg(k, to, route).map(|m| (to, m)))
                });
                if let Some((to, m)) = found {
                    self.poses[self.cluster[k]] = to;
                    *done = true;
                    legs.push((k, m));
                    any = true;
                } else if by_field && self.fold_by_field(k, legs) {
                    *done = true;
                    any = true;
                }
            }
            if !any {
                return;
            }
        }
    }

    fn search(
        &mut self,
        folded: &mut Vec<bool>,
        legs: &mut Vec<(usize, Motion)>,
        asides: usize,
    ) -> bool {
        if self.nodes >= MAX_NODES {
            return false;
        }
        self.nodes += 1;
        let (mark, saved_folded) = (legs.len(), folded.clone());
        let saved: Vec<JointAngles> = self.cluster.iter().map(|&r| self.poses[r]).collect();
        // Field routes from the cluster as it stands only: after moves aside, single legs.
        self.fold_greedily(folded, legs, asides == 0);
        if folded.iter().all(|f| *f) {
            return true;
        }
        if asides < MAX_ASIDE_MOVES {
            // Locked robots not folded yet, then helpers.
            let open: Vec<usize> = (0..self.cluster.len())
                .filter(|&k| k >= self.locked || !folded[k])
                .collect();
            for k in open {
                let r = self.cluster[k];
                for to in self.asides(k) {
                    for route in ROUTES {
                        let Some(m) = self.leg(k, to, route) else {
                            continue;
                        };
                        let prev = self.poses[r];
                        self.poses[r] = to;
                        legs.push((k, m));
                        if self.search(folded, legs, asides + 1) {
                            return true;
                        }
                        legs.pop();
                        self.poses[r] = prev;
                        if self.nodes >= MAX_NODES {
                            break;
                        }
                    }
                }
            }
        }
        legs.truncate(mark);
        *folded = saved_folded;
        for (k, &r) in self.cluster.iter().enumerate() {
            self.poses[r] = saved[k];
        }
        false
    }
}

/// The phase motions of the cluster: rest until `start_tick`, then the legs one after another
/// with a rest between; `None` if a robot's motion needs more waypoints than its budget.
fn assemble(
    inp: &PhaseInput<'_>,
    cluster: &[usize],
    motions: &[Motion],
    start_tick: u32,
    legs: &[(usize, Motion)],
) -> Option<Vec<(usize, Motion)>> {
    let mut paths: Vec<Motion> = cluster.iter().map(|&r| motions[r].clone()).collect();
    let mut moved = vec![false; cluster.len()];
    for (k, _) in legs {
        moved[*k] = true;
    }
    let mut t = start_tick;
    for (k, leg) in legs {
        let m = &mut paths[*k];
        for (path, part) in [(&mut m.alpha, &leg.alpha), (&mut m.beta, &leg.beta)] {
            path.hold_until(t);
            append(path, part, t);
        }
        t += leg.end_tick() + LEG_PAUSE_TICKS;
    }
    let mut out = Vec::with_capacity(cluster.len());
    for (k, mut m) in paths.into_iter().enumerate() {
        if !moved[k] {
            continue;
        }
        let r = cluster[k];
        for path in [&mut m.alpha, &mut m.beta] {
            path.simplify();
            path.split_long(&inp.grid);
        }
        let used = [m.alpha.pts.len() - 1, m.beta.pts.len() - 1];
        if used[0] > inp.budget[r][0] || used[1] > inp.budget[r][1] {
            return None;
        }
        out.push((r, m));
    }
    Some(out)
}

/// Append `part` (a motion from tick 0) to `path` shifted to start at tick `t`.
fn append(path: &mut AxisPath, part: &AxisPath, t: u32) {
    for &(dt, a) in &part.pts {
        let q = (t + dt, a);
        if path.pts.last().is_some_and(|l| l.0 >= q.0) {
            continue;
        }
        path.pts.push(q);
    }
}

/// Waypoints per axis a stuck robot keeps free for its end-game legs when its phase motion is
/// cut short.
const LEG_WAYPOINTS: usize = 12;

/// Robots short of the fold at the end of a simulated phase: each is cut back to the latest
/// point of its motion where it was at rest, has [`LEG_WAYPOINTS`] left and can stay safely
/// for the rest of the phase; once everything around a group of them is at rest, the group is
/// untangled by search ([`untangle`]). Groups that stay locked keep their simulated motion.
pub(crate) fn resolve(inp: &PhaseInput<'_>, res: &mut PhaseResult) {
    let (motions, failed) = (&mut res.motions, &mut res.failed);
    // Untangled robots replayed from an earlier run keep their mark.
    for i in 0..failed.len() {
        res.untangled[i] |= inp.untangled[i] && inp.preplanned[i].is_some();
    }
    let stuck: Vec<usize> = (0..failed.len()).filter(|&i| failed[i]).collect();
    if stuck.is_empty() {
        return;
    }
    let original: Vec<Motion> = stuck.iter().map(|&i| motions[i].clone()).collect();
    for &i in &stuck {
        if let Some(m) = cut_back(inp, i, motions, Cut::Latest) {
            motions[i] = m;
        }
    }
    let mut busy_until = vec![0u32; motions.len()];
    let base = motions.iter().map(Motion::end_tick).max().unwrap_or(0) + LEG_PAUSE_TICKS;
    for group in groups_of(inp.neighbours, &stuck) {
        let helpers: Vec<usize> = {
            let mut h: Vec<usize> = group
                .iter()
                .flat_map(|&g| inp.neighbours.robots[g].iter().copied())
                .filter(|&j| {
                    !group.contains(&j)
                        && !inp.fixed[j]
                        && !failed[j]
                        && inp.preplanned[j].is_none()
                        && !inp.exact_alpha[j]
                        && reached(inp, &motions[j], j)
                })
                .collect();
            h.sort_unstable();
            h.dedup();
            h
        };
        let near = |r: usize| std::iter::once(r).chain(inp.neighbours.robots[r].iter().copied());
        let start = group
            .iter()
            .chain(&helpers)
            .flat_map(|&r| near(r))
            .map(|r| busy_until[r])
            .fold(base, u32::max);
        let mut found = untangle(inp, &group, &helpers, motions, start);
        if found.is_none() {
            // From where they were least tangled: the earliest safe rests.
            let latest: Vec<Motion> = group.iter().map(|&r| motions[r].clone()).collect();
            for &r in &group {
                let k = stuck.iter().position(|&s| s == r).unwrap_or(0);
                motions[r] = original[k].clone();
            }
            for &r in &group {
                if let Some(m) = cut_back(inp, r, motions, Cut::Earliest) {
                    motions[r] = m;
                }
            }
            found = untangle(inp, &group, &helpers, motions, start);
            if found.is_none() {
                for (k, &r) in group.iter().enumerate() {
                    motions[r] = latest[k].clone();
                }
            }
        }
        match found {
            Some(found) => {
                for (r, m) in found {
                    busy_until[r] = m.end_tick() + LEG_PAUSE_TICKS;
                    motions[r] = m;
                    failed[r] = false;
                    res.untangled[r] = true;
                }
            }
            None => {
                for &r in &group {
                    let k = stuck.iter().position(|&s| s == r).unwrap_or(0);
                    motions[r] = original[k].clone();
                }
            }
        }
    }
}

/// Did robot `i`'s motion end on its goal?
fn reached(inp: &PhaseInput<'_>, m: &Motion, i: usize) -> bool {
    let (e, g) = (m.end(), inp.goal[i]);
    e.beta_deg == g.beta_deg && (!inp.exact_alpha[i] || e.alpha_deg == g.alpha_deg)
}

/// Which rest a stuck robot is cut back to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Cut {
    Latest,
    Earliest,
}

/// Robot `i`'s motion cut back to its latest (or earliest) rest that leaves
/// [`LEG_WAYPOINTS`] per axis and is clear, held for ever, of every neighbour's motion.
fn cut_back(inp: &PhaseInput<'_>, i: usize, motions: &[Motion], cut: Cut) -> Option<Motion> {
    let m = &motions[i];
    let mut ticks: Vec<u32> = m.alpha.pts.iter().chain(&m.beta.pts).map(|p| p.0).collect();
    ticks.sort_unstable();
    ticks.dedup();
    let resting = |t: u32| {
        let at = f64::from(t) + 0.5;
        m.alpha.segment_at(at).0 == 0.0 && m.beta.segment_at(at).0 == 0.0
    };
    let body = &inp.bodies[i];
    if cut == Cut::Latest {
        ticks.reverse();
    }
    for &t in &ticks {
        if !resting(t) {
            continue;
        }
        let cut = Motion {
            alpha: truncated(&m.alpha, t),
            beta: truncated(&m.beta, t),
        };
        let used = [cut.alpha.pts.len() - 1, cut.beta.pts.len() - 1];
        if used[0] + LEG_WAYPOINTS > inp.budget[i][0] || used[1] + LEG_WAYPOINTS > inp.budget[i][1]
        {
            continue;
        }
        let a = Mover::new(body, &cut);
        let clear = inp.neighbours.robots[i].iter().all(|&j| {
            let b = Mover::new(&inp.bodies[j], &motions[j]);
            let end = cut.end_tick().max(motions[j].end_tick());
            first_contact(&a, &b, 0, end, inp.margin_mm).is_none()
        });
        if clear {
            return Some(cut);
        }
    }
    None
}

/// `p` up to tick `t` (at rest from then on).
fn truncated(p: &AxisPath, t: u32) -> AxisPath {
    let mut out = AxisPath {
        pts: p.pts.iter().copied().filter(|q| q.0 <= t).collect(),
    };
    if out.pts.is_empty() {
        out.pts.push(p.pts[0]);
    }
    out
}

/// `robots` split into groups that can touch each other (connected through the neighbour
/// lists); different groups cannot interact.
pub(crate) fn groups_of(nb: &Neighbours, robots: &[usize]) -> Vec<Vec<usize>> {
    let mut left: Vec<usize> = robots.to_vec();
    let mut out = Vec::new();
    while let Some(seed) = left.pop() {
        let mut group = vec![seed];
        let mut k = 0;
        while k < group.len() {
            let r = group[k];
            left.retain(|&j| {
                let touch = nb.robots[r].contains(&j);
                if touch {
                    group.push(j);
                }
                !touch
            });
            k += 1;
        }
        out.push(group);
    }
    out
}
