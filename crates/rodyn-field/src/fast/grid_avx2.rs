//! AVX2+FMA hash-grid encoding: 8 levels per register, each corner's index from per-axis terms
//! computed once per block, the entries' feature pairs loaded as 64-bit scalars. The portable
//! twin is the lane-array code in `fast/grid.rs` (`LevelLanes`); both are checked against the
//! f64 reference in tests/fast_twin.rs.
//!
//! Safety contract of every public function here: the CPU supports AVX2 and FMA (callers hold
//! an `Avx2Fma` token). Nothing else: positions are clamped to [0, 1] (NaN-proof), every dense
//! index is clamped to `size - 1` after its conditional subtraction and every hashed index is
//! masked with `size - 1`, so an entry index is `< size` for any float input; the table is a
//! `GridRef` (levels checked to lie inside it when it was built) or a level slice whose length
//! is checked against the level's size on entry. Every raw load and store carries a
//! `debug_assert!` of its bound.

#![cfg(target_arch = "x86_64")]

use super::grid::{GridRef, LevelParams};
use crate::config::{GRID_DIM, LEVELS};
use std::arch::x86_64::*;

/// `v` clamped to [0, 1] in every lane; NaN lanes become 0 as in the scalar `clamp01`
/// (`max` returns its second operand when either is NaN).
#[inline(always)]
unsafe fn clamp01(v: __m256) -> __m256 {
    unsafe { _mm256_min_ps(_mm256_max_ps(v, _mm256_setzero_ps()), _mm256_set1_ps(1.0)) }
}

/// One block of 8 levels at one position: fractions, and the per-axis parts of every corner's
/// table index, so a corner's index is a few adds and xors (the multiplications by the hash
/// primes and the dense strides are done once per block, not once per corner).
struct Cell {
    fr: [__m256; 3],
    /// Hash terms per axis and corner bit: `x + b`, `(y + b) P1`, `(z + b) P2`.
    hash: [[__m256i; 2]; 3],
    /// Dense terms per axis and corner bit: `x + b`, `(y + b) res`, `(z + b) res^2`.
    dense: [[__m256i; 2]; 3],
    size: __m256i,
    size_m1: __m256i,
    dense_mask: __m256i,
    offset: __m256i,
}

#[inline(always)]
unsafe fn cell(grid: &GridRef, b: usize, x: &[f32; 3]) -> (Cell, __m256) {
    debug_assert!(b < LEVELS / 8);
    let super::grid::LaneArrays { scale, size, dense, res, offset } = grid.lanes().arrays();
    // SAFETY (all intrinsics below): AVX2/FMA available per the module contract; loads read 8
    // lanes from 16-lane arrays at offset 0 or 8 (b < 2), unaligned loads.
    unsafe {
        let scale = _mm256_loadu_ps(scale.as_ptr().add(8 * b));
        let load = |a: &[u32; LEVELS]| _mm256_loadu_si256(a.as_ptr().add(8 * b) as *const __m256i);
        let (size, dense_mask, res, offset) = (load(size), load(dense), load(res), load(offset));
        let half = _mm256_set1_ps(0.5);
        let mut p0 = [_mm256_setzero_si256(); 3];
        let mut fr = [_mm256_setzero_ps(); 3];
        for k in 0..3 {
            let pos = _mm256_fmadd_ps(clamp01(_mm256_set1_ps(x[k])), scale, half);
            let f = _mm256_floor_ps(pos);
            p0[k] = _mm256_cvttps_epi32(f);
            fr[k] = _mm256_sub_ps(pos, f);
        }
        let one = _mm256_set1_epi32(1);
        let res2 = _mm256_mullo_epi32(res, res);
        let mul = [one, _mm256_set1_epi32(crate::PRIMES[1] as i32), _mm256_set1_epi32(crate::PRIMES[2] as i32)];
        let stride = [one, res, res2];
        let mut hash = [[_mm256_setzero_si256(); 2]; 3];
        let mut dense = [[_mm256_setzero_si256(); 2]; 3];
        for k in 0..3 {
            hash[k][0] = _mm256_mullo_epi32(p0[k], mul[k]);
            hash[k][1] = _mm256_add_epi32(hash[k][0], mul[k]);
            dense[k][0] = _mm256_mullo_epi32(p0[k], stride[k]);
            dense[k][1] = _mm256_add_epi32(dense[k][0], stride[k]);
        }
        let size_m1 = _mm256_sub_epi32(size, one);
        (Cell { fr, hash, dense, size, size_m1, dense_mask, offset }, scale)
    }
}

