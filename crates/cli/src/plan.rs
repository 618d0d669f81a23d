//! `tessera plan`: plan a reconfiguration, verify a plan, benchmark the planner.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use clap::{Args, Subcommand, ValueEnum};
use tessera_geometry::{JointAngles, Layout, wrap_alpha_into};
use tessera_planner::{
    PhaseEngine, PlanFile, PlanOutcome, PlanRequest, PlannerConfig, RobotStatus, Strategy,
    VerifyConfig, benchmark_request, count_on_target, plan, plan_svg, random_configuration,
    random_targets, read_poses_csv, read_targets_csv, verify,
};

use tessera_planner::verify::Finding;

use crate::args;
use crate::layout::load;

/// Arguments of `tessera plan`.
#[derive(Args)]
#[command(args_conflicts_with_subcommands = true)]
pub(crate) struct PlanArgs {
    #[command(subcommand)]
    sub: Option<PlanSub>,
    #[command(flatten)]
    make: MakeArgs,
}

#[derive(Subcommand)]
enum PlanSub {
    /// Check a plan JSON with the independent verifier.
    Verify(VerifyArgs),
    /// Benchmark: success, planning time, motion time and verifier time over seeds.
    Bench(BenchArgs),
}

#[derive(Clone, Copy, ValueEnum)]
enum StrategyArg {
    Auto,
    Direct,
    Fold,
}

/// How each phase is planned (`auto`: simulation where arms reach past a neighbour's axis,
/// as on SDSS-V; the priority schedule otherwise).
#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum EngineArg {
    Auto,
    Schedule,
    Simulate,
}

impl EngineArg {
    fn engine(self) -> PhaseEngine {
        match self {
            EngineArg::Auto => PhaseEngine::Auto,
            EngineArg::Schedule => PhaseEngine::Schedule,
            EngineArg::Simulate => PhaseEngine::Simulate,
        }
    }
}

/// Where the robots are now.
#[derive(Args)]
struct CurrentArgs {
    /// Layout: module, segment, must, wst or sdss-v (default: module; `plan verify`: the
    /// plan's own).
    #[arg(long)]
    layout: Option<String>,
    /// Perturb every calibration randomly with this seed (`plan verify`: default the plan's).
    #[arg(long)]
    calibration_seed: Option<u64>,
    /// Current joint angles, CSV `robot,alpha_deg,beta_deg` (robots not listed are folded), as
    /// `tessera fleet positions -o FILE` writes it (`plan verify`: default the plan's start).
    #[arg(long, conflicts_with = "current_seed")]
    current: Option<PathBuf>,
    /// Start from a random collision-free configuration with this seed (default: all folded).
    #[arg(long)]
    current_seed: Option<u64>,
    /// Disabled robots (fixed obstacles), comma-separated indices (`plan verify`: default the
    /// plan's).
    #[arg(long, value_delimiter = ',')]
    disabled: Vec<usize>,
}

#[derive(Args)]
struct MakeArgs {
    #[command(flatten)]
    at: CurrentArgs,
    /// Targets, CSV `robot,x_mm,y_mm` (focal-plane fibre positions).
    #[arg(long, conflicts_with = "seed")]
    targets: Option<PathBuf>,
    /// Random targets with this seed (colliding pairs removed).
    #[arg(long)]
    seed: Option<u64>,
    /// Strategy.
    #[arg(long, value_enum, default_value = "auto")]
    strategy: StrategyArg,
    /// Write the plan as JSON.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Write an SVG of the fibre paths.
    #[arg(long)]
    svg: Option<PathBuf>,
    /// Write the per-robot status as CSV `robot,status,reason` (reached, parked, disabled or
    /// blocked, with the reason).
    #[arg(long)]
    status: Option<PathBuf>,
    /// Deadlock effort of the priority schedule (0 = off; default 2).
    #[arg(long, default_value_t = 2)]
    effort: usize,
    /// Phase engine.
    #[arg(long, value_enum, default_value = "auto")]
    engine: EngineArg,
}

#[derive(Args)]
struct VerifyArgs {
    /// The plan JSON.
    plan: PathBuf,
    #[command(flatten)]
    at: CurrentArgs,
}

/// Arguments of `tessera plan bench` / `tessera bench plan`.
#[derive(Args)]
pub(crate) struct BenchArgs {
    /// Layouts to run, comma-separated.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "module,segment,must,wst,sdss-v"
    )]
    layouts: Vec<String>,
    /// Seeds per layout.
    #[arg(long, default_value_t = 3, value_parser = args::positive_count::<u64>)]
    seeds: u64,
    /// First seed (seeds run from here: start configuration 100 + seed, targets 200 + seed),
    /// to check figures on seeds other than the benchmark's.
    #[arg(long, default_value_t = 0)]
    seed_offset: u64,
    /// Deadlock effort of the priority schedule (0 = off; default 2).
    #[arg(long, default_value_t = 2)]
    effort: usize,
    /// Phase engine.
    #[arg(long, value_enum, default_value = "auto")]
    engine: EngineArg,
}

