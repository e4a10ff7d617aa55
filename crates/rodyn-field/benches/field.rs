//! `cargo bench -p rodyn-field [-- --json] [-- --iters N] [-- --only tracking|mapping|render]`: ms per iteration of the map's
//! tracking (1024 rays x 85 samples, pose gradient), mapping (2048 x 85, every gradient + Adam
//! step) and render-only passes, on the workload of ../shared/bench/torch_ref.py (12 m box,
//! finest resolution 600, rays from the origin, depths uniform in [0.5, 3.5] m).

use rodyn_field::*;
use rodyn_geom::Se3;
use std::time::Instant;

/// Dense-equivalent decoder FLOPs per sample forward (2 per multiply-add):
/// geometry 80x32 + 32x16, colour 63x32 + 32x3.
const MLP_FLOPS_FWD: f64 = 2.0 * (80.0 * 32.0 + 32.0 * 16.0 + 63.0 * 32.0 + 32.0 * 3.0);

fn batch(n: usize, seed: u64) -> RayBatch {
    let mut rng = SplitMix64::new(seed, 1);
    let rays = (0..n)
        .map(|_| {
            let d = [0.3 * rng.normal(), 0.3 * rng.normal(), rng.normal().abs().max(0.05)];
            Ray {
                dir_cam: [(d[0] / d[2]) as f32, (d[1] / d[2]) as f32, 1.0],
                pose: 0,
                rgb: [rng.uniform() as f32, rng.uniform() as f32, rng.uniform() as f32],
                depth_m: (0.5 + 3.0 * rng.uniform()) as f32,
                weight: 1.0,
            }
        })
        .collect();
    RayBatch { rays, world_from_cam: vec![Se3::identity()] }
}

