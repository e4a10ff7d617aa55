//! DIS optical flow: Dense Inverse Search (Kroeger, Timofte, Dai, Van Gool, ECCV 2016).
//!
//! Coarse to fine over an area-averaged image pyramid, from the coarsest scale down to
//! `finest_scale`, each level:
//! 1. **Inverse search.** A grid of `patch_size`^2 patches of image a, `patch_stride` apart
//!    (plus a last one flush with the border). Each patch's displacement `u` minimises
//!    `sum_x (b(x + u) - a(x))^2` (with *mean normalisation*: minus the mean difference over the
//!    patch, for robustness to brightness changes) by inverse-compositional Gauss-Newton: the
//!    Hessian `H = sum grad a grad a^T` of the template is fixed, each iteration solves
//!    `du = H^-1 sum grad a (b(x + u) - a(x))` and sets `u <- u - du`. A result that is worse than
//!    its start (patch SSD) or moved farther than a patch size is dropped (the paper's rule).
//!    With *spatial propagation* (OpenCV's addition, on in its presets) the patches are swept
//!    forward then backward in raster order; before each half of the iterations a patch adopts
//!    its already-processed neighbour's displacement when that has a lower SSD.
//! 2. **Densification.** Each pixel's flow is the average of the displacements of the patches
//!    covering it, weighted by `1 / max(1, |b(x + u_i) - a(x)|)`.
//! 3. **Variational refinement** (paper section 2.3, after Brox et al. 2004): minimise
//!    `E(U) = sum_x delta Psi(E_I) + gamma Psi(E_G) + alpha Psi(E_S)`, with
//!    `E_I = (I_x du + I_y dv + I_z)^2 / (|grad I|^2 + zeta^2)` (brightness constancy),
//!    `E_G` the same for the two gradient components (gradient constancy), `E_S = |grad u|^2 +
//!    |grad v|^2` (smoothness), `Psi(s^2) = sqrt(s^2 + eps^2)`, `zeta = 0.1`, `eps = 0.001`,
//!    intensities in `[0, 255]`. Lagged non-linearity: `fixed_point_iterations` outer
//!    iterations, each `sor_iterations` red-black SOR sweeps (relaxation `omega`) on the
//!    linearised Euler-Lagrange equations for the increment.
//! 4. The flow is upsampled (bilinear, times 2) to initialise the next level; from
//!    `finest_scale` it is upsampled to full resolution.
//!
//! The kernels run on rows or stripes of patches in parallel (rayon) with results that do not
//! depend on the thread count. Each has a plain twin (`reference` functions in the tests).

use crate::error::{check_config, check_size, Result, VisionError};
use crate::flow::FlowField;
use crate::imgproc::{downsample2, gray_to_f32, image_from};
use rayon::prelude::*;
use rodyn_geom::Image;
use serde::{Deserialize, Serialize};

/// Variational refinement parameters (OpenCV's `VariationalRefinement` defaults).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RefinementConfig {
    /// Outer (fixed-point) iterations per level; 0 disables the refinement.
    pub fixed_point_iterations: usize,
    /// Red-black SOR sweeps per outer iteration. Default 5.
    pub sor_iterations: usize,
    /// SOR relaxation factor in (0, 2). Default 1.6.
    pub omega: f32,
    /// Weight of the smoothness term. Default 20.
    pub alpha: f32,
    /// Weight of the gradient-constancy term. Default 10.
    pub gamma: f32,
    /// Weight of the brightness-constancy term. Default 5.
    pub delta: f32,
}

impl Default for RefinementConfig {
    fn default() -> Self {
        Self { fixed_point_iterations: 5, sor_iterations: 5, omega: 1.6, alpha: 20.0, gamma: 10.0, delta: 5.0 }
    }
}

/// DIS parameters. Defaults: [`DisPreset::Medium`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DisConfig {
    /// Finest pyramid level computed (0 = full resolution, 1 = half, ...); the flow is
    /// upsampled bilinearly from there.
    pub finest_scale: usize,
    /// Coarsest level; `None` = automatic: `round(log2(max(w, h) / (4 patch_size)))`, capped so
    /// that a patch fits, and at least `finest_scale`.
    pub coarsest_scale: Option<usize>,
    /// Patch side, pixels (at each level).
    pub patch_size: usize,
    /// Distance between patch origins, pixels, `1..=patch_size`.
    pub patch_stride: usize,
    /// Gauss-Newton iterations per patch and level.
    pub gradient_descent_iterations: usize,
    /// Subtract each patch's mean difference (robust to brightness change).
    pub mean_normalization: bool,
    /// Propagate better neighbour displacements in a forward and a backward sweep.
    pub spatial_propagation: bool,
    /// Variational refinement per level.
    pub refinement: RefinementConfig,
}

