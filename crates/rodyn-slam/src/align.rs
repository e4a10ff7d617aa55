//! Alignment against the last keyframe by Levenberg-Marquardt, from the edge pose: the
//! keyframe's edge points against the frame's edge distance field (SPEC 4's edge warp residual
//! as least squares) and the frame's points against the keyframe's surface (point-to-plane with
//! projective association), each residual scaled by its noise (1 pixel; the sensor's depth noise
//! at the point's depth, [`depth_sigma_m`]) under Huber's kernel. A residual at or beyond its cap,
//! or without an association (no keyframe point where it projects, no edge field there), costs
//! the kernel's value at the cap and gives no Jacobian: the cost is bounded per residual and
//! continuous where a residual reaches its cap, piecewise where an association changes. A step is
//! kept only if the cost falls.
//!
//! Jacobians are for a perturbation in the camera's frame, `world_from_cam exp(xi)`,
//! `xi = [rho; phi]`: a residual whose gradient at the camera-frame point `q` is `g` has the row
//! `[g; q x g]`. Damping and the stopping test are then in the camera's frame, not about the
//! world's origin.

use crate::edge::EdgeTarget;
use crate::preprocess::{Prepared, Preprocessor};
use crate::state::{Dec, Enc};
use crate::SlamError;
use rodyn_geom::{Mat6, PinholeCamera, Se3, Vec3, Vec6};

/// Huber's threshold, in units of the residual's noise.
const HUBER: f64 = 2.0;

/// Fewer residuals within their cap than this at the start and the pose is left as it is.
const MIN_INLIERS: usize = 100;

/// Axial depth noise of a structured-light / stereo RGB-D sensor at depth `z_m`, metres
/// (Nguyen, Izadi and Lovell, 3DIMPVT 2012, for the Kinect: 1.2 mm + 1.9 mm (z - 0.4 m)^2).
pub fn depth_sigma_m(z_m: f64) -> f64 {
    0.0012 + 0.0019 * (z_m - 0.4).powi(2)
}

/// What the alignment did on a frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AlignOutcome {
    /// The start pose.
    pub start: Se3,
    /// The pose kept.
    pub world_from_cam: Se3,
    /// Residuals (edge points and the frame's points).
    pub points: usize,
    /// Of which within their cap at the start.
    pub start_inliers: usize,
    /// At the kept pose.
    pub inliers: usize,
    /// Robust cost per point at the start and at the kept pose.
    pub start_cost: f64,
    /// At the kept pose.
    pub cost: f64,
    /// RMS of the scaled residuals within their cap at the kept pose (units of their noise).
    pub rms: f64,
    /// Steps tried.
    pub steps: usize,
    /// Of which kept.
    pub accepted: usize,
    /// Smallest eigenvalue of the Gauss-Newton matrix per inlier at the kept pose, in the
    /// camera's frame (scaled residuals; translation in metres, rotation in radians): how well the
    /// pose is constrained (NaN if it could not be computed).
    pub min_eigenvalue: f64,
}

/// The frame's points for tracking: about `n` of the usable pixels, strided in image order.
pub fn track_points(prepared: &Prepared, pre: &Preprocessor, n: usize) -> Vec<Vec3> {
    let px = &prepared.track_pixels;
    let stride = px.len().div_ceil(n.max(1)).max(1);
    let w = pre.camera().width;
    px.iter()
        .step_by(stride)
        .filter_map(|&i| {
            let z = prepared.depth_m[(i as usize % w, i as usize / w)] as f64;
            (z > 0.0 && z.is_finite()).then(|| pre.point(i, z))
        })
        .collect()
}

/// What the residuals give at a pose: the cost and the normal equations.
struct Eval {
    cost: f64,
    h: Mat6,
    b: Vec6,
    inliers: usize,
    sq: f64,
}

impl Eval {
    fn new() -> Self {
        Self { cost: 0.0, h: Mat6::zeros(), b: Vec6::zeros(), inliers: 0, sq: 0.0 }
    }

