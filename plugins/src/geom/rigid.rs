//! The least-squares rigid motion between paired points (Kabsch / Umeyama without scale),
//! the step of point-to-point ICP.

use nalgebra::{Matrix3, Vector3};

/// The rotation `r` and translation `t` minimising `Σ |r · a_i + t − b_i|²` over the pairs
/// `(a_i, b_i)`: SVD of the cross-covariance, with the sign fix that keeps `det r = +1`
/// (a reflection is never returned). `None` for fewer than 3 pairs, or when the points
/// are collinear or the SVD fails (the rotation is then not determined).
pub fn fit_rigid(pairs: &[([f64; 3], [f64; 3])]) -> Option<(Matrix3<f64>, Vector3<f64>)> {
    if pairs.len() < 3 {
        return None;
    }
    let n = pairs.len() as f64;
    let (mut ca, mut cb) = (Vector3::zeros(), Vector3::zeros());
    for (a, b) in pairs {
        ca += Vector3::from(*a);
        cb += Vector3::from(*b);
    }
    ca /= n;
    cb /= n;
    let mut h = Matrix3::zeros();
    for (a, b) in pairs {
        h += (Vector3::from(*a) - ca) * (Vector3::from(*b) - cb).transpose();
    }
    let svd = h.try_svd(true, true, 1e-12, 100)?;
    let (u, v_t) = (svd.u?, svd.v_t?);
    // Collinear (or coincident) points leave a rotation about their line free: the two
    // largest singular values must both be clearly non-zero.
    let mut s = [
        svd.singular_values[0],
        svd.singular_values[1],
        svd.singular_values[2],
    ];
    s.sort_by(|x, y| y.total_cmp(x));
    if !(s[0] > 0.0 && s[1] > 1e-9 * s[0]) {
        return None;
    }
    let v = v_t.transpose();
    let d = (v * u.transpose()).determinant().signum();
    let fix = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d));
    let r = v * fix * u.transpose();
    let t = cb - r * ca;
    r.iter().all(|x| x.is_finite()).then_some((r, t))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    fn cloud() -> Vec<[f64; 3]> {
        (0..40)
            .map(|i| {
                let f = i as f64;
                [(f * 0.37).sin(), (f * 0.73).cos() * 0.5, (f * 0.11) % 0.9]
            })
            .collect()
    }

    #[test]
    fn recovers_a_known_motion_exactly() {
        let r0 = *Rotation3::from_euler_angles(0.3, -0.5, 2.0).matrix();
        let t0 = Vector3::new(0.1, -2.0, 0.5);
        let pairs: Vec<_> = cloud()
            .into_iter()
            .map(|a| (a, (r0 * Vector3::from(a) + t0).into()))
            .collect();
        let (r, t) = fit_rigid(&pairs).unwrap();
        assert!((r - r0).abs().max() < 1e-12, "{r} vs {r0}");
        assert!((t - t0).abs().max() < 1e-12);
    }

    #[test]
    fn a_mirror_image_gives_a_rotation_not_a_reflection() {
        let pairs: Vec<_> = cloud()
            .into_iter()
            .map(|a| (a, [a[0], a[1], -a[2]]))
            .collect();
        let (r, _) = fit_rigid(&pairs).unwrap();
        assert!((r.determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn undetermined_cases_give_none() {
        assert!(fit_rigid(&[([0.0; 3], [1.0; 3]); 2]).is_none());
        let line: Vec<_> = (0..10)
            .map(|i| ([i as f64, 0.0, 0.0], [i as f64, 1.0, 0.0]))
            .collect();
        assert!(fit_rigid(&line).is_none());
    }
}
