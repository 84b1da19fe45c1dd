//! `classify.voxnet`: VoxNet (Maturana & Scherer 2015) as `algorithms.md` §13 describes it.
//!
//! The object's prepared cloud (the input recipe, scaled into [−1, 1]³ by default) becomes a
//! 32³ occupancy grid with values 2x − 1; conv 32 × 5³ stride 2 (leaky ReLU 0.1, dropout
//! 0.2) → conv 32 × 3³ (leaky ReLU 0.1) → max pool 2³ (dropout 0.3) → FC 128 (ReLU, dropout
//! 0.4) → FC K, softmax. SGD with momentum 0.9 and L2 0.001, batch 32; learning rate 0.001,
//! 1e-4 from 60 k iterations, 5e-5 from 400 k, 1e-5 from 600 k. Augmentation: the recipe's
//! rotation about up, random flips of the two horizontal axes (p 0.2 each) and integer
//! translations of up to ±2 voxels that wrap around.

use std::path::PathBuf;

use candle_core::{Device, Tensor};
use flow_core::prelude::*;
use rand::{Rng, RngCore};
use serde::Serialize;
use serde_json::{Value as Json, json};

use super::conv3d::{conv3d, max_pool3d};
use super::layers::{Dense, Pass, Store, dropout, xavier};
use super::net::{
    Architecture, DeepNode, LoopConfig, Network, OptimizerConfig, objects_in, objects_out,
};
use super::recipe::{Align, Augment, Axis, Centre, Recipe, Sampling, Scale};

type CResult<T> = candle_core::Result<T>;

/// Grid edge in voxels.
pub const GRID: usize = 32;

/// Parameters of `classify.voxnet`.
#[derive(Clone, Debug, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct VoxNetParams {
    /// Model file (safetensors); default `models/<graph>/<node>-<hash>.safetensors`.
    #[serde(default)]
    pub model: Option<PathBuf>,
    /// Points sampled per object before voxelisation.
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
    /// Centring: `bbox` (default), `centroid` or `none`.
    #[serde(default = "default_centre")]
    pub centre: Centre,
    /// Scaling into the grid: `max_abs` (default: the object fills the grid), `unit_sphere`,
    /// `bbox_diagonal` or `none`.
    #[serde(default = "default_scale")]
    pub scale: Scale,
    /// Turning before scaling: `none` (default) or `pca` (principal axes become x, y, z;
    /// set `augment: {rotate: false}` with it, or the rotation about `up` undoes it).
    #[serde(default)]
    pub align: Align,
    /// Up axis: rotations turn about it, flips and shifts act on the two others.
    #[serde(default)]
    pub up: Axis,
    /// Rotation and jitter of the training clouds (jitter default 0 here).
    #[serde(default = "default_augment")]
    pub augment: Augment,
    /// Flip probability of each horizontal axis in training.
    #[serde(default = "default_flip")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub flip_probability: f64,
    /// Largest random shift in voxels in training (wraps around).
    #[serde(default = "default_shift")]
    #[schemars(range(min = 0, max = 8))]
    pub max_shift: usize,
    /// Multiplier of the filter and unit counts (1: the paper's 32, 32, 128).
    #[serde(default = "one")]
    #[schemars(range(min = 0.05, max = 4.0))]
    pub width: f64,
    /// Epochs (the paper: 80).
    #[serde(default = "default_epochs")]
    #[schemars(range(min = 1))]
    pub epochs: usize,
    /// Grids per SGD step.
    #[serde(default = "default_batch")]
    #[schemars(range(min = 1))]
    pub batch_size: usize,
    /// Initial step size.
    #[serde(default = "default_lr")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub learning_rate: f64,
    /// SGD momentum.
    #[serde(default = "default_momentum")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub momentum: f64,
    /// L2 weight on all parameters.
    #[serde(default = "default_l2")]
    #[schemars(range(min = 0.0))]
    pub weight_decay: f64,
    /// Share held out for early stopping (0: none).
    #[serde(default)]
    #[schemars(range(min = 0.0, max = 0.9))]
    pub validation: f64,
    /// Stop after this many epochs without a better validation loss (0: never).
    #[serde(default)]
    pub patience: usize,
    /// Seed; default: derived from the graph.
    #[serde(default)]
    pub seed: Option<u64>,
}

