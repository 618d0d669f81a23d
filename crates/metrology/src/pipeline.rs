//! The measurement pipeline: pixels -> per-robot focal-plane positions, errors and joint
//! angles. This is what the host's reconfiguration loop calls after every FVC exposure.

use std::time::Instant;

use rayon::prelude::*;
use tessera_geometry::{JointAngles, Layout, Point2};

use crate::background::{BackgroundConfig, BackgroundMap};
use crate::camera::Camera;
use crate::centroid::{CentroidConfig, NoiseModel, Spot, fit_spots};
use crate::detect::{DetectConfig, SpotFlags, find_peaks};
use crate::detector::Detector;
use crate::error::{MetrologyError, Result, check};
use crate::fiducials::{FiducialConfig, FiducialRef, FiducialSolution, solve_fiducials};
use crate::image::Image;
use crate::matching::{MatchConfig, MatchKind, RobotExpectation, assign};
use crate::transform::TransformConfig;

/// Every knob of the measurement, with defaults for the default camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeasureConfig {
    /// Background mesh.
    pub background: BackgroundConfig,
    /// Peak detection.
    pub detect: DetectConfig,
    /// Gaussian centroids.
    pub centroid: CentroidConfig,
    /// Fiducial identification.
    pub fiducials: FiducialConfig,
    /// Transform model.
    pub transform: TransformConfig,
    /// Spot-to-robot matching.
    pub matching: MatchConfig,
    /// When the fiducials say the image cannot be measured.
    pub acceptance: AcceptanceConfig,
    /// Find dead columns in the image and fit spots on their live pixels only
    /// ([`crate::defects`]). Default on; an image without one is measured unchanged.
    pub mask_dead_columns: bool,
}

impl Default for MeasureConfig {
    fn default() -> Self {
        Self {
            background: BackgroundConfig::default(),
            detect: DetectConfig::default(),
            centroid: CentroidConfig::default(),
            fiducials: FiducialConfig::default(),
            transform: TransformConfig::default(),
            matching: MatchConfig::default(),
            acceptance: AcceptanceConfig::default(),
            mask_dead_columns: true,
        }
    }
}

/// The conditions under which the fiducials vouch for an image. A measurement is refused,
/// never returned, when they fail: a transform fitted on a few spots that happen to lie near
/// predicted fiducials (an image without fiducials, of another focal plane or camera) would
/// otherwise map every fibre to a plausible-looking but invented position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AcceptanceConfig {
    /// Fewest catalogued fiducials that must be identified and kept by the fit, as a
    /// fraction of the catalogue. Half: a focal plane whose fiducials are lit shows them all
    /// (they have a fibre-free keep-out ring), while stray spots near predicted fiducials in an
    /// image without them pair with a few percent (32 of WST's 1,524 in a fibre-only image).
    pub min_fiducial_fraction: f64,
    /// Largest RMS (2-D) of the kept fiducials' residuals after the fit, mm. 25 um is about
    /// twice the 2-D residual of the worst dome turbulence DESI reports (8 um per axis, Silber
    /// et al. 2022) and ten times the twin's noise-only residual (2 um, BENCHMARKS.md, the WST
    /// FVC figures); misidentified fiducials leave hundreds of um.
    pub max_fiducial_rms_mm: f64,
}

impl Default for AcceptanceConfig {
    fn default() -> Self {
        AcceptanceConfig {
            min_fiducial_fraction: 0.5,
            max_fiducial_rms_mm: 0.025,
        }
    }
}

impl AcceptanceConfig {
    /// Check the values are usable.
    pub fn validate(&self) -> Result<()> {
        check(
            (0.0..=1.0).contains(&self.min_fiducial_fraction),
            "acceptance.min_fiducial_fraction",
            self.min_fiducial_fraction,
            "a fraction in [0, 1]",
        )?;
        check(
            self.max_fiducial_rms_mm.is_finite() && self.max_fiducial_rms_mm > 0.0,
            "acceptance.max_fiducial_rms_mm",
            self.max_fiducial_rms_mm,
            "a positive length, mm",
        )
    }

