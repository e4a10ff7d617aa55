//! `rodyn demo`: runs what rodyn can do today on data it makes itself.
//!
//! Until the SLAM pipeline lands, the demo makes a synthetic dynamic sequence (the walking_xyz
//! preset of `rodyn synth`, at 320x240: a furnished room, two people walking, a hand-held camera),
//! with its contact sheet, describes it with `rodyn info`, and evaluates a drifting estimate
//! (the ground truth with a deterministic random walk added) with `rodyn eval ate`, plot included.

use crate::eval_cmd::{run_ate, AlignArg, AteArgs, PairArgs};
use crate::info::{InfoArgs, SequenceArgs};
use anyhow::{bail, Context, Result};
use clap::Args;
use rodyn_geom::Se3;
use rodyn_io::{StampedPose, Trajectory};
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
    #[arg(long, default_value_t = 90)]
    pub frames: usize,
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
            eprintln!("demo: {done}/{total} frames");
        }
    })?;
    eprintln!(
        "demo: rendered in {:.2} s ({:.1} ms per frame), moving people cover {:.1}% of the pixels on average",
        summary.wall_s,
        summary.render_ms_median + summary.write_ms_median,
        100.0 * summary.masked_fraction_mean
    );
    let gt = Trajectory::read_tum(seq.join("groundtruth.txt"))?;

    // A drifting estimate: random-walk error in the tangent space, plus a rigid offset of the
    // whole world (removed by the alignment).
    let mut rng = rodyn_synth::sensor::SplitMix64::new(7);
    let mut drift = rodyn_geom::Vec6::zeros();
    let offset = Se3::exp(&rodyn_geom::Vec6::new(0.3, -0.1, 0.2, 0.05, 0.4, -0.1));
    let est = Trajectory::new(
        gt.poses
            .iter()
            .map(|p| {
                for k in 0..6 {
                    drift[k] += if k < 3 { 0.002 } else { 0.0005 } * (rng.next_f64() * 2.0 - 1.0);
                }
                StampedPose { timestamp_s: p.timestamp_s, world_from_cam: offset * p.world_from_cam * Se3::exp(&drift) }
            })
            .collect(),
    );
    let est_path = out.join("estimate_drifting.txt");
    est.write_tum(&est_path)?;

    println!("== rodyn info {}", seq.display());
    crate::info::run(&InfoArgs {
        seq: SequenceArgs { seq: seq.clone(), camera: None, max_time_diff: 0.02, depth_scale: None },
        sample_frames: 10,
        json: false,
    })?;
    let plot = out.join("ate.png");
    println!("\n== rodyn eval ate --gt groundtruth.txt --est estimate_drifting.txt --plot ate.png");
    run_ate(&AteArgs {
        pair: PairArgs { gt: seq.join("groundtruth.txt"), est: est_path, max_time_diff: 0.02, json: false },
        align: AlignArg::Se3,
        plot: Some(plot),
    })?;
    println!(
        "\nsequence (with gt/ masks and static mesh, and preview.png) in {}; estimate and plot in {}",
        seq.display(),
        out.display()
    );
    Ok(())
}
