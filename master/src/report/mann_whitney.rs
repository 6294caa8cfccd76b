//! One-sided Mann-Whitney U test (alternative: the first sample tends to be larger).
//!
//! - `U` is the statistic of the first sample: `U1 = R1 - n1 (n1 + 1) / 2`, where `R1` is the
//!   sum of the first sample's ranks in the pooled sample (ties get their mean rank). This is
//!   the statistic `scipy.stats.mannwhitneyu(x, y)` reports.
//! - [`Method::Exact`]: `p = P(U >= U1)` under H0, from the exact null distribution of `U`
//!   (counted by the usual recursion on `(n1, n2)`). It assumes no ties.
//! - [`Method::Asymptotic`]: normal approximation with tie correction and continuity
//!   correction (scipy's default `use_continuity=True`):
//!   `z = (U1 - n1 n2 / 2 - 0.5) / σ`, `σ² = n1 n2 / 12 · ((n + 1) - Σ (t³ - t) / (n (n - 1)))`,
//!   `p = 1 - Φ(z)`. When every value is tied (σ = 0) the p-value is 1 (no evidence), as scipy.
//! - [`Method::Auto`]: exact when there are no ties and both samples have at most
//!   [`EXACT_MAX_SAMPLE`] values, asymptotic otherwise.

/// Largest sample size for which [`Method::Auto`] uses the exact distribution (without ties).
pub const EXACT_MAX_SAMPLE: usize = 20;

/// How the p-value is computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// Exact null distribution (ignores ties; use only without them).
    Exact,
    /// Normal approximation with tie and continuity corrections.
    Asymptotic,
    /// Exact for small samples without ties, asymptotic otherwise.
    Auto,
}

/// The outcome of a test.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MannWhitney {
    /// `U` of the first sample.
    pub u: f64,
    /// One-sided p-value of "the first sample is stochastically greater".
    pub p: f64,
    /// The method actually used (never `Auto`).
    pub method: Method,
    /// Whether the pooled sample has ties.
    pub ties: bool,
}

/// Why a test could not be computed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MannWhitneyError {
    /// A sample is empty.
    #[error("both samples need at least one value (got {n1} and {n2})")]
    Empty {
        /// Size of the first sample.
        n1: usize,
        /// Size of the second sample.
        n2: usize,
    },
    /// A value is NaN or infinite.
    #[error("the samples must be finite numbers")]
    NotFinite,
}

/// Tests whether `x` tends to be larger than `y`.
pub fn greater(x: &[f64], y: &[f64], method: Method) -> Result<MannWhitney, MannWhitneyError> {
    let (n1, n2) = (x.len(), y.len());
    if n1 == 0 || n2 == 0 {
        return Err(MannWhitneyError::Empty { n1, n2 });
    }
    if x.iter().chain(y).any(|v| !v.is_finite()) {
        return Err(MannWhitneyError::NotFinite);
    }
    let (ranks, tie_sizes) = ranks(x.iter().chain(y).copied().collect());
    let r1: f64 = ranks[..n1].iter().sum();
    let u = r1 - (n1 * (n1 + 1)) as f64 / 2.0;
    let ties = tie_sizes.iter().any(|&t| t > 1);
    let method = match method {
        Method::Auto if !ties && n1.max(n2) <= EXACT_MAX_SAMPLE => Method::Exact,
        Method::Auto => Method::Asymptotic,
        m => m,
    };
    let p = match method {
        Method::Exact => exact_sf(u, n1, n2),
        _ => asymptotic_sf(u, n1, n2, &tie_sizes),
    };
    Ok(MannWhitney {
        u,
        p: p.clamp(0.0, 1.0),
        method,
        ties,
    })
}

/// Mean ranks (1-based) of `values` in their original order, and the sizes of the tie
/// groups.
fn ranks(values: Vec<f64>) -> (Vec<f64>, Vec<usize>) {
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_by(|&a, &b| values[a].total_cmp(&values[b]));
    let mut ranks = vec![0.0; values.len()];
    let mut tie_sizes = Vec::new();
    let mut start = 0;
    while start < order.len() {
        let mut end = start + 1;
        while end < order.len() && values[order[end]] == values[order[start]] {
            end += 1;
        }
        // Positions start..end (0-based) share the mean of ranks start+1..=end.
        let mean = (start + 1 + end) as f64 / 2.0;
        for &i in &order[start..end] {
            ranks[i] = mean;
        }
        tie_sizes.push(end - start);
        start = end;
    }
    (ranks, tie_sizes)
}

