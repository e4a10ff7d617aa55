//! One sample through the field and back: encodings, the geometry and colour decoders, and
//! their backward into the decoder weights, the table-gradient log and the world point.

use super::grid::{clamp01, ScatterLog};
use super::kernel::Ctx;
use super::vecmath::{axpy, blob_vec, dot, mat_vec, outer_rows, relu_mask, sigmoid};
use crate::config::*;
use crate::encoding::{quartic_cdf_f32, quartic_pdf_f32};
use crate::field::Field;
use crate::simd::Isa;

/// Per-sample forward state kept for the backward.
#[derive(Clone, Copy)]
pub(super) struct Sample {
    pub(super) p: [f32; 3],
    inside: [bool; 3],
    /// OneBlob rows (bin indices) of the 3x3 window, their values and derivatives.
    rows: [usize; 9],
    val: [f32; 9],
    dval: [f32; 9],
    grid: [f32; GRID_DIM],
    /// Spatial derivatives of the grid features, axis-major.
    dgrid: [[f32; GRID_DIM]; 3],
    a1: [f32; HIDDEN],
    /// Geometry decoder output: SDF (units of tr), then the geometry features.
    pub(super) out: [f32; GEO_OUT],
    a2: [f32; HIDDEN],
    /// Colour (after the sigmoid).
    pub(super) c: [f32; 3],
}

impl Default for Sample {
    fn default() -> Self {
        Self {
            p: [0.0; 3],
            inside: [false; 3],
            rows: [0; 9],
            val: [0.0; 9],
            dval: [0.0; 9],
            grid: [0.0; GRID_DIM],
            dgrid: [[0.0; GRID_DIM]; 3],
            a1: [0.0; HIDDEN],
            out: [0.0; GEO_OUT],
            a2: [0.0; HIDDEN],
            c: [0.0; 3],
        }
    }
}

/// Hidden-major copies of the weights the backward multiplies by from the output side, so
/// every backward product is a vertical `axpy` (no horizontal reductions):
/// `w2[o][j] = w2[j][o]`, `c2[o][j] = c2[j][o]`, `w1g[j][i] = w1[ENC_DIM + i][j]`,
/// `c1o[j][i] = c1[ENC_DIM + i][j]` (i < GEO_OUT - 1; the last lane is 0).
pub(super) struct Transposed {
    w2: [[f32; HIDDEN]; GEO_OUT],
    c2: [[f32; HIDDEN]; 3],
    w1g: [[f32; GRID_DIM]; HIDDEN],
    c1o: [[f32; GEO_OUT]; HIDDEN],
}

impl Transposed {
    pub(super) fn new(field: &Field) -> Self {
        let (lay, p) = (field.layout(), field.params());
        let (w1, w2, c1, c2) = (&p[lay.w1.clone()], &p[lay.w2.clone()], &p[lay.c1.clone()], &p[lay.c2.clone()]);
        let mut t = Self {
            w2: [[0.0; HIDDEN]; GEO_OUT],
            c2: [[0.0; HIDDEN]; 3],
            w1g: [[0.0; GRID_DIM]; HIDDEN],
            c1o: [[0.0; GEO_OUT]; HIDDEN],
        };
        for j in 0..HIDDEN {
            for o in 0..GEO_OUT {
                t.w2[o][j] = w2[j * GEO_OUT + o];
            }
            for o in 0..3 {
                t.c2[o][j] = c2[j * 3 + o];
            }
            for i in 0..GRID_DIM {
                t.w1g[j][i] = w1[(ENC_DIM + i) * HIDDEN + j];
            }
            for i in 0..GEO_OUT - 1 {
                t.c1o[j][i] = c1[(ENC_DIM + i) * HIDDEN + j];
            }
        }
        t
    }
}

/// Per-sample output-side gradients of one ray's backward (Map mode), so the dense decoder
/// weight gradients are summed over the ray's samples as small outer-product sums (each weight
/// row written once per ray, not once per sample).
pub(super) struct RayGrads {
    /// Samples whose geometry backward ran, and those whose colour backward ran.
    geo: Vec<u16>,
    colour: Vec<u16>,
    da1: Vec<[f32; HIDDEN]>,
    dout: Vec<[f32; GEO_OUT]>,
    da2: Vec<[f32; HIDDEN]>,
    dz2: Vec<[f32; 3]>,
}

impl RayGrads {
    pub(super) fn new(max_samples: usize) -> Self {
        Self {
            geo: Vec::with_capacity(max_samples),
            colour: Vec::with_capacity(max_samples),
            da1: vec![[0.0; HIDDEN]; max_samples],
            dout: vec![[0.0; GEO_OUT]; max_samples],
            da2: vec![[0.0; HIDDEN]; max_samples],
            dz2: vec![[0.0; 3]; max_samples],
        }
    }

