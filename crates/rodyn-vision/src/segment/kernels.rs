//! The network's kernels on `f32` feature maps (channels x height x width, batch 1), each fast
//! one beside a plain twin that the tests compare it with:
//!
//! | op | fast | twin |
//! |---|---|---|
//! | 1x1 convolution (`out[o] = b[o] + sum_i w[o,i] x[i]`, a matrix product) | [`conv`] -> `pointwise`: 4 output channels x 16 pixels in AVX2 registers with FMA intrinsics (run-time detected; 2x the auto-vectorised loops on this network's 1x1 layers), else 4 x 64-pixel sums in L1 by plain loops the compiler vectorises; output-channel blocks in parallel | [`conv_reference`] |
//! | other dense convolutions (group 1, e.g. the 3x3 stride-2 stem) | [`conv`] -> `im2col_conv`: patches of a band of rows unrolled, then the 1x1 product | [`conv_reference`] |
//! | grouped and depthwise convolutions (any stride, dilation) | [`conv`] -> `direct`: per output channel and row, each tap a contiguous (stride 1) or strided multiply-add over the valid columns, channels in parallel | [`conv_reference`] |
//! | transposed convolution | [`conv_transpose`]: scatter form, output channels in parallel | [`conv_transpose_reference`] (gather form) |
//! | bilinear/nearest resize | [`resize`]: per-axis tables | [`resize_reference`]: the coordinate formula per pixel |
//!
//! Zero padding throughout; results agree with the twins to rounding (the sums run in another
//! order), see the tests' tolerances.

use rayon::prelude::*;

/// A feature map: `c` channels of `h x w`, channel-major (`data[(c * h + y) * w + x]`).
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    /// Channels.
    pub c: usize,
    /// Height.
    pub h: usize,
    /// Width.
    pub w: usize,
    /// Values, `c * h * w` of them.
    pub data: Vec<f32>,
}

impl Tensor {
    /// A tensor of zeros.
    pub fn zeros(c: usize, h: usize, w: usize) -> Self {
        Self { c, h, w, data: vec![0.0; c * h * w] }
    }

    /// The plane of channel `c`.
    pub fn plane(&self, c: usize) -> &[f32] {
        &self.data[c * self.h * self.w..(c + 1) * self.h * self.w]
    }

    /// `(c, h, w)`.
    pub fn shape(&self) -> (usize, usize, usize) {
        (self.c, self.h, self.w)
    }
}

/// An elementwise activation (also fused into a convolution's output).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Activation {
    /// `x`.
    Identity,
    /// `max(x, 0)`.
    Relu,
    /// `x` if positive, else `alpha x`.
    LeakyRelu(f32),
    /// `min(max(x, lo), hi)`.
    Clip(f32, f32),
    /// `1 / (1 + exp(-x))`.
    Sigmoid,
    /// `max(0, min(1, alpha x + beta))`.
    HardSigmoid(f32, f32),
    /// `x * max(0, min(1, x / 6 + 1/2))` (MobileNetV3's h-swish).
    HardSwish,
}

impl Activation {
    /// The activation of one value.
    #[inline(always)]
    pub fn apply(self, x: f32) -> f32 {
        match self {
            Activation::Identity => x,
            Activation::Relu => x.max(0.0),
            Activation::LeakyRelu(a) => {
                if x >= 0.0 {
                    x
                } else {
                    a * x
                }
            }
            Activation::Clip(lo, hi) => x.max(lo).min(hi),
            Activation::Sigmoid => 1.0 / (1.0 + (-x).exp()),
            Activation::HardSigmoid(a, b) => (a * x + b).clamp(0.0, 1.0),
            Activation::HardSwish => x * (x * (1.0 / 6.0) + 0.5).clamp(0.0, 1.0),
        }
    }

    /// Applies the activation in place (one `match` per slice, so the loop vectorises).
    pub fn apply_slice(self, v: &mut [f32]) {
        match self {
            Activation::Identity => {}
            Activation::Relu => v.iter_mut().for_each(|x| *x = x.max(0.0)),
            Activation::LeakyRelu(a) => v.iter_mut().for_each(|x| *x = if *x >= 0.0 { *x } else { a * *x }),
            Activation::Clip(lo, hi) => v.iter_mut().for_each(|x| *x = x.max(lo).min(hi)),
            Activation::Sigmoid => v.iter_mut().for_each(|x| *x = 1.0 / (1.0 + (-*x).exp())),
            Activation::HardSigmoid(a, b) => v.iter_mut().for_each(|x| *x = (a * *x + b).clamp(0.0, 1.0)),
            Activation::HardSwish => v.iter_mut().for_each(|x| *x *= (*x * (1.0 / 6.0) + 0.5).clamp(0.0, 1.0)),
        }
    }
}

/// Geometry of a convolution (ONNX `Conv` attributes, 2D).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvGeometry {
    /// Output channels.
    pub out_c: usize,
    /// Input channels per group (the weight's second dimension).
    pub in_per_group: usize,
    /// Kernel height and width.
    pub kernel: [usize; 2],
    /// Stride along y and x.
    pub stride: [usize; 2],
    /// Zero padding: top, left, bottom, right.
    pub pads: [usize; 4],
    /// Dilation along y and x.
    pub dilation: [usize; 2],
    /// Groups (`in_c = group * in_per_group`; depthwise: `group = in_c`).
    pub group: usize,
}

