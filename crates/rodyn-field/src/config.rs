//! Configuration of the map, the renderer and the losses (SPEC sections 1-3).

use crate::FieldError;

/// Levels of the hash grid (fixed: the decoder input width depends on it).
pub const LEVELS: usize = 16;
/// Features per level (fixed).
pub const FEATURES: usize = 2;
/// Grid feature width, `LEVELS * FEATURES`.
pub const GRID_DIM: usize = LEVELS * FEATURES;
/// OneBlob bins per axis (fixed).
pub const BINS: usize = 16;
/// OneBlob width, `3 * BINS`.
pub const ENC_DIM: usize = 3 * BINS;
/// Hidden width of both decoders (fixed).
pub const HIDDEN: usize = 32;
/// Geometry decoder outputs: SDF + 15 geometry features.
pub const GEO_OUT: usize = 16;
/// Geometry decoder input width.
pub const GEO_IN: usize = ENC_DIM + GRID_DIM;
/// Colour decoder input width: OneBlob + 15 geometry features.
pub const COL_IN: usize = ENC_DIM + GEO_OUT - 1;

/// The scene box in world coordinates, metres. A point maps to `(p - min) / (max - min)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SceneBox {
    /// Lower corner.
    pub min: [f64; 3],
    /// Upper corner.
    pub max: [f64; 3],
}

impl SceneBox {
    /// Checks that the box is finite and non-degenerate.
    pub fn validate(&self) -> Result<(), FieldError> {
        for k in 0..3 {
            if !(self.min[k].is_finite() && self.max[k].is_finite() && self.max[k] > self.min[k]) {
                return Err(FieldError::Config {
                    field: "bound",
                    message: format!(
                        "axis {k}: min {} / max {} must be finite with max > min",
                        self.min[k], self.max[k]
                    ),
                });
            }
        }
        Ok(())
    }

    /// Largest side length, metres.
    pub fn max_extent(&self) -> f64 {
        (0..3).map(|k| self.max[k] - self.min[k]).fold(0.0, f64::max)
    }
}

/// The hash-grid map (SPEC section 1).
#[derive(Clone, Debug, PartialEq)]
pub struct FieldConfig {
    /// log2 of the table size per level (16: 65,536 entries, as Co-SLAM).
    pub log2_table_size: u32,
    /// Coarsest level resolution (16).
    pub base_resolution: f64,
    /// Finest voxel size in metres: the finest resolution is `max extent / finest_voxel_m`
    /// (0.02 m).
    pub finest_voxel_m: f64,
    /// SDF truncation `tr` in metres (0.05); the decoder's SDF is in units of `tr`.
    pub truncation_m: f64,
    /// Seed of the parameter initialisation.
    pub seed: u64,
}

impl Default for FieldConfig {
    fn default() -> Self {
        Self { log2_table_size: 16, base_resolution: 16.0, finest_voxel_m: 0.02, truncation_m: 0.05, seed: 0 }
    }
}

impl FieldConfig {
    /// Checks every value.
    pub fn validate(&self) -> Result<(), FieldError> {
        if !(4..=24).contains(&self.log2_table_size) {
            return Err(FieldError::Config {
                field: "log2_table_size",
                message: format!("{} is outside 4..=24", self.log2_table_size),
            });
        }
        let pos = |field, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(FieldError::Config { field, message: format!("{v} must be a positive number") })
            }
        };
        if !(self.base_resolution.is_finite() && (2.0..=65536.0).contains(&self.base_resolution)) {
            return Err(FieldError::Config {
                field: "base_resolution",
                message: format!(
                    "{} must be in 2..=65536 (cells per side of the coarsest level)",
                    self.base_resolution
                ),
            });
        }
        pos("finest_voxel_m", self.finest_voxel_m)?;
        if self.finest_voxel_m < 1e-4 {
            return Err(FieldError::Config {
                field: "finest_voxel_m",
                message: format!("{} m: at least 1e-4 (0.1 mm, finer than any depth sensor)", self.finest_voxel_m),
            });
        }
        pos("truncation_m", self.truncation_m)
    }
}

