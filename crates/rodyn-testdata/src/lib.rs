//! Where rodyn's tests find the real data slices, and what they do when a slice is absent.
//!
//! For tests only: every crate lists it under `[dev-dependencies]`, never as a normal
//! dependency (`scripts/check-deps.py` holds that), so no library carries a source-tree path.
//!
//! - [`data_dir`]: `$RODYN_DATA`, else `../shared/data` beside the workspace root.
//! - [`tum_slice`], [`bonn_slice`]: a slice folder, or `None` when it is absent.
//! - [`TestDir`]: a fresh folder for one test's files, removed when the test passes.
//!
//! When a slice is absent:
//! - with `RODYN_REQUIRE_DATA=1` (as `.ci/run` sets), the call panics, naming the folder and the
//!   variable, so the test **fails**;
//! - otherwise it writes `SKIPPED: <test>: ...` straight to the process's stderr (not through
//!   `eprintln!`, which libtest captures and hides for a passing test), so the skip shows in the
//!   `cargo test` output, and returns `None`: the test returns early.
//!
//! ```no_run
//! let Some(dir) = rodyn_testdata::tum_slice() else { return };
//! assert!(dir.join("rgb.txt").is_file());
//! ```

use std::io::Write;
use std::ops::Deref;
use std::path::{Path, PathBuf};

/// The variable that overrides where the data folder is.
pub const DATA_VAR: &str = "RODYN_DATA";
/// The variable that turns a missing slice into a test failure (`1`) instead of a skip.
pub const REQUIRE_VAR: &str = "RODYN_REQUIRE_DATA";

/// The data folder: `$RODYN_DATA`, else `../shared/data` relative to the workspace root.
pub fn data_dir() -> PathBuf {
    std::env::var_os(DATA_VAR).map(PathBuf::from).unwrap_or_else(default_data_dir)
}

/// `../shared/data` relative to the workspace root (this crate sits at `crates/rodyn-testdata`).
fn default_data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data")
}

/// The real TUM fr1/rpy slice (`tum_fr1_rpy_250`), or `None` after a visible `SKIPPED` line
/// (a panic with `RODYN_REQUIRE_DATA=1`).
pub fn tum_slice() -> Option<PathBuf> {
    slice("tum_fr1_rpy_250")
}

/// The real Bonn crowd slice (`bonn_crowd_120`), or `None` after a visible `SKIPPED` line
/// (a panic with `RODYN_REQUIRE_DATA=1`).
pub fn bonn_slice() -> Option<PathBuf> {
    slice("bonn_crowd_120")
}

fn slice(name: &str) -> Option<PathBuf> {
    let dir = data_dir().join(name);
    let present = dir.join("rgb.txt").is_file();
    let require = std::env::var(REQUIRE_VAR).ok();
    match decide(&dir, present, require.as_deref()) {
        Decision::Use => Some(dir),
        Decision::Skip(message) => {
            let test = std::thread::current().name().unwrap_or("a test").to_string();
            // Straight to the process's stderr: libtest captures `eprintln!`, and would hide the
            // line for a passing test. A failed write has nowhere better to go.
            let _ = writeln!(std::io::stderr(), "SKIPPED: {test}: {message}");
            None
        }
        Decision::Fail(message) => panic!("{message}"),
    }
}

/// A fresh, empty folder for one test's files: `<temp>/rodyn-<label>-<pid>` (the process id
/// keeps concurrent `cargo test` runs apart; within one test binary each test gives its own
/// label). Dropped, it is removed with everything in it, unless the thread is panicking: a
/// failed test keeps its files for a look, and the path is written to stderr. Not so in a
/// proptest case: a failed `prop_assert!` returns instead of panicking, and the shrinking
/// cases that follow reuse the label (proptest prints the failing input instead). Reads as a
/// [`Path`] (`dir.join("rgb")`, `&dir` where a `&Path` is wanted).
///
/// ```no_run
/// let dir = rodyn_testdata::TestDir::new("ply-round-trip");
/// std::fs::write(dir.join("a.txt"), "x").unwrap();
/// // removed here if the test got this far
/// ```
#[derive(Debug)]
pub struct TestDir {
    path: PathBuf,
}

