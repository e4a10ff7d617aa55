//! Exact Euclidean distance transform (Felzenszwalb & Huttenlocher, "Distance Transforms of
//! Sampled Functions", ToC 2012) and bilinear sampling with gradient.
//!
//! For a set of feature pixels `S` (edges, mask pixels) the transform is
//! `D(p) = min_{q in S} |p - q|`. Squared distance separates:
//! `D^2(x, y) = min_x' [ (x - x')^2 + g(x', y)^2 ]` with `g(x', y)` the distance along column
//! `x'` to the nearest feature. Pass 1 computes `g` by a forward and a backward scan per column
//! (integers, exact); pass 2 takes, per row, the lower envelope of the parabolas
//! `(x - x')^2 + g(x', y)^2` in one sweep (intersections in f64; all squared distances are
//! integers below 2^24 for images up to 2896x2896, so the f32 result is exact). Rows run in
//! parallel. [`distance_transform_reference`] is the brute-force twin.
//!
//! Where `S` is empty every distance is `f32::INFINITY`.

use crate::imgproc::image_from;
use crate::Mask;
use rayon::prelude::*;
use rodyn_geom::Image;

/// Column distance of a pixel with no feature in its column.
const NO_FEATURE: u32 = u32::MAX;

/// Squared Euclidean distance (pixels^2) from every pixel to the nearest set pixel of
/// `features`; `f32::INFINITY` everywhere if none is set.
pub fn squared_distance_transform(features: &Mask) -> Image<f32> {
    transform(features, false)
}

/// Euclidean distance (pixels) to the nearest set pixel: the square root of
/// [`squared_distance_transform`].
pub fn distance_transform(features: &Mask) -> Image<f32> {
    transform(features, true)
}

fn transform(features: &Mask, take_sqrt: bool) -> Image<f32> {
    let (w, h) = (features.width(), features.height());
    let f = features.data();
    // Pass 1: distance along each column, scanned row by row so the inner loops run along
    // contiguous memory and vectorise (NO_FEATURE saturates).
    let mut g = vec![NO_FEATURE; w * h];
    for y in 0..h {
        let (done, rest) = g.split_at_mut(y * w);
        let row = &mut rest[..w];
        let frow = &f[y * w..(y + 1) * w];
        if y == 0 {
            for (gi, &fi) in row.iter_mut().zip(frow) {
                *gi = if fi { 0 } else { NO_FEATURE };
            }
        } else {
            let prev = &done[(y - 1) * w..];
            for ((gi, &fi), &p) in row.iter_mut().zip(frow).zip(prev) {
                *gi = if fi { 0 } else { p.saturating_add(1) };
            }
        }
    }
    for y in (0..h.saturating_sub(1)).rev() {
        let (head, below) = g.split_at_mut((y + 1) * w);
        let row = &mut head[y * w..];
        for (gi, &b) in row.iter_mut().zip(&below[..w]) {
            *gi = (*gi).min(b.saturating_add(1));
        }
    }
    // Pass 2: lower envelope of parabolas per row (rows in parallel), then the square root.
    let mut out = vec![f32::INFINITY; w * h];
    if w > 0 {
        out.par_chunks_mut(w).zip(g.par_chunks(w)).for_each_init(
            || (Vec::with_capacity(w), Vec::with_capacity(w + 1)),
            |(v, z), (orow, grow)| {
                lower_envelope(grow, orow, v, z);
                if take_sqrt {
                    orow.iter_mut().for_each(|d| *d = (*d as f64).sqrt() as f32);
                }
            },
        );
    }
    image_from(w, h, out)
}

