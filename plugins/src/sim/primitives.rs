//! `sim.primitives`: the artificial primitive-shape sets of a PointNet study (boxes,
//! cylinders, spheres) and clouds of the box-, cylinder- and sphere-like YCB objects.
//!
//! Sets (sequence = set name, one object per frame):
//! - `aps_clean`: the full-factorial grid of 591 shapes — 220 boxes with H, W, B in
//!   {1..10}, H ≥ W ≥ B; 190 cylinders with D in {0.5, 0.75, …, 5} × H in {1..10};
//!   181 spheres with D in {1, 1.05, …, 10}.
//! - `aps_error`: the same, each point then moved by a uniform amount in
//!   [−0.025, 0.025] per axis (after normalisation).
//! - `aps_val`: 200 random-size shapes per class (same ranges), clean.
//! - `ycb_similar`: 20 clouds per object from the 28 measured box, cylinder and sphere
//!   sizes of the YCB objects, each dimension varied by ±5 % (metres).
//!
//! Each cloud has `points` points sampled uniformly over the surface (or, with
//! `partial`, over the part visible from a random viewpoint), is randomly rotated, and
//! with `normalize` is scaled by the diagonal of its positive-shifted bounding box and
//! centred at its centroid. The truth box is the shape's exact box after the same
//! transform.

use flow_core::prelude::*;
use flow_core::seed::{frame_seed, rng};
use parry3d::math::{Mat3, Rot3, Vec3};
use rand::Rng;

use super::body::{random_rotation, rows};

/// Class names of `sim.primitives`, in class-index order.
pub const CLASSES: [&str; 3] = ["box", "cylinder", "sphere"];

/// The YCB objects of box, cylinder or sphere shape: id, name, class, sizes in mm
/// (box: H, W, B; cylinder: H, D; sphere: D).
pub const YCB28: [(&str, &str, usize, [f32; 3]); 28] = [
    ("003", "cracker_box", 0, [216.23, 149.82, 57.04]),
    ("004", "sugar_box", 0, [162.50, 82.58, 32.32]),
    ("008", "pudding_box", 0, [97.80, 79.34, 29.38]),
    ("009", "gelatin_box", 0, [73.70, 65.62, 23.73]),
    ("010", "potted_meat_can", 0, [80.16, 76.26, 39.73]),
    ("026", "sponge", 0, [95.09, 60.03, 14.20]),
    ("036", "wood_block", 0, [190.35, 80.52, 75.81]),
    ("061", "foam_brick", 0, [63.68, 54.29, 43.36]),
    ("077", "rubiks_cube", 0, [57.35, 48.56, 46.12]),
    ("001", "chips_can", 1, [237.27, 69.33, 0.0]),
    ("002", "master_chef_can", 1, [129.79, 96.09, 0.0]),
    ("005", "tomato_soup_can", 1, [92.34, 64.63, 0.0]),
    ("007", "tuna_fish_can", 1, [38.44, 80.25, 0.0]),
    ("019", "pitcher_base", 1, [226.75, 128.13, 0.0]),
    ("025", "mug", 1, [101.24, 84.78, 0.0]),
    ("040", "large_marker", 1, [103.09, 14.81, 0.0]),
    ("065", "a_cups", 1, [57.36, 43.53, 0.0]),
    ("012", "strawberry", 2, [48.52, 0.0, 0.0]),
    ("014", "lemon", 2, [63.59, 0.0, 0.0]),
    ("015", "peach", 2, [73.05, 0.0, 0.0]),
    ("017", "orange", 2, [74.81, 0.0, 0.0]),
    ("018", "plum", 2, [52.29, 0.0, 0.0]),
    ("054", "softball", 2, [97.03, 0.0, 0.0]),
    ("055", "baseball", 2, [75.46, 0.0, 0.0]),
    ("056", "tennis_ball", 2, [69.18, 0.0, 0.0]),
    ("057", "racquetball", 2, [60.41, 0.0, 0.0]),
    ("058", "golf_ball", 2, [47.36, 0.0, 0.0]),
    ("063", "a_marble", 2, [39.92, 0.0, 0.0]),
];

