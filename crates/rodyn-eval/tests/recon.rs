//! Reconstruction metrics and culling on meshes with known answers, and bad input.
//!
//! Each test prints what it measured (`cargo test -p rodyn-eval --test recon -- --nocapture`).
#![allow(clippy::unwrap_used)]

use rodyn_eval::{
    cull_mesh, distances_to_mesh, reconstruction_metrics, triangle_area, triangles, visible_faces, CullOptions,
    EvalError, MeshRole, ReconOptions, ReconResult, Views, MAX_SAMPLES, NEAR_PLANE_M,
};
use rodyn_geom::{Distortion, Mat3, PinholeCamera, Se3, So3, Vec3};
use rodyn_io::{PlyMesh, StampedPose, Trajectory};

/// Samples per surface in these tests: the protocol's count.
const N: usize = 200_000;

/// Relative tolerance on "accuracy of a mesh against itself = 0.5 sqrt(A / N)": that is the
/// mean nearest-neighbour distance of a plane Poisson process. Measured on a unit cube within
/// 0.2% (its edges barely matter: a point near one has neighbours on both faces), on a square
/// +1.2% (its border does: neighbours on one side only); 5% leaves room for other seeds.
const SELF_RESOLUTION_REL_TOL: f64 = 0.05;

/// Tolerance on a fraction of sampled points (percent): binomial noise at N = 200,000 is at
/// most 0.11% (std), the sampling resolution at a threshold's boundary moves it by ~0.1%.
const FRACTION_TOL_PCT: f64 = 0.5;

/// Monte-Carlo tolerance on a mean exact point-to-surface distance (cm) over 20,000 points
/// whose distances have a std below 0.9 cm: 5 standard errors is 0.032 cm.
const MC_MEAN_TOL_CM: f64 = 0.035;

fn mesh(vertices: Vec<[f32; 3]>, faces: Vec<[u32; 3]>) -> PlyMesh {
    PlyMesh { vertices, faces, ..Default::default() }
}

/// The axis-aligned box `[lo, hi]`, 12 triangles.
fn cuboid(lo: [f32; 3], hi: [f32; 3]) -> PlyMesh {
    let v = (0..8).map(|i| [0, 1, 2].map(|k| if i >> k & 1 == 1 { hi[k] } else { lo[k] })).collect();
    let quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
    let faces = quads.iter().flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect();
    mesh(v, faces)
}

