//! Manufacturing spread: every robot of the twin is its own part, drawn from the tolerance of
//! each physical parameter around the preset (the datasheet's nominal part).
//!
//! The firmware's factory configuration and the host know only the nominal part (the preset
//! of [`crate::params`], the paper's gear ratio, the catalogue backlash); the twin's physics runs
//! on the drawn truth. Nothing in this module is visible through CAN frames or camera pixels:
//! the host has to find each robot's behaviour out, as it would at the telescope.
//!
//! # The distributions
//!
//! None of the 4 mm parts has a tolerance table we could read (the paper gives none; the
//! maxon and Orbray sheets of the 4 mm motors were not available, see [`crate::params`]), so
//! every width below is an ASSUMPTION, stated with its reason where its field is declared, and
//! every one is a plain field: a measured spread replaces it value by value. Bounded
//! tolerances (a datasheet's "+/- x %", a machining tolerance) are uniform within their bounds;
//! frictions and stiffnesses, which spread by factors rather than by percentages, are
//! log-uniform between `1/f` and `f` times the nominal.
//!
//! The geometric truth (centre, arm lengths, alpha and beta zeros) is drawn by
//! [`tessera_geometry::Layout::perturb_calibration`] from its `CalibrationSpread`; a fibre
//! displaced in its ferrule is, to first order, a beta arm length error (along the arm) and a
//! beta zero error (across it), so it is covered by those two terms.
//!
//! # Determinism
//!
//! Each board draws its robots from its own ChaCha8 stream, seeded from the board's seed and a
//! salt of its own, so the ideal world's other streams (rotor offsets, unique ids, noise) are
//! the same with and without the spread.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::TwinError;
use crate::params::AxisParams;

/// Salt of the spread's stream (independent of the board's other draws).
const SPREAD_SALT: u64 = 0x7017_E6A2_C3D1_5B09;

/// Which world the twin builds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum World {
    /// Every robot is the nominal part; the host's defaults (backlash compensation, datum lead)
    /// then match every robot, as in the figures measured before the spread existed.
    Ideal,
    /// Every robot draws its own physics from [`AxisSpread::adversarial`]: the host's nominal
    /// defaults are wrong for each robot by a different amount.
    #[default]
    Adversarial,
}

impl World {
    /// The per-axis spread of this world.
    pub fn axis_spread(self) -> AxisSpread {
        match self {
            Self::Ideal => AxisSpread::none(),
            Self::Adversarial => AxisSpread::adversarial(),
        }
    }

    /// Lower-case name, as on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Ideal => "ideal",
            Self::Adversarial => "adversarial",
        }
    }
}

impl core::fmt::Display for World {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

impl core::str::FromStr for World {
    type Err = TwinError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "ideal" => Ok(Self::Ideal),
            "adversarial" => Ok(Self::Adversarial),
            other => Err(TwinError::UnknownPreset(format!(
                "world {other:?} (use \"ideal\" or \"adversarial\")"
            ))),
        }
    }
}

/// The tolerance of one parameter around its nominal value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Tolerance {
    /// The nominal value.
    Exact,
    /// `nominal * (1 + u)`, `u` uniform in `[-half_width, half_width]` (a "+/- x %" band).
    Relative {
        /// Half width, fraction of the nominal (0.1 = +/- 10 %).
        half_width: f64,
    },
    /// `nominal + u`, `u` uniform in `[-half_width, half_width]`, in the parameter's unit.
    Absolute {
        /// Half width, the parameter's unit.
        half_width: f64,
    },
    /// `nominal * f`, `ln f` uniform in `[-ln factor, ln factor]` (x 1/factor to x factor).
    Factor {
        /// Largest factor, >= 1.
        factor: f64,
    },
    /// Uniform in `[min, max]`, whatever the nominal (a spread the nominal does not centre).
    Range {
        /// Smallest value.
        min: f64,
        /// Largest value.
        max: f64,
    },
}