impl ConvGeometry {
    /// Output height and width for an `h x w` input, `None` if the kernel does not fit.
    pub fn output_size(&self, h: usize, w: usize) -> Option<(usize, usize)> {
        let dim = |n: usize, p0: usize, p1: usize, k: usize, s: usize, d: usize| {
            let span = d * (k - 1) + 1;
            let padded = n + p0 + p1;
            (k >= 1 && s >= 1 && d >= 1 && padded >= span).then(|| (padded - span) / s + 1)
        };
        Some((
            dim(h, self.pads[0], self.pads[2], self.kernel[0], self.stride[0], self.dilation[0])?,
            dim(w, self.pads[1], self.pads[3], self.kernel[1], self.stride[1], self.dilation[1])?,
        ))
    }

    /// Input channels the weight expects.
    pub fn in_c(&self) -> usize {
        self.group * self.in_per_group
    }

    /// Weight length: `out_c * in_per_group * kh * kw`.
    pub fn weight_len(&self) -> usize {
        self.out_c * self.in_per_group * self.kernel[0] * self.kernel[1]
    }

    fn is_pointwise(&self) -> bool {
        self.kernel == [1, 1] && self.stride == [1, 1] && self.pads == [0; 4] && self.group == 1
    }
}

/// Plain convolution (the twin): for every output value, the sum over its group's inputs and
/// taps, `y[o, oy, ox] = b[o] + sum w[o, i, ky, kx] x[g(o) * Ig + i, oy s + ky d - p, ...]`,
/// then the activation. `x` must match the geometry (the caller checks).
pub fn conv_reference(x: &Tensor, w: &[f32], b: &[f32], g: &ConvGeometry, act: Activation) -> Tensor {
    let Some((oh, ow)) = g.output_size(x.h, x.w) else { return Tensor::zeros(g.out_c, 0, 0) };
    let [kh, kw] = g.kernel;
    let out_per_group = g.out_c / g.group;
    let mut y = Tensor::zeros(g.out_c, oh, ow);
    for o in 0..g.out_c {
        let grp = o / out_per_group;
        for oy in 0..oh {
            for ox in 0..ow {
                let mut acc = b[o] as f64;
                for i in 0..g.in_per_group {
                    let ic = grp * g.in_per_group + i;
                    for ky in 0..kh {
                        for kx in 0..kw {
                            let iy = (oy * g.stride[0] + ky * g.dilation[0]) as isize - g.pads[0] as isize;
                            let ix = (ox * g.stride[1] + kx * g.dilation[1]) as isize - g.pads[1] as isize;
                            if iy < 0 || ix < 0 || iy >= x.h as isize || ix >= x.w as isize {
                                continue;
                            }
                            let wv = w[((o * g.in_per_group + i) * kh + ky) * kw + kx];
                            acc += wv as f64 * x.data[(ic * x.h + iy as usize) * x.w + ix as usize] as f64;
                        }
                    }
                }
                y.data[(o * oh + oy) * ow + ox] = act.apply(acc as f32);
            }
        }
    }
    y
}

/// Fast convolution: 1x1 layers as a matrix product ([`pointwise`]), other dense layers
/// (group 1) as unrolled patches times the weights, grouped and depthwise layers by the direct
/// kernel. `isa` picks the instruction set of the matrix product.
pub fn conv(x: &Tensor, w: &[f32], b: &[f32], g: &ConvGeometry, act: Activation, isa: Isa) -> Tensor {
    let Some((oh, ow)) = g.output_size(x.h, x.w) else { return Tensor::zeros(g.out_c, 0, 0) };
    let mut y = Tensor::zeros(g.out_c, oh, ow);
    if g.is_pointwise() {
        pointwise(&x.data, w, b, g.in_per_group, x.h * x.w, &mut y.data, act, isa);
    } else if g.group == 1 {
        im2col_conv(x, w, b, g, act, &mut y, isa);
    } else {
        direct(x, w, b, g, act, &mut y);
    }
    y
}

#[cfg(target_arch = "x86_64")]
use rodyn_geom::cpu::Avx2Fma;

/// Which kernel instance [`conv`] runs; `Portable` forces the portable one (tests check both).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Isa {
    /// AVX2+FMA where the CPU has them (detected at run time), else portable.
    Best,
    /// The portable instance everywhere.
    Portable,
}

/// Output channels per register block of [`pointwise`].
const PW_OC: usize = 4;

/// `out[o, p] = act(b[o] + sum_i w[o, i] x[i, p])` over `p < n_px`: a matrix product of the
/// `out_c x in_c` weights with the `in_c x n_px` input. Blocks of [`PW_OC`] output channels
/// run in parallel; within one, the pixels are swept a vector step at a time with the
/// `PW_OC x step` accumulators in registers, one pass over the inputs.
#[allow(clippy::too_many_arguments)]
fn pointwise(x: &[f32], w: &[f32], b: &[f32], in_c: usize, n_px: usize, out: &mut [f32], act: Activation, isa: Isa) {
    if n_px == 0 {
        return;
    }
    #[cfg(target_arch = "x86_64")]
    let token = if isa == Isa::Best { Avx2Fma::detect() } else { None };
    #[cfg(not(target_arch = "x86_64"))]
    let _ = isa;
    out.par_chunks_mut(PW_OC * n_px).enumerate().for_each(|(blk, ys)| {
        let block = PwBlock::new(x, w, b, in_c, n_px, blk * PW_OC, ys.len() / n_px, act);
        #[cfg(target_arch = "x86_64")]
        if let Some(token) = token {
            return block.run_avx2(token, ys);
        }
        block.run_portable(ys);
    });
}

/// One block of at most [`PW_OC`] output channels of [`pointwise`], its weights input-major
/// (`wb[i][k]`, padded with zeros to [`PW_OC`] channels).
struct PwBlock<'a> {
    x: &'a [f32],
    wb: Vec<[f32; PW_OC]>,
    bias: [f32; PW_OC],
    n_px: usize,
    nb: usize,
    act: Activation,
}

/// Pixels per tile of the portable instance.
const PW_PX: usize = 64;

