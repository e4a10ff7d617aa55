//! Camera intrinsics and depth encoding: presets (SPEC section 7) and TOML camera files.

use crate::{IoError, Result};
use rodyn_geom::{Distortion, PinholeCamera};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Built-in cameras of the public benchmarks (640x480 Kinect-type sensors, depth scale 5000).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CameraPreset {
    /// TUM freiburg1.
    Fr1,
    /// TUM freiburg2.
    Fr2,
    /// TUM freiburg3 (factory-calibrated, undistorted).
    Fr3,
    /// BONN RGB-D Dynamic.
    Bonn,
}

impl CameraPreset {
    /// All presets with their names.
    pub const ALL: [(&'static str, CameraPreset); 4] =
        [("fr1", Self::Fr1), ("fr2", Self::Fr2), ("fr3", Self::Fr3), ("bonn", Self::Bonn)];

    /// The preset's name as accepted by [`CameraPreset::from_name`].
    pub fn name(self) -> &'static str {
        match self {
            Self::Fr1 => "fr1",
            Self::Fr2 => "fr2",
            Self::Fr3 => "fr3",
            Self::Bonn => "bonn",
        }
    }

    /// Parses `fr1`, `fr2`, `fr3`, `bonn` (also `freiburg1` ...), case-insensitively.
    pub fn from_name(name: &str) -> Result<Self> {
        let n = name.to_ascii_lowercase();
        let n = n.strip_prefix("freiburg").map(|s| format!("fr{s}")).unwrap_or(n);
        Self::ALL.iter().find(|(k, _)| *k == n).map(|&(_, p)| p).ok_or_else(|| IoError::UnknownPreset {
            name: name.to_string(),
            known: Self::ALL.iter().map(|(k, _)| *k).collect::<Vec<_>>().join(", "),
        })
    }

    /// Guesses the preset from a sequence folder name (`rgbd_dataset_freiburg1_rpy`,
    /// `tum_fr3_walking_xyz`, `rgbd_bonn_balloon`).
    pub fn guess_from_path(path: &Path) -> Option<Self> {
        let name = path.file_name()?.to_string_lossy().to_ascii_lowercase();
        let tokens: Vec<&str> = name.split(|c: char| !c.is_ascii_alphanumeric()).collect();
        for t in tokens {
            match t {
                "fr1" | "freiburg1" => return Some(Self::Fr1),
                "fr2" | "freiburg2" => return Some(Self::Fr2),
                "fr3" | "freiburg3" => return Some(Self::Fr3),
                "bonn" => return Some(Self::Bonn),
                _ => {}
            }
        }
        None
    }

    /// The camera configuration.
    pub fn config(self) -> CameraConfig {
        let (fx, fy, cx, cy, d) = match self {
            Self::Fr1 => (517.3, 516.5, 318.6, 255.3, [0.2624, -0.9531, -0.0054, 0.0026, 1.1633]),
            Self::Fr2 => (520.9, 521.0, 325.1, 249.7, [0.2312, -0.7849, -0.0033, -0.0001, 0.9172]),
            Self::Fr3 => (535.4, 539.2, 320.1, 247.6, [0.0; 5]),
            Self::Bonn => {
                (542.822841, 542.576870, 315.593520, 237.756098, [0.039903, -0.099343, -0.00073, -0.000144, 0.0])
            }
        };
        CameraConfig {
            width: 640,
            height: 480,
            fx,
            fy,
            cx,
            cy,
            k1: d[0],
            k2: d[1],
            p1: d[2],
            p2: d[3],
            k3: d[4],
            depth_scale: 5000.0,
            depth_invalid: None,
        }
    }
}

/// Where a sequence's camera comes from.
#[derive(Clone, Debug, Default, PartialEq)]
pub enum CameraSource {
    /// `camera.toml` in the sequence folder if present, else a preset guessed from the folder
    /// name, else an error asking for one.
    #[default]
    Auto,
    /// A built-in preset.
    Preset(CameraPreset),
    /// A TOML camera file.
    File(PathBuf),
}

/// A camera file: intrinsics, distortion and how depth is encoded.
///
/// ```toml
/// width = 640
/// height = 480
/// fx = 535.4
/// fy = 539.2
/// cx = 320.1
/// cy = 247.6
/// # optional: k1 k2 p1 p2 k3 (default 0), depth_scale (default 5000), depth_invalid
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// Focal length x, pixels.
    pub fx: f64,
    /// Focal length y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Radial distortion r^2.
    #[serde(default)]
    pub k1: f64,
    /// Radial distortion r^4.
    #[serde(default)]
    pub k2: f64,
    /// Tangential distortion 1.
    #[serde(default)]
    pub p1: f64,
    /// Tangential distortion 2.
    #[serde(default)]
    pub p2: f64,
    /// Radial distortion r^6.
    #[serde(default)]
    pub k3: f64,
    /// Depth PNG units per metre: 5000 for TUM and BONN, 1000 for 7-Scenes style data.
    #[serde(default = "default_depth_scale")]
    pub depth_scale: f64,
    /// A raw depth value that means "no depth" besides 0 (7-Scenes uses 65535).
    #[serde(default)]
    pub depth_invalid: Option<u16>,
}

fn default_depth_scale() -> f64 {
    5000.0
}

/// Smallest accepted depth scale, units per metre: one unit = 1000 km. Any real sensor's scale is
/// far above it (TUM 5000, 7-Scenes 1000); below it the largest 16-bit value would overflow `f32`
/// metres at scales near 1e-34, so the bound is well clear of that.
pub(crate) const MIN_DEPTH_SCALE: f64 = 1e-6;

