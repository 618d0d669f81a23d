//! One iteration's look at the focal plane: FVC exposures, metrology, the joint estimate of
//! where every fibre is ([`super::estimate`]), and the accuracy figures of the report.

use std::time::Instant;

use tessera_geometry::Point2;
use tessera_metrology::pipeline::{
    MeasureRequest, Measurement, RobotStatus as SpotStatus, measure,
};

use super::estimate::{EstimateReport, Estimator, FiducialSighting, RobotSighting};
use super::execute::Loop;
use super::{Accuracy, FiberViewCamera, LoopProgress, ReconfigError};

/// What one iteration saw.
pub(super) struct Observation {
    /// Per robot: the estimated fibre position now, mm (robots seen and not failed).
    pub estimates: Vec<Option<Point2>>,
    /// Per robot: the estimate's 1-sigma per axis, um.
    pub sigma_um: Vec<f64>,
    /// Estimate minus target of targeted robots, um.
    pub estimated_err: Vec<f64>,
    /// True position minus target (simulations), um.
    pub true_err: Vec<f64>,
    /// Estimate minus true position (simulations), um.
    pub estimate_minus_true: Vec<f64>,
    /// Raw FVC measurement (last exposure) minus true position (simulations), um.
    pub raw_minus_true: Vec<f64>,
    /// `(robot, target, true position or estimate)`.
    pub residuals: Vec<(usize, Point2, Point2)>,
    /// The estimator's figures.
    pub fit: EstimateReport,
    /// Camera time spent rendering (a simulation's, not the host's processing), s.
    pub camera_s: f64,
}

impl Loop<'_> {
    /// Takes the iteration's exposures, measures them, adds them to `est` and solves it.
    pub(super) fn observe(
        &mut self,
        fvc: &mut dyn FiberViewCamera,
        est: &mut Estimator,
        targets: &[Option<Point2>],
        k: usize,
        progress: &mut dyn LoopProgress,
    ) -> Result<Observation, ReconfigError> {
        let n = self.current.len();
        let layout = &self.fp.layout;
        // Where the host expects each spot: its target, else where its model puts it.
        let expected: Vec<Point2> = (0..n)
            .map(|r| {
                targets[r]
                    .filter(|_| !self.failures.contains_key(&r))
                    .unwrap_or_else(|| layout.robots[r].calibration.forward(self.current[r]))
            })
            .collect();
        let request = MeasureRequest::from_layout(layout, Some(&expected), Some(&self.current))?;
        let exposures = self.cfg.exposures_at(k);
        let mut camera_s = 0.0;
        let mut measure_s = 0.0;
        let mut seen = vec![false; n];
        let mut raw: Vec<Option<Point2>> = vec![None; n];
        for x in 0..exposures {
            progress.phase(k, "expose");
            let t_cam = Instant::now();
            let image = fvc.expose((k * exposures + x) as u64)?;
            camera_s += t_cam.elapsed().as_secs_f64();
            progress.phase(k, "measure");
            let m = measure(&image, fvc.model(), &request, &self.cfg.measure)?;
            measure_s += m.timings.total_s;
            let (robots, fids) = self.sightings(&m, fvc.model().optics.pixel_scale_mm);
            for s in &robots {
                seen[s.robot] = true;
                raw[s.robot] = Some(Point2::new(s.measured_mm[0], s.measured_mm[1]));
            }
            est.add_exposure(&robots, &fids);
        }
        for r in 0..n {
            if !seen[r] && targets[r].is_some() && !self.failures.contains_key(&r) {
                self.fail(r, "measure", format!("fibre not found in FVC image {k}"));
                est.exclude(r);
            }
        }
        let t_solve = Instant::now();
        let fit = est.solve();
        let solve_s = t_solve.elapsed().as_secs_f64();
        tracing::debug!(
            iteration = k,
            measure_s,
            solve_s,
            solver_iterations = fit.iterations,
            "observe: metrology and estimate (host CPU, wall)"
        );
        // The simulation's truth is the camera's (a simulation's) time, not the host's.
        let t_truth = Instant::now();
        let truth = fvc.truth();
        camera_s += t_truth.elapsed().as_secs_f64();
        let mut obs = Observation {
            estimates: vec![None; n],
            sigma_um: vec![f64::INFINITY; n],
            estimated_err: Vec::new(),
            true_err: Vec::new(),
            estimate_minus_true: Vec::new(),
            raw_minus_true: Vec::new(),
            residuals: Vec::new(),
            fit: fit.clone(),
            camera_s,
        };
        for r in 0..n {
            if self.failures.contains_key(&r) {
                continue;
            }
            let Some(e) = fit.robots.get(r).copied().flatten() else {
                continue;
            };
            let p = Point2::new(e.position_mm[0], e.position_mm[1]);
            obs.estimates[r] = Some(p);
            obs.sigma_um[r] = e.sigma_um;
            let Some(t) = targets[r] else { continue };
            obs.estimated_err.push(p.distance(t) * 1e3);
            let tp = truth
                .as_ref()
                .and_then(|v| v.get(r).copied().flatten())
                .map(|q| Point2::new(q[0], q[1]));
            if let Some(tp) = tp {
                obs.true_err.push(tp.distance(t) * 1e3);
                obs.estimate_minus_true.push(tp.distance(p) * 1e3);
                if let Some(m) = raw[r] {
                    obs.raw_minus_true.push(tp.distance(m) * 1e3);
                }
            }
            obs.residuals.push((r, t, tp.unwrap_or(p)));
        }
        Ok(obs)
    }

    /// The robots and fiducials of one measurement, as the estimator takes them.
    fn sightings(
        &self,
        m: &Measurement,
        pixel_scale_mm: f64,
    ) -> (Vec<RobotSighting>, Vec<FiducialSighting>) {
        let layout = &self.fp.layout;
        let robots = m
            .robots
            .iter()
            .filter(|rm| rm.status != SpotStatus::Missing && !self.failures.contains_key(&rm.robot))
            .filter_map(|rm| {
                let p = rm.position_mm?;
                let cal = layout.robots.get(rm.robot)?.calibration;
                let model = cal.forward(*self.current.get(rm.robot)?);
                Some(RobotSighting {
                    robot: rm.robot,
                    measured_mm: p,
                    sigma_mm: rm.sigma_mm.unwrap_or(0.002),
                    model_mm: [model.x_mm, model.y_mm],
                })
            })
            .collect();
        let fit = &m.fiducials.fit;
        let fids = m
            .fiducials
            .pairs
            .iter()
            .zip(&fit.residuals_mm)
            .zip(&fit.used)
            .filter(|(_, used)| **used)
            .filter_map(|(((cat, spot), res), _)| {
                let f = layout.fiducials.get(*cat)?;
                let s = m.spots.get(*spot)?;
                Some(FiducialSighting {
                    at_mm: [f.keepout.centre.x_mm, f.keepout.centre.y_mm],
                    residual_mm: *res,
                    sigma_mm: 0.5 * (s.spot.sigma_px[0] + s.spot.sigma_px[1]) * pixel_scale_mm,
                })
            })
            .collect();
        (robots, fids)
    }
}

/// Accuracy of a set of errors (empty: `None`).
pub(super) fn stats(errors_um: &[f64], tol_um: f64) -> Option<Accuracy> {
    (!errors_um.is_empty()).then(|| Accuracy::of(errors_um, tol_um))
}
