//! `cargo bench -p rodyn-vision [-- FILTER]`: milliseconds per call (median and minimum of
//! several runs) of Canny, the distance transform, RANSAC F estimation with the Sampson image,
//! and DIS flow per preset, at the processed TUM size (496x368) and full VGA (640x480).
//! Inputs are seeded synthetic images (value-noise texture with boxes; a camera-motion flow
//! field with a moving block), so the numbers are reproducible without data files.

use rodyn_geom::{Distortion, Image, PinholeCamera, Se3, Vec6};
use rodyn_vision::pattern::ValueNoise;
use rodyn_vision::*;
use std::hint::black_box;
use std::time::Instant;

/// Median and minimum wall time of `runs` calls, in ms (one warm-up call first).
fn time_ms<T>(runs: usize, mut f: impl FnMut() -> T) -> (f64, f64) {
    black_box(f());
    let mut t: Vec<f64> = (0..runs)
        .map(|_| {
            let start = Instant::now();
            black_box(f());
            start.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    (t[t.len() / 2], t[0])
}

/// A grey test scene: texture plus a few bright boxes (long straight edges, like furniture).
fn scene(w: usize, h: usize) -> Image<u8> {
    let tex = ValueNoise { seed: 3, cell_px: 24.0 };
    Image::from_fn(w, h, |x, y| {
        let boxed =
            [(0.1, 0.2, 0.3, 0.6), (0.5, 0.1, 0.8, 0.4), (0.6, 0.55, 0.9, 0.9)].iter().any(|&(x0, y0, x1, y1)| {
                let (u, v) = (x as f64 / w as f64, y as f64 / h as f64);
                u >= x0 && u < x1 && v >= y0 && v < y1
            });
        let t = tex.eval(x as f64, y as f64) * 0.6;
        (t + if boxed { 90.0 } else { 0.0 }).min(255.0) as u8
    })
}

fn main() {
    let filter: Option<String> = std::env::args().skip(1).find(|a| !a.starts_with('-'));
    let want = |name: &str| filter.as_ref().is_none_or(|f| name.contains(f.as_str()));
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!(
        "rodyn-vision bench: {} rayon threads, load average {}",
        rayon::current_num_threads(),
        load.split_whitespace().take(3).collect::<Vec<_>>().join(" ")
    );
    println!("{:<34} {:>10} {:>10}", "workload", "median ms", "min ms");
    for (w, h) in [(496usize, 368usize), (640, 480)] {
        let gray = scene(w, h);
        let edges = canny(&gray, &CannyConfig::tum()).unwrap_or_else(|_| Image::filled(w, h, false));
        let name = format!("canny 70/90 {w}x{h}");
        if want(&name) {
            let (m, lo) = time_ms(15, || canny(&gray, &CannyConfig::tum()));
            let n = edges.data().iter().filter(|&&e| e).count();
            println!("{name:<34} {m:>10.2} {lo:>10.2}   ({n} edge px)");
        }
        let name = format!("edt {w}x{h}");
        if want(&name) {
            let (m, lo) = time_ms(15, || DistanceField::new(&edges));
            println!("{name:<34} {m:>10.2} {lo:>10.2}");
        }
        let name = format!("edge map + edt {w}x{h}");
        if want(&name) {
            let (m, lo) = time_ms(15, || canny(&gray, &CannyConfig::tum()).map(|e| DistanceField::new(&e)));
            println!("{name:<34} {m:>10.2} {lo:>10.2}");
        }
        // Fundamental matrix on a flow field: camera motion over a bumpy wall, a moving block.
        let cam = PinholeCamera::new(
            w,
            h,
            0.8 * w as f64,
            0.8 * w as f64,
            w as f64 / 2.0,
            h as f64 / 2.0,
            Distortion::none(),
        )
        .unwrap_or_else(|_| unreachable!("valid intrinsics"));
        let b_from_a = Se3::exp(&Vec6::new(-0.05, 0.01, 0.02, 0.01, -0.015, 0.004));
        let depth = Image::from_fn(w, h, |x, y| 3.0 + (x as f32 / 40.0).sin() * (y as f32 / 30.0).cos());
        let rigid = match rigid_flow(&depth, &cam, &b_from_a) {
            Ok(r) => r.flow,
            Err(e) => panic!("rigid flow: {e}"),
        };
        let in_block = |x: usize, y: usize| x > w / 3 && x < w / 2 && y > h / 3 && y < 2 * h / 3;
        let flow = FlowField::from_fn(w, h, |x, y| {
            let [u, v] = rigid.at(x, y);
            if in_block(x, y) {
                [u + 3.0, v + 5.0]
            } else {
                [u, v]
            }
        });
        let corrs = flow_correspondences(&flow, 4, None).unwrap_or_default();
        for method in [RobustMethod::Ransac, RobustMethod::Lmeds] {
            let name = format!("F {method:?} {w}x{h} ({} corr)", corrs.len());
            if want(&name) {
                let cfg = FundamentalConfig { method, ..FundamentalConfig::default() };
                let (m, lo) = time_ms(9, || estimate_fundamental(&corrs, &cfg));
                println!("{name:<34} {m:>10.2} {lo:>10.2}");
            }
        }
        let name = format!("sampson image {w}x{h}");
        if want(&name) {
            let f = estimate_fundamental(&corrs, &FundamentalConfig::default()).map(|e| e.f).unwrap_or_default();
            let (m, lo) = time_ms(15, || sampson_image(&flow, &f));
            println!("{name:<34} {m:>10.2} {lo:>10.2}");
        }
        // DIS: a textured pair related by a smooth flow (a ~ b(x + flow)).
        let tex = ValueNoise { seed: 9, cell_px: 20.0 };
        let field = |x: f64, y: f64| [4.0 + 3.0 * (x / w as f64 * 6.0).sin(), -2.0 + 2.0 * (y / h as f64 * 5.0).cos()];
        let a = Image::from_fn(w, h, |x, y| {
            let [u, v] = field(x as f64, y as f64);
            tex.eval(x as f64 + u, y as f64 + v)
        });
        let b = tex.render(w, h);
        let gt = FlowField::from_fn(w, h, |x, y| {
            let [u, v] = field(x as f64, y as f64);
            [u as f32, v as f32]
        });
        for preset in [DisPreset::UltraFast, DisPreset::Fast, DisPreset::Medium] {
            let name = format!("dis {preset:?} {w}x{h}");
            if want(&name) {
                let cfg = DisConfig::preset(preset);
                let (m, lo) = time_ms(9, || dis_flow(&a, &b, &cfg));
                let epe = dis_flow(&a, &b, &cfg).ok().and_then(|f| f.mean_endpoint_error(&gt, None).ok().flatten());
                println!("{name:<34} {m:>10.2} {lo:>10.2}   (EPE {:.3} px)", epe.unwrap_or(f64::NAN));
            }
        }
    }
}
