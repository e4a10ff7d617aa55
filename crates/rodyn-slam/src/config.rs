//! The SLAM configuration: one serde struct per subsystem, every field documented with its unit
//! and the value's origin (the released RoDyn-SLAM code's TUM config unless said otherwise),
//! unknown keys refused. Presets are TOML files in `presets/` that override the defaults.
//!
//! A field marked `#[serde(skip)]` (here and in the nested rodyn-vision configs) is a parameter
//! of the code, not a setting: a run holds it at its default, a file that sets it is refused, and
//! programs and tests may still set it (`SlamConfig::validate` checks it as any field).

use crate::SlamError;
use serde::{Deserialize, Serialize};

/// Everything a run needs besides the frames and the camera.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SlamConfig {
    /// Seed of every random choice (ray sampling, jitter, lattices, map initialisation, the
    /// motion mask's RANSAC fits).
    pub seed: u64,
    /// Worker threads of the map engine (0: all of rayon's pool).
    pub threads: usize,
    /// Image preparation.
    pub preprocess: PreprocessConfig,
    /// The neural map.
    pub map: MapConfig,
    /// Ray sampling and rendering.
    pub render: RenderSettings,
    /// Loss weights and filters.
    pub loss: LossSettings,
    /// Per-frame tracking.
    pub tracking: TrackingConfig,
    /// Edge-warp tracking (first stage of every frame's tracking).
    pub edge: EdgeConfig,
    /// Motion masks.
    pub motion: MotionConfig,
    /// Keyframes and bundle adjustment.
    pub mapping: MappingConfig,
    /// Mesh extraction.
    pub mesh: MeshConfig,
}

/// A dataset's settings: the released code's config for it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Preset {
    /// TUM RGB-D (`configs/Tum/tum.yaml`).
    Tum,
    /// Bonn RGB-D Dynamic (`configs/BONN/bonn.yaml`).
    Bonn,
    /// rodyn's synthetic scenes (TUM settings; exact intrinsics, no distortion).
    Synthetic,
}

/// The `fast` profile's overrides (`presets/fast.toml`), applied on top of a dataset preset.
pub const FAST_PROFILE: &str = include_str!("../presets/fast.toml");

impl Preset {
    /// Every preset, for help texts.
    pub const ALL: [Preset; 3] = [Preset::Tum, Preset::Bonn, Preset::Synthetic];

    /// Its name.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Tum => "tum",
            Preset::Bonn => "bonn",
            Preset::Synthetic => "synthetic",
        }
    }

    /// The preset called `name`.
    pub fn from_name(name: &str) -> Result<Self, SlamError> {
        Self::ALL.into_iter().find(|p| p.name() == name).ok_or_else(|| SlamError::Config {
            field: "preset".into(),
            message: format!("unknown preset `{name}` (expected one of {})", Self::ALL.map(|p| p.name()).join(", ")),
        })
    }

    /// The preset's TOML (overrides of the defaults).
    pub fn toml(self) -> &'static str {
        match self {
            Preset::Tum => include_str!("../presets/tum.toml"),
            Preset::Bonn => include_str!("../presets/bonn.toml"),
            Preset::Synthetic => include_str!("../presets/synthetic.toml"),
        }
    }
}

impl SlamConfig {
    /// The configuration of `preset`.
    pub fn preset(preset: Preset) -> Result<Self, SlamError> {
        Self::from_toml(preset.toml(), &format!("preset {}", preset.name()))
    }

    /// `preset`, then (with `fast`) the fast profile, then the user's TOML (`(text, origin)`).
    pub fn resolve(preset: Preset, fast: bool, user: Option<(&str, &str)>) -> Result<Self, SlamError> {
        let mut cfg = Self::preset(preset)?;
        if fast {
            cfg = Self::overlay(&cfg, FAST_PROFILE, "profile fast")?;
        }
        if let Some((text, origin)) = user {
            cfg = Self::overlay(&cfg, text, origin)?;
        }
        Ok(cfg)
    }