    /// A point with no usable residual: the kernel's value at the cap.
    fn outlier(&mut self, cap: f64) {
        self.cost += huber(cap);
    }

    /// A residual `r` (below its cap) with gradient `g` (d r / d point, camera frame) at the
    /// camera-frame point `q`, scaled by `sigma`. Units: the residual's.
    fn add(&mut self, r: f64, g: &Vec3, q: &Vec3, sigma: f64) {
        let (g, en) = (g / sigma, r / sigma);
        let w = if en.abs() <= HUBER { 1.0 } else { HUBER / en.abs() };
        let c = q.cross(&g);
        let j = Vec6::new(g.x, g.y, g.z, c.x, c.y, c.z);
        self.h += j * j.transpose() * w;
        self.b += j * (w * en);
        self.cost += huber(en);
        self.inliers += 1;
        self.sq += en * en;
    }
}

/// Levenberg-Marquardt on the pose from `start` with `evaluate` (over `points` residuals).
fn levenberg_marquardt(
    evaluate: &mut impl FnMut(&Se3) -> Eval,
    points: usize,
    start: Se3,
    steps: usize,
) -> Option<AlignOutcome> {
    let mut pose = start;
    let mut eval = evaluate(&pose);
    if eval.inliers < MIN_INLIERS {
        return None;
    }
    let n = points.max(1) as f64;
    let mut out = AlignOutcome {
        start,
        world_from_cam: start,
        points,
        start_inliers: eval.inliers,
        inliers: eval.inliers,
        start_cost: eval.cost / n,
        cost: eval.cost / n,
        rms: 0.0,
        steps: 0,
        accepted: 0,
        min_eigenvalue: 0.0,
    };
    let mut lambda = 1e-3;
    for _ in 0..steps {
        let mut a = eval.h;
        for k in 0..6 {
            a[(k, k)] += lambda * eval.h[(k, k)].max(1e-9);
        }
        let Some(chol) = a.cholesky() else { break };
        let delta = -chol.solve(&eval.b);
        out.steps += 1;
        let next = pose * Se3::exp(&delta);
        let e = evaluate(&next);
        if e.cost < eval.cost {
            (pose, eval) = (next, e);
            out.accepted += 1;
            lambda = (lambda / 3.0).max(1e-7);
            let (dt, dr) = (delta.fixed_rows::<3>(0).norm(), delta.fixed_rows::<3>(3).norm());
            if dt < 1e-5 && dr < 1e-5 {
                break;
            }
        } else {
            lambda *= 10.0;
            if lambda > 1e4 {
                break;
            }
        }
    }
    let inl = eval.inliers.max(1) as f64;
    out.world_from_cam = pose;
    out.inliers = eval.inliers;
    out.cost = eval.cost / n;
    out.rms = (eval.sq / inl).sqrt();
    let h = eval.h / inl;
    out.min_eigenvalue = match h.iter().all(|v| v.is_finite()) {
        true => smallest_eigenvalue(h),
        false => f64::NAN,
    };
    Some(out)
}

/// A keyframe as the target of point-to-plane alignment: its points and normals (camera frame)
/// per pixel.
pub struct KeyframeSurface {
    camera: PinholeCamera,
    /// Per pixel: point and unit normal (camera frame); None without depth, at a depth step, or
    /// where the keyframe's motion mask is.
    surfels: Vec<Option<(Vec3, Vec3)>>,
}

/// A neighbour [`NORMAL_PX`] pixels away farther in depth than `NORMAL_PX` times this share of
/// the pixel's depth (plus 3 sigma of the noise) is across a depth step: no normal there.
const STEP_REL: f64 = 0.05;

/// Normals from the neighbours this far apart, pixels (Kinect depth is quantised: adjacent
/// pixels give terraced planes).
const NORMAL_PX: usize = 3;

/// Associations farther than this from the keyframe's plane are outliers, metres.
const ICP_CAP_M: f64 = 0.05;

