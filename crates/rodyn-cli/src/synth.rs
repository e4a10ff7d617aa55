//! `rodyn synth`: synthetic dynamic RGB-D sequences with ground truth, or moving objects
//! composited into a real sequence.

use anyhow::{bail, Context, Result};
use clap::Args;
use rodyn_synth::{composite, generate, CompositeConfig, Preset, SensorConfig, SynthConfig, SynthSummary};
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct SynthArgs {
    /// Scene preset: static, walking_xyz, walking_static, walking_halfsphere, walking_rpy,
    /// sitting, balloon, moving_box.
    #[arg(long)]
    pub preset: String,
    /// Output folder (created; must be empty or a previous `rodyn synth` output).
    #[arg(long)]
    pub out: PathBuf,
    /// Seed of the noise, start positions and hand shake.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Number of frames (30 Hz). With --composite: at most this many of the real frames.
    #[arg(long)]
    pub frames: Option<usize>,
    /// Image size WxH (TUM freiburg3 intrinsics are scaled to it).
    #[arg(long, default_value = "640x480")]
    pub size: String,
    /// Insert the preset's moving objects into this real sequence (TUM layout with ground truth)
    /// instead of rendering the synthetic room.
    #[arg(long, value_name = "REAL_SEQ")]
    pub composite: Option<PathBuf>,
    /// Also write preview.png: a contact sheet of six frames (colour | depth | mask).
    #[arg(long)]
    pub preview: bool,
    /// Motion blur: average colour over the shutter time (5 samples per frame).
    #[arg(long)]
    pub motion_blur: bool,
    /// Slow auto-exposure changes.
    #[arg(long)]
    pub exposure: bool,
    /// A perfect sensor: no depth noise, no dropouts, no colour noise (quantisation remains).
    #[arg(long)]
    pub exact: bool,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

fn parse_size(s: &str) -> Result<(usize, usize)> {
    let parse = || -> Option<(usize, usize)> {
        let (w, h) = s.split_once(['x', 'X'])?;
        Some((w.trim().parse().ok()?, h.trim().parse().ok()?))
    };
    parse().with_context(|| format!("--size {s:?}: expected WIDTHxHEIGHT, e.g. 640x480"))
}

fn print_summary(s: &SynthSummary, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(s)?);
        return Ok(());
    }
    println!("preset        {} ({} frames, {}x{})", s.preset, s.frames, s.width, s.height);
    println!(
        "time/frame    render {:.1} ms, write {:.1} ms (median); {:.1} s in all",
        s.render_ms_median, s.write_ms_median, s.wall_s
    );
    println!(
        "masked        {:.1}% of pixels on average, {:.1}% at most",
        100.0 * s.masked_fraction_mean,
        100.0 * s.masked_fraction_max
    );
    for (l, name, f) in &s.objects {
        println!("  label {l:<3} {name:<18} {:.1}%", 100.0 * f);
    }
    println!("valid depth   {:.1}% of pixels", 100.0 * s.valid_depth_fraction);
    if let Some(p) = &s.preview {
        println!("preview       {}", p.display());
    }
    Ok(())
}

pub fn run(args: &SynthArgs) -> Result<()> {
    let summary = make(args)?;
    print_summary(&summary, args.json)
}

/// Writes the sequence `args` describe; returns its summary.
pub fn make(args: &SynthArgs) -> Result<SynthSummary> {
    let Some(preset) = Preset::from_name(&args.preset) else {
        bail!("--preset {:?} is not a preset; choose one of: {}", args.preset, Preset::names());
    };
    let sensor = if args.exact { SensorConfig::exact() } else { SensorConfig::default() };
    let out = &args.out;
    let mut progress = |done: usize, total: usize| {
        if done.is_multiple_of(30) || done == total {
            eprintln!("synth: {done}/{total} frames");
        }
    };
    let summary = if let Some(real) = &args.composite {
        if args.size != "640x480" || args.motion_blur || args.exposure {
            bail!("--size, --motion-blur and --exposure do not apply to --composite (the real sequence sets them)");
        }
        eprintln!("synth: inserting the {} actors into {} -> {}", preset.name(), real.display(), out.display());
        let cfg = CompositeConfig { preset, seed: args.seed, frames: args.frames, sensor };
        composite(real, &cfg, out, args.preview, &mut progress)?
    } else {
        let (width, height) = parse_size(&args.size)?;
        let cfg = SynthConfig {
            frames: args.frames.unwrap_or(300),
            width,
            height,
            seed: args.seed,
            motion_blur_samples: if args.motion_blur { 5 } else { 1 },
            exposure_changes: args.exposure,
            sensor,
            ..SynthConfig::new(preset)
        };
        eprintln!("synth: {} frames of {} at {width}x{height} -> {}", cfg.frames, preset.name(), out.display());
        generate(&cfg, out, args.preview, &mut progress)?
    };
    Ok(summary)
}
