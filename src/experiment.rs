//! What `flow compare` and `flow sweep` share: reading the scores of a run, choosing the
//! columns of a table, splitting list arguments, and writing the result file.

use std::collections::BTreeMap;
use std::path::Path;

use flow_core::check::CheckedGraph;
use flow_core::diag::{Loc, Report};
use flow_core::plugin::Mode;
use flow_core::registry::Registry;
use flow_core::runtime::RunSummary;
use flow_core::spec::GraphSpec;
use serde_json::Value as Json;

use crate::cli::{EXIT_INVALID, GraphArgs, checked};

/// One configuration a driver will run: its arguments (with every `--set`) and swaps.
pub(crate) type Setup = (GraphArgs, Vec<(String, String)>);

/// Checks every configuration of a comparison or sweep in `modes` before anything runs
/// (the engine's rule: no frame moves before the whole graph is checked). A problem with
/// a `--set node.param=value` that the file's own section made points at the file where
/// `locate(key, value, about_the_key)` finds it, not at the command line. Prints the
/// first failing configuration's report.
pub(crate) fn check_setups(
    registry: &Registry,
    spec: &GraphSpec,
    setups: &[Setup],
    modes: &[Mode],
    locate: impl Fn(&str, &str, bool) -> Option<Loc>,
) -> Result<(), i32> {
    for (args, swaps) in setups {
        for &mode in modes {
            // Training reads the graph's own `train` source, never `--input`.
            let args = match mode {
                Mode::Train => GraphArgs {
                    input: None,
                    truth: None,
                    ..args.clone()
                },
                Mode::Run => args.clone(),
            };
            if let Err(mut report) = checked(registry, &args, mode, swaps) {
                relocate(&mut report, spec, &locate);
                eprintln!("{report}");
                return Err(EXIT_INVALID);
            }
        }
    }
    Ok(())
}

fn relocate(
    report: &mut Report,
    spec: &GraphSpec,
    locate: &impl Fn(&str, &str, bool) -> Option<Loc>,
) {
    for d in &mut report.diagnostics {
        if d.source.path != Path::new("<command line>") {
            continue;
        }
        let text = d.source.clone();
        let set = text.text.strip_prefix("--set ").unwrap_or_default();
        let Some((key, value)) = set.split_once('=') else {
            continue;
        };
        let about_key = d.message.contains("unknown parameter") || d.message.contains("no node");
        if let Some(loc) = locate(key, value, about_key) {
            d.source = spec.file.clone();
            d.loc = loc;
            d.message = d.message.replace(&format!("`--set {set}`: "), "");
        }
    }
}

/// The numbers the evaluators (`evaluate.*` nodes) reported, flattened to
/// `node.key.subkey` (arrays left out: confusion matrices stay in the JSON).
pub fn scores(graph: &CheckedGraph, summary: &RunSummary) -> BTreeMap<String, f64> {
    let mut out = BTreeMap::new();
    for n in graph
        .nodes
        .iter()
        .filter(|n| n.plugin.starts_with("evaluate."))
    {
        if let Some(m) = summary.metrics.get(&n.id) {
            flatten(&n.id, m, &mut out);
        }
    }
    out
}

fn flatten(prefix: &str, v: &Json, out: &mut BTreeMap<String, f64>) {
    match v {
        Json::Number(x) => {
            if let Some(x) = x.as_f64() {
                out.insert(prefix.to_string(), x);
            }
        }
        Json::Object(m) => {
            for (k, v) in m {
                flatten(&format!("{prefix}.{k}"), v, out);
            }
        }
        _ => {}
    }
}

/// The score keys worth a column: accuracy, macro precision/recall/F1 and per-class F1
/// when present, else the evaluators' top-level numbers; at most `max`.
pub fn headline_keys(keys: &[&String], max: usize) -> Vec<String> {
    let rank = |k: &str| -> Option<usize> {
        // `node.rest`: what the evaluator called it.
        let rest = k.split_once('.').map_or(k, |(_, r)| r);
        match rest {
            "accuracy" | "classification_accuracy" => Some(0),
            "macro.f1" | "macro_f1" | "f1" => Some(1),
            "macro.precision" | "macro_precision" | "precision" => Some(2),
            "macro.recall" | "macro_recall" | "recall" => Some(3),
            "mean_iou" | "mean_best_iou" | "clustering_accuracy" | "ari" | "iou" | "mota" => {
                Some(4)
            }
            r if r.ends_with(".f1") => Some(5),
            r if !r.contains('.') => Some(6),
            _ => None,
        }
    };
    let mut ranked: Vec<(usize, &String)> = keys
        .iter()
        .filter_map(|k| rank(k).map(|r| (r, *k)))
        .collect();
    ranked.sort();
    ranked
        .into_iter()
        .take(max)
        .map(|(_, k)| k.clone())
        .collect()
}

/// Splits `a,b,[c,d]` at the commas outside brackets and quotes.
pub fn split_list(s: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut depth = 0i32;
    let mut quote: Option<char> = None;
    let mut cur = String::new();
    for c in s.chars() {
        match (quote, c) {
            (Some(q), c) if c == q => quote = None,
            (None, '"' | '\'') => quote = Some(c),
            (None, '[' | '{') => depth += 1,
            (None, ']' | '}') => depth -= 1,
            (None, ',') if depth == 0 => {
                out.push(cur.trim().to_string());
                cur.clear();
                continue;
            }
            _ => {}
        }
        cur.push(c);
    }
    if !cur.trim().is_empty() || !out.is_empty() {
        out.push(cur.trim().to_string());
    }
    out
}

