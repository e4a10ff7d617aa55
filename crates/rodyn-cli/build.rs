//! Records the commit the binary is built from (`RODYN_COMMIT`, `+dirty` with uncommitted
//! changes to tracked files; `unknown` outside a git checkout), for `rodyn bench`'s results.

use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    out.status.success().then(|| String::from_utf8_lossy(&out.stdout).trim().to_owned())
}

fn main() {
    // Again when the checkout moves or any crate's source changes (the dirty flag).
    for p in ["../../.git/HEAD", "../../.git/index", "../../.git/refs", ".."] {
        println!("cargo:rerun-if-changed={p}");
    }
    let commit = match git(&["rev-parse", "--short", "HEAD"]) {
        Some(c) if git(&["status", "--porcelain", "--untracked-files=no"]).is_some_and(|s| !s.is_empty()) => {
            format!("{c}+dirty")
        }
        Some(c) => c,
        None => "unknown".into(),
    };
    println!("cargo:rustc-env=RODYN_COMMIT={commit}");
}
