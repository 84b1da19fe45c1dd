//! `cluster.euclidean`: PCL's Euclidean cluster extraction (algorithms.md §5).

use flow_core::prelude::*;

use crate::geom::SpatialIndex;

/// Parameters of `cluster.euclidean`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct EuclideanParams {
    /// Two points closer than this are in the same cluster (PCL's `cluster_tolerance`).
    /// Keep it above ~1.5 × an upstream voxel leaf, or clusters shatter.
    #[schemars(extend("unit" = "m", "exclusiveMinimum" = 0.0))]
    pub tolerance_m: f64,
    /// Smallest cluster kept; smaller clusters are dropped whole. Default 1.
    #[serde(default = "one")]
    #[schemars(range(min = 1))]
    pub min_size: usize,
    /// Largest cluster kept; larger clusters are dropped whole, not split (as PCL does).
    /// Default: no limit.
    #[serde(default)]
    #[schemars(range(min = 1))]
    pub max_size: Option<usize>,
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
        if let Some(max) = self.max_size
            && max < self.min_size
        {
            v.push(ParamIssue::new(
                "max_size",
                format!("max_size {max} is below min_size {}", self.min_size),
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
         outside [min_size, max_size] are dropped whole; largest cluster first"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        super::ports().0
    }
    fn outputs(&self) -> Vec<PortSpec> {
        super::ports().1
    }
    fn build(&self, p: EuclideanParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(EuclideanNode(p))))
    }
}

struct EuclideanNode(EuclideanParams);

impl Node for EuclideanNode {
    fn process(&self, _: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let p = &self.0;
        let cloud = inputs.cloud("cloud")?;
        let clusters = euclidean_clusters(
            &cloud.points,
            p.tolerance_m,
            p.min_size,
            p.max_size.unwrap_or(usize::MAX),
        );
        Ok(super::outputs(cloud, clusters))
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
    let index = SpatialIndex::for_radius(points, tolerance);
    let mut processed = vec![false; points.len()];
    let mut clusters = Vec::new();
    let mut nb = Vec::new();
    for &seed in index.indices() {
        if processed[seed] {
            continue;
        }
        processed[seed] = true;
        let mut queue = vec![seed];
        let mut head = 0;
        while head < queue.len() {
            index.within(&points[queue[head]], tolerance, &mut nb);
            for &j in &nb {
                if !processed[j] {
                    processed[j] = true;
                    queue.push(j);
                }
            }
            head += 1;
        }
        if (min_size..=max_size).contains(&queue.len()) {
            queue.sort_unstable();
            clusters.push(queue);
        }
    }
    // Stable and with an explicit tie-break: deterministic where PCL's std::sort is not.
    clusters.sort_by(|a, b| b.len().cmp(&a.len()).then(a[0].cmp(&b[0])));
    clusters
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
        };
        assert_eq!(p.validate()[0].field, "max_size");
    }
}
