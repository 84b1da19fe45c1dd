//! The bin, the table and drop-until-contact placement of the parts.
//!
//! World frame: z up, the bin's inner floor at z = 0, the bin centred on the origin
//! with its long side along x.

use std::f32::consts::TAU;

use parry3d::math::{Mat3, Pose, Rot3 as Quat, Vec3};
use parry3d::query::{ShapeCastOptions, cast_shapes, contact};
use parry3d::shape::{Cuboid, Shape};
use rand::Rng;
use rand_distr_free::normal;

use super::mesh::{self, Class, Model};

/// Inner size of the bin (x, y, height), metres.
pub const BIN_INNER: [f32; 3] = [0.303, 0.208, 0.082];
/// Thickness of the bin's walls, metres.
pub const BIN_WALL: f32 = 0.005;
/// Thickness of the bin's floor (the table lies this far below the bin floor), metres.
pub const BIN_FLOOR: f32 = 0.006;
/// Largest interpenetration accepted by placement, metres.
pub const MAX_PENETRATION: f32 = 0.001;

/// How the parts lie in the bin.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Stacking {
    /// 4–8 parts on the floor, none touching.
    Separated,
    /// 6–10 parts dropped in a tight area, touching and partly overlapping.
    Piled,
    /// 10–16 parts lying on top of each other.
    Arbitrary,
    /// One of the three above, drawn per scene.
    Mixed,
}

impl Stacking {
    /// The condition's name (the sequence name of its frames).
    pub fn name(self) -> &'static str {
        match self {
            Stacking::Separated => "separated",
            Stacking::Piled => "piled",
            Stacking::Arbitrary => "arbitrary",
            Stacking::Mixed => "mixed",
        }
    }

    /// Inclusive range of the number of parts.
    pub fn count_range(self) -> (usize, usize) {
        match self {
            Stacking::Separated => (4, 8),
            Stacking::Piled => (6, 10),
            Stacking::Arbitrary | Stacking::Mixed => (10, 16),
        }
    }
}

/// One part at its resting pose.
#[derive(Clone)]
pub struct Placed {
    /// The part's model.
    pub model: Model,
    /// Model-to-world rotation.
    pub rotation: Mat3,
    /// Model-to-world translation, metres.
    pub translation: Vec3,
}

impl Placed {
    /// The model-to-world pose.
    pub fn pose(&self) -> Pose {
        Pose::from_parts(self.translation, Quat::from_mat3(&self.rotation))
    }

    /// Lowest z of the mesh in the world.
    pub fn lowest(&self) -> f32 {
        lowest(&self.model, self.rotation) + self.translation.z
    }
}

/// A static box of the scene (bin floor, walls, table).
#[derive(Clone)]
pub struct Slab {
    /// The box.
    pub shape: Cuboid,
    /// Its pose in the world.
    pub pose: Pose,
}

fn slab(lo: Vec3, hi: Vec3) -> Slab {
    Slab {
        shape: Cuboid::new((hi - lo) / 2.0),
        pose: Pose::from_translation((hi + lo) / 2.0),
    }
}

/// A generated scene: static boxes and placed parts.
#[derive(Clone)]
pub struct Scene {
    /// Bin floor, walls and table.
    pub slabs: Vec<Slab>,
    /// The parts, in placement order (their instance ids).
    pub parts: Vec<Placed>,
}

/// Lowest z of the model's vertices after `rotation`.
fn lowest(model: &Model, rotation: Mat3) -> f32 {
    model
        .mesh
        .vertices()
        .iter()
        .map(|v| (rotation * *v).z)
        .fold(f32::MAX, f32::min)
}

/// Axis-aligned extent of the rotated model, (min, max).
fn rotated_bounds(model: &Model, rotation: Mat3) -> (Vec3, Vec3) {
    let mut lo = Vec3::splat(f32::MAX);
    let mut hi = Vec3::splat(f32::MIN);
    for v in model.mesh.vertices() {
        let w = rotation * *v;
        lo = lo.min(w);
        hi = hi.max(w);
    }
    (lo, hi)
}

