//! Smoothness regulariser (SPEC section 3, mapping only): total variation of the grid features
//! on a random lattice,
//!
//! `L_smooth = weight / (n + 1)^3 * sum_axes sum_{p, p + e_axis in lattice} |F(p + e_axis) - F(p)|^2`,
//!
//! with `F` the 32 concatenated hash-grid features (no decoder) at a lattice of `n^3` points
//! spaced `spacing_m` apart, placed at a random offset inside the map box (Co-SLAM's
//! `smoothness`: its lattice has `sample_points - 1 = 63` points per axis and the sum is
//! divided by `sample_points^3 = 64^3`, hence `(n + 1)^3`). The fast pass is [`crate::Engine::smoothness`];
//! [`smoothness_reference`] is its f64 twin, checked against finite differences.

use crate::config::{FEATURES, GRID_DIM};
use crate::field::Field;
use crate::rng::SplitMix64;
use crate::FieldError;

/// Settings of the smoothness term.
#[derive(Clone, Debug, PartialEq)]
pub struct SmoothnessConfig {
    /// Weight (TUM: 1e-4); 0 turns the term off.
    pub weight: f64,
    /// Lattice points per axis (63, SPEC).
    pub points_per_axis: usize,
    /// Lattice spacing, metres (0.04).
    pub spacing_m: f64,
    /// Distance kept from the box faces when placing the lattice, metres (0: the released
    /// code's configs).
    pub margin_m: f64,
}

impl Default for SmoothnessConfig {
    fn default() -> Self {
        Self { weight: 1e-4, points_per_axis: 63, spacing_m: 0.04, margin_m: 0.0 }
    }
}

impl SmoothnessConfig {
    /// Checks the values; the error names the field.
    pub fn validate(&self) -> Result<(), FieldError> {
        let bad = |field, message: String| Err(FieldError::Config { field, message });
        if !(self.weight.is_finite() && self.weight >= 0.0) {
            return bad("smoothness.weight", format!("{} must be >= 0", self.weight));
        }
        if !(2..=1024).contains(&self.points_per_axis) {
            return bad("smoothness.points_per_axis", format!("{} must be in 2..=1024", self.points_per_axis));
        }
        if !(self.spacing_m.is_finite() && self.spacing_m > 0.0) {
            return bad("smoothness.spacing_m", format!("{} must be positive", self.spacing_m));
        }
        if !(self.margin_m.is_finite() && self.margin_m >= 0.0) {
            return bad("smoothness.margin_m", format!("{} must be >= 0", self.margin_m));
        }
        Ok(())
    }
}

/// A lattice of `n^3` points `origin_m + spacing_m * (i, j, k)`, world frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Lattice {
    /// First point, metres.
    pub origin_m: [f64; 3],
    /// Spacing, metres.
    pub spacing_m: f64,
    /// Points per axis.
    pub n: usize,
}

impl Lattice {
    /// Checks that the lattice has at least 2 points per axis, a positive spacing and a finite
    /// origin; the error names the lattice.
    pub fn validate(&self) -> Result<(), FieldError> {
        if self.n < 2 || self.n > 4096 || !(self.spacing_m.is_finite() && self.spacing_m > 0.0) {
            return Err(FieldError::Config {
                field: "smoothness lattice",
                message: format!(
                    "{} points spaced {} m: need 2..=4096 points and a positive spacing",
                    self.n, self.spacing_m
                ),
            });
        }
        if !self.origin_m.iter().all(|v| v.is_finite()) {
            return Err(FieldError::Config {
                field: "smoothness lattice",
                message: format!("origin {:?} is not finite", self.origin_m),
            });
        }
        Ok(())
    }

    /// A lattice at a random place in the field's box (kept `margin_m` from its faces where it
    /// fits; a lattice larger than the box starts at the margin and its outer points are
    /// clamped to the box, as every point is).
    pub fn random(field: &Field, cfg: &SmoothnessConfig, seed: u64) -> Result<Self, FieldError> {
        cfg.validate()?;
        let mut rng = SplitMix64::new(seed, 0x5300_7400);
        let b = field.bound();
        // As the code: an offset in the room left by `n` spacings, plus one random sub-spacing
        // shift of the whole lattice.
        let extent = cfg.points_per_axis as f64 * cfg.spacing_m;
        let origin_m = [0, 1, 2].map(|k| {
            let room = (b.max[k] - b.min[k] - extent - 2.0 * cfg.margin_m).max(0.0);
            b.min[k] + cfg.margin_m + rng.uniform() * room
        });
        let shift = [rng.uniform(), rng.uniform(), rng.uniform()];
        let origin_m = [0, 1, 2].map(|k| origin_m[k] + shift[k] * cfg.spacing_m);
        Ok(Self { origin_m, spacing_m: cfg.spacing_m, n: cfg.points_per_axis })
    }

