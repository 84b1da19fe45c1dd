//! End-to-end tests of the `flow` binary: checking, running, listing, drawing.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: a failure is the report

use std::path::Path;

mod common;
use common::*;

#[test]
fn check_reports_every_mistake_with_position_node_and_field() {
    let o = flow(&["check", "tests/bad/graphs/many-mistakes.yaml"]);
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    let f = "tests/bad/graphs/many-mistakes.yaml";
    for expected in [
        format!("{f}:10:21: node `a`: field `plugin`: unknown plugin `test.pas`"),
        "did you mean `test.pass`?".to_string(),
        format!("{f}:11:43: node `b` (test.jitter): field `amount`: unknown parameter `amount`"),
        "did you mean `amount_m`?".to_string(),
        format!(
            "{f}:11:42: node `b` (test.jitter): field `amount_m`: missing parameter `amount_m`"
        ),
        format!("{f}:12:53: node `c` (test.jitter): field `amount_m`: 5 is above the maximum 1 m"),
        "allowed: number in [0, 1] m".to_string(),
        format!(
            "{f}:13:37: node `d` (test.split): field `in`: input `cloud` names unknown node `nowhere`"
        ),
        format!(
            "{f}:14:36: node `e` (test.pass): field `in`: type mismatch on edge `d.objects` → `e.cloud`: the output is Objects but the input takes Cloud"
        ),
        format!("{f}:15:10: node `d` (test.count): field `id`: duplicate node id `d`"),
        "7 errors found".to_string(),
    ] {
        assert!(err.contains(&expected), "missing `{expected}` in:\n{err}");
    }
    // The offending line is shown with a caret under the column.
    assert!(
        err.contains("12 |   - {id: c, plugin: test.jitter, params: {amount_m: 5}}"),
        "{err}"
    );
}

#[test]
fn check_reports_wiring_mistakes() {
    let o = flow(&["check", "tests/bad/graphs/wiring-mistakes.yaml"]);
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains(
            ":11:36: node `a` (test.pass): field `in`: node `split` has no output `nothing`"
        ),
        "{err}"
    );
    assert!(
        err.contains("its outputs are: `objects` (Objects), `rest` (Cloud)"),
        "{err}"
    );
    assert!(err.contains(":12:5: node `join` (test.join): field `in`: required input `objects` (Objects) is not connected"), "{err}");
    assert!(
        err.contains("the graph has a cycle through node `"),
        "{err}"
    );
}

#[test]
fn syntax_errors_show_the_line_with_a_caret() {
    let dir = tempfile::tempdir().unwrap();
    let bad_yaml = dir.path().join("bad.yaml");
    std::fs::write(
        &bad_yaml,
        "name: g\nsource: {plugin: test.frames\nnodes: []\n",
    )
    .unwrap();
    let o = flow(&["check", bad_yaml.to_str().unwrap()]);
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(2));
    assert!(err.contains("YAML syntax error"), "{err}");
    assert!(err.contains(" | ") && err.contains('^'), "{err}");

    let bad_ron = dir.path().join("bad.ron");
    std::fs::write(&bad_ron, "(\n  name: \"g\",\n  nodes: [ (id: ) ],\n)\n").unwrap();
    let o = flow(&["check", bad_ron.to_str().unwrap()]);
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(2));
    assert!(err.contains("bad.ron:3:"), "{err}");
    assert!(err.contains("RON syntax error"), "{err}");
}

