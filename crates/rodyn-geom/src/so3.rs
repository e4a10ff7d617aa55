//! SO(3): rotations, with exp/log and Jacobians.

use crate::{Mat3, Quat, Vec3};
use nalgebra::Quaternion;

/// Below this rotation angle (rad) closed forms switch to Taylor series.
const SMALL_ANGLE: f64 = 1e-4;

/// Skew-symmetric matrix of `v`: `hat(v) * w == v.cross(&w)`.
pub fn hat(v: &Vec3) -> Mat3 {
    Mat3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Inverse of [`hat`] (reads the skew part of `m`).
pub fn vee(m: &Mat3) -> Vec3 {
    Vec3::new(m[(2, 1)], m[(0, 2)], m[(1, 0)])
}

/// A rotation in 3D, stored as a unit quaternion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct So3 {
    q: Quat,
}

impl Default for So3 {
    fn default() -> Self {
        Self::identity()
    }
}

impl So3 {
    /// The identity rotation.
    pub fn identity() -> Self {
        Self { q: Quat::identity() }
    }

    /// From a unit quaternion.
    pub fn from_quaternion(q: Quat) -> Self {
        Self { q }
    }

    /// From quaternion components (normalised here); `None` if the norm is zero or not finite.
    pub fn from_xyzw(x: f64, y: f64, z: f64, w: f64) -> Option<Self> {
        let n = (x * x + y * y + z * z + w * w).sqrt();
        if !n.is_finite() || n < 1e-12 {
            return None;
        }
        // Already unit to rounding: keep the values as given, so that written quaternions read
        // back bit-identical.
        let n = if (n - 1.0).abs() <= 4.0 * f64::EPSILON { 1.0 } else { n };
        Some(Self { q: Quat::new_unchecked(Quaternion::new(w / n, x / n, y / n, z / n)) })
    }

    /// The quaternion's stored components `[x, y, z, w]`, as they are (for saving state that
    /// must read back bit-identical; [`So3::to_xyzw`] flips the sign to `w >= 0`).
    pub fn to_raw(&self) -> [f64; 4] {
        let c = self.q.quaternion().coords;
        [c[0], c[1], c[2], c[3]]
    }

    /// From [`So3::to_raw`]'s components, unchanged (they must be a unit quaternion).
    pub fn from_raw(c: [f64; 4]) -> Self {
        Self { q: Quat::new_unchecked(Quaternion::new(c[3], c[0], c[1], c[2])) }
    }

    /// From a rotation matrix; the nearest rotation is used if `m` is not exactly orthonormal.
    pub fn from_matrix(m: &Mat3) -> Self {
        let rot = nalgebra::Rotation3::from_matrix_eps(m, 1e-15, 100, nalgebra::Rotation3::identity());
        Self { q: Quat::from_rotation_matrix(&rot) }
    }

    /// The unit quaternion.
    pub fn quaternion(&self) -> &Quat {
        &self.q
    }

    /// Quaternion components `[x, y, z, w]` with `w >= 0`.
    pub fn to_xyzw(&self) -> [f64; 4] {
        let c = self.q.as_ref().coords;
        let s = if c.w < 0.0 { -1.0 } else { 1.0 };
        [s * c.x, s * c.y, s * c.z, s * c.w]
    }

    /// The rotation matrix.
    pub fn matrix(&self) -> Mat3 {
        self.q.to_rotation_matrix().into_inner()
    }

    /// Exponential map: rotation of angle `|phi|` about `phi / |phi|`.
    pub fn exp(phi: &Vec3) -> Self {
        let theta2 = phi.norm_squared();
        let theta = theta2.sqrt();
        let (w, s) = if theta < SMALL_ANGLE {
            // cos(t/2), sin(t/2)/t by series.
            (1.0 - theta2 / 8.0, 0.5 - theta2 / 48.0)
        } else {
            ((0.5 * theta).cos(), (0.5 * theta).sin() / theta)
        };
        Self { q: Quat::new_normalize(Quaternion::new(w, s * phi.x, s * phi.y, s * phi.z)) }
    }

    /// Logarithm map, angle in `[0, pi]`; stable near 0 and near pi.
    pub fn log(&self) -> Vec3 {
        let c = self.q.as_ref().coords;
        let (mut w, mut v) = (c.w, Vec3::new(c.x, c.y, c.z));
        if w < 0.0 {
            w = -w;
            v = -v;
        }
        let n = v.norm();
        if n < 1e-10 {
            // theta = 2 atan(n / w) ~ 2 n / w (1 - n^2 / (3 w^2)).
            return v * (2.0 / w) * (1.0 - n * n / (3.0 * w * w));
        }
        let theta = 2.0 * n.atan2(w);
        v * (theta / n)
    }

