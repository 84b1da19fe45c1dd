//! `flow compare`: the same graph with one node swapped per variant, each variant trained
//! on the graph's `train` source and tested on its `source` over several trials.
//!
//! Every variant sees the same frames and the same upstream results (frames and
//! per-frame seeds depend only on the graph seed); a trial reseeds the nodes' build
//! seeds, which only learners use, and trains into its own models folder. The table
//! gives the median and range over trials per variant; every pair of variants gets a
//! two-sided Mann–Whitney U test per headline score.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

use flow_core::check::CheckedGraph;
use flow_core::diag::{Diagnostic, Loc, Report, did_you_mean};
use flow_core::plugin::Mode;
use flow_core::registry::Registry;
use flow_core::runtime::{RunOptions, RunSummary};
use flow_core::spec::GraphSpec;
use serde_json::{Value as Json, json};

use crate::cli::{EXIT_INVALID, GraphArgs, execute, load_swapped, threads_or_all, train};
use crate::experiment::{
    Setup, cell, check_setups, headline_keys, scores, set_text, short_key, split_list,
    write_summary,
};
use crate::stats::{mann_whitney, median, quantile};

/// One variant: a name, the node it swaps, the plugin it puts there and its parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct Variant {
    /// Column name in the table.
    pub name: String,
    /// The node swapped.
    pub node: String,
    /// The plugin put there; `None` keeps the node's plugin.
    pub plugin: Option<String>,
    /// `param=value` pairs for the node.
    pub sets: Vec<String>,
}

/// Parses `NAME=NODE:PLUGIN[,param=value...]` (an empty plugin keeps the node's).
pub fn parse_variant(s: &str) -> Result<Variant, String> {
    let bad = || format!("--variant `{s}`: expected NAME=NODE:PLUGIN[,param=value...]");
    let (name, rest) = s.split_once('=').ok_or_else(bad)?;
    let (node, rest) = rest.split_once(':').ok_or_else(bad)?;
    let mut parts = split_list(rest).into_iter();
    let plugin = parts.next().unwrap_or_default();
    let sets: Vec<String> = parts.collect();
    if name.is_empty() || node.is_empty() || sets.iter().any(|p| !p.contains('=')) {
        return Err(bad());
    }
    Ok(Variant {
        name: name.to_string(),
        node: node.to_string(),
        plugin: (!plugin.is_empty()).then_some(plugin),
        sets,
    })
}

/// Reads `compare: {trials: N, variants: {name: {node, plugin, params: {...}}}}`.
pub fn from_section(section: &Json) -> Result<(Vec<Variant>, Option<usize>), String> {
    let trials = section
        .get("trials")
        .map(|t| {
            t.as_u64()
                .map(|t| t as usize)
                .ok_or("compare.trials: expected a whole number")
        })
        .transpose()?;
    let Some(vars) = section.get("variants").and_then(Json::as_object) else {
        return Err("compare.variants: expected a map of name → {node, plugin, params}".into());
    };
    let mut out = Vec::new();
    for (name, v) in vars {
        let node = v
            .get("node")
            .and_then(Json::as_str)
            .ok_or_else(|| format!("compare.variants.{name}.node: expected a node id"))?;
        let plugin = v.get("plugin").and_then(Json::as_str).map(str::to_string);
        let mut sets = Vec::new();
        if let Some(p) = v.get("params") {
            let m = p
                .as_object()
                .ok_or_else(|| format!("compare.variants.{name}.params: expected a map"))?;
            for (k, v) in m {
                sets.push(format!("{k}={}", set_text(v)));
            }
        }
        out.push(Variant {
            name: name.clone(),
            node: node.to_string(),
            plugin,
            sets,
        });
    }
    Ok((out, trials))
}

/// One trial of one variant.
#[derive(serde::Serialize, serde::Deserialize)]
struct Trial {
    scores: BTreeMap<String, f64>,
    metrics: Json,
    train_s: f64,
    infer_ms_per_object: f64,
}

/// Inference time per object of `node`: its total time over the objects it noted
/// (`objects` or `labelled` per frame), or per frame when it notes neither.
fn per_object_ms(summary: &RunSummary, node: &str) -> f64 {
    let Some(t) = summary.timings.get(node) else {
        return f64::NAN;
    };
    let total_ms = t.mean_ms * t.count as f64;
    let objects = summary
        .frame_metrics
        .get(node)
        .and_then(|m| m.get("objects").or_else(|| m.get("labelled")))
        .map(|n| n.mean * n.count as f64);
    match objects {
        Some(n) if n > 0.0 => total_ms / n,
        _ => t.mean_ms,
    }
}

