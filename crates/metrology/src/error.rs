//! Typed errors of the metrology crate.
//!
//! Every message says what was wrong and, where there is one, what to do about it: these
//! errors reach an operator through `tessera fvc ...` and the host's reconfiguration loop.

use std::path::PathBuf;

/// Anything that can go wrong while rendering or measuring an FVC image.
#[derive(Debug, thiserror::Error)]
pub enum MetrologyError {
    /// A configuration value is out of its physical or numerical range.
    #[error("invalid configuration: {what} = {value} ({why})")]
    InvalidConfig {
        /// The field, e.g. `psf.fwhm_px`.
        what: &'static str,
        /// The rejected value, printed.
        value: String,
        /// The accepted range or the reason.
        why: &'static str,
    },
    /// An input list (positions, catalogue) is unusable.
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// The image does not have the size the camera model describes.
    #[error(
        "image is {width} x {height} pixels but the camera model describes {expected_width} x {expected_height}; \
         use the camera configuration the image was taken with"
    )]
    ImageSizeMismatch {
        /// Image width.
        width: usize,
        /// Image height.
        height: usize,
        /// Camera width.
        expected_width: usize,
        /// Camera height.
        expected_height: usize,
    },
    /// Fewer fiducials were identified than the transform needs.
    #[error(
        "too few fiducials: {identified} of {catalogued} catalogued fiducials identified in the image, \
         the {model} transform needs at least {needed}; check the fiducial illumination, the nominal \
         camera pose (search radius {search_radius_mm} mm) or lower the transform order"
    )]
    TooFewFiducials {
        /// Fiducials matched to a spot (after outlier rejection).
        identified: usize,
        /// Fiducials in the catalogue.
        catalogued: usize,
        /// Minimum required by the requested model.
        needed: usize,
        /// Human-readable name of the model, e.g. `similarity` or `S<=6,T<=4`.
        model: String,
        /// Search radius used to identify them.
        search_radius_mm: f64,
    },
    /// Too few of the catalogued fiducials were identified for the image to be of this focal
    /// plane: a transform fitted on them would invent every position.
    #[error(
        "only {identified} of the {catalogued} fiducials of the layout were identified in the image, \
         at least {required} are required: the image shows no fiducials (back-illumination of the \
         fiducials off?), or it is of another focal plane or camera pose; nothing was measured"
    )]
    FiducialsNotFound {
        /// Fiducials identified and kept by the transform fit.
        identified: usize,
        /// Fiducials in the catalogue.
        catalogued: usize,
        /// The acceptance minimum.
        required: usize,
    },
    /// The fiducials were found but do not sit where the catalogue puts them.
    #[error(
        "the fiducial transform residual is {rms_um:.1} um RMS over {fiducials} fiducials, beyond the \
         bound of {bound_um:.1} um: the spots taken for fiducials are not where the layout puts them \
         (wrong layout or catalogue, a moved camera, or not fiducials); nothing was measured"
    )]
    FiducialResidual {
        /// RMS (2-D) of the kept residuals, um.
        rms_um: f64,
        /// The acceptance bound, um.
        bound_um: f64,
        /// Fiducials kept by the fit.
        fiducials: usize,
    },
    /// The image was taken by a camera whose geometry is not the one the measurement assumes.
    #[error(
        "the image is from a camera of another geometry: {0}; measure it with the layout and camera \
         options it was taken with"
    )]
    ForeignCamera(String),
    /// The fiducials do not constrain the requested transform terms (e.g. all on one side).
    #[error(
        "the fiducial distribution does not constrain the {model} transform (singular normal equations); lower the order"
    )]
    DegenerateFiducials {
        /// Model name.
        model: String,
    },
    /// No spot brighter than the detection threshold.
    #[error(
        "no spots found above {threshold_sigma} sigma of the background; is the image dark or the back-illumination off?"
    )]
    NoSpots {
        /// Threshold used, in background sigma.
        threshold_sigma: f64,
    },
    /// Too many robots could not be matched to a spot.
    #[error(
        "{unmatched} of {robots} robots have no spot within their match radius ({radius_mm} mm); \
         more than the allowed fraction {max_fraction}: wrong layout, camera pose or targets?"
    )]
    UnmatchedSpots {
        /// Robots without a spot.
        unmatched: usize,
        /// Robots expected.
        robots: usize,
        /// Match radius used.
        radius_mm: f64,
        /// Allowed unmatched fraction.
        max_fraction: f64,
    },
    /// Error while reading or writing a FITS file.
    #[error(transparent)]
    Fits(#[from] FitsError),
}

/// Errors of the FITS reader and writer.
#[derive(Debug, thiserror::Error)]
pub enum FitsError {
    /// Operating-system error on a file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The bytes are not a FITS file at all.
    #[error("not a FITS file: {0}")]
    NotFits(String),
    /// The header is malformed.
    #[error("malformed FITS header (card {card}): {message}")]
    BadHeader {
        /// 1-based card number in the HDU.
        card: usize,
        /// What is wrong.
        message: String,
    },
    /// A mandatory keyword is missing.
    #[error("FITS header is missing the mandatory keyword {0}")]
    MissingKeyword(&'static str),
    /// A keyword has a value that cannot be used.
    #[error("FITS keyword {keyword} = {value}: {message}")]
    BadValue {
        /// The keyword.
        keyword: String,
        /// Its value as written.
        value: String,
        /// Why it cannot be used.
        message: String,
    },
    /// The file ends before the data the header announces.
    #[error(
        "FITS file truncated: the header announces {expected} data bytes but only {available} follow it"
    )]
    Truncated {
        /// Bytes the header requires.
        expected: usize,
        /// Bytes present.
        available: usize,
    },
    /// The file is valid FITS but holds something this reader does not handle.
    #[error("unsupported FITS content: {0}")]
    Unsupported(String),
    /// The image cannot be written in the requested format.
    #[error("cannot write the image as {format}: {message}")]
    NotRepresentable {
        /// Requested format, e.g. `16-bit integer`.
        format: &'static str,
        /// Why.
        message: String,
    },
}

/// Result alias of the crate.
pub type Result<T> = std::result::Result<T, MetrologyError>;

/// Build an [`MetrologyError::InvalidConfig`] unless `ok`.
pub(crate) fn check(ok: bool, what: &'static str, value: f64, why: &'static str) -> Result<()> {
    if ok {
        Ok(())
    } else {
        Err(MetrologyError::InvalidConfig {
            what,
            value: format!("{value}"),
            why,
        })
    }
}
