//! SE(3): rigid motions, with exp/log, adjoint and Jacobians (tangent order `[rho; phi]`).

use crate::so3::{hat, So3};
use crate::{Mat3, Mat4, Mat6, Quat, Vec3, Vec6};

/// A rigid motion `p -> R p + t`.
///
/// Name instances by the frames they map between: `world_from_cam.transform_point(&point_in_cam)`
/// gives `point_in_world`.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Se3 {
    /// Rotation part.
    pub rotation: So3,
    /// Translation part (the image of the origin).
    pub translation: Vec3,
}

fn split(xi: &Vec6) -> (Vec3, Vec3) {
    (Vec3::new(xi[0], xi[1], xi[2]), Vec3::new(xi[3], xi[4], xi[5]))
}

fn join(rho: &Vec3, phi: &Vec3) -> Vec6 {
    Vec6::new(rho.x, rho.y, rho.z, phi.x, phi.y, phi.z)
}

fn set_block(m: &mut Mat6, row: usize, col: usize, b: &Mat3) {
    m.fixed_view_mut::<3, 3>(row, col).copy_from(b);
}

impl Se3 {
    /// The identity motion.
    pub fn identity() -> Self {
        Self::default()
    }

    /// From rotation and translation.
    pub fn new(rotation: So3, translation: Vec3) -> Self {
        Self { rotation, translation }
    }

    /// From a translation and quaternion components as in TUM files (`tx ty tz qx qy qz qw`).
    /// `None` if the quaternion has zero norm or any value is not finite.
    pub fn from_tum(t: [f64; 3], q_xyzw: [f64; 4]) -> Option<Self> {
        if t.iter().any(|v| !v.is_finite()) {
            return None;
        }
        let r = So3::from_xyzw(q_xyzw[0], q_xyzw[1], q_xyzw[2], q_xyzw[3])?;
        Some(Self::new(r, Vec3::new(t[0], t[1], t[2])))
    }

    /// `[tx, ty, tz, qx, qy, qz, qw]` as in TUM files (with `qw >= 0`).
    pub fn to_tum(&self) -> [f64; 7] {
        let q = self.rotation.to_xyzw();
        let t = self.translation;
        [t.x, t.y, t.z, q[0], q[1], q[2], q[3]]
    }

    /// From a homogeneous 4x4 matrix (the rotation block is orthonormalised).
    pub fn from_matrix(m: &Mat4) -> Self {
        let r: Mat3 = m.fixed_view::<3, 3>(0, 0).into();
        Self::new(So3::from_matrix(&r), Vec3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]))
    }

    /// The homogeneous 4x4 matrix.
    pub fn matrix(&self) -> Mat4 {
        let mut m = Mat4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.rotation.matrix());
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }

    /// The rotation as a quaternion.
    pub fn quaternion(&self) -> &Quat {
        self.rotation.quaternion()
    }

    /// Applies the motion to a point.
    pub fn transform_point(&self, p: &Vec3) -> Vec3 {
        self.rotation.rotate(p) + self.translation
    }

    /// Applies the rotation only (for directions).
    pub fn transform_vector(&self, v: &Vec3) -> Vec3 {
        self.rotation.rotate(v)
    }

    /// The inverse motion (`b_from_a` from `a_from_b`).
    pub fn inverse(&self) -> Self {
        let r_inv = self.rotation.inverse();
        Self::new(r_inv, -r_inv.rotate(&self.translation))
    }

    /// Exponential map of `xi = [rho; phi]`.
    pub fn exp(xi: &Vec6) -> Self {
        let (rho, phi) = split(xi);
        Self::new(So3::exp(&phi), So3::left_jacobian(&phi) * rho)
    }

    /// Logarithm map, the inverse of [`Se3::exp`] for rotation angles below pi.
    pub fn log(&self) -> Vec6 {
        let phi = self.rotation.log();
        let rho = So3::left_jacobian_inverse(&phi) * self.translation;
        join(&rho, &phi)
    }

    /// Adjoint: `self * exp(xi) * self^-1 == exp(Ad * xi)`.
    pub fn adjoint(&self) -> Mat6 {
        let r = self.rotation.matrix();
        let mut m = Mat6::zeros();
        set_block(&mut m, 0, 0, &r);
        set_block(&mut m, 0, 3, &(hat(&self.translation) * r));
        set_block(&mut m, 3, 3, &r);
        m
    }

    /// Left Jacobian: `exp(xi + d) ~= exp(J_l(xi) d) * exp(xi)`.
    pub fn left_jacobian(xi: &Vec6) -> Mat6 {
        let (rho, phi) = split(xi);
        let jl = So3::left_jacobian(&phi);
        let mut m = Mat6::zeros();
        set_block(&mut m, 0, 0, &jl);
        set_block(&mut m, 0, 3, &q_block(&rho, &phi));
        set_block(&mut m, 3, 3, &jl);
        m
    }

    /// Right Jacobian `J_r(xi) = J_l(-xi)`: `exp(xi + d) ~= exp(xi) * exp(J_r(xi) d)`.
    pub fn right_jacobian(xi: &Vec6) -> Mat6 {
        Self::left_jacobian(&-xi)
    }

    /// Inverse of the left Jacobian (closed form via its block structure).
    pub fn left_jacobian_inverse(xi: &Vec6) -> Mat6 {
        let (rho, phi) = split(xi);
        let jl_inv = So3::left_jacobian_inverse(&phi);
        let q = q_block(&rho, &phi);
        let mut m = Mat6::zeros();
        set_block(&mut m, 0, 0, &jl_inv);
        set_block(&mut m, 0, 3, &(-jl_inv * q * jl_inv));
        set_block(&mut m, 3, 3, &jl_inv);
        m
    }

    /// Inverse of the right Jacobian.
    pub fn right_jacobian_inverse(xi: &Vec6) -> Mat6 {
        Self::left_jacobian_inverse(&-xi)
    }

    /// Translation distance and rotation angle (rad) between two motions.
    pub fn distance_to(&self, other: &Se3) -> (f64, f64) {
        let d = self.inverse() * *other;
        (d.translation.norm(), d.rotation.angle())
    }
}

