//! Rigid bodies built from primitive parts (boxes, cylinders, balls, cones, small
//! meshes) for the street and table scenes: their ray casting, surface distance and
//! ground-truth boxes, plus small helpers the simulators share.
//!
//! A body's frame is centred on the bounding box of its parts, with the box axes along
//! the frame axes, so the body pose *is* the pose of its true oriented box.

use std::f32::consts::{FRAC_PI_2, TAU};

use flow_core::truth::Obb;
use parry3d::bounding_volume::{Aabb, BoundingVolume};
use parry3d::math::{Mat3, Pose, Rot3, Vec3};
use parry3d::query::{Ray, RayCast};
use parry3d::shape::{Ball, Cone, Cuboid, Cylinder, SharedShape, TriMesh};
use rand::Rng;

/// Facets around a cylinder or cone mesh.
pub const SIDES: usize = 32;

/// One piece of a body, placed in the body frame.
#[derive(Clone)]
pub struct Part {
    /// The shape (convex primitive or triangle mesh).
    pub shape: SharedShape,
    /// Body-from-part pose.
    pub local: Pose,
}

impl Part {
    /// A box of half sizes `half` centred at `c`.
    pub fn cuboid(c: Vec3, half: Vec3) -> Part {
        Part {
            shape: SharedShape::new(Cuboid::new(half)),
            local: Pose::from_translation(c),
        }
    }

    /// A box from corner `lo` to corner `hi`.
    pub fn span(lo: Vec3, hi: Vec3) -> Part {
        Part::cuboid((lo + hi) / 2.0, (hi - lo).abs() / 2.0)
    }

    /// A ball of radius `r` centred at `c`.
    pub fn ball(c: Vec3, r: f32) -> Part {
        Part {
            shape: SharedShape::new(Ball::new(r)),
            local: Pose::from_translation(c),
        }
    }

    /// An upright cylinder (axis z) of radius `r` from z = `z0` to z = `z1` at `(x, y)`,
    /// as a closed mesh of [`SIDES`] facets (parry's exact-shape casts are imprecise
    /// near a cylinder's rim).
    pub fn cylinder_z(x: f32, y: f32, z0: f32, z1: f32, r: f32) -> Part {
        let (lo, hi) = (z0.min(z1), z0.max(z1));
        lathe(&[(0.0, lo), (r, lo), (r, hi), (0.0, hi)], SIDES)
            .unwrap_or_else(|| Part {
                shape: SharedShape::new(Cylinder::new((hi - lo) / 2.0, r)),
                local: Pose::from_parts(
                    Vec3::new(0.0, 0.0, (lo + hi) / 2.0),
                    Rot3::from_rotation_x(FRAC_PI_2),
                ),
            })
            .moved(Pose::from_translation(Vec3::new(x, y, 0.0)))
    }

    /// A cylinder with its axis along y (a wheel) of radius `r` and half width `hw` at `c`.
    pub fn cylinder_y(c: Vec3, r: f32, hw: f32) -> Part {
        Part::cylinder_z(0.0, 0.0, -hw, hw, r)
            .moved(Pose::from_parts(c, Rot3::from_rotation_x(-FRAC_PI_2)))
    }

    /// An upright cone (apex up) of base radius `r` from z = `z0` to z = `z1` at `(x, y)`.
    pub fn cone_z(x: f32, y: f32, z0: f32, z1: f32, r: f32) -> Part {
        let (lo, hi) = (z0.min(z1), z0.max(z1));
        lathe(&[(0.0, lo), (r, lo), (0.0, hi)], SIDES)
            .unwrap_or_else(|| Part {
                shape: SharedShape::new(Cone::new((hi - lo) / 2.0, r)),
                local: Pose::from_parts(
                    Vec3::new(0.0, 0.0, (lo + hi) / 2.0),
                    Rot3::from_rotation_x(FRAC_PI_2),
                ),
            })
            .moved(Pose::from_translation(Vec3::new(x, y, 0.0)))
    }

