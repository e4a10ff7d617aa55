//! The fast engine against the reference twin on the same inputs.
#![allow(clippy::unwrap_used, clippy::needless_range_loop)]

mod common;
use common::*;
use rodyn_field::reference::reference_pass;
use rodyn_field::*;

/// f32 kernels with FMA and a different summation order against f64: agreement to 1e-4
/// relative (the bound) on every loss term and on each gradient group's L2 norm.
const TWIN_REL_TOL: f64 = 1e-4;
/// Rendered colour and depth, f32 against f64: a jittered sample's f32 position is off by up to
/// ~1e-7 m, and near a zero crossing a weight moves by `k / tr` ~ 400 per metre of it, so
/// colours can differ by ~1e-5 on rays that render from one or two samples.
const RENDER_ABS_TOL: f64 = 5e-5;

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-12)
}

fn group_rel(fast: &[f32], reference: &[f64]) -> f64 {
    let diff: f64 = fast.iter().zip(reference).map(|(&a, &b)| (a as f64 - b).powi(2)).sum::<f64>().sqrt();
    let norm: f64 = reference.iter().map(|b| b * b).sum::<f64>().sqrt();
    diff / norm.max(1e-30)
}

/// Every loss term of a fast pass against the reference's (terms the reference has as 0 are
/// not compared: relative error is undefined there).
fn assert_losses_close(label: &str, fast: &LossBreakdown, reference: &LossBreakdown) {
    for (name, x, y) in [
        ("total", fast.total, reference.total),
        ("rgb", fast.rgb, reference.rgb),
        ("depth", fast.depth, reference.depth),
        ("fs", fast.free_space, reference.free_space),
        ("mid", fast.sdf_middle, reference.sdf_middle),
        ("tail", fast.sdf_tail, reference.sdf_tail),
    ] {
        if y != 0.0 {
            assert!(rel(x, y) < TWIN_REL_TOL, "{label} loss {name}: fast {x} vs reference {y}");
        }
    }
}

/// Each pose's gradient of a fast pass against the reference's, by the relative L2 error.
fn assert_pose_grads_close(label: &str, fast: &[[f64; 6]], reference: &[[f64; 6]]) {
    for (p, (f, rf)) in fast.iter().zip(reference).enumerate() {
        let diff: f64 = (0..6).map(|k| (f[k] - rf[k]).powi(2)).sum::<f64>().sqrt();
        let norm: f64 = (0..6).map(|k| rf[k] * rf[k]).sum::<f64>().sqrt();
        assert!(diff / norm < TWIN_REL_TOL, "{label} pose {p}: {f:?} vs {rf:?}");
    }
}

fn compare(render: &RenderConfig, loss: &LossConfig, workers: usize) {
    compare_kernel(render, loss, workers, Kernel::Auto);
}

fn compare_kernel(render: &RenderConfig, loss: &LossConfig, workers: usize, kernel: Kernel) {
    compare_batch(render, loss, workers, kernel, &test_batch(64, 3, 21));
}

fn compare_batch(render: &RenderConfig, loss: &LossConfig, workers: usize, kernel: Kernel, batch: &RayBatch) {
    let field = test_field(4);
    let batch = batch.clone();
    let params: Vec<f64> = field.params().iter().map(|&p| p as f64).collect();
    let r = reference_pass(&field, &params, &batch, render, loss, Mode::Map).unwrap();
    let mut engine = Engine::new(workers);
    engine.set_kernel(kernel);
    let stats = engine.run(&field, &batch, render, loss, Mode::Map).unwrap();
    assert_eq!(engine.ray_valid().collect::<Vec<_>>(), r.full, "ray roles");
    assert_losses_close("map", &stats.loss, &r.loss);
    for (i, (fr, rr)) in engine.renders.iter().zip(&r.renders).enumerate() {
        for k in 0..3 {
            assert!(
                (fr[k] as f64 - rr.0[k]).abs() < RENDER_ABS_TOL,
                "ray {i} {:?}: fast {fr:?} vs {rr:?}",
                batch.rays[i]
            );
        }
        assert!((fr[3] as f64 - rr.1).abs() < RENDER_ABS_TOL * rr.1.max(1.0), "ray {i}: {fr:?} vs {rr:?}");
    }
    let lay = field.layout();
    for (name, range) in [("grid", &lay.grid), ("w1", &lay.w1), ("w2", &lay.w2), ("c1", &lay.c1), ("c2", &lay.c2)] {
        let e = group_rel(&engine.grad[range.clone()], &r.param_grad[range.clone()]);
        assert!(e < TWIN_REL_TOL, "{name} gradient: relative error {e:e}");
    }
    assert_pose_grads_close("map", &engine.pose_grad, &r.pose_grad);
    // Tracking mode: same pose gradients, no table work.
    let mut track = Engine::new(workers);
    track.set_kernel(kernel);
    track.run(&field, &batch, render, loss, Mode::Track).unwrap();
    assert!(track.grad.is_empty());
    for (f, t) in engine.pose_grad.iter().zip(&track.pose_grad) {
        for k in 0..6 {
            assert!((f[k] - t[k]).abs() <= 1e-6 * f[k].abs().max(1e-9));
        }
    }
}

