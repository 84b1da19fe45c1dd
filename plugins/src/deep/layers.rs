//! Building blocks of the networks: a named parameter store (what is saved in safetensors),
//! dense layers with Xavier initialisation, batch normalisation with an explicit momentum
//! (PointNet's schedule changes it during training) and dropout masks drawn from our seeds.

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor, Var};
use rand::Rng;

use super::dense_bn::{AffineMax, dense_bn_train};
use super::ops::{AffineRows, BatchNormTrain, MaxOverPoints, column_stats, with_data};

type CResult<T> = candle_core::Result<T>;

/// The named tensors of a network: trainable parameters and buffers (running statistics).
#[derive(Debug, Default)]
pub struct Store {
    params: Vec<(String, Var)>,
    buffers: Vec<(String, Var)>,
}

impl Store {
    /// An empty store.
    pub fn new() -> Store {
        Store::default()
    }

    /// Adds a trainable parameter with these values.
    pub fn param(&mut self, name: &str, dims: &[usize], data: Vec<f32>) -> CResult<Var> {
        let v = Var::from_vec(data, dims, &Device::Cpu)?;
        self.params.push((name.to_string(), v.clone()));
        Ok(v)
    }

    /// Adds a buffer (saved, not trained) with these values.
    pub fn buffer(&mut self, name: &str, dims: &[usize], data: Vec<f32>) -> CResult<Var> {
        let v = Var::from_vec(data, dims, &Device::Cpu)?;
        self.buffers.push((name.to_string(), v.clone()));
        Ok(v)
    }

    /// The trainable parameters, in the order they were made.
    pub fn params(&self) -> &[(String, Var)] {
        &self.params
    }

    /// True when every trainable value is finite.
    pub fn all_finite(&self) -> CResult<bool> {
        for (_, v) in &self.params {
            if !with_data(v.as_tensor(), |d| d.iter().all(|x| x.is_finite()))? {
                return Ok(false);
            }
        }
        Ok(true)
    }

    /// Number of trainable values.
    pub fn count(&self) -> usize {
        self.params.iter().map(|(_, v)| v.elem_count()).sum()
    }

    /// Every parameter (`p.<name>`) and buffer (`b.<name>`), for saving.
    pub fn tensors(&self) -> Vec<(String, Tensor)> {
        let p = self
            .params
            .iter()
            .map(|(n, v)| (format!("p.{n}"), v.as_tensor().clone()));
        let b = self
            .buffers
            .iter()
            .map(|(n, v)| (format!("b.{n}"), v.as_tensor().clone()));
        p.chain(b).collect()
    }

    /// A deep copy of every parameter and buffer.
    pub fn snapshot(&self) -> CResult<Vec<(String, Tensor)>> {
        self.tensors()
            .into_iter()
            .map(|(n, t)| Ok((n, t.copy()?)))
            .collect()
    }

    /// Sets every parameter and buffer from `tensors` (as written by [`Store::tensors`]
    /// under `prefix`); every name must be there with the same shape.
    pub fn load(&self, tensors: &HashMap<String, Tensor>, prefix: &str) -> Result<(), String> {
        let all = self
            .params
            .iter()
            .map(|(n, v)| (format!("{prefix}p.{n}"), v))
            .chain(
                self.buffers
                    .iter()
                    .map(|(n, v)| (format!("{prefix}b.{n}"), v)),
            );
        for (name, var) in all {
            let t = tensors
                .get(&name)
                .ok_or_else(|| format!("tensor `{name}` is missing"))?;
            if t.dims() != var.dims() {
                return Err(format!(
                    "tensor `{name}` has shape {:?}, the network {:?}",
                    t.dims(),
                    var.dims()
                ));
            }
            let t = t.to_dtype(DType::F32).map_err(|e| e.to_string())?;
            var.set(&t).map_err(|e| e.to_string())?;
        }
        Ok(())
    }
}

/// Xavier-uniform values (TensorFlow's default `xavier_initializer`) for a layer.
pub fn xavier(rng: &mut impl Rng, fan_in: usize, fan_out: usize, n: usize) -> Vec<f32> {
    let a = (6.0 / (fan_in + fan_out).max(1) as f32).sqrt();
    (0..n).map(|_| rng.random_range(-a..a)).collect()
}