/// Clouds per YCB object in `ycb_similar`.
pub const YCB_CLOUDS: usize = 20;
/// Random shapes per class in `aps_val`.
pub const VAL_PER_CLASS: usize = 200;
/// Half width of the uniform per-axis error of `aps_error`.
pub const ERROR_HALF_WIDTH: f32 = 0.025;

/// Which set to generate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Set {
    /// The full-factorial grid of 591 shapes.
    ApsClean,
    /// The grid with uniform per-axis point errors.
    ApsError,
    /// 200 random-size shapes per class, clean.
    ApsVal,
    /// 20 clouds per YCB box, cylinder or sphere object, sizes varied ±5 %.
    YcbSimilar,
}

impl Set {
    /// The set's name (the sequence of its frames).
    pub fn name(self) -> &'static str {
        match self {
            Set::ApsClean => "aps_clean",
            Set::ApsError => "aps_error",
            Set::ApsVal => "aps_val",
            Set::YcbSimilar => "ycb_similar",
        }
    }
}

/// Parameters of `sim.primitives`.
#[derive(Clone, Debug, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PrimitivesParams {
    /// The set: `aps_clean`, `aps_error`, `aps_val` or `ycb_similar`.
    #[serde(default = "default_set")]
    pub set: Set,
    /// Points per cloud.
    #[serde(default = "default_points")]
    #[schemars(range(min = 1, max = 1000000))]
    pub points: usize,
    /// Keeps only the part of the surface visible from a random viewpoint.
    #[serde(default)]
    pub partial: bool,
    /// Scales by the diagonal of the positive-shifted bounding box and centres at the
    /// centroid; without it clouds keep the set's units (grid units, or metres for YCB)
    /// and are centred on the shape.
    #[serde(default = "default_normalize")]
    pub normalize: bool,
    /// Generates only this many frames, a seeded random subset of the set kept in set
    /// order; absent generates the whole set.
    #[serde(default)]
    #[schemars(range(min = 1, max = 1000000))]
    pub frames: Option<usize>,
    /// Overrides the seed derived from the graph seed.
    #[serde(default)]
    pub seed: Option<u64>,
}

fn default_set() -> Set {
    Set::ApsClean
}
fn default_points() -> usize {
    1000
}
fn default_normalize() -> bool {
    true
}

impl Default for PrimitivesParams {
    fn default() -> Self {
        PrimitivesParams {
            set: default_set(),
            points: default_points(),
            partial: false,
            normalize: default_normalize(),
            frames: None,
            seed: None,
        }
    }
}

impl Params for PrimitivesParams {}

/// A primitive shape, centred on the origin.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    /// A box with sides `h` (z), `w` (x), `b` (y).
    Box {
        /// Height.
        h: f32,
        /// Width.
        w: f32,
        /// Breadth.
        b: f32,
    },
    /// A cylinder of diameter `d` and height `h` (axis z).
    Cylinder {
        /// Diameter.
        d: f32,
        /// Height.
        h: f32,
    },
    /// A sphere of diameter `d`.
    Sphere {
        /// Diameter.
        d: f32,
    },
}

impl Shape {
    /// Class index into [`CLASSES`].
    pub fn class(self) -> usize {
        match self {
            Shape::Box { .. } => 0,
            Shape::Cylinder { .. } => 1,
            Shape::Sphere { .. } => 2,
        }
    }

    /// Full side lengths of the shape's box (x, y, z).
    pub fn extent(self) -> Vec3 {
        match self {
            Shape::Box { h, w, b } => Vec3::new(w, b, h),
            Shape::Cylinder { d, h } => Vec3::new(d, d, h),
            Shape::Sphere { d } => Vec3::splat(d),
        }
    }

