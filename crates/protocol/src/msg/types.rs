//! Small enumerations used inside payloads. Each has a one-byte wire value; unknown values
//! decode to an error, never to a default.

use core::fmt;

macro_rules! wire_enum {
    ($(#[$m:meta])* $name:ident { $( $(#[$vm:meta])* $variant:ident = $val:literal ),* $(,)? }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr(u8)]
        pub enum $name {
            $( $(#[$vm])* $variant = $val, )*
        }

        impl $name {
            /// Every value.
            pub const ALL: &'static [$name] = &[$( $name::$variant, )*];

            /// The value for a wire byte.
            pub const fn from_u8(v: u8) -> Option<Self> {
                match v {
                    $( $val => Some(Self::$variant), )*
                    _ => None,
                }
            }

            /// The wire byte.
            pub const fn to_u8(self) -> u8 {
                self as u8
            }

            /// The variant name.
            pub const fn name(self) -> &'static str {
                match self {
                    $( Self::$variant => stringify!($variant), )*
                }
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.name())
            }
        }
    };
}

wire_enum! {
    /// What an axis's half-bridge does (paper: voltages held after a move for rotor lock).
    AxisDrive {
        /// Leave this axis as it is.
        Keep = 0,
        /// Keep the last voltage vector: the rotor is locked in place.
        Hold = 1,
        /// All low-side switches on: the motor windings are shorted (dynamic brake).
        Brake = 2,
        /// All switches off (high impedance): no torque, least power.
        Off = 3,
    }
}

wire_enum! {
    /// Which axes a command acts on.
    Axes {
        /// Alpha (theta) only.
        Alpha = 1,
        /// Beta (phi) only.
        Beta = 2,
        /// Both.
        Both = 3,
    }
}

impl Axes {
    /// Whether alpha is included.
    pub const fn alpha(self) -> bool {
        matches!(self, Self::Alpha | Self::Both)
    }
    /// Whether beta is included.
    pub const fn beta(self) -> bool {
        matches!(self, Self::Beta | Self::Both)
    }
}

wire_enum! {
    /// What starts an armed trajectory.
    Trigger {
        /// The board's active-low sync line (paper: all 21 robots start together).
        SyncLine = 1,
        /// A [`crate::Request::Start`] command.
        StartCommand = 2,
        /// Whichever comes first.
        Either = 3,
    }
}

wire_enum! {
    /// The static low-power mode used during science exposures.
    LowPowerMode {
        /// Half-bridges off (high impedance); positions are kept by the gear's self-locking.
        OutputsOff = 0,
        /// Rotors held at the configured hold current.
        Hold = 1,
    }
}

wire_enum! {
    /// Selector of a per-axis configuration value.
    AxisSel {
        /// Alpha axis.
        Alpha = 0,
        /// Beta axis.
        Beta = 1,
        /// A value that belongs to the node, not an axis.
        Node = 0xFF,
    }
}

wire_enum! {
    /// Configuration keys. Per-axis keys take [`AxisSel::Alpha`] or [`AxisSel::Beta`]; the others
    /// take [`AxisSel::Node`]. Values are `i32` in the unit named by the key.
    ConfigKey {
        /// Gear ratio x 1000 (paper: 280:1 Maxon or 337:1 Orbray).
        GearRatioMilli = 0,
        /// Motor pole pairs.
        PolePairs = 1,
        /// Phase resistance, milliohm (converts current limits to voltage amplitudes).
        PhaseResistanceMilliohm = 2,
        /// Drive current while moving, mA.
        DriveCurrentMa = 3,
        /// Hold current after a move (rotor lock), mA.
        HoldCurrentMa = 4,
        /// Maximum joint speed, 0.01 deg/s.
        MaxSpeed = 5,
        /// Maximum joint acceleration, 0.1 deg/s^2.
        MaxAccel = 6,
        /// Collision threshold on the filtered DC-link current, mA.
        CollisionThresholdMa = 7,
        /// Ticks above the collision threshold before braking.
        CollisionTicks = 8,
        /// Drive current during a datum, mA.
        DatumCurrentMa = 9,
        /// Joint speed during a datum, 0.01 deg/s.
        DatumSpeed = 10,
        /// Stall (hard-stop) detection threshold of the datum, mA.
        DatumThresholdMa = 11,
        /// Longest datum travel, joint-angle units (paper: -360 deg).
        DatumTravel = 12,
        /// Calibrated rotor-to-hard-stop angle alpha_hs0, 0.01 electrical degrees.
        AlphaHs0 = 13,
        /// Lower joint limit, joint-angle units.
        JointMin = 14,
        /// Upper joint limit, joint-angle units.
        JointMax = 15,
        /// Modulation: 0 space-vector, 1 sinusoidal.
        Modulation = 16,
        /// Over-temperature limit, degC.
        OverTemperatureC = 17,
        /// Backlash compensation, joint-angle units.
        Backlash = 18,
        /// Current-sense scale, microampere per ADC count.
        CurrentScaleUaPerCount = 19,
        /// Current-sense zero offset, ADC counts.
        CurrentOffsetCounts = 20,
        /// Control ticks skipped per executed tick in low-power mode (0: tick stopped).
        LowPowerTickDivider = 21,
        /// Brown-out save threshold, mV (paper: 2.9 V).
        BrownoutMv = 22,
        /// Bootloader wait window for a boot request, ms.
        BootWindowMs = 23,
        /// Lead of the stator field over the blocked rotor at the datum's current peak,
        /// 0.01 electrical degrees (calibrated against the motor model or a bench).
        DatumPeakLead = 24,
        /// Travel away from the hard stop after a datum, joint-angle units.
        DatumBackoff = 25,
        /// Current filter: exponential smoothing shift (0 = none, 8 = slowest).
        CurrentFilterShift = 26,
    }
}

impl ConfigKey {
    /// Whether the key is per axis.
    pub const fn per_axis(self) -> bool {
        !matches!(
            self,
            Self::OverTemperatureC
                | Self::LowPowerTickDivider
                | Self::BrownoutMv
                | Self::BootWindowMs
        )
    }
}

/// The values a configuration key accepts, inclusive, in the key's wire unit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConfigRange {
    /// Smallest accepted value.
    pub min: i32,
    /// Largest accepted value.
    pub max: i32,
}

