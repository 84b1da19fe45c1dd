//! The runtime: drives the frames of a source through a checked graph.
//!
//! Frames go in batches. Within a batch each node runs in topological order: a
//! stateless node on all frames of the batch at once (rayon), a stateful node on one
//! frame after the other, in frame order. A node's output depends only on its inputs,
//! its seed and (for stateful nodes) the frames before, so results are the same for
//! any thread count and batch size.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use serde_json::Value as Json;

use crate::check::{CheckedGraph, CheckedNode, SOURCE_ID, TRAIN_ID};
use crate::diag::{Diagnostic, Report};
use crate::plugin::{
    BuildContext, BuiltNode, FinishContext, FrameContext, FrameInfo, FrameSource, Inputs, Mode,
    Node, NodeError, Outputs, StatefulNode,
};
use crate::registry::Registry;
use crate::seed::{frame_seed, node_seed};
use crate::spec::OnError;
use crate::truth::Truth;
use crate::value::{Metrics, Value};

/// Called after each batch with (frames done, frames in all).
pub type ProgressFn = dyn Fn(usize, usize) + Send + Sync;

/// Receives one port's value for every frame, with the frame's index in the source
/// (`flow run --dump node.port DIR`, `--report DIR`).
pub type TapFn = dyn Fn(usize, &FrameInfo, &Value) -> Result<(), String> + Send + Sync;

/// A port whose values are handed to a sink as frames pass, without editing the graph.
#[derive(Clone)]
pub struct Tap {
    /// `node.port`, for messages.
    pub label: String,
    /// The value slot (from [`CheckedGraph::slot_of`]).
    pub slot: usize,
    /// Where the values go.
    pub sink: Arc<TapFn>,
}

/// How to run a graph.
#[derive(Clone)]
pub struct RunOptions {
    /// Worker threads (1 runs everything on the calling thread's pool of one).
    pub threads: usize,
    /// Where results go (`--out`); `summary.json` is written there.
    pub out_dir: Option<PathBuf>,
    /// Progress callback.
    pub progress: Option<Arc<ProgressFn>>,
    /// Ports whose values are handed to sinks.
    pub taps: Vec<Tap>,
    /// Where learners keep models by default (`models`, under the working directory).
    pub models_dir: PathBuf,
    /// Trial number: a trial other than 0 reseeds every node's build seed (the learners'
    /// training), leaving frames and per-frame seeds as they are (`flow compare`).
    pub trial: u64,
    /// Skip the frames whose results every result-writing node already has on disk.
    pub resume: bool,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            threads: rayon::current_num_threads(),
            out_dir: None,
            progress: None,
            taps: Vec::new(),
            models_dir: PathBuf::from("models"),
            trial: 0,
            resume: false,
        }
    }
}

/// Timing statistics of one node over a run.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct TimingStats {
    /// Frames timed.
    pub count: usize,
    /// Mean, ms.
    pub mean_ms: f64,
    /// Median, ms.
    pub p50_ms: f64,
    /// 95th percentile (nearest rank), ms.
    pub p95_ms: f64,
}

impl TimingStats {
    /// Statistics of a list of durations in ms.
    pub fn of(ms: &[f64]) -> TimingStats {
        if ms.is_empty() {
            return TimingStats {
                count: 0,
                mean_ms: 0.0,
                p50_ms: 0.0,
                p95_ms: 0.0,
            };
        }
        let mut s = ms.to_vec();
        s.sort_by(f64::total_cmp);
        let rank = |q: f64| s[((q * s.len() as f64).ceil() as usize).clamp(1, s.len()) - 1];
        TimingStats {
            count: s.len(),
            mean_ms: s.iter().sum::<f64>() / s.len() as f64,
            p50_ms: rank(0.5),
            p95_ms: rank(0.95),
        }
    }
}

