//! `track.hungarian`: cross-frame matching of objects by a gated assignment.
//!
//! Every frame, each live track is predicted with constant velocity to
//! `p + v · dt_s · (missed + 1)` and compared with each detected object's centroid:
//!
//! `cost = w_dist · ‖prediction − centroid‖ + w_desc · (1 − cos(signatures))
//!        + w_points · |n_track − n_object| / max(n_track, n_object) + label_penalty · [labels differ]`
//!
//! (`n`: point counts; the size term lets the largest piece of an object that breaks up
//! keep its track, which matters with occlusions in lidar scans).
//!
//! A pair farther apart than `max_speed_kmh` allows in the time since the track was last
//! seen (`max_speed · dt_s · (missed + 1)`) is forbidden. The gated assignment
//! ([`super::assignment::solve_gated`]) then matches tracks and objects; by default every
//! pair inside the speed gate may match (the gate is the largest cost such a pair can
//! have), `max_cost` makes it stricter. A matched object takes its track's id; an
//! unmatched object starts a new track (ids count from 0 in every sequence); a track
//! unmatched for more than `max_missed` frames in a row dies, until then it coasts.
//!
//! Positions are tracked in the world frame by default: each centroid is mapped by the
//! cloud's viewpoint (the sensor pose a lidar source records), so a moving sensor does not
//! make parked cars move; with an identity viewpoint the world frame is the sensor frame.
//!
//! The signature of an object is the concatenation, over `features`, of its descriptor of
//! that name (the element-wise mean when it has several, one per region) or else its
//! scalar feature of that name. The track keeps the signature last seen.
//!
//! Dynamic features written into each object's `features` (tracking frame, SI units):
//! - `velocity_x`, `velocity_y`, `velocity_z`, `speed`: the track's velocity (m/s),
//!   `(observed − last observed) / elapsed`, exponentially smoothed by `smoothing`; 0 for a
//!   new track.
//! - `acceleration`: `‖v_new − v_old‖ / elapsed` (m/s²); 0 until the velocity is known.
//! - `heading_change`: the angle between the old and new velocity (rad, in `[0, π]`),
//!   `angular_speed` that angle over the elapsed time (rad/s); 0 when either speed is below
//!   `min_speed_mps` (a standing object has no heading).
//! - `motion_axis_cos`: `|cos|` between the velocity and the object's principal axis: the
//!   longest axis of its `obb` when it has one, else the first principal component of its
//!   points; 0 when it moves slower than `min_speed_mps` or has fewer than 2 points.
//! - `motion_sensor_cos`: the cosine between the velocity and the sensor's velocity, taken
//!   from the change of the cloud's viewpoint origin since the previous frame. Fallback: 0
//!   when the viewpoint did not move by at least `min_speed_mps · dt_s` (a fixed sensor, or
//!   a source that records no pose), on the first frame, or for a standing object.
//!
//! The node is deterministic: tracks and objects are visited in order, ties in the
//! assignment go by index.

use flow_core::prelude::*;
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

use super::assignment::{CostMatrix, solve_gated};

/// Names of the dynamic features the node writes, in the order it writes them.
pub const DYNAMIC_FEATURES: [&str; 9] = [
    "velocity_x",
    "velocity_y",
    "velocity_z",
    "speed",
    "acceleration",
    "heading_change",
    "angular_speed",
    "motion_axis_cos",
    "motion_sensor_cos",
];

/// The frame positions are tracked in.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum TrackFrame {
    /// Centroids mapped by the cloud's viewpoint (sensor pose) into the world.
    #[default]
    World,
    /// Centroids as they are, in the sensor frame.
    Sensor,
}

