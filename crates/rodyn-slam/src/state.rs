//! A run's state on disk, to resume it: every stage's state, bit for bit, so that a resumed
//! run gives the trajectory of the run that was never stopped (the random draws derive from
//! the seed, the frame and the iteration, so there is no generator state to keep).
//!
//! A state folder holds `field.bin` (the map, [`rodyn_field::Field::save`]) and `slam.bin`: a
//! magic, a version, the configuration's TOML (a resumed run must use the same), then the
//! stages' fields in little-endian binary, and a checksum. Both are written atomically.

use crate::SlamError;
use rodyn_geom::{Image, Se3, So3, Vec3};
use rodyn_vision::Mask;
use std::path::{Path, PathBuf};

const MAGIC: &[u8; 8] = b"RODYNSLM";
/// 2: the tracker also stores the keyframe surface of `tracking.keyframe_align`; 3: and the
/// recent render losses of its failure test; 4: and each frame's pose as tracked.
const VERSION: u32 = 4;

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf29ce484222325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x100000001b3))
}

/// Writes a state in order.
pub(crate) struct Enc {
    buf: Vec<u8>,
}

impl Enc {
    pub(crate) fn new(config_toml: &str) -> Self {
        let mut e = Self { buf: Vec::new() };
        e.buf.extend_from_slice(MAGIC);
        e.u32(VERSION);
        e.bytes(config_toml.as_bytes());
        e
    }

    pub(crate) fn u32(&mut self, v: u32) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub(crate) fn u64(&mut self, v: u64) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub(crate) fn usize(&mut self, v: usize) {
        self.u64(v as u64);
    }

    pub(crate) fn f64(&mut self, v: f64) {
        self.u64(v.to_bits());
    }

    pub(crate) fn bool(&mut self, v: bool) {
        self.buf.push(u8::from(v));
    }

    pub(crate) fn bytes(&mut self, v: &[u8]) {
        self.usize(v.len());
        self.buf.extend_from_slice(v);
    }

    pub(crate) fn u16s(&mut self, v: &[u16]) {
        self.usize(v.len());
        v.iter().for_each(|x| self.buf.extend_from_slice(&x.to_le_bytes()));
    }

    pub(crate) fn f32s(&mut self, v: &[f32]) {
        self.usize(v.len());
        v.iter().for_each(|x| self.buf.extend_from_slice(&x.to_le_bytes()));
    }

    pub(crate) fn vec3(&mut self, v: &Vec3) {
        [v.x, v.y, v.z].into_iter().for_each(|x| self.f64(x));
    }

    pub(crate) fn se3(&mut self, p: &Se3) {
        p.rotation.to_raw().into_iter().for_each(|x| self.f64(x));
        self.vec3(&p.translation);
    }

    pub(crate) fn image(&mut self, img: &Image<f32>) {
        self.usize(img.width());
        self.usize(img.height());
        self.f32s(img.data());
    }

    pub(crate) fn mask(&mut self, m: &Mask) {
        self.usize(m.width());
        self.usize(m.height());
        let bytes: Vec<u8> = m.data().iter().map(|&b| u8::from(b)).collect();
        self.bytes(&bytes);
    }

    /// Writes `dir/slam.bin` (atomically).
    pub(crate) fn finish(mut self, dir: &Path) -> Result<(), SlamError> {
        let sum = fnv1a(&self.buf);
        self.u64(sum);
        let path = dir.join("slam.bin");
        let tmp = path.with_extension("tmp-write");
        let res = (|| {
            std::fs::create_dir_all(dir)?;
            let mut f = std::fs::File::create(&tmp)?;
            std::io::Write::write_all(&mut f, &self.buf)?;
            f.sync_all()?;
            std::fs::rename(&tmp, &path)
        })();
        res.map_err(|e| SlamError::Map { path, message: format!("cannot write the run's state: {e}") })
    }
}

/// Reads a state in the order [`Enc`] wrote it.
pub(crate) struct Dec {
    buf: Vec<u8>,
    at: usize,
    path: PathBuf,
}

impl Dec {
    /// Reads `dir/slam.bin`, checking its magic, version, checksum and configuration.
    pub(crate) fn open(dir: &Path, config_toml: &str) -> Result<Self, SlamError> {
        let path = dir.join("slam.bin");
        let buf = std::fs::read(&path).map_err(|e| SlamError::Map { path: path.clone(), message: e.to_string() })?;
        let mut d = Self { buf, at: 0, path };
        if d.buf.len() < 8 + 4 + 8 || &d.buf[..8] != MAGIC {
            return Err(d.bad("not a rodyn run state (bad magic)".into()));
        }
        let body = d.buf.len() - 8;
        let stored = u64::from_le_bytes(d.buf[body..].try_into().unwrap_or([0; 8]));
        if fnv1a(&d.buf[..body]) != stored {
            return Err(d.bad("checksum mismatch (a damaged file)".into()));
        }
        d.buf.truncate(body);
        d.at = 8;
        let version = d.u32()?;
        if version != VERSION {
            return Err(d.bad(format!("state version {version}, this build reads version {VERSION}")));
        }
        if d.bytes()? != config_toml.as_bytes() {
            return Err(d.bad("written with another configuration than the run's config.toml".into()));
        }
        Ok(d)
    }

