//! The bad-input corpus under `tests/bad/` (see its README.md), end to end through the
//! `flow` binary: every malformed graph gives a clear error naming the file (and the node
//! and field where it has them) and a non-zero exit; every bad cloud through
//! `graphs/binpick.yaml` gives a clear error naming the file, or its documented result.
//! Never a panic, never a hang.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: a failure is the report

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::*;

/// `flow ARGS` from the repository root, killed (and reported) after `limit`.
fn flow_within(args: &[String], limit: Duration) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_flow"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > limit {
            child.kill().unwrap();
            panic!("`flow {}` ran past {limit:?}", args.join(" "));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    child.wait_with_output().unwrap()
}

/// What a bad graph file says about itself in its leading comments (`#`, or `//` in RON):
/// `command: C` (`check` unless given), `exit: N` (2), `errors: N` (1: the number of
/// `error: ` lines) and one or more `expect: TEXT` (in stderr; `{file}` is the file's path).
#[derive(Debug)]
struct Expect {
    command: String,
    exit: i32,
    errors: usize,
    fragments: Vec<String>,
}

fn expectations(text: &str, file: &str) -> Expect {
    let mut e = Expect {
        command: "check".into(),
        exit: 2,
        errors: 1,
        fragments: Vec::new(),
    };
    for line in text.lines() {
        let Some(c) = line.strip_prefix("# ").or_else(|| line.strip_prefix("// ")) else {
            break;
        };
        if let Some(v) = c.strip_prefix("command: ") {
            e.command = v.trim().into();
        } else if let Some(v) = c.strip_prefix("exit: ") {
            e.exit = v.trim().parse().unwrap();
        } else if let Some(v) = c.strip_prefix("errors: ") {
            e.errors = v.trim().parse().unwrap();
        } else if let Some(v) = c.strip_prefix("expect: ") {
            e.fragments.push(v.trim_end().replace("{file}", file));
        }
    }
    e
}

#[test]
fn every_bad_graph_gives_a_clear_error_naming_file_node_and_field() {
    let tmp = tempfile::tempdir().unwrap();
    let mut names: Vec<String> = std::fs::read_dir("tests/bad/graphs")
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n != "README.md")
        .collect();
    names.sort();
    assert!(names.len() >= 40, "{names:?}");
    let mut failures = Vec::new();
    for name in &names {
        let file = format!("tests/bad/graphs/{name}");
        let bytes = std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join(&file)).unwrap();
        let want = expectations(&String::from_utf8_lossy(&bytes), &file);
        assert!(!want.fragments.is_empty(), "{file} has no `# expect:` line");
        let out = tmp.path().join(name);
        let out = out.to_str().unwrap();
        let mut args: Vec<String> = vec![want.command.clone(), file.clone()];
        let more: &[&str] = match want.command.as_str() {
            "check" => &[],
            "run" | "train" | "sweep" => &["--threads", "1", "--out", out, "--models", out],
            "compare" => &["--threads", "1", "--out", out],
            other => panic!("{file}: unknown command `{other}`"),
        };
        args.extend(more.iter().map(|s| s.to_string()));
        let o = flow_within(&args, Duration::from_secs(60));
        let (_, err) = text(&o);
        let mut problems = Vec::new();
        if o.status.code() != Some(want.exit) {
            problems.push(format!("exit {:?}, want {}", o.status.code(), want.exit));
        }
        if err.contains("panicked") {
            problems.push("panicked".into());
        }
        if !err.contains(&file) {
            problems.push("the message does not name the file".into());
        }
        for f in &want.fragments {
            if !err.contains(f) {
                problems.push(format!("no `{f}`"));
            }
        }
        let errors = err.lines().filter(|l| l.starts_with("error: ")).count();
        if errors != want.errors {
            problems.push(format!("{errors} errors, want {}", want.errors));
        }
        if !problems.is_empty() {
            failures.push(format!("{file}: {}\n{err}", problems.join("; ")));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
    println!("{} bad graphs checked", names.len());
}

/// The rows of `tests/bad/clouds/README.md`'s table under `heading`: (file, third cell).
fn table(heading: &str) -> Vec<(String, String)> {
    let readme = std::fs::read_to_string("tests/bad/clouds/README.md").unwrap();
    readme
        .split("\n## ")
        .find(|s| s.starts_with(heading))
        .unwrap_or_else(|| panic!("README.md has no `## {heading}`"))
        .lines()
        .filter(|l| l.starts_with("| ") && !l.starts_with("| file"))
        .filter_map(|l| {
            let cells: Vec<&str> = l.split(" | ").collect();
            let file = cells.first()?.trim_start_matches("| ").to_string();
            let cell = cells.get(2)?.trim_end_matches(" |").trim();
            Some((file, cell.trim_matches('`').trim().to_string()))
        })
        .collect()
}

#[test]
fn every_bad_cloud_gives_a_clear_error_or_its_documented_result() {
    let tmp = tempfile::tempdir().unwrap();
    let malformed = table("Malformed files");
    let degenerate = table("Degenerate clouds");
    let on_disk = std::fs::read_dir("tests/bad/clouds").unwrap().count() - 1; // README.md
    assert_eq!(
        malformed.len() + degenerate.len(),
        on_disk,
        "every file is documented"
    );
    let run = |file: &str| {
        let out = tmp.path().join(file);
        let mut args: Vec<String> = [
            "run",
            "graphs/binpick.yaml",
            "--input",
            &format!("tests/bad/clouds/{file}"),
            "--out",
            out.to_str().unwrap(),
            "--threads",
            "1",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        args.extend(small_training());
        let o = flow_within(&args, Duration::from_secs(300));
        let err = text(&o).1;
        assert!(!err.contains("panicked"), "{file} panicked: {err}");
        (o, err, out)
    };
    for (file, want) in &malformed {
        // The source fails on the frame: exit 1, naming the source, the frame and the file.
        let (o, err, _) = run(file);
        assert_eq!(o.status.code(), Some(1), "{file}: {err}");
        assert!(
            err.contains("source `io.read` failed on frame"),
            "{file}: {err}"
        );
        assert!(
            err.contains(file.as_str()) && err.contains(want.as_str()),
            "{file}: want `{want}` and the file's name in: {err}"
        );
    }
    for (file, want) in &degenerate {
        let (o, err, out) = run(file);
        let stem = file.trim_end_matches(".pcd");
        if want == "objects" && o.status.code() == Some(1) {
            // A clear error: the node and the frame's file.
            assert!(
                err.contains("node `") && err.contains(file.as_str()),
                "{file}: {err}"
            );
            continue;
        }
        assert!(o.status.success(), "{file}: {err}");
        let j: serde_json::Value = serde_json::from_slice(
            &std::fs::read(out.join(format!("{stem}.objects.json"))).unwrap(),
        )
        .unwrap();
        let objects = j["objects"].as_array().unwrap();
        match want.as_str() {
            "empty" => assert!(objects.is_empty(), "{file}: {j}"),
            "objects" => {
                for ob in objects {
                    let c = ob["centroid"].as_array().unwrap();
                    assert!(
                        c.iter().all(|v| v.as_f64().is_some_and(f64::is_finite)),
                        "{file}: {ob}"
                    );
                }
            }
            other => panic!("{file}: unknown result `{other}` in README.md"),
        }
    }
}