/// Parameters of `track.hungarian`.
#[derive(Clone, Debug, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct HungarianParams {
    /// Time between two frames, seconds (e.g. 0.1 for a 10 Hz lidar).
    #[serde(default = "default_dt")]
    #[schemars(extend("unit" = "s", "exclusiveMinimum" = 0.0))]
    pub dt_s: f64,
    /// Largest speed of a tracked object; with `dt_s` it gates the centroid distance
    /// (140 km/h on a highway).
    #[serde(default = "default_speed")]
    #[schemars(extend("unit" = "km/h", "exclusiveMinimum" = 0.0))]
    pub max_speed_kmh: f64,
    /// Weight of the centroid distance, cost per metre.
    #[serde(default = "one")]
    #[schemars(range(min = 0.0), extend("unit" = "1/m"))]
    pub w_dist: f64,
    /// Weight of the descriptor dissimilarity `1 − cosine similarity` (in `[0, 2]`).
    #[serde(default = "one")]
    #[schemars(range(min = 0.0))]
    pub w_desc: f64,
    /// Descriptors (or scalar features) whose concatenation is compared by cosine
    /// similarity; none by default.
    #[serde(default)]
    pub features: Vec<String>,
    /// Weight of the change in point count, `|n_track − n_object| / max(n_track, n_object)`
    /// (in `[0, 1]`): when an object breaks into pieces, the largest keeps the track.
    #[serde(default = "one")]
    #[schemars(range(min = 0.0))]
    pub w_points: f64,
    /// Cost added when the track's and the object's labels differ (both labelled).
    #[serde(default = "default_label_penalty")]
    #[schemars(range(min = 0.0))]
    pub label_penalty: f64,
    /// Pairs costing more than this stay unmatched; by default any pair inside the
    /// speed gate may match.
    #[serde(default)]
    #[schemars(range(min = 0.0))]
    pub max_cost: Option<f64>,
    /// A track unmatched for more than this many frames in a row dies; until then it
    /// coasts with constant velocity.
    #[serde(default = "default_max_missed")]
    #[schemars(range(max = 1000))]
    pub max_missed: usize,
    /// Velocity smoothing: `v = smoothing · v_old + (1 − smoothing) · v_measured`.
    #[serde(default = "default_smoothing")]
    #[schemars(range(min = 0.0, max = 0.99))]
    pub smoothing: f64,
    /// Below this speed an object has no heading (heading features are 0).
    #[serde(default = "default_min_speed")]
    #[schemars(range(min = 0.0), extend("unit" = "m/s"))]
    pub min_speed_mps: f64,
    /// Track in the `world` frame (centroids mapped by the cloud's viewpoint; default) or
    /// in the `sensor` frame.
    #[serde(default)]
    pub frame: TrackFrame,
}

fn default_dt() -> f64 {
    0.1
}
fn default_speed() -> f64 {
    140.0
}
fn one() -> f64 {
    1.0
}
fn default_label_penalty() -> f64 {
    2.0
}
fn default_max_missed() -> usize {
    2
}
fn default_smoothing() -> f64 {
    0.3
}
fn default_min_speed() -> f64 {
    0.1
}

impl Params for HungarianParams {
    fn validate(&self) -> Vec<ParamIssue> {
        let mut v = Vec::new();
        let positive = [("dt_s", self.dt_s), ("max_speed_kmh", self.max_speed_kmh)];
        for (name, x) in positive {
            if !(x.is_finite() && x > 0.0) {
                v.push(ParamIssue::new(name, "must be a positive number"));
            }
        }
        let non_negative = [
            ("w_dist", self.w_dist),
            ("w_desc", self.w_desc),
            ("w_points", self.w_points),
            ("label_penalty", self.label_penalty),
            ("min_speed_mps", self.min_speed_mps),
            ("max_cost", self.max_cost.unwrap_or(0.0)),
        ];
        for (name, x) in non_negative {
            if !(x.is_finite() && x >= 0.0) {
                v.push(ParamIssue::new(name, "must be a finite number ≥ 0"));
            }
        }
        if !(0.0..1.0).contains(&self.smoothing) {
            v.push(ParamIssue::new("smoothing", "must be in [0, 1)"));
        }
        if self.features.iter().any(String::is_empty) {
            v.push(ParamIssue::new("features", "names must not be empty"));
        }
        v
    }
}

/// The `track.hungarian` plugin.
pub struct Hungarian;

impl Plugin for Hungarian {
    type Params = HungarianParams;
    fn name(&self) -> &'static str {
        "track.hungarian"
    }
    fn doc(&self) -> &'static str {
        "cross-frame tracking: gated assignment on centroid distance (speed gate), \
         descriptor cosine and label mismatch; births, deaths, constant-velocity coasting; \
         sets each object's track id and dynamic features"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        vec![PortSpec::new(
            "objects",
            PortType::Objects,
            "objects to track",
        )]
    }
    fn outputs(&self) -> Vec<PortSpec> {
        vec![PortSpec::new(
            "objects",
            PortType::Objects,
            "the objects with track ids and dynamic features",
        )]
    }
    fn stateful(&self) -> bool {
        true
    }
    fn build(&self, p: HungarianParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateful(Box::new(Tracker::new(p))))
    }
}

