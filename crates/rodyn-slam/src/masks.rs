//! The motion-mask stage (SPEC 6 and beyond): what moves in a frame, built in the loop's order.
//!
//! - Before tracking: the segmentation network's part (every frame without its own mask) and,
//!   on keyframes, the flow-warp part against the keyframe window ([`MotionMasker`]).
//! - At the edge pose: what stands where keyframes saw through ([`crate::seen`]) and, on other
//!   frames, the last keyframe's own parts carried to the frame.
//! - At the tracked pose (keyframes): the depth-consistency check.
//!
//! Each part is trimmed by depth, despeckled (all but the network's) and checked against the
//! map ([`map_veto`]) before it joins the frame's mask ([`Preprocessor::add_moving`]). A keyframe
//! then joins the flow window and the seen-through record.

use crate::config::{MotionConfig, SlamConfig};
use crate::keyframes::KeyframeDb;
use crate::motion::{drop_small_regions, map_veto, KeyframeMotion, MotionMasker};
use crate::preprocess::{Prepared, Preprocessor};
use crate::seen::{SeenSpace, View};
use crate::state::{Dec, Enc};
use crate::SlamError;
use rodyn_field::{Engine, Field};
use rodyn_geom::{Image, Se3};
use rodyn_vision::{carry_mask, or_masks, trim_mask_by_depth, Mask, Segmenter};
use std::time::Instant;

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
    /// Keyframes: the depth-consistency check.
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

/// What the mask stage did on a frame.
#[derive(Clone, Debug, PartialEq)]
pub struct MaskReport {
    /// All of it, ms.
    pub ms: f64,
    /// Of which the network's part (the network, its depth trim and map check), ms.
    pub segment_ms: f64,
    /// Of which the seen-through part and, on keyframes, the record's update, ms.
    pub seen_ms: f64,
    /// Of which the flow-warp part and the depth check (0 where the flow part did not run), ms.
    pub keyframe_mask_ms: f64,
    /// Share of the processed image marked as moving.
    pub moving_fraction: f64,
    /// Share of the processed image a part marked as moving and the map check found on the
    /// static map (before dilation; parts may overlap).
    pub vetoed_fraction: f64,
    /// The motion mask used (processed image; see [`crate::Slam::mask_at_input_size`]).
    pub moving: Mask,
    /// The motion estimate: `moving` before the dilation (`preprocess.mask_dilation_px`) that
    /// keeps a margin around what moves.
    pub found: Mask,
    /// The parts it was made of.
    pub parts: MaskParts,
}

/// A frame's mask while the stages build it.
pub struct FrameMask {
    parts: MaskParts,
    /// The keyframe's flows to the window (for the depth check).
    motion: Option<KeyframeMotion>,
    /// Its own parts' regions in the map's free space: what the frames after it carry.
    own_parts: Option<Mask>,
    vetoed: usize,
    ms: f64,
    segment_ms: f64,
    seen_ms: f64,
    keyframe_mask_ms: f64,
}

impl FrameMask {
    /// The report, with the frame's final masks.
    pub fn report(self, prepared: Prepared) -> MaskReport {
        let pixels = prepared.moving.data().len();
        let moving = prepared.moving.data().iter().filter(|&&m| m).count();
        MaskReport {
            ms: self.ms,
            segment_ms: self.segment_ms,
            seen_ms: self.seen_ms,
            keyframe_mask_ms: self.keyframe_mask_ms,
            moving_fraction: fraction(moving, pixels),
            vetoed_fraction: fraction(self.vetoed, pixels),
            moving: prepared.moving,
            found: prepared.found,
            parts: self.parts,
        }
    }
}

/// What the mask parts are checked against: the map (none before the first frame made it)
/// and the keyframes.
pub struct MapView<'a> {
    /// The processed camera's rays.
    pub pre: &'a Preprocessor,
    /// Renders the map.
    pub engine: &'a mut Engine,
    /// The map.
    pub field: Option<&'a Field>,
    /// The keyframes (bundle adjustment moves their poses).
    pub keyframes: &'a KeyframeDb,
}

/// A keyframe's own mask parts (flow warp, depth check; before dilation; the regions the map
/// check found in the map's free space) with its depth, for the frames after it
/// ([`rodyn_vision::carry_mask`]).
struct CarrySource {
    mask: Mask,
    depth_m: Image<f32>,
    /// Its slot in the keyframe database.
    slot: usize,
}

