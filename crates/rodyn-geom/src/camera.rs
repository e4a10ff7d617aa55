//! Pinhole camera with Brown-Conrady distortion.

use crate::{Image, Rgb8, Vec3};

/// Errors from camera construction.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CameraError {
    /// A parameter is out of range.
    #[error("camera parameter `{field}` = {value} is invalid: {expected}")]
    InvalidParameter {
        /// Parameter name.
        field: &'static str,
        /// Its value.
        value: f64,
        /// What was expected.
        expected: &'static str,
    },
}

/// Brown-Conrady (OpenCV) lens distortion coefficients.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Distortion {
    /// Radial r^2 coefficient.
    pub k1: f64,
    /// Radial r^4 coefficient.
    pub k2: f64,
    /// Tangential coefficient 1.
    pub p1: f64,
    /// Tangential coefficient 2.
    pub p2: f64,
    /// Radial r^6 coefficient.
    pub k3: f64,
}

impl Distortion {
    /// No distortion.
    pub fn none() -> Self {
        Self::default()
    }

    /// True if every coefficient is zero.
    pub fn is_none(&self) -> bool {
        *self == Self::default()
    }

    /// Distorts normalised image coordinates `(x, y) = (X/Z, Y/Z)`.
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let xd = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
        (xd, yd)
    }

    /// Jacobian of [`Distortion::distort`] at `(x, y)`: `[[dxd/dx, dxd/dy], [dyd/dx, dyd/dy]]`
    /// (the Newton step of [`Distortion::undistort`]).
    pub(crate) fn jacobian(&self, x: f64, y: f64) -> [[f64; 2]; 2] {
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        // d radial / d x = dradial * x (and likewise for y), as d r2 / d x = 2 x.
        let dradial = 2.0 * (self.k1 + r2 * (2.0 * self.k2 + 3.0 * r2 * self.k3));
        let j00 = radial + x * dradial * x + 2.0 * self.p1 * y + 6.0 * self.p2 * x;
        let j01 = x * dradial * y + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
        let j10 = y * dradial * x + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
        let j11 = radial + y * dradial * y + 6.0 * self.p1 * y + 2.0 * self.p2 * x;
        [[j00, j01], [j10, j11]]
    }

    /// Inverts [`Distortion::distort`] by Newton's method; `None` if it does not converge
    /// (far outside the calibrated field of view).
    pub fn undistort(&self, xd: f64, yd: f64) -> Option<(f64, f64)> {
        if self.is_none() {
            return Some((xd, yd));
        }
        let (mut x, mut y) = (xd, yd);
        for _ in 0..50 {
            let (fx, fy) = self.distort(x, y);
            let (ex, ey) = (fx - xd, fy - yd);
            if ex * ex + ey * ey < 1e-28 {
                return Some((x, y));
            }
            let [[j00, j01], [j10, j11]] = self.jacobian(x, y);
            let det = j00 * j11 - j01 * j10;
            if !det.is_finite() || det.abs() < 1e-12 {
                return None;
            }
            x -= (j11 * ex - j01 * ey) / det;
            y -= (-j10 * ex + j00 * ey) / det;
        }
        let (fx, fy) = self.distort(x, y);
        ((fx - xd).hypot(fy - yd) < 1e-9).then_some((x, y))
    }
}

/// The largest image side a camera may have (pixels): sizes stay far from overflowing `w * h`.
pub const MAX_IMAGE_SIDE: usize = 32768;

/// A pinhole camera: `u = fx * x_d + cx`, `v = fy * y_d + cy`, where `(x_d, y_d)` are the
/// distorted normalised coordinates of a point in the camera frame (x right, y down, z forward).
/// Pixel centres are at integer coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PinholeCamera {
    /// Image width in pixels.
    pub width: usize,
    /// Image height in pixels.
    pub height: usize,
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Lens distortion.
    pub distortion: Distortion,
}

