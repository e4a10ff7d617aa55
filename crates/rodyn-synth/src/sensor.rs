//! The RGB-D sensor model: what a Kinect-like camera makes of the exact ray-cast image.
//!
//! - Depth: axial noise with standard deviation `depth_noise_coeff * z^2` (Kinect v1: ~1.5e-3 z^2 m,
//!   Khoshelham & Elberink 2012), quantised to the depth scale (1/5000 m); no depth beyond
//!   `max_depth_m` or nearer than `min_depth_m`, at grazing angles (`cos < grazing_cos_min` always,
//!   up to `grazing_cos_soft` with a probability ramp), and on the far side of depth
//!   discontinuities (the projector's shadow).
//! - Colour: Gaussian noise in 8-bit levels after gamma; optional motion blur and exposure changes
//!   are applied by the generator.
//!
//! Random numbers are counter-based (a hash of seed, frame, pixel and channel), so a frame is the
//! same whatever the thread count or the order frames are made in.

use crate::SynthError;
use serde::{Deserialize, Serialize};

/// A small, fast, deterministic generator (SplitMix64, Steele et al. 2014).
#[derive(Clone, Debug)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        mix64(self.0)
    }

    /// Uniform in [0, 1).
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

#[inline]
fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Counter-based random stream for one (seed, frame) pair.
#[derive(Clone, Copy, Debug)]
pub struct PixelRng {
    key: u64,
}

impl PixelRng {
    /// The stream of frame `frame` under `seed`.
    pub fn new(seed: u64, frame: u64) -> Self {
        Self { key: mix64(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ mix64(frame.wrapping_add(0x1234_5678))) }
    }

