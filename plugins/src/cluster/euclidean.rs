//! `cluster.euclidean`: PCL's Euclidean cluster extraction (algorithms.md §5), plus
//! `oversize: split`.
//!
//! PCL drops a cluster larger than `max_size` whole. With `oversize: split` such a cluster
//! is cut instead: it is bisected across its principal axis (the largest-variance
//! direction of its points) at the best 1-D 2-means split of the points' positions along
//! that axis (the cut minimising the two halves' summed squared deviations, kept within the
//! middle 80 % of the points so that the recursion stays shallow); each half is split into
//! its connected parts at `tolerance_m`, and parts still above `max_size` are cut again.
//! Parts below `min_size` are dropped, as PCL drops small clusters.

use flow_core::prelude::*;

use crate::geom::{self, SpatialIndex};

/// What happens to a cluster larger than `max_size`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Oversize {
    /// Dropped whole, as PCL does.
    #[default]
    Drop,
    /// Cut across its principal axis until every part fits (see the module doc).
    Split,
}

/// Parameters of `cluster.euclidean`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct EuclideanParams {
    /// Two points closer than this are in the same cluster (PCL's `cluster_tolerance`).
    /// Keep it above ~1.5 × an upstream voxel leaf, or clusters shatter (a warning says so).
    #[schemars(extend("unit" = "m", "exclusiveMinimum" = 0.0))]
    pub tolerance_m: f64,
    /// Smallest cluster kept; smaller clusters are dropped whole. Default 1.
    #[serde(default = "one")]
    #[schemars(range(min = 1))]
    pub min_size: usize,
    /// Largest cluster kept; larger clusters are dropped whole (as PCL does) or split, as
    /// `oversize` says. Default: no limit.
    #[serde(default)]
    #[schemars(range(min = 1))]
    pub max_size: Option<usize>,
    /// Clusters above `max_size`: `drop` (PCL, default) or `split`.
    #[serde(default)]
    pub oversize: Oversize,
}

fn one() -> usize {
    1
}

impl Params for EuclideanParams {
    fn validate(&self) -> Vec<ParamIssue> {
        let mut v = Vec::new();
        if !(self.tolerance_m.is_finite() && self.tolerance_m > 0.0) {
            v.push(ParamIssue::new(
                "tolerance_m",
                "must be a positive number of metres",
            ));
        }
        v.extend(super::size_range_issue(self.min_size, self.max_size));
        if self.oversize == Oversize::Split && self.max_size.is_none() {
            v.push(ParamIssue::new(
                "oversize",
                "`split` needs a `max_size` to split at",
            ));
        }
        v
    }
}

/// The `cluster.euclidean` plugin.
pub struct Euclidean;

impl Plugin for Euclidean {
    type Params = EuclideanParams;
    fn name(&self) -> &'static str {
        "cluster.euclidean"
    }
    fn doc(&self) -> &'static str {
        "Euclidean cluster extraction as PCL: connected components at `tolerance_m`; clusters \
         outside [min_size, max_size] are dropped whole (or, with `oversize: split`, cut across \
         their principal axis until they fit); largest cluster first"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        super::ports().0
    }
    fn outputs(&self) -> Vec<PortSpec> {
        super::ports().1
    }
    fn build(&self, p: EuclideanParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(EuclideanNode(
            p,
            super::Warned::default(),
        ))))
    }
}

struct EuclideanNode(EuclideanParams, super::Warned);

impl Node for EuclideanNode {
    fn process(&self, ctx: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let p = &self.0;
        let cloud = inputs.cloud("cloud")?;
        let pts = &cloud.points;
        let tree = SpatialIndex::new(pts);
        let spacing = super::check_scale(
            ctx.node_id,
            &tree,
            pts,
            "tolerance_m",
            p.tolerance_m,
            &self.1,
        );
        let index = tree.with_radius_grid(pts, p.tolerance_m);
        let clusters = clusters_indexed(
            &index,
            pts,
            p.tolerance_m,
            p.min_size,
            p.max_size.unwrap_or(usize::MAX),
            p.oversize,
        );
        let out = super::outputs(cloud, clusters);
        Ok(match spacing {
            Some(s) => out.note("spacing_m", s),
            None => out,
        })
    }
}

/// PCL's Euclidean clusters of the finite `points`: seeds in index order, breadth-first
/// growth through neighbours strictly closer than `tolerance`; clusters of a size outside
/// `[min_size, max_size]` are dropped whole. Each cluster's indices are ascending; clusters
/// are sorted largest first, equal sizes by their smallest index.
pub fn euclidean_clusters(
    points: &[[f32; 3]],
    tolerance: f64,
    min_size: usize,
    max_size: usize,
) -> Vec<Vec<usize>> {
    euclidean_clusters_with(points, tolerance, min_size, max_size, Oversize::Drop)
}

