//! Motion-mask pieces (SPEC section 6): per-pixel Sampson distance of a dense flow, thresholds,
//! fusion over keyframe windows, dilation, distance to a mask, and the depth-consistency check.
//!
//! All functions are pure: they take images and return images.

use crate::edt::{distance_transform, squared_distance_transform};
use crate::error::{check_config, check_size, Result, VisionError};
use crate::flow::FlowField;
use crate::fundamental::{
    estimate_fundamental, sampson_distance, Correspondence, FundamentalConfig, FundamentalEstimate,
};
use crate::imgproc::image_from;
use crate::Mask;
use rayon::prelude::*;
use rodyn_geom::{Image, Mat3, PinholeCamera, Se3, Vec3};
use serde::{Deserialize, Serialize};

/// Per-pixel Sampson distance (pixels) of the correspondences `x -> x + flow(x)` under `f`;
/// NaN where the flow is not finite.
pub fn sampson_image(flow: &FlowField, f: &Mat3) -> Image<f32> {
    let (w, h) = (flow.width(), flow.height());
    let mut out = vec![0.0f32; w * h];
    out.par_chunks_mut(w.max(1)).enumerate().for_each(|(y, row)| {
        let (ur, vr) = (flow.u().row(y), flow.v().row(y));
        for x in 0..w {
            let (du, dv) = (ur[x] as f64, vr[x] as f64);
            row[x] = if du.is_finite() && dv.is_finite() {
                let c = Correspondence { a: [x as f64, y as f64], b: [x as f64 + du, y as f64 + dv] };
                sampson_distance(f, &c) as f32
            } else {
                f32::NAN
            };
        }
    });
    image_from(w, h, out)
}

/// Correspondences `x -> x + flow(x)` on a grid of spacing `stride` px (offset `stride / 2`),
/// for RANSAC: only pixels with finite flow whose target lies inside the image, and where
/// `valid` is set if given (e.g. pixels with depth, or outside a semantic mask).
pub fn flow_correspondences(flow: &FlowField, stride: usize, valid: Option<&Mask>) -> Result<Vec<Correspondence>> {
    check_config("stride", stride as f64, "at least 1 pixel", stride >= 1)?;
    let (w, h) = (flow.width(), flow.height());
    if let Some(m) = valid {
        check_size("validity mask", w, h, m.width(), m.height())?;
    }
    let mut out = Vec::new();
    for y in (stride / 2..h).step_by(stride) {
        for x in (stride / 2..w).step_by(stride) {
            if valid.is_some_and(|m| !m[(x, y)]) {
                continue;
            }
            let [du, dv] = flow.at(x, y);
            let (bx, by) = (x as f64 + du as f64, y as f64 + dv as f64);
            if bx >= 0.0 && by >= 0.0 && bx <= (w - 1) as f64 && by <= (h - 1) as f64 {
                out.push(Correspondence { a: [x as f64, y as f64], b: [bx, by] });
            }
        }
    }
    Ok(out)
}

/// How a distance image becomes a mask.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum ThresholdRule {
    /// Moving where the value exceeds `e_th` (the paper's fixed threshold; Sampson px).
    Fixed {
        /// Threshold in the image's units.
        e_th: f32,
    },
    /// Moving where the value exceeds this percentile (0-100, linear interpolation between
    /// order statistics as numpy's default) of the image's finite values (the released code:
    /// 85 per keyframe).
    Percentile {
        /// Percentile in `[0, 100]`.
        percentile: f32,
    },
}

impl Default for ThresholdRule {
    fn default() -> Self {
        Self::Percentile { percentile: 85.0 }
    }
}

/// The `p`-th percentile (0-100) of `values`' finite entries, linear between order statistics
/// (numpy's default); `None` if there is none.
pub fn percentile(values: &[f32], p: f32) -> Result<Option<f32>> {
    check_config("percentile", p as f64, "a percentile in [0, 100]", (0.0..=100.0).contains(&p))?;
    let mut v: Vec<f32> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return Ok(None);
    }
    let pos = p as f64 / 100.0 * (v.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let frac = pos - lo as f64;
    let (_, lo_v, rest) = v.select_nth_unstable_by(lo, |a, b| a.total_cmp(b));
    let lo_v = *lo_v as f64;
    let hi_v = rest.iter().copied().min_by(|a, b| a.total_cmp(b)).map_or(lo_v, |x| x as f64);
    Ok(Some((lo_v + (hi_v - lo_v) * frac) as f32))
}