#[test]
fn ron_graphs_check_and_run() {
    let o = flow(&["run", "tests/graphs/engine.ron", "--threads", "1"]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    assert!(out.contains("\"frames\":5"), "{out}");
}

fn run_summary(threads: &str, extra: &[&str]) -> serde_json::Value {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let mut args = vec![
        "run",
        "tests/graphs/engine.yaml",
        "--threads",
        threads,
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let o = flow(&args);
    assert!(o.status.success(), "{}", text(&o).1);
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    s
}

#[test]
fn one_and_two_threads_give_identical_results() {
    let one = run_summary("1", &[]);
    let two = run_summary("2", &[]);
    assert_eq!(one["metrics"], two["metrics"]);
    assert_eq!(
        (one["threads"].as_u64(), two["threads"].as_u64()),
        (Some(1), Some(2))
    );
    let count = &one["metrics"]["count"];
    assert_eq!(count["frames"], 10);
    // Frames reach the stateful counter in order, and it is reset at each new sequence.
    assert_eq!(count["order"][9], "frame_000009");
    assert_eq!(count["resets"], 2);
    // Every node is timed, the source too.
    for node in ["source", "jitter", "pass", "split", "join", "count"] {
        assert_eq!(one["timings"][node]["count"], 10, "{node}");
        assert!(one["timings"][node]["p95_ms"].is_number());
    }
    // Per-frame numbers a node notes are summarised per node.
    let noted = &one["frame_metrics"]["split"]["objects"];
    assert_eq!(
        (noted["count"].as_u64(), noted["mean"].as_f64()),
        (Some(10), Some(8.0))
    );
    assert_eq!(one["frame_metrics"], two["frame_metrics"]);
    assert_eq!(one["graph"], "engine");
    assert_eq!(one["seed"], 7);
    assert_eq!(one["frames"], 10);
}

#[test]
fn set_overrides_parameters_and_changes_results() {
    let base = run_summary("2", &[]);
    let moved = run_summary("2", &["--set", "jitter.amount_m=0.02"]);
    assert_ne!(
        base["metrics"]["count"]["checksum"],
        moved["metrics"]["count"]["checksum"]
    );
    let more = run_summary("2", &["--set", "source.frames=3"]);
    assert_eq!(more["frames"], 3);
}

#[test]
fn bad_overrides_are_reported_like_file_mistakes() {
    let o = flow(&[
        "check",
        "tests/graphs/engine.yaml",
        "--set",
        "jitter.amount_m=2",
        "--set",
        "jiter.amount_m=0.1",
    ]);
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains(
            "<command line>:1:7: field `amount_m`: `--set jiter.amount_m=0.1`: no node `jiter`"
        ),
        "{err}"
    );
    assert!(err.contains("did you mean `jitter`?"), "{err}");
    let o = flow(&[
        "check",
        "tests/graphs/engine.yaml",
        "--set",
        "jitter.amount_m=2",
    ]);
    let (_, err) = text(&o);
    assert!(err.contains("<command line>:1:7: node `jitter` (test.jitter): field `amount_m`: 2 is above the maximum 1 m"), "{err}");
}

#[test]
fn a_failing_node_names_itself_and_the_frame_and_exits_1() {
    let o = flow(&["run", "tests/graphs/fails.yaml", "--threads", "2"]);
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains(
            "node `boom` (test.fail) failed on frame `frame_000003`: asked to fail on frame 3"
        ),
        "{err}"
    );
}

