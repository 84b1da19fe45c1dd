//! The input recipe of the point networks: how an object's points become the fixed-size,
//! normalised cloud a network eats, and how training clouds are augmented
//! (`algorithms.md` §12). The recipe is part of the model: it is saved in the header and a
//! model is refused by a graph whose recipe differs.
//!
//! Preparation, in order: an optional voxel grid (`leaf_m`), then `points` points drawn at
//! random without replacement or by farthest-point sampling; a cloud with fewer points keeps
//! all of them and repeats randomly chosen ones to reach the count; then, with `align: pca`,
//! the turn into the object's principal axes (computed on all its finite points); then
//! centring and scaling. Augmentation (training only): optionally a random share of the
//! points hidden behind a plane (`occlude`, the cloud then prepared again), a rotation by
//! θ ~ U[0, 2π) about the up axis and a jitter of every coordinate by
//! clip(N(0, σ²), −clip, clip).

use flow_core::prelude::*;
use rand::Rng;
use serde::Serialize;

use crate::geom::{mean_and_covariance, sorted_eigen};

/// How `points` points are chosen from an object's (voxelised) points.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Sampling {
    /// Uniformly at random without replacement.
    #[default]
    Random,
    /// Farthest-point sampling from a random first point: spread over the whole object.
    Farthest,
}

/// Where the cloud is centred before scaling.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Centre {
    /// The mean of the sampled points.
    #[default]
    Centroid,
    /// The centre of the axis-aligned bounding box.
    Bbox,
    /// Not centred.
    None,
}

/// How the centred cloud is scaled.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Scale {
    /// Divide by the largest absolute coordinate: the cloud fills [−1, 1]³.
    MaxAbs,
    /// Divide by the largest distance from the centre: the cloud fits the unit sphere.
    #[default]
    UnitSphere,
    /// Divide by the length of the bounding-box diagonal: the diagonal becomes 1.
    BboxDiagonal,
    /// Not scaled (metres stay metres).
    None,
}

/// How the cloud is turned before it is scaled.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Align {
    /// Kept as sensed.
    #[default]
    None,
    /// Expressed in the object's principal axes (largest variance first), each axis
    /// pointing to the side of positive third moment: the same input however the object
    /// lies, the canonical frame of `describe.projection` (sign fixed by the shape here).
    Pca,
}

impl Align {
    /// `true` for [`Align::None`] (left out of saved headers, so older models still load).
    pub fn is_none(&self) -> bool {
        *self == Align::None
    }
}

/// A coordinate axis.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    /// x.
    X,
    /// y (PointNet's ModelNet convention).
    #[default]
    Y,
    /// z.
    Z,
}

impl Axis {
    /// Index of the axis (0, 1, 2).
    pub fn index(self) -> usize {
        match self {
            Axis::X => 0,
            Axis::Y => 1,
            Axis::Z => 2,
        }
    }
}

/// The training-time augmentation.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Augment {
    /// Rotate every training cloud by a random angle about the up axis.
    #[serde(default = "yes")]
    pub rotate: bool,
    /// Standard deviation of the per-coordinate jitter, in normalised units (0: none).
    #[serde(default = "default_sigma")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub jitter_sigma: f64,
    /// The jitter is clipped to ± this.
    #[serde(default = "default_clip")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub jitter_clip: f64,
    /// Largest share of a training cloud hidden as if behind another object (0: none):
    /// the points beyond a plane of random direction, a share drawn from [0, this), are
    /// replaced by copies of the others and the cloud is prepared again (aligned,
    /// centred, scaled).
    #[serde(default, skip_serializing_if = "is_zero")]
    #[schemars(range(min = 0.0, max = 0.9))]
    pub occlude: f64,
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

impl Default for Augment {
    fn default() -> Self {
        Augment {
            rotate: true,
            jitter_sigma: default_sigma(),
            jitter_clip: default_clip(),
            occlude: 0.0,
        }
    }
}

