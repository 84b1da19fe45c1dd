//! What the deep classifiers share: the training loop over prepared point clouds (seeded
//! batches, a learning-rate schedule, a progress bar per epoch, optional early stopping on
//! a validation split, and a checkpoint after every epoch that a later run resumes from),
//! the safetensors model file with the model header in its metadata, and the classifier
//! node that collects in train mode and labels all objects of a frame in one forward pass
//! in run mode.
//!
//! The train-mode conventions are those of [`crate::classify::learner`]: samples are
//! gathered under a lock, sorted by (frame, object) before the fit, fitted and saved at
//! `finish`; the metrics include `fit_ms`. Reproducible: object `k` of frame `f` is sampled
//! with a seed derived from the frame's seed and `k`; the split draws from `rng(seed)`, the
//! batch order of epoch `e` from `rng(seed + 1 + e)` and each batch's augmentation and
//! dropout from its own seed; kernels sum in fixed blocks, so a run (or a resumed run) with
//! the same thread count gives the same weights.

use std::collections::HashMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use candle_core::Tensor;
use flow_core::learn::{self, ModelHeader, TrainStats};
use flow_core::prelude::*;
use flow_core::seed::rng;
use rand::Rng;
use serde::Serialize;
use serde_json::{Value as Json, json};

use super::layers::Store;
use super::optim::{Kind, Optimizer};
use super::recipe::Recipe;
use crate::groundtruth::PointTruth;

type CResult<T> = candle_core::Result<T>;

/// Key of the model header in the safetensors metadata.
pub const HEADER_KEY: &str = "flow_header";
/// Key of the checkpoint state in a checkpoint's metadata.
const CHECKPOINT_KEY: &str = "flow_checkpoint";

/// A network the loop trains.
pub trait Network: Send + Sync + 'static {
    /// Its parameters and buffers.
    fn store(&self) -> &Store;
    /// The training loss of a batch (augmentation and dropout drawn from `rng`;
    /// `samples_seen` drives schedules such as batch-norm momentum).
    fn batch_loss(
        &self,
        clouds: &[&[[f32; 3]]],
        classes: &[usize],
        samples_seen: u64,
        rng: &mut dyn rand::RngCore,
    ) -> CResult<Tensor>;
    /// Class probabilities of each cloud, in one evaluation-mode forward pass.
    fn probabilities(&self, clouds: &[&[[f32; 3]]]) -> CResult<Vec<Vec<f32>>>;
}

/// How the loop runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LoopConfig {
    /// The optimiser.
    pub optimizer: OptimizerConfig,
    /// Most epochs.
    pub epochs: usize,
    /// Clouds per step.
    pub batch_size: usize,
    /// Share of the samples held out for early stopping (0: none; the last epoch is kept).
    pub validation: f64,
    /// Stop after this many epochs without a better validation loss (0: never).
    pub patience: usize,
    /// Step size at the start.
    pub learning_rate: f64,
    /// Factor applied every `decay_samples` samples (staircase).
    pub decay_rate: f64,
    /// Samples between decays (0: constant step size).
    pub decay_samples: u64,
    /// Smallest step size.
    pub min_learning_rate: f64,
    /// Piecewise-constant step sizes `(from samples, rate)`, ascending; when not empty it
    /// replaces the staircase decay once the first entry is reached.
    pub schedule: Vec<(u64, f64)>,
}

/// The optimiser of a [`LoopConfig`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum OptimizerConfig {
    /// Adam (β 0.9, 0.999; ε 1e-8).
    Adam,
    /// SGD with momentum and L2.
    Sgd {
        /// Momentum.
        momentum: f64,
        /// L2 weight.
        weight_decay: f64,
    },
}

impl LoopConfig {
    /// The step size after `samples` samples: `lr · rate^⌊samples / decay_samples⌋`, at
    /// least `min_learning_rate`.
    pub fn learning_rate_at(&self, samples: u64) -> f64 {
        if let Some(&(_, lr)) = self
            .schedule
            .iter()
            .rev()
            .find(|(from, _)| samples >= *from)
        {
            return lr;
        }
        let k = samples.checked_div(self.decay_samples).unwrap_or(0) as i32;
        (self.learning_rate * self.decay_rate.powi(k)).max(self.min_learning_rate)
    }