impl ConfigRange {
    /// Whether `value` is inside.
    pub const fn contains(self, value: i32) -> bool {
        value >= self.min && value <= self.max
    }
}

/// A configuration value outside its key's [`ConfigRange`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConfigRangeError {
    /// The key.
    pub key: ConfigKey,
    /// The refused value.
    pub value: i32,
    /// The accepted range.
    pub range: ConfigRange,
}

impl fmt::Display for ConfigRangeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} = {} is out of range: it must be {} to {} ({})",
            self.key,
            self.value,
            self.range.min,
            self.range.max,
            self.key.unit()
        )
    }
}

/// Joint-angle units per degree (see [`crate::units::JointAngle`]), for the ranges below.
const DEG: i32 = crate::units::ANGLE_UNITS_PER_DEG;
/// Largest phase current the half-bridge can drive, mA: the DRV8316's 8 A peak rating
/// (TI DRV8316 datasheet, "8-A peak").
const BRIDGE_PEAK_MA: i32 = 8_000;

impl ConfigKey {
    /// The unit of the key's value, for messages.
    pub const fn unit(self) -> &'static str {
        match self {
            Self::GearRatioMilli => "gear ratio x 1000",
            Self::PolePairs | Self::CollisionTicks | Self::LowPowerTickDivider => "count",
            Self::PhaseResistanceMilliohm => "milliohm",
            Self::DriveCurrentMa
            | Self::HoldCurrentMa
            | Self::CollisionThresholdMa
            | Self::DatumCurrentMa
            | Self::DatumThresholdMa => "mA",
            Self::MaxSpeed | Self::DatumSpeed => "0.01 deg/s",
            Self::MaxAccel => "0.1 deg/s^2",
            Self::DatumTravel
            | Self::JointMin
            | Self::JointMax
            | Self::Backlash
            | Self::DatumBackoff => "joint-angle units, 2000 per degree",
            Self::AlphaHs0 | Self::DatumPeakLead => "0.01 electrical degrees",
            Self::Modulation => "0 space-vector, 1 sinusoidal",
            Self::OverTemperatureC => "degC",
            Self::CurrentScaleUaPerCount => "microampere per ADC count",
            Self::CurrentOffsetCounts => "ADC counts",
            Self::BrownoutMv => "mV",
            Self::BootWindowMs => "ms",
            Self::CurrentFilterShift => "shift, 0 = no filter",
        }
    }

    /// The values the key accepts. The single statement of each range: the firmware refuses a
    /// write outside it and the host refuses to send one. Where the firmware's own
    /// configuration check is stricter or the same, the range repeats it (gear ratio 1-10,000,
    /// pole pairs 1-16, phase resistance 0.01-1,000 ohm, speeds up to 655 deg/s, acceleration
    /// up to 6,553.5 deg/s^2, datum travel up to 720 deg, backlash up to 10 deg, brown-out
    /// 1.7-3.6 V: the STM32G4's supply range, DS12589).
    pub const fn range(self) -> ConfigRange {
        let (min, max) = match self {
            Self::GearRatioMilli => (1_000, 10_000_000),
            Self::PolePairs => (1, 16),
            Self::PhaseResistanceMilliohm => (11, 999_999),
            Self::DriveCurrentMa | Self::DatumCurrentMa => (1, BRIDGE_PEAK_MA),
            Self::HoldCurrentMa => (0, BRIDGE_PEAK_MA),
            Self::CollisionThresholdMa | Self::DatumThresholdMa => (1, BRIDGE_PEAK_MA),
            Self::MaxSpeed | Self::DatumSpeed => (1, 65_500),
            Self::MaxAccel => (1, 65_535),
            Self::CollisionTicks => (1, u16::MAX as i32),
            Self::DatumTravel => (1, 720 * DEG),
            // Electrical angles: one turn either way.
            Self::AlphaHs0 => (-36_000, 36_000),
            Self::DatumPeakLead => (-35_999, 35_999),
            Self::JointMin | Self::JointMax => (-720 * DEG, 720 * DEG),
            Self::Modulation => (0, 1),
            // STM32G4 operating junction range -40..125 degC (DS12589).
            Self::OverTemperatureC => (-40, 125),
            Self::Backlash => (0, 10 * DEG),
            Self::CurrentScaleUaPerCount => (1, 99_999),
            // 12-bit ADC: an offset beyond full scale is a wiring fault, not a calibration.
            Self::CurrentOffsetCounts => (-4_095, 4_095),
            Self::LowPowerTickDivider => (0, u8::MAX as i32),
            Self::BrownoutMv => (1_700, 3_600),
            Self::BootWindowMs => (0, u16::MAX as i32),
            Self::DatumBackoff => (0, 360 * DEG),
            Self::CurrentFilterShift => (0, 8),
        };
        ConfigRange { min, max }
    }

    /// `value` if the key accepts it, else the error that says the range.
    pub const fn validate(self, value: i32) -> Result<i32, ConfigRangeError> {
        let range = self.range();
        if range.contains(value) {
            Ok(value)
        } else {
            Err(ConfigRangeError {
                key: self,
                value,
                range,
            })
        }
    }
}