/// What a run produced: the content of `summary.json`.
#[derive(Clone, Debug, Serialize)]
pub struct RunSummary {
    /// Graph name.
    pub graph: String,
    /// Graph seed.
    pub seed: u64,
    /// Frames processed.
    pub frames: usize,
    /// Threads used.
    pub threads: usize,
    /// Metrics reported by nodes at the end of the run, by node id.
    pub metrics: BTreeMap<String, Json>,
    /// Timing statistics by node id (the source's under `source`).
    pub timings: BTreeMap<String, TimingStats>,
    /// Per-frame numbers noted by nodes ([`Outputs::note`]), summarised by node and key.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub frame_metrics: BTreeMap<String, BTreeMap<String, NoteStats>>,
    /// Frames dropped by a node's `on_error: skip_frame`, in frame order.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub skipped: Vec<SkippedFrame>,
    /// Frames `--resume` left out because their results were on disk.
    #[serde(skip_serializing_if = "is_zero")]
    pub resumed: usize,
    /// Resident memory of the process, sampled every [`MEMORY_EVERY`] frames (Linux).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub memory: Option<MemoryStats>,
    /// Timely workers the run was spread over (`flow run --workers`), each with
    /// `threads` threads; absent for a run on one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub workers: Option<usize>,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

/// Frames between two samples of resident memory.
pub const MEMORY_EVERY: usize = 100;

/// Bytes of source clouds a batch of frames may hold at once: frames of a million points
/// are loaded a few at a time, small frames four per thread.
pub const BATCH_BYTES: usize = 256 << 20;

/// Frames in the next batch: four per thread (at least 8), fewer when the frames seen so
/// far average `frame_bytes` and that many would hold more than [`BATCH_BYTES`], but
/// never fewer than the threads. Before any frame is seen, one per thread.
fn batch_len(threads: usize, frame_bytes: Option<usize>) -> usize {
    let threads = threads.max(1);
    match frame_bytes {
        None => threads,
        Some(b) => (BATCH_BYTES / b.max(1)).clamp(threads, (threads * 4).max(8)),
    }
}

/// Resident memory over a run.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct MemoryStats {
    /// `[frames done, resident MiB]` after the batch that crossed each multiple of
    /// [`MEMORY_EVERY`] frames, and at the end.
    pub rss_mib: Vec<(usize, f64)>,
    /// Peak resident memory of the process, MiB.
    pub peak_rss_mib: f64,
}

/// A value in kB from `/proc/self/status` (`VmRSS`, `VmHWM`), as MiB.
fn proc_status_mib(key: &str) -> Option<f64> {
    let text = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = text.lines().find(|l| l.starts_with(key))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// Count, mean, min and max of a number a node noted on each frame.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct NoteStats {
    /// Frames that noted it.
    pub count: usize,
    /// Mean over those frames.
    pub mean: f64,
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
}

impl NoteStats {
    fn add(&mut self, x: f64) {
        self.mean += (x - self.mean) / (self.count + 1) as f64;
        self.count += 1;
        self.min = self.min.min(x);
        self.max = self.max.max(x);
    }
}

/// One frame's notes: per node (by position), the numbers it noted.
type FrameNotes = Vec<Vec<(String, f64)>>;

/// The numbers among each node's notes of a frame.
fn numbers(notes: &[Metrics]) -> FrameNotes {
    notes
        .iter()
        .map(|m| {
            m.iter()
                .filter_map(|(k, v)| v.as_f64().map(|x| (k.clone(), x)))
                .collect()
        })
        .collect()
}

/// Folds one frame's notes into per-node statistics (frames must come in order).
fn fold_notes(acc: &mut [BTreeMap<String, NoteStats>], notes: &FrameNotes) {
    for (acc, notes) in acc.iter_mut().zip(notes) {
        for (key, x) in notes {
            let x = *x;
            acc.entry(key.clone())
                .or_insert(NoteStats {
                    count: 0,
                    mean: 0.0,
                    min: x,
                    max: x,
                })
                .add(x);
        }
    }
}

/// Why a run stopped.
#[derive(Debug)]
pub enum RunError {
    /// The graph could not be set up (a node failed to build, a source failed to open).
    Setup(Report),
    /// A node failed on a frame, or at the end of the stream.
    Failed(String),
}

impl std::fmt::Display for RunError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RunError::Setup(r) => write!(f, "{r}"),
            RunError::Failed(m) => write!(f, "error: {m}"),
        }
    }
}

impl std::error::Error for RunError {}

enum Exec {
    Stateless(Box<dyn Node>),
    Stateful(Mutex<(Box<dyn StatefulNode>, Option<String>)>),
}

struct FrameState {
    index: usize,
    slots: Vec<Option<Value>>,
    truth: Option<Arc<Truth>>,
    timings: Vec<(String, f64)>,
    /// Per node (by position): the numbers it noted on this frame.
    notes: Vec<Metrics>,
    /// Set when a node with `on_error: skip_frame` failed: the rest of the graph skips it.
    skipped: Option<SkippedFrame>,
}

/// A frame a node failed on and whose `on_error: skip_frame` dropped it.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct SkippedFrame {
    /// Frame name.
    pub frame: String,
    /// Its sequence.
    pub sequence: String,
    /// The node that failed.
    pub node: String,
    /// The error.
    pub error: String,
}

/// The context a node (or the source) of `graph` is built with.
fn build_context<'b>(
    graph: &'b CheckedGraph,
    opts: &'b RunOptions,
    id: &'b str,
    upstream: &'b Json,
) -> BuildContext<'b> {
    let spec = &graph.spec;
    let seed = match opts.trial {
        0 => node_seed(spec.seed, id),
        t => node_seed(spec.seed, &format!("{id}#trial{t}")),
    };
    BuildContext {
        node_id: id,
        graph_name: &spec.name,
        graph_dir: &spec.dir,
        classes: &spec.classes,
        seed,
        mode: graph.mode,
        out_dir: opts.out_dir.as_deref(),
        upstream,
        models_dir: &opts.models_dir,
        training: graph.training.as_ref(),
    }
}