/// One live track.
#[derive(Clone, Debug)]
struct Track {
    id: i64,
    /// Last observed position (tracking frame).
    pos: Vector3<f64>,
    /// Smoothed velocity, once seen twice.
    vel: Option<Vector3<f64>>,
    /// Frames since last observed.
    missed: usize,
    label: Option<usize>,
    signature: Vec<f64>,
    /// Points of the object last seen.
    points: usize,
}

impl Track {
    fn predicted(&self, dt: f64) -> Vector3<f64> {
        let elapsed = dt * (self.missed + 1) as f64;
        self.pos + self.vel.unwrap_or_else(Vector3::zeros) * elapsed
    }
}

/// The tracker's state across the frames of a sequence.
pub struct Tracker {
    p: HungarianParams,
    tracks: Vec<Track>,
    next_id: i64,
    /// The previous frame's sensor origin (world frame).
    last_origin: Option<Vector3<f64>>,
}

/// A detection of the current frame, in the tracking frame.
struct Detection {
    pos: Vector3<f64>,
    points: usize,
    label: Option<usize>,
    signature: Vec<f64>,
    axis: Option<Vector3<f64>>,
}

impl Tracker {
    /// A tracker with no tracks.
    pub fn new(p: HungarianParams) -> Tracker {
        Tracker {
            p,
            tracks: Vec::new(),
            next_id: 0,
            last_origin: None,
        }
    }

    fn max_speed_mps(&self) -> f64 {
        self.p.max_speed_kmh / 3.6
    }

    /// The cost of matching `t` with `d`, `+∞` outside the speed gate.
    fn cost(&self, t: &Track, d: &Detection) -> f64 {
        let gate = self.max_speed_mps() * self.p.dt_s * (t.missed + 1) as f64;
        let dist = (t.predicted(self.p.dt_s) - d.pos).norm();
        // A NaN distance (a non-finite centroid) is outside the gate too.
        if dist.is_nan() || dist > gate {
            return f64::INFINITY;
        }
        let mut c = self.p.w_dist * dist;
        if !self.p.features.is_empty() {
            c += self.p.w_desc * (1.0 - cosine(&t.signature, &d.signature));
        }
        let most = t.points.max(d.points);
        if most > 0 {
            c += self.p.w_points * t.points.abs_diff(d.points) as f64 / most as f64;
        }
        if let (Some(a), Some(b)) = (t.label, d.label)
            && a != b
        {
            c += self.p.label_penalty;
        }
        c
    }

    /// The largest cost a pair inside the speed gate can have.
    fn default_gate(&self) -> f64 {
        let missed = self.tracks.iter().map(|t| t.missed).max().unwrap_or(0);
        let dist = self.max_speed_mps() * self.p.dt_s * (missed + 1) as f64;
        let desc = if self.p.features.is_empty() { 0.0 } else { 2.0 };
        self.p.w_dist * dist + self.p.w_desc * desc + self.p.w_points + self.p.label_penalty
    }

