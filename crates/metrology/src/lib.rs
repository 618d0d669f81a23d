//! Tessera Fiber View Camera (FVC) metrology: the camera's forward model (what the sensor
//! records for given fibre positions), FITS I/O, and the measurement (spots -> 2-D Gaussian
//! centroids -> fiducial transform -> per-robot focal-plane positions and joint angles).
//!
//! The reference paper closes the positioning loop with an FVC that images the back-lit
//! fibres, fits 2-D Gaussians and sends corrections (section "Camera Positioning Feedback");
//! DESI reaches ~9 um RMS after one correction with ~3 um centroiding noise (PARAMETERS.md).
//!
//! # API for the digital twin (rendering)
//!
//! ```
//! use tessera_geometry::Layout;
//! use tessera_metrology::{Camera, scene};
//! let layout = Layout::preset("module")?;
//! let camera = Camera::covering(layout.outer_radius_mm() + 10.0);      // nominal defaults
//! let fibres: Vec<[f64; 2]> = layout.robots.iter()
//!     .map(|r| [r.calibration.centre_mm.x_mm, r.calibration.centre_mm.y_mm]).collect();
//! let image = camera.render(&fibres, &scene::fiducial_points(&layout), 42)?; // seed
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! | need | call |
//! |---|---|
//! | camera model | [`Camera`] = [`optics::CameraOptics`] (scale, rotation, mirror, offset, radial + Zhao-Burge distortion) + [`psf::Psf`] (Gaussian, optional [`psf::MoffatWings`]) + [`detector::Detector`] (gain, read noise, bias, full well, ADC, dark, hot pixels, cosmic rays) + [`detector::Exposure`] (time, background, fibre/fiducial flux, `DATE-OBS`) |
//! | image of lit points | [`Camera::render`] (fibres + fiducials, mm), [`Camera::render_sources`] (own fluxes), [`render::render_pixel_sources`] (pixels) |
//! | mm <-> pixels | [`optics::CameraOptics::focal_to_pixel`], [`optics::CameraOptics::pixel_to_focal`], [`optics::CameraOptics::projector`] for many points |
//! | FITS | [`fits::write_fits`] / [`fits::encode_fits`] ([`fits::FitsFormat::UInt16`] or `Float32`), [`fits::read_fits`] / [`fits::decode_fits`]; [`Camera::record_model`] / [`Camera::adopt_model`] / [`Camera::adopt_header`] carry the camera model and noise keywords |
//! | scenes with truth | [`scene::random_scene`], [`scene::fiducial_points`] |
//!
//! # API for the host (measuring)
//!
//! ```
//! # use tessera_geometry::Layout;
//! # use tessera_metrology::{Camera, scene};
//! use tessera_metrology::pipeline::{measure, MeasureConfig, MeasureRequest, RobotStatus};
//! # let layout = Layout::preset("module")?;
//! # let camera = Camera::covering(layout.outer_radius_mm() + 10.0);
//! let s = scene::random_scene(&layout, &scene::SceneConfig::default(), 7)?;
//! let image = camera.render(&s.lit_fibres_mm(), &scene::fiducial_points(&layout), 7)?;
//! let request = MeasureRequest::from_layout(&layout, Some(&s.targets), Some(&s.commanded))?;
//! let m = measure(&image, &camera, &request, &MeasureConfig::default())?;
//! assert_eq!(m.count(RobotStatus::Measured), 63);
//! let r = &m.robots[0];          // position_mm, sigma_mm, error_mm (vs target), joint_angles
//! assert!(r.error_mm.is_some() && r.joint_angles.is_some());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! [`pipeline::measure`] returns a [`pipeline::Measurement`]: per robot a
//! [`pipeline::RobotMeasurement`] (status measured / far from expected / missing, focal-plane
//! position, 1-sigma uncertainty, error against the target, joint angles by the robot's own
//! calibrated inverse kinematics, spot flags), every spot with its role, the fiducial
//! solution with the fitted [`transform::FvcTransform`] and its residual RMS, and the time per
//! stage. Inputs that do not come from a [`tessera_geometry::Layout`] use
//! [`matching::RobotExpectation`] and [`fiducials::FiducialRef`] directly. Errors are
//! [`MetrologyError`]: too few fiducials, no spots, too many unmatched robots, wrong image
//! size, bad files.
//!
//! The stages are public on their own: [`background::BackgroundMap`], [`detect::find_peaks`],
//! [`centroid::fit_spots`], [`fiducials::solve_fiducials`], [`transform::fit_transform`],
//! [`crb::centroid_bound`].
//!
//! # Defaults and where they come from
//!
//! | quantity | default | source |
//! |---|---|---|
//! | pixel scale | 0.2 mm/px ([`optics::DEFAULT_PIXEL_SCALE_MM`]); WST field -> 6,430 px square | ASSUMPTION, PARAMETERS.md "spot ~3 px FWHM"; resolves fibres 1.2 mm apart (beta capsules) |
//! | distortion | 0.1 % barrel at the field edge (`k1 = -1e-3`) | ASSUMPTION, typical lens |
//! | PSF | Gaussian, FWHM 3 px; Moffat halo optional (10 %, beta 3) | PARAMETERS.md; DESI fits pixel-integrated Gaussians on 7x7 stamps |
//! | sensor | gain 1 e-/ADU, read noise 5 e-, bias 1000 ADU, full well 60 ke-, 16-bit, dark 0.02 e-/s, 6 um pixels, hot pixels 2e-5, cosmic rays 0.03 /cm2/s | ASSUMPTION, typical scientific CCD |
//! | exposure | 1 s, background 50 e-/px, fibre 10,000 e-, fiducial 40,000 e- | ASSUMPTION (PARAMETERS.md: exposure + readout ~2 s); fibre flux set so the centroid Cramer-Rao bound is ~0.017 px = 3.3 um, DESI's ~3 um |
//! | transform | nominal camera model, then similarity + Zhao-Burge S<=6, T<=4 (33 terms), lowered automatically when fiducials are few (down to a similarity with 3) | desimeter / coordio |
//!
//! # Conventions
//!
//! Pixel `(i, j)` covers `[i-0.5, i+0.5] x [j-0.5, j+0.5]` (centres at integers, 0-based; FITS
//! is 1-based). Focal-plane coordinates are those of `tessera-geometry` (mm, seen from the
//! fibre side). Every random draw takes a seed; rendering is bit-for-bit repeatable and
//! independent of the thread count.

pub mod background;
pub mod camera;
pub mod centroid;
pub mod crb;
pub mod defects;
pub mod detect;
pub mod detector;
pub mod error;
pub mod fiducials;
pub mod fits;
mod gauss_fit;
pub mod image;
mod linalg;
pub mod matching;
pub mod optics;
pub mod pipeline;
pub mod psf;
pub mod render;
pub mod scene;
mod spatial;
pub mod transform;
pub mod turbulence;
pub mod vector_poly;

pub use camera::{Camera, FocalSource};
pub use error::{FitsError, MetrologyError, Result};
pub use image::{Image, ImageMeta};
