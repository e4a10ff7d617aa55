//! `rodyn eval masks --est DIR --gt DIR`: motion-mask quality per frame (intersection over
//! union of the moving pixels), over the frames where the ground truth's moving objects cover at
//! least `--min-cover` of the image (issue 10's protocol: 1%), with precision and recall; with
//! `--parts OUT/mask_parts` (`rodyn run --mask-parts`) also how much of the moving objects each
//! motion-mask part found, as it came, after its depth trim and after the map check.

use anyhow::Result;
use clap::Args;
use rodyn_run::mask_score::{score, score_parts};
use std::path::PathBuf;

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
    /// A run's OUT/mask_parts (`rodyn run --mask-parts`): score each part too.
    #[arg(long)]
    pub parts: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: &MaskArgs) -> Result<()> {
    let s = score(&args.est, &args.gt, args.min_cover)?;
    let parts = match &args.parts {
        Some(dir) => score_parts(dir, &args.gt, args.min_cover)?,
        None => Vec::new(),
    };
    if args.json {
        let parts: Vec<_> = parts
            .iter()
            .map(|p| {
                serde_json::json!({
                    "part": p.part, "frames": p.frames,
                    "recall": { "raw": p.recall[0], "trimmed": p.recall[1], "kept": p.recall[2] },
                    "false_share": { "raw": p.false_share[0], "trimmed": p.false_share[1], "kept": p.false_share[2] },
                })
            })
            .collect();
        let mut v = serde_json::json!({
            "iou_mean": s.iou_mean, "iou_min": s.iou_min, "precision_mean": s.precision_mean,
            "recall_mean": s.recall_mean, "frames": s.frames, "skipped": s.skipped, "missing": s.missing,
        });
        if args.parts.is_some() {
            v["parts"] = serde_json::Value::Array(parts);
        }
        println!("{v}");
    } else {
        println!(
            "mask IoU mean {:.3}, min {:.3}, precision {:.3}, recall {:.3} over {} frames ({} with < {:.1}% moving, {} without ground truth)",
            s.iou_mean,
            s.iou_min,
            s.precision_mean,
            s.recall_mean,
            s.frames,
            s.skipped,
            100.0 * args.min_cover,
            s.missing
        );
        if !parts.is_empty() {
            println!("part      frames  recall: raw  trimmed  kept   not moving (share of image): raw  trimmed  kept");
            for p in &parts {
                println!(
                    "{:<8}  {:>6}  {:>11.3}  {:>7.3}  {:>4.3}   {:>33.3}  {:>7.3}  {:>4.3}",
                    p.part,
                    p.frames,
                    p.recall[0],
                    p.recall[1],
                    p.recall[2],
                    p.false_share[0],
                    p.false_share[1],
                    p.false_share[2]
                );
            }
        }
    }
    Ok(())
}
