//! A plugin in its own crate: `example.scale` multiplies every coordinate by a factor.
//! The binary is the `flow` CLI with the built-in plugins plus this one.

use flow_core::prelude::*;

/// Parameters of `example.scale`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
struct ScaleParams {
    /// Factor applied to x, y and z.
    #[schemars(range(min = 0.0))]
    factor: f32,
}

impl Params for ScaleParams {}

/// The plugin: its name, doc, ports and how to build a node from parameters.
struct Scale;

impl Plugin for Scale {
    type Params = ScaleParams;
    fn name(&self) -> &'static str {
        "example.scale"
    }
    fn doc(&self) -> &'static str {
        "multiplies every coordinate by a factor"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        vec![PortSpec::new("cloud", PortType::Cloud, "cloud to scale")]
    }
    fn outputs(&self) -> Vec<PortSpec> {
        vec![PortSpec::new("cloud", PortType::Cloud, "scaled cloud")]
    }
    fn build(&self, p: ScaleParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(ScaleNode(p.factor))))
    }
}

/// The node: stateless, so the runtime may run it on many frames at once.
struct ScaleNode(f32);

impl Node for ScaleNode {
    fn process(&self, _: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let mut cloud = PointCloud::clone(inputs.cloud("cloud")?);
        for p in &mut cloud.points {
            *p = p.map(|v| v * self.0);
        }
        Ok(Outputs::new().with("cloud", cloud))
    }
}

fn main() {
    let mut registry = flow::builtin_registry();
    registry.add(Scale);
    std::process::exit(flow::main_with(registry));
}