    /// Parses a TOML configuration (`origin` names it in errors: a file path, a preset) and
    /// validates it. Keys not given keep their defaults; unknown keys are errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, SlamError> {
        let cfg: SlamConfig =
            toml::from_str(text).map_err(|e| SlamError::Config { field: origin.into(), message: e.to_string() })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// `base` with the keys of the TOML `text` applied on top (a preset, then a user file).
    pub fn overlay(base: &SlamConfig, text: &str, origin: &str) -> Result<Self, SlamError> {
        let mut merged = toml::Value::try_from(base)
            .map_err(|e| SlamError::Config { field: origin.into(), message: e.to_string() })?;
        let top: toml::Value =
            toml::from_str(text).map_err(|e| SlamError::Config { field: origin.into(), message: e.to_string() })?;
        merge(&mut merged, top);
        let cfg: SlamConfig = merged
            .try_into()
            .map_err(|e: toml::de::Error| SlamError::Config { field: origin.into(), message: e.to_string() })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The resolved configuration as TOML (what `--config` reads back).
    pub fn to_toml(&self) -> Result<String, SlamError> {
        toml::to_string(self).map_err(|e| SlamError::Config { field: "configuration".into(), message: e.to_string() })
    }

    /// Checks every value; the error names the field (`section.key`) and what was expected.
    pub fn validate(&self) -> Result<(), SlamError> {
        if self.threads > 1024 {
            return Err(bad("threads", format!("{} workers: at most 1024 (0 = all cores)", self.threads)));
        }
        if self.seed > i64::MAX as u64 {
            return Err(bad("seed", format!("{} does not fit TOML's integers (at most {})", self.seed, i64::MAX)));
        }
        let p = &self.preprocess;
        if !(p.scale.is_finite() && p.scale > 0.0 && p.scale <= 4.0) {
            return Err(bad("preprocess.scale", format!("{} must be in (0, 4]", p.scale)));
        }
        if p.crop_px > 4096 || p.mask_dilation_px > 256 {
            return Err(bad(
                "preprocess.crop_px/mask_dilation_px",
                format!("{} / {} px: too large", p.crop_px, p.mask_dilation_px),
            ));
        }
        let m = &self.map;
        if !(4..=24).contains(&m.log2_table_size) {
            return Err(bad("map.log2_table_size", format!("{} is outside 4..=24", m.log2_table_size)));
        }
        positive("map.base_resolution", m.base_resolution)?;
        positive("map.finest_voxel_m", m.finest_voxel_m)?;
        if !(2.0..=65536.0).contains(&m.base_resolution) {
            return Err(bad(
                "map.base_resolution",
                format!("{}: cells per side of the coarsest level, 2..=65536", m.base_resolution),
            ));
        }
        if m.finest_voxel_m < 1e-4 {
            return Err(bad("map.finest_voxel_m", format!("{} m: at least 1e-4 (0.1 mm)", m.finest_voxel_m)));
        }
        positive("map.truncation_m", m.truncation_m)?;
        non_negative("map.box_margin_m", m.box_margin_m)?;
        non_negative("map.box_reach_m", m.box_reach_m)?;
        if let Some([lo, hi]) = m.bounds_m {
            for k in 0..3 {
                if !(lo[k].is_finite() && hi[k].is_finite() && hi[k] > lo[k]) {
                    return Err(bad(
                        "map.bounds_m",
                        format!("axis {k}: {} .. {} must be finite with max > min", lo[k], hi[k]),
                    ));
                }
            }
        }
        let r = &self.render;
        if r.n_uniform < 2 || r.n_uniform + r.n_surface > rodyn_field::MAX_SAMPLES {
            return Err(bad(
                "render.n_uniform/n_surface",
                format!(
                    "{} + {}: need n_uniform >= 2 and at most {} samples",
                    r.n_uniform,
                    r.n_surface,
                    rodyn_field::MAX_SAMPLES
                ),
            ));
        }
        non_negative("render.near_m", r.near_m)?;
        if !(r.far_m.is_finite() && r.far_m > r.near_m) {
            return Err(bad("render.far_m", format!("{} m must exceed the near plane ({} m)", r.far_m, r.near_m)));
        }
        non_negative("render.surface_range_m", r.surface_range_m)?;
        let l = &self.loss;
        for (f, v) in [
            ("loss.rgb", l.rgb),
            ("loss.depth", l.depth),
            ("loss.free_space", l.free_space),
            ("loss.sdf_middle", l.sdf_middle),
            ("loss.sdf_tail", l.sdf_tail),
        ] {
            non_negative(f, v)?;
        }
        non_negative("loss.outlier_factor", l.outlier_factor)?;
        let t = &self.tracking;
        positive_usize("tracking.rays", t.rays)?;
        positive("tracking.lr_rotation", t.lr_rotation)?;
        positive("tracking.lr_translation", t.lr_translation)?;
        let mp = &self.mapping;
        positive_usize("mapping.keyframe_every", mp.keyframe_every)?;
        positive_usize("mapping.rays", mp.rays)?;
        positive_usize("mapping.keyframe_rays", mp.keyframe_rays)?;
        positive_usize("mapping.first_frame_rays", mp.first_frame_rays)?;
        positive_usize("mapping.pose_step_every", mp.pose_step_every)?;
        positive_usize("mapping.smoothness_every", mp.smoothness_every)?;
        positive("mapping.lr", mp.lr)?;
        non_negative("mapping.pose_lr", mp.pose_lr)?;
        non_negative("mapping.smoothness_weight", mp.smoothness_weight)?;
        positive_usize("motion.window", self.motion.window)?;
        positive_usize("motion.min_windows", self.motion.min_windows)?;
        self.motion.depth.validate().map_err(|err| bad("motion.depth", err.to_string()))?;
        self.motion.carry_depth.validate().map_err(|err| bad("motion.carry_depth", err.to_string()))?;
        let mc = &self.motion.map_check;
        if !(mc.sdf_tolerance > 0.0 && mc.sdf_tolerance < 1.0) {
            return Err(bad(
                "motion.map_check.sdf_tolerance",
                format!("{} must be in (0, 1) (units of the truncation; free space is 1)", mc.sdf_tolerance),
            ));
        }
        if !(mc.static_share > 0.0 && mc.static_share <= 1.0) {
            return Err(bad("motion.map_check.static_share", format!("{} must be in (0, 1]", mc.static_share)));
        }
        positive_usize("motion.grid.stride_px", self.motion.grid.stride_px)?;
        non_negative("motion.grid.depth_step_rel", self.motion.grid.depth_step_rel)?;
        non_negative("motion.map_check.witness_rel", mc.witness_rel)?;
        non_negative("motion.map_check.witness_abs_m", mc.witness_abs_m)?;
        positive("motion.trim.tolerance_m", self.motion.trim.tolerance_m)?;
        let sc = &self.motion.seen;
        if !(sc.voxel_m.is_finite() && sc.voxel_m >= 0.005) {
            return Err(bad("motion.seen.voxel_m", format!("{} must be at least 0.005 m", sc.voxel_m)));
        }
        positive_usize("motion.seen.carve_stride_px", sc.carve_stride_px)?;
        positive_usize("motion.seen.min_points", sc.min_points)?;
        beta("motion.seen.margin_rel", sc.margin_rel)?;
        non_negative("motion.seen.margin_m", sc.margin_m)?;
        keyframe_count("motion.seen.min_keyframes", sc.min_keyframes)?;
        keyframe_count("motion.seen.static_keyframes", sc.static_keyframes)?;
        keyframe_count("motion.seen.static_after", sc.static_after)?;
        beta("motion.min_region_share", self.motion.min_region_share)?;
        if self.motion.trim.radius_px > 256 {
            return Err(bad(
                "motion.trim.radius_px",
                format!("{} px: too large (at most 256)", self.motion.trim.radius_px),
            ));
        }
        let e = &self.edge;
        e.canny.validate().map_err(|err| bad("edge.canny", err.to_string()))?;
        positive("edge.lr_rotation", e.lr_rotation)?;
        positive("edge.lr_translation", e.lr_translation)?;
        positive("edge.huber_delta_px", e.huber_delta_px)?;
        positive("edge.max_residual_px", e.max_residual_px)?;
        if !e.enabled && matches!(self.tracking.keyframe_align, KeyframeAlign::Edges | KeyframeAlign::EdgesAndDepth) {
            return Err(bad(
                "tracking.keyframe_align",
                "the alignment's edge term needs the keyframe's edges: set edge.enabled = true, or keyframe_align = \"depth\" or \"off\"".into(),
            ));
        }
        if !(self.mesh.voxel_m.is_finite() && self.mesh.voxel_m >= 1e-3) {
            return Err(bad("mesh.voxel_m", format!("{} must be at least 0.001 m", self.mesh.voxel_m)));
        }
        positive("mesh.skip_abs_sdf", self.mesh.skip_abs_sdf)?;
        // The map engine's own checks, with its field names.
        self.render_config(0).validate().map_err(SlamError::Field)?;
        self.loss_config().validate().map_err(SlamError::Field)?;
        self.field_config().validate().map_err(SlamError::Field)?;
        Ok(())
    }

    /// The map engine's configuration of the field.
    pub fn field_config(&self) -> rodyn_field::FieldConfig {
        let m = &self.map;
        rodyn_field::FieldConfig {
            log2_table_size: m.log2_table_size,
            base_resolution: m.base_resolution,
            finest_voxel_m: m.finest_voxel_m,
            truncation_m: m.truncation_m,
            seed: self.seed,
        }
    }

    /// The map engine's render configuration, jitter drawn from `seed`.
    pub fn render_config(&self, seed: u64) -> rodyn_field::RenderConfig {
        let r = &self.render;
        rodyn_field::RenderConfig {
            n_uniform: r.n_uniform,
            n_surface: r.n_surface,
            near_m: r.near_m,
            far_m: r.far_m,
            surface_range_m: r.surface_range_m,
            // Every sample jittered, a new draw every pass (the code's).
            jitter: true,
            seed,
            // A ray without a sign change renders from the samples before `z_0 + tr` (the code's).
            no_crossing: rodyn_field::NoCrossing::FirstSamples,
            // The weight bell's sharpness is 1 / truncation (the code's).
            bell_sharpness: 1.0 / self.map.truncation_m,
        }
    }

    /// The map engine's loss configuration.
    pub fn loss_config(&self) -> rodyn_field::LossConfig {
        let l = &self.loss;
        rodyn_field::LossConfig {
            rgb: l.rgb,
            depth: l.depth,
            depth_form: match l.depth_form {
                DepthForm::Plain => rodyn_field::DepthLoss::Plain,
                DepthForm::VarianceNormalised => rodyn_field::DepthLoss::VarianceNormalised,
            },
            variance_eps: 1e-4,
            free_space: l.free_space,
            sdf_middle: l.sdf_middle,
            sdf_tail: l.sdf_tail,
            middle_band: 0.4,
            drop_outside_box: l.drop_outside_box,
            outlier_factor: (l.outlier_factor > 0.0).then_some(l.outlier_factor),
            // The code's test in mapping; tracking leaves rays without a surface out of it.
            no_surface_outliers: false,
        }
    }
}

/// Overlays `top` onto `base` table by table.
fn merge(base: &mut toml::Value, top: toml::Value) {
    match (base, top) {
        (toml::Value::Table(b), toml::Value::Table(t)) => {
            for (k, v) in t {
                match b.get_mut(&k) {
                    Some(slot) => merge(slot, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (b, t) => *b = t,
    }
}

fn bad(field: &str, message: String) -> SlamError {
    SlamError::Config { field: field.into(), message }
}

fn positive(field: &str, v: f64) -> Result<(), SlamError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(bad(field, format!("{v} must be a positive number")))
    }
}

fn non_negative(field: &str, v: f64) -> Result<(), SlamError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(bad(field, format!("{v} must be a number >= 0")))
    }
}

fn positive_usize(field: &str, v: usize) -> Result<(), SlamError> {
    if v > 0 {
        Ok(())
    } else {
        Err(bad(field, "must be at least 1".into()))
    }
}

/// A count of keyframes in the seen-through record (its counters are 8-bit): 1..=255.
fn keyframe_count(field: &str, v: usize) -> Result<(), SlamError> {
    if (1..=255).contains(&v) {
        Ok(())
    } else {
        Err(bad(field, format!("{v} must be in 1..=255")))
    }
}

fn beta(field: &str, v: f64) -> Result<(), SlamError> {
    if v.is_finite() && (0.0..1.0).contains(&v) {
        Ok(())
    } else {
        Err(bad(field, format!("{v} must be in [0, 1)")))
    }
}

/// Image preparation (SPEC 7 and 10).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PreprocessConfig {
    /// Undistort the colour image (the code: colour only; depth is used as recorded).
    pub undistort: bool,
    /// Resize factor before cropping (0.8: 640x480 -> 512x384, the code).
    pub scale: f64,
    /// Pixels cropped from every side after resizing (8).
    pub crop_px: usize,
    /// Dilation of the motion mask, pixels (disk radius; 0 = none).
    pub mask_dilation_px: usize,
}

