//! Loiter ellipses from the target's position uncertainty (Section IV, eqs. 19-22).
//!
//! The `n_sigma` confidence region of the position estimate is
//! `x^T P^-1 x <= n_sigma^2` (eq. 19 with erratum 3: the inverse is missing in the paper), i.e.
//! the image of the unit disc under `S = n_sigma sqrtm(P)` (eq. 21). The loiter pattern of
//! eq. (10) is `x^T (M M^T)^-1 x = r_d^2`, the image of the radius-`r_d` circle under `M`
//! (erratum 2). Eq. (22) stretches each semi-axis of the confidence ellipse by `r_off`:
//! `M = U diag(s1 + r_off, s2 + r_off) U^T` with `r_d = 1` (erratum 4: `S` is symmetric, so its
//! SVD is its eigendecomposition and `V = U`).
//!
//! Erratum 12: stretching the axes does not keep `r_off` between the two boundaries for an
//! elongated ellipse (400 x 50 m stretched by 300 m leaves about 258 m, near the tips of the
//! major axis). [`min_boundary_distance`] measures the true clearance and
//! [`guaranteed_transform`] grows the common offset until it reaches `r_off`.
//!
//! Invariants: every `M` built here is symmetric positive definite with the eigenvectors of
//! `P`, so its loiter pattern is coaxial with the confidence ellipse and `det M > 0` (the
//! pattern is flown counter-clockwise). Inputs are checked: non-finite, asymmetric or
//! indefinite covariances are typed errors ([`EllipseError`]).
//!
//! What it does not do: no estimation, no time dependence (the caller rebuilds `M` as the
//! covariance shrinks), no non-centred patterns.
#![allow(non_snake_case)]

use nalgebra::{Matrix2, Vector2};

use crate::field::invert;

/// Why an ellipse could not be built or measured.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum EllipseError {
    /// An input was NaN or infinite.
    #[error("non-finite input: {what}")]
    NonFinite {
        /// Which input.
        what: &'static str,
    },
    /// The covariance's off-diagonal entries differ by more than rounding.
    #[error("covariance is not symmetric: P12 = {p12}, P21 = {p21}")]
    NotSymmetric {
        /// Entry (0, 1).
        p12: f64,
        /// Entry (1, 0).
        p21: f64,
    },
    /// The covariance has a clearly negative eigenvalue.
    #[error("covariance is not positive semi-definite: smallest eigenvalue {min_eigenvalue}")]
    NotPositiveSemidefinite {
        /// Its smallest eigenvalue.
        min_eigenvalue: f64,
    },
    /// A scalar parameter is out of its domain.
    #[error("parameter {name} = {value} is out of range")]
    InvalidParameter {
        /// Parameter name.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// The transform would be (or is) singular: a degenerate covariance with no offset, or a
    /// singular `M` given to a function that needs `M^-1`.
    #[error("transform M is singular")]
    SingularTransform,
}

/// Eigen-decomposition of a symmetric 2x2 matrix `[[a, b], [b, c]]`, closed form:
/// eigenvalues `l1 >= l2` and the angle in `[0, pi)` of `l1`'s eigenvector.
///
/// `theta = atan2(2b, a - c) / 2` is well conditioned whenever `l1 != l2`; for a multiple of
/// the identity it returns 0 (any direction is an eigenvector).
fn sym_eigen(a: f64, b: f64, c: f64) -> (f64, f64, f64) {
    let m = 0.5 * (a + c);
    let d = (0.5 * (a - c)).hypot(b);
    let mut th = 0.5 * (2.0 * b).atan2(a - c);
    if th < 0.0 {
        th += std::f64::consts::PI;
    }
    if th >= std::f64::consts::PI {
        th = 0.0;
    }
    (m + d, m - d, th)
}

/// Rotation by `th`.
fn rot(th: f64) -> Matrix2<f64> {
    let (s, c) = th.sin_cos();
    Matrix2::new(c, -s, s, c)
}

/// The confidence ellipse of a checked covariance: semi-axes `n_sigma sqrt(l_i)` (major first)
/// and the major axis angle.
#[derive(Clone, Copy, Debug)]
struct Confidence {
    s1: f64,
    s2: f64,
    theta: f64,
}

/// A covariance that passed [`checked`]: its entries `[[a, b], [b, c]]` (the off-diagonal
/// averaged) and its eigenvalues `l1 >= l2 >= 0`.
#[derive(Clone, Copy, Debug)]
struct Checked {
    a: f64,
    b: f64,
    c: f64,
    l1: f64,
    l2: f64,
}

