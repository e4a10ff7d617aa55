//! Culling a mesh to the faces the cameras of a trajectory saw.
//!
//! A vertex is seen by a camera at `world_from_cam` if, with `p = cam_from_world v`:
//! - it is in front and within range: `NEAR_PLANE_M <= p.z <= max_depth_m`;
//! - it projects into the image (pinhole part of the camera, pixel centres at integers, half a
//!   pixel of border: [`PinholeCamera::contains`]);
//! - (occlusion test) at one of the (up to) four pixel centres around its projection the mesh's
//!   own depth rendering ([`render_depth`]) shows nothing or a surface no nearer than
//!   `p.z - occlusion_tolerance_m`. Taking the farthest of the four neighbours keeps vertices on
//!   surfaces seen at grazing angles, whose depth changes by centimetres within a pixel.
//!
//! A face is kept if each of its three vertices is seen by at least one camera (the rule of
//! the culling script of the BONN/Co-SLAM protocol, which marks vertices and then keeps faces
//! whose vertices are all marked; the cameras may differ between vertices).
//!
//! The mesh being culled is the one rendered for the occlusion test: the question is which of
//! its parts the cameras could have seen, and that depends on its own surfaces (a spurious blob
//! hides what is behind it in the estimate whatever the ground truth holds). The protocol culls
//! the estimate this way; the same function culls a ground truth when asked.

use crate::raster::{render_depth, NEAR_PLANE_M};
use crate::sampling::check_mesh;
use crate::{EvalError, MeshRole};
use rayon::prelude::*;
use rodyn_geom::{Image, PinholeCamera, Se3, Vec3};
use rodyn_io::{PlyMesh, Trajectory};

/// How to cull (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CullOptions {
    /// Also remove vertices hidden behind the mesh's own surfaces (one depth rendering per
    /// camera). On by default, as the BONN protocol.
    pub occlusion: bool,
    /// A vertex is hidden only behind a surface more than this much nearer, metres. 0.03 m as
    /// the protocol: above the depth noise and mesh roughness of a Kinect-range reconstruction.
    pub occlusion_tolerance_m: f64,
    /// Farthest depth a camera sees, metres. Infinite by default (the protocol has no limit);
    /// set it to the sensor's range to drop what no frame could have measured.
    pub max_depth_m: f64,
    /// Also cull the ground-truth mesh (against its own rendering). Off by default: the
    /// protocol culls only the estimate; turn it on when the ground truth has surfaces no
    /// camera faced (a whole room seen from one side), which would otherwise count as missing.
    pub cull_ground_truth: bool,
}

impl Default for CullOptions {
    fn default() -> Self {
        Self { occlusion: true, occlusion_tolerance_m: 0.03, max_depth_m: f64::INFINITY, cull_ground_truth: false }
    }
}

impl CullOptions {
    /// Checks every field; the error names it.
    pub fn validate(&self) -> Result<(), EvalError> {
        let t = self.occlusion_tolerance_m;
        if !(t.is_finite() && t >= 0.0) {
            return Err(EvalError::InvalidOption {
                field: "occlusion_tolerance_m",
                message: format!("{t} is not a non-negative number of metres"),
            });
        }
        let d = self.max_depth_m;
        if d.is_nan() || d <= NEAR_PLANE_M {
            return Err(EvalError::InvalidOption {
                field: "max_depth_m",
                message: format!("{d} must be a depth in metres beyond the near plane ({NEAR_PLANE_M} m)"),
            });
        }
        Ok(())
    }
}

/// The cameras that saw the scene: one intrinsic model, camera-to-world poses.
#[derive(Clone, Copy, Debug)]
pub struct Views<'a> {
    /// The camera (its pinhole part is used: see [`crate::render_depth`]).
    pub camera: &'a PinholeCamera,
    /// Camera-to-world poses.
    pub trajectory: &'a Trajectory,
}

