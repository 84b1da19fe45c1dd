//! Fuzz targets for `flow`'s untrusted inputs: the PCD, PLY and XYZ readers and the
//! graph parser and checker. Each target takes any bytes and panics only on a bug: a
//! reader that accepts a file must return a consistent cloud that writes and reads back
//! with the same number of points; the parser and checker must answer with a graph or a
//! report that renders.
//!
//! The same functions run under libFuzzer (`cargo +nightly fuzz run pcd --features
//! libfuzzer`) and, on stable, as plain binaries ([`driver`]): over files, over stdin
//! (for AFL++ or honggfuzz without instrumentation), or with `--mutate N` for a long
//! random mutation run without a fuzzer. `docs/reliability.md` says how to run each.

use std::path::Path;
use std::sync::OnceLock;

use flow_core::cloud::{Column, ColumnData, PointCloud};
use flow_core::plugin::Mode;
use flow_core::registry::Registry;
use flow_plugins::io::{PcdData, pcd, ply, xyz};

pub mod driver;

/// A cloud a reader accepted: consistent, and it survives a write and a read.
fn accepted(c: &PointCloud, again: impl Fn(&PointCloud) -> Option<usize>) {
    let consistent = c.check_consistent();
    assert!(consistent.is_ok(), "inconsistent cloud: {consistent:?}");
    if c.len() <= 1 << 16 {
        let n = again(c);
        assert_eq!(
            n,
            Some(c.len()),
            "the cloud does not read back after writing"
        );
    }
}

/// The PCD reader (every `DATA` kind); an accepted cloud must read back as binary PCD.
pub fn pcd(data: &[u8]) {
    if let Ok(c) = pcd::parse_pcd(data, "fuzz.pcd") {
        accepted(&c, |c| {
            let bytes = pcd::encode_pcd(c, PcdData::Binary);
            pcd::parse_pcd(&bytes, "again.pcd").ok().map(|c| c.len())
        });
    }
}

/// The PLY reader (ascii and binary); an accepted cloud must read back as binary PLY.
pub fn ply(data: &[u8]) {
    if let Ok(c) = ply::parse_ply(data, "fuzz.ply") {
        accepted(&c, |c| {
            let bytes = ply::encode_ply(c, false);
            ply::parse_ply(&bytes, "again.ply").ok().map(|c| c.len())
        });
    }
}

/// The XYZ/CSV reader; an accepted cloud must read back as XYZ (an empty one, which
/// XYZ cannot hold, is not written back).
pub fn xyz(data: &[u8]) {
    if let Ok(c) = xyz::parse_xyz(data, "fuzz.xyz")
        && !c.is_empty()
    {
        accepted(&c, |c| {
            let text = xyz::encode_xyz(c, ' ');
            xyz::parse_xyz(text.as_bytes(), "again.xyz")
                .ok()
                .map(|c| c.len())
        });
    }
}

/// Every built-in plugin and the engine's `test.*` ones (what `flow check` knows).
fn registry() -> &'static Registry {
    static R: OnceLock<Registry> = OnceLock::new();
    R.get_or_init(|| {
        let mut r = Registry::new();
        flow_plugins::register(&mut r);
        flow_core::testkit::register(&mut r);
        r
    })
}

/// The graph parser, as YAML and as RON, then the checker in run and train mode: each
/// gives a graph or a report that renders.
pub fn graph(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    for name in ["fuzz.yaml", "fuzz.ron"] {
        match flow_core::spec::parse(Path::new(name), text) {
            Err(report) => assert!(!report.to_string().is_empty()),
            Ok(spec) => {
                for mode in [Mode::Run, Mode::Train] {
                    if let Err(report) = flow_core::check::check(spec.clone(), registry(), mode) {
                        assert!(!report.to_string().is_empty());
                    }
                }
            }
        }
    }
}

/// Small valid inputs for `target` (`pcd`, `ply`, `xyz`): a 12-point organized cloud with
/// NaNs, intensity, colour and extra columns, in every encoding the format has. Graph
/// seeds are files: `graphs/`, `tests/graphs/`, `tests/bad/graphs/`.
pub fn seeds(target: &str) -> Vec<(String, Vec<u8>)> {
    let n = 12;
    let mut c = PointCloud::from_points(
        (0..n)
            .map(|i| {
                let f = i as f32;
                if i % 5 == 0 {
                    [f32::NAN; 3]
                } else {
                    [f * 0.5, -f, f * f * 1e-3]
                }
            })
            .collect(),
    );
    (c.width, c.height) = (4, 3);
    c.intensity = Some((0..n).map(|i| i as f32).collect());
    c.rgb = Some(
        (0..n as u32)
            .map(|i| 0xff00_0000 | (i * 0x0001_0203))
            .collect(),
    );
    c.extra.push(Column {
        name: "ring".into(),
        count: 1,
        data: ColumnData::U16((0..n as u16).collect()),
    });
    c.extra.push(Column {
        name: "hist".into(),
        count: 2,
        data: ColumnData::I8((0..2 * n as i8).collect()),
    });
    match target {
        "pcd" => vec![
            ("ascii.pcd".into(), pcd::encode_pcd(&c, PcdData::Ascii)),
            ("binary.pcd".into(), pcd::encode_pcd(&c, PcdData::Binary)),
            (
                "compressed.pcd".into(),
                pcd::encode_pcd(&c, PcdData::BinaryCompressed),
            ),
        ],
        "ply" => vec![
            ("ascii.ply".into(), ply::encode_ply(&c, true)),
            ("binary.ply".into(), ply::encode_ply(&c, false)),
        ],
        "xyz" => vec![
            ("space.xyz".into(), xyz::encode_xyz(&c, ' ').into_bytes()),
            ("comma.csv".into(), xyz::encode_xyz(&c, ',').into_bytes()),
        ],
        _ => Vec::new(),
    }
}