fn default_points() -> usize {
    2048
}
fn default_centre() -> Centre {
    Centre::Bbox
}
fn default_scale() -> Scale {
    Scale::MaxAbs
}
fn default_augment() -> Augment {
    Augment {
        rotate: true,
        jitter_sigma: 0.0,
        jitter_clip: 0.0,
        occlude: 0.0,
    }
}
fn default_flip() -> f64 {
    0.2
}
fn default_shift() -> usize {
    2
}
fn one() -> f64 {
    1.0
}
fn default_epochs() -> usize {
    80
}
fn default_batch() -> usize {
    32
}
fn default_lr() -> f64 {
    0.001
}
fn default_momentum() -> f64 {
    0.9
}
fn default_l2() -> f64 {
    0.001
}

impl Params for VoxNetParams {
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
        v
    }
}

impl VoxNetParams {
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

/// Occupancy of a normalised cloud in a `GRID³` grid over [−1, 1]³ (points outside are
/// clamped to the border), as ±1 (2x − 1), index `(z·G + y)·G + x` with axes x, y, z.
pub fn occupancy(cloud: &[[f32; 3]]) -> Vec<f32> {
    let g = GRID;
    let mut grid = vec![-1.0f32; g * g * g];
    for p in cloud {
        let i = p.map(|v| (((v + 1.0) * 0.5 * g as f32).floor().max(0.0) as usize).min(g - 1));
        grid[(i[2] * g + i[1]) * g + i[0]] = 1.0;
    }
    grid
}

/// Flips and shifts (with wrap-around) a grid along the axes other than `up`.
pub fn flip_and_shift(grid: &[f32], up: Axis, flip: [bool; 3], shift: [i32; 3]) -> Vec<f32> {
    let g = GRID as i32;
    let mut out = vec![-1.0f32; grid.len()];
    let u = up.index();
    for z in 0..g {
        for y in 0..g {
            for x in 0..g {
                let src = [x, y, z];
                let mut dst = src;
                for a in 0..3 {
                    if a == u {
                        continue;
                    }
                    let mut v = src[a];
                    if flip[a] {
                        v = g - 1 - v;
                    }
                    dst[a] = (v + shift[a]).rem_euclid(g);
                }
                out[((dst[2] * g + dst[1]) * g + dst[0]) as usize] =
                    grid[((z * g + y) * g + x) as usize];
            }
        }
    }
    out
}

/// The VoxNet network.
#[derive(Debug)]
pub struct VoxNet {
    store: Store,
    recipe: Recipe,
    up: Axis,
    flip_p: f64,
    max_shift: usize,
    w1: candle_core::Var,
    b1: candle_core::Var,
    w2: candle_core::Var,
    b2: candle_core::Var,
    fc1: Dense,
    fc2: Dense,
}

fn leaky(x: &Tensor) -> CResult<Tensor> {
    x.maximum(&(x * 0.1)?)
}

impl VoxNet {
    /// A freshly initialised network.
    pub fn new(p: &VoxNetParams, classes: usize, seed: u64) -> CResult<VoxNet> {
        super::memory::keep_freed_memory();
        let mut r = flow_core::seed::rng(seed);
        let s = |v: usize| ((v as f64 * p.width).round() as usize).max(1);
        let (f1, f2, h) = (s(32), s(32), s(128));
        let mut store = Store::new();
        let w1 = store.param(
            "conv1.w",
            &[f1, 1, 5, 5, 5],
            xavier(&mut r, 125, f1 * 125, f1 * 125),
        )?;
        let b1 = store.param("conv1.b", &[f1], vec![0.0; f1])?;
        let w2 = store.param(
            "conv2.w",
            &[f2, f1, 3, 3, 3],
            xavier(&mut r, f1 * 27, f2 * 27, f2 * f1 * 27),
        )?;
        let b2 = store.param("conv2.b", &[f2], vec![0.0; f2])?;
        let flat = f2 * 6 * 6 * 6;
        let fc1 = Dense::new(&mut store, "fc1", flat, h, true, &mut r)?;
        let fc2 = Dense::new(&mut store, "fc2", h, classes, true, &mut r)?;
        Ok(VoxNet {
            store,
            recipe: p.recipe(),
            up: p.up,
            flip_p: p.flip_probability,
            max_shift: p.max_shift,
            w1,
            b1,
            w2,
            b2,
            fc1,
            fc2,
        })
    }

