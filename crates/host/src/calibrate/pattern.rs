//! The campaign's pose pattern: the joint angles every robot visits, step by step.
//!
//! Every robot takes the same commanded joint angles at the same step. Two robots at the same
//! joint angles are translated copies of each other (to within their zero offsets), and a
//! copy translated by the lattice pitch (6.2 mm) cannot touch one whose whole arm lies within
//! a disk smaller than the pitch, so the pattern keeps the plane's arms apart by construction;
//! the planner still plans and the verifier still checks every step (robots held still,
//! disabled or failed break the symmetry).
//!
//! Alpha sweeps up over the first half of the steps and down over the second, offset by half
//! a step, across its whole range (gear scale and zero separate). Beta sweeps up and down
//! between its limits `beta_sweeps` times, so the beta angle varies independently of alpha
//! (the two arm lengths and the two zeros separate).
//!
//! The gear's play shows only in how a pose was approached, and the planner's paths do not
//! choose that (a via-fold path ends every beta move unfolding, negative). So each step ends
//! with its own final approach: the planner takes every robot to the pose offset by
//! [`PatternConfig::approach_deg`] against the step's approach direction, and a common short
//! move of every robot at once then covers the last stretch ([`PatternConfig::approach`]).
//! The directions alternate so that each axis is approached each way on half the steps,
//! independently of the other axis and of the sweeps.

use tessera_geometry::JointAngles;

/// Shape of the pattern.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PatternConfig {
    /// Steps (one image each). Default 36: twenty times more equations than the ten
    /// parameters per robot, each axis seen in each direction 18 times.
    pub poses: usize,
    /// Alpha range swept, deg. Default 10-350 (inside the 0-360 deg range, clear of the datum
    /// stop and of the wrap).
    pub alpha_deg: [f64; 2],
    /// Beta range swept, deg. Default 20-170: from nearly extended (the longest lever on both
    /// zeros) to nearly folded (where the fibre sits near the centre and the centre is seen
    /// almost directly); not fully extended, where neighbouring tips come closest.
    pub beta_deg: [f64; 2],
    /// Beta sweeps up and down over the whole pattern. Default 3: with 36 poses, beta climbs or
    /// falls 6 steps at a time while alpha climbs 18 and falls 18, so each alpha direction
    /// meets the whole beta range three times.
    pub beta_sweeps: usize,
    /// Length of every step's final approach, deg. Default 3: twice the largest play the host
    /// must expect (the twin's adversarial world draws 0.3-1.5 deg), so the gear always crosses
    /// its play and ends pressed on the flank of the approach.
    pub approach_deg: f64,
    /// Speed of the final approach, deg/s. Default 10: a velocity step from rest well inside
    /// the planner's 45 deg/s limit (`tessera_planner::MotionLimits`), 0.3 s for 3 deg.
    pub approach_speed_deg_s: f64,
}

impl Default for PatternConfig {
    fn default() -> Self {
        Self {
            poses: 36,
            alpha_deg: [10.0, 350.0],
            beta_deg: [20.0, 170.0],
            beta_sweeps: 3,
            approach_deg: 3.0,
            approach_speed_deg_s: 10.0,
        }
    }
}

impl PatternConfig {
    /// Checks the numbers.
    pub fn validate(&self) -> Result<(), String> {
        let ordered = |r: [f64; 2]| r[0].is_finite() && r[1].is_finite() && r[0] < r[1];
        if self.poses < 4 {
            return Err(format!(
                "a pattern of {} poses cannot see each axis both ways: give at least 4",
                self.poses
            ));
        }
        if !ordered(self.alpha_deg) || !ordered(self.beta_deg) {
            return Err(format!(
                "pattern ranges must be finite and increasing: alpha {:?}, beta {:?}",
                self.alpha_deg, self.beta_deg
            ));
        }
        if self.beta_sweeps == 0 {
            return Err("beta_sweeps must be at least 1".into());
        }
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !(positive(self.approach_deg) && positive(self.approach_speed_deg_s)) {
            return Err(format!(
                "the final approach must have a positive length and speed: {} deg at {} deg/s",
                self.approach_deg, self.approach_speed_deg_s
            ));
        }
        Ok(())
    }

