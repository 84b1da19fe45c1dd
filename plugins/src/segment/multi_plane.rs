//! `segment.multi_plane`: several planes, one after the other, by the RANSAC of
//! `segment.ransac_plane` (PCL users' loop: segment, extract the inliers, repeat).
//!
//! Plane `k` is fitted to the points no earlier plane took, with the seed `seed + k` (so
//! the first plane is exactly what `segment.ransac_plane` finds with the same seed). The loop
//! stops after `max_planes` planes, when a plane has fewer than `min_inliers` inliers (that
//! plane is not kept), or when no more than `stop_fraction` of the finite points remain.
//! With `connected_m`, only the largest connected part of a plane's inliers is kept and the
//! other parts go back to the pool, so a strip of another surface that happens to cut the
//! plane (pcl#2925) is not glued to it.
//!
//! Outputs `planes` (every plane's inliers, plane after plane, each point's `labels` entry
//! its plane number from 0), `rest` (the finite points of no plane) and `objects` (one object
//! per plane over the input cloud). Each frame notes `planes`, `inliers` (all planes) and
//! `rest`.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use flow_core::prelude::*;

use super::ransac_plane::{
    RansacConfig, axis_constraint, ransac_plane_among, validate_plane, warn_scale,
};
use crate::geom::{self, SpatialIndex};

/// Parameters of `segment.multi_plane`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct MultiPlaneParams {
    /// A point is an inlier when its distance to the plane is strictly below this.
    #[schemars(extend("unit" = "m", "exclusiveMinimum" = 0.0))]
    pub threshold_m: f64,
    /// Most planes extracted. Default 3.
    #[serde(default = "default_planes")]
    #[schemars(range(min = 1))]
    pub max_planes: usize,
    /// A plane with fewer inliers (after the connectivity check) ends the loop and is not
    /// kept. Default 100.
    #[serde(default = "default_min_inliers")]
    #[schemars(range(min = 3))]
    pub min_inliers: usize,
    /// The loop stops once no more than this fraction of the finite points remains
    /// (the PCL tutorial's 0.3). Default 0.3; 0 never stops on it.
    #[serde(default = "default_stop")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub stop_fraction: f64,
    /// Keep only the largest connected part of each plane's inliers, two inliers being
    /// connected when closer than this. Default: no check.
    #[serde(default)]
    #[schemars(extend("unit" = "m", "exclusiveMinimum" = 0.0))]
    pub connected_m: Option<f64>,
    /// Most hypotheses per plane. Default 1000.
    #[serde(default = "default_iterations")]
    #[schemars(range(min = 1))]
    pub max_iterations: usize,
    /// Adaptive-stop probability, as `segment.ransac_plane`. Default 0.99.
    #[serde(default = "default_probability")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub probability: f64,
    /// Only planes whose normal is within `max_angle_deg` of this axis are accepted.
    #[serde(default)]
    pub axis: Option<[f64; 3]>,
    /// Largest angle between a plane normal and `axis`. Default 10°.
    #[serde(default = "default_angle")]
    #[schemars(range(min = 0.0, max = 90.0), extend("unit" = "deg"))]
    pub max_angle_deg: f64,
    /// Least-squares refit and reselection of each plane's inliers. Default true.
    #[serde(default = "yes")]
    pub refine: bool,
    /// Seed of plane 0 (plane `k` uses `seed + k`); default: derived from the graph seed,
    /// node and frame.
    #[serde(default)]
    pub seed: Option<u64>,
}

fn default_planes() -> usize {
    3
}
fn default_min_inliers() -> usize {
    100
}
fn default_stop() -> f64 {
    0.3
}
fn default_iterations() -> usize {
    1000
}
fn default_probability() -> f64 {
    0.99
}
fn default_angle() -> f64 {
    10.0
}
fn yes() -> bool {
    true
}

impl Params for MultiPlaneParams {
    fn validate(&self) -> Vec<ParamIssue> {
        let mut v = validate_plane(self.threshold_m, self.axis);
        if let Some(c) = self.connected_m
            && !(c.is_finite() && c > 0.0)
        {
            v.push(ParamIssue::new(
                "connected_m",
                "must be a positive number of metres",
            ));
        }
        v
    }
}

/// The settings of [`multi_plane`].
#[derive(Clone, Debug)]
pub struct MultiPlaneConfig {
    /// The RANSAC of every plane; plane `k` uses `ransac.seed + k`.
    pub ransac: RansacConfig,
    /// Most planes.
    pub max_planes: usize,
    /// Fewest inliers of a kept plane.
    pub min_inliers: usize,
    /// Stop once no more than this fraction of the finite points remains.
    pub stop_fraction: f64,
    /// Connectivity distance of the largest-part check, metres.
    pub connected: Option<f64>,
}

/// One plane of [`multi_plane`].
#[derive(Clone, Debug, PartialEq)]
pub struct FoundPlane {
    /// Plane `(a, b, c, d)`, unit normal, oriented as `segment.ransac_plane` orients it.
    pub coefficients: [f64; 4],
    /// Indices of its inliers in the cloud, ascending.
    pub inliers: Vec<usize>,
}

