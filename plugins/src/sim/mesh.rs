//! Procedural triangle meshes of the four pipe-fitting classes.
//!
//! Every part is a hollow tube swept along a path: an outer wall, an inner wall
//! (the bore, wall about 2 mm) and annular end faces, so open ends show the bore.
//! Each model also carries convex hulls of its outer wall, used for placement and
//! interpenetration checks (they enclose the mesh's solid, bore included), and can
//! build closed envelopes of its outer wall ([`Model::envelopes`]) for checks that must
//! not share the hulls.

use std::f32::consts::{FRAC_PI_2, FRAC_PI_6, PI, TAU};

use parry3d::math::{Mat3, Vec3};
use parry3d::shape::{ConvexPolyhedron, TriMesh, TriMeshFlags};
use rand::Rng;

/// Class names, in class-index order.
pub const CLASSES: [&str; 4] = ["tee", "elbow", "straight", "threaded"];

/// Vertices around every ring.
const SIDES: usize = 24;
/// Nominal outer diameter of the tubes, metres.
const DIAMETER: f32 = 0.021;
/// Nominal wall thickness, metres.
const WALL: f32 = 0.002;

/// The four classes of pipe fittings.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Class {
    /// T-junction: a run with a branch at right angles.
    Tee,
    /// 90° bend.
    Elbow,
    /// Plain straight tube.
    Straight,
    /// Short tube with a ridged thread and a hex or round collar at one end.
    Threaded,
}

impl Class {
    /// All classes, in class-index order.
    pub const ALL: [Class; 4] = [Class::Tee, Class::Elbow, Class::Straight, Class::Threaded];

    /// Index into [`CLASSES`].
    pub fn index(self) -> usize {
        self as usize
    }

    /// The class name.
    pub fn name(self) -> &'static str {
        CLASSES[self.index()]
    }
}

/// A resting orientation: the rotation from model to world (z up) before the yaw.
#[derive(Clone, Copy, Debug)]
pub struct StableSide {
    /// Relative probability of this side.
    pub weight: f32,
    /// Model-to-world rotation.
    pub rotation: Mat3,
}

/// One sampled object model: mesh, collision hulls, extents and resting sides.
#[derive(Clone)]
pub struct Model {
    /// The class.
    pub class: Class,
    /// The closed triangle mesh, faces outward from the material (model frame, metres).
    pub mesh: TriMesh,
    /// Convex hulls that together enclose the solid (model frame).
    pub hulls: Vec<ConvexPolyhedron>,
    /// Model-frame bounding box, minimum corner.
    pub aabb_min: Vec3,
    /// Model-frame bounding box, maximum corner.
    pub aabb_max: Vec3,
    /// Orientations it can rest in.
    pub sides: Vec<StableSide>,
    /// Per swept piece, the first vertex index of each outer-wall ring, in path order.
    pub outer_rings: Vec<Vec<u32>>,
}

impl Model {
    /// One closed, outward-oriented mesh per swept piece: the outer wall with both
    /// end rings capped flat, so the bore counts as solid (as for the hulls). Built
    /// from the rendered outer-wall vertices, with pseudo-normals for containment
    /// tests (`solid = true` queries); the part's solid is their union.
    pub fn envelopes(&self) -> Vec<TriMesh> {
        let all = self.mesh.vertices();
        let n = SIDES as u32;
        self.outer_rings
            .iter()
            .filter_map(|rings| {
                if rings.len() < 2 {
                    return None;
                }
                let mut vertices = Vec::with_capacity(rings.len() * SIDES + 2);
                for &r in rings {
                    vertices.extend_from_slice(all.get(r as usize..(r + n) as usize)?);
                }
                let centre = |ring: &[Vec3]| ring.iter().copied().sum::<Vec3>() / SIDES as f32;
                let end = (rings.len() as u32 - 1) * n;
                let caps = [
                    centre(&vertices[..SIDES]),
                    centre(&vertices[end as usize..]),
                ];
                let (bottom, top) = (vertices.len() as u32, vertices.len() as u32 + 1);
                vertices.extend(caps);
                let mut indices = Vec::new();
                for w in 0..rings.len() as u32 - 1 {
                    let (a, b) = (w * n, (w + 1) * n);
                    for k in 0..n {
                        let k1 = (k + 1) % n;
                        indices.push([a + k, b + k1, b + k]);
                        indices.push([a + k, a + k1, b + k1]);
                    }
                }
                for k in 0..n {
                    let k1 = (k + 1) % n;
                    indices.push([bottom, k1, k]);
                    indices.push([top, end + k, end + k1]);
                }
                // Flip all faces if the rings' handedness made them face inwards.
                let volume: f32 = indices
                    .iter()
                    .map(|t| {
                        let [a, b, c] = t.map(|i| vertices[i as usize]);
                        a.dot(b.cross(c))
                    })
                    .sum();
                if volume < 0.0 {
                    for t in &mut indices {
                        t.swap(1, 2);
                    }
                }
                TriMesh::with_flags(
                    vertices,
                    indices,
                    TriMeshFlags::ORIENTED | TriMeshFlags::HALF_EDGE_TOPOLOGY,
                )
                .ok()
            })
            .collect()
    }
}

