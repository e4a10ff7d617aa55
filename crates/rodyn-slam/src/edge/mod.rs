//! Edge-warp tracking (SPEC 4, RoDyn-SLAM's first stage for every frame).
//!
//! The last keyframe's Canny edges, back-projected with its depth (zero depth skipped) and pose,
//! are projected into the current frame; each edge point's residual is the Euclidean distance
//! transform of the current frame's edge map at its projection (bilinear), `r = D(pi(K, T_cw X))`,
//! robustified by Huber (`delta` px) and dropped when `r >= max_residual_px` or when the point is
//! within `mask_margin_px` of a moving pixel in either frame (in the current frame: when a
//! corner of its bilinear cell is, so the distance field itself holds the exclusion). The loss is the mean Huber cost of
//! the kept points; Adam on the pose ([`crate::pose`]) for `iterations` steps, the lowest-loss
//! pose evaluated is kept.
//!
//! Gradient: with `p = T_wc^{-1} X` (camera frame), `g_c = dL/dp`, `g_w = R g_c`, a left
//! perturbation `exp(xi) T_wc` gives `dL/drho = -g_w`, `dL/dphi = g_w x X`;
//! `dL/dp = huber'(r) [dD/du, dD/dv] dpi/dp`, `dpi/dp = [fx/z, 0, -fx x/z^2; 0, fy/z, -fy y/z^2]`.

use crate::config::EdgeConfig;
use crate::pose::{PoseAdam, PoseParam};
use crate::preprocess::{Prepared, Preprocessor};
use rayon::prelude::*;
use rodyn_geom::{Image, PinholeCamera, Se3, Vec3};
use rodyn_vision::{canny, DistanceField, Mask};

/// Edge points (world frame).
#[derive(Clone, Debug, Default)]
pub struct EdgePoints {
    /// World positions of the usable edge pixels.
    pub points: Vec<Vec3>,
}

impl EdgePoints {
    /// These points (camera frame of a keyframe) seen from the world at `world_from_cam`.
    pub fn transformed(&self, world_from_cam: &Se3) -> Self {
        Self { points: self.points.iter().map(|p| world_from_cam.transform_point(p)).collect() }
    }
}

/// A frame's edge distance field, infinite within the mask margin of a moving pixel.
pub struct EdgeTarget {
    field: DistanceField,
}

/// What edge tracking did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EdgeOutcome {
    /// The pose kept (lowest loss evaluated).
    pub world_from_cam: Se3,
    /// Its loss (mean Huber cost, pixels).
    pub best_loss: f64,
    /// Loss at the start.
    pub start_loss: f64,
    /// Edge points with a residual at the kept pose.
    pub points_used: usize,
    /// Edge points of the keyframe.
    pub points: usize,
}

/// The Canny edge map of a prepared frame.
pub fn edges(prepared: &Prepared, cfg: &EdgeConfig) -> Result<Mask, crate::SlamError> {
    Ok(canny(&prepared.gray, &cfg.canny)?)
}

/// `prepared`'s edge pixels with depth, away from moving pixels, back-projected in its camera
/// frame.
pub fn keyframe_edges(
    prepared: &Prepared,
    pre: &Preprocessor,
    cfg: &EdgeConfig,
) -> Result<EdgePoints, crate::SlamError> {
    let e = edges(prepared, cfg)?;
    let w = e.width();
    let near = &prepared.moving_distance;
    let mut points = Vec::new();
    for (i, &edge) in e.data().iter().enumerate() {
        if !edge {
            continue;
        }
        let (x, y) = (i % w, i / w);
        let d = prepared.depth_m[(x, y)] as f64;
        if d <= 0.0 || near.as_ref().is_some_and(|n| n[(x, y)] <= cfg.mask_margin_px as f32) {
            continue;
        }
        points.push(pre.point(i as u32, d));
    }
    Ok(EdgePoints { points })
}

impl EdgeTarget {
    /// The distance to the nearest edge at `(u, v)` and its image gradient (None outside the
    /// image or where the field is excluded).
    pub fn sample(&self, u: f64, v: f64) -> Option<rodyn_vision::DistanceSample> {
        self.field.sample(u, v)
    }

    /// The distance field of `prepared`'s edges.
    pub fn new(prepared: &Prepared, cfg: &EdgeConfig) -> Result<Self, crate::SlamError> {
        let e = edges(prepared, cfg)?;
        Ok(Self::from_edges(&e, prepared.moving_distance.as_ref(), cfg))
    }