impl Tolerance {
    /// One draw around `nominal`.
    pub fn draw(&self, nominal: f64, rng: &mut impl Rng) -> f64 {
        match *self {
            Self::Exact => nominal,
            Self::Relative { half_width } if half_width > 0.0 => {
                nominal * (1.0 + rng.random_range(-half_width..=half_width))
            }
            Self::Absolute { half_width } if half_width > 0.0 => {
                nominal + rng.random_range(-half_width..=half_width)
            }
            Self::Factor { factor } if factor > 1.0 => {
                let l = factor.ln();
                nominal * rng.random_range(-l..=l).exp()
            }
            Self::Range { min, max } if max > min => rng.random_range(min..=max),
            Self::Range { min, .. } => min,
            Self::Relative { .. } | Self::Absolute { .. } | Self::Factor { .. } => nominal,
        }
    }

    /// Checks the tolerance's own numbers (the drawn part is validated by
    /// [`AxisParams::validate`]).
    pub fn validate(&self, name: &'static str) -> Result<(), TwinError> {
        let bad =
            |value: f64, why: &'static str| Err(TwinError::InvalidParameter { name, value, why });
        match *self {
            Self::Exact => Ok(()),
            Self::Relative { half_width }
                if !(half_width.is_finite() && (0.0..1.0).contains(&half_width)) =>
            {
                bad(half_width, "relative half width must lie in [0, 1)")
            }
            Self::Absolute { half_width } if !(half_width.is_finite() && half_width >= 0.0) => {
                bad(half_width, "absolute half width must be finite and >= 0")
            }
            Self::Factor { factor } if !(factor.is_finite() && factor >= 1.0) => {
                bad(factor, "factor must be finite and >= 1")
            }
            Self::Range { min, max } if !(min.is_finite() && max.is_finite() && min <= max) => {
                bad(max, "range must be finite with min <= max")
            }
            _ => Ok(()),
        }
    }
}

/// Tolerances of one axis's parameters, drawn independently for each axis of each robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisSpread {
    /// Phase resistance. ASSUMPTION: +/- 10 %: the winding of a 4 mm motor is wire a few tens
    /// of um thick, whose diameter tolerance alone moves the resistance by several percent, and
    /// micro-motor sheets quote resistance as a typical value.
    pub phase_resistance: Tolerance,
    /// Phase inductance. ASSUMPTION: +/- 15 % (turn count and air gap of an ironless winding).
    pub phase_inductance: Tolerance,
    /// Torque constant. ASSUMPTION: +/- 8 % (magnet remanence of one grade spreads by a few
    /// percent; the air gap of a 4 mm ironless motor by more).
    pub torque_constant: Tolerance,
    /// Rotor inertia. ASSUMPTION: +/- 5 % (magnet dimensions).
    pub rotor_inertia: Tolerance,
    /// Coulomb friction of the motor bearings. ASSUMPTION: x0.5 to x2 (sleeve bearings and
    /// their lubricant spread by factors, not percentages).
    pub motor_friction: Tolerance,
    /// Gear ratio. ASSUMPTION: +/- 0.02 %: a tooth-count ratio is exact, so this stands in
    /// for the transmission error the twin does not model as a function of angle (eccentric
    /// planet carriers, tooth errors), which a part-turn move sees as a ratio error: 0.02 % of
    /// 180 deg is 0.036 deg, 2.3 um at the 3.6 mm lever of the two arms.
    pub gear_ratio: Tolerance,
    /// Gear efficiency, absolute. ASSUMPTION: +/- 0.05 around the preset (assembly and
    /// lubricant of a four-stage planetary).
    pub gear_efficiency: Tolerance,
    /// Gear no-load (drag) torque. ASSUMPTION: x0.5 to x2, as the motor friction.
    pub gear_no_load_torque: Tolerance,
    /// Backlash at the joint, deg, total play. ASSUMPTION: 0.3 to 1.5 deg uniform, whatever
    /// the catalogue value: the play of a small multi-stage planetary depends on how its stages
    /// happened to mesh, and 0.3-1.5 deg is the range the host must cope with.
    pub backlash_deg: Tolerance,
    /// Angle of each hard stop (lower and upper, drawn independently), deg, absolute.
    /// ASSUMPTION: +/- 0.2 deg: a stop face placed to +/- 5 um at ~1.5 mm from the axis. The
    /// lower stop is the datum: its error moves the robot's joint zero, on top of the
    /// geometric zero error.
    pub stop_angle_deg: Tolerance,
    /// Stiffness of the hard-stop contact (stop, arm and gear wind-up). ASSUMPTION: x0.5 to x2
    /// (moulded stops, assembly preload); the datum lead the firmware assumes was calibrated on
    /// the nominal stiffness and moves with it.
    pub stop_stiffness: Tolerance,
    /// Coulomb friction of the joint bearing. ASSUMPTION: x0.5 to x2.
    pub joint_friction: Tolerance,
}

