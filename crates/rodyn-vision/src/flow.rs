//! Dense optical flow fields and Middlebury `.flo` files.
//!
//! A flow field from image a to image b holds, per pixel `x` of a, the displacement `(u, v)`
//! (pixels) with `a(x) ~ b(x + (u, v))`.
//!
//! `.flo` (Middlebury, Baker et al. 2011; RAFT and most learned-flow code write it): the float
//! 202021.25 (bytes `PIEH`), width and height as 32-bit integers, then `width * height` pairs
//! `(u, v)` of 32-bit floats, row-major; all little-endian. Values above 1e9 mark unknown flow.

use crate::error::{check_size, Result, VisionError};
use crate::imgproc::image_from;
use rodyn_geom::Image;
use std::path::{Path, PathBuf};

/// The `.flo` magic number.
pub const FLO_MAGIC: f32 = 202021.25;
/// Largest side accepted when reading a `.flo` file (guards against absurd allocations).
const FLO_MAX_SIDE: u32 = 1 << 15;

/// A dense flow field: horizontal and vertical components, one `f32` image each.
#[derive(Clone, Debug, PartialEq)]
pub struct FlowField {
    u: Image<f32>,
    v: Image<f32>,
}

impl FlowField {
    /// Zero flow.
    pub fn zeros(width: usize, height: usize) -> Self {
        Self { u: Image::filled(width, height, 0.0), v: Image::filled(width, height, 0.0) }
    }

    /// From the two components; fails if their sizes differ.
    pub fn from_components(u: Image<f32>, v: Image<f32>) -> Result<Self> {
        check_size("vertical flow component", u.width(), u.height(), v.width(), v.height())?;
        Ok(Self { u, v })
    }

    /// From a function of the pixel returning `(u, v)`.
    pub fn from_fn(width: usize, height: usize, mut f: impl FnMut(usize, usize) -> [f32; 2]) -> Self {
        let mut u = Vec::with_capacity(width * height);
        let mut v = Vec::with_capacity(width * height);
        for y in 0..height {
            for x in 0..width {
                let [a, b] = f(x, y);
                u.push(a);
                v.push(b);
            }
        }
        Self { u: image_from(width, height, u), v: image_from(width, height, v) }
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.u.width()
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.u.height()
    }

    /// Horizontal component (pixels).
    pub fn u(&self) -> &Image<f32> {
        &self.u
    }

    /// Vertical component (pixels).
    pub fn v(&self) -> &Image<f32> {
        &self.v
    }

    /// The flow at pixel `(x, y)` (panics outside the field, like `Image` indexing).
    pub fn at(&self, x: usize, y: usize) -> [f32; 2] {
        [self.u[(x, y)], self.v[(x, y)]]
    }

    /// Consumes the field, returning `(u, v)`.
    pub fn into_components(self) -> (Image<f32>, Image<f32>) {
        (self.u, self.v)
    }

    /// Mean endpoint error `|self - other|` over the pixels where `valid` is set (all pixels if
    /// `None`) and both fields are finite; `None` if there is no such pixel.
    pub fn mean_endpoint_error(&self, other: &FlowField, valid: Option<&crate::Mask>) -> Result<Option<f64>> {
        check_size("second flow field", self.width(), self.height(), other.width(), other.height())?;
        if let Some(m) = valid {
            check_size("validity mask", self.width(), self.height(), m.width(), m.height())?;
        }
        let (mut sum, mut n) = (0.0f64, 0usize);
        for i in 0..self.u.data().len() {
            if valid.is_some_and(|m| !m.data()[i]) {
                continue;
            }
            let du = (self.u.data()[i] - other.u.data()[i]) as f64;
            let dv = (self.v.data()[i] - other.v.data()[i]) as f64;
            let e = du.hypot(dv);
            if e.is_finite() {
                sum += e;
                n += 1;
            }
        }
        Ok((n > 0).then(|| sum / n as f64))
    }