/// `d mod size` for the dense index of a corner of a position in [0, 1]^3 (< 2 size: one
/// conditional subtraction), then clamped to `size - 1` so any other input stays in bounds
/// (unsigned compare and min: the wrapped sums are u32).
#[inline(always)]
unsafe fn dense_reduce(d: __m256i, size: __m256i, size_m1: __m256i) -> __m256i {
    unsafe {
        let ge = _mm256_cmpeq_epi32(_mm256_max_epu32(d, size), d);
        let d = _mm256_sub_epi32(d, _mm256_and_si256(ge, size));
        _mm256_min_epu32(d, size_m1)
    }
}

/// Entry indices (times 2: float offsets of feature 0) of corner `c` at the 8 levels of a block:
/// dense `x + res (y + res z)` (wrapping, then reduced by [`dense_reduce`]) or hashed
/// `(x ^ y P1 ^ z P2) & (size - 1)`, chosen per level without branches; `< size` always.
#[inline(always)]
unsafe fn entries(cell: &Cell, c: u32) -> __m256i {
    unsafe {
        let bit = |k: u32| ((c >> k) & 1) as usize;
        let (bx, by, bz) = (bit(0), bit(1), bit(2));
        let d = _mm256_add_epi32(cell.dense[0][bx], _mm256_add_epi32(cell.dense[1][by], cell.dense[2][bz]));
        let d = dense_reduce(d, cell.size, cell.size_m1);
        let h = _mm256_xor_si256(cell.hash[0][bx], _mm256_xor_si256(cell.hash[1][by], cell.hash[2][bz]));
        let h = _mm256_and_si256(h, cell.size_m1);
        let i = _mm256_or_si256(_mm256_and_si256(d, cell.dense_mask), _mm256_andnot_si256(cell.dense_mask, h));
        _mm256_slli_epi32::<1>(_mm256_add_epi32(i, cell.offset))
    }
}

/// Features 0 and 1 of the 8 levels of a block. Each entry's two features are one 64-bit load;
/// the eight loads are plain scalar loads assembled into registers, then deinterleaved.
/// (Hardware gathers measured ~23 cycles each on this machine's AMD EPYC and took ~40% of the
/// forward pass; scalar loads issue two per cycle.) `idx2` holds float offsets (2 x entry),
/// each with `idx2 + 1 < table.len()` (callers' invariant, debug-asserted).
#[inline(always)]
unsafe fn gather_pairs(table: &[f32], idx2: __m256i) -> (__m256, __m256) {
    unsafe {
        let mut i = [0u32; 8];
        _mm256_storeu_si256(i.as_mut_ptr() as *mut __m256i, idx2);
        let base = table.as_ptr();
        // 64-bit loads of two f32s: `_mm_loadl_epi64` needs no alignment (a `Vec<f32>` only
        // promises 4 bytes).
        let pair = |k: usize| {
            debug_assert!((i[k] as usize) + 1 < table.len(), "entry {} outside the table", i[k]);
            _mm_castsi128_ps(_mm_loadl_epi64(base.add(i[k] as usize) as *const __m128i))
        };
        let two = |a: usize, b: usize| _mm_movelh_ps(pair(a), pair(b));
        // lo = [a0 a1 b0 b1 | c0 c1 d0 d1] (levels 0-3), hi = levels 4-7 alike.
        let lo = _mm256_set_m128(two(2, 3), two(0, 1));
        let hi = _mm256_set_m128(two(6, 7), two(4, 5));
        let f0 = _mm256_shuffle_ps::<0b10_00_10_00>(lo, hi); // [0 1 4 5 | 2 3 6 7]
        let f1 = _mm256_shuffle_ps::<0b11_01_11_01>(lo, hi);
        let order = |v: __m256| _mm256_castpd_ps(_mm256_permute4x64_pd::<0b11_01_10_00>(_mm256_castps_pd(v)));
        (order(f0), order(f1))
    }
}