    /// A uniformly distributed surface point and its outward normal.
    pub fn sample(self, rng: &mut impl Rng) -> (Vec3, Vec3) {
        let mut u = || rng.random_range(-1.0f32..1.0);
        match self {
            Shape::Box { .. } => {
                let e = self.extent() / 2.0;
                let areas = [e.y * e.z, e.x * e.z, e.x * e.y];
                let total: f32 = areas.iter().sum();
                let pick = (u() + 1.0) / 2.0 * total;
                let axis = if pick < areas[0] {
                    0
                } else if pick < areas[0] + areas[1] {
                    1
                } else {
                    2
                };
                let side = if u() < 0.0 { -1.0 } else { 1.0 };
                let mut p = Vec3::new(u() * e.x, u() * e.y, u() * e.z);
                p[axis] = side * e[axis];
                let mut n = Vec3::ZERO;
                n[axis] = side;
                (p, n)
            }
            Shape::Cylinder { d, h } => {
                let r = d / 2.0;
                let side = d * h;
                let caps = r * d;
                let a = (u() + 1.0) * std::f32::consts::PI;
                if (u() + 1.0) / 2.0 * (side + caps) < side {
                    let n = Vec3::new(a.cos(), a.sin(), 0.0);
                    (n * r + Vec3::Z * (u() * h / 2.0), n)
                } else {
                    let s = if u() < 0.0 { -1.0 } else { 1.0 };
                    let rr = r * ((u() + 1.0) / 2.0).sqrt();
                    (
                        Vec3::new(rr * a.cos(), rr * a.sin(), s * h / 2.0),
                        Vec3::Z * s,
                    )
                }
            }
            Shape::Sphere { d } => loop {
                let v = Vec3::new(u(), u(), u());
                let l = v.length();
                if l > 1e-3 && l <= 1.0 {
                    let n = v / l;
                    return (n * d / 2.0, n);
                }
            },
        }
    }

    /// Distance from `p` (shape frame) to the shape's surface.
    pub fn surface_distance(self, p: Vec3) -> f32 {
        match self {
            Shape::Box { .. } => {
                let e = self.extent() / 2.0;
                let q = p.abs() - e;
                let outside = q.max(Vec3::ZERO).length();
                let inside = q.max_element().min(0.0);
                outside + inside.abs()
            }
            Shape::Cylinder { d, h } => {
                let radial = p.x.hypot(p.y) - d / 2.0;
                let axial = p.z.abs() - h / 2.0;
                if radial > 0.0 || axial > 0.0 {
                    radial.max(0.0).hypot(axial.max(0.0))
                } else {
                    radial.max(axial).abs()
                }
            }
            Shape::Sphere { d } => (p.length() - d / 2.0).abs(),
        }
    }
}

/// One planned cloud: its name and shape, or the random recipe to draw its shape.
#[derive(Clone, Debug, PartialEq)]
pub struct Item {
    /// Frame name.
    pub name: String,
    /// Position in the whole set (seeds derive from it).
    pub index: usize,
    /// The shape, or `None` for an `aps_val` shape drawn at render time.
    pub shape: Option<Shape>,
    /// Class index of the shape.
    pub class: usize,
    /// For `ycb_similar`: the nominal shape, varied by ±5 % at render time.
    pub nominal: Option<Shape>,
}

/// The items of `set`, in set order.
pub fn plan(set: Set) -> Vec<Item> {
    let mut out = Vec::new();
    let mut push = |name: String, shape: Option<Shape>, class: usize, nominal: Option<Shape>| {
        let index = out.len();
        out.push(Item {
            name,
            index,
            shape,
            class,
            nominal,
        });
    };
    match set {
        Set::ApsClean | Set::ApsError => {
            let mut k = 0;
            for h in 1..=10 {
                for w in 1..=h {
                    for b in 1..=w {
                        let s = Shape::Box {
                            h: h as f32,
                            w: w as f32,
                            b: b as f32,
                        };
                        push(format!("box_{k:04}"), Some(s), 0, None);
                        k += 1;
                    }
                }
            }
            k = 0;
            for i in 0..19 {
                for h in 1..=10 {
                    let s = Shape::Cylinder {
                        d: 0.5 + 0.25 * i as f32,
                        h: h as f32,
                    };
                    push(format!("cylinder_{k:04}"), Some(s), 1, None);
                    k += 1;
                }
            }
            for i in 0..=180 {
                let s = Shape::Sphere {
                    d: 1.0 + 0.05 * i as f32,
                };
                push(format!("sphere_{i:04}"), Some(s), 2, None);
            }
        }
        Set::ApsVal => {
            for (c, name) in CLASSES.iter().enumerate() {
                for k in 0..VAL_PER_CLASS {
                    push(format!("{name}_{k:04}"), None, c, None);
                }
            }
        }
        Set::YcbSimilar => {
            for (id, name, class, [a, b, c]) in YCB28 {
                let mm = 0.001;
                let nominal = match class {
                    0 => Shape::Box {
                        h: a * mm,
                        w: b * mm,
                        b: c * mm,
                    },
                    1 => Shape::Cylinder {
                        d: b * mm,
                        h: a * mm,
                    },
                    _ => Shape::Sphere { d: a * mm },
                };
                for k in 0..YCB_CLOUDS {
                    push(format!("{id}_{name}_{k:02}"), None, class, Some(nominal));
                }
            }
        }
    }
    out
}

