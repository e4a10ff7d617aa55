//! Marching cubes: a welded, consistently oriented triangle mesh of the level set
//! `{p : f(p) = iso}` of a scalar field sampled on a regular grid (the SDF's zero set, for the
//! map's mesh).
//!
//! # Input and output
//! `values` holds `nx * ny * nz` samples, x fastest: sample `(x, y, z)` is
//! `values[x + nx * (y + ny * z)]`. A *cell* is the cube of 8 samples between `(x, y, z)` and
//! `(x + 1, y + 1, z + 1)`. Vertices are in grid coordinates (units of the sample spacing, sample
//! `(x, y, z)` at `[x, y, z]`); the caller maps them to the world with its origin and voxel size.
//!
//! A corner is *inside* when `v < iso` and *outside* when `v >= iso`: a value exactly at the level
//! counts as outside (see [Values exactly at the level](#values-exactly-at-the-level)).
//!
//! # The triangulation, derived rather than tabulated
//! The 256 sign configurations of a cell are triangulated by a small algorithm, run once per
//! configuration (and per choice on its ambiguous faces) and kept in a table built on first use:
//! 1. **Crossings.** Every cell edge whose two corners differ (one inside, one outside) carries a
//!    crossing point, the zero of the linear interpolant along that edge.
//! 2. **Face segments.** Each of the 6 faces has 0, 2 or 4 crossings. With 2, one segment joins
//!    them. With 4 the face is *ambiguous*: two diagonal corners are inside and two outside, and the
//!    crossings can be paired so that either the two outside corners or the two inside corners are
//!    joined across the face. The choice is the *asymptotic decider* (Nielson and Hamann, 1991):
//!    the bilinear interpolant of the face's four values has a saddle whose value is
//!    `(a d - b c) / (a + d - b - c)` (corners `a`, `d` diagonal, values relative to `iso`); the
//!    outside corners are joined iff the saddle is outside, which for an ambiguous face reduces to
//!    `(outside pair's product) >= (inside pair's product)`. That is the interpolant's own
//!    topology on the face, and it reads only the face's four samples.
//! 3. **Loops.** Each crossing lies on exactly two faces and is the end of exactly one segment on
//!    each, so the segments chain into disjoint closed loops of 3 to 12 crossings.
//! 4. **Patches.** Each loop is triangulated as a disc: the minimum-area triangulation (dynamic
//!    programming over the polygon, with the crossings at their edges' midpoints) among those whose
//!    diagonals never join two crossings of the same face (such a diagonal lies in the face, and
//!    the neighbouring cell could use it too: an edge of four triangles). Some loops have no such
//!    triangulation: e.g. three inside corners around an outside one, two of their three shared
//!    faces joining the inside corners and one the outside ones, give a 9-crossing loop whose
//!    every triangulation needs an in-face diagonal. Such a loop gets a vertex of the cell's own
//!    at the mean of its crossings, fanned to the loop (as MC33 adds interior points). This
//!    happens only with 2 or more ambiguous faces: 116 of the 656 table entries, none in the
//!    smooth test shapes, 55 vertices over 40 meshes of two touching spheres.
//!
//! A table entry lists triangles as triples of cell-local vertices (the 12 edges, then centres).
//!
//! Inside a cell this gives one patch per loop, i.e. the loops choose, like the face rule, a
//! topology without interior tunnels (the trilinear interpolant can have one in a few
//! configurations; the mesh is still closed, it just pinches that tunnel).
//!
//! # Why the mesh is watertight and manifold
//! Two cells sharing a face see the same four samples there, so the face rule gives both the same
//! segments (the products are computed identically from either side: multiplication commutes
//! exactly). Each segment is a boundary edge of exactly one patch in each of the two cells, so
//! every such mesh edge has exactly two triangles. A patch's interior edges join crossings of the
//! same cell that share no face, or a crossing to the cell's own centre vertex, so no other cell
//! has them: they too have exactly two triangles, both in the patch. Around a crossing, the four cells of its grid edge each contribute one fan
//! of triangles, chained through the four faces of that edge: one disc, a manifold vertex. Edges
//! where a neighbouring cell is missing (the grid boundary, unknown samples, the skip bound) are
//! the only boundary edges.
//!
//! # Orientation
//! Every triangle `[a, b, c]` is wound so that its normal `(b - a) x (c - a)` (right-hand rule)
//! points towards increasing value: out of the surface of an SDF. Each face segment is directed so
//! that the face's inside region is on its right when the face is seen from outside the cell;
//! the loops then run one way around every patch and the neighbouring cell traverses the shared
//! segment the opposite way, so the whole mesh is consistently oriented. (A triangle of a strongly
//! non-planar loop can still face away from the gradient locally; on smooth fields at normal
//! resolution the tests find none.)
//!
//! # Welding
//! One vertex per crossed grid edge, shared by all cells that touch the edge, at
//! `p0 + t (p1 - p0)` with `t = (iso - v0) / (v1 - v0)` (computed in f64 from the edge's lower
//! to its upper sample, whichever cell asks), plus the rare centre vertices of step 4, each in
//! one cell only. Vertices are made when a cell first uses them, so none is left unused; ids come
//! in the order cells are visited (x fastest, then y, then z).
//!
//! # Unknown samples and the skip bound
//! A sample that is not finite (NaN: unknown, masked by the caller; or infinite) is invalid, and
//! so, with `skip_abs_ge = Some(b)`, is a sample with `|v| >= b`. A cell with an invalid corner
//! produces nothing (a hole with a clean boundary), and all other cells are unaffected.
//!
//! The skip bound applies to *any* corner, not only to cells whose eight corners are all beyond
//! it: it is exactly a per-sample mask. That is what the released Co-SLAM / RoDyn-SLAM code does
//! (`extract_mesh` calls `marching_cubes(sdf, 0, truncation=3.0)`, whose C++ marks a sample with
//! `|sdf| >= truncation` invalid and drops every cell with an invalid corner), and it is the
//! useful reading: the decoder's SDF is in units of the truncation (and trained towards at most 1
//! in magnitude), and a cell crossing the real surface has every corner within one cell diagonal
//! of it (0.052 m = 1.04 truncations at 0.03 m cells and a 0.05 m truncation), far below 3; a
//! corner at 3 or more is untrained space, and a sign change between it and a trained value is a
//! spurious surface. The "all corners" reading would keep exactly those cells (e.g. corners -0.5 and
//! +5) and drop only sign changes between two untrained values.
//!
//! # Values exactly at the level
//! `v == iso` is outside, so `t` lies in `(0, 1]` measured from the inside end: a vertex can land
//! on a sample only when that sample's value is exactly `iso`, and then every crossing on that
//! sample's edges lands there too, giving zero-area triangles (still a combinatorially closed,
//! manifold mesh). Otherwise no triangle of crossings is degenerate in exact arithmetic: three
//! points on distinct edges of a cube are never collinear (a line meets a convex body's boundary
//! twice, or runs in one face, where no patch puts three crossings). In f32, a value within
//! about 1e-7 (relative) of the level can still round a vertex onto a sample. For the fans around
//! centre vertices this is measured (random grids), not proved.
//!
//! # Parallel use
//! [`marching_cubes`] runs on one thread. [`marching_cubes_slab`] extracts a range of cell layers
//! (`z` cells) on its own, and [`merge_slabs`] welds adjacent slabs on their shared planes, giving
//! exactly the mesh [`marching_cubes`] gives (same vertices and triangles in the same order), so a
//! caller with threads can run slabs in parallel.
//!
//! # Cost
//! One pass over the samples: each is classified once (inside / outside / invalid, one byte), each
//! cell is a two-byte lookup, and only cells with a crossing touch the tables and the values. Per
//! layer the extractor keeps vertex ids for the crossed edges of two sample planes and the edges
//! between them; nothing is allocated per cell. Rows of cells are configured branch-free and
//! skipped 8 at a time where nothing crosses. `benches/marching_cubes.rs` times the SPEC's grid,
//! 200 x 300 x 167 = 10 M samples, on one thread: about 19 ms for a 2 m sphere (170 k triangles)
//! and 80 ms for a lattice of small spheres (2.9 M triangles).
//!
//! ```
//! use rodyn_geom::marching_cubes;
//! // A sphere SDF of radius 3 samples around the centre of an 8^3 grid.
//! let n = 8;
//! let values: Vec<f32> = (0..n * n * n)
//!     .map(|i| {
//!         let p = [i % n, (i / n) % n, i / (n * n)].map(|c| c as f32 - 3.5);
//!         (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - 3.0
//!     })
//!     .collect();
//! let mesh = marching_cubes(&values, [n, n, n], 0.0, None).unwrap();
//! assert!(!mesh.triangles.is_empty());
//! ```

use std::ops::Range;
use std::sync::OnceLock;

/// Errors from mesh extraction: bad grid sizes, levels or ranges.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MeshError {
    /// `values.len()` is not `nx * ny * nz`.
    #[error("grid dims {dims:?} need {expected} samples, but `values` has {got}")]
    SizeMismatch {
        /// `[nx, ny, nz]`.
        dims: [usize; 3],
        /// `nx * ny * nz`.
        expected: usize,
        /// `values.len()`.
        got: usize,
    },
    /// `nx * ny * nz` does not fit in `usize`.
    #[error("grid dims {dims:?}: the sample count nx * ny * nz overflows usize")]
    DimsOverflow {
        /// `[nx, ny, nz]`.
        dims: [usize; 3],
    },
    /// The level is NaN or infinite.
    #[error("iso level {iso} is invalid: expected a finite value")]
    InvalidIso {
        /// The level given.
        iso: f32,
    },
    /// The skip bound is not a positive number.
    #[error("skip_abs_ge = {bound} is invalid: expected a value > 0 (or None to skip nothing)")]
    InvalidSkipBound {
        /// The bound given.
        bound: f32,
    },
    /// The slab's range of z cell layers is reversed or runs past the grid.
    #[error("z cell range {start}..{end} is invalid: expected start <= end <= {layers} (the grid's z cell layers)")]
    InvalidZRange {
        /// Range start.
        start: usize,
        /// Range end (exclusive).
        end: usize,
        /// `nz - 1`.
        layers: usize,
    },
    /// More vertices than 32-bit triangle indices can address.
    #[error("the mesh needs more than {max} vertices, the most u32 triangle indices address")]
    TooManyVertices {
        /// The largest vertex count supported.
        max: u64,
    },
    /// A slab passed to [`merge_slabs`] has other grid dims than the first.
    #[error("slab {index} was extracted from a grid of dims {got:?}, slab 0 from {expected:?}")]
    SlabDimsMismatch {
        /// Position of the slab in the list.
        index: usize,
        /// Dims of slab 0.
        expected: [usize; 3],
        /// Dims of this slab.
        got: [usize; 3],
    },
    /// A slab passed to [`merge_slabs`] does not start where the previous one ends.
    #[error("slab {index} covers z cells {start}..{end}, expected it to start at {expected_start} where slab {} ends", index - 1)]
    SlabsNotContiguous {
        /// Position of the slab in the list (at least 1).
        index: usize,
        /// Where the previous slab ends.
        expected_start: usize,
        /// This slab's range start.
        start: usize,
        /// This slab's range end.
        end: usize,
    },
}

