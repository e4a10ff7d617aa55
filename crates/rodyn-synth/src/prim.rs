//! Analytic primitives and their ray intersections.
//!
//! Every primitive returns the nearest hit with `t > T_MIN` along `origin + t * dir` (`dir` need
//! not be unit length), the outward unit normal, and the hit point in the primitive's local frame
//! (for solid textures that move with the object).

use crate::texture::Material;
use rodyn_geom::{Mat3, Vec3};

/// Hits closer than this (in ray parameter units) are ignored (self-intersection guard).
pub const T_MIN: f64 = 1e-6;

/// A ray `origin + t * dir`.
#[derive(Clone, Copy, Debug)]
pub struct Ray {
    /// Start point, world frame.
    pub origin: Vec3,
    /// Direction, world frame (any length; for camera rays `t` is then the depth along z).
    pub dir: Vec3,
}

/// A surface hit.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    /// Ray parameter.
    pub t: f64,
    /// Outward unit normal, world frame.
    pub normal: Vec3,
    /// Hit point in the primitive's local frame.
    pub local: Vec3,
    /// Surface material.
    pub material: Material,
}

/// An axis-aligned bounding box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    /// Smallest corner.
    pub min: Vec3,
    /// Largest corner.
    pub max: Vec3,
}

impl Aabb {
    /// The empty box (identity of [`Aabb::union`]).
    pub fn empty() -> Self {
        Self { min: Vec3::repeat(f64::INFINITY), max: Vec3::repeat(f64::NEG_INFINITY) }
    }

    /// The smallest box holding both.
    pub fn union(&self, o: &Aabb) -> Aabb {
        Aabb { min: self.min.inf(&o.min), max: self.max.sup(&o.max) }
    }

    /// Entry parameter of the ray into the box if it enters before `t_max`, else `None`.
    #[inline]
    pub fn enter(&self, ray: &Ray, inv_dir: &Vec3, t_max: f64) -> Option<f64> {
        let (mut t0, mut t1) = (0.0f64, t_max);
        for k in 0..3 {
            let a = (self.min[k] - ray.origin[k]) * inv_dir[k];
            let b = (self.max[k] - ray.origin[k]) * inv_dir[k];
            let (a, b) = if a < b { (a, b) } else { (b, a) };
            t0 = t0.max(a);
            t1 = t1.min(b);
        }
        (t0 <= t1).then_some(t0)
    }
}

/// A shape with its placement.
#[derive(Clone, Debug)]
pub enum Shape {
    /// An axis-aligned box (the common case of furniture; intersected without rotations).
    AxisBox {
        /// Smallest corner, world frame.
        min: Vec3,
        /// Largest corner, world frame.
        max: Vec3,
    },
    /// An oriented box: `world = rotation * local + centre`, `|local_k| <= half_k`.
    Cuboid {
        /// Centre, world frame.
        centre: Vec3,
        /// Rotation local -> world.
        rotation: Mat3,
        /// Half extents, metres.
        half: Vec3,
    },
    /// An ellipsoid: `|local / radii| = 1`.
    Ellipsoid {
        /// Centre, world frame.
        centre: Vec3,
        /// Rotation local -> world.
        rotation: Mat3,
        /// Semi-axes, metres.
        radii: Vec3,
    },
    /// The set of points within `radius` of the segment `a`-`b` (limbs, strings).
    Capsule {
        /// Segment start, world frame.
        a: Vec3,
        /// Segment end, world frame.
        b: Vec3,
        /// Radius, metres.
        radius: f64,
    },
}

/// A shape with a material.
#[derive(Clone, Debug)]
pub struct Prim {
    /// Geometry.
    pub shape: Shape,
    /// Surface material.
    pub material: Material,
}

impl Prim {
    /// An axis-aligned box from its two corners.
    pub fn aabb_box(min: [f64; 3], max: [f64; 3], material: Material) -> Self {
        Self { shape: Shape::AxisBox { min: Vec3::from(min), max: Vec3::from(max) }, material }
    }

    /// A box of half extents `half` centred at `centre`, turned by `yaw` radians about world z.
    pub fn yawed_box(centre: [f64; 3], half: [f64; 3], yaw: f64, material: Material) -> Self {
        Self {
            shape: Shape::Cuboid { centre: Vec3::from(centre), rotation: rot_z(yaw), half: Vec3::from(half) },
            material,
        }
    }

