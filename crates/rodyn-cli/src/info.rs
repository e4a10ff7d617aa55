//! `rodyn info SEQ` (also `rodyn check SEQ`): what a user needs to know before a long run.

use anyhow::{Context, Result};
use clap::Args;
use rodyn_io::{CameraConfig, CameraPreset, CameraSource, Sequence, SequenceOptions};
use std::path::{Path, PathBuf};

/// Options naming a sequence and how to read it, shared by the commands that read sequences.
#[derive(Args, Debug, Clone)]
pub struct SequenceArgs {
    /// Sequence folder: the TUM RGB-D layout (rgb.txt, depth.txt, optional groundtruth.txt), a
    /// Replica export (results/, traj.txt), a ScanNet export (color/, depth/, pose/,
    /// intrinsic/) or ICL-NUIM (rgb/, depth/, *.gt.freiburg), recognised by its files; or a ROS 2 bag in MCAP (a `.mcap` file or its
    /// rosbag2 folder), unpacked once into BAG.frames/ beside it.
    pub seq: PathBuf,
    /// Camera: a preset (fr1, fr2, fr3, bonn) or a camera TOML file. Default: camera.toml in the
    /// sequence folder, else a preset named in the folder name.
    #[arg(long)]
    pub camera: Option<String>,
    /// Largest colour-depth and colour-ground-truth time difference, seconds.
    #[arg(long, default_value_t = 0.02)]
    pub max_time_diff: f64,
    /// Depth PNG units per metre (overrides the camera's; TUM/BONN 5000, 7-Scenes 1000).
    #[arg(long)]
    pub depth_scale: Option<f64>,
    /// A bag's colour topic (default: found by type and encoding).
    #[arg(long)]
    pub rgb_topic: Option<String>,
    /// A bag's depth topic (default: found by type and encoding).
    #[arg(long)]
    pub depth_topic: Option<String>,
}

impl SequenceArgs {
    /// Opens the sequence.
    pub fn open(&self) -> Result<Sequence> {
        let camera = match &self.camera {
            None => CameraSource::Auto,
            Some(c) if Path::new(c).is_file() || c.ends_with(".toml") => CameraSource::File(PathBuf::from(c)),
            Some(c) => CameraSource::Preset(CameraPreset::from_name(c)?),
        };
        let topics = rodyn_io::BagTopics { rgb: self.rgb_topic.clone(), depth: self.depth_topic.clone() };
        let options =
            SequenceOptions { max_time_diff_s: self.max_time_diff, camera, depth_scale: self.depth_scale, topics };
        Sequence::open(&self.seq, &options).with_context(|| format!("opening sequence {}", self.seq.display()))
    }
}

