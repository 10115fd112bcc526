//! Parameters: a named store of candle `Var`s with seeded initialisation, and
//! the small layers every block is made of (dense, batch norm, convolution +
//! batch norm with the fold used at inference).
//!
//! Names follow the module path (`backbone.enc1.block.conv1.weight`), which is
//! also the safetensors key. Initialisation draws from one ChaCha8 stream in
//! construction order, so `GraspNet::new(config, seed)` is reproducible.

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::rc::Rc;
use std::sync::Arc;

use candle_core::{DType, Device, Result, Tensor, Var};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

use super::kernels::Activation;
use super::linear::linear;
use super::plane_conv::plane_conv;
use super::sparse::{KernelMap, sparse_conv};

/// Training (batch statistics, raw weights, differentiable) or inference
/// (running statistics folded into the weights).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    Train,
    Infer,
}

/// The batch-norm momentum of the running statistics (PyTorch's default).
const BN_MOMENTUM: f64 = 0.1;
const BN_EPS: f64 = 1e-5;

struct StoreInner {
    vars: BTreeMap<String, Var>,
    rng: rand_chacha::ChaCha8Rng,
    dtype: DType,
}

/// Creates named parameters under a prefix; clones share one store.
#[derive(Clone)]
pub struct Builder {
    inner: Rc<RefCell<StoreInner>>,
    prefix: String,
}

impl Builder {
    /// A fresh store whose initial values come from `seed`.
    pub fn new(seed: u64, dtype: DType) -> Self {
        let inner = StoreInner {
            vars: BTreeMap::new(),
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(seed),
            dtype,
        };
        Self {
            inner: Rc::new(RefCell::new(inner)),
            prefix: String::new(),
        }
    }

    /// A child builder for sub-module `name`.
    pub fn pp(&self, name: impl std::fmt::Display) -> Self {
        let prefix = if self.prefix.is_empty() {
            name.to_string()
        } else {
            format!("{}.{name}", self.prefix)
        };
        Self {
            inner: self.inner.clone(),
            prefix,
        }
    }

    fn insert(&self, name: &str, values: Vec<f64>, shape: &[usize]) -> Result<Tensor> {
        let mut inner = self.inner.borrow_mut();
        let t = Tensor::from_vec(values, shape, &Device::Cpu)?.to_dtype(inner.dtype)?;
        let var = Var::from_tensor(&t)?;
        let full = self.pp(name).prefix;
        let out = var.as_tensor().clone();
        if inner.vars.insert(full.clone(), var).is_some() {
            candle_core::bail!("parameter `{full}` defined twice");
        }
        Ok(out)
    }

    /// He-normal weights, std = sqrt(2 / fan_in).
    pub fn he(&self, name: &str, shape: &[usize], fan_in: usize) -> Result<Tensor> {
        let std = (2.0 / fan_in.max(1) as f64).sqrt();
        let n: usize = shape.iter().product();
        let values = {
            let mut inner = self.inner.borrow_mut();
            let dist = Normal::new(0.0, std).map_err(|e| candle_core::Error::Msg(e.to_string()))?;
            (0..n).map(|_| dist.sample(&mut inner.rng)).collect()
        };
        self.insert(name, values, shape)
    }

    /// A constant-filled parameter.
    pub fn constant(&self, name: &str, shape: &[usize], value: f64) -> Result<Tensor> {
        self.insert(name, vec![value; shape.iter().product()], shape)
    }

    /// The `Var` just created under `name` (for running statistics).
    fn var(&self, name: &str) -> Var {
        self.inner.borrow().vars[&self.pp(name).prefix].clone()
    }

    /// Every parameter created so far, by full name.
    pub fn into_vars(self) -> BTreeMap<String, Var> {
        self.inner.borrow().vars.clone()
    }
}

/// `y = x·W + b` with `W` stored `(in, out)`.
#[derive(Clone, Debug)]
pub struct Dense {
    pub weight: Tensor,
    pub bias: Tensor,
}

impl Dense {
    pub fn new(b: &Builder, cin: usize, cout: usize) -> Result<Self> {
        Ok(Self {
            weight: b.he("weight", &[cin, cout], cin)?,
            bias: b.constant("bias", &[cout], 0.0)?,
        })
    }

