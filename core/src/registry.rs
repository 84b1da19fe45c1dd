//! The registry: plugin name → plugin, filled by each plugin crate's `register`.

use std::collections::BTreeMap;
use std::sync::Arc;

use serde::Serialize;
use serde_json::Value as Json;

use crate::params::{ParamField, fields, schema_of};
use crate::plugin::{
    BuildContext, BuiltNode, FrameSource, Params, Plugin, PortSpec, SOURCE_PORT, Source,
};

/// Whether a plugin is a node or a source of frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum PluginKind {
    /// Processes frames.
    Node,
    /// Produces frames.
    Source,
}

/// A port as listed by `flow plugins`.
#[derive(Clone, Debug, Serialize)]
pub struct PortInfo {
    /// Port name.
    pub name: &'static str,
    /// Port type.
    #[serde(rename = "type")]
    pub ty: String,
    /// Whether it is the default port.
    pub default: bool,
    /// Inputs: whether it must be connected.
    pub required: bool,
    /// What it carries.
    pub doc: &'static str,
}

/// Everything `flow plugins` shows about a plugin.
#[derive(Clone, Debug, Serialize)]
pub struct PluginInfo {
    /// `family.name`.
    pub name: &'static str,
    /// Node or source.
    pub kind: PluginKind,
    /// One-line doc.
    pub doc: &'static str,
    /// Whether it keeps state across frames.
    pub stateful: bool,
    /// Inputs, the default first.
    pub inputs: Vec<PortInfo>,
    /// Outputs, the default first.
    pub outputs: Vec<PortInfo>,
    /// Parameters.
    pub params: Vec<ParamField>,
    /// The full JSON schema of the parameters.
    pub schema: Json,
}

fn ports(p: &[PortSpec]) -> Vec<PortInfo> {
    p.iter()
        .enumerate()
        .map(|(i, p)| PortInfo {
            name: p.name,
            ty: p.ty.to_string(),
            default: i == 0,
            required: p.required,
            doc: p.doc,
        })
        .collect()
}

/// A registered plugin with its parameter type erased.
pub(crate) trait Erased: Send + Sync {
    fn info(&self) -> &PluginInfo;
    fn port_specs(&self) -> (&[PortSpec], &[PortSpec]);
    /// Parses and validates parameters (after the schema check).
    fn validate(&self, params: Json) -> Result<(), Vec<(Option<String>, String)>>;
    fn build(&self, params: Json, ctx: &BuildContext) -> Result<BuiltNode, String>;
    fn open(&self, params: Json, ctx: &BuildContext) -> Result<Box<dyn FrameSource>, String>;
    /// A learner's model file (see [`Plugin::model_path`]).
    fn model_path(&self, params: Json, ctx: &BuildContext) -> Option<std::path::PathBuf>;
}

fn parse<P: Params>(params: Json) -> Result<P, Vec<(Option<String>, String)>> {
    let p: P = serde_json::from_value(params).map_err(|e| vec![(None, e.to_string())])?;
    let issues = p.validate();
    if issues.is_empty() {
        Ok(p)
    } else {
        Err(issues
            .into_iter()
            .map(|i| (Some(i.field), i.message))
            .collect())
    }
}

fn flatten(e: Vec<(Option<String>, String)>) -> String {
    e.into_iter()
        .map(|(f, m)| match f {
            Some(f) => format!("{f}: {m}"),
            None => m,
        })
        .collect::<Vec<_>>()
        .join("; ")
}

struct NodeEntry<T: Plugin> {
    plugin: T,
    info: PluginInfo,
    inputs: Vec<PortSpec>,
    outputs: Vec<PortSpec>,
}

impl<T: Plugin> Erased for NodeEntry<T> {
    fn info(&self) -> &PluginInfo {
        &self.info
    }
    fn port_specs(&self) -> (&[PortSpec], &[PortSpec]) {
        (&self.inputs, &self.outputs)
    }
    fn validate(&self, params: Json) -> Result<(), Vec<(Option<String>, String)>> {
        parse::<T::Params>(params).map(|_| ())
    }
    fn build(&self, params: Json, ctx: &BuildContext) -> Result<BuiltNode, String> {
        let p = parse::<T::Params>(params).map_err(flatten)?;
        self.plugin.build(p, ctx)
    }
    fn model_path(&self, params: Json, ctx: &BuildContext) -> Option<std::path::PathBuf> {
        let p = parse::<T::Params>(params).ok()?;
        self.plugin.model_path(&p, ctx)
    }
    fn open(&self, _: Json, _: &BuildContext) -> Result<Box<dyn FrameSource>, String> {
        Err(format!(
            "`{}` is a node plugin, not a source",
            self.info.name
        ))
    }
}

