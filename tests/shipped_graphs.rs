//! The shipped graphs run from a clean clone and give results worth reading.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: a failure is the report

use std::path::Path;

mod common;
use common::*;

/// Checks a binpick run's summary and its per-frame files for `frames` (condition, scene).
fn check_binpick(dir: &Path, frames: usize, files: &[(&str, &str)]) {
    let s = summary(dir);
    assert_eq!(s["graph"], "binpick");
    assert_eq!(s["frames"], frames);
    // The floor is found on every frame, horizontal, 42 cm below the camera.
    let floor = &s["frame_metrics"]["floor"];
    assert_eq!(floor["found"]["min"], 1.0);
    assert!(floor["c"]["min"].as_f64().unwrap() > 0.99, "{floor}");
    assert!(
        (floor["d"]["mean"].as_f64().unwrap() + 0.42).abs() < 0.005,
        "{floor}"
    );
    // Every frame has several parts and its result files.
    assert!(
        s["frame_metrics"]["objects"]["clusters"]["min"]
            .as_f64()
            .unwrap()
            >= 3.0,
        "{s}"
    );
    // Every true part is recovered, split, partial, merged or missed, once.
    let seg = &s["metrics"]["segmentation"];
    let parts: u64 = ["recovered", "split", "partial", "merged", "missed"]
        .iter()
        .map(|k| seg[k].as_u64().unwrap())
        .sum();
    assert_eq!(Some(parts), seg["true_objects"].as_u64(), "{seg}");
    for (cond, scene) in files {
        let path = dir.join(cond).join(format!("{scene}.objects.json"));
        let j: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        assert_eq!(
            j["classes"],
            serde_json::json!(["tee", "elbow", "straight", "threaded"])
        );
        let objects = j["objects"].as_array().unwrap();
        assert!(objects.len() >= 3, "{cond}/{scene}");
        // Each part has a box ordered by extent, smaller than the bin, and its descriptors.
        for o in objects {
            let e: Vec<f64> = o["obb"]["extent"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            assert!(
                e[0] >= e[1] && e[1] >= e[2] && e[0] < 0.31,
                "{cond}/{scene}: {e:?}"
            );
        }
        assert!(dir.join(cond).join(format!("{scene}.labeled.pcd")).exists());
    }
}

#[test]
fn binpick_runs_on_the_simulator() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().to_str().unwrap();
    let o = flow_binpick(&[
        "run",
        "graphs/binpick.yaml",
        "--set",
        "source.scenes=3",
        "--set",
        "source.stacking=piled",
        "--out",
        out,
    ]);
    assert!(o.status.success(), "{}", text(&o).1);
    check_binpick(
        d.path(),
        3,
        &[("piled", "scene_0000"), ("piled", "scene_0002")],
    );
}

#[test]
fn binpick_runs_on_the_recorded_sample_scenes() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let sample = root.join("../shared/data/sample");
    if !sample.is_dir() {
        eprintln!("skipped: no shared/ folder beside the repository");
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let input = sample.join("binpick");
    let truth = sample.join("binpick_gt");
    let o = flow_binpick(&[
        "run",
        "graphs/binpick.yaml",
        "--input",
        input.to_str().unwrap(),
        "--truth",
        truth.to_str().unwrap(),
        "--out",
        d.path().to_str().unwrap(),
        "--threads",
        "2",
    ]);
    assert!(o.status.success(), "{}", text(&o).1);
    check_binpick(
        d.path(),
        6,
        &[
            ("arbitrary", "scene_0000"),
            ("piled", "scene_0001"),
            ("separated", "scene_0000"),
        ],
    );
}

#[test]
fn sim_writes_frames_and_truth_that_read_back() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().to_str().unwrap();
    let o = flow(&[
        "sim",
        "binpick",
        "--out",
        out,
        "--frames",
        "2",
        "--seed",
        "5",
        "--set",
        "stacking=separated",
    ]);
    assert!(o.status.success(), "{}", text(&o).1);
    let dir = d.path().join("separated");
    let o = flow(&[
        "info",
        "--json",
        dir.join("scene_0000.pcd").to_str().unwrap(),
        dir.join("scene_0000.gt.pcd").to_str().unwrap(),
    ]);
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        (j[0]["width"].as_u64(), j[0]["height"].as_u64()),
        (Some(224), Some(171))
    );
    assert_eq!(j[0]["valid_points"], j[1]["valid_points"]);
    let names: Vec<&str> = j[1]["fields"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["x", "y", "z", "instance", "class"]);
    let gt: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("scene_0001.gt.json")).unwrap()).unwrap();
    assert_eq!(gt["classes"][0], "tee");
    let n = gt["objects"].as_array().unwrap().len();
    assert!(
        (4..=8).contains(&n),
        "separated scenes hold 4 to 8 parts, got {n}"
    );
    // The written frames run through the graph with their truth, like recorded ones.
    let o = flow(&[
        "run",
        "tests/graphs/engine.yaml",
        "--input",
        dir.to_str().unwrap(),
        "--out",
        out,
    ]);
    assert!(o.status.success(), "{}", text(&o).1);
    assert_eq!(summary(d.path())["metrics"]["count"]["truth_frames"], 2);
    // An unknown simulator is an error naming the ones there are.
    let o = flow(&["sim", "nothing", "--out", out]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).1.contains("sim.binpick"));
}

