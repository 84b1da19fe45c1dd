//! `track.particle_filter`: PCL's KLD-adaptive particle filter
//! (`KLDAdaptiveParticleFilterOMPTracker`) over the 6-DoF pose of one or several reference
//! clouds.
//!
//! **State.** `x, y, z` (metres) and `roll, pitch, yaw` (radians) of the transform
//! `T = Translation(x, y, z) · Rz(yaw) · Ry(pitch) · Rx(roll)` that maps the reference,
//! centred on its centroid, into the input cloud's frame. A filter starts at the
//! reference's centroid with zero rotation, with `initial_particles` particles drawn from
//! `initial_noise` (variances) around it.
//!
//! **References.** Each file of `reference_paths` (PCD, PLY, XYZ), in its own coordinates
//! (the object where it was recorded), or else, on the first frame of a sequence with
//! detections, the `targets` objects chosen by `select` (`central`: nearest the optical
//! axis, the cloud's +z; `largest`; `first`; `nearest` to `near_point_m`). A reference's
//! box is its object's `obb` when it has one, else the axis-aligned box of its points.
//!
//! **One step per frame** (PCL's `computeTracking` with `iteration_num` iterations, as the
//! OMP variant runs it): resample (not on the first frame), weight, update.
//! - *Weight*: the input (the `cloud` port when connected, else the objects' cloud) is
//!   cropped to the box around all particles' positions grown by the reference's radius
//!   and `maximum_distance_m` (PCL crops to the box of the transformed references, which
//!   this contains), indexed once by a k-d tree; for every particle each transformed
//!   reference point looks up its nearest input point and, when nearer than
//!   `maximum_distance_m`, adds `1 / (1 + distance_weight · d²)`, times
//!   `1 / (1 + normal_weight · θ²)` with `use_normal` (θ the angle between the normals, 0
//!   coherence where a normal is zero); with `use_normal`, reference points whose
//!   transformed normal makes an angle of at most `occlusion_angle_thr_rad` with the ray
//!   from the camera (at the cloud's origin) are left out; with `normals_k`, clouds
//!   without normals get them by PCA of their `normals_k` nearest points (the input on
//!   its cropped points each frame, a reference once). The raw weight is minus that
//!   sum; particles are weighted in parallel, each on its own, so results do not depend
//!   on the thread count.
//! - *Normalise*: `w' = exp(1 − alpha · (w − w_min) / (w_max − w_min))` over the particles
//!   with a non-zero raw weight (one that matched nothing keeps weight 0, as in PCL), then
//!   divided by the sum; uniform when `w_max = w_min` or the sum is 0.
//! - *Update*: the estimate is the weighted mean state (component-wise, angles included,
//!   as PCL), `motion` the change of the estimate since the last frame.
//! - *Resample* (KLD, Fox 2003): draw a particle by Walker's alias method, add zero-mean
//!   Gaussian `step_noise` (variances), with probability `motion_ratio` add `motion`;
//!   bin each component as `trunc(x_i / bin_size_i)` (the bin around 0 is twice as wide,
//!   as in PCL); stop at `max_particles` or once at least 2 bins are filled and the count
//!   reaches `bound(k) = (k − 1) / (2ε) · (1 − 2/(9(k − 1)) + sqrt(2/(9(k − 1))) · z)³`.
//!
//! **PCL defects fixed on purpose.**
//! 1. PCL's `normalQuantile(delta)` evaluates the standard normal CDF Φ(δ), not its
//!    quantile: for δ = 0.99 it uses z = Φ(0.99) ≈ 0.839 instead of z₀.₉₉ ≈ 2.326, so its
//!    bound is about 4, 15, 31, 143 particles for k = 2, 5, 10, 50 bins (ε = 0.2) instead
//!    of 16, 33, 54, 187. We use the true quantile ([`normal_quantile`]); the filter
//!    therefore keeps more particles for the same `epsilon` and `delta`.
//! 2. PCL's non-OMP `weight` never sets its `changed_` flag, so that tracker never
//!    resamples nor updates its estimate. We port the OMP logic (change detector off):
//!    every frame after the first resamples and updates.
//!
//! Not ported: the change detector and `resample_likelihood_thr` (unused in PCL too).
//!
//! **Our additions, off by default (PCL's tracker as it is).**
//! - *ICP refinement* (`refine_iterations`): after the update, the estimate is refined by
//!   point-to-point ICP of the reference against the cropped input (pairs within
//!   `maximum_distance_m`, [`crate::geom::fit_rigid`] per iteration), and every particle
//!   moves by the correction, so the next resampling starts from the refined pose. The
//!   coherence only counts points within 1 cm, too flat to pin a rotation of a few
//!   degrees; the least-squares fit is not.
//! - *Growing reference* (`grow_reference`): the first view only shows one side; as the
//!   object turns, the faces that come into view join the reference (points of the
//!   detection that lies on the tracked pose, farther than half `maximum_distance_m`
//!   from the reference, moved into its frame; at most [`GROWTH_LIMIT`] times the
//!   first view). Without it a box turned by 45° shows mostly faces the reference lacks,
//!   and the filter loses the rotation.
//!
//! **Output.** One object per target, in the input cloud's frame: the input points within
//! `maximum_distance_m` of the reference at the output pose, track id = the target's index,
//! the reference's box moved by that pose (`obb`), the reference's label, and the features
//! `pose_x, pose_y, pose_z` (m), `pose_roll, pose_pitch, pose_yaw` (rad), `particles`,
//! `fit` (share of reference points matched; with `grow_reference`, of the grown
//! reference, whose far side is out of view). The output pose is the estimate, low-pass
//! filtered by `smoothing` (`s = smoothing · s_old + (1 − smoothing) · estimate`, angle
//! differences wrapped) when that is above 0; the filter itself runs on the raw estimate.
//!
//! Random draws come from the frame's seed (one stream per target, used outside parallel
//! code), so a run is reproducible.

use std::collections::HashSet;
use std::f64::consts::{FRAC_PI_2, PI, TAU};
use std::path::PathBuf;
use std::sync::Arc;

use flow_core::prelude::*;
use flow_core::seed::{frame_seed, rng};
use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::Rng;
use rayon::prelude::*;

use crate::geom::SpatialIndex;

/// Names of the per-target features the node writes.
pub const POSE_FEATURES: [&str; 6] = [
    "pose_x",
    "pose_y",
    "pose_z",
    "pose_roll",
    "pose_pitch",
    "pose_yaw",
];

/// How the reference objects are chosen among the first frame's detections.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Select {
    /// Nearest the optical axis (the cloud frame's +z), the object one points at.
    #[default]
    Central,
    /// Most points first.
    Largest,
    /// In the detector's order.
    First,
    /// Nearest `near_point_m`.
    Nearest,
}

