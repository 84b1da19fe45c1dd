//! Real PCL-written PCD files (shared/data/pcl-scans) and the sample scenes
//! (shared/data/sample) read with the right size, fields, layout and valid points;
//! our binary_compressed output matches PCL's layout byte for byte.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: a failure is the report

use flow_core::cloud::{ColumnData, PointCloud};
use flow_plugins::io::{self, PcdData, pcd};
use std::path::{Path, PathBuf};

fn shared() -> Option<PathBuf> {
    let p = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data"));
    if p.is_dir() {
        Some(p.to_path_buf())
    } else {
        eprintln!(
            "NOTICE: {} is absent; skipping the shared-data tests",
            p.display()
        );
        None
    }
}

/// What the pcl-scans README lists: file, fields, width, height, DATA, valid points.
const SCANS: &[(&str, &str, usize, usize, &str, usize)] = &[
    (
        "table_scene_mug_stereo_textured.pcd",
        "x y z rgba",
        640,
        480,
        "binary_compressed",
        209280,
    ),
    (
        "milk_cartoon_all_small_clorox.pcd",
        "x y z rgba",
        640,
        480,
        "binary_compressed",
        241407,
    ),
    (
        "five_people.pcd",
        "x y z rgba",
        640,
        480,
        "binary_compressed",
        239075,
    ),
    (
        "office1.pcd",
        "x y z rgb",
        640,
        480,
        "binary_compressed",
        254456,
    ),
    (
        "grabber_sequence_frame_20121214T142255.814212.pcd",
        "x y z rgba",
        640,
        480,
        "binary_compressed",
        271575,
    ),
    (
        "grabber_sequence_frame_20121214T142256.068683.pcd",
        "x y z rgba",
        640,
        480,
        "binary_compressed",
        271395,
    ),
    (
        "grabber_sequence_frame_20121214T142256.332395.pcd",
        "x y z rgba",
        640,
        480,
        "binary_compressed",
        271328,
    ),
    (
        "cturtle.pcd",
        "x y z intensity",
        167198,
        1,
        "binary_compressed",
        167198,
    ),
    ("car6.pcd", "x y z", 10031, 1, "binary_compressed", 10031),
    ("lamppost.pcd", "x y z", 1771, 1, "ascii", 1771),
    (
        "bun0.pcd",
        "x y z normal_x normal_y normal_z curvature",
        397,
        1,
        "ascii",
        397,
    ),
    ("milk.pcd", "x y z", 13704, 1, "binary_compressed", 13704),
    (
        "milk_color.pcd",
        "x y z rgba",
        13704,
        1,
        "binary_compressed",
        13704,
    ),
    (
        "colored_cloud.pcd",
        "x y z rgb normal_x normal_y normal_z curvature",
        1,
        1000,
        "binary",
        1000,
    ),
    (
        "sac_plane_test.pcd",
        "x y z normal_x normal_y normal_z curvature",
        3283,
        1,
        "ascii",
        3283,
    ),
    (
        "noisy_slice_displaced.pcd",
        "x y z",
        3782,
        1,
        "binary_compressed",
        3782,
    ),
];

/// The attribute names a cloud carries, in PCD terms (for comparing with FIELDS).
fn attributes(c: &PointCloud) -> Vec<&str> {
    let mut v = vec!["x", "y", "z"];
    if c.normals.is_some() {
        v.extend(["normal_x", "normal_y", "normal_z"]);
    }
    if c.curvature.is_some() {
        v.push("curvature");
    }
    if c.intensity.is_some() {
        v.push("intensity");
    }
    if c.rgb.is_some() {
        v.push("rgb");
    }
    if c.labels.is_some() {
        v.push("label");
    }
    v.extend(c.extra.iter().map(|c| c.name.as_str()));
    v
}

fn header_value<'a>(bytes: &'a [u8], key: &str) -> &'a str {
    let text = std::str::from_utf8(&bytes[..bytes.len().min(1024)])
        .unwrap_or_else(|e| std::str::from_utf8(&bytes[..e.valid_up_to()]).unwrap());
    text.lines()
        .find_map(|l| l.strip_prefix(key).map(str::trim))
        .unwrap_or("")
}

