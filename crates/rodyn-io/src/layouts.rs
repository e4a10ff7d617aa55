//! Dataset layouts besides TUM's, recognised by their files: the frames, the camera and the
//! depth scale, and the ground truth each one implies.
//!
//! - Replica as NICE-SLAM and Co-SLAM export it: `results/frame000000.jpg` and
//!   `results/depth000000.png` (depth in units of 1/6553.5 m), `traj.txt` (one camera-to-world
//!   4x4 matrix per line, row-major, OpenCV axes), the renders' camera (1200x680, f = 600).
//! - ScanNet as its `SensorData` reader exports it: `color/N.jpg` (1296x968), `depth/N.png`
//!   (640x480, millimetres), `pose/N.txt` (camera-to-world 4x4; `-inf` where tracking was
//!   lost), `intrinsic/intrinsic_depth.txt`. Colour is resampled to the depth image's size
//!   (area average), as NICE-SLAM and Co-SLAM do, and the camera is the depth camera's.
//!
//! - ICL-NUIM's TUM-compatible release (`*_frei_png`): `rgb/N.png`, `depth/N.png` (1/5000 m,
//!   as TUM), `associations.txt`, the ground truth `*.gt.freiburg` (TUM lines whose first
//!   column is the frame number N), the renders' camera (640x480, fx 481.2, fy 480, centre
//!   319.5, 239.5; the dataset's page gives fy = -480 for its left-handed POV-Ray frame, rodyn's
//!   image y axis points down).
//!
//! None of these layouts has timestamps: frame `k` is at `k / 30` s (all were recorded or
//! rendered at 30 Hz).

use crate::camera_config::CameraConfig;
use crate::image_io::read_depth_raw;
use crate::lists::{data_lines, parse_f64, read_text};
use crate::sequence::FrameEntry;
use crate::{IoError, Result};
use rodyn_geom::{Image, Mat4, Rgb8, Se3};
use std::path::{Path, PathBuf};

/// Frames per second assumed where a layout stores no timestamps.
pub const LAYOUT_FPS: f64 = 30.0;

/// A sequence folder's layout.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    /// `rgb.txt`, `depth.txt`, `groundtruth.txt`.
    Tum,
    /// `results/frame*.jpg`, `results/depth*.png`, `traj.txt`.
    Replica,
    /// `color/`, `depth/`, `pose/`, `intrinsic/`.
    ScanNet,
    /// `rgb/N.png`, `depth/N.png`, `associations.txt` or `*.gt.freiburg`.
    IclNuim,
}

impl Layout {
    /// The layout of `dir`, by its files (TUM where none matches, so its errors name rgb.txt).
    pub fn detect(dir: &Path) -> Self {
        if dir.join("rgb.txt").is_file() {
            Self::Tum
        } else if dir.join("results").is_dir() {
            Self::Replica
        } else if dir.join("color").is_dir() && dir.join("depth").is_dir() {
            Self::ScanNet
        } else if dir.join("rgb").is_dir()
            && dir.join("depth").is_dir()
            && (dir.join("associations.txt").is_file() || icl_ground_truth(dir).map_or(true, |g| g.is_some()))
        {
            Self::IclNuim
        } else {
            Self::Tum
        }
    }

    /// Its name, for reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::Tum => "TUM",
            Self::Replica => "Replica",
            Self::ScanNet => "ScanNet",
            Self::IclNuim => "ICL-NUIM",
        }
    }
}

/// The Replica renders' camera (NICE-SLAM's and Co-SLAM's configs): 1200x680, f = 600,
/// depth in units of 1/6553.5 m.
pub fn replica_camera() -> CameraConfig {
    CameraConfig::pinhole((1200, 680), [600.0, 600.0, 599.5, 339.5], 6553.5)
}

/// The frames of a Replica export in `dir`, in frame order, with `traj.txt`'s poses (if it is
/// there); a depth image missing for a colour image is an error naming it.
pub fn replica_entries(dir: &Path) -> Result<Vec<FrameEntry>> {
    let results = dir.join("results");
    let frames = numbered(&results, "frame", "jpg")?;
    if frames.is_empty() {
        return Err(IoError::EmptySequence { path: results, why: "no results/frame*.jpg".into() });
    }
    let traj = dir.join("traj.txt");
    let poses = if traj.is_file() { Some(read_matrix_lines(&traj)?) } else { None };
    let mut entries = Vec::with_capacity(frames.len());
    for (k, (n, rgb_path)) in frames.into_iter().enumerate() {
        let depth_path = results.join(format!("depth{}.png", digits_of(&rgb_path, "frame")));
        require_file(&depth_path, &rgb_path)?;
        let gt = match &poses {
            Some(p) => Some(*p.get(n).ok_or_else(|| {
                IoError::parse(&traj, p.len(), format!("{} poses for frame {n} ({})", p.len(), rgb_path.display()))
            })?),
            None => None,
        };
        entries.push(entry(k, rgb_path, depth_path, gt.flatten()));
    }
    Ok(entries)
}

