//! The reference twin: plain f64 scalar code for the whole forward and backward pass, written
//! for obviousness, not speed. The fast kernels are checked against it; it is checked against
//! central finite differences.

use crate::config::*;
use crate::encoding::{quartic_cdf, quartic_pdf};
use crate::field::Field;
use crate::rays::{Ray, RayBatch};
use crate::rng::SplitMix64;
use crate::{FieldError, LossBreakdown};

/// Everything the reference pass computes.
#[derive(Clone, Debug, PartialEq)]
pub struct ReferencePass {
    /// Loss terms.
    pub loss: LossBreakdown,
    /// Rendered colour, depth, variance per ray.
    pub renders: Vec<([f64; 3], f64, f64)>,
    /// Gradient of the loss for every parameter (Map mode; empty otherwise).
    pub param_grad: Vec<f64>,
    /// Gradient per pose w.r.t. a left perturbation `exp(xi) * world_from_cam`, `[rho; phi]`
    /// (Track and Map modes; zeros in Render mode).
    pub pose_grad: Vec<[f64; 6]>,
    /// Per ray: it has every loss term (see [`LossConfig`]).
    pub full: Vec<bool>,
}

struct Sample {
    p: [f64; 3],
    inside: [bool; 3],
    denc: [f64; ENC_DIM],
    dgrid: [[f64; 3]; GRID_DIM],
    geo_in: [f64; GEO_IN],
    a1: [f64; HIDDEN],
    out: [f64; GEO_OUT],
    col_in: [f64; COL_IN],
    a2: [f64; HIDDEN],
    c: [f64; 3],
}

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// The field at world point `p`: encodings, both decoders, with the input derivatives.
fn eval_point(field: &Field, params: &[f64], p: [f64; 3]) -> Sample {
    let b = field.bound();
    let mut x = [0.0; 3];
    let mut inside = [false; 3];
    for k in 0..3 {
        let v = (p[k] - b.min[k]) / (b.max[k] - b.min[k]);
        inside[k] = (0.0..=1.0).contains(&v);
        x[k] = v.clamp(0.0, 1.0);
    }
    // OneBlob.
    let n = BINS as f64;
    let mut enc = [0.0; ENC_DIM];
    let mut denc = [0.0; ENC_DIM];
    for a in 0..3 {
        for k in 0..BINS {
            let ul = (k as f64 / n - x[a]) * n;
            let ur = ((k + 1) as f64 / n - x[a]) * n;
            enc[a * BINS + k] = quartic_cdf(ur) - quartic_cdf(ul);
            denc[a * BINS + k] = -n * quartic_pdf(ur) + n * quartic_pdf(ul);
        }
    }
    // Hash grid, trilinear.
    let g = &params[field.layout().grid.clone()];
    let mut grid = [0.0; GRID_DIM];
    let mut dgrid = [[0.0; 3]; GRID_DIM];
    for (l, level) in field.grid().levels.iter().enumerate() {
        let pos: Vec<f64> = x.iter().map(|v| v * level.scale + 0.5).collect();
        let p0: Vec<f64> = pos.iter().map(|v| v.floor()).collect();
        let fr: Vec<f64> = (0..3).map(|k| pos[k] - p0[k]).collect();
        for corner in 0..8 {
            let bit = |k: usize| (corner >> k) & 1 == 1;
            let c = [0, 1, 2].map(|k| p0[k] as u32 + bit(k) as u32);
            let e = level.offset + level.index(c);
            let wk = |k: usize| if bit(k) { fr[k] } else { 1.0 - fr[k] };
            let dk = |k: usize| if bit(k) { 1.0 } else { -1.0 };
            let w = wk(0) * wk(1) * wk(2);
            let dw = [dk(0) * wk(1) * wk(2), wk(0) * dk(1) * wk(2), wk(0) * wk(1) * dk(2)];
            for f in 0..FEATURES {
                let v = g[e * FEATURES + f];
                grid[l * FEATURES + f] += w * v;
                for k in 0..3 {
                    dgrid[l * FEATURES + f][k] += dw[k] * level.scale * v;
                }
            }
        }
    }
    // Geometry decoder.
    let lay = field.layout();
    let mut geo_in = [0.0; GEO_IN];
    geo_in[..ENC_DIM].copy_from_slice(&enc);
    geo_in[ENC_DIM..].copy_from_slice(&grid);
    let mut a1 = [0.0; HIDDEN];
    for (j, a) in a1.iter_mut().enumerate() {
        let h: f64 = (0..GEO_IN).map(|i| geo_in[i] * params[lay.w1.start + i * HIDDEN + j]).sum();
        *a = h.max(0.0);
    }
    let mut out = [0.0; GEO_OUT];
    for (o, v) in out.iter_mut().enumerate() {
        *v = (0..HIDDEN).map(|j| a1[j] * params[lay.w2.start + j * GEO_OUT + o]).sum();
    }
    // Colour decoder.
    let mut col_in = [0.0; COL_IN];
    col_in[..ENC_DIM].copy_from_slice(&enc);
    col_in[ENC_DIM..].copy_from_slice(&out[1..]);
    let mut a2 = [0.0; HIDDEN];
    for (j, a) in a2.iter_mut().enumerate() {
        let h: f64 = (0..COL_IN).map(|i| col_in[i] * params[lay.c1.start + i * HIDDEN + j]).sum();
        *a = h.max(0.0);
    }
    let mut c = [0.0; 3];
    for (o, v) in c.iter_mut().enumerate() {
        *v = sigmoid((0..HIDDEN).map(|j| a2[j] * params[lay.c2.start + j * 3 + o]).sum());
    }
    Sample { p, inside, denc, dgrid, geo_in, a1, out, col_in, a2, c }
}

