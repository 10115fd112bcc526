//! Scatter-max: the max-pooling of point embeddings onto tri-plane cells.
//!
//! `out[d, c] = max { src[s, c] : (s, d) ∈ pairs }`, and 0 for cells no pair
//! reaches. The pairs carry the point→row gather too, so one voxel feature row
//! can feed many cells (all the points of a voxel, on every plane) without
//! materialising the per-point copies. candle 0.11's own `scatter`/`max_pool2d`
//! backward rules are wrong (candle-notes §3), hence this op.
//!
//! Backward: each output element sends its gradient to the first pair (in
//! pair order) that attains the max, so ties do not double-count.

use std::sync::Arc;

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor, WithDType};
use rayon::prelude::*;

use super::kernels::{Real, contiguous, split_ranges, to_vec, with_real};

/// (source row, destination row) pairs sorted by destination.
#[derive(Debug, Clone)]
pub struct ScatterPairs {
    pub pairs: Vec<(u32, u32)>,
    pub n_dst: usize,
}

impl ScatterPairs {
    /// Sorts the pairs by destination (stable, so equal destinations keep
    /// their order: that order breaks max ties).
    pub fn new(mut pairs: Vec<(u32, u32)>, n_dst: usize) -> Self {
        pairs.sort_by_key(|&(_, d)| d);
        Self { pairs, n_dst }
    }
}

/// The scatter-max op over `src (n_src × C)`.
#[derive(Clone)]
pub struct ScatterMax {
    pub pairs: Arc<ScatterPairs>,
}

fn forward<T: Real>(src: &[T], pairs: &ScatterPairs, c: usize) -> Vec<T> {
    let zero = T::from_f64(0.0);
    let mut out = vec![zero; pairs.n_dst * c];
    let ranges = split_ranges(pairs.n_dst, rayon::current_num_threads() * 2);
    let mut chunks = Vec::with_capacity(ranges.len());
    let mut rest = out.as_mut_slice();
    for r in ranges {
        let (head, tail) = rest.split_at_mut(r.len() * c);
        chunks.push((r, head));
        rest = tail;
    }
    let list = &pairs.pairs;
    chunks.into_par_iter().for_each(|(range, dst)| {
        let lo = list.partition_point(|&(_, d)| (d as usize) < range.start);
        let hi = list.partition_point(|&(_, d)| (d as usize) < range.end);
        let mut last = usize::MAX;
        for &(s, d) in &list[lo..hi] {
            let d = d as usize;
            let row = &mut dst[(d - range.start) * c..(d - range.start + 1) * c];
            let srow = &src[s as usize * c..(s as usize + 1) * c];
            if d != last {
                row.copy_from_slice(srow);
                last = d;
            } else {
                // Branch-free select: a conditional store does not vectorise.
                for (a, &b) in row.iter_mut().zip(srow) {
                    *a = if b > *a { b } else { *a };
                }
            }
        }
    });
    out
}

fn backward<T: Real>(
    src: &[T],
    out: &[T],
    grad: &[T],
    pairs: &ScatterPairs,
    n_src: usize,
    c: usize,
) -> Vec<T> {
    let zero = T::from_f64(0.0);
    let mut dsrc = vec![zero; n_src * c];
    let mut taken = vec![false; c];
    let mut last = usize::MAX;
    for &(s, d) in &pairs.pairs {
        let (s, d) = (s as usize, d as usize);
        if d != last {
            taken.fill(false);
            last = d;
        }
        for ch in 0..c {
            if !taken[ch] && src[s * c + ch] == out[d * c + ch] {
                taken[ch] = true;
                dsrc[s * c + ch] += grad[d * c + ch];
            }
        }
    }
    dsrc
}

impl CustomOp1 for ScatterMax {
    fn name(&self) -> &'static str {
        "scatter-max"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let (n_src, c) = layout.shape().dims2()?;
        if let Some(&(s, _)) = self.pairs.pairs.iter().max_by_key(|p| p.0)
            && s as usize >= n_src
        {
            candle_core::bail!("scatter-max: source row {s} out of {n_src}");
        }
        with_real!(storage.dtype(), T, {
            let src = contiguous::<T>(storage, layout)?;
            let out = forward(src, &self.pairs, c);
            Ok((
                T::to_cpu_storage_owned(out),
                Shape::from((self.pairs.n_dst, c)),
            ))
        })
    }

    fn bwd(&self, arg: &Tensor, res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let (n_src, c) = arg.dims2()?;
        with_real!(arg.dtype(), T, {
            let d = backward(
                &to_vec::<T>(arg)?,
                &to_vec::<T>(res)?,
                &to_vec::<T>(grad)?,
                &self.pairs,
                n_src,
                c,
            );
            Ok(Some(Tensor::from_vec(d, (n_src, c), arg.device())?))
        })
    }
}

