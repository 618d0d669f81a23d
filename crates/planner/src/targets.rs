//! Targets for tests and benchmarks, and target / pose files.
//!
//! Random targets: one per robot, uniform in area over its patrol disk (the annulus
//! `[|l_alpha - l_beta|, l_alpha + l_beta]` of its calibration), solved with the instrument's
//! elbow convention; then, as a target assignment would, every pair that would collide at the
//! targets themselves loses one target (the higher robot index), as do targets inside a
//! fiducial keep-out or touching a disabled robot. Nothing else is removed: where to put the
//! robots left without a target is the planner's job (it parks them, unfolded if no fold is
//! clear of the targets around them). Everything is seeded (ChaCha8).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tessera_geometry::{JointAngles, Layout, Point2};

use crate::config::PlanRequest;
use crate::error::InputError;

/// Clearance kept between target poses, mm (above the planner's default margin).
pub const TARGET_CLEARANCE_MM: f64 = 0.01;

/// A set of targets and how many were removed as colliding.
#[derive(Debug, Clone, PartialEq)]
pub struct TargetSet {
    /// Per robot.
    pub targets: Vec<Option<JointAngles>>,
    /// Robots whose drawn target was removed.
    pub removed: usize,
    /// The pose drawn for each robot before any removal (`None` for disabled robots).
    pub drawn: Vec<Option<JointAngles>>,
}

fn random_pose(layout: &Layout, i: usize, rng: &mut ChaCha8Rng) -> Option<JointAngles> {
    let cal = &layout.robots[i].calibration;
    let (rmin, rmax) = cal.patrol_radii_mm();
    let ins = &layout.instrument;
    for _ in 0..16 {
        let r = (rmin * rmin + rng.random::<f64>() * (rmax * rmax - rmin * rmin)).sqrt();
        let p = cal.centre_mm + Point2::polar(r, 360.0 * rng.random::<f64>());
        if let Ok(j) = cal.inverse(p, &ins.joint_ranges, ins.elbow, None) {
            return Some(j);
        }
    }
    None
}

fn clashes(
    layout: &Layout,
    nb: &tessera_geometry::Neighbours,
    i: usize,
    p: JointAngles,
    poses: &[Option<JointAngles>],
) -> bool {
    let ins = &layout.instrument;
    let c = ins.beta_capsule(&layout.robots[i].calibration, p);
    nb.fiducials[i]
        .iter()
        .any(|&f| c.clearance_to_disk(&layout.fiducials[f].keepout) < TARGET_CLEARANCE_MM)
        || nb.robots[i].iter().any(|&j| {
            poses[j].is_some_and(|q| {
                c.clearance_to(&ins.beta_capsule(&layout.robots[j].calibration, q))
                    < TARGET_CLEARANCE_MM
            })
        })
}

/// Random targets (see the module docs). Disabled robots get none; `fixed[i] = Some(pose)`
/// marks robots standing still at `pose` that targets must not touch.
pub fn random_targets(layout: &Layout, seed: u64, fixed: &[Option<JointAngles>]) -> TargetSet {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let nb = layout.neighbours();
    let n = layout.robots.len();
    let drawn: Vec<Option<JointAngles>> =
        (0..n).map(|i| random_pose(layout, i, &mut rng)).collect();
    let mut kept: Vec<Option<JointAngles>> =
        (0..n).map(|i| fixed.get(i).copied().flatten()).collect();
    let mut targets = vec![None; n];
    let mut removed = 0;
    for i in 0..n {
        if fixed.get(i).copied().flatten().is_some() {
            continue;
        }
        match drawn[i] {
            Some(p) if !clashes(layout, &nb, i, p, &kept) => {
                kept[i] = Some(p);
                targets[i] = Some(p);
            }
            _ => removed += 1,
        }
    }
    TargetSet {
        targets,
        removed,
        drawn: (0..n)
            .map(|i| drawn[i].filter(|_| fixed.get(i).copied().flatten().is_none()))
            .collect(),
    }
}

