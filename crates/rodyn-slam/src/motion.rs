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
//! The final mask is the OR of the parts, dilated ([`crate::config::PreprocessConfig`]).

use crate::config::MotionConfig;
use crate::SlamError;
use rodyn_geom::{Image, PinholeCamera, Se3};
use rodyn_vision::{
    depth_consistency, dis_flow, epipolar_motion_mask, fuse_windows, gray_to_f32, or_masks, DisConfig, FlowField, Mask,
};
use std::collections::VecDeque;

/// A past keyframe as the flow windows need it.
struct WindowFrame {
    gray: Image<f32>,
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
        let a = gray_to_f32(gray);
        let valid = Image::from_fn(semantic.width(), semantic.height(), |x, y| !semantic[(x, y)]);
        let mut masks = Vec::with_capacity(self.window.len());
        let mut flows = Vec::with_capacity(self.window.len());
        for w in &self.window {
            let flow = dis_flow(&a, &w.gray, &self.dis)?;
            let m = epipolar_motion_mask(&flow, Some(&valid), &self.cfg.epipolar)?;
            masks.push(m.moving);
            flows.push(flow);
        }
        let refs: Vec<&Mask> = masks.iter().collect();
        let o_th = self.cfg.min_windows.clamp(1, refs.len());
        let flow_mask = fuse_windows(&refs, o_th)?;
        Ok(Some(KeyframeMotion { flow_mask, flows, windows: refs.len() }))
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

    /// Adds a keyframe to the window (the oldest leaves beyond `window` keyframes).
    pub fn push_keyframe(&mut self, gray: &Image<u8>, depth_m: &Image<f32>, world_from_cam: Se3) {
        if !(self.cfg.flow || self.cfg.depth_check) {
            return;
        }
        self.window.push_front(WindowFrame { gray: gray_to_f32(gray), depth_m: depth_m.clone(), world_from_cam });
        self.window.truncate(self.cfg.window);
    }

    /// Updates the window keyframes' poses (after bundle adjustment moved them): `poses` newest
    /// first, as many as known.
    pub fn set_poses(&mut self, poses: impl Iterator<Item = Se3>) {
        for (w, p) in self.window.iter_mut().zip(poses) {
            w.world_from_cam = p;
        }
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
