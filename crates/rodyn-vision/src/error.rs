//! The crate's one error type.

use std::path::PathBuf;

/// Everything that can go wrong in `rodyn-vision`, naming the input and what was expected.
#[derive(Debug, thiserror::Error)]
pub enum VisionError {
    /// An input image with a NaN or infinite pixel.
    #[error("{what}: image has a NaN or infinite pixel")]
    NonFiniteImage {
        /// The routine and input.
        what: &'static str,
    },
    /// Two images (or an image and a flow field) that must have one size do not.
    #[error("{what}: size {got_width}x{got_height}, expected {width}x{height}")]
    SizeMismatch {
        /// Which input is wrong (e.g. "second image", "depth of frame a").
        what: &'static str,
        /// Expected width in pixels.
        width: usize,
        /// Expected height in pixels.
        height: usize,
        /// Width of the offending input.
        got_width: usize,
        /// Height of the offending input.
        got_height: usize,
    },
    /// An image too small for the operation.
    #[error("{what}: image {width}x{height} is too small, need at least {min_width}x{min_height}")]
    ImageTooSmall {
        /// The operation or input.
        what: &'static str,
        /// Width in pixels.
        width: usize,
        /// Height in pixels.
        height: usize,
        /// Minimum width.
        min_width: usize,
        /// Minimum height.
        min_height: usize,
    },
    /// A configuration value outside its valid range (or NaN).
    #[error("config field `{field}` = {value}: expected {expected}")]
    InvalidConfig {
        /// The field name as in the config struct.
        field: &'static str,
        /// The offending value (as f64 for display).
        value: f64,
        /// What would be valid.
        expected: &'static str,
    },
    /// Fewer point correspondences than the estimator needs.
    #[error("{what}: {got} correspondences, need at least {need}")]
    TooFewCorrespondences {
        /// The estimator.
        what: &'static str,
        /// Usable (finite) correspondences given.
        got: usize,
        /// The minimum.
        need: usize,
    },
    /// A correspondence with a NaN or infinite coordinate.
    #[error("correspondence {index} has a non-finite coordinate")]
    NonFiniteCorrespondence {
        /// Its index in the input slice.
        index: usize,
    },
    /// The estimator found no model (e.g. all points on a line or plane-degenerate).
    #[error("{what}: degenerate input ({reason})")]
    Degenerate {
        /// The estimator.
        what: &'static str,
        /// Why.
        reason: &'static str,
    },
    /// The camera given to a pinhole-only routine has lens distortion.
    #[error("{what} needs an undistorted pinhole camera (undistort the images first), got distortion coefficients")]
    DistortedCamera {
        /// The routine.
        what: &'static str,
    },
    /// A list of masks to fuse was empty.
    #[error("{what}: no masks given")]
    NoMasks {
        /// The routine.
        what: &'static str,
    },
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A segmentation model file (or embedded model) that cannot be used: not ONNX, an
    /// unsupported operator or shape, or a config that does not fit it.
    #[error("model {path}: {reason}")]
    BadModel {
        /// The model file (or `<built-in ...>`).
        path: PathBuf,
        /// What was wrong, naming the node or field.
        reason: String,
    },
    /// A Middlebury `.flo` file that is not one, or is truncated.
    #[error("{path}: not a valid Middlebury .flo file: {reason}")]
    BadFlowFile {
        /// The file (or `<bytes>` when decoding from memory).
        path: PathBuf,
        /// What was wrong.
        reason: String,
    },
}

/// `Result` with [`VisionError`].
pub type Result<T, E = VisionError> = std::result::Result<T, E>;

/// Fails with [`VisionError::SizeMismatch`] unless `(got_w, got_h) == (w, h)`.
pub(crate) fn check_size(what: &'static str, w: usize, h: usize, got_w: usize, got_h: usize) -> Result<()> {
    if (w, h) == (got_w, got_h) {
        Ok(())
    } else {
        Err(VisionError::SizeMismatch { what, width: w, height: h, got_width: got_w, got_height: got_h })
    }
}

/// Fails with [`VisionError::InvalidConfig`] unless `value` is finite and `ok(value)`.
pub(crate) fn check_config(field: &'static str, value: f64, expected: &'static str, ok: bool) -> Result<()> {
    if value.is_finite() && ok {
        Ok(())
    } else {
        Err(VisionError::InvalidConfig { field, value, expected })
    }
}
