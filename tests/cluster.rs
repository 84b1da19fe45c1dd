//! Runs, sweeps and comparisons spread over timely workers and processes give the
//! results of the single-process run (timings aside).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::Path;
use std::process::{Command, Stdio};

use common::{flow, result_files, summary, text};

/// A sweep summary without its wall-clock seconds.
fn untimed(dir: &Path) -> serde_json::Value {
    let mut s = summary(dir);
    for p in s["sweep"]["points"].as_array_mut().unwrap() {
        p.as_object_mut().unwrap().remove("seconds");
    }
    s
}

/// Each point's own summary: its metrics and frame count (timings vary run to run).
fn point_metrics(dir: &Path, k: usize) -> serde_json::Value {
    let s = summary(&dir.join(format!("point{k:03}")));
    serde_json::json!({"metrics": s["metrics"], "frames": s["frames"], "frame_metrics": s["frame_metrics"]})
}

const SWEEP: [&str; 4] = [
    "sweep",
    "graphs/binpick-clustering.yaml",
    "--set",
    "source.scenes=3",
];

#[test]
fn a_sweep_over_two_processes_on_loopback_equals_the_single_process_sweep() {
    let d = tempfile::tempdir().unwrap();
    let single = d.path().join("single");
    let o = flow(&[&SWEEP[..], &["--out", single.to_str().unwrap()]].concat());
    assert!(o.status.success(), "{}", text(&o).1);

    // Two processes of one worker each, on ports unlikely to be taken.
    let spread = d.path().join("spread");
    let mut args: Vec<String> = SWEEP.iter().map(|s| s.to_string()).collect();
    args.extend(["--out".to_string(), spread.display().to_string()]);
    let (first, second) = two_processes(d.path(), &args, 0);
    let err = |o: &std::process::Output| String::from_utf8_lossy(&o.stderr).to_string();
    assert!(first.status.success(), "{}", err(&first));
    assert!(second.status.success(), "{}", err(&second));
    assert!(String::from_utf8_lossy(&second.stderr).contains("process 0 writes the table"));
    assert_eq!(untimed(&spread), untimed(&single));
    for k in 0..3 {
        assert_eq!(
            point_metrics(&spread, k),
            point_metrics(&single, k),
            "point {k}"
        );
    }

    // Two workers in one process: the same again.
    let workers = d.path().join("workers");
    let o = flow(
        &[
            &SWEEP[..],
            &["--out", workers.to_str().unwrap(), "--workers", "2"],
        ]
        .concat(),
    );
    assert!(o.status.success(), "{}", text(&o).1);
    assert_eq!(untimed(&workers), untimed(&single));
}

#[test]
fn a_comparison_over_two_workers_equals_the_sequential_one() {
    let d = tempfile::tempdir().unwrap();
    let run = |dir: &Path, extra: &[&str]| {
        let mut a = vec![
            "compare",
            "tests/graphs/learn.yaml",
            "--variant",
            "plain=learner:test.learn",
            "--variant",
            "level1=learner:,level=1",
            "--trials",
            "3",
            "--out",
            dir.to_str().unwrap(),
        ];
        a.extend_from_slice(extra);
        let o = flow(&a);
        assert!(o.status.success(), "{}", text(&o).1);
        let mut s = summary(dir)["compare"].clone();
        for v in s["variants"].as_object_mut().unwrap().values_mut() {
            let v = v.as_object_mut().unwrap();
            v.remove("train_s");
            v.remove("inference_ms_per_object");
        }
        s
    };
    let seq = run(&d.path().join("seq"), &[]);
    let spread = run(&d.path().join("spread"), &["--workers", "2"]);
    assert_eq!(seq, spread);
    assert_eq!(
        seq["variants"]["plain"]["metrics_per_trial"]
            .as_array()
            .unwrap()
            .len(),
        3
    );
}

#[test]
fn a_bad_hostfile_or_a_process_without_processes_is_refused() {
    let o = flow(
        &[
            &SWEEP[..],
            &[
                "--processes",
                "2",
                "--process",
                "0",
                "--hostfile",
                "no/such/file",
            ],
        ]
        .concat(),
    );
    assert_eq!(o.status.code(), Some(2), "a bad command line");
    assert!(text(&o).1.contains("no/such/file"), "{}", text(&o).1);
    let o = flow(&[&SWEEP[..], &["--process", "1"]].concat());
    assert_eq!(
        o.status.code(),
        Some(2),
        "clap: --process needs --processes"
    );
}

