//! A robot's navigation field: time to the fold over its own joint space, around obstacles.
//!
//! A robot that the greedy choice leaves stuck (every step toward the fold is blocked) needs to
//! know which way round its neighbours to go, including "back out a little, turn alpha, fold"
//! and which alpha direction runs into the hard stop. This is the idea of the decentralised
//! navigation functions of the EPFL positioner work (Makarem et al.), computed here
//! numerically: Dijkstra over a grid of the robot's (alpha, beta), with the cells where its arm
//! touches a neighbour's (where that neighbour would come to rest), a fixed robot or a
//! fiducial removed, and edge costs in seconds at full speed on both axes at once. The field
//! only steers; every step is still checked exactly.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use tessera_geometry::{Capsule, Disk, JointAngles, JointRanges, Point2};

use crate::motion::collide::Body;

/// Grid spacing of the simulation's fields, deg (both axes; adjusted so the range ends are
/// grid lines).
pub(crate) const CELL_DEG: f64 = 5.0;

/// What the field's robot must avoid and where it should go.
pub(crate) struct FieldSpec<'a> {
    pub(crate) body: &'a Body,
    pub(crate) obstacles: &'a [Capsule],
    pub(crate) disks: &'a [Disk],
    pub(crate) ranges: &'a JointRanges,
    /// Preferred fold alpha, deg (the exact goal alpha when `exact_beta_deg` is set).
    pub(crate) goal_alpha_deg: f64,
    /// Seconds of cost per deg of alpha away from the preferred fold alpha at the fold.
    pub(crate) alpha_weight_s_per_deg: f64,
    /// A goal pose that is not the fold: its beta (the field then leads to exactly
    /// (`goal_alpha_deg`, this)).
    pub(crate) exact_beta_deg: Option<f64>,
    /// Full speeds, deg/s.
    pub(crate) speed_deg_s: [f64; 2],
    /// Grid spacing, deg ([`CELL_DEG`] for the simulation; finer where a route is followed).
    pub(crate) cell_deg: f64,
}

/// The field: seconds to the fold from each grid node (infinite where blocked or cut off).
#[derive(Debug, Clone)]
pub(crate) struct Field {
    a0: f64,
    da: f64,
    na: usize,
    b0: f64,
    db: f64,
    nb: usize,
    cost: Vec<f32>,
    speed: [f64; 2],
    /// The obstacles it was built around.
    pub(crate) obstacles: Vec<Capsule>,
}

/// Which grid nodes leave the robot clear of the obstacles. The capsule at a node is built
/// from unit vectors computed once per alpha and per beta (angle-sum formulas instead of a
/// sine and cosine per node), and for each alpha only the obstacles within reach of that
/// elbow position are tested.
fn free_nodes(
    spec: &FieldSpec<'_>,
    obstacles: &[&Capsule],
    disks: &[&Disk],
    (na, da): (usize, f64),
    (nb, db): (usize, f64),
) -> Vec<bool> {
    let r = spec.ranges;
    let cal = &spec.body.cal;
    let shape = &spec.body.shape;
    let unit = |deg: f64| {
        let (s, c) = deg.to_radians().sin_cos();
        Point2::new(c, s)
    };
    let ua: Vec<Point2> = (0..na)
        .map(|k| unit(r.alpha_min_deg + k as f64 * da + cal.alpha_zero_deg))
        .collect();
    let ub: Vec<Point2> = (0..nb)
        .map(|k| unit(r.beta_min_deg + k as f64 * db + cal.beta_zero_deg))
        .collect();
    let (s0, s1) = (
        shape.start_from_elbow_mm,
        cal.beta_arm_mm + shape.end_beyond_fibre_mm,
    );
    let mut free = vec![true; na * nb];
    let mut near: Vec<&Capsule> = Vec::with_capacity(obstacles.len());
    let mut near_disks: Vec<&Disk> = Vec::with_capacity(disks.len());
    for (ia, a) in ua.iter().enumerate() {
        let elbow = cal.centre_mm + *a * cal.alpha_arm_mm;
        let arm = Disk {
            centre: elbow,
            radius_mm: s1 + shape.radius_mm,
        };
        near.clear();
        near.extend(
            obstacles
                .iter()
                .copied()
                .filter(|o| o.clearance_to_disk(&arm) <= 0.0),
        );
        near_disks.clear();
        near_disks.extend(
            disks
                .iter()
                .copied()
                .filter(|d| d.centre.distance(elbow) <= arm.radius_mm + d.radius_mm),
        );
        if near.is_empty() && near_disks.is_empty() {
            continue;
        }
        for (ib, b) in ub.iter().enumerate() {
            let dir = Point2::new(
                a.x_mm * b.x_mm - a.y_mm * b.y_mm,
                a.y_mm * b.x_mm + a.x_mm * b.y_mm,
            );
            let c = Capsule {
                a: elbow + dir * s0,
                b: elbow + dir * s1,
                radius_mm: shape.radius_mm,
            };
            free[ib * na + ia] = near.iter().all(|o| c.clearance_to(o) > 0.0)
                && near_disks.iter().all(|d| c.clearance_to_disk(d) > 0.0);
        }
    }
    free
}