/// The presets, with OpenCV's `DISOpticalFlow` preset parameters (opencv-python 5.1.0, read
/// back with its getters; alpha/gamma/delta 20/10/5, mean normalisation and spatial
/// propagation on in all three).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum DisPreset {
    /// finest scale 2, patch 8, stride 4, 12 iterations, no refinement.
    UltraFast,
    /// finest scale 2, patch 8, stride 4, 16 iterations, 5 refinement iterations.
    Fast,
    /// finest scale 1, patch 8, stride 3, 25 iterations, 5 refinement iterations.
    Medium,
}

impl DisConfig {
    /// The parameters of a preset.
    pub fn preset(preset: DisPreset) -> Self {
        let (finest_scale, patch_stride, gd, vr) = match preset {
            DisPreset::UltraFast => (2, 4, 12, 0),
            DisPreset::Fast => (2, 4, 16, 5),
            DisPreset::Medium => (1, 3, 25, 5),
        };
        Self {
            finest_scale,
            coarsest_scale: None,
            patch_size: 8,
            patch_stride,
            gradient_descent_iterations: gd,
            mean_normalization: true,
            spatial_propagation: true,
            refinement: RefinementConfig { fixed_point_iterations: vr, ..RefinementConfig::default() },
        }
    }

    /// Checks the ranges.
    pub fn validate(&self) -> Result<()> {
        let ps = self.patch_size;
        check_config("patch_size", ps as f64, "at least 2 pixels", ps >= 2)?;
        let st = self.patch_stride;
        check_config("patch_stride", st as f64, "1..=patch_size", st >= 1 && st <= ps)?;
        if let Some(c) = self.coarsest_scale {
            check_config("coarsest_scale", c as f64, ">= finest_scale", c >= self.finest_scale)?;
        }
        let r = &self.refinement;
        check_config("refinement.omega", r.omega as f64, "in (0, 2)", r.omega > 0.0 && r.omega < 2.0)?;
        check_config("refinement.alpha", r.alpha as f64, ">= 0", r.alpha >= 0.0)?;
        check_config("refinement.gamma", r.gamma as f64, ">= 0", r.gamma >= 0.0)?;
        check_config("refinement.delta", r.delta as f64, ">= 0", r.delta >= 0.0)
    }
}

impl Default for DisConfig {
    fn default() -> Self {
        Self::preset(DisPreset::Medium)
    }
}

/// Step below which Gauss-Newton stops early (pixels): far below any flow error that matters.
const MIN_STEP_PX: f32 = 0.01;
/// Hessian damping, as a fraction of its trace: keeps edge-only patches (aperture problem)
/// from taking huge steps along the edge; slows well-textured patches by ~1%.
const HESSIAN_DAMPING: f32 = 0.01;
/// Absolute damping, for textureless patches (intensity^2 units).
const HESSIAN_DAMPING_ABS: f32 = 1e-3;
/// Patch stripes processed in parallel with spatial propagation (fixed, so results do not
/// depend on the thread count; propagation does not cross stripe borders).
const PROPAGATION_STRIPES: usize = 8;
/// Data-term normalisation `zeta^2` and robust-penalty `eps^2` (intensities in [0, 255]).
const ZETA2: f32 = 0.01;
const EPS2: f32 = 1e-6;

/// One pyramid level: both images and image a's gradient.
struct Level {
    w: usize,
    h: usize,
    a: Vec<f32>,
    b: Vec<f32>,
    ax: Vec<f32>,
    ay: Vec<f32>,
}

impl Level {
    fn new(a: Image<f32>, b: Image<f32>) -> Self {
        let (w, h) = (a.width(), a.height());
        let (ax, ay) = sobel_gradient(a.data(), w, h);
        Self { w, h, a: a.into_vec(), b: b.into_vec(), ax, ay }
    }
}

/// Sobel derivatives divided by 8 (smoothed central differences), replicate border.
fn sobel_gradient(img: &[f32], w: usize, h: usize) -> (Vec<f32>, Vec<f32>) {
    let mut gx = vec![0.0f32; w * h];
    let mut gy = vec![0.0f32; w * h];
    gx.par_chunks_mut(w).zip(gy.par_chunks_mut(w)).enumerate().for_each(|(y, (rx, ry))| {
        let r = |yy: usize| &img[yy * w..(yy + 1) * w];
        let (up, mid, down) = (r(y.saturating_sub(1)), r(y), r((y + 1).min(h - 1)));
        for x in 0..w {
            let (xl, xr) = (x.saturating_sub(1), (x + 1).min(w - 1));
            rx[x] = ((up[xr] - up[xl]) + 2.0 * (mid[xr] - mid[xl]) + (down[xr] - down[xl])) * 0.125;
            ry[x] = ((down[xl] - up[xl]) + 2.0 * (down[x] - up[x]) + (down[xr] - up[xr])) * 0.125;
        }
    });
    (gx, gy)
}

