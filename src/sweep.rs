//! `flow sweep`: the graph at every point of a parameter grid, on the same frames, with
//! one table of the evaluators' scores per point.
//!
//! A point whose settings change what a learner sees finds no model under its own hash
//! (see `flow_core::learn::model_path`) and is trained first, like `flow run` does.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use flow_core::check::CheckedGraph;
use flow_core::plugin::Mode;
use flow_core::registry::Registry;
use flow_core::runtime::{RunOptions, RunSummary};
use flow_core::svalue::{SKind, SValue};
use serde_json::{Value as Json, json};

use crate::cli::{EXIT_INVALID, GraphArgs, execute, load_checked, threads_or_all, train_missing};
use crate::experiment::{
    cell, headline_keys, scores, set_text, short_key, split_list, write_summary,
};

/// One axis of the grid: `node.param` and its values as `--set` text.
#[derive(Clone, Debug, PartialEq)]
pub struct Axis {
    /// `node.param`.
    pub key: String,
    /// The values, as YAML text.
    pub values: Vec<String>,
}

/// Parses `node.param=v1,v2,...`.
pub fn parse_axis(s: &str) -> Result<Axis, String> {
    let (key, values) = s
        .split_once('=')
        .filter(|(k, _)| k.contains('.'))
        .ok_or_else(|| format!("--grid `{s}`: expected NODE.PARAM=V1,V2,..."))?;
    let values = split_list(values);
    if values.is_empty() {
        return Err(format!("--grid `{s}`: no values"));
    }
    Ok(Axis {
        key: key.to_string(),
        values,
    })
}

/// Reads `sweep: {grid: {node.param: [values]}, zip: bool}`.
pub fn from_section(section: &Json) -> Result<(Vec<Axis>, bool), String> {
    let zip = section.get("zip").and_then(Json::as_bool).unwrap_or(false);
    let Some(grid) = section.get("grid").and_then(Json::as_object) else {
        return Err("sweep.grid: expected a map of node.param → [values]".into());
    };
    let mut axes = Vec::new();
    for (k, v) in grid {
        let values = match v {
            Json::Array(a) => a.iter().map(set_text).collect(),
            other => vec![set_text(other)],
        };
        axes.push(Axis {
            key: k.clone(),
            values,
        });
    }
    Ok((axes, zip))
}

/// Reads the optional `columns: {label: score key}` of a `sweep:` section: the scores
/// the table shows, in order, under these heads (headline scores otherwise).
pub fn columns_of(section: &Json) -> Result<Vec<(String, String)>, String> {
    match section.get("columns") {
        None => Ok(Vec::new()),
        Some(Json::Object(m)) => m
            .iter()
            .map(|(label, key)| match key.as_str() {
                Some(k) => Ok((label.clone(), k.to_string())),
                None => Err(format!(
                    "sweep.columns.{label}: expected a score key like `segmentation.f1`"
                )),
            })
            .collect(),
        Some(_) => Err("sweep.columns: expected a map of column label → score key".into()),
    }
}

/// The keys of the section's map `name` as the file writes them (its JSON form sorts
/// them).
fn file_order(section: &SValue, name: &str) -> Vec<String> {
    match section.get(name).map(|e| &e.value.kind) {
        Some(SKind::Map(entries)) => entries.iter().map(|e| e.key.clone()).collect(),
        _ => Vec::new(),
    }
}

/// Sorts `items` by the position of their key in `order`.
fn in_file_order<T>(items: &mut [T], key: impl Fn(&T) -> &String, order: &[String]) {
    items.sort_by_key(|t| order.iter().position(|k| k == key(t)).unwrap_or(usize::MAX));
}

