//! Reading and writing a 1,000,000-point `x y z` (F4) PCD, binary and
//! binary_compressed, in memory and through a temporary file.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: a failure is the report

use criterion::{Criterion, criterion_group, criterion_main};
use flow_core::cloud::PointCloud;
use flow_plugins::io::{PcdData, pcd};
use std::hint::black_box;

/// A 1000 × 1000 organized cloud: a wavy surface with 10 % invalid (NaN) returns, like
/// a depth camera's (so that compression sees realistic data).
fn cloud() -> PointCloud {
    let (w, h) = (1000, 1000);
    let mut points = Vec::with_capacity(w * h);
    let mut seed = 0x2545_f491_u32;
    for v in 0..h {
        for u in 0..w {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            let z = 1.0
                + 0.1 * ((u as f32) * 0.01).sin() * ((v as f32) * 0.013).cos()
                + (seed >> 8) as f32 * 1e-10;
            if seed.is_multiple_of(10) {
                points.push([f32::NAN; 3]);
            } else {
                points.push([
                    (u as f32 - 500.0) * z / 500.0,
                    (v as f32 - 500.0) * z / 500.0,
                    z,
                ]);
            }
        }
    }
    let mut c = PointCloud::from_points(points);
    c.width = w;
    c.height = h;
    c
}

fn bench(c: &mut Criterion) {
    let cloud = cloud();
    let dir = tempfile::tempdir().expect("temp dir");
    let mut g = c.benchmark_group("pcd_1M_xyz");
    g.sample_size(20);
    for (name, data) in [
        ("binary", PcdData::Binary),
        ("compressed", PcdData::BinaryCompressed),
    ] {
        let bytes = pcd::encode_pcd(&cloud, data);
        let path = dir.path().join(format!("{name}.pcd"));
        pcd::write_pcd(&path, &cloud, data).expect("write");
        g.bench_function(format!("encode_{name}"), |b| {
            b.iter(|| pcd::encode_pcd(black_box(&cloud), data))
        });
        g.bench_function(format!("parse_{name}"), |b| {
            b.iter(|| pcd::parse_pcd(black_box(&bytes), "bench").expect("parse"))
        });
        g.bench_function(format!("write_file_{name}"), |b| {
            b.iter(|| pcd::write_pcd(&path, black_box(&cloud), data).expect("write"))
        });
        g.bench_function(format!("read_file_{name}"), |b| {
            b.iter(|| pcd::read_pcd(black_box(&path)).expect("read"))
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