/// The benchmark's problem number `seed` (`tessera bench plan`, the `sdss_failures` example):
/// start from [`random_configuration`] with seed `100 + seed`, go to [`random_targets`] with
/// seed `200 + seed`, no robot disabled.
pub fn benchmark_request(layout: &Layout, seed: u64) -> PlanRequest {
    PlanRequest {
        current: random_configuration(layout, 100 + seed),
        targets: random_targets(layout, 200 + seed, &[]).targets,
        disabled: vec![false; layout.robots.len()],
    }
}

/// A random collision-free configuration to start from: every robot starts folded (beta at
/// the top of its range) with its alpha arm pointing along focal-plane direction 180 deg (a
/// folded state in which no two robots of either preset instrument touch), then, robot by
/// robot, takes a random pose from [`random_targets`]'s distribution if that pose is clear of
/// every neighbour's pose so far.
pub fn random_configuration(layout: &Layout, seed: u64) -> Vec<JointAngles> {
    let n = layout.robots.len();
    let nb = layout.neighbours();
    let r = layout.instrument.joint_ranges;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mid = 0.5 * (r.alpha_min_deg + r.alpha_max_deg);
    let mut poses: Vec<Option<JointAngles>> = layout
        .robots
        .iter()
        .map(|rb| {
            let a = tessera_geometry::wrap_alpha_into(
                180.0 - rb.calibration.alpha_zero_deg,
                &r,
                Some(mid),
            )
            .unwrap_or(mid);
            Some(JointAngles::new(a, r.beta_max_deg))
        })
        .collect();
    for i in 0..n {
        if let Some(p) = random_pose(layout, i, &mut rng) {
            let folded = poses[i].take();
            poses[i] = if clashes(layout, &nb, i, p, &poses) {
                folded
            } else {
                Some(p)
            };
        }
    }
    poses.into_iter().map(|p| p.unwrap_or_default()).collect()
}

fn fields(line: &str) -> Vec<&str> {
    line.split(',').map(str::trim).collect()
}

fn is_header(line: &str) -> bool {
    line.chars()
        .any(|c| c.is_ascii_alphabetic() && c != 'e' && c != 'E')
}

fn num(s: &str, what: &str, line: usize) -> Result<f64, InputError> {
    s.parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or_else(|| InputError::Line {
            line,
            message: format!("{what} '{s}' is not a finite number"),
        })
}

fn robot_index(s: &str, layout: &Layout, line: usize) -> Result<usize, InputError> {
    let i: usize = s.parse().map_err(|_| InputError::Line {
        line,
        message: format!("robot '{s}' is not a robot index"),
    })?;
    if i >= layout.robots.len() {
        return Err(InputError::Line {
            line,
            message: format!(
                "unknown robot {i}: the layout has robots 0..{}",
                layout.robots.len()
            ),
        });
    }
    Ok(i)
}

/// Read targets from CSV text: an optional header, then `robot,x_mm,y_mm` rows (focal-plane
/// fibre positions). Each is solved with the robot's calibration and the instrument's elbow
/// convention; robots not listed get no target. Errors name the line.
pub fn read_targets_csv(
    text: &str,
    layout: &Layout,
) -> Result<Vec<Option<JointAngles>>, InputError> {
    let mut out = vec![None; layout.robots.len()];
    let ins = &layout.instrument;
    for (line, i, p) in target_rows(text, layout)? {
        let j = layout.robots[i]
            .calibration
            .inverse(p, &ins.joint_ranges, ins.elbow, None)
            .map_err(|e| InputError::Line {
                line,
                message: format!("robot {i}: {e}"),
            })?;
        out[i] = Some(j);
    }
    Ok(out)
}

/// The positions of a `robot,x_mm,y_mm` file as [`read_targets_csv`] reads it, not solved:
/// one optional focal-plane position per robot of `layout` (the reconfiguration loop solves
/// them with its own calibration and reports an unreachable one per robot).
pub fn read_target_points_csv(
    text: &str,
    layout: &Layout,
) -> Result<Vec<Option<Point2>>, InputError> {
    let mut out = vec![None; layout.robots.len()];
    for (_, i, p) in target_rows(text, layout)? {
        out[i] = Some(p);
    }
    Ok(out)
}

