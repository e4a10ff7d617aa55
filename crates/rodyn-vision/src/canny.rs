//! Canny edges on 8-bit grey images, with the thresholds OpenCV's `cv2.Canny` takes.
//!
//! 1. Sobel 3x3 derivatives `gx`, `gy` (replicate border), integer.
//! 2. Magnitude `|gx| + |gy|` ([`GradientNorm::L1`], OpenCV's default and the released
//!    RoDyn-SLAM code's) or `sqrt(gx^2 + gy^2)` ([`GradientNorm::L2`]; compared squared, exact).
//! 3. Non-maximum suppression along the gradient quantised to 4 directions (sector borders at
//!    22.5 and 67.5 degrees). Horizontal and vertical maxima must be strictly above the
//!    neighbour on the left/above and at least the one on the right/below, so a symmetric step
//!    (two pixels of equal magnitude) keeps exactly one: the left/upper one. Diagonal maxima
//!    must be strictly above both neighbours. Outside the image the magnitude is 0.
//! 4. Hysteresis: a maximum is an edge if its magnitude is `> low` and it is 8-connected,
//!    through such maxima, to one with magnitude `> high`.
//!
//! No blur is applied (as `cv2.Canny`); blur first with [`crate::gaussian_blur`] if wanted.
//!
//! Own code rather than imageproc: its Canny is a small part of a crate that (0.26, per its
//! published manifest) pulls `image` 0.25, `rand` 0.9, `rand_distr`, `itertools`, `num` and a
//! second `nalgebra` (^0.34, the workspace has 0.33) into a 2-core build (its build cost was not
//! measured); this one is ~150 lines with a tested twin.
//! [`canny`] runs the first two passes over rows in parallel; [`canny_reference`] is the plain
//! twin (per-pixel functions, hysteresis by sweeping to a fixed point) the tests compare with.

use crate::error::{check_config, Result};
use crate::imgproc::image_from;
use crate::Mask;
use rayon::prelude::*;
use rodyn_geom::Image;
use serde::{Deserialize, Serialize};

/// How the gradient magnitude is measured.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum GradientNorm {
    /// `|gx| + |gy|` (OpenCV's default, `L2gradient=false`).
    L1,
    /// `sqrt(gx^2 + gy^2)`.
    L2,
}

/// Canny thresholds (on the gradient magnitude of Sobel 3x3 derivatives of 8-bit grey levels).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CannyConfig {
    /// Lower hysteresis threshold: maxima with magnitude `> low` may continue an edge.
    /// Default 70 (TUM, SPEC section 4).
    pub low: f32,
    /// Upper threshold: maxima with magnitude `> high` start an edge. Default 90 (TUM).
    pub high: f32,
    /// Magnitude norm. Default L1, as `cv2.Canny` and the released code.
    /// Not a setting of a SLAM run (see rodyn-slam's config).
    #[serde(skip)]
    pub norm: GradientNorm,
}

impl Default for CannyConfig {
    fn default() -> Self {
        Self::tum()
    }
}

impl CannyConfig {
    /// TUM RGB-D thresholds, 70/90 (SPEC section 4).
    pub fn tum() -> Self {
        Self { low: 70.0, high: 90.0, norm: GradientNorm::L1 }
    }

    /// BONN thresholds, 100/150 (SPEC section 4).
    pub fn bonn() -> Self {
        Self { low: 100.0, high: 150.0, norm: GradientNorm::L1 }
    }

    /// Checks `0 <= low <= high`, both finite.
    pub fn validate(&self) -> Result<()> {
        check_config("low", self.low as f64, "a finite threshold >= 0", self.low >= 0.0)?;
        check_config("high", self.high as f64, "a finite threshold >= low", self.high >= self.low)
    }

    /// Integer thresholds on the compared magnitude metric (L1, or L2 squared): for an integer
    /// `m`, `m > t` (real) iff `m > floor(t)`.
    fn int_thresholds(&self) -> (i64, i64) {
        let metric = |t: f32| match self.norm {
            GradientNorm::L1 => (t as f64).floor() as i64,
            GradientNorm::L2 => ((t as f64) * (t as f64)).floor() as i64,
        };
        (metric(self.low), metric(self.high))
    }
}

/// Quantised gradient direction for non-maximum suppression.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Dir {
    /// Gradient mostly along x: compare left and right.
    Horizontal,
    /// Mostly along y: compare above and below.
    Vertical,
    /// gx and gy of one sign: compare (x-1, y-1) and (x+1, y+1).
    DiagDown,
    /// Opposite signs: compare (x+1, y-1) and (x-1, y+1).
    DiagUp,
}

const TAN_22_5: f64 = 0.414_213_562_373_095_05;
const TAN_67_5: f64 = 2.414_213_562_373_095;