    /// The distance field of the edge map `edges`, excluding the pixels whose distance to a
    /// moving pixel (`moving_distance`, None: nothing moves) is at most `cfg.mask_margin_px`.
    /// Truncated at `ceil(max_residual_px) + 2` pixels ([`DistanceField::truncated`]): the
    /// residuals kept are those of the exact transform.
    pub fn from_edges(edges: &Mask, moving_distance: Option<&Image<f32>>, cfg: &EdgeConfig) -> Self {
        let bound = (cfg.max_residual_px.ceil() as usize).saturating_add(2);
        let field = DistanceField::truncated(edges, bound);
        let field = match moving_distance {
            Some(near) => field.excluding(|x, y| near[(x, y)] <= cfg.mask_margin_px as f32),
            None => field,
        };
        Self { field }
    }
}

mod kernel;

pub use kernel::Isa;
use kernel::{Ctx, Packed, Partial};

/// Points per work item of [`edge_loss`]: fixed, so the sums (and the trajectory) do not depend
/// on the thread count.
const CHUNK: usize = 1024;

/// World points in f32 for the kernel, one array per coordinate.
fn pack(points: &EdgePoints) -> Packed {
    Packed {
        x: points.points.iter().map(|p| p.x as f32).collect(),
        y: points.points.iter().map(|p| p.y as f32).collect(),
        z: points.points.iter().map(|p| p.z as f32).collect(),
    }
}

/// Loss and left-perturbation gradient of `points` seen at `world_from_cam` (see the module
/// docs); returns (loss, gradient, points used). [`edge_loss_reference`] is its plain twin;
/// `isa` picks the kernel instance ([`Isa::Best`] in tracking).
pub fn edge_loss(
    points: &EdgePoints,
    target: &EdgeTarget,
    camera: &PinholeCamera,
    world_from_cam: &Se3,
    cfg: &EdgeConfig,
    isa: Isa,
) -> (f64, [f64; 6], usize) {
    loss_packed(&pack(points), target, camera, world_from_cam, cfg, isa)
}

/// The kernel of [`edge_loss`] ([`kernel`]): f32 per point, and camera-frame sums only (in
/// f64): with `X = R_wc p + t_wc` and `g_w = R_wc g_c`,
/// `sum g_w x X = R_wc sum (g_c x p) + (R_wc sum g_c) x t_wc`, so the world-frame gradient costs
/// two rotations per call instead of per point. Chunks of [`CHUNK`] points run in parallel.
fn loss_packed(
    points: &Packed,
    target: &EdgeTarget,
    camera: &PinholeCamera,
    world_from_cam: &Se3,
    cfg: &EdgeConfig,
    isa: Isa,
) -> (f64, [f64; 6], usize) {
    let cam_from_world = world_from_cam.inverse();
    let rm = cam_from_world.rotation.matrix();
    let dist = target.field.distances();
    let (w, h) = (dist.width(), dist.height());
    if w < 2 || h < 2 {
        return (f64::INFINITY, [0.0; 6], 0);
    }
    let t = cam_from_world.translation;
    let ctx = Ctx {
        r: std::array::from_fn(|i| std::array::from_fn(|j| rm[(i, j)] as f32)),
        t: [t.x as f32, t.y as f32, t.z as f32],
        fx: camera.fx as f32,
        fy: camera.fy as f32,
        cx: camera.cx as f32,
        cy: camera.cy as f32,
        delta: cfg.huber_delta_px as f32,
        max_residual: cfg.max_residual_px as f32,
        d: dist.data(),
        w,
        h,
    };
    let n = points.len();
    let parts: Vec<Partial> = (0..n.div_ceil(CHUNK))
        .into_par_iter()
        .map(|c| ctx.chunk(points, c * CHUNK, ((c + 1) * CHUNK).min(n), isa))
        .collect();
    let mut total = Partial::default();
    for p in &parts {
        total.add(p);
    }
    if total.n == 0 {
        return (f64::INFINITY, [0.0; 6], 0);
    }
    let rot = &world_from_cam.rotation;
    let g_w = rot.rotate(&Vec3::from(total.g));
    let m_w = rot.rotate(&Vec3::from(total.m)) + g_w.cross(&world_from_cam.translation);
    let k = 1.0 / total.n as f64;
    (total.cost * k, [-g_w.x * k, -g_w.y * k, -g_w.z * k, m_w.x * k, m_w.y * k, m_w.z * k], total.n)
}

