//! The checker: a parsed [`GraphSpec`] against the registry → a runnable [`CheckedGraph`].
//!
//! Everything is checked before any frame moves, and every problem is reported:
//! unknown plugins, parameters (unknown, missing, mistyped, out of range), inputs
//! naming unknown nodes or ports, type mismatches on edges, duplicate ids, cycles and
//! unconnected required inputs.

use std::collections::HashMap;
use std::sync::Arc;

use petgraph::algo::toposort;
use petgraph::graph::DiGraph;
use serde_json::Value as Json;

use crate::diag::{Diagnostic, Loc, Report, SourceText, did_you_mean};
use crate::params::check_params;
use crate::plugin::{Mode, PortSpec};
use crate::registry::{PluginKind, Registry};
use crate::spec::{GraphSpec, InputSpec, PortRef, SourceSpec};
use crate::svalue::SValue;
use crate::value::PortType;

/// Id of the source node in a graph.
pub const SOURCE_ID: &str = "source";
/// Id of the training source.
pub const TRAIN_ID: &str = "train";

/// A checked node, ready to build.
#[derive(Clone, Debug)]
pub struct CheckedNode {
    /// Node id.
    pub id: String,
    /// Plugin name.
    pub plugin: String,
    /// Validated parameters.
    pub params: Json,
    /// Per input port: name and the value slot feeding it (`None` when unconnected).
    pub inputs: Vec<(&'static str, Option<usize>)>,
    /// Per output port: name, type and the value slot it fills.
    pub outputs: Vec<(&'static str, PortType, usize)>,
    /// What a failure on one frame does.
    pub on_error: crate::spec::OnError,
    /// Where the node stands in the file.
    pub loc: Loc,
}

/// A checked source.
#[derive(Clone, Debug)]
pub struct CheckedSource {
    /// Plugin name.
    pub plugin: String,
    /// Validated parameters.
    pub params: Json,
}

/// A graph that passed every check; nodes are in topological order.
#[derive(Clone, Debug)]
pub struct CheckedGraph {
    /// The graph as written (with overrides applied).
    pub spec: GraphSpec,
    /// Run or train.
    pub mode: Mode,
    /// The source feeding slot 0.
    pub source: CheckedSource,
    /// The nodes, producers before consumers.
    pub nodes: Vec<CheckedNode>,
    /// Number of value slots (source output plus every node output).
    pub slots: usize,
    /// The file's `train` source as `{plugin, params}` (what default model paths are keyed
    /// by, besides the nodes); `None` without one or when `--input` replaced it.
    pub training: Option<Json>,
}

impl CheckedGraph {
    /// Node `id` and the nodes it depends on, transitively, as `{id: {plugin, params}}`
    /// (sources excluded): the recipe a learner's model header records.
    pub fn upstream(&self, id: &str) -> Json {
        let mut needed = vec![false; self.nodes.len()];
        if let Some(k) = self.nodes.iter().position(|n| n.id == id) {
            needed[k] = true;
        }
        let producer = |slot: usize| {
            self.nodes
                .iter()
                .position(|n| n.outputs.iter().any(|(_, _, s)| *s == slot))
        };
        let Some(start) = self.nodes.iter().position(|n| n.id == id) else {
            return Json::Object(Default::default());
        };
        let mut stack = vec![start];
        while let Some(k) = stack.pop() {
            for slot in self.nodes[k].inputs.iter().filter_map(|(_, s)| *s) {
                if let Some(p) = producer(slot).filter(|&p| !needed[p]) {
                    needed[p] = true;
                    stack.push(p);
                }
            }
        }
        let mut map = serde_json::Map::new();
        for (n, _) in self.nodes.iter().zip(&needed).filter(|(_, k)| **k) {
            map.insert(
                n.id.clone(),
                serde_json::json!({"plugin": n.plugin, "params": n.params}),
            );
        }
        Json::Object(map)
    }
}

struct Ctx<'a> {
    spec: &'a GraphSpec,
    registry: &'a Registry,
    report: Report,
}

impl Ctx<'_> {
    /// The text a diagnostic about `node.field` points into (the command line for `--set`).
    fn text_for(&self, node: &str, field: &str) -> (&Arc<SourceText>, bool) {
        match self.spec.override_of(node, field) {
            Some(o) => (&o.text, true),
            None => (&self.spec.file, false),
        }
    }

