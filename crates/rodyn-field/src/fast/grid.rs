//! The hash grid in the fast path: level parameters as lane arrays (so the 16 levels run in
//! SIMD lanes), the portable encoding, and the table-gradient log applied level by level.
//!
//! # Invariants the SIMD code relies on
//! A [`LevelLanes`] is only built by [`LevelLanes::of`], which checks every level
//! (`GridLayout::check`): levels laid out one after another, `size >= 1`, ending at `entries`
//! of its field's table, and `2 entries` fits in an `i32` (the AVX2 code computes float
//! offsets in 32-bit lanes). A [`GridRef`] pairs
//! levels with a table slice and is only built by [`LevelLanes::view`], which checks that the
//! slice holds `2 * entries` values. Every entry index is then `< size` for ANY input: the
//! hashed index is masked with `size - 1`, the dense index is reduced with one conditional
//! subtraction and then clamped to `size - 1` (exact for every corner of a position in
//! [0, 1]^3, since a corner's coordinates reach at most `res` and `size >= res^3`, `res >= 2`:
//! `res^3 + res^2 + res < 2 size`); positions are clamped to [0, 1] with a NaN-proof clamp.

use super::Worker;
use crate::config::{GRID_DIM, LEVELS};

// The AVX2 code runs the levels 8 per register and the features 2 per level.
const _: () = assert!(LEVELS.is_multiple_of(8) && GRID_DIM == 2 * LEVELS);
use crate::field::Field;
use crate::simd::{Isa, IsaChoice};
use crate::FieldError;
use rayon::prelude::*;

/// `v` clamped to [0, 1]; NaN goes to 0 (`f32::clamp` would pass NaN through).
#[inline(always)]
#[allow(clippy::manual_clamp)] // `clamp` is the NaN-passing form this replaces.
pub(crate) fn clamp01(v: f32) -> f32 {
    v.max(0.0).min(1.0)
}

/// One level's parameters. Only [`LevelLanes::level`] makes one (from validated levels), so
/// `size >= 1` holds: the AVX2 code's `size - 1` mask relies on it.
#[derive(Clone, Copy, Debug)]
pub(crate) struct LevelParams {
    scale: f32,
    /// Entries in the level (>= 1).
    size: u32,
    dense: bool,
    res: u32,
}

impl LevelParams {
    /// `(scale, size, dense, resolution)`.
    #[inline(always)]
    pub(crate) fn parts(&self) -> (f32, u32, bool, u32) {
        (self.scale, self.size, self.dense, self.res)
    }
}

/// Level parameters as arrays over levels (struct of arrays), so the encoding's arithmetic
/// vectorises across levels (two AVX registers of 8 lanes) instead of running per corner.
/// Fields are private: see the module's invariants.
#[derive(Clone, Debug)]
pub(crate) struct LevelLanes {
    scale: [f32; LEVELS],
    size: [u32; LEVELS],
    /// `u32::MAX` where the level is dense, 0 where hashed.
    dense: [u32; LEVELS],
    res: [u32; LEVELS],
    offset: [u32; LEVELS],
    /// Entries of the whole table.
    entries: usize,
}

/// Borrowed lane arrays of a [`LevelLanes`] (scale, size, dense mask, resolution, offset).
#[cfg(target_arch = "x86_64")]
pub(crate) struct LaneArrays<'a> {
    pub(crate) scale: &'a [f32; LEVELS],
    pub(crate) size: &'a [u32; LEVELS],
    pub(crate) dense: &'a [u32; LEVELS],
    pub(crate) res: &'a [u32; LEVELS],
    pub(crate) offset: &'a [u32; LEVELS],
}

/// Validated levels with the table they describe (see the module's invariants).
#[derive(Clone, Copy)]
pub(crate) struct GridRef<'a> {
    lanes: &'a LevelLanes,
    table: &'a [f32],
}

