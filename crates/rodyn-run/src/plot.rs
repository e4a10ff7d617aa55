//! PNG plots (plotters on an in-memory RGB buffer, encoded with rodyn-io's PNG writer).

use anyhow::{anyhow, Result};
use plotters::prelude::*;
use rodyn_eval::AteResult;
use rodyn_geom::Image;
use std::path::Path;
use std::sync::OnceLock;

/// Font files tried for labels, first found wins (`RODYN_FONT` overrides).
const FONT_CANDIDATES: [&str; 4] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/Library/Fonts/Arial.ttf",
];

/// Registers a system font for plot labels once. False if none was found: plots are then
/// drawn without text.
fn fonts_available() -> bool {
    static FOUND: OnceLock<bool> = OnceLock::new();
    *FOUND.get_or_init(|| {
        let env = std::env::var("RODYN_FONT").ok();
        for path in env.iter().map(String::as_str).chain(FONT_CANDIDATES) {
            if let Ok(bytes) = std::fs::read(path) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return true;
                }
            }
        }
        eprintln!("warning: no TrueType font found (set RODYN_FONT); the plot has no labels");
        false
    })
}

/// Picks the two axes along which the ground truth extends most (the "from above" view).
fn top_view_axes(r: &AteResult) -> (usize, usize) {
    let mut extent = [0.0f64; 3];
    for (k, e) in extent.iter_mut().enumerate() {
        let (lo, hi) =
            r.gt_positions.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| (lo.min(p[k]), hi.max(p[k])));
        *e = hi - lo;
    }
    let smallest = (0..3).min_by(|&a, &b| extent[a].total_cmp(&extent[b])).unwrap_or(2);
    let axes: Vec<usize> = (0..3).filter(|&k| k != smallest).collect();
    (axes[0], axes[1])
}

/// Square plotting range (equal scale on both axes) covering all points.
fn square_range(points: impl Iterator<Item = (f64, f64)>) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for (x, y) in points {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    let half = 0.55 * (x1 - x0).max(y1 - y0).max(1e-3);
    let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    (cx - half..cx + half, cy - half..cy + half)
}

/// Writes the ATE figure: aligned trajectories from above (left) and error over time (right).
pub fn ate_plot(path: &Path, r: &AteResult) -> Result<()> {
    let (w, h) = (1400u32, 640u32);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    let text = fonts_available();
    let plot_err = |e: &dyn std::fmt::Display| anyhow!("drawing failed: {e}");
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(&e))?;
        let (left, right) = root.split_horizontally(h);
        let (a, b) = top_view_axes(r);
        let names = ["x", "y", "z"];
        let all = r.gt_positions.iter().chain(&r.est_positions_aligned).map(|p| (p[a], p[b]));
        let (xr, yr) = square_range(all);
        let mut cb = ChartBuilder::on(&left);
        cb.margin(20);
        if text {
            cb.caption(format!("trajectories from above ({}-{} plane)", names[a], names[b]), ("sans-serif", 22))
                .x_label_area_size(40)
                .y_label_area_size(55);
        }
        let mut chart = cb.build_cartesian_2d(xr, yr).map_err(|e| plot_err(&e))?;
        if text {
            chart
                .configure_mesh()
                .x_desc(format!("{} [m]", names[a]))
                .y_desc(format!("{} [m]", names[b]))
                .draw()
                .map_err(|e| plot_err(&e))?;
        }
        let gt_line = r.gt_positions.iter().map(|p| (p[a], p[b]));
        let est_line = r.est_positions_aligned.iter().map(|p| (p[a], p[b]));
        let gt_s = chart.draw_series(LineSeries::new(gt_line, BLACK.stroke_width(2))).map_err(|e| plot_err(&e))?;
        gt_s.label("ground truth").legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
        let blue = RGBColor(30, 100, 220);
        let est_s = chart.draw_series(LineSeries::new(est_line, blue.stroke_width(2))).map_err(|e| plot_err(&e))?;
        est_s
            .label("estimate (aligned)")
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], blue.stroke_width(2)));
        if text {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font(("sans-serif", 16))
                .draw()
                .map_err(|e| plot_err(&e))?;
        }

        let t0 = r.timestamps_s.first().copied().unwrap_or(0.0);
        let t1 = r.timestamps_s.last().copied().unwrap_or(1.0) - t0;
        let emax = r.stats.max.max(1e-6) * 1.1 * 100.0;
        let mut cb = ChartBuilder::on(&right);
        cb.margin(20);
        if text {
            cb.caption(
                format!("translation error: RMSE {:.2} cm over {} poses", r.stats.rmse * 100.0, r.stats.count),
                ("sans-serif", 22),
            )
            .x_label_area_size(40)
            .y_label_area_size(55);
        }
        let mut chart = cb.build_cartesian_2d(0.0..t1.max(1e-3), 0.0..emax).map_err(|e| plot_err(&e))?;
        if text {
            chart.configure_mesh().x_desc("time [s]").y_desc("error [cm]").draw().map_err(|e| plot_err(&e))?;
        }
        let red = RGBColor(200, 40, 40);
        let err_line = r.timestamps_s.iter().zip(&r.errors_m).map(|(t, e)| (t - t0, e * 100.0));
        chart.draw_series(LineSeries::new(err_line, red.stroke_width(2))).map_err(|e| plot_err(&e))?;
        let rmse = r.stats.rmse * 100.0;
        chart
            .draw_series(LineSeries::new([(0.0, rmse), (t1, rmse)], BLACK.mix(0.6).stroke_width(1)))
            .map_err(|e| plot_err(&e))?;
        root.present().map_err(|e| plot_err(&e))?;
    }
    let px = buf.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    let img = Image::from_vec(w as usize, h as usize, px)?;
    rodyn_io::image_io::write_rgb_png(path, &img)?;
    Ok(())
}

