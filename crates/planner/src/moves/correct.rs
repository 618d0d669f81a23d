//! Correction moves after an FVC measurement: short trajectories to the joints the loop asks
//! for, verified together.
//!
//! Backlash (paper, "Residual error sources": mitigated by unidirectional motion): every
//! correction ends approaching in the same direction as the axis's previous move; a correction
//! the other way first overshoots by [`CorrectionConfig::overshoot_deg`], holds there until the
//! firmware's backlash compensation has taken up the gear's play
//! ([`CorrectionConfig::reversal_dwell_s`]), and comes back.
//!
//! Each move is a short ramped trajectory (start, optional overshoot, end); the whole set goes
//! through the independent verifier, and robots it flags move straight, then hold still.

use tessera_geometry::{JointAngles, Layout, Neighbours};

use super::ramp::{Staircase, push_ramp};
use crate::limits::{AxisLimits, MotionLimits, WireGrid};
use crate::part::Part;
use crate::trajectory::{AxisTrajectory, Plan, RobotTrajectory, Waypoint};
use crate::verify::{Finding, VerifyConfig, new_findings, verify};

/// Correction settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CorrectionConfig {
    /// Fraction of the measured error corrected.
    pub gain: f64,
    /// Overshoot before a reversed approach, deg. Default 0.2 deg: four times the
    /// protocol-level simulation's play (0.05 deg), so the return takes it up; on the twin,
    /// whose firmware compensates the gear's 1 deg play (with the hold of
    /// [`Self::reversal_dwell_s`] at the overshoot), the same-direction approach presses the
    /// joint against the same flank and keeps the friction lag of the rotor on the same side.
    pub overshoot_deg: f64,
    /// Top speed of correction moves, deg/s; they ramp up and down inside `limits`
    /// ([`super::ramp`]). Default: no cap below the limits, so the largest correction of an
    /// iteration (tens of degrees for a fibre near its robot's centre) does not set the
    /// iteration's motion time (at the former 20 deg/s cap it did: ~1 s).
    pub speed_deg_s: f64,
    /// Motion limits the moves keep (the planner's, which the verifier checks).
    pub limits: MotionLimits,
    /// The last stretch of every correction's final approach, deg, run at
    /// `approach_speed_deg_s`. Default 0.1 deg (6 um at the fibre, more than any later
    /// correction).
    pub approach_deg: f64,
    /// Speed of the final approach, deg/s. Default 3 deg/s: the final approach sets the
    /// rotor's friction-limited lag. On the twin (commissioned module, `tests/twin_loop.rs`)
    /// the joint's offset from its command changes by 0.001-0.002 deg (RMS) from one
    /// correction ending at 3 deg/s to the next, by 0.003 deg at 20 deg/s: 0.05 against 0.1 um
    /// per axis at the fibre, both well under the ~0.3 um the calibration error gives on a
    /// 30 um move.
    pub approach_speed_deg_s: f64,
    /// Shortest segment, s (keeps every velocity step inside the planner's limits).
    pub min_segment_s: f64,
    /// Hold at the overshoot of a reversed approach, s, before coming back. The firmware
    /// takes up the gear's play on a reversal by ramping its backlash compensation at its
    /// go-to speed limit (`tessera_firmware` `AxisState::advance`: 1 deg at the default
    /// 30 deg/s is 33 ms), on top of the trajectory; an overshoot that turns back before the
    /// ramp is done never moves the joint past the target, and the joint is left floating in
    /// the play short of the flank the final approach should press it against (on the twin,
    /// `tests/twin_loop.rs`: up to 0.07 deg; 30 um corrections then land 1.1 um per axis RMS
    /// and up to 5 um off, against 0.3 um with the hold). Default 0.05 s: the 1 deg play of
    /// the twin's gear presets with half again as margin; set it to at least
    /// `backlash / go-to speed limit`.
    pub reversal_dwell_s: f64,
}

