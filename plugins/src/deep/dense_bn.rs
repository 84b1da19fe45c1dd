//! `act(bn(x · W))` in training mode as one candle op: PointNet's per-point "conv" and
//! hidden FC layers.
//!
//! As two ops (a matmul, then [`BatchNormTrain`](super::ops::BatchNormTrain)) candle's
//! autograd kept the product as a graph node and, on the way back, accumulated its
//! gradient into a fresh zero tensor (`zeros_like` then `add`: three passes over a
//! 32 768 × 1 024 matrix for the widest layer). Here the backward pass computes that
//! gradient into its own buffer and goes straight on to the two products of the matmul
//! backward (gemm, as candle's own matmul).
//!
//! With `pool`, the op also takes the max over each cloud's points (PointNet's symmetric
//! function), so the widest activations (`(B·N, 1024)`) never become tensors: the forward
//! pass keeps only each column's first maximising point, and the backward pass, whose
//! incoming gradient then lives on those points alone, needs no dense `dy` at all.

use std::sync::{Arc, Mutex};

use candle_core::{CpuStorage, CustomOp1, CustomOp3, Layout, Shape, Tensor, bail};
use gemm::Parallelism;
use rayon::prelude::*;

use super::ops::{BLOCK, affine_rows, bn_backward, column_stats, with_data};

type CResult<T> = candle_core::Result<T>;

/// `dst (m × n) = lhs (m × k) · rhs (k × n)`, all row-major, where `lhs_t` / `rhs_t` say the
/// operand is stored transposed (`k × m`, `n × k`).
fn matmul_into(
    dst: &mut [f32],
    (m, n, k): (usize, usize, usize),
    lhs: &[f32],
    lhs_t: bool,
    rhs: &[f32],
    rhs_t: bool,
) {
    assert!(dst.len() == m * n && lhs.len() == m * k && rhs.len() == k * n);
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        dst.fill(0.0);
        return;
    }
    // (row stride, column stride) of each operand as stored.
    let (lrs, lcs) = if lhs_t { (1, m) } else { (k, 1) };
    let (rrs, rcs) = if rhs_t { (1, k) } else { (n, 1) };
    let threads = rayon::current_num_threads();
    let par = if threads > 1 {
        Parallelism::Rayon(threads)
    } else {
        Parallelism::None
    };
    // SAFETY: the assertion above bounds every index gemm forms from these dimensions
    // and strides (row i, column j of an operand is at i·rs + j·cs, inside its slice);
    // `dst` is a unique borrow, not read (`read_dst` false) and not aliased by the inputs.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            false,
            lhs.as_ptr(),
            lcs as isize,
            lrs as isize,
            rhs.as_ptr(),
            rcs as isize,
            rrs as isize,
            0.0,
            1.0,
            false,
            false,
            false,
            par,
        );
    }
}

/// What the forward pass keeps for the backward pass, and hands the caller the batch
/// statistics from.
#[derive(Debug, Default)]
pub struct Saved {
    /// `x · W`, `(M, C)` row-major.
    pre: Vec<f32>,
    /// Column means of `x · W`.
    pub mean: Vec<f32>,
    /// Biased column variances of `x · W`.
    pub var: Vec<f32>,
    inv_std: Vec<f32>,
    /// With pooling: per cloud and column, the row of the first point holding the maximum,
    /// and that maximum, `(B, C)`.
    argmax: Vec<usize>,
    max: Vec<f32>,
}

/// The op; arguments x `(M, in)`, W `(in, C)`, and γ, β stacked as `(2, C)`.
#[derive(Debug)]
struct DenseBnTrain {
    eps: f32,
    relu: bool,
    /// Max over the points of this many clouds (rows `b·N .. (b+1)·N` are cloud b).
    pool: Option<usize>,
    saved: Arc<Mutex<Saved>>,
}