    /// The primitive moved by the rigid motion `b_from_a` (its placement is in frame a).
    pub fn transformed(&self, b_from_a: &rodyn_geom::Se3) -> Self {
        let r = b_from_a.rotation.matrix();
        let shape = match &self.shape {
            Shape::AxisBox { min, max } => Shape::Cuboid {
                centre: b_from_a.transform_point(&((min + max) / 2.0)),
                rotation: r,
                half: (max - min) / 2.0,
            },
            Shape::Cuboid { centre, rotation, half } => {
                Shape::Cuboid { centre: b_from_a.transform_point(centre), rotation: r * rotation, half: *half }
            }
            Shape::Ellipsoid { centre, rotation, radii } => {
                Shape::Ellipsoid { centre: b_from_a.transform_point(centre), rotation: r * rotation, radii: *radii }
            }
            Shape::Capsule { a, b, radius } => {
                Shape::Capsule { a: b_from_a.transform_point(a), b: b_from_a.transform_point(b), radius: *radius }
            }
        };
        Self { shape, material: self.material }
    }

    /// World-frame bounds.
    pub fn bounds(&self) -> Aabb {
        match &self.shape {
            Shape::AxisBox { min, max } => Aabb { min: *min, max: *max },
            Shape::Cuboid { centre, rotation, half } => {
                let ext = rotation.abs() * half;
                Aabb { min: centre - ext, max: centre + ext }
            }
            Shape::Ellipsoid { centre, rotation, radii } => {
                let ext = rotation.abs() * radii;
                Aabb { min: centre - ext, max: centre + ext }
            }
            Shape::Capsule { a, b, radius } => {
                let r = Vec3::repeat(*radius);
                Aabb { min: a.inf(b) - r, max: a.sup(b) + r }
            }
        }
    }

    /// Centre, rotation and half extents of a box shape.
    pub fn as_box(&self) -> Option<(Vec3, Mat3, Vec3)> {
        match &self.shape {
            Shape::AxisBox { min, max } => Some(((min + max) / 2.0, Mat3::identity(), (max - min) / 2.0)),
            Shape::Cuboid { centre, rotation, half } => Some((*centre, *rotation, *half)),
            _ => None,
        }
    }

    /// Nearest hit with `T_MIN < t < t_max`; `inv_dir` is `1 / ray.dir` per component.
    pub fn intersect(&self, ray: &Ray, inv_dir: &Vec3, t_max: f64) -> Option<Hit> {
        let material = self.material;
        match &self.shape {
            Shape::AxisBox { min, max } => {
                let (t, axis, inside) = slab(&ray.origin, &ray.dir, inv_dir, min, max, t_max)?;
                let local = ray.origin + ray.dir * t - (min + max) / 2.0;
                Some(Hit { t, normal: face_normal(&local, axis, inside), local, material })
            }
            Shape::Cuboid { centre, rotation, half } => {
                let o = rotation.tr_mul(&(ray.origin - centre));
                let d = rotation.tr_mul(&ray.dir);
                let (t, axis, inside) = slab(&o, &d, &d.map(|v| 1.0 / v), &-half, half, t_max)?;
                let local = o + d * t;
                Some(Hit { t, normal: rotation * face_normal(&local, axis, inside), local, material })
            }
            Shape::Ellipsoid { centre, rotation, radii } => {
                let o = rotation.tr_mul(&(ray.origin - centre)).component_div(radii);
                let d = rotation.tr_mul(&ray.dir).component_div(radii);
                let (a, b, c) = (d.dot(&d), o.dot(&d), o.dot(&o) - 1.0);
                let disc = b * b - a * c;
                if disc < 0.0 {
                    return None;
                }
                let s = disc.sqrt();
                let t = if (-b - s) / a > T_MIN { (-b - s) / a } else { (-b + s) / a };
                if !(t > T_MIN && t < t_max) {
                    return None;
                }
                let unit = o + d * t;
                let n_local = unit.component_div(radii).normalize();
                Some(Hit { t, normal: rotation * n_local, local: unit.component_mul(radii), material })
            }
            Shape::Capsule { a, b, radius } => {
                capsule(ray, a, b, *radius, t_max).map(|(t, normal, local)| Hit { t, normal, local, material })
            }
        }
    }
}

