//! `filter.ground`: ground removal for lidar scans (z up, the sensor at the cloud's
//! viewpoint origin).
//!
//! `method: grid` (default) follows the ground cell by cell, outwards from the sensor:
//! 1. The finite points are binned into square cells of `cell_m` on the x–y plane.
//! 2. In every occupied cell, a candidate ground plane: the lowest-point representative
//!    (mean height of the lowest 10 % of the cell's points, at least 3) seeds the points
//!    less than `threshold_m` above it; a least-squares plane through the seeds is refitted
//!    once to the cell's points within `threshold_m` of it (Zermas et al.'s ground-plane
//!    fitting, per cell). A plane steeper than `max_slope_deg`, or one whose points are
//!    nearly collinear in x–y (a single scan ring), keeps only its height and borrows the
//!    slope of its neighbours.
//! 3. Cells are visited in order of distance from the sensor's cell (ties by cell index).
//!    Each cell's prediction is the mean of the already visited neighbours' (8-connected)
//!    ground planes extended to its centre, taking only the neighbours fewest cells away
//!    from an observed ground. The candidate is accepted when its height at the centre is
//!    at most `max_step_m` above the prediction (plus, while no ground has been seen yet
//!    and the prediction is the sensor height's, `tan(max_slope) × cell_m` per cell from
//!    the sensor: an unseen slope), or at most `max_step_m` plus `tan(max_slope) × cell_m`
//!    per empty cell crossed below it (the ground is the lowest surface, and a slope
//!    carried across empty cells drifts);
//!    otherwise (a car roof, a wall base: no ground visible in the cell) and in empty
//!    cells, the prediction is the cell's ground. With `sensor_height_m`, the sensor's
//!    cell is predicted at that height below the sensor (one cell of unseen slope);
//!    without it, the first occupied cells start the ground.
//! 4. A point is ground when its distance to its cell's ground plane is below `threshold_m`.
//!
//! `method: height` is the fixed cut "below the sensor": ground are the points lower than
//! `threshold_m` above the level `sensor_height_m` below the sensor.
//!
//! Outputs `rest` (default: what a lidar pipeline clusters next) and `ground`. Each frame
//! notes `ground` (points), `ground_ratio`, `cells` (occupied) and `replaced` (occupied
//! cells whose own candidate was rejected).

use flow_core::prelude::*;
use nalgebra::{Matrix2, SymmetricEigen};
use rayon::prelude::*;

use crate::geom;

/// How the ground is found.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum GroundMethod {
    /// Per-cell planes grown from the sensor (see the plugin doc).
    #[default]
    Grid,
    /// A fixed height below the sensor.
    Height,
}

/// Parameters of `filter.ground`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct GroundParams {
    /// `grid` (default) or `height`.
    #[serde(default)]
    pub method: GroundMethod,
    /// A point is ground when closer than this to the local ground plane (`grid`) or
    /// lower than this above the ground level (`height`). Default 0.2 m.
    #[serde(default = "default_threshold")]
    #[schemars(extend("unit" = "m", "exclusiveMinimum" = 0.0))]
    pub threshold_m: f64,
    /// Edge of the square cells (`grid`). Default 1 m.
    #[serde(default = "default_cell")]
    #[schemars(extend("unit" = "m", "exclusiveMinimum" = 0.0))]
    pub cell_m: f64,
    /// Steepest ground plane accepted in a cell (`grid`). Default 15°.
    #[serde(default = "default_slope")]
    #[schemars(range(min = 0.0, max = 60.0), extend("unit" = "deg"))]
    pub max_slope_deg: f64,
    /// Largest jump between a cell's own ground and the one its neighbours predict
    /// (`grid`): a curb passes, a car roof does not. Default 0.15 m.
    #[serde(default = "default_step")]
    #[schemars(extend("unit" = "m", "exclusiveMinimum" = 0.0))]
    pub max_step_m: f64,
    /// Height of the sensor above the ground beneath it. Required by `height`; anchors
    /// the first cells of `grid`. Default: none.
    #[serde(default)]
    #[schemars(extend("unit" = "m"))]
    pub sensor_height_m: Option<f64>,
}