    /// Adds the ray's dense decoder-weight gradients (w1 grid rows, w2, c1 feature rows, c2)
    /// to `grad` as outer-product sums over its samples, and forgets the ray.
    #[inline(always)]
    pub(super) fn flush<I: Isa>(&mut self, field: &Field, samples: &[Sample], grad: &mut [f32]) {
        let lay = field.layout();
        let rg = &*self;
        outer_rows::<I, HIDDEN>(
            grad,
            lay.w1.start + ENC_DIM * HIDDEN,
            GRID_DIM,
            &rg.geo,
            |s| &samples[s].grid,
            |s| &rg.da1[s],
        );
        outer_rows::<I, GEO_OUT>(grad, lay.w2.start, HIDDEN, &rg.geo, |s| &samples[s].a1, |s| &rg.dout[s]);
        outer_rows::<I, HIDDEN>(
            grad,
            lay.c1.start + ENC_DIM * HIDDEN,
            GEO_OUT - 1,
            &rg.colour,
            |s| &samples[s].out[1..],
            |s| &rg.da2[s],
        );
        outer_rows::<I, 3>(grad, lay.c2.start, HIDDEN, &rg.colour, |s| &samples[s].a2, |s| &rg.dz2[s]);
        self.geo.clear();
        self.colour.clear();
    }
}

/// Where a Map-mode sample's backward puts its weight and table gradients.
pub(super) struct Sinks<'a> {
    pub(super) grad: &'a mut [f32],
    pub(super) log: &'a mut ScatterLog,
    pub(super) rg: &'a mut RayGrads,
}

/// Normalised box coordinates of world point `p` (NaN-proof clamp to [0, 1]) and whether each
/// axis was inside before clamping.
#[inline(always)]
fn normalise(ctx: &Ctx, p: &[f32; 3]) -> ([f32; 3], [bool; 3]) {
    let mut x = [0.0f32; 3];
    let mut inside = [false; 3];
    for k in 0..3 {
        let v = (p[k] - ctx.min[k]) * ctx.inv_ext[k];
        inside[k] = (0.0..=1.0).contains(&v);
        x[k] = clamp01(v);
    }
    (x, inside)
}

/// Forward of one sample up to the SDF (encodings, grid, geometry decoder), with the grid
/// features' spatial derivatives only if `derivs` (they feed the backward alone).
#[inline(always)]
pub(super) fn forward_geometry_with<I: Isa>(isa: I, ctx: &Ctx, p: [f32; 3], s: &mut Sample, derivs: bool) {
    s.p = p;
    let (x, inside) = normalise(ctx, &p);
    s.inside = inside;
    // OneBlob window: bins floor(16 x) - 1 ..= + 1.
    let n = BINS as f32;
    for a in 0..3 {
        let b = ((x[a] * n) as i32).min(BINS as i32 - 1);
        for t in 0..3 {
            let k = b - 1 + t as i32;
            let slot = a * 3 + t;
            if (0..BINS as i32).contains(&k) {
                let ul = (k as f32 - x[a] * n).clamp(-1.0, 1.0);
                let ur = ((k + 1) as f32 - x[a] * n).clamp(-1.0, 1.0);
                s.rows[slot] = a * BINS + k as usize;
                s.val[slot] = quartic_cdf_f32(ur) - quartic_cdf_f32(ul);
                s.dval[slot] = n * (quartic_pdf_f32(ul) - quartic_pdf_f32(ur));
            } else {
                s.rows[slot] = a * BINS;
                s.val[slot] = 0.0;
                s.dval[slot] = 0.0;
            }
        }
    }
    // Hash grid (with spatial derivatives for the backward), all levels at once.
    if derivs {
        isa.encode_grid(&ctx.grid, &x, &mut s.grid, &mut s.dgrid);
    } else {
        isa.encode_grid_values(&ctx.grid, &x, &mut s.grid);
    }
    decode_geometry::<I>(ctx, s)
}

/// Geometry decoder of one encoded sample: sparse OneBlob rows + dense grid rows.
#[inline(always)]
fn decode_geometry<I: Isa>(ctx: &Ctx, s: &mut Sample) {
    let lay = ctx.field.layout();
    let prm = ctx.params;
    let w1 = &prm[lay.w1.clone()];
    let mut h = [0.0f32; HIDDEN];
    blob_vec::<I, HIDDEN>(&mut h, &s.rows, &s.val, w1);
    mat_vec::<I, HIDDEN>(&mut h, &s.grid, &w1[ENC_DIM * HIDDEN..]);
    for j in 0..HIDDEN {
        s.a1[j] = h[j].max(0.0);
    }
    let w2 = &prm[lay.w2.clone()];
    let mut out = [0.0f32; GEO_OUT];
    // Inactive units have a1 = 0: no branch (their pattern is unpredictable).
    mat_vec::<I, GEO_OUT>(&mut out, &s.a1, w2);
    s.out = out;
}

