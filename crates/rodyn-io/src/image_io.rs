//! Image files: colour PNG/JPEG, 16-bit depth PNG, PNG writers.

use crate::fsutil::write_atomic;
use crate::{IoError, Result};
use rodyn_geom::{Image, Rgb8};
use std::path::Path;

fn image_err(path: &Path, message: impl std::fmt::Display) -> IoError {
    IoError::Image { path: path.to_path_buf(), message: message.to_string() }
}

fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| IoError::read(path, e))
}

/// Decoded PNG: size, colour type, bit depth and raw (big-endian for 16-bit) samples.
struct RawPng {
    width: usize,
    height: usize,
    color: png::ColorType,
    bits: png::BitDepth,
    data: Vec<u8>,
}

fn decode_png(path: &Path, bytes: &[u8], expand: bool) -> Result<RawPng> {
    let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    if expand {
        decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    } else {
        decoder.set_transformations(png::Transformations::IDENTITY);
    }
    let mut reader = decoder.read_info().map_err(|e| image_err(path, e))?;
    let mut data = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut data).map_err(|e| image_err(path, e))?;
    data.truncate(info.buffer_size());
    Ok(RawPng {
        width: info.width as usize,
        height: info.height as usize,
        color: info.color_type,
        bits: info.bit_depth,
        data,
    })
}

/// Reads an 8-bit colour image (PNG of any colour type, or JPEG, chosen by content).
pub fn read_rgb(path: &Path) -> Result<Image<Rgb8>> {
    let bytes = read_bytes(path)?;
    if bytes.starts_with(&[0xFF, 0xD8]) {
        return decode_jpeg(path, &bytes);
    }
    if !bytes.starts_with(b"\x89PNG") {
        return Err(image_err(path, "not a PNG or JPEG file"));
    }
    let raw = decode_png(path, &bytes, true)?;
    let (w, h) = (raw.width, raw.height);
    let px: Vec<Rgb8> = match raw.color {
        png::ColorType::Rgb => raw.data.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
        png::ColorType::Rgba => raw.data.chunks_exact(4).map(|c| [c[0], c[1], c[2]]).collect(),
        png::ColorType::Grayscale => raw.data.iter().map(|&g| [g, g, g]).collect(),
        png::ColorType::GrayscaleAlpha => raw.data.chunks_exact(2).map(|c| [c[0], c[0], c[0]]).collect(),
        png::ColorType::Indexed => return Err(image_err(path, "indexed PNG was not expanded")),
    };
    Image::from_vec(w, h, px).map_err(|e| image_err(path, e))
}

fn decode_jpeg(path: &Path, bytes: &[u8]) -> Result<Image<Rgb8>> {
    let options = zune_jpeg::zune_core::options::DecoderOptions::default()
        .jpeg_set_out_colorspace(zune_jpeg::zune_core::colorspace::ColorSpace::RGB);
    let mut decoder = zune_jpeg::JpegDecoder::new_with_options(bytes, options);
    let data = decoder.decode().map_err(|e| image_err(path, format!("{e:?}")))?;
    let (w, h) = decoder.dimensions().ok_or_else(|| image_err(path, "JPEG without dimensions"))?;
    let px = data.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    Image::from_vec(w, h, px).map_err(|e| image_err(path, e))
}

/// Reads a raw 16-bit single-channel depth PNG (values in sensor units). Any other format is a
/// [`IoError::DepthFormat`] error.
pub fn read_depth_raw(path: &Path) -> Result<Image<u16>> {
    let bytes = read_bytes(path)?;
    if !bytes.starts_with(b"\x89PNG") {
        return Err(IoError::DepthFormat { path: path.to_path_buf(), found: "not a PNG file".into() });
    }
    let raw = decode_png(path, &bytes, false)?;
    if raw.color != png::ColorType::Grayscale || raw.bits != png::BitDepth::Sixteen {
        return Err(IoError::DepthFormat {
            path: path.to_path_buf(),
            found: format!("a {}-bit {:?} PNG", raw.bits as u8, raw.color),
        });
    }
    let px = raw.data.chunks_exact(2).map(|c| u16::from_be_bytes([c[0], c[1]])).collect();
    Image::from_vec(raw.width, raw.height, px).map_err(|e| image_err(path, e))
}

/// Reads an 8-bit single-channel PNG, e.g. a label mask (one id per pixel).
pub fn read_gray8(path: &Path) -> Result<Image<u8>> {
    let bytes = read_bytes(path)?;
    if !bytes.starts_with(b"\x89PNG") {
        return Err(image_err(path, "not a PNG file"));
    }
    let raw = decode_png(path, &bytes, false)?;
    if raw.color != png::ColorType::Grayscale || raw.bits != png::BitDepth::Eight {
        return Err(image_err(path, format!("a {}-bit {:?} PNG; expected 8-bit grayscale", raw.bits as u8, raw.color)));
    }
    Image::from_vec(raw.width, raw.height, raw.data).map_err(|e| image_err(path, e))
}