impl PinholeCamera {
    /// A camera; checks that the size and focal lengths are positive and all values finite.
    pub fn new(
        width: usize,
        height: usize,
        fx: f64,
        fy: f64,
        cx: f64,
        cy: f64,
        distortion: Distortion,
    ) -> Result<Self, CameraError> {
        let finite = |field: &'static str, value: f64| {
            if value.is_finite() {
                Ok(())
            } else {
                Err(CameraError::InvalidParameter { field, value, expected: "a finite number" })
            }
        };
        for (field, value) in [("cx", cx), ("cy", cy), ("k1", distortion.k1), ("k2", distortion.k2)] {
            finite(field, value)?;
        }
        for (field, value) in [("p1", distortion.p1), ("p2", distortion.p2), ("k3", distortion.k3)] {
            finite(field, value)?;
        }
        for (field, value) in [("fx", fx), ("fy", fy)] {
            if !(value.is_finite() && value > 0.0) {
                return Err(CameraError::InvalidParameter {
                    field,
                    value,
                    expected: "a positive focal length in pixels",
                });
            }
        }
        for (field, value) in [("width", width), ("height", height)] {
            if value == 0 || value > MAX_IMAGE_SIDE {
                return Err(CameraError::InvalidParameter {
                    field,
                    value: value as f64,
                    expected: "an image size in 1..=32768 pixels",
                });
            }
        }
        Ok(Self { width, height, fx, fy, cx, cy, distortion })
    }

    /// Projects a point in the camera frame to pixel coordinates (with distortion); `None` if it
    /// is not in front of the camera. The pixel may lie outside the image: see [`Self::contains`].
    pub fn project(&self, point_in_cam: &Vec3) -> Option<(f64, f64)> {
        if point_in_cam.z.is_nan() || point_in_cam.z <= 1e-12 {
            return None;
        }
        let (x, y) = (point_in_cam.x / point_in_cam.z, point_in_cam.y / point_in_cam.z);
        let (xd, yd) = self.distortion.distort(x, y);
        Some((self.fx * xd + self.cx, self.fy * yd + self.cy))
    }

    /// The ray through pixel `(u, v)` as normalised coordinates `(x, y)` with `z = 1` (undoing
    /// the distortion); `None` if undistortion fails.
    pub fn unproject_normalized(&self, u: f64, v: f64) -> Option<(f64, f64)> {
        let xd = (u - self.cx) / self.fx;
        let yd = (v - self.cy) / self.fy;
        self.distortion.undistort(xd, yd)
    }

    /// The point at depth `depth_m` (along z, as depth cameras measure) seen at pixel `(u, v)`.
    pub fn unproject(&self, u: f64, v: f64, depth_m: f64) -> Option<Vec3> {
        let (x, y) = self.unproject_normalized(u, v)?;
        Some(Vec3::new(x * depth_m, y * depth_m, depth_m))
    }

    /// True if pixel coordinates lie inside the image (pixel centres 0..w-1, with half a pixel
    /// of border).
    pub fn contains(&self, u: f64, v: f64) -> bool {
        u >= -0.5 && v >= -0.5 && u < self.width as f64 - 0.5 && v < self.height as f64 - 0.5
    }

    /// The pixel `(x, y)` nearest to where a point in the camera frame projects, if it is in
    /// front of the camera and inside the image ([`Self::project`], [`Self::contains`]).
    pub fn nearest_pixel(&self, point_in_cam: &Vec3) -> Option<(usize, usize)> {
        let (u, v) = self.project(point_in_cam)?;
        if !self.contains(u, v) {
            return None;
        }
        // (u, v >= -0.5: a rounded -0 or -1 saturates to 0.)
        Some(((u.round() as usize).min(self.width - 1), (v.round() as usize).min(self.height - 1)))
    }

    /// The same camera without distortion (what [`UndistortMap`] produces images for).
    pub fn without_distortion(&self) -> Self {
        Self { distortion: Distortion::none(), ..*self }
    }

    /// Intrinsics for the image resized to `new_width x new_height` (pixel-centre convention:
    /// `c' = (c + 0.5) * s - 0.5`).
    pub fn scaled(&self, new_width: usize, new_height: usize) -> Result<Self, CameraError> {
        let sx = new_width as f64 / self.width as f64;
        let sy = new_height as f64 / self.height as f64;
        Self::new(
            new_width,
            new_height,
            self.fx * sx,
            self.fy * sy,
            (self.cx + 0.5) * sx - 0.5,
            (self.cy + 0.5) * sy - 0.5,
            self.distortion,
        )
    }

    /// Intrinsics for the image cropped by `border` pixels on every side.
    pub fn cropped(&self, border: usize) -> Result<Self, CameraError> {
        // Saturating: `2 * border` overflowed (a panic in debug builds) for a border >= 2^63.
        if border.saturating_mul(2) >= self.width || border.saturating_mul(2) >= self.height {
            return Err(CameraError::InvalidParameter {
                field: "crop border",
                value: border as f64,
                expected: "less than half the image size",
            });
        }
        Self::new(
            self.width - 2 * border,
            self.height - 2 * border,
            self.fx,
            self.fy,
            self.cx - border as f64,
            self.cy - border as f64,
            self.distortion,
        )
    }
}