/// A dense layer `x · W (+ b)` on `(M, in)` rows.
#[derive(Debug)]
pub struct Dense {
    /// Weights, `(in, out)`.
    pub w: Var,
    /// Bias, `(out)`.
    pub b: Option<Var>,
}

impl Dense {
    /// A Xavier-initialised layer (bias zero).
    pub fn new(
        store: &mut Store,
        name: &str,
        fan_in: usize,
        fan_out: usize,
        bias: bool,
        rng: &mut impl Rng,
    ) -> CResult<Dense> {
        let w = store.param(
            &format!("{name}.w"),
            &[fan_in, fan_out],
            xavier(rng, fan_in, fan_out, fan_in * fan_out),
        )?;
        let b = if bias {
            Some(store.param(&format!("{name}.b"), &[fan_out], vec![0.0; fan_out])?)
        } else {
            None
        };
        Ok(Dense { w, b })
    }

    /// A layer with these weights and bias.
    pub fn with_values(
        store: &mut Store,
        name: &str,
        fan_in: usize,
        fan_out: usize,
        w: Vec<f32>,
        b: Vec<f32>,
    ) -> CResult<Dense> {
        let w = store.param(&format!("{name}.w"), &[fan_in, fan_out], w)?;
        let b = store.param(&format!("{name}.b"), &[fan_out], b)?;
        Ok(Dense { w, b: Some(b) })
    }

    /// `x · W + b` for `x` of shape `(M, in)`.
    pub fn forward(&self, x: &Tensor) -> CResult<Tensor> {
        let y = x.matmul(self.w.as_tensor())?;
        match &self.b {
            Some(b) => y.broadcast_add(b.as_tensor()),
            None => Ok(y),
        }
    }
}

/// How a forward pass runs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Pass {
    /// Training: batch statistics, running averages updated with this momentum
    /// (`1 − decay`), dropout on.
    Train {
        /// Weight of the batch statistics in the running averages.
        momentum: f64,
    },
    /// Evaluation: running statistics, no dropout.
    Eval,
}

/// Batch normalisation over the rows of `(M, C)` (ε = 1e-3 as PointNet's).
#[derive(Debug)]
pub struct BatchNorm {
    gamma: Var,
    beta: Var,
    running_mean: Var,
    running_var: Var,
    eps: f32,
}

impl BatchNorm {
    /// γ = 1, β = 0, running mean 0, running variance 1.
    pub fn new(store: &mut Store, name: &str, c: usize, eps: f32) -> CResult<BatchNorm> {
        Ok(BatchNorm {
            gamma: store.param(&format!("{name}.gamma"), &[c], vec![1.0; c])?,
            beta: store.param(&format!("{name}.beta"), &[c], vec![0.0; c])?,
            running_mean: store.buffer(&format!("{name}.mean"), &[c], vec![0.0; c])?,
            running_var: store.buffer(&format!("{name}.var"), &[c], vec![1.0; c])?,
            eps,
        })
    }

    /// Evaluation mode's per-column scale and shift (running statistics folded in).
    fn eval_affine(&self) -> CResult<(Vec<f32>, Vec<f32>)> {
        let g = self.gamma.to_vec1::<f32>()?;
        let b = self.beta.to_vec1::<f32>()?;
        let rm = self.running_mean.to_vec1::<f32>()?;
        let rv = self.running_var.to_vec1::<f32>()?;
        let scale: Vec<f32> = (0..g.len())
            .map(|j| g[j] / (rv[j] + self.eps).sqrt())
            .collect();
        let shift: Vec<f32> = (0..g.len()).map(|j| b[j] - rm[j] * scale[j]).collect();
        Ok((scale, shift))
    }

    /// Moves the running averages towards a batch's statistics by `momentum`.
    fn update_running(&self, mean: &[f32], var: &[f32], momentum: f64) -> CResult<()> {
        let m = momentum as f32;
        let blend = |running: &Var, batch: &[f32]| -> CResult<()> {
            let r = running.to_vec1::<f32>()?;
            let v: Vec<f32> = r
                .iter()
                .zip(batch)
                .map(|(r, b)| r * (1.0 - m) + b * m)
                .collect();
            running.set(&Tensor::from_vec(v, batch.len(), &Device::Cpu)?)
        };
        blend(&self.running_mean, mean)?;
        blend(&self.running_var, var)
    }

