//! Command-line parsing and the subcommands.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use clap::{Parser, Subcommand};
use flow_core::check::{CheckedGraph, check};
use flow_core::diag::{Loc, Report};
use flow_core::plugin::FrameInfo;
use flow_core::plugin::Mode;
use flow_core::registry::{PluginInfo, Registry};
use flow_core::runtime::{RunError, RunOptions, RunSummary, Tap, run};
use flow_core::spec::{self, GraphSpec, SourceSpec};
use flow_core::svalue::{Entry, SKind, SValue};
use flow_core::value::Value;

/// Exit status of a run that failed on a frame.
pub(crate) const EXIT_FAILED: i32 = 1;
/// Exit status of a graph, file or command line that did not pass the checks.
pub(crate) const EXIT_INVALID: i32 = 2;

#[derive(Parser)]
#[command(
    name = "flow",
    version,
    about = "Graph runtime for 3-D perception pipelines"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Args, Clone)]
pub(crate) struct GraphArgs {
    /// The graph file (YAML, or RON with a `.ron` extension).
    pub graph: PathBuf,
    /// Override a parameter: `node.param=value` (`source.` and `train.` for the sources).
    #[arg(long = "set", value_name = "NODE.PARAM=VALUE")]
    pub set: Vec<String>,
    /// Read frames from a file or a folder of frames instead of the graph's source.
    #[arg(long, value_name = "PATH")]
    pub input: Option<PathBuf>,
    /// Ground truth folder (`NAME.gt.pcd`, `NAME.gt.json`, mirroring the input's sub-folders).
    #[arg(long, value_name = "DIR")]
    pub truth: Option<PathBuf>,
}

#[derive(clap::Args, Clone)]
pub(crate) struct ExecArgs {
    /// Write results and `summary.json` into this folder.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Worker threads (default: all cores).
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,
    /// Print count, mean, p50 and p95 time per node.
    #[arg(long)]
    pub profile: bool,
    /// Write every frame's value of a port to DIR (`--dump crop.cloud DIR`), as PCD.
    #[arg(long, num_args = 2, value_names = ["NODE.PORT", "DIR"])]
    pub dump: Vec<String>,
    /// Where learners keep their models by default.
    #[arg(long, value_name = "DIR", default_value = "models")]
    pub models: PathBuf,
    /// Skip the frames whose results are already written (after an interrupted run).
    #[arg(long)]
    pub resume: bool,
    /// Write a self-contained `DIR/index.html`: pictures of every stage, charts of the
    /// scores, time per node.
    #[arg(long, value_name = "DIR")]
    pub report: Option<PathBuf>,
    /// Frames pictured in the report.
    #[arg(long, value_name = "N", default_value_t = 3)]
    pub report_frames: usize,
}

