//! Bilinear sampling of feature planes at continuous coordinates, as a candle
//! op with gradients for both the plane features and the coordinates
//! (candle 0.11 has no backward for `upsample_bilinear2d`, and the composed
//! 4×index_select form costs 10× more; candle-notes §5).
//!
//! Planes are channels-last `(P, H, W, C)`. Sample `(q, s)` reads plane
//! `plane_of[q·S + s]` at normalised coordinates `(u, v) ∈ [-1, 1]²`, u along
//! W and v along H, with the align-corners-false convention:
//! `x = ((u + 1)·W − 1)/2`, clamped to `[0, W − 1]` (border padding; the
//! coordinate gradient is 0 where the clamp is active), then
//! `f = Σ` of the four neighbours weighted by `(1−wx)(1−wy)`, `wx(1−wy)`,
//! `(1−wx)wy`, `wx·wy`.

use std::sync::Arc;

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp2, Layout, Result, Shape, Tensor, WithDType};
use rayon::prelude::*;

use super::kernels::{
    Activation, Real, activation_grad, contiguous, same_dtype, to_vec, with_real,
};

/// The sampling op: `planes (P, H, W, C)`, `uv (Q, S, 2)` → `(Q, S/group, C)`,
/// each output the sum of `group` consecutive samples (1: plain sampling).
#[derive(Clone)]
pub struct Bilinear {
    /// Plane index of every sample, `Q·S` entries.
    pub plane_of: Arc<Vec<u32>>,
    /// Consecutive samples summed into one output row.
    pub group: usize,
    /// ReLU on the summed rows (the gradient is masked by `out > 0`).
    pub relu: bool,
}

/// The four taps of one sample: row/col indices, weights, and the pixel
/// coordinate Jacobians (0 when clamped).
struct Taps<T> {
    x0: usize,
    x1: usize,
    y0: usize,
    y1: usize,
    wx: T,
    wy: T,
    dx_du: T,
    dy_dv: T,
}

fn taps<T: Real>(u: T, v: T, h: usize, w: usize) -> Taps<T> {
    let axis = |c: T, n: usize| -> (usize, usize, T, T) {
        let half = T::from_f64(0.5);
        let one = T::from_f64(1.0);
        let p = ((c + one) * T::from_f64(n as f64) - one) * half;
        let max = T::from_f64((n - 1) as f64);
        let (p, jac) = if p < T::from_f64(0.0) {
            (T::from_f64(0.0), T::from_f64(0.0))
        } else if p > max {
            (max, T::from_f64(0.0))
        } else {
            (p, T::from_f64(n as f64) * half)
        };
        // p ≥ 0 here, so truncation is the floor (and needs no libm call).
        let i0 = (p.to_f64() as usize).min(n - 1);
        let i1 = (i0 + 1).min(n - 1);
        (i0, i1, p - T::from_f64(i0 as f64), jac)
    };
    let (x0, x1, wx, dx_du) = axis(u, w);
    let (y0, y1, wy, dy_dv) = axis(v, h);
    Taps {
        x0,
        x1,
        y0,
        y1,
        wx,
        wy,
        dx_du,
        dy_dv,
    }
}

impl<T: Real> Taps<T> {
    /// Element offsets of the four neighbours `(00, 01, 10, 11)` (row y, col
    /// x) in plane `p`, and their weights.
    fn corners(&self, p: usize, d: &Dims) -> ([usize; 4], [T; 4]) {
        let one = T::from_f64(1.0);
        let base = p * d.h * d.w;
        let at = |y: usize, x: usize| (base + y * d.w + x) * d.c;
        let (wx, wy) = (self.wx, self.wy);
        (
            [
                at(self.y0, self.x0),
                at(self.y0, self.x1),
                at(self.y1, self.x0),
                at(self.y1, self.x1),
            ],
            [
                (one - wx) * (one - wy),
                wx * (one - wy),
                (one - wx) * wy,
                wx * wy,
            ],
        )
    }
}