/// The motion-mask stage: the network, the keyframe window, the carried parts, the
/// seen-through record.
pub struct MaskStage {
    cfg: MotionConfig,
    truncation_m: f64,
    segmenter: Option<Segmenter>,
    masker: MotionMasker,
    carried: Option<CarrySource>,
    /// Made at the first keyframe (it needs the map's box), with `motion.seen` on.
    seen: Option<SeenSpace>,
}

impl MaskStage {
    /// The stage of a run with `cfg` (the RANSAC draws follow the run's seed).
    pub fn new(cfg: &SlamConfig) -> Result<Self, SlamError> {
        let segmenter = cfg.motion.semantic.then(|| Segmenter::new(&cfg.motion.segmenter)).transpose()?;
        let mut motion = cfg.motion.clone();
        motion.epipolar.fundamental.seed ^= cfg.seed;
        Ok(Self {
            masker: MotionMasker::new(&motion),
            cfg: motion,
            truncation_m: cfg.map.truncation_m,
            segmenter,
            carried: None,
            seen: None,
        })
    }

    /// The parts before tracking: the network's (where the frame has no mask of its own;
    /// checked at the `predicted` pose) and on keyframes the flow-warp part.
    pub fn before_tracking(
        &mut self,
        prepared: &mut Prepared,
        own_mask: bool,
        keyframe_due: bool,
        predicted: Se3,
        mut view: MapView<'_>,
    ) -> Result<FrameMask, SlamError> {
        let t = Instant::now();
        let mut mask = FrameMask {
            parts: MaskParts::default(),
            motion: None,
            own_parts: None,
            vetoed: 0,
            ms: 0.0,
            segment_ms: 0.0,
            seen_ms: 0.0,
            keyframe_mask_ms: 0.0,
        };
        if let (Some(seg), false) = (&self.segmenter, own_mask) {
            let rgb8 = Image::from_fn(prepared.rgb.width(), prepared.rgb.height(), |x, y| {
                prepared.rgb[(x, y)].map(|v| (v * 255.0).round().clamp(0.0, 255.0) as u8)
            });
            let raw = seg.mask(&rgb8)?;
            let trimmed = self.trim(raw.clone(), prepared)?;
            let (kept, _) = self.veto(trimmed.clone(), prepared, predicted, true, &mut view, &mut mask.vetoed)?;
            view.pre.add_moving(prepared, &kept)?;
            mask.parts.network = Some(MaskPart { raw, trimmed, kept });
        }
        mask.segment_ms = ms(t);
        let t_flow = Instant::now();
        mask.motion = if keyframe_due { self.masker.flow_mask(&prepared.gray, &prepared.moving)? } else { None };
        if let Some(flow_mask) = mask.motion.as_ref().map(|m| m.flow_mask.clone()) {
            let (flow, certain) = self.keyframe_part(flow_mask, prepared, predicted, &mut view, &mut mask.vetoed)?;
            view.pre.add_moving(prepared, &flow.kept)?;
            mask.own_parts = Some(certain);
            mask.parts.flow = Some(flow);
            mask.keyframe_mask_ms = ms(t_flow);
        }
        mask.ms = ms(t);
        Ok(mask)
    }

    /// The parts at the edge pose `world_from_cam`: what stands where keyframes saw through,
    /// and on other frames the last keyframe's own parts carried.
    pub fn at_edge_pose(
        &mut self,
        mask: &mut FrameMask,
        prepared: &mut Prepared,
        world_from_cam: Se3,
        keyframe_due: bool,
        mut view: MapView<'_>,
    ) -> Result<(), SlamError> {
        let t = Instant::now();
        if let Some(seen) = self.seen_part(prepared, world_from_cam, view.pre)? {
            view.pre.add_moving(prepared, &seen.kept)?;
            mask.parts.seen = Some(seen);
        }
        mask.seen_ms += ms(t);
        if !keyframe_due {
            if let Some(carried) = self.carry(prepared, world_from_cam, &mut view, &mut mask.vetoed)? {
                view.pre.add_moving(prepared, &carried.kept)?;
                mask.parts.carried = Some(carried);
            }
        }
        mask.ms += ms(t);
        Ok(())
    }

