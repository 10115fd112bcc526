//! Small CPU building blocks shared by the custom candle ops: a row-major gemm
//! wrapper (the same `gemm` crate candle uses, called directly so gathered
//! buffers are multiplied in place), dtype dispatch for f32/f64, and tensor
//! to-vector helpers for the hand-written backward passes.

use candle_core::{CpuStorage, DType, Layout, Result, Tensor, WithDType};

/// Float types the custom ops run on: f32 for the model, f64 for the
/// finite-difference gradient checks.
pub trait Real: WithDType {}
impl Real for f32 {}
impl Real for f64 {}

/// A matrix view: `data[row * row_stride + col * col_stride]`.
#[derive(Clone, Copy)]
pub struct MatRef<'a, T> {
    pub data: &'a [T],
    pub row_stride: usize,
    pub col_stride: usize,
}

impl<'a, T> MatRef<'a, T> {
    /// A row-major `rows × cols` matrix.
    pub fn rows(data: &'a [T], cols: usize) -> Self {
        Self {
            data,
            row_stride: cols,
            col_stride: 1,
        }
    }
    /// The transpose of a row-major `rows × cols` matrix.
    pub fn transposed(data: &'a [T], cols: usize) -> Self {
        Self {
            data,
            row_stride: 1,
            col_stride: cols,
        }
    }
}

/// `dst (m × n, row-major) (+)= lhs (m × k) · rhs (k × n)`, single-threaded
/// (callers parallelise over independent blocks themselves).
pub fn matmul<T: Real>(
    dst: &mut [T],
    accumulate: bool,
    lhs: MatRef<'_, T>,
    rhs: MatRef<'_, T>,
    m: usize,
    n: usize,
    k: usize,
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(dst.len() >= m * n, "gemm destination too small");
    if k == 0 {
        if !accumulate {
            dst[..m * n].fill(T::from_f64(0.0));
        }
        return;
    }
    assert!(lhs.data.len() > (m - 1) * lhs.row_stride + (k - 1) * lhs.col_stride);
    assert!(rhs.data.len() > (k - 1) * rhs.row_stride + (n - 1) * rhs.col_stride);
    // SAFETY: the asserts above bound every index gemm touches inside the slices,
    // and dst does not alias lhs/rhs (it is a distinct &mut).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            lhs.data.as_ptr(),
            lhs.col_stride as isize,
            lhs.row_stride as isize,
            rhs.data.as_ptr(),
            rhs.col_stride as isize,
            rhs.row_stride as isize,
            T::from_f64(1.0),
            T::from_f64(1.0),
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// The contiguous slice behind a storage/layout pair, or an error for strided
/// input (the op wrappers call `.contiguous()` first).
pub fn contiguous<'a, T: WithDType>(storage: &'a CpuStorage, layout: &Layout) -> Result<&'a [T]> {
    let data = storage.as_slice::<T>()?;
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&data[start..end]),
        None => candle_core::bail!("custom op expects contiguous input"),
    }
}

/// All elements of a tensor, row-major, as a vector of `T`.
pub fn to_vec<T: WithDType>(t: &Tensor) -> Result<Vec<T>> {
    t.flatten_all()?.to_vec1::<T>()
}

/// The activation a fused op applies to `x·W + b`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    Identity,
    Relu,
    /// `max(s, LEAKY_SLOPE·s)`: the heads' hidden layers (`Config::live_heads`),
    /// whose units a plain ReLU lets die.
    LeakyRelu,
}

/// The negative-side slope of [`Activation::LeakyRelu`].
pub const LEAKY_SLOPE: f64 = 0.1;

impl Activation {
    /// ReLU when `relu`, else none.
    pub fn relu_if(relu: bool) -> Self {
        if relu { Self::Relu } else { Self::Identity }
    }

    /// The hidden activation of a head: leaky when `live` (`Config::live_heads`).
    pub fn head_hidden(live: bool) -> Self {
        if live { Self::LeakyRelu } else { Self::Relu }
    }

