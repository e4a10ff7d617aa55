//! Adam with per-group learning rates and epsilons (SPEC section 5).

use rayon::prelude::*;
use std::ops::Range;

/// A parameter group: a range of the flat parameter vector with its own rate and epsilon.
#[derive(Clone, Debug, PartialEq)]
pub struct AdamGroup {
    /// Parameters of the group.
    pub range: Range<usize>,
    /// Learning rate.
    pub lr: f32,
    /// Epsilon (1e-15 for the hash table, as Co-SLAM; 1e-8 otherwise).
    pub eps: f32,
    /// Coupled L2 weight decay: `g + weight_decay * p` enters the moments (torch Adam's
    /// `weight_decay`; the released code: 1e-6 on the decoders, 0 on the table).
    pub weight_decay: f32,
}

/// Adam (Kingma & Ba) with bias correction over a flat f32 parameter vector.
#[derive(Clone, Debug)]
pub struct Adam {
    /// First-moment decay (0.9).
    pub beta1: f32,
    /// Second-moment decay (0.99 in Co-SLAM).
    pub beta2: f32,
    /// Groups.
    pub groups: Vec<AdamGroup>,
    m: Vec<f32>,
    v: Vec<f32>,
    step: i32,
}

impl Adam {
    /// Optimiser state for `n` parameters.
    pub fn new(n: usize, groups: Vec<AdamGroup>, beta1: f32, beta2: f32) -> Self {
        Self { beta1, beta2, groups, m: vec![0.0; n], v: vec![0.0; n], step: 0 }
    }

    /// The map's optimiser (SPEC section 5): the hash table and the decoders of `field` at
    /// learning rate `lr`, epsilon 1e-15 for the table (Co-SLAM) and 1e-8 for the decoders,
    /// weight decay 1e-6 on the decoders (the released code), betas 0.9 / 0.99.
    pub fn for_map(field: &crate::Field, lr: f32) -> Self {
        let groups = vec![
            AdamGroup { range: field.layout().grid.clone(), lr, eps: 1e-15, weight_decay: 0.0 },
            AdamGroup { range: field.layout().decoders(), lr, eps: 1e-8, weight_decay: 1e-6 },
        ];
        Self::new(field.params().len(), groups, 0.9, 0.99)
    }

    /// Steps taken.
    pub fn steps(&self) -> i32 {
        self.step
    }

    /// The moments and the step count (to save the optimiser's state).
    pub fn state(&self) -> (&[f32], &[f32], i32) {
        (&self.m, &self.v, self.step)
    }

    /// Puts back a state of [`Adam::state`] (moments of the optimiser's length; an error
    /// otherwise, nothing changed).
    pub fn set_state(&mut self, m: Vec<f32>, v: Vec<f32>, step: i32) -> Result<(), crate::FieldError> {
        if m.len() != self.m.len() || v.len() != self.v.len() || step < 0 {
            return Err(crate::FieldError::Config {
                field: "adam state",
                message: format!("{} / {} moments and step {step} for {} parameters", m.len(), v.len(), self.m.len()),
            });
        }
        (self.m, self.v, self.step) = (m, v, step);
        Ok(())
    }