    fn kind(&self) -> Kind {
        match self.optimizer {
            OptimizerConfig::Adam => Kind::adam(),
            OptimizerConfig::Sgd {
                momentum,
                weight_decay,
            } => Kind::Sgd {
                momentum,
                weight_decay,
            },
        }
    }
}

/// One epoch's measurements.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Epoch {
    /// Mean training loss of its batches.
    pub loss: f64,
    /// Validation loss (NaN without a validation split).
    pub val_loss: f64,
    /// Validation accuracy (NaN without a validation split).
    pub val_accuracy: f64,
}

/// The result of [`fit`].
#[derive(Clone, Debug, PartialEq)]
pub struct Outcome {
    /// Epochs run, resumed ones included.
    pub epochs: usize,
    /// The epoch whose weights were kept.
    pub best_epoch: usize,
    /// Per-epoch measurements.
    pub history: Vec<Epoch>,
    /// False when `budget` stopped the run (the checkpoint is kept).
    pub finished: bool,
    /// Epoch the run resumed at (0: fresh).
    pub resumed_at: usize,
}

/// One call of [`fit`]: seed, checkpoint, epoch budget and progress label.
#[derive(Clone, Copy, Debug, Default)]
pub struct RunOptions<'a> {
    /// Seed of the split, the batches and the augmentation.
    pub seed: u64,
    /// Save state here after every epoch; resume from it when it matches.
    pub checkpoint: Option<&'a Path>,
    /// Most epochs for this call.
    pub budget: Option<usize>,
    /// Prefix of the progress bar.
    pub label: &'a str,
}

#[derive(Serialize, Deserialize)]
struct CheckpointState {
    fingerprint: String,
    epoch: usize,
    steps: u64,
    samples: u64,
    best_loss: f64,
    best_epoch: usize,
    wait: usize,
    history: Vec<Epoch>,
}

/// The training samples: prepared clouds and classes.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Samples {
    /// One cloud per sample.
    pub clouds: Vec<Vec<[f32; 3]>>,
    /// The class of each.
    pub classes: Vec<usize>,
}

fn fingerprint(cfg: &LoopConfig, seed: u64, data: &Samples, store: &Store) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |x: u64| {
        for b in x.to_le_bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    };
    eat(seed);
    eat(store.count() as u64);
    for (c, &y) in data.clouds.iter().zip(&data.classes) {
        eat(y as u64);
        for p in c {
            p.iter().for_each(|v| eat(u64::from(v.to_bits())));
        }
    }
    format!(
        "{h:016x} {}",
        serde_json::to_string(cfg).unwrap_or_default()
    )
}

