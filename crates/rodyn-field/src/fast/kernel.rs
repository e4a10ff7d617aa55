//! The fused per-ray kernel, stage by stage: sample and forward (stopping once the rest of the
//! ray cannot matter), render (bell weights, truncation, colour where the weight is non-zero),
//! the ray's loss and its derivatives, and the backward through every sample into the weights,
//! the table log and the pose.

use super::decoder::{backward_sample, forward_colour, forward_geometry_with, Sample, Sinks, Transposed};
use super::grid::GridRef;
use super::{PassStats, Worker};
use crate::config::*;
use crate::field::Field;
use crate::rays::{band, sample_depths, Band, LossNorms, Ray, RayBatch, RayRole};
use crate::simd::Isa;

/// Read-only view of everything the kernel needs.
pub(super) struct Ctx<'a> {
    pub(super) field: &'a Field,
    pub(super) params: &'a [f32],
    pub(super) batch: &'a RayBatch,
    pub(super) render: &'a RenderConfig,
    pub(super) loss: &'a LossConfig,
    /// Set after the probe phase (see `Engine::run`).
    pub(super) norms: LossNorms,
    /// Each ray's role in the loss, set after the probe phase.
    pub(super) roles: &'a [RayRole],
    pub(super) mode: Mode,
    pub(super) min: [f32; 3],
    pub(super) inv_ext: [f32; 3],
    /// The hash grid (validated levels over the table).
    pub(super) grid: GridRef<'a>,
    pub(super) t: Transposed,
}

/// A worker's per-ray buffers (allocated once, `MAX_SAMPLES` long).
pub(super) struct RayScratch {
    samples: Vec<Sample>,
    z: Vec<f64>,
    points: Vec<[f32; 3]>,
    /// Unnormalised weights `sigmoid(k s) sigmoid(-k s)` (0 where truncated).
    bell: Vec<f32>,
    /// Inside the truncation (before the first sign change + tr).
    keep: Vec<bool>,
    /// dL/dw_i (normalised weights).
    dw: Vec<f32>,
}

impl RayScratch {
    pub(super) fn new(max_samples: usize) -> Self {
        Self {
            samples: vec![Sample::default(); max_samples],
            z: vec![0.0; max_samples],
            points: vec![[0.0; 3]; max_samples],
            bell: vec![0.0; max_samples],
            keep: vec![false; max_samples],
            dw: vec![0.0; max_samples],
        }
    }
}

/// What a ray rendered.
struct Rendered {
    /// Samples evaluated (the rest are past the truncation and every loss band).
    n: usize,
    inv_total: f32,
    col: [f32; 3],
    depth: f32,
    var: f32,
    /// `sum w_i (z_i - D^)`, for the variance's derivative.
    a_sum: f32,
}

/// The ray loss's derivatives w.r.t. what it rendered.
struct RayLossGrad {
    col: [f32; 3],
    depth: f32,
    var: f32,
}

/// Runs rays `range` of the batch, adding to the worker's stats, pose gradients, renders and
/// (Map mode) weight gradients and table log.
#[inline(always)]
pub(super) fn run_chunk<I: Isa>(isa: I, ctx: &Ctx, worker: &mut Worker, range: std::ops::Range<usize>) {
    let Worker { scratch, grad, log, rg, pose_grad, renders, surfaces, stats, .. } = worker;
    let fit = ctx.mode == Mode::Fit;
    for ri in range {
        let ray = &ctx.batch.rays[ri];
        let active = ctx.roles.get(ri) == Some(&RayRole::Valid);
        // Derivatives only where a backward will run.
        let derivs = active && ctx.mode != Mode::Render;
        let (n, cross) = forward_ray(isa, ctx, ray, ri, active, derivs, scratch);
        stats.samples += n;
        let r = if fit { no_render(scratch, n) } else { render_ray::<I>(ctx, scratch, n, cross, stats) };
        renders.push([r.col[0], r.col[1], r.col[2], r.depth, r.var]);
        surfaces.push(cross.is_some());
        if !active {
            continue;
        }
        let dl = if fit { RayLossGrad { col: [0.0; 3], depth: 0.0, var: 0.0 } } else { ray_loss(ctx, ray, &r, stats) };
        let pg = backward_ray::<I>(ctx, ray, scratch, &r, &dl, stats, &mut Sinks { grad, log, rg });
        let g = &mut pose_grad[ray.pose as usize];
        for k in 0..6 {
            g[k] += pg[k];
        }
        if ctx.mode.updates_map() {
            rg.flush::<I>(ctx.field, &scratch.samples, grad);
        }
    }
}

