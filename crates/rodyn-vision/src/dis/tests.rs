use super::*;
use crate::pattern::ValueNoise;
use crate::rng::SplitMix64;

fn noise(w: usize, h: usize, seed: u64, cell: f64) -> Image<f32> {
    ValueNoise { seed, cell_px: cell }.render(w, h)
}

fn uniform(rng: &mut SplitMix64, lo: f32, hi: f32) -> f32 {
    lo + (hi - lo) * ((rng.next_u64() >> 40) as f32 / (1u64 << 24) as f32)
}

fn level(w: usize, h: usize, seed: u64) -> Level {
    Level::new(noise(w, h, seed, 7.0), noise(w, h, seed + 1, 7.0))
}

/// The run computes the sample position as `(x0 + u) + c`, the twin as `(x0 + c) + u`: the
/// fractional offsets differ by an f32 ulp of the position (~4e-6 px at 40 px), times an
/// intensity slope of at most 255 per pixel.
const SAMPLE_TWIN_TOLERANCE: f32 = 2e-3;

/// Densified flows: the same weighted means up to those sample differences (weights change by
/// < 1e-5 relative), on displacements of a few pixels.
const DENSIFY_TWIN_TOLERANCE_PX: f32 = 1e-4;

#[test]
fn shared_weight_runs_match_per_sample_bilinear() {
    let lv = level(40, 30, 1);
    let mut rng = SplitMix64::new(3, 0);
    let mut run = vec![0.0f32; 8];
    for _ in 0..500 {
        let (x0, y) = (rng.below(33), rng.below(30));
        let (u, v) = (uniform(&mut rng, -6.0, 6.0), uniform(&mut rng, -6.0, 6.0));
        sample_run(&lv.b, (40, 30), x0, y, u, v, &mut run);
        for (c, &s) in run.iter().enumerate() {
            let r = sample_clamped(&lv.b, 40, 30, (x0 + c) as f32 + u, y as f32 + v);
            assert!((s - r).abs() < SAMPLE_TWIN_TOLERANCE, "x0 {x0} y {y} u {u} v {v} c {c}: {s} vs {r}");
        }
    }
}

/// Scatter twin of [`densify`]: every patch adds its weighted displacement to the pixels it
/// covers, in patch order (the order the gather visits them, so sums are bit-identical).
fn densify_reference(lv: &Level, grid: &Grid, flows: &[[f32; 2]], ps: usize) -> (Vec<f32>, Vec<f32>) {
    let (w, h) = (lv.w, lv.h);
    let mut acc = vec![(0.0f32, 0.0f32, 0.0f32); w * h];
    for (j, &py) in grid.ys.iter().enumerate() {
        for (i, &px) in grid.xs.iter().enumerate() {
            let f = flows[j * grid.xs.len() + i];
            for r in 0..ps {
                for c in 0..ps {
                    let (x, y) = (px + c, py + r);
                    let b = sample_clamped(&lv.b, w, h, x as f32 + f[0], y as f32 + f[1]);
                    let wt = 1.0 / (b - lv.a[y * w + x]).abs().max(1.0);
                    let a = &mut acc[y * w + x];
                    a.0 += wt;
                    a.1 += wt * f[0];
                    a.2 += wt * f[1];
                }
            }
        }
    }
    acc.iter().map(|&(s, u, v)| if s > 0.0 { (u / s, v / s) } else { (0.0, 0.0) }).unzip()
}

#[test]
fn densify_matches_scatter_twin() {
    let lv = level(45, 37, 2);
    for (ps, stride) in [(8, 3), (8, 4), (12, 8), (5, 5)] {
        let grid = Grid { xs: patch_origins(45, ps, stride), ys: patch_origins(37, ps, stride) };
        // Every pixel covered, last patch flush with the border.
        assert_eq!(grid.xs.last().map(|x| x + ps), Some(45));
        let mut rng = SplitMix64::new(ps as u64, 1);
        let flows: Vec<[f32; 2]> = (0..grid.xs.len() * grid.ys.len())
            .map(|_| [uniform(&mut rng, -4.0, 4.0), uniform(&mut rng, -4.0, 4.0)])
            .collect();
        let fast = densify(&lv, &grid, &flows, ps);
        let slow = densify_reference(&lv, &grid, &flows, ps);
        let worst = fast
            .0
            .iter()
            .zip(&slow.0)
            .chain(fast.1.iter().zip(&slow.1))
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < DENSIFY_TWIN_TOLERANCE_PX, "ps {ps} stride {stride}: worst difference {worst}");
    }
}

