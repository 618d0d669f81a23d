//! The true Fiber View Camera: what the twin's camera really records, through optics, spots,
//! fiducials, air and a sensor that differ from the model the metrology measures with.
//!
//! The host measures every image with `tessera_metrology::Camera`, its *model* of the camera
//! (nominal lens, Gaussian spots, catalogue fiducials, a Gaussian-covariance turbulence prior).
//! In the adversarial world the twin renders through [`TrueCamera`] instead, which starts from
//! that model and departs from it wherever a real camera does:
//!
//! | error source ([`CameraSource`]) | truth | module |
//! |---|---|---|
//! | `distortion` | `k1` off by 5 %, an `r^5` term, 1 um RMS of Zhao-Burge `S7/S8/T5/T6` | [`optics`] |
//! | `drift` | per-exposure similarity: 5 um offset, 10 urad, 10 ppm RMS | [`optics`] |
//! | `spot` | disk (x) Gaussian + 3 % Moffat halo displaced by the fibre's tilt, per fibre | [`spot`] |
//! | `fiducials` | each fiducial 3 um RMS per axis from its catalogue position | here |
//! | `defects` | own hot-pixel map (1e-4), cosmic rays (0.05 /cm^2/s), a dead column | [`sensor`] |
//! | `turbulence` | von Karman spectrum (L0 300 mm, l0 30 mm), 4 um RMS | [`von_karman`] |
//!
//! Every value is a field of [`TrueCameraConfig`] with its source or ASSUMPTION where it is
//! declared. Each source can be turned back into the model's behaviour on its own
//! ([`TrueCameraConfig::without`]) to measure what it costs. The metrology crate never sees
//! any of this: the host receives pixels.
//!
//! # Determinism
//!
//! Everything the camera *is* (lens residual, chip defects, fibre spots, fiducial errors) is
//! drawn from the camera's seed; everything an exposure *has* (pose, air, cosmic rays, photon
//! and read noise) from the seed mixed with the exposure number. A run is exactly repeatable.

pub mod optics;
pub mod sensor;
pub mod spot;
pub mod von_karman;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use tessera_metrology::turbulence::{Turbulence, TurbulenceField};
use tessera_metrology::{Camera, Image, ImageMeta, MetrologyError};

pub use optics::{Drift, TrueOptics};
pub use sensor::{Chip, Defects};
pub use spot::{FibreSpot, SpotConfig};
pub use von_karman::{VonKarman, VonKarmanField};

/// A configuration value out of range.
pub(crate) fn invalid(what: &'static str, value: f64, why: &'static str) -> MetrologyError {
    MetrologyError::InvalidConfig {
        what,
        value: value.to_string(),
        why,
    }
}

/// One way the true camera differs from the model, for attribution.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CameraSource {
    /// Lens distortion beyond the model and the fitted terms.
    Distortion,
    /// Camera movement between exposures.
    Drift,
    /// Non-Gaussian fibre images, varying fibre to fibre.
    Spot,
    /// Fiducials away from their catalogue positions.
    Fiducials,
    /// Hot pixels, cosmic rays, dead columns of the true chip.
    Defects,
    /// Von Karman turbulence instead of the prior's Gaussian covariance.
    Turbulence,
}

impl CameraSource {
    /// Every source.
    pub const ALL: [CameraSource; 6] = [
        CameraSource::Distortion,
        CameraSource::Drift,
        CameraSource::Spot,
        CameraSource::Fiducials,
        CameraSource::Defects,
        CameraSource::Turbulence,
    ];

    /// Lower-case name, as on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Distortion => "distortion",
            Self::Drift => "drift",
            Self::Spot => "spot",
            Self::Fiducials => "fiducials",
            Self::Defects => "defects",
            Self::Turbulence => "turbulence",
        }
    }
}

impl core::fmt::Display for CameraSource {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

impl core::str::FromStr for CameraSource {
    type Err = MetrologyError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|c| c.name() == s)
            .ok_or_else(|| {
                MetrologyError::InvalidInput(format!(
                    "unknown camera error source {s:?}: use distortion, drift, spot, fiducials, \
                     defects or turbulence"
                ))
            })
    }
}

/// How the true camera differs from its model (module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrueCameraConfig {
    /// The lens.
    pub optics: TrueOptics,
    /// Movement between exposures.
    pub drift: Drift,
    /// The fibre and fiducial images.
    pub spot: SpotConfig,
    /// RMS per axis of each fiducial's true position about its catalogue position, um.
    /// ASSUMPTION: 3 um, "a few um": a coordinate-measuring-machine survey of a focal plate
    /// (a few um over a metre) and the fiducial's own mounting.
    pub fiducial_error_um: f64,
    /// The chip.
    pub defects: Defects,
    /// The dome air; `None`: the Gaussian-covariance turbulence of the model
    /// (`tessera_metrology::turbulence`), as the estimator's prior assumes.
    pub turbulence: Option<VonKarman>,
}