#[test]
fn lidar_runs_on_the_simulator_with_scores_above_a_floor() {
    let d = tempfile::tempdir().unwrap();
    let models = Path::new(env!("CARGO_TARGET_TMPDIR")).join("models-lidar");
    let o = flow(&[
        "run",
        "graphs/lidar.yaml",
        "--set",
        "source.frames=10",
        "--set",
        "train.frames=40",
        "--models",
        models.to_str().unwrap(),
        "--out",
        d.path().to_str().unwrap(),
    ]);
    let (stdout, err) = text(&o);
    assert!(o.status.success(), "{err}");
    assert!(stdout.contains("tracking (evaluate.tracking)"), "{stdout}");
    assert!(
        stdout.contains("next to the lidar study"),
        "the published figures: {stdout}"
    );
    let s = summary(d.path());
    assert_eq!(s["frames"], 10);
    let m = &s["metrics"];
    // Measured 0.99, 0.65 and 1.15 m on these frames; the floors leave room for change.
    let acc = m["recognition"]["classification_accuracy"]
        .as_f64()
        .unwrap();
    assert!(acc > 0.9, "classification accuracy {acc}");
    let mota = m["tracking"]["mota"].as_f64().unwrap();
    assert!(mota > 0.4, "MOTA {mota}");
    let mpe = m["box_scores"]["centre_error_m"].as_f64().unwrap();
    assert!(mpe < 2.0, "mean position error {mpe} m");
    assert!(d.path().join("seq_000/frame_0000.objects.json").exists());
}

#[test]
fn tof_runs_on_the_simulator_with_scores_above_a_floor() {
    let d = tempfile::tempdir().unwrap();
    let models = Path::new(env!("CARGO_TARGET_TMPDIR")).join("models-tof");
    let o = flow(&[
        "run",
        "graphs/tof.yaml",
        "--set",
        "source.frames=5",
        "--set",
        "train.frames=30",
        "--models",
        models.to_str().unwrap(),
        "--out",
        d.path().to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o).1);
    let s = summary(d.path());
    assert_eq!(s["frames"], 5);
    let m = &s["metrics"];
    // Measured 1.0 and 0.4 on these frames (1.0 and 0.625 on the graph's 20 frames; chance
    // is 0.2).
    let clustering = m["segmentation"]["clustering_accuracy"].as_f64().unwrap();
    assert!(clustering > 0.8, "clustering accuracy {clustering}");
    let acc = m["recognition"]["classification_accuracy"]
        .as_f64()
        .unwrap();
    assert!(acc >= 0.3, "classification accuracy {acc}");
    // The particle filter follows the moving object: measured 0.7–0.9 mm and 0.6–1.2°.
    let rmse = &m["tracking"]["rmse"];
    for axis in ["x_m", "y_m", "z_m"] {
        assert!(rmse[axis].as_f64().unwrap() < 0.005, "{axis}: {rmse}");
    }
    for axis in ["roll_deg", "pitch_deg", "yaw_deg"] {
        assert!(rmse[axis].as_f64().unwrap() < 5.0, "{axis}: {rmse}");
    }
}

/// A shipped graph's text with `(from, to)` replacements, written into `dir` (for small
/// versions of settings a `--set` cannot reach, such as a variant's parameters).
fn shrunk(graph: &str, dir: &Path, edits: &[(&str, &str)]) -> String {
    let mut text = std::fs::read_to_string(graph).unwrap();
    for (from, to) in edits {
        assert!(text.contains(from), "{graph} has no `{from}`");
        text = text.replace(from, to);
    }
    let path = dir.join(Path::new(graph).file_name().unwrap());
    std::fs::write(&path, text).unwrap();
    path.display().to_string()
}