/// The points of the grid: every combination (first axis outermost), or the values
/// paired up when `zip` (all axes must then have as many values).
pub fn points(axes: &[Axis], zip: bool) -> Result<Vec<Vec<(String, String)>>, String> {
    if zip {
        let n = axes.first().map_or(0, |a| a.values.len());
        if let Some(a) = axes.iter().find(|a| a.values.len() != n) {
            return Err(format!(
                "--zip: `{}` has {} values, `{}` has {n}",
                a.key,
                a.values.len(),
                axes[0].key
            ));
        }
        return Ok((0..n)
            .map(|i| {
                axes.iter()
                    .map(|a| (a.key.clone(), a.values[i].clone()))
                    .collect()
            })
            .collect());
    }
    let mut out: Vec<Vec<(String, String)>> = vec![Vec::new()];
    for a in axes {
        out = out
            .into_iter()
            .flat_map(|p| {
                a.values.iter().map(move |v| {
                    let mut q = p.clone();
                    q.push((a.key.clone(), v.clone()));
                    q
                })
            })
            .collect();
    }
    Ok(out)
}

/// Where and how `flow sweep` runs.
pub struct SweepOptions {
    /// Pair the axes' values up instead of taking every combination.
    pub zip: bool,
    /// Results folder (default `out/sweep-<graph>`).
    pub out: Option<PathBuf>,
    /// Worker threads (default: all cores).
    pub threads: Option<usize>,
    /// Where learners keep their models.
    pub models: PathBuf,
    /// Folder of the HTML report, if one is wanted.
    pub report: Option<PathBuf>,
    /// Timely workers and processes, if the points are spread over them.
    pub cluster: crate::cluster::ClusterArgs,
}

