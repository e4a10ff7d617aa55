//! Motion masks (SPEC 6): what moves in a frame, so no moving pixel feeds tracking, the keyframe
//! database or bundle adjustment.
//!
//! - Semantic: the frame's own mask ([`crate::Frame::motion_mask`]: a segmentation of movable
//!   classes, precomputed labels, or ground truth), every frame.
//! - Flow warp (keyframes): dense optical flow (DIS) from the keyframe to each of the last N
//!   keyframes, a fundamental matrix by RANSAC from the flow (on pixels the semantic mask leaves),
//!   the Sampson distance of every pixel, thresholded per window (the code: its 85th
//!   percentile); moving where flagged in at least `min_windows` of the windows (the code: all).
//! - Depth consistency (beyond the paper; keyframes, after tracking): with depth and the
//!   estimated relative pose a static pixel's flow is known; where the measured flow (or the
//!   other keyframe's depth) disagrees, the pixel moves. This catches motion along epipolar lines
//!   and objects that fill the view, which the Sampson test cannot see.
//!
//! - Map-consistency veto (beyond the paper, [`map_veto`]): a region of any part whose measured
//!   points lie on the static map's surface is static after all.
//!
//! The final mask is the OR of the parts, dilated ([`crate::config::PreprocessConfig`]).

use crate::config::{GridConfig, MapCheckConfig, MotionConfig};
use crate::state::{Dec, Enc};
use crate::SlamError;
use rodyn_field::{Engine, Field};
use rodyn_geom::{Image, PinholeCamera, Se3, Vec3};
use rodyn_vision::{
    depth_consistency, dis_flow, epipolar_motion_mask, fuse_windows, gray_to_f32, or_masks, DisConfig, FlowField, Mask,
    VisionError,
};

use std::collections::VecDeque;

/// A past keyframe as the flow windows need it.
struct WindowFrame {
    gray: Image<f32>,
    /// Its final motion mask (the witness's: it confirms only what it found static).
    moving: Mask,
    depth_m: Image<f32>,
    world_from_cam: Se3,
}

/// What the motion masker found for a keyframe.
#[derive(Clone, Debug)]
pub struct KeyframeMotion {
    /// Fused flow-warp mask (before the OR with the semantic one).
    pub flow_mask: Mask,
    /// Flows from this keyframe to each window keyframe (newest first), kept for the depth check.
    flows: Vec<FlowField>,
    /// Windows used.
    pub windows: usize,
}

/// The rolling window of keyframes and the settings.
pub struct MotionMasker {
    cfg: MotionConfig,
    dis: DisConfig,
    window: VecDeque<WindowFrame>,
}

impl MotionMasker {
    /// A masker with `cfg`.
    pub fn new(cfg: &MotionConfig) -> Self {
        Self { cfg: cfg.clone(), dis: DisConfig::preset(cfg.flow_preset), window: VecDeque::new() }
    }

    /// The flow-warp mask of a keyframe with grey image `gray` (processed), or None before the
    /// first window or with the flow mask off. `semantic`: pixels known to move (kept out of the
    /// fundamental-matrix fit).
    pub fn flow_mask(&self, gray: &Image<u8>, semantic: &Mask) -> Result<Option<KeyframeMotion>, SlamError> {
        if !self.cfg.flow || self.window.is_empty() {
            return Ok(None);
        }
        self.flow_against(gray, semantic, self.window.iter().map(|w| &w.gray)).map(Some)
    }

