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
//! That decides visibility at the resolution of the vertices: fine for a marching-cubes mesh
//! (edges below a voxel), but a coarse mesh would lose every face with a corner out of view (the
//! synthetic rooms' ground truth has walls of two triangles). So [`cull_mesh`] first splits every
//! face whose longest edge exceeds [`CullOptions::max_edge_m`] into `n^2` similar triangles,
//! `n = ceil(longest edge / max_edge_m)` ([`subdivide`]); meshes with short edges are unchanged.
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
    /// Faces with a longer edge are subdivided before culling, metres (see the module docs).
    /// 10 cm: above the longest edge of a marching-cubes mesh with voxels up to 5.7 cm (its
    /// triangles span at most a voxel's diagonal, sqrt(3) voxels), which stays as it is; a
    /// coarse mesh is culled to within about 10 cm of the view's borders. Infinite: never.
    pub max_edge_m: f64,
}

impl Default for CullOptions {
    fn default() -> Self {
        Self {
            occlusion: true,
            occlusion_tolerance_m: 0.03,
            max_depth_m: f64::INFINITY,
            cull_ground_truth: false,
            max_edge_m: 0.1,
        }
    }
}

/// Most faces [`subdivide`] makes: 20 million (about 0.7 GB with their vertices); beyond it the
/// edge length is too small for the mesh, and the error says so instead of running out of memory.
pub const MAX_SUBDIVIDED_FACES: usize = 20_000_000;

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
        let e = self.max_edge_m;
        if e.is_nan() || e <= 0.0 {
            return Err(EvalError::InvalidOption {
                field: "max_edge_m",
                message: format!("{e} is not a positive length in metres (infinite: no subdivision)"),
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

/// `mesh`, subdivided to `options.max_edge_m` ([`subdivide`]), with only the faces of
/// [`visible_faces`]. Vertices are kept as they are (unreferenced ones too).
pub fn cull_mesh(mesh: &PlyMesh, views: &Views, options: &CullOptions, role: MeshRole) -> Result<PlyMesh, EvalError> {
    options.validate()?;
    check_mesh(mesh, role)?;
    let fine = subdivide(mesh, options.max_edge_m, role)?;
    // An error names the faces the caller gave, not the subdivided ones.
    let kept = visible_faces(&fine, views, options, role).map_err(|e| match e {
        EvalError::NothingSeen { role, poses, .. } => EvalError::NothingSeen { role, faces: mesh.faces.len(), poses },
        e => e,
    })?;
    let faces = fine.faces.iter().zip(&kept).filter(|(_, &k)| k).map(|(f, _)| *f).collect();
    Ok(PlyMesh { faces, ..fine })
}

/// Splits every face of `mesh` whose longest edge exceeds `max_edge_m` into `n^2` similar
/// triangles (a barycentric grid with `n = ceil(longest / max_edge_m)` steps per edge); other
/// faces are kept. New vertices are appended per face (neighbouring faces do not share them, so
/// a rendering may show cracks of a pixel, which can only make a hidden vertex count as seen).
/// Normals and colours are dropped if any face is split. Fails on a bad mesh or when more than
/// [`MAX_SUBDIVIDED_FACES`] faces would result.
pub fn subdivide(mesh: &PlyMesh, max_edge_m: f64, role: MeshRole) -> Result<PlyMesh, EvalError> {
    check_mesh(mesh, role)?;
    let corner = |i: u32| {
        let v = mesh.vertices[i as usize];
        Vec3::new(v[0] as f64, v[1] as f64, v[2] as f64)
    };
    let steps: Vec<usize> = mesh
        .faces
        .iter()
        .map(|f| {
            let [a, b, c] = f.map(corner);
            let longest = (b - a).norm().max((c - b).norm()).max((a - c).norm());
            // At least 1; the cast saturates for absurd ratios, caught by the count below.
            (longest / max_edge_m).ceil().max(1.0) as usize
        })
        .collect();
    let total = steps.iter().try_fold(0usize, |acc, &n| acc.checked_add(n.checked_mul(n)?));
    match total {
        Some(t) if t == mesh.faces.len() => return Ok(mesh.clone()),
        Some(t) if t <= MAX_SUBDIVIDED_FACES => {}
        _ => {
            return Err(EvalError::InvalidOption {
                field: "max_edge_m",
                message: format!(
                    "{max_edge_m} m would split {role} into more than {MAX_SUBDIVIDED_FACES} faces; use a longer edge"
                ),
            })
        }
    }
    let mut out = PlyMesh { vertices: mesh.vertices.clone(), faces: Vec::new(), ..Default::default() };
    for (f, &n) in mesh.faces.iter().zip(&steps) {
        if n == 1 {
            out.faces.push(*f);
            continue;
        }
        let [a, b, c] = f.map(corner);
        // Grid vertex (i, j), i + j <= n: a + (b - a) i / n + (c - a) j / n; corners reuse theirs.
        let mut index = vec![0u32; (n + 1) * (n + 2) / 2];
        let row_start = |j: usize| j * (n + 1) - j * (j.saturating_sub(1)) / 2;
        let mut next = out.vertices.len() as u32;
        for j in 0..=n {
            for i in 0..=(n - j) {
                let id = match (i, j) {
                    (0, 0) => f[0],
                    (i, 0) if i == n => f[1],
                    (0, j) if j == n => f[2],
                    _ => {
                        let p = a + (b - a) * (i as f64 / n as f64) + (c - a) * (j as f64 / n as f64);
                        out.vertices.push([p.x as f32, p.y as f32, p.z as f32]);
                        next += 1;
                        next - 1
                    }
                };
                index[row_start(j) + i] = id;
            }
        }
        let at = |i: usize, j: usize| index[row_start(j) + i];
        for j in 0..n {
            for i in 0..(n - j) {
                out.faces.push([at(i, j), at(i + 1, j), at(i, j + 1)]);
                if i + j + 1 < n {
                    out.faces.push([at(i + 1, j), at(i + 1, j + 1), at(i, j + 1)]);
                }
            }
        }
    }
    Ok(out)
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::{triangle_area, triangles};

    fn normal(t: &[[f64; 3]; 3]) -> Vec3 {
        let p = t.map(|v| Vec3::new(v[0], v[1], v[2]));
        (p[1] - p[0]).cross(&(p[2] - p[0]))
    }

    #[test]
    fn subdivision_keeps_the_surface_and_orientation_and_bounds_edges() {
        let mesh = PlyMesh {
            vertices: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.02, 0.0, 0.5], [0.0, 0.0, 0.52]],
            faces: vec![[0, 1, 2], [3, 4, 0]],
            ..Default::default()
        };
        let fine = subdivide(&mesh, 0.1, MeshRole::Mesh).unwrap();
        // Longest edges sqrt(2) and 0.52: n = 15 and 6.
        assert_eq!(fine.faces.len(), 15 * 15 + 6 * 6);
        let (before, after) = (triangles(&mesh, MeshRole::Mesh).unwrap(), triangles(&fine, MeshRole::Mesh).unwrap());
        let area = |t: &[[[f64; 3]; 3]]| t.iter().map(triangle_area).sum::<f64>();
        // f32 vertices: relative rounding 6e-8 per coordinate.
        assert!((area(&before) - area(&after)).abs() < 1e-6, "{} {}", area(&before), area(&after));
        let n0 = normal(&before[0]).normalize();
        for t in &after[..225] {
            assert!(normal(t).normalize().dot(&n0) > 1.0 - 1e-9 && t.iter().all(|v| v[2] == 0.0));
            for k in 0..3 {
                let e = Vec3::from(t[k]) - Vec3::from(t[(k + 1) % 3]);
                assert!(e.norm() <= 0.1 + 1e-6);
            }
        }
        // Short edges only: unchanged (attributes too).
        assert_eq!(subdivide(&mesh, 2.0, MeshRole::Mesh).unwrap(), mesh);
        assert_eq!(subdivide(&mesh, f64::INFINITY, MeshRole::Mesh).unwrap(), mesh);
        let e = subdivide(&mesh, 1e-9, MeshRole::Estimate).unwrap_err();
        assert!(e.to_string().contains("`max_edge_m`") && e.to_string().contains("the estimated mesh"), "{e}");
    }
}
