//! Reliability end to end: identical results for any thread count and run, nothing half
//! written when a run is killed, `--resume` finishing the rest, flat memory on long runs.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: a failure is the report

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{flow, result_files, summary, text};

/// A small binpick run: `scenes` scenes, results without timings.
fn binpick(
    out: &Path,
    models: &Path,
    threads: &str,
    scenes: usize,
    extra: &[&str],
) -> std::process::Output {
    let scenes = format!("source.scenes={scenes}");
    let mut args = vec![
        "run",
        "graphs/binpick.yaml",
        "--set",
        &scenes,
        "--set",
        "out.timings=false",
        "--set",
        "train.scenes=12",
        "--threads",
        threads,
        "--out",
        out.to_str().unwrap(),
        "--models",
        models.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    flow(&args)
}

#[test]
fn results_are_byte_identical_for_any_thread_count_and_run() {
    let dir = tempfile::tempdir().unwrap();
    let models = dir.path().join("models");
    let mut runs = Vec::new();
    for (k, threads) in ["1", "2", "2"].iter().enumerate() {
        let out = dir.path().join(format!("run{k}"));
        let o = binpick(&out, &models, threads, 4, &[]);
        assert!(o.status.success(), "{}", text(&o).1);
        runs.push((result_files(&out), summary(&out)));
    }
    assert!(
        runs[0].0.len() >= 8,
        "4 frames × 2 files: {:?}",
        runs[0].0.keys()
    );
    for (files, s) in &runs[1..] {
        assert_eq!(
            files.keys().collect::<Vec<_>>(),
            runs[0].0.keys().collect::<Vec<_>>()
        );
        for (name, bytes) in files {
            assert!(bytes == &runs[0].0[name], "{name} differs");
        }
        assert_eq!(s["metrics"], runs[0].1["metrics"]);
        assert_eq!(s["frame_metrics"], runs[0].1["frame_metrics"]);
    }
}

#[test]
fn a_killed_run_leaves_only_complete_files_and_resume_finishes_it() {
    let dir = tempfile::tempdir().unwrap();
    let models = dir.path().join("models");
    let out = dir.path().join("out");
    // Train first, so the killed run spends its time on frames.
    let o = binpick(&dir.path().join("warm"), &models, "1", 1, &[]);
    assert!(o.status.success(), "{}", text(&o).1);
    let mut child = Command::new(env!("CARGO_BIN_EXE_flow"))
        .args([
            "run",
            "graphs/binpick.yaml",
            "--set",
            "source.scenes=16",
            "--set",
            "out.timings=false",
            "--set",
            "train.scenes=12",
            "--threads",
            "1",
            "--out",
            out.to_str().unwrap(),
            "--models",
            models.to_str().unwrap(),
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while result_files(&out)
        .keys()
        .filter(|k| k.ends_with(".objects.json"))
        .count()
        < 3
    {
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "no results appear"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let left = result_files(&out);
    let done = left.keys().filter(|k| k.ends_with(".objects.json")).count();
    assert!(done < 16, "killed before the end ({done} frames)");
    for (name, bytes) in &left {
        let base = name.rsplit('/').next().unwrap();
        if base.starts_with('.') && base.ends_with(".tmp") {
            continue; // a temp file: never a result, removed by the next run
        }
        if name.ends_with(".json") {
            serde_json::from_slice::<serde_json::Value>(bytes)
                .unwrap_or_else(|e| panic!("{name} is not whole JSON: {e}"));
        } else if name.ends_with(".pcd") {
            let o = flow(&["info", out.join(name).to_str().unwrap()]);
            assert!(o.status.success(), "{name}: {}", text(&o).1);
        } else {
            panic!("unexpected file {name}");
        }
    }
    // --resume runs only the frames without results, and the folder ends complete.
    let o = Command::new(env!("CARGO_BIN_EXE_flow"))
        .args([
            "run",
            "graphs/binpick.yaml",
            "--set",
            "source.scenes=16",
            "--set",
            "out.timings=false",
            "--set",
            "train.scenes=12",
            "--threads",
            "2",
            "--out",
            out.to_str().unwrap(),
            "--models",
            models.to_str().unwrap(),
            "--resume",
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    let (stdout, err) = text(&o);
    assert!(o.status.success(), "{err}");
    assert!(
        stdout.contains("skipped: their results were already written"),
        "{stdout}"
    );
    let s = summary(&out);
    let resumed = s["resumed"].as_u64().unwrap() as usize;
    assert!(
        resumed >= done.saturating_sub(1) && resumed <= done + 1,
        "{resumed} vs {done}"
    );
    assert_eq!(s["frames"].as_u64().unwrap() as usize + resumed, 16);
    let after = result_files(&out);
    assert!(
        !after.keys().any(|k| k.ends_with(".tmp")),
        "stale temp files removed"
    );
    // The same bytes as a run that was never interrupted.
    let clean = dir.path().join("clean");
    let o = binpick(&clean, &models, "2", 16, &[]);
    assert!(o.status.success(), "{}", text(&o).1);
    let clean = result_files(&clean);
    assert_eq!(after.len(), clean.len());
    for (name, bytes) in &clean {
        assert!(
            after.get(name) == Some(bytes),
            "{name} differs after resume"
        );
    }
}

#[test]
fn memory_stays_flat_over_two_thousand_frames() {
    let dir = tempfile::tempdir().unwrap();
    let o = flow(&[
        "run",
        "tests/graphs/soak.yaml",
        "--out",
        dir.path().to_str().unwrap(),
        "--threads",
        "2",
    ]);
    assert!(o.status.success(), "{}", text(&o).1);
    let s = summary(dir.path());
    assert_eq!(s["frames"], 2000);
    let samples: Vec<(u64, f64)> = s["memory"]["rss_mib"]
        .as_array()
        .expect("memory sampled (Linux)")
        .iter()
        .map(|p| (p[0].as_u64().unwrap(), p[1].as_f64().unwrap()))
        .collect();
    assert!(samples.len() >= 20, "every 100 frames: {samples:?}");
    // After warm-up (the first 500 frames), resident memory grows less than 5 %.
    let warm = samples.iter().find(|(f, _)| *f >= 500).unwrap().1;
    let last = samples.last().unwrap().1;
    let peak = samples
        .iter()
        .filter(|(f, _)| *f >= 500)
        .map(|s| s.1)
        .fold(0.0, f64::max);
    println!("rss after warm-up {warm:.1} MiB, last {last:.1} MiB, peak {peak:.1} MiB");
    assert!(
        peak <= warm * 1.05,
        "grew from {warm} to {peak} MiB: {samples:?}"
    );
}

#[test]
fn lidar_results_are_byte_identical_for_any_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let models = dir.path().join("models");
    let mut runs = Vec::new();
    for threads in ["1", "2"] {
        let out = dir.path().join(format!("t{threads}"));
        let o = flow(&[
            "run",
            "graphs/lidar.yaml",
            "--set",
            "source.frames=6",
            "--set",
            "train.frames=20",
            "--set",
            "out.timings=false",
            "--threads",
            threads,
            "--models",
            models.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", text(&o).1);
        runs.push((result_files(&out), summary(&out)));
    }
    assert_eq!(runs[0].0.len(), 12, "6 frames × 2 files");
    for (name, bytes) in &runs[1].0 {
        assert!(bytes == &runs[0].0[name], "{name} differs");
    }
    assert_eq!(runs[1].1["metrics"], runs[0].1["metrics"]);
}
