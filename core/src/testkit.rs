//! Test helpers, not features: a synthetic source and trivial nodes that the engine's
//! own tests (and the CLI's) use before any real plugin exists. All are in the `test`
//! family so they never pass for real algorithms.

use std::sync::Arc;

use rand::Rng;
use schemars::JsonSchema;
use serde::Deserialize;

use crate::cloud::PointCloud;
use crate::objects::{Object, Objects};
use crate::plugin::{
    BuildContext, BuiltNode, FinishContext, FrameContext, FrameInfo, FrameSource, Inputs, Node,
    NodeResult, Outputs, ParamIssue, Params, Plugin, PortSpec, Source, SourceFrame, StatefulNode,
};
use crate::registry::Registry;
use crate::seed::rng;
use crate::truth::Truth;
use crate::value::{Metrics, PortType};

/// Registers every test helper.
pub fn register(r: &mut Registry) {
    r.add_source(Frames);
    r.add(Pass);
    r.add(Jitter);
    r.add(Count);
    r.add(Split);
    r.add(Join);
    r.add(Fail);
    r.add(Learn);
}

/// Parameters of `test.frames`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FramesParams {
    /// Frames to produce.
    #[serde(default = "default_frames")]
    #[schemars(range(min = 0, max = 1_000_000))]
    pub frames: usize,
    /// Points per frame.
    #[serde(default = "default_points")]
    #[schemars(range(min = 0, max = 10_000_000))]
    pub points: usize,
    /// Frames per sequence (0: one sequence).
    #[serde(default)]
    pub per_sequence: usize,
    /// Side of the cube the points fill.
    #[serde(default = "default_side")]
    #[schemars(range(min = 0.0), extend("unit" = "m"))]
    pub side_m: f64,
}

fn default_frames() -> usize {
    4
}
fn default_points() -> usize {
    100
}
fn default_side() -> f64 {
    1.0
}

impl Params for FramesParams {}

/// `test.frames`: random points in a cube, with per-point truth, seeded per frame.
pub struct Frames;

struct FramesSource {
    infos: Vec<FrameInfo>,
    points: usize,
    side: f32,
}

impl Source for Frames {
    type Params = FramesParams;
    fn name(&self) -> &'static str {
        "test.frames"
    }
    fn doc(&self) -> &'static str {
        "test helper: random points in a cube, seeded per frame"
    }
    fn open(&self, p: FramesParams, _: &BuildContext) -> Result<Box<dyn FrameSource>, String> {
        let infos = (0..p.frames)
            .map(|i| FrameInfo {
                name: format!("frame_{i:06}"),
                sequence: i
                    .checked_div(p.per_sequence)
                    .map_or(String::new(), |s| format!("seq_{s:02}")),
                path: None,
            })
            .collect();
        Ok(Box::new(FramesSource {
            infos,
            points: p.points,
            side: p.side_m as f32,
        }))
    }
}

impl FrameSource for FramesSource {
    fn frames(&self) -> &[FrameInfo] {
        &self.infos
    }
    fn load(&self, _index: usize, seed: u64) -> Result<SourceFrame, String> {
        let mut r = rng(seed);
        let points = (0..self.points)
            .map(|_| [0, 1, 2].map(|_| r.random::<f32>() * self.side))
            .collect();
        let instance = (0..self.points).map(|i| (i % 3) as i32 - 1).collect();
        Ok(SourceFrame {
            cloud: PointCloud::from_points(points),
            truth: Some(Truth {
                instance: Some(instance),
                class: None,
                objects: Vec::new(),
            }),
        })
    }
}

/// No parameters.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NoParams {}

impl Params for NoParams {}

fn cloud_in() -> Vec<PortSpec> {
    vec![PortSpec::new("cloud", PortType::Cloud, "input cloud")]
}
fn cloud_out() -> Vec<PortSpec> {
    vec![PortSpec::new("cloud", PortType::Cloud, "output cloud")]
}

/// `test.pass`: passes its cloud through unchanged.
pub struct Pass;

impl Plugin for Pass {
    type Params = NoParams;
    fn name(&self) -> &'static str {
        "test.pass"
    }
    fn doc(&self) -> &'static str {
        "test helper: passes the cloud through"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        cloud_in()
    }
    fn outputs(&self) -> Vec<PortSpec> {
        cloud_out()
    }
    fn build(&self, _: NoParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(PassNode)))
    }
}

struct PassNode;