impl Default for PreprocessConfig {
    fn default() -> Self {
        Self { undistort: true, scale: 0.8, crop_px: 8, mask_dilation_px: 4 }
    }
}

/// The neural map (SPEC 1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MapConfig {
    /// log2 of the hash table size per level (16).
    pub log2_table_size: u32,
    /// Coarsest grid resolution (16).
    pub base_resolution: f64,
    /// Finest voxel, metres (0.02): finest resolution = largest box side / this.
    pub finest_voxel_m: f64,
    /// SDF truncation, metres (0.05).
    pub truncation_m: f64,
    /// A fixed map box, world frame, metres: `[[min x, y, z], [max x, y, z]]`. Absent: the box
    /// is made from the first frame ([`crate::scene_box`]).
    pub bounds_m: Option<[[f64; 3]; 2]>,
    /// Automatic box: margin around the first frame's back-projected depth, metres (0.5).
    #[serde(skip)]
    pub box_margin_m: f64,
    /// Automatic box: it reaches at least this far from the first camera centre along every
    /// axis, metres (5: the far plane; the camera may turn towards anything it can measure).
    #[serde(skip)]
    pub box_reach_m: f64,
}

impl Default for MapConfig {
    fn default() -> Self {
        Self {
            log2_table_size: 16,
            base_resolution: 16.0,
            finest_voxel_m: 0.02,
            truncation_m: 0.05,
            bounds_m: None,
            box_margin_m: 0.5,
            box_reach_m: 5.0,
        }
    }
}