    /// Logits `(B, K)` of grids `(B, 1, 32, 32, 32)`.
    pub fn forward(&self, x: &Tensor, pass: Pass, rng: &mut dyn RngCore) -> CResult<Tensor> {
        let mut rng = rng;
        let b = x.dim(0)?;
        let bias = |t: &Tensor, v: &candle_core::Var| {
            t.broadcast_add(&v.as_tensor().reshape((1, v.elem_count(), 1, 1, 1))?)
        };
        let h = leaky(&bias(&conv3d(x, self.w1.as_tensor(), 2)?, &self.b1)?)?;
        let h = dropout(&h, 0.8, pass, &mut rng)?;
        let h = leaky(&bias(&conv3d(&h, self.w2.as_tensor(), 1)?, &self.b2)?)?;
        let (_, c, d, _, _) = h.dims5()?;
        let p = d / 2;
        let h = max_pool3d(&h, 2)?;
        let h = dropout(&h.reshape((b, c * p * p * p))?, 0.7, pass, &mut rng)?;
        let h = dropout(&self.fc1.forward(&h)?.relu()?, 0.6, pass, &mut rng)?;
        self.fc2.forward(&h)
    }

    fn grids(&self, clouds: &[&[[f32; 3]]], train: Option<&mut dyn RngCore>) -> CResult<Tensor> {
        let mut flat = Vec::with_capacity(clouds.len() * GRID * GRID * GRID);
        match train {
            None => clouds.iter().for_each(|c| flat.extend(occupancy(c))),
            Some(rng) => {
                let mut rng = rng;
                for c in clouds {
                    let mut c = c.to_vec();
                    self.recipe.augment(&mut c, &mut rng);
                    let grid = occupancy(&c);
                    let flip = [0, 1, 2].map(|_| rng.random::<f64>() < self.flip_p);
                    let m = self.max_shift as i32;
                    let shift = [0, 1, 2].map(|_| rng.random_range(-m..=m));
                    flat.extend(flip_and_shift(&grid, self.up, flip, shift));
                }
            }
        }
        Tensor::from_vec(flat, (clouds.len(), 1, GRID, GRID, GRID), &Device::Cpu)
    }
}

impl Network for VoxNet {
    fn store(&self) -> &Store {
        &self.store
    }

    fn batch_loss(
        &self,
        clouds: &[&[[f32; 3]]],
        classes: &[usize],
        _samples_seen: u64,
        rng: &mut dyn RngCore,
    ) -> CResult<Tensor> {
        let x = self.grids(clouds, Some(&mut *rng))?;
        let logits = self.forward(&x, Pass::Train { momentum: 0.0 }, rng)?;
        let y: Vec<u32> = classes.iter().map(|&c| c as u32).collect();
        let y = Tensor::from_vec(y, classes.len(), &Device::Cpu)?;
        candle_nn::loss::nll(&candle_nn::ops::log_softmax(&logits, 1)?, &y)
    }

    fn probabilities(&self, clouds: &[&[[f32; 3]]]) -> CResult<Vec<Vec<f32>>> {
        if clouds.is_empty() {
            return Ok(Vec::new());
        }
        let x = self.grids(clouds, None)?;
        let mut none = flow_core::seed::rng(0);
        let logits = self.forward(&x, Pass::Eval, &mut none)?;
        candle_nn::ops::softmax(&logits, 1)?.to_vec2::<f32>()
    }
}

/// VoxNet as a deep classifier.
#[derive(Clone, Debug)]
pub struct VoxNetArch {
    /// The node's parameters.
    pub params: VoxNetParams,
    recipe: Recipe,
}

impl VoxNetArch {
    /// The architecture of these parameters.
    pub fn new(params: VoxNetParams) -> VoxNetArch {
        let recipe = params.recipe();
        VoxNetArch { params, recipe }
    }
}

impl Architecture for VoxNetArch {
    type Net = VoxNet;

    fn plugin(&self) -> &'static str {
        "classify.voxnet"
    }

