//! Clustering: DBSCAN (Open3D semantics), Euclidean cluster extraction and region growing
//! (PCL semantics), and the ground truth's own segmentation (`cluster.truth`).
//! Each takes a cloud and outputs `objects`; each frame notes `clusters`, `unclustered`,
//! `largest` and `smallest` (cluster sizes) in the run summary's frame metrics.

mod dbscan;
mod euclidean;
mod region_growing;
mod truth;

pub use dbscan::{AutoWord, Border, Dbscan, DbscanParams, Eps, auto_eps, dbscan, dbscan_indexed};
pub use euclidean::{
    Euclidean, EuclideanParams, Oversize, euclidean_clusters, euclidean_clusters_with,
};
pub use region_growing::{Growth, RegionGrowing, RegionGrowingParams, region_growing};
pub use truth::{TruthClusters, TruthParams};

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use flow_core::prelude::*;

use crate::geom::{self, SpatialIndex};

/// Registers the cluster family.
pub fn register(r: &mut Registry) {
    r.add(Dbscan);
    r.add(Euclidean);
    r.add(RegionGrowing);
    r.add(TruthClusters);
}

/// Points sampled for the spacing check.
const SPACING_SAMPLES: usize = 1000;

/// Which of a node's warnings were given already (each at most once per run).
#[derive(Default)]
struct Warned {
    unit: AtomicBool,
    spacing: AtomicBool,
}

/// The sanity checks of a clusterer's radius (user needs 1): warns once per node, through
/// `tracing`, when the cloud looks like millimetres (median range beyond 100 m) and when
/// `radius` is below 1.5 × the median nearest-neighbour spacing (what an upstream voxel
/// leaf makes it): clusters then shatter. Returns the median spacing, for the notes.
fn check_scale(
    node: &str,
    index: &SpatialIndex,
    points: &[[f32; 3]],
    what: &str,
    radius: f64,
    warned: &Warned,
) -> Option<f64> {
    if !warned.unit.load(Ordering::Relaxed)
        && let Some(r) = geom::median_range(points, SPACING_SAMPLES)
        && r > 100.0
        && !warned.unit.swap(true, Ordering::Relaxed)
    {
        tracing::warn!(
            "node `{node}`: half the points lie beyond {r:.0} from the origin; coordinates in \
             millimetres? `{what}` is in metres"
        );
    }
    let spacing = geom::median_spacing(index, points, SPACING_SAMPLES)?;
    if radius < 1.5 * spacing && !warned.spacing.swap(true, Ordering::Relaxed) {
        tracing::warn!(
            "node `{node}`: `{what}` = {radius} m is below 1.5 × the median point spacing \
             {spacing:.4} m (an upstream voxel leaf?): clusters will shatter"
        );
    }
    Some(spacing)
}

/// The `objects` output of a clusterer: one object per cluster, in the given order.
fn to_objects(cloud: &Arc<PointCloud>, clusters: Vec<Vec<usize>>) -> Objects {
    let items = clusters
        .into_iter()
        .map(|idx| Object::from_indices(cloud, idx))
        .collect();
    Objects {
        cloud: Arc::clone(cloud),
        items,
    }
}

/// The node's outputs: the objects, and per-frame notes on the clusters found.
fn outputs(cloud: &Arc<PointCloud>, clusters: Vec<Vec<usize>>) -> Outputs {
    let sizes: Vec<usize> = clusters.iter().map(Vec::len).collect();
    let clustered: usize = sizes.iter().sum();
    let valid = cloud.valid_count();
    Outputs::new()
        .note("clusters", sizes.len() as f64)
        .note("unclustered", valid.saturating_sub(clustered) as f64)
        .note("largest", sizes.iter().copied().max().unwrap_or(0) as f64)
        .note("smallest", sizes.iter().copied().min().unwrap_or(0) as f64)
        .with("objects", to_objects(cloud, clusters))
}

/// The `max_size` issue of a clusterer whose largest cluster is below its smallest.
fn size_range_issue(min_size: usize, max_size: Option<usize>) -> Option<ParamIssue> {
    max_size.filter(|&max| max < min_size).map(|max| {
        ParamIssue::new(
            "max_size",
            format!("max_size {max} is below min_size {min_size}"),
        )
    })
}

/// The ports every clusterer shares.
fn ports() -> (Vec<PortSpec>, Vec<PortSpec>) {
    (
        vec![PortSpec::new("cloud", PortType::Cloud, "cloud to cluster")],
        vec![PortSpec::new(
            "objects",
            PortType::Objects,
            "one object per cluster; unclustered points belong to none (id -1)",
        )],
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use flow_core::testkit::TestNode;
    use serde_json::json;

    #[test]
    fn nodes_output_objects_of_the_input_cloud_and_note_counts() {
        let mut pts: Vec<[f32; 3]> = (0..10).map(|i| [i as f32 * 0.01, 0.0, 0.0]).collect();
        pts.extend((0..4).map(|i| [1.0 + i as f32 * 0.01, 0.0, 0.0]));
        pts.push([f32::NAN; 3]);
        let cloud = Arc::new(PointCloud::from_points(pts));
        let db = TestNode::build(&Dbscan, "objects", json!({"eps_m": 0.015, "min_points": 3}));
        let eu = TestNode::build(
            &Euclidean,
            "objects",
            json!({"tolerance_m": 0.015, "min_size": 5}),
        );
        let v = Value::Cloud(Arc::clone(&cloud));
        for (node, clusters) in [(db, 2.0), (eu, 1.0)] {
            let out = node.unwrap().run(&[("cloud", &v)]).unwrap();
            let Some(Value::Objects(o)) = out.get("objects") else {
                panic!("objects expected")
            };
            assert!(Arc::ptr_eq(&o.cloud, &cloud));
            assert_eq!(o.items[0].indices, (0..10).collect::<Vec<_>>());
            assert_eq!(o.items[0].cloud.len(), 10);
            assert_eq!(out.notes()["clusters"], serde_json::json!(clusters));
            assert_eq!(out.notes()["largest"], serde_json::json!(10.0));
        }
    }
}
