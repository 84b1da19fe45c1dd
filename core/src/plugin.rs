//! The plugin contract: a parameter struct, declared ports, and a node that
//! processes one frame at a time.
//!
//! A plugin that keeps no state across frames returns [`BuiltNode::Stateless`]; the
//! runtime may then run it on many frames at once. One that keeps state returns
//! [`BuiltNode::Stateful`] and sees the frames of a sequence strictly in order.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use schemars::JsonSchema;
use serde::de::DeserializeOwned;

use crate::cloud::PointCloud;
use crate::objects::Objects;
use crate::truth::Truth;
use crate::value::{Metrics, PortType, Value};

/// A named, typed input or output of a plugin.
#[derive(Clone, Debug, PartialEq)]
pub struct PortSpec {
    /// Port name, unique among the plugin's inputs (or outputs).
    pub name: &'static str,
    /// What the port carries.
    pub ty: PortType,
    /// One line saying what the port is.
    pub doc: &'static str,
    /// Inputs only: whether the graph must connect it.
    pub required: bool,
}

impl PortSpec {
    /// A required port.
    pub const fn new(name: &'static str, ty: PortType, doc: &'static str) -> PortSpec {
        PortSpec {
            name,
            ty,
            doc,
            required: true,
        }
    }

    /// The same port, optional (inputs only).
    pub const fn optional(mut self) -> PortSpec {
        self.required = false;
        self
    }
}

/// Whether the graph is being run or trained.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Mode {
    /// `flow run`: apply models.
    #[default]
    Run,
    /// `flow train`: fed by the `train` source; learners fit at `finish`.
    Train,
}

/// What a plugin knows while it builds a node.
#[derive(Clone, Debug)]
pub struct BuildContext<'a> {
    /// The node's id in the graph.
    pub node_id: &'a str,
    /// The graph's name.
    pub graph_name: &'a str,
    /// The folder of the graph file; relative paths in parameters resolve against it.
    pub graph_dir: &'a Path,
    /// The graph's class names.
    pub classes: &'a [String],
    /// A seed derived from the graph seed and the node id.
    pub seed: u64,
    /// Run or train.
    pub mode: Mode,
    /// The run's output folder (`--out`), if any.
    pub out_dir: Option<&'a Path>,
    /// This node and the nodes upstream of it, as `{id: {plugin, params}}` (sources
    /// excluded): what a learner records in its model header, so a model trained with
    /// other settings is caught at load time. `null` outside a graph.
    pub upstream: &'a serde_json::Value,
    /// Where learners keep models by default (`models` under the working directory).
    pub models_dir: &'a Path,
    /// The graph file's `train` source as `{plugin, params}`, when a model is trained from
    /// it (`None` when `--input` gives the training frames, or outside a graph): default
    /// model paths are keyed by it too, so another training set trains another model.
    pub training: Option<&'a serde_json::Value>,
}

/// What a node knows about the frame it processes.
#[derive(Clone, Debug)]
pub struct FrameContext<'a> {
    /// The node's id.
    pub node_id: &'a str,
    /// Position of the frame in the run, from 0.
    pub index: usize,
    /// Frame name: the input file stem, or `frame_000123`.
    pub name: &'a str,
    /// The sequence (sub-folder) the frame belongs to; empty for a flat input.
    pub sequence: &'a str,
    /// The input file, when the frame was read from one.
    pub path: Option<&'a Path>,
    /// A seed derived from the graph seed, the node id and the frame index.
    pub seed: u64,
    /// Ground truth riding with the frame.
    pub truth: Option<&'a Truth>,
    /// The cloud as the source produced it; per-point ground truth indexes it.
    pub source: Option<&'a Arc<PointCloud>>,
    /// The graph's class names.
    pub classes: &'a [String],
    /// The run's output folder (`--out`), if any.
    pub out_dir: Option<&'a Path>,
    /// Milliseconds spent so far on this frame by the nodes before this one.
    pub timings_ms: &'a [(String, f64)],
}

/// What a node knows when the stream ends.
#[derive(Clone, Debug)]
pub struct FinishContext<'a> {
    /// The node's id.
    pub node_id: &'a str,
    /// Frames processed.
    pub frames: usize,
    /// The graph's class names.
    pub classes: &'a [String],
    /// The run's output folder (`--out`), if any.
    pub out_dir: Option<&'a Path>,
}

/// A node's failure: a message; the runtime adds the node, frame and file.
#[derive(Clone, Debug, PartialEq)]
pub struct NodeError {
    /// What went wrong.
    pub message: String,
}

impl NodeError {
    /// A failure with this message.
    pub fn new(message: impl Into<String>) -> NodeError {
        NodeError {
            message: message.into(),
        }
    }
}

