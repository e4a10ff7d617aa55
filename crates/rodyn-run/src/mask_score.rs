//! Motion-mask quality against ground truth: per-frame intersection over union of the moving
//! pixels over the frames where the ground truth's moving objects cover at least `min_cover` of
//! the image, with precision and recall; and, for a run's OUT/mask_parts, how much of the moving
//! objects each motion-mask part found, as it came, after its depth trim and after the map check.

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

/// OUT/mask_parts PNG values: the part joined the motion mask ...
pub const PART_KEPT: u8 = 255;
/// ... the map check removed it ...
pub const PART_VETOED: u8 = 170;
/// ... the depth trim or the speck filter removed it (0: the part did not mark the pixel).
pub const PART_TRIMMED: u8 = 85;

/// Intersection and the two areas of an estimate and a ground truth (non-zero = moving).
fn overlap(est: impl Iterator<Item = bool>, gt: &[u8]) -> (usize, usize, usize) {
    let (mut inter, mut e, mut g) = (0usize, 0usize, 0usize);
    for (x, &y) in est.zip(gt) {
        let y = y != 0;
        inter += usize::from(x && y);
        e += usize::from(x);
        g += usize::from(y);
    }
    (inter, e, g)
}

/// IoU from [`overlap`]'s counts (`None` where both are empty).
fn iou_of((inter, e, g): (usize, usize, usize)) -> Option<f64> {
    let union = e + g - inter;
    (union > 0).then(|| inter as f64 / union as f64)
}

/// IoU of two masks (`None` where both are empty).
#[cfg(test)]
fn iou(a: &[u8], b: &[u8]) -> Option<f64> {
    iou_of(overlap(a.iter().map(|&v| v != 0), b))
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
    /// Mean over the scored frames of the share of the estimate that is moving (frames with an
    /// empty estimate left out; NaN if every estimate is empty).
    pub precision_mean: f64,
    /// Mean over the scored frames of the share of the moving pixels the estimate covers (frames
    /// without moving pixels, scored only with `--min-cover 0`, left out; NaN if none has any).
    pub recall_mean: f64,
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
    let (mut precision, mut recall) = (Vec::new(), Vec::new());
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
        let (inter, e, g) = overlap(est.data().iter().map(|&v| v != 0), gt.data());
        scores.push(iou_of((inter, e, g)).unwrap_or(1.0));
        if e > 0 {
            precision.push(inter as f64 / e as f64);
        }
        if g > 0 {
            recall.push(inter as f64 / g as f64);
        }
    }
    if scores.is_empty() {
        bail!("no frame to score: {} masks, {missing} without ground truth, {skipped} below --min-cover", names.len());
    }
    let iou_mean = scores.iter().sum::<f64>() / scores.len() as f64;
    let iou_min = scores.iter().copied().fold(f64::INFINITY, f64::min);
    let mean = |v: &[f64]| if v.is_empty() { f64::NAN } else { v.iter().sum::<f64>() / v.len() as f64 };
    Ok(MaskScore {
        iou_mean,
        iou_min,
        precision_mean: mean(&precision),
        recall_mean: mean(&recall),
        frames: scores.len(),
        skipped,
        missing,
    })
}

/// How one part did against the ground truth, at each stage: as it came, after the depth trim
/// and speck filter, after the map check (what joined the mask).
#[derive(Debug, Clone, PartialEq)]
pub struct PartScore {
    pub part: &'static str,
    /// Scored frames that have this part.
    pub frames: usize,
    /// Mean share of the moving pixels the part marked, per stage.
    pub recall: [f64; 3],
    /// Mean share of the image the part marked that is not moving, per stage.
    pub false_share: [f64; 3],
}