impl AxisSpread {
    /// No spread: every robot is the nominal part.
    pub const fn none() -> Self {
        Self {
            phase_resistance: Tolerance::Exact,
            phase_inductance: Tolerance::Exact,
            torque_constant: Tolerance::Exact,
            rotor_inertia: Tolerance::Exact,
            motor_friction: Tolerance::Exact,
            gear_ratio: Tolerance::Exact,
            gear_efficiency: Tolerance::Exact,
            gear_no_load_torque: Tolerance::Exact,
            backlash_deg: Tolerance::Exact,
            stop_angle_deg: Tolerance::Exact,
            stop_stiffness: Tolerance::Exact,
            joint_friction: Tolerance::Exact,
        }
    }

    /// The documented tolerances (each field's ASSUMPTION).
    pub const fn adversarial() -> Self {
        Self {
            phase_resistance: Tolerance::Relative { half_width: 0.10 },
            phase_inductance: Tolerance::Relative { half_width: 0.15 },
            torque_constant: Tolerance::Relative { half_width: 0.08 },
            rotor_inertia: Tolerance::Relative { half_width: 0.05 },
            motor_friction: Tolerance::Factor { factor: 2.0 },
            gear_ratio: Tolerance::Relative { half_width: 2e-4 },
            gear_efficiency: Tolerance::Absolute { half_width: 0.05 },
            gear_no_load_torque: Tolerance::Factor { factor: 2.0 },
            backlash_deg: Tolerance::Range { min: 0.3, max: 1.5 },
            stop_angle_deg: Tolerance::Absolute { half_width: 0.2 },
            stop_stiffness: Tolerance::Factor { factor: 2.0 },
            joint_friction: Tolerance::Factor { factor: 2.0 },
        }
    }

    /// Whether every tolerance is [`Tolerance::Exact`].
    pub fn is_none(&self) -> bool {
        *self == Self::none()
    }

