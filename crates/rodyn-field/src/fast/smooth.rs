//! The smoothness pass (total variation of the grid features on a lattice, see
//! [`crate::smoothness`]): lattice z-planes split over the workers, two planes of features
//! rolled at a time, each plane encoded level by level, the gradient logged for the same
//! level-by-level scatter as the Map pass.

use super::grid::{clamp01, GridRef, ScatterLog};
use crate::config::GRID_DIM;
use crate::simd::Isa;
use crate::smoothness::Lattice;

/// Read-only inputs of the smoothness pass.
pub(super) struct SmoothJob<'a> {
    pub(super) grid: GridRef<'a>,
    pub(super) lattice: &'a Lattice,
    pub(super) min: [f64; 3],
    pub(super) inv_ext: [f64; 3],
    /// `weight / (n + 1)^3`.
    pub(super) norm: f32,
}

/// Total variation over the pairs whose lower point lies in `planes` (z-planes of the lattice),
/// rolling two planes of features: in-plane x and y pairs, and z pairs with the next plane.
/// Returns the loss; the gradient goes to `log`.
#[inline(always)]
pub(super) fn smooth_planes<I: Isa>(
    isa: I,
    job: &SmoothJob,
    planes: std::ops::Range<usize>,
    log: &mut ScatterLog,
) -> f64 {
    let n = job.lattice.n;
    if planes.is_empty() {
        return 0.0;
    }
    let x_of = |i: usize, j: usize, k: usize| {
        let p = job.lattice.point(i, j, k);
        [0, 1, 2].map(|a| clamp01(((p[a] - job.min[a]) * job.inv_ext[a]) as f32))
    };
    // Features of a plane, level by level (each level's table reads stay in its slice).
    let mut xs = Vec::with_capacity(n * n);
    let mut encode_plane = |k: usize, out: &mut Vec<[f32; GRID_DIM]>| {
        xs.clear();
        for j in 0..n {
            for i in 0..n {
                xs.push(x_of(i, j, k));
            }
        }
        out.clear();
        out.resize(n * n, [0.0; GRID_DIM]);
        for l in 0..crate::LEVELS {
            job.grid.encode_level(isa, &xs, l, out);
        }
    };
    let c2 = 2.0 * job.norm;
    let mut loss = 0.0f64;
    // One pair: loss and both points' feature gradients.
    let mut pair = |a: &[f32; GRID_DIM], b: &[f32; GRID_DIM], da: &mut [f32; GRID_DIM], db: &mut [f32; GRID_DIM]| {
        let mut sum = 0.0f32;
        for f in 0..GRID_DIM {
            let d = b[f] - a[f];
            sum = I::madd(d, d, sum);
            db[f] = I::madd(c2, d, db[f]);
            da[f] = I::madd(-c2, d, da[f]);
        }
        loss += (job.norm * sum) as f64;
    };
    let (mut f_cur, mut f_next) = (Vec::with_capacity(n * n), Vec::with_capacity(n * n));
    let zero = vec![[0.0f32; GRID_DIM]; n * n];
    let (mut d_cur, mut d_next) = (zero.clone(), zero.clone());
    encode_plane(planes.start, &mut f_cur);
    for k in planes.clone() {
        let has_next = k + 1 < n;
        if has_next {
            encode_plane(k + 1, &mut f_next);
            d_next.copy_from_slice(&zero);
        }
        for j in 0..n {
            for i in 0..n {
                let a = j * n + i;
                if i + 1 < n {
                    let (lo, hi) = d_cur.split_at_mut(a + 1);
                    pair(&f_cur[a], &f_cur[a + 1], &mut lo[a], &mut hi[0]);
                }
                if j + 1 < n {
                    let (lo, hi) = d_cur.split_at_mut(a + n);
                    pair(&f_cur[a], &f_cur[a + n], &mut lo[a], &mut hi[0]);
                }
                if has_next {
                    pair(&f_cur[a], &f_next[a], &mut d_cur[a], &mut d_next[a]);
                }
            }
        }
        for j in 0..n {
            for i in 0..n {
                log.push(x_of(i, j, k), &d_cur[j * n + i]);
            }
        }
        std::mem::swap(&mut f_cur, &mut f_next);
        std::mem::swap(&mut d_cur, &mut d_next);
    }
    // The next worker's first plane got z-pair gradients from this worker's last plane.
    if planes.end < n {
        for j in 0..n {
            for i in 0..n {
                log.push(x_of(i, j, planes.end), &d_cur[j * n + i]);
            }
        }
    }
    loss
}
