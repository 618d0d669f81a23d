//! The via-fold plan: retract everyone to a collision-free folded state (phase A, forward),
//! turn the folded robots' alphas (the middle turn), and extend to the targets (phase B,
//! planned as a retraction from the targets and played time-reversed, the idea of SDSS-V's
//! kaiju: getting out of a configuration is easier than getting into it). A and B are
//! independent problems and run on two threads.
//!
//! After the first pass: with the simulation engine, robots that fell short in one phase try
//! again with the waypoints the other phase left them; robots that cannot retract stay where
//! they stopped; robots that cannot extend park; the phase-B starting poses are made to agree
//! ([`crate::plan::park`]) and phase B is re-planned around every robot that changed.

use tessera_geometry::JointAngles;

use crate::config::{BlockReason, RobotStatus};
use crate::motion::Motion;
use crate::plan::compact::{compact, serial};
use crate::plan::fold::{Ctx, FoldMode, escapes, fold_at, fold_setup};
use crate::plan::glue::{Timeline, glue, middle_conflicts, middle_turns, waypoints};
use crate::plan::late::reach_late;
use crate::plan::park::{Poses, region, settle};
use crate::plan::retract::{PhaseInput, PhaseResult};

/// Local phase-B re-plans before giving up on the robots still changing.
const MAX_REPLANS: usize = 12;

/// Waypoints kept in hand per axis when a phase's budget is set from the other phase's use
/// (the rests around the middle turn move a little when a phase is re-planned).
const BUDGET_SLACK: usize = 1;

/// Robots that kept failing; the planner holds them and starts over.
#[derive(Debug)]
pub(crate) struct Unsettled(pub(crate) Vec<usize>);

/// Outcome of the phases.
pub(crate) struct FoldPlan {
    pub(crate) motions: Vec<Motion>,
    pub(crate) retract_ticks: u32,
    pub(crate) deadlock_robots: usize,
    pub(crate) replans: usize,
    pub(crate) untangled_robots: usize,
    pub(crate) late_robots: usize,
    pub(crate) simulated: bool,
}

struct Run<'c, 'a> {
    ctx: &'c Ctx<'a>,
    current: &'c [JointAngles],
    targets: &'c [Option<JointAngles>],
    frozen: &'c [bool],
    beta: f64,
    mode: FoldMode,
    common: Vec<JointAngles>,
    deadlock_robots: usize,
    replans: usize,
    /// Per robot and axis, waypoints of the whole motion outside the two phases (the middle
    /// turn, rests), once known.
    reserve: Option<Vec<[usize; 2]>>,
}