/// Runs `mode` on `b` for 2 warm-up and `iters` timed iterations (with the Adam step in Map
/// mode): the median ms per iteration, the last pass's stats and the timed Adam steps' ms.
fn time_pass(
    engine: &mut Engine,
    field: &mut Field,
    adam: &mut Adam,
    b: &RayBatch,
    render: &RenderConfig,
    mode: Mode,
    iters: usize,
) -> (f64, PassStats, Vec<f64>) {
    let loss = LossConfig::default();
    let (mut times, mut adam_times, mut last) = (Vec::new(), Vec::new(), PassStats::default());
    for it in 0..iters + 2 {
        let t = Instant::now();
        let Ok(stats) = engine.run(field, b, render, &loss, mode) else {
            eprintln!("pass failed");
            std::process::exit(1);
        };
        if mode == Mode::Map {
            let ta = Instant::now();
            if adam.step(field.params_mut(), &engine.grad).is_err() {
                std::process::exit(1);
            }
            if it >= 2 {
                adam_times.push(ta.elapsed().as_secs_f64() * 1e3);
            }
        }
        if it >= 2 {
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
        last = stats;
    }
    (median(times), last, adam_times)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// FMA peak of this machine: cores x 2 FMA units x 8 f32 lanes (AVX2) x 2 FLOP x GHz.
fn fma_peak_gflops(threads: usize) -> Option<(f64, f64)> {
    let text = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    let mhz: f64 = text.lines().find(|l| l.starts_with("cpu MHz"))?.split(':').nth(1)?.trim().parse().ok()?;
    let lanes = if simd_level() == "avx2+fma" { 8.0 } else { 4.0 };
    Some((mhz / 1000.0, threads as f64 * 2.0 * lanes * 2.0 * mhz / 1000.0))
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let json = args.iter().any(|a| a == "--json");
    let iters = args
        .iter()
        .position(|a| a == "--iters")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(15usize)
        .max(10);
    let bound = SceneBox { min: [-6.0; 3], max: [6.0; 3] };
    let log2: u32 = std::env::var("RODYN_BENCH_LOG2T").ok().and_then(|v| v.parse().ok()).unwrap_or(16);
    let Ok(mut field) = Field::new(FieldConfig { log2_table_size: log2, ..FieldConfig::default() }, bound) else {
        eprintln!("field construction failed");
        std::process::exit(1);
    };
    let loss = LossConfig::default();
    let threads = rayon::current_num_threads();
    let mut engine = Engine::new(threads);
    let n_params = field.params().len();
    let mut adam = Adam::for_map(&field, 0.01);

    let mut adam_times = Vec::new();
    let mut run = |mode: Mode, n_rays: usize, jitter: bool, field: &mut Field| {
        let render = RenderConfig { jitter, ..Default::default() };
        let (ms, last, adam_ms) = time_pass(&mut engine, field, &mut adam, &batch(n_rays, 0), &render, mode, iters);
        adam_times.extend(adam_ms);
        (ms, last)
    };
    // `--only render` (or tracking / mapping): that pass alone, for profiling.
    let only = args.iter().position(|a| a == "--only").and_then(|i| args.get(i + 1)).cloned();
    if let Some(which) = &only {
        let (mode, n, jitter) = match which.as_str() {
            "tracking" => (Mode::Track, 1024, false),
            "mapping" => (Mode::Map, 2048, true),
            "render" => (Mode::Render, 1024, false),
            other => {
                eprintln!("--only {other}: expected tracking, mapping or render");
                std::process::exit(2);
            }
        };
        let (ms, _) = run(mode, n, jitter, &mut field);
        println!("{which}: {ms:.2} ms/iter (median of {iters})");
        return;
    }
    let (track_ms, track_stats) = run(Mode::Track, 1024, false, &mut field);
    let (map_ms, map_stats) = run(Mode::Map, 2048, true, &mut field);
    let (render_ms, render_stats) = run(Mode::Render, 1024, false, &mut field);
    let adam_ms = median(adam_times);
    // Smoothness term on the default 63^3 lattice (mapping only; Co-SLAM adds it every mapping
    // iteration).
    let smooth_cfg = SmoothnessConfig::default();
    let mut smooth_times = Vec::new();
    for it in 0..iters + 2 {
        let Ok(lattice) = Lattice::random(&field, &smooth_cfg, it as u64) else {
            eprintln!("bad smoothness lattice");
            std::process::exit(1);
        };
        let t = Instant::now();
        if engine.smoothness(&field, &lattice, smooth_cfg.weight).is_err() {
            eprintln!("smoothness pass failed");
            std::process::exit(1);
        }
        if it >= 2 {
            smooth_times.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    let smooth_ms = median(smooth_times);
    // Dense-equivalent model FLOPs: forward; tracking adds input gradients (~1x forward);
    // mapping adds input and weight gradients (~2x forward).
    let gflops = |samples: usize, factor: f64, ms: f64| samples as f64 * MLP_FLOPS_FWD * factor / (ms * 1e-3) / 1e9;
    let track_gf = gflops(track_stats.samples, 2.0, track_ms);
    let map_gf = gflops(map_stats.samples, 3.0, map_ms);
    let render_gf = gflops(render_stats.samples, 1.0, render_ms);
    // A trained field: the sphere-in-a-box scene fitted for 300 mapping iterations of 512 rays
    // (as the fitting test), then the same tracking and mapping passes on its rays. A converged
    // map has its surface where the depth is, so a ray's samples behind the surface are skipped.
    let (trained_track_ms, trained_map_ms, trained_track_samples, trained_map_samples) = {
        let scene = rodyn_field::scenes::SphereInBox::default();
        let poses = scene.cameras(8);
        let cfg = FieldConfig { log2_table_size: 16, finest_voxel_m: 0.02, seed: 1, ..FieldConfig::default() };
        let Ok(mut field) = Field::new(cfg, SceneBox { min: [-1.1; 3], max: [1.1; 3] }) else {
            eprintln!("field construction failed");
            std::process::exit(1);
        };
        let mut adam = Adam::for_map(&field, 0.01);
        let train = RenderConfig { jitter: true, ..RenderConfig::default() };
        for it in 0..300u64 {
            let b = scene.rays(512, 1000 + it, &poses);
            if engine.run(&field, &b, &RenderConfig { seed: it, ..train.clone() }, &loss, Mode::Map).is_err() {
                std::process::exit(1);
            }
            if adam.step(field.params_mut(), &engine.grad).is_err() {
                std::process::exit(1);
            }
        }
        let mut time = |mode: Mode, n: usize, jitter: bool| {
            let r = RenderConfig { jitter, ..RenderConfig::default() };
            let (ms, s, _) = time_pass(&mut engine, &mut field, &mut adam, &scene.rays(n, 5, &poses), &r, mode, iters);
            (ms, (s.samples, s.colour_samples, s.backward_samples))
        };
        let (t, ts) = time(Mode::Track, 1024, false);
        let (m, ms) = time(Mode::Map, 2048, true);
        (t, m, ts, ms)
    };
    let peak = fma_peak_gflops(threads);
    if json {
        println!(
            "{{\"tracking_ms\":{track_ms:.3},\"mapping_ms\":{map_ms:.3},\"render_ms\":{render_ms:.3},\"adam_ms\":{adam_ms:.3},\"smoothness_ms\":{smooth_ms:.3},\"tracking_trained_ms\":{trained_track_ms:.3},\"mapping_trained_ms\":{trained_map_ms:.3},\"threads\":{threads},\
             \"simd\":\"{}\",\"tracking_gflops\":{track_gf:.2},\"mapping_gflops\":{map_gf:.2},\"render_gflops\":{render_gf:.2},\
             \"fma_peak_gflops\":{:.1},\"iters\":{iters}}}",
            simd_level(),
            peak.map_or(0.0, |p| p.1)
        );
        return;
    }
    println!("rodyn-field benchmark: {threads} threads, kernel {}, median of {iters} iterations", simd_level());
    let line = |name: &str, ms: f64, s: &PassStats, gf: f64| {
        println!(
            "  {name:<9} {ms:8.2} ms/iter  {:6.2} M samples/s  {gf:6.1} GFLOP/s (dense-equivalent)  colour ran on {:4.1}%, backward on {:4.1}% of {} samples",
            s.samples as f64 / (ms * 1e-3) / 1e6,
            100.0 * s.colour_samples as f64 / s.samples as f64,
            100.0 * s.backward_samples as f64 / s.samples as f64,
            s.samples
        );
    };
    line("tracking", track_ms, &track_stats, track_gf);
    line("mapping", map_ms, &map_stats, map_gf);
    line("render", render_ms, &render_stats, render_gf);
    println!("  (mapping includes the Adam step over all {n_params} parameters: {adam_ms:.2} ms)");
    println!("  smoothness {smooth_ms:8.2} ms per 63^3 lattice (features, total variation, table scatter)");
    println!(
        "  trained field (sphere in a box, 300 mapping iterations first): tracking {trained_track_ms:.2} ms ({:.0}% of samples evaluated, \
         colour on {:.0}% of those), mapping {trained_map_ms:.2} ms ({:.0}%, colour on {:.0}%)",
        100.0 * trained_track_samples.0 as f64 / (1024.0 * 85.0),
        100.0 * trained_track_samples.1 as f64 / trained_track_samples.0.max(1) as f64,
        100.0 * trained_map_samples.0 as f64 / (2048.0 * 85.0),
        100.0 * trained_map_samples.1 as f64 / trained_map_samples.0.max(1) as f64
    );
    if let Some((ghz, p)) = peak {
        println!("  machine FMA peak ~{p:.0} GFLOP/s ({threads} cores x 2 FMA x lanes x 2 at {ghz:.2} GHz)");
    }
}