    /// Inverse rotation.
    pub fn inverse(&self) -> Self {
        Self { q: self.q.inverse() }
    }

    /// Rotates a vector.
    pub fn rotate(&self, v: &Vec3) -> Vec3 {
        self.q * v
    }

    /// Rotation angle in radians, in `[0, pi]`.
    pub fn angle(&self) -> f64 {
        self.log().norm()
    }

    /// Left Jacobian `J_l(phi)`: `exp(phi + d) ~= exp(J_l d) exp(phi)`.
    pub fn left_jacobian(phi: &Vec3) -> Mat3 {
        let theta2 = phi.norm_squared();
        let theta = theta2.sqrt();
        let k = hat(phi);
        let (a, b) = if theta < 1e-2 {
            (0.5 - theta2 / 24.0 + theta2 * theta2 / 720.0, 1.0 / 6.0 - theta2 / 120.0 + theta2 * theta2 / 5040.0)
        } else {
            ((1.0 - theta.cos()) / theta2, (theta - theta.sin()) / (theta2 * theta))
        };
        Mat3::identity() + k * a + k * k * b
    }

    /// Right Jacobian `J_r(phi) = J_l(-phi)`: `exp(phi + d) ~= exp(phi) exp(J_r d)`.
    pub fn right_jacobian(phi: &Vec3) -> Mat3 {
        Self::left_jacobian(&-phi)
    }

    /// Inverse of the left Jacobian.
    pub fn left_jacobian_inverse(phi: &Vec3) -> Mat3 {
        let theta2 = phi.norm_squared();
        let theta = theta2.sqrt();
        let k = hat(phi);
        let c = if theta < 1e-2 {
            1.0 / 12.0 + theta2 / 720.0 + theta2 * theta2 / 30240.0
        } else {
            1.0 / theta2 - (1.0 + theta.cos()) / (2.0 * theta * theta.sin())
        };
        Mat3::identity() - k * 0.5 + k * k * c
    }

    /// Inverse of the right Jacobian.
    pub fn right_jacobian_inverse(phi: &Vec3) -> Mat3 {
        Self::left_jacobian_inverse(&-phi)
    }
}

impl std::ops::Mul for So3 {
    type Output = So3;
    /// Composition, renormalised: the inverse is the conjugate, which is exact only for unit
    /// quaternions, so a norm off by rounding would otherwise compound through chains such as
    /// `a * (a.inverse() * b)` (squaring the error each time).
    fn mul(self, rhs: So3) -> So3 {
        So3 { q: Quat::new_normalize(self.q.into_inner() * rhs.q.into_inner()) }
    }
}

