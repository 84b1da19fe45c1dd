//! The describe family against PCL 1.13's reference outputs in
//! `shared/data/reference/` (made by `shared/tools/peer-bench/pcl_desc`): normals (k = 30,
//! viewpoint at the origin), VFH (PCL defaults), FPFH (radius 10 mm for the pipes, 0.5 m
//! for the car), ESF (statistical match against PCL's seed-to-seed spread) and OUR-CVFH
//! (regions, descriptors and SGURF transforms; 15 mm scales for the pipes, 0.5 m for the car).
//!
//! Skipped, with a notice, when `shared/` is not beside the repository.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: a failure is the report

use std::collections::BTreeMap;
use std::path::PathBuf;

use flow_core::cloud::PointCloud;
use flow_plugins::describe::{self, Neighbourhood, Orient, VfhOptions};

const CLUSTERS: [&str; 3] = ["pipe_a", "pipe_b", "car"];

fn reference_dir() -> Option<PathBuf> {
    let d =
        PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared")).join("data/reference");
    if d.join("ref_vfh.csv").is_file() {
        Some(d)
    } else {
        eprintln!(
            "NOTICE: {} not found, skipping the PCL reference test",
            d.display()
        );
        None
    }
}

fn cloud(dir: &std::path::Path, name: &str) -> PointCloud {
    flow_plugins::io::read_cloud(&dir.join(name)).expect("read reference cloud")
}

/// Rows of a reference CSV keyed by the first column; `skip` more key columns dropped.
fn csv(dir: &std::path::Path, name: &str, skip: usize) -> BTreeMap<String, Vec<Vec<f64>>> {
    let text = std::fs::read_to_string(dir.join(name)).expect("read csv");
    let mut out: BTreeMap<String, Vec<Vec<f64>>> = BTreeMap::new();
    for line in text.lines().skip(1) {
        let mut it = line.split(',');
        let key = it.next().expect("key").to_string();
        let vals: Vec<f64> = it
            .skip(skip)
            .map(|v| v.parse::<f64>().expect("number"))
            .collect();
        out.entry(key).or_default().push(vals);
    }
    out
}

fn all(c: &PointCloud) -> Vec<usize> {
    (0..c.len()).collect()
}

fn l1(a: &[f32], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (*x as f64 - y).abs()).sum()
}