/// One row of pass 2: `out[p] = min_q (p - q)^2 + g[q]^2` over columns `q` with a feature.
/// `v` (parabola apexes) and `z` (envelope breakpoints) are scratch.
fn lower_envelope(g: &[u32], out: &mut [f32], v: &mut Vec<usize>, z: &mut Vec<f64>) {
    v.clear();
    z.clear();
    let cost = |q: usize| {
        let gq = g[q] as f64;
        gq * gq
    };
    // Intersection abscissa of the parabolas rooted at q and r (q > r).
    let meet = |q: usize, r: usize| {
        let (qf, rf) = (q as f64, r as f64);
        ((cost(q) + qf * qf) - (cost(r) + rf * rf)) / (2.0 * (qf - rf))
    };
    for (q, &gq) in g.iter().enumerate() {
        if gq == NO_FEATURE {
            continue;
        }
        if v.is_empty() {
            v.push(q);
            z.push(f64::NEG_INFINITY);
            continue;
        }
        let mut s = meet(q, v[v.len() - 1]);
        // z[0] is -inf, so the loop always stops with one parabola left.
        while v.len() > 1 && s <= z[z.len() - 1] {
            v.pop();
            z.pop();
            s = meet(q, v[v.len() - 1]);
        }
        v.push(q);
        z.push(s);
    }
    if v.is_empty() {
        return; // no feature in the whole image: `out` stays infinite
    }
    let mut k = 0;
    for (p, o) in out.iter_mut().enumerate() {
        while k + 1 < v.len() && z[k + 1] < p as f64 {
            k += 1;
        }
        let d = p as f64 - v[k] as f64;
        *o = (d * d + cost(v[k])) as f32;
    }
}

/// Brute-force twin of [`distance_transform`]: every pixel against every feature. O(N^2).
pub fn distance_transform_reference(features: &Mask) -> Image<f32> {
    let (w, h) = (features.width(), features.height());
    let pts: Vec<(i64, i64)> = (0..h)
        .flat_map(|y| (0..w).map(move |x| (x, y)))
        .filter(|&(x, y)| features[(x, y)])
        .map(|(x, y)| (x as i64, y as i64))
        .collect();
    Image::from_fn(w, h, |x, y| {
        let best = pts.iter().map(|&(px, py)| (px - x as i64).pow(2) + (py - y as i64).pow(2)).min();
        best.map_or(f32::INFINITY, |d2| (d2 as f64).sqrt() as f32)
    })
}

/// A distance transform's value and its gradient at a continuous pixel position.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DistanceSample {
    /// Bilinearly interpolated distance, pixels.
    pub value: f32,
    /// d value / d u (pixels per pixel), the derivative of the bilinear interpolant.
    pub d_du: f32,
    /// d value / d v.
    pub d_dv: f32,
}

/// The distance transform of an edge map, ready for bilinear look-ups by the edge tracker
/// (residual = distance at the projected edge pixel, SPEC section 4).
#[derive(Clone, Debug)]
pub struct DistanceField {
    distances: Image<f32>,
}

impl DistanceField {
    /// The exact distance transform of `edges`.
    pub fn new(edges: &Mask) -> Self {
        Self { distances: distance_transform(edges) }
    }

    /// The distance image (pixels; infinite everywhere if there were no edges).
    pub fn distances(&self) -> &Image<f32> {
        &self.distances
    }

