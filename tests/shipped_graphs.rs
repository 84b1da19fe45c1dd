//! The shipped graphs run from a clean clone and give results worth reading.

use std::path::Path;
use std::process::Command;

#[test]
fn binpick_runs_on_the_sample_scenes_and_writes_results() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    if !root.join("../shared/data/sample").is_dir() {
        eprintln!("skipped: no shared/ folder beside the repository");
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_flow"))
        .args([
            "run",
            "graphs/binpick.yaml",
            "--out",
            d.path().to_str().unwrap(),
            "--threads",
            "2",
        ])
        .current_dir(root)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.path().join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["graph"], "binpick");
    assert_eq!(s["frames"], 6);
    // The floor is found on every frame, horizontal, 42 cm below the camera.
    let floor = &s["frame_metrics"]["floor"];
    assert_eq!(floor["found"]["min"], 1.0);
    assert!(floor["c"]["min"].as_f64().unwrap() > 0.99, "{floor}");
    assert!(
        (floor["d"]["mean"].as_f64().unwrap() + 0.42).abs() < 0.005,
        "{floor}"
    );
    // Every frame has several parts and its result files.
    assert!(
        s["frame_metrics"]["objects"]["clusters"]["min"]
            .as_f64()
            .unwrap()
            >= 3.0
    );
    for (cond, scene) in [
        ("arbitrary", "scene_0000"),
        ("piled", "scene_0001"),
        ("separated", "scene_0000"),
    ] {
        let j: serde_json::Value = serde_json::from_slice(
            &std::fs::read(d.path().join(cond).join(format!("{scene}.objects.json"))).unwrap(),
        )
        .unwrap();
        assert_eq!(
            j["classes"],
            serde_json::json!(["tee", "elbow", "straight", "threaded"])
        );
        assert!(
            j["objects"].as_array().unwrap().len() >= 3,
            "{cond}/{scene}"
        );
        assert!(
            d.path()
                .join(cond)
                .join(format!("{scene}.labeled.pcd"))
                .exists()
        );
    }
}