    /// The flow-warp mask of `gray` against each of `others` (grey, as f32), fused.
    fn flow_against<'a>(
        &self,
        gray: &Image<u8>,
        semantic: &Mask,
        others: impl ExactSizeIterator<Item = &'a Image<f32>>,
    ) -> Result<KeyframeMotion, SlamError> {
        let a = gray_to_f32(gray);
        let valid = Image::from_fn(semantic.width(), semantic.height(), |x, y| !semantic[(x, y)]);
        let mut masks = Vec::with_capacity(others.len());
        let mut flows = Vec::with_capacity(others.len());
        for other in others {
            let flow = dis_flow(&a, other, &self.dis)?;
            let moving = match epipolar_motion_mask(&flow, Some(&valid), &self.cfg.epipolar) {
                Ok(m) => m.moving,
                // Too few pixels outside the known movers for a fundamental matrix (a person at
                // the lens, a mask over the whole frame), or all of them on a line: this window
                // flags nothing (the depth check still has its flow).
                Err(VisionError::TooFewCorrespondences { .. } | VisionError::Degenerate { .. }) => {
                    Image::filled(gray.width(), gray.height(), false)
                }
                Err(e) => return Err(e.into()),
            };
            masks.push(moving);
            flows.push(flow);
        }
        let refs: Vec<&Mask> = masks.iter().collect();
        let o_th = self.cfg.min_windows.clamp(1, refs.len());
        let flow_mask = fuse_windows(&refs, o_th)?;
        Ok(KeyframeMotion { flow_mask, flows, windows: refs.len() })
    }

    /// The depth-consistency mask of a keyframe (depth `depth_m`, pose `world_from_cam`) from
    /// its flows `motion`: moving where flagged against at least `min_windows` windows.
    pub fn depth_mask(
        &self,
        motion: &KeyframeMotion,
        depth_m: &Image<f32>,
        world_from_cam: &Se3,
        camera: &PinholeCamera,
    ) -> Result<Option<Mask>, SlamError> {
        if !self.cfg.depth_check || motion.flows.is_empty() {
            return Ok(None);
        }
        let mut masks = Vec::with_capacity(motion.flows.len());
        for (flow, w) in motion.flows.iter().zip(&self.window) {
            let b_from_a = w.world_from_cam.inverse() * *world_from_cam;
            let check = depth_consistency(flow, depth_m, Some(&w.depth_m), camera, &b_from_a, &self.cfg.depth)?;
            masks.push(check.moving);
        }
        let refs: Vec<&Mask> = masks.iter().collect();
        let o_th = self.cfg.min_windows.clamp(1, refs.len());
        Ok(Some(fuse_windows(&refs, o_th)?))
    }

    /// Writes the keyframe window into a run's state.
    pub(crate) fn save_state(&self, e: &mut Enc) {
        e.usize(self.window.len());
        for w in &self.window {
            e.image(&w.gray);
            e.mask(&w.moving);
            e.image(&w.depth_m);
            e.se3(&w.world_from_cam);
        }
    }

    /// Reads the keyframe window [`MotionMasker::save_state`] wrote.
    pub(crate) fn load_state(&mut self, d: &mut Dec) -> Result<(), SlamError> {
        self.window.clear();
        for _ in 0..d.len(8)? {
            let (gray, moving, depth_m, world_from_cam) = (d.image()?, d.mask()?, d.image()?, d.se3()?);
            self.window.push_back(WindowFrame { gray, moving, depth_m, world_from_cam });
        }
        Ok(())
    }

    /// Adds a keyframe, with its final motion mask `moving`, to the window (the oldest leaves
    /// beyond `window` keyframes).
    pub fn push_keyframe(
        &mut self,
        gray: &Image<u8>,
        depth_m: &Image<f32>,
        moving: &Mask,
        world_from_cam: Se3,
    ) -> Result<(), SlamError> {
        let sizes =
            [(gray.width(), gray.height()), (depth_m.width(), depth_m.height()), (moving.width(), moving.height())];
        if sizes.iter().any(|&s| s != sizes[0] || s.0 == 0 || s.1 == 0) {
            return Err(SlamError::Config {
                field: "motion mask".into(),
                message: format!("keyframe window: grey, depth and mask sizes differ or are empty: {sizes:?}"),
            });
        }
        let clusters = self.cfg.map_check.enabled && self.cfg.map_check.free_cluster_points > 0;
        if !(self.cfg.flow || self.cfg.depth_check || self.cfg.map_check.keyframe_witness || clusters) {
            return Ok(());
        }
        let kf =
            WindowFrame { gray: gray_to_f32(gray), moving: moving.clone(), depth_m: depth_m.clone(), world_from_cam };
        self.window.push_front(kf);
        self.window.truncate(self.cfg.window);
        Ok(())
    }

    /// Updates the window keyframes' poses (after bundle adjustment moved them): `poses` newest
    /// first, as many as known.
    pub fn set_poses(&mut self, poses: impl Iterator<Item = Se3>) {
        for (w, p) in self.window.iter_mut().zip(poses) {
            w.world_from_cam = p;
        }
    }

    /// The window keyframes as witnesses for the map check (None with an empty window): they
    /// confirm static points with [`MapCheckConfig::keyframe_witness`] on, and tell where they
    /// saw through a point either way. `camera`: the processed images' camera; keyframes of
    /// another size are left out.
    pub fn witness<'a>(&'a self, camera: &'a PinholeCamera, cfg: &MapCheckConfig) -> Option<KeyframeWitness<'a>> {
        if self.window.is_empty() {
            return None;
        }
        let frames = self
            .window
            .iter()
            .filter(|w| (w.depth_m.width(), w.depth_m.height()) == (camera.width, camera.height))
            .map(|w| WitnessFrame {
                cam_from_world: w.world_from_cam.inverse(),
                depth_m: &w.depth_m,
                moving: &w.moving,
            })
            .collect();
        Some(KeyframeWitness {
            frames,
            camera,
            rel: cfg.witness_rel,
            abs_m: cfg.witness_abs_m,
            confirms: cfg.keyframe_witness,
        })
    }
}

