//! `sim.tabletop`: a time-of-flight camera 0.3–0.8 m from a table with 3–6 household
//! objects (box, cup with handle, can, ball, a teddy-like blob), with ground truth.
//!
//! World frame: z up, the table top at z = 0. Each sequence is one scene seen by one
//! camera; with `motion` other than `none`, object 0 moves smoothly (sinusoids starting
//! from rest) along or about the chosen axis, or along all six at once (`free`), and its
//! true pose per frame is its truth box (`obb.center`, `obb.rotation`, camera frame) with
//! a stable track id. The other objects rest on the table and do not move. Rotations
//! are about world axes through the object's centre; the moving object is lifted just
//! enough never to sink into the table. The camera and noise model are those of
//! `sim.binpick` (see `tof`), with its own image size and field of view, and flying
//! pixels get the same truth rule ([`tof::flying_owner`]).

use std::f32::consts::{FRAC_PI_2, FRAC_PI_4, PI, TAU};

use flow_core::prelude::*;
use flow_core::seed::{frame_seed, rng};
use parry3d::math::{Mat3, Pose, Rot3, Vec3};
use parry3d::query::Ray;
use rand::Rng;

use super::body::{self, Body, Part, Posed};
use super::tof::{self, Camera, Hit, Intrinsics, SensorModel};

/// Class names of `sim.tabletop`, in class-index order.
pub const CLASSES: [&str; 5] = ["box", "cup", "can", "ball", "teddy"];

/// Peak translation of the moving object along x or y, metres.
pub const MOTION_SHIFT_M: f32 = 0.06;
/// Peak lift of the moving object along z, metres.
pub const MOTION_LIFT_M: f32 = 0.08;
/// Peak rotation about roll or pitch, radians.
pub const MOTION_TILT: f32 = 0.6;
/// Peak rotation about yaw, radians.
pub const MOTION_TURN: f32 = FRAC_PI_4;
/// Period of the motion along one axis, seconds.
pub const MOTION_PERIOD_S: f32 = 6.0;

/// How object 0 moves over a sequence.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Motion {
    /// Nothing moves.
    None,
    /// Back and forth along x.
    X,
    /// Back and forth along y.
    Y,
    /// Lifted up and down.
    Z,
    /// Tilted about x.
    Roll,
    /// Tilted about y.
    Pitch,
    /// Turned about z.
    Yaw,
    /// All six at once, each with its own period (6-DoF).
    Free,
}

/// Parameters of `sim.tabletop`.
#[derive(Clone, Debug, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TabletopParams {
    /// Number of frames in all; they form sequences of `sequence_length` frames.
    #[serde(default = "default_frames")]
    #[schemars(range(min = 1, max = 100000))]
    pub frames: usize,
    /// Frames per sequence (one scene and camera each).
    #[serde(default = "default_sequence_length")]
    #[schemars(range(min = 1, max = 100000))]
    pub sequence_length: usize,
    /// How object 0 moves within a sequence.
    #[serde(default = "default_motion")]
    pub motion: Motion,
    /// The class of object 0 (the one that moves), one of [`CLASSES`]; none draws it at
    /// random like the others.
    #[serde(default)]
    pub moving_class: Option<String>,
    /// Frame rate, Hz.
    #[serde(default = "default_rate")]
    #[schemars(range(min = 1.0, max = 1000.0))]
    pub rate_hz: f64,
    /// Image width, pixels.
    #[serde(default = "default_width")]
    #[schemars(range(min = 8, max = 2048))]
    pub width: usize,
    /// Image height, pixels.
    #[serde(default = "default_height")]
    #[schemars(range(min = 8, max = 2048))]
    pub height: usize,
    /// Horizontal field of view, degrees.
    #[serde(default = "default_hfov")]
    #[schemars(range(min = 10.0, max = 120.0))]
    pub hfov_deg: f64,
    /// Vertical field of view, degrees.
    #[serde(default = "default_vfov")]
    #[schemars(range(min = 10.0, max = 120.0))]
    pub vfov_deg: f64,
    /// Range of the camera's distance to the scene centre `[min, max]`, metres.
    #[serde(default = "default_distance")]
    pub distance_m: [f64; 2],
    /// Largest valid depth, metres.
    #[serde(default = "default_max_depth")]
    #[schemars(range(min = 0.2, max = 10.0))]
    pub max_depth_m: f64,
    /// Pixels seen at a larger incidence angle than this return NaN, degrees; `null`
    /// keeps every angle.
    #[serde(default = "default_grazing")]
    #[schemars(range(min = 1.0, max = 90.0))]
    pub grazing_limit_deg: Option<f64>,
    /// Applies the sensor noise model (range noise, flying pixels, dropouts).
    #[serde(default = "default_noise")]
    pub noise: bool,
    /// Overrides the seed derived from the graph seed.
    #[serde(default)]
    pub seed: Option<u64>,
}

