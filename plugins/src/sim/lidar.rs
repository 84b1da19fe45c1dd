//! `sim.lidar`: a spinning multi-beam lidar on a car driving down a street, with
//! ground truth per point and per object, track ids and the sensor pose per frame.
//!
//! World frame: z up, the ground at z = 0, the road along x (four 3.5 m lanes, traffic
//! on the right), parking strips, bike lanes and sidewalks on both sides, buildings
//! beyond. The ego car drives along x in the right inner lane; the sensor frame is
//! x forward, y left, z up, at the mount height above the ground. Cars, pedestrians and
//! cyclists move with constant speed and turn rate; cones stand still. Rays stop at the
//! first surface (real occlusion). Every frame of a sequence shows the same actors, so
//! their track ids are stable; the cloud's viewpoint is the sensor's world pose.
//!
//! Sensor model: range noise `N(0, range_noise_m)` along the ray; intensity is the
//! surface reflectance (per class) times the cosine of the incidence angle, with 5 %
//! multiplicative noise; returns weaker than 0.005 are lost (dark or grazing surfaces);
//! nothing beyond `max_range_m`.

use std::f32::consts::{PI, TAU};

use flow_core::prelude::*;
use flow_core::seed::{frame_seed, rng};
use parry3d::math::{Pose, Rot3, Vec3};
use parry3d::query::Ray;
use rand::Rng;

use super::body::{self, Body, Part, Posed, normal};

/// Class names of `sim.lidar`, in class-index order.
pub const CLASSES: [&str; 4] = ["car", "pedestrian", "cyclist", "cone"];

/// Lateral centre of the ego car's lane, metres.
const EGO_LANE_Y: f32 = -1.75;
/// Reflectance of the road.
const GROUND_REFLECTANCE: f32 = 0.18;
/// Returns weaker than this are lost.
const MIN_INTENSITY: f32 = 0.005;

/// Parameters of `sim.lidar`.
#[derive(Clone, Debug, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LidarParams {
    /// Number of frames in all; they form sequences of `sequence_length` frames.
    #[serde(default = "default_frames")]
    #[schemars(range(min = 1, max = 100000))]
    pub frames: usize,
    /// Frames per sequence (one street and one set of actors each).
    #[serde(default = "default_sequence_length")]
    #[schemars(range(min = 1, max = 100000))]
    pub sequence_length: usize,
    /// Number of laser beams (rows).
    #[serde(default = "default_beams")]
    #[schemars(range(min = 1, max = 256))]
    pub beams: usize,
    /// Elevation of the top beam, degrees.
    #[serde(default = "default_fov_up")]
    #[schemars(range(min = -90.0, max = 90.0))]
    pub fov_up_deg: f64,
    /// Elevation of the bottom beam, degrees.
    #[serde(default = "default_fov_down")]
    #[schemars(range(min = -90.0, max = 90.0))]
    pub fov_down_deg: f64,
    /// Horizontal angle between two firings (columns), degrees.
    #[serde(default = "default_azimuth_step")]
    #[schemars(range(min = 0.01, max = 10.0))]
    pub azimuth_step_deg: f64,
    /// Height of the sensor above the ground, metres.
    #[serde(default = "default_mount_height")]
    #[schemars(range(min = 0.2, max = 10.0))]
    pub mount_height_m: f64,
    /// Largest range that returns, metres.
    #[serde(default = "default_max_range")]
    #[schemars(range(min = 1.0, max = 500.0))]
    pub max_range_m: f64,
    /// Standard deviation of the range noise, metres.
    #[serde(default = "default_range_noise")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub range_noise_m: f64,
    /// Frame rate (sweeps per second), Hz.
    #[serde(default = "default_rate")]
    #[schemars(range(min = 0.1, max = 100.0))]
    pub rate_hz: f64,
    /// Speed of the ego car, metres per second.
    #[serde(default = "default_ego_speed")]
    #[schemars(range(min = 0.0, max = 40.0))]
    pub ego_speed_mps: f64,
    /// Keeps every firing (`beams` rows × columns, NaN where nothing returns) instead of
    /// the returns only.
    #[serde(default)]
    pub organized: bool,
    /// Applies the sensor noise (range and intensity noise).
    #[serde(default = "default_noise")]
    pub noise: bool,
    /// Overrides the seed derived from the graph seed.
    #[serde(default)]
    pub seed: Option<u64>,
}

fn default_frames() -> usize {
    40
}
fn default_sequence_length() -> usize {
    20
}
fn default_beams() -> usize {
    32
}
fn default_fov_up() -> f64 {
    10.0
}
fn default_fov_down() -> f64 {
    -30.0
}
fn default_azimuth_step() -> f64 {
    0.2
}
fn default_mount_height() -> f64 {
    1.8
}
fn default_max_range() -> f64 {
    70.0
}
fn default_range_noise() -> f64 {
    0.02
}
fn default_rate() -> f64 {
    2.0
}
fn default_ego_speed() -> f64 {
    10.0
}
fn default_noise() -> bool {
    true
}

