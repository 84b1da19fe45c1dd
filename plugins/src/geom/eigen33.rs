//! The smallest eigenpair of a symmetric 3 × 3 matrix in closed form, as PCL's `eigen33`:
//! the eigenvalues are the roots of the characteristic cubic (trigonometric solution on
//! the matrix scaled by its largest entry), the eigenvector the largest cross product of
//! two rows of `A − λI`.
//!
//! Written by hand for speed: nalgebra's iterative `SymmetricEigen` took 0.35 µs a point,
//! a third of the normals' time once the neighbour search was fast (measured on PCL's
//! 2,000-point pipe at k = 30); this takes about a tenth of that.

use nalgebra::{Matrix3, Vector3};

/// The three eigenvalues of the symmetric `m`, ascending (roots of
/// `λ³ − c2 λ² + c1 λ − c0`, clamped at 0 as a covariance's are).
fn roots(m: &Matrix3<f64>) -> [f64; 3] {
    let (a00, a01, a02) = (m[(0, 0)], m[(0, 1)], m[(0, 2)]);
    let (a11, a12, a22) = (m[(1, 1)], m[(1, 2)], m[(2, 2)]);
    let c0 = a00 * a11 * a22 + 2.0 * a01 * a02 * a12
        - a00 * a12 * a12
        - a11 * a02 * a02
        - a22 * a01 * a01;
    let c1 = a00 * a11 - a01 * a01 + a00 * a22 - a02 * a02 + a11 * a22 - a12 * a12;
    let c2 = a00 + a11 + a22;
    // A zero root: the other two solve λ² − c2 λ + c1 = 0.
    let quadratic = |c2: f64, c1: f64| {
        let d = (c2 * c2 - 4.0 * c1).max(0.0).sqrt();
        [0.0, 0.5 * (c2 - d), 0.5 * (c2 + d)]
    };
    if c0.abs() < f64::EPSILON {
        return quadratic(c2, c1);
    }
    let c2_3 = c2 / 3.0;
    let a_3 = ((c1 - c2 * c2_3) / 3.0).min(0.0);
    let half_b = 0.5 * (c0 + c2_3 * (2.0 * c2_3 * c2_3 - c1));
    let q = (half_b * half_b + a_3 * a_3 * a_3).min(0.0);
    let rho = (-a_3).sqrt();
    let theta = (-q).sqrt().atan2(half_b) / 3.0;
    let (sin, cos) = theta.sin_cos();
    let s3 = 3f64.sqrt();
    let mut r = [
        c2_3 + 2.0 * rho * cos,
        c2_3 - rho * (cos + s3 * sin),
        c2_3 - rho * (cos - s3 * sin),
    ];
    r.sort_by(f64::total_cmp);
    if r[0] <= 0.0 {
        return quadratic(c2, c1);
    }
    r
}

/// The smallest eigenvalue of the symmetric (covariance) matrix `m` and its unit
/// eigenvector, the component of largest magnitude positive (as [`super::sorted_eigen`]
/// fixes signs). `None` when `m` is zero or not finite, or the eigenvector is undefined
/// (the two smallest eigenvalues equal: a line or a point).
pub fn smallest_eigen(m: &Matrix3<f64>) -> Option<(f64, Vector3<f64>)> {
    let scale = m.amax();
    if !(scale.is_finite() && scale > 0.0) {
        return None;
    }
    let s = m / scale;
    let value = roots(&s)[0];
    let mut a = s;
    for i in 0..3 {
        a[(i, i)] -= value;
    }
    let (r0, r1, r2) = (
        a.row(0).transpose(),
        a.row(1).transpose(),
        a.row(2).transpose(),
    );
    let crosses = [r0.cross(&r1), r0.cross(&r2), r1.cross(&r2)];
    let best = crosses
        .iter()
        .max_by(|x, y| x.norm_squared().total_cmp(&y.norm_squared()))?;
    let len = best.norm();
    if !(len.is_finite() && len > 0.0) {
        return None;
    }
    let mut v = best / len;
    let big = (0..3).max_by(|&i, &j| v[i].abs().total_cmp(&v[j].abs()))?;
    if v[big] < 0.0 {
        v = -v;
    }
    Some((value * scale, v))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn agrees_with_the_iterative_solver() {
        let mut state = 5u64;
        let mut next = || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let mut worst = (0f64, 0f64);
        for case in 0..20_000 {
            // Covariances of random point sets: flat, thin and round, scales 1e-6..1e2.
            let flat = [1.0, 0.3 + next().abs(), [1e-6, 1e-3, 0.1, 1.0][case % 4]];
            let scale = 10f64.powi((case % 9) as i32 - 6);
            let pts: Vec<Vector3<f64>> = (0..12)
                .map(|_| Vector3::new(next() * flat[0], next() * flat[1], next() * flat[2]))
                .collect();
            let rot = nalgebra::Rotation3::from_euler_angles(next() * 6.0, next() * 6.0, next());
            let pts: Vec<Vector3<f64>> = pts.iter().map(|p| rot * p * scale).collect();
            let mean = pts.iter().sum::<Vector3<f64>>() / 12.0;
            let cov = pts
                .iter()
                .map(|p| (p - mean) * (p - mean).transpose())
                .sum::<Matrix3<f64>>()
                / 12.0;
            let (values, vectors) = super::super::sorted_eigen(&cov);
            let (value, v) = smallest_eigen(&cov).unwrap();
            let trace = cov.trace();
            worst.0 = worst.0.max((value - values[0]).abs() / trace);
            let want = vectors.column(0);
            // Compare directions only where the smallest eigenvalue is well separated.
            if values[1] - values[0] > 1e-3 * trace {
                worst.1 = worst.1.max(v.cross(&want).norm());
            }
        }
        assert!(
            worst.0 < 1e-12,
            "eigenvalue error {:e} of the trace",
            worst.0
        );
        assert!(worst.1 < 1e-6, "eigenvector error {:e} rad", worst.1);
    }

    #[test]
    fn degenerate_matrices() {
        assert!(smallest_eigen(&Matrix3::zeros()).is_none());
        assert!(smallest_eigen(&Matrix3::from_element(f64::NAN)).is_none());
        // A plane z = 0: normal ±z, eigenvalue 0.
        let (value, v) =
            smallest_eigen(&Matrix3::from_diagonal(&Vector3::new(2.0, 1.0, 0.0))).unwrap();
        assert_eq!(value, 0.0);
        assert_eq!(v, Vector3::new(0.0, 0.0, 1.0));
        // A line along x: the two smallest eigenvalues equal, no unique normal (callers
        // fall back on the iterative solver's arbitrary pick).
        assert!(smallest_eigen(&Matrix3::from_diagonal(&Vector3::new(1.0, 0.0, 0.0))).is_none());
        // Isotropic: any direction is an eigenvector; none is picked.
        assert!(smallest_eigen(&Matrix3::identity()).is_none());
    }
}