    /// On keyframes, the depth-consistency check at the tracked pose `world_from_cam`.
    pub fn at_tracked_pose(
        &mut self,
        mask: &mut FrameMask,
        prepared: &mut Prepared,
        world_from_cam: Se3,
        mut view: MapView<'_>,
    ) -> Result<(), SlamError> {
        let Some(motion) = &mask.motion else { return Ok(()) };
        let t = Instant::now();
        let camera = view.pre.camera();
        if let Some(d) = self.masker.depth_mask(motion, &prepared.depth_m, &world_from_cam, camera)? {
            let (d, certain) = self.keyframe_part(d, prepared, world_from_cam, &mut view, &mut mask.vetoed)?;
            view.pre.add_moving(prepared, &d.kept)?;
            mask.parts.depth = Some(d);
            mask.own_parts = Some(match mask.own_parts.take() {
                Some(f) => or_masks(&f, &certain)?,
                None => certain,
            });
        }
        let t = ms(t);
        mask.ms += t;
        mask.keyframe_mask_ms += t;
        Ok(())
    }

    /// Bundle adjustment moved the keyframes: the window follows.
    pub fn keyframes_moved(&mut self, keyframes: &KeyframeDb) {
        self.masker.set_poses(keyframes.keyframes().iter().rev().map(|k| k.world_from_cam));
    }

    /// The frame became keyframe `slot` at `world_from_cam`: it joins the flow window and the
    /// seen-through record, and its own parts are what the frames after it carry.
    pub fn add_keyframe(
        &mut self,
        mask: &mut FrameMask,
        prepared: &Prepared,
        world_from_cam: Se3,
        slot: usize,
        view: MapView<'_>,
    ) -> Result<(), SlamError> {
        let t = Instant::now();
        self.masker.push_keyframe(&prepared.gray, &prepared.depth_m, &prepared.moving, world_from_cam)?;
        let sc = &self.cfg.seen;
        if let (true, Some(field)) = (sc.enabled, view.field) {
            let t_seen = Instant::now();
            let seen = self.seen.get_or_insert_with(|| SeenSpace::new(field.bound(), sc.voxel_m));
            let pre = view.pre;
            let v = View { depth_m: &prepared.depth_m, dir: |i| pre.dir(i), world_from_cam };
            seen.carve(&v, &prepared.moving, sc)?;
            mask.seen_ms += ms(t_seen);
        }
        self.carried = mask.own_parts.take().filter(|_| self.cfg.carry).map(|mask| CarrySource {
            mask,
            depth_m: prepared.depth_m.clone(),
            slot,
        });
        mask.ms += ms(t);
        Ok(())
    }

    /// Writes the stage's state (the window, the carried parts, the seen-through record).
    pub(crate) fn save_state(&self, e: &mut Enc) {
        self.masker.save_state(e);
        e.bool(self.carried.is_some());
        if let Some(c) = &self.carried {
            e.mask(&c.mask);
            e.image(&c.depth_m);
            e.usize(c.slot);
        }
        e.bool(self.seen.is_some());
        if let Some(s) = &self.seen {
            s.save_state(e);
        }
    }

    /// Reads the state [`MaskStage::save_state`] wrote.
    pub(crate) fn load_state(&mut self, d: &mut Dec) -> Result<(), SlamError> {
        self.masker.load_state(d)?;
        self.carried = match d.bool()? {
            true => Some(CarrySource { mask: d.mask()?, depth_m: d.image()?, slot: d.usize()? }),
            false => None,
        };
        self.seen = if d.bool()? { Some(SeenSpace::load_state(d)?) } else { None };
        Ok(())
    }

    /// A mask part trimmed by depth (`motion.trim`): what spills from a person onto the
    /// background behind it goes.
    fn trim(&self, mask: Mask, prepared: &Prepared) -> Result<Mask, SlamError> {
        let t = &self.cfg.trim;
        if !t.enabled || !mask.data().iter().any(|&m| m) {
            return Ok(mask);
        }
        Ok(trim_mask_by_depth(&mask, &prepared.depth_m, t.radius_px, t.tolerance_m as f32)?)
    }

    /// A mask part trimmed by depth, its specks (regions under `MotionConfig::min_region_share` of the
    /// image, rounded up) dropped.
    fn trim_and_despeckle(&self, mask: Mask, prepared: &Prepared) -> Result<Mask, SlamError> {
        let mask = self.trim(mask, prepared)?;
        Ok(drop_small_regions(&mask, region_px(self.cfg.min_region_share, mask.data().len())).0)
    }