fn yes() -> bool {
    true
}
fn default_sigma() -> f64 {
    0.01
}
fn default_clip() -> f64 {
    0.05
}
fn default_points() -> usize {
    1024
}

/// How an object's points become a network input (saved with the model).
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Recipe {
    /// Points per cloud (PointNet's 1024; the bin-picking study used 400).
    #[serde(default = "default_points")]
    #[schemars(range(min = 1, max = 100_000))]
    pub points: usize,
    /// `random` (default) or `farthest` point sampling.
    #[serde(default)]
    pub sampling: Sampling,
    /// Voxel edge of a grid applied before sampling (0: none).
    #[serde(default)]
    #[schemars(range(min = 0.0), extend("unit" = "m"))]
    pub leaf_m: f64,
    /// `centroid` (default), `bbox` or `none`.
    #[serde(default)]
    pub centre: Centre,
    /// `unit_sphere` (default), `max_abs`, `bbox_diagonal` or `none`.
    #[serde(default)]
    pub scale: Scale,
    /// `none` (default) or `pca`: the object's principal axes become x, y, z.
    #[serde(default, skip_serializing_if = "Align::is_none")]
    pub align: Align,
    /// The up axis the training rotation turns about.
    #[serde(default)]
    pub up: Axis,
    /// Training-time augmentation.
    #[serde(default)]
    pub augment: Augment,
}

impl Default for Recipe {
    fn default() -> Self {
        Recipe {
            points: default_points(),
            sampling: Sampling::default(),
            leaf_m: 0.0,
            centre: Centre::default(),
            scale: Scale::default(),
            align: Align::default(),
            up: Axis::default(),
            augment: Augment::default(),
        }
    }
}

impl Recipe {
    /// Cross-field checks, with field names prefixed by `prefix` (`recipe.`).
    pub fn validate(&self, prefix: &str) -> Vec<ParamIssue> {
        let mut v = Vec::new();
        if self.points == 0 {
            v.push(ParamIssue::new(
                format!("{prefix}points"),
                "must be at least 1",
            ));
        }
        if !(self.leaf_m.is_finite() && self.leaf_m >= 0.0) {
            v.push(ParamIssue::new(
                format!("{prefix}leaf_m"),
                "must be 0 or a positive length",
            ));
        }
        let a = &self.augment;
        if !(a.jitter_sigma.is_finite() && a.jitter_sigma >= 0.0) {
            v.push(ParamIssue::new(
                format!("{prefix}augment.jitter_sigma"),
                "must be ≥ 0",
            ));
        }
        if !(a.jitter_clip.is_finite() && a.jitter_clip >= 0.0) {
            v.push(ParamIssue::new(
                format!("{prefix}augment.jitter_clip"),
                "must be ≥ 0",
            ));
        }
        if !(0.0..=0.9).contains(&a.occlude) {
            v.push(ParamIssue::new(
                format!("{prefix}augment.occlude"),
                "must be a share from 0 to 0.9",
            ));
        }
        v
    }

    /// The network input of an object: `points` normalised points, or `None` when the
    /// object has no finite point.
    pub fn prepare(&self, points: &[[f32; 3]], rng: &mut impl Rng) -> Option<Vec<[f32; 3]>> {
        let finite: Vec<[f32; 3]> = points
            .iter()
            .copied()
            .filter(|p| p.iter().all(|v| v.is_finite()))
            .collect();
        if finite.is_empty() {
            return None;
        }
        let frame = match self.align {
            Align::None => None,
            Align::Pca => principal_frame(&finite),
        };
        let base = if self.leaf_m > 0.0 {
            voxelise(&finite, self.leaf_m)
        } else {
            finite
        };
        let picked = match self.sampling {
            Sampling::Random => random_subset(base.len(), self.points, rng),
            Sampling::Farthest => farthest_points(&base, self.points, rng),
        };
        let mut out: Vec<[f32; 3]> = picked.iter().map(|&i| base[i]).collect();
        fill_by_duplication(&mut out, self.points, rng);
        if let Some((mean, axes)) = frame {
            to_frame(&mut out, &mean, &axes);
        }
        normalise(&mut out, self.centre, self.scale);
        Some(out)
    }