impl KeyframeSurface {
    /// The keyframe `prepared` (its static pixels with depth).
    pub fn new(prepared: &Prepared, pre: &Preprocessor) -> Self {
        let camera = *pre.camera();
        let (w, h) = (camera.width, camera.height);
        let point = |x: usize, y: usize| {
            let z = prepared.depth_m[(x, y)] as f64;
            (z > 0.0).then(|| pre.point((x + w * y) as u32, z))
        };
        let mut surfels = vec![None; w * h];
        for y in NORMAL_PX..h.saturating_sub(NORMAL_PX) {
            for x in NORMAL_PX..w.saturating_sub(NORMAL_PX) {
                if prepared.moving[(x, y)] {
                    continue;
                }
                let (Some(p), Some(px), Some(mx), Some(py), Some(my)) = (
                    point(x, y),
                    point(x + NORMAL_PX, y),
                    point(x - NORMAL_PX, y),
                    point(x, y + NORMAL_PX),
                    point(x, y - NORMAL_PX),
                ) else {
                    continue;
                };
                let tol = NORMAL_PX as f64 * STEP_REL * p.z + 3.0 * depth_sigma_m(p.z);
                if [px, mx, py, my].iter().any(|q| (q.z - p.z).abs() > tol) {
                    continue;
                }
                let n = (px - mx).cross(&(py - my));
                let Some(n) = n.try_normalize(1e-12) else { continue };
                // Facing the camera.
                let n = if n.dot(&p) > 0.0 { -n } else { n };
                surfels[x + w * y] = Some((p, n));
            }
        }
        Self { camera, surfels }
    }

    /// Writes the surface (per pixel, its point and normal if any).
    pub(crate) fn save_state(&self, e: &mut Enc) {
        e.usize(self.surfels.len());
        for s in &self.surfels {
            e.bool(s.is_some());
            if let Some((p, n)) = s {
                e.vec3(p);
                e.vec3(n);
            }
        }
    }

    /// Reads the surface [`KeyframeSurface::save_state`] wrote, seen by `camera`.
    pub(crate) fn load_state(d: &mut Dec, camera: &PinholeCamera) -> Result<Self, SlamError> {
        let n = d.len(1)?;
        if n != camera.width * camera.height {
            return Err(
                d.bad(format!("a keyframe surface of {n} pixels for a {}x{} camera", camera.width, camera.height))
            );
        }
        let surfels = (0..n)
            .map(|_| Ok(if d.bool()? { Some((d.vec3()?, d.vec3()?)) } else { None }))
            .collect::<Result<_, SlamError>>()?;
        Ok(Self { camera: *camera, surfels })
    }

    /// Adds the residuals of `points` (the frame's, camera frame) at `pose` to `e`, the
    /// keyframe at `world_from_kf`: point-to-plane against the keyframe pixel each projects to.
    fn add_to(&self, e: &mut Eval, points: &[Vec3], pose: &Se3, world_from_kf: &Se3) {
        let kf_from_cam = world_from_kf.inverse() * *pose;
        let cam_from_kf = kf_from_cam.rotation.inverse();
        let w = self.camera.width;
        for p in points {
            // The frame's depth noise and the keyframe's, taken as equal.
            let sigma = depth_sigma_m(p.z) * std::f64::consts::SQRT_2;
            let k = kf_from_cam.transform_point(p);
            let surfel = self.camera.nearest_pixel(&k).and_then(|(x, y)| self.surfels[x + w * y]);
            let Some((s, n)) = surfel else {
                e.outlier(ICP_CAP_M / sigma);
                continue;
            };
            let r = n.dot(&(k - s));
            if r.abs() >= ICP_CAP_M {
                e.outlier(ICP_CAP_M / sigma);
                continue;
            }
            e.add(r, &cam_from_kf.rotate(&n), p, sigma);
        }
    }
}

/// Scale of an edge residual, pixels.
const EDGE_SIGMA_PX: f64 = 1.0;

