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

/// Largest decoded image accepted, bytes (1 GiB: a 16-bit RGBA image of 11k x 11k pixels). A
/// corrupt header must not make the reader allocate more (an allocation failure aborts).
const MAX_DECODED_BYTES: usize = 1 << 30;
/// Deflate's largest compression ratio is about 1032:1, so a PNG of `n` bytes cannot decode to
/// more than ~1032 n bytes; a header claiming more is corrupt (checked before allocating).
const DEFLATE_MAX_RATIO: usize = 1100;
/// A JPEG of `n` bytes decodes to well under 4096 n bytes: even a flat 16x16 block of 768
/// decoded bytes costs a byte or two.
const JPEG_MAX_RATIO: usize = 4096;

/// Decoded PNG: size, colour type, bit depth and raw (big-endian for 16-bit) samples.
struct RawPng {
    width: usize,
    height: usize,
    color: png::ColorType,
    bits: png::BitDepth,
    data: Vec<u8>,
}

/// Refuses a header whose decoded size (`w`, `h`, bytes) the file's `len` bytes cannot hold
/// at `max_ratio`, or above rodyn's limit: checked before the decoder allocates.
fn check_claimed_size(
    path: &Path,
    kind: &str,
    (w, h, size): (usize, usize, usize),
    len: usize,
    max_ratio: usize,
) -> Result<()> {
    if size > MAX_DECODED_BYTES || size / max_ratio > len {
        return Err(image_err(
            path,
            format!(
                "header claims {w}x{h} pixels ({size} bytes decoded), more than {len} bytes of {kind} can hold \
                 (or above rodyn's limit of {MAX_DECODED_BYTES} bytes)"
            ),
        ));
    }
    Ok(())
}

fn decode_png(path: &Path, bytes: &[u8], expand: bool) -> Result<RawPng> {
    let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    if expand {
        decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    } else {
        decoder.set_transformations(png::Transformations::IDENTITY);
    }
    let mut reader = decoder.read_info().map_err(|e| image_err(path, e))?;
    let size = reader.output_buffer_size();
    let (w, h) = (reader.info().width as usize, reader.info().height as usize);
    check_claimed_size(path, "PNG", (w, h, size), bytes.len(), DEFLATE_MAX_RATIO)?;
    let mut data = vec![0; size];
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
    decode_rgb(path, &read_bytes(path)?)
}

/// Decodes an 8-bit colour image held in memory (errors name `path`, where it came from).
pub(crate) fn decode_rgb(path: &Path, bytes: &[u8]) -> Result<Image<Rgb8>> {
    if bytes.starts_with(&[0xFF, 0xD8]) {
        return decode_jpeg(path, bytes);
    }
    if !bytes.starts_with(b"\x89PNG") {
        return Err(image_err(path, "not a PNG or JPEG file"));
    }
    let raw = decode_png(path, bytes, true)?;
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
    // The header's size is checked before anything is decoded, as for PNG (JPEG_MAX_RATIO).
    decoder.decode_headers().map_err(|e| image_err(path, format!("{e:?}")))?;
    let (w, h) = decoder.dimensions().ok_or_else(|| image_err(path, "JPEG without dimensions"))?;
    check_claimed_size(path, "JPEG", (w, h, w.saturating_mul(h).saturating_mul(3)), bytes.len(), JPEG_MAX_RATIO)?;
    let data = decoder.decode().map_err(|e| image_err(path, format!("{e:?}")))?;
    let (w, h) = decoder.dimensions().ok_or_else(|| image_err(path, "JPEG without dimensions"))?;
    // A grayscale JPEG decodes to one channel whatever output colour space is asked for.
    let channels = decoder.get_output_colorspace().map_or(3, |c| c.num_components());
    let px = match channels {
        1 => data.iter().map(|&g| [g, g, g]).collect(),
        n if n >= 3 => data.chunks_exact(n).map(|c| [c[0], c[1], c[2]]).collect(),
        n => return Err(image_err(path, format!("JPEG decoded to {n} channels; expected 1 or 3"))),
    };
    Image::from_vec(w, h, px).map_err(|e| image_err(path, e))
}

/// Reads a raw 16-bit single-channel depth PNG (values in sensor units). Any other format is a
/// [`IoError::DepthFormat`] error.
pub fn read_depth_raw(path: &Path) -> Result<Image<u16>> {
    decode_depth_raw(path, &read_bytes(path)?)
}