/// `P(U >= u)` under H0 without ties.
///
/// `counts[k]` = number of arrangements of `n1` values among `n1 + n2` with `U = k`, built
/// by the recursion f(m, n, k) = f(m - 1, n, k - n) + f(m, n - 1, k) (the largest pooled
/// value belongs to the first or the second sample). Counts stay exact in f64 for the sizes
/// used here (C(40, 20) ≈ 1.4e11 < 2^53).
fn exact_sf(u: f64, n1: usize, n2: usize) -> f64 {
    let max_u = n1 * n2;
    // table[m][k] for the current n (number of second-sample values), rolling over n.
    let mut table = vec![vec![0.0f64; max_u + 1]; n1 + 1];
    for row in &mut table {
        row[0] = 1.0; // n = 0: only U = 0.
    }
    for n in 1..=n2 {
        // Update for m increasing, so table[m - 1] already holds (m - 1, n) and table[m]
        // still holds (m, n - 1).
        for m in 1..=n1 {
            let (done, rest) = table.split_at_mut(m);
            let previous_m = &done[m - 1];
            let row = &mut rest[0];
            for k in (0..=m * n).rev() {
                let from_first = if k >= n { previous_m[k - n] } else { 0.0 };
                row[k] += from_first;
            }
        }
    }
    let counts = &table[n1];
    let total: f64 = counts.iter().sum();
    // U takes integer values without ties; round to guard against representation noise.
    let threshold = u.round().max(0.0) as usize;
    let tail: f64 = counts.iter().skip(threshold).sum();
    tail / total
}

/// Normal approximation of `P(U >= u)` with tie and continuity corrections.
fn asymptotic_sf(u: f64, n1: usize, n2: usize, tie_sizes: &[usize]) -> f64 {
    let (m, n) = (n1 as f64, n2 as f64);
    let total = m + n;
    let mean = m * n / 2.0;
    let tie_term: f64 = tie_sizes
        .iter()
        .map(|&t| {
            let t = t as f64;
            t * t * t - t
        })
        .sum();
    let variance = m * n / 12.0 * ((total + 1.0) - tie_term / (total * (total - 1.0)));
    if variance.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return 1.0;
    }
    let z = (u - mean - 0.5) / variance.sqrt();
    normal_sf(z)
}

/// `1 - Φ(z)` for the standard normal.
pub fn normal_sf(z: f64) -> f64 {
    0.5 * erfc(z / std::f64::consts::SQRT_2)
}

/// The complementary error function: absolute error ~1e-16 below 3, relative ~1e-15 above.
///
/// |x| < 3: `erf(x) = 2/√π · e^{-x²} · Σ 2ⁿ x^{2n+1} / (1·3·…·(2n+1))` (all terms positive,
/// so no cancellation), `erfc = 1 - erf`. |x| ≥ 3: the continued fraction
/// `erfc(x) = e^{-x²}/√π · 1/(x + (1/2)/(x + 1/(x + (3/2)/(x + …))))`, evaluated with the
/// modified Lentz method. Negative x: `erfc(-x) = 2 - erfc(x)`.
pub fn erfc(x: f64) -> f64 {
    if x.is_nan() {
        return f64::NAN;
    }
    if x < 0.0 {
        return 2.0 - erfc(-x);
    }
    let two_over_sqrt_pi = std::f64::consts::FRAC_2_SQRT_PI;
    if x < 3.0 {
        let x2 = x * x;
        let mut term = x;
        let mut sum = x;
        let mut k = 0.0;
        loop {
            k += 1.0;
            term *= 2.0 * x2 / (2.0 * k + 1.0);
            sum += term;
            if term < sum * 1e-17 || k > 500.0 {
                break;
            }
        }
        return 1.0 - two_over_sqrt_pi * (-x2).exp() * sum;
    }
    // Continued fraction b0 + a1/(b1 + a2/(b2 + ...)) with b_i = x, a_i = i/2.
    let tiny = 1e-300;
    let mut f = x;
    let mut c = x;
    let mut d = 0.0;
    for i in 1..500 {
        let a = i as f64 / 2.0;
        d = x + a * d;
        if d.abs() < tiny {
            d = tiny;
        }
        c = x + a / c;
        if c.abs() < tiny {
            c = tiny;
        }
        d = 1.0 / d;
        let delta = c * d;
        f *= delta;
        if (delta - 1.0).abs() < 1e-16 {
            break;
        }
    }
    (-x * x).exp() / (std::f64::consts::PI.sqrt() * f)
}

#[cfg(test)]
mod tests {
    use super::*;

