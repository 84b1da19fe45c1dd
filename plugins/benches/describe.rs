//! The describe family on PCL's 2,000-point reference clusters (`shared/data/reference`):
//! normals (k = 30), VFH, ESF (20,000 triples), FPFH (10 mm on a pipe, 0.5 m on the car),
//! OUR-CVFH (PCL's scales: 15 mm on a pipe, 0.5 m on the car) and the PCA box, each on one thread (as PCL's figures) and on the default rayon pool;
//! plus normals on the 38,304-point bin scene. Prints a notice and does nothing when
//! `shared/` is absent.
//!
//! Group `describe_cpu` measures process CPU time (user + system, from `/proc/self/stat`)
//! on a 1-thread rayon pool: on a shared machine wall time also counts the time other
//! processes hold the cores, CPU time does not. Group `describe_wall` is wall time on the
//! default pool (all cores).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: a failure is the report

use std::hint::black_box;
use std::path::PathBuf;

use criterion::measurement::{Measurement, ValueFormatter};
use criterion::{BenchmarkGroup, Criterion, Throughput, criterion_group, criterion_main};
use flow_core::cloud::PointCloud;
use flow_plugins::describe::{self, Neighbourhood, Orient, VfhOptions};

fn load(name: &str) -> Option<PointCloud> {
    let p = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/data/reference"
    ))
    .join(name);
    flow_plugins::io::read_cloud(&p).ok()
}

/// Process CPU time (user + system) in nanoseconds, from `/proc/self/stat` (ticks of
/// 1/100 s: use samples of a second or more).
fn cpu_ns() -> u64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = stat.rsplit_once(')').map(|(_, r)| r).unwrap_or("");
    let f: Vec<u64> = after
        .split_whitespace()
        .map(|v| v.parse().unwrap_or(0))
        .collect();
    // Fields 14 and 15 of the file: utime, stime (indices 11, 12 after the comm field).
    (f.get(11).copied().unwrap_or(0) + f.get(12).copied().unwrap_or(0)) * 10_000_000
}

/// Criterion measurement of process CPU time.
struct CpuTime;

/// Formats nanoseconds as criterion's wall-time formatter does.
struct Ns;

impl ValueFormatter for Ns {
    fn scale_values(&self, typical: f64, values: &mut [f64]) -> &'static str {
        let (f, unit) = if typical < 1e3 {
            (1.0, "ns")
        } else if typical < 1e6 {
            (1e-3, "µs")
        } else if typical < 1e9 {
            (1e-6, "ms")
        } else {
            (1e-9, "s")
        };
        for v in values.iter_mut() {
            *v *= f;
        }
        unit
    }
    fn scale_throughputs(&self, _: f64, _: &Throughput, values: &mut [f64]) -> &'static str {
        for v in values.iter_mut() {
            *v = 1e9 / *v;
        }
        "elem/s"
    }
    fn scale_for_machines(&self, _: &mut [f64]) -> &'static str {
        "ns"
    }
}

impl Measurement for CpuTime {
    type Intermediate = u64;
    type Value = u64;
    fn start(&self) -> u64 {
        cpu_ns()
    }
    fn end(&self, i: u64) -> u64 {
        cpu_ns().saturating_sub(i)
    }
    fn add(&self, a: &u64, b: &u64) -> u64 {
        a + b
    }
    fn zero(&self) -> u64 {
        0
    }
    fn to_f64(&self, v: &u64) -> f64 {
        *v as f64
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        &Ns
    }
}

fn bench(c: &mut Criterion) {
    let (Some(pipe), Some(car), Some(scene)) = (
        load("cluster_pipe_a_normals.pcd"),
        load("cluster_car_normals.pcd"),
        load("bin_scene.pcd"),
    ) else {
        eprintln!("NOTICE: shared/data/reference not found; describe benchmarks skipped");
        return;
    };
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("1-thread pool");
    let mut cpu = Criterion::default()
        .with_measurement(CpuTime)
        .configure_from_args()
        .sample_size(10)
        .measurement_time(std::time::Duration::from_secs(8));
    let mut g = cpu.benchmark_group("describe_cpu");
    run_all(&mut g, &pipe, &car, &scene, Some(&one));
    g.finish();
    let mut g = c.benchmark_group("describe_wall");
    g.sample_size(20);
    run_all(&mut g, &pipe, &car, &scene, None);
    g.finish();
}