    /// Tracks one frame's objects: sets track ids and dynamic features.
    pub fn step(&mut self, objects: &Objects) -> NodeResult<(Objects, FrameStats)> {
        let vp = objects.cloud.viewpoint;
        let (rot, origin) = match self.p.frame {
            TrackFrame::World => viewpoint_pose(&vp),
            TrackFrame::Sensor => (Matrix3::identity(), Vector3::zeros()),
        };
        let world_origin = Vector3::from(vp.origin.map(f64::from));
        let dt = self.p.dt_s;
        // The sensor's velocity, expressed in the tracking frame.
        let sensor_vel = self.last_origin.and_then(|last| {
            let v = (world_origin - last) / dt;
            let v = match self.p.frame {
                TrackFrame::World => v,
                TrackFrame::Sensor => viewpoint_pose(&vp).0.transpose() * v,
            };
            (v.norm() >= self.p.min_speed_mps.max(1e-9)).then_some(v)
        });
        self.last_origin = Some(world_origin);

        let mut dets = Vec::with_capacity(objects.items.len());
        for o in &objects.items {
            dets.push(Detection {
                pos: rot * Vector3::from(o.centroid) + origin,
                points: o.cloud.len().max(o.indices.len()),
                label: o.label.as_ref().map(|l| l.class),
                signature: signature(o, &self.p.features)?,
                axis: principal_axis(o).map(|a| rot * a),
            });
        }
        let costs = CostMatrix::from_fn(self.tracks.len(), dets.len(), |i, j| {
            self.cost(&self.tracks[i], &dets[j])
        });
        let gate = self.p.max_cost.unwrap_or_else(|| self.default_gate());
        let a = solve_gated(&costs, gate).map_err(NodeError::new)?;

        let mut out = objects.clone();
        let mut stats = FrameStats::default();
        let mut next_tracks = Vec::with_capacity(self.tracks.len() + dets.len());
        for (i, t) in self.tracks.iter().enumerate() {
            let Some(j) = a.row_to_col[i] else {
                let mut t = t.clone();
                t.missed += 1;
                if t.missed <= self.p.max_missed {
                    stats.coasting += 1;
                    next_tracks.push(t);
                } else {
                    stats.deaths += 1;
                }
                continue;
            };
            stats.matched += 1;
            let d = &dets[j];
            let elapsed = dt * (t.missed + 1) as f64;
            let measured = (d.pos - t.pos) / elapsed;
            let vel = match t.vel {
                Some(old) => old * self.p.smoothing + measured * (1.0 - self.p.smoothing),
                None => measured,
            };
            let dynamics = Dynamics {
                vel,
                old: t.vel,
                elapsed,
                axis: d.axis,
                sensor: sensor_vel,
                min_speed: self.p.min_speed_mps,
            };
            let o = &mut out.items[j];
            o.track = Some(t.id);
            dynamics.write(&mut o.features);
            next_tracks.push(Track {
                id: t.id,
                pos: d.pos,
                vel: Some(vel),
                missed: 0,
                label: d.label.or(t.label),
                signature: d.signature.clone(),
                points: d.points,
            });
        }
        for (j, d) in dets.iter().enumerate() {
            if a.col_to_row[j].is_some() {
                continue;
            }
            let id = self.next_id;
            self.next_id += 1;
            stats.births += 1;
            let o = &mut out.items[j];
            o.track = Some(id);
            Dynamics::still().write(&mut o.features);
            next_tracks.push(Track {
                id,
                pos: d.pos,
                vel: None,
                missed: 0,
                label: d.label,
                signature: d.signature.clone(),
                points: d.points,
            });
        }
        // Keep tracks ordered by id so that the next frame visits them in a fixed order.
        next_tracks.sort_by_key(|t| t.id);
        self.tracks = next_tracks;
        stats.live = self.tracks.len();
        Ok((out, stats))
    }
}

/// What happened to the tracks in one frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FrameStats {
    /// Tracks matched to an object.
    pub matched: usize,
    /// Tracks started.
    pub births: usize,
    /// Tracks that died (unmatched for more than `max_missed` frames).
    pub deaths: usize,
    /// Tracks unmatched but still alive.
    pub coasting: usize,
    /// Tracks alive after the frame.
    pub live: usize,
}

impl StatefulNode for Tracker {
    fn process(&mut self, _: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let objects = inputs.objects("objects")?;
        let (out, s) = self.step(objects)?;
        Ok(Outputs::new()
            .note("tracks", s.live as f64)
            .note("births", s.births as f64)
            .note("deaths", s.deaths as f64)
            .note("matched", s.matched as f64)
            .note("coasting", s.coasting as f64)
            .with("objects", out))
    }

    fn reset(&mut self) {
        self.tracks.clear();
        self.next_id = 0;
        self.last_origin = None;
    }
}

/// The motion of one matched object, turned into its dynamic features.
struct Dynamics {
    vel: Vector3<f64>,
    old: Option<Vector3<f64>>,
    elapsed: f64,
    axis: Option<Vector3<f64>>,
    sensor: Option<Vector3<f64>>,
    min_speed: f64,
}

impl Dynamics {
    /// A new track: nothing is known of its motion.
    fn still() -> Dynamics {
        Dynamics {
            vel: Vector3::zeros(),
            old: None,
            elapsed: 1.0,
            axis: None,
            sensor: None,
            min_speed: f64::INFINITY,
        }
    }

