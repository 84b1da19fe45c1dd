//! `evaluate.boxes`: the objects' oriented boxes against the true boxes.
//!
//! Objects are paired with true objects as `evaluate.recognition` pairs them (module
//! `matching`; by the true box holding the centroid when the frame has no per-point
//! truth). For every pair where both have a box:
//! - **IoU**: exact 3-D IoU of the oriented boxes (convex-polytope intersection,
//!   [`super::polytope::iou`]);
//! - **centre error**: distance between the centres (the mean over pairs is the MPE);
//! - **OBB accuracy** (the bin-picking segmentation study): the 8 corners paired by the
//!   best of the 48 symmetries of a box (6 axis permutations × 8 sign flips, searched
//!   exhaustively, minimising the summed corner distance), per-corner accuracy
//!   `2^(−d / unit_m)`, the box's accuracy the geometric mean of its 8 corners
//!   (`2^(−mean d / unit_m)`, in `[0, 1]`; ×100 for the study's percent);
//! - **angle and extent errors** under that same pairing of axes.
//!
//! The summary gives means over pairs (and the median IoU); the true boxes are the
//! whole objects, so a box fitted to the visible part of an object is scored against
//! all of it.

use flow_core::prelude::*;
use serde_json::json;

use super::matching::match_objects;
use super::polytope;
use super::recognition::{half, one};
use super::{PerFrame, check_share, mean, num};

/// Parameters of `evaluate.boxes`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct BoxesParams {
    /// Corner distance at which a corner's accuracy halves (`2^(−d / unit_m)`).
    #[serde(default = "default_unit")]
    #[schemars(extend("unit" = "m", "exclusiveMinimum" = 0.0))]
    pub unit_m: f64,
    /// Share of an object's points that must belong to one true object for the pair.
    #[serde(default = "half")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub min_fraction: f64,
    /// True objects with fewer points than this in the source cloud are not counted.
    #[serde(default = "one")]
    #[schemars(range(min = 1))]
    pub min_truth_points: usize,
}

fn default_unit() -> f64 {
    0.01
}

impl Params for BoxesParams {
    fn validate(&self) -> Vec<ParamIssue> {
        let mut issues = check_share("min_fraction", self.min_fraction);
        if !(self.unit_m.is_finite() && self.unit_m > 0.0) {
            issues.push(ParamIssue::new(
                "unit_m",
                "must be a positive number of metres",
            ));
        }
        issues
    }
}

/// The `evaluate.boxes` plugin.
pub struct Boxes;

impl Plugin for Boxes {
    type Params = BoxesParams;
    fn name(&self) -> &'static str {
        "evaluate.boxes"
    }
    fn doc(&self) -> &'static str {
        "oriented boxes vs true boxes: exact 3-D IoU, centre error (MPE), corner-based OBB \
         accuracy over the 48 box symmetries, angle and extent errors"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        super::ports("boxed objects to score").0
    }
    fn outputs(&self) -> Vec<PortSpec> {
        super::ports("").1
    }
    fn build(&self, p: BoxesParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(BoxesNode {
            p,
            frames: PerFrame::new(),
        })))
    }
}

/// The scores of one pair of boxes.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BoxScore {
    /// 3-D IoU; `None` when a box has no volume.
    pub iou: Option<f64>,
    /// Distance between the centres, metres.
    pub centre_error: f64,
    /// Mean distance of the paired corners, metres.
    pub corner_error: f64,
    /// Geometric mean of the per-corner accuracies, in `[0, 1]`.
    pub accuracy: f64,
    /// Rotation angle between the paired axes, degrees.
    pub angle_deg: f64,
    /// Mean absolute side-length difference of the paired axes, metres.
    pub extent_error: f64,
}

/// Scores the predicted box `pred` against the true box `truth`.
pub fn score_box(truth: &Obb, pred: &Obb, unit: f64) -> BoxScore {
    let m = polytope::match_corners(truth, pred);
    let centre_error = (0..3)
        .map(|k| (truth.center[k] - pred.center[k]).powi(2))
        .sum::<f64>()
        .sqrt();
    BoxScore {
        iou: polytope::iou(truth, pred),
        centre_error,
        corner_error: m.mean_distance(),
        accuracy: m.accuracy(unit),
        angle_deg: polytope::pairing_angle_deg(truth, pred, &m),
        extent_error: polytope::pairing_extent_error(truth, pred, &m),
    }
}