/// Slab test of the ray `o + t d` (`inv = 1 / d` per component) against the box `[lo, hi]`:
/// the nearest hit with `T_MIN < t < t_max`, the axis of the face hit, and whether the ray
/// starts inside the box (then the hit is the exit face: rooms seen from within).
fn slab(o: &Vec3, d: &Vec3, inv: &Vec3, lo: &Vec3, hi: &Vec3, t_max: f64) -> Option<(f64, usize, bool)> {
    let (mut t0, mut t1, mut axis0, mut axis1) = (f64::NEG_INFINITY, f64::INFINITY, 0, 0);
    for k in 0..3 {
        if d[k].abs() < 1e-300 {
            // Parallel to this axis's faces: inside the slab or no hit.
            if o[k] < lo[k] || o[k] > hi[k] {
                return None;
            }
            continue;
        }
        let (a, b) = ((lo[k] - o[k]) * inv[k], (hi[k] - o[k]) * inv[k]);
        let (a, b) = if a < b { (a, b) } else { (b, a) };
        if a > t0 {
            (t0, axis0) = (a, k);
        }
        if b < t1 {
            (t1, axis1) = (b, k);
        }
    }
    if t0 > t1 {
        return None;
    }
    let (t, axis, inside) = if t0 > T_MIN { (t0, axis0, false) } else { (t1, axis1, true) };
    (t > T_MIN && t < t_max).then_some((t, axis, inside))
}

/// Unit normal (box frame) of the face along `axis` at box-centred point `local`: outward, or
/// inward when seen from inside.
fn face_normal(local: &Vec3, axis: usize, inside: bool) -> Vec3 {
    let mut n = Vec3::zeros();
    n[axis] = if inside { -local[axis].signum() } else { local[axis].signum() };
    n
}