impl Field {
    pub(crate) fn build(spec: &FieldSpec<'_>) -> Self {
        let r = spec.ranges;
        let grid = |lo: f64, hi: f64| {
            let n = (((hi - lo) / spec.cell_deg.max(0.5)).ceil() as usize).max(1) + 1;
            (n, (hi - lo) / (n - 1) as f64)
        };
        let (na, da) = grid(r.alpha_min_deg, r.alpha_max_deg);
        let (nb, db) = grid(r.beta_min_deg, r.beta_max_deg);
        let centre = spec.body.centre();
        let reach = spec.body.reach(r.beta_min_deg, r.beta_max_deg);
        let near = Disk {
            centre,
            radius_mm: reach,
        };
        let obstacles: Vec<&Capsule> = spec
            .obstacles
            .iter()
            .filter(|c| c.clearance_to_disk(&near) < 0.0)
            .collect();
        let disks: Vec<&Disk> = spec
            .disks
            .iter()
            .filter(|d| d.centre.distance(centre) < reach + d.radius_mm)
            .collect();
        let free = free_nodes(spec, &obstacles, &disks, (na, da), (nb, db));
        let mut cost = vec![f32::INFINITY; na * nb];
        let mut heap = BinaryHeap::new();
        let key = |c: f32| Reverse((c * 1.0e4) as u64);
        let (va, vb) = (spec.speed_deg_s[0], spec.speed_deg_s[1]);
        let mut seed = |k: usize, c: f32| {
            if free[k] && c < cost[k] {
                cost[k] = c;
                heap.push((key(c), k));
            }
        };
        match spec.exact_beta_deg {
            None => {
                for ia in 0..na {
                    let a = r.alpha_min_deg + ia as f64 * da;
                    let c = spec.alpha_weight_s_per_deg * (a - spec.goal_alpha_deg).abs();
                    seed((nb - 1) * na + ia, c as f32);
                }
            }
            Some(gb) => {
                // The nodes round the goal pose, each costing the time from it to the goal.
                let fa = (spec.goal_alpha_deg - r.alpha_min_deg) / da;
                let fb = (gb - r.beta_min_deg) / db;
                for ia in [fa.floor(), fa.ceil()] {
                    for ib in [fb.floor(), fb.ceil()] {
                        let (ia, ib) = (
                            ia.clamp(0.0, (na - 1) as f64),
                            ib.clamp(0.0, (nb - 1) as f64),
                        );
                        let c = ((ia - fa).abs() * da / va).max((ib - fb).abs() * db / vb);
                        seed(ib as usize * na + ia as usize, c as f32);
                    }
                }
            }
        }
        let step = |dia: i64, dib: i64| {
            ((dia.abs() as f64 * da / va).max(dib.abs() as f64 * db / vb)) as f32
        };
        while let Some((Reverse(kc), k)) = heap.pop() {
            let c = cost[k];
            if (c * 1.0e4) as u64 != kc {
                continue;
            }
            let (ia, ib) = ((k % na) as i64, (k / na) as i64);
            for dia in -1..=1i64 {
                for dib in -1..=1i64 {
                    let (ja, jb) = (ia + dia, ib + dib);
                    if (dia, dib) == (0, 0)
                        || ja < 0
                        || jb < 0
                        || ja >= na as i64
                        || jb >= nb as i64
                    {
                        continue;
                    }
                    let j = jb as usize * na + ja as usize;
                    if !free[j] {
                        continue;
                    }
                    let cj = c + step(dia, dib);
                    if cj < cost[j] {
                        cost[j] = cj;
                        heap.push((key(cj), j));
                    }
                }
            }
        }
        Self {
            a0: r.alpha_min_deg,
            da,
            na,
            b0: r.beta_min_deg,
            db,
            nb,
            cost,
            speed: spec.speed_deg_s,
            obstacles: spec.obstacles.to_vec(),
        }
    }