/// The shape of `item`, drawing its random size from `rng` where the set says so.
fn shape_of(item: &Item, rng: &mut impl Rng) -> Shape {
    if let Some(s) = item.shape {
        return s;
    }
    if let Some(n) = item.nominal {
        let mut v = || rng.random_range(0.95f32..1.05);
        return match n {
            Shape::Box { h, w, b } => Shape::Box {
                h: h * v(),
                w: w * v(),
                b: b * v(),
            },
            Shape::Cylinder { d, h } => Shape::Cylinder {
                d: d * v(),
                h: h * v(),
            },
            Shape::Sphere { d } => Shape::Sphere { d: d * v() },
        };
    }
    match item.class {
        0 => {
            let mut s = [
                rng.random_range(1.0f32..=10.0),
                rng.random_range(1.0f32..=10.0),
                rng.random_range(1.0f32..=10.0),
            ];
            s.sort_by(|a, b| b.total_cmp(a));
            Shape::Box {
                h: s[0],
                w: s[1],
                b: s[2],
            }
        }
        1 => Shape::Cylinder {
            d: rng.random_range(0.5f32..=5.0),
            h: rng.random_range(1.0f32..=10.0),
        },
        _ => Shape::Sphere {
            d: rng.random_range(1.0f32..=10.0),
        },
    }
}

/// A generated cloud with its shape and placement.
pub struct Sample {
    /// The points.
    pub points: Vec<[f32; 3]>,
    /// The shape.
    pub shape: Shape,
    /// Rotation from the shape frame to the cloud frame.
    pub rotation: Mat3,
    /// The shape's centre in the cloud frame.
    pub center: Vec3,
    /// Scale applied to the shape's units (1 without normalisation).
    pub scale: f32,
}

/// Generates the cloud of `item` from `seed`.
pub fn generate(params: &PrimitivesParams, item: &Item, seed: u64) -> Sample {
    let mut r = rng(seed);
    let shape = shape_of(item, &mut r);
    let rot: Rot3 = random_rotation(&mut r);
    let rotation = Mat3::from_quat(rot);
    let n = params.points.max(1);
    let mut pts: Vec<Vec3> = Vec::with_capacity(n);
    if params.partial {
        let view = random_rotation(&mut r) * Vec3::Z;
        let eye = view * 3.0 * shape.extent().length();
        let mut batches = 0;
        while pts.len() < n && batches < 1000 {
            batches += 1;
            for _ in 0..n {
                let (p, nrm) = shape.sample(&mut r);
                if nrm.dot(eye - p) > 0.0 && pts.len() < n {
                    pts.push(p);
                }
            }
        }
    } else {
        pts.extend((0..n).map(|_| shape.sample(&mut r).0));
    }
    let mut pts: Vec<Vec3> = pts.into_iter().map(|p| rotation * p).collect();
    let mut center = Vec3::ZERO;
    let mut scale = 1.0;
    if params.normalize && !pts.is_empty() {
        let lo = pts.iter().fold(Vec3::splat(f32::MAX), |a, p| a.min(*p));
        let hi = pts.iter().fold(Vec3::splat(f32::MIN), |a, p| a.max(*p));
        let diag = (hi - lo).length().max(f32::EPSILON);
        scale = 1.0 / diag;
        for p in &mut pts {
            *p = (*p - lo) * scale;
        }
        center = (center - lo) * scale;
        let mean = pts.iter().fold(Vec3::ZERO, |a, p| a + *p) / pts.len() as f32;
        for p in &mut pts {
            *p -= mean;
        }
        center -= mean;
    }
    if params.set == Set::ApsError {
        for p in &mut pts {
            for k in 0..3 {
                p[k] += r.random_range(-ERROR_HALF_WIDTH..=ERROR_HALF_WIDTH);
            }
        }
    }
    Sample {
        points: pts.into_iter().map(|p| [p.x, p.y, p.z]).collect(),
        shape,
        rotation,
        center,
        scale,
    }
}

