//! Instruction-set variants of the kernels, chosen at run time and held by the type system.
//!
//! Every kernel is generic over an [`Isa`]: a zero-sized type that says whether multiply-adds
//! are fused and how the hash grid is encoded and scattered. [`Avx2Fma`] can only be obtained
//! from [`Avx2Fma::detect`], i.e. after the CPU was found to support AVX2 and FMA, so a kernel
//! holding one may call the AVX2 intrinsics: the proof travels with the value, not with a
//! string compare or a `bool` that could be set by mistake.
//!
//! - [`Plain`]: portable code, separate multiply and add (autovectorised for the baseline
//!   target). What [`crate::Kernel::Portable`] runs on every architecture.
//! - [`Neon`] (aarch64): the same code with fused multiply-adds (NEON is part of the aarch64
//!   baseline, so `mul_add` is one instruction there).
//! - [`Avx2Fma`] (x86-64): fused multiply-adds and the AVX2 grid code of `grid_avx2`.

use crate::fast::grid::{GridRef, LevelParams};

/// An instruction-set variant of the kernels (see the module docs).
pub(crate) trait Isa: Copy + Send + Sync {
    /// Multiply-adds are fused (one rounding).
    const FMA: bool;

    /// `a * b + c`, fused where [`Isa::FMA`].
    #[inline(always)]
    fn madd(a: f32, b: f32, c: f32) -> f32 {
        if Self::FMA {
            a.mul_add(b, c)
        } else {
            a * b + c
        }
    }

    /// Grid features of every level at normalised `x` and their derivatives; `x` may be any
    /// float (it is clamped to [0, 1] here).
    #[inline(always)]
    fn encode_grid(
        self,
        grid: &GridRef,
        x: &[f32; 3],
        out: &mut [f32; crate::GRID_DIM],
        dout: &mut [[f32; crate::GRID_DIM]; 3],
    ) {
        grid.encode_portable::<Self>(x, out, dout)
    }

    /// Grid features at `x` without their derivatives (`dout` of [`Isa::encode_grid`] is not
    /// computed): the forward-only passes.
    #[inline(always)]
    fn encode_grid_values(self, grid: &GridRef, x: &[f32; 3], out: &mut [f32; crate::GRID_DIM]) {
        grid.encode_portable_values::<Self>(x, out)
    }

    /// Features of level `level` at the first positions of `xs` into `out[p][2 level..]`, as
    /// many as this variant does in bulk; returns how many (the caller does the rest).
    #[inline(always)]
    fn encode_level_bulk(
        self,
        _k: &LevelParams,
        _grid: &[f32],
        _xs: &[[f32; 3]],
        _level: usize,
        _out: &mut [[f32; crate::GRID_DIM]],
    ) -> usize {
        0
    }

    /// Adds the first logged table gradients of one level to `grad` (that level's slice), as
    /// many as this variant does in bulk; returns how many.
    #[inline(always)]
    fn scatter_level_bulk(self, _k: &LevelParams, _xs: &[[f32; 3]], _gs: &[[f32; 2]], _grad: &mut [f32]) -> usize {
        0
    }
}

/// Portable, unfused.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Plain;

impl Isa for Plain {
    const FMA: bool = false;
}

/// aarch64: portable code with fused multiply-adds (NEON baseline).
#[cfg(target_arch = "aarch64")]
#[derive(Clone, Copy, Debug)]
pub(crate) struct Neon;

#[cfg(target_arch = "aarch64")]
impl Isa for Neon {
    const FMA: bool = true;
}

#[cfg(target_arch = "x86_64")]
pub(crate) use rodyn_geom::cpu::Avx2Fma;

#[cfg(target_arch = "x86_64")]
impl Isa for Avx2Fma {
    const FMA: bool = true;

    #[inline(always)]
    fn encode_grid(
        self,
        grid: &GridRef,
        x: &[f32; 3],
        out: &mut [f32; crate::GRID_DIM],
        dout: &mut [[f32; crate::GRID_DIM]; 3],
    ) {
        // SAFETY: `self` exists only after AVX2 and FMA were detected. `GridRef` holds levels
        // whose entries lie inside its table (checked when it was built), and the encoding
        // clamps `x` and every dense index itself, so any float input stays in bounds.
        unsafe { crate::fast::grid_avx2::encode(self, grid, x, out, dout) }
    }

    #[inline(always)]
    fn encode_grid_values(self, grid: &GridRef, x: &[f32; 3], out: &mut [f32; crate::GRID_DIM]) {
        // SAFETY: as `encode_grid`.
        unsafe { crate::fast::grid_avx2::encode_values(self, grid, x, out) }
    }

    #[inline(always)]
    fn encode_level_bulk(
        self,
        k: &LevelParams,
        grid: &[f32],
        xs: &[[f32; 3]],
        level: usize,
        out: &mut [[f32; crate::GRID_DIM]],
    ) -> usize {
        // SAFETY: AVX2 and FMA detected (`self`); `encode_level` checks `grid` against `k`'s
        // level size and clamps positions and indices itself.
        unsafe { crate::fast::grid_avx2::encode_level(self, k, grid, xs, level, out) }
    }

    #[inline(always)]
    fn scatter_level_bulk(self, k: &LevelParams, xs: &[[f32; 3]], gs: &[[f32; 2]], grad: &mut [f32]) -> usize {
        // SAFETY: AVX2 and FMA detected (`self`); `scatter_level` checks `grad` against `k`'s
        // level size and clamps positions and indices itself.
        unsafe { crate::fast::grid_avx2::scatter_level(self, k, xs, gs, grad) }
    }
}

/// The variant an engine runs, resolved once (see [`crate::Kernel`]).
#[derive(Clone, Copy, Debug)]
pub(crate) enum IsaChoice {
    Plain,
    #[cfg(target_arch = "aarch64")]
    Neon,
    #[cfg(target_arch = "x86_64")]
    Avx2(Avx2Fma),
}

impl IsaChoice {
    /// The fastest variant this CPU runs.
    pub(crate) fn best() -> Self {
        #[cfg(target_arch = "x86_64")]
        if let Some(t) = Avx2Fma::detect() {
            return Self::Avx2(t);
        }
        #[cfg(target_arch = "aarch64")]
        return Self::Neon;
        #[allow(unreachable_code)]
        Self::Plain
    }

    /// Its name, for reports.
    pub(crate) fn name(self) -> &'static str {
        match self {
            Self::Plain => "portable",
            #[cfg(target_arch = "aarch64")]
            Self::Neon => "neon",
            #[cfg(target_arch = "x86_64")]
            Self::Avx2(_) => "avx2+fma",
        }
    }
}
