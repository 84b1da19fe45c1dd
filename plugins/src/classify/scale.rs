//! Input standardisation for the networks: per input value, subtract the training mean
//! and divide by the training standard deviation (1 where a value is constant). Saved
//! with the model so run mode prepares inputs exactly as training did.

use serde::{Deserialize, Serialize};

/// Per-value mean and standard deviation of the training inputs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Standardizer {
    /// Mean per input value.
    pub mean: Vec<f64>,
    /// Standard deviation per input value (1 for a constant value).
    pub std: Vec<f64>,
}

impl Standardizer {
    /// Fitted on `x` (row-major, `d` values per row).
    pub fn fit(x: &[f32], d: usize) -> Standardizer {
        let n = x.len().checked_div(d).unwrap_or(0);
        let mut mean = vec![0.0; d];
        let mut var = vec![0.0; d];
        for row in x.chunks_exact(d.max(1)).take(n) {
            for (m, &v) in mean.iter_mut().zip(row) {
                *m += f64::from(v);
            }
        }
        mean.iter_mut().for_each(|m| *m /= n.max(1) as f64);
        for row in x.chunks_exact(d.max(1)).take(n) {
            for ((s, &v), m) in var.iter_mut().zip(row).zip(&mean) {
                let e = f64::from(v) - m;
                *s += e * e;
            }
        }
        let std = var
            .iter()
            .map(|s| {
                let sd = (s / n.max(1) as f64).sqrt();
                if sd > 1e-12 { sd } else { 1.0 }
            })
            .collect();
        Standardizer { mean, std }
    }

    /// Input length.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// One input, standardised.
    pub fn apply(&self, x: &[f32]) -> Vec<f64> {
        x.iter()
            .zip(self.mean.iter().zip(&self.std))
            .map(|(&v, (m, s))| (f64::from(v) - m) / s)
            .collect()
    }

    /// Every row of `x`, standardised (row-major).
    pub fn apply_all(&self, x: &[f32]) -> Vec<f64> {
        x.chunks_exact(self.dim().max(1))
            .flat_map(|r| self.apply(r))
            .collect()
    }

    /// Checks a loaded standardiser.
    pub fn check(&self, d: usize) -> Result<(), String> {
        if self.mean.len() != d || self.std.len() != d {
            return Err(format!(
                "standardisation for {} values, inputs have {d}",
                self.mean.len()
            ));
        }
        if self.std.iter().any(|s| !(s.is_finite() && *s > 0.0))
            || self.mean.iter().any(|m| !m.is_finite())
        {
            return Err("standardisation holds a zero or non-finite value".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn standardises_and_keeps_constants() {
        let s = Standardizer::fit(&[1.0, 5.0, 3.0, 5.0], 2);
        assert_eq!(s.mean, vec![2.0, 5.0]);
        assert_eq!(s.std, vec![1.0, 1.0]);
        assert_eq!(s.apply(&[3.0, 6.0]), vec![1.0, 1.0]);
        let s = Standardizer::fit(&[0.0, 4.0], 1);
        assert_eq!(s.apply(&[4.0]), vec![1.0]);
        assert!(s.check(1).is_ok() && s.check(2).is_err());
    }
}
