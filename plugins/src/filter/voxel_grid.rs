//! `filter.voxel_grid`: PCL's `VoxelGrid` (algorithms.md §6) with 64-bit voxel keys.
//!
//! Voxel coordinates are `floor(p · (1/leaf))` in `f32`, as PCL computes them, so the grid
//! is anchored at multiples of the leaf and the same points share a voxel as in PCL. Keys
//! are 64-bit, so a small leaf on a large extent never silently returns the input.

use flow_core::prelude::*;
use rayon::prelude::*;

/// Parameters of `filter.voxel_grid`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct VoxelGridParams {
    /// Voxel edge length (the same on every axis).
    #[schemars(extend("unit" = "m", "exclusiveMinimum" = 0.0))]
    pub leaf_m: f64,
    /// Voxels with fewer points produce no output point. Default 0 (every voxel).
    #[serde(default)]
    #[schemars(range(min = 0))]
    pub min_points_per_voxel: usize,
    /// Average every attribute (normals, intensity, colour, labels by majority, extra
    /// fields) as PCL's `downsample_all_data`; false keeps positions only. Default true.
    #[serde(default = "yes")]
    pub average_all: bool,
}

fn yes() -> bool {
    true
}

impl Params for VoxelGridParams {
    fn validate(&self) -> Vec<ParamIssue> {
        if self.leaf_m.is_finite() && self.leaf_m > 0.0 {
            Vec::new()
        } else {
            vec![ParamIssue::new(
                "leaf_m",
                "must be a positive number of metres",
            )]
        }
    }
}

/// The `filter.voxel_grid` plugin.
pub struct VoxelGrid;

impl Plugin for VoxelGrid {
    type Params = VoxelGridParams;
    fn name(&self) -> &'static str {
        "filter.voxel_grid"
    }
    fn doc(&self) -> &'static str {
        "voxel-grid downsampling as PCL's VoxelGrid: one centroid per occupied voxel, grid at \
         multiples of the leaf, attributes averaged, output in voxel order"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        vec![PortSpec::new(
            "cloud",
            PortType::Cloud,
            "cloud to downsample",
        )]
    }
    fn outputs(&self) -> Vec<PortSpec> {
        vec![PortSpec::new(
            "cloud",
            PortType::Cloud,
            "one point per occupied voxel",
        )]
    }
    fn build(&self, p: VoxelGridParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(VoxelNode(p))))
    }
}

struct VoxelNode(VoxelGridParams);

impl Node for VoxelNode {
    fn process(&self, _: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let p = &self.0;
        let cloud = inputs.cloud("cloud")?;
        let out = voxel_grid(cloud, p.leaf_m, p.min_points_per_voxel, p.average_all)?;
        Ok(Outputs::new().with("cloud", out))
    }
}

/// The voxels of a cloud: point indices grouped by voxel, voxels in increasing key order.
struct Groups {
    /// Point indices, voxel after voxel, ascending inside a voxel.
    order: Vec<u32>,
    /// Start of each voxel in `order`, plus the end.
    starts: Vec<usize>,
}

/// The grid of the finite points of `points` (`None` when there are none); an error names
/// the extent, leaf and voxel count when the grid cannot be indexed.
fn layout(points: &[[f32; 3]], leaf: f64) -> Result<Option<Layout>, String> {
    if points.len() > u32::MAX as usize {
        return Err(format!(
            "voxel grid: {} points is more than the 2^32 supported",
            points.len()
        ));
    }
    let inv = 1.0f32 / leaf as f32;
    let (lo, hi, finite) = bounds(points);
    if finite == 0 {
        return Ok(None);
    }
    // f32 resolves voxel coordinates exactly only below 2^24; beyond, the leaf is finer than
    // the coordinates' own precision.
    const F32_EXACT: f32 = 16_777_216.0;
    let min_b = lo.map(|v| (v * inv).floor());
    let max_b = hi.map(|v| (v * inv).floor());
    let extent = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
    let too_fine = !inv.is_finite()
        || (0..3).any(|a| !(min_b[a].abs() < F32_EXACT && max_b[a].abs() < F32_EXACT));
    // Below 2^25 per axis (checked above), the product fits in u128.
    let dims: Vec<u128> = (0..3)
        .map(|a| {
            let d = max_b[a] as f64 - min_b[a] as f64 + 1.0;
            if too_fine { 0 } else { d as u128 }
        })
        .collect();
    let voxels = dims[0] * dims[1] * dims[2];
    if too_fine || voxels > u64::MAX as u128 {
        let approx: f64 = (0..3)
            .map(|a| (hi[a] as f64 - lo[a] as f64) / leaf + 1.0)
            .product();
        return Err(format!(
            "voxel grid: leaf {leaf} m is too small for the extent {:.3} × {:.3} × {:.3} m \
             (about {approx:.3e} voxels{})",
            extent[0],
            extent[1],
            extent[2],
            if too_fine {
                "; finer than the f32 precision of the coordinates"
            } else {
                ", more than 64-bit keys hold"
            }
        ));
    }
    Ok(Some(Layout {
        inv,
        min_f: min_b.map(f64::from),
        dx: dims[0] as u64,
        dxy: (dims[0] * dims[1]) as u64,
        voxels: voxels as u64,
        finite,
    }))
}