    /// Seconds to the fold from `p`: bilinear over the surrounding grid nodes that are not
    /// blocked; if all four are, the nearest reachable node within two cells plus the time to
    /// get there; `None` if there is none.
    pub(crate) fn value(&self, p: JointAngles) -> Option<f64> {
        self.bilinear(p).or_else(|| self.nearest(p))
    }

    /// The grid nodes down the field from `p` to where it is lowest (the goal): from the
    /// reachable node nearest `p` (within two cells), each step to the lowest of the eight
    /// neighbours; `None` if no node near `p` reaches the goal. A route to follow, not a
    /// checked one: only the nodes are known clear.
    pub(crate) fn descend(&self, p: JointAngles) -> Option<Vec<JointAngles>> {
        let fa = (p.alpha_deg - self.a0) / self.da;
        let fb = (p.beta_deg - self.b0) / self.db;
        let (ca, cb) = (fa.round() as i64, fb.round() as i64);
        let inside = |a: i64, b: i64| a >= 0 && b >= 0 && a < self.na as i64 && b < self.nb as i64;
        let at = |a: i64, b: i64| self.cost[b as usize * self.na + a as usize];
        let mut start: Option<(f64, i64, i64)> = None;
        for ja in ca - 2..=ca + 2 {
            for jb in cb - 2..=cb + 2 {
                if !inside(ja, jb) || !at(ja, jb).is_finite() {
                    continue;
                }
                let d = ((ja as f64 - fa).abs() * self.da / self.speed[0])
                    .max((jb as f64 - fb).abs() * self.db / self.speed[1]);
                let v = f64::from(at(ja, jb)) + d;
                if start.is_none_or(|s| v < s.0) {
                    start = Some((v, ja, jb));
                }
            }
        }
        let (_, mut a, mut b) = start?;
        let node = |a: i64, b: i64| {
            JointAngles::new(self.a0 + a as f64 * self.da, self.b0 + b as f64 * self.db)
        };
        let mut out = vec![node(a, b)];
        // Costs fall strictly along the way, so this ends within the node count.
        for _ in 0..self.na * self.nb {
            let here = at(a, b);
            let next = (-1..=1i64)
                .flat_map(|da| (-1..=1i64).map(move |db| (a + da, b + db)))
                .filter(|&(x, y)| inside(x, y) && (x, y) != (a, b))
                .min_by(|p, q| at(p.0, p.1).total_cmp(&at(q.0, q.1)));
            match next {
                Some((x, y)) if at(x, y) < here => {
                    (a, b) = (x, y);
                    out.push(node(a, b));
                }
                _ => return Some(out),
            }
        }
        Some(out)
    }

    fn nearest(&self, p: JointAngles) -> Option<f64> {
        let fa = (p.alpha_deg - self.a0) / self.da;
        let fb = (p.beta_deg - self.b0) / self.db;
        let (ca, cb) = (fa.round() as i64, fb.round() as i64);
        let mut best: Option<f64> = None;
        for ja in ca - 2..=ca + 2 {
            for jb in cb - 2..=cb + 2 {
                if ja < 0 || jb < 0 || ja >= self.na as i64 || jb >= self.nb as i64 {
                    continue;
                }
                let c = self.cost[jb as usize * self.na + ja as usize];
                if !c.is_finite() {
                    continue;
                }
                let d = ((ja as f64 - fa).abs() * self.da / self.speed[0])
                    .max((jb as f64 - fb).abs() * self.db / self.speed[1]);
                let v = f64::from(c) + d;
                if best.is_none_or(|b| v < b) {
                    best = Some(v);
                }
            }
        }
        best
    }

