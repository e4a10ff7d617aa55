//! Property tests of the reconstruction metrics: random options (NaN, infinite, negative, zero,
//! huge) on random small meshes (including degenerate ones: NaN or huge vertices, indices past
//! the end, zero area, no faces) and random cameras and poses give a result or an error naming
//! what is wrong, never a panic; `render_depth` never panics and gives finite depths.
#![allow(clippy::unwrap_used)]

use proptest::prelude::*;
use rodyn_eval::{reconstruction_metrics, render_depth, CullOptions, EvalError, ReconOptions, Views, MAX_SAMPLES};
use rodyn_geom::{Distortion, Mat3, PinholeCamera, Se3, So3, Vec3, Vec6};
use rodyn_io::{PlyMesh, StampedPose, Trajectory};

/// Cases per property: each samples at most 2,000 points on meshes of at most 12 faces and
/// renders at most three 48x36 images, under a millisecond. With this seed about a quarter of
/// the metrics cases give a result (a quarter of those culled), the rest every kind of error.
const CASES: u32 = 256;
/// Seed of the cases, so a run is reproducible.
const SEED: u64 = 11;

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

/// A length in metres: mostly sensible (so that most cases get past the checks), sometimes not.
fn odd_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(-0.01),
        1 => Just(0.0),
        1 => Just(1e-300),
        1 => Just(1e300),
        1 => any::<f64>(),
        60 => 0.02f64..0.5,
    ]
}

fn samples() -> impl Strategy<Value = usize> {
    // Never a huge valid count: it would allocate gigabytes (MAX_SAMPLES + 1 and usize::MAX are
    // refused before any allocation).
    prop_oneof![1 => Just(0usize), 1 => Just(MAX_SAMPLES + 1), 1 => Just(usize::MAX), 30 => 1usize..2000]
}

fn coordinate() -> impl Strategy<Value = f32> {
    prop_oneof![
        1 => Just(f32::NAN),
        1 => Just(f32::INFINITY),
        1 => Just(1e30f32),
        1 => Just(0.0f32),
        12 => -2.0f32..2.0,
    ]
}

/// Up to 8 vertices and 12 faces: mostly a valid mesh (possibly degenerate: repeated or
/// collinear corners), sometimes odd coordinates or indices past the end.
fn mesh() -> impl Strategy<Value = PlyMesh> {
    let valid = (3usize..9).prop_flat_map(|n| {
        let idx = 0..n as u32;
        (
            prop::collection::vec([-2.0f32..2.0, -2.0f32..2.0, -2.0f32..2.0], n),
            prop::collection::vec([idx.clone(), idx.clone(), idx], 1..12),
        )
    });
    let odd = (
        prop::collection::vec([coordinate(), coordinate(), coordinate()], 0..8),
        prop::collection::vec([0u32..9, 0u32..9, 0u32..9], 0..12),
    );
    prop_oneof![6 => valid, 1 => odd].prop_map(|(vertices, faces)| PlyMesh { vertices, faces, ..Default::default() })
}

fn camera() -> impl Strategy<Value = PinholeCamera> {
    // Built around the checks (the fields are public): zero sizes and bad focal lengths too.
    let f = prop_oneof![1 => Just(0.0), 1 => Just(f64::NAN), 1 => Just(-5.0), 20 => 5.0f64..30.0];
    (prop_oneof![1 => Just(0usize), 20 => 1usize..48], 1usize..36, f, 0.2f64..0.8).prop_map(|(width, height, f, c)| {
        PinholeCamera {
            width,
            height,
            fx: f,
            fy: f,
            cx: c * width as f64,
            cy: c * height as f64,
            distortion: Distortion::none(),
        }
    })
}

/// A camera at `position` looking at the origin (`up` picks the roll).
fn looking_at_origin(position: Vec3, up: Vec3) -> Se3 {
    let z = -position.normalize();
    let x = z.cross(&up).try_normalize(1e-9).unwrap_or_else(|| z.cross(&Vec3::x()).normalize());
    let y = z.cross(&x);
    Se3::new(So3::from_matrix(&Mat3::from_columns(&[x, y, z])), position)
}

