//! RGB-D sequences: the TUM RGB-D layout, and the others of [`crate::layouts`].

use crate::bag::{bag_file, unpack, BagTopics};
use crate::camera_config::{check_depth_scale, CameraConfig, CameraSource};
use crate::image_io::{read_depth_m, read_rgb};
use crate::layouts::{
    icl_camera, icl_entries, replica_camera, replica_entries, resize_area, scannet_camera, scannet_entries, Layout,
};
use crate::lists::{associate, nearest, read_list};
use crate::{IoError, Result, Trajectory};
use rodyn_geom::{Image, PinholeCamera, Rgb8, Se3};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// How to open a sequence.
#[derive(Clone, Debug, PartialEq)]
pub struct SequenceOptions {
    /// Largest colour-depth (and colour-ground-truth) time difference accepted, seconds.
    /// 0.02 s as the TUM tools' default; the paper uses 0.02-0.08 s.
    pub max_time_diff_s: f64,
    /// Where the camera comes from.
    pub camera: CameraSource,
    /// Override of the camera's depth scale (units per metre).
    pub depth_scale: Option<f64>,
    /// A bag's colour and depth topics (None: found by type).
    pub topics: BagTopics,
}

impl Default for SequenceOptions {
    fn default() -> Self {
        Self { max_time_diff_s: 0.02, camera: CameraSource::Auto, depth_scale: None, topics: BagTopics::default() }
    }
}

/// One associated frame of a sequence, before loading.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameEntry {
    /// Colour timestamp, seconds (the frame's time).
    pub timestamp_s: f64,
    /// Colour image file.
    pub rgb_path: PathBuf,
    /// Depth timestamp, seconds.
    pub depth_timestamp_s: f64,
    /// Depth image file.
    pub depth_path: PathBuf,
    /// Ground-truth camera-to-world pose nearest in time (within the tolerance), if any.
    pub world_from_cam_gt: Option<Se3>,
}

/// A loaded RGB-D frame.
#[derive(Clone, Debug)]
pub struct RgbdFrame {
    /// Index in the sequence.
    pub index: usize,
    /// Colour timestamp, seconds.
    pub timestamp_s: f64,
    /// Colour image (as stored, distorted).
    pub rgb: Image<Rgb8>,
    /// Depth in metres, 0 = no measurement (as stored, distorted).
    pub depth_m: Image<f32>,
    /// Ground-truth camera-to-world pose, if known.
    pub world_from_cam_gt: Option<Se3>,
}

/// Association statistics of a sequence.
#[derive(Clone, Debug, PartialEq)]
pub struct SequenceInfo {
    /// Entries in rgb.txt.
    pub rgb_listed: usize,
    /// Entries in depth.txt.
    pub depth_listed: usize,
    /// Associated frames.
    pub frames: usize,
    /// Colour frames without depth within tolerance.
    pub rgb_without_depth: usize,
    /// Frames with a ground-truth pose within tolerance.
    pub frames_with_gt: usize,
    /// Poses in groundtruth.txt (0 if absent).
    pub gt_poses: usize,
    /// Time from first to last frame, seconds.
    pub duration_s: f64,
    /// Largest time between consecutive associated frames, seconds.
    pub max_frame_gap_s: f64,
    /// Median time between consecutive frames, seconds.
    pub median_frame_gap_s: f64,
    /// Largest |colour - depth| time difference among associated frames, seconds.
    pub max_rgb_depth_diff_s: f64,
}

#[derive(Debug)]
struct Inner {
    dir: PathBuf,
    layout: Layout,
    entries: Vec<FrameEntry>,
    camera_config: CameraConfig,
    camera: PinholeCamera,
    camera_origin: String,
    info: SequenceInfo,
}

/// An RGB-D sequence (TUM layout, or one of [`crate::layouts`]): frames listed and associated;
/// images read only when asked for. Cloning is cheap (shared).
#[derive(Clone, Debug)]
pub struct Sequence {
    inner: Arc<Inner>,
}