impl TrueCameraConfig {
    /// The adversarial camera for a model whose spots have `fwhm_px`, with dome turbulence of
    /// `rms_um` per axis.
    pub fn adversarial(fwhm_px: f64, rms_um: f64) -> Self {
        Self {
            optics: TrueOptics::default(),
            drift: Drift::default(),
            spot: SpotConfig::matching(fwhm_px),
            fiducial_error_um: 3.0,
            defects: Defects::default(),
            turbulence: Some(VonKarman {
                rms_um,
                ..VonKarman::default()
            }),
        }
    }

    /// This configuration with `source` behaving as the model says (the model's spot, lens,
    /// fiducials; a chip without defects beyond the model's; the prior's turbulence).
    pub fn without(mut self, source: CameraSource, fwhm_px: f64) -> Self {
        match source {
            CameraSource::Distortion => self.optics = TrueOptics::nominal(),
            CameraSource::Drift => self.drift = Drift::none(),
            CameraSource::Spot => self.spot = SpotConfig::gaussian(fwhm_px),
            CameraSource::Fiducials => self.fiducial_error_um = 0.0,
            CameraSource::Defects => self.defects = Defects::none(),
            CameraSource::Turbulence => self.turbulence = None,
        }
        self
    }

    /// Check the values are usable.
    pub fn validate(&self) -> Result<(), MetrologyError> {
        self.optics.validate()?;
        self.drift.validate()?;
        self.spot.validate()?;
        self.defects.validate()?;
        if let Some(t) = &self.turbulence {
            t.validate()?;
        }
        if !(self.fiducial_error_um.is_finite() && (0.0..=1000.0).contains(&self.fiducial_error_um))
        {
            return Err(invalid(
                "fiducial_error_um",
                self.fiducial_error_um,
                "0..=1000 um",
            ));
        }
        Ok(())
    }
}

/// The true camera: a model, and how reality departs from it.
#[derive(Debug, Clone)]
pub struct TrueCamera {
    /// The model the host measures with; its sensor size, pixel scale, noise, exposure time and
    /// fluxes are also the true camera's.
    pub model: Camera,
    /// The departures.
    pub config: TrueCameraConfig,
    /// Turbulence used when `config.turbulence` is `None` (the model's Gaussian dome).
    pub gaussian_turbulence: Turbulence,
    seed: u64,
    projector: tessera_metrology::optics::Projector,
    chip: Chip,
}

/// Salts of the camera's own streams.
const FIDUCIAL_SALT: u64 = 0xF1D0_C1A1_0000_0001;
const THROUGHPUT_SALT: u64 = 0x7405_0000_0000_0001;
const SPOT_SALT: u64 = 0x5907_0000_0000_0001;
/// Fiducials take spot indices from here on (fibres below).
const FIDUCIAL_SPOT_BASE: u64 = 1 << 40;

impl TrueCamera {
    /// The true camera of `model`, its construction drawn from `seed`.
    pub fn new(
        model: &Camera,
        config: TrueCameraConfig,
        gaussian_turbulence: Turbulence,
        seed: u64,
    ) -> Result<Self, MetrologyError> {
        model.validate()?;
        config.validate()?;
        gaussian_turbulence.validate()?;
        let optics = config.optics.apply(&model.optics, seed);
        let chip = Chip::new(
            model.optics.width_px,
            model.optics.height_px,
            config.defects,
            seed,
        );
        Ok(Self {
            model: model.clone(),
            config,
            gaussian_turbulence,
            seed,
            projector: optics.projector(),
            chip,
        })
    }

    /// The true chip (its dead columns, for tests and reports).
    pub fn chip(&self) -> &Chip {
        &self.chip
    }