/// Sequential RANSAC planes of the finite points of `cloud` (see the module doc).
pub fn multi_plane(cloud: &PointCloud, cfg: &MultiPlaneConfig) -> Vec<FoundPlane> {
    let mut remaining = cloud.valid_indices();
    let total = remaining.len();
    let mut planes = Vec::new();
    let mut taken = vec![false; cloud.len()];
    for k in 0..cfg.max_planes {
        if remaining.len() < 3 || remaining.len() as f64 <= cfg.stop_fraction * total as f64 {
            break;
        }
        let mut rc = cfg.ransac.clone();
        rc.seed = cfg.ransac.seed.wrapping_add(k as u64);
        let Some(fit) = ransac_plane_among(&cloud.points, &remaining, cloud.viewpoint.origin, &rc)
        else {
            break;
        };
        let mut inliers = fit.inliers;
        if let Some(tol) = cfg.connected {
            let index = SpatialIndex::for_radius_subset(&cloud.points, &inliers, tol);
            let parts = geom::connected_components(&index, &cloud.points, tol);
            // The largest part; the earliest seed wins a tie.
            let mut best: Vec<usize> = Vec::new();
            for part in parts {
                if part.len() > best.len() {
                    best = part;
                }
            }
            best.sort_unstable();
            inliers = best;
        }
        if inliers.len() < cfg.min_inliers.max(1) {
            break;
        }
        for &i in &inliers {
            taken[i] = true;
        }
        remaining.retain(|&i| !taken[i]);
        planes.push(FoundPlane {
            coefficients: fit.coefficients,
            inliers,
        });
    }
    planes
}

/// The `segment.multi_plane` plugin.
pub struct MultiPlane;

impl Plugin for MultiPlane {
    type Params = MultiPlaneParams;
    fn name(&self) -> &'static str {
        "segment.multi_plane"
    }
    fn doc(&self) -> &'static str {
        "up to `max_planes` planes one after the other, each by segment.ransac_plane's RANSAC on \
         the points left (seed + k for plane k); stops below `min_inliers` or once no more than \
         `stop_fraction` of the points remain; optional largest-connected-part check"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        vec![PortSpec::new("cloud", PortType::Cloud, "cloud to segment")]
    }
    fn outputs(&self) -> Vec<PortSpec> {
        vec![
            PortSpec::new(
                "planes",
                PortType::Cloud,
                "every plane's inliers, plane after plane; `labels` holds the plane number",
            ),
            PortSpec::new(
                "rest",
                PortType::Cloud,
                "the finite points in no plane (write `in: NODE.rest`)",
            ),
            PortSpec::new(
                "objects",
                PortType::Objects,
                "one object per plane, in extraction order",
            ),
        ]
    }
    fn build(&self, p: MultiPlaneParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(MultiPlaneNode(
            p,
            AtomicBool::new(false),
        ))))
    }
}

struct MultiPlaneNode(MultiPlaneParams, AtomicBool);