impl Sequence {
    /// Opens the sequence folder `dir`: parses rgb.txt, depth.txt and (if present)
    /// groundtruth.txt, associates colour with depth and pose, resolves the camera. No image is
    /// read here.
    pub fn open(dir: impl AsRef<Path>, options: &SequenceOptions) -> Result<Self> {
        let dir = dir.as_ref().to_path_buf();
        // Bounded: the association's candidates grow with it (n x m at 1e9 s).
        if !(options.max_time_diff_s.is_finite() && (0.0..=1.0).contains(&options.max_time_diff_s)) {
            return Err(IoError::Config {
                path: "option max_time_diff_s".into(),
                message: format!("{} must be in 0..=1 seconds", options.max_time_diff_s),
            });
        }
        if let Some(bag) = bag_file(&dir) {
            return Self::open_bag(&bag, options);
        }
        if !dir.is_dir() {
            return Err(IoError::read(&dir, std::io::Error::new(std::io::ErrorKind::NotFound, "not a folder")));
        }
        let layout = Layout::detect(&dir);
        if layout != Layout::Tum {
            return Self::open_layout(dir, layout, options);
        }
        let (mut camera_config, camera_origin) = CameraConfig::resolve(&options.camera, &dir)?;
        if let Some(s) = options.depth_scale {
            check_depth_scale(s, Path::new("option depth_scale"))?;
            camera_config.depth_scale = s;
        }
        let camera = camera_config
            .camera()
            .map_err(|e| IoError::Config { path: dir.join("camera.toml"), message: e.to_string() })?;

        let rgb_list_path = dir.join("rgb.txt");
        let depth_list_path = dir.join("depth.txt");
        let mut rgb = read_list(&rgb_list_path)?;
        let mut depth = read_list(&depth_list_path)?;
        if rgb.is_empty() {
            return Err(IoError::EmptySequence { path: rgb_list_path, why: "rgb.txt lists no frames".into() });
        }
        if depth.is_empty() {
            return Err(IoError::EmptySequence { path: depth_list_path, why: "depth.txt lists no frames".into() });
        }
        rgb.sort_by(|a, b| a.0.total_cmp(&b.0));
        depth.sort_by(|a, b| a.0.total_cmp(&b.0));
        let rgb_t: Vec<f64> = rgb.iter().map(|e| e.0).collect();
        let depth_t: Vec<f64> = depth.iter().map(|e| e.0).collect();
        let pairs = associate(&rgb_t, &depth_t, options.max_time_diff_s);
        if pairs.is_empty() {
            return Err(IoError::EmptySequence {
                path: dir.clone(),
                why: format!(
                    "no colour frame has a depth frame within {} s ({} colour, {} depth listed)",
                    options.max_time_diff_s,
                    rgb.len(),
                    depth.len()
                ),
            });
        }

        let gt_path = dir.join("groundtruth.txt");
        let gt = if gt_path.exists() { Some(Trajectory::read_tum(&gt_path)?) } else { None };
        let gt_t = gt.as_ref().map(|g| g.timestamps()).unwrap_or_default();

        let entries: Vec<FrameEntry> = pairs
            .iter()
            .map(|&(i, j)| FrameEntry {
                timestamp_s: rgb[i].0,
                rgb_path: dir.join(&rgb[i].1),
                depth_timestamp_s: depth[j].0,
                depth_path: dir.join(&depth[j].1),
                world_from_cam_gt: gt
                    .as_ref()
                    .and_then(|g| nearest(&gt_t, rgb[i].0, options.max_time_diff_s).map(|k| g.poses[k].world_from_cam)),
            })
            .collect();

        let mut gaps: Vec<f64> = entries.windows(2).map(|w| w[1].timestamp_s - w[0].timestamp_s).collect();
        gaps.sort_by(f64::total_cmp);
        let info = SequenceInfo {
            rgb_listed: rgb.len(),
            depth_listed: depth.len(),
            frames: entries.len(),
            rgb_without_depth: rgb.len() - entries.len(),
            frames_with_gt: entries.iter().filter(|e| e.world_from_cam_gt.is_some()).count(),
            gt_poses: gt.as_ref().map_or(0, |g| g.len()),
            duration_s: entries.last().map_or(0.0, |l| l.timestamp_s) - entries[0].timestamp_s,
            max_frame_gap_s: gaps.last().copied().unwrap_or(0.0),
            median_frame_gap_s: gaps.get(gaps.len() / 2).copied().unwrap_or(0.0),
            max_rgb_depth_diff_s: entries
                .iter()
                .map(|e| (e.timestamp_s - e.depth_timestamp_s).abs())
                .fold(0.0, f64::max),
        };
        let inner = Inner { dir, layout, entries, camera_config, camera, camera_origin, info };
        Ok(Self { inner: Arc::new(inner) })
    }