#[derive(Default, serde::Serialize, serde::Deserialize)]
struct FrameBoxes {
    has_truth: bool,
    objects: usize,
    pairs: Vec<BoxScore>,
    unmatched: usize,
    without_box: usize,
    truth_without_box: usize,
    missed: usize,
}

struct BoxesNode {
    p: BoxesParams,
    frames: PerFrame<FrameBoxes>,
}

impl Node for BoxesNode {
    fn process(&self, ctx: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let objects = inputs.objects("objects")?;
        let mut rec = FrameBoxes {
            objects: objects.items.len(),
            ..Default::default()
        };
        let mut out = Outputs::new().note("objects", objects.items.len() as f64);
        if let Some(m) = match_objects(ctx, objects, self.p.min_fraction, self.p.min_truth_points) {
            rec.has_truth = true;
            for (o, t) in objects.items.iter().zip(&m.matched) {
                let Some(t) = t else {
                    rec.unmatched += 1;
                    continue;
                };
                match (&m.truth[*t].obb, &o.obb) {
                    (Some(tb), Some(ob)) if polytope::is_finite(ob) && polytope::is_finite(tb) => {
                        rec.pairs.push(score_box(tb, ob, self.p.unit_m));
                    }
                    (None, _) => rec.truth_without_box += 1,
                    _ => rec.without_box += 1,
                }
            }
            rec.missed = m.found().iter().filter(|f| !**f).count();
            out = out.note("pairs", rec.pairs.len() as f64);
            if let Some(v) = mean(rec.pairs.iter().filter_map(|s| s.iou)) {
                out = out.note("iou", v);
            }
            if let Some(v) = mean(rec.pairs.iter().map(|s| s.centre_error)) {
                out = out.note("centre_error_m", v);
            }
            if let Some(v) = mean(rec.pairs.iter().map(|s| s.accuracy)) {
                out = out.note("obb_accuracy", v);
            }
        }
        self.frames.insert(ctx.index, rec);
        Ok(out.with("objects", objects.clone()))
    }

    fn partial(&self) -> NodeResult<Option<Vec<u8>>> {
        self.frames.partial()
    }

    fn merge(&self, bytes: &[u8]) -> NodeResult<()> {
        self.frames.merge(bytes)
    }