#[derive(Subcommand)]
enum Command {
    /// Run a graph over its source (or `--input`).
    Run {
        #[command(flatten)]
        graph: GraphArgs,
        #[command(flatten)]
        exec: ExecArgs,
        #[command(flatten)]
        cluster: crate::cluster::ClusterArgs,
    },
    /// Run a graph on its `train` source (or `--input`): learners fit at the end and save.
    Train {
        #[command(flatten)]
        graph: GraphArgs,
        #[command(flatten)]
        exec: ExecArgs,
    },
    /// Train and test the graph with one node swapped per variant, over several trials,
    /// and report the scores side by side with Mann–Whitney U tests.
    Compare {
        #[command(flatten)]
        graph: GraphArgs,
        /// `NAME=NODE:PLUGIN[,param=value...]` (the `compare:` section of the file otherwise).
        #[arg(long = "variant", value_name = "NAME=NODE:PLUGIN[,K=V...]")]
        variants: Vec<String>,
        /// Trials per variant; each reseeds training only.
        #[arg(long)]
        trials: Option<usize>,
        /// Results folder (default `out/compare-<graph>`).
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Worker threads (default: all cores).
        #[arg(long, value_name = "N")]
        threads: Option<usize>,
        /// Write a self-contained `DIR/index.html` with a box plot of the trials per score.
        #[arg(long, value_name = "DIR")]
        report: Option<PathBuf>,
        #[command(flatten)]
        cluster: crate::cluster::ClusterArgs,
    },
    /// Run the graph at every point of a parameter grid on the same frames and tabulate
    /// the evaluators' scores.
    Sweep {
        #[command(flatten)]
        graph: GraphArgs,
        /// `NODE.PARAM=V1,V2,...` (the `sweep:` section of the file otherwise).
        #[arg(long = "grid", value_name = "NODE.PARAM=V1,V2,...")]
        grid: Vec<String>,
        /// Pair the grids' values up instead of taking every combination.
        #[arg(long)]
        zip: bool,
        /// Results folder (default `out/sweep-<graph>`).
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Worker threads (default: all cores).
        #[arg(long, value_name = "N")]
        threads: Option<usize>,
        /// Where learners keep their models by default.
        #[arg(long, value_name = "DIR", default_value = "models")]
        models: PathBuf,
        /// Write a self-contained `DIR/index.html` with each score against the points.
        #[arg(long, value_name = "DIR")]
        report: Option<PathBuf>,
        #[command(flatten)]
        cluster: crate::cluster::ClusterArgs,
    },
    /// Describe point-cloud files: format, fields, points, layout, bounds, viewpoint.
    Info {
        /// PCD, PLY or XYZ files.
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
    },
    /// Convert a point-cloud file; the output format follows OUT's extension.
    Convert {
        /// Input file (any readable format).
        input: PathBuf,
        /// Output file: .pcd, .ply, .xyz, .csv or .txt.
        output: PathBuf,
        /// PCD encoding (default binary).
        #[arg(long, value_enum)]
        data: Option<crate::files::DataArg>,
        /// Write PLY as ASCII.
        #[arg(long)]
        ascii: bool,
    },
    /// Check a graph without running it: every mistake, with file:line:column.
    Check {
        #[command(flatten)]
        graph: GraphArgs,
    },
    /// List plugins with their ports and parameters.
    Plugins {
        /// Only this plugin.
        name: Option<String>,
        /// Machine-readable output with the full parameter schemas.
        #[arg(long)]
        json: bool,
        /// The reference as Markdown (`flow plugins --markdown > docs/plugins.md`).
        #[arg(long, conflicts_with = "json")]
        markdown: bool,
    },
    /// Time an operation in-process and print JSON lines (to compare with peer tools).
    Bench {
        /// What to time.
        #[arg(value_enum)]
        op: crate::bench::BenchOp,
        /// The input file (`io`).
        file: Option<PathBuf>,
        /// JSON lines (`pointnet`; `io` always prints them).
        #[arg(long)]
        json: bool,
        /// Timed repetitions after one warm-up.
        #[arg(long, default_value_t = 7)]
        reps: usize,
    },
    /// Write a simulator's frames with ground truth (`NAME.pcd`, `NAME.gt.pcd`, `NAME.gt.json`).
    Sim {
        /// The simulator: `binpick` for `sim.binpick`, ...
        kind: String,
        /// Output folder; frames go to one sub-folder per sequence.
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Frames to write.
        #[arg(long, value_name = "N")]
        frames: Option<usize>,
        /// Seed every frame derives from.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// A simulator parameter: `param=value` (`stacking=piled`).
        #[arg(long = "set", value_name = "PARAM=VALUE")]
        set: Vec<String>,
    },
    /// Print a graph as Graphviz DOT or Mermaid.
    Graph {
        #[command(flatten)]
        graph: GraphArgs,
        /// Graphviz DOT.
        #[arg(long, conflicts_with = "mermaid")]
        dot: bool,
        /// Mermaid flowchart.
        #[arg(long)]
        mermaid: bool,
    },
}

