//! The per-frame loop: the stages in the paper's order.

use crate::config::{KeyframeAlign, SlamConfig};
use crate::keyframes::KeyframeDb;
use crate::mapper::{MapReport, Mapper};
use crate::masks::{MaskReport, MaskStage};
use crate::preprocess::{Frame, Prepared, Preprocessor};
use crate::state::{Dec, Enc};
use crate::tracker::{TrackReport, Tracker};
use crate::SlamError;
use rodyn_field::{Engine, Field};
use rodyn_geom::{PinholeCamera, Se3};

/// Fewer usable pixels than this and a frame is not tracked against the map (its pose comes
/// from the constant-velocity prediction) nor used for mapping.
pub const MIN_USABLE_PIXELS: usize = 100;

/// What processing one frame did: each stage's report.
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
    /// The frame had too few usable pixels (without depth, or masked whole, perhaps only by
    /// the parts that run after edge tracking): its pose is the edge pose, else the
    /// constant-velocity prediction, and it neither maps nor becomes a keyframe (frame 0
    /// still makes the map).
    pub no_depth: bool,
    /// The motion mask.
    pub mask: MaskReport,
    /// Tracking.
    pub tracking: TrackReport,
    /// Mapping.
    pub mapping: MapReport,
}

/// Where a frame's pose lives: relative to the keyframe it was tracked against, so that when
/// bundle adjustment moves that keyframe the frame moves with it.
#[derive(Clone, Copy, Debug)]
struct FrameRecord {
    timestamp_s: f64,
    anchor: usize,
    anchor_from_cam: Se3,
    /// The pose as tracked (before any bundle adjustment moved its keyframes).
    tracked: Se3,
}

/// A dense neural RGB-D SLAM run: feed frames in order with [`Slam::process`]; a frame's pose
/// uses only the frames up to it.
pub struct Slam {
    cfg: SlamConfig,
    pre: Preprocessor,
    engine: Engine,
    masks: MaskStage,
    tracker: Tracker,
    mapper: Mapper,
    frames: Vec<FrameRecord>,
    first_pose: Se3,
}