/// The voxel grid of a cloud: `key(p) = i + j·dx + k·dxy`, keys below `voxels`.
struct Layout {
    inv: f32,
    /// The lowest voxel coordinate per axis, `floor(lo · inv)`.
    min_f: [f64; 3],
    dx: u64,
    dxy: u64,
    voxels: u64,
    finite: usize,
}

impl Layout {
    #[inline]
    fn key(&self, p: &[f32; 3]) -> u64 {
        // `p · inv ≥ min` (the product is monotonic), and the difference is exact in f64
        // (24-bit operands below 2^24), so truncating it is PCL's `floor(p · inv) − min`:
        // a libm call fewer per axis than `f32::floor` on baseline x86-64.
        let i = (f64::from(p[0] * self.inv) - self.min_f[0]) as i64 as u64;
        let j = (f64::from(p[1] * self.inv) - self.min_f[1]) as i64 as u64;
        let k = (f64::from(p[2] * self.inv) - self.min_f[2]) as i64 as u64;
        i + j * self.dx + k * self.dxy
    }
}

/// Points per chunk of the parallel bounds pass.
const CHUNK: usize = 1 << 16;

/// The bounds of the finite points and their count, over fixed chunks in parallel (min and
/// max are exact: the split changes nothing).
fn bounds(points: &[[f32; 3]]) -> ([f32; 3], [f32; 3], usize) {
    let chunk = |c: &[[f32; 3]]| {
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        let mut n = 0usize;
        for p in c.iter().filter(|p| flow_core::cloud::is_finite(p)) {
            n += 1;
            for a in 0..3 {
                if p[a] < lo[a] {
                    lo[a] = p[a];
                }
                if p[a] > hi[a] {
                    hi[a] = p[a];
                }
            }
        }
        (lo, hi, n)
    };
    type Bounds = ([f32; 3], [f32; 3], usize);
    let merge = |(l0, h0, n0): Bounds, (l1, h1, n1): Bounds| {
        (
            [0, 1, 2].map(|a| l0[a].min(l1[a])),
            [0, 1, 2].map(|a| h0[a].max(h1[a])),
            n0 + n1,
        )
    };
    let empty = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3], 0);
    points.par_chunks(CHUNK).map(chunk).reduce(|| empty, merge)
}

/// Positions only, on a grid of at most `max(n, 2^16)` voxels: sums per voxel in one
/// pass, in index order (as the sorted path adds them), then centroids in voxel order.
///
/// One thread: splitting the pass by buckets of voxels (keys and counts per chunk, indices
/// scattered into buckets, each bucket summed in a cache-sized array; the same bits) was
/// measured slower on 2 threads than this pass on one (5.6 against 3.8 ms on 1 M points).
fn centroids_direct(points: &[[f32; 3]], l: &Layout, min_points: usize) -> Vec<[f32; 3]> {
    let mut acc = vec![([0.0f64; 3], 0u32); l.voxels as usize];
    for p in points.iter().filter(|p| flow_core::cloud::is_finite(p)) {
        let (s, c) = &mut acc[l.key(p) as usize];
        s[0] += f64::from(p[0]);
        s[1] += f64::from(p[1]);
        s[2] += f64::from(p[2]);
        *c += 1;
    }
    acc.iter()
        .filter(|(_, c)| *c as usize >= min_points.max(1))
        .map(|(s, c)| s.map(|x| (x / f64::from(*c)) as f32))
        .collect()
}

