//! Writes a synthetic sequence in the TUM layout, with its ground truth.

use crate::error::fs_err;
use crate::mesh::{static_mesh, static_points};
use crate::preset::Preset;
use crate::preview::{contact_sheet, SheetRow};
use crate::render::{cast_frame, sense, ExactFrame, RayTable};
use crate::room::Room;
use crate::scene::{Layer, Scene};
use crate::sensor::{PixelRng, SensorConfig};
use crate::SynthError;
use rodyn_geom::{Distortion, Image, PinholeCamera, Rgb8};
use rodyn_io::image_io::{write_gray16_png, write_gray8_png, write_rgb_png};
use rodyn_io::{write_atomic, CameraConfig, StampedPose, Trajectory};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Marks a folder as written by the generator, so a rerun may replace it.
pub const MARKER: &str = ".rodyn-synth";

/// Settings of a synthetic sequence. Written, resolved, to `gt/synth.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SynthConfig {
    /// Scene preset.
    pub preset: Preset,
    /// Number of frames.
    pub frames: usize,
    /// Image width, pixels (intrinsics are TUM freiburg3's, scaled).
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// Seed of every random choice (noise, start positions, hand shake).
    pub seed: u64,
    /// Frame rate, Hz (Kinect: 30).
    pub fps: f64,
    /// Timestamp of the first frame, seconds.
    pub start_time_s: f64,
    /// Colour samples per frame over the shutter time (1 = no motion blur).
    pub motion_blur_samples: usize,
    /// Shutter time as a fraction of the frame interval (for motion blur).
    pub shutter_fraction: f64,
    /// Slow auto-exposure changes (gain 0.8-1.2 over a few seconds).
    pub exposure_changes: bool,
    /// Sensor model.
    pub sensor: SensorConfig,
}

impl SynthConfig {
    /// Defaults for a preset: 300 frames of 640x480 at 30 Hz, seed 0, Kinect-like sensor.
    pub fn new(preset: Preset) -> Self {
        Self {
            preset,
            frames: 300,
            width: 640,
            height: 480,
            seed: 0,
            fps: 30.0,
            start_time_s: 1000.0,
            motion_blur_samples: 1,
            shutter_fraction: 0.5,
            exposure_changes: false,
            sensor: SensorConfig::default(),
        }
    }

    /// Checks every value; the error names the setting.
    pub fn validate(&self) -> Result<(), SynthError> {
        let bad = |field, message: String| Err(SynthError::Config { field, message });
        if self.frames == 0 {
            return bad("frames", "must be at least 1".into());
        }
        if !(16..=4096).contains(&self.width) || !(16..=4096).contains(&self.height) {
            return bad("size", format!("{}x{} is outside 16x16 .. 4096x4096", self.width, self.height));
        }
        if !(self.fps.is_finite() && self.fps > 0.0 && self.fps <= 1000.0) {
            return bad("fps", format!("{} must be in (0, 1000] Hz", self.fps));
        }
        if !self.start_time_s.is_finite() || self.start_time_s < 0.0 {
            return bad("start_time_s", format!("{} must be a non-negative number of seconds", self.start_time_s));
        }
        if !(1..=32).contains(&self.motion_blur_samples) {
            return bad("motion_blur_samples", format!("{} must be in 1..=32", self.motion_blur_samples));
        }
        if !(0.0..=1.0).contains(&self.shutter_fraction) {
            return bad("shutter_fraction", format!("{} must be in [0, 1]", self.shutter_fraction));
        }
        self.sensor.validate()
    }

    /// The camera: TUM freiburg3 intrinsics (no distortion), scaled to the image size.
    pub fn camera(&self) -> Result<PinholeCamera, SynthError> {
        let fr3 = PinholeCamera::new(640, 480, 535.4, 539.2, 320.1, 247.6, Distortion::none())
            .map_err(|e| SynthError::Config { field: "size", message: e.to_string() })?;
        fr3.scaled(self.width, self.height).map_err(|e| SynthError::Config { field: "size", message: e.to_string() })
    }

