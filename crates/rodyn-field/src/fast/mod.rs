//! The fast path: one fused kernel per ray (sample, encode, decode, render, loss, backward),
//! f32, vectorised over the 32 hidden units, sparse in the OneBlob inputs (only 3 of 16 bins
//! per axis are non-zero), skipping the colour decoder where the weight is zero and the
//! backward where a sample has no gradient. Rays are split in fixed contiguous chunks, one per
//! worker with its own gradient buffer (merged without atomics), so results depend on the
//! thread count only, not on scheduling.
//!
//! Layout: [`kernel`] (the per-ray stages), [`decoder`] (one sample forward and backward),
//! [`grid`] (the hash grid across levels, the table-gradient log), `grid_avx2` (its AVX2
//! code), [`smooth`] (the smoothness pass), [`vecmath`] (the decoders' vector operations).
//! Every kernel is generic over an [`Isa`](crate::simd::Isa) and compiled once per variant;
//! the AVX2+FMA instances run inside `#[target_feature]` functions entered only with a token
//! from run-time detection (see [`crate::simd`]).

mod decoder;
pub(crate) mod grid;
#[cfg(target_arch = "x86_64")]
pub(crate) mod grid_avx2;
mod kernel;
mod query;
mod smooth;
mod vecmath;

use crate::config::*;
use crate::field::Field;
use crate::rays::{outlier_ratio, outlier_threshold, pre_role, BandCounts, RayBatch, RayRole};
use crate::simd::{IsaChoice, Plain};
use crate::smoothness::Lattice;
use crate::{FieldError, LossBreakdown};
use decoder::{RayGrads, Transposed};
use grid::{apply_logs, LevelLanes, ScatterLog};
use kernel::{probe_ray, ray_depths, Ctx, RayScratch};
use rayon::prelude::*;
use smooth::SmoothJob;

/// Largest samples per ray the engine supports.
pub const MAX_SAMPLES: usize = 512;

/// Which kernel variant [`Kernel::Auto`] runs on this machine: `"avx2+fma"`, `"neon"` or
/// `"portable"`.
pub fn simd_level() -> &'static str {
    IsaChoice::best().name()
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
    /// Samples evaluated by the probe phase (the outlier test's render, geometry only).
    pub probe_samples: usize,
    /// Rays with every loss term (see [`LossConfig`]).
    pub valid_rays: usize,
    /// Rays the outlier test removed.
    pub outlier_rays: usize,
    /// Rays dropped (weight 0 or depth beyond the map box).
    pub dropped_rays: usize,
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
        self.probe_samples += o.probe_samples;
        self.valid_rays += o.valid_rays;
        self.outlier_rays += o.outlier_rays;
        self.dropped_rays += o.dropped_rays;
    }
}

/// A worker's buffers (allocated once, reused every pass).
pub(crate) struct Worker {
    scratch: RayScratch,
    /// Decoder gradients (the table's part is filled level by level after the pass: see
    /// [`ScatterLog`]); full parameter length so decoder indices are the layout's.
    grad: Vec<f32>,
    /// Table gradient contributions of this worker's samples, applied after the pass.
    pub(crate) log: ScatterLog,
    /// The current ray's output-side gradients (Map mode).
    rg: RayGrads,
    pose_grad: Vec<[f64; 6]>,
    renders: Vec<[f32; 5]>,
    surfaces: Vec<bool>,
    stats: PassStats,
    /// Probe phase, per ray of the chunk: role before the outlier test, outlier ratio, band
    /// counts if valid.
    probe: Vec<(RayRole, f32, BandCounts)>,
}

impl Worker {
    fn new() -> Self {
        Self {
            scratch: RayScratch::new(MAX_SAMPLES),
            grad: Vec::new(),
            log: ScatterLog::default(),
            rg: RayGrads::new(MAX_SAMPLES),
            pose_grad: Vec::new(),
            renders: Vec::new(),
            surfaces: Vec::new(),
            stats: PassStats::default(),
            probe: Vec::new(),
        }
    }
}

/// Which kernel variant an [`Engine`] runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Kernel {
    /// The fastest this CPU supports ([`simd_level`]).
    #[default]
    Auto,
    /// The portable, unfused one on every architecture (what machines without AVX2+FMA run on
    /// x86-64; tests use it to check that path on any machine).
    Portable,
}