/// [`read_depth_raw`] of PNG bytes already read (errors name `path`).
pub(crate) fn decode_depth_raw(path: &Path, bytes: &[u8]) -> Result<Image<u16>> {
    if !bytes.starts_with(b"\x89PNG") {
        return Err(IoError::DepthFormat { path: path.to_path_buf(), found: "not a PNG file".into() });
    }
    let raw = decode_png(path, bytes, false)?;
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
/// `depth_scale` must be at least 1e-6 units per metre (else a [`IoError::Config`] naming the file).
pub fn read_depth_m(path: &Path, depth_scale: f64, invalid: Option<u16>) -> Result<Image<f32>> {
    crate::camera_config::check_depth_scale(depth_scale, path)?;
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

    /// `name` in a fresh folder of its own, removed when the returned guard drops.
    fn tmp(name: &str) -> (rodyn_testdata::TestDir, std::path::PathBuf) {
        let dir = rodyn_testdata::TestDir::new(&format!("img-{name}"));
        let path = dir.join(name);
        (dir, path)
    }

    #[test]
    fn png_round_trips() {
        let rgb = Image::from_fn(7, 5, |x, y| [x as u8 * 30, y as u8 * 40, 7]);
        let (_dir_p, p) = tmp("rgb.png");
        write_rgb_png(&p, &rgb).unwrap();
        assert_eq!(read_rgb(&p).unwrap(), rgb);
        let depth = Image::from_fn(7, 5, |x, y| (x * 1000 + y) as u16);
        let (_dir_p, p) = tmp("depth.png");
        write_gray16_png(&p, &depth).unwrap();
        assert_eq!(read_depth_raw(&p).unwrap(), depth);
        let mask = Image::from_fn(7, 5, |x, y| (x + 7 * y) as u8);
        let (_dir_pm, pm) = tmp("mask.png");
        write_gray8_png(&pm, &mask).unwrap();
        assert_eq!(read_gray8(&pm).unwrap(), mask);
        assert!(read_gray8(&p).unwrap_err().to_string().contains("expected 8-bit"));
        let m = read_depth_m(&p, 1000.0, Some(3)).unwrap();
        assert_eq!(m[(1, 0)], 1.0);
        assert_eq!(m[(0, 3)], 0.0);
        assert_eq!(m[(0, 2)], 0.002);
    }

    /// CRC-32 (IEEE) of a PNG chunk's type and data.
    fn crc32(bytes: &[u8]) -> u32 {
        let mut crc = !0u32;
        for &b in bytes {
            crc ^= u32::from(b);
            for _ in 0..8 {
                crc = if crc & 1 != 0 { (crc >> 1) ^ 0xEDB8_8320 } else { crc >> 1 };
            }
        }
        !crc
    }

    #[test]
    fn a_header_claiming_a_huge_image_is_an_error_not_an_abort() {
        // Found by tests/fuzz_readers.rs (a mutated IHDR with a valid CRC): the reader allocated
        // the claimed 57 GB before reading the data, and the failed allocation aborted the process.
        let (_dir_p, p) = tmp("huge.png");
        write_rgb_png(&p, &Image::filled(2, 2, [9u8, 9, 9])).unwrap();
        let mut bytes = std::fs::read(&p).unwrap();
        // IHDR data starts at byte 16 (8 signature, 4 length, 4 type): width, height; 300 GB of
        // RGB, more than any machine here can allocate.
        bytes[16..20].copy_from_slice(&1_000_000u32.to_be_bytes());
        bytes[20..24].copy_from_slice(&100_000u32.to_be_bytes());
        let crc = crc32(&bytes[12..29]).to_be_bytes();
        bytes[29..33].copy_from_slice(&crc);
        std::fs::write(&p, &bytes).unwrap();
        for e in [read_rgb(&p).unwrap_err(), read_depth_raw(&p).unwrap_err(), read_gray8(&p).unwrap_err()] {
            let e = e.to_string();
            assert!(e.contains("huge.png") && e.contains("1000000x100000"), "{e}");
        }
    }

    #[test]
    fn a_bad_depth_scale_is_an_error_naming_the_file() {
        // Seen while writing tests/fuzz_readers.rs: a scale of 1e-300 gave infinite depths,
        // 0 or NaN gave inf/NaN depths without an error.
        let (_dir_p, p) = tmp("scale.png");
        write_gray16_png(&p, &Image::filled(2, 2, 60000u16)).unwrap();
        for scale in [0.0, -1.0, f64::NAN, f64::INFINITY, 1e-300] {
            let e = read_depth_m(&p, scale, None).unwrap_err().to_string();
            assert!(e.contains("scale.png") && e.contains("depth_scale"), "{scale}: {e}");
        }
        assert_eq!(read_depth_m(&p, 1e-6, None).unwrap()[(0, 0)], 6e10);
    }

    #[test]
    fn bad_images_are_named_errors() {
        let (_dir_p, p) = tmp("gray8.png");
        write_gray8_png(&p, &Image::filled(4, 4, 9u8)).unwrap();
        let e = read_depth_raw(&p).unwrap_err().to_string();
        assert!(e.contains("gray8.png") && e.contains("8-bit") && e.contains("16-bit"), "{e}");
        // Truncated PNG.
        let rgb = Image::from_fn(64, 64, |x, y| [(x * y) as u8, x as u8, y as u8]);
        let (_dir_p, p) = tmp("trunc.png");
        write_rgb_png(&p, &rgb).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
        let e = read_rgb(&p).unwrap_err().to_string();
        assert!(e.contains("trunc.png"), "{e}");
        let (_dir_p, p) = tmp("garbage.png");
        std::fs::write(&p, b"hello").unwrap();
        assert!(read_rgb(&p).unwrap_err().to_string().contains("not a PNG or JPEG"));
        let e = read_rgb(&tmp("missing.png").1).unwrap_err().to_string();
        assert!(e.contains("missing.png"), "{e}");
    }
}
