//! `rodyn eval masks --est DIR --gt DIR`: motion-mask quality per frame (intersection over
//! union of the moving pixels), over the frames where the ground truth's moving objects cover at
//! least `--min-cover` of the image (issue 10's protocol: 1%).

use anyhow::{bail, Context, Result};
use clap::Args;
use std::path::{Path, PathBuf};

/// Arguments of `rodyn eval masks`.
#[derive(Args, Debug)]
pub struct MaskArgs {
    /// Estimated masks (e.g. OUT/masks of `rodyn run`): 8-bit PNGs, non-zero = moving.
    #[arg(long)]
    pub est: PathBuf,
    /// Ground-truth masks (e.g. SEQ/gt/masks of `rodyn synth`), matched by file name.
    #[arg(long)]
    pub gt: PathBuf,
    /// Frames whose ground truth marks less than this share of the image as moving are not
    /// scored.
    #[arg(long, default_value_t = 0.01)]
    pub min_cover: f64,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// IoU of two masks (`None` where both are empty).
fn iou(a: &[u8], b: &[u8]) -> Option<f64> {
    let (mut inter, mut union) = (0usize, 0usize);
    for (&x, &y) in a.iter().zip(b) {
        let (x, y) = (x != 0, y != 0);
        inter += usize::from(x && y);
        union += usize::from(x || y);
    }
    (union > 0).then(|| inter as f64 / union as f64)
}

/// The PNG file names in `dir`, sorted.
pub fn png_names(dir: &Path) -> Result<Vec<String>> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".png"))
        .collect();
    names.sort();
    Ok(names)
}

/// IoU of estimated masks against the ground truth, matched by file name.
#[derive(Debug, Clone, PartialEq)]
pub struct MaskScore {
    pub iou_mean: f64,
    pub iou_min: f64,
    /// Frames scored.
    pub frames: usize,
    /// Frames whose ground truth covers less than the minimum.
    pub skipped: usize,
    /// Estimated masks without a ground-truth mask of the same name.
    pub missing: usize,
}

/// Scores the PNG masks of `est` against those of `gt` over the frames where the ground truth
/// covers at least `min_cover` of the image.
pub fn score(est_dir: &Path, gt_dir: &Path, min_cover: f64) -> Result<MaskScore> {
    if !(min_cover.is_finite() && (0.0..=1.0).contains(&min_cover)) {
        bail!("--min-cover {min_cover}: must be a share in [0, 1]");
    }
    let names = png_names(est_dir)?;
    if names.is_empty() {
        bail!("--est {}: no PNG masks", est_dir.display());
    }
    let (mut scores, mut skipped, mut missing) = (Vec::new(), 0usize, 0usize);
    for name in &names {
        let gt_path = gt_dir.join(name);
        if !gt_path.is_file() {
            missing += 1;
            continue;
        }
        let est = rodyn_io::image_io::read_gray8(&est_dir.join(name))?;
        let gt = rodyn_io::image_io::read_gray8(&gt_path)?;
        if (est.width(), est.height()) != (gt.width(), gt.height()) {
            bail!("{name}: estimate is {}x{}, ground truth {}x{}", est.width(), est.height(), gt.width(), gt.height());
        }
        let cover = gt.data().iter().filter(|&&v| v != 0).count() as f64 / gt.data().len() as f64;
        if cover < min_cover {
            skipped += 1;
            continue;
        }
        scores.push(iou(est.data(), gt.data()).unwrap_or(1.0));
    }
    if scores.is_empty() {
        bail!("no frame to score: {} masks, {missing} without ground truth, {skipped} below --min-cover", names.len());
    }
    let iou_mean = scores.iter().sum::<f64>() / scores.len() as f64;
    let iou_min = scores.iter().copied().fold(f64::INFINITY, f64::min);
    Ok(MaskScore { iou_mean, iou_min, frames: scores.len(), skipped, missing })
}

pub fn run(args: &MaskArgs) -> Result<()> {
    let MaskScore { iou_mean: mean, iou_min: min, frames, skipped, missing } =
        score(&args.est, &args.gt, args.min_cover)?;
    if args.json {
        println!(
            "{}",
            serde_json::json!({ "iou_mean": mean, "iou_min": min, "frames": frames, "skipped": skipped, "missing": missing })
        );
    } else {
        println!(
            "mask IoU mean {mean:.3}, min {min:.3} over {} frames ({skipped} with < {:.1}% moving, {missing} without ground truth)",
            frames,
            100.0 * args.min_cover
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iou_of_masks() {
        assert_eq!(iou(&[0, 1, 1, 0], &[0, 1, 0, 0]), Some(0.5));
        assert_eq!(iou(&[0, 0], &[0, 0]), None);
        assert_eq!(iou(&[255, 3], &[1, 1]), Some(1.0));
    }
}