/// Scores each part in `parts_dir` (OUT/mask_parts) against `gt_dir` over the frames whose
/// ground truth covers at least `min_cover` (parts missing from a frame are not counted there;
/// parts with no frame are left out).
pub fn score_parts(parts_dir: &Path, gt_dir: &Path, min_cover: f64) -> Result<Vec<PartScore>> {
    if !parts_dir.is_dir() {
        bail!("--parts {}: not a folder (rodyn run --mask-parts writes OUT/mask_parts)", parts_dir.display());
    }
    // Each ground-truth mask is read once, for every part that has the frame.
    let dirs: Vec<(&'static str, PathBuf)> = rodyn_slam::MaskParts::NAMES
        .iter()
        .map(|&part| (part, parts_dir.join(part)))
        .filter(|(_, dir)| dir.is_dir())
        .collect();
    let mut names = std::collections::BTreeSet::new();
    for (_, dir) in &dirs {
        names.extend(png_names(dir)?);
    }
    let mut sums = vec![(0usize, [0.0; 3], [0.0; 3]); dirs.len()];
    for name in &names {
        let gt_path = gt_dir.join(name);
        if !gt_path.is_file() {
            continue;
        }
        let gt = rodyn_io::image_io::read_gray8(&gt_path)?;
        let n = gt.data().len() as f64;
        let moving = gt.data().iter().filter(|&&v| v != 0).count();
        if (moving as f64) < min_cover * n || moving == 0 {
            continue;
        }
        for ((part, dir), (frames, recall, false_share)) in dirs.iter().zip(&mut sums) {
            let path = dir.join(name);
            if !path.is_file() {
                continue;
            }
            let img = rodyn_io::image_io::read_gray8(&path)?;
            if (img.width(), img.height()) != (gt.width(), gt.height()) {
                bail!(
                    "{part}/{name}: part is {}x{}, ground truth {}x{}",
                    img.width(),
                    img.height(),
                    gt.width(),
                    gt.height()
                );
            }
            *frames += 1;
            let stages = [1u8, PART_VETOED, PART_KEPT];
            for (k, at_least) in stages.into_iter().enumerate() {
                let (inter, e, g) = overlap(img.data().iter().map(|&v| v >= at_least), gt.data());
                recall[k] += inter as f64 / g as f64;
                false_share[k] += (e - inter) as f64 / n;
            }
        }
    }
    let out = dirs
        .iter()
        .zip(sums)
        .filter(|(_, (frames, ..))| *frames > 0)
        .map(|((part, _), (frames, recall, false_share))| {
            let f = frames as f64;
            PartScore { part, frames, recall: recall.map(|r| r / f), false_share: false_share.map(|r| r / f) }
        })
        .collect();
    Ok(out)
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

    fn write(dir: &Path, name: &str, w: usize, h: usize, f: impl Fn(usize, usize) -> u8) {
        std::fs::create_dir_all(dir).unwrap();
        let img = rodyn_geom::Image::from_fn(w, h, f);
        rodyn_io::image_io::write_gray8_png(&dir.join(name), &img).unwrap();
    }

    #[test]
    fn masks_and_parts_are_scored_against_the_ground_truth() {
        let root = rodyn_testdata::TestDir::new("eval-masks");
        let (gt, est, parts) = (root.join("gt"), root.join("est"), root.join("parts"));
        // 10x10 frames; the ground truth moves in columns 0-3 (40%) of a.png, nothing in b.png.
        write(&gt, "a.png", 10, 10, |x, _| if x < 4 { 1 } else { 0 });
        write(&gt, "b.png", 10, 10, |_, _| 0);
        // The estimate: columns 2-5 (half right, half wrong).
        write(&est, "a.png", 10, 10, |x, _| if (2..6).contains(&x) { 255 } else { 0 });
        write(&est, "b.png", 10, 10, |_, _| 255);
        let s = score(&est, &gt, 0.01).unwrap();
        assert_eq!((s.frames, s.skipped, s.missing), (1, 1, 0));
        assert!((s.iou_mean - 20.0 / 60.0).abs() < 1e-12, "{s:?}");
        assert!((s.precision_mean - 0.5).abs() < 1e-12 && (s.recall_mean - 0.5).abs() < 1e-12, "{s:?}");
        // A network part of a.png: it marked columns 0-7; the trim left 0-5, the map check 0-2.
        write(&parts.join("network"), "a.png", 10, 10, |x, _| match x {
            0..=2 => 255,
            3..=5 => 170,
            6 | 7 => 85,
            _ => 0,
        });
        write(&parts.join("network"), "b.png", 10, 10, |_, _| 255);
        let p = score_parts(&parts, &gt, 0.01).unwrap();
        assert_eq!(p.len(), 1, "parts without a folder are left out");
        assert_eq!((p[0].part, p[0].frames), ("network", 1));
        assert_eq!(p[0].recall, [1.0, 1.0, 0.75]);
        let fp = p[0].false_share;
        assert!((fp[0] - 0.4).abs() < 1e-12 && (fp[1] - 0.2).abs() < 1e-12 && fp[2] == 0.0, "{fp:?}");
        // Bad input names what is wrong.
        let err = score_parts(&root.join("none"), &gt, 0.01).unwrap_err().to_string();
        assert!(err.contains("--parts") && err.contains("not a folder"), "{err}");
        write(&parts.join("flow"), "a.png", 5, 5, |_, _| 0);
        let err = score_parts(&parts, &gt, 0.01).unwrap_err().to_string();
        assert!(err.contains("flow/a.png") && err.contains("5x5"), "{err}");
    }
}