#[test]
fn fast_equals_reference_default_losses() {
    compare(&RenderConfig { near_m: 0.1, far_m: 1.9, ..Default::default() }, &LossConfig::default(), 2);
}

#[test]
fn fast_equals_reference_variance_depth_and_jitter() {
    let render = RenderConfig { near_m: 0.1, far_m: 1.9, jitter: true, seed: 5, ..Default::default() };
    let loss = LossConfig { depth_form: DepthLoss::VarianceNormalised, depth: 1.0, ..Default::default() };
    compare(&render, &loss, 3);
}

#[test]
fn fast_equals_reference_with_every_ray_role() {
    // Dropped (weight 0, depth beyond the box), counted (no depth, depth beyond far, outliers)
    // and valid rays in one batch; both no-crossing rules.
    let mut batch = test_batch(96, 3, 8);
    for (i, r) in batch.rays.iter_mut().enumerate() {
        match i % 12 {
            3 => r.weight = 0.0,
            5 => r.depth_m = 2.6,
            7 => r.depth_m = 1.88,
            _ => {}
        }
    }
    let field = test_field(4);
    let base = RenderConfig { near_m: 0.1, far_m: 1.85, jitter: true, seed: 3, ..Default::default() };
    let loss = LossConfig { outlier_factor: Some(2.0), ..Default::default() };
    let s = Engine::new(2).run(&field, &batch, &base, &loss, Mode::Render).unwrap();
    assert!(s.dropped_rays >= 16 && s.outlier_rays > 0 && s.valid_rays > 20, "{s:?}");
    for no_crossing in [NoCrossing::FirstSamples, NoCrossing::AllSamples] {
        let render = RenderConfig { no_crossing, ..base.clone() };
        compare_batch(&render, &loss, 2, Kernel::Auto, &batch);
        compare_batch(&render, &loss, 3, Kernel::Portable, &batch);
    }
    let no_filters = LossConfig { outlier_factor: None, drop_outside_box: false, ..loss };
    compare_batch(&base, &no_filters, 2, Kernel::Auto, &batch);
}

/// Fit mode (the SDF terms alone, nothing rendered) against the reference twin's Fit, on a
/// batch with every ray role, both kernels: the outlier test a Map pass would run is ignored.
#[test]
fn fit_mode_equals_reference() {
    let mut batch = test_batch(96, 3, 8);
    for (i, r) in batch.rays.iter_mut().enumerate() {
        match i % 12 {
            3 => r.weight = 0.0,
            5 => r.depth_m = 2.6,
            7 => r.depth_m = 0.0,
            _ => {}
        }
    }
    let field = test_field(4);
    let params: Vec<f64> = field.params().iter().map(|&p| p as f64).collect();
    let render = RenderConfig { near_m: 0.1, far_m: 1.85, jitter: true, seed: 3, ..Default::default() };
    let loss = LossConfig { outlier_factor: Some(2.0), ..Default::default() };
    let r = reference_pass(&field, &params, &batch, &render, &loss, Mode::Fit).unwrap();
    assert!(r.loss.free_space > 0.0 && r.loss.sdf_middle > 0.0 && r.loss.sdf_tail > 0.0);
    assert_eq!((r.loss.rgb, r.loss.depth), (0.0, 0.0));
    for (workers, kernel) in [(2, Kernel::Auto), (3, Kernel::Portable)] {
        let mut e = Engine::new(workers);
        e.set_kernel(kernel);
        let s = e.run(&field, &batch, &render, &loss, Mode::Fit).unwrap();
        assert_eq!(e.ray_valid().collect::<Vec<_>>(), r.full, "{kernel:?}: ray roles");
        assert_eq!((s.outlier_rays, s.colour_samples, s.probe_samples), (0, 0, 0), "{s:?}");
        assert_eq!((s.loss.rgb, s.loss.depth), (0.0, 0.0));
        assert_losses_close(&format!("{kernel:?} fit"), &s.loss, &r.loss);
        assert!(e.renders.iter().all(|x| *x == [0.0; 5]));
        let lay = field.layout();
        for (name, range) in [("grid", &lay.grid), ("w1", &lay.w1), ("w2", &lay.w2)] {
            let err = group_rel(&e.grad[range.clone()], &r.param_grad[range.clone()]);
            assert!(err < TWIN_REL_TOL, "{kernel:?} {name} gradient: relative error {err:e}");
        }
        // No colour term: the colour decoder gets nothing, in both.
        for range in [&lay.c1, &lay.c2] {
            assert!(e.grad[range.clone()].iter().all(|g| *g == 0.0));
            assert!(r.param_grad[range.clone()].iter().all(|g| *g == 0.0));
        }
        assert_pose_grads_close(&format!("{kernel:?} fit"), &e.pose_grad, &r.pose_grad);
    }
}

