//! Depth images of a triangle mesh: a z-buffer rasteriser.
//!
//! Each face is moved into the camera frame, clipped against the near plane
//! `z = NEAR_PLANE_M` (Sutherland-Hodgman against one plane: a triangle becomes 0, 1 or 2
//! triangles), projected with the pinhole intrinsics, and drawn at every pixel centre
//! (integer coordinates, as rodyn's cameras) inside it or on its edges. Depth is along z and
//! interpolated as `1/z`, linear in the image for a planar face, so it is exact at every
//! pixel centre up to rounding. Coverage is watertight: the edge functions
//! `E(p) = A x + B y + C` of an edge shared by two faces are exact negatives of each other, so
//! a pixel centre on it is in at least one of them.
//!
//! Lens distortion is ignored (the pinhole part is used): the images rodyn tracks on are the
//! undistorted ones (rodyn-slam's preprocessing), and a distorted camera would curve the edges.

use rodyn_geom::{Image, PinholeCamera, Se3, Vec3};
use rodyn_io::PlyMesh;

/// Nearest depth drawn, metres: faces are clipped here, 1 cm (no depth sensor sees nearer;
/// clipping keeps the projection of faces that reach behind the camera finite).
pub const NEAR_PLANE_M: f64 = 0.01;

/// The depth image (metres along z, `0.0` where no face is seen) of `mesh` from a camera at
/// `world_from_cam`. Faces with an index past the vertex list or a non-finite vertex are
/// skipped, as are faces seen edge-on; the result has the camera's size.
pub fn render_depth(mesh: &PlyMesh, camera: &PinholeCamera, world_from_cam: &Se3) -> Image<f32> {
    let cam_from_world = world_from_cam.inverse();
    let in_cam: Vec<Vec3> = mesh
        .vertices
        .iter()
        .map(|v| cam_from_world.transform_point(&Vec3::new(v[0] as f64, v[1] as f64, v[2] as f64)))
        .collect();
    let mut zbuf = Image::filled(camera.width, camera.height, f32::INFINITY);
    for face in &mesh.faces {
        let corners = face.map(|i| in_cam.get(i as usize).copied());
        if let [Some(a), Some(b), Some(c)] = corners {
            if [a, b, c].iter().all(|p| p.iter().all(|x| x.is_finite())) {
                draw_clipped(&mut zbuf, camera, [a, b, c]);
            }
        }
    }
    for d in zbuf.data_mut() {
        if d.is_infinite() {
            *d = 0.0;
        }
    }
    zbuf
}

/// Clips a camera-frame triangle at the near plane and draws what is left.
fn draw_clipped(zbuf: &mut Image<f32>, camera: &PinholeCamera, tri: [Vec3; 3]) {
    let inside = tri.map(|p| p.z >= NEAR_PLANE_M);
    if inside.iter().all(|&i| i) {
        draw(zbuf, camera, &tri);
        return;
    }
    if !inside.iter().any(|&i| i) {
        return;
    }
    // At most 4 corners remain after clipping a triangle by one plane.
    let mut poly: [Vec3; 4] = [Vec3::zeros(); 4];
    let mut n = 0;
    for k in 0..3 {
        let (p, q) = (tri[k], tri[(k + 1) % 3]);
        if inside[k] {
            poly[n] = p;
            n += 1;
        }
        if inside[k] != inside[(k + 1) % 3] {
            // Computed from the edge's corners in a fixed order, so a shared edge gets the same point.
            let (a, b) = if inside[k] { (p, q) } else { (q, p) };
            let t = (NEAR_PLANE_M - a.z) / (b.z - a.z);
            let mut x = a + (b - a) * t;
            x.z = NEAR_PLANE_M;
            poly[n] = x;
            n += 1;
        }
    }
    for k in 1..n.saturating_sub(1) {
        draw(zbuf, camera, &[poly[0], poly[k], poly[k + 1]]);
    }
}

/// Edge function coefficients of the edge `a -> b`: `E(p) = A p.x + B p.y + C`, positive on
/// the left. Swapping `a` and `b` negates all three exactly.
fn edge(a: [f64; 2], b: [f64; 2]) -> [f64; 3] {
    [a[1] - b[1], b[0] - a[0], a[0] * b[1] - a[1] * b[0]]
}