pub(crate) fn run(a: PlanArgs) -> anyhow::Result<()> {
    match a.sub {
        Some(PlanSub::Verify(v)) => run_verify(v),
        Some(PlanSub::Bench(b)) => bench(b),
        None => run_make(a.make),
    }
}

fn folded(layout: &Layout) -> Vec<JointAngles> {
    let r = layout.instrument.joint_ranges;
    let mid = 0.5 * (r.alpha_min_deg + r.alpha_max_deg);
    layout
        .robots
        .iter()
        .map(|rb| {
            JointAngles::new(
                wrap_alpha_into(180.0 - rb.calibration.alpha_zero_deg, &r, Some(mid))
                    .unwrap_or(mid),
                r.beta_max_deg,
            )
        })
        .collect()
}

fn read(p: &Path) -> anyhow::Result<String> {
    std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))
}

/// The layout, start poses and disabled robots `at` describes; `plan` fills what `at` leaves
/// out from a plan file's identity and start.
fn current_state(
    at: &CurrentArgs,
    plan: Option<&PlanFile>,
) -> anyhow::Result<(Layout, Vec<JointAngles>, Vec<bool>)> {
    let id = plan.and_then(|p| p.identity.as_ref());
    let name = match (&at.layout, id) {
        (Some(l), _) => l.clone(),
        (None, Some(id)) => id.layout.clone(),
        (None, None) => "module".into(),
    };
    let seed = at.calibration_seed.or(id.and_then(|i| i.calibration_seed));
    let layout = load(&name, seed)?;
    let n = layout.robots.len();
    let from_plan = plan.filter(|p| p.start.len() == n);
    let current = match (&at.current, at.current_seed, from_plan) {
        (Some(p), _, _) => read_poses_csv(&read(p)?, &layout, &folded(&layout))
            .with_context(|| format!("in {}", p.display()))?,
        (None, Some(s), _) => random_configuration(&layout, s),
        (None, None, Some(p)) => p.start.clone(),
        (None, None, None) => folded(&layout),
    };
    let mut disabled = match from_plan {
        Some(p) if at.disabled.is_empty() => p.disabled_flags(n),
        _ => vec![false; n],
    };
    for &d in &at.disabled {
        if d >= n {
            bail!("--disabled {d}: unknown robot (the layout has robots 0..{n})");
        }
        disabled[d] = true;
    }
    Ok((layout, current, disabled))
}

fn config(strategy: StrategyArg, effort: usize, engine: EngineArg) -> PlannerConfig {
    let strategy = match strategy {
        StrategyArg::Auto => Strategy::Auto,
        StrategyArg::Direct => Strategy::Direct,
        StrategyArg::Fold => Strategy::ViaFold,
    };
    PlannerConfig {
        strategy,
        deadlock_effort: effort,
        engine: engine.engine(),
        ..PlannerConfig::default()
    }
}