/// On a field without a surface (a map not fitted yet) a Map pass evaluates every sample of a
/// ray; Fit stops at `D + tr`, with the gradient of Map on the same terms.
#[test]
fn fit_mode_skips_what_only_the_render_needs() {
    let batch = test_batch(64, 2, 8);
    let render = RenderConfig { near_m: 0.1, far_m: 1.9, ..Default::default() };
    let mut empty = test_field(4);
    let w2 = empty.layout().w2.clone();
    for j in 0..HIDDEN {
        let w = &mut empty.params_mut()[w2.start + j * GEO_OUT];
        *w = w.abs() + 0.5;
    }
    let sdf_only = LossConfig { rgb: 0.0, depth: 0.0, outlier_factor: None, ..Default::default() };
    let mut e = Engine::new(2);
    let map = e.run(&empty, &batch, &render, &sdf_only, Mode::Map).unwrap();
    let map_grad = e.grad.clone();
    let fit = e.run(&empty, &batch, &render, &LossConfig::default(), Mode::Fit).unwrap();
    assert!(fit.samples < map.samples * 3 / 4 && fit.colour_samples == 0, "fit {fit:?} vs map {map:?}");
    assert!(rel(fit.loss.total, map.loss.total) < TWIN_REL_TOL, "{fit:?} vs {map:?}");
    let err = group_rel(&e.grad, &map_grad.iter().map(|&g| g as f64).collect::<Vec<_>>());
    assert!(err < TWIN_REL_TOL, "gradient: relative error {err:e}");
}

#[test]
fn portable_kernel_equals_reference() {
    // On an AVX2 machine Auto runs the SIMD kernel; this checks the path other CPUs take.
    let render = RenderConfig { near_m: 0.1, far_m: 1.9, jitter: true, seed: 2, ..Default::default() };
    compare_kernel(&render, &LossConfig::default(), 2, Kernel::Portable);
}

#[test]
fn same_worker_count_is_bitwise_deterministic() {
    let field = test_field(5);
    let batch = test_batch(40, 2, 3);
    let render = RenderConfig { near_m: 0.1, far_m: 1.9, jitter: true, ..Default::default() };
    let mut a = Engine::new(2);
    let mut b = Engine::new(2);
    let sa = a.run(&field, &batch, &render, &LossConfig::default(), Mode::Map).unwrap();
    let sb = b.run(&field, &batch, &render, &LossConfig::default(), Mode::Map).unwrap();
    assert_eq!(sa, sb);
    assert_eq!(a.grad, b.grad);
    assert_eq!(a.pose_grad, b.pose_grad);
}

#[test]
fn bad_batches_are_errors() {
    let field = test_field(6);
    let mut batch = test_batch(4, 1, 1);
    batch.rays[2].pose = 5;
    let mut e = Engine::new(1);
    let err = e.run(&field, &batch, &RenderConfig::default(), &LossConfig::default(), Mode::Map).unwrap_err();
    assert!(err.to_string().contains("ray 2 uses pose 5"), "{err}");
    let mut batch = test_batch(4, 1, 1);
    batch.rays[1].depth_m = f32::NAN;
    assert!(e.run(&field, &batch, &RenderConfig::default(), &LossConfig::default(), Mode::Map).is_err());
    let bad = RenderConfig { far_m: -1.0, ..Default::default() };
    assert!(e
        .run(&field, &test_batch(4, 1, 1), &bad, &LossConfig::default(), Mode::Map)
        .unwrap_err()
        .to_string()
        .contains("far"));
}