fn default_frames() -> usize {
    30
}
fn default_sequence_length() -> usize {
    30
}
fn default_motion() -> Motion {
    Motion::None
}
fn default_rate() -> f64 {
    30.0
}
fn default_width() -> usize {
    tof::WIDTH
}
fn default_height() -> usize {
    tof::HEIGHT
}
fn default_hfov() -> f64 {
    62.0
}
fn default_vfov() -> f64 {
    45.0
}
fn default_distance() -> [f64; 2] {
    [0.4, 0.7]
}
fn default_max_depth() -> f64 {
    1.5
}
fn default_grazing() -> Option<f64> {
    Some(80.0)
}
fn default_noise() -> bool {
    true
}

impl Default for TabletopParams {
    fn default() -> Self {
        TabletopParams {
            frames: default_frames(),
            sequence_length: default_sequence_length(),
            motion: default_motion(),
            moving_class: None,
            rate_hz: default_rate(),
            width: default_width(),
            height: default_height(),
            hfov_deg: default_hfov(),
            vfov_deg: default_vfov(),
            distance_m: default_distance(),
            max_depth_m: default_max_depth(),
            grazing_limit_deg: default_grazing(),
            noise: default_noise(),
            seed: None,
        }
    }
}

fn distance_issue(d: [f64; 2]) -> Option<String> {
    let ok = d[0].is_finite() && d[1].is_finite() && 0.1 <= d[0] && d[0] <= d[1] && d[1] <= 5.0;
    (!ok).then(|| {
        format!(
            "needs 0.1 <= min <= max <= 5 metres, got [{}, {}]",
            d[0], d[1]
        )
    })
}

/// The class index of `name` in [`CLASSES`].
fn class_index(name: &str) -> Option<usize> {
    CLASSES.iter().position(|c| *c == name)
}

impl Params for TabletopParams {
    fn validate(&self) -> Vec<ParamIssue> {
        let mut v: Vec<ParamIssue> = distance_issue(self.distance_m)
            .map(|m| ParamIssue::new("distance_m", m))
            .into_iter()
            .collect();
        if let Some(c) = &self.moving_class
            && class_index(c).is_none()
        {
            v.push(ParamIssue::new(
                "moving_class",
                format!("unknown class {c:?}; one of {CLASSES:?}"),
            ));
        }
        v
    }
}