/// Checks a depth scale (units per metre); the error names `origin` (a file, or the option) and
/// `depth_scale`.
pub(crate) fn check_depth_scale(depth_scale: f64, origin: &Path) -> Result<()> {
    if depth_scale.is_finite() && depth_scale >= MIN_DEPTH_SCALE {
        return Ok(());
    }
    Err(IoError::Config {
        path: origin.to_path_buf(),
        message: format!(
            "depth_scale = {depth_scale:?} must be a positive number of units per metre (at least {MIN_DEPTH_SCALE:?})"
        ),
    })
}

impl CameraConfig {
    /// A camera of `(width, height)` pixels, `[fx, fy, cx, cy]`, no distortion, depth PNGs in
    /// units of `1 / depth_scale` m.
    pub fn pinhole((width, height): (usize, usize), [fx, fy, cx, cy]: [f64; 4], depth_scale: f64) -> Self {
        let (k1, k2, p1, p2, k3) = (0.0, 0.0, 0.0, 0.0, 0.0);
        Self { width, height, fx, fy, cx, cy, k1, k2, p1, p2, k3, depth_scale, depth_invalid: None }
    }

    /// Reads and validates a camera TOML file.
    pub fn read_toml(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| IoError::read(path, e))?;
        let cfg: CameraConfig =
            toml::from_str(&text).map_err(|e| IoError::Config { path: path.to_path_buf(), message: e.to_string() })?;
        cfg.camera().map_err(|e| IoError::Config { path: path.to_path_buf(), message: e.to_string() })?;
        check_depth_scale(cfg.depth_scale, path)?;
        Ok(cfg)
    }

    /// The TOML text of this configuration.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// The camera model.
    pub fn camera(&self) -> Result<PinholeCamera, rodyn_geom::CameraError> {
        let d = Distortion { k1: self.k1, k2: self.k2, p1: self.p1, p2: self.p2, k3: self.k3 };
        PinholeCamera::new(self.width, self.height, self.fx, self.fy, self.cx, self.cy, d)
    }

    /// Resolves a [`CameraSource`] for the sequence folder `dir`. Returns the configuration and
    /// a description of where it came from.
    pub fn resolve(source: &CameraSource, dir: &Path) -> Result<(Self, String)> {
        match source {
            CameraSource::Preset(p) => Ok((p.config(), format!("preset {}", p.name()))),
            CameraSource::File(f) => Ok((Self::read_toml(f)?, format!("file {}", f.display()))),
            CameraSource::Auto => {
                let file = dir.join("camera.toml");
                if file.exists() {
                    return Ok((Self::read_toml(&file)?, format!("file {}", file.display())));
                }
                let canonical = dir.canonicalize().unwrap_or_else(|_| dir.to_path_buf());
                match CameraPreset::guess_from_path(&canonical) {
                    Some(p) => Ok((p.config(), format!("preset {} (guessed from the folder name)", p.name()))),
                    None => Err(IoError::Config {
                        path: dir.to_path_buf(),
                        message: "no camera.toml in the sequence folder and no preset in its name; \
                                  give a camera preset (fr1, fr2, fr3, bonn) or a camera file"
                            .into(),
                    }),
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_parse_and_guess() {
        assert_eq!(CameraPreset::from_name("FR3").unwrap(), CameraPreset::Fr3);
        assert_eq!(CameraPreset::from_name("freiburg1").unwrap(), CameraPreset::Fr1);
        let err = CameraPreset::from_name("fr4").unwrap_err().to_string();
        assert!(err.contains("fr4") && err.contains("fr1, fr2, fr3, bonn"), "{err}");
        assert_eq!(CameraPreset::guess_from_path(Path::new("/a/rgbd_dataset_freiburg2_desk")), Some(CameraPreset::Fr2));
        assert_eq!(CameraPreset::guess_from_path(Path::new("tum_fr1_rpy_250")), Some(CameraPreset::Fr1));
        assert_eq!(CameraPreset::guess_from_path(Path::new("rgbd_bonn_balloon")), Some(CameraPreset::Bonn));
        assert_eq!(CameraPreset::guess_from_path(Path::new("office")), None);
        assert!((CameraPreset::Bonn.config().fx - 542.822841).abs() < 1e-12);
    }

    #[test]
    fn camera_file_round_trip_and_errors() {
        let dir = rodyn_testdata::TestDir::new("cam");
        let path = dir.join("camera.toml");
        let cfg = CameraPreset::Fr1.config();
        std::fs::write(&path, cfg.to_toml()).unwrap();
        assert_eq!(CameraConfig::read_toml(&path).unwrap(), cfg);
        std::fs::write(&path, "width = 640\nheight = 480\nfx = 500\nfy = 500\ncx = 320\ncy = 240\n").unwrap();
        let minimal = CameraConfig::read_toml(&path).unwrap();
        assert_eq!((minimal.k1, minimal.depth_scale), (0.0, 5000.0));
        std::fs::write(&path, "width = 640\nheight = 480\nfx = -5\nfy = 500\ncx = 320\ncy = 240\n").unwrap();
        let e = CameraConfig::read_toml(&path).unwrap_err().to_string();
        assert!(e.contains("camera.toml") && e.contains("fx"), "{e}");
        std::fs::write(&path, "width = 640\nheight = 480\nfx = 5\nfy = 500\ncx = 320\ncy = 240\nfocal = 3\n").unwrap();
        let e = CameraConfig::read_toml(&path).unwrap_err().to_string();
        assert!(e.contains("focal"), "{e}");
        std::fs::write(&path, "width = 640\nheight = 480\nfx = 5\nfy = 500\ncx = 320\ncy = 240\ndepth_scale = 0\n")
            .unwrap();
        assert!(CameraConfig::read_toml(&path).unwrap_err().to_string().contains("depth_scale"));
    }
}
