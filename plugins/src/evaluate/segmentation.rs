//! `evaluate.segmentation`: how well the objects (clusters) recover the true instances.
//!
//! Point sets: an object's points, and a true instance's points in the *reference* cloud
//! — `clustered` (default): the cloud that reached the segmenter (`Objects::cloud`), so
//! points the filters removed are not held against the segmenter; `source`: the source
//! cloud, so they are. True objects are the instances with at least `min_truth_points`
//! points in the reference. Point IoU of object `o` and instance `g`:
//! `|o ∩ g| / (|o| + |g| − |o ∩ g|)`.
//!
//! - **precision, recall, F1**: objects and true objects paired one-to-one by IoU ≥
//!   `iou_threshold`, greedily from the highest IoU (ties: lower object, then lower
//!   instance); `TP` = pairs, `precision = TP / objects`, `recall = TP / true objects`,
//!   summed over all frames.
//! - **mean best IoU**: per true object, its highest IoU with any object (0 if none),
//!   averaged over true objects.
//! - **clustering accuracy** (the study's Table 3): the share of true objects recovered
//!   as exactly one cluster — exactly one object has the instance as its majority
//!   (over all its points, background included; ties to the lower id) and that object's
//!   IoU with it is at least `iou_threshold`. A true object split into two clusters
//!   that are each mostly it is not recovered (`split` counts those), nor one merged
//!   into a cluster it does not dominate.
//! - **the breakdown** of the true objects not recovered, which with `recovered` adds
//!   up to `true_objects`: `split` (the majority of two or more objects), `partial` (the
//!   majority of one object, at an IoU below `iou_threshold`), `merged` (the majority of
//!   no object, half of its points or more in objects that others dominate) and `missed`
//!   (the majority of no object, most of its points in none).
//! - **adjusted Rand index** over the foreground points (true instance ≥ 0) of the
//!   reference cloud: true partition by instance, predicted by object, the points of no
//!   object forming one more group; per frame, then averaged over frames with at least
//!   two foreground points. Two equal trivial partitions score 1.
//!
//! Everything is reported overall and, when frames name a sequence, per sequence under
//! `by_condition` (`sim.binpick` names each frame's sequence after its stacking
//! condition: `separated`, `piled`, `arbitrary`; a folder input after its sub-folder).

use std::collections::{BTreeMap, HashMap};

use flow_core::prelude::*;
use serde_json::json;

use super::matching::{instance_sizes, majority, object_instances};
use super::recognition::one;
use super::{PerFrame, f1, mean, num, ratio};
use crate::groundtruth::PointTruth;

/// Which cloud a true instance's points are counted in.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Reference {
    /// The cloud that reached the segmenter (`Objects::cloud`).
    #[default]
    Clustered,
    /// The source cloud (points removed by filters count as missed).
    Source,
}

impl Reference {
    fn name(self) -> &'static str {
        match self {
            Reference::Clustered => "clustered",
            Reference::Source => "source",
        }
    }
}

/// Parameters of `evaluate.segmentation`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SegmentationParams {
    /// Point IoU at which an object recovers a true object.
    #[serde(default = "default_iou")]
    #[schemars(range(max = 1.0), extend("exclusiveMinimum" = 0.0))]
    pub iou_threshold: f64,
    /// Cloud in which a true instance's points are counted: `clustered` or `source`.
    #[serde(default)]
    pub reference: Reference,
    /// True instances with fewer points than this in the reference are not counted.
    #[serde(default = "one")]
    #[schemars(range(min = 1))]
    pub min_truth_points: usize,
}

fn default_iou() -> f64 {
    0.5
}

impl Params for SegmentationParams {
    fn validate(&self) -> Vec<ParamIssue> {
        if self.iou_threshold > 0.0 && self.iou_threshold <= 1.0 {
            Vec::new()
        } else {
            vec![ParamIssue::new("iou_threshold", "must be in (0, 1]")]
        }
    }
}

