//! The independent plan verifier.
//!
//! It shares no code with the planner beyond the geometry crate (capsules, distances, the
//! layout) and the plan data types: its own interpolation of the firmware contract (linear
//! between `(0, start)` and the waypoints, hold after the last), its own kinematic checks, and
//! a different continuous-time contact test (interval bisection with exact Lipschitz bounds,
//! [`contact`]), where the planner uses conservative advancement with a margin.
//!
//! It checks, for every robot and axis: the start equals the current pose, times strictly
//! increase, at most the allowed number of waypoints, values on the wire grid and within the
//! step bounds, angles within the joint ranges (exact: extremes of a piecewise-linear path are
//! at its waypoints), the speed, velocity-step and acceleration limits of [`AxisLimits`], and
//! that disabled robots do not move; and for every pair of robots (and robot and fiducial) that
//! can touch, that the shapes never come closer than `clearance_mm` at any instant.
//!
//! [`AxisLimits`]: crate::limits::AxisLimits

pub mod contact;
mod kinematic;
mod tolerant;

pub use tolerant::new_findings;

use serde::{Deserialize, Serialize};
use tessera_geometry::{JointAngles, Layout};

use crate::limits::{MotionLimits, WireGrid};
use crate::trajectory::{AxisTrajectory, Plan};

/// Verifier settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct VerifyConfig {
    /// Limits to check against.
    pub limits: MotionLimits,
    /// Wire grid to require, if any.
    pub grid: Option<WireGrid>,
    /// Smallest allowed clearance between shapes, mm (0 = touching is the limit).
    pub clearance_mm: f64,
}

impl Default for VerifyConfig {
    fn default() -> Self {
        Self {
            limits: MotionLimits::default(),
            grid: Some(WireGrid::default()),
            clearance_mm: 0.0,
        }
    }
}

/// What a robot touched.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Obstacle {
    /// Another robot's beta arm.
    Robot(usize),
    /// A fiducial's keep-out disk.
    Fiducial(usize),
}

impl std::fmt::Display for Obstacle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Robot(j) => write!(f, "robot {j}"),
            Self::Fiducial(k) => write!(f, "fiducial {k}"),
        }
    }
}

/// A contact (or a clearance below the configured minimum).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Contact {
    /// Time of the contact, s (the earliest found for this pair, to the verifier's resolution).
    pub time_s: f64,
    /// Robot.
    pub robot: usize,
    /// What it touched.
    pub other: Obstacle,
    /// Clearance found there, mm (negative = overlap).
    pub clearance_mm: f64,
}

/// Which axis a finding is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Axis {
    /// Alpha.
    Alpha,
    /// Beta.
    Beta,
}

/// One problem found in a plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Finding {
    /// Shapes too close.
    Contact(Contact),
    /// The plan does not have one trajectory per robot in order.
    Shape(String),
    /// A value is NaN or infinite.
    NotFinite {
        /// Robot.
        robot: usize,
        /// Axis.
        axis: Axis,
    },
    /// Start differs from the current pose.
    StartMismatch {
        /// Robot.
        robot: usize,
        /// Axis.
        axis: Axis,
        /// Plan start, deg.
        plan_deg: f64,
        /// Current, deg.
        current_deg: f64,
    },
    /// Waypoint `index` is not later than the previous point.
    TimeNotIncreasing {
        /// Robot.
        robot: usize,
        /// Axis.
        axis: Axis,
        /// Waypoint index.
        index: usize,
    },
    /// More waypoints than the firmware stores.
    TooManyWaypoints {
        /// Robot.
        robot: usize,
        /// Axis.
        axis: Axis,
        /// Count.
        count: usize,
    },
    /// A value not on the wire grid, or a step beyond its bounds.
    Wire {
        /// Robot.
        robot: usize,
        /// Axis.
        axis: Axis,
        /// Waypoint index (0 = start angle for angle findings).
        index: usize,
        /// What is wrong.
        what: String,
    },
    /// Angle outside the joint range.
    OutOfRange {
        /// Robot.
        robot: usize,
        /// Axis.
        axis: Axis,
        /// Waypoint index.
        index: usize,
        /// Angle, deg.
        angle_deg: f64,
    },
    /// A speed, velocity-step or acceleration limit exceeded.
    Limit {
        /// Robot.
        robot: usize,
        /// Axis.
        axis: Axis,
        /// Waypoint index (segment ending there, or junction at it).
        index: usize,
        /// Which limit and by how much.
        what: String,
    },
    /// A disabled robot moves.
    DisabledMoves {
        /// Robot.
        robot: usize,
    },
}

