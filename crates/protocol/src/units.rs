//! Fixed-point units of the wire format.
//!
//! | quantity | wire type | one unit | range |
//! |---|---|---|---|
//! | joint angle | `i32` | 0.0005 deg ([`JointAngle`]) | +/- 1.07e6 deg |
//! | time in a trajectory | `u32`, `u12` deltas | 0.5 ms = one 2 kHz control tick ([`Ticks`]) | |
//! | joint speed | `u16` | 0.01 deg/s | 0-655 deg/s |
//! | joint acceleration | `u16` | 0.1 deg/s^2 | 0-6553 deg/s^2 |
//! | current | `u16`/`i16` | 1 mA | |
//! | voltage | `u16` | 1 mV | |
//! | temperature | `i8` | 1 degC | |
//!
//! 0.0005 deg of joint rotation moves a fibre on a 1.8 mm arm by 0.016 um, far below the 5 um
//! budget (paper, "Positioning Accuracy"); the issue asked for better than 0.001 deg.

use core::fmt;

/// Joint-angle units per degree.
pub const ANGLE_UNITS_PER_DEG: i32 = 2000;
/// Control ticks per second (paper: 2 kHz control loop).
pub const TICKS_PER_SECOND: u32 = 2000;

/// Rounds half away from zero and saturates to the `i64` range (`core` has no `f64::round`).
fn round_i64(x: f64) -> i64 {
    if x.is_nan() {
        0
    } else if x >= 0.0 {
        (x + 0.5) as i64
    } else {
        (x - 0.5) as i64
    }
}

fn saturate_i32(v: i64) -> i32 {
    v.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32
}

/// A joint angle in units of 0.0005 deg.
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct JointAngle(pub i32);

impl JointAngle {
    /// Zero.
    pub const ZERO: Self = Self(0);

    /// Nearest representable angle (saturating).
    pub fn from_deg(deg: f64) -> Self {
        Self(saturate_i32(round_i64(
            deg * f64::from(ANGLE_UNITS_PER_DEG),
        )))
    }

    /// Degrees.
    pub fn to_deg(self) -> f64 {
        f64::from(self.0) / f64::from(ANGLE_UNITS_PER_DEG)
    }

    /// The raw wire value.
    pub const fn raw(self) -> i32 {
        self.0
    }
}

/// Shows degrees: `12.5deg`.
impl fmt::Debug for JointAngle {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}deg", self.to_deg())
    }
}

impl fmt::Display for JointAngle {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:.4} deg", self.to_deg())
    }
}

/// A time in 0.5 ms control ticks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct Ticks(pub u32);

impl Ticks {
    /// Nearest tick count for a non-negative time in seconds (saturating; negative gives 0).
    pub fn from_secs(s: f64) -> Self {
        let t = round_i64(s * f64::from(TICKS_PER_SECOND));
        Self(t.clamp(0, i64::from(u32::MAX)) as u32)
    }

    /// Seconds.
    pub fn to_secs(self) -> f64 {
        f64::from(self.0) / f64::from(TICKS_PER_SECOND)
    }
}

/// Joint speed in 0.01 deg/s.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct Speed(pub u16);

impl Speed {
    /// Wire units per deg/s.
    pub const UNITS_PER_DEG_S: u16 = 100;
    /// Nearest representable speed (saturating).
    pub fn from_deg_per_s(v: f64) -> Self {
        Self(round_i64(v * f64::from(Self::UNITS_PER_DEG_S)).clamp(0, i64::from(u16::MAX)) as u16)
    }
    /// Degrees per second.
    pub fn to_deg_per_s(self) -> f64 {
        f64::from(self.0) / f64::from(Self::UNITS_PER_DEG_S)
    }
    /// Degrees per second in single precision (the firmware's FPU has no doubles).
    pub fn to_deg_per_s_f32(self) -> f32 {
        f32::from(self.0) / f32::from(Self::UNITS_PER_DEG_S)
    }
}

/// Joint acceleration in 0.1 deg/s^2.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct Accel(pub u16);

impl Accel {
    /// Wire units per deg/s^2.
    pub const UNITS_PER_DEG_S2: u16 = 10;
    /// Nearest representable acceleration (saturating).
    pub fn from_deg_per_s2(v: f64) -> Self {
        Self(round_i64(v * f64::from(Self::UNITS_PER_DEG_S2)).clamp(0, i64::from(u16::MAX)) as u16)
    }
    /// Degrees per second squared.
    pub fn to_deg_per_s2(self) -> f64 {
        f64::from(self.0) / f64::from(Self::UNITS_PER_DEG_S2)
    }
    /// Degrees per second squared in single precision (the firmware's FPU has no doubles).
    pub fn to_deg_per_s2_f32(self) -> f32 {
        f32::from(self.0) / f32::from(Self::UNITS_PER_DEG_S2)
    }
}

/// A firmware version, packed on the wire as `major << 24 | minor << 16 | patch`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct FirmwareVersion {
    /// Incompatible changes.
    pub major: u8,
    /// Compatible additions.
    pub minor: u8,
    /// Fixes.
    pub patch: u16,
}

impl FirmwareVersion {
    /// Builds a version.
    pub const fn new(major: u8, minor: u8, patch: u16) -> Self {
        Self {
            major,
            minor,
            patch,
        }
    }
    /// Packed wire form.
    pub const fn to_u32(self) -> u32 {
        ((self.major as u32) << 24) | ((self.minor as u32) << 16) | self.patch as u32
    }
    /// From the packed wire form.
    pub const fn from_u32(v: u32) -> Self {
        Self {
            major: (v >> 24) as u8,
            minor: (v >> 16) as u8,
            patch: v as u16,
        }
    }
}

impl fmt::Display for FirmwareVersion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}.{}.{}", self.major, self.minor, self.patch)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angle_conversions() {
        assert_eq!(JointAngle::from_deg(1.0).raw(), 2000);
        assert_eq!(JointAngle::from_deg(-0.00025).raw(), -1);
        assert_eq!(JointAngle::from_deg(0.0002).raw(), 0);
        assert_eq!(JointAngle::from_deg(1e12).raw(), i32::MAX);
        assert_eq!(JointAngle::from_deg(f64::NAN).raw(), 0);
        assert_eq!(Ticks::from_secs(1.25).0, 2500);
        assert_eq!(Ticks::from_secs(-3.0).0, 0);
        assert_eq!(
            FirmwareVersion::from_u32(FirmwareVersion::new(1, 2, 300).to_u32()),
            FirmwareVersion::new(1, 2, 300)
        );
    }
}