/// The SDF (units of the truncation) and colour of the field with parameters `params` at world
/// points `points` (the twin of `Engine::query`).
pub fn query_reference(field: &Field, params: &[f64], points: &[[f64; 3]]) -> Vec<(f64, [f64; 3])> {
    points.iter().map(|&p| eval_point(field, params, p)).map(|s| (s.out[0], s.c)).collect()
}

/// Backpropagates `ds` (SDF) and `dc` (colour) of one sample into the parameter gradient
/// (if `grad` is given) and returns the gradient w.r.t. the world point.
fn backward_point(
    field: &Field,
    params: &[f64],
    s: &Sample,
    ds: f64,
    dc: [f64; 3],
    grad: Option<&mut [f64]>,
) -> [f64; 3] {
    let lay = field.layout();
    let mut grad = grad;
    // Colour decoder.
    let dz2: Vec<f64> = (0..3).map(|o| dc[o] * s.c[o] * (1.0 - s.c[o])).collect();
    let mut da2 = [0.0; HIDDEN];
    for j in 0..HIDDEN {
        if s.a2[j] > 0.0 {
            da2[j] = (0..3).map(|o| params[lay.c2.start + j * 3 + o] * dz2[o]).sum();
        }
    }
    let mut dcol_in = [0.0; COL_IN];
    for (i, d) in dcol_in.iter_mut().enumerate() {
        *d = (0..HIDDEN).map(|j| params[lay.c1.start + i * HIDDEN + j] * da2[j]).sum();
    }
    // Geometry decoder.
    let mut dout = [0.0; GEO_OUT];
    dout[0] = ds;
    dout[1..].copy_from_slice(&dcol_in[ENC_DIM..]);
    let mut da1 = [0.0; HIDDEN];
    for j in 0..HIDDEN {
        if s.a1[j] > 0.0 {
            da1[j] = (0..GEO_OUT).map(|o| params[lay.w2.start + j * GEO_OUT + o] * dout[o]).sum();
        }
    }
    let mut dgeo_in = [0.0; GEO_IN];
    for (i, d) in dgeo_in.iter_mut().enumerate() {
        *d = (0..HIDDEN).map(|j| params[lay.w1.start + i * HIDDEN + j] * da1[j]).sum();
    }
    if let Some(g) = grad.as_deref_mut() {
        for j in 0..HIDDEN {
            for o in 0..3 {
                g[lay.c2.start + j * 3 + o] += s.a2[j] * dz2[o];
            }
            for i in 0..COL_IN {
                g[lay.c1.start + i * HIDDEN + j] += s.col_in[i] * da2[j];
            }
            for o in 0..GEO_OUT {
                g[lay.w2.start + j * GEO_OUT + o] += s.a1[j] * dout[o];
            }
            for i in 0..GEO_IN {
                g[lay.w1.start + i * HIDDEN + j] += s.geo_in[i] * da1[j];
            }
        }
    }
    // Inputs: OneBlob (used by both decoders) and the grid.
    let mut dx = [0.0; 3];
    for a in 0..3 {
        for k in 0..BINS {
            let i = a * BINS + k;
            dx[a] += (dgeo_in[i] + dcol_in[i]) * s.denc[i];
        }
    }
    for gi in 0..GRID_DIM {
        for (a, d) in dx.iter_mut().enumerate() {
            *d += dgeo_in[ENC_DIM + gi] * s.dgrid[gi][a];
        }
    }
    if let Some(g) = grad {
        // Scatter into the table (recomputing the corners).
        let b = field.bound();
        let x: Vec<f64> = (0..3).map(|k| ((s.p[k] - b.min[k]) / (b.max[k] - b.min[k])).clamp(0.0, 1.0)).collect();
        for (l, level) in field.grid().levels.iter().enumerate() {
            let pos: Vec<f64> = x.iter().map(|v| v * level.scale + 0.5).collect();
            for corner in 0..8 {
                let bit = |k: usize| (corner >> k) & 1 == 1;
                let c = [0, 1, 2].map(|k| pos[k].floor() as u32 + bit(k) as u32);
                let e = level.offset + level.index(c);
                let w: f64 = (0..3)
                    .map(|k| if bit(k) { pos[k] - pos[k].floor() } else { 1.0 - (pos[k] - pos[k].floor()) })
                    .product();
                for f in 0..FEATURES {
                    g[lay.grid.start + e * FEATURES + f] += w * dgeo_in[ENC_DIM + l * FEATURES + f];
                }
            }
        }
    }
    let b = field.bound();
    [0, 1, 2].map(|k| if s.inside[k] { dx[k] / (b.max[k] - b.min[k]) } else { 0.0 })
}

