//! Filter consistency: the normalised estimation error squared (NEES) and the two-sided
//! chi-square band its Monte Carlo average must fall in (Bar-Shalom, Li, Kirubarajan,
//! "Estimation with Applications to Tracking and Navigation", Section 5.4).
#![allow(non_snake_case)]

use nalgebra::{Vector2, Vector4};

use super::{EstimationError, Gaussian, all_finite, cholesky};

/// NEES of a state estimate against the truth: `(x - x_hat)^T P^-1 (x - x_hat)`. For a
/// consistent filter it is chi-square with 4 degrees of freedom (mean 4).
///
/// # Errors
/// [`EstimationError::NonFinite`] for a non-finite truth; [`EstimationError::NotPositiveDefinite`]
/// cannot happen for a valid [`Gaussian`] but is propagated rather than assumed.
pub fn nees(est: &Gaussian, truth: Vector4<f64>) -> Result<f64, EstimationError> {
    if !all_finite(&truth) {
        return Err(EstimationError::NonFinite { what: "true state" });
    }
    let e = truth - est.mean();
    let chol = cholesky(&est.cov(), "state covariance")?;
    Ok(e.dot(&chol.solve(&e)))
}

/// Position NEES `(p - p_hat)^T P_p^-1 (p - p_hat)` with the position block of eq. (20):
/// chi-square with 2 degrees of freedom for a consistent filter (the quantity behind the
/// ellipse of eq. 19, erratum 3).
///
/// # Errors
/// [`EstimationError::NonFinite`] for a non-finite truth.
pub fn nees_position(est: &Gaussian, truth_pos: Vector2<f64>) -> Result<f64, EstimationError> {
    if !all_finite(&truth_pos) {
        return Err(EstimationError::NonFinite { what: "true position" });
    }
    let e = truth_pos - est.position();
    let chol = cholesky(&est.position_cov(), "position covariance")?;
    Ok(e.dot(&chol.solve(&e)))
}

/// Two-sided `confidence` band for the average NEES over `runs` independent Monte Carlo runs:
/// `runs * ANEES` is chi-square with `dof * runs` degrees of freedom, so the band is
/// `[chi2_K^-1((1-c)/2), chi2_K^-1((1+c)/2)] / runs` with `K = dof * runs`.
///
/// The quantiles use the Wilson-Hilferty cube-root approximation
/// `chi2_K^-1(p) = K (1 - 2/(9K) + z_p sqrt(2/(9K)))^3`, `z_p` the standard normal quantile
/// ([`normal_quantile`]); a negative base is clamped to 0. Its relative error against the exact
/// quantiles at the 0.5 % / 2.5 % / 97.5 % / 99.5 % points is below 1e-2 for `K >= 20` and
/// below 4e-4 for `K >= 100` (the Monte Carlo regime); for very small K the lower limit comes
/// out too low (48 % at K = 2), i.e. the band is conservative there. Example: dof 4, 100 runs,
/// 95 %: `[3.4648, 4.5731]`.
///
/// # Errors
/// [`EstimationError::InvalidParameter`] if `dof` or `runs` is zero or `confidence` is not in
/// the open interval (0, 1).
pub fn chi2_band(dof: usize, runs: usize, confidence: f64) -> Result<(f64, f64), EstimationError> {
    if dof == 0 {
        return Err(EstimationError::InvalidParameter {
            name: "dof",
            value: 0.0,
        });
    }
    if runs == 0 {
        return Err(EstimationError::InvalidParameter {
            name: "runs",
            value: 0.0,
        });
    }
    if !(confidence > 0.0 && confidence < 1.0) {
        return Err(EstimationError::InvalidParameter {
            name: "confidence",
            value: confidence,
        });
    }
    let K = (dof * runs) as f64;
    let a = 2.0 / (9.0 * K);
    let quantile = |p: f64| -> Result<f64, EstimationError> {
        let z = normal_quantile(p)?;
        let base = (1.0 - a + z * a.sqrt()).max(0.0);
        Ok(K * base.powi(3))
    };
    let lo = quantile(0.5 * (1.0 - confidence))?;
    let hi = quantile(0.5 * (1.0 + confidence))?;
    let runs = runs as f64;
    Ok((lo / runs, hi / runs))
}

/// Standard normal quantile `Phi^-1(p)` by P. J. Acklam's rational approximation (relative
/// error below 1.2e-9 over the whole open interval), enough for confidence bands and test
/// tolerances without a statistics crate.
///
/// # Errors
/// [`EstimationError::InvalidParameter`] unless `0 < p < 1`.
pub fn normal_quantile(p: f64) -> Result<f64, EstimationError> {
    if !(p > 0.0 && p < 1.0) {
        return Err(EstimationError::InvalidParameter {
            name: "probability",
            value: p,
        });
    }
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    const P_LOW: f64 = 0.02425;
    // The tails use a rational function of sqrt(-2 ln p), the centre one of (p - 1/2); the
    // upper tail mirrors the lower one so that the result is antisymmetric about 1/2.
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    let x = if p < P_LOW {
        tail((-2.0 * p.ln()).sqrt())
    } else if p <= 1.0 - P_LOW {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    };
    Ok(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix4;

    #[test]
    fn normal_quantiles_match_tables() {
        for (p, z) in [
            (0.5, 0.0),
            (0.975, 1.959_963_984_540_054),
            (0.995, 2.575_829_303_548_901),
            (0.841_344_746_068_542_9, 1.0),
            (0.001, -3.090_232_306_167_814),
        ] {
            let got = normal_quantile(p).unwrap();
            assert!((got - z).abs() < 5e-9, "p={p}: {got} vs {z}");
        }
        assert!(normal_quantile(0.0).is_err());
        assert!(normal_quantile(1.0).is_err());
    }

    #[test]
    fn nees_of_unit_error() {
        let g = Gaussian::new(Vector4::zeros(), Matrix4::identity() * 4.0).unwrap();
        assert!((nees(&g, Vector4::new(2.0, 0.0, 0.0, 2.0)).unwrap() - 2.0).abs() < 1e-15);
        assert!((nees_position(&g, Vector2::new(0.0, 2.0)).unwrap() - 1.0).abs() < 1e-15);
        assert!(nees(&g, Vector4::new(f64::NAN, 0.0, 0.0, 0.0)).is_err());
    }
}
