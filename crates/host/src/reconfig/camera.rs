//! The Fiber View Camera seen by the loop: a real one would implement the same trait; the
//! simulated one ([`FvcModel`]) renders the true fibre positions of a twin or a protocol-level
//! simulation, displaced by that exposure's dome turbulence, through `tessera-metrology`'s
//! camera forward model.
//!
//! # Exposure and flux (defaults and their basis)
//!
//! * exposure 1 s, readout included 2 s per image ([`super::ReconfigConfig::fvc_time_s`]):
//!   PARAMETERS.md ASSUMPTION "exposure + readout ~2 s";
//! * fibre back-illumination [`LOOP_FIBRE_FLUX_E_PER_S`] = 100,000 e- per fibre per second,
//!   ten times the DESI-like 10,000 of metrology's default camera. This is a design choice,
//!   not a given: the centroid error is photon-limited (Cramer-Rao bound ~ FWHM / (2.35
//!   sqrt(N)), metrology's `crb`), so ten times the light takes it from 3.3 um to ~1.1 um per
//!   axis at the same 2 s. The back-illumination LED current sets N; the spots stay far from
//!   saturation (peak pixel ~9 % of a 3 px FWHM spot = ~9,300 e-, 16 % of the 60 ke- full
//!   well; fiducials at 4x, ~37,000 e-, 62 %). With 3.3 um of centroid noise no correction
//!   can reach 99.5 % of fibres within 5 um (that needs ~1.5 um per axis in total);
//! * dome turbulence: `tessera_metrology::turbulence::Turbulence::default()` (4 um RMS per
//!   axis, 30 mm correlation length, curl-free; sources there), a new field per exposure.
//!
//! # The two worlds
//!
//! In the ideal world the image is rendered by the very model that measures it (the values
//! above). In the adversarial world ([`FvcModel::for_world`]) it is rendered by the twin's
//! [`TrueCamera`]: a lens, spots, fiducials, chip and air the model does not describe, and the
//! fibre flux is [`DESI_FIBRE_FLUX_E_PER_S`], 10,000 e-/s: the flux at which this camera's
//! centroid Cramer-Rao bound (`tessera_metrology::crb`, 3 px FWHM, 5 e- read noise) equals
//! the ~3 um centroiding precision DESI measured on its FVC (Silber et al. 2022, AJ 165, 9,
//! section 6.6; PARAMETERS.md "noise floors"). No published photon count of DESI's FVC was
//! found; the figure is the one its measured precision implies for this camera, and the flux
//! stays a parameter.

use tessera_metrology::turbulence::{Turbulence, TurbulenceField};
use tessera_metrology::{Camera, Image, MetrologyError};
use tessera_twin::World;
use tessera_twin::camera::{TrueCamera, TrueCameraConfig};

/// Electrons per second from one back-lit fibre in the ideal world's camera (module docs).
pub const LOOP_FIBRE_FLUX_E_PER_S: f64 = 100_000.0;
/// Electrons per second from one back-lit fibre in the adversarial world (module docs: the
/// flux DESI's measured centroiding precision implies).
pub const DESI_FIBRE_FLUX_E_PER_S: f64 = 10_000.0;

/// The default fibre flux of a world, e-/s.
pub fn default_fibre_flux(world: World) -> f64 {
    match world {
        World::Ideal => LOOP_FIBRE_FLUX_E_PER_S,
        World::Adversarial => DESI_FIBRE_FLUX_E_PER_S,
    }
}
/// Electrons per second from one fiducial (metrology's ratio: 4x a fibre).
pub const LOOP_FIDUCIAL_FLUX_E_PER_S: f64 = 4.0 * LOOP_FIBRE_FLUX_E_PER_S;

/// A Fiber View Camera: real, or looking at a simulated focal plane.
pub trait FiberViewCamera {
    /// The nominal model the measurement uses (optics, noise).
    fn model(&self) -> &Camera;
    /// Takes exposure number `k`.
    fn expose(&mut self, k: u64) -> Result<Image, MetrologyError>;
    /// Where the fibres truly are (simulations only), per robot.
    fn truth(&self) -> Option<Vec<Option<[f64; 2]>>> {
        None
    }
}

