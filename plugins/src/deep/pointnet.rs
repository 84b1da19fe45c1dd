//! `classify.pointnet`: the PointNet classifier (Qi et al. 2017) exactly as
//! `algorithms.md` §12 describes it, in candle on the CPU.
//!
//! Input T-net (3×3: per-point 64-128-1024, max pool, FC 512-256, FC 9 with zero weights and
//! identity bias), points · T; per-point MLP 64-64; feature T-net (64×64, same trunk);
//! features · T; per-point MLP 64-128-1024; max pool; FC 512 → dropout → FC 256 → dropout
//! (keep 0.7) → FC K, softmax. Every layer but the last has batch norm (ε 1e-3, momentum
//! `1 − min(0.99, 1 − 0.5·0.5^⌊samples/200 000⌋)`) and ReLU. Loss: mean cross-entropy +
//! 0.001 · ½‖T Tᵀ − I‖² of the 64×64 transforms summed over the batch. Adam, learning rate
//! 0.001 · 0.7^⌊samples/200 000⌋ (at least 1e-5), batch 32. The input recipe
//! ([`super::recipe`]) and the layer width multiplier are saved in the model header.

use std::path::PathBuf;

use candle_core::{DType, Device, Tensor};
use flow_core::prelude::*;
use rand::Rng;
use serde::Serialize;
use serde_json::{Value as Json, json};

use super::layers::{Block, Dense, Pass, Store, dropout};
use super::net::{
    Architecture, DeepNode, LoopConfig, Network, OptimizerConfig, objects_in, objects_out,
};
use super::recipe::{Align, Augment, Axis, Centre, Recipe, Sampling, Scale};

type CResult<T> = candle_core::Result<T>;

/// Parameters of `classify.pointnet`.
#[derive(Clone, Debug, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PointNetParams {
    /// Model file (safetensors); default `models/<graph>/<node>-<hash>.safetensors`.
    /// Relative to the graph's folder.
    #[serde(default)]
    pub model: Option<PathBuf>,
    /// Points per object fed to the network (1024; the bin-picking study used 400).
    #[serde(default = "default_points")]
    #[schemars(range(min = 1, max = 100_000))]
    pub points: usize,
    /// `random` (default) or `farthest` point sampling.
    #[serde(default)]
    pub sampling: Sampling,
    /// Voxel grid edge applied before sampling (0: none).
    #[serde(default)]
    #[schemars(range(min = 0.0), extend("unit" = "m"))]
    pub leaf_m: f64,
    /// Centring: `centroid` (default), `bbox` or `none`.
    #[serde(default)]
    pub centre: Centre,
    /// Scaling: `unit_sphere` (default), `max_abs`, `bbox_diagonal` or `none`.
    #[serde(default)]
    pub scale: Scale,
    /// Turning before scaling: `none` (default) or `pca` (principal axes become x, y, z;
    /// set `augment: {rotate: false}` with it, or the rotation about `up` undoes it).
    #[serde(default)]
    pub align: Align,
    /// Up axis of the training rotation: `x`, `y` (default, as ModelNet) or `z`.
    #[serde(default)]
    pub up: Axis,
    /// Training augmentation: `{rotate, jitter_sigma, jitter_clip, occlude}`.
    #[serde(default)]
    pub augment: Augment,
    /// Multiplier of every layer width (1: the paper's network; smaller for quick tests).
    #[serde(default = "one")]
    #[schemars(range(min = 0.01, max = 4.0))]
    pub width: f64,
    /// Epochs (the paper: 250).
    #[serde(default = "default_epochs")]
    #[schemars(range(min = 1))]
    pub epochs: usize,
    /// Clouds per Adam step.
    #[serde(default = "default_batch")]
    #[schemars(range(min = 2))]
    pub batch_size: usize,
    /// Initial Adam step size.
    #[serde(default = "default_lr")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub learning_rate: f64,
    /// Step-size factor applied every `decay_samples` samples.
    #[serde(default = "default_decay")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub decay_rate: f64,
    /// Samples between step-size decays; also the batch-norm momentum schedule's step.
    #[serde(default = "default_decay_samples")]
    #[schemars(range(min = 1))]
    pub decay_samples: u64,
    /// Smallest step size.
    #[serde(default = "default_min_lr")]
    #[schemars(range(min = 0.0))]
    pub min_learning_rate: f64,
    /// Dropout keep probability of the two hidden FC layers.
    #[serde(default = "default_keep")]
    #[schemars(range(min = 0.01, max = 1.0))]
    pub keep_prob: f64,
    /// Weight of the feature-transform orthogonality loss.
    #[serde(default = "default_reg")]
    #[schemars(range(min = 0.0))]
    pub reg_weight: f64,
    /// Share of the training objects held out for early stopping (0: none, as the paper).
    #[serde(default)]
    #[schemars(range(min = 0.0, max = 0.9))]
    pub validation: f64,
    /// Stop after this many epochs without a better validation loss (0: never).
    #[serde(default)]
    pub patience: usize,
    /// Seed of initialisation, batches, augmentation and dropout; default: derived from
    /// the graph.
    #[serde(default)]
    pub seed: Option<u64>,
}