    fn params(&mut self, node: &str, plugin: &str, params: &SValue) -> Option<Json> {
        let info = self.registry.info(plugin)?;
        let problems = check_params(&info.schema, params);
        let ok = problems.is_empty();
        for p in problems {
            let (text, cli) = self.text_for(node, &p.field);
            let loc = if cli { Loc::new(1, 7) } else { p.loc };
            let mut d = Diagnostic::new(text, loc, p.message)
                .node(node, Some(plugin))
                .field(&p.field);
            if let Some(h) = p.help {
                d = d.help(h);
            }
            self.report.push(d);
        }
        if !ok {
            return None;
        }
        let json = params.to_json();
        let json = if json.is_null() {
            Json::Object(Default::default())
        } else {
            json
        };
        let entry = self.registry.get(plugin)?;
        match entry.validate(json.clone()) {
            Ok(()) => Some(json),
            Err(issues) => {
                for (field, message) in issues {
                    let loc = field
                        .as_deref()
                        .and_then(|f| params.get(f))
                        .map_or(params.loc, |e| e.loc);
                    let mut d =
                        Diagnostic::new(&self.spec.file, loc, message).node(node, Some(plugin));
                    if let Some(f) = field {
                        d = d.field(f);
                    }
                    self.report.push(d);
                }
                None
            }
        }
    }

    /// Checks that `plugin` exists and is of the wanted kind.
    fn plugin(&mut self, node: &str, plugin: &str, loc: Loc, kind: PluginKind) -> bool {
        match self.registry.info(plugin) {
            Some(i) if i.kind == kind => true,
            Some(i) => {
                let what = |k| {
                    if k == PluginKind::Source {
                        "a source"
                    } else {
                        "a node plugin"
                    }
                };
                let msg = format!("`{plugin}` is {}, not {}", what(i.kind), what(kind));
                self.report.push(
                    Diagnostic::new(&self.spec.file, loc, msg)
                        .node(node, None)
                        .field("plugin"),
                );
                false
            }
            None => {
                let names: Vec<&str> = self
                    .registry
                    .plugins()
                    .filter(|p| p.kind == kind)
                    .map(|p| p.name)
                    .collect();
                let help = match did_you_mean(plugin, names.iter().copied()) {
                    Some(s) => format!("did you mean `{s}`?"),
                    None => "`flow plugins` lists them all".to_string(),
                };
                let msg = format!("unknown plugin `{plugin}`");
                self.report.push(
                    Diagnostic::new(&self.spec.file, loc, msg)
                        .node(node, None)
                        .field("plugin")
                        .help(help),
                );
                false
            }
        }
    }

    fn source(&mut self, id: &str, s: &SourceSpec) -> Option<CheckedSource> {
        if !self.plugin(id, &s.plugin, s.plugin_loc, PluginKind::Source) {
            return None;
        }
        let params = self.params(id, &s.plugin, &s.params)?;
        Some(CheckedSource {
            plugin: s.plugin.clone(),
            params,
        })
    }
}

/// Where a node's outputs live: the slot of its first output and its output ports.
struct Producer {
    first_slot: usize,
    outputs: Vec<PortSpec>,
}

