//! Exact nearest neighbours among 3-D points: a static, balanced k-d tree.
//!
//! Built once by median splits (each node splits its points at the median of the axis along
//! which their bounding box is longest; `select_nth_unstable`, so O(n log n)), leaves of at most
//! [`LEAF_SIZE`] points. A query descends to the leaf holding the query's side of every split,
//! then backtracks into a far side only if the splitting plane is nearer than the best distance
//! so far, so the answer is exact (the plain twin [`nearest_brute_force`] checks it).
//!
//! Why not a crate (measured with kiddo 5.3.3, `default-features = false`, in a scratch project,
//! 200,000 points and queries, one thread, load ~4 on 2 cores):
//! - kiddo gave a wrong nearest neighbour for 1 of 3,000 queries on points sampled on a cube's
//!   faces (brute force agreed with this tree on all), likely because of points sharing a
//!   coordinate on a split axis (its issue tracker, sdd-org/kiddo#40 and #78, discusses such
//!   points overflowing a bucket or going to the wrong side of a split), which axis-aligned
//!   surfaces (the synthetic rooms' ground truth) are full of;
//! - it built in 14 s and brings ten crates the workspace did not have (among them
//!   `generator`, stackful coroutines in assembly); kiddo 6 needs Rust 1.89 (the workspace says
//!   1.87);
//! - this tree was as fast here: build 36-48 ms, queries 134-153 ms (kiddo 36-54 ms, 132-154 ms),
//!   measured before it pruned by the distance to a cell's box (see `search`).

use crate::EvalError;

/// Most points in a leaf: small enough that a leaf scan is cheap, large enough that the tree is
/// shallow (16 is the usual choice; 8 and 32 measured within 10% here).
pub const LEAF_SIZE: usize = 16;

/// A node: a leaf holds `points[start..end]`; a split has its left child at the next index.
#[derive(Clone, Copy, Debug)]
enum Node {
    Leaf { start: u32, end: u32 },
    Split { axis: u8, value: f64, right: u32 },
}

/// The nearest point to a query.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Neighbour {
    /// Index of the point in the slice the tree was built from.
    pub index: usize,
    /// Euclidean distance to it.
    pub distance: f64,
}

/// A k-d tree over 3-D points (see the module docs).
#[derive(Clone, Debug)]
pub struct KdTree {
    /// The points, reordered so that each leaf's are contiguous.
    points: Vec<[f64; 3]>,
    /// `original[i]` is the input index of `points[i]`.
    original: Vec<u32>,
    nodes: Vec<Node>,
    /// Bounding box of the points.
    lo: [f64; 3],
    hi: [f64; 3],
}

