//! The example crate's plugin runs through the `flow` CLI.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: a failure is the report

use std::process::Command;

fn example(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_flow-plugin-example"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("the example binary runs")
}

#[test]
fn the_example_plugin_runs_in_a_graph() {
    let dir = tempfile::tempdir().unwrap();
    let o = example(&["run", "graph.yaml", "--out", dir.path().to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["metrics"]["count"]["frames"], 4);
    assert_eq!(s["timings"]["scale"]["count"], 4);

    // The same graph with factor 1 gives other coordinates, so the plugin really ran.
    let o2 = example(&[
        "run",
        "graph.yaml",
        "--set",
        "scale.factor=1.0",
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    assert!(o2.status.success());
    let s2: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("summary.json")).unwrap()).unwrap();
    assert_ne!(
        s["metrics"]["count"]["checksum"],
        s2["metrics"]["count"]["checksum"]
    );
}

#[test]
fn the_example_plugin_is_listed_and_checked() {
    let o = example(&["plugins", "example.scale", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v[0]["params"][0]["name"], "factor");
    let o = example(&["check", "graph.yaml", "--set", "scale.factor=-1"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("below the minimum 0"));
}