/// Evaluation's pooled layer: `max` over each cloud's points of `act(x · scale + shift)`
/// per column of an `(B·N, C)` matrix, giving `(B, C)`; no backward pass.
#[derive(Clone, Debug)]
pub struct AffineMax {
    /// Per-column factor.
    pub scale: Vec<f32>,
    /// Per-column offset.
    pub shift: Vec<f32>,
    /// Apply a ReLU.
    pub relu: bool,
    /// Clouds in the batch.
    pub clouds: usize,
}

impl CustomOp1 for AffineMax {
    fn name(&self) -> &'static str {
        "flow-affine-max"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> CResult<(CpuStorage, Shape)> {
        let (m, c) = dims2(l, "x")?;
        let b = self.clouds;
        if c != self.scale.len() || c == 0 || b == 0 || m % b != 0 {
            bail!(
                "affine max: {m}×{c} rows do not fit {b} clouds of {} channels",
                self.scale.len()
            );
        }
        let (_, max) = pooled_max(contiguous(s, l)?, b, &self.scale, &self.shift, self.relu);
        Ok((CpuStorage::F32(max), Shape::from((b, c))))
    }
}

/// Per cloud and column, the first row maximising `act(pre · scale + shift)` (the same
/// expression as [`affine_rows`], so the same bits) and the maximum: `(argmax, max)`,
/// `(B, C)` each, rows counted over the whole matrix.
fn pooled_max(
    pre: &[f32],
    clouds: usize,
    scale: &[f32],
    shift: &[f32],
    relu: bool,
) -> (Vec<usize>, Vec<f32>) {
    let c = scale.len();
    let n = pre.len() / (c * clouds).max(1);
    let mut arg = vec![0usize; clouds * c];
    let mut max = vec![f32::NEG_INFINITY; clouds * c];
    arg.par_chunks_mut(c.max(1))
        .zip(max.par_chunks_mut(c.max(1)))
        .enumerate()
        .for_each(|(b, (arg, max))| {
            let (scale, shift) = (&scale[..c], &shift[..c]);
            let (arg, max) = (&mut arg[..c], &mut max[..c]);
            for p in b * n..(b + 1) * n {
                let row = &pre[p * c..(p + 1) * c];
                for j in 0..c {
                    let v = row[j] * scale[j] + shift[j];
                    let v = if relu { v.max(0.0) } else { v };
                    let better = v > max[j];
                    max[j] = if better { v } else { max[j] };
                    arg[j] = if better { p } else { arg[j] };
                }
            }
        });
    (arg, max)
}

fn dims2(l: &Layout, what: &str) -> CResult<(usize, usize)> {
    match l.dims() {
        &[a, b] => Ok((a, b)),
        d => bail!("dense + batch norm: {what} must be 2-D, got {d:?}"),
    }
}

fn contiguous<'a>(s: &'a CpuStorage, l: &Layout) -> CResult<&'a [f32]> {
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&s.as_slice::<f32>()?[a..b]),
        None => bail!("dense + batch norm: expected contiguous f32 tensors"),
    }
}