/// How rays are sampled and rendered (SPEC section 2).
#[derive(Clone, Debug, PartialEq)]
pub struct RenderConfig {
    /// Uniform samples in `[near_m, far_m]` (64).
    pub n_uniform: usize,
    /// Samples evenly spaced in `[D - surface_range_m, D + surface_range_m]` around the
    /// measured depth (21); rays without depth get `n_uniform + n_surface` uniform samples.
    pub n_surface: usize,
    /// Near plane, metres along the camera z axis (0).
    pub near_m: f64,
    /// Far plane, metres (5).
    pub far_m: f64,
    /// Half width of the near-surface interval, metres (0.25).
    pub surface_range_m: f64,
    /// Jitter every sample uniformly between the midpoints to its neighbours (the released
    /// code does it in every pass, tracking included: with the ~+-4 mm weight bell, a fixed comb
    /// renders a ray well only when a sample happens to sit near its zero crossing).
    pub jitter: bool,
    /// Seed of the jitter (each ray draws from its own stream: thread-count independent);
    /// change it every pass for new draws.
    pub seed: u64,
    /// Weights of a ray whose SDF never changes sign.
    pub no_crossing: NoCrossing,
    /// Sharpness `k` of the weight bell `sigmoid(k s) sigmoid(-k s)`, with `s` the decoder's
    /// SDF in units of `tr`. Co-SLAM/RoDyn code divides by `tr` once more: `k = 1 / tr = 20`
    /// (default). `k = 1` is SPEC section 2 read literally; it leaves free-space samples
    /// (target `s = 1`) 79% of the peak weight, and in the sphere fitting test it biased
    /// rendered depth ~0.5 m towards the camera, so it is only an option.
    pub bell_sharpness: f64,
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self {
            n_uniform: 64,
            n_surface: 21,
            near_m: 0.0,
            far_m: 5.0,
            surface_range_m: 0.25,
            jitter: false,
            seed: 0,
            no_crossing: NoCrossing::FirstSamples,
            bell_sharpness: 20.0,
        }
    }
}

impl RenderConfig {
    /// Samples per ray.
    pub fn samples_per_ray(&self) -> usize {
        self.n_uniform + self.n_surface
    }

    /// Checks every value.
    pub fn validate(&self) -> Result<(), FieldError> {
        if self.samples_per_ray() > crate::MAX_SAMPLES {
            return Err(FieldError::Config {
                field: "n_uniform + n_surface",
                message: format!("{} samples per ray, at most {}", self.samples_per_ray(), crate::MAX_SAMPLES),
            });
        }
        if self.n_uniform < 2 {
            return Err(FieldError::Config {
                field: "n_uniform",
                message: format!("{} must be at least 2", self.n_uniform),
            });
        }
        if !(self.near_m.is_finite() && self.far_m.is_finite() && self.near_m >= 0.0 && self.far_m > self.near_m) {
            return Err(FieldError::Config {
                field: "near_m/far_m",
                message: format!("need 0 <= near ({}) < far ({})", self.near_m, self.far_m),
            });
        }
        if !(self.bell_sharpness.is_finite() && self.bell_sharpness > 0.0) {
            return Err(FieldError::Config {
                field: "bell_sharpness",
                message: format!("{} must be positive", self.bell_sharpness),
            });
        }
        if !(self.surface_range_m.is_finite() && self.surface_range_m >= 0.0) {
            return Err(FieldError::Config {
                field: "surface_range_m",
                message: format!("{} must be >= 0", self.surface_range_m),
            });
        }
        Ok(())
    }
}

/// What a ray whose SDF has no sign change renders from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum NoCrossing {
    /// Only the samples with `z < z_0 + tr` (the released code: the argmax of an all-false
    /// mask is 0, so its truncation starts at the first sample).
    #[default]
    FirstSamples,
    /// Every sample.
    AllSamples,
}

/// Form of the depth loss.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum DepthLoss {
    /// `(D^ - D)^2` (the reference code).
    #[default]
    Plain,
    /// `(D^ - D)^2 / (V + eps)` (the paper).
    VarianceNormalised,
}

