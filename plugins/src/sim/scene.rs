//! The bin, the table and drop-until-contact placement of the parts.
//!
//! World frame: z up, the bin's inner floor at z = 0, the bin centred on the origin
//! with its long side along x.

use std::f32::consts::TAU;

use parry3d::bounding_volume::Aabb;
use parry3d::math::{Mat3, Pose, Rot3 as Quat, Vec3};
use parry3d::query::{ShapeCastOptions, cast_shapes, contact};
use parry3d::shape::{ConvexPolyhedron, Cuboid, Shape};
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

/// Placement queries run in centimetres. parry's GJK tolerances are absolute (squared
/// lengths, areas and volumes against one epsilon) and assume shapes about a unit
/// across; in metres the millimetre features of these parts fall below them, so points
/// 1.3 mm outside a hull test inside and contact distances come out millimetres off,
/// both ways (parts found 7 mm deep in one another or 7 mm above their support).
const QUERY_SCALE: f32 = 100.0;

/// A part's collision hulls and pose in query units (see [`QUERY_SCALE`]).
struct Collider {
    hulls: Vec<ConvexPolyhedron>,
    pose: Pose,
    /// Each hull's bounding box at `pose`, query units.
    boxes: Vec<Aabb>,
}

/// Distance between two boxes (0 when they overlap), in their units.
fn box_gap(a: &Aabb, b: &Aabb) -> f32 {
    (a.mins - b.maxs)
        .max(b.mins - a.maxs)
        .max(Vec3::ZERO)
        .length()
}

impl Collider {
    /// `model`'s hulls, scaled to query units, at (`rotation`, `t`) (metres).
    fn new(model: &Model, rotation: Mat3, t: Vec3) -> Collider {
        let hulls = model
            .hulls
            .iter()
            .filter_map(|h| h.clone().scaled(Vec3::splat(QUERY_SCALE)))
            .collect();
        let mut c = Collider {
            hulls,
            pose: Pose::IDENTITY,
            boxes: Vec::new(),
        };
        c.place(rotation, t);
        c
    }

    /// Moves the collider to (`rotation`, `t`) (metres).
    fn place(&mut self, rotation: Mat3, t: Vec3) {
        self.pose = Pose::from_parts(t * QUERY_SCALE, Quat::from_mat3(&rotation));
        self.boxes = self
            .hulls
            .iter()
            .map(|h| h.compute_aabb(&self.pose))
            .collect();
    }

    /// Distance this part can fall before touching `other`, up to `max`, metres.
    fn fall_onto(&self, other: &Collider, max: f32) -> f32 {
        let mut best = max * QUERY_SCALE;
        for (h1, a) in self.hulls.iter().zip(&self.boxes) {
            for (h2, b) in other.hulls.iter().zip(&other.boxes) {
                let overlap_xy = a.mins.x <= b.maxs.x
                    && b.mins.x <= a.maxs.x
                    && a.mins.y <= b.maxs.y
                    && b.mins.y <= a.maxs.y;
                if !overlap_xy || b.maxs.z < a.mins.z - best {
                    continue;
                }
                let opts = ShapeCastOptions::with_max_time_of_impact(best);
                if let Ok(Some(hit)) =
                    cast_shapes(&self.pose, -Vec3::Z, h1, &other.pose, Vec3::ZERO, h2, opts)
                {
                    best = best.min(hit.time_of_impact.max(0.0));
                }
            }
        }
        best / QUERY_SCALE
    }