/// The probe phase of a ray (see `Engine::run`): its rendered depth and variance (geometry
/// only: the colour decoder does not change them), the samples evaluated, and whether the SDF
/// changes sign along it.
#[inline(always)]
pub(super) fn probe_ray<I: Isa>(
    isa: I,
    ctx: &Ctx,
    ray: &Ray,
    index: usize,
    sc: &mut RayScratch,
) -> (f32, f32, usize, bool) {
    let (n, cross) = forward_ray(isa, ctx, ray, index, false, false, sc);
    let inv_total = weights(ctx, sc, n, cross);
    let mut depth = 0.0f32;
    for i in 0..n {
        depth = I::madd(sc.bell[i] * inv_total, sc.z[i] as f32, depth);
    }
    let mut var = 0.0f32;
    for i in 0..n {
        let dz = sc.z[i] as f32 - depth;
        var = I::madd(sc.bell[i] * inv_total, dz * dz, var);
    }
    (depth, var, n, cross.is_some())
}

/// The sample depths of the ray (for the probe's band counts).
pub(super) fn ray_depths<'s>(ctx: &Ctx, ray: &Ray, index: usize, sc: &'s mut RayScratch) -> &'s [f64] {
    let z = &mut sc.z[..ctx.render.samples_per_ray()];
    sample_depths(ray, index, ctx.render, z);
    z
}

/// Samples the ray and runs the geometry forward in depth order, stopping once a sample is past
/// both the truncation (first sign change + tr; in Fit mode, which renders nothing, at once)
/// and, if its loss is `active`, every loss band (behind D + tr, or no depth): it and all later
/// samples (sorted) have zero weight, zero loss and zero gradient, so the results are those of
/// evaluating all of them. Returns the number evaluated and the depth of the sample before the
/// first sign change of the SDF, if any.
#[inline(always)]
fn forward_ray<I: Isa>(
    isa: I,
    ctx: &Ctx,
    ray: &Ray,
    index: usize,
    active: bool,
    derivs: bool,
    sc: &mut RayScratch,
) -> (usize, Option<f64>) {
    let ns = ctx.render.samples_per_ray();
    let tr = ctx.field.config().truncation_m;
    let z = &mut sc.z[..ns];
    sample_depths(ray, index, ctx.render, z);
    let pose = &ctx.batch.world_from_cam[ray.pose as usize];
    let d = pose.transform_vector(&rodyn_geom::Vec3::new(
        ray.dir_cam[0] as f64,
        ray.dir_cam[1] as f64,
        ray.dir_cam[2] as f64,
    ));
    let o = pose.translation;
    for i in 0..ns {
        let p = o + d * z[i];
        sc.points[i] = [p.x as f32, p.y as f32, p.z as f32];
    }
    let d_obs = ray.depth_m as f64;
    let mut cross: Option<f64> = None;
    for i in 0..ns {
        // (`z > D` too: at `z = D - tr` rounding can put a sample outside both the free-space
        // and the tail test, and later samples are back in the band.)
        let behind_bands =
            !active || d_obs <= 0.0 || (z[i] > d_obs && band(z[i], d_obs, tr, ctx.loss.middle_band) == Band::None);
        if behind_bands && (ctx.mode == Mode::Fit || cross.is_some_and(|zc| z[i] >= zc + tr)) {
            return (i, cross);
        }
        forward_geometry_with(isa, ctx, sc.points[i], &mut sc.samples[i], derivs);
        if cross.is_none() && i > 0 && sc.samples[i - 1].out[0] * sc.samples[i].out[0] < 0.0 {
            cross = Some(z[i - 1]);
        }
    }
    (ns, cross)
}

