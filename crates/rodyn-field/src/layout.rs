//! The multi-resolution hash grid's level layout (tiny-cuda-nn compatible).

use crate::config::{FieldConfig, SceneBox, LEVELS};
use crate::FieldError;

/// One grid level.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Level {
    /// `Nmin * b^l - 1`: positions map to `x * scale + 0.5`.
    pub scale: f64,
    /// `ceil(scale) + 1` cells per side.
    pub resolution: u32,
    /// Indexed densely (`res^3 <= T`) rather than by the spatial hash.
    pub dense: bool,
    /// First entry of the level in the table.
    pub offset: usize,
    /// Entries in the level: `min(res^3, T)` rounded up to a multiple of 8.
    pub size: usize,
}

/// The levels of a grid and the table size.
#[derive(Clone, Debug, PartialEq)]
pub struct GridLayout {
    /// The levels, coarse to fine.
    pub levels: Vec<Level>,
    /// Total entries (each holds `FEATURES` values).
    pub entries: usize,
    /// Finest resolution `Nmax`.
    pub finest_resolution: f64,
}

/// Hash primes of tiny-cuda-nn's coherent prime hash.
pub const PRIMES: [u32; 3] = [1, 2654435761, 805459861];

impl GridLayout {
    /// Levels for `config` over `bound`: growth `b = exp(ln(Nmax / Nmin) / (L - 1))`.
    pub fn new(config: &FieldConfig, bound: &SceneBox) -> Self {
        let t = 1usize << config.log2_table_size;
        let n_min = config.base_resolution;
        // int(max extent / voxel), as the released code.
        let n_max = (bound.max_extent() / config.finest_voxel_m).floor().max(n_min);
        let b = ((n_max / n_min).ln() / (LEVELS as f64 - 1.0)).exp();
        let mut offset = 0;
        let levels = (0..LEVELS)
            .map(|l| {
                let scale = n_min * b.powi(l as i32) - 1.0;
                // Saturating: a level finer than u32 cells per side is hashed like any other.
                let resolution = (scale.ceil().clamp(0.0, (u32::MAX - 1) as f64) as u32).saturating_add(1);
                let cells = (resolution as u64).saturating_pow(3);
                let dense = cells <= t as u64;
                let size = if dense { (cells as usize).div_ceil(8) * 8 } else { t }.min(t);
                let level = Level { scale, resolution, dense, offset, size };
                offset += size;
                level
            })
            .collect();
        Self { levels, entries: offset, finest_resolution: n_max }
    }
}

impl GridLayout {
    /// Checks what the fast kernels rely on (see `fast::grid`): 16 levels laid out one after
    /// another inside `entries`, each non-empty and at most `table_size` entries; dense levels
    /// hold `resolution^3 >= 8` entries, hashed ones a power of two; finite positive scales.
    pub(crate) fn check(&self, table_size: usize) -> Result<(), FieldError> {
        let bad = |l: usize, what: String| {
            Err(FieldError::Config { field: "grid layout", message: format!("level {l}: {what}") })
        };
        if self.levels.len() != LEVELS {
            return bad(self.levels.len(), format!("{} levels, expected {LEVELS}", self.levels.len()));
        }
        let mut at = 0;
        for (l, lv) in self.levels.iter().enumerate() {
            if lv.offset != at || lv.size == 0 || lv.size > table_size {
                return bad(
                    l,
                    format!("offset {} size {} (expected offset {at}, size 1..={table_size})", lv.offset, lv.size),
                );
            }
            if lv.dense && (lv.resolution < 2 || (lv.resolution as u64).saturating_pow(3) > lv.size as u64) {
                return bad(l, format!("dense with resolution {} in {} entries", lv.resolution, lv.size));
            }
            if !lv.dense && !lv.size.is_power_of_two() {
                return bad(l, format!("hashed with {} entries (not a power of two)", lv.size));
            }
            if !(lv.scale.is_finite() && lv.scale > 0.0) {
                return bad(l, format!("scale {}", lv.scale));
            }
            at += lv.size;
        }
        if at != self.entries || 2 * self.entries > i32::MAX as usize {
            return bad(LEVELS - 1, format!("levels end at {at}, table has {} entries", self.entries));
        }
        Ok(())
    }
}

impl Level {
    /// Table entry (within the level) of integer grid corner `c`.
    #[inline(always)]
    pub fn index(&self, c: [u32; 3]) -> usize {
        let i = if self.dense {
            let r = self.resolution;
            c[0].wrapping_add(r.wrapping_mul(c[1].wrapping_add(r.wrapping_mul(c[2]))))
        } else {
            c[0].wrapping_mul(PRIMES[0]) ^ c[1].wrapping_mul(PRIMES[1]) ^ c[2].wrapping_mul(PRIMES[2])
        };
        i as usize % self.size
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn levels_follow_the_spec() {
        // The benchmark's 12 m box at 0.02 m: Nmax = 600, as in the PyTorch reference.
        let bound = SceneBox { min: [-6.0; 3], max: [6.0; 3] };
        let g = GridLayout::new(&FieldConfig::default(), &bound);
        assert_eq!(g.finest_resolution, 600.0);
        assert_eq!(g.levels[0].scale, 15.0);
        assert_eq!(g.levels[0].resolution, 16);
        assert!(g.levels[0].dense && g.levels[0].size == 4096);
        assert!((g.levels[15].scale - 599.0).abs() < 1e-9);
        assert!(!g.levels[15].dense && g.levels[15].size == 65536);
        // Dense while res^3 <= 2^16: res 16, 21, 27, 34 (39304), 44 > 40 -> hashed.
        let dense: Vec<bool> = g.levels.iter().map(|l| l.dense).collect();
        assert_eq!(
            dense.iter().filter(|&&d| d).count(),
            g.levels.iter().filter(|l| (l.resolution as u64).saturating_pow(3) <= 65536).count()
        );
        assert_eq!(g.entries, g.levels.iter().map(|l| l.size).sum::<usize>());
        // Hash of tiny-cuda-nn: x*1 ^ y*2654435761 ^ z*805459861 (mod 2^32), mod T.
        let l = g.levels[15];
        let expect = ((7u64 ^ (11u64 * 2654435761 % (1 << 32)) ^ (13u64 * 805459861 % (1 << 32))) % 65536) as usize;
        assert_eq!(l.index([7, 11, 13]), expect);
    }
}