    /// Normalises `x` (`(M, C)`), then applies a ReLU when `relu`.
    pub fn forward(&self, x: &Tensor, pass: Pass, relu: bool) -> CResult<Tensor> {
        let c = self.gamma.elem_count();
        match pass {
            Pass::Train { momentum } => {
                let (mean, var) = with_data(x, |d| column_stats(d, c))?;
                self.update_running(&mean, &var, momentum)?;
                let op = BatchNormTrain {
                    inv_std: var.iter().map(|v| 1.0 / (v + self.eps).sqrt()).collect(),
                    mean,
                    relu,
                };
                x.contiguous()?
                    .apply_op3(self.gamma.as_tensor(), self.beta.as_tensor(), op)
            }
            Pass::Eval => {
                let (scale, shift) = self.eval_affine()?;
                x.contiguous()?
                    .apply_op1_no_bwd(&AffineRows { scale, shift, relu })
            }
        }
    }
}

/// A dense layer without bias followed by batch norm and ReLU: the per-point "conv" and
/// hidden FC layers of PointNet. (A bias before batch norm is cancelled by its mean, so
/// it is left out: the function and its training are the same.)
#[derive(Debug)]
pub struct Block {
    /// The linear map.
    pub dense: Dense,
    /// Its normalisation.
    pub bn: BatchNorm,
}

impl Block {
    /// A block `fan_in → fan_out`.
    pub fn new(
        store: &mut Store,
        name: &str,
        fan_in: usize,
        fan_out: usize,
        rng: &mut impl Rng,
    ) -> CResult<Block> {
        Ok(Block {
            dense: Dense::new(store, name, fan_in, fan_out, false, rng)?,
            bn: BatchNorm::new(store, &format!("{name}.bn"), fan_out, 1e-3)?,
        })
    }

    /// `relu(bn(x · W))`; in training as one fused op ([`dense_bn_train`]).
    pub fn forward(&self, x: &Tensor, pass: Pass) -> CResult<Tensor> {
        match pass {
            Pass::Train { momentum } if self.dense.b.is_none() => self.fused(x, momentum, None),
            _ => self.bn.forward(&self.dense.forward(x)?, pass, true),
        }
    }

    /// Training through the fused op (pooled over `pool` clouds when set), running
    /// statistics updated.
    fn fused(&self, x: &Tensor, momentum: f64, pool: Option<usize>) -> CResult<Tensor> {
        let bn = &self.bn;
        let (y, mean, var) = dense_bn_train(
            x,
            self.dense.w.as_tensor(),
            (bn.gamma.as_tensor(), bn.beta.as_tensor()),
            bn.eps,
            true,
            pool,
        )?;
        bn.update_running(&mean, &var, momentum)?;
        Ok(y)
    }

    /// `relu(bn(x · W))` max-pooled over the points of each of `clouds` clouds (rows
    /// `b·N .. (b+1)·N` of x are cloud b): `(B, C)`. In training one fused op that never
    /// forms the `(B·N, C)` activation.
    pub fn forward_max(&self, x: &Tensor, clouds: usize, pass: Pass) -> CResult<Tensor> {
        match pass {
            Pass::Train { momentum } if self.dense.b.is_none() => {
                self.fused(x, momentum, Some(clouds))
            }
            Pass::Eval => {
                // No gradient: the max of the affine map straight from x · W.
                let (scale, shift) = self.bn.eval_affine()?;
                self.dense
                    .forward(x)?
                    .contiguous()?
                    .apply_op1_no_bwd(&AffineMax {
                        scale,
                        shift,
                        relu: true,
                        clouds,
                    })
            }
            _ => {
                let h = self.forward(x, pass)?;
                let (m, c) = h.dims2()?;
                h.reshape((clouds, m / clouds.max(1), c))?
                    .apply_op1(MaxOverPoints)
            }
        }
    }
}