    /// Refuse a fiducial solution that does not vouch for the image.
    pub fn check(&self, solution: &FiducialSolution) -> Result<()> {
        let catalogued = solution.spot_of.len();
        let identified = solution.spot_of.iter().filter(|s| s.is_some()).count();
        let required = (self.min_fiducial_fraction * catalogued as f64).ceil() as usize;
        if identified < required {
            return Err(MetrologyError::FiducialsNotFound {
                identified,
                catalogued,
                required,
            });
        }
        let rms = solution.fit.rms_mm;
        if rms.is_nan() || rms > self.max_fiducial_rms_mm {
            return Err(MetrologyError::FiducialResidual {
                rms_um: rms * 1e3,
                bound_um: self.max_fiducial_rms_mm * 1e3,
                fiducials: identified,
            });
        }
        Ok(())
    }
}

/// What the measurement is told about the focal plane.
#[derive(Debug, Clone, PartialEq)]
pub struct MeasureRequest<'a> {
    /// One entry per robot whose fibre is lit.
    pub robots: Vec<RobotExpectation>,
    /// The fiducial catalogue.
    pub fiducials: Vec<FiducialRef>,
    /// Layout with per-robot calibration for inverse kinematics (`None`: no joint angles).
    pub kinematics: Option<&'a Layout>,
}

impl<'a> MeasureRequest<'a> {
    /// A request for every robot and fiducial of `layout`. `expected` gives each robot's
    /// expected fibre position (the move targets), indexed like `layout.robots`; without it
    /// the patrol-disk centres are used and robots are found by the patrol-disk pass only
    /// (ambiguous where neighbouring disks overlap: prefer giving targets). `commanded` gives
    /// the commanded joint angles, used to pick the alpha branch of the inverse kinematics.
    pub fn from_layout(
        layout: &'a Layout,
        expected: Option<&[Point2]>,
        commanded: Option<&[JointAngles]>,
    ) -> Result<Self> {
        let n = layout.robots.len();
        for (what, len) in [
            ("expected positions", expected.map(<[_]>::len)),
            ("commanded joint angles", commanded.map(<[_]>::len)),
        ] {
            if let Some(len) = len.filter(|&l| l != n) {
                return Err(MetrologyError::InvalidInput(format!(
                    "{len} {what} for a layout of {n} robots"
                )));
            }
        }
        let robots = layout
            .robots
            .iter()
            .map(|r| {
                let c = r.calibration.centre_mm;
                let e = expected.map_or(c, |e| e[r.index]);
                RobotExpectation {
                    robot: r.index,
                    expected_mm: [e.x_mm, e.y_mm],
                    target_mm: expected.map(|_| [e.x_mm, e.y_mm]),
                    centre_mm: [c.x_mm, c.y_mm],
                    reach_mm: r.calibration.patrol_radii_mm().1,
                    commanded_alpha_deg: commanded.map(|j| j[r.index].alpha_deg),
                }
            })
            .collect();
        Ok(MeasureRequest {
            robots,
            fiducials: fiducials_of(layout),
            kinematics: Some(layout),
        })
    }
}

/// The fiducial catalogue of a layout (metrology positions = keep-out disk centres).
pub fn fiducials_of(layout: &Layout) -> Vec<FiducialRef> {
    layout
        .fiducials
        .iter()
        .map(|f| FiducialRef {
            index: f.index,
            position_mm: [f.keepout.centre.x_mm, f.keepout.centre.y_mm],
        })
        .collect()
}

/// What a spot turned out to be.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SpotRole {
    /// The fibre of this robot (entry of [`Measurement::robots`]).
    Robot(usize),
    /// This catalogue fiducial, used by the transform.
    Fiducial(usize),
    /// Identified as this fiducial but rejected as an outlier by the transform fit.
    RejectedFiducial(usize),
    /// A good spot no robot claimed (stray light, an unlisted fibre).
    Unassigned,
    /// Unusable: sharp (hot pixel, cosmic ray), failed fit, wrong shape or faint.
    Artefact,
}

