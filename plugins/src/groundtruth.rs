//! Ground truth for what nodes made of the source cloud.
//!
//! Per-point truth indexes the cloud the source produced; filters and segmenters copy
//! points, so a point's exact coordinates find it in the source cloud. Points a node
//! synthesised (voxel centroids) take the instance of the nearest source point.
//! Evaluators and learners use this to give each object its true instance and class.

use std::collections::HashMap;
use std::sync::OnceLock;

use flow_core::prelude::*;

use crate::geom::{Neighbour, SpatialIndex};

/// The true instance and class of one segmented object.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectTruth {
    /// The true instance holding most of the object's points (`None`: mostly background).
    pub instance: Option<i64>,
    /// The class of that instance, as an index into the graph's classes.
    pub class: Option<usize>,
    /// Share of the object's points that belong to `instance` (or to background).
    pub fraction: f64,
}

impl ObjectTruth {
    /// The class when the majority is clear: at least `min_fraction` of the points.
    pub fn clear_class(&self, min_fraction: f64) -> Option<usize> {
        self.class.filter(|_| self.fraction >= min_fraction)
    }
}

/// Per-point truth of a frame, ready to look points up.
pub struct PointTruth<'a> {
    truth: &'a Truth,
    source: &'a PointCloud,
    instance: &'a [i32],
    by_position: HashMap<[u32; 3], usize>,
    nearest: OnceLock<SpatialIndex>,
}

fn key(p: &[f32; 3]) -> [u32; 3] {
    // `+ 0.0` folds -0.0 into 0.0 so both find the same point.
    [
        (p[0] + 0.0).to_bits(),
        (p[1] + 0.0).to_bits(),
        (p[2] + 0.0).to_bits(),
    ]
}

impl<'a> PointTruth<'a> {
    /// The frame's per-point truth; `None` when the frame has no per-point instances or
    /// the runtime gave no source cloud.
    pub fn from_ctx(ctx: &FrameContext<'a>) -> Option<PointTruth<'a>> {
        let truth = ctx.truth?;
        let source = ctx.source?;
        PointTruth::new(truth, source)
    }

    /// Per-point truth of `source`; `None` without per-point instances or when their
    /// count differs from the cloud's.
    pub fn new(truth: &'a Truth, source: &'a PointCloud) -> Option<PointTruth<'a>> {
        let instance = truth.instance.as_deref()?;
        if instance.len() != source.len() {
            return None;
        }
        let mut by_position = HashMap::with_capacity(source.len());
        for (i, p) in source.points.iter().enumerate() {
            if flow_core::cloud::is_finite(p) {
                by_position.entry(key(p)).or_insert(i);
            }
        }
        Some(PointTruth {
            truth,
            source,
            instance,
            by_position,
            nearest: OnceLock::new(),
        })
    }

    /// The true objects of the frame.
    pub fn objects(&self) -> &'a [TruthObject] {
        &self.truth.objects
    }

    /// Index in the source cloud of the point at `p`: exact match, else the nearest.
    pub fn source_index(&self, p: &[f32; 3]) -> Option<usize> {
        if let Some(&i) = self.by_position.get(&key(p)) {
            return Some(i);
        }
        if !flow_core::cloud::is_finite(p) {
            return None;
        }
        let index = self
            .nearest
            .get_or_init(|| SpatialIndex::new(&self.source.points));
        let mut out: Vec<Neighbour> = Vec::with_capacity(1);
        index.nearest(p, 1, &mut out);
        out.first().map(|n| n.index)
    }

    /// True instance of the point at `p`, `-1` for background or an unknown point.
    pub fn instance_of(&self, p: &[f32; 3]) -> i32 {
        self.source_index(p).map_or(-1, |i| self.instance[i])
    }

    /// True instance of every point of `points`.
    pub fn instances(&self, points: &[[f32; 3]]) -> Vec<i32> {
        points.iter().map(|p| self.instance_of(p)).collect()
    }

    /// The class index (into `classes`) of true instance `id`, by its label.
    pub fn class_of_instance(&self, id: i64, classes: &[String]) -> Option<usize> {
        let label = &self.truth.objects.iter().find(|o| o.id == id)?.label;
        classes.iter().position(|c| c == label)
    }

    /// The object's true instance by majority of its points; ties go to the lower id.
    pub fn object_truth(&self, points: &[[f32; 3]], classes: &[String]) -> ObjectTruth {
        let mut counts: HashMap<i32, usize> = HashMap::new();
        for p in points {
            *counts.entry(self.instance_of(p)).or_default() += 1;
        }
        let Some((&best, &n)) = counts.iter().max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(a.0))) else {
            return ObjectTruth {
                instance: None,
                class: None,
                fraction: 0.0,
            };
        };
        let fraction = n as f64 / points.len() as f64;
        let instance = (best >= 0).then_some(best as i64);
        ObjectTruth {
            instance,
            class: instance.and_then(|id| self.class_of_instance(id, classes)),
            fraction,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame() -> (Truth, PointCloud) {
        let cloud = PointCloud::from_points(vec![
            [0.0, 0.0, 1.0],
            [0.1, 0.0, 1.0],
            [0.2, 0.0, 1.0],
            [1.0, 0.0, 1.0],
            [f32::NAN, 0.0, 0.0],
        ]);
        let truth = Truth {
            instance: Some(vec![3, 3, 5, -1, -1]),
            class: None,
            objects: vec![
                TruthObject {
                    id: 3,
                    label: "tee".into(),
                    obb: None,
                    track: None,
                },
                TruthObject {
                    id: 5,
                    label: "elbow".into(),
                    obb: None,
                    track: None,
                },
            ],
        };
        (truth, cloud)
    }

    #[test]
    fn exact_and_nearest_lookups() {
        let (truth, cloud) = frame();
        let t = PointTruth::new(&truth, &cloud).unwrap();
        assert_eq!(t.instance_of(&[0.1, 0.0, 1.0]), 3);
        assert_eq!(t.instance_of(&[-0.0, 0.0, 1.0]), 3, "-0.0 finds 0.0");
        assert_eq!(
            t.instance_of(&[0.21, 0.0, 1.0]),
            5,
            "nearest for a new point"
        );
        assert_eq!(t.instance_of(&[f32::NAN, 0.0, 0.0]), -1);
    }

    #[test]
    fn an_object_takes_the_majority_instance() {
        let (truth, cloud) = frame();
        let t = PointTruth::new(&truth, &cloud).unwrap();
        let classes = vec!["tee".to_string(), "elbow".to_string()];
        let o = t.object_truth(
            &[[0.0, 0.0, 1.0], [0.1, 0.0, 1.0], [0.2, 0.0, 1.0]],
            &classes,
        );
        assert_eq!(o.instance, Some(3));
        assert_eq!(o.class, Some(0));
        assert!((o.fraction - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(o.clear_class(0.5), Some(0));
        assert_eq!(o.clear_class(0.7), None);
        let bg = t.object_truth(&[[1.0, 0.0, 1.0]], &classes);
        assert_eq!(bg.instance, None);
        assert_eq!(bg.class, None);
    }

    #[test]
    fn truth_of_another_length_is_refused() {
        let (truth, _) = frame();
        let other = PointCloud::from_points(vec![[0.0; 3]]);
        assert!(PointTruth::new(&truth, &other).is_none());
    }
}
