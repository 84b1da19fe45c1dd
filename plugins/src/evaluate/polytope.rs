//! Oriented boxes as convex polytopes: exact intersection volume and 3-D IoU, and the
//! corner-based accuracy of the bin-picking segmentation study over the box's 48
//! symmetric corner correspondences.
//!
//! The intersection of boxes `A` and `B` is `A` clipped in turn by the six half-spaces of
//! `B`. A polytope is kept as its faces (convex polygons wound counter-clockwise seen
//! from outside); each clip cuts every face with Sutherland–Hodgman and closes the cut
//! with a cap polygon on the plane. The volume is the divergence-theorem sum of the
//! faces' fan tetrahedra. All of it is done relative to `A`'s centre, in `f64`.

use flow_core::prelude::Obb;

type V3 = [f64; 3];

fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
fn scale(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn norm(a: V3) -> f64 {
    dot(a, a).sqrt()
}

/// A box's half-axes `extent_i / 2 · axis_i`, made right-handed (the last axis flipped if
/// the rotation is a reflection; the box is the same set of points either way).
fn half_axes(b: &Obb) -> [V3; 3] {
    let r = &b.rotation;
    let mut axes = [0usize, 1, 2].map(|j| {
        let col = column(r, j);
        let n = norm(col);
        let unit = if n > 0.0 { scale(col, 1.0 / n) } else { col };
        scale(unit, b.extent[j].abs() / 2.0)
    });
    if dot(cross(axes[0], axes[1]), axes[2]) < 0.0 {
        axes[2] = scale(axes[2], -1.0);
    }
    axes
}

/// Column `j` of a row-major matrix.
fn column(r: &[[f64; 3]; 3], j: usize) -> V3 {
    [r[0][j], r[1][j], r[2][j]]
}

/// Volume of a box (product of its sides).
pub fn box_volume(b: &Obb) -> f64 {
    b.extent.iter().map(|e| e.abs()).product()
}

/// Whether every number of the box is finite.
pub fn is_finite(b: &Obb) -> bool {
    b.center.iter().all(|v| v.is_finite())
        && b.extent.iter().all(|v| v.is_finite())
        && b.rotation.iter().flatten().all(|v| v.is_finite())
}

/// The 8 corners of a box; corner `k` has sign `+` on axis `i` when bit `i` of `k` is set.
pub fn corners(b: &Obb) -> [V3; 8] {
    let r = &b.rotation;
    let mut out = [[0.0; 3]; 8];
    for (k, c) in out.iter_mut().enumerate() {
        let mut p = b.center;
        for (i, e) in b.extent.iter().enumerate() {
            let s = if k >> i & 1 == 1 { 0.5 } else { -0.5 };
            p = add(p, scale(column(r, i), s * e));
        }
        *c = p;
    }
    out
}

/// A convex polytope as its faces, each wound counter-clockwise seen from outside.
#[derive(Clone, Debug)]
struct Polytope {
    faces: Vec<Vec<V3>>,
}

impl Polytope {
    /// The box `b`, with coordinates relative to `origin`.
    fn from_box(b: &Obb, origin: V3) -> Polytope {
        let a = half_axes(b);
        let c = sub(b.center, origin);
        let corner = |s: [f64; 3]| {
            let mut p = c;
            for i in 0..3 {
                p = add(p, scale(a[i], s[i]));
            }
            p
        };
        let mut faces = Vec::with_capacity(6);
        for i in 0..3 {
            let (j, k) = ((i + 1) % 3, (i + 2) % 3);
            for side in [1.0, -1.0] {
                // Around axis i, the order (j, k): (-,-), (+,-), (+,+), (-,+) is
                // counter-clockwise seen from +axis_i because axis_j × axis_k = axis_i.
                let mut face: Vec<V3> = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
                    .iter()
                    .map(|&(sj, sk)| {
                        let mut s = [0.0; 3];
                        s[i] = side;
                        s[j] = sj;
                        s[k] = sk;
                        corner(s)
                    })
                    .collect();
                if side < 0.0 {
                    face.reverse();
                }
                faces.push(face);
            }
        }
        Polytope { faces }
    }

    /// Keeps the part where `n · x ≤ d` (`n` a unit vector); `eps` is the distance under
    /// which a vertex counts as on the plane.
    fn clip(&mut self, n: V3, d: f64, eps: f64) {
        let outside = self.faces.iter().flatten().any(|&v| dot(n, v) - d > eps);
        if !outside {
            return;
        }
        let mut section: Vec<V3> = Vec::new();
        let mut faces = Vec::with_capacity(self.faces.len() + 1);
        for face in &self.faces {
            let mut kept: Vec<V3> = Vec::with_capacity(face.len() + 1);
            for (idx, &p) in face.iter().enumerate() {
                let q = face[(idx + 1) % face.len()];
                let dp = dot(n, p) - d;
                let dq = dot(n, q) - d;
                let p_in = dp <= eps;
                let q_in = dq <= eps;
                if p_in {
                    kept.push(p);
                    if dp.abs() <= eps {
                        section.push(p);
                    }
                }
                if p_in != q_in && (dp.abs() > eps && dq.abs() > eps) {
                    let t = dp / (dp - dq);
                    let x = add(p, scale(sub(q, p), t));
                    kept.push(x);
                    section.push(x);
                }
            }
            if kept.len() >= 3 {
                faces.push(kept);
            }
        }
        if let Some(cap) = cap_polygon(section, n, eps) {
            faces.push(cap);
        }
        self.faces = faces;
    }

    /// Volume by the divergence theorem (fan tetrahedra from the origin).
    fn volume(&self) -> f64 {
        let mut six_v = 0.0;
        for face in &self.faces {
            let v0 = face[0];
            for w in face[1..].windows(2) {
                six_v += dot(v0, cross(w[0], w[1]));
            }
        }
        (six_v / 6.0).max(0.0)
    }
}

/// The cap closing a cut: the section points, deduplicated and ordered counter-clockwise
/// seen from the `n` side (the cap's outward normal is `n`).
fn cap_polygon(points: Vec<V3>, n: V3, eps: f64) -> Option<Vec<V3>> {
    let mut uniq: Vec<V3> = Vec::with_capacity(points.len());
    for p in points {
        if !uniq.iter().any(|q| norm(sub(p, *q)) <= eps * 4.0) {
            uniq.push(p);
        }
    }
    if uniq.len() < 3 {
        return None;
    }
    let centre = scale(
        uniq.iter().fold([0.0; 3], |s, p| add(s, *p)),
        1.0 / uniq.len() as f64,
    );
    // A basis (u, w) of the plane with u × w = n.
    let helper = if n[0].abs() < 0.9 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 1.0, 0.0]
    };
    let u = cross(helper, n);
    let u = scale(u, 1.0 / norm(u));
    let w = cross(n, u);
    let mut keyed: Vec<(f64, V3)> = uniq
        .into_iter()
        .map(|p| {
            let r = sub(p, centre);
            (dot(r, w).atan2(dot(r, u)), p)
        })
        .collect();
    keyed.sort_by(|a, b| a.0.total_cmp(&b.0));
    Some(keyed.into_iter().map(|(_, p)| p).collect())
}

