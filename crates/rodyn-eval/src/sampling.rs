//! Checked triangle soups and area-weighted surface sampling.

use crate::{EvalError, MeshRole};
use rodyn_io::PlyMesh;

/// SplitMix64 (Steele, Lea and Flood 2014): a small, fast, seedable generator.
#[derive(Clone, Debug)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator started from `seed`.
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1), 53 random bits.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

/// A triangle's corners, f64.
pub type Triangle = [[f64; 3]; 3];

/// The faces of `mesh` as triangles, after checking that it has faces, every vertex is finite
/// and every index is in range.
pub fn triangles(mesh: &PlyMesh, role: MeshRole) -> Result<Vec<Triangle>, EvalError> {
    check_mesh(mesh, role)?;
    let v = |i: u32| mesh.vertices[i as usize].map(f64::from);
    Ok(mesh.faces.iter().map(|f| [v(f[0]), v(f[1]), v(f[2])]).collect())
}

/// Checks that `mesh` has faces, finite vertices and in-range indices.
pub fn check_mesh(mesh: &PlyMesh, role: MeshRole) -> Result<(), EvalError> {
    if mesh.faces.is_empty() {
        return Err(EvalError::NoFaces { role, vertices: mesh.vertices.len() });
    }
    if let Some(index) = mesh.vertices.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(EvalError::NonFiniteVertex { role, index, position: mesh.vertices[index] });
    }
    let n = mesh.vertices.len();
    if let Some(face) = mesh.faces.iter().position(|f| f.iter().any(|&i| i as usize >= n)) {
        return Err(EvalError::FaceIndex { role, face, indices: mesh.faces[face], vertices: n });
    }
    Ok(())
}

/// Area of a triangle, `|(b - a) x (c - a)| / 2`.
pub fn triangle_area(t: &Triangle) -> f64 {
    let (e1, e2) = (sub(&t[1], &t[0]), sub(&t[2], &t[0]));
    let c = [e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]];
    0.5 * (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt()
}

pub(crate) fn sub(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// `n` points uniformly distributed over the surface of `tris` (total area returned too).
///
/// A face is drawn with probability proportional to its area (binary search of a uniform
/// number in the cumulative areas), then a point in it by Osada et al. (2002):
/// `p = (1 - sqrt(r1)) a + sqrt(r1) (1 - r2) b + sqrt(r1) r2 c`, which is uniform on the
/// triangle. Three numbers per point from one [`SplitMix64`] started from `seed`, so the points
/// depend only on the seed, the faces (and their order) and `n`.
pub fn sample_surface(
    tris: &[Triangle],
    n: usize,
    seed: u64,
    role: MeshRole,
) -> Result<(Vec<[f64; 3]>, f64), EvalError> {
    let mut cumulative = Vec::with_capacity(tris.len());
    let mut total = 0.0;
    for t in tris {
        total += triangle_area(t);
        cumulative.push(total);
    }
    if !(total.is_finite() && total > 0.0) {
        return Err(EvalError::ZeroArea { role, faces: tris.len() });
    }
    let mut rng = SplitMix64::new(seed);
    let last = tris.len() - 1;
    let points = (0..n)
        .map(|_| {
            let target = rng.uniform() * total;
            // First face whose cumulative area exceeds the target: never a zero-area face.
            let f = cumulative.partition_point(|&c| c <= target).min(last);
            let [a, b, c] = &tris[f];
            let r1 = rng.uniform().sqrt();
            let r2 = rng.uniform();
            let (wa, wb, wc) = (1.0 - r1, r1 * (1.0 - r2), r1 * r2);
            [0, 1, 2].map(|k| wa * a[k] + wb * b[k] + wc * c[k])
        })
        .collect();
    Ok((points, total))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(z: f64, size: f64) -> Vec<Triangle> {
        vec![[[0.0, 0.0, z], [size, 0.0, z], [size, size, z]], [[0.0, 0.0, z], [size, size, z], [0.0, size, z]]]
    }

    #[test]
    fn samples_are_on_the_surface_uniform_and_deterministic() {
        // Two squares of area 1 and 4: a fifth of the points on the first.
        let mut tris = square(0.0, 1.0);
        tris.extend(square(1.0, 2.0));
        // A zero-area face is never drawn.
        tris.push([[5.0, 5.0, 5.0]; 3]);
        let (pts, area) = sample_surface(&tris, 100_000, 42, MeshRole::Mesh).unwrap();
        assert!((area - 5.0).abs() < 1e-12);
        let low: Vec<_> = pts.iter().filter(|p| p[2] == 0.0).collect();
        // Binomial(100k, 0.2): std 126 points; 5 std.
        assert!((low.len() as f64 - 20_000.0).abs() < 630.0, "{}", low.len());
        // On the squares, up to the rounding of the barycentric combination.
        let on = |p: &[f64; 3]| {
            let size = if p[2] == 0.0 { 1.0 } else { 2.0 };
            (p[2] == 0.0 || (p[2] - 1.0).abs() < 1e-15) && (0..2).all(|k| p[k] >= 0.0 && p[k] <= size + 1e-15)
        };
        assert!(pts.iter().all(on));
        // Uniform within the unit square: the mean is its centre, a quarter lands in each quadrant.
        let mx = low.iter().map(|p| p[0]).sum::<f64>() / low.len() as f64;
        let q = low.iter().filter(|p| p[0] < 0.5 && p[1] < 0.5).count() as f64 / low.len() as f64;
        assert!((mx - 0.5).abs() < 0.01 && (q - 0.25).abs() < 0.01, "{mx} {q}");
        assert_eq!(sample_surface(&tris, 1000, 42, MeshRole::Mesh).unwrap().0, pts[..1000].to_vec());
        assert_ne!(sample_surface(&tris, 1000, 43, MeshRole::Mesh).unwrap().0, pts[..1000].to_vec());
    }

    #[test]
    fn bad_meshes_are_errors() {
        let e = sample_surface(&[[[1.0, 0.0, 0.0]; 3]], 10, 0, MeshRole::GroundTruth).unwrap_err();
        assert_eq!(e, EvalError::ZeroArea { role: MeshRole::GroundTruth, faces: 1 });
        let mut m = PlyMesh { vertices: vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], ..Default::default() };
        let e = triangles(&m, MeshRole::Estimate).unwrap_err();
        assert_eq!(
            e.to_string(),
            "the estimated mesh has no faces (3 vertices): reconstruction metrics need a triangle mesh"
        );
        m.faces = vec![[0, 1, 3]];
        assert!(matches!(triangles(&m, MeshRole::Estimate), Err(EvalError::FaceIndex { face: 0, .. })));
        m.faces = vec![[0, 1, 2]];
        m.vertices[1][2] = f32::NAN;
        let e = triangles(&m, MeshRole::GroundTruth).unwrap_err();
        assert!(e.to_string().starts_with("the ground-truth mesh: vertex 1 is [1.0, 0.0, NaN]"), "{e}");
    }
}
