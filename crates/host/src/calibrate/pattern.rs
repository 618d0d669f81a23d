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
//! a step, so that every axis is seen approached from both sides at interleaved angles across
//! its whole range (backlash and gear scale then separate). Beta sweeps up and down between its
//! limits `beta_sweeps` times faster, so the beta angle varies independently of alpha (the two
//! arm lengths and the two zeros separate).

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
}

impl Default for PatternConfig {
    fn default() -> Self {
        Self {
            poses: 36,
            alpha_deg: [10.0, 350.0],
            beta_deg: [20.0, 170.0],
            beta_sweeps: 3,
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