#[test]
fn pcl_scans_read_with_listed_size_fields_layout_and_valid_points() {
    let Some(root) = shared() else { return };
    for &(file, fields, w, h, data, valid) in SCANS {
        let path = root.join("pcl-scans").join(file);
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(header_value(&bytes, "DATA "), data, "{file}");
        let c = pcd::read_pcd(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((c.width, c.height, c.len()), (w, h, w * h), "{file}");
        let mut want: Vec<&str> = fields
            .split(' ')
            .map(|f| if f == "rgba" { "rgb" } else { f })
            .collect();
        let mut got = attributes(&c);
        want.sort();
        got.sort();
        assert_eq!(got, want, "{file}");
        assert_eq!(c.valid_count(), valid, "{file}");
        assert!(c.check_consistent().is_ok());
        // read_cloud sniffs the same thing.
        assert_eq!(io::read_cloud(&path).unwrap().len(), c.len());
    }
}

#[test]
fn organized_scans_keep_nan_at_their_pixel() {
    let Some(root) = shared() else { return };
    let c = pcd::read_pcd(&root.join("pcl-scans/five_people.pcd")).unwrap();
    assert!(c.is_organized());
    let invalid = c.len() - c.valid_count();
    assert!(
        invalid > c.len() / 10,
        "expected many invalid returns, got {invalid}"
    );
    let c = pcd::read_pcd(&root.join("pcl-scans/office1.pcd")).unwrap();
    // rgb packed into an F4: the colour bits are kept, alpha included.
    let rgb = c.rgb.unwrap();
    assert!(rgb.iter().any(|&v| v & 0x00ff_ffff != 0));
}

#[test]
fn sample_scenes_read_with_their_fields() {
    let Some(root) = shared() else { return };
    let mut files = Vec::new();
    collect_pcd(&root.join("sample"), &mut files);
    files.sort();
    assert_eq!(files.len(), 18, "{files:?}");
    for path in files {
        let bytes = std::fs::read(&path).unwrap();
        let w: usize = header_value(&bytes, "WIDTH ").parse().unwrap();
        let h: usize = header_value(&bytes, "HEIGHT ").parse().unwrap();
        let c = io::read_cloud(&path).unwrap_or_else(|e| panic!("{e}"));
        let name = path.display().to_string();
        assert_eq!((c.width, c.height, c.len()), (w, h, w * h), "{name}");
        let extra: Vec<&str> = c.extra.iter().map(|c| c.name.as_str()).collect();
        if name.ends_with(".gt.pcd") {
            assert_eq!(extra, ["instance", "class"], "{name}");
            assert!(matches!(c.extra[0].data, ColumnData::I32(_)));
        } else if name.contains("/lidar/") {
            assert!(c.intensity.is_some(), "{name}");
            assert_eq!(extra, ["ring"], "{name}");
            assert!(matches!(c.extra[0].data, ColumnData::U16(_)));
        } else {
            assert_eq!((w, h), (224, 171), "{name}");
            assert!(extra.is_empty() && c.valid_count() < c.len(), "{name}");
        }
    }
}

fn collect_pcd(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            collect_pcd(&p, out);
        } else if p.extension().is_some_and(|e| e == "pcd") {
            out.push(p);
        }
    }
}

/// A minimal LZF decoder written from the format description, independent of the
/// library's, to check what we write against PCL's layout.
fn lzf_decode(mut input: &[u8]) -> Vec<u8> {
    let mut out: Vec<u8> = Vec::new();
    while let Some((&ctrl, rest)) = input.split_first() {
        input = rest;
        if ctrl < 32 {
            let n = ctrl as usize + 1;
            out.extend_from_slice(&input[..n]);
            input = &input[n..];
        } else {
            let mut len = (ctrl >> 5) as usize;
            if len == 7 {
                len += input[0] as usize;
                input = &input[1..];
            }
            let off = (((ctrl & 0x1f) as usize) << 8) + input[0] as usize + 1;
            input = &input[1..];
            for _ in 0..len + 2 {
                out.push(out[out.len() - off]);
            }
        }
    }
    out
}