/// A spot with its focal-plane position and role.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeasuredSpot {
    /// The centroid in pixels.
    pub spot: Spot,
    /// Focal-plane position, mm (`None` for artefacts).
    pub position_mm: Option<[f64; 2]>,
    /// What it is.
    pub role: SpotRole,
}

/// Per-robot outcome.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RobotStatus {
    /// Spot found within the match radius of the expected position.
    Measured,
    /// Spot found only by the patrol-disk pass: the robot is far from where it should be.
    FarFromExpected,
    /// No spot: dark fibre, hidden, or out of its patrol disk.
    Missing,
}

impl RobotStatus {
    /// Lower-case name for CSV.
    pub fn name(self) -> &'static str {
        match self {
            RobotStatus::Measured => "measured",
            RobotStatus::FarFromExpected => "far_from_expected",
            RobotStatus::Missing => "missing",
        }
    }
}

/// The measurement of one robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotMeasurement {
    /// Robot index.
    pub robot: usize,
    /// Outcome.
    pub status: RobotStatus,
    /// Measured fibre position on the focal plane, mm.
    pub position_mm: Option<[f64; 2]>,
    /// 1-sigma uncertainty per axis, mm: centroid (scaled to mm) and transform combined.
    pub sigma_mm: Option<f64>,
    /// The target the error refers to.
    pub target_mm: Option<[f64; 2]>,
    /// Measured minus target, mm: the correction the host must apply, reversed.
    pub error_mm: Option<[f64; 2]>,
    /// Measured joint angles (inverse kinematics with the robot's calibration).
    pub joint_angles: Option<JointAngles>,
    /// Index of its spot in [`Measurement::spots`].
    pub spot: Option<usize>,
    /// Flags of its spot (blended, saturated, edge...).
    pub flags: SpotFlags,
}

/// Wall-clock time per stage, seconds.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StageTimings {
    /// Background mesh.
    pub background_s: f64,
    /// Peak detection.
    pub detection_s: f64,
    /// Gaussian fits.
    pub centroids_s: f64,
    /// Fiducial identification and transform fit.
    pub transform_s: f64,
    /// Mapping to the focal plane, matching, inverse kinematics.
    pub matching_s: f64,
    /// Everything.
    pub total_s: f64,
}

/// Everything the measurement found.
#[derive(Debug, Clone, PartialEq)]
pub struct Measurement {
    /// One entry per requested robot, in request order.
    pub robots: Vec<RobotMeasurement>,
    /// Every detected spot.
    pub spots: Vec<MeasuredSpot>,
    /// Fiducial identification and the transform.
    pub fiducials: FiducialSolution,
    /// Median background, ADU.
    pub background_adu: f64,
    /// Median background noise, ADU.
    pub background_noise_adu: f64,
    /// Time per stage.
    pub timings: StageTimings,
}

impl Measurement {
    /// Robots with a given status.
    pub fn count(&self, status: RobotStatus) -> usize {
        self.robots.iter().filter(|r| r.status == status).count()
    }

    /// RMS of the 2-D position errors of measured robots, mm (`None` if none has a target).
    pub fn rms_error_mm(&self) -> Option<f64> {
        let e: Vec<f64> = self
            .robots
            .iter()
            .filter_map(|r| r.error_mm)
            .map(|e| e[0] * e[0] + e[1] * e[1])
            .collect();
        (!e.is_empty()).then(|| (e.iter().sum::<f64>() / e.len() as f64).sqrt())
    }
}

/// The spots of an image, before anything is known about what they are.
#[derive(Debug, Clone, PartialEq)]
pub struct DetectedSpots {
    /// Every detected peak, fitted (sharp artefacts flagged and not fitted).
    pub spots: Vec<Spot>,
    /// Median background, ADU.
    pub background_adu: f64,
    /// Median background noise, ADU.
    pub background_noise_adu: f64,
    /// Background mesh, s.
    pub background_s: f64,
    /// Peak detection, s.
    pub detection_s: f64,
    /// Gaussian fits, s.
    pub centroids_s: f64,
}

