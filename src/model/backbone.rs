//! The sparse voxel 3D U-Net (MinkUNet14 shape, spec §2.2): a stem, four
//! stride-2 encoder stages with one residual block each, four transposed
//! decoder stages that concatenate the skip of the same stride, and a final
//! 1×1 convolution with bias to C_P.
//!
//! [`SparseGeometry`] voxelises all clouds of a batch at once (the batch index
//! is part of every voxel key) and builds each kernel map once: the stem and
//! every submanifold layer at a stride share one map, the down and up layers
//! between two strides share the other.

use std::sync::Arc;

use candle_core::{DType, Device, Result, Tensor};

use super::config::BackboneConfig;
use super::params::{Builder, ConvBn, Dense, Mode};
use super::sparse::{KernelMap, VoxelLevel, downsample, submanifold, unique_sites};
use crate::geometry::Point3;

/// Voxel levels and kernel maps of one batch.
pub struct SparseGeometry {
    /// Levels at tensor strides 1, 2, 4, 8, 16.
    pub levels: Vec<VoxelLevel>,
    /// The stem's map at stride 1 (k = stem kernel).
    pub stem: Arc<KernelMap>,
    /// 3×3×3 submanifold maps per level.
    pub sub: Vec<Arc<KernelMap>>,
    /// Down maps level l → l+1 (their transposes are the up maps).
    pub down: Vec<Arc<KernelMap>>,
    pub up: Vec<Arc<KernelMap>>,
    /// Finest-level voxel row of every input point, clouds concatenated.
    pub point_voxel: Vec<u32>,
    /// Start of each cloud's points in the concatenation (len = batch + 1).
    pub point_offsets: Vec<usize>,
}

impl SparseGeometry {
    /// Voxelises the clouds at `voxel_size` (floor, as MinkowskiEngine) and
    /// builds the kernel maps.
    pub fn build(clouds: &[&[Point3]], voxel_size: f32, stem_kernel: usize) -> Result<Self> {
        let mut entries = Vec::with_capacity(clouds.iter().map(|c| c.len()).sum());
        let mut point_offsets = vec![0];
        for (b, cloud) in clouds.iter().enumerate() {
            for p in cloud.iter() {
                let q = [p.x, p.y, p.z].map(|v| (v / voxel_size).floor());
                if q.iter().any(|v| !v.is_finite() || v.abs() > 1.0e5) {
                    candle_core::bail!("point {p:?} is not finite or too far for the voxel grid");
                }
                entries.push((b as u32, q.map(|v| v as i32)));
            }
            point_offsets.push(entries.len());
        }
        let (level0, point_voxel) = unique_sites(&entries)?;
        let mut levels = vec![level0];
        let mut down = Vec::new();
        for _ in 0..4 {
            let (coarse, map) = downsample(levels.last().expect("level 0 exists"))?;
            levels.push(coarse);
            down.push(map);
        }
        let up = down.iter().map(|m| Arc::new(m.transposed())).collect();
        let sub: Vec<Arc<KernelMap>> = levels.iter().map(|l| submanifold(l, 3)).collect();
        let stem = if stem_kernel == 3 {
            sub[0].clone()
        } else {
            submanifold(&levels[0], stem_kernel)
        };
        Ok(Self {
            levels,
            stem,
            sub,
            down,
            up,
            point_voxel,
            point_offsets,
        })
    }
}

/// conv3 → BN → ReLU → conv3 → BN, + skip (1×1 + BN when widths differ), ReLU.
#[derive(Clone, Debug)]
pub struct BasicBlock {
    pub conv1: ConvBn,
    pub conv2: ConvBn,
    pub skip: Option<ConvBn>,
}

impl BasicBlock {
    fn new(b: &Builder, cin: usize, cout: usize) -> Result<Self> {
        let skip = if cin != cout {
            Some(ConvBn::new(&b.pp("skip"), 1, cin, cout)?)
        } else {
            None
        };
        Ok(Self {
            conv1: ConvBn::new(&b.pp("conv1"), 27, cin, cout)?,
            conv2: ConvBn::new(&b.pp("conv2"), 27, cout, cout)?,
            skip,
        })
    }