/// The decompressed payload of a binary_compressed file, and the sizes it declares.
fn payload(bytes: &[u8]) -> (Vec<u8>, usize) {
    let at = bytes
        .windows(23)
        .position(|w| w == b"DATA binary_compressed\n")
        .expect("a binary_compressed file")
        + 23;
    let u32_at = |i: usize| u32::from_le_bytes(bytes[i..i + 4].try_into().unwrap()) as usize;
    let (packed, unpacked) = (u32_at(at), u32_at(at + 4));
    let raw = lzf_decode(&bytes[at + 8..at + 8 + packed]);
    assert_eq!(raw.len(), unpacked);
    (raw, unpacked)
}

#[test]
fn our_compressed_output_matches_pcl_layout_byte_for_byte() {
    let Some(root) = shared() else { return };
    for &(file, _, _, _, data, _) in SCANS {
        if data != "binary_compressed" {
            continue;
        }
        let pcl_bytes = std::fs::read(root.join("pcl-scans").join(file)).unwrap();
        let cloud = pcd::parse_pcd(&pcl_bytes, file).unwrap();
        let ours = pcd::encode_pcd(&cloud, PcdData::BinaryCompressed);
        // Same field sizes and types as PCL's header (rgba U4 becomes rgb F4: same bits).
        for key in ["SIZE ", "COUNT ", "WIDTH ", "HEIGHT ", "POINTS "] {
            assert_eq!(
                header_value(&ours, key),
                header_value(&pcl_bytes, key),
                "{file} {key}"
            );
        }
        let (pcl_raw, _) = payload(&pcl_bytes);
        let (our_raw, _) = payload(&ours);
        assert!(
            pcl_raw == our_raw,
            "{file}: decompressed payload differs from PCL's"
        );
        // And reading our file gives back the same cloud, NaN bits included.
        let back = pcd::parse_pcd(&ours, file).unwrap();
        let bits = |c: &PointCloud| {
            c.points
                .iter()
                .flatten()
                .map(|v| v.to_bits())
                .collect::<Vec<_>>()
        };
        assert_eq!(bits(&back), bits(&cloud), "{file}");
        assert_eq!(back.rgb, cloud.rgb);
        assert_eq!(back.intensity.is_some(), cloud.intensity.is_some());
    }
}

#[test]
fn compressed_payload_is_field_by_field() {
    let Some(root) = shared() else { return };
    let bytes = std::fs::read(root.join("pcl-scans/milk_color.pcd")).unwrap();
    let cloud = pcd::parse_pcd(&bytes, "milk_color").unwrap();
    let (raw, _) = payload(&pcd::encode_pcd(&cloud, PcdData::BinaryCompressed));
    let n = cloud.len();
    let f = |i: usize| f32::from_le_bytes(raw[4 * i..4 * i + 4].try_into().unwrap());
    for (i, p) in cloud.points.iter().enumerate().step_by(97) {
        assert_eq!(
            [f(i).to_bits(), f(n + i).to_bits(), f(2 * n + i).to_bits()],
            p.map(f32::to_bits)
        );
        let rgb = u32::from_le_bytes(raw[12 * n + 4 * i..12 * n + 4 * i + 4].try_into().unwrap());
        assert_eq!(rgb, cloud.rgb.as_ref().unwrap()[i]);
    }
}

#[test]
fn scans_round_trip_through_every_encoding() {
    let Some(root) = shared() else { return };
    for file in [
        "colored_cloud.pcd",
        "bun0.pcd",
        "cturtle.pcd",
        "office1.pcd",
    ] {
        let c = pcd::read_pcd(&root.join("pcl-scans").join(file)).unwrap();
        let dir = tempfile::tempdir().unwrap();
        for data in [PcdData::Ascii, PcdData::Binary, PcdData::BinaryCompressed] {
            let out = dir.path().join(format!("{data}.pcd"));
            pcd::write_pcd(&out, &c, data).unwrap();
            let back = pcd::read_pcd(&out).unwrap();
            let nan_eq = |a: f32, b: f32| a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan());
            assert!(
                c.points
                    .iter()
                    .flatten()
                    .zip(back.points.iter().flatten())
                    .all(|(a, b)| nan_eq(*a, *b)),
                "{file} {data}"
            );
            assert_eq!(back.rgb, c.rgb, "{file} {data}");
            assert_eq!(back.normals.is_some(), c.normals.is_some());
            assert_eq!((back.width, back.height), (c.width, c.height));
        }
        // No temporary file is left behind.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 3);
    }
}
