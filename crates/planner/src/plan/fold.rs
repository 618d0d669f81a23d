//! The planning context, the folded state and how a phase is run.

use tessera_geometry::{Disk, JointAngles, Layout, Neighbours, wrap_alpha_into};

use crate::config::{FoldPolicy, PhaseEngine, PlannerConfig};
use crate::error::PlanError;
use crate::motion::Motion;
use crate::motion::collide::Body;
use crate::plan::retract::{PhaseInput, PhaseResult, run};
use crate::plan::sim::{self, SimParams};

/// Waypoints per axis (alpha, beta) an even split between the phases leaves for the middle
/// turn and the rests around it, before the phases' real use is known: the turn is one alpha
/// ramp (at most 9 segments), each rest adds a point and is split every 4095 ticks (2 s).
const RESERVED_WAYPOINTS: [usize; 2] = [12, 5];

/// Shared, read-only context of one planning run.
pub(crate) struct Ctx<'a> {
    pub(crate) layout: &'a Layout,
    pub(crate) bodies: Vec<Body>,
    pub(crate) neighbours: Neighbours,
    pub(crate) fiducials: Vec<Disk>,
    pub(crate) cfg: &'a PlannerConfig,
}

impl Ctx<'_> {
    /// Do robots `i` at `pi` and `j` at `pj` overlap (with the planner margin)?
    pub(crate) fn pair_clash(&self, i: usize, pi: JointAngles, j: usize, pj: JointAngles) -> bool {
        self.bodies[i]
            .capsule(pi)
            .clearance_to(&self.bodies[j].capsule(pj))
            < self.cfg.margin_mm
    }

    /// First fiducial robot `i` at `p` overlaps.
    pub(crate) fn fiducial_clash(&self, i: usize, p: JointAngles) -> Option<usize> {
        let c = self.bodies[i].capsule(p);
        self.neighbours.fiducials[i]
            .iter()
            .copied()
            .find(|&f| c.clearance_to_disk(&self.fiducials[f]) < self.cfg.margin_mm)
    }

    #[allow(clippy::too_many_arguments)]
    pub(crate) fn phase_input(
        &self,
        start: Vec<JointAngles>,
        goal: Vec<JointAngles>,
        fixed: Vec<bool>,
        pre: Vec<Option<Motion>>,
        escapes: Vec<Vec<JointAngles>>,
        exact_alpha: Vec<bool>,
        budget: Vec<[usize; 2]>,
    ) -> PhaseInput<'_> {
        let g = &self.cfg.grid;
        PhaseInput {
            bodies: &self.bodies,
            neighbours: &self.neighbours,
            fiducials: &self.fiducials,
            start,
            goal,
            fixed,
            limits: self.cfg.limits,
            grid: *g,
            margin_mm: self.cfg.margin_mm,
            delay_step_ticks: (self.cfg.delay_step_s / g.tick_s).round().max(1.0) as u32,
            max_delay_ticks: (self.cfg.max_delay_s / g.tick_s).round() as u32,
            preplanned: pre,
            escapes,
            effort: self.cfg.deadlock_effort,
            ranges: self.layout.instrument.joint_ranges,
            exact_alpha,
            untangled: vec![false; budget.len()],
            variant: 0,
            budget,
        }
    }

    /// Waypoints per axis a phase may use when the other phase's use is not known yet: an
    /// even split of what the middle turn and the rests leave.
    pub(crate) fn even_budget(&self) -> [usize; 2] {
        let w = self.cfg.grid.max_waypoints_per_axis;
        [0, 1].map(|x| w.saturating_sub(RESERVED_WAYPOINTS[x]) / 2)
    }

    /// Run one phase with the configured engine.
    pub(crate) fn run_phase(&self, inp: &PhaseInput<'_>, mode: FoldMode) -> PhaseResult {
        if self.simulate(mode) {
            let g = &self.cfg.grid;
            let p = SimParams::new(&self.cfg.limits, g, self.cfg.sim_horizon_s);
            sim::run(inp, &p)
        } else {
            run(inp)
        }
    }

    /// Whether phases are simulated ([`PhaseEngine`]).
    pub(crate) fn simulate(&self, mode: FoldMode) -> bool {
        match self.cfg.engine {
            PhaseEngine::Schedule => false,
            PhaseEngine::Simulate => true,
            PhaseEngine::Auto => mode == FoldMode::Private && self.arms_reach_neighbour_axes(),
        }
    }

    /// Does a fully extended arm reach past a neighbour's alpha axis? Then a folded robot is
    /// in the way of its extended neighbours whatever its alpha, and cycles of robots waiting
    /// for each other are the rule rather than the exception (SDSS-V: 24.4 mm reach at
    /// 22.4 mm pitch; Tessera: 4.2 mm at 6.2 mm).
    fn arms_reach_neighbour_axes(&self) -> bool {
        let r = &self.layout.instrument.joint_ranges;
        self.neighbours.pairs().any(|(i, j)| {
            let d = self.bodies[i].centre().distance(self.bodies[j].centre());
            self.bodies[i].reach(r.beta_min_deg, r.beta_max_deg) >= d
        })
    }
}