/// Find and centroid the spots of any image: background mesh, peaks above the threshold,
/// Gaussian fits with their Cramer-Rao uncertainties in pixels. `detector` is the noise model
/// (gain, read noise, bias, saturation) and `psf_sigma_px` the expected spot width; no layout
/// or camera geometry is needed. Refuses an image with no spot that is not an artefact.
pub fn detect_spots(
    image: &Image,
    detector: &Detector,
    psf_sigma_px: f64,
    config: &MeasureConfig,
) -> Result<DetectedSpots> {
    detector.validate()?;
    let t0 = Instant::now();
    let noise = NoiseModel::from_detector(detector);
    let background = BackgroundMap::estimate(image, &config.background)?;
    let t1 = Instant::now();
    let sat_limit = noise.saturation_adu
        - config.centroid.saturation_margin_sigma * noise.read_noise_e / noise.gain_e_per_adu;
    let peaks = find_peaks(image, &background, &config.detect, sat_limit)?;
    if peaks.iter().all(|p| p.flags.intersects(SpotFlags::SHARP)) {
        return Err(MetrologyError::NoSpots {
            threshold_sigma: config.detect.threshold_sigma,
        });
    }
    let t2 = Instant::now();
    let spots = fit_spots(image, &peaks, psf_sigma_px, &noise, &config.centroid)?;
    let t3 = Instant::now();
    Ok(DetectedSpots {
        spots,
        background_adu: background.median_level(),
        background_noise_adu: background.median_noise(),
        background_s: (t1 - t0).as_secs_f64(),
        detection_s: (t2 - t1).as_secs_f64(),
        centroids_s: (t3 - t2).as_secs_f64(),
    })
}

/// Refuse an image whose field does not hold the focal plane's fiducials: fewer than the
/// acceptance fraction of them project inside it through the camera model. This is an image
/// from a camera of another geometry (another sensor, scale or pointing), or of another layout.
pub fn check_field(
    image: &Image,
    camera: &Camera,
    fiducials: &[FiducialRef],
    acceptance: &AcceptanceConfig,
) -> Result<()> {
    let projector = camera.optics.projector();
    let (w, h) = (image.width() as f64, image.height() as f64);
    let inside = fiducials
        .iter()
        .map(|f| projector.focal_to_pixel(f.position_mm))
        .filter(|p| p[0] >= 0.0 && p[1] >= 0.0 && p[0] < w && p[1] < h)
        .count();
    let required = (acceptance.min_fiducial_fraction * fiducials.len() as f64).ceil() as usize;
    if inside < required {
        let o = &camera.optics;
        return Err(MetrologyError::ForeignCamera(format!(
            "only {inside} of the {} fiducials fall inside this {} x {} px image at {} mm/px \
             (a field of {:.1} x {:.1} mm), {required} are needed",
            fiducials.len(),
            image.width(),
            image.height(),
            o.pixel_scale_mm,
            w * o.pixel_scale_mm,
            h * o.pixel_scale_mm,
        )));
    }
    Ok(())
}

