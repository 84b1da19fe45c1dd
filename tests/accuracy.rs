//! Bin-picking recognition accuracy per stacking condition (issue 7's protocol): for each
//! of `separated`, `piled` and `arbitrary`, `graphs/binpick.yaml` trains its forest on 60
//! `sim.binpick` scenes of that condition and is tested on 30 other scenes of it (the
//! train and test sources draw their own scenes). Prints and checks, per condition, the
//! classification accuracy of the matched parts, the overall recognition accuracy (which
//! also charges the segmentation's misses and fragments) and the clustering accuracy.
//!
//! The floors are the figures this graph reaches (docs/performance.md, "Classifiers
//! (issue 7)") less a small margin, so a regression fails; the issue's targets (≥ 0.99 on
//! `separated` and `piled`, ≥ 0.95 on `arbitrary`) are printed next to them and not met.
//!
//! The same for `graphs/binpick-pointnet.yaml` (issue 8's targets are the same), and
//! PointNet on the primitive shapes (issue 8's target, ≥ 0.90 on partial views of the
//! YCB-like sizes after training on `aps_error`).
//!
//! Release only (a debug build trains for minutes):
//! `cargo test --release --test accuracy -- --ignored --nocapture`.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: a failure is the report

mod common;

use common::{flow, summary, text};

/// One condition's floors: classification accuracy of matched parts, overall recognition
/// accuracy, clustering accuracy; and the target for the recognition accuracy.
struct Floor {
    condition: &'static str,
    classification: f64,
    overall: f64,
    clustering: f64,
    target: f64,
}

const FLOORS: [Floor; 3] = [
    Floor {
        condition: "separated",
        classification: 0.93,
        overall: 0.87,
        clustering: 0.89,
        target: 0.99,
    },
    Floor {
        condition: "piled",
        classification: 0.71,
        overall: 0.58,
        clustering: 0.78,
        target: 0.99,
    },
    Floor {
        condition: "arbitrary",
        classification: 0.69,
        overall: 0.59,
        clustering: 0.81,
        target: 0.95,
    },
];

/// PointNet's floors in `graphs/binpick-pointnet.yaml` (same protocol; the segmentation
/// is the same, so are its floors).
const POINTNET_FLOORS: [Floor; 3] = [
    Floor {
        condition: "separated",
        classification: 0.92,
        overall: 0.86,
        clustering: 0.89,
        target: 0.99,
    },
    Floor {
        condition: "piled",
        classification: 0.74,
        overall: 0.61,
        clustering: 0.78,
        target: 0.99,
    },
    Floor {
        condition: "arbitrary",
        classification: 0.73,
        overall: 0.63,
        clustering: 0.81,
        target: 0.95,
    },
];

#[test]
#[ignore = "release-mode test: trains three forests on 60 scenes each (about a minute on 2 cores)"]
fn binpick_recognition_per_condition_trained_on_60_tested_on_30() {
    per_condition("graphs/binpick.yaml", &FLOORS);
}

#[test]
#[ignore = "release-mode test: trains PointNet three times on 60 scenes each (about 3 minutes on 2 cores)"]
fn binpick_pointnet_recognition_per_condition_trained_on_60_tested_on_30() {
    per_condition("graphs/binpick-pointnet.yaml", &POINTNET_FLOORS);
}

/// Runs `graph` once per condition (trained on 60 scenes of it, tested on 30 others),
/// prints the scores beside the floors and the targets, and fails below a floor.
fn per_condition(graph: &str, floors: &[Floor]) {
    let dir = tempfile::tempdir().unwrap();
    let models = dir.path().join("models");
    let mut failures = Vec::new();
    for f in floors {
        let out = dir.path().join(f.condition);
        let sets = [
            format!("train.stacking={}", f.condition),
            "train.scenes=60".to_string(),
            format!("source.stacking={}", f.condition),
            "source.scenes=30".to_string(),
            "out.timings=false".to_string(),
        ];
        let mut args = vec!["run", graph];
        for s in &sets {
            args.extend(["--set", s.as_str()]);
        }
        args.extend([
            "--models",
            models.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        let o = flow(&args);
        assert!(o.status.success(), "{}: {}", f.condition, text(&o).1);
        let s = summary(&out);
        let m = &s["metrics"];
        let r = &m["recognition"];
        let seg = &m["segmentation"];
        assert_eq!(s["frames"].as_u64(), Some(30), "{}", f.condition);
        let by = &seg["by_condition"][f.condition];
        assert!(
            by.is_object(),
            "{}: every frame is of this condition",
            f.condition
        );
        let classification = r["classification_accuracy"].as_f64().unwrap();
        let overall = r["accuracy"].as_f64().unwrap();
        let clustering = by["clustering_accuracy"].as_f64().unwrap();
        println!(
            "{graph} {:<10} classification {classification:.4} (floor {:.2}) · recognition \
             {overall:.4} (floor {:.2}, issue target {:.2}{}) · clustering {clustering:.4} \
             (floor {:.2}) · confusion {}",
            f.condition,
            f.classification,
            f.overall,
            f.target,
            if overall >= f.target {
                " met"
            } else {
                " not met"
            },
            f.clustering,
            r["confusion"]["matrix"],
        );
        for (name, got, floor) in [
            ("classification accuracy", classification, f.classification),
            ("recognition accuracy", overall, f.overall),
            ("clustering accuracy", clustering, f.clustering),
        ] {
            if got < floor {
                failures.push(format!("{}: {name} {got:.4} < {floor}", f.condition));
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
#[ignore = "release-mode test: trains PointNet for 10 epochs on 591 shapes (about 80 s on 2 cores)"]
fn primitives_pointnet_recognises_partial_views_of_ycb_sizes() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let o = flow(&[
        "run",
        "graphs/primitives-pointnet.yaml",
        "--models",
        dir.path().join("models").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o).1);
    let s = summary(&out);
    assert_eq!(s["frames"].as_u64(), Some(560));
    let r = &s["metrics"]["recognition"];
    let acc = r["classification_accuracy"].as_f64().unwrap();
    println!(
        "PointNet on ycb_similar partial views: accuracy {acc:.4} (issue target 0.90) · \
         confusion {}",
        r["confusion"]["matrix"]
    );
    // Issue 8's target is 0.90; 10 epochs measured 0.98–0.99 (docs/performance.md).
    assert!(acc >= 0.95, "accuracy {acc}");
}
