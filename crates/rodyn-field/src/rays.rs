//! Rays, their samples, and the batch-level loss normalisation.

use crate::config::{LossConfig, RenderConfig};
use crate::rng::SplitMix64;
use crate::FieldError;
use rodyn_geom::Se3;

/// A training or rendering ray.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ray {
    /// Direction in the camera frame with z = 1 (so sample distances are depths along z).
    pub dir_cam: [f32; 3],
    /// Index of the ray's pose in [`RayBatch::world_from_cam`].
    pub pose: u32,
    /// Observed colour in [0, 1].
    pub rgb: [f32; 3],
    /// Observed depth in metres, 0 = none.
    pub depth_m: f32,
    /// Weight of the ray's loss terms (1 = static pixel, 0 = ignored).
    pub weight: f32,
}

/// Rays and the camera poses they come from.
#[derive(Clone, Debug, Default)]
pub struct RayBatch {
    /// The rays.
    pub rays: Vec<Ray>,
    /// Camera-to-world poses.
    pub world_from_cam: Vec<Se3>,
}

impl RayBatch {
    /// Checks pose indices and values: every pose and ray value finite, depths and weights
    /// non-negative. (The kernels stay in bounds for any input; this makes a diverged pose an
    /// error naming it instead of a wrong loss.)
    pub fn validate(&self) -> Result<(), FieldError> {
        if self.rays.is_empty() {
            return Err(FieldError::Batch("no rays".into()));
        }
        for (i, pose) in self.world_from_cam.iter().enumerate() {
            let finite = pose.to_tum().iter().all(|v| v.is_finite());
            if !finite {
                return Err(FieldError::Batch(format!("pose {i} is not finite: {:?}", pose.to_tum())));
            }
        }
        for (i, r) in self.rays.iter().enumerate() {
            if r.pose as usize >= self.world_from_cam.len() {
                return Err(FieldError::Batch(format!(
                    "ray {i} uses pose {}, batch has {}",
                    r.pose,
                    self.world_from_cam.len()
                )));
            }
            let finite = r.dir_cam.iter().chain(&r.rgb).chain([&r.depth_m, &r.weight]).all(|v| v.is_finite());
            if !finite || r.depth_m < 0.0 || r.weight < 0.0 {
                return Err(FieldError::Batch(format!("ray {i} has a non-finite or negative value: {r:?}")));
            }
        }
        Ok(())
    }
}

/// Writes the sorted sample depths of ray `index` into `z` (length `samples_per_ray`): the
/// `n_uniform` samples evenly spaced over `[near, far]` (inclusive, as linspace) and the
/// `n_surface` ones evenly spaced over `[D - range, D + range]` (clamped at 0), or, for a ray
/// without depth, over `[near, far]` as well; merged in order. With `jitter`, every sample
/// then moves uniformly between the midpoints to its neighbours (the first and last keep their
/// outer end), one draw per sample from the ray's own stream of `seed` (the released code's
/// perturbation: a new draw every pass when the caller changes the seed).
pub(crate) fn sample_depths(ray: &Ray, index: usize, cfg: &RenderConfig, z: &mut [f64]) {
    let (nu, ns) = (cfg.n_uniform, cfg.n_surface);
    debug_assert_eq!(z.len(), nu + ns);
    let d = ray.depth_m as f64;
    let linspace = |a: f64, b: f64, n: usize, k: usize| {
        if n == 1 {
            0.5 * (a + b)
        } else {
            a + (b - a) * k as f64 / (n - 1) as f64
        }
    };
    let uniform = |k: usize| linspace(cfg.near_m, cfg.far_m, nu, k);
    let surf = |k: usize| {
        if d > 0.0 {
            linspace(d - cfg.surface_range_m, d + cfg.surface_range_m, ns, k).max(0.0)
        } else {
            linspace(cfg.near_m, cfg.far_m, ns, k)
        }
    };
    let (mut i, mut j) = (0, 0);
    for out in z.iter_mut() {
        if j >= ns || (i < nu && uniform(i) <= surf(j)) {
            *out = uniform(i);
            i += 1;
        } else {
            *out = surf(j);
            j += 1;
        }
    }
    if cfg.jitter {
        let mut rng = SplitMix64::new(cfg.seed, index as u64);
        let n = z.len();
        let mut prev = z[0];
        for k in 0..n {
            let here = z[k];
            let lo = if k == 0 { here } else { 0.5 * (prev + here) };
            let hi = if k + 1 == n { here } else { 0.5 * (here + z[k + 1]) };
            prev = here;
            z[k] = lo + (hi - lo) * rng.uniform();
        }
    }
}

