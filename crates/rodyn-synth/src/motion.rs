//! Hand-held camera trajectories at 30 Hz: a base motion (still, xyz sway, half-sphere,
//! roll/pitch/yaw) around a standing point, looking at a target, plus hand shake.

use rodyn_geom::{Mat3, Se3, So3, Vec3};
use std::f64::consts::TAU;

/// The base motion of a camera path.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CameraMotion {
    /// Held still (hand shake only), as TUM fr3/walking_static.
    Still,
    /// Swaying along x, y and z, as TUM fr3/*_xyz.
    Xyz,
    /// Moving over a half sphere of 0.4 m radius, as TUM fr3/*_halfsphere.
    HalfSphere,
    /// Turning about its roll, pitch and yaw axes, as TUM fr3/*_rpy.
    Rpy,
}

/// A camera path: base motion, scale of its amplitude, and hand-shake phases from a seed.
#[derive(Clone, Debug)]
pub struct CameraPath {
    /// Base motion.
    pub motion: CameraMotion,
    /// Multiplies the base motion's amplitude.
    pub amplitude: f64,
    /// Standing point, world frame, metres.
    pub base: Vec3,
    /// Point looked at, world frame, metres.
    pub target: Vec3,
    /// Phases of the hand-shake sines.
    shake_phase: [f64; 12],
}

fn look_at(pos: &Vec3, target: &Vec3) -> Mat3 {
    let f = (target - pos).normalize();
    let up = Vec3::z();
    let x = f.cross(&up).normalize();
    let y = f.cross(&x);
    Mat3::from_columns(&[x, y, f])
}

impl CameraPath {
    /// A path; `seed` picks the hand-shake phases.
    pub fn new(motion: CameraMotion, amplitude: f64, base: Vec3, target: Vec3, seed: u64) -> Self {
        let mut rng = crate::sensor::SplitMix64::new(seed ^ 0xC0FF_EE00);
        let shake_phase = std::array::from_fn(|_| rng.next_f64() * TAU);
        Self { motion, amplitude, base, target, shake_phase }
    }

    /// Camera-to-world pose at `t_s` seconds.
    pub fn world_from_cam(&self, t_s: f64) -> Se3 {
        let a = self.amplitude;
        let s = |period: f64, phase: f64| (TAU * t_s / period + phase).sin();
        let mut pos = self.base;
        let mut target = self.target;
        let mut rpy = Vec3::zeros();
        match self.motion {
            CameraMotion::Still => {}
            CameraMotion::Xyz => {
                pos += Vec3::new(0.35 * s(7.0, 0.0), 0.25 * s(5.3, 1.0), 0.15 * s(4.1, 2.0)) * a;
                target += Vec3::new(0.2 * s(9.0, 0.5), 0.0, 0.1 * s(6.0, 0.0)) * a;
            }
            CameraMotion::HalfSphere => {
                // Azimuth sweeps +-80 degrees, elevation 0..60 degrees, on a 0.4 m sphere
                // centred 0.4 m in front of the standing point.
                let az = 1.4 * s(12.0, 0.0) * a;
                let el = 0.5 * (1.0 + s(8.0, -1.57)) * 1.05 * a;
                let centre = self.base + (self.target - self.base).normalize() * 0.4;
                pos = centre + Vec3::new(az.sin() * el.cos(), -az.cos() * el.cos(), el.sin()) * 0.4;
            }
            CameraMotion::Rpy => {
                rpy = Vec3::new(0.3 * s(5.0, 0.0), 0.25 * s(6.5, 1.0), 0.35 * s(8.0, 2.0)) * a;
            }
        }
        // Hand shake: millimetres and a few tenths of a degree, at 1.3-4.7 Hz.
        let p = &self.shake_phase;
        let shake_t = Vec3::new(
            s(1.0 / 1.7, p[0]) + 0.5 * s(1.0 / 4.1, p[1]),
            s(1.0 / 2.3, p[2]) + 0.5 * s(1.0 / 3.7, p[3]),
            s(1.0 / 1.3, p[4]) + 0.5 * s(1.0 / 4.7, p[5]),
        ) * 0.002;
        let shake_r = Vec3::new(
            s(1.0 / 1.9, p[6]) + 0.5 * s(1.0 / 3.1, p[7]),
            s(1.0 / 2.1, p[8]) + 0.5 * s(1.0 / 4.3, p[9]),
            s(1.0 / 1.5, p[10]) + 0.5 * s(1.0 / 3.3, p[11]),
        ) * 0.003;
        let r = So3::from_matrix(&look_at(&pos, &target)) * So3::exp(&(rpy + shake_r));
        Se3::new(r, pos + shake_t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_looks_at_the_target_upright() {
        let path = CameraPath::new(CameraMotion::Still, 1.0, Vec3::new(0.0, -1.8, 1.35), Vec3::new(0.0, 1.5, 0.9), 1);
        let pose = path.world_from_cam(0.5);
        let fwd = pose.transform_vector(&Vec3::z());
        let down = pose.transform_vector(&Vec3::y());
        assert!(fwd.dot(&(Vec3::new(0.0, 1.5, 0.9) - pose.translation).normalize()) > 0.999);
        assert!(down.z < -0.98, "camera y points down: {down:?}");
    }

    #[test]
    fn motion_is_smooth_at_30_hz() {
        for m in [CameraMotion::Still, CameraMotion::Xyz, CameraMotion::HalfSphere, CameraMotion::Rpy] {
            let path = CameraPath::new(m, 1.0, Vec3::new(0.0, -1.8, 1.35), Vec3::new(0.0, 1.5, 0.9), 3);
            let mut max_step = (0.0f64, 0.0f64);
            for i in 0..300 {
                let (a, b) = (path.world_from_cam(i as f64 / 30.0), path.world_from_cam((i + 1) as f64 / 30.0));
                let (dt, dr) = a.distance_to(&b);
                max_step = (max_step.0.max(dt), max_step.1.max(dr));
            }
            // Hand-held speeds: under ~1.5 m/s and ~120 deg/s.
            assert!(max_step.0 < 0.05 && max_step.1 < 0.07, "{m:?}: {max_step:?}");
        }
    }
}
