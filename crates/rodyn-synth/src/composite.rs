//! Composite mode: the moving objects of a preset inserted into a real static sequence with
//! ground-truth poses, z-tested against its real depth. Only covered pixels change; their mask
//! labels are written, giving real backgrounds with exact motion masks.
//!
//! Placement: the real world frame has no known floor, so the preset's layout (a room frame with
//! z up and the camera standing at (0, -1.8, 1.35) looking along +y) is anchored to the mean
//! ground-truth camera: its position, its mean "up" (minus the camera y axis) and its mean viewing
//! direction made horizontal. The standing point is moved along the view so that the walker who
//! crosses the view does so at 0.85 x the scene's median depth (clamped to 1.3-1.6 m, so the walker who comes closest stays beyond ~0.6 m): in front
//! of a desk scene, not behind its far wall.

use crate::error::fs_err;
use crate::generate::{prepare_output, text_file, write_frame, write_objects, SynthSummary, Tally};
use crate::preset::Preset;
use crate::render::{cast_frame, sense, RayTable};
use crate::scene::{Layer, Scene};
use crate::sensor::{PixelRng, SensorConfig};
use crate::SynthError;
use rodyn_geom::{Image, Mat3, Se3, So3, Vec3};
use rodyn_io::image_io::{read_depth_raw, read_rgb, write_gray8_png};
use rodyn_io::{Sequence, SequenceOptions};
use std::path::Path;
use std::time::Instant;

/// Settings of a composite run.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct CompositeConfig {
    /// Preset whose actors are inserted (its camera motion is ignored: the real one is used).
    pub preset: Preset,
    /// Seed of the noise and the actors' start positions.
    pub seed: u64,
    /// Use at most this many frames (those with ground truth), all if `None`.
    pub frames: Option<usize>,
    /// Sensor model for the inserted pixels (the depth scale is the sequence's).
    pub sensor: SensorConfig,
}

/// The rigid motion from the preset's room frame to the sequence's world frame (see the module
/// docs); `median_depth_m` is the real scene's median depth. Errors name the sequence `real`.
pub(crate) fn anchor(real: &Path, poses: &[Se3], median_depth_m: f64) -> Result<Se3, SynthError> {
    let bad = |message: &str| Err(SynthError::Composite { path: real.to_path_buf(), message: message.into() });
    if poses.is_empty() {
        return bad("no frame has a ground-truth pose");
    }
    let n = poses.len() as f64;
    let mean_pos = poses.iter().map(|p| p.translation).sum::<Vec3>() / n;
    let up = -poses.iter().map(|p| p.transform_vector(&Vec3::y())).sum::<Vec3>();
    let fwd = poses.iter().map(|p| p.transform_vector(&Vec3::z())).sum::<Vec3>();
    if up.norm() < 0.3 * n {
        return bad("the camera's up direction varies too much over the ground-truth poses to place a floor");
    }
    let up = up.normalize();
    let fwd = fwd - up * fwd.dot(&up);
    if fwd.norm() < 1e-6 {
        return bad("the camera looks straight up or down on average over the ground-truth poses");
    }
    let fwd = fwd.normalize();
    let right = fwd.cross(&up);
    let world_from_room_rot = Mat3::from_columns(&[right, fwd, up]);
    // The crossing walker's path is at room y = -0.2.
    let crossing_m = if median_depth_m.is_finite() { (0.85 * median_depth_m).clamp(1.3, 1.6) } else { 1.6 };
    let base_in_room = Vec3::new(0.0, -0.2 - crossing_m, 1.35);
    Ok(Se3::new(So3::from_matrix(&world_from_room_rot), mean_pos - world_from_room_rot * base_in_room))
}

