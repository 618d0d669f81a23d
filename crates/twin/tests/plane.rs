//! Focal-plane level: building from a layout, true fibre positions, FVC rendering.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use tessera_geometry::{InstrumentConfig, Layout};
use tessera_metrology::Camera;
use tessera_twin::{BoardConfig, FocalPlane};

#[test]
fn a_module_plane_renders_its_true_fibres() {
    let layout = Layout::module(InstrumentConfig::tessera()).unwrap();
    let mut plane = FocalPlane::new(layout, &BoardConfig::default(), 3).unwrap();
    assert_eq!(plane.robot_count(), 63);
    assert_eq!(plane.segments.len(), 1);
    assert_eq!(plane.segments[0].boards.len(), 3);
    plane.boot().unwrap();
    let fibres = plane.oracle().fibre_positions();
    let radius = fibres.iter().map(|p| p.norm()).fold(0.0, f64::max) + 5.0;
    let cam = Camera::covering(radius);
    let img = plane.render_fvc_image(&cam, 1).unwrap();
    let img2 = plane.render_fvc_image(&cam, 1).unwrap();
    assert_eq!(img.data(), img2.data());
    // 63 fibres + 3 fiducials: the image is far brighter than its darkest pixels.
    let max = img.data().iter().cloned().fold(f32::MIN, f32::max);
    let min = img.data().iter().cloned().fold(f32::MAX, f32::min);
    assert!(max > min + 2000.0, "max {max} min {min}");
    // An unknown robot is an error, not a panic.
    assert!(plane.slot(63).is_err());
}
