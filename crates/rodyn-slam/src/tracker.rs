//! Tracking (SPEC 4 and 10), the loop's [`Tracker`] stage: edge-warp tracking against the last
//! keyframe, then render tracking: Adam on the frame's pose against the map, the rendering loss
//! of section 3 over rays drawn once per frame from usable pixels, a fresh optimiser per frame,
//! the lowest-loss pose evaluated kept.

use crate::align::{align, track_points, AlignOutcome, KeyframeSurface};
use crate::config::{KeyframeAlign, NonKeyframePose, SlamConfig};
use crate::edge::{edge_track, keyframe_edges, EdgeOutcome, EdgePoints, EdgeTarget};
use crate::keyframes::KeyframeDb;
use crate::mapper::frame_rays;
use crate::pose::{PoseAdam, PoseParam};
use crate::preprocess::{Prepared, Preprocessor};
use crate::rng::{Purpose, Rng};
use crate::state::{Dec, Enc};
use crate::SlamError;
use rodyn_field::{Engine, Field, LossBreakdown, Mode, RayBatch};
use rodyn_geom::{PinholeCamera, Se3};
use std::time::Instant;

/// The tracking stage: the last keyframe's edge points (edge tracking's reference) and, with
/// the alignment's depth term, its surface.
pub struct Tracker {
    cfg: SlamConfig,
    keyframe_edges: Option<EdgePoints>,
    keyframe_surface: Option<KeyframeSurface>,
    /// Render-tracking losses of the last well-tracked frames (at most [`LOSS_HISTORY`]).
    recent_losses: Vec<f64>,
}

/// Why a frame's tracking is taken as failed: evidence that no pose tried fits the frame, far
/// beyond what tracking gives on the sequences it was measured on (docs/DECISIONS.md).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TrackFailure {
    /// The alignment kept this share of its residuals within their cap (below
    /// [`MIN_ALIGN_INLIER_SHARE`]).
    AlignInliers(f64),
    /// The render loss at the kept pose was this many times the median of the last
    /// well-tracked frames' (above [`MAX_LOSS_RATIO`]), on a view the map covers.
    RenderLoss(f64),
}

impl std::fmt::Display for TrackFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::AlignInliers(s) => write!(
                f,
                "the keyframe alignment kept {:.0}% of its residuals (at least {:.0}% expected)",
                100.0 * s,
                100.0 * MIN_ALIGN_INLIER_SHARE
            ),
            Self::RenderLoss(r) => {
                write!(
                    f,
                    "the render loss is {r:.1} times the recent frames' median (at most {MAX_LOSS_RATIO} expected)"
                )
            }
        }
    }
}

/// An alignment keeping a smaller share of its residuals within their cap failed.
pub const MIN_ALIGN_INLIER_SHARE: f64 = 0.25;

/// A render loss more than this many times the recent frames' median failed.
pub const MAX_LOSS_RATIO: f64 = 10.0;

/// The render-loss test judges only views where at most this share of the rays has no surface
/// in the map: a view turning into unmapped space raises the loss without a wrong pose.
pub const MAX_UNMAPPED_SHARE: f64 = 0.25;

/// Render losses kept for the failure test, and how many it needs before it judges.
const LOSS_HISTORY: usize = 10;
const MIN_LOSS_HISTORY: usize = 5;

/// What the tracking stage did on a frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TrackReport {
    /// Edge and render tracking, and the keyframe's edges, ms.
    pub ms: f64,
    /// Of which edge tracking, ms.
    pub edge_ms: f64,
    /// Edge tracking, if it ran.
    pub edge: Option<EdgeOutcome>,
    /// The alignment against the last keyframe, if it ran (`tracking.keyframe_align`).
    pub align: Option<AlignOutcome>,
    /// Render tracking, if it ran (not on the first frame, frames without usable depth, or
    /// non-keyframes that keep the edge pose).
    pub render: Option<TrackOutcome>,
    /// Set when tracking failed ([`TrackFailure`]): the frame's pose is then the
    /// constant-velocity prediction, and it neither maps nor becomes a keyframe.
    pub failure: Option<TrackFailure>,
}

impl TrackReport {
    /// The edge pose, else `start`.
    pub fn edge_pose(&self, start: Se3) -> Se3 {
        self.edge.map_or(start, |e| e.world_from_cam)
    }

    /// The pose render tracking starts from: the aligned pose, else the edge pose, else `start`.
    pub fn before_render(&self, start: Se3) -> Se3 {
        self.align.map_or(self.edge_pose(start), |s| s.world_from_cam)
    }

