//! `describe.esf`: the 640-bin Ensemble of Shape Functions of every object, as PCL 1.13's
//! `ESFEstimation` (`algorithms.md` §4) but seeded: the random point triples are drawn from
//! the node's frame seed (or the `seed` parameter) instead of the clock, so a run is
//! reproducible. Every object of a frame uses the same seed, so the descriptor depends on
//! the object's points only.
//!
//! Layout: `A3_in, A3_out, A3_mix, D3_in, D3_out, D3_mix, D2_in, D2_out, D2_mix, D2_ratio`
//! (64 bins each), with PCL's weights; the whole vector sums to 1.

use flow_core::prelude::*;
use rand::Rng;

use super::pfh::{V3, dot, sub};

/// Bins per block.
const BINSIZE: usize = 64;
/// Histogram length.
pub const ESF_LEN: usize = 10 * BINSIZE;
/// Voxel grid side.
const GRID: usize = 64;
/// Half the grid side: the farthest point lands at this distance from the centre.
const GRID_H: f32 = 32.0;

/// Voxel index of a coordinate (grid units), as PCL: `floor(x)+32` below 0, else
/// `ceil(x)+31`; clamped into the grid (PCL would index out of bounds on rounding).
/// Floor and ceil by truncation (exact, and cheaper than the libm calls).
#[inline]
fn vox(x: f32) -> i32 {
    let t = x as i32;
    let frac = t as f32 != x;
    let v = if x < 0.0 {
        t - i32::from(frac) + GRID_H as i32
    } else {
        t + i32::from(frac) + GRID_H as i32 - 1
    };
    v.clamp(0, GRID as i32 - 1)
}

/// The 64³ occupancy grid of PCL's `voxelize9` (each point marks its 3×3×3 block), one bit
/// per voxel (32 KiB: stays in L1 while the lines are traced).
struct Grid(Box<[u64; WORDS]>);

/// Words of the grid's bitset.
const WORDS: usize = GRID * GRID * GRID / 64;

impl Grid {
    fn new(points: &[V3]) -> Grid {
        let mut g = Box::new([0u64; WORDS]);
        for p in points {
            let c = [vox(p[0]), vox(p[1]), vox(p[2])];
            for x in -1..=1 {
                for y in -1..=1 {
                    for z in -1..=1 {
                        let (xi, yi, zi) = (c[0] + x, c[1] + y, c[2] + z);
                        let r = 0..GRID as i32;
                        if r.contains(&xi) && r.contains(&yi) && r.contains(&zi) {
                            let at = Self::at(xi, yi, zi);
                            g[at >> 6] |= 1 << (at & 63);
                        }
                    }
                }
            }
        }
        Grid(g)
    }

    #[inline]
    fn at(x: i32, y: i32, z: i32) -> usize {
        (x as usize * GRID + y as usize) * GRID + z as usize
    }

    /// PCL's `lci`: 3-D Bresenham from `a` towards `b`; returns (class, occupied, count)
    /// with class 0 = IN, 1 = OUT, 2 = MIXED, and the ratio for MIXED.
    fn line(&self, a: [i32; 3], b: [i32; 3]) -> (u8, i32, i32, f32) {
        const STRIDE: [isize; 3] = [(GRID * GRID) as isize, GRID as isize, 1];
        let d = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let len = d.map(i32::abs);
        let d2 = len.map(|v| 2 * v);
        // Major axis, then the two minor axes in PCL's order.
        let (major, m1, m2) = if len[0] >= len[1] && len[0] >= len[2] {
            (0, 1, 2)
        } else if len[1] >= len[0] && len[1] >= len[2] {
            (1, 0, 2)
        } else {
            (2, 1, 0)
        };
        let step = |k: usize| if d[k] < 0 { -STRIDE[k] } else { STRIDE[k] } as i32;
        let (s_major, s1, s2) = (step(major), step(m1), step(m2));
        let mut at = Self::at(a[0], a[1], a[2]) as i32;
        // A line between two voxels of the grid stays in it; the mask only spares the
        // bounds check.
        let occ = |at: i32| {
            let at = at as u32 as usize;
            ((self.0[(at >> 6) & (WORDS - 1)] >> (at & 63)) & 1) as i32
        };
        let mut inside = 0;
        let mut e1 = d2[m1] - len[major];
        let mut e2 = d2[m2] - len[major];
        let (dm, dm1, dm2) = (d2[major], d2[m1], d2[m2]);
        for _ in 1..len[major] {
            inside += occ(at);
            // Branch-free steps (the minor-axis decisions are unpredictable): masks of
            // all ones where a minor axis steps.
            let (c1, c2) = (-i32::from(e1 > 0), -i32::from(e2 > 0));
            at += (s1 & c1) + (s2 & c2) + s_major;
            e1 += dm1 - (dm & c1);
            e2 += dm2 - (dm & c2);
        }
        // One voxel per step along the major axis, the start included.
        let count = len[major].max(1);
        inside += occ(at);
        if inside >= count - 1 {
            (0, inside, count, 0.0)
        } else if inside <= 7 {
            (1, inside, count, 0.0)
        } else {
            (2, inside, count, inside as f32 / count as f32)
        }
    }
}