fn direction(gx: i32, gy: i32) -> Dir {
    let (ax, ay) = (gx.unsigned_abs() as f64, gy.unsigned_abs() as f64);
    if ay < ax * TAN_22_5 {
        Dir::Horizontal
    } else if ay > ax * TAN_67_5 {
        Dir::Vertical
    } else if (gx ^ gy) < 0 {
        Dir::DiagUp
    } else {
        Dir::DiagDown
    }
}

fn metric(gx: i32, gy: i32, norm: GradientNorm) -> i64 {
    match norm {
        GradientNorm::L1 => (gx.abs() + gy.abs()) as i64,
        GradientNorm::L2 => (gx as i64) * (gx as i64) + (gy as i64) * (gy as i64),
    }
}

/// Pixel states after suppression.
const NONE: u8 = 0;
const WEAK: u8 = 1;
const STRONG: u8 = 2;

/// Canny edge map of an 8-bit grey image (see the module doc for the exact rules).
pub fn canny(gray: &Image<u8>, config: &CannyConfig) -> Result<Mask> {
    config.validate()?;
    let (w, h) = (gray.width(), gray.height());
    if w == 0 || h == 0 {
        return Ok(Image::filled(w, h, false));
    }
    let (low, high) = config.int_thresholds();
    let src = gray.data();
    // Pass 1: magnitude metric and direction, rows in parallel.
    let mut mag = vec![0i64; w * h];
    let mut dir = vec![Dir::Horizontal; w * h];
    mag.par_chunks_mut(w).zip(dir.par_chunks_mut(w)).enumerate().for_each(|(y, (mrow, drow))| {
        let r = |yy: usize| &src[yy * w..(yy + 1) * w];
        let (up, mid, down) = (r(y.saturating_sub(1)), r(y), r((y + 1).min(h - 1)));
        for x in 0..w {
            let (xl, xr) = (x.saturating_sub(1), (x + 1).min(w - 1));
            let p = |row: &[u8], xx: usize| row[xx] as i32;
            let gx = (p(up, xr) - p(up, xl)) + 2 * (p(mid, xr) - p(mid, xl)) + (p(down, xr) - p(down, xl));
            let gy = (p(down, xl) - p(up, xl)) + 2 * (p(down, x) - p(up, x)) + (p(down, xr) - p(up, xr));
            mrow[x] = metric(gx, gy, config.norm);
            drow[x] = direction(gx, gy);
        }
    });
    // Pass 2: non-maximum suppression into states, rows in parallel.
    let mut state = vec![NONE; w * h];
    state.par_chunks_mut(w).enumerate().for_each(|(y, srow)| {
        let at = |x: isize, yy: isize| -> i64 {
            if x < 0 || yy < 0 || x >= w as isize || yy >= h as isize {
                0
            } else {
                mag[yy as usize * w + x as usize]
            }
        };
        let yi = y as isize;
        for x in 0..w {
            let m = mag[y * w + x];
            if m <= low {
                continue;
            }
            let xi = x as isize;
            let is_max = match dir[y * w + x] {
                Dir::Horizontal => m > at(xi - 1, yi) && m >= at(xi + 1, yi),
                Dir::Vertical => m > at(xi, yi - 1) && m >= at(xi, yi + 1),
                Dir::DiagDown => m > at(xi - 1, yi - 1) && m > at(xi + 1, yi + 1),
                Dir::DiagUp => m > at(xi + 1, yi - 1) && m > at(xi - 1, yi + 1),
            };
            if is_max {
                srow[x] = if m > high { STRONG } else { WEAK };
            }
        }
    });
    // Pass 3: hysteresis from every strong pixel through weak ones (8-connected).
    let mut edge = vec![false; w * h];
    let mut stack: Vec<usize> = Vec::new();
    for i in 0..w * h {
        if state[i] != STRONG || edge[i] {
            continue;
        }
        edge[i] = true;
        stack.push(i);
        while let Some(j) = stack.pop() {
            let (x, y) = (j % w, j / w);
            for ny in y.saturating_sub(1)..=(y + 1).min(h - 1) {
                for nx in x.saturating_sub(1)..=(x + 1).min(w - 1) {
                    let k = ny * w + nx;
                    if state[k] != NONE && !edge[k] {
                        edge[k] = true;
                        stack.push(k);
                    }
                }
            }
        }
    }
    Ok(image_from(w, h, edge))
}

