//! The reference twin's analytic gradients against central finite differences in f64.
#![allow(clippy::unwrap_used)]

mod common;
use common::*;
use rodyn_field::reference::reference_pass;
use rodyn_field::*;
use rodyn_geom::{Se3, Vec6};

/// Central differences with h = 1e-6 on f64 losses of order 1e-2..1: truncation error ~h^2,
/// rounding ~1e-16/h; relative agreement to 1e-5 leaves a wide margin.
const FD_REL_TOL: f64 = 1e-5;
const FD_ABS_TOL: f64 = 1e-9;
const H: f64 = 1e-6;

fn check(name: &str, analytic: f64, numeric: f64) {
    let tol = FD_REL_TOL * analytic.abs().max(numeric.abs()) + FD_ABS_TOL;
    assert!((analytic - numeric).abs() <= tol, "{name}: analytic {analytic:e} vs numeric {numeric:e}");
}

/// Each loss term alone, then all together.
fn term_configs() -> Vec<(&'static str, LossConfig)> {
    let zero =
        LossConfig { rgb: 0.0, depth: 0.0, free_space: 0.0, sdf_middle: 0.0, sdf_tail: 0.0, ..LossConfig::default() };
    vec![
        ("rgb", LossConfig { rgb: 1.0, ..zero.clone() }),
        ("depth", LossConfig { depth: 1.0, ..zero.clone() }),
        ("depth/var", LossConfig { depth: 1.0, depth_form: DepthLoss::VarianceNormalised, ..zero.clone() }),
        ("free space", LossConfig { free_space: 10.0, ..zero.clone() }),
        ("sdf middle", LossConfig { sdf_middle: 2000.0, ..zero.clone() }),
        ("sdf tail", LossConfig { sdf_tail: 500.0, ..zero.clone() }),
        ("all", LossConfig::default()),
    ]
}

#[test]
fn parameter_gradients_match_finite_differences() {
    let field = test_field(1);
    let batch = test_batch(6, 2, 11);
    let render = small_render();
    let params: Vec<f64> = field.params().iter().map(|&p| p as f64).collect();
    for (name, loss) in term_configs() {
        let base = reference_pass(&field, &params, &batch, &render, &loss, Mode::Map).unwrap();
        assert!(base.loss.total > 0.0, "{name}: zero loss");
        // The largest-gradient table entries and decoder weights, plus a spread of others.
        let g = &base.param_grad;
        let mut idx: Vec<usize> = (0..g.len()).collect();
        idx.sort_by(|&a, &b| g[b].abs().total_cmp(&g[a].abs()));
        let mut chosen: Vec<usize> = idx[..12].to_vec();
        // Not 0 against 0: the largest entries carry a gradient (every block of them for all
        // terms together; the colour decoder has none under a geometry term alone).
        assert!(chosen.iter().all(|&i| g[i].abs() > 1e-9), "{name}: vanishing largest gradients");
        let lay = field.layout();
        for r in [&lay.w1, &lay.w2, &lay.c1, &lay.c2] {
            let mut best: Vec<usize> = r.clone().collect();
            best.sort_by(|&a, &b| g[b].abs().total_cmp(&g[a].abs()));
            if name == "all" {
                assert!(g[best[0]].abs() > 1e-9, "{name}: no gradient in decoder block {r:?}");
            }
            chosen.extend_from_slice(&best[..3]);
            chosen.push(r.start + (r.end - r.start) / 3);
        }
        for &i in &chosen {
            let mut p = params.clone();
            p[i] += H;
            let lp = reference_pass(&field, &p, &batch, &render, &loss, Mode::Render).unwrap().loss.total;
            p[i] -= 2.0 * H;
            let lm = reference_pass(&field, &p, &batch, &render, &loss, Mode::Render).unwrap().loss.total;
            check(&format!("{name} param {i}"), g[i], (lp - lm) / (2.0 * H));
        }
    }
}

#[test]
fn pose_gradients_match_finite_differences() {
    let field = test_field(2);
    let batch = test_batch(6, 2, 5);
    let render = small_render();
    let params: Vec<f64> = field.params().iter().map(|&p| p as f64).collect();
    for (name, loss) in term_configs() {
        let base = reference_pass(&field, &params, &batch, &render, &loss, Mode::Track).unwrap();
        for pose in 0..batch.world_from_cam.len() {
            let largest = base.pose_grad[pose].iter().fold(0.0f64, |m, g| m.max(g.abs()));
            assert!(largest > 1e-9, "{name} pose {pose}: no pose gradient");
            for k in 0..6 {
                let mut d = Vec6::zeros();
                d[k] = H;
                let moved = |sign: f64| {
                    let mut b = batch.clone();
                    b.world_from_cam[pose] = Se3::exp(&(d * sign)) * b.world_from_cam[pose];
                    reference_pass(&field, &params, &b, &render, &loss, Mode::Render).unwrap().loss.total
                };
                let numeric = (moved(1.0) - moved(-1.0)) / (2.0 * H);
                check(&format!("{name} pose {pose} dof {k}"), base.pose_grad[pose][k], numeric);
            }
        }
    }
}

#[test]
fn render_mode_has_no_gradients_and_same_loss() {
    let field = test_field(3);
    let batch = test_batch(4, 1, 2);
    let params: Vec<f64> = field.params().iter().map(|&p| p as f64).collect();
    let a = reference_pass(&field, &params, &batch, &small_render(), &LossConfig::default(), Mode::Render).unwrap();
    let b = reference_pass(&field, &params, &batch, &small_render(), &LossConfig::default(), Mode::Map).unwrap();
    assert!(a.param_grad.is_empty());
    assert_eq!(a.loss, b.loss);
    assert_eq!(a.renders, b.renders);
}

#[test]
fn smoothness_gradient_matches_finite_differences() {
    use rodyn_field::smoothness::smoothness_reference;
    let field = test_field(3);
    let params: Vec<f64> = field.params().iter().map(|&p| p as f64).collect();
    // 5^3 points 3 cm apart: several cells of the fine levels, one of the coarse ones.
    let lattice = Lattice { origin_m: [-0.31, 0.12, 0.27], spacing_m: 0.03, n: 5 };
    let weight = 1.0;
    let (loss, grad) = smoothness_reference(&field, &params, &lattice, weight);
    assert!(loss > 0.0);
    let lay = field.layout();
    assert!(grad[lay.decoders()].iter().all(|&g| g == 0.0), "no decoder gradient");
    let mut idx: Vec<usize> = lay.grid.clone().collect();
    idx.sort_by(|&a, &b| grad[b].abs().total_cmp(&grad[a].abs()));
    assert!(idx[..16].iter().all(|&i| grad[i].abs() > 1e-9), "vanishing largest smoothness gradients");
    let mut chosen = idx[..16].to_vec();
    chosen.extend(idx.iter().step_by(idx.len() / 8).take(8));
    for &i in &chosen {
        let mut p = params.clone();
        p[i] += H;
        let lp = smoothness_reference(&field, &p, &lattice, weight).0;
        p[i] -= 2.0 * H;
        let lm = smoothness_reference(&field, &p, &lattice, weight).0;
        check(&format!("smoothness param {i}"), grad[i], (lp - lm) / (2.0 * H));
    }
}
