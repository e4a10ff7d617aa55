//! `rodyn demo`: runs what rodyn can do today on data it makes itself.
//!
//! Until the synthetic-scene generator and the SLAM pipeline land, the demo ray-casts a small
//! textured box room along a known camera path, writes it as a TUM-layout sequence, describes it
//! with `rodyn info`, and evaluates a drifting estimate (the ground truth with a deterministic
//! random walk added) with `rodyn eval ate`, plot included.

use crate::eval_cmd::{run_ate, AlignArg, AteArgs, PairArgs};
use crate::info::{InfoArgs, SequenceArgs};
use anyhow::{bail, Context, Result};
use clap::Args;
use rodyn_geom::{Image, Mat3, Se3, So3, Vec3};
use rodyn_io::image_io::{write_gray16_png, write_rgb_png};
use rodyn_io::{write_atomic, StampedPose, Trajectory};
use std::path::{Path, PathBuf};

/// Marks a folder as written by `rodyn demo`, so a rerun may overwrite it.
const MARKER: &str = ".rodyn-demo";

#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Output folder (created; must be empty or a previous demo's output).
    #[arg(long, default_value = "rodyn-demo")]
    pub out: PathBuf,
    /// Number of frames (30 Hz).
    #[arg(long, default_value_t = 90)]
    pub frames: usize,
}

/// Axis-aligned box.
struct Aabb {
    min: Vec3,
    max: Vec3,
}

/// The room (seen from inside) and the furniture (seen from outside).
struct Scene {
    room: Aabb,
    boxes: Vec<Aabb>,
}

impl Scene {
    fn new() -> Self {
        let b = |a: [f64; 3], c: [f64; 3]| Aabb { min: Vec3::from(a), max: Vec3::from(c) };
        Self {
            room: b([-2.0, -1.2, -2.5], [2.0, 1.5, 2.5]),
            boxes: vec![
                b([-1.2, -1.2, 1.0], [0.2, -0.45, 1.8]),
                b([0.8, -1.2, -0.6], [1.4, 0.3, 0.1]),
                b([-1.9, -1.2, -2.0], [-1.5, 0.9, -0.8]),
            ],
        }
    }

    /// Distance along the ray to the first surface and the colour there.
    fn cast(&self, o: &Vec3, d: &Vec3) -> (f64, [u8; 3]) {
        // Room interior: exit distance of the box.
        let (mut t_hit, mut axis, mut id) = (f64::INFINITY, 0, 0usize);
        for k in 0..3 {
            let t = if d[k] > 0.0 { (self.room.max[k] - o[k]) / d[k] } else { (self.room.min[k] - o[k]) / d[k] };
            if t < t_hit {
                (t_hit, axis, id) = (t, k, k * 2 + usize::from(d[k] > 0.0));
            }
        }
        for (n, bx) in self.boxes.iter().enumerate() {
            let (mut t0, mut t1, mut ax) = (0.0f64, f64::INFINITY, 0);
            for k in 0..3 {
                let inv = 1.0 / d[k];
                let (mut a, mut c) = ((bx.min[k] - o[k]) * inv, (bx.max[k] - o[k]) * inv);
                if a > c {
                    std::mem::swap(&mut a, &mut c);
                }
                if a > t0 {
                    (t0, ax) = (a, k);
                }
                t1 = t1.min(c);
            }
            if t0 <= t1 && t0 > 0.0 && t0 < t_hit {
                (t_hit, axis, id) = (t0, ax, 6 + n);
            }
        }
        let p = o + d * t_hit;
        let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
        (t_hit, texture(p[u], p[v], id))
    }
}

/// A procedural texture: 0.25 m checkers tinted per surface, with finer stripes and a gradient.
fn texture(a: f64, b: f64, id: usize) -> [u8; 3] {
    const TINTS: [[f64; 3]; 9] = [
        [0.9, 0.6, 0.5],
        [0.5, 0.8, 0.6],
        [0.6, 0.6, 0.9],
        [0.9, 0.9, 0.6],
        [0.7, 0.5, 0.8],
        [0.5, 0.8, 0.9],
        [0.9, 0.4, 0.3],
        [0.3, 0.7, 0.4],
        [0.4, 0.4, 0.8],
    ];
    let checker = ((a * 4.0).floor() + (b * 4.0).floor()).rem_euclid(2.0);
    let stripes = 0.5 + 0.5 * (a * 23.0).sin() * (b * 17.0).cos();
    let shade = 0.35 + 0.4 * checker + 0.15 * stripes + 0.1 * (0.5 + 0.5 * (a * 1.3 + b * 0.7).sin());
    let tint = TINTS[id % TINTS.len()];
    tint.map(|t| (255.0 * (t * shade).clamp(0.0, 1.0)) as u8)
}

/// Camera-to-world pose at time `t_s`: a slow loop with sway, looking at the room centre.
fn camera_path(t_s: f64) -> Se3 {
    let pos = Vec3::new(0.6 * (0.4 * t_s).sin(), -0.1 + 0.1 * (1.3 * t_s).sin(), -0.8 + 0.4 * (0.4 * t_s).cos());
    let target = Vec3::new(0.4 * (0.3 * t_s).sin(), -0.3, 1.5);
    let f = (target - pos).normalize();
    let up = Vec3::new(0.0, 1.0, 0.0);
    let x = f.cross(&up).normalize();
    let y = f.cross(&x);
    Se3::new(So3::from_matrix(&Mat3::from_columns(&[x, y, f])), pos)
}