/// The camera of a ScanNet export: `intrinsic/intrinsic_depth.txt` with the size of the first
/// depth image, depth in millimetres.
pub fn scannet_camera(dir: &Path, first_depth: &Path) -> Result<CameraConfig> {
    let path = dir.join("intrinsic").join("intrinsic_depth.txt");
    let m = read_matrix(&path)?;
    let depth = read_depth_raw(first_depth)?;
    let k = [m[(0, 0)], m[(1, 1)], m[(0, 2)], m[(1, 2)]];
    Ok(CameraConfig::pinhole((depth.width(), depth.height()), k, 1000.0))
}

/// The frames of a ScanNet export in `dir`, in frame order, with `pose/N.txt` where it is
/// there and finite.
pub fn scannet_entries(dir: &Path) -> Result<Vec<FrameEntry>> {
    let colour = dir.join("color");
    let frames = numbered(&colour, "", "jpg")?;
    if frames.is_empty() {
        return Err(IoError::EmptySequence { path: colour, why: "no color/N.jpg".into() });
    }
    let mut entries = Vec::with_capacity(frames.len());
    for (k, (n, rgb_path)) in frames.into_iter().enumerate() {
        let depth_path = dir.join("depth").join(format!("{n}.png"));
        require_file(&depth_path, &rgb_path)?;
        let pose_path = dir.join("pose").join(format!("{n}.txt"));
        let gt = if pose_path.is_file() { pose_of(&read_matrix(&pose_path)?) } else { None };
        entries.push(entry(k, rgb_path, depth_path, gt));
    }
    Ok(entries)
}

/// The ICL-NUIM renders' camera: 640x480, fx 481.2, fy 480, centre (319.5, 239.5), depth in
/// units of 1/5000 m.
pub fn icl_camera() -> CameraConfig {
    CameraConfig::pinhole((640, 480), [481.2, 480.0, 319.5, 239.5], 5000.0)
}

/// The ground-truth file of an ICL-NUIM folder (`*.gt.freiburg`), if it has one; two are an
/// error naming both.
pub fn icl_ground_truth(dir: &Path) -> Result<Option<PathBuf>> {
    let mut found: Vec<PathBuf> = Vec::new();
    for e in std::fs::read_dir(dir).map_err(|e| IoError::read(dir, e))? {
        let path = e.map_err(|e| IoError::read(dir, e))?.path();
        if path.to_string_lossy().ends_with(".gt.freiburg") && path.is_file() {
            found.push(path);
        }
    }
    found.sort();
    match found.len() {
        0 | 1 => Ok(found.pop()),
        _ => Err(IoError::Config {
            path: dir.to_path_buf(),
            message: format!("two ground-truth files ({} and {}): keep one", found[0].display(), found[1].display()),
        }),
    }
}

/// The frames of an ICL-NUIM folder in `dir`, in frame order, each with the ground-truth line
/// of its number (frames without one have no ground truth: the release has none for frame 0).
pub fn icl_entries(dir: &Path) -> Result<Vec<FrameEntry>> {
    let rgb = dir.join("rgb");
    let frames = numbered(&rgb, "", "png")?;
    if frames.is_empty() {
        return Err(IoError::EmptySequence { path: rgb, why: "no rgb/N.png".into() });
    }
    let mut gt = std::collections::HashMap::new();
    if let Some(path) = icl_ground_truth(dir)? {
        for p in crate::Trajectory::read_tum(&path)?.poses {
            let n = p.timestamp_s.round();
            if !(n >= 0.0 && (p.timestamp_s - n).abs() < 1e-6) {
                return Err(IoError::Config {
                    path,
                    message: format!("first column {} is not a frame number", p.timestamp_s),
                });
            }
            if gt.insert(n as usize, p.world_from_cam).is_some() {
                return Err(IoError::Config { path, message: format!("frame {n} has two lines") });
            }
        }
    }
    let mut entries = Vec::with_capacity(frames.len());
    for (k, (n, rgb_path)) in frames.into_iter().enumerate() {
        let depth_path = dir.join("depth").join(format!("{n}.png"));
        require_file(&depth_path, &rgb_path)?;
        entries.push(entry(k, rgb_path, depth_path, gt.get(&n).copied()));
    }
    Ok(entries)
}

/// `img` resampled to `width x height` by area averaging (each output pixel the mean of the
/// input it covers, partial pixels weighted by their share).
pub fn resize_area(img: &Image<Rgb8>, width: usize, height: usize) -> Image<Rgb8> {
    let (sx, sy) = (img.width() as f64 / width as f64, img.height() as f64 / height as f64);
    let spans = |n_out: usize, scale: f64, n_in: usize| -> Vec<Vec<(usize, f64)>> {
        (0..n_out)
            .map(|d| {
                let (a, b) = (d as f64 * scale, ((d + 1) as f64 * scale).min(n_in as f64));
                (a.floor() as usize..(b.ceil() as usize).min(n_in))
                    .map(|i| (i, (b.min((i + 1) as f64) - a.max(i as f64)).max(0.0)))
                    .collect()
            })
            .collect()
    };
    let (xs, ys) = (spans(width, sx, img.width()), spans(height, sy, img.height()));
    Image::from_fn(width, height, |x, y| {
        let mut acc = [0.0f64; 3];
        let mut total = 0.0;
        for &(iy, wy) in &ys[y] {
            for &(ix, wx) in &xs[x] {
                let p = img[(ix, iy)];
                for c in 0..3 {
                    acc[c] += p[c] as f64 * wx * wy;
                }
                total += wx * wy;
            }
        }
        acc.map(|v| (v / total).round().clamp(0.0, 255.0) as u8)
    })
}