impl TestDir {
    /// Creates the folder, emptying what an earlier run with the same process id left.
    ///
    /// # Panics
    /// When the folder cannot be created (this is for tests: the panic fails the test, naming
    /// the folder).
    pub fn new(label: &str) -> TestDir {
        let path = std::env::temp_dir().join(format!("rodyn-{label}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&path);
        if let Err(e) = std::fs::create_dir_all(&path) {
            panic!("cannot create the test folder {}: {e}", path.display());
        }
        TestDir { path }
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Deref for TestDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.path
    }
}

impl AsRef<Path> for TestDir {
    fn as_ref(&self) -> &Path {
        &self.path
    }
}

impl Drop for TestDir {
    fn drop(&mut self) {
        if std::thread::panicking() {
            // Straight to stderr, as the SKIPPED lines: the failing test's output is shown anyway,
            // but the line must not depend on libtest's capture.
            let _ = writeln!(std::io::stderr(), "test files kept in {}", self.path.display());
        } else {
            // A test that removed its folder itself, or a file still held open on a platform that
            // forbids removing it, is not a failure of the test.
            let _ = std::fs::remove_dir_all(&self.path);
        }
    }
}

/// What to do about a data slice.
#[derive(Debug, PartialEq)]
enum Decision {
    /// It is there.
    Use,
    /// It is absent and not required: skip, with this message.
    Skip(String),
    /// It is absent and required (or the requirement is misspelt): fail, with this message.
    Fail(String),
}

/// The require/skip rule, pure (the environment is read by the caller, so tests need not set
/// variables that other test threads read). `require` is `$RODYN_REQUIRE_DATA` if set.
fn decide(dir: &Path, present: bool, require: Option<&str>) -> Decision {
    if present {
        return Decision::Use;
    }
    let missing =
        format!("data folder {} not found (rgb.txt missing; set {DATA_VAR} to where the data is)", dir.display());
    match require.map(str::trim) {
        None | Some("") | Some("0") => Decision::Skip(format!("{missing}; {REQUIRE_VAR}=1 makes this a failure")),
        Some("1") => Decision::Fail(format!("{missing}, and {REQUIRE_VAR}=1 requires it")),
        Some(other) => Decision::Fail(format!(
            "{missing}, and {REQUIRE_VAR}={other} is neither 0 nor 1 (1 requires the data, 0 or unset skips)"
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_present_slice_is_used_whatever_the_requirement() {
        for require in [None, Some("0"), Some("1"), Some("yes")] {
            assert_eq!(decide(Path::new("/d/tum"), true, require), Decision::Use);
        }
    }

    #[test]
    fn an_absent_slice_skips_unless_required() {
        for require in [None, Some(""), Some("0"), Some(" 0 ")] {
            let Decision::Skip(m) = decide(Path::new("/d/tum"), false, require) else {
                panic!("{require:?} should skip")
            };
            assert!(m.contains("/d/tum") && m.contains(DATA_VAR) && m.contains(REQUIRE_VAR), "{m}");
        }
    }

    #[test]
    fn an_absent_required_slice_fails_naming_the_folder_and_the_variable() {
        let Decision::Fail(m) = decide(Path::new("/d/tum"), false, Some("1")) else { panic!("should fail") };
        assert!(m.contains("/d/tum") && m.contains("RODYN_REQUIRE_DATA=1"), "{m}");
        // A misspelt requirement ("true") must not silently skip.
        let Decision::Fail(m) = decide(Path::new("/d/tum"), false, Some("true")) else { panic!("should fail") };
        assert!(m.contains("RODYN_REQUIRE_DATA=true") && m.contains("neither 0 nor 1"), "{m}");
    }

    #[test]
    fn a_test_dir_is_fresh_and_removed_on_drop() {
        // What an earlier run with the same process id left is emptied.
        let stale = std::env::temp_dir().join(format!("rodyn-testdata-drop-{}", std::process::id()));
        std::fs::create_dir_all(&stale).unwrap();
        std::fs::write(stale.join("left.txt"), "x").unwrap();
        let kept;
        {
            let dir = TestDir::new("testdata-drop");
            assert_eq!(dir.path(), stale);
            assert!(dir.is_dir() && std::fs::read_dir(&dir).unwrap().next().is_none());
            std::fs::create_dir_all(dir.join("a/b")).unwrap();
            std::fs::write(dir.join("a/b/c.txt"), "x").unwrap();
            kept = dir.path().to_path_buf();
        }
        assert!(!kept.exists(), "{} should be gone", kept.display());
    }

    #[test]
    fn a_test_dir_stays_when_its_test_panics() {
        let label = "testdata-panic";
        let path = std::thread::spawn(move || {
            let dir = TestDir::new(label);
            std::fs::write(dir.join("evidence.txt"), "x").unwrap();
            let path = dir.path().to_path_buf();
            // The panic payload carries the path out; `dir` drops while the thread panics.
            std::panic::panic_any(path);
        })
        .join()
        .unwrap_err()
        .downcast::<PathBuf>()
        .unwrap();
        assert!(path.join("evidence.txt").is_file(), "{} should be kept", path.display());
        std::fs::remove_dir_all(&*path).unwrap();
    }

    #[test]
    fn the_default_folder_is_beside_the_workspace_root() {
        let d = default_data_dir();
        assert!(d.ends_with("../../../shared/data"), "{}", d.display());
        // The workspace root is two levels above this crate.
        assert!(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../Cargo.toml").is_file());
    }
}