/// Radius profile of a ring.
#[derive(Clone, Copy)]
enum Profile {
    /// Circle of this radius.
    Circle(f32),
    /// Hexagon with this half across-flats distance (vertices at 0°, 60°, ...).
    Hex(f32),
}

impl Profile {
    fn radius(self, angle: f32) -> f32 {
        match self {
            Profile::Circle(r) => r,
            Profile::Hex(h) => {
                let a = angle.rem_euclid(PI / 3.0) - FRAC_PI_6;
                h / a.cos()
            }
        }
    }
}

/// A cross-section of a swept part.
#[derive(Clone, Copy)]
struct Station {
    /// Centre.
    c: Vec3,
    /// Unit vector of the ring's angle 0 (perpendicular to the path).
    n: Vec3,
    /// Unit vector of the ring's angle 90°.
    b: Vec3,
    outer: Profile,
    inner: f32,
}

#[derive(Default)]
struct Builder {
    vertices: Vec<Vec3>,
    indices: Vec<[u32; 3]>,
    hulls: Vec<ConvexPolyhedron>,
    outer_rings: Vec<Vec<u32>>,
}

impl Builder {
    fn ring(&mut self, s: &Station, profile: Profile) -> u32 {
        let start = self.vertices.len() as u32;
        for k in 0..SIDES {
            let a = TAU * k as f32 / SIDES as f32;
            let r = profile.radius(a);
            self.vertices
                .push(s.c + r * (a.cos() * s.n + a.sin() * s.b));
        }
        start
    }

    fn strip(&mut self, a: u32, b: u32) {
        let n = SIDES as u32;
        for k in 0..n {
            let k1 = (k + 1) % n;
            self.indices.push([a + k, b + k1, b + k]);
            self.indices.push([a + k, a + k1, b + k1]);
        }
    }

    /// Sweeps a hollow part through `stations`; `one_hull` makes a single hull of
    /// the whole outer wall (straight parts), else one hull per segment.
    fn part(&mut self, stations: &[Station], one_hull: bool) {
        let outer: Vec<u32> = stations.iter().map(|s| self.ring(s, s.outer)).collect();
        self.outer_rings.push(outer.clone());
        let inner: Vec<u32> = stations
            .iter()
            .map(|s| self.ring(s, Profile::Circle(s.inner)))
            .collect();
        for w in 0..stations.len() - 1 {
            self.strip(outer[w], outer[w + 1]);
            self.strip(inner[w + 1], inner[w]);
        }
        let last = stations.len() - 1;
        self.strip(inner[0], outer[0]);
        self.strip(outer[last], inner[last]);
        let ring_points = |i: usize| {
            let s = outer[i] as usize;
            self.vertices[s..s + SIDES].to_vec()
        };
        if one_hull {
            let pts: Vec<Vec3> = (0..stations.len()).flat_map(ring_points).collect();
            self.hulls.extend(ConvexPolyhedron::from_convex_hull(&pts));
        } else {
            for w in 0..last {
                let mut pts = ring_points(w);
                pts.extend(ring_points(w + 1));
                self.hulls.extend(ConvexPolyhedron::from_convex_hull(&pts));
            }
        }
    }