/// Samples an object of class `class` (index into [`CLASSES`]), its base on z = 0 in
/// the building frame (the body re-frames it on its box).
pub fn object(class: usize, rng: &mut impl Rng) -> Body {
    let parts = match class {
        0 => {
            let half = Vec3::new(
                rng.random_range(0.03f32..0.10),
                rng.random_range(0.02f32..0.06),
                rng.random_range(0.015f32..0.075),
            );
            vec![Part::cuboid(Vec3::ZERO, half)]
        }
        1 => {
            let r = rng.random_range(0.035f32..0.045);
            let h = rng.random_range(0.08f32..0.11);
            let (wall, base) = (0.004, 0.006);
            let profile = [
                (0.0, 0.0),
                (r, 0.0),
                (r, h),
                (r - wall, h),
                (r - wall, base),
                (0.0, base),
            ];
            let rh = 0.3 * h;
            let zc = 0.55 * h;
            let mut path = vec![Vec3::new(r - wall, 0.0, zc - rh)];
            for i in 0..=10 {
                let a = -FRAC_PI_2 + PI * i as f32 / 10.0;
                path.push(Vec3::new(r + rh * 0.8 * a.cos(), 0.0, zc + rh * a.sin()));
            }
            path.push(Vec3::new(r - wall, 0.0, zc + rh));
            let cup =
                body::lathe(&profile, 32).unwrap_or_else(|| Part::cylinder_z(0.0, 0.0, 0.0, h, r));
            let mut parts = vec![cup];
            parts.extend(body::tube(&path, 0.006, 10));
            parts
        }
        2 => {
            let r = rng.random_range(0.03f32..0.045);
            let h = rng.random_range(0.07f32..0.16);
            vec![Part::cylinder_z(0.0, 0.0, 0.0, h, r)]
        }
        3 => vec![Part::ball(Vec3::ZERO, rng.random_range(0.03f32..0.065))],
        _ => {
            let s = rng.random_range(0.8f32..1.3);
            let head_z = 0.09 * s + 0.028 * s;
            let mut parts = vec![
                Part::ball(Vec3::new(0.0, 0.0, 0.045 * s), 0.045 * s),
                Part::ball(Vec3::new(0.0, 0.0, head_z), 0.032 * s),
                Part::ball(Vec3::new(0.03 * s, 0.0, head_z - 0.005 * s), 0.012 * s),
            ];
            for sy in [-1.0f32, 1.0] {
                parts.push(Part::ball(
                    Vec3::new(0.0, sy * 0.024 * s, head_z + 0.027 * s),
                    0.011 * s,
                ));
                parts.push(Part::ball(
                    Vec3::new(0.01 * s, sy * 0.045 * s, 0.055 * s),
                    0.017 * s,
                ));
                parts.push(Part::ball(
                    Vec3::new(0.035 * s, sy * 0.025 * s, 0.02 * s),
                    0.02 * s,
                ));
            }
            parts
        }
    };
    Body::new(class as i32, parts, 0.5)
}

/// One object of a scene at rest.
#[derive(Clone)]
pub struct Item {
    /// Its shape and class.
    pub body: Body,
    /// World pose at rest on the table.
    pub rest: Pose,
}

/// One sequence's scene: the table, the objects and the camera.
#[derive(Clone)]
pub struct TableScene {
    /// The table top and the floor.
    pub statics: Vec<Posed>,
    /// The objects; their index is their instance and track id. Object 0 may move.
    pub items: Vec<Item>,
    /// The camera.
    pub camera: Camera,
    /// Per axis (x, y, z, roll, pitch, yaw): amplitude and period (seconds).
    pub motion: [(f32, f32); 6],
}

impl TableScene {
    /// World pose of item `i` at time `t` seconds.
    pub fn pose(&self, i: usize, t: f32) -> Pose {
        let Some(item) = self.items.get(i) else {
            return Pose::IDENTITY;
        };
        if i != 0 || self.motion.iter().all(|m| m.0 == 0.0) {
            return item.rest;
        }
        let s = |k: usize| {
            let (a, period) = self.motion[k];
            a * (TAU * t / period).sin()
        };
        let (lift_a, lift_p) = self.motion[2];
        let lift = lift_a * (1.0 - (TAU * t / lift_p).cos()) / 2.0;
        let turn =
            Rot3::from_rotation_z(s(5)) * Rot3::from_rotation_y(s(4)) * Rot3::from_rotation_x(s(3));
        let mut pose = Pose::from_parts(
            item.rest.translation + Vec3::new(s(0), s(1), lift),
            turn * item.rest.rotation,
        );
        let low = item.body.at(pose).lowest();
        if low < 0.0 {
            pose.translation.z -= low;
        }
        pose
    }

    /// The camera's world pose.
    pub fn camera_pose(&self) -> Pose {
        Pose::from_parts(
            self.camera.origin,
            Rot3::from_mat3(&self.camera.rotation).normalize(),
        )
    }
}

/// A camera at `origin` looking at `target`, image x to the right and y down.
fn look_at(origin: Vec3, target: Vec3) -> Camera {
    let z = (target - origin).normalize_or(Vec3::NEG_Z);
    let up = Vec3::Z;
    let y = -(up - up.dot(z) * z).normalize_or(Vec3::Y);
    let x = y.cross(z);
    Camera {
        rotation: Mat3::from_cols(x, y, z),
        origin,
    }
}