/// Parameters of `track.particle_filter` (defaults: PCL's tracking tutorial).
#[derive(Clone, Debug, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ParticleFilterParams {
    /// Reference clouds (PCD, PLY, XYZ; relative to the graph file), one target each; when
    /// empty, references are taken from the first frame's detections.
    #[serde(default)]
    pub reference_paths: Vec<PathBuf>,
    /// How detections are chosen as references: `central` (default), `largest`, `first`
    /// or `nearest` (to `near_point_m`).
    #[serde(default)]
    pub select: Select,
    /// The point `select: nearest` measures from, metres (input frame).
    #[serde(default)]
    pub near_point_m: [f64; 3],
    /// Number of detections tracked (when no reference file is given).
    #[serde(default = "one_usize")]
    #[schemars(range(min = 1, max = 64))]
    pub targets: usize,
    /// Voxel leaf the reference is downsampled with (PCL's tutorial: 0.002); none keeps
    /// its points as they are.
    #[serde(default)]
    #[schemars(extend("unit" = "m", "exclusiveMinimum" = 0.0))]
    pub reference_voxel_m: Option<f64>,
    /// Largest number of particles (`maximum_particle_number`).
    #[serde(default = "default_max_particles")]
    #[schemars(range(min = 2, max = 1000000))]
    pub max_particles: usize,
    /// Particles a filter starts with (`particle_num`).
    #[serde(default = "default_initial_particles")]
    #[schemars(range(min = 1, max = 1000000))]
    pub initial_particles: usize,
    /// KLD bound on the error of the sampled distribution (`epsilon`).
    #[serde(default = "default_epsilon")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub epsilon: f64,
    /// Confidence of the KLD bound (`delta`), in (0.5, 1).
    #[serde(default = "default_delta")]
    pub delta: f64,
    /// Bin size per state component (x, y, z in m; roll, pitch, yaw in rad).
    #[serde(default = "default_bin_size")]
    pub bin_size: [f64; 6],
    /// Variances of the noise added at each resampling (m², rad²).
    #[serde(default = "default_step_noise")]
    pub step_noise: [f64; 6],
    /// Variances of the noise around the initial pose (m², rad²).
    #[serde(default = "default_initial_noise")]
    pub initial_noise: [f64; 6],
    /// Probability that a resampled particle also moves by the last motion.
    #[serde(default = "default_motion_ratio")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub motion_ratio: f64,
    /// A reference point scores only with an input point nearer than this, metres.
    #[serde(default = "default_maximum_distance")]
    #[schemars(extend("unit" = "m", "exclusiveMinimum" = 0.0))]
    pub maximum_distance_m: f64,
    /// Weight of the distance coherence `1 / (1 + weight · d²)`.
    #[serde(default = "one")]
    #[schemars(range(min = 0.0))]
    pub distance_weight: f64,
    /// Sharpness of the weight normalisation (`alpha`).
    #[serde(default = "default_alpha")]
    #[schemars(range(min = 0.0, max = 700.0))]
    pub alpha: f64,
    /// Multiplies in the normal coherence and drops self-occluded reference points; both
    /// clouds need normals.
    #[serde(default)]
    pub use_normal: bool,
    /// With `use_normal`, clouds without normals (the input, a reference) get them here:
    /// PCA of the `normals_k` nearest points, turned towards the sensor at the cloud's
    /// origin (`describe.normals` with `k`); none requires normals upstream.
    #[serde(default)]
    #[schemars(range(min = 3, max = 100))]
    pub normals_k: Option<usize>,
    /// Weight of the normal coherence `1 / (1 + weight · θ²)`.
    #[serde(default = "one")]
    #[schemars(range(min = 0.0))]
    pub normal_weight: f64,
    /// With `use_normal`, reference points whose normal makes at most this angle with the
    /// camera ray are left out (facing away), radians.
    #[serde(default = "default_occlusion")]
    #[schemars(range(min = 0.0, max = std::f64::consts::PI), extend("unit" = "rad"))]
    pub occlusion_angle_thr_rad: f64,
    /// Resample–weight–update rounds per frame (`iteration_num`).
    #[serde(default = "one_usize")]
    #[schemars(range(min = 1, max = 100))]
    pub iterations: usize,
    /// ICP refinement of each frame's estimate, our addition (0, the default, is PCL's
    /// tracker): up to this many point-to-point ICP iterations of the reference at the
    /// estimate against the input, each reference point paired with its nearest input
    /// point within `maximum_distance_m`; the estimate becomes the refined pose and every
    /// particle moves by the correction.
    #[serde(default)]
    #[schemars(range(min = 0, max = 100))]
    pub refine_iterations: usize,
    /// Grow each reference from detections, our addition (off, the default, keeps the
    /// first view as PCL does): after a frame's estimate, the detection that lies most
    /// on the reference (its share of points within `maximum_distance_m` of the placed
    /// reference at least `grow_min_overlap`) adds its points farther than half that
    /// distance from every reference point, moved into the reference's frame, so faces
    /// that turn into view join the model; at most 4 times the first view's points.
    #[serde(default)]
    pub grow_reference: bool,
    /// With `grow_reference`, the share of a detection's points that must already lie on
    /// the reference for it to add the rest, in (0, 1]. Low enough (0.3) that a first view
    /// that clustering cut off from the rest of its object (a teddy's front, parted from
    /// its body by a depth step) grows into the whole once the two pieces are one
    /// detection; a detection mostly made of something else stays out.
    #[serde(default = "default_grow_overlap")]
    pub grow_min_overlap: f64,
    /// Low-pass factor on the output trajectory, in [0, 1); 0 outputs the raw estimate.
    #[serde(default)]
    #[schemars(range(min = 0.0, max = 0.99))]
    pub smoothing: f64,
}

fn default_grow_overlap() -> f64 {
    0.3
}

/// With `grow_reference`, a reference holds at most this many times its first view's
/// points (the `grow_reference` doc says 4).
pub const GROWTH_LIMIT: usize = 4;

fn one() -> f64 {
    1.0
}
fn one_usize() -> usize {
    1
}
fn default_max_particles() -> usize {
    1000
}
fn default_initial_particles() -> usize {
    600
}
fn default_epsilon() -> f64 {
    0.2
}
fn default_delta() -> f64 {
    0.99
}
fn default_bin_size() -> [f64; 6] {
    [0.1; 6]
}
fn default_step_noise() -> [f64; 6] {
    let t = 0.015 * 0.015;
    [t, t, t, 40.0 * t, 40.0 * t, 40.0 * t]
}
fn default_initial_noise() -> [f64; 6] {
    [1e-5; 6]
}
fn default_motion_ratio() -> f64 {
    0.25
}
fn default_maximum_distance() -> f64 {
    0.01
}
fn default_alpha() -> f64 {
    15.0
}
fn default_occlusion() -> f64 {
    FRAC_PI_2
}

impl Params for ParticleFilterParams {
    fn validate(&self) -> Vec<ParamIssue> {
        let mut v = Vec::new();
        if !(self.epsilon.is_finite() && self.epsilon > 0.0) {
            v.push(ParamIssue::new("epsilon", "must be a positive number"));
        }
        if !(self.delta > 0.5 && self.delta < 1.0) {
            v.push(ParamIssue::new("delta", "must be in (0.5, 1)"));
        }
        if self.bin_size.iter().any(|b| !(b.is_finite() && *b > 0.0)) {
            v.push(ParamIssue::new("bin_size", "every size must be positive"));
        }
        for (name, a) in [
            ("step_noise", self.step_noise),
            ("initial_noise", self.initial_noise),
        ] {
            if a.iter().any(|x| !(x.is_finite() && *x >= 0.0)) {
                v.push(ParamIssue::new(name, "variances must be finite and ≥ 0"));
            }
        }
        if self.initial_particles > self.max_particles {
            v.push(ParamIssue::new(
                "initial_particles",
                "must not exceed max_particles",
            ));
        }
        if self.near_point_m.iter().any(|x| !x.is_finite()) {
            v.push(ParamIssue::new("near_point_m", "must be finite"));
        }
        if !(self.maximum_distance_m.is_finite() && self.maximum_distance_m > 0.0) {
            v.push(ParamIssue::new(
                "maximum_distance_m",
                "must be a positive number of metres",
            ));
        }
        if let Some(l) = self.reference_voxel_m
            && !(l.is_finite() && l > 0.0)
        {
            v.push(ParamIssue::new(
                "reference_voxel_m",
                "must be a positive number of metres",
            ));
        }
        if !(self.grow_min_overlap > 0.0 && self.grow_min_overlap <= 1.0) {
            v.push(ParamIssue::new("grow_min_overlap", "must be in (0, 1]"));
        }
        if !(0.0..1.0).contains(&self.smoothing) {
            v.push(ParamIssue::new("smoothing", "must be in [0, 1)"));
        }
        v
    }
}

/// The `track.particle_filter` plugin.
pub struct ParticleFilter;

impl Plugin for ParticleFilter {
    type Params = ParticleFilterParams;
    fn name(&self) -> &'static str {
        "track.particle_filter"
    }
    fn doc(&self) -> &'static str {
        "KLD-adaptive particle filter (PCL's tracker, true KLD quantile, OMP resampling) \
         over the 6-DoF pose of reference clouds from files or the first detections; \
         nearest-neighbour and optional normal coherence; a tracked object with its pose \
         and box per frame"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        vec![
            PortSpec::new(
                "objects",
                PortType::Objects,
                "detections (references on the first frame) and the cloud they came from",
            ),
            PortSpec::new(
                "cloud",
                PortType::Cloud,
                "the cloud to track in (default: the objects' cloud)",
            )
            .optional(),
        ]
    }
    fn outputs(&self) -> Vec<PortSpec> {
        vec![PortSpec::new(
            "objects",
            PortType::Objects,
            "one object per target: its points, pose features, moved box and track id",
        )]
    }
    fn stateful(&self) -> bool {
        true
    }
    fn build(&self, p: ParticleFilterParams, ctx: &BuildContext) -> Result<BuiltNode, String> {
        let mut files = Vec::new();
        for path in &p.reference_paths {
            let full = ctx.graph_dir.join(path);
            let mut cloud = crate::io::read_cloud(&full)
                .map_err(|e| format!("reference {}: {e}", full.display()))?;
            if p.use_normal {
                with_normals(&mut cloud, p.normals_k);
            }
            let r = Reference::new(&cloud, None, p.reference_voxel_m, p.use_normal)
                .map_err(|e| format!("reference {}: {e}", full.display()))?;
            files.push(r);
        }
        Ok(BuiltNode::Stateful(Box::new(Tracker::new(p, files))))
    }
}