    /// Share of the render-tracking rays whose depth lies beyond the map box.
    pub fn rays_outside_box(&self) -> f64 {
        self.render.map_or(0.0, |t| if t.rays == 0 { 0.0 } else { t.outside_box as f64 / t.rays as f64 })
    }
}

impl Tracker {
    /// The stage of a run with `cfg`.
    pub fn new(cfg: &SlamConfig) -> Self {
        Self { cfg: cfg.clone(), keyframe_edges: None, keyframe_surface: None, recent_losses: Vec::new() }
    }

    /// Edge tracking of the frame against the last keyframe from `start` (not where `usable`
    /// is false, before the first keyframe, or without a usable edge point).
    pub fn edge(
        &self,
        prepared: &Prepared,
        pre: &Preprocessor,
        start: Se3,
        usable: bool,
        keyframes: &KeyframeDb,
    ) -> Result<TrackReport, SlamError> {
        let t = Instant::now();
        let mut report = TrackReport::default();
        if let (true, true, Some(points), Some(kf)) =
            (usable, self.cfg.edge.enabled, &self.keyframe_edges, keyframes.last())
        {
            if !points.points.is_empty() {
                let target = EdgeTarget::new(prepared, &self.cfg.edge)?;
                let world = points.transformed(&kf.world_from_cam);
                let out = edge_track(&world, &target, pre.camera(), start, &self.cfg.edge);
                report.edge = out.best_loss.is_finite().then_some(out);
            }
        }
        report.edge_ms = ms(t);
        report.ms = report.edge_ms;
        Ok(report)
    }

    /// The alignment against the last keyframe (at `keyframe`) from the edge pose, if
    /// `tracking.keyframe_align` asks; then render tracking from the aligned pose (else the edge
    /// pose, else `start`) on `tracking.rays` usable pixels, where the frame is `trackable` and a
    /// map exists; a non-keyframe may keep the pose before it (`tracking.non_keyframe_pose`).
    /// Returns the frame's pose: the render pose, else the aligned pose, else the edge pose, else
    /// `predicted` (the constant-velocity guess), which is also the pose of a frame whose
    /// tracking failed.
    pub fn refine(
        &mut self,
        report: &mut TrackReport,
        (engine, field): (&mut Engine, Option<&Field>),
        (prepared, pre): (&Prepared, &Preprocessor),
        (start, predicted, keyframe): (Se3, Se3, Option<Se3>),
        (index, keyframe_due, trackable): (usize, bool, bool),
    ) -> Result<Se3, SlamError> {
        let t = Instant::now();
        let edge_only =
            report.edge.is_some() && !keyframe_due && self.cfg.tracking.non_keyframe_pose == NonKeyframePose::Edge;
        if let (true, Some(keyframe)) = (trackable, keyframe) {
            report.align = self.align(report.edge_pose(start), keyframe, prepared, pre)?;
        }
        if let (true, false, Some(field)) = (trackable, edge_only, field) {
            let start = report.before_render(start);
            let mut rng = Rng::for_(self.cfg.seed, Purpose::TrackRays, index, 0);
            let rays = frame_rays(prepared, pre, &prepared.track_pixels, self.cfg.tracking.rays, 0, &mut rng);
            let mut batch = RayBatch { rays, world_from_cam: vec![start] };
            report.render = Some(render_track(engine, field, &self.cfg, &mut batch, start, index)?);
        }
        report.failure = self.judge(report);
        report.ms += ms(t);
        if report.failure.is_some() {
            return Ok(predicted);
        }
        Ok(report.render.map_or(report.before_render(predicted), |r| r.world_from_cam))
    }

    /// Whether the frame's tracking failed; the render loss of a well-tracked frame whose view
    /// the map covers joins the history.
    fn judge(&mut self, report: &TrackReport) -> Option<TrackFailure> {
        if let Some(a) = report.align {
            let share = a.inliers as f64 / a.points.max(1) as f64;
            if share < MIN_ALIGN_INLIER_SHARE {
                return Some(TrackFailure::AlignInliers(share));
            }
        }
        let covered = |r: &TrackOutcome| r.start_no_surface as f64 <= MAX_UNMAPPED_SHARE * r.rays as f64;
        let loss = report.render.filter(|r| r.best_iteration.is_some() && covered(r)).map(|r| r.best_loss)?;
        if self.recent_losses.len() >= MIN_LOSS_HISTORY {
            let mut sorted = self.recent_losses.clone();
            sorted.sort_by(f64::total_cmp);
            let ratio = loss / sorted[sorted.len() / 2];
            if ratio > MAX_LOSS_RATIO {
                return Some(TrackFailure::RenderLoss(ratio));
            }
        }
        if self.recent_losses.len() == LOSS_HISTORY {
            self.recent_losses.remove(0);
        }
        self.recent_losses.push(loss);
        None
    }

