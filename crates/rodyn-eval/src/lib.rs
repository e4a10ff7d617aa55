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
//! For every pair `(i, i + delta)` of associated poses (all overlapping pairs, not only
//! `(0, d), (d, 2d), ...`), the error motion is
//! `E = (gt_i^-1 gt_{i+d})^-1 (est_i^-1 est_{i+d})`; its translation norm and rotation angle are
//! summarised. RPE needs no alignment.
//!
//! # Agreement with evo
//! Checked against evo 1.38.1 on the real TUM ground truth (`tests/evo_crosscheck.rs`, golden
//! data and commands in `tests/golden/`), to 1e-6, pair counts included:
//! - `ate` with `max_time_diff_s = X` equals `evo_ape tum GT EST --align --t_max_diff X`;
//! - `rpe(gt, est, d, X)` equals `evo_rpe tum GT EST --delta d --delta_unit f --all_pairs
//!   --t_max_diff X` (`--pose_relation trans_part` and `angle_deg`); without `--all_pairs` evo
//!   uses only non-overlapping pairs, the same for d = 1 only.
//!
//! The tolerances must match: rodyn's default is 0.02 s (TUM's tools), evo's 0.01 s, and an
//! estimate with a pose 10-20 ms from the nearest ground truth gets different pairs.
//! Association differs in one respect: rodyn pairs stamps one-to-one, closest first (TUM's
//! `associate.py`), while evo matches each pose of the shorter trajectory to its nearest pose in
//! the longer one, which may then serve twice; they agree unless two poses of the shorter
//! trajectory share a nearest pose within the tolerance.

mod ate;
mod stats;

pub use ate::{ate, rpe, Alignment, AteOptions, AteResult, EvalError, RpeResult};
pub use stats::ErrorStats;
