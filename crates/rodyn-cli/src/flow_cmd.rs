//! `rodyn flow A.png B.png --out F.flo [--preset medium]`: DIS optical flow between two colour
//! images (a dev tool; `scripts/flow_compare.py` drives it against OpenCV).

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use rodyn_vision::{dis_flow_gray, rgb_to_gray, DisConfig, DisPreset};
use std::path::PathBuf;
use std::time::Instant;

/// DIS preset names on the command line.
#[derive(ValueEnum, Clone, Copy, Debug)]
pub enum PresetArg {
    /// OpenCV's PRESET_ULTRAFAST parameters.
    Ultrafast,
    /// OpenCV's PRESET_FAST parameters.
    Fast,
    /// OpenCV's PRESET_MEDIUM parameters.
    Medium,
}

impl From<PresetArg> for DisPreset {
    fn from(p: PresetArg) -> Self {
        match p {
            PresetArg::Ultrafast => DisPreset::UltraFast,
            PresetArg::Fast => DisPreset::Fast,
            PresetArg::Medium => DisPreset::Medium,
        }
    }
}

/// Arguments of `rodyn flow`.
#[derive(Args, Debug)]
pub struct FlowArgs {
    /// First image (PNG or JPEG): the flow maps its pixels into the second.
    pub a: PathBuf,
    /// Second image, same size.
    pub b: PathBuf,
    /// Output Middlebury .flo file.
    #[arg(long)]
    pub out: PathBuf,
    /// DIS parameter preset (default fast: the library default, see crates/rodyn-vision/FLOW.md).
    #[arg(long, value_enum, default_value_t = PresetArg::Fast)]
    pub preset: PresetArg,
    /// Compute the flow this many times and report the median time (the file holds the last).
    #[arg(long, default_value_t = 1)]
    pub repeat: usize,
}

/// Runs `rodyn flow`: prints `flow WxH PRESET: MS ms (median of N)`.
pub fn run(args: &FlowArgs) -> Result<()> {
    let a = rodyn_io::image_io::read_rgb(&args.a).with_context(|| format!("reading {}", args.a.display()))?;
    let b = rodyn_io::image_io::read_rgb(&args.b).with_context(|| format!("reading {}", args.b.display()))?;
    let (ga, gb) = (rgb_to_gray(&a), rgb_to_gray(&b));
    let cfg = DisConfig::preset(args.preset.into());
    let mut times = Vec::new();
    let mut flow = None;
    for _ in 0..args.repeat.max(1) {
        let start = Instant::now();
        let f = dis_flow_gray(&ga, &gb, &cfg)
            .with_context(|| format!("flow {} -> {}", args.a.display(), args.b.display()))?;
        times.push(start.elapsed().as_secs_f64() * 1e3);
        flow = Some(f);
    }
    times.sort_by(f64::total_cmp);
    let Some(flow) = flow else { anyhow::bail!("no flow computed") };
    flow.write_flo(&args.out)?;
    println!(
        "flow {}x{} {:?}: {:.2} ms (median of {})",
        flow.width(),
        flow.height(),
        args.preset,
        times[times.len() / 2],
        times.len()
    );
    Ok(())
}