/// [`euclidean_clusters`], with the choice of dropping or splitting clusters above
/// `max_size` (see the module doc).
pub fn euclidean_clusters_with(
    points: &[[f32; 3]],
    tolerance: f64,
    min_size: usize,
    max_size: usize,
    oversize: Oversize,
) -> Vec<Vec<usize>> {
    let index = SpatialIndex::for_radius(points, tolerance);
    clusters_indexed(&index, points, tolerance, min_size, max_size, oversize)
}

fn clusters_indexed(
    index: &SpatialIndex,
    points: &[[f32; 3]],
    tolerance: f64,
    min_size: usize,
    max_size: usize,
    oversize: Oversize,
) -> Vec<Vec<usize>> {
    let mut clusters = Vec::new();
    for mut c in geom::connected_components(index, points, tolerance) {
        if c.len() > max_size && oversize == Oversize::Split {
            clusters.extend(split(points, c, tolerance, min_size, max_size));
        } else if (min_size..=max_size).contains(&c.len()) {
            c.sort_unstable();
            clusters.push(c);
        }
    }
    // Stable and with an explicit tie-break: deterministic where PCL's std::sort is not.
    clusters.sort_by(|a, b| b.len().cmp(&a.len()).then(a[0].cmp(&b[0])));
    clusters
}

/// The parts of an oversize cluster (see the module doc), each ascending.
fn split(
    points: &[[f32; 3]],
    cluster: Vec<usize>,
    tolerance: f64,
    min_size: usize,
    max_size: usize,
) -> Vec<Vec<usize>> {
    let mut out = Vec::new();
    let mut work = vec![cluster];
    while let Some(mut c) = work.pop() {
        if c.len() <= max_size {
            if c.len() >= min_size {
                c.sort_unstable();
                out.push(c);
            }
            continue;
        }
        let (a, b) = bisect(points, c);
        for half in [a, b] {
            let index = SpatialIndex::for_radius_subset(points, &half, tolerance);
            work.extend(geom::connected_components(&index, points, tolerance));
        }
    }
    out
}