impl Default for LidarParams {
    fn default() -> Self {
        LidarParams {
            frames: default_frames(),
            sequence_length: default_sequence_length(),
            beams: default_beams(),
            fov_up_deg: default_fov_up(),
            fov_down_deg: default_fov_down(),
            azimuth_step_deg: default_azimuth_step(),
            mount_height_m: default_mount_height(),
            max_range_m: default_max_range(),
            range_noise_m: default_range_noise(),
            rate_hz: default_rate(),
            ego_speed_mps: default_ego_speed(),
            organized: false,
            noise: default_noise(),
            seed: None,
        }
    }
}

impl Params for LidarParams {
    fn validate(&self) -> Vec<ParamIssue> {
        let mut v = Vec::new();
        if self.fov_down_deg >= self.fov_up_deg && self.beams > 1 {
            v.push(ParamIssue::new(
                "fov_down_deg",
                format!(
                    "must be below fov_up_deg ({} >= {})",
                    self.fov_down_deg, self.fov_up_deg
                ),
            ));
        }
        if self.azimuth_step_deg.is_nan() || self.azimuth_step_deg <= 0.0 {
            v.push(ParamIssue::new("azimuth_step_deg", "must be positive"));
        }
        v
    }
}

/// A moving (or standing) object of a sequence.
#[derive(Clone)]
pub struct Actor {
    /// Its shape, class and reflectance.
    pub body: Body,
    /// Position at the sequence start (x, y), metres.
    pub start: [f32; 2],
    /// Heading at the sequence start, radians from +x.
    pub yaw: f32,
    /// Speed, metres per second.
    pub speed: f32,
    /// Turn rate, radians per second.
    pub turn: f32,
}

impl Actor {
    /// World pose at time `t` seconds (constant speed and turn rate), resting on the ground.
    pub fn pose(&self, t: f32) -> Pose {
        let [x0, y0] = self.start;
        let (v, w) = (self.speed, self.turn);
        let yaw = self.yaw + w * t;
        let (x, y) = if w.abs() < 1e-6 {
            (x0 + v * t * self.yaw.cos(), y0 + v * t * self.yaw.sin())
        } else {
            (
                x0 + v / w * (yaw.sin() - self.yaw.sin()),
                y0 - v / w * (yaw.cos() - self.yaw.cos()),
            )
        };
        Pose::from_parts(
            Vec3::new(x, y, self.body.extent.z / 2.0),
            Rot3::from_rotation_z(yaw),
        )
    }
}

/// One sequence's street: buildings (static) and actors.
#[derive(Clone)]
pub struct Street {
    /// Buildings and walls, at their world poses.
    pub buildings: Vec<Posed>,
    /// The actors; their index is their instance and track id.
    pub actors: Vec<Actor>,
}

/// A car of about 4.5 × 1.8 × 1.5 m: wheels, lower body and a tapered cabin.
pub fn car(rng: &mut impl Rng) -> Body {
    let l = rng.random_range(3.9f32..4.9);
    let w = rng.random_range(1.7f32..1.95);
    let h = rng.random_range(1.38f32..1.62);
    let r = rng.random_range(0.3f32..0.34);
    let belt = 0.55 * h + 0.1;
    let mut parts = vec![Part::span(
        Vec3::new(-l / 2.0, -w / 2.0, 0.28),
        Vec3::new(l / 2.0, w / 2.0, belt),
    )];
    for sx in [-1.0f32, 1.0] {
        for sy in [-1.0f32, 1.0] {
            parts.push(Part::cylinder_y(
                Vec3::new(sx * (l / 2.0 - 0.8), sy * (w / 2.0 - 0.13), r),
                r,
                0.11,
            ));
        }
    }
    let (bx0, bx1) = (-0.40 * l, 0.22 * l);
    let (tx0, tx1) = (-0.30 * l, 0.05 * l);
    let (bw, tw) = (w / 2.0 - 0.04, w / 2.0 - 0.22);
    let cabin = [
        Vec3::new(bx0, -bw, belt),
        Vec3::new(bx1, -bw, belt),
        Vec3::new(bx0, bw, belt),
        Vec3::new(bx1, bw, belt),
        Vec3::new(tx0, -tw, h),
        Vec3::new(tx1, -tw, h),
        Vec3::new(tx0, tw, h),
        Vec3::new(tx1, tw, h),
    ];
    parts.extend(Part::hexahedron(cabin));
    Body::new(0, parts, rng.random_range(0.3f32..0.8))
}

