//! Configuration: motor, drive, detection and node parameters, with the defaults' sources.
//!
//! Every field carries its unit in its name. Values are validated when written
//! ([`AxisConfig::validate`]); the tick only ever sees a valid configuration. Rows marked
//! ASSUMPTION in `PARAMETERS.md` are defaults here, configurable over CAN (`config_write`) and
//! saved in flash (`config_save`).

use crate::units::ANGLE_UNITS_PER_DEG;

/// Modulation of the three phase voltages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Modulation {
    /// Space-vector (min-max zero-sequence injection): 15 % more voltage than sinusoidal.
    #[default]
    SpaceVector,
    /// Plain sinusoidal duties around 50 %.
    Sinusoidal,
}

/// Parameters of one axis. The defaults are the nominal part (the paper's gear ratio, the
/// ASSUMPTION rows of `PARAMETERS.md`), the same for every robot of a build: a robot's own
/// gear, motor, stops and backlash differ from them, and only measurements written over CAN
/// (`config_write`) make the configuration the robot's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisConfig {
    /// Gear ratio (paper: 280:1 Maxon, 337:1 Orbray). Default 337, the catalogue ratio of the
    /// Orbray head.
    pub gear_ratio: f32,
    /// Motor pole pairs. ASSUMPTION: 1 (the 4 mm ironless motors have a two-pole magnet).
    pub pole_pairs: u8,
    /// Phase resistance, ohm: turns current limits into voltage amplitudes (open loop:
    /// `V = I R` at standstill). ASSUMPTION: 10 ohm, typical of 4 mm micro motors.
    pub phase_resistance_ohm: f32,
    /// Phase current amplitude while moving, mA. ASSUMPTION.
    pub drive_current_ma: u16,
    /// Phase current amplitude held after a move (rotor lock), mA. ASSUMPTION.
    pub hold_current_ma: u16,
    /// Go-to speed limit, joint deg/s. ASSUMPTION.
    pub max_speed_deg_s: f32,
    /// Go-to acceleration limit, joint deg/s^2. ASSUMPTION.
    pub max_accel_deg_s2: f32,
    /// Collision threshold: rise of the per-tick DC-link current above the move's free-motion
    /// baseline, mA (see [`crate::detect`]: the paper's absolute "above the largest load
    /// current, below the stall current" has no room in open-loop voltage drive, where the
    /// stall current equals the standstill current). Default 4 mA, from the twin: the pole
    /// slips of a blocked arm rise 5-8 mA above the baseline at 30-180 deg/s, free moves at
    /// most 3.3 mA (the planner's 45 deg/s velocity steps ring the rotor); see BENCHMARKS.md.
    pub collision_threshold_ma: u16,
    /// Ticks above the collision threshold, within the detector's 64-tick window, before
    /// braking (paper: "sustained"). Default 3: one pole slip of a blocked arm stays above the
    /// 4 mA threshold for 3 ticks or more at 5-30 deg/s (slips every 427-71 ticks), and the
    /// slips come every 12 ticks at 180 deg/s; free moves reach 0 such ticks (twin).
    pub collision_ticks: u16,
    /// Phase current during a datum, mA (the drive current: the slip excursion scales with the
    /// amplitude squared, and the wind-up at the slip with the pull-out torque).
    pub datum_current_ma: u16,
    /// Joint speed during a datum, deg/s. Default 30: the first-slip excursion does not grow
    /// with speed (it is the rotor's own spring-back, twin at 10-180 deg/s), so the slowest
    /// speed that keeps a full -360 deg sweep short wins on timing: one tick is 5 deg
    /// electrical, 0.015 deg of joint, 0.9 um at the 3.6 mm fibre lever (12 s for 360 deg).
    pub datum_speed_deg_s: f32,
    /// Excursion of the per-tick current from the sweep's free-motion baseline (learnt per
    /// sextant-phase bin, [`crate::detect::PhaseBaseline`]), either sign, that marks the
    /// stall's first pole slip, mA. Default 3: the free sweep deviates from that baseline by
    /// the reading noise (0.15 mA rms) and +/-0.25 mA of residual ripple, the first slip by -6
    /// then +5 mA (twin); margin for 5x the assumed ADC noise.
    pub datum_threshold_ma: u16,
    /// Longest datum travel toward the stop, joint-angle units (paper: -360 deg; + 10 deg margin).
    pub datum_travel: i32,
    /// Electrical angle by which the stator field, at the instant the first slip crosses the
    /// datum threshold, leads the rotor as it sits at the unloaded stop (joint zero), degrees.
    /// It covers the stop's wind-up at the pull-out torque (~0.3 deg of joint, ~100 deg
    /// electrical), the load angle at the slip and the detector's timing. Default -63.9:
    /// calibrated against the twin's orbray motor at 30 deg/s and 150 mA (mean of 42-252
    /// datums, sd 0.4; twin test `datum_calibration`). It moves with the hard stop's stiffness
    /// (x2: -45 deg), the motor (maxon: -26 deg) and the datum speed: a bench or FVC
    /// measurement replaces it over CAN (`DatumPeakLead`).
    pub datum_peak_lead_deg: f32,
    /// Joint angle the axis backs off to after its datum, joint-angle units.
    pub datum_backoff: i32,
    /// Lower joint limit, joint-angle units (0 = the hard stop).
    pub joint_min: i32,
    /// Upper joint limit, joint-angle units. Default 360 deg (alpha, a full turn: the paper's
    /// theta-phi SCARA); [`Config::default`] gives beta [`BETA_JOINT_MAX_DEG`].
    pub joint_max: i32,
    /// Gear backlash, joint-angle units: the motor travels this much further when the motion
    /// reverses to the negative direction (slewed at the speed limit). Default 0: a robot's
    /// play is its own (the paper: "mechanical backlash ... must be mitigated"), so the host
    /// writes its compensation at commissioning, from the catalogue value or a measurement.
    pub backlash: i32,
    /// Modulation.
    pub modulation: Modulation,
}