wire_enum! {
    /// Pages of the identify reply (a 96-bit UID does not fit one frame).
    IdentifyPage {
        /// UID bytes 0-6.
        Uid0 = 0,
        /// UID bytes 7-11 and the hardware id.
        Uid1 = 1,
        /// Firmware version, protocol version and running program.
        Version = 2,
        /// The application image installed in the slot (also readable from the bootloader).
        Installed = 3,
    }
}

wire_enum! {
    /// Kinds of unsolicited fault report.
    FaultKind {
        /// Temperature above the limit: moves refused.
        OverTemperature = 1,
        /// A datum drove its whole travel without finding the hard stop.
        DatumFailed = 2,
        /// Supply fell below the brown-out threshold; joint angles saved.
        Brownout = 3,
        /// The node restarted after a watchdog reset; axes braked.
        WatchdogReset = 4,
        /// A control tick overran its period.
        TickOverrun = 5,
        /// Flash erase or program failed.
        FlashError = 6,
        /// A trajectory could not be played (start position mismatch, corrupt slot).
        TrajectoryFault = 7,
    }
}

wire_enum! {
    /// State of a node's firmware update session.
    UpdateState {
        /// No session.
        Idle = 0,
        /// Session open; waiting for the image header chunks.
        WaitingHeader = 1,
        /// Header accepted; erasing the application slot.
        Erasing = 2,
        /// Receiving chunks.
        Receiving = 3,
        /// Every chunk received; not yet verified.
        Complete = 4,
        /// Verified and marked bootable.
        Verified = 5,
        /// Image refused (see the reply code).
        Refused = 6,
        /// Verified in the staging area; being copied into the application slot.
        Installing = 7,
    }
}

wire_enum! {
    /// Which program a node runs.
    Program {
        /// The positioner application.
        Application = 0,
        /// The bootloader.
        Bootloader = 1,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_key_has_a_non_empty_range_and_refuses_outside_it() {
        for &k in ConfigKey::ALL {
            let r = k.range();
            assert!(r.min <= r.max, "{k}");
            assert_eq!(k.validate(r.min), Ok(r.min));
            assert_eq!(k.validate(r.max), Ok(r.max));
            assert!(k.validate(r.max.saturating_add(1)).is_err() || r.max == i32::MAX);
            assert!(k.validate(r.min.saturating_sub(1)).is_err() || r.min == i32::MIN);
        }
    }

    #[test]
    fn a_zero_speed_is_refused_with_its_range() {
        let e = ConfigKey::MaxSpeed.validate(0).unwrap_err();
        assert_eq!(
            std::format!("{e}"),
            "MaxSpeed = 0 is out of range: it must be 1 to 65500 (0.01 deg/s)"
        );
    }
}