/// Checks `P_pos` and `n_sigma`: finite, symmetric up to rounding, positive semi-definite
/// (eq. 19 needs a covariance). The eigenvalues come from the closed form of
/// [`sym_eigen`] without the angle, so no trigonometric function is called here.
fn checked(P: &Matrix2<f64>, n_sigma: f64) -> Result<Checked, EllipseError> {
    if !P.iter().all(|x| x.is_finite()) {
        return Err(EllipseError::NonFinite {
            what: "covariance P_pos",
        });
    }
    if !(n_sigma.is_finite() && n_sigma > 0.0) {
        return Err(EllipseError::InvalidParameter {
            name: "n_sigma",
            value: n_sigma,
        });
    }
    let (p12, p21) = (P[(0, 1)], P[(1, 0)]);
    let big = P.amax();
    // Filters symmetrise only up to rounding; anything beyond a few ulps of the largest entry
    // is a real defect (e.g. a transposed product) and must be reported, not averaged away.
    if (p12 - p21).abs() > 1e-9 * big {
        return Err(EllipseError::NotSymmetric { p12, p21 });
    }
    let (a, b, c) = (P[(0, 0)], 0.5 * (p12 + p21), P[(1, 1)]);
    let m = 0.5 * (a + c);
    let d = (0.5 * (a - c)).hypot(b);
    let (l1, l2) = (m + d, m - d);
    // Finite entries near f64::MAX can still overflow the eigenvalues (a + c): refuse them
    // rather than return a NaN transform.
    if !l1.is_finite() {
        return Err(EllipseError::NonFinite {
            what: "eigenvalues of P_pos (overflow)",
        });
    }
    // A rank-deficient covariance comes out with l2 a rounding error below zero; clip that,
    // refuse a genuinely indefinite matrix.
    if l2 < -1e-12 * l1.abs().max(f64::MIN_POSITIVE) || l1 < 0.0 {
        return Err(EllipseError::NotPositiveSemidefinite { min_eigenvalue: l2 });
    }
    // Clip by shifting the diagonal, not only the eigenvalue: the entries then keep matching
    // the eigenvalues (l1 - l2, 0), with the same eigenvectors, so a transform built from the
    // entries is as positive definite as one built from the eigenvalues.
    let shift = l2.min(0.0);
    Ok(Checked {
        a: a - shift,
        b,
        c: c - shift,
        l1: l1 - shift,
        l2: l2 - shift,
    })
}

/// Checks `P_pos` and `n_sigma` and returns the semi-axes of the `n_sigma` region (eq. 19).
fn confidence(P: &Matrix2<f64>, n_sigma: f64) -> Result<Confidence, EllipseError> {
    let k = checked(P, n_sigma)?;
    let (_, _, theta) = sym_eigen(k.a, k.b, k.c);
    Ok(Confidence {
        s1: n_sigma * k.l1.sqrt(),
        s2: n_sigma * k.l2.sqrt(),
        theta,
    })
}

/// `U diag(m1, m2) U^T` with `U` the rotation by `theta`: a symmetric transform coaxial with
/// the confidence ellipse.
fn coaxial(theta: f64, m1: f64, m2: f64) -> Matrix2<f64> {
    let U = rot(theta);
    let M = U * Matrix2::new(m1, 0.0, 0.0, m2) * U.transpose();
    // Exact symmetry (rounding of the product leaves the off-diagonals an ulp apart).
    let o = 0.5 * (M[(0, 1)] + M[(1, 0)]);
    Matrix2::new(M[(0, 0)], o, o, M[(1, 1)])
}

fn check_offset(r_off: f64) -> Result<(), EllipseError> {
    if r_off.is_finite() && r_off >= 0.0 {
        Ok(())
    } else {
        Err(EllipseError::InvalidParameter {
            name: "r_off",
            value: r_off,
        })
    }
}