/// Volume of the intersection of two oriented boxes, exact up to rounding.
pub fn intersection_volume(a: &Obb, b: &Obb) -> f64 {
    if !is_finite(a) || !is_finite(b) || box_volume(a) <= 0.0 || box_volume(b) <= 0.0 {
        return 0.0;
    }
    let origin = a.center;
    let size = a
        .extent
        .iter()
        .chain(b.extent.iter())
        .fold(0.0f64, |m, e| m.max(e.abs()));
    let eps = size * 1e-9;
    let mut poly = Polytope::from_box(a, origin);
    let cb = sub(b.center, origin);
    for axis in half_axes(b) {
        let half = norm(axis);
        if half <= 0.0 {
            return 0.0;
        }
        let n = scale(axis, 1.0 / half);
        let centre_along = dot(n, cb);
        poly.clip(n, centre_along + half, eps);
        poly.clip(scale(n, -1.0), -centre_along + half, eps);
        if poly.faces.len() < 4 {
            return 0.0;
        }
    }
    poly.volume().min(box_volume(a)).min(box_volume(b))
}

/// 3-D intersection over union of two oriented boxes; `None` when either box has no
/// volume or a non-finite number.
pub fn iou(a: &Obb, b: &Obb) -> Option<f64> {
    let (va, vb) = (box_volume(a), box_volume(b));
    if !is_finite(a) || !is_finite(b) || va <= 0.0 || vb <= 0.0 {
        return None;
    }
    let inter = intersection_volume(a, b);
    let union = va + vb - inter;
    (union > 0.0).then(|| (inter / union).clamp(0.0, 1.0))
}

/// The best pairing of two boxes' corners over the 48 symmetries of a box.
#[derive(Clone, Debug, PartialEq)]
pub struct CornerMatch {
    /// Distance of each pair of corners, metres (in the order of the first box's corners).
    pub distances: [f64; 8],
    /// The symmetry: predicted axis `perm[i]`, with sign `signs[i]`, pairs true axis `i`.
    pub perm: [usize; 3],
    /// Signs of the symmetry, `±1`.
    pub signs: [f64; 3],
}

