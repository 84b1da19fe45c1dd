//! End-to-end tests of reading frames, ground truth and the file tools.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: a failure is the report

use std::path::{Path, PathBuf};
use std::process::Command;

mod common;
use common::*;

fn shared() -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared");
    if p.join("data").is_dir() {
        Some(p)
    } else {
        eprintln!("skipped: no shared/ folder beside the repository");
        None
    }
}

#[test]
fn a_folder_of_sequences_reads_in_name_order_with_ground_truth() {
    if shared().is_none() {
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let o = flow(&[
        "run",
        "tests/graphs/read-count.yaml",
        "--out",
        d.path().to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let c = &summary(d.path())["metrics"]["count"];
    assert_eq!(c["frames"], 6);
    assert_eq!(c["points"], 6 * 224 * 171);
    // arbitrary, piled, separated: two resets between three sequences.
    assert_eq!(c["resets"], 2);
    assert_eq!(
        c["truth_frames"], 6,
        "per-point truth found for every frame"
    );
    assert!(c["truth_objects"].as_u64().unwrap() >= 6 * 4);
}

#[test]
fn input_and_truth_flags_replace_the_source() {
    let Some(shared) = shared() else { return };
    let sample = shared.join("data/sample");
    let d = tempfile::tempdir().unwrap();
    let input = sample.join("binpick/piled");
    let truth = sample.join("binpick_gt/piled");
    let dump = d.path().join("dump");
    let o = flow(&[
        "run",
        "tests/graphs/engine.yaml",
        "--input",
        input.to_str().unwrap(),
        "--truth",
        truth.to_str().unwrap(),
        "--dump",
        "pass.cloud",
        dump.to_str().unwrap(),
        "--out",
        d.path().to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let c = &summary(d.path())["metrics"]["count"];
    assert_eq!(c["frames"], 2);
    assert_eq!(c["truth_frames"], 2);
    assert_eq!(c["order"], serde_json::json!(["scene_0000", "scene_0001"]));
    // The dumped clouds are readable and organized like the input.
    let o = flow(&[
        "info",
        "--json",
        dump.join("scene_0000.pcd").to_str().unwrap(),
    ]);
    let info: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        (info[0]["width"].as_u64(), info[0]["height"].as_u64()),
        (Some(224), Some(171))
    );
}

#[test]
fn a_missing_input_is_a_setup_error() {
    let o = flow(&[
        "run",
        "tests/graphs/engine.yaml",
        "--input",
        "/nonexistent/frames",
    ]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains(
            "node `source` (io.read): cannot open the source: cannot read /nonexistent/frames"
        ),
        "{err}"
    );
}

#[test]
fn a_corrupt_frame_names_the_file_and_exits_1() {
    let d = tempfile::tempdir().unwrap();
    std::fs::write(d.path().join("a.pcd"), "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n1 2 3\n").unwrap();
    let o = flow(&[
        "run",
        "tests/graphs/engine.yaml",
        "--input",
        d.path().to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("source `io.read` failed on frame `a`"),
        "{err}"
    );
    assert!(err.contains("a.pcd"), "{err}");
}

#[test]
fn info_describes_real_pcl_files() {
    let Some(shared) = shared() else { return };
    let f = shared.join("data/pcl-scans/table_scene_mug_stereo_textured.pcd");
    let o = flow(&["info", "--json", f.to_str().unwrap()]);
    assert!(o.status.success());
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j[0]["format"], "PCD (binary_compressed)");
    assert_eq!(j[0]["points"], 640 * 480);
    assert_eq!(j[0]["valid_points"], 209_280);
    assert_eq!(j[0]["organized"], true);
    let names: Vec<&str> = j[0]["fields"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["x", "y", "z", "rgba"]);
    let o = flow(&["info", f.to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("640 × 480 (organized)"));
}

#[test]
fn convert_round_trips_between_formats() {
    let Some(shared) = shared() else { return };
    let src = shared.join("data/pcl-scans/bun0.pcd");
    let d = tempfile::tempdir().unwrap();
    let ply = d.path().join("bun.ply");
    let xyz = d.path().join("bun.xyz");
    let back = d.path().join("bun.pcd");
    for (a, b, extra) in [
        (&src, &ply, None),
        (&ply, &xyz, None),
        (&xyz, &back, Some("binary_compressed")),
    ] {
        let mut args = vec!["convert", a.to_str().unwrap(), b.to_str().unwrap()];
        if let Some(e) = extra {
            args.extend(["--data", e]);
        }
        let o = flow(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let o = flow(&[
        "info",
        "--json",
        src.to_str().unwrap(),
        back.to_str().unwrap(),
    ]);
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j[0]["points"], 397);
    assert_eq!(j[1]["points"], 397);
    assert_eq!(j[0]["bounds"], j[1]["bounds"]);
    assert_eq!(j[1]["format"], "PCD (binary_compressed)");
    let o = flow(&[
        "convert",
        src.to_str().unwrap(),
        d.path().join("x.unknown").to_str().unwrap(),
    ]);
    assert_ne!(o.status.code(), Some(0));
}

#[test]
fn results_are_written_per_frame_mirroring_sequences() {
    let d = tempfile::tempdir().unwrap();
    let o = flow(&[
        "run",
        "tests/graphs/results.yaml",
        "--out",
        d.path().to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(
        &std::fs::read(d.path().join("seq_00/frame_000001.objects.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(j["frame"], "frame_000001");
    assert_eq!(j["classes"], serde_json::json!(["a", "b"]));
    let objs = j["objects"].as_array().unwrap();
    assert_eq!(objs.len(), 3);
    assert_eq!(
        (objs[0]["id"].as_u64(), objs[2]["points"].as_u64()),
        (Some(0), Some(5))
    );
    assert!(objs[0].get("label").is_none(), "no classifier, no label");
    assert!(j["timings_ms"]["split"].is_number());
    assert!(d.path().join("seq_01/frame_000002.labeled.pcd").exists());
    let o = flow(&[
        "info",
        "--json",
        d.path()
            .join("seq_01/frame_000002.labeled.pcd")
            .to_str()
            .unwrap(),
    ]);
    let info: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let names: Vec<&str> = info[0]["fields"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["name"].as_str().unwrap())
        .collect();
    assert!(names.contains(&"cluster"), "{names:?}");
    assert_eq!(summary(d.path())["frames"], 3);
    // No temp file is left behind.
    let leftovers = std::fs::read_dir(d.path().join("seq_00"))
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .ends_with(".tmp")
        });
    assert_eq!(leftovers.count(), 0);
}

#[test]
fn results_without_out_go_to_the_writer_dir_with_a_summary() {
    let d = tempfile::tempdir().unwrap();
    let graph = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/graphs/results.yaml");
    let o = Command::new(env!("CARGO_BIN_EXE_flow"))
        .args(["run", graph.to_str().unwrap()])
        .current_dir(d.path())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        d.path()
            .join("out/results/seq_00/frame_000000.objects.json")
            .exists()
    );
    assert_eq!(summary(&d.path().join("out/results"))["graph"], "results");
}
