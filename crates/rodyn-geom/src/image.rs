//! A plain row-major image buffer.

/// An 8-bit RGB pixel.
pub type Rgb8 = [u8; 3];

/// Errors constructing an image.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ImageError {
    /// The buffer length does not match `width * height`.
    #[error("image buffer has {got} pixels, expected {width}x{height} = {}", width * height)]
    SizeMismatch {
        /// Width in pixels.
        width: usize,
        /// Height in pixels.
        height: usize,
        /// Pixels in the buffer.
        got: usize,
    },
}

/// A row-major image of `T`: pixel `(x, y)` is `data[y * width + x]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Image<T> {
    width: usize,
    height: usize,
    data: Vec<T>,
}

impl<T: Clone> Image<T> {
    /// An image filled with `value`.
    pub fn filled(width: usize, height: usize, value: T) -> Self {
        Self { width, height, data: vec![value; width * height] }
    }
}

impl<T> Image<T> {
    /// Wraps a buffer; fails if its length is not `width * height`.
    pub fn from_vec(width: usize, height: usize, data: Vec<T>) -> Result<Self, ImageError> {
        if data.len() != width * height {
            return Err(ImageError::SizeMismatch { width, height, got: data.len() });
        }
        Ok(Self { width, height, data })
    }

    /// Builds an image from a function of the pixel coordinates.
    pub fn from_fn(width: usize, height: usize, mut f: impl FnMut(usize, usize) -> T) -> Self {
        let mut data = Vec::with_capacity(width * height);
        for y in 0..height {
            for x in 0..width {
                data.push(f(x, y));
            }
        }
        Self { width, height, data }
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// The pixels, row-major.
    pub fn data(&self) -> &[T] {
        &self.data
    }

    /// The pixels, row-major, mutable.
    pub fn data_mut(&mut self) -> &mut [T] {
        &mut self.data
    }

    /// Consumes the image, returning its buffer.
    pub fn into_vec(self) -> Vec<T> {
        self.data
    }

    /// The pixel at `(x, y)`, or `None` outside the image.
    pub fn get(&self, x: usize, y: usize) -> Option<&T> {
        if x < self.width && y < self.height {
            self.data.get(y * self.width + x)
        } else {
            None
        }
    }

    /// One row.
    pub fn row(&self, y: usize) -> &[T] {
        &self.data[y * self.width..(y + 1) * self.width]
    }
}

impl<T> std::ops::Index<(usize, usize)> for Image<T> {
    type Output = T;
    fn index(&self, (x, y): (usize, usize)) -> &T {
        // x is bounded on its own: the flat index alone would read the next row's pixel.
        assert!(x < self.width, "pixel ({x}, {y}) outside the {}x{} image", self.width, self.height);
        &self.data[y * self.width + x]
    }
}

impl<T> std::ops::IndexMut<(usize, usize)> for Image<T> {
    fn index_mut(&mut self, (x, y): (usize, usize)) -> &mut T {
        assert!(x < self.width, "pixel ({x}, {y}) outside the {}x{} image", self.width, self.height);
        &mut self.data[y * self.width + x]
    }
}

impl Image<f32> {
    /// Bilinear sample at continuous pixel coordinates (pixel centres at integers); `None` if any
    /// of the four neighbours is outside the image.
    pub fn sample_bilinear(&self, x: f64, y: f64) -> Option<f32> {
        let (x0, y0, fx, fy) = bilinear_cell(self.width, self.height, x, y)?;
        let p = |dx: usize, dy: usize| self.data[(y0 + dy) * self.width + x0 + dx] as f64;
        let top = p(0, 0) * (1.0 - fx) + p(1, 0) * fx;
        let bottom = p(0, 1) * (1.0 - fx) + p(1, 1) * fx;
        Some((top * (1.0 - fy) + bottom * fy) as f32)
    }
}

impl Image<Rgb8> {
    /// Bilinear sample of an RGB image, rounded to 8 bits; `None` outside.
    pub fn sample_bilinear(&self, x: f64, y: f64) -> Option<Rgb8> {
        let (x0, y0, fx, fy) = bilinear_cell(self.width, self.height, x, y)?;
        let p = |dx: usize, dy: usize, c: usize| self.data[(y0 + dy) * self.width + x0 + dx][c] as f64;
        let mut out = [0u8; 3];
        for (c, o) in out.iter_mut().enumerate() {
            let top = p(0, 0, c) * (1.0 - fx) + p(1, 0, c) * fx;
            let bottom = p(0, 1, c) * (1.0 - fx) + p(1, 1, c) * fx;
            *o = (top * (1.0 - fy) + bottom * fy).round().clamp(0.0, 255.0) as u8;
        }
        Some(out)
    }
}

/// Top-left integer corner and fractional offsets of the bilinear cell containing `(x, y)`.
fn bilinear_cell(width: usize, height: usize, x: f64, y: f64) -> Option<(usize, usize, f64, f64)> {
    if !(x >= 0.0 && y >= 0.0) || width < 2 || height < 2 {
        return None;
    }
    let (xf, yf) = (x.floor(), y.floor());
    let (x0, y0) = (xf as usize, yf as usize);
    // Allow the last row/column exactly.
    let x0 = if x0 == width - 1 && x == xf { x0 - 1 } else { x0 };
    let y0 = if y0 == height - 1 && y == yf { y0 - 1 } else { y0 };
    if x0 + 1 >= width || y0 + 1 >= height {
        return None;
    }
    Some((x0, y0, x - x0 as f64, y - y0 as f64))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bilinear_on_a_ramp_is_exact() {
        let img = Image::from_fn(5, 4, |x, y| (2 * x + 3 * y) as f32);
        let v = img.sample_bilinear(1.25, 2.5).unwrap();
        assert!((v - (2.5 + 7.5)).abs() < 1e-6);
        assert_eq!(img.sample_bilinear(4.0, 3.0), Some(17.0));
        assert_eq!(img.sample_bilinear(4.01, 1.0), None);
        assert_eq!(img.sample_bilinear(-0.01, 1.0), None);
        assert_eq!(img.sample_bilinear(f64::NAN, 1.0), None);
    }

    #[test]
    #[should_panic(expected = "pixel (3, 0) outside the 3x2 image")]
    fn a_column_past_the_width_is_not_the_next_row() {
        let img = Image::from_fn(3, 2, |x, y| x + 3 * y);
        let _ = img[(3, 0)];
    }

    #[test]
    fn size_is_checked() {
        assert!(Image::from_vec(3, 2, vec![0u8; 5]).is_err());
        assert!(Image::from_vec(3, 2, vec![0u8; 6]).is_ok());
    }
}
