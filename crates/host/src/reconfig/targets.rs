//! Where the fibres should go: a CSV file of focal-plane positions, or random targets.

use tessera_geometry::{Layout, Point2};

/// Why a target file was refused (the planner's reader's error: it names the line).
pub type TargetError = tessera_planner::InputError;

/// Reads `robot,x_mm,y_mm` rows (optional header line, `#` comments) into one optional target
/// per robot of `layout`, with the planner's reader ([`tessera_planner::read_target_points_csv`],
/// the one reader of the format). Reachability is not checked here: an unreachable target is
/// reported per robot by the loop, and the other robots proceed.
pub fn read_targets_csv(text: &str, layout: &Layout) -> Result<Vec<Option<Point2>>, TargetError> {
    tessera_planner::read_target_points_csv(text, layout)
}

/// How far inside its nominal patrol annulus a random target stays, mm. The real arms differ
/// from the nominal ones by the calibration tolerance (10 um each, 1 sigma), so a target at
/// the nominal edge is out of reach for about half the robots: a fibre assigner keeps targets
/// inside what every robot can reach. 40 um is 3 sigma of the two arms' sum.
pub const REACH_MARGIN_MM: f64 = 0.04;

/// Random reachable, mutually collision-free targets (the planner's generator, seeded), as
/// focal-plane positions through the host's calibration, kept [`REACH_MARGIN_MM`] inside each
/// robot's patrol annulus.
pub fn random_targets(layout: &Layout, seed: u64) -> Vec<Option<Point2>> {
    let set = tessera_planner::random_targets(layout, seed, &[]);
    set.targets
        .iter()
        .zip(&layout.robots)
        .map(|(t, r)| {
            t.map(|j| {
                let c = r.calibration.centre_mm;
                let p = r.calibration.forward(j);
                let (rmin, rmax) = r.calibration.patrol_radii_mm();
                let d = (p - c).norm();
                let lo = rmin + REACH_MARGIN_MM;
                let hi = rmax - REACH_MARGIN_MM;
                if d > hi && d > 0.0 {
                    c + (p - c) * (hi / d)
                } else if d < lo {
                    // Near the centre: push out along the fibre's direction (any direction if
                    // it sits on the centre).
                    let u = if d > 1e-9 {
                        (p - c) * (1.0 / d)
                    } else {
                        Point2::new(1.0, 0.0)
                    };
                    c + u * lo
                } else {
                    p
                }
            })
        })
        .collect()
}

/// Writes targets as CSV (`robot,x_mm,y_mm`).
pub fn targets_csv(targets: &[Option<Point2>]) -> String {
    let mut s = String::from("robot,x_mm,y_mm\n");
    for (i, t) in targets.iter().enumerate() {
        if let Some(p) = t {
            s.push_str(&format!("{i},{:.6},{:.6}\n", p.x_mm, p.y_mm));
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use tessera_geometry::InstrumentConfig;

    #[test]
    fn malformed_files_name_the_line() {
        let l = Layout::module(InstrumentConfig::tessera()).unwrap();
        let ok = read_targets_csv("robot,x_mm,y_mm\n# c\n3, 1.5, -2\n", &l).unwrap();
        assert_eq!(ok[3], Some(Point2::new(1.5, -2.0)));
        let cases = [
            ("1,2\n", 1, "3 fields"),
            ("robot,x,y\n0,1,1\nfoo,1,1\n", 3, "not a robot index"),
            ("99,1,1\n", 1, "unknown robot 99"),
            ("0,1,nan\n", 1, "finite"),
            ("0,1,1\n\n0,2,2\n", 3, "second target"),
        ];
        for (text, line, what) in cases {
            match read_targets_csv(text, &l) {
                Err(TargetError::Line { line: got, message }) => {
                    assert_eq!(got, line, "{text}");
                    assert!(message.contains(what), "{message}");
                }
                other => panic!("{text}: {other:?}"),
            }
        }
        assert_eq!(read_targets_csv("# nothing\n", &l), Err(TargetError::Empty));
    }

    #[test]
    fn random_targets_round_trip_through_csv() {
        let l = Layout::module(InstrumentConfig::tessera()).unwrap();
        let t = random_targets(&l, 3);
        assert!(t.iter().filter(|x| x.is_some()).count() > 40);
        let back = read_targets_csv(&targets_csv(&t), &l).unwrap();
        for (a, b) in t.iter().zip(&back) {
            match (a, b) {
                (Some(a), Some(b)) => assert!(a.distance(*b) < 1e-5),
                (None, None) => {}
                _ => panic!(),
            }
        }
    }
}
