//! Model configuration: every size the network has, and the two presets.
//!
//! One code path; a preset only changes sizes.
//!
//! `paper` follows the paper and GSNet (spec §2, §6): MinkUNet14-shaped backbone
//! (stem k=5, encoder 32/64/128/256, decoder 192×4, C_P = 256), 1024 grasp
//! points, 300 views, cylinder r = 0.05 over [−0.01, 0.04], query voxels
//! v = 0.01, K = 3 groups of 64×64 planes, 6-layer plane ResNets with C_T = 128,
//! C_Q = 512 (= C_G 192 + C_P 256 + C_PE 64), 12 angles × 4 depths. The paper
//! leaves the set-abstraction counts/radii and MLP widths open; the values here
//! are PointNet++-style choices, documented on the fields.
//!
//! `cpu` keeps every stage but thins it, aiming at a 20,000-point forward
//! within 150 ms and a training step near 1.5 s on the 2-core development
//! machine (`cargo bench --bench model`; the README has the figures, which so
//! far were taken on a heavily loaded machine and do not yet show that bar):
//! stem k=3 (a 5³ stem alone is 125 offsets at the finest level), encoder
//! 16/24/32/48, decoder 32/24/24/24, C_P = 32; 256 grasp points (the query
//! voxel count, the largest cost multiplier, scales with them); K = 3 groups
//! of 32×32 planes with 16-channel encoders (the plane convolutions are the
//! largest cost per candle-notes §7); Ẽ1 16 wide, C_Q = C_G 32 + C_P 32 +
//! C_PE 16 = 80; shape encoder on 24 voxels per region (8/4/2/1 centres).

use serde::{Deserialize, Serialize};

/// Which network: the paper's full model or the GSNet-like ablation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// Local occupancy from multi-group tri-planes, occupancy-enhanced grasp head.
    Full,
    /// GSNet-like: grasp features cropped from observed points, no occupancy.
    NoOccupancy,
}

impl std::str::FromStr for Variant {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> anyhow::Result<Self> {
        match s {
            "full" => Ok(Self::Full),
            "no_occupancy" | "no-occupancy" => Ok(Self::NoOccupancy),
            other => anyhow::bail!("unknown variant `{other}` (expected full or no_occupancy)"),
        }
    }
}

impl std::fmt::Display for Variant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Full => "full",
            Self::NoOccupancy => "no_occupancy",
        })
    }
}

/// Sparse 3D U-Net sizes (MinkUNet14 shape, spec §2.2).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BackboneConfig {
    /// Voxel edge at the finest level (m).
    pub voxel_size: f32,
    /// Input feature channels (constant ones, as GSNet).
    pub in_channels: usize,
    /// Stem convolution width and kernel size (odd).
    pub stem_channels: usize,
    pub stem_kernel: usize,
    /// Block widths of the four encoder stages (strides 2, 4, 8, 16).
    pub encoder: [usize; 4],
    /// Block widths of the four decoder stages (strides 8, 4, 2, 1).
    pub decoder: [usize; 4],
    /// Per-point embedding width C_P.
    pub out_channels: usize,
}

/// One PointNet++ set-abstraction layer of the shape encoder, in gripper-frame
/// coordinates divided by the cylinder radius.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SetAbstraction {
    /// Centres kept (FPS); 1 with `radius` ≥ 2 groups everything.
    pub centres: usize,
    /// Ball radius (cylinder radii).
    pub radius: f32,
    /// Neighbours per centre (first hits in FPS order, padded with the first).
    pub neighbours: usize,
    /// Shared MLP widths.
    pub mlp: Vec<usize>,
}