/// The fast engine. Keeps per-worker buffers between passes: no allocation per iteration once
/// warm.
pub struct Engine {
    workers: Vec<Worker>,
    isa: IsaChoice,
    /// Merged parameter gradient of the last Map pass (layout of [`Field::params`]).
    pub grad: Vec<f32>,
    /// Pose gradients of the last Track/Map pass (left perturbation, `[rho; phi]`).
    pub pose_grad: Vec<[f64; 6]>,
    /// Per ray of the last pass: rendered colour (3), depth, variance.
    pub renders: Vec<[f32; 5]>,
    /// Per ray of the last pass: whether the SDF changed sign along it (the map has a surface
    /// there).
    surfaces: Vec<bool>,
    /// Per ray of the last pass: its role in the loss.
    roles: Vec<RayRole>,
}

impl Engine {
    /// An engine with `workers` chunks (0: the rayon pool's thread count).
    pub fn new(workers: usize) -> Self {
        let n = if workers == 0 { rayon::current_num_threads() } else { workers };
        Self {
            workers: (0..n).map(|_| Worker::new()).collect(),
            isa: IsaChoice::best(),
            grad: Vec::new(),
            pose_grad: Vec::new(),
            renders: Vec::new(),
            surfaces: Vec::new(),
            roles: Vec::new(),
        }
    }

    /// Chooses the kernel variant (default [`Kernel::Auto`]).
    pub fn set_kernel(&mut self, kernel: Kernel) {
        self.isa = match kernel {
            Kernel::Auto => IsaChoice::best(),
            Kernel::Portable => IsaChoice::Plain,
        };
    }