/// The plain twin of [`edge_loss`]: f64 throughout, one point after the other, the gradient
/// summed in the world frame per point. For tests.
pub fn edge_loss_reference(
    points: &EdgePoints,
    target: &EdgeTarget,
    camera: &PinholeCamera,
    world_from_cam: &Se3,
    cfg: &EdgeConfig,
) -> (f64, [f64; 6], usize) {
    let cam_from_world = world_from_cam.inverse();
    let r_wc = world_from_cam.rotation;
    let (mut sum, mut g, mut n) = (0.0f64, [0.0f64; 6], 0usize);
    let delta = cfg.huber_delta_px;
    for x_w in &points.points {
        let p = cam_from_world.transform_point(x_w);
        if p.z <= 1e-6 {
            continue;
        }
        let (u, v) = (camera.fx * p.x / p.z + camera.cx, camera.fy * p.y / p.z + camera.cy);
        let Some(s) = target.field.sample(u, v) else { continue };
        let r = s.value as f64;
        if r >= cfg.max_residual_px {
            continue;
        }
        n += 1;
        let (cost, dcost) = if r <= delta { (0.5 * r * r, r) } else { (delta * (r - 0.5 * delta), delta) };
        sum += cost;
        let (du, dv) = (dcost * s.d_du as f64, dcost * s.d_dv as f64);
        let iz = 1.0 / p.z;
        let g_c = Vec3::new(
            du * camera.fx * iz,
            dv * camera.fy * iz,
            -(du * camera.fx * p.x + dv * camera.fy * p.y) * iz * iz,
        );
        let g_w = r_wc.rotate(&g_c);
        let t = g_w.cross(x_w);
        g[0] -= g_w.x;
        g[1] -= g_w.y;
        g[2] -= g_w.z;
        g[3] += t.x;
        g[4] += t.y;
        g[5] += t.z;
    }
    if n == 0 {
        return (f64::INFINITY, [0.0; 6], 0);
    }
    let k = 1.0 / n as f64;
    (sum * k, g.map(|v| v * k), n)
}