/// Runs the CLI with the plugins of `registry`; returns the process exit status.
pub fn main_with(registry: Registry) -> i32 {
    // Before any worker thread exists; see `deep::memory` for why and what it measured.
    flow_plugins::deep::memory::share_one_arena();
    // Shared with timely's workers when a sweep or comparison is spread over them.
    let registry = Arc::new(registry);
    let _ = tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .try_init();
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() { EXIT_INVALID } else { 0 };
        }
    };
    match cli.command {
        Command::Run {
            graph,
            exec,
            cluster,
        } => cmd_run(&registry, &graph, exec, Mode::Run, &cluster),
        Command::Train { graph, exec } => cmd_run(
            &registry,
            &graph,
            exec,
            Mode::Train,
            &crate::cluster::ClusterArgs::default(),
        ),
        Command::Compare {
            graph,
            variants,
            trials,
            out,
            threads,
            report,
            cluster,
        } => crate::compare::cmd_compare(
            &registry,
            &graph,
            &variants,
            crate::compare::CompareOptions {
                trials,
                out,
                threads,
                report,
                cluster,
            },
        ),
        Command::Sweep {
            graph,
            grid,
            zip,
            out,
            threads,
            models,
            report,
            cluster,
        } => crate::sweep::cmd_sweep(
            &registry,
            &graph,
            &grid,
            crate::sweep::SweepOptions {
                zip,
                out,
                threads,
                models,
                report,
                cluster,
            },
        ),
        Command::Info { files, json } => crate::files::cmd_info(&files, json),
        Command::Sim {
            kind,
            out,
            frames,
            seed,
            set,
        } => crate::sim::cmd_sim(&registry, &kind, &out, frames, seed, &set),
        Command::Bench {
            op,
            file,
            reps,
            json,
        } => crate::bench::cmd_bench(op, file.as_deref(), reps, json),
        Command::Convert {
            input,
            output,
            data,
            ascii,
        } => crate::files::cmd_convert(&input, &output, data, ascii),
        Command::Check { graph } => match load_checked(&registry, &graph, Mode::Run) {
            Ok(g) => {
                println!(
                    "ok: graph `{}` ({}): source {}, {} nodes",
                    g.spec.name,
                    graph.graph.display(),
                    g.source.plugin,
                    g.nodes.len()
                );
                0
            }
            Err(code) => code,
        },
        Command::Plugins {
            name,
            json,
            markdown,
        } => {
            if markdown {
                print!("{}", plugins_markdown(&registry));
                0
            } else {
                cmd_plugins(&registry, name.as_deref(), json)
            }
        }
        Command::Graph {
            graph,
            dot,
            mermaid,
        } => match load_checked(&registry, &graph, Mode::Run) {
            Ok(g) => {
                print!(
                    "{}",
                    if mermaid && !dot {
                        to_mermaid(&g)
                    } else {
                        to_dot(&g)
                    }
                );
                0
            }
            Err(code) => code,
        },
    }
}

/// Loads, overrides and checks a graph; prints the report and returns the exit status on failure.
pub(crate) fn load_checked(
    registry: &Registry,
    args: &GraphArgs,
    mode: Mode,
) -> Result<CheckedGraph, i32> {
    load_swapped(registry, args, mode, &[])
}

/// [`load_checked`] with the plugins of some nodes replaced first (`(node, plugin)`; the
/// node's parameters are cleared, `--set` gives the new plugin's).
pub(crate) fn load_swapped(
    registry: &Registry,
    args: &GraphArgs,
    mode: Mode,
    swaps: &[(String, String)],
) -> Result<CheckedGraph, i32> {
    checked(registry, args, mode, swaps).map_err(|r| {
        eprintln!("{r}");
        EXIT_INVALID
    })
}