/// The simulated FVC: camera forward model and dome turbulence, every draw seeded.
#[derive(Debug, Clone)]
pub struct FvcModel {
    /// The forward model (optics, PSF, detector, exposure); also the measurement's model.
    pub camera: Camera,
    /// Dome turbulence statistics.
    pub turbulence: Turbulence,
    /// Seed of the noise and turbulence of exposure `k` (mixed with `k`).
    pub seed: u64,
    /// How the true camera differs from `camera` (adversarial world); `None`: the image is
    /// rendered by `camera` itself (ideal world).
    pub truth: Option<TrueCameraConfig>,
}

/// Salt of the true camera's own seed (its lens, chip, spots, fiducials).
const TRUE_CAMERA_SALT: u64 = 0x7C0E_CA3E_0000_0001;

impl FvcModel {
    /// The loop's default camera covering `layout` (module docs for the flux).
    pub fn covering_layout(layout: &tessera_geometry::Layout, seed: u64) -> Self {
        let r = layout.outer_radius_mm() + 10.0;
        let mut camera = Camera::covering(r);
        camera.exposure.fibre_flux_e_per_s = LOOP_FIBRE_FLUX_E_PER_S;
        camera.exposure.fiducial_flux_e_per_s = LOOP_FIDUCIAL_FLUX_E_PER_S;
        Self {
            camera,
            turbulence: Turbulence::default(),
            seed,
            truth: None,
        }
    }

    /// The camera of `world` covering `layout`: the ideal world's is
    /// [`covering_layout`](Self::covering_layout); the adversarial world's measures with the
    /// same model, at [`DESI_FIBRE_FLUX_E_PER_S`], and renders through the twin's true camera
    /// ([`TrueCameraConfig::adversarial`]).
    pub fn for_world(layout: &tessera_geometry::Layout, seed: u64, world: World) -> Self {
        let mut m = Self::covering_layout(layout, seed);
        m.set_fibre_flux(default_fibre_flux(world));
        if world == World::Adversarial {
            m.truth = Some(TrueCameraConfig::adversarial(
                m.camera.psf.fwhm_px,
                m.turbulence.rms_um,
            ));
        }
        m
    }

    /// Sets the fibre flux (e-/s) and the fiducials' (4x, metrology's ratio).
    pub fn set_fibre_flux(&mut self, e_per_s: f64) {
        self.camera.exposure.fibre_flux_e_per_s = e_per_s;
        self.camera.exposure.fiducial_flux_e_per_s = 4.0 * e_per_s;
    }

    /// The true camera this model renders through, if any (built afresh: it is a few hundred
    /// numbers, and always agrees with the current model and configuration).
    pub fn true_camera(&self) -> Result<Option<TrueCamera>, MetrologyError> {
        self.truth
            .map(|cfg| {
                TrueCamera::new(
                    &self.camera,
                    cfg,
                    self.turbulence,
                    self.seed ^ TRUE_CAMERA_SALT,
                )
            })
            .transpose()
    }

    /// Exposure number `k` of lit fibres and fiducials at these true positions (mm), through
    /// that exposure's turbulence.
    pub fn expose_positions(
        &self,
        fibres: &[[f64; 2]],
        fiducials: &[[f64; 2]],
        k: u64,
    ) -> Result<Image, MetrologyError> {
        let seed = self.seed ^ k.wrapping_mul(0xD1B5_4A32_D192_ED03);
        if let Some(truth) = self.true_camera()? {
            return truth.expose(fibres, fiducials, seed);
        }
        let field = TurbulenceField::new(&self.turbulence, seed)?;
        self.camera
            .render(&field.displace(fibres), &field.displace(fiducials), seed)
    }
}

fn fiducials_of(layout: &tessera_geometry::Layout) -> Vec<[f64; 2]> {
    layout
        .fiducials
        .iter()
        .map(|f| [f.keepout.centre.x_mm, f.keepout.centre.y_mm])
        .collect()
}

/// A camera on a protocol-level [`crate::sim::SimFocalPlane`] (`--bus sim`).
pub struct SimFvc<'a> {
    /// The simulated plane.
    pub plane: &'a crate::sim::SimFocalPlane,
    /// The camera.
    pub camera: FvcModel,
}