/// The sample depths of ray `index`, plainly: `n_uniform` evenly over [near, far] (linspace)
/// and `n_surface` evenly over [D - r, D + r] clamped at 0 (over [near, far] too for a ray
/// without depth), all sorted; with jitter each then drawn uniformly between the midpoints to
/// its sorted neighbours (one draw per sample, in order, from the ray's stream).
fn depths(ray: &Ray, index: usize, cfg: &RenderConfig) -> Vec<f64> {
    let linspace = |a: f64, b: f64, n: usize| -> Vec<f64> {
        if n == 1 {
            vec![0.5 * (a + b)]
        } else {
            (0..n).map(|k| a + (b - a) * k as f64 / (n - 1) as f64).collect()
        }
    };
    let d = ray.depth_m as f64;
    let mut z = linspace(cfg.near_m, cfg.far_m, cfg.n_uniform);
    if d > 0.0 {
        let r = cfg.surface_range_m;
        z.extend(linspace(d - r, d + r, cfg.n_surface).into_iter().map(|v| v.max(0.0)));
    } else {
        z.extend(linspace(cfg.near_m, cfg.far_m, cfg.n_surface));
    }
    z.sort_by(f64::total_cmp);
    if !cfg.jitter {
        return z;
    }
    let mut rng = SplitMix64::new(cfg.seed, index as u64);
    let n = z.len();
    (0..n)
        .map(|k| {
            let lo = if k == 0 { z[0] } else { (z[k - 1] + z[k]) / 2.0 };
            let hi = if k == n - 1 { z[n - 1] } else { (z[k] + z[k + 1]) / 2.0 };
            lo + (hi - lo) * rng.uniform()
        })
        .collect()
}

/// Loss band of a sample (SPEC 3): which of the free-space, middle and tail terms it feeds.
#[derive(Clone, Copy, PartialEq)]
enum Term {
    Free,
    Middle,
    Tail,
    Nothing,
}

/// The band of depth `z` on a ray with measured depth `d` (0 = none).
fn term(z: f64, d: f64, tr: f64, middle: f64) -> Term {
    let off = (z - d).abs();
    match () {
        _ if d <= 0.0 => Term::Nothing,
        _ if z < d - tr => Term::Free,
        _ if off < middle * tr => Term::Middle,
        _ if off <= tr => Term::Tail,
        _ => Term::Nothing,
    }
}