/// Weights with truncation after the first sign change (SPEC 2), the colour decoder where a
/// weight is non-zero, and the rendered colour, depth and variance. `cross`: see
/// [`forward_ray`].
#[inline(always)]
fn render_ray<I: Isa>(ctx: &Ctx, sc: &mut RayScratch, n: usize, cross: Option<f64>, stats: &mut PassStats) -> Rendered {
    let inv_total = weights(ctx, sc, n, cross);
    let z = &sc.z[..n];
    let (mut col, mut depth) = ([0.0f32; 3], 0.0f32);
    for i in 0..n {
        if sc.bell[i] > 0.0 {
            forward_colour::<I>(ctx, &mut sc.samples[i]);
            stats.colour_samples += 1;
            let w = sc.bell[i] * inv_total;
            for k in 0..3 {
                col[k] = I::madd(w, sc.samples[i].c[k], col[k]);
            }
            depth = I::madd(w, z[i] as f32, depth);
        }
    }
    let (mut var, mut a_sum) = (0.0f32, 0.0f32);
    for i in 0..n {
        let w = sc.bell[i] * inv_total;
        let dz = z[i] as f32 - depth;
        var = I::madd(w, dz * dz, var);
        a_sum = I::madd(w, dz, a_sum);
    }
    Rendered { n, inv_total, col, depth, var, a_sum }
}

/// Fit mode's render: zero weights for the `n` samples evaluated, nothing rendered.
#[inline(always)]
fn no_render(sc: &mut RayScratch, n: usize) -> Rendered {
    sc.bell[..n].fill(0.0);
    sc.keep[..n].fill(false);
    Rendered { n, inv_total: 0.0, col: [0.0; 3], depth: 0.0, var: 0.0, a_sum: 0.0 }
}

/// The bell weights of the first `n` samples with the truncation after the first sign change
/// (`cross`; without one, the [`NoCrossing`] rule), into `sc.bell` and `sc.keep`; returns the
/// normaliser `1 / (sum + 1e-8)`.
#[inline(always)]
fn weights(ctx: &Ctx, sc: &mut RayScratch, n: usize, cross: Option<f64>) -> f32 {
    let tr = ctx.field.config().truncation_m;
    let k_bell = ctx.render.bell_sharpness as f32;
    let cross = match ctx.render.no_crossing {
        NoCrossing::FirstSamples => cross.or(sc.z.first().copied()),
        NoCrossing::AllSamples => cross,
    };
    let mut total = 1e-8f32;
    for i in 0..n {
        sc.keep[i] = cross.is_none_or(|zc| sc.z[i] < zc + tr);
        let sg = super::vecmath::sigmoid(k_bell * sc.samples[i].out[0]);
        sc.bell[i] = if sc.keep[i] { sg * (1.0 - sg) } else { 0.0 };
        total += sc.bell[i];
    }
    1.0 / total
}

/// The ray's colour and depth loss terms (SPEC 3; added to `stats`) and their derivatives
/// w.r.t. the rendered colour, depth and variance.
#[inline(always)]
fn ray_loss(ctx: &Ctx, ray: &Ray, r: &Rendered, stats: &mut PassStats) -> RayLossGrad {
    let norms = &ctx.norms;
    let m = ray.weight as f64;
    let d_obs = ray.depth_m as f64;
    let mut g = RayLossGrad { col: [0.0; 3], depth: 0.0, var: 0.0 };
    for k in 0..3 {
        let res = r.col[k] as f64 - ray.rgb[k] as f64;
        stats.loss.rgb += m * norms.rgb * res * res;
        g.col[k] = (m * norms.rgb * 2.0 * res) as f32;
    }
    if d_obs > 0.0 {
        let res = r.depth as f64 - d_obs;
        match ctx.loss.depth_form {
            DepthLoss::Plain => {
                stats.loss.depth += m * norms.depth * res * res;
                g.depth = (m * norms.depth * 2.0 * res) as f32;
            }
            DepthLoss::VarianceNormalised => {
                let v = r.var as f64 + ctx.loss.variance_eps;
                stats.loss.depth += m * norms.depth * res * res / v;
                g.depth = (m * norms.depth * 2.0 * res / v) as f32;
                g.var = (-m * norms.depth * res * res / (v * v)) as f32;
            }
        }
    }
    g
}

