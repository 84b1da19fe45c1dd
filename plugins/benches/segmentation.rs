//! Voxel grid, RANSAC plane, DBSCAN and Euclidean clustering on the shared bin scene, as
//! peer-bench times PCL and Open3D (its README lists the matching peer commands); region
//! growing on the 2,000-point reference clusters with their PCL normals, at PCL's defaults,
//! as `REPS=50 tools/pcl-region-growing/pcl_region_growing` times PCL's `RegionGrowing`.
//!
//! The 1 M-point cloud is peer-bench's `bin_scene_1m.pcd` (`FLOW_BENCH_1M`, default
//! `/tmp/peer-bench/data/bin_scene_1m.pcd`); without it, `bin_scene.pcd` is replicated 25×
//! with sub-millimetre jitter to about the same size. The benchmarks are skipped when the
//! shared scenes are absent.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: a failure is the report

use std::hint::black_box;
use std::path::Path;

use criterion::{Criterion, criterion_group, criterion_main};
use flow_core::cloud::PointCloud;
use flow_plugins::cluster::{Border, Growth, auto_eps, dbscan, euclidean_clusters, region_growing};
use flow_plugins::filter::{GroundConfig, GroundMethod, ground_split, voxel_grid};
use flow_plugins::geom::SpatialIndex;
use flow_plugins::segment::{RansacConfig, ransac_plane};

const SHARED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/reference");

fn load(path: &Path) -> Option<PointCloud> {
    path.exists()
        .then(|| flow_plugins::io::read_cloud(path).expect("readable PCD"))
}

fn million(scene: &PointCloud) -> PointCloud {
    let path = std::env::var("FLOW_BENCH_1M")
        .unwrap_or_else(|_| "/tmp/peer-bench/data/bin_scene_1m.pcd".into());
    if let Some(c) = load(Path::new(&path)) {
        return c;
    }
    eprintln!("{path} not found: replicating bin_scene.pcd 25x instead");
    let mut pts = Vec::with_capacity(scene.len() * 25);
    for k in 0..25u32 {
        let j = [(k % 5) as f32 * 2e-4, (k / 5) as f32 * 2e-4, 0.0];
        pts.extend(
            scene
                .points
                .iter()
                .map(|p| [p[0] + j[0], p[1] + j[1], p[2] + j[2]]),
        );
    }
    PointCloud::from_points(pts)
}

fn bench(c: &mut Criterion) {
    let (Some(scene), Some(nofloor)) = (
        load(&Path::new(SHARED).join("bin_scene.pcd")),
        load(&Path::new(SHARED).join("bin_scene_nofloor.pcd")),
    ) else {
        eprintln!("skipped: shared scenes not found under {SHARED}");
        return;
    };
    let big = million(&scene);
    let mut g = c.benchmark_group("segmentation");
    g.sample_size(20);
    g.bench_function(format!("voxel_grid_5mm_{}pts", big.len()), |b| {
        b.iter(|| voxel_grid(black_box(&big), 0.005, 0, true).expect("voxels"))
    });
    let cfg = RansacConfig {
        threshold: 0.005,
        max_iterations: 1000,
        probability: 1.0,
        axis: None,
        refine: true,
        seed: 12345,
    };
    g.bench_function("ransac_plane_5mm_1000it_bin_scene", |b| {
        b.iter(|| ransac_plane(black_box(&scene), &cfg))
    });
    g.bench_function(format!("dbscan_8mm_40_bin_scene_{}pts", scene.len()), |b| {
        b.iter(|| dbscan(black_box(&scene.points), 0.008, 40, Border::First))
    });
    g.bench_function("dbscan_8mm_40_bin_scene_nofloor", |b| {
        b.iter(|| dbscan(black_box(&nofloor.points), 0.008, 40, Border::First))
    });
    g.bench_function("euclidean_5mm_bin_scene_nofloor", |b| {
        b.iter(|| euclidean_clusters(black_box(&nofloor.points), 0.005, 50, 10_000_000))
    });
    g.bench_function("dbscan_auto_eps_min40_bin_scene_nofloor", |b| {
        b.iter(|| {
            let index = SpatialIndex::for_knn(black_box(&nofloor.points), 40);
            auto_eps(&index, &nofloor.points, 40)
        })
    });
    let pcl_defaults = Growth {
        neighbours: 30,
        smoothness_rad: 30f64.to_radians(),
        curvature_threshold: 0.05,
        residual_m: None,
        radius_m: None,
    };
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("1-thread pool");
    for name in ["pipe_a", "car"] {
        let Some(c) = load(&Path::new(SHARED).join(format!("cluster_{name}_normals.pcd"))) else {
            continue;
        };
        let (Some(normals), Some(curvature)) = (&c.normals, &c.curvature) else {
            panic!("cluster_{name}_normals.pcd has normals and curvature");
        };
        let grow = || region_growing(black_box(&c.points), normals, curvature, pcl_defaults);
        g.bench_function(format!("region_growing_pcl_defaults_{name}_1thread"), |b| {
            b.iter(|| one.install(grow))
        });
        g.bench_function(format!("region_growing_pcl_defaults_{name}"), |b| {
            b.iter(grow)
        });
    }
    if let (Some(lidar), Some(noground)) = (
        load(&Path::new(SHARED).join("lidar_frame.pcd")),
        load(&Path::new(SHARED).join("lidar_frame_noground.pcd")),
    ) {
        let cfg = GroundConfig {
            method: GroundMethod::Grid,
            threshold: 0.2,
            cell: 1.0,
            max_slope_deg: 15.0,
            max_step: 0.15,
            sensor_height: None,
        };
        g.bench_function("ground_grid_1m_lidar_frame", |b| {
            b.iter(|| ground_split(black_box(&lidar), &cfg).expect("ground"))
        });
        // RANSAC on the 120 k-point frame: the road, 20 cm, all 1000 iterations.
        let road = RansacConfig {
            threshold: 0.2,
            max_iterations: 1000,
            probability: 1.0,
            axis: None,
            refine: true,
            seed: 12345,
        };
        g.bench_function(
            format!("ransac_plane_0.2m_1000it_lidar_frame_{}pts", lidar.len()),
            |b| b.iter(|| ransac_plane(black_box(&lidar), &road)),
        );
        // `graphs/lidar.yaml`'s clustering; the whole frame (ground included) as well.
        g.bench_function("dbscan_0.9m_8_lidar_noground", |b| {
            b.iter(|| dbscan(black_box(&noground.points), 0.9, 8, Border::First))
        });
        g.bench_function(
            format!("dbscan_0.9m_8_lidar_frame_{}pts", lidar.len()),
            |b| b.iter(|| dbscan(black_box(&lidar.points), 0.9, 8, Border::First)),
        );
        g.bench_function("euclidean_0.5m_lidar_noground", |b| {
            b.iter(|| euclidean_clusters(black_box(&noground.points), 0.5, 1, usize::MAX))
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
