//! The time-of-flight camera: pinhole model, ray casting and the sensor noise model.
//!
//! Noise model (when enabled): range noise with sigma = 0.5 mm + 0.25 % of the range,
//! growing at grazing incidence as `1 / sqrt(max(cos θ, 0.25))`; about 1 % of all
//! pixels become "flying pixels" at depth edges, with a depth between the foreground
//! and the background and no instance here (a simulator with the scene's geometry
//! labels them by [`flying_owner`], see [`Image::label_flying`]); 0.5 % of the pixels
//! are dropped at random.
//! Optionally, pixels seen at an incidence angle beyond a limit return nothing (NaN),
//! as a real sensor loses grazing returns.
//!
//! The image size and focal lengths come from [`Intrinsics`]; the constants below are
//! those of the bin-picking camera (a PMD pico flexx).

use parry3d::bounding_volume::{Aabb, BoundingVolume};
use parry3d::math::{Mat3, Vec3};
use parry3d::query::{Ray, RayCast};
use parry3d::shape::Shape;
use rand::Rng;

use super::scene::Scene;

/// Image width, pixels.
pub const WIDTH: usize = 224;
/// Image height, pixels.
pub const HEIGHT: usize = 171;
/// Focal length along x, pixels.
pub const FX: f32 = 186.40;
/// Focal length along y, pixels.
pub const FY: f32 = 206.42;
/// Principal point x, pixels.
pub const CX: f32 = 111.5;
/// Principal point y, pixels.
pub const CY: f32 = 85.0;
/// Height of the camera above the bin floor, metres.
pub const HEIGHT_ABOVE_FLOOR: f32 = 0.42;
/// Depth of the room floor seen past the table edge (invalid: beyond range), metres.
pub const ROOM_DEPTH: f32 = 1.22;
/// Largest valid depth, metres.
pub const MAX_DEPTH: f32 = 1.0;
/// Fraction of all pixels turned into flying pixels.
pub const FLYING_FRACTION: f64 = 0.01;
/// Fraction of pixels dropped at random.
pub const DROPOUT: f64 = 0.005;

/// Range noise sigma at normal incidence for a range, metres.
pub fn range_sigma(range: f32) -> f32 {
    0.0005 + 0.0025 * range
}

/// Pinhole intrinsics and image size of a ToF camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// Focal length along x, pixels.
    pub fx: f32,
    /// Focal length along y, pixels.
    pub fy: f32,
    /// Principal point x, pixels.
    pub cx: f32,
    /// Principal point y, pixels.
    pub cy: f32,
}

impl Intrinsics {
    /// The bin-picking camera: 224 × 171 pixels, 62° × 45°.
    pub const PICO_FLEXX: Intrinsics = Intrinsics {
        width: WIDTH,
        height: HEIGHT,
        fx: FX,
        fy: FY,
        cx: CX,
        cy: CY,
    };

    /// A centred pinhole of `width` × `height` pixels spanning the given full fields of
    /// view, degrees.
    pub fn from_fov(width: usize, height: usize, hfov_deg: f32, vfov_deg: f32) -> Intrinsics {
        let half = |n: usize| n as f32 / 2.0;
        Intrinsics {
            width,
            height,
            fx: half(width) / (hfov_deg.to_radians() / 2.0).tan(),
            fy: half(height) / (vfov_deg.to_radians() / 2.0).tan(),
            cx: (width as f32 - 1.0) / 2.0,
            cy: (height as f32 - 1.0) / 2.0,
        }
    }

    /// The camera-frame ray of pixel `(u, v)`, scaled to z = 1.
    pub fn ray(&self, u: usize, v: usize) -> Vec3 {
        Vec3::new(
            (u as f32 - self.cx) / self.fx,
            (v as f32 - self.cy) / self.fy,
            1.0,
        )
    }
}

/// The parts of the sensor model that differ between set-ups.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorModel {
    /// Largest valid depth, metres.
    pub max_depth: f32,
    /// Pixels whose incidence angle exceeds this many degrees return NaN; `None` keeps them.
    pub grazing_limit_deg: Option<f32>,
    /// Adds range noise when noise is on; `false` keeps flying pixels and dropouts only.
    pub range_noise: bool,
}

impl Default for SensorModel {
    fn default() -> Self {
        SensorModel {
            max_depth: MAX_DEPTH,
            grazing_limit_deg: None,
            range_noise: true,
        }
    }
}

/// The camera pose: world-from-camera rotation and the optical centre.
#[derive(Clone, Copy, Debug)]
pub struct Camera {
    /// World-from-camera rotation (camera x right, y down, z forward).
    pub rotation: Mat3,
    /// Optical centre in the world, metres.
    pub origin: Vec3,
}