/// The bin and the table; the table edge may cut through the view on one side.
fn statics(rng: &mut impl Rng) -> Vec<Slab> {
    let [ix, iy, h] = BIN_INNER.map(|v| v / 2.0);
    let h = h * 2.0;
    let (ox, oy) = (ix + BIN_WALL, iy + BIN_WALL);
    let base = -BIN_FLOOR;
    let mut table = [-1.5f32, 1.5, -1.5, 1.5];
    if rng.random_bool(0.5) {
        let side = rng.random_range(0..4usize);
        let reach = if side < 2 { ox } else { oy };
        let edge = reach + rng.random_range(0.01f32..0.12);
        table[side] = if side % 2 == 0 { -edge } else { edge };
    }
    vec![
        slab(Vec3::new(-ix, -iy, base), Vec3::new(ix, iy, 0.0)),
        slab(Vec3::new(-ox, -oy, base), Vec3::new(-ix, oy, h)),
        slab(Vec3::new(ix, -oy, base), Vec3::new(ox, oy, h)),
        slab(Vec3::new(-ix, -oy, base), Vec3::new(ix, -iy, h)),
        slab(Vec3::new(-ix, iy, base), Vec3::new(ix, oy, h)),
        slab(
            Vec3::new(table[0], table[2], base - 0.03),
            Vec3::new(table[1], table[3], base),
        ),
    ]
}

/// Distance the part at (`rotation`, `t`) can fall before touching `other`, up to `max`.
fn fall_onto(model: &Model, rotation: Mat3, t: Vec3, other: &Placed, max: f32) -> f32 {
    let pose = Pose::from_parts(t, Quat::from_mat3(&rotation));
    let other_pose = other.pose();
    let mut best = max;
    for h1 in &model.hulls {
        let a = h1.compute_aabb(&pose);
        for h2 in &other.model.hulls {
            let b = h2.compute_aabb(&other_pose);
            let overlap_xy = a.mins.x <= b.maxs.x
                && b.mins.x <= a.maxs.x
                && a.mins.y <= b.maxs.y
                && b.mins.y <= a.maxs.y;
            if !overlap_xy || b.maxs.z < a.mins.z - best {
                continue;
            }
            let opts = ShapeCastOptions::with_max_time_of_impact(best);
            if let Ok(Some(hit)) =
                cast_shapes(&pose, -Vec3::Z, h1, &other_pose, Vec3::ZERO, h2, opts)
            {
                best = best.min(hit.time_of_impact.max(0.0));
            }
        }
    }
    best
}

/// Signed distance between two placed parts' hulls: negative is penetration depth.
pub fn separation(a: &Placed, b: &Placed, prediction: f32) -> f32 {
    let (pa, pb) = (a.pose(), b.pose());
    let mut best = f32::MAX;
    for h1 in &a.model.hulls {
        for h2 in &b.model.hulls {
            // Both orders: GJK/EPA may miss a deep overlap in one of them.
            for c in [
                contact(&pa, h1, &pb, h2, prediction),
                contact(&pb, h2, &pa, h1, prediction),
            ]
            .into_iter()
            .flatten()
            .flatten()
            {
                best = best.min(c.dist);
            }
        }
    }
    best
}

/// Samples the class of the next part uniformly.
fn sample_class(rng: &mut impl Rng) -> Class {
    Class::ALL[rng.random_range(0..Class::ALL.len())]
}

fn choose_side(model: &Model, rng: &mut impl Rng) -> Mat3 {
    let total: f32 = model.sides.iter().map(|s| s.weight).sum();
    let mut x = rng.random_range(0.0..total);
    for s in &model.sides {
        if x < s.weight {
            return s.rotation;
        }
        x -= s.weight;
    }
    model.sides[0].rotation
}

