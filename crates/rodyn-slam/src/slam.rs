//! The per-frame loop.

use crate::config::{NonKeyframePose, PoseStart, SlamConfig};
use crate::edge::{edge_track, keyframe_edges, EdgeOutcome, EdgePoints, EdgeTarget};
use crate::keyframes::KeyframeDb;
use crate::mapper::{bundle_adjust, first_frame, frame_rays, Map, MapOutcome};
use crate::motion::{drop_small_regions, map_veto, MotionMasker};
use crate::preprocess::{Frame, Prepared, Preprocessor};
use crate::rng::{Purpose, Rng};
use crate::scene_box::scene_box;
use crate::seen::{SeenSpace, View};
use crate::tracker::{render_track, TrackOutcome};
use crate::SlamError;
use rodyn_field::{Adam, Engine, Field, RayBatch};
use rodyn_geom::{Image, PinholeCamera, Se3};
use rodyn_vision::{carry_mask, trim_mask_by_depth, Mask, Segmenter};
use std::time::Instant;

/// Fewer usable pixels than this and a frame is not tracked against the map (its pose comes
/// from the constant-velocity prediction) nor used for mapping.
pub const MIN_USABLE_PIXELS: usize = 100;

/// What processing one frame did.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameReport {
    /// Index of the frame in the run.
    pub index: usize,
    /// Time of its colour image, seconds.
    pub timestamp_s: f64,
    /// Its pose when processed (bundle adjustment may move it later: see [`Slam::trajectory`]).
    pub world_from_cam: Se3,
    /// It became a keyframe.
    pub keyframe: bool,
    /// Time spent tracking (edge and render), ms.
    pub tracking_ms: f64,
    /// Of which edge tracking, ms.
    pub edge_ms: f64,
    /// Edge tracking details, if it ran.
    pub edge: Option<EdgeOutcome>,
    /// Time spent mapping (first frame or bundle adjustment), ms.
    pub mapping_ms: f64,
    /// Time spent on motion masks (segmentation; the seen-through part; on keyframes the
    /// flow-warp mask and the depth check; on other frames the carried keyframe mask), ms.
    pub mask_ms: f64,
    /// Of which the semantic mask (the segmentation network, its depth trim and map check), ms.
    pub segment_ms: f64,
    /// The seen-through part ([`crate::seen`]): its look-ups, growth and trim (in `mask_ms`),
    /// and on keyframes the record's update (in `mapping_ms`), ms.
    pub seen_ms: f64,
    /// Keyframe-due frames: the flow-warp part (DIS flow to each window keyframe, the
    /// fundamental matrix and Sampson distances per window, the fusion) and the depth check,
    /// each with its depth trim, map check and the update of the usable pixels (in `mask_ms`;
    /// 0 where the flow part did not run: other frames, frame 0 without `motion.look_ahead`,
    /// `--no-flow`), ms.
    pub keyframe_mask_ms: f64,
    /// Frame 0 with frames ahead (`motion.look_ahead`): how many of them gave a pose from their
    /// flow and depth (0 on other frames).
    pub ahead_posed: usize,
    /// Tracking details (none for the first frame and frames without usable depth).
    pub tracking: Option<TrackOutcome>,
    /// Mapping details, if the frame was mapped.
    pub mapping: Option<MapOutcome>,
    /// The frame had too few usable pixels (without depth, or masked whole, perhaps only by
    /// the parts that run after edge tracking): its pose is the edge pose, else the
    /// constant-velocity prediction, and it neither maps nor becomes a keyframe.
    pub no_depth: bool,
    /// Share of the tracking rays whose depth lies beyond the map box (dropped from the loss).
    pub rays_outside_box: f64,
    /// Share of the processed image marked as moving.
    pub moving_fraction: f64,
    /// Share of the processed image a mask part marked as moving and the map-consistency veto
    /// found on the static map (before dilation; parts may overlap).
    pub vetoed_fraction: f64,
    /// The motion mask used (processed image; see [`Slam::mask_at_input_size`]).
    pub moving: rodyn_vision::Mask,
    /// The motion estimate: `moving` before the dilation (`preprocess.mask_dilation_px`) that
    /// keeps a margin around what moves, i.e. what the frame's mask and the parts found.
    pub found: rodyn_vision::Mask,
    /// The parts it was made of, each as it came and as it joined the mask.
    pub parts: MaskParts,
}

/// One motion-mask part of a frame (processed image, before dilation).
#[derive(Clone, Debug, PartialEq)]
pub struct MaskPart {
    /// As its source gave it.
    pub raw: Mask,
    /// After the depth trim and (flow, depth check, carried and seen-through parts) the speck
    /// filter.
    pub trimmed: Mask,
    /// What joined the motion mask: `trimmed` after the map-consistency veto.
    pub kept: Mask,
}