/// Measure an FVC image: background, spots, centroids, fiducial transform, robot positions.
///
/// `camera` is the nominal camera model (its optics seed the fiducial search; its detector is
/// the noise model; call [`Camera::adopt_header`] first to take gain and read noise from the
/// file). The image is refused, not measured, when its field does not hold the fiducials
/// ([`check_field`]) or the fiducials found do not vouch for the transform
/// ([`AcceptanceConfig`]).
pub fn measure(
    image: &Image,
    camera: &Camera,
    request: &MeasureRequest<'_>,
    config: &MeasureConfig,
) -> Result<Measurement> {
    let t0 = Instant::now();
    camera.validate()?;
    config.acceptance.validate()?;
    check_request(request)?;
    let o = &camera.optics;
    if image.width() != o.width_px || image.height() != o.height_px {
        return Err(MetrologyError::ImageSizeMismatch {
            width: image.width(),
            height: image.height(),
            expected_width: o.width_px,
            expected_height: o.height_px,
        });
    }
    check_field(image, camera, &request.fiducials, &config.acceptance)?;
    let dead = if config.mask_dead_columns {
        crate::defects::dead_columns(image, &camera.detector)
    } else {
        Vec::new()
    };
    let masked;
    let image = if dead.is_empty() {
        image
    } else {
        masked = crate::defects::mask_columns(image, &dead);
        &masked
    };
    let detected = detect_spots(image, &camera.detector, camera.psf.sigma_px(), config)?;
    let t3 = Instant::now();
    let usable_px: Vec<Option<[f64; 2]>> = detected
        .spots
        .iter()
        .map(|s| s.flags.usable().then_some(s.position_px))
        .collect();
    let solution = solve_fiducials(
        &usable_px,
        &request.fiducials,
        o,
        &config.fiducials,
        &config.transform,
    )?;
    config.acceptance.check(&solution)?;
    let t4 = Instant::now();
    let (robots, spots) = locate_robots(detected.spots, &usable_px, &solution, request, config)?;
    let t5 = Instant::now();
    let secs = |a: Instant, b: Instant| (b - a).as_secs_f64();
    Ok(Measurement {
        robots,
        spots,
        background_adu: detected.background_adu,
        background_noise_adu: detected.background_noise_adu,
        fiducials: solution,
        timings: StageTimings {
            background_s: detected.background_s,
            detection_s: detected.detection_s,
            centroids_s: detected.centroids_s,
            transform_s: secs(t3, t4),
            matching_s: secs(t4, t5),
            total_s: secs(t0, t5),
        },
    })
}

/// Map the spots through the transform, give each its role and match robots to them.
fn locate_robots(
    spots: Vec<Spot>,
    usable_px: &[Option<[f64; 2]>],
    solution: &FiducialSolution,
    request: &MeasureRequest<'_>,
    config: &MeasureConfig,
) -> Result<(Vec<RobotMeasurement>, Vec<MeasuredSpot>)> {
    let transform = &solution.fit.transform;
    let spot_mm: Vec<Option<[f64; 2]>> = usable_px
        .par_iter()
        .map(|p| p.map(|p| transform.apply(p)))
        .collect();
    let mut roles: Vec<SpotRole> = spots
        .iter()
        .map(|s| {
            if s.flags.usable() {
                SpotRole::Unassigned
            } else {
                SpotRole::Artefact
            }
        })
        .collect();
    for (f, s) in &solution.pairs {
        roles[*s] = if solution.spot_of[*f] == Some(*s) {
            SpotRole::Fiducial(*f)
        } else {
            SpotRole::RejectedFiducial(*f)
        };
    }
    let eligible: Vec<Option<[f64; 2]>> = spot_mm
        .iter()
        .zip(&roles)
        .map(|(p, r)| if *r == SpotRole::Unassigned { *p } else { None })
        .collect();
    let assignment = assign(&eligible, &request.robots, &config.matching);
    let unmatched = assignment.iter().filter(|a| a.is_none()).count();
    let robots_n = request.robots.len();
    if robots_n > 0 && unmatched as f64 > config.matching.max_unmatched_fraction * robots_n as f64 {
        return Err(MetrologyError::UnmatchedSpots {
            unmatched,
            robots: robots_n,
            radius_mm: config.matching.match_radius_mm,
            max_fraction: config.matching.max_unmatched_fraction,
        });
    }
    let scale = transform.scale_mm_per_px();
    let robots: Vec<RobotMeasurement> = request
        .robots
        .par_iter()
        .zip(assignment.par_iter())
        .map(|(r, a)| {
            robot_result(
                r,
                *a,
                &spots,
                &spot_mm,
                scale,
                transform,
                request.kinematics,
            )
        })
        .collect();
    for (k, r) in robots.iter().enumerate() {
        if let Some(s) = r.spot {
            roles[s] = SpotRole::Robot(k);
        }
    }
    let spots = spots
        .into_iter()
        .zip(spot_mm)
        .zip(roles)
        .map(|((spot, position_mm), role)| MeasuredSpot {
            spot,
            position_mm,
            role,
        })
        .collect();
    Ok((robots, spots))
}