/// Generates the scene of one sequence.
pub fn scene(params: &TabletopParams, rng: &mut impl Rng) -> TableScene {
    let (tx, ty) = (
        rng.random_range(0.45f32..0.8),
        rng.random_range(0.3f32..0.5),
    );
    let slab = |lo: Vec3, hi: Vec3| Body::new(-1, vec![Part::span(lo, hi)], 0.5);
    let statics = vec![
        slab(Vec3::new(-tx, -ty, -0.03), Vec3::new(tx, ty, 0.0))
            .at(Pose::from_translation(Vec3::new(0.0, 0.0, -0.015))),
        slab(Vec3::new(-4.0, -4.0, -0.8), Vec3::new(4.0, 4.0, -0.75))
            .at(Pose::from_translation(Vec3::new(0.0, 0.0, -0.775))),
    ];
    let count = rng.random_range(3..=6usize);
    let mut items: Vec<Item> = Vec::new();
    let mut circles: Vec<(f32, f32, f32)> = Vec::new();
    let forced = params.moving_class.as_deref().and_then(class_index);
    let mut tries = 0;
    while items.len() < count && tries < 400 {
        tries += 1;
        let first = items.is_empty();
        let drawn = rng.random_range(0..CLASSES.len());
        let b = object(forced.filter(|_| first).unwrap_or(drawn), rng);
        let mut r = (b.extent.x.hypot(b.extent.y)) / 2.0;
        if first && params.motion != Motion::None {
            // Room to move and turn: the whole box's half diagonal plus the shift.
            r = b.extent.length() / 2.0 + MOTION_SHIFT_M;
        }
        let (x, y) = if first {
            (0.0, 0.0)
        } else {
            // A ring around object 0, so the scene stays compact and in view.
            let a = rng.random_range(0.0..TAU);
            let d = circles[0].2 + r + rng.random_range(0.011f32..0.15);
            (d * a.cos(), d * a.sin())
        };
        let clear = circles
            .iter()
            .all(|&(cx, cy, cr)| (cx - x).hypot(cy - y) > cr + r + 0.01);
        if !clear || x.abs() + r > tx || y.abs() + r > ty {
            continue;
        }
        circles.push((x, y, r));
        let yaw = rng.random_range(0.0..TAU);
        let rest = Pose::from_parts(
            Vec3::new(x, y, b.extent.z / 2.0),
            Rot3::from_rotation_z(yaw),
        );
        items.push(Item { body: b, rest });
    }
    let d = rng.random_range(params.distance_m[0]..=params.distance_m[1]) as f32;
    let elev = rng.random_range(40.0f32..75.0).to_radians();
    let azim = rng.random_range(0.0..TAU);
    let target = Vec3::new(
        rng.random_range(-0.03f32..0.03),
        rng.random_range(-0.03f32..0.03),
        0.03,
    );
    let origin =
        target + d * Vec3::new(elev.cos() * azim.cos(), elev.cos() * azim.sin(), elev.sin());
    let camera = look_at(origin, target);
    let amp = [
        MOTION_SHIFT_M,
        MOTION_SHIFT_M,
        MOTION_LIFT_M,
        MOTION_TILT,
        MOTION_TILT,
        MOTION_TURN,
    ];
    let mut motion = [(0.0f32, MOTION_PERIOD_S); 6];
    let axis = match params.motion {
        Motion::None | Motion::Free => None,
        Motion::X => Some(0),
        Motion::Y => Some(1),
        Motion::Z => Some(2),
        Motion::Roll => Some(3),
        Motion::Pitch => Some(4),
        Motion::Yaw => Some(5),
    };
    if let Some(k) = axis {
        motion[k].0 = amp[k];
    }
    if params.motion == Motion::Free {
        for (m, a) in motion.iter_mut().zip(amp) {
            *m = (a, rng.random_range(5.0f32..8.0));
        }
    }
    TableScene {
        statics,
        items,
        camera,
        motion,
    }
}

