//! `evaluate.tracking`: CLEAR MOT scores, continuations and pose errors of tracked objects
//! against the true tracks riding with each frame.
//!
//! Stateful: it sees the frames of each sequence in order and scores every sequence on
//! its own; `finish` reports each sequence under `sequences` and all of them pooled.
//!
//! **Matching (CLEAR MOT, Bernardin & Stiefelhagen 2008).** A *hypothesis* is a detected
//! object with its track id; a true object's identity is its `track` (its instance `id`
//! when it has none). A pair is *valid* when
//! - `match_by: instance` (default): the hypothesis' points belong for at least
//!   `min_fraction` to the true instance (by majority, per-point truth); cost
//!   `1 − IoU` of the two point sets, so that of several pieces of one object the
//!   largest wins;
//! - `match_by: distance`, or `instance` on a frame without per-point truth: the
//!   hypothesis' position is within `max_distance_m` of the true position; cost the
//!   distance.
//!
//! Each frame first keeps every true object's previous correspondence when it is still
//! valid, then matches the rest by the gated assignment of [`crate::track::solve_gated`].
//! A matched true object whose last matched hypothesis had another track id is an
//! *identity switch*; unmatched true objects are *misses*, unmatched hypotheses *false
//! positives* (hypotheses mostly made of an ignored true object are neither). A
//! *fragmentation* is a true track that becomes matched again after being unmatched,
//! having been matched before. `MOTA = 1 − (misses + false positives + switches) / true
//! objects`; `MOTP` the mean distance of matched pairs (metres). `matches_by_label` and
//! `matches_by_track` count the matched pairs per true label and per true track id (which
//! object a sequence's scores are about: a pose tracker's, say).
//!
//! **Continuations.** A true continuation is a true track present in two successive
//! frames of a sequence; it is *kept* when it is matched in both to hypotheses with the
//! same track id. `continuations_kept` is the share of all continuations,
//! `continuations_kept_detected` the share of those matched in both frames (what the
//! tracker, not the detector, decides).
//!
//! **Poses.** Positions are box centres where an `obb` exists, else the object's centroid
//! (the centroid of the true instance's points for a true object without a box). RMSE per
//! axis of matched pairs: x, y, z (metres) and, where both have boxes, roll, pitch, yaw
//! (degrees, `R = Rz(yaw) Ry(pitch) Rx(roll)`, differences wrapped to ±180°). Box axes
//! have no sign (and, for a cube, no order), so the hypothesis' rotation is first
//! composed with the box symmetry (`rotation_symmetry`) that brings it closest to the true
//! one. True objects with fewer than `min_truth_points` points in the source cloud are
//! ignored (with per-point truth only).
//!
//! With `pose: relative` (for a pose tracker such as `track.particle_filter`, whose box
//! is its reference's, not the true one) the errors are those of the motion since the
//! first frame a true track was matched in its sequence, as the particle-filter study
//! plotted tracked poses against the true trajectory: with the true box poses `G₀, G_k`
//! and the hypothesis' `H₀, H_k` (centre and rotation, sensor frame), the position error
//! is `h_k − (R_Gk R_G0ᵀ (h₀ − g₀) + g_k)` (where the hypothesis' reference point should
//! be, had it moved with the true object) and the angle errors those of `R_Hk R_H0ᵀ`
//! against `R_Gk R_G0ᵀ` (no box symmetry: it cancels). Without rotations on both sides
//! the position error is the difference of the displacements.

use std::collections::{BTreeMap, HashMap, HashSet};

use flow_core::prelude::*;
use nalgebra::{Matrix3, Vector3};

use super::{check_share, num, ports, ratio};
use crate::groundtruth::PointTruth;
use crate::track::{CostMatrix, solve_gated};

/// How hypotheses are matched to true objects.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum MatchBy {
    /// By the true instance holding most of the hypothesis' points (per-point truth);
    /// frames without it fall back to `distance`.
    #[default]
    Instance,
    /// By the distance of positions, up to `max_distance_m`.
    Distance,
}

/// Which rotations map a box onto itself when comparing orientations.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum RotationSymmetry {
    /// None: rotations are compared as they are (a tracked reference pose).
    None,
    /// The four half-turns about the box axes (any box; the default).
    #[default]
    Flips,
    /// The 24 rotations of a cube (axis order unknown too).
    Cube,
}

/// Which poses are compared.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum PoseMode {
    /// The boxes as they are (a detector's boxes).
    #[default]
    Absolute,
    /// The motion since the track's first matched frame (a tracked reference pose).
    Relative,
}

