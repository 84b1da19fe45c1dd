//! A Breiman random forest of CART trees (Gini), written here rather than taken from
//! smartcore.
//!
//! Why not smartcore 0.7: its tree scans *every* training row at every node, for every
//! candidate feature (`find_best_split` walks the full presorted column and skips rows
//! outside the node), so a tree costs O(nodes · n · mtry); its forest fits trees one after
//! the other, and the per-tree entry point that takes a bootstrap and `mtry` is
//! crate-private. Measured on `shared/data/reference/rf_data.csv` (10,000 × 8, 100 trees,
//! full depth, 2-core machine, release): smartcore 5.5 s sequential, 5.9 s as 100
//! one-tree forests on rayon, against about 1.3 s for scikit-learn (1 job). This forest
//! sorts only the node's rows for each candidate feature (O(n log n) per level), like
//! scikit-learn's best splitter.
//!
//! Semantics follow scikit-learn's `RandomForestClassifier`: each tree draws a bootstrap
//! of n rows with replacement (kept as per-row weights); at each node features are drawn
//! without replacement until `mtry` non-constant ones were tried (constant ones do not
//! count); the split maximises the weighted Gini decrease, thresholds lie midway between
//! consecutive distinct values and `x <= threshold` goes left; a node is a leaf when pure,
//! at `max_depth`, or with fewer than `min_samples_split` distinct rows. A forest's scores
//! are vote fractions (each tree votes its leaf's majority class).
//!
//! Trees are fitted in parallel with rayon; tree `t` draws from `rng(seed + t)`, so the
//! forest does not depend on the thread count.

use flow_core::seed::rng;
use rand::Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Marks a leaf in [`Tree::feature`].
const LEAF: u32 = u32::MAX;

/// How a forest is grown.
#[derive(Clone, Debug, PartialEq)]
pub struct ForestConfig {
    /// Number of trees.
    pub n_trees: usize,
    /// Deepest level a node may sit at (root = 0); `None`: grow until pure.
    pub max_depth: Option<usize>,
    /// Nodes with fewer distinct rows are leaves.
    pub min_samples_split: usize,
    /// Each child keeps at least this many distinct rows.
    pub min_samples_leaf: usize,
    /// Features tried per split (clamped to 1..=d).
    pub max_features: usize,
    /// Draw a bootstrap per tree (else every tree sees every row once).
    pub bootstrap: bool,
    /// Tree `t` draws from `rng(seed + t)`.
    pub seed: u64,
}

impl Default for ForestConfig {
    fn default() -> Self {
        ForestConfig {
            n_trees: 100,
            max_depth: None,
            min_samples_split: 2,
            min_samples_leaf: 1,
            max_features: 1,
            bootstrap: true,
            seed: 0,
        }
    }
}

/// One tree, as three parallel arrays. Node `i` is a leaf when `feature[i]` is
/// `u32::MAX` (its class is `next[i]`); otherwise its children are `next[i]` (taken when
/// `x[feature[i]] <= threshold[i]`) and `next[i] + 1`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Tree {
    /// Split feature per node, `u32::MAX` for a leaf.
    pub feature: Vec<u32>,
    /// Split threshold per node (0 for a leaf).
    pub threshold: Vec<f32>,
    /// Left child per split node; class per leaf.
    pub next: Vec<u32>,
}

impl Tree {
    /// The class of the leaf `x` falls in (`x` has the forest's feature count).
    #[inline]
    pub fn leaf_class(&self, x: &[f32]) -> usize {
        let mut i = 0usize;
        loop {
            let f = self.feature[i];
            if f == LEAF {
                return self.next[i] as usize;
            }
            i = self.next[i] as usize + usize::from(x[f as usize] > self.threshold[i]);
        }
    }

    /// Number of nodes.
    pub fn len(&self) -> usize {
        self.feature.len()
    }

    /// True for a tree without nodes (never produced by fitting).
    pub fn is_empty(&self) -> bool {
        self.feature.is_empty()
    }

    /// Depth of the deepest leaf (root = 0).
    pub fn depth(&self) -> usize {
        let mut depth = vec![0usize; self.len()];
        let mut max = 0;
        for i in 0..self.len() {
            if self.feature[i] != LEAF {
                let l = self.next[i] as usize;
                let child = depth[i] + 1;
                for c in [l, l + 1] {
                    if let Some(d) = depth.get_mut(c) {
                        *d = child;
                        max = max.max(child);
                    }
                }
            }
        }
        max
    }