/// One line of a chart: its name, colour and points.
type Series<'a> = (&'a str, RGBColor, Vec<(f64, f64)>);

/// Draws `series` on one chart of `area` with axis labels.
fn line_chart<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    caption: &str,
    (x_desc, y_desc): (&str, &str),
    series: &[Series],
) -> Result<()> {
    let plot_err = |e: &dyn std::fmt::Display| anyhow!("drawing failed: {e}");
    let text = fonts_available();
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for (_, _, pts) in series {
        for &(x, y) in pts {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    if !(x0.is_finite() && y0.is_finite()) {
        return Ok(());
    }
    let pad = 0.05 * (y1 - y0).max(1e-6);
    let mut cb = ChartBuilder::on(area);
    cb.margin(12);
    if text {
        cb.caption(caption, ("sans-serif", 18)).x_label_area_size(32).y_label_area_size(55);
    }
    let mut chart = cb.build_cartesian_2d(x0..x1.max(x0 + 1e-6), (y0 - pad)..(y1 + pad)).map_err(|e| plot_err(&e))?;
    if text {
        chart.configure_mesh().x_desc(x_desc).y_desc(y_desc).draw().map_err(|e| plot_err(&e))?;
    }
    for (name, colour, pts) in series {
        let c = *colour;
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))
            .map_err(|e| plot_err(&e))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    if text && series.len() > 1 {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()
            .map_err(|e| plot_err(&e))?;
    }
    Ok(())
}

/// Renders `draw` into a `w x h` PNG at `path`.
fn png(
    path: &Path,
    (w, h): (u32, u32),
    draw: impl FnOnce(&DrawingArea<BitMapBackend, plotters::coord::Shift>) -> Result<()>,
) -> Result<()> {
    let mut buf = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow!("drawing failed: {e}"))?;
        draw(&root)?;
        root.present().map_err(|e| anyhow!("drawing failed: {e}"))?;
    }
    let px = buf.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    let img = Image::from_vec(w as usize, h as usize, px)?;
    rodyn_io::image_io::write_rgb_png(path, &img)?;
    Ok(())
}

/// Each axis of the aligned estimate and the ground truth against time (three charts).
pub fn axes_plot(path: &Path, r: &AteResult) -> Result<()> {
    let t0 = r.timestamps_s.first().copied().unwrap_or(0.0);
    png(path, (1400, 420), |root| {
        let parts = root.split_evenly((1, 3));
        for (k, area) in parts.iter().enumerate() {
            let name = ["x", "y", "z"][k];
            let gt: Vec<(f64, f64)> = r.timestamps_s.iter().zip(&r.gt_positions).map(|(t, p)| (t - t0, p[k])).collect();
            let est: Vec<(f64, f64)> =
                r.timestamps_s.iter().zip(&r.est_positions_aligned).map(|(t, p)| (t - t0, p[k])).collect();
            line_chart(
                area,
                &format!("{name} over time"),
                ("time [s]", &format!("{name} [m]")),
                &[("ground truth", BLACK, gt), ("estimate (aligned)", RGBColor(30, 100, 220), est)],
            )?;
        }
        Ok(())
    })
}

/// Tracking and mapping time per frame (frame 0's long initialisation left out of the scale).
pub fn timing_plot(path: &Path, frames: &[(f64, f64, f64)]) -> Result<()> {
    let later: Vec<&(f64, f64, f64)> = frames.iter().skip(1).collect();
    png(path, (1400, 380), |root| {
        line_chart(
            root,
            "time per frame (frame 0 not shown)",
            ("frame", "ms"),
            &[
                ("tracking", RGBColor(30, 100, 220), later.iter().map(|f| (f.0, f.1)).collect()),
                ("mapping", RGBColor(200, 90, 30), later.iter().map(|f| (f.0, f.2)).collect()),
            ],
        )
    })
}
