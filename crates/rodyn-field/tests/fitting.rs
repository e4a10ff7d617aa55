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

use rodyn_field::scenes::SphereInBox;
use rodyn_field::*;
use rodyn_geom::{Se3, Vec6};

/// The acceptance bound on the rendered-depth error (held for the median).
const DEPTH_ERR_TARGET_M: f64 = 0.01;
/// Share of held-out rays allowed more than 5 cm off (silhouettes of the sphere).
const OUTLIER_SHARE_MAX: f64 = 0.03;

/// A field fitted to the sphere room: 400 iterations of 512 rays in `mode`, with what they cost.
struct Fitted {
    field: Field,
    engine: Engine,
    scene: SphereInBox,
    poses: Vec<Se3>,
    /// The training sampler (32 uniform + 11 around the depth, jittered).
    render: RenderConfig,
    loss: LossConfig,
    first_loss: f64,
    /// Field samples evaluated over the iterations (probe included) and of those, coloured.
    samples: usize,
    colour_samples: usize,
}

fn fit_sphere(mode: Mode) -> Fitted {
    let cfg = FieldConfig { log2_table_size: 16, finest_voxel_m: 0.02, seed: 1, ..Default::default() };
    let mut field = Field::new(cfg, SceneBox { min: [-1.1; 3], max: [1.1; 3] }).unwrap();
    let scene = SphereInBox::default();
    let poses = scene.cameras(8);
    let render =
        RenderConfig { n_uniform: 32, n_surface: 11, near_m: 0.05, far_m: 3.0, jitter: true, ..Default::default() };
    let loss = LossConfig::default();
    let mut engine = Engine::new(0);
    let mut adam = Adam::for_map(&field, 0.01);
    let (mut first_loss, mut samples, mut colour_samples) = (None, 0, 0);
    for it in 0..ITERATIONS {
        let batch = scene.rays(512, 1000 + it, &poses);
        let r = RenderConfig { seed: it, ..render.clone() };
        let s = engine.run(&field, &batch, &r, &loss, mode).unwrap();
        first_loss.get_or_insert(s.loss.total);
        samples += s.samples + s.probe_samples;
        colour_samples += s.colour_samples;
        adam.step(field.params_mut(), &engine.grad).unwrap();
    }
    let first_loss = first_loss.unwrap();
    Fitted { field, engine, scene, poses, render, loss, first_loss, samples, colour_samples }
}

/// Fitting iterations of [`fit_sphere`].
const ITERATIONS: u64 = 400;

impl Fitted {
    /// Rendered-depth error on `test`'s rays with sampler `eval`: median, mean, share > 5 cm.
    fn depth_errors(&mut self, test: &RayBatch, eval: &RenderConfig) -> (f64, f64, f64) {
        self.engine.run(&self.field, test, eval, &self.loss, Mode::Render).unwrap();
        let mut errs: Vec<f64> = self
            .engine
            .renders
            .iter()
            .zip(&test.rays)
            .map(|(r, ray)| (r[3] as f64 - ray.depth_m as f64).abs())
            .collect();
        errs.sort_by(f64::total_cmp);
        let mean = errs.iter().sum::<f64>() / errs.len() as f64;
        let outliers = errs.iter().filter(|&&e| e > 0.05).count() as f64 / errs.len() as f64;
        (errs[errs.len() / 2], mean, outliers)
    }

    /// The dense sampler (480 uniform samples, none placed by the known depth).
    fn dense(&self) -> RenderConfig {
        RenderConfig { jitter: false, n_uniform: 480, n_surface: 0, ..self.render.clone() }
    }
}

#[test]
fn field_fits_a_sphere_in_a_box() {
    let mut f = fit_sphere(Mode::Map);
    let test = f.scene.rays(600, 7, &f.poses);
    let (median, mean, outliers) = f.depth_errors(&test, &f.dense());
    let eval = RenderConfig { jitter: false, ..f.render.clone() };
    let (median_t, mean_t, outliers_t) = f.depth_errors(&test, &eval);
    eprintln!(
        "fitting: first loss {}; depth error, dense sampler: median {median:.5} m, mean {mean:.4} m, {:.1}% > 5 cm; \
         training sampler: median {median_t:.5} m, mean {mean_t:.4} m, {:.1}% > 5 cm",
        f.first_loss,
        100.0 * outliers,
        100.0 * outliers_t
    );
    assert!(
        mean < DEPTH_ERR_TARGET_M && median < DEPTH_ERR_TARGET_M,
        "dense sampler: median {median} m, mean {mean} m"
    );
    assert!(outliers < OUTLIER_SHARE_MAX, "{outliers} of rays > 5 cm off");
    assert!(median_t < DEPTH_ERR_TARGET_M, "training sampler: median {median_t} m (mean {mean_t} m)");
    // The pose gradient at the true poses is small compared with a perturbed pose's. Rendered
    // as tracking does (every sample jittered, a new draw per iteration: with the narrow bell a
    // fixed comb renders ~18% of rays one sample early, see above), averaged over 8 draws.
    let mut moved = test.clone();
    moved.world_from_cam[0] = Se3::exp(&Vec6::new(0.02, 0.0, 0.0, 0.0, 0.0, 0.0)) * moved.world_from_cam[0];
    let mut mean_grad = |batch: &RayBatch| {
        let mut g = [0.0f64; 6];
        for seed in 0..8 {
            let r = RenderConfig { jitter: true, seed: 500 + seed, ..eval.clone() };
            f.engine.run(&f.field, batch, &r, &f.loss, Mode::Track).unwrap();
            for (a, b) in g.iter_mut().zip(f.engine.pose_grad[0]) {
                *a += b / 8.0;
            }
        }
        g
    };
    let (g_true, g_moved) = (mean_grad(&test), mean_grad(&moved));
    // Moving +2 cm along x: the gradient pushes back (positive d/drho_x).
    assert!(g_moved[0] > 0.0 && g_moved[0].abs() > 3.0 * g_true[0].abs(), "{g_true:?} vs {g_moved:?}");
}

/// Fit mode (the SDF terms alone, nothing rendered) learns the same geometry: rendered depth on
/// held-out rays (dense sampler) within 1 cm after as many iterations as the Map fit above, for
/// fewer field evaluations (no probe, no colour, rays stop at `D + tr` from the start).
#[test]
fn fit_mode_learns_the_geometry() {
    let mut f = fit_sphere(Mode::Fit);
    let per_ray = f.samples as f64 / (ITERATIONS * 512) as f64;
    assert!(f.colour_samples == 0 && per_ray < 0.75 * f.render.samples_per_ray() as f64, "{per_ray} samples per ray");
    let test = f.scene.rays(600, 7, &f.poses);
    let (median, mean, outliers) = f.depth_errors(&test, &f.dense());
    eprintln!("fit mode: {per_ray:.1} samples per ray; dense depth error median {median:.5} m, mean {mean:.4} m");
    assert!(median < DEPTH_ERR_TARGET_M && mean < DEPTH_ERR_TARGET_M, "median {median} m, mean {mean} m");
    assert!(outliers < OUTLIER_SHARE_MAX, "{outliers} of rays > 5 cm off");
}