/// Casts every pixel of a camera with intrinsics `k`; pixels that hit nothing get
/// depth `far`. Row-major, `v * width + u`.
pub fn cast(
    k: &Intrinsics,
    camera: &Camera,
    statics: &[Posed],
    objects: &[Posed],
    far: f32,
) -> Vec<Hit> {
    let mut out = Vec::with_capacity(k.width * k.height);
    for v in 0..k.height {
        for u in 0..k.width {
            let dir = camera.rotation * k.ray(u, v);
            let unit = dir.normalize();
            let ray = Ray::new(camera.origin, dir);
            let mut best = Hit {
                depth: far,
                instance: -1,
                cos_incidence: 1.0,
            };
            let all = statics
                .iter()
                .map(|s| (s, -1))
                .chain(objects.iter().enumerate().map(|(i, o)| (o, i as i32)));
            for (b, instance) in all {
                if let Some((t, n)) = b.cast(&ray, best.depth) {
                    best = Hit {
                        depth: t,
                        instance,
                        cos_incidence: n.dot(unit).abs(),
                    };
                }
            }
            out.push(best);
        }
    }
    out
}

/// The opened simulator: its frames and the scene of every sequence.
pub struct TabletopSim {
    params: TabletopParams,
    base_seed: u64,
    infos: Vec<FrameInfo>,
    scenes: Vec<TableScene>,
    intrinsics: Intrinsics,
}

impl TabletopSim {
    /// Plans the frames and generates the scenes; `seed` is the node's seed.
    pub fn new(params: TabletopParams, seed: u64) -> Result<TabletopSim, String> {
        if let Some(m) = distance_issue(params.distance_m) {
            return Err(format!("distance_m: {m}"));
        }
        if let Some(c) = &params.moving_class
            && class_index(c).is_none()
        {
            return Err(format!("moving_class: unknown class {c:?}"));
        }
        let base_seed = params.seed.unwrap_or(seed);
        let len = params.sequence_length.max(1);
        let infos = (0..params.frames)
            .map(|i| FrameInfo {
                name: format!("frame_{:04}", i % len),
                sequence: format!("seq_{:03}", i / len),
                path: None,
            })
            .collect();
        let scenes = (0..params.frames.div_ceil(len))
            .map(|s| {
                scene(
                    &params,
                    &mut rng(frame_seed(base_seed, "sim.tabletop.scene", s)),
                )
            })
            .collect();
        let intrinsics = Intrinsics::from_fov(
            params.width,
            params.height,
            params.hfov_deg as f32,
            params.vfov_deg as f32,
        );
        Ok(TabletopSim {
            params,
            base_seed,
            infos,
            scenes,
            intrinsics,
        })
    }

    /// The scene of sequence `s`.
    pub fn scene(&self, s: usize) -> Option<&TableScene> {
        self.scenes.get(s)
    }

    /// The sequence of frame `index` and its time in it, seconds.
    pub fn time(&self, index: usize) -> (usize, f32) {
        let len = self.params.sequence_length.max(1);
        (
            index / len,
            ((index % len) as f64 / self.params.rate_hz) as f32,
        )
    }

    /// The intrinsics of the camera.
    pub fn intrinsics(&self) -> Intrinsics {
        self.intrinsics
    }

    /// Renders frame `index`: the organized cloud (camera frame) and its truth.
    ///
    /// Instances: the object a pixel's ray hits, -1 for table, floor and invalid
    /// pixels; a flying pixel by [`tof::flying_owner`] (the object it lies on, if nearer
    /// than the table and floor).
    pub fn render(&self, index: usize) -> Result<SourceFrame, String> {
        self.render_with(index, true)
    }

