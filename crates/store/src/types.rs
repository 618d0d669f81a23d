//! Small value types of the database: time stamps, UIDs, robot states and robot names.

use std::fmt;
use std::str::FromStr;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};
use tessera_geometry::NodeAddress;

use crate::error::StoreError;

/// A wall-clock time, milliseconds since the Unix epoch (UTC), as stored (`*_ms` columns).
///
/// Callers pass it in rather than the store reading the clock, so that a simulation can
/// record its own time and tests are repeatable.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct Timestamp(pub i64);

impl Timestamp {
    /// The system clock now (the epoch if the clock is before it).
    pub fn now() -> Self {
        let ms = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| i64::try_from(d.as_millis()).unwrap_or(i64::MAX));
        Self(ms)
    }

    /// Milliseconds since the epoch.
    pub const fn millis(self) -> i64 {
        self.0
    }
}

/// RFC 3339 in UTC with milliseconds, `2026-05-01T21:03:07.250Z`.
impl fmt::Display for Timestamp {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match u64::try_from(self.0) {
            Ok(ms) => {
                let t = UNIX_EPOCH + Duration::from_millis(ms);
                write!(f, "{}", humantime::format_rfc3339_millis(t))
            }
            Err(_) => write!(f, "{} ms before 1970", -i128::from(self.0)),
        }
    }
}

/// A node's 96-bit MCU UID (identify pages `Uid0` and `Uid1`), stored as 24 lower-case hex
/// digits, byte 0 first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Uid(pub [u8; 12]);

impl fmt::Display for Uid {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for b in self.0 {
            write!(f, "{b:02x}")?;
        }
        Ok(())
    }
}

impl FromStr for Uid {
    type Err = StoreError;

    /// 24 hex digits (either case; `:`/`-` separators allowed).
    fn from_str(s: &str) -> Result<Self, StoreError> {
        let digits: String = s.chars().filter(|c| !matches!(c, ':' | '-')).collect();
        let bad = || StoreError::invalid("UID", format!("`{s}` is not 24 hex digits (96 bits)"));
        if digits.len() != 24 || !digits.is_ascii() {
            return Err(bad());
        }
        let mut out = [0u8; 12];
        for (i, b) in out.iter_mut().enumerate() {
            let pair = digits.get(2 * i..2 * i + 2).ok_or_else(bad)?;
            *b = u8::from_str_radix(pair, 16).map_err(|_| bad())?;
        }
        Ok(Self(out))
    }
}

impl Serialize for Uid {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.to_string())
    }
}

impl<'de> Deserialize<'de> for Uid {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}

/// Operational state of a robot, set by an operator or by the host's fault handling.
///
/// The states are those real focal planes keep (DESI, SDSS-V, MOONS): each says what the
/// host may do with the robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum RobotState {
    /// Normal use.
    #[default]
    Enabled,
    /// Taken out of use by an operator: never commanded, a fixed obstacle for the planner.
    Disabled,
    /// Does not answer on the bus: never commanded, a fixed obstacle for the planner.
    Offline,
    /// Moves, but is not corrected from the camera (blind moves only).
    OpenLoop,
    /// Moves with the firmware's current-based collision detection switched off.
    NoCollisionDetection,
    /// Its fibre is broken: it can move out of the way but is not given a target or measured.
    BrokenFibre,
}

impl RobotState {
    /// Every state, in the order of the schema's CHECK list.
    pub const ALL: [Self; 6] = [
        Self::Enabled,
        Self::Disabled,
        Self::Offline,
        Self::OpenLoop,
        Self::NoCollisionDetection,
        Self::BrokenFibre,
    ];

    /// The stored (and command-line) name.
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Enabled => "enabled",
            Self::Disabled => "disabled",
            Self::Offline => "offline",
            Self::OpenLoop => "open-loop",
            Self::NoCollisionDetection => "no-collision-detection",
            Self::BrokenFibre => "broken-fibre",
        }
    }

    /// Never commanded; the planner treats it as a fixed obstacle at its last known pose.
    pub const fn is_fixed_obstacle(self) -> bool {
        matches!(self, Self::Disabled | Self::Offline)
    }

    /// May be given a science target (it moves and its fibre can be used).
    pub const fn takes_targets(self) -> bool {
        !matches!(self, Self::Disabled | Self::Offline | Self::BrokenFibre)
    }

    /// Its position may be corrected from the camera.
    pub const fn is_corrected(self) -> bool {
        matches!(self, Self::Enabled | Self::NoCollisionDetection)
    }
}

impl fmt::Display for RobotState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for RobotState {
    type Err = StoreError;

    fn from_str(s: &str) -> Result<Self, StoreError> {
        let norm = s.trim().to_ascii_lowercase().replace('_', "-");
        Self::ALL
            .into_iter()
            .find(|st| st.as_str() == norm)
            .ok_or_else(|| {
                let names: Vec<&str> = Self::ALL.iter().map(|s| s.as_str()).collect();
                StoreError::invalid(
                    "robot state",
                    format!("`{s}`: use one of {}", names.join(", ")),
                )
            })
    }
}