/// Generates a scene of condition `stacking` (not `Mixed`).
pub fn generate(stacking: Stacking, rng: &mut impl Rng) -> Scene {
    let slabs = statics(rng);
    let (lo_n, hi_n) = stacking.count_range();
    let count = rng.random_range(lo_n..=hi_n);
    let [ix, iy, rim] = [BIN_INNER[0] / 2.0, BIN_INNER[1] / 2.0, BIN_INNER[2]];
    let margin = 0.002;
    let pile = Vec3::new(
        rng.random_range(-0.06f32..0.06),
        rng.random_range(-0.03f32..0.03),
        0.0,
    );
    let mut parts: Vec<Placed> = Vec::with_capacity(count);
    let mut attempts = 0;
    while parts.len() < count && attempts < 3000 {
        let model = mesh::sample(sample_class(rng), rng);
        for _ in 0..40 {
            attempts += 1;
            let yaw = rng.random_range(0.0..TAU);
            let rotation = Mat3::from_rotation_z(yaw) * choose_side(&model, rng);
            let (blo, bhi) = rotated_bounds(&model, rotation);
            let centre = -(blo + bhi) / 2.0;
            let xy = match stacking {
                Stacking::Separated | Stacking::Mixed => {
                    Vec3::new(rng.random_range(-ix..ix), rng.random_range(-iy..iy), 0.0)
                }
                Stacking::Piled => pile + Vec3::new(normal(rng) * 0.03, normal(rng) * 0.025, 0.0),
                Stacking::Arbitrary => Vec3::new(normal(rng) * 0.05, normal(rng) * 0.035, 0.0),
            };
            let t_xy = Vec3::new(xy.x + centre.x, xy.y + centre.y, 0.0);
            let inside = t_xy.x + blo.x >= -ix + margin
                && t_xy.x + bhi.x <= ix - margin
                && t_xy.y + blo.y >= -iy + margin
                && t_xy.y + bhi.y <= iy - margin;
            if !inside {
                continue;
            }
            let top = parts
                .iter()
                .map(|p| {
                    let (_, h) = rotated_bounds(&p.model, p.rotation);
                    h.z + p.translation.z
                })
                .fold(0.0f32, f32::max);
            let start = top + 0.01 - blo.z;
            let mut t = Vec3::new(t_xy.x, t_xy.y, start);
            let mut fall = start + blo.z;
            for p in &parts {
                fall = fall_onto(&model, rotation, t, p, fall);
            }
            t.z -= fall;
            let mut candidate = Placed {
                model: model.clone(),
                rotation,
                translation: t,
            };
            // Conservative advancement closes any gap the cast left: moving down by
            // the current clearance can never interpenetrate.
            let mut resting = false;
            for _ in 0..30 {
                let gap = parts
                    .iter()
                    .map(|p| separation(&candidate, p, 0.02))
                    .fold(candidate.lowest(), f32::min);
                if gap <= 0.0003 {
                    resting = true;
                    break;
                }
                candidate.translation.z -= gap;
            }
            if !resting || candidate.translation.z + bhi.z > rim {
                continue;
            }
            let need = if stacking == Stacking::Separated {
                0.004
            } else {
                -MAX_PENETRATION
            };
            let ok = parts
                .iter()
                .all(|p| separation(&candidate, p, 0.05) >= need);
            if ok {
                parts.push(candidate);
                break;
            }
        }
    }
    Scene { slabs, parts }
}

/// Tiny normal sampler (Box–Muller), so no extra crate is needed.
mod rand_distr_free {
    use rand::Rng;

    /// A standard normal sample.
    pub fn normal(rng: &mut impl Rng) -> f32 {
        let u1: f32 = rng.random_range(f32::EPSILON..1.0);
        let u2: f32 = rng.random();
        (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flow_core::seed::rng;

    fn check(stacking: Stacking, seed: u64) -> (f32, f32) {
        let s = generate(stacking, &mut rng(seed));
        let (lo, hi) = stacking.count_range();
        assert!(
            (lo..=hi).contains(&s.parts.len()),
            "{stacking:?}: {} parts",
            s.parts.len()
        );
        let mut worst_pen = 0.0f32;
        let mut worst_float = 0.0f32;
        for (i, a) in s.parts.iter().enumerate() {
            let mut support = a.lowest();
            for (j, b) in s.parts.iter().enumerate() {
                if i != j {
                    let d = separation(a, b, 0.05);
                    support = support.min(d.max(0.0));
                    worst_pen = worst_pen.max(-d);
                    if stacking == Stacking::Separated {
                        assert!(d > 0.003, "separated parts {i} and {j} at {d}");
                    }
                }
            }
            worst_float = worst_float.max(support);
            assert!(a.lowest() > -0.001, "part {i} below the floor");
        }
        assert!(
            worst_pen <= MAX_PENETRATION,
            "{stacking:?}: penetration {worst_pen}"
        );
        assert!(
            worst_float <= 0.001,
            "{stacking:?}: floating by {worst_float}"
        );
        (worst_pen, worst_float)
    }

    #[test]
    fn parts_rest_without_interpenetration_and_counts_are_in_range() {
        for (k, st) in [Stacking::Separated, Stacking::Piled, Stacking::Arbitrary]
            .into_iter()
            .enumerate()
        {
            let (pen, float) = check(st, 11 + k as u64);
            eprintln!("{st:?}: max penetration {pen:.5} m, max gap {float:.5} m");
        }
    }

    #[test]
    #[ignore = "slow: many scenes"]
    fn many_scenes_rest_physically() {
        for seed in 0..20 {
            for st in [Stacking::Separated, Stacking::Piled, Stacking::Arbitrary] {
                check(st, seed);
            }
        }
    }
}