/// A value of a `compare:`/`sweep:` section as `--set` text (JSON is YAML).
pub fn set_text(v: &Json) -> String {
    match v {
        Json::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// Writes `value` as pretty JSON to `dir/summary.json`, atomically.
pub fn write_summary(dir: &Path, value: &Json) -> Result<(), String> {
    let path = dir.join("summary.json");
    let text = serde_json::to_string_pretty(value).map_err(|e| e.to_string())?;
    flow_core::fsutil::write_atomic(&path, text.as_bytes())
        .map_err(|e| format!("cannot write {}: {e}", path.display()))
}

/// A score key without its node prefix, for a column head (`recognition.accuracy` →
/// `accuracy`).
pub fn short_key(k: &str) -> &str {
    k.split_once('.').map_or(k, |(_, r)| r)
}

/// A table cell: a number to four significant decimals.
pub fn cell(x: f64) -> String {
    if x.is_nan() {
        "–".to_string()
    } else if x.abs() >= 100.0 {
        format!("{x:.1}")
    } else {
        format!("{x:.4}")
    }
}

/// The evaluators' headline scores and per-class table of one run, for the terminal.
pub fn score_table(graph: &CheckedGraph, summary: &RunSummary) -> String {
    let mut out = String::new();
    for n in graph
        .nodes
        .iter()
        .filter(|n| n.plugin.starts_with("evaluate."))
    {
        let Some(m) = summary.metrics.get(&n.id) else {
            continue;
        };
        let mut flat = BTreeMap::new();
        flatten(&n.id, m, &mut flat);
        let keys: Vec<&String> = flat.keys().collect();
        let head = headline_keys(&keys, 8);
        out += &format!("{} ({})\n", n.id, n.plugin);
        for k in head.iter().filter(|k| !k.contains(".per_class.")) {
            out += &format!("  {:<28} {}\n", short_key(k), cell(flat[k]));
        }
        if let Some(pc) = m.get("per_class").and_then(Json::as_object) {
            out += &format!(
                "  {:<14} {:>9} {:>9} {:>9} {:>9}\n",
                "class", "precision", "recall", "f1", "support"
            );
            for (class, v) in pc {
                let f = |key: &str| v.get(key).and_then(Json::as_f64).map_or("–".into(), cell);
                out += &format!(
                    "  {class:<14} {:>9} {:>9} {:>9} {:>9}\n",
                    f("precision"),
                    f("recall"),
                    f("f1"),
                    f("support")
                );
            }
        }
    }
    if let Some(p) = graph.spec.sections.get("published") {
        out += &published_table(&p.to_json(), &scores(graph, summary));
    }
    out
}

/// The graph's `published: {study, scores: {node.key: value}}` next to ours.
fn published_table(section: &Json, ours: &BTreeMap<String, f64>) -> String {
    let study = section
        .get("study")
        .and_then(Json::as_str)
        .unwrap_or("published");
    let mut out = format!(
        "next to {study}\n  {:<36} {:>9} {:>9}\n",
        "score", "ours", "theirs"
    );
    let Some(theirs) = section.get("scores").and_then(Json::as_object) else {
        return out + "  (published.scores: expected a map of node.key → number)\n";
    };
    for (k, v) in theirs {
        let ours = ours.get(k).map_or("–".into(), |x| cell(*x));
        let theirs = v.as_f64().map_or("not a number".into(), cell);
        out += &format!("  {k:<36} {ours:>9} {theirs:>9}\n");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn published_figures_stand_next_to_ours() {
        let ours = BTreeMap::from([("box.iou".to_string(), 0.2)]);
        let t = published_table(
            &serde_json::json!({"study": "the study", "scores": {"box.iou": 0.103, "box.mpe": "x"}}),
            &ours,
        );
        assert!(t.starts_with("next to the study"), "{t}");
        assert!(
            t.contains("box.iou") && t.contains("0.2000") && t.contains("0.1030"),
            "{t}"
        );
        assert!(t.contains("–") && t.contains("not a number"), "{t}");
    }

    #[test]
    fn lists_split_outside_brackets() {
        assert_eq!(split_list("0.008,0.01, 0.012"), ["0.008", "0.01", "0.012"]);
        assert_eq!(split_list("[1, 2],[3,4]"), ["[1, 2]", "[3,4]"]);
        assert_eq!(split_list("'a,b',c"), ["'a,b'", "c"]);
        assert!(split_list("").is_empty());
    }

    #[test]
    fn headline_keys_put_accuracy_first() {
        let keys: Vec<String> = [
            "recog.per_class.tee.f1",
            "recog.macro.f1",
            "recog.accuracy",
            "recog.objects",
            "recog.per_class.tee.recall",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let refs: Vec<&String> = keys.iter().collect();
        let h = headline_keys(&refs, 4);
        assert_eq!(
            h,
            [
                "recog.accuracy",
                "recog.macro.f1",
                "recog.per_class.tee.f1",
                "recog.objects"
            ]
        );
    }
}
