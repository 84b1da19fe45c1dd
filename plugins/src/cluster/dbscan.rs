//! `cluster.dbscan`: DBSCAN with Open3D's `cluster_dbscan` semantics (algorithms.md §10).
//!
//! Neighbourhoods are queried on demand (core-point detection counts only, in parallel;
//! expansion re-queries core points), so memory stays proportional to the cloud, not to
//! the total neighbour count that Open3D precomputes.

use flow_core::prelude::*;
use rayon::prelude::*;

use crate::geom::SpatialIndex;

/// What happens to border points (non-core points within `eps_m` of a core point).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Border {
    /// Open3D: a border point joins the first cluster (lowest seed index) that reaches it.
    #[default]
    First,
    /// Border points are noise; clusters hold core points only.
    Exclude,
}

/// Parameters of `cluster.dbscan`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DbscanParams {
    /// Neighbourhood radius; neighbours are strictly closer than this (Open3D's `eps`).
    #[schemars(extend("unit" = "m", "exclusiveMinimum" = 0.0))]
    pub eps_m: f64,
    /// A point is a core point when at least this many points, itself included, lie
    /// within `eps_m` (Open3D's `min_points`).
    #[schemars(range(min = 1))]
    pub min_points: usize,
    /// Border points: `first` (Open3D, default) or `exclude` (core points only).
    #[serde(default)]
    pub border: Border,
}

impl Params for DbscanParams {
    fn validate(&self) -> Vec<ParamIssue> {
        if self.eps_m.is_finite() && self.eps_m > 0.0 {
            Vec::new()
        } else {
            vec![ParamIssue::new(
                "eps_m",
                "must be a positive number of metres",
            )]
        }
    }
}

/// The `cluster.dbscan` plugin.
pub struct Dbscan;

impl Plugin for Dbscan {
    type Params = DbscanParams;
    fn name(&self) -> &'static str {
        "cluster.dbscan"
    }
    fn doc(&self) -> &'static str {
        "DBSCAN as Open3D's cluster_dbscan (min_points counts the point itself; clusters in \
         order of their lowest seed index; noise is no object)"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        super::ports().0
    }
    fn outputs(&self) -> Vec<PortSpec> {
        super::ports().1
    }
    fn build(&self, p: DbscanParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(DbscanNode(p))))
    }
}

struct DbscanNode(DbscanParams);

impl Node for DbscanNode {
    fn process(&self, _: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let p = &self.0;
        let cloud = inputs.cloud("cloud")?;
        let labels = dbscan(&cloud.points, p.eps_m, p.min_points, p.border);
        let clusters = group_labels(&labels);
        Ok(super::outputs(cloud, clusters))
    }
}

/// DBSCAN labels of `points`: `0..C` in order of each cluster's lowest core index, `-1`
/// for noise and for non-finite points. Identical to Open3D's `cluster_dbscan(eps,
/// min_points)` with `Border::First`.
pub fn dbscan(points: &[[f32; 3]], eps: f64, min_points: usize, border: Border) -> Vec<i32> {
    let index = SpatialIndex::for_radius(points, eps);
    let valid = index.indices();
    let mut core = vec![false; points.len()];
    let flags: Vec<bool> = valid
        .par_iter()
        .map(|&i| index.has_within(&points[i], eps, min_points))
        .collect();
    for (&i, f) in valid.iter().zip(flags) {
        core[i] = f;
    }
    let mut labels = vec![-1i32; points.len()];
    let mut assigned = vec![false; points.len()];
    let mut stack = Vec::new();
    let mut nb = Vec::new();
    let mut cluster = 0i32;
    for &seed in valid {
        if assigned[seed] || !core[seed] {
            continue;
        }
        assigned[seed] = true;
        labels[seed] = cluster;
        stack.push(seed);
        while let Some(p) = stack.pop() {
            index.within(&points[p], eps, &mut nb);
            for &q in &nb {
                if assigned[q] {
                    continue;
                }
                if core[q] {
                    assigned[q] = true;
                    labels[q] = cluster;
                    stack.push(q);
                } else if border == Border::First {
                    assigned[q] = true;
                    labels[q] = cluster;
                }
            }
        }
        cluster += 1;
    }
    labels
}