#[test]
fn skip_frame_drops_the_failed_frame_and_lists_it() {
    let dir = tempfile::tempdir().unwrap();
    let o = flow(&[
        "run",
        "tests/graphs/skips.yaml",
        "--threads",
        "2",
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    assert!(out.contains("1 frame skipped"), "{out}");
    let s = summary(dir.path());
    assert_eq!(
        s["metrics"]["count"]["frames"], 5,
        "the rest of the graph skips it"
    );
    assert_eq!(s["skipped"][0]["frame"], "frame_000003");
    assert_eq!(s["skipped"][0]["node"], "boom");
    assert!(
        s["skipped"][0]["error"]
            .as_str()
            .unwrap()
            .contains("asked to fail on frame 3")
    );
    let bad = "flow: 1\nname: x\nsource: {plugin: test.frames}\nnodes:\n  - {id: a, plugin: test.pass, on_error: ignore}\n";
    let path = dir.path().join("bad.yaml");
    std::fs::write(&path, bad).unwrap();
    let o = flow(&["check", path.to_str().unwrap()]);
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        err.contains("`on_error` must be `fail` or `skip_frame`"),
        "{err}"
    );
    assert!(err.contains("bad.yaml:5:"), "{err}");
}

#[test]
fn plugins_json_lists_ports_and_full_parameter_schemas() {
    let o = flow(&["plugins", "--json"]);
    assert!(o.status.success());
    let list: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let list = list.as_array().unwrap();
    let jitter = list.iter().find(|p| p["name"] == "test.jitter").unwrap();
    assert_eq!(jitter["kind"], "node");
    assert_eq!(jitter["inputs"][0]["name"], "cloud");
    assert_eq!(jitter["inputs"][0]["type"], "Cloud");
    assert_eq!(jitter["inputs"][0]["default"], true);
    let p = &jitter["params"][0];
    assert_eq!(
        (p["name"].as_str(), p["type"].as_str(), p["unit"].as_str()),
        (Some("amount_m"), Some("number"), Some("m"))
    );
    assert_eq!(
        (
            p["min"].as_f64(),
            p["max"].as_f64(),
            p["required"].as_bool()
        ),
        (Some(0.0), Some(1.0), Some(true))
    );
    assert_eq!(p["doc"], "Largest shift per coordinate.");
    assert_eq!(jitter["schema"]["additionalProperties"], false);
    let frames = list.iter().find(|p| p["name"] == "test.frames").unwrap();
    assert_eq!(frames["kind"], "source");
    assert_eq!(frames["params"][0]["default"], 4);
    // Every plugin has a doc and a schema.
    for p in list {
        assert!(!p["doc"].as_str().unwrap().is_empty(), "{}", p["name"]);
        assert!(p["schema"].is_object(), "{}", p["name"]);
    }
}

#[test]
fn plugins_text_and_unknown_name() {
    let o = flow(&["plugins", "test.split"]);
    let (out, _) = text(&o);
    assert!(
        out.contains("param chunk: integer [default 10, ≥ 1]"),
        "{out}"
    );
    let o = flow(&["plugins", "test.splt"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).1.contains("did you mean `test.split`?"));
}

#[test]
fn graph_prints_dot_and_mermaid() {
    let o = flow(&["graph", "tests/graphs/engine.yaml", "--dot"]);
    let (out, _) = text(&o);
    assert!(out.starts_with("digraph \"engine\""), "{out}");
    assert!(
        out.contains("\"split\" -> \"join\" [label=\"objects→objects\"]"),
        "{out}"
    );
    let o = flow(&["graph", "tests/graphs/engine.yaml", "--mermaid"]);
    let (out, _) = text(&o);
    assert!(out.starts_with("flowchart TD"), "{out}");
    assert!(out.contains("source -->|cloud→cloud| jitter"), "{out}");
}

#[test]
fn check_accepts_a_good_graph() {
    let o = flow(&["check", "tests/graphs/engine.yaml"]);
    assert!(o.status.success(), "{}", text(&o).1);
    assert!(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/graphs/engine.yaml")
            .exists()
    );
}

#[test]
fn the_plugin_reference_is_current() {
    let o = flow(&["plugins", "--markdown"]);
    assert!(o.status.success());
    let want = String::from_utf8(o.stdout).unwrap();
    let have = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/plugins.md"))
        .unwrap_or_default();
    assert!(
        have == want,
        "docs/plugins.md is stale: run `cargo run -- plugins --markdown > docs/plugins.md`"
    );
}

#[cfg(unix)]
#[test]
fn output_into_a_closed_pipe_ends_quietly() {
    use std::os::unix::process::ExitStatusExt;
    use std::process::{Command, Stdio};
    let mut child = Command::new(env!("CARGO_BIN_EXE_flow"))
        .args(["plugins", "--markdown"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take()); // `flow plugins | head -0`
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(
        o.status.signal(),
        Some(13),
        "ended by SIGPIPE: {:?}",
        o.status
    );
}
