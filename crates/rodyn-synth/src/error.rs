use std::path::PathBuf;

/// Errors of the generator and the compositor.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// Reading or writing a file failed.
    #[error(transparent)]
    Io(#[from] rodyn_io::IoError),
    /// A setting is out of range; names the setting.
    #[error("invalid setting {field}: {message}")]
    Config {
        /// The setting (command-line option or config field).
        field: &'static str,
        /// What was wrong and what is expected.
        message: String,
    },
    /// The output folder cannot be used.
    #[error("output folder {}: {message}", path.display())]
    Output {
        /// The folder.
        path: PathBuf,
        /// Why.
        message: String,
    },
    /// The real sequence cannot be composited onto.
    #[error("cannot composite onto {}: {message}", path.display())]
    Composite {
        /// The sequence folder.
        path: PathBuf,
        /// Why.
        message: String,
    },
}

pub(crate) fn fs_err(path: &std::path::Path, e: std::io::Error) -> SynthError {
    SynthError::Output { path: path.to_path_buf(), message: e.to_string() }
}
