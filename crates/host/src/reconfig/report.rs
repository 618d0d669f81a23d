//! The reconfiguration report: accuracy and time per iteration, failures, and SVG plots.

use std::fmt::Write as _;

use tessera_geometry::Point2;

/// Accuracy of one set of fibre errors.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Accuracy {
    /// Robots counted.
    pub count: usize,
    /// RMS error, um.
    pub rms_um: f64,
    /// 90th percentile, um.
    pub p90_um: f64,
    /// Largest, um.
    pub max_um: f64,
    /// Fraction within the tolerance.
    pub within: f64,
}

impl Accuracy {
    /// Statistics of `errors_um` against `tol_um`.
    pub fn of(errors_um: &[f64], tol_um: f64) -> Self {
        if errors_um.is_empty() {
            return Self::default();
        }
        let mut v = errors_um.to_vec();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        let rms = (v.iter().map(|e| e * e).sum::<f64>() / n as f64).sqrt();
        // Nearest-rank percentile.
        let p90 = v[((0.9 * n as f64).ceil() as usize).clamp(1, n) - 1];
        Self {
            count: n,
            rms_um: rms,
            p90_um: p90,
            max_um: v[n - 1],
            within: v.iter().filter(|e| **e <= tol_um).count() as f64 / n as f64,
        }
    }
}

/// Time of one iteration, s.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TimeSplit {
    /// Planning (host CPU, wall clock).
    pub planning_s: f64,
    /// Trajectory upload (bus clock, longest segment).
    pub upload_s: f64,
    /// Motion until every robot is idle (bus clock, longest segment).
    pub motion_s: f64,
    /// FVC exposure and readout.
    pub fvc_s: f64,
    /// Measurement and corrections (host CPU, wall clock).
    pub processing_s: f64,
}

impl TimeSplit {
    /// Sum.
    pub fn total_s(&self) -> f64 {
        self.planning_s + self.upload_s + self.motion_s + self.fvc_s + self.processing_s
    }
}

/// A robot that dropped out, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct Failure {
    /// Robot index.
    pub robot: usize,
    /// Bus address, if it has one.
    pub node: Option<String>,
    /// Where it dropped out (`target`, `plan`, `upload`, `move`, `measure`, ...).
    pub stage: String,
    /// The message.
    pub reason: String,
}

/// One iteration: the blind move (0) or a correction (1, 2, ...), and the image after it.
#[derive(Debug, Clone, PartialEq)]
pub struct IterationReport {
    /// 0 = blind move.
    pub index: usize,
    /// Robots moved.
    pub moved: usize,
    /// Robots whose correction the verifier held this iteration (they kept their pose).
    pub held: usize,
    /// Corrections that wrapped across the alpha range end (planned full-turn moves).
    pub wraps: usize,
    /// Accuracy the loop believes (its estimate of each fibre against the target).
    pub measured: Accuracy,
    /// True accuracy (simulations).
    pub truth: Option<Accuracy>,
    /// Error of the loop's estimate, |estimate - true| (simulations).
    pub measurement: Option<Accuracy>,
    /// Error of the raw FVC measurement of the last image, |measured - true| (simulations):
    /// centroid noise plus that exposure's turbulence.
    pub raw_measurement: Option<Accuracy>,
    /// RMS per axis of the turbulence fitted at the robots in the last image, um (`None`:
    /// no turbulence fit).
    pub turbulence_fit_rms_um: Option<f64>,
    /// Solver iterations of the estimate.
    pub estimator_iterations: usize,
    /// Time.
    pub time: TimeSplit,
    /// `(robot, target, position)`: true position where known, else measured.
    pub residuals: Vec<(usize, Point2, Point2)>,
    /// Failures so far.
    pub failures: usize,
    /// Per robot, what the host knows after this iteration's move (never the simulation's
    /// truth): what the robot database's move history logs and a refit learns from.
    pub poses: Vec<RobotPose>,
}

/// One robot after one iteration's move, as the host knows it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotPose {
    /// Joint angles it was commanded (as it reported them back).
    pub commanded: tessera_geometry::JointAngles,
    /// Per axis: whether its last motion was positive (`None`: it has not moved in this loop).
    pub approach_positive: [Option<bool>; 2],
    /// The loop's estimate of its fibre (`None`: not seen, or out of the loop).
    pub estimate_mm: Option<Point2>,
}