    fn write(&self, f: &mut std::collections::BTreeMap<String, f64>) {
        let v = self.vel;
        let speed = v.norm();
        let moving = speed >= self.min_speed && speed > 0.0;
        let acceleration = self.old.map_or(0.0, |old| (v - old).norm() / self.elapsed);
        let heading = match self.old {
            Some(old) if moving && old.norm() >= self.min_speed && old.norm() > 0.0 => {
                angle(&old, &v)
            }
            _ => 0.0,
        };
        let axis_cos = match self.axis {
            Some(a) if moving => (a.dot(&v) / (a.norm() * speed)).abs(),
            _ => 0.0,
        };
        let sensor_cos = match self.sensor {
            Some(s) if moving => s.dot(&v) / (s.norm() * speed),
            _ => 0.0,
        };
        let values = [
            v.x,
            v.y,
            v.z,
            speed,
            acceleration,
            heading,
            heading / self.elapsed,
            finite_or_zero(axis_cos),
            finite_or_zero(sensor_cos),
        ];
        for (name, value) in DYNAMIC_FEATURES.iter().zip(values) {
            f.insert((*name).to_string(), finite_or_zero(value));
        }
    }
}

fn finite_or_zero(x: f64) -> f64 {
    if x.is_finite() { x } else { 0.0 }
}

/// The angle between two non-zero vectors, in `[0, π]` (robust near 0 and π).
fn angle(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.cross(b).norm().atan2(a.dot(b))
}

/// The rotation and origin of a viewpoint (identity for a degenerate quaternion).
fn viewpoint_pose(vp: &Viewpoint) -> (Matrix3<f64>, Vector3<f64>) {
    let [w, x, y, z] = vp.orientation.map(f64::from);
    let q = Quaternion::new(w, x, y, z);
    let rot = if q.norm() > 1e-12 && q.norm().is_finite() {
        UnitQuaternion::from_quaternion(q)
            .to_rotation_matrix()
            .into_inner()
    } else {
        Matrix3::identity()
    };
    let origin = Vector3::from(vp.origin.map(f64::from));
    let origin = if origin.iter().all(|v| v.is_finite()) {
        origin
    } else {
        Vector3::zeros()
    };
    (rot, origin)
}

/// Cosine similarity; 0 when either vector is zero or their lengths differ, 1 when both
/// are empty.
fn cosine(a: &[f64], b: &[f64]) -> f64 {
    if a.is_empty() && b.is_empty() {
        return 1.0;
    }
    if a.len() != b.len() {
        return 0.0;
    }
    let (mut ab, mut aa, mut bb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        ab += x * y;
        aa += x * x;
        bb += y * y;
    }
    let d = (aa * bb).sqrt();
    if d > 0.0 && d.is_finite() {
        (ab / d).clamp(-1.0, 1.0)
    } else {
        0.0
    }
}

/// The concatenated signature of `o` over `names`.
fn signature(o: &Object, names: &[String]) -> NodeResult<Vec<f64>> {
    let mut s = Vec::new();
    for name in names {
        if let Some(vs) = o.descriptors.get(name) {
            let len = vs.first().map_or(0, Vec::len);
            let mut mean = vec![0.0f64; len];
            let mut n = 0usize;
            for v in vs.iter().filter(|v| v.len() == len) {
                for (m, x) in mean.iter_mut().zip(v) {
                    *m += f64::from(*x);
                }
                n += 1;
            }
            s.extend(mean.into_iter().map(|m| m / n.max(1) as f64));
        } else if let Some(&x) = o.features.get(name) {
            s.push(x);
        } else {
            return Err(NodeError::new(format!(
                "an object has no descriptor or feature `{name}` (listed in `features`); \
                 add the node that computes it upstream"
            )));
        }
    }
    Ok(s)
}

/// The object's principal axis (sensor frame): its box's longest axis, else the first
/// principal component of its finite points.
fn principal_axis(o: &Object) -> Option<Vector3<f64>> {
    if let Some(b) = &o.obb {
        let k = (0..3).max_by(|&a, &c| b.extent[a].total_cmp(&b.extent[c]))?;
        let r = b.rotation;
        let axis = Vector3::new(r[0][k], r[1][k], r[2][k]);
        return (axis.norm() > 0.0 && axis.iter().all(|v| v.is_finite())).then_some(axis);
    }
    let pts = &o.cloud.points;
    let finite: Vec<usize> = (0..pts.len())
        .filter(|&i| flow_core::cloud::is_finite(&pts[i]))
        .collect();
    if finite.len() < 2 {
        return None;
    }
    let (_, cov) = crate::geom::mean_and_covariance(pts, &finite)?;
    let (values, vectors) = crate::geom::sorted_eigen(&cov);
    (values[2] > 0.0).then(|| vectors.column(2).into_owned())
}

