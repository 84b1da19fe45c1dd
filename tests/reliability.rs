//! Reliability end to end: identical results for any thread count and run (every shipped
//! graph), nothing half written when a run is killed, `--resume` finishing the rest, flat
//! memory on long runs.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: a failure is the report

mod common;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{flow, result_files, summary, text};
use serde_json::Value as Json;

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

/// One simulated bin scene's valid points, repeated with a 0.5 mm jitter (deterministic)
/// until the cloud holds about a million points, written to `dir/big.pcd`; one of its
/// points to `one/one.pcd`. Returns the big cloud's `x y z` size in MiB.
fn million_point_frame(dir: &Path) -> f64 {
    use flow_plugins::io::{PcdData, pcd};
    let sim = dir.join("sim");
    let o = flow(
        &["sim", "binpick", "--frames", "1", "--seed", "3", "--out"]
            .into_iter()
            .chain([sim.to_str().unwrap()])
            .collect::<Vec<_>>(),
    );
    assert!(o.status.success(), "{}", text(&o).1);
    let scene = std::fs::read_dir(sim.join("piled"))
        .or_else(|_| std::fs::read_dir(sim.join("separated")))
        .or_else(|_| std::fs::read_dir(sim.join("arbitrary")))
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.to_str().unwrap().ends_with("0.pcd"))
        .unwrap();
    let valid: Vec<[f32; 3]> = pcd::read_pcd(&scene)
        .unwrap()
        .points
        .into_iter()
        .filter(|p| p.iter().all(|c| c.is_finite()))
        .collect();
    let mut state = 0x9e37_79b9_7f4a_7c15_u64;
    let mut jitter = || {
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1);
        ((state >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 1e-3
    };
    let mut points = Vec::with_capacity(1_000_000 + valid.len());
    while points.len() < 1_000_000 {
        points.extend(valid.iter().map(|p| p.map(|c| c + jitter())));
    }
    let n = points.len();
    for (name, cloud) in [
        ("big", flow_core::cloud::PointCloud::from_points(points)),
        (
            "one",
            flow_core::cloud::PointCloud::from_points(valid[..1].to_vec()),
        ),
    ] {
        std::fs::create_dir_all(dir.join(name)).unwrap();
        pcd::write_pcd(
            &dir.join(name).join(format!("{name}.pcd")),
            &cloud,
            PcdData::Binary,
        )
        .unwrap();
    }
    (n * 12) as f64 / (1 << 20) as f64
}

#[test]
fn a_million_point_frame_costs_under_four_times_its_size() {
    let dir = tempfile::tempdir().unwrap();
    let input_mib = million_point_frame(dir.path());
    // Peak resident memory of the whole process, with the same model loaded: the one-point
    // frame's run is the baseline, the difference is what the big frame cost.
    let peak = |name: &str| {
        let out = dir.path().join(format!("out-{name}"));
        let o = common::flow_binpick(&[
            "run",
            "graphs/binpick.yaml",
            "--input",
            dir.path().join(name).to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--threads",
            "2",
        ]);
        assert!(o.status.success(), "{}", text(&o).1);
        let s = summary(&out);
        assert_eq!(s["frames"], 1);
        s["memory"]["peak_rss_mib"]
            .as_f64()
            .expect("memory measured (Linux)")
    };
    let one = peak("one");
    let big = peak("big");
    let ratio = (big - one) / input_mib;
    println!(
        "input {input_mib:.1} MiB; peak {big:.1} MiB against {one:.1} MiB for one point: {ratio:.2}×"
    );
    assert!(ratio < 4.0, "the frame cost {ratio:.2}× its size");
}

/// `summary` without what measures time or the machine (seconds, timings, memory, the
/// thread count), which may differ between identical runs.
fn untimed(mut summary: Json) -> Json {
    fn strip(v: &mut Json) {
        match v {
            Json::Object(m) => {
                for k in [
                    "seconds",
                    "train_s",
                    "inference_ms_per_object",
                    "fit_ms",
                    "timings",
                    "memory",
                    "threads",
                ] {
                    m.remove(k);
                }
                m.values_mut().for_each(strip);
            }
            Json::Array(a) => a.iter_mut().for_each(strip),
            _ => {}
        }
    }
    strip(&mut summary);
    summary
}

