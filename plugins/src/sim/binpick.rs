//! `sim.binpick`: a ToF camera above a bin of pipe fittings, with ground truth.

use flow_core::prelude::*;
use flow_core::seed::{frame_seed, rng};
use parry3d::math::{Pose, Vec3};
use parry3d::query::PointQuery;
use rand::Rng;

use super::mesh::CLASSES;
use super::scene::{self, Scene, Stacking};
use super::tof::{self, Camera};

/// Parameters of `sim.binpick`.
#[derive(Clone, Debug, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct BinpickParams {
    /// Number of scenes (frames) to generate.
    #[serde(default = "default_scenes")]
    #[schemars(range(min = 1, max = 100000))]
    pub scenes: usize,
    /// How the parts lie: `separated`, `piled`, `arbitrary`, or `mixed` (drawn per scene).
    #[serde(default = "default_stacking")]
    pub stacking: Stacking,
    /// Overrides the seed derived from the graph seed; frames then depend on it alone.
    #[serde(default)]
    pub seed: Option<u64>,
    /// Applies the sensor noise model (range noise, flying pixels, dropouts).
    #[serde(default = "default_noise")]
    pub noise: bool,
    /// Pixels seen at a larger incidence angle than this return nothing (NaN), degrees;
    /// absent keeps every angle.
    #[serde(default)]
    #[schemars(range(min = 1.0, max = 90.0))]
    pub grazing_limit_deg: Option<f64>,
    /// Multipath bias at the bin's walls (0: off): light that bounces off a wall before
    /// it returns lengthens the measured range of the points near it, by this much at the
    /// wall, falling by a factor e every 2 cm from it (a few millimetres is typical).
    #[serde(default)]
    #[schemars(range(min = 0.0, max = 0.05), extend("unit" = "m"))]
    pub multipath_m: f64,
}

/// Distance from a wall over which the multipath bias falls by a factor e, metres.
pub const MULTIPATH_DECAY_M: f32 = 0.02;

fn default_scenes() -> usize {
    30
}

fn default_stacking() -> Stacking {
    Stacking::Mixed
}

fn default_noise() -> bool {
    true
}

impl Default for BinpickParams {
    fn default() -> Self {
        BinpickParams {
            scenes: default_scenes(),
            stacking: default_stacking(),
            seed: None,
            noise: default_noise(),
            grazing_limit_deg: None,
            multipath_m: 0.0,
        }
    }
}

impl Params for BinpickParams {}

/// One planned frame: its condition and name.
#[derive(Clone, Debug, PartialEq)]
pub struct Planned {
    /// The condition (never `Mixed`).
    pub stacking: Stacking,
    /// `scene_XXXX`, counted per condition.
    pub name: String,
}

const CONDITIONS: [Stacking; 3] = [Stacking::Separated, Stacking::Piled, Stacking::Arbitrary];

/// The conditions and names of all frames, in frame order (grouped by condition).
pub fn plan(params: &BinpickParams) -> Vec<Planned> {
    let mut conds: Vec<Stacking> = match params.stacking {
        Stacking::Mixed => {
            let mut r = rng(frame_seed(params.seed.unwrap_or(0), "sim.binpick.plan", 0));
            (0..params.scenes)
                .map(|_| CONDITIONS[r.random_range(0..CONDITIONS.len())])
                .collect()
        }
        s => vec![s; params.scenes],
    };
    conds.sort_by_key(|c| CONDITIONS.iter().position(|k| k == c));
    let mut counters = [0usize; 3];
    conds
        .into_iter()
        .map(|stacking| {
            let k = CONDITIONS.iter().position(|c| *c == stacking).unwrap_or(0);
            let name = format!("scene_{:04}", counters[k]);
            counters[k] += 1;
            Planned { stacking, name }
        })
        .collect()
}

/// The seed a frame is generated from: `seed`, or the override of `params.seed`.
fn effective_seed(params: &BinpickParams, index: usize, seed: u64) -> u64 {
    params
        .seed
        .map_or(seed, |s| frame_seed(s, "sim.binpick", index))
}

/// The scene and camera of frame `index` (before rendering).
pub fn build_scene(params: &BinpickParams, index: usize, seed: u64) -> (Scene, Camera, Stacking) {
    let stacking = plan(params)
        .get(index)
        .map_or(Stacking::Piled, |p| p.stacking);
    let mut r = rng(effective_seed(params, index, seed));
    let scene = scene::generate(stacking, &mut r);
    let camera = Camera::looking_down(
        r.random_range(-0.008f32..0.008),
        r.random_range(-0.008f32..0.008),
        r.random_range(-0.03f32..0.03),
    );
    (scene, camera, stacking)
}

/// The truth of a flying pixel whose noise-free world point is `w`, by
/// [`tof::flying_owner`]: the part it lies on, or -1 (bin or in between).
fn flying_instance(scene: &Scene, poses: &[Pose], w: Vec3) -> i32 {
    let statics = scene
        .slabs
        .iter()
        .map(|s| s.shape.distance_to_point(&s.pose, w, true))
        .fold(f32::MAX, f32::min);
    tof::flying_owner(statics, scene.parts.len(), |i, reach| {
        let (part, pose) = scene.parts.get(i).zip(poses.get(i))?;
        let proj = part
            .model
            .mesh
            .project_point_with_max_dist(pose, w, false, reach)?;
        Some((proj.point - w).length())
    })
}

