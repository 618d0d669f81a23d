//! Trajectory upload encoding.
//!
//! A trajectory gives each axis a start angle and up to [`MAX_WAYPOINTS_PER_AXIS`] waypoints
//! (paper, "Trajectory-level avoidance": up to 50 segments per axis). Playback is **piecewise
//! linear in joint angle between waypoints**, evaluated at every 2 kHz tick; that is the contract
//! the planner's verifier checks, and waypoint times are whole ticks so nothing is lost in the
//! encoding.
//!
//! On the wire:
//!
//! * [`TrajectoryBegin`] (one frame, 8 bytes): `slot: u8`, then a 56-bit little-endian field
//!   holding `n_alpha: 6 bits`, `n_beta: 6 bits`, `alpha_start: i22`, `beta_start: i22`
//!   (joint-angle units of 0.0005 deg, so starts within +/-1048 deg).
//! * data frames: the alpha steps then the beta steps, **two steps per 8-byte frame**, each step
//!   a little-endian `u32` = `dt: 12 bits` (ticks of 0.5 ms, 1-4095, i.e. up to 2.05 s)
//!   `| dangle: i20 << 12` (0.0005 deg, +/-262 deg). The identifier's sequence field holds the
//!   frame index, so a node places frames that arrive in any order and reports which it lacks.
//!   A zero word (dt = 0) pads the last frame when the step count is odd.
//! * [`crate::Request::TrajectoryEnd`]: the CRC-32/ISO-HDLC of the begin payload followed by
//!   every data payload in index order. The reply carries the 64-bit map of received frames.
//!
//! Resolution: angle 0.0005 deg (0.016 um at the fibre on a 1.8 mm arm), time 0.5 ms. Rounding
//! absolute waypoints to that grid and then differencing is exact: [`TrajectoryUpload`] and
//! [`TrajectoryAssembler`] round-trip every representable trajectory bit for bit.

use core::fmt;

use crate::crc::Crc32;
use crate::msg::wire::{low_bits, sign_extend};
use crate::units::{JointAngle, Ticks};

/// Most waypoints (segments) per axis (paper).
pub const MAX_WAYPOINTS_PER_AXIS: usize = 50;
/// Trajectory slots a positioner stores, so the valid range of every `slot` field is
/// `0..TRAJECTORY_SLOTS`. The paper's EPFL design stores up to 50 per positioner ("Camera
/// Positioning Feedback"); the firmware's flash layout sizes its store from this constant.
pub const TRAJECTORY_SLOTS: u8 = 50;
/// Most data frames of one upload.
pub const MAX_DATA_FRAMES: usize = MAX_WAYPOINTS_PER_AXIS;
/// Longest single step, ticks.
pub const MAX_STEP_TICKS: u32 = (1 << 12) - 1;
/// Largest step angle magnitude, joint-angle units.
pub const MAX_STEP_ANGLE: i32 = (1 << 19) - 1;
/// Largest start-angle magnitude, joint-angle units.
pub const MAX_START_ANGLE: i32 = (1 << 21) - 1;

/// Why a trajectory cannot be encoded or assembled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrajectoryError {
    /// More than 50 waypoints on an axis.
    TooManyWaypoints {
        /// 0 alpha, 1 beta.
        axis: u8,
        /// Count given.
        count: usize,
    },
    /// A waypoint is not strictly later than the previous one (or than t = 0).
    TimeNotIncreasing {
        /// 0 alpha, 1 beta.
        axis: u8,
        /// Waypoint index.
        index: usize,
    },
    /// A step lasts longer than 4095 ticks (2.05 s): insert an intermediate waypoint.
    StepTooLong {
        /// 0 alpha, 1 beta.
        axis: u8,
        /// Waypoint index.
        index: usize,
    },
    /// A step turns more than 262 deg: insert an intermediate waypoint.
    StepTooLarge {
        /// 0 alpha, 1 beta.
        axis: u8,
        /// Waypoint index.
        index: usize,
    },
    /// A start angle outside +/-1048 deg.
    StartOutOfRange {
        /// 0 alpha, 1 beta.
        axis: u8,
    },
    /// A data frame index beyond the frames announced by the begin frame.
    FrameIndex(u8),
    /// A data frame before any begin frame.
    NoBegin,
    /// A data frame holds a padding word where a step is due, or a step where padding is due.
    Padding(u8),
    /// A frame index arrived twice with different contents.
    Conflict(u8),
}

