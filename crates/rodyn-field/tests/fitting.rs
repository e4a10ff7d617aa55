//! Optimising a field on rays of a known analytic scene (a sphere in a box room) converges:
//! rendered depth on held-out rays within 1 cm.
//!
//! The depth is measured with a dense sampler (480 uniform samples, 6 mm apart, none placed by
//! the known depth). With the training sampler (32 uniform + 11 around the known depth, 5 cm
//! apart) the weight bell `sigmoid(k s) sigmoid(-k s)`, k = 1/tr, is only ~+-4 mm wide: a ray
//! renders well only if some sample falls within a few mm of its zero crossing, and ~18% of rays
//! render one sample spacing early even though the field's surface is right (measured: with the
//! dense sampler the same field has mean error 3 mm and 0.8% of rays > 5 cm). That sampler is
//! still checked, on the median.
#![allow(clippy::unwrap_used)]

use rodyn_field::*;
use rodyn_geom::{Se3, So3, Vec3, Vec6};

/// The acceptance bound on the rendered-depth error (held for the median).
const DEPTH_ERR_TARGET_M: f64 = 0.01;
/// Share of held-out rays allowed more than 5 cm off (silhouettes of the sphere).
const OUTLIER_SHARE_MAX: f64 = 0.03;

const ROOM: f64 = 1.0;
const SPHERE_C: [f64; 3] = [0.1, 0.05, 0.45];
const SPHERE_R: f64 = 0.3;

/// Distance along the (unit-z-scaled) ray to the first surface, and the colour there.
fn cast(o: &Vec3, d: &Vec3) -> (f64, [f32; 3]) {
    let mut t = f64::INFINITY;
    for k in 0..3 {
        if d[k].abs() > 1e-12 {
            let tk = if d[k] > 0.0 { (ROOM - o[k]) / d[k] } else { (-ROOM - o[k]) / d[k] };
            t = t.min(tk);
        }
    }
    let c = Vec3::from(SPHERE_C);
    let oc = o - c;
    let (a, b, cc) = (d.dot(d), 2.0 * oc.dot(d), oc.dot(&oc) - SPHERE_R * SPHERE_R);
    let disc = b * b - 4.0 * a * cc;
    let mut on_sphere = false;
    if disc > 0.0 {
        let ts = (-b - disc.sqrt()) / (2.0 * a);
        if ts > 0.0 && ts < t {
            t = ts;
            on_sphere = true;
        }
    }
    let p = o + d * t;
    let tint = if on_sphere { [0.9, 0.3, 0.2] } else { [0.3, 0.6, 0.8] };
    let shade = 0.6 + 0.3 * (p.x * 9.0).sin() * (p.y * 7.0 + p.z * 5.0).cos();
    (t, tint.map(|v| (v * shade) as f32))
}

fn cameras() -> Vec<Se3> {
    (0..8)
        .map(|k| {
            let a = k as f64 * std::f64::consts::TAU / 8.0;
            let pos = Vec3::new(0.5 * a.cos(), 0.2 * (2.0 * a).sin(), -0.5 + 0.2 * a.sin());
            let f = (Vec3::from(SPHERE_C) - pos).normalize();
            let x = f.cross(&Vec3::new(0.0, 1.0, 0.0)).normalize();
            let y = f.cross(&x);
            Se3::new(So3::from_matrix(&rodyn_geom::Mat3::from_columns(&[x, y, f])), pos)
        })
        .collect()
}

fn rays(n: usize, seed: u64, poses: &[Se3]) -> RayBatch {
    let mut rng = SplitMix64::new(seed, 3);
    let rays = (0..n)
        .map(|i| {
            let pose = i % poses.len();
            let dir_cam = [(rng.uniform() - 0.5) * 1.2, (rng.uniform() - 0.5) * 0.9, 1.0];
            let d = poses[pose].transform_vector(&Vec3::from(dir_cam));
            let (t, rgb) = cast(&poses[pose].translation, &d);
            Ray { dir_cam: dir_cam.map(|v| v as f32), pose: pose as u32, rgb, depth_m: t as f32, weight: 1.0 }
        })
        .collect();
    RayBatch { rays, world_from_cam: poses.to_vec() }
}

