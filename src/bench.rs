//! `flow bench`: in-process timings printed as JSON lines, to put next to the peer tools'
//! (`shared/tools/peer-bench`) in one shell command. Method as theirs: one warm-up run,
//! then `--reps` timed runs; median, min and max in milliseconds.

use std::path::{Path, PathBuf};
use std::time::Instant;

use flow_plugins::io::{self, PcdData};
use serde_json::json;

/// What `flow bench` can time.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum BenchOp {
    /// Read a point-cloud file, then write it as binary and as binary_compressed PCD.
    Io,
    /// One PointNet Adam step on 32 random clouds of 1024 points, and batched inference.
    Pointnet,
}

fn time<T>(reps: usize, mut f: impl FnMut() -> Result<T, String>) -> Result<Vec<f64>, String> {
    f()?;
    (0..reps.max(1))
        .map(|_| {
            let t = Instant::now();
            f()?;
            Ok(t.elapsed().as_secs_f64() * 1e3)
        })
        .collect()
}

fn emit(op: &str, data: &Path, mut ms: Vec<f64>, points: usize) {
    ms.sort_by(f64::total_cmp);
    let r = |x: f64| (x * 1000.0).round() / 1000.0;
    let line = json!({
        "tool": concat!("flow-", env!("CARGO_PKG_VERSION")),
        "op": op,
        "data": data.display().to_string(),
        "median_ms": r(ms[ms.len() / 2]),
        "min_ms": r(ms[0]),
        "max_ms": r(ms[ms.len() - 1]),
        "reps": ms.len(),
        "points": points,
    });
    println!("{line}");
}

/// Runs a benchmark; returns the exit status. `io` needs `file`; `pointnet` prints JSON
/// lines with `json`, a short table otherwise.
pub fn cmd_bench(op: BenchOp, file: Option<&Path>, reps: usize, json: bool) -> i32 {
    let result = match (op, file) {
        (BenchOp::Pointnet, _) => pointnet(reps, json),
        (BenchOp::Io, Some(file)) => run(op, file, reps),
        (BenchOp::Io, None) => Err("`flow bench io` needs a FILE".to_string()),
    };
    match result {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("error: {e}");
            1
        }
    }
}

fn run(op: BenchOp, file: &Path, reps: usize) -> Result<(), String> {
    match op {
        BenchOp::Pointnet => pointnet(reps, true),
        BenchOp::Io => {
            let cloud = io::read_cloud(file).map_err(|e| e.to_string())?;
            let n = cloud.len();
            emit(
                "read_cloud",
                file,
                time(reps, || io::read_cloud(file).map_err(|e| e.to_string()))?,
                n,
            );
            let dir = tempfile_dir()?;
            for (op, data) in [
                ("write_pcd_binary", PcdData::Binary),
                ("write_pcd_binary_compressed", PcdData::BinaryCompressed),
            ] {
                let out = dir.join("out.pcd");
                let ms = time(reps, || {
                    io::pcd::write_pcd(&out, &cloud, data).map_err(|e| e.to_string())
                })?;
                emit(op, file, ms, n);
            }
            let _ = std::fs::remove_dir_all(&dir);
            Ok(())
        }
    }
}

/// `flow bench pointnet`: the figures `shared/tools/peer-bench/pointnet_bench.py quick`
/// prints, on the same batch shape (32 × 1024 points, 4 classes).
fn pointnet(reps: usize, json: bool) -> Result<(), String> {
    let (batch, points) = (32, 1024);
    let t = flow_plugins::deep::pointnet::bench(batch, points, reps)?;
    let stats = |mut ms: Vec<f64>, div: f64| {
        ms.sort_by(f64::total_cmp);
        let r = |x: f64| (x / div * 1000.0).round() / 1000.0;
        (r(ms[ms.len() / 2]), r(ms[0]), r(ms[ms.len() - 1]), ms.len())
    };
    let threads = rayon::current_num_threads();
    // Medians of the step's forward pass, backward pass and update, each on its own.
    let phase = |k: usize| stats(t.phases.iter().map(|p| p[k]).collect(), 1.0).0;
    let (forward, backward, update) = (phase(0), phase(1), phase(2));
    let rows = [
        ("train_step", stats(t.train_step.clone(), 1.0)),
        (
            "inference_per_cloud",
            stats(t.inference_batch.clone(), batch as f64),
        ),
        ("inference_batch", stats(t.inference_batch, 1.0)),
    ];
    for (op, (median, min, max, reps)) in rows {
        if json {
            let mut line = json!({
                "tool": concat!("flow-", env!("CARGO_PKG_VERSION")),
                "op": op,
                "data": format!("random {batch}x{points} pts, k=4"),
                "median_ms": median,
                "min_ms": min,
                "max_ms": max,
                "reps": reps,
                "threads": threads,
                "params": t.parameters,
            });
            if op == "train_step" {
                line["forward_median_ms"] = json!(forward);
                line["backward_median_ms"] = json!(backward);
                line["update_median_ms"] = json!(update);
            }
            println!("{line}");
        } else {
            println!(
                "{op:<20} median {median:>10.3} ms  (min {min:.3}, max {max:.3}, {reps} reps, {threads} threads)"
            );
            if op == "train_step" {
                println!(
                    "{:<20} forward {forward:.1} ms, backward {backward:.1} ms, update {update:.1} ms (medians)",
                    ""
                );
            }
        }
    }
    Ok(())
}

/// A fresh folder under the system temp folder.
fn tempfile_dir() -> Result<PathBuf, String> {
    let d = std::env::temp_dir().join(format!("flow-bench-{}", std::process::id()));
    std::fs::create_dir_all(&d).map_err(|e| format!("cannot create {}: {e}", d.display()))?;
    Ok(d)
}