/// Checks a graph for `mode`; on failure the report lists every problem in file order.
pub fn check(spec: GraphSpec, registry: &Registry, mode: Mode) -> Result<CheckedGraph, Report> {
    let mut cx = Ctx {
        spec: &spec,
        registry,
        report: Report::default(),
    };
    let source = match mode {
        Mode::Run => cx.source(SOURCE_ID, &spec.source),
        Mode::Train => match &spec.train {
            Some(t) => cx.source(TRAIN_ID, t),
            None => {
                let d = Diagnostic::new(
                    &spec.file,
                    spec.source.loc,
                    "the graph has no `train` source to train from",
                )
                .field(TRAIN_ID)
                .help("add `train: {plugin: ..., params: {...}}` next to `source`");
                cx.report.push(d);
                None
            }
        },
    };

    // Ids, plugins and parameters.
    let mut producers: HashMap<&str, Producer> = HashMap::new();
    let source_outputs = registry
        .info(&spec.source.plugin)
        .map(|_| vec![crate::plugin::SOURCE_PORT])
        .unwrap_or_default();
    producers.insert(
        SOURCE_ID,
        Producer {
            first_slot: 0,
            outputs: source_outputs,
        },
    );
    let mut slots = 1;
    let mut params: Vec<Option<Json>> = Vec::new();
    for n in &spec.nodes {
        if n.id == SOURCE_ID || n.id == TRAIN_ID {
            let d = Diagnostic::new(
                &spec.file,
                n.id_loc,
                format!("`{}` is reserved for the graph's source", n.id),
            )
            .node(&n.id, None)
            .field("id");
            cx.report.push(d);
        } else if producers.contains_key(n.id.as_str()) {
            let d = Diagnostic::new(
                &spec.file,
                n.id_loc,
                format!("duplicate node id `{}`", n.id),
            )
            .node(&n.id, Some(&n.plugin))
            .field("id")
            .help("every node needs its own id");
            cx.report.push(d);
        }
        let known = cx.plugin(&n.id, &n.plugin, n.plugin_loc, PluginKind::Node);
        params.push(if known {
            cx.params(&n.id, &n.plugin, &n.params)
        } else {
            None
        });
        if known && let Some(entry) = registry.get(&n.plugin) {
            let outputs = entry.port_specs().1.to_vec();
            let first_slot = slots;
            slots += outputs.len();
            producers.entry(n.id.as_str()).or_insert(Producer {
                first_slot,
                outputs,
            });
        }
    }

    // Wiring: resolve every input, check types, build the dependency graph.
    let mut dag: DiGraph<usize, ()> = DiGraph::new();
    let idx: Vec<_> = (0..spec.nodes.len()).map(|i| dag.add_node(i)).collect();
    // The node each id names: the first with it, as in `producers` (a duplicate or a
    // reserved id is reported above, and must not add edges of its own).
    let mut by_id: HashMap<&str, usize> = HashMap::new();
    for (i, n) in spec.nodes.iter().enumerate() {
        if n.id != SOURCE_ID && n.id != TRAIN_ID {
            by_id.entry(n.id.as_str()).or_insert(i);
        }
    }
    let mut wiring: Vec<Vec<(&'static str, Option<usize>)>> = Vec::new();
    for (i, n) in spec.nodes.iter().enumerate() {
        let Some(entry) = registry
            .get(&n.plugin)
            .filter(|e| e.info().kind == PluginKind::Node)
        else {
            wiring.push(Vec::new());
            continue;
        };
        let inputs = entry.port_specs().0;
        let mut wired: Vec<(&'static str, Option<usize>)> =
            inputs.iter().map(|p| (p.name, None)).collect();
        let mut unresolved = false;
        // A problem with this node's `in`.
        let in_err = |loc: Loc, msg: String| {
            Diagnostic::new(&spec.file, loc, msg)
                .node(&n.id, Some(&n.plugin))
                .field("in")
        };
        let mut connect =
            |port: &PortSpec,
             r: &PortRef,
             cx: &mut Ctx,
             wired: &mut Vec<(&'static str, Option<usize>)>| {
                let Some(prod) = producers.get(r.node.as_str()) else {
                    let ids =
                        std::iter::once(SOURCE_ID).chain(spec.nodes.iter().map(|n| n.id.as_str()));
                    let help = did_you_mean(&r.node, ids).map_or_else(
                        || "inputs name a node id, or `source`".to_string(),
                        |s| format!("did you mean `{s}`?"),
                    );
                    let msg = format!("input `{}` names unknown node `{}`", port.name, r.node);
                    cx.report.push(in_err(r.loc, msg).help(help));
                    return;
                };
                let out = match &r.port {
                    None => prod.outputs.first().map(|o| (0, o)),
                    Some(p) => prod.outputs.iter().enumerate().find(|(_, o)| o.name == p),
                };
                let Some((k, out)) = out else {
                    let have: Vec<String> = prod
                        .outputs
                        .iter()
                        .map(|o| format!("`{}` ({})", o.name, o.ty))
                        .collect();
                    let msg = format!(
                        "node `{}` has no output `{}`",
                        r.node,
                        r.port.as_deref().unwrap_or("")
                    );
                    let help = format!("its outputs are: {}", have.join(", "));
                    cx.report.push(in_err(r.loc, msg).help(help));
                    return;
                };
                if out.ty != port.ty {
                    let msg = format!(
                        "type mismatch on edge `{}.{}` → `{}.{}`: the output is {} but the input takes {}",
                        r.node, out.name, n.id, port.name, out.ty, port.ty
                    );
                    cx.report.push(in_err(r.loc, msg));
                    return;
                }
                if let Some(&j) = by_id.get(r.node.as_str()) {
                    dag.add_edge(idx[j], idx[i], ());
                }
                if let Some(w) = wired.iter_mut().find(|(name, _)| *name == port.name) {
                    w.1 = Some(prod.first_slot + k);
                }
            };
        match &n.inputs {
            Some(InputSpec::Default(r)) => match inputs.first() {
                Some(port) => connect(port, r, &mut cx, &mut wired),
                None => {
                    let msg = format!("`{}` takes no input", n.plugin);
                    cx.report.push(in_err(r.loc, msg));
                }
            },
            Some(InputSpec::Named(list)) => {
                for (name, loc, r) in list {
                    match inputs.iter().find(|p| p.name == name) {
                        Some(port) => connect(port, r, &mut cx, &mut wired),
                        None => {
                            let have: Vec<String> = inputs
                                .iter()
                                .map(|p| format!("`{}` ({})", p.name, p.ty))
                                .collect();
                            let msg = format!("`{}` has no input `{name}`", n.plugin);
                            let help = if have.is_empty() {
                                "it takes no input".to_string()
                            } else {
                                format!("its inputs are: {}", have.join(", "))
                            };
                            cx.report.push(in_err(*loc, msg).help(help));
                        }
                    }
                }
            }
            None => {
                // The previous node's default output (the source's for the first node).
                if let Some(port) = inputs.first() {
                    let prev = if i == 0 {
                        SOURCE_ID
                    } else {
                        spec.nodes[i - 1].id.as_str()
                    };
                    let r = PortRef {
                        node: prev.to_string(),
                        port: None,
                        loc: n.loc,
                    };
                    if producers.contains_key(prev) {
                        connect(port, &r, &mut cx, &mut wired);
                    } else {
                        // The previous node is already reported (unknown plugin): no second error.
                        unresolved = true;
                    }
                }
            }
        }
        for (p, (name, slot)) in inputs.iter().zip(&wired) {
            let reported = cx
                .report
                .diagnostics
                .iter()
                .any(|d| d.node.as_deref() == Some(&n.id) && d.field.as_deref() == Some("in"));
            if p.required && slot.is_none() && !reported && !unresolved {
                let msg = format!("required input `{name}` ({}) is not connected", p.ty);
                let help = format!("add `in: {{{name}: NODE.PORT}}`");
                cx.report.push(in_err(n.loc, msg).help(help));
            }
        }
        wiring.push(wired);
    }

    let order = match toposort(&dag, None) {
        Ok(order) => order.into_iter().map(|ix| dag[ix]).collect::<Vec<_>>(),
        Err(cycle) => {
            let n = &spec.nodes[dag[cycle.node_id()]];
            let msg = format!("the graph has a cycle through node `{}`", n.id);
            cx.report.push(
                Diagnostic::new(&spec.file, n.id_loc, msg)
                    .node(&n.id, Some(&n.plugin))
                    .field("in"),
            );
            Vec::new()
        }
    };

    let mut report = cx.report;
    let source = match source {
        Some(s) if report.is_empty() => s,
        _ => {
            report.sort();
            return Err(report);
        }
    };
    let nodes = order
        .into_iter()
        .map(|i| {
            let n = &spec.nodes[i];
            let prod = &producers[n.id.as_str()];
            CheckedNode {
                id: n.id.clone(),
                plugin: n.plugin.clone(),
                params: params[i].clone().unwrap_or(Json::Null),
                inputs: wiring[i].clone(),
                outputs: prod
                    .outputs
                    .iter()
                    .enumerate()
                    .map(|(k, o)| (o.name, o.ty, prod.first_slot + k))
                    .collect(),
                on_error: n.on_error,
                loc: n.loc,
            }
        })
        .collect();
    let training = match &spec.train {
        Some(t) if !spec.train_from_input => {
            Some(serde_json::json!({"plugin": t.plugin, "params": t.params.to_json()}))
        }
        _ => None,
    };
    Ok(CheckedGraph {
        spec,
        mode,
        source,
        nodes,
        slots,
        training,
    })
}

impl CheckedGraph {
    /// The value slot of `node.port` (`node` alone: its default output; `source`: the frames).
    pub fn slot_of(&self, reference: &str) -> Result<usize, String> {
        let (node, port) = match reference.split_once('.') {
            Some((n, p)) => (n, Some(p)),
            None => (reference, None),
        };
        if node == SOURCE_ID || node == TRAIN_ID {
            return match port {
                None | Some("cloud") => Ok(0),
                Some(p) => Err(format!("the source has no output `{p}`; it has `cloud`")),
            };
        }
        let Some(n) = self.nodes.iter().find(|n| n.id == node) else {
            let ids = self.nodes.iter().map(|n| n.id.as_str());
            let hint =
                did_you_mean(node, ids).map_or(String::new(), |s| format!("; did you mean `{s}`?"));
            return Err(format!("no node `{node}` in the graph{hint}"));
        };
        let out = match port {
            None => n.outputs.first(),
            Some(p) => n.outputs.iter().find(|(name, _, _)| *name == p),
        };
        out.map(|(_, _, slot)| *slot).ok_or_else(|| {
            let have: Vec<&str> = n.outputs.iter().map(|(name, _, _)| *name).collect();
            format!(
                "node `{node}` has no output `{}`; it has: {}",
                port.unwrap_or(""),
                have.join(", ")
            )
        })
    }
}
