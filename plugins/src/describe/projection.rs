//! `describe.projection`: a 6-D silhouette descriptor. The object's points are
//! PCA-aligned (demeaned at the centroid and expressed in the canonical PCA box frame of
//! `describe.obb`), projected onto the three coordinate planes (axes 0–1, 0–2, 1–2), and
//! in each plane the farthest radius is taken in each of 64 equal angular sectors around
//! the centroid (0 for an empty sector). The descriptor `projection` is
//! `[mean, std]` of those 64 radii for each plane, in that order (metres).

use flow_core::prelude::*;

use super::obb::pca_obb;
use crate::geom::to_f64;

/// Angular sectors per plane.
const SECTORS: usize = 64;

/// Parameters of `describe.projection` (none yet).
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ProjectionParams {}

impl Params for ProjectionParams {}

/// The 6-D projection descriptor of the finite points of `points`; `None` without any.
pub fn projection_descriptor(points: &[[f32; 3]]) -> Option<Vec<f32>> {
    let obb = pca_obb(points)?;
    let c = flow_core::objects::centroid(points);
    let planes = [(0usize, 1usize), (0, 2), (1, 2)];
    let mut radii = [[0f64; SECTORS]; 3];
    for p in points.iter().filter(|p| flow_core::cloud::is_finite(p)) {
        let q = to_f64(p);
        let d = [q[0] - c[0], q[1] - c[1], q[2] - c[2]];
        let local: [f64; 3] = [0, 1, 2].map(|k| (0..3).map(|i| obb.rotation[i][k] * d[i]).sum());
        for (plane, &(a, b)) in planes.iter().enumerate() {
            let (x, y) = (local[a], local[b]);
            let r = x.hypot(y);
            let t = (y.atan2(x) + std::f64::consts::PI) / std::f64::consts::TAU;
            let s = ((t * SECTORS as f64) as usize).min(SECTORS - 1);
            radii[plane][s] = radii[plane][s].max(r);
        }
    }
    let mut out = Vec::with_capacity(6);
    for r in &radii {
        let mean = r.iter().sum::<f64>() / SECTORS as f64;
        let var = r.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / SECTORS as f64;
        out.push(mean as f32);
        out.push(var.sqrt() as f32);
    }
    Some(out)
}

/// The `describe.projection` plugin.
pub struct Projection;

impl Plugin for Projection {
    type Params = ProjectionParams;
    fn name(&self) -> &'static str {
        "describe.projection"
    }
    fn doc(&self) -> &'static str {
        "6-D silhouette descriptor: mean and std of the farthest radius in 64 sectors of the \
         three PCA-plane projections"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        super::objects_in("objects to describe")
    }
    fn outputs(&self) -> Vec<PortSpec> {
        super::objects_out("the objects with the descriptor `projection` (one 6-vector)")
    }
    fn build(&self, _: ProjectionParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(ProjectionNode)))
    }
}

struct ProjectionNode;

impl Node for ProjectionNode {
    fn process(&self, _: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let out = super::map_objects(super::objects_of(inputs)?, |o| {
            let d = projection_descriptor(&o.cloud.points)
                .ok_or("describe.projection: the object has no finite point")?;
            o.descriptors.insert("projection".into(), vec![d]);
            Ok(())
        })?;
        Ok(Outputs::new().with("objects", out))
    }
}

#[cfg(test)]
mod tests {
    use super::super::testutil::{axis_angle, rotate, sphere};
    use super::*;

    #[test]
    fn sphere_projections_are_round_and_pose_invariant() {
        let s = sphere(4000, 0.1, [0.0, 0.0, 1.0]);
        let d = projection_descriptor(&s.points).expect("d");
        for plane in 0..3 {
            assert!((d[2 * plane] - 0.1).abs() < 0.005, "{d:?}");
            assert!(d[2 * plane + 1] < 0.005);
        }
        let r = axis_angle([1.0, 2.0, 3.0], 0.7);
        let moved: Vec<[f32; 3]> = s.points.iter().map(|p| rotate(&r, *p)).collect();
        let e = projection_descriptor(&moved).expect("e");
        for k in 0..6 {
            assert!((d[k] - e[k]).abs() < 0.01, "{d:?} vs {e:?}");
        }
    }
}
