//! Typed errors of the planner, the verifier inputs and the target files.

use thiserror::Error;

/// Everything that stops a plan from being made (as opposed to robots that cannot reach their
/// targets, which are reported per robot in a successful outcome).
#[derive(Debug, Error, Clone, PartialEq)]
pub enum PlanError {
    /// Input vectors whose length is not the layout's robot count.
    #[error("{what} has {got} entries but the layout has {expected} robots")]
    LengthMismatch {
        /// Which input.
        what: &'static str,
        /// Entries given.
        got: usize,
        /// Robots in the layout.
        expected: usize,
    },
    /// A joint angle that is not finite or outside the joint ranges.
    #[error(
        "robot {robot}: {what} joint angles (alpha {alpha_deg}, beta {beta_deg}) deg are outside the joint ranges"
    )]
    OutOfRange {
        /// Robot index.
        robot: usize,
        /// `current` or `target`.
        what: &'static str,
        /// Alpha given.
        alpha_deg: f64,
        /// Beta given.
        beta_deg: f64,
    },
    /// The current configuration already has two arms (or an arm and a fiducial) in contact.
    #[error(
        "current configuration is already in contact: robot {robot} and {other} (clearance {clearance_mm:.4} mm); separate them by hand first"
    )]
    StartInContact {
        /// Robot index.
        robot: usize,
        /// The other party (`robot N` or `fiducial N`).
        other: String,
        /// Clearance found (negative = overlap).
        clearance_mm: f64,
    },
    /// A planner configuration value that makes no sense.
    #[error("invalid planner configuration: {0}")]
    InvalidConfig(String),
    /// Folded robots of this instrument collide with each other, so no safe staging exists.
    #[error("folded robots {0} and {1} collide: the instrument has no collision-free folded state")]
    UnsafeFold(usize, usize),
    /// A trajectory the protocol's encoding cannot carry (off its grid, or refused by
    /// [`tessera_protocol::trajectory::TrajectoryUpload::new`]).
    #[error("robot {robot}: trajectory cannot be uploaded: {message}")]
    Encoding {
        /// Robot index.
        robot: usize,
        /// What the encoding refused.
        message: String,
    },
    /// A geometry error.
    #[error(transparent)]
    Geometry(#[from] tessera_geometry::GeometryError),
}

/// A target or current-position file that cannot be read.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum InputError {
    /// A malformed line.
    #[error("line {line}: {message}")]
    Line {
        /// 1-based line number.
        line: usize,
        /// What was wrong.
        message: String,
    },
    /// The file has no data lines.
    #[error("no data lines (expected a header then `robot,x_mm,y_mm` rows)")]
    Empty,
}