impl Default for CorrectionConfig {
    fn default() -> Self {
        Self {
            gain: 1.0,
            overshoot_deg: 0.2,
            speed_deg_s: f64::INFINITY,
            limits: MotionLimits::default(),
            approach_deg: 0.1,
            approach_speed_deg_s: 3.0,
            min_segment_s: 0.025,
            reversal_dwell_s: 0.05,
        }
    }
}

/// Alpha travel above which a correction is a wrap across the alpha range end, deg (a real
/// correction is a fraction of a degree: 10 um at the 3.6 mm fibre radius is 0.16 deg).
pub const WRAP_TRAVEL_DEG: f64 = 90.0;

/// Whether the correction `from -> to` crosses the alpha range end: inverse kinematics solve
/// alpha inside its range, closest to where the robot is, so a correction that points past an
/// end of the [0, 360] deg range comes back as the same direction a full turn the other way
/// (a wrap, [`super::wrap`]).
pub fn is_wrap(from: JointAngles, to: JointAngles) -> bool {
    (to.alpha_deg - from.alpha_deg).abs() > WRAP_TRAVEL_DEG
}

/// Waypoints of one axis under construction.
struct Path {
    points: Vec<Waypoint>,
    t: f64,
    at: f64,
}

impl Path {
    fn segment(&mut self, to: f64, speed: f64, cfg: &CorrectionConfig, grid: &WireGrid) {
        let dt = ((to - self.at).abs() / speed).max(cfg.min_segment_s);
        self.t = grid.round_time(self.t + dt);
        self.points.push(Waypoint {
            time_s: self.t,
            angle_deg: grid.round_angle(to),
        });
        self.at = to;
    }

    /// Stays where it is for `dwell_s`.
    fn dwell(&mut self, dwell_s: f64, grid: &WireGrid) {
        if dwell_s > 0.0 {
            self.t = grid.round_time(self.t + dwell_s);
            self.points.push(Waypoint {
                time_s: self.t,
                angle_deg: grid.round_angle(self.at),
            });
        }
    }

    /// To `to`, ramped (`stairs`); a final approach runs its last `approach_deg` slowly.
    fn push(
        &mut self,
        to: f64,
        approach: bool,
        cfg: &CorrectionConfig,
        stairs: &Staircase,
        grid: &WireGrid,
    ) {
        let d = to - self.at;
        let slow_from = if approach {
            cfg.approach_deg + grid.angle_unit_deg
        } else {
            0.0
        };
        if d.abs() > slow_from {
            let end = to - d.signum() * (slow_from - grid.angle_unit_deg).max(0.0);
            push_ramp(
                &mut self.points,
                &mut self.t,
                &mut self.at,
                end,
                stairs,
                grid,
            );
        }
        if approach {
            self.segment(to, cfg.approach_speed_deg_s, cfg, grid);
        }
    }
}

/// One axis from `from` to `to`, ramped, ending with the slow final approach in the direction
/// `last_dir` (overshooting first if the move goes the other way); returns the axis and the
/// direction its approach ends in.
pub(crate) fn axis_move(
    from: f64,
    to: f64,
    last_dir: f64,
    cfg: &CorrectionConfig,
    lim: &AxisLimits,
    grid: &WireGrid,
) -> (AxisTrajectory, f64) {
    let stairs = Staircase::within(lim, cfg.speed_deg_s, grid);
    let d = to - from;
    if d.abs() < grid.angle_unit_deg * 0.5 {
        return (AxisTrajectory::hold(from), last_dir);
    }
    let mut path = Path {
        points: Vec::new(),
        t: 0.0,
        at: from,
    };
    let dir = d.signum();
    if last_dir != 0.0 && dir != last_dir {
        // Overshoot in the correction's direction, wait there for the firmware to take up the
        // play, come back in the usual one.
        path.push(to - last_dir * cfg.overshoot_deg, false, cfg, &stairs, grid);
        path.dwell(cfg.reversal_dwell_s, grid);
        path.push(to, true, cfg, &stairs, grid);
        (
            AxisTrajectory {
                start_deg: grid.round_angle(from),
                waypoints: path.points,
            },
            last_dir,
        )
    } else {
        path.push(to, true, cfg, &stairs, grid);
        (
            AxisTrajectory {
                start_deg: grid.round_angle(from),
                waypoints: path.points,
            },
            dir,
        )
    }
}