#[test]
fn smoothness_fast_equals_reference() {
    use rodyn_field::smoothness::smoothness_reference;
    let field = test_field(8);
    let params: Vec<f64> = field.params().iter().map(|&p| p as f64).collect();
    let lattice =
        Lattice::random(&field, &SmoothnessConfig { points_per_axis: 9, spacing_m: 0.05, ..Default::default() }, 4)
            .unwrap();
    let weight = 0.5;
    let (loss, grad) = smoothness_reference(&field, &params, &lattice, weight);
    for (workers, kernel) in [(1, Kernel::Auto), (2, Kernel::Auto), (3, Kernel::Portable)] {
        let mut e = Engine::new(workers);
        e.set_kernel(kernel);
        let l = e.smoothness(&field, &lattice, weight).unwrap();
        assert!(rel(l, loss) < TWIN_REL_TOL, "{workers} workers {kernel:?}: loss {l} vs {loss}");
        let g = group_rel(&e.grad[field.layout().grid.clone()], &grad[field.layout().grid.clone()]);
        assert!(g < TWIN_REL_TOL, "{workers} workers {kernel:?}: grid gradient relative error {g:e}");
        // It adds to the gradient of the pass before it.
        let before = e.grad.clone();
        e.smoothness(&field, &lattice, weight).unwrap();
        let doubled = e.grad.iter().zip(&before).map(|(a, b)| (a - 2.0 * b).abs()).fold(0.0f32, f32::max);
        assert!(doubled < 1e-6, "second call adds: {doubled}");
    }
    let bad = Engine::new(1).smoothness(&field, &Lattice { n: 1, ..lattice.clone() }, 1.0);
    assert!(bad.unwrap_err().to_string().contains("lattice"));
    assert!(SmoothnessConfig { spacing_m: 0.0, ..Default::default() }
        .validate()
        .unwrap_err()
        .to_string()
        .contains("spacing_m"));
}

#[test]
fn query_equals_reference() {
    use rodyn_field::reference::query_reference;
    let field = test_field(9);
    let params: Vec<f64> = field.params().iter().map(|&p| p as f64).collect();
    let mut rng = SplitMix64::new(4, 4);
    // Inside the box, on its faces and outside it (clamped).
    let points: Vec<[f32; 3]> = (0..300).map(|_| [0, 1, 2].map(|_| (rng.uniform() * 2.6 - 1.3) as f32)).collect();
    let p64: Vec<[f64; 3]> = points.iter().map(|p| p.map(|v| v as f64)).collect();
    let r = query_reference(&field, &params, &p64);
    for kernel in [Kernel::Auto, Kernel::Portable] {
        let mut e = Engine::new(2);
        e.set_kernel(kernel);
        let q = e.query(&field, &points, true).unwrap();
        let no_colour = e.query(&field, &points, false).unwrap();
        for ((a, b), c) in q.iter().zip(&r).zip(&no_colour) {
            assert!((a[0] as f64 - b.0).abs() < 1e-4 * b.0.abs().max(1.0), "{kernel:?}: sdf {} vs {}", a[0], b.0);
            for k in 0..3 {
                assert!((a[1 + k] as f64 - b.1[k]).abs() < 1e-5, "{kernel:?}: colour {a:?} vs {b:?}");
            }
            assert_eq!((c[0], c[1]), (a[0], 0.0));
        }
    }
}

#[test]
fn given_ratios_equal_the_probe_on_the_same_render() {
    // The ratios of a pass fed back on the same rays and poses give the same roles and loss.
    let field = test_field(4);
    let batch = test_batch(64, 3, 21);
    let render = RenderConfig { near_m: 0.1, far_m: 1.9, ..Default::default() };
    let loss = LossConfig { outlier_factor: Some(3.0), ..Default::default() };
    let mut e = Engine::new(2);
    let a = e.run(&field, &batch, &render, &loss, Mode::Track).unwrap();
    let (roles, grad) = (e.ray_valid().collect::<Vec<_>>(), e.pose_grad.clone());
    let ratios = e.last_ratios(&batch, &loss);
    let b = e.run_with_ratios(&field, &batch, &render, &loss, Mode::Track, &ratios).unwrap();
    assert!(a.outlier_rays > 0 && b.probe_samples == 0 && a.probe_samples > 0);
    assert_eq!(e.ray_valid().collect::<Vec<_>>(), roles);
    assert_eq!((a.loss, a.valid_rays), (b.loss, b.valid_rays));
    assert_eq!(e.pose_grad, grad);
    assert!(e.run_with_ratios(&field, &batch, &render, &loss, Mode::Track, &ratios[1..]).is_err());
}