#[cfg(test)]
mod tests {
    use super::*;
    use flow_core::testkit::TestNode;
    use serde_json::json;
    use std::sync::Arc;

    /// A small square blob of points around `c`, elongated along x by `long`.
    fn blob(c: [f64; 3], long: f64) -> Object {
        let mut pts = Vec::new();
        for i in 0..5 {
            for k in 0..3 {
                pts.push([
                    (c[0] + (i as f64 - 2.0) * 0.1 * long) as f32,
                    (c[1] + (k as f64 - 1.0) * 0.1) as f32,
                    c[2] as f32,
                ]);
            }
        }
        let cloud = PointCloud::from_points(pts);
        Object::from_indices(&cloud, (0..cloud.len()).collect())
    }

    fn frame(centres: &[[f64; 3]]) -> Value {
        Value::Objects(Arc::new(Objects {
            cloud: Arc::new(PointCloud::default()),
            items: centres.iter().map(|&c| blob(c, 3.0)).collect(),
        }))
    }

    fn run(node: &mut TestNode, index: usize, v: &Value) -> Objects {
        let out = node.run_frame(index, None, &[("objects", v)]).unwrap();
        match out.get("objects") {
            Some(Value::Objects(o)) => Objects::clone(o),
            _ => panic!("objects expected"),
        }
    }

    fn ids(o: &Objects) -> Vec<Option<i64>> {
        o.items.iter().map(|o| o.track).collect()
    }

    fn tracker(params: serde_json::Value) -> TestNode {
        TestNode::build(&Hungarian, "track", params).unwrap()
    }

    #[test]
    fn constant_velocity_objects_keep_their_ids_and_get_their_velocity() {
        // Two objects 1 m apart moving in opposite directions at 2 m/s, dt 0.5 s.
        let mut node = tracker(json!({"dt_s": 0.5, "smoothing": 0.0}));
        let mut seen = Vec::new();
        for k in 0..6 {
            let x = k as f64;
            let o = run(&mut node, k, &frame(&[[x, 0.0, 0.0], [-x, 1.0, 0.0]]));
            seen.push(ids(&o));
            if k >= 1 {
                let f = &o.items[0].features;
                assert!((f["velocity_x"] - 2.0).abs() < 1e-6, "{f:?}");
                assert!((f["speed"] - 2.0).abs() < 1e-6);
                assert!(f["acceleration"].abs() < 1e-6 || k == 1);
                assert!(f["heading_change"].abs() < 1e-6);
                // The blob is long along x: motion along its principal axis.
                assert!((f["motion_axis_cos"] - 1.0).abs() < 1e-6);
                assert_eq!(f["motion_sensor_cos"], 0.0, "a fixed sensor");
                assert!((o.items[1].features["velocity_x"] + 2.0).abs() < 1e-6);
            }
        }
        assert!(
            seen.iter().all(|s| *s == vec![Some(0), Some(1)]),
            "{seen:?}"
        );
    }

    #[test]
    fn crossing_paths_are_resolved_by_the_velocity_prediction() {
        // A moves +x, B moves −x on the same line offset by 0.2 m in y; they cross
        // between frames 2 and 3, where the nearest neighbour alone would swap them.
        let mut node = tracker(json!({"dt_s": 1.0, "smoothing": 0.0}));
        let mut out = Vec::new();
        for k in 0..6 {
            let a = [-2.5 + k as f64, 0.0, 0.0];
            let b = [2.5 - k as f64, 0.2, 0.0];
            // Objects listed in a changing order: ids must follow the objects.
            let v = if k % 2 == 0 {
                frame(&[a, b])
            } else {
                frame(&[b, a])
            };
            let o = run(&mut node, k, &v);
            let (ia, ib) = if k % 2 == 0 { (0, 1) } else { (1, 0) };
            out.push((o.items[ia].track, o.items[ib].track));
        }
        assert!(out.iter().all(|&p| p == (Some(0), Some(1))), "{out:?}");
    }