/// The rows `(line, robot, position)` of a `robot,x_mm,y_mm` file: an optional header, `#`
/// comments, at least one row, every robot of `layout` at most once.
fn target_rows(text: &str, layout: &Layout) -> Result<Vec<(usize, usize, Point2)>, InputError> {
    let mut rows: Vec<(usize, usize, Point2)> = Vec::new();
    let mut seen = vec![false; layout.robots.len()];
    for (k, raw) in text.lines().enumerate() {
        let line = k + 1;
        let l = raw.trim();
        if l.is_empty()
            || l.starts_with('#')
            || (rows.is_empty() && is_header(l) && !l.starts_with(|c: char| c.is_ascii_digit()))
        {
            continue;
        }
        let f = fields(l);
        if f.len() != 3 {
            return Err(InputError::Line {
                line,
                message: format!("expected 3 fields robot,x_mm,y_mm, found {}", f.len()),
            });
        }
        let i = robot_index(f[0], layout, line)?;
        let p = Point2::new(num(f[1], "x_mm", line)?, num(f[2], "y_mm", line)?);
        if std::mem::replace(&mut seen[i], true) {
            return Err(InputError::Line {
                line,
                message: format!("robot {i} has a second target"),
            });
        }
        rows.push((line, i, p));
    }
    if rows.is_empty() {
        return Err(InputError::Empty);
    }
    Ok(rows)
}

