//! Files we write open in the peer tools. Needs PCL's `pcl_pcd2ply` and Python's `open3d`
//! (both installed by `shared/tools/peer-bench/setup.sh`), so it is ignored by default:
//! `cargo test --test peers -- --ignored`.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: a failure is the report

use std::path::Path;
use std::process::Command;

fn flow(args: &[&str]) {
    let o = Command::new(env!("CARGO_BIN_EXE_flow"))
        .args(args)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
#[ignore = "needs PCL (pcl_pcd2ply) and Python open3d"]
fn pcl_and_open3d_read_what_we_write_in_every_encoding() {
    let shared = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/pcl-scans");
    let d = tempfile::tempdir().unwrap();
    let src = shared.join("table_scene_mug_stereo_textured.pcd");
    for data in ["ascii", "binary", "binary_compressed"] {
        let ours = d.path().join(format!("{data}.pcd"));
        flow(&[
            "convert",
            src.to_str().unwrap(),
            ours.to_str().unwrap(),
            "--data",
            data,
        ]);
        // PCL converts it, and gives the same PLY for every encoding but ascii's rounding.
        let ply = d.path().join(format!("{data}.ply"));
        let o = Command::new("pcl_pcd2ply")
            .args([&ours, &ply])
            .output()
            .unwrap();
        assert!(
            o.status.success() && ply.exists(),
            "{}",
            String::from_utf8_lossy(&o.stdout)
        );
        // Open3D reads the same points (to f32 rounding for ascii) and colours as from PCL's file.
        let script = format!(
            "import open3d as o3d, numpy as np\n\
             a = o3d.io.read_point_cloud('{}', remove_nan_points=False)\n\
             b = o3d.io.read_point_cloud('{}', remove_nan_points=False)\n\
             pa, pb = np.asarray(a.points), np.asarray(b.points)\n\
             assert np.array_equal(np.isnan(pa), np.isnan(pb))\n\
             m = ~np.isnan(pa).any(1)\n\
             assert np.abs(pa[m] - pb[m]).max() < 2e-7\n\
             assert np.array_equal(np.asarray(a.colors), np.asarray(b.colors))\n",
            src.display(),
            ours.display()
        );
        let o = Command::new("python3")
            .args(["-c", &script])
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "{data}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    let a = std::fs::read(d.path().join("binary.ply")).unwrap();
    let b = std::fs::read(d.path().join("binary_compressed.ply")).unwrap();
    assert_eq!(a, b);
}

/// `flow sim binpick --frames 3`: PCL converts every frame and its per-pixel truth, and
/// Open3D reads them as organized 224 × 171 clouds whose truth labels line up pixel for
/// pixel with the frame's valid returns (a NaN pixel has no instance).
#[test]
#[ignore = "needs PCL (pcl_pcd2ply) and Python open3d"]
fn pcl_and_open3d_read_simulated_frames_and_their_truth() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("sim");
    flow(&[
        "sim",
        "binpick",
        "--frames",
        "3",
        "--out",
        out.to_str().unwrap(),
    ]);
    let mut frames = Vec::new();
    let mut stack = vec![out.clone()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).unwrap().flatten() {
            let p = e.path();
            let name = p.file_name().unwrap().to_string_lossy().to_string();
            if p.is_dir() {
                stack.push(p);
            } else if name.ends_with(".pcd") && !name.ends_with(".gt.pcd") {
                frames.push(p);
            }
        }
    }
    frames.sort();
    assert_eq!(frames.len(), 3, "{frames:?}");
    for f in &frames {
        let gt = f.with_extension("gt.pcd");
        for file in [f, &gt] {
            let ply = file.with_extension("ply");
            let o = Command::new("pcl_pcd2ply")
                .args([file, &ply])
                .output()
                .unwrap();
            assert!(o.status.success() && ply.exists(), "{}", file.display());
        }
        let script = format!(
            "import open3d as o3d, numpy as np\n\
             a = o3d.io.read_point_cloud('{}', remove_nan_points=False)\n\
             t = o3d.t.io.read_point_cloud('{}')\n\
             p = np.asarray(a.points)\n\
             assert len(p) == 224 * 171, len(p)\n\
             inst = t.point['instance'].numpy().ravel()\n\
             cls = t.point['class'].numpy().ravel()\n\
             g = t.point['positions'].numpy()\n\
             nan = np.isnan(p).any(1)\n\
             assert len(inst) == len(p) and (inst[nan] < 0).all()\n\
             assert np.abs(g[~nan] - p[~nan]).max() == 0\n\
             assert (inst >= 0).sum() > 500 and ((cls >= 0) == (inst >= 0)).all()\n\
             print((inst >= 0).sum(), 'object pixels', nan.sum(), 'NaN')\n",
            f.display(),
            gt.display()
        );
        let o = Command::new("python3")
            .args(["-c", &script])
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "{}: {}",
            f.display(),
            String::from_utf8_lossy(&o.stderr)
        );
        eprintln!(
            "{}: {}",
            f.display(),
            String::from_utf8_lossy(&o.stdout).trim()
        );
    }
}