/// The seed of batch `b` of epoch `e`.
fn batch_seed(seed: u64, epoch: usize, batch: usize) -> u64 {
    flow_core::seed::frame_seed(seed, &format!("epoch-{epoch}"), batch)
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

/// Mean negative log-likelihood and accuracy of `net` on samples `rows`.
pub fn evaluate(
    net: &dyn Network,
    data: &Samples,
    rows: &[usize],
    batch: usize,
) -> CResult<(f64, f64)> {
    let mut nll = 0.0;
    let mut correct = 0usize;
    for chunk in rows.chunks(batch.max(1)) {
        let clouds: Vec<&[[f32; 3]]> = chunk.iter().map(|&i| data.clouds[i].as_slice()).collect();
        let probs = net.probabilities(&clouds)?;
        for (p, &i) in probs.iter().zip(chunk) {
            let y = data.classes[i];
            nll -= f64::from(p.get(y).copied().unwrap_or(0.0).max(1e-12)).ln();
            if argmax(p) == y {
                correct += 1;
            }
        }
    }
    let n = rows.len().max(1) as f64;
    Ok((nll / n, correct as f64 / n))
}

/// Index of the largest value (the lowest on ties).
pub fn argmax(p: &[f32]) -> usize {
    let mut best = 0;
    for (i, &v) in p.iter().enumerate() {
        if v > p[best] {
            best = i;
        }
    }
    best
}

fn save_checkpoint(
    path: &Path,
    store: &Store,
    opt: &Optimizer,
    best: &[(String, Tensor)],
    state: &CheckpointState,
) -> Result<(), String> {
    let mut tensors = store.tensors();
    tensors.extend(opt.tensors().map_err(|e| e.to_string())?);
    tensors.extend(best.iter().map(|(n, t)| (format!("best.{n}"), t.clone())));
    let meta = HashMap::from([(
        CHECKPOINT_KEY.to_string(),
        serde_json::to_string(state).map_err(|e| e.to_string())?,
    )]);
    let bytes = safetensors::serialize(tensors, Some(meta)).map_err(|e| e.to_string())?;
    flow_core::fsutil::write_atomic(path, &bytes)
        .map_err(|e| format!("cannot write the checkpoint {}: {e}", path.display()))
}

fn load_checkpoint(path: &Path) -> Option<(CheckpointState, HashMap<String, Tensor>)> {
    let bytes = std::fs::read(path).ok()?;
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).ok()?;
    let state = meta.metadata().as_ref()?.get(CHECKPOINT_KEY)?;
    let state: CheckpointState = serde_json::from_str(state).ok()?;
    let tensors = candle_core::safetensors::load_buffer(&bytes, &candle_core::Device::Cpu).ok()?;
    Some((state, tensors))
}