    fn finish(self, class: Class, sides: Vec<StableSide>) -> Model {
        let mut lo = Vec3::splat(f32::MAX);
        let mut hi = Vec3::splat(f32::MIN);
        for v in &self.vertices {
            lo = lo.min(*v);
            hi = hi.max(*v);
        }
        // Index ranges are built by construction, so the mesh is always valid.
        let mesh = TriMesh::new(self.vertices, self.indices)
            .unwrap_or_else(|e| unreachable!("procedural mesh is valid: {e:?}"));
        Model {
            class,
            mesh,
            hulls: self.hulls,
            aabb_min: lo,
            aabb_max: hi,
            sides,
            outer_rings: self.outer_rings,
        }
    }
}

/// A straight run of stations along `axis` from `from` over `length`.
fn straight_stations(from: Vec3, axis: Vec3, n: Vec3, length: f32, r: f32) -> [Station; 2] {
    let b = axis.cross(n);
    let s = |c| Station {
        c,
        n,
        b,
        outer: Profile::Circle(r),
        inner: r - WALL,
    };
    [s(from), s(from + axis * length)]
}

fn rot_x(a: f32) -> Mat3 {
    Mat3::from_rotation_x(a)
}

fn rot_y(a: f32) -> Mat3 {
    Mat3::from_rotation_y(a)
}