/// `a OR b` (either may be absent).
pub fn or_opt(a: Option<&Mask>, b: Option<&Mask>) -> Result<Option<Mask>, SlamError> {
    Ok(match (a, b) {
        (Some(a), Some(b)) => Some(or_masks(a, b)?),
        (Some(m), None) | (None, Some(m)) => Some(m.clone()),
        (None, None) => None,
    })
}

/// `mask` without its connected regions (4-neighbour) of fewer than `min_px` pixels, and the
/// number of pixels dropped. The flow and depth parts flag specks where the flow is wrong
/// (texture, occlusion borders); a moving object covers far more pixels.
pub fn drop_small_regions(mask: &Mask, min_px: usize) -> (Mask, usize) {
    if min_px <= 1 {
        return (mask.clone(), 0);
    }
    let (label, count) = regions(mask);
    let mut size = vec![0usize; count + 1];
    for &l in &label {
        size[l as usize] += 1;
    }
    let kept: Vec<bool> = label.iter().map(|&l| l != 0 && size[l as usize] >= min_px).collect();
    let dropped = label.iter().zip(&kept).filter(|(&l, &k)| l != 0 && !k).count();
    (Image::from_vec(mask.width(), mask.height(), kept).unwrap_or_else(|_| mask.clone()), dropped)
}

/// Connected regions (4-neighbour) of `mask`: a label per pixel (0 = not in the mask, regions
/// from 1) and the number of regions.
fn regions(mask: &Mask) -> (Vec<u32>, usize) {
    regions_where(mask, |_, _| true)
}

/// Regions of `mask` split at depth steps: neighbours are connected where both have depth
/// (`depth_m` > 0, finite) differing by at most `rel` of the nearer one, or where neither has
/// depth (a depth hole at a silhouette does not bridge a person and the wall behind). `rel`
/// 0: [`regions`].
fn depth_regions(mask: &Mask, depth_m: &Image<f32>, rel: f64) -> (Vec<u32>, usize) {
    if rel <= 0.0 {
        return regions(mask);
    }
    let d = depth_m.data();
    let rel = rel as f32;
    regions_where(mask, |i, j| {
        let (a, b) = (d[i], d[j]);
        let (va, vb) = (a > 0.0 && a.is_finite(), b > 0.0 && b.is_finite());
        match (va, vb) {
            (true, true) => (a - b).abs() <= rel * a.min(b),
            (false, false) => true,
            _ => false,
        }
    })
}

/// Connected regions of `mask` where 4-neighbours `i`, `j` (pixel indices) are connected when
/// both are in the mask and `linked(i, j)`.
fn regions_where(mask: &Mask, linked: impl Fn(usize, usize) -> bool) -> (Vec<u32>, usize) {
    let (w, h) = (mask.width(), mask.height());
    let mut label = vec![0u32; w * h];
    let mut count = 0usize;
    let mut stack = Vec::new();
    for start in 0..w * h {
        if !mask.data()[start] || label[start] != 0 {
            continue;
        }
        count += 1;
        label[start] = count as u32;
        stack.push(start);
        while let Some(i) = stack.pop() {
            let (x, y) = (i % w, i / w);
            let mut visit = |j: usize| {
                if mask.data()[j] && label[j] == 0 && linked(i, j) {
                    label[j] = count as u32;
                    stack.push(j);
                }
            };
            if x > 0 {
                visit(i - 1);
            }
            if x + 1 < w {
                visit(i + 1);
            }
            if y > 0 {
                visit(i - w);
            }
            if y + 1 < h {
                visit(i + w);
            }
        }
    }
    (label, count)
}

/// The flow window's keyframes as witnesses of a world point ([`MotionMasker::witness`]).
pub struct KeyframeWitness<'a> {
    frames: Vec<WitnessFrame<'a>>,
    camera: &'a PinholeCamera,
    rel: f64,
    abs_m: f64,
    /// The map check takes its word for static points ([`KeyframeWitness::is_static`]); else
    /// it asks only where a keyframe saw through a point.
    confirms: bool,
}

struct WitnessFrame<'a> {
    cam_from_world: Se3,
    depth_m: &'a Image<f32>,
    /// The keyframe's motion mask: where it marked a pixel moving, it measured the person (or
    /// the object) and confirms nothing. A person walking is where he was a frame ago, and the
    /// keyframe a frame ago saw him there; it had him masked.
    moving: &'a Mask,
}

impl<'a> KeyframeWitness<'a> {
    /// The same keyframes, asked only where they saw through a point (for the flow and depth
    /// parts, which come from these keyframes).
    pub fn without_confirming(self) -> Self {
        Self { confirms: false, ..self }
    }

    /// Whether the map check takes the keyframes' word for static points.
    pub fn confirms(&self) -> bool {
        self.confirms
    }