/// All sizes of the network.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Config {
    /// Preset name this config came from (`paper`, `cpu`, `tiny`, or custom).
    pub preset: String,
    pub variant: Variant,
    /// Points per input cloud the presets are sized for (the service samples to it).
    pub num_points: usize,
    pub backbone: BackboneConfig,
    /// Graspness threshold of the graspable mask (spec §2.3).
    pub graspness_threshold: f32,
    /// Grasp points M per cloud.
    pub num_grasp_points: usize,
    /// Approach views (Fibonacci sphere).
    pub num_views: usize,
    /// Grasp cylinder radius and axial range along the approach (m).
    pub cylinder_radius: f32,
    pub cylinder_min: f32,
    pub cylinder_max: f32,
    /// Query voxel edge v (m).
    pub query_voxel_size: f32,
    /// Tri-plane groups K, plane resolution H = W.
    pub num_groups: usize,
    pub plane_resolution: usize,
    /// Plane encoder width; each encoder is a 6-layer ResNet ending at C_T.
    pub plane_channels: usize,
    pub triplane_channels: usize,
    /// Ẽ1 output (per group) and Ẽ2 output (C_G).
    pub group_channels: usize,
    pub global_channels: usize,
    /// Position embedding width C_PE of the local context.
    pub position_channels: usize,
    /// Hidden width of the occupancy decoder MLP.
    pub occupancy_hidden: usize,
    /// p(occupied) at or above which a query voxel counts as occupied.
    pub occupancy_threshold: f32,
    /// Occupied voxels per grasp region fed to the shape encoder.
    pub shape_points: usize,
    /// The four set-abstraction layers.
    pub set_abstraction: Vec<SetAbstraction>,
    /// Occupied voxels whose query features are max-pooled into the shape feature.
    pub key_points: usize,
    /// Hidden width of the refinement view head and of the grasp decoder.
    pub head_hidden: usize,
    /// `no_occupancy` crop: neighbours per cylinder and MLP widths (spec §2.5).
    pub crop_neighbours: usize,
    pub crop_mlp: Vec<usize>,
    /// Full variant only: the grasp decoder also reads that crop, beside the
    /// occupancy-enhanced shape feature (not in the paper: an experiment on
    /// whether the occupancy feature adds to GSNet's; README, session 7).
    /// Off in every preset; files written before it existed read as off.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub grasp_crop: bool,
    /// Full variant only: the last set-abstraction layer (one centre) is
    /// PointNet++'s group-all layer about the region's origin, the grasp
    /// point, so the shape feature knows where the shape lies in the gripper
    /// frame. Off, that layer centres on the first shape point and every
    /// coordinate the encoder sees is relative to a shape point: the shape
    /// feature is then blind to the grasp point's offset from the shape
    /// (README, session 8). Off in every preset so that older runs resume;
    /// files written before it existed read as off.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub group_all_at_origin: bool,
    /// The view, refinement and grasp heads have leaky-ReLU (0.1) hidden
    /// layers and zero-initialised output layers. Without it (He-normal
    /// output layers, ReLU), Adam first shrinks the heads' large random
    /// outputs by pushing every hidden unit negative; the units die and the
    /// view heads output their bias, one approach view for every grasp point
    /// (README, "The view heads were dead").
    /// Off in every preset so that older runs resume; files written before it
    /// existed read as off.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub live_heads: bool,
    /// Full variant only: the refined view scores are the first view scores
    /// (gradient stopped) plus the refinement head's output, so refinement
    /// starts from the first prediction instead of replacing it. Off in
    /// every preset; files written before it existed read as off.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub residual_refinement: bool,
    /// The grasp decoder's scores and widths get a correction per (angle,
    /// depth) bin from how the bin's gripper slab lies over the predicted
    /// occupancy ([`super::contact`]; not in the paper). In the
    /// `no_occupancy` variant the slab lies over the observed occupancy
    /// instead (a voxel is occupied where it holds a cloud point): the
    /// control that tells the features' gain from the occupancy's. Off in
    /// every preset; files written before it existed read as off.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub contact_features: bool,
    /// With `contact_features`: a second head corrects each
    /// angle's bins from the occupancy profile of its gripper slab, cell by
    /// 1 cm cell along the approach and across the closing axis
    /// ([`super::contact`]; not in the paper). Off in every preset; files
    /// written before it existed read as off.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub contact_profile: bool,
    /// In-plane angles and depths of the grasp decoder.
    pub num_angles: usize,
    pub num_depths: usize,
}

