//! `cargo bench -p rodyn-eval [-- --iters N]`: milliseconds of the reconstruction metrics on a
//! room-sized workload, median of N runs (default 5):
//! - the mesh: the inside of a 6 x 9 x 3 m box tiled with 3 cm squares (two triangles each,
//!   like a marching-cubes mesh at 3 cm voxels): 198 m^2, 440,000 faces; the estimate is a copy
//!   with every vertex moved by up to 1 cm;
//! - `sample`: 200,000 area-weighted points on one mesh;
//! - `tree`: the k-d tree over 200,000 points;
//! - `nearest both ways`: 200,000 + 200,000 queries (the metrics' search), on all threads and
//!   on one; `half far`: the same with every other ground-truth point moved 1-7 m out of the
//!   room (what an unseen part of a ground truth costs);
//! - `metrics`: `reconstruction_metrics` without culling (both samplings, trees, searches);
//! - `render_depth`: one 640x480 depth image of the mesh from the middle of the room;
//! - `cull`: frustum + occlusion culling of the mesh by 30 cameras (30 depth images).

use rodyn_eval::{
    cull_mesh, point_metrics, reconstruction_metrics, render_depth, sample_surface, triangles, CullOptions, KdTree,
    MeshRole, ReconOptions, SplitMix64, Views,
};
use rodyn_geom::{Distortion, PinholeCamera, Se3, Vec3, Vec6};
use rodyn_io::{PlyMesh, StampedPose, Trajectory};
use std::time::Instant;

const SAMPLES: usize = 200_000;
const CELL_M: f64 = 0.03;

/// A grid of squares `origin + i u + j v` (`u`, `v` of length `CELL_M`), `n_u x n_v` cells.
fn add_grid(m: &mut PlyMesh, origin: Vec3, u: Vec3, v: Vec3, n_u: usize, n_v: usize) {
    let off = m.vertices.len() as u32;
    for j in 0..=n_v {
        for i in 0..=n_u {
            let p = origin + u * i as f64 + v * j as f64;
            m.vertices.push([p.x as f32, p.y as f32, p.z as f32]);
        }
    }
    let id = |i: usize, j: usize| off + (j * (n_u + 1) + i) as u32;
    for j in 0..n_v {
        for i in 0..n_u {
            m.faces.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
            m.faces.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
}

fn room() -> PlyMesh {
    let (nx, ny, nz) = (200, 300, 100);
    let (x, y, z) = (Vec3::x() * CELL_M, Vec3::y() * CELL_M, Vec3::z() * CELL_M);
    let top = Vec3::new(6.0, 9.0, 3.0);
    let mut m = PlyMesh::default();
    add_grid(&mut m, Vec3::zeros(), x, y, nx, ny);
    add_grid(&mut m, Vec3::new(0.0, 0.0, top.z), x, y, nx, ny);
    add_grid(&mut m, Vec3::zeros(), x, z, nx, nz);
    add_grid(&mut m, Vec3::new(0.0, top.y, 0.0), x, z, nx, nz);
    add_grid(&mut m, Vec3::zeros(), y, z, ny, nz);
    add_grid(&mut m, Vec3::new(top.x, 0.0, 0.0), y, z, ny, nz);
    m
}

fn jittered(m: &PlyMesh) -> PlyMesh {
    let mut rng = SplitMix64::new(5);
    let mut out = m.clone();
    for v in &mut out.vertices {
        for c in v.iter_mut() {
            *c += ((rng.uniform() * 2.0 - 1.0) * 0.01) as f32;
        }
    }
    out
}

/// Median milliseconds of `iters` runs of `f`.
fn time_ms<T>(iters: usize, mut f: impl FnMut() -> T) -> f64 {
    let mut ms: Vec<f64> = (0..iters)
        .map(|_| {
            let t = Instant::now();
            std::hint::black_box(f());
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    ms.sort_by(f64::total_cmp);
    ms[ms.len() / 2]
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let iters = args
        .iter()
        .position(|a| a == "--iters")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(5usize)
        .max(1);
    let gt = room();
    let est = jittered(&gt);
    let tris = triangles(&est, MeshRole::Estimate).unwrap_or_default();
    println!(
        "room: {} faces, {} vertices; {SAMPLES} samples; {} threads; median of {iters}",
        gt.faces.len(),
        gt.vertices.len(),
        rayon::current_num_threads()
    );
    let Ok((points, _)) = sample_surface(&tris, SAMPLES, 1, MeshRole::Estimate) else { return };
    let Ok((others, _)) = sample_surface(&tris, SAMPLES, 2, MeshRole::Estimate) else { return };
    println!("  sample               {:8.1} ms", time_ms(iters, || sample_surface(&tris, SAMPLES, 1, MeshRole::Mesh)));
    println!("  tree                 {:8.1} ms", time_ms(iters, || KdTree::new(&points, "points")));
    println!("  nearest both ways    {:8.1} ms", time_ms(iters, || point_metrics(&points, &others, 0.05)));
    // Half the ground truth 1-2 m from the estimate (an unseen part of a room): far queries.
    let far: Vec<[f64; 3]> =
        others.iter().enumerate().map(|(i, p)| if i % 2 == 0 { *p } else { [p[0] + 7.0, p[1], p[2] + 0.5] }).collect();
    println!("  nearest, half far    {:8.1} ms", time_ms(iters, || point_metrics(&points, &far, 0.05)));
    if let Ok(one) = rayon::ThreadPoolBuilder::new().num_threads(1).build() {
        let ms = one.install(|| time_ms(iters, || point_metrics(&points, &others, 0.05)));
        println!("    (one thread)       {ms:8.1} ms");
    }
    let opts = ReconOptions::default();
    println!("  metrics              {:8.1} ms", time_ms(iters, || reconstruction_metrics(&est, &gt, None, &opts)));
    let camera = PinholeCamera::new(640, 480, 535.4, 539.2, 320.1, 247.6, Distortion::none());
    let Ok(camera) = camera else { return };
    // Cameras in the middle of the room at 1.5 m, looking sideways and turning (z of the camera
    // along the room's +x, then rotating about the vertical).
    let poses: Vec<StampedPose> = (0..30)
        .map(|k| {
            let look_x = Se3::exp(&Vec6::new(0.0, 0.0, 0.0, -std::f64::consts::FRAC_PI_2, 0.0, 0.0))
                * Se3::exp(&Vec6::new(0.0, 0.0, 0.0, 0.0, std::f64::consts::FRAC_PI_2, 0.0));
            let turn = Se3::exp(&Vec6::new(3.0, 4.5, 1.5, 0.0, 0.0, 0.05 * k as f64));
            StampedPose { timestamp_s: k as f64, world_from_cam: turn * look_x }
        })
        .collect();
    println!(
        "  render_depth         {:8.1} ms",
        time_ms(iters, || render_depth(&est, &camera, &poses[0].world_from_cam))
    );
    let trajectory = Trajectory::new(poses);
    let views = Views { camera: &camera, trajectory: &trajectory };
    let cull = CullOptions::default();
    match cull_mesh(&est, &views, &cull, MeshRole::Estimate) {
        Ok(c) => println!(
            "  cull (30 cameras)    {:8.1} ms, keeps {} of {} faces",
            time_ms(iters, || cull_mesh(&est, &views, &cull, MeshRole::Estimate)),
            c.faces.len(),
            est.faces.len()
        ),
        Err(e) => println!("  cull: {e}"),
    }
}
