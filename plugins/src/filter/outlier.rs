//! Outlier removal: `filter.statistical_outlier` (PCL's `StatisticalOutlierRemoval`,
//! algorithms.md §8) and `filter.radius_outlier` (PCL's `RadiusOutlierRemoval`).
//! Non-finite points are dropped first (PCL would keep them).

use flow_core::prelude::*;
use rayon::prelude::*;

use crate::geom::SpatialIndex;

/// Parameters of `filter.statistical_outlier`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StatisticalOutlierParams {
    /// Neighbours whose mean distance is measured per point (PCL's `mean_k`). Default 50.
    #[serde(default = "default_k")]
    #[schemars(range(min = 1))]
    pub mean_k: usize,
    /// A point is removed when its mean distance exceeds `mean + std_mul × stddev` of all
    /// points' mean distances (PCL's `std_mul`). Default 1.
    #[serde(default = "default_std")]
    pub std_mul: f64,
    /// Keep the outliers instead.
    #[serde(default)]
    pub negative: bool,
}

fn default_k() -> usize {
    50
}
fn default_std() -> f64 {
    1.0
}

impl Params for StatisticalOutlierParams {
    fn validate(&self) -> Vec<ParamIssue> {
        if self.std_mul.is_finite() {
            Vec::new()
        } else {
            vec![ParamIssue::new("std_mul", "must be a finite number")]
        }
    }
}

/// The `filter.statistical_outlier` plugin.
pub struct StatisticalOutlier;

impl Plugin for StatisticalOutlier {
    type Params = StatisticalOutlierParams;
    fn name(&self) -> &'static str {
        "filter.statistical_outlier"
    }
    fn doc(&self) -> &'static str {
        "removes points whose mean distance to their `mean_k` nearest neighbours is above \
         mean + std_mul × stddev (PCL's StatisticalOutlierRemoval)"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        vec![PortSpec::new("cloud", PortType::Cloud, "cloud to clean")]
    }
    fn outputs(&self) -> Vec<PortSpec> {
        vec![PortSpec::new("cloud", PortType::Cloud, "the points kept")]
    }
    fn build(&self, p: StatisticalOutlierParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(SorNode(p))))
    }
}

struct SorNode(StatisticalOutlierParams);

impl Node for SorNode {
    fn process(&self, _: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let p = &self.0;
        let cloud = inputs.cloud("cloud")?;
        let keep = statistical_outlier(&cloud.points, p.mean_k, p.std_mul, p.negative);
        Ok(Outputs::new().with("cloud", cloud.select(&keep)))
    }
}

/// Indices of the finite points kept by PCL's statistical outlier removal: per point the
/// mean distance `d̄` to its `mean_k` nearest other points (fewer when the cloud is
/// smaller), `T = μ + std_mul·σ` over all points (σ with `n − 1`), kept iff `d̄ ≤ T`
/// (iff `d̄ > T` with `negative`).
pub fn statistical_outlier(
    points: &[[f32; 3]],
    mean_k: usize,
    std_mul: f64,
    negative: bool,
) -> Vec<usize> {
    let index = SpatialIndex::for_knn(points, mean_k + 1);
    let valid = index.indices();
    // Mean distances stored as f32, as PCL stores them.
    let dists: Vec<f32> = valid
        .par_iter()
        .map_init(Vec::new, |nb, &i| {
            index.nearest(&points[i], mean_k + 1, nb);
            let others = nb.len().saturating_sub(1);
            if others == 0 {
                return 0.0;
            }
            (nb[1..].iter().map(|n| n.distance).sum::<f64>() / others as f64) as f32
        })
        .collect();
    let n = dists.len() as f64;
    let sum: f64 = dists.iter().map(|&d| d as f64).sum();
    let sq: f64 = dists.iter().map(|&d| d as f64 * d as f64).sum();
    let mean = sum / n.max(1.0);
    let var = if n > 1.0 {
        ((sq - sum * sum / n) / (n - 1.0)).max(0.0)
    } else {
        0.0
    };
    let thr = mean + std_mul * var.sqrt();
    valid
        .iter()
        .zip(&dists)
        .filter(|&(_, &d)| (d as f64 > thr) == negative)
        .map(|(&i, _)| i)
        .collect()
}