/// The coupling block `Q(rho, phi)` of the SE(3) left Jacobian (Barfoot, eq. 7.86).
fn q_block(rho: &Vec3, phi: &Vec3) -> Mat3 {
    let theta2 = phi.norm_squared();
    let theta = theta2.sqrt();
    let (c1, c2) = if theta < 1e-2 {
        (1.0 / 6.0 - theta2 / 120.0 + theta2 * theta2 / 5040.0, 1.0 / 24.0 - theta2 / 720.0 + theta2 * theta2 / 40320.0)
    } else {
        let (s, c) = theta.sin_cos();
        ((theta - s) / (theta2 * theta), (theta2 + 2.0 * c - 2.0) / (2.0 * theta2 * theta2))
    };
    // The third coefficient cancels badly (numerator ~ theta^5 / 60); use the series longer.
    let c3 = if theta < 0.1 {
        1.0 / 120.0 - theta2 / 2520.0 + theta2 * theta2 / 120960.0
    } else {
        let (s, c) = theta.sin_cos();
        (2.0 * theta - 3.0 * s + theta * c) / (2.0 * theta2 * theta2 * theta)
    };
    let p = hat(phi);
    let r = hat(rho);
    let pr = p * r;
    let rp = r * p;
    let prp = pr * p;
    r * 0.5 + (pr + rp + prp) * c1 + (p * pr + rp * p - prp * 3.0) * c2 + (prp * p + p * prp) * c3
}