/// Any displayable error converts, so `?` works on I/O and parse errors.
impl<E: std::fmt::Display> From<E> for NodeError {
    fn from(e: E) -> Self {
        NodeError::new(e.to_string())
    }
}

/// The result of processing one frame.
pub type NodeResult<T> = Result<T, NodeError>;

/// The values arriving at a node's inputs for one frame.
#[derive(Debug)]
pub struct Inputs<'a> {
    pub(crate) slots: Vec<(&'static str, Option<&'a Value>)>,
}

impl<'a> Inputs<'a> {
    /// Inputs from `(port, value)` pairs (for tests and drivers).
    pub fn new(slots: Vec<(&'static str, Option<&'a Value>)>) -> Inputs<'a> {
        Inputs { slots }
    }

    /// The value on port `name`, if connected.
    pub fn get(&self, name: &str) -> Option<&'a Value> {
        self.slots
            .iter()
            .find(|(n, _)| *n == name)
            .and_then(|(_, v)| *v)
    }

    /// The cloud on port `name`.
    pub fn cloud(&self, name: &str) -> NodeResult<&'a Arc<PointCloud>> {
        match self.get(name) {
            Some(Value::Cloud(c)) => Ok(c),
            other => Err(NodeError::new(format!(
                "input `{name}` is not a cloud: {other:?}"
            ))),
        }
    }

    /// The objects on port `name`.
    pub fn objects(&self, name: &str) -> NodeResult<&'a Arc<Objects>> {
        match self.get(name) {
            Some(Value::Objects(o)) => Ok(o),
            other => Err(NodeError::new(format!(
                "input `{name}` is not objects: {other:?}"
            ))),
        }
    }
}

/// The values a node produces for one frame, by output port.
#[derive(Debug, Default)]
pub struct Outputs {
    pub(crate) values: Vec<(&'static str, Value)>,
    pub(crate) notes: Metrics,
}

impl Outputs {
    /// No outputs yet.
    pub fn new() -> Outputs {
        Outputs::default()
    }

    /// Adds the value of output port `name`.
    pub fn with(mut self, name: &'static str, value: impl Into<Value>) -> Outputs {
        self.values.push((name, value.into()));
        self
    }

    /// The value of output port `name`, if set.
    pub fn get(&self, name: &str) -> Option<&Value> {
        self.values.iter().find(|(n, _)| *n == name).map(|(_, v)| v)
    }

    /// Records a per-frame number (a cluster count, an inlier ratio); the run summary
    /// gives its count, mean, min and max per node under `frame_metrics`.
    pub fn note(mut self, key: &str, value: f64) -> Outputs {
        self.notes.insert(key.to_string(), serde_json::json!(value));
        self
    }

    /// The per-frame numbers recorded with [`Outputs::note`].
    pub fn notes(&self) -> &Metrics {
        &self.notes
    }
}

/// A node that keeps no state across frames: the runtime may call it from many threads.
pub trait Node: Send + Sync {
    /// Processes one frame.
    fn process(&self, ctx: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs>;

    /// Called once when the stream ends; metrics returned go into the summary.
    fn finish(&self, _ctx: &FinishContext) -> NodeResult<Option<Metrics>> {
        Ok(None)
    }

    /// Called with the whole run summary (JSON of `summary.json`) after every node finished.
    fn after_run(&self, _summary: &serde_json::Value) -> NodeResult<()> {
        Ok(())
    }

    /// For a node that writes per-frame results: whether this frame's are complete on
    /// disk (`flow run --resume` skips a frame every such node has). `None`: writes none.
    fn result_exists(&self, _frame: &FrameInfo) -> Option<bool> {
        None
    }

    /// For a node whose `finish` reports on the frames it saw (an evaluator): those
    /// results, encoded ([`crate::share::encode`]), so that a run spread over workers
    /// can [`merge`](Node::merge) them into worker 0's node before it finishes. `None`:
    /// nothing to hand on. A node that reports metrics without implementing this cannot
    /// run on several workers (the run says so).
    fn partial(&self) -> NodeResult<Option<Vec<u8>>> {
        Ok(None)
    }

    /// Takes in another worker's [`partial`](Node::partial) results; `finish` then
    /// reports on the frames of both, exactly as if this node had seen them all.
    fn merge(&self, _partial: &[u8]) -> NodeResult<()> {
        Err(NodeError::new("cannot merge results from other workers"))
    }
}

/// A node that keeps state across frames: it sees the frames of a sequence in order.
pub trait StatefulNode: Send {
    /// Processes one frame.
    fn process(&mut self, ctx: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs>;

    /// Called before the first frame of every new sequence after the first.
    fn reset(&mut self) {}

    /// Called once when the stream ends; metrics returned go into the summary.
    fn finish(&mut self, _ctx: &FinishContext) -> NodeResult<Option<Metrics>> {
        Ok(None)
    }

    /// Called with the whole run summary (JSON of `summary.json`) after every node finished.
    fn after_run(&mut self, _summary: &serde_json::Value) -> NodeResult<()> {
        Ok(())
    }

    /// As [`Node::partial`]: the results of the sequences this node saw, for worker 0.
    fn partial(&mut self) -> NodeResult<Option<Vec<u8>>> {
        Ok(None)
    }

    /// As [`Node::merge`]: takes in the sequences another worker saw.
    fn merge(&mut self, _partial: &[u8]) -> NodeResult<()> {
        Err(NodeError::new("cannot merge results from other workers"))
    }
}

/// A node as built from its parameters.
pub enum BuiltNode {
    /// Keeps no state; may run on many frames at once.
    Stateless(Box<dyn Node>),
    /// Keeps state; sees frames in order.
    Stateful(Box<dyn StatefulNode>),
}

/// A problem with one parameter found after parsing (cross-field checks).
#[derive(Clone, Debug, PartialEq)]
pub struct ParamIssue {
    /// The parameter.
    pub field: String,
    /// What is wrong with it.
    pub message: String,
}

impl ParamIssue {
    /// An issue with `field`.
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> ParamIssue {
        ParamIssue {
            field: field.into(),
            message: message.into(),
        }
    }
}

/// A plugin's parameter struct: serde (`deny_unknown_fields`, defaults) plus a schema.
///
/// Ranges and units go in the schema (`#[schemars(range(min = 0.0))]`,
/// `#[schemars(extend("unit" = "m"))]`) and are checked before any frame moves;
/// `validate` adds checks that involve several fields.
pub trait Params: DeserializeOwned + JsonSchema + Send + 'static {
    /// Cross-field checks; each issue names its field.
    fn validate(&self) -> Vec<ParamIssue> {
        Vec::new()
    }
}

/// A node plugin: name, doc, ports, and a builder from parameters.
pub trait Plugin: Send + Sync + 'static {
    /// The parameter struct.
    type Params: Params;

