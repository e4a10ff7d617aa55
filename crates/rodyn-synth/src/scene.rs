//! Objects (groups of primitives with one label and a bounding box) and ray casting.

use crate::prim::{Aabb, Hit, Prim, Ray};

/// Label of static scene pixels in masks.
pub const STATIC_LABEL: u8 = 0;

/// A rigid or articulated object: its primitives, a bounding box for culling, and its label
/// (`STATIC_LABEL` for the room and furniture; 1, 2, ... for each moving thing).
#[derive(Clone, Debug)]
pub struct Object {
    /// Mask label.
    pub label: u8,
    /// Primitives.
    pub prims: Vec<Prim>,
    /// Union of the primitives' bounds.
    pub bounds: Aabb,
}

impl Object {
    /// An object from its primitives.
    pub fn new(label: u8, prims: Vec<Prim>) -> Self {
        let bounds = prims.iter().fold(Aabb::empty(), |b, p| b.union(&p.bounds()));
        Self { label, prims, bounds }
    }

    /// The object moved by the rigid motion `b_from_a`.
    pub fn transformed(&self, b_from_a: &rodyn_geom::Se3) -> Self {
        Self::new(self.label, self.prims.iter().map(|p| p.transformed(b_from_a)).collect())
    }
}

/// Which objects a cast considers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layer {
    /// Everything.
    All,
    /// The static scene only.
    Static,
    /// Moving objects only.
    Dynamic,
}

/// A ray hit with the label of the object hit.
#[derive(Clone, Copy, Debug)]
pub struct LabelledHit {
    /// The surface hit.
    pub hit: Hit,
    /// Label of the object.
    pub label: u8,
}

/// The static scene plus the moving objects at one instant.
#[derive(Clone, Debug, Default)]
pub struct Scene<'a> {
    /// Static objects (labels 0).
    pub statics: &'a [Object],
    /// Moving objects at the current time.
    pub dynamics: Vec<Object>,
}

impl Scene<'_> {
    /// Nearest hit of `ray` among the objects of `layer`.
    pub fn cast(&self, ray: &Ray, layer: Layer) -> Option<LabelledHit> {
        let inv = ray.dir.map(|d| 1.0 / d);
        let mut best: Option<LabelledHit> = None;
        let mut t_max = f64::INFINITY;
        let groups: [&[Object]; 2] = match layer {
            Layer::All => [self.statics, &self.dynamics],
            Layer::Static => [self.statics, &[]],
            Layer::Dynamic => [&[], &self.dynamics],
        };
        for obj in groups.into_iter().flatten() {
            // A one-primitive object's bounds test would repeat the primitive's own.
            if obj.prims.len() > 1 && obj.bounds.enter(ray, &inv, t_max).is_none() {
                continue;
            }
            for p in &obj.prims {
                if let Some(hit) = p.intersect(ray, &inv, t_max) {
                    t_max = hit.t;
                    best = Some(LabelledHit { hit, label: obj.label });
                }
            }
        }
        best
    }
}