/// Ray sampling and rendering (SPEC 2).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RenderSettings {
    /// Samples evenly spaced over [near, far] (64).
    pub n_uniform: usize,
    /// Samples over the measured depth +- surface_range_m (21).
    pub n_surface: usize,
    /// Near plane, metres (0).
    #[serde(skip)]
    pub near_m: f64,
    /// Far plane, metres (5); also the largest usable depth.
    pub far_m: f64,
    /// Half width of the near-surface samples, metres (0.25).
    pub surface_range_m: f64,
}

impl Default for RenderSettings {
    fn default() -> Self {
        Self { n_uniform: 64, n_surface: 21, near_m: 0.0, far_m: 5.0, surface_range_m: 0.25 }
    }
}

/// Form of the depth term.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum DepthForm {
    /// Squared error (the code).
    #[default]
    Plain,
    /// Divided by the rendered variance (the paper).
    VarianceNormalised,
}

/// Loss weights and per-ray filters (SPEC 3 and 10).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LossSettings {
    /// Colour weight (TUM 1, BONN 20).
    pub rgb: f64,
    /// Depth weight (TUM 0.1, BONN 0.01).
    pub depth: f64,
    /// Depth term form.
    #[serde(skip)]
    pub depth_form: DepthForm,
    /// Free-space weight (TUM 10, BONN 5).
    pub free_space: f64,
    /// Middle SDF band weight (100 x 20).
    pub sdf_middle: f64,
    /// Tail SDF band weight (100 x 5).
    pub sdf_tail: f64,
    /// Outlier test factor on `|D - D^| / sqrt(V)` against the batch median (6; 0 = off).
    pub outlier_factor: f64,
    /// Drop rays whose depth lies beyond the map box (true).
    #[serde(skip)]
    pub drop_outside_box: bool,
}

