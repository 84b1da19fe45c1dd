//! `cluster.region_growing`: PCL's `RegionGrowing` (smooth-surface segmentation), which
//! splits touching objects where their surfaces meet at an angle.
//!
//! As PCL 1.13 (`region_growing.hpp`, smooth mode, no residual test by default): every
//! point's `neighbours` nearest points (itself included), nearest first, are its
//! neighbourhood (the order decides which seed's tangent plane the residual test uses,
//! so it matters there; tests and thresholds are in `f32`, as PCL's). Points are
//! visited by increasing curvature; an unlabelled point starts a region, grown breadth-first:
//! from a seed, an unlabelled neighbour joins when `|n_seed · n_nb| ≥ cos(smoothness)`, and
//! becomes a seed itself when its curvature is at most `curvature_threshold` (and, with
//! `residual_m`, when its distance to the seed's tangent plane is at most that). Every point
//! ends in some region; regions outside `[min_size, max_size]` are dropped. Regions come out
//! in the order they were grown.
//!
//! One addition, off by default: `radius_m` bounds the neighbourhood (PCL's k-nearest
//! search reaches across gaps between separate objects).
//!
//! Two choices where PCL leaves it open: ties in curvature are visited by lower index
//! (PCL's `std::sort` is not stable), and points with a non-finite position or normal join
//! no region (PCL would compare NaN normals).

use std::collections::VecDeque;

use flow_core::prelude::*;
use rayon::prelude::*;

use crate::describe::{Neighbourhood, Orient, estimate_normals};
use crate::geom::{Neighbour, SpatialIndex};

/// Parameters of `cluster.region_growing`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RegionGrowingParams {
    /// Neighbours per point, the point itself included (PCL's `setNumberOfNeighbours`;
    /// default 30).
    #[serde(default = "thirty")]
    #[schemars(range(min = 2))]
    pub neighbours: usize,
    /// Largest angle between a seed's normal and a neighbour's for the neighbour to join,
    /// degrees (PCL's `setSmoothnessThreshold`; default 30°, PCL's; its tutorial uses 3°).
    #[serde(default = "default_smoothness")]
    #[schemars(range(min = 0.0, max = 90.0))]
    pub smoothness_deg: f64,
    /// Points of higher curvature join regions but grow them no further (PCL's
    /// `setCurvatureThreshold`; default 0.05).
    #[serde(default = "default_curvature")]
    #[schemars(range(min = 0.0))]
    pub curvature_threshold: f64,
    /// With a value: a neighbour farther than this from the seed's tangent plane grows the
    /// region no further (PCL's residual test, off by default).
    #[serde(default)]
    #[schemars(extend("unit" = "m"), range(min = 0.0))]
    pub residual_m: Option<f64>,
    /// With a value: only neighbours within this distance count (a bound PCL's k-nearest
    /// search lacks; it keeps regions from jumping gaps between separate objects).
    #[serde(default)]
    #[schemars(extend("unit" = "m"), range(min = 0.0))]
    pub radius_m: Option<f64>,
    /// Regions below `min_size`: `drop` (default, PCL), or `isolated`: their points are
    /// clustered by distance within `radius_m`, and the clusters that come within
    /// `radius_m` of no kept region and hold `min_size` points are kept too — objects too
    /// rough to grow a large region (threads at ToF noise) instead of being lost, while
    /// the strips along creases between kept regions stay out. Needs `radius_m`.
    #[serde(default)]
    pub small_regions: SmallRegions,
    /// Smallest region kept (default 1).
    #[serde(default = "one")]
    #[schemars(range(min = 1))]
    pub min_size: usize,
    /// Largest region kept (default: no limit).
    #[serde(default)]
    #[schemars(range(min = 1))]
    pub max_size: Option<usize>,
    /// Neighbours of the normal estimate when the cloud carries no normals (PCA, oriented
    /// towards the cloud's viewpoint; default 30). A cloud's own normals and curvature are
    /// used as they are.
    #[serde(default = "thirty")]
    #[schemars(range(min = 3))]
    pub normals_k: usize,
}

/// What becomes of the regions below `min_size` (see [`RegionGrowingParams`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum SmallRegions {
    /// Dropped, as PCL does.
    #[default]
    Drop,
    /// Pooled and clustered; clusters apart from every kept region are kept.
    Isolated,
}