/// How a user names a robot: its layout index, its bus address or its UID.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RobotKey {
    /// The layout's robot index (`17`).
    Index(usize),
    /// Bus address (`s0.m1.b2.p3`, as [`NodeAddress`] displays it).
    Address(NodeAddress),
    /// MCU UID (24 hex digits).
    Uid(Uid),
}

impl fmt::Display for RobotKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Index(i) => write!(f, "{i}"),
            Self::Address(a) => write!(f, "{a}"),
            Self::Uid(u) => write!(f, "{u}"),
        }
    }
}

impl FromStr for RobotKey {
    type Err = StoreError;

    fn from_str(s: &str) -> Result<Self, StoreError> {
        let t = s.trim();
        let bad = || StoreError::BadRobotName(s.to_string());
        if t.starts_with('s') && t.contains('.') {
            return parse_address(t).map(Self::Address).ok_or_else(bad);
        }
        if t.len() >= 24 {
            return t.parse().map(Self::Uid).map_err(|_| bad());
        }
        t.parse().map(Self::Index).map_err(|_| bad())
    }
}

/// Parses `s{segment}.m{module}.b{board}.p{positioner}` (the [`NodeAddress`] display form).
pub fn parse_address(s: &str) -> Option<NodeAddress> {
    let mut parts = s.split('.');
    let mut field = |prefix: char| -> Option<u64> {
        let p = parts.next()?;
        p.strip_prefix(prefix)?.parse().ok()
    };
    let segment = u16::try_from(field('s')?).ok()?;
    let module_in_segment = u8::try_from(field('m')?).ok()?;
    let board = u8::try_from(field('b')?).ok()?;
    let positioner = u8::try_from(field('p')?).ok()?;
    if parts.next().is_some() || module_in_segment > 11 || board > 2 || positioner > 20 {
        return None;
    }
    Some(NodeAddress {
        segment,
        module_in_segment,
        board,
        positioner,
    })
}

/// Column `i` of `row` as a count or robot index (stored as a non-negative INTEGER).
pub(crate) fn usize_at(row: &rusqlite::Row<'_>, i: usize) -> rusqlite::Result<usize> {
    let v: i64 = row.get(i)?;
    usize::try_from(v).map_err(|e| {
        rusqlite::Error::FromSqlConversionFailure(i, rusqlite::types::Type::Integer, Box::new(e))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uid_round_trips_and_refuses_bad_text() {
        let u = Uid([0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 0xab, 0xff]);
        let s = u.to_string();
        assert_eq!(s, "00010203040506070809abff");
        assert_eq!(s.parse::<Uid>().unwrap(), u);
        assert_eq!(
            "00:01:02:03:04:05:06:07:08:09:AB:FF"
                .parse::<Uid>()
                .unwrap(),
            u
        );
        for bad in [
            "",
            "00",
            "00010203040506070809abfg",
            "00010203040506070809abff00",
            "é",
        ] {
            assert!(bad.parse::<Uid>().is_err(), "{bad}");
        }
    }

    #[test]
    fn robot_keys() {
        assert_eq!("17".parse::<RobotKey>().unwrap(), RobotKey::Index(17));
        let a = "s3.m11.b2.p20".parse::<RobotKey>().unwrap();
        let RobotKey::Address(n) = a else {
            panic!("not an address: {a:?}")
        };
        assert_eq!(n.to_string(), "s3.m11.b2.p20");
        assert!(matches!(
            "0001020304050607080900ff".parse::<RobotKey>().unwrap(),
            RobotKey::Uid(_)
        ));
        for bad in [
            "s3.m12.b2.p20",
            "s1.m1.b3.p0",
            "x",
            "-1",
            "s1.m1.b1",
            "s1.m1.b1.p1.q1",
        ] {
            assert!(bad.parse::<RobotKey>().is_err(), "{bad}");
        }
    }

    #[test]
    fn states_parse_and_say_what_the_host_may_do() {
        for s in RobotState::ALL {
            assert_eq!(s.as_str().parse::<RobotState>().unwrap(), s);
        }
        assert_eq!(
            "Broken_Fibre".parse::<RobotState>().unwrap(),
            RobotState::BrokenFibre
        );
        assert!("broken".parse::<RobotState>().is_err());
        assert!(RobotState::Offline.is_fixed_obstacle());
        assert!(!RobotState::BrokenFibre.is_fixed_obstacle());
        assert!(!RobotState::BrokenFibre.takes_targets());
        assert!(!RobotState::OpenLoop.is_corrected());
    }

    #[test]
    fn timestamps_display_in_utc() {
        assert_eq!(Timestamp(0).to_string(), "1970-01-01T00:00:00.000Z");
        assert_eq!(
            Timestamp(1_780_000_000_250).to_string(),
            "2026-05-28T20:26:40.250Z"
        );
    }
}