/// Groups the finite points of `points` by voxel.
fn group(points: &[[f32; 3]], l: &Layout) -> Groups {
    let key = |p: &[f32; 3]| l.key(p);
    let voxels = l.voxels;
    let n = l.finite;
    if voxels <= (4 * n as u64).max(1 << 16) {
        // Dense counting sort: stable, so indices stay ascending inside a voxel.
        let mut counts = vec![0u32; voxels as usize + 1];
        let mut keys = Vec::with_capacity(n);
        for (i, p) in points.iter().enumerate() {
            if flow_core::cloud::is_finite(p) {
                let k = key(p) as usize;
                counts[k + 1] += 1;
                keys.push((k, i as u32));
            }
        }
        let mut starts = Vec::new();
        let mut acc = 0u32;
        for c in counts.iter_mut() {
            acc += *c;
            *c = acc;
        }
        let mut order = vec![0u32; n];
        let mut fill = counts.clone();
        for &(k, i) in &keys {
            let slot = &mut fill[k];
            order[*slot as usize] = i;
            *slot += 1;
        }
        for w in counts.windows(2) {
            if w[1] > w[0] {
                starts.push(w[0] as usize);
            }
        }
        starts.push(n);
        return Groups { order, starts };
    }
    // Sparse: LSD radix sort of (key, index) on the bytes the keys use.
    let mut pairs: Vec<(u64, u32)> = points
        .iter()
        .enumerate()
        .filter(|(_, p)| flow_core::cloud::is_finite(p))
        .map(|(i, p)| (key(p), i as u32))
        .collect();
    radix_sort(&mut pairs, 64 - (voxels - 1).leading_zeros());
    let mut starts = Vec::new();
    for (t, w) in pairs.iter().enumerate() {
        if t == 0 || pairs[t - 1].0 != w.0 {
            starts.push(t);
        }
    }
    starts.push(pairs.len());
    Groups {
        order: pairs.into_iter().map(|(_, i)| i).collect(),
        starts,
    }
}

/// Stable LSD radix sort by key, 11 bits a pass, over the low `bits` bits.
fn radix_sort(v: &mut Vec<(u64, u32)>, bits: u32) {
    const B: u32 = 11;
    let mut tmp = vec![(0u64, 0u32); v.len()];
    let mut shift = 0;
    while shift < bits {
        let mut hist = vec![0usize; 1 << B];
        for &(k, _) in v.iter() {
            hist[((k >> shift) & ((1 << B) - 1)) as usize] += 1;
        }
        let mut acc = 0;
        for h in hist.iter_mut() {
            let c = *h;
            *h = acc;
            acc += c;
        }
        for &e in v.iter() {
            let b = ((e.0 >> shift) & ((1 << B) - 1)) as usize;
            tmp[hist[b]] = e;
            hist[b] += 1;
        }
        std::mem::swap(v, &mut tmp);
        shift += B;
    }
}