/// The plain twin of [`canny`]: per-pixel Sobel with clamped reads, direction from `atan2`,
/// hysteresis by sweeping until nothing changes. Slow; for tests.
pub fn canny_reference(gray: &Image<u8>, config: &CannyConfig) -> Result<Mask> {
    config.validate()?;
    let (w, h) = (gray.width() as isize, gray.height() as isize);
    let (low, high) = config.int_thresholds();
    let px = |x: isize, y: isize| gray[(x.clamp(0, w - 1) as usize, y.clamp(0, h - 1) as usize)] as i32;
    let grad = |x: isize, y: isize| {
        let mut gx = 0;
        let mut gy = 0;
        for (k, wgt) in [(-1isize, 1), (0, 2), (1, 1)] {
            gx += wgt * (px(x + 1, y + k) - px(x - 1, y + k));
            gy += wgt * (px(x + k, y + 1) - px(x + k, y - 1));
        }
        (gx, gy)
    };
    let mag = |x: isize, y: isize| -> i64 {
        if x < 0 || y < 0 || x >= w || y >= h {
            return 0;
        }
        let (gx, gy) = grad(x, y);
        metric(gx, gy, config.norm)
    };
    let mut state = Image::filled(w as usize, h as usize, NONE);
    for y in 0..h {
        for x in 0..w {
            let m = mag(x, y);
            if m <= low {
                continue;
            }
            let (gx, gy) = grad(x, y);
            // Angle of the gradient folded to [0, 180) degrees.
            let angle = (gy as f64).atan2(gx as f64).to_degrees().rem_euclid(180.0);
            let is_max = if !(22.5..157.5).contains(&angle) {
                m > mag(x - 1, y) && m >= mag(x + 1, y)
            } else if (67.5..=112.5).contains(&angle) {
                m > mag(x, y - 1) && m >= mag(x, y + 1)
            } else if angle < 90.0 {
                m > mag(x - 1, y - 1) && m > mag(x + 1, y + 1)
            } else {
                m > mag(x + 1, y - 1) && m > mag(x - 1, y + 1)
            };
            if is_max {
                state[(x as usize, y as usize)] = if m > high { STRONG } else { WEAK };
            }
        }
    }
    let mut edge = Image::filled(w as usize, h as usize, false);
    for y in 0..h as usize {
        for x in 0..w as usize {
            edge[(x, y)] = state[(x, y)] == STRONG;
        }
    }
    loop {
        let mut changed = false;
        for y in 0..h {
            for x in 0..w {
                let (ux, uy) = (x as usize, y as usize);
                if edge[(ux, uy)] || state[(ux, uy)] != WEAK {
                    continue;
                }
                let near_edge = (-1..=1).any(|dy| {
                    (-1..=1).any(|dx| {
                        let (nx, ny) = (x + dx, y + dy);
                        nx >= 0 && ny >= 0 && nx < w && ny < h && edge[(nx as usize, ny as usize)]
                    })
                });
                if near_edge {
                    edge[(ux, uy)] = true;
                    changed = true;
                }
            }
        }
        if !changed {
            return Ok(edge);
        }
    }
}

