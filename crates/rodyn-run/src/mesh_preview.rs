//! A picture of a mesh without any viewer: depth-rendered (rodyn-eval's z-buffer rasteriser)
//! from the first camera and from an overview point behind and above it, shaded by the normal
//! the depth image implies (Lambert, light from the eye), side by side.

use anyhow::{Context, Result};
use rodyn_eval::render_depth;
use rodyn_geom::{Distortion, Image, Mat3, PinholeCamera, Rgb8, Se3, So3, Vec3};
use rodyn_io::PlyMesh;
use std::path::Path;

/// Size of each panel, pixels.
const PANEL: (usize, usize) = (640, 480);

/// A look-at pose: camera at `eye` looking at `target` (x right, y down, z forward).
fn look_at(eye: Vec3, target: Vec3, up: Vec3) -> Se3 {
    let f = (target - eye).normalize();
    let mut x = f.cross(&-up);
    if x.norm() < 1e-9 {
        x = f.cross(&Vec3::new(1.0, 0.0, 0.0));
    }
    let x = x.normalize();
    let y = f.cross(&x);
    Se3::new(So3::from_matrix(&Mat3::from_columns(&[x, y, f])), eye)
}

/// One shaded panel of `mesh` from `world_from_cam`.
fn panel(mesh: &PlyMesh, camera: &PinholeCamera, world_from_cam: &Se3) -> Image<Rgb8> {
    let depth = render_depth(mesh, camera, world_from_cam);
    let (w, h) = (camera.width, camera.height);
    let point = |x: usize, y: usize| {
        let d = depth[(x, y)] as f64;
        (d > 0.0).then(|| Vec3::new((x as f64 - camera.cx) / camera.fx * d, (y as f64 - camera.cy) / camera.fy * d, d))
    };
    Image::from_fn(w, h, |x, y| {
        let Some(p) = point(x, y) else { return [235, 238, 242] };
        let (xl, xr, yu, yd) = (x.saturating_sub(1), (x + 1).min(w - 1), y.saturating_sub(1), (y + 1).min(h - 1));
        let n = match (point(xl, y), point(xr, y), point(x, yu), point(x, yd)) {
            (Some(a), Some(b), Some(c), Some(d)) => (b - a).cross(&(d - c)),
            _ => -p,
        };
        let n = if n.norm() > 0.0 { n.normalize() } else { Vec3::new(0.0, 0.0, -1.0) };
        let lambert = n.dot(&(-p.normalize())).abs();
        let shade = 0.25 + 0.75 * lambert;
        [(70.0 + 150.0 * shade) as u8, (80.0 + 150.0 * shade) as u8, (95.0 + 150.0 * shade) as u8]
    })
}

/// Writes the preview of `mesh` (world frame) seen from `first_view` (`world_from_cam` of the
/// run's first camera) to `path`.
pub fn write_mesh_preview(mesh: &PlyMesh, first_view: &Se3, path: &Path) -> Result<()> {
    let (w, h) = PANEL;
    let camera = PinholeCamera::new(
        w,
        h,
        0.8 * w as f64,
        0.8 * w as f64,
        (w as f64 - 1.0) / 2.0,
        (h as f64 - 1.0) / 2.0,
        Distortion::none(),
    )?;
    let n = mesh.vertices.len().max(1) as f64;
    let centroid =
        mesh.vertices.iter().fold(Vec3::zeros(), |a, v| a + Vec3::new(v[0] as f64, v[1] as f64, v[2] as f64)) / n;
    // The first camera's up is its -y; the overview stands 2.5 m behind it and 2 m above,
    // looking at the mesh's centroid.
    let up = first_view.rotation.rotate(&Vec3::new(0.0, -1.0, 0.0));
    let back = first_view.rotation.rotate(&Vec3::new(0.0, 0.0, -1.0));
    let eye = first_view.translation + back * 2.5 + up * 2.0;
    let overview = look_at(eye, centroid, up);
    let a = panel(mesh, &camera, first_view);
    let b = panel(mesh, &camera, &overview);
    let sheet = Image::from_fn(2 * w + 8, h, |x, y| {
        if x < w {
            a[(x, y)]
        } else if x >= w + 8 {
            b[(x - w - 8, y)]
        } else {
            [255, 255, 255]
        }
    });
    rodyn_io::image_io::write_rgb_png(path, &sheet).with_context(|| format!("writing {}", path.display()))
}
