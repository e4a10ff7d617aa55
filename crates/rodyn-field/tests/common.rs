//! Shared test scenes for the field tests.
#![allow(dead_code, clippy::unwrap_used)]

use rodyn_field::*;
use rodyn_geom::{Se3, Vec6};

/// A small field (2^10 entries per level) over a 2 m box, with table values large enough
/// (uniform +-0.5) that the grid shapes the output.
pub fn test_field(seed: u64) -> Field {
    let cfg = FieldConfig { log2_table_size: 10, finest_voxel_m: 0.04, seed, ..Default::default() };
    let mut f = Field::new(cfg, SceneBox { min: [-1.0, -1.0, -1.0], max: [1.0, 1.0, 1.0] }).unwrap();
    let mut rng = SplitMix64::new(seed, 99);
    let grid = f.layout().grid.clone();
    for p in &mut f.params_mut()[grid] {
        *p = (rng.uniform() as f32 - 0.5) * 1.0;
    }
    f
}

/// Rays from `n_poses` cameras near (0, 0, -0.9) looking along +z into the box, with varied
/// depths (some without depth) and colours.
pub fn test_batch(n_rays: usize, n_poses: usize, seed: u64) -> RayBatch {
    let mut rng = SplitMix64::new(seed, 7);
    let world_from_cam = (0..n_poses)
        .map(|k| {
            let xi = Vec6::new(0.1 * k as f64, -0.05, -0.9 + 0.05 * k as f64, 0.05, -0.1 * k as f64, 0.02);
            Se3::exp(&xi)
        })
        .collect();
    let rays = (0..n_rays)
        .map(|i| {
            let u = rng.uniform() as f32 - 0.5;
            let v = rng.uniform() as f32 - 0.5;
            let depth_m = if i % 5 == 4 { 0.0 } else { 0.6 + rng.uniform() as f32 };
            Ray {
                dir_cam: [0.6 * u, 0.6 * v, 1.0],
                pose: (i % n_poses) as u32,
                rgb: [rng.uniform() as f32, rng.uniform() as f32, rng.uniform() as f32],
                depth_m,
                weight: if i % 7 == 6 { 0.5 } else { 1.0 },
            }
        })
        .collect();
    RayBatch { rays, world_from_cam }
}

/// Fewer samples for the finite-difference tests.
pub fn small_render() -> RenderConfig {
    RenderConfig { n_uniform: 16, n_surface: 7, near_m: 0.1, far_m: 1.9, ..Default::default() }
}