/// Loss weights (SPEC section 3, TUM values) and the per-ray filters of the released code.
///
/// Rays first get a role: dropped (weight 0, or with `drop_outside_box` a measured depth
/// beyond the point where the ray leaves the map box), valid (depth in `(0, far)` and, with
/// `outlier_factor = Some(k)`, `|D - D^| / sqrt(V + 1e-10) < k * median` of that ratio over
/// the non-dropped rays of the batch, on the current render), or counted (the rest). With `N_c`
/// the counted + valid rays, `N_v` the valid ones, `S` samples per ray, `n_fs`, `n_mid`,
/// `n_tail` the counts of free-space, middle-band and tail-band samples over the valid rays,
/// `n = n_fs + n_mid + n_tail`, and sums over valid rays only:
/// - `rgb * 1/(3 N_c) sum_r |C_r - C*_r|^2`
/// - `depth * 1/N_v sum_r (D^_r - D_r)^2` (optionally `/ (V_r + variance_eps)`)
/// - `free_space * (1 - n_fs/n) * 1/(N_v S) sum_{z < D - tr} (s - 1)^2`
/// - `sdf_middle * (1 - n_mid/n) * 1/(N_v S) sum_{|z - D| < 0.4 tr} (z + s tr - D)^2`
/// - `sdf_tail * (1 - n_tail/n) * 1/(N_v S) sum_{0.4 tr <= |z - D| <= tr} (z + s tr - D)^2`
///
/// These are the released code's denominators (torch means over the filtered tensors:
/// `term * (1 - n_band/n_total) * mean over all samples`), with the SDF band split in two as
/// the paper does. Every ray's terms are multiplied by its `weight`.
#[derive(Clone, Debug, PartialEq)]
pub struct LossConfig {
    /// Colour weight (1).
    pub rgb: f64,
    /// Depth weight (0.1).
    pub depth: f64,
    /// Depth loss form.
    pub depth_form: DepthLoss,
    /// Added to the variance in the variance-normalised depth loss, m^2 (1e-4).
    pub variance_eps: f64,
    /// Free-space weight (10).
    pub free_space: f64,
    /// Middle SDF band weight (2000, paper).
    pub sdf_middle: f64,
    /// Tail SDF band weight (500, paper).
    pub sdf_tail: f64,
    /// Middle band half width as a fraction of `tr` (0.4).
    pub middle_band: f64,
    /// Drop rays whose measured depth lies beyond the point where they leave the map box (the
    /// code; true).
    pub drop_outside_box: bool,
    /// Outlier test factor `k` (the code: 6); `None` keeps every ray with usable depth.
    pub outlier_factor: Option<f64>,
    /// With the outlier test: a ray along which the SDF never changes sign (the map has no
    /// surface there, e.g. space not mapped yet) is an outlier and stays out of the median.
    /// The code (false) ranks such a ray by its ratio like any other; it renders ~0 depth with
    /// ~0 variance, so its ratio is huge, and once such rays are over half the batch the median
    /// lands among them and the test passes every ray.
    pub no_surface_outliers: bool,
}

impl Default for LossConfig {
    fn default() -> Self {
        Self {
            rgb: 1.0,
            depth: 0.1,
            depth_form: DepthLoss::Plain,
            variance_eps: 1e-4,
            free_space: 10.0,
            sdf_middle: 2000.0,
            sdf_tail: 500.0,
            middle_band: 0.4,
            drop_outside_box: true,
            outlier_factor: Some(6.0),
            no_surface_outliers: false,
        }
    }
}

impl LossConfig {
    /// Checks every value: weights finite and >= 0, `variance_eps` > 0, `middle_band` in
    /// (0, 1]; the error names the field.
    pub fn validate(&self) -> Result<(), FieldError> {
        for (field, v) in [
            ("loss.rgb", self.rgb),
            ("loss.depth", self.depth),
            ("loss.free_space", self.free_space),
            ("loss.sdf_middle", self.sdf_middle),
            ("loss.sdf_tail", self.sdf_tail),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(FieldError::Config { field, message: format!("{v} must be a weight >= 0") });
            }
        }
        if !(self.variance_eps.is_finite() && self.variance_eps > 0.0) {
            return Err(FieldError::Config {
                field: "loss.variance_eps",
                message: format!("{} must be > 0", self.variance_eps),
            });
        }
        if let Some(k) = self.outlier_factor {
            if !(k.is_finite() && k > 0.0) {
                return Err(FieldError::Config {
                    field: "loss.outlier_factor",
                    message: format!("{k} must be a positive factor (or none)"),
                });
            }
        }
        if !(self.middle_band.is_finite() && self.middle_band > 0.0 && self.middle_band <= 1.0) {
            return Err(FieldError::Config {
                field: "loss.middle_band",
                message: format!("{} must be in (0, 1] (a fraction of the truncation)", self.middle_band),
            });
        }
        Ok(())
    }
}

/// What a pass computes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Forward only: rendered colour/depth/variance and the loss.
    Render,
    /// Tracking: loss and the pose gradients only (no weight gradients, no table scatter).
    Track,
    /// Mapping: loss and every gradient (table, decoders, poses).
    Map,
    /// Mapping on the free-space and SDF band terms alone (the truncated signed distance
    /// along each ray is known from its depth): every gradient of those terms, no rendering,
    /// no colour, no outlier test; only samples in front of `D + tr` are evaluated. The
    /// results are those of [`Mode::Map`] with `rgb = depth = 0` and `outlier_factor = None`;
    /// renders are zeros.
    Fit,
}

impl Mode {
    /// Whether the pass fills the parameter gradient (Map and Fit).
    pub fn updates_map(self) -> bool {
        matches!(self, Mode::Map | Mode::Fit)
    }
}