/// Thresholds a distance image: `true` where the value is finite and `> threshold`. Returns
/// the mask and the threshold used (for a percentile rule on an image with no finite value,
/// infinity: nothing is flagged).
pub fn threshold(values: &Image<f32>, rule: ThresholdRule) -> Result<(Mask, f32)> {
    let t = match rule {
        ThresholdRule::Fixed { e_th } => {
            check_config("e_th", e_th as f64, "a finite threshold", true)?;
            e_th
        }
        ThresholdRule::Percentile { percentile: p } => percentile(values.data(), p)?.unwrap_or(f32::INFINITY),
    };
    let data = values.data().iter().map(|&v| v.is_finite() && v > t).collect();
    Ok((image_from(values.width(), values.height(), data), t))
}

/// The flow-warp test of one keyframe window (SPEC section 6), composed: correspondences from
/// the flow on a grid, `F` by [`estimate_fundamental`], the per-pixel Sampson distance, and
/// its threshold.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EpipolarMaskConfig {
    /// Grid spacing of the correspondences given to RANSAC, pixels. Default 4: ~11k
    /// correspondences at 496x368, RANSAC ~1.5 ms (`benches/`).
    /// Not a setting of a SLAM run (see rodyn-slam's config).
    #[serde(skip)]
    pub correspondence_stride_px: usize,
    /// The robust estimator. Not a setting of a SLAM run (see rodyn-slam's config).
    #[serde(skip)]
    pub fundamental: FundamentalConfig,
    /// Moving above this; default the released code's 85th percentile per window.
    pub threshold: ThresholdRule,
}

impl Default for EpipolarMaskConfig {
    fn default() -> Self {
        Self {
            correspondence_stride_px: 4,
            fundamental: FundamentalConfig::default(),
            threshold: ThresholdRule::default(),
        }
    }
}

/// Result of [`epipolar_motion_mask`].
#[derive(Clone, Debug)]
pub struct EpipolarMask {
    /// Pixels whose Sampson distance exceeds the threshold.
    pub moving: Mask,
    /// Per-pixel Sampson distance, pixels (NaN where the flow is not finite).
    pub sampson_px: Image<f32>,
    /// The fundamental matrix and its inliers.
    pub fundamental: FundamentalEstimate,
    /// The threshold applied (pixels).
    pub threshold_px: f32,
}

/// One window of the flow-warp mask: `flow` maps the current keyframe to an earlier one;
/// `valid` (optional) limits the correspondences RANSAC sees (e.g. pixels outside the semantic
/// mask), not the pixels that are scored.
pub fn epipolar_motion_mask(flow: &FlowField, valid: Option<&Mask>, cfg: &EpipolarMaskConfig) -> Result<EpipolarMask> {
    let corrs = flow_correspondences(flow, cfg.correspondence_stride_px, valid)?;
    let fundamental = estimate_fundamental(&corrs, &cfg.fundamental)?;
    let sampson_px = sampson_image(flow, &fundamental.f);
    let (moving, threshold_px) = threshold(&sampson_px, cfg.threshold)?;
    Ok(EpipolarMask { moving, sampson_px, fundamental, threshold_px })
}

/// Fusion over keyframe windows (SPEC 6): moving where at least `o_th` of the masks are set
/// (the released code: all of them, `o_th = masks.len()`).
pub fn fuse_windows(masks: &[&Mask], o_th: usize) -> Result<Mask> {
    let first = masks.first().ok_or(VisionError::NoMasks { what: "window fusion" })?;
    let (w, h) = (first.width(), first.height());
    for m in masks {
        check_size("window mask", w, h, m.width(), m.height())?;
    }
    check_config("o_th", o_th as f64, "between 1 and the number of windows", o_th >= 1 && o_th <= masks.len())?;
    let data = (0..w * h).map(|i| masks.iter().filter(|m| m.data()[i]).count() >= o_th).collect();
    Ok(image_from(w, h, data))
}

/// Pixel-wise OR of two masks.
pub fn or_masks(a: &Mask, b: &Mask) -> Result<Mask> {
    check_size("second mask", a.width(), a.height(), b.width(), b.height())?;
    let data = a.data().iter().zip(b.data()).map(|(&x, &y)| x || y).collect();
    Ok(image_from(a.width(), a.height(), data))
}

/// Structuring element of a dilation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Structuring {
    /// A `(2r + 1) x (2r + 1)` square (Chebyshev distance `<= radius_px`).
    Square {
        /// Half side, pixels.
        radius_px: usize,
    },
    /// A disk: Euclidean distance `<= radius_px`.
    Disk {
        /// Radius, pixels.
        radius_px: usize,
    },
}