/// Where and how `flow compare` runs.
pub struct CompareOptions {
    /// Trials per variant (the file's `compare.trials`, else 5).
    pub trials: Option<usize>,
    /// Results folder (default `out/compare-<graph>`).
    pub out: Option<PathBuf>,
    /// Worker threads (default: all cores).
    pub threads: Option<usize>,
    /// Folder of the HTML report, if one is wanted.
    pub report: Option<PathBuf>,
    /// Timely workers and processes, if the trials are spread over them.
    pub cluster: crate::cluster::ClusterArgs,
}

/// `flow compare`.
pub fn cmd_compare(
    registry: &Arc<Registry>,
    args: &GraphArgs,
    variants: &[String],
    o: CompareOptions,
) -> i32 {
    let CompareOptions {
        trials,
        out,
        threads,
        report: html,
        cluster,
    } = o;
    let spec = match flow_core::spec::load(&args.graph) {
        Ok(s) => s,
        Err(r) => {
            eprintln!("{r}");
            return EXIT_INVALID;
        }
    };
    let from_file = variants.is_empty();
    let parsed = if variants.is_empty() {
        match spec.sections.get("compare") {
            Some(sec) => from_section(&sec.to_json()),
            None => Err(format!(
                "{}: no --variant given and the graph has no `compare:` section",
                args.graph.display()
            )),
        }
    } else {
        variants
            .iter()
            .map(|v| parse_variant(v))
            .collect::<Result<Vec<_>, _>>()
            .map(|v| (v, None))
    };
    let (variants, file_trials) = match parsed {
        Ok(v) => v,
        Err(e) => {
            eprintln!("error: {e}");
            return EXIT_INVALID;
        }
    };
    if variants.len() < 2 {
        eprintln!("error: flow compare needs at least two variants");
        return EXIT_INVALID;
    }
    if let Err(code) = check_variants(registry, args, &spec, &variants, from_file) {
        return code;
    }
    let trials = trials.or(file_trials).unwrap_or(5).max(1);
    let out = out.unwrap_or_else(|| PathBuf::from(format!("out/compare-{}", spec.name)));
    let mut results: Vec<Vec<Trial>> = variants.iter().map(|_| Vec::new()).collect();
    if cluster.enabled() {
        match compare_spread(registry, args, &variants, trials, &out, threads, &cluster) {
            Ok(Some(r)) => results = r,
            Ok(None) => {
                eprintln!(
                    "flow compare: this process's frames are done; process 0 writes the table"
                );
                return 0;
            }
            Err(code) => return code,
        }
    } else {
        let threads = threads_or_all(threads);
        for t in 0..trials {
            for (v, res) in variants.iter().zip(results.iter_mut()) {
                eprintln!(
                    "flow compare: variant `{}`, trial {}/{trials}",
                    v.name,
                    t + 1
                );
                match run_trial(registry, args, v, t, &out, threads) {
                    Ok(r) => res.push(r),
                    Err(code) => return code,
                }
            }
        }
    }
    let report = report(&spec.name, &variants, &results, trials);
    print_table(&variants, &results, &report);
    if let Some(dir) = html {
        match crate::report::write_compare(&dir, &report) {
            Ok(path) => eprintln!("flow compare: report in {}", path.display()),
            Err(e) => {
                eprintln!("error: {e}");
                return crate::cli::EXIT_FAILED;
            }
        }
    }
    match write_summary(&out, &report) {
        Ok(()) => {
            eprintln!("flow compare: results in {}", out.display());
            0
        }
        Err(e) => {
            eprintln!("error: {e}");
            crate::cli::EXIT_FAILED
        }
    }
}

/// A trial of a variant, set up: the swapped graph and its `--set`s, and the run options
/// (results and models under `OUT/<variant>/trial<t>/`).
struct TrialSetup {
    args: GraphArgs,
    swaps: Vec<(String, String)>,
    graph: CheckedGraph,
    opts: RunOptions,
}