impl Default for AxisConfig {
    fn default() -> Self {
        Self {
            gear_ratio: 337.0,
            pole_pairs: 1,
            phase_resistance_ohm: 10.0,
            drive_current_ma: 150,
            hold_current_ma: 60,
            max_speed_deg_s: 30.0,
            max_accel_deg_s2: 300.0,
            collision_threshold_ma: 4,
            collision_ticks: 3,
            datum_current_ma: 150,
            datum_speed_deg_s: 30.0,
            datum_threshold_ma: 3,
            datum_travel: 370 * ANGLE_UNITS_PER_DEG,
            datum_peak_lead_deg: -63.9,
            datum_backoff: ANGLE_UNITS_PER_DEG,
            joint_min: 0,
            joint_max: 360 * ANGLE_UNITS_PER_DEG,
            backlash: 0,
            modulation: Modulation::SpaceVector,
        }
    }
}

/// Why a configuration value was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConfigError {
    /// The named field is outside its range.
    OutOfRange(&'static str),
}

impl core::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::OutOfRange(field) => write!(f, "configuration value {field} out of range"),
        }
    }
}

fn check(ok: bool, field: &'static str) -> Result<(), ConfigError> {
    if ok {
        Ok(())
    } else {
        Err(ConfigError::OutOfRange(field))
    }
}

impl AxisConfig {
    /// Checks every field's range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check(
            self.gear_ratio >= 1.0 && self.gear_ratio <= 10_000.0,
            "gear_ratio",
        )?;
        check((1..=16).contains(&self.pole_pairs), "pole_pairs")?;
        check(
            self.phase_resistance_ohm > 0.01 && self.phase_resistance_ohm < 1000.0,
            "phase_resistance",
        )?;
        check(
            self.max_speed_deg_s > 0.0 && self.max_speed_deg_s <= 655.0,
            "max_speed",
        )?;
        check(
            self.max_accel_deg_s2 > 0.0 && self.max_accel_deg_s2 <= 6553.5,
            "max_accel",
        )?;
        check(
            self.datum_speed_deg_s > 0.0 && self.datum_speed_deg_s <= 655.0,
            "datum_speed",
        )?;
        check(self.collision_ticks >= 1, "collision_ticks")?;
        check(
            self.datum_travel > 0 && self.datum_travel <= 720 * ANGLE_UNITS_PER_DEG,
            "datum_travel",
        )?;
        check(
            self.datum_peak_lead_deg > -360.0 && self.datum_peak_lead_deg < 360.0,
            "datum_peak_lead",
        )?;
        check(self.joint_min < self.joint_max, "joint_limits")?;
        check(
            (0..=10 * ANGLE_UNITS_PER_DEG).contains(&self.backlash),
            "backlash",
        )?;
        Ok(())
    }

    /// Motor electrical turns per joint-angle unit.
    pub fn electrical_turns_per_unit(&self) -> f32 {
        self.electrical_turns_per_unit_f64() as f32
    }

    /// The same in `f64`, for the exact fixed-point conversion.
    pub fn electrical_turns_per_unit_f64(&self) -> f64 {
        f64::from(self.gear_ratio) * f64::from(self.pole_pairs)
            / (360.0 * f64::from(ANGLE_UNITS_PER_DEG))
    }
}

