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

/// Checks the backward of `loss` (a scalar function of `args`) against
/// central finite differences (step 1e-6) at every element of every
/// argument: each pair must agree within `tolerance`.
pub fn check_finite_differences(
    args: &[&Var],
    tolerance: f64,
    loss: impl Fn(&[Tensor]) -> Result<Tensor>,
) -> Result<()> {
    let tensors: Vec<Tensor> = args.iter().map(|v| v.as_tensor().clone()).collect();
    let grads = loss(&tensors)?.backward()?;
    let eps = 1e-6;
    for (which, var) in args.iter().enumerate() {
        let grad = grads.get(var).expect("a gradient for every argument");
        let analytic = grad.flatten_all()?.to_vec1::<f64>()?;
        let base = var.as_tensor().flatten_all()?.to_vec1::<f64>()?;
        for i in 0..base.len() {
            let at = |delta: f64| -> Result<f64> {
                let mut v = base.clone();
                v[i] += delta;
                let mut moved = tensors.clone();
                moved[which] = Tensor::from_vec(v, var.shape(), &Device::Cpu)?;
                loss(&moved)?.to_scalar::<f64>()
            };
            let fd = (at(eps)? - at(-eps)?) / (2.0 * eps);
            assert!(
                (fd - analytic[i]).abs() < tolerance,
                "arg {which}[{i}]: {fd} vs {}",
                analytic[i]
            );
        }
    }
    Ok(())
}