    /// Augments a training cloud in place (occlusion, rotation about up, clipped jitter).
    pub fn augment(&self, cloud: &mut [[f32; 3]], rng: &mut impl Rng) {
        if self.augment.occlude > 0.0 {
            self.occlude(cloud, rng);
        }
        if self.augment.rotate {
            let theta = rng.random_range(0.0..std::f32::consts::TAU);
            rotate_about(cloud, self.up, theta);
        }
        let sigma = self.augment.jitter_sigma as f32;
        let clip = self.augment.jitter_clip as f32;
        if sigma > 0.0 {
            for p in cloud.iter_mut() {
                for v in p.iter_mut() {
                    *v += (sigma * normal(rng)).clamp(-clip, clip);
                }
            }
        }
    }

    /// Hides the points beyond a random plane (a share in [0, `occlude`)), fills their
    /// places with copies of the rest and prepares the cloud again.
    fn occlude(&self, cloud: &mut [[f32; 3]], rng: &mut impl Rng) {
        let n = cloud.len();
        let share = rng.random_range(0.0..self.augment.occlude);
        let hidden = ((share * n as f64) as usize).min(n.saturating_sub(1));
        if hidden == 0 {
            return;
        }
        let d = [normal(rng), normal(rng), normal(rng)];
        let mut order: Vec<(f32, usize)> = cloud
            .iter()
            .enumerate()
            .map(|(i, p)| (p[0] * d[0] + p[1] * d[1] + p[2] * d[2], i))
            .collect();
        order.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let kept: Vec<usize> = order[..n - hidden].iter().map(|&(_, i)| i).collect();
        for &(_, i) in &order[n - hidden..] {
            cloud[i] = cloud[kept[rng.random_range(0..kept.len())]];
        }
        if self.align == Align::Pca
            && let Some((mean, axes)) = principal_frame(cloud)
        {
            to_frame(cloud, &mean, &axes);
        }
        normalise(cloud, self.centre, self.scale);
    }
}

/// The centroid and principal axes (rows, largest variance first) of `points`, each axis
/// signed so that the points' third moment along it is non-negative; `None` for an empty
/// cloud. Reflections are allowed: the frame depends on the shape alone.
pub fn principal_frame(points: &[[f32; 3]]) -> Option<([f64; 3], [[f64; 3]; 3])> {
    let all: Vec<usize> = (0..points.len()).collect();
    let (mean, cov) = mean_and_covariance(points, &all)?;
    let (_, vectors) = sorted_eigen(&cov);
    let mut axes = [2, 1, 0].map(|k| {
        let v = vectors.column(k);
        [v[0], v[1], v[2]]
    });
    let mean = [mean.x, mean.y, mean.z];
    for axis in axes.iter_mut() {
        let third: f64 = points
            .iter()
            .map(|p| {
                let t: f64 = (0..3).map(|a| (f64::from(p[a]) - mean[a]) * axis[a]).sum();
                t * t * t
            })
            .sum();
        if third < 0.0 {
            *axis = axis.map(|v| -v);
        }
    }
    Some((mean, axes))
}

/// Expresses `cloud` in the frame of origin `mean` and axes `axes` (rows).
pub fn to_frame(cloud: &mut [[f32; 3]], mean: &[f64; 3], axes: &[[f64; 3]; 3]) {
    for p in cloud.iter_mut() {
        let d = [0, 1, 2].map(|a| f64::from(p[a]) - mean[a]);
        *p = axes.map(|ax| (ax[0] * d[0] + ax[1] * d[1] + ax[2] * d[2]) as f32);
    }
}

