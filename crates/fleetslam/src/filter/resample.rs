//! Weights in log space, the effective sample size, and systematic (low-variance)
//! resampling.

use rand::Rng;

/// Normalised weights from log weights (log-sum-exp, so no underflow).
pub fn normalized_weights(log_weights: &[f64]) -> Vec<f64> {
    let max = log_weights.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    if !max.is_finite() {
        return vec![1.0 / log_weights.len().max(1) as f64; log_weights.len()];
    }
    let w: Vec<f64> = log_weights.iter().map(|l| (l - max).exp()).collect();
    let sum: f64 = w.iter().sum();
    w.into_iter().map(|x| x / sum).collect()
}

/// 1 / Σ w², for normalised weights.
pub fn effective_sample_size(weights: &[f64]) -> f64 {
    1.0 / weights.iter().map(|w| w * w).sum::<f64>()
}

/// Systematic resampling: one uniform draw, N evenly spaced pointers. Returns the
/// index of the parent of each new particle, in ascending order.
pub fn systematic<R: Rng + ?Sized>(weights: &[f64], rng: &mut R) -> Vec<usize> {
    let n = weights.len();
    let mut out = Vec::with_capacity(n);
    if n == 0 {
        return out;
    }
    let step = 1.0 / n as f64;
    let mut u = rng.gen::<f64>() * step;
    let mut cumulative = weights[0];
    let mut i = 0;
    for _ in 0..n {
        while u > cumulative && i + 1 < n {
            i += 1;
            cumulative += weights[i];
        }
        out.push(i);
        u += step;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filter::rng::stream;

    #[test]
    fn log_weights_normalise_without_underflow() {
        let w = normalized_weights(&[-10000.0, -10001.0, -10000.0]);
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!(w[0] > w[1] && (w[0] - w[2]).abs() < 1e-15);
    }

    #[test]
    fn ess_of_uniform_and_degenerate_weights() {
        assert!((effective_sample_size(&[0.25; 4]) - 4.0).abs() < 1e-12);
        assert!((effective_sample_size(&[1.0, 0.0, 0.0]) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn systematic_copies_in_proportion_to_weight() {
        let mut rng = stream(3, 0, 0);
        let w = [0.5, 0.25, 0.125, 0.125];
        let idx = systematic(&w, &mut rng);
        let count = |k| idx.iter().filter(|&&i| i == k).count();
        assert_eq!((count(0), count(1)), (2, 1));
        assert_eq!(count(2) + count(3), 1);
        // With 1000 particles every count is within one of N * w.
        let w: Vec<f64> = (1..=1000).map(|i| i as f64).collect();
        let s: f64 = w.iter().sum();
        let w: Vec<f64> = w.iter().map(|x| x / s).collect();
        let idx = systematic(&w, &mut rng);
        let mut counts = vec![0usize; 1000];
        for i in idx {
            counts[i] += 1;
        }
        for (k, &c) in counts.iter().enumerate() {
            assert!((c as f64 - 1000.0 * w[k]).abs() <= 1.0 + 1e-9, "{k}: {c}");
        }
    }

    #[test]
    fn zero_weight_particles_are_never_drawn() {
        let mut rng = stream(4, 0, 0);
        for _ in 0..200 {
            let idx = systematic(&[0.0, 0.7, 0.0, 0.3, 0.0], &mut rng);
            assert!(idx.iter().all(|&i| i == 1 || i == 3), "{idx:?}");
        }
    }
}