impl CornerMatch {
    /// Mean corner distance.
    pub fn mean_distance(&self) -> f64 {
        self.distances.iter().sum::<f64>() / 8.0
    }

    /// Per-corner accuracies `2^(−d/unit)`.
    pub fn corner_accuracies(&self, unit: f64) -> [f64; 8] {
        self.distances.map(|d| (-d / unit).exp2())
    }

    /// The geometric mean of the per-corner accuracies, `2^(−mean d / unit)`, in `[0, 1]`.
    pub fn accuracy(&self, unit: f64) -> f64 {
        (-self.mean_distance() / unit).exp2()
    }
}

/// The 6 permutations of three axes.
const PERMS: [[usize; 3]; 6] = [
    [0, 1, 2],
    [0, 2, 1],
    [1, 0, 2],
    [1, 2, 0],
    [2, 0, 1],
    [2, 1, 0],
];

/// Pairs the corners of `truth` and `pred` by the symmetry of the box (one of 6 axis
/// permutations × 8 sign flips) that minimises the summed corner distance, searched
/// exhaustively: true corner with signs `s` pairs the predicted corner with signs
/// `s'_{perm[i]} = signs[i] · s_i`. Every one of the 48 is a bijection of the corners
/// that keeps edges on edges; the identity comes first and wins ties.
pub fn match_corners(truth: &Obb, pred: &Obb) -> CornerMatch {
    let t = corners(truth);
    let p = corners(pred);
    let mut best: Option<(f64, CornerMatch)> = None;
    for perm in PERMS {
        for flip in 0..8usize {
            let signs = [0, 1, 2].map(|i| if flip >> i & 1 == 1 { -1.0 } else { 1.0 });
            let mut distances = [0.0; 8];
            for (k, d) in distances.iter_mut().enumerate() {
                let mut q = 0usize;
                for i in 0..3 {
                    let s = if k >> i & 1 == 1 { 1.0 } else { -1.0 };
                    if s * signs[i] > 0.0 {
                        q |= 1 << perm[i];
                    }
                }
                *d = norm(sub(t[k], p[q]));
            }
            let total: f64 = distances.iter().sum();
            if best.as_ref().is_none_or(|(b, _)| total < *b) {
                best = Some((
                    total,
                    CornerMatch {
                        distances,
                        perm,
                        signs,
                    },
                ));
            }
        }
    }
    best.map(|(_, m)| m).unwrap_or(CornerMatch {
        distances: [f64::INFINITY; 8],
        perm: [0, 1, 2],
        signs: [1.0; 3],
    })
}

