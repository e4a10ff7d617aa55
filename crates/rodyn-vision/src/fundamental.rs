//! Fundamental matrix from point correspondences: normalised 8-point algorithm (Hartley 1997),
//! rank-2 enforcement, robust estimation by RANSAC or LMedS, and the Sampson distance.
//!
//! A correspondence `(a, b)` of pixels in images a and b satisfies `x_b^T F x_a = 0` with
//! `x = (u, v, 1)`. The Sampson distance is the first-order approximation of the distance (in
//! the joint 4D space of both pixels, pixels) to the nearest pair satisfying the constraint:
//! `d_S = |x_b^T F x_a| / sqrt((F x_a)_1^2 + (F x_a)_2^2 + (F^T x_b)_1^2 + (F^T x_b)_2^2)`.
//! (Hartley & Zisserman's "Sampson error" is `d_S^2`.)

use crate::error::{check_config, Result, VisionError};
use crate::rng::SplitMix64;
use nalgebra::{SMatrix, SymmetricEigen, Vector3};
use rayon::prelude::*;
use rodyn_geom::{Mat3, Se3};
use serde::{Deserialize, Serialize};

/// A pixel in image a and the pixel it corresponds to in image b.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Correspondence {
    /// `(u, v)` in image a, pixels.
    pub a: [f64; 2],
    /// `(u, v)` in image b, pixels.
    pub b: [f64; 2],
}

/// The minimal sample of the 8-point algorithm.
pub const MIN_CORRESPONDENCES: usize = 8;

/// The Sampson distance (pixels) of one correspondence under `f` (module doc). Zero when the
/// epipolar constraint holds exactly; infinite if the gradient vanishes with a non-zero
/// residual (both pixels at the epipoles).
pub fn sampson_distance(f: &Mat3, c: &Correspondence) -> f64 {
    let xa = Vector3::new(c.a[0], c.a[1], 1.0);
    let xb = Vector3::new(c.b[0], c.b[1], 1.0);
    let fa = f * xa;
    let ftb = f.transpose() * xb;
    let e = xb.dot(&fa);
    let denom = fa.x * fa.x + fa.y * fa.y + ftb.x * ftb.x + ftb.y * ftb.y;
    if denom > 0.0 {
        e.abs() / denom.sqrt()
    } else if e == 0.0 {
        0.0
    } else {
        f64::INFINITY
    }
}

/// Hartley normalisation: translate the centroid to the origin and scale so the mean distance
/// from it is sqrt(2). Returns the 3x3 transform.
fn normalising_transform(points: impl Iterator<Item = [f64; 2]> + Clone) -> Mat3 {
    let n = points.clone().count().max(1) as f64;
    let (sx, sy) = points.clone().fold((0.0, 0.0), |(sx, sy), p| (sx + p[0], sy + p[1]));
    let (cx, cy) = (sx / n, sy / n);
    let mean_dist = points.map(|p| (p[0] - cx).hypot(p[1] - cy)).sum::<f64>() / n;
    let s = if mean_dist > 0.0 { std::f64::consts::SQRT_2 / mean_dist } else { 1.0 };
    Mat3::new(s, 0.0, -s * cx, 0.0, s, -s * cy, 0.0, 0.0, 1.0)
}

/// Normalised 8-point estimate from all given correspondences (least squares for more than
/// eight), with rank 2 enforced, scaled to unit Frobenius norm, sign fixed so the entry of
/// largest magnitude is positive. Fails with fewer than eight or on degenerate input.
pub fn eight_point(corrs: &[Correspondence]) -> Result<Mat3> {
    if corrs.len() < MIN_CORRESPONDENCES {
        return Err(VisionError::TooFewCorrespondences {
            what: "8-point",
            got: corrs.len(),
            need: MIN_CORRESPONDENCES,
        });
    }
    if let Some(index) = corrs.iter().position(|c| !c.a.iter().chain(&c.b).all(|v| v.is_finite())) {
        return Err(VisionError::NonFiniteCorrespondence { index });
    }
    eight_point_unchecked(corrs.iter())
}