/// Parameters of `evaluate.tracking`.
#[derive(Clone, Debug, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TrackingParams {
    /// `instance` (per-point truth majority; default) or `distance`.
    #[serde(default)]
    pub match_by: MatchBy,
    /// Largest distance of a valid pair when matching by distance, metres.
    #[serde(default = "default_max_distance")]
    #[schemars(extend("unit" = "m", "exclusiveMinimum" = 0.0))]
    pub max_distance_m: f64,
    /// Smallest share of a hypothesis' points that must belong to the true instance.
    #[serde(default = "default_min_fraction")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub min_fraction: f64,
    /// True objects with fewer points in the source cloud are ignored.
    #[serde(default = "default_min_truth_points")]
    #[schemars(range(min = 1))]
    pub min_truth_points: usize,
    /// Box symmetries searched when comparing orientations: `none`, `flips` (default)
    /// or `cube`.
    #[serde(default)]
    pub rotation_symmetry: RotationSymmetry,
    /// Pose errors of the boxes as they are (`absolute`, default) or of the motion since
    /// each true track's first matched frame (`relative`).
    #[serde(default)]
    pub pose: PoseMode,
}

fn default_max_distance() -> f64 {
    2.0
}
fn default_min_fraction() -> f64 {
    0.5
}
fn default_min_truth_points() -> usize {
    1
}

impl Params for TrackingParams {
    fn validate(&self) -> Vec<ParamIssue> {
        let mut v = check_share("min_fraction", self.min_fraction);
        if !(self.max_distance_m.is_finite() && self.max_distance_m > 0.0) {
            v.push(ParamIssue::new(
                "max_distance_m",
                "must be a positive number of metres",
            ));
        }
        v
    }
}

/// The `evaluate.tracking` plugin.
pub struct Tracking;

impl Plugin for Tracking {
    type Params = TrackingParams;
    fn name(&self) -> &'static str {
        "evaluate.tracking"
    }
    fn doc(&self) -> &'static str {
        "tracking scores per sequence: identity switches, fragmentations, MOTA, MOTP \
         (CLEAR MOT), true track continuations kept, RMSE of poses per axis"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        ports("tracked objects (with track ids)").0
    }
    fn outputs(&self) -> Vec<PortSpec> {
        ports("").1
    }
    fn stateful(&self) -> bool {
        true
    }
    fn build(&self, p: TrackingParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateful(Box::new(TrackingNode::new(p))))
    }
}

/// Counts and sums of one sequence (or of all pooled).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Scores {
    /// Frames scored.
    pub frames: usize,
    /// True objects over all frames.
    pub truth: usize,
    /// Matched pairs.
    pub matches: usize,
    /// True objects unmatched.
    pub misses: usize,
    /// Hypotheses unmatched.
    pub false_positives: usize,
    /// Identity switches.
    pub switches: usize,
    /// Fragmentations.
    pub fragmentations: usize,
    /// Sum of matched distances (pairs with a known true position).
    pub distance_sum: f64,
    /// Matched pairs with a known true position.
    pub distance_count: usize,
    /// True continuations, and those kept.
    pub continuations: usize,
    /// Continuations kept (same track id in both frames).
    pub kept: usize,
    /// Continuations matched in both frames.
    pub continuations_detected: usize,
    /// Sums of squared errors: x, y, z (m²), roll, pitch, yaw (deg²).
    pub squared: [f64; 6],
    /// Pairs in the position sums, in the angle sums.
    pub counts: [usize; 2],
    /// Matched pairs per true label.
    pub by_label: BTreeMap<String, usize>,
    /// Matched pairs per true track id.
    pub by_track: BTreeMap<i64, usize>,
}

impl Scores {
    fn add(&mut self, o: &Scores) {
        self.frames += o.frames;
        self.truth += o.truth;
        self.matches += o.matches;
        self.misses += o.misses;
        self.false_positives += o.false_positives;
        self.switches += o.switches;
        self.fragmentations += o.fragmentations;
        self.distance_sum += o.distance_sum;
        self.distance_count += o.distance_count;
        self.continuations += o.continuations;
        self.kept += o.kept;
        self.continuations_detected += o.continuations_detected;
        for k in 0..6 {
            self.squared[k] += o.squared[k];
        }
        self.counts[0] += o.counts[0];
        self.counts[1] += o.counts[1];
        for (l, n) in &o.by_label {
            *self.by_label.entry(l.clone()).or_default() += n;
        }
        for (t, n) in &o.by_track {
            *self.by_track.entry(*t).or_default() += n;
        }
    }

    /// `1 − (misses + false positives + switches) / true objects`.
    pub fn mota(&self) -> Option<f64> {
        let errors = (self.misses + self.false_positives + self.switches) as f64;
        ratio(errors, self.truth as f64).map(|e| 1.0 - e)
    }

    /// Mean distance of matched pairs, metres.
    pub fn motp(&self) -> Option<f64> {
        ratio(self.distance_sum, self.distance_count as f64)
    }

    /// RMSE per axis: x, y, z (m), roll, pitch, yaw (deg).
    pub fn rmse(&self) -> [Option<f64>; 6] {
        std::array::from_fn(|k| ratio(self.squared[k], self.counts[k / 3] as f64).map(f64::sqrt))
    }

