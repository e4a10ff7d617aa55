//! CPU features found at run time, held by the type system.
//!
//! The fast kernels of rodyn-field, rodyn-vision and rodyn-slam have an AVX2+FMA instance
//! compiled with `#[target_feature(enable = "avx2,fma")]`; calling one on a CPU without those
//! features is undefined behaviour. Each such kernel is entered through a function that takes
//! an [`Avx2Fma`] token, and the only way to get one is [`Avx2Fma::detect`], which checks the
//! CPU. Holding a token is therefore the proof its `unsafe` blocks rely on.

/// Proof that this CPU supports AVX2 and FMA: only [`Avx2Fma::detect`] makes one (its field
/// is private), so code entered with it may call `#[target_feature(enable = "avx2,fma")]`
/// functions.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy, Debug)]
pub struct Avx2Fma {
    _proof: (),
}

#[cfg(target_arch = "x86_64")]
impl Avx2Fma {
    /// The token, if the CPU supports both features.
    pub fn detect() -> Option<Self> {
        (std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")).then_some(Self { _proof: () })
    }
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::*;

    #[test]
    fn a_token_exists_only_where_the_cpu_has_both_features() {
        let has = std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma");
        assert_eq!(Avx2Fma::detect().is_some(), has);
    }
}
