//! The one iterative training loop every network shares (the MLP and the RBF network's
//! output layer here; the deep networks later): mini-batches, Adam or SGD with momentum,
//! L2 weight decay, early stopping on a seeded validation split, an indicatif progress bar
//! per epoch (loss and accuracy; hidden when stderr is not a terminal and in tests), and a
//! checkpoint every few seconds that a later run resumes from.
//!
//! Reproducible: the split draws from `rng(seed)`, the batches of epoch `e` from
//! `rng(seed + 1 + e)`, and every gradient is summed in row order on one thread, so a
//! run, or a run resumed from its checkpoint, gives the same parameters bit for bit.
//! The checkpoint stores floats as their bit patterns and is only resumed when its
//! fingerprint (configuration, seed, data and parameter count) matches; it is removed when
//! training completes.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use flow_core::prelude::*;
use flow_core::seed::rng;
use rand::Rng;
use serde::{Deserialize, Serialize};

/// Seconds between checkpoints.
const CHECKPOINT_EVERY_S: f64 = 5.0;

/// The training rows: standardised inputs (row-major, `d` each) and classes.
#[derive(Clone, Debug, PartialEq)]
pub struct Rows {
    /// Inputs, row-major.
    pub x: Vec<f64>,
    /// Values per row.
    pub d: usize,
    /// Class of every row.
    pub y: Vec<usize>,
}

impl Rows {
    /// Row `i`.
    pub fn row(&self, i: usize) -> &[f64] {
        &self.x[i * self.d..(i + 1) * self.d]
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.y.len()
    }

    /// True without rows.
    pub fn is_empty(&self) -> bool {
        self.y.is_empty()
    }
}

/// A model the loop trains: a flat parameter vector, a loss and its gradient.
pub trait Trainable {
    /// Mean loss over rows `batch` of `data`; its gradient is added to `grad`.
    fn loss_grad(&self, params: &[f64], data: &Rows, batch: &[usize], grad: &mut [f64]) -> f64;
    /// The predicted class of one row.
    fn classify(&self, params: &[f64], x: &[f64]) -> usize;
}

/// The optimiser.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Optimizer {
    /// Adam (β₁ 0.9, β₂ 0.999, ε 1e-8).
    #[default]
    Adam,
    /// Stochastic gradient descent with momentum.
    Sgd,
}

/// How the loop runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LoopConfig {
    /// Optimiser.
    pub optimizer: Optimizer,
    /// Step size.
    pub learning_rate: f64,
    /// Momentum of SGD.
    pub momentum: f64,
    /// Rows per gradient step.
    pub batch_size: usize,
    /// Most epochs.
    pub epochs: usize,
    /// Stop after this many epochs without a better validation loss (0: never).
    pub patience: usize,
    /// Share of the rows held out for validation (0: early stopping on the training loss).
    pub validation: f64,
    /// L2 penalty on every parameter, added to the gradient as `weight_decay · p`.
    pub weight_decay: f64,
}

impl Default for LoopConfig {
    fn default() -> Self {
        LoopConfig {
            optimizer: Optimizer::Adam,
            learning_rate: 0.01,
            momentum: 0.9,
            batch_size: 32,
            epochs: 200,
            patience: 20,
            validation: 0.2,
            weight_decay: 0.0,
        }
    }
}

/// What one epoch measured.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Epoch {
    /// Mean training loss over the epoch's batches.
    pub loss: f64,
    /// Validation loss (the training loss without a validation split).
    pub val_loss: f64,
    /// Validation accuracy (training accuracy without a split).
    pub val_accuracy: f64,
}

/// The result of training.
#[derive(Clone, Debug, PartialEq)]
pub struct Outcome {
    /// The parameters of the best epoch.
    pub params: Vec<f64>,
    /// Epochs run (including resumed ones).
    pub epochs: usize,
    /// The epoch (from 0) whose parameters were kept.
    pub best_epoch: usize,
    /// Per-epoch measurements.
    pub history: Vec<Epoch>,
    /// False when `budget` stopped the run early (the checkpoint is kept).
    pub finished: bool,
}

#[derive(Serialize, Deserialize)]
struct Checkpoint {
    fingerprint: String,
    epoch: usize,
    params: Vec<u64>,
    m: Vec<u64>,
    v: Vec<u64>,
    steps: u64,
    best: Vec<u64>,
    best_loss: u64,
    best_epoch: usize,
    wait: usize,
    history: Vec<Epoch>,
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}
fn unbits(v: &[u64]) -> Vec<f64> {
    v.iter().map(|&x| f64::from_bits(x)).collect()
}

