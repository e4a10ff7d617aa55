//! Precomputed motion masks (`--masks DIR`): 8-bit label PNGs, one per frame, found through a
//! `masks.txt` list (`timestamp path`, as `rodyn synth` writes in gt/) or named as the colour
//! images. Non-zero labels (or only the `--mask-labels` values) are moving.

use anyhow::{bail, Context, Result};
use rodyn_geom::Image;
use rodyn_io::FrameEntry;
use std::path::{Path, PathBuf};

/// A listed mask belongs to the frame within this time (frames are ~33 ms apart), seconds.
const MASK_TIME_TOLERANCE_S: f64 = 0.02;

/// Where each frame's mask is.
pub struct MaskSource {
    dir: PathBuf,
    /// From a masks.txt: (timestamp, file), sorted by time.
    listed: Option<Vec<(f64, PathBuf)>>,
    labels: Vec<u8>,
    max_diff_s: f64,
}

/// The masks.txt beside or inside `dir`, if any.
fn find_list(dir: &Path) -> Option<PathBuf> {
    [dir.join("masks.txt"), dir.parent().map(|p| p.join("masks.txt")).unwrap_or_default()]
        .into_iter()
        .find(|p| p.is_file())
}

impl MaskSource {
    /// Opens `dir` for the frames of `seq`.
    pub fn open(dir: &Path, labels: &[u8]) -> Result<Self> {
        if !dir.is_dir() {
            bail!("--masks {}: not a folder", dir.display());
        }
        let listed = match find_list(dir) {
            Some(list) => {
                eprintln!("rodyn run: masks of {} as listed in {}", dir.display(), list.display());
                let text = std::fs::read_to_string(&list).with_context(|| format!("reading {}", list.display()))?;
                let mut rows = Vec::new();
                for (n, line) in text.lines().enumerate() {
                    let line = line.trim();
                    if line.is_empty() || line.starts_with('#') {
                        continue;
                    }
                    let mut it = line.split_whitespace();
                    let (Some(t), Some(p)) = (it.next(), it.next()) else {
                        bail!("{}:{}: expected `timestamp path`", list.display(), n + 1);
                    };
                    let t: f64 = t
                        .parse()
                        .ok()
                        .filter(|t: &f64| t.is_finite())
                        .with_context(|| format!("{}:{}: `{t}` is not a timestamp", list.display(), n + 1))?;
                    // Paths are relative to the sequence (gt/masks/x.png); the file itself is
                    // looked up by name in DIR, which is where the user pointed.
                    let name = Path::new(p)
                        .file_name()
                        .with_context(|| format!("{}:{}: no file name in `{p}`", list.display(), n + 1))?;
                    rows.push((t, dir.join(name)));
                }
                rows.sort_by(|a, b| a.0.total_cmp(&b.0));
                Some(rows)
            }
            None => None,
        };
        Ok(Self { dir: dir.to_path_buf(), listed, labels: labels.to_vec(), max_diff_s: MASK_TIME_TOLERANCE_S })
    }

    /// The mask file of frame `index` (`entry`).
    fn file(&self, index: usize, entry: &FrameEntry) -> Result<PathBuf> {
        match &self.listed {
            Some(rows) => {
                let t = entry.timestamp_s;
                let k = rows.partition_point(|r| r.0 < t);
                let best = [k.checked_sub(1), Some(k)]
                    .into_iter()
                    .flatten()
                    .filter_map(|j| rows.get(j))
                    .min_by(|a, b| (a.0 - t).abs().total_cmp(&(b.0 - t).abs()));
                match best {
                    Some((tm, p)) if (tm - t).abs() <= self.max_diff_s => Ok(p.clone()),
                    _ => bail!(
                        "--masks {}: no mask listed within {} s of frame {index} ({t:.6})",
                        self.dir.display(),
                        self.max_diff_s
                    ),
                }
            }
            None => {
                let stem = entry.rgb_path.file_stem().unwrap_or_default();
                // (Stems may hold dots, as TUM's timestamps: append the extension.)
                let png = self.dir.join(format!("{}.png", stem.to_string_lossy()));
                if png.is_file() {
                    Ok(png)
                } else {
                    bail!("--masks {}: no mask for frame {index} (expected {})", self.dir.display(), png.display())
                }
            }
        }
    }

    /// Frame `index`'s mask (`true` = moving), checked against the image size.
    pub fn mask(&self, index: usize, entry: &FrameEntry, width: usize, height: usize) -> Result<Image<bool>> {
        let path = self.file(index, entry)?;
        let labels = rodyn_io::image_io::read_gray8(&path).with_context(|| format!("mask of frame {index}"))?;
        if (labels.width(), labels.height()) != (width, height) {
            bail!(
                "{}: mask is {}x{}, frame {index}'s images are {width}x{height}",
                path.display(),
                labels.width(),
                labels.height()
            );
        }
        let moving = |v: u8| if self.labels.is_empty() { v != 0 } else { self.labels.contains(&v) };
        Ok(Image::from_fn(width, height, |x, y| moving(labels[(x, y)])))
    }
}
