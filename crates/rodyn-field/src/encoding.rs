//! OneBlob encoding with tiny-cuda-nn's quartic kernel, shared definitions.
//!
//! Bin `k` of `n` on an axis holds the mass of a quartic kernel of radius `1/n` centred at `x`
//! that falls in `[k/n, (k+1)/n)`: `cdf(n ((k+1)/n - x)) - cdf(n (k/n - x))` with
//! `cdf(u) = 15/16 u (1 - 2/3 u^2 + 1/5 u^4) + 1/2` on `[-1, 1]` (0 below, 1 above). Only the
//! three bins around `floor(n x)` can be non-zero or have a non-zero derivative.

/// Quartic kernel CDF on `u` (units of the radius).
#[inline(always)]
pub fn quartic_cdf(u: f64) -> f64 {
    if u <= -1.0 {
        0.0
    } else if u >= 1.0 {
        1.0
    } else {
        let u2 = u * u;
        15.0 / 16.0 * u * (1.0 - 2.0 / 3.0 * u2 + 0.2 * u2 * u2) + 0.5
    }
}

/// Its derivative, the quartic kernel `15/16 (1 - u^2)^2` on `[-1, 1]`.
#[inline(always)]
pub fn quartic_pdf(u: f64) -> f64 {
    if u.abs() >= 1.0 {
        0.0
    } else {
        let t = 1.0 - u * u;
        15.0 / 16.0 * t * t
    }
}

/// f32 versions for the fast path.
#[inline(always)]
pub fn quartic_cdf_f32(u: f32) -> f32 {
    let u = u.clamp(-1.0, 1.0);
    let u2 = u * u;
    (15.0 / 16.0) * u * (1.0 - (2.0 / 3.0) * u2 + 0.2 * u2 * u2) + 0.5
}

/// f32 kernel.
#[inline(always)]
pub fn quartic_pdf_f32(u: f32) -> f32 {
    let t = (1.0 - u * u).max(0.0);
    (15.0 / 16.0) * t * t
}
