//! One `track.particle_filter` step (resample, weight, update) at 1,000 particles on a
//! `sim.tabletop` frame: the moving object's points (4 mm voxels) as the reference, the
//! whole frame (4 mm voxels) as the input, the estimate 5 mm and 0.05 rad off.
//! `epsilon` is lowered so that the KLD bound never stops the resampling before 1,000.
//! Also the ICP refinement (`refine_iterations: 10`) of that estimate on its own.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: a failure is the report

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use flow_core::cloud::PointCloud;
use flow_core::seed::rng;
use flow_plugins::filter::voxel_grid;
use flow_plugins::sim::tabletop::{Motion, TabletopParams, TabletopSim};
use flow_plugins::track::particle_filter::{Filter, ParticleFilterParams, Reference, Scene, State};

fn setup() -> (PointCloud, Filter, ParticleFilterParams) {
    let sim = TabletopSim::new(
        TabletopParams {
            frames: 2,
            sequence_length: 2,
            motion: Motion::Free,
            ..TabletopParams::default()
        },
        7,
    )
    .unwrap();
    let f = sim.render(0).unwrap();
    let inst = f.truth.as_ref().unwrap().instance.clone().unwrap();
    let own: Vec<usize> = (0..inst.len()).filter(|&i| inst[i] == 0).collect();
    let object = f.cloud.select(&own);
    let finite: Vec<usize> = f.cloud.valid_indices();
    let scene = voxel_grid(&f.cloud.select(&finite), 0.004, 0, false).unwrap();
    let p: ParticleFilterParams = serde_json::from_value(serde_json::json!({
        "initial_particles": 1000,
        "epsilon": 0.001
    }))
    .unwrap();
    let r = Reference::new(&object, None, Some(0.004), false).unwrap();
    eprintln!(
        "reference {} points, input {} points, 1000 particles",
        r.points.len(),
        scene.len()
    );
    let mut filter = Filter::new(r, &p, &mut rng(1));
    let s = filter.estimate.0;
    filter.estimate = State([s[0] + 0.005, s[1], s[2], 0.05, 0.0, 0.0]);
    if let Some(dir) = std::env::var_os("FLOW_TRACK_DUMP") {
        dump(std::path::Path::new(&dir), &scene, &filter);
    }
    (scene, filter, p)
}

/// Writes the bench's input for `tools/pcl-tracker/` (PCL's tracker on the same data):
/// `scene.pcd`, `reference.pcd` (relative to its centroid) and `pose.txt` (the
/// estimate: x y z roll pitch yaw).
fn dump(dir: &std::path::Path, scene: &PointCloud, filter: &Filter) {
    use flow_plugins::io::{PcdData, pcd::write_pcd};
    std::fs::create_dir_all(dir).unwrap();
    write_pcd(&dir.join("scene.pcd"), scene, PcdData::Binary).unwrap();
    let r = filter.reference.points.iter().map(|p| p.map(|c| c as f32));
    let reference = PointCloud::from_points(r.collect());
    write_pcd(&dir.join("reference.pcd"), &reference, PcdData::Binary).unwrap();
    let pose: Vec<String> = filter.estimate.0.iter().map(|v| v.to_string()).collect();
    std::fs::write(dir.join("pose.txt"), pose.join(" ") + "\n").unwrap();
    eprintln!("wrote {}", dir.display());
}

fn bench(c: &mut Criterion) {
    let (cloud, filter, p) = setup();
    let mut warm = filter.clone();
    let (lo, hi) = warm.crop_box(p.maximum_distance_m);
    let scene = Scene::new(&cloud, lo, hi, p.maximum_distance_m);
    // The first step only weights; later ones resample too.
    warm.step(&scene, &p, &mut rng(2));
    let mut g = c.benchmark_group("particle_filter");
    g.sample_size(20);
    g.bench_function("step_1000_particles", |b| {
        b.iter(|| {
            let mut f = warm.clone();
            let (lo, hi) = f.crop_box(p.maximum_distance_m);
            let scene = Scene::new(&cloud, lo, hi, p.maximum_distance_m);
            let s = f.step(&scene, &p, &mut rng(3));
            assert_eq!(f.particles.len(), 1000);
            black_box(s)
        })
    });
    // The ICP refinement (`refine_iterations: 10`) alone, from the offset estimate.
    let (lo, hi) = filter.crop_box(p.maximum_distance_m);
    let scene = Scene::new(&cloud, lo, hi, p.maximum_distance_m);
    g.bench_function("icp_refine_10_iterations", |b| {
        b.iter(|| black_box(filter.refine(filter.estimate, &scene, 10)))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
