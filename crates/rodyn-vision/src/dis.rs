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
    /// Outer (fixed-point) iterations per level; 0 disables the refinement. Default 5.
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

/// DIS parameters. Default: [`DisPreset::Fast`], the preset that meets issue 10's targets
/// (endpoint error within 20% of OpenCV's medium preset, <= 40 ms per 640x480 pair on the
/// project's 2-core machine; measured in `FLOW.md`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DisConfig {
    /// Finest pyramid level computed (0 = full resolution, 1 = half, ...); the flow is
    /// upsampled bilinearly from there. Default (Fast) 2: quarter resolution.
    pub finest_scale: usize,
    /// Coarsest level; `None` = automatic: `round(log2(max(w, h) / (4 patch_size)))`, capped so
    /// that a patch fits, and at least `finest_scale`. Default `None` (4 at 640x480).
    pub coarsest_scale: Option<usize>,
    /// Patch side, pixels (at each level). Default 8.
    pub patch_size: usize,
    /// Distance between patch origins, pixels, `1..=patch_size`. Default 4.
    pub patch_stride: usize,
    /// Gauss-Newton iterations per patch and level (at most: a step below 0.01 px stops).
    /// Default 16.
    pub gradient_descent_iterations: usize,
    /// Subtract each patch's mean difference (robust to brightness change). Default true.
    pub mean_normalization: bool,
    /// Propagate better neighbour displacements in a forward and a backward sweep. Default true.
    pub spatial_propagation: bool,
    /// Variational refinement per level. Default 5 fixed-point iterations.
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
        Self::preset(DisPreset::Fast)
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
    /// One warped row (border patches).
    row: Vec<f32>,
}

/// Sums over a patch of the residuals `d = b(x + u) - a(x)`: `sum d`, `sum d^2`,
/// `sum gx d`, `sum gy d`.
#[derive(Clone, Copy, Debug, Default)]
struct Sums {
    s: f32,
    s2: f32,
    bx: f32,
    by: f32,
}

/// Lanes of the patch sums (8 f32: two SSE registers, one AVX register).
const LANES: usize = 8;

