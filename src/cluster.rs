//! Work spread over timely dataflow workers, threads of one process or processes on
//! several hosts (`--workers W --processes N --process I --hostfile F`, timely's own
//! `-w/-n/-p/-h`).
//!
//! Two ways of cutting the work, both with worker 0 introducing numbered records and
//! timely's exchange sending record k to worker `k mod peers`:
//!
//! - [`run_jobs`]: the frames of one or more graph runs (`flow run`, a sweep's points,
//!   a comparison's test runs). A unit is a (run, frame) — or (run, sequence) for a
//!   graph with a tracker — and worker 0 merges every worker's share of each run into
//!   one summary ([`Spread`]), equal to the single-process one.
//! - [`run_units`]: whole units that return a text, in unit order, to worker 0 (a
//!   comparison's (variant, trial) trainings).
//!
//! Result files are written by whichever worker made them, so with several hosts the
//! output folder must be shared.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use flow_core::check::CheckedGraph;
use flow_core::registry::Registry;
use flow_core::runtime::{RunError, RunOptions, RunSummary, Share, Spread};

use timely::dataflow::operators::vec::Map;
use timely::dataflow::operators::{Exchange, Inspect, ToStream};

use crate::cli::{EXIT_FAILED, EXIT_INVALID};

/// How the work is spread (`clap` flags shared by the drivers).
#[derive(clap::Args, Clone, Debug, Default)]
pub struct ClusterArgs {
    /// Timely workers in this process; with any of these flags the work units run on
    /// timely dataflow instead of one after the other.
    #[arg(long, value_name = "W")]
    pub workers: Option<usize>,
    /// Processes taking part (each started with the same command and its own `--process`).
    #[arg(long, value_name = "N", requires = "hostfile")]
    pub processes: Option<usize>,
    /// This process's index, 0 to N − 1; process 0 writes the merged results.
    #[arg(long, value_name = "I", requires = "processes")]
    pub process: Option<usize>,
    /// One `host:port` per line, one line per process.
    #[arg(long, value_name = "FILE")]
    pub hostfile: Option<PathBuf>,
}

impl ClusterArgs {
    /// Whether the work goes to timely.
    pub fn enabled(&self) -> bool {
        self.workers.is_some() || self.processes.is_some()
    }

    /// Workers in this process (1 unless given).
    pub fn local_workers(&self) -> usize {
        self.workers.unwrap_or(1).max(1)
    }

    /// Whether timely takes these flags (a hostfile that exists, ...).
    pub fn config_ok(&self) -> Result<(), String> {
        self.config().map(|_| ())
    }

    /// Timely's configuration, through its own argument parser.
    fn config(&self) -> Result<timely::Config, String> {
        let mut args = vec!["-w".to_string(), self.local_workers().to_string()];
        if let Some(n) = self.processes {
            args.extend(["-n".into(), n.to_string()]);
            args.extend(["-p".into(), self.process.unwrap_or(0).to_string()]);
            if let Some(h) = &self.hostfile {
                if !h.is_file() {
                    return Err(format!("--hostfile {}: no such file", h.display()));
                }
                args.extend(["-h".into(), h.display().to_string()]);
            }
        }
        timely::Config::from_args(args.into_iter()).map_err(|e| format!("timely: {e}"))
    }
}

/// A unit's result: its text, or the error that stops the job.
pub type UnitResult = Result<String, String>;

/// Runs units `0..n` with `run` on the workers; returns every result in unit order on
/// the process holding worker 0, `None` on the others. A failed unit fails the job with
/// the worker and unit named.
pub fn run_units<F>(cluster: &ClusterArgs, n: usize, run: F) -> Result<Option<Vec<String>>, String>
where
    F: Fn(usize) -> UnitResult + Send + Sync + 'static,
{
    let config = cluster.config()?;
    let run = Arc::new(run);
    let guards = timely::execute(config, move |worker| {
        let index = worker.index();
        let collected: Arc<Mutex<Vec<(usize, bool, String)>>> = Arc::default();
        let sink = Arc::clone(&collected);
        let run = Arc::clone(&run);
        worker.dataflow::<u64, _, _>(|scope| {
            let units: Vec<usize> = if index == 0 {
                (0..n).collect()
            } else {
                Vec::new()
            };
            units
                .to_stream(scope)
                .container::<Vec<_>>()
                .exchange(|k| *k as u64)
                .map(move |k| match run(k) {
                    Ok(text) => (k, true, text),
                    Err(e) => (k, false, format!("worker {index} failed on unit {k}: {e}")),
                })
                .exchange(|_| 0)
                .inspect(move |r| {
                    if let Ok(mut v) = sink.lock() {
                        v.push(r.clone());
                    }
                });
        });
        while worker.step() {}
        let mut v = collected.lock().map(|v| v.clone()).unwrap_or_default();
        v.sort_by_key(|r| r.0);
        (index, v)
    })?;
    let mut merged = None;
    for g in guards.join() {
        let (index, results) = g.map_err(|e| format!("a timely worker stopped: {e}"))?;
        if index != 0 {
            continue;
        }
        if let Some((_, _, e)) = results.iter().find(|r| !r.1) {
            return Err(e.clone());
        }
        if results.len() != n {
            return Err(format!("{} of {n} units came back", results.len()));
        }
        merged = Some(results.into_iter().map(|r| r.2).collect());
    }
    Ok(merged)
}