    // Reference values from scipy 1.17.1:
    //   scipy.stats.mannwhitneyu(x, y, alternative="greater", method=M, use_continuity=True)
    // with M = "exact" (only for the samples without ties) and M = "asymptotic".
    // Each row: (name, x, y, U, exact p (NaN = not computed), asymptotic p).
    #[allow(clippy::type_complexity)]
    const CASES: &[(&str, &[f64], &[f64], f64, f64, f64)] = &[
        (
            "no_ties_5v5",
            &[0.81, 0.84, 0.79, 0.88, 0.86],
            &[0.78, 0.80, 0.77, 0.83, 0.76],
            22.0,
            0.027777777777777776,
            0.030051402969433157,
        ),
        (
            "no_ties_3v4",
            &[1.5, 2.7, 0.3],
            &[0.9, 1.1, 2.2, 3.4],
            5.0,
            0.6857142857142857,
            0.7020584547174111,
        ),
        (
            "no_ties_8v6",
            &[12.1, 15.3, 9.8, 14.2, 16.7, 11.0, 13.3, 10.4],
            &[9.1, 10.9, 8.7, 12.6, 7.5, 9.9],
            41.0,
            0.014652014652014652,
            0.016579993729423884,
        ),
        (
            "no_ties_separated_5v5",
            &[6.0, 7.0, 8.0, 9.0, 10.0],
            &[1.0, 2.0, 3.0, 4.0, 5.0],
            25.0,
            0.003968253968253968,
            0.006092890177672406,
        ),
        (
            "no_ties_12v15",
            &[
                0.512, 0.601, 0.433, 0.587, 0.644, 0.559, 0.498, 0.623, 0.571, 0.609, 0.537, 0.660,
            ],
            &[
                0.501, 0.455, 0.532, 0.478, 0.566, 0.489, 0.441, 0.519, 0.547, 0.462, 0.508, 0.495,
                0.471, 0.583, 0.526,
            ],
            145.0,
            0.0031345742545096427,
            0.003914838336723543,
        ),
        (
            "ties_5v5",
            &[0.5, 0.6, 0.6, 0.7, 0.8],
            &[0.5, 0.5, 0.6, 0.65, 0.4],
            19.0,
            f64::NAN,
            0.09941447200822123,
        ),
        (
            "ties_6v7",
            &[3.0, 3.0, 4.0, 5.0, 5.0, 6.0],
            &[1.0, 2.0, 3.0, 3.0, 4.0, 4.0, 5.0],
            31.0,
            f64::NAN,
            0.08196169765449784,
        ),
        (
            "all_equal_4v4",
            &[1.0, 1.0, 1.0, 1.0],
            &[1.0, 1.0, 1.0, 1.0],
            8.0,
            f64::NAN,
            1.0,
        ),
    ];

    #[test]
    fn matches_scipy_reference_values() {
        for &(name, x, y, u, exact, asymptotic) in CASES {
            let a = greater(x, y, Method::Asymptotic).expect("valid samples");
            assert_eq!(a.u, u, "{name}: U");
            assert!(
                (a.p - asymptotic).abs() < 1e-6,
                "{name}: asymptotic {} vs {asymptotic}",
                a.p
            );
            assert_eq!(a.method, Method::Asymptotic);
            if !exact.is_nan() {
                assert!(!a.ties, "{name}");
                let e = greater(x, y, Method::Exact).expect("valid samples");
                assert_eq!(e.u, u, "{name}: U");
                assert!(
                    (e.p - exact).abs() < 1e-6,
                    "{name}: exact {} vs {exact}",
                    e.p
                );
                // Auto picks the exact distribution for these small samples without ties.
                let auto = greater(x, y, Method::Auto).expect("valid samples");
                assert_eq!(auto.method, Method::Exact, "{name}");
                assert_eq!(auto.p, e.p, "{name}");
            } else {
                assert!(a.ties, "{name}");
                let auto = greater(x, y, Method::Auto).expect("valid samples");
                assert_eq!(auto.method, Method::Asymptotic, "{name}: ties → asymptotic");
            }
        }
    }

    #[test]
    fn auto_uses_the_normal_approximation_for_large_samples() {
        let x: Vec<f64> = (0..25).map(|i| f64::from(i) * 2.0 + 1.0).collect();
        let y: Vec<f64> = (0..25).map(|i| f64::from(i) * 2.0).collect();
        let r = greater(&x, &y, Method::Auto).expect("valid");
        assert_eq!(r.method, Method::Asymptotic);
        assert!(!r.ties);
    }

    #[test]
    fn exact_distribution_is_symmetric_and_sums_to_one() {
        // P(U >= 0) = 1, and P(U >= k) + P(U >= n1 n2 - k + 1) = 1 by symmetry.
        assert!((exact_sf(0.0, 4, 6) - 1.0).abs() < 1e-15);
        for k in 0..=24 {
            let s = exact_sf(k as f64, 4, 6) + exact_sf((24 - k + 1) as f64, 4, 6);
            assert!((s - 1.0).abs() < 1e-12, "k = {k}: {s}");
        }
    }

    #[test]
    fn erfc_matches_known_values() {
        // Reference values from scipy.special.erfc (scipy 1.17.1).
        let known = [
            (0.0, 1.0),
            (0.5, 0.4795001221869535),
            (1.0, 0.15729920705028516),
            (2.0, 0.004677734981047266),
            (2.9, 4.109787809945884e-05),
            (3.0, 2.2090496998585445e-05),
            (4.0, 1.541725790028002e-08),
            (-1.0, 1.8427007929497148),
        ];
        for (x, want) in known {
            let got = erfc(x);
            assert!(
                ((got - want) / want).abs() < 1e-10,
                "erfc({x}) = {got}, want {want}"
            );
        }
    }

    #[test]
    fn rejects_empty_and_non_finite_samples() {
        assert!(matches!(
            greater(&[], &[1.0], Method::Auto),
            Err(MannWhitneyError::Empty { n1: 0, n2: 1 })
        ));
        assert_eq!(
            greater(&[f64::NAN], &[1.0], Method::Auto),
            Err(MannWhitneyError::NotFinite)
        );
    }
}