    /// The poses, in visiting order.
    pub fn poses(&self) -> Vec<JointAngles> {
        let n = self.poses;
        let half = n.div_ceil(2);
        let [a0, a1] = self.alpha_deg;
        let [b0, b1] = self.beta_deg;
        // Alpha: up at a0 + i * step, down at a1 - (i + 1/2) * step.
        let a_step = (a1 - a0) / (half.max(2) - 1) as f64;
        // Beta: a triangle wave of `beta_sweeps` periods over the steps, sampled mid-step.
        let period = n as f64 / self.beta_sweeps as f64;
        (0..n)
            .map(|k| {
                let alpha = if k < half {
                    a0 + k as f64 * a_step
                } else {
                    a1 - ((k - half) as f64 + 0.5) * a_step
                };
                let phase = ((k as f64 + 0.5) / period).fract();
                let tri = 1.0 - (2.0 * phase - 1.0).abs();
                let beta = b0 + (b1 - b0) * tri;
                JointAngles::new(alpha.clamp(a0, a1), beta)
            })
            .collect()
    }
}

impl PatternConfig {
    /// Whether step `k` approaches its pose positive, per axis (alpha, beta): alpha
    /// alternates every step, beta every two, so the four combinations come in turn.
    pub fn approach(&self, k: usize) -> [bool; 2] {
        [k.is_multiple_of(2), (k / 2).is_multiple_of(2)]
    }

    /// Where the planner takes the robots at step `k`: `pose` offset by the approach length
    /// against the step's approach directions.
    pub fn pre_approach(&self, k: usize, pose: JointAngles) -> JointAngles {
        let d = self.approach(k).map(|p| {
            if p {
                -self.approach_deg
            } else {
                self.approach_deg
            }
        });
        JointAngles::new(pose.alpha_deg + d[0], pose.beta_deg + d[1])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_axis_is_seen_both_ways_across_its_range() {
        let cfg = PatternConfig::default();
        cfg.validate().unwrap();
        let p = cfg.poses();
        assert_eq!(p.len(), 36);
        let mut prev = JointAngles::new(1.0, 1.0);
        let mut up = [0, 0];
        let mut down = [0, 0];
        for j in &p {
            assert!((10.0..=350.0).contains(&j.alpha_deg), "{j:?}");
            assert!((20.0..=170.0).contains(&j.beta_deg), "{j:?}");
            for (k, d) in [j.alpha_deg - prev.alpha_deg, j.beta_deg - prev.beta_deg]
                .into_iter()
                .enumerate()
            {
                // Every step moves each axis well beyond any gear play.
                assert!(d.abs() > 5.0, "step {d} at {j:?}");
                if d > 0.0 {
                    up[k] += 1;
                } else {
                    down[k] += 1;
                }
            }
            prev = *j;
        }
        assert!(up.iter().chain(&down).all(|c| *c >= 12), "{up:?} {down:?}");
        let span = |f: fn(&JointAngles) -> f64| {
            p.iter().map(f).fold(f64::MIN, f64::max) - p.iter().map(f).fold(f64::MAX, f64::min)
        };
        assert!(span(|j| j.alpha_deg) > 300.0 && span(|j| j.beta_deg) > 120.0);
        let mut combos = [0; 4];
        for (k, pose) in p.iter().enumerate() {
            let [a, b] = cfg.approach(k);
            combos[usize::from(a) * 2 + usize::from(b)] += 1;
            let pre = cfg.pre_approach(k, *pose);
            let da = pose.alpha_deg - pre.alpha_deg;
            assert!((da.abs() - 3.0).abs() < 1e-12 && (da > 0.0) == a);
        }
        assert_eq!(combos, [9, 9, 9, 9]);
    }

    #[test]
    fn bad_patterns_are_refused() {
        let bad = [
            PatternConfig {
                poses: 3,
                ..PatternConfig::default()
            },
            PatternConfig {
                alpha_deg: [200.0, 100.0],
                ..PatternConfig::default()
            },
            PatternConfig {
                beta_sweeps: 0,
                ..PatternConfig::default()
            },
        ];
        for b in bad {
            assert!(b.validate().is_err(), "{b:?}");
        }
    }
}