    fn forward(&self, x: &Tensor, map: &Arc<KernelMap>, mode: Mode) -> Result<Tensor> {
        let h = self.conv1.forward(x, Some(map), mode, true)?;
        let h = self.conv2.forward(&h, Some(map), mode, false)?;
        let s = match &self.skip {
            Some(skip) => skip.forward(x, None, mode, false)?,
            None => x.clone(),
        };
        (h + s)?.relu()
    }

    fn refresh(&mut self) -> Result<()> {
        self.conv1.refresh()?;
        self.conv2.refresh()?;
        if let Some(s) = &mut self.skip {
            s.refresh()?;
        }
        Ok(())
    }
}

/// A stride change (down, or transposed up) followed by a residual block.
#[derive(Clone, Debug)]
pub struct Stage {
    pub resample: ConvBn,
    pub block: BasicBlock,
}

/// The U-Net.
#[derive(Clone, Debug)]
pub struct Backbone {
    pub stem: ConvBn,
    pub enc: Vec<Stage>,
    pub dec: Vec<Stage>,
    pub head: Dense,
    in_channels: usize,
}

impl Backbone {
    pub fn new(b: &Builder, cfg: &BackboneConfig) -> Result<Self> {
        let k0 = cfg.stem_kernel.pow(3);
        let stem = ConvBn::new(&b.pp("stem"), k0, cfg.in_channels, cfg.stem_channels)?;
        let mut enc = Vec::new();
        let mut c = cfg.stem_channels;
        let mut skip_channels = vec![c];
        for (l, &w) in cfg.encoder.iter().enumerate() {
            let s = b.pp(format!("enc{}", l + 1));
            enc.push(Stage {
                resample: ConvBn::new(&s.pp("down"), 8, c, c)?,
                block: BasicBlock::new(&s.pp("block"), c, w)?,
            });
            c = w;
            skip_channels.push(c);
        }
        let mut dec = Vec::new();
        for (l, &w) in cfg.decoder.iter().enumerate() {
            let s = b.pp(format!("dec{}", 4 - l));
            let skip = skip_channels[3 - l];
            dec.push(Stage {
                resample: ConvBn::new(&s.pp("up"), 8, c, w)?,
                block: BasicBlock::new(&s.pp("block"), w + skip, w)?,
            });
            c = w;
        }
        let head = Dense::new(&b.pp("head"), c, cfg.out_channels)?;
        Ok(Self {
            stem,
            enc,
            dec,
            head,
            in_channels: cfg.in_channels,
        })
    }

    /// Per finest-level voxel features `(V0, C_P)`.
    pub fn forward(&self, g: &SparseGeometry, mode: Mode, dtype: DType) -> Result<Tensor> {
        let x = Tensor::ones((g.levels[0].len(), self.in_channels), dtype, &Device::Cpu)?;
        let mut x = self.stem.forward(&x, Some(&g.stem), mode, true)?;
        let mut skips = vec![x.clone()];
        for (l, stage) in self.enc.iter().enumerate() {
            x = stage.resample.forward(&x, Some(&g.down[l]), mode, true)?;
            x = stage.block.forward(&x, &g.sub[l + 1], mode)?;
            skips.push(x.clone());
        }
        for (l, stage) in self.dec.iter().enumerate() {
            let level = 3 - l;
            x = stage.resample.forward(&x, Some(&g.up[level]), mode, true)?;
            x = Tensor::cat(&[&x, &skips[level]], 1)?;
            x = stage.block.forward(&x, &g.sub[level], mode)?;
        }
        self.head.forward(&x)
    }

    /// Recomputes every batch-norm fold.
    pub fn refresh(&mut self) -> Result<()> {
        self.stem.refresh()?;
        for s in self.enc.iter_mut().chain(self.dec.iter_mut()) {
            s.resample.refresh()?;
            s.block.refresh()?;
        }
        Ok(())
    }
}
