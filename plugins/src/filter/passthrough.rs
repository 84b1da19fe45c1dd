//! `filter.passthrough`: keeps the points inside per-axis ranges (a crop box).

use flow_core::prelude::*;

/// Parameters of `filter.passthrough`; an axis without a range is not limited.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PassthroughParams {
    /// Range `[min, max]` of x, inclusive.
    #[serde(default)]
    #[schemars(extend("unit" = "m"))]
    pub x: Option<[f64; 2]>,
    /// Range `[min, max]` of y, inclusive.
    #[serde(default)]
    #[schemars(extend("unit" = "m"))]
    pub y: Option<[f64; 2]>,
    /// Range `[min, max]` of z, inclusive.
    #[serde(default)]
    #[schemars(extend("unit" = "m"))]
    pub z: Option<[f64; 2]>,
    /// Keep the points outside the box instead (PCL's `negative`).
    #[serde(default)]
    pub negative: bool,
}

impl Params for PassthroughParams {
    fn validate(&self) -> Vec<ParamIssue> {
        [("x", self.x), ("y", self.y), ("z", self.z)]
            .into_iter()
            .filter_map(|(axis, r)| {
                let [lo, hi] = r?;
                (lo > hi)
                    .then(|| ParamIssue::new(axis, format!("range [{lo}, {hi}] has min > max")))
            })
            .collect()
    }
}

/// The `filter.passthrough` plugin.
pub struct Passthrough;

impl Plugin for Passthrough {
    type Params = PassthroughParams;
    fn name(&self) -> &'static str {
        "filter.passthrough"
    }
    fn doc(&self) -> &'static str {
        "keeps the points inside per-axis ranges (a crop box), or outside with `negative`"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        vec![PortSpec::new("cloud", PortType::Cloud, "cloud to crop")]
    }
    fn outputs(&self) -> Vec<PortSpec> {
        vec![PortSpec::new("cloud", PortType::Cloud, "the points kept")]
    }
    fn build(&self, p: PassthroughParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(PassthroughNode(p))))
    }
}

struct PassthroughNode(PassthroughParams);

impl Node for PassthroughNode {
    fn process(&self, _: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let p = &self.0;
        let cloud = inputs.cloud("cloud")?;
        Ok(Outputs::new().with("cloud", crop(cloud, [p.x, p.y, p.z], p.negative)))
    }
}

/// The points of `cloud` inside the ranges (outside with `negative`); non-finite points are dropped.
///
/// Limits are compared in `f32`, as PCL's `PassThrough` does, so a limit written as
/// `-0.1` keeps a point stored as `-0.1f32`.
pub fn crop(cloud: &PointCloud, ranges: [Option<[f64; 2]>; 3], negative: bool) -> PointCloud {
    let ranges = ranges.map(|r| r.map(|[lo, hi]| [lo as f32, hi as f32]));
    let inside =
        |p: &[f32; 3]| (0..3).all(|k| ranges[k].is_none_or(|[lo, hi]| (lo..=hi).contains(&p[k])));
    let keep: Vec<bool> = cloud
        .points
        .iter()
        .map(|p| flow_core::cloud::is_finite(p) && inside(p) != negative)
        .collect();
    cloud.select_mask(&keep)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_inside_inclusive_and_inverts_with_negative() {
        let c = PointCloud::from_points(vec![
            [0.0, 0.0, 0.5],
            [0.2, 0.0, 0.5],
            [-0.1, 0.1, 0.4],
            [f32::NAN, 0.0, 0.0],
        ]);
        let r = [Some([-0.1, 0.1]), None, Some([0.0, 0.5])];
        assert_eq!(
            crop(&c, r, false).points,
            vec![[0.0, 0.0, 0.5], [-0.1, 0.1, 0.4]]
        );
        assert_eq!(crop(&c, r, true).points, vec![[0.2, 0.0, 0.5]]);
        assert_eq!(crop(&c, [None; 3], false).len(), 3);
    }

    #[test]
    fn min_above_max_is_a_parameter_error() {
        let p = PassthroughParams {
            x: Some([1.0, 0.0]),
            y: None,
            z: None,
            negative: false,
        };
        assert_eq!(p.validate()[0].field, "x");
    }
}