fn fingerprint(cfg: &LoopConfig, seed: u64, data: &Rows, n_params: usize) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |x: u64| {
        for b in x.to_le_bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    };
    eat(seed);
    eat(n_params as u64);
    eat(data.d as u64);
    data.x.iter().for_each(|v| eat(v.to_bits()));
    data.y.iter().for_each(|&c| eat(c as u64));
    format!(
        "{h:016x} {}",
        serde_json::to_string(cfg).unwrap_or_default()
    )
}

/// Where the checkpoint of a model file lives: `<model>.ckpt.json`.
pub fn checkpoint_path(model: &Path) -> PathBuf {
    let mut s = model.as_os_str().to_owned();
    s.push(".ckpt.json");
    PathBuf::from(s)
}

/// One call of [`train`]: its seed, checkpoint, epoch budget and progress label.
#[derive(Clone, Copy, Debug, Default)]
pub struct RunOptions<'a> {
    /// Seed of the split and of every epoch's batches.
    pub seed: u64,
    /// Save state here every few seconds, and resume from it when it matches.
    pub checkpoint: Option<&'a Path>,
    /// Most epochs for this call (the outcome is then unfinished, the checkpoint kept).
    pub budget: Option<usize>,
    /// Prefix of the progress bar.
    pub label: &'a str,
}

/// Trains `model` from `init` on `data` (see the module doc).
pub fn train(
    model: &impl Trainable,
    init: Vec<f64>,
    data: &Rows,
    cfg: &LoopConfig,
    run: &RunOptions,
) -> Result<Outcome, String> {
    let RunOptions {
        seed,
        checkpoint,
        budget,
        label,
    } = *run;
    let n = data.len();
    if n == 0 {
        return Err("no training rows".into());
    }
    let np = init.len();
    // Seeded validation split.
    let mut order: Vec<usize> = (0..n).collect();
    let mut r = rng(seed);
    for i in (1..n).rev() {
        let j = r.random_range(0..=i);
        order.swap(i, j);
    }
    let n_val = ((n as f64) * cfg.validation.clamp(0.0, 0.9)).round() as usize;
    let n_val = if n - n_val.min(n) == 0 { 0 } else { n_val };
    let (val, train_rows) = order.split_at(n_val);
    let mut train_rows = train_rows.to_vec();
    train_rows.sort_unstable();
    let mut val = val.to_vec();
    val.sort_unstable();
    let eval_rows: &[usize] = if val.is_empty() { &train_rows } else { &val };

    let fp = fingerprint(cfg, seed, data, np);
    let mut params = init;
    let mut m = vec![0.0; np];
    let mut v = vec![0.0; np];
    let mut steps = 0u64;
    let mut best = params.clone();
    let mut best_loss = f64::INFINITY;
    let mut best_epoch = 0;
    let mut wait = 0;
    let mut history = Vec::new();
    let mut start = 0;
    if let Some(c) = checkpoint
        .and_then(|p| std::fs::read(p).ok())
        .and_then(|b| serde_json::from_slice::<Checkpoint>(&b).ok())
        .filter(|c| c.fingerprint == fp && c.params.len() == np)
    {
        start = c.epoch;
        params = unbits(&c.params);
        m = unbits(&c.m);
        v = unbits(&c.v);
        steps = c.steps;
        best = unbits(&c.best);
        best_loss = f64::from_bits(c.best_loss);
        best_epoch = c.best_epoch;
        wait = c.wait;
        history = c.history;
    }

    let bar = progress(cfg.epochs, label);
    bar.set_position(start as u64);
    let batch = cfg.batch_size.max(1);
    let mut grad = vec![0.0; np];
    let mut finished = true;
    let mut stopped = cfg.patience > 0 && wait >= cfg.patience;
    let mut epoch = start;
    let mut last_save = std::time::Instant::now();
    while epoch < cfg.epochs && !stopped {
        if budget.is_some_and(|b| epoch >= start + b) {
            finished = false;
            break;
        }
        let mut er = rng(seed.wrapping_add(1).wrapping_add(epoch as u64));
        let mut rows = train_rows.clone();
        for i in (1..rows.len()).rev() {
            let j = er.random_range(0..=i);
            rows.swap(i, j);
        }
        let mut loss_sum = 0.0;
        for b in rows.chunks(batch) {
            grad.fill(0.0);
            loss_sum += model.loss_grad(&params, data, b, &mut grad) * b.len() as f64;
            if cfg.weight_decay > 0.0 {
                for (g, p) in grad.iter_mut().zip(&params) {
                    *g += cfg.weight_decay * p;
                }
            }
            steps += 1;
            step(cfg, &mut params, &grad, &mut m, &mut v, steps);
        }
        let loss = loss_sum / rows.len().max(1) as f64;
        let mut scratch = vec![0.0; np];
        let val_loss = model.loss_grad(&params, data, eval_rows, &mut scratch);
        let correct = eval_rows
            .iter()
            .filter(|&&i| model.classify(&params, data.row(i)) == data.y[i])
            .count();
        let val_accuracy = correct as f64 / eval_rows.len().max(1) as f64;
        history.push(Epoch {
            loss,
            val_loss,
            val_accuracy,
        });
        if !params.iter().all(|p| p.is_finite()) {
            bar.finish_and_clear();
            return Err(format!(
                "training diverged at epoch {epoch} (non-finite parameters); lower learning_rate"
            ));
        }
        if val_loss < best_loss {
            best_loss = val_loss;
            best.copy_from_slice(&params);
            best_epoch = epoch;
            wait = 0;
        } else {
            wait += 1;
        }
        epoch += 1;
        stopped = cfg.patience > 0 && wait >= cfg.patience;
        bar.set_position(epoch as u64);
        bar.set_message(format!(
            "loss {loss:.4} val {val_loss:.4} acc {:.1} %",
            100.0 * val_accuracy
        ));
        // Saved every few seconds (a resumed run repeats at most those epochs, with the
        // same result) and before a budget stop.
        let due = last_save.elapsed().as_secs_f64() >= CHECKPOINT_EVERY_S
            || budget.is_some_and(|b| epoch >= start + b);
        if let Some(p) = checkpoint.filter(|_| due) {
            last_save = std::time::Instant::now();
            let c = Checkpoint {
                fingerprint: fp.clone(),
                epoch,
                params: bits(&params),
                m: bits(&m),
                v: bits(&v),
                steps,
                best: bits(&best),
                best_loss: best_loss.to_bits(),
                best_epoch,
                wait,
                history: history.clone(),
            };
            let text = serde_json::to_vec(&c).map_err(|e| e.to_string())?;
            flow_core::fsutil::write_atomic(p, &text)
                .map_err(|e| format!("cannot write the checkpoint {}: {e}", p.display()))?;
        }
    }
    bar.finish_and_clear();
    if finished && let Some(p) = checkpoint {
        let _ = std::fs::remove_file(p);
    }
    Ok(Outcome {
        params: best,
        epochs: epoch,
        best_epoch,
        history,
        finished,
    })
}

