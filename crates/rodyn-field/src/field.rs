//! The map's parameters: hash table and decoder weights in one flat buffer.

use crate::config::*;
use crate::layout::GridLayout;
use crate::rng::SplitMix64;
use crate::FieldError;
use std::ops::Range;
use std::path::Path;

/// Where each parameter group lives in [`Field::params`].
///
/// Weights are stored input-major (`w[i * out + j]` multiplies input `i` into output `j`), so a
/// sample's layer is a sum of contiguous output rows scaled by its inputs.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamLayout {
    /// Hash-table values: entry `e`, feature `f` at `grid.start + e * FEATURES + f`.
    pub grid: Range<usize>,
    /// Geometry layer 1, `GEO_IN x HIDDEN`.
    pub w1: Range<usize>,
    /// Geometry layer 2, `HIDDEN x GEO_OUT`.
    pub w2: Range<usize>,
    /// Colour layer 1, `COL_IN x HIDDEN`.
    pub c1: Range<usize>,
    /// Colour layer 2, `HIDDEN x 3`.
    pub c2: Range<usize>,
}

impl ParamLayout {
    fn new(grid_entries: usize) -> Self {
        let g = grid_entries * FEATURES;
        let w1 = g..g + GEO_IN * HIDDEN;
        let w2 = w1.end..w1.end + HIDDEN * GEO_OUT;
        let c1 = w2.end..w2.end + COL_IN * HIDDEN;
        let c2 = c1.end..c1.end + HIDDEN * 3;
        Self { grid: 0..g, w1, w2, c1, c2 }
    }

    /// Total parameter count.
    pub fn len(&self) -> usize {
        self.c2.end
    }

    /// True if there are no parameters (never).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The decoder weights (everything after the table).
    pub fn decoders(&self) -> Range<usize> {
        self.w1.start..self.c2.end
    }
}

/// The implicit map: hash grid + geometry and colour decoders over a scene box.
///
/// The fields are private: the fast kernels index the table without bounds checks, relying on
/// the grid levels lying inside the table (`GridLayout::check`, run by every constructor), so
/// the layout and the parameter count can only change by building a new field. The parameter
/// values are free to change ([`Field::params_mut`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Field {
    config: FieldConfig,
    bound: SceneBox,
    grid: GridLayout,
    layout: ParamLayout,
    params: Vec<f32>,
}

const MAGIC: &[u8; 8] = b"RODYNFLD";
const VERSION: u32 = 1;

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf29ce484222325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x100000001b3))
}

impl Field {
    /// A new field: table uniform in `[-1e-4, 1e-4]` (as tiny-cuda-nn), decoder weights
    /// uniform in `[-1/sqrt(fan_in), 1/sqrt(fan_in)]` (torch's `nn.Linear` default, which the
    /// released code uses), from `config.seed`.
    pub fn new(config: FieldConfig, bound: SceneBox) -> Result<Self, FieldError> {
        config.validate()?;
        bound.validate()?;
        let grid = GridLayout::new(&config, &bound);
        grid.check(1usize << config.log2_table_size)?;
        let layout = ParamLayout::new(grid.entries);
        let mut rng = SplitMix64::new(config.seed, 0);
        let mut params = vec![0.0f32; layout.len()];
        for p in &mut params[layout.grid.clone()] {
            *p = ((rng.uniform() * 2.0 - 1.0) * 1e-4) as f32;
        }
        for (range, fan_in) in [(&layout.w1, GEO_IN), (&layout.w2, HIDDEN), (&layout.c1, COL_IN), (&layout.c2, HIDDEN)]
        {
            let bound = 1.0 / (fan_in as f64).sqrt();
            for p in &mut params[range.clone()] {
                *p = ((rng.uniform() * 2.0 - 1.0) * bound) as f32;
            }
        }
        Ok(Self { config, bound, grid, layout, params })
    }

    /// Configuration.
    pub fn config(&self) -> &FieldConfig {
        &self.config
    }

    /// Scene box.
    pub fn bound(&self) -> &SceneBox {
        &self.bound
    }

    /// Grid levels.
    pub fn grid(&self) -> &GridLayout {
        &self.grid
    }

    /// Where each parameter group lives in [`Field::params`].
    pub fn layout(&self) -> &ParamLayout {
        &self.layout
    }

    /// All parameters (table, then decoder weights; see [`ParamLayout`]).
    pub fn params(&self) -> &[f32] {
        &self.params
    }

    /// The parameters, to change their values (an optimiser step); their number is fixed.
    pub fn params_mut(&mut self) -> &mut [f32] {
        &mut self.params
    }