/// A variant's arguments and swap: its settings, then the command line's `--set` (the
/// user's last word).
fn setup(args: &GraphArgs, v: &Variant) -> Setup {
    let mut vargs = args.clone();
    vargs.set = v
        .sets
        .iter()
        .map(|s| format!("{}.{s}", v.node))
        .chain(args.set.iter().cloned())
        .collect();
    let swaps = v
        .plugin
        .iter()
        .map(|p| (v.node.clone(), p.clone()))
        .collect();
    (vargs, swaps)
}

/// Checks every variant, for training and testing, before the first trial; mistakes in
/// the file's `compare:` section point into the file.
fn check_variants(
    registry: &Registry,
    args: &GraphArgs,
    spec: &GraphSpec,
    variants: &[Variant],
    from_file: bool,
) -> Result<(), i32> {
    let section = spec
        .sections
        .get("compare")
        .filter(|_| from_file)
        .and_then(|s| s.get("variants"));
    let entry = |name: &str| section.and_then(|s| s.value.get(name));
    let mut report = Report::default();
    for v in variants {
        if !spec.nodes.iter().any(|n| n.id == v.node) {
            let ids: Vec<&str> = spec.nodes.iter().map(|n| n.id.as_str()).collect();
            let loc = entry(&v.name)
                .and_then(|e| e.value.get("node"))
                .map_or(Loc::default(), |e| e.value.loc);
            let help = did_you_mean(&v.node, ids.iter().copied()).map_or_else(
                || format!("the nodes are: {}", ids.join(", ")),
                |s| format!("did you mean `{s}`?"),
            );
            let msg = format!(
                "variant `{}` swaps node `{}`, which the graph does not have",
                v.name, v.node
            );
            report.push(
                Diagnostic::new(&spec.file, loc, msg)
                    .field("node")
                    .help(help),
            );
        }
    }
    if !report.is_empty() {
        eprintln!("{report}");
        return Err(EXIT_INVALID);
    }
    let setups: Vec<Setup> = variants.iter().map(|v| setup(args, v)).collect();
    let locate = |key: &str, value: &str, about_key: bool| {
        let (node, param) = key.split_once('.')?;
        variants.iter().filter(|v| v.node == node).find_map(|v| {
            let p = entry(&v.name)?.value.get("params")?.value.get(param)?;
            if about_key {
                Some(p.loc)
            } else {
                (set_text(&p.value.to_json()) == value).then_some(p.value.loc)
            }
        })
    };
    check_setups(registry, spec, &setups, &[Mode::Run, Mode::Train], locate)
}

fn setup_trial(
    registry: &Registry,
    args: &GraphArgs,
    v: &Variant,
    trial: usize,
    out: &std::path::Path,
    threads: usize,
) -> Result<TrialSetup, i32> {
    let (vargs, swaps) = setup(args, v);
    let dir = out.join(&v.name).join(format!("trial{trial}"));
    let opts = RunOptions {
        threads,
        out_dir: Some(dir.join("results")),
        models_dir: dir.join("models"),
        trial: trial as u64,
        ..RunOptions::default()
    };
    let graph = load_swapped(registry, &vargs, Mode::Run, &swaps)?;
    Ok(TrialSetup {
        args: vargs,
        swaps,
        graph,
        opts,
    })
}

/// Trains a trial's learners on the graph's `train` source; the seconds it took.
fn train_trial(registry: &Registry, s: &TrialSetup) -> Result<f64, i32> {
    Ok(train(registry, &s.args, &s.swaps, &s.opts)?.1)
}

/// A trial's result from its test run's summary.
fn trial_result(v: &Variant, graph: &CheckedGraph, summary: &RunSummary, train_s: f64) -> Trial {
    Trial {
        scores: scores(graph, summary),
        metrics: json!(summary.metrics),
        train_s,
        infer_ms_per_object: per_object_ms(summary, &v.node),
    }
}

fn run_trial(
    registry: &Registry,
    args: &GraphArgs,
    v: &Variant,
    trial: usize,
    out: &std::path::Path,
    threads: usize,
) -> Result<Trial, i32> {
    let s = setup_trial(registry, args, v, trial, out, threads)?;
    let train_s = train_trial(registry, &s)?;
    let (summary, _) = execute(registry, &s.graph, s.opts.clone())?;
    Ok(trial_result(v, &s.graph, &summary, train_s))
}