fn step(cfg: &LoopConfig, p: &mut [f64], g: &[f64], m: &mut [f64], v: &mut [f64], t: u64) {
    let lr = cfg.learning_rate;
    match cfg.optimizer {
        Optimizer::Adam => {
            let (b1, b2, eps) = (0.9f64, 0.999f64, 1e-8);
            let c1 = 1.0 - b1.powf(t as f64);
            let c2 = 1.0 - b2.powf(t as f64);
            for i in 0..p.len() {
                m[i] = b1 * m[i] + (1.0 - b1) * g[i];
                v[i] = b2 * v[i] + (1.0 - b2) * g[i] * g[i];
                p[i] -= lr * (m[i] / c1) / ((v[i] / c2).sqrt() + eps);
            }
        }
        Optimizer::Sgd => {
            for i in 0..p.len() {
                m[i] = cfg.momentum * m[i] - lr * g[i];
                p[i] += m[i];
            }
        }
    }
}

fn progress(epochs: usize, label: &str) -> indicatif::ProgressBar {
    if cfg!(test) || !std::io::stderr().is_terminal() {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(epochs as u64);
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "{prefix} {bar:30} {pos}/{len} epochs {msg} {elapsed}",
    ) {
        bar.set_style(style);
    }
    bar.set_prefix(label.to_string());
    bar
}

/// Numerically stable softmax of `z`, in place.
pub fn softmax(z: &mut [f64]) {
    let max = z.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut sum = 0.0;
    for v in z.iter_mut() {
        *v = (*v - max).exp();
        sum += *v;
    }
    for v in z.iter_mut() {
        *v /= sum;
    }
}

