//! The static map as a triangle mesh (SPEC 5): the SDF sampled on a grid over the box at
//! `voxel_m`, only where some keyframe saw the space (inside its view frustum, up to the far
//! plane), marching cubes at level 0 with samples of |s| >= `skip_abs_sdf` (units of the
//! truncation: untrained space) removed, welded vertices, normals from the SDF's gradient
//! (central differences of the field), vertex colours from the colour decoder.

use crate::config::MeshConfig;
use crate::SlamError;
use rayon::prelude::*;
use rodyn_field::{Engine, Field};
use rodyn_geom::{marching_cubes_slab, merge_slabs, PinholeCamera, Se3, Vec3};

/// A coloured triangle mesh in the world frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions, metres.
    pub vertices: Vec<[f32; 3]>,
    /// Unit normals (pointing out of the surface, into free space).
    pub normals: Vec<[f32; 3]>,
    /// Vertex colours.
    pub colours: Vec<[u8; 3]>,
    /// Triangles (vertex indices), counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
}

/// What the mesh saw: the views (keyframe poses) and their camera.
pub struct Views<'a> {
    /// Camera of the views' images.
    pub camera: &'a PinholeCamera,
    /// `world_from_cam` of every view.
    pub poses: &'a [Se3],
    /// Farthest depth a view sees, metres.
    pub far_m: f64,
}

impl Views<'_> {
    /// True if some view sees `p` (in front, within the far plane, inside the image).
    fn sees(&self, cams_from_world: &[Se3], p: &Vec3) -> bool {
        cams_from_world.iter().any(|c| {
            let q = c.transform_point(p);
            q.z > 0.0 && q.z <= self.far_m && self.camera.project(&q).is_some_and(|(u, v)| self.camera.contains(u, v))
        })
    }
}

/// Largest grid: 120M samples (~1 GB of values, visibility and indices at the peak; 0.03 m over
/// a 14 m cube).
const MAX_SAMPLES: usize = 120_000_000;

/// Samples per query batch: bounds the memory of the points being evaluated.
const QUERY_BATCH: usize = 1 << 20;

/// Extracts the mesh of `field` seen by `views`.
pub fn extract_mesh(engine: &mut Engine, field: &Field, views: &Views, cfg: &MeshConfig) -> Result<Mesh, SlamError> {
    let b = field.bound();
    let v = cfg.voxel_m;
    // Sizes in f64 first: a tiny voxel must be an error, not an overflow.
    let sides = [0, 1, 2].map(|k| ((b.max[k] - b.min[k]) / v).ceil() + 1.0);
    let samples = sides[0] * sides[1] * sides[2];
    if !(samples.is_finite() && samples <= MAX_SAMPLES as f64) {
        return Err(SlamError::Config {
            field: "mesh.voxel_m".into(),
            message: format!(
                "{v} m gives a {:.0}x{:.0}x{:.0} grid over the box: more than {MAX_SAMPLES} samples",
                sides[0], sides[1], sides[2]
            ),
        });
    }
    let dims = sides.map(|s| s as usize);
    let n = dims[0] * dims[1] * dims[2];
    let at = |i: usize| {
        let (x, y, z) = (i % dims[0], (i / dims[0]) % dims[1], i / (dims[0] * dims[1]));
        Vec3::new(b.min[0] + x as f64 * v, b.min[1] + y as f64 * v, b.min[2] + z as f64 * v)
    };
    // Which samples some view saw (NaN elsewhere: marching cubes skips their cells).
    let cams: Vec<Se3> = views.poses.iter().map(Se3::inverse).collect();
    let seen: Vec<bool> = (0..n).into_par_iter().map(|i| views.sees(&cams, &at(i))).collect();
    let mut values = vec![f32::NAN; n];
    let visible: Vec<u32> = (0..n as u32).filter(|&i| seen[i as usize]).collect();
    drop(seen);
    for batch in visible.chunks(QUERY_BATCH) {
        let pts: Vec<[f32; 3]> =
            batch.iter().map(|&i| at(i as usize)).map(|p| [p.x as f32, p.y as f32, p.z as f32]).collect();
        let q = engine.query(field, &pts, false)?;
        for (&i, r) in batch.iter().zip(&q) {
            values[i as usize] = r[0];
        }
    }
    // Marching cubes in z-slabs, in parallel, welded on merge.
    let layers = dims[2].saturating_sub(1);
    let per = layers.div_ceil(rayon::current_num_threads().max(1) * 4).max(1);
    let ranges: Vec<std::ops::Range<usize>> = (0..layers).step_by(per).map(|s| s..(s + per).min(layers)).collect();
    let skip = Some(cfg.skip_abs_sdf as f32);
    let slabs = ranges
        .into_par_iter()
        .map(|r| marching_cubes_slab(&values, dims, 0.0, skip, r))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| SlamError::Config { field: "mesh".into(), message: e.to_string() })?;
    let tri = merge_slabs(&slabs).map_err(|e| SlamError::Config { field: "mesh".into(), message: e.to_string() })?;
    let vertices: Vec<[f32; 3]> =
        tri.vertices.iter().map(|g| [0, 1, 2].map(|k| (b.min[k] + g[k] as f64 * v) as f32)).collect();
    // Normals: central differences of the field's SDF, half a voxel apart; colours.
    let h = (0.5 * v) as f32;
    let mut probes = Vec::with_capacity(vertices.len() * 6);
    for p in &vertices {
        for k in 0..3 {
            let (mut a, mut c) = (*p, *p);
            a[k] += h;
            c[k] -= h;
            probes.push(a);
            probes.push(c);
        }
    }
    let mut normals = Vec::with_capacity(vertices.len());
    for chunk in probes.chunks(6 * (QUERY_BATCH / 6)) {
        let q = engine.query(field, chunk, false)?;
        for s in q.chunks_exact(6) {
            let g = Vec3::new((s[0][0] - s[1][0]) as f64, (s[2][0] - s[3][0]) as f64, (s[4][0] - s[5][0]) as f64);
            let n = if g.norm() > 0.0 { g.normalize() } else { Vec3::zeros() };
            normals.push([n.x as f32, n.y as f32, n.z as f32]);
        }
    }
    let mut colours = Vec::with_capacity(vertices.len());
    for chunk in vertices.chunks(QUERY_BATCH) {
        for r in engine.query(field, chunk, true)? {
            colours.push([r[1], r[2], r[3]].map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8));
        }
    }
    Ok(Mesh { vertices, normals, colours, triangles: tri.triangles })
}