/// The `evaluate.segmentation` plugin.
pub struct Segmentation;

impl Plugin for Segmentation {
    type Params = SegmentationParams;
    fn name(&self) -> &'static str {
        "evaluate.segmentation"
    }
    fn doc(&self) -> &'static str {
        "objects vs true instances by point IoU: precision/recall/F1 at a threshold, mean \
         best IoU, clustering accuracy per condition with the parts not recovered counted as \
         split, partial, merged or missed, adjusted Rand index"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        super::ports("segmented objects to score").0
    }
    fn outputs(&self) -> Vec<PortSpec> {
        super::ports("").1
    }
    fn build(&self, p: SegmentationParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(SegmentationNode {
            p,
            frames: PerFrame::new(),
        })))
    }
}

/// One frame's counts.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FrameScore {
    /// True objects counted.
    pub true_objects: usize,
    /// Objects.
    pub objects: usize,
    /// One-to-one pairs at IoU ≥ threshold.
    pub tp: usize,
    /// True objects recovered as exactly one cluster.
    pub recovered: usize,
    /// True objects that are the majority of two or more objects.
    pub split: usize,
    /// True objects that are the majority of one object, at an IoU below the threshold.
    #[serde(default)]
    pub partial: usize,
    /// True objects that are the majority of no object, with half of their points or more
    /// in objects.
    #[serde(default)]
    pub merged: usize,
    /// True objects that are the majority of no object, with most of their points in none.
    #[serde(default)]
    pub missed: usize,
    /// Sum over true objects of their best IoU.
    pub best_iou_sum: f64,
    /// Adjusted Rand index over the foreground points, when defined.
    pub ari: Option<f64>,
}

#[derive(serde::Serialize, serde::Deserialize)]
struct FrameRecord {
    condition: String,
    objects: usize,
    score: Option<FrameScore>,
}

struct SegmentationNode {
    p: SegmentationParams,
    frames: PerFrame<FrameRecord>,
}

impl Node for SegmentationNode {
    fn process(&self, ctx: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let objects = inputs.objects("objects")?;
        let score = PointTruth::from_ctx(ctx).and_then(|pt| self.score(ctx, &pt, objects));
        let mut out = Outputs::new().note("objects", objects.items.len() as f64);
        if let Some(s) = &score {
            out = out
                .note("true_objects", s.true_objects as f64)
                .note("matched", s.tp as f64)
                .note("recovered", s.recovered as f64);
            if let Some(a) = ratio(s.recovered as f64, s.true_objects as f64) {
                out = out.note("clustering_accuracy", a);
            }
            if let Some(a) = ratio(s.best_iou_sum, s.true_objects as f64) {
                out = out.note("mean_best_iou", a);
            }
            if let Some(a) = s.ari {
                out = out.note("ari", a);
            }
        }
        self.frames.insert(
            ctx.index,
            FrameRecord {
                condition: ctx.sequence.to_string(),
                objects: objects.items.len(),
                score,
            },
        );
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
            let all: Vec<&FrameRecord> = frames.values().collect();
            let mut m = summarize(&all);
            m.insert("iou_threshold".into(), json!(self.p.iou_threshold));
            m.insert("reference".into(), json!(self.p.reference.name()));
            if all.iter().any(|f| !f.condition.is_empty()) {
                let mut groups: BTreeMap<&str, Vec<&FrameRecord>> = BTreeMap::new();
                for f in &all {
                    let key = if f.condition.is_empty() {
                        "(none)"
                    } else {
                        f.condition.as_str()
                    };
                    groups.entry(key).or_default().push(f);
                }
                let by: serde_json::Map<String, serde_json::Value> = groups
                    .into_iter()
                    .map(|(k, v)| {
                        (
                            k.to_string(),
                            serde_json::Value::Object(summarize(&v).into_iter().collect()),
                        )
                    })
                    .collect();
                m.insert("by_condition".into(), serde_json::Value::Object(by));
            }
            m
        })))
    }
}

