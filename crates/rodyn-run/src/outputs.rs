//! What `rodyn run` writes into OUT: config.toml, trajectory.txt, timing.json, map/, mesh.ply,
//! metrics.json. Every file is written atomically (a failure never leaves half a file).

use crate::mask_score::{PART_KEPT, PART_TRIMMED, PART_VETOED};
use anyhow::{bail, Context, Result};
use rodyn_eval::{ate, rpe, AteOptions};
use rodyn_io::{write_atomic, StampedPose, Trajectory};
use rodyn_slam::{FrameReport, Preset, Slam, SlamConfig};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};

/// Marks a folder as written by `rodyn run`, so a later run may overwrite it.
pub const MARKER: &str = ".rodyn-run";

/// What a run writes into OUT (removed from an earlier run's folder before a new run, so no
/// stale output sits beside the new ones).
const OUTPUTS: [&str; 18] = [
    "state",
    "state.partial",
    "state.old",
    "map.partial",
    "map.old",
    "config.toml",
    "run.json",
    "trajectory.txt",
    "timing.json",
    "metrics.json",
    "mesh.ply",
    "mesh_preview.png",
    "map",
    "masks",
    "mask_parts",
    "render",
    "report",
    "report.html",
];

/// Marks OUT as a run that did not finish (what stopped it inside); removed when it finishes.
pub const INCOMPLETE: &str = ".rodyn-incomplete";

/// Why the run in `dir` is incomplete, if it is.
pub fn incomplete(dir: &Path) -> Option<String> {
    std::fs::read_to_string(dir.join(INCOMPLETE)).ok().map(|t| t.trim().to_owned())
}

pub fn mark_incomplete(out: &Path, why: &str) -> Result<()> {
    let p = out.join(INCOMPLETE);
    rodyn_io::write_atomic(&p, |w| writeln!(w, "{why}")).with_context(|| format!("writing {}", p.display()))?;
    Ok(())
}