    /// Where fiducial `index` of catalogue position `p_mm` truly is, mm.
    pub fn true_fiducial(&self, index: usize, p_mm: [f64; 2]) -> [f64; 2] {
        let sd = self.config.fiducial_error_um * 1e-3;
        if sd <= 0.0 {
            return p_mm;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(
            self.seed ^ FIDUCIAL_SALT ^ (index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        Normal::new(0.0, sd).map_or(p_mm, |n| {
            [p_mm[0] + n.sample(&mut rng), p_mm[1] + n.sample(&mut rng)]
        })
    }

    /// The image profile of fibre number `index` (its place in the list given to [`Self::expose`]).
    pub fn fibre_spot(&self, index: usize) -> FibreSpot {
        self.config.spot.draw(self.seed ^ SPOT_SALT, index as u64)
    }

    /// Where exposure `exposure_seed` puts the fibres at true positions `fibres_mm` and the
    /// fiducials of catalogue positions `fiducials_mm` on the sensor, pixels: through the
    /// fiducials' true positions, the air, the true lens and the exposure's pose. (The truth a
    /// centroid is judged against; the host never sees it.)
    #[allow(clippy::type_complexity)]
    pub fn pixel_positions(
        &self,
        fibres_mm: &[[f64; 2]],
        fiducials_mm: &[[f64; 2]],
        exposure_seed: u64,
    ) -> Result<(Vec<[f64; 2]>, Vec<[f64; 2]>), MetrologyError> {
        for p in fibres_mm.iter().chain(fiducials_mm) {
            if !(p[0].is_finite() && p[1].is_finite()) {
                return Err(MetrologyError::InvalidInput(format!(
                    "source position {p:?} mm is not finite"
                )));
            }
        }
        let fiducials: Vec<[f64; 2]> = fiducials_mm
            .iter()
            .enumerate()
            .map(|(i, p)| self.true_fiducial(i, *p))
            .collect();
        let (fibres, fiducials) = self.through_air(fibres_mm, &fiducials, exposure_seed)?;
        let o = &self.model.optics;
        let pose = self
            .config
            .drift
            .draw(o.pixel_scale_mm, o.centre_px, exposure_seed);
        let project = |v: Vec<[f64; 2]>| -> Vec<[f64; 2]> {
            v.iter()
                .map(|p| pose.project(&self.projector, *p))
                .collect()
        };
        Ok((project(fibres), project(fiducials)))
    }

    /// The image of one exposure (`exposure_seed`) of back-lit fibres at their true positions
    /// `fibres_mm` and of the fiducials listed at their *catalogue* positions `fiducials_mm`
    /// (the camera knows where they truly are).
    pub fn expose(
        &self,
        fibres_mm: &[[f64; 2]],
        fiducials_mm: &[[f64; 2]],
        exposure_seed: u64,
    ) -> Result<Image, MetrologyError> {
        let (fibres, fiducials) = self.pixel_positions(fibres_mm, fiducials_mm, exposure_seed)?;
        let o = &self.model.optics;
        let e = &self.model.exposure;
        let t = e.exposure_s;
        let d = &self.model.detector;
        let base = ((e.background_e_per_px_s + d.dark_current_e_per_s) * t) as f32;
        let mut data = vec![base; o.width_px * o.height_px];
        let throughput = self.throughputs(fibres.len())?;
        for (i, (px, f)) in fibres.iter().zip(&throughput).enumerate() {
            self.fibre_spot(i)
                .add_to(&mut data, o.width_px, *px, e.fibre_flux_e_per_s * f * t);
        }
        for (i, px) in fiducials.iter().enumerate() {
            let spot = self
                .config
                .spot
                .draw(self.seed ^ SPOT_SALT, FIDUCIAL_SPOT_BASE + i as u64);
            spot.add_to(&mut data, o.width_px, *px, e.fiducial_flux_e_per_s * t);
        }
        self.chip.add_defect_charge(&mut data, d, t, exposure_seed);
        self.chip.read_out(&mut data, d, exposure_seed);
        let mut image = Image::from_data(o.width_px, o.height_px, data)?;
        image.meta = ImageMeta {
            exposure_s: Some(t),
            gain_e_per_adu: Some(d.gain_e_per_adu),
            read_noise_e: Some(d.read_noise_e),
            saturation_adu: Some(d.saturation_adu()),
            bias_adu: Some(d.bias_adu),
            date_obs: e.date_obs.clone(),
            pixel_scale_mm: Some(o.pixel_scale_mm),
            instrument: Some("TESSERA-FVC (synthetic)".to_string()),
            extra: Vec::new(),
        };
        Ok(image)
    }

    /// Each fibre's throughput factor (log-normal of the model's width; it belongs to the
    /// fibre, so it is the same in every exposure).
    fn throughputs(&self, n: usize) -> Result<Vec<f64>, MetrologyError> {
        let w = self.model.exposure.fibre_flux_scatter;
        let dist = Normal::new(-0.5 * w * w, w)
            .map_err(|_| invalid("exposure.fibre_flux_scatter", w, "unusable width"))?;
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed ^ THROUGHPUT_SALT);
        Ok((0..n).map(|_| dist.sample(&mut rng).exp()).collect())
    }

    /// Fibres and fiducials displaced by this exposure's air.
    #[allow(clippy::type_complexity)]
    fn through_air(
        &self,
        fibres: &[[f64; 2]],
        fiducials: &[[f64; 2]],
        seed: u64,
    ) -> Result<(Vec<[f64; 2]>, Vec<[f64; 2]>), MetrologyError> {
        match &self.config.turbulence {
            Some(vk) => {
                let f = VonKarmanField::new(vk, seed)?;
                Ok((f.displace(fibres), f.displace(fiducials)))
            }
            None => {
                let f = TurbulenceField::new(&self.gaussian_turbulence, seed)?;
                Ok((f.displace(fibres), f.displace(fiducials)))
            }
        }
    }
}

#[cfg(test)]
mod tests;