#[test]
fn binpick_pointnet_trains_the_network_and_labels_every_part() {
    let d = tempfile::tempdir().unwrap();
    let o = flow(&[
        "run",
        "graphs/binpick-pointnet.yaml",
        "--set",
        "source.scenes=2",
        "--set",
        "train.scenes=6",
        "--set",
        "classify.epochs=2",
        "--set",
        "classify.width=0.1",
        "--models",
        d.path().join("models").to_str().unwrap(),
        "--out",
        d.path().join("out").to_str().unwrap(),
    ]);
    let (stdout, err) = text(&o);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("training it first"), "{err}");
    assert!(
        stdout.contains("recognition (evaluate.recognition)"),
        "{stdout}"
    );
    let s = summary(&d.path().join("out"));
    let m = &s["metrics"];
    // Two epochs teach little; the run must still label every part it found.
    assert_eq!(m["recognition"]["unlabeled"], 0, "{}", m["recognition"]);
    assert!(m["recognition"]["objects"].as_f64().unwrap() >= 6.0);
    let clustering = m["segmentation"]["clustering_accuracy"].as_f64().unwrap();
    assert!(clustering > 0.4, "clustering accuracy {clustering}");
    assert!(m["classify"]["views"].is_null() || m["classify"].is_object());
}

#[test]
fn compare_binpick_sets_the_forest_against_pointnet_on_the_same_frames() {
    let d = tempfile::tempdir().unwrap();
    let graph = shrunk(
        "graphs/compare-binpick.yaml",
        d.path(),
        &[
            ("n_trees: 100}}\n  ", "n_trees: 20}}\n  "),
            ("width: 0.5, epochs: 40}}", "width: 0.1, epochs: 1}}"),
        ],
    );
    let out = d.path().join("cmp");
    let o = flow(&[
        "compare",
        &graph,
        "--trials",
        "2",
        "--set",
        "source.scenes=2",
        "--set",
        "train.scenes=6",
        "--out",
        out.to_str().unwrap(),
    ]);
    let (stdout, err) = text(&o);
    assert!(o.status.success(), "{err}");
    assert!(
        stdout.contains("forest") && stdout.contains("pointnet"),
        "{stdout}"
    );
    let c = &summary(&out)["compare"];
    for v in ["forest", "pointnet"] {
        let trials = c["variants"][v]["metrics_per_trial"].as_array().unwrap();
        assert_eq!(trials.len(), 2, "{v}");
        // Identical frames and clusters for both variants.
        assert_eq!(
            trials[0]["segmentation"],
            c["variants"]["forest"]["metrics_per_trial"][0]["segmentation"],
            "{v}"
        );
    }
    assert!(!c["mann_whitney"].as_array().unwrap().is_empty());
}

#[test]
fn binpick_clustering_sweeps_table_3_with_region_growing_ahead_on_piled_parts() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("sweep");
    let o = flow(&[
        "sweep",
        "graphs/binpick-clustering.yaml",
        "--set",
        "source.scenes=9",
        "--out",
        out.to_str().unwrap(),
    ]);
    let (stdout, err) = text(&o);
    assert!(o.status.success(), "{err}");
    let head = stdout.lines().next().unwrap_or_default();
    let cols = [
        "EC separated",
        "EC piled",
        "EC arbitrary",
        "DBSCAN separated",
        "DBSCAN piled",
        "DBSCAN arbitrary",
        "RG separated",
        "RG piled",
        "RG arbitrary",
    ];
    let at: Vec<usize> = cols.iter().map(|c| head.find(c).expect(c)).collect();
    assert!(
        at.windows(2).all(|w| w[0] < w[1]),
        "columns in file order: {head}"
    );
    let s = summary(&out);
    let points = s["sweep"]["points"].as_array().unwrap();
    assert_eq!(points.len(), 3, "(8 mm, 40), (10 mm, 50), (12 mm, 60)");
    assert_eq!(points[1]["set"]["dbscan.eps_m"], "0.01");
    assert_eq!(points[1]["set"]["euclidean.min_size"], "50");
    let acc = |p: &serde_json::Value, node: &str, cond: &str| {
        p["scores"][format!("{node}.by_condition.{cond}.clustering_accuracy")]
            .as_f64()
            .unwrap()
    };
    // On 30 scenes: DBSCAN 0.69 vs Euclidean 0.31 on piled parts at (8 mm, 40).
    let (db, ec) = (
        acc(&points[0], "seg_dbscan", "piled"),
        acc(&points[0], "seg_euclidean", "piled"),
    );
    assert!(db > ec && db > 0.4, "piled: DBSCAN {db}, Euclidean {ec}");
    // Region growing splits piled parts where their surfaces meet: 0.82 against DBSCAN's
    // 0.56 on these 9 scenes (0.81 against 0.64 on 30).
    let rg = acc(&points[0], "seg_growing", "piled");
    assert!(rg > db + 0.1, "piled: region growing {rg}, DBSCAN {db}");
    assert!(acc(&points[0], "seg_euclidean", "separated") > 0.6);
}

