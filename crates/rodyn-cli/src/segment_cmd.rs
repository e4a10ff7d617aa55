//! `rodyn segment IMG --out MASK.png [--model ...]`: person segmentation of one colour image, or
//! of every PNG/JPEG in a folder (masks under the same file names, ready for `rodyn run
//! --masks`). Masks are 8-bit PNGs, 255 = person (moving), 0 = background.

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use rodyn_geom::Image;
use rodyn_vision::{ChannelOrder, OnnxModel, ScoreKind, SegModel, SegmentConfig, Segmenter};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Score kinds on the command line.
#[derive(ValueEnum, Clone, Copy, Debug)]
pub enum ScoresArg {
    /// Unnormalised scores (sigmoid for one channel, softmax across several).
    Logits,
    /// Probabilities already.
    Probability,
}

/// Arguments of `rodyn segment`.
#[derive(Args, Debug)]
pub struct SegmentArgs {
    /// Colour image (PNG or JPEG), or a folder of them.
    pub input: PathBuf,
    /// Output mask PNG (for a folder input: a folder, created, masks named as the images).
    #[arg(long)]
    pub out: PathBuf,
    /// Network: `selfie_general` (default, built in), `selfie_landscape` (built in), or an
    /// ONNX file with one input [1, 3, H, W] and per-pixel class scores [1, C, h, w].
    #[arg(long, default_value = "selfie_general")]
    pub model: String,
    /// ONNX models: output channels of the movable classes, comma separated (e.g. 15 for
    /// person in Pascal VOC).
    #[arg(long, value_delimiter = ',', default_value = "0")]
    pub classes: Vec<usize>,
    /// ONNX models: what the output channels hold.
    #[arg(long, value_enum, default_value_t = ScoresArg::Logits)]
    pub scores: ScoresArg,
    /// ONNX models: per-channel mean subtracted from pixels scaled to [0, 1] (r,g,b).
    #[arg(long, value_delimiter = ',', num_args = 3, default_values_t = [0.0f32, 0.0, 0.0])]
    pub mean: Vec<f32>,
    /// ONNX models: per-channel standard deviation dividing after the mean (r,g,b).
    #[arg(long, value_delimiter = ',', num_args = 3, default_values_t = [1.0f32, 1.0, 1.0])]
    pub std: Vec<f32>,
    /// ONNX models: the network takes BGR input.
    #[arg(long)]
    pub bgr: bool,
    /// Probability above which a pixel is a person.
    #[arg(long, default_value_t = 0.5)]
    pub threshold: f32,
    /// Also write the probability map as a 16-bit PNG (value * 65535); a folder for a folder input.
    #[arg(long)]
    pub probability: Option<PathBuf>,
}

fn three(v: &[f32], what: &str) -> Result<[f32; 3]> {
    match v {
        [a, b, c] => Ok([*a, *b, *c]),
        _ => bail!("--{what}: three comma-separated values expected, got {}", v.len()),
    }
}

fn config(args: &SegmentArgs) -> Result<SegmentConfig> {
    let model = match args.model.as_str() {
        "selfie_general" => SegModel::SelfieGeneral,
        "selfie_landscape" => SegModel::SelfieLandscape,
        path => {
            if !path.ends_with(".onnx") {
                bail!("--model {path}: expected selfie_general, selfie_landscape or an .onnx file");
            }
            SegModel::Onnx(OnnxModel {
                path: PathBuf::from(path),
                mean: three(&args.mean, "mean")?,
                std: three(&args.std, "std")?,
                channel_order: if args.bgr { ChannelOrder::Bgr } else { ChannelOrder::Rgb },
                scores: match args.scores {
                    ScoresArg::Logits => ScoreKind::Logits,
                    ScoresArg::Probability => ScoreKind::Probability,
                },
                dynamic_classes: args.classes.clone(),
            })
        }
    };
    Ok(SegmentConfig { model, threshold: args.threshold })
}

fn is_image(p: &Path) -> bool {
    matches!(
        p.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref(),
        Some("png" | "jpg" | "jpeg")
    )
}