/// Refuses an OUT that holds something other than an earlier run (unless forced) or cannot be
/// written; changes nothing in it.
pub fn check_out(out: &Path, force: bool) -> Result<()> {
    if out.exists() {
        if !out.is_dir() {
            bail!("--out {}: exists and is not a folder", out.display());
        }
        let mut entries = std::fs::read_dir(out).with_context(|| format!("reading {}", out.display()))?;
        if entries.next().is_some() && !out.join(MARKER).exists() && !force {
            bail!(
                "--out {}: the folder is not empty and not an earlier rodyn run; choose another or pass --force",
                out.display()
            );
        }
    }
    // The nearest folder that exists must take a new file.
    let mut dir = out;
    while !dir.exists() {
        dir = match dir.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
    }
    let probe = dir.join(format!(".rodyn-probe-{}", std::process::id()));
    std::fs::write(&probe, b"")
        .with_context(|| format!("--out {}: cannot write in {}", out.display(), dir.display()))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

/// Checks OUT, clears an earlier run's outputs, then marks it as a run (incomplete until it
/// finishes).
pub fn prepare_out(out: &Path, force: bool) -> Result<()> {
    check_out(out, force)?;
    if out.join(MARKER).exists() {
        // Marked first: a run killed while clearing leaves a folder that says so.
        mark_incomplete(out, "did not finish (still running, killed, or stopped by an error after its frames)")?;
        for name in OUTPUTS {
            let p = out.join(name);
            let removed = if p.is_dir() { std::fs::remove_dir_all(&p) } else { std::fs::remove_file(&p) };
            if let Err(e) = removed {
                if e.kind() != std::io::ErrorKind::NotFound {
                    return Err(e).with_context(|| format!("removing the earlier run's {}", p.display()));
                }
            }
        }
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    std::fs::write(out.join(MARKER), "written by rodyn run\n")
        .with_context(|| format!("writing in {}", out.display()))?;
    mark_incomplete(out, "did not finish (still running, killed, or stopped by an error after its frames)")
}

/// One frame's line of timing.json.
#[derive(Clone, Debug)]
pub struct FrameTiming {
    index: usize,
    timestamp_s: f64,
    keyframe: bool,
    tracking_ms: f64,
    mapping_ms: f64,
    tracking_iterations: usize,
    tracking_best_iteration: Option<usize>,
    tracking_loss: f64,
    tracking_start_terms: Option<rodyn_field::LossBreakdown>,
    tracking_start_outliers: usize,
    tracking_start_no_surface: usize,
    tracking_valid_rays: usize,
    tracking_moved: (f64, f64),
    edge_loss: f64,
    edge_start_loss: f64,
    edge_points_used: usize,
    rejected_iterations: usize,
    mapping_loss: f64,
    mapping_samples: usize,
    mapping_colour_samples: usize,
    no_depth: bool,
    /// Why tracking failed, if it did.
    tracking_failed: Option<String>,
    rays_outside_box: f64,
    moving_fraction: f64,
    vetoed_fraction: f64,
    samples_per_ray: f64,
    edge_ms: f64,
    mask_ms: f64,
    segment_ms: f64,
    seen_ms: f64,
    keyframe_mask_ms: f64,
    /// The segmentation network ran on the frame.
    segmented: bool,
    /// The flow-warp part ran on the frame (a keyframe-due frame after the first).
    flowed: bool,
    /// The pose kept when the frame was processed (bundle adjustment may move it later).
    pose: [f64; 7],
    /// Edge tracking's pose, if it ran.
    edge_pose: Option<[f64; 7]>,
    /// The alignment against the last keyframe, if it ran.
    align: Option<rodyn_slam::align::AlignOutcome>,
    /// From the frame's arrival (its read starting; with `--follow`, its appearance in the
    /// folder) to its pose, ms.
    latency_ms: f64,
}

impl FrameTiming {
    /// The timing of frame `index` (its index in the sequence), whose pose came `latency_ms`
    /// after the frame arrived.
    pub fn of(index: usize, r: &FrameReport, latency_ms: f64) -> Self {
        let (t, m, e, mask) = (r.tracking.render, r.mapping.outcome, r.tracking.edge, &r.mask);
        Self {
            index,
            timestamp_s: r.timestamp_s,
            keyframe: r.keyframe,
            tracking_ms: r.tracking.ms,
            mapping_ms: r.mapping.ms,
            tracking_iterations: t.map_or(0, |t| t.iterations),
            tracking_best_iteration: t.and_then(|t| t.best_iteration),
            tracking_loss: t.map_or(f64::NAN, |t| t.best_loss),
            tracking_start_terms: t.and_then(|t| t.start_terms),
            tracking_start_outliers: t.map_or(0, |t| t.start_outliers),
            tracking_start_no_surface: t.map_or(0, |t| t.start_no_surface),
            tracking_valid_rays: t.map_or(0, |t| t.valid_rays),
            tracking_moved: t.map_or((f64::NAN, f64::NAN), |t| t.start.distance_to(&t.world_from_cam)),
            edge_loss: e.map_or(f64::NAN, |e| e.best_loss),
            edge_start_loss: e.map_or(f64::NAN, |e| e.start_loss),
            edge_points_used: e.map_or(0, |e| e.points_used),
            rejected_iterations: t.map_or(0, |t| t.rejected) + m.map_or(0, |m| m.rejected),
            mapping_loss: m.map_or(f64::NAN, |m| m.last_loss),
            mapping_samples: m.map_or(0, |m| m.samples),
            mapping_colour_samples: m.map_or(0, |m| m.colour_samples),
            no_depth: r.no_depth,
            tracking_failed: r.tracking.failure.map(|f| f.to_string()),
            rays_outside_box: r.tracking.rays_outside_box(),
            moving_fraction: mask.moving_fraction,
            vetoed_fraction: mask.vetoed_fraction,
            samples_per_ray: t.map_or(f64::NAN, |t| t.samples_per_ray),
            edge_ms: r.tracking.edge_ms,
            mask_ms: mask.ms,
            segment_ms: mask.segment_ms,
            seen_ms: mask.seen_ms,
            keyframe_mask_ms: mask.keyframe_mask_ms,
            segmented: mask.parts.network.is_some(),
            flowed: mask.parts.flow.is_some(),
            pose: r.world_from_cam.to_tum(),
            edge_pose: e.map(|e| e.world_from_cam.to_tum()),
            align: r.tracking.align,
            latency_ms,
        }
    }

    fn json(&self) -> Value {
        json!({
            "frame": self.index,
            "timestamp_s": self.timestamp_s,
            "keyframe": self.keyframe,
            "tracking_ms": num(self.tracking_ms),
            "latency_ms": num(self.latency_ms),
            "edge_ms": num(self.edge_ms),
            "mask_ms": num(self.mask_ms),
            "segment_ms": num(self.segment_ms),
            "seen_ms": num(self.seen_ms),
            "keyframe_mask_ms": num(self.keyframe_mask_ms),
            "mapping_ms": num(self.mapping_ms),
            "tracking_iterations": self.tracking_iterations,
            "tracking_best_iteration": self.tracking_best_iteration,
            "tracking_loss": num(self.tracking_loss),
            "tracking_start_loss": num(self.tracking_start_terms.map_or(f64::NAN, |l| l.total)),
            "tracking_start_terms": self.tracking_start_terms.map_or(Value::Null, |l| json!({
                "rgb": num(l.rgb),
                "depth": num(l.depth),
                "free_space": num(l.free_space),
                "sdf_middle": num(l.sdf_middle),
                "sdf_tail": num(l.sdf_tail),
            })),
            "tracking_start_outliers": self.tracking_start_outliers,
            "tracking_start_no_surface": self.tracking_start_no_surface,
            "tracking_valid_rays": self.tracking_valid_rays,
            "tracking_moved_cm": num(self.tracking_moved.0 * 100.0),
            "tracking_moved_deg": num(self.tracking_moved.1.to_degrees()),
            "edge_loss": num(self.edge_loss),
            "edge_start_loss": num(self.edge_start_loss),
            "edge_points_used": self.edge_points_used,
            "mapping_loss": num(self.mapping_loss),
            "mapping_samples": self.mapping_samples,
            "mapping_colour_samples": self.mapping_colour_samples,
            "rejected_iterations": self.rejected_iterations,
            "no_depth": self.no_depth,
            "tracking_failed": self.tracking_failed,
            "rays_outside_box": num(self.rays_outside_box),
            "moving_fraction": num(self.moving_fraction),
            "vetoed_fraction": num(self.vetoed_fraction),
            "tracking_samples_per_ray": num(self.samples_per_ray),
            "pose": self.pose.map(num),
            "edge_pose": self.edge_pose.map_or(Value::Null, |p| json!(p.map(num))),
            "align": self.align.as_ref().map_or(Value::Null, align_json),
        })
    }
}

/// The alignment's outcome on a frame, for timing.json.
fn align_json(s: &rodyn_slam::align::AlignOutcome) -> Value {
    json!({
        "pose": s.world_from_cam.to_tum().map(num),
        "points": s.points,
        "start_inliers": s.start_inliers,
        "inliers": s.inliers,
        "start_cost": num(s.start_cost),
        "cost": num(s.cost),
        "rms": num(s.rms),
        "steps": s.steps,
        "accepted": s.accepted,
        "min_eigenvalue": num(s.min_eigenvalue),
    })
}

/// The outputs of a run being written.
pub struct RunOutputs {
    dir: PathBuf,
    timings: Vec<FrameTiming>,
    /// A resumed run: the timing.json entries of the frames before the resume.
    prior: Vec<Value>,
}

/// A number for JSON: null where it is not finite (NaN marks a figure that does not apply).
fn num(v: f64) -> Value {
    if v.is_finite() {
        json!(v)
    } else {
        Value::Null
    }
}

fn write_text(path: &Path, text: &str) -> Result<()> {
    write_atomic(path, |w| w.write_all(text.as_bytes())).with_context(|| format!("writing {}", path.display()))
}

impl RunOutputs {
    /// Starts the outputs in `dir`: writes the resolved configuration.
    pub fn new(dir: &Path, cfg: &SlamConfig, preset: Preset, fast: bool) -> Result<Self> {
        let header = format!(
            "# Resolved configuration of a rodyn run ({} preset{}). `rodyn run SEQ --config this-file` repeats it.\n",
            preset.name(),
            if fast { " + fast profile" } else { "" }
        );
        write_text(&dir.join("config.toml"), &(header + &cfg.to_toml()?))?;
        Ok(Self { dir: dir.to_path_buf(), timings: Vec::new(), prior: Vec::new() })
    }

    /// The outputs of the run in `dir`, resumed after its first `frames` frames: their
    /// timing.json entries are kept, the rest (frames after the state was saved) dropped.
    pub fn resume(dir: &Path, frames: usize) -> Result<Self> {
        let path = dir.join("timing.json");
        let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
        let v: Value = serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
        let mut prior = v["frames"].as_array().cloned().unwrap_or_default();
        if prior.len() < frames {
            anyhow::bail!("{} has {} frames; the run's state has {frames}", path.display(), prior.len());
        }
        // Frames processed after the state was saved are processed again.
        prior.truncate(frames);
        Ok(Self { dir: dir.to_path_buf(), timings: Vec::new(), prior })
    }

    /// Frames recorded, with those before a resume.
    pub fn frames(&self) -> usize {
        self.prior.len() + self.timings.len()
    }

    /// Frame `k`'s timing.json entry.
    fn frame_json(&self, k: usize) -> Option<Value> {
        self.prior.get(k).cloned().or_else(|| self.timings.get(k - self.prior.len().min(k)).map(FrameTiming::json))
    }

    /// OUT/state/: every stage's state ([`Slam::save_state`]), for `rodyn run --resume`;
    /// written into state.partial, which then replaces state (moved aside to state.old first,
    /// so a kill at any point leaves a whole state in one of them).
    pub fn write_state(&self, slam: &Slam) -> Result<()> {
        let (dir, new, old) = (self.dir.join("state"), self.dir.join("state.partial"), self.dir.join("state.old"));
        // A kill between the two renames of a save left the last whole state in state.old.
        if !dir.exists() && old.join("slam.bin").is_file() {
            std::fs::rename(&old, &dir).with_context(|| format!("moving {} back", old.display()))?;
        }
        for d in [&new, &old] {
            if d.exists() {
                std::fs::remove_dir_all(d).with_context(|| format!("removing {}", d.display()))?;
            }
        }
        slam.save_state(&new).with_context(|| format!("writing the run's state in {}", new.display()))?;
        if dir.exists() {
            std::fs::rename(&dir, &old).with_context(|| format!("moving {} aside", dir.display()))?;
        }
        std::fs::rename(&new, &dir).with_context(|| format!("moving {} into place", new.display()))?;
        std::fs::remove_dir_all(&old)
            .or_else(|e| if old.exists() { Err(e) } else { Ok(()) })
            .with_context(|| format!("removing {}", old.display()))
    }

    /// OUT/run.json: what was run (the sequence, preset, profile, frames, the rodyn version),
    /// for reports and for the record.
    pub fn write_run_info(&self, info: &Value) -> Result<()> {
        write_text(&self.dir.join("run.json"), &(serde_json::to_string_pretty(info)? + "\n"))
    }

    /// Adds a frame's timing.
    pub fn record(&mut self, t: FrameTiming) {
        self.timings.push(t);
    }

    /// OUT/masks/NAME.png for the frame whose colour image is `rgb_path`: 255 = moving.
    pub fn write_mask(&self, rgb_path: &Path, mask: &rodyn_vision::Mask) -> Result<()> {
        let img = rodyn_geom::Image::from_fn(mask.width(), mask.height(), |x, y| if mask[(x, y)] { 255u8 } else { 0 });
        self.write_frame_png(&self.dir.join("masks"), rgb_path, &img)
    }

    /// OUT/mask_parts/PART/NAME.png for each part the frame has (`rodyn run --mask-parts`):
    /// 255 where the part joined the motion mask, 170 where the map check removed it, 85 where
    /// the depth trim or the speck filter did. `to_input` scales a processed-image mask to
    /// the input frames' size.
    pub fn write_mask_parts(
        &self,
        rgb_path: &Path,
        parts: &rodyn_slam::MaskParts,
        to_input: impl Fn(&rodyn_vision::Mask) -> rodyn_vision::Mask,
    ) -> Result<()> {
        for (name, part) in parts.named() {
            let Some(part) = part else { continue };
            let (raw, trimmed, kept) = (to_input(&part.raw), to_input(&part.trimmed), to_input(&part.kept));
            let img = rodyn_geom::Image::from_fn(raw.width(), raw.height(), |x, y| {
                if kept[(x, y)] {
                    PART_KEPT
                } else if trimmed[(x, y)] {
                    PART_VETOED
                } else if raw[(x, y)] {
                    PART_TRIMMED
                } else {
                    0
                }
            });
            self.write_frame_png(&self.dir.join("mask_parts").join(name), rgb_path, &img)?;
        }
        Ok(())
    }

    /// DIR/NAME.png, NAME the stem of the colour image `rgb_path` (stems may hold dots:
    /// 1305031229.528748).
    fn write_frame_png(&self, dir: &Path, rgb_path: &Path, img: &rodyn_geom::Image<u8>) -> Result<()> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let name = format!("{}.png", rgb_path.file_stem().unwrap_or_default().to_string_lossy());
        let path = dir.join(name);
        rodyn_io::image_io::write_gray8_png(&path, img).with_context(|| format!("writing {}", path.display()))
    }

    /// OUT/trajectory.txt (TUM format: what evo reads).
    pub fn write_trajectory(&self, poses: &[StampedPose]) -> Result<()> {
        let path = self.dir.join("trajectory.txt");
        Trajectory::new(poses.to_vec()).write_tum(&path).with_context(|| format!("writing {}", path.display()))
    }

    /// OUT/timing.json: one object per frame.
    pub fn write_timing(&self) -> Result<()> {
        let frames: Vec<Value> = self.prior.iter().cloned().chain(self.timings.iter().map(FrameTiming::json)).collect();
        let text = serde_json::to_string_pretty(&json!({ "frames": frames }))?;
        write_text(&self.dir.join("timing.json"), &(text + "\n"))
    }

    /// OUT/map/: the field (field.rfld) and map.toml (version, processed camera, keyframes).
    pub fn write_map(&self, slam: &Slam) -> Result<()> {
        let Some(field) = slam.field() else { return Ok(()) };
        // Both files are written into map.partial, which then replaces map (the old one moved
        // aside first): a crash leaves a whole map, old or new, never the field of one beside
        // the map.toml of the other.
        let (dir, new, old) = (self.dir.join("map"), self.dir.join("map.partial"), self.dir.join("map.old"));
        for d in [&new, &old] {
            if d.exists() {
                std::fs::remove_dir_all(d).with_context(|| format!("removing {}", d.display()))?;
            }
        }
        std::fs::create_dir_all(&new).with_context(|| format!("creating {}", new.display()))?;
        field.save(&new.join("field.rfld")).with_context(|| format!("writing the map in {}", new.display()))?;
        write_text(&new.join("map.toml"), &crate::map_file::map_toml(slam))?;
        if dir.exists() {
            std::fs::rename(&dir, &old).with_context(|| format!("moving {} aside", dir.display()))?;
        }
        std::fs::rename(&new, &dir).with_context(|| format!("moving {} to {}", new.display(), dir.display()))?;
        if old.exists() {
            std::fs::remove_dir_all(&old).with_context(|| format!("removing {}", old.display()))?;
        }
        Ok(())
    }

    /// OUT/mesh.ply from the map and its preview OUT/mesh_preview.png.
    pub fn write_mesh(&self, slam: &mut Slam) -> Result<rodyn_io::PlyMesh> {
        let mesh = crate::map_file::write_slam_mesh(slam, &self.dir.join("mesh.ply"))?;
        if let Some(first) = slam.keyframes().keyframes().first() {
            crate::mesh_preview::write_mesh_preview(&mesh, &first.world_from_cam, &self.dir.join("mesh_preview.png"))?;
        }
        Ok(mesh)
    }

    /// OUT/metrics.json: ATE against `gt`, the reconstruction metrics if given, the run's speed.
    pub fn write_metrics(
        &self,
        gt: &Trajectory,
        est: &[StampedPose],
        wall_s: f64,
        recon: Option<&rodyn_eval::ReconResult>,
        masks: Option<&crate::mask_score::MaskScore>,
    ) -> Result<Value> {
        let est = Trajectory::new(est.to_vec());
        let opts = AteOptions::default();
        let r = ate(gt, &est, &opts).context("ATE of the run")?;
        // Frame-to-frame jitter, which the ATE hides: RPE at one frame, and the path's length
        // against the true one (null with fewer than two associated frames).
        let rel = rpe(gt, &est, 1, opts.max_time_diff_s).ok();
        let path_ratio = path_length(&r.est_positions_aligned) / path_length(&r.gt_positions);
        // After frame 0 (a resumed run: the frames it processed itself).
        let later: Vec<&FrameTiming> = self.timings.iter().skip(usize::from(self.prior.is_empty())).collect();
        let mean = |f: &dyn Fn(&FrameTiming) -> f64| {
            if later.is_empty() {
                0.0
            } else {
                later.iter().map(|t| f(t)).sum::<f64>() / later.len() as f64
            }
        };
        // Medians of the speed figures over the frames after the first, as the means (NaN,
        // written as null, where no frame has one).
        let median = |keep: &dyn Fn(&FrameTiming) -> bool, f: &dyn Fn(&FrameTiming) -> f64| {
            let mut v: Vec<f64> = later.iter().filter(|t| keep(t)).map(|t| f(t)).collect();
            v.sort_by(f64::total_cmp);
            match v.len() {
                0 => f64::NAN,
                n if n % 2 == 1 => v[n / 2],
                n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
            }
        };
        let first = self.frame_json(0);
        let first_ms = |k: &str| first.as_ref().and_then(|f| f[k].as_f64()).unwrap_or(0.0);
        let first_s = (first_ms("tracking_ms") + first_ms("mapping_ms")) / 1e3;
        let m = json!({
            "ate_rmse_m": r.stats.rmse,
            "ate_mean_m": r.stats.mean,
            "ate_median_m": r.stats.median,
            "ate_std_m": r.stats.std,
            "ate_max_m": r.stats.max,
            "pairs": r.stats.count,
            "rpe_trans_m": num(rel.as_ref().map_or(f64::NAN, |e| e.translation.rmse)),
            "rpe_rot_deg": num(rel.as_ref().map_or(f64::NAN, |e| e.rotation_deg.rmse)),
            "path_length_ratio": num(path_ratio),
            "frames": self.frames(),
            "seconds_per_frame": mean(&|t| (t.tracking_ms + t.mapping_ms + t.mask_ms) / 1e3),
            "tracking_ms_mean": mean(&|t| t.tracking_ms),
            // Frame in to pose out, after frame 0.
            "latency_ms_median": num(median(&|_| true, &|t| t.latency_ms)),
            "edge_ms_mean": mean(&|t| t.edge_ms),
            "mask_ms_mean": mean(&|t| t.mask_ms),
            "mapping_ms_mean": mean(&|t| t.mapping_ms),
            "edge_ms_median_non_keyframes": num(median(&|t| !t.keyframe && t.edge_pose.is_some(), &|t| t.edge_ms)),
            "keyframe_mask_ms_median": num(median(&|t| t.flowed, &|t| t.keyframe_mask_ms)),
            "segment_ms_median": num(median(&|t| t.segmented, &|t| t.segment_ms)),
            "first_frame_s": first_s,
            // Field evaluations of frame 0's mapping: its cost, free of the machine's load.
            "first_frame_samples": first.as_ref().and_then(|f| f["mapping_samples"].as_u64()).unwrap_or(0),
            "resumed_at_frame": (!self.prior.is_empty()).then_some(self.prior.len()),
            "wall_s": wall_s,
            "peak_rss_mb": peak_rss_mb(),
            "frames_without_depth": self.timings.iter().filter(|t| t.no_depth).count()
                + self.prior.iter().filter(|f| f["no_depth"] == true).count(),
            "frames_tracking_failed": self.timings.iter().filter(|t| t.tracking_failed.is_some()).count()
                + self.prior.iter().filter(|f| f["tracking_failed"].is_string()).count(),
            "rejected_iterations": self.timings.iter().map(|t| t.rejected_iterations).sum::<usize>()
                + self.prior.iter().filter_map(|f| f["rejected_iterations"].as_u64()).sum::<u64>() as usize,
        });
        let mut m = m;
        if let Some(r) = recon {
            for (k, v) in [
                ("recon_accuracy_cm", r.accuracy_cm),
                ("recon_completion_cm", r.completion_cm),
                ("recon_completion_ratio_pct", r.completion_ratio_pct),
                ("recon_precision_pct", r.precision_pct),
                ("recon_recall_pct", r.recall_pct),
                ("recon_f_score_pct", r.f_score_pct),
            ] {
                m[k] = json!(v);
            }
        }
        if let Some(s) = masks {
            m["mask_iou_mean"] = json!(s.iou_mean);
            m["mask_iou_min"] = json!(s.iou_min);
            m["mask_iou_frames"] = json!(s.frames);
            m["mask_precision_mean"] = json!(s.precision_mean);
            m["mask_recall_mean"] = json!(s.recall_mean);
        }
        write_text(&self.dir.join("metrics.json"), &(serde_json::to_string_pretty(&m)? + "\n"))?;
        Ok(m)
    }
}

/// Accuracy, completion and ratio (BONN protocol, rodyn-eval) of the run's mesh `mesh` (world of
/// the run) against the ground-truth mesh at `gt_path`: the estimate moved into the ground
/// truth's frame by `gt_from_world`, both culled to what the ground-truth poses `views` (with
/// `camera`) saw, occlusion included.
pub fn recon_metrics(
    mesh: &rodyn_io::PlyMesh,
    gt_from_world: &rodyn_geom::Se3,
    gt_path: &Path,
    camera: &rodyn_geom::PinholeCamera,
    views: &[StampedPose],
) -> Result<rodyn_eval::ReconResult> {
    let gt = rodyn_io::PlyMesh::read(gt_path)?;
    let moved = rodyn_io::PlyMesh {
        vertices: mesh
            .vertices
            .iter()
            .map(|v| {
                let p = gt_from_world.transform_point(&rodyn_geom::Vec3::new(v[0] as f64, v[1] as f64, v[2] as f64));
                [p.x as f32, p.y as f32, p.z as f32]
            })
            .collect(),
        normals: Vec::new(),
        colors: Vec::new(),
        faces: mesh.faces.clone(),
    };
    let trajectory = Trajectory::new(views.to_vec());
    let views = rodyn_eval::Views { camera, trajectory: &trajectory };
    let options = rodyn_eval::ReconOptions {
        cull: Some(rodyn_eval::CullOptions { cull_ground_truth: true, ..Default::default() }),
        ..Default::default()
    };
    rodyn_eval::reconstruction_metrics(&moved, &gt, Some(&views), &options).context("reconstruction metrics")
}

/// The metrics as a few lines of text.
pub fn metrics_text(m: &Value) -> String {
    let f = |k: &str| m[k].as_f64().unwrap_or(f64::NAN);
    let recon = if m["recon_accuracy_cm"].is_number() {
        format!(
            "\nmesh: accuracy {:.2} cm, completion {:.2} cm, completion ratio {:.1}% (< 5 cm), F-score {:.1}%",
            f("recon_accuracy_cm"),
            f("recon_completion_cm"),
            f("recon_completion_ratio_pct"),
            f("recon_f_score_pct")
        )
    } else {
        String::new()
    };
    let masks = if m["mask_iou_mean"].is_number() {
        format!(
            "\nmotion masks: IoU {:.3} (mean over {} frames with >= 1% moving; min {:.3})",
            f("mask_iou_mean"),
            m["mask_iou_frames"],
            f("mask_iou_min")
        )
    } else {
        String::new()
    };
    format!(
        "ATE RMSE {:.2} cm (mean {:.2}, median {:.2}, max {:.2} cm; {} pairs)\nRPE {:.2} mm, {:.3} deg per frame; path {:.2}x the true length\n{:.3} s per frame after frame 0 (tracking {:.0} ms, mapping {:.0} ms), frame 0 {:.1} s, peak memory {:.0} MB{recon}{masks}",
        100.0 * f("ate_rmse_m"),
        100.0 * f("ate_mean_m"),
        100.0 * f("ate_median_m"),
        100.0 * f("ate_max_m"),
        m["pairs"],
        1000.0 * f("rpe_trans_m"),
        f("rpe_rot_deg"),
        f("path_length_ratio"),
        f("seconds_per_frame"),
        f("tracking_ms_mean"),
        f("mapping_ms_mean"),
        f("first_frame_s"),
        f("peak_rss_mb"),
    )
}

/// Peak resident memory of this process, MB (Linux; 0 elsewhere).
fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<f64>().ok())
        })
        .map_or(0.0, |kb| kb / 1024.0)
}

/// Length of a polyline, metres.
fn path_length(points: &[rodyn_geom::Vec3]) -> f64 {
    points.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
}