/// Every `summary.json` under `dir` (relative path → its [`untimed`] content).
fn summaries(dir: &Path) -> BTreeMap<String, Json> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.file_name().is_some_and(|n| n == "summary.json") {
                let rel = p.strip_prefix(dir).unwrap().display().to_string();
                out.insert(rel, untimed(summary(p.parent().unwrap())));
            }
        }
    }
    out
}

/// Runs `flow COMMAND GRAPH ARGS --threads T --out DIR` with 1, 2 and again 2 threads
/// (`RAYON_NUM_THREADS` too, which candle's matrix products follow) and asserts that every file written (results, models) is byte-identical and every
/// `summary.json` equal but for timings. `run` and `sweep` train into one models folder
/// per thread count, so the 1-thread and 2-thread models are compared too and the third
/// run loads what the second trained; `compare` trains into its results folder, in every
/// run. Returns the number of files compared.
fn same_for_any_thread_count_and_run(command: &str, graph: &str, args: &[&str]) -> usize {
    let dir = tempfile::tempdir().unwrap();
    let mut runs = Vec::new();
    for (k, threads) in ["1", "2", "2"].iter().enumerate() {
        let out = dir.path().join(format!("run{k}"));
        let models = dir.path().join(format!("models{threads}"));
        let mut all = vec![command, graph, "--threads", threads];
        all.extend(["--out", out.to_str().unwrap()]);
        if command != "compare" {
            all.extend(["--models", models.to_str().unwrap()]);
        }
        all.extend_from_slice(args);
        let t = Instant::now();
        // candle sizes its matrix products by RAYON_NUM_THREADS, not by `--threads`.
        let o = Command::new(env!("CARGO_BIN_EXE_flow"))
            .args(&all)
            .env("RAYON_NUM_THREADS", threads)
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "{graph}, {threads} threads: {}",
            text(&o).1
        );
        eprintln!(
            "{graph}: {threads} threads in {:.1} s",
            t.elapsed().as_secs_f64()
        );
        runs.push((result_files(&out), summaries(&out)));
    }
    let (models1, models2) = (
        result_files(&dir.path().join("models1")),
        result_files(&dir.path().join("models2")),
    );
    assert_eq!(
        models1.keys().collect::<Vec<_>>(),
        models2.keys().collect::<Vec<_>>(),
        "{graph}: models"
    );
    for (name, bytes) in &models2 {
        assert!(
            bytes == &models1[name],
            "{graph}: model {name} differs between 1 and 2 threads"
        );
    }
    let (files0, summaries0) = &runs[0];
    assert!(!summaries0.is_empty(), "{graph}: no summary.json");
    for (k, (files, summaries)) in runs.iter().enumerate().skip(1) {
        assert_eq!(
            files.keys().collect::<Vec<_>>(),
            files0.keys().collect::<Vec<_>>(),
            "{graph}: run {k} wrote other files"
        );
        for (name, bytes) in files {
            assert!(bytes == &files0[name], "{graph}: {name} differs in run {k}");
        }
        assert_eq!(
            summaries.keys().collect::<Vec<_>>(),
            summaries0.keys().collect::<Vec<_>>()
        );
        for (name, s) in summaries {
            assert!(
                s == &summaries0[name],
                "{graph}: {name} differs in run {k}:\n{s}\nvs\n{}",
                summaries0[name]
            );
        }
    }
    let n = files0.len() + models1.len();
    eprintln!(
        "{graph}: {n} files and {} summaries compared",
        summaries0.len()
    );
    n
}

/// A shipped graph's text with `(from, to)` replacements, in `dir` (for settings a
/// `--set` cannot reach, such as one variant's parameters).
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
fn binpick_results_are_byte_identical_for_any_thread_count_and_run() {
    let n = same_for_any_thread_count_and_run(
        "run",
        "graphs/binpick.yaml",
        &[
            "--set",
            "source.scenes=4",
            "--set",
            "train.scenes=12",
            "--set",
            "out.timings=false",
        ],
    );
    assert!(n >= 9, "4 frames × 2 files and the model: {n}");
}

