//! rodyn's reconstruction metrics against trimesh 5.2.5, SciPy 1.17.1 and Open3D 0.20.0 on a
//! small mesh pair (a sphere on a floor slab; the estimate noisy, shifted, with its top cap
//! missing and a spurious blob). Inputs and what those libraries computed are golden data in
//! `golden/recon/` (made by `make_recon_golden.py`, its printed output in `output.txt`); this
//! test needs none of them. What equals what:
//! 1. `distances_to_mesh` = `trimesh.proximity.closest_point` distances, 2,000 fixed points;
//! 2. `point_metrics` on two fixed sets of 5,000 points = SciPy cKDTree's and Open3D's
//!    nearest-neighbour metrics (means to 1e-15 m, matched counts exactly), t = 5 cm and 1 cm;
//! 3. `reconstruction_metrics` (200,000 samples per surface, its own random numbers): its mean
//!    over 5 seeds = the mean of trimesh's and of Open3D's over 10 seeds, within 4 standard
//!    errors of the difference (accuracy 0.8503 cm vs 0.8477 / 0.8495 cm);
//! 4. `visible_faces` without occlusion = the same frustum test in NumPy, face for face (2,079
//!    of 2,177 kept); with occlusion = rodyn's rule (the four pixel centres around each vertex)
//!    applied in NumPy to depth images ray-cast by Open3D, face for face (967 kept); and
//!    against a ray cast through each vertex (trimesh), which rules silhouettes differently:
//!    24 faces differ (943 kept);
//! 5. `render_depth` = Open3D's RaycastingScene depth (160x120): the same pixels hit, depths to
//!    9.5e-7 m.
#![allow(clippy::unwrap_used)]

use rodyn_eval::{
    distances_to_mesh, point_metrics, reconstruction_metrics, render_depth, visible_faces, CullOptions, MeshRole,
    ReconOptions, Views,
};
use rodyn_geom::{Distortion, PinholeCamera};
use rodyn_io::{CameraConfig, PlyMesh, Trajectory};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Point-to-mesh distances: both in f64 from the same float32 inputs, by different formulas
/// (trimesh projects onto the plane, then the edges); measured max difference 1.1e-16 m.
const DISTANCE_TOL_M: f64 = 1e-12;
/// Means of the same nearest-neighbour distances summed in another order: 5,000 values below
/// 1.3 m, so the rounding is below 1e-15 m (measured 9.4e-17 m).
const MEAN_TOL_M: f64 = 1e-15;
/// The protocol with other random numbers: rodyn's mean over `RODYN_SEEDS` runs against the
/// reference's mean over 10, each with the reference's seed-to-seed std `s`; the difference has
/// std `s sqrt(1/10 + 1/RODYN_SEEDS)`, and 4 of those bound it (a 6e-5 false alarm rate).
const PROTOCOL_SIGMAS: f64 = 4.0;
const RODYN_SEEDS: u64 = 5;
/// Faces on which the pixel rule and a ray cast through each vertex may disagree: the rule
/// keeps vertices within a pixel of a silhouette (a neighbouring pixel shows what is behind),
/// and reads the depth half a pixel away from the vertex. Measured: 24 of 2,177.
const RAY_DISAGREEMENT_MAX: usize = 40;
/// Depth where both renderers hit: f32 rounding of depths below 3 m, and Open3D's float32
/// ray-triangle arithmetic. Measured: 9.5e-7 m.
const RENDER_DEPTH_TOL_M: f32 = 1e-5;

fn golden(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/recon").join(name)
}

fn lines(name: &str) -> Vec<String> {
    std::fs::read_to_string(golden(name))
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty() && !l.starts_with('#'))
        .map(str::to_string)
        .collect()
}

fn points(name: &str) -> Vec<[f64; 3]> {
    lines(name)
        .iter()
        .map(|l| {
            // float32 values with 9 significant digits: parsed as f32, they are the values NumPy used.
            let v: Vec<f64> = l.split_whitespace().map(|x| x.parse::<f32>().unwrap() as f64).collect();
            [v[0], v[1], v[2]]
        })
        .collect()
}