    fn check(&self, d: usize, k: usize) -> Result<(), String> {
        let n = self.len();
        if n == 0 || self.threshold.len() != n || self.next.len() != n {
            return Err("a tree's arrays are empty or of different lengths".into());
        }
        for i in 0..n {
            let (f, next) = (self.feature[i], self.next[i] as usize);
            if f == LEAF {
                if next >= k {
                    return Err(format!("a leaf names class {next} of {k}"));
                }
            } else if f as usize >= d || next <= i || next + 1 >= n {
                // Children after their parent guarantee that a descent ends.
                return Err(format!("node {i} has an invalid feature or child"));
            }
        }
        Ok(())
    }
}

/// A fitted forest.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Forest {
    /// Input length.
    pub n_features: usize,
    /// Number of classes voted for.
    pub n_classes: usize,
    /// The trees.
    pub trees: Vec<Tree>,
}

impl Forest {
    /// Fits a forest on `x` (row-major, `d` values per row) with labels `y` (< `n_classes`).
    pub fn fit(
        x: &[f32],
        d: usize,
        y: &[usize],
        n_classes: usize,
        cfg: &ForestConfig,
    ) -> Result<Forest, String> {
        let n = y.len();
        if n == 0 || d == 0 || x.len() != n * d {
            return Err(format!(
                "cannot fit a forest on {n} rows of {d} values ({} given)",
                x.len()
            ));
        }
        if n >= u32::MAX as usize || d >= u32::MAX as usize {
            return Err("too many rows or features for a forest".into());
        }
        if let Some(c) = y.iter().find(|&&c| c >= n_classes) {
            return Err(format!("label {c} for {n_classes} classes"));
        }
        if x.iter().any(|v| !v.is_finite()) {
            return Err("the training data holds a non-finite value".into());
        }
        if cfg.n_trees == 0 {
            return Err("a forest needs at least one tree".into());
        }
        // Column-major copy: a split reads one feature of many rows. `+ 0.0` folds -0.0.
        let cols: Vec<Vec<f32>> = (0..d)
            .map(|j| (0..n).map(|i| x[i * d + j] + 0.0).collect())
            .collect();
        let y: Vec<u32> = y.iter().map(|&c| c as u32).collect();
        let data = Data {
            cols: &cols,
            y: &y,
            n_classes,
        };
        let trees = (0..cfg.n_trees)
            .into_par_iter()
            .map(|t| grow(&data, cfg, cfg.seed.wrapping_add(t as u64)))
            .collect();
        Ok(Forest {
            n_features: d,
            n_classes,
            trees,
        })
    }

    /// Vote fraction per class for one input.
    pub fn votes(&self, x: &[f32]) -> Vec<f64> {
        let mut v = vec![0.0; self.n_classes];
        if x.len() != self.n_features || self.trees.is_empty() {
            return v;
        }
        for t in &self.trees {
            v[t.leaf_class(x)] += 1.0;
        }
        let n = self.trees.len() as f64;
        v.iter_mut().for_each(|s| *s /= n);
        v
    }

    /// The majority vote for one input (the lowest class on ties).
    pub fn predict(&self, x: &[f32]) -> usize {
        let v = self.votes(x);
        let mut best = 0;
        for (i, &s) in v.iter().enumerate() {
            if s > v[best] {
                best = i;
            }
        }
        best
    }

    /// Checks that a loaded forest is well formed for `d` inputs and `k` classes.
    pub fn check(&self, d: usize, k: usize) -> Result<(), String> {
        if self.n_features != d || self.n_classes != k {
            return Err(format!(
                "the forest takes {} inputs and {} classes, the header says {d} and {k}",
                self.n_features, self.n_classes
            ));
        }
        if self.trees.is_empty() {
            return Err("the forest has no tree".into());
        }
        self.trees.iter().try_for_each(|t| t.check(d, k))
    }
}

struct Data<'a> {
    cols: &'a [Vec<f32>],
    y: &'a [u32],
    n_classes: usize,
}

/// A sortable key of a finite `f32`: the order of the keys is the order of the values.
#[inline]
fn key(v: f32) -> u32 {
    let b = v.to_bits();
    if b & 0x8000_0000 != 0 {
        !b
    } else {
        b | 0x8000_0000
    }
}

/// The value of a [`key`].
#[inline]
fn unkey(k: u32) -> f32 {
    f32::from_bits(if k & 0x8000_0000 != 0 {
        k & 0x7FFF_FFFF
    } else {
        !k
    })
}

struct Split {
    feature: usize,
    threshold: f32,
}