/// The learners of a run-mode graph whose model file is missing: `(node id, path)`.
/// `flow run` trains the graph first when this is not empty.
pub fn missing_models(
    graph: &CheckedGraph,
    registry: &Registry,
    opts: &RunOptions,
) -> Vec<(String, std::path::PathBuf)> {
    graph
        .nodes
        .iter()
        .filter_map(|n| {
            let upstream = graph.upstream(&n.id);
            let ctx = build_context(graph, opts, &n.id, &upstream);
            let path = registry
                .get(&n.plugin)?
                .model_path(n.params.clone(), &ctx)?;
            (!path.exists()).then(|| (n.id.clone(), path))
        })
        .collect()
}

/// Runs a checked graph to the end of its source.
pub fn run(
    graph: &CheckedGraph,
    registry: &Registry,
    opts: &RunOptions,
) -> Result<RunSummary, RunError> {
    let threads = opts.threads.max(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| RunError::Failed(format!("cannot start {threads} threads: {e}")))?;
    pool.install(|| Runner::new(graph, registry, opts)?.run(threads))
}

/// A run cut into units for timely workers (`flow run --workers`): every worker builds
/// its own [`Spread`] of the same graph, runs the units it is sent, and hands its
/// [`Share`] to worker 0, whose [`Spread::finish`] merges them and writes the summary.
///
/// A unit is one frame, or, when the graph has a stateful node (a tracker), a run of
/// consecutive frames of one sequence, so that node sees the sequence whole and in
/// order. Per-frame files are written by the worker that ran the frame; the summary
/// equals that of the same run on one worker (timings, threads and memory aside).
pub struct Spread<'a> {
    runner: Runner<'a>,
    frames: Vec<FrameInfo>,
    units: Vec<std::ops::Range<usize>>,
}

impl<'a> Spread<'a> {
    /// Builds the nodes, opens the source and cuts its frames into units.
    pub fn new(
        graph: &'a CheckedGraph,
        registry: &Registry,
        opts: &'a RunOptions,
    ) -> Result<Spread<'a>, RunError> {
        let runner = Runner::new(graph, registry, opts)?;
        let frames = runner.source.frames().to_vec();
        let stateful = runner.nodes.iter().any(|n| matches!(n, Exec::Stateful(_)));
        let mut units: Vec<std::ops::Range<usize>> = Vec::new();
        for (i, f) in frames.iter().enumerate() {
            match units.last_mut() {
                Some(u) if stateful && frames[u.start].sequence == f.sequence => u.end = i + 1,
                _ => units.push(i..i + 1),
            }
        }
        Ok(Spread {
            runner,
            frames,
            units,
        })
    }

    /// Units of work: `0..units()`.
    pub fn units(&self) -> usize {
        self.units.len()
    }

    /// Runs the frames of these units on `threads` threads and returns this worker's
    /// share. A worker other than 0 (`worker > 0`) fails here when a node reports
    /// metrics it cannot hand on, rather than letting worker 0 report on part of the run.
    pub fn run(&self, units: &[usize], threads: usize, worker: usize) -> Result<Share, RunError> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads.max(1))
            .build()
            .map_err(|e| RunError::Failed(format!("cannot start {threads} threads: {e}")))?;
        let mut units = units.to_vec();
        units.sort_unstable();
        let todo: Vec<usize> = units
            .iter()
            .filter_map(|&u| self.units.get(u).cloned())
            .flatten()
            .collect();
        let mut share = pool
            .install(|| self.runner.process(&self.frames, &todo, true))?
            .share;
        share.partials = self.partials(worker, share.frames)?;
        Ok(share)
    }

    /// Each node's partial results.
    fn partials(&self, worker: usize, frames: usize) -> Result<Vec<Option<Vec<u8>>>, RunError> {
        let graph = self.runner.graph;
        let mut out = Vec::with_capacity(self.runner.nodes.len());
        for (node, cn) in self.runner.nodes.iter().zip(&graph.nodes) {
            let fail =
                |m: String| RunError::Failed(format!("node `{}` ({}): {m}", cn.id, cn.plugin));
            let ctx = FinishContext {
                node_id: &cn.id,
                frames,
                classes: &graph.spec.classes,
                out_dir: self.runner.opts.out_dir.as_deref(),
            };
            let (partial, reports) = match node {
                Exec::Stateless(n) => {
                    let p = n.partial().map_err(|e| fail(e.message))?;
                    let r = worker > 0 && p.is_none() && n.finish(&ctx).ok().flatten().is_some();
                    (p, r)
                }
                Exec::Stateful(m) => {
                    let mut g = m.lock().map_err(|_| fail("panicked earlier".into()))?;
                    let p = g.0.partial().map_err(|e| fail(e.message))?;
                    let r = worker > 0 && p.is_none() && g.0.finish(&ctx).ok().flatten().is_some();
                    (p, r)
                }
            };
            if reports {
                return Err(fail(
                    "reports metrics at the end of the run but cannot hand its results to worker 0 (it has no `partial`/`merge`); run it without --workers"
                        .into(),
                ));
            }
            out.push(partial);
        }
        Ok(out)
    }

    /// Worker 0: merges the other workers' shares into its own and its nodes, and
    /// finishes the run as one (writing `summary.json`). `workers`: workers in all.
    pub fn finish(
        self,
        own: Share,
        others: Vec<Share>,
        threads: usize,
        workers: usize,
    ) -> Result<RunSummary, RunError> {
        let graph = self.runner.graph;
        let mut all = own;
        for other in others {
            for ((node, cn), partial) in self
                .runner
                .nodes
                .iter()
                .zip(&graph.nodes)
                .zip(&other.partials)
            {
                let Some(bytes) = partial else { continue };
                let r = match node {
                    Exec::Stateless(n) => n.merge(bytes),
                    Exec::Stateful(m) => match m.lock() {
                        Ok(mut g) => g.0.merge(bytes),
                        Err(_) => Err(NodeError::new("panicked earlier")),
                    },
                };
                r.map_err(|e| {
                    RunError::Failed(format!(
                        "node `{}` ({}) cannot take in another worker's results: {}",
                        cn.id, cn.plugin, e.message
                    ))
                })?;
            }
            all.frames += other.frames;
            all.resumed += other.resumed;
            for (t, o) in all.timings.iter_mut().zip(other.timings) {
                t.extend(o);
            }
            all.notes.extend(other.notes);
            all.skipped.extend(other.skipped);
        }
        all.notes.sort_by_key(|(i, _)| *i);
        all.skipped.sort_by_key(|(i, _)| *i);
        let mut notes = vec![BTreeMap::new(); self.runner.nodes.len()];
        for (_, n) in &all.notes {
            fold_notes(&mut notes, n);
        }
        let memory = proc_status_mib("VmHWM:").map(|peak| MemoryStats {
            rss_mib: all.memory.clone(),
            peak_rss_mib: peak,
        });
        self.runner
            .finish(threads, all, notes, memory, Some(workers))
    }
}

