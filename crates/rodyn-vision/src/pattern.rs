//! Seeded procedural textures: test patterns for this crate's tests and benchmarks, and for
//! callers that need a textured image with a known continuous form (warp it by a known flow).

use rodyn_geom::Image;

/// A hash of `(seed, i, j)` to `[0, 1)` (SplitMix64 finaliser).
fn lattice(seed: u64, i: i64, j: i64) -> f64 {
    let mut z = seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64
}

/// Quintic fade: C2-continuous interpolation weight.
fn fade(t: f64) -> f64 {
    t * t * t * (t * (t * 6.0 - 15.0) + 10.0)
}

/// Multi-octave value noise: a smooth (C2) function of the continuous pixel position with
/// values in `[0, 255]`. Octave `k` has lattice spacing `cell_px / 2^k` and amplitude `2^-k`
/// (three octaves).
#[derive(Clone, Copy, Debug)]
pub struct ValueNoise {
    /// Seed of the lattice values.
    pub seed: u64,
    /// Lattice spacing of the coarsest octave, pixels.
    pub cell_px: f64,
}

impl ValueNoise {
    /// The texture value at `(x, y)`.
    pub fn eval(&self, x: f64, y: f64) -> f32 {
        let mut sum = 0.0;
        let mut norm = 0.0;
        for k in 0..3 {
            let cell = self.cell_px / f64::from(1u32 << k);
            let amp = 1.0 / f64::from(1u32 << k);
            let (gx, gy) = (x / cell, y / cell);
            let (i, j) = (gx.floor(), gy.floor());
            let (tx, ty) = (fade(gx - i), fade(gy - j));
            let s = self.seed.wrapping_add(k as u64 * 0x1234_5678_9ABC);
            let (i, j) = (i as i64, j as i64);
            let top = lattice(s, i, j) * (1.0 - tx) + lattice(s, i + 1, j) * tx;
            let bottom = lattice(s, i, j + 1) * (1.0 - tx) + lattice(s, i + 1, j + 1) * tx;
            sum += amp * (top * (1.0 - ty) + bottom * ty);
            norm += amp;
        }
        (255.0 * sum / norm) as f32
    }

    /// The texture sampled at the pixel centres of a `width x height` image.
    pub fn render(&self, width: usize, height: usize) -> Image<f32> {
        Image::from_fn(width, height, |x, y| self.eval(x as f64, y as f64))
    }
}

/// [`ValueNoise`] rendered as a `width x height` image (shorthand).
pub fn value_noise(width: usize, height: usize, seed: u64, cell_px: f64) -> Image<f32> {
    ValueNoise { seed, cell_px }.render(width, height)
}