/// The angle bins without `acos`: PCL bins an angle as `round(acos(u) / (π/2) · 63)`, and
/// since `acos` decreases, that bin is the number of thresholds `cos((k + ½)·h)`
/// (`h = (π/2) / 63`, k = 0..62) that are ≥ u. Bins may differ from `acos` only where u is
/// within an ulp of a threshold. `acosf` was an eighth of ESF's time (`perf`), and a
/// binary search over the thresholds as slow; instead a table over `CELLS` equal cells of
/// u gives the count at each cell's low end, and one comparison corrects it, since no
/// two thresholds are closer than a cell (the closest, near u = 1, are 6.2e-4 apart).
struct AngleBins {
    thresholds: [f32; BINSIZE - 1],
    at_cell: Box<[u8; CELLS + 1]>,
}

const CELLS: usize = 2048;

impl AngleBins {
    fn new() -> AngleBins {
        let h = std::f64::consts::FRAC_PI_2 / (BINSIZE - 1) as f64;
        let mut thresholds = [0f32; BINSIZE - 1];
        for (k, t) in thresholds.iter_mut().enumerate() {
            *t = ((k as f64 + 0.5) * h).cos() as f32;
        }
        debug_assert!(
            thresholds
                .windows(2)
                .all(|w| w[0] - w[1] > 1.0 / CELLS as f32)
        );
        let mut at_cell = Box::new([0u8; CELLS + 1]);
        for (i, c) in at_cell.iter_mut().enumerate() {
            let lo = i as f32 / CELLS as f32;
            *c = thresholds.iter().filter(|&&t| t >= lo).count() as u8;
        }
        AngleBins {
            thresholds,
            at_cell,
        }
    }

    /// The bin of the angle whose cosine is `u` (≥ 0); `None` for NaN or u > 1 (where
    /// PCL's `acos` gives NaN and the triple is dropped).
    #[inline]
    fn of(&self, u: f32) -> Option<usize> {
        if u.is_nan() || u > 1.0 {
            return None;
        }
        // u · CELLS is exact (a power of two), so u lies in cell `i`'s [lo, lo + 1/CELLS).
        let i = ((u * CELLS as f32) as usize).min(CELLS);
        let n = usize::from(self.at_cell[i]);
        // The smallest threshold ≥ lo is below u when u has passed it within the cell.
        Some(n - usize::from(n > 0 && self.thresholds[n.saturating_sub(1)] < u))
    }
}

/// PCL's `pcl_round` (`floor(v + 0.5)` for v ≥ 0) to a bin index; `None` for NaN,
/// negative values or beyond 63.
#[inline]
fn bin(v: f32) -> Option<usize> {
    let r = v + 0.5;
    (r >= 0.0 && r < BINSIZE as f32).then_some(r as usize)
}