/// Trains `net` on `data` (see the module doc).
pub fn fit(
    net: &dyn Network,
    data: &Samples,
    cfg: &LoopConfig,
    run: &RunOptions,
) -> Result<Outcome, String> {
    let n = data.clouds.len();
    if n == 0 {
        return Err("no training samples".into());
    }
    let ce = |e: candle_core::Error| format!("training failed: {e}");
    let mut order: Vec<usize> = (0..n).collect();
    let mut r = rng(run.seed);
    for i in (1..n).rev() {
        let j = r.random_range(0..=i);
        order.swap(i, j);
    }
    let n_val = ((n as f64) * cfg.validation.clamp(0.0, 0.9)).round() as usize;
    let n_val = if n_val >= n { 0 } else { n_val };
    let (val, rows) = order.split_at(n_val);
    let mut rows = rows.to_vec();
    rows.sort_unstable();
    let mut val = val.to_vec();
    val.sort_unstable();

    let store = net.store();
    let fp = fingerprint(cfg, run.seed, data, store);
    let mut opt = Optimizer::new(cfg.kind(), store);
    let mut best: Vec<(String, Tensor)> = Vec::new();
    let mut state = CheckpointState {
        fingerprint: fp.clone(),
        epoch: 0,
        steps: 0,
        samples: 0,
        best_loss: f64::INFINITY,
        best_epoch: 0,
        wait: 0,
        history: Vec::new(),
    };
    if let Some((saved, tensors)) = run
        .checkpoint
        .and_then(load_checkpoint)
        .filter(|(s, _)| s.fingerprint == fp)
    {
        let restored = store
            .load(&tensors, "")
            .and_then(|()| opt.load(&tensors, saved.steps));
        if restored.is_ok() {
            best = tensors
                .iter()
                .filter_map(|(k, t)| k.strip_prefix("best.").map(|k| (k.to_string(), t.clone())))
                .collect();
            best.sort_by(|a, b| a.0.cmp(&b.0));
            state = saved;
        }
    }
    let resumed_at = state.epoch;
    let bar = progress(cfg.epochs, run.label);
    bar.set_position(state.epoch as u64);
    let bs = cfg.batch_size.max(1);
    let mut finished = true;
    let stop = |s: &CheckpointState| cfg.patience > 0 && !val.is_empty() && s.wait >= cfg.patience;
    while state.epoch < cfg.epochs && !stop(&state) {
        if run.budget.is_some_and(|b| state.epoch >= resumed_at + b) {
            finished = false;
            break;
        }
        let epoch = state.epoch;
        let mut er = rng(run.seed.wrapping_add(1).wrapping_add(epoch as u64));
        let mut shuffled = rows.clone();
        for i in (1..shuffled.len()).rev() {
            let j = er.random_range(0..=i);
            shuffled.swap(i, j);
        }
        // Full batches only (as PointNet's provider); one smaller batch when fewer samples.
        let n_batches = (shuffled.len() / bs).max(1);
        let mut loss_sum = 0.0;
        for b in 0..n_batches {
            let idx = &shuffled[b * bs..((b + 1) * bs).min(shuffled.len())];
            let clouds: Vec<&[[f32; 3]]> = idx.iter().map(|&i| data.clouds[i].as_slice()).collect();
            let classes: Vec<usize> = idx.iter().map(|&i| data.classes[i]).collect();
            let mut br = rng(batch_seed(run.seed, epoch, b));
            let loss = net
                .batch_loss(&clouds, &classes, state.samples, &mut br)
                .map_err(ce)?;
            let value = f64::from(loss.to_scalar::<f32>().map_err(ce)?);
            if !value.is_finite() {
                bar.finish_and_clear();
                return Err(format!(
                    "training diverged at epoch {epoch} (loss {value}); lower learning_rate"
                ));
            }
            loss_sum += value;
            let grads = loss.backward().map_err(ce)?;
            let lr = cfg.learning_rate_at(state.samples);
            opt.step(store, &grads, lr).map_err(ce)?;
            // candle's ReLU and max turn NaN into 0, so a network whose weights overflowed
            // can still report a finite loss (about ln K: its output is the last bias).
            if !store.all_finite().map_err(ce)? {
                bar.finish_and_clear();
                return Err(format!(
                    "training diverged at epoch {epoch} (a weight is no longer finite); lower \
                     learning_rate"
                ));
            }
            state.steps += 1;
            state.samples += idx.len() as u64;
        }
        let loss = loss_sum / n_batches as f64;
        let (val_loss, val_accuracy) = if val.is_empty() {
            (f64::NAN, f64::NAN)
        } else {
            evaluate(net, data, &val, bs).map_err(ce)?
        };
        state.history.push(Epoch {
            loss,
            val_loss,
            val_accuracy,
        });
        if !val.is_empty() {
            if val_loss < state.best_loss {
                state.best_loss = val_loss;
                state.best_epoch = epoch;
                state.wait = 0;
                best = store.snapshot().map_err(ce)?;
            } else {
                state.wait += 1;
            }
        } else {
            state.best_epoch = epoch;
        }
        state.epoch += 1;
        bar.set_position(state.epoch as u64);
        bar.set_message(if val.is_empty() {
            format!("loss {loss:.4}")
        } else {
            format!(
                "loss {loss:.4} val {val_loss:.4} acc {:.1} %",
                100.0 * val_accuracy
            )
        });
        if let Some(p) = run.checkpoint {
            save_checkpoint(p, store, &opt, &best, &state)?;
        }
    }
    bar.finish_and_clear();
    if !best.is_empty() && finished {
        let map: HashMap<String, Tensor> = best.into_iter().collect();
        store.load(&map, "")?;
    }
    if finished && let Some(p) = run.checkpoint {
        let _ = std::fs::remove_file(p);
    }
    Ok(Outcome {
        epochs: state.epoch,
        best_epoch: state.best_epoch,
        history: state.history,
        finished,
        resumed_at,
    })
}

/// Where the checkpoint of a model file lives: `<model>.ckpt.safetensors`.
pub fn checkpoint_path(model: &Path) -> PathBuf {
    let mut s = model.as_os_str().to_owned();
    s.push(".ckpt.safetensors");
    PathBuf::from(s)
}

