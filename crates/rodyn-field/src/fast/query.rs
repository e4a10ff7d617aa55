//! The field at arbitrary points (mesh extraction, previews): SDF and colour, no loss.

use super::decoder::{forward_colour, forward_geometry_with, Sample};
use super::kernel::Ctx;
use crate::simd::Isa;

/// SDF (units of the truncation) and, with `colour`, the colour at each of `points` (world,
/// metres) into `out` (same length): `[s, r, g, b]` (colour 0 without `colour`).
#[inline(always)]
pub(super) fn query_points<I: Isa>(isa: I, ctx: &Ctx, points: &[[f32; 3]], colour: bool, out: &mut [[f32; 4]]) {
    let mut s = Sample::default();
    for (p, o) in points.iter().zip(out.iter_mut()) {
        forward_geometry_with(isa, ctx, *p, &mut s, false);
        let mut v = [s.out[0], 0.0, 0.0, 0.0];
        if colour {
            forward_colour::<I>(ctx, &mut s);
            v[1..].copy_from_slice(&s.c);
        }
        *o = v;
    }
}
