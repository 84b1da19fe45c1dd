//! `segment.prism`: the points of a cloud that stand on a plane, as PCL's
//! `ExtractPolygonalPrismData` (the table-top pattern: RANSAC plane → prism → clusters).
//!
//! The plane is the least-squares plane of the `plane` input's finite points (for the
//! inliers of `segment.ransac_plane`, its refined plane), its normal oriented along `axis`
//! when given, else towards the viewpoint of the `cloud` input (PCL: towards its
//! viewpoint). The polygon is the convex hull of the plane points projected onto the plane
//! (PCL takes a hull computed beforehand by `ConvexHull`). A point of `cloud` is inside the
//! prism when its signed distance `h = n·p + d` lies in `[height_min_m, height_max_m]`
//! (both ends included, as PCL) and its projection onto the plane lies inside or on the
//! polygon.
//!
//! Outputs `inside` (default) and `rest` (the other finite points). Each frame notes
//! `found` (0 when the plane input has fewer than 3 non-collinear points: then nothing is
//! inside), `hull_vertices` and `inside`.

use std::sync::atomic::AtomicBool;

use flow_core::prelude::*;
use rayon::prelude::*;

use super::ransac_plane::warn_scale;
use crate::geom;

/// Parameters of `segment.prism`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PrismParams {
    /// Lowest signed height above the plane kept (PCL's `height_limit_min`). Set it a
    /// little above the plane threshold to leave the plane's own points out. Default 0.
    #[serde(default)]
    #[schemars(extend("unit" = "m"))]
    pub height_min_m: f64,
    /// Highest signed height above the plane kept (PCL's `height_limit_max`).
    /// Default: no limit.
    #[serde(default)]
    #[schemars(extend("unit" = "m"))]
    pub height_max_m: Option<f64>,
    /// "Up": the plane normal is oriented along this axis. Default: towards the cloud's
    /// viewpoint (the sensor), which sees the top of a table.
    #[serde(default)]
    pub axis: Option<[f64; 3]>,
}

impl Params for PrismParams {
    fn validate(&self) -> Vec<ParamIssue> {
        let mut v = Vec::new();
        if !self.height_min_m.is_finite() {
            v.push(ParamIssue::new(
                "height_min_m",
                "must be a finite number of metres",
            ));
        }
        if let Some(max) = self.height_max_m {
            if !max.is_finite() {
                v.push(ParamIssue::new(
                    "height_max_m",
                    "must be a finite number of metres",
                ));
            } else if max < self.height_min_m {
                v.push(ParamIssue::new(
                    "height_max_m",
                    format!(
                        "height_max_m {max} is below height_min_m {}",
                        self.height_min_m
                    ),
                ));
            }
        }
        if let Some(a) = self.axis {
            let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
            if !(n.is_finite() && n > 0.0) {
                v.push(ParamIssue::new("axis", "must be a non-zero finite vector"));
            }
        }
        v
    }
}

/// The prism over a plane: the plane, its polygon and the height range.
#[derive(Clone, Debug, PartialEq)]
pub struct Prism {
    /// Plane `(a, b, c, d)`, unit normal pointing "up".
    pub plane: [f64; 4],
    /// A point of the plane, the origin of the polygon's coordinates.
    pub origin: [f64; 3],
    /// In-plane axes `u`, `v` of the polygon's coordinates.
    pub basis: ([f64; 3], [f64; 3]),
    /// The convex polygon, counter-clockwise in `(u, v)`.
    pub polygon: Vec<[f64; 2]>,
    /// Heights kept, `[min, max]`, metres.
    pub heights: [f64; 2],
}

