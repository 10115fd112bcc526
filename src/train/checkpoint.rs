//! Training checkpoints: everything a run needs to continue exactly where it
//! stopped, in one safetensors file written atomically.
//!
//! Layout of the file:
//! - `param.<name>`: every model parameter (f32, batch-norm running
//!   statistics included), named as the model names them;
//! - `adam.m.<name>`, `adam.v.<name>`: the optimizer moments (f32);
//! - `ema.<name>`: the moving average of every parameter (f32), when the run
//!   keeps one ([`super::ema`]);
//! - `meta`: a u8 tensor holding [`CheckpointMeta`] as JSON (step, epoch,
//!   RNG state, optimizer step counts, run settings, wall time).
//!
//! The file is written to `<path>.tmp`, flushed to disk, then renamed over
//! `<path>` (and the directory synced), so a run killed at any moment leaves
//! either the previous checkpoint or the new one, never a torn file.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::path::Path;

use anyhow::Context;
use candle_core::{DType, Device, Tensor, Var};
use rand_chacha::ChaCha8Rng;

use super::adam::{Adam, Moments};
use super::ema::Ema;

/// Format tag stored in the metadata.
pub const FORMAT: &str = "occugrasp-checkpoint/1";
const PARAM: &str = "param.";
const MOMENT_M: &str = "adam.m.";
const MOMENT_V: &str = "adam.v.";
const EMA: &str = "ema.";
const META: &str = "meta";

/// The exact position of a ChaCha8 stream (seed, stream id, word offset).
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct RngState {
    /// The 32-byte key, hex.
    pub seed: String,
    pub stream: u64,
    /// Word position, decimal (a u128).
    pub word_pos: String,
}

impl RngState {
    pub fn capture(rng: &ChaCha8Rng) -> Self {
        let seed = rng.get_seed().iter().map(|b| format!("{b:02x}")).collect();
        Self {
            seed,
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos().to_string(),
        }
    }

    pub fn restore(&self) -> anyhow::Result<ChaCha8Rng> {
        use rand::SeedableRng;
        anyhow::ensure!(self.seed.len() == 64, "RNG seed must be 64 hex digits");
        let mut seed = [0u8; 32];
        for (i, byte) in seed.iter_mut().enumerate() {
            *byte = u8::from_str_radix(&self.seed[2 * i..2 * i + 2], 16)
                .context("RNG seed is not hex")?;
        }
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(
            self.word_pos
                .parse()
                .context("RNG word position is not a number")?,
        );
        Ok(rng)
    }
}

/// Everything in a checkpoint besides tensors.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CheckpointMeta {
    pub format: String,
    /// Optimizer steps completed.
    pub step: u64,
    /// The training RNG (view sampling, query voxel sampling) after `step`.
    pub rng: RngState,
    /// Per-parameter Adam update counts.
    pub adam_steps: BTreeMap<String, u64>,
    /// Wall time spent training so far, over every stretch (s).
    pub wall_seconds: f64,
    /// The run's settings (model config, data, seed, schedule), as the
    /// trainer wrote them; a resumed run checks they match.
    pub run: serde_json::Value,
}

/// A loaded checkpoint.
pub struct Checkpoint {
    pub meta: CheckpointMeta,
    pub params: BTreeMap<String, Tensor>,
    pub moments: BTreeMap<String, Moments>,
    /// The moving average of the weights (empty when the run kept none).
    pub ema: BTreeMap<String, Tensor>,
}

/// Writes a checkpoint of `vars`, `adam` and `ema` atomically to `path`.
pub fn save(
    path: &Path,
    vars: &BTreeMap<String, Var>,
    adam: &Adam,
    ema: Option<&Ema>,
    meta: &CheckpointMeta,
) -> anyhow::Result<()> {
    let mut tensors: HashMap<String, Tensor> = HashMap::new();
    for (name, var) in vars {
        tensors.insert(
            format!("{PARAM}{name}"),
            var.as_tensor().to_dtype(DType::F32)?,
        );
    }
    for (name, moments) in adam.state() {
        let shape = vars
            .get(name)
            .map(|v| v.shape().clone())
            .with_context(|| format!("no parameter `{name}`"))?;
        tensors.insert(
            format!("{MOMENT_M}{name}"),
            Tensor::from_slice(&moments.m, &shape, &Device::Cpu)?,
        );
        tensors.insert(
            format!("{MOMENT_V}{name}"),
            Tensor::from_slice(&moments.v, &shape, &Device::Cpu)?,
        );
    }
    for (name, average) in ema.map(Ema::weights).into_iter().flatten() {
        tensors.insert(format!("{EMA}{name}"), average.clone());
    }
    let json = serde_json::to_vec(meta)?;
    let len = json.len();
    tensors.insert(META.to_string(), Tensor::from_vec(json, len, &Device::Cpu)?);
    write_atomically(path, |tmp| {
        Ok(candle_core::safetensors::save(&tensors, tmp)?)
    })
}

