//! Typed parsers for the numbers a user types on the command line.
//!
//! Every numeric option of `tessera` goes through one of these, so that a value outside its
//! range is refused by clap before anything runs, with a sentence saying what range was
//! expected (`--exposures 0`, `--error-rate 2`, `--tol-mm -1`, `--slot 50`, `nan` anywhere).
//! Use them as `#[arg(long, value_parser = args::probability)]`.

use std::fmt::Display;
use std::str::FromStr;

use tessera_protocol::ConfigKey;
use tessera_protocol::trajectory::TRAJECTORY_SLOTS;

/// A number that clap hands us as text, parsed as `f64` with a readable error.
fn number(s: &str) -> Result<f64, String> {
    s.trim()
        .parse::<f64>()
        .map_err(|_| format!("`{s}` is not a number"))
}

/// Any finite number (angles, positions, offsets): `nan` and `inf` are refused.
pub(crate) fn finite_f64(s: &str) -> Result<f64, String> {
    let v = number(s)?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("`{s}` is not a finite number"))
    }
}

/// A time or duration in seconds, or any other physical quantity that must be strictly
/// positive and finite (a rate, a frequency, an exposure time).
pub(crate) fn positive_f64(s: &str) -> Result<f64, String> {
    let v = finite_f64(s)?;
    if v > 0.0 {
        Ok(v)
    } else {
        Err(format!(
            "{v} is not positive: the value must be greater than 0"
        ))
    }
}

/// A time in seconds: finite and strictly positive.
pub(crate) fn positive_seconds(s: &str) -> Result<f64, String> {
    positive_f64(s).map_err(|e| format!("{e} (a time in seconds)"))
}

/// A finite number that may be zero but not negative (a tolerance, a noise level, a margin).
pub(crate) fn non_negative_f64(s: &str) -> Result<f64, String> {
    let v = finite_f64(s)?;
    if v >= 0.0 {
        Ok(v)
    } else {
        Err(format!("{v} is negative: the value must be 0 or more"))
    }
}

/// A tolerance: finite and not negative.
pub(crate) fn tolerance(s: &str) -> Result<f64, String> {
    non_negative_f64(s).map_err(|e| format!("{e} (a tolerance)"))
}

/// A probability or a rate per event, in [0, 1].
pub(crate) fn probability(s: &str) -> Result<f64, String> {
    let v = finite_f64(s)?;
    if (0.0..=1.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!(
            "{v} is not a probability: the value must be in [0, 1]"
        ))
    }
}

/// A fraction of a whole that must leave something: in (0, 1].
pub(crate) fn positive_fraction(s: &str) -> Result<f64, String> {
    let v = finite_f64(s)?;
    if v > 0.0 && v <= 1.0 {
        Ok(v)
    } else {
        Err(format!(
            "{v} is not a fraction: the value must be in (0, 1]"
        ))
    }
}

/// A trajectory slot number: 0 to the protocol's slot count minus one.
pub(crate) fn slot(s: &str) -> Result<u8, String> {
    let v: u64 = s
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a slot number (0-{})", TRAJECTORY_SLOTS - 1))?;
    if v < u64::from(TRAJECTORY_SLOTS) {
        // Lossless: v < TRAJECTORY_SLOTS, a u8.
        Ok(v as u8)
    } else {
        Err(format!(
            "slot {v} does not exist: a positioner stores {TRAJECTORY_SLOTS} trajectories, slots 0-{}",
            TRAJECTORY_SLOTS - 1
        ))
    }
}

/// A count of at least one (exposures, iterations, robots, seeds, repetitions).
pub(crate) fn positive_count<T>(s: &str) -> Result<T, String>
where
    T: FromStr + PartialOrd + From<u8> + Display,
{
    let v: T = s
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a whole number"))?;
    if v >= T::from(1) {
        Ok(v)
    } else {
        Err(format!("{v} is not a count of at least 1"))
    }
}

/// A configuration key by its name in the protocol (any case).
pub(crate) fn config_key(s: &str) -> Result<ConfigKey, String> {
    ConfigKey::ALL
        .iter()
        .find(|k| k.name().eq_ignore_ascii_case(s.trim()))
        .copied()
        .ok_or_else(|| {
            let names: Vec<&str> = ConfigKey::ALL.iter().map(|k| k.name()).collect();
            format!("unknown config key `{s}`; keys: {}", names.join(", "))
        })
}

/// A value for a configuration key, checked against the range the protocol declares for it
/// (the firmware refuses the same values).
pub(crate) fn config_value(key: ConfigKey, s: &str) -> Result<i32, String> {
    let v: i32 = s
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a whole number ({})", key.unit()))?;
    key.validate(v).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finite_refuses_nan_and_infinity() {
        assert_eq!(finite_f64("1.5"), Ok(1.5));
        assert_eq!(finite_f64("-3"), Ok(-3.0));
        for bad in ["nan", "NaN", "inf", "-inf", "1e999", "", "x"] {
            assert!(finite_f64(bad).is_err(), "{bad} accepted");
        }
    }

    #[test]
    fn positive_and_non_negative_edges() {
        assert!(positive_seconds("0").is_err());
        assert!(positive_seconds("-1").is_err());
        assert_eq!(positive_seconds("0.001"), Ok(0.001));
        assert_eq!(tolerance("0"), Ok(0.0));
        assert!(tolerance("-0.01").is_err());
        assert!(tolerance("nan").is_err());
    }

    #[test]
    fn probability_is_closed_unit_interval() {
        assert_eq!(probability("0"), Ok(0.0));
        assert_eq!(probability("1"), Ok(1.0));
        assert!(probability("2").is_err());
        assert!(probability("-0.1").is_err());
        assert!(positive_fraction("0").is_err());
        assert_eq!(positive_fraction("1"), Ok(1.0));
    }

    #[test]
    fn slot_is_below_the_protocol_count() {
        assert_eq!(slot("0"), Ok(0));
        assert_eq!(
            slot(&(TRAJECTORY_SLOTS - 1).to_string()),
            Ok(TRAJECTORY_SLOTS - 1)
        );
        let e = slot(&TRAJECTORY_SLOTS.to_string()).unwrap_err();
        assert!(e.contains("does not exist"), "{e}");
        assert!(slot("-1").is_err());
        assert!(slot("300").is_err());
    }

    #[test]
    fn config_values_follow_the_protocol_range() {
        assert!(config_value(ConfigKey::MaxSpeed, "0").is_err());
        assert_eq!(config_value(ConfigKey::MaxSpeed, "3000"), Ok(3000));
        let e = config_value(ConfigKey::BrownoutMv, "5000").unwrap_err();
        assert!(e.contains("1700 to 3600"), "{e}");
    }

    #[test]
    fn counts_start_at_one() {
        assert_eq!(positive_count::<usize>("3"), Ok(3));
        assert!(positive_count::<usize>("0").is_err());
        assert!(positive_count::<u32>("-2").is_err());
        assert!(positive_count::<u64>("1.5").is_err());
    }
}
