//! A fused dense layer, `y = act(x·W + b)` (none, ReLU or leaky ReLU), as one
//! candle op.
//!
//! The network's MLPs run on tens of thousands of rows (query voxels, grouped
//! set-abstraction members); as separate candle ops, the bias broadcast, the
//! ReLU and their backward passes are single-threaded full passes over the
//! activations that cost more than the matrix product (candle-notes §2, §5).
//! Here the product (the gemm crate, split over row blocks), bias and ReLU are
//! one pass, and the backward is three gemms on the masked gradient:
//! `dX = G'·Wᵀ`, `dW = Xᵀ·G'` (row blocks summed in a fixed order, so results
//! do not depend on thread timing), `db = Σ G'`, with `G' = G ⊙ act'(y)`.

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor, WithDType};
use rayon::prelude::*;

use super::kernels::{
    Activation, MatRef, Real, bias_activation, contiguous, matmul, scale_by_activation_slope,
    split_ranges, to_vec, with_real,
};

/// Rows per parallel block.
const BLOCK_ROWS: usize = 1024;

/// The fused op: `x (n, k)`, `w (k, m)`, `b (m)` → `(n, m)`.
#[derive(Clone, Copy)]
pub struct Linear {
    pub activation: Activation,
}

fn forward<T: Real>(
    x: &[T],
    w: &[T],
    b: &[T],
    n: usize,
    k: usize,
    m: usize,
    act: Activation,
) -> Vec<T> {
    let zero = T::from_f64(0.0);
    let mut out = vec![zero; n * m];
    out.par_chunks_mut(BLOCK_ROWS * m)
        .enumerate()
        .for_each(|(blk, dst)| {
            let rows = dst.len() / m;
            let xs = &x[blk * BLOCK_ROWS * k..(blk * BLOCK_ROWS + rows) * k];
            matmul(
                dst,
                false,
                MatRef::rows(xs, k),
                MatRef::rows(w, m),
                rows,
                m,
                k,
            );
            bias_activation(dst, b, act);
        });
    out
}

/// Gradients `(dX, dW, db)`.
#[allow(clippy::too_many_arguments)]
fn backward<T: Real>(
    x: &[T],
    w: &[T],
    y: &[T],
    g: &[T],
    n: usize,
    k: usize,
    m: usize,
    act: Activation,
) -> (Vec<T>, Vec<T>, Vec<T>) {
    let zero = T::from_f64(0.0);
    let mut masked = g.to_vec();
    scale_by_activation_slope(&mut masked, y, act);
    let mut dx = vec![zero; n * k];
    dx.par_chunks_mut(BLOCK_ROWS * k)
        .enumerate()
        .for_each(|(blk, dst)| {
            let rows = dst.len() / k;
            let gs = &masked[blk * BLOCK_ROWS * m..(blk * BLOCK_ROWS + rows) * m];
            matmul(
                dst,
                false,
                MatRef::rows(gs, m),
                MatRef::transposed(w, m),
                rows,
                k,
                m,
            );
        });
    let parts: Vec<(Vec<T>, Vec<T>)> = split_ranges(n, rayon::current_num_threads())
        .into_par_iter()
        .map(|r| {
            let mut dw = vec![zero; k * m];
            let xs = &x[r.start * k..r.end * k];
            let gs = &masked[r.start * m..r.end * m];
            matmul(
                &mut dw,
                false,
                MatRef::transposed(xs, k),
                MatRef::rows(gs, m),
                k,
                m,
                r.len(),
            );
            let mut db = vec![zero; m];
            for row in gs.chunks(m) {
                for (a, &v) in db.iter_mut().zip(row) {
                    *a += v;
                }
            }
            (dw, db)
        })
        .collect();
    let (mut dw, mut db) = (vec![zero; k * m], vec![zero; m]);
    for (pw, pb) in parts {
        dw.iter_mut().zip(&pw).for_each(|(a, &v)| *a += v);
        db.iter_mut().zip(&pb).for_each(|(a, &v)| *a += v);
    }
    (dx, dw, db)
}