/// An indexed triangle mesh in grid coordinates (sample `(x, y, z)` at `[x, y, z]`).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriMesh {
    /// Vertex positions, one per crossed grid edge.
    pub vertices: Vec<[f32; 3]>,
    /// Triangles as vertex indices, wound so that `(b - a) x (c - a)` points towards increasing
    /// value (out of an SDF's surface).
    pub triangles: Vec<[u32; 3]>,
}

/// The mesh of a range of z cell layers, with what [`merge_slabs`] needs to weld it to its
/// neighbours: the vertices it made on its first and last sample planes.
#[derive(Clone, Debug, PartialEq)]
pub struct MeshSlab {
    dims: [usize; 3],
    z_cells: Range<usize>,
    mesh: TriMesh,
    /// `(plane key, vertex id)` of the vertices on sample plane `z_cells.start`; the key is
    /// `axis * nx * ny + x + nx * y` for the x (axis 0) or y (axis 1) edge from sample `(x, y)`.
    bottom: Vec<(usize, u32)>,
    /// The same for sample plane `z_cells.end`.
    top: Vec<(usize, u32)>,
}

impl MeshSlab {
    /// The slab's own mesh (vertex ids local to the slab).
    pub fn mesh(&self) -> &TriMesh {
        &self.mesh
    }

    /// The z cell layers it covers: cells `(x, y, z)` with `z` in this range.
    pub fn z_cells(&self) -> Range<usize> {
        self.z_cells.clone()
    }

    /// Dims of the grid it was extracted from.
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }
}

/// Extracts the `iso` level set of the `dims = [nx, ny, nz]` grid `values` (x fastest).
///
/// Samples that are not finite, and with `skip_abs_ge = Some(b)` samples with `|v| >= b`, are
/// unknown: every cell with such a corner is skipped (see the module doc). Fails if
/// `values.len() != nx * ny * nz`, `iso` is not finite, the bound is not positive, or the mesh
/// would need more than `u32::MAX` vertices. Grids with fewer than 2 samples along an axis have
/// no cells and give an empty mesh.
pub fn marching_cubes(
    values: &[f32],
    dims: [usize; 3],
    iso: f32,
    skip_abs_ge: Option<f32>,
) -> Result<TriMesh, MeshError> {
    let layers = dims[2].saturating_sub(1);
    Ok(marching_cubes_slab(values, dims, iso, skip_abs_ge, 0..layers)?.mesh)
}

/// [`marching_cubes`] over the cells `(x, y, z)` with `z` in `z_cells` only (a range of
/// `0..nz - 1`); [`merge_slabs`] joins adjacent slabs into the mesh of their union.
///
/// Fails as [`marching_cubes`] does, and if `z_cells` is reversed or ends past `nz - 1`.
pub fn marching_cubes_slab(
    values: &[f32],
    dims: [usize; 3],
    iso: f32,
    skip_abs_ge: Option<f32>,
    z_cells: Range<usize>,
) -> Result<MeshSlab, MeshError> {
    validate(values, dims, iso, skip_abs_ge)?;
    let layers = dims[2].saturating_sub(1);
    if z_cells.start > z_cells.end || z_cells.end > layers {
        return Err(MeshError::InvalidZRange { start: z_cells.start, end: z_cells.end, layers });
    }
    let mut slab =
        MeshSlab { dims, z_cells: z_cells.clone(), mesh: TriMesh::default(), bottom: Vec::new(), top: Vec::new() };
    if !z_cells.is_empty() && dims[0] >= 2 && dims[1] >= 2 {
        extract(values, dims, iso, skip_abs_ge.unwrap_or(f32::INFINITY), z_cells, &mut slab)?;
    }
    Ok(slab)
}

/// Joins slabs of one grid, given in ascending z and each starting where the previous ends, into
/// one mesh: vertices on a shared sample plane are welded. The result equals
/// [`marching_cubes`] over the slabs' union (same vertices and triangles, same order).
///
/// Fails if the slabs come from grids of different dims, are not contiguous, or the union needs
/// more than `u32::MAX` vertices. No slabs give an empty mesh.
pub fn merge_slabs(slabs: &[MeshSlab]) -> Result<TriMesh, MeshError> {
    let Some(first) = slabs.first() else {
        return Ok(TriMesh::default());
    };
    let dims = first.dims;
    for (index, pair) in slabs.windows(2).enumerate() {
        let (prev, next) = (&pair[0], &pair[1]);
        if next.dims != dims {
            return Err(MeshError::SlabDimsMismatch { index: index + 1, expected: dims, got: next.dims });
        }
        if next.z_cells.start != prev.z_cells.end {
            return Err(MeshError::SlabsNotContiguous {
                index: index + 1,
                expected_start: prev.z_cells.end,
                start: next.z_cells.start,
                end: next.z_cells.end,
            });
        }
    }
    let total_vertices: usize = slabs.iter().map(|s| s.mesh.vertices.len()).sum();
    let total_triangles: usize = slabs.iter().map(|s| s.mesh.triangles.len()).sum();
    let mut out =
        TriMesh { vertices: Vec::with_capacity(total_vertices), triangles: Vec::with_capacity(total_triangles) };
    // Global ids of the last non-empty slab's top-plane vertices: by plane key, and as a list
    // (to clear them).
    let mut plane_ids = vec![NONE; 2 * dims[0] * dims[1]];
    let mut prev_top: Vec<usize> = Vec::new();
    let mut remap: Vec<u32> = Vec::new();
    for slab in slabs.iter().filter(|s| !s.z_cells.is_empty()) {
        remap.clear();
        remap.resize(slab.mesh.vertices.len(), NONE);
        for &(key, local) in &slab.bottom {
            remap[local as usize] = plane_ids[key];
        }
        for key in prev_top.drain(..) {
            plane_ids[key] = NONE;
        }
        for (local, v) in slab.mesh.vertices.iter().enumerate() {
            if remap[local] == NONE {
                remap[local] = new_id(out.vertices.len())?;
                out.vertices.push(*v);
            }
        }
        out.triangles.extend(slab.mesh.triangles.iter().map(|t| t.map(|i| remap[i as usize])));
        for &(key, local) in &slab.top {
            plane_ids[key] = remap[local as usize];
            prev_top.push(key);
        }
    }
    Ok(out)
}

/// Marks an edge slot without a vertex yet.
const NONE: u32 = u32::MAX;

/// The id of a new vertex when the mesh has `count`; [`NONE`] is reserved.
fn new_id(count: usize) -> Result<u32, MeshError> {
    match u32::try_from(count) {
        Ok(id) if id != NONE => Ok(id),
        _ => Err(MeshError::TooManyVertices { max: u64::from(NONE) }),
    }
}