    fn finish(&self, _: &FinishContext) -> NodeResult<Option<Metrics>> {
        Ok(Some(self.frames.with(|frames| {
            let pairs: Vec<&BoxScore> = frames.values().flat_map(|f| f.pairs.iter()).collect();
            let total = |f: fn(&FrameBoxes) -> usize| frames.values().map(f).sum::<usize>();
            let mut ious: Vec<f64> = pairs.iter().filter_map(|s| s.iou).collect();
            ious.sort_by(f64::total_cmp);
            let median = match ious.len() {
                0 => None,
                n if n % 2 == 1 => Some(ious[n / 2]),
                n => Some((ious[n / 2 - 1] + ious[n / 2]) / 2.0),
            };
            let mut m = Metrics::new();
            m.insert("frames".into(), json!(frames.len()));
            m.insert(
                "frames_without_truth".into(),
                json!(frames.values().filter(|f| !f.has_truth).count()),
            );
            m.insert(
                "empty_frames".into(),
                json!(frames.values().filter(|f| f.objects == 0).count()),
            );
            m.insert("objects".into(), json!(total(|f| f.objects)));
            m.insert("pairs".into(), json!(pairs.len()));
            m.insert("unmatched_objects".into(), json!(total(|f| f.unmatched)));
            m.insert(
                "objects_without_box".into(),
                json!(total(|f| f.without_box)),
            );
            m.insert(
                "truth_without_box".into(),
                json!(total(|f| f.truth_without_box)),
            );
            m.insert("missed".into(), json!(total(|f| f.missed)));
            m.insert("iou".into(), num(mean(ious.iter().copied())));
            m.insert("iou_median".into(), num(median));
            m.insert(
                "centre_error_m".into(),
                num(mean(pairs.iter().map(|s| s.centre_error))),
            );
            m.insert(
                "corner_error_m".into(),
                num(mean(pairs.iter().map(|s| s.corner_error))),
            );
            m.insert(
                "obb_accuracy".into(),
                num(mean(pairs.iter().map(|s| s.accuracy))),
            );
            m.insert(
                "angle_error_deg".into(),
                num(mean(pairs.iter().map(|s| s.angle_deg))),
            );
            m.insert(
                "extent_error_m".into(),
                num(mean(pairs.iter().map(|s| s.extent_error))),
            );
            m.insert("unit_m".into(), json!(self.p.unit_m));
            m
        })))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::evaluate::matching::tests::{frame, objects_of};
    use flow_core::testkit::TestNode;
    use serde_json::json;

    fn with_boxes(mut o: Objects, boxes: &[Option<Obb>]) -> Objects {
        for (item, b) in o.items.iter_mut().zip(boxes) {
            item.obb = *b;
        }
        o
    }

    fn close(v: &serde_json::Value, x: f64) -> bool {
        v.as_f64().is_some_and(|y| (y - x).abs() < 1e-9)
    }

    #[test]
    fn the_node_scores_paired_boxes() {
        let (truth, cloud) = frame();
        let unit = 0.01;
        let mut node = TestNode::build(&Boxes, "boxes", json!({"unit_m": unit})).unwrap();
        let b0 = truth.objects[0].obb.unwrap();
        let mut b1 = truth.objects[1].obb.unwrap();
        b1.center[0] += unit;
        let objects = Value::from(with_boxes(
            objects_of(
                &cloud,
                &[
                    (0..10).collect(),
                    (10..20).collect(),
                    (20..30).collect(),
                    (30..35).collect(),
                ],
            ),
            &[Some(b0), Some(b1), None, Some(b0)],
        ));
        let out = node
            .run_truth(0, &truth, &cloud, &[("objects", &objects)])
            .unwrap();
        assert_eq!(out.notes()["pairs"], json!(2.0));
        assert!(close(&out.notes()["obb_accuracy"], 0.75));
        node.run_frame(1, None, &[("objects", &objects)]).unwrap();
        let m = node.finish().unwrap().unwrap();
        assert_eq!(m["pairs"], json!(2));
        assert_eq!(m["frames_without_truth"], json!(1));
        assert_eq!(m["objects_without_box"], json!(1));
        assert_eq!(m["unmatched_objects"], json!(1));
        assert!(close(&m["centre_error_m"], unit / 2.0));
        assert!(close(&m["obb_accuracy"], 0.75));
        // The shifted box: 0.08 of 0.09 overlaps → IoU 0.08 / 0.10.
        assert!(close(&m["iou"], (1.0 + 0.8) / 2.0));
        assert!(close(&m["angle_error_deg"], 0.0));
    }

    #[test]
    fn without_per_point_truth_boxes_pair_by_centroid() {
        let (mut truth, cloud) = frame();
        truth.instance = None;
        let mut node = TestNode::build(&Boxes, "boxes", json!({})).unwrap();
        let b2 = truth.objects[2].obb.unwrap();
        let objects = Value::from(with_boxes(
            objects_of(&cloud, &[(20..30).collect()]),
            &[Some(b2)],
        ));
        let out = node
            .run_frame(0, Some(&truth), &[("objects", &objects)])
            .unwrap();
        assert_eq!(out.notes()["pairs"], json!(1.0));
        assert!(close(&out.notes()["iou"], 1.0));
        let m = node.finish().unwrap().unwrap();
        assert_eq!(m["missed"], json!(2));
    }

    #[test]
    fn bad_units_are_refused() {
        assert!(TestNode::build(&Boxes, "b", json!({"unit_m": 0.0})).is_err());
        assert!(TestNode::build(&Boxes, "b", json!({"unit": 0.01})).is_err());
    }
}