/// A 6-DoF state: `x, y, z` (m), `roll, pitch, yaw` (rad).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct State(pub [f64; 6]);

impl State {
    /// The rotation `Rz(yaw) · Ry(pitch) · Rx(roll)`.
    pub fn rotation(&self) -> Matrix3<f64> {
        *Rotation3::from_euler_angles(self.0[3], self.0[4], self.0[5]).matrix()
    }

    /// The translation.
    pub fn translation(&self) -> Vector3<f64> {
        Vector3::new(self.0[0], self.0[1], self.0[2])
    }

    fn add(&self, o: &State) -> State {
        State(std::array::from_fn(|k| self.0[k] + o.0[k]))
    }

    fn sub(&self, o: &State) -> State {
        State(std::array::from_fn(|k| self.0[k] - o.0[k]))
    }
}

/// One particle: a state and its weight.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Particle {
    /// The pose hypothesis.
    pub state: State,
    /// Normalised weight.
    pub weight: f64,
}

/// The standard normal quantile `Φ⁻¹(p)` for `p` in (0, 1) (Acklam's rational
/// approximation, relative error below 1.2·10⁻⁹); ±∞ at 0 and 1, NaN outside.
pub fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    if p.is_nan() || !(0.0..=1.0).contains(&p) {
        return f64::NAN;
    }
    if p == 0.0 {
        return f64::NEG_INFINITY;
    }
    if p == 1.0 {
        return f64::INFINITY;
    }
    let low = 0.02425;
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < low {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - low {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

/// Fox's KLD bound on the particles needed for `k` occupied bins, error `epsilon` and
/// the normal quantile `z` of the confidence (Wilson–Hilferty approximation of the
/// chi-square quantile); 0 for `k < 2`.
pub fn kld_bound(k: usize, epsilon: f64, z: f64) -> f64 {
    if k < 2 {
        return 0.0;
    }
    let d = (k - 1) as f64;
    let a = 2.0 / (9.0 * d);
    let chi = 1.0 - a + a.sqrt() * z;
    d / (2.0 * epsilon) * chi * chi * chi
}

/// Walker's alias table over normalised weights: O(1) draws with replacement.
#[derive(Clone, Debug)]
pub struct AliasTable {
    prob: Vec<f64>,
    alias: Vec<usize>,
}

impl AliasTable {
    /// The table of `weights` (non-negative; they need not sum to 1). All-zero or
    /// non-finite weights draw uniformly.
    pub fn new(weights: &[f64]) -> AliasTable {
        let n = weights.len();
        let sum: f64 = weights.iter().sum();
        let mut prob: Vec<f64> = if sum > 0.0 && sum.is_finite() {
            weights.iter().map(|w| w * n as f64 / sum).collect()
        } else {
            vec![1.0; n]
        };
        let mut alias: Vec<usize> = (0..n).collect();
        let (mut small, mut large): (Vec<usize>, Vec<usize>) = (0..n).partition(|&i| prob[i] < 1.0);
        while let (Some(s), Some(&l)) = (small.pop(), large.last()) {
            alias[s] = l;
            prob[l] += prob[s] - 1.0;
            if prob[l] < 1.0 {
                large.pop();
                small.push(l);
            }
        }
        // Left-overs are 1 up to rounding.
        for i in large.into_iter().chain(small) {
            prob[i] = 1.0;
        }
        AliasTable { prob, alias }
    }

    /// The index drawn by `u` uniform in [0, 1) (PCL's `sampleWithReplacement`).
    pub fn sample(&self, u: f64) -> usize {
        let n = self.prob.len();
        if n == 0 {
            return 0;
        }
        let x = u * n as f64;
        let k = (x as usize).min(n - 1);
        if x - (k as f64) < self.prob[k] {
            k
        } else {
            self.alias[k]
        }
    }
}

/// PCL's `normalizeWeight` on raw weights (minus the coherence sums): `exp(1 − α · (w −
/// w_min) / (w_max − w_min))` for the non-zero ones (zeros stay 0), divided by the sum;
/// uniform when `w_max = w_min` or the sum is 0.
pub fn normalize_weights(raw: &[f64], alpha: f64) -> Vec<f64> {
    let n = raw.len();
    let uniform = vec![1.0 / n.max(1) as f64; n];
    let nonzero = raw.iter().filter(|w| **w != 0.0 && w.is_finite());
    let (lo, hi) = nonzero.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &w| {
        (lo.min(w), hi.max(w))
    });
    if lo.partial_cmp(&hi) != Some(std::cmp::Ordering::Less) {
        return uniform;
    }
    let w: Vec<f64> = raw
        .iter()
        .map(|&w| {
            if w == 0.0 || !w.is_finite() {
                0.0
            } else {
                (1.0 - alpha * (w - lo) / (hi - lo)).exp()
            }
        })
        .collect();
    let sum: f64 = w.iter().sum();
    if !(sum > 0.0 && sum.is_finite()) {
        return uniform;
    }
    w.into_iter().map(|x| x / sum).collect()
}

/// An angle wrapped into `(−π, π]`.
pub fn wrap_angle(a: f64) -> f64 {
    let w = a - TAU * (a / TAU).round();
    if w <= -PI { w + TAU } else { w }
}

/// A standard normal draw (Box–Muller).
fn gaussian(r: &mut impl Rng) -> f64 {
    let u1: f64 = 1.0 - r.random::<f64>();
    let u2: f64 = r.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (TAU * u2).cos()
}

/// Gives `cloud` normals (PCA of the `k` nearest points, towards the sensor at the
/// cloud's origin) when it has none and `k` is set.
fn with_normals(cloud: &mut PointCloud, k: Option<usize>) {
    if let (None, Some(k)) = (&cloud.normals, k) {
        let r = crate::describe::estimate_normals(
            &cloud.points,
            crate::describe::Neighbourhood::Knn(k),
            crate::describe::Orient::Viewpoint,
            cloud.viewpoint.origin,
        );
        cloud.normals = Some(r.normals);
    }
}

/// A reference cloud centred on its centroid, with its box.
#[derive(Clone, Debug)]
pub struct Reference {
    /// Points relative to the centroid.
    pub points: Vec<[f64; 3]>,
    /// Unit normals per point (with `use_normal`).
    pub normals: Option<Vec<[f64; 3]>>,
    /// The pose the reference was taken at (its centroid, no rotation).
    pub initial: State,
    /// Largest distance of a point from the centroid.
    pub radius: f64,
    /// Box centre relative to the centroid, its rotation and full sides.
    pub obb: Obb,
    /// The reference object's label.
    pub label: Option<Label>,
    /// Points of the first view (before any growth).
    pub first_view: usize,
}

impl Reference {
    /// The reference made of the finite points of `cloud`, downsampled by `voxel`; `obb`
    /// (input frame) is its box when known. Errors on a cloud without finite points, and
    /// with `use_normal` on one without normals.
    pub fn new(
        cloud: &PointCloud,
        obb: Option<Obb>,
        voxel: Option<f64>,
        use_normal: bool,
    ) -> Result<Reference, String> {
        let down;
        let cloud = match voxel {
            Some(leaf) => {
                down = crate::filter::voxel_grid(cloud, leaf, 0, true)?;
                &down
            }
            None => cloud,
        };
        if use_normal && cloud.normals.is_none() {
            return Err("use_normal needs normals on the reference cloud".into());
        }
        let mut points = Vec::new();
        let mut normals = Vec::new();
        for (i, p) in cloud.points.iter().enumerate() {
            if !flow_core::cloud::is_finite(p) {
                continue;
            }
            points.push(crate::geom::to_f64(p));
            if use_normal {
                let n = cloud
                    .normals
                    .as_ref()
                    .and_then(|n| n.get(i))
                    .map_or([0.0; 3], crate::geom::to_f64);
                let v = Vector3::from(n);
                let len = v.norm();
                normals.push(if len > 1e-5 && len.is_finite() {
                    (v / len).into()
                } else {
                    [0.0; 3]
                });
            }
        }
        if points.is_empty() {
            return Err(format!(
                "the reference has no finite points ({} points, all NaN or none)",
                cloud.len()
            ));
        }
        let n = points.len() as f64;
        let c = points
            .iter()
            .fold(Vector3::zeros(), |s, p| s + Vector3::from(*p))
            / n;
        for p in &mut points {
            *p = (Vector3::from(*p) - c).into();
        }
        let radius = points
            .iter()
            .map(|p| Vector3::from(*p).norm())
            .fold(0.0, f64::max);
        let obb = match obb {
            Some(b) => Obb {
                center: (Vector3::from(b.center) - c).into(),
                ..b
            },
            None => {
                let mut lo = [f64::INFINITY; 3];
                let mut hi = [f64::NEG_INFINITY; 3];
                for p in &points {
                    for k in 0..3 {
                        lo[k] = lo[k].min(p[k]);
                        hi[k] = hi[k].max(p[k]);
                    }
                }
                Obb {
                    center: std::array::from_fn(|k| (lo[k] + hi[k]) / 2.0),
                    extent: std::array::from_fn(|k| hi[k] - lo[k]),
                    rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                }
            }
        };
        Ok(Reference {
            first_view: points.len(),
            points,
            normals: use_normal.then_some(normals),
            initial: State([c.x, c.y, c.z, 0.0, 0.0, 0.0]),
            radius,
            obb,
            label: None,
        })
    }

    /// Adds to the reference the points of the detection among `detections` that lies
    /// most on it at pose `s` (see `grow_reference`); the number of points added.
    pub fn grow(
        &mut self,
        s: &State,
        detections: &Objects,
        max_distance: f64,
        min_overlap: f64,
    ) -> usize {
        let limit = self.first_view * GROWTH_LIMIT;
        if self.points.len() >= limit {
            return 0;
        }
        let (rot, t) = (s.rotation(), s.translation());
        let placed: Vec<[f32; 3]> = self
            .points
            .iter()
            .map(|p| {
                let q = rot * Vector3::from(*p) + t;
                [q.x as f32, q.y as f32, q.z as f32]
            })
            .collect();
        let index = SpatialIndex::for_radius(&placed, max_distance);
        let reach = self.radius + max_distance;
        // (share on the reference, detection index)
        let mut best: Option<(f64, usize)> = None;
        for (i, o) in detections.items.iter().enumerate() {
            if (Vector3::from(o.centroid) - t).norm() > reach {
                continue;
            }
            let (mut finite, mut on) = (0usize, 0usize);
            for p in o
                .cloud
                .points
                .iter()
                .filter(|p| flow_core::cloud::is_finite(p))
            {
                finite += 1;
                let q = crate::geom::to_f64(p);
                on += usize::from(index.nearest_within(&q, max_distance).is_some());
            }
            if finite == 0 {
                continue;
            }
            let share = on as f64 / finite as f64;
            if best.is_none_or(|(b, _)| share > b) {
                best = Some((share, i));
            }
        }
        let Some((share, i)) = best else {
            return 0;
        };
        if share < min_overlap {
            return 0;
        }
        let o = &detections.items[i];
        let inverse = rot.transpose();
        let mut added = 0;
        for (k, p) in o.cloud.points.iter().enumerate() {
            if self.points.len() >= limit {
                break;
            }
            if !flow_core::cloud::is_finite(p) {
                continue;
            }
            let q = crate::geom::to_f64(p);
            if index.nearest_within(&q, max_distance / 2.0).is_some() {
                continue;
            }
            let local = inverse * (Vector3::from(q) - t);
            self.radius = self.radius.max(local.norm());
            self.points.push(local.into());
            if let Some(normals) = self.normals.as_mut() {
                let n = o
                    .cloud
                    .normals
                    .as_ref()
                    .and_then(|n| n.get(k))
                    .map(|n| inverse * Vector3::from(crate::geom::to_f64(n)))
                    .filter(|n| n.norm() > 1e-5 && n.iter().all(|x| x.is_finite()))
                    .map_or([0.0; 3], |n| n.normalize().into());
                normals.push(n);
            }
            added += 1;
        }
        added
    }

    /// The reference's box moved by `s`.
    pub fn obb_at(&self, s: &State) -> Obb {
        let r = s.rotation();
        let c = r * Vector3::from(self.obb.center) + s.translation();
        let r0 = Matrix3::from_fn(|i, j| self.obb.rotation[i][j]);
        let rr = r * r0;
        Obb {
            center: c.into(),
            extent: self.obb.extent,
            rotation: std::array::from_fn(|i| std::array::from_fn(|j| rr[(i, j)])),
        }
    }
}

/// The input of one frame, cropped and indexed.
pub struct Scene<'a> {
    /// The whole input cloud.
    pub cloud: &'a PointCloud,
    /// The cropped input, indexed for nearest points within the maximum distance.
    index: SpatialIndex,
    max_distance: f64,
    /// Normals per point of `cloud` (its own, or estimated on the cropped input).
    normals: Option<std::borrow::Cow<'a, [[f32; 3]]>>,
}