impl<'a> PwBlock<'a> {
    #[allow(clippy::too_many_arguments)]
    fn new(
        x: &'a [f32],
        w: &[f32],
        b: &[f32],
        in_c: usize,
        n_px: usize,
        o0: usize,
        nb: usize,
        act: Activation,
    ) -> Self {
        let mut wb = vec![[0.0f32; PW_OC]; in_c];
        for (i, row) in wb.iter_mut().enumerate() {
            for (k, v) in row.iter_mut().enumerate().take(nb) {
                *v = w[(o0 + k) * in_c + i];
            }
        }
        let mut bias = [0.0f32; PW_OC];
        bias[..nb].copy_from_slice(&b[o0..o0 + nb]);
        Self { x, wb, bias, n_px, nb, act }
    }

    /// The pixels `p..n_px` one at a time (the tail of a vector sweep).
    fn run_scalar(&self, ys: &mut [f32], p: usize) {
        for p in p..self.n_px {
            for k in 0..self.nb {
                let mut acc = self.bias[k];
                for (i, ws) in self.wb.iter().enumerate() {
                    acc += ws[k] * self.x[i * self.n_px + p];
                }
                ys[k * self.n_px + p] = self.act.apply(acc);
            }
        }
    }

    /// Portable instance: tiles of [`PW_PX`] pixels with the `PW_OC x PW_PX` sums in a small
    /// stack buffer (L1), each input row added to them by plain `zip` loops, which the
    /// compiler's loop vectoriser handles on any target.
    fn run_portable(&self, ys: &mut [f32]) {
        let n_px = self.n_px;
        let mut p = 0;
        while p + PW_PX <= n_px {
            let mut acc = [[0.0f32; PW_PX]; PW_OC];
            for (a, &b) in acc.iter_mut().zip(&self.bias) {
                a.fill(b);
            }
            for (i, ws) in self.wb.iter().enumerate() {
                let xs = &self.x[i * n_px + p..i * n_px + p + PW_PX];
                for (a, &wk) in acc.iter_mut().zip(ws) {
                    for (s, &xv) in a.iter_mut().zip(xs) {
                        *s += wk * xv;
                    }
                }
            }
            for (k, a) in acc.iter().enumerate().take(self.nb) {
                let dst = &mut ys[k * n_px + p..k * n_px + p + PW_PX];
                dst.copy_from_slice(a);
                self.act.apply_slice(dst);
            }
            p += PW_PX;
        }
        self.run_scalar(ys, p);
    }