/// The loiter transform of eqs. (21)-(22), with errata 3 and 4: `S = n_sigma sqrtm(P_pos)`
/// (symmetric PSD square root), `S = U diag(s1, s2) U^T`, `M = U diag(s1 + r_off, s2 + r_off) U^T`,
/// to be used with `r_d = 1`.
///
/// The semi-axes of the resulting pattern are `n_sigma sqrt(eig(P_pos)) + r_off`. Because the
/// same offset is added to both axes, `M = S + r_off I`, and the square root of a 2x2
/// covariance has a closed form (Cayley-Hamilton: `R^2 - tr(R) R + det(R) I = 0` with
/// `R^2 = P`): `sqrtm(P) = (P + sqrt(l1 l2) I) / (sqrt(l1) + sqrt(l2))`. So no SVD, no angle and
/// no trigonometric function is needed here: this runs in every agent's step, where each
/// distinct function called costs its cold-cache misses (`docs/performance.md`). The eigenvector form
/// (`coaxial`) is the test's second formulation and builds the guaranteed pattern.
///
/// # Errors
/// [`EllipseError::NonFinite`], [`EllipseError::NotSymmetric`],
/// [`EllipseError::NotPositiveSemidefinite`] for a bad covariance;
/// [`EllipseError::InvalidParameter`] for `n_sigma <= 0` or `r_off < 0`;
/// [`EllipseError::SingularTransform`] for a singular covariance with `r_off = 0`.
pub fn loiter_transform(P_pos: &Matrix2<f64>, n_sigma: f64, r_off: f64) -> Result<Matrix2<f64>, EllipseError> {
    let k = checked(P_pos, n_sigma)?;
    check_offset(r_off)?;
    let (r1, r2) = (k.l1.sqrt(), k.l2.sqrt());
    if n_sigma * r2 + r_off <= 0.0 {
        return Err(EllipseError::SingularTransform);
    }
    let t = r1 + r2;
    // P = 0 has the square root 0 (and t = 0): the pattern is the circle of radius r_off.
    let (s11, s12, s22) = if t > 0.0 {
        let (det_r, g) = (r1 * r2, n_sigma / t);
        (g * (k.a + det_r), g * k.b, g * (k.c + det_r))
    } else {
        (0.0, 0.0, 0.0)
    };
    // One off-diagonal value for both entries: M is exactly symmetric.
    Ok(Matrix2::new(s11 + r_off, s12, s12, s22 + r_off))
}

/// Semi-axes of an ellipse, m, and the direction of the major one.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SemiAxes {
    /// Major semi-axis, m.
    pub major: f64,
    /// Minor semi-axis, m.
    pub minor: f64,
    /// Angle of the major axis from the x axis, rad in `[0, pi)`.
    pub angle: f64,
}

/// Semi-axes of the loiter pattern `x^T (M M^T)^-1 x = r_d^2` (eq. 10 with erratum 2): `r_d`
/// times the singular values of `M`, the major axis along `M`'s first left singular vector.
///
/// The singular values use the closed form for 2x2 matrices
/// `sigma_{1,2} = |q +- p|` with `q = |((a + d), (c - b))| / 2`, `p = |((a - d), (c + b))| / 2`,
/// which, unlike the eigenvalues of `M M^T`, does not square the condition number. The angle
/// comes from `M M^T`. For the Fig. 3 matrix this is 300 m x 150 m at 45 degrees. A non-finite
/// `M` gives NaN fields; a singular one a zero minor axis.
pub fn semi_axes(M: &Matrix2<f64>, r_d: f64) -> SemiAxes {
    let (a, b, c, d) = (M[(0, 0)], M[(0, 1)], M[(1, 0)], M[(1, 1)]);
    let q = 0.5 * (a + d).hypot(c - b);
    let p = 0.5 * (a - d).hypot(c + b);
    let A = M * M.transpose();
    let (_, _, angle) = sym_eigen(A[(0, 0)], 0.5 * (A[(0, 1)] + A[(1, 0)]), A[(1, 1)]);
    SemiAxes {
        major: r_d.abs() * (q + p),
        minor: r_d.abs() * (q - p).abs(),
        angle,
    }
}

/// The "Mahalanobis distance" of Fig. 5: `d_m = x_r^T (M M^T)^-1 x_r - r_d^2` (erratum 2).
/// Zero on the loiter pattern, negative inside it, positive outside.
///
/// # Errors
/// [`EllipseError::SingularTransform`] if `M` is singular or not finite.
pub fn mahalanobis_dm(M: &Matrix2<f64>, x_r: Vector2<f64>, r_d: f64) -> Result<f64, EllipseError> {
    let Minv = invert(M).ok_or(EllipseError::SingularTransform)?;
    Ok((Minv * x_r).norm_squared() - r_d * r_d)
}