/// Which loss band a sample belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Band {
    /// No SDF/free-space term (no depth, or behind `D + tr`).
    None,
    /// `z < D - tr`: free space, target s = 1.
    FreeSpace,
    /// `|z - D| < middle * tr`.
    Middle,
    /// `middle * tr <= |z - D| <= tr`.
    Tail,
}

/// The band of a sample at depth `z` on a ray with measured depth `d`.
#[inline(always)]
pub(crate) fn band(z: f64, d: f64, tr: f64, middle: f64) -> Band {
    if d <= 0.0 {
        Band::None
    } else if z < d - tr {
        Band::FreeSpace
    } else if (z - d).abs() < middle * tr {
        Band::Middle
    } else if (z - d).abs() <= tr {
        Band::Tail
    } else {
        Band::None
    }
}

/// Where a ray stands in the loss (the released code's per-ray filters, SPEC 10).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum RayRole {
    /// Ignored: weight 0, or (with `drop_outside_box`) its measured depth lies beyond the
    /// point where it leaves the map box. Rendered, no loss, not counted.
    Dropped,
    /// Counted in the colour term's denominator, no loss of its own: depth missing or not in
    /// `(0, far)`, or an outlier of the render.
    Counted,
    /// Every term.
    Valid,
}

/// Ray parameter (depth, the camera direction having z = 1) at which the ray from `origin`
/// along `dir` leaves the box `[min, max]` (`-inf` if it never is inside going forward).
pub(crate) fn box_exit(origin: [f64; 3], dir: [f64; 3], min: [f64; 3], max: [f64; 3]) -> f64 {
    let mut t_exit = f64::INFINITY;
    for k in 0..3 {
        let (a, b) = ((min[k] - origin[k]) / dir[k], (max[k] - origin[k]) / dir[k]);
        // A zero direction component gives +-inf (or NaN for an origin on the face: inside).
        let far = if a.is_nan() || b.is_nan() { f64::INFINITY } else { a.max(b) };
        t_exit = t_exit.min(far);
    }
    t_exit
}

/// The ray's role before the outlier test: dropped, or whether its depth is usable.
pub(crate) fn pre_role(
    ray: &Ray,
    pose: &Se3,
    bound: (&[f64; 3], &[f64; 3]),
    cfg: &RenderConfig,
    loss: &LossConfig,
) -> RayRole {
    if ray.weight <= 0.0 {
        return RayRole::Dropped;
    }
    let d = ray.depth_m as f64;
    if loss.drop_outside_box {
        let dir = pose.transform_vector(&rodyn_geom::Vec3::new(
            ray.dir_cam[0] as f64,
            ray.dir_cam[1] as f64,
            ray.dir_cam[2] as f64,
        ));
        let o = pose.translation;
        let t = box_exit([o.x, o.y, o.z], [dir.x, dir.y, dir.z], *bound.0, *bound.1);
        if !(t >= d) {
            return RayRole::Dropped;
        }
    }
    if d > 0.0 && d < cfg.far_m {
        RayRole::Valid
    } else {
        RayRole::Counted
    }
}

/// The outlier test's threshold: `factor` times the lower median (torch's) of the rays'
/// `|D - D^| / sqrt(V + 1e-10)`, infinite ratios (rays without a surface under
/// [`LossConfig::no_surface_outliers`](crate::LossConfig)) left out; `ratios` is reordered
/// and may be shortened.
pub(crate) fn outlier_threshold(ratios: &mut Vec<f32>, factor: f64) -> f32 {
    ratios.retain(|r| *r != f32::INFINITY);
    if ratios.is_empty() {
        return f32::INFINITY;
    }
    let mid = (ratios.len() - 1) / 2;
    let (_, m, _) = ratios.select_nth_unstable_by(mid, f32::total_cmp);
    (factor * *m as f64) as f32
}

