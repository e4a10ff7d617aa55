//! Evaluation of any system's outputs: absolute trajectory error (ATE), relative pose error
//! (RPE), and reconstruction metrics of a mesh against a ground-truth mesh.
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
//!
//! # Reconstruction metrics
//! [`reconstruction_metrics`] follows the BONN protocol (as NICE-SLAM / Co-SLAM evaluate):
//! 1. optionally cull the estimated mesh to the faces seen by at least one camera of a
//!    trajectory ([`cull_mesh`]: frustum, optional occlusion test with 3 cm tolerance against
//!    the mesh's own depth rendering [`render_depth`]);
//! 2. sample `N` points (200,000) uniformly by area on each surface ([`ReconOptions::seed`]),
//!    `E` on the estimate and `G` on the ground truth;
//! 3. with `d(x, S) = min_{s in S} |x - s|` (exact nearest neighbours, a k-d tree [`KdTree`]):
//!    - accuracy `= 1/|E| sum_{e in E} d(e, G)` (cm),
//!    - completion `= 1/|G| sum_{g in G} d(g, E)` (cm),
//!    - completion ratio `= |{g in G : d(g, E) < t}| / |G|` with `t = 5 cm` (%),
//!    - precision `= |{e in E : d(e, G) < t}| / |E|`, recall `=` the completion ratio,
//!      F-score `= 2 P R / (P + R)` (%).
//!
//! The sampled distances overestimate the distances to the surfaces (`d(e, G) >= d(e, gt
//! surface)`, as `G` lies on it) by about the sampling resolution: two independent samplings of
//! one surface of area `A` are on average `0.5 sqrt(A / N)` apart (the mean nearest-neighbour
//! distance of a plane Poisson process), 2.7 mm for a 1 m cube at N = 200,000. The exact
//! point-to-mesh distance is [`distances_to_mesh`].
//!
//! # Agreement with trimesh and Open3D
//! Checked on a small mesh pair (`tests/recon_crosscheck.rs`; golden data, the script that
//! made it and its output in `tests/golden/recon/`): point-to-mesh distances equal trimesh's to
//! 1e-16 m; the metrics of two fixed point sets equal SciPy's and Open3D's (means to 1e-16 m,
//! matched counts exactly); the whole protocol at 200,000 samples agrees with trimesh's and
//! Open3D's within their seed-to-seed spread (0.01 cm here); culling equals the same frustum
//! test in NumPy and the same occlusion rule on Open3D's ray-cast depth, face for face, and
//! [`render_depth`] equals that depth to 1e-6 m.

mod ate;
mod closest;
mod cull;
mod error;
mod kdtree;
mod raster;
mod recon;
mod sampling;
mod stats;

pub use ate::{ate, rpe, Alignment, AteOptions, AteResult, RpeResult};
pub use closest::{closest_point_on_triangle, distances_to_mesh};
pub use cull::{cull_mesh, subdivide, visible_faces, CullOptions, Views, MAX_SUBDIVIDED_FACES};
pub use error::{EvalError, MeshRole};
pub use kdtree::{nearest_brute_force, KdTree, Neighbour, LEAF_SIZE};
pub use raster::{render_depth, render_depth_ray_cast, NEAR_PLANE_M};
pub use recon::{
    point_metrics, reconstruction_metrics, PointMetrics, ReconOptions, ReconResult, DEFAULT_SAMPLES, MAX_SAMPLES,
};
pub use sampling::{sample_surface, triangle_area, triangles, SplitMix64, Triangle};
pub use stats::ErrorStats;