fn default_points() -> usize {
    1024
}
fn one() -> f64 {
    1.0
}
fn default_epochs() -> usize {
    250
}
fn default_batch() -> usize {
    32
}
fn default_lr() -> f64 {
    0.001
}
fn default_decay() -> f64 {
    0.7
}
fn default_decay_samples() -> u64 {
    200_000
}
fn default_min_lr() -> f64 {
    1e-5
}
fn default_keep() -> f64 {
    0.7
}
fn default_reg() -> f64 {
    0.001
}

impl Default for PointNetParams {
    fn default() -> Self {
        serde_json::from_value(json!({})).unwrap_or_else(|_| unreachable!("all fields default"))
    }
}

impl Params for PointNetParams {
    fn validate(&self) -> Vec<ParamIssue> {
        let mut v = self.recipe().validate("");
        if !(self.width.is_finite() && self.width > 0.0) {
            v.push(ParamIssue::new("width", "must be a positive number"));
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            v.push(ParamIssue::new(
                "learning_rate",
                "must be a positive number",
            ));
        }
        if !(self.keep_prob > 0.0 && self.keep_prob <= 1.0) {
            v.push(ParamIssue::new("keep_prob", "must be in (0, 1]"));
        }
        if self.batch_size < 2 {
            v.push(ParamIssue::new(
                "batch_size",
                "batch norm needs at least 2 clouds per batch",
            ));
        }
        v
    }
}

impl PointNetParams {
    /// The input recipe these parameters describe.
    pub fn recipe(&self) -> Recipe {
        Recipe {
            points: self.points,
            sampling: self.sampling,
            leaf_m: self.leaf_m,
            centre: self.centre,
            scale: self.scale,
            align: self.align,
            up: self.up,
            augment: self.augment.clone(),
        }
    }
}

/// The layer widths, scaled by `width`.
#[derive(Clone, Debug, PartialEq)]
pub struct Widths {
    /// T-net per-point layers (64, 128, 1024).
    pub tnet: [usize; 3],
    /// T-net FC layers (512, 256).
    pub tnet_fc: [usize; 2],
    /// First per-point MLP (64, 64); its last width is the feature transform's size.
    pub mlp1: [usize; 2],
    /// Second per-point MLP (64, 128, 1024).
    pub mlp2: [usize; 3],
    /// Classifier FC layers (512, 256).
    pub fc: [usize; 2],
}

impl Widths {
    /// The paper's widths times `m` (each at least 2).
    pub fn scaled(m: f64) -> Widths {
        let s = |v: usize| ((v as f64 * m).round() as usize).max(2);
        Widths {
            tnet: [s(64), s(128), s(1024)],
            tnet_fc: [s(512), s(256)],
            mlp1: [s(64), s(64)],
            mlp2: [s(64), s(128), s(1024)],
            fc: [s(512), s(256)],
        }
    }
}

/// A transformation network predicting a `k × k` matrix per cloud.
#[derive(Debug)]
pub struct TNet {
    k: usize,
    convs: Vec<Block>,
    fcs: Vec<Block>,
    out: Dense,
}

impl TNet {
    fn new(
        store: &mut Store,
        name: &str,
        k: usize,
        w: &Widths,
        rng: &mut impl Rng,
    ) -> CResult<TNet> {
        let mut convs = Vec::new();
        let mut c = k;
        for (i, &o) in w.tnet.iter().enumerate() {
            convs.push(Block::new(
                store,
                &format!("{name}.conv{}", i + 1),
                c,
                o,
                rng,
            )?);
            c = o;
        }
        let mut fcs = Vec::new();
        for (i, &o) in w.tnet_fc.iter().enumerate() {
            fcs.push(Block::new(
                store,
                &format!("{name}.fc{}", i + 1),
                c,
                o,
                rng,
            )?);
            c = o;
        }
        let mut eye = vec![0.0f32; k * k];
        for i in 0..k {
            eye[i * k + i] = 1.0;
        }
        let out = Dense::with_values(
            store,
            &format!("{name}.out"),
            c,
            k * k,
            vec![0.0; c * k * k],
            eye,
        )?;
        Ok(TNet { k, convs, fcs, out })
    }