    /// A closed six-faced solid from its corners, indexed by bits (x: 1, y: 2, z: 4),
    /// e.g. a car's tapered cabin.
    pub fn hexahedron(c: [Vec3; 8]) -> Option<Part> {
        let quads = [
            [0, 1, 3, 2],
            [4, 5, 7, 6],
            [0, 1, 5, 4],
            [2, 3, 7, 6],
            [0, 2, 6, 4],
            [1, 3, 7, 5],
        ];
        let indices = quads
            .iter()
            .flat_map(|[a, b, cc, d]| [[*a, *b, *cc], [*a, *cc, *d]])
            .collect();
        Part::mesh(c.to_vec(), indices)
    }

    /// A triangle mesh; `None` if the triangles are not a valid mesh.
    pub fn mesh(vertices: Vec<Vec3>, indices: Vec<[u32; 3]>) -> Option<Part> {
        TriMesh::new(vertices, indices).ok().map(|m| Part {
            shape: SharedShape::new(m),
            local: Pose::IDENTITY,
        })
    }

    /// This part moved by `pose` (applied after its own placement).
    pub fn moved(mut self, pose: Pose) -> Part {
        self.local = pose * self.local;
        self
    }
}

/// A rigid object made of parts, framed on its bounding box.
#[derive(Clone)]
pub struct Body {
    /// Class index, or -1 for scenery.
    pub class: i32,
    /// The parts in the body frame.
    pub parts: Vec<Part>,
    /// Full side lengths of the body's box, metres.
    pub extent: Vec3,
    /// Reflectance in [0, 1] (lidar intensity).
    pub reflectance: f32,
}

impl Body {
    /// A body from parts given in any frame: re-framed on their bounding box.
    pub fn new(class: i32, parts: Vec<Part>, reflectance: f32) -> Body {
        let mut aabb = Aabb::new_invalid();
        for p in &parts {
            aabb.merge(&p.shape.compute_aabb(&p.local));
        }
        let (c, extent) = if parts.is_empty() {
            (Vec3::ZERO, Vec3::ZERO)
        } else {
            (aabb.center(), aabb.maxs - aabb.mins)
        };
        let shift = Pose::from_translation(-c);
        let parts = parts.into_iter().map(|p| p.moved(shift)).collect();
        Body {
            class,
            parts,
            extent,
            reflectance,
        }
    }

    /// The body placed at world pose `pose`.
    pub fn at(&self, pose: Pose) -> Posed {
        let parts: Vec<(Pose, SharedShape)> = self
            .parts
            .iter()
            .map(|p| (pose * p.local, p.shape.clone()))
            .collect();
        let mut aabb = Aabb::new_invalid();
        for (q, s) in &parts {
            aabb.merge(&s.compute_aabb(q));
        }
        Posed { parts, aabb, pose }
    }
}

/// A body at a world pose, ready for ray casting.
#[derive(Clone)]
pub struct Posed {
    /// World pose and shape of every part.
    pub parts: Vec<(Pose, SharedShape)>,
    /// World bounding box of all parts.
    pub aabb: Aabb,
    /// World-from-body pose.
    pub pose: Pose,
}

impl Posed {
    /// The first hit of `ray` closer than `max` (ray-parameter units): `(t, unit normal)`.
    ///
    /// The shapes are cast with a unit direction (some of parry's casts are only exact
    /// for unit rays) and the hit is scaled back to `ray`'s parameter.
    pub fn cast(&self, ray: &Ray, max: f32) -> Option<(f32, Vec3)> {
        self.aabb.cast_local_ray(ray, max, true)?;
        let len = ray.dir.length();
        if len <= f32::EPSILON {
            return None;
        }
        let unit = Ray::new(ray.origin, ray.dir / len);
        let mut best: Option<(f32, Vec3)> = None;
        let mut limit = max * len;
        for (pose, shape) in &self.parts {
            if let Some(h) = shape.cast_ray_and_get_normal(pose, &unit, limit, false)
                && h.time_of_impact < limit
            {
                limit = h.time_of_impact;
                best = Some((h.time_of_impact / len, h.normal));
            }
        }
        best
    }

    /// Distance from world point `p` to the nearest part surface, metres.
    pub fn surface_distance(&self, p: Vec3) -> f32 {
        self.parts
            .iter()
            .map(|(pose, s)| s.distance_to_point(pose, p, false).abs())
            .fold(f32::MAX, f32::min)
    }

