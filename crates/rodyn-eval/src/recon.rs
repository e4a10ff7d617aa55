//! Reconstruction metrics: the estimated mesh against the ground-truth mesh (see the crate docs).

use crate::cull::{cull_mesh, CullOptions, Views};
use crate::kdtree::{check_finite, KdTree};
use crate::sampling::{sample_surface, triangles, SplitMix64};
use crate::{EvalError, MeshRole};
use rayon::prelude::*;
use rodyn_io::PlyMesh;

/// Points sampled on each surface by default (the BONN protocol's 200,000).
pub const DEFAULT_SAMPLES: usize = 200_000;

/// Most points per surface accepted: 100 million (2.4 GB per surface in f64, plus the tree);
/// beyond that a count is a typo, and a huge one would abort on allocation instead of failing.
pub const MAX_SAMPLES: usize = 100_000_000;

/// Options of [`reconstruction_metrics`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReconOptions {
    /// Seed of the surface sampling: the estimate's and the ground truth's points come from two
    /// generators derived from it, so the same seed gives the same figures.
    pub seed: u64,
    /// Points sampled on each surface (200,000 as the protocol).
    pub samples: usize,
    /// Distance threshold of the completion ratio, precision and recall, metres (0.05 as the
    /// protocol: a point counts as matched when its nearest neighbour is nearer than this).
    pub threshold_m: f64,
    /// Culling of the estimate to what the cameras saw; `None` evaluates the whole mesh (and
    /// then no cameras may be given).
    pub cull: Option<CullOptions>,
}

impl Default for ReconOptions {
    fn default() -> Self {
        Self { seed: 0, samples: DEFAULT_SAMPLES, threshold_m: 0.05, cull: None }
    }
}

impl ReconOptions {
    /// Checks every field; the error names it.
    pub fn validate(&self) -> Result<(), EvalError> {
        if self.samples == 0 || self.samples > MAX_SAMPLES {
            return Err(EvalError::InvalidOption {
                field: "samples",
                message: format!("{} points per surface; expected 1 to {MAX_SAMPLES}", self.samples),
            });
        }
        check_threshold(self.threshold_m)?;
        if let Some(c) = &self.cull {
            c.validate()?;
        }
        Ok(())
    }
}

fn check_threshold(t: f64) -> Result<(), EvalError> {
    if t.is_finite() && t > 0.0 {
        return Ok(());
    }
    Err(EvalError::InvalidOption { field: "threshold_m", message: format!("{t} is not a positive number of metres") })
}

/// Metrics between two point sets (fractions and metres, as computed).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PointMetrics {
    /// Mean distance from each estimated point to its nearest ground-truth point, metres.
    pub accuracy_m: f64,
    /// Mean distance from each ground-truth point to its nearest estimated point, metres.
    pub completion_m: f64,
    /// Fraction of estimated points nearer than the threshold to a ground-truth point.
    pub precision: f64,
    /// Fraction of ground-truth points nearer than the threshold to an estimated point (the
    /// protocol's completion ratio).
    pub recall: f64,
    /// Harmonic mean of precision and recall (0 if both are 0).
    pub f_score: f64,
}

/// Accuracy, completion, precision, recall and F-score of `est` against `gt` at `threshold_m`
/// (exact nearest neighbours; see the crate docs).
pub fn point_metrics(est: &[[f64; 3]], gt: &[[f64; 3]], threshold_m: f64) -> Result<PointMetrics, EvalError> {
    check_threshold(threshold_m)?;
    let est_tree = KdTree::new(est, "estimated points")?;
    let gt_tree = KdTree::new(gt, "ground-truth points")?;
    // Each set queried in the order of its own tree: spatially coherent, so the searches reuse
    // the cache (benches/recon.rs: 190 ms for both ways against 350-390 ms in sampling order).
    // The mean and the fraction do not depend on the order.
    let (accuracy_m, precision) =
        mean_and_fraction_within(&gt_tree, est_tree.points_in_tree_order(), threshold_m, "estimated points")?;
    let (completion_m, recall) =
        mean_and_fraction_within(&est_tree, gt_tree.points_in_tree_order(), threshold_m, "ground-truth points")?;
    let f_score = if precision + recall > 0.0 { 2.0 * precision * recall / (precision + recall) } else { 0.0 };
    Ok(PointMetrics { accuracy_m, completion_m, precision, recall, f_score })
}

/// Mean nearest-neighbour distance of `queries` in `tree`, and the fraction below `threshold`.
fn mean_and_fraction_within(
    tree: &KdTree,
    queries: &[[f64; 3]],
    threshold: f64,
    what: &'static str,
) -> Result<(f64, f64), EvalError> {
    check_finite(queries, what)?;
    // In parallel, collected in order and summed sequentially: the same sum for any thread count.
    let distances: Vec<f64> =
        queries.par_iter().with_min_len(4096).map(|q| tree.nearest(q).map_or(f64::NAN, |n| n.distance)).collect();
    let n = distances.len() as f64;
    let mean = distances.iter().sum::<f64>() / n;
    let within = distances.iter().filter(|&&d| d < threshold).count() as f64 / n;
    Ok((mean, within))
}