/// Arguments of `rodyn info`.
#[derive(Args, Debug)]
pub struct InfoArgs {
    #[command(flatten)]
    pub seq: SequenceArgs,
    /// Frames read to measure depth coverage (evenly spaced; 0 = all).
    #[arg(long, default_value_t = 30)]
    pub sample_frames: usize,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Depth statistics over a sample of frames.
struct DepthCoverage {
    frames_read: usize,
    mean_valid: f64,
    min_valid: f64,
    median_depth_m: f64,
    /// Share of the sampled valid depths per bin of [`HISTOGRAM_EDGES_M`] (the last bin open).
    histogram: Vec<f64>,
}

/// Lower edges of the depth histogram's bins, metres.
const HISTOGRAM_EDGES_M: [f64; 10] = [0.0, 0.2, 0.5, 1.0, 1.5, 2.0, 3.0, 5.0, 10.0, 20.0];
/// A median depth outside this range, metres, says the depth scale is likely wrong (a room seen
/// by an RGB-D camera lies between).
const PLAUSIBLE_MEDIAN_DEPTH_M: (f64, f64) = (0.2, 20.0);
/// A gap between consecutive frames beyond this many median gaps counts as dropped frames.
const DROPPED_GAP_FACTOR: f64 = 1.5;

/// Frames missing from the sequence: (gaps beyond [`DROPPED_GAP_FACTOR`] median gaps, frames
/// they would have held at the median rate).
fn dropped_frames(seq: &Sequence) -> (usize, usize) {
    let median = seq.info().median_frame_gap_s;
    if median <= 0.0 {
        return (0, 0);
    }
    let e = seq.entries();
    let mut gaps = 0;
    let mut missing = 0;
    for w in e.windows(2) {
        let gap = w[1].timestamp_s - w[0].timestamp_s;
        if gap > DROPPED_GAP_FACTOR * median {
            gaps += 1;
            missing += ((gap / median).round() as usize).saturating_sub(1).max(1);
        }
    }
    (gaps, missing)
}

/// What looks wrong about the sequence for a SLAM run, one line each.
fn warnings(seq: &Sequence, cov: &DepthCoverage, dropped: (usize, usize), max_time_diff_s: f64) -> Vec<String> {
    let info = seq.info();
    let scale = seq.camera_config().depth_scale;
    let mut w = Vec::new();
    let (lo, hi) = PLAUSIBLE_MEDIAN_DEPTH_M;
    if cov.median_depth_m > 0.0 && !(lo..=hi).contains(&cov.median_depth_m) {
        w.push(format!(
            "median depth {:.3} m is outside {lo}-{hi} m: the depth scale ({scale} units per metre) is likely wrong \
             (TUM/BONN 5000, RealSense and Azure Kinect millimetres 1000; set it with --depth-scale)",
            cov.median_depth_m
        ));
    }
    if cov.mean_valid < 0.2 {
        w.push(format!("only {:.1}% of depth pixels are valid on average", 100.0 * cov.mean_valid));
    }
    if dropped.0 > 0 {
        w.push(format!(
            "{} gap(s) over {DROPPED_GAP_FACTOR}x the median frame gap: about {} frame(s) dropped",
            dropped.0, dropped.1
        ));
    }
    if info.rgb_without_depth > 0 {
        w.push(format!(
            "{} colour frame(s) have no depth within {max_time_diff_s} s and are skipped",
            info.rgb_without_depth
        ));
    }
    if info.median_frame_gap_s > 0.0 && info.max_rgb_depth_diff_s > 0.5 * info.median_frame_gap_s {
        w.push(format!(
            "colour and depth are up to {:.1} ms apart, over half a frame gap: a moving camera sees them from different poses",
            info.max_rgb_depth_diff_s * 1e3
        ));
    }
    if info.gt_poses > 0 && info.frames_with_gt < info.frames {
        w.push(format!(
            "{} of {} frames have no ground-truth pose within {max_time_diff_s} s (left out of --eval)",
            info.frames - info.frames_with_gt,
            info.frames
        ));
    }
    w
}

fn depth_coverage(seq: &Sequence, sample: usize) -> Result<DepthCoverage> {
    let n = seq.len();
    let k = if sample == 0 { n } else { sample.min(n) };
    let indices: Vec<usize> = (0..k).map(|i| if k == 1 { 0 } else { i * (n - 1) / (k - 1) }).collect();
    let (mut sum, mut min) = (0.0, f64::INFINITY);
    let mut depths: Vec<f32> = Vec::new();
    for &i in &indices {
        let f = seq.frame(i)?;
        let d = f.depth_m.data();
        let valid = d.iter().filter(|&&v| v > 0.0).count() as f64 / d.len() as f64;
        sum += valid;
        min = min.min(valid);
        depths.extend(d.iter().step_by(97).copied().filter(|&v| v > 0.0));
    }
    depths.sort_by(f32::total_cmp);
    let mut histogram = vec![0.0; HISTOGRAM_EDGES_M.len()];
    for &d in &depths {
        let bin = HISTOGRAM_EDGES_M.partition_point(|&e| e <= d as f64).saturating_sub(1);
        histogram[bin] += 1.0 / depths.len() as f64;
    }
    Ok(DepthCoverage {
        frames_read: indices.len(),
        mean_valid: sum / indices.len() as f64,
        min_valid: min,
        median_depth_m: depths.get(depths.len() / 2).copied().unwrap_or(0.0) as f64,
        histogram,
    })
}

pub fn run(args: &InfoArgs) -> Result<()> {
    let seq = args.seq.open()?;
    let info = seq.info().clone();
    let cam = seq.camera();
    let cfg: &CameraConfig = seq.camera_config();
    let cov = depth_coverage(&seq, args.sample_frames)?;
    let fps = if info.median_frame_gap_s > 0.0 { 1.0 / info.median_frame_gap_s } else { 0.0 };
    let dropped = dropped_frames(&seq);
    let warnings = warnings(&seq, &cov, dropped, args.seq.max_time_diff);
    let scale_origin = match args.seq.depth_scale {
        Some(_) => "--depth-scale".to_string(),
        None => format!("the camera: {}", seq.camera_origin()),
    };
    let bins: Vec<String> = HISTOGRAM_EDGES_M
        .iter()
        .enumerate()
        .map(|(k, lo)| match HISTOGRAM_EDGES_M.get(k + 1) {
            Some(hi) => format!("{lo}-{hi} m"),
            None => format!(">= {lo} m"),
        })
        .collect();
    if args.json {
        let j = serde_json::json!({
            "sequence": seq.dir().display().to_string(),
            "layout": seq.layout().name(),
            "frames": info.frames,
            "rgb_listed": info.rgb_listed,
            "depth_listed": info.depth_listed,
            "rgb_without_depth": info.rgb_without_depth,
            "duration_s": info.duration_s,
            "fps": fps,
            "max_frame_gap_s": info.max_frame_gap_s,
            "max_rgb_depth_diff_s": info.max_rgb_depth_diff_s,
            "width": cam.width,
            "height": cam.height,
            "camera": seq.camera_origin(),
            "intrinsics": {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy,
                "k1": cfg.k1, "k2": cfg.k2, "p1": cfg.p1, "p2": cfg.p2, "k3": cfg.k3,
                "depth_scale": cfg.depth_scale},
            "depth_scale_from": scale_origin,
            "depth_histogram": bins.iter().zip(&cov.histogram)
                .map(|(b, s)| serde_json::json!({"bin": b, "share": s})).collect::<Vec<_>>(),
            "dropped_gaps": dropped.0,
            "dropped_frames": dropped.1,
            "warnings": warnings,
            "depth_valid_mean": cov.mean_valid,
            "depth_valid_min": cov.min_valid,
            "depth_median_m": cov.median_depth_m,
            "depth_frames_sampled": cov.frames_read,
            "gt_poses": info.gt_poses,
            "frames_with_gt": info.frames_with_gt,
        });
        println!("{j}");
        return Ok(());
    }
    println!("sequence      {} ({} layout)", seq.dir().display(), seq.layout().name());
    println!(
        "frames        {} associated ({} colour, {} depth listed; {} colour frames without depth within {} s)",
        info.frames, info.rgb_listed, info.depth_listed, info.rgb_without_depth, args.seq.max_time_diff
    );
    println!(
        "duration      {:.3} s, {:.2} fps (median frame gap {:.1} ms)",
        info.duration_s,
        fps,
        info.median_frame_gap_s * 1e3
    );
    println!(
        "gaps          largest frame gap {:.1} ms, largest colour-depth offset {:.1} ms",
        info.max_frame_gap_s * 1e3,
        info.max_rgb_depth_diff_s * 1e3
    );
    println!("resolution    {}x{}", cam.width, cam.height);
    println!("camera        {}", seq.camera_origin());
    println!("intrinsics    fx {} fy {} cx {} cy {}", cam.fx, cam.fy, cam.cx, cam.cy);
    println!("distortion    k1 {} k2 {} p1 {} p2 {} k3 {}", cfg.k1, cfg.k2, cfg.p1, cfg.p2, cfg.k3);
    println!("depth scale   {} units per metre (from {scale_origin})", cfg.depth_scale);
    println!(
        "depth         {:.1}% of pixels valid on average (min {:.1}%), median depth {:.2} m ({} frames sampled)",
        cov.mean_valid * 100.0,
        cov.min_valid * 100.0,
        cov.median_depth_m,
        cov.frames_read
    );
    println!("depth histogram (share of the sampled valid depths)");
    for (b, s) in bins.iter().zip(&cov.histogram).filter(|(_, &s)| s > 0.0) {
        println!("  {b:>10} {:5.1}% {}", 100.0 * s, "#".repeat((s * 50.0).round() as usize));
    }
    println!(
        "dropped       {} gap(s) over {DROPPED_GAP_FACTOR}x the median frame gap, ~{} frame(s)",
        dropped.0, dropped.1
    );
    if info.gt_poses == 0 {
        println!("ground truth  none");
    } else {
        println!(
            "ground truth  {} poses; {} of {} frames ({:.1}%) have a pose within {} s",
            info.gt_poses,
            info.frames_with_gt,
            info.frames,
            100.0 * info.frames_with_gt as f64 / info.frames as f64,
            args.seq.max_time_diff
        );
    }
    for w in &warnings {
        eprintln!("warning: {w}");
    }
    if warnings.is_empty() {
        println!("ok            nothing looks wrong for a run");
    }
    Ok(())
}