/// Max-pools rows of `src` into `pairs.n_dst` rows.
pub fn scatter_max(src: &Tensor, pairs: &Arc<ScatterPairs>) -> Result<Tensor> {
    src.contiguous()?.apply_op1(ScatterMax {
        pairs: pairs.clone(),
    })
}

/// Max over consecutive groups of `group` rows: `(n·group, C)` → `(n, C)`.
/// Unlike candle's `max` over a dim, whose backward sends the full gradient to
/// every tied element, ties here (duplicated, padded group members) get it once.
pub fn group_max(x: &Tensor, group: usize) -> Result<Tensor> {
    let rows = x.dim(0)?;
    if group == 0 || rows % group != 0 {
        candle_core::bail!("group_max: {rows} rows do not split into groups of {group}");
    }
    let pairs = (0..rows as u32).map(|i| (i, i / group as u32)).collect();
    scatter_max(
        x,
        &Arc::new(ScatterPairs {
            pairs,
            n_dst: rows / group,
        }),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::testing::assert_gradient_of;
    use candle_core::{Device, Var};
    use rand::{Rng, SeedableRng};

    #[test]
    fn scatter_max_matches_loop_values_and_gradients() -> Result<()> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let (n_src, n_dst, c) = (40, 12, 5);
        let pairs: Vec<(u32, u32)> = (0..90)
            .map(|_| {
                (
                    rng.random_range(0..n_src as u32),
                    rng.random_range(0..n_dst as u32 - 2),
                )
            })
            .collect();
        let sp = Arc::new(ScatterPairs::new(pairs.clone(), n_dst));
        let sv: Vec<f64> = (0..n_src * c)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let dev = Device::Cpu;
        let src = Var::from_tensor(&Tensor::from_vec(sv.clone(), (n_src, c), &dev)?)?;
        let out = scatter_max(src.as_tensor(), &sp)?;
        // Reference loop (the last two cells receive nothing and stay 0).
        let reference = |sv: &[f64]| -> Vec<f64> {
            let mut r = vec![f64::NEG_INFINITY; n_dst * c];
            for &(s, d) in &pairs {
                for ch in 0..c {
                    let v = sv[s as usize * c + ch];
                    let slot = &mut r[d as usize * c + ch];
                    *slot = slot.max(v);
                }
            }
            r.iter()
                .map(|&v| if v == f64::NEG_INFINITY { 0.0 } else { v })
                .collect()
        };
        assert_eq!(to_vec::<f64>(&out)?, reference(&sv));

        let gv: Vec<f64> = (0..n_dst * c)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let g = Tensor::from_vec(gv.clone(), (n_dst, c), &dev)?;
        let grads = (out * g)?.sum_all()?.backward()?;
        let ds = to_vec::<f64>(grads.get(src.as_tensor()).unwrap())?;
        let loss = |sv: &[f64]| -> f64 { reference(sv).iter().zip(&gv).map(|(a, b)| a * b).sum() };
        assert_gradient_of("dsrc", loss, &sv, &ds, 1, 1e-6);
        Ok(())
    }

    #[test]
    fn group_max_counts_duplicates_once() -> Result<()> {
        let dev = Device::Cpu;
        let x = Var::from_tensor(&Tensor::new(
            &[[1.0f64, -2.0], [3.0, -2.0], [3.0, -5.0], [0.5, 4.0]],
            &dev,
        )?)?;
        let y = group_max(x.as_tensor(), 2)?;
        assert_eq!(y.to_vec2::<f64>()?, vec![vec![3.0, -2.0], vec![3.0, 4.0]]);
        let g = y.sum_all()?.backward()?;
        let g = g.get(x.as_tensor()).unwrap().to_vec2::<f64>()?;
        assert_eq!(
            g,
            vec![
                vec![0.0, 1.0],
                vec![1.0, 0.0],
                vec![1.0, 0.0],
                vec![0.0, 1.0]
            ]
        );
        Ok(())
    }

    #[test]
    fn ties_send_the_gradient_once() -> Result<()> {
        let dev = Device::Cpu;
        let src = Var::from_tensor(&Tensor::new(&[[2.0f64], [2.0], [1.0]], &dev)?)?;
        let sp = Arc::new(ScatterPairs::new(vec![(0, 0), (1, 0), (2, 0)], 1));
        let grads = scatter_max(src.as_tensor(), &sp)?.sum_all()?.backward()?;
        let g = to_vec::<f64>(grads.get(src.as_tensor()).unwrap())?;
        assert_eq!(g, vec![1.0, 0.0, 0.0]);
        Ok(())
    }
}