impl fmt::Display for TrajectoryError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let axis = |a: &u8| if *a == 0 { "alpha" } else { "beta" };
        match self {
            Self::TooManyWaypoints { axis: a, count } => {
                write!(
                    f,
                    "{} has {count} waypoints, at most {MAX_WAYPOINTS_PER_AXIS}",
                    axis(a)
                )
            }
            Self::TimeNotIncreasing { axis: a, index } => {
                write!(
                    f,
                    "{} waypoint {index} is not later than the one before",
                    axis(a)
                )
            }
            Self::StepTooLong { axis: a, index } => {
                write!(
                    f,
                    "{} step {index} lasts more than {MAX_STEP_TICKS} ticks (2.05 s)",
                    axis(a)
                )
            }
            Self::StepTooLarge { axis: a, index } => {
                write!(f, "{} step {index} turns more than 262 deg", axis(a))
            }
            Self::StartOutOfRange { axis: a } => {
                write!(f, "{} start angle outside +/-1048 deg", axis(a))
            }
            Self::FrameIndex(i) => write!(f, "data frame {i} beyond the announced frames"),
            Self::NoBegin => f.write_str("trajectory data before trajectory_begin"),
            Self::Padding(i) => write!(f, "data frame {i} has misplaced padding"),
            Self::Conflict(i) => write!(f, "data frame {i} received twice with different contents"),
        }
    }
}

impl core::error::Error for TrajectoryError {}

/// One absolute waypoint: the axis reaches `angle` at `t` after the start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Waypoint {
    /// Time since playback start.
    pub t: Ticks,
    /// Joint angle.
    pub angle: JointAngle,
}

/// One packed step: the difference between consecutive waypoints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Step {
    /// Duration, ticks (1-4095).
    pub dt: u16,
    /// Angle change, joint-angle units (+/-524287).
    pub dangle: i32,
}

impl Step {
    /// The 32-bit wire word (`dt | dangle << 12`).
    pub const fn pack(self) -> u32 {
        (self.dt as u32 & 0xFFF) | ((low_bits(self.dangle as i64, 20) as u32) << 12)
    }

    /// The step of a wire word; `None` for the zero padding word.
    pub const fn unpack(word: u32) -> Option<Self> {
        let dt = (word & 0xFFF) as u16;
        if dt == 0 {
            return None;
        }
        Some(Self {
            dt,
            dangle: sign_extend((word >> 12) as u64, 20) as i32,
        })
    }
}

/// The first frame of an upload.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TrajectoryBegin {
    /// Destination slot.
    pub slot: u8,
    /// Alpha waypoint count (0-50).
    pub n_alpha: u8,
    /// Beta waypoint count (0-50).
    pub n_beta: u8,
    /// Alpha angle at t = 0: playback refuses to start elsewhere.
    pub alpha_start: JointAngle,
    /// Beta angle at t = 0.
    pub beta_start: JointAngle,
}

impl TrajectoryBegin {
    /// Data frames that follow.
    pub const fn data_frames(&self) -> usize {
        (self.n_alpha as usize + self.n_beta as usize).div_ceil(2)
    }

    pub(crate) fn pack_fields(&self) -> u64 {
        u64::from(self.n_alpha & 0x3F)
            | (u64::from(self.n_beta & 0x3F) << 6)
            | (low_bits(i64::from(self.alpha_start.0), 22) << 12)
            | (low_bits(i64::from(self.beta_start.0), 22) << 34)
    }

    pub(crate) fn unpack_fields(slot: u8, v: u64) -> Self {
        Self {
            slot,
            n_alpha: (v & 0x3F) as u8,
            n_beta: ((v >> 6) & 0x3F) as u8,
            alpha_start: JointAngle(sign_extend(v >> 12, 22) as i32),
            beta_start: JointAngle(sign_extend(v >> 34, 22) as i32),
        }
    }

    /// Checks counts and start ranges.
    pub fn validate(&self) -> Result<(), TrajectoryError> {
        for (axis, n) in [(0u8, self.n_alpha), (1, self.n_beta)] {
            if usize::from(n) > MAX_WAYPOINTS_PER_AXIS {
                return Err(TrajectoryError::TooManyWaypoints {
                    axis,
                    count: n.into(),
                });
            }
        }
        for (axis, a) in [(0u8, self.alpha_start), (1, self.beta_start)] {
            if a.0.unsigned_abs() > MAX_START_ANGLE as u32 {
                return Err(TrajectoryError::StartOutOfRange { axis });
            }
        }
        Ok(())
    }