fn thirty() -> usize {
    30
}
fn default_smoothness() -> f64 {
    30.0
}
fn default_curvature() -> f64 {
    0.05
}
fn one() -> usize {
    1
}

impl Params for RegionGrowingParams {
    fn validate(&self) -> Vec<ParamIssue> {
        let mut v = Vec::new();
        if self.small_regions == SmallRegions::Isolated && self.radius_m.is_none() {
            v.push(ParamIssue::new(
                "small_regions",
                "`isolated` clusters the small regions within radius_m: set radius_m",
            ));
        }
        v.extend(super::size_range_issue(self.min_size, self.max_size));
        v
    }
}

/// PCL's region-growing parameters, for [`region_growing`].
#[derive(Clone, Copy, Debug)]
pub struct Growth {
    /// Neighbours per point, itself included.
    pub neighbours: usize,
    /// Largest seed-to-neighbour normal angle, radians.
    pub smoothness_rad: f64,
    /// Highest curvature of a point that grows the region further.
    pub curvature_threshold: f64,
    /// Largest distance to the seed's tangent plane of a point that grows the region.
    pub residual_m: Option<f64>,
    /// Farthest neighbour counted, when set.
    pub radius_m: Option<f64>,
}

/// The regions of `points` with these `normals` and `curvature` (see the module doc), in
/// the order they were grown, each ascending; all regions, whatever their size.
pub fn region_growing(
    points: &[[f32; 3]],
    normals: &[[f32; 3]],
    curvature: &[f32],
    g: Growth,
) -> Vec<Vec<usize>> {
    let n = points.len();
    let usable = |i: usize| {
        flow_core::cloud::is_finite(&points[i])
            && flow_core::cloud::is_finite(&normals[i])
            && curvature[i].is_finite()
    };
    let index = SpatialIndex::for_knn(points, g.neighbours);
    let reach = g.radius_m.unwrap_or(f64::INFINITY);
    // Each point's list depends on that point alone, so the parallel map is deterministic.
    let neighbours: Vec<Vec<u32>> = (0..n)
        .into_par_iter()
        .map_init(Vec::<Neighbour>::new, |knn, i| {
            if !usable(i) {
                return Vec::new();
            }
            index.nearest(&points[i], g.neighbours, knn);
            knn.iter()
                .filter(|nb| nb.distance <= reach)
                .map(|nb| nb.index as u32)
                .collect()
        })
        .collect();
    let mut order: Vec<usize> = (0..n).filter(|&i| usable(i)).collect();
    order.sort_by(|&a, &b| curvature[a].total_cmp(&curvature[b]).then(a.cmp(&b)));
    // In `f32`, as PCL's float thresholds: `cosf` of the float angle, float comparisons.
    let cos_min = (g.smoothness_rad as f32).cos();
    let (curvature_max, residual_max) =
        (g.curvature_threshold as f32, g.residual_m.map(|r| r as f32));
    let dot = |a: &[f32; 3], b: &[f32; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let mut label = vec![u32::MAX; n];
    let mut regions = Vec::new();
    let mut queue = VecDeque::new();
    for &start in &order {
        if label[start] != u32::MAX {
            continue;
        }
        let id = regions.len() as u32;
        label[start] = id;
        let mut region = vec![start];
        queue.push_back(start);
        while let Some(seed) = queue.pop_front() {
            let (sp, sn) = (&points[seed], &normals[seed]);
            for &nb in &neighbours[seed] {
                let nb = nb as usize;
                if label[nb] != u32::MAX || !usable(nb) || dot(sn, &normals[nb]).abs() < cos_min {
                    continue;
                }
                label[nb] = id;
                region.push(nb);
                let curved = curvature[nb] > curvature_max;
                let off_plane = residual_max.is_some_and(|r| {
                    let d = [
                        sp[0] - points[nb][0],
                        sp[1] - points[nb][1],
                        sp[2] - points[nb][2],
                    ];
                    dot(sn, &d).abs() > r
                });
                if !curved && !off_plane {
                    queue.push_back(nb);
                }
            }
        }
        region.sort_unstable();
        regions.push(region);
    }
    regions
}

/// The points of the `small` regions, clustered within `radius` (Euclidean clustering):
/// the clusters of `min_size` points or more with no point within `radius` of a `kept`
/// region's (indices ascending; clusters largest first, as `euclidean_clusters` gives).
fn isolated(
    points: &[[f32; 3]],
    kept: &[Vec<usize>],
    small: Vec<Vec<usize>>,
    radius: f64,
    min_size: usize,
) -> Vec<Vec<usize>> {
    let mut pool: Vec<usize> = small.into_iter().flatten().collect();
    pool.sort_unstable();
    let mut kept_points: Vec<usize> = kept.iter().flatten().copied().collect();
    kept_points.sort_unstable();
    let kept_index = SpatialIndex::for_radius_subset(points, &kept_points, radius);
    let sub: Vec<[f32; 3]> = pool.iter().map(|&i| points[i]).collect();
    super::euclidean_clusters(&sub, radius, min_size, usize::MAX)
        .into_iter()
        .map(|c| c.into_iter().map(|j| pool[j]).collect::<Vec<usize>>())
        .filter(|c| {
            !c.iter()
                .any(|&i| kept_index.has_within(&points[i], radius, 1))
        })
        .collect()
}

/// The `cluster.region_growing` plugin.
pub struct RegionGrowing;

impl Plugin for RegionGrowing {
    type Params = RegionGrowingParams;
    fn name(&self) -> &'static str {
        "cluster.region_growing"
    }
    fn doc(&self) -> &'static str {
        "region growing as PCL's RegionGrowing: smooth regions grown from the flattest points \
         through k-nearest neighbours whose normals are within `smoothness_deg`; splits \
         touching objects where their surfaces meet at an angle"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        super::ports().0
    }
    fn outputs(&self) -> Vec<PortSpec> {
        super::ports().1
    }
    fn build(&self, p: RegionGrowingParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(RegionGrowingNode(p))))
    }
}

