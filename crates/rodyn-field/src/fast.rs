//! The fast path: one fused kernel per ray (sample, encode, decode, render, loss, backward),
//! f32, vectorised over the 32 hidden units, sparse in the OneBlob inputs (only 3 of 16 bins
//! per axis are non-zero), skipping the colour decoder where the weight is zero and the
//! backward where a sample has no gradient. Rays are split in fixed contiguous chunks, one per
//! worker with its own gradient buffer (merged without atomics), so results depend on the
//! thread count only, not on scheduling.
//!
//! The kernel is compiled twice: portable (autovectorised for the baseline target) and, on
//! x86-64, with AVX2+FMA, chosen at run time.

use crate::config::*;
use crate::encoding::{quartic_cdf_f32, quartic_pdf_f32};
use crate::field::Field;
use crate::rays::{band, loss_norms, sample_depths, Band, LossNorms, RayBatch};
use crate::smoothness::Lattice;
use crate::{FieldError, LossBreakdown};
use rayon::prelude::*;

/// Largest samples per ray the engine supports.
pub const MAX_SAMPLES: usize = 512;

/// Which kernel variant runs on this machine.
pub fn simd_level() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            return "avx2+fma";
        }
    }
    #[cfg(target_arch = "aarch64")]
    {
        return "neon";
    }
    #[allow(unreachable_code)]
    "portable"
}

/// What a pass did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PassStats {
    /// Loss terms.
    pub loss: LossBreakdown,
    /// Samples evaluated (geometry decoder).
    pub samples: usize,
    /// Samples whose colour decoder ran (non-zero weight).
    pub colour_samples: usize,
    /// Samples that went through the backward pass.
    pub backward_samples: usize,
}

impl std::ops::AddAssign for PassStats {
    fn add_assign(&mut self, o: Self) {
        let (a, b) = (&mut self.loss, o.loss);
        a.rgb += b.rgb;
        a.depth += b.depth;
        a.free_space += b.free_space;
        a.sdf_middle += b.sdf_middle;
        a.sdf_tail += b.sdf_tail;
        a.total += b.total;
        self.samples += o.samples;
        self.colour_samples += o.colour_samples;
        self.backward_samples += o.backward_samples;
    }
}

/// Per-sample forward state kept for the backward.
#[derive(Clone, Copy)]
struct Sample {
    p: [f32; 3],
    inside: [bool; 3],
    /// OneBlob rows (bin indices) of the 3x3 window, their values and derivatives.
    rows: [usize; 9],
    val: [f32; 9],
    dval: [f32; 9],
    grid: [f32; GRID_DIM],
    /// Spatial derivatives of the grid features, axis-major.
    dgrid: [[f32; GRID_DIM]; 3],
    a1: [f32; HIDDEN],
    out: [f32; GEO_OUT],
    a2: [f32; HIDDEN],
    c: [f32; 3],
}

impl Default for Sample {
    fn default() -> Self {
        Self {
            p: [0.0; 3],
            inside: [false; 3],
            rows: [0; 9],
            val: [0.0; 9],
            dval: [0.0; 9],
            grid: [0.0; GRID_DIM],
            dgrid: [[0.0; GRID_DIM]; 3],
            a1: [0.0; HIDDEN],
            out: [0.0; GEO_OUT],
            a2: [0.0; HIDDEN],
            c: [0.0; 3],
        }
    }
}

/// A worker's buffers (allocated once, reused every pass).
struct Worker {
    samples: Vec<Sample>,
    z: Vec<f64>,
    /// Decoder gradients (the table's part is filled level by level after the pass: see
    /// [`ScatterLog`]); full parameter length so decoder indices are the layout's.
    grad: Vec<f32>,
    /// Table gradient contributions of this worker's samples, applied after the pass.
    log: ScatterLog,
    /// The current ray's output-side gradients (Map mode).
    rg: RayGrads,
    pose_grad: Vec<[f64; 6]>,
    renders: Vec<[f32; 5]>,
    stats: PassStats,
}

impl Worker {
    fn new() -> Self {
        Self {
            samples: vec![Sample::default(); MAX_SAMPLES],
            z: vec![0.0; MAX_SAMPLES],
            grad: Vec::new(),
            log: ScatterLog::default(),
            rg: RayGrads::new(),
            pose_grad: Vec::new(),
            renders: Vec::new(),
            stats: PassStats::default(),
        }
    }
}

/// Per-sample output-side gradients of one ray's backward (Map mode), so the dense decoder
/// weight gradients are summed over the ray's samples as small outer-product sums (each weight
/// row written once per ray, not once per sample).
struct RayGrads {
    /// Samples whose geometry backward ran, and those whose colour backward ran.
    geo: Vec<u16>,
    colour: Vec<u16>,
    da1: Vec<[f32; HIDDEN]>,
    dout: Vec<[f32; GEO_OUT]>,
    da2: Vec<[f32; HIDDEN]>,
    dz2: Vec<[f32; 3]>,
}

impl RayGrads {
    fn new() -> Self {
        Self {
            geo: Vec::with_capacity(MAX_SAMPLES),
            colour: Vec::with_capacity(MAX_SAMPLES),
            da1: vec![[0.0; HIDDEN]; MAX_SAMPLES],
            dout: vec![[0.0; GEO_OUT]; MAX_SAMPLES],
            da2: vec![[0.0; HIDDEN]; MAX_SAMPLES],
            dz2: vec![[0.0; 3]; MAX_SAMPLES],
        }
    }
}

/// Where a Map-mode sample's backward puts its weight and table gradients.
struct Sinks<'a> {
    grad: &'a mut [f32],
    log: &'a mut ScatterLog,
    rg: &'a mut RayGrads,
}

/// `grad[base + r N ..][..N] += sum_{s in list} x(s)[r] * d(s)` for rows `r < rows`, two rows
/// per sweep over the samples.
#[inline(always)]
fn outer_rows<'a, const FMA: bool, const N: usize>(
    grad: &mut [f32],
    base: usize,
    rows: usize,
    list: &[u16],
    x: impl Fn(usize) -> &'a [f32],
    d: impl Fn(usize) -> &'a [f32; N],
) {
    let mut r = 0;
    while r < rows {
        let two = r + 1 < rows;
        let (mut a0, mut a1) = ([0.0f32; N], [0.0f32; N]);
        for &s in list {
            let (xs, ds) = (x(s as usize), d(s as usize));
            axpy::<FMA, N>(&mut a0, xs[r], ds);
            if two {
                axpy::<FMA, N>(&mut a1, xs[r + 1], ds);
            }
        }
        for (g, a) in grad[base + r * N..base + (r + 1) * N].iter_mut().zip(&a0) {
            *g += a;
        }
        if two {
            for (g, a) in grad[base + (r + 1) * N..base + (r + 2) * N].iter_mut().zip(&a1) {
                *g += a;
            }
        }
        r += 2;
    }
}

