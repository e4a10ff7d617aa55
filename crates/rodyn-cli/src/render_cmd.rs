//! `rodyn render OUT`: colour and depth images rendered from a run's saved map at given poses
//! (by default the run's own trajectory), and, with the sequence, side-by-side sheets with the
//! input frames (the paper's Fig. 3: the map fills holes and holds no people).

use crate::map_file::read_map;
use anyhow::{bail, Context, Result};
use clap::Args;
use rodyn_field::{Engine, LossConfig, Mode, Ray, RayBatch, RenderConfig};
use rodyn_geom::{Image, PinholeCamera, Rgb8, Se3};
use rodyn_io::{Sequence, SequenceOptions, Trajectory};
use std::path::{Path, PathBuf};

/// Arguments of `rodyn render`.
#[derive(Args, Debug)]
pub struct RenderArgs {
    /// A run folder (its map/ and trajectory.txt).
    pub run: PathBuf,
    /// Poses to render from (TUM trajectory; default the run's trajectory.txt).
    #[arg(long)]
    pub poses: Option<PathBuf>,
    /// Poses A..B of the trajectory (half-open; default: 6 spread over it).
    #[arg(long)]
    pub frames: Option<String>,
    /// Image size WxH (default the run's processed camera; intrinsics scaled).
    #[arg(long)]
    pub size: Option<String>,
    /// The sequence the run read (default: the one in RUN/run.json): sheets put its colour
    /// frames beside the renders.
    #[arg(long)]
    pub seq: Option<PathBuf>,
    /// Output folder (default RUN/render).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// The sequence a run read: `given`, else the one its run.json names if it is still there (a
/// note on stderr, from `tool`, if it is gone); None if neither.
pub fn recorded_sequence(run: &Path, given: Option<&Path>, tool: &str) -> Result<Option<Sequence>> {
    let recorded = std::fs::read_to_string(run.join("run.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| v["sequence"].as_str().map(PathBuf::from));
    let dir = match (given, recorded) {
        (Some(s), _) => s.to_path_buf(),
        (None, Some(r)) if r.join("rgb.txt").is_file() => r,
        (None, Some(r)) => {
            eprintln!("rodyn {tool}: {}: its sequence {} is gone (--seq to give it)", run.display(), r.display());
            return Ok(None);
        }
        (None, None) => return Ok(None),
    };
    Sequence::open(&dir, &SequenceOptions::default())
        .map(Some)
        .with_context(|| format!("opening the sequence {} of {}", dir.display(), run.display()))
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

fn parse_size(s: &str) -> Result<(usize, usize)> {
    let (w, h) = s.split_once('x').with_context(|| format!("--size {s}: expected WxH"))?;
    let (w, h): (usize, usize) =
        (w.parse().with_context(|| format!("--size {s}"))?, h.parse().with_context(|| format!("--size {s}"))?);
    if w < 8 || h < 8 || w > 4096 || h > 4096 {
        bail!("--size {s}: each side must be in 8..=4096");
    }
    Ok((w, h))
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

pub fn run(args: &RenderArgs) -> Result<()> {
    if let Some(why) = crate::run_cmd::incomplete(&args.run) {
        eprintln!("rodyn render: warning: {} is an incomplete run ({why})", args.run.display());
    }
    let map = read_map(&args.run)?;
    let traj_path = args.poses.clone().unwrap_or_else(|| args.run.join("trajectory.txt"));
    let traj = Trajectory::read_tum(&traj_path).with_context(|| format!("reading poses {}", traj_path.display()))?;
    if traj.is_empty() {
        bail!("{}: no poses", traj_path.display());
    }
    let picks: Vec<usize> = match &args.frames {
        Some(f) => crate::run_cmd::parse_frames(Some(f), traj.len())?.collect(),
        None => {
            (0..6).map(|k| k * (traj.len() - 1) / 5).collect::<std::collections::BTreeSet<_>>().into_iter().collect()
        }
    };
    let camera = match &args.size {
        Some(s) => {
            let (w, h) = parse_size(s)?;
            map.camera.scaled(w, h)?
        }
        None => map.camera,
    };
    let seq = recorded_sequence(&args.run, args.seq.as_deref(), "render")?;
    let out = args.out.clone().unwrap_or_else(|| args.run.join("render"));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let mut engine = Engine::new(0);
    for &k in &picks {
        let p = &traj.poses[k];
        let t = std::time::Instant::now();
        let (rgb, depth) = render_view(&mut engine, &map.field, &camera, &p.world_from_cam)?;
        let name = format!("{:06}", k);
        rodyn_io::image_io::write_rgb_png(&out.join(format!("{name}_rgb.png")), &rgb)?;
        // TUM's depth units (1/5000 m), so the PNG reads as the sequence's own depth images.
        let units = Image::from_fn(depth.width(), depth.height(), |x, y| {
            (depth[(x, y)] * 5000.0).round().clamp(0.0, 65535.0) as u16
        });
        rodyn_io::image_io::write_gray16_png(&out.join(format!("{name}_depth.png")), &units)?;
        // The sheet: input colour (nearest frame in time, resized) | render | rendered depth.
        let input = match &seq {
            Some(s) => input_frame(s, p.timestamp_s, f64::INFINITY, camera.width, camera.height)?,
            None => None,
        };
        let panels: Vec<Image<Rgb8>> = input.into_iter().chain([rgb, depth_picture(&depth)]).collect();
        let sheet = side_by_side(&panels);
        rodyn_io::image_io::write_rgb_png(&out.join(format!("{name}_sheet.png")), &sheet)?;
        eprintln!("rodyn render: pose {k} ({:.6}) in {:.1} s", p.timestamp_s, t.elapsed().as_secs_f64());
    }
    eprintln!("rodyn render: {} views in {}", picks.len(), out.display());
    Ok(())
}
