//! A small synthetic RGB-D sequence with exact poses: the map engine's sphere-in-a-box room
//! (`rodyn_field::scenes::SphereInBox`, textured walls and sphere) rendered by ray casting,
//! seen by a camera moving smoothly inside it.
#![allow(dead_code, clippy::unwrap_used)]

use rodyn_field::scenes::SphereInBox;
use rodyn_geom::{Distortion, Image, Mat3, PinholeCamera, Se3, So3, Vec3};
use rodyn_slam::{Frame, SlamConfig};

/// The scene: a 2.4 m room with a sphere.
pub fn scene() -> SphereInBox {
    SphereInBox { half_m: 1.2, centre: [0.15, 0.05, 0.55], radius_m: 0.3 }
}

/// A 160x120 pinhole camera (the TUM fr3 intrinsics scaled by 1/4).
pub fn camera() -> PinholeCamera {
    PinholeCamera::new(160, 120, 535.4 / 4.0, 539.2 / 4.0, 80.0, 62.0, Distortion::none()).unwrap()
}

/// Ground-truth pose of frame `k`: the camera at the back of the room looking at the sphere,
/// translating ~`amplitude_m` and turning a few degrees over 30 frames.
pub fn gt_pose(k: usize, amplitude_m: f64) -> Se3 {
    let s = k as f64 / 30.0;
    let pos =
        Vec3::new(amplitude_m * (1.3 * s).sin(), 0.4 * amplitude_m * (2.1 * s).sin(), -0.75 + 0.5 * amplitude_m * s);
    let target = Vec3::new(0.15 + 0.3 * (0.9 * s).sin(), 0.05, 0.55);
    let f = (target - pos).normalize();
    let x = f.cross(&Vec3::new(0.0, 1.0, 0.0)).normalize();
    let y = f.cross(&x);
    Se3::new(So3::from_matrix(&Mat3::from_columns(&[x, y, f])), pos)
}

/// Renders the scene from `world_from_cam`.
pub fn render(world_from_cam: &Se3, cam: &PinholeCamera, timestamp_s: f64) -> Frame {
    let scene = scene();
    let (w, h) = (cam.width, cam.height);
    let mut rgb = Image::filled(w, h, [0u8; 3]);
    let mut depth = Image::filled(w, h, 0.0f32);
    for v in 0..h {
        for u in 0..w {
            let d_cam = Vec3::new((u as f64 - cam.cx) / cam.fx, (v as f64 - cam.cy) / cam.fy, 1.0);
            let d = world_from_cam.transform_vector(&d_cam);
            let (t, c) = scene.cast(&world_from_cam.translation, &d);
            depth[(u, v)] = t as f32;
            rgb[(u, v)] = c.map(|x| (x.clamp(0.0, 1.0) * 255.0).round() as u8);
        }
    }
    Frame { timestamp_s, rgb, depth_m: depth, motion_mask: None }
}

/// `n` frames at 30 Hz.
pub fn sequence(n: usize, amplitude_m: f64) -> (Vec<Frame>, Vec<Se3>) {
    let cam = camera();
    let poses: Vec<Se3> = (0..n).map(|k| gt_pose(k, amplitude_m)).collect();
    let frames = poses.iter().enumerate().map(|(k, p)| render(p, &cam, 100.0 + k as f64 / 30.0)).collect();
    (frames, poses)
}

/// A small, quick configuration for these tests (the loop is the full one, with fewer
/// iterations and rays; the scene has no distortion).
pub fn small_config() -> SlamConfig {
    let mut cfg = SlamConfig::default();
    cfg.preprocess.undistort = false;
    cfg.preprocess.scale = 1.0;
    cfg.tracking.border_px = 8;
    cfg.tracking.iterations = 12;
    cfg.tracking.rays = 512;
    cfg.mapping.iterations = 10;
    cfg.mapping.rays = 1024;
    cfg.mapping.keyframe_rays = 2000;
    cfg.mapping.first_frame_iterations = 150;
    cfg.mapping.first_frame_rays = 1024;
    cfg.mapping.first_frame_fit_iterations = 0;
    cfg.mapping.smoothness_every = 5;
    cfg.map.log2_table_size = 14;
    // The room is 2.4 m: a box reaching 1.5 m around the first camera holds it.
    cfg.map.box_reach_m = 1.5;
    cfg.threads = 2;
    cfg
}

/// Translation RMSE after rigid alignment (Horn), metres.
pub fn ate_rmse(est: &[Se3], gt: &[Se3]) -> f64 {
    let n = est.len() as f64;
    let ce: Vec3 = est.iter().map(|p| p.translation).sum::<Vec3>() / n;
    let cg: Vec3 = gt.iter().map(|p| p.translation).sum::<Vec3>() / n;
    let mut h = Mat3::zeros();
    for (e, g) in est.iter().zip(gt) {
        h += (e.translation - ce) * (g.translation - cg).transpose();
    }
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u.unwrap(), svd.v_t.unwrap());
    let mut d = Mat3::identity();
    if (vt.transpose() * u.transpose()).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = vt.transpose() * d * u.transpose();
    let sq: f64 = est.iter().zip(gt).map(|(e, g)| (r * (e.translation - ce) + cg - g.translation).norm_squared()).sum();
    (sq / n).sqrt()
}