    /// The name of the variant this engine runs (`"avx2+fma"`, `"neon"`, `"portable"`).
    pub fn kernel_name(&self) -> &'static str {
        self.isa.name()
    }

    /// Number of worker chunks.
    pub fn workers(&self) -> usize {
        self.workers.len()
    }

    /// Runs one pass over `batch`. Map and Fit modes fill [`Engine::grad`]; Track, Map and Fit fill
    /// [`Engine::pose_grad`]; every mode fills [`Engine::renders`] (every ray, whatever its role).
    ///
    /// Two phases: a probe gives every ray its role (see [`LossConfig`]: dropped, counted or
    /// valid; the outlier test needs the median over the batch of each ray's rendered depth
    /// error, so with `outlier_factor` set the probe renders depth and variance, geometry only)
    /// and the band counts of the valid rays; then the fused kernel runs with the resulting
    /// normalisation, the loss and backward on valid rays only.
    pub fn run(
        &mut self,
        field: &Field,
        batch: &RayBatch,
        render: &RenderConfig,
        loss: &LossConfig,
        mode: Mode,
    ) -> Result<PassStats, FieldError> {
        self.run_pass(field, batch, render, loss, mode, None)
    }

    /// [`Engine::run`] with the outlier test on given ratios (`|D - D^| / sqrt(V + 1e-10)` per
    /// ray, e.g. [`Engine::last_ratios`] of the previous pass over the same rays) instead of
    /// the probe's render: the probe then only assigns roles and counts bands, no forward.
    pub fn run_with_ratios(
        &mut self,
        field: &Field,
        batch: &RayBatch,
        render: &RenderConfig,
        loss: &LossConfig,
        mode: Mode,
        ratios: &[f32],
    ) -> Result<PassStats, FieldError> {
        if ratios.len() != batch.rays.len() {
            return Err(FieldError::Batch(format!("{} outlier ratios for {} rays", ratios.len(), batch.rays.len())));
        }
        self.run_pass(field, batch, render, loss, mode, Some(ratios))
    }

    /// The outlier-test ratio `|D - D^| / sqrt(V + 1e-10)` of every ray of the last pass (over
    /// `batch`, the batch it ran on), from its renders; infinite for rays without a surface if
    /// `loss.no_surface_outliers`.
    pub fn last_ratios(&self, batch: &RayBatch, loss: &LossConfig) -> Vec<f32> {
        let rule = loss.no_surface_outliers;
        (self.renders.iter().zip(&self.surfaces).zip(&batch.rays))
            .map(|((r, &s), ray)| outlier_ratio(ray.depth_m, r[3], r[4], s, rule))
            .collect()
    }

    /// Per ray of the last pass: whether the SDF changed sign along it (a ray without a
    /// surface renders from its first samples, see [`NoCrossing`](crate::NoCrossing)).
    pub fn ray_surface(&self) -> impl Iterator<Item = bool> + '_ {
        self.surfaces.iter().copied()
    }

    fn run_pass(
        &mut self,
        field: &Field,
        batch: &RayBatch,
        render: &RenderConfig,
        loss: &LossConfig,
        mode: Mode,
        given: Option<&[f32]>,
    ) -> Result<PassStats, FieldError> {
        batch.validate()?;
        render.validate()?;
        loss.validate()?;
        let b = field.bound();
        let lanes = LevelLanes::of(field)?;
        let grid = lanes.view(&field.params()[field.layout().grid.clone()]).ok_or(FieldError::Config {
            field: "grid layout",
            message: "table length does not match the levels".into(),
        })?;
        let tr = field.config().truncation_m;
        let mut ctx = Ctx {
            field,
            params: field.params(),
            batch,
            render,
            loss,
            norms: BandCounts::default().norms(loss, render.samples_per_ray()),
            roles: &[],
            mode,
            min: [b.min[0] as f32, b.min[1] as f32, b.min[2] as f32],
            inv_ext: [0, 1, 2].map(|k| (1.0 / (b.max[k] - b.min[k])) as f32),
            grid,
            t: Transposed::new(field),
        };
        let n_rays = batch.rays.len();
        let chunk = n_rays.div_ceil(self.workers.len());
        let n_params = field.params().len();
        let n_poses = batch.world_from_cam.len();
        let dec = field.layout().decoders();
        let isa = self.isa;
        // Phase 1: roles before the outlier test, outlier ratios, band counts.
        let probe = loss.outlier_factor.is_some() && mode != Mode::Fit;
        self.workers.par_iter_mut().enumerate().for_each(|(w, worker)| {
            let range = (w * chunk).min(n_rays)..((w + 1) * chunk).min(n_rays);
            worker.stats = PassStats::default();
            worker.probe.clear();
            for ri in range {
                let ray = &batch.rays[ri];
                let pose = &batch.world_from_cam[ray.pose as usize];
                let role = pre_role(ray, pose, (&b.min, &b.max), render, loss);
                let mut ratio = 0.0;
                if role != RayRole::Dropped && probe {
                    ratio = match given {
                        Some(r) => r[ri],
                        None => {
                            let (depth, var, n, surface) = probe_one(isa, &ctx, ray, ri, &mut worker.scratch);
                            worker.stats.probe_samples += n;
                            outlier_ratio(ray.depth_m, depth, var, surface, loss.no_surface_outliers)
                        }
                    };
                }
                let mut counts = BandCounts::default();
                if role == RayRole::Valid {
                    let z = ray_depths(&ctx, ray, ri, &mut worker.scratch);
                    counts.add_valid(z, ray.depth_m as f64, tr, loss.middle_band);
                } else if role == RayRole::Counted {
                    counts.counted_rays = 1;
                }
                worker.probe.push((role, ratio, counts));
            }
        });
        // The outlier threshold over the batch (non-dropped rays), final roles and counts.
        let mut ratios: Vec<f32> = Vec::with_capacity(n_rays);
        for wk in &self.workers {
            ratios.extend(wk.probe.iter().filter(|p| p.0 != RayRole::Dropped).map(|p| p.1));
        }
        let threshold = match loss.outlier_factor {
            Some(k) => outlier_threshold(&mut ratios, k),
            None => f32::INFINITY,
        };
        let mut counts = BandCounts::default();
        let (mut outliers, mut dropped) = (0, 0);
        self.roles.clear();
        for wk in &self.workers {
            for &(role, ratio, c) in &wk.probe {
                let role = match role {
                    // (`!(<)`: a NaN ratio is an outlier too.)
                    RayRole::Valid if probe && !(ratio < threshold) => {
                        outliers += 1;
                        counts.counted_rays += 1;
                        RayRole::Counted
                    }
                    r => {
                        counts += c;
                        dropped += usize::from(r == RayRole::Dropped);
                        r
                    }
                };
                self.roles.push(role);
            }
        }
        ctx.norms = counts.norms(loss, render.samples_per_ray());
        ctx.roles = &self.roles;
        // Phase 2: the fused kernel.
        let ctx = &ctx;
        self.workers.par_iter_mut().enumerate().for_each(|(w, worker)| {
            let range = (w * chunk).min(n_rays)..((w + 1) * chunk).min(n_rays);
            worker.pose_grad.clear();
            worker.pose_grad.resize(n_poses, [0.0; 6]);
            worker.renders.clear();
            worker.surfaces.clear();
            if mode.updates_map() {
                if worker.grad.len() == n_params {
                    worker.grad[dec.clone()].fill(0.0);
                } else {
                    worker.grad.clear();
                    worker.grad.resize(n_params, 0.0);
                }
                worker.log.clear();
            }
            run_chunk(isa, ctx, worker, range);
        });
        // Merge (fixed order: deterministic for a given worker count).
        let mut stats = PassStats {
            valid_rays: counts.valid_rays,
            outlier_rays: outliers,
            dropped_rays: dropped,
            ..Default::default()
        };
        self.pose_grad.clear();
        self.pose_grad.resize(n_poses, [0.0; 6]);
        self.renders.clear();
        self.surfaces.clear();
        for wk in &self.workers {
            stats += wk.stats;
            for (a, b) in self.pose_grad.iter_mut().zip(&wk.pose_grad) {
                for k in 0..6 {
                    a[k] += b[k];
                }
            }
            self.renders.extend_from_slice(&wk.renders);
            self.surfaces.extend_from_slice(&wk.surfaces);
        }
        if mode.updates_map() {
            self.grad.resize(n_params, 0.0);
            let workers = &self.workers;
            let (table, decoders) = self.grad.split_at_mut(dec.start);
            decoders.copy_from_slice(&workers[0].grad[dec.clone()]);
            for wk in &workers[1..] {
                for (o, g) in decoders.iter_mut().zip(&wk.grad[dec.clone()]) {
                    *o += g;
                }
            }
            let table = &mut table[field.layout().grid.clone()];
            table.par_chunks_mut(1 << 16).for_each(|c| c.fill(0.0));
            apply_logs(isa, &lanes, workers, table);
        }
        stats.loss.total =
            stats.loss.rgb + stats.loss.depth + stats.loss.free_space + stats.loss.sdf_middle + stats.loss.sdf_tail;
        Ok(stats)
    }

    /// The role of each ray in the last pass's loss, as `(valid, counted)` flags: valid rays
    /// have every term, counted ones only count in the colour denominator, others were dropped.
    pub fn ray_valid(&self) -> impl Iterator<Item = bool> + '_ {
        self.roles.iter().map(|r| *r == RayRole::Valid)
    }

    /// The field at `points` (world, metres): per point `[s, r, g, b]`, `s` the SDF in units of
    /// the truncation, the colour in [0, 1] if `colour` (else 0). Parallel over the points;
    /// non-finite points give the values at the nearest box face (as in a pass).
    pub fn query(&mut self, field: &Field, points: &[[f32; 3]], colour: bool) -> Result<Vec<[f32; 4]>, FieldError> {
        let lanes = LevelLanes::of(field)?;
        let grid = lanes.view(&field.params()[field.layout().grid.clone()]).ok_or(FieldError::Config {
            field: "grid layout",
            message: "table length does not match the levels".into(),
        })?;
        let b = field.bound();
        let batch = RayBatch::default();
        let (render, loss) = (RenderConfig::default(), LossConfig::default());
        let ctx = Ctx {
            field,
            params: field.params(),
            batch: &batch,
            render: &render,
            loss: &loss,
            norms: BandCounts::default().norms(&loss, render.samples_per_ray()),
            roles: &[],
            mode: Mode::Render,
            min: [b.min[0] as f32, b.min[1] as f32, b.min[2] as f32],
            inv_ext: [0, 1, 2].map(|k| (1.0 / (b.max[k] - b.min[k])) as f32),
            grid,
            t: Transposed::new(field),
        };
        let mut out = vec![[0.0f32; 4]; points.len()];
        let isa = self.isa;
        const CHUNK: usize = 4096;
        out.par_chunks_mut(CHUNK).zip(points.par_chunks(CHUNK)).for_each(|(o, p)| query_chunk(isa, &ctx, p, colour, o));
        Ok(out)
    }

    /// The smoothness term (see [`crate::smoothness`]) on `lattice` with `weight`: returns the
    /// loss and adds its gradient to [`Engine::grad`] (call it after a Map pass, before the
    /// optimiser step; a gradient of another length is first reset to zeros). Lattice planes
    /// are split among the workers, each with its own buffer, merged in a fixed order.
    pub fn smoothness(&mut self, field: &Field, lattice: &Lattice, weight: f64) -> Result<f64, FieldError> {
        if !(weight.is_finite() && weight >= 0.0) {
            return Err(FieldError::Config { field: "smoothness.weight", message: format!("{weight} must be >= 0") });
        }
        lattice.validate()?;
        let lanes = LevelLanes::of(field)?;
        let grid = lanes.view(&field.params()[field.layout().grid.clone()]).ok_or(FieldError::Config {
            field: "grid layout",
            message: "table length does not match the levels".into(),
        })?;
        let b = field.bound();
        let n = lattice.n;
        let job = SmoothJob {
            grid,
            lattice,
            min: b.min,
            inv_ext: [0, 1, 2].map(|k| 1.0 / (b.max[k] - b.min[k])),
            norm: (weight / ((n + 1) * (n + 1) * (n + 1)) as f64) as f32,
        };
        let per = n.div_ceil(self.workers.len());
        let isa = self.isa;
        let losses: Vec<f64> = self
            .workers
            .par_iter_mut()
            .enumerate()
            .map(|(w, worker)| {
                worker.log.clear();
                let planes = (w * per).min(n)..((w + 1) * per).min(n);
                smooth_planes(isa, &job, planes, &mut worker.log)
            })
            .collect();
        let n_params = field.params().len();
        if self.grad.len() != n_params {
            self.grad.clear();
            self.grad.resize(n_params, 0.0);
        }
        apply_logs(isa, &lanes, &self.workers, &mut self.grad[field.layout().grid.clone()]);
        Ok(losses.iter().sum())
    }
}