fn eight_point_unchecked<'a>(corrs: impl Iterator<Item = &'a Correspondence> + Clone) -> Result<Mat3> {
    let ta = normalising_transform(corrs.clone().map(|c| c.a));
    let tb = normalising_transform(corrs.clone().map(|c| c.b));
    // Accumulate A^T A (9x9) over rows a_i = x_b (x) x_a, so that a_i . vec(F) = x_b^T F x_a.
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for c in corrs {
        let xa = ta * Vector3::new(c.a[0], c.a[1], 1.0);
        let xb = tb * Vector3::new(c.b[0], c.b[1], 1.0);
        let row = [xb.x * xa.x, xb.x * xa.y, xb.x, xb.y * xa.x, xb.y * xa.y, xb.y, xa.x, xa.y, 1.0];
        for i in 0..9 {
            for j in i..9 {
                ata[(i, j)] += row[i] * row[j];
            }
        }
    }
    for i in 0..9 {
        for j in 0..i {
            ata[(i, j)] = ata[(j, i)];
        }
    }
    let eig = SymmetricEigen::new(ata);
    let (imin, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .fold((0, f64::INFINITY), |best, (i, &v)| if v < best.1 { (i, v) } else { best });
    let f = eig.eigenvectors.column(imin);
    let fn_ = Mat3::new(f[0], f[1], f[2], f[3], f[4], f[5], f[6], f[7], f[8]);
    let fn_ = enforce_rank2(&fn_).ok_or(VisionError::Degenerate { what: "8-point", reason: "SVD failed" })?;
    let f = tb.transpose() * fn_ * ta;
    normalise(&f).ok_or(VisionError::Degenerate { what: "8-point", reason: "zero or non-finite matrix" })
}

/// The nearest rank-2 matrix in Frobenius norm (smallest singular value zeroed).
fn enforce_rank2(f: &Mat3) -> Option<Mat3> {
    let svd = f.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let mut s = svd.singular_values;
    // nalgebra sorts singular values in decreasing order.
    s[2] = 0.0;
    Some(u * Mat3::from_diagonal(&s) * vt)
}

fn normalise(f: &Mat3) -> Option<Mat3> {
    let n = f.norm();
    if !(n.is_finite() && n > 0.0) {
        return None;
    }
    let big = f.iter().fold(0.0f64, |b, &v| if v.abs() > b.abs() { v } else { b });
    Some(f * (big.signum() / n))
}

/// The robust estimator.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum RobustMethod {
    /// Maximise the number of correspondences within `inlier_threshold_px` (Sampson).
    Ransac,
    /// Minimise the median squared Sampson distance; inliers within 2.5 robust sigmas. Always
    /// draws `max_iterations` hypotheses, each scored on every correspondence with a median
    /// selection: ~40x RANSAC's time (90 ms vs 2 ms for 11k correspondences, `benches/`).
    Lmeds,
}

/// Robust fundamental-matrix estimation settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FundamentalConfig {
    /// RANSAC or LMedS. Default RANSAC (what `cv2.findFundamentalMat` is mostly called with).
    pub method: RobustMethod,
    /// Sampson distance (pixels) below which a correspondence is an inlier (RANSAC). Default
    /// 1.0 px: dense-flow correspondences of static pixels are good to about a pixel.
    pub inlier_threshold_px: f64,
    /// Hypotheses drawn at most. Default 1000 (LMedS always draws this many).
    pub max_iterations: usize,
    /// RANSAC stops once a sample of eight inliers was drawn with this probability, given the
    /// best inlier ratio so far. Default 0.999.
    pub confidence: f64,
    /// Seed of the sampling (hypothesis `i` uses its own stream: results do not depend on the
    /// thread count). Not a setting: a SLAM run derives it from its own seed.
    #[serde(skip)]
    pub seed: u64,
    /// Least-squares re-fits on the inliers after the search (each followed by re-scoring).
    /// Default 2.
    pub refinements: usize,
    /// Hypotheses are scored on at most this many correspondences, evenly strided through the
    /// list (0: all), and the best eight of them again on all; the re-fits use all. Default 1024: scoring is the search's whole cost, and
    /// on a keyframe's older windows (inlier ratio near 0.5 at 1 px) it draws all 1000
    /// hypotheses against ~11k correspondences (~25 ms a window here); 1024 keeps the inlier
    /// ratio to about 1.5%.
    pub score_points: usize,
}