    fn metrics(&self) -> serde_json::Value {
        let rmse = self.rmse();
        let names = ["x_m", "y_m", "z_m", "roll_deg", "pitch_deg", "yaw_deg"];
        let rmse: serde_json::Map<String, serde_json::Value> = names
            .iter()
            .zip(rmse)
            .map(|(n, v)| ((*n).to_string(), num(v)))
            .collect();
        serde_json::json!({
            "frames": self.frames,
            "truth_objects": self.truth,
            "matches": self.matches,
            "misses": self.misses,
            "false_positives": self.false_positives,
            "id_switches": self.switches,
            "fragmentations": self.fragmentations,
            "mota": num(self.mota()),
            "motp_m": num(self.motp()),
            "continuations": self.continuations,
            "continuations_kept": num(ratio(self.kept as f64, self.continuations as f64)),
            "continuations_kept_detected": num(ratio(
                self.kept as f64,
                self.continuations_detected as f64
            )),
            "switches_per_100_track_frames": num(
                ratio(self.switches as f64, self.matches as f64).map(|r| 100.0 * r)
            ),
            "rmse": rmse,
            "pose_pairs": self.counts[0],
            "angle_pairs": self.counts[1],
            "matches_by_label": self.by_label,
            "matches_by_track": self
                .by_track
                .iter()
                .map(|(t, n)| (t.to_string(), *n))
                .collect::<BTreeMap<_, _>>(),
        })
    }
}

/// What the evaluator remembers within a sequence.
#[derive(Default)]
struct Sequence {
    name: String,
    /// Index of the first frame scored (orders sequences merged from other workers).
    first: usize,
    scores: Scores,
    /// Per true track: the track id of the hypothesis it was last matched to (`None`:
    /// a hypothesis without a track id).
    last_match: HashMap<i64, Option<i64>>,
    /// Per true track present in the previous frame: its hypothesis' track id then.
    previous: HashMap<i64, Option<Option<i64>>>,
    /// Per true track: matched in the last frame it was present.
    last_status: HashMap<i64, bool>,
    /// True tracks matched at least once.
    ever: HashSet<i64>,
    /// Per true track: the true and the hypothesis' pose when first matched
    /// (`pose: relative`).
    anchors: HashMap<i64, (Pose, Pose)>,
}

/// A position and, when known, a rotation.
type Pose = (Vector3<f64>, Option<Matrix3<f64>>);

/// What a worker of a spread run hands to worker 0: its frames without truth and each
/// sequence's scores with its first frame.
#[derive(serde::Serialize, serde::Deserialize)]
struct Partial {
    frames_without_truth: usize,
    sequences: Vec<(usize, String, Scores)>,
}

/// The node: the current sequence and the finished ones.
pub struct TrackingNode {
    p: TrackingParams,
    current: Option<Sequence>,
    done: Vec<Sequence>,
    frames_without_truth: usize,
}

/// A true object of the frame.
struct TrueItem {
    id: i64,
    track: i64,
    label: String,
    pos: Option<Vector3<f64>>,
    rot: Option<Matrix3<f64>>,
}

/// A hypothesis of the frame.
struct Hyp {
    track: Option<i64>,
    pos: Vector3<f64>,
    rot: Option<Matrix3<f64>>,
    /// Number of points.
    len: usize,
    /// Majority instance, its share of the hypothesis' points and their number.
    instance: Option<(i64, f64, usize)>,
}

impl TrackingNode {
    /// An evaluator with nothing seen yet.
    pub fn new(p: TrackingParams) -> TrackingNode {
        TrackingNode {
            p,
            current: None,
            done: Vec::new(),
            frames_without_truth: 0,
        }
    }

    fn close(&mut self) {
        if let Some(s) = self.current.take() {
            self.done.push(s);
        }
    }