/// The keyframe's edge points (world) against the frame's edge distance field at `pose`: the
/// edge warp residual of SPEC 4 as a least-squares term (cap: `max_px`).
fn add_edges(e: &mut Eval, edges: (&[Vec3], &EdgeTarget, &PinholeCamera), pose: &Se3, max_px: f64) {
    let (points, target, camera) = edges;
    let cam_from_world = pose.inverse();
    for x_w in points {
        let p = cam_from_world.transform_point(x_w);
        let sample = camera.project(&p).and_then(|(u, v)| target.sample(u, v)).filter(|s| (s.value as f64) < max_px);
        let Some(s) = sample else {
            e.outlier(max_px / EDGE_SIGMA_PX);
            continue;
        };
        let iz = 1.0 / p.z;
        let (du, dv) = (s.d_du as f64, s.d_dv as f64);
        let g_c = Vec3::new(
            du * camera.fx * iz,
            dv * camera.fy * iz,
            -(du * camera.fx * p.x + dv * camera.fy * p.y) * iz * iz,
        );
        // The point is fixed in the world: moving the camera by exp(xi) moves it by exp(-xi).
        e.add(s.value as f64, &-g_c, &p, EDGE_SIGMA_PX);
    }
}

/// Alignment from `start` (the edge pose) with the edge term if `edges` is given and the
/// point-to-plane term if `surface` (the keyframe's surface and pose) is: at most `steps`
/// Levenberg-Marquardt steps. None if too few residuals are within their cap at the start.
pub fn align(
    surface: Option<(&KeyframeSurface, Se3)>,
    points: &[Vec3],
    edges: Option<(&[Vec3], &EdgeTarget, &PinholeCamera)>,
    max_edge_px: f64,
    start: Se3,
    steps: usize,
) -> Option<AlignOutcome> {
    let n = surface.map_or(0, |_| points.len()) + edges.map_or(0, |e| e.0.len());
    let mut f = |pose: &Se3| {
        let mut e = Eval::new();
        if let Some((s, world_from_kf)) = &surface {
            s.add_to(&mut e, points, pose, world_from_kf);
        }
        if let Some(edges) = edges {
            add_edges(&mut e, edges, pose, max_edge_px);
        }
        e
    };
    levenberg_marquardt(&mut f, n, start, steps)
}

/// The smallest eigenvalue of the symmetric `h` (NaN if the iteration does not converge).
fn smallest_eigenvalue(h: Mat6) -> f64 {
    h.try_symmetric_eigen(1e-12, 1000).map_or(f64::NAN, |e| e.eigenvalues.min())
}