impl Node for PassNode {
    fn process(&self, _: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        Ok(Outputs::new().with("cloud", inputs.cloud("cloud")?.clone()))
    }
}

/// Parameters of `test.jitter`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct JitterParams {
    /// Largest shift per coordinate.
    #[schemars(range(min = 0.0, max = 1.0), extend("unit" = "m"))]
    pub amount_m: f64,
}

impl Params for JitterParams {}

/// `test.jitter`: moves each point by a seeded random amount (checks seeding).
pub struct Jitter;

impl Plugin for Jitter {
    type Params = JitterParams;
    fn name(&self) -> &'static str {
        "test.jitter"
    }
    fn doc(&self) -> &'static str {
        "test helper: moves points by a seeded random amount"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        cloud_in()
    }
    fn outputs(&self) -> Vec<PortSpec> {
        cloud_out()
    }
    fn build(&self, p: JitterParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(JitterNode(
            p.amount_m as f32,
        ))))
    }
}

struct JitterNode(f32);

impl Node for JitterNode {
    fn process(&self, ctx: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let mut r = rng(ctx.seed);
        let mut c = PointCloud::clone(inputs.cloud("cloud")?);
        for p in &mut c.points {
            for v in p.iter_mut() {
                *v += (r.random::<f32>() * 2.0 - 1.0) * self.0;
            }
        }
        Ok(Outputs::new().with("cloud", c))
    }
}

/// `test.count`: counts frames and points in order; reports a running checksum.
pub struct Count;

impl Plugin for Count {
    type Params = NoParams;
    fn name(&self) -> &'static str {
        "test.count"
    }
    fn doc(&self) -> &'static str {
        "test helper: counts frames and points, in frame order"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        cloud_in()
    }
    fn outputs(&self) -> Vec<PortSpec> {
        vec![PortSpec::new(
            "metrics",
            PortType::Metrics,
            "running counts",
        )]
    }
    fn stateful(&self) -> bool {
        true
    }
    fn build(&self, _: NoParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateful(Box::new(CountNode::default())))
    }
}

#[derive(Default)]
struct CountNode {
    frames: u64,
    points: u64,
    sequences: u64,
    /// Order-sensitive hash of every coordinate seen.
    checksum: u64,
    order: Vec<String>,
    /// Frames whose per-point truth matched the cloud's length.
    truth_frames: u64,
    /// True objects seen over all frames.
    truth_objects: u64,
}

impl StatefulNode for CountNode {
    fn process(&mut self, ctx: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let c = inputs.cloud("cloud")?;
        self.frames += 1;
        self.points += c.len() as u64;
        for p in &c.points {
            for v in p {
                self.checksum = self.checksum.rotate_left(5) ^ u64::from(v.to_bits());
            }
        }
        self.order.push(ctx.name.to_string());
        let truth_points = ctx
            .truth
            .and_then(|t| t.instance.as_ref())
            .map_or(0, Vec::len);
        if truth_points == c.len() && truth_points > 0 {
            self.truth_frames += 1;
        }
        self.truth_objects += ctx.truth.map_or(0, |t| t.objects.len() as u64);
        let mut m = Metrics::new();
        m.insert("frames".into(), self.frames.into());
        Ok(Outputs::new().with("metrics", m))
    }
    fn reset(&mut self) {
        self.sequences += 1;
    }
    fn finish(&mut self, _: &FinishContext) -> NodeResult<Option<Metrics>> {
        let mut m = Metrics::new();
        m.insert("frames".into(), self.frames.into());
        m.insert("points".into(), self.points.into());
        m.insert("resets".into(), self.sequences.into());
        m.insert("checksum".into(), format!("{:016x}", self.checksum).into());
        m.insert("order".into(), self.order.clone().into());
        m.insert("truth_frames".into(), self.truth_frames.into());
        m.insert("truth_objects".into(), self.truth_objects.into());
        Ok(Some(m))
    }
}

/// Parameters of `test.split`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SplitParams {
    /// Points per object.
    #[serde(default = "default_chunk")]
    #[schemars(range(min = 1))]
    pub chunk: usize,
}

fn default_chunk() -> usize {
    10
}

impl Params for SplitParams {
    fn validate(&self) -> Vec<ParamIssue> {
        if self.chunk > 1_000_000 {
            vec![ParamIssue::new(
                "chunk",
                "at most 1000000 points per object",
            )]
        } else {
            Vec::new()
        }
    }
}

/// `test.split`: cuts the cloud into objects of `chunk` consecutive points.
pub struct Split;