/// Inverted dropout: `x · mask / keep` with a mask drawn from `rng` in training; `x` in
/// evaluation.
pub fn dropout(x: &Tensor, keep: f32, pass: Pass, rng: &mut impl Rng) -> CResult<Tensor> {
    if pass == Pass::Eval || keep >= 1.0 {
        return Ok(x.clone());
    }
    let n = x.elem_count();
    let mask: Vec<f32> = (0..n)
        .map(|_| {
            if rng.random::<f32>() < keep {
                1.0 / keep
            } else {
                0.0
            }
        })
        .collect();
    x.mul(&Tensor::from_vec(mask, x.shape(), x.device())?)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A block's pooled forward pass equals its plain one followed by the max over the
    /// points, in training (same running statistics after) and in evaluation.
    #[test]
    fn pooled_block_matches_block_then_max() -> CResult<()> {
        let mut r = flow_core::seed::rng(5);
        let (b, n, k, c) = (2, 50, 3, 8);
        let data: Vec<f32> = (0..b * n * k).map(|_| r.random_range(-1.0..1.0)).collect();
        let x = Tensor::from_vec(data, (b * n, k), &Device::Cpu)?;
        let blocks: Vec<Block> = (0..2)
            .map(|_| {
                Block::new(
                    &mut Store::new(),
                    "conv",
                    k,
                    c,
                    &mut flow_core::seed::rng(6),
                )
            })
            .collect::<CResult<_>>()?;
        let train = Pass::Train { momentum: 0.5 };
        for pass in [train, Pass::Eval] {
            let pooled = blocks[0].forward_max(&x, b, pass)?;
            let plain = blocks[1]
                .forward(&x, pass)?
                .reshape((b, n, c))?
                .apply_op1(MaxOverPoints)?;
            let d = (pooled - plain)?
                .abs()?
                .flatten_all()?
                .max(0)?
                .to_scalar::<f32>()?;
            assert!(d < 1e-6, "{pass:?}: {d}");
            let (s0, s1) = (blocks[0].bn.eval_affine()?, blocks[1].bn.eval_affine()?);
            assert_eq!(s0, s1);
        }
        Ok(())
    }

    #[test]
    fn store_round_trips_and_refuses_other_shapes() -> CResult<()> {
        let mut r = flow_core::seed::rng(1);
        let mut s = Store::new();
        let d = Dense::new(&mut s, "fc", 3, 4, true, &mut r)?;
        let bn = BatchNorm::new(&mut s, "bn", 4, 1e-3)?;
        let x = Tensor::from_vec(vec![1f32, 2.0, 3.0, 0.0, 1.0, -1.0], (2, 3), &Device::Cpu)?;
        let y = bn.forward(&d.forward(&x)?, Pass::Train { momentum: 0.5 }, true)?;
        assert_eq!(y.dims(), &[2, 4]);
        assert_eq!(s.count(), 12 + 4 + 8);
        let saved: HashMap<String, Tensor> = s.snapshot()?.into_iter().collect();
        assert_eq!(saved.len(), 6);
        let mut r2 = flow_core::seed::rng(2);
        let mut s2 = Store::new();
        let d2 = Dense::new(&mut s2, "fc", 3, 4, true, &mut r2)?;
        let bn2 = BatchNorm::new(&mut s2, "bn", 4, 1e-3)?;
        s2.load(&saved, "").map_err(candle_core::Error::msg)?;
        let a = bn.forward(&d.forward(&x)?, Pass::Eval, false)?;
        let b = bn2.forward(&d2.forward(&x)?, Pass::Eval, false)?;
        assert_eq!(a.to_vec2::<f32>()?, b.to_vec2::<f32>()?);
        let mut s3 = Store::new();
        Dense::new(&mut s3, "fc", 3, 5, true, &mut r2)?;
        let e = s3.load(&saved, "").unwrap_err();
        assert!(e.contains("shape"), "{e}");
        // Dropout keeps the mean roughly and is the identity in evaluation.
        let ones = Tensor::ones((100, 100), DType::F32, &Device::Cpu)?;
        let m = dropout(&ones, 0.7, Pass::Train { momentum: 0.1 }, &mut r)?
            .mean_all()?
            .to_scalar::<f32>()?;
        assert!((m - 1.0).abs() < 0.05, "{m}");
        let same = dropout(&ones, 0.7, Pass::Eval, &mut r)?;
        assert_eq!(same.sum_all()?.to_scalar::<f32>()?, 10_000.0);
        Ok(())
    }
}