impl Template {
    fn new(ps: usize) -> Self {
        let n = ps * ps;
        Self { ps, t: vec![0.0; n], gx: vec![0.0; n], gy: vec![0.0; n], hinv: [0.0; 3], row: vec![0.0; ps] }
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

    /// Residual sums of image b's patch warped by `u`, in one fused pass. Inside the image the
    /// bilinear weights are shared by the whole patch and the sums run in [`LANES`] independent
    /// lanes (so the inner loop vectorises); at the border every sample is clamped.
    fn sums(&mut self, lv: &Level, px: usize, py: usize, u: [f32; 2]) -> Sums {
        let ps = self.ps;
        let (w, h) = (lv.w, lv.h);
        let (tx, ty) = (px as f32 + u[0], py as f32 + u[1]);
        let (fx0, fy0) = (tx.floor(), ty.floor());
        let inside = fx0 >= 0.0 && fy0 >= 0.0 && (fx0 as usize + ps) < w && (fy0 as usize + ps) < h;
        let mut acc = Sums::default();
        if !inside {
            for r in 0..ps {
                sample_run(&lv.b, (w, h), px, py + r, u[0], u[1], &mut self.row);
                for c in 0..ps {
                    let k = r * ps + c;
                    let d = self.row[c] - self.t[k];
                    acc.s += d;
                    acc.s2 += d * d;
                    acc.bx += self.gx[k] * d;
                    acc.by += self.gy[k] * d;
                }
            }
            return acc;
        }
        let (ix, iy) = (fx0 as usize, fy0 as usize);
        let (fx, fy) = (tx - fx0, ty - fy0);
        let (w00, w10, w01, w11) = ((1.0 - fx) * (1.0 - fy), fx * (1.0 - fy), (1.0 - fx) * fy, fx * fy);
        let mut s = [0.0f32; LANES];
        let mut s2 = [0.0f32; LANES];
        let mut bx = [0.0f32; LANES];
        let mut by = [0.0f32; LANES];
        let full = ps / LANES * LANES;
        for r in 0..ps {
            let o0 = (iy + r) * w + ix;
            let (r0, r1) = (&lv.b[o0..o0 + ps + 1], &lv.b[o0 + w..o0 + w + ps + 1]);
            let k0 = r * ps;
            let (t, gx, gy) = (&self.t[k0..k0 + ps], &self.gx[k0..k0 + ps], &self.gy[k0..k0 + ps]);
            for c0 in (0..full).step_by(LANES) {
                let (a0, a1) = (&r0[c0..c0 + LANES + 1], &r1[c0..c0 + LANES + 1]);
                let (tt, gxx, gyy) = (&t[c0..c0 + LANES], &gx[c0..c0 + LANES], &gy[c0..c0 + LANES]);
                for l in 0..LANES {
                    let d = w00 * a0[l] + w10 * a0[l + 1] + w01 * a1[l] + w11 * a1[l + 1] - tt[l];
                    s[l] += d;
                    s2[l] += d * d;
                    bx[l] += gxx[l] * d;
                    by[l] += gyy[l] * d;
                }
            }
            for c in full..ps {
                let d = w00 * r0[c] + w10 * r0[c + 1] + w01 * r1[c] + w11 * r1[c + 1] - t[c];
                s[0] += d;
                s2[0] += d * d;
                bx[0] += gx[c] * d;
                by[0] += gy[c] * d;
            }
        }
        acc.s = s.iter().sum();
        acc.s2 = s2.iter().sum();
        acc.bx = bx.iter().sum();
        acc.by = by.iter().sum();
        acc
    }

    /// Patch SSD from sums: mean-normalised (`sum (d - mean d)^2`) or plain.
    fn ssd(&self, s: &Sums, mean_norm: bool) -> f32 {
        if mean_norm {
            s.s2 - s.s * s.s / (self.ps * self.ps) as f32
        } else {
            s.s2
        }
    }

    /// Gauss-Newton from `start`; returns the result or `start` if it did not improve. With
    /// mean normalisation the gradient is centred, so `sum g (d - mean d) = sum g d`: the
    /// update needs no mean.
    fn search(&mut self, lv: &Level, px: usize, py: usize, start: [f32; 2], iters: usize, mean_norm: bool) -> [f32; 2] {
        let first = self.sums(lv, px, py, start);
        self.search_from(lv, (px, py), start, first, iters, mean_norm)
    }

    /// Spatial propagation: starts from whichever of `current` and the neighbours'
    /// displacements `cands` has the lowest patch SSD (a candidate equal to the best so far is
    /// not evaluated again), then searches.
    fn propagate_and_search(
        &mut self,
        lv: &Level,
        (px, py): (usize, usize),
        current: [f32; 2],
        cands: [Option<[f32; 2]>; 2],
        iters: usize,
        mean_norm: bool,
    ) -> [f32; 2] {
        let mut best = current;
        let mut best_sums = self.sums(lv, px, py, best);
        let mut best_ssd = self.ssd(&best_sums, mean_norm);
        for cand in cands.into_iter().flatten() {
            if cand == best {
                continue;
            }
            let sums = self.sums(lv, px, py, cand);
            let ssd = self.ssd(&sums, mean_norm);
            if ssd < best_ssd {
                (best, best_sums, best_ssd) = (cand, sums, ssd);
            }
        }
        self.search_from(lv, (px, py), best, best_sums, iters, mean_norm)
    }

    /// Gauss-Newton from `start`, whose residual sums are `first`.
    fn search_from(
        &mut self,
        lv: &Level,
        (px, py): (usize, usize),
        start: [f32; 2],
        first: Sums,
        iters: usize,
        mean_norm: bool,
    ) -> [f32; 2] {
        let ssd0 = self.ssd(&first, mean_norm);
        let mut sums = first;
        let mut u = start;
        for it in 0..iters {
            if it > 0 {
                sums = self.sums(lv, px, py, u);
            }
            let du = self.hinv[0] * sums.bx + self.hinv[1] * sums.by;
            let dv = self.hinv[1] * sums.bx + self.hinv[2] * sums.by;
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
        let last = self.sums(lv, px, py, u);
        if self.ssd(&last, mean_norm) <= ssd0 {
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
                    let cands = [(i > 0).then(|| stripe[jj * nx + i - 1]), (jj > 0).then(|| stripe[(jj - 1) * nx + i])];
                    stripe[jj * nx + i] =
                        tpl.propagate_and_search(lv, (px, py), stripe[jj * nx + i], cands, first_half, mn);
                }
            }
            // Backward sweep: candidates from the right and from below.
            for jj in (0..nrows).rev() {
                for i in (0..nx).rev() {
                    let (px, py) = (grid.xs[i], grid.ys[j0 + jj]);
                    tpl.load(lv, px, py, mn);
                    let cands = [
                        (i + 1 < nx).then(|| stripe[jj * nx + i + 1]),
                        (jj + 1 < nrows).then(|| stripe[(jj + 1) * nx + i]),
                    ];
                    stripe[jj * nx + i] =
                        tpl.propagate_and_search(lv, (px, py), stripe[jj * nx + i], cands, second_half, mn);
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

/// Rows per parallel task in the refinement: small levels run as one task (the work of a
/// sweep over a 40x30 level is less than waking a thread).
fn rows_per_task(w: usize) -> usize {
    (REFINE_PIXELS_PER_TASK / w.max(1)).max(1)
}

/// Pixels per rayon task in the refinement's sweeps.
const REFINE_PIXELS_PER_TASK: usize = 8192;

/// The refinement increments `(du, dv)` stored by checkerboard colour, so that a red-black
/// half-sweep writes one colour's rows in parallel while reading the other colour: colour `c`,
/// row `y` holds the pixels `x` with `(x + y) % 2 == c`, at index `y * half + x / 2`.
#[derive(Clone, Debug, PartialEq)]
struct Checker {
    half: usize,
    du: [Vec<f32>; 2],
    dv: [Vec<f32>; 2],
}

impl Checker {
    fn zeros(w: usize, h: usize) -> Self {
        let half = w.div_ceil(2);
        let z = vec![0.0f32; half * h];
        Self { half, du: [z.clone(), z.clone()], dv: [z.clone(), z] }
    }

    #[inline]
    fn at(&self, x: usize, y: usize) -> (f32, f32) {
        let (c, k) = ((x + y) % 2, y * self.half + x / 2);
        (self.du[c][k], self.dv[c][k])
    }
}

/// Image derivatives the refinement needs per pixel, computed once per level from a and b
/// warped by the current flow (Brox et al.: first and second derivatives of the average of the
/// two images, temporal differences of the image and of its gradient), with the data-term
/// normalisations `1 / (|grad|^2 + zeta^2)` of brightness and of the x and y gradient constancy
/// (Zimmer et al.), and `valid` (1 where the warp target lies inside b, else 0: there only
/// smoothness acts). One array of structs: the refinement reads all of them per pixel.
#[derive(Clone, Copy, Debug, Default)]
struct PixelDerivs {
    ix: f32,
    iy: f32,
    iz: f32,
    ixx: f32,
    ixy: f32,
    iyy: f32,
    ixz: f32,
    iyz: f32,
    ni: f32,
    ngx: f32,
    ngy: f32,
    valid: f32,
}

fn clamped_row(img: &[f32], w: usize, h: usize, yy: isize) -> &[f32] {
    let yy = yy.clamp(0, h as isize - 1) as usize;
    &img[yy * w..(yy + 1) * w]
}

fn derivatives(lv: &Level, u: &[f32], v: &[f32]) -> Vec<PixelDerivs> {
    let (w, h) = (lv.w, lv.h);
    let n = w * h;
    let mut bw = vec![0.0f32; n];
    let mut valid = vec![0.0f32; n];
    bw.par_chunks_mut(w).zip(valid.par_chunks_mut(w)).enumerate().with_min_len(rows_per_task(w)).for_each(
        |(y, (row, vrow))| {
            for x in 0..w {
                let (tx, ty) = (x as f32 + u[y * w + x], y as f32 + v[y * w + x]);
                row[x] = sample_clamped(&lv.b, w, h, tx, ty);
                let inside = tx >= 0.0 && ty >= 0.0 && tx <= (w - 1) as f32 && ty <= (h - 1) as f32;
                vrow[x] = if inside { 1.0 } else { 0.0 };
            }
        },
    );
    let avg: Vec<f32> = lv.a.iter().zip(&bw).map(|(a, b)| 0.5 * (a + b)).collect();
    let mut out = vec![PixelDerivs::default(); n];
    out.par_chunks_mut(w).enumerate().with_min_len(rows_per_task(w)).for_each(|(y, orow)| {
        let row = |img, yy| clamped_row(img, w, h, yy);
        let yi = y as isize;
        let (a0, a_up, a_dn) = (row(&avg, yi), row(&avg, yi - 1), row(&avg, yi + 1));
        let (b0, b_up, b_dn) = (row(&bw, yi), row(&bw, yi - 1), row(&bw, yi + 1));
        let (i0, i_up, i_dn) = (row(&lv.a, yi), row(&lv.a, yi - 1), row(&lv.a, yi + 1));
        let vr = &valid[y * w..(y + 1) * w];
        for (x, o) in orow.iter_mut().enumerate() {
            let (xl, xr) = (x.saturating_sub(1), (x + 1).min(w - 1));
            let dx = |r: &[f32]| 0.5 * (r[xr] - r[xl]);
            let (ix, iy) = (dx(a0), 0.5 * (a_dn[x] - a_up[x]));
            let ixx = a0[xr] - 2.0 * a0[x] + a0[xl];
            let ixy = 0.25 * (a_dn[xr] - a_dn[xl] - a_up[xr] + a_up[xl]);
            let iyy = a_dn[x] - 2.0 * a0[x] + a_up[x];
            *o = PixelDerivs {
                ix,
                iy,
                iz: b0[x] - i0[x],
                ixx,
                ixy,
                iyy,
                ixz: dx(b0) - dx(i0),
                iyz: 0.5 * (b_dn[x] - b_up[x]) - 0.5 * (i_dn[x] - i_up[x]),
                ni: 1.0 / (ix * ix + iy * iy + ZETA2),
                ngx: 1.0 / (ixx * ixx + ixy * ixy + ZETA2),
                ngy: 1.0 / (ixy * ixy + iyy * iyy + ZETA2),
                valid: vr[x],
            };
        }
    });
    out
}

/// One fixed-point iteration's SOR coefficients of the linearised Euler-Lagrange equations
/// `(a11 + sw) du = b1 - a12 dv + sum_q w_q (u_q + du_q - u)` (and alike for `dv`), per pixel,
/// stored by checkerboard colour like [`Checker`] and as one array per coefficient (so a
/// half-sweep streams only its colour's coefficients, contiguously): the smoothness weights to
/// the left, right, upper and lower neighbour (0 where there is none), `a12`, `1 / (a11 + sw)`,
/// `1 / (a22 + sw)`, and `b1`, `b2` with the constant `sum_q w_q (u_q - u)` folded in.
struct SorTerms {
    half: usize,
    c: [SorColour; 2],
}

/// The coefficient arrays of one colour (index `y * half + x / 2`).
#[derive(Clone, Debug, Default)]
struct SorColour {
    w: [Vec<f32>; 4],
    a12: Vec<f32>,
    inv1: Vec<f32>,
    inv2: Vec<f32>,
    b1: Vec<f32>,
    b2: Vec<f32>,
}

impl SorColour {
    fn zeros(n: usize) -> Self {
        let z = vec![0.0f32; n];
        Self {
            w: [z.clone(), z.clone(), z.clone(), z.clone()],
            a12: z.clone(),
            inv1: z.clone(),
            inv2: z.clone(),
            b1: z.clone(),
            b2: z,
        }
    }
}

/// Added to the SOR diagonal: keeps `1 / (a11 + sw)` finite where no term acts (alpha = 0 on
/// a pixel whose warp leaves the image); its increment then relaxes to 0.
const SOR_DIAGONAL_FLOOR: f32 = 1e-9;

/// Mutable row slices of one colour's coefficient arrays.
struct SorRow<'a> {
    w: [&'a mut [f32]; 4],
    a12: &'a mut [f32],
    inv1: &'a mut [f32],
    inv2: &'a mut [f32],
    b1: &'a mut [f32],
    b2: &'a mut [f32],
}

fn data_terms(
    d: &[PixelDerivs],
    (w, h): (usize, usize),
    u: &[f32],
    v: &[f32],
    inc: &Checker,
    r: &RefinementConfig,
) -> SorTerms {
    let n = w * h;
    // Increments in full layout.
    let mut dfull = vec![0.0f32; n];
    let mut vfull = vec![0.0f32; n];
    for y in 0..h {
        for x in 0..w {
            (dfull[y * w + x], vfull[y * w + x]) = inc.at(x, y);
        }
    }
    // Pass 1: robust smoothness weight (forward differences of u + du) and data coefficients
    // (branch-free: multiplied by `valid`).
    let mut ws = vec![0.0f32; n];
    let mut coef = vec![[0.0f32; 5]; n];
    ws.par_chunks_mut(w).zip(coef.par_chunks_mut(w)).enumerate().with_min_len(rows_per_task(w)).for_each(
        |(y, (wrow, crow))| {
            let yd = (y + 1).min(h - 1);
            let r0 = y * w..(y + 1) * w;
            let r1 = yd * w..(yd + 1) * w;
            let (u0, u1, du0, du1) = (&u[r0.clone()], &u[r1.clone()], &dfull[r0.clone()], &dfull[r1.clone()]);
            let (v0, v1, dv0, dv1) = (&v[r0.clone()], &v[r1.clone()], &vfull[r0.clone()], &vfull[r1]);
            for x in 0..w {
                let xr = (x + 1).min(w - 1);
                let gux = (u0[xr] + du0[xr]) - (u0[x] + du0[x]);
                let guy = (u1[x] + du1[x]) - (u0[x] + du0[x]);
                let gvx = (v0[xr] + dv0[xr]) - (v0[x] + dv0[x]);
                let gvy = (v1[x] + dv1[x]) - (v0[x] + dv0[x]);
                wrow[x] = r.alpha * 0.5 / (gux * gux + guy * guy + gvx * gvx + gvy * gvy + EPS2).sqrt();
            }
            let drow = &d[r0];
            for (x, (c, p)) in crow.iter_mut().zip(drow).enumerate() {
                let (du, dv) = (du0[x], dv0[x]);
                let ei = p.iz + p.ix * du + p.iy * dv;
                let wi = p.valid * r.delta * 0.5 / (ei * ei * p.ni + EPS2).sqrt() * p.ni;
                let egx = p.ixz + p.ixx * du + p.ixy * dv;
                let egy = p.iyz + p.ixy * du + p.iyy * dv;
                let wg = p.valid * r.gamma * 0.5 / (egx * egx * p.ngx + egy * egy * p.ngy + EPS2).sqrt();
                let (wgx, wgy) = (wg * p.ngx, wg * p.ngy);
                *c = [
                    wi * p.ix * p.ix + wgx * p.ixx * p.ixx + wgy * p.ixy * p.ixy,
                    wi * p.ix * p.iy + wgx * p.ixx * p.ixy + wgy * p.ixy * p.iyy,
                    wi * p.iy * p.iy + wgx * p.ixy * p.ixy + wgy * p.iyy * p.iyy,
                    -(wi * p.ix * p.iz + wgx * p.ixx * p.ixz + wgy * p.ixy * p.iyz),
                    -(wi * p.iy * p.iz + wgx * p.ixy * p.ixz + wgy * p.iyy * p.iyz),
                ];
            }
        },
    );
    // Pass 2: per colour, the SOR coefficients with the neighbour weights folded in.
    let half = inc.half;
    let mut out = SorTerms { half, c: [SorColour::zeros(half * h), SorColour::zeros(half * h)] };
    for (colour, sc) in out.c.iter_mut().enumerate() {
        let SorColour { w: [w0, w1, w2, w3], a12, inv1, inv2, b1, b2 } = sc;
        let rows = w0
            .par_chunks_mut(half)
            .zip(w1.par_chunks_mut(half))
            .zip(w2.par_chunks_mut(half))
            .zip(w3.par_chunks_mut(half))
            .zip(a12.par_chunks_mut(half))
            .zip(inv1.par_chunks_mut(half))
            .zip(inv2.par_chunks_mut(half))
            .zip(b1.par_chunks_mut(half).zip(b2.par_chunks_mut(half)))
            .map(|(((((((w0, w1), w2), w3), a12), inv1), inv2), (b1, b2))| SorRow {
                w: [w0, w1, w2, w3],
                a12,
                inv1,
                inv2,
                b1,
                b2,
            });
        rows.enumerate().with_min_len(rows_per_task(w)).for_each(|(y, row)| {
            let SorRow { w: [rw0, rw1, rw2, rw3], a12, inv1, inv2, b1, b2 } = row;
            for x in ((y + colour) % 2..w).step_by(2) {
                let i = y * w + x;
                let k = x / 2;
                // Neighbours left, right, up, down (None at the border: weight 0).
                let nbr = [
                    (x > 0).then(|| i - 1),
                    (x + 1 < w).then(|| i + 1),
                    (y > 0).then(|| i - w),
                    (y + 1 < h).then(|| i + w),
                ];
                let mut wq = [0.0f32; 4];
                let (mut sw, mut cu, mut cv) = (0.0f32, 0.0f32, 0.0f32);
                for (q, j) in nbr.iter().enumerate() {
                    if let Some(j) = *j {
                        wq[q] = 0.5 * (ws[i] + ws[j]);
                        sw += wq[q];
                        cu += wq[q] * (u[j] - u[i]);
                        cv += wq[q] * (v[j] - v[i]);
                    }
                }
                let [c11, c12, c22, cb1, cb2] = coef[i];
                rw0[k] = wq[0];
                rw1[k] = wq[1];
                rw2[k] = wq[2];
                rw3[k] = wq[3];
                a12[k] = c12;
                inv1[k] = 1.0 / (c11 + sw + SOR_DIAGONAL_FLOOR);
                inv2[k] = 1.0 / (c22 + sw + SOR_DIAGONAL_FLOOR);
                b1[k] = cb1 + cu;
                b2[k] = cb2 + cv;
            }
        });
    }
    out
}

/// The SOR update of one pixel (coefficients `t.c[colour]` at index `k`) from its
/// neighbours' increments (left, right, up, down; any finite value where the weight is 0) and
/// its old increments: Gauss-Seidel for `du` with relaxation `omega`, then `dv` with the new
/// `du`.
#[inline(always)]
fn sor_solve(t: &SorColour, k: usize, ndu: [f32; 4], ndv: [f32; 4], du0: f32, dv0: f32, omega: f32) -> (f32, f32) {
    let nu = t.w[0][k] * ndu[0] + t.w[1][k] * ndu[1] + t.w[2][k] * ndu[2] + t.w[3][k] * ndu[3];
    let nv = t.w[0][k] * ndv[0] + t.w[1][k] * ndv[1] + t.w[2][k] * ndv[2] + t.w[3][k] * ndv[3];
    let du1 = (1.0 - omega) * du0 + omega * (t.b1[k] - t.a12[k] * dv0 + nu) * t.inv1[k];
    let dv1 = (1.0 - omega) * dv0 + omega * (t.b2[k] - t.a12[k] * du1 + nv) * t.inv2[k];
    (du1, dv1)
}

/// Red-black SOR sweeps: each half-sweep updates the pixels of one colour, rows in parallel,
/// reading the other colour (so the result is that of the sequential red-black order). In a
/// row whose first pixel of this colour is at `x = o`, pixel `k` (at `x = 2k + o`) has its left
/// and right neighbours at other-colour indices `k + o - 1` and `k + o`, and its upper and lower
/// ones at `k`.
fn sor_sweeps(t: &SorTerms, (w, h): (usize, usize), inc: &mut Checker, r: &RefinementConfig) {
    let half = t.half;
    debug_assert_eq!(half, inc.half);
    for _ in 0..r.sor_iterations {
        for colour in 0..2 {
            let tc = &t.c[colour];
            let [du_c0, du_c1] = &mut inc.du;
            let [dv_c0, dv_c1] = &mut inc.dv;
            let (dst_u, src_u, dst_v, src_v) =
                if colour == 0 { (du_c0, &*du_c1, dv_c0, &*dv_c1) } else { (du_c1, &*du_c0, dv_c1, &*dv_c0) };
            dst_u
                .par_chunks_mut(half)
                .zip(dst_v.par_chunks_mut(half))
                .enumerate()
                .with_min_len(rows_per_task(w))
                .for_each(|(y, (ru, rv))| {
                    let o = (y + colour) % 2;
                    let row = y * half;
                    // Neighbour rows of the other colour (this row where there is none: weight 0).
                    let up = if y > 0 { row - half } else { row };
                    let down = if y + 1 < h { row + half } else { row };
                    let (su, sv) = (&src_u[row..row + half], &src_v[row..row + half]);
                    let (su_up, sv_up) = (&src_u[up..up + half], &src_v[up..up + half]);
                    let (su_dn, sv_dn) = (&src_u[down..down + half], &src_v[down..down + half]);
                    let count = (w - o).div_ceil(2);
                    let edge = |k: usize, ru: &mut [f32], rv: &mut [f32]| {
                        let x = 2 * k + o;
                        let (kl, kr) = ((x.max(1) - 1) / 2, (x + 1).min(w - 1) / 2);
                        let ndu = [su[kl], su[kr], su_up[k], su_dn[k]];
                        let ndv = [sv[kl], sv[kr], sv_up[k], sv_dn[k]];
                        let (a, b) = sor_solve(tc, row + k, ndu, ndv, ru[k], rv[k], r.omega);
                        ru[k] = a;
                        rv[k] = b;
                    };
                    // Interior pixels (both horizontal neighbours inside): left at k + o - 1,
                    // right at k + o. Equal-length slices, so the loop has no bounds checks and
                    // vectorises; the same arithmetic as `sor_solve`.
                    let k0 = usize::from(o == 0);
                    let k1 = if w >= 2 + o { (w - 2 - o) / 2 + 1 } else { 0 };
                    for k in 0..k0.min(count) {
                        edge(k, ru, rv);
                    }
                    if k1 > k0 {
                        let n = k1 - k0;
                        let (lo, ro) = (k0 + o - 1, k0 + o);
                        let (ul, ur, uu, ud) = (&su[lo..lo + n], &su[ro..ro + n], &su_up[k0..k1], &su_dn[k0..k1]);
                        let (vl, vr, vu, vd) = (&sv[lo..lo + n], &sv[ro..ro + n], &sv_up[k0..k1], &sv_dn[k0..k1]);
                        let c = row + k0..row + k1;
                        let (w0, w1, w2, w3) =
                            (&tc.w[0][c.clone()], &tc.w[1][c.clone()], &tc.w[2][c.clone()], &tc.w[3][c.clone()]);
                        let (a12, inv1, inv2) = (&tc.a12[c.clone()], &tc.inv1[c.clone()], &tc.inv2[c.clone()]);
                        let (b1, b2) = (&tc.b1[c.clone()], &tc.b2[c]);
                        let (du, dv) = (&mut ru[k0..k1], &mut rv[k0..k1]);
                        let om = r.omega;
                        for j in 0..n {
                            let nu = w0[j] * ul[j] + w1[j] * ur[j] + w2[j] * uu[j] + w3[j] * ud[j];
                            let nv = w0[j] * vl[j] + w1[j] * vr[j] + w2[j] * vu[j] + w3[j] * vd[j];
                            let (du0, dv0) = (du[j], dv[j]);
                            let du1 = (1.0 - om) * du0 + om * (b1[j] - a12[j] * dv0 + nu) * inv1[j];
                            let dv1 = (1.0 - om) * dv0 + om * (b2[j] - a12[j] * du1 + nv) * inv2[j];
                            du[j] = du1;
                            dv[j] = dv1;
                        }
                    }
                    for k in k1.max(k0)..count {
                        edge(k, ru, rv);
                    }
                });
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
    let mut inc = Checker::zeros(w, h);
    for _ in 0..r.fixed_point_iterations {
        let terms = data_terms(&d, (w, h), u, v, &inc, r);
        sor_sweeps(&terms, (w, h), &mut inc, r);
    }
    for y in 0..h {
        for x in 0..w {
            let (du, dv) = inc.at(x, y);
            if du.is_finite() && dv.is_finite() {
                u[y * w + x] += du;
                v[y * w + x] += dv;
            }
        }
    }
}

/// Source index pair and weight of bilinear upsampling along one axis by `factor`: fine pixel
/// `x` reads coarse `(x + 0.5) / factor - 0.5` (area-pyramid geometry), clamped.
fn upsample_axis(n_coarse: usize, n_fine: usize, factor: f32) -> Vec<(usize, usize, f32)> {
    (0..n_fine)
        .map(|x| {
            let s = ((x as f32 + 0.5) / factor - 0.5).clamp(0.0, (n_coarse - 1) as f32);
            let i0 = s.floor() as usize;
            (i0, (i0 + 1).min(n_coarse - 1), s - i0 as f32)
        })
        .collect()
}

/// Upsamples both flow components from `(wc, hc)` to `(wf, hf)` for pyramid levels `factor`
/// apart (bilinear, values times `factor`). Rows in parallel, weights tabulated per axis.
fn upsample(
    cu: &[f32],
    cv: &[f32],
    (wc, hc): (usize, usize),
    (wf, hf): (usize, usize),
    factor: f32,
) -> (Vec<f32>, Vec<f32>) {
    let xs = upsample_axis(wc, wf, factor);
    let ys = upsample_axis(hc, hf, factor);
    let mut u = vec![0.0f32; wf * hf];
    let mut v = vec![0.0f32; wf * hf];
    u.par_chunks_mut(wf).zip(v.par_chunks_mut(wf)).zip(ys.par_iter()).for_each(|((ru, rv), &(y0, y1, fy))| {
        let (u0, u1) = (&cu[y0 * wc..(y0 + 1) * wc], &cu[y1 * wc..(y1 + 1) * wc]);
        let (v0, v1) = (&cv[y0 * wc..(y0 + 1) * wc], &cv[y1 * wc..(y1 + 1) * wc]);
        for ((ou, ov), &(x0, x1, fx)) in ru.iter_mut().zip(rv.iter_mut()).zip(&xs) {
            let top = u0[x0] + (u0[x1] - u0[x0]) * fx;
            let bottom = u1[x0] + (u1[x1] - u1[x0]) * fx;
            *ou = factor * (top + (bottom - top) * fy);
            let top = v0[x0] + (v0[x1] - v0[x0]) * fx;
            let bottom = v1[x0] + (v1[x1] - v1[x0]) * fx;
            *ov = factor * (top + (bottom - top) * fy);
        }
    });
    (u, v)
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
            upsample(&flow_u, &flow_v, prev_size, (lw, lh), 2.0)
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
        upsample(&flow_u, &flow_v, (pw, ph), (w, h), f)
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