/// `|D - D^| / sqrt(V + 1e-10)`, the ratio the outlier test compares; infinite for a ray
/// without a surface (no sign change of the SDF along it) if `no_surface_outliers`.
#[inline(always)]
pub(crate) fn outlier_ratio(depth_obs: f32, depth: f32, var: f32, surface: bool, no_surface_outliers: bool) -> f32 {
    if no_surface_outliers && !surface {
        return f32::INFINITY;
    }
    (depth_obs - depth).abs() / (var + 1e-10).sqrt()
}

/// Batch-level normalisation of the loss terms: the factor each term's per-element sum is
/// multiplied by (weight included). See [`LossConfig`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct LossNorms {
    /// Per `|C - C*|^2` of a ray.
    pub rgb: f64,
    /// Per depth residual term of a ray with depth.
    pub depth: f64,
    /// Per free-space sample.
    pub free_space: f64,
    /// Per middle-band sample.
    pub middle: f64,
    /// Per tail-band sample.
    pub tail: f64,
}

/// Samples of each band over the valid rays, and the ray counts.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(crate) struct BandCounts {
    pub(crate) free_space: usize,
    pub(crate) middle: usize,
    pub(crate) tail: usize,
    /// Rays in the colour term's denominator (valid + counted).
    pub(crate) counted_rays: usize,
    /// Valid rays.
    pub(crate) valid_rays: usize,
}

impl std::ops::AddAssign for BandCounts {
    fn add_assign(&mut self, o: Self) {
        self.free_space += o.free_space;
        self.middle += o.middle;
        self.tail += o.tail;
        self.counted_rays += o.counted_rays;
        self.valid_rays += o.valid_rays;
    }
}

impl BandCounts {
    /// Adds one valid ray's samples `z` (measured depth `d`).
    pub(crate) fn add_valid(&mut self, z: &[f64], d: f64, tr: f64, middle: f64) {
        self.valid_rays += 1;
        self.counted_rays += 1;
        for &zi in z {
            match band(zi, d, tr, middle) {
                Band::FreeSpace => self.free_space += 1,
                Band::Middle => self.middle += 1,
                Band::Tail => self.tail += 1,
                Band::None => {}
            }
        }
    }