/// [`kernel::run_chunk`] for the chosen variant; the AVX2 instance compiled with AVX2+FMA.
fn run_chunk(isa: IsaChoice, ctx: &Ctx, worker: &mut Worker, range: std::ops::Range<usize>) {
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn avx2(t: crate::simd::Avx2Fma, ctx: &Ctx, worker: &mut Worker, range: std::ops::Range<usize>) {
        kernel::run_chunk(t, ctx, worker, range)
    }
    match isa {
        IsaChoice::Plain => kernel::run_chunk(Plain, ctx, worker, range),
        #[cfg(target_arch = "aarch64")]
        IsaChoice::Neon => kernel::run_chunk(crate::simd::Neon, ctx, worker, range),
        // SAFETY: the token proves AVX2 and FMA were detected on this CPU.
        #[cfg(target_arch = "x86_64")]
        IsaChoice::Avx2(t) => unsafe { avx2(t, ctx, worker, range) },
    }
}

/// [`kernel::probe_ray`] for the chosen variant; the AVX2 instance compiled with AVX2+FMA.
fn probe_one(
    isa: IsaChoice,
    ctx: &Ctx,
    ray: &crate::Ray,
    index: usize,
    sc: &mut RayScratch,
) -> (f32, f32, usize, bool) {
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn avx2(
        t: crate::simd::Avx2Fma,
        ctx: &Ctx,
        ray: &crate::Ray,
        index: usize,
        sc: &mut RayScratch,
    ) -> (f32, f32, usize, bool) {
        probe_ray(t, ctx, ray, index, sc)
    }
    match isa {
        IsaChoice::Plain => probe_ray(Plain, ctx, ray, index, sc),
        #[cfg(target_arch = "aarch64")]
        IsaChoice::Neon => probe_ray(crate::simd::Neon, ctx, ray, index, sc),
        // SAFETY: the token proves AVX2 and FMA were detected on this CPU.
        #[cfg(target_arch = "x86_64")]
        IsaChoice::Avx2(t) => unsafe { avx2(t, ctx, ray, index, sc) },
    }
}