/// Colour decoder of one sample.
#[inline(always)]
pub(super) fn forward_colour<I: Isa>(ctx: &Ctx, s: &mut Sample) {
    let lay = ctx.field.layout();
    let c1 = &ctx.params[lay.c1.clone()];
    let mut h = [0.0f32; HIDDEN];
    blob_vec::<I, HIDDEN>(&mut h, &s.rows, &s.val, c1);
    mat_vec::<I, HIDDEN>(&mut h, &s.out[1..], &c1[ENC_DIM * HIDDEN..]);
    let c2 = &ctx.params[lay.c2.clone()];
    let mut o = [0.0f32; 3];
    for j in 0..HIDDEN {
        s.a2[j] = h[j].max(0.0);
    }
    for j in 0..HIDDEN {
        axpy::<I, 3>(&mut o, s.a2[j], &c2[j * 3..]);
    }
    s.c = o.map(sigmoid);
}

/// Adds `val[t] * d` to the 9 OneBlob rows of sample `s` in the weight gradient whose rows
/// start at `base` (the sparse part of a first-layer weight gradient).
#[inline(always)]
fn blob_rows_grad<I: Isa>(grad: &mut [f32], base: usize, s: &Sample, d: &[f32; HIDDEN]) {
    for t in 0..9 {
        let r = base + s.rows[t] * HIDDEN;
        if let Some(g) = grad.get_mut(r..r + HIDDEN).and_then(|g| <&mut [f32; HIDDEN]>::try_from(g).ok()) {
            axpy::<I, HIDDEN>(g, s.val[t], d);
        }
    }
}

/// Backward of one sample: `ds` = dL/d(SDF), `dc` = dL/d(colour) if its colour decoder ran.
/// Returns dL/dp (world). In Map mode adds the sparse weight gradients to `grad`, logs the
/// table gradient and keeps the dense-row factors for [`RayGrads::flush`].
#[inline(always)]
pub(super) fn backward_sample<I: Isa>(
    ctx: &Ctx,
    s: &Sample,
    ds: f32,
    dc: Option<[f32; 3]>,
    index: usize,
    sinks: &mut Sinks,
) -> [f32; 3] {
    let Sinks { grad, log, rg } = sinks;
    let lay = ctx.field.layout();
    let prm = ctx.params;
    let map = ctx.mode.updates_map();
    let mut d_blob = [0.0f32; 9];
    let mut dout = [0.0f32; GEO_OUT];
    dout[0] = ds;
    if let Some(dc) = dc {
        let dz2 = [0, 1, 2].map(|o| dc[o] * s.c[o] * (1.0 - s.c[o]));
        let mut da2 = [0.0f32; HIDDEN];
        for o in 0..3 {
            axpy::<I, HIDDEN>(&mut da2, dz2[o], &ctx.t.c2[o]);
        }
        relu_mask(&mut da2, &s.a2);
        let c1 = &prm[lay.c1.clone()];
        for t in 0..9 {
            d_blob[t] = dot::<I, HIDDEN>(&c1[s.rows[t] * HIDDEN..], &da2);
        }
        let mut d_feat = [0.0f32; GEO_OUT];
        mat_vec::<I, GEO_OUT>(&mut d_feat, &da2, ctx.t.c1o.as_flattened());
        dout[1..GEO_OUT].copy_from_slice(&d_feat[..GEO_OUT - 1]);
        if map {
            // Sparse OneBlob rows here; the dense rows (c1 features, c2) per ray, see `RayGrads`.
            blob_rows_grad::<I>(grad, lay.c1.start, s, &da2);
            rg.colour.push(index as u16);
            rg.da2[index] = da2;
            rg.dz2[index] = dz2;
        }
    }
    let mut da1 = [0.0f32; HIDDEN];
    mat_vec::<I, HIDDEN>(&mut da1, &dout, ctx.t.w2.as_flattened());
    relu_mask(&mut da1, &s.a1);
    let w1 = &prm[lay.w1.clone()];
    let mut dx = [0.0f32; 3];
    for t in 0..9 {
        let d = d_blob[t] + dot::<I, HIDDEN>(&w1[s.rows[t] * HIDDEN..], &da1);
        dx[t / 3] = I::madd(d, s.dval[t], dx[t / 3]);
    }
    let mut dgrid = [0.0f32; GRID_DIM];
    mat_vec::<I, GRID_DIM>(&mut dgrid, &da1, ctx.t.w1g.as_flattened());
    for k in 0..3 {
        dx[k] += dot::<I, GRID_DIM>(&s.dgrid[k], &dgrid);
    }
    if map {
        // Sparse OneBlob rows here; the dense rows (w1 grid rows, w2) per ray, see `RayGrads`.
        blob_rows_grad::<I>(grad, lay.w1.start, s, &da1);
        rg.geo.push(index as u16);
        rg.da1[index] = da1;
        rg.dout[index] = dout;
        // Table gradient: logged, applied level by level after the pass.
        log.push(normalise(ctx, &s.p).0, &dgrid);
    }
    [0, 1, 2].map(|k| if s.inside[k] { dx[k] * ctx.inv_ext[k] } else { 0.0 })
}