/// Point indices per label `0..C` (ascending); negative labels are left out.
pub(crate) fn group_labels(labels: &[i32]) -> Vec<Vec<usize>> {
    let count = labels.iter().copied().max().map_or(0, |m| (m + 1).max(0)) as usize;
    let mut clusters = vec![Vec::new(); count];
    for (i, &l) in labels.iter().enumerate() {
        if l >= 0 {
            clusters[l as usize].push(i);
        }
    }
    clusters
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blob(c: [f32; 3], n: usize, step: f32) -> Vec<[f32; 3]> {
        (0..n)
            .map(|i| {
                [
                    c[0] + (i % 5) as f32 * step,
                    c[1] + (i / 5) as f32 * step,
                    c[2],
                ]
            })
            .collect()
    }

    #[test]
    fn min_points_counts_the_point_itself() {
        // Three collinear points 1 cm apart, eps 1.5 cm: the middle one has 3 neighbours
        // (itself included), the ends 2.
        let pts = [[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.02, 0.0, 0.0]];
        assert_eq!(dbscan(&pts, 0.015, 3, Border::First), vec![0, 0, 0]);
        assert_eq!(dbscan(&pts, 0.015, 3, Border::Exclude), vec![-1, 0, -1]);
        assert_eq!(dbscan(&pts, 0.015, 4, Border::First), vec![-1, -1, -1]);
    }

    #[test]
    fn labels_follow_lowest_seed_and_border_goes_to_first_cluster() {
        // Blob B listed first in the cloud gets label 0.
        let mut pts = blob([1.0, 0.0, 0.0], 20, 0.01);
        pts.push([f32::NAN; 3]);
        pts.extend(blob([0.0, 0.0, 0.0], 20, 0.01));
        let l = dbscan(&pts, 0.015, 4, Border::First);
        assert!(l[..20].iter().all(|&v| v == 0));
        assert_eq!(l[20], -1);
        assert!(l[21..].iter().all(|&v| v == 1));
        // A chain: interior points are core, the ends are border points.
        let pts: Vec<[f32; 3]> = (0..5).map(|i| [i as f32 * 0.01, 0.0, 0.0]).collect();
        assert_eq!(dbscan(&pts, 0.0105, 3, Border::First), vec![0; 5]);
        // A border point between two cores joins the cluster discovered first.
        let pts = [
            [0.0, 0.0, 0.0],
            [0.01, 0.01, 0.0],
            [0.01, 0.0, 0.0], // core A: sees 0, 1, 3 and itself
            [0.02, 0.0, 0.0], // border: sees 2, 4 and itself (3 < 4)
            [0.03, 0.0, 0.0], // core B: sees 3, 5, 6 and itself
            [0.04, 0.0, 0.0],
            [0.03, 0.01, 0.0],
        ];
        let l = dbscan(&pts, 0.0105, 4, Border::First);
        assert_eq!(l, vec![0, 0, 0, 0, 1, 1, 1]);
        let l = dbscan(&pts, 0.0105, 4, Border::Exclude);
        assert_eq!(l, vec![-1, -1, 0, -1, 1, -1, -1]);
    }

    #[test]
    fn degenerate_inputs_do_not_panic() {
        assert!(dbscan(&[], 0.01, 3, Border::First).is_empty());
        assert_eq!(
            dbscan(&[[f32::NAN; 3]; 3], 0.01, 1, Border::First),
            vec![-1; 3]
        );
        assert_eq!(dbscan(&[[0.0; 3]], 0.01, 1, Border::First), vec![0]);
        assert_eq!(dbscan(&[[0.0; 3]], 0.01, 2, Border::First), vec![-1]);
        assert_eq!(
            dbscan(&[[0.5; 3]; 50], 0.01, 40, Border::First),
            vec![0; 50]
        );
        assert!(group_labels(&[-1, -1]).is_empty());
        assert_eq!(group_labels(&[1, -1, 0, 1]), vec![vec![2], vec![0, 3]]);
    }
}