/// What one worker's frames leave for the summary of the whole run: every number is
/// kept with its frame's index, so worker 0 can put the shares back in frame order.
#[derive(Debug, Default, Serialize, Deserialize)]
pub struct Share {
    /// Frames processed.
    frames: usize,
    /// Frames `--resume` left out.
    resumed: usize,
    /// `(frame index, ms)` per timed stage: the source, then each node.
    timings: Vec<Vec<(usize, f64)>>,
    /// `(frame index, notes)`, when kept for another worker.
    notes: Vec<(usize, FrameNotes)>,
    /// Frames dropped by `on_error: skip_frame`.
    skipped: Vec<(usize, SkippedFrame)>,
    /// Each node's partial results ([`Node::partial`]), by position.
    partials: Vec<Option<Vec<u8>>>,
    /// `[frames done, resident MiB]` samples.
    memory: Vec<(usize, f64)>,
}

impl Share {
    /// The share as bytes for worker 0.
    pub fn encode(&self) -> Result<Vec<u8>, String> {
        crate::share::encode(self)
    }

    /// A share from [`Share::encode`]'s bytes.
    pub fn decode(bytes: &[u8]) -> Result<Share, String> {
        crate::share::decode(bytes)
    }
}

/// What the run loop gives back: the share, and the notes already folded (a run on
/// one worker folds them as it goes).
struct Worked {
    share: Share,
    notes: Vec<BTreeMap<String, NoteStats>>,
    memory: Vec<(usize, f64)>,
}

struct Runner<'a> {
    graph: &'a CheckedGraph,
    opts: &'a RunOptions,
    source: Box<dyn FrameSource>,
    source_id: &'static str,
    nodes: Vec<Exec>,
    /// Per node, the value slots to drop once it has run (see [`release_plan`]).
    release: Vec<Vec<usize>>,
}

/// Per node, the value slots that no later node reads: a frame drops them as soon as
/// that node has run, so it holds only the values still to be read and a filter chain
/// costs two clouds at a time, not one per stage. The source's slot stays (every node
/// sees the source cloud, the evaluators match truth through it), and so do tapped ones.
fn release_plan(graph: &CheckedGraph, taps: &[Tap]) -> Vec<Vec<usize>> {
    let mut last = vec![None; graph.slots];
    for (k, n) in graph.nodes.iter().enumerate() {
        let read = n.inputs.iter().filter_map(|(_, s)| *s);
        for s in read.chain(n.outputs.iter().map(|o| o.2)) {
            last[s] = Some(k);
        }
    }
    let mut plan = vec![Vec::new(); graph.nodes.len()];
    for (s, k) in last.into_iter().enumerate().skip(1) {
        if let Some(k) = k
            && !taps.iter().any(|t| t.slot == s)
        {
            plan[k].push(s);
        }
    }
    plan
}