impl Plugin for Split {
    type Params = SplitParams;
    fn name(&self) -> &'static str {
        "test.split"
    }
    fn doc(&self) -> &'static str {
        "test helper: cuts the cloud into objects of consecutive points"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        cloud_in()
    }
    fn outputs(&self) -> Vec<PortSpec> {
        vec![
            PortSpec::new("objects", PortType::Objects, "one object per chunk"),
            PortSpec::new("rest", PortType::Cloud, "the input cloud"),
        ]
    }
    fn build(&self, p: SplitParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(SplitNode(p.chunk))))
    }
}

struct SplitNode(usize);

impl Node for SplitNode {
    fn process(&self, _: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let c = inputs.cloud("cloud")?;
        let items = (0..c.len())
            .collect::<Vec<_>>()
            .chunks(self.0)
            .map(|ix| Object::from_indices(c, ix.to_vec()))
            .collect();
        let objects = Objects {
            cloud: Arc::clone(c),
            items,
        };
        let n = objects.items.len() as f64;
        Ok(Outputs::new()
            .note("objects", n)
            .with("objects", objects)
            .with("rest", c.clone()))
    }
}

/// `test.join`: takes a cloud and objects; outputs the object count as metrics.
pub struct Join;

impl Plugin for Join {
    type Params = NoParams;
    fn name(&self) -> &'static str {
        "test.join"
    }
    fn doc(&self) -> &'static str {
        "test helper: joins a cloud and objects into metrics"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        vec![
            PortSpec::new("cloud", PortType::Cloud, "a cloud"),
            PortSpec::new("objects", PortType::Objects, "objects"),
        ]
    }
    fn outputs(&self) -> Vec<PortSpec> {
        vec![PortSpec::new("metrics", PortType::Metrics, "counts")]
    }
    fn build(&self, _: NoParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(JoinNode)))
    }
}

struct JoinNode;

impl Node for JoinNode {
    fn process(&self, _: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let mut m = Metrics::new();
        m.insert("points".into(), inputs.cloud("cloud")?.len().into());
        m.insert(
            "objects".into(),
            inputs.objects("objects")?.items.len().into(),
        );
        Ok(Outputs::new().with("metrics", m))
    }
}

/// Parameters of `test.fail`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FailParams {
    /// Index of the frame to fail on.
    pub at_frame: usize,
}

impl Params for FailParams {}

/// `test.fail`: fails on one frame (checks error reporting).
pub struct Fail;

impl Plugin for Fail {
    type Params = FailParams;
    fn name(&self) -> &'static str {
        "test.fail"
    }
    fn doc(&self) -> &'static str {
        "test helper: fails on the given frame"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        cloud_in()
    }
    fn outputs(&self) -> Vec<PortSpec> {
        cloud_out()
    }
    fn build(&self, p: FailParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(FailNode(p.at_frame))))
    }
}

struct FailNode(usize);

impl Node for FailNode {
    fn process(&self, ctx: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        if ctx.index == self.0 {
            return Err(format!("asked to fail on frame {}", self.0).into());
        }
        Ok(Outputs::new().with("cloud", inputs.cloud("cloud")?.clone()))
    }
}

/// Parameters of `test.learn`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LearnParams {
    /// Model file; default under the models folder.
    #[serde(default)]
    pub model: Option<std::path::PathBuf>,
    /// A setting that is part of the model (changing it needs a new one).
    #[serde(default)]
    pub level: u32,
}

impl Params for LearnParams {}

/// `test.learn`: a learner with nothing to learn — in `flow train` it counts the frames
/// and points it saw and saves them as its model; in `flow run` it loads that model
/// (checking the header) and reports it. It exercises the engine's training path.
pub struct Learn;

#[derive(serde::Serialize, serde::Deserialize, Clone, Copy, Default)]
struct LearnModel {
    frames: usize,
    points: usize,
    seed: u64,
}

struct LearnNode {
    training: bool,
    path: std::path::PathBuf,
    header: crate::learn::ModelHeader,
    model: LearnModel,
    seen: std::sync::Mutex<LearnModel>,
}