impl Views<'_> {
    /// Checks the camera (its fields are public, so it may not have come through
    /// [`PinholeCamera::new`]) and that there is a pose.
    fn validate(&self) -> Result<PinholeCamera, EvalError> {
        let c = self.camera;
        let camera = PinholeCamera::new(c.width, c.height, c.fx, c.fy, c.cx, c.cy, c.distortion)?;
        if self.trajectory.is_empty() {
            return Err(EvalError::NoPoses);
        }
        Ok(camera.without_distortion())
    }
}

/// Which faces of `mesh` are kept (see the module docs). Fails on a bad mesh, camera or
/// options, or when no face is kept (`role` names the mesh in errors).
pub fn visible_faces(
    mesh: &PlyMesh,
    views: &Views,
    options: &CullOptions,
    role: MeshRole,
) -> Result<Vec<bool>, EvalError> {
    options.validate()?;
    check_mesh(mesh, role)?;
    let camera = views.validate()?;
    let n = mesh.vertices.len();
    let seen = views
        .trajectory
        .poses
        .par_iter()
        .fold(
            || vec![false; n],
            |mut seen, pose| {
                mark_seen(mesh, &camera, &pose.world_from_cam, options, &mut seen);
                seen
            },
        )
        .reduce(
            || vec![false; n],
            |mut a, b| {
                a.iter_mut().zip(b).for_each(|(x, y)| *x |= y);
                a
            },
        );
    let kept: Vec<bool> = mesh.faces.iter().map(|f| f.iter().all(|&i| seen[i as usize])).collect();
    if !kept.iter().any(|&k| k) {
        return Err(EvalError::NothingSeen { role, faces: mesh.faces.len(), poses: views.trajectory.len() });
    }
    Ok(kept)
}

/// `mesh` with only the faces of [`visible_faces`] (vertices and their attributes unchanged).
pub fn cull_mesh(mesh: &PlyMesh, views: &Views, options: &CullOptions, role: MeshRole) -> Result<PlyMesh, EvalError> {
    let kept = visible_faces(mesh, views, options, role)?;
    let faces = mesh.faces.iter().zip(&kept).filter(|(_, &k)| k).map(|(f, _)| *f).collect();
    Ok(PlyMesh { faces, ..mesh.clone() })
}

/// Marks the vertices one camera sees.
fn mark_seen(mesh: &PlyMesh, camera: &PinholeCamera, world_from_cam: &Se3, options: &CullOptions, seen: &mut [bool]) {
    let depth = options.occlusion.then(|| render_depth(mesh, camera, world_from_cam));
    let cam_from_world = world_from_cam.inverse();
    for (v, s) in mesh.vertices.iter().zip(seen.iter_mut()) {
        if *s {
            continue;
        }
        let p = cam_from_world.transform_point(&Vec3::new(v[0] as f64, v[1] as f64, v[2] as f64));
        if !(p.z >= NEAR_PLANE_M && p.z <= options.max_depth_m) {
            continue;
        }
        // `camera` has no distortion (see `Views::validate`): the pinhole projection.
        let Some((u, w)) = camera.project(&p).filter(|&(u, w)| camera.contains(u, w)) else {
            continue;
        };
        *s = match &depth {
            None => true,
            Some(d) => unoccluded(d, u, w, p.z - options.occlusion_tolerance_m),
        };
    }
}

/// True if a pixel centre around `(u, v)` shows nothing or a depth of at least `min_depth`.
fn unoccluded(depth: &Image<f32>, u: f64, v: f64, min_depth: f64) -> bool {
    let (w, h) = (depth.width(), depth.height());
    // (u, v) is inside the image (with half a pixel of border), so the clamped floor is too.
    let (x0, y0) = (u.floor().clamp(0.0, (w - 1) as f64) as usize, v.floor().clamp(0.0, (h - 1) as f64) as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    [(x0, y0), (x1, y0), (x0, y1), (x1, y1)].iter().any(|&(x, y)| {
        let d = depth[(x, y)];
        d == 0.0 || d as f64 >= min_depth
    })
}
