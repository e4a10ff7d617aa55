//! A keyframe's motion mask carried to the frames after it (beyond the paper).
//!
//! The flow-warp mask and the depth check run on keyframes only (flow to four keyframes costs
//! ~100 ms); a frame between keyframes has only the segmentation network's mask, so an object
//! the network does not know (a box, a balloon) is unmasked there. [`carry_mask`] moves the
//! keyframe's mask into the later frame with the keyframe's depth and the relative camera
//! motion, and keeps what the later frame's depth confirms.

use crate::error::{check_config, check_size, Result};
use crate::imgproc::image_from;
use crate::mask::{check_pinhole, rigid_flow};
use crate::Mask;
use rodyn_geom::{Image, PinholeCamera, Se3};
use serde::{Deserialize, Serialize};

/// Depth agreement of [`carry_mask`]: two depths agree within `abs_m + rel * depth`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CarryConfig {
    /// Relative part (0.05: Kinect-like noise is ~1.5% at 2 m; three sigma) ...
    pub rel: f32,
    /// ... plus this, metres (0.05: a walking person moves ~3 cm per frame at 30 Hz).
    pub abs_m: f32,
    /// Also mark what came in front of the keyframe's static scene (the object's leading
    /// edge, which the keyframe's mask cannot hold). True.
    /// Not a setting of a SLAM run (see rodyn-slam's config).
    #[serde(skip)]
    pub new_occluders: bool,
}

impl Default for CarryConfig {
    fn default() -> Self {
        Self { rel: 0.05, abs_m: 0.05, new_occluders: true }
    }
}

impl CarryConfig {
    /// Checks the tolerances are finite and non-negative.
    pub fn validate(&self) -> Result<()> {
        check_config("rel", self.rel as f64, "a fraction >= 0", self.rel >= 0.0)?;
        check_config("abs_m", self.abs_m as f64, "a depth >= 0 in metres", self.abs_m >= 0.0)
    }
}

