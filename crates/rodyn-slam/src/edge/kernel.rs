//! The edge loss kernel: per point it projects, samples the distance field bilinearly and takes
//! the Huber cost in f32 (pixel positions and distances need no more), and keeps camera-frame
//! sums only (see [`super::loss_packed`]). Two instances with the same arithmetic: a portable
//! one, point after point, and on x86-64 CPUs with AVX2 and FMA (detected at run time) one that
//! takes eight points per step, the four cell corners by gathers. Both are checked against the
//! f64 twin [`super::edge_loss_reference`].

/// The keyframe's edge points (world frame) in f32, one array per coordinate (metres: rounding
/// below a micrometre in a room).
#[derive(Clone, Debug, Default)]
pub(crate) struct Packed {
    pub x: Vec<f32>,
    pub y: Vec<f32>,
    pub z: Vec<f32>,
}

impl Packed {
    pub fn len(&self) -> usize {
        self.x.len()
    }
}

/// Which kernel instance runs; `Portable` forces the portable one (the tests check both).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Isa {
    /// AVX2+FMA where the CPU has them, else portable.
    Best,
    /// The portable instance everywhere.
    Portable,
}

/// One chunk's share of the loss: cost sum, `sum g_c`, `sum g_c x p_c` (camera frame), count.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Partial {
    pub cost: f64,
    pub g: [f64; 3],
    pub m: [f64; 3],
    pub n: usize,
}

impl Partial {
    pub fn add(&mut self, o: &Partial) {
        self.cost += o.cost;
        self.n += o.n;
        for k in 0..3 {
            self.g[k] += o.g[k];
            self.m[k] += o.m[k];
        }
    }
}

/// What the kernel needs for one pose: `cam_from_world` as `r`, `t` in f32, intrinsics, the
/// Huber and cut-off parameters, and the distance image (`w`, `h` >= 2; infinite where
/// excluded or without edges).
pub(crate) struct Ctx<'a> {
    pub r: [[f32; 3]; 3],
    pub t: [f32; 3],
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
    pub delta: f32,
    pub max_residual: f32,
    pub d: &'a [f32],
    pub w: usize,
    pub h: usize,
}