fn run_make(m: MakeArgs) -> anyhow::Result<()> {
    let (layout, current, disabled) = current_state(&m.at, None)?;
    let targets = match (&m.targets, m.seed) {
        (Some(p), _) => {
            read_targets_csv(&read(p)?, &layout).with_context(|| format!("in {}", p.display()))?
        }
        (None, seed) => {
            let fixed: Vec<Option<JointAngles>> = disabled
                .iter()
                .zip(&current)
                .map(|(&d, &p)| d.then_some(p))
                .collect();
            let set = random_targets(&layout, seed.unwrap_or(0), &fixed);
            println!(
                "random targets (seed {}): {} robots lost theirs to collisions at the targets",
                seed.unwrap_or(0),
                set.removed
            );
            set.targets
        }
    };
    let req = PlanRequest {
        current: current.clone(),
        targets: targets.clone(),
        disabled: disabled.clone(),
    };
    let out = plan(&layout, &req, &config(m.strategy, m.effort, m.engine))?;
    report(&out);
    let t = Instant::now();
    let rep = verify(
        &layout,
        &out.plan,
        &current,
        &disabled,
        &VerifyConfig::default(),
    );
    println!(
        "verifier: {} findings over {} pairs, min clearance {:.4} mm, {:.3} s; {} robots on target",
        rep.findings.len(),
        rep.pairs_checked,
        rep.min_clearance_mm,
        t.elapsed().as_secs_f64(),
        count_on_target(&out.plan, &targets, 1e-3)
    );
    if let Some(p) = &m.out {
        let file = PlanFile::new(
            &layout,
            m.at.calibration_seed,
            &current,
            &disabled,
            out.plan.clone(),
        );
        std::fs::write(p, file.to_json()?).with_context(|| format!("writing {}", p.display()))?;
        println!("wrote plan {}", p.display());
    }
    if let Some(p) = &m.svg {
        std::fs::write(p, plan_svg(&layout, &out.plan))
            .with_context(|| format!("writing {}", p.display()))?;
        println!("wrote SVG {}", p.display());
    }
    if let Some(p) = &m.status {
        let mut s = String::from("robot,status,reason\n");
        for (i, st) in out.status.iter().enumerate() {
            let (word, why) = match st {
                RobotStatus::Reached => ("reached", String::new()),
                RobotStatus::Parked => ("parked", String::new()),
                RobotStatus::Disabled => ("disabled", String::new()),
                RobotStatus::Blocked(r) => ("blocked", format!("\"{r}\"")),
            };
            s.push_str(&format!("{i},{word},{why}\n"));
        }
        std::fs::write(p, s).with_context(|| format!("writing {}", p.display()))?;
    }
    if let Some(f) = rep.findings.first() {
        bail!(
            "the verifier found {} problems; the first: {}",
            rep.findings.len(),
            finding_text(f)
        );
    }
    Ok(())
}

/// A verifier finding as a sentence.
pub(crate) fn finding_text(f: &Finding) -> String {
    let ax = |a: &tessera_planner::verify::Axis| match a {
        tessera_planner::verify::Axis::Alpha => "alpha",
        tessera_planner::verify::Axis::Beta => "beta",
    };
    match f {
        Finding::Contact(c) => format!(
            "robot {} touches {} at t = {:.4} s (clearance {:.4} mm)",
            c.robot, c.other, c.time_s, c.clearance_mm
        ),
        Finding::Shape(s) => format!("the plan does not fit the layout: {s}"),
        Finding::NotFinite { robot, axis } => {
            format!(
                "robot {robot} {}: a time or angle is not a finite number",
                ax(axis)
            )
        }
        Finding::StartMismatch {
            robot,
            axis,
            plan_deg,
            current_deg,
        } => format!(
            "robot {robot} {}: the plan starts at {plan_deg:.4} deg but the robot stands at {current_deg:.4} deg",
            ax(axis)
        ),
        Finding::TimeNotIncreasing { robot, axis, index } => format!(
            "robot {robot} {}: waypoint {index} is not later than the one before",
            ax(axis)
        ),
        Finding::TooManyWaypoints { robot, axis, count } => format!(
            "robot {robot} {}: {count} waypoints, more than the firmware stores",
            ax(axis)
        ),
        Finding::Wire {
            robot,
            axis,
            index,
            what,
        } => format!("robot {robot} {} waypoint {index}: {what}", ax(axis)),
        Finding::OutOfRange {
            robot,
            axis,
            index,
            angle_deg,
        } => format!(
            "robot {robot} {} waypoint {index}: {angle_deg:.4} deg is outside the joint range",
            ax(axis)
        ),
        Finding::Limit {
            robot,
            axis,
            index,
            what,
        } => format!("robot {robot} {} waypoint {index}: {what}", ax(axis)),
        Finding::DisabledMoves { robot } => format!("robot {robot} is disabled but moves"),
    }
}

fn report(out: &PlanOutcome) {
    let s = &out.stats;
    println!(
        "planned {} robots in {:.3} s ({}): {}/{} targets reached ({:.3} %), motion {:.2} s (retract {:.2} s), max {} waypoints/axis",
        out.status.len(),
        s.planning_s,
        match (s.direct, s.simulated) {
            (true, _) => "direct",
            (false, true) => "via fold, simulated phases",
            (false, false) => "via fold, scheduled phases",
        },
        out.reached(),
        out.targeted(),
        100.0 * out.success_rate(),
        s.motion_s,
        s.retract_s,
        s.max_waypoints
    );
    if s.simulated {
        println!(
            "  {} robots steered by navigation fields, {} moved by the end game, {} reached their target after the rest",
            s.deadlock_robots, s.untangled_robots, s.late_robots
        );
    }
    let mut blocked: Vec<String> = Vec::new();
    for (i, st) in out.status.iter().enumerate() {
        if let RobotStatus::Blocked(r) = st {
            blocked.push(format!("robot {i}: {r}"));
        }
    }
    if !blocked.is_empty() {
        println!(
            "  {} robots not on target: {}",
            blocked.len(),
            blocked
                .iter()
                .take(12)
                .cloned()
                .collect::<Vec<_>>()
                .join("; ")
        );
    }
}