/// Why a spread run stopped: the exit status and the message.
pub type RunFailure = (i32, String);

/// A worker's share of one run as sent to worker 0, or why it has none.
type EncodedShare = Result<Vec<u8>, RunFailure>;

/// What a worker sends worker 0: its index and its share of each run, by run.
type WorkerShares = (usize, Vec<(usize, EncodedShare)>);

/// A graph with its run options: one of the runs [`run_jobs`] spreads.
pub struct Job {
    /// The checked graph.
    pub graph: CheckedGraph,
    /// Where its results go, its models, taps.
    pub opts: RunOptions,
}

/// `flow run` spread over the workers ([`Spread`]): the summary on the process holding
/// worker 0, `None` on the others.
pub fn run_graph(
    cluster: &ClusterArgs,
    job: Job,
    registry: Arc<Registry>,
    threads: usize,
) -> Result<Option<RunSummary>, RunFailure> {
    Ok(run_jobs(cluster, vec![job], registry, threads)?.and_then(|mut v| v.pop()))
}

/// Runs several graphs (a run, or a sweep's points) over the workers at once. Every
/// job is cut into units ([`Spread`]: frames, or sequences for a graph with a
/// tracker); worker 0 numbers the (job, unit) records and timely's exchange sends
/// record k to worker k mod peers. A worker builds a job's graph when its first unit
/// arrives, runs its units on `threads` threads, writes their files, and sends its
/// share of each job to worker 0, which merges the shares job by job and writes each
/// job's `summary.json`. The summaries, in job order, come back on the process
/// holding worker 0, `None` on the others. A failure on any worker fails the run,
/// naming the worker (and, from the runtime, the node and frame).
pub fn run_jobs(
    cluster: &ClusterArgs,
    jobs: Vec<Job>,
    registry: Arc<Registry>,
    threads: usize,
) -> Result<Option<Vec<RunSummary>>, RunFailure> {
    let config = cluster.config().map_err(|e| (EXIT_INVALID, e))?;
    let jobs = Arc::new(jobs);
    let guards = timely::execute(config, move |worker| {
        let index = worker.index();
        let peers = worker.peers();
        let build = |j: usize| Spread::new(&jobs[j].graph, &registry, &jobs[j].opts);
        // Worker 0 builds every job: it numbers their units and finishes them all.
        let mut spreads: BTreeMap<usize, Result<Spread, RunError>> = BTreeMap::new();
        let mut records: Vec<(u64, usize, usize)> = Vec::new();
        if index == 0 {
            for j in 0..jobs.len() {
                let s = build(j);
                for u in 0..s.as_ref().map_or(0, Spread::units) {
                    records.push((records.len() as u64, j, u));
                }
                spreads.insert(j, s);
            }
        }
        let mine: Arc<Mutex<Vec<(u64, usize, usize)>>> = Arc::default();
        let sink = Arc::clone(&mine);
        worker.dataflow::<u64, _, _>(|scope| {
            records
                .to_stream(scope)
                .container::<Vec<_>>()
                .exchange(|r| r.0)
                .inspect(move |r| {
                    if let Ok(mut v) = sink.lock() {
                        v.push(*r);
                    }
                });
        });
        while worker.step() {}
        let mut units: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
        for (_, j, u) in mine.lock().map(|v| v.clone()).unwrap_or_default() {
            units.entry(j).or_default().push(u);
        }
        let mut sent: Vec<(usize, EncodedShare)> = Vec::new();
        for (j, units) in units {
            let spread = spreads.entry(j).or_insert_with(|| build(j));
            let share = match spread {
                Ok(s) => s
                    .run(&units, threads, index)
                    .map_err(|e| failure(e, index))
                    .and_then(|sh| sh.encode().map_err(|e| (EXIT_FAILED, e))),
                Err(e) => Err((EXIT_INVALID, format!("worker {index}: {e}"))),
            };
            let failed = share.is_err();
            sent.push((j, share));
            if index != 0 {
                // Only worker 0 needs the graph again.
                spreads.remove(&j);
            }
            if failed {
                break;
            }
        }
        let got: Arc<Mutex<Vec<WorkerShares>>> = Arc::default();
        let sink = Arc::clone(&got);
        worker.dataflow::<u64, _, _>(|scope| {
            vec![(index, sent)]
                .to_stream(scope)
                .container::<Vec<_>>()
                .exchange(|_| 0)
                .inspect(move |r| {
                    if let Ok(mut v) = sink.lock() {
                        v.push(r.clone());
                    }
                });
        });
        while worker.step() {}
        if index != 0 {
            return Ok(None);
        }
        let mut got = got.lock().map(|v| v.clone()).unwrap_or_default();
        got.sort_by_key(|r| r.0);
        if got.len() != peers {
            return Err((
                EXIT_FAILED,
                format!("{} of {peers} workers reported", got.len()),
            ));
        }
        // Every worker's shares by job, workers in order; the first failure stops all.
        let mut by_job: BTreeMap<usize, Vec<(usize, Share)>> = BTreeMap::new();
        for (w, list) in got {
            for (j, r) in list {
                let share = Share::decode(&r?).map_err(|e| (EXIT_FAILED, e))?;
                by_job.entry(j).or_default().push((w, share));
            }
        }
        let mut summaries = Vec::with_capacity(jobs.len());
        for (j, spread) in spreads {
            let spread = spread.map_err(|e| failure(e, 0))?;
            let mut shares = by_job.remove(&j).unwrap_or_default();
            let own = match shares.first() {
                Some((0, _)) => shares.remove(0).1,
                _ => spread.run(&[], threads, 0).map_err(|e| failure(e, 0))?,
            };
            let others = shares.into_iter().map(|(_, s)| s).collect();
            summaries.push(
                spread
                    .finish(own, others, threads, peers)
                    .map_err(|e| failure(e, 0))?,
            );
        }
        Ok(Some(summaries))
    })
    .map_err(|e| (EXIT_INVALID, format!("timely: {e}")))?;
    let mut summaries = None;
    for g in guards.join() {
        match g {
            Ok(Ok(Some(s))) => summaries = Some(s),
            Ok(Ok(None)) => {}
            Ok(Err(e)) => return Err(e),
            Err(e) => return Err((EXIT_FAILED, format!("a timely worker stopped: {e}"))),
        }
    }
    Ok(summaries)
}