/// Binary dilation. The disk uses the exact distance transform (`D^2 <= r^2`); the square is a
/// separable running-max (rows, then columns).
pub fn dilate(mask: &Mask, element: Structuring) -> Mask {
    let (w, h) = (mask.width(), mask.height());
    match element {
        Structuring::Disk { radius_px } => {
            let r2 = (radius_px * radius_px) as f32;
            let d2 = squared_distance_transform(mask);
            let data = d2.data().iter().map(|&d| d <= r2).collect();
            image_from(w, h, data)
        }
        Structuring::Square { radius_px: r } => {
            // Distance to the last set pixel along a line, scanned both ways.
            let line = |get: &dyn Fn(usize) -> bool, n: usize| -> Vec<bool> {
                let mut out = vec![false; n];
                let mut last: Option<usize> = None;
                for (i, o) in out.iter_mut().enumerate() {
                    if get(i) {
                        last = Some(i);
                    }
                    *o = last.is_some_and(|l| i - l <= r);
                }
                let mut next: Option<usize> = None;
                for i in (0..n).rev() {
                    if get(i) {
                        next = Some(i);
                    }
                    out[i] |= next.is_some_and(|l| l - i <= r);
                }
                out
            };
            let mut rows = Image::filled(w, h, false);
            for y in 0..h {
                let row = line(&|x| mask[(x, y)], w);
                rows.data_mut()[y * w..(y + 1) * w].copy_from_slice(&row);
            }
            let mut out = Image::filled(w, h, false);
            for x in 0..w {
                let col = line(&|y| rows[(x, y)], h);
                for (y, &c) in col.iter().enumerate() {
                    out[(x, y)] = c;
                }
            }
            out
        }
    }
}

/// Brute-force twin of [`dilate`].
pub fn dilate_reference(mask: &Mask, element: Structuring) -> Mask {
    let (w, h) = (mask.width() as i64, mask.height() as i64);
    let r = match element {
        Structuring::Square { radius_px } | Structuring::Disk { radius_px } => radius_px as i64,
    };
    Image::from_fn(w as usize, h as usize, |x, y| {
        let (x, y) = (x as i64, y as i64);
        (-r..=r).any(|dy| {
            (-r..=r).any(|dx| {
                let inside = match element {
                    Structuring::Square { .. } => true,
                    Structuring::Disk { .. } => dx * dx + dy * dy <= r * r,
                };
                let (nx, ny) = (x + dx, y + dy);
                inside && nx >= 0 && ny >= 0 && nx < w && ny < h && mask[(nx as usize, ny as usize)]
            })
        })
    })
}

/// Distance (pixels) from every pixel to the nearest set pixel of `mask` (infinite if the mask
/// is empty): "edge pixels within 6 px of a motion mask are dropped" is `distance <= 6`.
pub fn distance_to_mask(mask: &Mask) -> Image<f32> {
    distance_transform(mask)
}

/// Depth-guided trimming of a segmentation mask (beyond the paper). A network's person mask is
/// blobby: it spills over the background around the silhouette. A mask pixel with depth is
/// dropped when it lies more than `tolerance_m` behind the nearest mask depth within a square
/// window of radius `radius_px` (the local foreground: the person in front of that background).
/// Mask pixels without depth (`<= 0` or not finite: a person's hair, the dropouts on a dark
/// shirt) are kept: nothing can judge them. Every pixel of a mask on a single surface is kept
/// (a false detection on a wall keeps its extent, for the map check to judge).
pub fn trim_mask_by_depth(mask: &Mask, depth_m: &Image<f32>, radius_px: usize, tolerance_m: f32) -> Result<Mask> {
    let (w, h) = (mask.width(), mask.height());
    check_size("depth image", w, h, depth_m.width(), depth_m.height())?;
    check_config("trim tolerance_m", tolerance_m as f64, "> 0", tolerance_m > 0.0)?;
    let near: Vec<f32> = mask
        .data()
        .iter()
        .zip(depth_m.data())
        .map(|(&m, &d)| if m && valid_depth(d) { d } else { f32::INFINITY })
        .collect();
    let front = min_filter(&near, w, h, radius_px);
    let kept = mask
        .data()
        .iter()
        .zip(depth_m.data())
        .zip(&front)
        .map(|((&m, &d), &f)| m && trim_keeps(d, f, tolerance_m))
        .collect();
    Ok(image_from(w, h, kept))
}

/// A measured depth: positive and finite.
fn valid_depth(d: f32) -> bool {
    d > 0.0 && d.is_finite()
}

/// The trim's rule for one mask pixel of depth `d` (valid: > 0 and finite), `front` the nearest
/// mask depth in its window (infinite where the window holds none); shared by
/// [`trim_mask_by_depth`] and its twin, which differ in how they find `front`.
fn trim_keeps(d: f32, front: f32, tolerance_m: f32) -> bool {
    !valid_depth(d) || d <= front + tolerance_m
}

