//! Views of a saved map: colour and depth rendered at a pose, the input frame nearest in time,
//! and sheets of pictures side by side.

use anyhow::{Context, Result};
use rodyn_field::{Engine, LossConfig, Mode, Ray, RayBatch, RenderConfig};
use rodyn_geom::{Image, PinholeCamera, Rgb8, Se3};
use rodyn_io::{Sequence, SequenceOptions};
use std::path::{Path, PathBuf};

/// The sequence a run read: `given`, else the one its run.json names if it still opens (a note
/// on stderr, from `tool`, if it does not); None if neither.
pub fn recorded_sequence(run: &Path, given: Option<&Path>, tool: &str) -> Result<Option<Sequence>> {
    let recorded = std::fs::read_to_string(run.join("run.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| v["sequence"].as_str().map(PathBuf::from));
    match (given, recorded) {
        (Some(s), _) => Sequence::open(s, &SequenceOptions::default())
            .map(Some)
            .with_context(|| format!("opening the sequence {} of {}", s.display(), run.display())),
        // The recorded one is a note when it no longer opens (moved, changed): the report and
        // the renders need it only for the input frames beside them.
        (None, Some(r)) => match Sequence::open(&r, &SequenceOptions::default()) {
            Ok(seq) => Ok(Some(seq)),
            Err(e) => {
                eprintln!(
                    "rodyn {tool}: {}: its sequence {} does not open ({e}; --seq to give it)",
                    run.display(),
                    r.display()
                );
                Ok(None)
            }
        },
        (None, None) => Ok(None),
    }
}

/// The colour frame of `seq` nearest in time to `timestamp_s`, if within `tolerance_s`, resized
/// to `width` x `height`.
pub fn input_frame(
    seq: &Sequence,
    timestamp_s: f64,
    tolerance_s: f64,
    width: usize,
    height: usize,
) -> Result<Option<Image<Rgb8>>> {
    let gap = |t: f64| (t - timestamp_s).abs();
    let nearest = seq
        .entries()
        .iter()
        .enumerate()
        .min_by(|a, b| gap(a.1.timestamp_s).total_cmp(&gap(b.1.timestamp_s)))
        .filter(|(_, e)| gap(e.timestamp_s) <= tolerance_s);
    match nearest {
        Some((i, _)) => Ok(Some(rodyn_vision::resize_bilinear_rgb(&seq.frame(i)?.rgb, width, height)?)),
        None => Ok(None),
    }
}

/// Renders `camera`'s image at `world_from_cam`: colour and depth (metres, 0 where nothing).
pub fn render_view(
    engine: &mut Engine,
    field: &rodyn_field::Field,
    camera: &PinholeCamera,
    world_from_cam: &Se3,
) -> Result<(Image<Rgb8>, Image<f32>)> {
    let (w, h) = (camera.width, camera.height);
    let rays: Vec<Ray> = (0..w * h)
        .map(|i| {
            let (u, v) = ((i % w) as f64, (i / w) as f64);
            let (x, y) = ((u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy);
            Ray { dir_cam: [x as f32, y as f32, 1.0], pose: 0, rgb: [0.0; 3], depth_m: 0.0, weight: 0.0 }
        })
        .collect();
    let batch = RayBatch { rays, world_from_cam: vec![*world_from_cam] };
    // No depth to place samples around: a dense comb instead (2 cm apart over 5 m), so every
    // ray has a sample within 1 cm of its surface, where the weight bell (~+-4 mm wide at the
    // code's sharpness) still has mass; the training sampler's 8 cm comb would leave stripes.
    let render = RenderConfig { n_uniform: 256, n_surface: 0, ..RenderConfig::default() };
    engine.run(field, &batch, &render, &LossConfig::default(), Mode::Render)?;
    let r = &engine.renders;
    let rgb = Image::from_fn(w, h, |x, y| {
        let c = &r[x + w * y];
        [c[0], c[1], c[2]].map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
    });
    let depth = Image::from_fn(w, h, |x, y| r[x + w * y][3].max(0.0));
    Ok((rgb, depth))
}

/// Images of one size side by side, 4 white pixels apart.
pub fn side_by_side(panels: &[Image<Rgb8>]) -> Image<Rgb8> {
    let (w, h) = panels.first().map_or((0, 0), |p| (p.width(), p.height()));
    Image::from_fn((panels.len() * (w + 4)).saturating_sub(4), h, |x, y| {
        let (i, xx) = (x / (w + 4), x % (w + 4));
        if xx >= w {
            [255, 255, 255]
        } else {
            panels[i][(xx, y)]
        }
    })
}

/// Depth as grey levels, near bright, 0..5 m.
pub fn depth_picture(d: &Image<f32>) -> Image<Rgb8> {
    Image::from_fn(d.width(), d.height(), |x, y| {
        let v = d[(x, y)];
        if v <= 0.0 {
            [0, 0, 0]
        } else {
            let g = (255.0 * (1.0 - (v / 5.0).clamp(0.0, 1.0))) as u8;
            [g, g, g]
        }
    })
}