impl LevelLanes {
    /// The levels of `field`, after checking the invariants the SIMD code needs.
    pub(crate) fn of(field: &Field) -> Result<Self, FieldError> {
        // Every constructor of `Field` ran this check already; it is cheap, so it is not
        // assumed here.
        let grid = field.grid();
        grid.check(1usize << field.config().log2_table_size)?;
        let mut lanes = Self {
            scale: [0.0; LEVELS],
            size: [0; LEVELS],
            dense: [0; LEVELS],
            res: [0; LEVELS],
            offset: [0; LEVELS],
            entries: grid.entries,
        };
        for (l, lv) in grid.levels.iter().enumerate() {
            lanes.scale[l] = lv.scale as f32;
            lanes.size[l] = lv.size as u32;
            lanes.dense[l] = if lv.dense { u32::MAX } else { 0 };
            lanes.res[l] = lv.resolution;
            lanes.offset[l] = lv.offset as u32;
        }
        Ok(lanes)
    }

    /// The levels over `table` (entry pairs of every level), if it is the table they describe.
    pub(crate) fn view<'a>(&'a self, table: &'a [f32]) -> Option<GridRef<'a>> {
        (table.len() == 2 * self.entries).then_some(GridRef { lanes: self, table })
    }

    /// Level `l`.
    #[inline(always)]
    pub(crate) fn level(&self, l: usize) -> LevelParams {
        LevelParams { scale: self.scale[l], size: self.size[l], dense: self.dense[l] != 0, res: self.res[l] }
    }

    /// First entry and entry count of level `l`.
    #[inline(always)]
    pub(crate) fn span(&self, l: usize) -> (usize, usize) {
        (self.offset[l] as usize, self.size[l] as usize)
    }

    /// The raw lane arrays, for the AVX2 code.
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    pub(crate) fn arrays(&self) -> LaneArrays<'_> {
        LaneArrays { scale: &self.scale, size: &self.size, dense: &self.dense, res: &self.res, offset: &self.offset }
    }
}

impl<'a> GridRef<'a> {
    /// The levels.
    #[inline(always)]
    pub(crate) fn lanes(&self) -> &'a LevelLanes {
        self.lanes
    }

    /// The table (entry pairs of every level; `2 * entries` values).
    #[inline(always)]
    pub(crate) fn table(&self) -> &'a [f32] {
        self.table
    }

    /// Features of every level at `x` and their derivatives w.r.t. `x`: the portable code,
    /// vectorised across levels.
    #[inline(always)]
    pub(crate) fn encode_portable<I: Isa>(
        &self,
        x: &[f32; 3],
        out: &mut [f32; crate::GRID_DIM],
        dout: &mut [[f32; crate::GRID_DIM]; 3],
    ) {
        self.encode_portable_impl::<I, true>(x, out, dout)
    }

    /// [`GridRef::encode_portable`] without the derivatives.
    #[inline(always)]
    pub(crate) fn encode_portable_values<I: Isa>(&self, x: &[f32; 3], out: &mut [f32; crate::GRID_DIM]) {
        let mut unused = [[0.0f32; crate::GRID_DIM]; 3];
        self.encode_portable_impl::<I, false>(x, out, &mut unused)
    }

    #[inline(always)]
    fn encode_portable_impl<I: Isa, const DERIVS: bool>(
        &self,
        x: &[f32; 3],
        out: &mut [f32; crate::GRID_DIM],
        dout: &mut [[f32; crate::GRID_DIM]; 3],
    ) {
        let lv = self.lanes;
        let grid = self.table;
        let x = x.map(clamp01);
        let cells = cells::<I>(lv, &x);
        let (mut v0, mut v1) = ([0.0f32; LEVELS], [0.0f32; LEVELS]);
        let (mut d0, mut d1) = ([[0.0f32; LEVELS]; 3], [[0.0f32; LEVELS]; 3]);
        for c in 0..8u32 {
            let e = entries(lv, &cells, c);
            let (mut g0, mut g1) = ([0.0f32; LEVELS], [0.0f32; LEVELS]);
            for l in 0..LEVELS {
                let i = 2 * e[l] as usize;
                g0[l] = grid[i];
                g1[l] = grid[i + 1];
            }
            let (w, dw) = weights(lv, &cells, c);
            for l in 0..LEVELS {
                v0[l] = I::madd(w[l], g0[l], v0[l]);
                v1[l] = I::madd(w[l], g1[l], v1[l]);
            }
            if DERIVS {
                for k in 0..3 {
                    for l in 0..LEVELS {
                        d0[k][l] = I::madd(dw[k][l], g0[l], d0[k][l]);
                        d1[k][l] = I::madd(dw[k][l], g1[l], d1[k][l]);
                    }
                }
            }
        }
        for l in 0..LEVELS {
            out[2 * l] = v0[l];
            out[2 * l + 1] = v1[l];
            if DERIVS {
                for k in 0..3 {
                    dout[k][2 * l] = d0[k][l];
                    dout[k][2 * l + 1] = d1[k][l];
                }
            }
        }
    }

    /// Features of level `l` at every position `xs` into `out[p][2l..2l + 2]` (level-major:
    /// the table reads stay within one level's slice).
    #[inline(always)]
    pub(crate) fn encode_level<I: Isa>(self, isa: I, xs: &[[f32; 3]], l: usize, out: &mut [[f32; crate::GRID_DIM]]) {
        let (offset, size) = self.lanes.span(l);
        let k = self.lanes.level(l);
        let grid = &self.table[2 * offset..2 * (offset + size)];
        let done = isa.encode_level_bulk(&k, grid, xs, l, out);
        for (x, o) in xs[done..].iter().zip(&mut out[done..]) {
            let (mut v0, mut v1) = (0.0f32, 0.0f32);
            for (e, w) in level_corners::<I>(&k, x) {
                v0 = I::madd(w, grid[2 * e], v0);
                v1 = I::madd(w, grid[2 * e + 1], v1);
            }
            o[2 * l] = v0;
            o[2 * l + 1] = v1;
        }
    }
}