fn default_threshold() -> f64 {
    0.2
}
fn default_cell() -> f64 {
    1.0
}
fn default_slope() -> f64 {
    15.0
}
fn default_step() -> f64 {
    0.15
}

impl Params for GroundParams {
    fn validate(&self) -> Vec<ParamIssue> {
        let mut v = Vec::new();
        for (name, x) in [
            ("threshold_m", self.threshold_m),
            ("cell_m", self.cell_m),
            ("max_step_m", self.max_step_m),
        ] {
            if !(x.is_finite() && x > 0.0) {
                v.push(ParamIssue::new(name, "must be a positive number of metres"));
            }
        }
        match self.sensor_height_m {
            Some(h) if !h.is_finite() => v.push(ParamIssue::new(
                "sensor_height_m",
                "must be a finite number of metres",
            )),
            None if self.method == GroundMethod::Height => v.push(ParamIssue::new(
                "sensor_height_m",
                "`method: height` needs the sensor's height above the ground",
            )),
            _ => {}
        }
        v
    }
}

/// The settings of [`ground_split`].
#[derive(Clone, Debug)]
pub struct GroundConfig {
    /// The method.
    pub method: GroundMethod,
    /// Ground distance, metres.
    pub threshold: f64,
    /// Cell edge, metres.
    pub cell: f64,
    /// Steepest cell plane, degrees.
    pub max_slope_deg: f64,
    /// Largest jump from the prediction, metres.
    pub max_step: f64,
    /// Sensor height above the ground, metres.
    pub sensor_height: Option<f64>,
}

/// The result of [`ground_split`].
#[derive(Clone, Debug, PartialEq)]
pub struct GroundSplit {
    /// Per point: true for ground (false for non-finite points).
    pub is_ground: Vec<bool>,
    /// Occupied cells.
    pub cells: usize,
    /// Occupied cells whose own candidate was rejected for the prediction.
    pub replaced: usize,
}

/// Hop count offset of grounds that derive from the sensor height alone.
const PRIOR: u32 = 1 << 20;

/// Most cells of the `grid` method.
const MAX_CELLS: usize = 1 << 24;

/// A local ground surface `z = anchor.z + g · (xy − anchor.xy)`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Surface {
    anchor: [f64; 3],
    grad: [f64; 2],
}

impl Surface {
    fn z_at(&self, x: f64, y: f64) -> f64 {
        self.anchor[2] + self.grad[0] * (x - self.anchor[0]) + self.grad[1] * (y - self.anchor[1])
    }

    /// Distance of `p` from the plane.
    fn distance(&self, p: &[f32; 3]) -> f64 {
        let dz = p[2] as f64 - self.z_at(p[0] as f64, p[1] as f64);
        dz.abs() / (1.0 + self.grad[0].powi(2) + self.grad[1].powi(2)).sqrt()
    }
}

/// A cell's own ground candidate: a point of it and, when well determined, its slope.
#[derive(Clone, Copy, Debug)]
struct Candidate {
    anchor: [f64; 3],
    grad: Option<[f64; 2]>,
}