    /// A sequence in a layout other than TUM's ([`crate::layouts`]): its frames, and its camera
    /// unless `options` or a `camera.toml` in `dir` give one.
    fn open_layout(dir: PathBuf, layout: Layout, options: &SequenceOptions) -> Result<Self> {
        let entries = match layout {
            Layout::Replica => replica_entries(&dir)?,
            Layout::IclNuim => icl_entries(&dir)?,
            _ => scannet_entries(&dir)?,
        };
        let own_file = dir.join("camera.toml");
        let (mut camera_config, camera_origin) = match (&options.camera, own_file.exists()) {
            (CameraSource::Auto, false) => match layout {
                Layout::Replica => (replica_camera(), "Replica's renders (1200x680, f = 600)".to_string()),
                Layout::IclNuim => (icl_camera(), "ICL-NUIM's renders (640x480, f = 481.2 / 480)".to_string()),
                _ => {
                    let cfg = scannet_camera(&dir, &entries[0].depth_path)?;
                    (cfg, format!("{}", dir.join("intrinsic").join("intrinsic_depth.txt").display()))
                }
            },
            (source, _) => CameraConfig::resolve(source, &dir)?,
        };
        if let Some(s) = options.depth_scale {
            check_depth_scale(s, Path::new("option depth_scale"))?;
            camera_config.depth_scale = s;
        }
        let camera = camera_config
            .camera()
            .map_err(|e| IoError::Config { path: dir.clone(), message: format!("{} camera: {e}", layout.name()) })?;
        let n = entries.len();
        let info = SequenceInfo {
            rgb_listed: n,
            depth_listed: n,
            frames: n,
            rgb_without_depth: 0,
            frames_with_gt: entries.iter().filter(|e| e.world_from_cam_gt.is_some()).count(),
            gt_poses: entries.iter().filter(|e| e.world_from_cam_gt.is_some()).count(),
            duration_s: entries[n - 1].timestamp_s - entries[0].timestamp_s,
            max_frame_gap_s: if n > 1 { 1.0 / crate::layouts::LAYOUT_FPS } else { 0.0 },
            median_frame_gap_s: if n > 1 { 1.0 / crate::layouts::LAYOUT_FPS } else { 0.0 },
            max_rgb_depth_diff_s: 0.0,
        };
        let inner = Inner { dir, layout, entries, camera_config, camera, camera_origin, info };
        Ok(Self { inner: Arc::new(inner) })
    }

    /// An MCAP bag, through the TUM folder it is unpacked into ([`crate::bag`]): its depth
    /// units unless `--depth-scale`, its CameraInfo's camera unless one is given.
    fn open_bag(bag: &Path, options: &SequenceOptions) -> Result<Self> {
        let (frames, scale) = unpack(bag, &options.topics)?;
        if options.camera == CameraSource::Auto && !frames.join("camera.toml").exists() {
            return Err(IoError::Config {
                path: bag.to_path_buf(),
                message: "no sensor_msgs/msg/CameraInfo of the colour image's size: give the camera \
                          (--camera, a preset or a camera file)"
                    .into(),
            });
        }
        let options = SequenceOptions { depth_scale: options.depth_scale.or(Some(scale)), ..options.clone() };
        Self::open(frames, &options)
    }

    /// The folder's layout.
    pub fn layout(&self) -> Layout {
        self.inner.layout
    }

    /// The sequence folder.
    pub fn dir(&self) -> &Path {
        &self.inner.dir
    }

    /// Number of associated frames.
    pub fn len(&self) -> usize {
        self.inner.entries.len()
    }

    /// Always false: opening fails on an empty sequence.
    pub fn is_empty(&self) -> bool {
        self.inner.entries.is_empty()
    }

    /// The associated frames (paths, stamps, ground truth).
    pub fn entries(&self) -> &[FrameEntry] {
        &self.inner.entries
    }

    /// The camera model.
    pub fn camera(&self) -> &PinholeCamera {
        &self.inner.camera
    }

    /// The camera configuration (with depth encoding).
    pub fn camera_config(&self) -> &CameraConfig {
        &self.inner.camera_config
    }

    /// Where the camera came from (preset or file), for reports.
    pub fn camera_origin(&self) -> &str {
        &self.inner.camera_origin
    }