    /// `family.name`, e.g. `cluster.dbscan`.
    fn name(&self) -> &'static str;
    /// One line saying what the plugin does.
    fn doc(&self) -> &'static str;
    /// Inputs; the first is the default one that `in: node` connects.
    fn inputs(&self) -> Vec<PortSpec>;
    /// Outputs; the first is the default one that `in: node` takes.
    fn outputs(&self) -> Vec<PortSpec>;
    /// Whether the node keeps state across frames (in run mode).
    fn stateful(&self) -> bool {
        false
    }
    /// Builds a node; an error here is a configuration error (missing model file, ...).
    fn build(&self, params: Self::Params, ctx: &BuildContext) -> Result<BuiltNode, String>;

    /// For a learner: the model file this node loads in run mode and writes in train mode.
    /// `flow run` trains the graph first when a learner's file is missing.
    fn model_path(&self, _params: &Self::Params, _ctx: &BuildContext) -> Option<PathBuf> {
        None
    }
}

/// One frame of a source, before it is loaded.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameInfo {
    /// Frame name: the file stem, or `frame_000123`.
    pub name: String,
    /// The sequence (sub-folder) it belongs to; empty for a flat input.
    pub sequence: String,
    /// The input file, if any.
    pub path: Option<std::path::PathBuf>,
}

/// A loaded frame: the cloud and its ground truth, if any.
#[derive(Clone, Debug, Default)]
pub struct SourceFrame {
    /// The cloud.
    pub cloud: PointCloud,
    /// Ground truth, when the source has it.
    pub truth: Option<Truth>,
}

/// An opened source: a list of frames, each loadable on its own (in parallel).
pub trait FrameSource: Send + Sync {
    /// The frames, in the order they are processed.
    fn frames(&self) -> &[FrameInfo];
    /// Loads frame `index`; `seed` derives from the graph seed and the frame index.
    fn load(&self, index: usize, seed: u64) -> Result<SourceFrame, String>;

    /// The class names its ground truth indexes, when the source knows them.
    fn classes(&self) -> Vec<String> {
        Vec::new()
    }
}

/// A source plugin: where frames come from (a simulator, a folder of files).
pub trait Source: Send + Sync + 'static {
    /// The parameter struct.
    type Params: Params;

    /// `family.name`, e.g. `sim.binpick`.
    fn name(&self) -> &'static str;
    /// One line saying what the source produces.
    fn doc(&self) -> &'static str;
    /// Opens the source; an error here is a configuration error (missing folder, ...).
    fn open(
        &self,
        params: Self::Params,
        ctx: &BuildContext,
    ) -> Result<Box<dyn FrameSource>, String>;
}

/// The one output port every source has.
pub const SOURCE_PORT: PortSpec =
    PortSpec::new("cloud", PortType::Cloud, "the frame's point cloud");