/// The comparison on timely workers, in two rounds: the (variant, trial) trainings are
/// the units of the first (unit k: trial k / nv of variant k mod nv), and every
/// (variant, trial, frame) of the test runs a unit of the second ([`run_jobs`]). The
/// results per variant on the process holding worker 0, `None` on the others.
///
/// [`run_jobs`]: crate::cluster::run_jobs
fn compare_spread(
    registry: &Arc<Registry>,
    args: &GraphArgs,
    variants: &[Variant],
    trials: usize,
    out: &std::path::Path,
    threads: Option<usize>,
    cluster: &crate::cluster::ClusterArgs,
) -> Result<Option<Vec<Vec<Trial>>>, i32> {
    let unit_threads = crate::cluster::unit_threads(cluster, threads);
    let nv = variants.len();
    let (reg, a, vs, o) = (
        Arc::clone(registry),
        args.clone(),
        Arc::new(variants.to_vec()),
        out.to_path_buf(),
    );
    let train_unit = move |k: usize| {
        let (t, v) = (k / nv, &vs[k % nv]);
        eprintln!(
            "flow compare: training variant `{}`, trial {}/{trials}",
            v.name,
            t + 1
        );
        let fail = |code| {
            format!(
                "variant `{}` trial {t} stopped (exit status {code})",
                v.name
            )
        };
        let s = setup_trial(&reg, &a, v, t, &o, unit_threads).map_err(fail)?;
        train_trial(&reg, &s)
            .map(|secs| secs.to_string())
            .map_err(fail)
    };
    if let Err(e) = crate::cluster::ClusterArgs::config_ok(cluster) {
        eprintln!("error: {e}");
        return Err(EXIT_INVALID);
    }
    let train_s = crate::cluster::run_units(cluster, trials * nv, train_unit).map_err(|e| {
        eprintln!("error: {e}");
        crate::cli::EXIT_FAILED
    })?;
    let mut jobs = Vec::with_capacity(trials * nv);
    let mut graphs = Vec::with_capacity(trials * nv);
    for k in 0..trials * nv {
        let s = setup_trial(registry, args, &variants[k % nv], k / nv, out, unit_threads)?;
        graphs.push(s.graph.clone());
        jobs.push(crate::cluster::Job {
            graph: s.graph,
            opts: s.opts,
        });
    }
    let summaries = crate::cluster::run_jobs(cluster, jobs, Arc::clone(registry), unit_threads)
        .map_err(|(code, e)| {
            eprintln!("error: {e}");
            code
        })?;
    let (Some(summaries), Some(train_s)) = (summaries, train_s) else {
        return Ok(None);
    };
    let mut results: Vec<Vec<Trial>> = variants.iter().map(|_| Vec::new()).collect();
    for (k, (graph, summary)) in graphs.iter().zip(&summaries).enumerate() {
        let secs = train_s[k].parse().unwrap_or(f64::NAN);
        results[k % nv].push(trial_result(&variants[k % nv], graph, summary, secs));
    }
    Ok(Some(results))
}

/// The score keys every variant has, headline ones first.
fn shown_keys(results: &[Vec<Trial>]) -> Vec<String> {
    let mut common: Option<Vec<String>> = None;
    for r in results.iter().flatten() {
        let keys: Vec<String> = r.scores.keys().cloned().collect();
        common = Some(match common {
            None => keys,
            Some(c) => c.into_iter().filter(|k| keys.contains(k)).collect(),
        });
    }
    let common = common.unwrap_or_default();
    let refs: Vec<&String> = common.iter().collect();
    headline_keys(&refs, 6)
}

fn spread(x: &[f64]) -> Json {
    json!({
        "median": median(x),
        "q25": quantile(x, 0.25),
        "q75": quantile(x, 0.75),
        "min": quantile(x, 0.0),
        "max": quantile(x, 1.0),
        "trials": x,
    })
}

