//! Small fixed-width vector operations the decoders are made of, written so they vectorise
//! over the 32 hidden units (vertical operations on `[f32; N]` rows).

use crate::simd::Isa;

/// `y += a * x` over N lanes.
#[inline(always)]
pub(super) fn axpy<I: Isa, const N: usize>(y: &mut [f32; N], a: f32, x: &[f32]) {
    let x: &[f32; N] = x[..N].try_into().unwrap_or(&[0.0; N]);
    for i in 0..N {
        y[i] = I::madd(a, x[i], y[i]);
    }
}

/// `y += sum_r coeff[r] * mat[r]` (rows of N, contiguous), with four independent partial sums
/// so consecutive FMAs do not wait on each other (FMA latency is ~4-5 cycles; one chain per
/// accumulator made the decoders latency-bound).
#[inline(always)]
pub(super) fn mat_vec<I: Isa, const N: usize>(y: &mut [f32; N], coeff: &[f32], mat: &[f32]) {
    let rows = coeff.len();
    let mut acc = [[0.0f32; N]; 4];
    let mut r = 0;
    while r + 4 <= rows {
        for q in 0..4 {
            axpy::<I, N>(&mut acc[q], coeff[r + q], &mat[(r + q) * N..]);
        }
        r += 4;
    }
    while r < rows {
        axpy::<I, N>(&mut acc[0], coeff[r], &mat[r * N..]);
        r += 1;
    }
    for i in 0..N {
        y[i] += (acc[0][i] + acc[1][i]) + (acc[2][i] + acc[3][i]);
    }
}

/// `y += sum_t val[t] * mat[rows[t]]` over the 9 OneBlob rows, three partial sums.
#[inline(always)]
pub(super) fn blob_vec<I: Isa, const N: usize>(y: &mut [f32; N], rows: &[usize; 9], val: &[f32; 9], mat: &[f32]) {
    let mut acc = [[0.0f32; N]; 3];
    for t in 0..9 {
        axpy::<I, N>(&mut acc[t % 3], val[t], &mat[rows[t] * N..]);
    }
    for i in 0..N {
        y[i] += acc[0][i] + acc[1][i] + acc[2][i];
    }
}

/// `sum x * y` over N lanes (lane-parallel partial sums, then reduced).
#[inline(always)]
pub(super) fn dot<I: Isa, const N: usize>(x: &[f32], y: &[f32; N]) -> f32 {
    let x: &[f32; N] = x[..N].try_into().unwrap_or(&[0.0; N]);
    let mut acc = [0.0f32; 8];
    for i in 0..N {
        acc[i % 8] = I::madd(x[i], y[i], acc[i % 8]);
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]))
}

/// Zeroes the gradient of inactive ReLU units (`a = 0`), without branches.
#[inline(always)]
pub(super) fn relu_mask<const N: usize>(d: &mut [f32; N], a: &[f32; N]) {
    for j in 0..N {
        d[j] = if a[j] > 0.0 { d[j] } else { 0.0 };
    }
}

#[inline(always)]
pub(super) fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// `grad[base + r N ..][..N] += sum_{s in list} x(s)[r] * d(s)` for rows `r < rows`, two rows
/// per sweep over the samples: a weight gradient summed over a ray's samples as outer
/// products, each row written once per ray.
#[inline(always)]
pub(super) fn outer_rows<'a, I: Isa, const N: usize>(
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
            axpy::<I, N>(&mut a0, xs[r], ds);
            if two {
                axpy::<I, N>(&mut a1, xs[r + 1], ds);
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