    fn recipe(&self) -> &Recipe {
        &self.recipe
    }

    fn header_recipe(&self) -> Json {
        json!({
            "network": "voxnet",
            "input": self.recipe,
            "grid": GRID,
            "width": self.params.width,
            "flip_probability": self.params.flip_probability,
            "max_shift": self.params.max_shift,
        })
    }

    fn build(&self, n_classes: usize, seed: u64) -> CResult<VoxNet> {
        VoxNet::new(&self.params, n_classes, seed)
    }

    fn loop_config(&self) -> LoopConfig {
        let p = &self.params;
        let bs = p.batch_size as u64;
        LoopConfig {
            optimizer: OptimizerConfig::Sgd {
                momentum: p.momentum,
                weight_decay: p.weight_decay,
            },
            epochs: p.epochs,
            batch_size: p.batch_size,
            validation: p.validation,
            patience: p.patience,
            learning_rate: p.learning_rate,
            decay_rate: 1.0,
            decay_samples: 0,
            min_learning_rate: 0.0,
            schedule: vec![
                (60_000 * bs, 1e-4),
                (400_000 * bs, 5e-5),
                (600_000 * bs, 1e-5),
            ],
        }
    }

    fn inference_batch(&self) -> usize {
        32
    }
}

/// The `classify.voxnet` plugin.
pub struct VoxNetPlugin;

impl Plugin for VoxNetPlugin {
    type Params = VoxNetParams;