/// The metrics of a group of frames.
fn summarize(frames: &[&FrameRecord]) -> Metrics {
    let scored: Vec<&FrameScore> = frames.iter().filter_map(|f| f.score.as_ref()).collect();
    let sum = |f: fn(&FrameScore) -> usize| scored.iter().map(|s| f(s)).sum::<usize>();
    let (truth, objects, tp) = (sum(|s| s.true_objects), sum(|s| s.objects), sum(|s| s.tp));
    let precision = ratio(tp as f64, objects as f64);
    let recall = ratio(tp as f64, truth as f64);
    let best: f64 = scored.iter().map(|s| s.best_iou_sum).sum();
    let aris: Vec<f64> = scored.iter().filter_map(|s| s.ari).collect();
    let mut m = Metrics::new();
    m.insert("frames".into(), json!(frames.len()));
    m.insert(
        "frames_without_truth".into(),
        json!(frames.len() - scored.len()),
    );
    m.insert(
        "empty_frames".into(),
        json!(frames.iter().filter(|f| f.objects == 0).count()),
    );
    m.insert("true_objects".into(), json!(truth));
    m.insert("objects".into(), json!(objects));
    m.insert("tp".into(), json!(tp));
    m.insert("fp".into(), json!(objects - tp));
    m.insert("fn".into(), json!(truth - tp));
    m.insert("precision".into(), num(precision));
    m.insert("recall".into(), num(recall));
    m.insert("f1".into(), num(f1(precision, recall)));
    m.insert("mean_best_iou".into(), num(ratio(best, truth as f64)));
    m.insert("recovered".into(), json!(sum(|s| s.recovered)));
    m.insert("split".into(), json!(sum(|s| s.split)));
    m.insert("partial".into(), json!(sum(|s| s.partial)));
    m.insert("merged".into(), json!(sum(|s| s.merged)));
    m.insert("missed".into(), json!(sum(|s| s.missed)));
    m.insert(
        "clustering_accuracy".into(),
        num(ratio(sum(|s| s.recovered) as f64, truth as f64)),
    );
    m.insert("ari".into(), num(mean(aris.iter().copied())));
    m.insert("ari_frames".into(), json!(aris.len()));
    m
}

impl SegmentationNode {
    fn score(&self, ctx: &FrameContext, pt: &PointTruth, objects: &Objects) -> Option<FrameScore> {
        let truth = ctx.truth?;
        let cloud_ids = pt.instances(&objects.cloud.points);
        let per_object = object_instances(pt, objects, &cloud_ids);
        // Reference sizes, and the (true, predicted) labels of its foreground points.
        let (sizes, labels) = match self.p.reference {
            Reference::Clustered => {
                let pred = objects.point_ids();
                let sizes = instance_sizes(&cloud_ids, None);
                let labels: Vec<(i32, i32)> = cloud_ids
                    .iter()
                    .zip(&pred)
                    .filter(|(t, _)| **t >= 0)
                    .map(|(t, p)| (*t, *p))
                    .collect();
                (sizes, labels)
            }
            Reference::Source => {
                let source = ctx.source?;
                let instance = truth.instance.as_deref()?;
                let mut pred = vec![-1i32; instance.len()];
                for (k, o) in objects.items.iter().enumerate() {
                    for p in &o.cloud.points {
                        if let Some(slot) = pt.source_index(p).and_then(|i| pred.get_mut(i)) {
                            *slot = k as i32;
                        }
                    }
                }
                let sizes = instance_sizes(instance, Some(source));
                let labels = instance
                    .iter()
                    .zip(&pred)
                    .zip(&source.points)
                    .filter(|((t, _), p)| **t >= 0 && flow_core::cloud::is_finite(p))
                    .map(|((t, q), _)| (*t, *q))
                    .collect();
                (sizes, labels)
            }
        };
        Some(score_frame(
            &per_object,
            &sizes,
            &labels,
            self.p.iou_threshold,
            self.p.min_truth_points,
        ))
    }
}