/// [`load_swapped`] without printing: the checked graph or the report.
pub(crate) fn checked(
    registry: &Registry,
    args: &GraphArgs,
    mode: Mode,
    swaps: &[(String, String)],
) -> Result<CheckedGraph, Report> {
    let mut spec = spec::load(&args.graph)?;
    for (node, plugin) in swaps {
        let Some(n) = spec.nodes.iter_mut().find(|n| &n.id == node) else {
            let ids: Vec<&str> = spec.nodes.iter().map(|n| n.id.as_str()).collect();
            let msg = format!(
                "no node `{node}` to swap; the nodes are: {}",
                ids.join(", ")
            );
            let mut r = Report::default();
            r.push(flow_core::diag::Diagnostic::new(
                &spec.file,
                Loc::default(),
                msg,
            ));
            return Err(r);
        };
        if &n.plugin != plugin {
            n.plugin = plugin.clone();
            n.params = SValue::new(SKind::Map(Vec::new()));
        }
    }
    let mut report = Report::default();
    for s in &args.set {
        if let Err(d) = spec.set(s) {
            report.push(*d);
        }
    }
    if let Some(input) = &args.input {
        replace_source(&mut spec, mode, input, args.truth.as_deref());
    } else if let Some(truth) = &args.truth {
        let source = if mode == Mode::Train {
            spec.train.as_ref()
        } else {
            Some(&spec.source)
        };
        let arg = format!(
            "{}.truth_dir={}",
            source_id(mode),
            absolute(truth).display()
        );
        if source.is_some_and(|s| s.plugin == "io.read") {
            if let Err(d) = spec.set(&arg) {
                report.push(*d);
            }
        } else {
            let text = flow_core::diag::SourceText::new("<command line>", "--truth");
            report.push(flow_core::diag::Diagnostic::new(
                &text,
                Loc::new(1, 1),
                "--truth needs --input, or a graph whose source is `io.read`",
            ));
        }
    }
    if !report.is_empty() {
        return Err(report);
    }
    check(spec, registry, mode)
}

fn source_id(mode: Mode) -> &'static str {
    match mode {
        Mode::Run => flow_core::check::SOURCE_ID,
        Mode::Train => flow_core::check::TRAIN_ID,
    }
}

/// A path from the command line made absolute, so it does not resolve against the graph's folder.
fn absolute(p: &Path) -> PathBuf {
    std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf())
}

/// `--input PATH [--truth DIR]`: frames come from `io.read` on that path.
fn replace_source(spec: &mut GraphSpec, mode: Mode, input: &Path, truth: Option<&Path>) {
    let entry = |key: &str, p: &Path| Entry {
        key: key.into(),
        loc: Loc::default(),
        value: SValue::new(SKind::Str(absolute(p).display().to_string())),
    };
    let mut params = vec![entry("path", input)];
    if let Some(t) = truth {
        params.push(entry("truth_dir", t));
    }
    let source = SourceSpec {
        plugin: "io.read".into(),
        plugin_loc: Loc::default(),
        params: SValue::new(SKind::Map(params)),
        loc: Loc::default(),
    };
    match mode {
        Mode::Run => spec.source = source,
        Mode::Train => {
            spec.train = Some(source);
            spec.train_from_input = true;
        }
    }
}

/// `--dump NODE.PORT DIR` pairs as runtime taps that write PCD files.
fn taps(graph: &CheckedGraph, dump: &[String]) -> Result<Vec<Tap>, String> {
    dump.chunks(2)
        .map(|pair| {
            let [label, dir] = pair else {
                return Err("--dump takes NODE.PORT DIR".to_string());
            };
            let slot = graph
                .slot_of(label)
                .map_err(|e| format!("--dump {label}: {e}"))?;
            let dir = PathBuf::from(dir);
            let sink = move |_: usize, info: &FrameInfo, v: &Value| -> Result<(), String> {
                let folder = dir.join(&info.sequence);
                std::fs::create_dir_all(&folder)
                    .map_err(|e| format!("cannot create {}: {e}", folder.display()))?;
                let path = folder.join(format!("{}.pcd", info.name));
                let cloud = match v {
                    Value::Cloud(c) => c.as_ref().clone(),
                    Value::Objects(o) => flow_plugins::io::results::labeled_cloud(o),
                    other => {
                        return Err(format!("cannot write {:?} as a cloud", other.port_type()));
                    }
                };
                flow_plugins::io::pcd::write_pcd(&path, &cloud, flow_plugins::io::PcdData::Binary)
                    .map_err(|e| e.to_string())
            };
            Ok(Tap {
                label: label.clone(),
                slot,
                sink: Arc::new(sink),
            })
        })
        .collect()
}