/// Huber's kernel at the scaled residual `e`.
fn huber(e: f64) -> f64 {
    let a = e.abs();
    if a <= HUBER {
        0.5 * a * a
    } else {
        HUBER * (a - 0.5 * HUBER)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::config::EdgeConfig;
    use rodyn_geom::{Distortion, Image};

    fn camera() -> PinholeCamera {
        PinholeCamera::new(160, 120, 130.0, 132.0, 80.0, 60.0, Distortion::none()).unwrap()
    }

    fn pose() -> Se3 {
        Se3::exp(&Vec6::new(0.1, -0.05, 0.2, 0.05, 0.1, -0.03))
    }

    /// `b` of the normal equations is the cost's gradient (Huber's weight times the scaled
    /// residual is its derivative): checked by central differences in each tangent direction.
    fn check_gradient(eval: impl Fn(&Se3) -> Eval, what: &str) {
        let (t, e) = (pose(), eval(&pose()));
        assert!(e.inliers > 50, "{what}: {} inliers", e.inliers);
        for k in 0..6 {
            let eps = 1e-6;
            let mut d = Vec6::zeros();
            d[k] = eps;
            let fd = (eval(&(t * Se3::exp(&d))).cost - eval(&(t * Se3::exp(&-d))).cost) / (2.0 * eps);
            let tol = 1e-2 * e.b[k].abs() + 1e-4 * e.b.norm();
            assert!((fd - e.b[k]).abs() < tol, "{what}, direction {k}: finite differences {fd}, b {}", e.b[k]);
        }
    }

    #[test]
    fn the_edge_term_is_the_gradient_of_its_cost() {
        let cam = camera();
        let edges = Image::from_fn(160, 120, |x, y| {
            x == 50 || y == 70 || x + y == 150 || (x as i32 - 110).pow(2) + (y as i32 - 40).pow(2) == 400
        });
        let target = EdgeTarget::from_edges(&edges, None, &EdgeConfig::default());
        // World points in front of the camera at 1-2 m, spread over the image, off the pixel
        // grid (the bilinear gradient changes on cell borders).
        let points: Vec<Vec3> = (0..300)
            .map(|i| {
                let (u, v, z) =
                    (10.37 + (i * 37 % 140) as f64, 10.61 + (i * 53 % 100) as f64, 1.0 + (i % 7) as f64 / 6.0);
                pose().transform_point(&Vec3::new((u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z))
            })
            .collect();
        let eval = |p: &Se3| {
            let mut e = Eval::new();
            add_edges(&mut e, (&points, &target, &cam), p, 10.0);
            e
        };
        check_gradient(eval, "edges");
    }

    /// A keyframe seeing a plane tilted about both image axes 1.5 m away, and the frame's points
    /// (at `pose()`, camera frame) on it, moved up to 2 cm off it so residuals are not zero.
    fn plane_problem() -> (KeyframeSurface, Vec<Vec3>, Se3) {
        let cam = camera();
        let n = Vec3::new(0.2, -0.3, -1.0).normalize();
        let kf_pose = Se3::exp(&Vec6::new(0.12, -0.04, 0.15, 0.04, 0.09, -0.02));
        let surfels = (0..160 * 120)
            .map(|i| {
                let d = Vec3::new((((i % 160) as f64) - cam.cx) / cam.fx, (((i / 160) as f64) - cam.cy) / cam.fy, 1.0);
                let z = -1.5 / n.dot(&d);
                Some((d * z, n))
            })
            .collect();
        let surface = KeyframeSurface { camera: cam, surfels };
        let cam_from_kf = pose().inverse() * kf_pose;
        let points: Vec<Vec3> = (0..400)
            .map(|i| {
                let d =
                    Vec3::new((20 + i * 37 % 120) as f64 / 160.0 - 0.5, (15 + i * 53 % 90) as f64 / 120.0 - 0.5, 1.0);
                let on_plane = d * (-1.5 / n.dot(&d)) + n * (0.01 * ((i % 5) as f64 - 2.0));
                cam_from_kf.transform_point(&on_plane)
            })
            .collect();
        (surface, points, kf_pose)
    }

    #[test]
    fn the_point_to_plane_term_is_the_gradient_of_its_cost() {
        let (surface, points, kf_pose) = plane_problem();
        let eval = |p: &Se3| {
            let mut e = Eval::new();
            surface.add_to(&mut e, &points, p, &kf_pose);
            e
        };
        check_gradient(eval, "point to plane");
    }

    /// Moving the world's origin far away (every pose composed with one rigid motion) moves the
    /// solution with it, step for step: damping and stopping act in the camera's frame.
    #[test]
    fn the_solution_does_not_depend_on_the_world_origin() {
        let (surface, points, kf_pose) = plane_problem();
        let start = pose() * Se3::exp(&Vec6::new(0.01, -0.02, 0.015, 0.01, -0.015, 0.02));
        let solve = |g: &Se3| align(Some((&surface, *g * kf_pose)), &points, None, 10.0, *g * start, 10).unwrap();
        let near = solve(&Se3::identity());
        let g = Se3::exp(&Vec6::new(40.0, -25.0, 60.0, 0.9, -0.4, 1.3));
        let far = solve(&g);
        assert!(near.accepted >= 2, "{near:?}");
        assert_eq!((near.steps, near.accepted), (far.steps, far.accepted));
        let d = (g * near.world_from_cam).inverse() * far.world_from_cam;
        assert!(d.translation.norm() < 1e-9 && d.rotation.angle() < 1e-9, "{d:?}");
        assert!((near.cost - far.cost).abs() < 1e-9 * near.cost.max(1.0));
    }
}