/// Interleaves the per-level features of block `b` into the decoder's input order
/// (`[level0 f0, level0 f1, level1 f0, ...]`).
#[inline(always)]
unsafe fn store_interleaved(out: &mut [f32; GRID_DIM], b: usize, f0: __m256, f1: __m256) {
    debug_assert!(b < LEVELS / 8, "level block {b}");
    unsafe {
        let lo = _mm256_unpacklo_ps(f0, f1); // l0 l0' l1 l1' | l4 l4' l5 l5'
        let hi = _mm256_unpackhi_ps(f0, f1); // l2 l2' l3 l3' | l6 l6' l7 l7'
        let first = _mm256_permute2f128_ps::<0x20>(lo, hi); // l0..l3
        let second = _mm256_permute2f128_ps::<0x31>(lo, hi); // l4..l7
        _mm256_storeu_ps(out.as_mut_ptr().add(16 * b), first);
        _mm256_storeu_ps(out.as_mut_ptr().add(16 * b + 8), second);
    }
}

/// Features of every level at `x` and their derivatives w.r.t. `x`.
///
/// # Safety
/// AVX2 and FMA available (see the module contract).
#[target_feature(enable = "avx2,fma")]
pub(crate) unsafe fn encode(
    _: crate::simd::Avx2Fma,
    grid: &GridRef,
    x: &[f32; 3],
    out: &mut [f32; GRID_DIM],
    dout: &mut [[f32; GRID_DIM]; 3],
) {
    // SAFETY: AVX2/FMA per this function's contract.
    unsafe { encode_impl::<true>(grid, x, out, dout) }
}

/// Features of every level at `x`, without derivatives (the probe's and Render mode's
/// forward: ~40% of the arithmetic of [`encode`] for the same gathers). `dout` is untouched.
///
/// # Safety
/// AVX2 and FMA available (see the module contract).
#[target_feature(enable = "avx2,fma")]
pub(crate) unsafe fn encode_values(_: crate::simd::Avx2Fma, grid: &GridRef, x: &[f32; 3], out: &mut [f32; GRID_DIM]) {
    let mut unused = [[0.0f32; GRID_DIM]; 3];
    // SAFETY: AVX2/FMA per this function's contract.
    unsafe { encode_impl::<false>(grid, x, out, &mut unused) }
}

/// [`encode`] (`DERIVS`) or [`encode_values`].
#[inline(always)]
unsafe fn encode_impl<const DERIVS: bool>(
    grid: &GridRef,
    x: &[f32; 3],
    out: &mut [f32; GRID_DIM],
    dout: &mut [[f32; GRID_DIM]; 3],
) {
    // SAFETY: AVX2/FMA per the callers' contract; indices from `entries` are < size of
    // their level and `GridRef` guarantees every level lies inside its table.
    unsafe {
        let one = _mm256_set1_ps(1.0);
        let table = grid.table();
        for b in 0..LEVELS / 8 {
            let (cell, scale) = cell(grid, b, x);
            let nscale = _mm256_sub_ps(_mm256_setzero_ps(), scale);
            let omf = [0, 1, 2].map(|k| _mm256_sub_ps(one, cell.fr[k]));
            let (mut v0, mut v1) = (_mm256_setzero_ps(), _mm256_setzero_ps());
            let (mut d0, mut d1) = ([_mm256_setzero_ps(); 3], [_mm256_setzero_ps(); 3]);
            for c in 0..8u32 {
                let idx = entries(&cell, c);
                let (g0, g1) = gather_pairs(table, idx);
                let up = |k: usize| (c >> k) & 1 == 1;
                let f = [0, 1, 2].map(|k| if up(k) { cell.fr[k] } else { omf[k] });
                let sg = [0, 1, 2].map(|k| if up(k) { scale } else { nscale });
                let f12 = _mm256_mul_ps(f[1], f[2]);
                let w = _mm256_mul_ps(f[0], f12);
                let dw = [
                    _mm256_mul_ps(sg[0], f12),
                    _mm256_mul_ps(f[0], _mm256_mul_ps(sg[1], f[2])),
                    _mm256_mul_ps(_mm256_mul_ps(f[0], f[1]), sg[2]),
                ];
                v0 = _mm256_fmadd_ps(w, g0, v0);
                v1 = _mm256_fmadd_ps(w, g1, v1);
                if DERIVS {
                    for k in 0..3 {
                        d0[k] = _mm256_fmadd_ps(dw[k], g0, d0[k]);
                        d1[k] = _mm256_fmadd_ps(dw[k], g1, d1[k]);
                    }
                }
            }
            store_interleaved(out, b, v0, v1);
            if DERIVS {
                for k in 0..3 {
                    store_interleaved(&mut dout[k], b, d0[k], d1[k]);
                }
            }
        }
    }
}

