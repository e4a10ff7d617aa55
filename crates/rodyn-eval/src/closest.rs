//! Exact point-to-mesh distances (the sampling-free quantity the sampled metrics approximate).
//!
//! Brute force over the faces, O(points x faces): for tests, cross-checks and small meshes.

use crate::kdtree::check_finite;
use crate::sampling::{sub, triangles, Triangle};
use crate::{EvalError, MeshRole};
use rodyn_io::PlyMesh;

fn dot(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn along(a: &[f64; 3], d: &[f64; 3], t: f64) -> [f64; 3] {
    [a[0] + t * d[0], a[1] + t * d[1], a[2] + t * d[2]]
}

/// The point of triangle `t` nearest to `p`.
///
/// Classifies `p` by the Voronoi regions of the triangle's corners, edges and interior (the
/// region tests use the dot products `d1..d6` of `p - corner` with the edge vectors
/// `ab = b - a`, `ac = c - a`, and the barycentric ratios `va, vb, vc` they give); a degenerate
/// triangle falls into a corner or edge region and is handled like a segment.
pub fn closest_point_on_triangle(p: &[f64; 3], t: &Triangle) -> [f64; 3] {
    let [a, b, c] = t;
    let (ab, ac, ap) = (sub(b, a), sub(c, a), sub(p, a));
    let (d1, d2) = (dot(&ab, &ap), dot(&ac, &ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return *a;
    }
    let bp = sub(p, b);
    let (d3, d4) = (dot(&ab, &bp), dot(&ac, &bp));
    if d3 >= 0.0 && d4 <= d3 {
        return *b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return along(a, &ab, d1 / (d1 - d3));
    }
    let cp = sub(p, c);
    let (d5, d6) = (dot(&ab, &cp), dot(&ac, &cp));
    if d6 >= 0.0 && d5 <= d6 {
        return *c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return along(a, &ac, d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return along(b, &sub(c, b), (d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = va + vb + vc;
    if !(denom.is_finite() && denom != 0.0) {
        // Unreachable for a non-degenerate triangle; a degenerate one has no interior.
        return *a;
    }
    let (v, w) = (vb / denom, vc / denom);
    [0, 1, 2].map(|k| a[k] + ab[k] * v + ac[k] * w)
}

/// Distance from each point to the surface of `mesh` (brute force, see the module docs).
pub fn distances_to_mesh(points: &[[f64; 3]], mesh: &PlyMesh, role: MeshRole) -> Result<Vec<f64>, EvalError> {
    let tris = triangles(mesh, role)?;
    check_finite(points, "query points")?;
    Ok(points
        .iter()
        .map(|p| {
            tris.iter()
                .map(|t| {
                    let q = closest_point_on_triangle(p, t);
                    let d = sub(p, &q);
                    dot(&d, &d)
                })
                .fold(f64::INFINITY, f64::min)
                .sqrt()
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regions_of_one_triangle() {
        let t = [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0]];
        let cases = [
            ([0.5, 0.5, 3.0], [0.5, 0.5, 0.0]),   // interior
            ([-1.0, -1.0, 1.0], [0.0, 0.0, 0.0]), // corner a
            ([3.0, -1.0, 0.0], [2.0, 0.0, 0.0]),  // corner b
            ([-1.0, 5.0, 0.0], [0.0, 2.0, 0.0]),  // corner c
            ([1.0, -3.0, 4.0], [1.0, 0.0, 0.0]),  // edge ab
            ([-2.0, 1.0, 0.0], [0.0, 1.0, 0.0]),  // edge ac
            ([2.0, 2.0, 1.0], [1.0, 1.0, 0.0]),   // edge bc
        ];
        for (p, want) in cases {
            let got = closest_point_on_triangle(&p, &t);
            assert!((0..3).all(|k| (got[k] - want[k]).abs() < 1e-15), "{p:?}: {got:?}");
        }
        // Degenerate: a segment and a point.
        let seg = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]];
        assert_eq!(closest_point_on_triangle(&[1.5, 1.0, 0.0], &seg), [1.5, 0.0, 0.0]);
        assert_eq!(closest_point_on_triangle(&[1.0, 1.0, 1.0], &[[0.0; 3]; 3]), [0.0; 3]);
    }

    #[test]
    fn distance_is_a_minimum_over_random_points_of_the_triangle() {
        // The closest point is no farther than any point of the triangle (a dense barycentric grid).
        let mut rng = crate::sampling::SplitMix64::new(3);
        for _ in 0..200 {
            let mut r = || rng.uniform() * 4.0 - 2.0;
            let t = [[r(), r(), r()], [r(), r(), r()], [r(), r(), r()]];
            let p = [r(), r(), r()];
            let q = closest_point_on_triangle(&p, &t);
            let d = dot(&sub(&p, &q), &sub(&p, &q)).sqrt();
            let mut grid_min = f64::INFINITY;
            for i in 0..=40 {
                for j in 0..=(40 - i) {
                    let (u, v) = (i as f64 / 40.0, j as f64 / 40.0);
                    let x = [0, 1, 2].map(|k| t[0][k] + u * (t[1][k] - t[0][k]) + v * (t[2][k] - t[0][k]));
                    grid_min = grid_min.min(dot(&sub(&p, &x), &sub(&p, &x)).sqrt());
                }
            }
            // ... and at least the grid's minimum less the grid spacing (so it is on the triangle).
            let longest = (0..3).map(|k| dot(&sub(&t[k], &t[(k + 1) % 3]), &sub(&t[k], &t[(k + 1) % 3])).sqrt());
            let spacing = longest.fold(0.0, f64::max) / 40.0;
            assert!(d <= grid_min + 1e-12 && d >= grid_min - spacing, "{d} {grid_min}");
        }
    }
}