fn cmd_run(
    registry: &Arc<Registry>,
    args: &GraphArgs,
    exec: ExecArgs,
    mode: Mode,
    cluster: &crate::cluster::ClusterArgs,
) -> i32 {
    let graph = match load_checked(registry, args, mode) {
        Ok(g) => g,
        Err(code) => return code,
    };
    if cluster.processes.is_some_and(|n| n > 1) && exec.report.is_some() {
        eprintln!(
            "error: --report pictures frames from every worker and needs them in one process; use --workers without --processes, or no --report"
        );
        return EXIT_INVALID;
    }
    let mut taps = match taps(&graph, &exec.dump) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("error: {e}");
            return EXIT_INVALID;
        }
    };
    let report = exec
        .report
        .as_ref()
        .map(|_| crate::report::RunReport::new(&graph, exec.report_frames));
    if let Some(r) = &report {
        taps.extend(r.taps());
    }
    let threads = if cluster.enabled() {
        crate::cluster::unit_threads(cluster, exec.threads)
    } else {
        threads_or_all(exec.threads)
    };
    let opts = RunOptions {
        threads,
        out_dir: exec.out.clone(),
        taps,
        models_dir: exec.models.clone(),
        resume: exec.resume,
        ..RunOptions::default()
    };
    if mode == Mode::Run
        && let Err(code) = train_missing(registry, args, &graph, &opts)
    {
        return code;
    }
    let result = if cluster.enabled() {
        execute_spread(registry, graph.clone(), opts, cluster)
    } else {
        execute(registry, &graph, opts)
    };
    match result {
        Ok((summary, secs)) => {
            print_summary(&summary, secs, exec.profile);
            print!("{}", crate::experiment::score_table(&graph, &summary));
            if let Some(dir) = exec.out {
                eprintln!("flow: results in {}", dir.display());
            }
            if let (Some(r), Some(dir)) = (report, &exec.report) {
                match r.write(dir, &graph, &args.graph, &summary, secs) {
                    Ok(path) => eprintln!("flow: report in {}", path.display()),
                    Err(e) => {
                        eprintln!("error: {e}");
                        return EXIT_FAILED;
                    }
                }
            }
            0
        }
        Err(code) => code,
    }
}