fn check_request(request: &MeasureRequest<'_>) -> Result<()> {
    let finite = |p: [f64; 2]| p[0].is_finite() && p[1].is_finite();
    if let Some(r) = request.robots.iter().find(|r| {
        !finite(r.expected_mm)
            || !finite(r.centre_mm)
            || r.reach_mm.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater)
    }) {
        return Err(MetrologyError::InvalidInput(format!(
            "robot {} has a non-finite expected position, centre or reach",
            r.robot
        )));
    }
    if let Some(f) = request.fiducials.iter().find(|f| !finite(f.position_mm)) {
        return Err(MetrologyError::InvalidInput(format!(
            "fiducial {} has a non-finite position",
            f.index
        )));
    }
    if let Some(layout) = request.kinematics
        && let Some(r) = request
            .robots
            .iter()
            .find(|r| r.robot >= layout.robots.len())
    {
        return Err(MetrologyError::InvalidInput(format!(
            "robot {} is not in the layout '{}' ({} robots)",
            r.robot,
            layout.name,
            layout.robots.len()
        )));
    }
    Ok(())
}

fn robot_result(
    r: &RobotExpectation,
    a: Option<(usize, MatchKind)>,
    spots: &[Spot],
    spot_mm: &[Option<[f64; 2]>],
    scale: f64,
    transform: &crate::transform::FvcTransform,
    layout: Option<&Layout>,
) -> RobotMeasurement {
    let mut out = RobotMeasurement {
        robot: r.robot,
        status: RobotStatus::Missing,
        position_mm: None,
        sigma_mm: None,
        target_mm: r.target_mm,
        error_mm: None,
        joint_angles: None,
        spot: None,
        flags: SpotFlags::default(),
    };
    let Some((s, kind)) = a else { return out };
    let Some(p) = spot_mm[s] else { return out };
    let spot = &spots[s];
    // Without a target there is no expectation to be far from: the patrol disk is the search.
    out.status = match (kind, r.target_mm) {
        (MatchKind::PatrolDisk, Some(_)) => RobotStatus::FarFromExpected,
        _ => RobotStatus::Measured,
    };
    out.spot = Some(s);
    out.flags = spot.flags;
    out.position_mm = Some(p);
    let centroid = 0.5 * (spot.sigma_px[0].powi(2) + spot.sigma_px[1].powi(2));
    let t = transform.uncertainty_mm(spot.position_px);
    out.sigma_mm = Some((centroid * scale * scale + t * t).sqrt());
    out.error_mm = r.target_mm.map(|t| [p[0] - t[0], p[1] - t[1]]);
    out.joint_angles = layout.and_then(|l| joint_angles(l, r, p));
    out
}

/// Inverse kinematics of a measured position. A measurement just outside the patrol annulus
/// (noise on a fully extended or folded arm) is pulled onto it if within 20 um.
fn joint_angles(layout: &Layout, r: &RobotExpectation, p: [f64; 2]) -> Option<JointAngles> {
    const TOLERANCE_MM: f64 = 0.02;
    let robot = layout.robots.get(r.robot)?;
    let cal = &robot.calibration;
    let ranges = &layout.instrument.joint_ranges;
    let mut q = Point2::new(p[0], p[1]);
    let v = q - cal.centre_mm;
    let d = v.norm();
    let (rmin, rmax) = cal.patrol_radii_mm();
    if d > rmax && d <= rmax + TOLERANCE_MM {
        q = cal.centre_mm + v * ((rmax - 1e-9) / d);
    } else if d < rmin && d >= rmin - TOLERANCE_MM && d > 0.0 {
        q = cal.centre_mm + v * ((rmin + 1e-9) / d);
    }
    cal.inverse(q, ranges, layout.instrument.elbow, r.commanded_alpha_deg)
        .ok()
}