/// Runs `write` on `<path>.tmp`, syncs it, renames it to `path` and syncs the
/// directory.
pub fn write_atomically(
    path: &Path,
    write: impl FnOnce(&Path) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut tmp_name = path
        .file_name()
        .context("checkpoint path has no file name")?
        .to_os_string();
    tmp_name.push(".tmp");
    let tmp = dir.join(tmp_name);
    write(&tmp).with_context(|| format!("writing {}", tmp.display()))?;
    File::open(&tmp)?.sync_all()?;
    std::fs::rename(&tmp, path)
        .with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))?;
    File::open(dir)?.sync_all()?;
    Ok(())
}

/// Reads a checkpoint written by [`save`].
pub fn load(path: &Path) -> anyhow::Result<Checkpoint> {
    let tensors: HashMap<String, Tensor> = candle_core::safetensors::load(path, &Device::Cpu)
        .with_context(|| format!("reading checkpoint {}", path.display()))?;
    let meta = tensors
        .get(META)
        .with_context(|| format!("{} has no `meta` entry", path.display()))?;
    let meta: CheckpointMeta =
        serde_json::from_slice(&meta.to_vec1::<u8>()?).context("checkpoint metadata")?;
    anyhow::ensure!(
        meta.format == FORMAT,
        "checkpoint format `{}`, expected `{FORMAT}`",
        meta.format
    );
    let mut params = BTreeMap::new();
    let mut m = BTreeMap::new();
    let mut v = BTreeMap::new();
    let mut ema = BTreeMap::new();
    for (key, tensor) in tensors {
        if let Some(name) = key.strip_prefix(PARAM) {
            params.insert(name.to_string(), tensor);
        } else if let Some(name) = key.strip_prefix(MOMENT_M) {
            m.insert(name.to_string(), tensor.flatten_all()?.to_vec1::<f32>()?);
        } else if let Some(name) = key.strip_prefix(MOMENT_V) {
            v.insert(name.to_string(), tensor.flatten_all()?.to_vec1::<f32>()?);
        } else if let Some(name) = key.strip_prefix(EMA) {
            ema.insert(name.to_string(), tensor);
        }
    }
    let mut moments = BTreeMap::new();
    for (name, m) in m {
        let v = v
            .remove(&name)
            .with_context(|| format!("checkpoint has adam.m but no adam.v for `{name}`"))?;
        let steps = *meta
            .adam_steps
            .get(&name)
            .with_context(|| format!("no Adam step count for `{name}`"))?;
        moments.insert(name, Moments { m, v, steps });
    }
    Ok(Checkpoint {
        meta,
        params,
        moments,
        ema,
    })
}

/// Warm start into a model with parameters `saved` lacks (a config flag that
/// adds a head): each new parameter keeps its initial value, with fresh
/// optimizer moments and, where the run keeps one, an average at that value.
/// Returns their names; the rest must still match (see [`check_params`]).
pub fn add_new_params(
    saved: &mut Checkpoint,
    vars: &BTreeMap<String, Var>,
) -> anyhow::Result<Vec<String>> {
    let mut new = Vec::new();
    for (name, var) in vars {
        if saved.params.contains_key(name) {
            continue;
        }
        let value = var.as_tensor().detach().to_dtype(DType::F32)?.copy()?;
        let zeros = vec![0.0f32; value.elem_count()];
        saved.moments.insert(
            name.clone(),
            Moments {
                m: zeros.clone(),
                v: zeros,
                steps: 0,
            },
        );
        if !saved.ema.is_empty() {
            saved.ema.insert(name.clone(), value.clone());
        }
        saved.params.insert(name.clone(), value);
        new.push(name.clone());
    }
    Ok(new)
}

/// Copies saved values into the model's parameters (see [`check_params`]).
pub fn restore_params(
    vars: &BTreeMap<String, Var>,
    saved: &BTreeMap<String, Tensor>,
) -> anyhow::Result<()> {
    check_params(vars, saved)?;
    for (name, var) in vars {
        var.set(&saved[name].to_dtype(var.dtype())?)?;
    }
    Ok(())
}