struct Dims {
    p: usize,
    h: usize,
    w: usize,
    c: usize,
    s: usize,
    group: usize,
}

/// Output rows per parallel task.
const ROWS_PER_TASK: usize = 512;

fn forward<T: Real>(planes: &[T], uv: &[T], plane_of: &[u32], d: &Dims, relu: bool) -> Vec<T> {
    let c = d.c;
    let zero = T::from_f64(0.0);
    let mut out = vec![zero; plane_of.len() / d.group * c];
    out.par_chunks_mut(ROWS_PER_TASK * c)
        .enumerate()
        .for_each(|(task, block)| {
            for (r, dst) in block.chunks_exact_mut(c).enumerate() {
                let row_out = task * ROWS_PER_TASK + r;
                for qs in row_out * d.group..(row_out + 1) * d.group {
                    let t = taps(uv[2 * qs], uv[2 * qs + 1], d.h, d.w);
                    let ([i00, i01, i10, i11], [w00, w01, w10, w11]) =
                        t.corners(plane_of[qs] as usize, d);
                    let (r00, r01) = (&planes[i00..i00 + c], &planes[i01..i01 + c]);
                    let (r10, r11) = (&planes[i10..i10 + c], &planes[i11..i11 + c]);
                    for ((((o, &a), &b), &e), &f) in
                        dst.iter_mut().zip(r00).zip(r01).zip(r10).zip(r11)
                    {
                        *o += w00 * a + w01 * b + w10 * e + w11 * f;
                    }
                }
                if relu {
                    dst.iter_mut()
                        .for_each(|v| *v = if *v > zero { *v } else { zero });
                }
            }
        });
    out
}

fn backward<T: Real>(
    planes: &[T],
    uv: &[T],
    grad: &[T],
    plane_of: &[u32],
    d: &Dims,
) -> (Vec<T>, Vec<T>) {
    let one = T::from_f64(1.0);
    let zero = T::from_f64(0.0);
    let c = d.c;
    // Coordinate gradients are per sample: parallel. Plane gradients are a
    // scatter: one serial pass in sample order (deterministic).
    let mut duv = vec![zero; uv.len()];
    duv.par_chunks_mut(2).enumerate().for_each(|(qs, out)| {
        let t = taps(uv[2 * qs], uv[2 * qs + 1], d.h, d.w);
        let ([i00, i01, i10, i11], _) = t.corners(plane_of[qs] as usize, d);
        let g = &grad[qs / d.group * c..(qs / d.group + 1) * c];
        let (f00, f01) = (&planes[i00..i00 + c], &planes[i01..i01 + c]);
        let (f10, f11) = (&planes[i10..i10 + c], &planes[i11..i11 + c]);
        let (mut gu, mut gv) = (zero, zero);
        for ((((&g, &a), &b), &e), &f) in g.iter().zip(f00).zip(f01).zip(f10).zip(f11) {
            gu += g * ((one - t.wy) * (b - a) + t.wy * (f - e));
            gv += g * ((one - t.wx) * (e - a) + t.wx * (f - b));
        }
        out[0] = gu * t.dx_du;
        out[1] = gv * t.dy_dv;
    });
    let mut dplanes = vec![zero; d.p * d.h * d.w * c];
    for qs in 0..plane_of.len() {
        let t = taps(uv[2 * qs], uv[2 * qs + 1], d.h, d.w);
        let (idx, wts) = t.corners(plane_of[qs] as usize, d);
        let g = &grad[qs / d.group * c..(qs / d.group + 1) * c];
        for (i, w) in idx.into_iter().zip(wts) {
            for (o, &g) in dplanes[i..i + c].iter_mut().zip(g) {
                *o += w * g;
            }
        }
    }
    (dplanes, duv)
}