/// Segments one image; returns (compute ms, person fraction).
fn segment_one(seg: &Segmenter, input: &Path, out: &Path, prob_out: Option<&Path>) -> Result<(f64, f64)> {
    let img = rodyn_io::image_io::read_rgb(input).with_context(|| format!("reading {}", input.display()))?;
    let start = Instant::now();
    let prob = seg.probability(&img).with_context(|| format!("segmenting {}", input.display()))?;
    let ms = start.elapsed().as_secs_f64() * 1e3;
    let t = seg.threshold();
    let (w, h) = (prob.width(), prob.height());
    let mask = Image::from_vec(w, h, prob.data().iter().map(|&p| if p > t { 255u8 } else { 0 }).collect())?;
    let person = mask.data().iter().filter(|&&m| m != 0).count() as f64 / (w * h).max(1) as f64;
    rodyn_io::image_io::write_gray8_png(out, &mask).with_context(|| format!("writing {}", out.display()))?;
    if let Some(p) = prob_out {
        let p16 =
            Image::from_vec(w, h, prob.data().iter().map(|&v| (v.clamp(0.0, 1.0) * 65535.0).round() as u16).collect())?;
        rodyn_io::image_io::write_gray16_png(p, &p16).with_context(|| format!("writing {}", p.display()))?;
    }
    Ok((ms, person))
}

/// `p` made absolute through its nearest existing ancestor (links resolved), for comparing
/// paths that may not exist yet.
fn resolved(p: &Path) -> PathBuf {
    let mut rest = Vec::new();
    let mut head = p.to_path_buf();
    loop {
        if let Ok(c) = std::fs::canonicalize(&head) {
            // The parts that do not exist yet, `.` and `..` resolved by hand.
            return rest.iter().rev().fold(c, |mut acc: PathBuf, part: &std::ffi::OsString| {
                match part.to_str() {
                    Some(".") => {}
                    Some("..") => {
                        acc.pop();
                    }
                    _ => acc.push(part),
                }
                acc
            });
        }
        match (head.file_name().map(|n| n.to_owned()), head.parent()) {
            (Some(name), Some(parent)) => {
                rest.push(name);
                head = if parent.as_os_str().is_empty() { PathBuf::from(".") } else { parent.to_path_buf() };
            }
            _ => return p.to_path_buf(),
        }
    }
}

/// Refuses outputs that would overwrite the input: the input file itself, or (for a folder) a
/// folder that is the input or inside it.
fn check_outputs(args: &SegmentArgs) -> Result<()> {
    let input = resolved(&args.input);
    let outs = std::iter::once(("--out", &args.out)).chain(args.probability.iter().map(|p| ("--probability", p)));
    for (flag, out) in outs {
        let o = resolved(out);
        if args.input.is_dir() && o.starts_with(&input) {
            bail!(
                "{flag} {}: inside the input folder {}; the masks would overwrite or mix with its images (choose another folder)",
                out.display(),
                args.input.display()
            );
        }
        if o == input {
            bail!("{flag} {}: is the input image; choose another file", out.display());
        }
    }
    if args.probability.as_ref().is_some_and(|p| resolved(p) == resolved(&args.out)) {
        bail!("--probability {}: the same as --out", args.out.display());
    }
    Ok(())
}

/// Runs `rodyn segment`.
pub fn run(args: &SegmentArgs) -> Result<()> {
    check_outputs(args)?;
    let seg = Segmenter::new(&config(args)?).context("loading the segmentation model")?;
    let (nw, nh) = seg.input_size();
    if args.input.is_dir() {
        let mut files: Vec<PathBuf> = std::fs::read_dir(&args.input)
            .with_context(|| format!("listing {}", args.input.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| is_image(p))
            .collect();
        files.sort();
        if files.is_empty() {
            bail!("{}: no PNG or JPEG images", args.input.display());
        }
        // Masks are named as the images with .png: two images of one stem would share a mask.
        let mut stems = std::collections::BTreeMap::new();
        for f in &files {
            let stem = f.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
            if let Some(other) = stems.insert(stem.clone(), f) {
                bail!(
                    "{}: {} and {} would both give the mask {stem}.png; rename one",
                    args.input.display(),
                    other.display(),
                    f.display()
                );
            }
        }
        std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
        if let Some(p) = &args.probability {
            std::fs::create_dir_all(p).with_context(|| format!("creating {}", p.display()))?;
        }
        let mut times = Vec::new();
        for f in &files {
            let Some(name) = f.file_name() else { continue };
            let out = args.out.join(name).with_extension("png");
            let prob = args.probability.as_ref().map(|p| p.join(name).with_extension("png"));
            let (ms, _) = segment_one(&seg, f, &out, prob.as_deref())?;
            times.push(ms);
        }
        times.sort_by(f64::total_cmp);
        println!(
            "segmented {} images with {} ({nw}x{nh}): {:.1} ms per image (median) -> {}",
            files.len(),
            seg.model_name(),
            times[times.len() / 2],
            args.out.display()
        );
    } else {
        let (ms, person) = segment_one(&seg, &args.input, &args.out, args.probability.as_deref())?;
        println!(
            "{}: {:.1}% person ({} {nw}x{nh}, {ms:.1} ms) -> {}",
            args.input.display(),
            person * 100.0,
            seg.model_name(),
            args.out.display()
        );
    }
    Ok(())
}