    /// Bilinear value and gradient at `(u, v)` (pixel centres at integers). `None` outside
    /// `[0, w-1] x [0, h-1]`, for a non-finite position, or if the image had no edges.
    /// On a cell border the gradient is that of the cell to the lower right (the last row and
    /// column use the cell to their upper left).
    #[inline]
    pub fn sample(&self, u: f64, v: f64) -> Option<DistanceSample> {
        let (w, h) = (self.distances.width(), self.distances.height());
        if !(u >= 0.0 && v >= 0.0 && u <= (w as f64 - 1.0) && v <= (h as f64 - 1.0)) || w < 2 || h < 2 {
            return None;
        }
        // u, v >= 0 here, so truncation is the floor (and needs no libm call without SSE4.1).
        let x0 = (u as usize).min(w - 2);
        let y0 = (v as usize).min(h - 2);
        let (fx, fy) = (u - x0 as f64, v - y0 as f64);
        let d = self.distances.data();
        let p = |dx: usize, dy: usize| d[(y0 + dy) * w + x0 + dx] as f64;
        let (p00, p10, p01, p11) = (p(0, 0), p(1, 0), p(0, 1), p(1, 1));
        if !(p00.is_finite() && p10.is_finite() && p01.is_finite() && p11.is_finite()) {
            return None;
        }
        let top = p00 + (p10 - p00) * fx;
        let bottom = p01 + (p11 - p01) * fx;
        Some(DistanceSample {
            value: (top + (bottom - top) * fy) as f32,
            d_du: ((p10 - p00) * (1.0 - fy) + (p11 - p01) * fy) as f32,
            d_dv: (bottom - top) as f32,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    fn random_mask(w: usize, h: usize, seed: u64, per_mille: usize) -> Mask {
        let mut rng = SplitMix64::new(seed, 0);
        Image::from_fn(w, h, |_, _| rng.below(1000) < per_mille)
    }

    #[test]
    fn matches_brute_force_exactly() {
        for (seed, (w, h), density) in
            [(1, (17, 13), 30), (2, (40, 9), 5), (3, (1, 20), 100), (4, (23, 1), 100), (5, (31, 29), 1)]
        {
            let m = random_mask(w, h, seed, density);
            assert_eq!(distance_transform(&m), distance_transform_reference(&m), "seed {seed}");
        }
        // A single pixel in a corner: the largest distances.
        let mut m = Image::filled(64, 48, false);
        m[(0, 0)] = true;
        let d = distance_transform(&m);
        assert_eq!(d, distance_transform_reference(&m));
        assert_eq!(d[(63, 47)], ((63.0f64 * 63.0 + 47.0 * 47.0).sqrt()) as f32);
        // No features: infinite, and sampling gives None.
        let empty = Image::filled(8, 8, false);
        assert!(distance_transform(&empty).data().iter().all(|v| v.is_infinite()));
        assert!(DistanceField::new(&empty).sample(3.0, 3.0).is_none());
        assert_eq!(distance_transform(&Image::filled(0, 0, false)).data().len(), 0);
    }

    /// Bilinear gradient against central differences (step 1e-4 px) inside a cell, where the
    /// interpolant is smooth: the sampled values are rounded to f32 (~1e-6 of distances ~10 px),
    /// which the difference quotient amplifies by 1/(2e-4).
    const GRADIENT_TOLERANCE: f64 = 1e-2;

    #[test]
    fn sample_value_and_gradient() {
        let m = random_mask(30, 20, 9, 20);
        let field = DistanceField::new(&m);
        let dist = field.distances();
        // At integer positions the value is the pixel's distance.
        assert_eq!(field.sample(7.0, 5.0).map(|s| s.value), Some(dist[(7, 5)]));
        assert_eq!(field.sample(29.0, 19.0).map(|s| s.value), Some(dist[(29, 19)]));
        for &(u, v) in &[(3.3, 4.6), (10.5, 10.25), (28.9, 18.1), (0.2, 0.7)] {
            let s = field.sample(u, v).unwrap();
            let eps = 1e-4;
            let val = |u: f64, v: f64| field.sample(u, v).unwrap().value as f64;
            let du = (val(u + eps, v) - val(u - eps, v)) / (2.0 * eps);
            let dv = (val(u, v + eps) - val(u, v - eps)) / (2.0 * eps);
            assert!((du - s.d_du as f64).abs() < GRADIENT_TOLERANCE, "{u} {v}: {du} vs {}", s.d_du);
            assert!((dv - s.d_dv as f64).abs() < GRADIENT_TOLERANCE, "{u} {v}: {dv} vs {}", s.d_dv);
        }
        assert!(field.sample(-0.01, 3.0).is_none());
        assert!(field.sample(3.0, 19.01).is_none());
        assert!(field.sample(f64::NAN, 3.0).is_none());
    }
}