impl<'a> Scene<'a> {
    /// The finite points of `cloud` inside the box `[lo, hi]`, indexed for nearest points
    /// closer than `max_distance` (the coherence's `maximum_distance_m`).
    pub fn new(cloud: &'a PointCloud, lo: [f64; 3], hi: [f64; 3], max_distance: f64) -> Scene<'a> {
        Scene::with_normals(cloud, lo, hi, max_distance, None)
    }

    /// [`Scene::new`]; when `cloud` has no normals and `normals_k` is set, normals are
    /// estimated on the cropped points (PCA of the `normals_k` nearest among them,
    /// towards the sensor at the cloud's origin).
    pub fn with_normals(
        cloud: &'a PointCloud,
        lo: [f64; 3],
        hi: [f64; 3],
        max_distance: f64,
        normals_k: Option<usize>,
    ) -> Scene<'a> {
        let subset: Vec<usize> = (0..cloud.len())
            .filter(|&i| {
                let p = cloud.points[i];
                (0..3).all(|k| {
                    let v = f64::from(p[k]);
                    v >= lo[k] && v <= hi[k]
                })
            })
            .collect();
        Scene::of_subset(cloud, subset, max_distance, normals_k)
    }

    fn of_subset(
        cloud: &'a PointCloud,
        subset: Vec<usize>,
        max_distance: f64,
        normals_k: Option<usize>,
    ) -> Scene<'a> {
        use std::borrow::Cow;
        let normals = match (&cloud.normals, normals_k) {
            (Some(n), _) => Some(Cow::Borrowed(n.as_slice())),
            (None, Some(k)) => {
                let pts: Vec<[f32; 3]> = subset.iter().map(|&i| cloud.points[i]).collect();
                let r = crate::describe::estimate_normals(
                    &pts,
                    crate::describe::Neighbourhood::Knn(k),
                    crate::describe::Orient::Viewpoint,
                    cloud.viewpoint.origin,
                );
                let mut all = vec![[f32::NAN; 3]; cloud.len()];
                for (&i, n) in subset.iter().zip(r.normals) {
                    all[i] = n;
                }
                Some(Cow::Owned(all))
            }
            (None, None) => None,
        };
        Scene {
            cloud,
            index: SpatialIndex::for_radius_subset(&cloud.points, &subset, max_distance),
            max_distance,
            normals,
        }
    }
}

/// The coherence settings of the likelihood.
#[derive(Clone, Copy, Debug)]
struct Coherence {
    distance_weight: f64,
    use_normal: bool,
    normal_weight: f64,
    occlusion: f64,
}

impl Coherence {
    fn of(p: &ParticleFilterParams) -> Coherence {
        Coherence {
            distance_weight: p.distance_weight,
            use_normal: p.use_normal,
            normal_weight: p.normal_weight,
            occlusion: p.occlusion_angle_thr_rad,
        }
    }