    pub(crate) fn bad(&self, message: String) -> SlamError {
        SlamError::Map { path: self.path.clone(), message }
    }

    fn take(&mut self, n: usize) -> Result<&[u8], SlamError> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.buf.len());
        let Some(end) = end else { return Err(self.bad(format!("truncated at byte {}", self.at))) };
        let s = &self.buf[self.at..end];
        self.at = end;
        Ok(s)
    }

    pub(crate) fn u32(&mut self) -> Result<u32, SlamError> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().unwrap_or([0; 4])))
    }

    pub(crate) fn u64(&mut self) -> Result<u64, SlamError> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into().unwrap_or([0; 8])))
    }

    /// A count, at most what the rest of the file could hold in `unit`-byte items.
    pub(crate) fn len(&mut self, unit: usize) -> Result<usize, SlamError> {
        let n = self.u64()?;
        let left = (self.buf.len() - self.at) as u64;
        if n.saturating_mul(unit.max(1) as u64) > left {
            return Err(self.bad(format!("a count of {n} at byte {} exceeds the file", self.at)));
        }
        Ok(n as usize)
    }

    pub(crate) fn usize(&mut self) -> Result<usize, SlamError> {
        Ok(self.u64()? as usize)
    }

    pub(crate) fn f64(&mut self) -> Result<f64, SlamError> {
        Ok(f64::from_bits(self.u64()?))
    }

    pub(crate) fn bool(&mut self) -> Result<bool, SlamError> {
        Ok(self.take(1)?[0] != 0)
    }

    pub(crate) fn bytes(&mut self) -> Result<Vec<u8>, SlamError> {
        let n = self.len(1)?;
        Ok(self.take(n)?.to_vec())
    }

    pub(crate) fn u16s(&mut self) -> Result<Vec<u16>, SlamError> {
        let n = self.len(2)?;
        Ok(self.take(n * 2)?.chunks_exact(2).map(|c| u16::from_le_bytes([c[0], c[1]])).collect())
    }

    pub(crate) fn f32s(&mut self) -> Result<Vec<f32>, SlamError> {
        let n = self.len(4)?;
        Ok(self.take(n * 4)?.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
    }

    pub(crate) fn vec3(&mut self) -> Result<Vec3, SlamError> {
        Ok(Vec3::new(self.f64()?, self.f64()?, self.f64()?))
    }

    pub(crate) fn se3(&mut self) -> Result<Se3, SlamError> {
        let q = [self.f64()?, self.f64()?, self.f64()?, self.f64()?];
        let n = q.iter().map(|v| v * v).sum::<f64>();
        if !(n - 1.0).abs().lt(&1e-6) {
            return Err(self.bad(format!("a pose's quaternion has norm^2 {n}")));
        }
        Ok(Se3::new(So3::from_raw(q), self.vec3()?))
    }

    pub(crate) fn image(&mut self) -> Result<Image<f32>, SlamError> {
        let (w, h) = (self.usize()?, self.usize()?);
        self.check_size(w, h)?;
        let data = self.f32s()?;
        Image::from_vec(w, h, data).map_err(|e| self.bad(format!("an image: {e}")))
    }

    pub(crate) fn mask(&mut self) -> Result<Mask, SlamError> {
        let (w, h) = (self.usize()?, self.usize()?);
        self.check_size(w, h)?;
        let data: Vec<bool> = self.bytes()?.into_iter().map(|b| b != 0).collect();
        Image::from_vec(w, h, data).map_err(|e| self.bad(format!("a mask: {e}")))
    }

    /// An image size whose pixel count does not overflow.
    fn check_size(&self, w: usize, h: usize) -> Result<(), SlamError> {
        match w.checked_mul(h) {
            Some(_) => Ok(()),
            None => Err(self.bad(format!("an image of {w}x{h} pixels"))),
        }
    }

    /// The whole file was read.
    pub(crate) fn end(&self) -> Result<(), SlamError> {
        if self.at == self.buf.len() {
            Ok(())
        } else {
            Err(self.bad(format!("{} bytes left over after the state", self.buf.len() - self.at)))
        }
    }
}