    /// Timestamp of frame `i`.
    pub fn timestamp(&self, i: usize) -> f64 {
        self.start_time_s + i as f64 / self.fps
    }

    /// Exposure gain at `t_s` seconds into the sequence.
    pub fn gain(&self, t_s: f64) -> f64 {
        if self.exposure_changes {
            1.0 + 0.15 * (std::f64::consts::TAU * t_s / 6.0).sin() + 0.05 * (std::f64::consts::TAU * t_s / 2.3).sin()
        } else {
            1.0
        }
    }
}

/// One frame made by [`render_frame`].
pub struct SynthFrame {
    /// What the sensor recorded: colour.
    pub rgb: Image<Rgb8>,
    /// What the sensor recorded: depth (sensor units, 0 = none).
    pub depth: Image<u16>,
    /// The exact frame at the frame time (depth, labels, ...).
    pub exact: ExactFrame,
}

/// The generator's fixed state: the room, the preset's actors and camera, the camera rays.
pub struct Generator {
    cfg: SynthConfig,
    room: Room,
    scene: crate::preset::PresetScene,
    rays: RayTable,
}

impl Generator {
    /// A generator for `cfg` (validated).
    pub fn new(cfg: &SynthConfig) -> Result<Self, SynthError> {
        cfg.validate()?;
        let rays = RayTable::new(&cfg.camera()?);
        Ok(Self { cfg: cfg.clone(), room: Room::new(), scene: cfg.preset.build(cfg.seed), rays })
    }

    /// The room's static objects.
    pub fn statics(&self) -> &[crate::scene::Object] {
        &self.room.objects
    }

    /// The scene (static and moving objects) at `t_s` seconds into the sequence.
    pub fn scene_at(&self, t_s: f64) -> Scene<'_> {
        Scene { statics: &self.room.objects, dynamics: self.scene.objects(t_s) }
    }

    /// Ground-truth camera-to-world pose at `t_s` seconds into the sequence.
    pub fn world_from_cam(&self, t_s: f64) -> rodyn_geom::Se3 {
        self.scene.camera.world_from_cam(t_s)
    }

    /// `(label, name)` of the moving objects.
    pub fn labels(&self) -> Vec<(u8, &'static str)> {
        self.scene.labels()
    }

    /// Renders frame `i`.
    pub fn render_frame(&self, i: usize) -> SynthFrame {
        let t = i as f64 / self.cfg.fps;
        let exact = cast_frame(&self.scene_at(t), &self.rays, &self.world_from_cam(t), Layer::All);
        let k = self.cfg.motion_blur_samples;
        let colour = if k > 1 {
            // Average colour over the shutter time (scene and camera both move).
            let shutter = self.cfg.shutter_fraction / self.cfg.fps;
            let (w, h) = (exact.colour.width(), exact.colour.height());
            let mut acc = vec![[0f32; 3]; w * h];
            for s in 0..k {
                let ts = t + ((s as f64 + 0.5) / k as f64 - 0.5) * shutter;
                let sub = cast_frame(&self.scene_at(ts), &self.rays, &self.world_from_cam(ts), Layer::All);
                for (a, c) in acc.iter_mut().zip(sub.colour.data()) {
                    (0..3).for_each(|j| a[j] += c[j] / k as f32);
                }
            }
            Image::from_vec(w, h, acc).unwrap_or_else(|_| unreachable!("w*h buffer"))
        } else {
            exact.colour.clone()
        };
        let rng = PixelRng::new(self.cfg.seed, i as u64);
        let (rgb, depth) = sense(&exact, &colour, self.cfg.gain(t), &self.cfg.sensor, &rng);
        SynthFrame { rgb, depth, exact }
    }
}