/// Grows one tree from `rng(seed)`.
fn grow(data: &Data, cfg: &ForestConfig, seed: u64) -> Tree {
    let n = data.y.len();
    let d = data.cols.len();
    let k = data.n_classes;
    let mut r = rng(seed);
    let mut w = vec![0u32; n];
    if cfg.bootstrap {
        for _ in 0..n {
            w[r.random_range(0..n)] += 1;
        }
    } else {
        w.fill(1);
    }
    let mut rows: Vec<u32> = (0..n as u32).filter(|&i| w[i as usize] > 0).collect();
    let mtry = cfg.max_features.clamp(1, d);
    let max_depth = cfg.max_depth.unwrap_or(usize::MAX);
    let min_split = cfg.min_samples_split.max(2);
    let min_leaf = cfg.min_samples_leaf.max(1);

    let mut tree = Tree::default();
    let push = |t: &mut Tree| {
        t.feature.push(LEAF);
        t.threshold.push(0.0);
        t.next.push(0);
    };
    push(&mut tree);
    let mut stack = vec![(0usize, 0usize, rows.len(), 0usize)];
    let mut counts = vec![0u64; k];
    let mut feats: Vec<usize> = (0..d).collect();
    let mut buf: Vec<u64> = Vec::with_capacity(rows.len());
    let mut left = vec![0u64; k];
    let mut right = vec![0u64; k];
    while let Some((node, s, e, depth)) = stack.pop() {
        counts.fill(0);
        for &i in &rows[s..e] {
            counts[data.y[i as usize] as usize] += u64::from(w[i as usize]);
        }
        let majority = argmax(&counts);
        tree.next[node] = majority as u32;
        let pure = counts.iter().filter(|&&c| c > 0).count() <= 1;
        let m = e - s;
        if pure || depth >= max_depth || m < min_split || m < 2 * min_leaf {
            continue;
        }
        let total: u64 = counts.iter().sum();
        let mut best: Option<(f64, Split)> = None;
        let mut tried = 0;
        for i in 0..d {
            if tried >= mtry {
                break;
            }
            let j = r.random_range(i..d);
            feats.swap(i, j);
            let f = feats[i];
            let col = &data.cols[f];
            buf.clear();
            buf.extend(
                rows[s..e]
                    .iter()
                    .map(|&i| (u64::from(key(col[i as usize])) << 32) | u64::from(i)),
            );
            buf.sort_unstable();
            let (first, last) = (buf[0] >> 32, buf[m - 1] >> 32);
            if first == last {
                continue; // constant here: does not count as tried
            }
            tried += 1;
            left.fill(0);
            right.copy_from_slice(&counts);
            let mut lsq = 0u64;
            let mut rsq: u64 = counts.iter().map(|c| c * c).sum();
            let (mut wl, mut wr) = (0u64, total);
            for p in 0..m - 1 {
                let row = (buf[p] & 0xFFFF_FFFF) as usize;
                let c = data.y[row] as usize;
                let wi = u64::from(w[row]);
                lsq += (2 * left[c] + wi) * wi;
                left[c] += wi;
                rsq -= (2 * right[c] - wi) * wi;
                right[c] -= wi;
                wl += wi;
                wr -= wi;
                let (v, vn) = (buf[p] >> 32, buf[p + 1] >> 32);
                if v == vn || p + 1 < min_leaf || m - p - 1 < min_leaf {
                    continue;
                }
                // Minimising weighted Gini = maximising Σ l²/wl + Σ r²/wr.
                let score = lsq as f64 / wl as f64 + rsq as f64 / wr as f64;
                if best.as_ref().is_none_or(|(b, _)| score > *b) {
                    let (a, b) = (unkey(v as u32), unkey(vn as u32));
                    let mut t = a * 0.5 + b * 0.5;
                    if !(a <= t && t < b) {
                        t = a;
                    }
                    best = Some((
                        score,
                        Split {
                            feature: f,
                            threshold: t,
                        },
                    ));
                }
            }
        }
        let Some((_, split)) = best else {
            continue;
        };
        // Partition the node's rows: `<= threshold` first.
        let col = &data.cols[split.feature];
        let seg = &mut rows[s..e];
        let mut lo = 0;
        for q in 0..seg.len() {
            if col[seg[q] as usize] <= split.threshold {
                seg.swap(lo, q);
                lo += 1;
            }
        }
        let mid = s + lo;
        let l = tree.len();
        push(&mut tree);
        push(&mut tree);
        tree.feature[node] = split.feature as u32;
        tree.threshold[node] = split.threshold;
        tree.next[node] = l as u32;
        stack.push((l + 1, mid, e, depth + 1));
        stack.push((l, s, mid, depth + 1));
    }
    tree
}