/// The ESF of the finite points of `points` from `samples` random triples drawn from
/// `rng`. Errors with fewer than 3 finite points or when no valid triangle can be drawn
/// (all points collinear or coincident).
pub fn esf(points: &[[f32; 3]], samples: usize, rng: &mut impl Rng) -> Result<Vec<f32>, String> {
    let pts: Vec<V3> = points
        .iter()
        .copied()
        .filter(flow_core::cloud::is_finite)
        .collect();
    let n = pts.len();
    if n < 3 {
        return Err(format!(
            "describe.esf needs at least 3 points, the object has {n}"
        ));
    }
    // Demean and scale so the farthest point is at 32 grid units.
    let mut c = [0f32; 3];
    for p in &pts {
        for k in 0..3 {
            c[k] += p[k];
        }
    }
    c = c.map(|v| v / n as f32);
    let mut local: Vec<V3> = pts.iter().map(|p| sub(*p, c)).collect();
    let max_d = local
        .iter()
        .map(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt())
        .fold(0f32, f32::max);
    if max_d.is_nan() || max_d <= 0.0 {
        return Err("describe.esf: all points coincide".into());
    }
    let scale = 1.0 / max_d * GRID_H;
    for p in &mut local {
        *p = p.map(|v| v * scale);
    }
    let grid = Grid::new(&local);
    let vx = |p: &V3| [vox(p[0]), vox(p[1]), vox(p[2])];

    let mut d2v: Vec<(f32, u8)> = Vec::with_capacity(3 * samples);
    let mut d3v: Vec<(f32, f32)> = Vec::with_capacity(samples);
    let mut h_ratio = [0f32; BINSIZE];
    let mut a3 = [[0f32; BINSIZE]; 3]; // in, out, mix
    let angle_bins = AngleBins::new();
    let max_attempts = samples.saturating_mul(1000).max(100_000);
    let mut attempts = 0usize;
    while d3v.len() < samples {
        attempts += 1;
        if attempts > max_attempts {
            return Err(format!(
                "describe.esf: no non-degenerate triangle after {max_attempts} draws \
                 (collinear points?)"
            ));
        }
        let (i1, i2, i3) = (
            rng.random_range(0..n),
            rng.random_range(0..n),
            rng.random_range(0..n),
        );
        if i1 == i2 || i1 == i3 || i2 == i3 {
            continue;
        }
        let (p1, p2, p3) = (local[i1], local[i2], local[i3]);
        let (mut v21, mut v31, mut v23) = (sub(p2, p1), sub(p3, p1), sub(p2, p3));
        let (a, b, cc) = (
            dot(v21, v21).sqrt(),
            dot(v31, v31).sqrt(),
            dot(v23, v23).sqrt(),
        );
        let s = (a + b + cc) * 0.5;
        let heron = s * (s - a) * (s - b) * (s - cc);
        if heron <= 0.001 {
            continue;
        }
        v21 = v21.map(|v| v / a);
        v31 = v31.map(|v| v / b);
        v23 = v23.map(|v| v / cc);
        let th = |x: V3, y: V3| angle_bins.of(dot(x, y).abs());
        let (Some(th1), Some(th2), Some(th3)) = (th(v21, v31), th(v23, v31), th(v23, v21)) else {
            continue;
        };
        let (c1, c2, c3) = (vx(&p1), vx(&p2), vx(&p3));
        let mut occ_sum = 0;
        let mut cnt_sum = 0;
        let mut cnt = [0i32; 3];
        for (k, (from, to, len)) in [(c1, c2, a), (c1, c3, b), (c2, c3, cc)]
            .into_iter()
            .enumerate()
        {
            let (class, occ, count, ratio) = grid.line(from, to);
            if class == 2 {
                h_ratio[((ratio * (BINSIZE - 1) as f32 + 0.5) as usize).min(BINSIZE - 1)] += 1.0;
            }
            d2v.push((len, class));
            occ_sum += occ;
            cnt_sum += count;
            cnt[k] = count;
        }
        d3v.push((heron.sqrt().sqrt(), 0.0));
        let (block, weight) = if occ_sum <= 21 {
            (1, 0.0)
        } else if cnt_sum - occ_sum < 4 {
            (0, 1.0)
        } else {
            (2, occ_sum as f32 / cnt_sum as f32)
        };
        if let Some(last) = d3v.last_mut() {
            last.1 = weight;
        }
        a3[block][th1] += cnt[2] as f32 / 32.0;
        a3[block][th2] += cnt[0] as f32 / 32.0;
        a3[block][th3] += cnt[1] as f32 / 32.0;
    }

    let maxd2 = d2v.iter().map(|v| v.0).fold(0f32, f32::max);
    let maxd3 = d3v.iter().map(|v| v.0).fold(0f32, f32::max);
    let mut d3 = [[0f32; BINSIZE]; 3]; // in, out, mix
    for &(v, w) in &d3v {
        let k = if w >= 0.999 {
            0
        } else if w <= 0.001 {
            1
        } else {
            2
        };
        if let Some(b) = bin(v / maxd3 * (BINSIZE - 1) as f32) {
            d3[k][b] += 1.0;
        }
    }
    let mut d2 = [[0f32; BINSIZE]; 3]; // in, out, mix
    for &(v, class) in &d2v {
        if let Some(b) = bin(v / maxd2 * (BINSIZE - 1) as f32) {
            d2[class as usize][b] += 1.0;
        }
    }
    let blocks: [(&[f32; BINSIZE], f32); 10] = [
        (&a3[0], 0.5),
        (&a3[1], 0.5),
        (&a3[2], 0.5),
        (&d3[0], 0.5),
        (&d3[1], 0.5),
        (&d3[2], 1.0),
        (&d2[0], 0.5),
        (&d2[1], 2.0),
        (&d2[2], 2.0),
        (&h_ratio, 1.0),
    ];
    let mut hist: Vec<f32> = blocks
        .iter()
        .flat_map(|(h, w)| h.iter().map(move |v| v * w))
        .collect();
    let sum: f32 = hist.iter().sum();
    for v in &mut hist {
        *v /= sum;
    }
    Ok(hist)
}

