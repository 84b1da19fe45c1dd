//! `segment.ransac_plane`: PCL-compatible RANSAC plane fit (algorithms.md §7), with an
//! optional axis constraint so that a bin floor or road is found rather than a wall.
//!
//! Outputs `plane` (the inliers, the default port) and `rest` (the other finite points:
//! graphs write `in: NODE.rest`). Each frame notes `found` (0/1), the coefficients `a`
//! `b` `c` `d` (unit normal, `a x + b y + c z + d = 0`), `inliers`, `inlier_ratio` and
//! `iterations` in the run summary's frame metrics.

use std::sync::atomic::{AtomicBool, Ordering};

use flow_core::prelude::*;
use rand::Rng;
use rayon::prelude::*;

use crate::geom;

/// Parameters of `segment.ransac_plane`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RansacPlaneParams {
    /// A point is an inlier when its distance to the plane is strictly below this
    /// (PCL's `distance_threshold`).
    #[schemars(extend("unit" = "m", "exclusiveMinimum" = 0.0))]
    pub threshold_m: f64,
    /// Most hypotheses drawn. Default 1000 (PCL's `SACSegmentation` uses 50); the adaptive
    /// stop usually ends far earlier when the plane holds most points.
    #[serde(default = "default_iterations")]
    #[schemars(range(min = 1))]
    pub max_iterations: usize,
    /// Wanted probability of drawing at least one all-inlier sample; sets the adaptive
    /// iteration count `log(1 - p) / log(1 - w³)`. `1` runs all `max_iterations`. Default 0.99.
    #[serde(default = "default_probability")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub probability: f64,
    /// Only planes whose normal is within `max_angle_deg` of this axis are accepted
    /// (PCL's perpendicular-plane model), e.g. `[0, 0, 1]` for a floor seen from above.
    #[serde(default)]
    pub axis: Option<[f64; 3]>,
    /// Largest angle between the plane normal and `axis`. Default 10°.
    #[serde(default = "default_angle")]
    #[schemars(range(min = 0.0, max = 90.0), extend("unit" = "deg"))]
    pub max_angle_deg: f64,
    /// Refit the plane to its inliers by least squares and reselect the inliers
    /// (PCL's `optimize_coefficients`). Default true.
    #[serde(default = "yes")]
    pub refine: bool,
    /// Seed of the sampler; default: derived from the graph seed, node and frame.
    #[serde(default)]
    pub seed: Option<u64>,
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

impl Params for RansacPlaneParams {
    fn validate(&self) -> Vec<ParamIssue> {
        validate_plane(self.threshold_m, self.axis)
    }
}

/// The checks shared by the RANSAC-based plugins: a positive threshold, a usable axis.
pub(crate) fn validate_plane(threshold_m: f64, axis: Option<[f64; 3]>) -> Vec<ParamIssue> {
    let mut v = Vec::new();
    if !(threshold_m.is_finite() && threshold_m > 0.0) {
        v.push(ParamIssue::new(
            "threshold_m",
            "must be a positive number of metres",
        ));
    }
    if let Some(a) = axis {
        let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
        if !(n.is_finite() && n > 0.0) {
            v.push(ParamIssue::new("axis", "must be a non-zero finite vector"));
        }
    }
    v
}

/// The axis constraint of a [`RansacConfig`]: the unit axis and the cosine of the angle.
pub(crate) fn axis_constraint(
    axis: Option<[f64; 3]>,
    max_angle_deg: f64,
) -> Option<([f64; 3], f64)> {
    axis.map(|a| {
        let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
        (
            [a[0] / n, a[1] / n, a[2] / n],
            max_angle_deg.to_radians().cos(),
        )
    })
}