/// Rotation by `yaw` about the world z axis.
pub fn rot_z(yaw: f64) -> Mat3 {
    let (s, c) = yaw.sin_cos();
    Mat3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

/// Ray-capsule intersection (from outside). Local coordinates: (distance along the axis from
/// `a`, angle around it times the radius, 0), so textures wrap around limbs.
fn capsule(ray: &Ray, a: &Vec3, b: &Vec3, r: f64, t_max: f64) -> Option<(f64, Vec3, Vec3)> {
    let ba = b - a;
    let oa = ray.origin - a;
    let (baba, bard, baoa) = (ba.dot(&ba), ba.dot(&ray.dir), ba.dot(&oa));
    let (rdoa, oaoa, rdrd) = (ray.dir.dot(&oa), oa.dot(&oa), ray.dir.dot(&ray.dir));
    let qa = baba * rdrd - bard * bard;
    let qb = baba * rdoa - baoa * bard;
    let qc = baba * oaoa - baoa * baoa - r * r * baba;
    let mut best: Option<f64> = None;
    if qa.abs() > 1e-300 {
        let h = qb * qb - qa * qc;
        if h >= 0.0 {
            let t = (-qb - h.sqrt()) / qa;
            let y = baoa + t * bard;
            if y > 0.0 && y < baba && t > T_MIN {
                best = Some(t);
            }
        }
    }
    // End caps (spheres at a and b).
    for c in [a, b] {
        let oc = ray.origin - c;
        let (qb, qc) = (ray.dir.dot(&oc), oc.dot(&oc) - r * r);
        let h = qb * qb - rdrd * qc;
        if h >= 0.0 {
            let t = (-qb - h.sqrt()) / rdrd;
            if t > T_MIN && best.is_none_or(|b| t < b) {
                best = Some(t);
            }
        }
    }
    let t = best.filter(|&t| t < t_max)?;
    let p = ray.origin + ray.dir * t;
    let s = ((p - a).dot(&ba) / baba).clamp(0.0, 1.0);
    let axis_point = a + ba * s;
    let normal = (p - axis_point).normalize();
    // A frame around the axis for the wrap-around coordinate.
    let axis = ba / baba.sqrt();
    let helper = if axis.x.abs() < 0.9 { Vec3::x() } else { Vec3::y() };
    let e1 = axis.cross(&helper).normalize();
    let e2 = axis.cross(&e1);
    let angle = normal.dot(&e2).atan2(normal.dot(&e1));
    Some((t, normal, Vec3::new(s * baba.sqrt(), angle * r, 0.0)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ray(o: [f64; 3], d: [f64; 3]) -> Ray {
        Ray { origin: Vec3::from(o), dir: Vec3::from(d) }
    }

    #[test]
    fn box_from_outside_and_inside() {
        let b = Prim::yawed_box([0.0, 0.0, 0.0], [1.0, 2.0, 3.0], 0.3, Material::Cardboard);
        let inv = |r: &Ray| r.dir.map(|d| 1.0 / d);
        let r = ray([0.0, 0.0, 10.0], [0.0, 0.0, -2.0]);
        let h = b.intersect(&r, &inv(&r), 1e9).unwrap();
        assert!((h.t - 3.5).abs() < 1e-12 && (h.normal - Vec3::z()).norm() < 1e-12);
        let r = ray([0.0, 0.0, 0.0], [0.0, 0.0, 1.0]);
        let h = b.intersect(&r, &inv(&r), 1e9).unwrap();
        assert!((h.t - 3.0).abs() < 1e-12 && (h.normal + Vec3::z()).norm() < 1e-12, "inside: inward normal");
        let r = ray([5.0, 5.0, 10.0], [0.0, 0.0, -1.0]);
        assert!(b.intersect(&r, &inv(&r), 1e9).is_none());
        let r = ray([0.0, 0.0, 10.0], [0.0, 0.0, -1.0]);
        assert!(b.intersect(&r, &inv(&r), 6.0).is_none(), "t_max respected");
        // The axis-aligned fast path agrees with the general box.
        let a = Prim::aabb_box([-1.0, -2.0, -3.0], [1.0, 2.0, 3.0], Material::Cardboard);
        let g = Prim::yawed_box([0.0, 0.0, 0.0], [1.0, 2.0, 3.0], 0.0, Material::Cardboard);
        for i in 0..200 {
            let o = [(i % 7) as f64 - 3.0, (i % 11) as f64 * 0.5 - 2.5, 5.0];
            let r = ray(o, [0.1 * ((i % 5) as f64 - 2.0), 0.07 * ((i % 3) as f64 - 1.0), -1.0]);
            let (ha, hg) = (a.intersect(&r, &inv(&r), 1e9), g.intersect(&r, &inv(&r), 1e9));
            assert_eq!(ha.is_some(), hg.is_some());
            if let (Some(ha), Some(hg)) = (ha, hg) {
                assert!((ha.t - hg.t).abs() < 1e-12 && (ha.normal - hg.normal).norm() < 1e-12);
            }
        }
    }

    #[test]
    fn hits_lie_on_the_surfaces() {
        let prims = [
            Prim {
                shape: Shape::Ellipsoid {
                    centre: Vec3::new(0.1, 0.2, 3.0),
                    rotation: rot_z(0.7),
                    radii: Vec3::new(0.3, 0.5, 0.2),
                },
                material: Material::Skin(0),
            },
            Prim {
                shape: Shape::Capsule { a: Vec3::new(-0.3, 0.0, 3.0), b: Vec3::new(0.4, 0.3, 3.5), radius: 0.1 },
                material: Material::Skin(0),
            },
        ];
        let sdf = |p: &Prim, x: &Vec3| match &p.shape {
            Shape::Ellipsoid { centre, rotation, radii } => {
                rotation.tr_mul(&(x - centre)).component_div(radii).norm() - 1.0
            }
            Shape::Capsule { a, b, radius } => {
                let s = ((x - a).dot(&(b - a)) / (b - a).norm_squared()).clamp(0.0, 1.0);
                (x - (a + (b - a) * s)).norm() - radius
            }
            Shape::Cuboid { .. } | Shape::AxisBox { .. } => unreachable!(),
        };
        let mut hits = 0;
        for i in 0..400 {
            let (u, v) = ((i % 20) as f64 / 19.0 - 0.5, (i / 20) as f64 / 19.0 - 0.5);
            let r = ray([0.0, 0.0, 0.0], [u, v, 1.0]);
            for p in &prims {
                if let Some(h) = p.intersect(&r, &r.dir.map(|d| 1.0 / d), 1e9) {
                    hits += 1;
                    let x = r.origin + r.dir * h.t;
                    assert!(sdf(p, &x).abs() < 1e-9, "hit off the surface by {}", sdf(p, &x));
                    let eps = 1e-6;
                    assert!(
                        sdf(p, &(x + h.normal * eps)) > 0.0 && sdf(p, &(x - h.normal * eps)) < 0.0,
                        "normal points out"
                    );
                    // Nothing nearer: march the ray up to the hit and check we stay outside.
                    for k in 1..50 {
                        assert!(sdf(p, &(r.origin + r.dir * (h.t * k as f64 / 50.0 - 1e-9))) > -1e-9);
                    }
                }
            }
        }
        assert!(hits > 20, "only {hits} hits");
    }
}