    /// The transforms `(B, k, k)` of `x`, `(B·N, k)` rows of `b` clouds.
    pub fn forward(&self, x: &Tensor, b: usize, pass: Pass) -> CResult<Tensor> {
        let Some((last, first)) = self.convs.split_last() else {
            candle_core::bail!("T-net without layers");
        };
        let mut h = x.clone();
        for c in first {
            h = c.forward(&h, pass)?;
        }
        let mut g = last.forward_max(&h, b, pass)?;
        for f in &self.fcs {
            g = f.forward(&g, pass)?;
        }
        self.out.forward(&g)?.reshape((b, self.k, self.k))
    }
}

/// The PointNet classification network.
#[derive(Debug)]
pub struct PointNet {
    store: Store,
    recipe: Recipe,
    tnet_in: TNet,
    mlp1: Vec<Block>,
    tnet_feat: TNet,
    mlp2: Vec<Block>,
    fc: Vec<Block>,
    out: Dense,
    keep: f32,
    reg_weight: f64,
    decay_samples: u64,
}

/// What one forward pass produced.
pub struct Forward {
    /// Logits `(B, K)`.
    pub logits: Tensor,
    /// Feature transforms `(B, k, k)`.
    pub feature_transform: Tensor,
    /// Input transforms `(B, 3, 3)`.
    pub input_transform: Tensor,
    /// Global features `(B, 1024)`.
    pub global: Tensor,
}

/// `½ Σ (T Tᵀ − I)²` over a batch of square matrices `(B, k, k)` (TensorFlow's `l2_loss`
/// summed over the batch).
pub fn orthogonality(t: &Tensor) -> CResult<Tensor> {
    let k = t.dim(1)?;
    let eye = Tensor::eye(k, DType::F32, t.device())?;
    let d = t.matmul(&t.transpose(1, 2)?)?.broadcast_sub(&eye)?;
    d.sqr()?.sum_all()? * 0.5
}

/// The batch-norm momentum after `samples` samples (`1 − decay` of §12).
pub fn bn_momentum(samples: u64, step: u64) -> f64 {
    let k = (samples / step.max(1)) as i32;
    let decay = (1.0 - 0.5 * 0.5f64.powi(k)).min(0.99);
    1.0 - decay
}

impl PointNet {
    /// A freshly initialised network for `classes` classes.
    pub fn new(p: &PointNetParams, classes: usize, seed: u64) -> CResult<PointNet> {
        super::memory::keep_freed_memory();
        let mut r = flow_core::seed::rng(seed);
        let w = Widths::scaled(p.width);
        let mut store = Store::new();
        let tnet_in = TNet::new(&mut store, "tnet1", 3, &w, &mut r)?;
        let mut mlp1 = Vec::new();
        let mut c = 3;
        for (i, &o) in w.mlp1.iter().enumerate() {
            mlp1.push(Block::new(
                &mut store,
                &format!("conv{}", i + 1),
                c,
                o,
                &mut r,
            )?);
            c = o;
        }
        let tnet_feat = TNet::new(&mut store, "tnet2", c, &w, &mut r)?;
        let mut mlp2 = Vec::new();
        for (i, &o) in w.mlp2.iter().enumerate() {
            mlp2.push(Block::new(
                &mut store,
                &format!("conv{}", i + 3),
                c,
                o,
                &mut r,
            )?);
            c = o;
        }
        let mut fc = Vec::new();
        for (i, &o) in w.fc.iter().enumerate() {
            fc.push(Block::new(
                &mut store,
                &format!("fc{}", i + 1),
                c,
                o,
                &mut r,
            )?);
            c = o;
        }
        let out = Dense::new(&mut store, "fc3", c, classes, true, &mut r)?;
        Ok(PointNet {
            store,
            recipe: p.recipe(),
            tnet_in,
            mlp1,
            tnet_feat,
            mlp2,
            fc,
            out,
            keep: p.keep_prob as f32,
            reg_weight: p.reg_weight,
            decay_samples: p.decay_samples,
        })
    }

    /// The forward pass of `x`, `(B, N, 3)`.
    pub fn forward(&self, x: &Tensor, pass: Pass, rng: &mut dyn rand::RngCore) -> CResult<Forward> {
        let (b, n, _) = x.dims3()?;
        let t_in = self.tnet_in.forward(&x.reshape((b * n, 3))?, b, pass)?;
        let mut h = x.matmul(&t_in)?.reshape((b * n, 3))?;
        for l in &self.mlp1 {
            h = l.forward(&h, pass)?;
        }
        let c = h.dim(1)?;
        let t_feat = self.tnet_feat.forward(&h, b, pass)?;
        h = h.reshape((b, n, c))?.matmul(&t_feat)?.reshape((b * n, c))?;
        let Some((last, first)) = self.mlp2.split_last() else {
            candle_core::bail!("PointNet without a second MLP");
        };
        for l in first {
            h = l.forward(&h, pass)?;
        }
        let global = last.forward_max(&h, b, pass)?;
        let mut g = global.clone();
        let mut rng = rng;
        for l in &self.fc {
            g = dropout(&l.forward(&g, pass)?, self.keep, pass, &mut rng)?;
        }
        Ok(Forward {
            logits: self.out.forward(&g)?,
            feature_transform: t_feat,
            input_transform: t_in,
            global,
        })
    }