impl RobotPose {
    /// Every robot's pose from the loop's state.
    pub(super) fn all(
        current: &[tessera_geometry::JointAngles],
        last_dir: &[[f64; 2]],
        estimates: &[Option<Point2>],
    ) -> Vec<Self> {
        let dir = |d: f64| (d != 0.0).then_some(d > 0.0);
        current
            .iter()
            .enumerate()
            .map(|(r, j)| Self {
                commanded: *j,
                approach_positive: last_dir
                    .get(r)
                    .map_or([None; 2], |d| [dir(d[0]), dir(d[1])]),
                estimate_mm: estimates.get(r).copied().flatten(),
            })
            .collect()
    }
}

/// The whole run.
#[derive(Debug, Clone, PartialEq)]
pub struct ReconfigReport {
    /// Layout name.
    pub layout: String,
    /// Robots in the layout.
    pub robots: usize,
    /// Robots with a target.
    pub targeted: usize,
    /// Tolerance, um.
    pub tolerance_um: f64,
    /// The blind move's planning and upload when they were done before the start
    /// ([`super::ReconfigConfig::preload_blind`]): not in [`Self::total_s`].
    pub preload: Option<TimeSplit>,
    /// Iterations.
    pub iterations: Vec<IterationReport>,
    /// Robots that dropped out.
    pub failures: Vec<Failure>,
}

impl ReconfigReport {
    /// Total simulated (or real) time, s.
    pub fn total_s(&self) -> f64 {
        self.iterations.iter().map(|i| i.time.total_s()).sum()
    }

    /// The final accuracy (true where known), over the robots measured.
    pub fn final_accuracy(&self) -> Option<Accuracy> {
        self.iterations
            .last()
            .map(|i| i.truth.unwrap_or(i.measured))
    }

    /// Fraction of the robots with a target that ended within the tolerance: robots that
    /// dropped out or were not measured count as outside (0 when no robot has a target).
    pub fn within_of_targeted(&self) -> f64 {
        let Some(a) = self.final_accuracy() else {
            return 0.0;
        };
        if self.targeted == 0 {
            return 0.0;
        }
        let inside = (a.within * a.count as f64).round();
        inside / self.targeted as f64
    }