/// In-place sequential red-black SOR on full-layout increments: the twin of the parallel
/// checkerboard sweeps (same per-pixel arithmetic, so results are equal).
fn sor_reference(t: &SorTerms, (w, h): (usize, usize), du: &mut [f32], dv: &mut [f32], r: &RefinementConfig) {
    for _ in 0..r.sor_iterations {
        for colour in 0..2 {
            for y in 0..h {
                for x in 0..w {
                    if (x + y) % 2 != colour {
                        continue;
                    }
                    let i = y * w + x;
                    // Missing neighbours have weight 0; read the pixel itself there.
                    let l = if x > 0 { i - 1 } else { i };
                    let rr = if x + 1 < w { i + 1 } else { i };
                    let up = if y > 0 { i - w } else { i };
                    let dn = if y + 1 < h { i + w } else { i };
                    let nb = [l, rr, up, dn];
                    let k = y * t.half + x / 2;
                    let (a, b) =
                        sor_solve(&t.c[colour], k, nb.map(|j| du[j]), nb.map(|j| dv[j]), du[i], dv[i], r.omega);
                    du[i] = a;
                    dv[i] = b;
                }
            }
        }
    }
}

#[test]
fn parallel_sor_matches_sequential_twin() {
    let (w, h) = (33, 21);
    let lv = level(w, h, 4);
    let mut rng = SplitMix64::new(9, 2);
    let u: Vec<f32> = (0..w * h).map(|_| uniform(&mut rng, -1.0, 1.0)).collect();
    let v: Vec<f32> = (0..w * h).map(|_| uniform(&mut rng, -1.0, 1.0)).collect();
    let r = RefinementConfig::default();
    let d = derivatives(&lv, &u, &v);
    let mut inc = Checker::zeros(w, h);
    let (mut du, mut dv) = (vec![0.0f32; w * h], vec![0.0f32; w * h]);
    for _ in 0..3 {
        let t = data_terms(&d, (w, h), &u, &v, &inc, &r);
        sor_sweeps(&t, (w, h), &mut inc, &r);
        // The twin starts from the same increments, in full layout.
        let mut full = Checker::zeros(w, h);
        for y in 0..h {
            for x in 0..w {
                let k = (x + y) % 2;
                full.du[k][y * full.half + x / 2] = du[y * w + x];
                full.dv[k][y * full.half + x / 2] = dv[y * w + x];
            }
        }
        let t2 = data_terms(&d, (w, h), &u, &v, &full, &r);
        sor_reference(&t2, (w, h), &mut du, &mut dv, &r);
        for y in 0..h {
            for x in 0..w {
                assert_eq!(inc.at(x, y), (du[y * w + x], dv[y * w + x]), "({x}, {y})");
            }
        }
    }
    assert!(du.iter().any(|&x| x != 0.0));
}

/// Plain inverse-compositional search of one patch: per-pixel bilinear, the textbook loop.
fn search_reference(lv: &Level, px: usize, py: usize, start: [f32; 2], iters: usize, ps: usize) -> [f32; 2] {
    let (w, h) = (lv.w, lv.h);
    let idx = |c: usize, r: usize| (py + r) * w + px + c;
    let n = (ps * ps) as f32;
    let (mut mx, mut my) = (0.0, 0.0);
    for r in 0..ps {
        for c in 0..ps {
            mx += lv.ax[idx(c, r)];
            my += lv.ay[idx(c, r)];
        }
    }
    let (mx, my) = (mx / n, my / n);
    let (mut h11, mut h12, mut h22) = (0.0f32, 0.0f32, 0.0f32);
    for r in 0..ps {
        for c in 0..ps {
            let (gx, gy) = (lv.ax[idx(c, r)] - mx, lv.ay[idx(c, r)] - my);
            h11 += gx * gx;
            h12 += gx * gy;
            h22 += gy * gy;
        }
    }
    let damp = HESSIAN_DAMPING * (h11 + h22) + HESSIAN_DAMPING_ABS;
    let (h11, h22) = (h11 + damp, h22 + damp);
    let det = h11 * h22 - h12 * h12;
    let ssd = |u: [f32; 2]| {
        let d: Vec<f32> = (0..ps * ps)
            .map(|k| {
                let (c, r) = (k % ps, k / ps);
                sample_clamped(&lv.b, w, h, (px + c) as f32 + u[0], (py + r) as f32 + u[1]) - lv.a[idx(c, r)]
            })
            .collect();
        let mean = d.iter().sum::<f32>() / n;
        (d.iter().map(|x| (x - mean) * (x - mean)).sum::<f32>(), d, mean)
    };
    let mut u = start;
    for _ in 0..iters {
        let (_, d, mean) = ssd(u);
        let (mut bx, mut by) = (0.0, 0.0);
        for (k, dk) in d.iter().enumerate() {
            let (c, r) = (k % ps, k / ps);
            bx += (lv.ax[idx(c, r)] - mx) * (dk - mean);
            by += (lv.ay[idx(c, r)] - my) * (dk - mean);
        }
        let du = (h22 * bx - h12 * by) / det;
        let dv = (-h12 * bx + h11 * by) / det;
        u = [u[0] - du, u[1] - dv];
        if du * du + dv * dv < MIN_STEP_PX * MIN_STEP_PX {
            break;
        }
    }
    if (u[0] - start[0]).hypot(u[1] - start[1]) > ps as f32 || ssd(u).0 > ssd(start).0 {
        start
    } else {
        u
    }
}

