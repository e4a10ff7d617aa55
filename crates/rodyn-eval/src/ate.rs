use crate::{ErrorStats, EvalError};
use nalgebra::{Matrix3, Vector3};
use rodyn_geom::{Se3, So3, Vec3};
use rodyn_io::{associate, Trajectory};

/// How the estimate is aligned to the ground truth before measuring.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Alignment {
    /// No alignment (both already in one world frame).
    None,
    /// Rigid, no scale (Horn/Umeyama; the paper's and `evo_ape --align`).
    #[default]
    Se3,
    /// Similarity, with scale (`evo_ape --align --correct_scale`), for monocular systems.
    Sim3,
}

/// ATE options.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AteOptions {
    /// Largest timestamp difference of an associated pair, seconds (0.02 as the TUM tools).
    pub max_time_diff_s: f64,
    /// Alignment.
    pub alignment: Alignment,
}

impl Default for AteOptions {
    fn default() -> Self {
        Self { max_time_diff_s: 0.02, alignment: Alignment::Se3 }
    }
}

/// The ATE of an estimate.
#[derive(Clone, Debug, PartialEq)]
pub struct AteResult {
    /// Statistics of the per-pair translation errors, metres.
    pub stats: ErrorStats,
    /// Alignment applied to the estimate (`gt_world_from_est_world`).
    pub gt_from_est: Se3,
    /// Scale applied (1 unless Sim(3)).
    pub scale: f64,
    /// Ground-truth timestamp of each pair.
    pub timestamps_s: Vec<f64>,
    /// Ground-truth positions of the pairs.
    pub gt_positions: Vec<Vec3>,
    /// Aligned estimated positions of the pairs.
    pub est_positions_aligned: Vec<Vec3>,
    /// Per-pair translation error, metres.
    pub errors_m: Vec<f64>,
}

/// The RPE of an estimate.
#[derive(Clone, Debug, PartialEq)]
pub struct RpeResult {
    /// Translation part of the error motions, metres.
    pub translation: ErrorStats,
    /// Rotation angle of the error motions, degrees.
    pub rotation_deg: ErrorStats,
    /// Frame delta used.
    pub delta: usize,
}

/// Largest association tolerance, seconds (as the sequence reader's).
pub const MAX_TIME_DIFF_S: f64 = 1.0;

/// Associated (gt, est) pose pairs.
fn pairs(gt: &Trajectory, est: &Trajectory, max_diff_s: f64) -> Result<Vec<(usize, usize)>, EvalError> {
    // Bounded: the association lists every candidate pair within the tolerance (n x m at 1e9 s).
    if !(max_diff_s.is_finite() && (0.0..=MAX_TIME_DIFF_S).contains(&max_diff_s)) {
        return Err(EvalError::InvalidOption {
            field: "max_time_diff_s",
            message: format!("{max_diff_s} must be in 0..={MAX_TIME_DIFF_S} seconds"),
        });
    }
    let p = associate(&gt.timestamps(), &est.timestamps(), max_diff_s);
    if p.is_empty() {
        return Err(EvalError::NoPairs { gt: gt.len(), est: est.len(), max_diff_s });
    }
    Ok(p)
}

/// Closed-form least-squares alignment `y ~= s R x + t` (Umeyama 1991). Returns (motion, scale).
pub(crate) fn umeyama(x: &[Vec3], y: &[Vec3], with_scale: bool) -> (Se3, f64) {
    let n = x.len() as f64;
    let mx = x.iter().sum::<Vec3>() / n;
    let my = y.iter().sum::<Vec3>() / n;
    let mut cov = Matrix3::zeros();
    let mut var_x = 0.0;
    for (a, b) in x.iter().zip(y) {
        let (xa, yb) = (a - mx, b - my);
        cov += yb * xa.transpose();
        var_x += xa.norm_squared();
    }
    cov /= n;
    var_x /= n;
    let svd = cov.svd(true, true);
    let (u, v_t) = match (svd.u, svd.v_t) {
        (Some(u), Some(v_t)) => (u, v_t),
        _ => return (Se3::new(So3::identity(), my - mx), 1.0),
    };
    let mut s = Vector3::new(1.0, 1.0, 1.0);
    if (u * v_t).determinant() < 0.0 {
        s.z = -1.0;
    }
    let r = u * Matrix3::from_diagonal(&s) * v_t;
    let scale = if with_scale && var_x > 0.0 { svd.singular_values.dot(&s) / var_x } else { 1.0 };
    let t = my - r * mx * scale;
    (Se3::new(So3::from_matrix(&r), t), scale)
}