/// A planar grid `origin + i/n_u * u + j/n_v * v`, two triangles per cell.
fn quad_grid(origin: Vec3, u: Vec3, v: Vec3, n_u: usize, n_v: usize) -> PlyMesh {
    let mut m = PlyMesh::default();
    for j in 0..=n_v {
        for i in 0..=n_u {
            let p = origin + u * (i as f64 / n_u as f64) + v * (j as f64 / n_v as f64);
            m.vertices.push([p.x as f32, p.y as f32, p.z as f32]);
        }
    }
    let id = |i: usize, j: usize| (j * (n_u + 1) + i) as u32;
    for j in 0..n_v {
        for i in 0..n_u {
            m.faces.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
            m.faces.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    m
}

fn merged(parts: &[PlyMesh]) -> PlyMesh {
    let mut m = PlyMesh::default();
    for p in parts {
        let off = m.vertices.len() as u32;
        m.vertices.extend(&p.vertices);
        m.faces.extend(p.faces.iter().map(|f| f.map(|i| i + off)));
    }
    m
}

fn area(m: &PlyMesh, keep: &[bool]) -> f64 {
    triangles(m, MeshRole::Mesh).unwrap().iter().zip(keep).filter(|(_, &k)| k).map(|(t, _)| triangle_area(t)).sum()
}

fn metrics(est: &PlyMesh, gt: &PlyMesh, threshold_m: f64) -> ReconResult {
    let opts = ReconOptions { samples: N, threshold_m, ..Default::default() };
    let r = reconstruction_metrics(est, gt, None, &opts).unwrap();
    println!(
        "accuracy {:.4} cm, completion {:.4} cm, ratio {:.3}%, precision {:.3}%, recall {:.3}%, F {:.3}% (t = {} m)",
        r.accuracy_cm,
        r.completion_cm,
        r.completion_ratio_pct,
        r.precision_pct,
        r.recall_pct,
        r.f_score_pct,
        threshold_m
    );
    r
}

/// 640x480, f = 500 px, principal point at the centre.
fn camera() -> PinholeCamera {
    PinholeCamera::new(640, 480, 500.0, 500.0, 319.5, 239.5, Distortion::none()).unwrap()
}

/// A camera at `position` looking along world +x, world +z up (camera x = -y_world, camera
/// y = -z_world, camera z = +x_world).
fn looking_along_x(position: Vec3) -> Se3 {
    let r = Mat3::from_columns(&[Vec3::new(0.0, -1.0, 0.0), Vec3::new(0.0, 0.0, -1.0), Vec3::new(1.0, 0.0, 0.0)]);
    Se3::new(So3::from_matrix(&r), position)
}

fn trajectory(poses: &[Se3]) -> Trajectory {
    Trajectory::new(
        poses.iter().enumerate().map(|(i, p)| StampedPose { timestamp_s: i as f64, world_from_cam: *p }).collect(),
    )
}

/// A wall `x = x0`, centred on (y, z) = (cy, cz), `size` metres square, `n x n` cells.
fn wall(x0: f64, cy: f64, cz: f64, size: f64, n: usize) -> PlyMesh {
    let h = size / 2.0;
    quad_grid(Vec3::new(x0, cy - h, cz - h), Vec3::new(0.0, size, 0.0), Vec3::new(0.0, 0.0, size), n, n)
}

#[test]
fn a_mesh_against_itself_is_zero_within_the_sampling_resolution() {
    let cube = cuboid([0.0; 3], [1.0; 3]);
    let r = metrics(&cube, &cube, 0.05);
    // Two independent samplings of 6 m^2 with N points: 0.5 sqrt(6 / N) = 0.274 cm apart.
    let resolution_cm = 100.0 * 0.5 * (6.0 / N as f64).sqrt();
    for (name, v) in [("accuracy", r.accuracy_cm), ("completion", r.completion_cm)] {
        println!("{name} {v:.4} cm, resolution {resolution_cm:.4} cm, ratio {:.4}", v / resolution_cm);
        assert!((v / resolution_cm - 1.0).abs() < SELF_RESOLUTION_REL_TOL, "{name} {v}");
    }
    assert_eq!((r.completion_ratio_pct, r.precision_pct, r.f_score_pct), (100.0, 100.0, 100.0));
    assert!((r.est_area_m2 - 6.0).abs() < 1e-12 && r.samples == N && r.cameras == 0);
    // Deterministic: the same seed gives the same figures, another seed others.
    let opts = ReconOptions { samples: 10_000, seed: 7, ..Default::default() };
    let a = reconstruction_metrics(&cube, &cube, None, &opts).unwrap();
    assert_eq!(a, reconstruction_metrics(&cube, &cube, None, &opts).unwrap());
    let b = reconstruction_metrics(&cube, &cube, None, &ReconOptions { seed: 8, ..opts }).unwrap();
    assert_ne!(a.accuracy_cm, b.accuracy_cm);
    // ... whatever the thread count (the searches run in parallel, the sums in order).
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    assert_eq!(a, one.install(|| reconstruction_metrics(&cube, &cube, None, &opts).unwrap()));
}

#[test]
fn a_cube_shifted_by_2_cm_has_the_analytic_distances() {
    let a: f64 = 0.02;
    let gt = cuboid([0.0; 3], [1.0; 3]);
    let est = cuboid([a as f32, 0.0, 0.0], [1.0 + a as f32, 1.0, 1.0]);
    // Exact mean distance from the estimate's surface to the ground truth's, per face of area 1:
    // +x face (outside): a; -x face (inside): min(a, distance to the face's border), mean
    // (1 - (1 - 2a)^3) / 6; each side face: x - 1 on its strip x in (1, 1 + a], mean a^2 / 2.
    // By symmetry the completion is the same.
    let exact_cm = 100.0 * (a + (1.0 - (1.0 - 2.0 * a).powi(3)) / 6.0 + 4.0 * a * a / 2.0) / 6.0;
    let r = metrics(&est, &gt, 0.05);
    // The sampled distances are at least the exact ones (the samples lie on the surfaces) and at
    // most that plus the sampling resolution of the ground truth (0.5 sqrt(6 / N) = 0.274 cm).
    let resolution_cm = 100.0 * 0.5 * (6.0 / N as f64).sqrt();
    println!("exact {exact_cm:.4} cm, resolution {resolution_cm:.4} cm");
    for v in [r.accuracy_cm, r.completion_cm] {
        assert!(v > exact_cm && v < exact_cm + resolution_cm, "{v}");
    }
    assert_eq!(r.completion_ratio_pct, 100.0);
    // The exact distances of a subset of the sampled points, through the brute-force
    // point-to-mesh distance: the Monte-Carlo mean of the analytic value.
    let pts = sample_points(&est, 20_000, 3);
    let d = distances_to_mesh(&pts, &gt, MeshRole::GroundTruth).unwrap();
    let mean_cm = 100.0 * d.iter().sum::<f64>() / d.len() as f64;
    println!("exact distances of 20,000 estimated points: mean {mean_cm:.4} cm");
    assert!((mean_cm - exact_cm).abs() < MC_MEAN_TOL_CM, "{mean_cm} vs {exact_cm}");
    // At a 1 cm threshold: side faces are within it except their strip x in (1.01, 1.02]
    // (99% of each), the inner -x face only within 1 cm of its border (1 - 0.98^2), the outer
    // +x face nowhere.
    let t = 0.01;
    let expected_pct = 100.0 * (4.0 * (1.0 - (a - t)) + (1.0 - (1.0 - 2.0 * t).powi(2))) / 6.0;
    let r = metrics(&est, &gt, t);
    println!("precision at 1 cm: expected {expected_pct:.3}%");
    assert!((r.precision_pct - expected_pct).abs() < FRACTION_TOL_PCT, "{}", r.precision_pct);
    assert!((r.recall_pct - expected_pct).abs() < FRACTION_TOL_PCT, "{}", r.recall_pct);
}

/// Points sampled on a mesh, as the metrics do (for the exact-distance check).
fn sample_points(m: &PlyMesh, n: usize, seed: u64) -> Vec<[f64; 3]> {
    rodyn_eval::sample_surface(&triangles(m, MeshRole::Mesh).unwrap(), n, seed, MeshRole::Mesh).unwrap().0
}

#[test]
fn a_plane_missing_half_is_half_complete() {
    // Ground truth: a 4 m x 4 m square; estimate: its half x < 2 m.
    let gt = quad_grid(Vec3::zeros(), Vec3::new(4.0, 0.0, 0.0), Vec3::new(0.0, 4.0, 0.0), 4, 4);
    let est = quad_grid(Vec3::zeros(), Vec3::new(2.0, 0.0, 0.0), Vec3::new(0.0, 4.0, 0.0), 2, 4);
    let r = metrics(&est, &gt, 0.05);
    // Ground-truth points within 5 cm of the estimate: x < 2.05 m, 51.25%.
    let expected_pct = 100.0 * 2.05 / 4.0;
    assert!((r.completion_ratio_pct - expected_pct).abs() < FRACTION_TOL_PCT, "{}", r.completion_ratio_pct);
    assert_eq!(r.completion_ratio_pct, r.recall_pct);
    assert_eq!(r.precision_pct, 100.0);
    let f = 2.0 * expected_pct / (100.0 + expected_pct) * 100.0;
    assert!((r.f_score_pct - f).abs() < FRACTION_TOL_PCT, "{} vs {f}", r.f_score_pct);
    // Completion: half the points at ~0, the other half at x - 2 (mean 1 m): 50 cm, plus the
    // resolution on the covered half (under 0.2 cm).
    assert!(r.completion_cm > 49.5 && r.completion_cm < 50.5, "{}", r.completion_cm);
    // Accuracy: only the resolution of the ground truth's sampling, 0.5 sqrt(16 / N) = 0.45 cm.
    let resolution_cm = 100.0 * 0.5 * (16.0 / N as f64).sqrt();
    assert!((r.accuracy_cm / resolution_cm - 1.0).abs() < SELF_RESOLUTION_REL_TOL, "{}", r.accuracy_cm);
}

#[test]
fn a_camera_that_sees_part_of_a_wall_keeps_exactly_the_faces_whose_corners_it_sees() {
    // A 8 m wall of 4 cm cells 2 m in front of the camera: the image covers 2.56 m x 1.92 m.
    let position = Vec3::new(1.0, 2.0, 0.5);
    let w = wall(3.0, 2.0, 0.5, 8.0, 200);
    let cam = camera();
    let traj = trajectory(&[looking_along_x(position)]);
    let views = Views { camera: &cam, trajectory: &traj };
    let frustum = CullOptions { occlusion: false, ..Default::default() };
    let footprint = 2.56 * 1.92;
    for opts in [frustum, CullOptions::default()] {
        let keep = visible_faces(&w, &views, &opts, MeshRole::Estimate).unwrap();
        // Independently: every corner projects into the image (PinholeCamera::project).
        let cam_from_world = traj.poses[0].world_from_cam.inverse();
        let sees = |i: u32| {
            let v = w.vertices[i as usize];
            let p = cam_from_world.transform_point(&Vec3::new(v[0] as f64, v[1] as f64, v[2] as f64));
            cam.project(&p).is_some_and(|(u, v)| cam.contains(u, v))
        };
        let expected: Vec<bool> = w.faces.iter().map(|f| f.iter().all(|&i| sees(i))).collect();
        assert_eq!(keep, expected, "occlusion {}", opts.occlusion);
        let kept = area(&w, &keep);
        // Kept: the footprint less at most one cell (4 cm) along its border.
        println!("occlusion {}: kept {kept:.4} m^2 of the {footprint:.4} m^2 footprint", opts.occlusion);
        assert!(kept <= footprint && kept > (2.56 - 0.08) * (1.92 - 0.08), "{kept}");
    }
    // A second camera 2 m to the side: the union of two footprints overlapping by 0.56 m.
    let traj2 = trajectory(&[looking_along_x(position), looking_along_x(position + Vec3::new(0.0, 2.0, 0.0))]);
    let keep = visible_faces(&w, &Views { camera: &cam, trajectory: &traj2 }, &frustum, MeshRole::Estimate).unwrap();
    let union = (2.56 + 2.0) * 1.92;
    let kept = area(&w, &keep);
    println!("two cameras: kept {kept:.4} m^2 of the {union:.4} m^2 union");
    assert!(kept <= union && kept > (4.56 - 0.08) * (1.92 - 0.08), "{kept}");
    // The same wall as two triangles: every corner is out of view, so it is culled whole
    // unless subdivided (default: to 10 cm edges), which keeps the footprint less a 10 cm band.
    let coarse = wall(3.0, 2.0, 0.5, 8.0, 1);
    let whole = CullOptions { max_edge_m: f64::INFINITY, ..frustum };
    let e = cull_mesh(&coarse, &views, &whole, MeshRole::GroundTruth).unwrap_err();
    assert!(matches!(e, EvalError::NothingSeen { faces: 2, .. }), "{e}");
    let culled = cull_mesh(&coarse, &views, &frustum, MeshRole::GroundTruth).unwrap();
    let kept = area(&culled, &vec![true; culled.faces.len()]);
    println!("two-triangle wall subdivided to 10 cm: kept {kept:.4} m^2 in {} faces", culled.faces.len());
    assert!(kept <= footprint && kept > (2.56 - 0.2) * (1.92 - 0.2), "{kept}");
    // Beyond the range: nothing seen is an error, not an empty mesh.
    let short = CullOptions { max_depth_m: 1.5, ..frustum };
    let e = visible_faces(&w, &views, &short, MeshRole::Estimate).unwrap_err();
    assert_eq!(e, EvalError::NothingSeen { role: MeshRole::Estimate, faces: w.faces.len(), poses: 1 });
    println!("{e}");
}

#[test]
fn a_wall_in_front_hides_what_is_behind_it_with_a_3_cm_tolerance() {
    // Back wall 3 m from the camera; a 1 m x 1 m occluder at 1.5 m, centred; two 0.4 m patches
    // behind the occluder's centre, 2 cm and 5 cm behind it (within and beyond the tolerance).
    let position = Vec3::new(1.0, 2.0, 0.5);
    let back = wall(4.0, 2.0, 0.5, 8.0, 200);
    let occluder = wall(2.5, 2.0, 0.5, 1.0, 25);
    let near_patch = wall(2.52, 2.0, 0.5, 0.4, 10);
    let far_patch = wall(2.55, 2.0, 0.5, 0.4, 10);
    let scene = merged(&[back.clone(), occluder.clone(), near_patch.clone(), far_patch.clone()]);
    let cam = camera();
    let traj = trajectory(&[looking_along_x(position)]);
    let views = Views { camera: &cam, trajectory: &traj };
    let parts = [back.faces.len(), occluder.faces.len(), near_patch.faces.len(), far_patch.faces.len()];
    let split = |keep: &[bool]| {
        let mut at = 0;
        parts.map(|n| {
            let k = keep[at..at + n].iter().filter(|&&k| k).count();
            at += n;
            k
        })
    };
    let frustum = CullOptions { occlusion: false, ..Default::default() };
    let keep_f = visible_faces(&scene, &views, &frustum, MeshRole::Estimate).unwrap();
    let keep_o = visible_faces(&scene, &views, &CullOptions::default(), MeshRole::Estimate).unwrap();
    println!(
        "faces kept (back, occluder, patch +2 cm, patch +5 cm) of {parts:?}: frustum {:?}, occlusion {:?}",
        split(&keep_f),
        split(&keep_o)
    );
    assert_eq!(split(&keep_f)[1..], parts[1..], "frustum culling keeps everything in view");
    assert_eq!(split(&keep_o)[1..], [parts[1], parts[2], 0], "2 cm behind is kept, 5 cm behind is not");
    // The back wall: footprint 3.84 m x 2.88 m; the occluder's shadow on it is 2 m x 2 m.
    let n_back = parts[0];
    let (area_f, area_o) = (area(&back, &keep_f[..n_back]), area(&back, &keep_o[..n_back]));
    let (footprint, shadow) = (3.84 * 2.88, 2.0 * 2.0);
    println!("back wall: frustum {area_f:.4} m^2 (footprint {footprint:.4}), occlusion {area_o:.4} m^2 (footprint - shadow {:.4})", footprint - shadow);
    // Within one 4 cm cell along the borders of the footprint and of the shadow.
    let cell_strip = 0.04 * (2.0 * (3.84 + 2.88) + 4.0 * 2.0);
    assert!(area_f <= footprint && area_f > footprint - 0.04 * 2.0 * (3.84 + 2.88), "{area_f}");
    assert!((area_o - (footprint - shadow)).abs() < cell_strip, "{area_o}");
    // Every back-wall face well inside the shadow (10 cm margin) is gone, well outside kept.
    let cam_from_world = traj.poses[0].world_from_cam.inverse();
    for (f, (&kf, &ko)) in back.faces.iter().zip(keep_f.iter().zip(&keep_o)) {
        let in_shadow = f.iter().map(|&i| {
            let v = back.vertices[i as usize];
            let p = cam_from_world.transform_point(&Vec3::new(v[0] as f64, v[1] as f64, v[2] as f64));
            // The shadow is |x|, |y| < 1 m on the back wall (camera x, y at 3 m).
            p.x.abs().max(p.y.abs())
        });
        let m = in_shadow.fold(0.0, f64::max);
        if m < 0.9 {
            assert!(!ko);
        } else if m > 1.1 {
            assert_eq!(ko, kf);
        }
    }
}

#[test]
fn culling_removes_a_hidden_blob_from_the_metrics() {
    // Ground truth: a wall seen by the camera. Estimate: the wall plus a spurious box behind
    // it, which no camera could see. Without culling it ruins accuracy; culled, it is gone.
    let position = Vec3::new(1.0, 2.0, 0.5);
    let gt = wall(3.0, 2.0, 0.5, 1.6, 40);
    let blob = cuboid([3.5, 1.8, 0.3], [3.9, 2.2, 0.7]);
    let est = merged(&[gt.clone(), blob]);
    let cam = camera();
    let traj = trajectory(&[looking_along_x(position)]);
    let views = Views { camera: &cam, trajectory: &traj };
    let plain = ReconOptions { samples: 50_000, ..Default::default() };
    let whole = reconstruction_metrics(&est, &gt, None, &plain).unwrap();
    let culled =
        reconstruction_metrics(&est, &gt, Some(&views), &ReconOptions { cull: Some(CullOptions::default()), ..plain })
            .unwrap();
    println!(
        "whole: accuracy {:.3} cm, precision {:.2}% ({} faces); culled: accuracy {:.3} cm, precision {:.2}% ({} faces)",
        whole.accuracy_cm,
        whole.precision_pct,
        whole.est_faces_evaluated,
        culled.accuracy_cm,
        culled.precision_pct,
        culled.est_faces_evaluated
    );
    assert_eq!(culled.est_faces_evaluated, gt.faces.len());
    assert_eq!((culled.precision_pct, culled.cameras), (100.0, 1));
    assert!(whole.accuracy_cm > 5.0 && culled.accuracy_cm < 0.5);
}

fn assert_invalid(r: Result<ReconResult, EvalError>, field: &str) {
    match r {
        Err(e @ EvalError::InvalidOption { .. }) => {
            assert!(e.to_string().contains(&format!("`{field}`")), "{e}");
            println!("{e}");
        }
        other => panic!("expected an invalid `{field}`, got {other:?}"),
    }
}

#[test]
fn bad_input_is_a_clear_error() {
    let cube = cuboid([0.0; 3], [1.0; 3]);
    let opts = ReconOptions { samples: 1000, ..Default::default() };
    let run = |est: &PlyMesh, gt: &PlyMesh| reconstruction_metrics(est, gt, None, &opts).unwrap_err();
    let mut messages = vec![];
    // Empty mesh, point cloud, NaN vertex, index past the end, zero area.
    let e = run(&PlyMesh::default(), &cube);
    assert_eq!(e, EvalError::NoFaces { role: MeshRole::Estimate, vertices: 0 });
    messages.push(e.to_string());
    let cloud = PlyMesh { faces: vec![], ..cube.clone() };
    let e = run(&cube, &cloud);
    assert_eq!(e, EvalError::NoFaces { role: MeshRole::GroundTruth, vertices: 8 });
    messages.push(e.to_string());
    let mut nan = cube.clone();
    nan.vertices[5][1] = f32::NAN;
    let e = run(&nan, &cube);
    assert!(matches!(e, EvalError::NonFiniteVertex { role: MeshRole::Estimate, index: 5, .. }));
    messages.push(e.to_string());
    let mut bad_index = cube.clone();
    bad_index.faces[3][2] = 8;
    let e = run(&cube, &bad_index);
    assert!(matches!(e, EvalError::FaceIndex { face: 3, vertices: 8, .. }));
    messages.push(e.to_string());
    let flat = mesh(vec![[0.0; 3], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]], vec![[0, 1, 2]]);
    assert_eq!(run(&flat, &cube), EvalError::ZeroArea { role: MeshRole::Estimate, faces: 1 });
    messages.push(run(&flat, &cube).to_string());
    // Options.
    let with = |o: ReconOptions| reconstruction_metrics(&cube, &cube, None, &o);
    assert_invalid(with(ReconOptions { samples: 0, ..opts }), "samples");
    assert_invalid(with(ReconOptions { samples: MAX_SAMPLES + 1, ..opts }), "samples");
    for t in [f64::NAN, 0.0, -0.05, f64::INFINITY] {
        assert_invalid(with(ReconOptions { threshold_m: t, ..opts }), "threshold_m");
    }
    let cull = |c: CullOptions| ReconOptions { cull: Some(c), ..opts };
    let cam = camera();
    let traj = trajectory(&[looking_along_x(Vec3::new(-2.0, 0.5, 0.5))]);
    let views = Views { camera: &cam, trajectory: &traj };
    let culled = |o: ReconOptions| reconstruction_metrics(&cube, &cube, Some(&views), &o);
    for t in [f64::NAN, -0.01, f64::INFINITY] {
        assert_invalid(
            culled(cull(CullOptions { occlusion_tolerance_m: t, ..Default::default() })),
            "occlusion_tolerance_m",
        );
    }
    for d in [f64::NAN, 0.0, NEAR_PLANE_M] {
        assert_invalid(culled(cull(CullOptions { max_depth_m: d, ..Default::default() })), "max_depth_m");
    }
    // Edge length: not positive, or so short the mesh would explode.
    for d in [f64::NAN, 0.0, -1.0, 1e-7] {
        assert_invalid(culled(cull(CullOptions { max_edge_m: d, ..Default::default() })), "max_edge_m");
    }
    assert_invalid(with(cull(CullOptions::default())), "cull");
    assert_invalid(culled(opts), "cull");
    // The camera sees the cube: fine. Mismatched cameras: built around the checks, no poses,
    // looking away, or a trajectory in another frame (100 m away).
    assert!(culled(cull(CullOptions::default())).is_ok());
    let bad_cam = PinholeCamera { fx: 0.0, ..cam };
    let e =
        reconstruction_metrics(&cube, &cube, Some(&Views { camera: &bad_cam, ..views }), &cull(CullOptions::default()))
            .unwrap_err();
    assert!(matches!(e, EvalError::Camera(_)) && e.to_string().contains("fx"), "{e}");
    messages.push(e.to_string());
    let empty = Trajectory::default();
    let e = reconstruction_metrics(
        &cube,
        &cube,
        Some(&Views { trajectory: &empty, ..views }),
        &cull(CullOptions::default()),
    )
    .unwrap_err();
    assert_eq!(e, EvalError::NoPoses);
    messages.push(e.to_string());
    for pose in [
        Se3::new(So3::from_matrix(&Mat3::from_diagonal(&Vec3::new(1.0, -1.0, -1.0))), Vec3::new(-2.0, 0.5, 0.5)),
        looking_along_x(Vec3::new(-2.0, 100.5, 0.5)),
    ] {
        let t = trajectory(&[pose]);
        let e = reconstruction_metrics(
            &cube,
            &cube,
            Some(&Views { trajectory: &t, ..views }),
            &cull(CullOptions::default()),
        )
        .unwrap_err();
        assert_eq!(e, EvalError::NothingSeen { role: MeshRole::Estimate, faces: 12, poses: 1 });
        messages.push(e.to_string());
    }
    for m in messages {
        println!("{m}");
    }
}