/// The fast search sums in another order (running sums vs collected residuals); a few ulps per
/// iteration over <= 25 iterations.
const SEARCH_TWIN_TOLERANCE_PX: f32 = 1e-3;

#[test]
fn patch_search_matches_textbook_twin() {
    // b is a shifted by (1.6, -0.8): searches from zero converge near it.
    let f = ValueNoise { seed: 5, cell_px: 6.0 };
    let a = f.render(48, 40);
    let b = Image::from_fn(48, 40, |x, y| f.eval(x as f64 - 1.6, y as f64 + 0.8));
    let lv = Level::new(a, b);
    let mut tpl = Template::new(8);
    let mut converged = 0;
    for (px, py) in [(10, 10), (20, 16), (30, 24), (0, 0), (40, 32)] {
        tpl.load(&lv, px, py, true);
        let fast = tpl.search(&lv, px, py, [0.0, 0.0], 25, true);
        let slow = search_reference(&lv, px, py, [0.0, 0.0], 25, 8);
        assert!(
            (fast[0] - slow[0]).abs() < SEARCH_TWIN_TOLERANCE_PX
                && (fast[1] - slow[1]).abs() < SEARCH_TWIN_TOLERANCE_PX,
            "{fast:?} vs {slow:?}"
        );
        if (fast[0] - 1.6).hypot(fast[1] + 0.8) < 0.05 {
            converged += 1;
        }
    }
    assert!(converged >= 3, "{converged} of 5 patches found the shift");
}

/// `a(x) = f(x)`, `b(x) = f(x - flow(x))` evaluated exactly from the continuous texture, for
/// a flow that varies slowly (so `a(x) = b(x + flow(x))` to first order).
fn warped_pair(
    w: usize,
    h: usize,
    seed: u64,
    cell: f64,
    flow: impl Fn(f64, f64) -> [f64; 2],
) -> (Image<f32>, Image<f32>, FlowField) {
    let f = ValueNoise { seed, cell_px: cell };
    // Exact: a(x) = f(x + flow(x)) and b = f, so a(x) = b(x + flow(x)).
    let a = Image::from_fn(w, h, |x, y| {
        let [u, v] = flow(x as f64, y as f64);
        f.eval(x as f64 + u, y as f64 + v)
    });
    let b = f.render(w, h);
    let gt = FlowField::from_fn(w, h, |x, y| {
        let [u, v] = flow(x as f64, y as f64);
        [u as f32, v as f32]
    });
    (a, b, gt)
}

/// Mean endpoint error over pixels at least `margin` from the border whose target stays in view.
fn epe(est: &FlowField, gt: &FlowField, margin: usize) -> f64 {
    let (w, h) = (gt.width(), gt.height());
    let valid = Image::from_fn(w, h, |x, y| {
        let [u, v] = gt.at(x, y);
        let (tx, ty) = (x as f32 + u, y as f32 + v);
        x >= margin
            && y >= margin
            && x + margin < w
            && y + margin < h
            && tx >= 0.0
            && ty >= 0.0
            && tx < w as f32 - 1.0
            && ty < h as f32 - 1.0
    });
    est.mean_endpoint_error(gt, Some(&valid)).unwrap().unwrap_or(f64::INFINITY)
}

/// EPE bounds (pixels) on the synthetic pairs, per preset: about 1.5-2x what each preset
/// measured here (translations: ultrafast <= 0.13, fast <= 0.06, medium <= 0.017; the smooth
/// field: 0.54, 0.48, 0.13), so a regression of the method shows while a change of rounding or
/// summation order does not.
const TRANSLATION_EPE_PX: [(DisPreset, f64); 3] =
    [(DisPreset::UltraFast, 0.3), (DisPreset::Fast, 0.15), (DisPreset::Medium, 0.05)];
const SMOOTH_EPE_PX: [(DisPreset, f64); 3] =
    [(DisPreset::UltraFast, 0.9), (DisPreset::Fast, 0.8), (DisPreset::Medium, 0.25)];

