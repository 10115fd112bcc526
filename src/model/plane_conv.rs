//! The tri-plane encoders' 2D convolution as one candle op: channels-last
//! planes, same padding, stride 1, bias and optional ReLU fused.
//!
//! candle's `conv2d` wants NCHW (the planes are built and sampled NHWC, so
//! every layer paid two permute copies), adds the bias as a separate
//! broadcast pass, and ran the cpu preset's 32×32×16 layers at about
//! 5 GFLOP/s; its backward goes through `conv_transpose2d` (candle-notes §2).
//! Here the planes are zero-padded once and cut into tiles of output rows;
//! each tile is `k` gemm calls (the gemm crate) reading the padded planes in
//! place, no im2col copy (see [`Window`]), then bias and ReLU in one pass.
//!
//! Backward, with `G' = G ⊙ [y > 0]` under ReLU:
//! - `dX` is the same forward kernel run on `G'` with the kernel flipped in
//!   space and its channel axes swapped (stride 1, same padding);
//! - `dW = Σ_tiles colsᵀ · G'` and `db = Σ G'`, tile partials summed in tile
//!   order (tiles do not depend on the thread count, so neither do results).
//!
//! The weight keeps candle's `(C_out, C_in, k, k)` layout (and its names in
//! the weight files); the op reshapes it per call, which is tiny.

use std::ops::Range;

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor, WithDType};
use rayon::prelude::*;

use super::kernels::{
    Activation, MatRef, Real, activation_grad, bias_activation, contiguous, matmul, to_vec,
    with_real,
};

/// Output pixels per tile (whole rows; at least one row).
const TILE_PIXELS: usize = 1024;

/// Sizes of one call: `n` planes of `h × w`, `k × k` kernel.
#[derive(Clone, Copy, Debug)]
struct Dims {
    n: usize,
    h: usize,
    w: usize,
    cin: usize,
    cout: usize,
    k: usize,
}

impl Dims {
    fn rows_per_tile(&self) -> usize {
        (TILE_PIXELS / self.w.max(1)).clamp(1, self.h.max(1))
    }

    /// Every (plane, output-row range) tile, in a fixed order.
    fn tiles(&self) -> Vec<(usize, Range<usize>)> {
        let rows = self.rows_per_tile();
        (0..self.n)
            .flat_map(|p| {
                (0..self.h)
                    .step_by(rows)
                    .map(move |y| (p, y..(y + rows).min(self.h)))
            })
            .collect()
    }

    /// The same geometry with other channel counts.
    fn with_channels(self, cin: usize, cout: usize) -> Self {
        Self { cin, cout, ..self }
    }
}

/// The planes zero-padded by `r = k/2` on every side, `(N, H + 2r, W + 2r, C_in)`.
fn pad<T: Real>(x: &[T], d: &Dims) -> Vec<T> {
    let r = d.k / 2;
    let (hp, wp) = (d.h + 2 * r, d.w + 2 * r);
    let mut out = vec![T::from_f64(0.0); d.n * hp * wp * d.cin];
    for p in 0..d.n {
        for y in 0..d.h {
            let src = ((p * d.h + y) * d.w) * d.cin;
            let dst = ((p * hp + y + r) * wp + r) * d.cin;
            out[dst..dst + d.w * d.cin].copy_from_slice(&x[src..src + d.w * d.cin]);
        }
    }
    out
}

/// Row `j` of the padded-width grid of a tile is output pixel
/// `(y0 + j / Wp, j % Wp)` (columns `≥ W` are scratch). For kernel row `ky`,
/// the `k·C_in` inputs of all the tile's pixels form one matrix whose rows
/// overlap in memory: row `j` starts `C_in` after row `j − 1` in the padded
/// plane, at padded row `y0 + ky`. So a tile needs no unfolding: `k` gemms
/// straight on the padded planes.
struct Window {
    /// Offset of the tile's first input row for kernel row 0.
    start: usize,
    /// Rows of the padded-width grid the tile needs.
    m: usize,
    /// Padded row length in elements, `Wp · C_in`.
    row_len: usize,
}

fn window(d: &Dims, p: usize, rows: &Range<usize>) -> Window {
    let r = d.k / 2;
    let (hp, wp) = (d.h + 2 * r, d.w + 2 * r);
    Window {
        start: (p * hp + rows.start) * wp * d.cin,
        m: rows.len() * wp - 2 * r,
        row_len: wp * d.cin,
    }
}