impl std::ops::Mul for Se3 {
    type Output = Se3;
    /// Composition: `(a_from_b * b_from_c)` is `a_from_c`.
    fn mul(self, rhs: Se3) -> Se3 {
        Se3::new(self.rotation * rhs.rotation, self.rotation.rotate(&rhs.translation) + self.translation)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Round trips in f64 hold to this.
    const ROUND_TRIP_TOL: f64 = 1e-12;
    /// Central differences with step 1e-6 on O(1) maps: error ~1e-9.
    const NUMERIC_TOL: f64 = 1e-7;

    fn samples() -> Vec<Vec6> {
        vec![
            Vec6::zeros(),
            Vec6::new(1.0, 2.0, 3.0, 0.0, 0.0, 0.0),
            Vec6::new(0.1, -0.2, 0.3, 1e-9, 2e-9, -1e-9),
            Vec6::new(0.1, -0.2, 0.3, 1e-5, 2e-5, -1e-5),
            Vec6::new(0.5, -0.2, 0.3, 0.004, -0.002, 0.003),
            Vec6::new(-0.5, 0.8, 0.1, 0.05, 0.07, -0.02),
            Vec6::new(1.5, 0.2, -0.7, 0.3, -0.6, 0.9),
            Vec6::new(0.3, 0.2, -0.7, -2.0, 0.5, 1.0),
        ]
    }

    #[test]
    fn exp_log_round_trip() {
        for xi in samples() {
            let back = Se3::exp(&xi).log();
            assert!((back - xi).norm() < ROUND_TRIP_TOL, "{xi:?} -> {back:?}");
        }
    }

    #[test]
    fn near_pi_round_trip_of_the_motion() {
        let axis = Vec3::new(0.3, 0.4, -0.2).normalize();
        for eps in [1e-3, 1e-7] {
            let phi = axis * (std::f64::consts::PI - eps);
            let xi = Vec6::new(0.2, -0.1, 0.4, phi.x, phi.y, phi.z);
            let t = Se3::exp(&xi);
            let t2 = Se3::exp(&t.log());
            assert!((t.matrix() - t2.matrix()).norm() < 1e-9, "eps {eps}");
        }
    }

    #[test]
    fn exp_matches_matrix_exponential() {
        for xi in samples() {
            let mut m = Mat4::zeros();
            m.fixed_view_mut::<3, 3>(0, 0).copy_from(&hat(&Vec3::new(xi[3], xi[4], xi[5])));
            m[(0, 3)] = xi[0];
            m[(1, 3)] = xi[1];
            m[(2, 3)] = xi[2];
            // Taylor series of the matrix exponential (converges fast for these norms).
            let mut sum = Mat4::identity();
            let mut term = Mat4::identity();
            for k in 1..40 {
                term = term * m / k as f64;
                sum += term;
            }
            assert!((Se3::exp(&xi).matrix() - sum).norm() < 1e-11);
        }
    }

    #[test]
    fn group_laws() {
        let s = samples();
        let (a, b, c) = (Se3::exp(&s[5]), Se3::exp(&s[6]), Se3::exp(&s[7]));
        assert!((((a * b) * c).matrix() - (a * (b * c)).matrix()).norm() < ROUND_TRIP_TOL);
        assert!(((a * a.inverse()).matrix() - Mat4::identity()).norm() < ROUND_TRIP_TOL);
        assert!(((a.inverse() * a).matrix() - Mat4::identity()).norm() < ROUND_TRIP_TOL);
        assert!(((a * b).matrix() - a.matrix() * b.matrix()).norm() < ROUND_TRIP_TOL);
        let p = Vec3::new(0.3, -1.0, 2.0);
        assert!(((a * b).transform_point(&p) - a.transform_point(&b.transform_point(&p))).norm() < ROUND_TRIP_TOL);
        let back = Se3::from_matrix(&a.matrix());
        assert!((back.matrix() - a.matrix()).norm() < ROUND_TRIP_TOL);
        let tum = a.to_tum();
        let from_tum = Se3::from_tum([tum[0], tum[1], tum[2]], [tum[3], tum[4], tum[5], tum[6]]).unwrap();
        assert!((from_tum.matrix() - a.matrix()).norm() < ROUND_TRIP_TOL);
        assert!(Se3::from_tum([f64::NAN, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]).is_none());
    }

    #[test]
    fn adjoint_conjugates_exp() {
        let s = samples();
        let t = Se3::exp(&s[6]);
        for xi in &s {
            let lhs = t * Se3::exp(xi) * t.inverse();
            let rhs = Se3::exp(&(t.adjoint() * xi));
            assert!((lhs.matrix() - rhs.matrix()).norm() < 1e-10);
        }
    }

    #[test]
    fn jacobians_against_central_differences() {
        let h = 1e-6;
        for xi in samples() {
            let t = Se3::exp(&xi);
            let t_inv = t.inverse();
            let jl = Se3::left_jacobian(&xi);
            let jr = Se3::right_jacobian(&xi);
            for i in 0..6 {
                let mut d = Vec6::zeros();
                d[i] = h;
                let (tp, tm) = (Se3::exp(&(xi + d)), Se3::exp(&(xi - d)));
                let left = ((tp * t_inv).log() - (tm * t_inv).log()) / (2.0 * h);
                let right = ((t_inv * tp).log() - (t_inv * tm).log()) / (2.0 * h);
                assert!(
                    (jl.column(i) - left).norm() < NUMERIC_TOL,
                    "J_l col {i} at {xi:?}: {} vs {left}",
                    jl.column(i)
                );
                assert!((jr.column(i) - right).norm() < NUMERIC_TOL, "J_r col {i} at {xi:?}");
            }
            assert!((Se3::left_jacobian_inverse(&xi) * jl - Mat6::identity()).norm() < 1e-10);
            assert!((Se3::right_jacobian_inverse(&xi) * jr - Mat6::identity()).norm() < 1e-10);
        }
    }
}