/// A pedestrian 1.5–1.95 m tall: legs, torso, arms and head, facing +x.
pub fn pedestrian(rng: &mut impl Rng) -> Body {
    let h = rng.random_range(1.5f32..1.95);
    let s = h / 1.75;
    let hip = 0.48 * h;
    let shoulder = 0.82 * h;
    let head = 0.11 * s;
    let stride = rng.random_range(-0.15f32..0.15);
    let mut parts = vec![
        Part::cylinder_z(stride, 0.1 * s, 0.0, hip, 0.075 * s),
        Part::cylinder_z(-stride, -0.1 * s, 0.0, hip, 0.075 * s),
        Part::span(
            Vec3::new(-0.12 * s, -0.2 * s, hip),
            Vec3::new(0.12 * s, 0.2 * s, shoulder),
        ),
        Part::ball(Vec3::new(0.0, 0.0, h - head), head),
    ];
    for sy in [-1.0f32, 1.0] {
        parts.push(Part::cylinder_z(
            0.0,
            sy * 0.25 * s,
            hip + 0.05 * h,
            shoulder,
            0.045 * s,
        ));
    }
    Body::new(1, parts, rng.random_range(0.2f32..0.45))
}

/// A cyclist on a bicycle, about 1.75 m long and tall, facing +x.
pub fn cyclist(rng: &mut impl Rng) -> Body {
    let s = rng.random_range(0.92f32..1.08);
    let r = 0.34 * s;
    let parts = vec![
        Part::cylinder_y(Vec3::new(-0.52 * s, 0.0, r), r, 0.02),
        Part::cylinder_y(Vec3::new(0.52 * s, 0.0, r), r, 0.02),
        Part::span(
            Vec3::new(-0.5 * s, -0.03, 0.45 * s),
            Vec3::new(0.5 * s, 0.03, 0.62 * s),
        ),
        Part::span(
            Vec3::new(0.42 * s, -0.28 * s, 0.95 * s),
            Vec3::new(0.48 * s, 0.28 * s, 1.0 * s),
        ),
        Part::cylinder_z(-0.05 * s, 0.12 * s, 0.5 * s, 1.0 * s, 0.07 * s),
        Part::cylinder_z(0.05 * s, -0.12 * s, 0.5 * s, 1.0 * s, 0.07 * s),
        Part::cuboid(
            Vec3::new(0.05, 0.0, 0.28 * s),
            Vec3::new(0.12, 0.18, 0.28) * s,
        )
        .moved(Pose::from_parts(
            Vec3::new(0.0, 0.0, 0.95 * s),
            Rot3::from_rotation_y(0.45),
        )),
        Part::ball(Vec3::new(0.32 * s, 0.0, 1.62 * s), 0.11 * s),
    ];
    Body::new(2, parts, rng.random_range(0.3f32..0.5))
}

/// A traffic cone 0.5–0.75 m tall on a square base (highly reflective).
pub fn cone(rng: &mut impl Rng) -> Body {
    let h = rng.random_range(0.5f32..0.75);
    let parts = vec![
        Part::span(Vec3::new(-0.19, -0.19, 0.0), Vec3::new(0.19, 0.19, 0.03)),
        Part::cone_z(0.0, 0.0, 0.03, h, 0.2 * h),
    ];
    Body::new(3, parts, 0.9)
}

/// Does `[x - half, x + half]` keep a gap of `gap` to every interval of `taken`?
fn free(taken: &[(f32, f32)], x: f32, half: f32, gap: f32) -> bool {
    taken.iter().all(|&(c, h)| (c - x).abs() > h + half + gap)
}