    /// The begin payload (8 bytes), as covered by the CRC.
    pub fn payload(&self) -> [u8; 8] {
        let f = self.pack_fields().to_le_bytes();
        [self.slot, f[0], f[1], f[2], f[3], f[4], f[5], f[6]]
    }
}

const MAX_STEPS: usize = 2 * MAX_WAYPOINTS_PER_AXIS;

fn steps_of(
    axis: u8,
    start: JointAngle,
    points: &[Waypoint],
    out: &mut [u32],
) -> Result<(), TrajectoryError> {
    if points.len() > MAX_WAYPOINTS_PER_AXIS {
        return Err(TrajectoryError::TooManyWaypoints {
            axis,
            count: points.len(),
        });
    }
    let mut prev = Waypoint {
        t: Ticks(0),
        angle: start,
    };
    for (index, (p, slot)) in points.iter().zip(out.iter_mut()).enumerate() {
        if p.t <= prev.t {
            return Err(TrajectoryError::TimeNotIncreasing { axis, index });
        }
        let dt = p.t.0 - prev.t.0;
        if dt > MAX_STEP_TICKS {
            return Err(TrajectoryError::StepTooLong { axis, index });
        }
        let dangle = i64::from(p.angle.0) - i64::from(prev.angle.0);
        if dangle.unsigned_abs() > MAX_STEP_ANGLE as u64 {
            return Err(TrajectoryError::StepTooLarge { axis, index });
        }
        *slot = Step {
            dt: dt as u16,
            dangle: dangle as i32,
        }
        .pack();
        prev = *p;
    }
    Ok(())
}

fn data_payload(words: &[u32; MAX_STEPS], index: usize) -> [u8; 8] {
    let a = words.get(2 * index).copied().unwrap_or(0).to_le_bytes();
    let b = words.get(2 * index + 1).copied().unwrap_or(0).to_le_bytes();
    [a[0], a[1], a[2], a[3], b[0], b[1], b[2], b[3]]
}

fn upload_crc(begin: &TrajectoryBegin, words: &[u32; MAX_STEPS]) -> u32 {
    let mut crc = Crc32::new();
    crc.update(&begin.payload());
    for i in 0..begin.data_frames() {
        crc.update(&data_payload(words, i));
    }
    crc.finish()
}

/// A trajectory ready to send: the begin frame, the data frames and the end checksum. No
/// allocation, so firmware tests and the host share it.
#[derive(Debug, Clone)]
pub struct TrajectoryUpload {
    begin: TrajectoryBegin,
    words: [u32; MAX_STEPS],
    crc32: u32,
}

impl TrajectoryUpload {
    /// Encodes the absolute waypoints of both axes into slot `slot`.
    pub fn new(
        slot: u8,
        alpha_start: JointAngle,
        alpha: &[Waypoint],
        beta_start: JointAngle,
        beta: &[Waypoint],
    ) -> Result<Self, TrajectoryError> {
        let begin = TrajectoryBegin {
            slot,
            n_alpha: alpha.len().min(63) as u8,
            n_beta: beta.len().min(63) as u8,
            alpha_start,
            beta_start,
        };
        if alpha.len() > MAX_WAYPOINTS_PER_AXIS {
            return Err(TrajectoryError::TooManyWaypoints {
                axis: 0,
                count: alpha.len(),
            });
        }
        if beta.len() > MAX_WAYPOINTS_PER_AXIS {
            return Err(TrajectoryError::TooManyWaypoints {
                axis: 1,
                count: beta.len(),
            });
        }
        begin.validate()?;
        let mut words = [0u32; MAX_STEPS];
        let (wa, wb) = words.split_at_mut(alpha.len());
        steps_of(0, alpha_start, alpha, wa)?;
        steps_of(1, beta_start, beta, wb)?;
        let crc32 = upload_crc(&begin, &words);
        Ok(Self {
            begin,
            words,
            crc32,
        })
    }

    /// The begin frame's content.
    pub fn begin(&self) -> TrajectoryBegin {
        self.begin
    }

    /// The data frames as `(index, payload)`.
    pub fn data(&self) -> impl Iterator<Item = (u8, [u8; 8])> + '_ {
        (0..self.begin.data_frames()).map(|i| (i as u8, data_payload(&self.words, i)))
    }

    /// The checksum carried by the end frame.
    pub fn crc32(&self) -> u32 {
        self.crc32
    }

    /// Total frames of the upload (begin + data + end).
    pub fn frame_count(&self) -> usize {
        self.begin.data_frames() + 2
    }
}