    /// [`Posed::surface_distance`] when it is below `max`, else `None`; parts whose
    /// box lies `max` or farther away are skipped.
    pub fn surface_distance_within(&self, p: Vec3, max: f32) -> Option<f32> {
        let outside = |b: &Aabb| (b.mins - p).max(p - b.maxs).max(Vec3::ZERO).length();
        if outside(&self.aabb) >= max {
            return None;
        }
        let d = self
            .parts
            .iter()
            .filter(|(pose, s)| outside(&s.compute_aabb(pose)) < max)
            .map(|(pose, s)| s.distance_to_point(pose, p, false).abs())
            .fold(f32::MAX, f32::min);
        (d < max).then_some(d)
    }

    /// Lowest world z of the body's surface.
    pub fn lowest(&self) -> f32 {
        self.parts
            .iter()
            .map(|(pose, s)| {
                if let Some(m) = s.as_trimesh() {
                    m.vertices()
                        .iter()
                        .map(|v| (*pose * *v).z)
                        .fold(f32::MAX, f32::min)
                } else if let Some(sm) = s.as_support_map() {
                    sm.support_point(pose, -Vec3::Z).z
                } else {
                    s.compute_aabb(pose).mins.z
                }
            })
            .fold(f32::MAX, f32::min)
    }
}

/// A 3 × 3 matrix as row-major `f64` rows.
pub fn rows(m: Mat3) -> [[f64; 3]; 3] {
    std::array::from_fn(|i| std::array::from_fn(|j| f64::from(m.col(j)[i])))
}

/// The true box of `body` at world pose `pose`, expressed in the sensor frame whose
/// world pose is `sensor`.
pub fn obb_in(sensor: &Pose, body: &Body, pose: &Pose) -> Obb {
    let rel = sensor.inverse() * *pose;
    let c = rel.translation;
    let e = body.extent;
    Obb {
        center: [c.x, c.y, c.z].map(f64::from),
        extent: [e.x, e.y, e.z].map(f64::from),
        rotation: rows(Mat3::from_quat(rel.rotation)),
    }
}

/// A pose as a cloud viewpoint: origin and `[w, x, y, z]` quaternion.
pub fn viewpoint(pose: &Pose) -> flow_core::cloud::Viewpoint {
    let q = pose.rotation.normalize();
    let t = pose.translation;
    flow_core::cloud::Viewpoint {
        origin: [t.x, t.y, t.z],
        orientation: [q.w, q.x, q.y, q.z],
    }
}

/// A standard normal sample (Box–Muller).
pub fn normal(rng: &mut impl Rng) -> f32 {
    let u1: f32 = rng.random_range(f32::EPSILON..1.0);
    let u2: f32 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (TAU * u2).cos()
}

/// A uniformly distributed random rotation (from a uniform unit quaternion).
pub fn random_rotation(rng: &mut impl Rng) -> Rot3 {
    loop {
        let q = [normal(rng), normal(rng), normal(rng), normal(rng)];
        let n = q.iter().map(|v| v * v).sum::<f32>().sqrt();
        if n > 1e-3 {
            return Rot3::from_xyzw(q[0] / n, q[1] / n, q[2] / n, q[3] / n);
        }
    }
}

/// A closed solid of revolution about z from a profile of `(radius, z)` points running
/// from the axis at the bottom round to the axis at the top (first and last radius 0).
pub fn lathe(profile: &[(f32, f32)], sides: usize) -> Option<Part> {
    let n = profile.len();
    if n < 3 || sides < 3 {
        return None;
    }
    let mut vertices = vec![Vec3::new(0.0, 0.0, profile[0].1)];
    let rings = &profile[1..n - 1];
    for &(r, z) in rings {
        for k in 0..sides {
            let a = TAU * k as f32 / sides as f32;
            vertices.push(Vec3::new(r * a.cos(), r * a.sin(), z));
        }
    }
    let top = vertices.len() as u32;
    vertices.push(Vec3::new(0.0, 0.0, profile[n - 1].1));
    let ring = |i: usize, k: usize| (1 + i * sides + k % sides) as u32;
    let mut indices = Vec::new();
    for k in 0..sides {
        indices.push([0, ring(0, k + 1), ring(0, k)]);
    }
    for i in 0..rings.len() - 1 {
        for k in 0..sides {
            let (a, b) = (ring(i, k), ring(i, k + 1));
            let (c, d) = (ring(i + 1, k), ring(i + 1, k + 1));
            indices.push([a, b, d]);
            indices.push([a, d, c]);
        }
    }
    let last = rings.len() - 1;
    for k in 0..sides {
        indices.push([top, ring(last, k), ring(last, k + 1)]);
    }
    Part::mesh(vertices, indices)
}