    /// Minus the coherence sum of the reference at `s` (PCL's raw weight), and the number
    /// of reference points that found an input point; `hits` collects those input points.
    fn score(
        &self,
        r: &Reference,
        s: &State,
        scene: &Scene,
        mut hits: Option<&mut Vec<usize>>,
    ) -> (f64, usize) {
        let rot = s.rotation();
        let t = s.translation();
        let scene_normals = scene.normals.as_deref();
        let mut sum = 0.0;
        let mut matched = 0;
        for (i, p) in r.points.iter().enumerate() {
            let q = rot * Vector3::from(*p) + t;
            let mut n_ref = None;
            if self.use_normal {
                let n = r.normals.as_ref().and_then(|n| n.get(i)).copied();
                let n = rot * Vector3::from(n.unwrap_or([0.0; 3]));
                // PCL keeps a point whose normal makes more than the threshold with the
                // ray from the camera (it faces the camera).
                if n.norm() > 0.0 && q.norm() > 0.0 && q.angle(&n) <= self.occlusion {
                    continue;
                }
                n_ref = Some(n);
            }
            let Some(nb) = scene
                .index
                .nearest_within(&[q.x, q.y, q.z], scene.max_distance)
            else {
                continue;
            };
            let d2 = nb.distance * nb.distance;
            let mut c = 1.0 / (1.0 + self.distance_weight * d2);
            if let Some(n) = n_ref {
                let m = scene_normals
                    .and_then(|ns| ns.get(nb.index))
                    .map_or(Vector3::zeros(), |m| Vector3::from(crate::geom::to_f64(m)));
                c *= if n.norm() <= 1e-5 || m.norm() <= 1e-5 {
                    0.0
                } else {
                    let th = n.angle(&m);
                    if th.is_nan() {
                        0.0
                    } else {
                        1.0 / (1.0 + self.normal_weight * th * th)
                    }
                };
            }
            sum += c;
            matched += 1;
            if let Some(h) = hits.as_deref_mut() {
                h.push(nb.index);
            }
        }
        (-sum, matched)
    }
}

/// One target's filter.
#[derive(Clone, Debug)]
pub struct Filter {
    /// The reference tracked.
    pub reference: Reference,
    /// The particles.
    pub particles: Vec<Particle>,
    /// The weighted mean state after the last update.
    pub estimate: State,
    /// The change of the estimate in the last update.
    pub motion: State,
    /// The output pose after the low-pass filter.
    pub output: Option<State>,
    /// Whether the last weighting ran (PCL's `changed_`, set by the OMP `weight`).
    changed: bool,
}

impl Filter {
    /// A filter at the reference's pose with `initial_particles` particles around it.
    pub fn new(reference: Reference, p: &ParticleFilterParams, r: &mut impl Rng) -> Filter {
        let n = p.initial_particles.max(1);
        let start = reference.initial;
        let particles = (0..n)
            .map(|_| Particle {
                state: State(std::array::from_fn(|k| {
                    start.0[k] + p.initial_noise[k].sqrt() * gaussian(r)
                })),
                weight: 1.0 / n as f64,
            })
            .collect();
        Filter {
            reference,
            particles,
            estimate: start,
            motion: State::default(),
            output: None,
            changed: false,
        }
    }

    /// The box `[lo, hi]` that the input is cropped to: the particles' positions grown by
    /// the reference radius and `margin`.
    pub fn crop_box(&self, margin: f64) -> ([f64; 3], [f64; 3]) {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        let grow = self.reference.radius + margin;
        for q in &self.particles {
            for k in 0..3 {
                lo[k] = lo[k].min(q.state.0[k] - grow);
                hi[k] = hi[k].max(q.state.0[k] + grow);
            }
        }
        (lo, hi)
    }

    /// KLD-adaptive resampling (see the module doc).
    pub fn resample(&mut self, p: &ParticleFilterParams, r: &mut impl Rng) {
        let weights: Vec<f64> = self.particles.iter().map(|q| q.weight).collect();
        let table = AliasTable::new(&weights);
        let z = normal_quantile(p.delta);
        let std: [f64; 6] = std::array::from_fn(|k| p.step_noise[k].sqrt());
        let mut bins: HashSet<[i64; 6]> = HashSet::new();
        let mut out = Vec::with_capacity(p.max_particles);
        loop {
            let j = table.sample(r.random::<f64>());
            let mut x = self.particles[j].state;
            for (v, sd) in x.0.iter_mut().zip(std) {
                *v += sd * gaussian(r);
            }
            if r.random::<f64>() < p.motion_ratio {
                x = x.add(&self.motion);
            }
            out.push(Particle {
                state: x,
                weight: 0.0,
            });
            // `as` truncates toward zero (and saturates), as C++'s int cast.
            bins.insert(std::array::from_fn(|k| (x.0[k] / p.bin_size[k]) as i64));
            let (n, k) = (out.len(), bins.len());
            if !(n < p.max_particles && (k < 2 || (n as f64) < kld_bound(k, p.epsilon, z))) {
                break;
            }
        }
        let w = 1.0 / out.len() as f64;
        for q in &mut out {
            q.weight = w;
        }
        self.particles = out;
    }

    /// Weights every particle against `scene` (in parallel) and normalises.
    fn weight(&mut self, scene: &Scene, coherence: Coherence, alpha: f64) {
        let reference = &self.reference;
        let raw: Vec<f64> = self
            .particles
            .par_iter()
            .map(|q| coherence.score(reference, &q.state, scene, None).0)
            .collect();
        for (q, w) in self
            .particles
            .iter_mut()
            .zip(normalize_weights(&raw, alpha))
        {
            q.weight = w;
        }
        self.changed = true;
    }

    /// The weighted mean state becomes the estimate; `motion` its change.
    fn update(&mut self) {
        let mut mean = [0.0; 6];
        for q in &self.particles {
            for (m, v) in mean.iter_mut().zip(q.state.0) {
                *m += v * q.weight;
            }
        }
        let mean = State(mean);
        self.motion = mean.sub(&self.estimate);
        self.estimate = mean;
    }

    /// The pose `start` refined by up to `iterations` point-to-point ICP iterations of the
    /// reference against `scene` (pairs within its maximum distance); it stops early once
    /// a correction is below 1 µm and 1 µrad, or when too few pairs determine one. Angles
    /// stay within π of `start`'s, so the state does not jump by a turn.
    pub fn refine(&self, start: State, scene: &Scene, iterations: usize) -> State {
        let mut s = start;
        let mut pairs = Vec::with_capacity(self.reference.points.len());
        for _ in 0..iterations {
            let (rot, t) = (s.rotation(), s.translation());
            pairs.clear();
            for p in &self.reference.points {
                let q = rot * Vector3::from(*p) + t;
                let q = [q.x, q.y, q.z];
                if let Some(nb) = scene.index.nearest_within(&q, scene.max_distance) {
                    pairs.push((q, crate::geom::to_f64(&scene.cloud.points[nb.index])));
                }
            }
            let Some((dr, dt)) = crate::geom::fit_rigid(&pairs) else {
                break;
            };
            let r = Rotation3::from_matrix(&(dr * rot));
            let t = dr * t + dt;
            let (roll, pitch, yaw) = r.euler_angles();
            let next = State([
                t.x,
                t.y,
                t.z,
                s.0[3] + wrap_angle(roll - s.0[3]),
                s.0[4] + wrap_angle(pitch - s.0[4]),
                s.0[5] + wrap_angle(yaw - s.0[5]),
            ]);
            let turn = Rotation3::from_matrix(&dr).angle();
            s = next;
            if turn < 1e-6 && dt.norm() < 1e-6 {
                break;
            }
        }
        s
    }

    /// One frame: `iterations` rounds of resample (when weighted before), weight, update;
    /// the ICP refinement of the estimate with `refine_iterations`; then the low-pass
    /// output.
    pub fn step(&mut self, scene: &Scene, p: &ParticleFilterParams, r: &mut impl Rng) -> State {
        let coherence = Coherence::of(p);
        for _ in 0..p.iterations.max(1) {
            if self.changed {
                self.resample(p, r);
            }
            self.weight(scene, coherence, p.alpha);
            if self.changed {
                self.update();
            }
        }
        if p.refine_iterations > 0 && self.changed {
            let refined = self.refine(self.estimate, scene, p.refine_iterations);
            let shift = refined.sub(&self.estimate);
            for q in &mut self.particles {
                q.state = q.state.add(&shift);
            }
            self.motion = self.motion.add(&shift);
            self.estimate = refined;
        }
        let out = match self.output {
            Some(prev) if p.smoothing > 0.0 => {
                let d = self.estimate.sub(&prev);
                State(std::array::from_fn(|k| {
                    let dk = if k < 3 { d.0[k] } else { wrap_angle(d.0[k]) };
                    prev.0[k] + (1.0 - p.smoothing) * dk
                }))
            }
            _ => self.estimate,
        };
        self.output = Some(out);
        out
    }
}

/// The node's state across the frames of a sequence.
pub struct Tracker {
    p: ParticleFilterParams,
    files: Vec<Reference>,
    filters: Vec<Filter>,
}

impl Tracker {
    /// A tracker with these reference files (none: references from detections).
    pub fn new(p: ParticleFilterParams, files: Vec<Reference>) -> Tracker {
        Tracker {
            p,
            files,
            filters: Vec::new(),
        }
    }