/// `out = x ⋆ W' + b`, `W'` the `(k·k·C_in) × C_out` matrix in
/// `(ky, kx, ci)` row order; ReLU when `relu`.
fn convolve<T: Real>(x: &[T], wmat: &[T], bias: &[T], d: &Dims, relu: bool) -> Vec<T> {
    let zero = T::from_f64(0.0);
    let (k, cin, cout) = (d.k, d.cin, d.cout);
    let wp = d.w + 2 * (k / 2);
    let padded = pad(x, d);
    let mut out = vec![zero; d.n * d.h * d.w * cout];
    // Each tile owns its slice of the output (whole rows of one plane, in order).
    let mut chunks = Vec::new();
    let mut rest = out.as_mut_slice();
    for tile in d.tiles() {
        let (head, tail) = rest.split_at_mut(tile.1.len() * d.w * cout);
        chunks.push((tile, head));
        rest = tail;
    }
    let block = k * cin * cout;
    chunks
        .into_par_iter()
        .for_each_init(Vec::new, |acc, ((p, rows), dst)| {
            let win = window(d, p, &rows);
            acc.resize(win.m * cout, zero);
            for ky in 0..k {
                let lhs = MatRef {
                    data: &padded[win.start + ky * win.row_len..],
                    row_stride: cin,
                    col_stride: 1,
                };
                let rhs = MatRef::rows(&wmat[ky * block..(ky + 1) * block], cout);
                matmul(acc, ky > 0, lhs, rhs, win.m, cout, k * cin);
            }
            for (ty, out_row) in dst.chunks_mut(d.w * cout).enumerate() {
                out_row.copy_from_slice(&acc[ty * wp * cout..(ty * wp + d.w) * cout]);
                bias_activation(out_row, bias, Activation::relu_if(relu));
            }
        });
    out
}

/// The kernel `(C_out, C_in, k, k)` as the forward matrix `(k·k·C_in) × C_out`.
fn forward_matrix<T: Real>(w: &[T], d: &Dims) -> Vec<T> {
    let (k, cin, cout) = (d.k, d.cin, d.cout);
    let mut m = vec![T::from_f64(0.0); k * k * cin * cout];
    for co in 0..cout {
        for ci in 0..cin {
            for ky in 0..k {
                for kx in 0..k {
                    m[((ky * k + kx) * cin + ci) * cout + co] =
                        w[((co * cin + ci) * k + ky) * k + kx];
                }
            }
        }
    }
    m
}

/// The input-gradient matrix `(k·k·C_out) × C_in`: the kernel flipped in
/// space with input and output channels swapped.
fn input_grad_matrix<T: Real>(w: &[T], d: &Dims) -> Vec<T> {
    let (k, cin, cout) = (d.k, d.cin, d.cout);
    let mut m = vec![T::from_f64(0.0); k * k * cin * cout];
    for co in 0..cout {
        for ci in 0..cin {
            for ky in 0..k {
                for kx in 0..k {
                    let (fy, fx) = (k - 1 - ky, k - 1 - kx);
                    m[((fy * k + fx) * cout + co) * cin + ci] =
                        w[((co * cin + ci) * k + ky) * k + kx];
                }
            }
        }
    }
    m
}

/// `(dW, db)` from the input and the (masked) output gradient.
fn weight_grad<T: Real>(x: &[T], g: &[T], d: &Dims) -> (Vec<T>, Vec<T>) {
    let zero = T::from_f64(0.0);
    let (k, cin, cout) = (d.k, d.cin, d.cout);
    let wp = d.w + 2 * (k / 2);
    let padded = pad(x, d);
    let block = k * cin * cout;
    let parts: Vec<(Vec<T>, Vec<T>)> = d
        .tiles()
        .par_iter()
        .map_init(Vec::new, |gp, (p, rows)| {
            let win = window(d, *p, rows);
            // The gradient on the tile's padded-width grid, 0 on scratch columns.
            gp.clear();
            gp.resize(win.m * cout, zero);
            let mut db = vec![zero; cout];
            for (ty, y) in rows.clone().enumerate() {
                let src = &g[((p * d.h + y) * d.w) * cout..((p * d.h + y + 1) * d.w) * cout];
                gp[ty * wp * cout..(ty * wp + d.w) * cout].copy_from_slice(src);
                for px in src.chunks(cout) {
                    db.iter_mut().zip(px).for_each(|(a, &v)| *a += v);
                }
            }
            let mut dwm = vec![zero; k * block];
            for ky in 0..k {
                let lhs = MatRef {
                    data: &padded[win.start + ky * win.row_len..],
                    row_stride: 1,
                    col_stride: cin,
                };
                matmul(
                    &mut dwm[ky * block..(ky + 1) * block],
                    false,
                    lhs,
                    MatRef::rows(gp, cout),
                    k * cin,
                    cout,
                    win.m,
                );
            }
            (dwm, db)
        })
        .collect();
    let (mut dwm, mut db) = (vec![zero; k * block], vec![zero; cout]);
    for (pw, pb) in parts {
        dwm.iter_mut().zip(&pw).for_each(|(a, &v)| *a += v);
        db.iter_mut().zip(&pb).for_each(|(a, &v)| *a += v);
    }
    // Back to (C_out, C_in, k, k).
    let (k, cin, cout) = (d.k, d.cin, d.cout);
    let mut dw = vec![zero; cout * cin * k * k];
    for co in 0..cout {
        for ci in 0..cin {
            for ky in 0..k {
                for kx in 0..k {
                    dw[((co * cin + ci) * k + ky) * k + kx] =
                        dwm[((ky * k + kx) * cin + ci) * cout + co];
                }
            }
        }
    }
    (dw, db)
}