/// Parameters of `filter.radius_outlier`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RadiusOutlierParams {
    /// Neighbourhood radius; neighbours are strictly closer than this.
    #[schemars(extend("unit" = "m", "exclusiveMinimum" = 0.0))]
    pub radius_m: f64,
    /// A point is kept when at least this many other points lie within `radius_m`
    /// (PCL's `min_neighbors_in_radius`).
    #[schemars(range(min = 0))]
    pub min_neighbors: usize,
    /// Keep the removed points instead.
    #[serde(default)]
    pub negative: bool,
}

impl Params for RadiusOutlierParams {
    fn validate(&self) -> Vec<ParamIssue> {
        if self.radius_m.is_finite() && self.radius_m > 0.0 {
            Vec::new()
        } else {
            vec![ParamIssue::new(
                "radius_m",
                "must be a positive number of metres",
            )]
        }
    }
}

/// The `filter.radius_outlier` plugin.
pub struct RadiusOutlier;

impl Plugin for RadiusOutlier {
    type Params = RadiusOutlierParams;
    fn name(&self) -> &'static str {
        "filter.radius_outlier"
    }
    fn doc(&self) -> &'static str {
        "removes points with fewer than `min_neighbors` other points within `radius_m` \
         (PCL's RadiusOutlierRemoval)"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        vec![PortSpec::new("cloud", PortType::Cloud, "cloud to clean")]
    }
    fn outputs(&self) -> Vec<PortSpec> {
        vec![PortSpec::new("cloud", PortType::Cloud, "the points kept")]
    }
    fn build(&self, p: RadiusOutlierParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(RorNode(p))))
    }
}

struct RorNode(RadiusOutlierParams);

impl Node for RorNode {
    fn process(&self, _: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let p = &self.0;
        let cloud = inputs.cloud("cloud")?;
        let keep = radius_outlier(&cloud.points, p.radius_m, p.min_neighbors, p.negative);
        Ok(Outputs::new().with("cloud", cloud.select(&keep)))
    }
}

/// Indices of the finite points with at least `min_neighbors` other points strictly
/// within `radius` (the others with `negative`).
pub fn radius_outlier(
    points: &[[f32; 3]],
    radius: f64,
    min_neighbors: usize,
    negative: bool,
) -> Vec<usize> {
    let index = SpatialIndex::for_radius(points, radius);
    let keep: Vec<bool> = index
        .indices()
        .par_iter()
        .map(|&i| index.has_within(&points[i], radius, min_neighbors + 1) != negative)
        .collect();
    index
        .indices()
        .iter()
        .zip(keep)
        .filter_map(|(&i, k)| k.then_some(i))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid_with_outlier() -> Vec<[f32; 3]> {
        let mut pts: Vec<[f32; 3]> = (0..100)
            .map(|i| [(i % 10) as f32 * 0.01, (i / 10) as f32 * 0.01, 0.0])
            .collect();
        pts.push([f32::NAN; 3]);
        pts.push([1.0, 1.0, 1.0]);
        pts
    }

    #[test]
    fn sor_removes_the_far_point_and_inverts() {
        let pts = grid_with_outlier();
        let keep = statistical_outlier(&pts, 8, 1.0, false);
        assert!(!keep.contains(&101) && !keep.contains(&100));
        assert!(keep.len() >= 90);
        assert_eq!(
            statistical_outlier(&pts, 8, 1.0, true).len(),
            100 - keep.len() + 1
        );
    }

    #[test]
    fn ror_counts_other_points_only() {
        let pts = grid_with_outlier();
        let keep = radius_outlier(&pts, 0.0105, 2, false);
        // Corners have 2 grid neighbours, edges 3, inner points 4; the far point 0.
        assert_eq!(keep.len(), 100);
        assert_eq!(radius_outlier(&pts, 0.0105, 3, false).len(), 96);
        assert_eq!(radius_outlier(&pts, 0.0105, 2, true), vec![101]);
    }

    #[test]
    fn degenerate_inputs_do_not_panic() {
        for pts in [
            vec![],
            vec![[f32::NAN; 3]; 3],
            vec![[0.5; 3]],
            vec![[0.5; 3]; 60],
        ] {
            let n = pts.iter().filter(|p| p[0].is_finite()).count();
            assert_eq!(statistical_outlier(&pts, 50, 1.0, false).len(), n);
            let _ = radius_outlier(&pts, 0.01, 1, false);
        }
        assert!(radius_outlier(&[[0.5; 3]], 0.01, 1, false).is_empty());
        assert_eq!(radius_outlier(&[[0.5; 3]; 2], 0.01, 1, false), vec![0, 1]);
    }
}