fn validate(values: &[f32], dims: [usize; 3], iso: f32, skip_abs_ge: Option<f32>) -> Result<(), MeshError> {
    let expected =
        dims[0].checked_mul(dims[1]).and_then(|p| p.checked_mul(dims[2])).ok_or(MeshError::DimsOverflow { dims })?;
    if values.len() != expected {
        return Err(MeshError::SizeMismatch { dims, expected, got: values.len() });
    }
    if !iso.is_finite() {
        return Err(MeshError::InvalidIso { iso });
    }
    if let Some(bound) = skip_abs_ge {
        // `is_nan` too: NaN compares false with everything.
        if bound.is_nan() || bound <= 0.0 {
            return Err(MeshError::InvalidSkipBound { bound });
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Cell numbering
//
// Corner `i` of a cell sits at offset `(i & 1, (i >> 1) & 1, (i >> 2) & 1)`.
// Edge `e = 4 * axis + k` runs along `axis` from corner `edge_lower(e)`; bits 0 and 1 of `k` are
// that corner's coordinates along the lower and the higher of the other two axes.
// Face `f = 2 * axis + side` is the face at coordinate `side` (0 or 1) along `axis`.

/// The two axes other than `axis`, ascending.
const fn other_axes(axis: usize) -> [usize; 2] {
    match axis {
        0 => [1, 2],
        1 => [0, 2],
        _ => [0, 1],
    }
}

/// The corner an edge starts from (its lower end).
const fn edge_lower(e: usize) -> usize {
    let [b, c] = other_axes(e / 4);
    ((e & 1) << b) | (((e >> 1) & 1) << c)
}

/// The edge joining two corners that differ along one axis.
fn edge_between(c0: usize, c1: usize) -> usize {
    let axis = (c0 ^ c1).trailing_zeros() as usize;
    let lower = c0 & c1;
    let [b, c] = other_axes(axis);
    4 * axis + ((lower >> b) & 1) + 2 * ((lower >> c) & 1)
}

/// A face's corners in cyclic order: `(u, w) = (0,0), (1,0), (1,1), (0,1)` along its two axes.
fn face_corners(f: usize) -> [usize; 4] {
    let (axis, side) = (f / 2, f & 1);
    let [b, c] = other_axes(axis);
    let at = |u: usize, w: usize| (side << axis) | (u << b) | (w << c);
    [at(0, 0), at(1, 0), at(1, 1), at(0, 1)]
}

/// The two faces an edge lies on.
fn edge_faces(e: usize) -> [usize; 2] {
    let lower = edge_lower(e);
    let [b, c] = other_axes(e / 4);
    [2 * b + ((lower >> b) & 1), 2 * c + ((lower >> c) & 1)]
}

fn corner_pos(c: usize) -> [f64; 3] {
    [(c & 1) as f64, ((c >> 1) & 1) as f64, ((c >> 2) & 1) as f64]
}

fn edge_midpoint(e: usize) -> [f64; 3] {
    let mut p = corner_pos(edge_lower(e));
    p[e / 4] = 0.5;
    p
}

fn sub3(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross3(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn dot3(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn is_inside(config: usize, corner: usize) -> bool {
    (config >> corner) & 1 == 1
}

/// The ambiguous faces of a configuration, ascending, each with its diagonal corner pairs
/// `[outside, outside, inside, inside]`.
fn ambiguous_faces(config: usize) -> Vec<(usize, [u8; 4])> {
    (0..6)
        .filter_map(|f| {
            let [c0, c1, c2, c3] = face_corners(f);
            let ins = |c| is_inside(config, c);
            let ambiguous = ins(c0) == ins(c2) && ins(c1) == ins(c3) && ins(c0) != ins(c1);
            let pairs = if ins(c0) { [c1, c3, c0, c2] } else { [c0, c2, c1, c3] };
            ambiguous.then(|| (f, pairs.map(|c| c as u8)))
        })
        .collect()
}

/// Directs the segment between the crossings on edges `e1` and `e2` of face `f`: the face's
/// inside region on its right as seen from outside the cell, which makes the patch normal point
/// towards the outside corners (module doc, Orientation).
fn orient_segment(config: usize, f: usize, e1: usize, e2: usize) -> (usize, usize) {
    // g: from the inside side of the segment to the outside side, the sum of the two edges'
    // inside-to-outside directions.
    let mut g = [0.0; 3];
    for e in [e1, e2] {
        g[e / 4] += if is_inside(config, edge_lower(e)) { 1.0 } else { -1.0 };
    }
    let d = sub3(edge_midpoint(e2), edge_midpoint(e1));
    let mut face_normal = [0.0; 3];
    face_normal[f / 2] = if f & 1 == 1 { 1.0 } else { -1.0 };
    if dot3(cross3(g, d), face_normal) < 0.0 {
        (e1, e2)
    } else {
        (e2, e1)
    }
}

/// The patches of one cell configuration: triangles over cell-local vertex indices, `0..12` the
/// crossings on the cell's edges and `12 + j` the centre vertex of loop `centres[j]` (a mask of
/// its edges), placed at the mean of that loop's crossings.
#[derive(Debug, Default)]
struct Patches {
    triangles: Vec<[u8; 3]>,
    centres: Vec<u16>,
}

/// The patches of configuration `config` (bit `i` set: corner `i` inside) when ambiguous face
/// `f` joins its outside corners iff `join_outside[f]` (ignored for the other faces).
fn cell_patches(config: usize, join_outside: [bool; 6]) -> Patches {
    // 1-2: oriented face segments, chained by `next[from] = to`.
    let mut next = [usize::MAX; 12];
    for (f, &join) in join_outside.iter().enumerate() {
        let cyc = face_corners(f);
        let side_edge = |i: usize| edge_between(cyc[i], cyc[(i + 1) % 4]);
        let crossed: Vec<usize> =
            (0..4).filter(|&i| is_inside(config, cyc[i]) != is_inside(config, cyc[(i + 1) % 4])).collect();
        let mut segments = Vec::with_capacity(2);
        if let [i, j] = crossed[..] {
            segments.push((side_edge(i), side_edge(j)));
        } else if crossed.len() == 4 {
            // Cut off each corner on the side that is not joined: corner i lies between face
            // edges i - 1 and i.
            for (i, &corner) in cyc.iter().enumerate() {
                if is_inside(config, corner) == join {
                    segments.push((side_edge((i + 3) % 4), side_edge(i)));
                }
            }
        }
        for (e1, e2) in segments {
            let (from, to) = orient_segment(config, f, e1, e2);
            next[from] = to;
        }
    }
    // 3: loops, each started from its lowest edge; 4: a triangulated patch per loop.
    let mut visited = [false; 12];
    let mut patches = Patches::default();
    for start in 0..12 {
        if visited[start] || next[start] == usize::MAX {
            continue;
        }
        let mut ring = Vec::with_capacity(12);
        let mut e = start;
        // Bounded: a loop has at most 12 crossings.
        while !visited[e] && ring.len() < 12 {
            visited[e] = true;
            ring.push(e);
            e = next[e];
            if e == usize::MAX {
                break;
            }
        }
        if !triangulate_loop(&ring, &mut patches.triangles) {
            // No triangulation keeps its diagonals off the faces: a fan around a vertex of
            // this cell's own (module doc, Welding).
            let centre = (12 + patches.centres.len()) as u8;
            patches.centres.push(ring.iter().fold(0, |m, &e| m | 1 << e));
            for (k, &e) in ring.iter().enumerate() {
                patches.triangles.push([centre, e as u8, ring[(k + 1) % ring.len()] as u8]);
            }
        }
    }
    patches
}

/// Minimum-area triangulation of a loop of crossings (at edge midpoints) whose diagonals never
/// join two crossings on one face; triangles follow the loop's direction. False (and nothing
/// added) if there is none.
fn triangulate_loop(ring: &[usize], out: &mut Vec<[u8; 3]>) -> bool {
    let n = ring.len();
    if n < 3 {
        return n == 0;
    }
    let p: Vec<[f64; 3]> = ring.iter().map(|&e| edge_midpoint(e)).collect();
    let share_face = |i: usize, j: usize| {
        let (a, b) = (edge_faces(ring[i]), edge_faces(ring[j]));
        a.iter().any(|f| b.contains(f))
    };
    let allowed = |i: usize, j: usize| j == i + 1 || (i == 0 && j == n - 1) || !share_face(i, j);
    let area = |i: usize, k: usize, j: usize| {
        let c = cross3(sub3(p[k], p[i]), sub3(p[j], p[i]));
        dot3(c, c).sqrt() / 2.0
    };
    // cost[i][j]: best triangulation of the sub-polygon i..=j closed by the chord (i, j).
    let mut cost = vec![vec![f64::INFINITY; n]; n];
    let mut split = vec![vec![usize::MAX; n]; n];
    for i in 0..n - 1 {
        cost[i][i + 1] = 0.0;
    }
    for gap in 2..n {
        for i in 0..n - gap {
            let j = i + gap;
            if !allowed(i, j) {
                continue;
            }
            for k in i + 1..j {
                let c = cost[i][k] + cost[k][j] + area(i, k, j);
                if c < cost[i][j] {
                    cost[i][j] = c;
                    split[i][j] = k;
                }
            }
        }
    }
    if !cost[0][n - 1].is_finite() {
        return false;
    }
    let mut stack = vec![(0, n - 1)];
    while let Some((i, j)) = stack.pop() {
        if j <= i + 1 {
            continue;
        }
        let k = split[i][j];
        out.push([ring[i] as u8, ring[k] as u8, ring[j] as u8]);
        stack.push((k, j));
        stack.push((i, k));
    }
    true
}

/// One sign configuration: its crossed edges and ambiguous faces.
struct Case {
    /// Bit `e` set: edge `e` is crossed.
    edge_mask: u16,
    /// Number of ambiguous faces.
    n_ambiguous: u8,
    /// Per ambiguous face: corners `[outside, outside, inside, inside]` of its two diagonals.
    ambiguous: [[u8; 4]; 6],
    /// Index in `Tables::entries` of the entry for all-zero decisions; decision bit `j` (face `j`
    /// of `ambiguous` joins its outside corners) adds `1 << j`.
    first_entry: u32,
}

/// Ranges of `Tables::triangles` and `Tables::centres`.
#[derive(Clone, Copy)]
struct Entry {
    start: u32,
    len: u8,
    centres_start: u32,
    n_centres: u8,
}

struct Tables {
    cases: Vec<Case>,
    entries: Vec<Entry>,
    /// Triangles over cell-local vertex indices (see [`Patches`]).
    triangles: Vec<[u8; 3]>,
    /// Edge masks of the loops that get a centre vertex.
    centres: Vec<u16>,
}

fn tables() -> &'static Tables {
    static TABLES: OnceLock<Tables> = OnceLock::new();
    TABLES.get_or_init(build_tables)
}

fn build_tables() -> Tables {
    let mut tables =
        Tables { cases: Vec::with_capacity(256), entries: Vec::new(), triangles: Vec::new(), centres: Vec::new() };
    for config in 0..256 {
        let edge_mask = (0..12)
            .filter(|&e| is_inside(config, edge_lower(e)) != is_inside(config, edge_lower(e) | 1 << (e / 4)))
            .fold(0u16, |m, e| m | 1 << e);
        let faces = ambiguous_faces(config);
        let mut ambiguous = [[0u8; 4]; 6];
        for (slot, (_, pairs)) in ambiguous.iter_mut().zip(&faces) {
            *slot = *pairs;
        }
        let first_entry = tables.entries.len() as u32;
        for bits in 0..1usize << faces.len() {
            let mut join_outside = [false; 6];
            for (j, &(f, _)) in faces.iter().enumerate() {
                join_outside[f] = (bits >> j) & 1 == 1;
            }
            let patches = cell_patches(config, join_outside);
            tables.entries.push(Entry {
                start: tables.triangles.len() as u32,
                len: patches.triangles.len() as u8,
                centres_start: tables.centres.len() as u32,
                n_centres: patches.centres.len() as u8,
            });
            tables.triangles.extend(patches.triangles);
            tables.centres.extend(patches.centres);
        }
        tables.cases.push(Case { edge_mask, n_ambiguous: faces.len() as u8, ambiguous, first_entry });
    }
    tables
}

// ---------------------------------------------------------------------------------------------
// The extractor

/// The mean of the crossings of a loop (edge mask `ring`), `ids` the cell's vertex ids.
fn loop_centre(vertices: &[[f32; 3]], ids: &[u32; 16], ring: u16) -> [f32; 3] {
    let mut sum = [0.0f64; 3];
    let mut count = 0.0;
    for e in (0..12).filter(|&e| ring >> e & 1 == 1) {
        let v = vertices[ids[e] as usize];
        sum = [0, 1, 2].map(|k| sum[k] + f64::from(v[k]));
        count += 1.0;
    }
    sum.map(|c| (c / count) as f32)
}

/// Per-sample class byte: bit 0 inside (`v < iso`), bit 1 invalid (not finite or `|v| >= bound`).
fn classify(values: &[f32], iso: f32, bound: f32, out: &mut [u8]) {
    for (o, &v) in out.iter_mut().zip(values) {
        // `|v| < bound` is false for NaN, and for infinities since the bound is at most +inf.
        *o = u8::from(v < iso) | ((1 ^ u8::from(v.abs() < bound)) << 1);
    }
}

/// Per-layer mutable state of one slab's extraction.
struct Extractor<'a> {
    values: &'a [f32],
    nx: usize,
    plane: usize,
    iso: f64,
    /// Sample-index offset of each cell corner from the cell's first sample.
    corner_delta: [usize; 8],
    /// Sample-index stride along each axis.
    stride: [usize; 3],
    /// Vertex id per edge of the current layer: x edges of plane parity 0 and 1, y edges of
    /// parity 0 and 1, then the z edges between the layer's two planes; `nx * ny` slots each,
    /// indexed by the edge's lower sample within its plane.
    slots: Vec<u32>,
    /// Slots set, per list: plane parity 0, parity 1, z edges (reset when no longer needed).
    touched: [Vec<usize>; 3],
    /// For the current layer z, per cell edge: offset of its slot for the cell at `(0, 0)`.
    slot_offset: [usize; 12],
    /// Per cell edge: which `touched` list its slots go to.
    touched_list: [usize; 12],
    /// Per cell edge: `Some(true)` if it lies on the slab's bottom plane, `Some(false)` on the
    /// top plane, `None` otherwise (for the merge records).
    boundary: [Option<bool>; 12],
}

impl Extractor<'_> {
    fn begin_layer(&mut self, z: usize, z_cells: &Range<usize>) {
        let plane = self.plane;
        for e in 0..12 {
            let (axis, lower) = (e / 4, edge_lower(e));
            let [dx, dy, dz] = [lower & 1, (lower >> 1) & 1, lower >> 2];
            let parity = (z + dz) & 1;
            let array = match axis {
                0 => parity,
                1 => 2 + parity,
                _ => 4,
            };
            self.slot_offset[e] = array * plane + dx + self.nx * dy;
            self.touched_list[e] = if axis == 2 { 2 } else { parity };
            self.boundary[e] = match axis {
                2 => None,
                _ if dz == 0 && z == z_cells.start => Some(true),
                _ if dz == 1 && z + 1 == z_cells.end => Some(false),
                _ => None,
            };
        }
    }

    /// Triangles of the cell whose first sample is `(x, y, z)` (`base` its index), configuration
    /// `config` (neither 0 nor 255, all corners valid).
    fn emit_cell(
        &mut self,
        tables: &Tables,
        (x, y, z, base): (usize, usize, usize, usize),
        config: usize,
        slab: &mut MeshSlab,
    ) -> Result<(), MeshError> {
        let case = &tables.cases[config];
        let mut sub = 0;
        for (j, pair) in case.ambiguous[..usize::from(case.n_ambiguous)].iter().enumerate() {
            let v = |c: u8| f64::from(self.values[base + self.corner_delta[usize::from(c)]]) - self.iso;
            if v(pair[0]) * v(pair[1]) >= v(pair[2]) * v(pair[3]) {
                sub |= 1 << j;
            }
        }
        let entry = tables.entries[case.first_entry as usize + sub];
        let mut ids = [NONE; 16];
        let mut mask = case.edge_mask;
        while mask != 0 {
            let e = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            let slot = self.slot_offset[e] + x + self.nx * y;
            let mut id = self.slots[slot];
            if id == NONE {
                id = new_id(slab.mesh.vertices.len())?;
                slab.mesh.vertices.push(self.crossing(e, [x, y, z], base));
                self.slots[slot] = id;
                self.touched[self.touched_list[e]].push(slot);
                if let Some(bottom) = self.boundary[e] {
                    let key = (e / 4) * self.plane + slot % self.plane;
                    if bottom {
                        slab.bottom.push((key, id))
                    } else {
                        slab.top.push((key, id))
                    }
                }
            }
            ids[e] = id;
        }
        let centres = entry.centres_start as usize..entry.centres_start as usize + usize::from(entry.n_centres);
        for (j, &ring) in tables.centres[centres].iter().enumerate() {
            ids[12 + j] = new_id(slab.mesh.vertices.len())?;
            let centre = loop_centre(&slab.mesh.vertices, &ids, ring);
            slab.mesh.vertices.push(centre);
        }
        let start = entry.start as usize;
        for t in &tables.triangles[start..start + usize::from(entry.len)] {
            slab.mesh.triangles.push(t.map(|e| ids[usize::from(e)]));
        }
        Ok(())
    }

    /// The crossing on edge `e` of the cell whose first sample is `cell` (index `base`).
    fn crossing(&self, e: usize, cell: [usize; 3], base: usize) -> [f32; 3] {
        let (axis, lower) = (e / 4, edge_lower(e));
        let s0 = base + self.corner_delta[lower];
        let v0 = f64::from(self.values[s0]);
        let v1 = f64::from(self.values[s0 + self.stride[axis]]);
        // One endpoint is < iso and the other >= iso, so v1 != v0 and t is in [0, 1].
        let t = ((self.iso - v0) / (v1 - v0)).clamp(0.0, 1.0);
        let mut p = [0, 1, 2].map(|k| (cell[k] + ((lower >> k) & 1)) as f64);
        p[axis] += t;
        p.map(|c| c as f32)
    }
}

fn extract(
    values: &[f32],
    dims: [usize; 3],
    iso: f32,
    bound: f32,
    z_cells: Range<usize>,
    slab: &mut MeshSlab,
) -> Result<(), MeshError> {
    let [nx, ny, _] = dims;
    let plane = nx * ny;
    let tables = tables();
    let corner_delta = std::array::from_fn(|c| (c & 1) + nx * ((c >> 1) & 1) + plane * (c >> 2));
    let mut ex = Extractor {
        values,
        nx,
        plane,
        iso: f64::from(iso),
        corner_delta,
        stride: [1, nx, plane],
        slots: vec![NONE; 5 * plane],
        touched: [Vec::new(), Vec::new(), Vec::new()],
        slot_offset: [0; 12],
        touched_list: [0; 12],
        boundary: [None; 12],
    };
    let mut lo = vec![0u8; plane];
    let mut hi = vec![0u8; plane];
    let mut row = vec![0u8; nx];
    let mut cells = vec![0u8; nx - 1];
    let z0 = z_cells.start;
    classify(&values[z0 * plane..(z0 + 1) * plane], iso, bound, &mut lo);
    for z in z_cells.clone() {
        classify(&values[(z + 1) * plane..(z + 2) * plane], iso, bound, &mut hi);
        ex.begin_layer(z, &z_cells);
        for y in 0..ny - 1 {
            // row[x]: the classes of the 4 samples (x, y + j, z + k) at bits 2 (j + 2 k) and
            // 2 (j + 2 k) + 1, so the inside bits sit where the cell configuration wants corners
            // 0, 2, 4, 6 (and those of x + 1, shifted by one, corners 1, 3, 5, 7).
            let (r00, r10) = (&lo[y * nx..(y + 1) * nx], &lo[(y + 1) * nx..(y + 2) * nx]);
            let (r01, r11) = (&hi[y * nx..(y + 1) * nx], &hi[(y + 1) * nx..(y + 2) * nx]);
            for ((((q, &a), &b), &c), &d) in row.iter_mut().zip(r00).zip(r10).zip(r01).zip(r11) {
                *q = a | (b << 2) | (c << 4) | (d << 6);
            }
            // cells[x]: the configuration of cell x, or 0 if it has nothing to emit (an invalid
            // corner, or all corners on one side). Branch-free, so it vectorises.
            for (cell, pair) in cells.iter_mut().zip(row.windows(2)) {
                let (a, b) = (pair[0], pair[1]);
                let config = (a & 0x55) | ((b & 0x55) << 1);
                let live = ((a | b) & 0xAA == 0) & (config != 0xFF);
                *cell = config & u8::from(live).wrapping_neg();
            }
            let row_base = nx * (y + ny * z);
            // Most cells have nothing: skip them 8 at a time.
            for (chunk_index, chunk) in cells.chunks(8).enumerate() {
                let mut word = [0u8; 8];
                word[..chunk.len()].copy_from_slice(chunk);
                let mut live = u64::from_le_bytes(word);
                while live != 0 {
                    let byte = live.trailing_zeros() as usize / 8;
                    live &= !(0xFF << (8 * byte));
                    let x = 8 * chunk_index + byte;
                    ex.emit_cell(tables, (x, y, z, row_base + x), usize::from(chunk[byte]), slab)?;
                }
            }
        }
        // Plane z's edges and the z edges are not used by the next layer.
        for list in [z & 1, 2] {
            for slot in ex.touched[list].drain(..) {
                ex.slots[slot] = NONE;
            }
        }
        std::mem::swap(&mut lo, &mut hi);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::{HashMap, HashSet};

    /// Sample spacing of the analytic test grids (world units per sample).
    const H: f64 = 1.0 / 16.0;
    /// f32 rounding of a grid coordinate below 64 (ulp 2^-18 at most; a few operations),
    /// in grid units.
    const GRID_ROUNDING: f64 = 1e-5;

    /// SplitMix64: a seeded test generator.
    struct Rng(u64);

    impl Rng {
        fn next_u64(&mut self) -> u64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        }

        /// Uniform in [0, 1).
        fn uniform(&mut self) -> f64 {
            (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    fn sample_index(dims: [usize; 3], p: [usize; 3]) -> usize {
        p[0] + dims[0] * (p[1] + dims[1] * p[2])
    }

    /// Samples `f` (of world coordinates `grid * H`) on a grid.
    fn sample(dims: [usize; 3], f: impl Fn([f64; 3]) -> f64) -> Vec<f32> {
        let mut out = Vec::with_capacity(dims.iter().product());
        for z in 0..dims[2] {
            for y in 0..dims[1] {
                for x in 0..dims[0] {
                    out.push(f([x as f64 * H, y as f64 * H, z as f64 * H]) as f32);
                }
            }
        }
        out
    }

    fn world(v: &[f32; 3]) -> [f64; 3] {
        v.map(|c| f64::from(c) * H)
    }

    fn pos(mesh: &TriMesh, i: u32) -> [f64; 3] {
        mesh.vertices[i as usize].map(f64::from)
    }

    /// `(b - a) x (c - a)` in grid units.
    fn normal(mesh: &TriMesh, t: &[u32; 3]) -> [f64; 3] {
        let [a, b, c] = t.map(|i| pos(mesh, i));
        cross3(sub3(b, a), sub3(c, a))
    }

    fn area(mesh: &TriMesh, t: &[u32; 3]) -> f64 {
        let n = normal(mesh, t);
        dot3(n, n).sqrt() / 2.0
    }

    fn centroid(mesh: &TriMesh, t: &[u32; 3]) -> [f64; 3] {
        let [a, b, c] = t.map(|i| pos(mesh, i));
        [0, 1, 2].map(|k| (a[k] + b[k] + c[k]) / 3.0)
    }

    /// Enclosed volume by the divergence theorem, in world units.
    fn volume(mesh: &TriMesh) -> f64 {
        let v: f64 = mesh
            .triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| pos(mesh, i));
                dot3(a, cross3(b, c)) / 6.0
            })
            .sum();
        v * H * H * H
    }

    struct Topology {
        vertices: usize,
        edges: usize,
        faces: usize,
        boundary_edges: usize,
    }

    impl Topology {
        fn euler(&self) -> i64 {
            self.vertices as i64 - self.edges as i64 + self.faces as i64
        }
    }

    /// Checks that `mesh` is an oriented manifold: valid distinct indices per triangle, every
    /// vertex used, every directed edge at most once, every edge in two triangles with opposite
    /// directions except edges for which `boundary_ok` holds (one triangle), and the triangles
    /// around every vertex off the boundary forming one disc.
    fn topology(mesh: &TriMesh, boundary_ok: impl Fn(&[f32; 3], &[f32; 3]) -> bool) -> Topology {
        let nv = mesh.vertices.len();
        let mut directed: HashMap<(u32, u32), usize> = HashMap::new();
        let mut used = vec![false; nv];
        let mut link: Vec<Vec<(u32, u32)>> = vec![Vec::new(); nv];
        for (ti, t) in mesh.triangles.iter().enumerate() {
            assert!(t.iter().all(|&i| (i as usize) < nv), "triangle {ti} {t:?}: index out of range");
            assert!(t[0] != t[1] && t[1] != t[2] && t[0] != t[2], "triangle {ti} {t:?} repeats a vertex");
            for k in 0..3 {
                let (a, b, c) = (t[k], t[(k + 1) % 3], t[(k + 2) % 3]);
                used[a as usize] = true;
                link[a as usize].push((b, c));
                if let Some(other) = directed.insert((a, b), ti) {
                    panic!("directed edge {a}->{b} in triangles {other} and {ti}: non-manifold or misoriented");
                }
            }
        }
        assert!(used.iter().all(|&u| u), "unused vertex");
        let mut on_boundary = vec![false; nv];
        let mut boundary_edges = 0;
        let mut edges = 0;
        for &(a, b) in directed.keys() {
            if directed.contains_key(&(b, a)) {
                if a < b {
                    edges += 1;
                }
            } else {
                let (pa, pb) = (&mesh.vertices[a as usize], &mesh.vertices[b as usize]);
                assert!(boundary_ok(pa, pb), "edge {a}->{b} ({pa:?} -> {pb:?}) has one triangle");
                on_boundary[a as usize] = true;
                on_boundary[b as usize] = true;
                boundary_edges += 1;
                edges += 1;
            }
        }
        for (v, l) in link.iter().enumerate() {
            if on_boundary[v] {
                continue;
            }
            // The opposite edges (b, c) of the triangles around v must form one cycle.
            let mut steps = 0;
            let mut at = l[0].1;
            while at != l[0].0 {
                let Some(&(_, c)) = l.iter().find(|&&(b, _)| b == at) else {
                    panic!("vertex {v}: open umbrella {l:?}");
                };
                at = c;
                steps += 1;
                assert!(steps <= l.len(), "vertex {v}: umbrella is not one cycle {l:?}");
            }
            assert_eq!(steps + 1, l.len(), "vertex {v}: more than one umbrella (pinched) {l:?}");
        }
        Topology { vertices: nv, edges, faces: mesh.triangles.len(), boundary_edges }
    }

    fn closed(mesh: &TriMesh) -> Topology {
        topology(mesh, |_, _| false)
    }

    fn sample_valid(v: f32, skip: Option<f32>) -> bool {
        v.is_finite() && skip.is_none_or(|b| v.abs() < b)
    }

    /// Whether cell `c` (may be out of range) exists and has 8 valid corners.
    fn cell_valid(values: &[f32], dims: [usize; 3], skip: Option<f32>, c: [i64; 3]) -> bool {
        if (0..3).any(|k| c[k] < 0 || c[k] + 1 >= dims[k] as i64) {
            return false;
        }
        (0..8).all(|i| {
            let p = [0, 1, 2].map(|k| c[k] as usize + ((i >> k) & 1));
            sample_valid(values[sample_index(dims, p)], skip)
        })
    }

    /// An edge may have one triangle iff it lies in a cell face with a missing cell (out of the
    /// grid or with an invalid corner) on one side.
    fn boundary_rule(
        values: &[f32],
        dims: [usize; 3],
        skip: Option<f32>,
    ) -> impl Fn(&[f32; 3], &[f32; 3]) -> bool + '_ {
        move |a, b| {
            (0..3).any(|k| {
                if a[k] != b[k] || a[k].fract() != 0.0 {
                    return false;
                }
                let mid = [0, 1, 2].map(|j| (f64::from(a[j]) + f64::from(b[j])) / 2.0);
                let mut cell = mid.map(|m| m.floor() as i64);
                for j in 0..3 {
                    cell[j] = cell[j].clamp(0, dims[j] as i64 - 2);
                }
                let plane = a[k] as i64;
                let (mut below, mut above) = (cell, cell);
                below[k] = plane - 1;
                above[k] = plane;
                !cell_valid(values, dims, skip, below) || !cell_valid(values, dims, skip, above)
            })
        }
    }

    /// The plain twin of `extract`: every cell on its own, the face rule by the saddle formula,
    /// welding through a map keyed by (lower sample, axis).
    fn reference(values: &[f32], dims: [usize; 3], iso: f32, skip: Option<f32>) -> TriMesh {
        let mut mesh = TriMesh::default();
        let mut ids: HashMap<(usize, usize), u32> = HashMap::new();
        let iso64 = f64::from(iso);
        for z in 0..dims[2].saturating_sub(1) {
            for y in 0..dims[1].saturating_sub(1) {
                for x in 0..dims[0].saturating_sub(1) {
                    let corner = |c: usize| sample_index(dims, [x + (c & 1), y + ((c >> 1) & 1), z + (c >> 2)]);
                    let v = |c: usize| values[corner(c)];
                    if !(0..8).all(|c| sample_valid(v(c), skip)) {
                        continue;
                    }
                    let config = (0..8).filter(|&c| v(c) < iso).fold(0, |m, c| m | 1 << c);
                    if config == 0 || config == 255 {
                        continue;
                    }
                    let mut join_outside = [false; 6];
                    for (f, join) in join_outside.iter_mut().enumerate() {
                        let [a, b, c, d] = face_corners(f).map(|k| f64::from(v(k)) - iso64);
                        // Diagonals (a, c) and (b, d); the bilinear interpolant's saddle value.
                        let saddle = (a * c - b * d) / (a + c - b - d);
                        *join = saddle >= 0.0;
                    }
                    let patches = cell_patches(config, join_outside);
                    let mut local = [NONE; 16];
                    for e in 0..12 {
                        let (lo, hi) = (edge_lower(e), edge_lower(e) | 1 << (e / 4));
                        if (v(lo) < iso) == (v(hi) < iso) {
                            continue;
                        }
                        local[e] = *ids.entry((corner(lo), e / 4)).or_insert_with(|| {
                            let (v0, v1) = (f64::from(v(lo)), f64::from(v(hi)));
                            let t = ((iso64 - v0) / (v1 - v0)).clamp(0.0, 1.0);
                            let mut p = [x + (lo & 1), y + ((lo >> 1) & 1), z + (lo >> 2)].map(|c| c as f64);
                            p[e / 4] += t;
                            mesh.vertices.push(p.map(|c| c as f32));
                            (mesh.vertices.len() - 1) as u32
                        });
                    }
                    for (j, &ring) in patches.centres.iter().enumerate() {
                        let ring: Vec<[f32; 3]> =
                            (0..12).filter(|&e| ring >> e & 1 == 1).map(|e| mesh.vertices[local[e] as usize]).collect();
                        let mean = [0, 1, 2]
                            .map(|k| (ring.iter().map(|v| f64::from(v[k])).sum::<f64>() / ring.len() as f64) as f32);
                        local[12 + j] = mesh.vertices.len() as u32;
                        mesh.vertices.push(mean);
                    }
                    for t in patches.triangles {
                        mesh.triangles.push(t.map(|e| local[usize::from(e)]));
                    }
                }
            }
        }
        mesh
    }

    fn mc(values: &[f32], dims: [usize; 3], iso: f32, skip: Option<f32>) -> TriMesh {
        let mesh = marching_cubes(values, dims, iso, skip).unwrap();
        assert_eq!(mesh, reference(values, dims, iso, skip), "fast extractor differs from its twin");
        mesh
    }

    fn sphere_sdf(centre: [f64; 3], r: f64) -> impl Fn([f64; 3]) -> f64 {
        move |p| dot3(sub3(p, centre), sub3(p, centre)).sqrt() - r
    }

    /// Largest |f| at the vertices of `mesh` (world units).
    fn max_vertex_error(mesh: &TriMesh, f: impl Fn([f64; 3]) -> f64) -> f64 {
        mesh.vertices.iter().map(|v| f(world(v)).abs()).fold(0.0, f64::max)
    }

    /// Linear interpolation error of a field whose second derivative along any line is at most
    /// `curvature` (1 / radius for a sphere SDF at distance radius from its centre): the zero of
    /// the chord over an edge of length h is within h^2 / 8 * curvature of the level set
    /// (|f - chord| <= f''/2 * max (s - s0)(s1 - s), and f is 1-Lipschitz), plus f32 rounding.
    fn interpolation_bound(curvature: f64) -> f64 {
        H * H / 8.0 * curvature + GRID_ROUNDING * H
    }

    #[test]
    fn sphere_is_closed_outward_and_within_interpolation_error() {
        const R: f64 = 0.37;
        // On an edge that crosses the surface both ends are within h of it, so every point of
        // the edge is at least R - h from the centre: curvature <= 1 / (R - h).
        let vertex_tol = interpolation_bound(1.0 / (R - H));
        // The mesh lies in a shell around the sphere: vertices within vertex_tol, and points of a
        // triangle (edges <= sqrt(3) h, inside one cell) at most another
        // curvature * (sqrt(3) h)^2 / 6 inside (f is convex; its Hessian is <= 1 / (R - h)).
        let shell = vertex_tol + 3.0 * H * H / (6.0 * (R - H));
        let volume_tol = 4.0 * std::f64::consts::PI * (R + H) * (R + H) * shell;
        // All triangles should face outward; the loop triangulation may tilt a few.
        const MIN_OUTWARD_FRACTION: f64 = 0.99;
        let dims = [32, 32, 32];
        for centre in [[0.9712, 0.9533, 0.9871], [1.0, 1.0, 1.0], [0.93, 1.0313, 0.96]] {
            let f = sphere_sdf(centre, R);
            let values = sample(dims, &f);
            let mesh = mc(&values, dims, 0.0, None);
            let topo = closed(&mesh);
            assert_eq!(topo.euler(), 2, "sphere Euler characteristic");
            // Welded: one vertex per crossed grid edge (and no loop needed a centre vertex).
            assert_eq!(topo.vertices, edge_crossings(&values, dims, 0.0));
            let err = max_vertex_error(&mesh, &f);
            assert!(err <= vertex_tol, "max vertex error {err} > {vertex_tol}");
            let outward = mesh
                .triangles
                .iter()
                .filter(|t| dot3(normal(&mesh, t), sub3(centroid(&mesh, t).map(|c| c * H), centre)) > 0.0)
                .count() as f64
                / mesh.triangles.len() as f64;
            assert!(outward >= MIN_OUTWARD_FRACTION, "outward fraction {outward}");
            let truth = 4.0 / 3.0 * std::f64::consts::PI * R * R * R;
            let vol = volume(&mesh);
            assert!((vol - truth).abs() <= volume_tol, "volume {vol} vs {truth} (tol {volume_tol})");
            let min_area = mesh.triangles.iter().map(|t| area(&mesh, t)).fold(f64::INFINITY, f64::min);
            eprintln!(
                "sphere {centre:?}: V {} F {} max vertex error {err:.3e} (bound {vertex_tol:.3e}) volume {vol:.5} vs \
                 {truth:.5} ({:+.3}%, bound {:.2}%) outward {outward} min area {min_area:.2e}",
                topo.vertices,
                topo.faces,
                100.0 * (vol - truth) / truth,
                100.0 * volume_tol / truth
            );
        }
    }

    /// Exact SDF of a box of half extents `half` centred at the origin of `q`'s frame.
    fn box_sdf(q: [f64; 3], half: [f64; 3]) -> f64 {
        let d = [0, 1, 2].map(|k| q[k].abs() - half[k]);
        let outside = d.map(|c| c.max(0.0));
        dot3(outside, outside).sqrt() + d[0].max(d[1]).max(d[2]).min(0.0)
    }

    /// The second largest of `|q_k| - half_k`: far below 0 means q is well inside one face's
    /// lateral extent, where the box SDF is linear.
    fn lateral(q: [f64; 3], half: [f64; 3]) -> f64 {
        let mut d = [0, 1, 2].map(|k| q[k].abs() - half[k]);
        d.sort_by(f64::total_cmp);
        d[1]
    }

    #[test]
    fn boxes_are_closed_with_exact_faces() {
        use nalgebra::{Rotation3, Vector3};
        let half = [0.55, 0.42, 0.48];
        let centre = [0.97, 0.98, 0.95];
        // The box SDF is 1-Lipschitz, so the chord over an edge crossing the surface has slope
        // <= 1 too: |f(vertex)| <= 2 * min(distance to either end) <= h.
        let vertex_tol = H + GRID_ROUNDING * H;
        // Where the vertex is more than 3h inside a face's lateral extent, every point of its
        // edge (length h) is in that face's linear piece: the vertex is exact up to rounding.
        let flat_margin = 3.0 * H;
        let flat_tol = 4.0 * GRID_ROUNDING * H;
        // Vertices are exact beyond h of a box edge and move inward by at most h within it, so
        // in cross-section the mesh departs from the box only inside the 2h x 2h square at each
        // edge, cutting it at worst along its diagonal: at most 2 h^2 per unit of edge length
        // (the corners add O(h^3)).
        let edge_length = 4.0 * 2.0 * (half[0] + half[1] + half[2]);
        let volume_tol = edge_length * 2.0 * H * H;
        let truth = 8.0 * half[0] * half[1] * half[2];
        let dims = [32, 32, 32];
        for (name, rotation) in
            [("axis-aligned", Rotation3::identity()), ("rotated", Rotation3::from_euler_angles(0.3, -0.5, 0.7))]
        {
            let box_frame = |p: [f64; 3]| {
                let q = rotation.inverse() * Vector3::from(sub3(p, centre));
                [q.x, q.y, q.z]
            };
            let f = |p: [f64; 3]| box_sdf(box_frame(p), half);
            let values = sample(dims, f);
            let mesh = mc(&values, dims, 0.0, None);
            let topo = closed(&mesh);
            assert_eq!(topo.euler(), 2, "{name} box Euler characteristic");
            assert_eq!(topo.vertices, edge_crossings(&values, dims, 0.0));
            let err = max_vertex_error(&mesh, f);
            assert!(err <= vertex_tol, "{name}: max vertex error {err} > {vertex_tol}");
            let flat: Vec<f64> = mesh
                .vertices
                .iter()
                .filter(|v| lateral(box_frame(world(v)), half) < -flat_margin)
                .map(|v| f(world(v)).abs())
                .collect();
            let flat_err = flat.iter().copied().fold(0.0, f64::max);
            assert!(flat.len() > mesh.vertices.len() / 4, "{name}: few face vertices");
            assert!(flat_err <= flat_tol, "{name}: face vertex error {flat_err} > {flat_tol}");
            let vol = volume(&mesh);
            assert!((vol - truth).abs() <= volume_tol, "{name}: volume {vol} vs {truth} (tol {volume_tol})");
            eprintln!(
                "{name} box: V {} F {} max vertex error {err:.3e} (bound {vertex_tol:.3e}), on faces {flat_err:.2e} \
                 ({} vertices), volume {vol:.5} vs {truth:.5} ({:+.3}%, bound {:.2}%)",
                topo.vertices,
                topo.faces,
                flat.len(),
                100.0 * (vol - truth) / truth,
                100.0 * volume_tol / truth
            );
        }
    }

    #[test]
    fn torus_has_genus_one() {
        const RING: f64 = 0.6;
        const TUBE: f64 = 0.22;
        let centre = [0.97, 0.96, 0.41];
        let f = |p: [f64; 3]| {
            let q = sub3(p, centre);
            let ring = (q[0] * q[0] + q[1] * q[1]).sqrt() - RING;
            (ring * ring + q[2] * q[2]).sqrt() - TUBE
        };
        // Second derivatives of the torus SDF: 1 / (distance to the core circle) across the tube,
        // at most 1 / (distance to the axis) along the ring; both bounded on crossing edges.
        let vertex_tol = interpolation_bound(f64::max(1.0 / (TUBE - H), 1.0 / (RING - TUBE - H)));
        let dims = [32, 32, 14];
        let values = sample(dims, f);
        let mesh = mc(&values, dims, 0.0, None);
        let topo = closed(&mesh);
        assert_eq!(topo.euler(), 0, "torus Euler characteristic");
        assert_eq!(topo.vertices, edge_crossings(&values, dims, 0.0));
        let err = max_vertex_error(&mesh, f);
        assert!(err <= vertex_tol, "max vertex error {err} > {vertex_tol}");
        let truth = 2.0 * std::f64::consts::PI.powi(2) * RING * TUBE * TUBE;
        eprintln!(
            "torus: V {} F {} max vertex error {err:.3e} (bound {vertex_tol:.3e}) volume {:.5} vs {truth:.5}",
            topo.vertices,
            topo.faces,
            volume(&mesh)
        );
    }

    /// Ambiguous cell faces of a grid, split by the decision (outside corners joined or not).
    fn ambiguous_face_counts(values: &[f32], dims: [usize; 3], iso: f32) -> [usize; 2] {
        let mut counts = [0, 0];
        for z in 0..dims[2] {
            for y in 0..dims[1] {
                for x in 0..dims[0] {
                    for (b, c) in [(0, 1), (0, 2), (1, 2)] {
                        let at = |u: usize, w: usize| {
                            let mut p = [x, y, z];
                            p[b] += u;
                            p[c] += w;
                            (p[b] < dims[b] && p[c] < dims[c])
                                .then(|| f64::from(values[sample_index(dims, p)]) - f64::from(iso))
                        };
                        let (Some(a), Some(bb), Some(cc), Some(d)) = (at(0, 0), at(1, 0), at(1, 1), at(0, 1)) else {
                            continue;
                        };
                        if (a < 0.0) == (cc < 0.0) && (bb < 0.0) == (d < 0.0) && (a < 0.0) != (bb < 0.0) {
                            let (outside, inside) = if a < 0.0 { (bb * d, a * cc) } else { (a * cc, bb * d) };
                            counts[usize::from(outside >= inside)] += 1;
                        }
                    }
                }
            }
        }
        counts
    }

    #[test]
    fn nearby_spheres_with_ambiguous_faces_stay_manifold() {
        const R: f64 = 0.3;
        let dims = [36, 36, 24];
        let (mut seen, mut centres, mut shapes) = ([0, 0], 0, HashMap::new());
        // Centres along a face diagonal, so that near the contact point diagonal corners of
        // cell faces fall in different spheres.
        let dir = [std::f64::consts::FRAC_1_SQRT_2, std::f64::consts::FRAC_1_SQRT_2, 0.0];
        for gap in [-0.03, -0.01, 0.0, 0.004, 0.01, 0.02, 0.04, 0.07, 2.0 * H, 0.2] {
            for (dx, dz) in [(0.0, 0.0), (0.011, 0.023), (0.031, -0.017), (0.017, 0.031)] {
                let a = [0.62 + dx, 0.63, 0.71 + dz];
                let b = [0, 1, 2].map(|k| a[k] + (2.0 * R + gap) * dir[k]);
                let (fa, fb) = (sphere_sdf(a, R), sphere_sdf(b, R));
                let values = sample(dims, |p| fa(p).min(fb(p)));
                let counts = ambiguous_face_counts(&values, dims, 0.0);
                seen = [seen[0] + counts[0], seen[1] + counts[1]];
                let mesh = mc(&values, dims, 0.0, None);
                let topo = closed(&mesh);
                centres += topo.vertices - edge_crossings(&values, dims, 0.0);
                // Overlapping balls are one sphere; balls at least 2h apart never share a cell
                // (its diagonal is sqrt(3) h), so they are two spheres; in between the samples
                // do not resolve the contact and any closed surface (necks, handles) is valid.
                if gap <= -0.01 {
                    assert_eq!(topo.euler(), 2, "gap {gap}");
                } else if gap >= 2.0 * H {
                    assert_eq!(topo.euler(), 4, "gap {gap}");
                }
                *shapes.entry((gap.to_string(), topo.euler())).or_insert(0) += 1;
            }
        }
        assert!(seen[0] > 0 && seen[1] > 0, "both face decisions should occur: {seen:?}");
        eprintln!(
            "nearby spheres: ambiguous faces separating / joining the outside corners {seen:?}, \
             meshes by (gap, Euler characteristic) {shapes:?}, centre vertices {centres}"
        );
    }

    /// Grid edges with a crossing (both ends valid).
    fn edge_crossings(values: &[f32], dims: [usize; 3], iso: f32) -> usize {
        let mut n = 0;
        for z in 0..dims[2] {
            for y in 0..dims[1] {
                for x in 0..dims[0] {
                    let v = values[sample_index(dims, [x, y, z])];
                    for (axis, ok) in [(0, x + 1 < dims[0]), (1, y + 1 < dims[1]), (2, z + 1 < dims[2])] {
                        if ok {
                            let mut p = [x, y, z];
                            p[axis] += 1;
                            let w = values[sample_index(dims, p)];
                            n += usize::from(v.is_finite() && w.is_finite() && (v < iso) != (w < iso));
                        }
                    }
                }
            }
        }
        n
    }

    fn random_grid(rng: &mut Rng, dims: [usize; 3], nan_fraction: f64) -> Vec<f32> {
        (0..dims.iter().product::<usize>())
            .map(|_| if rng.uniform() < nan_fraction { f32::NAN } else { (2.0 * rng.uniform() - 1.0) as f32 })
            .collect()
    }

    #[test]
    fn random_values_are_watertight_inside_and_never_degenerate() {
        // Zero area only comes from a vertex on a sample exactly at the level, which uniform
        // random f32 values (never 0 here) do not produce; anything below this is degenerate.
        const DEGENERATE_AREA: f64 = 1e-12;
        let dims = [9, 9, 9];
        let mut rng = Rng(7);
        let mut min_area = f64::INFINITY;
        let (mut triangles, mut boundary) = (0, 0);
        for case in 0..64 {
            let values = random_grid(&mut rng, dims, 0.0);
            assert!(values.iter().all(|&v| v != 0.0));
            let iso = if case % 4 == 3 { 0.3 } else { 0.0 };
            let mesh = mc(&values, dims, iso, None);
            let topo = topology(&mesh, boundary_rule(&values, dims, None));
            triangles += topo.faces;
            boundary += topo.boundary_edges;
            for t in &mesh.triangles {
                let a = area(&mesh, t);
                assert!(a > DEGENERATE_AREA, "case {case}: triangle {t:?} has area {a}");
                min_area = min_area.min(a);
            }
        }
        eprintln!("random 9^3 x 64: {triangles} triangles, {boundary} boundary edges, min area {min_area:.3e}");
    }

    #[test]
    fn random_values_with_unknowns_and_skip_bound() {
        let dims = [9, 8, 7];
        let mut rng = Rng(11);
        for case in 0..32 {
            let mut values = random_grid(&mut rng, dims, 0.1);
            if case % 2 == 1 {
                values.iter_mut().step_by(13).for_each(|v| *v = f32::INFINITY);
                values.iter_mut().step_by(17).for_each(|v| *v *= 4.0);
            }
            let skip = (case % 3 == 0).then_some(1.5);
            let mesh = mc(&values, dims, 0.0, skip);
            topology(&mesh, boundary_rule(&values, dims, skip));
        }
    }

    #[test]
    fn values_exactly_at_the_level_are_outside() {
        // One cell: a corner at the level with every other corner outside: nothing.
        let mut cell = [1.0f32; 8];
        cell[0] = 0.0;
        assert!(mc(&cell, [2, 2, 2], 0.0, None).triangles.is_empty());
        // ... with every other corner inside: one triangle, collapsed onto that corner.
        let mut cell = [-1.0f32; 8];
        cell[0] = 0.0;
        let mesh = mc(&cell, [2, 2, 2], 0.0, None);
        assert_eq!(mesh.triangles.len(), 1);
        assert!(mesh.vertices.iter().all(|v| *v == [0.0, 0.0, 0.0]), "{:?}", mesh.vertices);
        // A sample at the level inside a block of inside samples: a closed octahedron of six
        // coincident vertices (degenerate, but combinatorially a sphere).
        let mut block = vec![-1.0f32; 27];
        block[13] = 0.0;
        let mesh = mc(&block, [3, 3, 3], 0.0, None);
        let topo = closed(&mesh);
        assert_eq!((topo.vertices, topo.faces, topo.euler()), (6, 8, 2));
        assert!(mesh.vertices.iter().all(|v| *v == [1.0, 1.0, 1.0]));
        // The plane z = 2 sampled exactly: the surface is that plane, made of full-size,
        // upward-facing triangles (value grows with z).
        let dims = [5, 4, 6];
        let values: Vec<f32> = (0..120).map(|i| (i / 20) as f32 - 2.0).collect();
        let mesh = mc(&values, dims, 0.0, None);
        assert!(mesh.vertices.iter().all(|v| v[2] == 2.0));
        let total: f64 = mesh.triangles.iter().map(|t| area(&mesh, t)).sum();
        assert_eq!(total, 12.0);
        assert!(mesh.triangles.iter().all(|t| normal(&mesh, t)[2] > 0.0 && area(&mesh, t) > 0.0));
    }

    #[test]
    fn degenerate_triangles_only_at_samples_exactly_at_the_level() {
        let dims = [9, 9, 9];
        let mut rng = Rng(3);
        let mut degenerate = 0;
        for _ in 0..32 {
            // Values in {-1, 0, 1}: a third of the samples exactly at the level.
            let values: Vec<f32> = (0..729).map(|_| (rng.next_u64() % 3) as f32 - 1.0).collect();
            let mesh = mc(&values, dims, 0.0, None);
            topology(&mesh, boundary_rule(&values, dims, None));
            let at_level = |v: &[f32; 3]| {
                v.iter().all(|c| c.fract() == 0.0) && values[sample_index(dims, v.map(|c| c as usize))] == 0.0
            };
            for t in &mesh.triangles {
                if area(&mesh, t) == 0.0 {
                    degenerate += 1;
                    assert!(
                        t.iter().any(|&i| at_level(&mesh.vertices[i as usize])),
                        "zero-area triangle {t:?} without a vertex on a sample at the level"
                    );
                }
            }
        }
        assert!(degenerate > 0);
    }

    /// The cell whose interior holds triangle `t` (its centroid is inside the cell: the three
    /// crossings are never all on one face).
    fn cell_of(mesh: &TriMesh, t: &[u32; 3]) -> [i64; 3] {
        centroid(mesh, t).map(|c| c.floor() as i64)
    }

    fn position_triples(mesh: &TriMesh) -> HashSet<[[u32; 3]; 3]> {
        mesh.triangles.iter().map(|t| t.map(|i| mesh.vertices[i as usize].map(f32::to_bits))).collect()
    }

    #[test]
    fn unknown_samples_remove_only_their_cells() {
        let dims = [32, 32, 32];
        let values = sample(dims, sphere_sdf([0.9712, 0.9533, 0.9871], 0.37));
        let full = mc(&values, dims, 0.0, None);
        // A sample next to the surface, and the 8 cells that have it as a corner.
        let hole = [21, 15, 16];
        let s = sample_index(dims, hole);
        assert!(values[s].abs() < 0.5 * H as f32, "pick a sample near the surface: {}", values[s]);
        let touching = |c: [i64; 3]| (0..3).all(|k| c[k] == hole[k] as i64 || c[k] == hole[k] as i64 - 1);
        let expected: HashSet<_> = {
            let kept = TriMesh {
                vertices: full.vertices.clone(),
                triangles: full.triangles.iter().copied().filter(|t| !touching(cell_of(&full, t))).collect(),
            };
            position_triples(&kept)
        };
        assert!(expected.len() < full.triangles.len(), "the hole should remove triangles");
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let mut masked = values.clone();
            masked[s] = bad;
            let mesh = mc(&masked, dims, 0.0, None);
            assert_eq!(position_triples(&mesh), expected, "{bad}: other cells changed");
            let topo = topology(&mesh, boundary_rule(&masked, dims, None));
            assert!(topo.boundary_edges > 0);
        }
        // Everything unknown: nothing.
        assert!(mc(&vec![f32::NAN; 32 * 32 * 32], dims, 0.0, None).triangles.is_empty());
    }

    #[test]
    fn skip_bound_drops_cells_with_any_corner_beyond_it() {
        let cube = |corner0: f32, rest: f32| {
            let mut v = [rest; 8];
            v[0] = corner0;
            v
        };
        let tris = |v: &[f32; 8], skip| mc(v, [2, 2, 2], 0.0, skip).triangles.len();
        // A sign change between two large values: skipped.
        assert_eq!(tris(&cube(5.0, -4.0), Some(3.0)), 0);
        assert_eq!(tris(&cube(5.0, -4.0), None), 1);
        // One corner beyond the bound, the rest near the surface: skipped too (any corner; the
        // "all corners" reading would keep this spurious crossing).
        assert_eq!(tris(&cube(5.0, -0.5), Some(3.0)), 0);
        assert_eq!(tris(&cube(5.0, -0.5), None), 1);
        // Exactly at the bound counts as beyond it (|v| >= bound).
        assert_eq!(tris(&cube(3.0, -0.5), Some(3.0)), 0);
        assert_eq!(tris(&cube(2.999, -0.5), Some(3.0)), 1);
        // On a grid the bound is exactly a per-sample mask.
        let dims = [24, 20, 22];
        let f = sphere_sdf([0.71, 0.62, 0.66], 0.45);
        let values = sample(dims, |p| f(p) / 0.05);
        let bound = 3.0;
        let masked: Vec<f32> = values.iter().map(|&v| if v.abs() >= bound { f32::NAN } else { v }).collect();
        assert!(masked.iter().any(|v| v.is_nan()));
        let skipped = mc(&values, dims, 0.0, Some(bound));
        assert_eq!(skipped, mc(&masked, dims, 0.0, None));
        // The SDF (in units of a 0.05 truncation, spacing 1/16 = 1.25 truncations) has
        // surface cells with corners below 3, so the sphere survives whole.
        assert_eq!(closed(&skipped).euler(), 2);
        assert_eq!(skipped, mc(&values, dims, 0.0, None));
        // A bound below the surface cells' corner values cuts holes.
        let tight = mc(&values, dims, 0.0, Some(0.7));
        assert!(tight.triangles.len() < skipped.triangles.len());
        topology(&tight, boundary_rule(&values, dims, Some(0.7)));
    }

    #[test]
    fn merged_slabs_equal_the_whole_grid() {
        let mut rng = Rng(5);
        let dims = [9, 7, 10];
        for case in 0..8 {
            let values = random_grid(&mut rng, dims, if case % 2 == 0 { 0.0 } else { 0.15 });
            let whole = mc(&values, dims, 0.0, None);
            for cuts in [vec![0, 9], vec![0, 4, 9], vec![0, 1, 2, 5, 8, 9], vec![0, 3, 3, 6, 9]] {
                let slabs: Vec<MeshSlab> = cuts
                    .windows(2)
                    .map(|w| marching_cubes_slab(&values, dims, 0.0, None, w[0]..w[1]).unwrap())
                    .collect();
                assert_eq!(merge_slabs(&slabs).unwrap(), whole, "cuts {cuts:?}");
            }
            // A sub-range merges to the mesh of its cells only.
            let part: Vec<MeshSlab> =
                [2..5, 5..7].into_iter().map(|r| marching_cubes_slab(&values, dims, 0.0, None, r).unwrap()).collect();
            let merged = merge_slabs(&part).unwrap();
            let one = marching_cubes_slab(&values, dims, 0.0, None, 2..7).unwrap();
            assert_eq!(&merged, one.mesh());
        }
        let values = sample([32, 32, 32], sphere_sdf([0.9712, 0.9533, 0.9871], 0.37));
        let whole = marching_cubes(&values, [32, 32, 32], 0.0, None).unwrap();
        let slabs: Vec<MeshSlab> = (0..31)
            .step_by(4)
            .map(|z| marching_cubes_slab(&values, [32, 32, 32], 0.0, None, z..(z + 4).min(31)).unwrap())
            .collect();
        assert_eq!(merge_slabs(&slabs).unwrap(), whole);
        assert_eq!(merge_slabs(&[]).unwrap(), TriMesh::default());
    }

    #[test]
    fn bad_inputs_are_errors() {
        let v = vec![0.0f32; 24];
        assert_eq!(
            marching_cubes(&v, [2, 3, 5], 0.0, None),
            Err(MeshError::SizeMismatch { dims: [2, 3, 5], expected: 30, got: 24 })
        );
        assert_eq!(
            marching_cubes(&v, [usize::MAX, 2, 2], 0.0, None),
            Err(MeshError::DimsOverflow { dims: [usize::MAX, 2, 2] })
        );
        assert!(matches!(marching_cubes(&v, [2, 3, 4], f32::NAN, None), Err(MeshError::InvalidIso { .. })));
        assert!(matches!(marching_cubes(&v, [2, 3, 4], f32::INFINITY, None), Err(MeshError::InvalidIso { .. })));
        for bound in [0.0, -1.0, f32::NAN] {
            assert!(matches!(marching_cubes(&v, [2, 3, 4], 0.0, Some(bound)), Err(MeshError::InvalidSkipBound { .. })));
        }
        // An infinite bound skips nothing.
        assert!(marching_cubes(&v, [2, 3, 4], 0.0, Some(f32::INFINITY)).is_ok());
        assert_eq!(
            marching_cubes_slab(&v, [2, 3, 4], 0.0, None, 1..4),
            Err(MeshError::InvalidZRange { start: 1, end: 4, layers: 3 })
        );
        #[allow(clippy::reversed_empty_ranges)]
        let reversed = 2..1;
        assert!(matches!(
            marching_cubes_slab(&v, [2, 3, 4], 0.0, None, reversed),
            Err(MeshError::InvalidZRange { .. })
        ));
        // Too few samples for a cell is not an error: no cells, no mesh.
        assert_eq!(marching_cubes(&v, [1, 24, 1], 0.0, None), Ok(TriMesh::default()));
        assert_eq!(marching_cubes(&[], [0, 0, 0], 0.0, None), Ok(TriMesh::default()));
        // Merging slabs of different grids or with gaps.
        let w = vec![0.0f32; 27];
        let a = marching_cubes_slab(&v, [2, 3, 4], 0.0, None, 0..1).unwrap();
        let b = marching_cubes_slab(&w, [3, 3, 3], 0.0, None, 1..2).unwrap();
        let c = marching_cubes_slab(&v, [2, 3, 4], 0.0, None, 2..3).unwrap();
        assert_eq!(
            merge_slabs(&[a.clone(), b]),
            Err(MeshError::SlabDimsMismatch { index: 1, expected: [2, 3, 4], got: [3, 3, 3] })
        );
        assert_eq!(
            merge_slabs(&[a, c]),
            Err(MeshError::SlabsNotContiguous { index: 1, expected_start: 1, start: 2, end: 3 })
        );
        let msg = MeshError::SizeMismatch { dims: [2, 3, 5], expected: 30, got: 24 }.to_string();
        assert!(msg.contains("[2, 3, 5]") && msg.contains("30") && msg.contains("24"), "{msg}");
    }

    #[test]
    fn every_table_entry_is_a_set_of_oriented_discs() {
        let tables = tables();
        assert_eq!(tables.cases.len(), 256);
        let (mut entries, mut with_centre) = (0, 0);
        for (config, case) in tables.cases.iter().enumerate() {
            let crossed: Vec<usize> = (0..12).filter(|&e| case.edge_mask >> e & 1 == 1).collect();
            let faces = ambiguous_faces(config);
            assert_eq!(usize::from(case.n_ambiguous), faces.len());
            for sub in 0..1usize << faces.len() {
                entries += 1;
                let entry = tables.entries[case.first_entry as usize + sub];
                let start = entry.start as usize;
                let tris = &tables.triangles[start..start + usize::from(entry.len)];
                let cs = entry.centres_start as usize;
                let centres = &tables.centres[cs..cs + usize::from(entry.n_centres)];
                with_centre += usize::from(!centres.is_empty());
                let mut directed = HashSet::new();
                let mut used = 0u16;
                for t in tris {
                    for k in 0..3 {
                        let (a, b) = (usize::from(t[k]), usize::from(t[(k + 1) % 3]));
                        assert!(a < 12 + centres.len(), "config {config}/{sub}: vertex {a}");
                        assert!(directed.insert((a, b)), "config {config}/{sub}: edge {a}->{b} twice");
                        used |= 1 << a;
                    }
                }
                assert_eq!(used & 0xFFF, case.edge_mask, "config {config}/{sub}: crossings unused");
                // Centre vertices only where a loop has no face-free triangulation.
                for &ring in centres {
                    let edges: Vec<usize> = (0..12).filter(|&e| ring >> e & 1 == 1).collect();
                    assert!(edges.len() >= 6, "config {config}/{sub}: centre for a {}-loop", edges.len());
                }
                let share_face =
                    |a: usize, b: usize| a < 12 && b < 12 && edge_faces(a).iter().any(|f| edge_faces(b).contains(f));
                let (mut outgoing, mut incoming) = ([0; 16], [0; 16]);
                for &(a, b) in &directed {
                    if directed.contains(&(b, a)) {
                        assert!(!share_face(a, b), "config {config}/{sub}: interior edge {a}-{b} lies in a face");
                    } else {
                        assert!(share_face(a, b), "config {config}/{sub}: boundary edge {a}->{b} leaves the faces");
                        outgoing[a] += 1;
                        incoming[b] += 1;
                    }
                }
                for &e in &crossed {
                    assert_eq!((outgoing[e], incoming[e]), (1, 1), "config {config}/{sub}: crossing {e}");
                }
                assert_eq!(outgoing[12..], [0; 4]);
                // Orientation, independently of `orient_segment`: with the crossings at edge
                // midpoints, the patches and the inside part R of the cell's faces bound the
                // inside region, so the patches' area vector (normals towards the outside) is
                // minus the sum over faces of (outward face normal) * area(R on that face).
                let mut patch = [0.0; 3];
                let vertex = |i: u8| {
                    let i = usize::from(i);
                    if i < 12 {
                        return edge_midpoint(i);
                    }
                    let ring = centres[i - 12];
                    let edges: Vec<[f64; 3]> = (0..12).filter(|&e| ring >> e & 1 == 1).map(edge_midpoint).collect();
                    [0, 1, 2].map(|k| edges.iter().map(|p| p[k]).sum::<f64>() / edges.len() as f64)
                };
                for t in tris {
                    let [a, b, c] = t.map(vertex);
                    let n = cross3(sub3(b, a), sub3(c, a));
                    patch = [0, 1, 2].map(|k| patch[k] + n[k] / 2.0);
                }
                let mut expected = [0.0; 3];
                for f in 0..6 {
                    let inside = face_corners(f).iter().filter(|&&c| is_inside(config, c)).count();
                    let r_area = match (faces.iter().position(|&(g, _)| g == f), inside) {
                        // Ambiguous: two corners cut off, 1/8 each, on the side not joined.
                        (Some(j), _) => {
                            if sub >> j & 1 == 1 {
                                0.25
                            } else {
                                0.75
                            }
                        }
                        (None, k) => [0.0, 0.125, 0.5, 0.875, 1.0][k],
                    };
                    expected[f / 2] -= if f & 1 == 1 { r_area } else { -r_area };
                }
                for k in 0..3 {
                    assert!(
                        (patch[k] - expected[k]).abs() < 1e-12,
                        "config {config}/{sub}: area vector {patch:?} vs {expected:?}"
                    );
                }
            }
        }
        eprintln!("{entries} table entries for 256 configurations, {with_centre} with a centre vertex");
    }

    #[test]
    fn single_corner_triangle_faces_away_from_it() {
        // Corner 0 inside: the normal points away from it, towards (1, 1, 1).
        let mut v = [1.0f32; 8];
        v[0] = -1.0;
        let mesh = mc(&v, [2, 2, 2], 0.0, None);
        assert_eq!(mesh.triangles.len(), 1);
        let n = normal(&mesh, &mesh.triangles[0]);
        assert!(n.iter().all(|&c| c > 0.0), "{n:?}");
        // Complement: corner 0 outside, the normal points towards it.
        let mesh = mc(&v.map(|x| -x), [2, 2, 2], 0.0, None);
        let n = normal(&mesh, &mesh.triangles[0]);
        assert!(n.iter().all(|&c| c < 0.0), "{n:?}");
    }
}