/// Integer cell corners and fractions of a position at every level.
struct Cells {
    p0: [[u32; LEVELS]; 3],
    fr: [[f32; LEVELS]; 3],
}

#[inline(always)]
fn cells<I: Isa>(lv: &LevelLanes, x: &[f32; 3]) -> Cells {
    let mut c = Cells { p0: [[0; LEVELS]; 3], fr: [[0.0; LEVELS]; 3] };
    for k in 0..3 {
        for l in 0..LEVELS {
            let pos = I::madd(x[k], lv.scale[l], 0.5);
            let f = pos.floor();
            // Through i32: AVX2 converts f32 to i32 in one instruction, not to u32 (f >= 0).
            c.p0[k][l] = f as i32 as u32;
            c.fr[k][l] = pos - f;
        }
    }
    c
}

/// Table entries (pairs of features) of corner `corner` (bit k = +1 along axis k) at every
/// level; the index maths of `GridLayout` (dense or xor-prime hash), branch-free.
#[inline(always)]
fn entries(lv: &LevelLanes, cells: &Cells, corner: u32) -> [u32; LEVELS] {
    let b = [corner & 1, (corner >> 1) & 1, (corner >> 2) & 1];
    let mut out = [0u32; LEVELS];
    for l in 0..LEVELS {
        let c =
            [cells.p0[0][l].wrapping_add(b[0]), cells.p0[1][l].wrapping_add(b[1]), cells.p0[2][l].wrapping_add(b[2])];
        out[l] = lv.offset[l] + entry_index(c, lv.size[l], lv.res[l], lv.dense[l]);
    }
    out
}

/// Trilinear weight of `corner` at every level and its spatial derivatives.
#[inline(always)]
fn weights(lv: &LevelLanes, cells: &Cells, corner: u32) -> ([f32; LEVELS], [[f32; LEVELS]; 3]) {
    let mut w = [0.0f32; LEVELS];
    let mut dw = [[0.0f32; LEVELS]; 3];
    for l in 0..LEVELS {
        let mut f = [0.0f32; 3];
        let mut sg = [0.0f32; 3];
        for k in 0..3 {
            let up = (corner >> k) & 1 == 1;
            f[k] = if up { cells.fr[k][l] } else { 1.0 - cells.fr[k][l] };
            sg[k] = if up { lv.scale[l] } else { -lv.scale[l] };
        }
        w[l] = f[0] * f[1] * f[2];
        dw[0][l] = sg[0] * f[1] * f[2];
        dw[1][l] = f[0] * sg[1] * f[2];
        dw[2][l] = f[0] * f[1] * sg[2];
    }
    (w, dw)
}

