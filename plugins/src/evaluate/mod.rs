//! Evaluation: nodes that score objects against the ground truth riding with each frame
//! and write their metrics into `summary.json` under the node's id.
//!
//! The evaluators are stateless: each frame's result is kept under the frame's index and
//! `finish` adds them up in frame order, so the metrics never depend on the thread count.
//! Every evaluator passes its `objects` input on unchanged on its `objects` output, so
//! graphs can chain evaluators (and a result writer) one after another. Frames without
//! usable truth are counted (`frames_without_truth`) and otherwise left out; frames
//! without objects (`empty_frames`) still count their true objects as missed.

pub mod boxes;
mod matching;
pub mod polytope;
pub mod recognition;
pub mod segmentation;
pub mod tracking;

pub use boxes::{Boxes, BoxesParams};
pub use recognition::{Recognition, RecognitionParams};
pub use segmentation::{Reference, Segmentation, SegmentationParams};

use std::collections::BTreeMap;
use std::sync::Mutex;

use flow_core::prelude::*;

/// Registers the evaluate family.
pub fn register(r: &mut Registry) {
    r.add(Recognition);
    r.add(Segmentation);
    r.add(Boxes);
    r.add(tracking::Tracking);
}

/// Per-frame results of a stateless evaluator, keyed by frame index (merged across the
/// workers of a spread run by index).
pub(crate) struct PerFrame<T>(Mutex<BTreeMap<usize, T>>);

impl<T> PerFrame<T> {
    /// No frames yet.
    pub fn new() -> PerFrame<T> {
        PerFrame(Mutex::new(BTreeMap::new()))
    }

    /// Stores frame `index`'s result (a frame seen twice keeps the last).
    pub fn insert(&self, index: usize, value: T) {
        let mut map = self.0.lock().unwrap_or_else(|e| e.into_inner());
        map.insert(index, value);
    }

    /// Runs `f` on the results in frame order.
    pub fn with<R>(&self, f: impl FnOnce(&BTreeMap<usize, T>) -> R) -> R {
        let map = self.0.lock().unwrap_or_else(|e| e.into_inner());
        f(&map)
    }
}

impl<T: serde::Serialize + serde::de::DeserializeOwned> PerFrame<T> {
    /// The results so far, for worker 0 of a spread run ([`Node::partial`]).
    pub fn partial(&self) -> NodeResult<Option<Vec<u8>>> {
        let map = self.0.lock().unwrap_or_else(|e| e.into_inner());
        Ok(Some(flow_core::share::encode(&*map)?))
    }

    /// Takes in another worker's results ([`Node::merge`]); frame indices keep them in
    /// frame order, so `finish` adds them up as if one worker had seen every frame.
    pub fn merge(&self, bytes: &[u8]) -> NodeResult<()> {
        let other: BTreeMap<usize, T> = flow_core::share::decode(bytes)?;
        let mut map = self.0.lock().unwrap_or_else(|e| e.into_inner());
        map.extend(other);
        Ok(())
    }
}

/// `a / b`, `None` when `b` is zero.
pub(crate) fn ratio(a: f64, b: f64) -> Option<f64> {
    (b != 0.0).then(|| a / b)
}

/// The mean of `values`, `None` when there are none.
pub(crate) fn mean(values: impl IntoIterator<Item = f64>) -> Option<f64> {
    let (mut sum, mut n) = (0.0, 0usize);
    for v in values {
        sum += v;
        n += 1;
    }
    ratio(sum, n as f64)
}

/// The harmonic mean of precision and recall (F1), `None` when undefined.
pub(crate) fn f1(precision: Option<f64>, recall: Option<f64>) -> Option<f64> {
    let (p, r) = (precision?, recall?);
    Some(if p + r > 0.0 {
        2.0 * p * r / (p + r)
    } else {
        0.0
    })
}

/// A JSON number, or `null` for an undefined value.
pub(crate) fn num(v: Option<f64>) -> serde_json::Value {
    v.filter(|x| x.is_finite())
        .map_or(serde_json::Value::Null, serde_json::Value::from)
}