fn frame_label(info: &FrameInfo) -> String {
    match &info.path {
        Some(p) => format!("frame `{}` ({})", info.name, p.display()),
        None => format!("frame `{}`", info.name),
    }
}

impl<'a> Runner<'a> {
    fn new(
        graph: &'a CheckedGraph,
        registry: &Registry,
        opts: &'a RunOptions,
    ) -> Result<Self, RunError> {
        let spec = &graph.spec;
        let mut report = Report::default();
        let none = Json::Null;
        let upstream: Vec<Json> = graph.nodes.iter().map(|n| graph.upstream(&n.id)).collect();
        let ctx = |id: &'a str, upstream| build_context(graph, opts, id, upstream);
        let (source_id, source_loc) = match graph.mode {
            Mode::Run => (SOURCE_ID, spec.source.loc),
            Mode::Train => (
                TRAIN_ID,
                spec.train.as_ref().map_or(spec.source.loc, |t| t.loc),
            ),
        };
        let source = registry
            .get(&graph.source.plugin)
            .ok_or_else(|| format!("unknown source `{}`", graph.source.plugin))
            .and_then(|e| e.open(graph.source.params.clone(), &ctx(source_id, &none)));
        let source = match source {
            Ok(s) => Some(s),
            Err(e) => {
                let d = Diagnostic::new(
                    &spec.file,
                    source_loc,
                    format!("cannot open the source: {e}"),
                )
                .node(source_id, Some(&graph.source.plugin));
                report.push(d);
                None
            }
        };
        let mut nodes = Vec::new();
        for (n, up) in graph.nodes.iter().zip(&upstream) {
            let built = registry
                .get(&n.plugin)
                .ok_or_else(|| format!("unknown plugin `{}`", n.plugin))
                .and_then(|e| e.build(n.params.clone(), &ctx(&n.id, up)));
            match built {
                Ok(BuiltNode::Stateless(b)) => nodes.push(Exec::Stateless(b)),
                Ok(BuiltNode::Stateful(b)) => nodes.push(Exec::Stateful(Mutex::new((b, None)))),
                Err(e) => {
                    report.push(Diagnostic::new(&spec.file, n.loc, e).node(&n.id, Some(&n.plugin)))
                }
            }
        }
        match source {
            Some(source) if report.is_empty() => Ok(Runner {
                graph,
                opts,
                source,
                source_id,
                nodes,
                release: release_plan(graph, &opts.taps),
            }),
            _ => Err(RunError::Setup(report)),
        }
    }

    fn run(self, threads: usize) -> Result<RunSummary, RunError> {
        let frames = self.source.frames().to_vec();
        let all: Vec<usize> = (0..frames.len()).collect();
        let worked = self.process(&frames, &all, false)?;
        let memory = proc_status_mib("VmHWM:").map(|peak| MemoryStats {
            rss_mib: worked.memory.clone(),
            peak_rss_mib: peak,
        });
        self.finish(threads, worked.share, worked.notes, memory, None)
    }