/// Parameters of the node and its current-sense chain.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NodeConfig {
    /// Motor rail, volt (DESIGN.md: the board's 6 V rail).
    pub motor_rail_v: f32,
    /// Current-sense scale, mA per ADC code. ASSUMPTION: 0.1 ohm shunt, INA gain 20, 12-bit ADC
    /// on 3.3 V -> 3300 / 4096 / (20 x 0.1) = 0.403 mA per code.
    pub current_ma_per_code: f32,
    /// Residual offset between the CDS signal and reference samples, codes.
    pub current_offset_codes: i16,
    /// First-order low-pass after the CDS difference: `y += (x - y) / 2^shift` (0 = none).
    pub current_filter_shift: u8,
    /// Temperature above which moves are refused, 0.1 degC. ASSUMPTION: 70 degC board limit.
    pub over_temperature_decic: i16,
    /// Supply voltage below which the joint angles are saved (paper: 2.9 V).
    pub brownout_mv: u16,
    /// Ticks skipped per executed tick in low-power mode (0: tick stopped).
    pub low_power_tick_divider: u8,
    /// Bootloader wait for a boot request, ms (read by the bootloader).
    pub boot_window_ms: u16,
}

impl Default for NodeConfig {
    fn default() -> Self {
        Self {
            motor_rail_v: 6.0,
            current_ma_per_code: 0.403,
            current_offset_codes: 0,
            current_filter_shift: 2,
            over_temperature_decic: 700,
            brownout_mv: 2900,
            low_power_tick_divider: 0,
            boot_window_ms: 200,
        }
    }
}

impl NodeConfig {
    /// Checks every field's range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check(
            self.motor_rail_v > 0.5 && self.motor_rail_v < 60.0,
            "motor_rail",
        )?;
        check(
            self.current_ma_per_code > 0.0 && self.current_ma_per_code < 100.0,
            "current_scale",
        )?;
        check(self.current_filter_shift <= 8, "current_filter_shift")?;
        check((1700..=3600).contains(&self.brownout_mv), "brownout_mv")?;
        Ok(())
    }
}

/// Upper joint limit of beta in the factory configuration, deg: the paper's theta-phi arm
/// folds from 0 to 180 deg (a patrol disk of radius `l_alpha + l_beta`), 2 deg short of the
/// nominal upper stop at 182 deg.
pub const BETA_JOINT_MAX_DEG: i32 = 180;

/// The whole configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Config {
    /// Alpha, then beta.
    pub axes: [AxisConfig; 2],
    /// Node parameters.
    pub node: NodeConfig,
}

impl Default for Config {
    /// The factory configuration of a nominal robot: both axes [`AxisConfig::default`], beta
    /// limited to its half turn.
    fn default() -> Self {
        let beta = AxisConfig {
            joint_max: BETA_JOINT_MAX_DEG * ANGLE_UNITS_PER_DEG,
            ..AxisConfig::default()
        };
        Self {
            axes: [AxisConfig::default(), beta],
            node: NodeConfig::default(),
        }
    }
}

impl Config {
    /// Checks everything.
    pub fn validate(&self) -> Result<(), ConfigError> {
        for a in &self.axes {
            a.validate()?;
        }
        self.node.validate()
    }
}