/// Plan the phases and glue them. `frozen[i]`: robot holds `current[i]` throughout.
pub(crate) fn plan_via_fold(
    ctx: &Ctx<'_>,
    current: &[JointAngles],
    targets: &[Option<JointAngles>],
    frozen: &[bool],
    status: &mut [RobotStatus],
) -> Result<FoldPlan, Unsettled> {
    let n = current.len();
    let (beta, mode, common) = fold_setup(ctx).map_err(|_| Unsettled(Vec::new()))?;
    let mut run = Run {
        ctx,
        current,
        targets,
        frozen,
        beta,
        mode,
        common,
        deadlock_robots: 0,
        replans: 0,
        reserve: None,
    };
    let mut poses = Poses {
        fixed: (0..n).map(|i| frozen[i].then_some(current[i])).collect(),
        park: (0..n).map(|i| targets[i].is_none()).collect(),
        bstart: (0..n)
            .map(|i| targets[i].unwrap_or(fold_at(ctx, current[i].alpha_deg, beta)))
            .collect(),
        forced: vec![None; n],
        folded_only: vec![false; n],
        via: vec![None; n],
        stands: (0..n).map(|i| targets[i] == Some(current[i])).collect(),
    };
    settle(ctx, beta, &mut poses, status, None)?;
    let even = vec![ctx.even_budget(); n];
    let a_in = run.a_input(even.clone());
    let b_in = run.b_input(&poses, vec![None; n], even);
    let (mut a, mut b) = if ctx.cfg.parallel {
        rayon::join(|| ctx.run_phase(&a_in, mode), || ctx.run_phase(&b_in, mode))
    } else {
        (ctx.run_phase(&a_in, mode), ctx.run_phase(&b_in, mode))
    };
    run.deadlock_robots = a.stars + b.stars;
    if ctx.simulate(mode) {
        run.reserve = Some(run.reserve_of(&a.motions, &b.motions, &poses.fixed));
        // The two retries are independent: each phase's budgets come from the other's first
        // pass.
        let (ra, rb) = if ctx.cfg.parallel {
            rayon::join(
                || run.retry(&a, &a_in, &b.motions),
                || run.retry(&b, &b_in, &a.motions),
            )
        } else {
            (
                run.retry(&a, &a_in, &b.motions),
                run.retry(&b, &b_in, &a.motions),
            )
        };
        for (r, this) in [(ra, &mut a), (rb, &mut b)] {
            if let Some((tried, better)) = r {
                run.deadlock_robots += tried;
                run.replans += 1;
                if let Some(better) = better {
                    *this = better;
                }
            }
        }
    }
    let a_end: Vec<JointAngles> = a.motions.iter().map(Motion::end).collect();
    // A robot that could not retract stays where its phase-A motion ended (its start, for the
    // priority schedule; wherever it stopped, for the simulation). Simulated, it may still
    // reach its target from there: phase B plans it back from its target to that pose.
    for i in (0..n).filter(|&i| a.failed[i]) {
        if ctx.simulate(mode) && !poses.park[i] {
            poses.via[i] = Some(a_end[i]);
        } else {
            poses.fixed[i] = Some(a_end[i]);
            if targets[i].is_some() {
                status[i] = RobotStatus::Blocked(BlockReason::CannotRetract);
            }
        }
    }
    let changed: Vec<usize> = (0..n).filter(|&i| a.failed[i]).collect();
    let middle = run.settle_phase_b(&mut poses, &a, &mut b, changed, status)?;
    let t = Timeline::new(ctx, &a.motions, &middle, &b.motions);
    // Frozen robots hold their current pose; robots that could not retract end phase A where
    // they stopped and stay there.
    let overlapped = compact(ctx, &a.motions, &middle, &b.motions, &poses.fixed, mode);
    let mut motions =
        overlapped.unwrap_or_else(|| serial(ctx, &a.motions, &middle, &b.motions, &poses.fixed));
    let late = if ctx.simulate(mode) {
        reach_late(ctx, &mut motions, targets, frozen, status)
    } else {
        0
    };
    let untangled_robots = a
        .untangled
        .iter()
        .zip(&b.untangled)
        .filter(|(x, y)| **x || **y)
        .count();
    Ok(FoldPlan {
        motions,
        retract_ticks: t.ta,
        deadlock_robots: run.deadlock_robots,
        replans: run.replans,
        untangled_robots,
        late_robots: late,
        simulated: ctx.simulate(mode),
    })
}