impl Default for LossSettings {
    fn default() -> Self {
        Self {
            rgb: 1.0,
            depth: 0.1,
            depth_form: DepthForm::Plain,
            free_space: 10.0,
            sdf_middle: 2000.0,
            sdf_tail: 500.0,
            outlier_factor: 6.0,
            drop_outside_box: true,
        }
    }
}

/// The pose a non-keyframe keeps (SPEC 4).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum NonKeyframePose {
    /// Render tracking from the edge pose; the lowest render loss evaluated is kept, the edge
    /// pose included (the code's).
    #[default]
    RenderRefined,
    /// The edge pose alone, no render tracking (the paper's); frames without an edge pose are
    /// render-tracked.
    Edge,
}

/// Which residuals align a frame to the last keyframe after edge tracking.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum KeyframeAlign {
    /// No alignment: the edge pose.
    #[default]
    Off,
    /// The edge warp residuals.
    Edges,
    /// Point-to-plane against the keyframe's depth.
    Depth,
    /// Both.
    EdgesAndDepth,
}

/// Per-frame render tracking (SPEC 4 and 10).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackingConfig {
    /// Adam iterations per frame (20).
    pub iterations: usize,
    /// Rays drawn once per frame from usable pixels (1024).
    pub rays: usize,
    /// Learning rate of the rotation (rad; TUM 0.01, BONN 0.005).
    pub lr_rotation: f64,
    /// Learning rate of the translation (m; TUM 0.01, BONN 0.001).
    pub lr_translation: f64,
    /// Image border ignored, pixels of the processed image (20).
    pub border_px: usize,
    /// Pixels closer than this to a motion mask are not used, pixels (6).
    pub mask_margin_px: usize,
    /// What non-keyframes keep (keyframes are always render-tracked from the edge pose).
    pub non_keyframe_pose: NonKeyframePose,
    /// After edge tracking, align the frame to the last keyframe by least squares on its edges,
    /// its depth (point-to-plane), both, or not at all (`rodyn_slam::align`).
    pub keyframe_align: KeyframeAlign,
}

impl Default for TrackingConfig {
    fn default() -> Self {
        Self {
            iterations: 20,
            rays: 1024,
            lr_rotation: 0.01,
            lr_translation: 0.01,
            border_px: 20,
            mask_margin_px: 6,
            non_keyframe_pose: NonKeyframePose::RenderRefined,
            keyframe_align: KeyframeAlign::Off,
        }
    }
}

/// Edge-warp tracking (SPEC 4; RoDyn-SLAM's `edge_iter`, `lr_*_edge`, `cannyThreshold*`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EdgeConfig {
    /// Run it (the code: true; `--no-edge` turns it off).
    pub enabled: bool,
    /// Canny thresholds on the processed grey image (TUM 70/90, BONN 100/150).
    pub canny: rodyn_vision::CannyConfig,
    /// Adam iterations (TUM 30, BONN 20).
    pub iterations: usize,
    /// Learning rate of the rotation, rad (TUM 0.01, BONN 0.005).
    pub lr_rotation: f64,
    /// Learning rate of the translation, m (0.001).
    pub lr_translation: f64,
    /// Huber threshold of the residual, pixels (0.3).
    pub huber_delta_px: f64,
    /// Residuals at or beyond this are dropped, pixels (10).
    #[serde(skip)]
    pub max_residual_px: f64,
    /// Edge pixels this close to a moving pixel (in either frame) are dropped, pixels (6, as
    /// `tracking.mask_margin_px`).
    #[serde(skip)]
    pub mask_margin_px: usize,
}

impl Default for EdgeConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            canny: rodyn_vision::CannyConfig::tum(),
            iterations: 30,
            lr_rotation: 0.01,
            lr_translation: 0.001,
            huber_delta_px: 0.3,
            max_residual_px: 10.0,
            mask_margin_px: 6,
        }
    }
}

/// Motion masks (SPEC 6; see [`crate::motion`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MotionConfig {
    /// Semantic masks: each frame's own mask (precomputed labels) if it has one, else the
    /// segmentation network's; `--no-seg` turns both off.
    pub semantic: bool,
    /// The network (default: MediaPipe selfie segmentation, embedded) and its threshold.
    pub segmenter: rodyn_vision::SegmentConfig,
    /// Flow-warp mask on keyframes (the paper; the released TUM config has `motion_mask: False`);
    /// `--no-flow` turns it off.
    pub flow: bool,
    /// Depth-consistency check on keyframes (beyond the paper); `--no-depth-check`.
    pub depth_check: bool,
    /// Keyframe windows N (4).
    pub window: usize,
    /// Moving if flagged in at least this many windows (the code: all, 4).
    pub min_windows: usize,
    /// DIS preset of the flow (fast; `FLOW.md` in rodyn-vision has the presets' accuracy).
    pub flow_preset: rodyn_vision::DisPreset,
    /// Fundamental matrix, Sampson threshold (the code's 85th percentile per window).
    pub epipolar: rodyn_vision::EpipolarMaskConfig,
    /// Thresholds of the depth-consistency check.
    #[serde(skip)]
    pub depth: rodyn_vision::DepthCheckConfig,
    /// Carry the last keyframe's flow-warp and depth-check masks to the frames after it
    /// (beyond the paper; [`rodyn_vision::carry_mask`]), so what the network does not know
    /// stays masked between keyframes (true).
    pub carry: bool,
    /// Depth agreement of the carried mask.
    #[serde(skip)]
    pub carry_depth: rodyn_vision::CarryConfig,
    /// Map-consistency veto (beyond the paper): a part's region whose measured points lie on
    /// the static map's surface is static after all. See [`MapCheckConfig`].
    pub map_check: MapCheckConfig,
    /// Depth trimming of every mask part (beyond the paper); see [`TrimConfig`].
    pub trim: TrimConfig,
    /// Regions of the flow mask, the depth check, the carried and the seen-through parts
    /// smaller than this share of the image are dropped before the map check (0: keep all).
    /// 0.002: ~370 px of the 496x368 TUM image, a person across the room covers ~2%.
    #[serde(skip)]
    pub min_region_share: f64,
    /// Seen-through space (beyond the paper, every frame): what stands where keyframes saw
    /// through moves. See [`SeenConfig`] and [`crate::seen`].
    pub seen: SeenConfig,
    /// The grid the map check and the seen-through part check points on. See [`GridConfig`].
    #[serde(skip)]
    pub grid: GridConfig,
}