/// Draws a triangle whose corners are all in front of the near plane.
fn draw(zbuf: &mut Image<f32>, camera: &PinholeCamera, tri: &[Vec3; 3]) {
    let s = tri.map(|p| [camera.fx * (p.x / p.z) + camera.cx, camera.fy * (p.y / p.z) + camera.cy]);
    let inv_z = tri.map(|p| 1.0 / p.z);
    if !s.iter().flatten().all(|c| c.is_finite()) {
        return;
    }
    // e[k] is the edge opposite corner k: e[k](p) / area is corner k's barycentric weight.
    let e = [edge(s[1], s[2]), edge(s[2], s[0]), edge(s[0], s[1])];
    let area = e[2][0] * s[2][0] + e[2][1] * s[2][1] + e[2][2];
    if !(area.is_finite() && area.abs() > 1e-12) {
        return;
    }
    let sign = area.signum();
    let (w, h) = (zbuf.width(), zbuf.height());
    let (min_x, max_x) = (s[0][0].min(s[1][0]).min(s[2][0]), s[0][0].max(s[1][0]).max(s[2][0]));
    let (min_y, max_y) = (s[0][1].min(s[1][1]).min(s[2][1]), s[0][1].max(s[1][1]).max(s[2][1]));
    let x0 = min_x.ceil().max(0.0);
    let x1 = max_x.floor().min(w as f64 - 1.0);
    let y0 = min_y.ceil().max(0.0);
    let y1 = max_y.floor().min(h as f64 - 1.0);
    if x0 > x1 || y0 > y1 {
        return;
    }
    let (x0, x1, y0, y1) = (x0 as usize, x1 as usize, y0 as usize, y1 as usize);
    let data = zbuf.data_mut();
    for y in y0..=y1 {
        let py = y as f64;
        let row = &mut data[y * w..(y + 1) * w];
        for (x, d) in row.iter_mut().enumerate().take(x1 + 1).skip(x0) {
            let px = x as f64;
            let b = e.map(|c| (c[0] * px + c[1] * py + c[2]) * sign);
            if b[0] >= 0.0 && b[1] >= 0.0 && b[2] >= 0.0 {
                let z = (area.abs() / (b[0] * inv_z[0] + b[1] * inv_z[1] + b[2] * inv_z[2])) as f32;
                if z < *d {
                    *d = z;
                }
            }
        }
    }
}

