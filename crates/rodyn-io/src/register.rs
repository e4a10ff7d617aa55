//! Depth registered to another camera: what a depth image measures, seen from the colour camera
//! beside it (a RealSense Viewer recording stores each sensor's own image).

use rodyn_geom::{Image, PinholeCamera, Se3, Vec3};

/// `depth_m` (metres, 0 where nothing was measured) of `depth_cam` as `colour_cam` sees it,
/// `colour_from_depth` apart. Each depth pixel's square, at its depth, is projected into the
/// colour image and fills the pixels it covers; where several land, the nearest is kept (what
/// stands in front hides what is behind). Lens distortion is not modelled: both cameras are
/// taken as pinholes.
pub fn register_depth(
    depth_m: &Image<f32>,
    depth_cam: &PinholeCamera,
    colour_cam: &PinholeCamera,
    colour_from_depth: &Se3,
) -> Image<f32> {
    let (w, h) = (colour_cam.width, colour_cam.height);
    let mut out = Image::filled(w, h, f32::INFINITY);
    let project = |u: f64, v: f64, d: f64| -> Option<(f64, f64, f64)> {
        let p = Vec3::new((u - depth_cam.cx) / depth_cam.fx * d, (v - depth_cam.cy) / depth_cam.fy * d, d);
        let q = colour_from_depth.transform_point(&p);
        (q.z > 1e-6)
            .then(|| (colour_cam.fx * q.x / q.z + colour_cam.cx, colour_cam.fy * q.y / q.z + colour_cam.cy, q.z))
    };
    for y in 0..depth_m.height() {
        for x in 0..depth_m.width() {
            let d = depth_m[(x, y)] as f64;
            if !(d.is_finite() && d > 0.0) {
                continue;
            }
            let (u, v) = (x as f64, y as f64);
            let (Some(a), Some(b)) = (project(u - 0.5, v - 0.5, d), project(u + 0.5, v + 0.5, d)) else { continue };
            let z = ((a.2 + b.2) / 2.0) as f32;
            // The colour pixels whose centres the projected square covers; the one its centre
            // falls in where it covers none (a colour image coarser than the depth).
            let span = |p: f64, q: f64, n: usize| -> Option<(usize, usize)> {
                let (lo, hi) = (p.min(q), p.max(q));
                let (mut first, mut last) = (lo.ceil(), hi.floor());
                if first > last {
                    (first, last) = (((lo + hi) / 2.0).round(), ((lo + hi) / 2.0).round());
                }
                (last >= 0.0 && first <= (n - 1) as f64)
                    .then(|| (first.max(0.0) as usize, last.min((n - 1) as f64) as usize))
            };
            let (Some((x0, x1)), Some((y0, y1))) = (span(a.0, b.0, w), span(a.1, b.1, h)) else { continue };
            for yy in y0..=y1 {
                for xx in x0..=x1 {
                    let cell = &mut out[(xx, yy)];
                    if z < *cell {
                        *cell = z;
                    }
                }
            }
        }
    }
    for v in out.data_mut() {
        if !v.is_finite() {
            *v = 0.0;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use rodyn_geom::{Distortion, So3};

    fn camera(w: usize, h: usize, f: f64) -> PinholeCamera {
        PinholeCamera::new(w, h, f, f, (w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0, Distortion::none()).unwrap()
    }

    #[test]
    fn a_wall_and_a_box_land_where_the_colour_camera_sees_them() {
        // The depth camera 5 cm to the colour camera's left (colour_from_depth moves points
        // -5 cm in x), a wall at 2 m and a box 1 m away in front of part of it.
        let (dcam, ccam) = (camera(80, 60, 60.0), camera(120, 90, 90.0));
        let depth =
            Image::from_fn(80, 60, |x, y| if (30..40).contains(&x) && (20..30).contains(&y) { 1.0 } else { 2.0 });
        let colour_from_depth = Se3::new(So3::identity(), Vec3::new(-0.05, 0.0, 0.0));
        let reg = register_depth(&depth, &dcam, &ccam, &colour_from_depth);
        // A colour pixel sees the wall or the box along its own ray: back-project it at the
        // depth found, move it into the depth camera, and it must land on that surface.
        let (mut checked, mut filled) = (0, 0);
        for y in 0..90 {
            for x in 0..120 {
                let z = reg[(x, y)] as f64;
                checked += 1;
                if z == 0.0 {
                    continue;
                }
                filled += 1;
                let p = Vec3::new((x as f64 - ccam.cx) / ccam.fx * z, (y as f64 - ccam.cy) / ccam.fy * z, z);
                let q = colour_from_depth.inverse().transform_point(&p);
                let (u, v) = (dcam.fx * q.x / q.z + dcam.cx, dcam.fy * q.y / q.z + dcam.cy);
                let (u, v) = (u.round().clamp(0.0, 79.0) as usize, v.round().clamp(0.0, 59.0) as usize);
                let near_edge = [(0i64, 0i64), (1, 0), (-1, 0), (0, 1), (0, -1)].iter().any(|(dx, dy)| {
                    let (a, b) = ((u as i64 + dx).clamp(0, 79) as usize, (v as i64 + dy).clamp(0, 59) as usize);
                    depth[(a, b)] != depth[(u, v)]
                });
                if !near_edge {
                    assert!(
                        (q.z - depth[(u, v)] as f64).abs() < 1e-3,
                        "pixel ({x}, {y}): {z} m lands on {}",
                        depth[(u, v)]
                    );
                }
            }
        }
        // The upsampled depth leaves no holes inside the wall (the box's shadow on it aside).
        assert!(filled as f64 > 0.9 * checked as f64, "{filled} of {checked} filled");
        // The box hides the wall behind it; it shifts by f x 5 cm / 1 m = 4.5 colour pixels
        // (the wall by 2.25).
        let box_centre = (ccam.fx * (35.0 - 0.5 - dcam.cx) / dcam.fx - 0.05 * ccam.fx + ccam.cx).round() as usize;
        assert_eq!(reg[(box_centre, 37)], 1.0);
        // Nothing measured, nothing registered.
        let empty = register_depth(&Image::filled(80, 60, 0.0), &dcam, &ccam, &colour_from_depth);
        assert!(empty.data().iter().all(|&v| v == 0.0));
    }
}