/// Generates the street of one sequence whose ego car covers `travel` metres.
pub fn street(rng: &mut impl Rng, ego_speed: f32, travel: f32) -> Street {
    let (x_lo, x_hi) = (-45.0f32, 45.0 + travel);
    let mut buildings = Vec::new();
    for side in [-1.0f32, 1.0] {
        let mut x = x_lo - 30.0;
        while x < x_hi + 30.0 {
            let len = rng.random_range(8.0f32..30.0);
            let depth = rng.random_range(8.0f32..15.0);
            let front = rng.random_range(15.0f32..18.0);
            let height = if rng.random_bool(0.15) {
                rng.random_range(0.8f32..2.0)
            } else {
                rng.random_range(4.0f32..18.0)
            };
            let b = Body::new(
                -1,
                vec![Part::cuboid(
                    Vec3::ZERO,
                    Vec3::new(len / 2.0, depth / 2.0, height / 2.0),
                )],
                0.35,
            );
            let c = Vec3::new(x + len / 2.0, side * (front + depth / 2.0), height / 2.0);
            buildings.push(b.at(Pose::from_translation(c)));
            x += len + rng.random_range(0.0f32..6.0);
        }
    }
    // Strips across the road: (centre y, direction) of the lanes, parking, bike lanes.
    let lanes = [
        (-5.25f32, 0.0f32),
        (EGO_LANE_Y, 0.0),
        (1.75, PI),
        (5.25, PI),
    ];
    let lane_speed: Vec<f32> = lanes
        .iter()
        .map(|&(y, _)| {
            if y == EGO_LANE_Y {
                ego_speed
            } else {
                rng.random_range(3.0f32..15.0)
            }
        })
        .collect();
    // Taken x-intervals per strip: 4 lanes, 2 parking strips.
    let mut taken: Vec<Vec<(f32, f32)>> = vec![Vec::new(); 6];
    taken[1].push((0.0, 6.0)); // the ego car and room around it
    let mut actors = Vec::new();
    let cars = rng.random_range(8..=15usize);
    let mut tries = 0;
    while actors.len() < cars && tries < 500 {
        tries += 1;
        let b = car(rng);
        let strip = rng.random_range(0..6usize);
        let x = rng.random_range(x_lo..x_hi);
        let half = b.extent.x / 2.0;
        if !free(&taken[strip], x, half, 2.5) {
            continue;
        }
        taken[strip].push((x, half));
        let (y, yaw, speed, turn) = if strip < 4 {
            let (y, dir) = lanes[strip];
            (
                y + rng.random_range(-0.2f32..0.2),
                dir + rng.random_range(-0.01f32..0.01),
                lane_speed[strip],
                rng.random_range(-0.001f32..0.001),
            )
        } else {
            let side = if strip == 4 { -1.0 } else { 1.0 };
            let dir = if side < 0.0 { 0.0 } else { PI };
            (side * 8.1, dir + rng.random_range(-0.05f32..0.05), 0.0, 0.0)
        };
        actors.push(Actor {
            body: b,
            start: [x, y],
            yaw,
            speed,
            turn,
        });
    }
    let mut bike: [Vec<(f32, f32)>; 2] = [Vec::new(), Vec::new()];
    let peds = rng.random_range(5..=10usize);
    for _ in 0..peds {
        let b = pedestrian(rng);
        let side = if rng.random_bool(0.5) { -1.0f32 } else { 1.0 };
        let x = rng.random_range(x_lo..x_hi);
        let y = side * rng.random_range(11.0f32..13.5);
        let standing = rng.random_bool(0.2);
        let dir = if rng.random_bool(0.5) { 0.0 } else { PI };
        actors.push(Actor {
            body: b,
            start: [x, y],
            yaw: dir + rng.random_range(-0.3f32..0.3),
            speed: if standing {
                0.0
            } else {
                rng.random_range(1.1f32..1.7)
            },
            turn: if standing {
                0.0
            } else {
                rng.random_range(-0.03f32..0.03)
            },
        });
    }
    let cyclists = rng.random_range(2..=4usize);
    let mut placed = 0;
    tries = 0;
    while placed < cyclists && tries < 200 {
        tries += 1;
        let b = cyclist(rng);
        let k = rng.random_range(0..2usize);
        let side = if k == 0 { -1.0f32 } else { 1.0 };
        let x = rng.random_range(x_lo..x_hi);
        if !free(&bike[k], x, b.extent.x / 2.0, 3.0) {
            continue;
        }
        bike[k].push((x, b.extent.x / 2.0));
        placed += 1;
        actors.push(Actor {
            body: b,
            start: [x, side * 9.8],
            yaw: (if side < 0.0 { 0.0 } else { PI }) + rng.random_range(-0.02f32..0.02),
            speed: rng.random_range(3.5f32..6.5),
            turn: rng.random_range(-0.004f32..0.004),
        });
    }
    let cones = rng.random_range(3..=6usize);
    for _ in 0..cones {
        let b = cone(rng);
        let side = if rng.random_bool(0.5) { -1.0f32 } else { 1.0 };
        actors.push(Actor {
            body: b,
            start: [
                rng.random_range(x_lo..x_hi),
                side * rng.random_range(6.6f32..7.0),
            ],
            yaw: rng.random_range(0.0..TAU),
            speed: 0.0,
            turn: 0.0,
        });
    }
    Street { buildings, actors }
}

/// The opened simulator: the plan of frames, the streets and the beam directions.
pub struct LidarSim {
    params: LidarParams,
    base_seed: u64,
    infos: Vec<FrameInfo>,
    streets: Vec<Street>,
    /// Sensor-frame unit directions, row-major (beam, column).
    dirs: Vec<Vec3>,
    columns: usize,
}