/// The plain twin of [`trim_mask_by_depth`]: the window minimum by brute force. For tests.
pub fn trim_mask_by_depth_reference(
    mask: &Mask,
    depth_m: &Image<f32>,
    radius_px: usize,
    tolerance_m: f32,
) -> Result<Mask> {
    let (w, h) = (mask.width(), mask.height());
    check_size("depth image", w, h, depth_m.width(), depth_m.height())?;
    let r = radius_px as isize;
    Ok(Image::from_fn(w, h, |x, y| {
        let d = depth_m[(x, y)];
        if !mask[(x, y)] {
            return false;
        }
        let mut front = f32::INFINITY;
        for dy in -r..=r {
            for dx in -r..=r {
                let (nx, ny) = (x as isize + dx, y as isize + dy);
                if nx >= 0 && ny >= 0 && (nx as usize) < w && (ny as usize) < h {
                    let (nx, ny) = (nx as usize, ny as usize);
                    if mask[(nx, ny)] && valid_depth(depth_m[(nx, ny)]) {
                        front = front.min(depth_m[(nx, ny)]);
                    }
                }
            }
        }
        trim_keeps(d, front, tolerance_m)
    }))
}

/// Minimum over the square window of radius `r` (clipped at the image border), separable: rows
/// then columns, each by van Herk / Gil-Werman (block prefix and suffix minima, O(1) per pixel).
fn min_filter(values: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    if r == 0 || w == 0 || h == 0 {
        return values.to_vec();
    }
    let mut rows = vec![0.0f32; w * h];
    rows.par_chunks_mut(w)
        .zip(values.par_chunks(w))
        .for_each_init(|| (Vec::new(), Vec::new()), |(pre, suf), (out, row)| min_filter_1d(row, out, r, pre, suf));
    // Columns: transpose, filter rows, transpose back (contiguous work either way).
    let t = transpose(&rows, w, h);
    let mut cols = vec![0.0f32; w * h];
    cols.par_chunks_mut(h)
        .zip(t.par_chunks(h))
        .for_each_init(|| (Vec::new(), Vec::new()), |(pre, suf), (out, col)| min_filter_1d(col, out, r, pre, suf));
    transpose(&cols, h, w)
}

fn transpose(v: &[f32], w: usize, h: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            out[x * h + y] = v[y * w + x];
        }
    }
    out
}

/// `out[i] = min(f[i - r ..= i + r])` (clipped): with `k = 2r + 1`, the signal padded by `r`
/// infinities on each side and cut into blocks of `k`, the window starting at padded index `a`
/// is `min(suffix[a], prefix[a + k - 1])`.
fn min_filter_1d(f: &[f32], out: &mut [f32], r: usize, pre: &mut Vec<f32>, suf: &mut Vec<f32>) {
    let n = f.len();
    let k = 2 * r + 1;
    let m = n + 2 * r;
    let at = |i: usize| if i >= r && i - r < n { f[i - r] } else { f32::INFINITY };
    pre.clear();
    pre.resize(m, f32::INFINITY);
    suf.clear();
    suf.resize(m, f32::INFINITY);
    for i in 0..m {
        pre[i] = if i % k == 0 { at(i) } else { pre[i - 1].min(at(i)) };
    }
    for i in (0..m).rev() {
        suf[i] = if i % k == k - 1 || i + 1 == m { at(i) } else { suf[i + 1].min(at(i)) };
    }
    for (i, o) in out.iter_mut().enumerate() {
        // The window of output i covers padded indices i ..= i + k - 1.
        *o = suf[i].min(pre[i + k - 1]);
    }
}

/// The flow a static scene point would have, from depth and camera motion.
#[derive(Clone, Debug)]
pub struct RigidFlow {
    /// `proj(K, b_from_a * unproj(K, x, depth_a(x))) - x`; NaN where depth is missing
    /// (`<= 0` or not finite) or the point is behind camera b.
    pub flow: FlowField,
    /// Depth (metres, along z of camera b) of the same point seen from b; NaN where undefined.
    pub depth_in_b_m: Image<f32>,
}

pub(crate) fn check_pinhole(camera: &PinholeCamera, what: &'static str, w: usize, h: usize) -> Result<()> {
    if !camera.distortion.is_none() {
        return Err(VisionError::DistortedCamera { what });
    }
    check_size("depth image vs camera", camera.width, camera.height, w, h)
}

