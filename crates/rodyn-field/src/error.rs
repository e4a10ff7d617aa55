use std::path::PathBuf;

/// Errors of the field crate.
#[derive(Debug, thiserror::Error)]
pub enum FieldError {
    /// A configuration value is out of range.
    #[error("invalid field configuration `{field}`: {message}")]
    Config {
        /// The field name.
        field: &'static str,
        /// What was wrong and what was expected.
        message: String,
    },
    /// A ray batch is inconsistent.
    #[error("invalid ray batch: {0}")]
    Batch(String),
    /// A saved field could not be read.
    #[error("cannot load field {}: {message}", path.display())]
    Load {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
    /// A field could not be written.
    #[error("cannot write field {}: {source}", path.display())]
    Save {
        /// The file.
        path: PathBuf,
        /// OS error.
        source: std::io::Error,
    },
}