/// PCL's `VoxelGrid` on `cloud`: the centroid of each voxel with at least
/// `min_points_per_voxel` points (0 and 1 keep every voxel), in increasing voxel order
/// `i + j·dx + k·dx·dy`. With `average_all`, normals are averaged and renormalised,
/// intensity, curvature and extra fields averaged (integers rounded), colour channels
/// averaged (truncated, as PCL), labels by majority (smallest label on a tie).
pub fn voxel_grid(
    cloud: &PointCloud,
    leaf: f64,
    min_points_per_voxel: usize,
    average_all: bool,
) -> Result<PointCloud, String> {
    if !(leaf.is_finite() && leaf > 0.0) {
        return Err(format!("voxel grid: leaf {leaf} m must be positive"));
    }
    let Some(l) = layout(&cloud.points, leaf)? else {
        let mut out = if average_all {
            cloud.select(&[])
        } else {
            PointCloud::from_points(Vec::new())
        };
        out.viewpoint = cloud.viewpoint;
        return Ok(out);
    };
    let plain = cloud.normals.is_none()
        && cloud.curvature.is_none()
        && cloud.intensity.is_none()
        && cloud.rgb.is_none()
        && cloud.labels.is_none()
        && cloud.extra.is_empty();
    if (plain || !average_all) && l.voxels <= (l.finite as u64).max(1 << 16) {
        let mut out =
            PointCloud::from_points(centroids_direct(&cloud.points, &l, min_points_per_voxel));
        out.viewpoint = cloud.viewpoint;
        return Ok(out);
    }
    let g = group(&cloud.points, &l);
    let runs: Vec<&[u32]> = g
        .starts
        .windows(2)
        .map(|w| &g.order[w[0]..w[1]])
        .filter(|r| r.len() >= min_points_per_voxel.max(1))
        .collect();
    let mean3 = |v: &[[f32; 3]], r: &[u32]| -> [f64; 3] {
        let mut s = [0.0f64; 3];
        for &i in r {
            let p = &v[i as usize];
            s[0] += p[0] as f64;
            s[1] += p[1] as f64;
            s[2] += p[2] as f64;
        }
        s.map(|x| x / r.len() as f64)
    };
    let points: Vec<[f32; 3]> = runs
        .iter()
        .map(|r| mean3(&cloud.points, r).map(|x| x as f32))
        .collect();
    let mut out = PointCloud::from_points(points);
    out.viewpoint = cloud.viewpoint;
    if !average_all {
        return Ok(out);
    }
    let mean1 = |v: &[f32], r: &[u32]| -> f32 {
        (r.iter().map(|&i| v[i as usize] as f64).sum::<f64>() / r.len() as f64) as f32
    };
    out.normals = cloud.normals.as_ref().map(|v| {
        runs.iter()
            .map(|r| {
                let m = mean3(v, r);
                let len = (m[0] * m[0] + m[1] * m[1] + m[2] * m[2]).sqrt();
                if len > 0.0 && len.is_finite() {
                    m.map(|x| (x / len) as f32)
                } else {
                    [f32::NAN; 3]
                }
            })
            .collect()
    });
    out.curvature = cloud
        .curvature
        .as_ref()
        .map(|v| runs.iter().map(|r| mean1(v, r)).collect());
    out.intensity = cloud
        .intensity
        .as_ref()
        .map(|v| runs.iter().map(|r| mean1(v, r)).collect());
    out.rgb = cloud.rgb.as_ref().map(|v| {
        runs.iter()
            .map(|r| {
                let mut s = [0u64; 4];
                for &i in r.iter() {
                    let c = v[i as usize];
                    for (k, sk) in s.iter_mut().enumerate() {
                        *sk += u64::from((c >> (24 - 8 * k)) & 0xFF);
                    }
                }
                let n = r.len() as u64;
                s.iter().enumerate().fold(0u32, |acc, (k, &sk)| {
                    acc | (((sk / n) as u32) << (24 - 8 * k))
                })
            })
            .collect()
    });
    out.labels = cloud.labels.as_ref().map(|v| {
        runs.iter()
            .map(|r| {
                let mut ls: Vec<i32> = r.iter().map(|&i| v[i as usize]).collect();
                ls.sort_unstable();
                let (mut best, mut best_n, mut t) = (ls[0], 0, 0);
                while t < ls.len() {
                    let e = ls[t..].iter().take_while(|&&x| x == ls[t]).count();
                    if e > best_n {
                        (best, best_n) = (ls[t], e);
                    }
                    t += e;
                }
                best
            })
            .collect()
    });
    out.extra = cloud
        .extra
        .iter()
        .map(|c| Column {
            name: c.name.clone(),
            count: c.count,
            data: average_column(&c.data, c.count, &runs),
        })
        .collect();
    Ok(out)
}

