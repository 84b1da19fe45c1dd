//! `describe.normals`: per-point surface normals and curvature of every object, by PCA
//! of a k-nearest, radius, or radius-with-max-count neighbourhood (PCL's
//! `NormalEstimation`), oriented towards the sensor by default.

use std::sync::Arc;

use flow_core::prelude::*;
use rayon::prelude::*;
use serde_json::json;

use crate::geom::{Neighbour, SpatialIndex, mean_and_covariance, smallest_eigen, sorted_eigen};

/// Which way normals are flipped after PCA (the eigenvector's sign is arbitrary).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, JsonSchema)]
pub enum Orient {
    /// Towards the viewpoint: `(viewpoint − p)·n ≥ 0` (PCL's `flipNormalTowardsViewpoint`).
    #[default]
    #[serde(rename = "viewpoint")]
    Viewpoint,
    /// Upwards: `n_z ≥ 0` (ground-up lidar data).
    #[serde(rename = "+z")]
    PlusZ,
    /// As the eigen-solver returns it (largest component positive).
    #[serde(rename = "none")]
    None,
}

/// Parameters of `describe.normals`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NormalsParams {
    /// Neighbours per point, the point itself included (PCL's `setKSearch`). With
    /// `radius_m` it is the maximum count (the nearest `k` within the radius). Defaults
    /// to 30 when `radius_m` is not given.
    #[serde(default)]
    #[schemars(range(min = 3))]
    pub k: Option<usize>,
    /// Neighbourhood radius (strict, PCL's `setRadiusSearch`).
    #[serde(default)]
    #[schemars(extend("unit" = "m", "exclusiveMinimum" = 0.0))]
    pub radius_m: Option<f64>,
    /// `viewpoint` (default), `+z` or `none`.
    #[serde(default)]
    pub orient: Orient,
    /// Viewpoint for `orient: viewpoint`; defaults to the cloud's sensor origin.
    #[serde(default)]
    #[schemars(extend("unit" = "m"))]
    pub viewpoint: Option<[f64; 3]>,
    /// Fail the frame when an object has more than this fraction of invalid normals
    /// (fewer than 3 neighbours, degenerate neighbourhood, or non-finite point).
    #[serde(default = "super::default_max_invalid")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub max_invalid_fraction: f64,
}

impl Params for NormalsParams {}

impl NormalsParams {
    /// The neighbourhood these parameters describe.
    pub fn neighbourhood(&self) -> Neighbourhood {
        match (self.k, self.radius_m) {
            (Some(k), Some(r)) => Neighbourhood::Hybrid {
                radius_m: r,
                max: k,
            },
            (None, Some(r)) => Neighbourhood::Radius(r),
            (k, None) => Neighbourhood::Knn(k.unwrap_or(30)),
        }
    }
}

/// A neighbourhood for normal estimation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Neighbourhood {
    /// The `k` nearest points, the point itself included.
    Knn(usize),
    /// Every point strictly closer than the radius.
    Radius(f64),
    /// The nearest `max` points strictly closer than `radius_m` (Open3D's hybrid search).
    Hybrid {
        /// Radius, metres.
        radius_m: f64,
        /// Maximum neighbour count.
        max: usize,
    },
}

/// Normals, curvature and the invalid count of one cloud.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct NormalsResult {
    /// Unit normals; NaN where invalid.
    pub normals: Vec<[f32; 3]>,
    /// `λ0 / (λ0 + λ1 + λ2)` (PCL's surface variation); NaN where invalid.
    pub curvature: Vec<f32>,
    /// Number of invalid normals.
    pub invalid: usize,
}

/// Estimates the normal and curvature of every point of `points` from its neighbourhood
/// among `points` (PCA: eigenvector of the smallest covariance eigenvalue) and orients it.
/// A point is invalid (NaN) when it is not finite, has fewer than 3 neighbours, or its
/// neighbourhood has zero spread.
pub fn estimate_normals(
    points: &[[f32; 3]],
    nb: Neighbourhood,
    orient: Orient,
    viewpoint: [f32; 3],
) -> NormalsResult {
    let index = match nb {
        Neighbourhood::Knn(k) | Neighbourhood::Hybrid { max: k, .. } => {
            SpatialIndex::for_knn(points, k)
        }
        Neighbourhood::Radius(r) => SpatialIndex::for_radius(points, r),
    };
    let per_point: Vec<([f32; 3], f32)> = (0..points.len())
        .into_par_iter()
        .map_init(
            || (Vec::<usize>::new(), Vec::<Neighbour>::new()),
            |(idx, knn), i| {
                let p = &points[i];
                if !flow_core::cloud::is_finite(p) {
                    return ([f32::NAN; 3], f32::NAN);
                }
                match nb {
                    Neighbourhood::Knn(k) => {
                        index.nearest_set(p, k, knn);
                        idx.clear();
                        idx.extend(knn.iter().map(|n| n.index));
                    }
                    Neighbourhood::Radius(r) => index.within(p, r, idx),
                    Neighbourhood::Hybrid { radius_m, max } => {
                        index.nearest_set(p, max, knn);
                        idx.clear();
                        idx.extend(
                            knn.iter()
                                .filter(|n| n.distance < radius_m)
                                .map(|n| n.index),
                        );
                    }
                }
                point_normal(points, idx, p, orient, viewpoint)
            },
        )
        .collect();
    let invalid = per_point.iter().filter(|(n, _)| !n[0].is_finite()).count();
    let (normals, curvature) = per_point.into_iter().unzip();
    NormalsResult {
        normals,
        curvature,
        invalid,
    }
}