/// CPU time of this process so far (user + system), s; NaN where /proc is unavailable. The
/// benchmark reports it beside wall time because the 2-core sandbox is shared.
fn cpu_seconds() -> f64 {
    tessera_twin::bench::process_cpu_s().unwrap_or(f64::NAN)
}

/// Reads a plan file (`tessera plan --out`); an error names the file and says what is wrong
/// with it.
pub(crate) fn read_plan_file(path: &Path) -> anyhow::Result<PlanFile> {
    PlanFile::from_json(&read(path)?).map_err(|e| match e {
        // The planner files a malformed plan under its configuration errors: say what it is.
        tessera_planner::PlanError::InvalidConfig(why) => anyhow::anyhow!(
            "{} is not a plan file: {}",
            path.display(),
            why.trim_start_matches("plan file: ")
        ),
        e => anyhow::anyhow!("{}: {e}", path.display()),
    })
}

fn run_verify(v: VerifyArgs) -> anyhow::Result<()> {
    let file = read_plan_file(&v.plan)?;
    let (layout, current, disabled) = current_state(&v.at, Some(&file))?;
    match &file.identity {
        Some(id) => {
            if let Some(why) = id.mismatch(&layout) {
                bail!("{}: {why}", v.plan.display());
            }
        }
        None => println!(
            "{}: a plan without identity (format 0): checked against layout `{}` and the given start",
            v.plan.display(),
            layout.name
        ),
    }
    let plan = file.plan;
    let t = Instant::now();
    let rep = verify(
        &layout,
        &plan,
        &current,
        &disabled,
        &VerifyConfig::default(),
    );
    println!(
        "{} findings over {} pairs in {:.3} s; min clearance {:.4} mm; motion {:.2} s",
        rep.findings.len(),
        rep.pairs_checked,
        t.elapsed().as_secs_f64(),
        rep.min_clearance_mm,
        plan.duration_s()
    );
    if let Some(c) = rep.first_contact {
        println!(
            "first contact: t = {:.4} s, robot {} and {}, clearance {:.4} mm",
            c.time_s, c.robot, c.other, c.clearance_mm
        );
    }
    for f in rep.findings.iter().take(20) {
        println!("  {}", finding_text(f));
    }
    if rep.findings.len() > 20 {
        println!("  ... and {} more", rep.findings.len() - 20);
    }
    if !rep.is_clean() {
        bail!("plan rejected: {} findings", rep.findings.len());
    }
    Ok(())
}

/// Run the planner benchmark and print a Markdown table.
pub(crate) fn bench(b: BenchArgs) -> anyhow::Result<()> {
    println!(
        "| layout | robots | seed | targeted | reached | success % | plan s (wall) | plan s (CPU) | motion s | max wp | verify s | findings |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    for name in &b.layouts {
        let layout = load(name, None)?;
        let n = layout.robots.len();
        let (mut reached, mut targeted, mut worst_plan, mut worst_motion) =
            (0usize, 0usize, 0.0f64, 0.0f64);
        for seed in b.seed_offset..b.seed_offset.saturating_add(b.seeds) {
            let req = benchmark_request(&layout, seed);
            let (current, targets) = (&req.current, &req.targets);
            let cfg = config(StrategyArg::Auto, b.effort, b.engine);
            let c0 = cpu_seconds();
            let out = plan(&layout, &req, &cfg)?;
            let cpu = cpu_seconds() - c0;
            let t = Instant::now();
            let rep = verify(
                &layout,
                &out.plan,
                current,
                &req.disabled,
                &VerifyConfig::default(),
            );
            let vs = t.elapsed().as_secs_f64();
            let on = count_on_target(&out.plan, targets, 1e-3);
            let tg = targets.iter().filter(|t| t.is_some()).count();
            reached += on;
            targeted += tg;
            worst_plan = worst_plan.max(out.stats.planning_s);
            worst_motion = worst_motion.max(out.stats.motion_s);
            println!(
                "| {name} | {n} | {seed} | {tg} | {on} | {:.3} | {:.3} | {cpu:.2} | {:.2} | {} | {vs:.3} | {} |",
                100.0 * on as f64 / tg.max(1) as f64,
                out.stats.planning_s,
                out.stats.motion_s,
                out.stats.max_waypoints,
                rep.findings.len()
            );
        }
        println!(
            "| **{name}** | {n} | all | {targeted} | {reached} | **{:.3}** | max {worst_plan:.3} | | max {worst_motion:.2} | | | |",
            100.0 * reached as f64 / targeted.max(1) as f64
        );
    }
    Ok(())
}