/// The table-gradient work of a Map pass, deferred: per sample its normalised position and
/// dL/d(features) by level. After the rays, each level's contributions are added to that
/// level's slice of the gradient, one level at a time (workers take whole levels): the
/// read-modify-writes then stay inside one level's table (512 KB, cache-resident) instead of
/// roaming a per-worker copy of the whole 7 MB table, and no per-worker table buffers are
/// zeroed and merged.
#[derive(Default)]
struct ScatterLog {
    x: Vec<[f32; 3]>,
    /// Per level (so a level's pass reads only its own 8 bytes per sample).
    g: [Vec<[f32; 2]>; LEVELS],
}

impl ScatterLog {
    #[inline(always)]
    fn push(&mut self, x: [f32; 3], dgrid: &[f32; GRID_DIM]) {
        self.x.push(x);
        for (l, g) in self.g.iter_mut().enumerate() {
            g.push([dgrid[2 * l], dgrid[2 * l + 1]]);
        }
    }

    fn clear(&mut self) {
        self.x.clear();
        self.g.iter_mut().for_each(Vec::clear);
    }
}

/// Read-only view of everything the kernel needs.
struct Ctx<'a> {
    field: &'a Field,
    params: &'a [f32],
    batch: &'a RayBatch,
    render: &'a RenderConfig,
    loss: &'a LossConfig,
    norms: LossNorms,
    mode: Mode,
    min: [f32; 3],
    inv_ext: [f32; 3],
    /// Per level parameters as lane arrays: the grid code runs over all 16 levels at once.
    lv: LevelLanes,
    /// Hidden-major copies of the weights the backward multiplies by from the output side, so
    /// every backward product is a vertical `axpy` (no horizontal reductions):
    /// `t_w2[o][j] = w2[j][o]`, `t_c2[o][j] = c2[j][o]`, `t_w1g[j][i] = w1[ENC_DIM + i][j]`,
    /// `t_c1o[j][i] = c1[ENC_DIM + i][j]` (i < GEO_OUT - 1; the last lane is 0).
    t: Transposed,
}

/// Level parameters as arrays over levels (struct of arrays), so the encoding's arithmetic
/// vectorises across levels (two AVX registers of 8 lanes) instead of running per corner.
struct LevelLanes {
    scale: [f32; LEVELS],
    size: [u32; LEVELS],
    /// `u32::MAX` where the level is dense, 0 where hashed.
    dense: [u32; LEVELS],
    res: [u32; LEVELS],
    offset: [u32; LEVELS],
}

/// Integer cell corners and fractions of a position at every level.
struct Cells {
    p0: [[u32; LEVELS]; 3],
    fr: [[f32; LEVELS]; 3],
}

impl LevelLanes {
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    fn as_lanes(&self) -> crate::grid_avx2::Lanes<'_> {
        crate::grid_avx2::Lanes {
            scale: &self.scale,
            size: &self.size,
            dense: &self.dense,
            res: &self.res,
            offset: &self.offset,
        }
    }

    fn new(levels: &[(f32, u32, bool, u32, usize); LEVELS]) -> Self {
        Self {
            scale: levels.map(|l| l.0),
            size: levels.map(|l| l.1),
            dense: levels.map(|l| if l.2 { u32::MAX } else { 0 }),
            res: levels.map(|l| l.3),
            offset: levels.map(|l| l.4 as u32),
        }
    }

    #[inline(always)]
    fn cells<const FMA: bool>(&self, x: &[f32; 3]) -> Cells {
        let mut c = Cells { p0: [[0; LEVELS]; 3], fr: [[0.0; LEVELS]; 3] };
        for k in 0..3 {
            for l in 0..LEVELS {
                let pos = madd::<FMA>(x[k], self.scale[l], 0.5);
                let f = pos.floor();
                // Through i32: AVX2 converts f32 to i32 in one instruction, not to u32 (f >= 0).
                c.p0[k][l] = f as i32 as u32;
                c.fr[k][l] = pos - f;
            }
        }
        c
    }

    /// Table entries (pairs of features) of corner `corner` (bit k = +1 along axis k) at
    /// every level; the index maths of `GridLayout` (dense or xor-prime hash), branch-free.
    #[inline(always)]
    fn entries(&self, cells: &Cells, corner: u32) -> [u32; LEVELS] {
        let b = [corner & 1, (corner >> 1) & 1, (corner >> 2) & 1];
        let mut out = [0u32; LEVELS];
        for l in 0..LEVELS {
            let c = [cells.p0[0][l] + b[0], cells.p0[1][l] + b[1], cells.p0[2][l] + b[2]];
            out[l] = self.offset[l] + entry_index(c, self.size[l], self.res[l], self.dense[l]);
        }
        out
    }

    /// Trilinear weight of `corner` at every level and (with `grad`) its spatial derivatives.
    #[inline(always)]
    fn weights(&self, cells: &Cells, corner: u32) -> ([f32; LEVELS], [[f32; LEVELS]; 3]) {
        let mut w = [0.0f32; LEVELS];
        let mut dw = [[0.0f32; LEVELS]; 3];
        for l in 0..LEVELS {
            let mut f = [0.0f32; 3];
            let mut sg = [0.0f32; 3];
            for k in 0..3 {
                let up = (corner >> k) & 1 == 1;
                f[k] = if up { cells.fr[k][l] } else { 1.0 - cells.fr[k][l] };
                sg[k] = if up { self.scale[l] } else { -self.scale[l] };
            }
            w[l] = f[0] * f[1] * f[2];
            dw[0][l] = sg[0] * f[1] * f[2];
            dw[1][l] = f[0] * sg[1] * f[2];
            dw[2][l] = f[0] * f[1] * sg[2];
        }
        (w, dw)
    }
}

/// See [`Ctx::t`].
struct Transposed {
    w2: [[f32; HIDDEN]; GEO_OUT],
    c2: [[f32; HIDDEN]; 3],
    w1g: [[f32; GRID_DIM]; HIDDEN],
    c1o: [[f32; GEO_OUT]; HIDDEN],
}

impl Transposed {
    fn new(field: &Field) -> Self {
        let (lay, p) = (&field.layout, &field.params);
        let (w1, w2, c1, c2) = (&p[lay.w1.clone()], &p[lay.w2.clone()], &p[lay.c1.clone()], &p[lay.c2.clone()]);
        let mut t = Self {
            w2: [[0.0; HIDDEN]; GEO_OUT],
            c2: [[0.0; HIDDEN]; 3],
            w1g: [[0.0; GRID_DIM]; HIDDEN],
            c1o: [[0.0; GEO_OUT]; HIDDEN],
        };
        for j in 0..HIDDEN {
            for o in 0..GEO_OUT {
                t.w2[o][j] = w2[j * GEO_OUT + o];
            }
            for o in 0..3 {
                t.c2[o][j] = c2[j * 3 + o];
            }
            for i in 0..GRID_DIM {
                t.w1g[j][i] = w1[(ENC_DIM + i) * HIDDEN + j];
            }
            for i in 0..GEO_OUT - 1 {
                t.c1o[j][i] = c1[(ENC_DIM + i) * HIDDEN + j];
            }
        }
        t
    }
}