/// Correction trajectories for `moves` = `(robot, from, to)`; `last_dir[robot]` is each axis's
/// previous approach direction (updated). Returns the plan for every robot (others hold at
/// `current`) and the robots the verifier made hold.
pub fn correction_plan(
    layout: &Layout,
    current: &[JointAngles],
    moves: &[(usize, JointAngles)],
    last_dir: &mut [[f64; 2]],
    disabled: &[bool],
    cfg: &CorrectionConfig,
) -> (Plan, Vec<usize>) {
    let nb = layout.neighbours();
    correction_plan_among(layout, &nb, current, moves, last_dir, disabled, cfg)
}

/// [`correction_plan`] with the layout's neighbour lists given (the loop computes them once).
///
/// Every move is drafted with its backlash-safe approach; then up to six rounds of the
/// verifier: a robot it flags first moves straight (no overshoot), and if flagged again holds.
pub fn correction_plan_among(
    layout: &Layout,
    nb: &Neighbours,
    current: &[JointAngles],
    moves: &[(usize, JointAngles)],
    last_dir: &mut [[f64; 2]],
    disabled: &[bool],
    cfg: &CorrectionConfig,
) -> (Plan, Vec<usize>) {
    let grid = WireGrid::default();
    let mut plan = Plan::hold(current).quantize(&grid);
    let mut dirs = last_dir.to_vec();
    for &(robot, to) in moves {
        let (Some(from), Some(d), Some(t)) = (
            current.get(robot),
            dirs.get_mut(robot),
            plan.trajectories.get_mut(robot),
        ) else {
            continue;
        };
        (*t, *d) = robot_move(robot, *from, to, *d, cfg, &grid);
    }
    let mut held = Vec::new();
    let mut direct: Vec<usize> = Vec::new();
    let vcfg = VerifyConfig::default();
    let no_overshoot = CorrectionConfig {
        overshoot_deg: 0.0,
        ..*cfg
    };
    // The whole plan is checked once; after that only the robots a round changed, with
    // their neighbours ([`Part`]).
    let mut changed: Option<Vec<usize>> = None;
    for _ in 0..6 {
        let involved: Vec<usize> = match &changed {
            None => flagged_on_the_plane(layout, &plan, current, disabled, &vcfg),
            Some(ch) => Part::around(layout, nb, ch).flagged(&plan, current, disabled, &vcfg),
        };
        let mut now: Vec<usize> = Vec::new();
        for r in involved {
            let Some(&(_, to)) = moves.iter().find(|m| m.0 == r) else {
                continue;
            };
            if held.contains(&r) {
                continue;
            }
            let (Some(t), Some(c), Some(d), Some(old)) = (
                plan.trajectories.get_mut(r),
                current.get(r),
                dirs.get_mut(r),
                last_dir.get(r),
            ) else {
                continue;
            };
            now.push(r);
            if direct.contains(&r) {
                held.push(r);
                (*t, *d) = (RobotTrajectory::hold(r, *c), *old);
            } else {
                // The overshoot swept into a neighbour (targets may be 10 um apart): move
                // straight instead, accepting the backlash of a reversed approach.
                direct.push(r);
                (*t, *d) = robot_move(r, *c, to, [0.0, 0.0], &no_overshoot, &grid);
            }
        }
        if now.is_empty() {
            break;
        }
        changed = Some(now);
    }
    last_dir.copy_from_slice(&dirs);
    (plan.quantize(&grid), held)
}