impl CustomOp3 for Linear {
    fn name(&self) -> &'static str {
        "linear"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (n, k) = l1.shape().dims2()?;
        let (kw, m) = l2.shape().dims2()?;
        let mb = l3.shape().dims1()?;
        if k != kw || m != mb || s1.dtype() != s2.dtype() || s1.dtype() != s3.dtype() {
            candle_core::bail!("linear: x {n}×{k}, w {kw}×{m}, b {mb}");
        }
        with_real!(s1.dtype(), T, {
            let (x, w, b) = (
                contiguous::<T>(s1, l1)?,
                contiguous::<T>(s2, l2)?,
                contiguous::<T>(s3, l3)?,
            );
            let out = forward(x, w, b, n, k, m, self.activation);
            Ok((T::to_cpu_storage_owned(out), Shape::from((n, m))))
        })
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (n, k) = x.dims2()?;
        let m = w.dim(1)?;
        with_real!(x.dtype(), T, {
            let (dx, dw, db) = backward(
                &to_vec::<T>(x)?,
                &to_vec::<T>(w)?,
                &to_vec::<T>(res)?,
                &to_vec::<T>(grad)?,
                n,
                k,
                m,
                self.activation,
            );
            Ok((
                Some(Tensor::from_vec(dx, (n, k), x.device())?),
                Some(Tensor::from_vec(dw, (k, m), w.device())?),
                Some(Tensor::from_vec(db, m, b.device())?),
            ))
        })
    }
}

/// `activation(x·w + b)` as one op.
pub fn linear(x: &Tensor, w: &Tensor, b: &Tensor, activation: Activation) -> Result<Tensor> {
    x.contiguous()?
        .apply_op3(&w.contiguous()?, &b.contiguous()?, Linear { activation })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::kernels::LEAKY_SLOPE;
    use crate::model::testing::{
        assert_same_values_and_gradients, check_finite_differences, random_tensor, random_var,
    };
    use rand::SeedableRng;

    #[test]
    fn linear_matches_composed_ops_values_and_gradients() -> Result<()> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(31);
        // More rows than one block, so the blocked paths are exercised.
        let (n, k, m) = (BLOCK_ROWS + 37, 5, 4);
        let (x, w, b) = (
            random_var(&mut rng, &[n, k])?,
            random_var(&mut rng, &[k, m])?,
            random_var(&mut rng, &[m])?,
        );
        for act in [
            Activation::Identity,
            Activation::Relu,
            Activation::LeakyRelu,
        ] {
            let fused = linear(x.as_tensor(), w.as_tensor(), b.as_tensor(), act)?;
            let pre = x
                .as_tensor()
                .matmul(w.as_tensor())?
                .broadcast_add(b.as_tensor())?;
            let composed = match act {
                Activation::Identity => pre,
                Activation::Relu => pre.relu()?,
                Activation::LeakyRelu => candle_nn::ops::leaky_relu(&pre, LEAKY_SLOPE)?,
            };
            assert_same_values_and_gradients(&fused, &composed, &[&x, &w, &b])?;
        }
        Ok(())
    }

    #[test]
    fn linear_gradient_matches_finite_differences() -> Result<()> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(53);
        let x = random_var(&mut rng, &[6, 3])?;
        let w = random_var(&mut rng, &[3, 4])?;
        let b = random_var(&mut rng, &[4])?;
        let g = random_tensor(&mut rng, &[6, 4])?;
        for act in [Activation::Relu, Activation::LeakyRelu] {
            check_finite_differences(&[&x, &w, &b], 1e-6, |a| {
                (linear(&a[0], &a[1], &a[2], act)? * &g)?.sum_all()
            })?;
        }
        Ok(())
    }
}