/// Starts `flow ARGS --processes 2 --process I --hostfile H` for I = 1 (in the
/// background) and 0, on two loopback ports; returns both outputs, process 0's first.
fn two_processes(
    dir: &Path,
    args: &[String],
    offset: u16,
) -> (std::process::Output, std::process::Output) {
    // Ports unlikely to be taken; `offset` keeps tests running at once apart.
    let base = 20_000 + (std::process::id() % 20_000) as u16 + offset;
    let hosts = dir.join("hosts");
    std::fs::write(
        &hosts,
        format!("127.0.0.1:{base}\n127.0.0.1:{}\n", base + 1),
    )
    .unwrap();
    let with = |i: &str| {
        let mut a = args.to_vec();
        a.extend(["--processes", "2", "--process", i, "--hostfile"].map(String::from));
        a.push(hosts.display().to_string());
        a
    };
    let second = Command::new(env!("CARGO_BIN_EXE_flow"))
        .args(with("1"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let first = Command::new(env!("CARGO_BIN_EXE_flow"))
        .args(with("0"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    (first, second.wait_with_output().unwrap())
}

/// A run's per-frame files, and its summary without what differs from run to run or
/// says how it was spread (timings, memory, threads, workers).
fn run_results(
    dir: &Path,
) -> (
    std::collections::BTreeMap<String, Vec<u8>>,
    serde_json::Value,
) {
    let mut s = summary(dir);
    let m = s.as_object_mut().unwrap();
    for k in ["timings", "memory", "threads", "workers"] {
        m.remove(k);
    }
    (result_files(dir), s)
}

/// `flow run` of the bin-picking graph on a few scenes (evaluators, a forest).
fn binpick_run(out: &Path, models: &Path) -> Vec<String> {
    [
        "run",
        "graphs/binpick.yaml",
        "--set",
        "source.scenes=5",
        "--set",
        "train.scenes=12",
        "--set",
        "out.timings=false",
        "--models",
        models.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]
    .map(String::from)
    .to_vec()
}

#[test]
fn a_run_over_two_processes_on_loopback_equals_the_single_process_run() {
    let d = tempfile::tempdir().unwrap();
    let models = d.path().join("models");
    let single = d.path().join("single");
    let args = binpick_run(&single, &models);
    let o = flow(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", text(&o).1);
    let expected = run_results(&single);
    assert_eq!(expected.0.len(), 10, "5 frames × 2 files");
    assert_eq!(expected.1["frames"], 5);

    let spread = d.path().join("spread");
    let (first, second) = two_processes(d.path(), &binpick_run(&spread, &models), 2);
    let err = |o: &std::process::Output| String::from_utf8_lossy(&o.stderr).to_string();
    assert!(first.status.success(), "{}", err(&first));
    assert!(second.status.success(), "{}", err(&second));
    assert!(err(&second).contains("process 0 writes summary.json"));
    let got = run_results(&spread);
    assert_eq!(
        got.0.keys().collect::<Vec<_>>(),
        expected.0.keys().collect::<Vec<_>>()
    );
    for (name, bytes) in &got.0 {
        assert!(bytes == &expected.0[name], "{name} differs");
    }
    assert_eq!(got.1, expected.1);
    assert_eq!(summary(&spread)["workers"], 2);

    // Three workers in one process: five frames over three, the same bytes again.
    let workers = d.path().join("workers");
    let mut args = binpick_run(&workers, &models);
    args.extend(["--workers", "3", "--threads", "1"].map(String::from));
    let o = flow(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", text(&o).1);
    assert_eq!(run_results(&workers), expected);

    // `--resume` on the workers: every frame's results are there, none is run again.
    args.push("--resume".into());
    let o = flow(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", text(&o).1);
    let s = summary(&workers);
    assert_eq!(
        (s["resumed"].clone(), s["frames"].clone()),
        (5.into(), 0.into())
    );
    assert_eq!(result_files(&workers), expected.0);
}

#[test]
fn a_tracking_run_keeps_each_sequence_whole_on_one_worker() {
    let d = tempfile::tempdir().unwrap();
    let run = |dir: &Path, extra: &[&str]| {
        let mut a = vec![
            "run",
            "tests/graphs/lidar-tracking.yaml",
            "--set",
            "source.frames=12",
            "--set",
            "source.sequence_length=4",
            "--out",
            dir.to_str().unwrap(),
        ];
        a.extend_from_slice(extra);
        let o = flow(&a);
        assert!(o.status.success(), "{}", text(&o).1);
        run_results(dir).1
    };
    let single = run(&d.path().join("single"), &[]);
    let tracking = &single["metrics"]["tracking"];
    assert_eq!(tracking["sequences"].as_object().unwrap().len(), 3);
    assert!(tracking["matches"].as_u64().unwrap() > 10, "{tracking}");
    let spread = run(
        &d.path().join("spread"),
        &["--workers", "2", "--threads", "1"],
    );
    assert_eq!(spread, single);
}

#[test]
fn a_failing_worker_or_an_unmergeable_node_stops_the_run_with_its_name() {
    let o = flow(&["run", "tests/graphs/fails.yaml", "--workers", "2"]);
    let e = text(&o).1;
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(e.contains("error: worker "), "{e}");
    assert!(e.contains("node `boom`") && e.contains("frame"), "{e}");
    assert!(!e.contains("panicked"), "{e}");

    // `test.count` reports metrics from its own state and cannot hand it on.
    let o = flow(&[
        "run",
        "tests/graphs/soak.yaml",
        "--set",
        "source.frames=20",
        "--set",
        "source.per_sequence=10",
        "--workers",
        "2",
    ]);
    let e = text(&o).1;
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(e.contains("node `count`") && e.contains("partial"), "{e}");
}