/// A precomputed resampling from a distorted image to the undistorted pinhole image with the
/// same intrinsics (`camera.without_distortion()`): for every output pixel, where to read in
/// the input.
#[derive(Clone, Debug)]
pub struct UndistortMap {
    width: usize,
    height: usize,
    /// Source coordinates (u, v) per output pixel; NaN where the source is outside.
    source: Vec<(f32, f32)>,
}

impl UndistortMap {
    /// Builds the map for `camera`.
    pub fn new(camera: &PinholeCamera) -> Self {
        let (w, h) = (camera.width, camera.height);
        let mut source = Vec::with_capacity(w * h);
        for v in 0..h {
            for u in 0..w {
                let x = (u as f64 - camera.cx) / camera.fx;
                let y = (v as f64 - camera.cy) / camera.fy;
                let (xd, yd) = camera.distortion.distort(x, y);
                let (su, sv) = (camera.fx * xd + camera.cx, camera.fy * yd + camera.cy);
                if camera.contains(su, sv) {
                    source.push((su as f32, sv as f32));
                } else {
                    source.push((f32::NAN, f32::NAN));
                }
            }
        }
        Self { width: w, height: h, source }
    }

    fn check<T>(&self, img: &Image<T>) -> bool {
        img.width() == self.width && img.height() == self.height
    }

    /// Undistorts a colour image (bilinear; black outside). Returns `None` on a size mismatch.
    pub fn apply_rgb(&self, img: &Image<Rgb8>) -> Option<Image<Rgb8>> {
        if !self.check(img) {
            return None;
        }
        let data = self
            .source
            .iter()
            .map(|&(u, v)| {
                let (u, v) = (clamp_edge(u, self.width), clamp_edge(v, self.height));
                img.sample_bilinear(u, v).unwrap_or([0, 0, 0])
            })
            .collect();
        Image::from_vec(self.width, self.height, data).ok()
    }
}

