//! Segmentation, clustering and voxel-grid outputs against the peers (PCL 1.13, Open3D
//! 0.20) and the shared scenes' ground truth. Reference files: `tests/data/reference/`
//! (README.md there says how they were made); scenes: `shared/data/reference/`, beside the
//! repository root. Tests print a notice and pass when the shared folder is absent.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: a failure is the report

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use flow_core::cloud::PointCloud;
use flow_plugins::cluster::{Border, dbscan, euclidean_clusters};
use flow_plugins::filter::voxel_grid;
use flow_plugins::segment::{RansacConfig, ransac_plane};

const SHARED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/reference");
const REFS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/reference");

/// The shared scene `name`, or `None` (with a notice) when shared/ is absent.
fn scene(name: &str) -> Option<PointCloud> {
    let path = Path::new(SHARED).join(name);
    if !path.exists() {
        eprintln!("skipped: {} not found (shared/ absent)", path.display());
        return None;
    }
    Some(flow_plugins::io::read_cloud(&path).unwrap())
}

fn reference(name: &str) -> PathBuf {
    Path::new(REFS).join(name)
}

fn read_labels(name: &str) -> Vec<i64> {
    std::fs::read_to_string(reference(name))
        .unwrap()
        .lines()
        .map(|l| l.trim().parse().unwrap())
        .collect()
}

fn read_json(name: &str) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(reference(name)).unwrap()).unwrap()
}