/// The plain twin of [`render_depth`]: for every pixel centre, the nearest intersection of its
/// ray with every face (Moller-Trumbore), beyond the near plane.
pub fn render_depth_ray_cast(mesh: &PlyMesh, camera: &PinholeCamera, world_from_cam: &Se3) -> Image<f32> {
    let cam_from_world = world_from_cam.inverse();
    let tris: Vec<[Vec3; 3]> = mesh
        .faces
        .iter()
        .filter_map(|f| {
            let v = |i: u32| mesh.vertices.get(i as usize).map(|v| Vec3::new(v[0] as f64, v[1] as f64, v[2] as f64));
            Some([v(f[0])?, v(f[1])?, v(f[2])?].map(|p| cam_from_world.transform_point(&p)))
        })
        .collect();
    Image::from_fn(camera.width, camera.height, |x, y| {
        let dir = Vec3::new((x as f64 - camera.cx) / camera.fx, (y as f64 - camera.cy) / camera.fy, 1.0);
        let mut best = f64::INFINITY;
        for [a, b, c] in &tris {
            let (e1, e2) = (b - a, c - a);
            let pv = dir.cross(&e2);
            let det = e1.dot(&pv);
            if det.abs() < 1e-15 {
                continue;
            }
            let tv = -a;
            let u = tv.dot(&pv) / det;
            let qv = tv.cross(&e1);
            let v = dir.dot(&qv) / det;
            let t = e2.dot(&qv) / det;
            // With dir.z = 1, the ray parameter t is the depth.
            if u >= 0.0 && v >= 0.0 && u + v <= 1.0 && t >= NEAR_PLANE_M && t < best {
                best = t;
            }
        }
        if best.is_finite() {
            best as f32
        } else {
            0.0
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rodyn_geom::{Distortion, So3, Vec6};

    /// Rounding of depth: f32 storage (6e-8 relative) of depths up to a few metres, plus the f64
    /// interpolation; 1e-6 m is 100x above what was measured.
    const DEPTH_TOL_M: f32 = 1e-6;

    fn camera() -> PinholeCamera {
        PinholeCamera::new(64, 48, 50.0, 52.0, 31.7, 23.4, Distortion::none()).unwrap()
    }

    /// A grid of `n x n` squares (two triangles each) spanning `[-s, s]^2` at `z`.
    pub(crate) fn grid(n: usize, s: f32, z: f32) -> PlyMesh {
        let mut m = PlyMesh::default();
        for j in 0..=n {
            for i in 0..=n {
                let t = |k: usize| -s + 2.0 * s * k as f32 / n as f32;
                m.vertices.push([t(i), t(j), z]);
            }
        }
        let id = |i: usize, j: usize| (j * (n + 1) + i) as u32;
        for j in 0..n {
            for i in 0..n {
                m.faces.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                m.faces.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
        m
    }

    #[test]
    fn a_plane_facing_the_camera_has_its_depth_everywhere_and_no_holes() {
        let depth = render_depth(&grid(37, 5.0, 2.0), &camera(), &Se3::identity());
        assert!(depth.data().iter().all(|&d| (d - 2.0).abs() < DEPTH_TOL_M), "holes or wrong depth");
    }

    #[test]
    fn a_tilted_plane_has_the_analytic_depth_and_matches_the_ray_caster() {
        let world_from_cam = Se3::exp(&Vec6::new(0.1, -0.2, -1.0, 0.3, -0.2, 0.1));
        let mesh = grid(23, 3.0, 1.5);
        let cam = camera();
        let depth = render_depth(&mesh, &cam, &world_from_cam);
        let twin = render_depth_ray_cast(&mesh, &cam, &world_from_cam);
        // Plane z_world = 1.5: along the ray of pixel (x, y) from the camera centre c,
        // point = c + d R r, so d = (1.5 - c.z) / (R r).z.
        let (r, c) = (world_from_cam.rotation.matrix(), world_from_cam.translation);
        let mut covered = 0;
        for y in 0..cam.height {
            for x in 0..cam.width {
                let ray = Vec3::new((x as f64 - cam.cx) / cam.fx, (y as f64 - cam.cy) / cam.fy, 1.0);
                let d = (1.5 - c.z) / (r * ray).z;
                let inside = (c + r * ray * d).xy().abs().max() < 3.0 - 1e-6;
                if d > 0.0 && inside {
                    assert!((depth[(x, y)] as f64 - d).abs() < DEPTH_TOL_M as f64, "({x}, {y})");
                    covered += 1;
                }
                // The twin agrees wherever it hits (the rasteriser may also hit on an edge).
                if twin[(x, y)] > 0.0 {
                    assert!((depth[(x, y)] - twin[(x, y)]).abs() < DEPTH_TOL_M, "({x}, {y})");
                }
            }
        }
        assert!(covered > 1000, "{covered}");
    }

    #[test]
    fn nearest_surface_wins_and_faces_behind_or_crossing_the_camera_are_handled() {
        let cam = camera();
        // A small near square in front of a big far plane.
        let mut mesh = grid(4, 10.0, 4.0);
        let near = grid(2, 0.5, 1.0);
        let off = mesh.vertices.len() as u32;
        mesh.vertices.extend(&near.vertices);
        mesh.faces.extend(near.faces.iter().map(|f| f.map(|i| i + off)));
        // A plane behind the camera, and a huge triangle through the camera plane.
        let off = mesh.vertices.len() as u32;
        mesh.vertices.extend([[-1.0, -1.0, -2.0], [1.0, -1.0, -2.0], [0.0, 1.0, -2.0]]);
        mesh.vertices.extend([[-100.0, 3.0, -50.0], [100.0, 3.0, -50.0], [0.0, 3.0, 50.0]]);
        mesh.faces.extend([[off, off + 1, off + 2], [off + 3, off + 4, off + 5]]);
        let depth = render_depth(&mesh, &cam, &Se3::identity());
        let twin = render_depth_ray_cast(&mesh, &cam, &Se3::identity());
        // The square's centre pixel sees it; the corners see the far plane.
        assert!((depth[(32, 23)] - 1.0).abs() < DEPTH_TOL_M);
        assert!((depth[(0, 0)] - 4.0).abs() < DEPTH_TOL_M);
        let mut edge_pixels = 0;
        for (a, b) in depth.data().iter().zip(twin.data()) {
            assert!(a.is_finite() && (*a == 0.0 || *a >= NEAR_PLANE_M as f32));
            if (a - b).abs() >= DEPTH_TOL_M {
                edge_pixels += 1;
            }
        }
        // Only pixel centres exactly on the near square's border may differ (the rasteriser
        // includes edges, the twin's barycentric test may round them out).
        assert!(edge_pixels <= 4 * 52, "{edge_pixels}");
        // The huge triangle at y = 3 (below the camera) crosses z = 0: clipped, it fills the
        // lower rows where it is farther than 3 fy / (h - cy) ~ 6.3 m, as the ray caster says.
        let mut floor = PlyMesh { vertices: mesh.vertices[mesh.vertices.len() - 3..].to_vec(), ..Default::default() };
        floor.faces.push([0, 1, 2]);
        let d = render_depth(&floor, &cam, &Se3::identity());
        let t = render_depth_ray_cast(&floor, &cam, &Se3::identity());
        assert!(d.data().iter().any(|&v| v > 0.0));
        assert!(d.data().iter().zip(t.data()).all(|(a, b)| (a - b).abs() < 1e-4 * b.max(1.0)));
    }

    #[test]
    fn bad_faces_are_skipped_not_a_panic() {
        let mut mesh = grid(2, 1.0, 2.0);
        mesh.faces.push([0, 1, 999]);
        mesh.vertices[0] = [f32::NAN, 0.0, 0.0];
        let d = render_depth(&mesh, &camera(), &Se3::new(So3::identity(), Vec3::new(0.0, 0.0, 0.0)));
        assert!(d.data().iter().all(|v| v.is_finite()));
        let empty = render_depth(&PlyMesh::default(), &camera(), &Se3::identity());
        assert!(empty.data().iter().all(|&v| v == 0.0));
        // A camera built around the checks (zero focal length): nothing drawn, no panic.
        let bad = PinholeCamera { fx: 0.0, ..camera() };
        assert!(render_depth(&grid(2, 1.0, 2.0), &bad, &Se3::identity()).data().iter().all(|&v| v == 0.0));
    }
}
