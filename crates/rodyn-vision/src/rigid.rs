//! Rigid motion between two RGB-D frames from their dense flow, and the pixels one frame sees
//! through: where a static world would put a pixel of frame a, frame b measures farther.
//!
//! Used for frames whose relative pose no tracker has yet (frame 0 and the frames ahead of
//! it): the pose comes from the flow's 3D-3D correspondences (both depths) by RANSAC over
//! three-point Kabsch fits, then a least-squares fit on the inliers.

use crate::error::{check_config, check_size};
use crate::mask::check_pinhole;
use crate::rng::SplitMix64;
use crate::{FlowField, Mask, Result};
use rodyn_geom::{Image, Mat3, PinholeCamera, Se3, So3, Vec3};
use serde::{Deserialize, Serialize};

/// Settings of [`pose_from_flow`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FlowPoseConfig {
    /// Correspondences on a grid of this step, pixels (4).
    pub stride_px: usize,
    /// RANSAC iterations (200).
    pub iterations: usize,
    /// A correspondence is an inlier within this distance, metres (0.02) ...
    pub inlier_abs_m: f64,
    /// ... plus this share of its depth (0.02).
    pub inlier_rel: f64,
    /// No pose unless at least this share of the correspondences are inliers (0.5).
    pub min_inlier_share: f64,
    /// No pose from fewer correspondences (100).
    pub min_points: usize,
    /// RANSAC seed. Not a setting: a SLAM run derives it from its own seed.
    #[serde(skip)]
    pub seed: u64,
}

impl Default for FlowPoseConfig {
    fn default() -> Self {
        Self {
            stride_px: 4,
            iterations: 200,
            inlier_abs_m: 0.02,
            inlier_rel: 0.02,
            min_inlier_share: 0.5,
            min_points: 100,
            seed: 0,
        }
    }
}

impl FlowPoseConfig {
    /// Fails with the first invalid field.
    pub fn validate(&self) -> Result<()> {
        check_config("stride_px", self.stride_px as f64, "at least 1", self.stride_px >= 1)?;
        check_config("iterations", self.iterations as f64, "at least 1", self.iterations >= 1)?;
        check_config("inlier_abs_m", self.inlier_abs_m, "positive", self.inlier_abs_m > 0.0)?;
        check_config("inlier_rel", self.inlier_rel, ">= 0", self.inlier_rel >= 0.0)?;
        let share = self.min_inlier_share;
        check_config("min_inlier_share", share, "in [0, 1]", (0.0..=1.0).contains(&share))?;
        check_config("min_points", self.min_points as f64, "at least 3", self.min_points >= 3)
    }
}

/// What [`pose_from_flow`] found.
#[derive(Clone, Copy, Debug)]
pub struct FlowPose {
    /// Maps points in camera a to camera b.
    pub b_from_a: Se3,
    /// Correspondences within the inlier distance of the final fit.
    pub inliers: usize,
    /// Correspondences used.
    pub points: usize,
}

/// The rigid motion from frame a to frame b that the flow `flow_ab` and both depths (metres,
/// 0 = none) agree on: each grid pixel of a with depth, outside `moving_a` (pixels known to
/// move), whose flow lands in b on a pixel with depth, gives a 3D-3D correspondence. None with
/// fewer than `min_points` correspondences or under `min_inlier_share` inliers. The camera
/// must be undistorted.
pub fn pose_from_flow(
    flow_ab: &FlowField,
    depth_a_m: &Image<f32>,
    depth_b_m: &Image<f32>,
    camera: &PinholeCamera,
    moving_a: Option<&Mask>,
    cfg: &FlowPoseConfig,
) -> Result<Option<FlowPose>> {
    cfg.validate()?;
    let (w, h) = (flow_ab.width(), flow_ab.height());
    check_pinhole(camera, "pose from flow", w, h)?;
    check_size("depth of frame a", w, h, depth_a_m.width(), depth_a_m.height())?;
    check_size("depth of frame b", w, h, depth_b_m.width(), depth_b_m.height())?;
    if let Some(m) = moving_a {
        check_size("motion mask of frame a", w, h, m.width(), m.height())?;
    }
    let mut pairs: Vec<(Vec3, Vec3)> = Vec::new();
    for y in (0..h).step_by(cfg.stride_px) {
        for x in (0..w).step_by(cfg.stride_px) {
            let da = depth_a_m[(x, y)] as f64;
            if !(da.is_finite() && da > 0.0) || moving_a.is_some_and(|m| m[(x, y)]) {
                continue;
            }
            let [u, v] = flow_ab.at(x, y);
            let (bx, by) = ((x as f32 + u).round(), (y as f32 + v).round());
            if !(bx >= 0.0 && by >= 0.0 && (bx as usize) < w && (by as usize) < h) {
                continue;
            }
            let db = depth_b_m[(bx as usize, by as usize)] as f64;
            if !(db.is_finite() && db > 0.0) {
                continue;
            }
            pairs.push((back_project(camera, x as f64, y as f64, da), back_project(camera, bx as f64, by as f64, db)));
        }
    }
    if pairs.len() < cfg.min_points {
        return Ok(None);
    }
    let inlier = |pose: &Se3, (a, b): &(Vec3, Vec3)| {
        (pose.transform_point(a) - b).norm() <= cfg.inlier_abs_m + cfg.inlier_rel * b.z
    };
    let count = |pose: &Se3| pairs.iter().filter(|p| inlier(pose, p)).count();
    let mut rng = SplitMix64::new(cfg.seed, 0x5eed);
    let (mut best, mut best_n) = (None, 0);
    for _ in 0..cfg.iterations {
        let pick = [0; 3].map(|_| pairs[rng.below(pairs.len())]);
        let Some(pose) = kabsch(pick.iter()) else { continue };
        let n = count(&pose);
        if n > best_n {
            (best, best_n) = (Some(pose), n);
        }
    }
    let Some(mut pose) = best else { return Ok(None) };
    // Least squares on the inliers, twice (the inlier set follows the better fit).
    for _ in 0..2 {
        let kept = pairs.iter().filter(|p| inlier(&pose, p));
        match kabsch(kept) {
            Some(p) if count(&p) >= best_n => {
                best_n = count(&p);
                pose = p;
            }
            _ => break,
        }
    }
    if (best_n as f64) < cfg.min_inlier_share * pairs.len() as f64 {
        return Ok(None);
    }
    Ok(Some(FlowPose { b_from_a: pose, inliers: best_n, points: pairs.len() }))
}

