//! `rodyn demo`: the whole pipeline on data rodyn makes itself.
//!
//! Renders a small synthetic dynamic sequence (the walking_xyz preset of `rodyn synth` at
//! 320x240: a furnished room, two people walking, a hand-held camera) with its contact sheet,
//! runs SLAM on it (`rodyn run`, fast profile, its own motion masks: the segmentation network,
//! the flow-warp mask and the rest, scored against the ground-truth masks), evaluates the
//! trajectory against the ground truth with a plot (`rodyn eval ate`), and says where the
//! trajectory, the mesh and the plot are.

use crate::eval_cmd::{run_ate, AlignArg, AteArgs, PairArgs};
use crate::info::SequenceArgs;
use crate::run_cmd::{FirstPose, RunArgs};
use anyhow::{bail, Context, Result};
use clap::Args;
use rodyn_slam::SlamConfig;
use rodyn_synth::{generate, Preset, SynthConfig};
use std::path::{Path, PathBuf};

/// Marks a folder as written by `rodyn demo`, so a rerun may overwrite it.
const MARKER: &str = ".rodyn-demo";

#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Output folder (created; must be empty or a previous demo's output).
    #[arg(long, default_value = "rodyn-demo")]
    pub out: PathBuf,
    /// Number of frames (30 Hz).
    #[arg(long, default_value_t = 60)]
    pub frames: usize,
    /// SLAM settings applied on top of the synthetic preset's fast profile (a TOML file, as `rodyn run --config`).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

fn prepare_out(out: &Path) -> Result<()> {
    if out.exists() {
        let mut entries = std::fs::read_dir(out).with_context(|| format!("reading {}", out.display()))?;
        if entries.next().is_some() && !out.join(MARKER).exists() {
            bail!("{} exists and is not empty (and not a previous demo output); choose another --out", out.display());
        }
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    std::fs::write(out.join(MARKER), "written by rodyn demo\n")
        .with_context(|| format!("writing in {}", out.display()))?;
    Ok(())
}

pub fn run(args: &DemoArgs) -> Result<()> {
    if args.frames < 3 {
        bail!("--frames {} is too few: the demo needs at least 3", args.frames);
    }
    let out = &args.out;
    prepare_out(out)?;
    let seq = out.join("walking_xyz");
    let cfg = SynthConfig { frames: args.frames, width: 320, height: 240, ..SynthConfig::new(Preset::WalkingXyz) };
    eprintln!("demo: rendering {} frames of walking_xyz at 320x240 into {}", args.frames, seq.display());
    let summary = generate(&cfg, &seq, true, &mut |done, total| {
        if done.is_multiple_of(30) || done == total {
            eprintln!("demo: {done}/{total} frames rendered");
        }
    })?;
    eprintln!(
        "demo: rendered in {:.1} s; moving people cover {:.1}% of the pixels on average",
        summary.wall_s,
        100.0 * summary.masked_fraction_mean
    );
    let mut slam_cfg = SlamConfig::resolve(rodyn_slam::Preset::Synthetic, true, None)?;
    if let Some(extra) = &args.config {
        let text = std::fs::read_to_string(extra).with_context(|| format!("reading --config {}", extra.display()))?;
        slam_cfg = SlamConfig::overlay(&slam_cfg, &text, &extra.display().to_string())?;
    }
    let config = out.join("demo.toml");
    std::fs::write(&config, slam_cfg.to_toml()?).with_context(|| format!("writing {}", config.display()))?;
    let run_dir = out.join("run");
    eprintln!("\n== rodyn run {} --out {} --fast --eval", seq.display(), run_dir.display());
    crate::run_cmd::run(&RunArgs {
        seq: SequenceArgs {
            seq: seq.clone(),
            camera: None,
            max_time_diff: 0.02,
            depth_scale: None,
            rgb_topic: None,
            depth_topic: None,
        },
        out: run_dir.clone(),
        config: Some(config),
        preset: None,
        fast: true,
        frames: None,
        stride: 1,
        masks: None,
        mask_labels: Vec::new(),
        first_pose: FirstPose::Identity,
        eval: true,
        no_mesh: false,
        force: true,
        threads: None,
        seed: None,
        no_seg: false,
        no_flow: false,
        no_depth_check: false,
        no_edge: false,
        no_seen: false,
        no_mask_output: false,
        mask_parts: false,
        report: true,
        follow: false,
        idle_timeout: None,
        resume: false,
        no_state: true,
        checkpoint_every: 0,
    })?;
    let plot = out.join("ate.png");
    println!("\n== rodyn eval ate --gt groundtruth.txt --est run/trajectory.txt --plot ate.png");
    run_ate(&AteArgs {
        pair: PairArgs {
            gt: seq.join("groundtruth.txt"),
            est: run_dir.join("trajectory.txt"),
            max_time_diff: 0.02,
            json: false,
        },
        align: AlignArg::Se3,
        plot: Some(plot.clone()),
    })?;
    println!("\nsequence: {} (contact sheet preview.png; ground truth in gt/)", seq.display());
    println!("trajectory: {} (TUM format)", run_dir.join("trajectory.txt").display());
    println!("mesh: {} (PLY: MeshLab, Open3D, Blender)", run_dir.join("mesh.ply").display());
    println!("ATE plot: {}", plot.display());
    println!("report: {} (open it in a browser)", run_dir.join("report.html").display());
    Ok(())
}