    /// All-zero weights and bias: a head's output layer with
    /// `Config::live_heads`, which starts at 0 instead of a large random
    /// output that Adam would first shrink by pushing the hidden units dead.
    pub fn zeroed(b: &Builder, cin: usize, cout: usize) -> Result<Self> {
        Ok(Self {
            weight: b.constant("weight", &[cin, cout], 0.0)?,
            bias: b.constant("bias", &[cout], 0.0)?,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        linear(x, &self.weight, &self.bias, Activation::Identity)
    }

    /// `activation(x·W + b)`, fused.
    pub fn forward_with(&self, x: &Tensor, activation: Activation) -> Result<Tensor> {
        linear(x, &self.weight, &self.bias, activation)
    }

    /// Input and output widths.
    pub fn dims(&self) -> (usize, usize) {
        let d = self.weight.dims();
        (d[0], d[1])
    }
}

/// A stack of dense layers with an activation (ReLU, or leaky ReLU in a live
/// head) after every layer (`relu_last`) or every layer but the last.
#[derive(Clone, Debug)]
pub struct Mlp {
    pub layers: Vec<Dense>,
    relu_last: bool,
    hidden: Activation,
}

impl Mlp {
    pub fn new(b: &Builder, cin: usize, widths: &[usize], relu_last: bool) -> Result<Self> {
        Self::build(b, cin, widths, relu_last, Activation::Relu, false)
    }

    /// An output head (no activation after the last layer). `live`
    /// (`Config::live_heads`): leaky-ReLU hidden layers and a zeroed output
    /// layer, so no hidden unit can die and the head's output starts at 0.
    pub fn head(b: &Builder, cin: usize, widths: &[usize], live: bool) -> Result<Self> {
        Self::build(b, cin, widths, false, Activation::head_hidden(live), live)
    }

    fn build(
        b: &Builder,
        cin: usize,
        widths: &[usize],
        relu_last: bool,
        hidden: Activation,
        zero_last: bool,
    ) -> Result<Self> {
        let mut layers = Vec::with_capacity(widths.len());
        let mut c = cin;
        for (i, &w) in widths.iter().enumerate() {
            layers.push(if zero_last && i + 1 == widths.len() {
                Dense::zeroed(&b.pp(i), c, w)?
            } else {
                Dense::new(&b.pp(i), c, w)?
            });
            c = w;
        }
        Ok(Self {
            layers,
            relu_last,
            hidden,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_from(x, 0)
    }

    /// Applies layers `start..` to `x` (the output of layer `start − 1`,
    /// activation included), for callers that evaluate the first layers in
    /// a factored form.
    pub fn forward_from(&self, x: &Tensor, start: usize) -> Result<Tensor> {
        let mut x = x.clone();
        for (i, layer) in self.layers.iter().enumerate().skip(start) {
            let act = if self.relu_last || i + 1 < self.layers.len() {
                self.hidden
            } else {
                Activation::Identity
            };
            x = layer.forward_with(&x, act)?;
        }
        Ok(x)
    }
}

/// Batch norm over rows of a `(n, C)` tensor.
#[derive(Clone, Debug)]
pub struct BatchNorm {
    pub weight: Tensor,
    pub bias: Tensor,
    running_mean: Var,
    running_var: Var,
}

impl BatchNorm {
    pub fn new(b: &Builder, c: usize) -> Result<Self> {
        let weight = b.constant("weight", &[c], 1.0)?;
        let bias = b.constant("bias", &[c], 0.0)?;
        b.constant("running_mean", &[c], 0.0)?;
        b.constant("running_var", &[c], 1.0)?;
        Ok(Self {
            weight,
            bias,
            running_mean: b.var("running_mean"),
            running_var: b.var("running_var"),
        })
    }

    /// Training forward: normalise with the batch statistics and update the
    /// running ones (the only state a forward changes, and only in training).
    pub fn forward_train(&self, x: &Tensor) -> Result<Tensor> {
        let n = x.dim(0)?;
        let mean = x.mean_keepdim(0)?;
        let centred = x.broadcast_sub(&mean)?;
        let var = centred.sqr()?.mean_keepdim(0)?;
        let y = centred.broadcast_div(&(var.clone() + BN_EPS)?.sqrt()?)?;
        let unbiased = (var.detach() * (n as f64 / (n.max(2) - 1) as f64))?.squeeze(0)?;
        let rm = ((self.running_mean.as_tensor() * (1.0 - BN_MOMENTUM))?
            + (mean.detach().squeeze(0)? * BN_MOMENTUM)?)?;
        let rv =
            ((self.running_var.as_tensor() * (1.0 - BN_MOMENTUM))? + (unbiased * BN_MOMENTUM)?)?;
        self.running_mean.set(&rm)?;
        self.running_var.set(&rv)?;
        y.broadcast_mul(&self.weight)?.broadcast_add(&self.bias)
    }

    /// Per-channel (scale, shift) so that `bn(x) = x·scale + shift` with the
    /// running statistics.
    pub fn affine(&self) -> Result<(Tensor, Tensor)> {
        let scale = self
            .weight
            .broadcast_div(&(self.running_var.as_tensor() + BN_EPS)?.sqrt()?)?;
        let shift = (&self.bias - self.running_mean.as_tensor().mul(&scale)?)?;
        Ok((scale.detach(), shift.detach()))
    }
}

/// A sparse convolution (`K` offsets; `K = 1` is a per-voxel linear map) with
/// batch norm, and its fold `(W·scale, shift)` for inference.
#[derive(Clone, Debug)]
pub struct ConvBn {
    pub weight: Tensor,
    pub bn: BatchNorm,
    folded: (Tensor, Tensor),
}

impl ConvBn {
    pub fn new(b: &Builder, k: usize, cin: usize, cout: usize) -> Result<Self> {
        let weight = b.he("weight", &[k, cin, cout], k * cin)?;
        let bn = BatchNorm::new(&b.pp("bn"), cout)?;
        let folded = Self::fold(&weight, &bn)?;
        Ok(Self { weight, bn, folded })
    }

    fn fold(weight: &Tensor, bn: &BatchNorm) -> Result<(Tensor, Tensor)> {
        let (scale, shift) = bn.affine()?;
        Ok((weight.detach().broadcast_mul(&scale)?.contiguous()?, shift))
    }

    /// Recomputes the inference fold from the current parameter values.
    pub fn refresh(&mut self) -> Result<()> {
        self.folded = Self::fold(&self.weight, &self.bn)?;
        Ok(())
    }

    /// Convolution (via `map`, or a plain matmul when `map` is `None` and
    /// `K = 1`) followed by batch norm, then ReLU when `relu`.
    pub fn forward(
        &self,
        x: &Tensor,
        map: Option<&Arc<KernelMap>>,
        mode: Mode,
        relu: bool,
    ) -> Result<Tensor> {
        let conv = |x: &Tensor, w: &Tensor| -> Result<Tensor> {
            match map {
                Some(map) => sparse_conv(x, w, map),
                None => x.matmul(&w.squeeze(0)?),
            }
        };
        let y = match mode {
            Mode::Train => self.bn.forward_train(&conv(x, &self.weight)?)?,
            Mode::Infer => conv(x, &self.folded.0)?.broadcast_add(&self.folded.1)?,
        };
        if relu { y.relu() } else { Ok(y) }
    }
}

/// A 2D convolution with bias on channels-last planes `(N, H, W, C)` (same
/// padding, stride 1), one fused op ([`plane_conv`]).
#[derive(Clone, Debug)]
pub struct Conv2d {
    pub weight: Tensor,
    pub bias: Tensor,
}

impl Conv2d {
    pub fn new(b: &Builder, cin: usize, cout: usize, k: usize) -> Result<Self> {
        Ok(Self {
            weight: b.he("weight", &[cout, cin, k, k], cin * k * k)?,
            bias: b.constant("bias", &[cout], 0.0)?,
        })
    }

    /// `conv(x) + b`, then ReLU when `relu`.
    pub fn forward(&self, x: &Tensor, relu: bool) -> Result<Tensor> {
        plane_conv(x, &self.weight, &self.bias, relu)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The gradient a head's first layer gets when every hidden unit is off
    /// (pre-activation < 0): none through a ReLU, so such units stay dead;
    /// some through the live heads' leaky ReLU, so they can come back.
    fn first_layer_gradient_with_every_unit_off(live: bool) -> Result<f32> {
        let b = Builder::new(1, DType::F32);
        let head = Mlp::head(&b, 3, &[4, 2], live)?;
        let vars = b.into_vars();
        vars["0.bias"].set(&Tensor::full(-100f32, 4, &Device::Cpu)?)?;
        vars["1.weight"].set(&Tensor::ones((4, 2), DType::F32, &Device::Cpu)?)?;
        let x = Tensor::new(&[[0.1f32, -0.2, 0.3], [0.5, 0.4, -0.1]], &Device::Cpu)?;
        let grads = head.forward(&x)?.sum_all()?.backward()?;
        let g = grads.get(vars["0.weight"].as_tensor()).expect("a gradient");
        g.abs()?.max_all()?.to_scalar::<f32>()
    }

    #[test]
    fn live_heads_pass_gradient_to_units_that_are_off() -> Result<()> {
        assert_eq!(first_layer_gradient_with_every_unit_off(false)?, 0.0);
        assert!(first_layer_gradient_with_every_unit_off(true)? > 0.0);
        Ok(())
    }
}
