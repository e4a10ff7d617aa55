//! Small image operations: grey conversion, Gaussian blur, resizing.
//!
//! Border handling everywhere is *replicate* (a pixel outside the image takes the value of the
//! nearest pixel inside), and pixel centres sit at integer coordinates (ARCHITECTURE.md).

use crate::error::{check_config, Result};
use rodyn_geom::{Image, Rgb8};

/// Grey level of an RGB pixel by ITU-R BT.601 luma, `Y = 0.299 R + 0.587 G + 0.114 B`, in
/// 14-bit fixed point with rounding (coefficients 4899, 9617, 1868 out of 16384), the same
/// formula OpenCV's `cvtColor(RGB2GRAY)` documents, so edge thresholds tuned on OpenCV's grey
/// images carry over.
pub fn luma(p: Rgb8) -> u8 {
    let y = 4899 * p[0] as u32 + 9617 * p[1] as u32 + 1868 * p[2] as u32;
    ((y + (1 << 13)) >> 14) as u8
}

/// The 8-bit grey image of an RGB image (see [`luma`]).
pub fn rgb_to_gray(img: &Image<Rgb8>) -> Image<u8> {
    let data = img.data().iter().map(|&p| luma(p)).collect();
    image_from(img.width(), img.height(), data)
}

/// An 8-bit image as `f32` in `[0, 255]` (the intensity scale the flow parameters assume).
pub fn gray_to_f32(img: &Image<u8>) -> Image<f32> {
    let data = img.data().iter().map(|&p| p as f32).collect();
    image_from(img.width(), img.height(), data)
}

/// Builds an image from a buffer whose length the caller computed as `w * h`.
pub(crate) fn image_from<T: Clone + Default>(w: usize, h: usize, data: Vec<T>) -> Image<T> {
    debug_assert_eq!(data.len(), w * h);
    // The length is w*h by construction; fall back to a blank image rather than panic.
    Image::from_vec(w, h, data).unwrap_or_else(|_| Image::filled(w, h, T::default()))
}

/// Normalised 1D Gaussian taps for `sigma` (pixels), radius `ceil(3 sigma)`.
fn gaussian_taps(sigma: f32) -> Vec<f32> {
    let radius = (3.0 * sigma).ceil().max(1.0) as usize;
    let mut taps: Vec<f32> =
        (0..=2 * radius).map(|i| (-((i as f32 - radius as f32).powi(2)) / (2.0 * sigma * sigma)).exp()).collect();
    let sum: f32 = taps.iter().sum();
    taps.iter_mut().for_each(|t| *t /= sum);
    taps
}

/// Separable Gaussian blur of standard deviation `sigma_px` (kernel radius `ceil(3 sigma)`,
/// replicate border). Fails on a non-positive or non-finite sigma.
pub fn gaussian_blur(img: &Image<f32>, sigma_px: f32) -> Result<Image<f32>> {
    check_config("sigma_px", sigma_px as f64, "a positive blur width in pixels", sigma_px > 0.0)?;
    let (w, h) = (img.width(), img.height());
    if w == 0 || h == 0 {
        return Ok(img.clone());
    }
    let taps = gaussian_taps(sigma_px);
    let r = (taps.len() / 2) as isize;
    let src = img.data();
    // Horizontal pass.
    let mut tmp = vec![0.0f32; w * h];
    for y in 0..h {
        let row = &src[y * w..(y + 1) * w];
        for x in 0..w {
            let mut acc = 0.0;
            for (k, t) in taps.iter().enumerate() {
                let xx = (x as isize + k as isize - r).clamp(0, w as isize - 1) as usize;
                acc += t * row[xx];
            }
            tmp[y * w + x] = acc;
        }
    }
    // Vertical pass, row by row so the inner loop runs along contiguous memory.
    let mut out = vec![0.0f32; w * h];
    for y in 0..h {
        let dst = &mut out[y * w..(y + 1) * w];
        for (k, t) in taps.iter().enumerate() {
            let yy = (y as isize + k as isize - r).clamp(0, h as isize - 1) as usize;
            let srow = &tmp[yy * w..(yy + 1) * w];
            for (d, s) in dst.iter_mut().zip(srow) {
                *d += t * s;
            }
        }
    }
    Ok(image_from(w, h, out))
}

/// Source coordinate and weights for bilinear resizing along one axis (half-pixel-centre
/// convention: `src = (dst + 0.5) * in / out - 0.5`, clamped to the image).
fn resize_axis(n_in: usize, n_out: usize) -> Vec<(usize, usize, f32)> {
    let scale = n_in as f64 / n_out as f64;
    (0..n_out)
        .map(|d| {
            let s = ((d as f64 + 0.5) * scale - 0.5).clamp(0.0, (n_in - 1) as f64);
            let i0 = s.floor() as usize;
            let i1 = (i0 + 1).min(n_in - 1);
            (i0, i1, (s - i0 as f64) as f32)
        })
        .collect()
}

fn check_resize(w: usize, h: usize, nw: usize, nh: usize) -> Result<()> {
    check_config("new width", nw as f64, "a positive size", nw > 0 && w > 0)?;
    check_config("new height", nh as f64, "a positive size", nh > 0 && h > 0)
}