struct RegionGrowingNode(RegionGrowingParams);

impl Node for RegionGrowingNode {
    fn process(&self, _: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let p = &self.0;
        let cloud = inputs.cloud("cloud")?;
        let pts = &cloud.points;
        let estimated;
        let (normals, curvature) = match (&cloud.normals, &cloud.curvature) {
            (Some(n), Some(c)) => (n.as_slice(), c.as_slice()),
            _ => {
                estimated = estimate_normals(
                    pts,
                    Neighbourhood::Knn(p.normals_k),
                    Orient::Viewpoint,
                    cloud.viewpoint.origin,
                );
                (estimated.normals.as_slice(), estimated.curvature.as_slice())
            }
        };
        let growth = Growth {
            neighbours: p.neighbours,
            smoothness_rad: p.smoothness_deg.to_radians(),
            curvature_threshold: p.curvature_threshold,
            residual_m: p.residual_m,
            radius_m: p.radius_m,
        };
        let max = p.max_size.unwrap_or(usize::MAX);
        let (mut kept, small): (Vec<_>, Vec<_>) = region_growing(pts, normals, curvature, growth)
            .into_iter()
            .partition(|r| r.len() >= p.min_size);
        kept.retain(|r| r.len() <= max);
        if let (SmallRegions::Isolated, Some(radius)) = (p.small_regions, p.radius_m) {
            let apart = isolated(pts, &kept, small, radius, p.min_size);
            kept.extend(apart.into_iter().filter(|c| c.len() <= max));
        }
        Ok(super::outputs(cloud, kept))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flow_core::testkit::TestNode;
    use serde_json::json;
    use std::sync::Arc;

    /// An L: a floor (z = 0, y ≥ 0) and a wall (y = 0, z > 0), 2 mm grid, 30 × 30 each;
    /// returns the points and whether each is on the wall.
    fn corner() -> (Vec<[f32; 3]>, Vec<bool>) {
        let (mut pts, mut wall) = (Vec::new(), Vec::new());
        for i in 0..30 {
            for j in 0..30 {
                let (a, b) = (i as f32 * 0.002, j as f32 * 0.002);
                pts.push([a, b, 0.0]);
                wall.push(false);
                pts.push([a, 0.0, b + 0.002]);
                wall.push(true);
            }
        }
        (pts, wall)
    }

    /// The regions' point indices, by running the node on `pts`.
    fn regions(pts: Vec<[f32; 3]>, params: serde_json::Value) -> Vec<Vec<usize>> {
        let cloud = Value::Cloud(Arc::new(PointCloud::from_points(pts)));
        let mut node = TestNode::build(&RegionGrowing, "objects", params).expect("builds");
        let out = node.run(&[("cloud", &cloud)]).expect("runs");
        let Some(Value::Objects(o)) = out.get("objects") else {
            panic!("objects expected")
        };
        o.items.iter().map(|o| o.indices.clone()).collect()
    }

    /// At PCL's tutorial settings (3°, curvature 1) the two faces are two regions, each of
    /// one face only but for the crease; a smoothness above the right angle joins them.
    #[test]
    fn splits_surfaces_meeting_at_an_angle() {
        let (pts, wall) = corner();
        let tutorial = json!({"smoothness_deg": 3.0, "curvature_threshold": 1.0, "min_size": 50});
        let r = regions(pts.clone(), tutorial);
        assert_eq!(
            r.len(),
            2,
            "{:?}",
            r.iter().map(Vec::len).collect::<Vec<_>>()
        );
        for region in &r {
            let on_wall = region.iter().filter(|&&i| wall[i]).count();
            let pure = on_wall.max(region.len() - on_wall);
            assert!(pure as f64 >= 0.95 * region.len() as f64);
            assert!(region.len() >= 800, "{}", region.len());
        }
        let joined = regions(
            pts,
            json!({"smoothness_deg": 90.0, "curvature_threshold": 1.0}),
        );
        assert_eq!(joined.len(), 1);
        assert_eq!(joined[0].len(), 1800);
    }

    /// A plane with a NaN point: one region of the plane; the NaN joins none. Regions
    /// below `min_size` are dropped.
    #[test]
    fn a_plane_is_one_region_and_nan_points_join_none() {
        let mut pts: Vec<[f32; 3]> = (0..400)
            .map(|i| [(i % 20) as f32 * 0.01, (i / 20) as f32 * 0.01, 1.0])
            .collect();
        pts.push([f32::NAN; 3]);
        pts.push([5.0, 5.0, 5.0]);
        let r = regions(pts, json!({"neighbours": 8, "min_size": 2}));
        assert_eq!(r, vec![(0..400).collect::<Vec<_>>()]);
    }

    /// A rough blob (a jittered 3 mm lattice: PCA normals point anywhere, so it grows no
    /// large region) far from the corner comes back whole with `small_regions: isolated`
    /// and is lost with `drop`; a rough blob touching the corner stays out either way.
    #[test]
    fn isolated_keeps_rough_objects_apart_from_kept_regions() {
        let (mut pts, _) = corner();
        let faces = pts.len();
        let mut state = 12345u64;
        let mut jitter = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 0.002
        };
        for origin in [[0.2f32, 0.2, 0.2], [0.03, 0.03, 0.003]] {
            for i in 0..125 {
                let l = [i % 5, (i / 5) % 5, i / 25].map(|c| c as f32 * 0.003);
                pts.push([0, 1, 2].map(|a| origin[a] + l[a] + jitter()));
            }
        }
        let params = |rule: &str| {
            json!({"smoothness_deg": 3.0, "curvature_threshold": 1.0, "min_size": 50,
                   "radius_m": 0.005, "small_regions": rule})
        };
        let far: Vec<usize> = (faces..faces + 125).collect();
        let dropped = regions(pts.clone(), params("drop"));
        assert!(
            dropped.iter().all(|r| r.iter().all(|&i| i < faces)),
            "{dropped:?}"
        );
        let kept = regions(pts, params("isolated"));
        let blob: Vec<&Vec<usize>> = kept
            .iter()
            .filter(|r| r.iter().any(|&i| i >= faces))
            .collect();
        assert_eq!(blob, vec![&far], "only the far blob, whole");
        assert_eq!(kept.len(), dropped.len() + 1);
    }