struct SourceEntry<T: Source> {
    source: T,
    info: PluginInfo,
    outputs: Vec<PortSpec>,
}

impl<T: Source> Erased for SourceEntry<T> {
    fn info(&self) -> &PluginInfo {
        &self.info
    }
    fn port_specs(&self) -> (&[PortSpec], &[PortSpec]) {
        (&[], &self.outputs)
    }
    fn validate(&self, params: Json) -> Result<(), Vec<(Option<String>, String)>> {
        parse::<T::Params>(params).map(|_| ())
    }
    fn build(&self, _: Json, _: &BuildContext) -> Result<BuiltNode, String> {
        Err(format!(
            "`{}` is a source, not a node plugin",
            self.info.name
        ))
    }
    fn open(&self, params: Json, ctx: &BuildContext) -> Result<Box<dyn FrameSource>, String> {
        let p = parse::<T::Params>(params).map_err(flatten)?;
        self.source.open(p, ctx)
    }
    fn model_path(&self, _: Json, _: &BuildContext) -> Option<std::path::PathBuf> {
        None
    }
}

/// Name → plugin. Cheap to clone; shared by the checker and the runtime.
#[derive(Clone, Default)]
pub struct Registry {
    plugins: BTreeMap<&'static str, Arc<dyn Erased>>,
}

impl Registry {
    /// An empty registry.
    pub fn new() -> Registry {
        Registry::default()
    }

    /// Registers a node plugin; a later plugin of the same name replaces the earlier.
    pub fn add<T: Plugin>(&mut self, plugin: T) -> &mut Self {
        let inputs = plugin.inputs();
        let outputs = plugin.outputs();
        let schema = schema_of::<T::Params>();
        let info = PluginInfo {
            name: plugin.name(),
            kind: PluginKind::Node,
            doc: plugin.doc(),
            stateful: plugin.stateful(),
            inputs: ports(&inputs),
            outputs: ports(&outputs),
            params: fields(&schema),
            schema,
        };
        self.plugins.insert(
            info.name,
            Arc::new(NodeEntry {
                plugin,
                info,
                inputs,
                outputs,
            }),
        );
        self
    }

    /// Registers a source plugin.
    pub fn add_source<T: Source>(&mut self, source: T) -> &mut Self {
        let outputs = vec![SOURCE_PORT];
        let schema = schema_of::<T::Params>();
        let info = PluginInfo {
            name: source.name(),
            kind: PluginKind::Source,
            doc: source.doc(),
            stateful: false,
            inputs: Vec::new(),
            outputs: ports(&outputs),
            params: fields(&schema),
            schema,
        };
        self.plugins.insert(
            info.name,
            Arc::new(SourceEntry {
                source,
                info,
                outputs,
            }),
        );
        self
    }

    /// Every plugin, sorted by name.
    pub fn plugins(&self) -> impl Iterator<Item = &PluginInfo> {
        self.plugins.values().map(|p| p.info())
    }

    /// The plugin of this name.
    pub fn info(&self, name: &str) -> Option<&PluginInfo> {
        self.plugins.get(name).map(|p| p.info())
    }

    /// All plugin names.
    pub fn names(&self) -> impl Iterator<Item = &'static str> + '_ {
        self.plugins.keys().copied()
    }

    /// Opens the source plugin `name` with JSON parameters, outside a graph
    /// (`flow sim` writes a simulator's frames this way).
    pub fn open_source(
        &self,
        name: &str,
        params: Json,
        ctx: &BuildContext,
    ) -> Result<Box<dyn FrameSource>, String> {
        match self.plugins.get(name) {
            Some(p) if p.info().kind == PluginKind::Source => p.open(params, ctx),
            Some(_) => Err(format!("`{name}` is not a source")),
            None => Err(format!("unknown source `{name}`")),
        }
    }

    pub(crate) fn get(&self, name: &str) -> Option<&Arc<dyn Erased>> {
        self.plugins.get(name)
    }
}