/// A ray's part in the loss (see [`LossConfig`]).
#[derive(Clone, Copy, PartialEq, Debug)]
enum Part {
    Ignored,
    DenominatorOnly,
    Full,
}

/// The parts of every ray, plainly: weight, the box exit (the smallest over the axes of the
/// larger of the two face crossings), the depth range, then the outlier test against the lower
/// median of `|D - D^| / sqrt(V + 1e-10)` over the rays not ignored.
fn parts(field: &Field, batch: &RayBatch, cfg: &RenderConfig, loss: &LossConfig, renders: &[Rendered]) -> Vec<Part> {
    let b = field.bound();
    let mut parts: Vec<Part> = batch
        .rays
        .iter()
        .map(|ray| {
            if ray.weight <= 0.0 {
                return Part::Ignored;
            }
            let pose = &batch.world_from_cam[ray.pose as usize];
            let dir = pose.rotation.matrix()
                * rodyn_geom::Vec3::new(ray.dir_cam[0] as f64, ray.dir_cam[1] as f64, ray.dir_cam[2] as f64);
            let o = pose.translation;
            let exit = (0..3)
                .map(|k| {
                    let t0 = (b.min[k] - o[k]) / dir[k];
                    let t1 = (b.max[k] - o[k]) / dir[k];
                    if t0.is_nan() || t1.is_nan() {
                        f64::INFINITY
                    } else {
                        t0.max(t1)
                    }
                })
                .fold(f64::INFINITY, f64::min);
            let d = ray.depth_m as f64;
            if loss.drop_outside_box && !(exit >= d) {
                Part::Ignored
            } else if d > 0.0 && d < cfg.far_m {
                Part::Full
            } else {
                Part::DenominatorOnly
            }
        })
        .collect();
    if let Some(k) = loss.outlier_factor {
        // A ray without a surface is an outlier under the rule, outside the median.
        let ratio = |i: usize| {
            let r = &renders[i];
            if loss.no_surface_outliers && !r.surface {
                return f32::INFINITY;
            }
            ((batch.rays[i].depth_m as f64 - r.depth).abs() / (r.var + 1e-10).sqrt()) as f32
        };
        let mut ratios: Vec<f32> = (0..parts.len())
            .filter(|&i| parts[i] != Part::Ignored)
            .map(ratio)
            .filter(|&r| r != f32::INFINITY)
            .collect();
        ratios.sort_by(f32::total_cmp);
        // (No ratio to take a median of: every ray is an outlier.)
        let limit = ratios.get(ratios.len().saturating_sub(1) / 2).map_or(f32::INFINITY, |&m| (k * m as f64) as f32);
        for (i, p) in parts.iter_mut().enumerate() {
            if *p == Part::Full && !(ratio(i) < limit) {
                *p = Part::DenominatorOnly;
            }
        }
    }
    parts
}

/// The per-element factors of each term (the normalisation documented at
/// [`LossConfig`]), counted plainly over the rays with a full part.
struct Factors {
    rgb: f64,
    depth: f64,
    free: f64,
    middle: f64,
    tail: f64,
}

fn factors(field: &Field, batch: &RayBatch, cfg: &RenderConfig, loss: &LossConfig, parts: &[Part]) -> Factors {
    let tr = field.config().truncation_m;
    let mut counts = [0usize; 3];
    let full = parts.iter().filter(|&&p| p == Part::Full).count();
    let counted = parts.iter().filter(|&&p| p != Part::Ignored).count();
    for (i, ray) in batch.rays.iter().enumerate() {
        if parts[i] == Part::Full {
            for z in depths(ray, i, cfg) {
                match term(z, ray.depth_m as f64, tr, loss.middle_band) {
                    Term::Free => counts[0] += 1,
                    Term::Middle => counts[1] += 1,
                    Term::Tail => counts[2] += 1,
                    Term::Nothing => {}
                }
            }
        }
    }
    let all = counts.iter().sum::<usize>().max(1) as f64;
    let per_sample = 1.0 / (full.max(1) as f64 * (cfg.n_uniform + cfg.n_surface) as f64);
    let share = |k: usize| 1.0 - counts[k] as f64 / all;
    Factors {
        rgb: loss.rgb / (3.0 * counted.max(1) as f64),
        depth: loss.depth / full.max(1) as f64,
        free: loss.free_space * share(0) * per_sample,
        middle: loss.sdf_middle * share(1) * per_sample,
        tail: loss.sdf_tail * share(2) * per_sample,
    }
}