/// Composites `cfg.preset`'s actors into the real sequence at `real`, writing to `out`.
pub fn composite(
    real: &Path,
    cfg: &CompositeConfig,
    out: &Path,
    preview: bool,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<SynthSummary, SynthError> {
    let started = Instant::now();
    cfg.sensor.validate()?;
    if cfg.frames == Some(0) {
        return Err(SynthError::Config { field: "frames", message: "must be at least 1".into() });
    }
    let seq = Sequence::open(real, &SequenceOptions::default())?;
    let bad = |m: String| SynthError::Composite { path: real.to_path_buf(), message: m };
    let mut entries: Vec<_> = seq.entries().iter().filter(|e| e.world_from_cam_gt.is_some()).cloned().collect();
    if entries.is_empty() {
        return Err(bad("no frame has a ground-truth pose within the association tolerance (groundtruth.txt)".into()));
    }
    if let Some(n) = cfg.frames {
        entries.truncate(n);
    }
    let poses: Vec<Se3> = entries.iter().filter_map(|e| e.world_from_cam_gt).collect();
    // Median real depth over up to 8 frames spread over the used part.
    let mut depths = Vec::new();
    for e in entries.iter().step_by((entries.len() / 8).max(1)).take(8) {
        let d = read_depth_raw(&e.depth_path)?;
        depths.extend(
            d.data().iter().step_by(7).filter(|&&v| v > 0).map(|&v| v as f64 / seq.camera_config().depth_scale),
        );
    }
    depths.sort_by(f64::total_cmp);
    let median_depth = depths.get(depths.len() / 2).copied().unwrap_or(f64::NAN);
    let world_from_room = anchor(real, &poses, median_depth)?;
    if out.canonicalize().ok().is_some_and(|o| real.canonicalize().ok().is_some_and(|r| o == r)) {
        return Err(SynthError::Output {
            path: out.into(),
            message: "is the real sequence itself; choose another --out".into(),
        });
    }
    prepare_output(out)?;
    let camera = *seq.camera();
    let rays = RayTable::new(&camera);
    let scale = seq.camera_config().depth_scale;
    let sensor = SensorConfig { depth_scale: scale, ..cfg.sensor.clone() };
    let actors = cfg.preset.build(cfg.seed);
    let labels = actors.labels();
    let t_first = entries[0].timestamp_s;
    let mut tally = Tally::new(labels.clone(), entries.len(), preview);
    let (mut rgb_txt, mut depth_txt) = (
        String::from("# color images (composite)\n# timestamp filename\n"),
        String::from("# depth maps (composite)\n# timestamp filename\n"),
    );
    let mut mask_txt = String::from(
        "# dynamic-object masks: label per pixel (0 = real static scene), see gt/objects.txt\n# timestamp filename\n",
    );
    for (i, e) in entries.iter().enumerate() {
        let t0 = Instant::now();
        let world_from_cam = e.world_from_cam_gt.unwrap_or_else(Se3::identity);
        let dynamics =
            actors.objects(e.timestamp_s - t_first).iter().map(|o| o.transformed(&world_from_room)).collect();
        let scene = Scene { statics: &[], dynamics };
        let exact = cast_frame(&scene, &rays, &world_from_cam, Layer::Dynamic);
        let rng = PixelRng::new(cfg.seed, i as u64);
        let (obj_rgb, obj_depth) = sense(&exact, &exact.colour, 1.0, &sensor, &rng);
        let mut rgb = read_rgb(&e.rgb_path)?;
        let mut depth = read_depth_raw(&e.depth_path)?;
        for (what, w, h, path) in [
            ("colour", rgb.width(), rgb.height(), &e.rgb_path),
            ("depth", depth.width(), depth.height(), &e.depth_path),
        ] {
            if (w, h) != (camera.width, camera.height) {
                return Err(bad(format!(
                    "{what} image {} is {w}x{h}, the camera is {}x{}",
                    path.display(),
                    camera.width,
                    camera.height
                )));
            }
        }
        let mut label = Image::filled(camera.width, camera.height, 0u8);
        let mut covered = 0usize;
        for idx in 0..camera.width * camera.height {
            let z = exact.depth_m.data()[idx];
            let real_raw = depth.data()[idx];
            // In front of the real surface (or where the sensor saw nothing).
            if z > 0.0 && (real_raw == 0 || (z as f64) < real_raw as f64 / scale) {
                rgb.data_mut()[idx] = obj_rgb.data()[idx];
                depth.data_mut()[idx] = obj_depth.data()[idx];
                label.data_mut()[idx] = exact.label.data()[idx];
                covered += 1;
            }
        }
        let render_ms = t0.elapsed().as_secs_f64() * 1e3;
        let t1 = Instant::now();
        let file = |p: &Path| p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let (rgb_name, depth_name) = (file(&e.rgb_path), file(&e.depth_path));
        let (rgb_out, depth_out) = (out.join("rgb").join(&rgb_name), out.join("depth").join(&depth_name));
        let mask_name = format!("{:.6}.png", e.timestamp_s);
        let mask_out = out.join("gt/masks").join(&mask_name);
        if covered == 0 {
            // Untouched frame: the original files, byte for byte.
            std::fs::copy(&e.rgb_path, &rgb_out).map_err(|err| fs_err(&rgb_out, err))?;
            std::fs::copy(&e.depth_path, &depth_out).map_err(|err| fs_err(&depth_out, err))?;
            write_gray8_png(&mask_out, &label)?;
        } else {
            write_frame((&rgb_out, &rgb), (&depth_out, &depth), (&mask_out, &label))?;
        }
        let write_ms = t1.elapsed().as_secs_f64() * 1e3;
        rgb_txt += &format!("{:.6} rgb/{rgb_name}\n", e.timestamp_s);
        depth_txt += &format!("{:.6} depth/{depth_name}\n", e.depth_timestamp_s);
        mask_txt += &format!("{:.6} gt/masks/{mask_name}\n", e.timestamp_s);
        tally.add(i, rgb, depth, label, render_ms, write_ms);
        progress(i + 1, entries.len());
    }
    let gt = out.join("gt");
    write_objects(out, "label name (mask value of each inserted object; 0 = real scene)", &labels)?;
    let [tx, ty, tz, qx, qy, qz, qw] = world_from_room.to_tum();
    text_file(
        &gt.join("composite.toml"),
        &format!(
            "# rodyn synth --composite: the preset's actors inserted into a real sequence\nsource = {:?}\npreset = {:?}\nseed = {}\nframes = {}\n\
             # the presets' room frame (z up, floor at z = 0) to the sequence's world frame: tx ty tz qx qy qz qw\n\
             world_from_room = [{tx}, {ty}, {tz}, {qx}, {qy}, {qz}, {qw}]\n",
            real.display().to_string(),
            cfg.preset.name(),
            cfg.seed,
            entries.len()
        ),
    )?;
    text_file(&gt.join("masks.txt"), &mask_txt)?;
    text_file(&out.join("camera.toml"), &format!("# camera of {}\n{}", real.display(), seq.camera_config().to_toml()))?;
    let gt_src = real.join("groundtruth.txt");
    std::fs::copy(&gt_src, out.join("groundtruth.txt")).map_err(|err| fs_err(&out.join("groundtruth.txt"), err))?;
    text_file(&out.join("depth.txt"), &depth_txt)?;
    text_file(&out.join("rgb.txt"), &rgb_txt)?;
    tally.finish(out, (camera.width, camera.height), scale, cfg.preset, started)
}