    /// The `.flo` encoding of the field.
    pub fn to_flo_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(12 + 8 * self.u.data().len());
        out.extend_from_slice(&FLO_MAGIC.to_le_bytes());
        out.extend_from_slice(&(self.width() as u32).to_le_bytes());
        out.extend_from_slice(&(self.height() as u32).to_le_bytes());
        for (a, b) in self.u.data().iter().zip(self.v.data()) {
            out.extend_from_slice(&a.to_le_bytes());
            out.extend_from_slice(&b.to_le_bytes());
        }
        out
    }

    /// Decodes a `.flo` file's bytes; `path` names the source in errors.
    pub fn from_flo_bytes(bytes: &[u8], path: &Path) -> Result<Self> {
        let bad = |reason: String| VisionError::BadFlowFile { path: path.to_path_buf(), reason };
        if bytes.len() < 12 {
            return Err(bad(format!("{} bytes, shorter than the 12-byte header", bytes.len())));
        }
        let word = |i: usize| [bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]];
        let magic = f32::from_le_bytes(word(0));
        if magic != FLO_MAGIC {
            return Err(bad(format!("magic number {magic} (bytes {:02x?}), expected 202021.25 ('PIEH')", word(0))));
        }
        let (w, h) = (i32::from_le_bytes(word(4)), i32::from_le_bytes(word(8)));
        if w <= 0 || h <= 0 || w as u32 > FLO_MAX_SIDE || h as u32 > FLO_MAX_SIDE {
            return Err(bad(format!("size {w}x{h}, expected 1..={FLO_MAX_SIDE} per side")));
        }
        let (w, h) = (w as usize, h as usize);
        let expected = 12 + 8 * w * h;
        if bytes.len() != expected {
            return Err(bad(format!("{} bytes, expected {expected} for {w}x{h}", bytes.len())));
        }
        let mut u = Vec::with_capacity(w * h);
        let mut v = Vec::with_capacity(w * h);
        for px in bytes[12..].chunks_exact(8) {
            u.push(f32::from_le_bytes([px[0], px[1], px[2], px[3]]));
            v.push(f32::from_le_bytes([px[4], px[5], px[6], px[7]]));
        }
        Ok(Self { u: image_from(w, h, u), v: image_from(w, h, v) })
    }

    /// Reads a `.flo` file.
    pub fn read_flo(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|source| VisionError::Io { path: path.to_path_buf(), source })?;
        Self::from_flo_bytes(&bytes, path)
    }

    /// Writes a `.flo` file atomically (a temporary file in the same folder, then a rename), so
    /// a failure never leaves a truncated file.
    pub fn write_flo(&self, path: &Path) -> Result<()> {
        let io = |source| VisionError::Io { path: path.to_path_buf(), source };
        let mut tmp_name = path.file_name().map(|n| n.to_os_string()).unwrap_or_default();
        tmp_name.push(format!(".tmp{}", std::process::id()));
        let tmp: PathBuf = path.with_file_name(tmp_name);
        std::fs::write(&tmp, self.to_flo_bytes()).map_err(io)?;
        std::fs::rename(&tmp, path).map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            io(e)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flo_round_trip_and_layout() {
        let f = FlowField::from_fn(3, 2, |x, y| [x as f32 + 0.5, -(y as f32) * 2.0]);
        let bytes = f.to_flo_bytes();
        assert_eq!(&bytes[..4], b"PIEH");
        assert_eq!(bytes.len(), 12 + 8 * 6);
        // Pixel (1, 0) is the second pair: u = 1.5, v = 0.
        assert_eq!(f32::from_le_bytes([bytes[20], bytes[21], bytes[22], bytes[23]]), 1.5);
        let back = FlowField::from_flo_bytes(&bytes, Path::new("mem.flo")).unwrap();
        assert_eq!(back, f);
        let dir = rodyn_testdata::TestDir::new("vision-flo");
        let p = dir.join("a.flo");
        f.write_flo(&p).unwrap();
        assert_eq!(FlowField::read_flo(&p).unwrap(), f);
    }

    #[test]
    fn bad_flo_files_are_named_errors() {
        let good = FlowField::zeros(4, 3).to_flo_bytes();
        let p = Path::new("x.flo");
        let msg = |b: &[u8]| FlowField::from_flo_bytes(b, p).unwrap_err().to_string();
        assert!(msg(&good[..7]).contains("shorter than the 12-byte header"));
        let mut wrong_magic = good.clone();
        wrong_magic[0] = b'X';
        assert!(msg(&wrong_magic).contains("magic"));
        assert!(msg(&good[..good.len() - 1]).contains("expected 108"));
        let mut huge = good.clone();
        huge[4..8].copy_from_slice(&(-5i32).to_le_bytes());
        assert!(msg(&huge).contains("size -5x3"));
        assert!(FlowField::read_flo(Path::new("/nonexistent/f.flo"))
            .unwrap_err()
            .to_string()
            .contains("/nonexistent/f.flo"));
        assert!(msg(&wrong_magic).starts_with("x.flo"));
    }

    #[test]
    fn endpoint_error() {
        let a = FlowField::from_fn(4, 4, |_, _| [3.0, 4.0]);
        let z = FlowField::zeros(4, 4);
        assert_eq!(a.mean_endpoint_error(&z, None).unwrap(), Some(5.0));
        let none = Image::filled(4, 4, false);
        assert_eq!(a.mean_endpoint_error(&z, Some(&none)).unwrap(), None);
        assert!(a.mean_endpoint_error(&FlowField::zeros(3, 4), None).is_err());
    }
}