    /// Scores one frame's objects against its truth.
    fn score(&mut self, ctx: &FrameContext, objects: &Objects) {
        let Some(truth) = ctx.truth else {
            self.frames_without_truth += 1;
            return;
        };
        let pt = PointTruth::from_ctx(ctx);
        // Per instance: point count and centroid in the source cloud.
        let mut sizes: HashMap<i64, (usize, Vector3<f64>)> = HashMap::new();
        if let (Some(inst), Some(src), Some(_)) = (truth.instance.as_deref(), ctx.source, &pt) {
            for (p, &id) in src.points.iter().zip(inst) {
                if id >= 0 && flow_core::cloud::is_finite(p) {
                    let e = sizes.entry(i64::from(id)).or_insert((0, Vector3::zeros()));
                    e.0 += 1;
                    e.1 += Vector3::from(p.map(f64::from));
                }
            }
        }
        let by_instance = self.p.match_by == MatchBy::Instance && pt.is_some();
        let mut ignored: HashSet<i64> = HashSet::new();
        let mut items = Vec::new();
        for o in &truth.objects {
            let count = sizes.get(&o.id).map_or(0, |s| s.0);
            if pt.is_some() && count < self.p.min_truth_points {
                ignored.insert(o.id);
                continue;
            }
            let pos = o.obb.map(|b| Vector3::from(b.center)).or_else(|| {
                sizes
                    .get(&o.id)
                    .filter(|s| s.0 > 0)
                    .map(|s| s.1 / s.0 as f64)
            });
            items.push(TrueItem {
                id: o.id,
                track: o.track.unwrap_or(o.id),
                label: o.label.clone(),
                pos,
                rot: o.obb.map(|b| Matrix3::from_fn(|r, c| b.rotation[r][c])),
            });
        }
        if !by_instance && items.iter().any(|t| t.pos.is_none()) {
            // Distance matching needs every true position.
            self.frames_without_truth += 1;
            return;
        }
        let hyps: Vec<Hyp> = objects
            .items
            .iter()
            .map(|o| Hyp {
                track: o.track,
                len: o.cloud.len(),
                pos: o
                    .obb
                    .map_or(Vector3::from(o.centroid), |b| Vector3::from(b.center)),
                rot: o.obb.map(|b| Matrix3::from_fn(|r, c| b.rotation[r][c])),
                instance: pt.as_ref().and_then(|pt| {
                    let t = pt.object_truth(&o.cloud.points, ctx.classes);
                    let n = (t.fraction * o.cloud.len() as f64).round() as usize;
                    t.instance.map(|i| (i, t.fraction, n))
                }),
            })
            .collect();
        let p = &self.p;
        // The cost of a valid pair, `None` for an invalid one.
        let pair = |t: &TrueItem, h: &Hyp| -> Option<f64> {
            if by_instance {
                let (i, share, common) = h.instance?;
                let size = sizes.get(&i).map_or(0, |s| s.0);
                let union = (h.len + size).saturating_sub(common).max(1);
                (i == t.id && share >= p.min_fraction).then(|| 1.0 - common as f64 / union as f64)
            } else {
                let d = (t.pos? - h.pos).norm();
                (d <= p.max_distance_m).then_some(d)
            }
        };
        let gate = if by_instance { 1.0 } else { p.max_distance_m };

        let seq = self.current.get_or_insert_with(|| Sequence {
            name: ctx.sequence.to_string(),
            first: ctx.index,
            ..Default::default()
        });
        // 1. Keep still-valid correspondences.
        let mut t_match: Vec<Option<usize>> = vec![None; items.len()];
        let mut h_taken = vec![false; hyps.len()];
        for (k, t) in items.iter().enumerate() {
            let Some(&Some(last)) = seq.last_match.get(&t.track) else {
                continue;
            };
            let keep = hyps
                .iter()
                .enumerate()
                .find(|(j, h)| !h_taken[*j] && h.track == Some(last) && pair(t, h).is_some());
            if let Some((j, _)) = keep {
                t_match[k] = Some(j);
                h_taken[j] = true;
            }
        }
        // 2. Match the rest by the gated assignment.
        let free_t: Vec<usize> = (0..items.len()).filter(|&k| t_match[k].is_none()).collect();
        let free_h: Vec<usize> = (0..hyps.len()).filter(|&j| !h_taken[j]).collect();
        let costs = CostMatrix::from_fn(free_t.len(), free_h.len(), |a, b| {
            pair(&items[free_t[a]], &hyps[free_h[b]]).unwrap_or(f64::INFINITY)
        });
        if let Ok(a) = solve_gated(&costs, gate) {
            for (a, b) in a.pairs() {
                t_match[free_t[a]] = Some(free_h[b]);
                h_taken[free_h[b]] = true;
            }
        }
        // 3. Count.
        let s = &mut seq.scores;
        s.frames += 1;
        s.truth += items.len();
        let mut now: HashMap<i64, Option<Option<i64>>> = HashMap::new();
        for (k, t) in items.iter().enumerate() {
            let Some(j) = t_match[k] else {
                s.misses += 1;
                now.insert(t.track, None);
                seq.last_status.insert(t.track, false);
                continue;
            };
            let h = &hyps[j];
            s.matches += 1;
            *s.by_label.entry(t.label.clone()).or_default() += 1;
            *s.by_track.entry(t.track).or_default() += 1;
            if let Some(last) = seq.last_match.get(&t.track)
                && (last.is_none() || *last != h.track)
            {
                s.switches += 1;
            }
            seq.last_match.insert(t.track, h.track);
            if seq.last_status.get(&t.track) == Some(&false) && seq.ever.contains(&t.track) {
                s.fragmentations += 1;
            }
            seq.last_status.insert(t.track, true);
            seq.ever.insert(t.track);
            now.insert(t.track, Some(h.track));
            let mut rel_rot = None;
            if let Some(tp) = t.pos {
                let e = match p.pose {
                    PoseMode::Absolute => h.pos - tp,
                    PoseMode::Relative => {
                        let ((g0, rg0), (h0, rh0)) = *seq
                            .anchors
                            .entry(t.track)
                            .or_insert(((tp, t.rot), (h.pos, h.rot)));
                        match (t.rot, rg0, h.rot, rh0) {
                            (Some(rg), Some(rg0), Some(rh), Some(rh0)) => {
                                let g = rg * rg0.transpose();
                                rel_rot = Some((g, rh * rh0.transpose()));
                                h.pos - (g * (h0 - g0) + tp)
                            }
                            _ => (h.pos - h0) - (tp - g0),
                        }
                    }
                };
                s.distance_sum += e.norm();
                s.distance_count += 1;
                for a in 0..3 {
                    s.squared[a] += e[a] * e[a];
                }
                s.counts[0] += 1;
            }
            let rots = match p.pose {
                PoseMode::Absolute => t
                    .rot
                    .zip(h.rot)
                    .map(|(rt, rh)| (rt, rh, p.rotation_symmetry)),
                PoseMode::Relative => rel_rot.map(|(rt, rh)| (rt, rh, RotationSymmetry::None)),
            };
            if let Some((rt, rh, sym)) = rots {
                let d = angle_errors(&rt, &rh, sym);
                for (sq, e) in s.squared[3..].iter_mut().zip(d) {
                    *sq += e * e;
                }
                s.counts[1] += 1;
            }
        }
        for (track, status) in &now {
            let Some(before) = seq.previous.get(track) else {
                continue;
            };
            s.continuations += 1;
            if let (Some(b), Some(n)) = (before, status) {
                s.continuations_detected += 1;
                if b.is_some() && b == n {
                    s.kept += 1;
                }
            }
        }
        seq.previous = now;
        for (j, h) in hyps.iter().enumerate() {
            let of_ignored = h.instance.is_some_and(|(i, ..)| ignored.contains(&i));
            if !h_taken[j] && !of_ignored {
                s.false_positives += 1;
            }
        }
    }