    /// World position of lattice point `(i, j, k)`.
    pub fn point(&self, i: usize, j: usize, k: usize) -> [f64; 3] {
        [
            self.origin_m[0] + i as f64 * self.spacing_m,
            self.origin_m[1] + j as f64 * self.spacing_m,
            self.origin_m[2] + k as f64 * self.spacing_m,
        ]
    }
}

/// Grid features (f64) at world point `p` with parameters `params`.
fn features(field: &Field, params: &[f64], p: [f64; 3]) -> [f64; GRID_DIM] {
    let b = field.bound();
    let x = [0, 1, 2].map(|k| ((p[k] - b.min[k]) / (b.max[k] - b.min[k])).clamp(0.0, 1.0));
    let g = &params[field.layout().grid.clone()];
    let mut out = [0.0; GRID_DIM];
    for (l, level) in field.grid().levels.iter().enumerate() {
        for (e, w) in corners(level, &x) {
            for f in 0..FEATURES {
                out[l * FEATURES + f] += w * g[e * FEATURES + f];
            }
        }
    }
    out
}

/// The 8 trilinear corners (entry, weight) of normalised `x` at `level`.
fn corners(level: &crate::Level, x: &[f64; 3]) -> Vec<(usize, f64)> {
    let pos = x.map(|v| v * level.scale + 0.5);
    (0..8)
        .map(|corner| {
            let bit = |k: usize| (corner >> k) & 1 == 1;
            let c = [0, 1, 2].map(|k| pos[k].floor() as u32 + bit(k) as u32);
            let w: f64 = (0..3)
                .map(|k| {
                    let f = pos[k] - pos[k].floor();
                    if bit(k) {
                        f
                    } else {
                        1.0 - f
                    }
                })
                .product();
            (level.offset + level.index(c), w)
        })
        .collect()
}

/// The f64 twin: loss and its gradient w.r.t. every parameter (only the table's part is
/// non-zero), by the plainest route: features at every lattice point, differences along each
/// axis, each pair's gradient scattered to both points' corners.
pub fn smoothness_reference(field: &Field, params: &[f64], lattice: &Lattice, weight: f64) -> (f64, Vec<f64>) {
    let n = lattice.n;
    let idx = |i: usize, j: usize, k: usize| (k * n + j) * n + i;
    let mut feats = vec![[0.0; GRID_DIM]; n * n * n];
    for k in 0..n {
        for j in 0..n {
            for i in 0..n {
                feats[idx(i, j, k)] = features(field, params, lattice.point(i, j, k));
            }
        }
    }
    let norm = weight / ((n + 1) * (n + 1) * (n + 1)) as f64;
    let mut loss = 0.0;
    let mut dfeat = vec![[0.0; GRID_DIM]; n * n * n];
    for k in 0..n {
        for j in 0..n {
            for i in 0..n {
                let a = idx(i, j, k);
                for (di, dj, dk) in [(1, 0, 0), (0, 1, 0), (0, 0, 1)] {
                    let (ii, jj, kk) = (i + di, j + dj, k + dk);
                    if ii >= n || jj >= n || kk >= n {
                        continue;
                    }
                    let bq = idx(ii, jj, kk);
                    for f in 0..GRID_DIM {
                        let d = feats[bq][f] - feats[a][f];
                        loss += norm * d * d;
                        dfeat[bq][f] += 2.0 * norm * d;
                        dfeat[a][f] -= 2.0 * norm * d;
                    }
                }
            }
        }
    }
    let mut grad = vec![0.0; params.len()];
    let b = field.bound();
    for k in 0..n {
        for j in 0..n {
            for i in 0..n {
                let p = lattice.point(i, j, k);
                let x = [0, 1, 2].map(|a| ((p[a] - b.min[a]) / (b.max[a] - b.min[a])).clamp(0.0, 1.0));
                for (l, level) in field.grid().levels.iter().enumerate() {
                    for (e, w) in corners(level, &x) {
                        for f in 0..FEATURES {
                            grad[field.layout().grid.start + e * FEATURES + f] +=
                                w * dfeat[idx(i, j, k)][l * FEATURES + f];
                        }
                    }
                }
            }
        }
    }
    (loss, grad)
}