/// The fused op: `x (N, H, W, C_in)`, `w (C_out, C_in, k, k)`, `b (C_out)`
/// → `(N, H, W, C_out)`.
#[derive(Clone, Copy, Debug)]
pub struct PlaneConv {
    pub relu: bool,
}

fn dims(x: &Shape, w: &Shape, b: &Shape) -> Result<Dims> {
    let (n, h, wd, cin) = x.dims4()?;
    let (cout, cin_w, k, k2) = w.dims4()?;
    let cb = b.dims1()?;
    if cin != cin_w || k != k2 || k % 2 == 0 || cb != cout {
        candle_core::bail!("plane-conv: input {x:?}, weight {w:?}, bias {b:?}");
    }
    Ok(Dims {
        n,
        h,
        w: wd,
        cin,
        cout,
        k,
    })
}

impl CustomOp3 for PlaneConv {
    fn name(&self) -> &'static str {
        "plane-conv"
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
        let d = dims(l1.shape(), l2.shape(), l3.shape())?;
        if s1.dtype() != s2.dtype() || s1.dtype() != s3.dtype() {
            candle_core::bail!("plane-conv: mixed dtypes");
        }
        with_real!(s1.dtype(), T, {
            let x = contiguous::<T>(s1, l1)?;
            let wmat = forward_matrix(contiguous::<T>(s2, l2)?, &d);
            let b = contiguous::<T>(s3, l3)?;
            let out = convolve(x, &wmat, b, &d, self.relu);
            Ok((
                T::to_cpu_storage_owned(out),
                Shape::from((d.n, d.h, d.w, d.cout)),
            ))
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
        let d = dims(x.shape(), w.shape(), b.shape())?;
        with_real!(x.dtype(), T, {
            let zero = T::from_f64(0.0);
            let g = activation_grad::<T>(grad, res, Activation::relu_if(self.relu))?;
            let wv = to_vec::<T>(w)?;
            let xv = to_vec::<T>(x)?;
            let back = d.with_channels(d.cout, d.cin);
            let dx = convolve(
                &g,
                &input_grad_matrix(&wv, &d),
                &vec![zero; d.cin],
                &back,
                false,
            );
            let (dw, db) = weight_grad(&xv, &g, &d);
            Ok((
                Some(Tensor::from_vec(dx, x.shape(), x.device())?),
                Some(Tensor::from_vec(dw, w.shape(), w.device())?),
                Some(Tensor::from_vec(db, b.shape(), b.device())?),
            ))
        })
    }
}

/// `relu?(conv(x, w) + b)` on channels-last planes `x (N, H, W, C_in)` with a
/// `(C_out, C_in, k, k)` kernel (odd k, same padding, stride 1).
pub fn plane_conv(x: &Tensor, w: &Tensor, b: &Tensor, relu: bool) -> Result<Tensor> {
    x.contiguous()?
        .apply_op3(&w.contiguous()?, &b.contiguous()?, PlaneConv { relu })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::testing::{
        assert_same_values_and_gradients, check_finite_differences, random_var,
    };
    use rand::SeedableRng;

    /// candle's own NCHW conv2d + bias (+ ReLU), read back channels-last.
    fn reference(x: &Tensor, w: &Tensor, b: &Tensor, relu: bool) -> Result<Tensor> {
        let k = w.dim(3)?;
        let y = x
            .permute((0, 3, 1, 2))?
            .conv2d(w, k / 2, 1, 1, 1)?
            .broadcast_add(&b.reshape((1, (), 1, 1))?)?;
        let y = if relu { y.relu()? } else { y };
        y.permute((0, 2, 3, 1))
    }

    #[test]
    fn plane_conv_matches_candle_conv2d_values_and_gradients() -> Result<()> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(41);
        // 40 columns → 6 rows per tile, so 7 rows leave a short last tile.
        for (n, h, w, cin, cout, k) in [(2, 7, 40, 3, 4, 3), (3, 5, 6, 5, 2, 1), (1, 4, 3, 2, 3, 5)]
        {
            let x = random_var(&mut rng, &[n, h, w, cin])?;
            let wt = random_var(&mut rng, &[cout, cin, k, k])?;
            let b = random_var(&mut rng, &[cout])?;
            for relu in [false, true] {
                let ours = plane_conv(x.as_tensor(), wt.as_tensor(), b.as_tensor(), relu)?;
                let theirs = reference(x.as_tensor(), wt.as_tensor(), b.as_tensor(), relu)?;
                assert_same_values_and_gradients(&ours, &theirs, &[&x, &wt, &b])?;
            }
        }
        Ok(())
    }

    #[test]
    fn plane_conv_gradient_matches_finite_differences() -> Result<()> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(42);
        let (n, h, w, cin, cout, k) = (2, 4, 5, 2, 3, 3);
        let x = random_var(&mut rng, &[n, h, w, cin])?;
        let wt = random_var(&mut rng, &[cout, cin, k, k])?;
        let b = random_var(&mut rng, &[cout])?;
        let g = random_var(&mut rng, &[n, h, w, cout])?;
        check_finite_differences(&[&x, &wt, &b], 1e-6, |a| {
            (plane_conv(&a[0], &a[1], &a[2], true)? * g.as_tensor())?.sum_all()
        })
    }
}