impl FiberViewCamera for SimFvc<'_> {
    fn model(&self) -> &Camera {
        &self.camera.camera
    }
    fn expose(&mut self, k: u64) -> Result<Image, MetrologyError> {
        // Robots not on a segment are dark.
        let fibres: Vec<[f64; 2]> = self.plane.true_fibres().into_iter().flatten().collect();
        self.camera
            .expose_positions(&fibres, &fiducials_of(&self.plane.truth), k)
    }
    fn truth(&self) -> Option<Vec<Option<[f64; 2]>>> {
        Some(self.plane.true_fibres())
    }
}

/// A camera on the digital twin: the twin's true fibre positions (its physics: joints after
/// gear, backlash, load angle and contacts, through each robot's true calibration).
pub struct TwinFvc {
    /// The twin.
    pub plane: crate::transport::twin::SharedTwin,
    /// The camera.
    pub camera: FvcModel,
}

impl FiberViewCamera for TwinFvc {
    fn model(&self) -> &Camera {
        &self.camera.camera
    }
    fn expose(&mut self, k: u64) -> Result<Image, MetrologyError> {
        let p = crate::transport::twin::lock(&self.plane);
        let fibres = p.oracle().fibre_xy_mm();
        let fid = fiducials_of(&p.layout);
        drop(p);
        self.camera.expose_positions(&fibres, &fid, k)
    }
    fn truth(&self) -> Option<Vec<Option<[f64; 2]>>> {
        let p = crate::transport::twin::lock(&self.plane);
        Some(p.oracle().fibre_xy_mm().into_iter().map(Some).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_loop_camera_spots_stay_below_full_well() {
        let layout = tessera_geometry::Layout::preset("module").unwrap_or_else(|e| panic!("{e}"));
        let m = FvcModel::covering_layout(&layout, 1);
        let fibres: Vec<[f64; 2]> = layout
            .robots
            .iter()
            .map(|r| [r.calibration.centre_mm.x_mm, r.calibration.centre_mm.y_mm])
            .collect();
        let img = m
            .expose_positions(&fibres, &fiducials_of(&layout), 0)
            .unwrap_or_else(|e| panic!("{e}"));
        let sat = m.camera.detector.saturation_adu();
        let peak = img.data().iter().copied().fold(0.0_f32, f32::max);
        assert!(
            f64::from(peak) < 0.8 * sat,
            "peak {peak} ADU against saturation {sat}"
        );
    }

    #[test]
    fn the_ideal_world_renders_through_the_model_and_the_adversarial_through_the_truth() {
        let layout = tessera_geometry::Layout::preset("module").unwrap_or_else(|e| panic!("{e}"));
        let fibres: Vec<[f64; 2]> = layout
            .robots
            .iter()
            .map(|r| [r.calibration.centre_mm.x_mm, r.calibration.centre_mm.y_mm])
            .collect();
        let fid = fiducials_of(&layout);
        let image = |m: &FvcModel| {
            m.expose_positions(&fibres, &fid, 3)
                .unwrap_or_else(|e| panic!("{e}"))
        };
        let today = FvcModel::covering_layout(&layout, 5);
        let ideal = FvcModel::for_world(&layout, 5, World::Ideal);
        assert!(ideal.truth.is_none());
        assert_eq!(
            image(&today),
            image(&ideal),
            "the ideal world's camera is today's"
        );
        let adversarial = FvcModel::for_world(&layout, 5, World::Adversarial);
        assert_eq!(
            adversarial.camera.exposure.fibre_flux_e_per_s,
            DESI_FIBRE_FLUX_E_PER_S
        );
        let mut same_flux = today.clone();
        same_flux.set_fibre_flux(DESI_FIBRE_FLUX_E_PER_S);
        assert_ne!(image(&adversarial).data(), image(&same_flux).data());
        // the model the host measures with is the same in both worlds
        assert_eq!(adversarial.camera.optics, same_flux.camera.optics);
        assert_eq!(adversarial.camera.psf, same_flux.camera.psf);
    }
}