impl Default for FundamentalConfig {
    fn default() -> Self {
        Self {
            method: RobustMethod::Ransac,
            inlier_threshold_px: 1.0,
            max_iterations: 1000,
            confidence: 0.999,
            seed: 0x5EED,
            refinements: 2,
            score_points: 1024,
        }
    }
}

impl FundamentalConfig {
    /// Checks the ranges.
    pub fn validate(&self) -> Result<()> {
        let t = self.inlier_threshold_px;
        check_config("inlier_threshold_px", t, "a positive distance in pixels", t > 0.0)?;
        let m = self.max_iterations as f64;
        check_config("max_iterations", m, "at least 1", self.max_iterations >= 1)?;
        let c = self.confidence;
        check_config("confidence", c, "a probability in (0, 1)", c > 0.0 && c < 1.0)
    }
}

/// A robust fundamental-matrix estimate.
#[derive(Clone, Debug)]
pub struct FundamentalEstimate {
    /// `F` with `x_b^T F x_a ~ 0`, rank 2, unit Frobenius norm.
    pub f: Mat3,
    /// Per input correspondence: inlier of the final model.
    pub inliers: Vec<bool>,
    /// Number of inliers.
    pub n_inliers: usize,
    /// Hypotheses drawn.
    pub iterations: usize,
    /// The inlier threshold used (pixels): the configured one (RANSAC) or 2.5 robust sigmas
    /// (LMedS).
    pub threshold_px: f64,
}

/// Floor of the LMedS inlier threshold (pixels): far below any real pixel noise, it keeps the
/// rounding errors (~1e-9 px) of noise-free data inliers when the median is ~0.
const LMEDS_MIN_THRESHOLD_PX: f64 = 1e-3;

/// Hypotheses evaluated per parallel batch (the adaptive stop is checked between batches, so
/// results are the same for any thread count).
const BATCH: usize = 32;

/// Draws eight distinct indices below `n`.
fn sample8(rng: &mut SplitMix64, n: usize) -> [usize; 8] {
    let mut idx = [0usize; 8];
    let mut k = 0;
    while k < 8 {
        let i = rng.below(n);
        if !idx[..k].contains(&i) {
            idx[k] = i;
            k += 1;
        }
    }
    idx
}

/// Score of a hypothesis: larger is better.
#[derive(Clone, Copy, Debug, PartialEq, PartialOrd)]
struct Score {
    /// RANSAC: inlier count; LMedS: minus the median squared distance.
    primary: f64,
}

fn score(f: &Mat3, corrs: &[Correspondence], cfg: &FundamentalConfig) -> Score {
    match cfg.method {
        RobustMethod::Ransac => {
            let t = cfg.inlier_threshold_px;
            Score { primary: corrs.iter().filter(|c| sampson_distance(f, c) <= t).count() as f64 }
        }
        RobustMethod::Lmeds => {
            let mut d2: Vec<f64> = corrs.iter().map(|c| sampson_distance(f, c).powi(2)).collect();
            let mid = d2.len() / 2;
            let (_, m, _) = d2.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
            Score { primary: -*m }
        }
    }
}

/// Hypotheses re-scored on every correspondence when the search scores a subset.
const RESCORED: usize = 8;

