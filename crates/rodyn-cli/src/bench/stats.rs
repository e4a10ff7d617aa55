//! Statistics of a bench: mean, sample standard deviation, median, and Welch's t-test of two
//! variants' seeds (is a difference larger than the seed spread explains?).

/// Summary of one sample (the seeds of one sequence x variant).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Summary {
    pub n: usize,
    pub mean: f64,
    /// Sample standard deviation (n - 1; 0 for one value).
    pub std: f64,
    pub median: f64,
    pub max: f64,
}

/// The summary of the finite values of `v` (`None` if there are none).
pub fn summary(v: &[f64]) -> Option<Summary> {
    let mut v: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let mean = v.iter().sum::<f64>() / n as f64;
    let var = if n > 1 { v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64 } else { 0.0 };
    let median = if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) };
    Some(Summary { n, mean, std: var.sqrt(), median, max: v[n - 1] })
}

/// Welch's unequal-variance t-test of `a` against `b`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Welch {
    pub t: f64,
    pub df: f64,
    /// Two-sided p-value.
    pub p: f64,
}

/// Welch's t-test of two summaries (`None` unless both have at least two values).
pub fn welch(a: &Summary, b: &Summary) -> Option<Welch> {
    if a.n < 2 || b.n < 2 {
        return None;
    }
    let (va, vb) = (a.std * a.std / a.n as f64, b.std * b.std / b.n as f64);
    let diff = a.mean - b.mean;
    if va + vb == 0.0 {
        // No spread at all: any difference is beyond it.
        let p = if diff == 0.0 { 1.0 } else { 0.0 };
        return Some(Welch { t: if diff == 0.0 { 0.0 } else { diff.signum() * f64::INFINITY }, df: f64::NAN, p });
    }
    let t = diff / (va + vb).sqrt();
    let df = (va + vb).powi(2) / (va * va / (a.n - 1) as f64 + vb * vb / (b.n - 1) as f64);
    Some(Welch { t, df, p: t_two_sided_p(t, df) })
}

/// Pooled standard deviation of two summaries.
pub fn pooled_std(a: &Summary, b: &Summary) -> f64 {
    if a.n + b.n <= 2 {
        return f64::NAN;
    }
    let ss = (a.n - 1) as f64 * a.std * a.std + (b.n - 1) as f64 * b.std * b.std;
    (ss / (a.n + b.n - 2) as f64).sqrt()
}

/// P(|T| >= |t|) for Student's t with `df` degrees of freedom.
pub fn t_two_sided_p(t: f64, df: f64) -> f64 {
    if !t.is_finite() {
        return 0.0;
    }
    incomplete_beta(df / (df + t * t), 0.5 * df, 0.5).clamp(0.0, 1.0)
}