impl CustomOp3 for DenseBnTrain {
    fn name(&self) -> &'static str {
        "flow-dense-bn-train"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> CResult<(CpuStorage, Shape)> {
        let ((m, k), (k2, c), (two, c2)) = (dims2(l1, "x")?, dims2(l2, "W")?, dims2(l3, "γβ")?);
        if k != k2 || two != 2 || c != c2 || c == 0 {
            bail!("dense + batch norm: x {m}×{k}, W {k2}×{c}, γβ {two}×{c2} do not fit");
        }
        let (x, w, gb) = (
            contiguous(s1, l1)?,
            contiguous(s2, l2)?,
            contiguous(s3, l3)?,
        );
        let mut pre = vec![0.0f32; m * c];
        matmul_into(&mut pre, (m, c, k), x, false, w, false);
        let (mean, var) = column_stats(&pre, c);
        let inv_std: Vec<f32> = var.iter().map(|v| 1.0 / (v + self.eps).sqrt()).collect();
        let (g, b) = gb.split_at(c);
        let scale: Vec<f32> = g.iter().zip(&inv_std).map(|(g, s)| g * s).collect();
        let shift: Vec<f32> = (0..c).map(|j| b[j] - mean[j] * scale[j]).collect();
        let mut saved = lock(&self.saved)?;
        let (out, shape) = match self.pool {
            Some(b) => {
                if b == 0 || m % b != 0 {
                    bail!("dense + batch norm: {m} rows are not {b} clouds of equal size");
                }
                let (argmax, max) = pooled_max(&pre, b, &scale, &shift, self.relu);
                saved.argmax = argmax;
                saved.max = max.clone();
                (max, Shape::from((b, c)))
            }
            None => (
                affine_rows(&pre, &scale, &shift, self.relu),
                Shape::from((m, c)),
            ),
        };
        saved.pre = pre;
        saved.mean = mean;
        saved.var = var;
        saved.inv_std = inv_std;
        Ok((CpuStorage::F32(out), shape))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        gb: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> CResult<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (m, k) = x.dims2()?;
        let c = w.dim(1)?;
        let saved = lock(&self.saved)?;
        let gamma = gb.get(0)?.to_vec1::<f32>()?;
        // The batch norm's backward pass gives d(x · W); then the matmul's two products.
        let (dpre, dgamma, dbeta) = match self.pool {
            None => with_data(res, |y| {
                with_data(grad, |dy| {
                    bn_backward(
                        &saved.pre,
                        y,
                        dy,
                        &gamma,
                        &saved.mean,
                        &saved.inv_std,
                        self.relu,
                    )
                })
            })??,
            Some(_) => with_data(grad, |g| pooled_bn_backward(&saved, g, &gamma, self.relu))?,
        };
        let (dx, dw) = with_data(x, |x| {
            with_data(w, |w| {
                let mut dx = vec![0.0f32; m * k];
                matmul_into(&mut dx, (m, k, c), &dpre, false, w, true);
                let mut dw = vec![0.0f32; k * c];
                matmul_into(&mut dw, (k, c, m), x, true, &dpre, false);
                (dx, dw)
            })
        })??;
        let dev = x.device();
        let mut dgb = dgamma;
        dgb.extend_from_slice(&dbeta);
        Ok((
            Some(Tensor::from_vec(dx, (m, k), dev)?),
            Some(Tensor::from_vec(dw, (k, c), dev)?),
            Some(Tensor::from_vec(dgb, (2, c), dev)?),
        ))
    }
}

/// [`bn_backward`] when the output was max-pooled: the gradient `g` `(B, C)` reaches each
/// column only at its maximising point (and only where the ReLU passed the maximum).
fn pooled_bn_backward(
    saved: &Saved,
    g: &[f32],
    gamma: &[f32],
    relu: bool,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let c = gamma.len();
    let pre = &saved.pre;
    let m = pre.len() / c.max(1);
    let (mean, inv) = (&saved.mean[..c], &saved.inv_std[..c]);
    let floor = if relu { 0.0 } else { f32::NEG_INFINITY };
    let d: Vec<f32> = g
        .iter()
        .zip(&saved.max)
        .map(|(&g, &y)| if y > floor { g } else { 0.0 })
        .collect();
    // Sums over the maximising points, cloud by cloud in order.
    let (mut db, mut dg) = (vec![0.0f64; c], vec![0.0f64; c]);
    for (i, (&d, &row)) in d.iter().zip(&saved.argmax).enumerate() {
        let j = i % c;
        let xh = (pre[row * c + j] - mean[j]) * inv[j];
        db[j] += f64::from(d);
        dg[j] += f64::from(d * xh);
    }
    let db: Vec<f32> = db.into_iter().map(|v| v as f32).collect();
    let dg: Vec<f32> = dg.into_iter().map(|v| v as f32).collect();
    let mf = m.max(1) as f32;
    let k: Vec<f32> = (0..c).map(|j| gamma[j] * inv[j] / mf).collect();
    let mut dpre = vec![0.0f32; pre.len()];
    dpre.par_chunks_mut(BLOCK * c.max(1))
        .zip(pre.par_chunks(BLOCK * c.max(1)))
        .for_each(|(out, pre)| {
            let (k, db, dg) = (&k[..c], &db[..c], &dg[..c]);
            for (o, xr) in out.chunks_exact_mut(c).zip(pre.chunks_exact(c)) {
                let (o, xr) = (&mut o[..c], &xr[..c]);
                for j in 0..c {
                    let xh = (xr[j] - mean[j]) * inv[j];
                    o[j] = k[j] * (-db[j] - xh * dg[j]);
                }
            }
        });
    for (i, (&d, &row)) in d.iter().zip(&saved.argmax).enumerate() {
        let j = i % c;
        dpre[row * c + j] += k[j] * mf * d;
    }
    (dpre, dg, db)
}