/// Splits the finite points of `cloud` into ground and the rest (see the module doc).
/// An error when the cells would exceed 2²⁴, naming the extent and the cell.
pub fn ground_split(cloud: &PointCloud, cfg: &GroundConfig) -> Result<GroundSplit, String> {
    let pts = &cloud.points;
    let sensor = geom::to_f64(&cloud.viewpoint.origin);
    if cfg.method == GroundMethod::Height {
        let level = sensor[2] - cfg.sensor_height.unwrap_or(0.0) + cfg.threshold;
        return Ok(GroundSplit {
            is_ground: pts
                .iter()
                .map(|p| flow_core::cloud::is_finite(p) && (p[2] as f64) < level)
                .collect(),
            cells: 0,
            replaced: 0,
        });
    }
    let Some((lo, hi)) = cloud.bounds() else {
        return Ok(GroundSplit {
            is_ground: vec![false; pts.len()],
            cells: 0,
            replaced: 0,
        });
    };
    let inv = 1.0 / cfg.cell;
    let cell_of = |v: f64| (v * inv).floor();
    let (x0, y0) = (cell_of(lo[0] as f64), cell_of(lo[1] as f64));
    let (x1, y1) = (cell_of(hi[0] as f64), cell_of(hi[1] as f64));
    let (nx, ny) = (x1 - x0 + 1.0, y1 - y0 + 1.0);
    if !(nx * ny).is_finite() || nx * ny > MAX_CELLS as f64 {
        return Err(format!(
            "ground: cell {} m is too small for the extent {:.1} × {:.1} m (about {:.3e} cells, \
             at most {MAX_CELLS})",
            cfg.cell,
            hi[0] - lo[0],
            hi[1] - lo[1],
            nx * ny
        ));
    }
    let (nx, ny) = (nx as usize, ny as usize);
    let key = |p: &[f32; 3]| {
        let i = (cell_of(p[0] as f64) - x0) as usize;
        let j = (cell_of(p[1] as f64) - y0) as usize;
        i.min(nx - 1) + nx * j.min(ny - 1)
    };
    // Points grouped by cell (counting sort, ascending index inside a cell).
    let mut starts = vec![0usize; nx * ny + 1];
    for p in pts.iter().filter(|p| flow_core::cloud::is_finite(p)) {
        starts[key(p) + 1] += 1;
    }
    for k in 0..nx * ny {
        starts[k + 1] += starts[k];
    }
    let mut fill = starts.clone();
    let mut order = vec![0usize; starts[nx * ny]];
    for (i, p) in pts.iter().enumerate() {
        if flow_core::cloud::is_finite(p) {
            let k = key(p);
            order[fill[k]] = i;
            fill[k] += 1;
        }
    }
    let members = |k: usize| &order[starts[k]..starts[k + 1]];
    let occupied: Vec<usize> = (0..nx * ny)
        .filter(|&k| starts[k + 1] > starts[k])
        .collect();
    let candidates: Vec<Option<Candidate>> = occupied
        .par_iter()
        .map(|&k| candidate(pts, members(k), cfg))
        .collect();
    let mut cand: Vec<Option<Candidate>> = vec![None; nx * ny];
    for (&k, c) in occupied.iter().zip(candidates) {
        cand[k] = c;
    }
    // The sensor's cell, clamped into the grid.
    let si = ((cell_of(sensor[0]) - x0).clamp(0.0, (nx - 1) as f64)) as i64;
    let sj = ((cell_of(sensor[1]) - y0).clamp(0.0, (ny - 1) as f64)) as i64;
    let mut visit: Vec<usize> = (0..nx * ny).collect();
    let dist2 = |k: usize| {
        let (i, j) = ((k % nx) as i64, (k / nx) as i64);
        (i - si).pow(2) + (j - sj).pow(2)
    };
    visit.sort_by_key(|&k| (dist2(k), k));
    let centre = |k: usize| {
        (
            (x0 + (k % nx) as f64 + 0.5) * cfg.cell,
            (y0 + (k / nx) as f64 + 0.5) * cfg.cell,
        )
    };
    let slope_step = cfg.max_slope_deg.to_radians().tan() * cfg.cell;
    // Each cell's ground and its hops: cells since the last one whose own candidate held,
    // counted from `PRIOR` up while the ground derives from the sensor height alone (so a
    // neighbour of observed ancestry is always preferred).
    let mut ground: Vec<Option<(Surface, u32)>> = vec![None; nx * ny];
    let mut replaced = 0usize;
    for &k in &visit {
        let (cx, cy) = centre(k);
        let (i, j) = ((k % nx) as i64, (k / nx) as i64);
        // Prediction from the visited neighbours with the fewest hops.
        let mut hops = u32::MAX;
        for dj in -1..=1i64 {
            for di in -1..=1i64 {
                let (a, b) = (i + di, j + dj);
                if (di, dj) == (0, 0) || a < 0 || b < 0 || a >= nx as i64 || b >= ny as i64 {
                    continue;
                }
                if let Some((_, h)) = ground[a as usize + nx * b as usize] {
                    hops = hops.min(h);
                }
            }
        }
        let (mut z, mut g, mut n) = (0.0, [0.0; 2], 0usize);
        for dj in -1..=1i64 {
            for di in -1..=1i64 {
                let (a, b) = (i + di, j + dj);
                if (di, dj) == (0, 0) || a < 0 || b < 0 || a >= nx as i64 || b >= ny as i64 {
                    continue;
                }
                if let Some((s, h)) = ground[a as usize + nx * b as usize]
                    && h == hops
                {
                    z += s.z_at(cx, cy);
                    g[0] += s.grad[0];
                    g[1] += s.grad[1];
                    n += 1;
                }
            }
        }
        let prediction = if n > 0 {
            let m = n as f64;
            Some((
                Surface {
                    anchor: [cx, cy, z / m],
                    grad: [g[0] / m, g[1] / m],
                },
                hops,
            ))
        } else if (i, j) == (si, sj) {
            // The sensor's height gives the level, not the slope: one hop of doubt.
            cfg.sensor_height.map(|h| {
                (
                    Surface {
                        anchor: [sensor[0], sensor[1], sensor[2] - h],
                        grad: [0.0; 2],
                    },
                    PRIOR + 1,
                )
            })
        } else {
            None
        };
        let own = cand[k].map(|c| Surface {
            anchor: c.anchor,
            grad: c.grad.or(prediction.map(|p| p.0.grad)).unwrap_or([0.0; 2]),
        });
        ground[k] = match (own, prediction) {
            (Some(o), Some((p, h))) => {
                // Before any ground was seen, the unobserved slope of `h` cells from the
                // sensor may explain a jump; after, only the step.
                let unseen = if h >= PRIOR { (h - PRIOR) as f64 } else { 0.0 };
                let up = cfg.max_step + slope_step * unseen;
                // The ground is the lowest surface: a lower candidate may also undo the
                // drift of a prediction carried across `h` empty cells.
                let down = cfg.max_step + slope_step * (h % PRIOR) as f64;
                let jump = o.z_at(cx, cy) - p.z_at(cx, cy);
                if jump <= up && -jump <= down {
                    Some((o, 0))
                } else {
                    replaced += 1;
                    Some((p, h.saturating_add(1)))
                }
            }
            (Some(o), None) => Some((o, 0)),
            (None, Some((p, h))) => Some((p, h.saturating_add(1))),
            (None, None) => None,
        };
    }
    let mut is_ground = vec![false; pts.len()];
    for &k in &occupied {
        if let Some((s, _)) = ground[k] {
            for &i in members(k) {
                is_ground[i] = s.distance(&pts[i]) < cfg.threshold;
            }
        }
    }
    Ok(GroundSplit {
        is_ground,
        cells: occupied.len(),
        replaced,
    })
}