/// Every parameter must be in `saved` with its exact shape, and nothing else
/// may be.
pub fn check_params(
    vars: &BTreeMap<String, Var>,
    saved: &BTreeMap<String, Tensor>,
) -> anyhow::Result<()> {
    for (name, var) in vars {
        let value = saved
            .get(name)
            .with_context(|| format!("checkpoint lacks parameter `{name}`"))?;
        anyhow::ensure!(
            value.dims() == var.dims(),
            "parameter `{name}`: checkpoint shape {:?}, model {:?}",
            value.dims(),
            var.dims()
        );
    }
    let unknown: Vec<_> = saved.keys().filter(|k| !vars.contains_key(*k)).collect();
    anyhow::ensure!(
        unknown.is_empty(),
        "checkpoint has parameters the model lacks: {unknown:?}"
    );
    Ok(())
}

/// Step counts of the optimizer, for [`CheckpointMeta::adam_steps`].
pub fn adam_steps(adam: &Adam) -> BTreeMap<String, u64> {
    adam.state()
        .iter()
        .map(|(k, m)| (k.clone(), m.steps))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::adam::AdamParams;
    use rand::{Rng, SeedableRng};

    fn make_vars() -> BTreeMap<String, Var> {
        let mut vars = BTreeMap::new();
        vars.insert(
            "a.weight".into(),
            Var::from_slice(&[1.0f32, 2.0, 3.0, 4.0], (2, 2), &Device::Cpu).unwrap(),
        );
        vars.insert(
            "b.bias".into(),
            Var::from_slice(&[0.5f32], 1, &Device::Cpu).unwrap(),
        );
        vars
    }

    fn temp_dir(name: &str) -> std::path::PathBuf {
        let dir =
            std::env::temp_dir().join(format!("occugrasp-ckpt-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn rng_state_round_trips_mid_stream() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        rng.set_stream(3);
        for _ in 0..13 {
            rng.random::<u32>();
        }
        let mut restored = RngState::capture(&rng).restore().unwrap();
        let a: Vec<u64> = (0..8).map(|_| rng.random()).collect();
        let b: Vec<u64> = (0..8).map(|_| restored.random()).collect();
        assert_eq!(a, b);
    }

    #[test]
    fn save_then_load_restores_params_moments_and_meta() {
        let vars = make_vars();
        let mut adam = Adam::new(&vars, AdamParams::default()).unwrap();
        let loss = vars["a.weight"]
            .as_tensor()
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap();
        adam.step(&loss.backward().unwrap()).unwrap();
        let meta = CheckpointMeta {
            format: FORMAT.into(),
            step: 1,
            rng: RngState::capture(&ChaCha8Rng::seed_from_u64(1)),
            adam_steps: adam_steps(&adam),
            wall_seconds: 2.5,
            run: serde_json::json!({"seed": 1}),
        };
        let dir = temp_dir("roundtrip");
        let path = dir.join("last.safetensors");
        let mut ema = Ema::new(&vars, 0.5).unwrap();
        ema.update(&vars).unwrap();
        save(&path, &vars, &adam, Some(&ema), &meta).unwrap();
        assert!(!dir.join("last.safetensors.tmp").exists());

        let loaded = load(&path).unwrap();
        assert_eq!(loaded.meta, meta);
        let fresh = make_vars();
        restore_params(&fresh, &loaded.params).unwrap();
        for (name, var) in &vars {
            assert_eq!(
                var.as_tensor()
                    .flatten_all()
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap(),
                fresh[name]
                    .as_tensor()
                    .flatten_all()
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap()
            );
        }
        assert_eq!(&loaded.moments, adam.state());
        assert_eq!(loaded.ema.len(), vars.len());
        for (name, average) in ema.weights() {
            assert_eq!(
                loaded.ema[name]
                    .flatten_all()
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap(),
                average.flatten_all().unwrap().to_vec1::<f32>().unwrap()
            );
        }
        // Without an average, none is stored.
        save(&path, &vars, &adam, None, &meta).unwrap();
        assert!(load(&path).unwrap().ema.is_empty());
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn restore_params_rejects_missing_or_misshapen_parameters() {
        let vars = make_vars();
        let mut saved: BTreeMap<String, Tensor> = vars
            .iter()
            .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
            .collect();
        saved.insert(
            "b.bias".into(),
            Tensor::zeros(2, DType::F32, &Device::Cpu).unwrap(),
        );
        assert!(restore_params(&vars, &saved).is_err());
        saved.remove("b.bias");
        assert!(restore_params(&vars, &saved).is_err());
    }

    #[test]
    fn a_failed_write_leaves_the_previous_file() {
        let dir = temp_dir("atomic");
        let path = dir.join("f.bin");
        write_atomically(&path, |p| Ok(std::fs::write(p, b"old")?)).unwrap();
        let result = write_atomically(&path, |p| {
            std::fs::write(p, b"half")?;
            anyhow::bail!("killed mid-write")
        });
        assert!(result.is_err());
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        std::fs::remove_dir_all(dir).unwrap();
    }
}