/// Robot `robot`'s correction `from -> to`, each axis by [`axis_move`] from its last approach
/// direction `dir`; returns the trajectory and the directions its approaches end in.
fn robot_move(
    robot: usize,
    from: JointAngles,
    to: JointAngles,
    dir: [f64; 2],
    cfg: &CorrectionConfig,
    grid: &WireGrid,
) -> (RobotTrajectory, [f64; 2]) {
    let lim = cfg.limits;
    let (alpha, da) = axis_move(from.alpha_deg, to.alpha_deg, dir[0], cfg, &lim.alpha, grid);
    let (beta, db) = axis_move(from.beta_deg, to.beta_deg, dir[1], cfg, &lim.beta, grid);
    (RobotTrajectory { robot, alpha, beta }, [da, db])
}

/// The robots named by a finding `plan` causes ([`new_findings`]) on the whole plane,
/// ascending.
fn flagged_on_the_plane(
    layout: &Layout,
    plan: &Plan,
    current: &[JointAngles],
    disabled: &[bool],
    vcfg: &VerifyConfig,
) -> Vec<usize> {
    let report = verify(layout, plan, current, disabled, vcfg);
    let mut v: Vec<usize> = new_findings(&report, layout, plan, current)
        .iter()
        .flat_map(Finding::robots)
        .collect();
    v.sort_unstable();
    v.dedup();
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use tessera_geometry::InstrumentConfig;

    #[test]
    fn reversed_corrections_overshoot_and_come_back() {
        let grid = WireGrid::default();
        let cfg = CorrectionConfig::default();
        let lim = AxisLimits::default();
        let (a, d) = axis_move(100.0, 99.9, 1.0, &cfg, &lim, &grid);
        assert_eq!(d, 1.0);
        // Overshoot to 99.7, hold there while the firmware takes up the play, back to 99.8 at
        // speed, the last 0.1 deg slowly.
        let angles: Vec<f64> = a.waypoints.iter().map(|w| w.angle_deg).collect();
        assert_eq!(angles.len(), 4, "{angles:?}");
        for (got, want) in angles.iter().zip([99.7, 99.7, 99.8, 99.9]) {
            assert!((got - want).abs() < 1e-9, "{angles:?}");
        }
        let dwell = a.waypoints[1].time_s - a.waypoints[0].time_s;
        assert!((dwell - cfg.reversal_dwell_s).abs() < 1e-3, "{dwell}");
        let last = a.waypoints[3].time_s - a.waypoints[2].time_s;
        assert!(
            (last - 0.1 / cfg.approach_speed_deg_s).abs() < 1e-3,
            "{last}"
        );
        let (b, d) = axis_move(100.0, 100.1, 1.0, &cfg, &lim, &grid);
        assert_eq!((b.waypoints.len(), d), (1, 1.0));
        assert!(b.waypoints[0].time_s >= cfg.min_segment_s);
        // A long correction ramps up and down (40.5, 81, 40.5 deg/s), then approaches slowly.
        let (c, _) = axis_move(100.0, 110.0, 1.0, &cfg, &lim, &grid);
        assert_eq!(c.waypoints.len(), 4, "{:?}", c.waypoints);
        assert!((c.waypoints[2].angle_deg - 109.9).abs() < 1e-9);
        assert!(c.waypoints[2].time_s < 0.16, "{:?}", c.waypoints);
    }

    #[test]
    fn verified_plan_is_clean() {
        let l = Layout::module(InstrumentConfig::tessera()).unwrap();
        let cur = vec![JointAngles::new(180.0, 180.0); 63];
        let moves: Vec<(usize, JointAngles)> = (0..63)
            .map(|r| (r, JointAngles::new(180.05, 179.9)))
            .collect();
        let mut dirs = vec![[1.0, -1.0]; 63];
        let (plan, held) = correction_plan(
            &l,
            &cur,
            &moves,
            &mut dirs,
            &[false; 63],
            &CorrectionConfig::default(),
        );
        assert!(held.is_empty());
        assert!(verify(&l, &plan, &cur, &[false; 63], &VerifyConfig::default()).is_clean());
        assert!((plan.final_poses()[5].alpha_deg - 180.05).abs() < 1e-9);
    }
}