/// Training-mode `act(bn(x · W))` with the batch's own statistics, for x `(M, in)`, W
/// `(in, C)`, γ and β `(C)`: `(M, C)`. With `pool: Some(B)`, followed by the max over the
/// points of each of B clouds (rows `b·N .. (b+1)·N` are cloud b): `(B, C)`, the gradient
/// flowing to the first point holding each maximum, as
/// [`MaxOverPoints`](super::ops::MaxOverPoints)'s. Also returns the batch's column means
/// and biased variances (for the running averages).
pub fn dense_bn_train(
    x: &Tensor,
    w: &Tensor,
    (gamma, beta): (&Tensor, &Tensor),
    eps: f32,
    relu: bool,
    pool: Option<usize>,
) -> CResult<(Tensor, Vec<f32>, Vec<f32>)> {
    let gb = Tensor::stack(&[gamma, beta], 0)?;
    let saved = Arc::new(Mutex::new(Saved::default()));
    let op = DenseBnTrain {
        eps,
        relu,
        pool,
        saved: Arc::clone(&saved),
    };
    let y = x.contiguous()?.apply_op3(&w.contiguous()?, &gb, op)?;
    let s = lock(&saved)?;
    Ok((y, s.mean.clone(), s.var.clone()))
}

/// The saved state, or an error if a panic poisoned its lock.
fn lock(saved: &Mutex<Saved>) -> CResult<std::sync::MutexGuard<'_, Saved>> {
    saved
        .lock()
        .map_err(|_| candle_core::Error::Msg("dense + batch norm: state poisoned".into()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::deep::ops::{BatchNormTrain, MaxOverPoints};
    use candle_core::backprop::GradStore;
    use candle_core::{Device, Var};

    fn uniform(seed: u64) -> impl FnMut(usize) -> Vec<f32> {
        let mut r = flow_core::seed::rng(seed);
        move |n| {
            (0..n)
                .map(|_| rand::Rng::random_range(&mut r, -1.0..1.0))
                .collect()
        }
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> CResult<f32> {
        (a - b)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()
    }

    /// Both stores hold gradients of every one of `vars`, within `tol` of each other.
    fn same_gradients(got: &GradStore, want: &GradStore, vars: &[&Var], tol: f32) -> CResult<()> {
        for v in vars {
            let (Some(a), Some(e)) = (got.get(v.as_tensor()), want.get(v.as_tensor())) else {
                panic!("missing gradient");
            };
            let d = max_diff(a, e)?;
            assert!(d < tol, "gradients differ by {d}");
        }
        Ok(())
    }

    /// The fused op equals a matmul followed by the batch-norm op, forward, in its
    /// statistics and in all the gradients.
    #[test]
    fn matches_matmul_then_batch_norm() -> CResult<()> {
        let dev = Device::Cpu;
        let mut rand = uniform(9);
        let (m, k, c) = (700, 6, 5);
        let x = Var::from_vec(rand(m * k), (m, k), &dev)?;
        let w = Var::from_vec(rand(k * c), (k, c), &dev)?;
        let g = Var::from_vec(vec![0.5f32, 1.0, 1.5, -1.0, 2.0], c, &dev)?;
        let b = Var::from_vec(vec![0.1f32, -0.2, 0.0, 0.3, 0.05], c, &dev)?;
        let weights = Tensor::from_vec(rand(m * c), (m, c), &dev)?;
        for relu in [true, false] {
            let eps = 1e-3;
            let pre = x.matmul(w.as_tensor())?;
            let (mean, var) = with_data(&pre, |d| column_stats(d, c))?;
            let op = BatchNormTrain {
                inv_std: var.iter().map(|v| 1.0 / (v + eps).sqrt()).collect(),
                mean: mean.clone(),
                relu,
            };
            let reference = pre.apply_op3(g.as_tensor(), b.as_tensor(), op)?;
            let gr = (reference.clone() * &weights)?.sum_all()?.backward()?;
            let (y, fmean, fvar) = dense_bn_train(&x, &w, (&g, &b), eps, relu, None)?;
            let gf = (y.clone() * &weights)?.sum_all()?.backward()?;
            assert!(max_diff(&y, &reference)? < 1e-5);
            assert_eq!((fmean, fvar), (mean, var));
            same_gradients(&gf, &gr, &[&x, &w, &g, &b], 1e-4)?;
        }
        Ok(())
    }

    /// Pooled, it equals the unpooled op followed by `MaxOverPoints`, forward and in all
    /// the gradients, ties (the ReLU's zeros) included.
    #[test]
    fn pooled_matches_max_over_points() -> CResult<()> {
        let dev = Device::Cpu;
        let mut rand = uniform(11);
        let (b, n, k, c) = (3, 200, 4, 6);
        let x = Var::from_vec(rand(b * n * k), (b * n, k), &dev)?;
        let w = Var::from_vec(rand(k * c), (k, c), &dev)?;
        // A negative γ and a large negative β: columns whose maximum the ReLU clips to 0.
        let g = Var::from_vec(vec![0.5f32, 1.0, -1.5, 1.0, 2.0, 0.1], c, &dev)?;
        let be = Var::from_vec(vec![0.1f32, -0.2, 0.0, 0.3, -9.0, 0.05], c, &dev)?;
        let weights = Tensor::from_vec(rand(b * c), (b, c), &dev)?;
        let (y, ..) = dense_bn_train(&x, &w, (&g, &be), 1e-3, true, None)?;
        let reference = y.reshape((b, n, c))?.apply_op1(MaxOverPoints)?;
        let gr = (reference.clone() * &weights)?.sum_all()?.backward()?;
        let (pooled, ..) = dense_bn_train(&x, &w, (&g, &be), 1e-3, true, Some(b))?;
        let gf = (pooled.clone() * &weights)?.sum_all()?.backward()?;
        assert_eq!(max_diff(&pooled, &reference)?, 0.0);
        same_gradients(&gf, &gr, &[&x, &w, &g, &be], 1e-4)
    }

    /// Shapes that do not fit are errors, not panics.
    #[test]
    fn refuses_mismatched_shapes() -> CResult<()> {
        let dev = Device::Cpu;
        let x = Tensor::zeros((4, 3), candle_core::DType::F32, &dev)?;
        let w = Tensor::zeros((2, 5), candle_core::DType::F32, &dev)?;
        let g = Tensor::ones(5, candle_core::DType::F32, &dev)?;
        assert!(dense_bn_train(&x, &w, (&g, &g), 1e-3, true, None).is_err());
        let w = Tensor::zeros((3, 5), candle_core::DType::F32, &dev)?;
        assert!(dense_bn_train(&x, &w, (&g, &g), 1e-3, true, Some(3)).is_err());
        Ok(())
    }
}