#[test]
fn normals_match_pcl() {
    let Some(dir) = reference_dir() else { return };
    let refs = csv(&dir, "ref_normals.csv", 1);
    for name in CLUSTERS {
        let c = cloud(&dir, &format!("cluster_{name}.pcd"));
        let r = describe::estimate_normals(
            &c.points,
            Neighbourhood::Knn(30),
            Orient::Viewpoint,
            c.viewpoint.origin,
        );
        assert_eq!(r.invalid, 0);
        let mut angles: Vec<f64> = Vec::new();
        let mut curv_err = 0f64;
        for (i, row) in refs[name].iter().enumerate() {
            let n = r.normals[i];
            let a = n.map(f64::from);
            let d = a[0] * row[0] + a[1] * row[1] + a[2] * row[2];
            let x = [
                a[1] * row[2] - a[2] * row[1],
                a[2] * row[0] - a[0] * row[2],
                a[0] * row[1] - a[1] * row[0],
            ];
            // atan2(|a × b|, a · b): accurate for small angles, unlike acos.
            angles.push((x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt().atan2(d));
            curv_err = curv_err.max((r.curvature[i] as f64 - row[3]).abs());
        }
        angles.sort_by(f64::total_cmp);
        let (med, p99, max) = (
            angles[angles.len() / 2],
            angles[angles.len() * 99 / 100],
            angles[angles.len() - 1],
        );
        println!(
            "normals {name}: angle vs PCL median {med:.2e} p99 {p99:.2e} max {max:.2e} rad; \
             max curvature error {curv_err:.2e}"
        );
        assert!(p99 < 1e-4 && max < 1e-3, "{name}: p99 {p99} max {max}");
        assert!(curv_err < 1e-4, "{name}: curvature {curv_err}");
    }
}

#[test]
fn vfh_matches_pcl() {
    let Some(dir) = reference_dir() else { return };
    let refs = csv(&dir, "ref_vfh.csv", 0);
    for name in CLUSTERS {
        // PCL's own normals, so that the descriptor alone is compared.
        let c = cloud(&dir, &format!("cluster_{name}_normals.pcd"));
        let n = c.normals.as_ref().expect("normals");
        let h = describe::vfh(&c.points, n, &all(&c), [0.0; 3], VfhOptions::default());
        let r = &refs[name][0];
        let max = h
            .iter()
            .zip(r)
            .map(|(a, b)| (*a as f64 - b).abs())
            .fold(0.0, f64::max);
        // With our own normals the descriptor stays close too.
        let ours = describe::estimate_normals(
            &c.points,
            Neighbourhood::Knn(30),
            Orient::Viewpoint,
            [0.0; 3],
        );
        let h2 = describe::vfh(
            &c.points,
            &ours.normals,
            &all(&c),
            [0.0; 3],
            VfhOptions::default(),
        );
        println!(
            "vfh {name}: max per-bin error vs PCL {max:.2e} (PCL normals); L1 {:.3} with our normals",
            l1(&h2, r)
        );
        assert!(max < 1e-3, "{name}: max per-bin error {max}");
    }
}

/// Rotates `v` about the unit axis `a` by `angle` (Rodrigues).
fn rotate(a: [f64; 3], angle: f64, v: [f32; 3]) -> [f32; 3] {
    let v = v.map(f64::from);
    let (s, c) = angle.sin_cos();
    let d = a[0] * v[0] + a[1] * v[1] + a[2] * v[2];
    let x = [
        a[1] * v[2] - a[2] * v[1],
        a[2] * v[0] - a[0] * v[2],
        a[0] * v[1] - a[1] * v[0],
    ];
    [0, 1, 2].map(|k| (v[k] * c + x[k] * s + a[k] * d * (1.0 - c)) as f32)
}

#[test]
fn vfh_and_esf_are_invariant_to_rotation_about_the_view_axis() {
    let Some(dir) = reference_dir() else { return };
    for name in CLUSTERS {
        let c = cloud(&dir, &format!("cluster_{name}_normals.pcd"));
        let n = c.normals.as_ref().expect("normals");
        let cen = flow_core::objects::centroid(&c.points);
        let len = (cen[0] * cen[0] + cen[1] * cen[1] + cen[2] * cen[2]).sqrt();
        let axis = cen.map(|v| v / len);
        let base = describe::vfh(&c.points, n, &all(&c), [0.0; 3], VfhOptions::default());
        let e0 = describe::esf(&c.points, 20_000, &mut flow_core::seed::rng(1)).expect("esf");
        let e1 = describe::esf(&c.points, 20_000, &mut flow_core::seed::rng(2)).expect("esf");
        let spread: f64 = e0.iter().zip(&e1).map(|(a, b)| (a - b).abs() as f64).sum();
        for angle in [0.5, 2.0] {
            let p: Vec<[f32; 3]> = c.points.iter().map(|v| rotate(axis, angle, *v)).collect();
            let rn: Vec<[f32; 3]> = n.iter().map(|v| rotate(axis, angle, *v)).collect();
            let h = describe::vfh(&p, &rn, &all(&c), [0.0; 3], VfhOptions::default());
            let d: f64 = h.iter().zip(&base).map(|(a, b)| (a - b).abs() as f64).sum();
            let e = describe::esf(&p, 20_000, &mut flow_core::seed::rng(1)).expect("esf");
            let de: f64 = e.iter().zip(&e0).map(|(a, b)| (a - b).abs() as f64).sum();
            println!(
                "{name} rotated {angle} rad about the view axis: VFH L1 {d:.3} (of 400); \
                 ESF L1 {de:.4} (seed-to-seed {spread:.4})"
            );
            assert!(d < 2.0, "{name}: VFH L1 {d}");
            // ESF classifies lines on an axis-aligned voxel grid, so a rotation moves some
            // mass between its IN/OUT/MIX blocks: about as much as a change of seed.
            assert!(
                de < 2.0 * spread,
                "{name}: ESF L1 {de} vs seed spread {spread}"
            );
        }
    }
}

#[test]
fn fpfh_matches_pcl() {
    let Some(dir) = reference_dir() else { return };
    let refs = csv(&dir, "ref_fpfh.csv", 1);
    for (name, radius) in [("pipe_a", 0.010), ("pipe_b", 0.010), ("car", 0.50)] {
        let c = cloud(&dir, &format!("cluster_{name}_normals.pcd"));
        let n = c.normals.as_ref().expect("normals");
        let h = describe::fpfh(&c.points, n, &all(&c), radius);
        let mut errs: Vec<f64> = Vec::new();
        for (p, row) in refs[name].iter().enumerate() {
            let e = h[p]
                .iter()
                .zip(row)
                .map(|(a, b)| (*a as f64 - b).abs())
                .fold(0.0, f64::max);
            errs.push(e);
        }
        errs.sort_by(f64::total_cmp);
        let (med, p99, max) = (
            errs[errs.len() / 2],
            errs[errs.len() * 99 / 100],
            errs[errs.len() - 1],
        );
        println!(
            "fpfh {name} (r = {radius} m): per-point max per-bin error vs PCL: median {med:.2e} \
             p99 {p99:.2e} max {max:.2e}"
        );
        assert!(p99 < 1e-2 && max < 0.5, "{name}: p99 {p99} max {max}");
    }
}

#[test]
fn esf_matches_pcl_statistically() {
    let Some(dir) = reference_dir() else { return };
    let refs = csv(&dir, "ref_esf.csv", 1);
    let seeds = csv(&dir, "ref_esf_seeds.csv", 1);
    for name in CLUSTERS {
        let c = cloud(&dir, &format!("cluster_{name}.pcd"));
        let r = &refs[name][0];
        // PCL vs PCL: its seeds 1..10 against its seed 12345.
        let pcl: Vec<f64> = seeds[name]
            .iter()
            .map(|s| s.iter().zip(r).map(|(a, b)| (a - b).abs()).sum())
            .collect();
        let pcl_mean = pcl.iter().sum::<f64>() / pcl.len() as f64;
        let pcl_max = pcl.iter().copied().fold(0.0, f64::max);
        let ours: Vec<f64> = (1..=3u64)
            .map(|seed| {
                let h =
                    describe::esf(&c.points, 20_000, &mut flow_core::seed::rng(seed)).expect("esf");
                assert!((h.iter().sum::<f32>() - 1.0).abs() < 1e-4);
                l1(&h, r)
            })
            .collect();
        let ours_mean = ours.iter().sum::<f64>() / ours.len() as f64;
        println!(
            "esf {name}: L1 ours vs PCL mean {ours_mean:.4} (seeds 1-3: {ours:.4?}); \
             PCL vs PCL mean {pcl_mean:.4} max {pcl_max:.4}"
        );
        assert!(
            ours_mean < pcl_max,
            "{name}: {ours_mean} >= PCL's own spread {pcl_max}"
        );
    }
}

/// The OUR-CVFH scales `pcl_desc` used: PCL's defaults (15 mm) for the pipes, 0.5 m for
/// the car (metres big, 0.2–0.5 m between scan lines).
fn our_cvfh_config(name: &str) -> describe::CvfhConfig {
    let r = if name == "car" { 0.5 } else { 0.015 };
    describe::CvfhConfig {
        radius_normals_m: r,
        cluster_tolerance_m: r,
        ..describe::CvfhConfig::default()
    }
}

/// OUR-CVFH against PCL on each reference cluster, with PCL's normals and curvature (the
/// `_normals.pcd` files): the same smooth regions (count and centroids), descriptors
/// within L1 0.1 of PCL's (mass ≈ 10,000; measured at most 0.011: the angular and
/// viewpoint slots agree bin for bin, the octant slots differ by `f32` rounding of the
/// soft weights), and the same SGURF transforms within 1e-4 per rotation entry (measured
/// ≤ 1.3e-6: PCL computes the frame in `f32`, this in `f64`) and 1e-5 m in translation.
#[test]
fn our_cvfh_matches_pcl() {
    let Some(dir) = reference_dir() else { return };
    let refs = csv(&dir, "ref_ourcvfh.csv", 1);
    // cluster → [centroid (3), T (16)] per signature (signature and `valid` dropped).
    let trans = csv(&dir, "ref_ourcvfh_transforms.csv", 2);
    for name in CLUSTERS {
        let c = cloud(&dir, &format!("cluster_{name}_normals.pcd"));
        let n = c.normals.as_ref().expect("normals");
        let curv = c.curvature.as_ref().expect("curvature");
        let r = describe::our_cvfh(
            &c.points,
            n,
            curv,
            &all(&c),
            &our_cvfh_config(name),
            &describe::OurCvfhOptions::default(),
        )
        .expect("our_cvfh");
        let pcl = &refs[name];
        let pt = &trans[name];
        // PCL's regions: its distinct centroids (one per region, repeated per frame).
        let mut pcl_regions: Vec<&[f64]> = pt.iter().map(|row| &row[..3]).collect();
        pcl_regions.dedup();
        let region_of: Vec<usize> = r
            .frames_per_region
            .iter()
            .enumerate()
            .flat_map(|(g, &k)| std::iter::repeat_n(g, k))
            .collect();
        println!(
            "our_cvfh {name}: {} regions ({:?} points, {:?} frames), PCL {} regions, {} descriptors",
            r.regions.len(),
            r.regions
                .iter()
                .map(|g| g.indices.len())
                .collect::<Vec<_>>(),
            r.frames_per_region,
            pcl_regions.len(),
            pcl.len(),
        );
        assert_eq!(r.regions.len(), pcl_regions.len(), "{name}: region count");
        assert_eq!(r.descriptors.len(), pcl.len(), "{name}: descriptor count");
        assert_eq!(r.transforms.len(), pt.len(), "{name}: transform count");
        for (s, (h, p)) in r.descriptors.iter().zip(pcl).enumerate() {
            let d = l1(h, p);
            let blocks = [(0, 135), (135, 239), (239, 308)].map(|(a, b)| l1(&h[a..b], &p[a..b]));
            let t = &r.transforms[s];
            let q = &pt[s][3..];
            let rot = (0..3)
                .flat_map(|i| (0..3).map(move |k| i * 4 + k))
                .map(|k| (t[k] as f64 - q[k]).abs())
                .fold(0.0, f64::max);
            let tr = (0..3)
                .map(|k| (t[k * 4 + 3] as f64 - q[k * 4 + 3]).powi(2))
                .sum::<f64>()
                .sqrt();
            let cen = r.regions[region_of[s]].centroid;
            let dc = (0..3)
                .map(|k| (cen[k] as f64 - pt[s][k]).powi(2))
                .sum::<f64>()
                .sqrt();
            println!(
                "  descriptor {s}: L1 {d:.4} of {:.0} (angles {:.4}, octants {:.4}, viewpoint \
                 tail {:.4}); transform: rotation max |diff| {rot:.1e}, translation {tr:.1e} m; \
                 centroid {dc:.1e} m",
                p.iter().sum::<f64>(),
                blocks[0],
                blocks[1],
                blocks[2],
            );
            assert!(d < 0.1, "{name} {s}: L1 {d}");
            assert!(
                blocks[0] < 1e-3 && blocks[2] < 1e-3,
                "{name} {s}: {blocks:?}"
            );
            assert!(
                rot < 1e-4 && tr < 1e-5,
                "{name} {s}: rotation {rot} translation {tr}"
            );
            assert!(dc < 1e-5, "{name} {s}: centroid {dc}");
        }
        // With our own normals and curvature (describe.normals, k = 30): the same regions.
        let ours = describe::estimate_normals(
            &c.points,
            Neighbourhood::Knn(30),
            Orient::Viewpoint,
            [0.0; 3],
        );
        let r2 = describe::our_cvfh(
            &c.points,
            &ours.normals,
            &ours.curvature,
            &all(&c),
            &our_cvfh_config(name),
            &describe::OurCvfhOptions::default(),
        )
        .expect("our_cvfh");
        let worst = r2
            .descriptors
            .iter()
            .zip(pcl)
            .map(|(h, p)| l1(h, p))
            .fold(0.0, f64::max);
        println!(
            "  with our normals: {} regions, {} descriptors, max L1 {worst:.4}",
            r2.regions.len(),
            r2.descriptors.len()
        );
        assert_eq!(r2.regions.len(), pcl_regions.len(), "{name}: our normals");
    }
}

/// Whether every point of `c` lies in box `o`, within `tol` metres.
fn contains(o: &flow_core::truth::Obb, c: &PointCloud, tol: f64) -> bool {
    c.points.iter().all(|p| {
        (0..3).all(|k| {
            let t: f64 = (0..3)
                .map(|i| (f64::from(p[i]) - o.center[i]) * o.rotation[i][k])
                .sum();
            t.abs() <= 0.5 * o.extent[k] + tol
        })
    })
}

#[test]
fn minimal_boxes_are_within_a_thousandth_of_open3d_s() {
    let Some(dir) = reference_dir() else { return };
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/reference/obb_minimal_o3d_clusters.json"
    );
    let text = std::fs::read_to_string(path).expect("read reference");
    let o3d: serde_json::Value = serde_json::from_str(&text).expect("json");
    for name in CLUSTERS {
        let c = cloud(&dir, &format!("cluster_{name}.pcd"));
        let r = &o3d["clusters"][name];
        let volume = |o: &flow_core::truth::Obb| o.extent.iter().product::<f64>();
        let m = describe::minimal_obb(&c.points).expect("box");
        let p = describe::pca_obb(&c.points).expect("box");
        let (ours, theirs) = (volume(&m), r["minimal_volume"].as_f64().unwrap());
        eprintln!(
            "{name}: minimal {ours:.6e} (Open3D {theirs:.6e}, ratio {:.4}), PCA {:.6e} (Open3D {:.6e})",
            ours / theirs,
            volume(&p),
            r["pca_volume"].as_f64().unwrap()
        );
        assert!(
            contains(&m, &c, 1e-6),
            "{name}: a point outside the minimal box"
        );
        // Open3D searches boxes on hull edges too; ours rest on hull faces.
        assert!(
            ours <= theirs * 1.001,
            "{name}: {ours} vs Open3D's {theirs}"
        );
        assert!(ours <= volume(&p), "{name}: larger than the PCA box");
        // (Open3D's PCA box takes the covariance of the hull's vertices, ours of all
        // points, so those differ by design.)
    }
}
