//! Helpers shared by the custom ops' tests.

use candle_core::{Device, Result, Tensor, Var};
use rand::Rng;

/// An f64 variable of `shape`, uniform in [-1, 1).
pub fn random_var(rng: &mut impl Rng, shape: &[usize]) -> Result<Var> {
    let v: Vec<f64> = (0..shape.iter().product())
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    Var::from_tensor(&Tensor::from_vec(v, shape, &Device::Cpu)?)
}

/// Largest absolute element difference of two f64 tensors.
pub fn max_diff(a: &Tensor, b: &Tensor) -> Result<f64> {
    (a - b)?.abs()?.max_all()?.to_scalar::<f64>()
}