/// Robust estimate of `F` from correspondences with outliers (moving points, bad flow).
pub fn estimate_fundamental(corrs: &[Correspondence], cfg: &FundamentalConfig) -> Result<FundamentalEstimate> {
    cfg.validate()?;
    let n = corrs.len();
    if n < MIN_CORRESPONDENCES {
        return Err(VisionError::TooFewCorrespondences {
            what: "fundamental matrix",
            got: n,
            need: MIN_CORRESPONDENCES,
        });
    }
    if let Some(index) = corrs.iter().position(|c| !c.a.iter().chain(&c.b).all(|v| v.is_finite())) {
        return Err(VisionError::NonFiniteCorrespondence { index });
    }
    let stride = if cfg.score_points == 0 { 1 } else { n.div_ceil(cfg.score_points).max(1) };
    let scored: Vec<Correspondence> = corrs.iter().step_by(stride).copied().collect();
    // The best hypotheses by their subset score (ties to the earlier), re-scored on all
    // correspondences after the search: the subset ranks, the full set chooses.
    let mut top: Vec<(Score, usize, Mat3)> = Vec::with_capacity(RESCORED + 1);
    let mut best: Option<(Score, usize, Mat3)> = None;
    let mut needed = cfg.max_iterations;
    let mut drawn = 0;
    while drawn < needed.min(cfg.max_iterations) {
        let end = (drawn + BATCH).min(cfg.max_iterations);
        let batch: Vec<(Score, usize, Mat3)> = (drawn..end)
            .into_par_iter()
            .filter_map(|it| {
                let mut rng = SplitMix64::new(cfg.seed, it as u64);
                let idx = sample8(&mut rng, n);
                let f = eight_point_unchecked(idx.iter().map(|&i| &corrs[i])).ok()?;
                Some((score(&f, &scored, cfg), it, f))
            })
            .collect();
        drawn = end;
        for cand in batch {
            // Ties go to the earlier hypothesis: deterministic.
            if best.as_ref().is_none_or(|b| cand.0.primary > b.0.primary) {
                best = Some(cand);
            }
            if stride > 1 {
                let at = top.partition_point(|t| t.0.primary >= cand.0.primary);
                if at < RESCORED {
                    top.insert(at, cand);
                    top.truncate(RESCORED);
                }
            }
        }
        if let (RobustMethod::Ransac, Some((s, _, _))) = (cfg.method, &best) {
            let ratio = s.primary / scored.len() as f64;
            let p_good = ratio.powi(8);
            needed = if p_good >= 1.0 {
                drawn
            } else if p_good <= 0.0 {
                cfg.max_iterations
            } else {
                let k = (1.0 - cfg.confidence).ln() / (1.0 - p_good).ln();
                if k.is_finite() {
                    (k.ceil() as usize).max(1)
                } else {
                    cfg.max_iterations
                }
            };
        }
    }
    if stride > 1 {
        let rescored = top.into_iter().map(|(_, it, f)| (score(&f, corrs, cfg), it, f));
        best = rescored.fold(None, |b: Option<(Score, usize, Mat3)>, c| match b {
            Some(b) if b.0.primary > c.0.primary || (b.0.primary == c.0.primary && b.1 < c.1) => Some(b),
            _ => Some(c),
        });
    }
    let (_, _, mut f) =
        best.ok_or(VisionError::Degenerate { what: "fundamental matrix", reason: "no sample gave a model" })?;
    let threshold_of = |f: &Mat3| -> f64 {
        match cfg.method {
            RobustMethod::Ransac => cfg.inlier_threshold_px,
            RobustMethod::Lmeds => {
                let med = -score(f, corrs, cfg).primary;
                let sigma = 1.4826 * (1.0 + 5.0 / (n as f64 - 7.0)) * med.sqrt();
                (2.5 * sigma).max(LMEDS_MIN_THRESHOLD_PX)
            }
        }
    };
    let mut threshold = threshold_of(&f);
    let mut inliers: Vec<bool> = corrs.par_iter().map(|c| sampson_distance(&f, c) <= threshold).collect();
    for _ in 0..cfg.refinements {
        let subset: Vec<&Correspondence> = corrs.iter().zip(&inliers).filter(|(_, &i)| i).map(|(c, _)| c).collect();
        if subset.len() < MIN_CORRESPONDENCES {
            break;
        }
        let Ok(refit) = eight_point_unchecked(subset.iter().copied()) else { break };
        let t = threshold_of(&refit);
        let refit_inliers: Vec<bool> = corrs.par_iter().map(|c| sampson_distance(&refit, c) <= t).collect();
        let count = |v: &[bool]| v.iter().filter(|&&b| b).count();
        if count(&refit_inliers) < count(&inliers) {
            break;
        }
        (f, threshold, inliers) = (refit, t, refit_inliers);
    }
    let n_inliers = inliers.iter().filter(|&&b| b).count();
    if n_inliers < MIN_CORRESPONDENCES {
        return Err(VisionError::Degenerate { what: "fundamental matrix", reason: "fewer than 8 inliers" });
    }
    Ok(FundamentalEstimate { f, inliers, n_inliers, iterations: drawn, threshold_px: threshold })
}

