//! `evaluate.recognition`: confusion matrix and per-class scores of the objects' labels.
//!
//! Rows are true classes plus `background`, columns predicted classes plus `none`:
//! - an object matched to a true object (module `matching`: majority instance with at
//!   least `min_fraction` of its points, one object per true object) adds to
//!   `[true class][predicted class]`, or `[true class][none]` when it has no label;
//! - an object with no clear match, or a duplicate of a matched one, adds to
//!   `[background][predicted]` (a false positive of its predicted class);
//! - a true object no object matched adds to `[true class][none]` (a miss).
//!
//! `missed` counts the true objects no object matched, `unlabeled` the matched objects
//! without a label, `none_predicted` their sum (the `none` column of the true rows),
//! `false_positives` the labeled entries of the background row.
//!
//! Per class `c`, one-vs-rest over the whole matrix (the bin-picking study's Table 6 and
//! Eqs 15–18): `TP = M[c][c]`, `FP` = the rest of column `c`, `FN` = the rest of row `c`,
//! `TN` = everything else; accuracy `(TP + TN) / N`, precision `TP / (TP + FP)`, recall
//! `TP / (TP + FN)`, F1 `2PR / (P + R)`; a 0/0 is `null`. Overall accuracy is the correct
//! share of all entries: the diagonal plus unlabeled background (`[background][none]`)
//! over `N`; it charges the segmentation's misses and fragments too. The classifier
//! alone is `classification_accuracy`: the diagonal over the objects that matched a true
//! object and got a class (the true-class rows without the `none` column). Macro scores are the means over classes of the defined per-class values.
//! True objects whose label is not one of the graph's classes are left out (counted).

use flow_core::prelude::*;
use serde_json::json;

use super::matching::match_objects;
use super::{PerFrame, check_share, f1, mean, num, ratio};

/// Parameters of `evaluate.recognition`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RecognitionParams {
    /// Share of an object's points that must belong to one true object for the object
    /// to count as that object; below it the object is background.
    #[serde(default = "half")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub min_fraction: f64,
    /// True objects with fewer points than this in the source cloud are not counted.
    #[serde(default = "one")]
    #[schemars(range(min = 1))]
    pub min_truth_points: usize,
}

pub(crate) fn half() -> f64 {
    0.5
}
pub(crate) fn one() -> usize {
    1
}

impl Params for RecognitionParams {
    fn validate(&self) -> Vec<ParamIssue> {
        check_share("min_fraction", self.min_fraction)
    }
}

/// The `evaluate.recognition` plugin.
pub struct Recognition;

impl Plugin for Recognition {
    type Params = RecognitionParams;
    fn name(&self) -> &'static str {
        "evaluate.recognition"
    }
    fn doc(&self) -> &'static str {
        "confusion matrix (true classes + background × predicted + none) and one-vs-rest \
         accuracy, precision, recall, F1 per class and macro, from the frames' ground truth"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        super::ports("classified objects to score").0
    }
    fn outputs(&self) -> Vec<PortSpec> {
        super::ports("").1
    }
    fn build(&self, p: RecognitionParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(RecognitionNode {
            p,
            frames: PerFrame::new(),
        })))
    }
}

/// A matrix entry: `(true row, predicted column)`, `None` for background / none.
type Cell = (Option<usize>, Option<usize>);

/// One frame's entries.
#[derive(Default, serde::Serialize, serde::Deserialize)]
struct FrameCells {
    has_truth: bool,
    objects: usize,
    cells: Vec<Cell>,
    duplicates: usize,
    unknown_truth: usize,
    missed: usize,
    unlabeled: usize,
}

struct RecognitionNode {
    p: RecognitionParams,
    frames: PerFrame<FrameCells>,
}

