//! Helpers shared by the custom ops' tests.

use candle_core::{Device, Result, Tensor, Var};
use rand::{Rng, SeedableRng};

/// An f64 tensor of `shape`, uniform in [-1, 1): seeded, unlike candle's
/// `Tensor::randn` on the CPU.
pub fn random_tensor(rng: &mut impl Rng, shape: &[usize]) -> Result<Tensor> {
    let v: Vec<f64> = (0..shape.iter().product())
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    Tensor::from_vec(v, shape, &Device::Cpu)
}

/// An f64 variable of `shape`, uniform in [-1, 1).
pub fn random_var(rng: &mut impl Rng, shape: &[usize]) -> Result<Var> {
    Var::from_tensor(&random_tensor(rng, shape)?)
}

/// Largest absolute element difference of two f64 tensors.
pub fn max_diff(a: &Tensor, b: &Tensor) -> Result<f64> {
    (a - b)?.abs()?.max_all()?.to_scalar::<f64>()
}

/// Asserts that `analytic` is the gradient of the scalar function `f` at
/// `at`: central finite differences (step 1e-6) at every `stride`-th element
/// must agree within `tolerance`. `name` labels a failure.
pub fn assert_gradient_of(
    name: &str,
    f: impl Fn(&[f64]) -> f64,
    at: &[f64],
    analytic: &[f64],
    stride: usize,
    tolerance: f64,
) {
    assert_eq!(at.len(), analytic.len(), "{name}: gradient length");
    let eps = 1e-6;
    let mut moved = at.to_vec();
    for i in (0..at.len()).step_by(stride) {
        moved[i] = at[i] + eps;
        let up = f(&moved);
        moved[i] = at[i] - eps;
        let down = f(&moved);
        moved[i] = at[i];
        let fd = (up - down) / (2.0 * eps);
        assert!(
            (fd - analytic[i]).abs() < tolerance,
            "{name}[{i}]: finite difference {fd} vs analytic {}",
            analytic[i]
        );
    }
}

/// Checks the backward of `loss` (a scalar function of `args`) against
/// central finite differences at every element of every argument
/// ([`assert_gradient_of`]).
pub fn check_finite_differences(
    args: &[&Var],
    tolerance: f64,
    loss: impl Fn(&[Tensor]) -> Result<Tensor>,
) -> Result<()> {
    let tensors: Vec<Tensor> = args.iter().map(|v| v.as_tensor().clone()).collect();
    let grads = loss(&tensors)?.backward()?;
    for (which, var) in args.iter().enumerate() {
        let grad = grads.get(var).expect("a gradient for every argument");
        let analytic = grad.flatten_all()?.to_vec1::<f64>()?;
        let base = var.as_tensor().flatten_all()?.to_vec1::<f64>()?;
        let at = |v: &[f64]| -> f64 {
            let mut moved = tensors.clone();
            moved[which] = Tensor::from_slice(v, var.shape(), &Device::Cpu).unwrap();
            loss(&moved).unwrap().to_scalar::<f64>().unwrap()
        };
        assert_gradient_of(&format!("arg {which}"), at, &base, &analytic, 1, tolerance);
    }
    Ok(())
}

/// Asserts that a fused op's output `ours` equals the composed-ops
/// `reference` (within 1e-12) and that both have the same gradients (within
/// 1e-10) with respect to every var in `vars`, under a seeded random
/// upstream gradient.
pub fn assert_same_values_and_gradients(
    ours: &Tensor,
    reference: &Tensor,
    vars: &[&Var],
) -> Result<()> {
    let diff = max_diff(ours, reference)?;
    assert!(diff < 1e-12, "values differ by {diff}");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let g = random_var(&mut rng, ours.dims())?.as_tensor().clone();
    let go = (ours * &g)?.sum_all()?.backward()?;
    let gr = (reference * &g)?.sum_all()?.backward()?;
    for (i, v) in vars.iter().enumerate() {
        let d = max_diff(go.get(v).unwrap(), gr.get(v).unwrap())?;
        assert!(d < 1e-10, "gradient of var {i} differs by {d}");
    }
    Ok(())
}