impl Finding {
    /// Robots this finding is about.
    pub fn robots(&self) -> Vec<usize> {
        match self {
            Finding::Contact(c) => match c.other {
                Obstacle::Robot(j) => vec![c.robot, j],
                Obstacle::Fiducial(_) => vec![c.robot],
            },
            Finding::Shape(_) => Vec::new(),
            Finding::NotFinite { robot, .. }
            | Finding::StartMismatch { robot, .. }
            | Finding::TimeNotIncreasing { robot, .. }
            | Finding::TooManyWaypoints { robot, .. }
            | Finding::Wire { robot, .. }
            | Finding::OutOfRange { robot, .. }
            | Finding::Limit { robot, .. }
            | Finding::DisabledMoves { robot } => vec![*robot],
        }
    }
}

/// Result of verifying a plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VerificationReport {
    /// Every finding (one contact per pair at most).
    pub findings: Vec<Finding>,
    /// The earliest contact of all.
    pub first_contact: Option<Contact>,
    /// Robot-robot and robot-fiducial pairs checked continuously.
    pub pairs_checked: usize,
    /// Smallest clearance seen at any evaluated instant, mm.
    pub min_clearance_mm: f64,
}

impl VerificationReport {
    /// No findings.
    pub fn is_clean(&self) -> bool {
        self.findings.is_empty()
    }

    /// Every robot named by a finding, ascending, without repeats.
    pub fn robots_involved(&self) -> Vec<usize> {
        let mut v: Vec<usize> = self.findings.iter().flat_map(Finding::robots).collect();
        v.sort_unstable();
        v.dedup();
        v
    }
}

/// Verify `plan` for `layout`, starting from `current`, with `disabled` robots fixed.
pub fn verify(
    layout: &Layout,
    plan: &Plan,
    current: &[JointAngles],
    disabled: &[bool],
    cfg: &VerifyConfig,
) -> VerificationReport {
    let n = layout.robots.len();
    let mut findings = Vec::new();
    if plan.trajectories.len() != n || current.len() != n || disabled.len() != n {
        findings.push(Finding::Shape(format!(
            "plan has {} trajectories, current {} poses, disabled {} flags, layout {} robots",
            plan.trajectories.len(),
            current.len(),
            disabled.len(),
            n
        )));
        return VerificationReport {
            findings,
            first_contact: None,
            pairs_checked: 0,
            min_clearance_mm: f64::NAN,
        };
    }
    if let Some((i, _)) = plan
        .trajectories
        .iter()
        .enumerate()
        .find(|(i, t)| t.robot != *i)
    {
        findings.push(Finding::Shape(format!(
            "trajectory {i} is not for robot {i}"
        )));
        return VerificationReport {
            findings,
            first_contact: None,
            pairs_checked: 0,
            min_clearance_mm: f64::NAN,
        };
    }
    for (i, t) in plan.trajectories.iter().enumerate() {
        findings.extend(kinematic::check_robot(
            layout,
            i,
            t,
            current[i],
            disabled[i],
            cfg,
        ));
    }
    // Contacts are only meaningful on well-formed trajectories.
    let well_formed = !findings.iter().any(|f| {
        matches!(
            f,
            Finding::NotFinite { .. } | Finding::TimeNotIncreasing { .. }
        )
    });
    let (contacts, pairs, min_c) = if well_formed {
        contact::check_all(layout, plan, cfg.clearance_mm)
    } else {
        (Vec::new(), 0, f64::NAN)
    };
    let first_contact = contacts
        .iter()
        .copied()
        .min_by(|a, b| a.time_s.total_cmp(&b.time_s));
    findings.extend(contacts.into_iter().map(Finding::Contact));
    VerificationReport {
        findings,
        first_contact,
        pairs_checked: pairs,
        min_clearance_mm: min_c,
    }
}

/// Robots whose final pose is within `tol_deg` of their target on both axes (robots without a
/// target are not counted).
pub fn count_on_target(plan: &Plan, targets: &[Option<JointAngles>], tol_deg: f64) -> usize {
    let end = |a: &AxisTrajectory| a.waypoints.last().map_or(a.start_deg, |w| w.angle_deg);
    plan.trajectories
        .iter()
        .zip(targets)
        .filter(|(t, g)| {
            g.is_some_and(|g| {
                (end(&t.alpha) - g.alpha_deg).abs() <= tol_deg
                    && (end(&t.beta) - g.beta_deg).abs() <= tol_deg
            })
        })
        .count()
}