    /// [`TabletopSim::render`]; `range_noise: false` leaves out the range noise but
    /// keeps flying pixels and dropouts (when `noise` is on), so a test can judge the
    /// truth exactly.
    pub fn render_with(&self, index: usize, range_noise: bool) -> Result<SourceFrame, String> {
        let (s, t) = self.time(index);
        let scene = self
            .scenes
            .get(s)
            .ok_or_else(|| format!("frame {index} out of range ({} frames)", self.params.frames))?;
        let poses: Vec<Pose> = (0..scene.items.len()).map(|i| scene.pose(i, t)).collect();
        let posed: Vec<Posed> = scene
            .items
            .iter()
            .zip(&poses)
            .map(|(it, p)| it.body.at(*p))
            .collect();
        let k = &self.intrinsics;
        let far = self.params.max_depth_m as f32 + 1.0;
        let hits = cast(k, &scene.camera, &scene.statics, &posed, far);
        let model = SensorModel {
            max_depth: self.params.max_depth_m as f32,
            grazing_limit_deg: self.params.grazing_limit_deg.map(|g| g as f32),
            range_noise,
        };
        let mut noise_rng = rng(frame_seed(self.base_seed, "sim.tabletop.noise", index));
        let mut image = tof::expose_with(
            &hits,
            k,
            &model,
            self.params.noise.then_some(&mut noise_rng),
        );
        image.label_flying(k, &scene.camera, |w| {
            let statics = scene
                .statics
                .iter()
                .map(|s| s.surface_distance(w))
                .fold(f32::MAX, f32::min);
            tof::flying_owner(statics, posed.len(), |i, reach| {
                posed.get(i)?.surface_distance_within(w, reach)
            })
        });
        let class: Vec<i32> = image
            .instance
            .iter()
            .map(|&i| {
                usize::try_from(i)
                    .ok()
                    .and_then(|i| scene.items.get(i))
                    .map_or(-1, |it| it.body.class)
            })
            .collect();
        let cam = scene.camera_pose();
        let objects = scene
            .items
            .iter()
            .zip(&poses)
            .enumerate()
            .map(|(i, (it, p))| TruthObject {
                id: i as i64,
                label: CLASSES[it.body.class as usize].to_string(),
                obb: Some(body::obb_in(&cam, &it.body, p)),
                track: Some(i as i64),
            })
            .collect();
        let mut cloud = PointCloud::from_points(image.points);
        cloud.width = k.width;
        cloud.height = k.height;
        // Points are in the camera frame, so the sensor sits at the origin of the cloud
        // (PCL's convention, which normal orientation and prisms rely on); the camera's
        // pose on the table is in the truth boxes, which are given in the camera frame.
        cloud.viewpoint = Default::default();
        Ok(SourceFrame {
            cloud,
            truth: Some(Truth {
                instance: Some(image.instance),
                class: Some(class),
                objects,
            }),
        })
    }
}

/// The `sim.tabletop` source.
pub struct Tabletop;

impl Source for Tabletop {
    type Params = TabletopParams;
    fn name(&self) -> &'static str {
        "sim.tabletop"
    }
    fn doc(&self) -> &'static str {
        "simulated ToF camera over a table with household objects (box, cup, can, ball, teddy), optionally one moving, with true poses"
    }
    fn open(
        &self,
        params: TabletopParams,
        ctx: &BuildContext,
    ) -> Result<Box<dyn FrameSource>, String> {
        Ok(Box::new(TabletopSim::new(params, ctx.seed)?))
    }
}