impl LidarSim {
    /// Plans the frames and generates the streets; `seed` is the node's seed.
    pub fn new(params: LidarParams, seed: u64) -> Result<LidarSim, String> {
        if params.fov_down_deg >= params.fov_up_deg && params.beams > 1 {
            return Err("fov_down_deg: must be below fov_up_deg".into());
        }
        if params.azimuth_step_deg.is_nan() || params.azimuth_step_deg <= 0.0 {
            return Err("azimuth_step_deg: must be positive".into());
        }
        let base_seed = params.seed.unwrap_or(seed);
        let len = params.sequence_length.max(1);
        let n_seq = params.frames.div_ceil(len);
        let infos = (0..params.frames)
            .map(|i| FrameInfo {
                name: format!("frame_{:04}", i % len),
                sequence: format!("seq_{:03}", i / len),
                path: None,
            })
            .collect();
        let travel =
            (params.ego_speed_mps * (len.saturating_sub(1)) as f64 / params.rate_hz) as f32;
        let streets = (0..n_seq)
            .map(|s| {
                let mut r = rng(frame_seed(base_seed, "sim.lidar.street", s));
                street(&mut r, params.ego_speed_mps as f32, travel)
            })
            .collect();
        let columns = ((360.0 / params.azimuth_step_deg).round() as usize).max(1);
        let step = TAU / columns as f32;
        let mut dirs = Vec::with_capacity(params.beams * columns);
        for b in 0..params.beams {
            let e = if params.beams == 1 {
                params.fov_up_deg
            } else {
                params.fov_up_deg
                    - (params.fov_up_deg - params.fov_down_deg) * b as f64
                        / (params.beams - 1) as f64
            }
            .to_radians() as f32;
            for c in 0..columns {
                let a = c as f32 * step;
                dirs.push(Vec3::new(e.cos() * a.cos(), e.cos() * a.sin(), e.sin()));
            }
        }
        Ok(LidarSim {
            params,
            base_seed,
            infos,
            streets,
            dirs,
            columns,
        })
    }

    /// The street of sequence `s`.
    pub fn street(&self, s: usize) -> Option<&Street> {
        self.streets.get(s)
    }

    /// The sensor's world pose at frame `index`.
    pub fn sensor_pose(&self, index: usize) -> Pose {
        let k = index % self.params.sequence_length.max(1);
        let t = k as f64 / self.params.rate_hz;
        Pose::from_translation(Vec3::new(
            (self.params.ego_speed_mps * t) as f32,
            EGO_LANE_Y,
            self.params.mount_height_m as f32,
        ))
    }

    /// The actors' world poses at frame `index`.
    pub fn actor_poses(&self, index: usize) -> Vec<Pose> {
        let len = self.params.sequence_length.max(1);
        let t = ((index % len) as f64 / self.params.rate_hz) as f32;
        self.streets
            .get(index / len)
            .map(|s| s.actors.iter().map(|a| a.pose(t)).collect())
            .unwrap_or_default()
    }