impl Node for MultiPlaneNode {
    fn process(&self, ctx: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let p = &self.0;
        let cloud = inputs.cloud("cloud")?;
        warn_scale(ctx.node_id, cloud, "threshold_m", p.threshold_m, &self.1);
        let cfg = MultiPlaneConfig {
            ransac: RansacConfig {
                threshold: p.threshold_m,
                max_iterations: p.max_iterations,
                probability: p.probability,
                axis: axis_constraint(p.axis, p.max_angle_deg),
                refine: p.refine,
                seed: p.seed.unwrap_or(ctx.seed),
            },
            max_planes: p.max_planes,
            min_inliers: p.min_inliers,
            stop_fraction: p.stop_fraction,
            connected: p.connected_m,
        };
        let planes = multi_plane(cloud, &cfg);
        let mut in_plane = vec![false; cloud.len()];
        let mut all = Vec::new();
        let mut labels = Vec::new();
        for (k, f) in planes.iter().enumerate() {
            for &i in &f.inliers {
                in_plane[i] = true;
            }
            all.extend_from_slice(&f.inliers);
            labels.extend(std::iter::repeat_n(k as i32, f.inliers.len()));
        }
        let rest: Vec<usize> = cloud
            .valid_indices()
            .into_iter()
            .filter(|&i| !in_plane[i])
            .collect();
        let mut plane_cloud = cloud.select(&all);
        plane_cloud.labels = Some(labels);
        let objects = Objects {
            cloud: Arc::clone(cloud),
            items: planes
                .iter()
                .map(|f| Object::from_indices(cloud, f.inliers.clone()))
                .collect(),
        };
        Ok(Outputs::new()
            .note("planes", planes.len() as f64)
            .note("inliers", all.len() as f64)
            .note("rest", rest.len() as f64)
            .with("planes", plane_cloud)
            .with("rest", cloud.select(&rest))
            .with("objects", objects))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::segment::ransac_plane;
    use flow_core::testkit::TestNode;

    /// A box corner: floor z = 0 (40 × 40, 1 cm), wall x = 0 (30 × 30), wall y = 0.45
    /// (20 × 20), and a small floor patch at z = 0 far away (8 × 8), plus NaN.
    fn scene() -> PointCloud {
        let mut pts = Vec::new();
        for i in 0..40 {
            for j in 0..40 {
                pts.push([0.005 + i as f32 * 0.01, j as f32 * 0.01, 0.0]);
            }
        }
        for i in 0..30 {
            for j in 0..30 {
                pts.push([0.0, i as f32 * 0.01, 0.02 + j as f32 * 0.01]);
            }
        }
        for i in 0..20 {
            for j in 0..20 {
                pts.push([0.03 + i as f32 * 0.01, 0.45, 0.03 + j as f32 * 0.01]);
            }
        }
        for i in 0..8 {
            for j in 0..8 {
                pts.push([2.0 + i as f32 * 0.01, 2.0 + j as f32 * 0.01, 0.0]);
            }
        }
        pts.push([f32::NAN; 3]);
        let mut c = PointCloud::from_points(pts);
        c.viewpoint.origin = [0.3, 0.3, 1.0];
        c
    }

    fn cfg(connected: Option<f64>) -> MultiPlaneConfig {
        MultiPlaneConfig {
            ransac: RansacConfig {
                threshold: 0.002,
                max_iterations: 500,
                probability: 0.99,
                axis: None,
                refine: true,
                seed: 12345,
            },
            max_planes: 5,
            min_inliers: 50,
            stop_fraction: 0.0,
            connected,
        }
    }

    #[test]
    fn extracts_the_planes_largest_first_and_the_first_is_ransac_planes() {
        let c = scene();
        let planes = multi_plane(&c, &cfg(None));
        // Floor with its far patch (1664), wall x = 0 (900), wall y = 0.45 (400).
        let sizes: Vec<usize> = planes.iter().map(|p| p.inliers.len()).collect();
        assert_eq!(sizes, vec![1664, 900, 400]);
        let mut floor: Vec<usize> = (0..1600).collect();
        floor.extend(2900..2964);
        assert_eq!(planes[0].inliers, floor);
        assert_eq!(planes[1].inliers, (1600..2500).collect::<Vec<_>>());
        assert_eq!(planes[2].inliers, (2500..2900).collect::<Vec<_>>());
        assert!((planes[1].coefficients[0].abs() - 1.0).abs() < 1e-6);
        // Plane 0 is segment.ransac_plane's plane with the same seed.
        let single = ransac_plane(&c, &cfg(None).ransac).unwrap();
        assert_eq!(single.inliers, planes[0].inliers);
        assert_eq!(multi_plane(&c, &cfg(None)), planes);
    }

    #[test]
    fn the_connectivity_check_splits_off_the_far_patch() {
        let planes = multi_plane(&scene(), &cfg(Some(0.015)));
        let sizes: Vec<usize> = planes.iter().map(|p| p.inliers.len()).collect();
        // The far patch (64 points) comes back as a plane of its own.
        assert_eq!(sizes, vec![1600, 900, 400, 64]);
        assert_eq!(planes[3].inliers, (2900..2964).collect::<Vec<_>>());
    }

    #[test]
    fn the_loop_stops_on_min_inliers_max_planes_and_fraction() {
        let c = scene();
        let mut k = cfg(Some(0.015));
        k.min_inliers = 401;
        assert_eq!(multi_plane(&c, &k).len(), 2);
        k.min_inliers = 50;
        k.max_planes = 1;
        assert_eq!(multi_plane(&c, &k).len(), 1);
        // After the floor, 1300 of 2964 points (44 %) remain: a 0.5 fraction stops there.
        k.max_planes = 5;
        k.stop_fraction = 0.5;
        assert_eq!(multi_plane(&c, &k).len(), 1);
        assert!(multi_plane(&PointCloud::default(), &k).is_empty());
        assert!(multi_plane(&PointCloud::from_points(vec![[1.0; 3]; 20]), &k).is_empty());
    }

    #[test]
    fn the_node_labels_planes_and_outputs_the_rest() {
        let params = serde_json::json!({"threshold_m": 0.002, "min_inliers": 50,
            "stop_fraction": 0.0, "connected_m": 0.015, "max_planes": 2});
        let mut node = TestNode::build(&MultiPlane, "planes", params).unwrap();
        let v = Value::from(scene());
        let out = node.run(&[("cloud", &v)]).unwrap();
        let (Some(Value::Cloud(planes)), Some(Value::Cloud(rest)), Some(Value::Objects(o))) =
            (out.get("planes"), out.get("rest"), out.get("objects"))
        else {
            panic!("planes, rest and objects expected")
        };
        assert_eq!(planes.len(), 2500);
        let labels = planes.labels.as_ref().unwrap();
        assert_eq!(labels.iter().filter(|&&l| l == 0).count(), 1600);
        assert_eq!(labels.iter().filter(|&&l| l == 1).count(), 900);
        assert_eq!(rest.len(), 464);
        assert_eq!(o.items.len(), 2);
        assert_eq!(out.notes()["planes"], serde_json::json!(2.0));
        let bad = serde_json::json!({"threshold_m": 0.002, "connected_m": -1.0});
        assert!(TestNode::build(&MultiPlane, "planes", bad).is_err());
    }
}