    /// Runs the frames `todo` (indices into `frames`, in order) through the graph, in
    /// batches; `keep_notes` keeps every frame's notes for another worker to fold.
    fn process(
        &self,
        frames: &[FrameInfo],
        todo: &[usize],
        keep_notes: bool,
    ) -> Result<Worked, RunError> {
        let asked = todo.len();
        let todo: Vec<usize> = todo
            .iter()
            .copied()
            .filter(|&i| !(self.opts.resume && self.has_results(&frames[i])))
            .collect();
        let threads = rayon::current_num_threads();
        let mut w = Worked {
            share: Share {
                resumed: asked - todo.len(),
                frames: todo.len(),
                timings: vec![Vec::with_capacity(todo.len()); self.nodes.len() + 1],
                ..Share::default()
            },
            notes: vec![BTreeMap::new(); self.nodes.len()],
            memory: Vec::new(),
        };
        let total = todo.len();
        let (mut loaded, mut loaded_bytes) = (0usize, 0usize);
        let mut start = 0;
        while start < total {
            let frame_bytes = (loaded > 0).then(|| loaded_bytes / loaded);
            let end = (start + batch_len(threads, frame_bytes)).min(total);
            let mut states = self.load(frames, &todo[start..end], &mut w.share.timings[0])?;
            for st in &states {
                if let Some(Some(Value::Cloud(c))) = st.slots.first() {
                    loaded += 1;
                    loaded_bytes = loaded_bytes.saturating_add(c.byte_len());
                }
            }
            for (k, node) in self.nodes.iter().enumerate() {
                let cn = &self.graph.nodes[k];
                let results: Vec<Option<Result<f64, String>>> = match node {
                    Exec::Stateless(n) => states
                        .par_iter_mut()
                        .map(|st| {
                            st.skipped.is_none().then(|| {
                                self.step(cn, &frames[st.index], st, |ctx, inp| n.process(ctx, inp))
                            })
                        })
                        .collect(),
                    Exec::Stateful(m) => {
                        let mut guard = m.lock().map_err(|_| {
                            RunError::Failed(format!("node `{}` panicked earlier", cn.id))
                        })?;
                        let (n, last_seq) = &mut *guard;
                        let mut out = Vec::with_capacity(states.len());
                        for st in states.iter_mut() {
                            if st.skipped.is_some() {
                                out.push(None);
                                continue;
                            }
                            let info = &frames[st.index];
                            if last_seq.as_ref().is_some_and(|s| *s != info.sequence) {
                                n.reset();
                            }
                            *last_seq = Some(info.sequence.clone());
                            out.push(Some(
                                self.step(cn, info, st, |ctx, inp| n.process(ctx, inp)),
                            ));
                        }
                        out
                    }
                };
                // Frame order, so the error reported is the first frame's whatever the threads.
                for (st, r) in states.iter_mut().zip(results) {
                    match r {
                        None => {}
                        Some(Ok(ms)) => w.share.timings[k + 1].push((st.index, ms)),
                        Some(Err(e)) if cn.on_error == OnError::SkipFrame => {
                            tracing::warn!("skipping the frame: {e}");
                            let info = &frames[st.index];
                            st.skipped = Some(SkippedFrame {
                                frame: info.name.clone(),
                                sequence: info.sequence.clone(),
                                node: cn.id.clone(),
                                error: e,
                            });
                        }
                        Some(Err(e)) => return Err(RunError::Failed(e)),
                    }
                    for &s in &self.release[k] {
                        st.slots[s] = None;
                    }
                }
            }
            w.share.skipped.extend(
                states
                    .iter()
                    .filter_map(|st| st.skipped.clone().map(|s| (st.index, s))),
            );
            self.tap(frames, &states)?;
            let noted = states.iter().map(|st| (st.index, numbers(&st.notes)));
            if keep_notes {
                w.share.notes.extend(noted);
            } else {
                for (_, n) in noted {
                    fold_notes(&mut w.notes, &n);
                }
            }
            drop(states);
            if (end / MEMORY_EVERY > start / MEMORY_EVERY || end == total)
                && let Some(mib) = proc_status_mib("VmRSS:")
            {
                w.memory.push((end, mib));
            }
            start = end;
            if let Some(p) = &self.opts.progress {
                p(end, total);
            }
        }
        w.share.memory = w.memory.clone();
        Ok(w)
    }

    /// Whether every node that writes per-frame results has this frame's on disk (and
    /// there is at least one such node).
    fn has_results(&self, info: &FrameInfo) -> bool {
        let answers: Vec<bool> = self
            .nodes
            .iter()
            .filter_map(|n| match n {
                Exec::Stateless(n) => n.result_exists(info),
                Exec::Stateful(_) => None,
            })
            .collect();
        !answers.is_empty() && answers.iter().all(|&b| b)
    }

    fn load(
        &self,
        frames: &[FrameInfo],
        indices: &[usize],
        times: &mut Vec<(usize, f64)>,
    ) -> Result<Vec<FrameState>, RunError> {
        let seed = self.graph.spec.seed;
        let loaded: Vec<_> = indices
            .par_iter()
            .map(|&i| {
                let t = Instant::now();
                let f = self.source.load(i, frame_seed(seed, self.source_id, i));
                (i, f, t.elapsed().as_secs_f64() * 1e3)
            })
            .collect();
        let mut states = Vec::with_capacity(loaded.len());
        for (i, f, ms) in loaded {
            let f = f.map_err(|e| {
                RunError::Failed(format!(
                    "source `{}` failed on {}: {e}",
                    self.graph.source.plugin,
                    frame_label(&frames[i])
                ))
            })?;
            if let Err(e) = f.cloud.check_consistent() {
                return Err(RunError::Failed(format!(
                    "source `{}` gave an inconsistent cloud for {}: {e}",
                    self.graph.source.plugin,
                    frame_label(&frames[i])
                )));
            }
            times.push((i, ms));
            let mut slots = vec![None; self.graph.slots];
            slots[0] = Some(Value::from(f.cloud));
            states.push(FrameState {
                index: i,
                slots,
                truth: f.truth.map(Arc::new),
                timings: vec![(SOURCE_ID.to_string(), ms)],
                notes: vec![Metrics::new(); self.nodes.len()],
                skipped: None,
            });
        }
        Ok(states)
    }