/// The opened simulator: the planned items of the set (or of its subset).
pub struct PrimitivesSim {
    params: PrimitivesParams,
    base_seed: u64,
    items: Vec<Item>,
    infos: Vec<FrameInfo>,
}

impl PrimitivesSim {
    /// Plans the frames; `seed` is the node's seed.
    pub fn new(params: PrimitivesParams, seed: u64) -> Result<PrimitivesSim, String> {
        let base_seed = params.seed.unwrap_or(seed);
        let mut items = plan(params.set);
        if let Some(k) = params.frames
            && k < items.len()
        {
            // A seeded partial Fisher–Yates shuffle picks the subset; set order is kept.
            let mut r = rng(frame_seed(base_seed, "sim.primitives.subset", 0));
            let mut order: Vec<usize> = (0..items.len()).collect();
            for i in 0..k {
                let j = r.random_range(i..order.len());
                order.swap(i, j);
            }
            let mut keep = order[..k].to_vec();
            keep.sort_unstable();
            items = keep.into_iter().map(|i| items[i].clone()).collect();
        }
        let infos = items
            .iter()
            .map(|it| FrameInfo {
                name: it.name.clone(),
                sequence: params.set.name().to_string(),
                path: None,
            })
            .collect();
        Ok(PrimitivesSim {
            params,
            base_seed,
            items,
            infos,
        })
    }

    /// The planned items, in frame order.
    pub fn items(&self) -> &[Item] {
        &self.items
    }

    /// Generates frame `index` with its shape and placement.
    pub fn sample(&self, index: usize) -> Option<Sample> {
        let item = self.items.get(index)?;
        // The clean and the error set share shapes and rotations; only the error differs.
        let key = match self.params.set {
            Set::ApsClean | Set::ApsError => "aps",
            other => other.name(),
        };
        let seed = frame_seed(self.base_seed, key, item.index);
        Some(generate(&self.params, item, seed))
    }
}

/// The `sim.primitives` source.
pub struct Primitives;

impl Source for Primitives {
    type Params = PrimitivesParams;
    fn name(&self) -> &'static str {
        "sim.primitives"
    }
    fn doc(&self) -> &'static str {
        "primitive-shape clouds (box, cylinder, sphere): the APS sets of a PointNet study and YCB-like sizes, one object per frame"
    }
    fn open(
        &self,
        params: PrimitivesParams,
        ctx: &BuildContext,
    ) -> Result<Box<dyn FrameSource>, String> {
        Ok(Box::new(PrimitivesSim::new(params, ctx.seed)?))
    }
}