/// A ray rendered by the twin.
struct Rendered {
    z: Vec<f64>,
    samples: Vec<Sample>,
    keep: Vec<f64>,
    total: f64,
    w: Vec<f64>,
    col: [f64; 3],
    depth: f64,
    var: f64,
    /// The SDF changes sign along the ray.
    surface: bool,
}

/// Renders ray `index`: every sample, bell weights truncated after the first sign change + tr
/// (without one: after the first sample + tr, or not at all, per [`NoCrossing`]).
fn render_ray(field: &Field, params: &[f64], batch: &RayBatch, index: usize, cfg: &RenderConfig) -> Rendered {
    let ray = &batch.rays[index];
    let tr = field.config().truncation_m;
    let z = depths(ray, index, cfg);
    let pose = &batch.world_from_cam[ray.pose as usize];
    let dir = pose.rotation.matrix()
        * rodyn_geom::Vec3::new(ray.dir_cam[0] as f64, ray.dir_cam[1] as f64, ray.dir_cam[2] as f64);
    let o = pose.translation;
    let samples: Vec<Sample> = z
        .iter()
        .map(|&zi| {
            let p = o + dir * zi;
            eval_point(field, params, [p.x, p.y, p.z])
        })
        .collect();
    let s: Vec<f64> = samples.iter().map(|x| x.out[0]).collect();
    let ns = z.len();
    let first_change = (0..ns - 1).find(|&i| s[i] * s[i + 1] < 0.0).map(|i| z[i]);
    let z_cut = match cfg.no_crossing {
        NoCrossing::FirstSamples => Some(first_change.unwrap_or(z[0])),
        NoCrossing::AllSamples => first_change,
    };
    let keep: Vec<f64> = z.iter().map(|&zi| if z_cut.is_none_or(|zc| zi < zc + tr) { 1.0 } else { 0.0 }).collect();
    let k_bell = cfg.bell_sharpness;
    let bell: Vec<f64> = (0..ns).map(|i| sigmoid(k_bell * s[i]) * sigmoid(-k_bell * s[i]) * keep[i]).collect();
    let total: f64 = bell.iter().sum::<f64>() + 1e-8;
    let w: Vec<f64> = bell.iter().map(|b| b / total).collect();
    let mut col = [0.0; 3];
    for (wi, smp) in w.iter().zip(&samples) {
        for k in 0..3 {
            col[k] += wi * smp.c[k];
        }
    }
    let depth: f64 = (0..ns).map(|i| w[i] * z[i]).sum();
    let var: f64 = (0..ns).map(|i| w[i] * (z[i] - depth).powi(2)).sum();
    Rendered { z, samples, keep, total, w, col, depth, var, surface: first_change.is_some() }
}

