//! Errors of the SLAM core.

/// What can go wrong in the SLAM core. Every variant names the field, frame or file involved.
#[derive(Debug, thiserror::Error)]
pub enum SlamError {
    /// A configuration value is out of range or unknown.
    #[error("invalid configuration `{field}`: {message}")]
    Config {
        /// The field (`section.key`) or the configuration's origin.
        field: String,
        /// What was wrong and what was expected.
        message: String,
    },
    /// A frame does not fit the camera or the sequence.
    #[error("frame {index}: {message}")]
    Frame {
        /// Index of the frame in the run.
        index: usize,
        /// What was wrong.
        message: String,
    },
    /// The map engine refused its input.
    #[error(transparent)]
    Field(#[from] rodyn_field::FieldError),
    /// A camera could not be derived.
    #[error("camera: {0}")]
    Camera(#[from] rodyn_geom::CameraError),
    /// An image operation failed.
    #[error("image: {0}")]
    Vision(#[from] rodyn_vision::VisionError),
    /// A map file could not be read or written.
    #[error("map {path}: {message}")]
    Map {
        /// The file.
        path: std::path::PathBuf,
        /// What was wrong.
        message: String,
    },
}