/// Xavier-uniform initial weights for a `fan_in` × `fan_out` layer.
pub fn xavier(r: &mut impl Rng, fan_in: usize, fan_out: usize, n: usize) -> Vec<f64> {
    let a = (6.0 / (fan_in + fan_out).max(1) as f64).sqrt();
    (0..n).map(|_| r.random_range(-a..a)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Softmax regression on two features: a tiny [`Trainable`] to test the loop with.
    struct Linear {
        k: usize,
    }

    impl Trainable for Linear {
        fn loss_grad(&self, p: &[f64], data: &Rows, batch: &[usize], g: &mut [f64]) -> f64 {
            let d = data.d;
            let mut loss = 0.0;
            let inv = 1.0 / batch.len().max(1) as f64;
            for &i in batch {
                let x = data.row(i);
                let mut z: Vec<f64> = (0..self.k)
                    .map(|c| {
                        p[c * (d + 1) + d] + (0..d).map(|j| p[c * (d + 1) + j] * x[j]).sum::<f64>()
                    })
                    .collect();
                softmax(&mut z);
                loss -= z[data.y[i]].max(1e-300).ln() * inv;
                for c in 0..self.k {
                    let e = (z[c] - f64::from(u8::from(c == data.y[i]))) * inv;
                    for j in 0..d {
                        g[c * (d + 1) + j] += e * x[j];
                    }
                    g[c * (d + 1) + d] += e;
                }
            }
            loss
        }
        fn classify(&self, p: &[f64], x: &[f64]) -> usize {
            let d = x.len();
            (0..self.k)
                .map(|c| {
                    p[c * (d + 1) + d] + (0..d).map(|j| p[c * (d + 1) + j] * x[j]).sum::<f64>()
                })
                .enumerate()
                .fold(
                    (0, f64::NEG_INFINITY),
                    |b, (c, s)| if s > b.1 { (c, s) } else { b },
                )
                .0
        }
    }

    fn data() -> Rows {
        let mut r = rng(1);
        let mut x = Vec::new();
        let mut y = Vec::new();
        for i in 0..200 {
            let c = i % 2;
            x.push(if c == 0 { -1.0 } else { 1.0 } + r.random_range(-0.8..0.8));
            x.push(r.random_range(-1.0..1.0));
            y.push(c);
        }
        Rows { x, d: 2, y }
    }

    fn opts(checkpoint: Option<&Path>, budget: Option<usize>) -> RunOptions<'_> {
        RunOptions {
            seed: 3,
            checkpoint,
            budget,
            label: "t",
        }
    }

    #[test]
    fn learns_and_stops_early_and_resumes_identically() {
        let data = data();
        let cfg = LoopConfig {
            epochs: 40,
            patience: 5,
            ..Default::default()
        };
        let m = Linear { k: 2 };
        let full = train(&m, vec![0.0; 6], &data, &cfg, &opts(None, None)).unwrap();
        assert!(full.finished);
        let last = full.history.last().unwrap();
        assert!(last.val_accuracy > 0.9, "{last:?}");
        assert!(full.history[0].loss > last.loss);
        // Same seed, same parameters; interrupted and resumed, the same too.
        let again = train(&m, vec![0.0; 6], &data, &cfg, &opts(None, None)).unwrap();
        assert_eq!(full.params, again.params);
        let dir = tempfile::tempdir().unwrap();
        let ck = checkpoint_path(&dir.path().join("m.json"));
        let part = train(&m, vec![0.0; 6], &data, &cfg, &opts(Some(&ck), Some(4))).unwrap();
        assert!(!part.finished && ck.exists());
        assert_eq!(part.epochs, 4);
        let rest = train(&m, vec![0.0; 6], &data, &cfg, &opts(Some(&ck), None)).unwrap();
        assert!(rest.finished && !ck.exists());
        assert_eq!(rest.params, full.params);
        assert_eq!(rest.history, full.history);
        // A checkpoint of other settings is not resumed.
        let other = LoopConfig {
            learning_rate: 0.02,
            ..cfg.clone()
        };
        train(&m, vec![0.0; 6], &data, &cfg, &opts(Some(&ck), Some(2))).unwrap();
        let fresh = train(&m, vec![0.0; 6], &data, &other, &opts(Some(&ck), Some(1))).unwrap();
        assert_eq!(fresh.epochs, 1);
        // Early stopping: on random labels the validation loss soon stops improving.
        let mut noise = data.clone();
        let mut r = rng(8);
        noise.y.iter_mut().for_each(|c| *c = r.random_range(0..2));
        let sgd = LoopConfig {
            optimizer: Optimizer::Sgd,
            learning_rate: 0.05,
            epochs: 500,
            patience: 3,
            ..Default::default()
        };
        let s = train(&m, vec![0.0; 6], &noise, &sgd, &opts(None, None)).unwrap();
        assert!(
            s.epochs < 500 && s.best_epoch + 4 == s.epochs,
            "{} {}",
            s.epochs,
            s.best_epoch
        );
    }
}
