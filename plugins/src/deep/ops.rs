//! Fused CPU kernels for the heavy per-point layers, as candle custom ops with their own
//! backward passes: batch normalisation (+ ReLU) over the rows of an `(M, C)` matrix and a
//! max over the points of a `(B, N, C)` tensor.
//!
//! candle reduces over a non-last dimension one element at a time with an index division
//! per element and runs elementwise ops on one thread; PointNet normalises 32 768 × 1024
//! activations per layer, so these run in row blocks with rayon instead. Column sums add
//! fixed blocks of [`BLOCK`] rows in block order, so results do not depend on the thread
//! count.

use candle_core::{CpuStorage, CustomOp1, CustomOp3, Layout, Shape, Storage, Tensor, bail};
use rayon::prelude::*;

/// Rows per block of the column reductions (fixed: results do not depend on threads).
pub const BLOCK: usize = 256;

type CResult<T> = candle_core::Result<T>;

/// The contiguous f32 data of a storage under `layout`.
fn slice<'a>(s: &'a CpuStorage, l: &Layout) -> CResult<&'a [f32]> {
    let data = s.as_slice::<f32>()?;
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => bail!("deep op: expected a contiguous f32 tensor"),
    }
}

/// Runs `f` on the contiguous f32 data of `t` (made contiguous first when needed).
pub fn with_data<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> CResult<R> {
    let t = t.contiguous()?;
    let (s, l) = t.storage_and_layout();
    match &*s {
        Storage::Cpu(c) => Ok(f(slice(c, l)?)),
        _ => bail!("deep op: CPU tensors only"),
    }
}

/// Per-column sums over `(m, c)` row-major data seen as blocks of [`BLOCK`] rows: `add`
/// adds one block (given its rows of every input, flat) into `k` f32 accumulators of `c`
/// columns each; the block sums are then added in f64, in block order, so the result
/// does not depend on the thread count. Written as slice loops so that they vectorise.
fn block_column_sums(
    rows: usize,
    c: usize,
    k: usize,
    add: impl Fn(std::ops::Range<usize>, &mut [Vec<f32>]) + Sync,
) -> Vec<Vec<f64>> {
    let blocks = rows.div_ceil(BLOCK);
    let partial: Vec<Vec<Vec<f32>>> = (0..blocks)
        .into_par_iter()
        .map(|b| {
            let mut acc = vec![vec![0.0f32; c]; k];
            add(b * BLOCK * c..((b + 1) * BLOCK).min(rows) * c, &mut acc);
            acc
        })
        .collect();
    let mut out = vec![vec![0.0f64; c]; k];
    for p in partial {
        for (o, a) in out.iter_mut().zip(p) {
            for (o, a) in o.iter_mut().zip(a) {
                *o += f64::from(a);
            }
        }
    }
    out
}

/// Mean and biased variance of every column of a row-major `(m, c)` matrix.
pub fn column_stats(x: &[f32], c: usize) -> (Vec<f32>, Vec<f32>) {
    let rows = x.len() / c.max(1);
    let m = rows.max(1) as f64;
    let sums = block_column_sums(rows, c, 1, |r, acc| {
        for row in x[r].chunks_exact(c) {
            for (a, &v) in acc[0].iter_mut().zip(row) {
                *a += v;
            }
        }
    });
    let mean: Vec<f32> = sums[0].iter().map(|s| (s / m) as f32).collect();
    let sq = block_column_sums(rows, c, 1, |r, acc| {
        for row in x[r].chunks_exact(c) {
            for ((a, &v), &mu) in acc[0].iter_mut().zip(row).zip(&mean) {
                let d = v - mu;
                *a += d * d;
            }
        }
    });
    (mean, sq[0].iter().map(|v| (v / m) as f32).collect())
}

/// Training-mode batch norm of an `(M, C)` matrix with the batch's own statistics, then an
/// optional ReLU: `y = act(γ · (x − μ) / √(σ² + ε) + β)`. Arguments: x, γ, β.
#[derive(Clone, Debug)]
pub struct BatchNormTrain {
    /// Column means of x.
    pub mean: Vec<f32>,
    /// `1 / √(σ² + ε)` per column.
    pub inv_std: Vec<f32>,
    /// Apply a ReLU after the affine map.
    pub relu: bool,
}