/// Clamps a source coordinate in the half-pixel border onto the outermost pixel centre.
fn clamp_edge(c: f32, size: usize) -> f64 {
    if c.is_nan() {
        return f64::NAN;
    }
    (c as f64).clamp(0.0, (size - 1) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fr1() -> PinholeCamera {
        let d = Distortion { k1: 0.2624, k2: -0.9531, p1: -0.0054, p2: 0.0026, k3: 1.1633 };
        PinholeCamera::new(640, 480, 517.3, 516.5, 318.6, 255.3, d).unwrap()
    }

    #[test]
    fn project_unproject_round_trip_with_distortion() {
        let cam = fr1();
        for &(u, v) in &[(0.0, 0.0), (320.0, 240.0), (639.0, 479.0), (100.5, 400.25)] {
            let p = cam.unproject(u, v, 2.5).unwrap();
            assert!((p.z - 2.5).abs() < 1e-12);
            let (u2, v2) = cam.project(&p).unwrap();
            assert!((u2 - u).abs() < 1e-8 && (v2 - v).abs() < 1e-8, "{u},{v} -> {u2},{v2}");
        }
        assert!(cam.project(&Vec3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn nearest_pixel_rounds_and_stays_inside() {
        let cam = PinholeCamera::new(80, 60, 70.0, 70.0, 40.0, 30.0, Distortion::none()).unwrap();
        let at = |u: f64, v: f64| cam.nearest_pixel(&Vec3::new((u - 40.0) / 70.0, (v - 30.0) / 70.0, 1.0));
        assert_eq!(at(50.4, 40.6), Some((50, 41)));
        assert_eq!((at(-0.49, 0.0), at(79.49, 59.49)), (Some((0, 0)), Some((79, 59))));
        assert_eq!((at(-0.51, 0.0), at(79.5, 0.0)), (None, None));
        assert_eq!(cam.nearest_pixel(&Vec3::new(0.0, 0.0, -1.0)), None);
    }

    /// Central-difference step for the distortion Jacobian: its truncation error (~h^2 times
    /// the third derivative, O(10) here) and rounding error (~1e-16 / h) are both below 1e-9.
    const FD_STEP: f64 = 1e-6;
    /// Agreement of the analytic and numeric Jacobians (bounded by the errors above).
    const FD_TOL: f64 = 1e-8;

    #[test]
    fn distortion_jacobian_matches_central_differences() {
        // Every coefficient non-zero and of both signs (fr1's, and one with the tangential
        // terms swapped in sign and enlarged), so each term of the Jacobian is exercised.
        let strong = Distortion { k1: -0.3, k2: 0.12, p1: 0.01, p2: -0.02, k3: -0.05 };
        for d in [fr1().distortion, strong] {
            for &(x, y) in &[(0.0, 0.0), (0.55, -0.4), (-0.3, 0.25), (0.1, 0.6), (-0.5, -0.45)] {
                let j = d.jacobian(x, y);
                let h = FD_STEP;
                let (xp, yp) = d.distort(x + h, y);
                let (xm, ym) = d.distort(x - h, y);
                let (xq, yq) = d.distort(x, y + h);
                let (xn, yn) = d.distort(x, y - h);
                let numeric =
                    [[(xp - xm) / (2.0 * h), (xq - xn) / (2.0 * h)], [(yp - ym) / (2.0 * h), (yq - yn) / (2.0 * h)]];
                for r in 0..2 {
                    for c in 0..2 {
                        assert!(
                            (j[r][c] - numeric[r][c]).abs() < FD_TOL,
                            "{d:?} at ({x}, {y}): J[{r}][{c}] analytic {} vs numeric {}",
                            j[r][c],
                            numeric[r][c]
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn undistort_inverts_distort_far_from_the_centre() {
        let d = fr1().distortion;
        let (xd, yd) = d.distort(0.55, -0.4);
        let (x, y) = d.undistort(xd, yd).unwrap();
        assert!((x - 0.55).abs() < 1e-12 && (y + 0.4).abs() < 1e-12);
    }

    #[test]
    fn scaling_and_cropping() {
        let cam = PinholeCamera::new(640, 480, 500.0, 500.0, 319.5, 239.5, Distortion::none()).unwrap();
        let half = cam.scaled(320, 240).unwrap();
        assert_eq!((half.fx, half.cx, half.cy), (250.0, 159.5, 119.5));
        let crop = cam.cropped(8).unwrap();
        assert_eq!((crop.width, crop.height, crop.cx, crop.cy), (624, 464, 311.5, 231.5));
        assert!(cam.cropped(240).is_err());
        // Found by tests/fuzz_camera.rs: a border of 2^63 or more overflowed `2 * border`.
        assert!(cam.cropped(usize::MAX).unwrap_err().to_string().contains("crop border"));
        assert!(cam.cropped(1 << 63).is_err());
        // A point projects to the same place in the cropped camera, shifted by the border.
        let p = Vec3::new(0.3, -0.2, 2.0);
        let (u, v) = cam.project(&p).unwrap();
        let (uc, vc) = crop.project(&p).unwrap();
        assert!((u - uc - 8.0).abs() < 1e-12 && (v - vc - 8.0).abs() < 1e-12);
    }

    #[test]
    fn bad_parameters_are_rejected() {
        assert!(PinholeCamera::new(640, 480, -1.0, 500.0, 0.0, 0.0, Distortion::none()).is_err());
        assert!(PinholeCamera::new(0, 480, 1.0, 500.0, 0.0, 0.0, Distortion::none()).is_err());
        assert!(PinholeCamera::new(640, 480, 1.0, 500.0, f64::NAN, 0.0, Distortion::none()).is_err());
    }

    #[test]
    fn undistort_image_moves_content_to_pinhole_positions() {
        let cam = fr1();
        // A synthetic distorted image of a checkerboard defined on the undistorted plane.
        let pattern = |x: f64, y: f64| -> u8 {
            if ((x * 10.0).floor() as i64 + (y * 10.0).floor() as i64) % 2 == 0 {
                250
            } else {
                5
            }
        };
        let distorted = Image::from_fn(cam.width, cam.height, |u, v| {
            let (x, y) = cam.unproject_normalized(u as f64, v as f64).unwrap();
            let g = pattern(x, y);
            [g, g, g]
        });
        let map = UndistortMap::new(&cam);
        let undistorted = map.apply_rgb(&distorted).unwrap();
        let pin = cam.without_distortion();
        let (mut agree, mut total) = (0, 0);
        for v in (20..460).step_by(7) {
            for u in (20..620).step_by(7) {
                let (x, y) = pin.unproject_normalized(u as f64, v as f64).unwrap();
                // Skip pixels near a checker edge, where bilinear blending is expected.
                let near_edge = |c: f64| ((c * 10.0) - (c * 10.0).round()).abs() < 0.02;
                if near_edge(x) || near_edge(y) {
                    continue;
                }
                total += 1;
                if (undistorted[(u, v)][0] as i32 - pattern(x, y) as i32).abs() < 60 {
                    agree += 1;
                }
            }
        }
        assert!(agree as f64 > 0.99 * total as f64, "{agree}/{total}");
    }
}