    #[test]
    fn a_track_coasts_over_two_missed_frames_then_dies_after_max_missed() {
        let mut node = tracker(json!({"dt_s": 1.0, "smoothing": 0.0, "max_missed": 2}));
        let pos = |k: usize| [k as f64 * 1.5, 0.0, 0.0];
        let still = [0.0, 10.0, 0.0];
        assert_eq!(
            ids(&run(&mut node, 0, &frame(&[pos(0), still]))),
            vec![Some(0), Some(1)]
        );
        assert_eq!(
            ids(&run(&mut node, 1, &frame(&[pos(1), still]))),
            vec![Some(0), Some(1)]
        );
        // Object 0 disappears for 2 frames; it coasts to where it should be.
        let out = node
            .run_frame(2, None, &[("objects", &frame(&[still]))])
            .unwrap();
        assert_eq!(out.notes()["coasting"], json!(1.0));
        run(&mut node, 3, &frame(&[still]));
        let back = run(&mut node, 4, &frame(&[pos(4), still]));
        assert_eq!(ids(&back), vec![Some(0), Some(1)], "picked up again");
        // Velocity over the gap: (6 − 1.5) / 3 s.
        assert!((back.items[0].features["velocity_x"] - 1.5).abs() < 1e-6);
        // Now gone for 3 frames: the track dies and a reappearance is a new track.
        for k in 5..8 {
            run(&mut node, k, &frame(&[still]));
        }
        let again = run(&mut node, 8, &frame(&[pos(8), still]));
        assert_eq!(ids(&again), vec![Some(2), Some(1)]);
    }

    #[test]
    fn the_speed_gate_forbids_far_jumps_and_reset_restarts_ids() {
        // 100 km/h at dt 0.1 s: 2.78 m per frame.
        let mut node = tracker(json!({"dt_s": 0.1, "max_speed_kmh": 100.0}));
        run(&mut node, 0, &frame(&[[0.0; 3]]));
        assert_eq!(
            ids(&run(&mut node, 1, &frame(&[[2.5, 0.0, 0.0]]))),
            vec![Some(0)]
        );
        // From 2.5 with velocity ~25 m/s the prediction is 5.0; 9.0 is 4 m past it.
        assert_eq!(
            ids(&run(&mut node, 2, &frame(&[[9.0, 0.0, 0.0]]))),
            vec![Some(1)]
        );
        node.reset();
        assert_eq!(
            ids(&run(&mut node, 0, &frame(&[[50.0, 0.0, 0.0]]))),
            vec![Some(0)]
        );
    }

    #[test]
    fn descriptors_and_labels_break_ties() {
        let with = |c: [f64; 3], d: Vec<f32>, class: usize| {
            let mut o = blob(c, 1.0);
            o.descriptors.insert("vfh".into(), vec![d]);
            o.label = Some(Label { class, score: 1.0 });
            o
        };
        let objs = |items: Vec<Object>| {
            Value::Objects(Arc::new(Objects {
                cloud: Arc::new(PointCloud::default()),
                items,
            }))
        };
        // Frame 1 places both objects half-way: distance alone cannot tell them apart.
        for params in [
            json!({"features": ["vfh"], "w_desc": 5.0, "label_penalty": 0.0}),
            json!({"label_penalty": 5.0}),
        ] {
            let mut node = tracker(params);
            let a0 = with([0.0, 0.0, 0.0], vec![1.0, 0.0], 0);
            let b0 = with([1.0, 0.0, 0.0], vec![0.0, 1.0], 1);
            run(&mut node, 0, &objs(vec![a0, b0]));
            let b1 = with([0.5, 0.1, 0.0], vec![0.0, 1.0], 1);
            let a1 = with([0.5, -0.1, 0.0], vec![1.0, 0.0], 0);
            let o = run(&mut node, 1, &objs(vec![b1, a1]));
            assert_eq!(ids(&o), vec![Some(1), Some(0)]);
        }
        // A missing descriptor is a clear error.
        let mut node = tracker(json!({"features": ["esf"]}));
        let err = node.run_frame(0, None, &[("objects", &frame(&[[0.0; 3]]))]);
        assert!(err.unwrap_err().message.contains("esf"));
    }