/// Distance from the point `y` to the axis-aligned ellipse with semi-axes `e0 >= e1 >= 0`.
///
/// Eberly's robust method ("Distance from a point to an ellipse, an ellipsoid, or a
/// hyperellipsoid", 2013): reduce to the first quadrant by symmetry and bisect the monotone
/// secular equation for the Lagrange multiplier. Bisection is used deliberately: it cannot
/// diverge, and it stops when the bracket can no longer shrink in floating point. Degenerate
/// ellipses (a segment, a point) are handled explicitly.
fn point_ellipse_distance(e0: f64, e1: f64, y: Vector2<f64>) -> f64 {
    let (y0, y1) = (y.x.abs(), y.y.abs());
    if e0 == 0.0 {
        return y0.hypot(y1);
    }
    if e1 <= 1e-12 * e0 {
        // A segment [-e0, e0] on the x axis.
        return if y0 <= e0 { y1 } else { (y0 - e0).hypot(y1) };
    }
    if y1 > 0.0 {
        if y0 > 0.0 {
            let z0 = y0 / e0;
            let z1 = y1 / e1;
            let g = z0 * z0 + z1 * z1 - 1.0;
            if g == 0.0 {
                return 0.0;
            }
            let r0 = (e0 / e1) * (e0 / e1);
            let n0 = r0 * z0;
            let mut s0 = z1 - 1.0;
            let mut s1 = if g < 0.0 { 0.0 } else { n0.hypot(z1) - 1.0 };
            let mut s = 0.0;
            // ~1100 halvings exhaust the double range; the loop normally ends after ~60-100.
            for _ in 0..1200 {
                s = 0.5 * (s0 + s1);
                if s == s0 || s == s1 {
                    break;
                }
                let ratio0 = n0 / (s + r0);
                let ratio1 = z1 / (s + 1.0);
                let gs = ratio0 * ratio0 + ratio1 * ratio1 - 1.0;
                if gs > 0.0 {
                    s0 = s;
                } else if gs < 0.0 {
                    s1 = s;
                } else {
                    break;
                }
            }
            let x0 = r0 * y0 / (s + r0);
            let x1 = y1 / (s + 1.0);
            (x0 - y0).hypot(x1 - y1)
        } else {
            (y1 - e1).abs()
        }
    } else {
        // On the major axis: the nearest point is off-axis when y0 is close to the centre.
        let numer0 = e0 * y0;
        let denom0 = e0 * e0 - e1 * e1;
        if numer0 < denom0 {
            let xde0 = numer0 / denom0;
            let x0 = e0 * xde0;
            let x1 = e1 * (1.0 - xde0 * xde0).max(0.0).sqrt();
            (x0 - y0).hypot(x1)
        } else {
            (y0 - e0).abs()
        }
    }
}

/// Samples over half a turn of the pattern parameter (the curves are centrally symmetric).
const BOUNDARY_SAMPLES: usize = 512;

/// Minimum Euclidean distance between the `n_sigma` confidence ellipse of `P_pos` (eq. 19 with
/// erratum 3) and the loiter pattern `x^T (M M^T)^-1 x = r_d^2`, both centred on the estimate.
///
/// This is the true standoff clearance the pattern gives against the edge of the confidence
/// region (erratum 12), not the axis-wise `r_off` of eq. (22). It is unsigned: `0` when the
/// curves cross, and it does not say which curve is inside; for patterns built by this module
/// the pattern always encloses the confidence ellipse.
///
/// Numerically: the pattern is sampled at 512 parameter values over half a turn (the distance
/// is the same at `t` and `t + pi` because both curves are centrally symmetric), the exact
/// point-to-ellipse distance is evaluated at each, and every local minimum is refined by
/// golden-section search to about `1e-10` rad in the parameter. Accurate to rounding for any
/// pattern whose distance function has no feature narrower than half a degree in `t`.
///
/// # Errors
/// Those of the covariance checks ([`loiter_transform`]), [`EllipseError::NonFinite`] for a
/// non-finite `M`, [`EllipseError::InvalidParameter`] for a negative or non-finite `r_d`.
pub fn min_boundary_distance(
    P_pos: &Matrix2<f64>,
    n_sigma: f64,
    M: &Matrix2<f64>,
    r_d: f64,
) -> Result<f64, EllipseError> {
    let c = confidence(P_pos, n_sigma)?;
    if !M.iter().all(|x| x.is_finite()) {
        return Err(EllipseError::NonFinite { what: "transform M" });
    }
    if !(r_d.is_finite() && r_d >= 0.0) {
        return Err(EllipseError::InvalidParameter {
            name: "r_d",
            value: r_d,
        });
    }
    Ok(boundary_distance(&c, M, r_d))
}