impl Bilinear {
    fn dims(&self, planes: &Shape, uv: &Shape) -> Result<Dims> {
        let (p, h, w, c) = planes.dims4()?;
        let (q, s, two) = uv.dims3()?;
        if two != 2
            || q * s != self.plane_of.len()
            || h == 0
            || w == 0
            || self.group == 0
            || s % self.group != 0
        {
            candle_core::bail!(
                "bilinear: uv {uv:?} for {} samples on planes {planes:?}",
                self.plane_of.len()
            );
        }
        if let Some(&bad) = self.plane_of.iter().find(|&&i| i as usize >= p) {
            candle_core::bail!("bilinear: plane index {bad} out of {p}");
        }
        Ok(Dims {
            p,
            h,
            w,
            c,
            s,
            group: self.group,
        })
    }
}

impl CustomOp2 for Bilinear {
    fn name(&self) -> &'static str {
        "bilinear"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let d = self.dims(l1.shape(), l2.shape())?;
        same_dtype(s1.dtype(), s2.dtype(), "bilinear")?;
        with_real!(s1.dtype(), T, {
            let out = forward(
                contiguous::<T>(s1, l1)?,
                contiguous::<T>(s2, l2)?,
                &self.plane_of,
                &d,
                self.relu,
            );
            let q = self.plane_of.len() / d.s.max(1);
            let shape = Shape::from((q, d.s / d.group, d.c));
            Ok((T::to_cpu_storage_owned(out), shape))
        })
    }

    fn bwd(
        &self,
        planes: &Tensor,
        uv: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let d = self.dims(planes.shape(), uv.shape())?;
        with_real!(planes.dtype(), T, {
            let g = activation_grad::<T>(grad, res, Activation::relu_if(self.relu))?;
            let (dp, duv) = backward(
                &to_vec::<T>(planes)?,
                &to_vec::<T>(uv)?,
                &g,
                &self.plane_of,
                &d,
            );
            let dp = Tensor::from_vec(dp, planes.shape(), planes.device())?;
            let duv = Tensor::from_vec(duv, uv.shape(), uv.device())?;
            Ok((Some(dp), Some(duv)))
        })
    }
}