impl Camera {
    /// A camera looking straight down from above the bin floor, offset by `(dx, dy)`
    /// and turned by `yaw` about the vertical.
    pub fn looking_down(dx: f32, dy: f32, yaw: f32) -> Camera {
        let flip = Mat3::from_diagonal(Vec3::new(1.0, -1.0, -1.0));
        Camera {
            rotation: Mat3::from_rotation_z(yaw) * flip,
            origin: Vec3::new(dx, dy, HEIGHT_ABOVE_FLOOR),
        }
    }

    /// World point to camera frame.
    pub fn to_camera(&self, p: Vec3) -> Vec3 {
        self.rotation.transpose() * (p - self.origin)
    }

    /// Camera point to world frame.
    pub fn to_world(&self, p: Vec3) -> Vec3 {
        self.rotation * p + self.origin
    }
}

/// The camera-frame ray of pixel `(u, v)`, scaled to z = 1.
pub fn pixel_ray(u: usize, v: usize) -> Vec3 {
    Vec3::new((u as f32 - CX) / FX, (v as f32 - CY) / FY, 1.0)
}

/// What one pixel sees before noise.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    /// Depth (camera z), metres; [`ROOM_DEPTH`] when only the room floor is hit.
    pub depth: f32,
    /// Part index, or -1 for the bin, table and room.
    pub instance: i32,
    /// Cosine of the incidence angle.
    pub cos_incidence: f32,
}

/// Casts every pixel's ray against the scene; row-major, `v * WIDTH + u`.
pub fn cast(scene: &Scene, camera: &Camera) -> Vec<Hit> {
    let poses: Vec<_> = scene.parts.iter().map(|p| p.pose()).collect();
    // A ray that misses a part's world box (loosened well above rounding) misses the
    // part, or meets it no nearer than the box: it is skipped with the same result.
    let boxes: Vec<Aabb> = scene
        .parts
        .iter()
        .zip(&poses)
        .map(|(p, pose)| p.model.mesh.compute_aabb(pose).loosened(1e-4))
        .collect();
    let mut out = Vec::with_capacity(WIDTH * HEIGHT);
    for v in 0..HEIGHT {
        for u in 0..WIDTH {
            let d_cam = pixel_ray(u, v);
            let dir = camera.rotation * d_cam;
            let ray = Ray::new(camera.origin, dir);
            let mut best = Hit {
                depth: ROOM_DEPTH,
                instance: -1,
                cos_incidence: 1.0,
            };
            let unit = dir.normalize();
            for s in &scene.slabs {
                if let Some(h) = s
                    .shape
                    .cast_ray_and_get_normal(&s.pose, &ray, best.depth, true)
                    && h.time_of_impact < best.depth
                {
                    best = Hit {
                        depth: h.time_of_impact,
                        instance: -1,
                        cos_incidence: h.normal.dot(unit).abs(),
                    };
                }
            }
            for (i, ((p, pose), aabb)) in scene.parts.iter().zip(&poses).zip(&boxes).enumerate() {
                if aabb.cast_local_ray(&ray, best.depth, true).is_none() {
                    continue;
                }
                if let Some(h) = p
                    .model
                    .mesh
                    .cast_ray_and_get_normal(pose, &ray, best.depth, false)
                    && h.time_of_impact < best.depth
                {
                    best = Hit {
                        depth: h.time_of_impact,
                        instance: i as i32,
                        cos_incidence: h.normal.dot(unit).abs(),
                    };
                }
            }
            out.push(best);
        }
    }
    out
}

/// The rendered image: per-pixel camera point (NaN if invalid) and instance.
pub struct Image {
    /// Camera-frame points, NaN where invalid.
    pub points: Vec<[f32; 3]>,
    /// Part index per pixel, -1 for background, flying and invalid pixels.
    pub instance: Vec<i32>,
    /// The flying pixels that stayed valid: pixel index and depth before range noise.
    pub flying: Vec<(usize, f32)>,
}

/// A flying pixel lying within this distance of an object's surface (before range
/// noise) is labelled with that object, metres.
pub const FLYING_SNAP: f32 = 0.003;

/// The ground-truth instance of a flying pixel, from the distances of its noise-free
/// point to the scene's surfaces.
///
/// A flying pixel mixes two surfaces. Scored as segmentation, a return that lies on an
/// object (within [`FLYING_SNAP`], nearer than any static surface such as a bin or a
/// table) is that object's point, since any segmenter groups it there; one left
/// floating between surfaces, or nearest a static surface, is background (-1).
/// `statics` is the distance to the nearest static surface; `near(i, reach)` is the
/// distance to object `i` (of `objects`), and may be `None` when it is `reach` or more.
/// Ties go to the lower index.
pub fn flying_owner(
    statics: f32,
    objects: usize,
    mut near: impl FnMut(usize, f32) -> Option<f32>,
) -> i32 {
    let (mut reach, mut best) = (FLYING_SNAP.min(statics), -1);
    for i in 0..objects {
        if let Some(d) = near(i, reach)
            && d < reach
        {
            (reach, best) = (d, i as i32);
        }
    }
    best
}