    /// `isolated` without `radius_m` is a parameter error naming the field.
    #[test]
    fn isolated_needs_a_radius() {
        let err = TestNode::build(
            &RegionGrowing,
            "objects",
            json!({"small_regions": "isolated"}),
        )
        .err()
        .expect("an error");
        assert!(err.to_string().contains("small_regions"), "{err}");
    }

    /// An empty or all-NaN cloud has no regions (and no panic).
    #[test]
    fn empty_and_all_nan_clouds_have_no_regions() {
        assert!(regions(Vec::new(), json!({})).is_empty());
        assert!(regions(vec![[f32::NAN; 3]; 50], json!({"radius_m": 0.01})).is_empty());
    }

    /// The same regions whatever the order of the points (ties broken by index, so the
    /// order changes only which region comes first).
    #[test]
    fn regions_do_not_depend_on_point_order() {
        let (pts, _) = corner();
        let params = json!({"smoothness_deg": 3.0, "curvature_threshold": 1.0});
        let mut a: Vec<Vec<usize>> = regions(pts.clone(), params.clone());
        let rev: Vec<[f32; 3]> = pts.iter().rev().copied().collect();
        let n = pts.len();
        let mut b: Vec<Vec<usize>> = regions(rev, params)
            .into_iter()
            .map(|r| {
                let mut r: Vec<usize> = r.into_iter().map(|i| n - 1 - i).collect();
                r.sort_unstable();
                r
            })
            .collect();
        a.sort();
        b.sort();
        let big = |v: &Vec<Vec<usize>>| {
            v.iter()
                .filter(|r| r.len() > 100)
                .cloned()
                .collect::<Vec<_>>()
        };
        assert_eq!(big(&a), big(&b));
    }