    /// AVX2+FMA instance: 16 pixels per step, two 8-lane registers per output channel (eight
    /// independent accumulators to cover the FMA latency), explicit intrinsics.
    #[cfg(target_arch = "x86_64")]
    fn run_avx2(&self, token: Avx2Fma, ys: &mut [f32]) {
        let _ = token;
        // SAFETY: `token` exists only if `Avx2Fma::detect` found AVX2 and FMA on this CPU, the
        // only requirement of calling a `#[target_feature(enable = "avx2,fma")]` function.
        unsafe { self.run_avx2_unchecked(ys) }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn run_avx2_unchecked(&self, ys: &mut [f32]) {
        use std::arch::x86_64::{__m256, _mm256_fmadd_ps, _mm256_loadu_ps, _mm256_set1_ps, _mm256_storeu_ps};
        const STEP: usize = 16;
        let n_px = self.n_px;
        let mut p = 0;
        while p + STEP <= n_px {
            let mut acc: [[__m256; 2]; PW_OC] = [[_mm256_set1_ps(0.0); 2]; PW_OC];
            for (a, &b) in acc.iter_mut().zip(&self.bias) {
                *a = [_mm256_set1_ps(b); 2];
            }
            for (i, ws) in self.wb.iter().enumerate() {
                let row: &[f32; STEP] = self.x[i * n_px + p..i * n_px + p + STEP].try_into().unwrap_or(&[0.0; STEP]);
                // SAFETY: `row` is 16 contiguous floats; the loads are unaligned loads of
                // lanes 0..8 and 8..16 inside it.
                let (x0, x1) = unsafe { (_mm256_loadu_ps(row.as_ptr()), _mm256_loadu_ps(row.as_ptr().add(8))) };
                for (a, &wk) in acc.iter_mut().zip(ws) {
                    let wv = _mm256_set1_ps(wk);
                    a[0] = _mm256_fmadd_ps(wv, x0, a[0]);
                    a[1] = _mm256_fmadd_ps(wv, x1, a[1]);
                }
            }
            for (k, a) in acc.iter().enumerate().take(self.nb) {
                let dst: &mut [f32; STEP] = match (&mut ys[k * n_px + p..k * n_px + p + STEP]).try_into() {
                    Ok(d) => d,
                    Err(_) => continue,
                };
                // SAFETY: `dst` is 16 contiguous writable floats; unaligned stores of lanes
                // 0..8 and 8..16 inside it.
                unsafe {
                    _mm256_storeu_ps(dst.as_mut_ptr(), a[0]);
                    _mm256_storeu_ps(dst.as_mut_ptr().add(8), a[1]);
                }
                self.act.apply_slice(dst);
            }
            p += STEP;
        }
        self.run_scalar(ys, p);
    }
}

/// At most this many floats of unrolled patches per band of [`im2col_conv`] (16 MB).
const IM2COL_MAX: usize = 1 << 22;

/// A dense (group 1) convolution as a matrix product: the patches of a band of output rows
/// unrolled into a `(in_c kh kw) x band_px` matrix, multiplied by the weights with
/// [`pointwise`], copied into the output planes.
fn im2col_conv(x: &Tensor, w: &[f32], b: &[f32], g: &ConvGeometry, act: Activation, y: &mut Tensor, isa: Isa) {
    let (oh, ow) = (y.h, y.w);
    let [kh, kw] = g.kernel;
    let k_len = x.c * kh * kw;
    let band_rows = (IM2COL_MAX / (k_len * ow).max(1)).clamp(1, oh.max(1));
    let cols: Vec<std::ops::Range<usize>> = (0..kw)
        .map(|kx| valid_cols((kx * g.dilation[1]) as isize - g.pads[1] as isize, g.stride[1], x.w, ow))
        .collect();
    let mut patches = vec![0.0f32; k_len * band_rows * ow];
    let mut prod = vec![0.0f32; g.out_c * band_rows * ow];
    let mut y0 = 0;
    while y0 < oh {
        let rows = band_rows.min(oh - y0);
        let n_px = rows * ow;
        let patches = &mut patches[..k_len * n_px];
        patches.fill(0.0);
        for ic in 0..x.c {
            let xp = x.plane(ic);
            for ky in 0..kh {
                for (kx, r) in cols.iter().enumerate() {
                    let row_k = (ic * kh + ky) * kw + kx;
                    let dst = &mut patches[row_k * n_px..(row_k + 1) * n_px];
                    for oy in 0..rows {
                        let iy = ((y0 + oy) * g.stride[0] + ky * g.dilation[0]) as isize - g.pads[0] as isize;
                        if iy < 0 || iy >= x.h as isize || r.is_empty() {
                            continue;
                        }
                        let xr = &xp[iy as usize * x.w..(iy as usize + 1) * x.w];
                        let first = r.start * g.stride[1] + kx * g.dilation[1] - g.pads[1];
                        let d = &mut dst[oy * ow..(oy + 1) * ow];
                        for (j, v) in d[r.clone()].iter_mut().enumerate() {
                            *v = xr[first + j * g.stride[1]];
                        }
                    }
                }
            }
        }
        let prod = &mut prod[..g.out_c * n_px];
        pointwise(patches, w, b, k_len, n_px, prod, act, isa);
        for o in 0..g.out_c {
            y.data[o * oh * ow + y0 * ow..o * oh * ow + (y0 + rows) * ow]
                .copy_from_slice(&prod[o * n_px..(o + 1) * n_px]);
        }
        y0 += rows;
    }
}

/// The output columns `ox` whose input column `ox * s + off` lies in `[0, n)`, as a range.
fn valid_cols(off: isize, s: usize, n: usize, out_n: usize) -> std::ops::Range<usize> {
    let s_i = s as isize;
    // smallest ox with ox*s + off >= 0
    let lo = if off >= 0 { 0 } else { ((-off) + s_i - 1) / s_i };
    // largest ox with ox*s + off <= n-1, plus one
    let hi = if (n as isize - 1 - off) < 0 { 0 } else { (n as isize - 1 - off) / s_i + 1 };
    let lo = (lo as usize).min(out_n);
    let hi = (hi.max(0) as usize).min(out_n);
    lo..hi.max(lo)
}

/// Direct convolution, one output channel per task: for each output row, each input channel
/// of the group and each tap, a multiply-add over the columns whose input is inside the image.
fn direct(x: &Tensor, w: &[f32], b: &[f32], g: &ConvGeometry, act: Activation, y: &mut Tensor) {
    let (oh, ow) = (y.h, y.w);
    let [kh, kw] = g.kernel;
    let [sy, sx] = g.stride;
    let [dy, dx] = g.dilation;
    let out_per_group = g.out_c / g.group;
    let plane = oh * ow;
    if plane == 0 {
        return;
    }
    let cols: Vec<std::ops::Range<usize>> =
        (0..kw).map(|kx| valid_cols((kx * dx) as isize - g.pads[1] as isize, sx, x.w, ow)).collect();
    y.data.par_chunks_mut(plane).enumerate().for_each(|(o, ys)| {
        let grp = o / out_per_group;
        ys.fill(b[o]);
        for oy in 0..oh {
            let row = &mut ys[oy * ow..(oy + 1) * ow];
            for i in 0..g.in_per_group {
                let ic = grp * g.in_per_group + i;
                let xp = x.plane(ic);
                for ky in 0..kh {
                    let iy = (oy * sy + ky * dy) as isize - g.pads[0] as isize;
                    if iy < 0 || iy >= x.h as isize {
                        continue;
                    }
                    let xr = &xp[iy as usize * x.w..(iy as usize + 1) * x.w];
                    for (kx, r) in cols.iter().enumerate() {
                        if r.is_empty() {
                            continue;
                        }
                        let wv = w[((o * g.in_per_group + i) * kh + ky) * kw + kx];
                        // Input column of output column ox: ox*sx + kx*dx - pad_left.
                        let first = r.start * sx + kx * dx - g.pads[1];
                        if sx == 1 {
                            let src = &xr[first..first + r.len()];
                            for (d, s) in row[r.clone()].iter_mut().zip(src) {
                                *d += wv * s;
                            }
                        } else {
                            for (j, d) in row[r.clone()].iter_mut().enumerate() {
                                *d += wv * xr[first + j * sx];
                            }
                        }
                    }
                }
            }
            act.apply_slice(row);
        }
    });
}

/// Geometry of a transposed convolution (ONNX `ConvTranspose`, group 1): weight
/// `[in_c, out_c, kh, kw]`, output size `(n - 1) s + d (k - 1) + 1 - p0 - p1 + output_padding`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvTransposeGeometry {
    /// Input channels.
    pub in_c: usize,
    /// Output channels.
    pub out_c: usize,
    /// Kernel height and width.
    pub kernel: [usize; 2],
    /// Stride along y and x.
    pub stride: [usize; 2],
    /// Cropping of the full output: top, left, bottom, right.
    pub pads: [usize; 4],
    /// Dilation along y and x.
    pub dilation: [usize; 2],
    /// Extra rows/columns at the bottom/right.
    pub output_padding: [usize; 2],
}