    #[test]
    fn world_frame_uses_the_viewpoint_and_the_sensor_motion() {
        // The sensor drives +x at 10 m/s; a parked object stays at world x = 20, a car
        // ahead drives with the sensor (fixed in the sensor frame).
        let mut node = tracker(json!({"dt_s": 0.1, "smoothing": 0.0}));
        for k in 0..4 {
            let sx = k as f64;
            let mut cloud = PointCloud::default();
            cloud.viewpoint.origin = [sx as f32, 0.0, 0.0];
            let v = Value::Objects(Arc::new(Objects {
                cloud: Arc::new(cloud),
                items: vec![blob([20.0 - sx, 3.0, 0.0], 3.0), blob([8.0, 0.0, 0.0], 3.0)],
            }));
            let o = run(&mut node, k, &v);
            assert_eq!(ids(&o), vec![Some(0), Some(1)]);
            if k >= 1 {
                assert!(o.items[0].features["speed"].abs() < 1e-4);
                assert!((o.items[1].features["velocity_x"] - 10.0).abs() < 1e-4);
                if k >= 2 {
                    assert!((o.items[1].features["motion_sensor_cos"] - 1.0).abs() < 1e-6);
                }
            }
        }
        // The same in the sensor frame: the parked object moves at −10 m/s.
        let mut node = tracker(json!({"dt_s": 0.1, "smoothing": 0.0, "frame": "sensor"}));
        let mut last = None;
        for k in 0..2 {
            let v = frame(&[[20.0 - k as f64, 3.0, 0.0]]);
            last = Some(run(&mut node, k, &v));
        }
        let last = last.unwrap();
        assert!((last.items[0].features["velocity_x"] + 10.0).abs() < 1e-4);
    }

    #[test]
    fn turning_gives_heading_change_and_angular_speed() {
        let mut node = tracker(json!({"dt_s": 1.0, "smoothing": 0.0}));
        let path = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [2.0, 0.0, 0.0],
            [2.0, 1.0, 0.0],
        ];
        let mut f = None;
        for (k, p) in path.iter().enumerate() {
            f = Some(run(&mut node, k, &frame(&[*p])).items[0].features.clone());
        }
        let f = f.unwrap();
        let quarter = std::f64::consts::FRAC_PI_2;
        assert!((f["heading_change"] - quarter).abs() < 1e-6);
        assert!((f["angular_speed"] - quarter).abs() < 1e-6);
        assert!((f["acceleration"] - 2f64.sqrt()).abs() < 1e-6);
        // The blob is long along x; it now moves along y.
        assert!(f["motion_axis_cos"].abs() < 1e-6);
        assert_eq!(
            DYNAMIC_FEATURES
                .iter()
                .filter(|n| f.contains_key(**n))
                .count(),
            9
        );
    }

    #[test]
    fn the_largest_piece_of_a_broken_object_keeps_its_track() {
        let sized = |c: [f64; 3], n: usize| {
            let pts: Vec<[f32; 3]> = (0..n)
                .map(|i| {
                    [
                        c[0] as f32 + (i % 10) as f32 * 0.01,
                        c[1] as f32,
                        c[2] as f32,
                    ]
                })
                .collect();
            let cloud = PointCloud::from_points(pts);
            Object::from_indices(&cloud, (0..cloud.len()).collect())
        };
        let objs = |items: Vec<Object>| {
            Value::Objects(Arc::new(Objects {
                cloud: Arc::new(PointCloud::default()),
                items,
            }))
        };
        let mut node = tracker(json!({"w_points": 3.0}));
        run(&mut node, 0, &objs(vec![sized([0.0; 3], 100)]));
        // A small piece slightly nearer than the large one: the large one keeps track 0.
        let o = run(
            &mut node,
            1,
            &objs(vec![
                sized([0.3, 0.0, 0.0], 10),
                sized([-0.4, 0.0, 0.0], 90),
            ]),
        );
        assert_eq!(ids(&o), vec![Some(1), Some(0)]);
        let mut node = tracker(json!({"w_points": 0.0}));
        run(&mut node, 0, &objs(vec![sized([0.0; 3], 100)]));
        let o = run(
            &mut node,
            1,
            &objs(vec![
                sized([0.3, 0.0, 0.0], 10),
                sized([-0.4, 0.0, 0.0], 90),
            ]),
        );
        assert_eq!(ids(&o), vec![Some(0), Some(1)], "by distance alone");
    }

    #[test]
    fn parameters_are_checked() {
        for bad in [
            json!({"dt_s": 0.0}),
            json!({"smoothing": 1.0}),
            json!({"w_dist": -1.0}),
            json!({"features": [""]}),
            json!({"max_cost": -1.0}),
            json!({"gate": 3.0}),
        ] {
            assert!(
                TestNode::build(&Hungarian, "t", bad.clone()).is_err(),
                "{bad}"
            );
        }
        assert!(
            !TestNode::build(&Hungarian, "t", json!({}))
                .unwrap()
                .is_stateless()
        );
    }
}