/// Saves the network's tensors with `header` in the metadata, atomically.
pub fn save_model(path: &Path, header: &ModelHeader, store: &Store) -> Result<(), String> {
    let meta = HashMap::from([(
        HEADER_KEY.to_string(),
        serde_json::to_string(header).map_err(|e| e.to_string())?,
    )]);
    let bytes = safetensors::serialize(store.tensors(), Some(meta)).map_err(|e| e.to_string())?;
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)
            .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    }
    flow_core::fsutil::write_atomic(path, &bytes)
        .map_err(|e| format!("cannot write {}: {e}", path.display()))
}

/// Loads a model file into `store`, after checking its header against `expected`.
pub fn load_model(
    path: &Path,
    expected: &ModelHeader,
    store: &Store,
) -> Result<ModelHeader, String> {
    let bytes = std::fs::read(path).map_err(|e| {
        format!(
            "cannot read the model {}: {e} (train it with `flow train`; `flow run` trains a \
             missing model first)",
            path.display()
        )
    })?;
    let bad = |e: String| format!("{} is not a model file of this plugin: {e}", path.display());
    let (_, meta) =
        safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| bad(e.to_string()))?;
    let text = meta
        .metadata()
        .as_ref()
        .and_then(|m| m.get(HEADER_KEY))
        .ok_or_else(|| bad(format!("no `{HEADER_KEY}` in its metadata")))?;
    let header: ModelHeader = serde_json::from_str(text).map_err(|e| bad(e.to_string()))?;
    learn::check_header(path, &header, expected)?;
    let tensors = candle_core::safetensors::load_buffer(&bytes, &candle_core::Device::Cpu)
        .map_err(|e| bad(e.to_string()))?;
    store
        .load(&tensors, "")
        .map_err(|e| format!("the model {} is damaged: {e}", path.display()))?;
    Ok(header)
}

/// A deep classifier: its recipe, the header entries that fix its shape, its network and
/// its training configuration.
pub trait Architecture: Send + Sync + 'static {
    /// The network type.
    type Net: Network;
    /// Plugin name (`classify.pointnet`).
    fn plugin(&self) -> &'static str;
    /// The input recipe.
    fn recipe(&self) -> &Recipe;
    /// The header's `recipe` entry: the input recipe and the architecture's settings.
    fn header_recipe(&self) -> Json;
    /// A freshly initialised network for `n_classes` classes.
    fn build(&self, n_classes: usize, seed: u64) -> CResult<Self::Net>;
    /// The training loop's configuration.
    fn loop_config(&self) -> LoopConfig;
    /// Clouds per inference pass.
    fn inference_batch(&self) -> usize {
        64
    }
}

struct TrainCloud {
    frame: usize,
    object: usize,
    points: Vec<[f32; 3]>,
    class: usize,
}

#[derive(Default)]
struct Collected {
    clouds: Vec<TrainCloud>,
    skipped_unmatched: usize,
    skipped_no_truth: usize,
    skipped_empty: usize,
}

enum Inner<N> {
    Train {
        header: Box<ModelHeader>,
        seed: u64,
        node_id: String,
        collected: Mutex<Collected>,
    },
    Run(N),
}

/// The node of a deep classifier.
pub struct DeepNode<A: Architecture> {
    arch: A,
    classes: Vec<String>,
    path: PathBuf,
    inner: Inner<A::Net>,
}

/// The seed object `k` of a frame with seed `frame_seed` is sampled with.
fn object_seed(frame_seed: u64, k: usize) -> u64 {
    flow_core::seed::frame_seed(frame_seed, "object", k)
}