/// The motion mask of a later frame b carried from keyframe a (`mask_a`, depth `depth_a_m`);
/// `b_from_a` maps points in camera a to camera b; depths in metres along z, `<= 0` or not
/// finite where missing; the camera undistorted.
///
/// Every pixel of a with depth is moved by the static-scene motion into b and z-buffered
/// (splatted on the 2x2 pixels around its projection, so small motions leave no holes). A
/// pixel of b with depth is moving where the nearest point that landed on it
/// - is moving in a and b's depth agrees with it (the object is still there; where it left, b
///   sees the background behind it and the depths disagree), or
/// - is static in a and b's depth is nearer by more than the tolerance (something came in
///   front of it), with `new_occluders`.
///
/// Pixels of b no point of a reached, or without depth, are not moving.
pub fn carry_mask(
    mask_a: &Mask,
    depth_a_m: &Image<f32>,
    depth_b_m: &Image<f32>,
    camera: &PinholeCamera,
    b_from_a: &Se3,
    config: &CarryConfig,
) -> Result<Mask> {
    config.validate()?;
    let (w, h) = (mask_a.width(), mask_a.height());
    check_size("depth of keyframe a", w, h, depth_a_m.width(), depth_a_m.height())?;
    check_size("depth of frame b", w, h, depth_b_m.width(), depth_b_m.height())?;
    check_pinhole(camera, "carried mask", w, h)?;
    // Where each static point of a lands in b, and its depth there.
    let rigid = rigid_flow(depth_a_m, camera, b_from_a)?;
    let (fu, fv, zb) = (rigid.flow.u().data(), rigid.flow.v().data(), rigid.depth_in_b_m.data());
    // The nearest point landed on each pixel of b: its depth in b and whether it moves.
    let mut near = vec![f32::INFINITY; w * h];
    let mut moving_near = vec![false; w * h];
    for (i, &moving) in mask_a.data().iter().enumerate() {
        let z = zb[i];
        if !z.is_finite() {
            continue; // no depth in a, or behind camera b
        }
        let (u, v) = ((i % w) as f64 + fu[i] as f64, (i / w) as f64 + fv[i] as f64);
        // The 2x2 pixels around (u, v); NaN or far outside leaves the loop empty.
        let (x0, y0) = (u.floor(), v.floor());
        if !(x0 >= -1.0 && y0 >= -1.0 && x0 < w as f64 && y0 < h as f64) {
            continue;
        }
        for (px, py) in [(x0, y0), (x0 + 1.0, y0), (x0, y0 + 1.0), (x0 + 1.0, y0 + 1.0)] {
            if px < 0.0 || py < 0.0 || px >= w as f64 || py >= h as f64 {
                continue;
            }
            let j = px as usize + w * py as usize;
            if z < near[j] {
                near[j] = z;
                moving_near[j] = moving;
            }
        }
    }
    let out: Vec<bool> = (0..w * h)
        .map(|j| {
            let (db, za) = (depth_b_m.data()[j], near[j]);
            if !(db.is_finite() && db > 0.0 && za.is_finite()) {
                return false;
            }
            let tol = config.abs_m + config.rel * za;
            if moving_near[j] {
                (db - za).abs() <= tol
            } else {
                config.new_occluders && db < za - tol
            }
        })
        .collect();
    Ok(image_from(w, h, out))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rodyn_geom::{Distortion, So3, Vec3};

    fn camera(w: usize, h: usize) -> PinholeCamera {
        PinholeCamera::new(w, h, 50.0, 50.0, w as f64 / 2.0, h as f64 / 2.0, Distortion::none()).unwrap()
    }

    /// A wall at 3 m with a box (depth 1.5 m) at `box_x..box_x + 10`, rows 10..20.
    fn scene(w: usize, h: usize, box_x: usize) -> (Mask, Image<f32>) {
        let inside = |x: usize, y: usize| (box_x..box_x + 10).contains(&x) && (10..20).contains(&y);
        let mask = Image::from_fn(w, h, inside);
        let depth = Image::from_fn(w, h, |x, y| if inside(x, y) { 1.5 } else { 3.0 });
        (mask, depth)
    }

    #[test]
    fn a_still_camera_carries_the_object_where_it_now_is() {
        let (w, h) = (48, 32);
        let cam = camera(w, h);
        let (mask_a, depth_a) = scene(w, h, 10);
        // The box moved 3 px right; the camera did not move.
        let (truth, depth_b) = scene(w, h, 13);
        let cfg = CarryConfig::default();
        let carried = carry_mask(&mask_a, &depth_a, &depth_b, &cam, &Se3::identity(), &cfg).unwrap();
        // Where it still is and its leading edge: moving; where it left (the wall): static.
        assert_eq!(carried, truth);
        // Without the leading-edge rule only the overlap is carried (and the column the 2x2
        // splat adds on the right).
        let cfg = CarryConfig { new_occluders: false, ..cfg };
        let overlap = carry_mask(&mask_a, &depth_a, &depth_b, &cam, &Se3::identity(), &cfg).unwrap();
        assert_eq!(overlap, Image::from_fn(w, h, |x, y| (13..21).contains(&x) && (10..20).contains(&y)));
    }

    #[test]
    fn a_static_scene_seen_from_a_moved_camera_stays_static() {
        // A wall at 2 m; the camera moves 0.1 m sideways and 0.05 m back, so b sees the wall
        // at 2.05 m and the image content shifts by 2.4 px: the carried static points land
        // where b sees them, and nothing is marked.
        let (w, h) = (64, 48);
        let cam = camera(w, h);
        let depth_a = Image::from_fn(w, h, |_, _| 2.0f32);
        let depth_b = Image::from_fn(w, h, |_, _| 2.05f32);
        let b_from_a = Se3::new(So3::identity(), Vec3::new(-0.1, 0.0, 0.05));
        let none = Image::from_fn(w, h, |_, _| false);
        let cfg = CarryConfig::default();
        let carried = carry_mask(&none, &depth_a, &depth_b, &cam, &b_from_a, &cfg).unwrap();
        assert_eq!(carried.data().iter().filter(|&&m| m).count(), 0);
        // The same with a mask over the whole wall: all of b the wall's points reach is
        // marked, and the columns they leave uncovered (on the right) are not.
        let all = Image::from_fn(w, h, |_, _| true);
        let carried = carry_mask(&all, &depth_a, &depth_b, &cam, &b_from_a, &cfg).unwrap();
        for y in 0..h {
            for x in 0..w {
                assert_eq!(carried[(x, y)], x < w - 3, "({x}, {y})");
            }
        }
    }

    #[test]
    fn bad_input_is_an_error() {
        let (w, h) = (16, 12);
        let (mask, depth) = scene(w, h, 2);
        let cam = camera(w, h);
        let small = Image::from_fn(8, 12, |_, _| 1.0f32);
        let id = Se3::identity();
        assert!(carry_mask(&mask, &small, &depth, &cam, &id, &CarryConfig::default()).is_err());
        assert!(carry_mask(&mask, &depth, &small, &cam, &id, &CarryConfig::default()).is_err());
        let bad = CarryConfig { rel: f32::NAN, ..CarryConfig::default() };
        assert!(carry_mask(&mask, &depth, &depth, &cam, &id, &bad).is_err());
        let distorted = PinholeCamera { distortion: Distortion { k1: 0.1, ..Distortion::none() }, ..cam };
        assert!(carry_mask(&mask, &depth, &depth, &distorted, &id, &CarryConfig::default()).is_err());
        // No depth anywhere: nothing is moving, no error.
        let empty = Image::from_fn(w, h, |_, _| 0.0f32);
        let m = carry_mask(&mask, &empty, &depth, &cam, &id, &CarryConfig::default()).unwrap();
        assert!(!m.data().iter().any(|&v| v));
    }
}
