//! `cargo bench -p rodyn-vision --bench segment`: milliseconds per frame (median and minimum of
//! several runs) of person segmentation with the built-in models on a 640x480 frame: the whole
//! call (resample, network, probability, resize back) and the network alone.
//! The frame is a seeded synthetic texture: the work does not depend on the content.

use rodyn_geom::Image;
use rodyn_vision::pattern::ValueNoise;
use rodyn_vision::segment::Kernels;
use rodyn_vision::{SegModel, SegmentConfig, Segmenter};
use std::hint::black_box;
use std::time::Instant;

/// Median and minimum wall time of `runs` calls, in ms (two warm-up calls first).
fn time_ms<T>(runs: usize, mut f: impl FnMut() -> T) -> (f64, f64) {
    black_box(f());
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

fn main() {
    let filter: Option<String> = std::env::args().skip(1).find(|a| !a.starts_with('-'));
    let want = |name: &str| filter.as_ref().is_none_or(|f| name.contains(f.as_str()));
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!(
        "rodyn-vision segment bench: {} rayon threads, load average {}",
        rayon::current_num_threads(),
        load.split_whitespace().take(3).collect::<Vec<_>>().join(" ")
    );
    println!("{:<40} {:>10} {:>10}", "workload", "median ms", "min ms");
    let tex = ValueNoise { seed: 5, cell_px: 20.0 };
    let frame = Image::from_fn(640, 480, |x, y| {
        let t = tex.eval(x as f64, y as f64).clamp(0.0, 255.0) as u8;
        [t, t / 2 + 60, 255 - t]
    });
    for (name, model) in [("selfie_general", SegModel::SelfieGeneral), ("selfie_landscape", SegModel::SelfieLandscape)]
    {
        let seg = match Segmenter::new(&SegmentConfig { model, threshold: 0.5 }) {
            Ok(s) => s,
            Err(e) => {
                eprintln!("{name}: {e}");
                continue;
            }
        };
        let label = format!("{name} 640x480 probability");
        if want(&label) {
            let (m, lo) = time_ms(30, || seg.probability(&frame));
            println!("{label:<40} {m:>10.2} {lo:>10.2}");
        }
        let label = format!("{name} 640x480 mask");
        if want(&label) {
            let (m, lo) = time_ms(30, || seg.mask(&frame));
            println!("{label:<40} {m:>10.2} {lo:>10.2}");
        }
        let label = format!("{name} network only");
        if want(&label) {
            let input = seg.input_tensor(&frame);
            let net = seg.network();
            let (m, lo) = time_ms(30, || net.run(input.clone(), Kernels::Fast));
            let (w, h) = seg.input_size();
            println!("{:<40} {m:>10.2} {lo:>10.2}", format!("{label} ({w}x{h})"));
            let (m, lo) = time_ms(30, || net.run(input.clone(), Kernels::Portable));
            println!("{:<40} {m:>10.2} {lo:>10.2}", format!("{label}, portable kernels"));
        }
        for (kernels, tag) in [(Kernels::Fast, ""), (Kernels::Portable, ", portable")] {
            let label = format!("{name} network by step kind{tag}");
            if !want(&label) {
                continue;
            }
            let input = seg.input_tensor(&frame);
            let mut total: Vec<(String, Vec<f64>)> = Vec::new();
            for _ in 0..20 {
                let Ok((_, times)) = seg.network().run_profiled(input.clone(), kernels) else { break };
                for (k, t) in times {
                    match total.iter_mut().find(|(n, _)| *n == k) {
                        Some((_, v)) => v.push(t),
                        None => total.push((k, vec![t])),
                    }
                }
            }
            println!("{label} (median ms of 20 runs):");
            for (k, mut v) in total {
                v.sort_by(f64::total_cmp);
                println!("    {k:<36} {:>10.2}", v[v.len() / 2]);
            }
        }
        let label = format!("{name} resample 640x480");
        if want(&label) {
            let (m, lo) = time_ms(30, || seg.input_tensor(&frame));
            println!("{label:<40} {m:>10.2} {lo:>10.2}");
        }
    }
}
