//! `cluster.truth`: the ground truth's segmentation, for measuring what follows it apart
//! from a real segmenter. Each true instance that has at least `min_size` points of the
//! input cloud becomes one object (in instance-id order); background points and points of
//! smaller instances are left out. A classifier after it scores its best case: every part
//! whole and alone, as far as the sensor sees it. The frame must carry per-point truth
//! (a simulator source, or `--truth` files with instances).

use std::collections::BTreeMap;

use flow_core::prelude::*;

use crate::groundtruth::PointTruth;

/// Parameters of `cluster.truth`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TruthParams {
    /// Instances with fewer points than this in the input cloud are left out.
    #[serde(default = "one")]
    #[schemars(range(min = 1))]
    pub min_size: usize,
}

fn one() -> usize {
    1
}

impl Params for TruthParams {}

/// The `cluster.truth` plugin.
pub struct TruthClusters;

impl Plugin for TruthClusters {
    type Params = TruthParams;
    fn name(&self) -> &'static str {
        "cluster.truth"
    }
    fn doc(&self) -> &'static str {
        "one object per true instance, from the frame's per-point ground truth: the perfect \
         segmentation, to score classifiers and describers apart from the segmenter"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        super::ports().0
    }
    fn outputs(&self) -> Vec<PortSpec> {
        super::ports().1
    }
    fn build(&self, p: TruthParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(TruthNode { p })))
    }
}

struct TruthNode {
    p: TruthParams,
}

impl Node for TruthNode {
    fn process(&self, ctx: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let cloud = inputs.cloud("cloud")?;
        let truth = PointTruth::from_ctx(ctx).ok_or_else(|| {
            NodeError::new(
                "this frame has no per-point ground truth (cluster.truth needs a simulator \
                 source, or `--truth` files with instances)",
            )
        })?;
        let mut by_instance: BTreeMap<i32, Vec<usize>> = BTreeMap::new();
        for i in cloud.valid_indices() {
            let id = truth.instance_of(&cloud.points[i]);
            if id >= 0 {
                by_instance.entry(id).or_default().push(i);
            }
        }
        let clusters: Vec<Vec<usize>> = by_instance
            .into_values()
            .filter(|idx| idx.len() >= self.p.min_size)
            .collect();
        Ok(super::outputs(cloud, clusters))
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use flow_core::testkit::TestNode;
    use flow_core::truth::{Truth, TruthObject};
    use serde_json::json;

    use super::*;

    fn object(id: i64, label: &str) -> TruthObject {
        TruthObject {
            id,
            label: label.into(),
            obb: None,
            track: None,
        }
    }

    fn objects(out: &Outputs) -> Vec<Vec<usize>> {
        let Some(Value::Objects(o)) = out.get("objects") else {
            panic!("no objects")
        };
        o.items.iter().map(|x| x.indices.clone()).collect()
    }

    #[test]
    fn each_true_instance_becomes_one_object_and_background_is_left_out() {
        let source = Arc::new(PointCloud::from_points(
            (0..8).map(|i| [i as f32, 0.0, 1.0]).collect::<Vec<_>>(),
        ));
        let truth = Truth {
            instance: Some(vec![7, 3, -1, 7, 3, 7, -1, 3]),
            class: None,
            objects: vec![object(3, "tee"), object(7, "elbow")],
        };
        // The node sees a filtered copy: source points 0 and 4 gone, a NaN added.
        let mut pts: Vec<[f32; 3]> = [1, 2, 3, 5, 6, 7].map(|i| source.points[i]).to_vec();
        pts.push([f32::NAN; 3]);
        let input = Value::from(PointCloud::from_points(pts));
        let mut node = TestNode::build(&TruthClusters, "objects", json!({})).unwrap();
        let out = node
            .run_truth(0, &truth, &source, &[("cloud", &input)])
            .unwrap();
        // Instance 3 (input points 0 and 5) first, then 7 (points 2 and 3).
        assert_eq!(objects(&out), vec![vec![0, 5], vec![2, 3]]);

        let mut node = TestNode::build(&TruthClusters, "objects", json!({"min_size": 3})).unwrap();
        let out = node
            .run_truth(0, &truth, &source, &[("cloud", &input)])
            .unwrap();
        assert!(objects(&out).is_empty());
    }

    #[test]
    fn a_frame_without_truth_is_an_error_that_says_so() {
        let input = Value::from(PointCloud::from_points(vec![[0.0, 0.0, 1.0]]));
        let mut node = TestNode::build(&TruthClusters, "objects", json!({})).unwrap();
        let err = node.run(&[("cloud", &input)]).expect_err("no truth");
        assert!(err.message.contains("ground truth"), "{}", err.message);
    }
}