/// Every benchmark, on `pool` when given (else the default pool).
fn run_all<M: Measurement>(
    g: &mut BenchmarkGroup<'_, M>,
    pipe: &PointCloud,
    car: &PointCloud,
    scene: &PointCloud,
    pool: Option<&rayon::ThreadPool>,
) {
    let all = |c: &PointCloud| (0..c.len()).collect::<Vec<usize>>();
    let (pipe_all, car_all) = (all(pipe), all(car));
    let empty = Vec::new();
    let pipe_n = pipe.normals.as_ref().unwrap_or(&empty);
    let car_n = car.normals.as_ref().unwrap_or(&empty);
    let run = |f: &mut (dyn FnMut() + Send)| match pool {
        Some(p) => p.install(f),
        None => f(),
    };
    g.bench_function("normals_k30_pipe_a_2000", |b| {
        b.iter(|| {
            run(&mut || {
                black_box(describe::estimate_normals(
                    &pipe.points,
                    Neighbourhood::Knn(30),
                    Orient::Viewpoint,
                    [0.0; 3],
                ));
            })
        })
    });
    g.bench_function("normals_k30_bin_scene_38304", |b| {
        b.iter(|| {
            run(&mut || {
                black_box(describe::estimate_normals(
                    &scene.points,
                    Neighbourhood::Knn(30),
                    Orient::Viewpoint,
                    [0.0; 3],
                ));
            })
        })
    });
    g.bench_function("fpfh_r10mm_pipe_a", |b| {
        b.iter(|| {
            run(&mut || {
                drop(black_box(describe::fpfh(
                    &pipe.points,
                    pipe_n,
                    &pipe_all,
                    0.01,
                )))
            })
        })
    });
    g.bench_function("fpfh_r0.5m_car", |b| {
        b.iter(|| run(&mut || drop(black_box(describe::fpfh(&car.points, car_n, &car_all, 0.5)))))
    });
    g.bench_function("vfh_pipe_a", |b| {
        b.iter(|| {
            black_box(describe::vfh(
                &pipe.points,
                pipe_n,
                &pipe_all,
                [0.0; 3],
                VfhOptions::default(),
            ))
        })
    });
    // OUR-CVFH with PCL's normals and curvature and the scales `pcl_desc` uses.
    let cvfh_cfg = |r: f64| describe::CvfhConfig {
        radius_normals_m: r,
        cluster_tolerance_m: r,
        ..describe::CvfhConfig::default()
    };
    for (name, c, all, r) in [
        ("our_cvfh_pipe_a_2000", pipe, &pipe_all, 0.015),
        ("our_cvfh_car_2000", car, &car_all, 0.5),
    ] {
        let n = c.normals.as_ref().unwrap_or(&empty);
        let k = c.curvature.as_deref().unwrap_or(&[]);
        let cfg = cvfh_cfg(r);
        g.bench_function(name, |b| {
            b.iter(|| {
                run(&mut || {
                    drop(black_box(describe::our_cvfh(
                        &c.points,
                        n,
                        k,
                        all,
                        &cfg,
                        &describe::OurCvfhOptions::default(),
                    )))
                })
            })
        });
    }
    g.bench_function("esf_pipe_a", |b| {
        b.iter(|| {
            black_box(describe::esf(
                &pipe.points,
                20_000,
                &mut flow_core::seed::rng(1),
            ))
        })
    });
    g.bench_function("obb_pipe_a", |b| {
        b.iter(|| black_box(describe::pca_obb(&pipe.points)))
    });
    g.bench_function("obb_minimal_pipe_a", |b| {
        b.iter(|| black_box(describe::minimal_obb(&pipe.points)))
    });
    g.bench_function("obb_minimal_car", |b| {
        b.iter(|| black_box(describe::minimal_obb(&car.points)))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