    fn bilinear(&self, p: JointAngles) -> Option<f64> {
        let fa = ((p.alpha_deg - self.a0) / self.da).clamp(0.0, (self.na - 1) as f64);
        let fb = ((p.beta_deg - self.b0) / self.db).clamp(0.0, (self.nb - 1) as f64);
        let (ia, ib) = (
            (fa.floor() as usize).min(self.na.saturating_sub(2)),
            (fb.floor() as usize).min(self.nb.saturating_sub(2)),
        );
        let (ua, ub) = (fa - ia as f64, fb - ib as f64);
        let mut sum = 0.0;
        let mut w = 0.0;
        for (ja, wa) in [(ia, 1.0 - ua), (ia + 1, ua)] {
            for (jb, wb) in [(ib, 1.0 - ub), (ib + 1, ub)] {
                if ja >= self.na || jb >= self.nb {
                    continue;
                }
                let c = self.cost[jb * self.na + ja];
                let wt = wa * wb + 1e-6;
                if c.is_finite() {
                    sum += wt * f64::from(c);
                    w += wt;
                }
            }
        }
        (w > 0.0).then(|| sum / w)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tessera_geometry::{BetaArmShape, Point2, RobotCalibration};

    #[test]
    fn field_goes_round_an_obstacle() {
        let body = Body {
            cal: RobotCalibration::nominal(Point2::ORIGIN, 7.4, 15.0),
            shape: BetaArmShape {
                start_from_elbow_mm: 0.0,
                end_beyond_fibre_mm: 0.0,
                radius_mm: 2.0,
            },
        };
        let ranges = JointRanges {
            alpha_min_deg: 0.0,
            alpha_max_deg: 360.0,
            beta_min_deg: 0.0,
            beta_max_deg: 180.0,
        };
        // A post just counter-clockwise of the extended arm (alpha 90, beta 0 points +y): folding
        // by beta alone would sweep into it.
        let post = Capsule {
            a: Point2::new(-8.0, 16.0),
            b: Point2::new(-8.0, 16.0),
            radius_mm: 1.0,
        };
        let spec = FieldSpec {
            body: &body,
            obstacles: &[post],
            disks: &[],
            ranges: &ranges,
            goal_alpha_deg: 90.0,
            alpha_weight_s_per_deg: 0.0,
            exact_beta_deg: None,
            speed_deg_s: [180.0, 180.0],
            cell_deg: CELL_DEG,
        };
        let f = Field::build(&spec);
        let start = f.value(JointAngles::new(90.0, 0.0)).unwrap();
        let folded = f.value(JointAngles::new(90.0, 180.0)).unwrap();
        assert!(folded < 1e-3, "{folded}");
        // Straight beta folding would take 1 s; the way round costs more but exists.
        assert!(start > 1.0 && start.is_finite(), "{start}");
        // Turning alpha clockwise first (away from the post) is downhill.
        assert!(f.value(JointAngles::new(70.0, 10.0)).unwrap() < start);
        // Its route down: from next to the start to a folded node, every node clear.
        let route = f.descend(JointAngles::new(90.0, 0.0)).unwrap();
        let last = route.last().unwrap();
        assert!((last.beta_deg - 180.0).abs() < 1e-9, "{last:?}");
        assert!(route.len() > 3);
        for q in &route {
            assert!(body.capsule(*q).clearance_to(&post) > 0.0, "{q:?}");
        }
        let clear = FieldSpec {
            obstacles: &[],
            ..spec
        };
        let g = Field::build(&clear);
        assert!((g.value(JointAngles::new(90.0, 0.0)).unwrap() - 1.0).abs() < 0.05);
    }
}