/// A runtime error on worker `index` as an exit status and message.
fn failure(e: RunError, index: usize) -> RunFailure {
    match e {
        RunError::Setup(r) => (EXIT_INVALID, format!("worker {index}: {r}")),
        RunError::Failed(m) => (EXIT_FAILED, format!("worker {index}: {m}")),
    }
}

/// Threads each unit's run gets: `threads` if given, else this process's cores shared
/// among its workers.
pub fn unit_threads(cluster: &ClusterArgs, threads: Option<usize>) -> usize {
    threads.unwrap_or_else(|| {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        (cores / cluster.local_workers()).max(1)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn units_come_back_in_order_from_every_worker() {
        let c = ClusterArgs {
            workers: Some(3),
            ..Default::default()
        };
        let out = run_units(&c, 7, |k| Ok(format!("u{k}"))).unwrap().unwrap();
        assert_eq!(out, (0..7).map(|k| format!("u{k}")).collect::<Vec<_>>());
    }

    #[test]
    fn a_failed_unit_fails_the_job_naming_worker_and_unit() {
        let c = ClusterArgs {
            workers: Some(2),
            ..Default::default()
        };
        let e = run_units(&c, 4, |k| {
            if k == 3 {
                Err("boom".into())
            } else {
                Ok(String::new())
            }
        })
        .unwrap_err();
        assert_eq!(e, "worker 1 failed on unit 3: boom");
    }

    #[test]
    fn a_missing_hostfile_is_named() {
        let c = ClusterArgs {
            processes: Some(2),
            process: Some(0),
            hostfile: Some("no/such/hosts".into()),
            ..Default::default()
        };
        let e = run_units(&c, 1, |_| Ok(String::new())).unwrap_err();
        assert!(e.contains("no/such/hosts"), "{e}");
    }
}