    /// Renders frame `index`: the cloud (sensor frame) and its truth.
    pub fn render(&self, index: usize) -> Result<SourceFrame, String> {
        let p = &self.params;
        let len = p.sequence_length.max(1);
        let street = self
            .streets
            .get(index / len)
            .ok_or_else(|| format!("frame {index} out of range ({} frames)", p.frames))?;
        let sensor = self.sensor_pose(index);
        let inv = sensor.inverse();
        let origin = sensor.translation;
        let poses = self.actor_poses(index);
        let actors: Vec<Posed> = street
            .actors
            .iter()
            .zip(&poses)
            .map(|(a, q)| a.body.at(*q))
            .collect();
        // Every body (buildings, then actors) with its instance, class and reflectance.
        let mut bodies: Vec<(&Posed, i32, i32, f32)> =
            street.buildings.iter().map(|b| (b, -1, -1, 0.35)).collect();
        for (i, (a, posed)) in street.actors.iter().zip(&actors).enumerate() {
            bodies.push((posed, i as i32, a.body.class, a.body.reflectance));
        }
        let columns = self.columns;
        let step = TAU / columns as f32;
        let max_range = p.max_range_m as f32;
        let mut buckets: Vec<Vec<u32>> = vec![Vec::new(); columns];
        for (j, (b, ..)) in bodies.iter().enumerate() {
            let lo = b.aabb.mins;
            let hi = b.aabb.maxs;
            let nearest = origin.clamp(lo, hi);
            if (nearest - origin).length() > max_range {
                continue;
            }
            let inside = (lo.x..=hi.x).contains(&origin.x) && (lo.y..=hi.y).contains(&origin.y);
            if inside {
                for bucket in &mut buckets {
                    bucket.push(j as u32);
                }
                continue;
            }
            let c = inv * b.aabb.center();
            let ac = c.y.atan2(c.x);
            let (mut dmin, mut dmax) = (f32::MAX, f32::MIN);
            for k in 0..8 {
                let corner = Vec3::new(
                    if k & 1 == 0 { lo.x } else { hi.x },
                    if k & 2 == 0 { lo.y } else { hi.y },
                    if k & 4 == 0 { lo.z } else { hi.z },
                );
                let q = inv * corner;
                let d = (q.y.atan2(q.x) - ac + PI).rem_euclid(TAU) - PI;
                dmin = dmin.min(d);
                dmax = dmax.max(d);
            }
            let c0 = ((ac + dmin) / step).floor() as i64;
            let c1 = ((ac + dmax) / step).ceil() as i64;
            for c in c0..=c1.min(c0 + columns as i64 - 1) {
                buckets[c.rem_euclid(columns as i64) as usize].push(j as u32);
            }
        }
        let mut noise_rng = rng(frame_seed(self.base_seed, "sim.lidar.noise", index));
        let n = self.dirs.len();
        let mut points = Vec::with_capacity(n);
        let mut intensity = Vec::with_capacity(n);
        let mut instance = Vec::with_capacity(n);
        let mut class = Vec::with_capacity(n);
        let rot = sensor.rotation;
        for (i, d_s) in self.dirs.iter().enumerate() {
            let dir = rot * *d_s;
            let ray = Ray::new(origin, dir);
            let mut best_t = max_range;
            let mut hit: Option<(Vec3, i32, i32, f32)> = None;
            if dir.z < -1e-6 {
                let t = -origin.z / dir.z;
                if t < best_t {
                    best_t = t;
                    hit = Some((Vec3::Z, -1, -1, GROUND_REFLECTANCE));
                }
            }
            for &j in &buckets[i % columns] {
                let (b, inst, cls, refl) = bodies[j as usize];
                if let Some((t, nrm)) = b.cast(&ray, best_t) {
                    best_t = t;
                    hit = Some((nrm, inst, cls, refl));
                }
            }
            let ret = hit.and_then(|(nrm, inst, cls, refl)| {
                let cos = nrm.dot(dir).abs();
                let mut value = refl * cos;
                let mut range = best_t;
                if p.noise {
                    value *= 1.0 + 0.05 * normal(&mut noise_rng);
                    range += p.range_noise_m as f32 * normal(&mut noise_rng);
                }
                (value >= MIN_INTENSITY && range > 0.0 && range <= max_range).then(|| {
                    let q = *d_s * range;
                    ([q.x, q.y, q.z], value.clamp(0.0, 1.0), inst, cls)
                })
            });
            match ret {
                Some((q, v, inst, cls)) => {
                    points.push(q);
                    intensity.push(v);
                    instance.push(inst);
                    class.push(cls);
                }
                None if p.organized => {
                    points.push([f32::NAN; 3]);
                    intensity.push(f32::NAN);
                    instance.push(-1);
                    class.push(-1);
                }
                None => {}
            }
        }
        let mut seen = vec![0usize; street.actors.len()];
        for &i in &instance {
            if let Ok(i) = usize::try_from(i) {
                seen[i] += 1;
            }
        }
        let objects = street
            .actors
            .iter()
            .zip(&poses)
            .enumerate()
            .filter(|(i, _)| seen[*i] > 0)
            .map(|(i, (a, q))| TruthObject {
                id: i as i64,
                label: CLASSES[a.body.class as usize].to_string(),
                obb: Some(body::obb_in(&sensor, &a.body, q)),
                track: Some(i as i64),
            })
            .collect();
        let mut cloud = PointCloud::from_points(points);
        cloud.intensity = Some(intensity);
        if p.organized {
            cloud.width = columns;
            cloud.height = p.beams;
        }
        cloud.viewpoint = body::viewpoint(&sensor);
        Ok(SourceFrame {
            cloud,
            truth: Some(Truth {
                instance: Some(instance),
                class: Some(class),
                objects,
            }),
        })
    }
}

/// The `sim.lidar` source.
pub struct Lidar;

impl Source for Lidar {
    type Params = LidarParams;
    fn name(&self) -> &'static str {
        "sim.lidar"
    }
    fn doc(&self) -> &'static str {
        "simulated spinning lidar on a car in a street (cars, pedestrians, cyclists, cones), sequences with track ids and ground truth"
    }
    fn open(
        &self,
        params: LidarParams,
        ctx: &BuildContext,
    ) -> Result<Box<dyn FrameSource>, String> {
        Ok(Box::new(LidarSim::new(params, ctx.seed)?))
    }
}

impl FrameSource for LidarSim {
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
    use parry3d::math::Mat3;

    fn params(frames: usize, len: usize, noise: bool) -> LidarParams {
        LidarParams {
            frames,
            sequence_length: len,
            noise,
            ..LidarParams::default()
        }
    }

    fn sim(p: LidarParams, seed: u64) -> LidarSim {
        LidarSim::new(p, seed).expect("valid parameters")
    }

    fn sensor_of(f: &SourceFrame) -> Pose {
        let v = f.cloud.viewpoint;
        let [w, x, y, z] = v.orientation;
        Pose::from_parts(Vec3::from(v.origin), Rot3::from_xyzw(x, y, z, w))
    }