impl FrameSource for PrimitivesSim {
    fn frames(&self) -> &[FrameInfo] {
        &self.infos
    }
    fn load(&self, index: usize, _seed: u64) -> Result<SourceFrame, String> {
        let s = self
            .sample(index)
            .ok_or_else(|| format!("frame {index} out of range ({} frames)", self.items.len()))?;
        let class = s.shape.class();
        let n = s.points.len();
        let e = s.shape.extent() * s.scale;
        let obb = Obb {
            center: [s.center.x, s.center.y, s.center.z].map(f64::from),
            extent: [e.x, e.y, e.z].map(f64::from),
            rotation: rows(s.rotation),
        };
        Ok(SourceFrame {
            cloud: PointCloud::from_points(s.points),
            truth: Some(Truth {
                instance: Some(vec![0; n]),
                class: Some(vec![class as i32; n]),
                objects: vec![TruthObject {
                    id: 0,
                    label: CLASSES[class].to_string(),
                    obb: Some(obb),
                    track: None,
                }],
            }),
        })
    }
    fn classes(&self) -> Vec<String> {
        CLASSES.iter().map(|c| c.to_string()).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sim(p: PrimitivesParams) -> PrimitivesSim {
        PrimitivesSim::new(p, 17).expect("valid parameters")
    }

    fn set(set: Set) -> PrimitivesParams {
        PrimitivesParams {
            set,
            ..PrimitivesParams::default()
        }
    }

    #[test]
    fn set_sizes_and_grids_match_the_published_counts() {
        let items = plan(Set::ApsClean);
        let count = |items: &[Item], c: usize| items.iter().filter(|i| i.class == c).count();
        assert_eq!(items.len(), 591);
        assert_eq!(
            [count(&items, 0), count(&items, 1), count(&items, 2)],
            [220, 190, 181]
        );
        let mut boxes = Vec::new();
        let mut cyl_d = Vec::new();
        let mut sph_d = Vec::new();
        for it in &items {
            match it.shape.expect("grid shapes are fixed") {
                Shape::Box { h, w, b } => {
                    assert!(h >= w && w >= b && b >= 1.0 && h <= 10.0);
                    assert!([h, w, b].iter().all(|v| v.fract() == 0.0));
                    boxes.push((h as u32, w as u32, b as u32));
                }
                Shape::Cylinder { d, h } => {
                    assert!(h.fract() == 0.0 && (1.0..=10.0).contains(&h));
                    cyl_d.push((d * 100.0).round() as u32);
                }
                Shape::Sphere { d } => sph_d.push((d * 100.0).round() as u32),
            }
        }
        boxes.sort_unstable();
        boxes.dedup();
        assert_eq!(boxes.len(), 220);
        cyl_d.sort_unstable();
        cyl_d.dedup();
        assert_eq!(cyl_d, (0..19).map(|i| 50 + 25 * i).collect::<Vec<u32>>());
        sph_d.sort_unstable();
        sph_d.dedup();
        assert_eq!(sph_d, (0..=180).map(|i| 100 + 5 * i).collect::<Vec<u32>>());
        assert_eq!(plan(Set::ApsError).len(), 591);
        let val = plan(Set::ApsVal);
        assert_eq!(val.len(), 600);
        assert_eq!([count(&val, 0), count(&val, 1), count(&val, 2)], [200; 3]);
        let ycb = plan(Set::YcbSimilar);
        assert_eq!(ycb.len(), 28 * 20);
        assert_eq!(
            [count(&ycb, 0), count(&ycb, 1), count(&ycb, 2)],
            [180, 160, 220]
        );
        let s = sim(set(Set::ApsClean));
        assert_eq!(s.frames().len(), 591);
        assert!(s.frames().iter().all(|f| f.sequence == "aps_clean"));
    }

    /// Distance of every point to the true shape, in the cloud's units.
    fn off_surface(s: &Sample) -> Vec<f32> {
        s.points
            .iter()
            .map(|p| {
                let q = s.rotation.transpose() * (Vec3::from(*p) - s.center) / s.scale;
                s.shape.surface_distance(q) * s.scale
            })
            .collect()
    }

    #[test]
    fn clouds_are_normalised_on_the_surface_and_labelled() {
        for which in [Set::ApsClean, Set::ApsVal, Set::YcbSimilar] {
            let s = sim(set(which));
            for index in [0, 150, 300, 450, 559] {
                let sample = s.sample(index).expect("sample");
                assert_eq!(sample.points.len(), 1000);
                let worst = off_surface(&sample).into_iter().fold(0.0f32, f32::max);
                assert!(worst < 1e-4, "{which:?} {index}: {worst}");
                let pts: Vec<Vec3> = sample.points.iter().map(|p| Vec3::from(*p)).collect();
                let lo = pts.iter().fold(Vec3::splat(f32::MAX), |a, p| a.min(*p));
                let hi = pts.iter().fold(Vec3::splat(f32::MIN), |a, p| a.max(*p));
                assert!(((hi - lo).length() - 1.0).abs() < 1e-4);
                let mean = pts.iter().fold(Vec3::ZERO, |a, p| a + *p) / pts.len() as f32;
                assert!(mean.length() < 1e-5);
                let f = s.load(index, 0).expect("frame");
                let t = f.truth.expect("truth");
                let c = sample.shape.class() as i32;
                assert!(t.class.expect("class").iter().all(|&k| k == c));
                assert!(t.instance.expect("instance").iter().all(|&k| k == 0));
                assert_eq!(t.objects[0].label, CLASSES[c as usize]);
                assert_eq!(s.items()[index].class, c as usize);
            }
        }
    }

    #[test]
    fn error_set_moves_points_by_the_uniform_error() {
        let s = sim(set(Set::ApsError));
        let sample = s.sample(10).expect("sample");
        let clean = sim(set(Set::ApsClean)).sample(10).expect("sample");
        let mut diffs = Vec::new();
        for (a, b) in sample.points.iter().zip(&clean.points) {
            for k in 0..3 {
                diffs.push(a[k] - b[k]);
            }
        }
        assert!(diffs.iter().all(|d| d.abs() <= ERROR_HALF_WIDTH + 1e-6));
        let mean_abs = diffs.iter().map(|d| d.abs()).sum::<f32>() / diffs.len() as f32;
        assert!(
            (mean_abs - ERROR_HALF_WIDTH / 2.0).abs() < 0.002,
            "{mean_abs}"
        );
    }

    #[test]
    fn partial_views_keep_one_side() {
        let p = PrimitivesParams {
            partial: true,
            ..set(Set::ApsClean)
        };
        let s = sim(p);
        let sphere = s
            .items()
            .iter()
            .position(|i| i.class == 2)
            .expect("a sphere");
        for index in [0, 300, sphere, sphere + 100] {
            let sample = s.sample(index).expect("sample");
            assert_eq!(sample.points.len(), 1000);
            let worst = off_surface(&sample).into_iter().fold(0.0f32, f32::max);
            assert!(worst < 1e-4);
            if sample.shape.class() == 2 {
                let r = sample.shape.extent().x * sample.scale / 2.0;
                let pts: Vec<Vec3> = sample.points.iter().map(|p| Vec3::from(*p)).collect();
                let mean = pts.iter().fold(Vec3::ZERO, |a, p| a + *p) / pts.len() as f32;
                assert!((mean - sample.center).length() > 0.3 * r, "not one-sided");
            }
        }
    }

    #[test]
    fn same_seed_same_cloud_and_subsets_keep_their_shapes() {
        let a = sim(set(Set::ApsVal)).sample(42).expect("sample");
        let b = sim(set(Set::ApsVal)).sample(42).expect("sample");
        assert_eq!(a.points, b.points);
        assert_eq!(a.shape, b.shape);
        let other = PrimitivesSim::new(set(Set::ApsVal), 18)
            .expect("sim")
            .sample(42)
            .expect("sample");
        assert_ne!(a.points, other.points);
        let sub = sim(PrimitivesParams {
            frames: Some(25),
            ..set(Set::ApsClean)
        });
        assert_eq!(sub.frames().len(), 25);
        let idx: Vec<usize> = sub.items().iter().map(|i| i.index).collect();
        assert!(idx.windows(2).all(|w| w[0] < w[1]));
        let full = sim(set(Set::ApsClean));
        let k = idx[7];
        assert_eq!(
            sub.sample(7).expect("sample").points,
            full.sample(k).expect("sample").points
        );
        assert!(sub.load(25, 0).is_err());
    }

    #[test]
    fn ycb_sizes_vary_within_five_percent_in_metres() {
        let s = sim(PrimitivesParams {
            normalize: false,
            ..set(Set::YcbSimilar)
        });
        for (index, item) in s.items().iter().enumerate().step_by(7) {
            let sample = s.sample(index).expect("sample");
            let nominal = item.nominal.expect("nominal").extent();
            let e = sample.shape.extent();
            let ratio = e / nominal;
            assert!(ratio.min_element() >= 0.95 - 1e-6 && ratio.max_element() <= 1.05 + 1e-6);
            assert!(e.max_element() < 0.25 && e.min_element() > 0.01);
            assert_eq!(sample.scale, 1.0);
        }
    }
}