/// The point at depth `d` (along z) seen at pixel `(x, y)` of an undistorted camera.
fn back_project(camera: &PinholeCamera, x: f64, y: f64, d: f64) -> Vec3 {
    Vec3::new((x - camera.cx) / camera.fx * d, (y - camera.cy) / camera.fy * d, d)
}

/// The rigid motion `b = R a + t` fitting the pairs best in the least-squares sense (Kabsch),
/// None for fewer than three pairs or a degenerate (collinear) set.
fn kabsch<'a>(pairs: impl Iterator<Item = &'a (Vec3, Vec3)> + Clone) -> Option<Se3> {
    let n = pairs.clone().count();
    if n < 3 {
        return None;
    }
    let (ca, cb) = pairs.clone().fold((Vec3::zeros(), Vec3::zeros()), |(sa, sb), (a, b)| (sa + a, sb + b));
    let (ca, cb) = (ca / n as f64, cb / n as f64);
    let mut cov = Mat3::zeros();
    for (a, b) in pairs {
        cov += (a - ca) * (b - cb).transpose();
    }
    let svd = cov.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    // Collinear points leave the rotation about their line free.
    let mut s = svd.singular_values;
    s.as_mut_slice().sort_by(|a, b| b.total_cmp(a));
    if s[1].is_nan() || s[1] <= 1e-9 * s[0].max(1e-300) {
        return None;
    }
    let d = (vt.transpose() * u.transpose()).determinant().signum();
    let r = vt.transpose() * Mat3::from_diagonal(&Vec3::new(1.0, 1.0, d)) * u.transpose();
    let rotation = So3::from_matrix(&r);
    let t = cb - rotation.rotate(&ca);
    t.iter().all(|v| v.is_finite()).then(|| Se3::new(rotation, t))
}

/// [`seen_through_mask`] leaves out pixels this close to a depth step of frame a.
const EDGE_PX: usize = 2;