/// Runs the reference pass with parameters `params` (f64 copies of `field.params`, or
/// perturbed ones for finite differences).
pub fn reference_pass(
    field: &Field,
    params: &[f64],
    batch: &RayBatch,
    render: &RenderConfig,
    loss_cfg: &LossConfig,
    mode: Mode,
) -> Result<ReferencePass, FieldError> {
    batch.validate()?;
    render.validate()?;
    loss_cfg.validate()?;
    if mode == Mode::Fit {
        // Fit is Map on the free-space and SDF terms alone, with nothing rendered.
        let sdf_only = LossConfig { rgb: 0.0, depth: 0.0, outlier_factor: None, ..loss_cfg.clone() };
        let mut pass = reference_pass(field, params, batch, render, &sdf_only, Mode::Map)?;
        pass.renders.iter_mut().for_each(|r| *r = ([0.0; 3], 0.0, 0.0));
        return Ok(pass);
    }
    let tr = field.config().truncation_m;
    let rendered: Vec<Rendered> = (0..batch.rays.len()).map(|i| render_ray(field, params, batch, i, render)).collect();
    let parts = parts(field, batch, render, loss_cfg, &rendered);
    let norms = factors(field, batch, render, loss_cfg, &parts);
    let k_bell = render.bell_sharpness;
    let mut loss = LossBreakdown::default();
    let renders = rendered.iter().map(|r| (r.col, r.depth, r.var)).collect();
    let mut param_grad = if mode == Mode::Map { vec![0.0; params.len()] } else { Vec::new() };
    let mut pose_grad = vec![[0.0; 6]; batch.world_from_cam.len()];
    for (ri, ray) in batch.rays.iter().enumerate() {
        if parts[ri] != Part::Full {
            continue;
        }
        let Rendered { z, samples, keep, total, w, col, depth, var, .. } = &rendered[ri];
        let (total, depth, var) = (*total, *depth, *var);
        let ns = z.len();
        let s: Vec<f64> = samples.iter().map(|x| x.out[0]).collect();
        let m = ray.weight as f64;
        let d_obs = ray.depth_m as f64;
        // Loss terms and their derivatives.
        let mut d_col = [0.0; 3];
        for k in 0..3 {
            let r = col[k] - ray.rgb[k] as f64;
            loss.rgb += m * norms.rgb * r * r;
            d_col[k] = m * norms.rgb * 2.0 * r;
        }
        let (mut d_depth, mut d_var) = (0.0, 0.0);
        if d_obs > 0.0 {
            let r = depth - d_obs;
            match loss_cfg.depth_form {
                DepthLoss::Plain => {
                    loss.depth += m * norms.depth * r * r;
                    d_depth = m * norms.depth * 2.0 * r;
                }
                DepthLoss::VarianceNormalised => {
                    let v = var + loss_cfg.variance_eps;
                    loss.depth += m * norms.depth * r * r / v;
                    d_depth = m * norms.depth * 2.0 * r / v;
                    d_var = -m * norms.depth * r * r / (v * v);
                }
            }
        }
        let a: f64 = (0..ns).map(|i| w[i] * (z[i] - depth)).sum();
        let dw: Vec<f64> = (0..ns)
            .map(|i| {
                let c = &samples[i].c;
                d_col[0] * c[0]
                    + d_col[1] * c[1]
                    + d_col[2] * c[2]
                    + d_depth * z[i]
                    + d_var * ((z[i] - depth).powi(2) - 2.0 * a * z[i])
            })
            .collect();
        let dw_dot_w: f64 = (0..ns).map(|i| dw[i] * w[i]).sum();
        for i in 0..ns {
            let si = s[i];
            let sg = sigmoid(k_bell * si);
            let mut ds = (dw[i] - dw_dot_w) / total * keep[i] * k_bell * sg * (1.0 - sg) * (1.0 - 2.0 * sg);
            match term(z[i], d_obs, tr, loss_cfg.middle_band) {
                Term::Free => {
                    loss.free_space += m * norms.free * (si - 1.0).powi(2);
                    ds += m * norms.free * 2.0 * (si - 1.0);
                }
                Term::Middle => {
                    let r = z[i] + si * tr - d_obs;
                    loss.sdf_middle += m * norms.middle * r * r;
                    ds += m * norms.middle * 2.0 * r * tr;
                }
                Term::Tail => {
                    let r = z[i] + si * tr - d_obs;
                    loss.sdf_tail += m * norms.tail * r * r;
                    ds += m * norms.tail * 2.0 * r * tr;
                }
                Term::Nothing => {}
            }
            if mode == Mode::Render {
                continue;
            }
            let dc = [d_col[0] * w[i], d_col[1] * w[i], d_col[2] * w[i]];
            let grad = if mode == Mode::Map { Some(param_grad.as_mut_slice()) } else { None };
            let dp = backward_point(field, params, &samples[i], ds, dc, grad);
            let p = samples[i].p;
            let g = &mut pose_grad[ray.pose as usize];
            for k in 0..3 {
                g[k] += dp[k];
            }
            // phi part: p x dp.
            g[3] += p[1] * dp[2] - p[2] * dp[1];
            g[4] += p[2] * dp[0] - p[0] * dp[2];
            g[5] += p[0] * dp[1] - p[1] * dp[0];
        }
    }
    loss.total = loss.rgb + loss.depth + loss.free_space + loss.sdf_middle + loss.sdf_tail;
    Ok(ReferencePass { loss, renders, param_grad, pose_grad, full: parts.iter().map(|&p| p == Part::Full).collect() })
}