/// A standard normal sample (Box–Muller).
pub fn normal(rng: &mut impl Rng) -> f32 {
    let u1: f32 = rng.random_range(f32::EPSILON..1.0);
    let u2: f32 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// The centroids of the occupied voxels of edge `leaf` (as `filter.voxel_grid`).
pub fn voxelise(points: &[[f32; 3]], leaf: f64) -> Vec<[f32; 3]> {
    match crate::filter::voxel_grid(&PointCloud::from_points(points.to_vec()), leaf, 0, false) {
        Ok(c) if !c.points.is_empty() => c.points,
        _ => points.to_vec(),
    }
}

/// `min(k, n)` distinct indices of `0..n`, drawn uniformly (a partial Fisher–Yates shuffle),
/// in increasing order.
pub fn random_subset(n: usize, k: usize, rng: &mut impl Rng) -> Vec<usize> {
    let k = k.min(n);
    if k == n {
        return (0..n).collect();
    }
    let mut idx: Vec<usize> = (0..n).collect();
    for i in 0..k {
        let j = rng.random_range(i..n);
        idx.swap(i, j);
    }
    let mut out = idx[..k].to_vec();
    out.sort_unstable();
    out
}

/// Farthest-point sampling: `min(k, n)` indices, the first at random, each next one the
/// point farthest from those already chosen (lowest index on ties).
pub fn farthest_points(points: &[[f32; 3]], k: usize, rng: &mut impl Rng) -> Vec<usize> {
    let n = points.len();
    let k = k.min(n);
    if k == 0 {
        return Vec::new();
    }
    if k == n {
        return (0..n).collect();
    }
    let d2 = |a: &[f32; 3], b: &[f32; 3]| {
        let (x, y, z) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
        x * x + y * y + z * z
    };
    let mut chosen = Vec::with_capacity(k);
    let mut current = rng.random_range(0..n);
    let mut nearest = vec![f32::INFINITY; n];
    for _ in 0..k {
        chosen.push(current);
        let c = points[current];
        let mut best = (0usize, -1.0f32);
        for (i, p) in points.iter().enumerate() {
            let d = d2(p, &c);
            if d < nearest[i] {
                nearest[i] = d;
            }
            if nearest[i] > best.1 {
                best = (i, nearest[i]);
            }
        }
        current = best.0;
    }
    chosen
}

/// Repeats randomly chosen points of `cloud` (non-empty) until it holds `n` points.
pub fn fill_by_duplication(cloud: &mut Vec<[f32; 3]>, n: usize, rng: &mut impl Rng) {
    let have = cloud.len();
    if have == 0 {
        return;
    }
    while cloud.len() < n {
        let i = rng.random_range(0..have);
        cloud.push(cloud[i]);
    }
}

/// Centres and scales `cloud` in place.
pub fn normalise(cloud: &mut [[f32; 3]], centre: Centre, scale: Scale) {
    if cloud.is_empty() {
        return;
    }
    let (lo, hi) = bounds(cloud);
    let c: [f64; 3] = match centre {
        Centre::Centroid => {
            let mut s = [0.0f64; 3];
            for p in cloud.iter() {
                for a in 0..3 {
                    s[a] += f64::from(p[a]);
                }
            }
            s.map(|v| v / cloud.len() as f64)
        }
        Centre::Bbox => [0, 1, 2].map(|a| 0.5 * (f64::from(lo[a]) + f64::from(hi[a]))),
        Centre::None => [0.0; 3],
    };
    for p in cloud.iter_mut() {
        for a in 0..3 {
            p[a] = (f64::from(p[a]) - c[a]) as f32;
        }
    }
    let s = match scale {
        Scale::MaxAbs => cloud
            .iter()
            .flat_map(|p| p.iter())
            .fold(0.0f32, |m, v| m.max(v.abs())),
        Scale::UnitSphere => cloud
            .iter()
            .map(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt())
            .fold(0.0f32, f32::max),
        Scale::BboxDiagonal => {
            let d = [0, 1, 2].map(|a| hi[a] - lo[a]);
            (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
        }
        Scale::None => 1.0,
    };
    if s > 0.0 && s.is_finite() && s != 1.0 {
        for p in cloud.iter_mut() {
            for v in p.iter_mut() {
                *v /= s;
            }
        }
    }
}

/// Axis-aligned bounds of a non-empty cloud.
pub fn bounds(cloud: &[[f32; 3]]) -> ([f32; 3], [f32; 3]) {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in cloud {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    (lo, hi)
}

/// Rotates `cloud` by `theta` about `axis`: for up = y the matrix
/// [[c, 0, s], [0, 1, 0], [−s, 0, c]] applied as points · R (§12); the same right-handed
/// form for x and z.
pub fn rotate_about(cloud: &mut [[f32; 3]], axis: Axis, theta: f32) {
    let (s, c) = theta.sin_cos();
    // (u, v) are the two axes turned, in the order that makes points·R match §12 for y.
    let (u, v) = match axis {
        Axis::X => (1, 2),
        Axis::Y => (2, 0),
        Axis::Z => (0, 1),
    };
    for p in cloud.iter_mut() {
        let (pu, pv) = (p[u], p[v]);
        p[u] = c * pu + s * pv;
        p[v] = -s * pu + c * pv;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flow_core::seed::rng;

    fn grid() -> Vec<[f32; 3]> {
        let mut v = Vec::new();
        for i in 0..20 {
            for j in 0..20 {
                v.push([i as f32 * 0.01, j as f32 * 0.01, 0.0]);
            }
        }
        v
    }

    #[test]
    fn farthest_point_sampling_spreads_the_points() {
        let pts = grid();
        let picked = farthest_points(&pts, 4, &mut rng(3));
        assert_eq!(picked.len(), 4);
        // Four points farthest apart on a square grid include the corners reached after
        // the first: every pair is at least half the side apart.
        for a in 0..4 {
            for b in a + 1..4 {
                let (p, q) = (pts[picked[a]], pts[picked[b]]);
                let d = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
                assert!(d >= 0.095, "{picked:?}: {d}");
            }
        }
        // Random sampling of the same count is far less spread on average; FPS min gap is
        // larger than that of many random draws.
        let min_gap = |idx: &[usize]| {
            let mut m = f32::INFINITY;
            for a in 0..idx.len() {
                for b in a + 1..idx.len() {
                    let (p, q) = (pts[idx[a]], pts[idx[b]]);
                    m = m.min(((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt());
                }
            }
            m
        };
        let fps = farthest_points(&pts, 16, &mut rng(1));
        let rnd = random_subset(pts.len(), 16, &mut rng(1));
        assert!(
            min_gap(&fps) > 2.0 * min_gap(&rnd),
            "{} {}",
            min_gap(&fps),
            min_gap(&rnd)
        );
        let mut sorted = fps.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), 16, "distinct");
    }

    #[test]
    fn scaling_bounds_the_cloud() {
        let base = vec![
            [1.0, 2.0, 3.0],
            [3.0, 2.0, 3.0],
            [1.0, 6.0, 3.0],
            [2.0, 2.0, 5.0],
        ];
        let mut c = base.clone();
        normalise(&mut c, Centre::Bbox, Scale::MaxAbs);
        let m = c.iter().flatten().fold(0.0f32, |m, v| m.max(v.abs()));
        assert!((m - 1.0).abs() < 1e-6, "{c:?}");
        let mut c = base.clone();
        normalise(&mut c, Centre::Centroid, Scale::UnitSphere);
        let r = c
            .iter()
            .map(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt())
            .fold(0.0f32, f32::max);
        assert!((r - 1.0).abs() < 1e-6);
        let mean: f32 = c.iter().map(|p| p[1]).sum::<f32>() / 4.0;
        assert!(mean.abs() < 1e-6);
        let mut c = base.clone();
        normalise(&mut c, Centre::None, Scale::BboxDiagonal);
        let (lo, hi) = bounds(&c);
        let d: f32 = (0..3).map(|a| (hi[a] - lo[a]).powi(2)).sum::<f32>().sqrt();
        assert!((d - 1.0).abs() < 1e-6);
        let mut c = base.clone();
        normalise(&mut c, Centre::None, Scale::None);
        assert_eq!(c, base);
    }

    /// An asymmetric solid: a 4 × 2 × 1 box of random points with a bump on one corner,
    /// so every principal axis has a clear third moment.
    fn lopsided(seed: u64) -> Vec<[f32; 3]> {
        let mut r = rng(seed);
        let mut v: Vec<[f32; 3]> = (0..600)
            .map(|_| {
                [
                    r.random_range(-2.0..2.0),
                    r.random_range(-1.0..1.0),
                    r.random_range(-0.5..0.5),
                ]
            })
            .collect();
        v.extend((0..150).map(|_| {
            [
                r.random_range(1.5..2.0),
                r.random_range(0.6..1.0),
                r.random_range(0.3..0.5),
            ]
        }));
        v
    }

    #[test]
    fn pca_alignment_gives_the_same_cloud_however_the_object_lies() {
        let r = Recipe {
            points: 750,
            align: Align::Pca,
            augment: Augment {
                rotate: false,
                ..Default::default()
            },
            ..Default::default()
        };
        let base = lopsided(5);
        // A rotation about a skew axis, a shift, and a mirror image: all the same input.
        let (s, c) = 1.1f32.sin_cos();
        let turned: Vec<[f32; 3]> = base
            .iter()
            .map(|p| {
                let q = [c * p[0] - s * p[1], s * p[0] + c * p[1], p[2]];
                let (s2, c2) = 0.7f32.sin_cos();
                [
                    q[0] + 3.0,
                    c2 * q[1] - s2 * q[2] - 1.0,
                    s2 * q[1] + c2 * q[2] + 0.5,
                ]
            })
            .collect();
        let mirrored: Vec<[f32; 3]> = base.iter().map(|p| [-p[0], p[1], p[2]]).collect();
        // The same seed picks the same points (all of them here, in the same order).
        let a = r.prepare(&base, &mut rng(9)).unwrap();
        for other in [&turned, &mirrored] {
            let b = r.prepare(other, &mut rng(9)).unwrap();
            let worst = a
                .iter()
                .zip(&b)
                .flat_map(|(p, q)| (0..3).map(move |k| (p[k] - q[k]).abs()))
                .fold(0.0f32, f32::max);
            assert!(worst < 1e-4, "{worst}");
        }
        // The long side becomes x, the short one z, and the bump lies on the positive side.
        let spread = |k: usize| a.iter().map(|p| p[k] * p[k]).sum::<f32>();
        assert!(spread(0) > spread(1) && spread(1) > spread(2));
        let third = |k: usize| a.iter().map(|p| p[k].powi(3)).sum::<f32>();
        assert!((0..3).all(|k| third(k) > 0.0));
        // Without alignment the turned box stays turned.
        let plain = Recipe {
            align: Align::None,
            ..r.clone()
        };
        let a = plain.prepare(&base, &mut rng(9)).unwrap();
        let b = plain.prepare(&turned, &mut rng(9)).unwrap();
        assert!(a.iter().zip(&b).any(|(p, q)| (p[0] - q[0]).abs() > 0.1));
    }

    #[test]
    fn occlusion_hides_one_side_and_prepares_the_cloud_again() {
        let r = Recipe {
            points: 750,
            augment: Augment {
                rotate: false,
                jitter_sigma: 0.0,
                jitter_clip: 0.0,
                occlude: 0.8,
            },
            ..Default::default()
        };
        let prepared = r.prepare(&lopsided(2), &mut rng(4)).unwrap();
        let distinct = |c: &[[f32; 3]]| {
            let mut k: Vec<[u32; 3]> = c.iter().map(|p| p.map(f32::to_bits)).collect();
            k.sort_unstable();
            k.dedup();
            k.len()
        };
        assert_eq!(distinct(&prepared), 750);
        let mut hidden_any = false;
        for seed in 0..8 {
            let mut c = prepared.clone();
            r.augment(&mut c, &mut rng(seed));
            assert_eq!(c.len(), 750);
            // Centred and scaled again.
            let mean: [f32; 3] = [0, 1, 2].map(|k| c.iter().map(|p| p[k]).sum::<f32>() / 750.0);
            assert!(mean.iter().all(|m| m.abs() < 1e-4), "{mean:?}");
            let radius = c
                .iter()
                .map(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt())
                .fold(0.0f32, f32::max);
            assert!((radius - 1.0).abs() < 1e-5);
            // At most 80 % of the points hidden, their places taken by copies.
            let left = distinct(&c);
            assert!(left >= 150, "{left}");
            hidden_any |= left < 600;
            // The same seed hides the same points.
            let mut again = prepared.clone();
            r.augment(&mut again, &mut rng(seed));
            assert_eq!(again, c);
        }
        assert!(hidden_any);
        // Off by default, and left out of saved headers then.
        let json = serde_json::to_value(Augment::default()).unwrap();
        assert!(json.get("occlude").is_none(), "{json}");
        // A share outside [0, 0.9] is refused by name.
        for bad in [-0.1, 0.95, f64::NAN] {
            let r = Recipe {
                augment: Augment {
                    occlude: bad,
                    ..Default::default()
                },
                ..Default::default()
            };
            let issues = r.validate("recipe.");
            assert!(
                issues.iter().any(|i| i.field == "recipe.augment.occlude"),
                "{bad}"
            );
        }
    }

    #[test]
    fn an_aligned_recipe_is_saved_and_the_default_leaves_headers_as_they_were() {
        let plain = serde_json::to_value(Recipe::default()).unwrap();
        assert!(plain.get("align").is_none(), "{plain}");
        let aligned = Recipe {
            align: Align::Pca,
            ..Default::default()
        };
        let json = serde_json::to_value(&aligned).unwrap();
        assert_eq!(json["align"], "pca");
        let back: Recipe = serde_json::from_value(json).unwrap();
        assert_eq!(back, aligned);
        let old: Recipe = serde_json::from_value(plain).unwrap();
        assert_eq!(old.align, Align::None);
    }

    #[test]
    fn prepare_reaches_the_count_and_augments_within_bounds() {
        let r = Recipe {
            points: 10,
            ..Default::default()
        };
        let few = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let out = r.prepare(&few, &mut rng(1)).unwrap();
        assert_eq!(out.len(), 10);
        assert!(r.prepare(&[[f32::NAN; 3]], &mut rng(1)).is_none());
        let many = grid();
        let a = r.prepare(&many, &mut rng(5)).unwrap();
        assert_eq!(a, r.prepare(&many, &mut rng(5)).unwrap(), "seeded");
        let fps = Recipe {
            sampling: Sampling::Farthest,
            leaf_m: 0.02,
            ..r.clone()
        };
        assert_eq!(fps.prepare(&many, &mut rng(5)).unwrap().len(), 10);
        // Rotation about y keeps y and the distance to the axis; jitter is clipped.
        let mut c = vec![[1.0, 0.5, 0.0]];
        rotate_about(&mut c, Axis::Y, std::f32::consts::FRAC_PI_2);
        assert!(
            (c[0][0]).abs() < 1e-6 && (c[0][1] - 0.5).abs() < 1e-6 && (c[0][2] - 1.0).abs() < 1e-6,
            "{c:?}"
        );
        let aug = Recipe {
            augment: Augment {
                rotate: false,
                jitter_sigma: 1.0,
                jitter_clip: 0.05,
                occlude: 0.0,
            },
            ..r
        };
        let mut c = a.clone();
        aug.augment(&mut c, &mut rng(2));
        for (p, q) in c.iter().zip(&a) {
            for k in 0..3 {
                assert!((p[k] - q[k]).abs() <= 0.05 + 1e-6);
            }
        }
        assert_ne!(c, a);
    }
}