    /// Hands every tapped value of the batch to its sink, frames in parallel.
    fn tap(&self, frames: &[FrameInfo], states: &[FrameState]) -> Result<(), RunError> {
        if self.opts.taps.is_empty() {
            return Ok(());
        }
        states.par_iter().try_for_each(|st| {
            for t in &self.opts.taps {
                if let Some(v) = st.slots.get(t.slot).and_then(Option::as_ref) {
                    (t.sink)(st.index, &frames[st.index], v).map_err(|e| {
                        let frame = frame_label(&frames[st.index]);
                        RunError::Failed(format!("--dump {} failed on {frame}: {e}", t.label))
                    })?;
                }
            }
            Ok(())
        })
    }

    /// Runs one node on one frame and stores its outputs; returns the time taken in ms.
    fn step<F>(
        &self,
        cn: &CheckedNode,
        info: &FrameInfo,
        st: &mut FrameState,
        f: F,
    ) -> Result<f64, String>
    where
        F: FnOnce(&FrameContext, &Inputs) -> Result<Outputs, NodeError>,
    {
        let spec = &self.graph.spec;
        let fail = |m: &str| {
            format!(
                "node `{}` ({}) failed on {}: {m}",
                cn.id,
                cn.plugin,
                frame_label(info)
            )
        };
        let inputs = Inputs {
            slots: cn
                .inputs
                .iter()
                .map(|(name, slot)| (*name, slot.and_then(|s| st.slots[s].as_ref())))
                .collect(),
        };
        let ctx = FrameContext {
            node_id: &cn.id,
            index: st.index,
            name: &info.name,
            sequence: &info.sequence,
            path: info.path.as_deref(),
            seed: frame_seed(spec.seed, &cn.id, st.index),
            truth: st.truth.as_deref(),
            source: match st.slots.first() {
                Some(Some(Value::Cloud(c))) => Some(c),
                _ => None,
            },
            classes: &spec.classes,
            out_dir: self.opts.out_dir.as_deref(),
            timings_ms: &st.timings,
        };
        let t = Instant::now();
        let out = f(&ctx, &inputs).map_err(|e| fail(&e.message))?;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        drop(inputs);
        for (name, _) in &out.values {
            if !cn.outputs.iter().any(|(n, _, _)| n == name) {
                return Err(fail(&format!(
                    "produced `{name}`, which is not one of its outputs"
                )));
            }
        }
        for (name, ty, slot) in &cn.outputs {
            match out.get(name) {
                Some(v) if v.port_type() == *ty => st.slots[*slot] = Some(v.clone()),
                Some(v) => {
                    return Err(fail(&format!(
                        "output `{name}` should be {ty} but is {}",
                        v.port_type()
                    )));
                }
                None => return Err(fail(&format!("did not produce its output `{name}`"))),
            }
        }
        st.timings.push((cn.id.clone(), ms));
        if let Some(k) = self.graph.nodes.iter().position(|n| n.id == cn.id) {
            st.notes[k] = out.notes;
        }
        Ok(ms)
    }

    fn finish(
        self,
        threads: usize,
        share: Share,
        notes: Vec<BTreeMap<String, NoteStats>>,
        memory: Option<MemoryStats>,
        workers: Option<usize>,
    ) -> Result<RunSummary, RunError> {
        let spec = &self.graph.spec;
        let frames = share.frames;
        let mut metrics = BTreeMap::new();
        for (k, node) in self.nodes.iter().enumerate() {
            let cn = &self.graph.nodes[k];
            let ctx = FinishContext {
                node_id: &cn.id,
                frames,
                classes: &spec.classes,
                out_dir: self.opts.out_dir.as_deref(),
            };
            let m = match node {
                Exec::Stateless(n) => n.finish(&ctx),
                Exec::Stateful(m) => match m.lock() {
                    Ok(mut g) => g.0.finish(&ctx),
                    Err(_) => Err(NodeError::new("panicked earlier")),
                },
            }
            .map_err(|e| {
                RunError::Failed(format!(
                    "node `{}` ({}) failed at the end of the stream: {}",
                    cn.id, cn.plugin, e.message
                ))
            })?;
            if let Some(m) = m {
                metrics.insert(cn.id.clone(), serde_json::to_value(m).unwrap_or(Json::Null));
            }
        }
        let mut stats = BTreeMap::new();
        let ids =
            std::iter::once(self.source_id).chain(self.graph.nodes.iter().map(|n| n.id.as_str()));
        for (id, mut t) in ids.zip(share.timings) {
            t.sort_by_key(|(i, _)| *i);
            let ms: Vec<f64> = t.into_iter().map(|(_, ms)| ms).collect();
            stats.insert(id.to_string(), TimingStats::of(&ms));
        }
        let summary = RunSummary {
            graph: spec.name.clone(),
            seed: spec.seed,
            frames,
            threads,
            metrics,
            timings: stats,
            frame_metrics: self
                .graph
                .nodes
                .iter()
                .zip(notes)
                .filter(|(_, n)| !n.is_empty())
                .map(|(cn, n)| (cn.id.clone(), n))
                .collect(),
            skipped: share.skipped.into_iter().map(|(_, s)| s).collect(),
            resumed: share.resumed,
            memory,
            workers,
        };
        let json = serde_json::to_value(&summary).unwrap_or(Json::Null);
        for (k, node) in self.nodes.iter().enumerate() {
            let r = match node {
                Exec::Stateless(n) => n.after_run(&json),
                Exec::Stateful(m) => match m.lock() {
                    Ok(mut g) => g.0.after_run(&json),
                    Err(_) => Err(NodeError::new("panicked earlier")),
                },
            };
            r.map_err(|e| {
                RunError::Failed(format!(
                    "node `{}` failed after the run: {}",
                    self.graph.nodes[k].id, e.message
                ))
            })?;
        }
        if let Some(dir) = &self.opts.out_dir {
            let path = dir.join("summary.json");
            let text = serde_json::to_string_pretty(&json).unwrap_or_default();
            crate::fsutil::write_atomic(&path, text.as_bytes())
                .map_err(|e| RunError::Failed(format!("cannot write {}: {e}", path.display())))?;
        }
        Ok(summary)
    }
}