/// Samples `planes (P, H, W, C)` at `uv (Q, S, 2)`, sample (q, s) on plane
/// `plane_of[q·S + s]`, summing every `group` consecutive samples, then ReLU
/// when `relu`; returns `(Q, S / group, C)`.
pub fn bilinear(
    planes: &Tensor,
    uv: &Tensor,
    plane_of: &Arc<Vec<u32>>,
    group: usize,
    relu: bool,
) -> Result<Tensor> {
    let op = Bilinear {
        plane_of: plane_of.clone(),
        group,
        relu,
    };
    planes.contiguous()?.apply_op2(&uv.contiguous()?, op)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::testing::{
        assert_gradient_of, assert_same_values_and_gradients, random_tensor,
    };
    use candle_core::{Device, Var};
    use rand::{Rng, SeedableRng};

    /// Textbook bilinear interpolation written out independently.
    fn formula(
        planes: &[f64],
        (h, w, c): (usize, usize, usize),
        p: usize,
        (u, v): (f64, f64),
        ch: usize,
    ) -> f64 {
        let x = (((u + 1.0) * w as f64 - 1.0) / 2.0).clamp(0.0, (w - 1) as f64);
        let y = (((v + 1.0) * h as f64 - 1.0) / 2.0).clamp(0.0, (h - 1) as f64);
        let (x0, y0) = (x.floor(), y.floor());
        let at = |yy: f64, xx: f64| {
            let (yy, xx) = ((yy as usize).min(h - 1), (xx as usize).min(w - 1));
            planes[((p * h + yy) * w + xx) * c + ch]
        };
        let (ax, ay) = (x - x0, y - y0);
        at(y0, x0) * (1.0 - ax) * (1.0 - ay)
            + at(y0, x0 + 1.0) * ax * (1.0 - ay)
            + at(y0 + 1.0, x0) * (1.0 - ax) * ay
            + at(y0 + 1.0, x0 + 1.0) * ax * ay
    }

    #[test]
    fn bilinear_matches_formula_values_and_gradients() -> Result<()> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(21);
        let (p, h, w, c, q, s) = (3, 5, 6, 4, 7, 2);
        let pv: Vec<f64> = (0..p * h * w * c)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        // Some samples fall in the clamped border (zero coordinate gradient);
        // landing within eps of a kink (cell edge, clamp edge) has negligible odds.
        let uvv: Vec<f64> = (0..q * s * 2)
            .map(|_| rng.random_range(-0.95..0.95))
            .collect();
        let plane_of: Arc<Vec<u32>> =
            Arc::new((0..q * s).map(|_| rng.random_range(0..p as u32)).collect());
        let dev = Device::Cpu;
        let planes = Var::from_tensor(&Tensor::from_vec(pv.clone(), (p, h, w, c), &dev)?)?;
        let uv = Var::from_tensor(&Tensor::from_vec(uvv.clone(), (q, s, 2), &dev)?)?;
        let out = bilinear(planes.as_tensor(), uv.as_tensor(), &plane_of, 1, false)?;
        let reference = |pv: &[f64], uvv: &[f64]| -> Vec<f64> {
            let mut r = Vec::new();
            for qs in 0..q * s {
                for ch in 0..c {
                    let uv = (uvv[2 * qs], uvv[2 * qs + 1]);
                    r.push(formula(pv, (h, w, c), plane_of[qs] as usize, uv, ch));
                }
            }
            r
        };
        let got = to_vec::<f64>(&out)?;
        for (a, b) in got.iter().zip(reference(&pv, &uvv)) {
            assert!((a - b).abs() < 1e-12);
        }
        let gv: Vec<f64> = (0..q * s * c)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let g = Tensor::from_vec(gv.clone(), (q, s, c), &dev)?;
        let grads = (out * g)?.sum_all()?.backward()?;
        let dp = to_vec::<f64>(grads.get(planes.as_tensor()).unwrap())?;
        let duv = to_vec::<f64>(grads.get(uv.as_tensor()).unwrap())?;
        let loss = |pv: &[f64], uvv: &[f64]| -> f64 {
            reference(pv, uvv).iter().zip(&gv).map(|(a, b)| a * b).sum()
        };
        assert_gradient_of("dplanes", |v| loss(v, &uvv), &pv, &dp, 1, 1e-6);
        assert_gradient_of("duv", |v| loss(&pv, v), &uvv, &duv, 1, 1e-5);
        Ok(())
    }

    #[test]
    fn grouped_sampling_sums_consecutive_samples() -> Result<()> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(54);
        let planes = random_tensor(&mut rng, &[4, 6, 5, 3])?;
        let uv = random_tensor(&mut rng, &[5, 6, 2])?;
        let plane_of: Arc<Vec<u32>> = Arc::new((0..30).map(|i| (i % 4) as u32).collect());
        let single = bilinear(&planes, &uv, &plane_of, 1, false)?;
        let grouped = bilinear(&planes, &uv, &plane_of, 3, false)?;
        let expect = single.reshape((5, 2, 3, 3))?.sum(2)?;
        let diff = (grouped - &expect)?.abs()?.max_all()?.to_scalar::<f64>()?;
        assert!(diff < 1e-12, "{diff}");
        // With ReLU: values and both gradients equal the composed relu.
        let (pv, uvv) = (Var::from_tensor(&planes)?, Var::from_tensor(&uv)?);
        let fused = bilinear(pv.as_tensor(), uvv.as_tensor(), &plane_of, 3, true)?;
        let composed = bilinear(pv.as_tensor(), uvv.as_tensor(), &plane_of, 3, false)?.relu()?;
        assert_same_values_and_gradients(&fused, &composed, &[&pv, &uvv])?;
        Ok(())
    }
}