/// Absolute trajectory error of `est` against `gt`.
pub fn ate(gt: &Trajectory, est: &Trajectory, options: &AteOptions) -> Result<AteResult, EvalError> {
    let p = pairs(gt, est, options.max_time_diff_s)?;
    let gt_positions: Vec<Vec3> = p.iter().map(|&(i, _)| gt.poses[i].world_from_cam.translation).collect();
    let est_positions: Vec<Vec3> = p.iter().map(|&(_, j)| est.poses[j].world_from_cam.translation).collect();
    let (gt_from_est, scale) = match options.alignment {
        Alignment::None => (Se3::identity(), 1.0),
        a => {
            if p.len() < 3 {
                return Err(EvalError::TooFewPairs { pairs: p.len(), needed: 3, what: "trajectory alignment" });
            }
            umeyama(&est_positions, &gt_positions, a == Alignment::Sim3)
        }
    };
    let est_positions_aligned: Vec<Vec3> =
        est_positions.iter().map(|x| gt_from_est.rotation.rotate(x) * scale + gt_from_est.translation).collect();
    let errors_m: Vec<f64> = gt_positions.iter().zip(&est_positions_aligned).map(|(a, b)| (a - b).norm()).collect();
    let stats = ErrorStats::of(&errors_m).ok_or(EvalError::NoPairs {
        gt: gt.len(),
        est: est.len(),
        max_diff_s: options.max_time_diff_s,
    })?;
    Ok(AteResult {
        stats,
        gt_from_est,
        scale,
        timestamps_s: p.iter().map(|&(i, _)| gt.poses[i].timestamp_s).collect(),
        gt_positions,
        est_positions_aligned,
        errors_m,
    })
}