/// Rays without a surface (`LossConfig::no_surface_outliers`): a field whose SDF is positive
/// everywhere (the geometry decoder's SDF row made positive: the hidden units are ReLUs) has no
/// surface along any ray, as space the map has not learned yet.
#[test]
fn rays_without_a_surface_are_outliers_under_the_rule() {
    let batch = test_batch(96, 3, 8);
    let render = RenderConfig { near_m: 0.1, far_m: 1.9, jitter: true, seed: 3, ..Default::default() };
    let code = LossConfig { outlier_factor: Some(3.0), ..Default::default() };
    let rule = LossConfig { no_surface_outliers: true, ..code.clone() };
    let mut e = Engine::new(2);
    // Every ray has a surface in the test field: the rule changes nothing, bit for bit.
    let field = test_field(4);
    let a = e.run(&field, &batch, &render, &code, Mode::Track).unwrap();
    assert!(e.ray_surface().all(|s| s) && a.outlier_rays > 0 && a.valid_rays > 20, "{a:?}");
    let (roles, grad, ratios) = (e.ray_valid().collect::<Vec<_>>(), e.pose_grad.clone(), e.last_ratios(&batch, &code));
    let b = e.run(&field, &batch, &render, &rule, Mode::Track).unwrap();
    assert_eq!((a.loss, a.valid_rays, a.outlier_rays), (b.loss, b.valid_rays, b.outlier_rays));
    assert_eq!((e.ray_valid().collect::<Vec<_>>(), &e.pose_grad), (roles, &grad));
    assert_eq!(e.last_ratios(&batch, &rule), ratios);
    // No surface anywhere.
    let mut empty = test_field(4);
    let w2 = empty.layout().w2.clone();
    for j in 0..HIDDEN {
        let w = &mut empty.params_mut()[w2.start + j * GEO_OUT];
        *w = w.abs() + 0.5;
    }
    let code_pass = e.run(&empty, &batch, &render, &code, Mode::Track).unwrap();
    assert!(e.ray_surface().all(|s| !s));
    let with_depth = code_pass.valid_rays + code_pass.outlier_rays;
    // The code's test ranks them among themselves: most stay valid.
    assert!(code_pass.valid_rays > with_depth / 2, "{code_pass:?}");
    // The rule makes every one an outlier (nothing to track against), in a probe pass and with
    // given ratios alike; the reference twin agrees.
    let rule_pass = e.run(&empty, &batch, &render, &rule, Mode::Track).unwrap();
    assert_eq!((rule_pass.valid_rays, rule_pass.outlier_rays), (0, with_depth), "{rule_pass:?}");
    assert_eq!(rule_pass.loss.total, 0.0);
    let given = e.last_ratios(&batch, &rule);
    assert!(given.iter().all(|r| *r == f32::INFINITY));
    let again = e.run_with_ratios(&empty, &batch, &render, &rule, Mode::Track, &given).unwrap();
    assert_eq!((again.valid_rays, again.outlier_rays), (0, with_depth));
    let params: Vec<f64> = empty.params().iter().map(|&p| p as f64).collect();
    let r = reference_pass(&empty, &params, &batch, &render, &rule, Mode::Track).unwrap();
    assert!(r.full.iter().all(|f| !f));
    // (Under the code's test the roles of these rays are ill-conditioned, ratios over a
    // variance of ~0, so f32 and f64 disagree near the threshold: not compared.)
}

/// The twin tests above compare the SIMD kernel only where the CPU runs it; on a machine that
/// should (scripts/test.sh sets RODYN_REQUIRE_SIMD=1 where /proc/cpuinfo lists avx2 and fma,
/// or on aarch64), a detection that fell back to the portable kernel fails here instead of
/// passing the twins silently.
#[test]
fn the_simd_kernel_runs_where_required() {
    let name = Engine::new(1).kernel_name();
    if std::env::var("RODYN_REQUIRE_SIMD").as_deref() == Ok("1") {
        assert_ne!(name, "portable", "RODYN_REQUIRE_SIMD=1 but the engine runs the portable kernel");
    }
    assert_eq!(name, simd_level());
}