    /// The per-element factors (see [`LossConfig`]).
    pub(crate) fn norms(&self, loss: &LossConfig, samples_per_ray: usize) -> LossNorms {
        let n_all = (self.free_space + self.middle + self.tail).max(1) as f64;
        let valid = self.valid_rays.max(1) as f64;
        let per_sample = 1.0 / (valid * samples_per_ray as f64);
        LossNorms {
            rgb: loss.rgb / (3.0 * self.counted_rays.max(1) as f64),
            depth: loss.depth / valid,
            free_space: loss.free_space * (1.0 - self.free_space as f64 / n_all) * per_sample,
            middle: loss.sdf_middle * (1.0 - self.middle as f64 / n_all) * per_sample,
            tail: loss.sdf_tail * (1.0 - self.tail as f64 / n_all) * per_sample,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ray(depth_m: f32) -> Ray {
        Ray { dir_cam: [0.0, 0.0, 1.0], pose: 0, rgb: [0.0; 3], depth_m, weight: 1.0 }
    }

    #[test]
    fn samples_are_sorted_and_cover_both_sets() {
        let cfg = RenderConfig::default();
        let mut z = vec![0.0; 85];
        sample_depths(&ray(1.3), 0, &cfg, &mut z);
        assert!(z.windows(2).all(|w| w[0] <= w[1]));
        assert_eq!((z[0], z[84]), (0.0, 5.0));
        let d = 1.3f32 as f64;
        let near = |v: f64| (v - d).abs() <= 0.25 + 1e-9;
        let uniform_near = (0..64).filter(|&k| near(5.0 * k as f64 / 63.0)).count();
        assert_eq!(z.iter().filter(|&&v| near(v)).count(), 21 + uniform_near);
        // No depth: both sets spread over [near, far] (64 + 21 linspace, as the code).
        sample_depths(&ray(0.0), 0, &cfg, &mut z);
        assert!(z.windows(2).all(|w| w[0] <= w[1]));
        assert_eq!(z.iter().filter(|&&v| v == 0.0).count(), 2);
        assert!((z[2] - 5.0 / 63.0).abs() < 1e-12 || (z[2] - 0.25).abs() < 1e-12);
    }

    #[test]
    fn jitter_moves_every_sample_within_its_midpoints() {
        let cfg = RenderConfig::default();
        let jit = RenderConfig { jitter: true, seed: 9, ..cfg.clone() };
        let (mut z, mut zj) = (vec![0.0; 85], vec![0.0; 85]);
        sample_depths(&ray(2.0), 5, &cfg, &mut z);
        sample_depths(&ray(2.0), 5, &jit, &mut zj);
        assert!(zj.windows(2).all(|w| w[0] <= w[1]));
        let moved = (0..85).filter(|&k| zj[k] != z[k]).count();
        assert!(moved >= 83, "{moved} of 85 moved");
        for k in 0..85 {
            let lo = if k == 0 { z[0] } else { 0.5 * (z[k - 1] + z[k]) };
            let hi = if k == 84 { z[84] } else { 0.5 * (z[k] + z[k + 1]) };
            assert!(zj[k] >= lo && zj[k] <= hi, "{k}: {} not in [{lo}, {hi}]", zj[k]);
        }
        // Same seed, same draw; another seed (the next pass), another draw.
        let mut again = vec![0.0; 85];
        sample_depths(&ray(2.0), 5, &jit, &mut again);
        assert_eq!(again, zj);
        sample_depths(&ray(2.0), 5, &RenderConfig { seed: 10, ..jit }, &mut again);
        assert_ne!(again, zj);
    }

    #[test]
    fn box_exit_and_roles() {
        let (min, max) = ([-1.0; 3], [1.0; 3]);
        assert!((box_exit([0.0; 3], [0.0, 0.0, 1.0], min, max) - 1.0).abs() < 1e-12);
        assert!((box_exit([0.0; 3], [0.5, 0.0, 1.0], min, max) - 1.0).abs() < 1e-12);
        assert!((box_exit([0.0; 3], [2.0, 0.0, 1.0], min, max) - 0.5).abs() < 1e-12);
        assert!(box_exit([0.0, 0.0, 3.0], [0.0, 0.0, 1.0], min, max) < 0.0);
        let cfg = RenderConfig::default();
        let loss = LossConfig::default();
        let pose = Se3::identity();
        let b = (&min, &max);
        assert_eq!(pre_role(&ray(0.9), &pose, b, &cfg, &loss), RayRole::Valid);
        assert_eq!(pre_role(&ray(1.2), &pose, b, &cfg, &loss), RayRole::Dropped);
        assert_eq!(pre_role(&ray(0.0), &pose, b, &cfg, &loss), RayRole::Counted);
        assert_eq!(pre_role(&Ray { weight: 0.0, ..ray(0.5) }, &pose, b, &cfg, &loss), RayRole::Dropped);
        let keep = LossConfig { drop_outside_box: false, ..loss };
        assert_eq!(pre_role(&ray(1.2), &pose, b, &cfg, &keep), RayRole::Valid);
        assert_eq!(pre_role(&ray(7.0), &pose, b, &cfg, &keep), RayRole::Counted);
        // torch's median of an even count is the lower one.
        let mut r = vec![4.0, 1.0, 3.0, 2.0];
        assert_eq!(outlier_threshold(&mut r, 6.0), 12.0);
        // Rays without a surface (infinite ratios) stay out of the median.
        let mut r = vec![f32::INFINITY, 4.0, f32::INFINITY, 1.0, 3.0, f32::INFINITY];
        assert_eq!(outlier_threshold(&mut r, 6.0), 18.0);
        assert_eq!(outlier_threshold(&mut vec![f32::INFINITY], 6.0), f32::INFINITY);
        assert_eq!(outlier_ratio(2.0, 0.0, 0.0, false, true), f32::INFINITY);
        assert_eq!(outlier_ratio(2.0, 1.0, 0.0, false, false), 1.0 / 1e-5);
        assert_eq!(outlier_ratio(2.0, 1.0, 0.25, true, true), 2.0);
    }
}