impl<A: Architecture> DeepNode<A> {
    /// Builds the node: a collector in train mode, the loaded network in run mode.
    pub fn new(
        arch: A,
        model: Option<&Path>,
        seed: Option<u64>,
        ctx: &BuildContext,
    ) -> Result<DeepNode<A>, String> {
        if ctx.classes.len() < 2 {
            return Err(format!(
                "{} needs the graph's `classes` (at least two names its labels index)",
                arch.plugin()
            ));
        }
        let path = learn::model_path(ctx, model, "safetensors");
        let seed = seed.unwrap_or(ctx.seed);
        let expected = ModelHeader::expected(arch.plugin(), ctx, Vec::new(), arch.header_recipe());
        let inner = match ctx.mode {
            Mode::Train => {
                let mut header = expected;
                header.seed = seed;
                Inner::Train {
                    header: Box::new(header),
                    seed,
                    node_id: ctx.node_id.to_string(),
                    collected: Mutex::new(Collected::default()),
                }
            }
            Mode::Run => {
                let net = arch
                    .build(ctx.classes.len(), seed)
                    .map_err(|e| format!("cannot build the network: {e}"))?;
                load_model(&path, &expected, net.store())?;
                Inner::Run(net)
            }
        };
        Ok(DeepNode {
            arch,
            classes: ctx.classes.to_vec(),
            path,
            inner,
        })
    }

    fn collect(&self, collected: &Mutex<Collected>, ctx: &FrameContext, objects: &Objects) {
        let truth = PointTruth::from_ctx(ctx);
        let mut local = Vec::new();
        let (mut unmatched, mut no_truth, mut empty) = (0, 0, 0);
        for (k, o) in objects.items.iter().enumerate() {
            let Some(truth) = &truth else {
                no_truth += 1;
                continue;
            };
            let Some(class) = truth
                .object_truth(&o.cloud.points, &self.classes)
                .clear_class(0.5)
            else {
                unmatched += 1;
                continue;
            };
            match self
                .arch
                .recipe()
                .prepare(&o.cloud.points, &mut rng(object_seed(ctx.seed, k)))
            {
                Some(points) => local.push(TrainCloud {
                    frame: ctx.index,
                    object: k,
                    points,
                    class,
                }),
                None => empty += 1,
            }
        }
        let mut c = collected.lock().unwrap_or_else(|e| e.into_inner());
        c.clouds.extend(local);
        c.skipped_unmatched += unmatched;
        c.skipped_no_truth += no_truth;
        c.skipped_empty += empty;
    }

    fn fit_and_save(
        &self,
        header: &ModelHeader,
        seed: u64,
        node_id: &str,
        collected: &Mutex<Collected>,
        frames: usize,
    ) -> NodeResult<Metrics> {
        let c = std::mem::take(&mut *collected.lock().unwrap_or_else(|e| e.into_inner()));
        let mut clouds = c.clouds;
        clouds.sort_by_key(|o| (o.frame, o.object));
        if clouds.is_empty() {
            return Err(NodeError::new(format!(
                "no training object with a clear true class in {frames} frames ({} objects \
                 matched no true object by ≥ 50 % of their points, {} were in frames without \
                 per-point ground truth, {} had no finite point)",
                c.skipped_unmatched, c.skipped_no_truth, c.skipped_empty
            )));
        }
        let k = self.classes.len();
        let mut per_class = vec![0usize; k];
        let mut data = Samples::default();
        for o in clouds {
            per_class[o.class] += 1;
            data.classes.push(o.class);
            data.clouds.push(o.points);
        }
        let cfg = self.arch.loop_config();
        let start = Instant::now();
        let net = self
            .arch
            .build(k, seed)
            .map_err(|e| NodeError::new(format!("cannot build the network: {e}")))?;
        let ckpt = checkpoint_path(&self.path);
        if let Some(dir) = ckpt.parent() {
            std::fs::create_dir_all(dir)?;
        }
        let label = format!("{node_id} ({})", self.arch.plugin());
        let outcome = fit(
            &net,
            &data,
            &cfg,
            &RunOptions {
                seed,
                checkpoint: Some(&ckpt),
                budget: None,
                label: &label,
            },
        )?;
        let fit_ms = start.elapsed().as_secs_f64() * 1e3;
        let all: Vec<usize> = (0..data.clouds.len()).collect();
        let (_, accuracy) = evaluate(&net, &data, &all, self.arch.inference_batch())
            .map_err(|e| NodeError::new(e.to_string()))?;
        let mut header = header.clone();
        header.trained = TrainStats {
            frames,
            objects: data.clouds.len(),
            skipped_unmatched: c.skipped_unmatched,
            skipped_no_truth: c.skipped_no_truth,
            per_class: per_class.clone(),
        };
        save_model(&self.path, &header, net.store())?;
        let mut m = Metrics::new();
        m.insert("samples".into(), data.clouds.len().into());
        m.insert("skipped_unmatched".into(), c.skipped_unmatched.into());
        m.insert("skipped_no_truth".into(), c.skipped_no_truth.into());
        m.insert("skipped_empty".into(), c.skipped_empty.into());
        let pc: serde_json::Map<String, Json> = self
            .classes
            .iter()
            .zip(&per_class)
            .map(|(k, &v)| (k.clone(), v.into()))
            .collect();
        m.insert("per_class".into(), Json::Object(pc));
        m.insert("training_accuracy".into(), json!(accuracy));
        m.insert("epochs".into(), outcome.epochs.into());
        m.insert("best_epoch".into(), outcome.best_epoch.into());
        if outcome.resumed_at > 0 {
            m.insert("resumed_at_epoch".into(), outcome.resumed_at.into());
        }
        if let Some(last) = outcome.history.last() {
            m.insert("final_loss".into(), json!(last.loss));
        }
        m.insert("parameters".into(), net.store().count().into());
        m.insert("fit_ms".into(), json!(fit_ms));
        m.insert("model".into(), self.path.display().to_string().into());
        Ok(m)
    }