    /// The number of trainable values.
    pub fn parameters(&self) -> usize {
        self.store.count()
    }
}

/// Stacks clouds of the same size into a `(B, N, 3)` tensor.
pub fn batch_tensor(clouds: &[&[[f32; 3]]]) -> CResult<Tensor> {
    let n = clouds.first().map_or(0, |c| c.len());
    if clouds.iter().any(|c| c.len() != n) {
        candle_core::bail!("clouds of different sizes in one batch");
    }
    let flat: Vec<f32> = clouds
        .iter()
        .flat_map(|c| c.iter().flatten().copied())
        .collect();
    Tensor::from_vec(flat, (clouds.len(), n, 3), &Device::Cpu)
}

impl Network for PointNet {
    fn store(&self) -> &Store {
        &self.store
    }

    fn batch_loss(
        &self,
        clouds: &[&[[f32; 3]]],
        classes: &[usize],
        samples_seen: u64,
        rng: &mut dyn rand::RngCore,
    ) -> CResult<Tensor> {
        let mut rng = rng;
        let augmented: Vec<Vec<[f32; 3]>> = clouds
            .iter()
            .map(|c| {
                let mut c = c.to_vec();
                self.recipe.augment(&mut c, &mut rng);
                c
            })
            .collect();
        let refs: Vec<&[[f32; 3]]> = augmented.iter().map(Vec::as_slice).collect();
        let x = batch_tensor(&refs)?;
        let pass = Pass::Train {
            momentum: bn_momentum(samples_seen, self.decay_samples),
        };
        let f = self.forward(&x, pass, rng)?;
        let y: Vec<u32> = classes.iter().map(|&c| c as u32).collect();
        let y = Tensor::from_vec(y, classes.len(), &Device::Cpu)?;
        let nll = candle_nn::loss::nll(&candle_nn::ops::log_softmax(&f.logits, 1)?, &y)?;
        if self.reg_weight > 0.0 {
            nll + (orthogonality(&f.feature_transform)? * self.reg_weight)?
        } else {
            Ok(nll)
        }
    }

    fn probabilities(&self, clouds: &[&[[f32; 3]]]) -> CResult<Vec<Vec<f32>>> {
        if clouds.is_empty() {
            return Ok(Vec::new());
        }
        let x = batch_tensor(clouds)?;
        let mut none = flow_core::seed::rng(0);
        let f = self.forward(&x, Pass::Eval, &mut none)?;
        candle_nn::ops::softmax(&f.logits, 1)?.to_vec2::<f32>()
    }
}

/// PointNet as a deep classifier: its parameters and their recipe.
#[derive(Clone, Debug)]
pub struct PointNetArch {
    /// The node's parameters.
    pub params: PointNetParams,
    recipe: Recipe,
}

impl PointNetArch {
    /// The architecture of these parameters.
    pub fn new(params: PointNetParams) -> PointNetArch {
        let recipe = params.recipe();
        PointNetArch { params, recipe }
    }
}

impl Architecture for PointNetArch {
    type Net = PointNet;

    fn plugin(&self) -> &'static str {
        "classify.pointnet"
    }

    fn recipe(&self) -> &Recipe {
        &self.recipe
    }

    fn header_recipe(&self) -> Json {
        json!({
            "network": "pointnet",
            "input": self.recipe,
            "width": self.params.width,
        })
    }

    fn build(&self, n_classes: usize, seed: u64) -> CResult<PointNet> {
        PointNet::new(&self.params, n_classes, seed)
    }

    fn loop_config(&self) -> LoopConfig {
        let p = &self.params;
        LoopConfig {
            optimizer: OptimizerConfig::Adam,
            epochs: p.epochs,
            batch_size: p.batch_size,
            validation: p.validation,
            patience: p.patience,
            learning_rate: p.learning_rate,
            decay_rate: p.decay_rate,
            decay_samples: p.decay_samples,
            min_learning_rate: p.min_learning_rate,
            schedule: Vec::new(),
        }
    }

    fn inference_batch(&self) -> usize {
        32
    }
}

/// The `classify.pointnet` plugin.
pub struct PointNetPlugin;

impl Plugin for PointNetPlugin {
    type Params = PointNetParams;