impl Prism {
    /// The prism over the finite points of `plane_points`, normal along `up` (or towards
    /// `viewpoint`); `None` with fewer than 3 non-collinear points.
    pub fn new(
        plane_points: &[[f32; 3]],
        up: Option<[f64; 3]>,
        viewpoint: [f32; 3],
        heights: [f64; 2],
    ) -> Option<Prism> {
        let idx: Vec<usize> = (0..plane_points.len())
            .filter(|&i| flow_core::cloud::is_finite(&plane_points[i]))
            .collect();
        let [a, b, c, d] = geom::fit_plane(plane_points, &idx)?;
        let flip = match up {
            Some(u) => a * u[0] + b * u[1] + c * u[2] < 0.0,
            None => {
                let o = geom::to_f64(&viewpoint);
                a * o[0] + b * o[1] + c * o[2] + d < 0.0
            }
        };
        let plane = if flip { [-a, -b, -c, -d] } else { [a, b, c, d] };
        let basis = geom::plane_basis([plane[0], plane[1], plane[2]]);
        let (centroid, _) = geom::mean_and_covariance(plane_points, &idx)?;
        let origin = [centroid[0], centroid[1], centroid[2]];
        let mut prism = Prism {
            plane,
            origin,
            basis,
            polygon: Vec::new(),
            heights,
        };
        let flat: Vec<[f64; 2]> = idx
            .iter()
            .map(|&i| prism.project(&plane_points[i]))
            .collect();
        let hull = geom::convex_hull_2d(&flat);
        if hull.len() < 3 {
            return None;
        }
        prism.polygon = hull.iter().map(|&i| flat[i]).collect();
        Some(prism)
    }

    /// Coordinates of `p`'s projection onto the plane, in `(u, v)`.
    pub fn project(&self, p: &[f32; 3]) -> [f64; 2] {
        let q = geom::to_f64(p);
        let r = [
            q[0] - self.origin[0],
            q[1] - self.origin[1],
            q[2] - self.origin[2],
        ];
        let (u, v) = self.basis;
        [
            r[0] * u[0] + r[1] * u[1] + r[2] * u[2],
            r[0] * v[0] + r[1] * v[1] + r[2] * v[2],
        ]
    }

    /// The signed height of `p` above the plane, metres.
    pub fn height(&self, p: &[f32; 3]) -> f64 {
        let [a, b, c, d] = self.plane;
        a * p[0] as f64 + b * p[1] as f64 + c * p[2] as f64 + d
    }

    /// True when `p` is inside the prism (heights inclusive, polygon boundary included).
    pub fn contains(&self, p: &[f32; 3]) -> bool {
        if !flow_core::cloud::is_finite(p) {
            return false;
        }
        let h = self.height(p);
        h >= self.heights[0]
            && h <= self.heights[1]
            && geom::in_convex_polygon(&self.polygon, self.project(p))
    }

    /// The indices of the points of `points` inside the prism, ascending.
    pub fn select(&self, points: &[[f32; 3]]) -> Vec<usize> {
        let inside: Vec<bool> = points.par_iter().map(|p| self.contains(p)).collect();
        (0..points.len()).filter(|&i| inside[i]).collect()
    }
}

/// The `segment.prism` plugin.
pub struct PrismPlugin;

impl Plugin for PrismPlugin {
    type Params = PrismParams;
    fn name(&self) -> &'static str {
        "segment.prism"
    }
    fn doc(&self) -> &'static str {
        "points above a plane, inside the convex hull of the plane's points and between two \
         heights (PCL's ExtractPolygonalPrismData; the table-top pattern); `in: {cloud: \
         PLANE.rest, plane: PLANE.plane}`"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        vec![
            PortSpec::new("cloud", PortType::Cloud, "the points to test"),
            PortSpec::new(
                "plane",
                PortType::Cloud,
                "the plane's points (segment.ransac_plane's `plane`): plane and polygon",
            ),
        ]
    }
    fn outputs(&self) -> Vec<PortSpec> {
        vec![
            PortSpec::new("inside", PortType::Cloud, "the points inside the prism"),
            PortSpec::new(
                "rest",
                PortType::Cloud,
                "the other finite points (write `in: NODE.rest`)",
            ),
        ]
    }
    fn build(&self, p: PrismParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(PrismNode(
            p,
            AtomicBool::new(false),
        ))))
    }
}

