//! `describe.obb`: the PCA oriented bounding box of every object.
//!
//! Axes are the eigenvectors of the covariance of the object's (finite) points about
//! their mean; the box is the tight range of the points along them. Canonical form, so
//! that a box does not flip from frame to frame (user-needs item 9):
//! - axes ordered by extent, largest first (`extent[0] ≥ extent[1] ≥ extent[2]`);
//! - sign rule: axis 0 has a non-negative x component, axis 1 a non-negative y
//!   component (each falls back to the next coordinate, cyclically, when that component
//!   is below 1e-6 in magnitude); axis 2 = axis 0 × axis 1, so the frame is right-handed.
//!
//! For a box lying flat in front of a camera looking down +z this makes axis 2 point away
//! from the camera and keeps the in-plane axes continuous except where the long axis
//! crosses the y axis.

use flow_core::prelude::*;
use nalgebra::{Matrix3, Vector3};

use crate::geom::{mean_and_covariance, sorted_eigen, to_f64};

/// How the box is fitted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum ObbMethod {
    /// Principal axes of the points' covariance.
    #[default]
    Pca,
}

/// Parameters of `describe.obb`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ObbParams {
    /// `pca` (the only method so far; a minimum-volume `minimal` is planned).
    #[serde(default)]
    pub method: ObbMethod,
}

impl Params for ObbParams {}

/// Flips `v` so that its component `order[0]` is non-negative, falling back to
/// `order[1]`, `order[2]` when a component is about zero.
fn fix_sign(v: Vector3<f64>, order: [usize; 3]) -> Vector3<f64> {
    for k in order {
        if v[k].abs() >= 1e-6 {
            return if v[k] < 0.0 { -v } else { v };
        }
    }
    v
}

/// The canonical PCA box of the finite points of `points`; `None` when there is none.
pub fn pca_obb(points: &[[f32; 3]]) -> Option<Obb> {
    let valid: Vec<usize> = (0..points.len())
        .filter(|&i| flow_core::cloud::is_finite(&points[i]))
        .collect();
    let (mean, cov) = mean_and_covariance(points, &valid)?;
    let (_, vecs) = sorted_eigen(&cov);
    let axes: [Vector3<f64>; 3] = [0, 1, 2].map(|k| vecs.column(k).into_owned());
    let range = |a: &Vector3<f64>| {
        valid.iter().fold((f64::MAX, f64::MIN), |(lo, hi), &i| {
            let t = (Vector3::from(to_f64(&points[i])) - mean).dot(a);
            (lo.min(t), hi.max(t))
        })
    };
    // Order by extent, largest first; ties keep the larger eigenvalue first.
    let mut cand: Vec<(Vector3<f64>, (f64, f64))> =
        axes.iter().rev().map(|a| (*a, range(a))).collect();
    cand.sort_by(|x, y| (y.1.1 - y.1.0).total_cmp(&(x.1.1 - x.1.0)));
    let a0 = fix_sign(cand[0].0, [0, 1, 2]);
    let a1 = fix_sign(cand[1].0, [1, 2, 0]);
    let a2 = a0.cross(&a1).normalize();
    let frame = [a0, a1, a2];
    let mut extent = [0.0; 3];
    let mut center = mean;
    for (k, a) in frame.iter().enumerate() {
        let (lo, hi) = range(a);
        extent[k] = hi - lo;
        center += a * (0.5 * (lo + hi));
    }
    let r = Matrix3::from_columns(&frame);
    let rotation = [0, 1, 2].map(|i| [r[(i, 0)], r[(i, 1)], r[(i, 2)]]);
    let obb = Obb {
        center: [center[0], center[1], center[2]],
        extent,
        rotation,
    };
    let finite = obb.center.iter().chain(&obb.extent).all(|v| v.is_finite())
        && obb.rotation.iter().flatten().all(|v| v.is_finite());
    finite.then_some(obb)
}

/// The `describe.obb` plugin.
pub struct OrientedBox;

impl Plugin for OrientedBox {
    type Params = ObbParams;
    fn name(&self) -> &'static str {
        "describe.obb"
    }
    fn doc(&self) -> &'static str {
        "PCA oriented bounding box per object: right-handed, axes by extent (largest first), \
         signs canonical (axis 0 x ≥ 0, axis 1 y ≥ 0)"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        super::objects_in("objects to box")
    }
    fn outputs(&self) -> Vec<PortSpec> {
        super::objects_out("the objects with `obb` set")
    }
    fn build(&self, p: ObbParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(ObbNode(p))))
    }
}

struct ObbNode(ObbParams);

