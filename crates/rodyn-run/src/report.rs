//! One self-contained HTML page of one or more runs (images embedded, no
//! network): for each run the metrics table, trajectories from above and per axis against the
//! ground truth, the error over time, time per frame, motion-mask overlays of sampled frames,
//! rendered views of the map beside the input frames, and the mesh preview; with several runs,
//! a table of them side by side first (the ablation table).

use crate::render::{depth_picture, input_frame, recorded_sequence, render_view, side_by_side};
use anyhow::{bail, Context, Result};
use rodyn_eval::{ate, AteOptions};
use rodyn_geom::{Image, Rgb8};
use rodyn_io::{Sequence, Trajectory};
use serde_json::Value;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// What a report holds beyond each run's metrics, trajectories and timing.
#[derive(Clone, Debug)]
pub struct ReportOptions {
    /// Rendered views of the map per run (0: none; each takes a few seconds).
    pub views: usize,
    /// Sampled frames with their motion-mask overlay per run.
    pub mask_frames: usize,
    /// The sequence, for runs whose run.json does not name it.
    pub seq: Option<PathBuf>,
}

impl Default for ReportOptions {
    fn default() -> Self {
        Self { views: 3, mask_frames: 4, seq: None }
    }
}

/// Standard base64 (RFC 4648) of `bytes`, for data URIs.
fn base64(bytes: &[u8]) -> String {
    const ABC: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [chunk[0], *chunk.get(1).unwrap_or(&0), *chunk.get(2).unwrap_or(&0)];
        let n = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        for k in 0..4 {
            if k <= chunk.len() {
                out.push(ABC[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// `<img>` of a PNG file, embedded.
fn img_tag(path: &Path, alt: &str) -> Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(format!("<img alt=\"{}\" src=\"data:image/png;base64,{}\">", escape(alt), base64(&bytes)))
}

pub fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// A JSON file, or `None` if it is missing or not JSON.
pub fn read_json(path: &Path) -> Option<Value> {
    std::fs::read_to_string(path).ok().and_then(|t| serde_json::from_str(&t).ok())
}

/// A number of metrics.json as text (`-` where missing).
fn metric(m: &Option<Value>, key: &str, scale: f64, digits: usize) -> String {
    m.as_ref().and_then(|m| m[key].as_f64()).map_or_else(|| "-".into(), |v| format!("{:.*}", digits, v * scale))
}

/// The colour image with its moving pixels tinted red.
fn overlay(rgb: &Image<Rgb8>, mask: &Image<u8>) -> Image<Rgb8> {
    Image::from_fn(rgb.width(), rgb.height(), |x, y| {
        let c = rgb[(x, y)];
        if mask.get(x, y).is_some_and(|&m| m != 0) {
            [(c[0] as u16 / 2 + 128) as u8, c[1] / 2, c[2] / 2]
        } else {
            c
        }
    })
}

/// Columns of the side-by-side table: (heading, metrics key, scale, digits).
const COLUMNS: [(&str, &str, f64, usize); 10] = [
    ("ATE RMSE [cm]", "ate_rmse_m", 100.0, 2),
    ("ATE max [cm]", "ate_max_m", 100.0, 2),
    ("s / frame", "seconds_per_frame", 1.0, 3),
    ("tracking [ms]", "tracking_ms_mean", 1.0, 0),
    ("mapping [ms]", "mapping_ms_mean", 1.0, 0),
    ("frame 0 [s]", "first_frame_s", 1.0, 1),
    ("memory [MB]", "peak_rss_mb", 1.0, 0),
    ("accuracy [cm]", "recon_accuracy_cm", 1.0, 2),
    ("completion ratio [%]", "recon_completion_ratio_pct", 1.0, 1),
    ("mask IoU", "mask_iou_mean", 1.0, 3),
];

/// One run's section of the page; writes its PNGs into RUN/report/.
fn run_section(run: &Path, args: &ReportOptions) -> Result<(String, Option<Value>)> {
    let dir = run.join("report");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let metrics = read_json(&run.join("metrics.json"));
    let info = read_json(&run.join("run.json"));
    let traj_path = run.join("trajectory.txt");
    let est = Trajectory::read_tum(&traj_path).with_context(|| format!("reading the run's {}", traj_path.display()))?;
    let seq = recorded_sequence(run, args.seq.as_deref(), "report")?;
    let mut html = String::new();
    let name = run.display().to_string();
    let _ = write!(html, "<section><h2>{}</h2>", escape(&name));
    if let Some(why) = crate::outputs::incomplete(run) {
        eprintln!("rodyn report: warning: {} is an incomplete run ({why})", run.display());
        let _ = write!(html, "<p class=\"warn\">An incomplete run: {}</p>", escape(&why));
    }
    if let Some(i) = &info {
        let _ = write!(
            html,
            "<p class=\"info\">sequence {} &middot; preset {} {} &middot; {} frames</p>",
            escape(i["sequence"].as_str().unwrap_or("?")),
            escape(i["preset"].as_str().unwrap_or("?")),
            if i["fast"].as_bool() == Some(true) { "(fast profile)" } else { "" },
            est.len()
        );
    }
    // The metrics table.
    html += "<table class=\"metrics\"><tr><th>metric</th><th>value</th></tr>";
    if let Some(m) = metrics.as_ref().and_then(Value::as_object) {
        for (k, v) in m {
            let text = match v.as_f64() {
                Some(x) if x.fract() != 0.0 => format!("{x:.4}"),
                _ => v.to_string(),
            };
            let _ = write!(html, "<tr><td>{}</td><td>{}</td></tr>", escape(k), escape(&text));
        }
    } else {
        html += "<tr><td colspan=\"2\">no metrics.json (run without --eval)</td></tr>";
    }
    html += "</table>";
    // Trajectory figures against the ground truth.
    let gt = seq.as_ref().map(Sequence::ground_truth).filter(|g| !g.is_empty());
    if let Some(gt) = &gt {
        html += "<h3>Trajectory and error</h3>";
        match ate(gt, &est, &AteOptions::default()) {
            Ok(r) => {
                crate::plot::ate_plot(&dir.join("ate.png"), &r)?;
                crate::plot::axes_plot(&dir.join("axes.png"), &r)?;
                html += &img_tag(&dir.join("ate.png"), "trajectories from above and error over time")?;
                html += &img_tag(&dir.join("axes.png"), "each axis against time")?;
            }
            Err(e) => {
                let _ = write!(html, "<p>no trajectory figures: {}</p>", escape(&format!("{e:#}")));
            }
        }
    }
    // Time per frame.
    if let Some(t) = read_json(&run.join("timing.json")) {
        let frames: Vec<(f64, f64, f64)> = t["frames"]
            .as_array()
            .map(|a| {
                a.iter()
                    .map(|f| {
                        let g = |k: &str| f[k].as_f64().unwrap_or(0.0);
                        (g("frame"), g("tracking_ms"), g("mapping_ms"))
                    })
                    .collect()
            })
            .unwrap_or_default();
        if frames.len() > 1 {
            crate::plot::timing_plot(&dir.join("timing.png"), &frames)?;
            html += "<h3>Time per frame</h3>";
            html += &img_tag(&dir.join("timing.png"), "tracking and mapping time per frame")?;
        }
    }
    // Motion masks over sampled frames.
    if let (Some(seq), true) = (&seq, run.join("masks").is_dir() && args.mask_frames > 0) {
        // Sampled from the masks the run wrote (its frames), matched to the colour images.
        let names = crate::mask_score::png_names(&run.join("masks"))?;
        let n = names.len();
        let picks: Vec<&String> =
            (0..args.mask_frames.min(n)).map(|k| &names[(k * 2 + 1) * n / (2 * args.mask_frames.min(n))]).collect();
        let mut tiles = String::new();
        for (j, name) in picks.into_iter().enumerate() {
            let stem = name.trim_end_matches(".png");
            let Some(i) =
                seq.entries().iter().position(|e| e.rgb_path.file_stem().is_some_and(|s| s.to_string_lossy() == stem))
            else {
                continue;
            };
            let mask_path = run.join("masks").join(name);
            let rgb = seq.frame(i)?.rgb;
            let mask = rodyn_io::image_io::read_gray8(&mask_path)?;
            let p = dir.join(format!("mask_{j}.png"));
            rodyn_io::image_io::write_rgb_png(&p, &overlay(&rgb, &mask))?;
            tiles += &img_tag(&p, &format!("motion mask of frame {i}"))?;
        }
        if !tiles.is_empty() {
            html += "<h3>Motion masks (red)</h3><div class=\"row\">";
            html += &tiles;
            html += "</div>";
        }
    }
    // Rendered views of the map beside the input.
    if args.views > 0 && run.join("map/map.toml").is_file() {
        let map = crate::map_file::read_map(run)?;
        let mut engine = rodyn_field::Engine::new(0);
        let picks: Vec<usize> = (0..args.views).map(|k| (k * 2 + 1) * est.len() / (2 * args.views)).collect();
        let mut tiles = String::new();
        for (j, &k) in picks.iter().enumerate() {
            let pose = &est.poses[k];
            let (rgb, depth) = render_view(&mut engine, &map.field, &map.camera, &pose.world_from_cam)?;
            let (w, h) = (rgb.width(), rgb.height());
            let input = match &seq {
                // The trajectory's times are the frames' own.
                Some(s) => input_frame(s, pose.timestamp_s, 1e-4, w, h)?,
                None => None,
            };
            let panels: Vec<Image<Rgb8>> = input.into_iter().chain([rgb, depth_picture(&depth)]).collect();
            let sheet = side_by_side(&panels);
            let p = dir.join(format!("view_{j}.png"));
            rodyn_io::image_io::write_rgb_png(&p, &sheet)?;
            tiles += &img_tag(&p, &format!("input, rendered colour and depth at pose {k}"))?;
        }
        html += "<h3>The map rendered at the estimated poses (input | colour | depth)</h3>";
        html += &tiles;
    }
    if run.join("mesh_preview.png").is_file() {
        html += "<h3>Mesh (from the first camera, and an overview)</h3>";
        html += &img_tag(&run.join("mesh_preview.png"), "mesh preview")?;
    }
    html += "</section>";
    Ok((html, metrics))
}

/// Writes one page of `runs` to `out` (default: RUN/report.html for one run, report.html here
/// for several), their pictures into each RUN/report/; returns the page's path.
pub fn write_report(runs: &[PathBuf], out: Option<&Path>, args: &ReportOptions) -> Result<PathBuf> {
    if args.views > 100 || args.mask_frames > 100 {
        bail!("--views {} / --mask-frames {}: at most 100 per run", args.views, args.mask_frames);
    }
    if runs.is_empty() {
        bail!("no runs to report");
    }
    for r in runs {
        if !r.join("trajectory.txt").is_file() {
            bail!("{}: not a rodyn run folder (no trajectory.txt)", r.display());
        }
    }
    let out = match (out, runs) {
        (Some(o), _) => o.to_path_buf(),
        (None, [one]) => one.join("report.html"),
        (None, _) => PathBuf::from("report.html"),
    };
    let mut sections = String::new();
    let mut rows = Vec::new();
    for r in runs {
        let (html, metrics) = run_section(r, args)?;
        sections += &html;
        rows.push((r.display().to_string(), metrics));
    }
    let mut page = String::from(
        "<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>rodyn report</title><style>\
         body{font-family:sans-serif;margin:24px;color:#222;max-width:1450px}\
         table{border-collapse:collapse;margin:8px 0}td,th{border:1px solid #bbb;padding:3px 8px;text-align:right}\
         th{background:#eef}td:first-child{text-align:left}img{max-width:100%;margin:4px 0;display:block}\
         .row{display:flex;gap:6px}.row img{width:24%}.info{color:#555}.warn{color:#a00;font-weight:bold}section{border-top:2px solid #ccd;margin-top:24px}\
         </style></head><body><h1>rodyn report</h1>",
    );
    if rows.len() > 1 {
        page += "<h2>Runs side by side</h2><table class=\"runs\"><tr><th>run</th>";
        for (h, ..) in COLUMNS {
            let _ = write!(page, "<th>{}</th>", escape(h));
        }
        page += "</tr>";
        for (name, m) in &rows {
            let _ = write!(page, "<tr><td>{}</td>", escape(name));
            for (_, key, scale, digits) in COLUMNS {
                let _ = write!(page, "<td>{}</td>", metric(m, key, scale, digits));
            }
            page += "</tr>";
        }
        page += "</table>";
    }
    page += &sections;
    page += "</body></html>\n";
    rodyn_io::write_atomic(&out, |w| w.write_all(page.as_bytes()))
        .with_context(|| format!("writing {}", out.display()))?;
    eprintln!(
        "rodyn report: {} ({} run{}, {:.1} MB)",
        out.display(),
        rows.len(),
        if rows.len() == 1 { "" } else { "s" },
        page.len() as f64 / 1e6
    );
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_rfc4648_examples() {
        for (plain, coded) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(plain.as_bytes()), coded);
        }
    }
}