    /// A keyframe's flow-warp or depth-check mask (or a carried one) as it joins the motion
    /// mask: trimmed, despeckled, then the map check at `pose`. Returns the part and its
    /// regions in the map's free space (everything kept, with the check off).
    fn keyframe_part(
        &self,
        raw: Mask,
        prepared: &Prepared,
        pose: Se3,
        view: &mut MapView<'_>,
        vetoed: &mut usize,
    ) -> Result<(MaskPart, Mask), SlamError> {
        let trimmed = self.trim_and_despeckle(raw.clone(), prepared)?;
        let (kept, certain) = self.veto(trimmed.clone(), prepared, pose, false, view, vetoed)?;
        Ok((MaskPart { raw, trimmed, kept }, certain))
    }

    /// The last keyframe's own parts carried to this frame at `world_from_cam` (None without a
    /// keyframe that had them, or with `motion.carry` off), as a keyframe part.
    fn carry(
        &self,
        prepared: &Prepared,
        world_from_cam: Se3,
        view: &mut MapView<'_>,
        vetoed: &mut usize,
    ) -> Result<Option<MaskPart>, SlamError> {
        let Some(src) = &self.carried else { return Ok(None) };
        let Some(kf) = view.keyframes.keyframes().get(src.slot) else { return Ok(None) };
        let b_from_a = world_from_cam.inverse() * kf.world_from_cam;
        let (camera, cfg) = (view.pre.camera(), &self.cfg.carry_depth);
        let mask = carry_mask(&src.mask, &src.depth_m, &prepared.depth_m, camera, &b_from_a, cfg)?;
        if !mask.data().iter().any(|&m| m) {
            return Ok(None);
        }
        Ok(Some(self.keyframe_part(mask, prepared, world_from_cam, view, vetoed)?.0))
    }

    /// The seen-through part at `world_from_cam` (None with it off, before any keyframe, or
    /// where nothing was found), trimmed and despeckled.
    fn seen_part(
        &self,
        prepared: &Prepared,
        world_from_cam: Se3,
        pre: &Preprocessor,
    ) -> Result<Option<MaskPart>, SlamError> {
        let Some(seen) = &self.seen else { return Ok(None) };
        let view = View { depth_m: &prepared.depth_m, dir: |i| pre.dir(i), world_from_cam };
        let (raw, _) = seen.moving(&view, (&self.cfg.seen, &self.cfg.grid));
        if !raw.data().iter().any(|&m| m) {
            return Ok(None);
        }
        let trimmed = self.trim_and_despeckle(raw.clone(), prepared)?;
        Ok(Some(MaskPart { raw, kept: trimmed.clone(), trimmed }))
    }

    /// The map-consistency veto on one part (none before the map exists or when off); adds
    /// the pixels it dropped to `vetoed`. Returns the mask kept and its part in the map's free
    /// space (all of it, without a map check). `witnessed`: the window's keyframes confirm
    /// static points too (for the network's part; the flow and depth parts come from those
    /// keyframes); they tell where they saw through a point either way.
    fn veto(
        &self,
        mask: Mask,
        prepared: &Prepared,
        pose: Se3,
        witnessed: bool,
        view: &mut MapView<'_>,
        vetoed: &mut usize,
    ) -> Result<(Mask, Mask), SlamError> {
        let cfg = &self.cfg.map_check;
        let Some(field) = view.field.filter(|_| cfg.enabled) else { return Ok((mask.clone(), mask)) };
        let pre = view.pre;
        let witness =
            self.masker.witness(pre.camera(), cfg).map(|w| if witnessed { w } else { w.without_confirming() });
        let v = map_veto(
            &mut *view.engine,
            field,
            &mask,
            &prepared.depth_m,
            |i| pre.dir(i),
            &pose,
            self.truncation_m,
            (cfg, &self.cfg.grid),
            witness.as_ref(),
        )?;
        *vetoed += v.stats.dropped_pixels;
        Ok((v.kept, v.in_free_space))
    }
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

pub(crate) fn fraction(a: usize, b: usize) -> f64 {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_regions_worth_is_the_share_rounded_up() {
        // 0.2% of 160x120 = 38.4 pixels: 39; of 640x480: 614.4 -> 615; an exact product stays.
        assert_eq!(region_px(0.002, 160 * 120), 39);
        assert_eq!(region_px(0.002, 640 * 480), 615);
        assert_eq!(region_px(0.25, 100), 25);
        assert_eq!(region_px(0.0, 100), 0);
    }
}