/// Which kernel variant an [`Engine`] runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Kernel {
    /// The fastest this CPU supports ([`simd_level`]).
    #[default]
    Auto,
    /// The portable one (what machines without AVX2+FMA run; tests use it to check that path).
    Portable,
}

/// The fast engine. Keeps per-worker buffers between passes: no allocation per iteration once
/// warm.
pub struct Engine {
    workers: Vec<Worker>,
    kernel: Kernel,
    /// Merged parameter gradient of the last Map pass (layout of [`Field::params`]).
    pub grad: Vec<f32>,
    /// Pose gradients of the last Track/Map pass (left perturbation, `[rho; phi]`).
    pub pose_grad: Vec<[f64; 6]>,
    /// Per ray of the last pass: rendered colour (3), depth, variance.
    pub renders: Vec<[f32; 5]>,
}

impl Engine {
    /// An engine with `workers` chunks (0: the rayon pool's thread count).
    pub fn new(workers: usize) -> Self {
        let n = if workers == 0 { rayon::current_num_threads() } else { workers };
        Self {
            workers: (0..n).map(|_| Worker::new()).collect(),
            kernel: Kernel::Auto,
            grad: Vec::new(),
            pose_grad: Vec::new(),
            renders: Vec::new(),
        }
    }

    /// Chooses the kernel variant (default [`Kernel::Auto`]).
    pub fn set_kernel(&mut self, kernel: Kernel) {
        self.kernel = kernel;
    }

    /// Number of worker chunks.
    pub fn workers(&self) -> usize {
        self.workers.len()
    }

    /// Runs one pass over `batch`. Map mode fills [`Engine::grad`]; Track and Map fill
    /// [`Engine::pose_grad`]; every mode fills [`Engine::renders`].
    pub fn run(
        &mut self,
        field: &Field,
        batch: &RayBatch,
        render: &RenderConfig,
        loss: &LossConfig,
        mode: Mode,
    ) -> Result<PassStats, FieldError> {
        batch.validate()?;
        render.validate()?;
        if render.samples_per_ray() > MAX_SAMPLES {
            return Err(FieldError::Config { field: "samples per ray", message: format!("at most {MAX_SAMPLES}") });
        }
        let b = &field.bound;
        let lanes = level_lanes(field)?;
        let ctx = Ctx {
            field,
            params: &field.params,
            batch,
            render,
            loss,
            norms: loss_norms(batch, render, loss, field.config.truncation_m),
            mode,
            min: [b.min[0] as f32, b.min[1] as f32, b.min[2] as f32],
            inv_ext: [0, 1, 2].map(|k| (1.0 / (b.max[k] - b.min[k])) as f32),
            lv: lanes,
            t: Transposed::new(field),
        };
        let n_rays = batch.rays.len();
        let n_workers = self.workers.len();
        let chunk = n_rays.div_ceil(n_workers);
        let n_params = field.params.len();
        let n_poses = batch.world_from_cam.len();
        let use_avx2 = self.kernel == Kernel::Auto && simd_level() == "avx2+fma";
        let dec = field.layout.decoders();
        self.workers.par_iter_mut().enumerate().for_each(|(w, worker)| {
            let range = (w * chunk).min(n_rays)..((w + 1) * chunk).min(n_rays);
            worker.stats = PassStats::default();
            worker.pose_grad.clear();
            worker.pose_grad.resize(n_poses, [0.0; 6]);
            worker.renders.clear();
            if mode == Mode::Map {
                if worker.grad.len() == n_params {
                    worker.grad[dec.clone()].fill(0.0);
                } else {
                    worker.grad.clear();
                    worker.grad.resize(n_params, 0.0);
                }
                worker.log.clear();
            }
            run_chunk(&ctx, worker, range, use_avx2);
        });
        // Merge (fixed order: deterministic for a given worker count).
        let mut stats = PassStats::default();
        self.pose_grad.clear();
        self.pose_grad.resize(n_poses, [0.0; 6]);
        self.renders.clear();
        for wk in &self.workers {
            stats += wk.stats;
            for (a, b) in self.pose_grad.iter_mut().zip(&wk.pose_grad) {
                for k in 0..6 {
                    a[k] += b[k];
                }
            }
            self.renders.extend_from_slice(&wk.renders);
        }
        if mode == Mode::Map {
            self.grad.resize(n_params, 0.0);
            let workers = &self.workers;
            let (table, decoders) = self.grad.split_at_mut(dec.start);
            decoders.copy_from_slice(&workers[0].grad[dec.clone()]);
            for wk in &workers[1..] {
                for (o, g) in decoders.iter_mut().zip(&wk.grad[dec.clone()]) {
                    *o += g;
                }
            }
            let table = &mut table[field.layout.grid.clone()];
            table.par_chunks_mut(1 << 16).for_each(|c| c.fill(0.0));
            apply_logs(field, &ctx.lv, workers, table, use_avx2);
        }
        stats.loss.total =
            stats.loss.rgb + stats.loss.depth + stats.loss.free_space + stats.loss.sdf_middle + stats.loss.sdf_tail;
        Ok(stats)
    }
}

/// The levels of `field` as lane arrays, after checking that every level lies inside the table
/// (the SIMD grid code reads and writes without bounds checks; true of every `GridLayout`, but
/// checked, not assumed).
fn level_lanes(field: &Field) -> Result<LevelLanes, FieldError> {
    let mut levels = [(0.0f32, 0u32, false, 0u32, 0usize); LEVELS];
    let table_entries = field.layout.grid.len() / 2;
    for (l, lv) in field.grid.levels.iter().enumerate() {
        if lv.offset + lv.size > table_entries || lv.size == 0 || lv.offset + lv.size > i32::MAX as usize / 2 {
            return Err(FieldError::Config {
                field: "grid layout",
                message: format!("level {l} lies outside the table"),
            });
        }
        levels[l] = (lv.scale as f32, lv.size as u32, lv.dense, lv.resolution, lv.offset);
    }
    Ok(LevelLanes::new(&levels))
}

impl Engine {
    /// The smoothness term (see [`crate::smoothness`]) on `lattice` with `weight`: returns the
    /// loss and adds its gradient to [`Engine::grad`] (call it after a Map pass, before the
    /// optimiser step; a gradient of another length is first reset to zeros). Lattice planes
    /// are split among the workers, each with its own buffer, merged in a fixed order.
    pub fn smoothness(&mut self, field: &Field, lattice: &Lattice, weight: f64) -> Result<f64, FieldError> {
        if !(weight.is_finite() && weight >= 0.0) {
            return Err(FieldError::Config { field: "smoothness.weight", message: format!("{weight} must be >= 0") });
        }
        if lattice.n < 2 || !(lattice.spacing_m.is_finite() && lattice.spacing_m > 0.0) {
            return Err(FieldError::Config {
                field: "smoothness lattice",
                message: format!(
                    "{} points spaced {} m: need >= 2 points and a positive spacing",
                    lattice.n, lattice.spacing_m
                ),
            });
        }
        let lanes = level_lanes(field)?;
        let b = &field.bound;
        let min = [b.min[0], b.min[1], b.min[2]];
        let inv_ext = [0, 1, 2].map(|k| 1.0 / (b.max[k] - b.min[k]));
        let n_params = field.params.len();
        let n = lattice.n;
        let n_workers = self.workers.len();
        let per = n.div_ceil(n_workers);
        let use_avx2 = self.kernel == Kernel::Auto && simd_level() == "avx2+fma";
        let table = &field.params[field.layout.grid.clone()];
        let norm = (weight / (n * n * n) as f64) as f32;
        let job = SmoothJob { lanes: &lanes, table, lattice, min, inv_ext, norm };
        let losses: Vec<f64> = self
            .workers
            .par_iter_mut()
            .enumerate()
            .map(|(w, worker)| {
                worker.log.clear();
                let planes = (w * per).min(n)..((w + 1) * per).min(n);
                smooth_planes(&job, planes, &mut worker.log, use_avx2)
            })
            .collect();
        if self.grad.len() != n_params {
            self.grad.clear();
            self.grad.resize(n_params, 0.0);
        }
        apply_logs(field, &lanes, &self.workers, &mut self.grad[field.layout.grid.clone()], use_avx2);
        Ok(losses.iter().sum())
    }
}