    fn label(&self, net: &A::Net, ctx: &FrameContext, objects: &Objects) -> NodeResult<Outputs> {
        let mut out = Objects::clone(objects);
        let prepared: Vec<(usize, Vec<[f32; 3]>)> = out
            .items
            .iter()
            .enumerate()
            .filter_map(|(k, o)| {
                self.arch
                    .recipe()
                    .prepare(&o.cloud.points, &mut rng(object_seed(ctx.seed, k)))
                    .map(|p| (k, p))
            })
            .collect();
        for chunk in prepared.chunks(self.arch.inference_batch().max(1)) {
            let clouds: Vec<&[[f32; 3]]> = chunk.iter().map(|(_, p)| p.as_slice()).collect();
            let probs = net
                .probabilities(&clouds)
                .map_err(|e| NodeError::new(format!("inference failed: {e}")))?;
            for ((k, _), p) in chunk.iter().zip(probs) {
                let class = argmax(&p);
                out.items[*k].label = Some(Label {
                    class,
                    score: f64::from(p[class]),
                });
            }
        }
        let n = out.items.len() as f64;
        let unlabelled = n - prepared.len() as f64;
        Ok(Outputs::new()
            .note("objects", n)
            .note("unlabelled", unlabelled)
            .with("objects", out))
    }
}

impl<A: Architecture> Node for DeepNode<A> {
    fn process(&self, ctx: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let objects = inputs.objects("objects")?;
        match &self.inner {
            Inner::Train { collected, .. } => {
                self.collect(collected, ctx, objects);
                Ok(Outputs::new().with("objects", Arc::clone(objects)))
            }
            Inner::Run(net) => self.label(net, ctx, objects),
        }
    }

    fn finish(&self, ctx: &FinishContext) -> NodeResult<Option<Metrics>> {
        match &self.inner {
            Inner::Train {
                header,
                seed,
                node_id,
                collected,
            } => self
                .fit_and_save(header, *seed, node_id, collected, ctx.frames)
                .map(Some),
            Inner::Run(_) => Ok(None),
        }
    }
}

/// The `objects` input of a deep classifier.
pub fn objects_in() -> Vec<PortSpec> {
    vec![PortSpec::new(
        "objects",
        PortType::Objects,
        "segmented objects; their points are the network's input",
    )]
}

/// The `objects` output of a deep classifier.
pub fn objects_out() -> Vec<PortSpec> {
    vec![PortSpec::new(
        "objects",
        PortType::Objects,
        "the objects, labelled (run mode) or unchanged (train mode)",
    )]
}