/// Bilinear sample with the position clamped into the image (replicate border).
#[inline]
fn sample_clamped(img: &[f32], w: usize, h: usize, x: f32, y: f32) -> f32 {
    let x = x.clamp(0.0, (w - 1) as f32);
    let y = y.clamp(0.0, (h - 1) as f32);
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let (w00, w10, w01, w11) = ((1.0 - fx) * (1.0 - fy), fx * (1.0 - fy), (1.0 - fx) * fy, fx * fy);
    w00 * img[y0 * w + x0] + w10 * img[y0 * w + x1] + w01 * img[y1 * w + x0] + w11 * img[y1 * w + x1]
}

/// `n` samples of `img` along row `y + v` from column `x0 + u`, step 1: the fast path shares
/// the bilinear weights (the offset is the same for every sample) when all reads are inside;
/// otherwise every sample is clamped ([`sample_clamped`], the same arithmetic).
#[inline]
fn sample_run(img: &[f32], (w, h): (usize, usize), x0: usize, y: usize, u: f32, v: f32, out: &mut [f32]) {
    let tx = x0 as f32 + u;
    let ty = y as f32 + v;
    let (fx0, fy0) = (tx.floor(), ty.floor());
    let n = out.len();
    if fx0 >= 0.0 && fy0 >= 0.0 && (fx0 as usize + n) < w && (fy0 as usize + 1) < h {
        let (ix, iy) = (fx0 as usize, fy0 as usize);
        let (fx, fy) = (tx - fx0, ty - fy0);
        let (w00, w10, w01, w11) = ((1.0 - fx) * (1.0 - fy), fx * (1.0 - fy), (1.0 - fx) * fy, fx * fy);
        let r0 = &img[iy * w + ix..iy * w + ix + n + 1];
        let r1 = &img[(iy + 1) * w + ix..(iy + 1) * w + ix + n + 1];
        for (c, o) in out.iter_mut().enumerate() {
            *o = w00 * r0[c] + w10 * r0[c + 1] + w01 * r1[c] + w11 * r1[c + 1];
        }
    } else {
        for (c, o) in out.iter_mut().enumerate() {
            *o = sample_clamped(img, w, h, tx + c as f32, ty);
        }
    }
}

/// Origins of the patches along one axis: `0, stride, 2 stride, ...` and one flush with the end.
fn patch_origins(n: usize, ps: usize, stride: usize) -> Vec<usize> {
    let mut v: Vec<usize> = (0..).map(|i| i * stride).take_while(|&p| p + ps <= n).collect();
    if let Some(&last) = v.last() {
        if last + ps < n {
            v.push(n - ps);
        }
    }
    v
}

/// The template of one patch of image a and its (centred, with mean normalisation) gradient.
struct Template {
    ps: usize,
    t: Vec<f32>,
    gx: Vec<f32>,
    gy: Vec<f32>,
    /// Inverse of the damped Hessian, `[h11, h12, h22]`.
    hinv: [f32; 3],
    warped: Vec<f32>,
}

impl Template {
    fn new(ps: usize) -> Self {
        let n = ps * ps;
        Self { ps, t: vec![0.0; n], gx: vec![0.0; n], gy: vec![0.0; n], hinv: [0.0; 3], warped: vec![0.0; n] }
    }

    fn load(&mut self, lv: &Level, px: usize, py: usize, mean_norm: bool) {
        let ps = self.ps;
        for r in 0..ps {
            let o = (py + r) * lv.w + px;
            self.t[r * ps..(r + 1) * ps].copy_from_slice(&lv.a[o..o + ps]);
            self.gx[r * ps..(r + 1) * ps].copy_from_slice(&lv.ax[o..o + ps]);
            self.gy[r * ps..(r + 1) * ps].copy_from_slice(&lv.ay[o..o + ps]);
        }
        if mean_norm {
            let n = (ps * ps) as f32;
            let (mx, my) = (self.gx.iter().sum::<f32>() / n, self.gy.iter().sum::<f32>() / n);
            self.gx.iter_mut().for_each(|g| *g -= mx);
            self.gy.iter_mut().for_each(|g| *g -= my);
        }
        let (mut h11, mut h12, mut h22) = (0.0f32, 0.0f32, 0.0f32);
        for (gx, gy) in self.gx.iter().zip(&self.gy) {
            h11 += gx * gx;
            h12 += gx * gy;
            h22 += gy * gy;
        }
        let damp = HESSIAN_DAMPING * (h11 + h22) + HESSIAN_DAMPING_ABS;
        let (h11, h22) = (h11 + damp, h22 + damp);
        let det = h11 * h22 - h12 * h12;
        self.hinv = [h22 / det, -h12 / det, h11 / det];
    }