fn values() -> HashMap<String, f64> {
    lines("golden.txt")
        .iter()
        .map(|l| {
            let (k, v) = l.split_once(' ').unwrap();
            (k.to_string(), v.trim().parse().unwrap())
        })
        .collect()
}

fn mesh(name: &str) -> PlyMesh {
    PlyMesh::read(&golden(name)).unwrap()
}

#[test]
fn point_to_mesh_distances_equal_trimesh() {
    let gt = mesh("gt.ply");
    let queries = points("query_points.txt");
    let theirs: Vec<f64> = lines("query_distances_trimesh.txt").iter().map(|l| l.parse().unwrap()).collect();
    assert_eq!(queries.len(), 2000);
    let ours = distances_to_mesh(&queries, &gt, MeshRole::GroundTruth).unwrap();
    let worst = ours.iter().zip(&theirs).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    println!("{} point-to-mesh distances: largest difference from trimesh {worst:.2e} m", ours.len());
    assert!(worst < DISTANCE_TOL_M, "{worst}");
}

#[test]
fn point_set_metrics_equal_scipy_and_open3d() {
    let (est, gt) = (points("est_points.txt"), points("gt_points.txt"));
    let g = values();
    for t in [0.05, 0.01] {
        let m = point_metrics(&est, &gt, t).unwrap();
        for lib in ["scipy", "open3d"] {
            let v = |k: &str| g[&format!("fixed.{lib}.t{t}.{k}")];
            println!(
                "t = {t}, {lib}: accuracy {:.3e} m, completion {:.3e} m apart; precision {} vs {}, recall {} vs {}",
                (m.accuracy_m - v("accuracy_m")).abs(),
                (m.completion_m - v("completion_m")).abs(),
                m.precision,
                v("precision"),
                m.recall,
                v("recall")
            );
            assert!((m.accuracy_m - v("accuracy_m")).abs() < MEAN_TOL_M);
            assert!((m.completion_m - v("completion_m")).abs() < MEAN_TOL_M);
            // Counts of matched points over 5,000: equal counts give equal fractions.
            assert_eq!((m.precision * 5000.0).round(), (v("precision") * 5000.0).round());
            assert_eq!((m.recall * 5000.0).round(), (v("recall") * 5000.0).round());
            assert!((m.f_score - v("f_score")).abs() < 1e-15);
        }
    }
}

