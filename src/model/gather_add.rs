//! `y = relu?(x + t[idx])`: add a gathered row of a small table to every
//! row, as one candle op.
//!
//! The occupancy decoder's first layer adds, to each query voxel's
//! pre-activation, the projection of its nearest grasp point's embedding
//! (computed once per grasp point, a few hundred rows). As candle ops that
//! was an `index_select` copy, an add and a ReLU: three single-threaded full
//! passes over the query rows. Here it is one.
//!
//! Backward, with `G' = G ⊙ [y > 0]` under ReLU: `dx = G'`, and `dt[s]` is
//! the sum of the `G'` rows whose index is `s`, added in row order (serial,
//! so the sums do not depend on the thread count).

use std::sync::Arc;

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp2, Layout, Result, Shape, Tensor, WithDType};
use rayon::prelude::*;

use super::kernels::{Activation, Real, activation_grad, contiguous, same_dtype, with_real};

/// Rows per parallel task.
const ROWS_PER_TASK: usize = 1024;

/// The op: `x (n, C)`, `t (s, C)` → `(n, C)`, row `i` adding `t[idx[i]]`.
#[derive(Clone)]
pub struct GatherAdd {
    pub idx: Arc<Vec<u32>>,
    pub relu: bool,
}

fn forward<T: Real>(x: &[T], t: &[T], idx: &[u32], c: usize, relu: bool) -> Vec<T> {
    let zero = T::from_f64(0.0);
    let mut out = vec![zero; x.len()];
    out.par_chunks_mut(ROWS_PER_TASK * c)
        .zip(x.par_chunks(ROWS_PER_TASK * c))
        .enumerate()
        .for_each(|(task, (dst, src))| {
            for (r, (d, s)) in dst.chunks_exact_mut(c).zip(src.chunks_exact(c)).enumerate() {
                let row = idx[task * ROWS_PER_TASK + r] as usize;
                let add = &t[row * c..(row + 1) * c];
                // Separate loops per mode, so each one vectorises.
                if relu {
                    for ((o, &a), &b) in d.iter_mut().zip(s).zip(add) {
                        let v = a + b;
                        *o = if v > zero { v } else { zero };
                    }
                } else {
                    for ((o, &a), &b) in d.iter_mut().zip(s).zip(add) {
                        *o = a + b;
                    }
                }
            }
        });
    out
}

impl GatherAdd {
    fn check(&self, x: &Shape, t: &Shape) -> Result<(usize, usize, usize)> {
        let (n, c) = x.dims2()?;
        let (s, ct) = t.dims2()?;
        if c != ct || n != self.idx.len() {
            candle_core::bail!(
                "gather-add: x {x:?}, table {t:?}, {} indices",
                self.idx.len()
            );
        }
        if let Some(&bad) = self.idx.iter().find(|&&i| i as usize >= s) {
            candle_core::bail!("gather-add: index {bad} out of {s} table rows");
        }
        Ok((n, s, c))
    }
}

impl CustomOp2 for GatherAdd {
    fn name(&self) -> &'static str {
        "gather-add"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (n, _, c) = self.check(l1.shape(), l2.shape())?;
        same_dtype(s1.dtype(), s2.dtype(), "gather-add")?;
        with_real!(s1.dtype(), T, {
            let out = forward(
                contiguous::<T>(s1, l1)?,
                contiguous::<T>(s2, l2)?,
                &self.idx,
                c,
                self.relu,
            );
            Ok((T::to_cpu_storage_owned(out), Shape::from((n, c))))
        })
    }

    fn bwd(
        &self,
        x: &Tensor,
        t: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (_, s, c) = self.check(x.shape(), t.shape())?;
        with_real!(x.dtype(), T, {
            let zero = T::from_f64(0.0);
            let g = activation_grad::<T>(grad, res, Activation::relu_if(self.relu))?;
            let mut dt = vec![zero; s * c];
            for (row, &i) in g.chunks_exact(c).zip(self.idx.iter()) {
                let i = i as usize;
                for (a, &v) in dt[i * c..(i + 1) * c].iter_mut().zip(row) {
                    *a += v;
                }
            }
            Ok((
                Some(Tensor::from_vec(g, x.shape(), x.device())?),
                Some(Tensor::from_vec(dt, t.shape(), t.device())?),
            ))
        })
    }
}

/// `relu?(x + t[idx])` for `x (n, C)`, `t (s, C)`, `idx` of length n.
pub fn gather_add(x: &Tensor, t: &Tensor, idx: &Arc<Vec<u32>>, relu: bool) -> Result<Tensor> {
    let op = GatherAdd {
        idx: idx.clone(),
        relu,
    };
    x.contiguous()?.apply_op2(&t.contiguous()?, op)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::testing::{
        assert_same_values_and_gradients, check_finite_differences, random_tensor, random_var,
    };
    use candle_core::Device;
    use rand::{Rng, SeedableRng};

    #[test]
    fn gather_add_matches_composed_ops_values_and_gradients() -> Result<()> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(51);
        // More rows than one task, repeated and unused table rows.
        let (n, s, c) = (ROWS_PER_TASK + 77, 9, 5);
        let x = random_var(&mut rng, &[n, c])?;
        let t = random_var(&mut rng, &[s, c])?;
        let idx: Arc<Vec<u32>> =
            Arc::new((0..n).map(|_| rng.random_range(0..s as u32 - 1)).collect());
        let idx_t = Tensor::from_slice(&idx, n, &Device::Cpu)?;
        for relu in [false, true] {
            let ours = gather_add(x.as_tensor(), t.as_tensor(), &idx, relu)?;
            let mut theirs = (x.as_tensor() + t.as_tensor().index_select(&idx_t, 0)?)?;
            if relu {
                theirs = theirs.relu()?;
            }
            assert_same_values_and_gradients(&ours, &theirs, &[&x, &t])?;
        }
        Ok(())
    }

    #[test]
    fn gather_add_gradient_matches_finite_differences() -> Result<()> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(52);
        let (n, s, c) = (7, 3, 2);
        let x = random_var(&mut rng, &[n, c])?;
        let t = random_var(&mut rng, &[s, c])?;
        let idx: Arc<Vec<u32>> = Arc::new(vec![0, 2, 2, 1, 0, 2, 1]);
        let g = random_tensor(&mut rng, &[n, c])?;
        check_finite_differences(&[&x, &t], 1e-6, |a| {
            (gather_add(&a[0], &a[1], &idx, true)? * &g)?.sum_all()
        })
    }
}