    fn name(&self) -> &'static str {
        "classify.pointnet"
    }

    fn doc(&self) -> &'static str {
        "PointNet on each object's points (T-nets, shared MLPs, max pool); trained by `flow train`"
    }

    fn inputs(&self) -> Vec<PortSpec> {
        objects_in()
    }

    fn outputs(&self) -> Vec<PortSpec> {
        objects_out()
    }

    fn build(&self, p: PointNetParams, ctx: &BuildContext) -> Result<BuiltNode, String> {
        let (model, seed) = (p.model.clone(), p.seed);
        let node = DeepNode::new(PointNetArch::new(p), model.as_deref(), seed, ctx)?;
        Ok(BuiltNode::Stateless(Box::new(node)))
    }

    fn model_path(&self, p: &PointNetParams, ctx: &BuildContext) -> Option<PathBuf> {
        Some(flow_core::learn::model_path(
            ctx,
            p.model.as_deref(),
            "safetensors",
        ))
    }
}

/// Timings of `flow bench pointnet`: one Adam step (forward, backward, update) on a batch
/// of `batch` random clouds of `points` points (4 classes, the paper's network), and one
/// evaluation pass over the same batch; milliseconds per repetition after one warm-up.
pub struct BenchTimes {
    /// Milliseconds per training step.
    pub train_step: Vec<f64>,
    /// The same steps split into forward pass (loss included), backward pass and Adam
    /// update, in milliseconds.
    pub phases: Vec<[f64; 3]>,
    /// Milliseconds per batched inference pass (divide by `batch` for one cloud).
    pub inference_batch: Vec<f64>,
    /// Trainable values.
    pub parameters: usize,
}

