//! `Objects`: the segmented objects of a frame, which gather results as they pass nodes.

use std::collections::BTreeMap;
use std::sync::Arc;

use crate::cloud::PointCloud;
use crate::truth::Obb;

/// A class decision on an object.
#[derive(Clone, Debug, PartialEq)]
pub struct Label {
    /// Index into the graph's `classes`.
    pub class: usize,
    /// Confidence in `[0, 1]` (a forest's vote fraction, a network's softmax).
    pub score: f64,
}

/// One segmented object.
#[derive(Clone, Debug, Default)]
pub struct Object {
    /// Indices of the object's points in [`Objects::cloud`].
    pub indices: Vec<usize>,
    /// The object's own points (with normals once a normals node has run).
    pub cloud: Arc<PointCloud>,
    /// Mean of the points.
    pub centroid: [f64; 3],
    /// Descriptors by name; several vectors where a descriptor is per region (OUR-CVFH).
    pub descriptors: BTreeMap<String, Vec<Vec<f32>>>,
    /// Scalar features by name (geometric and dynamic features).
    pub features: BTreeMap<String, f64>,
    /// Class decision, once classified.
    pub label: Option<Label>,
    /// Oriented box, once boxed.
    pub obb: Option<Obb>,
    /// Track id, once tracked.
    pub track: Option<i64>,
}

impl Object {
    /// An object made of the points at `indices` of `cloud`.
    pub fn from_indices(cloud: &PointCloud, indices: Vec<usize>) -> Object {
        let own = cloud.select(&indices);
        let centroid = centroid(&own.points);
        Object {
            indices,
            cloud: Arc::new(own),
            centroid,
            ..Default::default()
        }
    }
}

/// The objects of one frame and the cloud they were segmented from.
#[derive(Clone, Debug, Default)]
pub struct Objects {
    /// The cloud that reached the segmentation stage.
    pub cloud: Arc<PointCloud>,
    /// The objects, in the order the segmenter found them; an object's id is its index.
    pub items: Vec<Object>,
}

impl Objects {
    /// Per point of [`Objects::cloud`]: the id of the object holding it, `-1` for none.
    pub fn point_ids(&self) -> Vec<i32> {
        let mut ids = vec![-1; self.cloud.len()];
        for (k, o) in self.items.iter().enumerate() {
            for &i in &o.indices {
                if let Some(slot) = ids.get_mut(i) {
                    *slot = k as i32;
                }
            }
        }
        ids
    }
}

/// Mean of the finite points, in `f64`; the origin when there are none.
pub fn centroid(points: &[[f32; 3]]) -> [f64; 3] {
    let mut sum = [0.0f64; 3];
    let mut n = 0usize;
    for p in points.iter().filter(|p| crate::cloud::is_finite(p)) {
        for k in 0..3 {
            sum[k] += p[k] as f64;
        }
        n += 1;
    }
    if n == 0 {
        return [0.0; 3];
    }
    sum.map(|s| s / n as f64)
}
