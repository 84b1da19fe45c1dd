//! `read_cloud` / `write_cloud`: format by content on read, by extension on write.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: a failure is the report

use flow_core::cloud::PointCloud;
use flow_plugins::io::{self, Format, PcdData, WriteOptions};

fn cloud() -> PointCloud {
    let mut c = PointCloud::from_points(vec![[0.5, 1.5, -2.0], [1e-3, 2.0, 3.0], [4.0, 5.0, 6.25]]);
    c.intensity = Some(vec![1.0, 2.0, 3.0]);
    c.rgb = Some(vec![0xff112233, 0xff445566, 0xff778899]);
    c.labels = Some(vec![-1, 0, 7]);
    c
}

#[test]
fn every_extension_round_trips_and_is_sniffed_by_content() {
    let dir = tempfile::tempdir().unwrap();
    let c = cloud();
    let cases = [
        ("a.pcd", WriteOptions::default(), Format::Pcd),
        (
            "b.pcd",
            WriteOptions {
                pcd: PcdData::BinaryCompressed,
                ..Default::default()
            },
            Format::Pcd,
        ),
        (
            "c.pcd",
            WriteOptions {
                pcd: PcdData::Ascii,
                ..Default::default()
            },
            Format::Pcd,
        ),
        ("d.ply", WriteOptions::default(), Format::Ply),
        (
            "e.ply",
            WriteOptions {
                ply_ascii: true,
                ..Default::default()
            },
            Format::Ply,
        ),
        ("f.xyz", WriteOptions::default(), Format::Xyz),
        ("g.csv", WriteOptions::default(), Format::Xyz),
        ("h.txt", WriteOptions::default(), Format::Xyz),
    ];
    for (name, opts, format) in cases {
        let path = dir.path().join(name);
        io::write_cloud(&path, &c, opts).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(io::sniff(&bytes), format, "{name}");
        // The extension does not matter when reading.
        let renamed = dir.path().join(format!("{name}.bin"));
        std::fs::rename(&path, &renamed).unwrap();
        let back = io::read_cloud(&renamed).unwrap();
        assert_eq!(back.points, c.points, "{name}");
        assert_eq!(back.intensity, c.intensity, "{name}");
        assert_eq!(back.rgb, c.rgb, "{name}");
        assert_eq!(back.labels, c.labels, "{name}");
    }
}

#[test]
fn unknown_extension_and_inconsistent_cloud_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let e =
        io::write_cloud(&dir.path().join("x.las"), &cloud(), WriteOptions::default()).unwrap_err();
    assert!(
        e.to_string().contains("unknown output extension `.las`"),
        "{e}"
    );
    let mut bad = cloud();
    bad.labels = Some(vec![1]);
    let e = io::write_cloud(&dir.path().join("x.pcd"), &bad, WriteOptions::default()).unwrap_err();
    assert!(e.to_string().contains("labels has 1 entries"), "{e}");
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        0,
        "nothing left behind"
    );
    let e = io::read_cloud(&dir.path().join("missing.pcd")).unwrap_err();
    assert!(e.to_string().contains("missing.pcd"), "{e}");
}