/// The oriented normal and curvature at `p` from the neighbours `idx`.
fn point_normal(
    points: &[[f32; 3]],
    idx: &[usize],
    p: &[f32; 3],
    orient: Orient,
    vp: [f32; 3],
) -> ([f32; 3], f32) {
    const INVALID: ([f32; 3], f32) = ([f32::NAN; 3], f32::NAN);
    if idx.len() < 3 {
        return INVALID;
    }
    let Some((_, cov)) = mean_and_covariance(points, idx) else {
        return INVALID;
    };
    let trace = cov.trace();
    if !trace.is_finite() || trace <= 0.0 {
        return INVALID;
    }
    // PCL's closed form; where it has no unique answer (a line, a ball), the iterative
    // solver's pick, as before.
    let (value, v) = smallest_eigen(&cov).unwrap_or_else(|| {
        let (values, vectors) = sorted_eigen(&cov);
        (values[0], vectors.column(0).into_owned())
    });
    let mut n = [v[0] as f32, v[1] as f32, v[2] as f32];
    if !flow_core::cloud::is_finite(&n) {
        return INVALID;
    }
    let flip = match orient {
        Orient::Viewpoint => {
            let d = [vp[0] - p[0], vp[1] - p[1], vp[2] - p[2]];
            d[0] * n[0] + d[1] * n[1] + d[2] * n[2] < 0.0
        }
        Orient::PlusZ => n[2] < 0.0,
        Orient::None => false,
    };
    if flip {
        n = n.map(|v| -v);
    }
    (n, (value / trace).abs() as f32)
}

/// The `describe.normals` plugin.
pub struct Normals;

impl Plugin for Normals {
    type Params = NormalsParams;
    fn name(&self) -> &'static str {
        "describe.normals"
    }
    fn doc(&self) -> &'static str {
        "per-point normals and curvature of each object (PCA of k-nearest / radius \
         neighbourhoods among the object's points), oriented towards the sensor"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        super::objects_in("objects to estimate normals for")
    }
    fn outputs(&self) -> Vec<PortSpec> {
        vec![
            PortSpec::new(
                "objects",
                PortType::Objects,
                "the objects, their clouds with `normals` and `curvature`, and the feature \
                 `normals_invalid` (count)",
            ),
            PortSpec::new(
                "stats",
                PortType::Metrics,
                "`points` and `invalid_normals` over all objects of the frame",
            ),
        ]
    }
    fn build(&self, p: NormalsParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(NormalsNode(p))))
    }
}

struct NormalsNode(NormalsParams);

impl Node for NormalsNode {
    fn process(&self, _: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let p = &self.0;
        let objects = super::objects_of(inputs)?;
        let nb = p.neighbourhood();
        let out = super::map_objects(objects, |o| {
            let vp = p
                .viewpoint
                .map(|v| v.map(|c| c as f32))
                .unwrap_or(o.cloud.viewpoint.origin);
            let r = estimate_normals(&o.cloud.points, nb, p.orient, vp);
            let n = o.cloud.len();
            o.features
                .insert("normals_invalid".into(), r.invalid as f64);
            let cloud = Arc::make_mut(&mut o.cloud);
            cloud.normals = Some(r.normals);
            cloud.curvature = Some(r.curvature);
            if r.invalid as f64 > p.max_invalid_fraction * n as f64 {
                return Err(format!(
                    "{} of {n} normals are invalid ({:.1} % > max_invalid_fraction {:.1} %): \
                     fewer than 3 neighbours or degenerate neighbourhoods; use a larger \
                     `k` / `radius_m`",
                    r.invalid,
                    100.0 * r.invalid as f64 / n.max(1) as f64,
                    100.0 * p.max_invalid_fraction
                ));
            }
            Ok(())
        })?;
        let points: usize = out.items.iter().map(|o| o.cloud.len()).sum();
        let invalid: f64 = out
            .items
            .iter()
            .filter_map(|o| o.features.get("normals_invalid"))
            .sum();
        let mut stats = Metrics::new();
        stats.insert("points".into(), json!(points));
        stats.insert("invalid_normals".into(), json!(invalid as usize));
        Ok(Outputs::new().with("objects", out).with("stats", stats))
    }
}