/// The thread count asked for, or every core.
pub(crate) fn threads_or_all(threads: Option<usize>) -> usize {
    threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// Trains the graph on its `train` source when a learner's model is missing (`flow run`
/// on a fresh clone); says so on stderr.
pub(crate) fn train_missing(
    registry: &Registry,
    args: &GraphArgs,
    graph: &CheckedGraph,
    opts: &RunOptions,
) -> Result<(), i32> {
    let missing = flow_core::runtime::missing_models(graph, registry, opts);
    if missing.is_empty() {
        return Ok(());
    }
    for (id, path) in &missing {
        eprintln!(
            "flow: node `{id}` has no model at {}: training it first",
            path.display()
        );
    }
    if graph.spec.train.is_none() {
        eprintln!(
            "error: {}: the graph has no `train` source to train node `{}` from; add `train: {{plugin: ..., params: {{...}}}}` or give the node a model file",
            args.graph.display(),
            missing[0].0
        );
        return Err(EXIT_INVALID);
    }
    let (summary, secs) = train(registry, args, &[], opts)?;
    eprintln!("flow: trained on {} frames in {secs:.1} s", summary.frames);
    for (id, _) in &missing {
        if let Some(m) = summary.metrics.get(id) {
            eprintln!(
                "flow: {id}: {}",
                serde_json::to_string(m).unwrap_or_default()
            );
        }
    }
    Ok(())
}

/// `flow train` of `args`'s graph (its own `train` source, never `--input`) with these
/// plugin swaps, the threads, models folder and trial of `opts`.
pub(crate) fn train(
    registry: &Registry,
    args: &GraphArgs,
    swaps: &[(String, String)],
    opts: &RunOptions,
) -> Result<(RunSummary, f64), i32> {
    let train_args = GraphArgs {
        input: None,
        truth: None,
        ..args.clone()
    };
    let graph = load_swapped(registry, &train_args, Mode::Train, swaps)?;
    let train_opts = RunOptions {
        threads: opts.threads,
        models_dir: opts.models_dir.clone(),
        trial: opts.trial,
        ..RunOptions::default()
    };
    execute(registry, &graph, train_opts)
}

/// Runs a checked graph with a header line and a progress bar; the summary and seconds
/// taken, or the exit status after printing the error.
pub(crate) fn execute(
    registry: &Registry,
    graph: &CheckedGraph,
    mut opts: RunOptions,
) -> Result<(RunSummary, f64), i32> {
    let bar = progress_bar();
    opts.progress = bar.clone().map(|b| {
        Arc::new(move |done: usize, total: usize| {
            b.set_length(total as u64);
            b.set_position(done as u64);
        }) as Arc<flow_core::runtime::ProgressFn>
    });
    let verb = match graph.mode {
        Mode::Run => "run",
        Mode::Train => "train",
    };
    eprintln!(
        "flow {verb}: graph `{}` · source {} · seed {} · {} threads",
        graph.spec.name, graph.source.plugin, graph.spec.seed, opts.threads
    );
    let t = Instant::now();
    let result = run(graph, registry, &opts);
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    match result {
        Ok(summary) => Ok((summary, t.elapsed().as_secs_f64())),
        Err(e @ RunError::Setup(_)) => {
            eprintln!("{e}");
            Err(EXIT_INVALID)
        }
        Err(e) => {
            eprintln!("{e}");
            Err(EXIT_FAILED)
        }
    }
}

/// [`execute`] spread over timely workers: the summary on the process holding worker
/// 0; on the others the exit status (0) once their frames are done.
fn execute_spread(
    registry: &Arc<Registry>,
    graph: CheckedGraph,
    opts: RunOptions,
    cluster: &crate::cluster::ClusterArgs,
) -> Result<(RunSummary, f64), i32> {
    let threads = opts.threads;
    eprintln!(
        "flow run: graph `{}` · source {} · seed {} · {} workers here × {threads} threads{}",
        graph.spec.name,
        graph.source.plugin,
        graph.spec.seed,
        cluster.local_workers(),
        match (cluster.processes, cluster.process) {
            (Some(n), p) => format!(" · process {} of {n}", p.unwrap_or(0)),
            _ => String::new(),
        }
    );
    let t = Instant::now();
    let job = crate::cluster::Job { graph, opts };
    match crate::cluster::run_graph(cluster, job, Arc::clone(registry), threads) {
        Ok(Some(summary)) => Ok((summary, t.elapsed().as_secs_f64())),
        Ok(None) => {
            eprintln!("flow run: this process's frames are done; process 0 writes summary.json");
            Err(0)
        }
        Err((code, e)) => {
            eprintln!("error: {e}");
            Err(code)
        }
    }
}

/// A progress bar on stderr, or none when stderr is not a terminal.
fn progress_bar() -> Option<indicatif::ProgressBar> {
    if !std::io::stderr().is_terminal() {
        return None;
    }
    let b = indicatif::ProgressBar::new(0);
    if let Ok(style) =
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} frames {elapsed} (eta {eta})")
    {
        b.set_style(style);
    }
    Some(b)
}

/// A number for a table: whole numbers without decimals, others to four.
fn num(x: f64) -> String {
    if x.fract() == 0.0 && x.abs() < 1e15 {
        format!("{x:.0}")
    } else {
        format!("{x:.4}")
    }
}