/// Parameters of `describe.esf`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct EsfParams {
    /// Random point triples per object (PCL: 20,000).
    #[serde(default = "default_samples")]
    #[schemars(range(min = 1, max = 10_000_000))]
    pub samples: usize,
    /// Fixed seed for the triples; defaults to the node's per-frame seed.
    #[serde(default)]
    pub seed: Option<u64>,
}

fn default_samples() -> usize {
    20_000
}

impl Params for EsfParams {}

/// The `describe.esf` plugin.
pub struct Esf;

impl Plugin for Esf {
    type Params = EsfParams;
    fn name(&self) -> &'static str {
        "describe.esf"
    }
    fn doc(&self) -> &'static str {
        "640-bin Ensemble of Shape Functions per object (PCL's ESFSignature640), seeded"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        super::objects_in("objects to describe")
    }
    fn outputs(&self) -> Vec<PortSpec> {
        super::objects_out("the objects with the descriptor `esf` (one 640-vector, sum 1)")
    }
    fn build(&self, p: EsfParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(EsfNode(p))))
    }
}

struct EsfNode(EsfParams);

impl Node for EsfNode {
    fn process(&self, ctx: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let p = &self.0;
        let seed = p.seed.unwrap_or(ctx.seed);
        let out = super::map_objects(super::objects_of(inputs)?, |o| {
            let mut rng = flow_core::seed::rng(seed);
            let h = esf(&o.cloud.points, p.samples, &mut rng)?;
            o.descriptors.insert("esf".into(), vec![h]);
            Ok(())
        })?;
        Ok(Outputs::new().with("objects", out))
    }
}

#[cfg(test)]
mod tests {
    use super::super::testutil::{box_surface, ctx, single};
    use super::*;

    fn cube() -> Vec<[f32; 3]> {
        box_surface([0.2, 0.1, 0.05], [0.0, 0.0, 0.6], 0.005)
    }