    fn metrics(&self) -> Metrics {
        let mut all = Scores::default();
        let mut per = serde_json::Map::new();
        for (k, s) in self.done.iter().chain(self.current.iter()).enumerate() {
            all.add(&s.scores);
            let mut name = if s.name.is_empty() {
                format!("sequence_{k}")
            } else {
                s.name.clone()
            };
            if per.contains_key(&name) {
                name = format!("{name}#{k}");
            }
            per.insert(name, s.scores.metrics());
        }
        let mut m = Metrics::new();
        if let serde_json::Value::Object(o) = all.metrics() {
            m.extend(o);
        }
        m.insert(
            "frames_without_truth".into(),
            self.frames_without_truth.into(),
        );
        m.insert("sequences".into(), serde_json::Value::Object(per));
        m
    }
}

impl StatefulNode for TrackingNode {
    fn process(&mut self, ctx: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let objects = inputs.objects("objects")?;
        if self
            .current
            .as_ref()
            .is_some_and(|s| s.name != ctx.sequence)
        {
            self.close();
        }
        self.score(ctx, objects);
        Ok(Outputs::new().with("objects", Value::Objects(objects.clone())))
    }

    fn reset(&mut self) {
        self.close();
    }

    fn partial(&mut self) -> NodeResult<Option<Vec<u8>>> {
        self.close();
        let part = Partial {
            frames_without_truth: self.frames_without_truth,
            sequences: self
                .done
                .iter()
                .map(|s| (s.first, s.name.clone(), s.scores.clone()))
                .collect(),
        };
        Ok(Some(flow_core::share::encode(&part)?))
    }

    fn merge(&mut self, bytes: &[u8]) -> NodeResult<()> {
        let part: Partial = flow_core::share::decode(bytes)?;
        self.close();
        self.frames_without_truth += part.frames_without_truth;
        self.done.extend(
            part.sequences
                .into_iter()
                .map(|(first, name, scores)| Sequence {
                    name,
                    first,
                    scores,
                    ..Default::default()
                }),
        );
        // Sequences in frame order, as one worker would have scored them.
        self.done.sort_by_key(|s| s.first);
        Ok(())
    }

    fn finish(&mut self, _: &FinishContext) -> NodeResult<Option<Metrics>> {
        Ok(Some(self.metrics()))
    }
}

/// The box symmetries as rotation matrices (the identity first).
fn symmetries(s: RotationSymmetry) -> Vec<Matrix3<f64>> {
    let mut out = vec![Matrix3::identity()];
    match s {
        RotationSymmetry::None => {}
        RotationSymmetry::Flips => {
            for d in [[1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]] {
                out.push(Matrix3::from_diagonal(&Vector3::from(d)));
            }
        }
        RotationSymmetry::Cube => {
            let perms = [
                [0, 1, 2],
                [0, 2, 1],
                [1, 0, 2],
                [1, 2, 0],
                [2, 0, 1],
                [2, 1, 0],
            ];
            for perm in perms {
                for signs in 0..8u8 {
                    let m = Matrix3::from_fn(|r, c| {
                        if perm[c] == r {
                            if signs >> c & 1 == 1 { -1.0 } else { 1.0 }
                        } else {
                            0.0
                        }
                    });
                    if m.determinant() > 0.0 && m != Matrix3::identity() {
                        out.push(m);
                    }
                }
            }
        }
    }
    out
}