/// Warns once per node (through `tracing`) when a cloud looks like millimetres (median
/// range beyond 100 m) or when a distance parameter exceeds 5 % of the cloud's diagonal
/// (then nearly every point is an inlier: a unit mistake, as in Open3D#5998). 5 % rather
/// than 1 %: the bin-picking floor threshold of 4 mm is already 1 % of its 0.4 m crop.
pub(crate) fn warn_scale(
    node: &str,
    cloud: &PointCloud,
    what: &str,
    value: f64,
    warned: &AtomicBool,
) {
    if warned.load(Ordering::Relaxed) {
        return;
    }
    if let Some(r) = geom::median_range(&cloud.points, 2000)
        && r > 100.0
        && !warned.swap(true, Ordering::Relaxed)
    {
        tracing::warn!(
            "node `{node}`: half the points lie beyond {r:.0} from the origin; coordinates in millimetres? `{what}` and every distance parameter are in metres"
        );
        return;
    }
    if let Some((lo, hi)) = cloud.bounds() {
        let diag = (0..3)
            .map(|a| (hi[a] as f64 - lo[a] as f64).powi(2))
            .sum::<f64>()
            .sqrt();
        if diag > 0.0 && value > 0.05 * diag && !warned.swap(true, Ordering::Relaxed) {
            tracing::warn!(
                "node `{node}`: `{what}` = {value} m is {:.0} % of the cloud's extent                  ({diag:.3} m diagonal); nearly every point will count; wrong unit?",
                100.0 * value / diag
            );
        }
    }
}

/// The settings of one RANSAC run.
#[derive(Clone, Debug)]
pub struct RansacConfig {
    /// Inlier distance, metres (strict).
    pub threshold: f64,
    /// Most hypotheses.
    pub max_iterations: usize,
    /// Adaptive-stop probability in `[0, 1]`.
    pub probability: f64,
    /// Normal constraint: unit axis and the cosine of the largest angle.
    pub axis: Option<([f64; 3], f64)>,
    /// Least-squares refit and reselection.
    pub refine: bool,
    /// Sampler seed.
    pub seed: u64,
}

/// The result of a RANSAC plane fit.
#[derive(Clone, Debug, PartialEq)]
pub struct PlaneFit {
    /// Plane `(a, b, c, d)`, unit normal, `a x + b y + c z + d = 0`; the normal points
    /// along `axis` when one is given, else towards the cloud's viewpoint.
    pub coefficients: [f64; 4],
    /// Indices of the inliers, ascending.
    pub inliers: Vec<usize>,
    /// Hypotheses evaluated (degenerate samples not counted).
    pub iterations: usize,
}

/// The `segment.ransac_plane` plugin.
pub struct RansacPlane;

impl Plugin for RansacPlane {
    type Params = RansacPlaneParams;
    fn name(&self) -> &'static str {
        "segment.ransac_plane"
    }
    fn doc(&self) -> &'static str {
        "RANSAC plane as PCL's SACSegmentation (3-point samples, adaptive stop, least-squares \
         refit), seeded, optionally constrained to a normal axis; graphs continue with `NODE.rest`"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        vec![PortSpec::new("cloud", PortType::Cloud, "cloud to segment")]
    }
    fn outputs(&self) -> Vec<PortSpec> {
        vec![
            PortSpec::new("plane", PortType::Cloud, "the plane's inliers"),
            PortSpec::new(
                "rest",
                PortType::Cloud,
                "the finite points that are not inliers (write `in: NODE.rest`)",
            ),
        ]
    }
    fn build(&self, p: RansacPlaneParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(RansacNode(
            p,
            AtomicBool::new(false),
        ))))
    }
}

struct RansacNode(RansacPlaneParams, AtomicBool);

impl Node for RansacNode {
    fn process(&self, ctx: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let p = &self.0;
        let cloud = inputs.cloud("cloud")?;
        warn_scale(ctx.node_id, cloud, "threshold_m", p.threshold_m, &self.1);
        let cfg = RansacConfig {
            threshold: p.threshold_m,
            max_iterations: p.max_iterations,
            probability: p.probability,
            axis: axis_constraint(p.axis, p.max_angle_deg),
            refine: p.refine,
            seed: p.seed.unwrap_or(ctx.seed),
        };
        let fit = ransac_plane(cloud, &cfg);
        let valid = cloud.valid_count();
        let Some(f) = fit else {
            // No plane (fewer than 3 points, or every sample degenerate): all points are `rest`.
            return Ok(Outputs::new()
                .note("found", 0.0)
                .note("inliers", 0.0)
                .with("plane", cloud.select(&[]))
                .with("rest", cloud.select_mask(&cloud.valid_mask())));
        };
        let mut rest = cloud.valid_mask();
        for &i in &f.inliers {
            rest[i] = false;
        }
        let [a, b, c, d] = f.coefficients;
        Ok(Outputs::new()
            .note("found", 1.0)
            .note("a", a)
            .note("b", b)
            .note("c", c)
            .note("d", d)
            .note("inliers", f.inliers.len() as f64)
            .note("inlier_ratio", f.inliers.len() as f64 / valid.max(1) as f64)
            .note("iterations", f.iterations as f64)
            .with("plane", cloud.select(&f.inliers))
            .with("rest", cloud.select_mask(&rest)))
    }
}