#[test]
fn field_fits_a_sphere_in_a_box() {
    let cfg = FieldConfig { log2_table_size: 16, finest_voxel_m: 0.02, seed: 1, ..Default::default() };
    let mut field = Field::new(cfg, SceneBox { min: [-1.1; 3], max: [1.1; 3] }).unwrap();
    let poses = cameras();
    let render =
        RenderConfig { n_uniform: 32, n_surface: 11, near_m: 0.05, far_m: 3.0, jitter: true, ..Default::default() };
    let loss = LossConfig::default();
    let mut engine = Engine::new(0);
    let n = field.params.len();
    let mut adam = Adam::new(
        n,
        vec![
            AdamGroup { range: field.layout.grid.clone(), lr: 0.01, eps: 1e-15 },
            AdamGroup { range: field.layout.decoders(), lr: 0.01, eps: 1e-8 },
        ],
        0.9,
        0.99,
    );
    let mut first = None;
    for it in 0..400u64 {
        let batch = rays(512, 1000 + it, &poses);
        let r = RenderConfig { seed: it, ..render.clone() };
        let s = engine.run(&field, &batch, &r, &loss, Mode::Map).unwrap();
        first.get_or_insert(s.loss.total);
        adam.step(&mut field.params, &engine.grad);
    }
    let test = rays(600, 7, &poses);
    let depth_errors = |engine: &mut Engine, eval: &RenderConfig| {
        engine.run(&field, &test, eval, &loss, Mode::Render).unwrap();
        let errs: Vec<f64> =
            engine.renders.iter().zip(&test.rays).map(|(r, ray)| (r[3] as f64 - ray.depth_m as f64).abs()).collect();
        let mean = errs.iter().sum::<f64>() / errs.len() as f64;
        let mut sorted = errs.clone();
        sorted.sort_by(f64::total_cmp);
        let outliers = errs.iter().filter(|&&e| e > 0.05).count() as f64 / errs.len() as f64;
        (sorted[sorted.len() / 2], mean, outliers)
    };
    let dense = RenderConfig { jitter: false, n_uniform: 480, n_surface: 0, ..render.clone() };
    let (median, mean, outliers) = depth_errors(&mut engine, &dense);
    let eval = RenderConfig { jitter: false, ..render };
    let (median_t, mean_t, outliers_t) = depth_errors(&mut engine, &eval);
    eprintln!(
        "fitting: first loss {first:?}; depth error, dense sampler: median {median:.5} m, mean {mean:.4} m, {:.1}% > 5 cm; \
         training sampler: median {median_t:.5} m, mean {mean_t:.4} m, {:.1}% > 5 cm",
        100.0 * outliers,
        100.0 * outliers_t
    );
    assert!(
        mean < DEPTH_ERR_TARGET_M && median < DEPTH_ERR_TARGET_M,
        "dense sampler: median {median} m, mean {mean} m"
    );
    assert!(outliers < OUTLIER_SHARE_MAX, "{outliers} of rays > 5 cm off");
    assert!(median_t < DEPTH_ERR_TARGET_M, "training sampler: median {median_t} m (mean {mean_t} m)");
    // The pose gradient at the true poses is small compared with a perturbed pose's.
    let mut moved = test.clone();
    moved.world_from_cam[0] = Se3::exp(&Vec6::new(0.02, 0.0, 0.0, 0.0, 0.0, 0.0)) * moved.world_from_cam[0];
    let g_true = {
        engine.run(&field, &test, &eval, &loss, Mode::Track).unwrap();
        engine.pose_grad[0]
    };
    engine.run(&field, &moved, &eval, &loss, Mode::Track).unwrap();
    let g_moved = engine.pose_grad[0];
    // Moving +2 cm along x: the gradient pushes back (positive d/drho_x).
    assert!(g_moved[0] > 0.0 && g_moved[0].abs() > 3.0 * g_true[0].abs(), "{g_true:?} vs {g_moved:?}");
}