    /// Warps image b's patch by `u` into `self.warped` and returns the residuals' sum of squares
    /// (mean-normalised if asked) and mean.
    fn warp(&mut self, lv: &Level, px: usize, py: usize, u: [f32; 2], mean_norm: bool) -> (f32, f32) {
        let ps = self.ps;
        for r in 0..ps {
            sample_run(&lv.b, (lv.w, lv.h), px, py + r, u[0], u[1], &mut self.warped[r * ps..(r + 1) * ps]);
        }
        let n = (ps * ps) as f32;
        let (mut s, mut s2) = (0.0f32, 0.0f32);
        for (wv, t) in self.warped.iter().zip(&self.t) {
            let d = wv - t;
            s += d;
            s2 += d * d;
        }
        let mean = if mean_norm { s / n } else { 0.0 };
        (s2 - if mean_norm { s * s / n } else { 0.0 }, mean)
    }

    /// Gauss-Newton from `start`; returns the result or `start` if it did not improve.
    fn search(&mut self, lv: &Level, px: usize, py: usize, start: [f32; 2], iters: usize, mean_norm: bool) -> [f32; 2] {
        let (ssd0, mut mean) = self.warp(lv, px, py, start, mean_norm);
        let mut u = start;
        for it in 0..iters {
            if it > 0 {
                mean = self.warp(lv, px, py, u, mean_norm).1;
            }
            let (mut bx, mut by) = (0.0f32, 0.0f32);
            for i in 0..self.t.len() {
                let r = self.warped[i] - self.t[i] - mean;
                bx += self.gx[i] * r;
                by += self.gy[i] * r;
            }
            let du = self.hinv[0] * bx + self.hinv[1] * by;
            let dv = self.hinv[1] * bx + self.hinv[2] * by;
            if !(du.is_finite() && dv.is_finite()) {
                return start;
            }
            u = [u[0] - du, u[1] - dv];
            if du * du + dv * dv < MIN_STEP_PX * MIN_STEP_PX {
                break;
            }
        }
        let moved = (u[0] - start[0]).hypot(u[1] - start[1]);
        if moved > self.ps as f32 {
            return start;
        }
        let (ssd1, _) = self.warp(lv, px, py, u, mean_norm);
        if ssd1 <= ssd0 {
            u
        } else {
            start
        }
    }
}

/// Patch grid of one level.
struct Grid {
    xs: Vec<usize>,
    ys: Vec<usize>,
}

/// Inverse search for every patch; `init` is the dense flow of this level (from the coarser
/// one), sampled at the patch centres.
fn inverse_search(lv: &Level, grid: &Grid, init_u: &[f32], init_v: &[f32], cfg: &DisConfig) -> Vec<[f32; 2]> {
    let ps = cfg.patch_size;
    let (nx, ny) = (grid.xs.len(), grid.ys.len());
    let c = (ps as f32 - 1.0) * 0.5;
    let start = |i: usize, j: usize| {
        let (x, y) = (grid.xs[i] as f32 + c, grid.ys[j] as f32 + c);
        [sample_clamped(init_u, lv.w, lv.h, x, y), sample_clamped(init_v, lv.w, lv.h, x, y)]
    };
    let iters = cfg.gradient_descent_iterations;
    let mn = cfg.mean_normalization;
    let mut flows = vec![[0.0f32; 2]; nx * ny];
    if !cfg.spatial_propagation {
        flows.par_chunks_mut(nx).enumerate().for_each_init(
            || Template::new(ps),
            |tpl, (j, row)| {
                for (i, f) in row.iter_mut().enumerate() {
                    tpl.load(lv, grid.xs[i], grid.ys[j], mn);
                    *f = tpl.search(lv, grid.xs[i], grid.ys[j], start(i, j), iters, mn);
                }
            },
        );
        return flows;
    }
    for (k, f) in flows.iter_mut().enumerate() {
        *f = start(k % nx, k / nx);
    }
    let rows_per_stripe = ny.div_ceil(PROPAGATION_STRIPES).max(1);
    let (first_half, second_half) = (iters.div_ceil(2), iters / 2);
    flows.par_chunks_mut(nx * rows_per_stripe).enumerate().for_each_init(
        || Template::new(ps),
        |tpl, (s, stripe)| {
            let j0 = s * rows_per_stripe;
            let nrows = stripe.len() / nx;
            // Forward sweep: candidates from the left and from above.
            for jj in 0..nrows {
                for i in 0..nx {
                    let (px, py) = (grid.xs[i], grid.ys[j0 + jj]);
                    tpl.load(lv, px, py, mn);
                    let mut best = stripe[jj * nx + i];
                    let mut best_ssd = tpl.warp(lv, px, py, best, mn).0;
                    let cands = [(i > 0).then(|| stripe[jj * nx + i - 1]), (jj > 0).then(|| stripe[(jj - 1) * nx + i])];
                    for cand in cands.into_iter().flatten() {
                        let ssd = tpl.warp(lv, px, py, cand, mn).0;
                        if ssd < best_ssd {
                            (best, best_ssd) = (cand, ssd);
                        }
                    }
                    stripe[jj * nx + i] = tpl.search(lv, px, py, best, first_half, mn);
                }
            }
            // Backward sweep: candidates from the right and from below.
            for jj in (0..nrows).rev() {
                for i in (0..nx).rev() {
                    let (px, py) = (grid.xs[i], grid.ys[j0 + jj]);
                    tpl.load(lv, px, py, mn);
                    let mut best = stripe[jj * nx + i];
                    let mut best_ssd = tpl.warp(lv, px, py, best, mn).0;
                    let cands = [
                        (i + 1 < nx).then(|| stripe[jj * nx + i + 1]),
                        (jj + 1 < nrows).then(|| stripe[(jj + 1) * nx + i]),
                    ];
                    for cand in cands.into_iter().flatten() {
                        let ssd = tpl.warp(lv, px, py, cand, mn).0;
                        if ssd < best_ssd {
                            (best, best_ssd) = (cand, ssd);
                        }
                    }
                    stripe[jj * nx + i] = tpl.search(lv, px, py, best, second_half, mn);
                }
            }
        },
    );
    flows
}