/// Pixels of frame a that frame b sees through: with `b_from_a`, the point of the pixel (a's
/// depth) lies in b's view in front of what b measures there, by more than `abs_m` plus `rel`
/// of its depth, at every pixel of the 3x3 neighbourhood of its projection. A static point
/// cannot be seen through: the pixel shows something that moved away. Pixels b has no depth
/// around, that leave its view, or within 2 pixels of a depth step in a (larger than the same
/// tolerance) or of a hole in a's depth (0 or not finite: Kinect holes border people) are not
/// flagged: a pose error of a pixel or two at a depth edge, or on a thin
/// object (a table leg), would look the same. The camera must be undistorted.
pub fn seen_through_mask(
    depth_a_m: &Image<f32>,
    depth_b_m: &Image<f32>,
    camera: &PinholeCamera,
    b_from_a: &Se3,
    (abs_m, rel): (f64, f64),
) -> Result<Mask> {
    let (w, h) = (depth_a_m.width(), depth_a_m.height());
    check_pinhole(camera, "seen-through mask", w, h)?;
    check_size("depth of frame b", w, h, depth_b_m.width(), depth_b_m.height())?;
    check_config("abs_m", abs_m, ">= 0", abs_m >= 0.0)?;
    check_config("rel", rel, ">= 0", rel >= 0.0)?;
    Ok(Image::from_fn(w, h, |x, y| {
        let d = depth_a_m[(x, y)] as f64;
        if !(d.is_finite() && d > 0.0) {
            return false;
        }
        let step = abs_m + rel * d;
        let (x0, y0) = (x.saturating_sub(EDGE_PX), y.saturating_sub(EDGE_PX));
        let smooth = (y0..=(y + EDGE_PX).min(h - 1))
            .all(|yy| (x0..=(x + EDGE_PX).min(w - 1)).all(|xx| ((depth_a_m[(xx, yy)] as f64) - d).abs() <= step));
        if !smooth {
            return false;
        }
        let q = b_from_a.transform_point(&back_project(camera, x as f64, y as f64, d));
        let Some((bx, by)) = camera.nearest_pixel(&q) else { return false };
        if bx == 0 || by == 0 || bx + 1 >= w || by + 1 >= h {
            return false;
        }
        let beyond = q.z + abs_m + rel * q.z;
        (by - 1..=by + 1).all(|yy| {
            (bx - 1..=bx + 1).all(|xx| {
                let m = depth_b_m[(xx, yy)] as f64;
                m.is_finite() && m > beyond
            })
        })
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{rigid_flow, RigidFlow};
    use rodyn_geom::{Distortion, Vec6};

    fn camera(w: usize, h: usize) -> PinholeCamera {
        PinholeCamera::new(w, h, 100.0, 100.0, w as f64 / 2.0, h as f64 / 2.0, Distortion::none()).unwrap()
    }

    /// A slanted, bumpy wall 2-3 m away, and a box 1 m in front of it on the left.
    fn depth(w: usize, h: usize) -> Image<f32> {
        Image::from_fn(w, h, |x, y| {
            if (10..40).contains(&x) && (20..50).contains(&y) {
                1.5
            } else {
                2.0 + 0.01 * x as f32 + 0.2 * ((y as f32) * 0.2).sin()
            }
        })
    }

    /// Frame b's depth where a rigid world puts a's points: splatted at the nearest pixel,
    /// the nearest point kept, 0 where none lands.
    fn seen_from_b(rigid: &RigidFlow) -> Image<f32> {
        let (w, h) = (rigid.depth_in_b_m.width(), rigid.depth_in_b_m.height());
        let mut db = Image::filled(w, h, 0.0f32);
        for y in 0..h {
            for x in 0..w {
                let [u, v] = rigid.flow.at(x, y);
                let (bx, by) = ((x as f32 + u).round(), (y as f32 + v).round());
                if bx >= 0.0 && by >= 0.0 && (bx as usize) < w && (by as usize) < h {
                    let (z, cur) = (rigid.depth_in_b_m[(x, y)], &mut db[(bx as usize, by as usize)]);
                    if *cur == 0.0 || z < *cur {
                        *cur = z;
                    }
                }
            }
        }
        db
    }

    #[test]
    fn the_pose_of_a_static_scene_comes_back_from_its_rigid_flow_and_a_mover_is_left_out() {
        let (w, h) = (120, 90);
        let cam = camera(w, h);
        let da = depth(w, h);
        let b_from_a = Se3::exp(&Vec6::new(0.05, -0.02, 0.03, 0.02, -0.03, 0.01));
        let rigid = rigid_flow(&da, &cam, &b_from_a).unwrap();
        let db = seen_from_b(&rigid);
        // A quarter of the correspondences move 30 px sideways (a person) and are not masked.
        let (mut u, mut v) = (rigid.flow.u().clone(), rigid.flow.v().clone());
        for y in 0..h {
            for x in 60..90 {
                u[(x, y)] += 30.0;
                v[(x, y)] += 5.0;
            }
        }
        let good = FlowField::from_components(u, v).unwrap();
        let cfg = FlowPoseConfig::default();
        let found = pose_from_flow(&good, &da, &db, &cam, None, &cfg).unwrap().unwrap();
        let (dt, dr) = found.b_from_a.distance_to(&b_from_a);
        assert!(dt < 0.01 && dr < 0.5f64.to_radians(), "translation {dt} m, rotation {dr} rad");
        assert!(found.inliers as f64 > 0.6 * found.points as f64, "{found:?}");
        // With the mover masked, nearly every correspondence is an inlier, and fewer are used.
        let mover = Image::from_fn(w, h, |x, _| (60..90).contains(&x));
        let masked = pose_from_flow(&good, &da, &db, &cam, Some(&mover), &cfg).unwrap().unwrap();
        assert!(masked.points < found.points && masked.inliers as f64 > 0.95 * masked.points as f64, "{masked:?}");
        // Everything masked: no correspondence, no pose.
        let all = Image::filled(w, h, true);
        assert!(pose_from_flow(&good, &da, &db, &cam, Some(&all), &cfg).unwrap().is_none());
        // No pose from correspondences that disagree (all moved at random).
        let mut rng = SplitMix64::new(3, 1);
        let noise = |_: usize, _: usize| rng.below(40) as f32 - 20.0;
        let u = Image::from_fn(w, h, noise);
        let mut rng = SplitMix64::new(4, 1);
        let v = Image::from_fn(w, h, |_, _| rng.below(40) as f32 - 20.0);
        let flow = FlowField::from_components(u, v).unwrap();
        // (Enough correspondences to try: the random flow lands inside the image mostly.)
        let lenient = FlowPoseConfig { min_inlier_share: 0.0, ..cfg.clone() };
        assert!(pose_from_flow(&flow, &da, &db, &cam, None, &lenient).unwrap().is_some());
        assert!(pose_from_flow(&flow, &da, &db, &cam, None, &cfg).unwrap().is_none(), "too few inliers");
    }

    #[test]
    fn a_box_that_left_is_seen_through_and_the_wall_and_its_edges_are_not() {
        let (w, h) = (120, 90);
        let cam = camera(w, h);
        let da = depth(w, h);
        // In b the box has gone: the wall shows where it stood. Same camera.
        let db = Image::from_fn(w, h, |x, y| 2.0 + 0.01 * x as f32 + 0.2 * ((y as f32) * 0.2).sin());
        let m = seen_through_mask(&da, &db, &cam, &Se3::identity(), (0.05, 0.05)).unwrap();
        // The box is 30x30 px; 2 px along its edges are left out.
        let inner = (12..38).flat_map(|x| (22..48).map(move |y| (x, y)));
        assert!(inner.clone().all(|p| m[p]), "the box's inside is seen through");
        let n = m.data().iter().filter(|&&f| f).count();
        assert_eq!(n, 26 * 26, "the box only");
        // Where b has the box still, nothing is flagged; nor where b has no depth.
        assert!(!seen_through_mask(&da, &da, &cam, &Se3::identity(), (0.05, 0.05)).unwrap().data().iter().any(|&f| f));
        let none = Image::filled(w, h, 0.0f32);
        assert!(!seen_through_mask(&da, &none, &cam, &Se3::identity(), (0.05, 0.05))
            .unwrap()
            .data()
            .iter()
            .any(|&f| f));
        // b moved 0.1 m to the right with the box still there: the box lands 5-7 px further
        // left; its edge pixels do not count as seen through.
        let b_from_a = Se3::new(So3::identity(), Vec3::new(-0.1, 0.0, 0.0));
        let db = seen_from_b(&rigid_flow(&da, &cam, &b_from_a).unwrap());
        let m = seen_through_mask(&da, &db, &cam, &b_from_a, (0.05, 0.05)).unwrap();
        assert!(!m.data().iter().any(|&f| f), "a static scene is never seen through");
        // A pose 4.4 cm off (2.9 px at the box): a box pixel 3 px inside its edge, past the
        // depth-step margin, lands 1 px beyond the edge on the wall, but its 3x3 window holds
        // the box, so nothing is flagged.
        let off = Se3::new(So3::identity(), Vec3::new(0.044, 0.0, 0.0));
        assert!(!seen_through_mask(&da, &da, &cam, &off, (0.05, 0.05)).unwrap().data().iter().any(|&f| f));
        // 4 px: the box pixel 3 px inside its right edge (x = 37) lands 2 px beyond it: flagged.
        let off = Se3::new(So3::identity(), Vec3::new(0.06, 0.0, 0.0));
        assert!(seen_through_mask(&da, &da, &cam, &off, (0.05, 0.05)).unwrap()[(37, 30)]);
        // A pose 2 cm off (1.3 px at the box's edge) flags nothing around the box, nor on a
        // 2 px thin leg in front of the wall.
        let leg = Image::from_fn(w, h, |x, y| if (80..82).contains(&x) { 1.0 } else { da[(x, y)] });
        let off = Se3::new(So3::identity(), Vec3::new(0.02, 0.0, 0.0));
        assert!(!seen_through_mask(&leg, &leg, &cam, &off, (0.05, 0.05)).unwrap().data().iter().any(|&f| f));
        // A wrong size is an error naming the image.
        let small = Image::filled(10, 10, 1.0f32);
        let err = seen_through_mask(&da, &small, &cam, &Se3::identity(), (0.05, 0.05)).unwrap_err();
        assert!(err.to_string().contains("depth of frame b"), "{err}");
    }
}