    /// The threshold search gives PCL's `round(acos(u) / (π/2) · 63)` wherever u is not
    /// within rounding of a bin boundary, and drops what `acos` turns into NaN.
    #[test]
    fn angle_bins_match_acos() {
        let bins = AngleBins::new();
        let pih = std::f32::consts::PI / 2.0;
        let mut r = flow_core::seed::rng(3);
        let mut exact = 0;
        for i in 0..200_000 {
            let u = if i < 1001 {
                i as f32 / 1000.0
            } else {
                r.random_range(0.0..=1.0f32)
            };
            let a = f64::from(u).acos() / std::f64::consts::FRAC_PI_2 * 63.0;
            let by_acos = bin(u.acos() / pih * 63.0);
            if (a - a.round()).abs() > 0.499 {
                continue; // within rounding of a boundary: either bin is right
            }
            assert_eq!(bins.of(u), by_acos, "u = {u}");
            exact += 1;
        }
        assert!(exact > 199_000);
        // Against the plain count of thresholds ≥ u, everywhere, boundaries included.
        for i in 0..=400_000 {
            let u = i as f32 / 400_000.0;
            let u = if i % 7 == 0 {
                bins.thresholds[(i / 7) % 63]
            } else {
                u
            };
            let count = bins.thresholds.iter().filter(|&&t| t >= u).count();
            assert_eq!(bins.of(u), Some(count), "u = {u}");
        }
        assert_eq!(bins.of(1.0), Some(0));
        assert_eq!(bins.of(0.0), Some(63));
        assert_eq!(bins.of(1.000_001), None);
        assert_eq!(bins.of(f32::NAN), None);
    }

    #[test]
    fn sums_to_one_and_is_deterministic() {
        let pts = cube();
        let a = esf(&pts, 5000, &mut flow_core::seed::rng(1)).expect("esf");
        let b = esf(&pts, 5000, &mut flow_core::seed::rng(1)).expect("esf");
        assert_eq!(a.len(), 640);
        assert!((a.iter().sum::<f32>() - 1.0).abs() < 1e-4);
        assert!(a.iter().all(|v| *v >= 0.0));
        assert_eq!(a, b);
    }

    #[test]
    fn translation_invariant_with_the_same_seed() {
        let pts = cube();
        let moved: Vec<[f32; 3]> = pts.iter().map(|p| [p[0] + 1.0, p[1] - 2.0, p[2]]).collect();
        let a = esf(&pts, 5000, &mut flow_core::seed::rng(3)).expect("esf");
        let b = esf(&moved, 5000, &mut flow_core::seed::rng(3)).expect("esf");
        let l1: f32 = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).sum();
        assert!(l1 < 0.05, "L1 {l1}");
    }

    #[test]
    fn rotation_about_the_view_axis_changes_little() {
        use super::super::testutil::{axis_angle, rotate};
        let pts = cube();
        let axis = flow_core::objects::centroid(&pts);
        let l1 =
            |a: &[f32], b: &[f32]| -> f32 { a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum() };
        let base = esf(&pts, 5000, &mut flow_core::seed::rng(4)).expect("esf");
        let other_seed = esf(&pts, 5000, &mut flow_core::seed::rng(5)).expect("esf");
        for angle in [0.3, 1.1, 2.5] {
            let r = axis_angle(axis, angle);
            let moved: Vec<[f32; 3]> = pts.iter().map(|p| rotate(&r, *p)).collect();
            let h = esf(&moved, 5000, &mut flow_core::seed::rng(4)).expect("esf");
            // Only the voxel classification of the lines changes: well below the
            // seed-to-seed spread.
            assert!(l1(&h, &base) < l1(&other_seed, &base), "angle {angle}");
        }
    }

    #[test]
    fn degenerate_objects_are_errors() {
        let mut rng = flow_core::seed::rng(0);
        assert!(esf(&[[0.0; 3], [1.0; 3]], 10, &mut rng).is_err());
        // Exactly collinear (exact in f32 after scaling): no triangle is ever valid.
        let line = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]];
        assert!(esf(&line, 10, &mut rng).is_err());
        assert!(esf(&[[1.0; 3]; 10], 10, &mut rng).is_err());
    }

    #[test]
    fn node_uses_the_frame_seed_or_the_parameter() {
        let v = Value::from(single(PointCloud::from_points(cube())));
        let run = |seed: Option<u64>, frame: u64| {
            let out = EsfNode(EsfParams {
                samples: 2000,
                seed,
            })
            .process(&ctx(frame), &Inputs::new(vec![("objects", Some(&v))]))
            .expect("ok");
            let Some(Value::Objects(o)) = out.get("objects") else {
                panic!()
            };
            o.items[0].descriptors["esf"][0].clone()
        };
        assert_eq!(run(None, 5), run(None, 5));
        assert_ne!(run(None, 5), run(None, 6));
        assert_eq!(run(Some(9), 5), run(Some(9), 6));
    }
}