/// [`min_boundary_distance`] after the input checks.
fn boundary_distance(c: &Confidence, M: &Matrix2<f64>, r_d: f64) -> f64 {
    // Express the pattern in the confidence ellipse's principal frame once.
    let A = rot(c.theta).transpose() * M * r_d;
    let d = |t: f64| point_ellipse_distance(c.s1, c.s2, A * Vector2::new(t.cos(), t.sin()));
    let n = BOUNDARY_SAMPLES;
    let step = std::f64::consts::PI / n as f64;
    // On the stack: this runs many times per step (the guaranteed pattern's bisection).
    let mut samples = [0.0; BOUNDARY_SAMPLES];
    for (k, v) in samples.iter_mut().enumerate() {
        *v = d(k as f64 * step);
    }
    let mut best = f64::INFINITY;
    for k in 0..n {
        let prev = samples[(k + n - 1) % n];
        let next = samples[(k + 1) % n];
        let here = samples[k];
        best = best.min(here);
        if here <= prev && here <= next {
            best = best.min(golden_min(&d, (k as f64 - 1.0) * step, (k as f64 + 1.0) * step));
        }
    }
    best
}

/// Golden-section minimisation of `f` on `[a, b]`; returns the smallest value seen.
fn golden_min(f: &impl Fn(f64) -> f64, mut a: f64, mut b: f64) -> f64 {
    let invphi = 0.5 * (5f64.sqrt() - 1.0);
    let mut x1 = b - invphi * (b - a);
    let mut x2 = a + invphi * (b - a);
    let (mut f1, mut f2) = (f(x1), f(x2));
    // (0.618)^50 * 2 step ~ 1e-10 * step: far below any effect on the distance.
    for _ in 0..50 {
        if f1 <= f2 {
            b = x2;
            x2 = x1;
            f2 = f1;
            x1 = b - invphi * (b - a);
            f1 = f(x1);
        } else {
            a = x1;
            x1 = x2;
            f1 = f2;
            x2 = a + invphi * (b - a);
            f2 = f(x2);
        }
    }
    f1.min(f2)
}

