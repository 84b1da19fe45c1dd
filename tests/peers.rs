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
