//! Small analytic scenes with exact ray depths, for the fitting test and the benchmark's
//! trained-field workload: a sphere inside a box room, seen by cameras on a loop around it.

use crate::rays::{Ray, RayBatch};
use crate::rng::SplitMix64;
use rodyn_geom::{Mat3, Se3, So3, Vec3};

/// A sphere in a cubic room `[-half, half]^3`.
#[derive(Clone, Debug, PartialEq)]
pub struct SphereInBox {
    /// Half the room's side, metres.
    pub half_m: f64,
    /// Sphere centre, metres.
    pub centre: [f64; 3],
    /// Sphere radius, metres.
    pub radius_m: f64,
}

impl Default for SphereInBox {
    fn default() -> Self {
        Self { half_m: 1.0, centre: [0.1, 0.05, 0.45], radius_m: 0.3 }
    }
}

impl SphereInBox {
    /// Ray parameter to the first surface along `o + t d` and a textured colour there.
    pub fn cast(&self, o: &Vec3, d: &Vec3) -> (f64, [f32; 3]) {
        let mut t = f64::INFINITY;
        for k in 0..3 {
            if d[k].abs() > 1e-12 {
                let tk = if d[k] > 0.0 { (self.half_m - o[k]) / d[k] } else { (-self.half_m - o[k]) / d[k] };
                t = t.min(tk);
            }
        }
        let c = Vec3::from(self.centre);
        let oc = o - c;
        let (a, b, cc) = (d.dot(d), 2.0 * oc.dot(d), oc.dot(&oc) - self.radius_m * self.radius_m);
        let disc = b * b - 4.0 * a * cc;
        let mut on_sphere = false;
        if disc > 0.0 {
            let ts = (-b - disc.sqrt()) / (2.0 * a);
            if ts > 0.0 && ts < t {
                t = ts;
                on_sphere = true;
            }
        }
        let p = o + d * t;
        let tint = if on_sphere { [0.9, 0.3, 0.2] } else { [0.3, 0.6, 0.8] };
        let shade = 0.6 + 0.3 * (p.x * 9.0).sin() * (p.y * 7.0 + p.z * 5.0).cos();
        (t, tint.map(|v| (v * shade) as f32))
    }

    /// `n` camera poses on a loop around the sphere, each looking at it.
    pub fn cameras(&self, n: usize) -> Vec<Se3> {
        (0..n)
            .map(|k| {
                let a = k as f64 * std::f64::consts::TAU / n as f64;
                let pos = Vec3::new(0.5 * a.cos(), 0.2 * (2.0 * a).sin(), -0.5 + 0.2 * a.sin()) * self.half_m;
                let f = (Vec3::from(self.centre) - pos).normalize();
                let x = f.cross(&Vec3::new(0.0, 1.0, 0.0)).normalize();
                let y = f.cross(&x);
                Se3::new(So3::from_matrix(&Mat3::from_columns(&[x, y, f])), pos)
            })
            .collect()
    }

    /// `n` rays spread over the cameras `poses`, with exact depth and colour.
    pub fn rays(&self, n: usize, seed: u64, poses: &[Se3]) -> RayBatch {
        let mut rng = SplitMix64::new(seed, 3);
        let rays = (0..n)
            .map(|i| {
                let pose = i % poses.len();
                let dir_cam = [(rng.uniform() - 0.5) * 1.2, (rng.uniform() - 0.5) * 0.9, 1.0];
                let d = poses[pose].transform_vector(&Vec3::from(dir_cam));
                let (t, rgb) = self.cast(&poses[pose].translation, &d);
                Ray { dir_cam: dir_cam.map(|v| v as f32), pose: pose as u32, rgb, depth_m: t as f32, weight: 1.0 }
            })
            .collect();
        RayBatch { rays, world_from_cam: poses.to_vec() }
    }
}
