//! Each robot's own backlash compensation over CAN (`ConfigKey::Backlash`, per axis).
//!
//! The firmware's datum takes the axis as moving negative and places its joint zero with the
//! compensation in force (`tessera_firmware` `AxisState::finish_datum`), so the frame of a
//! negative approach is the same whatever the compensation, provided it is written *before*
//! the datum: a calibration's zeros (fitted in that frame) stay valid when a fitted play is
//! written at the next commissioning. Written after a datum, a new compensation would move
//! every positive-approach pose by the change; [`crate::fleet::FocalPlane::commission`] with
//! `backlash_deg: None` after [`write_backlash_compensation`] keeps the order right.

use std::collections::BTreeMap;

use tessera_protocol::{AxisSel, ConfigKey, JointAngle, Reply, Request};

use crate::fleet::FocalPlane;

/// Per robot: the outcome, or what went wrong as a sentence.
pub type PerRobotResult<T> = BTreeMap<usize, Result<T, String>>;

/// Writes `(robot, [alpha, beta] deg)` compensations, one unicast per axis and robot (not
/// saved to flash). A value outside the key's range is refused by the host before sending
/// (`ConfigKey::validate`), as the firmware would refuse it.
pub fn write_backlash_compensation(
    fp: &mut FocalPlane,
    compensation: &[(usize, [f64; 2])],
) -> PerRobotResult<()> {
    let mut out: PerRobotResult<()> = BTreeMap::new();
    for (k, axis) in [(0, AxisSel::Alpha), (1, AxisSel::Beta)] {
        let mut reqs = Vec::new();
        for &(r, deg) in compensation {
            let value = JointAngle::from_deg(deg[k]).0;
            match ConfigKey::Backlash.validate(value) {
                Ok(value) => reqs.push((
                    r,
                    Request::ConfigWrite {
                        key: ConfigKey::Backlash,
                        axis,
                        value,
                    },
                )),
                Err(e) => {
                    out.insert(r, Err(format!("backlash {} deg: {e}", deg[k])));
                }
            }
        }
        for (r, a) in fp.unicast(&reqs) {
            let res = match a {
                Ok(a) if a.code.is_ok() => Ok(()),
                Ok(a) => Err(format!(
                    "the firmware refused the backlash compensation: {:?}",
                    a.code
                )),
                Err(e) => Err(e.to_string()),
            };
            if res.is_err() || !out.contains_key(&r) {
                out.insert(r, res);
            }
        }
    }
    out
}

/// Reads every robot's compensation (alpha, beta), deg.
pub fn read_backlash_compensation(fp: &mut FocalPlane) -> PerRobotResult<[f64; 2]> {
    let n = fp.layout.robots.len();
    let mut out: PerRobotResult<[f64; 2]> = BTreeMap::new();
    for (k, axis) in [(0, AxisSel::Alpha), (1, AxisSel::Beta)] {
        let reqs: Vec<(usize, Request)> = (0..n)
            .map(|r| {
                (
                    r,
                    Request::ConfigRead {
                        key: ConfigKey::Backlash,
                        axis,
                    },
                )
            })
            .collect();
        for (r, a) in fp.unicast(&reqs) {
            let v = match a {
                Ok(crate::engine::Answer {
                    reply: Reply::ConfigValue { value, .. },
                    ..
                }) => Ok(JointAngle(value).to_deg()),
                Ok(a) => Err(format!(
                    "unexpected answer to a configuration read: {:?}",
                    a.reply
                )),
                Err(e) => Err(e.to_string()),
            };
            match (v, out.entry(r).or_insert(Ok([0.0; 2]))) {
                (Ok(d), Ok(both)) => both[k] = d,
                (Err(e), slot) => *slot = Err(e),
                (Ok(_), Err(_)) => {}
            }
        }
    }
    out
}