/// Cuts `c` (at least 2 points) in two across its principal axis at the best 1-D 2-means
/// split, kept within the middle 80 % of the points; both halves ascending and non-empty.
fn bisect(points: &[[f32; 3]], mut c: Vec<usize>) -> (Vec<usize>, Vec<usize>) {
    c.sort_unstable();
    let n = c.len();
    let axis = geom::mean_and_covariance(points, &c).map(|(mean, cov)| {
        let (_, vecs) = geom::sorted_eigen(&cov);
        (mean, vecs.column(2).into_owned())
    });
    let mut t: Vec<(f64, usize)> = c
        .iter()
        .map(|&i| {
            let proj = axis.as_ref().map_or(0.0, |(m, a)| {
                let p = nalgebra::Vector3::from(geom::to_f64(&points[i]));
                (p - m).dot(a)
            });
            (proj, i)
        })
        .collect();
    t.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    // Left part = t[..s]; minimise SSE(left) + SSE(right) over s in the allowed band.
    let lo = (n / 10).max(1);
    let hi = (n - n / 10).min(n - 1).max(lo);
    let total: f64 = t.iter().map(|v| v.0).sum();
    let total_sq: f64 = t.iter().map(|v| v.0 * v.0).sum();
    let (mut sum, mut sq) = (0.0, 0.0);
    let mut best = (f64::INFINITY, lo);
    for s in 1..=hi {
        sum += t[s - 1].0;
        sq += t[s - 1].0 * t[s - 1].0;
        if s < lo {
            continue;
        }
        let (nl, nr) = (s as f64, (n - s) as f64);
        let sse = (sq - sum * sum / nl) + ((total_sq - sq) - (total - sum).powi(2) / nr);
        if sse < best.0 {
            best = (sse, s);
        }
    }
    let mut left: Vec<usize> = t[..best.1].iter().map(|v| v.1).collect();
    let mut right: Vec<usize> = t[best.1..].iter().map(|v| v.1).collect();
    left.sort_unstable();
    right.sort_unstable();
    (left, right)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(n: usize, x0: f32, step: f32) -> Vec<[f32; 3]> {
        (0..n).map(|i| [x0 + i as f32 * step, 0.0, 0.0]).collect()
    }

    #[test]
    fn chains_are_connected_and_sorted_largest_first() {
        // 3 points at x 0..0.02, then a gap, then 5 points; NaN between.
        let mut pts = line(3, 0.0, 0.01);
        pts.push([f32::NAN; 3]);
        pts.extend(line(5, 1.0, 0.01));
        let c = euclidean_clusters(&pts, 0.015, 1, usize::MAX);
        assert_eq!(c, vec![vec![4, 5, 6, 7, 8], vec![0, 1, 2]]);
        // Strict: points exactly at the tolerance are not neighbours.
        let c = euclidean_clusters(&[[0.0; 3], [0.5, 0.0, 0.0]], 0.5, 1, usize::MAX);
        assert_eq!(c.len(), 2);
    }

    #[test]
    fn out_of_range_clusters_are_dropped_whole() {
        let mut pts = line(3, 0.0, 0.01);
        pts.extend(line(5, 1.0, 0.01));
        pts.extend(line(10, 2.0, 0.01));
        assert_eq!(
            euclidean_clusters(&pts, 0.015, 4, 6),
            vec![(3..8).collect::<Vec<_>>()]
        );
        // Equal sizes: ordered by the smallest index.
        let mut two = line(2, 5.0, 0.01);
        two.extend(line(2, 0.0, 0.01));
        assert_eq!(
            euclidean_clusters(&two, 0.015, 1, 10),
            vec![vec![0, 1], vec![2, 3]]
        );
    }

    #[test]
    fn degenerate_inputs_give_empty_or_single_results() {
        assert!(euclidean_clusters(&[], 0.01, 1, usize::MAX).is_empty());
        assert!(euclidean_clusters(&[[f32::NAN; 3]; 4], 0.01, 1, usize::MAX).is_empty());
        assert_eq!(euclidean_clusters(&[[1.0; 3]], 0.01, 1, 9), vec![vec![0]]);
        let same = euclidean_clusters(&[[1.0; 3]; 100], 0.01, 1, usize::MAX);
        assert_eq!(same.len(), 1);
        assert_eq!(same[0].len(), 100);
    }

    #[test]
    fn max_below_min_is_a_parameter_error() {
        let p = EuclideanParams {
            tolerance_m: 0.01,
            min_size: 10,
            max_size: Some(5),
            oversize: Oversize::Drop,
        };
        assert_eq!(p.validate()[0].field, "max_size");
    }

    #[test]
    fn oversize_clusters_are_split_across_their_principal_axis() {
        // A 1 m line of 101 points (1 cm) and a 10-point line: max 40 drops the long one...
        let mut pts = line(101, 0.0, 0.01);
        pts.extend(line(10, 5.0, 0.01));
        assert_eq!(
            euclidean_clusters(&pts, 0.015, 5, 40),
            vec![(101..111).collect::<Vec<_>>()]
        );
        // ...split cuts it into contiguous runs that each fit, and loses no point.
        let c = euclidean_clusters_with(&pts, 0.015, 5, 40, Oversize::Split);
        assert!(c.iter().all(|c| (5..=40).contains(&c.len())), "{c:?}");
        let mut all: Vec<usize> = c.iter().flatten().copied().collect();
        all.sort_unstable();
        assert_eq!(all, (0..111).collect::<Vec<_>>());
        for part in &c {
            assert!(part.windows(2).all(|w| w[1] == w[0] + 1), "{part:?}");
        }
        // Two 30-point lines joined by a thin bridge split where the bridge is.
        let mut two = line(30, 0.0, 0.01);
        two.extend(line(30, 0.30, 0.01));
        let c = euclidean_clusters_with(&two, 0.015, 5, 40, Oversize::Split);
        assert_eq!(
            c,
            vec![(0..30).collect::<Vec<_>>(), (30..60).collect::<Vec<_>>()]
        );
        // Identical points still split (by index), deterministically.
        let same = vec![[1.0f32; 3]; 100];
        let c = euclidean_clusters_with(&same, 0.01, 1, 30, Oversize::Split);
        assert!(c.iter().all(|c| c.len() <= 30));
        assert_eq!(c.iter().map(Vec::len).sum::<usize>(), 100);
        assert_eq!(
            c,
            euclidean_clusters_with(&same, 0.01, 1, 30, Oversize::Split)
        );
    }

    #[test]
    fn split_needs_a_max_size() {
        let p = EuclideanParams {
            tolerance_m: 0.01,
            min_size: 1,
            max_size: None,
            oversize: Oversize::Split,
        };
        assert_eq!(p.validate()[0].field, "oversize");
    }
}