impl KdTree {
    /// Builds the tree. `what` names the point set in errors. Fails on an empty set, a
    /// non-finite point, or more than `u32::MAX` points.
    pub fn new(points: &[[f64; 3]], what: &'static str) -> Result<Self, EvalError> {
        if points.is_empty() {
            return Err(EvalError::NoPoints { what });
        }
        check_finite(points, what)?;
        if points.len() > u32::MAX as usize {
            return Err(EvalError::InvalidOption {
                field: "samples",
                message: format!("{} points in {what}, at most {} supported", points.len(), u32::MAX),
            });
        }
        let mut items: Vec<([f64; 3], u32)> = points.iter().enumerate().map(|(i, p)| (*p, i as u32)).collect();
        let mut nodes = Vec::with_capacity(2 * points.len() / LEAF_SIZE + 1);
        build(&mut items, 0, &mut nodes);
        let (points, original): (Vec<[f64; 3]>, Vec<u32>) = items.into_iter().unzip();
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for p in &points {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        Ok(Self { points, original, nodes, lo, hi })
    }

    /// The points in the tree's order (leaf by leaf, so neighbours in space are mostly
    /// neighbours here): queries in this order reuse the cache.
    pub fn points_in_tree_order(&self) -> &[[f64; 3]] {
        &self.points
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True if the tree holds no points (never: [`KdTree::new`] refuses an empty set).
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The nearest point to `query`; `None` if a coordinate of the query is not finite.
    pub fn nearest(&self, query: &[f64; 3]) -> Option<Neighbour> {
        if !query.iter().all(|c| c.is_finite()) {
            return None;
        }
        let mut best = (f64::INFINITY, 0usize);
        // Offsets from the query to the root cell (the points' bounding box), per axis.
        let off = [0, 1, 2].map(|k| (self.lo[k] - query[k]).max(query[k] - self.hi[k]).max(0.0));
        self.search(0, query, &mut best, off[0] * off[0] + off[1] * off[1] + off[2] * off[2], off);
        let index = *self.original.get(best.1)? as usize;
        Some(Neighbour { index, distance: best.0.sqrt() })
    }

    /// Depth-first search below `node`; `best` is (squared distance, position in `points`).
    ///
    /// `off[k]` is the distance along axis k from the query to the node's cell (the box its
    /// ancestors' splits and the points' bounding box cut out) and `rd = |off|^2` the squared
    /// distance to the cell, a lower bound on the distance to any point in it (the incremental
    /// distance of Arya and Mount): the near child's cell keeps the parent's offsets, the far
    /// child's is `|q[axis] - value|` away along `axis`. A cell no nearer than the best so far
    /// is skipped. Comparing the full box distance instead of the splitting plane's alone is
    /// what keeps queries far from every point (an unseen part of a ground truth) fast:
    /// benches/recon.rs `half far` 0.27-0.32 s against 6.2-7.5 s.
    fn search(&self, node: usize, q: &[f64; 3], best: &mut (f64, usize), rd: f64, off: [f64; 3]) {
        match self.nodes[node] {
            Node::Leaf { start, end } => {
                for i in start as usize..end as usize {
                    let d2 = dist2(&self.points[i], q);
                    if d2 < best.0 {
                        *best = (d2, i);
                    }
                }
            }
            Node::Split { axis, value, right } => {
                let a = axis as usize;
                let diff = q[a] - value;
                let (near, far) = if diff < 0.0 { (node + 1, right as usize) } else { (right as usize, node + 1) };
                self.search(near, q, best, rd, off);
                let mut far_off = off;
                far_off[a] = diff.abs();
                let far_rd = rd - off[a] * off[a] + diff * diff;
                if far_rd < best.0 {
                    self.search(far, q, best, far_rd, far_off);
                }
            }
        }
    }
}

/// Squared Euclidean distance.
fn dist2(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    let (dx, dy, dz) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
    dx * dx + dy * dy + dz * dz
}

/// Fails on the first non-finite point.
pub(crate) fn check_finite(points: &[[f64; 3]], what: &'static str) -> Result<(), EvalError> {
    match points.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
        Some(index) => Err(EvalError::NonFinitePoint { what, index, position: points[index] }),
        None => Ok(()),
    }
}

/// Builds the subtree of `items` (whose first element is at `offset` in the final order) and
/// appends its nodes in pre-order. Left children hold coordinates `<= value` along the split
/// axis and right children `>= value`, which is all the pruning in `search` relies on.
fn build(items: &mut [([f64; 3], u32)], offset: usize, nodes: &mut Vec<Node>) {
    if items.len() <= LEAF_SIZE {
        nodes.push(Node::Leaf { start: offset as u32, end: (offset + items.len()) as u32 });
        return;
    }
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for (p, _) in items.iter() {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let axis = (0..3).fold(0, |a, k| if hi[k] - lo[k] > hi[a] - lo[a] { k } else { a });
    let mid = items.len() / 2;
    items.select_nth_unstable_by(mid, |a, b| a.0[axis].total_cmp(&b.0[axis]));
    let value = items[mid].0[axis];
    let me = nodes.len();
    nodes.push(Node::Split { axis: axis as u8, value, right: 0 });
    let (left, right) = items.split_at_mut(mid);
    build(left, offset, nodes);
    let right_index = nodes.len() as u32;
    if let Node::Split { right: r, .. } = &mut nodes[me] {
        *r = right_index;
    }
    build(right, offset + mid, nodes);
}

/// The plain twin of [`KdTree::nearest`]: every point, first smallest distance wins.
pub fn nearest_brute_force(points: &[[f64; 3]], query: &[f64; 3]) -> Option<Neighbour> {
    let mut best: Option<Neighbour> = None;
    for (index, p) in points.iter().enumerate() {
        let distance = dist2(p, query).sqrt();
        if best.is_none_or(|b| distance < b.distance) {
            best = Some(Neighbour { index, distance });
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::SplitMix64;

    fn random_points(n: usize, seed: u64, grid: Option<f64>) -> Vec<[f64; 3]> {
        let mut rng = SplitMix64::new(seed);
        (0..n)
            .map(|_| {
                let mut p = [rng.uniform() * 2.0 - 1.0, rng.uniform() * 0.5, rng.uniform() * 3.0];
                if let Some(g) = grid {
                    p.iter_mut().for_each(|c| *c = (*c / g).round() * g);
                }
                p
            })
            .collect()
    }

    /// Distances must be equal bit for bit (same formula); indices may differ only on ties.
    fn check_against_brute_force(points: &[[f64; 3]], queries: &[[f64; 3]]) {
        let tree = KdTree::new(points, "points").unwrap();
        for q in queries {
            let a = tree.nearest(q).unwrap();
            let b = nearest_brute_force(points, q).unwrap();
            assert_eq!(a.distance, b.distance, "query {q:?}");
            assert_eq!(dist2(&points[a.index], q).sqrt(), a.distance);
        }
    }

    #[test]
    fn equals_brute_force_on_random_clustered_and_degenerate_sets() {
        let queries = random_points(500, 99, None);
        for n in [1, 2, 15, 16, 17, 100, 3000] {
            check_against_brute_force(&random_points(n, n as u64, None), &queries);
        }
        // Many ties: points on a coarse lattice, queries on it too.
        let lattice = random_points(2000, 5, Some(0.25));
        check_against_brute_force(&lattice, &lattice[..300]);
        // All equal, collinear, coplanar.
        check_against_brute_force(&vec![[0.3, -0.2, 1.0]; 100], &queries[..50]);
        let line: Vec<[f64; 3]> = (0..500).map(|i| [i as f64 * 0.01, 0.0, 0.0]).collect();
        check_against_brute_force(&line, &queries);
        let plane: Vec<[f64; 3]> = random_points(800, 7, None).iter().map(|p| [p[0], p[1], 2.0]).collect();
        check_against_brute_force(&plane, &queries);
    }

    #[test]
    fn far_queries_equal_brute_force() {
        // Queries far outside the points' box and beside a dense cluster: the box pruning.
        let points = random_points(3000, 21, None);
        let far: Vec<[f64; 3]> =
            random_points(300, 22, None).iter().map(|p| [p[0] * 40.0, p[1] - 9.0, p[2] + 30.0]).collect();
        check_against_brute_force(&points, &far);
        let mut clustered = points.clone();
        clustered.extend(vec![[0.25, 0.25, 1.5]; 500]);
        check_against_brute_force(&clustered, &far);
    }

    #[test]
    fn rejects_empty_and_non_finite_and_answers_none_for_nan_queries() {
        assert_eq!(KdTree::new(&[], "gt samples").unwrap_err(), EvalError::NoPoints { what: "gt samples" });
        let e = KdTree::new(&[[0.0; 3], [1.0, f64::NAN, 0.0]], "est samples").unwrap_err();
        assert!(matches!(e, EvalError::NonFinitePoint { index: 1, .. }), "{e}");
        let tree = KdTree::new(&[[0.0; 3]], "p").unwrap();
        assert_eq!(tree.nearest(&[f64::NAN, 0.0, 0.0]), None);
        assert_eq!(tree.nearest(&[f64::INFINITY, 0.0, 0.0]), None);
        assert_eq!(tree.nearest(&[3.0, 4.0, 0.0]), Some(Neighbour { index: 0, distance: 5.0 }));
    }
}