/// Rigid flow of every pixel of frame a under the relative motion `b_from_a` (maps points in
/// camera a to camera b), given a's depth (metres along z). The camera must be undistorted.
pub fn rigid_flow(depth_a_m: &Image<f32>, camera: &PinholeCamera, b_from_a: &Se3) -> Result<RigidFlow> {
    let (w, h) = (depth_a_m.width(), depth_a_m.height());
    check_pinhole(camera, "rigid flow", w, h)?;
    let mut u = vec![f32::NAN; w * h];
    let mut v = vec![f32::NAN; w * h];
    let mut z = vec![f32::NAN; w * h];
    u.par_chunks_mut(w.max(1)).zip(v.par_chunks_mut(w.max(1))).zip(z.par_chunks_mut(w.max(1))).enumerate().for_each(
        |(y, ((ur, vr), zr))| {
            let drow = depth_a_m.row(y);
            for x in 0..w {
                let d = drow[x] as f64;
                if !(d.is_finite() && d > 0.0) {
                    continue;
                }
                let p = Vec3::new((x as f64 - camera.cx) / camera.fx * d, (y as f64 - camera.cy) / camera.fy * d, d);
                let q = b_from_a.transform_point(&p);
                if q.z.is_nan() || q.z <= 1e-9 {
                    continue;
                }
                ur[x] = (camera.fx * q.x / q.z + camera.cx - x as f64) as f32;
                vr[x] = (camera.fy * q.y / q.z + camera.cy - y as f64) as f32;
                zr[x] = q.z as f32;
            }
        },
    );
    Ok(RigidFlow {
        flow: FlowField::from_components(image_from(w, h, u), image_from(w, h, v))?,
        depth_in_b_m: image_from(w, h, z),
    })
}

/// Depth-consistency check settings (issue 10, "beyond the paper").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DepthCheckConfig {
    /// Flag a pixel whose measured flow differs from its rigid flow by more than this (pixels).
    /// Default 3 px: DIS's endpoint error on static synthetic pairs is ~1 px, plus pose error.
    pub flow_threshold_px: f32,
    /// Also compare b's measured depth at `x + flow(x)` with the depth the rigid motion
    /// predicts. Default true.
    /// Not a setting of a SLAM run (see rodyn-slam's config).
    #[serde(skip)]
    pub compare_depth: bool,
    /// Depth disagreement allowed: `abs_m + rel * depth`. Default 0.05 relative (Kinect-like
    /// noise is ~1.5% at 2 m; three sigma) ...
    pub depth_threshold_rel: f32,
    /// ... plus 0.02 m absolute.
    pub depth_threshold_abs_m: f32,
}

impl Default for DepthCheckConfig {
    fn default() -> Self {
        Self { flow_threshold_px: 3.0, compare_depth: true, depth_threshold_rel: 0.05, depth_threshold_abs_m: 0.02 }
    }
}

impl DepthCheckConfig {
    /// Checks the thresholds are finite and non-negative.
    pub fn validate(&self) -> Result<()> {
        let f = self.flow_threshold_px as f64;
        check_config("flow_threshold_px", f, "a distance >= 0 in pixels", f >= 0.0)?;
        let r = self.depth_threshold_rel as f64;
        check_config("depth_threshold_rel", r, "a fraction >= 0", r >= 0.0)?;
        let a = self.depth_threshold_abs_m as f64;
        check_config("depth_threshold_abs_m", a, "a depth >= 0 in metres", a >= 0.0)
    }
}

/// Result of the depth-consistency check.
#[derive(Clone, Debug)]
pub struct DepthCheck {
    /// Flagged as moving: flow or depth disagrees with the rigid motion.
    pub moving: Mask,
    /// Where the check could be made: depth in a, the static point in front of b and inside
    /// its image (a point that leaves the view has no correspondence to compare).
    pub checked: Mask,
    /// `|measured flow - rigid flow|`, pixels (NaN where not checked).
    pub flow_residual_px: Image<f32>,
}