impl Image {
    /// Sets the instance of every flying pixel to `owner` of its noise-free world point,
    /// for an image of a camera at `camera` with intrinsics `k`.
    pub fn label_flying(
        &mut self,
        k: &Intrinsics,
        camera: &Camera,
        mut owner: impl FnMut(Vec3) -> i32,
    ) {
        for &(i, depth) in &self.flying {
            let w = camera.to_world(k.ray(i % k.width, i / k.width) * depth);
            self.instance[i] = owner(w);
        }
    }
}

/// Turns hits into points, applying the noise model when `rng` is given.
pub fn expose<R: Rng>(hits: &[Hit], rng: Option<&mut R>) -> Image {
    expose_with(hits, &Intrinsics::PICO_FLEXX, &SensorModel::default(), rng)
}

/// Turns the hits of a camera with intrinsics `k` into points under sensor model `model`,
/// applying the noise model when `rng` is given; `hits` is row-major, `v * width + u`.
pub fn expose_with<R: Rng>(
    hits: &[Hit],
    k: &Intrinsics,
    model: &SensorModel,
    rng: Option<&mut R>,
) -> Image {
    let (width, height) = (k.width, k.height);
    let n = hits.len();
    let mut depth: Vec<f32> = hits.iter().map(|h| h.depth).collect();
    let mut instance: Vec<i32> = hits.iter().map(|h| h.instance).collect();
    let mut valid = vec![true; n];
    let mut flying = Vec::new();
    if let Some(rng) = rng {
        // Flying pixels at depth edges.
        let edge_of = |i: usize| -> Option<f32> {
            let (u, v) = (i % width, i / width);
            let mut far: Option<f32> = None;
            let mut look = |j: usize| {
                let dj = hits[j].depth;
                if dj - hits[i].depth > 0.01 || hits[i].depth - dj > 0.01 {
                    far = Some(far.map_or(dj, |f: f32| f.max(dj)));
                }
            };
            if u > 0 {
                look(i - 1);
            }
            if u + 1 < width {
                look(i + 1);
            }
            if v > 0 {
                look(i - width);
            }
            if v + 1 < height {
                look(i + width);
            }
            far
        };
        let edges: Vec<(usize, f32)> = (0..n).filter_map(|i| edge_of(i).map(|f| (i, f))).collect();
        let p = if edges.is_empty() {
            0.0
        } else {
            (FLYING_FRACTION * n as f64 / edges.len() as f64).min(1.0)
        };
        for &(i, other) in &edges {
            if rng.random_bool(p) {
                let t: f32 = rng.random_range(0.1..0.9);
                depth[i] = hits[i].depth + t * (other - hits[i].depth);
                instance[i] = -1;
                flying.push((i, depth[i]));
            }
        }
        // Range noise along the ray.
        let noisy = if model.range_noise { hits } else { &[] };
        for (i, h) in noisy.iter().enumerate() {
            let (u, v) = (i % width, i / width);
            let len = k.ray(u, v).length();
            let range = depth[i] * len;
            let grazing = 1.0 / h.cos_incidence.max(0.25).sqrt();
            let sigma = range_sigma(range) * grazing;
            let u1: f32 = rng.random_range(f32::EPSILON..1.0);
            let u2: f32 = rng.random();
            let z = (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos();
            depth[i] = (range + sigma * z) / len;
        }
        for ok in &mut valid {
            if rng.random_bool(DROPOUT) {
                *ok = false;
            }
        }
    }
    if let Some(limit) = model.grazing_limit_deg {
        let min_cos = limit.to_radians().cos();
        for (ok, h) in valid.iter_mut().zip(hits) {
            if h.cos_incidence < min_cos {
                *ok = false;
            }
        }
    }
    let mut points = Vec::with_capacity(n);
    for i in 0..n {
        let d = depth[i];
        if valid[i] && d > 0.0 && d <= model.max_depth {
            let r = k.ray(i % width, i / width) * d;
            points.push([r.x, r.y, r.z]);
        } else {
            points.push([f32::NAN; 3]);
            instance[i] = -1;
        }
    }
    flying.retain(|&(i, _)| points[i][2].is_finite());
    Image {
        points,
        instance,
        flying,
    }
}