fn report(graph: &str, variants: &[Variant], results: &[Vec<Trial>], trials: usize) -> Json {
    let keys = shown_keys(results);
    let mut vars = serde_json::Map::new();
    for (v, res) in variants.iter().zip(results) {
        let mut stats = serde_json::Map::new();
        let all: std::collections::BTreeSet<&String> =
            res.iter().flat_map(|r| r.scores.keys()).collect();
        for k in all {
            let x: Vec<f64> = res
                .iter()
                .filter_map(|r| r.scores.get(k).copied())
                .collect();
            stats.insert(k.clone(), spread(&x));
        }
        let train: Vec<f64> = res.iter().map(|r| r.train_s).collect();
        let infer: Vec<f64> = res.iter().map(|r| r.infer_ms_per_object).collect();
        vars.insert(
            v.name.clone(),
            json!({
                "node": v.node,
                "plugin": v.plugin,
                "params": v.sets,
                "scores": stats,
                "train_s": spread(&train),
                "inference_ms_per_object": spread(&infer),
                "metrics_per_trial": res.iter().map(|r| r.metrics.clone()).collect::<Vec<_>>(),
            }),
        );
    }
    let mut tests = Vec::new();
    for i in 0..variants.len() {
        for j in i + 1..variants.len() {
            for k in &keys {
                let a: Vec<f64> = results[i]
                    .iter()
                    .filter_map(|r| r.scores.get(k).copied())
                    .collect();
                let b: Vec<f64> = results[j]
                    .iter()
                    .filter_map(|r| r.scores.get(k).copied())
                    .collect();
                if let Some(t) = mann_whitney(&a, &b) {
                    tests.push(json!({
                        "a": variants[i].name, "b": variants[j].name, "score": k,
                        "u": t.u, "p": t.p, "exact": t.exact,
                    }));
                }
            }
        }
    }
    json!({"compare": {"graph": graph, "trials": trials, "scores": keys, "variants": vars, "mann_whitney": tests}})
}

fn print_table(variants: &[Variant], results: &[Vec<Trial>], report: &Json) {
    let keys = shown_keys(results);
    let mut head = format!("{:<14}", "variant");
    for k in &keys {
        head += &format!(" {:>24}", short_key(k));
    }
    head += &format!(" {:>14} {:>16}", "train s", "infer ms/object");
    println!("median (min–max) over trials\n{head}");
    for (v, res) in variants.iter().zip(results) {
        let mut line = format!("{:<14}", v.name);
        for k in &keys {
            let x: Vec<f64> = res
                .iter()
                .filter_map(|r| r.scores.get(k).copied())
                .collect();
            let s = format!(
                "{} ({}–{})",
                cell(median(&x)),
                cell(quantile(&x, 0.0)),
                cell(quantile(&x, 1.0))
            );
            line += &format!(" {s:>24}");
        }
        let train: Vec<f64> = res.iter().map(|r| r.train_s).collect();
        let infer: Vec<f64> = res.iter().map(|r| r.infer_ms_per_object).collect();
        line += &format!(" {:>14} {:>16}", cell(median(&train)), cell(median(&infer)));
        println!("{line}");
    }
    if let Some(tests) = report["compare"]["mann_whitney"].as_array() {
        println!("Mann–Whitney U (two-sided)");
        for t in tests {
            println!(
                "  {} vs {} on {}: U = {}, p = {:.4}{}",
                t["a"].as_str().unwrap_or_default(),
                t["b"].as_str().unwrap_or_default(),
                short_key(t["score"].as_str().unwrap_or_default()),
                t["u"],
                t["p"].as_f64().unwrap_or(f64::NAN),
                if t["exact"].as_bool() == Some(true) {
                    " (exact)"
                } else {
                    ""
                }
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn variants_parse_from_the_command_line_and_the_file() {
        let v = parse_variant("pn=classify:classify.pointnet,points=400,axes=[0,1]").unwrap();
        assert_eq!(v.name, "pn");
        assert_eq!(v.node, "classify");
        assert_eq!(v.plugin.as_deref(), Some("classify.pointnet"));
        assert_eq!(v.sets, ["points=400", "axes=[0,1]"]);
        let keep = parse_variant("deep=classify:,max_depth=4").unwrap();
        assert_eq!(keep.plugin, None);
        assert!(parse_variant("rf").is_err());
        assert!(parse_variant("rf=classify:x,novalue").is_err());
        let (vs, trials) = from_section(&json!({"trials": 3, "variants": {
            "rf": {"node": "classify", "plugin": "classify.random_forest", "params": {"n_trees": 50}},
            "db": {"node": "classify", "plugin": "classify.knn_database"}}}))
        .unwrap();
        assert_eq!(trials, Some(3));
        assert_eq!(vs.len(), 2);
        assert_eq!(vs[1].sets, ["n_trees=50"]);
        assert!(from_section(&json!({"variants": 3})).is_err());
    }
}