    /// Association statistics.
    pub fn info(&self) -> &SequenceInfo {
        &self.inner.info
    }

    /// The ground-truth trajectory of the associated frames (frames without a pose skipped).
    pub fn ground_truth(&self) -> Trajectory {
        Trajectory::new(
            self.inner
                .entries
                .iter()
                .filter_map(|e| {
                    e.world_from_cam_gt.map(|p| crate::StampedPose { timestamp_s: e.timestamp_s, world_from_cam: p })
                })
                .collect(),
        )
    }

    /// Loads frame `index` from disk, checking both images against the camera size.
    pub fn frame(&self, index: usize) -> Result<RgbdFrame> {
        let e = self.inner.entries.get(index).ok_or(IoError::FrameIndex { index, len: self.len() })?;
        let cam = &self.inner.camera;
        let cfg = &self.inner.camera_config;
        let mut rgb = read_rgb(&e.rgb_path)?;
        if self.inner.layout == Layout::ScanNet && (rgb.width(), rgb.height()) != (cam.width, cam.height) {
            // ScanNet's colour camera is larger than its depth camera: colour goes to depth's size.
            rgb = resize_area(&rgb, cam.width, cam.height);
        }
        let check = |path: &Path, w: usize, h: usize, why: &str| {
            if (w, h) != (cam.width, cam.height) {
                Err(IoError::SizeMismatch {
                    path: path.to_path_buf(),
                    got_w: w,
                    got_h: h,
                    want_w: cam.width,
                    want_h: cam.height,
                    why: why.into(),
                })
            } else {
                Ok(())
            }
        };
        check(&e.rgb_path, rgb.width(), rgb.height(), &format!("the camera ({})", self.inner.camera_origin))?;
        let depth_m = read_depth_m(&e.depth_path, cfg.depth_scale, cfg.depth_invalid)?;
        if (depth_m.width(), depth_m.height()) != (rgb.width(), rgb.height()) {
            return Err(IoError::SizeMismatch {
                path: e.depth_path.clone(),
                got_w: depth_m.width(),
                got_h: depth_m.height(),
                want_w: rgb.width(),
                want_h: rgb.height(),
                why: format!("the size of its colour image {}", e.rgb_path.display()),
            });
        }
        Ok(RgbdFrame { index, timestamp_s: e.timestamp_s, rgb, depth_m, world_from_cam_gt: e.world_from_cam_gt })
    }

    /// Iterates over all frames in order. With `read_ahead > 0`, a background thread decodes
    /// up to `read_ahead` frames ahead; only those are held in memory.
    pub fn stream(&self, read_ahead: usize) -> FrameStream {
        self.stream_range(0..self.len(), read_ahead)
    }

    /// Like [`Self::stream`] over a range of frame indices.
    pub fn stream_range(&self, range: std::ops::Range<usize>, read_ahead: usize) -> FrameStream {
        let range = range.start.min(self.len())..range.end.min(self.len());
        if read_ahead == 0 {
            return FrameStream { inner: StreamInner::Inline { seq: self.clone(), range } };
        }
        let (tx, rx) = std::sync::mpsc::sync_channel(read_ahead);
        let seq = self.clone();
        let handle = std::thread::spawn(move || {
            for i in range {
                let frame = seq.frame(i);
                let failed = frame.is_err();
                if tx.send(frame).is_err() || failed {
                    break;
                }
            }
        });
        FrameStream { inner: StreamInner::Threaded { rx, _handle: handle } }
    }
}

/// An iterator over loaded frames; see [`Sequence::stream`]. Stops after the first error.
pub struct FrameStream {
    inner: StreamInner,
}

enum StreamInner {
    Inline { seq: Sequence, range: std::ops::Range<usize> },
    Threaded { rx: std::sync::mpsc::Receiver<Result<RgbdFrame>>, _handle: std::thread::JoinHandle<()> },
}

impl Iterator for FrameStream {
    type Item = Result<RgbdFrame>;
    fn next(&mut self) -> Option<Self::Item> {
        match &mut self.inner {
            StreamInner::Inline { seq, range } => {
                let i = range.next()?;
                let f = seq.frame(i);
                if f.is_err() {
                    range.start = range.end;
                }
                Some(f)
            }
            StreamInner::Threaded { rx, .. } => rx.recv().ok(),
        }
    }
}