impl Config {
    /// The paper's sizes (spec §6, §2).
    pub fn paper() -> Self {
        Self {
            preset: "paper".into(),
            variant: Variant::Full,
            num_points: 20_000,
            backbone: BackboneConfig {
                voxel_size: 0.005,
                in_channels: 3,
                stem_channels: 32,
                stem_kernel: 5,
                encoder: [32, 64, 128, 256],
                decoder: [192, 192, 192, 192],
                out_channels: 256,
            },
            graspness_threshold: 0.1,
            num_grasp_points: 1024,
            num_views: 300,
            cylinder_radius: 0.05,
            cylinder_min: -0.01,
            cylinder_max: 0.04,
            query_voxel_size: 0.01,
            num_groups: 3,
            plane_resolution: 64,
            plane_channels: 128,
            triplane_channels: 128,
            group_channels: 128,
            global_channels: 192,
            position_channels: 64,
            occupancy_hidden: 256,
            occupancy_threshold: 0.5,
            shape_points: 64,
            set_abstraction: vec![
                SetAbstraction {
                    centres: 32,
                    radius: 0.25,
                    neighbours: 16,
                    mlp: vec![64, 64],
                },
                SetAbstraction {
                    centres: 16,
                    radius: 0.5,
                    neighbours: 16,
                    mlp: vec![128, 128],
                },
                SetAbstraction {
                    centres: 8,
                    radius: 1.0,
                    neighbours: 8,
                    mlp: vec![128, 256],
                },
                SetAbstraction {
                    centres: 1,
                    radius: 4.0,
                    neighbours: 8,
                    mlp: vec![256, 256],
                },
            ],
            key_points: 16,
            head_hidden: 256,
            crop_neighbours: 16,
            crop_mlp: vec![256, 256],
            grasp_crop: false,
            group_all_at_origin: false,
            live_heads: false,
            residual_refinement: false,
            contact_features: false,
            contact_profile: false,
            num_angles: 12,
            num_depths: 4,
        }
    }

    /// The CPU preset (sizes and reasons in the module docs).
    pub fn cpu() -> Self {
        Self {
            preset: "cpu".into(),
            backbone: BackboneConfig {
                voxel_size: 0.005,
                in_channels: 3,
                stem_channels: 16,
                stem_kernel: 3,
                encoder: [16, 24, 32, 48],
                decoder: [32, 24, 24, 24],
                out_channels: 32,
            },
            num_grasp_points: 256,
            plane_resolution: 32,
            plane_channels: 16,
            triplane_channels: 16,
            group_channels: 16,
            global_channels: 32,
            position_channels: 16,
            occupancy_hidden: 32,
            shape_points: 24,
            set_abstraction: vec![
                SetAbstraction {
                    centres: 8,
                    radius: 0.4,
                    neighbours: 8,
                    mlp: vec![16, 32],
                },
                SetAbstraction {
                    centres: 4,
                    radius: 0.8,
                    neighbours: 4,
                    mlp: vec![32, 32],
                },
                SetAbstraction {
                    centres: 2,
                    radius: 1.6,
                    neighbours: 2,
                    mlp: vec![32, 48],
                },
                SetAbstraction {
                    centres: 1,
                    radius: 4.0,
                    neighbours: 2,
                    mlp: vec![48, 64],
                },
            ],
            key_points: 8,
            head_hidden: 64,
            crop_neighbours: 16,
            crop_mlp: vec![64, 64],
            ..Self::paper()
        }
    }

    /// A very small config for unit tests and gradient checks.
    pub fn tiny() -> Self {
        Self {
            preset: "tiny".into(),
            num_points: 400,
            backbone: BackboneConfig {
                voxel_size: 0.01,
                in_channels: 3,
                stem_channels: 4,
                stem_kernel: 3,
                encoder: [4, 4, 6, 6],
                decoder: [6, 4, 4, 4],
                out_channels: 6,
            },
            num_grasp_points: 12,
            num_views: 300,
            plane_resolution: 8,
            plane_channels: 4,
            triplane_channels: 4,
            group_channels: 4,
            global_channels: 4,
            position_channels: 4,
            occupancy_hidden: 4,
            shape_points: 8,
            set_abstraction: vec![
                SetAbstraction {
                    centres: 4,
                    radius: 0.5,
                    neighbours: 4,
                    mlp: vec![4],
                },
                SetAbstraction {
                    centres: 2,
                    radius: 1.0,
                    neighbours: 2,
                    mlp: vec![4],
                },
                SetAbstraction {
                    centres: 2,
                    radius: 2.0,
                    neighbours: 2,
                    mlp: vec![4],
                },
                SetAbstraction {
                    centres: 1,
                    radius: 4.0,
                    neighbours: 2,
                    mlp: vec![6],
                },
            ],
            key_points: 2,
            head_hidden: 6,
            crop_neighbours: 4,
            crop_mlp: vec![6],
            ..Self::cpu()
        }
    }