impl Slam {
    /// A run with `config` on frames of `camera` (their size, intrinsics and distortion). The
    /// first frame defines the world at the identity ([`Slam::with_first_pose`] to change it).
    pub fn new(config: SlamConfig, camera: PinholeCamera) -> Result<Self, SlamError> {
        config.validate()?;
        if !config.preprocess.undistort && !camera.distortion.is_none() {
            // These parts project with the pinhole model; found here, not at keyframe 5 or frame 6.
            let m = &config.motion;
            let pinhole = [
                ("edge.enabled", "edge tracking", config.edge.enabled),
                ("motion.depth_check", "the depth-consistency check", m.flow && m.depth_check),
                ("motion.carry", "the carried mask", m.flow && m.carry),
                (
                    "tracking.keyframe_align",
                    "the keyframe alignment",
                    config.tracking.keyframe_align != KeyframeAlign::Off,
                ),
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
        let engine = Engine::new(config.threads);
        // The resolved worker count: results depend on it, and a saved state records it.
        let config = SlamConfig { threads: engine.workers(), ..config };
        Ok(Self {
            pre: Preprocessor::new(&config, &camera)?,
            engine,
            masks: MaskStage::new(&config)?,
            tracker: Tracker::new(&config),
            mapper: Mapper::new(&config),
            cfg: config,
            frames: Vec::new(),
            first_pose: Se3::identity(),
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

    /// Writes the run's state into the folder `dir` (`field.bin`, `slam.bin`): every stage's,
    /// so that [`Slam::resume`] continues it bit for bit.
    pub fn save_state(&self, dir: &std::path::Path) -> Result<(), SlamError> {
        let mut e = Enc::new(&self.cfg.to_toml()?);
        e.usize(self.frames.len());
        for r in &self.frames {
            e.f64(r.timestamp_s);
            e.usize(r.anchor);
            e.se3(&r.anchor_from_cam);
            e.se3(&r.tracked);
        }
        e.se3(&self.first_pose);
        self.mapper.save_state(&mut e, dir)?;
        self.tracker.save_state(&mut e);
        self.masks.save_state(&mut e);
        e.finish(dir)
    }

    /// The run `config` on `camera` as [`Slam::save_state`] left it in `dir` (the same
    /// configuration; its next frame is [`Slam::frames`]).
    pub fn resume(config: SlamConfig, camera: PinholeCamera, dir: &std::path::Path) -> Result<Self, SlamError> {
        let mut slam = Self::new(config, camera)?;
        let mut d = Dec::open(dir, &slam.cfg.to_toml()?)?;
        for _ in 0..d.len(8)? {
            let (timestamp_s, anchor, anchor_from_cam, tracked) = (d.f64()?, d.usize()?, d.se3()?, d.se3()?);
            slam.frames.push(FrameRecord { timestamp_s, anchor, anchor_from_cam, tracked });
        }
        slam.first_pose = d.se3()?;
        slam.mapper.load_state(&mut d, dir)?;
        slam.tracker.load_state(&mut d, slam.pre.camera())?;
        slam.masks.load_state(&mut d)?;
        d.end()?;
        let kfs = slam.mapper.keyframes().len();
        if slam.frames.iter().any(|r| r.anchor >= kfs.max(1)) || (slam.frames.is_empty() != (kfs == 0)) {
            return Err(d.bad(format!("{} frames anchored to {kfs} keyframes", slam.frames.len())));
        }
        // Keyframe k is frame `frame` of the run, anchored to itself, in increasing order.
        let kf_frames: Vec<usize> = slam.mapper.keyframes().keyframes().iter().map(|k| k.frame).collect();
        let consistent = kf_frames.windows(2).all(|w| w[0] < w[1])
            && kf_frames.iter().enumerate().all(|(k, &f)| slam.frames.get(f).is_some_and(|r| r.anchor == k));
        if !consistent {
            return Err(d.bad(format!(
                "keyframes at frames {kf_frames:?} do not match the {} frames' anchors",
                slam.frames.len()
            )));
        }
        Ok(slam)
    }

    /// Processes the next frame: preprocess, motion mask, track, and on keyframes (every
    /// `mapping.keyframe_every` frames, the first well-tracked frame with depth once due) bundle
    /// adjustment and the keyframe.
    pub fn process(&mut self, frame: &Frame) -> Result<FrameReport, SlamError> {
        let index = self.frames.len();
        let keyframe_due = self.keyframe_due(index);
        // SPEC 7/10: undistort, resize, crop; the frame's own motion mask, if it has one.
        let (mut prepared, own_mask) = self.prepare(frame, index)?;
        let predicted = self.constant_velocity();
        // SPEC 6: the network's mask part; on keyframes the flow-warp part.
        let view = self.mapper.view(&self.pre, &mut self.engine);
        let mut mask = self.masks.before_tracking(&mut prepared, own_mask, keyframe_due, predicted, view)?;
        // SPEC 4: edge-warp tracking from the previous pose (or constant velocity).
        let usable = prepared.track_pixels.len() >= MIN_USABLE_PIXELS;
        let start = self.pose_start();
        let mut tracking = self.tracker.edge(&prepared, &self.pre, start, usable, self.mapper.keyframes())?;
        if usable {
            // Beyond the paper: the seen-through and carried parts at the edge pose.
            let view = self.mapper.view(&self.pre, &mut self.engine);
            self.masks.at_edge_pose(&mut mask, &mut prepared, tracking.edge_pose(start), keyframe_due, view)?;
        }
        // SPEC 4: render tracking from the edge pose; those parts may have masked what was usable.
        let trackable = prepared.track_pixels.len() >= MIN_USABLE_PIXELS;
        let map = (&mut self.engine, self.mapper.field());
        let flags = (index, keyframe_due, trackable);
        let keyframe = self.mapper.keyframes().last().map(|k| k.world_from_cam);
        let poses = (start, predicted, keyframe);
        let world_from_cam = self.tracker.refine(&mut tracking, map, (&prepared, &self.pre), poses, flags)?;
        if usable {
            // Beyond the paper: the depth-consistency check at the tracked pose, before the map.
            let view = self.mapper.view(&self.pre, &mut self.engine);
            self.masks.at_tracked_pose(&mut mask, &mut prepared, world_from_cam, view)?;
        }
        // SPEC 5: the first frame's map, else global bundle adjustment on keyframes; a frame
        // with only a guessed pose, or whose tracking failed, neither maps nor becomes a keyframe.
        let usable = usable && trackable;
        let keyframe = index == 0 || (usable && keyframe_due && tracking.failure.is_none());
        let mut mapping =
            self.mapper.map(&mut self.engine, (&prepared, &self.pre), world_from_cam, (index, keyframe))?;
        if keyframe {
            self.masks.keyframes_moved(self.mapper.keyframes());
            let frame_pose = (index, frame.timestamp_s, world_from_cam);
            let slot = self.mapper.add_keyframe(&mut mapping, frame_pose, (&prepared, &self.pre));
            self.tracker.add_keyframe(&mut tracking, &prepared, &self.pre)?;
            let view = self.mapper.view(&self.pre, &mut self.engine);
            self.masks.add_keyframe(&mut mask, &prepared, world_from_cam, slot, view)?;
        }
        self.record(frame.timestamp_s, world_from_cam, keyframe);
        // Frame 0 maps whatever it has; it lacks depth where it has too few map pixels.
        let no_depth = if index == 0 { prepared.map_pixels.len() < MIN_USABLE_PIXELS } else { !usable };
        let (timestamp_s, mask) = (frame.timestamp_s, mask.report(prepared));
        Ok(FrameReport { index, timestamp_s, world_from_cam, keyframe, no_depth, mask, tracking, mapping })
    }

    /// The processed frame (SPEC 7/10) and whether it uses a motion mask of its own (with
    /// `motion.semantic` off a given mask is not used).
    fn prepare(&self, frame: &Frame, index: usize) -> Result<(Prepared, bool), SlamError> {
        if frame.motion_mask.is_some() && !self.cfg.motion.semantic {
            let without = Frame { motion_mask: None, ..frame.clone() };
            return Ok((self.pre.prepare(&without, index)?, false));
        }
        Ok((self.pre.prepare(frame, index)?, frame.motion_mask.is_some()))
    }

    /// Frame `index` is due to be a keyframe: `mapping.keyframe_every` frames after the last one
    /// (a due frame that could not be one passes it on).
    fn keyframe_due(&self, index: usize) -> bool {
        self.mapper.keyframes().last().is_none_or(|k| index >= k.frame + self.cfg.mapping.keyframe_every)
    }

    /// Stores the frame's pose relative to the newest keyframe (itself if it is one).
    fn record(&mut self, timestamp_s: f64, world_from_cam: Se3, keyframe: bool) {
        let anchor = self.mapper.keyframes().len().saturating_sub(1);
        let anchor_pose = self.mapper.keyframes().last().map_or(Se3::identity(), |k| k.world_from_cam);
        let anchor_from_cam = if keyframe { Se3::identity() } else { anchor_pose.inverse() * world_from_cam };
        self.frames.push(FrameRecord { timestamp_s, anchor, anchor_from_cam, tracked: world_from_cam });
    }

    /// The current estimate of frame `i`'s pose.
    fn pose_of(&self, i: usize) -> Se3 {
        let r = &self.frames[i];
        let anchor = self.mapper.keyframes().keyframes().get(r.anchor).map_or(Se3::identity(), |k| k.world_from_cam);
        anchor * r.anchor_from_cam
    }

    /// The pose the last two frames predict at constant velocity.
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

    /// Where tracking starts: the previous frame's pose (the code's; the first frame's pose on
    /// the first frame).
    fn pose_start(&self) -> Se3 {
        match self.frames.len() {
            0 => self.first_pose,
            n => self.pose_of(n - 1),
        }
    }

    /// Every processed frame's timestamp and current pose estimate: keyframes as bundle
    /// adjustment left them; a frame after the last keyframe relative to it (its pose as
    /// tracking uses it); a frame between two keyframes blended from its pose relative to each,
    /// by time, so the corrections bundle adjustment made to the two do not meet in a jump.
    pub fn trajectory(&self) -> Vec<(f64, Se3)> {
        (0..self.frames.len()).map(|i| (self.frames[i].timestamp_s, self.bridged_pose(i))).collect()
    }

    /// Frame `i`'s pose relative to its keyframe `a`, moved a time share `s` of the way to its
    /// pose relative to the next keyframe `b` (`world_from_b * b_tracked^-1 * i_tracked`).
    fn bridged_pose(&self, i: usize) -> Se3 {
        let r = &self.frames[i];
        let from_a = self.pose_of(i);
        let kfs = self.mapper.keyframes().keyframes();
        let (Some(a), Some(b)) = (kfs.get(r.anchor), kfs.get(r.anchor + 1)) else { return from_a };
        let Some(b_record) = self.frames.get(b.frame).filter(|_| a.frame < i && i < b.frame) else {
            return from_a; // a keyframe itself (or a record the database does not bracket)
        };
        let from_b = b.world_from_cam * b_record.tracked.inverse() * r.tracked;
        let span = b.timestamp_s - a.timestamp_s;
        let s = if span > 0.0 {
            ((r.timestamp_s - a.timestamp_s) / span).clamp(0.0, 1.0)
        } else {
            (i - a.frame) as f64 / (b.frame - a.frame) as f64
        };
        from_a * Se3::exp(&((from_a.inverse() * from_b).log() * s))
    }

    /// The map, after the first frame.
    pub fn field(&self) -> Option<&Field> {
        self.mapper.field()
    }

    /// The keyframes.
    pub fn keyframes(&self) -> &KeyframeDb {
        self.mapper.keyframes()
    }

    /// A processed-image mask (e.g. [`MaskReport::found`]) at the input frames' size.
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
        cfg.tracking.keyframe_align = KeyframeAlign::Depth;
        assert_eq!(refused(&cfg).as_deref(), Some("tracking.keyframe_align"));
        cfg.tracking.keyframe_align = KeyframeAlign::Off;
        assert_eq!(refused(&cfg), None, "the flow-warp mask alone works on distorted pixels");
        let mut flow_off = cfg.clone();
        (flow_off.motion.depth_check, flow_off.motion.carry, flow_off.motion.flow) = (true, true, false);
        assert_eq!(refused(&flow_off), None, "the depth check and the carried mask need the flow");
        cfg.preprocess.undistort = true;
        cfg.edge.enabled = true;
        assert_eq!(refused(&cfg), None);
    }
}