/// Entry index within a level of grid corner `c`: dense `x + res (y + res z)` (wrapping; one
/// conditional subtraction is `% size` for the corners of positions in [0, 1]^3, and the clamp
/// to `size - 1` keeps any other input in bounds) where `dense_mask` is all ones, else the
/// xor-prime hash `(x ^ y P1 ^ z P2) & (size - 1)`; branch-free, so the 16-level loop
/// vectorises. Always `< size` for `size >= 1`.
#[inline(always)]
pub(crate) fn entry_index(c: [u32; 3], size: u32, res: u32, dense_mask: u32) -> u32 {
    let [x, y, z] = c;
    let d = x.wrapping_add(res.wrapping_mul(y.wrapping_add(res.wrapping_mul(z))));
    let d = if d >= size { d.wrapping_sub(size) } else { d };
    let d = d.min(size.wrapping_sub(1));
    let h = (x ^ y.wrapping_mul(crate::PRIMES[1]) ^ z.wrapping_mul(crate::PRIMES[2])) & size.wrapping_sub(1);
    (d & dense_mask) | (h & !dense_mask)
}

/// The 8 corners of normalised position `x` at level `k`: entry index within the level and
/// trilinear weight (the forward's cell maths and FMA choice, so the same corners). The scalar
/// per-level code: the portable path, and the bulk paths' last few positions.
#[inline(always)]
pub(crate) fn level_corners<I: Isa>(k: &LevelParams, x: &[f32; 3]) -> [(usize, f32); 8] {
    let (scale, size, dense, res) = k.parts();
    let mut p0 = [0u32; 3];
    let mut fr = [0.0f32; 3];
    for a in 0..3 {
        let pos = I::madd(clamp01(x[a]), scale, 0.5);
        let f = pos.floor();
        p0[a] = f as i32 as u32;
        fr[a] = pos - f;
    }
    let dense = if dense { u32::MAX } else { 0 };
    std::array::from_fn(|c| {
        let b = [c as u32 & 1, (c as u32 >> 1) & 1, (c as u32 >> 2) & 1];
        let corner = [p0[0].wrapping_add(b[0]), p0[1].wrapping_add(b[1]), p0[2].wrapping_add(b[2])];
        let e = entry_index(corner, size, res, dense);
        let f = |a: usize| if b[a] == 1 { fr[a] } else { 1.0 - fr[a] };
        (e as usize, f(0) * (f(1) * f(2)))
    })
}

/// The table-gradient work of a Map pass, deferred: per sample its normalised position and
/// dL/d(features) by level. After the rays, each level's contributions are added to that
/// level's slice of the gradient, one level at a time (workers take whole levels): the
/// read-modify-writes then stay inside one level's table (512 KB, cache-resident) instead of
/// roaming a per-worker copy of the whole 7 MB table, and no per-worker table buffers are
/// zeroed and merged.
#[derive(Default)]
pub(crate) struct ScatterLog {
    pub(crate) x: Vec<[f32; 3]>,
    /// Per level (so a level's pass reads only its own 8 bytes per sample).
    pub(crate) g: [Vec<[f32; 2]>; LEVELS],
}

impl ScatterLog {
    #[inline(always)]
    pub(crate) fn push(&mut self, x: [f32; 3], dgrid: &[f32; crate::GRID_DIM]) {
        self.x.push(x);
        for (l, g) in self.g.iter_mut().enumerate() {
            g.push([dgrid[2 * l], dgrid[2 * l + 1]]);
        }
    }

    pub(crate) fn clear(&mut self) {
        self.x.clear();
        self.g.iter_mut().for_each(Vec::clear);
    }
}

/// Adds every worker's logged table gradient to `table` (the table part of a gradient: the
/// layout's `2 * entries` values), one level per task, workers in a fixed order
/// (deterministic).
pub(crate) fn apply_logs(isa: IsaChoice, lanes: &LevelLanes, workers: &[Worker], table: &mut [f32]) {
    debug_assert_eq!(table.len(), 2 * lanes.entries);
    // Level slices (levels are laid out one after another, checked by `LevelLanes::of`); a
    // fixed array, no allocation.
    let mut slices: [Option<&mut [f32]>; LEVELS] = Default::default();
    let mut rest = table;
    let mut at = 0;
    for (l, slot) in slices.iter_mut().enumerate() {
        let (offset, size) = lanes.span(l);
        let Some(skip) = (2 * offset).checked_sub(at) else { continue };
        if rest.len() < skip + 2 * size {
            continue;
        }
        let (_, tail) = rest.split_at_mut(skip);
        let (mine, tail) = tail.split_at_mut(2 * size);
        *slot = Some(mine);
        rest = tail;
        at = 2 * (offset + size);
    }
    slices.into_par_iter().enumerate().for_each(|(l, slice)| {
        if let Some(slice) = slice {
            let k = lanes.level(l);
            for wk in workers {
                let (xs, gs) = (&wk.log.x[..], &wk.log.g[l][..]);
                match isa {
                    IsaChoice::Plain => scatter_level(crate::simd::Plain, &k, xs, gs, slice),
                    #[cfg(target_arch = "aarch64")]
                    IsaChoice::Neon => scatter_level(crate::simd::Neon, &k, xs, gs, slice),
                    // SAFETY: the token proves AVX2 and FMA were detected.
                    #[cfg(target_arch = "x86_64")]
                    IsaChoice::Avx2(t) => unsafe { scatter_level_avx2(t, &k, xs, gs, slice) },
                }
            }
        }
    });
}