impl Node for ObbNode {
    fn process(&self, _: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let ObbMethod::Pca = self.0.method;
        let out = super::map_objects(super::objects_of(inputs)?, |o| {
            o.obb = Some(
                pca_obb(&o.cloud.points).ok_or("describe.obb: the object has no finite point")?,
            );
            Ok(())
        })?;
        Ok(Outputs::new().with("objects", out))
    }
}

#[cfg(test)]
mod tests {
    use super::super::testutil::{axis_angle, box_surface, ctx, rotate, single};
    use super::*;
    use proptest::prelude::*;

    fn column(r: &[[f64; 3]; 3], k: usize) -> [f64; 3] {
        [r[0][k], r[1][k], r[2][k]]
    }

    fn check_canonical(o: &flow_core::truth::Obb) {
        let m = Matrix3::from_fn(|i, j| o.rotation[i][j]);
        assert!((m.determinant() - 1.0).abs() < 1e-9, "right-handed");
        assert!((m.transpose() * m - Matrix3::identity()).norm() < 1e-9);
        assert!(o.extent[0] >= o.extent[1] && o.extent[1] >= o.extent[2]);
        assert!(o.rotation[0][0] >= -1e-6, "axis 0 has x >= 0");
        assert!(o.rotation[1][1] >= -1e-6, "axis 1 has y >= 0");
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        #[test]
        fn recovers_a_rotated_box(
            ax in prop::array::uniform3(-1.0f64..1.0),
            angle in 0.0f64..std::f64::consts::PI,
            scale in 0.05f64..2.0,
            c in prop::array::uniform3(-3.0f64..3.0),
        ) {
            prop_assume!(ax.iter().map(|v| v * v).sum::<f64>() > 1e-3);
            let ext = [0.3 * scale, 0.2 * scale, 0.1 * scale];
            let r = axis_angle(ax, angle);
            let pts: Vec<[f32; 3]> = box_surface(ext, [0.0; 3], 0.01 * scale)
                .into_iter()
                .map(|p| {
                    let q = rotate(&r, p);
                    [q[0] + c[0] as f32, q[1] + c[1] as f32, q[2] + c[2] as f32]
                })
                .collect();
            let o = pca_obb(&pts).expect("box");
            check_canonical(&o);
            for k in 0..3 {
                prop_assert!((o.extent[k] - ext[k]).abs() < 0.01 * ext[k],
                    "extent {k}: {} vs {}", o.extent[k], ext[k]);
                let (a, t) = (column(&o.rotation, k), column(&r, k));
                let cos = (a[0] * t[0] + a[1] * t[1] + a[2] * t[2]).abs().min(1.0);
                prop_assert!(cos.acos().to_degrees() < 1.0, "axis {k}");
                prop_assert!((o.center[k] - c[k]).abs() < 1e-4 + 1e-3 * scale);
            }
        }
    }

    #[test]
    fn signs_are_stable_under_small_rotations() {
        // A box rotated by nearby angles keeps its axes (no flip).
        let pts = box_surface([0.3, 0.2, 0.1], [0.0, 0.0, 0.5], 0.01);
        let mut prev: Option<flow_core::truth::Obb> = None;
        for step in 0..20 {
            let r = axis_angle([0.1, 0.2, 1.0], 0.05 * step as f64);
            let moved: Vec<[f32; 3]> = pts.iter().map(|p| rotate(&r, *p)).collect();
            let o = pca_obb(&moved).expect("box");
            check_canonical(&o);
            if let Some(p) = &prev {
                for k in 0..3 {
                    let (a, b) = (column(&o.rotation, k), column(&p.rotation, k));
                    assert!(
                        a[0] * b[0] + a[1] * b[1] + a[2] * b[2] > 0.9,
                        "flip at {step}"
                    );
                }
            }
            prev = Some(o);
        }
    }

    #[test]
    fn node_sets_the_box_and_handles_nan() {
        let mut pts = box_surface([0.2, 0.1, 0.05], [0.0, 0.0, 0.5], 0.01);
        pts.push([f32::NAN; 3]);
        let v = Value::from(single(PointCloud::from_points(pts)));
        let out = ObbNode(ObbParams {
            method: ObbMethod::Pca,
        })
        .process(&ctx(0), &Inputs::new(vec![("objects", Some(&v))]))
        .expect("ok");
        let Some(Value::Objects(o)) = out.get("objects") else {
            panic!()
        };
        let b = o.items[0].obb.as_ref().expect("obb");
        assert!((b.extent[0] - 0.2).abs() < 1e-5 && (b.center[2] - 0.5).abs() < 1e-5);
        assert!(pca_obb(&[[f32::NAN; 3]]).is_none());
    }
}