    /// Signed distance between the two parts' hulls, metres: negative is penetration
    /// depth; `prediction` (metres) bounds the distances reported exactly.
    fn separation(&self, other: &Collider, prediction: f32) -> f32 {
        let (pa, pb) = (&self.pose, &other.pose);
        let prediction = prediction * QUERY_SCALE;
        let mut best = f32::MAX;
        for (h1, a) in self.hulls.iter().zip(&self.boxes) {
            for (h2, b) in other.hulls.iter().zip(&other.boxes) {
                // Hulls whose boxes lie beyond `prediction` (with a margin far above
                // GJK's error) report no contact: skipped, the result is the same.
                if box_gap(a, b) > prediction + 0.01 {
                    continue;
                }
                // Both orders: GJK/EPA may miss a deep overlap in one of them.
                for c in [
                    contact(pa, h1, pb, h2, prediction),
                    contact(pb, h2, pa, h1, prediction),
                ]
                .into_iter()
                .flatten()
                .flatten()
                {
                    best = best.min(c.dist);
                }
            }
        }
        best / QUERY_SCALE
    }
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
    let mut placed: Vec<Collider> = Vec::with_capacity(count);
    // Top (world z) of each placed part's rotated mesh.
    let mut tops: Vec<f32> = Vec::with_capacity(count);
    let mut attempts = 0;
    while parts.len() < count && attempts < 3000 {
        let model = mesh::sample(sample_class(rng), rng);
        let mut collider = Collider::new(&model, Mat3::IDENTITY, Vec3::ZERO);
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
            let top = tops.iter().copied().fold(0.0f32, f32::max);
            let start = top + 0.01 - blo.z;
            let mut t = Vec3::new(t_xy.x, t_xy.y, start);
            let mut fall = start + blo.z;
            collider.place(rotation, t);
            for p in &placed {
                fall = collider.fall_onto(p, fall);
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
                collider.place(rotation, candidate.translation);
                let gap = placed
                    .iter()
                    .map(|p| collider.separation(p, 0.02))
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
            let ok = placed.iter().all(|p| collider.separation(p, 0.05) >= need);
            if ok {
                tops.push(bhi.z + candidate.translation.z);
                parts.push(candidate);
                placed.push(collider);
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
    //! The physical rule checked independently of placement: no hulls, no GJK/EPA,
    //! only the rendered outer walls ([`Model::envelopes`]) and dense samples of them.

    use super::*;
    use flow_core::seed::rng;
    use parry3d::bounding_volume::{Aabb, BoundingVolume};
    use parry3d::query::PointQuery;
    use parry3d::shape::TriMesh;
    use std::time::Instant;

    /// Largest spacing of the surface samples, metres.
    const SPACING: f32 = 0.0015;
    /// How much a sampled gap may overstate the true one, metres. Every surface point
    /// lies within SPACING / sqrt 3 of a sample (vertices and edges are sampled, so
    /// sharp features are exact); off by that much between two curved surfaces of
    /// radius >= 9 mm the gap grows by at most (SPACING / sqrt 3)^2 / 9 mm = 0.08 mm.
    const SAMPLE_TOL: f32 = 0.0001;
    /// Numerical slack for the bin's floor, walls and rim, metres.
    const BIN_TOL: f32 = 0.0001;

    /// A placed part as a solid: its world-posed envelopes and samples of their surface.
    struct Solid {
        pose: Pose,
        envelopes: Vec<TriMesh>,
        aabb: Aabb,
        samples: Vec<Vec3>,
    }

    /// Points on triangle `t` at most `SPACING` from any of its points: the vertices,
    /// points along the edges, and the centroids of a longest-edge bisection.
    fn sample_triangle(t: [Vec3; 3], out: &mut Vec<Vec3>) {
        for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
            let n = ((b - a).length() / SPACING).ceil().max(1.0) as usize;
            out.extend((0..n).map(|k| a + (b - a) * (k as f32 / n as f32)));
        }
        let mut stack = vec![t];
        while let Some([a, b, c]) = stack.pop() {
            let edges = [(b - a).length(), (c - b).length(), (a - c).length()];
            let longest = edges.iter().copied().fold(0.0f32, f32::max);
            if longest <= SPACING {
                out.push((a + b + c) / 3.0);
                continue;
            }
            // Rotate so that the longest edge is (p, q), then split it.
            let [p, q, r] = if longest == edges[0] {
                [a, b, c]
            } else if longest == edges[1] {
                [b, c, a]
            } else {
                [c, a, b]
            };
            let m = (p + q) / 2.0;
            stack.push([p, m, r]);
            stack.push([m, q, r]);
        }
    }

    impl Solid {
        fn new(p: &Placed) -> Solid {
            let pose = p.pose();
            let envelopes = p.model.envelopes();
            assert_eq!(envelopes.len(), p.model.outer_rings.len(), "envelopes");
            let mut samples = Vec::new();
            for e in &envelopes {
                assert!(e.topology().is_some(), "envelope is not a closed manifold");
                for t in e.triangles() {
                    sample_triangle([t.a, t.b, t.c], &mut samples);
                }
            }
            for s in &mut samples {
                *s = pose * *s;
            }
            // Exact bounds: the samples include every vertex.
            let aabb = Aabb::from_points(samples.iter().copied());
            Solid {
                pose,
                envelopes,
                aabb,
                samples,
            }
        }

        /// How deep world point `w` lies inside the solid (0 outside): the largest
        /// distance to the surface of an envelope containing it (exact away from where
        /// envelopes overlap, a lower bound there).
        fn depth(&self, w: Vec3) -> f32 {
            let l = self.pose.inverse_transform_point(w);
            self.envelopes
                .iter()
                .map(|e| {
                    let proj = e.project_local_point(l, false);
                    if proj.is_inside {
                        (proj.point - l).length()
                    } else {
                        0.0
                    }
                })
                .fold(0.0, f32::max)
        }

        /// Distance from world point `w` to the solid (0 inside), or `max` if not nearer.
        fn distance(&self, w: Vec3, max: f32) -> f32 {
            let l = self.pose.inverse_transform_point(w);
            let mut best = max;
            for e in &self.envelopes {
                if let Some(proj) = e.project_local_point_with_max_dist(l, false, best) {
                    let d = if proj.is_inside {
                        0.0
                    } else {
                        (proj.point - l).length()
                    };
                    best = best.min(d);
                }
            }
            best
        }
    }

    fn aabb_gap(a: &Aabb, b: &Aabb) -> f32 {
        (a.mins - b.maxs)
            .max(b.mins - a.maxs)
            .max(Vec3::ZERO)
            .length()
    }

    fn aabb_point_gap(a: &Aabb, w: Vec3) -> f32 {
        (a.mins - w).max(w - a.maxs).max(Vec3::ZERO).length()
    }

    /// Worst figures of the physical rule over the scenes checked.
    #[derive(Default, Debug)]
    struct Worst {
        /// Deepest sample of one part inside another's solid, metres.
        penetration: f32,
        /// Largest support gap (to the floor, or to a part below the centre), metres.
        gap: f32,
        /// Closest approach of two separated parts, metres.
        separated: f32,
        samples: usize,
    }

    /// Records the formatted violation in `$out` unless the condition holds.
    macro_rules! ensure {
        ($out:expr, $cond:expr, $($msg:tt)*) => {
            let holds: bool = $cond;
            if !holds {
                $out.push(format!($($msg)*));
            }
        };
    }

    /// Checks the physical rule on scene `s` of condition `stacking` (see
    /// `parts_rest_physically`), adding its figures to `worst`; returns the violations.
    fn check(stacking: Stacking, s: &Scene, worst: &mut Worst) -> Vec<String> {
        let mut bad = Vec::new();
        let (lo, hi) = stacking.count_range();
        let n = s.parts.len();
        ensure!(bad, (lo..=hi).contains(&n), "{n} parts");
        let solids: Vec<Solid> = s.parts.iter().map(Solid::new).collect();
        let [ix, iy, rim] = [BIN_INNER[0] / 2.0, BIN_INNER[1] / 2.0, BIN_INNER[2]];
        for (i, a) in solids.iter().enumerate() {
            worst.samples += a.samples.len();
            let (lo, hi) = (a.aabb.mins, a.aabb.maxs);
            ensure!(
                bad,
                lo.z >= -BIN_TOL,
                "part {i} below the floor at {}",
                lo.z
            );
            ensure!(
                bad,
                hi.z <= rim + BIN_TOL,
                "part {i} above the rim at {}",
                hi.z
            );
            ensure!(
                bad,
                lo.x >= -ix - BIN_TOL && hi.x <= ix + BIN_TOL,
                "part {i} through an end wall ({}, {})",
                lo.x,
                hi.x
            );
            ensure!(
                bad,
                lo.y >= -iy - BIN_TOL && hi.y <= iy + BIN_TOL,
                "part {i} through a side wall ({}, {})",
                lo.y,
                hi.y
            );
            // Interpenetration: a's surface inside b's solid.
            for (j, b) in solids.iter().enumerate() {
                if i == j || !a.aabb.intersects(&b.aabb) {
                    continue;
                }
                let mut pen = 0.0f32;
                for &w in a
                    .samples
                    .iter()
                    .filter(|&&w| b.aabb.contains_local_point(w))
                {
                    let d = b.depth(w);
                    pen = pen.max(d);
                }
                ensure!(
                    bad,
                    pen <= MAX_PENETRATION,
                    "part {i} {pen} m deep inside part {j}"
                );
                worst.penetration = worst.penetration.max(pen);
            }
            // Support: the floor, or a part touched below a's centre.
            let floor = a.samples.iter().map(|w| w.z).fold(f32::MAX, f32::min);
            let mut gap = floor.max(0.0);
            let centre = a.aabb.center().z;
            for (j, b) in solids.iter().enumerate() {
                if i == j || aabb_gap(&a.aabb, &b.aabb) >= gap {
                    continue;
                }
                for &w in &a.samples {
                    if w.z <= centre && aabb_point_gap(&b.aabb, w) < gap {
                        gap = b.distance(w, gap);
                    }
                }
            }
            ensure!(
                bad,
                gap <= MAX_PENETRATION + SAMPLE_TOL,
                "part {i} floating {gap} m above its support"
            );
            worst.gap = worst.gap.max(gap);
            if stacking == Stacking::Separated {
                let mut near = f32::MAX;
                for (j, b) in solids.iter().enumerate() {
                    if i == j || aabb_gap(&a.aabb, &b.aabb) >= near {
                        continue;
                    }
                    for &w in &a.samples {
                        if aabb_point_gap(&b.aabb, w) < near {
                            near = b.distance(w, near);
                        }
                    }
                }
                ensure!(
                    bad,
                    near > MAX_PENETRATION,
                    "separated part {i} touches another ({near} m)"
                );
                worst.separated = worst.separated.min(near);
            }
        }
        bad
    }

    /// Checks every scene of `seeds` in each condition; fails listing the violations.
    fn run(seeds: std::ops::Range<u64>) {
        let mut failures = Vec::new();
        for st in [Stacking::Separated, Stacking::Piled, Stacking::Arbitrary] {
            let start = Instant::now();
            let mut worst = Worst {
                separated: f32::MAX,
                ..Worst::default()
            };
            let mut failed = 0;
            for seed in seeds.clone() {
                let scene = generate(st, &mut rng(seed));
                let bad = check(st, &scene, &mut worst);
                failed += usize::from(!bad.is_empty());
                failures.extend(bad.into_iter().map(|e| format!("{st:?} seed {seed}: {e}")));
            }
            let apart = if st == Stacking::Separated {
                format!(", closest parts {:.6} m", worst.separated)
            } else {
                String::new()
            };
            eprintln!(
                "{st:?}, {} scenes ({failed} failing): worst penetration {:.6} m, worst \
                 support gap {:.6} m{apart}; {} surface samples, {:.1} s",
                seeds.end - seeds.start,
                worst.penetration,
                worst.gap,
                worst.samples,
                start.elapsed().as_secs_f32()
            );
        }
        assert!(failures.is_empty(), "{}", failures.join("\n"));
    }

    /// The physical rule on a few scenes of each condition: no part deeper than 1 mm
    /// inside another, each within 1 mm (+ sampling slack) of the floor or of a part
    /// below its centre, none below the floor, through the walls or above the rim,
    /// and separated parts not touching; counts within the condition's range.
    #[test]
    fn parts_rest_physically() {
        run(0..5);
    }

    /// The same rule on 100 scenes of each condition.
    #[test]
    #[ignore = "slow: 300 scenes; run in release"]
    fn many_scenes_rest_physically() {
        run(0..100);
    }

    /// The check can fail: a part resting on another moved 3 mm down, or lifted 3 mm,
    /// is caught.
    #[test]
    fn sunk_or_lifted_parts_are_caught() {
        let st = Stacking::Arbitrary;
        let scene = generate(st, &mut rng(1));
        let mut worst = Worst::default();
        assert_eq!(check(st, &scene, &mut worst), Vec::<String>::new());
        // Sink a part lying on another; lift the last one (nothing was dropped on it).
        let Some(sunk) = scene.parts.iter().position(|p| p.lowest() > 0.005) else {
            panic!("no part rests on another");
        };
        let lifted = scene.parts.len() - 1;
        for (k, dz, what) in [(sunk, -0.003, "deep inside"), (lifted, 0.003, "floating")] {
            let mut moved = scene.clone();
            moved.parts[k].translation.z += dz;
            let bad = check(st, &moved, &mut worst);
            eprintln!("part {k} moved {dz} m: {bad:?}");
            assert!(bad.iter().any(|e| e.contains(what)), "{bad:?}");
        }
    }
}