/// Relative pose error over `delta` associated frames.
pub fn rpe(gt: &Trajectory, est: &Trajectory, delta: usize, max_time_diff_s: f64) -> Result<RpeResult, EvalError> {
    if delta == 0 {
        return Err(EvalError::InvalidOption { field: "delta", message: "must be at least 1 frame".into() });
    }
    let p = pairs(gt, est, max_time_diff_s)?;
    // Saturating: `delta + 1` overflowed (a panic in debug builds) for delta = usize::MAX.
    let needed = delta.saturating_add(1);
    if p.len() <= delta {
        return Err(EvalError::TooFewPairs { pairs: p.len(), needed, what: "RPE with this delta" });
    }
    let (mut trans, mut rot) = (Vec::new(), Vec::new());
    for w in 0..p.len() - delta {
        let (a, b) = (p[w], p[w + delta]);
        let rel_gt = gt.poses[a.0].world_from_cam.inverse() * gt.poses[b.0].world_from_cam;
        let rel_est = est.poses[a.1].world_from_cam.inverse() * est.poses[b.1].world_from_cam;
        let e = rel_gt.inverse() * rel_est;
        trans.push(e.translation.norm());
        rot.push(e.rotation.angle().to_degrees());
    }
    let too_few = || EvalError::TooFewPairs { pairs: p.len(), needed, what: "RPE" };
    Ok(RpeResult {
        translation: ErrorStats::of(&trans).ok_or_else(too_few)?,
        rotation_deg: ErrorStats::of(&rot).ok_or_else(too_few)?,
        delta,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rodyn_geom::Vec6;
    use rodyn_io::StampedPose;

    fn spiral(n: usize) -> Trajectory {
        Trajectory::new(
            (0..n)
                .map(|i| {
                    let t = i as f64 * 0.1;
                    StampedPose {
                        timestamp_s: 10.0 + t,
                        world_from_cam: Se3::exp(&Vec6::new(
                            t.cos(),
                            t.sin(),
                            0.2 * t,
                            0.1 * t,
                            -0.05 * t,
                            0.3 * t.sin(),
                        )),
                    }
                })
                .collect(),
        )
    }

    fn transformed(traj: &Trajectory, m: &Se3, scale: f64, dt: f64) -> Trajectory {
        Trajectory::new(
            traj.poses
                .iter()
                .map(|p| {
                    let q = *m * p.world_from_cam;
                    StampedPose {
                        timestamp_s: p.timestamp_s + dt,
                        world_from_cam: Se3::new(q.rotation, q.translation * scale),
                    }
                })
                .collect(),
        )
    }

    #[test]
    fn rigidly_moved_copy_has_zero_ate_after_alignment() {
        let gt = spiral(60);
        let m = Se3::exp(&Vec6::new(1.0, -2.0, 0.5, 0.3, 1.2, -0.7));
        let est = transformed(&gt, &m, 1.0, 0.005);
        let r = ate(&gt, &est, &AteOptions::default()).unwrap();
        assert_eq!(r.stats.count, 60);
        assert!(r.stats.rmse < 1e-9, "{}", r.stats.rmse);
        assert!(((r.gt_from_est * m).log()).norm() < 1e-9);
        let unaligned = ate(&gt, &est, &AteOptions { alignment: Alignment::None, ..Default::default() }).unwrap();
        assert!(unaligned.stats.rmse > 0.5);
    }

    #[test]
    fn sim3_recovers_scale() {
        let gt = spiral(40);
        let m = Se3::exp(&Vec6::new(0.1, 0.2, 0.3, 0.4, 0.5, 0.6));
        // Scaling the estimate's world by 2.5 around its origin.
        let est = transformed(&gt, &m, 2.5, 0.0);
        let r = ate(&gt, &est, &AteOptions { alignment: Alignment::Sim3, ..Default::default() }).unwrap();
        assert!(r.stats.rmse < 1e-9);
        assert!((r.scale - 0.4).abs() < 1e-12);
        let rigid = ate(&gt, &est, &AteOptions::default()).unwrap();
        assert!(rigid.stats.rmse > 0.1);
    }

    #[test]
    fn known_offset_gives_known_error() {
        // Without alignment a constant 3 cm offset is a 3 cm error on every pose.
        let gt = spiral(10);
        let est = transformed(&gt, &Se3::new(So3::identity(), Vec3::new(0.0, 0.03, 0.0)), 1.0, 0.0);
        let r = ate(&gt, &est, &AteOptions { alignment: Alignment::None, ..Default::default() }).unwrap();
        assert!((r.stats.rmse - 0.03).abs() < 1e-12 && r.stats.std < 1e-12);
    }

    #[test]
    fn rpe_of_moved_copy_is_zero_and_detects_a_jump() {
        let gt = spiral(30);
        let est = transformed(&gt, &Se3::exp(&Vec6::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0)), 1.0, 0.0);
        let r = rpe(&gt, &est, 1, 0.02).unwrap();
        assert!(r.translation.max < 1e-9 && r.rotation_deg.max < 1e-6);
        let mut jumped = est.clone();
        for p in jumped.poses.iter_mut().skip(15) {
            p.world_from_cam = p.world_from_cam * Se3::new(So3::identity(), Vec3::new(0.1, 0.0, 0.0));
        }
        let r = rpe(&gt, &jumped, 1, 0.02).unwrap();
        assert!((r.translation.max - 0.1).abs() < 1e-9);
        assert!(rpe(&gt, &est, 0, 0.02).is_err());
        // Found by tests/fuzz_options.rs: `delta + 1` overflowed for the largest delta.
        let e = rpe(&gt, &est, usize::MAX, 0.02).unwrap_err();
        assert!(matches!(e, EvalError::TooFewPairs { pairs: 30, needed: usize::MAX, .. }), "{e}");
    }

    #[test]
    fn no_overlap_is_an_error() {
        let gt = spiral(10);
        let est = transformed(&gt, &Se3::identity(), 1.0, 100.0);
        let e = ate(&gt, &est, &AteOptions::default()).unwrap_err();
        assert!(e.to_string().contains("within 0.02 s"));
        let short = Trajectory::new(gt.poses[..2].to_vec());
        assert!(matches!(ate(&gt, &short, &AteOptions::default()), Err(EvalError::TooFewPairs { .. })));
    }
}
