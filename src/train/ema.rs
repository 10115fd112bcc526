//! An exponential moving average (EMA) of the weights, kept beside them while
//! training.
//!
//! Training is batch 1, so the weights a checkpoint happens to catch are one
//! sample's update away from their neighbours: on 384 test views a run's AP
//! moves by up to 2 between checkpoints a few hundred steps apart. The average
//! `w̄ ← d·w̄ + (1 − d)·w` after every update spans the last ~1/(1 − d) steps,
//! a candidate to evaluate beside single checkpoints (in session 6 it did not
//! beat them; in session 12 it did, and the shipped weights are averages:
//! README). It never feeds back into training, so it
//! is not part of a run's identity: it lives in the checkpoint (`ema.<name>`),
//! and `occugrasp train --export --ema` writes it as a weight file. Every
//! parameter is averaged, batch-norm running statistics included.

use std::collections::BTreeMap;

use anyhow::Context;
use candle_core::{DType, Tensor, Var};

/// The averaged weights of a run, by parameter name (f32).
pub struct Ema {
    decay: f64,
    shadow: BTreeMap<String, Tensor>,
}

impl Ema {
    /// Starts the average at the current weights (a copy: an f32 `to_dtype`
    /// alone would share the variable's storage). Detached, as in `update`.
    pub fn new(vars: &BTreeMap<String, Var>, decay: f64) -> anyhow::Result<Self> {
        check_decay(decay)?;
        let shadow = vars
            .iter()
            .map(|(name, var)| {
                let weights = var.as_tensor().detach().to_dtype(DType::F32)?.copy()?;
                Ok((name.clone(), weights))
            })
            .collect::<anyhow::Result<_>>()?;
        Ok(Self { decay, shadow })
    }

    /// Continues a saved average; it must hold exactly the model's parameters,
    /// each with its shape.
    pub fn restore(
        vars: &BTreeMap<String, Var>,
        decay: f64,
        saved: BTreeMap<String, Tensor>,
    ) -> anyhow::Result<Self> {
        check_decay(decay)?;
        super::checkpoint::check_params(vars, &saved).context("the saved weight average")?;
        let shadow = saved
            .into_iter()
            .map(|(name, t)| Ok((name, t.to_dtype(DType::F32)?)))
            .collect::<anyhow::Result<_>>()?;
        Ok(Self { decay, shadow })
    }

    /// Folds the current weights into the average. The weights are read
    /// detached: arithmetic on a variable records its graph, and each new
    /// average would hold the one before it, every step's tensors alive
    /// (three copies of the weights a step, until the kernel kills it).
    pub fn update(&mut self, vars: &BTreeMap<String, Var>) -> anyhow::Result<()> {
        for (name, shadow) in &mut self.shadow {
            let var = vars
                .get(name)
                .with_context(|| format!("no parameter `{name}`"))?;
            let current = var.as_tensor().detach().to_dtype(DType::F32)?;
            *shadow = ((&*shadow * self.decay)? + (current * (1.0 - self.decay))?)?;
        }
        Ok(())
    }

    /// The averaged weights.
    pub fn weights(&self) -> &BTreeMap<String, Tensor> {
        &self.shadow
    }
}

fn check_decay(decay: f64) -> anyhow::Result<()> {
    anyhow::ensure!(
        decay > 0.0 && decay < 1.0,
        "EMA decay must lie in (0, 1), got {decay}"
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn vars(w: &[f32]) -> BTreeMap<String, Var> {
        let mut vars = BTreeMap::new();
        vars.insert(
            "w".into(),
            Var::from_slice(w, w.len(), &Device::Cpu).unwrap(),
        );
        vars
    }

    fn values(ema: &Ema) -> Vec<f32> {
        ema.weights()["w"].to_vec1::<f32>().unwrap()
    }

    #[test]
    fn the_average_moves_a_fraction_of_the_way_per_update() {
        let v = vars(&[1.0, -2.0]);
        let mut ema = Ema::new(&v, 0.75).unwrap();
        assert_eq!(values(&ema), vec![1.0, -2.0]);
        v["w"]
            .set(&Tensor::new(&[5.0f32, 2.0], &Device::Cpu).unwrap())
            .unwrap();
        ema.update(&v).unwrap();
        // 0.75·old + 0.25·new.
        assert_eq!(values(&ema), vec![2.0, -1.0]);
        ema.update(&v).unwrap();
        assert_eq!(values(&ema), vec![2.75, -0.25]);
    }

    #[test]
    fn the_average_keeps_no_graph_back_to_the_weights() {
        let v = vars(&[1.0, -2.0]);
        let mut ema = Ema::new(&v, 0.5).unwrap();
        assert!(!ema.weights()["w"].track_op());
        ema.update(&v).unwrap();
        assert!(
            !ema.weights()["w"].track_op(),
            "a tracked average chains every step's tensors"
        );
    }

    #[test]
    fn restore_needs_the_models_parameters_and_a_decay_below_one() {
        let v = vars(&[1.0, 2.0]);
        let good = Ema::new(&v, 0.9).unwrap().weights().clone();
        assert!(Ema::restore(&v, 0.9, good.clone()).is_ok());
        assert!(Ema::restore(&v, 1.0, good.clone()).is_err());
        assert!(Ema::new(&v, 0.0).is_err());
        let mut misshapen = good.clone();
        misshapen.insert(
            "w".into(),
            Tensor::zeros(3, DType::F32, &Device::Cpu).unwrap(),
        );
        assert!(Ema::restore(&v, 0.9, misshapen).is_err());
        let mut extra = good;
        extra.insert(
            "b".into(),
            Tensor::zeros(1, DType::F32, &Device::Cpu).unwrap(),
        );
        assert!(Ema::restore(&v, 0.9, extra).is_err());
        assert!(Ema::restore(&v, 0.9, BTreeMap::new()).is_err());
    }
}
