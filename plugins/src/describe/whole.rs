//! `cluster.whole`: the whole frame as one object (its finite points), for single-object
//! inputs such as pre-segmented clusters; lives with the describe family, which it feeds.

use std::sync::Arc;

use flow_core::prelude::*;

/// Parameters of `cluster.whole` (none).
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct WholeParams {}

impl Params for WholeParams {}

/// The `cluster.whole` plugin.
pub struct Whole;

impl Plugin for Whole {
    type Params = WholeParams;
    fn name(&self) -> &'static str {
        "cluster.whole"
    }
    fn doc(&self) -> &'static str {
        "the whole frame (its finite points) as a single object"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        vec![PortSpec::new("cloud", PortType::Cloud, "the frame's cloud")]
    }
    fn outputs(&self) -> Vec<PortSpec> {
        vec![PortSpec::new(
            "objects",
            PortType::Objects,
            "one object holding every finite point (none when the cloud has none)",
        )]
    }
    fn build(&self, _: WholeParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(WholeNode)))
    }
}

struct WholeNode;

impl Node for WholeNode {
    fn process(&self, _: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let cloud = inputs.cloud("cloud")?;
        let idx = cloud.valid_indices();
        let items = if idx.is_empty() {
            Vec::new()
        } else {
            vec![Object::from_indices(cloud, idx)]
        };
        Ok(Outputs::new().with(
            "objects",
            Objects {
                cloud: Arc::clone(cloud),
                items,
            },
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::super::testutil::ctx;
    use super::*;

    #[test]
    fn one_object_of_the_finite_points() {
        let c = Value::from(PointCloud::from_points(vec![
            [0.0; 3],
            [f32::NAN; 3],
            [1.0; 3],
        ]));
        let out = WholeNode
            .process(&ctx(0), &Inputs::new(vec![("cloud", Some(&c))]))
            .expect("ok");
        let Some(Value::Objects(o)) = out.get("objects") else {
            panic!()
        };
        assert_eq!(o.items.len(), 1);
        assert_eq!(o.items[0].indices, vec![0, 2]);
        assert_eq!(o.items[0].centroid, [0.5; 3]);
    }
}