    fn bits(f: &SourceFrame) -> Vec<u32> {
        let mut b: Vec<u32> = f
            .cloud
            .points
            .iter()
            .flat_map(|q| q.map(f32::to_bits))
            .collect();
        b.extend(f.cloud.intensity.iter().flatten().map(|v| v.to_bits()));
        b
    }

    #[test]
    fn same_seed_same_frames() {
        let a = sim(params(4, 2, true), 5).render(3).expect("frame");
        let b = sim(params(4, 2, true), 5).render(3).expect("frame");
        assert_eq!(bits(&a), bits(&b));
        assert_eq!(a.truth, b.truth);
        let c = sim(params(4, 2, true), 6).render(3).expect("frame");
        assert_ne!(bits(&a), bits(&c));
        let d = sim(
            LidarParams {
                seed: Some(5),
                ..params(4, 2, true)
            },
            99,
        )
        .render(3)
        .expect("frame");
        assert_eq!(bits(&a), bits(&d), "seed overrides the node seed");
    }

    #[test]
    fn frames_form_named_sequences() {
        let s = sim(params(5, 2, false), 1);
        let seqs: Vec<&str> = s.frames().iter().map(|f| f.sequence.as_str()).collect();
        assert_eq!(
            seqs,
            ["seq_000", "seq_000", "seq_001", "seq_001", "seq_002"]
        );
        assert_eq!(s.frames()[3].name, "frame_0001");
        assert!(s.load(5, 0).is_err());
        assert_eq!(s.classes(), CLASSES);
    }

    #[test]
    fn truth_matches_the_points() {
        let s = sim(params(3, 3, false), 11);
        let street = s.street(0).expect("street");
        for index in [0, 2] {
            let f = s.render(index).expect("frame");
            let truth = f.truth.clone().expect("truth");
            let inst = truth.instance.clone().expect("instance");
            let class = truth.class.clone().expect("class");
            assert_eq!(inst.len(), f.cloud.len());
            assert_eq!(
                f.cloud.intensity.as_ref().map(Vec::len),
                Some(f.cloud.len())
            );
            let sensor = sensor_of(&f);
            let poses = s.actor_poses(index);
            let mut worst = 0.0f32;
            let mut fg = 0;
            for (k, q) in f.cloud.points.iter().enumerate() {
                let w = sensor * Vec3::from(*q);
                let Ok(i) = usize::try_from(inst[k]) else {
                    assert_eq!(class[k], -1);
                    continue;
                };
                fg += 1;
                let o = truth
                    .objects
                    .iter()
                    .find(|o| o.id == i as i64)
                    .expect("an object for every instance");
                assert_eq!(o.track, Some(i as i64));
                assert_eq!(CLASSES[class[k] as usize], o.label);
                let actor = &street.actors[i];
                assert_eq!(actor.body.class, class[k]);
                worst = worst.max(actor.body.at(poses[i]).surface_distance(w));
                // Inside the truth box (sensor frame).
                let obb = o.obb.expect("box");
                let c = Vec3::from(obb.center.map(|v| v as f32));
                let r = Mat3::from_cols_array_2d(&obb.rotation.map(|r| r.map(|v| v as f32)))
                    .transpose();
                let local = r.transpose() * (Vec3::from(*q) - c);
                let half = Vec3::from(obb.extent.map(|v| v as f32)) / 2.0;
                assert!(
                    (local.abs() - half).max_element() < 0.01,
                    "point outside its box: {local} vs {half}"
                );
            }
            assert!(fg > 300, "only {fg} object points");
            assert!(worst < 0.002, "object point {worst} m off its surface");
            for o in &truth.objects {
                assert!(
                    inst.iter().any(|&i| i64::from(i) == o.id),
                    "object without points"
                );
            }
        }
    }

    #[test]
    fn range_noise_has_the_configured_spread() {
        let organized = |noise| LidarParams {
            organized: true,
            ..params(1, 1, noise)
        };
        let clean = sim(organized(false), 3).render(0).expect("frame");
        let noisy = sim(organized(true), 3).render(0).expect("frame");
        let mut diffs = Vec::new();
        for (c, q) in clean.cloud.points.iter().zip(&noisy.cloud.points) {
            if c[0].is_finite() && q[0].is_finite() {
                diffs.push(f64::from(Vec3::from(*q).length() - Vec3::from(*c).length()));
            }
        }
        assert!(diffs.len() > 20_000);
        let n = diffs.len() as f64;
        let mean = diffs.iter().sum::<f64>() / n;
        let sd = (diffs.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / n).sqrt();
        assert!(mean.abs() < 0.001, "mean {mean}");
        assert!((sd / 0.02 - 1.0).abs() < 0.05, "sd {sd}");
        let valid = |f: &SourceFrame| f.cloud.points.iter().filter(|p| p[0].is_finite()).count();
        let (vc, vn) = (valid(&clean) as f64, valid(&noisy) as f64);
        assert!((vc - vn).abs() / vc < 0.02, "{vc} vs {vn} returns");
    }