    /// One step: `params -= lr * m_hat / (sqrt(v_hat) + eps)` in every group. `params` and
    /// `grad` must have the optimiser's length (an error otherwise, nothing changed).
    pub fn step(&mut self, params: &mut [f32], grad: &[f32]) -> Result<(), crate::FieldError> {
        let n = self.m.len();
        if params.len() != n || grad.len() != n {
            return Err(crate::FieldError::Batch(format!(
                "Adam over {n} parameters got {} parameters and {} gradients",
                params.len(),
                grad.len()
            )));
        }
        if let Some(g) = self.groups.iter().find(|g| g.range.start > g.range.end || g.range.end > n) {
            return Err(crate::FieldError::Batch(format!("Adam group {:?} outside the {n} parameters", g.range)));
        }
        self.step += 1;
        let (b1, b2) = (self.beta1, self.beta2);
        let c1 = 1.0 - b1.powi(self.step);
        let c2 = 1.0 - b2.powi(self.step);
        #[cfg(target_arch = "x86_64")]
        let avx2 = crate::simd::Avx2Fma::detect();
        for g in &self.groups {
            let r = g.range.clone();
            // m_hat / (sqrt(v_hat) + eps) with m_hat = m / c1, v_hat = v / c2: one division
            // per element instead of three.
            let k = Coeffs { b1, b2, lr_c1: g.lr / c1, inv_c2: 1.0 / c2, eps: g.eps, wd: g.weight_decay };
            const CHUNK: usize = 1 << 14;
            params[r.clone()]
                .par_chunks_mut(CHUNK)
                .zip(grad[r.clone()].par_chunks(CHUNK))
                .zip(self.m[r.clone()].par_chunks_mut(CHUNK).zip(self.v[r.clone()].par_chunks_mut(CHUNK)))
                .for_each(|((p, gr), (m, v))| {
                    #[cfg(target_arch = "x86_64")]
                    if let Some(token) = avx2 {
                        // SAFETY: the token proves AVX2 and FMA were detected.
                        unsafe { update_avx2(token, &k, p, gr, m, v) };
                        return;
                    }
                    update(&k, p, gr, m, v);
                });
        }
        Ok(())
    }
}

/// Per-group constants of one step.
struct Coeffs {
    b1: f32,
    b2: f32,
    lr_c1: f32,
    inv_c2: f32,
    eps: f32,
    wd: f32,
}

/// The element-wise update (autovectorised; compiled again with AVX2+FMA below).
#[inline(always)]
fn update(k: &Coeffs, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
    for i in 0..p.len() {
        let g = g[i] + k.wd * p[i];
        m[i] = k.b1 * m[i] + (1.0 - k.b1) * g;
        v[i] = k.b2 * v[i] + (1.0 - k.b2) * g * g;
        p[i] -= k.lr_c1 * m[i] / ((v[i] * k.inv_c2).sqrt() + k.eps);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn update_avx2(_: crate::simd::Avx2Fma, k: &Coeffs, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
    update(k, p, g, m, v);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minimises_a_quadratic_with_group_rates() {
        // f = sum (p_i - 3)^2; group 0 fast, group 1 frozen (lr 0).
        let mut p = vec![0.0f32; 4];
        let mut adam = Adam::new(
            4,
            vec![
                AdamGroup { range: 0..2, lr: 0.1, eps: 1e-8, weight_decay: 0.0 },
                AdamGroup { range: 2..4, lr: 0.0, eps: 1e-8, weight_decay: 0.0 },
            ],
            0.9,
            0.99,
        );
        for _ in 0..500 {
            let g: Vec<f32> = p.iter().map(|x| 2.0 * (x - 3.0)).collect();
            adam.step(&mut p, &g).unwrap();
        }
        assert!((p[0] - 3.0).abs() < 1e-2 && (p[1] - 3.0).abs() < 1e-2, "{p:?}");
        assert_eq!(&p[2..], &[0.0, 0.0]);
        // First step moves by lr exactly (bias-corrected).
        let mut q = vec![1.0f32];
        let mut a = Adam::new(1, vec![AdamGroup { range: 0..1, lr: 0.01, eps: 1e-15, weight_decay: 0.0 }], 0.9, 0.99);
        a.step(&mut q, &[5.0]).unwrap();
        assert!((q[0] - 0.99).abs() < 1e-6);
        // A gradient of the wrong length is an error and changes nothing.
        let e = a.step(&mut q, &[1.0, 2.0]).unwrap_err().to_string();
        assert!(e.contains("2 gradients"), "{e}");
        assert!((q[0] - 0.99).abs() < 1e-6 && a.steps() == 1);
        // Coupled weight decay: with a zero loss gradient the parameter still shrinks, and the
        // first step moves it by lr against its sign.
        let mut r = vec![2.0f32];
        let mut d = Adam::new(1, vec![AdamGroup { range: 0..1, lr: 0.01, eps: 1e-15, weight_decay: 0.1 }], 0.9, 0.99);
        d.step(&mut r, &[0.0]).unwrap();
        assert!((r[0] - 1.99).abs() < 1e-6, "{}", r[0]);
    }
}