/// Edge tracking of the frame whose distance field is `target` against `points`, from `start`.
pub fn edge_track(
    points: &EdgePoints,
    target: &EdgeTarget,
    camera: &PinholeCamera,
    start: Se3,
    cfg: &EdgeConfig,
) -> EdgeOutcome {
    let mut param = PoseParam::new(start);
    let mut adam = PoseAdam::new(cfg.lr_translation, cfg.lr_rotation, 0.9, 0.999);
    let mut out = EdgeOutcome {
        world_from_cam: start,
        best_loss: f64::INFINITY,
        start_loss: f64::NAN,
        points_used: 0,
        points: points.points.len(),
    };
    let packed = pack(points);
    for it in 0..cfg.iterations {
        let pose = param.pose();
        let (loss, g, n) = loss_packed(&packed, target, camera, &pose, cfg, Isa::Best);
        if it == 0 {
            out.start_loss = loss;
        }
        if !loss.is_finite() {
            break;
        }
        if loss < out.best_loss {
            out.best_loss = loss;
            out.world_from_cam = pose;
            out.points_used = n;
        }
        let g = param.gradient(&g);
        if !adam.step(&mut param, &g) {
            break;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use rodyn_geom::{Distortion, Vec6};
    use rodyn_vision::distance_to_mask;

    fn camera() -> PinholeCamera {
        PinholeCamera::new(200, 150, 180.0, 180.0, 99.5, 74.5, Distortion::none()).unwrap()
    }

    /// A target whose edges are the projections of `points` at `pose` (1-pixel dots).
    fn target_of(points: &EdgePoints, pose: &Se3, cam: &PinholeCamera) -> EdgeTarget {
        EdgeTarget::from_edges(&edge_map_of(points, pose, cam), None, &EdgeConfig::default())
    }

    fn edge_map_of(points: &EdgePoints, pose: &Se3, cam: &PinholeCamera) -> Mask {
        let mut m = Image::filled(cam.width, cam.height, false);
        let inv = pose.inverse();
        for x in &points.points {
            let (u, v) = cam.project(&inv.transform_point(x)).unwrap();
            if cam.contains(u, v) {
                m[(u.round() as usize, v.round() as usize)] = true;
            }
        }
        m
    }

    /// Contours at 1.2 to 4 m in front of the camera (parallax between near and far edges makes
    /// translation and rotation separable).
    fn scene() -> EdgePoints {
        let mut points = Vec::new();
        for k in 0..400 {
            let s = k as f64 / 400.0;
            let t = s * std::f64::consts::TAU;
            points.push(Vec3::new(0.6 * t.cos(), 0.4 * t.sin(), 2.5 + 0.3 * (2.0 * t).sin()));
            points.push(Vec3::new(-0.5 + s, 0.3, 1.2));
            points.push(Vec3::new(-0.35, -0.3 + 0.6 * s, 1.3));
            points.push(Vec3::new(-2.0 + 4.0 * s, -1.2, 4.0));
            points.push(Vec3::new(1.8, -1.5 + 3.0 * s, 4.0));
        }
        EdgePoints { points }
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let cam = camera();
        let pts = scene();
        let truth = Se3::identity();
        let target = target_of(&pts, &truth, &cam);
        let cfg = EdgeConfig { huber_delta_px: 0.3, ..EdgeConfig::default() };
        let pose = Se3::exp(&Vec6::new(0.01, -0.008, 0.02, 0.004, -0.006, 0.003));
        let (_, g, n) = edge_loss_reference(&pts, &target, &cam, &pose, &cfg);
        assert!(n > 500);
        let h = 1e-6;
        for k in 0..6 {
            let mut d = Vec6::zeros();
            d[k] = h;
            let lp = edge_loss_reference(&pts, &target, &cam, &(Se3::exp(&d) * pose), &cfg).0;
            let lm = edge_loss_reference(&pts, &target, &cam, &(Se3::exp(&(-d)) * pose), &cfg).0;
            let numeric = (lp - lm) / (2.0 * h);
            // The distance transform is piecewise bilinear: kinks between cells make central
            // differences noisy at a few points, hence the loose relative bound.
            assert!((g[k] - numeric).abs() < 0.05 * numeric.abs().max(0.05), "dof {k}: {} vs {numeric}", g[k]);
        }
    }

    /// The f32 parallel kernel (both instances) against its f64 twin, with and without a motion
    /// mask nearby.
    #[test]
    fn kernel_matches_its_twin() {
        let cam = camera();
        let pts = scene();
        let truth = Se3::identity();
        let edges = edge_map_of(&pts, &truth, &cam);
        let cfg = EdgeConfig::default();
        let moving = Image::from_fn(cam.width, cam.height, |x, y| x > 120 && x < 150 && y > 40);
        let near = distance_to_mask(&moving);
        let unmasked = EdgeTarget::from_edges(&edges, None, &cfg);
        let all = edge_loss_reference(&pts, &unmasked, &cam, &Se3::identity(), &cfg).2;
        for masked in [false, true] {
            let target = EdgeTarget::from_edges(&edges, masked.then_some(&near), &cfg);
            if masked {
                // The mask takes points away: exactly those whose cell touches its margin.
                let kept = edge_loss_reference(&pts, &target, &cam, &Se3::identity(), &cfg).2;
                let clear = pts
                    .points
                    .iter()
                    .filter(|p| {
                        let (u, v) = cam.project(p).unwrap();
                        let (x0, y0) = ((u as usize).min(cam.width - 2), (v as usize).min(cam.height - 2));
                        unmasked.field.sample(u, v).is_some()
                            && [(0, 0), (1, 0), (0, 1), (1, 1)].iter().all(|&(dx, dy)| near[(x0 + dx, y0 + dy)] > 6.0)
                    })
                    .count();
                assert!(kept < all && kept == clear, "{kept} kept, {clear} clear, {all} without the mask");
            }
            // Both instances, on the whole set, on one that leaves a tail of 5 points after
            // the vector steps of its second chunk, and on one with points no lane may use
            // (behind the camera, far outside the image, NaN, infinite) among the others.
            let some = EdgePoints { points: pts.points[..1029].to_vec() };
            let (w, h) = (cam.width as f64, cam.height as f64);
            let odd = [
                Vec3::new(0.1, 0.1, -1.0),
                Vec3::new(100.0, 0.0, 1.0),
                Vec3::new(f64::NAN, 0.0, 2.0),
                Vec3::new(0.0, f64::INFINITY, 2.0),
                Vec3::new((w - 1.25 - cam.cx) / cam.fx * 2.0, (h - 1.25 - cam.cy) / cam.fy * 2.0, 2.0),
                Vec3::new(0.0, 0.0, 0.0),
            ];
            let awkward = EdgePoints {
                points: pts.points.iter().enumerate().flat_map(|(i, p)| [*p, odd[i % odd.len()]]).take(1500).collect(),
            };
            for (isa, pts, xi) in [Isa::Best, Isa::Portable].into_iter().flat_map(|isa| {
                [&pts, &some, &awkward].into_iter().flat_map(move |p| {
                    [
                        Vec6::zeros(),
                        Vec6::new(0.01, -0.008, 0.02, 0.004, -0.006, 0.003),
                        Vec6::new(-0.03, 0.02, 0.0, 0.0, 0.02, -0.01),
                    ]
                    .map(|xi| (isa, p, xi))
                })
            }) {
                let pose = Se3::exp(&xi);
                let (l, g, n) = edge_loss(pts, &target, &cam, &pose, &cfg, isa);
                let (lr, gr, nr) = edge_loss_reference(pts, &target, &cam, &pose, &cfg);
                let case = format!("{isa:?}, masked {masked}, {} points, {xi:?}", pts.points.len());
                assert!(nr > 150 && n == nr, "{case}: {n} vs {nr} points");
                assert!((l - lr).abs() <= 1e-5 * lr.max(1e-3), "{case}: loss {l} vs {lr}");
                let scale = gr.iter().fold(0.0f64, |a, v| a.max(v.abs()));
                for k in 0..6 {
                    assert!((g[k] - gr[k]).abs() <= 1e-4 * scale, "{case}, dof {k}: {} vs {}", g[k], gr[k]);
                }
            }
        }
    }

    /// The truncated distance field gives the exact field's loss, gradient and point count, at
    /// poses whose residuals straddle the 10 px cut.
    #[test]
    fn truncation_changes_no_kept_residual() {
        let cam = camera();
        let pts = scene();
        let edges = edge_map_of(&pts, &Se3::identity(), &cam);
        let cfg = EdgeConfig::default();
        let exact = EdgeTarget { field: DistanceField::new(&edges) };
        let truncated = EdgeTarget::from_edges(&edges, None, &cfg);
        let all = edge_loss_reference(&pts, &exact, &cam, &Se3::identity(), &cfg).2;
        let mut dropped_some = false;
        for xi in [
            Vec6::zeros(),
            Vec6::new(0.05, -0.03, 0.02, 0.03, -0.02, 0.01),
            Vec6::new(-0.1, 0.05, 0.1, -0.04, 0.05, 0.02),
            Vec6::new(0.2, 0.1, -0.1, 0.08, -0.1, 0.05),
        ] {
            let pose = Se3::exp(&xi);
            let a = edge_loss_reference(&pts, &exact, &cam, &pose, &cfg);
            let b = edge_loss_reference(&pts, &truncated, &cam, &pose, &cfg);
            assert_eq!(a, b, "{xi:?}");
            dropped_some |= a.2 + 100 < all;
        }
        assert!(dropped_some, "no pose had residuals beyond the cut");
    }

    #[test]
    fn recovers_a_perturbed_pose() {
        let cam = camera();
        let pts = scene();
        let truth = Se3::exp(&Vec6::new(0.05, 0.02, -0.03, 0.01, 0.02, -0.01));
        let target = target_of(&pts, &truth, &cam);
        let start = Se3::exp(&Vec6::new(0.015, -0.01, 0.01, 0.01, -0.012, 0.008)) * truth;
        let cfg = EdgeConfig { iterations: 100, lr_translation: 0.002, lr_rotation: 0.002, ..EdgeConfig::default() };
        let out = edge_track(&pts, &target, &cam, start, &cfg);
        let (dt0, dr0) = start.distance_to(&truth);
        let (dt, dr) = out.world_from_cam.distance_to(&truth);
        assert!(out.best_loss < out.start_loss);
        assert!(dt < 0.3 * dt0 && dr < 0.3 * dr0, "{dt0} {dr0} -> {dt} {dr}");
    }
}
