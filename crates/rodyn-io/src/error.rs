use std::path::PathBuf;

/// Errors reading or writing data. Each names the file concerned.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    /// A file or folder could not be opened or read.
    #[error("cannot read {}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A file could not be written.
    #[error("cannot write {}: {source}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A line of a text file is malformed.
    #[error("{}:{line}: {message}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What was wrong and what was expected.
        message: String,
    },
    /// An image file could not be decoded.
    #[error("cannot decode image {}: {message}", path.display())]
    Image {
        /// The file.
        path: PathBuf,
        /// Decoder message.
        message: String,
    },
    /// A depth image is not a 16-bit single-channel PNG.
    #[error("depth image {} is {found}; expected a 16-bit single-channel (grayscale) PNG", path.display())]
    DepthFormat {
        /// The file.
        path: PathBuf,
        /// What the file holds.
        found: String,
    },
    /// An image does not have the size the camera or its partner image has.
    #[error("{} is {got_w}x{got_h}, expected {want_w}x{want_h} ({why})", path.display())]
    SizeMismatch {
        /// The file.
        path: PathBuf,
        /// Its width.
        got_w: usize,
        /// Its height.
        got_h: usize,
        /// Expected width.
        want_w: usize,
        /// Expected height.
        want_h: usize,
        /// Where the expectation comes from.
        why: String,
    },
    /// A sequence has no usable frames.
    #[error("sequence {} is empty: {why}", path.display())]
    EmptySequence {
        /// The sequence folder or list.
        path: PathBuf,
        /// Why.
        why: String,
    },
    /// A configuration file or value is invalid.
    #[error("invalid configuration in {}: {message}", path.display())]
    Config {
        /// The file (or the option) concerned.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
    /// An unknown camera preset name.
    #[error("unknown camera preset `{name}`; known presets: {known}")]
    UnknownPreset {
        /// The name given.
        name: String,
        /// The valid names.
        known: String,
    },
    /// A frame index past the end.
    #[error("frame {index} requested, but the sequence has {len} frames")]
    FrameIndex {
        /// Index asked for.
        index: usize,
        /// Number of frames.
        len: usize,
    },
}

impl IoError {
    pub(crate) fn read(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Read { path: path.into(), source }
    }

    pub(crate) fn write(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Write { path: path.into(), source }
    }

    pub(crate) fn parse(path: impl Into<PathBuf>, line: usize, message: impl Into<String>) -> Self {
        Self::Parse { path: path.into(), line, message: message.into() }
    }
}