    /// The text report.
    pub fn text(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "reconfiguration of `{}`: {} robots, {} with a target, tolerance {} um",
            self.layout, self.robots, self.targeted, self.tolerance_um
        );
        let _ = writeln!(
            s,
            "{:>4} {:>6} {:>4} {:>4} | {:>8} {:>8} {:>8} | {:>8} {:>8} {:>8} | {:>6} {:>6} {:>6} {:>6} {:>6} {:>6}",
            "iter",
            "moved",
            "held",
            "wrap",
            "est rms",
            "est p90",
            "est<=",
            "true rms",
            "true p90",
            "true<=",
            "plan",
            "upload",
            "motion",
            "fvc",
            "proc",
            "total"
        );
        if let Some(p) = &self.preload {
            let _ = writeln!(
                s,
                "{:>4} {:>6} {:>4} {:>4} | {:>8} {:>8} {:>8} | {:>8} {:>8} {:>8} | {:>6.2} {:>6.3} {:>6} {:>6} {:>6} {:>6}",
                "pre",
                "",
                "",
                "",
                "",
                "",
                "",
                "",
                "",
                "",
                p.planning_s,
                p.upload_s,
                "-",
                "-",
                "-",
                "-"
            );
        }
        let mut elapsed = 0.0;
        for it in &self.iterations {
            let t = &it.time;
            elapsed += t.total_s();
            let (tr, tp, tw) = it.truth.map_or(("-".into(), "-".into(), "-".into()), |a| {
                (
                    format!("{:.2}", a.rms_um),
                    format!("{:.2}", a.p90_um),
                    format!("{:.2}%", 100.0 * a.within),
                )
            });
            let _ = writeln!(
                s,
                "{:>4} {:>6} {:>4} {:>4} | {:>8.2} {:>8.2} {:>7.2}% | {:>8} {:>8} {:>8} | {:>6.2} {:>6.3} {:>6.2} {:>6.2} {:>6.2} {:>6.2}",
                if it.index == 0 {
                    "blind".to_string()
                } else {
                    format!("c{}", it.index)
                },
                it.moved,
                it.held,
                it.wraps,
                it.measured.rms_um,
                it.measured.p90_um,
                100.0 * it.measured.within,
                tr,
                tp,
                tw,
                t.planning_s,
                t.upload_s,
                t.motion_s,
                t.fvc_s,
                t.processing_s,
                elapsed
            );
        }
        let _ = writeln!(
            s,
            "total time {:.2} s from the sync start (planning and processing: host CPU of this machine; upload and motion: bus clock)",
            self.total_s()
        );
        if let Some(p) = &self.preload {
            let _ = writeln!(
                s,
                "preloaded before the start, while the previous field is observed: blind plan {:.2} s + upload {:.2} s (not in the total; with them {:.2} s)",
                p.planning_s,
                p.upload_s,
                self.total_s() + p.total_s()
            );
        }
        if let Some(a) = self.final_accuracy() {
            let _ = writeln!(
                s,
                "final: {:.2}% of {} robots with a target within {} um ({} of {} measured: {}); measured robots RMS {:.2} um, p90 {:.2} um, max {:.2} um",
                100.0 * self.within_of_targeted(),
                self.targeted,
                self.tolerance_um,
                a.count,
                self.targeted,
                if a.count >= self.targeted {
                    "none dropped out".to_string()
                } else {
                    format!(
                        "{} dropped out or unmeasured, counted as outside",
                        self.targeted - a.count
                    )
                },
                a.rms_um,
                a.p90_um,
                a.max_um
            );
        }
        if let Some(it) = self.iterations.last() {
            if let Some(m) = it.raw_measurement {
                let _ = writeln!(
                    s,
                    "FVC raw measurement error (measured - true, last image): RMS {:.2} um, p90 {:.2} um, max {:.2} um",
                    m.rms_um, m.p90_um, m.max_um
                );
            }
            if let Some(m) = it.measurement {
                let _ = writeln!(
                    s,
                    "loop's estimate error (estimate - true, all images): RMS {:.2} um, p90 {:.2} um, max {:.2} um{}",
                    m.rms_um,
                    m.p90_um,
                    m.max_um,
                    it.turbulence_fit_rms_um.map_or(String::new(), |t| format!(
                        "; turbulence fitted in the last image {t:.2} um RMS per axis ({} solver iterations)",
                        it.estimator_iterations
                    ))
                );
            }
        }
        if self.failures.is_empty() {
            let _ = writeln!(s, "no robot dropped out");
        } else {
            let _ = writeln!(
                s,
                "{} robots dropped out (the others proceeded):",
                self.failures.len()
            );
            for f in self.failures.iter().take(50) {
                let _ = writeln!(
                    s,
                    "  robot {} ({}) at {}: {}",
                    f.robot,
                    f.node.as_deref().unwrap_or("-"),
                    f.stage,
                    f.reason
                );
            }
            if self.failures.len() > 50 {
                let _ = writeln!(s, "  ... and {} more", self.failures.len() - 50);
            }
        }
        s
    }

    /// Residual quiver over the focal plane of iteration `k` (arrows target -> fibre,
    /// magnified; red outside the tolerance).
    pub fn quiver_svg(&self, k: usize) -> String {
        let Some(it) = self.iterations.get(k) else {
            return String::new();
        };
        let pts: Vec<Point2> = it.residuals.iter().map(|r| r.1).collect();
        let (mut lo, mut hi) = (
            Point2::new(f64::MAX, f64::MAX),
            Point2::new(f64::MIN, f64::MIN),
        );
        for p in &pts {
            lo = Point2::new(lo.x_mm.min(p.x_mm), lo.y_mm.min(p.y_mm));
            hi = Point2::new(hi.x_mm.max(p.x_mm), hi.y_mm.max(p.y_mm));
        }
        if pts.is_empty() {
            lo = Point2::ORIGIN;
            hi = Point2::new(1.0, 1.0);
        }
        let span = (hi.x_mm - lo.x_mm).max(hi.y_mm - lo.y_mm).max(1.0);
        let pad = span * 0.05;
        let w = 800.0;
        let sc = w / (span + 2.0 * pad);
        let x = |p: Point2| (p.x_mm - lo.x_mm + pad) * sc;
        let y = |p: Point2| w - (p.y_mm - lo.y_mm + pad) * sc;
        // Magnify so that the tolerance is ~ a third of the robot pitch.
        let mag = 6.2 / 3.0 / (self.tolerance_um * 1e-3);
        let mut s = format!(
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n",
            h = w + 40.0
        );
        for (_, t, p) in &it.residuals {
            let d = *p - *t;
            let e_um = d.norm() * 1e3;
            let tip = *t + d * mag;
            let colour = if e_um <= self.tolerance_um {
                "#1565c0"
            } else {
                "#d32f2f"
            };
            let _ = writeln!(
                s,
                "<line x1=\"{:.2}\" y1=\"{:.2}\" x2=\"{:.2}\" y2=\"{:.2}\" stroke=\"{colour}\" stroke-width=\"1.2\"/><circle cx=\"{:.2}\" cy=\"{:.2}\" r=\"1.5\" fill=\"{colour}\"/>",
                x(*t),
                y(*t),
                x(tip),
                y(tip),
                x(tip),
                y(tip)
            );
        }
        // Scale: an arrow of the tolerance's length.
        let bar = self.tolerance_um * 1e-3 * mag * sc;
        let _ = writeln!(
            s,
            "<line x1=\"{:.1}\" y1=\"{:.1}\" x2=\"{:.1}\" y2=\"{:.1}\" stroke=\"black\" stroke-width=\"2\"/><text x=\"{:.1}\" y=\"{:.1}\" font-family=\"sans-serif\" font-size=\"12\">{} um</text>",
            w - 20.0 - bar,
            w - 10.0,
            w - 20.0,
            w - 10.0,
            w - 20.0 - bar,
            w - 14.0,
            self.tolerance_um
        );
        let label = if k == 0 {
            "blind move".to_string()
        } else {
            format!("correction {k}")
        };
        let _ = writeln!(
            s,
            "<text x=\"10\" y=\"{:.0}\" font-family=\"sans-serif\" font-size=\"14\">{} residuals after the {label} (arrow = {:.0}x magnified, red &gt; {} um); {} robots</text>\n</svg>",
            w + 28.0,
            self.layout,
            mag,
            self.tolerance_um,
            it.residuals.len()
        );
        s
    }

    /// Histogram of the residuals of iteration `k`, um.
    pub fn histogram_svg(&self, k: usize) -> String {
        let Some(it) = self.iterations.get(k) else {
            return String::new();
        };
        let e: Vec<f64> = it
            .residuals
            .iter()
            .map(|r| (r.2 - r.1).norm() * 1e3)
            .collect();
        let max = e.iter().copied().fold(self.tolerance_um * 2.0, f64::max);
        let bins = 40usize;
        let bw = max / bins as f64;
        let mut h = vec![0usize; bins];
        for v in &e {
            let b = ((v / bw) as usize).min(bins - 1);
            h[b] += 1;
        }
        let top = h.iter().copied().max().unwrap_or(1).max(1) as f64;
        let (w, ht, m) = (640.0, 320.0, 40.0);
        let mut s = format!(
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{}\" viewBox=\"0 0 {w} {}\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n",
            ht + 2.0 * m,
            ht + 2.0 * m
        );
        let bar_w = (w - 2.0 * m) / bins as f64;
        for (i, c) in h.iter().enumerate() {
            let bh = *c as f64 / top * ht;
            let lo = i as f64 * bw;
            let colour = if lo + bw <= self.tolerance_um {
                "#1565c0"
            } else {
                "#d32f2f"
            };
            let _ = writeln!(
                s,
                "<rect x=\"{:.2}\" y=\"{:.2}\" width=\"{:.2}\" height=\"{:.2}\" fill=\"{colour}\"/>",
                m + i as f64 * bar_w,
                m + ht - bh,
                bar_w * 0.9,
                bh
            );
        }
        // Axes: counts up the left, residual along the bottom with ticks.
        let _ = writeln!(
            s,
            "<line x1=\"{m}\" y1=\"{:.2}\" x2=\"{:.2}\" y2=\"{:.2}\" stroke=\"black\"/><line x1=\"{m}\" y1=\"{m}\" x2=\"{m}\" y2=\"{:.2}\" stroke=\"black\"/><text x=\"4\" y=\"{:.0}\" font-family=\"sans-serif\" font-size=\"11\">{top}</text><text x=\"4\" y=\"{:.0}\" font-family=\"sans-serif\" font-size=\"11\">robots</text>",
            m + ht,
            w - m,
            m + ht,
            m + ht,
            m + 4.0,
            m + 16.0
        );
        let step = [
            0.5, 1.0, 2.0, 2.5, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0,
        ]
        .into_iter()
        .find(|st| max / st <= 10.0)
        .unwrap_or(1000.0);
        let mut v = 0.0;
        while v <= max + 1e-9 {
            let x = m + v / bw * bar_w;
            let _ = writeln!(
                s,
                "<line x1=\"{x:.2}\" y1=\"{:.2}\" x2=\"{x:.2}\" y2=\"{:.2}\" stroke=\"black\"/><text x=\"{:.2}\" y=\"{:.2}\" font-family=\"sans-serif\" font-size=\"11\">{v}</text>",
                m + ht,
                m + ht + 5.0,
                x - 6.0,
                m + ht + 17.0
            );
            v += step;
        }
        let tx = m + self.tolerance_um / bw * bar_w;
        let _ = writeln!(
            s,
            "<line x1=\"{tx:.2}\" y1=\"{m}\" x2=\"{tx:.2}\" y2=\"{:.2}\" stroke=\"black\" stroke-dasharray=\"4 3\"/>\n<text x=\"{m}\" y=\"{:.0}\" font-family=\"sans-serif\" font-size=\"13\">residual after iteration {k}, um ({} robots); dashed: the {} um tolerance</text>\n</svg>",
            m + ht,
            ht + 1.85 * m,
            e.len(),
            self.tolerance_um
        );
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accuracy_statistics() {
        let a = Accuracy::of(&[1.0, 2.0, 3.0, 4.0, 10.0, 1.0, 1.0, 1.0, 1.0, 1.0], 5.0);
        assert_eq!(a.count, 10);
        assert!((a.within - 0.9).abs() < 1e-12);
        assert_eq!(a.p90_um, 4.0);
        assert_eq!(a.max_um, 10.0);
        assert!((a.rms_um - (135.0f64 / 10.0).sqrt()).abs() < 1e-12);
        assert_eq!(Accuracy::of(&[], 5.0).count, 0);
    }

    /// 7 of 63 robots measured, all within: the summary is over the 63 asked, not the 7.
    #[test]
    fn final_figure_counts_every_robot_with_a_target() {
        let measured = Accuracy::of(&[1.0; 7], 5.0);
        let it = IterationReport {
            index: 0,
            moved: 7,
            held: 0,
            wraps: 0,
            measured,
            truth: None,
            measurement: None,
            raw_measurement: None,
            turbulence_fit_rms_um: None,
            estimator_iterations: 0,
            time: TimeSplit::default(),
            residuals: Vec::new(),
            failures: 56,
            poses: Vec::new(),
        };
        let mut rep = ReconfigReport {
            layout: "module".into(),
            robots: 63,
            targeted: 63,
            tolerance_um: 5.0,
            preload: None,
            iterations: vec![it],
            failures: Vec::new(),
        };
        assert!((rep.within_of_targeted() - 7.0 / 63.0).abs() < 1e-12);
        let text = rep.text();
        assert!(text.contains("final: 11.11% of 63 robots"), "{text}");
        assert!(text.contains("56 dropped out"), "{text}");
        assert!(!text.contains("100.00% of"), "{text}");
        rep.targeted = 0;
        assert_eq!(rep.within_of_targeted(), 0.0);
    }
}