impl ConvTransposeGeometry {
    /// Output height and width for an `h x w` input, `None` if the cropping exceeds it.
    pub fn output_size(&self, h: usize, w: usize) -> Option<(usize, usize)> {
        let dim = |n: usize, i: usize| {
            let full = (n.checked_sub(1)?) * self.stride[i]
                + self.dilation[i] * (self.kernel[i].checked_sub(1)?)
                + 1
                + self.output_padding[i];
            full.checked_sub(self.pads[i] + self.pads[i + 2]).filter(|&v| v > 0)
        };
        Some((dim(h, 0)?, dim(w, 1)?))
    }
}

/// Plain transposed convolution (gather form): `y[o, oy, ox] = b[o] + sum over i, ky, kx with
/// oy + p_top - ky d = iy s (and likewise in x) of w[i, o, ky, kx] x[i, iy, ix]`.
pub fn conv_transpose_reference(x: &Tensor, w: &[f32], b: &[f32], g: &ConvTransposeGeometry) -> Tensor {
    let Some((oh, ow)) = g.output_size(x.h, x.w) else { return Tensor::zeros(g.out_c, 0, 0) };
    let [kh, kw] = g.kernel;
    let mut y = Tensor::zeros(g.out_c, oh, ow);
    for o in 0..g.out_c {
        for oy in 0..oh {
            for ox in 0..ow {
                let mut acc = b[o] as f64;
                for i in 0..g.in_c {
                    for ky in 0..kh {
                        for kx in 0..kw {
                            let ny = (oy + g.pads[0]) as isize - (ky * g.dilation[0]) as isize;
                            let nx = (ox + g.pads[1]) as isize - (kx * g.dilation[1]) as isize;
                            let (sy, sx) = (g.stride[0] as isize, g.stride[1] as isize);
                            if ny < 0 || nx < 0 || ny % sy != 0 || nx % sx != 0 {
                                continue;
                            }
                            let (iy, ix) = ((ny / sy) as usize, (nx / sx) as usize);
                            if iy >= x.h || ix >= x.w {
                                continue;
                            }
                            acc += w[((i * g.out_c + o) * kh + ky) * kw + kx] as f64
                                * x.data[(i * x.h + iy) * x.w + ix] as f64;
                        }
                    }
                }
                y.data[(o * oh + oy) * ow + ox] = acc as f32;
            }
        }
    }
    y
}

/// Fast transposed convolution (scatter form, one output channel per task): every input pixel
/// adds `w * x` to the output pixels its taps reach.
pub fn conv_transpose(x: &Tensor, w: &[f32], b: &[f32], g: &ConvTransposeGeometry) -> Tensor {
    let Some((oh, ow)) = g.output_size(x.h, x.w) else { return Tensor::zeros(g.out_c, 0, 0) };
    let [kh, kw] = g.kernel;
    let mut y = Tensor::zeros(g.out_c, oh, ow);
    let plane = oh * ow;
    y.data.par_chunks_mut(plane).enumerate().for_each(|(o, ys)| {
        ys.fill(b[o]);
        for i in 0..g.in_c {
            let xp = x.plane(i);
            for ky in 0..kh {
                for kx in 0..kw {
                    let wv = w[((i * g.out_c + o) * kh + ky) * kw + kx];
                    let off_x = (kx * g.dilation[1]) as isize - g.pads[1] as isize;
                    let cols = valid_cols(off_x, g.stride[1], ow, x.w);
                    for iy in 0..x.h {
                        let oy = (iy * g.stride[0] + ky * g.dilation[0]) as isize - g.pads[0] as isize;
                        if oy < 0 || oy >= oh as isize {
                            continue;
                        }
                        let yr = &mut ys[oy as usize * ow..(oy as usize + 1) * ow];
                        let xr = &xp[iy * x.w..(iy + 1) * x.w];
                        for ix in cols.clone() {
                            yr[(ix as isize * g.stride[1] as isize + off_x) as usize] += wv * xr[ix];
                        }
                    }
                }
            }
        }
    });
    y
}

/// How a resized pixel maps back to the input (ONNX `coordinate_transformation_mode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CoordinateMode {
    /// `x_in = (x_out + 0.5) / scale - 0.5` (TF's half_pixel_centers, OpenCV's resize).
    HalfPixel,
    /// As `HalfPixel`, but 0 when the output has one pixel.
    PytorchHalfPixel,
    /// `x_in = x_out (n_in - 1) / (n_out - 1)`.
    AlignCorners,
    /// `x_in = x_out / scale`.
    Asymmetric,
}

/// Resize interpolation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ResizeMode {
    /// Bilinear; the source coordinate is clamped to `[0, n_in - 1]`.
    Linear,
    /// Nearest pixel, `floor` of the source coordinate (ONNX `nearest_mode = floor`).
    NearestFloor,
    /// Nearest pixel, rounding halves down (ONNX's default `round_prefer_floor`).
    NearestRoundPreferFloor,
}

/// The source coordinate of output index `d` along an axis.
fn source_coord(d: usize, n_in: usize, n_out: usize, mode: CoordinateMode) -> f64 {
    let scale = n_out as f64 / n_in as f64;
    match mode {
        CoordinateMode::HalfPixel => (d as f64 + 0.5) / scale - 0.5,
        CoordinateMode::PytorchHalfPixel => {
            if n_out > 1 {
                (d as f64 + 0.5) / scale - 0.5
            } else {
                0.0
            }
        }
        CoordinateMode::AlignCorners => {
            if n_out > 1 {
                d as f64 * (n_in as f64 - 1.0) / (n_out as f64 - 1.0)
            } else {
                0.0
            }
        }
        CoordinateMode::Asymmetric => d as f64 / scale,
    }
}