/// Per sample: dL/ds from the rendering (through the weight normalisation and the bell) and
/// from its free-space / SDF band term (added to `stats`), dL/dc from the colour; then the
/// sample's backward (Track and Map modes). Returns the ray's pose gradient (left
/// perturbation, `[rho; phi]`: `dL/drho = sum g`, `dL/dphi = sum p x g`).
#[inline(always)]
fn backward_ray<I: Isa>(
    ctx: &Ctx,
    ray: &Ray,
    sc: &mut RayScratch,
    r: &Rendered,
    dl: &RayLossGrad,
    stats: &mut PassStats,
    sinks: &mut Sinks,
) -> [f64; 6] {
    let tr = ctx.field.config().truncation_m;
    let trf = tr as f32;
    let k_bell = ctx.render.bell_sharpness as f32;
    let norms = &ctx.norms;
    let (m, d_obs) = (ray.weight as f64, ray.depth_m as f64);
    let n = r.n;
    // dL/dw_i, and its projection on the weights (the normalisation's derivative).
    let mut dw_dot_w = 0.0f32;
    for i in 0..n {
        sc.dw[i] = 0.0;
        if sc.bell[i] > 0.0 {
            let c = &sc.samples[i].c;
            let zi = sc.z[i] as f32;
            let dz = zi - r.depth;
            let v = dl.col[0] * c[0]
                + dl.col[1] * c[1]
                + dl.col[2] * c[2]
                + dl.depth * zi
                + dl.var * (dz * dz - 2.0 * r.a_sum * zi);
            sc.dw[i] = v;
            dw_dot_w = I::madd(v, sc.bell[i] * r.inv_total, dw_dot_w);
        }
    }
    let mut pg = [0.0f64; 6];
    for i in 0..n {
        let s = &sc.samples[i];
        let si = s.out[0];
        let zi = sc.z[i];
        let mut ds = 0.0f32;
        if sc.keep[i] {
            let sg = super::vecmath::sigmoid(k_bell * si);
            ds = (sc.dw[i] - dw_dot_w) * r.inv_total * k_bell * sg * (1.0 - sg) * (1.0 - 2.0 * sg);
        }
        match band(zi, d_obs, tr, ctx.loss.middle_band) {
            Band::FreeSpace => {
                let res = si as f64 - 1.0;
                stats.loss.free_space += m * norms.free_space * res * res;
                ds += (m * norms.free_space * 2.0 * res) as f32;
            }
            Band::Middle => {
                let res = zi + si as f64 * tr - d_obs;
                stats.loss.sdf_middle += m * norms.middle * res * res;
                ds += (m * norms.middle * 2.0 * res) as f32 * trf;
            }
            Band::Tail => {
                let res = zi + si as f64 * tr - d_obs;
                stats.loss.sdf_tail += m * norms.tail * res * res;
                ds += (m * norms.tail * 2.0 * res) as f32 * trf;
            }
            Band::None => {}
        }
        if ctx.mode == Mode::Render {
            continue;
        }
        let w = sc.bell[i] * r.inv_total;
        let dc = (sc.bell[i] > 0.0).then(|| [dl.col[0] * w, dl.col[1] * w, dl.col[2] * w]);
        if ds == 0.0 && dc.is_none_or(|c| c == [0.0; 3]) {
            continue;
        }
        stats.backward_samples += 1;
        let dp = backward_sample::<I>(ctx, s, ds, dc, i, sinks);
        let (p, g) = (s.p.map(|v| v as f64), dp.map(|v| v as f64));
        pg[0] += g[0];
        pg[1] += g[1];
        pg[2] += g[2];
        pg[3] += p[1] * g[2] - p[2] * g[1];
        pg[4] += p[2] * g[0] - p[0] * g[2];
        pg[5] += p[0] * g[1] - p[1] * g[0];
    }
    pg
}
