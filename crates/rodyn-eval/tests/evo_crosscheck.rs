//! `rodyn_eval::ate` equals `evo_ape tum GT EST --align` (evo 1.38.1) on the real TUM ground
//! truth against a deterministically perturbed copy. evo's output is golden data in
//! `golden/` (made by `golden/make_perturbed.py`, command in `golden/evo_ape_output.txt`);
//! this test does not need evo installed.
#![allow(clippy::unwrap_used)]

use rodyn_eval::{ate, AteOptions};
use rodyn_io::Trajectory;
use std::path::{Path, PathBuf};

/// The acceptance bound: agreement with evo to 1e-6 m.
const EVO_TOL_M: f64 = 1e-6;

fn golden(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden").join(name)
}

/// Reads a number after `"key": ` in evo's flat stats.json.
fn json_number(text: &str, key: &str) -> f64 {
    let pat = format!("\"{key}\": ");
    let start = text.find(&pat).unwrap() + pat.len();
    let end = text[start..].find([',', '}']).unwrap() + start;
    text[start..end].trim().parse().unwrap()
}

#[test]
fn ate_matches_evo_ape() {
    let Some(dir) = rodyn_io::dev_data::tum_slice() else { return };
    let gt_path = dir.join("groundtruth.txt");
    let gt = Trajectory::read_tum(gt_path).unwrap();
    let est = Trajectory::read_tum(golden("est_perturbed.txt")).unwrap();
    let r = ate(&gt, &est, &AteOptions::default()).unwrap();
    let evo = std::fs::read_to_string(golden("evo_stats.json")).unwrap();
    let sse = json_number(&evo, "sse");
    let evo_pairs = (sse / json_number(&evo, "rmse").powi(2)).round() as usize;
    assert_eq!(r.stats.count, evo_pairs);
    assert_eq!(r.stats.count, 344);
    for (name, ours) in [
        ("rmse", r.stats.rmse),
        ("mean", r.stats.mean),
        ("median", r.stats.median),
        ("std", r.stats.std),
        ("min", r.stats.min),
        ("max", r.stats.max),
    ] {
        let theirs = json_number(&evo, name);
        assert!((ours - theirs).abs() < EVO_TOL_M, "{name}: rodyn {ours} vs evo {theirs}");
    }
}