/// What an assembler has after an end frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EndOutcome {
    /// Complete and the checksum matches.
    Complete,
    /// Some data frames are missing (see the received map).
    Incomplete,
    /// Every frame arrived but the checksum differs.
    ChecksumMismatch,
    /// No begin frame was received.
    NoBegin,
}

/// Node-side reassembly of an upload, tolerant of frames in any order and of duplicates.
#[derive(Debug, Clone)]
pub struct TrajectoryAssembler {
    begin: Option<TrajectoryBegin>,
    words: [u32; MAX_STEPS],
    received: u64,
}

impl Default for TrajectoryAssembler {
    fn default() -> Self {
        Self::new()
    }
}

impl TrajectoryAssembler {
    /// An empty assembler.
    pub const fn new() -> Self {
        Self {
            begin: None,
            words: [0; MAX_STEPS],
            received: 0,
        }
    }

    /// Starts a new upload, discarding any previous one.
    pub fn begin(&mut self, begin: TrajectoryBegin) -> Result<(), TrajectoryError> {
        begin.validate()?;
        *self = Self::new();
        self.begin = Some(begin);
        Ok(())
    }

    /// Stores one data frame (its two raw words).
    pub fn data(&mut self, index: u8, words: [u32; 2]) -> Result<(), TrajectoryError> {
        let begin = self.begin.ok_or(TrajectoryError::NoBegin)?;
        let i = usize::from(index);
        if i >= begin.data_frames() {
            return Err(TrajectoryError::FrameIndex(index));
        }
        let total = usize::from(begin.n_alpha) + usize::from(begin.n_beta);
        for (k, w) in words.iter().enumerate() {
            let due = 2 * i + k < total;
            if due == (Step::unpack(*w).is_none()) {
                return Err(TrajectoryError::Padding(index));
            }
        }
        let bit = 1u64 << i;
        let (a, b) = (2 * i, 2 * i + 1);
        if self.received & bit != 0 {
            let same = self.words.get(a) == Some(&words[0]) && self.words.get(b) == Some(&words[1]);
            return if same {
                Ok(())
            } else {
                Err(TrajectoryError::Conflict(index))
            };
        }
        if let Some(s) = self.words.get_mut(a) {
            *s = words[0];
        }
        if let Some(s) = self.words.get_mut(b) {
            *s = words[1];
        }
        self.received |= bit;
        Ok(())
    }

    /// Map of data frames received (bit i = frame i).
    pub fn received(&self) -> u64 {
        self.received
    }

    /// The begin frame of the current upload.
    pub fn header(&self) -> Option<TrajectoryBegin> {
        self.begin
    }

    /// Checks completeness and the checksum.
    pub fn end(&self, crc32: u32) -> EndOutcome {
        let Some(begin) = self.begin else {
            return EndOutcome::NoBegin;
        };
        let n = begin.data_frames();
        let all = if n >= 64 { u64::MAX } else { (1u64 << n) - 1 };
        if self.received & all != all {
            EndOutcome::Incomplete
        } else if upload_crc(&begin, &self.words) != crc32 {
            EndOutcome::ChecksumMismatch
        } else {
            EndOutcome::Complete
        }
    }

