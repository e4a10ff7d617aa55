//! Property tests of the evaluation options and inputs: random tolerances, deltas and
//! alignments, on random trajectories (including degenerate ones: one position repeated,
//! collinear, huge coordinates, duplicated stamps), give a result or an error naming the
//! option, never a panic.
#![allow(clippy::unwrap_used)]

use proptest::prelude::*;
use rodyn_eval::{ate, rpe, Alignment, AteOptions, EvalError};
use rodyn_geom::{Se3, Vec6};
use rodyn_io::{StampedPose, Trajectory};

/// Cases per property: each evaluates trajectories of at most 40 poses, microseconds each.
const CASES: u32 = 256;
/// Seed of the cases, so a run is reproducible.
const SEED: u64 = 8;

fn config() -> ProptestConfig {
    // `PROPTEST_CASES` and `PROPTEST_RNG_SEED` still override, for longer explorations.
    let mut c = ProptestConfig { failure_persistence: None, ..ProptestConfig::default() };
    if std::env::var_os("PROPTEST_CASES").is_none() {
        c.cases = CASES;
    }
    if std::env::var_os("PROPTEST_RNG_SEED").is_none() {
        c.rng_seed = proptest::test_runner::RngSeed::Fixed(SEED);
    }
    c
}

fn tolerance() -> impl Strategy<Value = f64> {
    prop_oneof![
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(-0.01),
        1 => Just(0.0),
        1 => Just(1e308),
        1 => any::<f64>(),
        4 => 0.0f64..0.05,
    ]
}

fn delta() -> impl Strategy<Value = usize> {
    prop_oneof![1 => Just(0usize), 1 => Just(usize::MAX), 1 => any::<usize>(), 4 => 1usize..10]
}

fn alignment() -> impl Strategy<Value = Alignment> {
    prop::sample::select(vec![Alignment::None, Alignment::Se3, Alignment::Sim3])
}

/// A random trajectory of up to 40 poses at ~30 Hz: smooth, constant (one pose repeated),
/// collinear, or with huge coordinates; stamps possibly duplicated.
fn trajectory() -> impl Strategy<Value = Trajectory> {
    (0usize..40, 0usize..4, prop::array::uniform6(-3.0f64..3.0), any::<bool>(), 0.0f64..0.02).prop_map(
        |(n, kind, xi, duplicate_stamps, jitter)| {
            let poses = (0..n)
                .map(|i| {
                    let s = i as f64 * 0.1;
                    let world_from_cam = match kind {
                        0 => Se3::exp(&Vec6::new(xi[0] * s, xi[1] * s.sin(), xi[2], xi[3] * s, xi[4], xi[5] * s.cos())),
                        1 => Se3::exp(&Vec6::new(xi[0], xi[1], xi[2], xi[3], xi[4], xi[5])),
                        2 => Se3::exp(&Vec6::new(xi[0] * s, 0.0, 0.0, 0.0, 0.0, 0.0)),
                        _ => Se3::exp(&Vec6::new(1e150 * xi[0], -1e150 * s, xi[2], xi[3], xi[4], xi[5])),
                    };
                    let k = if duplicate_stamps { i / 2 } else { i };
                    StampedPose { timestamp_s: 100.0 + k as f64 / 30.0 + jitter * (i % 3) as f64, world_from_cam }
                })
                .collect();
            Trajectory::new(poses)
        },
    )
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn ate_gives_a_result_or_a_named_error(gt in trajectory(), est in trajectory(), tol in tolerance(), alignment in alignment()) {
        match ate(&gt, &est, &AteOptions { max_time_diff_s: tol, alignment }) {
            Ok(r) => {
                prop_assert!(tol.is_finite() && (0.0..=1.0).contains(&tol), "accepted max_time_diff_s {tol}");
                prop_assert_eq!(r.errors_m.len(), r.stats.count);
                prop_assert!(r.stats.count >= 1 && r.stats.count <= gt.len().min(est.len()));
            }
            Err(EvalError::InvalidOption { field, .. }) => {
                prop_assert_eq!(field, "max_time_diff_s");
                prop_assert!(!(tol.is_finite() && (0.0..=1.0).contains(&tol)));
            }
            Err(e @ (EvalError::NoPairs { .. } | EvalError::TooFewPairs { .. })) => {
                prop_assert!(!e.to_string().is_empty());
            }
            // The reconstruction errors never come from trajectory evaluation.
            Err(e) => prop_assert!(false, "unexpected error {e}"),
        }
    }

    #[test]
    fn rpe_gives_a_result_or_a_named_error(gt in trajectory(), est in trajectory(), d in delta(), tol in tolerance()) {
        match rpe(&gt, &est, d, tol) {
            Ok(r) => {
                prop_assert!(d >= 1 && tol.is_finite() && (0.0..=1.0).contains(&tol));
                prop_assert_eq!(r.translation.count, r.rotation_deg.count);
                prop_assert!(r.rotation_deg.max <= 180.0 + 1e-9 || r.rotation_deg.max.is_nan());
            }
            Err(EvalError::InvalidOption { field, message }) => {
                prop_assert!(
                    (field == "delta" && d == 0) || (field == "max_time_diff_s" && !(tol.is_finite() && (0.0..=1.0).contains(&tol))),
                    "{field}: {message} (delta {d}, tolerance {tol})"
                );
            }
            Err(e @ EvalError::TooFewPairs { .. }) => {
                let m = e.to_string();
                prop_assert!(m.contains("RPE"), "{m}");
            }
            Err(e @ EvalError::NoPairs { .. }) => prop_assert!(e.to_string().contains("within")),
            Err(e) => prop_assert!(false, "unexpected error {e}"),
        }
    }
}
