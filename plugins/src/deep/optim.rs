//! Optimisers over a [`Store`]'s parameters: Adam (PointNet) and SGD with momentum and an
//! L2 penalty (VoxNet; candle has no SGD with momentum). Their state is plain vectors so a
//! checkpoint can save and restore it exactly.

use candle_core::backprop::GradStore;
use candle_core::{Device, Tensor};

use super::layers::Store;
use super::ops::with_data;

type CResult<T> = candle_core::Result<T>;

/// The optimiser's kind and constants.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Kind {
    /// Adam with β₁, β₂, ε.
    Adam {
        /// First-moment decay.
        beta1: f64,
        /// Second-moment decay.
        beta2: f64,
        /// Denominator guard.
        eps: f64,
    },
    /// SGD with momentum: `v ← μ·v − lr·(g + λ·p)`, `p ← p + v`.
    Sgd {
        /// Momentum μ.
        momentum: f64,
        /// L2 weight λ (gradient of `λ/2 · Σ p²`).
        weight_decay: f64,
    },
}

impl Kind {
    /// Adam with the usual constants (0.9, 0.999, 1e-8), as TensorFlow's.
    pub fn adam() -> Kind {
        Kind::Adam {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// An optimiser and its state, one pair of moment vectors per parameter.
#[derive(Clone, Debug)]
pub struct Optimizer {
    /// The rule.
    pub kind: Kind,
    /// Steps taken.
    pub steps: u64,
    /// First moments (Adam) or velocities (SGD).
    pub m: Vec<Vec<f32>>,
    /// Second moments (Adam; empty vectors for SGD).
    pub v: Vec<Vec<f32>>,
}

impl Optimizer {
    /// A fresh optimiser for the parameters of `store`.
    pub fn new(kind: Kind, store: &Store) -> Optimizer {
        let sizes: Vec<usize> = store.params().iter().map(|(_, v)| v.elem_count()).collect();
        Optimizer {
            kind,
            steps: 0,
            m: sizes.iter().map(|&n| vec![0.0; n]).collect(),
            v: match kind {
                Kind::Adam { .. } => sizes.iter().map(|&n| vec![0.0; n]).collect(),
                Kind::Sgd { .. } => sizes.iter().map(|_| Vec::new()).collect(),
            },
        }
    }

    /// One step with learning rate `lr`; parameters without a gradient take a zero one.
    pub fn step(&mut self, store: &Store, grads: &GradStore, lr: f64) -> CResult<()> {
        self.steps += 1;
        let t = self.steps as f64;
        for (i, (_, var)) in store.params().iter().enumerate() {
            let n = var.elem_count();
            let g: Vec<f32> = match grads.get(var.as_tensor()) {
                Some(g) => with_data(g, <[f32]>::to_vec)?,
                None => vec![0.0; n],
            };
            let mut p = with_data(var.as_tensor(), <[f32]>::to_vec)?;
            let m = &mut self.m[i];
            match self.kind {
                Kind::Adam { beta1, beta2, eps } => {
                    let v = &mut self.v[i];
                    // TensorFlow's form: lr_t = lr·√(1−β₂ᵗ)/(1−β₁ᵗ), p −= lr_t·m/(√v + ε).
                    let lr_t = (lr * (1.0 - beta2.powf(t)).sqrt() / (1.0 - beta1.powf(t))) as f32;
                    let (b1, b2, e) = (beta1 as f32, beta2 as f32, eps as f32);
                    for k in 0..n {
                        m[k] = b1 * m[k] + (1.0 - b1) * g[k];
                        v[k] = b2 * v[k] + (1.0 - b2) * g[k] * g[k];
                        p[k] -= lr_t * m[k] / (v[k].sqrt() + e);
                    }
                }
                Kind::Sgd {
                    momentum,
                    weight_decay,
                } => {
                    let (mu, wd, lr) = (momentum as f32, weight_decay as f32, lr as f32);
                    for k in 0..n {
                        m[k] = mu * m[k] - lr * (g[k] + wd * p[k]);
                        p[k] += m[k];
                    }
                }
            }
            var.set(&Tensor::from_vec(p, var.shape(), &Device::Cpu)?)?;
        }
        Ok(())
    }

    /// The state as named tensors (`o.m.<i>`, `o.v.<i>`), for a checkpoint.
    pub fn tensors(&self) -> CResult<Vec<(String, Tensor)>> {
        let mut out = Vec::new();
        for (name, vs) in [("m", &self.m), ("v", &self.v)] {
            for (i, v) in vs.iter().enumerate() {
                if !v.is_empty() {
                    out.push((
                        format!("o.{name}.{i}"),
                        Tensor::from_slice(v, v.len(), &Device::Cpu)?,
                    ));
                }
            }
        }
        Ok(out)
    }

    /// Restores the state saved by [`Optimizer::tensors`] after `steps` steps.
    pub fn load(
        &mut self,
        tensors: &std::collections::HashMap<String, Tensor>,
        steps: u64,
    ) -> Result<(), String> {
        for (name, vs) in [("m", &mut self.m), ("v", &mut self.v)] {
            for (i, v) in vs.iter_mut().enumerate() {
                if v.is_empty() {
                    continue;
                }
                let key = format!("o.{name}.{i}");
                let t = tensors
                    .get(&key)
                    .ok_or_else(|| format!("`{key}` missing"))?;
                let data = t.to_vec1::<f32>().map_err(|e| e.to_string())?;
                if data.len() != v.len() {
                    return Err(format!(
                        "`{key}` has {} values, expected {}",
                        data.len(),
                        v.len()
                    ));
                }
                *v = data;
            }
        }
        self.steps = steps;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Minimises (p − 3)² with both rules.
    #[test]
    fn both_rules_descend() -> CResult<()> {
        for kind in [
            Kind::adam(),
            Kind::Sgd {
                momentum: 0.9,
                weight_decay: 0.0,
            },
        ] {
            let mut s = Store::new();
            let p = s.param("p", &[2], vec![0.0, 10.0])?;
            let mut opt = Optimizer::new(kind, &s);
            for _ in 0..300 {
                let loss = (p.as_tensor() - 3.0)?.sqr()?.sum_all()?;
                let g = loss.backward()?;
                opt.step(&s, &g, 0.05)?;
            }
            let v = p.to_vec1::<f32>()?;
            assert!(v.iter().all(|x| (x - 3.0).abs() < 0.1), "{kind:?}: {v:?}");
            let saved: std::collections::HashMap<_, _> = opt.tensors()?.into_iter().collect();
            let mut again = Optimizer::new(kind, &s);
            again
                .load(&saved, opt.steps)
                .map_err(candle_core::Error::msg)?;
            assert_eq!(again.m, opt.m);
            assert_eq!(again.v, opt.v);
        }
        // The L2 term pulls towards 0.
        let mut s = Store::new();
        let p = s.param("p", &[1], vec![1.0])?;
        let mut opt = Optimizer::new(
            Kind::Sgd {
                momentum: 0.0,
                weight_decay: 0.5,
            },
            &s,
        );
        let g = (p.as_tensor() * 0.0)?.sum_all()?.backward()?;
        opt.step(&s, &g, 0.1)?;
        assert!((p.to_vec1::<f32>()?[0] - 0.95).abs() < 1e-6);
        Ok(())
    }
}