/// ln Gamma(x) for x > 0 (Lanczos, g = 7, nine terms; ~1e-15 relative).
fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection: Gamma(x) Gamma(1 - x) = pi / sin(pi x).
        return (std::f64::consts::PI / (std::f64::consts::PI * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut sum = C[0];
    for (i, c) in C.iter().enumerate().skip(1) {
        sum += c / (x + i as f64);
    }
    let t = x + G + 0.5;
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + sum.ln()
}

/// The regularised incomplete beta function I_x(a, b).
fn incomplete_beta(x: f64, a: f64, b: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let front = (ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln()).exp();
    // The continued fraction converges fast for x < (a + 1) / (a + b + 2); else by symmetry.
    if x < (a + 1.0) / (a + b + 2.0) {
        front * beta_fraction(x, a, b) / a
    } else {
        1.0 - front * beta_fraction(1.0 - x, b, a) / b
    }
}

/// The continued fraction of I_x(a, b), evaluated by the modified Lentz method.
fn beta_fraction(x: f64, a: f64, b: f64) -> f64 {
    const TINY: f64 = 1e-300;
    let guard = |v: f64| if v.abs() < TINY { TINY } else { v };
    let mut c = 1.0;
    let mut d = 1.0 / guard(1.0 - (a + b) * x / (a + 1.0));
    let mut f = d;
    for m in 1..300 {
        let m = m as f64;
        // Even step, then odd step of the fraction's terms.
        let even = m * (b - m) * x / ((a + 2.0 * m - 1.0) * (a + 2.0 * m));
        d = 1.0 / guard(1.0 + even * d);
        c = guard(1.0 + even / c);
        f *= c * d;
        let odd = -(a + m) * (a + b + m) * x / ((a + 2.0 * m) * (a + 2.0 * m + 1.0));
        d = 1.0 / guard(1.0 + odd * d);
        c = guard(1.0 + odd / c);
        let step = c * d;
        f *= step;
        if (step - 1.0).abs() < 1e-15 {
            break;
        }
    }
    f
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn summary_by_hand() {
        let s = summary(&[3.0, 1.0, 2.0, f64::NAN, 6.0]).unwrap();
        assert_eq!((s.n, s.mean, s.median, s.max), (4, 3.0, 2.5, 6.0));
        // Squares about the mean: 0 + 4 + 1 + 9 = 14, over n - 1 = 3.
        assert!((s.std - (14.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(summary(&[2.0]).unwrap().std, 0.0);
        assert!(summary(&[f64::NAN]).is_none());
    }

    #[test]
    fn ln_gamma_at_known_points() {
        for (x, want) in [(1.0, 0.0), (2.0, 0.0), (5.0, 24f64.ln()), (0.5, std::f64::consts::PI.sqrt().ln())] {
            assert!((ln_gamma(x) - want).abs() < 1e-12, "{x}");
        }
    }

    #[test]
    fn t_distribution_tails_match_tables() {
        // Two-sided 5% and 1% critical values of Student's t.
        for (t, df, p) in [(2.228, 10.0, 0.05), (12.706, 1.0, 0.05), (3.169, 10.0, 0.01), (1.96, 1e6, 0.05)] {
            let got = t_two_sided_p(t, df);
            assert!((got - p).abs() < 2e-4, "t {t} df {df}: {got}");
        }
        assert!((t_two_sided_p(0.0, 4.0) - 1.0).abs() < 1e-12);
        // df = 2 has a closed form: p = 1 - t / sqrt(2 + t^2).
        for t in [0.3, 1.0, 4.0] {
            assert!((t_two_sided_p(t, 2.0) - (1.0 - t / (2.0f64 + t * t).sqrt())).abs() < 1e-12);
        }
    }

    #[test]
    fn welch_of_two_samples() {
        let a = summary(&[1.0, 2.0, 3.0, 4.0, 5.0]).unwrap();
        let b = summary(&[3.0, 4.0, 5.0, 6.0, 7.0]).unwrap();
        let w = welch(&a, &b).unwrap();
        // Equal variances (2.5) and sizes: t = -2 / sqrt(1) = -2, df = 8.
        assert!((w.t + 2.0).abs() < 1e-12 && (w.df - 8.0).abs() < 1e-12, "{w:?}");
        assert!((w.p - 0.080_553).abs() < 1e-4, "{w:?}");
        assert!((pooled_std(&a, &b) - 2.5f64.sqrt()).abs() < 1e-12);
        assert!(welch(&a, &summary(&[1.0]).unwrap()).is_none());
        // Unequal sizes and variances, where Welch's df differs from Student's: by hand,
        // va = (5/3)/4, vb = 14/6, t = -4.5 / sqrt(va + vb), df = (va + vb)^2 / (va^2/3 + vb^2/5).
        let a = summary(&[1.0, 2.0, 3.0, 4.0]).unwrap();
        let b = summary(&[2.0, 4.0, 6.0, 8.0, 10.0, 12.0]).unwrap();
        let (va, vb): (f64, f64) = (5.0 / 12.0, 14.0 / 6.0);
        let w = welch(&a, &b).unwrap();
        assert!((w.t + 4.5 / (va + vb).sqrt()).abs() < 1e-12, "{w:?}");
        let df = (va + vb).powi(2) / (va * va / 3.0 + vb * vb / 5.0);
        assert!((w.df - df).abs() < 1e-9 && (w.df - 6.5946).abs() < 1e-3, "{w:?}");
        // |t| = 2.714 at df 6.59 lies between the 5% (2.40) and 2% (3.04) critical values.
        assert!(w.p > 0.02 && w.p < 0.05, "{w:?}");
        let flat = summary(&[1.0, 1.0]).unwrap();
        assert_eq!(welch(&flat, &flat).unwrap().p, 1.0);
        assert_eq!(welch(&flat, &summary(&[2.0, 2.0]).unwrap()).unwrap().p, 0.0);
    }
}