/// `flow sweep`.
pub fn cmd_sweep(
    registry: &Arc<Registry>,
    args: &GraphArgs,
    grid: &[String],
    o: SweepOptions,
) -> i32 {
    let SweepOptions {
        zip,
        out,
        threads,
        models,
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
    let parsed = if grid.is_empty() {
        match spec.sections.get("sweep") {
            Some(sec) => from_section(&sec.to_json()).map(|(mut a, z)| {
                in_file_order(&mut a, |x| &x.key, &file_order(sec, "grid"));
                (a, z || zip)
            }),
            None => Err(format!(
                "{}: no --grid given and the graph has no `sweep:` section",
                args.graph.display()
            )),
        }
    } else {
        grid.iter()
            .map(|g| parse_axis(g))
            .collect::<Result<Vec<_>, _>>()
            .map(|a| (a, zip))
    };
    let columns = match spec
        .sections
        .get("sweep")
        .map(|sec| (sec, columns_of(&sec.to_json())))
    {
        Some((_, Err(e))) => {
            eprintln!("error: {}: {e}", args.graph.display());
            return EXIT_INVALID;
        }
        Some((sec, Ok(mut c))) => {
            in_file_order(&mut c, |x| &x.0, &file_order(sec, "columns"));
            c
        }
        None => Vec::new(),
    };
    let grid_points = parsed.and_then(|(axes, zip)| points(&axes, zip).map(|p| (axes, p)));
    let (axes, grid_points) = match grid_points {
        Ok(p) => p,
        Err(e) => {
            eprintln!("error: {e}");
            return EXIT_INVALID;
        }
    };
    // Every point checked before the first runs; the grid's mistakes point into the file.
    let setups: Vec<crate::experiment::Setup> = grid_points
        .iter()
        .map(|point| {
            let mut pargs = args.clone();
            pargs
                .set
                .extend(point.iter().map(|(a, v)| format!("{a}={v}")));
            (pargs, Vec::new())
        })
        .collect();
    let modes: &[Mode] = if spec.train.is_some() {
        &[Mode::Run, Mode::Train]
    } else {
        &[Mode::Run]
    };
    let file_grid = spec
        .sections
        .get("sweep")
        .filter(|_| grid.is_empty())
        .and_then(|sec| sec.get("grid"));
    let locate = |key: &str, value: &str, about_key: bool| {
        let entry = file_grid?.value.get(key)?;
        if about_key {
            return Some(entry.loc);
        }
        match &entry.value.kind {
            SKind::Seq(items) => items
                .iter()
                .find(|i| set_text(&i.to_json()) == value)
                .map_or(Some(entry.loc), |i| Some(i.loc)),
            _ => Some(entry.value.loc),
        }
    };
    if let Err(code) = crate::experiment::check_setups(registry, &spec, &setups, modes, locate) {
        return code;
    }
    let out = out.unwrap_or_else(|| PathBuf::from(format!("out/sweep-{}", spec.name)));
    let rows: Vec<Json> = if cluster.enabled() {
        // Every (point, frame) is a unit; each worker's runs share the cores of its process.
        let unit_threads = crate::cluster::unit_threads(&cluster, threads);
        let n = grid_points.len();
        let mut jobs = Vec::with_capacity(n);
        for (k, point) in grid_points.iter().enumerate() {
            match point_job(registry, args, (k, n), point, &out, unit_threads, &models) {
                Ok((graph, opts)) => jobs.push(crate::cluster::Job { graph, opts }),
                Err(code) => return code,
            }
        }
        let graphs: Vec<_> = jobs.iter().map(|j| j.graph.clone()).collect();
        match crate::cluster::run_jobs(&cluster, jobs, Arc::clone(registry), unit_threads) {
            Ok(Some(summaries)) => graphs
                .iter()
                .zip(&grid_points)
                .zip(&summaries)
                .map(|((g, point), s)| point_row(g, point, s, busy_seconds(s)))
                .collect(),
            Ok(None) => {
                eprintln!("flow sweep: this process's frames are done; process 0 writes the table");
                return 0;
            }
            Err((code, e)) => {
                eprintln!("error: {e}");
                return code;
            }
        }
    } else {
        let threads = threads_or_all(threads);
        let mut rows = Vec::new();
        for (k, point) in grid_points.iter().enumerate() {
            match sweep_point(
                registry,
                args,
                (k, grid_points.len()),
                point,
                &out,
                threads,
                &models,
            ) {
                Ok(row) => rows.push(row),
                Err(code) => return code,
            }
        }
        rows
    };
    let report = json!({"sweep": {
        "graph": spec.name,
        "grid": axes.iter().map(|a| (a.key.clone(), json!(a.values))).collect::<serde_json::Map<_, _>>(),
        "zip": zip,
        "points": rows,
    }});
    let columns = if columns.is_empty() {
        headline_columns(&report)
    } else {
        columns
    };
    print_table(&axes, &report, &columns);
    if let Some(dir) = html {
        match crate::report::write_sweep(
            &dir,
            &report,
            &axes.iter().map(|a| a.key.clone()).collect::<Vec<_>>(),
            &columns,
        ) {
            Ok(path) => eprintln!("flow sweep: report in {}", path.display()),
            Err(e) => {
                eprintln!("error: {e}");
                return crate::cli::EXIT_FAILED;
            }
        }
    }
    match write_summary(&out, &report) {
        Ok(()) => {
            eprintln!("flow sweep: results in {}", out.display());
            0
        }
        Err(e) => {
            eprintln!("error: {e}");
            crate::cli::EXIT_FAILED
        }
    }
}

/// The headline scores of the first point, headed by their short names.
fn headline_columns(report: &Json) -> Vec<(String, String)> {
    let keys: Vec<String> = report["sweep"]["points"][0]["scores"]
        .as_object()
        .map(|m| m.keys().cloned().collect())
        .unwrap_or_default();
    let refs: Vec<&String> = keys.iter().collect();
    headline_keys(&refs, 6)
        .into_iter()
        .map(|k| (short_key(&k).to_string(), k))
        .collect()
}

/// The checked graph and run options of point `k` of `n`, its model trained if missing.
fn point_job(
    registry: &Registry,
    args: &GraphArgs,
    (k, n): (usize, usize),
    point: &[(String, String)],
    out: &Path,
    threads: usize,
    models: &Path,
) -> Result<(CheckedGraph, RunOptions), i32> {
    let label: Vec<String> = point.iter().map(|(a, v)| format!("{a}={v}")).collect();
    eprintln!("flow sweep: point {}/{n}: {}", k + 1, label.join(" "));
    let mut pargs = args.clone();
    pargs.set.extend(label.iter().cloned());
    let graph = load_checked(registry, &pargs, Mode::Run)?;
    let opts = RunOptions {
        threads,
        out_dir: Some(out.join(format!("point{k:03}"))),
        models_dir: models.to_path_buf(),
        ..RunOptions::default()
    };
    train_missing(registry, &pargs, &graph, &opts)?;
    Ok((graph, opts))
}

/// Runs point `k` of `n` of the sweep; its row of the table.
fn sweep_point(
    registry: &Registry,
    args: &GraphArgs,
    at: (usize, usize),
    point: &[(String, String)],
    out: &Path,
    threads: usize,
    models: &Path,
) -> Result<Json, i32> {
    let (graph, opts) = point_job(registry, args, at, point, out, threads, models)?;
    let (summary, secs) = execute(registry, &graph, opts)?;
    Ok(point_row(&graph, point, &summary, secs))
}

/// Seconds a spread point's frames took, summed over the workers (source and nodes).
fn busy_seconds(s: &RunSummary) -> f64 {
    s.timings
        .values()
        .map(|t| t.mean_ms * t.count as f64)
        .sum::<f64>()
        / 1e3
}

/// A point's row of the table: its settings, scores, the swept nodes' per-frame means.
fn point_row(
    graph: &CheckedGraph,
    point: &[(String, String)],
    summary: &RunSummary,
    secs: f64,
) -> Json {
    // The swept nodes' own per-frame numbers (clusters found, ...) ride along.
    let mut notes = serde_json::Map::new();
    for (key, _) in point {
        let node = key.split('.').next().unwrap_or_default();
        if let Some(m) = summary.frame_metrics.get(node) {
            for (n, s) in m {
                notes.insert(format!("{node}.{n}"), json!(s.mean));
            }
        }
    }
    json!({
        "set": point.iter().map(|(a, v)| (a.clone(), json!(v))).collect::<serde_json::Map<_, _>>(),
        "scores": scores(graph, summary),
        "frame_means": notes,
        "seconds": secs,
        "frames": summary.frames,
    })
}

/// Prints the table: a row per point, the axes then the score columns.
fn print_table(axes: &[Axis], report: &Json, columns: &[(String, String)]) {
    let rows = report["sweep"]["points"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    let mut note_keys: Vec<String> = rows
        .first()
        .and_then(|r| r["frame_means"].as_object())
        .map(|m| m.keys().cloned().collect())
        .unwrap_or_default();
    note_keys.truncate(3);
    let width = |h: &str| h.chars().count().max(10);
    let mut head = String::new();
    for a in axes {
        head += &format!(" {:>w$}", a.key, w = width(&a.key));
    }
    for (label, _) in columns {
        head += &format!(" {label:>w$}", w = width(label));
    }
    for k in &note_keys {
        head += &format!(" {k:>w$}", w = width(k));
    }
    println!("{head}");
    for r in &rows {
        let mut line = String::new();
        for a in axes {
            let v = r["set"][&a.key].as_str().unwrap_or_default();
            line += &format!(" {v:>w$}", w = width(&a.key));
        }
        for (label, k) in columns {
            let v = cell(r["scores"][k].as_f64().unwrap_or(f64::NAN));
            line += &format!(" {v:>w$}", w = width(label));
        }
        for k in &note_keys {
            let v = cell(r["frame_means"][k].as_f64().unwrap_or(f64::NAN));
            line += &format!(" {v:>w$}", w = width(k));
        }
        println!("{line}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grids_make_products_or_zips() {
        let a = parse_axis("objects.eps_m=0.008,0.01").unwrap();
        let b = parse_axis("objects.min_points=40,50").unwrap();
        let p = points(&[a.clone(), b.clone()], false).unwrap();
        assert_eq!(p.len(), 4);
        assert_eq!(
            p[1],
            vec![
                ("objects.eps_m".to_string(), "0.008".to_string()),
                ("objects.min_points".to_string(), "50".to_string())
            ]
        );
        let z = points(&[a.clone(), b], true).unwrap();
        assert_eq!(z.len(), 2);
        assert_eq!(z[1][1].1, "50");
        let c = parse_axis("source.stacking=piled").unwrap();
        assert!(points(&[a, c], true).is_err());
        assert!(parse_axis("eps=1,2").is_err());
        let (axes, zip) =
            from_section(&json!({"grid": {"objects.eps_m": [0.008, 0.01]}, "zip": true})).unwrap();
        assert!(zip);
        assert_eq!(axes[0].values, ["0.008", "0.01"]);
    }
}