/// A frame's motion-mask parts (None where that source did not run on the frame), for
/// inspection (`rodyn run --mask-parts`). A frame's own precomputed mask is not among them.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MaskParts {
    /// The segmentation network.
    pub network: Option<MaskPart>,
    /// Keyframes: the flow-warp mask over the keyframe window.
    pub flow: Option<MaskPart>,
    /// Keyframes: the depth-consistency check (frame 0 with `motion.look_ahead`: what the
    /// frames ahead see through).
    pub depth: Option<MaskPart>,
    /// Other frames: the last keyframe's flow and depth parts carried to the frame.
    pub carried: Option<MaskPart>,
    /// What stands where keyframes saw through ([`crate::seen`]; not map-checked, `kept` is
    /// `trimmed`): None before the second keyframe, on frames without usable depth, and where
    /// it found nothing.
    pub seen: Option<MaskPart>,
}

impl MaskParts {
    /// The parts' names, in the order of [`MaskParts::named`] (`rodyn run --mask-parts` folders).
    pub const NAMES: [&'static str; 5] = ["network", "flow", "depth", "carried", "seen"];

    /// Each part with its name.
    pub fn named(&self) -> [(&'static str, Option<&MaskPart>); 5] {
        let [n, f, d, c, s] = Self::NAMES;
        [
            (n, self.network.as_ref()),
            (f, self.flow.as_ref()),
            (d, self.depth.as_ref()),
            (c, self.carried.as_ref()),
            (s, self.seen.as_ref()),
        ]
    }
}

/// Where a frame's pose lives: relative to the keyframe it was tracked against, so that when
/// bundle adjustment moves that keyframe the frame moves with it.
#[derive(Clone, Copy, Debug)]
struct FrameRecord {
    timestamp_s: f64,
    anchor: usize,
    anchor_from_cam: Se3,
}

/// A keyframe's own mask parts (flow warp, depth check; before dilation; the regions the map
/// check found in the map's free space) with its depth, for the frames after it
/// ([`rodyn_vision::carry_mask`]).
struct CarrySource {
    mask: Mask,
    depth_m: Image<f32>,
    /// Its slot in the keyframe database (bundle adjustment moves its pose).
    slot: usize,
}

/// A dense neural RGB-D SLAM run: feed frames in order with [`Slam::process`].
pub struct Slam {
    cfg: SlamConfig,
    pre: Preprocessor,
    engine: Engine,
    /// Made at the first frame (the automatic box needs its depth).
    map: Option<Map>,
    keyframes: KeyframeDb,
    frames: Vec<FrameRecord>,
    first_pose: Se3,
    /// The last keyframe's edge points in its camera frame (edge tracking's reference).
    keyframe_edges: Option<EdgePoints>,
    motion: MotionMasker,
    /// The last keyframe's flow-warp and depth-check masks, carried to the frames after it.
    carried: Option<CarrySource>,
    /// The segmentation network, if semantic masks come from it.
    segmenter: Option<Segmenter>,
    /// Where the keyframes saw through (made with the map, with `motion.seen` on).
    seen: Option<SeenSpace>,
}

impl Slam {
    /// A run with `config` on frames of `camera` (their size, intrinsics and distortion). The
    /// first frame defines the world at the identity ([`Slam::with_first_pose`] to change it).
    pub fn new(config: SlamConfig, camera: PinholeCamera) -> Result<Self, SlamError> {
        config.validate()?;
        if !config.preprocess.undistort && !camera.distortion.is_none() {
            // These parts project with the pinhole model; found here, not at keyframe 5 or
            // frame 6 (look-ahead's poses come with the depth check, which is checked).
            let m = &config.motion;
            let pinhole = [
                ("edge.enabled", "edge tracking", config.edge.enabled),
                ("motion.depth_check", "the depth-consistency check", m.flow && m.depth_check),
                ("motion.carry", "the carried mask", m.flow && m.carry),
            ];
            if let Some((field, what, _)) = pinhole.iter().find(|p| p.2) {
                return Err(SlamError::Config {
                    field: (*field).into(),
                    message: format!(
                        "{what} projects with the pinhole model: it needs undistorted images \
                         (preprocess.undistort = true) for a camera with lens distortion, or turn it off"
                    ),
                });
            }
        }
        let pre = Preprocessor::new(&config, &camera)?;
        let segmenter = config.motion.semantic.then(|| Segmenter::new(&config.motion.segmenter)).transpose()?;
        // The masker's RANSAC draws follow the run's seed (seed 0 keeps the estimators' defaults).
        let mut motion_cfg = config.motion.clone();
        motion_cfg.epipolar.fundamental.seed ^= config.seed;
        motion_cfg.look_ahead_pose.seed ^= config.seed;
        Ok(Self {
            segmenter,
            motion: MotionMasker::new(&motion_cfg),
            engine: Engine::new(config.threads),
            cfg: config,
            pre,
            map: None,
            keyframes: KeyframeDb::default(),
            frames: Vec::new(),
            first_pose: Se3::identity(),
            keyframe_edges: None,
            carried: None,
            seen: None,
        })
    }

    /// Sets the first frame's pose (`world_from_cam`), e.g. its ground truth for evaluation
    /// in the ground truth's world frame. Only before the first frame.
    pub fn with_first_pose(mut self, world_from_cam: Se3) -> Self {
        if self.frames.is_empty() {
            self.first_pose = world_from_cam;
        }
        self
    }

    /// Gives frame 0 the frames ahead of it for its mask (`motion.look_ahead`; see
    /// [`crate::config::MotionConfig::look_ahead`]): the frames at `k * mapping.keyframe_every`,
    /// k = 1..n, in order (fewer where the sequence is shorter; none is a no-op). Only before
    /// the first frame, at most `motion.look_ahead` of them; their masks are not used. The
    /// config asks for them (4 by default), the caller reads them: a caller that never calls
    /// this runs as with `motion.look_ahead = 0` (`rodyn run` calls it with the frames ahead,
    /// none under `--no-look-ahead` or `--no-flow`).
    pub fn look_ahead(&mut self, frames: &[Frame]) -> Result<(), SlamError> {
        let bad = |message: String| Err(SlamError::Config { field: "motion.look_ahead".into(), message });
        if !self.frames.is_empty() {
            return bad(format!("frames ahead of frame 0 given after {} frames", self.frames.len()));
        }
        if frames.len() > self.cfg.motion.look_ahead {
            return bad(format!("{} frames ahead given, {} asked for", frames.len(), self.cfg.motion.look_ahead));
        }
        let every = self.cfg.mapping.keyframe_every;
        let ahead = frames
            .iter()
            .enumerate()
            .map(|(k, f)| self.pre.prepare(f, (k + 1) * every).map(|p| (p.gray, p.depth_m)))
            .collect::<Result<Vec<_>, _>>()?;
        self.motion.set_ahead(&ahead);
        Ok(())
    }

    /// Processes the next frame: preprocess, track, and every `mapping.keyframe_every` frames
    /// bundle adjustment and a keyframe.
    pub fn process(&mut self, frame: &Frame) -> Result<FrameReport, SlamError> {
        let index = self.frames.len();
        // SPEC 7/10: undistort, resize, crop; the semantic mask removes moving pixels.
        let semantic_frame;
        let frame = if self.cfg.motion.semantic || frame.motion_mask.is_none() {
            frame
        } else {
            semantic_frame = Frame { motion_mask: None, ..frame.clone() };
            &semantic_frame
        };
        let mut prepared = self.pre.prepare(frame, index)?;
        // SPEC 6: a frame without its own mask gets the segmentation network's (on the
        // processed colour image, so it is registered with it).
        let t_seg = Instant::now();
        let mut vetoed = 0usize;
        let mut parts = MaskParts::default();
        if let (Some(seg), None) = (&self.segmenter, &frame.motion_mask) {
            let rgb8 = Image::from_fn(prepared.rgb.width(), prepared.rgb.height(), |x, y| {
                prepared.rgb[(x, y)].map(|v| (v * 255.0).round().clamp(0.0, 255.0) as u8)
            });
            let raw = seg.mask(&rgb8)?;
            let trimmed = self.trim(raw.clone(), &prepared)?;
            let predicted = self.constant_velocity();
            let (kept, _) = self.veto(trimmed.clone(), &prepared, predicted, true, &mut vetoed)?;
            self.pre.add_moving(&mut prepared, &kept)?;
            parts.network = Some(MaskPart { raw, trimmed, kept });
        }
        let segment_ms = ms(t_seg);
        // SPEC 6: on keyframes, the flow-warp mask against the last keyframes too.
        let keyframe_due = index.is_multiple_of(self.cfg.mapping.keyframe_every);
        let t_flow = Instant::now();
        let motion = match index {
            0 => self.motion.flow_mask_ahead(&prepared.gray, &prepared.depth_m, self.pre.camera(), &prepared.moving)?,
            _ if keyframe_due => self.motion.flow_mask(&prepared.gray, &prepared.moving)?,
            _ => None,
        };
        let found_before = (index == 0).then(|| prepared.found.clone());
        let mut own_parts = None;
        if let Some(m) = &motion {
            let predicted = self.constant_velocity();
            if let Some(flow_mask) = &m.flow_mask {
                let (flow, certain) = self.keyframe_part(flow_mask.clone(), &prepared, predicted, &mut vetoed)?;
                self.pre.add_moving(&mut prepared, &flow.kept)?;
                own_parts = Some(certain);
                parts.flow = Some(flow);
            }
            // Frame 0 with frames ahead: what they see through, as its depth-check part.
            if let Some(seen) = &m.seen_ahead {
                let (d, certain) = self.keyframe_part(seen.clone(), &prepared, predicted, &mut vetoed)?;
                self.pre.add_moving(&mut prepared, &d.kept)?;
                own_parts = Some(match own_parts {
                    Some(f) => rodyn_vision::or_masks(&f, &certain)?,
                    None => certain,
                });
                parts.depth = Some(d);
            }
        }
        let mut keyframe_mask_ms = if motion.is_some() { ms(t_flow) } else { 0.0 };
        let mut mask_ms = ms(t_seg);
        let moving_fraction =
            fraction(prepared.moving.data().iter().filter(|&&m| m).count(), prepared.moving.data().len());
        if let Some(before) = found_before {
            // Frame 0 carries its part to frames 1-4 only where it adds a region's worth
            // (`motion.min_region_share`) to the network's (or the given) mask: else frames 1-4
            // get no carried part, as without `motion.look_ahead`, so no new-occluder rule
            // before keyframe 1 (frame 0's own mask keeps what the part found). That rule's
            // false positives on frames 1-4 cost the TUM slice 2.58 / 2.77 cm at seeds 0 / 2
            // against 2.51 / 2.51 (nothing found ahead), and walking_xyz 0.99 / 0.99 against
            // 0.91 / 0.88 (8 pixels found).
            let least = carry_least(self.cfg.motion.min_region_share, before.data().len());
            own_parts = own_parts.filter(|part| adds_at_least(part, &before, least));
            let times = (mask_ms, segment_ms, keyframe_mask_ms, motion.as_ref().map_or(0, |m| m.posed_ahead));
            return self.initialise(frame, &prepared, moving_fraction, times, (parts, own_parts));
        }
        let usable = prepared.track_pixels.len() >= MIN_USABLE_PIXELS;
        // SPEC 4: edge-warp tracking from the previous pose (or constant velocity), then render
        // tracking from the edge pose.
        let start = self.pose_start();
        let t_track = Instant::now();
        let edge = if usable && self.cfg.edge.enabled { self.edge_track(&prepared, start)? } else { None };
        let edge_ms = ms(t_track);
        let start = edge.map_or(start, |e| e.world_from_cam);
        // Beyond the paper: what stands where the keyframes saw through, at the edge pose.
        let (mut carry_ms, mut seen_ms) = (0.0, 0.0);
        if usable && self.seen.is_some() {
            let t_seen = Instant::now();
            if let Some(seen) = self.seen_part(&prepared, start)? {
                self.pre.add_moving(&mut prepared, &seen.kept)?;
                parts.seen = Some(seen);
            }
            seen_ms = ms(t_seen);
            mask_ms += seen_ms;
        }
        // Beyond the paper: a non-keyframe gets the last keyframe's flow and depth parts,
        // carried with the edge pose (its only pose yet).
        if usable && !keyframe_due {
            let t_carry = Instant::now();
            if let Some(carried) = self.carry(&prepared, start, &mut vetoed)? {
                self.pre.add_moving(&mut prepared, &carried.kept)?;
                parts.carried = Some(carried);
            }
            carry_ms = ms(t_carry);
            mask_ms += carry_ms;
        }
        // SPEC 4: a non-keyframe may keep the edge pose alone (the paper) instead of refining it.
        let edge_only = edge.is_some() && !keyframe_due && self.cfg.tracking.non_keyframe_pose == NonKeyframePose::Edge;
        // The seen-through and carried parts may have masked what was usable: a pose far off
        // (the composite with `--no-edge`, 25 cm at frame 185) puts the static surfaces in
        // carved space. Render tracking then has no rays to draw; the frame keeps the edge pose
        // if edge tracking ran, else the constant-velocity guess.
        let trackable = prepared.track_pixels.len() >= MIN_USABLE_PIXELS;
        let tracking = if trackable && !edge_only { Some(self.track(&prepared, start, index)?) } else { None };
        let world_from_cam = match tracking {
            Some(t) => t.world_from_cam,
            None if edge.is_some() => start,
            None => self.constant_velocity(),
        };
        let tracking_ms = ms(t_track) - carry_ms - seen_ms;
        // Beyond the paper: the depth-consistency check with the tracked pose, before the
        // keyframe's pixels reach the map (its time counts as mask time).
        let t_depth = Instant::now();
        if let (Some(m), true) = (&motion, usable) {
            if let Some(d) = self.motion.depth_mask(m, &prepared.depth_m, &world_from_cam, self.pre.camera())? {
                let (d, certain) = self.keyframe_part(d, &prepared, world_from_cam, &mut vetoed)?;
                self.pre.add_moving(&mut prepared, &d.kept)?;
                parts.depth = Some(d);
                own_parts = Some(match own_parts {
                    Some(f) => rodyn_vision::or_masks(&f, &certain)?,
                    None => certain,
                });
            }
        }
        let depth_ms = ms(t_depth);
        mask_ms += depth_ms;
        if motion.is_some() {
            keyframe_mask_ms += depth_ms;
        }
        let moving_fraction =
            fraction(prepared.moving.data().iter().filter(|&&m| m).count(), prepared.moving.data().len());
        // SPEC 5: global bundle adjustment every `every` frames, then the keyframe.
        let t_map = Instant::now();
        // A frame the parts masked whole after the usable check has only a guessed pose: it
        // neither maps nor becomes a keyframe (as a frame without depth).
        let usable = usable && trackable;
        let mapping =
            if usable && keyframe_due { Some(self.bundle_adjust(&prepared, world_from_cam, index)?) } else { None };
        if mapping.is_some() {
            let newest_first = self.keyframes.keyframes().iter().rev().map(|k| k.world_from_cam);
            self.motion.set_poses(newest_first);
        }
        let keyframe = usable && keyframe_due;
        if keyframe {
            seen_ms += self.add_keyframe(index, frame.timestamp_s, world_from_cam, &prepared)?;
            self.set_carried(own_parts, &prepared);
        }
        let mapping_ms = ms(t_map);
        self.record(frame.timestamp_s, world_from_cam, keyframe);
        Ok(FrameReport {
            index,
            timestamp_s: frame.timestamp_s,
            world_from_cam,
            keyframe,
            tracking_ms,
            edge_ms,
            edge,
            mapping_ms,
            mask_ms,
            segment_ms,
            seen_ms,
            keyframe_mask_ms,
            ahead_posed: 0,
            tracking,
            mapping,
            no_depth: !usable,
            rays_outside_box: tracking.map_or(0.0, |t| fraction(t.outside_box, t.rays)),
            moving_fraction,
            vetoed_fraction: fraction(vetoed, prepared.moving.data().len()),
            moving: prepared.moving,
            found: prepared.found,
            parts,
        })
    }

    /// A mask part trimmed by depth (`motion.trim`): what spills from a person onto the
    /// background behind it goes.
    fn trim(&self, mask: Mask, prepared: &Prepared) -> Result<Mask, SlamError> {
        let t = &self.cfg.motion.trim;
        if !t.enabled || !mask.data().iter().any(|&m| m) {
            return Ok(mask);
        }
        Ok(trim_mask_by_depth(&mask, &prepared.depth_m, t.radius_px, t.tolerance_m as f32)?)
    }

    /// A mask part trimmed by depth, its specks (regions under `motion.min_region_share` of the
    /// image) dropped.
    fn trim_and_despeckle(&self, mask: Mask, prepared: &Prepared) -> Result<Mask, SlamError> {
        Ok(self.despeckle(self.trim(mask, prepared)?))
    }

    /// `mask` without its regions under `motion.min_region_share` of the image.
    fn despeckle(&self, mask: Mask) -> Mask {
        drop_small_regions(&mask, self.min_region_px(mask.data().len())).0
    }

    /// A region's worth of an image of `pixels` pixels: `motion.min_region_share` of it, rounded up.
    fn min_region_px(&self, pixels: usize) -> usize {
        region_px(self.cfg.motion.min_region_share, pixels)
    }

    /// A keyframe's flow-warp or depth-check mask as it joins the motion mask: trimmed by depth,
    /// its specks (regions under `motion.min_region_share` of the image) dropped, then the map
    /// check at `pose`. Returns the part (its `kept` mask joins the motion mask) and the mask
    /// to carry to the next frames: what the map check found in its free space (everything
    /// kept, with the check off).
    fn keyframe_part(
        &mut self,
        raw: Mask,
        prepared: &Prepared,
        pose: Se3,
        vetoed: &mut usize,
    ) -> Result<(MaskPart, Mask), SlamError> {
        let trimmed = self.trim_and_despeckle(raw.clone(), prepared)?;
        let (kept, certain) = self.veto(trimmed.clone(), prepared, pose, false, vetoed)?;
        Ok((MaskPart { raw, trimmed, kept }, certain))
    }

    /// The last keyframe's own mask parts carried to this frame at pose `world_from_cam`, then
    /// trimmed, despeckled and checked against the map as a keyframe part is (None without a
    /// keyframe that had them, or with `motion.carry` off), as carried and as kept.
    fn carry(
        &mut self,
        prepared: &Prepared,
        world_from_cam: Se3,
        vetoed: &mut usize,
    ) -> Result<Option<MaskPart>, SlamError> {
        let Some(src) = &self.carried else { return Ok(None) };
        let Some(kf) = self.keyframes.keyframes().get(src.slot) else { return Ok(None) };
        let b_from_a = world_from_cam.inverse() * kf.world_from_cam;
        let cfg = &self.cfg.motion.carry_depth;
        let mask = carry_mask(&src.mask, &src.depth_m, &prepared.depth_m, self.pre.camera(), &b_from_a, cfg)?;
        if !mask.data().iter().any(|&m| m) {
            return Ok(None);
        }
        Ok(Some(self.keyframe_part(mask, prepared, world_from_cam, vetoed)?.0))
    }

    /// The seen-through part at pose `world_from_cam` (None with it off, before any keyframe,
    /// or where nothing was found), trimmed by depth and despeckled.
    fn seen_part(&self, prepared: &Prepared, world_from_cam: Se3) -> Result<Option<MaskPart>, SlamError> {
        let Some(seen) = &self.seen else { return Ok(None) };
        let pre = &self.pre;
        let view = View { depth_m: &prepared.depth_m, dir: |i| pre.dir(i), world_from_cam };
        let (raw, _) = seen.moving(&view, &self.cfg.motion.seen);
        if !raw.data().iter().any(|&m| m) {
            return Ok(None);
        }
        let trimmed = self.trim_and_despeckle(raw.clone(), prepared)?;
        Ok(Some(MaskPart { raw, kept: trimmed.clone(), trimmed }))
    }

    /// The map-consistency veto on one mask part (none before the map exists or when off);
    /// adds the pixels it dropped to `vetoed`. Returns the mask kept and its part in the map's
    /// free space (all of it, without a map check). `witnessed`: the flow window's keyframes
    /// confirm static points too (for the network's part; the flow and depth parts come from
    /// those keyframes); they tell where they saw through a point either way.
    fn veto(
        &mut self,
        mask: Mask,
        prepared: &Prepared,
        pose: Se3,
        witnessed: bool,
        vetoed: &mut usize,
    ) -> Result<(Mask, Mask), SlamError> {
        let cfg = &self.cfg.motion.map_check;
        let Some(map) = self.map.as_ref().filter(|_| cfg.enabled) else { return Ok((mask.clone(), mask)) };
        let pre = &self.pre;
        let truncation_m = self.cfg.map.truncation_m;
        let witness =
            self.motion.witness(pre.camera(), cfg).map(|w| if witnessed { w } else { w.without_confirming() });
        let v = map_veto(
            &mut self.engine,
            &map.field,
            &mask,
            &prepared.depth_m,
            |i| pre.dir(i),
            &pose,
            truncation_m,
            cfg,
            witness.as_ref(),
        )?;
        *vetoed += v.stats.dropped_pixels;
        Ok((v.kept, v.in_free_space))
    }

    /// Frame 0 (SPEC 5): the map box, the map, `first_frame_iterations` of mapping, keyframe 0.
    fn initialise(
        &mut self,
        frame: &Frame,
        prepared: &Prepared,
        moving_fraction: f64,
        (mask_ms, segment_ms, keyframe_mask_ms, ahead_posed): (f64, f64, f64, usize),
        (parts, own_parts): (MaskParts, Option<Mask>),
    ) -> Result<FrameReport, SlamError> {
        let t = Instant::now();
        let bound = scene_box(&self.cfg, prepared, &self.pre, &self.first_pose)?;
        let field = Field::new(self.cfg.field_config(), bound)?;
        let adam = Adam::for_map(&field, self.cfg.mapping.lr as f32);
        let mut map = Map { field, adam };
        let outcome = first_frame(&mut self.engine, &mut map, &self.cfg, prepared, &self.pre, self.first_pose)?;
        self.map = Some(map);
        let seen_ms = self.add_keyframe(0, frame.timestamp_s, self.first_pose, prepared)?;
        self.set_carried(own_parts, prepared);
        self.record(frame.timestamp_s, self.first_pose, true);
        Ok(FrameReport {
            index: 0,
            timestamp_s: frame.timestamp_s,
            world_from_cam: self.first_pose,
            keyframe: true,
            tracking_ms: 0.0,
            edge_ms: 0.0,
            edge: None,
            mapping_ms: ms(t),
            mask_ms,
            segment_ms,
            seen_ms,
            keyframe_mask_ms,
            ahead_posed,
            tracking: None,
            mapping: Some(outcome),
            no_depth: prepared.map_pixels.len() < MIN_USABLE_PIXELS,
            rays_outside_box: 0.0,
            moving_fraction,
            vetoed_fraction: 0.0,
            moving: prepared.moving.clone(),
            found: prepared.found.clone(),
            parts,
        })
    }

    /// Edge tracking against the last keyframe (None if it has no usable edge point).
    fn edge_track(&self, prepared: &Prepared, start: Se3) -> Result<Option<EdgeOutcome>, SlamError> {
        let (Some(points), Some(kf)) = (&self.keyframe_edges, self.keyframes.last()) else { return Ok(None) };
        if points.points.is_empty() {
            return Ok(None);
        }
        let target = EdgeTarget::new(prepared, &self.cfg.edge)?;
        let world = points.transformed(&kf.world_from_cam);
        let out = edge_track(&world, &target, self.pre.camera(), start, &self.cfg.edge);
        Ok(out.best_loss.is_finite().then_some(out))
    }

    /// Render tracking on `tracking.rays` usable pixels drawn once for the frame.
    fn track(&mut self, prepared: &Prepared, start: Se3, index: usize) -> Result<TrackOutcome, SlamError> {
        let Some(map) = &self.map else { return Err(not_initialised(index)) };
        let mut rng = Rng::for_(self.cfg.seed, Purpose::TrackRays, index, 0);
        let rays = frame_rays(prepared, &self.pre, &prepared.track_pixels, self.cfg.tracking.rays, 0, &mut rng);
        let mut batch = RayBatch { rays, world_from_cam: vec![start] };
        render_track(&mut self.engine, &map.field, &self.cfg, &mut batch, start, index)
    }

    fn bundle_adjust(
        &mut self,
        prepared: &Prepared,
        world_from_cam: Se3,
        index: usize,
    ) -> Result<MapOutcome, SlamError> {
        let Some(map) = &mut self.map else { return Err(not_initialised(index)) };
        bundle_adjust(
            &mut self.engine,
            map,
            &self.cfg,
            &mut self.keyframes,
            (prepared, &self.pre, world_from_cam),
            index,
        )
    }

    /// Adds a keyframe (the flow window, its edges, the database, the seen-through record).
    /// Returns the time the seen-through record took, ms.
    fn add_keyframe(
        &mut self,
        index: usize,
        timestamp_s: f64,
        world_from_cam: Se3,
        prepared: &Prepared,
    ) -> Result<f64, SlamError> {
        self.motion.push_keyframe(&prepared.gray, &prepared.depth_m, &prepared.moving, world_from_cam)?;
        let sc = &self.cfg.motion.seen;
        let mut seen_ms = 0.0;
        if let (true, Some(map)) = (sc.enabled, &self.map) {
            let t_seen = Instant::now();
            let seen = self.seen.get_or_insert_with(|| SeenSpace::new(map.field.bound(), sc.voxel_m));
            let pre = &self.pre;
            let view = View { depth_m: &prepared.depth_m, dir: |i| pre.dir(i), world_from_cam };
            seen.carve(&view, &prepared.moving, sc)?;
            seen_ms = ms(t_seen);
        }
        if self.cfg.edge.enabled {
            self.keyframe_edges = Some(keyframe_edges(prepared, &self.pre, &self.cfg.edge)?);
        }
        let mut rng = Rng::for_(self.cfg.seed, Purpose::Keyframe, index, 0);
        let n = self.cfg.mapping.keyframe_rays;
        self.keyframes.add((index, timestamp_s, world_from_cam), (prepared, &self.pre), n, &mut rng);
        Ok(seen_ms)
    }

    /// The newest keyframe's own mask parts become what the frames after it carry (none with
    /// `motion.carry` off).
    fn set_carried(&mut self, own_parts: Option<Mask>, prepared: &Prepared) {
        let slot = self.keyframes.len() - 1;
        self.carried = own_parts.filter(|_| self.cfg.motion.carry).map(|mask| CarrySource {
            mask,
            depth_m: prepared.depth_m.clone(),
            slot,
        });
    }

    /// Stores the frame's pose relative to the newest keyframe (itself if it is one).
    fn record(&mut self, timestamp_s: f64, world_from_cam: Se3, keyframe: bool) {
        let anchor = self.keyframes.len().saturating_sub(1);
        let anchor_pose = self.keyframes.last().map_or(Se3::identity(), |k| k.world_from_cam);
        let anchor_from_cam = if keyframe { Se3::identity() } else { anchor_pose.inverse() * world_from_cam };
        self.frames.push(FrameRecord { timestamp_s, anchor, anchor_from_cam });
    }

    /// The current estimate of frame `i`'s pose.
    fn pose_of(&self, i: usize) -> Se3 {
        let r = &self.frames[i];
        let anchor = self.keyframes.keyframes().get(r.anchor).map_or(Se3::identity(), |k| k.world_from_cam);
        anchor * r.anchor_from_cam
    }

    fn constant_velocity(&self) -> Se3 {
        let n = self.frames.len();
        match n {
            0 => self.first_pose,
            1 => self.pose_of(0),
            _ => {
                let (a, b) = (self.pose_of(n - 2), self.pose_of(n - 1));
                b * (a.inverse() * b)
            }
        }
    }

    fn pose_start(&self) -> Se3 {
        match self.cfg.tracking.start {
            PoseStart::Previous => self.pose_of(self.frames.len() - 1),
            PoseStart::ConstantVelocity => self.constant_velocity(),
        }
    }

    /// Every processed frame's timestamp and current pose estimate (keyframes as bundle
    /// adjustment left them, other frames relative to their keyframe).
    pub fn trajectory(&self) -> Vec<(f64, Se3)> {
        (0..self.frames.len()).map(|i| (self.frames[i].timestamp_s, self.pose_of(i))).collect()
    }

    /// The map, after the first frame.
    pub fn field(&self) -> Option<&Field> {
        self.map.as_ref().map(|m| &m.field)
    }

    /// The keyframes.
    pub fn keyframes(&self) -> &KeyframeDb {
        &self.keyframes
    }

    /// A processed-image mask (e.g. [`FrameReport::found`]) at the input frames' size.
    pub fn mask_at_input_size(&self, mask: &rodyn_vision::Mask) -> rodyn_vision::Mask {
        self.pre.to_input_size(mask)
    }

    /// The camera of the processed images (what the keyframe poses see through).
    pub fn camera(&self) -> &PinholeCamera {
        self.pre.camera()
    }

    /// The configuration.
    pub fn config(&self) -> &SlamConfig {
        &self.cfg
    }

    /// The engine (for renders and mesh queries on the map).
    pub fn engine_mut(&mut self) -> &mut Engine {
        &mut self.engine
    }

    /// Worker threads of the map engine (what `threads = 0` resolved to).
    pub fn workers(&self) -> usize {
        self.engine.workers()
    }

    /// Frames processed.
    pub fn frames(&self) -> usize {
        self.frames.len()
    }
}

fn not_initialised(index: usize) -> SlamError {
    SlamError::Frame { index, message: "the map is not initialised (the first frame failed)".into() }
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

fn fraction(a: usize, b: usize) -> f64 {
    if b == 0 {
        0.0
    } else {
        a as f64 / b as f64
    }
}

/// `share` of `pixels`, rounded up: the pixel count of a region's worth.
fn region_px(share: f64, pixels: usize) -> usize {
    (share * pixels as f64).ceil() as usize
}

/// How many pixels frame 0's look-ahead part must add to carry: a region's worth, at least one
/// (`motion.min_region_share = 0` is valid, and an empty part must not carry).
fn carry_least(share: f64, pixels: usize) -> usize {
    region_px(share, pixels).max(1)
}

/// Whether `part` has at least `least` pixels that `before` lacks (frame 0's look-ahead gate).
fn adds_at_least(part: &Mask, before: &Mask, least: usize) -> bool {
    part.data().iter().zip(before.data()).filter(|&(&p, &b)| p && !b).count() >= least
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Without undistortion, a distorted camera is refused at the start, naming the first part
    /// that projects with the pinhole model (they used to fail at keyframe 5 or frame 6).
    #[test]
    fn a_distorted_camera_without_undistortion_is_refused_up_front() {
        let d = rodyn_geom::Distortion { k1: 0.26, k2: -0.95, p1: -0.005, p2: 0.003, k3: 1.16 };
        let camera = PinholeCamera::new(64, 48, 50.0, 50.0, 32.0, 24.0, d).unwrap();
        let mut cfg = SlamConfig::default();
        cfg.preprocess.undistort = false;
        cfg.preprocess.scale = 1.0;
        cfg.tracking.border_px = 4;
        cfg.motion.semantic = false;
        let refused = |cfg: &SlamConfig| match Slam::new(cfg.clone(), camera) {
            Err(SlamError::Config { field, message }) => {
                assert!(message.contains("preprocess.undistort = true"), "{message}");
                Some(field)
            }
            Err(e) => panic!("{e}"),
            Ok(_) => None,
        };
        assert_eq!(refused(&cfg).as_deref(), Some("edge.enabled"));
        cfg.edge.enabled = false;
        assert_eq!(refused(&cfg).as_deref(), Some("motion.depth_check"));
        cfg.motion.depth_check = false;
        assert_eq!(refused(&cfg).as_deref(), Some("motion.carry"));
        cfg.motion.carry = false;
        assert_eq!(refused(&cfg), None, "the flow-warp mask alone works on distorted pixels");
        let mut flow_off = cfg.clone();
        (flow_off.motion.depth_check, flow_off.motion.carry, flow_off.motion.flow) = (true, true, false);
        assert_eq!(refused(&flow_off), None, "depth check, carry and look-ahead need the flow");
        cfg.preprocess.undistort = true;
        cfg.edge.enabled = true;
        assert_eq!(refused(&cfg), None);
    }

    #[test]
    fn a_regions_worth_is_the_share_rounded_up() {
        // 0.2% of 160x120 = 38.4 pixels: 39; of 640x480: 614.4 -> 615; an exact product stays.
        assert_eq!(region_px(0.002, 160 * 120), 39);
        assert_eq!(region_px(0.002, 640 * 480), 615);
        assert_eq!(region_px(0.25, 100), 25);
        assert_eq!(region_px(0.0, 100), 0);
    }

    /// The look-ahead gate at its threshold: only pixels the network's mask lacks count, and
    /// exactly `least` of them carry.
    #[test]
    fn frame_0_carries_its_part_from_a_regions_worth_added_on() {
        let (w, h) = (20, 10);
        // The network's mask: columns 0-9. The part: all of columns 0-9 (adds nothing) plus
        // `extra` pixels of row 0 from column 10 on.
        let before = Mask::from_fn(w, h, |x, _| x < 10);
        let part = |extra: usize| Mask::from_fn(w, h, |x, y| x < 10 || (y == 0 && x - 10 < extra));
        let least = carry_least(0.04, w * h); // 8 pixels
        assert_eq!(least, 8);
        assert!(!adds_at_least(&part(0), &before, least), "a part inside the network's mask adds nothing");
        assert!(!adds_at_least(&part(7), &before, least), "one pixel short of a region's worth");
        assert!(adds_at_least(&part(8), &before, least), "a region's worth carries");
        assert!(adds_at_least(&part(10), &before, least));
        // With no network mask every pixel of the part counts.
        let none = Mask::filled(w, h, false);
        assert!(adds_at_least(&part(0), &none, least));
        // With `min_region_share = 0` one pixel is still needed: an empty part never carries.
        assert_eq!(carry_least(0.0, w * h), 1);
        assert!(!adds_at_least(&none, &none, carry_least(0.0, w * h)));
        assert!(adds_at_least(&part(1), &before, carry_least(0.0, w * h)));
    }
}
