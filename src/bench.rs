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

/// Runs a benchmark; returns the exit status.
pub fn cmd_bench(op: BenchOp, file: &Path, reps: usize) -> i32 {
    match run(op, file, reps) {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("error: {e}");
            1
        }
    }
}

fn run(op: BenchOp, file: &Path, reps: usize) -> Result<(), String> {
    match op {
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

/// A fresh folder under the system temp folder.
fn tempfile_dir() -> Result<PathBuf, String> {
    let d = std::env::temp_dir().join(format!("flow-bench-{}", std::process::id()));
    std::fs::create_dir_all(&d).map_err(|e| format!("cannot create {}: {e}", d.display()))?;
    Ok(d)
}