/// [`scatter_level`] compiled with AVX2 and FMA.
///
/// # Safety
/// None beyond holding the token (which proves the CPU features).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn scatter_level_avx2(
    isa: crate::simd::Avx2Fma,
    k: &LevelParams,
    xs: &[[f32; 3]],
    gs: &[[f32; 2]],
    grad: &mut [f32],
) {
    scatter_level(isa, k, xs, gs, grad)
}

/// Adds level `k`'s logged contributions to `grad` (that level's slice of the table gradient):
/// the corners of each logged position (the forward's cell maths, same FMA choice, so the same
/// corners) and their trilinear shares of the logged gradient.
#[inline(always)]
fn scatter_level<I: Isa>(isa: I, k: &LevelParams, xs: &[[f32; 3]], gs: &[[f32; 2]], grad: &mut [f32]) {
    let done = isa.scatter_level_bulk(k, xs, gs, grad);
    for (x, &[g0, g1]) in xs[done..].iter().zip(&gs[done..]) {
        for (e, w) in level_corners::<I>(k, x) {
            grad[2 * e] = I::madd(w, g0, grad[2 * e]);
            grad[2 * e + 1] = I::madd(w, g1, grad[2 * e + 1]);
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::config::{FieldConfig, SceneBox, GRID_DIM};
    use crate::simd::Plain;

    fn field() -> Field {
        let cfg = FieldConfig { log2_table_size: 12, finest_voxel_m: 0.01, seed: 3, ..Default::default() };
        let mut f = Field::new(cfg, SceneBox { min: [-1.0; 3], max: [1.0; 3] }).unwrap();
        for (i, p) in f.params_mut().iter_mut().enumerate() {
            *p = ((i * 7919) % 1000) as f32 * 1e-3 - 0.5;
        }
        f
    }

    /// A test that needs AVX2 says so on the real stderr (libtest captures `eprintln!`).
    #[allow(dead_code)]
    fn skipped(name: &str) {
        use std::io::Write;
        let _ = writeln!(std::io::stderr(), "SKIPPED: {name}: this CPU has no AVX2+FMA (the portable twin ran)");
    }

    /// Positions no safe caller should produce, which must still index inside the table.
    const WILD: [f32; 7] = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 1e30, -1e30, 1.0 + 1e-7, -0.0];

    fn encode_all<I: Isa>(isa: I, grid: &GridRef, x: &[f32; 3]) -> ([f32; GRID_DIM], [[f32; GRID_DIM]; 3]) {
        let (mut out, mut dout) = ([0.0; GRID_DIM], [[0.0; GRID_DIM]; 3]);
        isa.encode_grid(grid, x, &mut out, &mut dout);
        (out, dout)
    }

    /// Every variant, at wild positions: finite features equal to those at the clamped position
    /// (NaN clamps to a face), bulk and per-level encodes and the scatter in bounds.
    fn wild_positions_stay_in_bounds<I: Isa>(isa: I) {
        let f = field();
        let lanes = LevelLanes::of(&f).unwrap();
        let grid = lanes.view(&f.params()[f.layout().grid.clone()]).unwrap();
        let mut xs = Vec::new();
        for &a in &WILD {
            for &b in &[0.3f32, f32::NAN, 2.0] {
                xs.push([a, b, 0.7]);
                xs.push([b, 0.5, a]);
            }
        }
        for x in &xs {
            let (out, _) = encode_all(isa, &grid, x);
            assert!(out.iter().all(|v| v.is_finite()), "{x:?}");
            let clamped = x.map(clamp01);
            let (same, _) = encode_all(isa, &grid, &clamped);
            assert_eq!(out, same, "{x:?}");
        }
        let mut out = vec![[0.0f32; GRID_DIM]; xs.len()];
        for l in 0..LEVELS {
            grid.encode_level(isa, &xs, l, &mut out);
        }
        assert!(out.iter().flatten().all(|v| v.is_finite()));
        let mut log = ScatterLog::default();
        for x in &xs {
            log.push(*x, &[1.0; GRID_DIM]);
        }
        for l in 0..LEVELS {
            let (offset, size) = lanes.span(l);
            let mut slice = vec![0.0f32; 2 * size];
            scatter_level(isa, &lanes.level(l), &log.x, &log.g[l], &mut slice);
            // Each logged position spreads a total weight of 1 per feature over its corners.
            let total: f32 = slice.iter().sum();
            assert!((total - 2.0 * xs.len() as f32).abs() < 1e-3 * total, "level {l} (offset {offset}): {total}");
        }
    }

    #[test]
    fn wild_positions_stay_in_bounds_portable() {
        wild_positions_stay_in_bounds(Plain);
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn wild_positions_stay_in_bounds_avx2() {
        match crate::simd::Avx2Fma::detect() {
            Some(t) => wild_positions_stay_in_bounds(t),
            None => skipped("wild_positions_stay_in_bounds_avx2"),
        }
    }

    #[test]
    fn dense_index_is_below_size_for_any_corner() {
        for (size, res) in [(4096u32, 16u32), (9264, 21), (39304, 34)] {
            for c in [[0, 0, 0], [res, res, res], [u32::MAX, 7, 3], [1 << 31, 1 << 31, 1 << 31], [res + 5, 0, res]] {
                assert!(entry_index(c, size, res, u32::MAX) < size, "{c:?}");
                assert!(entry_index(c, 1 << 12, res, 0) < 1 << 12, "{c:?}");
            }
            // Exact for the corners a position in [0, 1]^3 reaches (coordinates <= res).
            let d = res + res * (res + res * res);
            assert_eq!(entry_index([res, res, res], size, res, u32::MAX), d - size);
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn misaligned_table_views_read_the_same_values() {
        // The AVX2 gathers load two f32 at a time with unaligned loads: a table starting 4 bytes
        // past an 8-byte boundary gives the same features as an aligned copy. (x86 hardware
        // tolerates the misalignment either way: this checks the values, not the absence of the
        // alignment requirement the old `_mm_load_sd` on an f32 pointer had in Rust's rules.)
        let Some(t) = crate::simd::Avx2Fma::detect() else {
            return skipped("misaligned_table_views_read_the_same_values");
        };
        let f = field();
        let lanes = LevelLanes::of(&f).unwrap();
        let table = &f.params()[f.layout().grid.clone()];
        let mut shifted = vec![0.0f32; table.len() + 1];
        shifted[1..].copy_from_slice(table);
        let a = lanes.view(table).unwrap();
        let b = lanes.view(&shifted[1..]).unwrap();
        assert_ne!(table.as_ptr() as usize % 8, shifted[1..].as_ptr() as usize % 8);
        for x in [[0.1f32, 0.2, 0.3], [0.9, 0.05, 0.5], [1.0, 1.0, 0.0]] {
            assert_eq!(encode_all(t, &a, &x), encode_all(t, &b, &x));
        }
    }

    #[test]
    fn tampered_layouts_are_rejected() {
        let f = field();
        let table = 1usize << f.config().log2_table_size;
        f.grid().check(table).unwrap();
        let mut g = f.grid().clone();
        assert!(g.levels[0].dense);
        g.levels[0].scale *= 4.0;
        g.levels[0].resolution *= 4;
        assert!(g.check(table).unwrap_err().to_string().contains("level 0"));
        let mut g = f.grid().clone();
        g.levels[15].size += 8;
        assert!(g.check(table).is_err());
        let mut g = f.grid().clone();
        g.levels[0].offset = 8;
        assert!(g.check(table).is_err());
        let mut g = f.grid().clone();
        g.levels[7].scale = f64::NAN;
        assert!(g.check(table).is_err());
    }
}