/// A plane hypothesis in `f32`, as PCL evaluates it.
type Plane32 = [f32; 4];

/// The plane through three points, `None` when they are (nearly) collinear.
fn plane_from_sample(p0: &[f32; 3], p1: &[f32; 3], p2: &[f32; 3]) -> Option<Plane32> {
    let u = [p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]];
    let v = [p2[0] - p0[0], p2[1] - p0[1], p2[2] - p0[2]];
    let n = [
        u[1] * v[2] - u[2] * v[1],
        u[2] * v[0] - u[0] * v[2],
        u[0] * v[1] - u[1] * v[0],
    ];
    let sq = n[0] * n[0] + n[1] * n[1] + n[2] * n[2];
    // PCL rejects samples whose cross product is below float precision.
    if sq.is_nan() || sq <= f32::EPSILON * f32::EPSILON || !sq.is_finite() {
        return None;
    }
    let len = sq.sqrt();
    let n = [n[0] / len, n[1] / len, n[2] / len];
    let d = -(n[0] * p0[0] + n[1] * p0[1] + n[2] * p0[2]);
    Some([n[0], n[1], n[2], d])
}

/// Positions as three coordinate arrays, for vectorised distance loops.
struct Soa {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
}

impl Soa {
    fn count(&self, m: &Plane32, thr: f32) -> usize {
        let [a, b, c, d] = *m;
        let mut n = 0usize;
        for ((x, y), z) in self.x.iter().zip(&self.y).zip(&self.z) {
            n += usize::from((a * x + b * y + c * z + d).abs() < thr);
        }
        n
    }

    fn select(&self, m: &Plane32, thr: f32) -> Vec<usize> {
        let [a, b, c, d] = *m;
        (0..self.x.len())
            .filter(|&i| (a * self.x[i] + b * self.y[i] + c * self.z[i] + d).abs() < thr)
            .collect()
    }
}

fn axis_ok(m: &[f64; 3], axis: &Option<([f64; 3], f64)>) -> bool {
    match axis {
        None => true,
        Some((a, cos_max)) => (m[0] * a[0] + m[1] * a[1] + m[2] * a[2]).abs() >= *cos_max,
    }
}

/// Hypotheses evaluated together (in parallel) before the sequential bookkeeping.
const BATCH: usize = 32;

/// RANSAC plane fit over the finite points of `cloud`; `None` when fewer than 3 finite
/// points exist or no valid (non-degenerate, axis-compatible) sample was found.
///
/// As PCL: 3 distinct random points per hypothesis, inliers `|n·p + d| < threshold` in
/// `f32`, a new best on strictly more inliers, `k = log(1-p)/log(1-w³)` re-estimated on
/// each new best, degenerate samples skipped up to `10 × max_iterations`, then the best
/// model's inliers are refit by least squares and reselected. Hypotheses are evaluated
/// in parallel batches but accepted strictly in draw order, so the result depends only
/// on the seed.
pub fn ransac_plane(cloud: &PointCloud, cfg: &RansacConfig) -> Option<PlaneFit> {
    ransac_plane_among(
        &cloud.points,
        &cloud.valid_indices(),
        cloud.viewpoint.origin,
        cfg,
    )
}