    /// Saves the field: a versioned header (magic, version, configuration, box, parameter
    /// count), the parameters (f32 little-endian) and a checksum. Written atomically.
    pub fn save(&self, path: &Path) -> Result<(), FieldError> {
        let mut buf = Vec::with_capacity(self.params.len() * 4 + 128);
        buf.extend_from_slice(MAGIC);
        buf.extend_from_slice(&VERSION.to_le_bytes());
        buf.extend_from_slice(&self.config.log2_table_size.to_le_bytes());
        for v in [self.config.base_resolution, self.config.finest_voxel_m, self.config.truncation_m] {
            buf.extend_from_slice(&v.to_le_bytes());
        }
        buf.extend_from_slice(&self.config.seed.to_le_bytes());
        for v in self.bound.min.iter().chain(&self.bound.max) {
            buf.extend_from_slice(&v.to_le_bytes());
        }
        buf.extend_from_slice(&(self.params.len() as u64).to_le_bytes());
        for p in &self.params {
            buf.extend_from_slice(&p.to_le_bytes());
        }
        let sum = fnv1a(&buf);
        buf.extend_from_slice(&sum.to_le_bytes());
        // Written beside, flushed to disk, then renamed over: a crash leaves the old file or the new.
        let tmp = path.with_extension("tmp-write");
        let res = (|| {
            let mut f = std::fs::File::create(&tmp)?;
            std::io::Write::write_all(&mut f, &buf)?;
            f.sync_all()?;
            std::fs::rename(&tmp, path)
        })();
        if res.is_err() {
            let _ = std::fs::remove_file(&tmp);
        }
        res.map_err(|source| FieldError::Save { path: path.to_path_buf(), source })
    }

    /// Loads a field written by [`Field::save`], checking magic, version, sizes and checksum.
    pub fn load(path: &Path) -> Result<Self, FieldError> {
        let err = |message: String| FieldError::Load { path: path.to_path_buf(), message };
        let buf = std::fs::read(path).map_err(|e| err(e.to_string()))?;
        if buf.len() < 8 + 4 || &buf[..8] != MAGIC {
            return Err(err("not a rodyn field file (bad magic)".into()));
        }
        let mut at = 8;
        let mut take = |n: usize| -> Result<&[u8], FieldError> {
            let s = buf.get(at..at + n).ok_or_else(|| err(format!("truncated at byte {at}")))?;
            at += n;
            Ok(s)
        };
        let u32_of = |s: &[u8]| u32::from_le_bytes([s[0], s[1], s[2], s[3]]);
        let u64_of = |s: &[u8]| u64::from_le_bytes(s.try_into().unwrap_or([0; 8]));
        let version = u32_of(take(4)?);
        if version != VERSION {
            return Err(err(format!("file version {version}, this build reads version {VERSION}")));
        }
        let log2_table_size = u32_of(take(4)?);
        let base_resolution = f64::from_bits(u64_of(take(8)?));
        let finest_voxel_m = f64::from_bits(u64_of(take(8)?));
        let truncation_m = f64::from_bits(u64_of(take(8)?));
        let seed = u64_of(take(8)?);
        let mut corners = [0.0; 6];
        for c in &mut corners {
            *c = f64::from_bits(u64_of(take(8)?));
        }
        let n = u64_of(take(8)?) as usize;
        // Size and checksum first: nothing from a corrupt header is acted upon (allocated).
        let body_end =
            n.checked_mul(4).and_then(|b| b.checked_add(at)).filter(|&e| e.checked_add(8) == Some(buf.len()));
        let Some(body_end) = body_end else {
            return Err(err(format!("file is {} bytes, but its header announces {n} parameters", buf.len())));
        };
        let stored = u64_of(&buf[body_end..]);
        if stored != fnv1a(&buf[..body_end]) {
            return Err(err("checksum mismatch (corrupt file)".into()));
        }
        let config = FieldConfig { log2_table_size, base_resolution, finest_voxel_m, truncation_m, seed };
        let bound = SceneBox { min: [corners[0], corners[1], corners[2]], max: [corners[3], corners[4], corners[5]] };
        config.validate().and_then(|_| bound.validate()).map_err(|e| err(e.to_string()))?;
        let needed = ParamLayout::new(GridLayout::new(&config, &bound).entries).len();
        if n != needed {
            return Err(err(format!("{n} parameters stored, the configuration needs {needed}")));
        }
        let mut field = Field::new(config, bound).map_err(|e| err(e.to_string()))?;
        for (p, c) in field.params.iter_mut().zip(buf[at..body_end].chunks_exact(4)) {
            *p = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
        }
        Ok(field)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn save_load_round_trip_and_corruption() {
        let bound = SceneBox { min: [-1.0, -1.0, -1.0], max: [1.0, 2.0, 1.5] };
        let cfg = FieldConfig { log2_table_size: 12, seed: 3, ..Default::default() };
        let f = Field::new(cfg, bound).unwrap();
        let dir = rodyn_testdata::TestDir::new("field");
        let p = dir.join("map.field");
        f.save(&p).unwrap();
        assert_eq!(Field::load(&p).unwrap(), f);
        let mut bytes = std::fs::read(&p).unwrap();
        bytes[200] ^= 1;
        std::fs::write(&p, &bytes).unwrap();
        assert!(Field::load(&p).unwrap_err().to_string().contains("checksum"));
        std::fs::write(&p, &bytes[..100]).unwrap();
        let e = Field::load(&p).unwrap_err().to_string();
        assert!(e.contains("map.field"), "{e}");
        std::fs::write(&p, b"hello world, not a field").unwrap();
        assert!(Field::load(&p).unwrap_err().to_string().contains("bad magic"));
        assert!(Field::new(FieldConfig { finest_voxel_m: -1.0, ..Default::default() }, bound).is_err());
        assert!(Field::new(FieldConfig::default(), SceneBox { min: [0.0; 3], max: [0.0, 1.0, 1.0] }).is_err());
    }
}