#[cfg(test)]
mod tests {
    use super::{Tap, TimingStats, release_plan};
    use crate::plugin::Mode;
    use crate::registry::Registry;
    use std::sync::Arc;

    #[test]
    fn values_are_released_after_their_last_reader() {
        let text = "flow: 1\nname: wired\nseed: 3\nsource: {plugin: test.frames}\nnodes:\n  - {id: j, plugin: test.jitter, params: {amount_m: 0.01}}\n  - {id: s, plugin: test.split, in: j, params: {chunk: 5}}\n  - {id: k, plugin: test.join, in: {cloud: j.cloud, objects: s.objects}}\n  - {id: c, plugin: test.count, in: s.rest}\n";
        let mut registry = Registry::new();
        crate::testkit::register(&mut registry);
        let spec = crate::spec::parse(std::path::Path::new("g.yaml"), text).unwrap();
        let g = crate::check::check(spec, &registry, Mode::Run).unwrap();
        let slot = |r: &str| g.slot_of(r).unwrap();
        let sorted = |mut v: Vec<usize>| {
            v.sort_unstable();
            v
        };
        let plan = release_plan(&g, &[]);
        let after = |id: &str| plan[g.nodes.iter().position(|n| n.id == id).unwrap()].clone();
        assert_eq!(
            after("j"),
            Vec::<usize>::new(),
            "j's cloud is read by s and k"
        );
        assert_eq!(after("s"), Vec::<usize>::new());
        let read_by_k = [slot("j.cloud"), slot("s.objects"), slot("k.metrics")];
        assert_eq!(after("k"), sorted(read_by_k.to_vec()));
        assert_eq!(after("c"), sorted(vec![slot("s.rest"), slot("c.metrics")]));
        assert!(plan.iter().flatten().all(|&s| s != 0), "the source stays");
        let tap = Tap {
            label: "s.rest".into(),
            slot: slot("s.rest"),
            sink: Arc::new(|_, _, _| Ok(())),
        };
        let c = g.nodes.iter().position(|n| n.id == "c").unwrap();
        assert_eq!(release_plan(&g, &[tap])[c], vec![slot("c.metrics")]);
    }

    #[test]
    fn batches_shrink_for_large_frames_but_keep_every_thread_busy() {
        use super::{BATCH_BYTES, batch_len};
        assert_eq!(batch_len(2, None), 2);
        assert_eq!(
            batch_len(2, Some(460_000)),
            8,
            "a ToF frame: the usual batch"
        );
        assert_eq!(batch_len(16, Some(460_000)), 64);
        assert_eq!(batch_len(2, Some(BATCH_BYTES / 3)), 3);
        assert_eq!(batch_len(16, Some(12 << 20)), 21, "1 M points of x y z");
        assert_eq!(batch_len(2, Some(usize::MAX)), 2);
        assert_eq!(batch_len(0, Some(0)), 8);
    }

    #[test]
    fn timing_percentiles_use_nearest_rank() {
        let ms: Vec<f64> = (1..=20).map(f64::from).collect();
        let s = TimingStats::of(&ms);
        assert_eq!(
            (s.count, s.mean_ms, s.p50_ms, s.p95_ms),
            (20, 10.5, 10.0, 19.0)
        );
        assert_eq!(TimingStats::of(&[]).count, 0);
    }
}