/// One level's parameters, broadcast, for the code that runs many positions at one level
/// (8 per register): the smoothness lattice's encode and the table-gradient scatter.
struct LevelConsts {
    scale: __m256,
    size: __m256i,
    size_m1: __m256i,
    /// Per-axis index multipliers: dense `1, res, res^2`, hashed `1, P1, P2`.
    mul: [__m256i; 3],
    dense: bool,
}

/// 8 positions at one level: fractions, their complements and the per-axis index terms.
struct Cells8 {
    fr: [__m256; 3],
    omf: [__m256; 3],
    term: [[__m256i; 2]; 3],
}

impl LevelConsts {
    /// # Safety
    /// AVX2 available.
    #[inline(always)]
    unsafe fn new(level: &LevelParams) -> Self {
        let (scale, size, dense, res) = level.parts();
        unsafe {
            let one_i = _mm256_set1_epi32(1);
            let res_v = _mm256_set1_epi32(res as i32);
            let mul = if dense {
                [one_i, res_v, _mm256_mullo_epi32(res_v, res_v)]
            } else {
                [one_i, _mm256_set1_epi32(crate::PRIMES[1] as i32), _mm256_set1_epi32(crate::PRIMES[2] as i32)]
            };
            Self {
                scale: _mm256_set1_ps(scale),
                size: _mm256_set1_epi32(size as i32),
                size_m1: _mm256_set1_epi32(size.wrapping_sub(1) as i32),
                mul,
                dense,
            }
        }
    }

    /// Cells of `xs[0..8]` (the forward's cell maths and FMA rounding, so the same corners).
    #[inline(always)]
    unsafe fn cells8(&self, xs: &[[f32; 3]]) -> Cells8 {
        unsafe {
            let (half, one) = (_mm256_set1_ps(0.5), _mm256_set1_ps(1.0));
            let mut fr = [_mm256_setzero_ps(); 3];
            let mut term = [[_mm256_setzero_si256(); 2]; 3];
            for k in 0..3 {
                let xk: [f32; 8] = std::array::from_fn(|l| xs[l][k]);
                let pos = _mm256_fmadd_ps(clamp01(_mm256_loadu_ps(xk.as_ptr())), self.scale, half);
                let f = _mm256_floor_ps(pos);
                fr[k] = _mm256_sub_ps(pos, f);
                term[k][0] = _mm256_mullo_epi32(_mm256_cvttps_epi32(f), self.mul[k]);
                term[k][1] = _mm256_add_epi32(term[k][0], self.mul[k]);
            }
            let omf = [0, 1, 2].map(|k| _mm256_sub_ps(one, fr[k]));
            Cells8 { fr, omf, term }
        }
    }

    /// Entry index within the level and trilinear weight of corner `c` of 8 cells.
    #[inline(always)]
    unsafe fn corner8(&self, cells: &Cells8, c: u32) -> (__m256i, __m256) {
        unsafe {
            let bit = |k: u32| ((c >> k) & 1) as usize;
            let (bx, by, bz) = (bit(0), bit(1), bit(2));
            let t = &cells.term;
            let e = if self.dense {
                let d = _mm256_add_epi32(t[0][bx], _mm256_add_epi32(t[1][by], t[2][bz]));
                dense_reduce(d, self.size, self.size_m1)
            } else {
                let h = _mm256_xor_si256(t[0][bx], _mm256_xor_si256(t[1][by], t[2][bz]));
                _mm256_and_si256(h, self.size_m1)
            };
            let f = [0, 1, 2].map(|k| if (c >> k) & 1 == 1 { cells.fr[k] } else { cells.omf[k] });
            (e, _mm256_mul_ps(f[0], _mm256_mul_ps(f[1], f[2])))
        }
    }
}