/// Samples a model of `class` with sizes varied by ±10 %.
pub fn sample(class: Class, rng: &mut impl Rng) -> Model {
    let scale = rng.random_range(0.9f32..1.1);
    let r = DIAMETER * scale / 2.0;
    let mut b = Builder::default();
    match class {
        Class::Straight => {
            let len = rng.random_range(0.06f32..0.09);
            b.part(
                &straight_stations(Vec3::new(0.0, 0.0, -len / 2.0), Vec3::Z, Vec3::X, len, r),
                true,
            );
            let sides = (0..4)
                .map(|k| StableSide {
                    weight: 1.0,
                    rotation: rot_y(FRAC_PI_2) * Mat3::from_rotation_z(k as f32 * 0.4),
                })
                .collect();
            b.finish(class, sides)
        }
        Class::Tee => {
            let half = rng.random_range(0.030f32..0.036) * scale;
            let branch = rng.random_range(0.030f32..0.040) * scale;
            b.part(
                &straight_stations(Vec3::new(-half, 0.0, 0.0), Vec3::X, Vec3::Z, 2.0 * half, r),
                true,
            );
            b.part(
                &straight_stations(Vec3::ZERO, Vec3::Y, Vec3::Z, branch, r),
                true,
            );
            let sides = vec![
                StableSide {
                    weight: 0.7,
                    rotation: Mat3::IDENTITY,
                },
                StableSide {
                    weight: 0.3,
                    rotation: rot_x(FRAC_PI_2),
                },
            ];
            b.finish(class, sides)
        }
        Class::Elbow => {
            let bend = 0.8 * 2.0 * r;
            let legs = [
                rng.random_range(0.032f32..0.040) * scale,
                rng.random_range(0.032f32..0.040) * scale,
            ];
            // Arc about the origin in the x-y plane from angle 0 to 90°.
            let arc_n = 12;
            let mut st = Vec::new();
            let at = |a: f32, c: Vec3| {
                let t = Vec3::new(-a.sin(), a.cos(), 0.0);
                Station {
                    c,
                    n: Vec3::Z,
                    b: t.cross(Vec3::Z),
                    outer: Profile::Circle(r),
                    inner: r - WALL,
                }
            };
            let p0 = Vec3::new(bend, 0.0, 0.0);
            st.push(at(0.0, p0 - Vec3::Y * (legs[0] - bend)));
            for i in 0..=arc_n {
                let a = FRAC_PI_2 * i as f32 / arc_n as f32;
                st.push(at(a, Vec3::new(bend * a.cos(), bend * a.sin(), 0.0)));
            }
            let p1 = Vec3::new(0.0, bend, 0.0);
            st.push(at(FRAC_PI_2, p1 - Vec3::X * (legs[1] - bend)));
            b.part(&st, false);
            let sides = vec![
                StableSide {
                    weight: 1.0,
                    rotation: Mat3::IDENTITY,
                },
                StableSide {
                    weight: 1.0,
                    rotation: rot_x(PI),
                },
            ];
            b.finish(class, sides)
        }
        Class::Threaded => {
            let total = rng.random_range(0.040f32..0.050) * scale;
            let collar_len = rng.random_range(0.009f32..0.012) * scale;
            let hex = rng.random_bool(0.7);
            let flats = 1.3 * 2.0 * r;
            let pitch = 0.0018;
            let depth = 0.0005;
            let tube_len = total - collar_len;
            let z0 = -total / 2.0;
            let mut st = Vec::new();
            let n_half = ((tube_len / pitch) * 2.0).floor() as usize;
            for i in 0..=n_half {
                let z = z0 + tube_len * i as f32 / n_half as f32;
                let rr = if i % 2 == 0 { r } else { r - depth };
                st.push(Station {
                    c: Vec3::new(0.0, 0.0, z),
                    n: Vec3::X,
                    b: Vec3::Y,
                    outer: Profile::Circle(rr),
                    inner: r - WALL,
                });
            }
            b.part(&st, true);
            let outer = if hex {
                Profile::Hex(flats / 2.0)
            } else {
                Profile::Circle(flats / 2.0)
            };
            let collar: Vec<Station> = [z0 + tube_len, z0 + total]
                .iter()
                .map(|&z| Station {
                    c: Vec3::new(0.0, 0.0, z),
                    n: Vec3::X,
                    b: Vec3::Y,
                    outer,
                    inner: r - WALL,
                })
                .collect();
            b.part(&collar, true);
            // Lying: rests on a collar flat and the far tube end, tilted up to the collar.
            let tilt = ((flats / 2.0 - r) / total).atan();
            let lying = rot_y(-tilt) * rot_y(FRAC_PI_2) * Mat3::from_rotation_z(FRAC_PI_6);
            let sides = vec![
                StableSide {
                    weight: 0.75,
                    rotation: lying,
                },
                StableSide {
                    weight: 0.25,
                    rotation: rot_x(PI),
                },
            ];
            b.finish(class, sides)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flow_core::seed::rng;

    #[test]
    fn models_have_plausible_extents() {
        let mut r = rng(3);
        for class in Class::ALL {
            let m = sample(class, &mut r);
            let e = m.aabb_max - m.aabb_min;
            assert!(e.min_element() > 0.017, "{class:?} {e}");
            assert!(e.max_element() < 0.1, "{class:?} {e}");
            assert!(!m.hulls.is_empty());
            assert!(!m.sides.is_empty());
        }
    }

    /// Signed volume of a closed mesh: positive when its faces point outward.
    fn volume(m: &TriMesh) -> f32 {
        let v = m.vertices();
        m.indices()
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| v[i as usize]);
                a.dot(b.cross(c)) / 6.0
            })
            .sum()
    }

    #[test]
    fn meshes_face_outward_and_envelopes_fill_the_bore() {
        use parry3d::query::PointQuery;
        let mut r = rng(4);
        for class in Class::ALL {
            let m = sample(class, &mut r);
            let envelopes = m.envelopes();
            assert_eq!(envelopes.len(), m.outer_rings.len(), "{class:?}");
            let material = volume(&m.mesh);
            let filled: f32 = envelopes.iter().map(volume).sum();
            // The wall is 2 mm of a ~10 mm radius: the material is 30-45 % of the filled tube.
            assert!(
                material > 0.0 && filled > 0.0,
                "{class:?}: {material} {filled}"
            );
            assert!((0.3..0.45).contains(&(material / filled)), "{class:?}");
            for e in &envelopes {
                assert!(e.topology().is_some(), "{class:?}: envelope not closed");
            }
        }
        // A straight tube's envelope: its axis inside, 1 mm past the wall outside.
        let m = sample(Class::Straight, &mut r);
        let e = &m.envelopes()[0];
        let outer = m.aabb_max.x;
        assert!(e.contains_local_point(Vec3::ZERO));
        assert!(e.contains_local_point(Vec3::new(outer - 0.001, 0.0, 0.0)));
        assert!(!e.contains_local_point(Vec3::new(outer + 0.001, 0.0, 0.0)));
        assert!(!e.contains_local_point(Vec3::new(0.0, 0.0, m.aabb_max.z + 0.001)));
    }
}