/// The candidate ground of one cell from its points (see the module doc, step 2).
fn candidate(pts: &[[f32; 3]], members: &[usize], cfg: &GroundConfig) -> Option<Candidate> {
    if members.is_empty() {
        return None;
    }
    let mut zs: Vec<f64> = members.iter().map(|&i| pts[i][2] as f64).collect();
    zs.sort_by(f64::total_cmp);
    let low = (zs.len() / 10).max(3).min(zs.len());
    let lpr = zs[..low].iter().sum::<f64>() / low as f64;
    let seeds: Vec<usize> = members
        .iter()
        .copied()
        .filter(|&i| (pts[i][2] as f64) < lpr + cfg.threshold)
        .collect();
    let max_grad = cfg.max_slope_deg.to_radians().tan();
    let Some(first) = fit(pts, &seeds, cfg.cell, max_grad) else {
        let anchor = centroid(pts, &seeds);
        return Some(Candidate {
            anchor: [anchor[0], anchor[1], lpr],
            grad: None,
        });
    };
    // Refit once to the cell's points near the first plane.
    let near: Vec<usize> = members
        .iter()
        .copied()
        .filter(|&i| first.distance(&pts[i]) < cfg.threshold)
        .collect();
    let s = fit(pts, &near, cfg.cell, max_grad).unwrap_or(first);
    Some(Candidate {
        anchor: s.anchor,
        grad: Some(s.grad),
    })
}

/// Mean position of the points at `idx` (not empty).
fn centroid(pts: &[[f32; 3]], idx: &[usize]) -> [f64; 3] {
    let mut c = [0.0; 3];
    for &i in idx {
        for a in 0..3 {
            c[a] += pts[i][a] as f64;
        }
    }
    c.map(|v| v / idx.len().max(1) as f64)
}

