//! Degenerate clouds through the main graph: all points identical, coordinates of 1e30,
//! millimetre data in a metre graph. Each gives a result or a clear error, never a panic.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: a failure is the report

use std::path::Path;

mod common;
use common::*;

/// Writes a binary `x y z` PCD of the given points, organized `w × h` when they fit.
fn pcd(path: &Path, w: usize, h: usize, points: &[[f32; 3]]) {
    let mut bytes = format!(
        "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n\
         WIDTH {w}\nHEIGHT {h}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {}\nDATA binary\n",
        points.len()
    )
    .into_bytes();
    for p in points {
        for v in p {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    std::fs::write(path, bytes).unwrap();
}

#[test]
fn degenerate_clouds_give_results_or_errors_never_panics() {
    let d = tempfile::tempdir().unwrap();
    let input = d.path().join("in");
    std::fs::create_dir_all(&input).unwrap();
    // Every point the same, in the bin.
    pcd(
        &input.join("a_identical.pcd"),
        50,
        40,
        &vec![[0.01, 0.02, 0.4]; 2000],
    );
    // Coordinates of 1e30 mixed with ordinary ones (a broken driver's output).
    let huge: Vec<[f32; 3]> = (0..400)
        .map(|i| {
            if i % 2 == 0 {
                [1e30, -1e30, 1e30]
            } else {
                [
                    (i % 20) as f32 * 0.005 - 0.05,
                    (i / 20) as f32 * 0.005 - 0.05,
                    0.4,
                ]
            }
        })
        .collect();
    pcd(&input.join("b_huge.pcd"), 20, 20, &huge);
    // A plane with a box on it, in millimetres.
    let mm: Vec<[f32; 3]> = (0..60 * 60)
        .map(|i| {
            let (u, v) = ((i % 60) as f32 * 4.0 - 120.0, (i / 60) as f32 * 4.0 - 120.0);
            let z = if u.abs() < 20.0 && v.abs() < 20.0 {
                380.0
            } else {
                420.0
            };
            [u, v, z]
        })
        .collect();
    pcd(&input.join("c_millimetres.pcd"), 60, 60, &mm);
    for name in ["a_identical", "b_huge", "c_millimetres"] {
        let one = d.path().join(name);
        std::fs::create_dir_all(&one).unwrap();
        std::fs::copy(
            input.join(format!("{name}.pcd")),
            one.join(format!("{name}.pcd")),
        )
        .unwrap();
        let out = d.path().join(format!("out_{name}"));
        let o = flow_binpick(&[
            "run",
            "graphs/binpick.yaml",
            "--input",
            one.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--threads",
            "2",
        ]);
        let (_, err) = text(&o);
        assert_ne!(o.status.code(), Some(101), "{name} panicked: {err}");
        if !o.status.success() {
            // A clear error: exit 1, naming the node and the frame's file.
            assert_eq!(o.status.code(), Some(1), "{name}: {err}");
            assert!(
                err.contains("node `") && err.contains(&format!("{name}.pcd")),
                "{name}: {err}"
            );
            continue;
        }
        let j: serde_json::Value = serde_json::from_slice(
            &std::fs::read(out.join(format!("{name}.objects.json"))).unwrap(),
        )
        .unwrap();
        let objects = j["objects"].as_array().unwrap();
        for o in objects {
            let c = o["centroid"].as_array().unwrap();
            assert!(
                c.iter().all(|v| v.as_f64().is_some_and(f64::is_finite)),
                "{name}: {o}"
            );
        }
        if name == "c_millimetres" {
            assert!(
                objects.is_empty(),
                "a millimetre cloud is cropped away in a metre graph"
            );
        }
    }
}
