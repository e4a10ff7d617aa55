//! Diagnostic: does running the segmentation network on overlapping crops find small people
//! that the whole frame (squeezed to the network's 256x256) misses?
//!
//! `cargo run --release -p rodyn-cli --example seg_tiles -- RGB_DIR OUT_DIR NX NY SHARE [WHOLE]`
//!
//! For every colour image in RGB_DIR, the built-in `selfie_general` network runs on an NX x NY
//! grid of crops, each SHARE of the image's width and height (evenly spread from edge to edge,
//! so they overlap when NX * SHARE > 1), and, unless WHOLE is 0, on the whole frame; the
//! probabilities are combined by their maximum and the 0.5-mask is written to OUT_DIR under
//! the image's file name (score it with `rodyn eval masks --est OUT_DIR --gt SEQ/gt/masks`).
//! Prints the median time per frame.
//!
//! On the TUM composite (`rodyn synth --composite ../shared/data/tum_fr1_rpy_250 --preset
//! walking_xyz`), 2026-12-24, load ~2 from a SLAM run: the whole frame alone (`1 1 1.0 0`)
//! gives IoU 0.150, precision 0.217, recall 0.382 (10.4 ms per frame); with 2 x 2 crops of 60%
//! (`2 2 0.6 1`) recall rises to 0.621 but precision falls to 0.146, IoU 0.138 (49 ms): each
//! crop, seen larger, paints more of the real desk and the real person behind the monitor, who
//! is not in the composite's ground truth. Not adopted (crates/rodyn-vision/SEGMENT.md).
use anyhow::{bail, Context, Result};
use rodyn_geom::Image;
use rodyn_vision::{SegModel, SegmentConfig, Segmenter};
use std::path::{Path, PathBuf};
use std::time::Instant;

fn main() -> std::process::ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match run(&args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("seg_tiles: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(args: &[String]) -> Result<()> {
    if !(5..=6).contains(&args.len()) {
        bail!("usage: seg_tiles RGB_DIR OUT_DIR NX NY SHARE [WHOLE]  (SHARE in (0, 1]; WHOLE 0: crops only)");
    }
    let (input, out) = (Path::new(&args[0]), PathBuf::from(&args[1]));
    let nx: usize = args[2].parse().with_context(|| format!("NX: {:?} is not a count", args[2]))?;
    let ny: usize = args[3].parse().with_context(|| format!("NY: {:?} is not a count", args[3]))?;
    let share: f64 = args[4].parse().with_context(|| format!("SHARE: {:?} is not a number", args[4]))?;
    let whole = args.get(5).is_none_or(|w| w != "0");
    if nx == 0 || ny == 0 || !(share > 0.0 && share <= 1.0) {
        bail!("NX {nx}, NY {ny}, SHARE {share}: need NX, NY >= 1 and SHARE in (0, 1]");
    }
    let seg = Segmenter::new(&SegmentConfig { model: SegModel::SelfieGeneral, threshold: 0.5 })?;
    let mut files: Vec<PathBuf> = std::fs::read_dir(input)
        .with_context(|| format!("listing {}", input.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let ext = p.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
            matches!(ext.as_deref(), Some("png" | "jpg" | "jpeg"))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        bail!("{}: no PNG or JPEG images", input.display());
    }
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let mut ms = Vec::with_capacity(files.len());
    for f in &files {
        let img = rodyn_io::image_io::read_rgb(f).with_context(|| format!("reading {}", f.display()))?;
        let start = Instant::now();
        let (w, h) = (img.width(), img.height());
        let mut prob = if whole { seg.probability(&img)?.into_vec() } else { vec![0.0f32; w * h] };
        let (cw, ch) = (((w as f64 * share) as usize).max(1), ((h as f64 * share) as usize).max(1));
        let origin = |k: usize, n: usize, full: usize, size: usize| {
            if n == 1 {
                (full - size) / 2
            } else {
                k * (full - size) / (n - 1)
            }
        };
        for gy in 0..ny {
            for gx in 0..nx {
                let (x0, y0) = (origin(gx, nx, w, cw), origin(gy, ny, h, ch));
                let crop = Image::from_fn(cw, ch, |x, y| img.data()[(y0 + y) * w + x0 + x]);
                let p = seg.probability(&crop)?;
                for y in 0..ch {
                    let dst = &mut prob[(y0 + y) * w + x0..(y0 + y) * w + x0 + cw];
                    for (d, &s) in dst.iter_mut().zip(p.row(y)) {
                        *d = d.max(s);
                    }
                }
            }
        }
        ms.push(start.elapsed().as_secs_f64() * 1e3);
        let t = seg.threshold();
        let mask = Image::from_vec(w, h, prob.iter().map(|&p| if p > t { 255u8 } else { 0 }).collect())?;
        let name = f.file_name().context("image without a file name")?;
        let dst = out.join(name).with_extension("png");
        rodyn_io::image_io::write_gray8_png(&dst, &mask).with_context(|| format!("writing {}", dst.display()))?;
    }
    ms.sort_by(f64::total_cmp);
    eprintln!("{} frames, median {:.1} ms per frame", files.len(), ms[ms.len() / 2]);
    Ok(())
}
