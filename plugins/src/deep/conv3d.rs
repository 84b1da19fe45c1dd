//! 3-D convolution for VoxNet (candle has none), two ways, and its 3-D max pooling
//! ([`max_pool3d`]). Convolution, both `(B, C, D, H, W)` in,
//! `(C_out, C_in, k, k, k)` kernels, no padding:
//!
//! - [`conv3d_slices`]: candle's conv2d over depth slices: for each kernel depth `z`, the
//!   input depths `z, z + s, …` are stacked into the batch and convolved with that kernel
//!   slice; the `k` results are summed.
//! - [`conv3d_im2col`]: an im2col custom op (patches as rows; col2im in the backward pass)
//!   followed by one matmul.
//!
//! Measured with `RAYON_NUM_THREADS=2 cargo test --release -p flow-plugins --lib
//! deep::conv3d -- --ignored --nocapture` (2 shared cores, load ≈ 6), forward + backward on
//! a batch of 32, median of 4:
//!
//! | layer | conv2d over depth slices | im2col + matmul |
//! | --- | --- | --- |
//! | conv1: 1 → 32, 5³, stride 2, 32³ in | 798 ms | 300 ms |
//! | conv2: 32 → 32, 3³, 14³ in | 1 520 ms | 1 034 ms |
//!
//! im2col is faster for both, so VoxNet uses it ([`conv3d`]); the slice version stays as the
//! reference the tests check it against.

use candle_core::{CpuStorage, CustomOp1, Layout, Shape, Tensor, bail};
use rayon::prelude::*;

use super::ops::with_data;

type CResult<T> = candle_core::Result<T>;

/// The 3-D convolution VoxNet uses: im2col + matmul, the faster of the two measured (see
/// the module doc).
pub fn conv3d(x: &Tensor, w: &Tensor, stride: usize) -> CResult<Tensor> {
    conv3d_im2col(x, w, stride)
}

fn out_size(n: usize, k: usize, s: usize) -> CResult<usize> {
    if n < k || s == 0 {
        bail!("conv3d: input {n} smaller than kernel {k} (or stride 0)");
    }
    Ok((n - k) / s + 1)
}

/// 3-D convolution as conv2d over depth slices.
pub fn conv3d_slices(x: &Tensor, w: &Tensor, stride: usize) -> CResult<Tensor> {
    let (b, c, d, h, wd) = x.dims5()?;
    let (co, ci, k, _, _) = w.dims5()?;
    if ci != c {
        bail!("conv3d: {c} input channels, kernel expects {ci}");
    }
    let od = out_size(d, k, stride)?;
    let mut sum: Option<Tensor> = None;
    for z in 0..k {
        let depths: Vec<u32> = (0..od).map(|o| (o * stride + z) as u32).collect();
        let idx = Tensor::from_vec(depths, od, x.device())?;
        // (B, C, od, H, W) -> (B, od, C, H, W) -> (B·od, C, H, W)
        let slab = x
            .index_select(&idx, 2)?
            .permute((0, 2, 1, 3, 4))?
            .contiguous()?
            .reshape((b * od, c, h, wd))?;
        let kz = w.narrow(2, z, 1)?.squeeze(2)?.contiguous()?;
        let y = slab.conv2d(&kz, 0, stride, 1, 1)?;
        sum = Some(match sum {
            None => y,
            Some(s) => (s + y)?,
        });
    }
    let Some(y) = sum else {
        bail!("conv3d: empty kernel");
    };
    let (_, _, oh, ow) = y.dims4()?;
    y.reshape((b, od, co, oh, ow))?
        .permute((0, 2, 1, 3, 4))?
        .contiguous()
}

/// Patches of a `(B, C, D, H, W)` tensor as rows `(B·Do·Ho·Wo, C·k³)`, columns ordered
/// `(c, z, y, x)` like a `(C_out, C, k, k, k)` kernel flattened.
#[derive(Clone, Copy, Debug)]
pub struct Im2Col3d {
    /// Kernel edge.
    pub k: usize,
    /// Stride.
    pub stride: usize,
}

