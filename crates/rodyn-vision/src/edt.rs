//! Exact Euclidean distance transform (Felzenszwalb & Huttenlocher, "Distance Transforms of
//! Sampled Functions", ToC 2012) and bilinear sampling with gradient.
//!
//! For a set of feature pixels `S` (edges, mask pixels) the transform is
//! `D(p) = min_{q in S} |p - q|`. Squared distance separates:
//! `D^2(x, y) = min_x' [ (x - x')^2 + g(x', y)^2 ]` with `g(x', y)` the distance along column
//! `x'` to the nearest feature. Pass 1 computes `g` by a forward and a backward scan per column
//! (integers, exact); pass 2 takes, per row, the lower envelope of the parabolas
//! `(x - x')^2 + g(x', y)^2` in one sweep (intersections as integer fractions; all squared
//! distances are integers below 2^24 for images up to 2896x2896, so the f32 result is exact). Rows run in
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
    let g = column_distances(features);
    // Pass 2: lower envelope of parabolas per row (rows in parallel), then the square root.
    let mut out = vec![f32::INFINITY; w * h];
    if w > 0 {
        out.par_chunks_mut(w).zip(g.par_chunks(w)).for_each_init(
            || (Vec::with_capacity(w), Vec::with_capacity(w + 1)),
            |(v, z), (orow, grow)| lower_envelope(grow, orow, v, z, take_sqrt),
        );
    }
    image_from(w, h, out)
}

/// Largest bound of [`truncated_distance_transform`] its 16-bit window pass can hold.
pub const MAX_TRUNCATED_PX: usize = 125;

/// The Euclidean distance to the nearest set pixel of `features` where it is at most `max_px`
/// (exactly [`distance_transform`] there), `f32::INFINITY` beyond. Pass 2 is then a minimum
/// over the `2 max_px + 1` columns around each pixel of `dx^2 + min(g, max_px + 1)^2` in 16-bit
/// lanes, branch-free, so it vectorises even on the x86-64 baseline (SSE2 `pminsw`); about 5x
/// faster than the envelope sweep at the edge tracker's bound (12 px). Bounds above
/// [`MAX_TRUNCATED_PX`] take the exact transform and truncate it.
pub fn truncated_distance_transform(features: &Mask, max_px: usize) -> Image<f32> {
    let (w, h) = (features.width(), features.height());
    if max_px > MAX_TRUNCATED_PX {
        let mut d = distance_transform(features);
        d.data_mut().iter_mut().filter(|v| **v > max_px as f32).for_each(|v| *v = f32::INFINITY);
        return d;
    }
    let g = column_distances(features);
    let c = max_px;
    let cap = (c + 1) as u32;
    // (c + 1)^2 + c^2 <= 31_501 for c <= 125: no 16-bit overflow, and the padding exceeds it.
    const PAD: i16 = i16::MAX;
    let limit = (c * c) as i16;
    let mut out = vec![f32::INFINITY; w * h];
    if w > 0 {
        out.par_chunks_mut(w).zip(g.par_chunks(w)).for_each_init(
            || (vec![PAD; w + 2 * c], vec![PAD; w]),
            |(padded, best), (orow, grow)| {
                for (p, &gq) in padded[c..c + w].iter_mut().zip(grow) {
                    let q = gq.min(cap) as i16;
                    *p = q * q;
                }
                best.fill(PAD);
                for k in 0..=2 * c {
                    let dx = k as i16 - c as i16;
                    let dx2 = dx * dx;
                    for (b, &p) in best.iter_mut().zip(&padded[k..k + w]) {
                        *b = (*b).min(p.saturating_add(dx2));
                    }
                }
                for (o, &b) in orow.iter_mut().zip(best.iter()) {
                    *o = if b <= limit { (b as f32).sqrt() } else { f32::INFINITY };
                }
            },
        );
    }
    image_from(w, h, out)
}

/// Pass 1: the distance along each column to the nearest feature (`NO_FEATURE` if none),
/// scanned row by row so the inner loops run along contiguous memory and vectorise
/// (`NO_FEATURE` saturates).
fn column_distances(features: &Mask) -> Vec<u32> {
    let (w, h) = (features.width(), features.height());
    let f = features.data();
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
    g
}