/// The least-squares plane of `idx` as a surface, when at least 3 points spread in x–y
/// (second principal spread ≥ 15 % of the cell) and the slope is within `max_grad`.
fn fit(pts: &[[f32; 3]], idx: &[usize], cell: f64, max_grad: f64) -> Option<Surface> {
    if idx.len() < 3 {
        return None;
    }
    let c = centroid(pts, idx);
    let mut m = Matrix2::zeros();
    for &i in idx {
        let d = [pts[i][0] as f64 - c[0], pts[i][1] as f64 - c[1]];
        m[(0, 0)] += d[0] * d[0];
        m[(0, 1)] += d[0] * d[1];
        m[(1, 1)] += d[1] * d[1];
    }
    m[(1, 0)] = m[(0, 1)];
    m /= idx.len() as f64;
    let e = SymmetricEigen::new(m);
    let spread = e.eigenvalues.iter().copied().fold(f64::INFINITY, f64::min);
    let spread = spread.max(0.0).sqrt();
    if spread.is_nan() || spread < 0.15 * cell {
        return None;
    }
    let [a, b, cc, _] = geom::fit_plane(pts, idx)?;
    if cc.abs() < 1e-9 {
        return None;
    }
    let grad = [-a / cc, -b / cc];
    (grad[0].hypot(grad[1]) <= max_grad).then_some(Surface { anchor: c, grad })
}

/// The `filter.ground` plugin.
pub struct Ground;

impl Plugin for Ground {
    type Params = GroundParams;
    fn name(&self) -> &'static str {
        "filter.ground"
    }
    fn doc(&self) -> &'static str {
        "lidar ground removal (z up, sensor at the viewpoint): per-cell lowest-point plane fits \
         grown outwards from the sensor, a cell's plane replaced by its neighbours' when it \
         jumps by more than `max_step_m` (`grid`), or a fixed height below the sensor \
         (`height`); default output `rest`"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        vec![PortSpec::new("cloud", PortType::Cloud, "lidar scan, z up")]
    }
    fn outputs(&self) -> Vec<PortSpec> {
        vec![
            PortSpec::new("rest", PortType::Cloud, "the finite points off the ground"),
            PortSpec::new(
                "ground",
                PortType::Cloud,
                "the ground points (write `in: NODE.ground`)",
            ),
        ]
    }
    fn build(&self, p: GroundParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(GroundNode(GroundConfig {
            method: p.method,
            threshold: p.threshold_m,
            cell: p.cell_m,
            max_slope_deg: p.max_slope_deg,
            max_step: p.max_step_m,
            sensor_height: p.sensor_height_m,
        }))))
    }
}

struct GroundNode(GroundConfig);