    /// The PCL settings of `tools/pcl-region-growing/make_references.sh` for `cluster`:
    /// the reference file's setting name, the growth, and the size range PCL kept.
    fn pcl_settings(cluster: &str) -> [(&'static str, Growth, usize, usize); 3] {
        let g = |neighbours, deg: f64, curvature_threshold, residual_m| Growth {
            neighbours,
            smoothness_rad: deg.to_radians(),
            curvature_threshold,
            residual_m,
            radius_m: None,
        };
        let residual = if cluster == "car" { 0.005 } else { 0.0005 };
        [
            ("default", g(30, 30.0, 0.05, None), 1, usize::MAX),
            ("tutorial", g(30, 3.0, 1.0, None), 1, usize::MAX),
            ("residual", g(20, 15.0, 0.1, Some(residual)), 5, 1000),
        ]
    }

    /// Regions of PCL 1.13's `RegionGrowing` on the shared reference clusters with the
    /// clusters' own normals and curvature (`plugins/tests/data/reference/region_growing/`,
    /// made by `tools/pcl-region-growing`): the same regions, point for point, in PCL's
    /// order, at PCL's defaults, its tutorial's settings, and with the residual test.
    #[test]
    fn matches_pcl_on_the_reference_clusters() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let shared = root.join("../../shared/data/reference");
        let refs = root.join("tests/data/reference/region_growing");
        for cluster in ["pipe_a", "pipe_b", "car"] {
            let path = shared.join(format!("cluster_{cluster}_normals.pcd"));
            if !path.exists() {
                eprintln!(
                    "NOTICE: {} not found (shared/ absent); PCL parity skipped",
                    path.display()
                );
                return;
            }
            let cloud = crate::io::read_cloud(&path).unwrap();
            let (normals, curvature) = (cloud.normals.unwrap(), cloud.curvature.unwrap());
            for (setting, growth, min, max) in pcl_settings(cluster) {
                let file = refs.join(format!("{cluster}_{setting}.csv"));
                let pcl: Vec<Vec<usize>> = std::fs::read_to_string(&file)
                    .unwrap()
                    .lines()
                    .map(|l| l.split(',').map(|i| i.parse().unwrap()).collect())
                    .collect();
                let ours: Vec<Vec<usize>> =
                    region_growing(&cloud.points, &normals, &curvature, growth)
                        .into_iter()
                        .filter(|r| (min..=max).contains(&r.len()))
                        .collect();
                if ours == pcl {
                    continue;
                }
                let iou = |a: &[usize], b: &[usize]| {
                    let inter = a.iter().filter(|i| b.binary_search(i).is_ok()).count();
                    inter as f64 / (a.len() + b.len() - inter) as f64
                };
                let worst = pcl
                    .iter()
                    .map(|p| ours.iter().map(|o| iou(p, o)).fold(0.0, f64::max))
                    .fold(1.0, f64::min);
                let same = pcl.iter().zip(&ours).take_while(|(a, b)| a == b).count();
                panic!(
                    "{cluster} {setting}: PCL has {} regions, ours {}; the first {same} equal; \
                     worst IoU of a PCL region with its best match {worst:.4}",
                    pcl.len(),
                    ours.len()
                );
            }
        }
    }
}