pub(crate) fn print_summary(s: &RunSummary, secs: f64, profile: bool) {
    println!(
        "{} frames in {:.2} s ({} threads)",
        s.frames, secs, s.threads
    );
    if s.resumed > 0 {
        println!(
            "{} frames skipped: their results were already written (--resume)",
            s.resumed
        );
    }
    if !s.skipped.is_empty() {
        let n = s.skipped.len();
        println!(
            "{n} frame{} skipped (on_error: skip_frame), listed in summary.json:",
            if n == 1 { "" } else { "s" }
        );
        for f in s.skipped.iter().take(5) {
            println!("  {} at node `{}`: {}", f.frame, f.node, f.error);
        }
    }
    for (node, m) in &s.metrics {
        let line = serde_json::to_string(m).unwrap_or_default();
        if line.len() <= 240 {
            println!("{node}: {line}");
        } else {
            println!("{node}: {} bytes of metrics, in summary.json", line.len());
        }
    }
    for (node, notes) in &s.frame_metrics {
        let parts: Vec<String> = notes
            .iter()
            .map(|(k, n)| format!("{k} {} ({}–{})", num(n.mean), num(n.min), num(n.max)))
            .collect();
        println!("{node} per frame, mean (min–max): {}", parts.join(", "));
    }
    let per_node: Vec<String> = s
        .timings
        .iter()
        .map(|(node, t)| format!("{node} {:.2}", t.mean_ms))
        .collect();
    println!("mean ms per frame: {}", per_node.join(" · "));
    if profile {
        println!(
            "{:<24} {:>7} {:>10} {:>10} {:>10}",
            "node", "count", "mean ms", "p50 ms", "p95 ms"
        );
        for (node, t) in &s.timings {
            println!(
                "{:<24} {:>7} {:>10.3} {:>10.3} {:>10.3}",
                node, t.count, t.mean_ms, t.p50_ms, t.p95_ms
            );
        }
    }
}

/// The plugin reference in Markdown: every plugin but the engine's `test.*` helpers,
/// grouped by family, with ports and parameters.
fn plugins_markdown(registry: &Registry) -> String {
    let esc = |s: &str| s.replace('|', "\\|").replace('\n', " ");
    let mut s = String::from(
        "# Plugin reference\n\nGenerated by `flow plugins --markdown > docs/plugins.md`; a test fails when it is stale.\n",
    );
    let mut family = String::new();
    for p in registry.plugins().filter(|p| !p.name.starts_with("test.")) {
        let fam = p.name.split('.').next().unwrap_or_default();
        if fam != family {
            family = fam.to_string();
            s += &format!("\n## {family}\n");
        }
        let kind = match p.kind {
            flow_core::registry::PluginKind::Source => "source",
            flow_core::registry::PluginKind::Node if p.stateful => {
                "node, keeps state across frames"
            }
            flow_core::registry::PluginKind::Node => "node",
        };
        s += &format!("\n### `{}` ({kind})\n\n{}\n", p.name, p.doc);
        if !p.inputs.is_empty() || !p.outputs.is_empty() {
            s += "\n| port | direction | type | |\n|---|---|---|---|\n";
            for (dir, ports) in [("in", &p.inputs), ("out", &p.outputs)] {
                for port in ports.iter() {
                    let mut notes = Vec::new();
                    if port.default {
                        notes.push("default");
                    }
                    if dir == "in" && !port.required {
                        notes.push("optional");
                    }
                    let notes = if notes.is_empty() {
                        String::new()
                    } else {
                        format!(" ({})", notes.join(", "))
                    };
                    s += &format!(
                        "| `{}` | {dir} | {} | {}{notes} |\n",
                        port.name,
                        port.ty,
                        esc(port.doc)
                    );
                }
            }
        }
        if !p.params.is_empty() {
            s += "\n| parameter | type | default | range | unit | |\n|---|---|---|---|---|---|\n";
            for f in &p.params {
                let default = match &f.default {
                    Some(d) => format!("`{d}`"),
                    None if f.required => "required".to_string(),
                    None => String::new(),
                };
                let range = match (f.min, f.max) {
                    (Some(a), Some(b)) => format!("[{a}, {b}]"),
                    (Some(a), None) => format!("≥ {a}"),
                    (None, Some(b)) => format!("≤ {b}"),
                    _ => String::new(),
                };
                let doc = f.doc.split_whitespace().collect::<Vec<_>>().join(" ");
                s += &format!(
                    "| `{}` | {} | {default} | {range} | {} | {} |\n",
                    f.name,
                    esc(&f.ty),
                    f.unit.as_deref().unwrap_or(""),
                    esc(&doc)
                );
            }
        }
    }
    s
}