/// Densification: per pixel, the photometric-error-weighted mean of the covering patches'
/// displacements. Rows in parallel; each row gathers from the patch rows covering it.
fn densify(lv: &Level, grid: &Grid, flows: &[[f32; 2]], ps: usize) -> (Vec<f32>, Vec<f32>) {
    let (w, h) = (lv.w, lv.h);
    let nx = grid.xs.len();
    let mut u = vec![0.0f32; w * h];
    let mut v = vec![0.0f32; w * h];
    u.par_chunks_mut(w).zip(v.par_chunks_mut(w)).enumerate().for_each_init(
        || (vec![0.0f32; w], vec![0.0f32; ps]),
        |(wsum, run), (y, (urow, vrow))| {
            wsum.iter_mut().for_each(|s| *s = 0.0);
            let arow = &lv.a[y * w..(y + 1) * w];
            for (j, &py) in grid.ys.iter().enumerate() {
                if y < py || y >= py + ps {
                    continue;
                }
                for (i, &px) in grid.xs.iter().enumerate() {
                    let f = flows[j * nx + i];
                    sample_run(&lv.b, (w, h), px, y, f[0], f[1], run);
                    for (c, &bw) in run.iter().enumerate() {
                        let x = px + c;
                        let wt = 1.0 / (bw - arow[x]).abs().max(1.0);
                        wsum[x] += wt;
                        urow[x] += wt * f[0];
                        vrow[x] += wt * f[1];
                    }
                }
            }
            for x in 0..w {
                if wsum[x] > 0.0 {
                    urow[x] /= wsum[x];
                    vrow[x] /= wsum[x];
                }
            }
        },
    );
    (u, v)
}

/// Per-pixel coefficients of the linearised data terms for one fixed-point iteration.
struct DataTerms {
    /// `[a11, a12, a22, b1, b2]` per pixel (see [`refine`]).
    coef: Vec<[f32; 5]>,
    /// Smoothness edge weights to the right and below (0 at the border).
    right: Vec<f32>,
    down: Vec<f32>,
}

/// Image derivatives the refinement needs, computed once per level from a and warped b.
struct Derivs {
    ix: Vec<f32>,
    iy: Vec<f32>,
    iz: Vec<f32>,
    ixx: Vec<f32>,
    ixy: Vec<f32>,
    iyy: Vec<f32>,
    ixz: Vec<f32>,
    iyz: Vec<f32>,
    /// Warp target inside image b.
    valid: Vec<bool>,
}

