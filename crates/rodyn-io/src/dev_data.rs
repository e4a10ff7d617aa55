//! Where the development data lives (the real TUM slice used by tests and benchmarks).

use std::path::{Path, PathBuf};

/// The data folder: `$RODYN_DATA`, else `../shared/data` beside the project root.
pub fn shared_data_dir() -> PathBuf {
    std::env::var_os("RODYN_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"))
}

/// The real TUM fr1/rpy slice, or `None` with a `SKIPPED` message on stderr when it is absent
/// (tests that need it return early rather than fail silently).
pub fn tum_slice() -> Option<PathBuf> {
    let dir = shared_data_dir().join("tum_fr1_rpy_250");
    if dir.join("rgb.txt").exists() {
        Some(dir)
    } else {
        eprintln!("SKIPPED: real TUM slice not found at {} (set RODYN_DATA)", dir.display());
        None
    }
}