#[cfg(test)]
mod tests {
    use super::super::testutil::{ctx, single, sphere};
    use super::*;

    fn plane(n: usize, step: f32, z: f32) -> Vec<[f32; 3]> {
        let mut v = Vec::new();
        for i in 0..n {
            for j in 0..n {
                v.push([i as f32 * step, j as f32 * step, z]);
            }
        }
        v
    }

    #[test]
    fn plane_normals_point_to_the_viewpoint_with_zero_curvature() {
        let pts = plane(10, 0.01, 0.5);
        for nb in [
            Neighbourhood::Knn(8),
            Neighbourhood::Radius(0.025),
            Neighbourhood::Hybrid {
                radius_m: 0.025,
                max: 6,
            },
        ] {
            let r = estimate_normals(&pts, nb, Orient::Viewpoint, [0.0; 3]);
            assert_eq!(r.invalid, 0);
            for (n, c) in r.normals.iter().zip(&r.curvature) {
                assert!((n[2] + 1.0).abs() < 1e-6, "{n:?}");
                assert!(c.abs() < 1e-6);
            }
            let up = estimate_normals(&pts, nb, Orient::PlusZ, [0.0; 3]);
            assert!(up.normals.iter().all(|n| (n[2] - 1.0).abs() < 1e-6));
        }
    }

    #[test]
    fn sphere_normals_are_radial() {
        let s = sphere(2000, 0.1, [0.0, 0.0, 1.0]);
        let r = estimate_normals(&s.points, Neighbourhood::Knn(20), Orient::None, [0.0; 3]);
        let truth = s.normals.as_ref().expect("normals");
        for (n, t) in r.normals.iter().zip(truth) {
            let d = (n[0] * t[0] + n[1] * t[1] + n[2] * t[2]).abs();
            assert!(d > 0.999, "{n:?} vs {t:?}");
        }
    }

    #[test]
    fn isolated_and_nan_points_are_invalid() {
        let mut pts = plane(4, 0.01, 0.5);
        pts.push([5.0, 5.0, 5.0]);
        pts.push([f32::NAN; 3]);
        let r = estimate_normals(
            &pts,
            Neighbourhood::Radius(0.02),
            Orient::Viewpoint,
            [0.0; 3],
        );
        assert_eq!(r.invalid, 2);
        assert!(r.normals[16][0].is_nan() && r.normals[17][0].is_nan());
        assert!(r.curvature[16].is_nan());
    }

    #[test]
    fn node_writes_normals_and_refuses_too_many_invalid() {
        let mut pts = plane(5, 0.01, 0.5);
        pts.extend([[3.0, 3.0, 3.0], [4.0, 4.0, 4.0]]);
        let objects = Value::from(single(PointCloud::from_points(pts)));
        let inputs = Inputs::new(vec![("objects", Some(&objects))]);
        let make = |frac: f64| NormalsParams {
            k: Some(5),
            radius_m: Some(0.05),
            orient: Orient::Viewpoint,
            viewpoint: None,
            max_invalid_fraction: frac,
        };
        let err = NormalsNode(make(0.05))
            .process(&ctx(0), &inputs)
            .expect_err("2 of 27 invalid");
        assert!(err.message.contains("2 of 27"), "{}", err.message);
        let out = NormalsNode(make(0.1))
            .process(&ctx(0), &inputs)
            .expect("ok");
        let Some(Value::Objects(o)) = out.get("objects") else {
            panic!("no objects")
        };
        let obj = &o.items[0];
        assert_eq!(obj.cloud.normals.as_ref().map(Vec::len), Some(27));
        assert_eq!(obj.features["normals_invalid"], 2.0);
        let Some(Value::Metrics(m)) = out.get("stats") else {
            panic!("no stats")
        };
        assert_eq!(m["invalid_normals"], 2);
    }

    #[test]
    fn parameters_parse_and_default_to_k30() {
        let p: NormalsParams = serde_json::from_str(r#"{"orient": "+z"}"#).expect("parse");
        assert_eq!(p.orient, Orient::PlusZ);
        assert_eq!(p.neighbourhood(), Neighbourhood::Knn(30));
        assert!(serde_json::from_str::<NormalsParams>(r#"{"kk": 3}"#).is_err());
    }
}
