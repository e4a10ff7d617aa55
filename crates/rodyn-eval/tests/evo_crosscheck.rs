//! `rodyn_eval::ate` and `rodyn_eval::rpe` equal evo 1.38.1's `evo_ape` and `evo_rpe` on the real
//! TUM ground truth against deterministically perturbed copies. Every input and evo's output
//! are golden data in `golden/` (see `golden/README.md`: scripts, exact commands, what evo
//! printed); this test needs neither evo nor `../shared/data`.
#![allow(clippy::unwrap_used)]

use rodyn_eval::{ate, rpe, AteOptions, ErrorStats};
use rodyn_io::Trajectory;
use std::path::{Path, PathBuf};

/// The acceptance bound: agreement with evo to 1e-6 (m, or degrees for rotations).
const EVO_TOL: f64 = 1e-6;
/// evo's default `--t_max_diff`, seconds.
const EVO_DEFAULT_TOL_S: f64 = 0.01;
/// rodyn's default association tolerance (the TUM tools'), seconds.
const RODYN_DEFAULT_TOL_S: f64 = 0.02;

fn golden(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden").join(name)
}

fn traj(name: &str) -> Trajectory {
    Trajectory::read_tum(golden(name)).unwrap()
}

/// Reads a number after `"key": ` in evo's flat stats.json.
fn json_number(text: &str, key: &str) -> f64 {
    let pat = format!("\"{key}\": ");
    let start = text.find(&pat).unwrap_or_else(|| panic!("no `{key}` in {text}")) + pat.len();
    let end = text[start..].find([',', '}']).unwrap() + start;
    text[start..end].trim().parse().unwrap()
}

/// Asserts rodyn's statistics equal those in evo's stats.json `file`, count included (evo's
/// count is sse / rmse^2).
fn assert_equals_evo(ours: &ErrorStats, file: &str, expected_count: usize) {
    let evo = std::fs::read_to_string(golden(file)).unwrap();
    let evo_count = (json_number(&evo, "sse") / json_number(&evo, "rmse").powi(2)).round() as usize;
    assert_eq!(evo_count, expected_count, "{file}: evo's count");
    assert_eq!(ours.count, evo_count, "{file}: rodyn's count");
    for (name, value) in [
        ("rmse", ours.rmse),
        ("mean", ours.mean),
        ("median", ours.median),
        ("std", ours.std),
        ("min", ours.min),
        ("max", ours.max),
    ] {
        let theirs = json_number(&evo, name);
        assert!((value - theirs).abs() < EVO_TOL, "{file} {name}: rodyn {value} vs evo {theirs}");
    }
}

#[test]
fn ate_matches_evo_ape() {
    let (gt, est) = (traj("groundtruth.txt"), traj("est_perturbed.txt"));
    // Every estimated pose is 3 ms from its ground truth: both tolerances give the same pairs.
    for tol in [EVO_DEFAULT_TOL_S, RODYN_DEFAULT_TOL_S] {
        let r = ate(&gt, &est, &AteOptions { max_time_diff_s: tol, ..Default::default() }).unwrap();
        assert_equals_evo(&r.stats, "evo_stats.json", 344);
    }
}

#[test]
fn ate_matches_evo_ape_at_the_same_time_tolerance() {
    let (gt, est) = (traj("groundtruth.txt"), traj("est_shifted.txt"));
    let at = |tol: f64| ate(&gt, &est, &AteOptions { max_time_diff_s: tol, ..Default::default() }).unwrap();
    let (narrow, wide) = (at(0.01), at(0.02));
    assert_equals_evo(&narrow.stats, "evo_ape_shifted_t0.01.json", 343);
    assert_equals_evo(&wide.stats, "evo_ape_shifted_t0.02.json", 344);
    // The pair left out at 0.01 s is the first estimated pose, 12 ms before the ground truth.
    assert_eq!(wide.timestamps_s[1..], narrow.timestamps_s[..]);
    // ... and the statistics differ by far more than the comparison's tolerance (RMSE by 1.6e-5 m),
    // so comparing rodyn at one tolerance with evo at the other would fail.
    assert!((narrow.stats.rmse - wide.stats.rmse).abs() > 10.0 * EVO_TOL, "the tolerance must matter here");
}

#[test]
fn rpe_matches_evo_rpe_all_pairs() {
    let (gt, est) = (traj("groundtruth.txt"), traj("est_perturbed.txt"));
    for (delta, suffix, count) in [(1, "d1", 343), (5, "d5_all", 339)] {
        let r = rpe(&gt, &est, delta, EVO_DEFAULT_TOL_S).unwrap();
        assert_eq!(r.delta, delta);
        assert_equals_evo(&r.translation, &format!("evo_rpe_trans_part_{suffix}.json"), count);
        assert_equals_evo(&r.rotation_deg, &format!("evo_rpe_angle_deg_{suffix}.json"), count);
    }
}

#[test]
fn rpe_matches_evo_rpe_at_the_same_time_tolerance() {
    let (gt, est) = (traj("groundtruth.txt"), traj("est_shifted.txt"));
    let narrow = rpe(&gt, &est, 1, 0.01).unwrap();
    let wide = rpe(&gt, &est, 1, 0.02).unwrap();
    assert_equals_evo(&narrow.translation, "evo_rpe_shifted_trans_part_d1_t0.01.json", 342);
    assert_equals_evo(&wide.translation, "evo_rpe_shifted_trans_part_d1_t0.02.json", 343);
}