#[test]
fn binpick_pointnet_results_are_byte_identical_for_any_thread_count_and_run() {
    // The graph's own network (width 0.5, 0.74 M parameters), one epoch on 6 scenes.
    let n = same_for_any_thread_count_and_run(
        "run",
        "graphs/binpick-pointnet.yaml",
        &[
            "--set",
            "source.scenes=2",
            "--set",
            "train.scenes=6",
            "--set",
            "classify.epochs=1",
            "--set",
            "out.timings=false",
        ],
    );
    assert!(n >= 5, "2 frames × 2 files and the model: {n}");
}

#[test]
fn lidar_results_are_byte_identical_for_any_thread_count_and_run() {
    let n = same_for_any_thread_count_and_run(
        "run",
        "graphs/lidar.yaml",
        &[
            "--set",
            "source.frames=6",
            "--set",
            "train.frames=20",
            "--set",
            "out.timings=false",
        ],
    );
    assert!(n >= 13, "6 frames × 2 files and the model: {n}");
}

#[test]
fn tof_results_are_byte_identical_for_any_thread_count_and_run() {
    let n = same_for_any_thread_count_and_run(
        "run",
        "graphs/tof.yaml",
        &[
            "--set",
            "source.frames=4",
            "--set",
            "train.frames=10",
            "--set",
            "out.timings=false",
        ],
    );
    assert!(n >= 9, "4 frames × 2 files and the model: {n}");
}

#[test]
fn primitives_results_are_byte_identical_for_any_thread_count_and_run() {
    let n = same_for_any_thread_count_and_run(
        "run",
        "graphs/primitives.yaml",
        &[
            "--set",
            "source.frames=20",
            "--set",
            "train.frames=60",
            "--set",
            "out.timings=false",
        ],
    );
    assert!(n >= 21, "20 frames and the model: {n}");
}

#[test]
fn primitives_pointnet_results_are_byte_identical_for_any_thread_count_and_run() {
    // PCA-aligned views, the paper's network at a tenth of its width, one epoch.
    let n = same_for_any_thread_count_and_run(
        "run",
        "graphs/primitives-pointnet.yaml",
        &[
            "--set",
            "source.frames=10",
            "--set",
            "train.frames=40",
            "--set",
            "classify.epochs=1",
            "--set",
            "classify.width=0.1",
            "--set",
            "out.timings=false",
        ],
    );
    assert!(n >= 11, "10 frames and the model: {n}");
}

#[test]
fn binpick_clustering_sweep_is_byte_identical_for_any_thread_count_and_run() {
    // The sweep writes no per-frame files: its three points' summaries are compared.
    same_for_any_thread_count_and_run(
        "sweep",
        "graphs/binpick-clustering.yaml",
        &["--set", "source.scenes=3"],
    );
}

#[test]
fn compare_binpick_is_byte_identical_for_any_thread_count_and_run() {
    let d = tempfile::tempdir().unwrap();
    let graph = shrunk(
        "graphs/compare-binpick.yaml",
        d.path(),
        &[
            ("n_trees: 100}}\n  ", "n_trees: 20}}\n  "),
            ("width: 0.5, epochs: 40}}", "width: 0.1, epochs: 1}}"),
        ],
    );
    let n = same_for_any_thread_count_and_run(
        "compare",
        &graph,
        &[
            "--trials",
            "1",
            "--set",
            "source.scenes=2",
            "--set",
            "train.scenes=6",
            "--set",
            "out.timings=false",
        ],
    );
    assert!(
        n >= 10,
        "2 variants × (2 frames × 2 files and a model): {n}"
    );
}

#[test]
fn compare_primitives_is_byte_identical_for_any_thread_count_and_run() {
    let d = tempfile::tempdir().unwrap();
    let graph = shrunk(
        "graphs/compare-primitives.yaml",
        d.path(),
        &[("width: 0.25, epochs: 20}}", "width: 0.25, epochs: 1}}")],
    );
    let n = same_for_any_thread_count_and_run(
        "compare",
        &graph,
        &[
            "--trials",
            "1",
            "--set",
            "source.frames=10",
            "--set",
            "train.frames=60",
            "--set",
            "out.timings=false",
        ],
    );
    assert!(n >= 33, "3 variants × (10 frames and a model): {n}");
}