/// A little-endian `<i4` 1-D `.npy` array.
fn read_npy_i32(path: &Path) -> Vec<i32> {
    let b = std::fs::read(path).unwrap();
    assert_eq!(&b[..6], b"\x93NUMPY");
    let header_len = u16::from_le_bytes([b[8], b[9]]) as usize;
    let header = std::str::from_utf8(&b[10..10 + header_len]).unwrap();
    assert!(
        header.contains("'<i4'") && header.contains("False"),
        "{header}"
    );
    b[10 + header_len..]
        .chunks_exact(4)
        .map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

/// Adjusted Rand index of two labellings (every label value, noise included, is a class).
fn adjusted_rand_index(a: &[i64], b: &[i64]) -> f64 {
    assert_eq!(a.len(), b.len());
    let c2 = |n: f64| n * (n - 1.0) / 2.0;
    let mut pairs: HashMap<(i64, i64), f64> = HashMap::new();
    let mut ra: HashMap<i64, f64> = HashMap::new();
    let mut rb: HashMap<i64, f64> = HashMap::new();
    for (&x, &y) in a.iter().zip(b) {
        *pairs.entry((x, y)).or_default() += 1.0;
        *ra.entry(x).or_default() += 1.0;
        *rb.entry(y).or_default() += 1.0;
    }
    let index: f64 = pairs.values().map(|&n| c2(n)).sum();
    let sa: f64 = ra.values().map(|&n| c2(n)).sum();
    let sb: f64 = rb.values().map(|&n| c2(n)).sum();
    let expected = sa * sb / c2(a.len() as f64);
    let max = (sa + sb) / 2.0;
    if max == expected {
        return 1.0;
    }
    (index - expected) / (max - expected)
}

fn labels_of(clusters: &[Vec<usize>], n: usize) -> Vec<i64> {
    let mut l = vec![-1i64; n];
    for (c, idx) in clusters.iter().enumerate() {
        for &i in idx {
            l[i] = c as i64;
        }
    }
    l
}

#[test]
fn dbscan_labels_equal_open3d_on_the_bin_scene() {
    let Some(cloud) = scene("bin_scene_nofloor.pcd") else {
        return;
    };
    let ours: Vec<i64> = dbscan(&cloud.points, 0.008, 40, Border::First)
        .into_iter()
        .map(i64::from)
        .collect();
    let o3d = read_labels("dbscan_o3d_nofloor_eps008_min40.txt");
    let ari = adjusted_rand_index(&ours, &o3d);
    let clusters = o3d.iter().max().unwrap() + 1;
    eprintln!("DBSCAN vs Open3D: ARI {ari}, {clusters} clusters");
    assert_eq!(ari, 1.0);
    // Open3D numbers clusters by their lowest seed index, as we do: labels are identical.
    assert_eq!(ours, o3d);
}

#[test]
fn dbscan_border_exclude_keeps_only_core_points() {
    let Some(cloud) = scene("bin_scene_nofloor.pcd") else {
        return;
    };
    let first = dbscan(&cloud.points, 0.008, 40, Border::First);
    let core = dbscan(&cloud.points, 0.008, 40, Border::Exclude);
    // Every core label agrees with the default; excluding borders only adds noise.
    for (&f, &c) in first.iter().zip(&core) {
        assert!(c == f || c == -1);
    }
    assert!(core.iter().filter(|&&c| c < 0).count() >= first.iter().filter(|&&c| c < 0).count());
}

#[test]
fn dbscan_recovers_the_ground_truth_pipes() {
    let Some(cloud) = scene("bin_scene_nofloor.pcd") else {
        return;
    };
    let truth: Vec<i64> = read_npy_i32(&Path::new(SHARED).join("bin_scene_nofloor_labels.npy"))
        .into_iter()
        .map(i64::from)
        .collect();
    let ours: Vec<i64> = dbscan(&cloud.points, 0.008, 40, Border::First)
        .into_iter()
        .map(i64::from)
        .collect();
    let ari = adjusted_rand_index(&ours, &truth);
    eprintln!("DBSCAN vs ground truth: ARI {ari:.4}");
    // 12 pipes, some touching: Open3D itself finds 10 clusters here.
    assert!(ari > 0.8, "ARI {ari}");
}

#[test]
fn euclidean_clusters_equal_pcl_on_the_bin_scene() {
    let Some(cloud) = scene("bin_scene_nofloor.pcd") else {
        return;
    };
    let ours = euclidean_clusters(&cloud.points, 0.005, 50, 10_000_000);
    let pcl = read_labels("euclid_pcl_nofloor_tol005_min50.txt");
    let sizes: Vec<usize> = ours.iter().map(Vec::len).collect();
    let pcl_sizes: Vec<usize> = read_json("euclid_pcl_nofloor_tol005_min50.json")["sizes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    eprintln!("Euclidean sizes: ours {sizes:?}, PCL {pcl_sizes:?}");
    assert_eq!(sizes, pcl_sizes);
    // PCL's order is largest first too; all sizes differ here, so labels are identical.
    assert_eq!(labels_of(&ours, cloud.len()), pcl);
}

fn ransac_cfg(threshold: f64, probability: f64) -> RansacConfig {
    RansacConfig {
        threshold,
        max_iterations: 1000,
        probability,
        axis: None,
        refine: true,
        seed: 12345,
    }
}

#[test]
fn ransac_inliers_within_one_percent_of_pcl() {
    let Some(cloud) = scene("bin_scene.pcd") else {
        return;
    };
    for (thr, prob, file) in [
        (0.004, 0.99, "ransac_pcl_bin_scene_0.004.json"),
        (0.005, 0.99, "ransac_pcl_bin_scene_0.005.json"),
        (0.005, 1.0, "ransac_pcl_bin_scene_0.005_p1.json"),
    ] {
        let pcl = read_json(file);
        let want = pcl["inliers"].as_u64().unwrap() as f64;
        let fit = ransac_plane(&cloud, &ransac_cfg(thr, prob)).unwrap();
        let got = fit.inliers.len() as f64;
        let rel = (got - want).abs() / want;
        eprintln!(
            "RANSAC thr {thr} p {prob}: ours {got} inliers ({} it), PCL {want} ({} it), diff {:.3} %",
            fit.iterations,
            pcl["iterations_run"],
            100.0 * rel
        );
        assert!(rel <= 0.01, "{got} vs {want}");
        // Same plane: normals parallel, offsets within a millimetre (PCL's sign may differ).
        let c: Vec<f64> = pcl["coefficients"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        let [a, b, cc, d] = fit.coefficients;
        let dot = a * c[0] + b * c[1] + cc * c[2];
        assert!(dot.abs() > 0.9999, "normal {:?} vs {c:?}", fit.coefficients);
        assert!((d - dot.signum() * c[3]).abs() < 1e-3);
    }
}

#[test]
fn ransac_floor_matches_the_ground_truth_and_the_axis_constraint() {
    let Some(cloud) = scene("bin_scene.pcd") else {
        return;
    };
    let truth = read_npy_i32(&Path::new(SHARED).join("bin_scene_labels.npy"));
    let floor = truth.iter().filter(|&&l| l == -1).count();
    let mut cfg = ransac_cfg(0.004, 0.99);
    cfg.axis = Some(([0.0, 0.0, 1.0], 10f64.to_radians().cos()));
    let fit = ransac_plane(&cloud, &cfg).unwrap();
    let hits = fit.inliers.iter().filter(|&&i| truth[i] == -1).count();
    eprintln!(
        "RANSAC floor: {} inliers, {hits} of {floor} floor points",
        fit.inliers.len()
    );
    assert!(hits as f64 >= 0.99 * floor as f64);
    assert!((fit.inliers.len() - hits) as f64 <= 0.01 * floor as f64);
    // Oriented along the axis: the normal points +z, towards the floor from the camera.
    assert!(fit.coefficients[2] > 0.999);
}

#[test]
fn voxel_grid_equals_pcl_on_the_bin_scene() {
    let Some(cloud) = scene("bin_scene.pcd") else {
        return;
    };
    let ours = voxel_grid(&cloud, 0.005, 0, true).unwrap();
    let pcl: Vec<[f64; 3]> = std::fs::read_to_string(reference("voxel_pcl_bin_scene_leaf005.txt"))
        .unwrap()
        .lines()
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|t| t.parse().unwrap()).collect();
            [v[0], v[1], v[2]]
        })
        .collect();
    let want = read_json("voxel_pcl_bin_scene_leaf005.json")["out_points"]
        .as_u64()
        .unwrap() as usize;
    assert_eq!(pcl.len(), want);
    eprintln!("voxel grid: ours {} points, PCL {want}", ours.len());
    assert_eq!(ours.len(), want);
    let mut worst = 0.0f64;
    for (p, q) in ours.points.iter().zip(&pcl) {
        for k in 0..3 {
            worst = worst.max((p[k] as f64 - q[k]).abs());
        }
    }
    eprintln!("voxel grid: largest coordinate difference {worst:.2e} m");
    assert!(worst <= 1e-6, "{worst}");
}