/// The check grid of the map check and the seen-through part: the pixels they look at, and
/// when neighbours belong to one region.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GridConfig {
    /// Every this many pixels in x and y (4).
    pub stride_px: usize,
    /// Neighbouring pixels belong together where their depths differ by at most this share of
    /// the nearer (0.05; 0: plain 4-connectivity): a blob over a person and the desk behind him
    /// splits at the depth step.
    pub depth_step_rel: f64,
}

impl Default for GridConfig {
    fn default() -> Self {
        Self { stride_px: 4, depth_step_rel: 0.05 }
    }
}

/// The seen-through part ([`crate::seen::SeenSpace`]): keyframe rays carve a voxel record of
/// free space; a frame's points where keyframes saw through seed regions grown over its depth,
/// then trimmed and despeckled as the other parts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SeenConfig {
    /// On (true); `--no-seen`.
    pub enabled: bool,
    /// Voxel edge, metres (0.05; larger where the box would need more than 4M voxels).
    #[serde(skip)]
    pub voxel_m: f64,
    /// Keyframe rays carved: every this many pixels in x and y (2).
    #[serde(skip)]
    pub carve_stride_px: usize,
    /// A ray is free up to its depth times (1 - `margin_rel`) minus `margin_m` (0.02, 0.05 m):
    /// depth noise and pose error keep the surface itself out of the free space.
    #[serde(skip)]
    pub margin_rel: f64,
    /// See `margin_rel`, metres.
    #[serde(skip)]
    pub margin_m: f64,
    /// Seeds: seen through by at least this many keyframes (2).
    #[serde(skip)]
    pub min_keyframes: usize,
    /// A voxel is a static surface where this many keyframes measured it outside their motion
    /// masks (2): a person the masks missed in one keyframe does not make his place static.
    #[serde(skip)]
    pub static_keyframes: usize,
    /// A voxel that this many keyframes measured under their motion masks is static (8).
    #[serde(skip)]
    pub static_after: usize,
    /// Growth from the seeds, check-grid steps at most (8).
    #[serde(skip)]
    pub grow_steps: usize,
    /// A region needs at least this many seeds (12, ~190 pixels at stride 4).
    #[serde(skip)]
    pub min_points: usize,
}

impl Default for SeenConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            voxel_m: 0.05,
            carve_stride_px: 2,
            margin_rel: 0.02,
            margin_m: 0.05,
            min_keyframes: 2,
            static_keyframes: 2,
            static_after: 8,
            grow_steps: 8,
            min_points: 12,
        }
    }
}

/// Depth trimming of each motion-mask part ([`rodyn_vision::trim_mask_by_depth`]): mask
/// pixels more than `tolerance_m` behind the nearest mask depth within `radius_px` are dropped
/// (a mask spills onto the background around a person).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrimConfig {
    /// On (true).
    pub enabled: bool,
    /// Window radius, processed pixels (24: wider than the spill seen on people).
    #[serde(skip)]
    pub radius_px: usize,
    /// Depth behind the local foreground still kept, metres (0.4: a body's depth relief).
    #[serde(skip)]
    pub tolerance_m: f64,
}

impl Default for TrimConfig {
    fn default() -> Self {
        Self { enabled: true, radius_px: 24, tolerance_m: 0.4 }
    }
}