/// Angle in degrees between the true box's axes and the predicted box's axes paired as
/// `m` says (the rotation taking one signed frame to the other). For the improper
/// pairings (reflections), the angle of the nearest rotation, flipping the smallest
/// true axis, is reported.
pub fn pairing_angle_deg(truth: &Obb, pred: &Obb, m: &CornerMatch) -> f64 {
    let col = |b: &Obb, j: usize| {
        let c = column(&b.rotation, j);
        let n = norm(c);
        if n > 0.0 { scale(c, 1.0 / n) } else { c }
    };
    let t = [0, 1, 2].map(|i| col(truth, i));
    let mut p = [0, 1, 2].map(|i| scale(col(pred, m.perm[i]), m.signs[i]));
    let det_t = dot(cross(t[0], t[1]), t[2]);
    let det_p = dot(cross(p[0], p[1]), p[2]);
    if det_t * det_p < 0.0 {
        let smallest = (0..3)
            .min_by(|&a, &b| truth.extent[a].abs().total_cmp(&truth.extent[b].abs()))
            .unwrap_or(2);
        p[smallest] = scale(p[smallest], -1.0);
    }
    // trace(Tᵀ P) = Σ t_i · p_i = 1 + 2 cos θ.
    let tr: f64 = (0..3).map(|i| dot(t[i], p[i])).sum();
    ((tr - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

/// Mean absolute difference of the side lengths, paired as `m` says, metres.
pub fn pairing_extent_error(truth: &Obb, pred: &Obb, m: &CornerMatch) -> f64 {
    (0..3)
        .map(|i| (truth.extent[i].abs() - pred.extent[m.perm[i]].abs()).abs())
        .sum::<f64>()
        / 3.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    const I3: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

    fn obb(center: V3, extent: V3, rotation: [[f64; 3]; 3]) -> Obb {
        Obb {
            center,
            extent,
            rotation,
        }
    }

    /// Row-major rotation from roll/pitch/yaw-like angles (Rz · Ry · Rx).
    fn rot(ax: f64, ay: f64, az: f64) -> [[f64; 3]; 3] {
        let (sx, cx) = ax.sin_cos();
        let (sy, cy) = ay.sin_cos();
        let (sz, cz) = az.sin_cos();
        let rx = [[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]];
        let ry = [[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]];
        let rz = [[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]];
        mul(rz, mul(ry, rx))
    }

    fn mul(a: [[f64; 3]; 3], b: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
        let mut c = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                c[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
            }
        }
        c
    }

    fn inside(b: &Obb, p: V3) -> bool {
        let r = sub(p, b.center);
        (0..3).all(|j| dot(r, column(&b.rotation, j)).abs() <= b.extent[j] / 2.0)
    }

    /// Monte-Carlo IoU: uniform samples in the bounding cube of both boxes.
    fn monte_carlo_iou(a: &Obb, b: &Obb, n: usize, seed: u64) -> f64 {
        let ca = corners(a);
        let cb = corners(b);
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in ca.iter().chain(cb.iter()) {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let mut r = flow_core::seed::rng(seed);
        let (mut both, mut either) = (0usize, 0usize);
        for _ in 0..n {
            let p = [0, 1, 2].map(|k| lo[k] + r.random::<f64>() * (hi[k] - lo[k]));
            let (ia, ib) = (inside(a, p), inside(b, p));
            both += usize::from(ia && ib);
            either += usize::from(ia || ib);
        }
        both as f64 / either as f64
    }

    #[test]
    fn identical_boxes_give_iou_one_and_full_accuracy() {
        for r in [I3, rot(0.3, -0.7, 1.1)] {
            let b = obb([0.1, -0.2, 0.5], [0.1, 0.06, 0.03], r);
            let v = iou(&b, &b).unwrap();
            assert!((v - 1.0).abs() < 1e-9, "iou {v}");
            let m = match_corners(&b, &b);
            assert_eq!(m.accuracy(0.01), 1.0);
            assert_eq!(m.perm, [0, 1, 2]);
            assert!(pairing_angle_deg(&b, &b, &m) < 1e-6);
        }
    }

    #[test]
    fn axis_aligned_iou_matches_hand_computation() {
        // A: [0,2]×[0,2]×[0,2] (volume 8); B: [1,4]×[1,2]×[-1,1] (volume 6).
        // Overlap [1,2]×[1,2]×[0,1] = 1; union 8 + 6 − 1 = 13.
        let a = obb([1.0, 1.0, 1.0], [2.0, 2.0, 2.0], I3);
        let b = obb([2.5, 1.5, 0.0], [3.0, 1.0, 2.0], I3);
        assert!((intersection_volume(&a, &b) - 1.0).abs() < 1e-12);
        assert!((iou(&a, &b).unwrap() - 1.0 / 13.0).abs() < 1e-12);
        // Disjoint and touching boxes overlap by nothing.
        let far = obb([5.0, 1.0, 1.0], [2.0, 2.0, 2.0], I3);
        assert_eq!(iou(&a, &far), Some(0.0));
        let touching = obb([3.0, 1.0, 1.0], [2.0, 2.0, 2.0], I3);
        assert!(iou(&a, &touching).unwrap() < 1e-9);
        // A box inside another: IoU is the volume ratio.
        let small = obb([1.0, 1.0, 1.0], [1.0, 1.0, 1.0], I3);
        assert!((iou(&a, &small).unwrap() - 1.0 / 8.0).abs() < 1e-12);
        // Shared faces (B the upper half of A) stay exact.
        let half = obb([1.0, 1.0, 1.5], [2.0, 2.0, 1.0], I3);
        assert!((iou(&a, &half).unwrap() - 0.5).abs() < 1e-12);
    }

    #[test]
    fn a_box_turned_45_degrees_about_z_matches_the_octagon_area() {
        // Unit square turned 45° about its centre: the overlap is a regular octagon of
        // area 2(√2 − 1); height 1, so the volume is the same number.
        let a = obb([0.0; 3], [1.0; 3], I3);
        let b = obb(
            [0.0; 3],
            [1.0; 3],
            rot(0.0, 0.0, std::f64::consts::FRAC_PI_4),
        );
        let expected = 2.0 * (2f64.sqrt() - 1.0);
        assert!((intersection_volume(&a, &b) - expected).abs() < 1e-12);
        let i = expected / (2.0 - expected);
        assert!((iou(&a, &b).unwrap() - i).abs() < 1e-12);
    }

    #[test]
    fn rotated_boxes_agree_with_monte_carlo() {
        let cases = [
            (
                obb([0.0, 0.0, 0.0], [0.1, 0.06, 0.03], rot(0.2, 0.1, 0.4)),
                obb([0.01, 0.005, 0.0], [0.09, 0.07, 0.04], rot(-0.3, 0.5, 0.9)),
            ),
            (
                obb([1.0, 2.0, 3.0], [1.0, 2.0, 0.5], rot(1.0, 0.0, 0.0)),
                obb([1.2, 1.8, 3.1], [1.5, 0.7, 1.0], rot(0.0, 0.7, 2.0)),
            ),
            (
                obb([0.0, 0.0, 0.0], [1.0, 1.0, 1.0], rot(0.6, 0.6, 0.6)),
                obb([0.4, 0.3, -0.2], [1.0, 1.0, 1.0], rot(-0.2, 1.3, 0.1)),
            ),
        ];
        for (k, (a, b)) in cases.iter().enumerate() {
            let exact = iou(a, b).unwrap();
            let mc = monte_carlo_iou(a, b, 400_000, k as u64 + 1);
            assert!(exact > 0.05, "case {k} should overlap: {exact}");
            assert!(
                (exact - mc).abs() < 0.01,
                "case {k}: exact {exact}, mc {mc}"
            );
            assert!((iou(b, a).unwrap() - exact).abs() < 1e-9, "symmetric");
        }
    }

    #[test]
    fn a_reflected_rotation_is_the_same_box() {
        let a = obb([0.0; 3], [1.0, 2.0, 3.0], I3);
        let mirrored = obb(
            [0.0; 3],
            [1.0, 2.0, 3.0],
            [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]],
        );
        assert!((iou(&a, &mirrored).unwrap() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn degenerate_boxes_have_no_iou() {
        let a = obb([0.0; 3], [1.0, 1.0, 0.0], I3);
        let b = obb([0.0; 3], [1.0, 1.0, 1.0], I3);
        assert_eq!(iou(&a, &b), None);
        let nan = obb([f64::NAN, 0.0, 0.0], [1.0; 3], I3);
        assert_eq!(iou(&nan, &b), None);
    }

    #[test]
    fn a_shift_of_one_unit_along_x_gives_half() {
        let unit = 0.01;
        let t = obb([0.0, 0.0, 0.5], [0.1, 0.06, 0.03], I3);
        let p = obb([unit, 0.0, 0.5], [0.1, 0.06, 0.03], I3);
        let m = match_corners(&t, &p);
        assert!((m.accuracy(unit) - 0.5).abs() < 1e-12);
        for a in m.corner_accuracies(unit) {
            assert!((a - 0.5).abs() < 1e-12);
        }
    }

    #[test]
    fn a_quarter_turn_about_the_symmetric_axis_is_perfect() {
        // Square cross-section 0.06 × 0.06, length 0.2 along z: a 90° turn about z maps
        // the box onto itself.
        let t = obb([0.1, 0.2, 0.6], [0.06, 0.06, 0.2], rot(0.3, 0.2, 0.1));
        let turn = rot(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        let p = obb(t.center, t.extent, mul(t.rotation, turn));
        let m = match_corners(&t, &p);
        assert!(m.mean_distance() < 1e-12);
        assert!((m.accuracy(0.01) - 1.0).abs() < 1e-12);
        assert!(pairing_angle_deg(&t, &p, &m) < 1e-6);
        assert!((iou(&t, &p).unwrap() - 1.0).abs() < 1e-9);
        // Axes reported in another order and with flipped signs are the same box too.
        let swapped = obb(
            t.center,
            [0.2, 0.06, 0.06],
            [0, 1, 2].map(|i| {
                let r = t.rotation[i];
                [-r[2], r[0], r[1]]
            }),
        );
        let m = match_corners(&t, &swapped);
        assert!(m.mean_distance() < 1e-12);
        assert!(pairing_extent_error(&t, &swapped, &m) < 1e-12);
        assert!(pairing_angle_deg(&t, &swapped, &m) < 1e-6);
    }

    #[test]
    fn angle_and_extent_errors_of_a_small_turn() {
        let t = obb([0.0; 3], [0.3, 0.2, 0.1], I3);
        let p = obb(
            [0.0; 3],
            [0.31, 0.2, 0.1],
            rot(0.0, 0.0, 10f64.to_radians()),
        );
        let m = match_corners(&t, &p);
        assert_eq!(m.perm, [0, 1, 2]);
        assert!((pairing_angle_deg(&t, &p, &m) - 10.0).abs() < 1e-9);
        assert!((pairing_extent_error(&t, &p, &m) - 0.01 / 3.0).abs() < 1e-12);
    }
}