    fn name(&self) -> &'static str {
        "classify.voxnet"
    }

    fn doc(&self) -> &'static str {
        "VoxNet on a 32³ occupancy grid of each object (two 3-D convolutions, max pool, FC)"
    }

    fn inputs(&self) -> Vec<PortSpec> {
        objects_in()
    }

    fn outputs(&self) -> Vec<PortSpec> {
        objects_out()
    }

    fn build(&self, p: VoxNetParams, ctx: &BuildContext) -> Result<BuiltNode, String> {
        let (model, seed) = (p.model.clone(), p.seed);
        let node = DeepNode::new(VoxNetArch::new(p), model.as_deref(), seed, ctx)?;
        Ok(BuiltNode::Stateless(Box::new(node)))
    }

    fn model_path(&self, p: &VoxNetParams, ctx: &BuildContext) -> Option<PathBuf> {
        Some(flow_core::learn::model_path(
            ctx,
            p.model.as_deref(),
            "safetensors",
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::deep::net::{LoopConfig, RunOptions, Samples, fit};
    use crate::deep::pointnet::tests::{shape, shape_frames_of, train_and_test};

    fn params(v: Json) -> VoxNetParams {
        serde_json::from_value(v).expect("params")
    }

    #[test]
    fn every_layer_has_its_shape() -> CResult<()> {
        let net = VoxNet::new(&params(json!({})), 10, 1)?;
        // 4 032 + 27 680 + 884 864 + 129·K parameters (§13).
        assert_eq!(net.store.count(), 4_032 + 27_680 + 884_864 + 129 * 10);
        let dims: Vec<Vec<usize>> = net
            .store
            .params()
            .iter()
            .map(|(_, v)| v.dims().to_vec())
            .collect();
        assert_eq!(dims[0], vec![32, 1, 5, 5, 5]);
        assert_eq!(dims[2], vec![32, 32, 3, 3, 3]);
        assert_eq!(dims[4], vec![6912, 128]);
        assert_eq!(dims[6], vec![128, 10]);
        let cloud: Vec<[f32; 3]> = (0..100)
            .map(|i| [i as f32 / 50.0 - 1.0, 0.0, 0.0])
            .collect();
        let x = net.grids(&[&cloud, &cloud], None)?;
        assert_eq!(x.dims(), &[2, 1, 32, 32, 32]);
        let mut r = flow_core::seed::rng(0);
        let h = conv3d(&x, net.w1.as_tensor(), 2)?;
        assert_eq!(h.dims(), &[2, 32, 14, 14, 14]);
        assert_eq!(
            conv3d(&h, net.w2.as_tensor(), 1)?.dims(),
            &[2, 32, 12, 12, 12]
        );
        assert_eq!(
            net.forward(&x, Pass::Train { momentum: 0.0 }, &mut r)?
                .dims(),
            &[2, 10]
        );
        let p = net.probabilities(&[&cloud])?;
        assert!((p[0].iter().sum::<f32>() - 1.0).abs() < 1e-4);
        Ok(())
    }

    #[test]
    fn occupancy_flips_and_shifts() {
        let g = occupancy(&[[-1.0, -1.0, -1.0], [0.999, 0.0, 1.5]]);
        assert_eq!(g.iter().filter(|&&v| v == 1.0).count(), 2);
        assert_eq!(g[0], 1.0);
        assert_eq!(g[(31 * GRID + 16) * GRID + 31], 1.0);
        let moved = flip_and_shift(&g, Axis::Y, [true, true, false], [2, 5, -3]);
        // The up axis (y) is neither flipped nor shifted: (x 0 → 31 + 2 wraps to 1, z 0 − 3 → 29).
        assert_eq!(moved[(29 * GRID) * GRID + 1], 1.0);
        let back = flip_and_shift(&moved, Axis::Y, [false; 3], [-2, 0, 3]);
        let back = flip_and_shift(&back, Axis::Y, [true, false, false], [0; 3]);
        assert_eq!(back, g);
    }

    /// Slow in a debug build (about a minute in release): run with `--release -- --ignored`.
    /// The paper's step size: at 0.05 SGD diverges within two epochs (which
    /// `diverged_weights_are_an_error` now reports). 512 points per object: 64 light about
    /// 50 of the 32 768 voxels, and the dropout after conv1 on the constant response to the
    /// empty (−1) space is then as strong as the object's own signal.
    #[test]
    #[ignore]
    fn learns_lines_from_planes() {
        let dir = tempfile::tempdir().expect("tmp");
        let p = json!({"points": 512, "width": 0.25, "epochs": 40, "batch_size": 8,
                       "learning_rate": 0.001, "model": "vox.safetensors"});
        let train = shape_frames_of(6, 8, 512, 20);
        let test = shape_frames_of(2, 8, 512, 600);
        let (m, acc) = train_and_test(&VoxNetPlugin, p, dir.path(), &train, &test);
        println!("accuracy {acc}, final loss {:?}", m.get("final_loss"));
        assert!(acc >= 0.9, "accuracy {acc}, metrics {m:?}");
    }

    /// A step that overflows leaves NaN weights; candle's ReLU turns NaN into 0, so the
    /// network then outputs its last bias and the loss reads a finite ln 2. The loop must
    /// stop with an error, not train on and save the broken model (as it did with the old
    /// step size 0.05 of `learns_lines_from_planes`, whose loss "stayed near ln 2").
    #[test]
    fn diverged_weights_are_an_error() -> CResult<()> {
        let p = params(json!({"points": 64, "width": 0.05}));
        let recipe = p.recipe();
        let mut r = flow_core::seed::rng(3);
        let mut data = Samples::default();
        for c in [0, 1, 0, 1] {
            let cloud = recipe.prepare(&shape(c, 64, 0.0, &mut r), &mut r);
            data.clouds.push(cloud.expect("points"));
            data.classes.push(c);
        }
        let cfg = LoopConfig {
            epochs: 2,
            batch_size: 4,
            ..VoxNetArch::new(p.clone()).loop_config()
        };
        let run = RunOptions {
            seed: 1,
            ..Default::default()
        };
        let net = VoxNet::new(&p, 2, 1)?;
        assert!(fit(&net, &data, &cfg, &run).is_ok());
        // What an overflowing step leaves behind.
        let w = &net.fc1.w;
        let nan = Tensor::full(f32::NAN, w.shape(), &Device::Cpu)?;
        w.set(&nan)?;
        let x = net.grids(&[&data.clouds[0]], None)?;
        let loss = net.batch_loss(&[&data.clouds[0]], &[0], 0, &mut flow_core::seed::rng(0))?;
        assert!(loss.to_scalar::<f32>()?.is_finite(), "the NaN is hidden");
        assert!(net.forward(&x, Pass::Eval, &mut r)?.to_vec2::<f32>()?[0][0].is_finite());
        let err = fit(&net, &data, &cfg, &run).expect_err("diverged");
        assert!(err.contains("diverged"), "{err}");
        Ok(())
    }
}