    #[test]
    fn tracks_are_stable_and_motion_is_plausible() {
        let p = params(20, 20, false);
        let dt = (1.0 / p.rate_hz) as f32;
        let ego = p.ego_speed_mps as f32;
        let s = sim(p, 21);
        let street = s.street(0).expect("street");
        let frames: Vec<SourceFrame> = (0..20).map(|i| s.render(i).expect("frame")).collect();
        let mut prev: Option<(Pose, Vec<Pose>)> = None;
        for (k, f) in frames.iter().enumerate() {
            let sensor = sensor_of(f);
            assert!((sensor.translation.x - ego * dt * k as f32).abs() < 1e-3);
            let poses = s.actor_poses(k);
            let truth = f.truth.as_ref().expect("truth");
            for o in &truth.objects {
                let i = o.track.expect("track") as usize;
                assert_eq!(o.id, i as i64);
                assert_eq!(o.label, CLASSES[street.actors[i].body.class as usize]);
                // The truth box (sensor frame) is the actor's world pose.
                let c = Vec3::from(o.obb.expect("box").center.map(|v| v as f32));
                assert!((sensor * c - poses[i].translation).length() < 1e-3);
            }
            if let Some((_, before)) = &prev {
                for (a, (p0, p1)) in street.actors.iter().zip(before.iter().zip(&poses)) {
                    let step = (p1.translation - p0.translation).length() / dt;
                    let limit = match a.body.class {
                        0 => 15.0,
                        1 => 1.7,
                        2 => 6.5,
                        _ => 0.0,
                    };
                    assert!(step <= limit + 1e-3, "class {} at {step} m/s", a.body.class);
                    let turn = p0.rotation.angle_between(p1.rotation) / dt;
                    assert!(turn < 0.05, "turning at {turn} rad/s");
                }
            }
            prev = Some((sensor, poses));
        }
        // Something is tracked through the whole sequence.
        let first: Vec<i64> = frames[0]
            .truth
            .as_ref()
            .map(|t| t.objects.iter().filter_map(|o| o.track).collect())
            .unwrap_or_default();
        let kept = first
            .iter()
            .filter(|id| {
                frames.iter().all(|f| {
                    f.truth
                        .as_ref()
                        .is_some_and(|t| t.objects.iter().any(|o| o.track == Some(**id)))
                })
            })
            .count();
        assert!(kept >= 2, "{kept} tracks seen in every frame");
    }

    #[test]
    fn actors_rest_on_the_ground_and_counts_are_in_range() {
        let s = sim(params(20, 10, false), 4);
        for seq in 0..2 {
            let street = s.street(seq).expect("street");
            let count = |c: i32| street.actors.iter().filter(|a| a.body.class == c).count();
            assert!((8..=15).contains(&count(0)), "{} cars", count(0));
            assert!((5..=10).contains(&count(1)));
            assert!((2..=4).contains(&count(2)));
            assert!((3..=6).contains(&count(3)));
            for k in [seq * 10, seq * 10 + 9] {
                for (a, p) in street.actors.iter().zip(s.actor_poses(k)) {
                    let low = a.body.at(p).lowest();
                    assert!(low.abs() < 1e-3, "class {} floats at {low}", a.body.class);
                }
            }
            let e = street.actors[0].body.extent;
            assert!(e.x > 3.8 && e.x < 5.0 && e.y > 1.6 && e.z > 1.3, "car {e}");
        }
    }

    #[test]
    fn point_counts_are_plausible() {
        let f = sim(params(1, 1, true), 8).render(0).expect("frame");
        let n = f.cloud.len();
        assert!((25_000..=57_600).contains(&n), "{n} points");
        assert!(
            f.cloud
                .points
                .iter()
                .all(|p| p.iter().all(|v| v.is_finite()))
        );
        let organized = sim(
            LidarParams {
                organized: true,
                beams: 64,
                ..params(1, 1, true)
            },
            8,
        )
        .render(0)
        .expect("frame");
        assert_eq!((organized.cloud.width, organized.cloud.height), (1800, 64));
        assert_eq!(organized.cloud.len(), 1800 * 64);
        let r = f
            .cloud
            .points
            .iter()
            .map(|p| Vec3::from(*p).length())
            .fold(0.0f32, f32::max);
        assert!(r <= 70.1);
    }

    #[test]
    fn bad_parameters_are_reported_by_name() {
        let p = LidarParams {
            fov_up_deg: -40.0,
            ..LidarParams::default()
        };
        assert_eq!(p.validate()[0].field, "fov_down_deg");
        let e = LidarSim::new(p, 0).err().unwrap_or_default();
        assert!(e.contains("fov_down_deg"), "{e}");
    }
}