    /// A preset by name.
    pub fn preset(name: &str) -> anyhow::Result<Self> {
        match name {
            "paper" => Ok(Self::paper()),
            "cpu" => Ok(Self::cpu()),
            "tiny" => Ok(Self::tiny()),
            other => anyhow::bail!("unknown preset `{other}` (expected paper, cpu or tiny)"),
        }
    }

    /// The same sizes with another variant.
    pub fn with_variant(mut self, variant: Variant) -> Self {
        self.variant = variant;
        self
    }

    /// Width of a query feature, C_Q = C_G + C_P + C_PE.
    pub fn query_channels(&self) -> usize {
        self.global_channels + self.backbone.out_channels + self.position_channels
    }

    /// Width of the set-abstraction output.
    pub fn shape_encoder_channels(&self) -> usize {
        self.set_abstraction
            .last()
            .and_then(|l| l.mlp.last().copied())
            .unwrap_or(0)
    }

    /// Width of the crop feature (spec §2.5).
    pub fn crop_channels(&self) -> usize {
        *self.crop_mlp.last().unwrap_or(&0)
    }

    /// Width of the full variant's occupancy-enhanced shape feature (what the
    /// refinement view head reads).
    pub fn shape_feature_channels(&self) -> usize {
        self.shape_encoder_channels() + self.query_channels()
    }

    /// Whether the network crops GSNet's feature among the grasp points.
    pub fn uses_crop(&self) -> bool {
        self.variant == Variant::NoOccupancy || self.grasp_crop
    }

    /// Width of the feature the grasp decoder reads, per variant.
    pub fn grasp_feature_channels(&self) -> usize {
        match self.variant {
            Variant::Full if self.grasp_crop => {
                self.shape_feature_channels() + self.crop_channels()
            }
            Variant::Full => self.shape_feature_channels(),
            Variant::NoOccupancy => self.crop_channels(),
        }
    }

    /// Checks the sizes are usable (clear errors instead of shape panics later).
    pub fn validate(&self) -> anyhow::Result<()> {
        let b = &self.backbone;
        anyhow::ensure!(
            b.voxel_size > 0.0 && self.query_voxel_size > 0.0,
            "voxel sizes must be positive"
        );
        anyhow::ensure!(b.stem_kernel % 2 == 1, "stem_kernel must be odd");
        anyhow::ensure!(
            self.num_grasp_points > 0,
            "num_grasp_points must be positive"
        );
        anyhow::ensure!(
            self.num_views > 0 && self.num_angles > 0 && self.num_depths > 0,
            "empty head"
        );
        anyhow::ensure!(
            self.num_groups > 0 && self.plane_resolution > 1,
            "need ≥ 1 group and planes ≥ 2 cells"
        );
        anyhow::ensure!(
            self.set_abstraction.len() == 4,
            "the shape encoder has 4 set-abstraction layers"
        );
        anyhow::ensure!(
            self.set_abstraction
                .iter()
                .all(|l| l.centres > 0 && l.neighbours > 0 && !l.mlp.is_empty()),
            "set-abstraction layers need centres, neighbours and an MLP"
        );
        anyhow::ensure!(
            self.shape_points > 0 && self.key_points > 0,
            "shape_points and key_points must be positive"
        );
        anyhow::ensure!(
            !self.crop_mlp.is_empty() && self.crop_neighbours > 0,
            "empty no_occupancy crop"
        );
        anyhow::ensure!(
            !self.grasp_crop || self.variant == Variant::Full,
            "grasp_crop adds the crop to the full variant's feature; no_occupancy always uses it"
        );
        anyhow::ensure!(
            !self.group_all_at_origin
                || (self.variant == Variant::Full
                    && self.set_abstraction.last().is_some_and(|l| l.centres == 1)),
            "group_all_at_origin needs the full variant's shape encoder with one centre in its last layer"
        );
        anyhow::ensure!(
            !self.residual_refinement || self.variant == Variant::Full,
            "residual_refinement refines the full variant's views; no_occupancy has no refinement"
        );
        anyhow::ensure!(
            !self.contact_profile || self.contact_features,
            "contact_profile reads the grid of contact_features, which is off"
        );
        anyhow::ensure!(
            self.cylinder_min < self.cylinder_max && self.cylinder_radius > 0.0,
            "bad cylinder"
        );
        Ok(())
    }
}
