//! Generation time of the simulators, one frame per iteration on one thread (the
//! simulators do not use rayon; the bench also sets a 1-thread global pool):
//! - `binpick/{separated,piled,arbitrary}`: one bin scene, placement and render with
//!   noise (`render_scene`), cycling over 32 seeds so that the mean covers many scenes;
//! - `lidar/{32,64}_beams`: one frame of a 20-frame street sequence (cycling over it);
//! - `tabletop/224x171` and `tabletop/640x480_free`: one frame of a 30-frame sequence,
//!   still and with object 0 moving.
//!
//! Issue 4's targets: < 50 ms per bin scene, < 150 ms per lidar frame, on one core.
//! `RAYON_NUM_THREADS=1 cargo bench -p flow-plugins --bench sim`.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: a failure is the report

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use flow_plugins::sim::lidar::{LidarParams, LidarSim};
use flow_plugins::sim::scene::Stacking;
use flow_plugins::sim::tabletop::{Motion, TabletopParams, TabletopSim};
use flow_plugins::sim::{BinpickParams, render_scene};

/// Frames each cycle runs through.
const CYCLE: usize = 32;

fn binpick(c: &mut Criterion) {
    let mut g = c.benchmark_group("binpick");
    g.sample_size(20);
    for stacking in [Stacking::Separated, Stacking::Piled, Stacking::Arbitrary] {
        let p = BinpickParams {
            scenes: 1,
            stacking,
            ..BinpickParams::default()
        };
        let mut seed = 0u64;
        g.bench_function(stacking.name(), |b| {
            b.iter(|| {
                seed = (seed + 1) % CYCLE as u64;
                black_box(render_scene(&p, 0, seed))
            })
        });
    }
    g.finish();
}

fn lidar(c: &mut Criterion) {
    let mut g = c.benchmark_group("lidar");
    g.sample_size(20);
    for beams in [32, 64] {
        let sim = LidarSim::new(
            LidarParams {
                frames: 20,
                sequence_length: 20,
                beams,
                ..LidarParams::default()
            },
            7,
        )
        .unwrap();
        let mut i = 0;
        g.bench_function(format!("{beams}_beams"), |b| {
            b.iter(|| {
                i = (i + 1) % 20;
                black_box(sim.render(i).unwrap())
            })
        });
    }
    g.finish();
}

fn tabletop(c: &mut Criterion) {
    let mut g = c.benchmark_group("tabletop");
    g.sample_size(20);
    let still = TabletopParams {
        frames: 30,
        sequence_length: 30,
        ..TabletopParams::default()
    };
    let vga = TabletopParams {
        width: 640,
        height: 480,
        hfov_deg: 58.0,
        vfov_deg: 45.0,
        motion: Motion::Free,
        ..still.clone()
    };
    for (name, p) in [("224x171", still), ("640x480_free", vga)] {
        let sim = TabletopSim::new(p, 7).unwrap();
        let mut i = 0;
        g.bench_function(name, |b| {
            b.iter(|| {
                i = (i + 1) % 30;
                black_box(sim.render(i).unwrap())
            })
        });
    }
    g.finish();
}

/// All groups on one thread: the simulators use no rayon, and a 1-thread global pool
/// makes sure nothing they call does.
fn one_thread(c: &mut Criterion) {
    rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build_global()
        .unwrap();
    binpick(c);
    lidar(c);
    tabletop(c);
}

criterion_group!(benches, one_thread);
criterion_main!(benches);
