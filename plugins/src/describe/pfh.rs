//! The PFH pair feature shared by VFH and FPFH (`algorithms.md` §0), computed in `f32`
//! in the order PCL 1.13 computes it (Eigen's SSE `Vector4f` dot products sum as
//! `(x·x' + z·z') + y·y'`), so that bin decisions agree with PCL's to the last bit in
//! practically every case.

/// `f32` 3-vector.
pub(crate) type V3 = [f32; 3];

/// Dot product summed as Eigen's SSE reduction of a `Vector4f` with `w = 0` does.
#[inline]
pub(crate) fn dot(a: V3, b: V3) -> f32 {
    (a[0] * b[0] + a[2] * b[2]) + a[1] * b[1]
}

/// `a − b`.
#[inline]
pub(crate) fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// Cross product.
#[inline]
pub(crate) fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// The pair feature `(f1, f2, f3, f4)` of the oriented points `(p1, n1)` and `(p2, n2)`
/// as PCL's `computePairFeatures`: `f1 ∈ [−π, π]` (atan2 of `n2` in the Darboux frame),
/// `f2, f3 ∈ [−1, 1]`, `f4` the distance. `None` when the points coincide or `d × u`
/// vanishes (PCL rejects the pair). The normals are used as given (not renormalised).
#[inline]
pub fn pair_features(p1: V3, n1: V3, p2: V3, n2: V3) -> Option<[f32; 4]> {
    let mut d = sub(p2, p1);
    let f4 = dot(d, d).sqrt();
    if f4 == 0.0 {
        return None;
    }
    let (mut u, mut n2c) = (n1, n2);
    let angle1 = dot(n1, d) / f4;
    let angle2 = dot(n2, d) / f4;
    // PCL compares acos(|a1|) > acos(|a2|); acos is decreasing, so a clear gap between
    // |a1| and |a2| decides it without the two acos calls (exactly as PCL would).
    let (b1, b2) = (angle1.abs(), angle2.abs());
    let swap = if (b1 - b2).abs() > 1e-5 * b1.max(b2) {
        b1 < b2
    } else {
        b1.acos() > b2.acos()
    };
    let f3 = if swap {
        u = n2;
        n2c = n1;
        d = [-d[0], -d[1], -d[2]];
        -angle2
    } else {
        angle1
    };
    let mut v = cross(d, u);
    let v_norm = dot(v, v).sqrt();
    if v_norm == 0.0 {
        return None;
    }
    v = [v[0] / v_norm, v[1] / v_norm, v[2] / v_norm];
    let w = cross(u, v);
    let f2 = dot(v, n2c);
    let f1 = dot(w, n2c).atan2(dot(u, n2c));
    Some([f1, f2, f3, f4])
}

/// PCL's `d_pi_`: `1 / (2π)` rounded to `f32`.
pub(crate) const D_PI: f32 = 1.0 / (2.0 * std::f32::consts::PI);

/// Bin of an angle `f ∈ [−π, π]` among `bins`, as PCL computes it (in `f64`, clamped).
#[inline]
pub(crate) fn angle_bin(f: f32, bins: usize) -> usize {
    clamp_bin(
        bins as f64 * ((f as f64 + std::f64::consts::PI) * D_PI as f64),
        bins,
    )
}

/// Bin of a cosine `f ∈ [−1, 1]` among `bins`, as PCL's FPFH computes it.
#[inline]
pub(crate) fn unit_bin(f: f32, bins: usize) -> usize {
    clamp_bin(bins as f64 * ((f as f64 + 1.0) * 0.5), bins)
}

/// `floor(raw)` clamped to `[0, bins − 1]` (NaN goes to bin 0, as the C++ cast then clamp
/// does on x86). Truncation equals floor for the non-negative values that are kept.
#[inline]
pub(crate) fn clamp_bin(raw: f64, bins: usize) -> usize {
    if raw.is_nan() || raw < 0.0 {
        0
    } else {
        (raw as usize).min(bins - 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coincident_points_and_parallel_normals_are_rejected() {
        assert!(pair_features([0.0; 3], [0.0, 0.0, 1.0], [0.0; 3], [0.0, 0.0, 1.0]).is_none());
        // d parallel to u: d × u = 0.
        assert!(
            pair_features([0.0; 3], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]).is_none()
        );
    }

    #[test]
    fn coplanar_parallel_normals_give_zero_angles() {
        let f = pair_features([0.0; 3], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0])
            .expect("valid pair");
        assert!(f[0].abs() < 1e-6 && f[1].abs() < 1e-6 && f[2].abs() < 1e-6);
        assert!((f[3] - 1.0).abs() < 1e-6);
    }

    #[test]
    fn features_stay_in_range_and_swap_is_symmetric() {
        let p1 = [0.1, -0.2, 0.3];
        let n1 = [0.6, 0.0, 0.8];
        let p2 = [0.4, 0.1, 0.2];
        let n2 = [0.0, 0.6, -0.8];
        let a = pair_features(p1, n1, p2, n2).expect("valid");
        let b = pair_features(p2, n2, p1, n1).expect("valid");
        for k in 0..4 {
            assert!((a[k] - b[k]).abs() < 1e-5, "{a:?} vs {b:?}");
        }
        assert!(a[0].abs() <= std::f32::consts::PI && a[1].abs() <= 1.0 && a[2].abs() <= 1.0);
    }

    #[test]
    fn bins_clamp() {
        assert_eq!(angle_bin(-std::f32::consts::PI, 45), 0);
        assert_eq!(angle_bin(std::f32::consts::PI, 45), 44);
        assert_eq!(angle_bin(0.0, 45), 22);
        assert_eq!(unit_bin(1.0, 11), 10);
        assert_eq!(unit_bin(-1.0, 11), 0);
        assert_eq!(clamp_bin(f64::NAN, 11), 0);
    }
}