fn cmd_plugins(registry: &Registry, name: Option<&str>, json: bool) -> i32 {
    let list: Vec<&PluginInfo> = match name {
        Some(n) => match registry.info(n) {
            Some(p) => vec![p],
            None => {
                let hint = flow_core::diag::did_you_mean(n, registry.names())
                    .map_or(String::new(), |s| format!("; did you mean `{s}`?"));
                eprintln!("error: unknown plugin `{n}`{hint}");
                return EXIT_INVALID;
            }
        },
        None => registry.plugins().collect(),
    };
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&list).unwrap_or_default()
        );
        return 0;
    }
    for p in list {
        let state = if p.stateful {
            ", keeps state across frames"
        } else {
            ""
        };
        println!("{} ({:?}{state}): {}", p.name, p.kind, p.doc);
        for (title, ports) in [("in", &p.inputs), ("out", &p.outputs)] {
            for port in ports.iter() {
                let default = if port.default { " (default)" } else { "" };
                let opt = if title == "in" && !port.required {
                    " (optional)"
                } else {
                    ""
                };
                println!(
                    "  {title:<4}{}: {}{default}{opt} — {}",
                    port.name, port.ty, port.doc
                );
            }
        }
        for f in &p.params {
            let mut extra = Vec::new();
            if let Some(d) = &f.default {
                extra.push(format!("default {d}"));
            } else if f.required {
                extra.push("required".to_string());
            }
            match (f.min, f.max) {
                (Some(a), Some(b)) => extra.push(format!("range [{a}, {b}]")),
                (Some(a), None) => extra.push(format!("≥ {a}")),
                (None, Some(b)) => extra.push(format!("≤ {b}")),
                _ => {}
            }
            if let Some(u) = &f.unit {
                extra.push(format!("unit {u}"));
            }
            let doc = f.doc.split_whitespace().collect::<Vec<_>>().join(" ");
            let extra = if extra.is_empty() {
                String::new()
            } else {
                format!(" [{}]", extra.join(", "))
            };
            println!("  param {}: {}{extra} — {doc}", f.name, f.ty);
        }
    }
    0
}

fn edges(g: &CheckedGraph) -> Vec<(String, String, String)> {
    let mut producer = vec![(String::from("source"), String::from("cloud"))];
    for n in &g.nodes {
        for (port, _, slot) in &n.outputs {
            if producer.len() <= *slot {
                producer.resize(*slot + 1, (String::new(), String::new()));
            }
            producer[*slot] = (n.id.clone(), port.to_string());
        }
    }
    let mut out = Vec::new();
    for n in &g.nodes {
        for (port, slot) in &n.inputs {
            if let Some((from, fport)) = slot.and_then(|s| producer.get(s)) {
                out.push((from.clone(), n.id.clone(), format!("{fport}→{port}")));
            }
        }
    }
    out
}

fn to_dot(g: &CheckedGraph) -> String {
    let mut s = format!(
        "digraph \"{}\" {{\n  rankdir=TB;\n  node [shape=box];\n",
        g.spec.name
    );
    s += &format!(
        "  \"source\" [label=\"source\\n{}\", shape=ellipse];\n",
        g.source.plugin
    );
    for n in &g.nodes {
        s += &format!("  \"{}\" [label=\"{}\\n{}\"];\n", n.id, n.id, n.plugin);
    }
    for (a, b, l) in edges(g) {
        s += &format!("  \"{a}\" -> \"{b}\" [label=\"{l}\"];\n");
    }
    s + "}\n"
}

fn to_mermaid(g: &CheckedGraph) -> String {
    let id = |s: &str| s.replace(|c: char| !c.is_ascii_alphanumeric() && c != '_', "_");
    let mut s = String::from("flowchart TD\n");
    s += &format!("  source([\"source<br/>{}\"])\n", g.source.plugin);
    for n in &g.nodes {
        s += &format!("  {}[\"{}<br/>{}\"]\n", id(&n.id), n.id, n.plugin);
    }
    for (a, b, l) in edges(g) {
        s += &format!("  {} -->|{}| {}\n", id(&a), l, id(&b));
    }
    s
}