/// One row of pass 2: `out[p] = min_q (p - q)^2 + g[q]^2` over columns `q` with a feature
/// (its square root with `take_sqrt`). `v` (parabola apexes) and `z` (envelope breakpoints,
/// as fractions `num / den` with `den > 0`) are scratch. Integer arithmetic throughout: the
/// breakpoints are compared by cross-multiplication, so no division sits in the sweep's
/// dependency chain, and the result is exact.
fn lower_envelope(g: &[u32], out: &mut [f32], v: &mut Vec<usize>, z: &mut Vec<(i64, i64)>, take_sqrt: bool) {
    v.clear();
    z.clear();
    // f(q) = g(q)^2 + q^2 in i64 (g and q below 2^31); the cross products of the comparisons in
    // i128, which no image size overflows.
    let f = |q: usize| {
        let (gq, qi) = (g[q] as i64, q as i64);
        gq * gq + qi * qi
    };
    // Abscissa where the parabolas rooted at q and r (q > r) meet, as (num, den).
    let meet = |q: usize, r: usize| (f(q) - f(r), 2 * (q as i64 - r as i64));
    let below_or_at = |a: (i64, i64), b: (i64, i64)| a.0 as i128 * b.1 as i128 <= b.0 as i128 * a.1 as i128;
    for (q, &gq) in g.iter().enumerate() {
        if gq == NO_FEATURE {
            continue;
        }
        if v.is_empty() {
            v.push(q);
            z.push((0, 1)); // z[0] is -inf; it is never compared
            continue;
        }
        let mut s = meet(q, v[v.len() - 1]);
        while v.len() > 1 && below_or_at(s, z[z.len() - 1]) {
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
        // Next parabola while its breakpoint z[k + 1] < p.
        while k + 1 < v.len() && (z[k + 1].0 as i128) < p as i128 * z[k + 1].1 as i128 {
            k += 1;
        }
        let d = p.abs_diff(v[k]) as u64;
        let gq = g[v[k]] as u64;
        // Exact in f32 below 2^24; the f32 square root of an exact f32 equals the f64 one
        // rounded to f32 (53 >= 2 * 24 + 2 bits: double rounding is innocuous for sqrt).
        let d2 = (d * d + gq * gq) as f32;
        *o = if take_sqrt { d2.sqrt() } else { d2 };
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

    /// The distance transform of `edges` where at most `max_px`, infinite beyond
    /// ([`truncated_distance_transform`]): for a user that drops residuals above
    /// `max_px - sqrt(2)`, the same samples as [`DistanceField::new`] (the transform changes by
    /// at most sqrt(2) across a bilinear cell, so a cell with a corner beyond `max_px` has every
    /// corner, and so its value, above `max_px - sqrt(2)`).
    pub fn truncated(edges: &Mask, max_px: usize) -> Self {
        Self { distances: truncated_distance_transform(edges, max_px) }
    }

    /// The field with the pixels where `excluded(x, y)` holds set to infinity: a look-up whose
    /// bilinear cell touches one of them finds no distance ([`DistanceField::sample`] gives
    /// None), so one load per corner both samples and tests exclusion (the edge tracker's
    /// "within 6 px of a moving pixel").
    pub fn excluding(mut self, excluded: impl Fn(usize, usize) -> bool) -> Self {
        let w = self.distances.width();
        for (i, d) in self.distances.data_mut().iter_mut().enumerate() {
            if excluded(i % w, i / w) {
                *d = f32::INFINITY;
            }
        }
        self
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
        // Larger images, sparse and dense: long envelopes with many pops and ties.
        for (seed, density) in [(6, 3), (7, 60), (8, 400)] {
            let m = random_mask(160, 120, seed, density);
            assert_eq!(distance_transform(&m), distance_transform_reference(&m), "seed {seed}");
        }
        // The truncated transform: the exact one up to its bound, infinite beyond; also with
        // bounds past the 16-bit window pass, and on images narrower than the window.
        for (seed, (w, h), density, max_px) in [
            (9, (160, 120), 3, 12),
            (10, (160, 120), 60, 5),
            (11, (7, 50), 20, 12),
            (12, (90, 70), 2, 200),
            (13, (50, 40), 10, 0),
        ] {
            let m = random_mask(w, h, seed, density);
            let exact = distance_transform_reference(&m);
            let t = truncated_distance_transform(&m, max_px);
            for (i, (&a, &b)) in t.data().iter().zip(exact.data()).enumerate() {
                let want = if b <= max_px as f32 { b } else { f32::INFINITY };
                assert_eq!(a, want, "seed {seed}, pixel {i}");
            }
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