fn entry(k: usize, rgb_path: PathBuf, depth_path: PathBuf, gt: Option<Se3>) -> FrameEntry {
    let t = k as f64 / LAYOUT_FPS;
    FrameEntry { timestamp_s: t, rgb_path, depth_timestamp_s: t, depth_path, world_from_cam_gt: gt }
}

fn require_file(path: &Path, for_frame: &Path) -> Result<()> {
    if path.is_file() {
        return Ok(());
    }
    let why = format!("no depth image for {}", for_frame.display());
    Err(IoError::read(path, std::io::Error::new(std::io::ErrorKind::NotFound, why)))
}

/// Files `PREFIX<digits>.EXT` in `dir`, sorted by their number.
fn numbered(dir: &Path, prefix: &str, ext: &str) -> Result<Vec<(usize, PathBuf)>> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).map_err(|e| IoError::read(dir, e))? {
        let path = e.map_err(|e| IoError::read(dir, e))?.path();
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let Some(stem) = name.strip_prefix(prefix).and_then(|s| s.strip_suffix(&format!(".{ext}"))) else { continue };
        if let (false, Ok(n)) = (stem.is_empty(), stem.parse::<usize>()) {
            if stem.bytes().all(|b| b.is_ascii_digit()) {
                out.push((n, path));
            }
        }
    }
    out.sort();
    Ok(out)
}

/// The digits after `prefix` in `path`'s file stem (`frame000012.jpg` -> `000012`).
fn digits_of(path: &Path, prefix: &str) -> String {
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    stem.strip_prefix(prefix).unwrap_or(&stem).to_string()
}

/// A camera-to-world matrix as a pose; None where it is not finite (ScanNet's lost frames).
fn pose_of(m: &Mat4) -> Option<Se3> {
    m.iter().all(|v| v.is_finite()).then(|| Se3::from_matrix(m))
}

/// A 4x4 matrix written as four lines of four numbers.
fn read_matrix(path: &Path) -> Result<Mat4> {
    let text = read_text(path)?;
    let values: Vec<(usize, &str)> = data_lines(&text).flat_map(|(l, f)| f.into_iter().map(move |v| (l, v))).collect();
    if values.len() != 16 {
        return Err(IoError::parse(path, 1, format!("expected a 4x4 matrix (16 numbers), found {}", values.len())));
    }
    let mut m = Mat4::zeros();
    for (i, &(line, v)) in values.iter().enumerate() {
        m[(i / 4, i % 4)] = parse_matrix_value(path, line, v)?;
    }
    Ok(m)
}

/// One 4x4 matrix per line (16 numbers, row-major): Replica's `traj.txt`. A non-finite matrix
/// is a frame without a pose.
fn read_matrix_lines(path: &Path) -> Result<Vec<Option<Se3>>> {
    let text = read_text(path)?;
    let mut out = Vec::new();
    for (line, fields) in data_lines(&text) {
        if fields.len() != 16 {
            return Err(IoError::parse(
                path,
                line,
                format!("expected 16 numbers (a 4x4 matrix), found {}", fields.len()),
            ));
        }
        let mut m = Mat4::zeros();
        for (i, v) in fields.iter().enumerate() {
            m[(i / 4, i % 4)] = parse_matrix_value(path, line, v)?;
        }
        out.push(pose_of(&m));
    }
    Ok(out)
}

/// A matrix entry: a number, or `inf` / `-inf` / `nan` (ScanNet marks lost poses so).
fn parse_matrix_value(path: &Path, line: usize, v: &str) -> Result<f64> {
    match v.to_ascii_lowercase().as_str() {
        "inf" | "-inf" | "nan" | "-nan" => Ok(f64::NAN),
        _ => parse_f64(path, line, v, "matrix entry"),
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn area_resize_averages_what_each_pixel_covers() {
        // 4x2 -> 2x1: each output pixel the mean of a 2x2 block.
        let img = Image::from_fn(4, 2, |x, y| [(x * 10 + y * 100) as u8, 0, 255]);
        let out = resize_area(&img, 2, 1);
        assert_eq!(out[(0, 0)], [55, 0, 255]);
        assert_eq!(out[(1, 0)], [75, 0, 255]);
        // 3 -> 2: the middle pixel is shared half and half.
        let row = Image::from_fn(3, 1, |x, _| [[0u8, 90, 180][x], 0, 0]);
        let out = resize_area(&row, 2, 1);
        assert_eq!((out[(0, 0)][0], out[(1, 0)][0]), (30, 150));
        // Same size: unchanged.
        assert_eq!(resize_area(&img, 4, 2), img);
    }
}
