//! The neural map of rodyn: a multi-resolution hash grid with tiny decoders predicting SDF and
//! colour, rendered by SDF volume rendering, with hand-written analytic backward passes.
//!
//! # Model (SPEC sections 1-3)
//! A world point `p` maps to `x = (p - min) / (max - min)` in the scene box. Its features are
//! the OneBlob encoding of `x` (16 quartic bins per axis, 48 values) and the hash-grid
//! features (16 levels x 2, trilinear, tiny-cuda-nn layout). The geometry decoder
//! `[OneBlob, grid] -> 32 (ReLU) -> 16` gives the SDF `s` (units of the truncation `tr`) and 15
//! geometry features `h`; the colour decoder `[OneBlob, h] -> 32 (ReLU) -> 3 (sigmoid)` the
//! colour. No biases.
//!
//! A ray's samples `z_i` (64 uniform + 21 around the measured depth) get weights
//! `w_i = sigmoid(s_i) sigmoid(-s_i)`, zeroed beyond the first sign change of `s` plus `tr`, and
//! normalised: colour `C = sum w_i c_i`, depth `D = sum w_i z_i`, variance
//! `V = sum w_i (z_i - D)^2`. Losses: see [`LossConfig`]; the smoothness regulariser (total
//! variation of the grid features on a random lattice): see [`smoothness`].
//!
//! # Gradients
//! The backward pass gives the gradient of the loss w.r.t. every table entry and decoder weight
//! and w.r.t. each camera pose as a left perturbation `exp(xi) * world_from_cam`,
//! `xi = [rho; phi]`: for a sample point `p` with loss gradient `g = dL/dp`,
//! `dL/drho += g`, `dL/dphi += p x g`.
//!
//! # Two implementations
//! [`reference::reference_pass`] is plain f64 code, checked against finite differences.
//! [`Engine`] is the fast path (fused per-ray kernels, f32, SIMD, rayon), checked against the
//! reference.

// Kernels index several same-length arrays in one loop; iterator zips would obscure the maths.
#![allow(clippy::needless_range_loop)]
// `!(x < limit)` is how a test lets NaN fail: a diverged render is an outlier, not a keeper.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod adam;
mod config;
mod encoding;
mod error;
mod fast;
mod field;
mod layout;
mod rays;
pub mod reference;
mod rng;
pub mod scenes;
mod simd;
pub mod smoothness;

pub use adam::{Adam, AdamGroup};
pub use config::{
    DepthLoss, FieldConfig, LossConfig, Mode, NoCrossing, RenderConfig, SceneBox, BINS, COL_IN, ENC_DIM, FEATURES,
    GEO_IN, GEO_OUT, GRID_DIM, HIDDEN, LEVELS,
};
pub use error::FieldError;
pub use fast::{simd_level, Engine, Kernel, PassStats, MAX_SAMPLES};
pub use field::{Field, ParamLayout};
pub use layout::{GridLayout, Level, PRIMES};
pub use rays::{Ray, RayBatch};
pub use rng::SplitMix64;
pub use smoothness::{Lattice, SmoothnessConfig};

/// The loss terms of a pass (already weighted and normalised).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LossBreakdown {
    /// Sum of the terms.
    pub total: f64,
    /// Colour term.
    pub rgb: f64,
    /// Depth term.
    pub depth: f64,
    /// Free-space term.
    pub free_space: f64,
    /// Middle SDF band term.
    pub sdf_middle: f64,
    /// Tail SDF band term.
    pub sdf_tail: f64,
}