impl Plugin for Learn {
    type Params = LearnParams;
    fn name(&self) -> &'static str {
        "test.learn"
    }
    fn doc(&self) -> &'static str {
        "test helper: a learner that saves the frame and point counts it was trained on"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        cloud_in()
    }
    fn outputs(&self) -> Vec<PortSpec> {
        cloud_out()
    }
    fn model_path(&self, p: &LearnParams, ctx: &BuildContext) -> Option<std::path::PathBuf> {
        Some(crate::learn::model_path(ctx, p.model.as_deref(), "json"))
    }
    fn build(&self, p: LearnParams, ctx: &BuildContext) -> Result<BuiltNode, String> {
        let path = crate::learn::model_path(ctx, p.model.as_deref(), "json");
        let header = crate::learn::ModelHeader::expected(
            "test.learn",
            ctx,
            Vec::new(),
            serde_json::json!({"level": p.level}),
        );
        let training = ctx.mode == crate::plugin::Mode::Train;
        let model = if training {
            LearnModel {
                seed: ctx.seed,
                ..LearnModel::default()
            }
        } else {
            crate::learn::load_json_model::<LearnModel>(&path, &header)?.1
        };
        Ok(BuiltNode::Stateless(Box::new(LearnNode {
            training,
            path,
            header,
            model,
            seen: std::sync::Mutex::new(LearnModel::default()),
        })))
    }
}

impl Node for LearnNode {
    fn process(&self, _: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let cloud = inputs.cloud("cloud")?;
        if let Ok(mut s) = self.seen.lock() {
            s.frames += 1;
            s.points += cloud.len();
        }
        Ok(Outputs::new()
            .with("cloud", cloud.clone())
            .note("objects", 1.0))
    }

    /// In `flow run` it reports its model, the same on every worker: nothing to hand on.
    fn partial(&self) -> NodeResult<Option<Vec<u8>>> {
        Ok((!self.training).then(Vec::new))
    }

    fn merge(&self, _: &[u8]) -> NodeResult<()> {
        match self.training {
            false => Ok(()),
            true => Err(crate::plugin::NodeError::new(
                "a learner trains on one worker",
            )),
        }
    }

    fn finish(&self, ctx: &FinishContext) -> NodeResult<Option<Metrics>> {
        let seen = *self.seen.lock().map_err(|_| "poisoned")?;
        let mut m = Metrics::new();
        if self.training {
            let model = LearnModel {
                seed: self.model.seed,
                ..seen
            };
            let mut header = self.header.clone();
            header.trained.frames = ctx.frames;
            crate::learn::save_json_model(&self.path, &header, &model)?;
            m.insert("trained_frames".into(), serde_json::json!(seen.frames));
        } else {
            m.insert("model_frames".into(), serde_json::json!(self.model.frames));
            m.insert("model_seed".into(), serde_json::json!(self.model.seed));
        }
        Ok(Some(m))
    }
}

/// How a [`TestNode`] is built: what the runtime's contexts would say.
#[derive(Clone, Debug)]
pub struct TestOptions {
    /// The graph's class names.
    pub classes: Vec<String>,
    /// Run or train.
    pub mode: crate::plugin::Mode,
    /// The graph's folder, and the run's output folder.
    pub dir: std::path::PathBuf,
    /// The canonical upstream description handed to the build (see [`BuildContext::upstream`]).
    pub upstream: serde_json::Value,
}

impl Default for TestOptions {
    fn default() -> Self {
        TestOptions {
            classes: Vec::new(),
            mode: crate::plugin::Mode::Run,
            dir: std::path::PathBuf::from("."),
            upstream: serde_json::Value::Null,
        }
    }
}

/// A plugin's node built outside a graph, for the plugin's own unit tests: it is given
/// the contexts the runtime would give (graph seed 1; classes, mode and folder from
/// [`TestOptions`]).
pub struct TestNode {
    id: String,
    node: BuiltNode,
    opts: TestOptions,
    frames: usize,
}

impl TestNode {
    /// Builds `plugin`'s node with id `id` from JSON parameters, with default options.
    pub fn build<P: Plugin>(
        plugin: &P,
        id: &str,
        params: serde_json::Value,
    ) -> Result<TestNode, String> {
        TestNode::build_with(plugin, id, params, TestOptions::default())
    }

    /// Builds `plugin`'s node with id `id` from JSON parameters and these options.
    pub fn build_with<P: Plugin>(
        plugin: &P,
        id: &str,
        params: serde_json::Value,
        opts: TestOptions,
    ) -> Result<TestNode, String> {
        let params: P::Params = serde_json::from_value(params).map_err(|e| e.to_string())?;
        let issues = params.validate();
        if let Some(i) = issues.first() {
            return Err(format!("{}: {}", i.field, i.message));
        }
        let ctx = BuildContext {
            node_id: id,
            graph_name: "test",
            graph_dir: &opts.dir,
            classes: &opts.classes,
            seed: crate::seed::node_seed(1, id),
            mode: opts.mode,
            out_dir: Some(&opts.dir),
            upstream: &opts.upstream,
            models_dir: &opts.dir,
            training: None,
        };
        let node = plugin.build(params, &ctx)?;
        Ok(TestNode {
            id: id.to_string(),
            node,
            opts,
            frames: 0,
        })
    }