#[test]
fn the_protocol_agrees_with_trimesh_and_open3d_within_the_sampling_spread() {
    let (est, gt) = (mesh("est.ply"), mesh("gt.ply"));
    let g = values();
    let runs: Vec<_> = (0..RODYN_SEEDS)
        .map(|seed| reconstruction_metrics(&est, &gt, None, &ReconOptions { seed, ..Default::default() }).unwrap())
        .collect();
    let r0 = &runs[0];
    assert!((r0.gt_area_m2 - g["gt_area_m2"]).abs() < 1e-9 && (r0.est_area_m2 - g["est_area_m2"]).abs() < 1e-9);
    let ours: [(&str, Vec<f64>); 5] = [
        ("accuracy_m", runs.iter().map(|r| r.accuracy_cm / 100.0).collect()),
        ("completion_m", runs.iter().map(|r| r.completion_cm / 100.0).collect()),
        ("precision", runs.iter().map(|r| r.precision_pct / 100.0).collect()),
        ("recall", runs.iter().map(|r| r.completion_ratio_pct / 100.0).collect()),
        ("f_score", runs.iter().map(|r| r.f_score_pct / 100.0).collect()),
    ];
    for (k, vals) in &ours {
        let n = vals.len() as f64;
        let mean = vals.iter().sum::<f64>() / n;
        let std = (vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        for lib in ["trimesh", "open3d"] {
            let (their_mean, their_std) =
                (g[&format!("protocol.{lib}.mean.{k}")], g[&format!("protocol.{lib}.std.{k}")]);
            let bound = PROTOCOL_SIGMAS * their_std * (1.0 / 10.0 + 1.0 / n).sqrt();
            println!(
                "{k}: rodyn {mean:.7} (std {std:.2e}, {n} seeds), {lib} {their_mean:.7} (std {their_std:.2e}, 10 seeds): \
                 difference {:.2e}, bound {bound:.2e}",
                (mean - their_mean).abs()
            );
            assert!((mean - their_mean).abs() < bound, "{k} vs {lib}");
        }
    }
}

#[test]
fn culling_equals_numpy_frustum_and_open3d_depth_occlusion() {
    let est = mesh("est.ply");
    let camera = CameraConfig::read_toml(&golden("camera.toml")).unwrap().camera().unwrap();
    let trajectory = Trajectory::read_tum(golden("cameras.txt")).unwrap();
    let views = Views { camera: &camera, trajectory: &trajectory };
    let read_mask = |name: &str| lines(name).iter().map(|l| l == "1").collect::<Vec<bool>>();
    let frustum = CullOptions { occlusion: false, ..Default::default() };
    let ours = visible_faces(&est, &views, &frustum, MeshRole::Estimate).unwrap();
    let theirs = read_mask("cull_kept_frustum.txt");
    let kept = ours.iter().filter(|&&k| k).count();
    println!("frustum: rodyn keeps {kept}, NumPy {} of {} faces", theirs.iter().filter(|&&k| k).count(), ours.len());
    assert_eq!(ours, theirs);
    assert!(kept < est.faces.len(), "the cameras must cut something for this to test anything");
    let ours = visible_faces(&est, &views, &CullOptions::default(), MeshRole::Estimate).unwrap();
    let count = |m: &[bool]| m.iter().filter(|&&k| k).count();
    for file in ["cull_kept_o3d_depth.txt", "cull_kept_rays.txt"] {
        let theirs = read_mask(file);
        let differ = ours.iter().zip(&theirs).filter(|(a, b)| a != b).count();
        println!(
            "occlusion: rodyn keeps {}, {file} {} of {} faces; they differ on {differ}",
            count(&ours),
            count(&theirs),
            ours.len()
        );
        if file == "cull_kept_o3d_depth.txt" {
            // The same rule on another renderer's depth: the same faces.
            assert_eq!(ours, theirs);
        } else {
            assert!(differ <= RAY_DISAGREEMENT_MAX, "{file}: {differ}");
        }
    }
}

#[test]
fn render_depth_equals_open3d_ray_casting() {
    let est = mesh("est.ply");
    let camera = PinholeCamera::new(160, 120, 125.0, 125.0, 79.5, 59.5, Distortion::none()).unwrap();
    let pose = Trajectory::read_tum(golden("cameras.txt")).unwrap().poses[0].world_from_cam;
    let bytes = std::fs::read(golden("depth_cam0_160x120.f32")).unwrap();
    let theirs: Vec<f32> = bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    let ours = render_depth(&est, &camera, &pose);
    assert_eq!(theirs.len(), ours.data().len());
    let (mut both, mut worst, mut coverage_differs) = (0, 0.0f32, 0);
    for (a, b) in ours.data().iter().zip(&theirs) {
        match (*a > 0.0, *b > 0.0) {
            (true, true) => {
                both += 1;
                worst = worst.max((a - b).abs());
            }
            (false, false) => {}
            _ => coverage_differs += 1,
        }
    }
    println!("depth 160x120: {both} pixels hit by both, largest difference {worst:.2e} m; coverage differs on {coverage_differs}");
    assert!(worst < RENDER_DEPTH_TOL_M, "{worst}");
    // The same pixels: no pixel centre of this view lies on a silhouette edge within rounding.
    assert_eq!(coverage_differs, 0);
}