    /// The references of a sequence's first frame with detections.
    fn references(&self, objects: &Objects) -> Vec<Reference> {
        if !self.files.is_empty() {
            return self.files.clone();
        }
        let mut order: Vec<(f64, usize)> = objects
            .items
            .iter()
            .enumerate()
            .map(|(i, o)| {
                let c = Vector3::from(o.centroid);
                let key = match self.p.select {
                    Select::Central => c.xy().norm().atan2(c.z),
                    Select::Largest => -(o.cloud.valid_count() as f64),
                    Select::First => i as f64,
                    Select::Nearest => (c - Vector3::from(self.p.near_point_m)).norm(),
                };
                (if key.is_nan() { f64::INFINITY } else { key }, i)
            })
            .collect();
        order.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let mut out = Vec::new();
        for (_, i) in order {
            if out.len() == self.p.targets {
                break;
            }
            let o = &objects.items[i];
            let own;
            let cloud: &PointCloud = if self.p.use_normal && o.cloud.normals.is_none() {
                let mut c = (*o.cloud).clone();
                with_normals(&mut c, self.p.normals_k);
                own = c;
                &own
            } else {
                &o.cloud
            };
            // An object without finite points (or normals, when needed) is no reference.
            if let Ok(mut r) =
                Reference::new(cloud, o.obb, self.p.reference_voxel_m, self.p.use_normal)
            {
                r.label = o.label.clone();
                out.push(r);
            }
        }
        out
    }

    /// Tracks one frame; `seed` is the frame's seed.
    pub fn step(
        &mut self,
        objects: &Objects,
        cloud: &Arc<PointCloud>,
        seed: u64,
    ) -> NodeResult<Objects> {
        if self.p.use_normal && cloud.normals.is_none() && self.p.normals_k.is_none() {
            return Err(NodeError::new(
                "use_normal needs normals on the input cloud (add describe.normals upstream, \
                 or set normals_k)",
            ));
        }
        if self.filters.is_empty() {
            let refs = self.references(objects);
            self.filters = refs
                .into_iter()
                .enumerate()
                .map(|(i, r)| Filter::new(r, &self.p, &mut rng(frame_seed(seed, "initial", i))))
                .collect();
        }
        let mut out = Objects {
            cloud: Arc::clone(cloud),
            items: Vec::with_capacity(self.filters.len()),
        };
        if self.filters.is_empty() {
            return Ok(out);
        }
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for f in &self.filters {
            let (a, b) = f.crop_box(self.p.maximum_distance_m);
            for k in 0..3 {
                lo[k] = lo[k].min(a[k]);
                hi[k] = hi[k].max(b[k]);
            }
        }
        let scene = Scene::with_normals(cloud, lo, hi, self.p.maximum_distance_m, {
            if self.p.use_normal {
                self.p.normals_k
            } else {
                None
            }
        });
        let coherence = Coherence::of(&self.p);
        for (i, f) in self.filters.iter_mut().enumerate() {
            let mut r = rng(frame_seed(seed, "resample", i));
            let s = f.step(&scene, &self.p, &mut r);
            if self.p.grow_reference {
                // The filter's own estimate, not the low-pass output.
                let estimate = f.estimate;
                f.reference.grow(
                    &estimate,
                    objects,
                    self.p.maximum_distance_m,
                    self.p.grow_min_overlap,
                );
            }
            let mut hits = Vec::new();
            let (_, matched) = coherence.score(&f.reference, &s, &scene, Some(&mut hits));
            hits.sort_unstable();
            hits.dedup();
            let mut o = Object::from_indices(cloud, hits);
            let obb = f.reference.obb_at(&s);
            if o.cloud.valid_count() == 0 {
                o.centroid = obb.center;
            }
            o.obb = Some(obb);
            o.track = Some(i as i64);
            o.label = f.reference.label.clone();
            for (name, v) in POSE_FEATURES.iter().zip(s.0) {
                o.features.insert((*name).to_string(), v);
            }
            o.features
                .insert("particles".into(), f.particles.len() as f64);
            let fit = matched as f64 / f.reference.points.len().max(1) as f64;
            o.features.insert("fit".into(), fit);
            out.items.push(o);
        }
        Ok(out)
    }
}

impl StatefulNode for Tracker {
    fn process(&mut self, ctx: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let objects = inputs.objects("objects")?;
        let cloud = match inputs.get("cloud") {
            Some(_) => inputs.cloud("cloud")?,
            None => &objects.cloud,
        };
        let out = self.step(objects, cloud, ctx.seed)?;
        let particles: f64 = self.filters.iter().map(|f| f.particles.len() as f64).sum();
        let fit = out
            .items
            .iter()
            .map(|o| o.features.get("fit").copied().unwrap_or(0.0))
            .sum::<f64>()
            / out.items.len().max(1) as f64;
        Ok(Outputs::new()
            .note("targets", self.filters.len() as f64)
            .note("particles", particles)
            .note("fit", fit)
            .with("objects", out))
    }