/// [`ransac_plane`] over the points of `points` at `subset` (non-finite ones skipped),
/// the normal (without an axis) oriented towards `viewpoint`. Inlier indices are indices
/// into `points`, in the order of `subset` (ascending when `subset` is).
pub fn ransac_plane_among(
    points: &[[f32; 3]],
    subset: &[usize],
    viewpoint: [f32; 3],
    cfg: &RansacConfig,
) -> Option<PlaneFit> {
    let valid: Vec<usize> = subset
        .iter()
        .copied()
        .filter(|&i| points.get(i).is_some_and(flow_core::cloud::is_finite))
        .collect();
    let n = valid.len();
    if n < 3 {
        return None;
    }
    let soa = Soa {
        x: valid.iter().map(|&i| points[i][0]).collect(),
        y: valid.iter().map(|&i| points[i][1]).collect(),
        z: valid.iter().map(|&i| points[i][2]).collect(),
    };
    let thr = cfg.threshold as f32;
    let log_p = (1.0 - cfg.probability).ln();
    let mut rng = flow_core::seed::rng(cfg.seed);
    let max_skip = cfg.max_iterations.saturating_mul(10);
    let (mut iterations, mut skipped) = (0usize, 0usize);
    let mut k = f64::MAX;
    let mut best: Option<(Plane32, usize)> = None;
    let pt = |j: usize| &points[valid[j]];
    'outer: while (iterations as f64) < k && iterations < cfg.max_iterations && skipped < max_skip {
        // Draw a batch of samples in order; degenerate ones become `None`.
        let batch: Vec<Option<Plane32>> = (0..BATCH)
            .map(|_| {
                let i0 = rng.random_range(0..n);
                let mut i1 = rng.random_range(0..n - 1);
                if i1 >= i0 {
                    i1 += 1;
                }
                let (lo, hi) = if i0 < i1 { (i0, i1) } else { (i1, i0) };
                let mut i2 = rng.random_range(0..n - 2);
                if i2 >= lo {
                    i2 += 1;
                }
                if i2 >= hi {
                    i2 += 1;
                }
                plane_from_sample(pt(i0), pt(i1), pt(i2))
                    .filter(|m| axis_ok(&[m[0] as f64, m[1] as f64, m[2] as f64], &cfg.axis))
            })
            .collect();
        let counts: Vec<usize> = batch
            .par_iter()
            .map(|m| m.as_ref().map_or(0, |m| soa.count(m, thr)))
            .collect();
        for (m, count) in batch.iter().zip(counts) {
            let Some(m) = m else {
                skipped += 1;
                if skipped >= max_skip {
                    break 'outer;
                }
                continue;
            };
            if best.is_none_or(|(_, b)| count > b) {
                best = Some((*m, count));
                let w = count as f64 / n as f64;
                let p_out = (1.0 - w.powi(3)).clamp(f64::EPSILON, 1.0 - f64::EPSILON);
                k = log_p / p_out.ln();
            }
            iterations += 1;
            if (iterations as f64) >= k || iterations >= cfg.max_iterations {
                break 'outer;
            }
        }
    }
    let (model, _) = best?;
    let mut inliers = soa.select(&model, thr);
    let mut coefficients = model.map(|v| v as f64);
    if cfg.refine && inliers.len() > 3 {
        let local: Vec<[f32; 3]> = inliers.iter().map(|&j| *pt(j)).collect();
        let all: Vec<usize> = (0..local.len()).collect();
        if let Some(refit) = geom::fit_plane(&local, &all)
            && axis_ok(&[refit[0], refit[1], refit[2]], &cfg.axis)
        {
            let r32 = refit.map(|v| v as f32);
            let re = soa.select(&r32, thr);
            if !re.is_empty() {
                inliers = re;
                coefficients = refit;
            }
        }
    }
    // Orient the normal: along the axis, else towards the viewpoint.
    let [a, b, c, d] = coefficients;
    let flip = match cfg.axis {
        Some((ax, _)) => a * ax[0] + b * ax[1] + c * ax[2] < 0.0,
        None => {
            let o = viewpoint;
            a * o[0] as f64 + b * o[1] as f64 + c * o[2] as f64 + d < 0.0
        }
    };
    if flip {
        coefficients = [-a, -b, -c, -d];
    }
    Some(PlaneFit {
        coefficients,
        inliers: inliers.into_iter().map(|j| valid[j]).collect(),
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 40×40 floor at z = 0 (1 cm grid), a 20×20 wall at x = 0.5, and `extra` points.
    fn scene() -> PointCloud {
        let mut pts = Vec::new();
        for i in 0..40 {
            for j in 0..40 {
                pts.push([i as f32 * 0.01, j as f32 * 0.01, 0.0]);
            }
        }
        for i in 0..30 {
            for j in 0..30 {
                pts.push([0.5, i as f32 * 0.01, 0.05 + j as f32 * 0.01]);
            }
        }
        pts.push([f32::NAN; 3]);
        let mut c = PointCloud::from_points(pts);
        c.viewpoint.origin = [0.2, 0.2, 1.0];
        c
    }

    fn cfg(axis: Option<[f64; 3]>) -> RansacConfig {
        RansacConfig {
            threshold: 0.002,
            max_iterations: 200,
            probability: 0.99,
            axis: axis.map(|a| (a, 10f64.to_radians().cos())),
            refine: true,
            seed: 12345,
        }
    }

    #[test]
    fn finds_the_largest_plane_and_is_seeded() {
        let c = scene();
        let f = ransac_plane(&c, &cfg(None)).unwrap();
        assert_eq!(f.inliers, (0..1600).collect::<Vec<_>>());
        let [a, b, cc, d] = f.coefficients;
        assert!(a.abs() < 1e-6 && b.abs() < 1e-6 && (cc - 1.0).abs() < 1e-9 && d.abs() < 1e-6);
        assert_eq!(ransac_plane(&c, &cfg(None)), Some(f));
    }

    #[test]
    fn the_axis_constraint_rejects_the_floor_for_a_wall_axis() {
        let c = scene();
        let f = ransac_plane(&c, &cfg(Some([1.0, 0.0, 0.0]))).unwrap();
        assert_eq!(f.inliers, (1600..2500).collect::<Vec<_>>());
        assert!((f.coefficients[0] - 1.0).abs() < 1e-6);
    }

    #[test]
    fn probability_one_runs_every_iteration() {
        let mut c = cfg(None);
        c.probability = 1.0;
        c.max_iterations = 77;
        assert_eq!(ransac_plane(&scene(), &c).unwrap().iterations, 77);
        c.probability = 0.99;
        assert!(ransac_plane(&scene(), &c).unwrap().iterations < 77);
    }

    #[test]
    fn degenerate_inputs_give_no_plane() {
        let c = cfg(None);
        assert!(ransac_plane(&PointCloud::default(), &c).is_none());
        assert!(ransac_plane(&PointCloud::from_points(vec![[0.0; 3]; 2]), &c).is_none());
        assert!(ransac_plane(&PointCloud::from_points(vec![[f32::NAN; 3]; 9]), &c).is_none());
        // All identical, or all collinear: every sample is degenerate.
        assert!(ransac_plane(&PointCloud::from_points(vec![[1.0; 3]; 50]), &c).is_none());
        let line: Vec<[f32; 3]> = (0..50).map(|i| [i as f32, 0.0, 0.0]).collect();
        assert!(ransac_plane(&PointCloud::from_points(line), &c).is_none());
    }

    #[test]
    fn the_node_outputs_plane_and_rest_and_notes_the_model() {
        let params = serde_json::json!({"threshold_m": 0.002, "axis": [0, 0, 1]});
        let mut node = flow_core::testkit::TestNode::build(&RansacPlane, "floor", params).unwrap();
        assert!(node.is_stateless());
        let v = Value::from(scene());
        let out = node.run(&[("cloud", &v)]).unwrap();
        let (Some(Value::Cloud(plane)), Some(Value::Cloud(rest))) =
            (out.get("plane"), out.get("rest"))
        else {
            panic!("clouds expected")
        };
        assert_eq!((plane.len(), rest.len()), (1600, 900));
        assert_eq!(out.notes()["inliers"], serde_json::json!(1600.0));
        assert_eq!(out.notes()["found"], serde_json::json!(1.0));
        let empty = Value::from(PointCloud::default());
        let out = node.run(&[("cloud", &empty)]).unwrap();
        assert_eq!(out.notes()["found"], serde_json::json!(0.0));
    }
}