/// What [`generate`] did.
#[derive(Clone, Debug, Serialize)]
pub struct SynthSummary {
    /// Preset name.
    pub preset: &'static str,
    /// Frames written.
    pub frames: usize,
    /// Image size.
    pub width: usize,
    /// Image size.
    pub height: usize,
    /// Median time to render a frame (ray casting and sensor model), ms.
    pub render_ms_median: f64,
    /// Median time to encode and write a frame's three PNGs, ms.
    pub write_ms_median: f64,
    /// Wall time of the whole run, s.
    pub wall_s: f64,
    /// Mean fraction of pixels covered by moving objects.
    pub masked_fraction_mean: f64,
    /// Largest fraction in one frame.
    pub masked_fraction_max: f64,
    /// Mean fraction of pixels with a depth value.
    pub valid_depth_fraction: f64,
    /// Per moving object: label, name, mean fraction of pixels.
    pub objects: Vec<(u8, String, f64)>,
    /// The contact sheet, if written.
    pub preview: Option<PathBuf>,
}

/// Prepares `out`: creates it, or accepts an empty folder or a previous generator output
/// (whose frame folders are cleared). Refuses anything else, so no user file is lost.
pub(crate) fn prepare_output(out: &Path) -> Result<(), SynthError> {
    if out.exists() {
        if !out.is_dir() {
            return Err(SynthError::Output { path: out.into(), message: "exists and is not a folder".into() });
        }
        let mut entries = std::fs::read_dir(out).map_err(|e| fs_err(out, e))?;
        if entries.next().is_some() {
            if !out.join(MARKER).exists() {
                return Err(SynthError::Output {
                    path: out.into(),
                    message: "exists, is not empty and was not written by rodyn synth; choose another --out".into(),
                });
            }
            for sub in ["rgb", "depth", "gt"] {
                let p = out.join(sub);
                if p.exists() {
                    std::fs::remove_dir_all(&p).map_err(|e| fs_err(&p, e))?;
                }
            }
        }
    }
    for sub in ["rgb", "depth", "gt/masks"] {
        let p = out.join(sub);
        std::fs::create_dir_all(&p).map_err(|e| fs_err(&p, e))?;
    }
    std::fs::write(out.join(MARKER), "written by rodyn synth\n").map_err(|e| fs_err(out, e))
}

/// Writes a small text file atomically.
pub(crate) fn text_file(path: &Path, text: &str) -> Result<(), SynthError> {
    Ok(write_atomic(path, |f| f.write_all(text.as_bytes()))?)
}

/// Writes a frame's colour, depth and mask PNGs (the three encodes in parallel).
pub(crate) fn write_frame(
    rgb: (&Path, &Image<Rgb8>),
    depth: (&Path, &Image<u16>),
    mask: (&Path, &Image<u8>),
) -> Result<(), SynthError> {
    let (a, (b, c)) = rayon::join(
        || write_rgb_png(rgb.0, rgb.1),
        || rayon::join(|| write_gray16_png(depth.0, depth.1), || write_gray8_png(mask.0, mask.1)),
    );
    a?;
    b?;
    c?;
    Ok(())
}