/// Plain resize (the twin): each output pixel computes its source coordinates and samples.
pub fn resize_reference(x: &Tensor, oh: usize, ow: usize, mode: ResizeMode, coord: CoordinateMode) -> Tensor {
    let mut y = Tensor::zeros(x.c, oh, ow);
    if x.h == 0 || x.w == 0 {
        return y;
    }
    for c in 0..x.c {
        let p = x.plane(c);
        for oy in 0..oh {
            for ox in 0..ow {
                let sy = source_coord(oy, x.h, oh, coord);
                let sx = source_coord(ox, x.w, ow, coord);
                let v = match mode {
                    ResizeMode::Linear => {
                        let sy = sy.clamp(0.0, (x.h - 1) as f64);
                        let sx = sx.clamp(0.0, (x.w - 1) as f64);
                        let (y0, x0) = (sy.floor() as usize, sx.floor() as usize);
                        let (y1, x1) = ((y0 + 1).min(x.h - 1), (x0 + 1).min(x.w - 1));
                        let (fy, fx) = (sy - y0 as f64, sx - x0 as f64);
                        let at = |yy: usize, xx: usize| p[yy * x.w + xx] as f64;
                        let top = at(y0, x0) * (1.0 - fx) + at(y0, x1) * fx;
                        let bottom = at(y1, x0) * (1.0 - fx) + at(y1, x1) * fx;
                        (top * (1.0 - fy) + bottom * fy) as f32
                    }
                    ResizeMode::NearestFloor | ResizeMode::NearestRoundPreferFloor => {
                        let pick = |s: f64, n: usize| {
                            let i = if mode == ResizeMode::NearestFloor { s.floor() } else { (s - 0.5).ceil() };
                            i.clamp(0.0, (n - 1) as f64) as usize
                        };
                        p[pick(sy, x.h) * x.w + pick(sx, x.w)]
                    }
                };
                y.data[(c * oh + oy) * ow + ox] = v;
            }
        }
    }
    y
}

/// Per-axis bilinear taps `(i0, i1, weight of i1)`.
fn linear_taps(n_in: usize, n_out: usize, coord: CoordinateMode) -> Vec<(usize, usize, f32)> {
    (0..n_out)
        .map(|d| {
            let s = source_coord(d, n_in, n_out, coord).clamp(0.0, (n_in - 1) as f64);
            let i0 = s.floor() as usize;
            (i0, (i0 + 1).min(n_in - 1), (s - i0 as f64) as f32)
        })
        .collect()
}

/// Fast resize: per-axis tables, a horizontal pass into two row buffers, channels in parallel.
pub fn resize(x: &Tensor, oh: usize, ow: usize, mode: ResizeMode, coord: CoordinateMode) -> Tensor {
    let mut y = Tensor::zeros(x.c, oh, ow);
    if x.h == 0 || x.w == 0 || oh == 0 || ow == 0 {
        return y;
    }
    if mode != ResizeMode::Linear {
        // Nearest: a gather; the twin's per-pixel formula is fast enough here.
        return resize_reference(x, oh, ow, mode, coord);
    }
    let ys = linear_taps(x.h, oh, coord);
    let xs = linear_taps(x.w, ow, coord);
    y.data.par_chunks_mut(oh * ow).enumerate().for_each(|(c, out)| {
        let p = x.plane(c);
        let mut rows = vec![0.0f32; 2 * ow];
        let mut cached = [usize::MAX; 2];
        for (oy, &(y0, y1, fy)) in ys.iter().enumerate() {
            for (slot, &src) in [y0, y1].iter().enumerate() {
                if cached[slot] != src {
                    let r = &p[src * x.w..(src + 1) * x.w];
                    for (d, &(x0, x1, fx)) in rows[slot * ow..(slot + 1) * ow].iter_mut().zip(&xs) {
                        *d = r[x0] + (r[x1] - r[x0]) * fx;
                    }
                    cached[slot] = src;
                }
            }
            let (top, bottom) = rows.split_at(ow);
            for ((d, &t), &b) in out[oy * ow..(oy + 1) * ow].iter_mut().zip(top).zip(bottom) {
                *d = t + (b - t) * fy;
            }
        }
    });
    y
}

/// Mean of each channel, a `c x 1 x 1` tensor.
pub fn global_average_pool(x: &Tensor) -> Tensor {
    let n = (x.h * x.w).max(1) as f64;
    let data = (0..x.c).map(|c| (x.plane(c).iter().map(|&v| v as f64).sum::<f64>() / n) as f32).collect();
    Tensor { c: x.c, h: 1, w: 1, data }
}

/// Softmax across channels at every pixel.
pub fn softmax_channels(x: &Tensor) -> Tensor {
    let n = x.h * x.w;
    let mut y = x.clone();
    for p in 0..n {
        let m = (0..x.c).map(|c| x.data[c * n + p]).fold(f32::NEG_INFINITY, f32::max);
        let mut sum = 0.0;
        for c in 0..x.c {
            let e = (x.data[c * n + p] - m).exp();
            y.data[c * n + p] = e;
            sum += e;
        }
        for c in 0..x.c {
            y.data[c * n + p] /= sum;
        }
    }
    y
}

/// A binary elementwise operator.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BinaryOp {
    /// `a + b`.
    Add,
    /// `a - b`.
    Sub,
    /// `a * b`.
    Mul,
    /// `a / b`.
    Div,
}

impl BinaryOp {
    #[inline(always)]
    fn apply(self, a: f32, b: f32) -> f32 {
        match self {
            BinaryOp::Add => a + b,
            BinaryOp::Sub => a - b,
            BinaryOp::Mul => a * b,
            BinaryOp::Div => a / b,
        }
    }
}

