//! `filter.finite`: drops points with a NaN or infinite coordinate.

use flow_core::prelude::*;

/// Parameters of `filter.finite`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FiniteParams {
    /// Keep the sensor layout (width × height) and leave invalid points as NaN,
    /// instead of dropping them (PCL's `keep_organized`).
    #[serde(default)]
    pub keep_organized: bool,
}

impl Params for FiniteParams {}

/// The `filter.finite` plugin.
pub struct Finite;

impl Plugin for Finite {
    type Params = FiniteParams;
    fn name(&self) -> &'static str {
        "filter.finite"
    }
    fn doc(&self) -> &'static str {
        "drops points with a NaN or infinite coordinate (invalid returns)"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        vec![PortSpec::new(
            "cloud",
            PortType::Cloud,
            "cloud, possibly with invalid points",
        )]
    }
    fn outputs(&self) -> Vec<PortSpec> {
        vec![PortSpec::new("cloud", PortType::Cloud, "the finite points")]
    }
    fn build(&self, p: FiniteParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(FiniteNode(p))))
    }
}

struct FiniteNode(FiniteParams);

impl Node for FiniteNode {
    fn process(&self, _: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let cloud = inputs.cloud("cloud")?;
        if self.0.keep_organized {
            let mut c = PointCloud::clone(cloud);
            for p in &mut c.points {
                if !flow_core::cloud::is_finite(p) {
                    *p = [f32::NAN; 3];
                }
            }
            return Ok(Outputs::new().with("cloud", c));
        }
        Ok(Outputs::new().with("cloud", keep_finite(cloud)))
    }
}

/// The finite points of `cloud`, unorganized, with all their attributes.
pub fn keep_finite(cloud: &PointCloud) -> PointCloud {
    cloud.select_mask(&cloud.valid_mask())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drops_nan_and_inf_and_keeps_attributes() {
        let mut c = PointCloud::from_points(vec![
            [0.0, 0.0, 1.0],
            [f32::NAN, 0.0, 0.0],
            [1.0, f32::INFINITY, 0.0],
            [2.0, 2.0, 2.0],
        ]);
        c.width = 2;
        c.height = 2;
        c.intensity = Some(vec![1.0, 2.0, 3.0, 4.0]);
        let f = keep_finite(&c);
        assert_eq!(f.points, vec![[0.0, 0.0, 1.0], [2.0, 2.0, 2.0]]);
        assert_eq!(f.intensity, Some(vec![1.0, 4.0]));
        assert_eq!((f.width, f.height), (2, 1));
        assert!(keep_finite(&PointCloud::from_points(vec![[f32::NAN; 3]; 3])).is_empty());
    }
}