    /// The steps of one axis (0 alpha, 1 beta) of the current upload.
    pub fn steps(&self, axis: u8) -> impl Iterator<Item = Step> + '_ {
        let (na, nb) = self
            .begin
            .map_or((0, 0), |b| (usize::from(b.n_alpha), usize::from(b.n_beta)));
        let range = if axis == 0 { 0..na } else { na..na + nb };
        range.filter_map(move |i| self.words.get(i).copied().and_then(Step::unpack))
    }

    /// The absolute waypoints of one axis, rebuilt from the steps.
    pub fn waypoints(&self, axis: u8) -> impl Iterator<Item = Waypoint> + '_ {
        let start = self.begin.map_or(JointAngle::ZERO, |b| {
            if axis == 0 {
                b.alpha_start
            } else {
                b.beta_start
            }
        });
        self.steps(axis).scan(
            Waypoint {
                t: Ticks(0),
                angle: start,
            },
            |acc, s| {
                acc.t = Ticks(acc.t.0.saturating_add(u32::from(s.dt)));
                acc.angle = JointAngle(acc.angle.0.wrapping_add(s.dangle));
                Some(*acc)
            },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wp(t: u32, a: i32) -> Waypoint {
        Waypoint {
            t: Ticks(t),
            angle: JointAngle(a),
        }
    }

    #[test]
    fn step_packing_extremes() {
        for s in [
            Step { dt: 1, dangle: 0 },
            Step {
                dt: 4095,
                dangle: MAX_STEP_ANGLE,
            },
            Step {
                dt: 7,
                dangle: -MAX_STEP_ANGLE - 1,
            },
        ] {
            assert_eq!(Step::unpack(s.pack()), Some(s));
        }
        assert_eq!(Step::unpack(0), None);
    }

    #[test]
    fn upload_round_trip_out_of_order() {
        let alpha = [wp(100, 5000), wp(300, -2000), wp(4395, 100_000)];
        let beta = [wp(10, 1), wp(20, 2)];
        let up = TrajectoryUpload::new(4, JointAngle(10), &alpha, JointAngle(-10), &beta).unwrap();
        assert_eq!(up.frame_count(), 2 + 3);
        let mut asm = TrajectoryAssembler::new();
        asm.begin(up.begin()).unwrap();
        let frames: [(u8, [u8; 8]); 3] = {
            let mut v = [(0u8, [0u8; 8]); 3];
            for (d, s) in v.iter_mut().zip(up.data()) {
                *d = s;
            }
            v
        };
        assert_eq!(asm.end(up.crc32()), EndOutcome::Incomplete);
        for (i, p) in frames.iter().rev() {
            let w0 = u32::from_le_bytes([p[0], p[1], p[2], p[3]]);
            let w1 = u32::from_le_bytes([p[4], p[5], p[6], p[7]]);
            asm.data(*i, [w0, w1]).unwrap();
            asm.data(*i, [w0, w1]).unwrap();
        }
        assert_eq!(asm.end(up.crc32()), EndOutcome::Complete);
        assert_eq!(asm.end(up.crc32() ^ 1), EndOutcome::ChecksumMismatch);
        assert!(asm.waypoints(0).eq(alpha.iter().copied()));
        assert!(asm.waypoints(1).eq(beta.iter().copied()));
    }

    #[test]
    fn refuses_bad_trajectories() {
        let z = JointAngle::ZERO;
        assert_eq!(
            TrajectoryUpload::new(0, z, &[wp(0, 1)], z, &[]).unwrap_err(),
            TrajectoryError::TimeNotIncreasing { axis: 0, index: 0 }
        );
        assert_eq!(
            TrajectoryUpload::new(0, z, &[], z, &[wp(4096, 1)]).unwrap_err(),
            TrajectoryError::StepTooLong { axis: 1, index: 0 }
        );
        assert_eq!(
            TrajectoryUpload::new(0, z, &[wp(1, MAX_STEP_ANGLE + 1)], z, &[]).unwrap_err(),
            TrajectoryError::StepTooLarge { axis: 0, index: 0 }
        );
        let many = [wp(1, 0); 51];
        assert!(matches!(
            TrajectoryUpload::new(0, z, &many, z, &[]),
            Err(TrajectoryError::TooManyWaypoints { axis: 0, count: 51 })
        ));
        assert_eq!(
            TrajectoryUpload::new(0, JointAngle(MAX_START_ANGLE + 1), &[], z, &[]).unwrap_err(),
            TrajectoryError::StartOutOfRange { axis: 0 }
        );
    }

    #[test]
    fn assembler_rejects_bad_frames() {
        let mut asm = TrajectoryAssembler::new();
        assert_eq!(asm.data(0, [1, 1]), Err(TrajectoryError::NoBegin));
        asm.begin(TrajectoryBegin {
            slot: 0,
            n_alpha: 1,
            n_beta: 0,
            ..Default::default()
        })
        .unwrap();
        assert_eq!(asm.data(1, [1, 0]), Err(TrajectoryError::FrameIndex(1)));
        assert_eq!(asm.data(0, [1, 1]), Err(TrajectoryError::Padding(0)));
        assert_eq!(asm.data(0, [0, 0]), Err(TrajectoryError::Padding(0)));
        asm.data(0, [1, 0]).unwrap();
        assert_eq!(asm.data(0, [2, 0]), Err(TrajectoryError::Conflict(0)));
    }
}