fn derivatives(lv: &Level, u: &[f32], v: &[f32]) -> Derivs {
    let (w, h) = (lv.w, lv.h);
    let n = w * h;
    let mut bw = vec![0.0f32; n];
    let mut valid = vec![false; n];
    bw.par_chunks_mut(w).zip(valid.par_chunks_mut(w)).enumerate().for_each(|(y, (row, vrow))| {
        for x in 0..w {
            let (tx, ty) = (x as f32 + u[y * w + x], y as f32 + v[y * w + x]);
            row[x] = sample_clamped(&lv.b, w, h, tx, ty);
            vrow[x] = tx >= 0.0 && ty >= 0.0 && tx <= (w - 1) as f32 && ty <= (h - 1) as f32;
        }
    });
    let avg: Vec<f32> = lv.a.iter().zip(&bw).map(|(a, b)| 0.5 * (a + b)).collect();
    let at = |img: &[f32], x: isize, y: isize| {
        img[(y.clamp(0, h as isize - 1) as usize) * w + x.clamp(0, w as isize - 1) as usize]
    };
    let dx = |img: &[f32], x: isize, y: isize| 0.5 * (at(img, x + 1, y) - at(img, x - 1, y));
    let dy = |img: &[f32], x: isize, y: isize| 0.5 * (at(img, x, y + 1) - at(img, x, y - 1));
    let mut d = Derivs {
        ix: vec![0.0; n],
        iy: vec![0.0; n],
        iz: vec![0.0; n],
        ixx: vec![0.0; n],
        ixy: vec![0.0; n],
        iyy: vec![0.0; n],
        ixz: vec![0.0; n],
        iyz: vec![0.0; n],
        valid,
    };
    for y in 0..h as isize {
        for x in 0..w as isize {
            let i = y as usize * w + x as usize;
            d.ix[i] = dx(&avg, x, y);
            d.iy[i] = dy(&avg, x, y);
            d.iz[i] = bw[i] - lv.a[i];
            d.ixx[i] = at(&avg, x + 1, y) - 2.0 * at(&avg, x, y) + at(&avg, x - 1, y);
            d.iyy[i] = at(&avg, x, y + 1) - 2.0 * at(&avg, x, y) + at(&avg, x, y - 1);
            d.ixy[i] = 0.25
                * (at(&avg, x + 1, y + 1) - at(&avg, x - 1, y + 1) - at(&avg, x + 1, y - 1) + at(&avg, x - 1, y - 1));
            d.ixz[i] = dx(&bw, x, y) - dx(&lv.a, x, y);
            d.iyz[i] = dy(&bw, x, y) - dy(&lv.a, x, y);
        }
    }
    d
}

fn data_terms(
    d: &Derivs,
    (w, h): (usize, usize),
    u: &[f32],
    v: &[f32],
    du: &[f32],
    dv: &[f32],
    r: &RefinementConfig,
) -> DataTerms {
    let n = w * h;
    let mut coef = vec![[0.0f32; 5]; n];
    let mut ws = vec![0.0f32; n];
    coef.par_chunks_mut(w).zip(ws.par_chunks_mut(w)).enumerate().for_each(|(y, (crow, wrow))| {
        for x in 0..w {
            let i = y * w + x;
            // Smoothness weight from forward differences of u + du, v + dv.
            let (xr, yd) = (if x + 1 < w { i + 1 } else { i }, if y + 1 < h { i + w } else { i });
            let g = |a: &[f32], b: &[f32], j: usize| (a[j] + b[j]) - (a[i] + b[i]);
            let s = g(u, du, xr).powi(2) + g(u, du, yd).powi(2) + g(v, dv, xr).powi(2) + g(v, dv, yd).powi(2);
            wrow[x] = r.alpha * 0.5 / (s + EPS2).sqrt();
            if !d.valid[i] {
                continue;
            }
            let (ix, iy, iz) = (d.ix[i], d.iy[i], d.iz[i]);
            let (ixx, ixy, iyy, ixz, iyz) = (d.ixx[i], d.ixy[i], d.iyy[i], d.ixz[i], d.iyz[i]);
            let ni = 1.0 / (ix * ix + iy * iy + ZETA2);
            let ngx = 1.0 / (ixx * ixx + ixy * ixy + ZETA2);
            let ngy = 1.0 / (ixy * ixy + iyy * iyy + ZETA2);
            let ei = iz + ix * du[i] + iy * dv[i];
            let wi = r.delta * 0.5 / (ei * ei * ni + EPS2).sqrt() * ni;
            let egx = ixz + ixx * du[i] + ixy * dv[i];
            let egy = iyz + ixy * du[i] + iyy * dv[i];
            let wg = r.gamma * 0.5 / (egx * egx * ngx + egy * egy * ngy + EPS2).sqrt();
            let (wgx, wgy) = (wg * ngx, wg * ngy);
            crow[x] = [
                wi * ix * ix + wgx * ixx * ixx + wgy * ixy * ixy,
                wi * ix * iy + wgx * ixx * ixy + wgy * ixy * iyy,
                wi * iy * iy + wgx * ixy * ixy + wgy * iyy * iyy,
                -(wi * ix * iz + wgx * ixx * ixz + wgy * ixy * iyz),
                -(wi * iy * iz + wgx * ixy * ixz + wgy * iyy * iyz),
            ];
        }
    });
    let mut right = vec![0.0f32; n];
    let mut down = vec![0.0f32; n];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if x + 1 < w {
                right[i] = 0.5 * (ws[i] + ws[i + 1]);
            }
            if y + 1 < h {
                down[i] = 0.5 * (ws[i] + ws[i + w]);
            }
        }
    }
    DataTerms { coef, right, down }
}

