//! `describe.geometric`: scalar shape features of every object from its PCA box
//! (`describe.obb`'s canonical box), stored in `features`:
//!
//! | name | meaning |
//! | --- | --- |
//! | `length`, `width`, `height` | box extents, largest first (m) |
//! | `volume` | `length·width·height` (m³) |
//! | `footprint_xy` | area of the convex hull of the points projected on the sensor xy plane (m²) |
//! | `density` | points / max(volume, 1e-9 m³) |
//! | `density_range2` | `density · range²`, compensating the 1/range² fall-off of sensor sampling |
//! | `pca_z_cosine` | \|cos\| of the angle between the longest axis and the sensor z axis |
//! | `points` | finite point count |
//! | `range` | distance from the viewpoint (sensor origin) to the centroid (m) |

use flow_core::prelude::*;

use super::obb::pca_obb;
use crate::geom::convex_hull_2d;

/// Parameters of `describe.geometric` (none yet).
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct GeometricParams {}

impl Params for GeometricParams {}

/// Area of the convex hull of 2-D points (shoelace over [`convex_hull_2d`]).
fn hull_area(p: Vec<[f64; 2]>) -> f64 {
    let hull: Vec<[f64; 2]> = convex_hull_2d(&p).iter().map(|&i| p[i]).collect();
    if hull.len() < 3 {
        return 0.0;
    }
    let n = hull.len();
    let twice: f64 = (0..n)
        .map(|i| {
            let (a, b) = (hull[i], hull[(i + 1) % n]);
            a[0] * b[1] - a[1] * b[0]
        })
        .sum();
    twice.abs() / 2.0
}

/// The geometric features of the finite points of `points` seen from `viewpoint`;
/// `None` when there is no finite point.
pub fn geometric_features(
    points: &[[f32; 3]],
    viewpoint: [f32; 3],
) -> Option<Vec<(&'static str, f64)>> {
    let obb = pca_obb(points)?;
    let finite: Vec<&[f32; 3]> = points
        .iter()
        .filter(|p| flow_core::cloud::is_finite(p))
        .collect();
    let n = finite.len() as f64;
    let c = flow_core::objects::centroid(points);
    let range = (0..3)
        .map(|k| (c[k] - viewpoint[k] as f64).powi(2))
        .sum::<f64>()
        .sqrt();
    let [l, w, h] = obb.extent;
    let volume = l * w * h;
    let density = n / volume.max(1e-9);
    let footprint = hull_area(finite.iter().map(|p| [p[0] as f64, p[1] as f64]).collect());
    Some(vec![
        ("length", l),
        ("width", w),
        ("height", h),
        ("volume", volume),
        ("footprint_xy", footprint),
        ("density", density),
        ("density_range2", density * range * range),
        ("pca_z_cosine", obb.rotation[2][0].abs()),
        ("points", n),
        ("range", range),
    ])
}

/// The `describe.geometric` plugin.
pub struct Geometric;

impl Plugin for Geometric {
    type Params = GeometricParams;
    fn name(&self) -> &'static str {
        "describe.geometric"
    }
    fn doc(&self) -> &'static str {
        "scalar shape features per object (PCA box sizes, volume, xy footprint, density, \
         pca_z_cosine, points, range)"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        super::objects_in("objects to measure")
    }
    fn outputs(&self) -> Vec<PortSpec> {
        super::objects_out("the objects with their geometric `features`")
    }
    fn build(&self, _: GeometricParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(GeometricNode)))
    }
}

struct GeometricNode;

impl Node for GeometricNode {
    fn process(&self, _: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let out = super::map_objects(super::objects_of(inputs)?, |o| {
            let f = geometric_features(&o.cloud.points, o.cloud.viewpoint.origin)
                .ok_or("describe.geometric: the object has no finite point")?;
            for (k, v) in f {
                o.features.insert(k.into(), v);
            }
            Ok(())
        })?;
        Ok(Outputs::new().with("objects", out))
    }
}

#[cfg(test)]
mod tests {
    use super::super::testutil::box_surface;
    use super::*;

    #[test]
    fn box_features() {
        let pts = box_surface([0.4, 0.2, 0.1], [0.0, 0.0, 2.0], 0.01);
        let f: std::collections::BTreeMap<_, _> = geometric_features(&pts, [0.0; 3])
            .expect("features")
            .into_iter()
            .collect();
        assert!((f["length"] - 0.4).abs() < 1e-5 && (f["height"] - 0.1).abs() < 1e-5);
        assert!((f["volume"] - 0.008).abs() < 1e-6);
        assert!((f["footprint_xy"] - 0.08).abs() < 1e-5);
        assert!((f["range"] - 2.0).abs() < 1e-5);
        assert!(f["pca_z_cosine"] < 1e-6);
        assert_eq!(f["points"], pts.len() as f64);
        assert!((f["density_range2"] - 4.0 * f["density"]).abs() < 1e-6 * f["density"]);
    }

    #[test]
    fn hull_area_of_a_square_with_inner_points() {
        let p = vec![
            [0.0, 0.0],
            [1.0, 0.0],
            [1.0, 1.0],
            [0.0, 1.0],
            [0.5, 0.5],
            [0.5, 0.0],
        ];
        assert!((hull_area(p) - 1.0).abs() < 1e-12);
        assert_eq!(hull_area(vec![[0.0, 0.0], [1.0, 1.0]]), 0.0);
    }
}