impl Node for GroundNode {
    fn process(&self, _: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let cloud = inputs.cloud("cloud")?;
        let split = ground_split(cloud, &self.0)?;
        let (mut ground, mut rest) = (Vec::new(), Vec::new());
        for (i, p) in cloud.points.iter().enumerate() {
            if split.is_ground[i] {
                ground.push(i);
            } else if flow_core::cloud::is_finite(p) {
                rest.push(i);
            }
        }
        let valid = ground.len() + rest.len();
        Ok(Outputs::new()
            .note("ground", ground.len() as f64)
            .note("ground_ratio", ground.len() as f64 / valid.max(1) as f64)
            .note("cells", split.cells as f64)
            .note("replaced", split.replaced as f64)
            .with("rest", cloud.select(&rest))
            .with("ground", cloud.select(&ground)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flow_core::testkit::TestNode;
    use rand::Rng;

    /// The terrain: a 4.6° slope along x, 1.7° along y, and a gentle 10 cm wave.
    fn terrain(x: f64, y: f64) -> f64 {
        -1.8 + 0.08 * x + 0.03 * y + 0.1 * (x / 8.0).sin()
    }

    /// Axis-aligned boxes `[x0, x1] × [y0, y1]`, from `base` above the terrain to `top`.
    const BOXES: [([f64; 4], f64, f64); 5] = [
        ([6.0, 10.0, -3.0, -1.0], 0.3, 1.5),  // a car
        ([-15.0, -5.0, 8.0, 8.3], 0.3, 3.0),  // a wall
        ([12.0, 12.2, 5.0, 5.2], 0.3, 3.0),   // a pole
        ([-8.2, -8.0, -6.2, -6.0], 0.3, 3.0), // a pole
        ([4.0, 4.5, 3.0, 3.5], 0.3, 1.7),     // a pedestrian
    ];

    fn in_box(x: f64, y: f64, b: &[f64; 4], margin: f64) -> bool {
        x >= b[0] - margin && x <= b[1] + margin && y >= b[2] - margin && y <= b[3] + margin
    }

    /// A lidar-like scan: ground on rings 3–40 m (1° apart) with ±1.5 cm noise, none under
    /// the boxes; the boxes' sides and tops at 10 cm. Returns the cloud and per point
    /// whether it is ground by construction.
    fn scan() -> (PointCloud, Vec<bool>) {
        let mut rng = flow_core::seed::rng(5);
        let mut pts = Vec::new();
        let mut truth = Vec::new();
        let mut r = 3.0;
        while r < 40.0 {
            for a in 0..360 {
                let t = (a as f64 + 0.37 * r).to_radians();
                let (x, y) = (r * t.cos(), r * t.sin());
                if BOXES.iter().any(|(b, _, _)| in_box(x, y, b, 0.05)) {
                    continue;
                }
                let z = terrain(x, y) + rng.random_range(-0.015..0.015);
                pts.push([x as f32, y as f32, z as f32]);
                truth.push(true);
            }
            r += 0.02 * r;
        }
        for (b, base, top) in BOXES {
            let steps = |lo: f64, hi: f64| ((hi - lo) / 0.1).ceil() as usize;
            let (nx, ny) = (steps(b[0], b[1]), steps(b[2], b[3]));
            let nz = steps(base, top);
            let mut put = |x: f64, y: f64, h: f64| {
                pts.push([x as f32, y as f32, (terrain(x, y) + h) as f32]);
                truth.push(false);
            };
            for i in 0..=nx {
                let x = b[0] + (b[1] - b[0]) * i as f64 / nx as f64;
                for j in 0..=ny {
                    let y = b[2] + (b[3] - b[2]) * j as f64 / ny as f64;
                    put(x, y, top);
                }
                for k in 0..=nz {
                    let h = base + (top - base) * k as f64 / nz as f64;
                    put(x, b[2], h);
                    put(x, b[3], h);
                }
            }
            for j in 0..=ny {
                let y = b[2] + (b[3] - b[2]) * j as f64 / ny as f64;
                for k in 0..=nz {
                    let h = base + (top - base) * k as f64 / nz as f64;
                    put(b[0], y, h);
                    put(b[1], y, h);
                }
            }
        }
        pts.push([f32::NAN; 3]);
        truth.push(false);
        (PointCloud::from_points(pts), truth)
    }

    fn cfg(sensor_height: Option<f64>) -> GroundConfig {
        GroundConfig {
            method: GroundMethod::Grid,
            threshold: 0.2,
            cell: 1.0,
            max_slope_deg: 15.0,
            max_step: 0.15,
            sensor_height,
        }
    }

    fn mistakes(split: &GroundSplit, truth: &[bool]) -> (usize, usize) {
        let missed = (0..truth.len())
            .filter(|&i| truth[i] && !split.is_ground[i])
            .count();
        let wrong = (0..truth.len())
            .filter(|&i| !truth[i] && split.is_ground[i])
            .count();
        (missed, wrong)
    }

    #[test]
    fn the_grid_splits_a_sloped_scan_with_objects_pointwise() {
        let (cloud, truth) = scan();
        for h in [None, Some(1.8)] {
            let split = ground_split(&cloud, &cfg(h)).unwrap();
            assert_eq!(mistakes(&split, &truth), (0, 0), "sensor height {h:?}");
            // The car's and the wall's inner cells held no ground: they were replaced.
            assert!(split.replaced >= 2, "{}", split.replaced);
            assert_eq!(split, ground_split(&cloud, &cfg(h)).unwrap());
        }
    }

    #[test]
    fn a_fixed_height_misses_the_slope() {
        // The same scan with a flat cut: the slope rises above the level far along +x.
        let (cloud, truth) = scan();
        let mut c = cfg(Some(1.8));
        c.method = GroundMethod::Height;
        let split = ground_split(&cloud, &c).unwrap();
        let (missed, wrong) = mistakes(&split, &truth);
        assert!(missed > 1000, "{missed}");
        // Far along −x the terrain sinks: object bottoms there fall below the cut.
        assert!(wrong > 0);
    }

    #[test]
    fn degenerate_inputs_and_a_too_fine_grid() {
        let c = cfg(None);
        for cloud in [
            PointCloud::default(),
            PointCloud::from_points(vec![[f32::NAN; 3]; 4]),
        ] {
            let s = ground_split(&cloud, &c).unwrap();
            assert!(s.is_ground.iter().all(|g| !g));
        }
        let one = ground_split(&PointCloud::from_points(vec![[1.0, 2.0, -1.0]]), &c).unwrap();
        assert_eq!(one.is_ground, vec![true]);
        let same = ground_split(&PointCloud::from_points(vec![[1.0; 3]; 50]), &c).unwrap();
        assert!(same.is_ground.iter().all(|&g| g));
        let far = PointCloud::from_points(vec![[0.0; 3], [1e5, 1e5, 0.0]]);
        let err = ground_split(&far, &cfg(None)).unwrap_err();
        assert!(err.contains("too small for the extent"), "{err}");
    }

    #[test]
    fn the_node_outputs_rest_first_and_checks_its_parameters() {
        let (cloud, truth) = scan();
        let n_ground = truth.iter().filter(|&&t| t).count();
        let v = Value::from(cloud);
        let mut node = TestNode::build(&Ground, "ground", serde_json::json!({})).unwrap();
        let out = node.run(&[("cloud", &v)]).unwrap();
        let (Some(Value::Cloud(rest)), Some(Value::Cloud(ground))) =
            (out.get("rest"), out.get("ground"))
        else {
            panic!("clouds expected")
        };
        assert_eq!(ground.len(), n_ground);
        assert_eq!(rest.len(), truth.len() - 1 - n_ground);
        assert_eq!(out.notes()["ground"], serde_json::json!(n_ground as f64));
        let bad = serde_json::json!({"method": "height"});
        assert!(TestNode::build(&Ground, "g", bad).is_err());
        let bad = serde_json::json!({"cell_m": 0.0});
        assert!(TestNode::build(&Ground, "g", bad).is_err());
    }

    /// A little-endian `<i4` 1-D `.npy` array.
    fn read_npy_i32(path: &std::path::Path) -> Vec<i32> {
        let b = std::fs::read(path).unwrap();
        let header_len = u16::from_le_bytes([b[8], b[9]]) as usize;
        b[10 + header_len..]
            .chunks_exact(4)
            .map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()
    }

    #[test]
    fn the_shared_lidar_frame_splits_as_its_labels() {
        let dir =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/reference");
        let path = dir.join("lidar_frame.pcd");
        if !path.exists() {
            eprintln!("skipped: {} not found (shared/ absent)", path.display());
            return;
        }
        let cloud = crate::io::read_cloud(&path).unwrap();
        let labels = read_npy_i32(&dir.join("lidar_labels.npy"));
        assert_eq!(labels.len(), cloud.len());
        for h in [None, Some(1.7)] {
            let split = ground_split(&cloud, &cfg(h)).unwrap();
            // Known limits, measured: 226 of 96,537 ground points (0.23 %, far sparse rings)
            // are missed, and object points up to `threshold + max_step` (0.35 m) above the
            // ground can count as ground where a car hides the ground of a whole cell; none
            // 0.4 m or more above it does.
            let ground = labels.iter().filter(|&&l| l == -1).count();
            let missed = (0..labels.len())
                .filter(|&i| labels[i] == -1 && !split.is_ground[i])
                .count();
            let wrong = (0..labels.len())
                .filter(|&i| labels[i] >= 0 && cloud.points[i][2] >= -1.3 && split.is_ground[i])
                .count();
            assert!(missed * 200 < ground, "missed {missed} of {ground}, {h:?}");
            assert_eq!(wrong, 0, "sensor height {h:?}");
        }
    }
}