/// One SOR update of pixel `(x, y)` reading the increments of its neighbours from `du`, `dv`
/// and its own old increments `(du0, dv0)`; returns the new `(du, dv)`.
#[inline]
#[allow(clippy::too_many_arguments)]
fn sor_pixel(
    t: &DataTerms,
    w: usize,
    h: usize,
    x: usize,
    y: usize,
    u: &[f32],
    v: &[f32],
    du: &[f32],
    dv: &[f32],
    omega: f32,
) -> (f32, f32) {
    let i = y * w + x;
    let (mut sw, mut nu, mut nv) = (0.0f32, 0.0f32, 0.0f32);
    let mut add = |j: usize, wt: f32| {
        sw += wt;
        nu += wt * (u[j] + du[j] - u[i]);
        nv += wt * (v[j] + dv[j] - v[i]);
    };
    if x > 0 {
        add(i - 1, t.right[i - 1]);
    }
    if x + 1 < w {
        add(i + 1, t.right[i]);
    }
    if y > 0 {
        add(i - w, t.down[i - w]);
    }
    if y + 1 < h {
        add(i + w, t.down[i]);
    }
    let [a11, a12, a22, b1, b2] = t.coef[i];
    let (du0, dv0) = (du[i], dv[i]);
    let d1 = a11 + sw;
    let du1 = if d1 > 0.0 { (1.0 - omega) * du0 + omega * (b1 - a12 * dv0 + nu) / d1 } else { du0 };
    let d2 = a22 + sw;
    let dv1 = if d2 > 0.0 { (1.0 - omega) * dv0 + omega * (b2 - a12 * du1 + nv) / d2 } else { dv0 };
    (du1, dv1)
}

/// Red-black SOR sweeps, rows in parallel: each half-sweep writes the pixels of one colour
/// (`(x + y) % 2`) from the other colour's values, into a second buffer.
fn sor_sweeps(
    t: &DataTerms,
    (w, h): (usize, usize),
    u: &[f32],
    v: &[f32],
    du: &mut Vec<f32>,
    dv: &mut Vec<f32>,
    r: &RefinementConfig,
) {
    let mut ndu = du.clone();
    let mut ndv = dv.clone();
    for _ in 0..r.sor_iterations {
        for colour in 0..2 {
            ndu.par_chunks_mut(w).zip(ndv.par_chunks_mut(w)).enumerate().for_each(|(y, (ru, rv))| {
                for x in 0..w {
                    if (x + y) % 2 == colour {
                        let (a, b) = sor_pixel(t, w, h, x, y, u, v, du, dv, r.omega);
                        ru[x] = a;
                        rv[x] = b;
                    } else {
                        ru[x] = du[y * w + x];
                        rv[x] = dv[y * w + x];
                    }
                }
            });
            std::mem::swap(du, &mut ndu);
            std::mem::swap(dv, &mut ndv);
        }
    }
}

/// Variational refinement of the flow `(u, v)` of one level, in place.
fn refine(lv: &Level, u: &mut [f32], v: &mut [f32], r: &RefinementConfig) {
    if r.fixed_point_iterations == 0 || lv.w < 2 || lv.h < 2 {
        return;
    }
    let (w, h) = (lv.w, lv.h);
    let d = derivatives(lv, u, v);
    let mut du = vec![0.0f32; w * h];
    let mut dv = vec![0.0f32; w * h];
    for _ in 0..r.fixed_point_iterations {
        let terms = data_terms(&d, (w, h), u, v, &du, &dv, r);
        sor_sweeps(&terms, (w, h), u, v, &mut du, &mut dv, r);
    }
    for i in 0..w * h {
        if du[i].is_finite() && dv[i].is_finite() {
            u[i] += du[i];
            v[i] += dv[i];
        }
    }
}