impl Im2Col3d {
    fn dims(&self, dims: &[usize]) -> CResult<[usize; 8]> {
        let &[b, c, d, h, w] = dims else {
            bail!("im2col: expected (B, C, D, H, W), got {dims:?}");
        };
        let (od, oh, ow) = (
            out_size(d, self.k, self.stride)?,
            out_size(h, self.k, self.stride)?,
            out_size(w, self.k, self.stride)?,
        );
        Ok([b, c, d, h, w, od, oh, ow])
    }
}

impl CustomOp1 for Im2Col3d {
    fn name(&self) -> &'static str {
        "flow-im2col3d"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> CResult<(CpuStorage, Shape)> {
        let data = s.as_slice::<f32>()?;
        let Some((a, e)) = l.contiguous_offsets() else {
            bail!("im2col: contiguous input only");
        };
        let x = &data[a..e];
        let [b, c, d, h, w, od, oh, ow] = self.dims(l.dims())?;
        let (k, s) = (self.k, self.stride);
        let cols = c * k * k * k;
        let rows_per_b = od * oh * ow;
        let mut out = vec![0.0f32; b * rows_per_b * cols];
        out.par_chunks_mut(cols).enumerate().for_each(|(r, row)| {
            let bi = r / rows_per_b;
            let p = r % rows_per_b;
            let (z0, y0, x0) = ((p / (oh * ow)) * s, ((p / ow) % oh) * s, (p % ow) * s);
            let mut j = 0;
            for ci in 0..c {
                let base = (bi * c + ci) * d * h * w;
                for dz in 0..k {
                    for dy in 0..k {
                        let o = base + ((z0 + dz) * h + y0 + dy) * w + x0;
                        row[j..j + k].copy_from_slice(&x[o..o + k]);
                        j += k;
                    }
                }
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((b * rows_per_b, cols))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> CResult<Option<Tensor>> {
        let [b, c, d, h, w, od, oh, ow] = self.dims(arg.dims())?;
        let (k, s) = (self.k, self.stride);
        let cols = c * k * k * k;
        let rows_per_b = od * oh * ow;
        let dx = with_data(grad, |g| {
            let mut dx = vec![0.0f32; b * c * d * h * w];
            // One (batch, channel) volume per task: its patches add into it in row order.
            dx.par_chunks_mut(d * h * w)
                .enumerate()
                .for_each(|(bc, vol)| {
                    let (bi, ci) = (bc / c, bc % c);
                    for p in 0..rows_per_b {
                        let (z0, y0, x0) = ((p / (oh * ow)) * s, ((p / ow) % oh) * s, (p % ow) * s);
                        let row = &g[(bi * rows_per_b + p) * cols + ci * k * k * k..];
                        let mut j = 0;
                        for dz in 0..k {
                            for dy in 0..k {
                                let o = ((z0 + dz) * h + y0 + dy) * w + x0;
                                for dxx in 0..k {
                                    vol[o + dxx] += row[j];
                                    j += 1;
                                }
                            }
                        }
                    }
                });
            dx
        })?;
        Ok(Some(Tensor::from_vec(dx, arg.shape(), arg.device())?))
    }
}

/// 3-D convolution as im2col + matmul.
pub fn conv3d_im2col(x: &Tensor, w: &Tensor, stride: usize) -> CResult<Tensor> {
    let (b, c, _, _, _) = x.dims5()?;
    let (co, ci, k, _, _) = w.dims5()?;
    if ci != c {
        bail!("conv3d: {c} input channels, kernel expects {ci}");
    }
    let op = Im2Col3d { k, stride };
    let [_, _, _, _, _, od, oh, ow] = op.dims(x.dims())?;
    let cols = x.contiguous()?.apply_op1(op)?;
    let wm = w.reshape((co, c * k * k * k))?.t()?;
    cols.matmul(&wm)?
        .reshape((b, od * oh * ow, co))?
        .transpose(1, 2)?
        .contiguous()?
        .reshape((b, co, od, oh, ow))
}

/// Max pooling of a `(B, C, D, H, W)` tensor over non-overlapping `k³` windows, giving
/// `(B, C, D/k, H/k, W/k)` (trailing planes that fill no window are left out). The gradient
/// flows to the first voxel (in z, y, x order) holding its window's maximum, once per
/// window, as [`super::ops::MaxOverPoints`] does for PointNet. (candle's `max` passes it to
/// every voxel equal to the maximum: in a VoxNet grid, mostly empty space, nearly every
/// window is a tie, and that gradient is not the loss's.)
#[derive(Clone, Copy, Debug)]
pub struct MaxPool3d {
    /// Window edge and stride.
    pub k: usize,
}

impl MaxPool3d {
    /// Input and output `(D, H, W)` and the number of `(batch, channel)` volumes.
    fn dims(&self, dims: &[usize]) -> CResult<([usize; 3], [usize; 3], usize)> {
        let &[b, c, d, h, w] = dims else {
            bail!("max pool: expected (B, C, D, H, W), got {dims:?}");
        };
        let k = self.k;
        if k == 0 || d < k || h < k || w < k {
            bail!("max pool: window {k} does not fit {dims:?}");
        }
        Ok(([d, h, w], [d / k, h / k, w / k], b * c))
    }

    /// For every window of one volume, the index in the volume of its first maximum.
    fn argmax(&self, vol: &[f32], [_, h, w]: [usize; 3], [od, oh, ow]: [usize; 3]) -> Vec<usize> {
        let k = self.k;
        let mut out = Vec::with_capacity(od * oh * ow);
        for z in 0..od {
            for y in 0..oh {
                for x in 0..ow {
                    let mut best = (z * k * h + y * k) * w + x * k;
                    for dz in 0..k {
                        for dy in 0..k {
                            let row = ((z * k + dz) * h + y * k + dy) * w + x * k;
                            for i in row..row + k {
                                if vol[i] > vol[best] {
                                    best = i;
                                }
                            }
                        }
                    }
                    out.push(best);
                }
            }
        }
        out
    }
}

impl CustomOp1 for MaxPool3d {
    fn name(&self) -> &'static str {
        "flow-max-pool3d"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> CResult<(CpuStorage, Shape)> {
        let data = s.as_slice::<f32>()?;
        let Some((a, e)) = l.contiguous_offsets() else {
            bail!("max pool: contiguous input only");
        };
        let x = &data[a..e];
        let (din, dout, volumes) = self.dims(l.dims())?;
        let (n_in, n_out) = (
            din.iter().product::<usize>(),
            dout.iter().product::<usize>(),
        );
        let mut out = vec![0.0f32; volumes * n_out];
        out.par_chunks_mut(n_out).enumerate().for_each(|(v, o)| {
            let vol = &x[v * n_in..(v + 1) * n_in];
            for (oi, i) in o.iter_mut().zip(self.argmax(vol, din, dout)) {
                *oi = vol[i];
            }
        });
        let mut shape = l.dims()[..2].to_vec();
        shape.extend(dout);
        Ok((CpuStorage::F32(out), Shape::from(shape)))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> CResult<Option<Tensor>> {
        let (din, dout, volumes) = self.dims(arg.dims())?;
        let (n_in, n_out) = (
            din.iter().product::<usize>(),
            dout.iter().product::<usize>(),
        );
        let dx = with_data(arg, |x| {
            with_data(grad, |g| {
                let mut dx = vec![0.0f32; volumes * n_in];
                dx.par_chunks_mut(n_in).enumerate().for_each(|(v, d)| {
                    let vol = &x[v * n_in..(v + 1) * n_in];
                    let gv = &g[v * n_out..(v + 1) * n_out];
                    for (&gi, i) in gv.iter().zip(self.argmax(vol, din, dout)) {
                        d[i] = gi;
                    }
                });
                dx
            })
        })??;
        Ok(Some(Tensor::from_vec(dx, arg.shape(), arg.device())?))
    }
}

/// `k³` max pooling of `(B, C, D, H, W)` with the gradient of [`MaxPool3d`].
pub fn max_pool3d(x: &Tensor, k: usize) -> CResult<Tensor> {
    x.contiguous()?.apply_op1(MaxPool3d { k })
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};
    use rand::Rng;

    fn rand_vec(n: usize, seed: u64) -> Vec<f32> {
        let mut r = flow_core::seed::rng(seed);
        (0..n).map(|_| r.random_range(-1.0..1.0)).collect()
    }

    #[test]
    fn both_ways_agree_forward_and_backward() -> CResult<()> {
        let dev = Device::Cpu;
        let x = Var::from_vec(rand_vec(2 * 2 * 7 * 7 * 7, 1), (2, 2, 7, 7, 7), &dev)?;
        let w = Var::from_vec(rand_vec(3 * 2 * 3 * 3 * 3, 2), (3, 2, 3, 3, 3), &dev)?;
        for stride in [1, 2] {
            let a = conv3d_slices(&x, &w, stride)?;
            let b = conv3d_im2col(&x, &w, stride)?;
            assert_eq!(a.dims(), b.dims());
            let o = if stride == 1 { 5 } else { 3 };
            assert_eq!(a.dims(), &[2, 3, o, o, o]);
            let diff = (&a - &b)?
                .abs()?
                .flatten_all()?
                .max(0)?
                .to_scalar::<f32>()?;
            assert!(diff < 1e-4, "{diff}");
            let wt = Tensor::from_vec(rand_vec(a.elem_count(), 3), a.shape(), &dev)?;
            let ga = (a * &wt)?.sum_all()?.backward()?;
            let gb = (b * &wt)?.sum_all()?.backward()?;
            for t in [x.as_tensor(), w.as_tensor()] {
                let (Some(p), Some(q)) = (ga.get(t), gb.get(t)) else {
                    panic!("missing gradient");
                };
                let diff = (p - q)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
                assert!(diff < 1e-3, "{diff}");
            }
        }
        // A direct sum for one output value.
        let y = conv3d_im2col(&x, &w, 1)?;
        let xv = x.flatten_all()?.to_vec1::<f32>()?;
        let wv = w.flatten_all()?.to_vec1::<f32>()?;
        let mut s = 0.0f32;
        for ci in 0..2 {
            for z in 0..3 {
                for yy in 0..3 {
                    for xx in 0..3 {
                        let xi = ((ci * 7 + 1 + z) * 7 + 2 + yy) * 7 + xx;
                        s += xv[xi] * wv[((ci * 3 + z) * 3 + yy) * 3 + xx + 108];
                    }
                }
            }
        }
        let got = y
            .get(0)?
            .get(2)?
            .get(1)?
            .get(2)?
            .get(0)?
            .to_scalar::<f32>()?;
        assert!((got - s).abs() < 1e-4, "{got} {s}");
        Ok(())
    }

    /// The backward pass of [`conv3d`] against central finite differences of
    /// `L = Σ conv3d(x, w) ⊙ r` on a tiny input, for every input and kernel value, at both
    /// strides. `L` is linear in each argument, so the differences are exact up to rounding.
    #[test]
    fn backward_matches_finite_differences() -> CResult<()> {
        let dev = Device::Cpu;
        let (xd, wd) = ((2, 2, 6, 5, 6), (3, 2, 3, 3, 3));
        let xv = rand_vec(2 * 2 * 6 * 5 * 6, 11);
        let wv = rand_vec(3 * 2 * 27, 12);
        for stride in [1, 2] {
            let out = conv3d(
                &Tensor::from_slice(&xv, xd, &dev)?,
                &Tensor::from_slice(&wv, wd, &dev)?,
                stride,
            )?;
            let r = Tensor::from_vec(rand_vec(out.elem_count(), 13), out.shape(), &dev)?;
            let loss = |xv: &[f32], wv: &[f32]| -> CResult<f64> {
                let x = Tensor::from_slice(xv, xd, &dev)?;
                let w = Tensor::from_slice(wv, wd, &dev)?;
                let y = conv3d(&x, &w, stride)?.to_dtype(candle_core::DType::F64)?;
                (y * r.to_dtype(candle_core::DType::F64)?)?
                    .sum_all()?
                    .to_scalar::<f64>()
            };
            let x = Var::from_slice(&xv, xd, &dev)?;
            let w = Var::from_slice(&wv, wd, &dev)?;
            let grads = (conv3d(&x, &w, stride)? * &r)?.sum_all()?.backward()?;
            let eps = 0.25f32;
            for (which, var) in [(0, &x), (1, &w)] {
                let Some(g) = grads.get(var.as_tensor()) else {
                    panic!("no gradient for argument {which}");
                };
                let g = g.flatten_all()?.to_vec1::<f32>()?;
                let base = if which == 0 { &xv } else { &wv };
                for (i, &gi) in g.iter().enumerate() {
                    let (mut up, mut down) = (base.clone(), base.clone());
                    up[i] += eps;
                    down[i] -= eps;
                    let (lu, ld) = if which == 0 {
                        (loss(&up, &wv)?, loss(&down, &wv)?)
                    } else {
                        (loss(&xv, &up)?, loss(&xv, &down)?)
                    };
                    let fd = (lu - ld) / (2.0 * f64::from(eps));
                    assert!(
                        (fd - f64::from(gi)).abs() < 1e-3 * (1.0 + fd.abs()),
                        "stride {stride}, argument {which}, value {i}: backward {gi}, finite differences {fd}"
                    );
                }
            }
        }
        Ok(())
    }

    /// [`max_pool3d`] agrees with candle's max over reshaped windows in the forward pass;
    /// its gradient is that of the finite differences, also on a window of equal values,
    /// where candle's `max` passes the gradient to all eight voxels.
    #[test]
    fn max_pool_passes_the_gradient_once_per_window() -> CResult<()> {
        let dev = Device::Cpu;
        let x = Var::from_vec(rand_vec(2 * 3 * 4 * 4 * 5, 21), (2, 3, 4, 4, 5), &dev)?;
        let y = max_pool3d(&x, 2)?;
        assert_eq!(y.dims(), &[2, 3, 2, 2, 2]);
        let reference = x
            .narrow(4, 0, 4)?
            .reshape(vec![2, 3, 2, 2, 2, 2, 2, 2])?
            .max(7)?
            .max(5)?
            .max(3)?;
        let diff = (&y - &reference)?
            .abs()?
            .flatten_all()?
            .max(0)?
            .to_scalar::<f32>()?;
        assert_eq!(diff, 0.0);
        let r = Tensor::from_vec(rand_vec(y.elem_count(), 22), y.shape(), &dev)?;
        let ours = (&y * &r)?.sum_all()?.backward()?;
        let theirs = (&reference * &r)?.sum_all()?.backward()?;
        let (Some(a), Some(b)) = (ours.get(x.as_tensor()), theirs.get(x.as_tensor())) else {
            panic!("missing gradient");
        };
        // Without ties both route every window's gradient to its one maximum.
        assert_eq!(
            a.flatten_all()?.to_vec1::<f32>()?,
            b.flatten_all()?.to_vec1::<f32>()?
        );
        // A constant volume: moving it by h moves every maximum by h, so dL/dx sums to the
        // sum of r over the windows, once each.
        let flat = Var::from_vec(vec![-0.5f32; 2 * 3 * 4 * 4 * 4], (2, 3, 4, 4, 4), &dev)?;
        let g = (max_pool3d(&flat, 2)? * &r)?.sum_all()?.backward()?;
        let Some(g) = g.get(flat.as_tensor()) else {
            panic!("missing gradient");
        };
        let total = g.sum_all()?.to_scalar::<f32>()?;
        let want = r.sum_all()?.to_scalar::<f32>()?;
        assert!((total - want).abs() < 1e-4, "{total} vs {want}");
        assert_eq!(
            g.ne(0.0f32)?
                .to_dtype(candle_core::DType::F32)?
                .sum_all()?
                .to_scalar::<f32>()?,
            48.0
        );
        Ok(())
    }

    /// Times both ways on VoxNet's two layers (release: see the module doc).
    #[test]
    #[ignore]
    fn time_both_ways() -> CResult<()> {
        let dev = Device::Cpu;
        let cases = [("conv1", 1, 32, 5, 2, 32usize), ("conv2", 32, 32, 3, 1, 14)];
        for (name, ci, co, k, s, n) in cases {
            let x = Var::from_vec(rand_vec(32 * ci * n * n * n, 1), (32, ci, n, n, n), &dev)?;
            let w = Var::from_vec(rand_vec(co * ci * k * k * k, 2), (co, ci, k, k, k), &dev)?;
            for (way, f) in [
                (
                    "slices",
                    conv3d_slices as fn(&Tensor, &Tensor, usize) -> CResult<Tensor>,
                ),
                ("im2col", conv3d_im2col),
            ] {
                let mut ms = Vec::new();
                for _ in 0..4 {
                    let t = std::time::Instant::now();
                    let y = f(&x, &w, s)?;
                    let _g = y.sum_all()?.backward()?;
                    ms.push(t.elapsed().as_secs_f64() * 1e3);
                }
                ms.sort_by(f64::total_cmp);
                println!("{name} {way}: median {:.1} ms (fwd+bwd, batch 32)", ms[2]);
            }
        }
        Ok(())
    }
}
