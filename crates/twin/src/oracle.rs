//! The truth firewall's one door: [`Oracle`], a read-only view of what the twin knows and the
//! host must find out (true joint angles, fibre positions, each robot's part and calibration,
//! rotor offsets).
//!
//! The host sees the twin only through CAN frames ([`crate::Segment`]) and Fiber View Camera
//! pixels ([`crate::FocalPlane::render_fvc_image`]); everything else goes through an `Oracle`,
//! whose users are reports, plots, the camera renderer and tests. `tessera-host`'s test
//! `truth_firewall` fails if a control-path module names it.

use tessera_geometry::{JointAngles, Layout, Point2, RobotCalibration};

use crate::params::AxisParams;
use crate::plane::FocalPlane;

/// Read-only access to a twin focal plane's ground truth (layout order throughout).
#[derive(Debug, Clone, Copy)]
pub struct Oracle<'a> {
    plane: &'a FocalPlane,
}

impl<'a> Oracle<'a> {
    /// The oracle of `plane`.
    pub fn new(plane: &'a FocalPlane) -> Self {
        Self { plane }
    }

    fn mcus(&self) -> impl Iterator<Item = Option<&'a crate::mcu::Mcu>> + 'a {
        let plane = self.plane;
        (0..plane.robot_count()).map(move |i| {
            let s = plane.slot(i).ok()?;
            plane
                .segments
                .get(s.segment)
                .and_then(|g| g.boards.get(s.board))
                .and_then(|b| b.mcus.get(s.positioner))
        })
    }

    /// True joint angles of every robot, degrees.
    pub fn joints_deg(&self) -> Vec<[f64; 2]> {
        self.mcus()
            .map(|m| m.map_or([0.0; 2], crate::mcu::Mcu::joints_deg))
            .collect()
    }

    /// The layout with every robot's true calibration (centre, arm lengths, zeros).
    pub fn layout(&self) -> &'a Layout {
        &self.plane.layout
    }

    /// Every robot's true calibration.
    pub fn calibrations(&self) -> Vec<RobotCalibration> {
        self.plane
            .layout
            .robots
            .iter()
            .map(|r| r.calibration)
            .collect()
    }

    /// True fibre positions, mm on the focal plane.
    pub fn fibre_positions(&self) -> Vec<Point2> {
        self.joints_deg()
            .iter()
            .zip(&self.plane.layout.robots)
            .map(|(j, r)| r.calibration.forward(JointAngles::new(j[0], j[1])))
            .collect()
    }

    /// True fibre positions as `[x, y]` mm.
    pub fn fibre_xy_mm(&self) -> Vec<[f64; 2]> {
        self.fibre_positions()
            .iter()
            .map(|p| [p.x_mm, p.y_mm])
            .collect()
    }

    /// Every robot's true (alpha, beta) part: its own motor, gear and stops in the
    /// adversarial world.
    pub fn axis_params(&self) -> Vec<[AxisParams; 2]> {
        self.mcus()
            .flatten()
            .map(|m| [m.axes[0].params, m.axes[1].params])
            .collect()
    }

    /// True (alpha, beta) gear backlash of every robot, deg.
    pub fn backlash_deg(&self) -> Vec<[f64; 2]> {
        self.axis_params()
            .iter()
            .map(|p| [p[0].gear.backlash_deg, p[1].gear.backlash_deg])
            .collect()
    }

    /// True electrical offset of every rotor (what the datum estimates as alpha_hs0), rad.
    pub fn rotor_offsets_rad(&self) -> Vec<[f64; 2]> {
        self.mcus()
            .flatten()
            .map(|m| {
                [
                    m.axes[0].electrical_offset_rad,
                    m.axes[1].electrical_offset_rad,
                ]
            })
            .collect()
    }

    /// Every robot's MCU unique id.
    pub fn uids(&self) -> Vec<[u8; 12]> {
        self.mcus()
            .map(|m| m.map_or([0; 12], |m| m.hw.uid))
            .collect()
    }
}

impl FocalPlane {
    /// The plane's ground truth, for reports, plots, the camera renderer and tests.
    pub fn oracle(&self) -> Oracle<'_> {
        Oracle::new(self)
    }
}
