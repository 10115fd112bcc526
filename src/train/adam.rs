//! Adam (Kingma & Ba) over named parameters, with its state exposed so a
//! checkpoint can hold it and a resumed run continues bit for bit.
//!
//! candle-nn's `AdamW` keeps its moments private, so it cannot be saved; this
//! is the same update (PyTorch `Adam`, no weight decay, per-parameter step
//! count for the bias correction) computed in plain Rust on the f32 buffers,
//! which also avoids a dozen single-threaded candle temporaries per tensor.
//! Parameters that get no gradient in a step (batch-norm running statistics,
//! or a head a step did not use) are left alone and do not advance their step.

use std::collections::BTreeMap;

use anyhow::Context;
use candle_core::backprop::GradStore;
use candle_core::{DType, Device, Tensor, Var};

/// Adam hyper-parameters (GSNet: lr 1e-3, β = (0.9, 0.999)).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AdamParams {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
}

impl Default for AdamParams {
    fn default() -> Self {
        Self {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// First and second moments of one parameter and its update count.
#[derive(Clone, Debug, PartialEq)]
pub struct Moments {
    pub m: Vec<f32>,
    pub v: Vec<f32>,
    pub steps: u64,
}

/// The optimizer: the parameters it updates and their moments, by name.
pub struct Adam {
    pub params: AdamParams,
    vars: BTreeMap<String, Var>,
    state: BTreeMap<String, Moments>,
    /// `(prefix, factor)`: parameters whose name starts with `prefix` step
    /// at `factor × lr` (the first match; none: `lr`).
    lr_scales: Vec<(String, f64)>,
}

impl Adam {
    /// Adam over every f32 parameter in `vars`, all moments zero.
    pub fn new(vars: &BTreeMap<String, Var>, params: AdamParams) -> anyhow::Result<Self> {
        let mut trained = BTreeMap::new();
        let mut state = BTreeMap::new();
        for (name, var) in vars {
            anyhow::ensure!(
                var.dtype() == DType::F32,
                "parameter `{name}` is {:?}; training needs f32",
                var.dtype()
            );
            let n = var.elem_count();
            trained.insert(name.clone(), var.clone());
            state.insert(
                name.clone(),
                Moments {
                    m: vec![0.0; n],
                    v: vec![0.0; n],
                    steps: 0,
                },
            );
        }
        Ok(Self {
            params,
            vars: trained,
            state,
            lr_scales: Vec::new(),
        })
    }

    /// Scales the lr of the parameters under each name prefix (e.g. a head
    /// new to a warm-started run, which starts far from its optimum while
    /// the rest of the network sits at the decayed lr's).
    pub fn set_lr_scales(&mut self, scales: &[(String, f64)]) {
        self.lr_scales = scales.to_vec();
    }

    fn lr_scale(&self, name: &str) -> f64 {
        self.lr_scales
            .iter()
            .find(|(prefix, _)| name.starts_with(prefix.as_str()))
            .map_or(1.0, |&(_, factor)| factor)
    }

    /// One update from the gradients of a backward pass. Returns how many
    /// parameters had a gradient.
    pub fn step(&mut self, grads: &GradStore) -> anyhow::Result<usize> {
        let AdamParams {
            lr,
            beta1,
            beta2,
            eps,
        } = self.params;
        let mut updated = 0;
        for (name, var) in &self.vars {
            let Some(grad) = grads.get(var.as_tensor()) else {
                continue;
            };
            let scale = self.lr_scale(name);
            let moments = self.state.get_mut(name).expect("state holds every var");
            let grad = grad.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?;
            let mut theta = var.as_tensor().flatten_all()?.to_vec1::<f32>()?;
            moments.steps += 1;
            let correction1 = 1.0 - beta1.powi(moments.steps as i32);
            let correction2 = 1.0 - beta2.powi(moments.steps as i32);
            let step_size = (lr * scale / correction1) as f32;
            let correction2_sqrt = correction2.sqrt() as f32;
            let (b1, b2, eps) = (beta1 as f32, beta2 as f32, eps as f32);
            for (((t, m), v), g) in theta
                .iter_mut()
                .zip(&mut moments.m)
                .zip(&mut moments.v)
                .zip(&grad)
            {
                *m = b1 * *m + (1.0 - b1) * g;
                *v = b2 * *v + (1.0 - b2) * g * g;
                *t -= step_size * *m / (v.sqrt() / correction2_sqrt + eps);
            }
            var.set(&Tensor::from_vec(theta, var.shape(), &Device::Cpu)?)?;
            updated += 1;
        }
        Ok(updated)
    }

    /// The moments, by parameter name.
    pub fn state(&self) -> &BTreeMap<String, Moments> {
        &self.state
    }

    /// Replaces the moments with saved ones; every parameter must be present
    /// with its exact size.
    pub fn load_state(&mut self, mut saved: BTreeMap<String, Moments>) -> anyhow::Result<()> {
        for (name, moments) in &mut self.state {
            let s = saved
                .remove(name)
                .with_context(|| format!("optimizer state lacks `{name}`"))?;
            anyhow::ensure!(
                s.m.len() == moments.m.len() && s.v.len() == moments.v.len(),
                "optimizer state of `{name}` has {} values, the parameter {}",
                s.m.len(),
                moments.m.len()
            );
            *moments = s;
        }
        anyhow::ensure!(
            saved.is_empty(),
            "optimizer state has unknown parameters: {:?}",
            saved.keys().collect::<Vec<_>>()
        );
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quadratic_vars() -> BTreeMap<String, Var> {
        let mut vars = BTreeMap::new();
        vars.insert(
            "w".to_string(),
            Var::from_slice(&[1.0f32, -2.0, 3.0], 3, &Device::Cpu).unwrap(),
        );
        vars.insert(
            "unused".to_string(),
            Var::from_slice(&[5.0f32], 1, &Device::Cpu).unwrap(),
        );
        vars
    }

    fn loss(vars: &BTreeMap<String, Var>) -> Tensor {
        // Σ (w − c)², minimum at c.
        let c = Tensor::from_slice(&[0.5f32, 0.25, -1.0], 3, &Device::Cpu).unwrap();
        (vars["w"].as_tensor() - c)
            .unwrap()
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap()
    }

    #[test]
    fn first_step_moves_each_weight_by_lr_against_the_gradient_sign() {
        let vars = quadratic_vars();
        let mut adam = Adam::new(
            &vars,
            AdamParams {
                lr: 0.1,
                ..AdamParams::default()
            },
        )
        .unwrap();
        let updated = adam.step(&loss(&vars).backward().unwrap()).unwrap();
        assert_eq!(updated, 1, "the var without a gradient is skipped");
        let w = vars["w"].as_tensor().to_vec1::<f32>().unwrap();
        // Bias-corrected first step: Δ = −lr·sign(g) (up to eps).
        for (got, want) in w.iter().zip([0.9f32, -1.9, 2.9]) {
            assert!((got - want).abs() < 1e-5, "{got} vs {want}");
        }
        assert_eq!(
            vars["unused"].as_tensor().to_vec1::<f32>().unwrap(),
            vec![5.0]
        );
        assert_eq!(adam.state()["unused"].steps, 0);
    }

    #[test]
    fn a_scaled_prefix_steps_at_its_factor_times_the_lr() {
        let vars = quadratic_vars();
        let params = AdamParams {
            lr: 0.1,
            ..AdamParams::default()
        };
        let mut adam = Adam::new(&vars, params).unwrap();
        adam.set_lr_scales(&[("x".into(), 7.0), ("w".into(), 2.0), ("w".into(), 9.0)]);
        adam.step(&loss(&vars).backward().unwrap()).unwrap();
        let w = vars["w"].as_tensor().to_vec1::<f32>().unwrap();
        // First match wins: Δ = −2·lr·sign(g).
        for (got, want) in w.iter().zip([0.8f32, -1.8, 2.8]) {
            assert!((got - want).abs() < 1e-5, "{got} vs {want}");
        }
    }

    #[test]
    fn converges_on_a_quadratic() {
        let vars = quadratic_vars();
        let mut adam = Adam::new(
            &vars,
            AdamParams {
                lr: 0.05,
                ..AdamParams::default()
            },
        )
        .unwrap();
        for _ in 0..600 {
            adam.step(&loss(&vars).backward().unwrap()).unwrap();
        }
        let final_loss = loss(&vars).to_scalar::<f32>().unwrap();
        assert!(final_loss < 1e-4, "loss {final_loss}");
    }

    #[test]
    fn restored_state_continues_exactly() {
        let params = AdamParams {
            lr: 0.05,
            ..AdamParams::default()
        };
        let vars = quadratic_vars();
        let mut adam = Adam::new(&vars, params).unwrap();
        for _ in 0..5 {
            adam.step(&loss(&vars).backward().unwrap()).unwrap();
        }
        // A fresh optimizer on copies of the weights, given the saved state.
        let copy: BTreeMap<String, Var> = vars
            .iter()
            .map(|(k, v)| {
                (
                    k.clone(),
                    Var::from_tensor(&v.as_tensor().copy().unwrap()).unwrap(),
                )
            })
            .collect();
        let mut resumed = Adam::new(&copy, params).unwrap();
        resumed.load_state(adam.state().clone()).unwrap();
        for _ in 0..5 {
            adam.step(&loss(&vars).backward().unwrap()).unwrap();
            resumed.step(&loss(&copy).backward().unwrap()).unwrap();
        }
        assert_eq!(
            vars["w"].as_tensor().to_vec1::<f32>().unwrap(),
            copy["w"].as_tensor().to_vec1::<f32>().unwrap()
        );
    }

    #[test]
    fn load_state_rejects_mismatched_state() {
        let vars = quadratic_vars();
        let mut adam = Adam::new(&vars, AdamParams::default()).unwrap();
        let mut bad = adam.state().clone();
        bad.get_mut("w").unwrap().m.pop();
        assert!(adam.load_state(bad).is_err());
        let mut missing = adam.state().clone();
        missing.remove("w");
        assert!(adam.load_state(missing).is_err());
    }
}