/// A loiter transform that really keeps `r_off` between the confidence ellipse and the
/// pattern (the fix for erratum 12): `M = U diag(s1 + c, s2 + c) U^T` with the smallest common
/// offset `c >= r_off` such that [`min_boundary_distance`] `>= r_off` (with `r_d = 1`).
///
/// Growing `c` grows the pattern monotonically (each one contains the previous), so the
/// clearance is monotone in `c` and bisection applies. At `c = r_off + (s1 - s2)` the pattern
/// contains the circle of radius `s1 + r_off`, which contains every point within `r_off` of the
/// confidence ellipse, so that is a valid upper bracket. The returned `M` is the upper end of
/// the final bracket, whose clearance was verified to be `>= r_off`. For a round covariance
/// (`s1 = s2`) this is exactly eq. (22).
///
/// # Errors
/// As [`loiter_transform`].
pub fn guaranteed_transform(P_pos: &Matrix2<f64>, n_sigma: f64, r_off: f64) -> Result<Matrix2<f64>, EllipseError> {
    let c = confidence(P_pos, n_sigma)?;
    check_offset(r_off)?;
    let build = |off: f64| coaxial(c.theta, c.s1 + off, c.s2 + off);
    let clearance = |off: f64| boundary_distance(&c, &build(off), 1.0);
    let mut lo = r_off;
    let mut hi = r_off + (c.s1 - c.s2);
    if clearance(lo) < r_off {
        // Bisection on the offset; stop at a relative width of 1e-12 of the pattern size.
        let tol = 1e-12 * (c.s1 + hi).max(f64::MIN_POSITIVE);
        for _ in 0..200 {
            if hi - lo <= tol {
                break;
            }
            let mid = 0.5 * (lo + hi);
            if clearance(mid) >= r_off {
                hi = mid;
            } else {
                lo = mid;
            }
        }
    } else {
        hi = lo;
    }
    if c.s2 + hi <= 0.0 {
        return Err(EllipseError::SingularTransform);
    }
    Ok(build(hi))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::{FRAC_PI_4, PI};

    fn fig3() -> Matrix2<f64> {
        Matrix2::new(212.13, -106.07, 212.13, 106.07)
    }

    #[test]
    fn fig3_matrix_is_300_by_150_at_45_degrees() {
        let s = semi_axes(&fig3(), 1.0);
        assert!((s.major - 300.0).abs() < 0.01, "{s:?}");
        assert!((s.minor - 150.0).abs() < 0.01, "{s:?}");
        assert!((s.angle - FRAC_PI_4).abs() < 1e-4, "{s:?}");
        // r_d scales the pattern.
        let s2 = semi_axes(&fig3(), 2.0);
        assert!((s2.major - 600.0).abs() < 0.02);
    }

    #[test]
    fn semi_axes_angle_is_in_range_and_points_along_major_axis() {
        for k in 0..24 {
            let th = k as f64 * PI / 12.0 - PI;
            let M = rot(th) * Matrix2::new(5.0, 0.0, 0.0, 2.0) * rot(0.7);
            let s = semi_axes(&M, 1.0);
            assert!((0.0..PI).contains(&s.angle));
            assert!((s.major - 5.0).abs() < 1e-12 && (s.minor - 2.0).abs() < 1e-12);
            // The point at `major` along `angle` lies on the pattern.
            let x = Vector2::new(s.angle.cos(), s.angle.sin()) * s.major;
            assert!(mahalanobis_dm(&M, x, 1.0).unwrap().abs() < 1e-12);
        }
    }

    #[test]
    fn loiter_transform_adds_offset_to_each_semi_axis() {
        let P = Matrix2::new(900.0, 300.0, 300.0, 400.0);
        let M = loiter_transform(&P, 3.0, 300.0).unwrap();
        let (l1, l2, th) = sym_eigen(900.0, 300.0, 400.0);
        let s = semi_axes(&M, 1.0);
        assert!((s.major - (3.0 * l1.sqrt() + 300.0)).abs() < 1e-9);
        assert!((s.minor - (3.0 * l2.sqrt() + 300.0)).abs() < 1e-9);
        assert!((s.angle - th).abs() < 1e-12);
        assert_eq!(M, M.transpose());
        // With no offset, M is the symmetric square root scaled by n_sigma: M^2 = 9 P.
        let S = loiter_transform(&P, 3.0, 0.0).unwrap();
        assert!((S * S - P * 9.0).norm() < 1e-9);
    }

    #[test]
    fn loiter_transform_rejects_bad_covariances() {
        let nan = Matrix2::new(f64::NAN, 0.0, 0.0, 1.0);
        assert!(matches!(
            loiter_transform(&nan, 3.0, 300.0),
            Err(EllipseError::NonFinite { .. })
        ));
        let asym = Matrix2::new(1.0, 0.5, 0.2, 1.0);
        assert!(matches!(
            loiter_transform(&asym, 3.0, 300.0),
            Err(EllipseError::NotSymmetric { .. })
        ));
        let indef = Matrix2::new(1.0, 2.0, 2.0, 1.0);
        assert!(matches!(
            loiter_transform(&indef, 3.0, 300.0),
            Err(EllipseError::NotPositiveSemidefinite { .. })
        ));
        let id = Matrix2::identity();
        assert!(matches!(
            loiter_transform(&id, 0.0, 300.0),
            Err(EllipseError::InvalidParameter { .. })
        ));
        assert!(matches!(
            loiter_transform(&id, 3.0, -1.0),
            Err(EllipseError::InvalidParameter { .. })
        ));
        // Rank-deficient covariance: fine with an offset, singular without.
        let rank1 = Matrix2::new(1.0, 1.0, 1.0, 1.0);
        let M = loiter_transform(&rank1, 3.0, 300.0).unwrap();
        assert!((semi_axes(&M, 1.0).minor - 300.0).abs() < 1e-9);
        assert_eq!(loiter_transform(&rank1, 3.0, 0.0), Err(EllipseError::SingularTransform));
        assert_eq!(
            loiter_transform(&Matrix2::zeros(), 3.0, 0.0),
            Err(EllipseError::SingularTransform)
        );
    }

    #[test]
    fn an_overflowing_covariance_is_refused_not_nan() {
        let P = Matrix2::new(1e308, 0.0, 0.0, 1e308);
        let want = Err(EllipseError::NonFinite {
            what: "eigenvalues of P_pos (overflow)",
        });
        assert_eq!(loiter_transform(&P, 3.0, 300.0), want);
        assert_eq!(guaranteed_transform(&P, 3.0, 300.0), want);
    }

    #[test]
    fn a_zero_covariance_gives_the_offset_circle() {
        let M = loiter_transform(&Matrix2::zeros(), 3.0, 300.0).unwrap();
        assert_eq!(M, Matrix2::identity() * 300.0);
        assert_eq!(
            loiter_transform(&Matrix2::zeros(), 3.0, 0.0),
            Err(EllipseError::SingularTransform)
        );
    }

    /// A covariance a rounding error short of PSD is accepted and clipped; the transform must
    /// still be positive definite, however small the offset.
    #[test]
    fn a_rounding_negative_eigenvalue_leaves_the_transform_positive_definite() {
        let P = Matrix2::new(1.0, 0.0, 0.0, -1e-13);
        let M = loiter_transform(&P, 3.0, 1e-14).unwrap();
        assert!(M.determinant() > 0.0 && M[(0, 0)] > 0.0, "{M}");
        assert!(
            (M[(0, 0)] - 3.0).abs() < 1e-12 && (M[(1, 1)] - 1e-14).abs() < 1e-15,
            "{M}"
        );
        let G = guaranteed_transform(&P, 3.0, 1e-14).unwrap();
        assert!(G.determinant() > 0.0, "{G}");
    }

    #[test]
    fn mahalanobis_dm_signs() {
        let M = fig3();
        let on = M * Vector2::new(0.6, 0.8);
        assert!(mahalanobis_dm(&M, on, 1.0).unwrap().abs() < 1e-12);
        assert!((mahalanobis_dm(&M, on * 2.0, 1.0).unwrap() - 3.0).abs() < 1e-12);
        assert!((mahalanobis_dm(&M, Vector2::zeros(), 1.0).unwrap() + 1.0).abs() < 1e-15);
        assert_eq!(
            mahalanobis_dm(&Matrix2::zeros(), on, 1.0),
            Err(EllipseError::SingularTransform)
        );
    }

    #[test]
    fn point_ellipse_distance_known_cases() {
        // Circle: distance is | |y| - r |.
        assert!((point_ellipse_distance(2.0, 2.0, Vector2::new(3.0, 4.0)) - 3.0).abs() < 1e-12);
        assert!((point_ellipse_distance(2.0, 2.0, Vector2::new(0.3, -0.4)) - 1.5).abs() < 1e-12);
        // Centre of an ellipse: the minor semi-axis.
        assert!((point_ellipse_distance(5.0, 1.0, Vector2::zeros()) - 1.0).abs() < 1e-15);
        // Segment and point.
        assert_eq!(point_ellipse_distance(5.0, 0.0, Vector2::new(2.0, -3.0)), 3.0);
        assert!((point_ellipse_distance(0.0, 0.0, Vector2::new(3.0, 4.0)) - 5.0).abs() < 1e-15);
    }

    /// Brute force: the minimum over dense samples of both curves.
    fn brute_distance(s1: f64, s2: f64, A: &Matrix2<f64>) -> f64 {
        let n = 4000;
        let inner: Vec<Vector2<f64>> = (0..n)
            .map(|k| {
                let t = 2.0 * PI * k as f64 / n as f64;
                Vector2::new(s1 * t.cos(), s2 * t.sin())
            })
            .collect();
        let mut best = f64::INFINITY;
        for k in 0..n {
            let t = 2.0 * PI * k as f64 / n as f64;
            let p = A * Vector2::new(t.cos(), t.sin());
            for q in &inner {
                best = best.min((p - q).norm());
            }
        }
        best
    }

    #[test]
    fn erratum_12_eq_22_leaves_only_258_m_and_guaranteed_reaches_300() {
        // Semi-axes 400 m x 50 m at n_sigma = 1, rotated 30 degrees to exercise the frames.
        let R = rot(PI / 6.0);
        let P = R * Matrix2::new(400.0 * 400.0, 0.0, 0.0, 50.0 * 50.0) * R.transpose();
        let M = loiter_transform(&P, 1.0, 300.0).unwrap();
        let d = min_boundary_distance(&P, 1.0, &M, 1.0).unwrap();
        assert!((d - 258.0).abs() < 1.0, "eq. (22) clearance {d}");
        let brute = brute_distance(400.0, 50.0, &(R.transpose() * M));
        assert!(d <= brute + 1e-9 && brute - d < 0.05, "refined {d}, brute {brute}");
        let G = guaranteed_transform(&P, 1.0, 300.0).unwrap();
        let dg = min_boundary_distance(&P, 1.0, &G, 1.0).unwrap();
        eprintln!(
            "erratum 12: eq. (22) clearance {d:.4} m (brute force {brute:.4} m); guaranteed {dg:.6} m with semi-axes {:?}",
            semi_axes(&G, 1.0)
        );
        assert!(dg >= 300.0, "guaranteed clearance {dg}");
        assert!(dg < 300.0 + 1e-6, "not the smallest offset: {dg}");
        let sg = semi_axes(&G, 1.0);
        // Coaxial with the covariance, and grown by the same amount on both axes.
        assert!((sg.angle - PI / 6.0).abs() < 1e-9);
        assert!(((sg.major - 400.0) - (sg.minor - 50.0)).abs() < 1e-6);
        assert!(sg.minor - 50.0 > 300.0);
    }

    #[test]
    fn round_covariance_needs_no_extra_offset() {
        let P = Matrix2::identity() * 100.0;
        let M = loiter_transform(&P, 3.0, 300.0).unwrap();
        let G = guaranteed_transform(&P, 3.0, 300.0).unwrap();
        assert!((M - G).norm() < 1e-9);
        let d = min_boundary_distance(&P, 3.0, &M, 1.0).unwrap();
        assert!((d - 300.0).abs() < 1e-9);
    }

    proptest! {
        /// The covariance pattern's semi-axes are n_sigma sqrt(eig) + r_off, along the
        /// covariance's eigenvectors, and the pattern encloses the confidence ellipse with a
        /// clearance no larger than r_off (equal for a circle).
        #[test]
        fn covariance_pattern_semi_axes(
            th in 0.0..PI, l1 in 1.0..1e5f64, ratio in 0.0..1.0f64,
            n_sigma in 1.0..4.0f64, r_off in 0.0..500.0f64,
        ) {
            let l2 = l1 * ratio;
            let R = rot(th);
            let P = R * Matrix2::new(l1, 0.0, 0.0, l2) * R.transpose();
            let P = (P + P.transpose()) * 0.5;
            prop_assume!(r_off > 0.0 || l2 > 1e-6 * l1);
            let M = loiter_transform(&P, n_sigma, r_off).unwrap();
            let s = semi_axes(&M, 1.0);
            prop_assert!((s.major - (n_sigma * l1.sqrt() + r_off)).abs() < 1e-7 * s.major);
            prop_assert!((s.minor - (n_sigma * l2.sqrt() + r_off)).abs() < 1e-7 * s.major);
            if s.major - s.minor > 1e-3 * s.major {
                let dth = (s.angle - th).abs();
                prop_assert!(dth.min(PI - dth) < 1e-6, "{} vs {}", s.angle, th);
            }
            let d = min_boundary_distance(&P, n_sigma, &M, 1.0).unwrap();
            prop_assert!(d <= r_off + 1e-7 * s.major);
        }

        /// The closed-form transform (Cayley-Hamilton square root) equals eq. (22) built
        /// literally from the eigenvectors, `U diag(s1 + r_off, s2 + r_off) U^T`, and squares
        /// back to `n_sigma^2 P` once the offset is taken off, over six decades of length
        /// (twelve of variance) and down to rank-deficient covariances.
        #[test]
        fn closed_form_equals_the_eigenvector_form(
            th in 0.0..PI, log_l1 in -6.0..6.0f64, ratio in 0.0..1.0f64,
            n_sigma in 0.5..4.0f64, r_off in 0.0..500.0f64,
        ) {
            let l1 = 10f64.powf(log_l1);
            let l2 = if ratio < 0.05 { 0.0 } else { l1 * ratio };
            let R = rot(th);
            let P = R * Matrix2::new(l1, 0.0, 0.0, l2) * R.transpose();
            let P = (P + P.transpose()) * 0.5;
            prop_assume!(r_off > 0.0 || l2 > 1e-6 * l1);
            let M = loiter_transform(&P, n_sigma, r_off).unwrap();
            let c = confidence(&P, n_sigma).unwrap();
            let literal = coaxial(c.theta, c.s1 + r_off, c.s2 + r_off);
            let scale = c.s1 + r_off;
            prop_assert!((M - literal).amax() <= 1e-12 * scale, "{M} vs {literal}");
            let S = M - Matrix2::identity() * r_off;
            let back = S * S;
            // Adding and taking off r_off rounds S by up to an ulp of the pattern's size.
            let tol = 1e-10 * n_sigma * n_sigma * l1 + 4.0 * f64::EPSILON * scale * c.s1;
            prop_assert!((back - P * (n_sigma * n_sigma)).amax() <= tol);
        }
    }
}