/// The ports every evaluator shares: objects in, the same objects out.
pub(crate) fn ports(doc: &'static str) -> (Vec<PortSpec>, Vec<PortSpec>) {
    (
        vec![PortSpec::new("objects", PortType::Objects, doc)],
        vec![PortSpec::new(
            "objects",
            PortType::Objects,
            "the input objects, unchanged (to chain evaluators)",
        )],
    )
}

/// Checks a share parameter lies in `[0, 1]`.
pub(crate) fn check_share(field: &str, v: f64) -> Vec<ParamIssue> {
    if (0.0..=1.0).contains(&v) {
        Vec::new()
    } else {
        vec![ParamIssue::new(field, "must be a number in [0, 1]")]
    }
}

#[cfg(test)]
mod tests {
    use flow_core::prelude::*;

    const GRAPH: &str = "
flow: 1
name: evaluate-binpick
seed: 3
classes: [tee, elbow, straight, threaded]
source: {plugin: sim.binpick, params: {scenes: 6, stacking: mixed}}
nodes:
  - {id: finite,  plugin: filter.finite}
  - {id: crop,    plugin: filter.passthrough, params: {x: [-0.14, 0.155], y: [-0.098, 0.098]}}
  - {id: floor,   plugin: segment.ransac_plane, params: {threshold_m: 0.004, axis: [0, 0, 1], max_angle_deg: 10}}
  - {id: objects, plugin: cluster.dbscan, in: floor.rest, params: {eps_m: 0.008, min_points: 40}}
  - {id: obb,     plugin: describe.obb}
  - {id: recognition, plugin: evaluate.recognition}
  - {id: segmentation, plugin: evaluate.segmentation}
  - {id: boxes,   plugin: evaluate.boxes}
";

    /// The three evaluators on simulated bin-picking frames: metrics for every stacking
    /// condition, and the same numbers for one thread and for three.
    #[test]
    fn evaluators_on_simulated_frames_do_not_depend_on_threads() {
        let mut registry = Registry::new();
        crate::register(&mut registry);
        let spec = flow_core::spec::parse(std::path::Path::new("evaluate.yaml"), GRAPH)
            .unwrap_or_else(|e| panic!("{e:?}"));
        let graph =
            flow_core::check::check(spec, &registry, Mode::Run).unwrap_or_else(|e| panic!("{e:?}"));
        let run = |threads| {
            let opts = flow_core::runtime::RunOptions {
                threads,
                ..Default::default()
            };
            flow_core::runtime::run(&graph, &registry, &opts)
                .unwrap_or_else(|e| panic!("{e:?}"))
                .metrics
        };
        let one = run(1);
        let three = run(3);
        assert_eq!(one, three);
        let seg = &one["segmentation"];
        println!("{}", serde_json::to_string_pretty(&one).unwrap_or_default());
        assert_eq!(seg["frames"], serde_json::json!(6));
        assert_eq!(seg["frames_without_truth"], serde_json::json!(0));
        let by = seg["by_condition"].as_object().cloned().unwrap_or_default();
        let mut frames = 0;
        for (condition, c) in &by {
            assert!(["separated", "piled", "arbitrary"].contains(&condition.as_str()));
            assert!(c["clustering_accuracy"].as_f64().is_some(), "{condition}");
            frames += c["frames"].as_u64().unwrap_or(0);
        }
        assert_eq!(frames, 6);
        assert!(seg["clustering_accuracy"].as_f64().unwrap_or(0.0) > 0.3);
        let boxes = &one["boxes"];
        assert!(boxes["pairs"].as_u64().unwrap_or(0) > 0);
        assert!(boxes["iou"].as_f64().is_some_and(|v| v > 0.0 && v <= 1.0));
        // No classifier: every matched object sits in the `none` column.
        let rec = &one["recognition"];
        assert_eq!(rec["accuracy"].as_f64().map(|a| a < 1.0), Some(true));
    }
}