impl Ctx<'_> {
    /// The sums over points `lo..hi` of `pts`, by the instance `isa` selects.
    pub fn chunk(&self, pts: &Packed, lo: usize, hi: usize, isa: Isa) -> Partial {
        let (x, y, z) = (&pts.x[lo..hi], &pts.y[lo..hi], &pts.z[lo..hi]);
        #[cfg(target_arch = "x86_64")]
        if isa == Isa::Best {
            if let Some(token) = Avx2Fma::detect() {
                // The gathers index `d` with i32 up to w h - 1: at least a 2x2 image, all of it
                // in `d`, and fewer than 2^31 pixels.
                let fits = self.w.checked_mul(self.h).is_some_and(|n| n <= self.d.len());
                if self.w >= 2 && self.h >= 2 && fits && self.d.len() < i32::MAX as usize {
                    return self.chunk_avx2(token, x, y, z);
                }
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = isa;
        let mut acc = Partial::default();
        for i in 0..x.len() {
            self.point(x[i], y[i], z[i], &mut acc);
        }
        acc
    }

    /// One point into `acc` (the portable instance).
    #[inline]
    fn point(&self, x: f32, y: f32, z: f32, acc: &mut Partial) {
        let (r, t) = (&self.r, &self.t);
        let px = r[0][0] * x + r[0][1] * y + r[0][2] * z + t[0];
        let py = r[1][0] * x + r[1][1] * y + r[1][2] * z + t[1];
        let pz = r[2][0] * x + r[2][1] * y + r[2][2] * z + t[2];
        if pz <= 1e-6 {
            return;
        }
        let iz = 1.0 / pz;
        let (u, v) = (self.fx * px * iz + self.cx, self.fy * py * iz + self.cy);
        let (w, h) = (self.w, self.h);
        if !(u >= 0.0 && v >= 0.0 && u <= (w - 1) as f32 && v <= (h - 1) as f32) {
            return;
        }
        // u, v >= 0: truncation is the floor.
        let (x0, y0) = ((u as usize).min(w - 2), (v as usize).min(h - 2));
        let (ax, ay) = (u - x0 as f32, v - y0 as f32);
        let i = y0 * w + x0;
        let d = self.d;
        let (p00, p10, p01, p11) = (d[i], d[i + 1], d[i + w], d[i + w + 1]);
        let top = p00 + (p10 - p00) * ax;
        let bottom = p01 + (p11 - p01) * ax;
        let res = top + (bottom - top) * ay;
        // Infinite or NaN where a corner is excluded, or in a frame without edges.
        if res >= self.max_residual || res.is_nan() {
            return;
        }
        acc.n += 1;
        let delta = self.delta;
        let (cost, dcost) = if res <= delta { (0.5 * res * res, res) } else { (delta * (res - 0.5 * delta), delta) };
        acc.cost += cost as f64;
        let d_du = (p10 - p00) * (1.0 - ay) + (p11 - p01) * ay;
        let d_dv = bottom - top;
        let (du, dv) = (dcost * d_du * self.fx * iz, dcost * d_dv * self.fy * iz);
        let g = [du, dv, -(du * px + dv * py) * iz];
        acc.g[0] += g[0] as f64;
        acc.g[1] += g[1] as f64;
        acc.g[2] += g[2] as f64;
        acc.m[0] += (g[1] * pz - g[2] * py) as f64;
        acc.m[1] += (g[2] * px - g[0] * pz) as f64;
        acc.m[2] += (g[0] * py - g[1] * px) as f64;
    }
}

#[cfg(target_arch = "x86_64")]
use rodyn_geom::cpu::Avx2Fma;

/// Vector steps summed in f32 lanes before they are added to the f64 sums (8 points a lane, 64
/// a block: the f32 rounding stays near 1e-6 of the sum).
#[cfg(target_arch = "x86_64")]
const FLUSH_STEPS: usize = 8;

#[cfg(target_arch = "x86_64")]
impl Ctx<'_> {
    /// The AVX2 instance of [`Ctx::chunk`] on equal-length slices; the last `len % 8` points go
    /// through the portable [`Ctx::point`].
    fn chunk_avx2(&self, token: Avx2Fma, x: &[f32], y: &[f32], z: &[f32]) -> Partial {
        // SAFETY: `token` proves AVX2 and FMA are available.
        unsafe { self.chunk_avx2_unchecked(token, x, y, z) }
    }

    /// # Safety
    /// The CPU must support AVX2 and FMA (the token's proof); `self.d.len() >= w * h`,
    /// `w, h >= 2` and `d.len() < 2^31` (the caller checks).
    #[target_feature(enable = "avx2,fma")]
    unsafe fn chunk_avx2_unchecked(&self, _token: Avx2Fma, x: &[f32], y: &[f32], z: &[f32]) -> Partial {
        use std::arch::x86_64::*;
        let n = x.len().min(y.len()).min(z.len());
        let steps = n / 8;
        let mut acc = Partial::default();
        let (w, h) = (self.w, self.h);
        let r = &self.r;
        let s = _mm256_set1_ps;
        let (r00, r01, r02) = (s(r[0][0]), s(r[0][1]), s(r[0][2]));
        let (r10, r11, r12) = (s(r[1][0]), s(r[1][1]), s(r[1][2]));
        let (r20, r21, r22) = (s(r[2][0]), s(r[2][1]), s(r[2][2]));
        let (t0, t1, t2) = (s(self.t[0]), s(self.t[1]), s(self.t[2]));
        let (fx, fy, cx, cy) = (s(self.fx), s(self.fy), s(self.cx), s(self.cy));
        let (umax, vmax) = (s((w - 1) as f32), s((h - 1) as f32));
        let (x0max, y0max) = (_mm256_set1_epi32((w - 2) as i32), _mm256_set1_epi32((h - 2) as i32));
        let wi = _mm256_set1_epi32(w as i32);
        let (one, half, zero) = (s(1.0), s(0.5), _mm256_setzero_ps());
        let (delta, max_res, min_z) = (s(self.delta), s(self.max_residual), s(1e-6));
        let half_delta2 = s(0.5 * self.delta * self.delta);
        let d = self.d.as_ptr();
        let mut step = 0;
        while step < steps {
            let end = (step + FLUSH_STEPS).min(steps);
            // f32 lane sums of this block: cost, g (3), m (3); and the count.
            let mut sc = zero;
            let (mut g0s, mut g1s, mut g2s) = (zero, zero, zero);
            let (mut m0s, mut m1s, mut m2s) = (zero, zero, zero);
            let mut count = 0u32;
            for k in step..end {
                let o = 8 * k;
                // SAFETY: o + 8 <= 8 * steps <= n, within each slice.
                let (xv, yv, zv) = unsafe {
                    (
                        _mm256_loadu_ps(x.as_ptr().add(o)),
                        _mm256_loadu_ps(y.as_ptr().add(o)),
                        _mm256_loadu_ps(z.as_ptr().add(o)),
                    )
                };
                let px = _mm256_fmadd_ps(r00, xv, _mm256_fmadd_ps(r01, yv, _mm256_fmadd_ps(r02, zv, t0)));
                let py = _mm256_fmadd_ps(r10, xv, _mm256_fmadd_ps(r11, yv, _mm256_fmadd_ps(r12, zv, t1)));
                let pz = _mm256_fmadd_ps(r20, xv, _mm256_fmadd_ps(r21, yv, _mm256_fmadd_ps(r22, zv, t2)));
                let front = _mm256_cmp_ps::<_CMP_GT_OQ>(pz, min_z);
                let iz = _mm256_div_ps(one, pz);
                let u = _mm256_fmadd_ps(_mm256_mul_ps(fx, px), iz, cx);
                let v = _mm256_fmadd_ps(_mm256_mul_ps(fy, py), iz, cy);
                // Ordered comparisons: NaN positions fail them.
                let inside = _mm256_and_ps(
                    _mm256_and_ps(_mm256_cmp_ps::<_CMP_GE_OQ>(u, zero), _mm256_cmp_ps::<_CMP_GE_OQ>(v, zero)),
                    _mm256_and_ps(_mm256_cmp_ps::<_CMP_LE_OQ>(u, umax), _mm256_cmp_ps::<_CMP_LE_OQ>(v, vmax)),
                );
                let valid = _mm256_and_ps(front, inside);
                // Lanes that fail sample pixel (0, 0): every index below is then in bounds.
                let (u, v) = (_mm256_and_ps(u, valid), _mm256_and_ps(v, valid));
                // u, v in [0, w-1] x [0, h-1]: truncation is the floor.
                let xi = _mm256_min_epi32(_mm256_cvttps_epi32(u), x0max);
                let yi = _mm256_min_epi32(_mm256_cvttps_epi32(v), y0max);
                let ax = _mm256_sub_ps(u, _mm256_cvtepi32_ps(xi));
                let ay = _mm256_sub_ps(v, _mm256_cvtepi32_ps(yi));
                let i00 = _mm256_add_epi32(_mm256_mullo_epi32(yi, wi), xi);
                let i01 = _mm256_add_epi32(i00, wi);
                // SAFETY: 0 <= xi <= w - 2 and 0 <= yi <= h - 2, so i00 + w + 1 <= w h - 1 <
                // d.len(), and every index fits in i32 (d.len() < 2^31).
                let (p00, p10, p01, p11) = unsafe {
                    (
                        _mm256_i32gather_ps::<4>(d, i00),
                        _mm256_i32gather_ps::<4>(d.add(1), i00),
                        _mm256_i32gather_ps::<4>(d, i01),
                        _mm256_i32gather_ps::<4>(d.add(1), i01),
                    )
                };
                let top = _mm256_fmadd_ps(_mm256_sub_ps(p10, p00), ax, p00);
                let bottom = _mm256_fmadd_ps(_mm256_sub_ps(p11, p01), ax, p01);
                let res = _mm256_fmadd_ps(_mm256_sub_ps(bottom, top), ay, top);
                // res < max: false for NaN and infinity (excluded corners, no edges).
                let keep = _mm256_and_ps(valid, _mm256_cmp_ps::<_CMP_LT_OQ>(res, max_res));
                let bits = _mm256_movemask_ps(keep);
                if bits == 0 {
                    continue;
                }
                count += bits.count_ones();
                // Huber: 0.5 r^2 and r below delta; delta r - 0.5 delta^2 and delta above.
                let small = _mm256_cmp_ps::<_CMP_LE_OQ>(res, delta);
                let cost = _mm256_blendv_ps(
                    _mm256_fmsub_ps(delta, res, half_delta2),
                    _mm256_mul_ps(half, _mm256_mul_ps(res, res)),
                    small,
                );
                let dcost = _mm256_blendv_ps(delta, res, small);
                let d_du = _mm256_fmadd_ps(
                    _mm256_sub_ps(p11, p01),
                    ay,
                    _mm256_mul_ps(_mm256_sub_ps(p10, p00), _mm256_sub_ps(one, ay)),
                );
                let d_dv = _mm256_sub_ps(bottom, top);
                let du = _mm256_mul_ps(_mm256_mul_ps(dcost, d_du), _mm256_mul_ps(fx, iz));
                let dv = _mm256_mul_ps(_mm256_mul_ps(dcost, d_dv), _mm256_mul_ps(fy, iz));
                let g2 = _mm256_sub_ps(zero, _mm256_mul_ps(_mm256_fmadd_ps(du, px, _mm256_mul_ps(dv, py)), iz));
                // Dropped lanes may hold NaN or infinity: the mask zeroes them bit for bit (the
                // camera-frame point too, for the moment sums).
                let (du, dv, g2) = (_mm256_and_ps(du, keep), _mm256_and_ps(dv, keep), _mm256_and_ps(g2, keep));
                let (px, py, pz) = (_mm256_and_ps(px, keep), _mm256_and_ps(py, keep), _mm256_and_ps(pz, keep));
                sc = _mm256_add_ps(sc, _mm256_and_ps(cost, keep));
                g0s = _mm256_add_ps(g0s, du);
                g1s = _mm256_add_ps(g1s, dv);
                g2s = _mm256_add_ps(g2s, g2);
                m0s = _mm256_add_ps(m0s, _mm256_fmsub_ps(dv, pz, _mm256_mul_ps(g2, py)));
                m1s = _mm256_add_ps(m1s, _mm256_fmsub_ps(g2, px, _mm256_mul_ps(du, pz)));
                m2s = _mm256_add_ps(m2s, _mm256_fmsub_ps(du, py, _mm256_mul_ps(dv, px)));
            }
            let sum = |v: __m256| {
                let mut a = [0f32; 8];
                // SAFETY: `a` holds 8 f32.
                unsafe { _mm256_storeu_ps(a.as_mut_ptr(), v) };
                a.iter().map(|&x| x as f64).sum::<f64>()
            };
            acc.cost += sum(sc);
            acc.g[0] += sum(g0s);
            acc.g[1] += sum(g1s);
            acc.g[2] += sum(g2s);
            acc.m[0] += sum(m0s);
            acc.m[1] += sum(m1s);
            acc.m[2] += sum(m2s);
            acc.n += count as usize;
            step = end;
        }
        for i in 8 * steps..n {
            self.point(x[i], y[i], z[i], &mut acc);
        }
        acc
    }
}