/// The map-consistency veto: each connected region of a mask part is tested against the map
/// at the frame's pose estimate; regions whose points mostly lie within `sdf_tolerance` of
/// the map's surface are dropped.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MapCheckConfig {
    /// On (true).
    pub enabled: bool,
    /// A point is on the map's surface where |SDF| is below this, in units of the truncation
    /// (0.5: within half of `map.truncation_m`; free space is trained to 1), and the map holds
    /// free space in front of it.
    #[serde(skip)]
    pub sdf_tolerance: f64,
    /// A region is static where at least this share of its checked points is on the surface
    /// (0.5).
    #[serde(skip)]
    pub static_share: f64,
    /// Regions with fewer checked points keep their label (8).
    #[serde(skip)]
    pub min_points: usize,
    /// A piece split off at a depth step is judged on its own only with at least this many
    /// checked points (32, ~500 pixels at stride 4); smaller pieces (strips along the steps of
    /// a poorly mapped object) are judged with the whole region.
    #[serde(skip)]
    pub split_min_points: usize,
    /// The network's mask is also checked against the flow window's keyframes (true): a point
    /// is static where one measured it (within `witness_rel` plus `witness_abs_m`) outside its
    /// mask and none saw through it; the map's SDF is weak in space first seen frames ago.
    #[serde(skip)]
    pub keyframe_witness: bool,
    /// Relative depth tolerance of the keyframe witness (0.05).
    #[serde(skip)]
    pub witness_rel: f64,
    /// Absolute depth tolerance of the keyframe witness, metres (0.03).
    #[serde(skip)]
    pub witness_abs_m: f64,
    /// In a region found static, a cluster of at least this many checked points in free space
    /// (the map reads free and a window keyframe saw through them) stays moving (32, ~500
    /// pixels at stride 4; 0: off): a person in front of a desk with no depth step between.
    #[serde(skip)]
    pub free_cluster_points: usize,
}

impl Default for MapCheckConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            sdf_tolerance: 0.5,
            static_share: 0.5,
            min_points: 8,
            split_min_points: 32,
            keyframe_witness: true,
            witness_rel: 0.05,
            witness_abs_m: 0.03,
            free_cluster_points: 32,
        }
    }
}

impl Default for MotionConfig {
    fn default() -> Self {
        Self {
            semantic: true,
            segmenter: rodyn_vision::SegmentConfig::default(),
            flow: true,
            depth_check: true,
            window: 4,
            min_windows: 4,
            flow_preset: rodyn_vision::DisPreset::Fast,
            epipolar: rodyn_vision::EpipolarMaskConfig::default(),
            depth: rodyn_vision::DepthCheckConfig::default(),
            carry: true,
            carry_depth: rodyn_vision::CarryConfig::default(),
            map_check: MapCheckConfig::default(),
            trim: TrimConfig::default(),
            min_region_share: 0.002,
            seen: SeenConfig::default(),
            grid: GridConfig::default(),
        }
    }
}

/// Keyframes and global bundle adjustment (SPEC 5 and 10).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MappingConfig {
    /// A keyframe and a bundle adjustment every this many frames (5); a due frame without
    /// usable depth or whose tracking failed passes it to the next frame.
    pub keyframe_every: usize,
    /// BA iterations (30).
    pub iterations: usize,
    /// Rays per BA iteration from the keyframe database (2048).
    pub rays: usize,
    /// Current-frame rays per BA iteration: max(rays / keyframes, this) (100).
    #[serde(skip)]
    pub min_frame_rays: usize,
    /// Map learning rate (TUM 0.01, BONN 0.001).
    pub lr: f64,
    /// Keyframe pose learning rate (0.001; 0 freezes the poses).
    pub pose_lr: f64,
    /// Keyframe poses step once per this many BA iterations, on the summed gradients (5).
    #[serde(skip)]
    pub pose_step_every: usize,
    /// Rays stored per keyframe (the code's int(0.05 x 464 x 624) = 14476).
    pub keyframe_rays: usize,
    /// First-frame iterations on the SDF terms alone, before the rendered ones (1000; no
    /// rendering: a blank map costs only the samples in front of the depth).
    pub first_frame_fit_iterations: usize,
    /// First-frame rendered iterations (250; the code: TUM 2000, BONN 1000).
    pub first_frame_iterations: usize,
    /// Rays per first-frame iteration (512; the code: 2048).
    pub first_frame_rays: usize,
    /// Smoothness weight (TUM 1e-4, BONN 0).
    pub smoothness_weight: f64,
    /// Smoothness every this many BA iterations, its weight scaled by it (5; the code: 1).
    pub smoothness_every: usize,
}

impl Default for MappingConfig {
    fn default() -> Self {
        Self {
            keyframe_every: 5,
            iterations: 30,
            rays: 2048,
            min_frame_rays: 100,
            lr: 0.01,
            pose_lr: 0.001,
            pose_step_every: 5,
            keyframe_rays: 14476,
            first_frame_fit_iterations: 1000,
            first_frame_iterations: 250,
            first_frame_rays: 512,
            smoothness_weight: 1e-4,
            smoothness_every: 5,
        }
    }
}

/// Mesh extraction (SPEC 5).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MeshConfig {
    /// Marching-cubes voxel, metres (0.03).
    pub voxel_m: f64,
    /// Samples with |SDF| >= this (units of the truncation) count as far from any surface (3).
    #[serde(skip)]
    pub skip_abs_sdf: f64,
}