/// Upsamples a flow component from `(wc, hc)` to `(wf, hf)` for pyramid levels `factor` apart:
/// fine pixel `x` reads coarse `(x + 0.5) / factor - 0.5` (area-pyramid geometry), times `factor`.
fn upsample(c: &[f32], wc: usize, hc: usize, wf: usize, hf: usize, factor: f32) -> Vec<f32> {
    let mut out = vec![0.0f32; wf * hf];
    out.par_chunks_mut(wf).enumerate().for_each(|(y, row)| {
        let yc = (y as f32 + 0.5) / factor - 0.5;
        for (x, o) in row.iter_mut().enumerate() {
            let xc = (x as f32 + 0.5) / factor - 0.5;
            *o = factor * sample_clamped(c, wc, hc, xc, yc);
        }
    });
    out
}

/// The automatic coarsest level (see [`DisConfig::coarsest_scale`]).
fn coarsest_level(w: usize, h: usize, cfg: &DisConfig) -> usize {
    let ps = cfg.patch_size as f64;
    let auto = ((w.max(h) as f64 / (4.0 * ps)).log2().round().max(0.0)) as usize;
    let wanted = cfg.coarsest_scale.unwrap_or(auto).max(cfg.finest_scale);
    // Cap so a patch fits at the coarsest level.
    let mut fits = 0;
    while (w >> (fits + 1)) >= cfg.patch_size && (h >> (fits + 1)) >= cfg.patch_size {
        fits += 1;
    }
    wanted.min(fits.max(cfg.finest_scale))
}

/// DIS flow from `a` to `b` (intensities in `[0, 255]`, same size): `a(x) ~ b(x + flow(x))`.
pub fn dis_flow(a: &Image<f32>, b: &Image<f32>, cfg: &DisConfig) -> Result<FlowField> {
    cfg.validate()?;
    let (w, h) = (a.width(), a.height());
    check_size("second image", w, h, b.width(), b.height())?;
    let need = cfg.patch_size << cfg.finest_scale;
    if w < need || h < need {
        return Err(VisionError::ImageTooSmall {
            what: "DIS flow",
            width: w,
            height: h,
            min_width: need,
            min_height: need,
        });
    }
    if a.data().iter().chain(b.data()).any(|p| !p.is_finite()) {
        return Err(VisionError::NonFiniteImage { what: "DIS flow input" });
    }
    let coarsest = coarsest_level(w, h, cfg);
    // Pyramid: level 0 is full resolution.
    let mut pa = vec![a.clone()];
    let mut pb = vec![b.clone()];
    for l in 1..=coarsest {
        let (na, nb) = (downsample2(&pa[l - 1]), downsample2(&pb[l - 1]));
        pa.push(na);
        pb.push(nb);
    }
    let ps = cfg.patch_size;
    let mut flow_u: Vec<f32> = Vec::new();
    let mut flow_v: Vec<f32> = Vec::new();
    let mut prev_size = (0, 0);
    for l in (cfg.finest_scale..=coarsest).rev() {
        let lv = Level::new(pa[l].clone(), pb[l].clone());
        let (lw, lh) = (lv.w, lv.h);
        let (init_u, init_v) = if l == coarsest {
            (vec![0.0; lw * lh], vec![0.0; lw * lh])
        } else {
            let (pw, ph) = prev_size;
            (upsample(&flow_u, pw, ph, lw, lh, 2.0), upsample(&flow_v, pw, ph, lw, lh, 2.0))
        };
        let grid = Grid { xs: patch_origins(lw, ps, cfg.patch_stride), ys: patch_origins(lh, ps, cfg.patch_stride) };
        let flows = inverse_search(&lv, &grid, &init_u, &init_v, cfg);
        let (mut u, mut v) = densify(&lv, &grid, &flows, ps);
        refine(&lv, &mut u, &mut v, &cfg.refinement);
        flow_u = u;
        flow_v = v;
        prev_size = (lw, lh);
    }
    let (pw, ph) = prev_size;
    let (u, v) = if cfg.finest_scale == 0 {
        (flow_u, flow_v)
    } else {
        let f = (1u32 << cfg.finest_scale) as f32;
        (upsample(&flow_u, pw, ph, w, h, f), upsample(&flow_v, pw, ph, w, h, f))
    };
    // Belt and braces: the kernels guard their divisions, but no NaN may leave this function.
    let clean = |x: f32| if x.is_finite() { x } else { 0.0 };
    let u: Vec<f32> = u.into_iter().map(clean).collect();
    let v: Vec<f32> = v.into_iter().map(clean).collect();
    FlowField::from_components(image_from(w, h, u), image_from(w, h, v))
}

/// [`dis_flow`] on 8-bit grey images.
pub fn dis_flow_gray(a: &Image<u8>, b: &Image<u8>, cfg: &DisConfig) -> Result<FlowField> {
    dis_flow(&gray_to_f32(a), &gray_to_f32(b), cfg)
}

#[cfg(test)]
mod tests;