impl CustomOp3 for BatchNormTrain {
    fn name(&self) -> &'static str {
        "flow-batch-norm-train"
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
        let (x, g, b) = (slice(s1, l1)?, slice(s2, l2)?, slice(s3, l3)?);
        let c = self.mean.len();
        if l1.dims().len() != 2 || l1.dims()[1] != c || g.len() != c || b.len() != c {
            bail!(
                "batch norm: shape {:?} does not match {c} channels",
                l1.dims()
            );
        }
        let scale: Vec<f32> = g.iter().zip(&self.inv_std).map(|(g, s)| g * s).collect();
        let shift: Vec<f32> = (0..c).map(|j| b[j] - self.mean[j] * scale[j]).collect();
        let out = affine_rows(x, &scale, &shift, self.relu);
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        gamma: &Tensor,
        _beta: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> CResult<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let c = self.mean.len();
        let shape = x.shape().clone();
        let gamma = gamma.to_vec1::<f32>()?;
        let (dx, dgamma, dbeta) = with_data(x, |x| {
            with_data(res, |y| {
                with_data(grad, |dy| {
                    if gamma.len() != c || x.len() != y.len() || x.len() != dy.len() {
                        bail!("batch norm backward: shapes do not match {c} channels");
                    }
                    Ok(bn_backward(
                        x,
                        y,
                        dy,
                        &gamma,
                        &self.mean,
                        &self.inv_std,
                        self.relu,
                    ))
                })
            })
        })????;
        let dev = x.device();
        Ok((
            Some(Tensor::from_vec(dx, shape, dev)?),
            Some(Tensor::from_vec(dgamma, c, dev)?),
            Some(Tensor::from_vec(dbeta, c, dev)?),
        ))
    }
}

/// The backward pass of training-mode batch norm (+ ReLU) on a row-major `(M, C)` matrix:
/// from x, the output y and its gradient dy, the gradients of x, γ and β. `mean` and
/// `inv_std` are the batch's; slices must agree in length (`C` = `gamma.len()`).
pub fn bn_backward(
    x: &[f32],
    y: &[f32],
    dy: &[f32],
    gamma: &[f32],
    mean: &[f32],
    inv_std: &[f32],
    relu: bool,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let c = gamma.len();
    let m = x.len() / c.max(1);
    let (mean, inv) = (&mean[..c], &inv_std[..c]);
    // dŷ = dy masked by the ReLU (y > 0 where it passes); x̂ = (x − μ)·inv.
    let floor = if relu { 0.0 } else { f32::NEG_INFINITY };
    let sums = block_column_sums(m, c, 2, |r, acc| {
        let [sb, sg] = acc else { unreachable!() };
        let rows = x[r.clone()]
            .chunks_exact(c)
            .zip(y[r.clone()].chunks_exact(c))
            .zip(dy[r].chunks_exact(c));
        let (sb, sg) = (&mut sb[..c], &mut sg[..c]);
        for ((xr, yr), dr) in rows {
            // Slices of length exactly c: no bounds checks, vectorised.
            let (xr, yr, dr) = (&xr[..c], &yr[..c], &dr[..c]);
            for j in 0..c {
                // Loads first, then a select: no branch, so it vectorises.
                let (dv, yv) = (dr[j], yr[j]);
                let d = if yv > floor { dv } else { 0.0 };
                sb[j] += d;
                sg[j] += d * (xr[j] - mean[j]) * inv[j];
            }
        }
    });
    let mf = m.max(1) as f32;
    let k: Vec<f32> = (0..c).map(|j| gamma[j] * inv[j] / mf).collect();
    let db: Vec<f32> = sums[0].iter().map(|&v| v as f32).collect();
    let dg: Vec<f32> = sums[1].iter().map(|&v| v as f32).collect();
    let mut dx = vec![0.0f32; x.len()];
    dx.par_chunks_mut(BLOCK * c)
        .zip(x.par_chunks(BLOCK * c))
        .zip(y.par_chunks(BLOCK * c))
        .zip(dy.par_chunks(BLOCK * c))
        .for_each(|(((out, x), y), dy)| {
            let rows = out
                .chunks_exact_mut(c)
                .zip(x.chunks_exact(c))
                .zip(y.chunks_exact(c))
                .zip(dy.chunks_exact(c));
            let (k, db, dg) = (&k[..c], &db[..c], &dg[..c]);
            for (((o, xr), yr), dr) in rows {
                let (o, xr) = (&mut o[..c], &xr[..c]);
                let (yr, dr) = (&yr[..c], &dr[..c]);
                for j in 0..c {
                    let (dv, yv) = (dr[j], yr[j]);
                    let d = if yv > floor { dv } else { 0.0 };
                    let xh = (xr[j] - mean[j]) * inv[j];
                    o[j] = k[j] * (mf * d - db[j] - xh * dg[j]);
                }
            }
        });
    (dx, dg, db)
}