#[test]
fn known_translations_are_recovered() {
    for (t, seed) in [([3.3, -1.7], 11), ([-9.5, 6.25], 12), ([0.4, 0.2], 13)] {
        let (a, b, gt) = warped_pair(192, 144, seed, 14.0, |_, _| t);
        for (preset, bound) in TRANSLATION_EPE_PX {
            let est = dis_flow(&a, &b, &DisConfig::preset(preset)).unwrap();
            let e = epe(&est, &gt, 8);
            eprintln!("translation {t:?} {preset:?}: EPE {e:.3} px");
            assert!(e < bound, "{preset:?} t {t:?}: EPE {e:.3} px >= {bound}");
        }
    }
}

#[test]
fn smooth_flow_field_is_recovered() {
    let (w, h) = (192.0, 144.0);
    let field = |x: f64, y: f64| {
        let tau = std::f64::consts::TAU;
        [2.0 + 3.0 * (tau * x / w).sin() * (tau * y / h).cos(), -1.0 + 2.5 * (tau * (x + y) / w).cos()]
    };
    let (a, b, gt) = warped_pair(192, 144, 21, 12.0, field);
    for (preset, bound) in SMOOTH_EPE_PX {
        let est = dis_flow(&a, &b, &DisConfig::preset(preset)).unwrap();
        let e = epe(&est, &gt, 8);
        eprintln!("smooth field {preset:?}: EPE {e:.3} px");
        assert!(e < bound, "{preset:?}: EPE {e:.3} px >= {bound}");
    }
}

#[test]
fn constant_images_give_zero_flow() {
    let a = Image::filled(96, 80, 128.0f32);
    for preset in [DisPreset::UltraFast, DisPreset::Fast, DisPreset::Medium] {
        let f = dis_flow(&a, &a, &DisConfig::preset(preset)).unwrap();
        assert!(f.u().data().iter().chain(f.v().data()).all(|&x| x == 0.0), "{preset:?}");
    }
    // Different constants (a brightness change, no structure): still zero.
    let b = Image::filled(96, 80, 40.0f32);
    let f = dis_flow(&a, &b, &DisConfig::default()).unwrap();
    assert!(f.u().data().iter().chain(f.v().data()).all(|&x| x.abs() < 1e-6));
}

#[test]
fn no_nan_on_hostile_inputs_and_errors_on_bad_ones() {
    let (w, h) = (64, 48);
    let mut rng = SplitMix64::new(1, 1);
    let white_noise = Image::from_fn(w, h, |_, _| rng.below(256) as f32);
    let black = Image::filled(w, h, 0.0f32);
    let white = Image::filled(w, h, 255.0f32);
    let mut spike = black.clone();
    spike[(30, 20)] = 255.0;
    let stripes = Image::from_fn(w, h, |x, _| if x % 2 == 0 { 0.0 } else { 255.0 });
    let cases = [
        (&white_noise, &black),
        (&black, &white),
        (&spike, &black),
        (&stripes, &white_noise),
        (&white_noise, &stripes),
    ];
    for (a, b) in cases {
        for preset in [DisPreset::UltraFast, DisPreset::Fast, DisPreset::Medium] {
            let f = dis_flow(a, b, &DisConfig::preset(preset)).unwrap();
            assert!(f.u().data().iter().chain(f.v().data()).all(|x| x.is_finite()), "{preset:?}");
        }
    }
    // The smallest image a preset accepts works; smaller is an error naming the size.
    let cfg = DisConfig::preset(DisPreset::Fast);
    let tiny = noise(32, 32, 3, 5.0);
    assert!(dis_flow(&tiny, &tiny, &cfg).is_ok());
    let too_small = noise(31, 40, 3, 5.0);
    assert!(matches!(dis_flow(&too_small, &too_small, &cfg), Err(VisionError::ImageTooSmall { .. })));
    let mut nan = tiny.clone();
    nan[(3, 3)] = f32::NAN;
    assert!(matches!(dis_flow(&nan, &tiny, &cfg), Err(VisionError::NonFiniteImage { .. })));
    assert!(matches!(dis_flow(&tiny, &noise(40, 32, 3, 5.0), &cfg), Err(VisionError::SizeMismatch { .. })));
    let bad = DisConfig { patch_stride: 9, ..DisConfig::default() };
    assert!(matches!(dis_flow(&tiny, &tiny, &bad), Err(VisionError::InvalidConfig { field: "patch_stride", .. })));
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let (a, b, _) = warped_pair(128, 96, 31, 10.0, |x, _| [2.0 + x / 64.0, -1.0]);
    let cfg = DisConfig::default();
    let many = dis_flow(&a, &b, &cfg).unwrap();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let one = pool.install(|| dis_flow(&a, &b, &cfg).unwrap());
    assert_eq!(many, one);
}