    /// Slope of the activation below zero (1 = identity).
    fn negative_slope<T: Real>(self) -> T {
        T::from_f64(match self {
            Self::Identity => 1.0,
            Self::Relu => 0.0,
            Self::LeakyRelu => LEAKY_SLOPE,
        })
    }
}

/// Multiplies each gradient by the slope of the fused activation at its
/// output `y`: a ReLU sets it to 0 where it clamped (a NaN gradient there
/// included, as before leaky ReLU existed), a leaky ReLU scales it.
pub fn scale_by_activation_slope<T: Real>(g: &mut [T], y: &[T], act: Activation) {
    let (zero, slope) = (T::from_f64(0.0), act.negative_slope::<T>());
    match act {
        Activation::Identity => {}
        Activation::Relu => g
            .iter_mut()
            .zip(y)
            .for_each(|(g, &y)| *g = if y > zero { *g } else { zero }),
        Activation::LeakyRelu => g
            .iter_mut()
            .zip(y)
            .for_each(|(g, &y)| *g = if y > zero { *g } else { *g * slope }),
    }
}

/// The upstream gradient of an op's output as a vector, through the fused
/// activation at the output `res`.
pub fn activation_grad<T: Real>(grad: &Tensor, res: &Tensor, act: Activation) -> Result<Vec<T>> {
    let mut g = to_vec::<T>(grad)?;
    if act != Activation::Identity {
        scale_by_activation_slope(&mut g, &to_vec::<T>(res)?, act);
    }
    Ok(g)
}

/// Calls `$body` with `$t` bound to f32 or f64 according to `$dtype`.
macro_rules! with_real {
    ($dtype:expr, $t:ident, $body:expr) => {
        match $dtype {
            candle_core::DType::F32 => {
                type $t = f32;
                $body
            }
            candle_core::DType::F64 => {
                type $t = f64;
                $body
            }
            other => candle_core::bail!("custom op supports f32 and f64, got {other:?}"),
        }
    };
}
pub(crate) use with_real;

/// Fails unless `a` and `b` have the same float dtype.
pub fn same_dtype(a: DType, b: DType, op: &str) -> Result<()> {
    if a != b {
        candle_core::bail!("{op}: dtype mismatch {a:?} vs {b:?}");
    }
    Ok(())
}

/// Splits `0..n` into at most `parts` contiguous ranges of near-equal size.
pub fn split_ranges(n: usize, parts: usize) -> Vec<std::ops::Range<usize>> {
    let parts = parts.clamp(1, n.max(1));
    let base = n / parts;
    let extra = n % parts;
    let mut out = Vec::with_capacity(parts);
    let mut lo = 0;
    for p in 0..parts {
        let len = base + usize::from(p < extra);
        out.push(lo..lo + len);
        lo += len;
    }
    out
}

/// Adds `bias` to every `bias.len()`-wide row of `rows`, then applies `act`
/// (branch-free, so the loops vectorise: a conditional store here used to
/// cost more than the gemm before it).
pub fn bias_activation<T: Real>(rows: &mut [T], bias: &[T], act: Activation) {
    let (zero, slope) = (T::from_f64(0.0), act.negative_slope::<T>());
    for row in rows.chunks_exact_mut(bias.len()) {
        let pairs = row.iter_mut().zip(bias);
        match act {
            Activation::Identity => pairs.for_each(|(v, &b)| *v += b),
            // 0, not s·0: a NaN stays clamped to 0 as it always was.
            Activation::Relu => pairs.for_each(|(v, &b)| {
                let s = *v + b;
                *v = if s > zero { s } else { zero };
            }),
            Activation::LeakyRelu => pairs.for_each(|(v, &b)| {
                let s = *v + b;
                *v = if s > zero { s } else { s * slope };
            }),
        }
    }
}