impl std::ops::Mul<Vec3> for So3 {
    type Output = Vec3;
    fn mul(self, rhs: Vec3) -> Vec3 {
        self.q * rhs
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_chains_of_compositions_stay_unit() {
        // The SLAM loop's pattern: a pose relative to an anchor, recombined, every frame.
        let step = So3::exp(&Vec3::new(0.013, -0.021, 0.007));
        let mut anchor = So3::exp(&Vec3::new(0.4, -1.2, 2.5));
        let mut pose = anchor;
        for k in 0..100_000 {
            pose = step * pose;
            let rel = anchor.inverse() * pose;
            pose = anchor * rel;
            if k % 5 == 0 {
                anchor = pose;
            }
        }
        let n = pose.quaternion().as_ref().coords.norm();
        assert!((n - 1.0).abs() < 1e-14, "quaternion norm {n}");
    }

    /// Round trips in f64 hold to this (a few ulps of the inputs' scale).
    const ROUND_TRIP_TOL: f64 = 1e-12;
    /// Central differences with step 1e-6 are accurate to ~1e-9 on these O(1) maps.
    const NUMERIC_TOL: f64 = 1e-7;

    fn samples() -> Vec<Vec3> {
        let mut v = vec![
            Vec3::zeros(),
            Vec3::new(1e-9, -2e-9, 3e-9),
            Vec3::new(1e-5, 2e-5, -1e-5),
            Vec3::new(0.003, -0.004, 0.001),
            Vec3::new(0.3, -0.2, 0.5),
            Vec3::new(-1.0, 2.0, 0.5),
        ];
        // Near pi.
        let axis = Vec3::new(0.2, -0.6, 0.7).normalize();
        v.push(axis * (std::f64::consts::PI - 1e-7));
        v.push(axis * (std::f64::consts::PI - 1e-3));
        v
    }

    #[test]
    fn exp_log_round_trip() {
        for phi in samples() {
            let back = So3::exp(&phi).log();
            assert!((back - phi).norm() < ROUND_TRIP_TOL, "{phi:?} -> {back:?}");
        }
    }

    #[test]
    fn log_exp_round_trip_matrix() {
        for phi in samples() {
            let r = So3::exp(&phi);
            let r2 = So3::exp(&r.log());
            assert!((r.matrix() - r2.matrix()).norm() < ROUND_TRIP_TOL);
        }
    }

    #[test]
    fn exp_matches_rodrigues_matrix() {
        for phi in samples() {
            let m = So3::exp(&phi).matrix();
            let theta = phi.norm();
            let k = hat(&phi);
            let expected = if theta < 1e-8 {
                Mat3::identity() + k
            } else {
                Mat3::identity() + k * (theta.sin() / theta) + k * k * ((1.0 - theta.cos()) / (theta * theta))
            };
            assert!((m - expected).norm() < ROUND_TRIP_TOL);
        }
    }

    #[test]
    fn group_laws() {
        let a = So3::exp(&Vec3::new(0.1, 0.2, 0.3));
        let b = So3::exp(&Vec3::new(-0.5, 0.4, 0.1));
        let c = So3::exp(&Vec3::new(1.0, -0.3, 0.8));
        let ab_c = (a * b) * c;
        let a_bc = a * (b * c);
        assert!((ab_c.matrix() - a_bc.matrix()).norm() < ROUND_TRIP_TOL);
        assert!(((a * a.inverse()).matrix() - Mat3::identity()).norm() < ROUND_TRIP_TOL);
        assert!(((a * So3::identity()).matrix() - a.matrix()).norm() < ROUND_TRIP_TOL);
        assert!(((a * b).matrix() - a.matrix() * b.matrix()).norm() < ROUND_TRIP_TOL);
    }

    #[test]
    fn hat_vee() {
        let v = Vec3::new(1.0, -2.0, 3.0);
        let w = Vec3::new(0.5, 0.1, -0.7);
        assert_eq!(vee(&hat(&v)), v);
        assert!((hat(&v) * w - v.cross(&w)).norm() < 1e-15);
    }

    #[test]
    fn quaternion_and_matrix_conversions() {
        for phi in samples() {
            let r = So3::exp(&phi);
            let [x, y, z, w] = r.to_xyzw();
            let r2 = So3::from_xyzw(x, y, z, w).unwrap();
            assert!((r.matrix() - r2.matrix()).norm() < ROUND_TRIP_TOL);
            let r3 = So3::from_matrix(&r.matrix());
            assert!((r.matrix() - r3.matrix()).norm() < ROUND_TRIP_TOL);
        }
        assert!(So3::from_xyzw(0.0, 0.0, 0.0, 0.0).is_none());
        assert!(So3::from_xyzw(f64::NAN, 0.0, 0.0, 1.0).is_none());
    }

    fn numeric_left_jacobian(phi: &Vec3) -> Mat3 {
        // J_l column i = d/de log(exp(phi + e_i h) exp(phi)^-1) at h = 0.
        let h = 1e-6;
        let r_inv = So3::exp(phi).inverse();
        let mut j = Mat3::zeros();
        for i in 0..3 {
            let mut d = Vec3::zeros();
            d[i] = h;
            let plus = (So3::exp(&(phi + d)) * r_inv).log();
            let minus = (So3::exp(&(phi - d)) * r_inv).log();
            j.set_column(i, &((plus - minus) / (2.0 * h)));
        }
        j
    }

    #[test]
    fn jacobians_against_central_differences() {
        for phi in samples().into_iter().filter(|p| p.norm() < 3.0) {
            let jl = So3::left_jacobian(&phi);
            let num = numeric_left_jacobian(&phi);
            assert!((jl - num).norm() < NUMERIC_TOL, "{phi:?}: {jl} vs {num}");
            // Right Jacobian: exp(phi + d) = exp(phi) exp(J_r d).
            let h = 1e-6;
            let r_inv = So3::exp(&phi).inverse();
            let jr = So3::right_jacobian(&phi);
            for i in 0..3 {
                let mut d = Vec3::zeros();
                d[i] = h;
                let plus = (r_inv * So3::exp(&(phi + d))).log();
                let minus = (r_inv * So3::exp(&(phi - d))).log();
                let col = (plus - minus) / (2.0 * h);
                assert!((jr.column(i) - col).norm() < NUMERIC_TOL);
            }
            assert!((So3::left_jacobian_inverse(&phi) * jl - Mat3::identity()).norm() < 1e-10);
            assert!((So3::right_jacobian_inverse(&phi) * So3::right_jacobian(&phi) - Mat3::identity()).norm() < 1e-10);
        }
    }
}