/// Flags pixels of frame a whose measured flow `flow_ab` (a -> b) disagrees with the rigid flow
/// of a static point (from `depth_a_m`, `camera`, `b_from_a`), and, with `depth_b_m` given and
/// `compare_depth` set, whose depth in b at `x + flow(x)` (nearest pixel, skipped where b has no
/// depth) disagrees with the depth predicted by the motion. An object moving along its
/// epipolar line passes the Sampson test but not this one.
pub fn depth_consistency(
    flow_ab: &FlowField,
    depth_a_m: &Image<f32>,
    depth_b_m: Option<&Image<f32>>,
    camera: &PinholeCamera,
    b_from_a: &Se3,
    config: &DepthCheckConfig,
) -> Result<DepthCheck> {
    config.validate()?;
    let (w, h) = (flow_ab.width(), flow_ab.height());
    check_size("depth of frame a", w, h, depth_a_m.width(), depth_a_m.height())?;
    if let Some(d) = depth_b_m {
        check_size("depth of frame b", w, h, d.width(), d.height())?;
    }
    let rigid = rigid_flow(depth_a_m, camera, b_from_a)?;
    let n = w * h;
    let mut moving = vec![false; n];
    let mut checked = vec![false; n];
    let mut residual = vec![f32::NAN; n];
    for i in 0..n {
        let (ru, rv) = (rigid.flow.u().data()[i], rigid.flow.v().data()[i]);
        let (mu, mv) = (flow_ab.u().data()[i], flow_ab.v().data()[i]);
        if !(ru.is_finite() && rv.is_finite() && mu.is_finite() && mv.is_finite()) {
            continue;
        }
        // A static point that leaves the view has no correspondence the flow could find.
        let (tx, ty) = ((i % w) as f32 + ru, (i / w) as f32 + rv);
        if !(tx >= 0.0 && ty >= 0.0 && tx <= (w - 1) as f32 && ty <= (h - 1) as f32) {
            continue;
        }
        checked[i] = true;
        let r = (mu - ru).hypot(mv - rv);
        residual[i] = r;
        let mut flag = r > config.flow_threshold_px;
        if let (Some(db), true) = (depth_b_m, config.compare_depth) {
            let (x, y) = ((i % w) as f32 + mu, (i / w) as f32 + mv);
            let (xi, yi) = (x.round(), y.round());
            if xi >= 0.0 && yi >= 0.0 && (xi as usize) < w && (yi as usize) < h {
                let measured = db[(xi as usize, yi as usize)];
                let predicted = rigid.depth_in_b_m.data()[i];
                if measured.is_finite() && measured > 0.0 {
                    let tol = config.depth_threshold_abs_m + config.depth_threshold_rel * predicted;
                    flag |= (measured - predicted).abs() > tol;
                }
            }
        }
        moving[i] = flag;
    }
    Ok(DepthCheck {
        moving: image_from(w, h, moving),
        checked: image_from(w, h, checked),
        flow_residual_px: image_from(w, h, residual),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fundamental::{estimate_fundamental, fundamental_from_pose, FundamentalConfig};
    use crate::rng::SplitMix64;
    use rodyn_geom::{Distortion, Vec6};

    fn random_mask(w: usize, h: usize, seed: u64, per_mille: usize) -> Mask {
        let mut rng = SplitMix64::new(seed, 0);
        Image::from_fn(w, h, |_, _| rng.below(1000) < per_mille)
    }

    #[test]
    fn depth_trim_matches_its_twin_and_cuts_the_halo() {
        let mut rng = SplitMix64::new(5, 1);
        for (w, h, r) in [(23usize, 17usize, 3usize), (40, 9, 0), (9, 31, 7), (1, 12, 2), (15, 1, 4)] {
            let m = random_mask(w, h, r as u64 + 11, 400);
            let d = Image::from_fn(w, h, |_, _| match rng.below(10) {
                0 => 0.0,
                k => 0.5 + 0.3 * k as f32,
            });
            let fast = trim_mask_by_depth(&m, &d, r, 0.4).unwrap();
            assert_eq!(fast, trim_mask_by_depth_reference(&m, &d, r, 0.4).unwrap(), "{w}x{h} r {r}");
        }
        // A person at 1.5 m in front of a wall at 3 m; the mask spills 5 px over the wall.
        let (w, h) = (60, 40);
        let person = |x: usize, y: usize| (20..35).contains(&x) && y >= 8;
        let depth = Image::from_fn(w, h, |x, y| if person(x, y) { 1.5 } else { 3.0 });
        let mask = Image::from_fn(w, h, |x, y| (15..40).contains(&x) && y >= 3);
        let trimmed = trim_mask_by_depth(&mask, &depth, 8, 0.4).unwrap();
        assert_eq!(trimmed, Image::from_fn(w, h, person), "exactly the person is left");
        // Mask pixels without depth stay, next to mask pixels with depth or not (a band without
        // depth, as at the TUM image's right edge). A mask on one surface stays whole.
        let holes = Image::from_fn(w, h, |x, y| if x == 16 { 0.0 } else { depth[(x, y)] });
        assert!(trim_mask_by_depth(&mask, &holes, 8, 0.4).unwrap()[(16, 20)]);
        let band = Image::from_fn(w, h, |x, y| if x >= 25 { 0.0 } else { depth[(x, y)] });
        let kept = trim_mask_by_depth(&mask, &band, 8, 0.4).unwrap();
        assert!((25..40).all(|x| kept[(x, 20)]));
        assert_eq!(trim_mask_by_depth(&mask, &Image::filled(w, h, 0.0f32), 8, 0.4).unwrap(), mask);
        let wall = Image::filled(w, h, 3.0f32);
        assert_eq!(trim_mask_by_depth(&mask, &wall, 8, 0.4).unwrap(), mask);
        assert!(trim_mask_by_depth(&mask, &Image::filled(5, 5, 1.0), 8, 0.4).is_err());
        assert!(trim_mask_by_depth(&mask, &depth, 8, 0.0).is_err());
    }

    #[test]
    fn dilation_matches_brute_force() {
        for seed in 0..3 {
            let m = random_mask(37, 23, seed, 15);
            for r in [0, 1, 2, 5] {
                for el in [Structuring::Square { radius_px: r }, Structuring::Disk { radius_px: r }] {
                    assert_eq!(dilate(&m, el), dilate_reference(&m, el), "seed {seed} {el:?}");
                }
            }
        }
        let mut one = Image::filled(11, 11, false);
        one[(5, 5)] = true;
        let disk = dilate(&one, Structuring::Disk { radius_px: 3 });
        assert_eq!(disk.data().iter().filter(|&&b| b).count(), 29, "lattice points in a radius-3 disk");
        assert!(disk[(8, 5)] && !disk[(8, 6)] && disk[(7, 7)]);
        let d = distance_to_mask(&one);
        assert_eq!(d[(8, 9)], 5.0);
    }

    #[test]
    fn thresholds_fusion_and_or() {
        let img = Image::from_fn(10, 10, |x, y| (y * 10 + x) as f32);
        assert_eq!(percentile(img.data(), 85.0).unwrap(), Some(84.15));
        assert_eq!(percentile(img.data(), 0.0).unwrap(), Some(0.0));
        assert_eq!(percentile(img.data(), 100.0).unwrap(), Some(99.0));
        assert_eq!(percentile(&[f32::NAN], 50.0).unwrap(), None);
        assert!(percentile(img.data(), 101.0).is_err());
        let (m, t) = threshold(&img, ThresholdRule::Percentile { percentile: 85.0 }).unwrap();
        assert_eq!(t, 84.15);
        assert_eq!(m.data().iter().filter(|&&b| b).count(), 15);
        let (m2, _) = threshold(&img, ThresholdRule::Fixed { e_th: 89.5 }).unwrap();
        assert_eq!(m2.data().iter().filter(|&&b| b).count(), 10);
        let a = random_mask(8, 6, 1, 500);
        let b = random_mask(8, 6, 2, 500);
        let c = random_mask(8, 6, 3, 500);
        let all = fuse_windows(&[&a, &b, &c], 3).unwrap();
        let two = fuse_windows(&[&a, &b, &c], 2).unwrap();
        let any = fuse_windows(&[&a, &b, &c], 1).unwrap();
        for i in 0..48 {
            let k = [&a, &b, &c].iter().filter(|m| m.data()[i]).count();
            assert_eq!(all.data()[i], k == 3);
            assert_eq!(two.data()[i], k >= 2);
            assert_eq!(any.data()[i], k >= 1);
        }
        assert_eq!(or_masks(&a, &b).unwrap(), fuse_windows(&[&a, &b], 1).unwrap());
        assert!(fuse_windows(&[&a, &b], 3).is_err());
        assert!(fuse_windows(&[], 1).is_err());
        assert!(or_masks(&a, &Image::filled(3, 3, false)).is_err());
    }

    /// A two-view synthetic scene: a wall at 4 m and a block (x in [60, 100), y in [40, 80) of
    /// image a) at 2 m, camera b translated 0.1 m along x (epipolar lines are the image rows).
    /// The block also moves 0.05 m along x between the frames: its flow stays on its epipolar
    /// line, so the Sampson distance cannot see it.
    fn epipolar_scene() -> (PinholeCamera, Se3, Image<f32>, Image<f32>, FlowField, Mask) {
        let (w, h) = (160, 120);
        let cam = PinholeCamera::new(w, h, 150.0, 150.0, 79.5, 59.5, Distortion::none()).unwrap();
        let b_from_a = Se3::exp(&Vec6::new(-0.1, 0.0, 0.0, 0.0, 0.0, 0.0));
        let in_block = |x: usize, y: usize| (60..100).contains(&x) && (40..80).contains(&y);
        let depth_a = Image::from_fn(w, h, |x, y| if in_block(x, y) { 2.0 } else { 4.0 });
        // Flow of a point at depth d under a pure x translation tx: fx * tx / d.
        let flow = FlowField::from_fn(w, h, |x, y| {
            let d = depth_a[(x, y)] as f64;
            let tx = if in_block(x, y) { -0.1 + 0.05 } else { -0.1 };
            [(150.0 * tx / d) as f32, 0.0]
        });
        // b's depth: the wall at 4 m, the block (moved) still at 2 m.
        let depth_b = Image::from_fn(w, h, |_, _| 4.0f32);
        let truth = Image::from_fn(w, h, in_block);
        (cam, b_from_a, depth_a, depth_b, flow, truth)
    }

    #[test]
    fn block_moving_along_epipolar_line_passes_sampson_but_not_the_depth_check() {
        let (cam, b_from_a, depth_a, depth_b, flow, truth) = epipolar_scene();
        // Sampson: the true F and a RANSAC F both leave the block at ~0.
        let k = Mat3::new(cam.fx, 0.0, cam.cx, 0.0, cam.fy, cam.cy, 0.0, 0.0, 1.0);
        let f_true = fundamental_from_pose(&k, &b_from_a).unwrap();
        let s = sampson_image(&flow, &f_true);
        assert!(s.data().iter().all(|&d| d < 1e-4), "all flow is on its epipolar line");
        // The depth check catches exactly the block (flow residual 150 * 0.05 / 2 = 3.75 px).
        let cfg = DepthCheckConfig { compare_depth: false, ..DepthCheckConfig::default() };
        let check = depth_consistency(&flow, &depth_a, None, &cam, &b_from_a, &cfg).unwrap();
        assert_eq!(check.moving, truth);
        assert!((check.flow_residual_px[(70, 50)] - 3.75).abs() < 1e-4);
        assert!(check.flow_residual_px[(10, 10)].abs() < 1e-4);
        // Depth alone: the block's predicted depth in b is 2 m, b measures 4 m where the flow
        // lands... unless that is the block's own new position. Here b's depth is the wall
        // everywhere, so the depth test flags the block too.
        let cfg = DepthCheckConfig { flow_threshold_px: 100.0, ..DepthCheckConfig::default() };
        let check = depth_consistency(&flow, &depth_a, Some(&depth_b), &cam, &b_from_a, &cfg).unwrap();
        assert_eq!(check.moving, truth);
        // Missing depth is not checked and not flagged.
        let mut holes = depth_a.clone();
        holes[(70, 50)] = 0.0;
        let check = depth_consistency(&flow, &holes, None, &cam, &b_from_a, &DepthCheckConfig::default()).unwrap();
        assert!(!check.checked[(70, 50)] && !check.moving[(70, 50)] && check.flow_residual_px[(70, 50)].is_nan());
        // A distorted camera is refused.
        let dist = PinholeCamera { distortion: Distortion { k1: 0.1, ..Distortion::none() }, ..cam };
        assert!(matches!(rigid_flow(&depth_a, &dist, &b_from_a), Err(VisionError::DistortedCamera { .. })));
        assert!(depth_consistency(&flow, &Image::filled(3, 3, 1.0), None, &cam, &b_from_a, &cfg).is_err());
    }

    #[test]
    fn sampson_mask_flags_off_epipolar_motion_with_a_ransac_f() {
        // A general motion with enough parallax: F is only pinned down by depth variation off a
        // plane. With a 0.1 m baseline and +-0.5 m bumps at 4 m (~1 px of parallax) an F with
        // another epipole explained the block's motion as parallax within 1 px (measured: every
        // point an inlier), so the baseline is 0.3 m and the wall bumps span 2.5-5.5 m.
        let (w, h) = (160, 120);
        let cam = PinholeCamera::new(w, h, 150.0, 150.0, 79.5, 59.5, Distortion::none()).unwrap();
        let b_from_a = Se3::exp(&Vec6::new(-0.3, 0.05, 0.1, 0.01, -0.02, 0.005));
        let in_block = |x: usize, y: usize| (60..100).contains(&x) && (40..80).contains(&y);
        let depth_a = Image::from_fn(w, h, |x, y| {
            let (xf, yf) = (x as f32, y as f32);
            if in_block(x, y) {
                2.0 + 0.2 * (xf / 7.0).sin() * (yf / 9.0).cos()
            } else {
                4.0 + 1.5 * (xf / 15.0).sin() * (yf / 20.0).cos()
            }
        });
        let rigid = rigid_flow(&depth_a, &cam, &b_from_a).unwrap().flow;
        // The block also moves 6 px down in the image.
        let flow = FlowField::from_fn(w, h, |x, y| {
            let [u, v] = rigid.at(x, y);
            [u, v + if in_block(x, y) { 6.0 } else { 0.0 }]
        });
        let corrs = flow_correspondences(&flow, 2, None).unwrap();
        let est = estimate_fundamental(&corrs, &FundamentalConfig::default()).unwrap();
        let s = sampson_image(&flow, &est.f);
        let (mask, _) = threshold(&s, ThresholdRule::Fixed { e_th: 1.0 }).unwrap();
        let (mut hit, mut block, mut false_alarm) = (0, 0, 0);
        for y in 0..h {
            for x in 0..w {
                if in_block(x, y) {
                    block += 1;
                    hit += mask[(x, y)] as usize;
                } else {
                    false_alarm += mask[(x, y)] as usize;
                }
            }
        }
        assert!(hit as f64 >= 0.95 * block as f64, "{hit} of {block} block pixels flagged");
        assert_eq!(false_alarm, 0, "static pixels flagged");
        // The 85th-percentile rule of the released code flags the block (13% of the image) and
        // a few static pixels with the largest (still tiny) distances.
        let (pmask, t) = threshold(&s, ThresholdRule::Percentile { percentile: 85.0 }).unwrap();
        assert!(t < 1e-3, "the 85th percentile is a static pixel's distance: {t}");
        assert!((0..h).all(|y| (0..w).all(|x| !in_block(x, y) || pmask[(x, y)])));
    }
}
