//! `rodyn render OUT`: colour and depth images rendered from a run's saved map at given poses
//! (by default the run's own trajectory), and, with the sequence, side-by-side sheets with the
//! input frames (the paper's Fig. 3: the map fills holes and holds no people).

use anyhow::{bail, Context, Result};
use clap::Args;
use rodyn_field::Engine;
use rodyn_geom::{Image, Rgb8};
use rodyn_io::Trajectory;
use rodyn_run::map_file::read_map;
use rodyn_run::outputs::incomplete;
use rodyn_run::render::{depth_picture, input_frame, recorded_sequence, render_view, side_by_side};
use std::path::PathBuf;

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

fn parse_size(s: &str) -> Result<(usize, usize)> {
    let (w, h) = s.split_once('x').with_context(|| format!("--size {s}: expected WxH"))?;
    let (w, h): (usize, usize) =
        (w.parse().with_context(|| format!("--size {s}"))?, h.parse().with_context(|| format!("--size {s}"))?);
    if w < 8 || h < 8 || w > 4096 || h > 4096 {
        bail!("--size {s}: each side must be in 8..=4096");
    }
    Ok((w, h))
}

pub fn run(args: &RenderArgs) -> Result<()> {
    if let Some(why) = incomplete(&args.run) {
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