    /// Whether a keyframe saw through world point `p`: `p` in its view, and its depth there
    /// beyond `p`'s by more than the tolerance. Direct evidence that `p` was free space when
    /// that keyframe was taken (the map's SDF also reads free in space it never saw).
    pub fn saw_through(&self, p: &Vec3) -> bool {
        self.look(p).saw_through
    }

    /// Whether world point `p` is static by the keyframes' depth: a keyframe measured it (its
    /// depth at `p`'s pixel within the tolerance of `p`'s) where its own mask found nothing
    /// moving, and none saw through it (measured farther than that). Keyframes that measured
    /// something in front of `p` (an occluder) or nothing there say nothing. This is the
    /// keyframes' own answer: whether the map check takes it is [`Self::confirms`].
    pub fn is_static(&self, p: &Vec3) -> bool {
        self.look(p).is_static()
    }

    /// What the keyframes saw at world point `p`, in one pass over them.
    fn look(&self, p: &Vec3) -> Look {
        let mut look = Look::default();
        for f in &self.frames {
            let q = f.cam_from_world.transform_point(p);
            // (`witness` keeps only keyframes of the camera's size.)
            let Some(at) = self.camera.nearest_pixel(&q) else { continue };
            let d = f.depth_m[at] as f64;
            if !(d > 0.0 && d.is_finite()) {
                continue;
            }
            let tolerance = self.rel * q.z + self.abs_m;
            look.saw_through |= d > q.z + tolerance;
            look.confirmed |= !f.moving[at] && (d - q.z).abs() <= tolerance;
        }
        look
    }
}

/// What the window keyframes saw at a point ([`KeyframeWitness::look`]).
#[derive(Clone, Copy, Debug, Default)]
struct Look {
    /// A keyframe measured it where its own mask left the pixel static.
    confirmed: bool,
    /// A keyframe measured beyond it.
    saw_through: bool,
}

impl Look {
    /// Static: confirmed, and no keyframe saw through it.
    fn is_static(self) -> bool {
        self.confirmed && !self.saw_through
    }
}

/// The map check's grid: every `stride`-th pixel in x and y of a `width` x `height` image.
struct CheckGrid {
    width: usize,
    height: usize,
    stride: usize,
}

impl CheckGrid {
    /// Per pixel: it lies in a static piece (`is_static[label]`) and its nearest grid point is in
    /// a free-space cluster of that piece with at least `min_points` points (0: none). `at`:
    /// the pixel index of each checked point, `free`: whether it is in the map's free space.
    fn free_clusters(
        &self,
        at: &[usize],
        free: &[bool],
        label: &[u32],
        is_static: &[bool],
        min_points: usize,
    ) -> Vec<bool> {
        let (w, h, s) = (self.width, self.height, self.stride);
        if min_points == 0 || w == 0 || h == 0 {
            return vec![false; w * h];
        }
        let (gw, gh) = (w.div_ceil(s), h.div_ceil(s));
        let cell = |x: usize, y: usize| (x / s) + gw * (y / s);
        let mut piece = vec![0u32; gw * gh];
        for (&i, &f) in at.iter().zip(free) {
            let l = label[i];
            if f && is_static[l as usize] {
                piece[cell(i % w, i / w)] = l;
            }
        }
        let Ok(grid) = Image::from_vec(gw, gh, piece.iter().map(|&l| l > 0).collect()) else {
            return vec![false; w * h];
        };
        let (cluster, n) = regions_where(&grid, |a, b| piece[a] == piece[b]);
        let mut size = vec![0usize; n + 1];
        for &c in &cluster {
            size[c as usize] += 1;
        }
        let kept: Vec<bool> = cluster.iter().map(|&c| c > 0 && size[c as usize] >= min_points).collect();
        (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                let c = ((x + s / 2) / s).min(gw - 1) + gw * ((y + s / 2) / s).min(gh - 1);
                label[i] > 0 && kept[c] && piece[c] == label[i]
            })
            .collect()
    }
}

/// What the map-consistency veto did to a mask.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct VetoStats {
    /// Regions of the mask.
    pub regions: usize,
    /// Of which found on the map's surface and dropped (regions: pieces split at depth steps;
    /// free-space clusters may keep some of their pixels, counted in `rescued_pixels`).
    pub dropped: usize,
    /// Pixels dropped.
    pub dropped_pixels: usize,
    /// Checked points found static by the keyframe witness and not on the map's surface.
    pub witnessed_points: usize,
    /// Pixels of regions found static that a free-space cluster kept
    /// ([`crate::config::MapCheckConfig::free_cluster_points`]).
    pub rescued_pixels: usize,
}

