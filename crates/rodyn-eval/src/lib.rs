//! Trajectory evaluation: absolute trajectory error (ATE) and relative pose error (RPE).
//!
//! Works on any system's output in TUM format (see [`rodyn_io::Trajectory`]).
//!
//! # ATE
//! Estimated and ground-truth poses are associated by timestamp (one-to-one, closest pairs
//! first, within `max_time_diff_s`, as the TUM benchmark tools do). The estimate is aligned to
//! the ground truth with the closed-form least-squares transform of Horn / Umeyama:
//! with centred positions `x_i` (estimate) and `y_i` (ground truth) and
//! `S = 1/n sum y_i x_i^T = U D V^T`, the rotation is `R = U diag(1, 1, det(U V^T)) V^T`, the
//! scale (Sim(3) only) `s = tr(D diag(..)) / (1/n sum |x_i|^2)` and `t = mean(y) - s R mean(x)`.
//! The error of pair i is `|y_i - (s R x_i + t)|` (translation part, metres).
//!
//! # RPE
//! For associated pairs `(i, i + delta)`, the error motion is
//! `E = (gt_i^-1 gt_{i+d})^-1 (est_i^-1 est_{i+d})`; its translation norm and rotation angle are
//! summarised. RPE needs no alignment.

mod ate;
mod stats;

pub use ate::{ate, rpe, Alignment, AteOptions, AteResult, EvalError, RpeResult};
pub use stats::ErrorStats;