/// Roll, pitch, yaw of `R = Rz(yaw) Ry(pitch) Rx(roll)`, radians.
fn euler_zyx(r: &Matrix3<f64>) -> [f64; 3] {
    let pitch = (-r[(2, 0)]).clamp(-1.0, 1.0).asin();
    let roll = r[(2, 1)].atan2(r[(2, 2)]);
    let yaw = r[(1, 0)].atan2(r[(0, 0)]);
    [roll, pitch, yaw]
}

/// An angle wrapped into `(−π, π]`.
fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let w = a - t * (a / t).round();
    if w <= -std::f64::consts::PI { w + t } else { w }
}

/// Roll, pitch and yaw errors (degrees) of `hyp` against `truth`, after the symmetry
/// that brings `hyp` closest to `truth` (smallest rotation angle between them).
fn angle_errors(truth: &Matrix3<f64>, hyp: &Matrix3<f64>, s: RotationSymmetry) -> [f64; 3] {
    // The larger the trace of Rᵀ·H, the smaller the rotation between them; ties keep
    // the first (the identity).
    let mut best = *hyp;
    let mut best_trace = f64::NEG_INFINITY;
    for m in symmetries(s) {
        let h = hyp * m;
        let t = (truth.transpose() * h).trace();
        if t > best_trace {
            best = h;
            best_trace = t;
        }
    }
    let (et, eh) = (euler_zyx(truth), euler_zyx(&best));
    std::array::from_fn(|k| wrap(eh[k] - et[k]).to_degrees())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use flow_core::testkit::TestNode;
    use serde_json::json;
    use std::sync::Arc;

    /// Points of a small 3 × 3 patch around `c`.
    pub(crate) fn patch(c: [f64; 3]) -> Vec<[f32; 3]> {
        let mut v = Vec::new();
        for i in 0..3 {
            for k in 0..3 {
                v.push([
                    (c[0] + (i as f64 - 1.0) * 0.05) as f32,
                    (c[1] + (k as f64 - 1.0) * 0.05) as f32,
                    c[2] as f32,
                ]);
            }
        }
        v
    }

    /// A frame: true objects `(instance, centre)` (track id = instance + 100, a box
    /// centred 0.1 m beyond the points along x), and hypotheses `(instance, track)`
    /// made of that instance's points (instance −1: a background patch far away).
    pub(crate) fn scene(
        truths: &[(i64, [f64; 3])],
        hyps: &[(i64, Option<i64>)],
    ) -> (Truth, Arc<PointCloud>, Value) {
        let mut points = Vec::new();
        let mut instance = Vec::new();
        let mut ranges = HashMap::new();
        for &(id, c) in truths {
            let start = points.len();
            points.extend(patch(c));
            instance.resize(points.len(), id as i32);
            ranges.insert(id, start..points.len());
        }
        let start = points.len();
        points.extend(patch([50.0, 50.0, 0.0]));
        instance.resize(points.len(), -1);
        ranges.insert(-1, start..points.len());
        let source = Arc::new(PointCloud::from_points(points));
        let items = hyps
            .iter()
            .map(|&(i, track)| {
                let mut o = Object::from_indices(&source, ranges[&i].clone().collect());
                o.track = track;
                o
            })
            .collect();
        let truth = Truth {
            instance: Some(instance),
            class: None,
            objects: truths
                .iter()
                .map(|&(id, c)| TruthObject {
                    id,
                    label: "car".into(),
                    obb: Some(Obb {
                        center: [c[0] + 0.1, c[1], c[2]],
                        extent: [1.0, 0.5, 0.5],
                        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                    }),
                    track: Some(id + 100),
                })
                .collect(),
        };
        let objects = Value::Objects(Arc::new(Objects {
            cloud: Arc::clone(&source),
            items,
        }));
        (truth, source, objects)
    }

    fn at(k: usize) -> [f64; 3] {
        [k as f64 * 0.5, 0.0, 0.0]
    }

    /// One frame of a test sequence: true objects `(instance, centre)` and hypotheses
    /// `(instance, track)`.
    pub(crate) type TestFrame = (Vec<(i64, [f64; 3])>, Vec<(i64, Option<i64>)>);

    /// The hand-counted sequence of the module tests: A, B all along, C from frame 2.
    pub(crate) fn hand_sequence() -> Vec<TestFrame> {
        let (a, b, c) = (1, 2, 3);
        let pos = |id: i64, k: usize| {
            let p = at(k);
            [p[0], id as f64 * 2.0, 0.0]
        };
        let ab = |k| vec![(a, pos(a, k)), (b, pos(b, k))];
        let abc = |k| vec![(a, pos(a, k)), (b, pos(b, k)), (c, pos(c, k))];
        vec![
            (ab(0), vec![(a, Some(1)), (b, Some(2))]),
            (ab(1), vec![(a, Some(1)), (b, Some(2)), (-1, Some(9))]),
            (abc(2), vec![(a, Some(1)), (c, Some(3))]),
            (abc(3), vec![(a, Some(4)), (b, Some(2)), (c, Some(3))]),
            (abc(4), vec![(a, Some(4)), (b, Some(2))]),
        ]
    }

    fn run_sequence(node: &mut TestNode, seq: &[TestFrame]) {
        for (k, (truths, hyps)) in seq.iter().enumerate() {
            let (truth, source, objects) = scene(truths, hyps);
            let out = node
                .run_truth(k, &truth, &source, &[("objects", &objects)])
                .unwrap();
            assert!(out.get("objects").is_some());
        }
    }

    fn close(a: &serde_json::Value, b: f64) -> bool {
        // Points are f32: positions carry errors near 1e-7.
        a.as_f64().is_some_and(|a| (a - b).abs() < 1e-6)
    }

    #[test]
    fn clear_mot_counts_by_hand() {
        for params in [
            json!({}),
            json!({"match_by": "distance", "max_distance_m": 0.5}),
        ] {
            let mut node = TestNode::build(&Tracking, "tracking", params.clone()).unwrap();
            run_sequence(&mut node, &hand_sequence());
            let m = node.finish().unwrap().unwrap();
            // GT 2 + 2 + 3 + 3 + 3; misses B@2, C@4; the background FP @1; A switches
            // 1 → 4 @3; B resumes @3 after its miss (one fragmentation).
            assert_eq!(m["truth_objects"], json!(13), "{params}");
            assert_eq!(m["matches"], json!(11));
            assert_eq!(m["misses"], json!(2));
            assert_eq!(m["false_positives"], json!(1));
            assert_eq!(m["id_switches"], json!(1));
            assert_eq!(m["fragmentations"], json!(1));
            assert!(close(&m["mota"], 1.0 - 4.0 / 13.0));
            // Continuations: A 4, B 4, C 2; kept A 3, B 2, C 1; matched in both 7.
            assert_eq!(m["continuations"], json!(10));
            assert!(close(&m["continuations_kept"], 0.6));
            assert!(close(&m["continuations_kept_detected"], 6.0 / 7.0));
            assert!(close(&m["switches_per_100_track_frames"], 100.0 / 11.0));
            // Every hypothesis sits 0.1 m before its true box along x.
            assert!(close(&m["motp_m"], 0.1));
            assert!(close(&m["rmse"]["x_m"], 0.1));
            assert!(close(&m["rmse"]["y_m"], 0.0));
            assert_eq!(m["rmse"]["yaw_deg"], serde_json::Value::Null, "no boxes");
            assert_eq!(m["sequences"]["sequence_0"]["id_switches"], json!(1));
            assert_eq!(m["matches_by_label"], json!({"car": 11}));
            let by_track = m["matches_by_track"].as_object().unwrap();
            assert_eq!(by_track.len(), 3, "{by_track:?}");
            let sum: u64 = by_track.values().map(|v| v.as_u64().unwrap()).sum();
            assert_eq!(sum, 11);
        }
    }

    #[test]
    fn sequences_are_scored_apart_and_pooled() {
        let mut node = TestNode::build(&Tracking, "tracking", json!({})).unwrap();
        run_sequence(&mut node, &hand_sequence());
        node.reset();
        // The same hypothesis ids in a new sequence are no switch.
        run_sequence(&mut node, &hand_sequence()[..2]);
        let m = node.finish().unwrap().unwrap();
        assert_eq!(m["sequences"]["sequence_1"]["id_switches"], json!(0));
        assert_eq!(m["sequences"]["sequence_1"]["truth_objects"], json!(4));
        assert_eq!(m["truth_objects"], json!(17));
        assert_eq!(m["id_switches"], json!(1));
        assert_eq!(m["frames"], json!(7));
    }

    #[test]
    fn a_kept_correspondence_wins_over_a_better_newcomer_and_untracked_objects_switch() {
        // Two hypotheses on A: the previous one (track 1) is kept although track 2 is
        // listed first; the second is a false positive. Then an object without a track id.
        let mut node = TestNode::build(&Tracking, "tracking", json!({})).unwrap();
        let seq = vec![
            (vec![(1, at(0))], vec![(1, Some(1))]),
            (vec![(1, at(1))], vec![(1, Some(2)), (1, Some(1))]),
            (vec![(1, at(2))], vec![(1, None)]),
        ];
        run_sequence(&mut node, &seq);
        let m = node.finish().unwrap().unwrap();
        assert_eq!(
            m["id_switches"],
            json!(1),
            "only the untracked object switches"
        );
        assert_eq!(m["false_positives"], json!(1));
        assert_eq!(m["continuations"], json!(2));
        assert!(close(&m["continuations_kept"], 0.5));
    }

    #[test]
    fn rotation_errors_respect_box_symmetry() {
        let rz = |deg: f64| {
            let (s, c) = deg.to_radians().sin_cos();
            Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
        };
        let e = angle_errors(&rz(30.0), &rz(40.0), RotationSymmetry::Flips);
        assert!((e[2] - 10.0).abs() < 1e-9 && e[0].abs() < 1e-9 && e[1].abs() < 1e-9);
        // A box axis flipped: the same box.
        let e = angle_errors(&rz(30.0), &rz(210.0), RotationSymmetry::Flips);
        assert!(e.iter().all(|v| v.abs() < 1e-9), "{e:?}");
        let e = angle_errors(&rz(30.0), &rz(210.0), RotationSymmetry::None);
        assert!((e[2].abs() - 180.0).abs() < 1e-9);
        // A quarter turn is a symmetry of a cube only.
        let e = angle_errors(&rz(30.0), &rz(120.0), RotationSymmetry::Cube);
        assert!(e.iter().all(|v| v.abs() < 1e-9), "{e:?}");
        let e = angle_errors(&rz(30.0), &rz(120.0), RotationSymmetry::Flips);
        assert!((e[2].abs() - 90.0).abs() < 1e-9);
        assert_eq!(symmetries(RotationSymmetry::Cube).len(), 24);
        // Roll and pitch come out on their own axes.
        let rx = |deg: f64| {
            let (s, c) = deg.to_radians().sin_cos();
            Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
        };
        let e = angle_errors(&Matrix3::identity(), &rx(5.0), RotationSymmetry::None);
        assert!((e[0] - 5.0).abs() < 1e-9 && e[1].abs() < 1e-9 && e[2].abs() < 1e-9);
        assert!((wrap(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
    }

    /// `pose: relative`: a hypothesis whose box is its own (offset centre, other axes)
    /// but moves with the truth scores 0; then a 2 cm and 3° error in one frame.
    #[test]
    fn relative_poses_score_the_motion_since_the_first_match() {
        let rz = |a: f64| {
            let (s, c) = a.sin_cos();
            Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
        };
        let rx = |a: f64| {
            let (s, c) = a.sin_cos();
            Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
        };
        let rows = |m: Matrix3<f64>| std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]));
        let mut node = TestNode::build(
            &Tracking,
            "tracking",
            json!({"match_by": "distance", "max_distance_m": 0.5, "pose": "relative"}),
        )
        .unwrap();
        let own = rx(0.4);
        let offset = Vector3::new(0.05, 0.01, 0.0);
        for k in 0..4 {
            let a = 0.1 * k as f64;
            let g = Vector3::new(0.02 * k as f64, 0.0, 0.5);
            let (de, ae) = if k == 3 {
                (0.02, 3f64.to_radians())
            } else {
                (0.0, 0.0)
            };
            let h = rz(a) * offset + g + Vector3::new(de, 0.0, 0.0);
            let truth = Truth {
                instance: None,
                class: None,
                objects: vec![TruthObject {
                    id: 0,
                    label: "box".into(),
                    obb: Some(Obb {
                        center: g.into(),
                        extent: [0.1; 3],
                        rotation: rows(rz(a)),
                    }),
                    track: Some(0),
                }],
            };
            let source = Arc::new(PointCloud::from_points(vec![[0.0; 3]]));
            let mut o = Object::from_indices(&source, vec![0]);
            o.track = Some(5);
            o.obb = Some(Obb {
                center: h.into(),
                extent: [0.2; 3],
                rotation: rows(rz(a + ae) * own),
            });
            let objects = Value::Objects(Arc::new(Objects {
                cloud: Arc::clone(&source),
                items: vec![o],
            }));
            node.run_truth(k, &truth, &source, &[("objects", &objects)])
                .unwrap();
        }
        let m = node.finish().unwrap().unwrap();
        assert!(
            close(&m["rmse"]["x_m"], (0.02f64 * 0.02 / 4.0).sqrt()),
            "{m:?}"
        );
        assert!(close(&m["rmse"]["y_m"], 0.0));
        assert!(close(&m["rmse"]["yaw_deg"], (9.0f64 / 4.0).sqrt()), "{m:?}");
        assert!(close(&m["rmse"]["roll_deg"], 0.0));
        assert!(close(&m["rmse"]["pitch_deg"], 0.0));
        assert_eq!(m["angle_pairs"], json!(4));
    }

    #[test]
    fn frames_without_truth_are_counted_and_parameters_checked() {
        let mut node = TestNode::build(&Tracking, "tracking", json!({})).unwrap();
        let (_, _, objects) = scene(&[(1, at(0))], &[(1, Some(1))]);
        node.run_frame(0, None, &[("objects", &objects)]).unwrap();
        let m = node.finish().unwrap().unwrap();
        assert_eq!(m["frames_without_truth"], json!(1));
        assert_eq!(m["mota"], serde_json::Value::Null);
        for bad in [
            json!({"min_fraction": 1.5}),
            json!({"max_distance_m": 0.0}),
            json!({"match": "distance"}),
        ] {
            assert!(
                TestNode::build(&Tracking, "t", bad.clone()).is_err(),
                "{bad}"
            );
        }
    }
}