#[test]
fn primitives_mlp_recognises_partial_views_of_ycb_sizes() {
    // The whole graph: 591 training shapes, 560 test views, about a second.
    let d = tempfile::tempdir().unwrap();
    let o = flow(&[
        "run",
        "graphs/primitives.yaml",
        "--models",
        d.path().join("models").to_str().unwrap(),
        "--out",
        d.path().join("out").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o).1);
    let s = summary(&d.path().join("out"));
    assert_eq!(s["frames"], 560);
    // Issue 7's target: ≥ 85 % (the study: 82.8 % on real scans). Measured 0.959.
    let acc = s["metrics"]["recognition"]["classification_accuracy"]
        .as_f64()
        .unwrap();
    assert!(acc >= 0.85, "accuracy {acc}");
}

#[test]
fn binpick_with_the_true_segmentation_scores_the_classifier_alone() {
    // `cluster.truth` in place of region growing: the segmentation scores perfect, so the
    // recognition scores are the forest's own.
    let d = tempfile::tempdir().unwrap();
    let graph = shrunk(
        "graphs/binpick.yaml",
        d.path(),
        &[(
            "plugin: cluster.region_growing, in: floor.rest, params: {radius_m: 0.008, \
             smoothness_deg: 15, curvature_threshold: 1.0, normals_k: 20, min_size: 60, \
             small_regions: isolated}}",
            "plugin: cluster.truth, in: floor.rest}",
        )],
    );
    let out = d.path().join("out");
    let o = flow(&[
        "run",
        &graph,
        "--set",
        "source.scenes=3",
        "--set",
        "train.scenes=6",
        "--set",
        "classify.n_trees=20",
        "--models",
        d.path().join("models").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o).1);
    let m = &summary(&out)["metrics"];
    let seg = &m["segmentation"];
    for k in ["clustering_accuracy", "ari", "precision", "recall"] {
        let v = seg[k].as_f64().unwrap();
        assert!(v > 0.999, "{k} {v}: {seg}");
    }
    let r = &m["recognition"];
    assert_eq!(r["missed"], 0, "{r}");
    assert_eq!(r["false_positives"].as_f64(), Some(0.0), "{r}");
}

#[test]
fn primitives_pointnet_trains_on_aligned_views_and_labels_every_shape() {
    // A small network for two epochs on 60 shapes: the graph's wiring, not its accuracy
    // (that is `tests/accuracy.rs`, release only).
    let d = tempfile::tempdir().unwrap();
    let o = flow(&[
        "run",
        "graphs/primitives-pointnet.yaml",
        "--set",
        "train.frames=60",
        "--set",
        "source.frames=30",
        "--set",
        "classify.epochs=2",
        "--set",
        "classify.width=0.1",
        "--models",
        d.path().join("models").to_str().unwrap(),
        "--out",
        d.path().join("out").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o).1);
    let s = summary(&d.path().join("out"));
    assert_eq!(s["frames"], 30);
    let r = &s["metrics"]["recognition"];
    assert_eq!(r["unlabeled"], 0, "{r}");
    assert_eq!(r["objects"].as_f64(), Some(30.0), "{r}");
}

#[test]
fn compare_primitives_runs_mlp_rbf_and_pointnet_with_mann_whitney_tests() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("cmp");
    let o = flow(&[
        "compare",
        "graphs/compare-primitives.yaml",
        "--trials",
        "2",
        "--set",
        "train.frames=60",
        "--set",
        "source.frames=60",
        "--set",
        "classify.epochs=2",
        "--out",
        out.to_str().unwrap(),
    ]);
    let (stdout, err) = text(&o);
    assert!(o.status.success(), "{err}");
    assert!(stdout.contains("Mann–Whitney"), "{stdout}");
    let c = &summary(&out)["compare"];
    for v in ["mlp", "rbf", "pointnet"] {
        let trials = c["variants"][v]["metrics_per_trial"].as_array().unwrap();
        assert_eq!(trials.len(), 2, "{v}");
        assert_eq!(trials[0]["recognition"]["frames"], 60, "{v}");
    }
    // Three pairs, each with at least the accuracy tested.
    assert!(c["mann_whitney"].as_array().unwrap().len() >= 3);
}