fn poses() -> impl Strategy<Value = Trajectory> {
    // Mostly cameras 3-5 m away looking at the meshes (around the origin), sometimes any pose;
    // sometimes none.
    let at = (prop::array::uniform3(-1.0f64..1.0), 3.0f64..5.0, prop::array::uniform3(-1.0f64..1.0)).prop_map(
        |(d, r, up)| {
            let d = Vec3::from(d).try_normalize(1e-6).unwrap_or_else(Vec3::z);
            looking_at_origin(d * r, Vec3::from(up))
        },
    );
    let any_pose = prop::array::uniform6(-3.0f64..3.0).prop_map(|x| Se3::exp(&Vec6::from(x)));
    let pose = prop_oneof![3 => at, 1 => any_pose];
    let count = prop_oneof![1 => Just(0usize), 10 => 1usize..4];
    count.prop_flat_map(move |n| prop::collection::vec(pose.clone(), n)).prop_map(|ps| {
        Trajectory::new(
            ps.into_iter().enumerate().map(|(i, p)| StampedPose { timestamp_s: i as f64, world_from_cam: p }).collect(),
        )
    })
}

/// A length in metres with a sensible range `good` (and the odd values of [`odd_f64`]).
fn length(good: std::ops::Range<f64>) -> impl Strategy<Value = f64> {
    prop_oneof![1 => odd_f64(), 1 => Just(f64::INFINITY), 8 => good]
}

fn options() -> impl Strategy<Value = ReconOptions> {
    let cull = (any::<bool>(), odd_f64(), length(2.0..10.0), length(0.3..3.0), any::<bool>()).prop_map(
        |(occlusion, tol, depth, edge, cull_gt)| CullOptions {
            occlusion,
            occlusion_tolerance_m: tol,
            max_depth_m: depth,
            cull_ground_truth: cull_gt,
            // Short edges on huge meshes are refused by a face count, before allocating.
            max_edge_m: edge,
        },
    );
    (any::<u64>(), samples(), odd_f64(), prop::option::of(cull))
        .prop_map(|(seed, samples, threshold_m, cull)| ReconOptions { seed, samples, threshold_m, cull })
}

/// The option fields an `InvalidOption` may name.
const FIELDS: [&str; 6] = ["samples", "threshold_m", "occlusion_tolerance_m", "max_depth_m", "max_edge_m", "cull"];

proptest! {
    #![proptest_config(config())]

    #[test]
    fn metrics_give_a_result_or_a_named_error(
        est in mesh(), gt in mesh(), cam in camera(), traj in poses(), opts in options(), mismatch in prop::bool::weighted(0.1)
    ) {
        let views = Views { camera: &cam, trajectory: &traj };
        // Cameras exactly when culling is asked for, but for a tenth of the cases.
        let with_views = opts.cull.is_some() != mismatch;
        match reconstruction_metrics(&est, &gt, with_views.then_some(&views), &opts) {
            Ok(r) => {
                prop_assert!(r.accuracy_cm.is_finite() && r.accuracy_cm >= 0.0, "{r:?}");
                prop_assert!(r.completion_cm.is_finite() && r.completion_cm >= 0.0, "{r:?}");
                for p in [r.completion_ratio_pct, r.precision_pct, r.recall_pct, r.f_score_pct] {
                    prop_assert!((0.0..=100.0).contains(&p), "{r:?}");
                }
                prop_assert!(r.samples == opts.samples && r.samples >= 1 && r.samples <= MAX_SAMPLES);
            }
            Err(EvalError::InvalidOption { field, message }) => {
                prop_assert!(FIELDS.contains(&field), "{field}: {message}");
            }
            Err(e) => prop_assert!(!e.to_string().is_empty()),
        }
    }

    #[test]
    fn render_depth_never_panics(m in mesh(), cam in camera(), traj in poses()) {
        for p in &traj.poses {
            let d = render_depth(&m, &cam, &p.world_from_cam);
            prop_assert_eq!((d.width(), d.height()), (cam.width, cam.height));
            prop_assert!(d.data().iter().all(|v| v.is_finite() && *v >= 0.0));
        }
    }
}