/// Scores one frame: `per_object` the true instance of each object's points, `sizes`
/// the reference points per instance, `labels` the `(true, predicted)` labels of the
/// reference's foreground points.
pub fn score_frame(
    per_object: &[Vec<i32>],
    sizes: &HashMap<i32, usize>,
    labels: &[(i32, i32)],
    threshold: f64,
    min_truth_points: usize,
) -> FrameScore {
    let mut truth: Vec<(i32, usize)> = sizes
        .iter()
        .filter(|(_, n)| **n >= min_truth_points.max(1))
        .map(|(&id, &n)| (id, n))
        .collect();
    truth.sort_unstable();
    let slot: HashMap<i32, usize> = truth.iter().enumerate().map(|(k, t)| (t.0, k)).collect();
    let mut best = vec![0.0f64; truth.len()];
    let mut majority_of = vec![Vec::<(usize, f64)>::new(); truth.len()];
    let mut in_objects = vec![0usize; truth.len()];
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (o, ids) in per_object.iter().enumerate() {
        let mut inter: HashMap<i32, usize> = HashMap::new();
        for &i in ids {
            *inter.entry(i).or_default() += 1;
        }
        let iou_with = |g: usize| {
            let n = *inter.get(&truth[g].0).unwrap_or(&0) as f64;
            let union = (ids.len() as f64 + truth[g].1 as f64 - n).max(n);
            ratio(n, union).unwrap_or(0.0)
        };
        for (&id, &n) in inter.iter().filter(|(id, _)| **id >= 0) {
            if let Some(&g) = slot.get(&id) {
                in_objects[g] += n;
                let iou = iou_with(g);
                best[g] = best[g].max(iou);
                if iou >= threshold {
                    pairs.push((iou, o, g));
                }
            }
        }
        if let Some(g) = majority(ids).and_then(|(id, _, _)| slot.get(&id).copied()) {
            majority_of[g].push((o, iou_with(g)));
        }
    }
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    let mut used_o = vec![false; per_object.len()];
    let mut used_g = vec![false; truth.len()];
    let mut tp = 0;
    for (_, o, g) in pairs {
        if !used_o[o] && !used_g[g] {
            used_o[o] = true;
            used_g[g] = true;
            tp += 1;
        }
    }
    let recovered = majority_of
        .iter()
        .filter(|v| v.len() == 1 && v[0].1 >= threshold)
        .count();
    let split = majority_of.iter().filter(|v| v.len() >= 2).count();
    let partial = majority_of
        .iter()
        .filter(|v| v.len() == 1 && v[0].1 < threshold)
        .count();
    let merged = (0..truth.len())
        .filter(|&g| majority_of[g].is_empty() && 2 * in_objects[g] >= truth[g].1)
        .count();
    FrameScore {
        true_objects: truth.len(),
        objects: per_object.len(),
        tp,
        recovered,
        split,
        partial,
        merged,
        missed: truth.len() - recovered - split - partial - merged,
        best_iou_sum: best.iter().sum(),
        ari: adjusted_rand_index(labels),
    }
}

