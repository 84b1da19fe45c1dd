//! Statistics for comparing trials: medians, spreads and the Mann–Whitney U test.

/// Median of `x` (mean of the two middle values for an even count); NaN when empty.
pub fn median(x: &[f64]) -> f64 {
    quantile(x, 0.5)
}

/// Quantile `q` of `x` by linear interpolation between order statistics (NumPy's
/// default); NaN when empty.
pub fn quantile(x: &[f64], q: f64) -> f64 {
    if x.is_empty() {
        return f64::NAN;
    }
    let mut v = x.to_vec();
    v.sort_by(f64::total_cmp);
    let pos = q.clamp(0.0, 1.0) * (v.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
}

/// The result of a two-sided Mann–Whitney U test.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct MannWhitney {
    /// U of the first sample: pairs where it is larger, ties counting one half.
    pub u: f64,
    /// Two-sided p-value.
    pub p: f64,
    /// Whether `p` comes from the exact distribution (else the normal approximation).
    pub exact: bool,
}

/// Two-sided Mann–Whitney U test of `a` against `b`, as SciPy's `mannwhitneyu` (1.17)
/// computes it by default: the exact distribution when there are no ties and a sample
/// has at most 8 values, else the normal approximation with tie and continuity
/// corrections.
/// `None` when a sample is empty.
pub fn mann_whitney(a: &[f64], b: &[f64]) -> Option<MannWhitney> {
    let (n1, n2) = (a.len(), b.len());
    if n1 == 0 || n2 == 0 {
        return None;
    }
    // Midranks of the pooled sample.
    let mut pooled: Vec<(f64, usize)> = a
        .iter()
        .map(|&x| (x, 0))
        .chain(b.iter().map(|&x| (x, 1)))
        .collect();
    pooled.sort_by(|x, y| x.0.total_cmp(&y.0));
    let n = pooled.len();
    let mut rank_a = 0.0;
    let mut tie_term = 0.0;
    let mut ties = false;
    let mut i = 0;
    while i < n {
        let mut j = i;
        while j + 1 < n && pooled[j + 1].0 == pooled[i].0 {
            j += 1;
        }
        let t = (j - i + 1) as f64;
        if t > 1.0 {
            ties = true;
            tie_term += t * t * t - t;
        }
        let mid = (i + j) as f64 / 2.0 + 1.0;
        rank_a += pooled[i..=j].iter().filter(|p| p.1 == 0).count() as f64 * mid;
        i = j + 1;
    }
    let u1 = rank_a - (n1 * (n1 + 1)) as f64 / 2.0;
    let u2 = (n1 * n2) as f64 - u1;
    let big = u1.max(u2);
    if !ties && (n1 <= 8 || n2 <= 8) {
        let p = (2.0 * exact_sf(n1, n2, big.round() as usize)).min(1.0);
        return Some(MannWhitney {
            u: u1,
            p,
            exact: true,
        });
    }
    let (f1, f2, nf) = (n1 as f64, n2 as f64, n as f64);
    let mu = f1 * f2 / 2.0;
    let var = f1 * f2 / 12.0 * ((nf + 1.0) - tie_term / (nf * (nf - 1.0)));
    let p = if var <= 0.0 {
        1.0
    } else {
        let z = (big - mu - 0.5) / var.sqrt();
        (libm::erfc(z / std::f64::consts::SQRT_2)).min(1.0)
    };
    Some(MannWhitney {
        u: u1,
        p,
        exact: false,
    })
}

/// P(U ≥ u) under the null hypothesis, from the count of rank arrangements.
fn exact_sf(n1: usize, n2: usize, u: usize) -> f64 {
    let max = n1 * n2;
    // counts[i][j][k]: arrangements of i and j values with U = k, built row by row.
    let mut prev: Vec<Vec<f64>> = vec![vec![0.0; max + 1]; n2 + 1];
    for row in prev.iter_mut() {
        row[0] = 1.0; // i = 0: U is 0 whatever j
    }
    for _ in 1..=n1 {
        let mut cur: Vec<Vec<f64>> = vec![vec![0.0; max + 1]; n2 + 1];
        cur[0][0] = 1.0;
        for j in 1..=n2 {
            for k in 0..=max {
                // The largest value belongs to the first sample (it beats all j of the
                // second) or to the second.
                let from_a = if k >= j { prev[j][k - j] } else { 0.0 };
                cur[j][k] = from_a + cur[j - 1][k];
            }
        }
        prev = cur;
    }
    let dist = &prev[n2];
    let total: f64 = dist.iter().sum();
    dist[u.min(max)..].iter().sum::<f64>() / total
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn medians_and_quantiles() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
        assert_eq!(quantile(&[1.0, 2.0, 3.0, 4.0, 5.0], 0.25), 2.0);
        assert!(median(&[]).is_nan());
    }

    // Reference values from SciPy 1.17.1 `scipy.stats.mannwhitneyu(a, b)` (two-sided,
    // method 'auto'), computed once and written here.
    #[test]
    fn exact_small_samples_match_scipy() {
        let r = mann_whitney(&[1.0, 2.0, 3.0, 4.0], &[5.0, 6.0, 7.0, 8.0]).unwrap();
        assert_eq!(r.u, 0.0);
        assert!(r.exact);
        assert!((r.p - 0.028_571_428_571_428_57).abs() < 1e-12, "{}", r.p);
        let r = mann_whitney(&[1.0, 4.0, 6.0], &[2.0, 3.0, 5.0, 7.0]).unwrap();
        assert_eq!(r.u, 5.0);
        assert!((r.p - 0.857_142_857_142_857_1).abs() < 1e-12, "{}", r.p);
        // One small sample against a larger one is still exact.
        let b: Vec<f64> = (2..40).step_by(2).map(f64::from).collect();
        let r = mann_whitney(&[1.0, 5.0, 9.0], &b).unwrap();
        assert!(r.exact);
        assert!((r.p - 0.029_870_129_870_129_87).abs() < 1e-12, "{}", r.p);
    }

    #[test]
    fn normal_approximation_with_ties_matches_scipy() {
        let a = [0.91, 0.92, 0.92, 0.93, 0.90, 0.91, 0.94, 0.92, 0.93, 0.91];
        let b = [0.94, 0.95, 0.93, 0.96, 0.94, 0.95, 0.92, 0.97, 0.94, 0.95];
        let r = mann_whitney(&a, &b).unwrap();
        assert!(!r.exact);
        assert_eq!(r.u, 8.0);
        assert!((r.p - 0.001_495_580_554_031_591_5).abs() < 1e-12, "{}", r.p);
        let a: Vec<f64> = (1..10).map(f64::from).collect();
        let b = [3.0, 10.0, 11.0, 12.0, 13.0, 14.0, 15.0, 16.0, 17.0];
        let r = mann_whitney(&a, &b).unwrap();
        assert!((r.p - 0.003_079_889_009_093_849_5).abs() < 1e-12, "{}", r.p);
        let r = mann_whitney(&a, &a).unwrap();
        assert_eq!(r.p, 1.0);
        assert!(mann_whitney(&[], &a).is_none());
    }
}
