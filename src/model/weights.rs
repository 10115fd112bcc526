//! Weight files: safetensors with one tensor per parameter, named by module
//! path, and the config as JSON in the header metadata (`occugrasp.config`),
//! so a file alone rebuilds its network. Loading checks every expected tensor
//! (name, shape, dtype) and fails naming the first mismatch, or the first
//! tensor the network does not have; f16 and bf16 storage is accepted and
//! converted.

use std::collections::HashMap;
use std::path::Path;

use anyhow::Context;
use candle_core::safetensors::Load;
use candle_core::{DType, Device};
use safetensors::{Dtype, SafeTensors};

use super::config::Config;
use super::net::GraspNet;

const CONFIG_KEY: &str = "occugrasp.config";
const FORMAT_KEY: &str = "occugrasp.format";
const FORMAT: &str = "1";

impl GraspNet {
    /// Writes every parameter and running statistic, in the model dtype.
    pub fn save(&self, path: impl AsRef<Path>) -> anyhow::Result<()> {
        let path = path.as_ref();
        let mut meta = HashMap::new();
        meta.insert(
            CONFIG_KEY.to_string(),
            serde_json::to_string(self.config())?,
        );
        meta.insert(FORMAT_KEY.to_string(), FORMAT.to_string());
        let tensors: Vec<(String, candle_core::Tensor)> = self
            .vars()
            .iter()
            .map(|(n, v)| (n.clone(), v.as_tensor().clone()))
            .collect();
        safetensors::serialize_to_file(tensors, Some(meta), path)
            .with_context(|| format!("writing weights to {}", path.display()))
    }

    /// Reads a weight file written by [`GraspNet::save`] (or converted to
    /// f16/bf16), into an f32 network.
    pub fn load(path: impl AsRef<Path>) -> anyhow::Result<Self> {
        let path = path.as_ref();
        let bytes =
            std::fs::read(path).with_context(|| format!("reading weights {}", path.display()))?;
        Self::from_safetensors(&bytes)
            .with_context(|| format!("loading weights {}", path.display()))
    }

    /// The config stored in a weight file's header.
    pub fn read_config(path: impl AsRef<Path>) -> anyhow::Result<Config> {
        let bytes = std::fs::read(path.as_ref())
            .with_context(|| format!("reading {}", path.as_ref().display()))?;
        config_of(&bytes)
    }

    /// Parses weights from safetensors bytes.
    pub fn from_safetensors(bytes: &[u8]) -> anyhow::Result<Self> {
        let config = config_of(bytes)?;
        let mut net = GraspNet::new(config, 0)?;
        let file = SafeTensors::deserialize(bytes).context("not a safetensors file")?;
        let mut found: HashMap<String, safetensors::tensor::TensorView<'_>> =
            file.tensors().into_iter().collect();
        for (name, var) in net.vars() {
            let view = found
                .remove(name)
                .with_context(|| format!("missing tensor `{name}`"))?;
            let expected = var.as_tensor().dims();
            if !matches!(view.dtype(), Dtype::F32 | Dtype::F16 | Dtype::BF16) {
                anyhow::bail!(
                    "tensor `{name}` has dtype {:?}, expected F32 (or F16/BF16)",
                    view.dtype()
                );
            }
            if view.shape() != expected {
                anyhow::bail!(
                    "tensor `{name}` has shape {:?}, expected {expected:?}",
                    view.shape()
                );
            }
            let t = view
                .load(&Device::Cpu)
                .with_context(|| format!("decoding tensor `{name}`"))?;
            var.set(&t.to_dtype(DType::F32)?)?;
        }
        if let Some(extra) = found.keys().min() {
            anyhow::bail!("unexpected tensor `{extra}` (not part of this network)");
        }
        net.refresh_inference_weights()?;
        Ok(net)
    }

    /// The element-wise mean of networks of one config (every parameter and
    /// batch-norm running statistic), in `dtype`. Averaging late snapshots of
    /// one training run (stochastic weight averaging, Izmailov et al. 2018)
    /// smooths the step-to-step noise of its weights.
    pub fn average(nets: &[GraspNet], dtype: DType) -> anyhow::Result<Self> {
        let first = nets.first().context("no network to average")?;
        for (i, other) in nets.iter().enumerate().skip(1) {
            anyhow::ensure!(
                other.config() == first.config(),
                "network {i} has another config than network 0"
            );
        }
        let mut mean = GraspNet::new_with_dtype(first.config().clone(), 0, dtype)?;
        for (name, var) in mean.vars() {
            let mut sum = first.vars()[name].as_tensor().to_dtype(DType::F64)?;
            for other in &nets[1..] {
                sum = (sum + other.vars()[name].as_tensor().to_dtype(DType::F64)?)?;
            }
            var.set(&(sum / nets.len() as f64)?.to_dtype(dtype)?)?;
        }
        mean.refresh_inference_weights()?;
        Ok(mean)
    }
}

fn config_of(bytes: &[u8]) -> anyhow::Result<Config> {
    let (_, meta) = SafeTensors::read_metadata(bytes).context("not a safetensors file")?;
    let meta = meta
        .metadata()
        .as_ref()
        .context("no metadata: not an occugrasp weight file")?;
    let json = meta
        .get(CONFIG_KEY)
        .with_context(|| format!("no `{CONFIG_KEY}` metadata: not an occugrasp weight file"))?;
    let config: Config = serde_json::from_str(json).context("bad config metadata")?;
    config.validate()?;
    Ok(config)
}