/// Bilinear resize of an `f32` image to `new_width x new_height` (the convention of
/// `PinholeCamera::scaled`: `src = (dst + 0.5) * s - 0.5`).
pub fn resize_bilinear(img: &Image<f32>, new_width: usize, new_height: usize) -> Result<Image<f32>> {
    let (w, h) = (img.width(), img.height());
    check_resize(w, h, new_width, new_height)?;
    let xs = resize_axis(w, new_width);
    let ys = resize_axis(h, new_height);
    let src = img.data();
    let mut out = Vec::with_capacity(new_width * new_height);
    for &(y0, y1, fy) in &ys {
        let (r0, r1) = (&src[y0 * w..(y0 + 1) * w], &src[y1 * w..(y1 + 1) * w]);
        for &(x0, x1, fx) in &xs {
            let top = r0[x0] + (r0[x1] - r0[x0]) * fx;
            let bottom = r1[x0] + (r1[x1] - r1[x0]) * fx;
            out.push(top + (bottom - top) * fy);
        }
    }
    Ok(image_from(new_width, new_height, out))
}

/// Bilinear resize of an RGB image, each channel rounded to 8 bits.
pub fn resize_bilinear_rgb(img: &Image<Rgb8>, new_width: usize, new_height: usize) -> Result<Image<Rgb8>> {
    let (w, h) = (img.width(), img.height());
    check_resize(w, h, new_width, new_height)?;
    let xs = resize_axis(w, new_width);
    let ys = resize_axis(h, new_height);
    let src = img.data();
    let mut out = Vec::with_capacity(new_width * new_height);
    for &(y0, y1, fy) in &ys {
        for &(x0, x1, fx) in &xs {
            let mut px = [0u8; 3];
            for (c, o) in px.iter_mut().enumerate() {
                let p = |x: usize, y: usize| src[y * w + x][c] as f32;
                let top = p(x0, y0) + (p(x1, y0) - p(x0, y0)) * fx;
                let bottom = p(x0, y1) + (p(x1, y1) - p(x0, y1)) * fx;
                *o = (top + (bottom - top) * fy).round().clamp(0.0, 255.0) as u8;
            }
            out.push(px);
        }
    }
    Ok(image_from(new_width, new_height, out))
}

/// Nearest-neighbour resize (for depth and label images, where averaging would invent values):
/// output pixel `d` reads input pixel `floor((d + 0.5) * in / out)`.
pub fn resize_nearest<T: Copy + Default>(img: &Image<T>, new_width: usize, new_height: usize) -> Result<Image<T>> {
    let (w, h) = (img.width(), img.height());
    check_resize(w, h, new_width, new_height)?;
    let pick =
        |d: usize, n_in: usize, n_out: usize| (((d as f64 + 0.5) * n_in as f64 / n_out as f64) as usize).min(n_in - 1);
    let xs: Vec<usize> = (0..new_width).map(|d| pick(d, w, new_width)).collect();
    let mut out = Vec::with_capacity(new_width * new_height);
    for yd in 0..new_height {
        let row = img.row(pick(yd, h, new_height));
        out.extend(xs.iter().map(|&x| row[x]));
    }
    Ok(image_from(new_width, new_height, out))
}

/// Halves an image by averaging 2x2 blocks (area interpolation; a trailing odd row/column is
/// dropped). The pyramid step of the flow.
pub fn downsample2(img: &Image<f32>) -> Image<f32> {
    let (w, h) = (img.width() / 2, img.height() / 2);
    let src = img.data();
    let sw = img.width();
    let mut out = Vec::with_capacity(w * h);
    for y in 0..h {
        let (r0, r1) = (&src[2 * y * sw..(2 * y + 1) * sw], &src[(2 * y + 1) * sw..(2 * y + 2) * sw]);
        out.extend((0..w).map(|x| 0.25 * (r0[2 * x] + r0[2 * x + 1] + r1[2 * x] + r1[2 * x + 1])));
    }
    image_from(w, h, out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn luma_matches_bt601() {
        for p in [[0u8, 0, 0], [255, 255, 255], [255, 0, 0], [0, 255, 0], [0, 0, 255], [12, 200, 77]] {
            let exact = 0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64;
            assert!((luma(p) as f64 - exact).abs() <= 0.5 + 1e-3, "{p:?}");
        }
    }

    #[test]
    fn blur_keeps_constants_and_mass() {
        let img = Image::filled(13, 9, 7.5f32);
        let b = gaussian_blur(&img, 1.3).unwrap();
        assert!(b.data().iter().all(|v| (v - 7.5).abs() < 1e-5));
        let mut spike = Image::filled(31, 31, 0.0f32);
        spike[(15, 15)] = 1.0;
        let b = gaussian_blur(&spike, 2.0).unwrap();
        let sum: f32 = b.data().iter().sum();
        assert!((sum - 1.0).abs() < 1e-5);
        assert!(gaussian_blur(&img, 0.0).is_err());
        assert!(gaussian_blur(&img, f32::NAN).is_err());
    }

    #[test]
    fn resize_of_a_ramp_is_a_ramp() {
        // f(x) = x: the output pixel d sits at src (d + 0.5) * s - 0.5.
        let img = Image::from_fn(16, 8, |x, _| x as f32);
        let r = resize_bilinear(&img, 8, 4).unwrap();
        for x in 1..7 {
            assert!((r[(x, 2)] - ((x as f32 + 0.5) * 2.0 - 0.5)).abs() < 1e-5);
        }
        let d = downsample2(&img);
        assert_eq!((d.width(), d.height()), (8, 4));
        assert_eq!(d[(3, 1)], 6.5);
        let n = resize_nearest(&Image::from_fn(4, 4, |x, y| (x + 10 * y) as u16), 2, 2).unwrap();
        assert_eq!(n.data(), &[11, 13, 31, 33]);
        assert!(resize_bilinear(&img, 0, 4).is_err());
    }
}