    fn reset(&mut self) {
        self.filters.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flow_core::testkit::TestNode;
    use serde_json::json;

    fn params(v: serde_json::Value) -> ParticleFilterParams {
        serde_json::from_value(v).unwrap()
    }

    /// Φ(x) by Abramowitz–Stegun 7.1.26 (error below 1.5·10⁻⁷): what PCL's
    /// `normalQuantile` really computes.
    fn normal_cdf(x: f64) -> f64 {
        let t = 1.0 / (1.0 + 0.327_591_1 * x.abs() / 2f64.sqrt());
        let poly = t
            * (0.254_829_592
                + t * (-0.284_496_736
                    + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
        let erf = 1.0 - poly * (-(x * x) / 2.0).exp();
        0.5 * (1.0 + erf.copysign(x))
    }

    #[test]
    fn true_quantile_and_kld_bounds() {
        let z = normal_quantile(0.99);
        assert!((z - 2.326_347_874).abs() < 1e-8, "{z}");
        assert!((normal_quantile(0.5)).abs() < 1e-12);
        assert!((normal_quantile(0.975) - 1.959_963_985).abs() < 1e-8);
        assert!((normal_quantile(0.001) + 3.090_232_306).abs() < 1e-7);
        assert!(normal_quantile(1.5).is_nan());
        // (k − 1)/(2ε) · (1 − 2/(9(k−1)) + sqrt(2/(9(k−1))) z)³, by hand at ε = 0.2.
        for (k, want) in [(2, 16.462), (5, 33.26), (10, 54.23), (50, 187.33)] {
            let b = kld_bound(k, 0.2, z);
            assert!((b - want).abs() < 0.01 * want, "k = {k}: {b}");
        }
        assert_eq!(kld_bound(1, 0.2, z), 0.0);
        // PCL's `normalQuantile` is the CDF: z = Φ(0.99) ≈ 0.839 gives the spec's bounds.
        let pcl = normal_cdf(0.99);
        assert!((pcl - 0.838_913).abs() < 1e-5, "{pcl}");
        for (k, want) in [
            (2, 4.0),
            (5, 15.0),
            (10, 31.0),
            (50, 143.0),
            (100, 276.0),
            (200, 539.0),
        ] {
            let b = kld_bound(k, 0.2, pcl);
            assert!((b - want).abs() < 0.6, "k = {k}: {b}");
        }
    }

    #[test]
    fn alias_table_draws_in_proportion() {
        let w = [0.1, 0.0, 0.6, 0.3];
        let t = AliasTable::new(&w);
        let n = 100_000;
        let mut counts = [0usize; 4];
        for i in 0..n {
            // A uniform grid of u: exact proportions up to the grid step.
            counts[t.sample((i as f64 + 0.5) / n as f64)] += 1;
        }
        for (c, w) in counts.iter().zip(w) {
            assert!((*c as f64 / n as f64 - w).abs() < 1e-3, "{counts:?}");
        }
        let u = AliasTable::new(&[0.0, 0.0]);
        assert_eq!((u.sample(0.2), u.sample(0.7)), (0, 1));
        assert_eq!(AliasTable::new(&[]).sample(0.5), 0);
    }

    #[test]
    fn weights_normalise_as_pcl() {
        // Raw weights are minus the coherence sums: −10 is the best.
        let w = normalize_weights(&[-10.0, -5.0, 0.0, -7.5], 15.0);
        let e = |x: f64| (1.0 - 15.0 * x).exp();
        let raw = [e(0.0), e(1.0), 0.0, e(0.5)];
        let sum: f64 = raw.iter().sum();
        for (a, b) in w.iter().zip(raw) {
            assert!((a - b / sum).abs() < 1e-12, "{w:?}");
        }
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert_eq!(normalize_weights(&[-3.0, -3.0], 15.0), vec![0.5, 0.5]);
        assert_eq!(
            normalize_weights(&[0.0, 0.0, 0.0, 0.0], 15.0),
            vec![0.25; 4]
        );
    }

    #[test]
    fn angles_wrap() {
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(0.1 + TAU) - 0.1).abs() < 1e-12);
        assert!((wrap_angle(-0.1 - 2.0 * TAU) + 0.1).abs() < 1e-12);
        // Smoothing across ±π goes the short way.
        let mut f = Filter::new(
            Reference::new(
                &PointCloud::from_points(vec![[0.0, 0.0, 1.0]]),
                None,
                None,
                false,
            )
            .unwrap(),
            &params(json!({"initial_particles": 1, "smoothing": 0.5})),
            &mut rng(1),
        );
        f.output = Some(State([0.0, 0.0, 0.0, 0.0, 0.0, 3.1]));
        f.estimate = State([0.0, 0.0, 0.0, 0.0, 0.0, -3.1]);
        let d = f.estimate.sub(&f.output.unwrap());
        assert!((wrap_angle(d.0[5]) - (TAU - 6.2)).abs() < 1e-12);
    }

    /// An L-shaped bracket of points (no symmetry), about 8 cm.
    fn bracket() -> Vec<[f32; 3]> {
        let mut v = Vec::new();
        for i in 0..20 {
            for j in 0..10 {
                let (a, b) = (i as f32 * 0.004, j as f32 * 0.004);
                v.push([a, b, 0.0]);
                v.push([0.0, b, a]);
                if i < 10 {
                    v.push([a, 0.0, b + 0.01]);
                }
            }
        }
        v
    }

    /// The bracket's three faces sampled at 1,200 random points (a lattice would give
    /// ICP false minima one lattice step away).
    fn sampled_bracket() -> Vec<[f32; 3]> {
        let mut r = rng(5);
        (0..1200)
            .map(|i| {
                let (a, b) = (r.random::<f32>(), r.random::<f32>());
                match i % 3 {
                    0 => [0.08 * a, 0.04 * b, 0.0],
                    1 => [0.0, 0.04 * b, 0.08 * a],
                    _ => [0.04 * a, 0.0, 0.04 * b + 0.01],
                }
            })
            .collect()
    }

    fn moved(points: &[[f32; 3]], s: &State) -> Vec<[f32; 3]> {
        let r = s.rotation();
        points
            .iter()
            .map(|p| {
                let q = r * Vector3::from(crate::geom::to_f64(p)) + s.translation();
                [q.x as f32, q.y as f32, q.z as f32]
            })
            .collect()
    }

    /// A bracket 0.5 m in front of the camera, moving and turning a little each frame.
    fn sequence(frames: usize) -> (Vec<Value>, Vec<State>) {
        sequence_of(&bracket(), frames)
    }

    /// `base` 0.5 m in front of the camera, moving and turning a little each frame.
    fn sequence_of(base: &[[f32; 3]], frames: usize) -> (Vec<Value>, Vec<State>) {
        let mut values = Vec::new();
        let mut poses = Vec::new();
        for k in 0..frames {
            let t = k as f64;
            let s = State([0.003 * t, -0.002 * t, 0.5, 0.01 * t, 0.0, 0.02 * t]);
            let cloud = Arc::new(PointCloud::from_points(moved(base, &s)));
            let mut o = Object::from_indices(&cloud, (0..cloud.len()).collect());
            o.label = None;
            values.push(Value::Objects(Arc::new(Objects {
                cloud,
                items: vec![o],
            })));
            poses.push(s);
        }
        (values, poses)
    }

    fn run(threads: usize, frames: &[Value]) -> Vec<[f64; 6]> {
        run_with(threads, frames, json!({}))
    }

    /// The tracked pose per frame with `params`, on `threads` threads.
    fn run_with(threads: usize, frames: &[Value], params: serde_json::Value) -> Vec<[f64; 6]> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut node = TestNode::build(&ParticleFilter, "pf", params).unwrap();
            frames
                .iter()
                .enumerate()
                .map(|(k, v)| {
                    let out = node.run_frame(k, None, &[("objects", v)]).unwrap();
                    let Some(Value::Objects(o)) = out.get("objects") else {
                        panic!("no objects")
                    };
                    assert_eq!(o.items.len(), 1);
                    assert_eq!(o.items[0].track, Some(0));
                    std::array::from_fn(|i| o.items[0].features[POSE_FEATURES[i]])
                })
                .collect()
        })
    }

    /// The largest position (m) and angle (rad) errors of `est` against the bracket's true
    /// poses from frame `skip` on.
    fn worst_errors(
        base: &[[f32; 3]],
        est: &[[f64; 6]],
        truth: &[State],
        skip: usize,
    ) -> (f64, f64) {
        // The reference is centred on frame 0's centroid: compare the centroid's motion.
        let c0 = {
            let pts = base;
            let n = pts.len() as f64;
            pts.iter().fold(Vector3::zeros(), |s, p| {
                s + Vector3::from(crate::geom::to_f64(p))
            }) / n
        };
        let t0 = &truth[0];
        let (mut dist, mut turn) = (0.0f64, 0.0f64);
        for (est, t) in est.iter().zip(truth).skip(skip) {
            // The true pose of the reference point (frame-0 centroid) at this frame.
            let rel = t.rotation() * t0.rotation().transpose();
            let c_true = rel * (t0.rotation() * c0) + t.translation();
            let c_est = Vector3::new(est[0], est[1], est[2]);
            dist = dist.max((c_est - c_true).norm());
            let e = State(*est).rotation() * rel.transpose();
            turn = turn.max(Rotation3::from_matrix_unchecked(e).angle());
        }
        (dist, turn)
    }

    #[test]
    fn tracks_a_moving_bracket_identically_on_one_and_two_threads() {
        let (frames, truth) = sequence(12);
        let one = run(1, &frames);
        let two = run(2, &frames);
        assert_eq!(one, two, "1 and 2 threads differ");
        let (dist, turn) = worst_errors(&bracket(), &one, &truth, 3);
        assert!(dist < 0.006, "position error {dist}");
        assert!(turn < 0.1, "angle error {turn}");
    }

    /// The ICP refinement and the growing reference follow the bracket far more tightly
    /// than the filter alone, and stay independent of the thread count.
    #[test]
    fn icp_refinement_and_reference_growth_track_the_bracket_tightly() {
        let base = sampled_bracket();
        let (frames, truth) = sequence_of(&base, 12);
        let params = json!({"refine_iterations": 10, "grow_reference": true});
        let one = run_with(1, &frames, params.clone());
        let two = run_with(2, &frames, params);
        assert_eq!(one, two, "1 and 2 threads differ");
        let (dist, turn) = worst_errors(&base, &one, &truth, 1);
        let (plain_dist, plain_turn) = worst_errors(&base, &run(1, &frames), &truth, 1);
        println!("refined {dist} m {turn} rad; filter alone {plain_dist} m {plain_turn} rad");
        assert!(dist < 5e-4, "position error {dist}");
        assert!(turn < 0.01, "angle error {turn}");
    }

    /// `Filter::refine` brings a pose a few millimetres and degrees off back onto the
    /// points, exactly up to the solver's tolerance.
    #[test]
    fn icp_refinement_recovers_a_small_offset() {
        let base = sampled_bracket();
        let reference =
            Reference::new(&PointCloud::from_points(base.clone()), None, None, false).unwrap();
        let truth = State([0.004, -0.003, 0.002, 0.04, -0.03, 0.05]).add(&reference.initial);
        let cloud = PointCloud::from_points(moved(
            &reference
                .points
                .iter()
                .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
                .collect::<Vec<_>>(),
            &truth,
        ));
        let scene = Scene::new(&cloud, [-1.0; 3], [1.0; 3], 0.01);
        let p = params(json!({}));
        let filter = Filter::new(reference.clone(), &p, &mut rng(1));
        let got = filter.refine(reference.initial, &scene, 50);
        for k in 0..6 {
            assert!((got.0[k] - truth.0[k]).abs() < 1e-5, "{got:?} vs {truth:?}");
        }
        // No iterations: the start comes back.
        assert_eq!(
            filter.refine(reference.initial, &scene, 0),
            reference.initial
        );
    }

    /// A reference grows by the face that comes into view, in its own frame, and not from
    /// a detection that lies mostly elsewhere.
    #[test]
    fn reference_growth_adds_new_faces_only_from_a_matching_detection() {
        let full = bracket();
        // The first view lacks the third face (`y = 0`).
        let first: Vec<[f32; 3]> = full.iter().copied().filter(|p| p[1] != 0.0).collect();
        let mut reference =
            Reference::new(&PointCloud::from_points(first.clone()), None, None, false).unwrap();
        let c = reference.initial;
        let pose = State([0.1, 0.0, 0.5, 0.2, -0.1, 0.3]);
        let at = |pts: &[[f32; 3]]| {
            let centred: Vec<[f32; 3]> = pts
                .iter()
                .map(|p| std::array::from_fn(|k| p[k] - c.0[k] as f32))
                .collect();
            moved(&centred, &pose)
        };
        let objects = |pts: Vec<[f32; 3]>| {
            let cloud = Arc::new(PointCloud::from_points(pts));
            let o = Object::from_indices(&cloud, (0..cloud.len()).collect());
            Objects {
                cloud,
                items: vec![o],
            }
        };
        // A detection mostly off the reference: the bracket beside a larger block, at
        // least 1.3 cm behind every bracket point (in the reference's frame).
        let mut mixed = at(&full);
        let mut r = rng(9);
        let block: Vec<[f32; 3]> = (0..2000)
            .map(|_| {
                let u: [f32; 3] = std::array::from_fn(|_| r.random::<f32>());
                [0.04 * u[0] - 0.02, 0.04 * u[1] - 0.02, -0.04 - 0.02 * u[2]]
            })
            .collect();
        mixed.extend(moved(&block, &pose));
        let overlap = default_grow_overlap();
        assert_eq!(reference.grow(&pose, &objects(mixed), 0.01, overlap), 0);
        let added = reference.grow(&pose, &objects(at(&full)), 0.01, overlap);
        let third = full.len() - first.len();
        // The third face's edge rows lie within 5 mm of the other faces: all but those.
        assert!(added > third / 2 && added <= third, "{added} of {third}");
        for p in &reference.points[first.len()..] {
            let q = [p[0] + c.0[0], p[1] + c.0[1], p[2] + c.0[2]];
            assert!(q[1].abs() < 1e-5, "{q:?} is not on the y = 0 face");
        }
        assert_eq!(reference.first_view, first.len());
    }

    /// `use_normal` with normals estimated by the node (`normals_k`) tracks the bracket.
    #[test]
    fn normal_coherence_with_estimated_normals_tracks_the_bracket() {
        let (frames, truth) = sequence(8);
        let mut node = TestNode::build(
            &ParticleFilter,
            "pf",
            json!({"use_normal": true, "normals_k": 8}),
        )
        .unwrap();
        let mut last = [0.0; 6];
        for (k, v) in frames.iter().enumerate() {
            let out = node.run_frame(k, None, &[("objects", v)]).unwrap();
            let Some(Value::Objects(o)) = out.get("objects") else {
                panic!("no objects")
            };
            assert!(
                o.items[0].features["fit"] > 0.2,
                "{:?}",
                o.items[0].features
            );
            last = std::array::from_fn(|i| o.items[0].features[POSE_FEATURES[i]]);
        }
        // The frame-0 centroid moved with the bracket: where the estimate should be.
        let pts = bracket();
        let c0 = pts.iter().fold(Vector3::zeros(), |s, p| {
            s + Vector3::from(crate::geom::to_f64(p))
        }) / pts.len() as f64;
        let (t0, t) = (&truth[0], &truth[7]);
        let rel = t.rotation() * t0.rotation().transpose();
        let c_true = rel * (t0.rotation() * c0) + t.translation();
        let c_est = Vector3::new(last[0], last[1], last[2]);
        assert!((c_est - c_true).norm() < 0.006, "{last:?} vs {c_true}");
        // The rotation is not followed: after 7 frames the error is about the turn itself
        // (0.136 rad of 0.156 with kiddo's neighbours, 0.167 with the grid's, which break
        // the lattice's many distance ties by index; without normals it stays below 0.1).
        // Normal coherence is documented as not helping (docs/performance.md); this bounds
        // the drift so that it cannot run away unnoticed.
        let e = State(last).rotation() * rel.transpose();
        let angle = Rotation3::from_matrix_unchecked(e).angle();
        let turned = Rotation3::from_matrix_unchecked(rel).angle();
        assert!(angle < 1.25 * turned, "angle error {angle} of {turned}");
    }

    #[test]
    fn clear_errors_and_parameter_checks() {
        let nan = PointCloud::from_points(vec![[f32::NAN; 3]; 4]);
        let e = Reference::new(&nan, None, None, false).unwrap_err();
        assert!(e.contains("no finite points"), "{e}");
        let e = Reference::new(&PointCloud::from_points(vec![]), None, None, false).unwrap_err();
        assert!(e.contains("no finite points"), "{e}");
        let e =
            Reference::new(&PointCloud::from_points(vec![[0.0; 3]]), None, None, true).unwrap_err();
        assert!(e.contains("normals"), "{e}");
        for bad in [
            json!({"delta": 0.3}),
            json!({"epsilon": 0.0}),
            json!({"bin_size": [0.1, 0.1, 0.0, 0.1, 0.1, 0.1]}),
            json!({"initial_particles": 2000}),
            json!({"smoothing": 1.0}),
            json!({"step_noise": [-1.0, 0, 0, 0, 0, 0]}),
            json!({"particles": 10}),
        ] {
            assert!(
                TestNode::build(&ParticleFilter, "pf", bad.clone()).is_err(),
                "{bad}"
            );
        }
        let missing = TestNode::build(
            &ParticleFilter,
            "pf",
            json!({"reference_paths": ["/nonexistent/ref.pcd"]}),
        );
        assert!(missing.is_err());
        // No detections: nothing tracked, no error; an all-NaN input: no panic.
        let mut node = TestNode::build(&ParticleFilter, "pf", json!({})).unwrap();
        let empty = Value::Objects(Arc::new(Objects::default()));
        let out = node.run(&[("objects", &empty)]).unwrap();
        let Some(Value::Objects(o)) = out.get("objects") else {
            panic!()
        };
        assert!(o.items.is_empty());
        let (frames, _) = sequence(1);
        node.run_frame(1, None, &[("objects", &frames[0])]).unwrap();
        let nan_cloud = Value::Cloud(Arc::new(nan));
        let out = node
            .run_frame(2, None, &[("objects", &frames[0]), ("cloud", &nan_cloud)])
            .unwrap();
        let Some(Value::Objects(o)) = out.get("objects") else {
            panic!()
        };
        assert_eq!(o.items.len(), 1);
        assert_eq!(o.items[0].features["fit"], 0.0);
        let mut normals =
            TestNode::build(&ParticleFilter, "pf", json!({"use_normal": true})).unwrap();
        let e = normals.run(&[("objects", &frames[0])]).unwrap_err();
        assert!(e.message.contains("normals"), "{}", e.message);
    }

    #[test]
    fn kld_resampling_keeps_few_particles_when_concentrated() {
        let p = params(json!({}));
        let r = Reference::new(&PointCloud::from_points(bracket()), None, None, false).unwrap();
        let mut f = Filter::new(r, &p, &mut rng(3));
        // With the default noise a handful of bins suffice: the bound, not the maximum.
        f.resample(&p, &mut rng(4));
        let n = f.particles.len();
        assert!((2..=p.max_particles).contains(&n), "{n}");
        let k = f
            .particles
            .iter()
            .map(|q| std::array::from_fn::<i64, 6, _>(|i| (q.state.0[i] / 0.1) as i64))
            .collect::<HashSet<_>>()
            .len();
        assert!(
            n >= kld_bound(k, 0.2, normal_quantile(0.99)).floor() as usize || n == 1000,
            "{n} particles for {k} bins"
        );
        // Identical particles and no noise: one bin, so the loop runs to the maximum.
        let still = params(json!({
            "step_noise": [0, 0, 0, 0, 0, 0],
            "initial_noise": [0, 0, 0, 0, 0, 0],
            "motion_ratio": 0
        }));
        let r = Reference::new(&PointCloud::from_points(bracket()), None, None, false).unwrap();
        let mut f = Filter::new(r, &still, &mut rng(3));
        f.resample(&still, &mut rng(5));
        assert_eq!(
            f.particles.len(),
            still.max_particles,
            "one bin: runs to the maximum"
        );
    }
}