/// Writes `gt/objects.txt`: the label and name of each moving object, under `header`.
pub(crate) fn write_objects(out: &Path, header: &str, labels: &[(u8, &'static str)]) -> Result<(), SynthError> {
    let mut text = format!("# {header}\n");
    for (l, n) in labels {
        text += &format!("{l} {n}\n");
    }
    text_file(&out.join("gt/objects.txt"), &text)
}

/// A run's per-frame figures (times, masked and valid pixels) and the frames kept for the
/// contact sheet, shared by the generator and the compositor.
pub(crate) struct Tally {
    labels: Vec<(u8, &'static str)>,
    frames: usize,
    sheet_frames: Vec<usize>,
    sheet_rows: Vec<(Image<Rgb8>, Image<u16>, Image<u8>)>,
    render_ms: Vec<f64>,
    write_ms: Vec<f64>,
    masked_sum: f64,
    masked_max: f64,
    valid_sum: f64,
    /// Summed pixel fraction per label (index = label).
    per_label: Vec<f64>,
}

impl Tally {
    /// For `frames` frames with moving objects `labels`; keeps six frames for a contact sheet
    /// if `preview`.
    pub(crate) fn new(labels: Vec<(u8, &'static str)>, frames: usize, preview: bool) -> Self {
        let n_slots = labels.iter().map(|(l, _)| *l as usize + 1).max().unwrap_or(1);
        Self {
            labels,
            frames,
            sheet_frames: if preview { preview_indices(frames, 6) } else { vec![] },
            sheet_rows: Vec::new(),
            render_ms: Vec::with_capacity(frames),
            write_ms: Vec::with_capacity(frames),
            masked_sum: 0.0,
            masked_max: 0.0,
            valid_sum: 0.0,
            per_label: vec![0.0; n_slots],
        }
    }

    /// Frame `i` as written, with its render and write times.
    pub(crate) fn add(
        &mut self,
        i: usize,
        rgb: Image<Rgb8>,
        depth: Image<u16>,
        label: Image<u8>,
        render_ms: f64,
        write_ms: f64,
    ) {
        let px = label.data().len().max(1) as f64;
        let mut counts = vec![0usize; self.per_label.len()];
        let mut masked = 0usize;
        for &l in label.data() {
            if l != 0 {
                masked += 1;
                if let Some(c) = counts.get_mut(l as usize) {
                    *c += 1;
                }
            }
        }
        self.masked_sum += masked as f64 / px;
        self.masked_max = self.masked_max.max(masked as f64 / px);
        self.valid_sum += depth.data().iter().filter(|&&d| d > 0).count() as f64 / px;
        for (s, c) in self.per_label.iter_mut().zip(&counts) {
            *s += *c as f64 / px;
        }
        self.render_ms.push(render_ms);
        self.write_ms.push(write_ms);
        if self.sheet_frames.contains(&i) {
            self.sheet_rows.push((rgb, depth, label));
        }
    }

    /// Writes `preview.png` in `out` if frames were kept, and returns the summary.
    pub(crate) fn finish(
        self,
        out: &Path,
        (width, height): (usize, usize),
        depth_scale: f64,
        preset: Preset,
        started: Instant,
    ) -> Result<SynthSummary, SynthError> {
        let median = |mut v: Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v.get(v.len() / 2).copied().unwrap_or(0.0)
        };
        let preview = if self.sheet_rows.is_empty() {
            None
        } else {
            let rows: Vec<SheetRow> =
                self.sheet_rows.iter().map(|(rgb, depth, label)| SheetRow { rgb, depth, label }).collect();
            let p = out.join("preview.png");
            write_rgb_png(&p, &contact_sheet(&rows, 320.min(width), depth_scale))?;
            Some(p)
        };
        let n = self.frames.max(1) as f64;
        Ok(SynthSummary {
            preset: preset.name(),
            frames: self.frames,
            width,
            height,
            render_ms_median: median(self.render_ms),
            write_ms_median: median(self.write_ms),
            wall_s: started.elapsed().as_secs_f64(),
            masked_fraction_mean: self.masked_sum / n,
            masked_fraction_max: self.masked_max,
            valid_depth_fraction: self.valid_sum / n,
            objects: self
                .labels
                .iter()
                .map(|(l, name)| (*l, name.to_string(), self.per_label[*l as usize] / n))
                .collect(),
            preview,
        })
    }
}

/// Frames shown on a contact sheet of `n` rows for a sequence of `frames`.
pub fn preview_indices(frames: usize, n: usize) -> Vec<usize> {
    let n = n.min(frames).max(1);
    (0..n).map(|k| if n == 1 { 0 } else { k * (frames - 1) / (n - 1) }).collect()
}

/// Generates the sequence of `cfg` into `out`: `rgb/`, `depth/`, `rgb.txt`, `depth.txt`,
/// `groundtruth.txt`, `camera.toml`, and `gt/` (label masks and their list, object names, the
/// static mesh and points, the resolved settings). The lists are written last, so an interrupted
/// run does not look like a sequence. `progress(done, total)` is called after each frame.
pub fn generate(
    cfg: &SynthConfig,
    out: &Path,
    preview: bool,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<SynthSummary, SynthError> {
    let started = Instant::now();
    let generator = Generator::new(cfg)?;
    prepare_output(out)?;
    let camera = cfg.camera()?;
    let labels = generator.labels();
    let mut tally = Tally::new(labels.clone(), cfg.frames, preview);
    let mut rgb_txt = String::from("# color images\n# timestamp filename\n");
    let mut depth_txt = String::from("# depth maps\n# timestamp filename\n");
    let mut mask_txt = String::from(
        "# dynamic-object masks: label per pixel (0 = static), see gt/objects.txt\n# timestamp filename\n",
    );
    let mut poses = Vec::with_capacity(cfg.frames);
    for i in 0..cfg.frames {
        let t0 = Instant::now();
        let frame = generator.render_frame(i);
        let render_ms = t0.elapsed().as_secs_f64() * 1e3;
        let t1 = Instant::now();
        let stamp = cfg.timestamp(i);
        let name = format!("{stamp:.6}.png");
        let (rgb_path, depth_path, mask_path) =
            (out.join("rgb").join(&name), out.join("depth").join(&name), out.join("gt/masks").join(&name));
        write_frame((&rgb_path, &frame.rgb), (&depth_path, &frame.depth), (&mask_path, &frame.exact.label))?;
        let write_ms = t1.elapsed().as_secs_f64() * 1e3;
        rgb_txt += &format!("{stamp:.6} rgb/{name}\n");
        depth_txt += &format!("{stamp:.6} depth/{name}\n");
        mask_txt += &format!("{stamp:.6} gt/masks/{name}\n");
        poses.push(StampedPose { timestamp_s: stamp, world_from_cam: generator.world_from_cam(i as f64 / cfg.fps) });
        tally.add(i, frame.rgb, frame.depth, frame.exact.label, render_ms, write_ms);
        progress(i + 1, cfg.frames);
    }
    // Ground truth of the static scene.
    let gt = out.join("gt");
    static_mesh(generator.statics()).write(&gt.join("static_mesh.ply"))?;
    static_points(generator.statics(), 200_000, cfg.seed).write(&gt.join("static_points.ply"))?;
    write_objects(out, "label name (mask value of each moving object; 0 = static scene)", &labels)?;
    let resolved = toml::to_string(cfg).map_err(|e| SynthError::Config { field: "config", message: e.to_string() })?;
    text_file(&gt.join("synth.toml"), &format!("# resolved settings of this sequence (rodyn synth)\n{resolved}"))?;
    text_file(&gt.join("masks.txt"), &mask_txt)?;
    let cam = CameraConfig {
        width: camera.width,
        height: camera.height,
        fx: camera.fx,
        fy: camera.fy,
        cx: camera.cx,
        cy: camera.cy,
        k1: 0.0,
        k2: 0.0,
        p1: 0.0,
        p2: 0.0,
        k3: 0.0,
        depth_scale: cfg.sensor.depth_scale,
        depth_invalid: None,
    };
    text_file(
        &out.join("camera.toml"),
        &format!("# rodyn synth: TUM freiburg3 intrinsics scaled to {}x{}\n{}", cfg.width, cfg.height, cam.to_toml()),
    )?;
    Trajectory::new(poses).write_tum(out.join("groundtruth.txt"))?;
    text_file(&out.join("depth.txt"), &depth_txt)?;
    text_file(&out.join("rgb.txt"), &rgb_txt)?;
    tally.finish(out, (cfg.width, cfg.height), cfg.sensor.depth_scale, cfg.preset, started)
}