    /// Runs the node on frame `index` with these inputs and ground truth.
    pub fn run_frame(
        &mut self,
        index: usize,
        truth: Option<&Truth>,
        inputs: &[(&'static str, &crate::value::Value)],
    ) -> NodeResult<Outputs> {
        self.run_full(index, truth.map(|t| (t, None)), inputs)
    }

    /// Runs the node on frame `index` with ground truth `truth` of the source cloud
    /// `source` (what the runtime hands a node downstream of a source with truth).
    pub fn run_truth(
        &mut self,
        index: usize,
        truth: &Truth,
        source: &Arc<PointCloud>,
        inputs: &[(&'static str, &crate::value::Value)],
    ) -> NodeResult<Outputs> {
        self.run_full(index, Some((truth, Some(source))), inputs)
    }

    fn run_full(
        &mut self,
        index: usize,
        truth: Option<(&Truth, Option<&Arc<PointCloud>>)>,
        inputs: &[(&'static str, &crate::value::Value)],
    ) -> NodeResult<Outputs> {
        let name = format!("frame_{index:06}");
        let ctx = FrameContext {
            node_id: &self.id,
            index,
            name: &name,
            sequence: "",
            path: None,
            seed: crate::seed::frame_seed(1, &self.id, index),
            truth: truth.map(|t| t.0),
            source: truth.and_then(|t| t.1),
            classes: &self.opts.classes,
            out_dir: Some(&self.opts.dir),
            timings_ms: &[],
        };
        self.frames += 1;
        let inputs = Inputs::new(inputs.iter().map(|(n, v)| (*n, Some(*v))).collect());
        match &mut self.node {
            BuiltNode::Stateless(n) => n.process(&ctx, &inputs),
            BuiltNode::Stateful(n) => n.process(&ctx, &inputs),
        }
    }

    /// Runs the node on frame 0 with these inputs.
    pub fn run(&mut self, inputs: &[(&'static str, &crate::value::Value)]) -> NodeResult<Outputs> {
        self.run_frame(0, None, inputs)
    }

    /// Ends the stream: the node's `finish`, with the frame count seen so far.
    pub fn finish(&mut self) -> NodeResult<Option<Metrics>> {
        let ctx = FinishContext {
            node_id: &self.id,
            frames: self.frames,
            classes: &self.opts.classes,
            out_dir: Some(&self.opts.dir),
        };
        match &mut self.node {
            BuiltNode::Stateless(n) => n.finish(&ctx),
            BuiltNode::Stateful(n) => n.finish(&ctx),
        }
    }

    /// Tells a stateful node that a new sequence starts.
    pub fn reset(&mut self) {
        if let BuiltNode::Stateful(n) = &mut self.node {
            n.reset();
        }
    }

    /// True when the plugin built a stateless node.
    pub fn is_stateless(&self) -> bool {
        matches!(self.node, BuiltNode::Stateless(_))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::value::Value;

    #[test]
    fn a_test_node_runs_like_in_a_graph() {
        let mut n = TestNode::build(&Jitter, "j", serde_json::json!({"amount_m": 0.5})).unwrap();
        assert!(n.is_stateless());
        let v = Value::from(PointCloud::from_points(vec![[0.0; 3]; 4]));
        let a = n.run(&[("cloud", &v)]).unwrap();
        let b = n.run(&[("cloud", &v)]).unwrap();
        let c = n.run_frame(1, None, &[("cloud", &v)]).unwrap();
        let pts = |o: &Outputs| match o.get("cloud") {
            Some(Value::Cloud(c)) => c.points.clone(),
            _ => Vec::new(),
        };
        assert_eq!(pts(&a), pts(&b), "same frame, same seed");
        assert_ne!(pts(&a), pts(&c), "another frame, another seed");
        assert!(TestNode::build(&Jitter, "j", serde_json::json!({"amount": 1})).is_err());
        let mut count = TestNode::build(&Count, "c", serde_json::json!({})).unwrap();
        assert!(!count.is_stateless());
        assert!(count.run(&[("cloud", &v)]).is_ok());
    }
}