/// The `(x, y)` coordinates of the set pixels of a mask, row by row.
pub fn set_pixels(mask: &Mask) -> Vec<(u32, u32)> {
    let w = mask.width();
    mask.data().iter().enumerate().filter(|(_, &e)| e).map(|(i, _)| ((i % w) as u32, (i / w) as u32)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pattern::value_noise;

    /// A dark image with a bright axis-aligned rectangle `[x0, x1] x [y0, y1]` (inclusive).
    fn rectangle(
        w: usize,
        h: usize,
        (x0, y0, x1, y1): (usize, usize, usize, usize),
        dark: u8,
        bright: u8,
    ) -> Image<u8> {
        Image::from_fn(w, h, |x, y| if (x0..=x1).contains(&x) && (y0..=y1).contains(&y) { bright } else { dark })
    }

    #[test]
    fn rectangle_edges_lie_on_its_border_one_pixel_thick_and_closed() {
        let (x0, y0, x1, y1) = (10, 8, 40, 30);
        let img = rectangle(52, 40, (x0, y0, x1, y1), 20, 220);
        for norm in [GradientNorm::L1, GradientNorm::L2] {
            let cfg = CannyConfig { norm, ..CannyConfig::tum() };
            let e = canny(&img, &cfg).unwrap();
            // Along each side (away from the corners) exactly one edge pixel per crossing line,
            // at the documented side of the step: left/upper pixel of each equal pair.
            for y in y0 + 2..y1 - 1 {
                let xs: Vec<usize> = (0..52).filter(|&x| e[(x, y)]).collect();
                assert_eq!(xs, vec![x0 - 1, x1], "row {y} {norm:?}");
            }
            for x in x0 + 2..x1 - 1 {
                let ys: Vec<usize> = (0..40).filter(|&y| e[(x, y)]).collect();
                assert_eq!(ys, vec![y0 - 1, y1], "column {x} {norm:?}");
            }
            // Every edge pixel is within one pixel of the rectangle's border.
            for (x, y) in set_pixels(&e) {
                let (x, y) = (x as usize, y as usize);
                let near_x = (x0 - 1..=x1 + 1).contains(&x) && (y0 - 1..=y1 + 1).contains(&y);
                let inner = (x0 + 1..x1).contains(&x) && (y0 + 1..y1).contains(&y);
                assert!(near_x && !inner, "stray edge at ({x}, {y})");
            }
            // Closed: a 4-connected fill from the centre through non-edge pixels never reaches
            // the image border.
            let mut seen = Image::filled(52, 40, false);
            let mut stack = vec![(25usize, 19usize)];
            while let Some((x, y)) = stack.pop() {
                if seen[(x, y)] || e[(x, y)] {
                    continue;
                }
                assert!(x > 0 && y > 0 && x < 51 && y < 39, "contour open ({norm:?})");
                seen[(x, y)] = true;
                stack.extend([(x - 1, y), (x + 1, y), (x, y - 1), (x, y + 1)]);
            }
            assert_eq!(canny_reference(&img, &cfg).unwrap(), e);
        }
    }

    #[test]
    fn thresholds_behave_as_documented() {
        // A vertical step of contrast c: the two pixels beside it have magnitude 4c (L1 and L2,
        // gy = 0); suppression keeps the left one, so an edge is one pixel per row.
        let step = |c: u8| Image::from_fn(20, 12, |x, _| if x >= 10 { 50 + c } else { 50 });
        let count = |img: &Image<u8>, low: f32, high: f32| {
            let cfg = CannyConfig { low, high, norm: GradientNorm::L1 };
            set_pixels(&canny(img, &cfg).unwrap()).len()
        };
        assert_eq!(count(&step(23), 70.0, 90.0), 12, "92 > high: an edge down the whole column");
        assert_eq!(count(&step(22), 70.0, 90.0), 0, "88 > low but no seed above high");
        assert_eq!(count(&step(22), 70.0, 88.0), 0, "88 is not > 88 (strict)");
        assert_eq!(count(&step(22), 70.0, 87.9), 12);
        assert_eq!(count(&step(22), 88.0, 88.0), 0);
        assert_eq!(count(&step(22), 87.0, 87.0), 12);
        // Hysteresis: contrast 25 (magnitude 100 > high) in rows 0-9, 20 (80: above low only)
        // in rows 10-19, 15 (60) below. The weak part is an edge only while connected to the seed.
        let c_of = |y: usize| {
            if y < 10 {
                25
            } else if y < 20 {
                20
            } else {
                15
            }
        };
        let blocks = Image::from_fn(20, 30, |x, y| if x >= 10 { 50 + c_of(y) } else { 50 });
        let weak_only = Image::from_fn(20, 30, |x, y| if x >= 10 { 50 + c_of(y).min(20) } else { 50 });
        let cfg = CannyConfig::tum();
        let has_edge = |e: &Mask, y: usize| (8..=11).any(|x| e[(x, y)]);
        let e = canny(&blocks, &cfg).unwrap();
        assert!((0..10).all(|y| has_edge(&e, y)), "seeded rows");
        assert!((10..20).all(|y| has_edge(&e, y)), "weak rows connected to the seed");
        assert!((22..30).all(|y| !has_edge(&e, y)), "rows below low");
        let e = canny(&weak_only, &cfg).unwrap();
        assert!(set_pixels(&e).is_empty(), "weak rows without a seed");
        assert!(CannyConfig { low: 100.0, high: 90.0, norm: GradientNorm::L1 }.validate().is_err());
        assert!(CannyConfig { low: f32::NAN, ..CannyConfig::tum() }.validate().is_err());
    }

    #[test]
    fn fast_matches_reference_on_textures() {
        for seed in 0..4u64 {
            let tex = value_noise(61, 47, seed, 6.0);
            let img = Image::from_fn(61, 47, |x, y| tex[(x, y)].clamp(0.0, 255.0) as u8);
            for cfg in
                [CannyConfig::tum(), CannyConfig::bonn(), CannyConfig { norm: GradientNorm::L2, ..CannyConfig::tum() }]
            {
                let fast = canny(&img, &cfg).unwrap();
                assert!(set_pixels(&fast).len() > 50, "the texture has edges");
                assert_eq!(fast, canny_reference(&img, &cfg).unwrap(), "seed {seed} {cfg:?}");
            }
        }
        // Degenerate sizes.
        assert_eq!(canny(&Image::filled(1, 1, 7u8), &CannyConfig::tum()).unwrap().data(), &[false]);
        assert_eq!(canny(&Image::filled(0, 3, 7u8), &CannyConfig::tum()).unwrap().width(), 0);
    }
}