impl Default for MeshConfig {
    fn default() -> Self {
        Self { voxel_m: 0.03, skip_abs_sdf: 3.0 }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn presets_parse_and_round_trip() {
        for p in Preset::ALL {
            let cfg = SlamConfig::preset(p).unwrap();
            let again = SlamConfig::from_toml(&cfg.to_toml().unwrap(), "round trip").unwrap();
            assert_eq!(cfg, again, "{}", p.name());
        }
        let bonn = SlamConfig::preset(Preset::Bonn).unwrap();
        assert_eq!((bonn.loss.rgb, bonn.loss.depth, bonn.mapping.lr), (20.0, 0.01, 0.001));
        assert_eq!(SlamConfig::preset(Preset::Tum).unwrap(), SlamConfig::default());
    }

    #[test]
    fn the_resolved_configuration_stays_small() {
        // What a user can set: at most 60 leaf keys (issue 31), counted as `rodyn run` writes
        // them into OUT/config.toml.
        let text = SlamConfig::default().to_toml().unwrap();
        let keys: Vec<&str> = text
            .lines()
            .filter(|l| {
                l.split_once(" = ")
                    .is_some_and(|(k, _)| k.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_'))
            })
            .collect();
        assert!(keys.len() <= 60, "{} keys:\n{}", keys.len(), keys.join("\n"));
    }

    #[test]
    fn unknown_keys_and_bad_values_name_the_field() {
        let e = SlamConfig::from_toml("[tracking]\niterationz = 3\n", "my.toml").unwrap_err().to_string();
        assert!(e.contains("my.toml") && e.contains("iterationz"), "{e}");
        let e = SlamConfig::from_toml("[mapping]\nlr = -1.0\n", "x").unwrap_err().to_string();
        assert!(e.contains("mapping.lr"), "{e}");
        let e = SlamConfig::from_toml("[map]\nbounds_m = [[0.0, 0.0, 0.0], [1.0, -1.0, 1.0]]\n", "x")
            .unwrap_err()
            .to_string();
        assert!(e.contains("map.bounds_m") && e.contains("axis 1"), "{e}");
        let e = SlamConfig::from_toml("[render]\nfar_m = nan\n", "x").unwrap_err().to_string();
        assert!(e.contains("render.far_m"), "{e}");
        for (toml, field) in [
            ("[map]\nfinest_voxel_m = 1e-7\n", "map.finest_voxel_m"),
            ("[map]\nbase_resolution = 1e9\n", "map.base_resolution"),
            ("[tracking]\nnon_keyframe_pose = \"paper\"\n", "non_keyframe_pose"),
            ("[tracking]\nkeyframe_align = \"colour\"\n", "keyframe_align"),
            // The alignment's edge term without edges.
            ("[tracking]\nkeyframe_align = \"edges\"\n[edge]\nenabled = false\n", "tracking.keyframe_align"),
            ("[tracking]\nkeyframe_align = \"edges_and_depth\"\n[edge]\nenabled = false\n", "edge.enabled = true"),
        ] {
            let e = SlamConfig::from_toml(toml, "x").unwrap_err().to_string();
            assert!(e.contains(field), "{toml}: {e}");
        }
        // The code's fixed parameters are not settings: a file that sets one is refused, naming it.
        for (toml, key) in [
            ("[motion.trim]\ntolerance_m = 0.3\n", "tolerance_m"),
            ("[motion]\nmin_region_share = 0.01\n", "min_region_share"),
            ("[motion.seen]\nvoxel_m = 0.1\n", "voxel_m"),
            ("[motion.grid]\nstride_px = 2\n", "grid"),
            ("[motion.map_check]\nkeyframe_witness = false\n", "keyframe_witness"),
            ("[motion.epipolar.fundamental]\nconfidence = 0.99\n", "fundamental"),
            ("[edge.canny]\nnorm = \"L2\"\n", "norm"),
        ] {
            let e = SlamConfig::from_toml(toml, "x.toml").unwrap_err().to_string();
            assert!(e.contains("x.toml") && e.contains(key), "{toml}: {e}");
        }
        // ... yet a program that sets one out of range is refused by validate, naming it.
        type Set = fn(&mut SlamConfig);
        let bad_fixed: [(Set, &str); 5] = [
            (|c| c.motion.seen.static_after = 256, "motion.seen.static_after"),
            (|c| c.motion.seen.voxel_m = 0.0, "motion.seen.voxel_m"),
            (|c| c.motion.trim.radius_px = 1000, "motion.trim.radius_px"),
            (|c| c.motion.grid.stride_px = 0, "motion.grid.stride_px"),
            (|c| c.motion.min_region_share = 1.5, "motion.min_region_share"),
        ];
        for (set, field) in bad_fixed {
            let mut c = SlamConfig::default();
            set(&mut c);
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains(field), "{field}: {e}");
        }
        assert!(Preset::from_name("nope").unwrap_err().to_string().contains("tum, bonn"));
    }

    #[test]
    fn overlay_keeps_what_is_not_given() {
        let base = SlamConfig::preset(Preset::Bonn).unwrap();
        let cfg = SlamConfig::overlay(&base, "seed = 7\n[tracking]\niterations = 3\n", "user").unwrap();
        assert_eq!((cfg.seed, cfg.tracking.iterations, cfg.loss.rgb), (7, 3, 20.0));
        assert!(SlamConfig::overlay(&base, "[tracking]\nnope = 1\n", "user").is_err());
        let fast = SlamConfig::resolve(Preset::Bonn, true, Some(("seed = 2", "user"))).unwrap();
        assert_eq!((fast.seed, fast.tracking.iterations, fast.loss.rgb), (2, 8, 20.0));
    }
}