/// `F = K^-T [t]_x R K^-1` for intrinsics `k` (the same camera in both views) and the motion
/// `b_from_a = [R | t]` (maps points in camera a to camera b): the ground truth the tests
/// compare with, and what a caller with a known relative pose can use instead of estimating.
/// Unit Frobenius norm; `None` for a singular `k` or a pure rotation (`t = 0`: no epipolar
/// geometry).
pub fn fundamental_from_pose(k: &Mat3, b_from_a: &Se3) -> Option<Mat3> {
    let kinv = k.try_inverse()?;
    let m = b_from_a.matrix();
    let r = m.fixed_view::<3, 3>(0, 0).into_owned();
    let t = Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
    let tx = Mat3::new(0.0, -t.z, t.y, t.z, 0.0, -t.x, -t.y, t.x, 0.0);
    normalise(&(kinv.transpose() * tx * r * kinv))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rodyn_geom::{Vec3, Vec6};

    /// A two-view scene: random points in front of both cameras, pixels in a 640x480 image.
    fn scene(n: usize, seed: u64) -> (Mat3, Se3, Vec<Correspondence>) {
        let k = Mat3::new(525.0, 0.0, 319.5, 0.0, 525.0, 239.5, 0.0, 0.0, 1.0);
        let b_from_a = Se3::exp(&Vec6::new(0.12, -0.03, 0.05, 0.02, -0.04, 0.01));
        let mut rng = SplitMix64::new(seed, 99);
        let mut uni = |lo: f64, hi: f64| lo + (hi - lo) * (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        let proj = |p: &Vec3| {
            let q = k * p;
            [q.x / q.z, q.y / q.z]
        };
        let mut corrs = Vec::new();
        while corrs.len() < n {
            let p = Vec3::new(uni(-1.5, 1.5), uni(-1.0, 1.0), uni(1.5, 5.0));
            let pb = b_from_a.transform_point(&p);
            let (a, b) = (proj(&p), proj(&pb));
            if b.iter().all(|v| v.is_finite()) && (0.0..640.0).contains(&b[0]) && (0.0..480.0).contains(&b[1]) {
                corrs.push(Correspondence { a, b });
            }
        }
        (k, b_from_a, corrs)
    }

    fn true_f(k: &Mat3, b_from_a: &Se3) -> Mat3 {
        fundamental_from_pose(k, b_from_a).unwrap()
    }

    /// Noise-free data: the epipolar residual is rounding only (pixels ~1e2, F ~1e-3..1).
    const EXACT_SAMPSON_PX: f64 = 1e-6;

    #[test]
    fn eight_point_recovers_f_from_exact_points() {
        let (k, pose, corrs) = scene(50, 1);
        let f = eight_point(&corrs).unwrap();
        assert!(f.determinant().abs() < 1e-12, "rank 2");
        let gt = true_f(&k, &pose);
        assert!((f - gt).norm() < 1e-6 || (f + gt).norm() < 1e-6, "{f} vs {gt}");
        for c in &corrs {
            assert!(sampson_distance(&f, c) < EXACT_SAMPSON_PX);
            let e = Vector3::new(c.b[0], c.b[1], 1.0).dot(&(f * Vector3::new(c.a[0], c.a[1], 1.0)));
            assert!(e.abs() < 1e-8);
        }
        // Exactly eight points suffice.
        let f8 = eight_point(&corrs[..8]).unwrap();
        assert!(corrs.iter().all(|c| sampson_distance(&f8, c) < 1e-5));
        assert!(matches!(eight_point(&corrs[..7]), Err(VisionError::TooFewCorrespondences { got: 7, .. })));
        let mut bad = corrs.clone();
        bad[3].b[1] = f64::NAN;
        assert!(matches!(eight_point(&bad), Err(VisionError::NonFiniteCorrespondence { index: 3 })));
    }

    /// Planted outliers are at least this far off (Sampson, px): twice RANSAC's default
    /// threshold, so a correct F must reject every one of them.
    const OUTLIER_MIN_SAMPSON_PX: f64 = 2.0;

    /// Moves about `frac` of the correspondences' b pixel by 5-30 px in a random direction,
    /// redrawn until the true F puts it more than [`OUTLIER_MIN_SAMPSON_PX`] off (a point moved
    /// along its epipolar line is not an outlier any two-view test can see).
    fn with_outliers(corrs: &[Correspondence], gt: &Mat3, frac: f64, seed: u64) -> (Vec<Correspondence>, Vec<bool>) {
        let mut rng = SplitMix64::new(seed, 7);
        let mut out = corrs.to_vec();
        let mut is_out = vec![false; corrs.len()];
        for (i, c) in out.iter_mut().enumerate() {
            if (rng.below(1000) as f64) < frac * 1000.0 {
                loop {
                    let ang = rng.below(360) as f64 * std::f64::consts::PI / 180.0;
                    let mag = 5.0 + rng.below(25) as f64;
                    let moved = Correspondence { a: c.a, b: [c.b[0] + mag * ang.cos(), c.b[1] + mag * ang.sin()] };
                    if sampson_distance(gt, &moved) > OUTLIER_MIN_SAMPSON_PX {
                        *c = moved;
                        break;
                    }
                }
                is_out[i] = true;
            }
        }
        (out, is_out)
    }

    #[test]
    fn ransac_and_lmeds_find_the_inliers_with_30_percent_moving_points() {
        let (k, pose, clean) = scene(600, 2);
        let gt = true_f(&k, &pose);
        let (corrs, is_out) = with_outliers(&clean, &gt, 0.3, 3);
        let n_out = is_out.iter().filter(|&&o| o).count();
        assert!((150..=210).contains(&n_out), "{n_out} outliers planted");
        for method in [RobustMethod::Ransac, RobustMethod::Lmeds] {
            let cfg = FundamentalConfig { method, ..FundamentalConfig::default() };
            let est = estimate_fundamental(&corrs, &cfg).unwrap();
            let expected: Vec<bool> = is_out.iter().map(|&o| !o).collect();
            assert_eq!(est.inliers, expected, "{method:?}: the inlier set");
            for (c, &o) in corrs.iter().zip(&is_out) {
                let d = sampson_distance(&est.f, c);
                if o {
                    assert!(d > OUTLIER_MIN_SAMPSON_PX * 0.9, "{method:?}: outlier d = {d}");
                } else {
                    assert!(d < EXACT_SAMPSON_PX * 10.0, "{method:?}: inlier d = {d}");
                }
            }
            // Deterministic.
            let again = estimate_fundamental(&corrs, &cfg).unwrap();
            assert_eq!(again.f, est.f);
            assert_eq!(again.inliers, est.inliers);
        }
        // Scoring on a strided subset (75 of 600) finds it too.
        for method in [RobustMethod::Ransac, RobustMethod::Lmeds] {
            let cfg = FundamentalConfig { method, score_points: 75, ..FundamentalConfig::default() };
            let est = estimate_fundamental(&corrs, &cfg).unwrap();
            assert_eq!(est.inliers, is_out.iter().map(|&o| !o).collect::<Vec<_>>(), "{method:?}, subset");
        }
        // Another seed finds the same inlier set on this easy problem.
        let other = estimate_fundamental(&corrs, &FundamentalConfig { seed: 77, ..Default::default() }).unwrap();
        assert_eq!(other.inliers, is_out.iter().map(|&o| !o).collect::<Vec<_>>());
    }

    #[test]
    fn bad_inputs_are_errors() {
        let (_, _, corrs) = scene(20, 4);
        let cfg = FundamentalConfig::default();
        assert!(estimate_fundamental(&corrs[..5], &cfg).is_err());
        assert!(estimate_fundamental(&corrs, &FundamentalConfig { inlier_threshold_px: 0.0, ..cfg.clone() }).is_err());
        assert!(estimate_fundamental(&corrs, &FundamentalConfig { confidence: 1.0, ..cfg.clone() }).is_err());
        // All points identical: degenerate, an error rather than a panic or NaN.
        let same = vec![Correspondence { a: [1.0, 2.0], b: [3.0, 4.0] }; 20];
        match estimate_fundamental(&same, &cfg) {
            Ok(est) => assert!(est.f.iter().all(|v| v.is_finite())),
            Err(e) => assert!(matches!(e, VisionError::Degenerate { .. }), "{e}"),
        }
    }
}