/// The reconstruction metrics of an estimate (see the crate docs for the definitions).
#[derive(Clone, Debug, PartialEq)]
pub struct ReconResult {
    /// Mean distance estimate -> ground truth, centimetres.
    pub accuracy_cm: f64,
    /// Mean distance ground truth -> estimate, centimetres.
    pub completion_cm: f64,
    /// Ground-truth points within the threshold of the estimate, percent (equal to the recall).
    pub completion_ratio_pct: f64,
    /// Estimated points within the threshold of the ground truth, percent.
    pub precision_pct: f64,
    /// Ground-truth points within the threshold of the estimate, percent.
    pub recall_pct: f64,
    /// F-score of precision and recall, percent.
    pub f_score_pct: f64,
    /// The threshold used, metres.
    pub threshold_m: f64,
    /// Points sampled on each surface.
    pub samples: usize,
    /// Seed used.
    pub seed: u64,
    /// Faces of the estimated mesh.
    pub est_faces: usize,
    /// Faces of the estimate evaluated (after culling, which may subdivide large faces first).
    pub est_faces_evaluated: usize,
    /// Faces of the ground-truth mesh.
    pub gt_faces: usize,
    /// Faces of the ground truth evaluated (after culling, if it was culled).
    pub gt_faces_evaluated: usize,
    /// Area of the evaluated estimate, square metres.
    pub est_area_m2: f64,
    /// Area of the evaluated ground truth, square metres.
    pub gt_area_m2: f64,
    /// Culling applied (`None`: whole meshes).
    pub cull: Option<CullOptions>,
    /// Camera poses used for culling (0 without).
    pub cameras: usize,
}

/// Accuracy, completion, completion ratio and precision/recall/F-score of `est` against `gt`,
/// by sampling `options.samples` points on each surface; with `options.cull`, the estimate is
/// first culled to what the cameras of `views` saw (and the ground truth too if asked).
///
/// ```
/// use rodyn_eval::{reconstruction_metrics, ReconOptions};
/// use rodyn_io::PlyMesh;
/// // A unit square, and the same square 1 cm above it.
/// let square = |z: f32| PlyMesh {
///     vertices: vec![[0.0, 0.0, z], [1.0, 0.0, z], [1.0, 1.0, z], [0.0, 1.0, z]],
///     faces: vec![[0, 1, 2], [0, 2, 3]],
///     ..Default::default()
/// };
/// let opts = ReconOptions { samples: 20_000, ..Default::default() };
/// let r = reconstruction_metrics(&square(0.01), &square(0.0), None, &opts).unwrap();
/// assert!(r.accuracy_cm > 1.0 && r.accuracy_cm < 1.3);
/// assert_eq!(r.completion_ratio_pct, 100.0);
/// ```
pub fn reconstruction_metrics(
    est: &PlyMesh,
    gt: &PlyMesh,
    views: Option<&Views>,
    options: &ReconOptions,
) -> Result<ReconResult, EvalError> {
    options.validate()?;
    let mut est_tris = triangles(est, MeshRole::Estimate)?;
    let mut gt_tris = triangles(gt, MeshRole::GroundTruth)?;
    let cameras = match (views, &options.cull) {
        (None, None) => 0,
        (Some(v), Some(c)) => {
            est_tris = triangles(&cull_mesh(est, v, c, MeshRole::Estimate)?, MeshRole::Estimate)?;
            if c.cull_ground_truth {
                gt_tris = triangles(&cull_mesh(gt, v, c, MeshRole::GroundTruth)?, MeshRole::GroundTruth)?;
            }
            v.trajectory.len()
        }
        (None, Some(_)) => {
            return Err(EvalError::InvalidOption {
                field: "cull",
                message: "culling needs the cameras (a trajectory and a camera model)".into(),
            })
        }
        (Some(_), None) => {
            return Err(EvalError::InvalidOption {
                field: "cull",
                message: "cameras were given but culling is off; give culling options or no cameras".into(),
            })
        }
    };
    let mut seeds = SplitMix64::new(options.seed);
    let (est_seed, gt_seed) = (seeds.next_u64(), seeds.next_u64());
    let (est_points, est_area_m2) = sample_surface(&est_tris, options.samples, est_seed, MeshRole::Estimate)?;
    let (gt_points, gt_area_m2) = sample_surface(&gt_tris, options.samples, gt_seed, MeshRole::GroundTruth)?;
    let m = point_metrics(&est_points, &gt_points, options.threshold_m)?;
    Ok(ReconResult {
        accuracy_cm: 100.0 * m.accuracy_m,
        completion_cm: 100.0 * m.completion_m,
        completion_ratio_pct: 100.0 * m.recall,
        precision_pct: 100.0 * m.precision,
        recall_pct: 100.0 * m.recall,
        f_score_pct: 100.0 * m.f_score,
        threshold_m: options.threshold_m,
        samples: options.samples,
        seed: options.seed,
        est_faces: est.faces.len(),
        est_faces_evaluated: est_tris.len(),
        gt_faces: gt.faces.len(),
        gt_faces_evaluated: gt_tris.len(),
        est_area_m2,
        gt_area_m2,
        cull: options.cull,
        cameras,
    })
}