/// `act(x · scale + shift)` per column of a row-major matrix, in parallel row blocks.
pub fn affine_rows(x: &[f32], scale: &[f32], shift: &[f32], relu: bool) -> Vec<f32> {
    let c = scale.len();
    let mut out = vec![0.0f32; x.len()];
    out.par_chunks_mut(BLOCK * c)
        .zip(x.par_chunks(BLOCK * c))
        .for_each(|(o, xi)| {
            let (scale, shift) = (&scale[..c], &shift[..c]);
            for (orow, xrow) in o.chunks_exact_mut(c).zip(xi.chunks_exact(c)) {
                let (orow, xrow) = (&mut orow[..c], &xrow[..c]);
                for j in 0..c {
                    let v = xrow[j] * scale[j] + shift[j];
                    orow[j] = if relu { v.max(0.0) } else { v };
                }
            }
        });
    out
}

/// Evaluation-mode batch norm (running statistics folded into a scale and shift) with an
/// optional ReLU, on an `(M, C)` matrix; no backward pass.
#[derive(Clone, Debug)]
pub struct AffineRows {
    /// Per-column factor.
    pub scale: Vec<f32>,
    /// Per-column offset.
    pub shift: Vec<f32>,
    /// Apply a ReLU.
    pub relu: bool,
}

impl CustomOp1 for AffineRows {
    fn name(&self) -> &'static str {
        "flow-affine-rows"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> CResult<(CpuStorage, Shape)> {
        let x = slice(s, l)?;
        let c = self.scale.len();
        if l.dims().last() != Some(&c) {
            bail!(
                "affine rows: shape {:?} does not match {c} channels",
                l.dims()
            );
        }
        Ok((
            CpuStorage::F32(affine_rows(x, &self.scale, &self.shift, self.relu)),
            l.shape().clone(),
        ))
    }
}

/// The maximum over the points (dimension 1) of a `(B, N, C)` tensor, giving `(B, C)`; the
/// gradient flows to the first point holding the maximum.
#[derive(Clone, Copy, Debug)]
pub struct MaxOverPoints;