    /// Uniform in [0, 1) for pixel `index`, channel `channel`.
    #[inline]
    pub fn uniform(&self, index: usize, channel: u64) -> f64 {
        let z = mix64(
            self.key ^ (index as u64).wrapping_mul(0xD6E8_FEB8_6659_FD93) ^ channel.wrapping_mul(0xA076_1D64_78BD_642F),
        );
        (z >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Approximately standard normal for pixel `index`, channel `channel`, cheaply: the
    /// centred sum of four 16-bit uniforms from one hash (Irwin-Hall, bounded at +-3.46), for
    /// colour noise, where tails do not matter.
    #[inline]
    pub fn normal_approx(&self, index: usize, channel: u64) -> f64 {
        let z = mix64(
            self.key ^ (index as u64).wrapping_mul(0xD6E8_FEB8_6659_FD93) ^ channel.wrapping_mul(0xA076_1D64_78BD_642F),
        );
        let s = (z & 0xFFFF) + ((z >> 16) & 0xFFFF) + ((z >> 32) & 0xFFFF) + (z >> 48);
        (s as f64 / 65536.0 - 2.0) * 3f64.sqrt()
    }

    /// Standard normal for pixel `index`, channel `channel` (Box-Muller).
    #[inline]
    pub fn normal(&self, index: usize, channel: u64) -> f64 {
        let u1 = self.uniform(index, 2 * channel).max(1e-300);
        let u2 = self.uniform(index, 2 * channel + 1);
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// Sensor model parameters. `SensorConfig::exact()` turns every imperfection off (for tests).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorConfig {
    /// Depth noise standard deviation per squared metre of depth: sigma(z) = coeff * z^2, m^-1.
    /// 1.5e-3 as measured for the Kinect v1.
    pub depth_noise_coeff: f64,
    /// Depth units per metre in the PNGs (TUM: 5000).
    pub depth_scale: f64,
    /// No depth beyond this range, metres (Kinect: ~5 m usable).
    pub max_depth_m: f64,
    /// No depth nearer than this, metres (Kinect: ~0.4-0.5 m).
    pub min_depth_m: f64,
    /// No depth where the cosine between the surface normal and the ray is below this.
    pub grazing_cos_min: f64,
    /// Between `grazing_cos_min` and this cosine, depth is dropped with a linearly falling
    /// probability.
    pub grazing_cos_soft: f64,
    /// A pixel loses its depth if a neighbour in its 3x3 window is nearer by more than
    /// `edge_jump_m + edge_jump_rel * z` (the shadow on the far side of a discontinuity); 0 = off.
    pub edge_jump_m: f64,
    /// See `edge_jump_m`.
    pub edge_jump_rel: f64,
    /// Colour noise standard deviation, 8-bit levels.
    pub colour_noise: f64,
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self {
            depth_noise_coeff: 1.5e-3,
            depth_scale: 5000.0,
            max_depth_m: 5.0,
            min_depth_m: 0.3,
            grazing_cos_min: 0.1,
            grazing_cos_soft: 0.25,
            edge_jump_m: 0.03,
            edge_jump_rel: 0.02,
            colour_noise: 2.0,
        }
    }
}

impl SensorConfig {
    /// A perfect sensor: no noise, no dropouts (but quantisation and range limits remain).
    pub fn exact() -> Self {
        Self {
            depth_noise_coeff: 0.0,
            grazing_cos_min: 0.0,
            grazing_cos_soft: 0.0,
            edge_jump_m: 0.0,
            edge_jump_rel: 0.0,
            colour_noise: 0.0,
            ..Self::default()
        }
    }

    /// Checks the values; the error names the field (`sensor.<name>`).
    pub fn validate(&self) -> Result<(), SynthError> {
        let checks = [
            ("sensor.depth_noise_coeff", self.depth_noise_coeff, self.depth_noise_coeff >= 0.0, ">= 0"),
            ("sensor.depth_scale", self.depth_scale, self.depth_scale > 0.0, "> 0 units per metre"),
            ("sensor.min_depth_m", self.min_depth_m, self.min_depth_m >= 0.0, ">= 0 m"),
            ("sensor.max_depth_m", self.max_depth_m, self.max_depth_m > self.min_depth_m, "> sensor.min_depth_m"),
            ("sensor.grazing_cos_min", self.grazing_cos_min, (0.0..=1.0).contains(&self.grazing_cos_min), "in [0, 1]"),
            ("sensor.grazing_cos_soft", self.grazing_cos_soft, self.grazing_cos_soft <= 1.0, "<= 1"),
            ("sensor.edge_jump_m", self.edge_jump_m, self.edge_jump_m >= 0.0, ">= 0 m"),
            ("sensor.edge_jump_rel", self.edge_jump_rel, self.edge_jump_rel >= 0.0, ">= 0"),
            ("sensor.colour_noise", self.colour_noise, self.colour_noise >= 0.0, ">= 0 levels"),
        ];
        for (field, v, ok, expected) in checks {
            if !v.is_finite() || !ok {
                return Err(SynthError::Config {
                    field,
                    message: format!("{v} is out of range (expected {expected})"),
                });
            }
        }
        if 65535.0 / self.depth_scale < self.max_depth_m {
            return Err(SynthError::Config {
                field: "sensor.max_depth_m",
                message: format!(
                    "{} m does not fit 16-bit depth at sensor.depth_scale {} (at most {} m)",
                    self.max_depth_m,
                    self.depth_scale,
                    65535.0 / self.depth_scale
                ),
            });
        }
        Ok(())
    }

    /// Probability-free part of the depth model: is the true depth `z` at incidence cosine `cos`
    /// measurable at all, given the uniform draw `u`?
    #[inline]
    pub fn depth_kept(&self, z: f64, cos: f64, u: f64) -> bool {
        if !(z >= self.min_depth_m && z <= self.max_depth_m) || cos < self.grazing_cos_min {
            return false;
        }
        if cos < self.grazing_cos_soft {
            let p_drop = (self.grazing_cos_soft - cos) / (self.grazing_cos_soft - self.grazing_cos_min).max(1e-9);
            return u >= p_drop;
        }
        true
    }

    /// Noisy, quantised depth value (sensor units) of true depth `z` with standard normal draw `n`.
    #[inline]
    pub fn depth_units(&self, z: f64, n: f64) -> u16 {
        let zn = z + self.depth_noise_coeff * z * z * n;
        (zn * self.depth_scale + 0.5).clamp(1.0, 65535.0) as u16
    }

    /// Edge-shadow test: true if the neighbourhood holds a depth nearer than `z` by more than the
    /// jump threshold.
    #[inline]
    pub fn in_edge_shadow(&self, z: f64, nearest_neighbour: f64) -> bool {
        (self.edge_jump_m > 0.0 || self.edge_jump_rel > 0.0)
            && z - nearest_neighbour > self.edge_jump_m + self.edge_jump_rel * z
    }
}

/// Entries of the gamma table over linear [0, 1].
const GAMMA_STEPS: usize = 4096;

/// `255 * x^(1/2.2)` at `GAMMA_STEPS + 1` points (interpolated linearly between them).
fn gamma_table() -> &'static [f32; GAMMA_STEPS + 1] {
    static TABLE: std::sync::OnceLock<[f32; GAMMA_STEPS + 1]> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| std::array::from_fn(|i| (255.0 * (i as f64 / GAMMA_STEPS as f64).powf(1.0 / 2.2)) as f32))
}