/// Read poses from CSV text: optional header, then `robot,alpha_deg,beta_deg` rows. Robots not
/// listed keep `default[i]`.
pub fn read_poses_csv(
    text: &str,
    layout: &Layout,
    default: &[JointAngles],
) -> Result<Vec<JointAngles>, InputError> {
    let mut out = default.to_vec();
    let mut rows = 0;
    let r = &layout.instrument.joint_ranges;
    for (k, raw) in text.lines().enumerate() {
        let line = k + 1;
        let l = raw.trim();
        if l.is_empty()
            || l.starts_with('#')
            || (rows == 0 && is_header(l) && !l.starts_with(|c: char| c.is_ascii_digit()))
        {
            continue;
        }
        let f = fields(l);
        if f.len() != 3 {
            return Err(InputError::Line {
                line,
                message: format!(
                    "expected 3 fields robot,alpha_deg,beta_deg, found {}",
                    f.len()
                ),
            });
        }
        let i = robot_index(f[0], layout, line)?;
        let j = JointAngles::new(num(f[1], "alpha_deg", line)?, num(f[2], "beta_deg", line)?);
        if !r.contains(j, 1e-9) {
            return Err(InputError::Line {
                line,
                message: format!(
                    "robot {i}: angles ({}, {}) outside the joint ranges",
                    j.alpha_deg, j.beta_deg
                ),
            });
        }
        out[i] = j;
        rows += 1;
    }
    if rows == 0 {
        return Err(InputError::Empty);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tessera_geometry::InstrumentConfig;

    #[test]
    fn targets_are_seeded_and_clear() {
        let l = Layout::module(InstrumentConfig::tessera()).unwrap();
        let a = random_targets(&l, 7, &[]);
        let b = random_targets(&l, 7, &[]);
        assert_eq!(a, b);
        assert_ne!(a.targets, random_targets(&l, 8, &[]).targets);
        let nb = l.neighbours();
        for (i, j) in nb.pairs() {
            if let (Some(p), Some(q)) = (a.targets[i], a.targets[j]) {
                assert!(
                    l.beta_capsule(i, p)
                        .unwrap()
                        .clearance_to(&l.beta_capsule(j, q).unwrap())
                        >= TARGET_CLEARANCE_MM
                );
            }
        }
        assert_eq!(
            a.targets.iter().filter(|t| t.is_some()).count() + a.removed,
            63
        );
    }

    /// Only targets that collide with another target (or a fiducial or a fixed
    /// robot) are removed, and the higher index of a colliding pair loses. Nothing is removed
    /// to make room for robots left without a target (the planner parks those).
    #[test]
    fn only_pairs_colliding_at_the_targets_are_removed() {
        let l = Layout::sdss_v().unwrap();
        let nb = l.neighbours();
        let set = random_targets(&l, 5, &[]);
        let clash = |i: usize, p: JointAngles, j: usize, q: JointAngles| {
            l.beta_capsule(i, p)
                .unwrap()
                .clearance_to(&l.beta_capsule(j, q).unwrap())
                < TARGET_CLEARANCE_MM
        };
        let mut removed = 0;
        for i in 0..l.robots.len() {
            match (set.drawn[i], set.targets[i]) {
                (Some(d), Some(t)) => assert_eq!(d, t),
                (Some(d), None) => {
                    removed += 1;
                    let earlier = nb.robots[i]
                        .iter()
                        .any(|&j| j < i && set.targets[j].is_some_and(|q| clash(i, d, j, q)));
                    assert!(
                        earlier,
                        "robot {i} lost a target that collides with nothing"
                    );
                }
                (None, t) => {
                    removed += 1;
                    assert!(t.is_none());
                }
            }
        }
        assert_eq!(removed, set.removed);
        // About a quarter of SDSS-V's targets collide with an earlier one.
        assert!((100..180).contains(&removed), "{removed}");
    }

    #[test]
    fn csv_errors_name_the_line() {
        let l = Layout::module(InstrumentConfig::tessera()).unwrap();
        let c = l.robots[3].calibration.centre_mm;
        let ok = format!("robot,x_mm,y_mm\n3,{},{}\n", c.x_mm + 1.0, c.y_mm);
        let t = read_targets_csv(&ok, &l).unwrap();
        assert!(t[3].is_some() && t[4].is_none());
        let far = format!("robot,x_mm,y_mm\n3,{},{}\n", c.x_mm + 9.0, c.y_mm);
        assert!(matches!(
            read_targets_csv(&far, &l),
            Err(InputError::Line { line: 2, .. })
        ));
        assert!(matches!(
            read_targets_csv("robot,x,y\n99,0,0\n", &l),
            Err(InputError::Line { line: 2, .. })
        ));
        assert!(matches!(
            read_targets_csv("1,abc,0\n", &l),
            Err(InputError::Line { line: 1, .. })
        ));
        assert!(matches!(
            read_targets_csv("1,0\n", &l),
            Err(InputError::Line { line: 1, .. })
        ));
        assert!(matches!(read_targets_csv("", &l), Err(InputError::Empty)));
    }

    #[test]
    fn points_are_the_rows_the_solved_reader_reads() {
        let l = Layout::module(InstrumentConfig::tessera()).unwrap();
        let c = l.robots[3].calibration.centre_mm;
        let text = format!(
            "robot,x_mm,y_mm\n# comment\n3,{},{}\n7,{},{}\n",
            c.x_mm + 1.0,
            c.y_mm,
            c.x_mm + 9.0,
            c.y_mm
        );
        // Unsolved, robot 7's unreachable position is read as it is written.
        let p = read_target_points_csv(&text, &l).unwrap();
        assert_eq!(p[3], Some(Point2::new(c.x_mm + 1.0, c.y_mm)));
        assert_eq!(p[7], Some(Point2::new(c.x_mm + 9.0, c.y_mm)));
        assert_eq!(p.iter().filter(|x| x.is_some()).count(), 2);
        // Solved, it names robot 7's line.
        assert!(matches!(
            read_targets_csv(&text, &l),
            Err(InputError::Line { line: 4, .. })
        ));
        assert!(matches!(
            read_target_points_csv("3,0,0\n3,1,1\n", &l),
            Err(InputError::Line { line: 2, .. })
        ));
        assert!(matches!(
            read_target_points_csv("# nothing\n", &l),
            Err(InputError::Empty)
        ));
    }

    #[test]
    fn random_configuration_is_clear() {
        let l = Layout::sdss_v().unwrap();
        let poses = random_configuration(&l, 3);
        let nb = l.neighbours();
        for (i, j) in nb.pairs() {
            let c = l
                .beta_capsule(i, poses[i])
                .unwrap()
                .clearance_to(&l.beta_capsule(j, poses[j]).unwrap());
            assert!(c >= 0.0, "{i} {j} {c}");
        }
    }
}