/// Adjusted Rand index of the partitions given as `(a, b)` label pairs, one per point
/// (Hubert & Arabie); `None` for fewer than two points, 1 for two equal trivial
/// partitions (all in one group, or all apart).
pub fn adjusted_rand_index(labels: &[(i32, i32)]) -> Option<f64> {
    let n = labels.len();
    if n < 2 {
        return None;
    }
    let pairs = |k: u64| (k * k.saturating_sub(1) / 2) as f64;
    let mut cells: HashMap<(i32, i32), u64> = HashMap::new();
    let mut rows: HashMap<i32, u64> = HashMap::new();
    let mut cols: HashMap<i32, u64> = HashMap::new();
    for &(a, b) in labels {
        *cells.entry((a, b)).or_default() += 1;
        *rows.entry(a).or_default() += 1;
        *cols.entry(b).or_default() += 1;
    }
    let index: f64 = cells.values().map(|&k| pairs(k)).sum();
    let sa: f64 = rows.values().map(|&k| pairs(k)).sum();
    let sb: f64 = cols.values().map(|&k| pairs(k)).sum();
    let expected = sa * sb / pairs(n as u64);
    let max = (sa + sb) / 2.0;
    let denom = max - expected;
    if denom == 0.0 {
        return Some(if index == max { 1.0 } else { 0.0 });
    }
    Some((index - expected) / denom)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::evaluate::matching::tests::{frame, objects_of};
    use flow_core::testkit::TestNode;

    #[test]
    fn ari_matches_worked_examples() {
        // [0,0,1,1] vs [0,0,1,2]: index 1, Σa 2, Σb 1, C(4,2) 6 → (1 − 1/3)/(3/2 − 1/3) = 4/7.
        let l = [(0, 0), (0, 0), (1, 1), (1, 2)];
        assert!((adjusted_rand_index(&l).unwrap() - 4.0 / 7.0).abs() < 1e-12);
        // [0,0,1,1] vs [0,1,0,1]: index 0, expected 2/3, max 2 → −1/2.
        let l = [(0, 0), (0, 1), (1, 0), (1, 1)];
        assert!((adjusted_rand_index(&l).unwrap() + 0.5).abs() < 1e-12);
        // The same partition under other names scores 1.
        let l = [(0, 5), (0, 5), (1, 7), (2, 3)];
        assert!((adjusted_rand_index(&l).unwrap() - 1.0).abs() < 1e-12);
        assert_eq!(adjusted_rand_index(&[(0, 0), (0, 0)]), Some(1.0));
        assert_eq!(adjusted_rand_index(&[(0, 0)]), None);
    }

    fn sizes(v: &[(i32, usize)]) -> HashMap<i32, usize> {
        v.iter().copied().collect()
    }

    #[test]
    fn split_and_merged_objects_are_not_recovered() {
        // Instances 0 (10 points), 1 (10), 2 (4).
        let s = sizes(&[(0, 10), (1, 10), (2, 4)]);
        let per_object = vec![
            // Instance 0 split 7 + 3: IoU 0.7 and 0.3, both mostly instance 0.
            vec![0; 7],
            vec![0; 3],
            // Instance 1 merged with instance 2: IoU 10/14 for 1, 4/14 for 2.
            [vec![1; 10], vec![2; 4]].concat(),
        ];
        let f = score_frame(&per_object, &s, &[], 0.5, 1);
        assert_eq!(f.true_objects, 3);
        assert_eq!(f.tp, 2, "0 ↔ first object, 1 ↔ merged object");
        assert_eq!(
            f.recovered, 1,
            "only instance 1 is one cluster with IoU ≥ 0.5"
        );
        assert_eq!(f.split, 1);
        assert_eq!(
            (f.partial, f.merged, f.missed),
            (0, 1, 0),
            "instance 2 merged"
        );
        assert!((f.best_iou_sum - (0.7 + 10.0 / 14.0 + 4.0 / 14.0)).abs() < 1e-12);
        // min_truth_points leaves the small instance out.
        let f = score_frame(&per_object, &s, &[], 0.5, 5);
        assert_eq!(f.true_objects, 2);
    }

    /// Every true object falls in exactly one of recovered, split, partial, merged, missed.
    #[test]
    fn the_breakdown_adds_up_to_the_true_objects() {
        let s = sizes(&[(0, 10), (1, 6), (2, 10), (3, 10)]);
        let per_object = vec![
            // 4 of instance 0's 10 points alone: its majority, IoU 0.4: partial.
            vec![0; 4],
            // Instance 2 whole with 3 of instance 1's 6: 2 recovered (IoU 10/13), 1 merged.
            [vec![2; 10], vec![1; 3]].concat(),
            // 2 of instance 3's points in a mostly-background object: 3 missed.
            [vec![3; 2], vec![-1; 3]].concat(),
        ];
        let f = score_frame(&per_object, &s, &[], 0.5, 1);
        let parts = (f.recovered, f.split, f.partial, f.merged, f.missed);
        assert_eq!(parts, (1, 0, 1, 1, 1));
        // Half of an instance's points in objects already counts as merged.
        let per_object = vec![[vec![2; 10], vec![1; 2]].concat()];
        let f = score_frame(&per_object, &s, &[], 0.5, 1);
        assert_eq!(
            (f.merged, f.missed),
            (0, 3),
            "1 has 2 of 6 in objects: missed"
        );
        let per_object = vec![[vec![2; 10], vec![1; 3]].concat()];
        assert_eq!(score_frame(&per_object, &s, &[], 0.5, 1).merged, 1);
    }

    #[test]
    fn the_node_reports_per_condition_and_handles_missing_truth() {
        let (truth, cloud) = frame();
        let mut node = TestNode::build(&Segmentation, "seg", serde_json::json!({})).unwrap();
        // Instances 0 and 1 exactly, instance 2 missing; a background object.
        let objects = Value::from(objects_of(
            &cloud,
            &[(0..10).collect(), (10..20).collect(), (30..35).collect()],
        ));
        let out = node
            .run_truth(0, &truth, &cloud, &[("objects", &objects)])
            .unwrap();
        assert_eq!(out.notes()["recovered"], serde_json::json!(2.0));
        let empty = Value::from(Objects {
            cloud: cloud.clone(),
            items: Vec::new(),
        });
        node.run_truth(1, &truth, &cloud, &[("objects", &empty)])
            .unwrap();
        node.run_frame(2, None, &[("objects", &objects)]).unwrap();
        let m = node.finish().unwrap().unwrap();
        assert_eq!(m["frames"], serde_json::json!(3));
        assert_eq!(m["frames_without_truth"], serde_json::json!(1));
        assert_eq!(m["empty_frames"], serde_json::json!(1));
        assert_eq!(m["true_objects"], serde_json::json!(6));
        assert_eq!(m["tp"], serde_json::json!(2));
        assert_eq!(m["precision"], serde_json::json!(2.0 / 3.0));
        assert_eq!(m["recall"], serde_json::json!(2.0 / 6.0));
        assert_eq!(m["clustering_accuracy"], serde_json::json!(2.0 / 6.0));
        assert!(!m.contains_key("by_condition"), "no sequences named");
        // Frame 0's ARI over 30 foreground points: truth {10,10,10}, predicted
        // {10,10, 10 unclustered} — the same partition.
        assert_eq!(m["ari_frames"], serde_json::json!(2));
    }

    #[test]
    fn source_reference_counts_points_the_filters_dropped() {
        let (truth, cloud) = frame();
        // The segmenter saw only the first 4 points of instance 0 and all of 1: against
        // the source, the first object's IoU is 4/10.
        let seen: Vec<usize> = (0..4).chain(10..20).collect();
        let sub = std::sync::Arc::new(cloud.select(&seen));
        let objects = Value::from(objects_of(&sub, &[(0..4).collect(), (4..14).collect()]));
        for (reference, recovered) in [("clustered", 2.0), ("source", 1.0)] {
            let mut node = TestNode::build(
                &Segmentation,
                "seg",
                serde_json::json!({"reference": reference}),
            )
            .unwrap();
            let out = node
                .run_truth(0, &truth, &cloud, &[("objects", &objects)])
                .unwrap();
            assert_eq!(
                out.notes()["recovered"],
                serde_json::json!(recovered),
                "{reference}"
            );
            assert_eq!(
                out.notes()["true_objects"],
                serde_json::json!(if reference == "source" { 3.0 } else { 2.0 })
            );
        }
        assert!(
            TestNode::build(
                &Segmentation,
                "s",
                serde_json::json!({"iou_threshold": 0.0})
            )
            .is_err()
        );
    }
}