/// Renders frame `index` of a `sim.binpick` run: the organized cloud and its truth.
///
/// The same `(params, index, seed)` gives the same frame; noise draws from its own
/// stream, so a noise-free render shows the same scene. Instances: the part a pixel's
/// ray hits, -1 for bin, table and invalid pixels; flying pixels as `flying_instance`.
pub fn render_scene(params: &BinpickParams, index: usize, seed: u64) -> SourceFrame {
    render_scene_with(params, index, seed, true)
}

/// [`render_scene`]; `range_noise: false` leaves out the range noise but keeps flying
/// pixels and dropouts (when `params.noise`), so a test can judge the truth exactly.
pub fn render_scene_with(
    params: &BinpickParams,
    index: usize,
    seed: u64,
    range_noise: bool,
) -> SourceFrame {
    let (scene, camera, _) = build_scene(params, index, seed);
    let mut hits = tof::cast(&scene, &camera);
    let k = tof::Intrinsics::PICO_FLEXX;
    add_multipath(&mut hits, &k, &camera, params.multipath_m as f32);
    let mut noise_rng = rng(effective_seed(params, index, seed) ^ 0x6E01_5E5E_ED00_0001);
    let model = tof::SensorModel {
        grazing_limit_deg: params.grazing_limit_deg.map(|g| g as f32),
        range_noise,
        ..tof::SensorModel::default()
    };
    let mut image = tof::expose_with(&hits, &k, &model, params.noise.then_some(&mut noise_rng));
    let poses: Vec<Pose> = scene.parts.iter().map(|p| p.pose()).collect();
    image.label_flying(&k, &camera, |w| flying_instance(&scene, &poses, w));
    let class: Vec<i32> = image
        .instance
        .iter()
        .map(|&i| {
            usize::try_from(i)
                .ok()
                .and_then(|i| scene.parts.get(i))
                .map_or(-1, |p| p.model.class.index() as i32)
        })
        .collect();
    let cam_t = camera.rotation.transpose();
    let objects = scene
        .parts
        .iter()
        .enumerate()
        .map(|(id, p)| {
            let m = &p.model;
            let centre_w = p.rotation * ((m.aabb_min + m.aabb_max) / 2.0) + p.translation;
            let c = camera.to_camera(centre_w);
            let e: Vec3 = m.aabb_max - m.aabb_min;
            let rot = cam_t * p.rotation;
            let rotation =
                std::array::from_fn(|i| std::array::from_fn(|j| f64::from(rot.col(j)[i])));
            TruthObject {
                id: id as i64,
                label: m.class.name().to_string(),
                obb: Some(Obb {
                    center: [c.x, c.y, c.z].map(f64::from),
                    extent: [e.x, e.y, e.z].map(f64::from),
                    rotation,
                }),
                track: None,
            }
        })
        .collect();
    let mut cloud = PointCloud::from_points(image.points);
    cloud.width = tof::WIDTH;
    cloud.height = tof::HEIGHT;
    SourceFrame {
        cloud,
        truth: Some(Truth {
            instance: Some(image.instance),
            class: Some(class),
            objects,
        }),
    }
}

/// Lengthens the range of every hit inside the bin, below its rim, by
/// `bias · exp(−d / MULTIPATH_DECAY_M)`, `d` its distance to the nearest wall.
fn add_multipath(hits: &mut [tof::Hit], k: &tof::Intrinsics, camera: &Camera, bias: f32) {
    if bias <= 0.0 {
        return;
    }
    let [ix, iy, rim] = [
        scene::BIN_INNER[0] / 2.0,
        scene::BIN_INNER[1] / 2.0,
        scene::BIN_INNER[2],
    ];
    for (i, h) in hits.iter_mut().enumerate() {
        if !h.depth.is_finite() || h.depth >= tof::ROOM_DEPTH {
            continue;
        }
        let ray = k.ray(i % k.width, i / k.width);
        let w = camera.to_world(ray * h.depth);
        let wall = (ix - w.x.abs()).min(iy - w.y.abs());
        if wall < 0.0 || w.z > rim {
            continue;
        }
        // A longer range along the same ray: depth grows by the bias over the ray's length.
        h.depth += bias * (-wall / MULTIPATH_DECAY_M).exp() / ray.length();
    }
}

/// The `sim.binpick` source.
pub struct Binpick;

struct BinpickSource {
    params: BinpickParams,
    infos: Vec<FrameInfo>,
}

impl Source for Binpick {
    type Params = BinpickParams;
    fn name(&self) -> &'static str {
        "sim.binpick"
    }
    fn doc(&self) -> &'static str {
        "simulated ToF camera above a bin of pipe fittings (tee, elbow, straight, threaded), with ground truth"
    }
    fn open(
        &self,
        params: BinpickParams,
        _: &BuildContext,
    ) -> Result<Box<dyn FrameSource>, String> {
        let infos = plan(&params)
            .into_iter()
            .map(|p| FrameInfo {
                name: p.name,
                sequence: p.stacking.name().to_string(),
                path: None,
            })
            .collect();
        Ok(Box::new(BinpickSource { params, infos }))
    }
}

impl FrameSource for BinpickSource {
    fn frames(&self) -> &[FrameInfo] {
        &self.infos
    }
    fn load(&self, index: usize, seed: u64) -> Result<SourceFrame, String> {
        if index >= self.infos.len() {
            return Err(format!(
                "frame {index} out of range ({} scenes)",
                self.infos.len()
            ));
        }
        Ok(render_scene(&self.params, index, seed))
    }
    fn classes(&self) -> Vec<String> {
        CLASSES.iter().map(|c| c.to_string()).collect()
    }
}

/// The class names of `sim.binpick`, in class-index order.
pub fn classes() -> &'static [&'static str] {
    &CLASSES
}