/// Tiny deterministic generator (SplitMix64) for the demo's drift.
struct SplitMix(u64);

impl SplitMix {
    fn next_f64(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E3779B97F4A7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D049BB133111EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }
}

fn prepare_out(out: &Path) -> Result<()> {
    if out.exists() {
        let mut entries = std::fs::read_dir(out).with_context(|| format!("reading {}", out.display()))?;
        if entries.next().is_some() && !out.join(MARKER).exists() {
            bail!("{} exists and is not empty (and not a previous demo output); choose another --out", out.display());
        }
    }
    for sub in ["rgb", "depth"] {
        std::fs::create_dir_all(out.join(sub)).with_context(|| format!("creating {}", out.join(sub).display()))?;
    }
    std::fs::write(out.join(MARKER), "written by rodyn demo\n")
        .with_context(|| format!("writing in {}", out.display()))?;
    Ok(())
}

pub fn run(args: &DemoArgs) -> Result<()> {
    if args.frames < 3 {
        bail!("--frames {} is too few: the demo needs at least 3", args.frames);
    }
    let out = &args.out;
    prepare_out(out)?;
    let (w, h) = (320usize, 240usize);
    let (fx, fy, cx, cy) = (260.0, 260.0, 159.5, 119.5);
    let scene = Scene::new();
    let started = std::time::Instant::now();
    let mut rgb_txt = String::from("# color images\n# timestamp filename\n");
    let mut depth_txt = String::from("# depth maps\n# timestamp filename\n");
    let mut gt = Vec::new();
    eprintln!("demo: rendering {} frames of {w}x{h} into {}", args.frames, out.display());
    for i in 0..args.frames {
        let t = 1000.0 + i as f64 / 30.0;
        let world_from_cam = camera_path(i as f64 / 30.0);
        let o = world_from_cam.translation;
        let mut depth = Image::filled(w, h, 0u16);
        let rgb = Image::from_fn(w, h, |u, v| {
            let dir_cam = Vec3::new((u as f64 - cx) / fx, (v as f64 - cy) / fy, 1.0);
            let d = world_from_cam.transform_vector(&dir_cam);
            let (t_hit, c) = scene.cast(&o, &d);
            // dir_cam has z = 1, so the ray parameter is the depth along z.
            depth[(u, v)] = (t_hit * 5000.0).round().clamp(0.0, 65535.0) as u16;
            c
        });
        let name = format!("{t:.6}.png");
        write_rgb_png(&out.join("rgb").join(&name), &rgb)?;
        write_gray16_png(&out.join("depth").join(&name), &depth)?;
        rgb_txt += &format!("{t:.6} rgb/{name}\n");
        depth_txt += &format!("{t:.6} depth/{name}\n");
        gt.push(StampedPose { timestamp_s: t, world_from_cam });
        if (i + 1) % 30 == 0 || i + 1 == args.frames {
            eprintln!("demo: {}/{} frames", i + 1, args.frames);
        }
    }
    let text_file = |name: &str, text: &str| -> Result<()> {
        write_atomic(&out.join(name), |f| f.write_all(text.as_bytes()))?;
        Ok(())
    };
    text_file("rgb.txt", &rgb_txt)?;
    text_file("depth.txt", &depth_txt)?;
    text_file(
        "camera.toml",
        &format!("# demo camera\nwidth = {w}\nheight = {h}\nfx = {fx:?}\nfy = {fy:?}\ncx = {cx}\ncy = {cy}\ndepth_scale = 5000.0\n"),
    )?;
    let gt = Trajectory::new(gt);
    gt.write_tum(out.join("groundtruth.txt"))?;
    eprintln!("demo: rendered in {:.2} s", started.elapsed().as_secs_f64());

    // A drifting estimate: random-walk error in the tangent space, plus a rigid offset of the
    // whole world (removed by the alignment).
    let mut rng = SplitMix(7);
    let mut drift = rodyn_geom::Vec6::zeros();
    let offset = Se3::exp(&rodyn_geom::Vec6::new(0.3, -0.1, 0.2, 0.05, 0.4, -0.1));
    let est = Trajectory::new(
        gt.poses
            .iter()
            .map(|p| {
                for k in 0..6 {
                    drift[k] += if k < 3 { 0.002 } else { 0.0005 } * rng.next_f64();
                }
                StampedPose { timestamp_s: p.timestamp_s, world_from_cam: offset * p.world_from_cam * Se3::exp(&drift) }
            })
            .collect(),
    );
    let est_path = out.join("estimate_drifting.txt");
    est.write_tum(&est_path)?;

    println!("== rodyn info {}", out.display());
    crate::info::run(&InfoArgs {
        seq: SequenceArgs { seq: out.clone(), camera: None, max_time_diff: 0.02, depth_scale: None },
        sample_frames: 10,
        json: false,
    })?;
    let plot = out.join("ate.png");
    println!("\n== rodyn eval ate --gt groundtruth.txt --est estimate_drifting.txt --plot ate.png");
    run_ate(&AteArgs {
        pair: PairArgs { gt: out.join("groundtruth.txt"), est: est_path, max_time_diff: 0.02, json: false },
        align: AlignArg::Se3,
        plot: Some(plot),
    })?;
    println!("\nsequence, trajectories and plot are in {}", out.display());
    Ok(())
}
