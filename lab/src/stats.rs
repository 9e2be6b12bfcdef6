//! The lab's statistics, in one place: nearest-rank percentiles, medians, means and RMS of
//! sums. Pure functions with a fixed summation order, so a seed gives the same digits.

/// Nearest-rank percentile `p` in [0, 1] of sorted values (NaN when empty).
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = (p * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// Median of the finite values (NaN for none); the mean of the middle two for an even count.
pub fn median(values: &[f64]) -> f64 {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}

/// `sum / n`, NaN for no samples.
pub fn mean_of_sum(sum: f64, n: usize) -> f64 {
    if n > 0 { sum / n as f64 } else { f64::NAN }
}

/// The root mean square from a sum of squares over `n` samples (NaN for none).
pub fn rms_of_sum(sum_sq: f64, n: usize) -> f64 {
    mean_of_sum(sum_sq, n).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(percentile(&v, 0.5), 50.0);
        assert_eq!(percentile(&v, 0.99), 99.0);
        let v: Vec<f64> = (1..=20).map(f64::from).collect();
        assert_eq!(percentile(&v, 0.95), 19.0);
        assert_eq!(percentile(&v, 1.0), 20.0);
        assert!(percentile(&[], 0.5).is_nan());
    }

    #[test]
    fn medians_skip_non_finite_values() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
        assert_eq!(median(&[f64::NAN, 1.0]), 1.0);
        assert!(median(&[]).is_nan());
    }

    #[test]
    fn rms_of_a_constant_is_its_magnitude() {
        assert_eq!(rms_of_sum(3.0 * 4.0, 3), 2.0);
        assert!(rms_of_sum(0.0, 0).is_nan());
        assert_eq!(mean_of_sum(6.0, 3), 2.0);
    }
}