/// Read-only inputs of the smoothness pass.
struct SmoothJob<'a> {
    lanes: &'a LevelLanes,
    table: &'a [f32],
    lattice: &'a Lattice,
    min: [f64; 3],
    inv_ext: [f64; 3],
    /// `weight / n^3`.
    norm: f32,
}

fn smooth_planes(job: &SmoothJob, planes: std::ops::Range<usize>, log: &mut ScatterLog, use_avx2: bool) -> f64 {
    #[cfg(target_arch = "x86_64")]
    {
        if use_avx2 {
            // SAFETY: the CPU supports AVX2 and FMA (checked by `simd_level`).
            return unsafe { smooth_planes_avx2(job, planes, log) };
        }
    }
    let _ = use_avx2;
    smooth_planes_generic::<false>(job, planes, log)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn smooth_planes_avx2(job: &SmoothJob, planes: std::ops::Range<usize>, log: &mut ScatterLog) -> f64 {
    smooth_planes_generic::<true>(job, planes, log)
}

/// Total variation over the pairs whose lower point lies in `planes` (z-planes of the lattice),
/// rolling two planes of features: in-plane x and y pairs, and z pairs with the next plane.
#[inline(always)]
fn smooth_planes_generic<const FMA: bool>(
    job: &SmoothJob,
    planes: std::ops::Range<usize>,
    log: &mut ScatterLog,
) -> f64 {
    let n = job.lattice.n;
    if planes.is_empty() {
        return 0.0;
    }
    let x_of = |i: usize, j: usize, k: usize| {
        let p = job.lattice.point(i, j, k);
        [0, 1, 2].map(|a| ((p[a] - job.min[a]) * job.inv_ext[a]).clamp(0.0, 1.0) as f32)
    };
    // Features of a plane, level by level (each level's table reads stay in its slice).
    let mut xs = Vec::with_capacity(n * n);
    let mut encode_plane = |k: usize, out: &mut Vec<[f32; GRID_DIM]>| {
        xs.clear();
        for j in 0..n {
            for i in 0..n {
                xs.push(x_of(i, j, k));
            }
        }
        out.clear();
        out.resize(n * n, [0.0; GRID_DIM]);
        for l in 0..LEVELS {
            encode_level::<FMA>(job.lanes, job.table, &xs, l, out);
        }
    };
    let c2 = 2.0 * job.norm;
    let mut loss = 0.0f64;
    // One pair: loss and both points' feature gradients.
    let mut pair = |a: &[f32; GRID_DIM], b: &[f32; GRID_DIM], da: &mut [f32; GRID_DIM], db: &mut [f32; GRID_DIM]| {
        let mut sum = 0.0f32;
        for f in 0..GRID_DIM {
            let d = b[f] - a[f];
            sum = madd::<FMA>(d, d, sum);
            db[f] = madd::<FMA>(c2, d, db[f]);
            da[f] = madd::<FMA>(-c2, d, da[f]);
        }
        loss += (job.norm * sum) as f64;
    };
    let (mut f_cur, mut f_next) = (Vec::with_capacity(n * n), Vec::with_capacity(n * n));
    let zero = vec![[0.0f32; GRID_DIM]; n * n];
    let (mut d_cur, mut d_next) = (zero.clone(), zero.clone());
    encode_plane(planes.start, &mut f_cur);
    for k in planes.clone() {
        let has_next = k + 1 < n;
        if has_next {
            encode_plane(k + 1, &mut f_next);
            d_next.copy_from_slice(&zero);
        }
        for j in 0..n {
            for i in 0..n {
                let a = j * n + i;
                if i + 1 < n {
                    let (lo, hi) = d_cur.split_at_mut(a + 1);
                    pair(&f_cur[a], &f_cur[a + 1], &mut lo[a], &mut hi[0]);
                }
                if j + 1 < n {
                    let (lo, hi) = d_cur.split_at_mut(a + n);
                    pair(&f_cur[a], &f_cur[a + n], &mut lo[a], &mut hi[0]);
                }
                if has_next {
                    pair(&f_cur[a], &f_next[a], &mut d_cur[a], &mut d_next[a]);
                }
            }
        }
        for j in 0..n {
            for i in 0..n {
                log.push(x_of(i, j, k), &d_cur[j * n + i]);
            }
        }
        std::mem::swap(&mut f_cur, &mut f_next);
        std::mem::swap(&mut d_cur, &mut d_next);
    }
    // The next worker's first plane got z-pair gradients from this worker's last plane.
    if planes.end < n {
        for j in 0..n {
            for i in 0..n {
                log.push(x_of(i, j, planes.end), &d_cur[j * n + i]);
            }
        }
    }
    loss
}

/// Features of level `l` at every position `xs` into `out[p][2l..2l + 2]`; `table` holds the
/// entry pairs of every level.
#[inline(always)]
fn encode_level<const FMA: bool>(
    lanes: &LevelLanes,
    table: &[f32],
    xs: &[[f32; 3]],
    l: usize,
    out: &mut [[f32; GRID_DIM]],
) {
    let (offset, size) = (lanes.offset[l] as usize, lanes.size[l] as usize);
    let grid = &table[2 * offset..2 * (offset + size)];
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if FMA {
        // SAFETY: FMA = true on x86-64 only in AVX2+FMA code; the level parameters describe
        // `grid` (checked by `level_lanes`); positions are clamped to [0, 1].
        done = unsafe {
            let k =
                crate::grid_avx2::LevelConsts::new(lanes.scale[l], lanes.size[l], lanes.dense[l] != 0, lanes.res[l]);
            crate::grid_avx2::encode_level(&k, grid, xs, l, out)
        };
    }
    for (x, o) in xs[done..].iter().zip(&mut out[done..]) {
        let (mut v0, mut v1) = (0.0f32, 0.0f32);
        for (e, w) in level_corners::<FMA>(lanes, l, x) {
            v0 = madd::<FMA>(w, grid[2 * e], v0);
            v1 = madd::<FMA>(w, grid[2 * e + 1], v1);
        }
        o[2 * l] = v0;
        o[2 * l + 1] = v1;
    }
}

/// Entry index within a level of grid corner `c`: dense `x + res (y + res z)` (wrapping; it is
/// < 2 size, as corners reach at most `res`, so one subtraction is `% size`) where `dense_mask`
/// is all ones, else the xor-prime hash `(x ^ y P1 ^ z P2) & (size - 1)`; branch-free, so the
/// 16-level loop vectorises. The index maths of `GridLayout`.
#[inline(always)]
fn entry_index(c: [u32; 3], size: u32, res: u32, dense_mask: u32) -> u32 {
    let [x, y, z] = c;
    let d = x.wrapping_add(res.wrapping_mul(y.wrapping_add(res.wrapping_mul(z))));
    let d = if d >= size { d.wrapping_sub(size) } else { d };
    let h = (x ^ y.wrapping_mul(crate::PRIMES[1]) ^ z.wrapping_mul(crate::PRIMES[2])) & size.wrapping_sub(1);
    (d & dense_mask) | (h & !dense_mask)
}

/// The 8 corners of normalised position `x` at level `l`: entry index within the level and
/// trilinear weight (the forward's cell maths and FMA choice, so the same corners). The scalar
/// per-level code: the portable path, and the AVX2 paths' last few positions.
#[inline(always)]
fn level_corners<const FMA: bool>(lanes: &LevelLanes, l: usize, x: &[f32; 3]) -> [(usize, f32); 8] {
    let mut p0 = [0u32; 3];
    let mut fr = [0.0f32; 3];
    for k in 0..3 {
        let pos = madd::<FMA>(x[k], lanes.scale[l], 0.5);
        let f = pos.floor();
        p0[k] = f as i32 as u32;
        fr[k] = pos - f;
    }
    std::array::from_fn(|c| {
        let b = [c as u32 & 1, (c as u32 >> 1) & 1, (c as u32 >> 2) & 1];
        let e = entry_index([p0[0] + b[0], p0[1] + b[1], p0[2] + b[2]], lanes.size[l], lanes.res[l], lanes.dense[l]);
        let f = |k: usize| if b[k] == 1 { fr[k] } else { 1.0 - fr[k] };
        (e as usize, f(0) * (f(1) * f(2)))
    })
}

/// Adds every worker's logged table gradient to `table` (the table part of a gradient), one
/// level per task, workers in a fixed order (deterministic).
fn apply_logs(field: &Field, lanes: &LevelLanes, workers: &[Worker], table: &mut [f32], use_avx2: bool) {
    // Level slices (levels are laid out one after another); a fixed array, no allocation.
    let mut slices: [Option<&mut [f32]>; LEVELS] = Default::default();
    let mut rest = table;
    let mut at = 0;
    for (slot, lv) in slices.iter_mut().zip(field.grid.levels.iter()) {
        let (_, tail) = rest.split_at_mut(2 * lv.offset - at);
        let (mine, tail) = tail.split_at_mut(2 * lv.size);
        *slot = Some(mine);
        rest = tail;
        at = 2 * (lv.offset + lv.size);
    }
    slices.into_par_iter().enumerate().for_each(|(l, slice)| {
        if let Some(slice) = slice {
            for wk in workers {
                scatter_level(lanes, l, &wk.log, slice, use_avx2);
            }
        }
    });
}

/// Adds level `l`'s logged contributions to `grad` (that level's slice of the table gradient).
fn scatter_level(lanes: &LevelLanes, l: usize, log: &ScatterLog, grad: &mut [f32], use_avx2: bool) {
    #[cfg(target_arch = "x86_64")]
    {
        if use_avx2 {
            // SAFETY: the CPU supports AVX2 and FMA (checked by `simd_level`).
            unsafe { scatter_level_avx2(lanes, l, log, grad) };
            return;
        }
    }
    let _ = use_avx2;
    scatter_level_generic::<false>(lanes, l, &log.x, &log.g[l], grad);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn scatter_level_avx2(lanes: &LevelLanes, l: usize, log: &ScatterLog, grad: &mut [f32]) {
    let (xs, gs) = (&log.x[..], &log.g[l][..]);
    // SAFETY: AVX2+FMA available (this function's contract); the level parameters describe
    // `grad` (checked by `level_lanes`) and the logged positions are clamped to [0, 1].
    let done = unsafe {
        let k = crate::grid_avx2::LevelConsts::new(lanes.scale[l], lanes.size[l], lanes.dense[l] != 0, lanes.res[l]);
        crate::grid_avx2::scatter_level(&k, xs, gs, grad)
    };
    scatter_level_generic::<true>(lanes, l, &xs[done..], &gs[done..], grad);
}

/// The corners of each logged position at level `l` (the forward's cell maths, same FMA
/// choice, so the same corners) and their trilinear shares of the logged gradient. The
/// portable path, and the AVX2 path's last few samples (`grid_avx2::scatter_level` takes 8 at a
/// time).
#[inline(always)]
fn scatter_level_generic<const FMA: bool>(
    lanes: &LevelLanes,
    l: usize,
    xs: &[[f32; 3]],
    gs: &[[f32; 2]],
    grad: &mut [f32],
) {
    for (x, &[g0, g1]) in xs.iter().zip(gs) {
        for (e, w) in level_corners::<FMA>(lanes, l, x) {
            grad[2 * e] = madd::<FMA>(w, g0, grad[2 * e]);
            grad[2 * e + 1] = madd::<FMA>(w, g1, grad[2 * e + 1]);
        }
    }
}

fn run_chunk(ctx: &Ctx, worker: &mut Worker, range: std::ops::Range<usize>, use_avx2: bool) {
    #[cfg(target_arch = "x86_64")]
    {
        if use_avx2 {
            // SAFETY: the CPU supports AVX2 and FMA (checked by `simd_level`).
            unsafe { run_chunk_avx2(ctx, worker, range) };
            return;
        }
    }
    let _ = use_avx2;
    #[cfg(target_arch = "aarch64")]
    {
        run_chunk_generic::<true>(ctx, worker, range);
        return;
    }
    #[allow(unreachable_code)]
    run_chunk_generic::<false>(ctx, worker, range);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn run_chunk_avx2(ctx: &Ctx, worker: &mut Worker, range: std::ops::Range<usize>) {
    run_chunk_generic::<true>(ctx, worker, range);
}

#[inline(always)]
fn madd<const FMA: bool>(a: f32, b: f32, c: f32) -> f32 {
    if FMA {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

/// `y += a * x` over N lanes.
#[inline(always)]
fn axpy<const FMA: bool, const N: usize>(y: &mut [f32; N], a: f32, x: &[f32]) {
    let x: &[f32; N] = x[..N].try_into().unwrap_or(&[0.0; N]);
    for i in 0..N {
        y[i] = madd::<FMA>(a, x[i], y[i]);
    }
}

/// `y += sum_r coeff[r] * mat[r]` (rows of N, contiguous), with four independent partial sums
/// so consecutive FMAs do not wait on each other (FMA latency is ~4-5 cycles; one chain per
/// accumulator made the decoders latency-bound).
#[inline(always)]
fn mat_vec<const FMA: bool, const N: usize>(y: &mut [f32; N], coeff: &[f32], mat: &[f32]) {
    let rows = coeff.len();
    let mut acc = [[0.0f32; N]; 4];
    let mut r = 0;
    while r + 4 <= rows {
        for q in 0..4 {
            axpy::<FMA, N>(&mut acc[q], coeff[r + q], &mat[(r + q) * N..]);
        }
        r += 4;
    }
    while r < rows {
        axpy::<FMA, N>(&mut acc[0], coeff[r], &mat[r * N..]);
        r += 1;
    }
    for i in 0..N {
        y[i] += (acc[0][i] + acc[1][i]) + (acc[2][i] + acc[3][i]);
    }
}

/// `y += sum_t val[t] * mat[rows[t]]` over the 9 OneBlob rows, three partial sums.
#[inline(always)]
fn blob_vec<const FMA: bool>(y: &mut [f32; HIDDEN], rows: &[usize; 9], val: &[f32; 9], mat: &[f32]) {
    let mut acc = [[0.0f32; HIDDEN]; 3];
    for t in 0..9 {
        axpy::<FMA, HIDDEN>(&mut acc[t % 3], val[t], &mat[rows[t] * HIDDEN..]);
    }
    for i in 0..HIDDEN {
        y[i] += acc[0][i] + acc[1][i] + acc[2][i];
    }
}

/// `sum x * y` over N lanes (lane-parallel partial sums, then reduced).
#[inline(always)]
fn dot<const FMA: bool, const N: usize>(x: &[f32], y: &[f32; N]) -> f32 {
    let x: &[f32; N] = x[..N].try_into().unwrap_or(&[0.0; N]);
    let mut acc = [0.0f32; 8];
    for i in 0..N {
        acc[i % 8] = madd::<FMA>(x[i], y[i], acc[i % 8]);
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]))
}

/// Zeroes the gradient of inactive ReLU units (`a = 0`), without branches.
#[inline(always)]
fn relu_mask<const N: usize>(d: &mut [f32; N], a: &[f32; N]) {
    for j in 0..N {
        d[j] = if a[j] > 0.0 { d[j] } else { 0.0 };
    }
}

#[inline(always)]
fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Forward of one sample up to the SDF (encodings, grid with derivatives, geometry decoder).
#[inline(always)]
fn forward_geometry<const FMA: bool>(ctx: &Ctx, p: [f32; 3], s: &mut Sample) {
    let lay = &ctx.field.layout;
    let prm = ctx.params;
    s.p = p;
    let mut x = [0.0f32; 3];
    for k in 0..3 {
        let v = (p[k] - ctx.min[k]) * ctx.inv_ext[k];
        s.inside[k] = (0.0..=1.0).contains(&v);
        x[k] = v.clamp(0.0, 1.0);
    }
    // OneBlob window: bins floor(16 x) - 1 ..= + 1.
    let n = BINS as f32;
    for a in 0..3 {
        let b = ((x[a] * n) as i32).min(BINS as i32 - 1);
        for t in 0..3 {
            let k = b - 1 + t as i32;
            let slot = a * 3 + t;
            if (0..BINS as i32).contains(&k) {
                let ul = (k as f32 - x[a] * n).clamp(-1.0, 1.0);
                let ur = ((k + 1) as f32 - x[a] * n).clamp(-1.0, 1.0);
                s.rows[slot] = a * BINS + k as usize;
                s.val[slot] = quartic_cdf_f32(ur) - quartic_cdf_f32(ul);
                s.dval[slot] = n * (quartic_pdf_f32(ul) - quartic_pdf_f32(ur));
            } else {
                s.rows[slot] = a * BINS;
                s.val[slot] = 0.0;
                s.dval[slot] = 0.0;
            }
        }
    }
    // Hash grid with spatial derivatives, all levels at once.
    encode_grid::<FMA>(&ctx.lv, &prm[lay.grid.clone()], &x, &mut s.grid, &mut s.dgrid);
    decode_geometry::<FMA>(ctx, s)
}

/// Grid features of every level at normalised position `x` (in [0, 1]^3) and their
/// derivatives w.r.t. `x`; `grid` is the table (entry pairs), described by `lv`.
#[inline(always)]
fn encode_grid<const FMA: bool>(
    lv: &LevelLanes,
    grid: &[f32],
    x: &[f32; 3],
    out: &mut [f32; GRID_DIM],
    dout: &mut [[f32; GRID_DIM]; 3],
) {
    #[cfg(target_arch = "x86_64")]
    if FMA {
        // SAFETY: FMA = true on x86-64 only in the AVX2+FMA kernels; x is in [0, 1]; the
        // callers checked (`check_levels`) that the levels index within `grid`.
        unsafe { crate::grid_avx2::encode(&lv.as_lanes(), grid, x, out, dout) };
        return;
    }
    let cells = lv.cells::<FMA>(x);
    let (mut v0, mut v1) = ([0.0f32; LEVELS], [0.0f32; LEVELS]);
    let (mut d0, mut d1) = ([[0.0f32; LEVELS]; 3], [[0.0f32; LEVELS]; 3]);
    for c in 0..8u32 {
        let e = lv.entries(&cells, c);
        let (mut g0, mut g1) = ([0.0f32; LEVELS], [0.0f32; LEVELS]);
        for l in 0..LEVELS {
            let i = 2 * e[l] as usize;
            g0[l] = grid[i];
            g1[l] = grid[i + 1];
        }
        let (w, dw) = lv.weights(&cells, c);
        for l in 0..LEVELS {
            v0[l] = madd::<FMA>(w[l], g0[l], v0[l]);
            v1[l] = madd::<FMA>(w[l], g1[l], v1[l]);
        }
        for k in 0..3 {
            for l in 0..LEVELS {
                d0[k][l] = madd::<FMA>(dw[k][l], g0[l], d0[k][l]);
                d1[k][l] = madd::<FMA>(dw[k][l], g1[l], d1[k][l]);
            }
        }
    }
    for l in 0..LEVELS {
        out[2 * l] = v0[l];
        out[2 * l + 1] = v1[l];
        for k in 0..3 {
            dout[k][2 * l] = d0[k][l];
            dout[k][2 * l + 1] = d1[k][l];
        }
    }
}

/// Geometry decoder of one encoded sample: sparse OneBlob rows + dense grid rows.
#[inline(always)]
fn decode_geometry<const FMA: bool>(ctx: &Ctx, s: &mut Sample) {
    let lay = &ctx.field.layout;
    let prm = ctx.params;
    let w1 = &prm[lay.w1.clone()];
    let mut h = [0.0f32; HIDDEN];
    blob_vec::<FMA>(&mut h, &s.rows, &s.val, w1);
    mat_vec::<FMA, HIDDEN>(&mut h, &s.grid, &w1[ENC_DIM * HIDDEN..]);
    for j in 0..HIDDEN {
        s.a1[j] = h[j].max(0.0);
    }
    let w2 = &prm[lay.w2.clone()];
    let mut out = [0.0f32; GEO_OUT];
    // Inactive units have a1 = 0: no branch (their pattern is unpredictable).
    mat_vec::<FMA, GEO_OUT>(&mut out, &s.a1, w2);
    s.out = out;
}

/// Colour decoder of one sample.
#[inline(always)]
fn forward_colour<const FMA: bool>(ctx: &Ctx, s: &mut Sample) {
    let lay = &ctx.field.layout;
    let c1 = &ctx.params[lay.c1.clone()];
    let mut h = [0.0f32; HIDDEN];
    blob_vec::<FMA>(&mut h, &s.rows, &s.val, c1);
    mat_vec::<FMA, HIDDEN>(&mut h, &s.out[1..], &c1[ENC_DIM * HIDDEN..]);
    let c2 = &ctx.params[lay.c2.clone()];
    let mut o = [0.0f32; 3];
    for j in 0..HIDDEN {
        s.a2[j] = h[j].max(0.0);
    }
    for j in 0..HIDDEN {
        axpy::<FMA, 3>(&mut o, s.a2[j], &c2[j * 3..]);
    }
    s.c = o.map(sigmoid);
}

/// Adds `val[t] * d` to the 9 OneBlob rows of sample `s` in the weight gradient whose rows
/// start at `base` (the sparse part of a first-layer weight gradient).
#[inline(always)]
fn blob_rows_grad<const FMA: bool>(grad: &mut [f32], base: usize, s: &Sample, d: &[f32; HIDDEN]) {
    for t in 0..9 {
        let r = base + s.rows[t] * HIDDEN;
        let g: &mut [f32; HIDDEN] = (&mut grad[r..r + HIDDEN]).try_into().unwrap_or_else(|_| unreachable!());
        axpy::<FMA, HIDDEN>(g, s.val[t], d);
    }
}

/// Backward of one sample; returns dL/dp (world). Adds weight and table gradients to `grad`
/// in Map mode.
#[inline(always)]
fn backward_sample<const FMA: bool>(
    ctx: &Ctx,
    s: &Sample,
    ds: f32,
    dc: Option<[f32; 3]>,
    index: usize,
    sinks: &mut Sinks,
) -> [f32; 3] {
    let Sinks { grad, log, rg } = sinks;
    let lay = &ctx.field.layout;
    let prm = ctx.params;
    let map = ctx.mode == Mode::Map;
    let mut d_blob = [0.0f32; 9];
    let mut dout = [0.0f32; GEO_OUT];
    dout[0] = ds;
    if let Some(dc) = dc {
        let dz2 = [0, 1, 2].map(|o| dc[o] * s.c[o] * (1.0 - s.c[o]));
        let mut da2 = [0.0f32; HIDDEN];
        for o in 0..3 {
            axpy::<FMA, HIDDEN>(&mut da2, dz2[o], &ctx.t.c2[o]);
        }
        relu_mask(&mut da2, &s.a2);
        let c1 = &prm[lay.c1.clone()];
        for t in 0..9 {
            d_blob[t] = dot::<FMA, HIDDEN>(&c1[s.rows[t] * HIDDEN..], &da2);
        }
        let mut d_feat = [0.0f32; GEO_OUT];
        mat_vec::<FMA, GEO_OUT>(&mut d_feat, &da2, ctx.t.c1o.as_flattened());
        dout[1..GEO_OUT].copy_from_slice(&d_feat[..GEO_OUT - 1]);
        if map {
            // Sparse OneBlob rows here; the dense rows (c1 features, c2) per ray, see `RayGrads`.
            blob_rows_grad::<FMA>(grad, lay.c1.start, s, &da2);
            rg.colour.push(index as u16);
            rg.da2[index] = da2;
            rg.dz2[index] = dz2;
        }
    }
    let mut da1 = [0.0f32; HIDDEN];
    mat_vec::<FMA, HIDDEN>(&mut da1, &dout, ctx.t.w2.as_flattened());
    relu_mask(&mut da1, &s.a1);
    let w1 = &prm[lay.w1.clone()];
    let mut dx = [0.0f32; 3];
    for t in 0..9 {
        let d = d_blob[t] + dot::<FMA, HIDDEN>(&w1[s.rows[t] * HIDDEN..], &da1);
        dx[t / 3] = madd::<FMA>(d, s.dval[t], dx[t / 3]);
    }
    let mut dgrid = [0.0f32; GRID_DIM];
    mat_vec::<FMA, GRID_DIM>(&mut dgrid, &da1, ctx.t.w1g.as_flattened());
    for k in 0..3 {
        dx[k] += dot::<FMA, GRID_DIM>(&s.dgrid[k], &dgrid);
    }
    if map {
        // Sparse OneBlob rows here; the dense rows (w1 grid rows, w2) per ray, see `RayGrads`.
        blob_rows_grad::<FMA>(grad, lay.w1.start, s, &da1);
        rg.geo.push(index as u16);
        rg.da1[index] = da1;
        rg.dout[index] = dout;
        // Table gradient: logged, applied level by level after the pass.
        let mut x = [0.0f32; 3];
        for k in 0..3 {
            x[k] = ((s.p[k] - ctx.min[k]) * ctx.inv_ext[k]).clamp(0.0, 1.0);
        }
        log.push(x, &dgrid);
    }
    [0, 1, 2].map(|k| if s.inside[k] { dx[k] * ctx.inv_ext[k] } else { 0.0 })
}

#[inline(always)]
fn run_chunk_generic<const FMA: bool>(ctx: &Ctx, worker: &mut Worker, range: std::ops::Range<usize>) {
    let ns = ctx.render.samples_per_ray();
    let tr = ctx.field.config.truncation_m;
    let trf = tr as f32;
    let k_bell = ctx.render.bell_sharpness as f32;
    let norms = &ctx.norms;
    let Worker { samples, z, grad, log, rg, pose_grad, renders, stats } = worker;
    let samples = &mut samples[..ns];
    let z = &mut z[..ns];
    let mut bell = [0.0f32; MAX_SAMPLES];
    let mut keep = [false; MAX_SAMPLES];
    let mut points = [[0.0f32; 3]; MAX_SAMPLES];
    for ri in range {
        let ray = &ctx.batch.rays[ri];
        sample_depths(ray, ri, ctx.render, z);
        let pose = &ctx.batch.world_from_cam[ray.pose as usize];
        let d = pose.transform_vector(&rodyn_geom::Vec3::new(
            ray.dir_cam[0] as f64,
            ray.dir_cam[1] as f64,
            ray.dir_cam[2] as f64,
        ));
        let o = pose.translation;
        for i in 0..ns {
            let p = o + d * z[i];
            points[i] = [p.x as f32, p.y as f32, p.z as f32];
        }
        // Forward in depth order, stopping once a sample is past both the truncation (first
        // sign change + tr) and every loss band (behind D + tr, or no depth): it and all later
        // samples (sorted) have zero weight, zero loss and zero gradient, so the results are
        // those of evaluating all of them.
        let d_obs = ray.depth_m as f64;
        let mut cross: Option<f64> = None;
        let mut n_eval = ns;
        for i in 0..ns {
            // (`z > D` too: at `z = D - tr` rounding can put a sample outside both the free-space
            // and the tail test, and later samples are back in the band.)
            let behind_bands =
                d_obs <= 0.0 || (z[i] > d_obs && band(z[i], d_obs, tr, ctx.loss.middle_band) == Band::None);
            if behind_bands && cross.is_some_and(|zc| z[i] >= zc + tr) {
                n_eval = i;
                break;
            }
            forward_geometry::<FMA>(ctx, points[i], &mut samples[i]);
            if cross.is_none() && i > 0 && samples[i - 1].out[0] * samples[i].out[0] < 0.0 {
                cross = Some(z[i - 1]);
            }
        }
        let ns = n_eval;
        stats.samples += ns;
        // Weights with truncation after the first sign change.
        let mut total = 1e-8f32;
        for i in 0..ns {
            keep[i] = cross.is_none_or(|zc| z[i] < zc + tr);
            let sg = sigmoid(k_bell * samples[i].out[0]);
            bell[i] = if keep[i] { sg * (1.0 - sg) } else { 0.0 };
            total += bell[i];
        }
        let inv_total = 1.0 / total;
        let (mut col, mut depth) = ([0.0f32; 3], 0.0f32);
        for i in 0..ns {
            if bell[i] > 0.0 {
                forward_colour::<FMA>(ctx, &mut samples[i]);
                stats.colour_samples += 1;
                let w = bell[i] * inv_total;
                for k in 0..3 {
                    col[k] = madd::<FMA>(w, samples[i].c[k], col[k]);
                }
                depth = madd::<FMA>(w, z[i] as f32, depth);
            }
        }
        let mut var = 0.0f32;
        let mut a_sum = 0.0f32;
        for i in 0..ns {
            let w = bell[i] * inv_total;
            let dz = z[i] as f32 - depth;
            var = madd::<FMA>(w, dz * dz, var);
            a_sum = madd::<FMA>(w, dz, a_sum);
        }
        renders.push([col[0], col[1], col[2], depth, var]);
        // Loss and its derivatives w.r.t. colour, depth and variance.
        let m = ray.weight as f64;
        let d_obs = ray.depth_m as f64;
        let mut d_col = [0.0f32; 3];
        for k in 0..3 {
            let r = col[k] as f64 - ray.rgb[k] as f64;
            stats.loss.rgb += m * norms.rgb * r * r;
            d_col[k] = (m * norms.rgb * 2.0 * r) as f32;
        }
        let (mut d_depth, mut d_var) = (0.0f32, 0.0f32);
        if d_obs > 0.0 {
            let r = depth as f64 - d_obs;
            match ctx.loss.depth_form {
                DepthLoss::Plain => {
                    stats.loss.depth += m * norms.depth * r * r;
                    d_depth = (m * norms.depth * 2.0 * r) as f32;
                }
                DepthLoss::VarianceNormalised => {
                    let v = var as f64 + ctx.loss.variance_eps;
                    stats.loss.depth += m * norms.depth * r * r / v;
                    d_depth = (m * norms.depth * 2.0 * r / v) as f32;
                    d_var = (-m * norms.depth * r * r / (v * v)) as f32;
                }
            }
        }
        // dL/dw_i, then through the normalisation.
        let mut dw_dot_w = 0.0f32;
        let mut dw = [0.0f32; MAX_SAMPLES];
        for i in 0..ns {
            if bell[i] > 0.0 {
                let c = &samples[i].c;
                let zi = z[i] as f32;
                let dz = zi - depth;
                let v = d_col[0] * c[0]
                    + d_col[1] * c[1]
                    + d_col[2] * c[2]
                    + d_depth * zi
                    + d_var * (dz * dz - 2.0 * a_sum * zi);
                dw[i] = v;
                dw_dot_w = madd::<FMA>(v, bell[i] * inv_total, dw_dot_w);
            }
        }
        let pg = &mut pose_grad[ray.pose as usize];
        for i in 0..ns {
            let s = &samples[i];
            let si = s.out[0];
            let mut ds = 0.0f32;
            if keep[i] {
                let sg = sigmoid(k_bell * si);
                ds = (dw[i] - dw_dot_w) * inv_total * k_bell * sg * (1.0 - sg) * (1.0 - 2.0 * sg);
            }
            match band(z[i], d_obs, tr, ctx.loss.middle_band) {
                Band::FreeSpace => {
                    let r = si as f64 - 1.0;
                    stats.loss.free_space += m * norms.free_space * r * r;
                    ds += (m * norms.free_space * 2.0 * r) as f32;
                }
                Band::Middle => {
                    let r = z[i] + si as f64 * tr - d_obs;
                    stats.loss.sdf_middle += m * norms.middle * r * r;
                    ds += (m * norms.middle * 2.0 * r) as f32 * trf;
                }
                Band::Tail => {
                    let r = z[i] + si as f64 * tr - d_obs;
                    stats.loss.sdf_tail += m * norms.tail * r * r;
                    ds += (m * norms.tail * 2.0 * r) as f32 * trf;
                }
                Band::None => {}
            }
            if ctx.mode == Mode::Render {
                continue;
            }
            let w = bell[i] * inv_total;
            let dc = (bell[i] > 0.0).then(|| [d_col[0] * w, d_col[1] * w, d_col[2] * w]);
            if ds == 0.0 && dc.is_none_or(|c| c == [0.0; 3]) {
                continue;
            }
            stats.backward_samples += 1;
            let dp = backward_sample::<FMA>(ctx, s, ds, dc, i, &mut Sinks { grad, log, rg });
            let (p, g) = (s.p.map(|v| v as f64), dp.map(|v| v as f64));
            pg[0] += g[0];
            pg[1] += g[1];
            pg[2] += g[2];
            pg[3] += p[1] * g[2] - p[2] * g[1];
            pg[4] += p[2] * g[0] - p[0] * g[2];
            pg[5] += p[0] * g[1] - p[1] * g[0];
        }
        if ctx.mode == Mode::Map {
            let lay = &ctx.field.layout;
            let smp = &*samples;
            outer_rows::<FMA, HIDDEN>(
                grad,
                lay.w1.start + ENC_DIM * HIDDEN,
                GRID_DIM,
                &rg.geo,
                |s| &smp[s].grid,
                |s| &rg.da1[s],
            );
            outer_rows::<FMA, GEO_OUT>(grad, lay.w2.start, HIDDEN, &rg.geo, |s| &smp[s].a1, |s| &rg.dout[s]);
            outer_rows::<FMA, HIDDEN>(
                grad,
                lay.c1.start + ENC_DIM * HIDDEN,
                GEO_OUT - 1,
                &rg.colour,
                |s| &smp[s].out[1..],
                |s| &rg.da2[s],
            );
            outer_rows::<FMA, 3>(grad, lay.c2.start, HIDDEN, &rg.colour, |s| &smp[s].a2, |s| &rg.dz2[s]);
            rg.geo.clear();
            rg.colour.clear();
        }
    }
}