/// Reads a depth PNG as metres: `raw / depth_scale`; 0 and `invalid` become 0 (no depth).
pub fn read_depth_m(path: &Path, depth_scale: f64, invalid: Option<u16>) -> Result<Image<f32>> {
    let raw = read_depth_raw(path)?;
    let inv = 1.0 / depth_scale;
    let px =
        raw.data().iter().map(|&d| if d == 0 || Some(d) == invalid { 0.0 } else { (d as f64 * inv) as f32 }).collect();
    Image::from_vec(raw.width(), raw.height(), px).map_err(|e| image_err(path, e))
}

fn encode_png(
    w: &mut dyn std::io::Write,
    width: usize,
    height: usize,
    color: png::ColorType,
    bits: png::BitDepth,
    data: &[u8],
) -> std::io::Result<()> {
    let mut enc = png::Encoder::new(w, width as u32, height as u32);
    enc.set_color(color);
    enc.set_depth(bits);
    let mut writer = enc.write_header().map_err(std::io::Error::other)?;
    writer.write_image_data(data).map_err(std::io::Error::other)?;
    writer.finish().map_err(std::io::Error::other)
}

/// Writes an 8-bit RGB PNG (atomically).
pub fn write_rgb_png(path: &Path, img: &Image<Rgb8>) -> Result<()> {
    let data: Vec<u8> = img.data().iter().flatten().copied().collect();
    write_atomic(path, |w| encode_png(w, img.width(), img.height(), png::ColorType::Rgb, png::BitDepth::Eight, &data))
}

/// Writes an 8-bit grayscale PNG (atomically), e.g. label masks.
pub fn write_gray8_png(path: &Path, img: &Image<u8>) -> Result<()> {
    write_atomic(path, |w| {
        encode_png(w, img.width(), img.height(), png::ColorType::Grayscale, png::BitDepth::Eight, img.data())
    })
}

/// Writes a 16-bit grayscale PNG (atomically), e.g. depth in sensor units.
pub fn write_gray16_png(path: &Path, img: &Image<u16>) -> Result<()> {
    let data: Vec<u8> = img.data().iter().flat_map(|v| v.to_be_bytes()).collect();
    write_atomic(path, |w| {
        encode_png(w, img.width(), img.height(), png::ColorType::Grayscale, png::BitDepth::Sixteen, &data)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("rodyn-img-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    #[test]
    fn png_round_trips() {
        let rgb = Image::from_fn(7, 5, |x, y| [x as u8 * 30, y as u8 * 40, 7]);
        let p = tmp("rgb.png");
        write_rgb_png(&p, &rgb).unwrap();
        assert_eq!(read_rgb(&p).unwrap(), rgb);
        let depth = Image::from_fn(7, 5, |x, y| (x * 1000 + y) as u16);
        let p = tmp("depth.png");
        write_gray16_png(&p, &depth).unwrap();
        assert_eq!(read_depth_raw(&p).unwrap(), depth);
        let mask = Image::from_fn(7, 5, |x, y| (x + 7 * y) as u8);
        let pm = tmp("mask.png");
        write_gray8_png(&pm, &mask).unwrap();
        assert_eq!(read_gray8(&pm).unwrap(), mask);
        assert!(read_gray8(&p).unwrap_err().to_string().contains("expected 8-bit"));
        let m = read_depth_m(&p, 1000.0, Some(3)).unwrap();
        assert_eq!(m[(1, 0)], 1.0);
        assert_eq!(m[(0, 3)], 0.0);
        assert_eq!(m[(0, 2)], 0.002);
    }

    #[test]
    fn bad_images_are_named_errors() {
        let p = tmp("gray8.png");
        write_gray8_png(&p, &Image::filled(4, 4, 9u8)).unwrap();
        let e = read_depth_raw(&p).unwrap_err().to_string();
        assert!(e.contains("gray8.png") && e.contains("8-bit") && e.contains("16-bit"), "{e}");
        // Truncated PNG.
        let rgb = Image::from_fn(64, 64, |x, y| [(x * y) as u8, x as u8, y as u8]);
        let p = tmp("trunc.png");
        write_rgb_png(&p, &rgb).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
        let e = read_rgb(&p).unwrap_err().to_string();
        assert!(e.contains("trunc.png"), "{e}");
        let p = tmp("garbage.png");
        std::fs::write(&p, b"hello").unwrap();
        assert!(read_rgb(&p).unwrap_err().to_string().contains("not a PNG or JPEG"));
        let e = read_rgb(&tmp("missing.png")).unwrap_err().to_string();
        assert!(e.contains("missing.png"), "{e}");
    }
}