impl FrameSource for TabletopSim {
    fn frames(&self) -> &[FrameInfo] {
        &self.infos
    }
    fn load(&self, index: usize, _seed: u64) -> Result<SourceFrame, String> {
        if index >= self.infos.len() {
            return Err(format!(
                "frame {index} out of range ({} frames)",
                self.infos.len()
            ));
        }
        self.render(index)
    }
    fn classes(&self) -> Vec<String> {
        CLASSES.iter().map(|c| c.to_string()).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params(frames: usize, motion: Motion, noise: bool) -> TabletopParams {
        TabletopParams {
            frames,
            sequence_length: frames,
            motion,
            noise,
            ..TabletopParams::default()
        }
    }

    fn sim(p: TabletopParams, seed: u64) -> TabletopSim {
        TabletopSim::new(p, seed).expect("valid parameters")
    }

    fn bits(f: &SourceFrame) -> Vec<u32> {
        f.cloud
            .points
            .iter()
            .flat_map(|q| q.map(f32::to_bits))
            .collect()
    }

    #[test]
    fn same_seed_same_frames() {
        let a = sim(params(3, Motion::Free, true), 7)
            .render(2)
            .expect("frame");
        let b = sim(params(3, Motion::Free, true), 7)
            .render(2)
            .expect("frame");
        assert_eq!(bits(&a), bits(&b));
        assert_eq!(a.truth, b.truth);
        let c = sim(params(3, Motion::Free, true), 8)
            .render(2)
            .expect("frame");
        assert_ne!(bits(&a), bits(&c));
    }

    #[test]
    fn moving_class_sets_object_0s_class() {
        for (k, class) in CLASSES.iter().enumerate() {
            let p = TabletopParams {
                moving_class: Some((*class).to_string()),
                ..params(8, Motion::Yaw, false)
            };
            for seed in 0..3 {
                let s = sim(
                    TabletopParams {
                        sequence_length: 2,
                        ..p.clone()
                    },
                    seed,
                );
                for q in 0..4 {
                    let scene = s.scene(q).expect("scene");
                    assert!(scene.items.len() >= 3);
                    assert_eq!(scene.items[0].body.class, k as i32, "{class}");
                }
            }
        }
        let bad = TabletopParams {
            moving_class: Some("mug".into()),
            ..params(1, Motion::None, false)
        };
        assert_eq!(bad.validate().len(), 1);
        assert!(TabletopSim::new(bad, 0).is_err());
    }

    #[test]
    fn cloud_is_organized_and_foreground_lies_on_the_objects() {
        let mut worst = 0.0f32;
        for seed in 0..4 {
            let s = sim(params(1, Motion::None, false), seed);
            let f = s.render(0).expect("frame");
            assert_eq!((f.cloud.width, f.cloud.height), (224, 171));
            let scene = s.scene(0).expect("scene");
            let cam = scene.camera_pose();
            let truth = f.truth.expect("truth");
            let inst = truth.instance.expect("instance");
            let class = truth.class.expect("class");
            assert_eq!(truth.objects.len(), scene.items.len());
            let mut fg = 0;
            for (k, q) in f.cloud.points.iter().enumerate() {
                if !q[2].is_finite() {
                    assert!(q.iter().all(|v| v.is_nan()));
                    assert_eq!(inst[k], -1);
                    continue;
                }
                let Ok(i) = usize::try_from(inst[k]) else {
                    continue;
                };
                fg += 1;
                let item = &scene.items[i];
                assert_eq!(class[k], item.body.class);
                assert_eq!(truth.objects[i].label, CLASSES[item.body.class as usize]);
                let w = cam * Vec3::from(*q);
                worst = worst.max(item.body.at(scene.pose(i, 0.0)).surface_distance(w));
            }
            assert!(fg > 300, "only {fg} object pixels");
        }
        assert!(worst < 0.001, "object pixel {worst} m off its surface");
    }

    #[test]
    fn objects_rest_on_the_table_apart() {
        for seed in 0..30 {
            let s = sim(params(1, Motion::X, false), seed);
            let scene = s.scene(0).expect("scene");
            assert!(
                (3..=6).contains(&scene.items.len()),
                "{} objects",
                scene.items.len()
            );
            for (i, it) in scene.items.iter().enumerate() {
                let low = it.body.at(it.rest).lowest();
                assert!(low.abs() < 1e-4, "object {i} at {low}");
                for other in &scene.items[i + 1..] {
                    let d = (it.rest.translation - other.rest.translation)
                        .truncate()
                        .length();
                    let r = |b: &Body| b.extent.x.hypot(b.extent.y) / 2.0;
                    assert!(d > r(&it.body) + r(&other.body), "objects overlap");
                }
            }
            let d = (scene.camera.origin - Vec3::new(0.0, 0.0, 0.03)).length();
            assert!((0.3..=0.8).contains(&d), "camera at {d} m");
        }
    }

    #[test]
    fn noise_and_grazing_limit_invalidate_pixels() {
        let count = |p: TabletopParams| {
            let f = sim(p, 2).render(0).expect("frame");
            f.cloud.points.iter().filter(|q| q[2].is_nan()).count()
        };
        let none = TabletopParams {
            grazing_limit_deg: None,
            ..params(1, Motion::None, false)
        };
        let base = count(none.clone());
        let grazing = count(TabletopParams {
            grazing_limit_deg: Some(60.0),
            ..none.clone()
        });
        let noisy = count(TabletopParams {
            noise: true,
            ..none
        });
        assert!(grazing > base, "{grazing} vs {base}");
        assert!(noisy > base, "{noisy} vs {base}");
        let vga = sim(
            TabletopParams {
                width: 640,
                height: 480,
                hfov_deg: 58.0,
                vfov_deg: 45.0,
                ..params(1, Motion::None, true)
            },
            2,
        )
        .render(0)
        .expect("frame");
        assert_eq!(vga.cloud.len(), 640 * 480);
    }

    /// Roll, pitch, yaw (about world x, y, z; R = Rz Ry Rx) of a rotation.
    fn rpy(r: Rot3) -> Vec3 {
        let (z, y, x) = r.to_euler(glam_euler());
        Vec3::new(x, y, z)
    }

    fn glam_euler() -> parry3d::glamx::EulerRot {
        parry3d::glamx::EulerRot::ZYX
    }

    #[test]
    fn the_moving_object_follows_its_axis_smoothly_with_true_poses() {
        let rate = default_rate() as f32;
        for motion in [
            Motion::X,
            Motion::Y,
            Motion::Z,
            Motion::Roll,
            Motion::Pitch,
            Motion::Yaw,
            Motion::Free,
        ] {
            let n = 120;
            let s = sim(params(n, motion, false), 3);
            let scene = s.scene(0).expect("scene");
            let rest = scene.items[0].rest;
            assert_eq!(scene.pose(0, 0.0), rest, "{motion:?} starts at rest");
            let mut lo = Vec3::splat(f32::MAX);
            let mut hi = Vec3::splat(f32::MIN);
            let mut rlo = Vec3::splat(f32::MAX);
            let mut rhi = Vec3::splat(f32::MIN);
            let mut prev = rest;
            for k in 0..n {
                let p = scene.pose(0, k as f32 / rate);
                let d = p.translation - rest.translation;
                let a = rpy(p.rotation * rest.rotation.inverse());
                lo = lo.min(d);
                hi = hi.max(d);
                rlo = rlo.min(a);
                rhi = rhi.max(a);
                let low = scene.items[0].body.at(p).lowest();
                assert!(low > -1e-4, "{motion:?} sinks to {low}");
                // Smooth: at most 15 cm/s and 1.5 rad/s.
                let v = (p.translation - prev.translation).length() * rate;
                let w = p.rotation.angle_between(prev.rotation) * rate;
                assert!(v < 0.15 && w < 1.5, "{motion:?}: {v} m/s, {w} rad/s");
                prev = p;
                for i in 1..scene.items.len() {
                    assert_eq!(scene.pose(i, k as f32 / rate), scene.items[i].rest);
                }
            }
            let span = hi - lo;
            let turn = rhi - rlo;
            let moved = |k: usize| {
                if k < 3 {
                    span[k] > 0.01
                } else {
                    turn[k - 3] > 0.1
                }
            };
            for k in 0..6 {
                let want = match motion {
                    Motion::X => k == 0,
                    Motion::Y => k == 1,
                    Motion::Z => k == 2,
                    Motion::Roll => k == 3,
                    Motion::Pitch => k == 4,
                    Motion::Yaw => k == 5,
                    _ => true,
                };
                // Tilting may lift the object (z), which is allowed.
                if want || !(k == 2 && matches!(motion, Motion::Roll | Motion::Pitch)) {
                    assert_eq!(
                        moved(k),
                        want,
                        "{motion:?}: axis {k} span {span} turn {turn}"
                    );
                }
            }
            // The truth box is the pose, in the camera frame.
            let k = 37;
            let f = s.render(k).expect("frame");
            let o = &f.truth.expect("truth").objects[0];
            assert_eq!(o.track, Some(0));
            let obb = o.obb.expect("box");
            let cam = scene.camera_pose();
            let p = scene.pose(0, k as f32 / rate);
            let c = cam * Vec3::from(obb.center.map(|v| v as f32));
            assert!((c - p.translation).length() < 1e-4);
            let r =
                Mat3::from_cols_array_2d(&obb.rotation.map(|r| r.map(|v| v as f32))).transpose();
            let world = Mat3::from_quat(cam.rotation) * r;
            let diff = world - Mat3::from_quat(p.rotation);
            assert!(diff.abs().to_cols_array().iter().all(|v| *v < 1e-4));
        }
    }
}