/// Per voxel, the mean of each of a column's `count` scalars, cast back to its type.
fn average_column(data: &ColumnData, count: usize, runs: &[&[u32]]) -> ColumnData {
    macro_rules! avg {
        ($v:expr, $variant:ident, $t:ty, $round:expr) => {{
            let mut out: Vec<$t> = Vec::with_capacity(runs.len() * count);
            for r in runs {
                for c in 0..count {
                    let s: f64 = r.iter().map(|&i| $v[i as usize * count + c] as f64).sum();
                    let m = s / r.len() as f64;
                    out.push(($round)(m) as $t);
                }
            }
            ColumnData::$variant(out)
        }};
    }
    let id = |m: f64| m;
    let round = |m: f64| m.round();
    match data {
        ColumnData::I8(v) => avg!(v, I8, i8, round),
        ColumnData::U8(v) => avg!(v, U8, u8, round),
        ColumnData::I16(v) => avg!(v, I16, i16, round),
        ColumnData::U16(v) => avg!(v, U16, u16, round),
        ColumnData::I32(v) => avg!(v, I32, i32, round),
        ColumnData::U32(v) => avg!(v, U32, u32, round),
        ColumnData::I64(v) => avg!(v, I64, i64, round),
        ColumnData::U64(v) => avg!(v, U64, u64, round),
        ColumnData::F32(v) => avg!(v, F32, f32, id),
        ColumnData::F64(v) => avg!(v, F64, f64, id),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centroids_in_voxel_order_anchored_at_multiples_of_the_leaf() {
        // Leaf 1: voxel [0,1) and [1,2) on x; the grid starts at 0, not at the minimum 0.5.
        let mut c = PointCloud::from_points(vec![
            [1.5, 0.5, 0.5],
            [0.5, 0.5, 0.5],
            [0.9, 0.5, 0.5],
            [f32::NAN; 3],
            [1.1, 0.5, 0.5],
        ]);
        c.intensity = Some(vec![1.0, 2.0, 4.0, 9.0, 3.0]);
        c.labels = Some(vec![5, 7, 7, 0, 5]);
        c.rgb = Some(vec![0xFF00_0010, 0xFF00_0020, 0xFF00_0021, 0, 0xFF00_0011]);
        let v = voxel_grid(&c, 1.0, 0, true).unwrap();
        assert_eq!(v.points, vec![[0.7, 0.5, 0.5], [1.3, 0.5, 0.5]]);
        assert_eq!(v.intensity, Some(vec![3.0, 2.0]));
        assert_eq!(v.labels, Some(vec![7, 5]));
        assert_eq!(v.rgb, Some(vec![0xFF00_0020, 0xFF00_0010]));
        assert!(v.check_consistent().is_ok());
        assert_eq!(voxel_grid(&c, 1.0, 3, true).unwrap().len(), 0);
        assert_eq!(voxel_grid(&c, 1.0, 0, false).unwrap().intensity, None);
    }

    #[test]
    fn the_same_bits_on_any_thread_count() {
        // 300,000 points (several chunks of the parallel bounds), NaNs interspersed.
        let pts: Vec<[f32; 3]> = (0..300_000u32)
            .map(|i| {
                if i % 97 == 0 {
                    return [f32::NAN, 0.0, 0.0];
                }
                let t = i as f32 * 0.001;
                [
                    t.sin() * 0.3,
                    (t * 1.7).cos() * 0.2 - 0.05,
                    (t * 0.3).sin() * 0.1,
                ]
            })
            .collect();
        let c = PointCloud::from_points(pts);
        let run = |threads| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| voxel_grid(&c, 0.002, 0, true).unwrap().points)
        };
        let one = run(1);
        assert!(one.len() > 1000);
        assert_eq!(run(2), one);
        assert_eq!(run(3), one);
    }

    #[test]
    fn negative_coordinates_and_the_sparse_path_agree_with_the_dense_one() {
        let pts: Vec<[f32; 3]> = (0..500)
            .map(|i| {
                let t = i as f32 * 0.37;
                [t.sin() * 3.0 - 1.0, (t * 1.3).cos() * 2.0, -(t * 0.7).sin()]
            })
            .collect();
        let c = PointCloud::from_points(pts.clone());
        // A far-away outlier makes the grid sparse (radix path).
        let mut far = pts;
        far.push([5000.0, 5000.0, 5000.0]);
        let dense = voxel_grid(&c, 0.25, 0, true).unwrap();
        let sparse = voxel_grid(&PointCloud::from_points(far), 0.25, 0, true).unwrap();
        assert!(dense.len() > 50);
        // The outlier's voxel comes last: every other key keeps its relative order.
        assert_eq!(&sparse.points[..dense.len()], &dense.points[..]);
        assert_eq!(sparse.len(), dense.len() + 1);
    }

    #[test]
    fn a_tiny_leaf_on_a_large_extent_fails_clearly_or_works() {
        // 1 mm leaf over 10 km: 10^7 voxels per axis = 10^21 in all: beyond 64 bits.
        let c = PointCloud::from_points(vec![[0.0; 3], [10_000.0, 10_000.0, 10_000.0]]);
        let e = voxel_grid(&c, 0.001, 0, true).unwrap_err();
        assert!(e.contains("extent") && e.contains("voxels"), "{e}");
        // 1 mm leaf over 1 km on one axis: fine with 64-bit keys (PCL returns the input).
        let c = PointCloud::from_points(vec![[0.0; 3], [0.0005, 0.0, 0.0], [1000.0, 3.0, 2.0]]);
        assert_eq!(voxel_grid(&c, 0.001, 0, true).unwrap().len(), 2);
    }

    #[test]
    fn degenerate_inputs_do_not_panic() {
        assert!(
            voxel_grid(&PointCloud::default(), 0.01, 0, true)
                .unwrap()
                .is_empty()
        );
        let nan = PointCloud::from_points(vec![[f32::NAN; 3]; 4]);
        assert!(voxel_grid(&nan, 0.01, 0, true).unwrap().is_empty());
        let one = voxel_grid(&PointCloud::from_points(vec![[1.0; 3]]), 0.01, 0, true).unwrap();
        assert_eq!(one.points, vec![[1.0; 3]]);
        let same = PointCloud::from_points(vec![[0.3; 3]; 100]);
        assert_eq!(
            voxel_grid(&same, 0.01, 0, true).unwrap().points,
            vec![[0.3; 3]]
        );
        assert!(voxel_grid(&same, 0.0, 0, true).is_err());
    }
}