/// The broadcast shape of two `(c, h, w)` shapes (each dimension equal, or 1 in one of them).
pub fn broadcast_shape(a: (usize, usize, usize), b: (usize, usize, usize)) -> Option<(usize, usize, usize)> {
    let d = |x: usize, y: usize| {
        if x == y || y == 1 {
            Some(x)
        } else if x == 1 {
            Some(y)
        } else {
            None
        }
    };
    Some((d(a.0, b.0)?, d(a.1, b.1)?, d(a.2, b.2)?))
}

/// `op(a, b)` with numpy broadcasting over `(c, h, w)`; `None` if the shapes do not broadcast.
pub fn binary(op: BinaryOp, a: &Tensor, b: &Tensor) -> Option<Tensor> {
    let (c, h, w) = broadcast_shape(a.shape(), b.shape())?;
    if a.shape() == b.shape() {
        let data = a.data.iter().zip(&b.data).map(|(&x, &y)| op.apply(x, y)).collect();
        return Some(Tensor { c, h, w, data });
    }
    let mut y = Tensor::zeros(c, h, w);
    let idx = |t: &Tensor, ci: usize, yi: usize, xi: usize| {
        let (ci, yi, xi) =
            (if t.c == 1 { 0 } else { ci }, if t.h == 1 { 0 } else { yi }, if t.w == 1 { 0 } else { xi });
        (ci * t.h + yi) * t.w + xi
    };
    for ci in 0..c {
        for yi in 0..h {
            let dst = &mut y.data[(ci * h + yi) * w..(ci * h + yi + 1) * w];
            match (a.w == w, b.w == w) {
                (true, true) => {
                    let (ra, rb) = (idx(a, ci, yi, 0), idx(b, ci, yi, 0));
                    for (xi, d) in dst.iter_mut().enumerate() {
                        *d = op.apply(a.data[ra + xi], b.data[rb + xi]);
                    }
                }
                (true, false) => {
                    let (ra, vb) = (idx(a, ci, yi, 0), b.data[idx(b, ci, yi, 0)]);
                    for (xi, d) in dst.iter_mut().enumerate() {
                        *d = op.apply(a.data[ra + xi], vb);
                    }
                }
                (false, true) => {
                    let (va, rb) = (a.data[idx(a, ci, yi, 0)], idx(b, ci, yi, 0));
                    for (xi, d) in dst.iter_mut().enumerate() {
                        *d = op.apply(va, b.data[rb + xi]);
                    }
                }
                (false, false) => {
                    let v = op.apply(a.data[idx(a, ci, yi, 0)], b.data[idx(b, ci, yi, 0)]);
                    dst.fill(v);
                }
            }
        }
    }
    Some(y)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A test case: (channels a, channels b, kernel, stride, pads, dilation, group or output
    /// padding, height, width).
    type Case = (usize, usize, usize, usize, [usize; 4], usize, usize, usize, usize);

    /// Deterministic values in [-1, 1).
    fn noise(n: usize, seed: u64) -> Vec<f32> {
        let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
            })
            .collect()
    }

    fn tensor(c: usize, h: usize, w: usize, seed: u64) -> Tensor {
        Tensor { c, h, w, data: noise(c * h * w, seed) }
    }

    /// f32 sums in another order than the f64 twin: a few ulps of the sum's magnitude
    /// (|x|, |w| < 1, at most 5*5*128 terms here).
    const SUM_TOL: f32 = 2e-5;

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        assert_eq!(a.shape(), b.shape());
        a.data.iter().zip(&b.data).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
    }

    #[allow(clippy::too_many_arguments)]
    fn geometry(
        out_c: usize,
        in_c: usize,
        k: usize,
        s: usize,
        pads: [usize; 4],
        d: usize,
        group: usize,
    ) -> ConvGeometry {
        ConvGeometry {
            out_c,
            in_per_group: in_c / group,
            kernel: [k, k],
            stride: [s, s],
            pads,
            dilation: [d, d],
            group,
        }
    }

    #[test]
    fn fast_convolutions_match_the_twin() {
        let acts = [Activation::Identity, Activation::Relu, Activation::HardSwish, Activation::Sigmoid];
        // (out_c, in_c, k, stride, pads, dilation, group, h, w)
        let cases: &[Case] = &[
            (16, 16, 1, 1, [0; 4], 1, 1, 13, 11),        // pointwise, channel blocks complete
            (7, 24, 1, 1, [0; 4], 1, 1, 9, 17),          // pointwise, partial block and pixel tail
            (72, 16, 1, 1, [0; 4], 1, 1, 40, 40),        // pointwise across several tiles
            (16, 3, 3, 2, [0, 0, 1, 1], 1, 1, 32, 32),   // MediaPipe's first layer (SAME, even input)
            (16, 16, 3, 2, [0, 0, 1, 1], 1, 16, 16, 16), // depthwise stride 2
            (24, 24, 3, 1, [1, 1, 1, 1], 1, 24, 12, 10), // depthwise stride 1
            (96, 96, 5, 2, [1, 1, 2, 2], 1, 96, 15, 14), // depthwise 5x5 stride 2, odd size
            (8, 8, 5, 1, [2, 2, 2, 2], 1, 8, 6, 5),      // kernel wider than the image
            (6, 4, 3, 1, [2, 2, 2, 2], 2, 2, 9, 8),      // grouped, dilated
            (5, 3, 1, 2, [0; 4], 1, 1, 7, 9),            // 1x1 stride 2 (not pointwise path)
            (4, 2, 3, 3, [0, 1, 2, 0], 1, 1, 10, 11),    // asymmetric pads, stride 3
        ];
        for (n, &(oc, ic, k, s, pads, d, g, h, w)) in cases.iter().enumerate() {
            let geo = geometry(oc, ic, k, s, pads, d, g);
            let x = tensor(ic, h, w, n as u64 + 1);
            let wt = noise(geo.weight_len(), 100 + n as u64);
            let b = noise(oc, 200 + n as u64);
            for act in acts {
                let twin = conv_reference(&x, &wt, &b, &geo, act);
                for isa in [Isa::Best, Isa::Portable] {
                    let fast = conv(&x, &wt, &b, &geo, act, isa);
                    let diff = max_diff(&fast, &twin);
                    assert!(diff < SUM_TOL, "case {n} {act:?} {isa:?}: max diff {diff}");
                }
            }
        }
    }

    #[test]
    fn conv_output_size_follows_the_onnx_formula() {
        let g = geometry(1, 1, 3, 2, [0, 0, 1, 1], 1, 1);
        assert_eq!(g.output_size(256, 256), Some((128, 128)));
        let g = geometry(1, 1, 5, 1, [0; 4], 1, 1);
        assert_eq!(g.output_size(4, 9), None);
        let g = geometry(1, 1, 3, 1, [0; 4], 2, 1);
        assert_eq!(g.output_size(5, 6), Some((1, 2)));
    }

    #[test]
    fn transposed_convolution_matches_the_twin() {
        // (in_c, out_c, k, stride, pads, dilation, output_padding, h, w)
        let cases: &[Case] = &[
            (16, 1, 2, 2, [0; 4], 1, 0, 12, 10), // MediaPipe's last layer
            (3, 4, 3, 2, [1, 1, 1, 1], 1, 1, 5, 6),
            (2, 3, 4, 2, [1, 0, 2, 1], 1, 0, 7, 4),
            (2, 2, 3, 1, [0; 4], 2, 0, 4, 5),
            (1, 2, 3, 3, [0, 0, 0, 0], 1, 2, 3, 3),
        ];
        for (n, &(ic, oc, k, s, pads, d, op, h, w)) in cases.iter().enumerate() {
            let g = ConvTransposeGeometry {
                in_c: ic,
                out_c: oc,
                kernel: [k, k],
                stride: [s, s],
                pads,
                dilation: [d, d],
                output_padding: [op, op],
            };
            let x = tensor(ic, h, w, 300 + n as u64);
            let wt = noise(ic * oc * k * k, 400 + n as u64);
            let b = noise(oc, 500 + n as u64);
            let fast = conv_transpose(&x, &wt, &b, &g);
            let twin = conv_transpose_reference(&x, &wt, &b, &g);
            let diff = max_diff(&fast, &twin);
            assert!(diff < SUM_TOL, "case {n}: max diff {diff}");
        }
        let g = ConvTransposeGeometry {
            in_c: 1,
            out_c: 1,
            kernel: [2, 2],
            stride: [2, 2],
            pads: [0; 4],
            dilation: [1, 1],
            output_padding: [0, 0],
        };
        assert_eq!(g.output_size(128, 128), Some((256, 256)));
    }

    #[test]
    fn fast_resize_matches_the_twin() {
        let x = tensor(3, 16, 11, 7);
        let coords = [
            CoordinateMode::HalfPixel,
            CoordinateMode::PytorchHalfPixel,
            CoordinateMode::AlignCorners,
            CoordinateMode::Asymmetric,
        ];
        for coord in coords {
            for (oh, ow) in [(32, 22), (7, 5), (16, 11), (1, 1), (40, 3)] {
                for mode in [ResizeMode::Linear, ResizeMode::NearestFloor, ResizeMode::NearestRoundPreferFloor] {
                    let d = max_diff(&resize(&x, oh, ow, mode, coord), &resize_reference(&x, oh, ow, mode, coord));
                    // Two lerps in f32 against the f64 twin.
                    assert!(d < 1e-6, "{coord:?} {mode:?} {oh}x{ow}: {d}");
                }
            }
        }
        // Half-pixel 2x upsampling of [0, 1]: 0, 0.25, 0.75, 1 (edges clamp).
        let t = Tensor { c: 1, h: 1, w: 2, data: vec![0.0, 1.0] };
        let up = resize(&t, 1, 4, ResizeMode::Linear, CoordinateMode::HalfPixel);
        assert_eq!(up.data, vec![0.0, 0.25, 0.75, 1.0]);
    }

    #[test]
    fn broadcasting_and_small_ops() {
        let a = tensor(4, 3, 5, 1);
        let s = tensor(4, 1, 1, 2);
        let y = binary(BinaryOp::Mul, &a, &s).unwrap();
        for c in 0..4 {
            for i in 0..15 {
                assert_eq!(y.data[c * 15 + i], a.data[c * 15 + i] * s.data[c]);
            }
        }
        let row = tensor(1, 1, 5, 3);
        let y = binary(BinaryOp::Sub, &row, &a).unwrap();
        assert_eq!(y.data[2 * 15 + 5 + 3], row.data[3] - a.data[2 * 15 + 5 + 3]);
        assert!(binary(BinaryOp::Add, &a, &tensor(3, 3, 5, 4)).is_none());
        let gap = global_average_pool(&a);
        assert!((gap.data[1] - a.plane(1).iter().sum::<f32>() / 15.0).abs() < 1e-6);
        let sm = softmax_channels(&a);
        let total: f32 = (0..4).map(|c| sm.data[c * 15 + 7]).sum();
        assert!((total - 1.0).abs() < 1e-6);
        assert_eq!(Activation::HardSwish.apply(-3.0), 0.0);
        assert_eq!(Activation::HardSwish.apply(3.0), 3.0);
        assert_eq!(Activation::HardSwish.apply(1.0), 1.0 * 4.0 / 6.0);
    }
}