/// Linear [0, 1] to 8-bit with a display gamma of 2.2, plus noise of `noise_levels` levels.
#[inline]
pub fn encode_colour(linear: f64, noise_levels: f64) -> u8 {
    let x = linear.clamp(0.0, 1.0) * GAMMA_STEPS as f64;
    let i = (x as usize).min(GAMMA_STEPS - 1);
    let t = gamma_table();
    let g = t[i] as f64 + (t[i + 1] - t[i]) as f64 * (x - i as f64);
    (g + noise_levels + 0.5).clamp(0.0, 255.0) as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_noise_has_the_configured_spread() {
        let s = SensorConfig::default();
        let rng = PixelRng::new(5, 9);
        let z = 3.0;
        let n = 20000;
        let vals: Vec<f64> = (0..n).map(|i| s.depth_units(z, rng.normal(i, 0)) as f64 / s.depth_scale - z).collect();
        let mean = vals.iter().sum::<f64>() / n as f64;
        let sd = (vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
        let want = 1.5e-3 * z * z;
        assert!(mean.abs() < 3.0 * want / (n as f64).sqrt() + 1e-4, "mean {mean}");
        assert!((sd / want - 1.0).abs() < 0.03, "sd {sd} vs {want}");
    }

    #[test]
    fn gamma_table_matches_pow_and_approx_normal_has_unit_spread() {
        for i in 0..=1000 {
            let x = i as f64 / 1000.0;
            let exact = (255.0 * x.powf(1.0 / 2.2)).round();
            assert!((encode_colour(x, 0.0) as f64 - exact).abs() <= 1.0, "{x}");
        }
        let rng = PixelRng::new(3, 4);
        let v: Vec<f64> = (0..20000).map(|i| rng.normal_approx(i, 5)).collect();
        let sd = (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
        assert!((sd - 1.0).abs() < 0.03, "{sd}");
    }

    #[test]
    fn streams_differ_by_frame_and_seed() {
        let (a, b, c) = (PixelRng::new(1, 0), PixelRng::new(1, 1), PixelRng::new(2, 0));
        assert_ne!(a.uniform(7, 0), b.uniform(7, 0));
        assert_ne!(a.uniform(7, 0), c.uniform(7, 0));
        assert_eq!(a.uniform(7, 0), PixelRng::new(1, 0).uniform(7, 0));
    }

    #[test]
    fn ranges_and_grazing() {
        let s = SensorConfig::default();
        assert!(!s.depth_kept(5.5, 1.0, 0.5) && !s.depth_kept(0.1, 1.0, 0.5) && s.depth_kept(2.0, 1.0, 0.0));
        assert!(!s.depth_kept(2.0, 0.05, 0.99) && s.depth_kept(2.0, 0.2, 0.99) && !s.depth_kept(2.0, 0.2, 0.1));
        let e = SensorConfig { max_depth_m: 20.0, ..s.clone() }.validate().unwrap_err();
        assert!(matches!(e, SynthError::Config { field: "sensor.max_depth_m", .. }), "{e}");
        let e = SensorConfig { colour_noise: f64::NAN, ..s }.validate().unwrap_err().to_string();
        assert!(e.contains("sensor.colour_noise") && e.contains("NaN"), "{e}");
    }
}
