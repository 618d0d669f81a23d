//! Diagnose the robots that miss their targets on the SDSS-V geometry: per seed (the
//! benchmark's seeds: start `random_configuration(100 + s)`, targets `random_targets(200 + s)`),
//! each robot off target with its status, start, end, target, fibre radius, and whether it
//! could get from where it ended to its target on its own with every other robot standing
//! where it ended (a 1 deg flood fill of its joint space; `false` means a neighbour would
//! have to move first).
//!
//! `cargo run --release -p tessera-planner --example sdss_failures -- [SEEDS] [FIRST_SEED]
//! [SIM_RUNS]`

use tessera_geometry::Layout;
use tessera_planner::{PlannerConfig, RobotStatus, benchmark_request, plan};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let seeds: u64 = args.next().map_or(Ok(16), |s| s.parse())?;
    let offset: u64 = args.next().map_or(Ok(0), |s| s.parse())?;
    let runs: Option<usize> = args.next().map(|s| s.parse()).transpose()?;
    if seeds == 0 {
        return Err("SEEDS must be at least 1".into());
    }
    let layout = Layout::sdss_v()?;
    let (mut tg, mut on) = (0, 0);
    let (mut worst_s, mut sum_s, mut worst_motion, mut worst_wp) = (0.0f64, 0.0, 0.0f64, 0);
    for seed in offset..offset + seeds {
        let req = benchmark_request(&layout, seed);
        let (current, targets) = (&req.current, &req.targets);
        let mut cfg = PlannerConfig::default();
        if let Some(r) = runs {
            cfg.sim_runs = r;
        }
        let out = plan(&layout, &req, &cfg)?;
        worst_s = worst_s.max(out.stats.planning_s);
        sum_s += out.stats.planning_s;
        worst_motion = worst_motion.max(out.stats.motion_s);
        worst_wp = worst_wp.max(out.stats.max_waypoints);
        tg += out.targeted();
        on += out.reached();
        println!(
            "seed {seed}: {}/{} reached, {:.3} s, motion {:.2} s, max wp {}, stats {:?}",
            out.reached(),
            out.targeted(),
            out.stats.planning_s,
            out.stats.motion_s,
            out.stats.max_waypoints,
            out.stats
        );
        for (i, s) in out.status.iter().enumerate() {
            if matches!(s, RobotStatus::Blocked(_)) {
                let cal = &layout.robots[i].calibration;
                let t = targets[i];
                let r = t.map(|t| cal.forward(t).distance(cal.centre_mm));
                let ends = out.plan.final_poses();
                let conn = t.map(|t| connected(&layout, i, ends[i], t, &ends));
                println!(
                    "  robot {i}: {s:?} start {:?} end {:?} target {:?} fibre radius {:?} alone-path {:?}",
                    current[i], ends[i], t, r, conn
                );
            }
        }
    }
    println!(
        "total {on}/{tg} = {:.3} %, plan s max {worst_s:.3} mean {:.3}, motion max {worst_motion:.2}, wp max {worst_wp}",
        100.0 * on as f64 / tg as f64,
        sum_s / seeds as f64
    );
    Ok(())
}

/// With every other robot standing at `poses`, can robot `i` go from `from` to `to` in its
/// own joint space (1 deg grid, 8-connected)? Returns (free fraction, connected).
fn connected(
    layout: &Layout,
    i: usize,
    from: tessera_geometry::JointAngles,
    to: tessera_geometry::JointAngles,
    poses: &[tessera_geometry::JointAngles],
) -> (f64, bool) {
    use tessera_geometry::JointAngles;
    let nb = layout.neighbours();
    let ins = &layout.instrument;
    let caps: Vec<_> = nb.robots[i]
        .iter()
        .map(|&j| ins.beta_capsule(&layout.robots[j].calibration, poses[j]))
        .collect();
    let (na, nbeta) = (361usize, 181usize);
    let free: Vec<bool> = (0..na * nbeta)
        .map(|k| {
            let p = JointAngles::new((k % na) as f64, (k / na) as f64);
            let c = ins.beta_capsule(&layout.robots[i].calibration, p);
            caps.iter().all(|o| c.clearance_to(o) > 0.0)
        })
        .collect();
    let idx = |p: JointAngles| {
        (p.beta_deg.round() as usize).min(180) * na + (p.alpha_deg.round() as usize).min(360)
    };
    let frac = free.iter().filter(|f| **f).count() as f64 / free.len() as f64;
    let (s, g) = (idx(from), idx(to));
    let mut seen = vec![false; free.len()];
    let mut stack = vec![s];
    seen[s] = true;
    while let Some(k) = stack.pop() {
        if k == g {
            return (frac, true);
        }
        let (a, b) = ((k % na) as i64, (k / na) as i64);
        for da in -1..=1 {
            for db in -1..=1 {
                let (x, y) = (a + da, b + db);
                if x < 0 || y < 0 || x >= na as i64 || y >= nbeta as i64 {
                    continue;
                }
                let j = y as usize * na + x as usize;
                if free[j] && !seen[j] {
                    seen[j] = true;
                    stack.push(j);
                }
            }
        }
    }
    (frac, false)
}