impl<'c> Run<'c, '_> {
    fn n(&self) -> usize {
        self.current.len()
    }

    /// Alpha half-way between current and target: each phase turns half of it.
    fn mid(&self, i: usize) -> f64 {
        match self.targets[i] {
            Some(t) => 0.5 * (self.current[i].alpha_deg + t.alpha_deg),
            None => self.current[i].alpha_deg,
        }
    }

    fn fold_goal(&self, i: usize) -> JointAngles {
        if self.mode == FoldMode::Common {
            self.common[i]
        } else {
            fold_at(self.ctx, self.mid(i), self.beta)
        }
    }

    fn exact(&self, forced: &[Option<JointAngles>]) -> Vec<bool> {
        (0..self.n())
            .map(|i| self.mode == FoldMode::Common || forced[i].is_some())
            .collect()
    }

    fn a_input(&self, budget: Vec<[usize; 2]>) -> PhaseInput<'c> {
        let n = self.n();
        let goal: Vec<JointAngles> = (0..n).map(|i| self.fold_goal(i)).collect();
        let esc = (0..n)
            .map(|i| {
                if self.mode == FoldMode::Common {
                    Vec::new()
                } else {
                    escapes(self.ctx, self.current[i].alpha_deg, self.beta, goal[i])
                }
            })
            .collect();
        self.ctx.phase_input(
            self.current.to_vec(),
            goal,
            self.frozen.to_vec(),
            vec![None; n],
            esc,
            self.exact(&vec![None; n]),
            budget,
        )
    }

    fn b_input(
        &self,
        p: &Poses,
        pre: Vec<Option<Motion>>,
        budget: Vec<[usize; 2]>,
    ) -> PhaseInput<'c> {
        let n = self.n();
        let goal: Vec<JointAngles> = (0..n)
            .map(|i| match (self.mode, p.forced[i]) {
                _ if p.via[i].is_some() => p.via[i].unwrap_or(p.bstart[i]),
                (FoldMode::Common, _) => self.common[i],
                (_, Some(f)) => f,
                // A park that is already folded stays; any other park retracts like a target.
                _ if p.park[i] && p.bstart[i].beta_deg == self.beta => p.bstart[i],
                _ => fold_at(self.ctx, self.mid(i), self.beta),
            })
            .collect();
        let esc = (0..n)
            .map(|i| {
                if self.mode == FoldMode::Common
                    || goal[i] == p.bstart[i]
                    || p.forced[i].is_some()
                    || p.via[i].is_some()
                {
                    Vec::new()
                } else {
                    escapes(self.ctx, p.bstart[i].alpha_deg, self.beta, goal[i])
                }
            })
            .collect();
        let fixed = (0..n).map(|i| p.fixed[i].is_some()).collect();
        self.ctx.phase_input(
            p.bstart.clone(),
            goal,
            fixed,
            pre,
            esc,
            self.exact(&p.forced)
                .into_iter()
                .zip(&p.via)
                .map(|(e, v)| e || v.is_some())
                .collect(),
            budget,
        )
    }

    /// Per robot, the waypoints its glued motion has beyond those of its two phases: the
    /// rests as they are now, and the longest middle turn there could be (re-planning a
    /// phase moves its fold alpha).
    fn reserve_of(
        &self,
        a: &[Motion],
        b: &[Motion],
        fixed: &[Option<JointAngles>],
    ) -> Vec<[usize; 2]> {
        let a_end: Vec<JointAngles> = a.iter().map(Motion::end).collect();
        let b_end: Vec<JointAngles> = b.iter().map(Motion::end).collect();
        let middle = middle_turns(self.ctx, &a_end, &b_end, fixed);
        let t = Timeline::new(self.ctx, a, &middle, b);
        let r = &self.ctx.layout.instrument.joint_ranges;
        let longest = waypoints(
            &middle_turns(
                self.ctx,
                &[JointAngles::new(r.alpha_min_deg, self.beta)],
                &[JointAngles::new(r.alpha_max_deg, self.beta)],
                &[None],
            )[0],
        );
        (0..a.len())
            .map(|i| {
                let g = waypoints(&glue(self.ctx, &a[i], &middle[i], &b[i], t));
                let (ua, ub, um) = (waypoints(&a[i]), waypoints(&b[i]), waypoints(&middle[i]));
                [0, 1]
                    .map(|x| g[x].saturating_sub(ua[x] + ub[x] + um[x]) + longest[x] + BUDGET_SLACK)
            })
            .collect()
    }

    /// Robots to re-plan around `changed`: two neighbour steps out, and any robot next to
    /// those whose end-game legs were planned against their final poses.
    fn redo_region(&self, changed: &[usize], last: &PhaseResult) -> Vec<bool> {
        let nb = &self.ctx.neighbours;
        let mut redo = region(nb, changed, 2);
        for i in 0..redo.len() {
            if last.untangled[i] && nb.robots[i].iter().any(|&j| redo[j]) {
                redo[i] = true;
            }
        }
        redo
    }

    /// Robots whose glued motion has more waypoints on an axis than the firmware takes; for
    /// each, phase B's budget is cut by the excess (it is re-planned next).
    fn over_limit(
        &mut self,
        a: &PhaseResult,
        b: &PhaseResult,
        middle: &[Motion],
        fixed: &[Option<JointAngles>],
    ) -> Vec<usize> {
        let ctx = self.ctx;
        let w = ctx.cfg.grid.max_waypoints_per_axis;
        let t = Timeline::new(ctx, &a.motions, middle, &b.motions);
        let mut over = Vec::new();
        for i in (0..self.n()).filter(|&i| fixed[i].is_none()) {
            let g = waypoints(&glue(ctx, &a.motions[i], &middle[i], &b.motions[i], t));
            if g[0] <= w && g[1] <= w {
                continue;
            }
            if let Some(r) = &mut self.reserve {
                for x in 0..2 {
                    r[i][x] += g[x].saturating_sub(w);
                }
            }
            over.push(i);
        }
        over
    }

    /// Waypoints per axis each robot may use in one phase when the other phase's motions are
    /// `other`.
    fn budget_beside(&self, other: &[Motion]) -> Vec<[usize; 2]> {
        let w = self.ctx.cfg.grid.max_waypoints_per_axis;
        (0..other.len())
            .map(|i| match &self.reserve {
                Some(r) => {
                    let used = waypoints(&other[i]);
                    [0, 1].map(|x| w.saturating_sub(r[i][x] + used[x]))
                }
                None => self.ctx.even_budget(),
            })
            .collect()
    }

    /// Re-simulate the neighbourhood of the robots that fell short in `this` phase, with the
    /// waypoints the `other` phase leaves each robot: `None` if none fell short, else the
    /// robots that steered by their fields and the result if it leaves fewer short.
    fn retry(
        &self,
        this: &PhaseResult,
        inp: &PhaseInput<'_>,
        other: &[Motion],
    ) -> Option<(usize, Option<PhaseResult>)> {
        if !this.failed.iter().any(|f| *f) {
            return None;
        }
        let again = PhaseInput {
            budget: self.budget_beside(other),
            ..inp.clone()
        };
        Some(self.improve(this, &again, 0))
    }

    /// Re-simulate the neighbourhood of the robots `base` left short ([`Self::redo_region`]),
    /// under variant `first` of the rules and then further variants, each run from the best
    /// result so far, until none is short or [`PlannerConfig::sim_runs`] runs are spent: the
    /// robots that steered by their fields, and the best result if it leaves fewer short than
    /// `base`.
    ///
    /// [`PlannerConfig::sim_runs`]: crate::PlannerConfig::sim_runs
    fn improve(
        &self,
        base: &PhaseResult,
        inp: &PhaseInput<'_>,
        first: u64,
    ) -> (usize, Option<PhaseResult>) {
        let n = self.n();
        let short = |p: &PhaseResult| (0..n).filter(|&i| p.failed[i]).collect::<Vec<_>>();
        let mut best: Option<PhaseResult> = None;
        let mut stars = 0;
        let runs = self.ctx.cfg.sim_runs as u64;
        for variant in first..first + runs {
            let from = best.as_ref().unwrap_or(base);
            let left = short(from);
            if left.is_empty() {
                break;
            }
            let redo = self.redo_region(&left, from);
            let again = PhaseInput {
                preplanned: (0..n)
                    .map(|i| (!redo[i]).then(|| from.motions[i].clone()))
                    .collect(),
                untangled: from.untangled.clone(),
                variant,
                ..inp.clone()
            };
            let r = self.ctx.run_phase(&again, self.mode);
            stars += r.stars;
            if short(&r).len() < left.len() {
                best = Some(r);
            }
        }
        (stars, best)
    }

    /// Make phase B agree with the end of phase A: robots that cannot extend park, targets
    /// that touch fixed robots give way, middle turns that would touch a fixed robot are
    /// avoided by folding phase B at the phase-A alpha; phase B is re-planned around every
    /// change. Returns the middle turns.
    fn settle_phase_b(
        &mut self,
        p: &mut Poses,
        a: &PhaseResult,
        b: &mut PhaseResult,
        mut changed: Vec<usize>,
        status: &mut [RobotStatus],
    ) -> Result<Vec<Motion>, Unsettled> {
        let n = self.n();
        let ctx = self.ctx;
        let a_end: Vec<JointAngles> = a.motions.iter().map(Motion::end).collect();
        for round in 0..MAX_REPLANS {
            for i in 0..n {
                if !b.failed[i] || p.fixed[i].is_some() {
                    continue;
                }
                if let Some(v) = p.via[i].take() {
                    // It cannot reach its target from where it stopped either: it stays there.
                    p.fixed[i] = Some(v);
                    p.bstart[i] = v;
                    status[i] = RobotStatus::Blocked(BlockReason::CannotRetract);
                    changed.push(i);
                    continue;
                }
                if !p.park[i] {
                    p.park[i] = true;
                    if matches!(status[i], RobotStatus::Reached) {
                        status[i] = RobotStatus::Blocked(BlockReason::CannotExtend);
                    }
                } else if p.bstart[i].beta_deg != self.beta {
                    // An unfolded park it cannot reach: park folded instead.
                    p.folded_only[i] = true;
                } else {
                    continue;
                }
                p.bstart[i] = fold_at(ctx, a_end[i].alpha_deg, self.beta);
                changed.push(i);
            }
            changed.extend(settle(ctx, self.beta, p, status, Some(&a_end))?);
            if changed.is_empty() {
                let b_end: Vec<JointAngles> = b.motions.iter().map(Motion::end).collect();
                let still = p.still();
                let middle = middle_turns(ctx, &a_end, &b_end, &still);
                let bad = middle_conflicts(ctx, &middle, &still);
                if bad.is_empty() {
                    // The schedule's single ramps always fit; simulated motions are checked.
                    let over = if ctx.simulate(self.mode) {
                        self.over_limit(a, b, &middle, &p.fixed)
                    } else {
                        Vec::new()
                    };
                    if over.is_empty() {
                        return Ok(middle);
                    }
                    changed.extend(over);
                }
                for i in bad {
                    // Stay at the phase-A fold: a park moves there, a target must be reached
                    // from it.
                    if p.park[i] {
                        p.bstart[i] = a_end[i];
                    } else {
                        p.forced[i] = Some(a_end[i]);
                    }
                    changed.push(i);
                }
            }
            if round == MAX_REPLANS - 1 {
                break;
            }
            let redo = self.redo_region(&changed, b);
            let pre = (0..n)
                .map(|i| (!redo[i]).then(|| b.motions[i].clone()))
                .collect();
            let budget = self.budget_beside(&a.motions);
            let inp = PhaseInput {
                untangled: b.untangled.clone(),
                ..self.b_input(p, pre, budget)
            };
            *b = ctx.run_phase(&inp, self.mode);
            if ctx.simulate(self.mode) && b.failed.iter().any(|f| *f) {
                let (stars, better) = self.improve(b, &inp, 1);
                self.deadlock_robots += stars;
                if let Some(better) = better {
                    *b = better;
                }
            }
            self.deadlock_robots += b.stars;
            self.replans += 1;
            changed.clear();
        }
        // Give up on these: the caller holds them at their current pose and plans again.
        Err(Unsettled(changed))
    }
}
