//! Classifier timings, to compare with scikit-learn (`shared/tools/peer-bench`,
//! `python3 bench_py.py rf 1|2`) in the same session:
//!
//! ```sh
//! RAYON_NUM_THREADS=1 cargo bench -p flow-plugins --bench classify -- rf_
//! RAYON_NUM_THREADS=2 cargo bench -p flow-plugins --bench classify -- rf_fit
//! FLOW_BENCH_SMARTCORE=1 cargo bench -p flow-plugins --bench classify -- smartcore
//! ```
//!
//! Data: `shared/data/reference/rf_data.csv` (10,000 training rows × 8 features, 5 classes,
//! 2,000 test rows), or the file in `FLOW_RF_DATA`. The forest is scikit-learn's default:
//! 100 trees, full depth, bootstrap, ⌊√8⌋ = 2 features per split.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // benchmark code: a failure is the report

use std::path::PathBuf;

use criterion::{Criterion, criterion_group, criterion_main};
use flow_plugins::classify::forest::{Forest, ForestConfig};
use flow_plugins::classify::knn::{Database, Metric};
use std::hint::black_box;

struct RfData {
    train: Vec<f32>,
    train_y: Vec<usize>,
    test: Vec<f32>,
    test_y: Vec<usize>,
}

fn rf_data() -> Option<RfData> {
    let path = std::env::var_os("FLOW_RF_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                .join("../../shared/data/reference/rf_data.csv")
        });
    let text = std::fs::read_to_string(&path).ok()?;
    let mut x = Vec::new();
    let mut y = Vec::new();
    for line in text.lines().skip(1) {
        let v: Vec<f32> = line
            .split(',')
            .filter_map(|s| s.trim().parse().ok())
            .collect();
        if v.len() != 9 {
            return None;
        }
        x.extend_from_slice(&v[..8]);
        y.push(v[8] as usize);
    }
    let n = 10_000.min(y.len());
    Some(RfData {
        train: x[..n * 8].to_vec(),
        train_y: y[..n].to_vec(),
        test: x[n * 8..].to_vec(),
        test_y: y[n..].to_vec(),
    })
}

fn sklearn_like() -> ForestConfig {
    ForestConfig {
        n_trees: 100,
        max_features: 2,
        seed: 0,
        ..ForestConfig::default()
    }
}

fn forest(c: &mut Criterion) {
    let Some(d) = rf_data() else {
        eprintln!("rf_data.csv not found (set FLOW_RF_DATA); skipping the forest benchmarks");
        return;
    };
    let cfg = sklearn_like();
    let f = Forest::fit(&d.train, 8, &d.train_y, 5, &cfg).expect("fit");
    let correct = (0..d.test_y.len())
        .filter(|&i| f.predict(&d.test[i * 8..i * 8 + 8]) == d.test_y[i])
        .count();
    let nodes: usize = f.trees.iter().map(|t| t.len()).sum();
    eprintln!(
        "forest: test accuracy {:.4}, {} nodes per tree, {} threads",
        correct as f64 / d.test_y.len() as f64,
        nodes / f.trees.len(),
        rayon::current_num_threads()
    );
    let mut g = c.benchmark_group("rf_fit");
    g.sample_size(10);
    g.bench_function("rf_fit_100_trees_10000x8", |b| {
        b.iter(|| Forest::fit(black_box(&d.train), 8, &d.train_y, 5, &cfg).expect("fit"))
    });
    g.finish();
    let one = &d.test[..8];
    c.bench_function("rf_predict_1_sample", |b| {
        b.iter(|| f.votes(black_box(one)))
    });
    c.bench_function("rf_predict_10000", |b| {
        b.iter(|| {
            d.train
                .chunks_exact(8)
                .map(|r| f.predict(black_box(r)))
                .sum::<usize>()
        })
    });
}

fn smartcore(c: &mut Criterion) {
    use smartcore::ensemble::random_forest_classifier::{
        RandomForestClassifier, RandomForestClassifierParameters,
    };
    use smartcore::linalg::basic::matrix::DenseMatrix;
    if std::env::var_os("FLOW_BENCH_SMARTCORE").is_none() {
        return;
    }
    let Some(d) = rf_data() else { return };
    let rows: Vec<Vec<f32>> = d.train.chunks_exact(8).map(<[f32]>::to_vec).collect();
    let Ok(x) = DenseMatrix::from_2d_vec(&rows) else {
        return;
    };
    let y: Vec<u32> = d.train_y.iter().map(|&c| c as u32).collect();
    let mut g = c.benchmark_group("smartcore");
    g.sample_size(10);
    g.bench_function("smartcore_rf_fit_100_trees_10000x8", |b| {
        b.iter(|| {
            RandomForestClassifier::fit(
                &x,
                &y,
                RandomForestClassifierParameters::default()
                    .with_n_trees(100)
                    .with_seed(0),
            )
            .expect("smartcore fit")
        })
    });
    g.finish();
}

fn knn(c: &mut Criterion) {
    // A VFH-sized database (2,000 × 308, exact chi-square) and a small one (2,000 × 6,
    // kiddo): one query each.
    let mut s = 1u64;
    let mut next = move || {
        s = s
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (s >> 40) as f32 / (1u64 << 24) as f32
    };
    for (dim, metric, name) in [
        (308, Metric::ChiSquare, "knn_chi_square_2000x308_query"),
        (6, Metric::Hellinger, "knn_hellinger_kiddo_2000x6_query"),
    ] {
        let rows: Vec<f32> = (0..2000 * dim).map(|_| next()).collect();
        let classes = (0..2000).map(|i| i % 4).collect();
        let db = Database::new(dim, 4, rows, classes);
        let q: Vec<f32> = (0..dim).map(|_| next()).collect();
        db.nearest(metric, &q, 1);
        c.bench_function(name, |b| b.iter(|| db.nearest(metric, black_box(&q), 5)));
    }
}

criterion_group!(benches, forest, smartcore, knn);
criterion_main!(benches);