/// Features of one level (table slice `grid` of that level, entry pairs) at many positions, 8
/// per register; level-major so the table reads stay within one level's slice. Writes
/// `out[p][2 level..2 level + 2]`. Returns the number of positions done (a multiple of 8, 0 if
/// `grid` is shorter than the level); the caller finishes the rest.
///
/// # Safety
/// AVX2 and FMA available.
#[target_feature(enable = "avx2,fma")]
pub(crate) unsafe fn encode_level(
    _: crate::simd::Avx2Fma,
    level_params: &LevelParams,
    grid: &[f32],
    xs: &[[f32; 3]],
    level: usize,
    out: &mut [[f32; GRID_DIM]],
) -> usize {
    let size = level_params.parts().1;
    if size == 0 || grid.len() < 2 * size as usize || level >= LEVELS {
        return 0;
    }
    // SAFETY: AVX2/FMA per the contract; corner indices are < size (`corner8`), so 2 index + 1
    // < grid.len() (checked above).
    unsafe {
        let k = LevelConsts::new(level_params);
        let n = xs.len().min(out.len()) / 8 * 8;
        let mut j = 0;
        while j < n {
            let cells = k.cells8(&xs[j..j + 8]);
            let (mut v0, mut v1) = (_mm256_setzero_ps(), _mm256_setzero_ps());
            for c in 0..8u32 {
                let (e, w) = k.corner8(&cells, c);
                let (g0, g1) = gather_pairs(grid, _mm256_slli_epi32::<1>(e));
                v0 = _mm256_fmadd_ps(w, g0, v0);
                v1 = _mm256_fmadd_ps(w, g1, v1);
            }
            let (mut a0, mut a1) = ([0f32; 8], [0f32; 8]);
            _mm256_storeu_ps(a0.as_mut_ptr(), v0);
            _mm256_storeu_ps(a1.as_mut_ptr(), v1);
            for l in 0..8 {
                out[j + l][2 * level] = a0[l];
                out[j + l][2 * level + 1] = a1[l];
            }
            j += 8;
        }
        n
    }
}

/// One level's share of logged table gradients, 8 samples per register: `xs` positions, `gs`
/// dL/d(feature pair) at this level; `grad` is this level's slice of the table gradient.
/// Returns the number of samples done (a multiple of 8, 0 if `grad` is shorter than the level);
/// the caller finishes the rest.
///
/// # Safety
/// AVX2 and FMA available.
#[target_feature(enable = "avx2,fma")]
pub(crate) unsafe fn scatter_level(
    _: crate::simd::Avx2Fma,
    level_params: &LevelParams,
    xs: &[[f32; 3]],
    gs: &[[f32; 2]],
    grad: &mut [f32],
) -> usize {
    let size = level_params.parts().1;
    if size == 0 || grad.len() < 2 * size as usize {
        return 0;
    }
    // SAFETY: AVX2/FMA per the contract; corner indices are < size (`corner8`), so 2 index + 1
    // < grad.len() (checked above).
    unsafe {
        let k = LevelConsts::new(level_params);
        let n = xs.len().min(gs.len()) / 8 * 8;
        let len = grad.len();
        let out = grad.as_mut_ptr();
        let mut j = 0;
        while j < n {
            let cells = k.cells8(&xs[j..j + 8]);
            let g0: [f32; 8] = std::array::from_fn(|l| gs[j + l][0]);
            let g1: [f32; 8] = std::array::from_fn(|l| gs[j + l][1]);
            let (g0, g1) = (_mm256_loadu_ps(g0.as_ptr()), _mm256_loadu_ps(g1.as_ptr()));
            for c in 0..8u32 {
                let (e, w) = k.corner8(&cells, c);
                let (mut ei, mut a0, mut a1) = ([0u32; 8], [0f32; 8], [0f32; 8]);
                _mm256_storeu_si256(ei.as_mut_ptr() as *mut __m256i, e);
                _mm256_storeu_ps(a0.as_mut_ptr(), _mm256_mul_ps(w, g0));
                _mm256_storeu_ps(a1.as_mut_ptr(), _mm256_mul_ps(w, g1));
                for l in 0..8 {
                    debug_assert!(2 * (ei[l] as usize) + 1 < len, "entry {} outside the level", ei[l]);
                    let p = out.add(2 * ei[l] as usize);
                    *p += a0[l];
                    *p.add(1) += a1[l];
                }
            }
            j += 8;
        }
        n
    }
}