/// A tube of radius `r` swept along the polyline `path` (open ends), `sides` around.
pub fn tube(path: &[Vec3], r: f32, sides: usize) -> Option<Part> {
    if path.len() < 2 || sides < 3 {
        return None;
    }
    let mut vertices = Vec::new();
    for (i, &c) in path.iter().enumerate() {
        let prev = path[i.saturating_sub(1)];
        let next = path[(i + 1).min(path.len() - 1)];
        let t = (next - prev).normalize_or_zero();
        let seed = if t.z.abs() < 0.9 { Vec3::Z } else { Vec3::X };
        let n = t.cross(seed).normalize_or_zero();
        let b = t.cross(n);
        for k in 0..sides {
            let a = TAU * k as f32 / sides as f32;
            vertices.push(c + r * (a.cos() * n + a.sin() * b));
        }
    }
    let mut indices = Vec::new();
    for i in 0..path.len() - 1 {
        for k in 0..sides {
            let at = |i: usize, k: usize| (i * sides + k % sides) as u32;
            indices.push([at(i, k), at(i + 1, k), at(i + 1, k + 1)]);
            indices.push([at(i, k), at(i + 1, k + 1), at(i, k + 1)]);
        }
    }
    Part::mesh(vertices, indices)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bodies_are_framed_on_their_box_and_rest_where_expected() {
        let b = Body::new(
            0,
            vec![
                Part::span(Vec3::new(0.0, 0.0, 0.0), Vec3::new(2.0, 1.0, 0.5)),
                Part::ball(Vec3::new(1.0, 0.5, 0.5), 0.25),
            ],
            0.5,
        );
        assert!((b.extent - Vec3::new(2.0, 1.0, 0.75)).length() < 1e-5);
        let p = b.at(Pose::from_translation(Vec3::new(0.0, 0.0, 0.375)));
        assert!(p.lowest().abs() < 1e-5, "{}", p.lowest());
        let ray = Ray::new(Vec3::new(0.0, 0.0, 5.0), -Vec3::Z);
        let (t, n) = p.cast(&ray, 100.0).unwrap_or((0.0, Vec3::ZERO));
        assert!((t - 4.25).abs() < 1e-4, "{t}");
        assert!(n.z > 0.99);
        assert!(p.surface_distance(Vec3::new(0.0, 0.0, 0.75)) < 1e-4);
    }

    #[test]
    fn lathe_and_tube_make_valid_meshes() {
        let cup = lathe(
            &[
                (0.0, 0.0),
                (0.04, 0.0),
                (0.04, 0.1),
                (0.035, 0.1),
                (0.035, 0.01),
                (0.0, 0.01),
            ],
            24,
        );
        assert!(cup.is_some());
        let path: Vec<Vec3> = (0..9)
            .map(|i| {
                let a = -FRAC_PI_2 + std::f32::consts::PI * i as f32 / 8.0;
                Vec3::new(0.04 + 0.02 * a.cos(), 0.0, 0.05 + 0.02 * a.sin())
            })
            .collect();
        assert!(tube(&path, 0.005, 10).is_some());
    }

    #[test]
    fn random_rotations_are_unit_and_vary() {
        let mut r = flow_core::seed::rng(1);
        let a = random_rotation(&mut r);
        let b = random_rotation(&mut r);
        assert!((a.length() - 1.0).abs() < 1e-5);
        assert!(a.angle_between(b) > 1e-3);
    }
}