/// [`query::query_points`] for the chosen variant; the AVX2 instance compiled with AVX2+FMA.
fn query_chunk(isa: IsaChoice, ctx: &Ctx, points: &[[f32; 3]], colour: bool, out: &mut [[f32; 4]]) {
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn avx2(t: crate::simd::Avx2Fma, ctx: &Ctx, points: &[[f32; 3]], colour: bool, out: &mut [[f32; 4]]) {
        query::query_points(t, ctx, points, colour, out)
    }
    match isa {
        IsaChoice::Plain => query::query_points(Plain, ctx, points, colour, out),
        #[cfg(target_arch = "aarch64")]
        IsaChoice::Neon => query::query_points(crate::simd::Neon, ctx, points, colour, out),
        // SAFETY: the token proves AVX2 and FMA were detected on this CPU.
        #[cfg(target_arch = "x86_64")]
        IsaChoice::Avx2(t) => unsafe { avx2(t, ctx, points, colour, out) },
    }
}

/// [`smooth::smooth_planes`] for the chosen variant; the AVX2 instance compiled with AVX2+FMA.
fn smooth_planes(isa: IsaChoice, job: &SmoothJob, planes: std::ops::Range<usize>, log: &mut ScatterLog) -> f64 {
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn avx2(
        t: crate::simd::Avx2Fma,
        job: &SmoothJob,
        planes: std::ops::Range<usize>,
        log: &mut ScatterLog,
    ) -> f64 {
        smooth::smooth_planes(t, job, planes, log)
    }
    match isa {
        IsaChoice::Plain => smooth::smooth_planes(Plain, job, planes, log),
        #[cfg(target_arch = "aarch64")]
        IsaChoice::Neon => smooth::smooth_planes(crate::simd::Neon, job, planes, log),
        // SAFETY: the token proves AVX2 and FMA were detected on this CPU.
        #[cfg(target_arch = "x86_64")]
        IsaChoice::Avx2(t) => unsafe { avx2(t, job, planes, log) },
    }
}