    /// The alignment against the last keyframe (at `keyframe`) from `start`
    /// (`tracking.keyframe_align`).
    fn align(
        &self,
        start: Se3,
        keyframe: Se3,
        prepared: &Prepared,
        pre: &Preprocessor,
    ) -> Result<Option<AlignOutcome>, SlamError> {
        let (with_edges, with_depth) = match self.cfg.tracking.keyframe_align {
            KeyframeAlign::Off => return Ok(None),
            KeyframeAlign::Edges => (true, false),
            KeyframeAlign::Depth => (false, true),
            KeyframeAlign::EdgesAndDepth => (true, true),
        };
        // The edge term's target is the distance field edge tracking built, built again: the
        // mask parts at the edge pose may have grown the excluded margin since.
        let edges = match (&self.keyframe_edges, with_edges) {
            (Some(e), true) => Some((e.transformed(&keyframe), EdgeTarget::new(prepared, &self.cfg.edge)?)),
            _ => None,
        };
        let edges = edges.as_ref().map(|(e, t)| (e.points.as_slice(), t, pre.camera()));
        let surface = self.keyframe_surface.as_ref().filter(|_| with_depth);
        let points = if surface.is_some() { track_points(prepared, pre, ALIGN_POINTS) } else { Vec::new() };
        Ok(align(surface.map(|s| (s, keyframe)), &points, edges, self.cfg.edge.max_residual_px, start, ALIGN_STEPS))
    }

    /// Writes the stage's state (the last keyframe's edge points and surface).
    pub(crate) fn save_state(&self, e: &mut Enc) {
        let points = self.keyframe_edges.as_ref().map(|p| p.points.as_slice());
        e.bool(points.is_some());
        if let Some(p) = points {
            e.usize(p.len());
            p.iter().for_each(|v| e.vec3(v));
        }
        e.bool(self.keyframe_surface.is_some());
        if let Some(s) = &self.keyframe_surface {
            s.save_state(e);
        }
        e.usize(self.recent_losses.len());
        self.recent_losses.iter().for_each(|&l| e.f64(l));
    }

    /// Reads the state [`Tracker::save_state`] wrote.
    pub(crate) fn load_state(&mut self, d: &mut Dec, camera: &PinholeCamera) -> Result<(), SlamError> {
        self.keyframe_edges = match d.bool()? {
            true => Some(EdgePoints { points: (0..d.len(24)?).map(|_| d.vec3()).collect::<Result<_, _>>()? }),
            false => None,
        };
        self.keyframe_surface = match d.bool()? {
            true => Some(KeyframeSurface::load_state(d, camera)?),
            false => None,
        };
        self.recent_losses = (0..d.len(8)?).map(|_| d.f64()).collect::<Result<_, _>>()?;
        if self.recent_losses.len() > LOSS_HISTORY {
            return Err(d.bad(format!("{} recent losses (at most {LOSS_HISTORY})", self.recent_losses.len())));
        }
        Ok(())
    }

    /// The frame became a keyframe: its edge points (and surface, for the alignment's depth
    /// term) are the next frames' reference.
    pub fn add_keyframe(
        &mut self,
        report: &mut TrackReport,
        prepared: &Prepared,
        pre: &Preprocessor,
    ) -> Result<(), SlamError> {
        let t = Instant::now();
        if self.cfg.edge.enabled {
            self.keyframe_edges = Some(keyframe_edges(prepared, pre, &self.cfg.edge)?);
        }
        if matches!(self.cfg.tracking.keyframe_align, KeyframeAlign::Depth | KeyframeAlign::EdgesAndDepth) {
            self.keyframe_surface = Some(KeyframeSurface::new(prepared, pre));
        }
        report.ms += ms(t);
        Ok(())
    }
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// What tracking a frame did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackOutcome {
    /// The start pose.
    pub start: Se3,
    /// The pose kept: the lowest loss evaluated (the start if none was finite).
    pub world_from_cam: Se3,
    /// Its loss.
    pub best_loss: f64,
    /// Loss at the start pose, with its terms (`total` is the loss); None if no iteration ran.
    pub start_terms: Option<LossBreakdown>,
    /// Rays the outlier test removed at the start pose.
    pub start_outliers: usize,
    /// Rays along which the map has no surface (no sign change of the SDF) at the start pose.
    pub start_no_surface: usize,
    /// Iterations run.
    pub iterations: usize,
    /// The iteration whose pose was kept (0: the start pose; `iterations - 1`: the last pose
    /// evaluated, so the loss was still falling when the budget ended). None if no iteration's
    /// pose could be kept (none ran, or none had a finite loss over enough valid rays).
    pub best_iteration: Option<usize>,
    /// Iterations whose loss or gradient was not finite (no step taken).
    pub rejected: usize,
    /// Rays of the last iteration dropped because their depth lies beyond the map box.
    pub outside_box: usize,
    /// Rays per iteration.
    pub rays: usize,
    /// Samples evaluated in the last iteration (probe and main pass), per ray.
    pub samples_per_ray: f64,
    /// Rays with every loss term at the kept pose.
    pub valid_rays: usize,
}