/// What the map-consistency veto made of a mask.
#[derive(Clone, Debug, PartialEq)]
pub struct VetoOutcome {
    /// The mask without its regions on the map's surface (but with their free-space clusters).
    pub kept: Mask,
    /// Of those, the regions whose points mostly read free in the map (SDF above 0.5
    /// truncations at the point itself), and the free-space clusters: something now stands
    /// where the map (or a keyframe, for the clusters) saw through, so they move for certain.
    /// The map reads free in space it never saw too, so the regions' part is a weaker claim
    /// than the clusters'.
    pub in_free_space: Mask,
    /// Counts.
    pub stats: VetoStats,
}

/// The map-consistency veto ([`crate::config::MapCheckConfig`]): `mask` without its regions
/// (split at depth steps of `grid.depth_step_rel`) whose measured points (depth `depth_m`, ray
/// directions `dir(i)` of pixel `i` with z = 1, camera at `world_from_cam`) mostly lie on the
/// surface of `field`. A point is on the surface
/// where |SDF| < `sdf_tolerance` there and the map holds free space in front of it (SDF above
/// 0.5 at 1.5 truncations `truncation_m` towards the camera): space the map never saw (SDF near
/// its initial 0 everywhere) is not taken for surface. Points outside the map's box, and pixels
/// without depth, are not checked. A piece with fewer than `split_min_points` checked points (a
/// strip along a depth edge) is judged with the plain 4-connected region it lies in; a region
/// with fewer than `min_points` keeps its label. With a `witness`, a point it finds static
/// counts as on the surface too (with [`KeyframeWitness::confirms`]). In a region found static, a
/// cluster of at least `free_cluster_points` checked points in free space (SDF above 0.5 at the
/// point and a window keyframe saw through it, neither on the surface nor witnessed;
/// 4-connected on the check grid, within one piece) keeps its pixels, those nearest to its
/// points: a person in front of a desk that one network blob covers, with no depth step between
/// them (his feet on the floor), stands where the keyframes saw through.
#[allow(clippy::too_many_arguments)]
pub fn map_veto(
    engine: &mut Engine,
    field: &Field,
    mask: &Mask,
    depth_m: &Image<f32>,
    dir: impl Fn(u32) -> [f32; 3],
    world_from_cam: &Se3,
    truncation_m: f64,
    (cfg, grid): (&MapCheckConfig, &GridConfig),
    witness: Option<&KeyframeWitness<'_>>,
) -> Result<VetoOutcome, SlamError> {
    if (depth_m.width(), depth_m.height()) != (mask.width(), mask.height()) {
        return Err(SlamError::Config {
            field: "motion mask".into(),
            message: format!(
                "map check: mask {}x{}, depth {}x{}",
                mask.width(),
                mask.height(),
                depth_m.width(),
                depth_m.height()
            ),
        });
    }
    // Pieces split at depth steps, and the plain regions they lie in: a piece with too few
    // checked points (a strip along a depth edge) is decided by its plain region.
    let (label, count) = depth_regions(mask, depth_m, grid.depth_step_rel);
    let (parent_label, parents) = regions(mask);
    let mut stats = VetoStats { regions: count, ..VetoStats::default() };
    if count == 0 {
        return Ok(VetoOutcome { kept: mask.clone(), in_free_space: mask.clone(), stats });
    }
    let mut parent = vec![0u32; count + 1];
    for (&l, &p) in label.iter().zip(&parent_label) {
        parent[l as usize] = p;
    }
    let (w, h) = (mask.width(), mask.height());
    let b = field.bound();
    let inside = |p: &Vec3| (0..3).all(|k| p[k] > b.min[k] && p[k] < b.max[k]);
    let stride = grid.stride_px.max(1);
    let centre = world_from_cam.translation;
    let (mut points, mut owner, mut witnessed, mut at) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut through = Vec::new();
    for y in (0..h).step_by(stride) {
        for x in (0..w).step_by(stride) {
            let i = x + w * y;
            let d = depth_m.data()[i];
            if label[i] == 0 || !(d > 0.0 && d.is_finite()) {
                continue;
            }
            let r = dir(i as u32);
            let p = world_from_cam.transform_point(&Vec3::new((r[0] * d) as f64, (r[1] * d) as f64, (r[2] * d) as f64));
            let towards_camera = centre - p;
            let front = p + towards_camera * (1.5 * truncation_m / towards_camera.norm().max(1e-9));
            if inside(&p) && inside(&front) {
                points.push([p.x as f32, p.y as f32, p.z as f32]);
                points.push([front.x as f32, front.y as f32, front.z as f32]);
                owner.push(label[i]);
                let look =
                    witness.filter(|w| w.confirms || cfg.free_cluster_points > 0).map(|w| (w.confirms, w.look(&p)));
                witnessed.push(look.is_some_and(|(confirms, l)| confirms && l.is_static()));
                through.push(cfg.free_cluster_points > 0 && look.is_some_and(|(_, l)| l.saw_through));
                at.push(i);
            }
        }
    }
    let values = engine.query(field, &points, false)?;
    let (mut checked, mut on_surface) = (vec![0usize; count + 1], vec![0usize; count + 1]);
    let (mut parent_checked, mut parent_on) = (vec![0usize; parents + 1], vec![0usize; parents + 1]);
    let (mut free, mut parent_free) = (vec![0usize; count + 1], vec![0usize; parents + 1]);
    let mut free_point = Vec::with_capacity(owner.len());
    for (((v, &r), &seen), &seen_through) in values.chunks_exact(2).zip(&owner).zip(&witnessed).zip(&through) {
        let on_map = (v[0][0] as f64).abs() < cfg.sdf_tolerance && v[1][0] > 0.5;
        stats.witnessed_points += usize::from(seen && !on_map);
        let on = usize::from(on_map || seen);
        let in_free = usize::from(v[0][0] > 0.5);
        free_point.push(in_free == 1 && on == 0 && seen_through);
        let q = parent[r as usize] as usize;
        checked[r as usize] += 1;
        on_surface[r as usize] += on;
        free[r as usize] += in_free;
        parent_checked[q] += 1;
        parent_on[q] += on;
        parent_free[q] += in_free;
    }
    let min_points = cfg.min_points.max(1);
    let share_at_least =
        |checked: usize, n: usize| checked >= min_points && n as f64 >= cfg.static_share * checked as f64;
    // A piece large enough is judged on its own, a small one with its plain region.
    let judge = |r: usize, own: &[usize], whole: &[usize]| {
        let q = parent[r] as usize;
        r > 0
            && if checked[r] >= cfg.split_min_points.max(min_points) || parent_checked[q] == checked[r] {
                share_at_least(checked[r], own[r])
            } else {
                share_at_least(parent_checked[q], whole[q])
            }
    };
    let is_static: Vec<bool> = (0..=count).map(|r| judge(r, &on_surface, &parent_on)).collect();
    let is_free: Vec<bool> = (0..=count).map(|r| !is_static[r] && judge(r, &free, &parent_free)).collect();
    stats.dropped = is_static.iter().filter(|&&s| s).count();
    let grid = CheckGrid { width: w, height: h, stride };
    let rescued = grid.free_clusters(&at, &free_point, &label, &is_static, cfg.free_cluster_points);
    let mut out = mask.clone();
    for ((m, &l), &r) in out.data_mut().iter_mut().zip(&label).zip(&rescued) {
        if l > 0 && is_static[l as usize] {
            if r {
                stats.rescued_pixels += 1;
            } else {
                *m = false;
                stats.dropped_pixels += 1;
            }
        }
    }
    let in_free_space =
        Image::from_vec(w, h, label.iter().zip(&rescued).map(|(&l, &r)| r || (l > 0 && is_free[l as usize])).collect())
            .unwrap_or_else(|_| Image::filled(w, h, false));
    Ok(VetoOutcome { kept: out, in_free_space, stats })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_regions_are_dropped_and_large_ones_kept() {
        // A 3x3 block (9 px), a single pixel, and a 2x5 bar (10 px).
        let m = Image::from_fn(12, 8, |x, y| (x < 3 && y < 3) || (x == 6 && y == 6) || ((9..11).contains(&x) && y < 5));
        let (kept, dropped) = drop_small_regions(&m, 10);
        assert_eq!(dropped, 10);
        assert_eq!(kept, Image::from_fn(12, 8, |x, y| (9..11).contains(&x) && y < 5));
        assert_eq!(drop_small_regions(&m, 0), (m.clone(), 0));
        assert_eq!(drop_small_regions(&m, 2).1, 1);
    }

    #[test]
    fn regions_are_4_connected() {
        // Two blocks touching only at a corner are two regions; a column is one.
        let m = Image::from_fn(6, 4, |x, y| (x < 2 && y < 2) || (x == 2 && y == 2) || (x == 5));
        let (label, n) = regions(&m);
        assert_eq!(n, 3);
        assert_eq!(label[0], label[1 + 6]);
        assert_ne!(label[0], label[2 + 2 * 6]);
        assert!((0..4).all(|y| label[5 + 6 * y] == label[5]));
        assert!(label.iter().zip(m.data()).all(|(&l, &v)| (l > 0) == v));
    }

    #[test]
    fn keyframes_witness_points_they_measured_and_none_saw_through() {
        use rodyn_geom::Distortion;
        let cam = PinholeCamera::new(40, 30, 40.0, 40.0, 19.5, 14.5, Distortion::none()).unwrap();
        let cfg = MotionConfig::default();
        let check = MapCheckConfig::default();
        let mut masker = MotionMasker::new(&cfg);
        assert!(masker.witness(&cam, &check).is_none(), "no keyframe, no witness");
        // Keyframe 1 at the origin sees a wall at 2 m; keyframe 2, 0.5 m to the right, sees
        // the wall too except for a pillar at 1 m in its left half.
        let gray = Image::filled(40, 30, 0u8);
        let wall = Image::filled(40, 30, 2.0f32);
        let still = Image::filled(40, 30, false);
        masker.push_keyframe(&gray, &wall, &still, Se3::identity()).unwrap();
        let right = Se3::new(rodyn_geom::So3::identity(), Vec3::new(0.5, 0.0, 0.0));
        let pillar = Image::from_fn(40, 30, |x, _| if x < 20 { 1.0f32 } else { 2.0 });
        masker.push_keyframe(&gray, &pillar, &still, right).unwrap();
        let w = masker.witness(&cam, &check).unwrap();
        // On the wall, seen by both (keyframe 2 left of the pillar's reach: x > 0.5 m).
        assert!(w.is_static(&Vec3::new(0.9, 0.1, 2.0)));
        // On the wall where keyframe 2's pillar hides it: keyframe 1 witnesses, 2 says nothing.
        assert!(w.is_static(&Vec3::new(0.0, 0.0, 2.0)));
        // A point at 1.5 m: keyframe 1 saw the wall behind it, keyframe 2 its pillar in front.
        assert!(!w.is_static(&Vec3::new(0.0, 0.0, 1.5)));
        // Within the tolerance (5% of the depth plus 3 cm: 12.4 cm at 1.88 m) and beyond it.
        assert!(w.is_static(&Vec3::new(0.9, 0.0, 1.88)));
        assert!(!w.is_static(&Vec3::new(0.9, 0.0, 1.8)));
        // Behind the wall (occluded for both) and out of view: no witness.
        assert!(!w.is_static(&Vec3::new(0.9, 0.0, 3.0)));
        assert!(!w.is_static(&Vec3::new(50.0, 0.0, 2.0)));
        assert!(!w.is_static(&Vec3::new(0.0, 0.0, -2.0)));
        // Keyframe 2 alone: its pillar, seen from 0.5 m to the right (u = 15.5 -> 16), confirms
        // a point on it (projected the wrong way it would fall out of view).
        let mut moved = MotionMasker::new(&cfg);
        moved.push_keyframe(&gray, &pillar, &still, right).unwrap();
        assert!(moved.witness(&cam, &check).unwrap().is_static(&Vec3::new(0.4, 0.0, 1.0)));
        // A person standing at 1.5 m in one keyframe, gone in the other: one keyframe saw
        // through him, so he is not static.
        let mut walked = MotionMasker::new(&cfg);
        let at_1_5 = Image::filled(40, 30, 1.5f32);
        walked.push_keyframe(&gray, &at_1_5, &still, Se3::identity()).unwrap();
        let person = Vec3::new(0.0, 0.0, 1.5);
        assert!(walked.witness(&cam, &check).unwrap().is_static(&person));
        walked.push_keyframe(&gray, &wall, &still, Se3::identity()).unwrap();
        assert!(!walked.witness(&cam, &check).unwrap().is_static(&person));
        // A keyframe that had him masked confirms nothing there (he may have moved a step).
        let mut masked = MotionMasker::new(&cfg);
        let him = Image::from_fn(40, 30, |x, y| (15..25).contains(&x) && (10..20).contains(&y));
        masked.push_keyframe(&gray, &at_1_5, &him, Se3::identity()).unwrap();
        assert!(!masked.witness(&cam, &check).unwrap().is_static(&person));
        assert!(masked.witness(&cam, &check).unwrap().is_static(&Vec3::new(0.5, 0.0, 1.5)));
        // Sizes that do not match, and empty images, are errors.
        let err = masked.push_keyframe(&gray, &Image::filled(20, 30, 1.0f32), &still, Se3::identity()).unwrap_err();
        assert!(err.to_string().contains("sizes differ"), "{err}");
        let empty = (Image::filled(0, 0, 0u8), Image::filled(0, 0, 0.0f32), Image::filled(0, 0, false));
        assert!(masked.push_keyframe(&empty.0, &empty.1, &empty.2, Se3::identity()).is_err());
        // A keyframe that measured nothing there says nothing (at 2 cm a depth of 0 would be
        // within the tolerance of 3.1 cm).
        let mut holes = MotionMasker::new(&cfg);
        holes.push_keyframe(&gray, &Image::filled(40, 30, 0.0f32), &still, Se3::identity()).unwrap();
        assert!(!holes.witness(&cam, &check).unwrap().is_static(&Vec3::new(0.0, 0.0, 0.02)));
        // A keyframe whose images are not the camera's size is left out.
        let mut other = MotionMasker::new(&cfg);
        let small = (Image::filled(20, 15, 0u8), Image::filled(20, 15, 1.5f32), Image::filled(20, 15, false));
        other.push_keyframe(&small.0, &small.1, &small.2, Se3::identity()).unwrap();
        assert!(!other.witness(&cam, &check).unwrap().is_static(&person));
        // Off in the configuration: no confirming; where they saw through a point they still
        // tell (keyframe 1 saw the wall behind a point at 1.5 m; nothing saw beyond the wall).
        let off = MapCheckConfig { keyframe_witness: false, ..check };
        let w = masker.witness(&cam, &off).unwrap();
        assert!(!w.confirms() && masker.witness(&cam, &check).unwrap().confirms());
        assert!(w.saw_through(&Vec3::new(0.0, 0.0, 1.5)) && !w.saw_through(&Vec3::new(0.0, 0.0, 2.0)));
        assert!(!w.saw_through(&Vec3::new(0.9, 0.0, 3.0)) && !w.saw_through(&Vec3::new(50.0, 0.0, 1.0)));
        assert!(!w.without_confirming().confirms());
    }

    #[test]
    fn free_clusters_keep_the_pixels_nearest_their_points_within_their_piece() {
        // An 11x6 image (width not a multiple of the stride 4: grid 3x2), two static pieces:
        // piece 1 columns 0-4, piece 2 columns 5-10 (label 3 unused).
        let (w, h, s) = (11usize, 6usize, 4usize);
        let grid = CheckGrid { width: w, height: h, stride: s };
        let label: Vec<u32> = (0..w * h).map(|i| if i % w < 5 { 1 } else { 2 }).collect();
        let is_static = [false, true, true, false];
        // Checked points at x in {0, 4, 8}, y in {0, 4}: free at (0,0), (4,0), (0,4), (4,4) in
        // piece 1 and at (8,0) in piece 2.
        let at: Vec<usize> = [(0, 0), (4, 0), (8, 0), (0, 4), (4, 4), (8, 4)].iter().map(|&(x, y)| x + w * y).collect();
        let free = [true, true, true, true, true, false];
        // Piece 1's cluster has 4 points, piece 2's 1.
        let kept = grid.free_clusters(&at, &free, &label, &is_static, 4);
        for (i, &k) in kept.iter().enumerate() {
            let x = i % w;
            // Piece 1's pixels are kept; piece 2's are not: its cluster is too small, and its
            // column 5 is nearest to piece 1's points (grid column 1).
            assert_eq!(k, x < 5, "pixel {i}");
        }
        assert!(grid.free_clusters(&at, &free, &label, &is_static, 5).iter().all(|&k| !k), "4 points < 5");
        assert!(grid.free_clusters(&at, &free, &label, &is_static, 0).iter().all(|&k| !k), "0: off");
        // A threshold of 1: piece 2's pixels nearest to (8, 0) are kept too (x = 10 rounds to
        // grid column 3, clamped to 2), those nearest to (8, 4) (not free) and column 5 not.
        let one = grid.free_clusters(&at, &free, &label, &is_static, 1);
        for (i, &k) in one.iter().enumerate() {
            let (x, y) = (i % w, i / w);
            let want = x < 5 || (y < 2 && x >= 6);
            assert_eq!(k, want, "pixel {x},{y}");
        }
        // A piece not judged static keeps nothing by this rule.
        let none_static = [false, false, false, false];
        assert!(grid.free_clusters(&at, &free, &label, &none_static, 1).iter().all(|&k| !k));
    }

    #[test]
    fn depth_steps_split_regions_and_holes_do_not_bridge_them() {
        // One blob: a person (1 m) on the left, a wall (2 m) on the right, a depth hole (0)
        // along the border between them at row 0..2 only, and a smooth ramp (1% per pixel) on
        // the wall.
        let (w, h) = (10, 4);
        let m = Image::from_fn(w, h, |_, _| true);
        let d = Image::from_fn(w, h, |x, y| match x {
            _ if x == 4 && y < 2 => 0.0f32,
            0..=4 => 1.0,
            _ => 2.0 + 0.02 * x as f32,
        });
        let (label, n) = depth_regions(&m, &d, 0.05);
        assert_eq!(n, 3, "{label:?}");
        let at = |x: usize, y: usize| label[x + w * y];
        assert!((0..4).all(|y| at(0, y) == at(3, y)) && at(0, 0) == at(4, 3));
        assert!((0..4).all(|y| at(5, y) == at(9, y) && at(5, y) != at(0, y)));
        assert!(at(4, 0) == at(4, 1) && at(4, 0) != at(0, 0) && at(4, 0) != at(5, 0));
        // 0 turns the split off.
        assert_eq!(depth_regions(&m, &d, 0.0).1, 1);
    }
}