struct PrismNode(PrismParams, AtomicBool);

impl Node for PrismNode {
    fn process(&self, ctx: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let p = &self.0;
        let cloud = inputs.cloud("cloud")?;
        let plane = inputs.cloud("plane")?;
        let span = p
            .height_max_m
            .map_or(0.0, |m| m.abs())
            .max(p.height_min_m.abs());
        warn_scale(ctx.node_id, cloud, "height_max_m", span, &self.1);
        let heights = [p.height_min_m, p.height_max_m.unwrap_or(f64::INFINITY)];
        let Some(prism) = Prism::new(&plane.points, p.axis, cloud.viewpoint.origin, heights) else {
            return Ok(Outputs::new()
                .note("found", 0.0)
                .note("hull_vertices", 0.0)
                .note("inside", 0.0)
                .with("inside", cloud.select(&[]))
                .with("rest", cloud.select_mask(&cloud.valid_mask())));
        };
        let inside = prism.select(&cloud.points);
        let mut rest = cloud.valid_mask();
        for &i in &inside {
            rest[i] = false;
        }
        Ok(Outputs::new()
            .note("found", 1.0)
            .note("hull_vertices", prism.polygon.len() as f64)
            .note("inside", inside.len() as f64)
            .with("inside", cloud.select(&inside))
            .with("rest", cloud.select_mask(&rest)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::segment::{RansacConfig, ransac_plane};
    use flow_core::testkit::TestNode;

    /// Rotates a point of the table frame (z up) into a tilted world frame.
    fn tilt(p: [f32; 3]) -> [f32; 3] {
        let (s, c) = 0.3f32.sin_cos();
        // About x by 0.3 rad, then shifted.
        [
            p[0] + 0.1,
            c * p[1] - s * p[2] + 0.2,
            s * p[1] + c * p[2] + 0.7,
        ]
    }

    /// A 0.6 × 0.4 m table top (1 cm grid) in its own frame at z = 0, tilted into the world;
    /// returns the cloud and, per point, whether it is inside the prism of
    /// heights [0.01, 0.3] by construction.
    fn table_scene() -> (PointCloud, Vec<bool>) {
        let mut pts = Vec::new();
        let mut truth = Vec::new();
        for i in 0..=60 {
            for j in 0..=40 {
                pts.push([i as f32 * 0.01, j as f32 * 0.01, 0.0]);
                truth.push(false);
            }
        }
        // Objects on the table: a 5 cm column at (0.2, 0.2), from 1.5 to 10.5 cm.
        for k in 1..=10 {
            for i in 0..5 {
                for j in 0..5 {
                    pts.push([
                        0.2 + i as f32 * 0.01,
                        0.2 + j as f32 * 0.01,
                        0.005 + k as f32 * 0.01,
                    ]);
                    truth.push(true);
                }
            }
        }
        // Above the table but too high (0.35 m), beside the table (x = 0.7) and below it.
        for &(x, y, z, t) in &[
            (0.3, 0.2, 0.35, false),
            (0.3, 0.2, 0.29, true),
            (0.7, 0.2, 0.05, false),
            (-0.05, 0.2, 0.05, false),
            (0.3, 0.2, -0.05, false),
            (0.3, 0.41, 0.05, false),
            (0.3, 0.399, 0.05, true),
            (0.001, 0.001, 0.2, true),
        ] {
            pts.push([x, y, z]);
            truth.push(t);
        }
        pts.push([f32::NAN; 3]);
        truth.push(false);
        let mut c = PointCloud::from_points(pts.into_iter().map(tilt).collect());
        // The sensor looks at the table from above (table frame z = 1 m).
        c.viewpoint.origin = tilt([0.3, 0.2, 1.0]);
        (c, truth)
    }

    #[test]
    fn points_on_the_tilted_table_are_found_pointwise() {
        let (cloud, truth) = table_scene();
        let plane_idx: Vec<usize> = (0..61 * 41).collect();
        let plane = cloud.select(&plane_idx);
        let prism = Prism::new(&plane.points, None, cloud.viewpoint.origin, [0.01, 0.3]).unwrap();
        assert_eq!(prism.polygon.len(), 4);
        let inside = prism.select(&cloud.points);
        let expect: Vec<usize> = (0..truth.len()).filter(|&i| truth[i]).collect();
        assert_eq!(inside, expect);
        // The normal points to the sensor: heights are positive above the table.
        assert!(prism.height(&cloud.points[61 * 41 + 249]) > 0.09);
    }

    #[test]
    fn the_axis_decides_which_side_is_up() {
        let (cloud, _) = table_scene();
        let plane = cloud.select(&(0..61 * 41).collect::<Vec<_>>());
        let down = tilt([0.0, 0.0, -1.0]);
        let o = tilt([0.0; 3]);
        let axis = [
            (down[0] - o[0]) as f64,
            (down[1] - o[1]) as f64,
            (down[2] - o[2]) as f64,
        ];
        let prism = Prism::new(&plane.points, Some(axis), [0.0; 3], [0.01, 0.3]).unwrap();
        let inside = prism.select(&cloud.points);
        // Only the point 5 cm below the table.
        assert_eq!(inside, vec![61 * 41 + 250 + 4]);
    }

    #[test]
    fn degenerate_planes_give_no_prism() {
        let h = [0.0, 1.0];
        assert!(Prism::new(&[], None, [0.0; 3], h).is_none());
        assert!(Prism::new(&[[0.0; 3]; 2], None, [0.0; 3], h).is_none());
        assert!(Prism::new(&[[f32::NAN; 3]; 5], None, [0.0; 3], h).is_none());
        assert!(Prism::new(&[[1.0; 3]; 10], None, [0.0; 3], h).is_none());
        let line: Vec<[f32; 3]> = (0..10).map(|i| [i as f32, 0.0, 0.0]).collect();
        assert!(Prism::new(&line, None, [0.0; 3], h).is_none());
    }

    #[test]
    fn the_table_top_chain_ransac_then_prism() {
        let (cloud, truth) = table_scene();
        let cfg = RansacConfig {
            threshold: 0.002,
            max_iterations: 500,
            probability: 0.99,
            axis: None,
            refine: true,
            seed: 12345,
        };
        let fit = ransac_plane(&cloud, &cfg).unwrap();
        assert_eq!(fit.inliers, (0..61 * 41).collect::<Vec<_>>());
        let plane = Value::from(cloud.select(&fit.inliers));
        let v = Value::from(cloud);
        let params = serde_json::json!({"height_min_m": 0.01, "height_max_m": 0.3});
        let mut node = TestNode::build(&PrismPlugin, "above", params).unwrap();
        let out = node.run(&[("cloud", &v), ("plane", &plane)]).unwrap();
        let (Some(Value::Cloud(inside)), Some(Value::Cloud(rest))) =
            (out.get("inside"), out.get("rest"))
        else {
            panic!("clouds expected")
        };
        let n_in = truth.iter().filter(|&&t| t).count();
        assert_eq!(inside.len(), n_in);
        assert_eq!(rest.len(), truth.len() - 1 - n_in);
        assert_eq!(out.notes()["found"], serde_json::json!(1.0));
        // No plane: nothing inside, every finite point in `rest`.
        let empty = Value::from(PointCloud::default());
        let out = node.run(&[("cloud", &v), ("plane", &empty)]).unwrap();
        assert_eq!(out.notes()["found"], serde_json::json!(0.0));
        let bad = serde_json::json!({"height_min_m": 0.5, "height_max_m": 0.1});
        assert!(TestNode::build(&PrismPlugin, "above", bad).is_err());
    }
}