/// How robots fold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum FoldMode {
    /// Folded robots cannot touch each other at any alpha: each phase picks its own fold
    /// alpha and a middle phase turns the folded robots between them.
    Private,
    /// All folded arms point the same way.
    Common,
}

/// Fold beta, mode, and the common-mode fold pose of every robot.
pub(crate) fn fold_setup(ctx: &Ctx<'_>) -> Result<(f64, FoldMode, Vec<JointAngles>), PlanError> {
    let r = &ctx.layout.instrument.joint_ranges;
    let g = &ctx.cfg.grid;
    let beta = g.round_angle(
        ctx.cfg
            .fold_beta_deg
            .unwrap_or(r.beta_max_deg)
            .clamp(r.beta_min_deg, r.beta_max_deg),
    );
    let private = ctx.neighbours.pairs().all(|(i, j)| {
        ctx.bodies[i].reach(beta, beta) + ctx.bodies[j].reach(beta, beta) + ctx.cfg.margin_mm
            < ctx.bodies[i].centre().distance(ctx.bodies[j].centre())
    });
    let (mode, direction) =
        match ctx.cfg.fold {
            FoldPolicy::Auto if private => (FoldMode::Private, 180.0),
            FoldPolicy::Auto => (FoldMode::Common, 180.0),
            FoldPolicy::PerRobot if private => (FoldMode::Private, 180.0),
            FoldPolicy::PerRobot => return Err(PlanError::InvalidConfig(
                "FoldPolicy::PerRobot needs folded robots that cannot touch; use Auto or Common"
                    .into(),
            )),
            FoldPolicy::Common {
                alpha_direction_deg,
            } => (FoldMode::Common, alpha_direction_deg),
        };
    let mid = 0.5 * (r.alpha_min_deg + r.alpha_max_deg);
    let common: Vec<JointAngles> = ctx
        .bodies
        .iter()
        .map(|b| {
            JointAngles::new(
                g.round_angle(
                    wrap_alpha_into(direction - b.cal.alpha_zero_deg, r, Some(mid)).unwrap_or(mid),
                ),
                beta,
            )
        })
        .collect();
    if mode == FoldMode::Common
        && let Some((i, j)) = ctx
            .neighbours
            .pairs()
            .find(|&(i, j)| ctx.pair_clash(i, common[i], j, common[j]))
    {
        return Err(PlanError::UnsafeFold(i, j));
    }
    Ok((beta, mode, common))
}

/// Folded pose at `alpha` (clamped into the range, on the grid).
pub(crate) fn fold_at(ctx: &Ctx<'_>, alpha: f64, beta: f64) -> JointAngles {
    let r = &ctx.layout.instrument.joint_ranges;
    JointAngles::new(
        ctx.cfg
            .grid
            .round_angle(alpha.clamp(r.alpha_min_deg, r.alpha_max_deg)),
        beta,
    )
}

/// Escape fold goals around `alpha`, every 15 deg out to +-180 deg.
pub(crate) fn escapes(ctx: &Ctx<'_>, alpha: f64, beta: f64, goal: JointAngles) -> Vec<JointAngles> {
    let r = &ctx.layout.instrument.joint_ranges;
    (0..24)
        .map(|k| alpha + 15.0 * f64::from((k + 1) / 2) * if k % 2 == 0 { 1.0 } else { -1.0 })
        .filter(|a| *a >= r.alpha_min_deg && *a <= r.alpha_max_deg)
        .map(|a| fold_at(ctx, a, beta))
        .filter(|p| *p != goal)
        .collect()
}