impl Node for RecognitionNode {
    fn process(&self, ctx: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let objects = inputs.objects("objects")?;
        let mut rec = FrameCells {
            objects: objects.items.len(),
            ..Default::default()
        };
        let mut out = Outputs::new().note("objects", objects.items.len() as f64);
        if let Some(m) = match_objects(ctx, objects, self.p.min_fraction, self.p.min_truth_points) {
            rec.has_truth = true;
            for (k, o) in objects.items.iter().enumerate() {
                let pred = o.label.as_ref().map(|l| l.class);
                match m.matched[k] {
                    Some(t) => match m.truth[t].class {
                        Some(c) => {
                            rec.unlabeled += usize::from(pred.is_none());
                            rec.cells.push((Some(c), pred));
                        }
                        None => rec.unknown_truth += 1,
                    },
                    None => {
                        rec.duplicates += usize::from(m.duplicate[k]);
                        rec.cells.push((None, pred));
                    }
                }
            }
            for (t, found) in m.found().into_iter().enumerate() {
                if !found {
                    match m.truth[t].class {
                        Some(c) => {
                            rec.missed += 1;
                            rec.cells.push((Some(c), None));
                        }
                        None => rec.unknown_truth += 1,
                    }
                }
            }
            let count =
                |f: &dyn Fn(&Cell) -> bool| rec.cells.iter().filter(|c| f(c)).count() as f64;
            out = out
                .note("true_objects", m.truth.len() as f64)
                .note("correct", count(&|(r, c)| r.is_some() && r == c))
                .note("missed", rec.missed as f64)
                .note(
                    "false_positives",
                    count(&|(r, c)| r.is_none() && c.is_some()),
                );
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

    fn finish(&self, ctx: &FinishContext) -> NodeResult<Option<Metrics>> {
        Ok(Some(self.frames.with(|frames| {
            let mut names: Vec<String> = ctx.classes.to_vec();
            let top = frames
                .values()
                .flat_map(|f| f.cells.iter())
                .flat_map(|(r, c)| [*r, *c])
                .flatten()
                .max();
            while top.is_some_and(|t| t >= names.len()) {
                names.push(format!("class_{}", names.len()));
            }
            let n = names.len();
            let mut matrix = vec![vec![0u64; n + 1]; n + 1];
            for (r, c) in frames.values().flat_map(|f| f.cells.iter()) {
                matrix[r.unwrap_or(n)][c.unwrap_or(n)] += 1;
            }
            let mut m = confusion_metrics(&matrix, &names);
            let with_truth = frames.values().filter(|f| f.has_truth).count();
            m.insert("frames".into(), json!(frames.len()));
            m.insert(
                "frames_without_truth".into(),
                json!(frames.len() - with_truth),
            );
            m.insert(
                "empty_frames".into(),
                json!(frames.values().filter(|f| f.objects == 0).count()),
            );
            m.insert(
                "objects".into(),
                json!(frames.values().map(|f| f.objects).sum::<usize>()),
            );
            m.insert(
                "duplicates".into(),
                json!(frames.values().map(|f| f.duplicates).sum::<usize>()),
            );
            m.insert(
                "missed".into(),
                json!(frames.values().map(|f| f.missed).sum::<usize>()),
            );
            m.insert(
                "unlabeled".into(),
                json!(frames.values().map(|f| f.unlabeled).sum::<usize>()),
            );
            m.insert(
                "unknown_truth_labels".into(),
                json!(frames.values().map(|f| f.unknown_truth).sum::<usize>()),
            );
            m.insert("min_fraction".into(), json!(self.p.min_fraction));
            m
        })))
    }
}

/// Scores of a confusion matrix of `names.len() + 1` rows (true classes, background) and
/// columns (predicted classes, none), as the module documentation defines them.
pub fn confusion_metrics(matrix: &[Vec<u64>], names: &[String]) -> Metrics {
    let n = names.len();
    let cell = |r: usize, c: usize| {
        matrix
            .get(r)
            .and_then(|row| row.get(c))
            .copied()
            .unwrap_or(0) as f64
    };
    let total: f64 = (0..=n)
        .flat_map(|r| (0..=n).map(move |c| (r, c)))
        .map(|(r, c)| cell(r, c))
        .sum();
    let correct: f64 = (0..=n).map(|c| cell(c, c)).sum();
    let mut per_class = serde_json::Map::new();
    let mut macro_acc = Vec::new();
    let mut macro_p = Vec::new();
    let mut macro_r = Vec::new();
    let mut macro_f = Vec::new();
    for (c, name) in names.iter().enumerate() {
        let tp = cell(c, c);
        let row: f64 = (0..=n).map(|k| cell(c, k)).sum();
        let col: f64 = (0..=n).map(|r| cell(r, c)).sum();
        let (fp, fneg) = (col - tp, row - tp);
        let tn = total - tp - fp - fneg;
        let accuracy = ratio(tp + tn, total);
        let precision = ratio(tp, tp + fp);
        let recall = ratio(tp, tp + fneg);
        let f = f1(precision, recall);
        macro_acc.extend(accuracy);
        macro_p.extend(precision);
        macro_r.extend(recall);
        macro_f.extend(f);
        per_class.insert(
            name.clone(),
            json!({
                "support": row, "predicted": col,
                "tp": tp, "fp": fp, "fn": fneg, "tn": tn,
                "accuracy": num(accuracy), "precision": num(precision),
                "recall": num(recall), "f1": num(f),
            }),
        );
    }
    let mut rows: Vec<String> = names.to_vec();
    rows.push("background".into());
    let mut columns: Vec<String> = names.to_vec();
    columns.push("none".into());
    let none_predicted: f64 = (0..n).map(|r| cell(r, n)).sum();
    let false_positives: f64 = (0..n).map(|c| cell(n, c)).sum();
    let mut m = Metrics::new();
    m.insert("classes".into(), json!(names));
    m.insert(
        "confusion".into(),
        json!({"rows": rows, "columns": columns, "matrix": matrix}),
    );
    m.insert("total".into(), json!(total));
    m.insert(
        "true_objects".into(),
        json!(total - (0..=n).map(|c| cell(n, c)).sum::<f64>()),
    );
    m.insert("none_predicted".into(), json!(none_predicted));
    m.insert("false_positives".into(), json!(false_positives));
    m.insert("accuracy".into(), num(ratio(correct, total)));
    // The classifier alone: among objects matched to a true object and given a class,
    // the share given the right one (the study's recognition accuracy of segmented parts).
    let labelled_matched: f64 = (0..n)
        .flat_map(|r| (0..n).map(move |c| (r, c)))
        .map(|(r, c)| cell(r, c))
        .sum();
    let diagonal: f64 = (0..n).map(|c| cell(c, c)).sum();
    m.insert(
        "classification_accuracy".into(),
        num(ratio(diagonal, labelled_matched)),
    );
    m.insert("per_class".into(), serde_json::Value::Object(per_class));
    m.insert(
        "macro".into(),
        json!({
            "accuracy": num(mean(macro_acc)), "precision": num(mean(macro_p)),
            "recall": num(mean(macro_r)), "f1": num(mean(macro_f)),
        }),
    );
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::evaluate::matching::tests::{frame, objects_of};
    use flow_core::testkit::{TestNode, TestOptions};
    use std::sync::Arc;

    fn names(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    fn get(m: &Metrics, path: &[&str]) -> serde_json::Value {
        let mut v = m.get(path[0]).cloned().unwrap_or_default();
        for k in &path[1..] {
            v = v.get(*k).cloned().unwrap_or_default();
        }
        v
    }

    fn close(v: serde_json::Value, x: f64) -> bool {
        v.as_f64().is_some_and(|y| (y - x).abs() < 1e-12)
    }

    /// A four-class matrix (rows true, columns predicted; no background, nothing
    /// missed) with its one-vs-rest scores worked by hand. The study's Table 6 is not
    /// in `shared/design`, so its published figures could not be reproduced here.
    #[test]
    fn a_four_class_matrix_gives_hand_computed_scores() {
        let classes = names(&["tee", "elbow", "straight", "threaded"]);
        let matrix = vec![
            vec![48, 1, 1, 0, 0],
            vec![2, 45, 0, 3, 0],
            vec![0, 0, 50, 0, 0],
            vec![0, 4, 1, 45, 0],
            vec![0, 0, 0, 0, 0],
        ];
        let m = confusion_metrics(&matrix, &classes);
        // N = 200, correct = 48 + 45 + 50 + 45 = 188.
        assert!(close(get(&m, &["accuracy"]), 188.0 / 200.0));
        // tee: TP 48, FP 2 (elbow row), FN 2 → P = R = 0.96, TN = 148.
        assert!(close(get(&m, &["per_class", "tee", "precision"]), 0.96));
        assert!(close(get(&m, &["per_class", "tee", "recall"]), 0.96));
        assert!(close(get(&m, &["per_class", "tee", "f1"]), 0.96));
        assert!(close(
            get(&m, &["per_class", "tee", "accuracy"]),
            196.0 / 200.0
        ));
        // elbow: TP 45, FP 1 + 4 = 5, FN 5 → P = R = 0.9; TN = 145.
        assert!(close(get(&m, &["per_class", "elbow", "precision"]), 0.9));
        assert!(close(
            get(&m, &["per_class", "elbow", "accuracy"]),
            190.0 / 200.0
        ));
        // straight: TP 50, FP 2, FN 0 → P = 50/52, R = 1, F1 = 100/102.
        assert!(close(
            get(&m, &["per_class", "straight", "precision"]),
            50.0 / 52.0
        ));
        assert!(close(get(&m, &["per_class", "straight", "recall"]), 1.0));
        assert!(close(
            get(&m, &["per_class", "straight", "f1"]),
            100.0 / 102.0
        ));
        // threaded: TP 45, FP 3, FN 5 → P = 45/48, R = 0.9, F1 = 90/98.
        assert!(close(
            get(&m, &["per_class", "threaded", "precision"]),
            45.0 / 48.0
        ));
        assert!(close(get(&m, &["per_class", "threaded", "recall"]), 0.9));
        assert!(close(
            get(&m, &["per_class", "threaded", "f1"]),
            90.0 / 98.0
        ));
        assert_eq!(get(&m, &["per_class", "threaded", "tn"]), json!(147.0));
        let macro_r = (0.96 + 0.9 + 1.0 + 0.9) / 4.0;
        assert!(close(get(&m, &["macro", "recall"]), macro_r));
        let macro_p = (0.96 + 0.9 + 50.0 / 52.0 + 45.0 / 48.0) / 4.0;
        assert!(close(get(&m, &["macro", "precision"]), macro_p));
    }

    #[test]
    fn classification_accuracy_leaves_out_misses_and_background() {
        let classes = names(&["a", "b"]);
        // 7 of 9 matched and classified objects right; 3 misses and 5 background
        // objects count against `accuracy` only.
        let matrix = vec![vec![4, 1, 2], vec![1, 3, 1], vec![3, 2, 0]];
        let m = confusion_metrics(&matrix, &classes);
        assert!(close(get(&m, &["classification_accuracy"]), 7.0 / 9.0));
        assert!(close(get(&m, &["accuracy"]), 7.0 / 17.0));
    }

    #[test]
    fn an_unpredicted_class_has_undefined_precision() {
        let classes = names(&["a", "b"]);
        let matrix = vec![vec![3, 0, 0], vec![2, 0, 1], vec![1, 0, 0]];
        let m = confusion_metrics(&matrix, &classes);
        assert_eq!(
            get(&m, &["per_class", "b", "precision"]),
            serde_json::Value::Null
        );
        assert!(close(get(&m, &["per_class", "b", "recall"]), 0.0));
        // a: TP 3, FP 2 + 1 (background) → P = 0.5.
        assert!(close(get(&m, &["per_class", "a", "precision"]), 0.5));
        assert!(
            close(get(&m, &["macro", "precision"]), 0.5),
            "over defined classes"
        );
        assert_eq!(get(&m, &["none_predicted"]), json!(1.0));
        assert_eq!(get(&m, &["false_positives"]), json!(1.0));
    }

    fn labeled(mut o: Objects, labels: &[Option<usize>]) -> Objects {
        for (item, l) in o.items.iter_mut().zip(labels) {
            item.label = l.map(|class| Label { class, score: 1.0 });
        }
        o
    }

    #[test]
    fn the_node_fills_the_matrix_from_truth_and_handles_frames_without_it() {
        let (truth, cloud) = frame();
        let opts = TestOptions {
            classes: names(&["tee", "elbow"]),
            ..Default::default()
        };
        let mut node = TestNode::build_with(&Recognition, "recognition", json!({}), opts).unwrap();
        // Object 0 = instance 0 (tee, called tee); object 1 = instance 1 (elbow, called
        // tee); object 2 = six points of instance 2 plus five of background (majority
        // instance 2 with 6/11 ≥ 0.5, called elbow); object 3 = background, called tee;
        // object 4 = four more points of instance 2 (a duplicate; unlabeled).
        let objects = labeled(
            objects_of(
                &cloud,
                &[
                    (0..10).collect(),
                    (10..20).collect(),
                    (20..26).chain(30..35).collect(),
                    vec![30, 31],
                    (26..30).collect(),
                ],
            ),
            &[Some(0), Some(0), Some(1), Some(0), None],
        );
        let v = Value::from(objects);
        let out = node
            .run_truth(0, &truth, &cloud, &[("objects", &v)])
            .unwrap();
        assert_eq!(out.notes()["correct"], json!(1.0));
        assert_eq!(out.notes()["false_positives"], json!(1.0));
        let Some(Value::Objects(passed)) = out.get("objects") else {
            panic!("objects pass through")
        };
        assert_eq!(passed.items.len(), 5);
        // A frame with nothing found: three misses.
        let none = Value::from(Objects {
            cloud: Arc::clone(&cloud),
            items: Vec::new(),
        });
        let out = node
            .run_truth(1, &truth, &cloud, &[("objects", &none)])
            .unwrap();
        assert_eq!(out.notes()["missed"], json!(3.0));
        // A frame without truth is counted, not scored.
        node.run_frame(2, None, &[("objects", &v)]).unwrap();
        let m = node.finish().unwrap().unwrap();
        assert_eq!(
            get(&m, &["confusion", "matrix"]),
            json!([[1, 1, 2], [1, 0, 1], [1, 0, 1]])
        );
        assert_eq!(get(&m, &["frames"]), json!(3));
        assert_eq!(get(&m, &["frames_without_truth"]), json!(1));
        assert_eq!(get(&m, &["empty_frames"]), json!(1));
        assert_eq!(get(&m, &["duplicates"]), json!(1));
        assert_eq!(get(&m, &["missed"]), json!(3));
        assert_eq!(get(&m, &["unlabeled"]), json!(0));
        // tee: TP 1, FP 1 (elbow called tee) + 1 (background) → P = 1/3; FN 1 (called
        // elbow) + 2 (missed) → R = 1/4.
        assert!(close(
            get(&m, &["per_class", "tee", "precision"]),
            1.0 / 3.0
        ));
        assert!(close(get(&m, &["per_class", "tee", "recall"]), 0.25));
        // Correct: [tee][tee] + [background][none] = 2 of 8.
        assert!(close(get(&m, &["accuracy"]), 2.0 / 8.0));
    }
}