/// The frame's points the alignment's depth term uses.
const ALIGN_POINTS: usize = 4096;

/// Levenberg-Marquardt steps of the alignment.
const ALIGN_STEPS: usize = 10;

/// Adam's betas (torch's defaults, as the code).
const ADAM_BETAS: (f64, f64) = (0.9, 0.999);

/// A pass whose valid rays are fewer than this share of its rays is rejected: its loss is a
/// mean over too few rays to compare with the others (with none it is exactly 0, which would
/// win every comparison; e.g. every ray outside the box, or a diverged map whose renders are all
/// outliers).
pub const MIN_VALID_SHARE: f64 = 0.1;

/// Tracks the frame whose rays are `batch` (pose index 0) from `start`: `iterations` Adam
/// steps, each on a new jitter draw; returns the best pose evaluated.
pub fn render_track(
    engine: &mut Engine,
    field: &Field,
    cfg: &SlamConfig,
    batch: &mut RayBatch,
    start: Se3,
    frame: usize,
) -> Result<TrackOutcome, SlamError> {
    let t = &cfg.tracking;
    let mut loss_cfg = cfg.loss_config();
    // Rays along which the map has no surface (space not mapped yet) are outliers and stay
    // out of the outlier test's median (the code ranks them by their huge ratio).
    loss_cfg.no_surface_outliers = true;
    let mut param = PoseParam::new(start);
    let mut adam = PoseAdam::new(t.lr_translation, t.lr_rotation, ADAM_BETAS.0, ADAM_BETAS.1);
    let mut out = TrackOutcome {
        start,
        world_from_cam: start,
        best_loss: f64::INFINITY,
        start_terms: None,
        start_outliers: 0,
        start_no_surface: 0,
        iterations: 0,
        best_iteration: None,
        rejected: 0,
        outside_box: 0,
        rays: batch.rays.len(),
        samples_per_ray: 0.0,
        valid_rays: 0,
    };
    batch.world_from_cam.resize(1, start);
    let mut ratios: Option<Vec<f32>> = None;
    for it in 0..t.iterations {
        let pose = param.pose();
        batch.world_from_cam[0] = pose;
        let render = cfg.render_config(Rng::for_(cfg.seed, Purpose::TrackJitter, frame, it).next_u64());
        let stats = match &ratios {
            Some(r) => engine.run_with_ratios(field, batch, &render, &loss_cfg, Mode::Track, r)?,
            None => engine.run(field, batch, &render, &loss_cfg, Mode::Track)?,
        };
        // The next iteration's outlier test uses this render (the same rays, a pose one step
        // away) instead of a probe pass of its own (the code renders anew).
        ratios = Some(engine.last_ratios(batch, &loss_cfg));
        out.iterations += 1;
        out.outside_box = stats.dropped_rays;
        out.samples_per_ray = (stats.samples + stats.probe_samples) as f64 / batch.rays.len().max(1) as f64;
        let loss = stats.loss.total;
        if it == 0 {
            out.start_terms = Some(stats.loss);
            out.start_outliers = stats.outlier_rays;
            out.start_no_surface = engine.ray_surface().filter(|s| !s).count();
        }
        let enough = stats.valid_rays as f64 >= MIN_VALID_SHARE * batch.rays.len() as f64;
        if !loss.is_finite() || !enough {
            out.rejected += 1;
            continue;
        }
        if loss < out.best_loss {
            out.best_loss = loss;
            out.world_from_cam = pose;
            out.valid_rays = stats.valid_rays;
            out.best_iteration = Some(it);
        }
        let g = param.gradient(&engine.pose_grad[0]);
        if !adam.step(&mut param, &g) {
            out.rejected += 1;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn rendered(loss: f64) -> TrackReport {
        let render = TrackOutcome {
            start: Se3::identity(),
            world_from_cam: Se3::identity(),
            best_loss: loss,
            start_terms: None,
            start_outliers: 0,
            start_no_surface: 0,
            iterations: 20,
            best_iteration: Some(10),
            rejected: 0,
            outside_box: 0,
            rays: 1024,
            samples_per_ray: 30.0,
            valid_rays: 900,
        };
        TrackReport { render: Some(render), ..TrackReport::default() }
    }

    fn aligned(inliers: usize, points: usize) -> AlignOutcome {
        let p = Se3::identity();
        AlignOutcome {
            start: p,
            world_from_cam: p,
            points,
            start_inliers: inliers,
            inliers,
            start_cost: 1.0,
            cost: 1.0,
            rms: 1.0,
            steps: 10,
            accepted: 5,
            min_eigenvalue: 100.0,
        }
    }

    /// The render-loss test judges from the fifth well-tracked frame on, against the median of
    /// the last ten; a failed frame's loss stays out of that history; the alignment's inlier
    /// share fails a frame whatever its loss.
    #[test]
    fn tracking_fails_on_a_loss_jump_or_too_few_alignment_inliers() {
        let mut t = Tracker::new(&SlamConfig::default());
        // Too little history to judge: even a huge loss passes (and joins it).
        for loss in [1.0, 100.0, 1.0, 1.0] {
            assert_eq!(t.judge(&rendered(loss)), None);
        }
        // Median of [1, 100, 1, 1, 2] is 1.
        assert_eq!(t.judge(&rendered(2.0)), None);
        assert_eq!(t.judge(&rendered(10.5)), Some(TrackFailure::RenderLoss(10.5)));
        assert_eq!(t.judge(&rendered(10.0)), None, "at the ratio: not above it");
        assert_eq!(t.recent_losses, [1.0, 100.0, 1.0, 1.0, 2.0, 10.0]);
        for _ in 0..10 {
            t.judge(&rendered(3.0));
        }
        assert_eq!(t.recent_losses, [3.0; LOSS_HISTORY]);
        assert_eq!(t.judge(&rendered(30.5)), Some(TrackFailure::RenderLoss(30.5 / 3.0)));
        let mut r = rendered(3.0);
        r.align = Some(aligned(24, 100));
        assert_eq!(t.judge(&r), Some(TrackFailure::AlignInliers(0.24)));
        r.align = Some(aligned(25, 100));
        assert_eq!(t.judge(&r), None);
        // A view mostly outside the map is not judged on its loss, nor joins the history.
        let mut unmapped = rendered(1e9);
        unmapped.render = unmapped.render.map(|o| TrackOutcome { start_no_surface: 257, ..o });
        assert_eq!(t.judge(&unmapped), None);
        assert_eq!(t.recent_losses, [3.0; LOSS_HISTORY]);
        unmapped.render = unmapped.render.map(|o| TrackOutcome { start_no_surface: 256, ..o });
        assert_eq!(t.judge(&unmapped), Some(TrackFailure::RenderLoss(1e9 / 3.0)));
        // Without a pose kept by render tracking, only the alignment is judged.
        let mut none = rendered(1e9);
        none.render = none.render.map(|o| TrackOutcome { best_iteration: None, ..o });
        assert_eq!(t.judge(&none), None);
        assert!(TrackFailure::RenderLoss(12.0).to_string().contains("12.0 times"));
        assert!(TrackFailure::AlignInliers(0.2).to_string().contains("20%"));
    }

    /// A saved state with more recent losses than the test keeps is refused, naming the file.
    #[test]
    fn a_state_with_too_many_recent_losses_is_refused() {
        let dir = rodyn_testdata::TestDir::new("tracker-losses");
        let camera = PinholeCamera::new(8, 6, 5.0, 5.0, 4.0, 3.0, rodyn_geom::Distortion::none()).unwrap();
        let mut t = Tracker::new(&SlamConfig::default());
        t.recent_losses = vec![1.0; LOSS_HISTORY];
        let mut e = Enc::new("cfg");
        t.save_state(&mut e);
        e.finish(dir.path()).unwrap();
        let mut back = Tracker::new(&SlamConfig::default());
        back.load_state(&mut Dec::open(dir.path(), "cfg").unwrap(), &camera).unwrap();
        assert_eq!(back.recent_losses, t.recent_losses);
        t.recent_losses.push(1.0);
        let mut e = Enc::new("cfg");
        t.save_state(&mut e);
        e.finish(dir.path()).unwrap();
        let err = back.load_state(&mut Dec::open(dir.path(), "cfg").unwrap(), &camera).unwrap_err().to_string();
        assert!(err.contains("slam.bin") && err.contains("11 recent losses"), "{err}");
    }
}