    fn fields(&self) -> [(&'static str, Tolerance); 12] {
        [
            ("spread.phase_resistance", self.phase_resistance),
            ("spread.phase_inductance", self.phase_inductance),
            ("spread.torque_constant", self.torque_constant),
            ("spread.rotor_inertia", self.rotor_inertia),
            ("spread.motor_friction", self.motor_friction),
            ("spread.gear_ratio", self.gear_ratio),
            ("spread.gear_efficiency", self.gear_efficiency),
            ("spread.gear_no_load_torque", self.gear_no_load_torque),
            ("spread.backlash_deg", self.backlash_deg),
            ("spread.stop_angle_deg", self.stop_angle_deg),
            ("spread.stop_stiffness", self.stop_stiffness),
            ("spread.joint_friction", self.joint_friction),
        ]
    }

    /// Checks every tolerance.
    pub fn validate(&self) -> Result<(), TwinError> {
        self.fields().iter().try_for_each(|(n, t)| t.validate(n))
    }

    /// One part drawn around `nominal`. Efficiency is kept within (0, 1] and the backlash at
    /// or above zero whatever the tolerance; the result is validated.
    pub fn draw(&self, nominal: &AxisParams, rng: &mut impl Rng) -> Result<AxisParams, TwinError> {
        let mut p = *nominal;
        let m = &mut p.motor;
        m.phase_resistance_ohm = self.phase_resistance.draw(m.phase_resistance_ohm, rng);
        m.phase_inductance_h = self.phase_inductance.draw(m.phase_inductance_h, rng);
        m.torque_constant_nm_per_a = self.torque_constant.draw(m.torque_constant_nm_per_a, rng);
        m.rotor_inertia_kg_m2 = self.rotor_inertia.draw(m.rotor_inertia_kg_m2, rng);
        m.friction_nm = self.motor_friction.draw(m.friction_nm, rng);
        let g = &mut p.gear;
        g.ratio = self.gear_ratio.draw(g.ratio, rng);
        g.efficiency = self
            .gear_efficiency
            .draw(g.efficiency, rng)
            .clamp(0.05, 1.0);
        g.no_load_torque_nm = self.gear_no_load_torque.draw(g.no_load_torque_nm, rng);
        g.backlash_deg = self.backlash_deg.draw(g.backlash_deg, rng).max(0.0);
        let j = &mut p.joint;
        j.stop_min_deg = self.stop_angle_deg.draw(j.stop_min_deg, rng);
        j.stop_max_deg = self.stop_angle_deg.draw(j.stop_max_deg, rng);
        j.stop_stiffness_nm_per_rad = self.stop_stiffness.draw(j.stop_stiffness_nm_per_rad, rng);
        j.friction_nm = self.joint_friction.draw(j.friction_nm, rng);
        p.validate()?;
        Ok(p)
    }

    /// The (alpha, beta) parts of `count` robots of one board, from the board's `seed`.
    pub fn draw_board(
        &self,
        nominal: &[AxisParams; 2],
        count: usize,
        seed: u64,
    ) -> Result<Vec<[AxisParams; 2]>, TwinError> {
        self.validate()?;
        if self.is_none() {
            return Ok(vec![*nominal; count]);
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ SPREAD_SALT);
        (0..count)
            .map(|_| {
                Ok([
                    self.draw(&nominal[0], &mut rng)?,
                    self.draw(&nominal[1], &mut rng)?,
                ])
            })
            .collect()
    }
}

impl Default for AxisSpread {
    /// No spread (the twin's physics tests measure the nominal part); the adversarial world
    /// is chosen explicitly with [`World::Adversarial`].
    fn default() -> Self {
        Self::none()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::JointParams;

    fn nominal() -> [AxisParams; 2] {
        [
            AxisParams::orbray(JointParams::alpha()),
            AxisParams::orbray(JointParams::beta()),
        ]
    }

    #[test]
    fn no_spread_gives_the_nominal_part() {
        let parts = AxisSpread::none().draw_board(&nominal(), 21, 3).unwrap();
        assert!(parts.iter().all(|p| *p == nominal()));
    }

    #[test]
    fn adversarial_parts_differ_stay_valid_and_cover_the_backlash_range() {
        let parts = AxisSpread::adversarial()
            .draw_board(&nominal(), 400, 11)
            .unwrap();
        let backlash: Vec<f64> = parts
            .iter()
            .flatten()
            .map(|a| a.gear.backlash_deg)
            .collect();
        let (lo, hi) = backlash
            .iter()
            .fold((f64::MAX, f64::MIN), |(l, h), b| (l.min(*b), h.max(*b)));
        assert!(
            (0.3..0.35).contains(&lo) && hi <= 1.5 && hi > 1.45,
            "{lo} {hi}"
        );
        let k: Vec<f64> = parts
            .iter()
            .flatten()
            .map(|a| a.joint.stop_stiffness_nm_per_rad / 2.0)
            .collect();
        assert!(k.iter().all(|f| (0.5..=2.0).contains(f)));
        assert!(k.iter().any(|f| *f < 0.6) && k.iter().any(|f| *f > 1.7));
        let r: Vec<f64> = parts
            .iter()
            .map(|p| p[0].motor.phase_resistance_ohm)
            .collect();
        assert!(r.iter().all(|r| (9.0..=11.0).contains(r)));
        assert!(parts[0] != parts[1] && parts[0][0] != parts[0][1]);
        for p in parts.iter().flatten() {
            p.validate().unwrap();
        }
    }

    #[test]
    fn draws_are_seeded() {
        let s = AxisSpread::adversarial();
        let a = s.draw_board(&nominal(), 21, 5).unwrap();
        assert_eq!(a, s.draw_board(&nominal(), 21, 5).unwrap());
        assert_ne!(a, s.draw_board(&nominal(), 21, 6).unwrap());
    }

    #[test]
    fn bad_tolerances_are_named() {
        let mut s = AxisSpread::adversarial();
        s.stop_stiffness = Tolerance::Factor { factor: 0.5 };
        let e = s.draw_board(&nominal(), 1, 1).unwrap_err().to_string();
        assert!(e.contains("spread.stop_stiffness"), "{e}");
        s.stop_stiffness = Tolerance::Relative { half_width: 1.5 };
        assert!(s.validate().is_err());
        assert!("ideal".parse::<World>().is_ok());
        assert!(
            "real"
                .parse::<World>()
                .unwrap_err()
                .to_string()
                .contains("adversarial")
        );
    }
}