/// Runs the PointNet benchmark (see [`BenchTimes`]).
pub fn bench(batch: usize, points: usize, reps: usize) -> Result<BenchTimes, String> {
    let ce = |e: candle_core::Error| e.to_string();
    let params = PointNetParams {
        points,
        batch_size: batch,
        ..PointNetParams::default()
    };
    let net = PointNet::new(&params, 4, 0).map_err(ce)?;
    let mut r = flow_core::seed::rng(0);
    let clouds: Vec<Vec<[f32; 3]>> = (0..batch)
        .map(|_| {
            (0..points)
                .map(|_| [0, 1, 2].map(|_| r.random_range(-1.0..1.0f32)))
                .collect()
        })
        .collect();
    let refs: Vec<&[[f32; 3]]> = clouds.iter().map(Vec::as_slice).collect();
    let classes: Vec<usize> = (0..batch).map(|i| i % 4).collect();
    let mut opt = super::optim::Optimizer::new(super::optim::Kind::adam(), &net.store);
    let mut phases = Vec::new();
    let mut step = |i: usize| -> Result<f64, String> {
        let t = std::time::Instant::now();
        let loss = net
            .batch_loss(
                &refs,
                &classes,
                (i * batch) as u64,
                &mut flow_core::seed::rng(i as u64),
            )
            .map_err(ce)?;
        let t1 = t.elapsed().as_secs_f64() * 1e3;
        let grads = loss.backward().map_err(ce)?;
        let t2 = t.elapsed().as_secs_f64() * 1e3;
        opt.step(&net.store, &grads, 0.001).map_err(ce)?;
        let t3 = t.elapsed().as_secs_f64() * 1e3;
        phases.push([t1, t2 - t1, t3 - t2]);
        Ok(t3)
    };
    step(0)?;
    let train_step = (1..=reps.max(1))
        .map(&mut step)
        .collect::<Result<Vec<_>, _>>()?;
    phases.remove(0);
    let infer = || -> Result<f64, String> {
        let t = std::time::Instant::now();
        net.probabilities(&refs).map_err(ce)?;
        Ok(t.elapsed().as_secs_f64() * 1e3)
    };
    infer()?;
    let inference_batch = (0..reps.max(1))
        .map(|_| infer())
        .collect::<Result<Vec<_>, _>>()?;
    Ok(BenchTimes {
        train_step,
        phases,
        inference_batch,
        parameters: net.parameters(),
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::deep::net::{RunOptions, Samples, checkpoint_path, fit};
    use flow_core::testkit::{TestNode, TestOptions};
    use std::sync::Arc;

    /// One synthetic frame of shapes: its source cloud, truth, objects and classes.
    pub struct ShapeFrame {
        pub source: Arc<PointCloud>,
        pub truth: Truth,
        pub objects: Value,
        pub classes: Vec<usize>,
    }

    /// `n` points of a line (class 0) or a square plane patch (class 1), randomly oriented
    /// about z, with noise, placed at `offset`.
    pub fn shape(class: usize, n: usize, offset: f32, r: &mut impl Rng) -> Vec<[f32; 3]> {
        let th = r.random_range(0.0..std::f32::consts::TAU);
        let (s, c) = th.sin_cos();
        (0..n)
            .map(|_| {
                let u = r.random_range(-0.05..0.05f32);
                let v = if class == 0 {
                    0.0
                } else {
                    r.random_range(-0.05..0.05f32)
                };
                let w = r.random_range(-0.002..0.002f32);
                [offset + c * u - s * v, s * u + c * v, 0.5 + w]
            })
            .collect()
    }

    /// Frames of `per_frame` objects of 64 points alternating between a line and a plane.
    pub fn shape_frames(frames: usize, per_frame: usize, seed: u64) -> Vec<ShapeFrame> {
        shape_frames_of(frames, per_frame, 64, seed)
    }

    /// [`shape_frames`] with `points_each` points per object.
    pub fn shape_frames_of(
        frames: usize,
        per_frame: usize,
        points_each: usize,
        seed: u64,
    ) -> Vec<ShapeFrame> {
        (0..frames)
            .map(|f| {
                let mut r = flow_core::seed::rng(seed + f as u64);
                let mut points = Vec::new();
                let mut instance = Vec::new();
                let mut spans = Vec::new();
                let mut classes = Vec::new();
                for o in 0..per_frame {
                    let class = (o + f) % 2;
                    let start = points.len();
                    points.extend(shape(class, points_each, o as f32 * 0.5, &mut r));
                    instance.extend(std::iter::repeat_n(o as i32, points_each));
                    spans.push(start..points.len());
                    classes.push(class);
                }
                let source = Arc::new(PointCloud::from_points(points));
                let truth = Truth {
                    instance: Some(instance),
                    class: None,
                    objects: classes
                        .iter()
                        .enumerate()
                        .map(|(o, &c)| TruthObject {
                            id: o as i64,
                            label: ["line", "plane"][c].into(),
                            obb: None,
                            track: None,
                        })
                        .collect(),
                };
                let items = spans
                    .into_iter()
                    .map(|s| Object::from_indices(&source, s.collect()))
                    .collect();
                let objects = Value::from(Objects {
                    cloud: Arc::clone(&source),
                    items,
                });
                ShapeFrame {
                    source,
                    truth,
                    objects,
                    classes,
                }
            })
            .collect()
    }

    pub fn options(mode: Mode, dir: &std::path::Path) -> TestOptions {
        TestOptions {
            classes: vec!["line".into(), "plane".into()],
            mode,
            dir: dir.to_path_buf(),
            upstream: json!({"objects": {"plugin": "test.split", "params": {}}}),
        }
    }

    /// Trains `plugin` on `train` and labels `test`; returns the metrics and the accuracy.
    pub fn train_and_test<P: Plugin>(
        plugin: &P,
        params: Json,
        dir: &std::path::Path,
        train: &[ShapeFrame],
        test: &[ShapeFrame],
    ) -> (Metrics, f64) {
        let mut node = TestNode::build_with(
            plugin,
            "classify",
            params.clone(),
            options(Mode::Train, dir),
        )
        .expect("train build");
        for (i, f) in train.iter().enumerate() {
            node.run_truth(i, &f.truth, &f.source, &[("objects", &f.objects)])
                .expect("collect");
        }
        let metrics = node.finish().expect("fit").expect("metrics");
        let mut run = TestNode::build_with(plugin, "classify", params, options(Mode::Run, dir))
            .expect("run build");
        let (mut ok, mut n) = (0, 0);
        for (i, f) in test.iter().enumerate() {
            let out = run
                .run_frame(i, None, &[("objects", &f.objects)])
                .expect("run");
            let Some(Value::Objects(o)) = out.get("objects") else {
                panic!("no objects");
            };
            assert_eq!(
                out.notes().get("objects"),
                Some(&json!(f.classes.len() as f64))
            );
            for (obj, &c) in o.items.iter().zip(&f.classes) {
                let l = obj.label.as_ref().expect("labelled");
                assert!((0.0..=1.0).contains(&l.score));
                ok += usize::from(l.class == c);
                n += 1;
            }
        }
        (metrics, ok as f64 / n as f64)
    }

    fn small() -> PointNetParams {
        serde_json::from_value(json!({"points": 64, "width": 0.0625, "epochs": 4, "batch_size": 8}))
            .expect("params")
    }

    #[test]
    fn every_layer_has_its_shape() -> CResult<()> {
        let p = PointNetParams::default();
        let net = PointNet::new(&p, 40, 1)?;
        let x = Tensor::from_vec(
            (0..2 * 32 * 3)
                .map(|i| (i as f32 * 0.37).sin())
                .collect::<Vec<_>>(),
            (2, 32, 3),
            &Device::Cpu,
        )?;
        let mut r = flow_core::seed::rng(0);
        let f = net.forward(&x, Pass::Train { momentum: 0.5 }, &mut r)?;
        assert_eq!(f.input_transform.dims(), &[2, 3, 3]);
        assert_eq!(f.feature_transform.dims(), &[2, 64, 64]);
        assert_eq!(f.global.dims(), &[2, 1024]);
        assert_eq!(f.logits.dims(), &[2, 40]);
        // Every weight matrix: T-nets 3→64→128→1024→512→256→9 and 64→…→4096, MLPs
        // 3→64→64 and 64→64→128→1024, head 1024→512→256→40.
        let shapes: Vec<(String, Vec<usize>)> = net
            .store
            .params()
            .iter()
            .filter(|(n, _)| n.ends_with(".w"))
            .map(|(n, v)| (n.clone(), v.dims().to_vec()))
            .collect();
        let want: Vec<(&str, [usize; 2])> = vec![
            ("tnet1.conv1.w", [3, 64]),
            ("tnet1.conv2.w", [64, 128]),
            ("tnet1.conv3.w", [128, 1024]),
            ("tnet1.fc1.w", [1024, 512]),
            ("tnet1.fc2.w", [512, 256]),
            ("tnet1.out.w", [256, 9]),
            ("conv1.w", [3, 64]),
            ("conv2.w", [64, 64]),
            ("tnet2.conv1.w", [64, 64]),
            ("tnet2.conv2.w", [64, 128]),
            ("tnet2.conv3.w", [128, 1024]),
            ("tnet2.fc1.w", [1024, 512]),
            ("tnet2.fc2.w", [512, 256]),
            ("tnet2.out.w", [256, 4096]),
            ("conv3.w", [64, 64]),
            ("conv4.w", [64, 128]),
            ("conv5.w", [128, 1024]),
            ("fc1.w", [1024, 512]),
            ("fc2.w", [512, 256]),
            ("fc3.w", [256, 40]),
        ];
        assert_eq!(shapes.len(), want.len());
        for ((n, s), (wn, ws)) in shapes.iter().zip(&want) {
            assert_eq!((n.as_str(), s.as_slice()), (*wn, ws.as_slice()));
        }
        // The T-nets start as the identity: zero weights, identity bias.
        let eye = Tensor::eye(3, DType::F32, &Device::Cpu)?;
        let d = f
            .input_transform
            .broadcast_sub(&eye)?
            .abs()?
            .sum_all()?
            .to_scalar::<f32>()?;
        assert_eq!(d, 0.0);
        assert!(net.parameters() > 3_000_000, "{}", net.parameters());
        // Evaluation gives probabilities that sum to 1.
        let c: Vec<[f32; 3]> = (0..32).map(|i| [i as f32 * 0.01, 0.0, 0.0]).collect();
        let p = net.probabilities(&[&c, &c])?;
        assert_eq!(p.len(), 2);
        assert!((p[0].iter().sum::<f32>() - 1.0).abs() < 1e-4);
        assert_eq!(p[0], p[1]);
        Ok(())
    }

    #[test]
    fn orthogonality_is_zero_for_orthogonal_matrices() -> CResult<()> {
        let (s, c) = 0.3f32.sin_cos();
        let rot = vec![c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0];
        let perm = vec![0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0];
        let t = Tensor::from_vec([rot, perm].concat(), (2, 3, 3), &Device::Cpu)?;
        assert!(orthogonality(&t)?.to_scalar::<f32>()?.abs() < 1e-10);
        let scaled = (t * 2.0)?;
        // T Tᵀ = 4 I: ½ · 2 matrices · 3 · (4 − 1)² = 27.
        assert!((orthogonality(&scaled)?.to_scalar::<f32>()? - 27.0).abs() < 1e-4);
        Ok(())
    }

    #[test]
    fn schedules_follow_the_paper() {
        assert!((bn_momentum(0, 200_000) - 0.5).abs() < 1e-12);
        assert!((bn_momentum(200_000, 200_000) - 0.25).abs() < 1e-12);
        assert!((bn_momentum(5_000_000, 200_000) - 0.01).abs() < 1e-12);
        let cfg = PointNetArch::new(PointNetParams::default()).loop_config();
        assert!((cfg.learning_rate_at(0) - 0.001).abs() < 1e-12);
        assert!((cfg.learning_rate_at(399_999) - 0.0007).abs() < 1e-12);
        assert!((cfg.learning_rate_at(400_000) - 0.00049).abs() < 1e-12);
        assert_eq!(cfg.learning_rate_at(100_000_000), 1e-5);
        assert_eq!((cfg.epochs, cfg.batch_size), (250, 32));
    }

    #[test]
    fn learns_lines_from_planes_and_refuses_another_recipe() {
        let dir = tempfile::tempdir().expect("tmp");
        let mut params = serde_json::to_value(small()).expect("json");
        params["epochs"] = json!(12);
        params["model"] = json!("pn.safetensors");
        let train = shape_frames(8, 8, 10);
        let test = shape_frames(3, 8, 500);
        let (m, acc) = train_and_test(&PointNetPlugin, params.clone(), dir.path(), &train, &test);
        assert_eq!(m.get("samples"), Some(&json!(64)));
        assert!(m.contains_key("fit_ms"));
        assert!(acc >= 0.9, "accuracy {acc}, metrics {m:?}");
        assert!(!checkpoint_path(&dir.path().join("pn.safetensors")).exists());
        // Another recipe (points) is refused with what differs.
        let mut other = params.clone();
        other["points"] = json!(32);
        let err = TestNode::build_with(
            &PointNetPlugin,
            "classify",
            other,
            options(Mode::Run, dir.path()),
        )
        .err()
        .expect("refused");
        assert!(err.contains("input recipe"), "{err}");
        // A missing model says how to make one.
        let mut missing = params;
        missing["model"] = json!("none.safetensors");
        let err = TestNode::build_with(
            &PointNetPlugin,
            "classify",
            missing,
            options(Mode::Run, dir.path()),
        )
        .err()
        .expect("refused");
        assert!(err.contains("flow train"), "{err}");
    }

    #[test]
    fn training_is_seeded_and_resumes_identically() -> CResult<()> {
        let p = small();
        let arch = PointNetArch::new(p.clone());
        let mut r = flow_core::seed::rng(3);
        let mut data = Samples::default();
        for i in 0..16 {
            let c = shape(i % 2, 64, 0.0, &mut r);
            data.clouds
                .push(p.recipe().prepare(&c, &mut r).expect("points"));
            data.classes.push(i % 2);
        }
        let cfg = arch.loop_config();
        let run = |budget: Option<usize>, ck: Option<&std::path::Path>| -> CResult<Vec<Vec<f32>>> {
            let net = arch.build(2, 9)?;
            let o = fit(
                &net,
                &data,
                &cfg,
                &RunOptions {
                    seed: 5,
                    checkpoint: ck,
                    budget,
                    label: "t",
                },
            )
            .map_err(candle_core::Error::msg)?;
            if budget.is_none() {
                assert!(o.finished);
            }
            net.store
                .tensors()
                .iter()
                .map(|(_, t)| t.flatten_all()?.to_vec1::<f32>())
                .collect()
        };
        let full = run(None, None)?;
        assert_eq!(full, run(None, None)?, "same seed, same weights");
        let dir = tempfile::tempdir().map_err(candle_core::Error::wrap)?;
        let ck = dir.path().join("m.ckpt.safetensors");
        run(Some(2), Some(&ck))?;
        assert!(ck.exists());
        let resumed = run(None, Some(&ck))?;
        assert!(!ck.exists());
        assert_eq!(
            resumed, full,
            "resumed from the checkpoint, the same weights"
        );
        Ok(())
    }

    /// Where a training step's time goes (release: `-- --ignored --nocapture`).
    #[test]
    #[ignore]
    fn profile_a_training_step() -> CResult<()> {
        let p = PointNetParams::default();
        let net = PointNet::new(&p, 4, 0)?;
        let mut r = flow_core::seed::rng(0);
        let flat: Vec<f32> = (0..32 * 1024 * 3)
            .map(|_| r.random_range(-1.0..1.0f32))
            .collect();
        let x = Tensor::from_vec(flat, (32, 1024, 3), &Device::Cpu)?;
        let y = Tensor::from_vec(
            (0..32u32).map(|i| i % 4).collect::<Vec<_>>(),
            32,
            &Device::Cpu,
        )?;
        let mut opt =
            crate::deep::optim::Optimizer::new(crate::deep::optim::Kind::adam(), &net.store);
        for rep in 0..3 {
            let t = std::time::Instant::now();
            let f = net.forward(&x, Pass::Train { momentum: 0.1 }, &mut r)?;
            let loss = (candle_nn::loss::nll(&candle_nn::ops::log_softmax(&f.logits, 1)?, &y)?
                + (orthogonality(&f.feature_transform)? * 0.001)?)?;
            let t1 = t.elapsed().as_secs_f64() * 1e3;
            let g = loss.backward()?;
            let t2 = t.elapsed().as_secs_f64() * 1e3;
            opt.step(&net.store, &g, 0.001)?;
            let t3 = t.elapsed().as_secs_f64() * 1e3;
            println!(
                "rep {rep}: forward {t1:.0} ms, backward {:.0} ms, adam {:.0} ms",
                t2 - t1,
                t3 - t2
            );
        }
        Ok(())
    }
}
