//! Camera poses as the optimisers see them, and their Adam.
//!
//! A pose under optimisation is `world_from_cam = [exp(phi) R0, t0 + dt]`: a translation of the
//! camera centre in the world and a rotation increment about that centre (world axes). This is
//! the released code's split of position and rotation (`cur_trans`, `cur_rot` with separate
//! learning rates), with the rotation as an increment on the start instead of the axis-angle of
//! the absolute rotation (whose Jacobian mixes the axes for large rotations, so Adam's
//! per-coordinate steps would depend on where the world frame happens to be).
//!
//! The map engine gives gradients w.r.t. a left perturbation `exp(xi) * world_from_cam`,
//! `xi = [rho; phi]`. With `t` the current centre: `dL/d dt = g_rho`, and rotating by `psi`
//! about the centre is the left perturbation `(t x psi, psi)`, so
//! `dL/d phi = J_l(phi)^T (g_phi + g_rho x t)`.

use rodyn_geom::{Se3, So3, Vec3};

/// A pose being optimised (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseParam {
    start: Se3,
    /// `[dt; phi]`.
    x: [f64; 6],
}

impl PoseParam {
    /// Starts at `world_from_cam`.
    pub fn new(world_from_cam: Se3) -> Self {
        Self { start: world_from_cam, x: [0.0; 6] }
    }

    /// The current pose.
    pub fn pose(&self) -> Se3 {
        let dt = Vec3::new(self.x[0], self.x[1], self.x[2]);
        let phi = Vec3::new(self.x[3], self.x[4], self.x[5]);
        Se3::new(So3::exp(&phi) * self.start.rotation, self.start.translation + dt)
    }

    /// The gradient w.r.t. `[dt; phi]` from the engine's left-perturbation gradient `g` at the
    /// current pose.
    pub fn gradient(&self, g: &[f64; 6]) -> [f64; 6] {
        let t = self.pose().translation;
        let g_rho = Vec3::new(g[0], g[1], g[2]);
        let g_phi = Vec3::new(g[3], g[4], g[5]) + g_rho.cross(&t);
        let phi = Vec3::new(self.x[3], self.x[4], self.x[5]);
        let d_phi = So3::left_jacobian(&phi).transpose() * g_phi;
        [g[0], g[1], g[2], d_phi.x, d_phi.y, d_phi.z]
    }

    /// Parameters `[dt; phi]`.
    pub fn params(&self) -> &[f64; 6] {
        &self.x
    }

    /// Parameters to change (an optimiser step).
    pub fn params_mut(&mut self) -> &mut [f64; 6] {
        &mut self.x
    }
}

/// Adam over one pose's six parameters: translation and rotation with their own rates
/// (torch's Adam: bias-corrected, `eps` 1e-8).
#[derive(Clone, Debug)]
pub struct PoseAdam {
    lr: [f64; 2],
    beta1: f64,
    beta2: f64,
    m: [f64; 6],
    v: [f64; 6],
    step: i32,
}

impl PoseAdam {
    /// A fresh optimiser: `lr_translation` for `dt`, `lr_rotation` for `phi`.
    pub fn new(lr_translation: f64, lr_rotation: f64, beta1: f64, beta2: f64) -> Self {
        Self { lr: [lr_translation, lr_rotation], beta1, beta2, m: [0.0; 6], v: [0.0; 6], step: 0 }
    }

    /// One step on `param` with gradient `g` (w.r.t. its parameters). A non-finite gradient is
    /// refused (returns false, nothing changes).
    pub fn step(&mut self, param: &mut PoseParam, g: &[f64; 6]) -> bool {
        if !g.iter().all(|v| v.is_finite()) {
            return false;
        }
        self.step += 1;
        let c1 = 1.0 - self.beta1.powi(self.step);
        let c2 = 1.0 - self.beta2.powi(self.step);
        let x = param.params_mut();
        for k in 0..6 {
            self.m[k] = self.beta1 * self.m[k] + (1.0 - self.beta1) * g[k];
            self.v[k] = self.beta2 * self.v[k] + (1.0 - self.beta2) * g[k] * g[k];
            let lr = self.lr[k / 3];
            x[k] -= lr * (self.m[k] / c1) / ((self.v[k] / c2).sqrt() + 1e-8);
        }
        true
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use rodyn_geom::Vec6;

    /// A smooth function of the pose: distances of a few world points seen from the camera to
    /// fixed targets in the camera frame.
    fn loss(pose: &Se3) -> f64 {
        let pts = [Vec3::new(1.0, 0.2, 3.0), Vec3::new(-0.5, 1.0, 2.0), Vec3::new(0.3, -0.7, 4.0)];
        let targets = [Vec3::new(0.1, 0.0, 2.0), Vec3::new(-0.2, 0.3, 1.8), Vec3::new(0.0, 0.1, 3.1)];
        let inv = pose.inverse();
        pts.iter().zip(&targets).map(|(p, q)| (inv.transform_point(p) - q).norm_squared()).sum()
    }

    /// The left-perturbation gradient of `loss` by central differences.
    fn left_gradient(pose: &Se3) -> [f64; 6] {
        let h = 1e-6;
        std::array::from_fn(|k| {
            let mut d = Vec6::zeros();
            d[k] = h;
            (loss(&(Se3::exp(&d) * *pose)) - loss(&(Se3::exp(&(-d)) * *pose))) / (2.0 * h)
        })
    }

    #[test]
    fn parameter_gradient_matches_finite_differences() {
        let start = Se3::exp(&Vec6::new(1.5, -2.0, 0.7, 0.4, -1.1, 0.9));
        let mut p = PoseParam::new(start);
        *p.params_mut() = [0.05, -0.02, 0.03, 0.2, -0.1, 0.15];
        let analytic = p.gradient(&left_gradient(&p.pose()));
        let h = 1e-6;
        for (k, &g) in analytic.iter().enumerate() {
            let (mut a, mut b) = (p, p);
            a.params_mut()[k] += h;
            b.params_mut()[k] -= h;
            let numeric = (loss(&a.pose()) - loss(&b.pose())) / (2.0 * h);
            assert!((g - numeric).abs() < 1e-6 * numeric.abs().max(1.0), "{k}: {g} vs {numeric}");
        }
        // Rotation about the centre: phi changes leave the centre where it is.
        let mut q = p;
        q.params_mut()[4] += 0.3;
        assert!((q.pose().translation - p.pose().translation).norm() < 1e-15);
    }

    #[test]
    fn adam_finds_the_minimum() {
        let truth = Se3::exp(&Vec6::new(0.3, -0.2, 0.1, 0.05, 0.1, -0.08));
        let target = |pose: &Se3| (truth.inverse() * *pose).log().norm_squared();
        let mut p = PoseParam::new(Se3::identity());
        let mut adam = PoseAdam::new(0.01, 0.01, 0.9, 0.999);
        for _ in 0..400 {
            let pose = p.pose();
            let h = 1e-6;
            let g: [f64; 6] = std::array::from_fn(|k| {
                let mut d = Vec6::zeros();
                d[k] = h;
                (target(&(Se3::exp(&d) * pose)) - target(&(Se3::exp(&(-d)) * pose))) / (2.0 * h)
            });
            let g = p.gradient(&g);
            assert!(adam.step(&mut p, &g));
        }
        assert!(target(&p.pose()) < 1e-4, "{}", target(&p.pose()));
        assert!(!adam.step(&mut p, &[f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0]));
    }
}