impl CustomOp1 for MaxOverPoints {
    fn name(&self) -> &'static str {
        "flow-max-over-points"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> CResult<(CpuStorage, Shape)> {
        let x = slice(s, l)?;
        let &[b, n, c] = l.dims() else {
            bail!("max over points: expected (B, N, C), got {:?}", l.dims());
        };
        let mut out = vec![f32::NEG_INFINITY; b * c];
        out.par_chunks_mut(c).enumerate().for_each(|(bi, o)| {
            for row in x[bi * n * c..(bi + 1) * n * c].chunks_exact(c) {
                for (m, &v) in o.iter_mut().zip(row) {
                    if v > *m {
                        *m = v;
                    }
                }
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((b, c))))
    }

    fn bwd(&self, arg: &Tensor, res: &Tensor, grad: &Tensor) -> CResult<Option<Tensor>> {
        let &[b, n, c] = arg.dims() else {
            bail!("max over points: expected (B, N, C), got {:?}", arg.dims());
        };
        let dx = with_data(arg, |x| {
            with_data(res, |m| {
                with_data(grad, |g| {
                    let mut dx = vec![0.0f32; b * n * c];
                    dx.par_chunks_mut(n * c).enumerate().for_each(|(bi, d)| {
                        let xs = &x[bi * n * c..(bi + 1) * n * c];
                        let mut done = vec![false; c];
                        for (p, row) in xs.chunks_exact(c).enumerate() {
                            for j in 0..c {
                                if !done[j] && row[j] == m[bi * c + j] {
                                    d[p * c + j] = g[bi * c + j];
                                    done[j] = true;
                                }
                            }
                        }
                    });
                    dx
                })
            })
        })???;
        Ok(Some(Tensor::from_vec(dx, (b, n, c), arg.device())?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    /// The fused ops agree with candle's own ops, forward and backward.
    #[test]
    fn fused_ops_match_candle() -> CResult<()> {
        let dev = Device::Cpu;
        let mut r = flow_core::seed::rng(4);
        let (m, c) = (600, 5);
        let data: Vec<f32> = (0..m * c)
            .map(|_| rand::Rng::random_range(&mut r, -2.0..2.0))
            .collect();
        let x = Var::from_vec(data.clone(), (m, c), &dev)?;
        let g = Var::from_vec(vec![0.5f32, 1.0, 1.5, -1.0, 2.0], c, &dev)?;
        let b = Var::from_vec(vec![0.1f32, -0.2, 0.0, 0.3, 0.05], c, &dev)?;
        let w = Tensor::from_vec(
            (0..m * c).map(|i| (i % 7) as f32 - 3.0).collect::<Vec<_>>(),
            (m, c),
            &dev,
        )?;
        let eps = 1e-3;
        // Reference with candle ops.
        let mean = x.mean_keepdim(0)?;
        let xc = x.broadcast_sub(&mean)?;
        let var = xc.sqr()?.mean_keepdim(0)?;
        let yref = xc
            .broadcast_div(&(var + eps)?.sqrt()?)?
            .broadcast_mul(&g.unsqueeze(0)?)?
            .broadcast_add(&b.unsqueeze(0)?)?
            .relu()?;
        let gr = (yref.clone() * &w)?.sum_all()?.backward()?;
        // Fused.
        let (mu, v) = with_data(&x, |d| column_stats(d, c))?;
        let op = BatchNormTrain {
            mean: mu,
            inv_std: v.iter().map(|v| 1.0 / (v + eps as f32).sqrt()).collect(),
            relu: true,
        };
        let y = x.apply_op3(&g, &b, op)?;
        let gf = (y.clone() * &w)?.sum_all()?.backward()?;
        let close = |a: &Tensor, b: &Tensor| -> CResult<f32> {
            (a - b)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()
        };
        assert!(close(&y, &yref)? < 1e-4);
        for t in [x.as_tensor(), g.as_tensor(), b.as_tensor()] {
            let (Some(a), Some(r)) = (gf.get(t), gr.get(t)) else {
                panic!("missing gradient");
            };
            assert!(close(a, r)? < 1e-3, "{}", close(a, r)?);
        }
        // Max over points.
        let t = Var::from_vec(data, (4, 150, c), &dev)?;
        let mx = t.apply_op1(MaxOverPoints)?;
        assert!(close(&mx, &t.max(1)?)? == 0.0);
        let w2 = Tensor::from_vec(
            (0..4 * c).map(|i| i as f32).collect::<Vec<_>>(),
            (4, c),
            &dev,
        )?;
        let g1 = (mx * &w2)?.sum_all()?.backward()?;
        let g2 = (t.max(1)? * &w2)?.sum_all()?.backward()?;
        let (Some(a), Some(r)) = (g1.get(t.as_tensor()), g2.get(t.as_tensor())) else {
            panic!("missing gradient");
        };
        assert!(close(a, r)? == 0.0);
        Ok(())
    }
}
