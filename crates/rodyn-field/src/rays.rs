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

/// Writes the sorted sample depths of ray `index` into `z` (length `samples_per_ray`):
/// uniform in `[near, far]` (stratified jitter if enabled) merged with evenly spaced samples in
/// `[D - range, D + range]`; rays without depth get only uniform samples.
pub(crate) fn sample_depths(ray: &Ray, index: usize, cfg: &RenderConfig, z: &mut [f64]) {
    let n = cfg.samples_per_ray();
    debug_assert_eq!(z.len(), n);
    let d = ray.depth_m as f64;
    let nu = if d > 0.0 { cfg.n_uniform } else { n };
    let mut rng = cfg.jitter.then(|| SplitMix64::new(cfg.seed, index as u64));
    let step = (cfg.far_m - cfg.near_m) / nu as f64;
    let mut uniform = [0.0f64; 512];
    let uniform = &mut uniform[..nu.min(512)];
    for (k, u) in uniform.iter_mut().enumerate() {
        *u = match rng.as_mut() {
            Some(g) => cfg.near_m + step * (k as f64 + g.uniform()),
            // Evenly spaced over [near, far] inclusive, as linspace.
            None => cfg.near_m + (cfg.far_m - cfg.near_m) * k as f64 / (nu - 1) as f64,
        };
    }
    if nu == n {
        z.copy_from_slice(uniform);
        return;
    }
    let ns = cfg.n_surface;
    let surf = |k: usize| {
        let t = if ns == 1 { 0.5 } else { k as f64 / (ns - 1) as f64 };
        (d - cfg.surface_range_m + 2.0 * cfg.surface_range_m * t).max(0.0)
    };
    let (mut i, mut j) = (0, 0);
    for out in z.iter_mut() {
        if j >= ns || (i < nu && uniform[i] <= surf(j)) {
            *out = uniform[i];
            i += 1;
        } else {
            *out = surf(j);
            j += 1;
        }
    }
}

/// Which loss band a sample belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Band {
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

/// Batch-level normalisation of the loss terms: the factor each term's per-element sum is
/// multiplied by (weight included). See [`LossConfig`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossNorms {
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

/// Counts the bands over the batch and returns the per-element factors.
pub(crate) fn loss_norms(batch: &RayBatch, cfg: &RenderConfig, loss: &LossConfig, tr: f64) -> LossNorms {
    let s = cfg.samples_per_ray();
    let mut z = vec![0.0; s];
    let (mut n_fs, mut n_mid, mut n_tail, mut n_d) = (0usize, 0usize, 0usize, 0usize);
    for (i, r) in batch.rays.iter().enumerate() {
        if r.depth_m <= 0.0 || r.weight <= 0.0 {
            continue;
        }
        n_d += 1;
        sample_depths(r, i, cfg, &mut z);
        for &zi in &z {
            match band(zi, r.depth_m as f64, tr, loss.middle_band) {
                Band::FreeSpace => n_fs += 1,
                Band::Middle => n_mid += 1,
                Band::Tail => n_tail += 1,
                Band::None => {}
            }
        }
    }
    let n_rays = batch.rays.len() as f64;
    let n_all = (n_fs + n_mid + n_tail).max(1) as f64;
    let per_sample = 1.0 / (n_rays * s as f64);
    LossNorms {
        rgb: loss.rgb / (3.0 * n_rays),
        depth: if n_d > 0 { loss.depth / n_d as f64 } else { 0.0 },
        free_space: loss.free_space * (1.0 - n_fs as f64 / n_all) * per_sample,
        middle: loss.sdf_middle * (1.0 - n_mid as f64 / n_all) * per_sample,
        tail: loss.sdf_tail * (1.0 - n_tail as f64 / n_all) * per_sample,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_are_sorted_and_cover_both_sets() {
        let cfg = RenderConfig::default();
        let ray = Ray { dir_cam: [0.0, 0.0, 1.0], pose: 0, rgb: [0.0; 3], depth_m: 1.3, weight: 1.0 };
        let mut z = vec![0.0; 85];
        sample_depths(&ray, 0, &cfg, &mut z);
        assert!(z.windows(2).all(|w| w[0] <= w[1]));
        assert_eq!(z[0], 0.0);
        assert_eq!(z[84], 5.0);
        let d = 1.3f32 as f64;
        let near = |v: f64| (v - d).abs() <= 0.25 + 1e-9;
        let uniform_near = (0..64).filter(|&k| near(5.0 * k as f64 / 63.0)).count();
        assert_eq!(z.iter().filter(|&&v| near(v)).count(), 21 + uniform_near);
        let jitter = RenderConfig { jitter: true, seed: 9, ..cfg.clone() };
        let mut z2 = vec![0.0; 85];
        sample_depths(&ray, 5, &jitter, &mut z2);
        assert!(z2.windows(2).all(|w| w[0] <= w[1]) && z2 != z);
        let mut z3 = vec![0.0; 85];
        sample_depths(&ray, 5, &jitter, &mut z3);
        assert_eq!(z2, z3);
        let no_depth = Ray { depth_m: 0.0, ..ray };
        sample_depths(&no_depth, 0, &cfg, &mut z);
        assert!((z[1] - 5.0 / 84.0).abs() < 1e-12);
    }
}
