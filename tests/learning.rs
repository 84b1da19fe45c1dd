//! The training path end to end: `flow run` trains missing models first, model headers
//! catch a graph that changed, `flow compare` and `flow sweep` drive whole runs.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: a failure is the report

mod common;

use common::{flow, summary, text};

fn s(p: &std::path::Path) -> &str {
    p.to_str().expect("utf-8 path")
}

#[test]
fn run_trains_a_missing_model_first_then_reuses_it() {
    let dir = tempfile::tempdir().unwrap();
    let models = dir.path().join("models");
    let args = ["run", "tests/graphs/learn.yaml", "--models", s(&models)];
    let o = flow(&args);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("node `learner` has no model at"), "{err}");
    assert!(err.contains("training it first"), "{err}");
    assert!(err.contains("flow: trained on 6 frames"), "{err}");
    assert!(out.contains("\"model_frames\":6"), "{out}");
    let o = flow(&args);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    assert!(
        !err.contains("training it first"),
        "the model is reused: {err}"
    );
    assert!(out.contains("\"model_frames\":6"), "{out}");
    // Another setting of the learner is another model: trained again, under its own name.
    let mut other = args.to_vec();
    other.extend(["--set", "learner.level=2"]);
    let (_, err) = text(&flow(&other));
    assert!(err.contains("training it first"), "{err}");
    let files = std::fs::read_dir(models.join("learn")).unwrap().count();
    assert_eq!(files, 2);
}

#[test]
fn a_model_for_another_graph_is_refused_with_what_differs() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("m.json");
    let set = format!("learner.model={}", s(&model));
    let o = flow(&["train", "tests/graphs/learn.yaml", "--set", &set]);
    assert!(o.status.success(), "{}", text(&o).1);
    assert!(model.exists());
    let o = flow(&[
        "run",
        "tests/graphs/learn.yaml",
        "--set",
        &set,
        "--set",
        "learner.level=5",
    ]);
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("was trained for another graph"), "{err}");
    assert!(
        err.contains("`learner.level` was default in training, 5 now"),
        "{err}"
    );
    assert!(err.contains("learner"), "names the node: {err}");
}

#[test]
fn a_missing_model_without_a_train_source_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let o = flow(&[
        "run",
        "tests/graphs/learn-untrainable.yaml",
        "--models",
        s(dir.path()),
    ]);
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("no `train` source to train node `learner`"),
        "{err}"
    );
}

#[test]
fn compare_trains_and_tests_every_variant_per_trial() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("cmp");
    let o = flow(&[
        "compare",
        "tests/graphs/learn.yaml",
        "--variant",
        "plain=learner:test.learn",
        "--variant",
        "level1=learner:,level=1",
        "--trials",
        "2",
        "--out",
        s(&out),
        "--threads",
        "2",
    ]);
    let (stdout, err) = text(&o);
    assert!(o.status.success(), "{err}");
    assert!(
        stdout.contains("plain") && stdout.contains("level1"),
        "{stdout}"
    );
    let j = summary(&out);
    let vars = &j["compare"]["variants"];
    for v in ["plain", "level1"] {
        let trials = vars[v]["metrics_per_trial"].as_array().unwrap();
        assert_eq!(trials.len(), 2);
        assert_eq!(trials[0]["learner"]["model_frames"], 6);
        assert_ne!(
            trials[0]["learner"]["model_seed"], trials[1]["learner"]["model_seed"],
            "each trial reseeds training"
        );
        assert_eq!(vars[v]["train_s"]["trials"].as_array().unwrap().len(), 2);
        assert!(out.join(v).join("trial1/results/summary.json").exists());
    }
    // Same trial, different variants: the same training seed.
    assert_eq!(
        vars["plain"]["metrics_per_trial"][1]["learner"]["model_seed"],
        vars["level1"]["metrics_per_trial"][1]["learner"]["model_seed"]
    );
}

#[test]
fn sweep_runs_every_grid_point_on_the_same_frames() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sweep");
    let models = dir.path().join("models");
    let o = flow(&[
        "sweep",
        "tests/graphs/learn.yaml",
        "--grid",
        "learner.level=0,1",
        "--grid",
        "source.points=10,20",
        "--out",
        s(&out),
        "--models",
        s(&models),
    ]);
    let (_, err) = text(&o);
    assert!(o.status.success(), "{err}");
    let j = summary(&out);
    let points = j["sweep"]["points"].as_array().unwrap();
    assert_eq!(points.len(), 4);
    assert_eq!(points[3]["set"]["learner.level"], "1");
    assert_eq!(points[3]["set"]["source.points"], "20");
    assert_eq!(points[0]["frames"], 4);
    assert!(out.join("point003/summary.json").exists());
    // Two learner settings, two models; the source's points do not change a model.
    assert_eq!(std::fs::read_dir(models.join("learn")).unwrap().count(), 2);
    let zipped = flow(&[
        "sweep",
        "tests/graphs/learn.yaml",
        "--grid",
        "learner.level=0,1,2",
        "--grid",
        "source.points=10,20",
        "--zip",
        "--out",
        s(&out),
    ]);
    assert_eq!(zipped.status.code(), Some(2), "unequal zip is refused");
}
