//! The measurement refuses, never invents: an image without enough of the layout's fiducials,
//! with fiducials that do not sit where the catalogue puts them, or from a camera whose field
//! does not hold them, is an error naming which.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{ideal, nominal_camera};
use tessera_geometry::Layout;
use tessera_metrology::pipeline::{MeasureConfig, MeasureRequest, measure};
use tessera_metrology::scene::{SceneConfig, fiducial_points, random_scene};
use tessera_metrology::{Camera, Image, MetrologyError};

/// A segment image with the fibres of a random scene and the fiducials `lit` picks.
fn image(layout: &Layout, cam: &Camera, lit: impl Fn(usize) -> bool) -> Image {
    let scene = random_scene(layout, &SceneConfig::default(), 5).unwrap();
    let fiducials: Vec<[f64; 2]> = fiducial_points(layout)
        .into_iter()
        .enumerate()
        .filter(|(k, _)| lit(*k))
        .map(|(_, p)| p)
        .collect();
    cam.render(&scene.lit_fibres_mm(), &fiducials, 5).unwrap()
}

#[test]
fn an_image_with_a_third_of_the_fiducials_is_refused() {
    let layout = Layout::preset("segment").unwrap();
    let cam = ideal(nominal_camera(&layout));
    let request = MeasureRequest::from_layout(&layout, None, None).unwrap();
    let config = MeasureConfig::default();
    // All fiducials: measured.
    let all = image(&layout, &cam, |_| true);
    let m = measure(&all, &cam, &request, &config).unwrap();
    assert_eq!(m.fiducials.fit.used_count(), layout.fiducials.len());
    // A third of them: enough for a transform, not enough to vouch for the image.
    let few = image(&layout, &cam, |k| k % 3 == 0);
    let e = measure(&few, &cam, &request, &config).unwrap_err();
    let n = layout.fiducials.len();
    match e {
        MetrologyError::FiducialsNotFound {
            identified,
            catalogued,
            required,
        } => {
            assert_eq!(catalogued, n);
            assert_eq!(required, n.div_ceil(2));
            assert!(
                identified >= 3 && identified <= n.div_ceil(3),
                "{identified}"
            );
        }
        other => panic!("expected FiducialsNotFound, got {other}"),
    }
}

#[test]
fn fiducials_off_their_catalogue_positions_are_refused() {
    let layout = Layout::preset("segment").unwrap();
    let cam = ideal(nominal_camera(&layout));
    let img = image(&layout, &cam, |_| true);
    let mut request = MeasureRequest::from_layout(&layout, None, None).unwrap();
    // The catalogue is wrong by 60 um, alternately in x and y: every fiducial still pairs.
    for (k, f) in request.fiducials.iter_mut().enumerate() {
        f.position_mm[k % 2] += if k % 4 < 2 { 0.06 } else { -0.06 };
    }
    let e = measure(&img, &cam, &request, &MeasureConfig::default()).unwrap_err();
    match &e {
        MetrologyError::FiducialResidual {
            rms_um, bound_um, ..
        } => {
            assert!(*rms_um > 40.0 && *rms_um < 80.0, "{rms_um}");
            assert_eq!(*bound_um, 25.0);
        }
        other => panic!("expected FiducialResidual, got {other}"),
    }
    assert!(e.to_string().contains("beyond the bound of 25.0 um"), "{e}");
}

#[test]
fn an_image_from_a_camera_of_another_field_is_refused() {
    let layout = Layout::preset("segment").unwrap();
    let cam = ideal(nominal_camera(&layout));
    let img = image(&layout, &cam, |_| true);
    // The same sensor believed to look at a field shifted by 60 % of its width.
    let mut other = cam.clone();
    other.optics.centre_px[0] += 0.6 * cam.optics.width_px as f64;
    let request = MeasureRequest::from_layout(&layout, None, None).unwrap();
    let e = measure(&img, &other, &request, &MeasureConfig::default()).unwrap_err();
    assert!(matches!(e, MetrologyError::ForeignCamera(_)), "{e}");
    assert!(e.to_string().contains("camera of another geometry"), "{e}");
}