fn argmax(c: &[u64]) -> usize {
    let mut best = 0;
    for (i, &v) in c.iter().enumerate() {
        if v > c[best] {
            best = i;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two interleaved spirals would be hard; four Gaussian-ish blobs in 3-D are enough.
    pub(crate) fn blobs(n: usize, seed: u64) -> (Vec<f32>, Vec<usize>) {
        let mut r = rng(seed);
        let centres = [
            [0.0, 0.0, 0.0],
            [3.0, 0.0, 0.0],
            [0.0, 3.0, 0.0],
            [0.0, 0.0, 3.0],
        ];
        let mut x = Vec::new();
        let mut y = Vec::new();
        for i in 0..n {
            let c = i % 4;
            for m in centres[c] {
                let noise: f32 = (0..4).map(|_| r.random::<f32>() - 0.5).sum();
                x.push(m + noise);
            }
            y.push(c);
        }
        (x, y)
    }

    #[test]
    fn keys_sort_like_values() {
        let vals = [-3.5f32, -1e-30, 0.0, 1e-30, 2.0, f32::MAX, f32::MIN];
        for a in vals {
            assert_eq!(unkey(key(a)), a);
            for b in vals {
                assert_eq!(a < b, key(a) < key(b), "{a} {b}");
            }
        }
    }

    #[test]
    fn separable_blobs_are_learned() {
        let (x, y) = blobs(800, 1);
        let cfg = ForestConfig {
            n_trees: 30,
            max_features: 1,
            seed: 5,
            ..Default::default()
        };
        let f = Forest::fit(&x, 3, &y, 4, &cfg).unwrap();
        f.check(3, 4).unwrap();
        let (xt, yt) = blobs(400, 2);
        let correct = (0..400)
            .filter(|&i| f.predict(&xt[i * 3..i * 3 + 3]) == yt[i])
            .count();
        assert!(correct >= 380, "{correct}/400");
        let v = f.votes(&[3.0, 0.0, 0.0]);
        assert!((v.iter().sum::<f64>() - 1.0).abs() < 1e-9);
        assert!(v[1] > 0.9, "{v:?}");
    }

    #[test]
    fn depth_and_split_limits_hold() {
        let (x, y) = blobs(400, 3);
        let cfg = ForestConfig {
            n_trees: 5,
            max_depth: Some(2),
            max_features: 3,
            ..Default::default()
        };
        let f = Forest::fit(&x, 3, &y, 4, &cfg).unwrap();
        assert!(f.trees.iter().all(|t| t.depth() <= 2 && t.len() <= 7));
        // A single tree without bootstrap, all features, grown to purity fits its data.
        let cfg = ForestConfig {
            n_trees: 1,
            max_features: 3,
            bootstrap: false,
            ..Default::default()
        };
        let f = Forest::fit(&x, 3, &y, 4, &cfg).unwrap();
        assert!((0..400).all(|i| f.predict(&x[i * 3..i * 3 + 3]) == y[i]));
        // A leaf needs `min_samples_leaf` rows: with 150 no tree goes past a few splits.
        let cfg = ForestConfig {
            n_trees: 2,
            min_samples_leaf: 150,
            ..cfg
        };
        let f = Forest::fit(&x, 3, &y, 4, &cfg).unwrap();
        assert!(f.trees.iter().all(|t| t.len() <= 3), "{}", f.trees[0].len());
    }

    #[test]
    fn the_forest_does_not_depend_on_the_thread_count() {
        let (x, y) = blobs(300, 4);
        let cfg = ForestConfig {
            n_trees: 12,
            seed: 9,
            ..Default::default()
        };
        let fit = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| Forest::fit(&x, 3, &y, 4, &cfg).unwrap())
        };
        let a = serde_json::to_string(&fit(1)).unwrap();
        let b = serde_json::to_string(&fit(2)).unwrap();
        assert_eq!(a, b);
        let other = Forest::fit(&x, 3, &y, 4, &ForestConfig { seed: 10, ..cfg }).unwrap();
        assert_ne!(a, serde_json::to_string(&other).unwrap());
    }

    #[test]
    fn bad_inputs_and_damaged_models_are_refused() {
        assert!(Forest::fit(&[], 3, &[], 2, &ForestConfig::default()).is_err());
        assert!(Forest::fit(&[f32::NAN], 1, &[0], 2, &ForestConfig::default()).is_err());
        assert!(Forest::fit(&[1.0], 1, &[5], 2, &ForestConfig::default()).is_err());
        let (x, y) = blobs(40, 5);
        let mut f = Forest::fit(
            &x,
            3,
            &y,
            4,
            &ForestConfig {
                n_trees: 2,
                ..Default::default()
            },
        )
        .unwrap();
        assert!(f.check(4, 4).is_err());
        f.trees[0].next[0] = 0;
        assert!(f.check(3, 4).is_err());
        // Constant data: one leaf per tree.
        let f = Forest::fit(
            &[1.0; 10],
            1,
            &[0, 1, 0, 1, 0, 1, 0, 1, 0, 1],
            2,
            &ForestConfig::default(),
        )
        .unwrap();
        assert!(f.trees.iter().all(|t| t.len() == 1));
    }
}
