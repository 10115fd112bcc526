//! `GraspNet`: the whole network, its inference entry and the two-stage
//! training forward.
//!
//! Inference, per batch (every step is per cloud or per row, so a cloud's
//! result does not depend on what else is in the batch):
//! 1. backbone: voxelise (5 mm), sparse U-Net → per-voxel C_P embedding; each
//!    point takes its voxel's embedding.
//! 2. graspable: objectness (2 logits) + graspness per point; mask =
//!    argmax objectness = 1 ∧ graspness > 0.1; M grasp points by
//!    [`select_grasp_points`].
//! 3. view: 300 view scores; embedding ← embedding + hidden (GSNet);
//!    approach = −view[argmax].
//! 4. (full) local region → tri-plane → occupancy of every query voxel →
//!    shape feature at the predicted direction → refined view (with
//!    `residual_refinement`: first view scores + a correction) → shape
//!    feature at the refined direction → grasp decoder.
//!    (no_occupancy) crop among grasp points → grasp decoder.
//!    (full with `contact_features`) + each bin's correction from its
//!    gripper slab over the occupancy ([`super::contact`]); with
//!    `contact_profile` + each angle's from the slab's profile.
//! 5. read-out ([`Readout`]): each grasp point's best bins of 12 angles ×
//!    4 depths (the paper: the arg-max only, spec §2.7), scores weighted by
//!    the point's graspness by default.
//!
//! The view, refinement and grasp heads are `hidden → output` MLPs; with
//! `Config::live_heads` their hidden layers are leaky and their output
//! layers start at zero, which keeps them from dying in training.
//!
//! Training runs the same code in [`Mode::Train`] (batch-norm batch
//! statistics, no folding) split where GSNet's training needs the labels:
//! [`GraspNet::forward_stage1`] ends at the view scores; the caller picks each
//! grasp point's crop rotation from the labels; [`GraspNet::forward_stage2`]
//! returns the occupancy logits of the caller's query voxels, the refined view
//! scores and the grasp scores/widths, all differentiable.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Instant;

use anyhow::Context;
use candle_core::{D, DType, Device, Tensor, Var};
use rand::{Rng, SeedableRng};

use super::backbone::{Backbone, SparseGeometry};
use super::config::{Config, Variant};
use super::contact;
use super::gather_add::gather_add;
use super::kernels::Activation;
use super::linear::linear;
use super::output::{Inference, Occupancy, Readout};
use super::params::{Builder, Dense, Mlp, Mode};
use super::region::{Cylinder, QueryVoxels, nearest_points};
use super::scatter_max::group_max;
use super::shape::{ShapeEncoder, ShapeSelection, crop_grasp_points, select_shape_points};
use super::sparse::MAX_BATCH;
use super::triplane::{EncodedPlanes, TriPlane};
use crate::geometry::fps::farthest_point_sampling;
use crate::geometry::{Matrix3, Point3, Vector3};
use crate::grasp::views::{fibonacci_view, rotation_from_approach};
use crate::grasp::{GRASP_HEIGHT, Grasp, MAX_WIDTH};

/// Grasp points of one cloud (indices into it). Rule, deterministic in `seed`:
/// - graspable ≥ M: FPS over the graspable points from a seeded start;
/// - otherwise all graspable points (FPS order), then the other points by
///   descending graspness (ties: lower index), and if the cloud has fewer
///   than M points the list repeats from its start.
///
/// Never fails for a non-empty cloud; an empty cloud gives an empty list.
pub fn select_grasp_points(
    points: &[Point3],
    graspable: &[bool],
    graspness: &[f32],
    m: usize,
    seed: u64,
) -> Vec<u32> {
    let candidates: Vec<u32> = (0..points.len() as u32)
        .filter(|&i| graspable[i as usize])
        .collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let start = if candidates.is_empty() {
        0
    } else {
        rng.random_range(0..candidates.len())
    };
    let mut chosen = farthest_point_sampling(points, &candidates, m, start);
    if chosen.len() < m {
        let mut rest: Vec<u32> = (0..points.len() as u32)
            .filter(|&i| !graspable[i as usize])
            .collect();
        rest.sort_by(|&a, &b| {
            graspness[b as usize]
                .total_cmp(&graspness[a as usize])
                .then(a.cmp(&b))
        });
        rest.truncate(m - chosen.len());
        chosen.extend(rest);
        let base = chosen.len();
        if base == 0 {
            return chosen;
        }
        for j in 0..m.saturating_sub(base) {
            chosen.push(chosen[j % base]);
        }
    }
    chosen
}

/// Wall time per named stage, in execution order.
pub struct StageTimer {
    pub stages: Vec<(&'static str, f64)>,
    clock: Instant,
}

impl StageTimer {
    pub fn new() -> Self {
        Self {
            stages: Vec::new(),
            clock: Instant::now(),
        }
    }

    /// Ends the current stage under `name` and starts the next.
    pub fn lap(&mut self, name: &'static str) {
        self.stages
            .push((name, self.clock.elapsed().as_secs_f64() * 1e3));
        self.clock = Instant::now();
    }
}

impl Default for StageTimer {
    fn default() -> Self {
        Self::new()
    }
}

/// What stage 1 of the training forward (and inference) computes.
pub struct Stage1 {
    pub geometry: SparseGeometry,
    /// Per finest voxel, `(V0, C_P)`.
    pub voxel_features: Tensor,
    /// Per point (clouds concatenated): objectness logits `(N, 2)` and graspness `(N)`.
    pub objectness: Tensor,
    pub graspness: Tensor,
    /// Grasp points per cloud: indices into the cloud and positions.
    pub grasp_indices: Vec<Vec<u32>>,
    pub grasp_points: Vec<Vec<Point3>>,
    /// Predicted graspness of each grasp point, clouds concatenated `(B·M)`.
    pub grasp_graspness: Vec<f32>,
    /// Grasp-point embeddings after the view head's residual, `(B·M, C_P)`.
    pub grasp_features: Tensor,
    /// View scores `(B·M, V)`.
    pub view_scores: Tensor,
}

/// The parts of the query features f = f_G ⊕ f_seed ⊕ f_PE of all query
/// voxels, kept apart (see `query_features`).
pub struct QueryFeatures {
    /// f_G `(Q, C_G)`.
    pub global: Tensor,
    /// f_PE `(Q, C_PE)`.
    pub position: Tensor,
    /// Row of each query's nearest grasp point in the grasp features, `(Q)`.
    pub nearest: Tensor,
}

impl QueryFeatures {
    /// The full query features `(n, C_Q)` of query rows `idx`.
    pub fn rows(&self, grasp_features: &Tensor, idx: &Tensor) -> candle_core::Result<Tensor> {
        let seed = grasp_features.index_select(&self.nearest.index_select(idx, 0)?, 0)?;
        Tensor::cat(
            &[
                &self.global.index_select(idx, 0)?,
                &seed,
                &self.position.index_select(idx, 0)?,
            ],
            1,
        )
    }
}

/// What stage 2 returns.
pub struct Stage2 {
    /// Occupancy logits of the query voxels, clouds concatenated `(Q)` (full only).
    pub occupancy_logits: Option<Tensor>,
    /// The occupancy the grasp features read: the logits' sigmoid, or the
    /// given occupancy (full only).
    pub occupancy: Option<Vec<f32>>,
    /// Refined view scores `(B·M, V)` (full only).
    pub refined_view_scores: Option<Tensor>,
    /// Grasp scores and raw widths (10× metres), `(B·M, A, D)` each.
    pub grasp_scores: Tensor,
    pub grasp_widths: Tensor,
    /// The rotations the grasp decoder's features were cropped at, `B·M`.
    pub rotations: Vec<Matrix3>,
}

/// What the full variant's occupancy branch hands the grasp decoder.
struct OccupancyBranch {
    /// Shape features at the refined rotations `(B·M, C_S + C_Q)`.
    feature: Tensor,
    /// Occupancy logits of the query voxels `(Q)`.
    logits: Tensor,
    /// Refined view scores `(B·M, V)`.
    refined_scores: Tensor,
    /// The refined rotations, `B·M`.
    rotations: Vec<Matrix3>,
    /// The occupancy the shape features read (predicted or given), `Q`.
    probability: Vec<f32>,
}

/// Hidden width of the contact head (`Config::contact_features`).
const CONTACT_HIDDEN: usize = 32;
/// Hidden width of the profile head's two layers (`Config::contact_profile`).
const PROFILE_HIDDEN: usize = 64;

/// The occupancy (1 / 0 per centre) of cloud `b`'s query voxels, given to
/// [`GraspNet::infer_given_occupancy`] in place of the prediction.
pub type GivenOccupancy<'a> = &'a dyn Fn(usize, &[Point3]) -> Vec<f32>;

/// The network.
#[derive(Clone)]
pub struct GraspNet {
    config: Config,
    dtype: DType,
    vars: BTreeMap<String, Var>,
    backbone: Backbone,
    graspable: Dense,
    view_hidden: Dense,
    view_out: Dense,
    triplane: Option<TriPlane>,
    position: Option<Mlp>,
    occupancy: Option<Mlp>,
    shape: Option<ShapeEncoder>,
    refine: Option<Mlp>,
    crop: Option<Mlp>,
    grasp: Mlp,
    contact: Option<Mlp>,
    contact_profile: Option<Mlp>,
    views: Vec<Vector3>,
    readout: Readout,
}

impl std::fmt::Debug for GraspNet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GraspNet")
            .field("config", &self.config)
            .field("parameters", &self.parameter_count())
            .finish()
    }
}

impl GraspNet {
    /// A freshly initialised f32 network (weights from `seed`).
    pub fn new(config: Config, seed: u64) -> anyhow::Result<Self> {
        Self::new_with_dtype(config, seed, DType::F32)
    }

    /// Same, in `dtype` (f64 for gradient checks).
    pub fn new_with_dtype(config: Config, seed: u64, dtype: DType) -> anyhow::Result<Self> {
        config.validate()?;
        let root = Builder::new(seed, dtype);
        let c = &config;
        let cp = c.backbone.out_channels;
        let backbone = Backbone::new(&root.pp("backbone"), &c.backbone)?;
        let graspable = Dense::new(&root.pp("graspable"), cp, 3)?;
        let view_hidden = Dense::new(&root.pp("view.hidden"), cp, cp)?;
        let view_out = if c.live_heads {
            Dense::zeroed(&root.pp("view.out"), cp, c.num_views)?
        } else {
            Dense::new(&root.pp("view.out"), cp, c.num_views)?
        };
        let grasp_out = 2 * c.num_angles * c.num_depths;
        let (mut triplane, mut position, mut occupancy, mut shape, mut refine, mut crop) =
            (None, None, None, None, None, None);
        if c.variant == Variant::Full {
            triplane = Some(TriPlane::new(&root.pp("triplane"), c)?);
            let pe = c.position_channels;
            position = Some(Mlp::new(
                &root.pp("occupancy.position"),
                9,
                &[pe, pe],
                true,
            )?);
            occupancy = Some(Mlp::new(
                &root.pp("occupancy.decoder"),
                c.query_channels(),
                &[c.occupancy_hidden, 1],
                false,
            )?);
            shape = Some(ShapeEncoder::new(
                &root.pp("shape"),
                &c.set_abstraction,
                c.group_all_at_origin,
            )?);
            refine = Some(Mlp::head(
                &root.pp("refine"),
                c.shape_feature_channels(),
                &[c.head_hidden, c.num_views],
                c.live_heads,
            )?);
        }
        if c.uses_crop() {
            crop = Some(Mlp::new(&root.pp("crop"), 3 + cp, &c.crop_mlp, true)?);
        }
        let grasp = Mlp::head(
            &root.pp("grasp"),
            c.grasp_feature_channels(),
            &[c.head_hidden, grasp_out],
            c.live_heads,
        )?;
        // Built last, so the other tensors start as they do without it; its
        // output starts at zero, so a warm start begins at the same model.
        let contact = if c.contact_features {
            Some(Mlp::head(
                &root.pp("contact"),
                contact::FEATURES,
                &[CONTACT_HIDDEN, 2],
                true,
            )?)
        } else {
            None
        };
        // Per angle: its profile → (score, width) corrections of its depths.
        let contact_profile = if c.contact_profile {
            Some(Mlp::head(
                &root.pp("contact_profile"),
                contact::profile_len(&Self::cylinder_of(c)),
                &[PROFILE_HIDDEN, PROFILE_HIDDEN, 2 * c.num_depths],
                true,
            )?)
        } else {
            None
        };
        let views = (0..c.num_views)
            .map(|i| fibonacci_view(i, c.num_views))
            .collect();
        let vars = root.into_vars();
        Ok(Self {
            config,
            dtype,
            vars,
            backbone,
            graspable,
            view_hidden,
            view_out,
            triplane,
            position,
            occupancy,
            shape,
            refine,
            crop,
            grasp,
            contact,
            contact_profile,
            views,
            readout: Readout::default(),
        })
    }

    /// Sets the read-out of [`Self::infer`] (the weights are untouched).
    /// More candidates per point than the head has bins read out every bin.
    pub fn with_readout(mut self, readout: Readout) -> anyhow::Result<Self> {
        anyhow::ensure!(
            readout.candidates_per_point >= 1,
            "candidates per point must be at least 1"
        );
        self.readout = readout;
        Ok(self)
    }

    /// The same network with the contact heads' output layers zeroed: what
    /// it grasps without their correction (a diagnostic, `occugrasp eval
    /// --zero-contact-head`).
    pub fn without_contact_correction(self) -> anyhow::Result<Self> {
        anyhow::ensure!(
            self.contact.is_some(),
            "the network has no contact head (contact_features is off)"
        );
        let heads = [
            ("contact", &self.contact),
            ("contact_profile", &self.contact_profile),
        ];
        for (prefix, head) in heads {
            let Some(head) = head else { continue };
            let last = head.layers.len() - 1;
            for part in ["weight", "bias"] {
                let name = format!("{prefix}.{last}.{part}");
                let var = self
                    .vars
                    .get(&name)
                    .with_context(|| format!("no `{name}`"))?;
                var.set(&var.as_tensor().zeros_like()?)?;
            }
        }
        Ok(self)
    }

    /// Grasps [`Self::infer`] returns per grasp point.
    pub fn grasps_per_point(&self) -> usize {
        let bins = self.config.num_angles * self.config.num_depths;
        self.readout.candidates_per_point.min(bins)
    }

    /// The sizes this network was built with.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// Parameter dtype.
    pub fn dtype(&self) -> DType {
        self.dtype
    }

    /// Every stored tensor by name (trainable parameters and batch-norm running statistics).
    pub fn vars(&self) -> &BTreeMap<String, Var> {
        &self.vars
    }

    /// The trainable parameters (everything but batch-norm running statistics).
    pub fn trainable_vars(&self) -> Vec<Var> {
        self.vars
            .iter()
            .filter(|(n, _)| !n.ends_with("running_mean") && !n.ends_with("running_var"))
            .map(|(_, v)| v.clone())
            .collect()
    }

    /// Number of trainable scalars.
    pub fn parameter_count(&self) -> usize {
        self.trainable_vars().iter().map(|v| v.elem_count()).sum()
    }

    /// Recomputes the batch-norm folds [`Self::infer`] uses from the current
    /// parameter values; call after training steps or `Var::set`.
    pub fn refresh_inference_weights(&mut self) -> anyhow::Result<()> {
        self.backbone.refresh()?;
        Ok(())
    }

    /// Whether stage 2 reads the query voxels of the local region: the full
    /// variant's occupancy, or the contact head's observed occupancy.
    pub fn reads_local_region(&self) -> bool {
        self.config.variant == Variant::Full || self.contact.is_some()
    }

    fn cylinder(&self) -> Cylinder {
        Self::cylinder_of(&self.config)
    }

    fn cylinder_of(config: &Config) -> Cylinder {
        Cylinder {
            radius: config.cylinder_radius,
            min: config.cylinder_min,
            max: config.cylinder_max,
        }
    }

    fn check_clouds(&self, clouds: &[&[Point3]]) -> anyhow::Result<()> {
        anyhow::ensure!(!clouds.is_empty(), "no cloud to run the model on");
        anyhow::ensure!(
            clouds.len() <= MAX_BATCH,
            "batch of {} exceeds {MAX_BATCH}",
            clouds.len()
        );
        for (b, c) in clouds.iter().enumerate() {
            anyhow::ensure!(!c.is_empty(), "cloud {b} has no points");
            if let Some(p) = c.iter().find(|p| !p.coords.iter().all(|v| v.is_finite())) {
                anyhow::bail!("cloud {b} has a non-finite point {p:?}");
            }
        }
        Ok(())
    }

    fn approach_rotations(&self, scores: &Tensor) -> anyhow::Result<Vec<Matrix3>> {
        let best = scores.argmax(D::Minus1)?.to_vec1::<u32>()?;
        Ok(best
            .iter()
            .map(|&v| rotation_from_approach(&-self.views[v as usize], 0.0))
            .collect())
    }

    /// Stage 1: backbone, graspable head, grasp points, view scores.
    pub fn forward_stage1(
        &self,
        clouds: &[&[Point3]],
        seed: u64,
        mode: Mode,
    ) -> anyhow::Result<Stage1> {
        self.stage1_timed(clouds, seed, mode, &mut StageTimer::new())
    }

    fn stage1_timed(
        &self,
        clouds: &[&[Point3]],
        seed: u64,
        mode: Mode,
        timer: &mut StageTimer,
    ) -> anyhow::Result<Stage1> {
        self.check_clouds(clouds)?;
        let cfg = &self.config;
        let geometry =
            SparseGeometry::build(clouds, cfg.backbone.voxel_size, cfg.backbone.stem_kernel)?;
        timer.lap("voxelize");
        let voxel_features = self.backbone.forward(&geometry, mode, self.dtype)?;
        timer.lap("backbone");
        let point_voxel = Tensor::from_slice(
            &geometry.point_voxel,
            geometry.point_voxel.len(),
            &Device::Cpu,
        )?;
        let head = self.graspable.forward(&voxel_features)?;
        let per_point = head.index_select(&point_voxel, 0)?;
        let objectness = per_point.narrow(1, 0, 2)?;
        let graspness = per_point.narrow(1, 2, 1)?.squeeze(1)?;
        let head_v = head.to_dtype(DType::F32)?.to_vec2::<f32>()?;
        let mut grasp_indices = Vec::with_capacity(clouds.len());
        let mut grasp_points = Vec::with_capacity(clouds.len());
        let mut grasp_rows = Vec::with_capacity(clouds.len() * cfg.num_grasp_points);
        let mut grasp_graspness = Vec::with_capacity(clouds.len() * cfg.num_grasp_points);
        for (b, cloud) in clouds.iter().enumerate() {
            let off = geometry.point_offsets[b];
            let rows = &geometry.point_voxel[off..off + cloud.len()];
            let graspness: Vec<f32> = rows.iter().map(|&r| head_v[r as usize][2]).collect();
            let mask: Vec<bool> = rows
                .iter()
                .zip(&graspness)
                .map(|(&r, &g)| {
                    head_v[r as usize][1] > head_v[r as usize][0] && g > cfg.graspness_threshold
                })
                .collect();
            let idx = select_grasp_points(cloud, &mask, &graspness, cfg.num_grasp_points, seed);
            grasp_points.push(idx.iter().map(|&i| cloud[i as usize]).collect());
            grasp_rows.extend(idx.iter().map(|&i| rows[i as usize]));
            grasp_graspness.extend(idx.iter().map(|&i| graspness[i as usize]));
            grasp_indices.push(idx);
        }
        timer.lap("graspable");
        let grasp_rows = Tensor::from_vec(grasp_rows.clone(), grasp_rows.len(), &Device::Cpu)?;
        let features = voxel_features.index_select(&grasp_rows, 0)?;
        let hidden = self
            .view_hidden
            .forward_with(&features, Activation::head_hidden(cfg.live_heads))?;
        let view_scores = self.view_out.forward(&hidden)?;
        let grasp_features = (features + hidden)?;
        timer.lap("view");
        Ok(Stage1 {
            geometry,
            voxel_features,
            objectness,
            graspness,
            grasp_indices,
            grasp_points,
            grasp_graspness,
            grasp_features,
            view_scores,
        })
    }

    /// The local occupancy region of one cloud for grasp points at rotations
    /// (the training loop samples its query voxels from it).
    pub fn local_region(&self, grasp_points: &[Point3], rotations: &[Matrix3]) -> QueryVoxels {
        QueryVoxels::from_cylinders(
            grasp_points,
            rotations,
            &self.cylinder(),
            self.config.query_voxel_size,
        )
    }

    /// Stage 2: from the grasp points at `rotations` (`B·M`, the crop
    /// directions) to grasp scores/widths. Full: `queries` per cloud are the
    /// query voxels (inference: the whole local region; training: the
    /// caller's sample); `refined_rotations` = None crops the second time at
    /// the refined views' argmax (inference), Some at the given ones;
    /// `given_occupancy` (full, one value per query voxel) replaces the
    /// predicted occupancy the shape features select from (teacher forcing).
    pub fn forward_stage2(
        &self,
        clouds: &[&[Point3]],
        s1: &Stage1,
        rotations: &[Matrix3],
        queries: &[QueryVoxels],
        refined_rotations: Option<&[Matrix3]>,
        given_occupancy: Option<&[f32]>,
    ) -> anyhow::Result<Stage2> {
        self.stage2_timed(
            clouds,
            s1,
            rotations,
            queries,
            refined_rotations,
            given_occupancy,
            &mut StageTimer::new(),
        )
    }

    #[allow(clippy::too_many_arguments)]
    fn stage2_timed(
        &self,
        clouds: &[&[Point3]],
        s1: &Stage1,
        rotations: &[Matrix3],
        queries: &[QueryVoxels],
        refined_rotations: Option<&[Matrix3]>,
        given_occupancy: Option<&[f32]>,
        timer: &mut StageTimer,
    ) -> anyhow::Result<Stage2> {
        let total: usize = s1.grasp_points.iter().map(Vec::len).sum();
        anyhow::ensure!(
            rotations.len() == total,
            "{} rotations for {total} grasp points",
            rotations.len()
        );
        let cfg = &self.config;
        let (a_n, d_n) = (cfg.num_angles, cfg.num_depths);
        anyhow::ensure!(
            !self.reads_local_region() || queries.len() == clouds.len(),
            "{} query sets for {} clouds",
            queries.len(),
            clouds.len()
        );
        let (feature, branch) = match cfg.variant {
            Variant::NoOccupancy => {
                let f = self.crop_features(s1, rotations)?;
                timer.lap("crop");
                (f, None)
            }
            Variant::Full => {
                let full = self.occupancy_branch(
                    clouds,
                    s1,
                    rotations,
                    queries,
                    refined_rotations,
                    given_occupancy,
                    timer,
                )?;
                let feature = if cfg.grasp_crop {
                    let crop = self.crop_features(s1, &full.rotations)?;
                    timer.lap("crop");
                    Tensor::cat(&[&full.feature, &crop], 1)?
                } else {
                    full.feature.clone()
                };
                (feature, Some(full))
            }
        };
        let out = self
            .grasp
            .forward(&feature)?
            .reshape((total, 2, a_n, d_n))?;
        let mut grasp_scores = out.narrow(1, 0, 1)?.squeeze(1)?;
        let mut grasp_widths = out.narrow(1, 1, 1)?.squeeze(1)?;
        timer.lap("grasp_head");
        if let Some(head) = &self.contact {
            // The full variant's predicted occupancy at its refined
            // rotations; no_occupancy's observed one at the first rotations.
            let observed: Vec<f32>;
            let (probability, contact_rotations) = match &branch {
                Some(full) => (full.probability.as_slice(), full.rotations.as_slice()),
                None => {
                    observed = (clouds.iter().zip(queries))
                        .flat_map(|(cloud, q)| q.observed(cloud))
                        .collect();
                    (observed.as_slice(), rotations)
                }
            };
            let (bins, profile) =
                self.contact_input(s1, queries, probability, contact_rotations)?;
            let mut correction = head.forward(&bins)?.reshape((total, a_n, d_n, 2))?;
            if let (Some(profile_head), Some(profile)) = (&self.contact_profile, profile) {
                let more = profile_head
                    .forward(&profile)?
                    .reshape((total, a_n, d_n, 2))?;
                correction = (correction + more)?;
            }
            grasp_scores = (grasp_scores + correction.narrow(3, 0, 1)?.squeeze(3)?)?;
            grasp_widths = (grasp_widths + correction.narrow(3, 1, 1)?.squeeze(3)?)?;
            timer.lap("contact_head");
        }
        Ok(match branch {
            Some(full) => Stage2 {
                occupancy_logits: Some(full.logits),
                occupancy: Some(full.probability),
                refined_view_scores: Some(full.refined_scores),
                grasp_scores,
                grasp_widths,
                rotations: full.rotations,
            },
            None => Stage2 {
                occupancy_logits: None,
                occupancy: None,
                refined_view_scores: None,
                grasp_scores,
                grasp_widths,
                rotations: rotations.to_vec(),
            },
        })
    }

    /// The contact features of every grasp point at `rotations`, over the
    /// query voxels' `probability`: its bins `(B·M·A·D, contact::FEATURES)`
    /// and, with a profile head, its angles' profiles `(B·M·A,
    /// contact::profile_len)`.
    fn contact_input(
        &self,
        s1: &Stage1,
        queries: &[QueryVoxels],
        probability: &[f32],
        rotations: &[Matrix3],
    ) -> anyhow::Result<(Tensor, Option<Tensor>)> {
        let cfg = &self.config;
        let with_profile = self.contact_profile.is_some();
        let (mut bins, mut profile) = (Vec::new(), Vec::new());
        let (mut row_offset, mut seed_offset) = (0usize, 0usize);
        for (q, gp) in queries.iter().zip(&s1.grasp_points) {
            let features = contact::contact_features(
                q,
                &probability[row_offset..row_offset + q.len()],
                gp,
                &rotations[seed_offset..seed_offset + gp.len()],
                &self.cylinder(),
                cfg.num_angles,
                cfg.num_depths,
                with_profile,
            );
            bins.extend(features.bins);
            profile.extend(features.profile);
            row_offset += q.len();
            seed_offset += gp.len();
        }
        let tensor = |values: Vec<f32>, width: usize| -> anyhow::Result<Tensor> {
            let rows = values.len() / width;
            Ok(Tensor::from_vec(values, (rows, width), &Device::Cpu)?.to_dtype(self.dtype)?)
        };
        let profile_len = contact::profile_len(&self.cylinder());
        let profile = with_profile
            .then(|| tensor(profile, profile_len))
            .transpose()?;
        Ok((tensor(bins, contact::FEATURES)?, profile))
    }

    /// GSNet's crop feature `(B·M, C_crop)` of the grasp regions at
    /// `rotations` (spec §2.5).
    fn crop_features(&self, s1: &Stage1, rotations: &[Matrix3]) -> anyhow::Result<Tensor> {
        let crop = self.crop.as_ref().context("crop MLP missing")?;
        let k = self.config.crop_neighbours;
        let total = rotations.len();
        let gp: Vec<&[Point3]> = s1.grasp_points.iter().map(Vec::as_slice).collect();
        let (idx, rel) = crop_grasp_points(&gp, rotations, &self.cylinder(), k);
        let rel = Tensor::from_vec(rel, (total * k, 3), &Device::Cpu)?.to_dtype(self.dtype)?;
        let idx = Tensor::from_vec(idx, total * k, &Device::Cpu)?;
        let x = Tensor::cat(&[&rel, &s1.grasp_features.index_select(&idx, 0)?], 1)?;
        Ok(group_max(&crop.forward(&x)?, k)?)
    }

    /// Query features `(Q, C_Q)` and occupancy logits `(Q)` of the query voxels.
    fn query_features(
        &self,
        clouds: &[&[Point3]],
        s1: &Stage1,
        queries: &[QueryVoxels],
        timer: &mut StageTimer,
    ) -> anyhow::Result<(QueryFeatures, Tensor, EncodedPlanes)> {
        let tri = self.triplane.as_ref().context("tri-plane missing")?;
        let planes = tri.encode(
            clouds,
            &s1.voxel_features,
            &s1.geometry.point_voxel,
            self.dtype,
        )?;
        let centres: Vec<&[Point3]> = queries.iter().map(|q| q.centres.as_slice()).collect();
        timer.lap("triplane");
        let f_global = tri.query(&planes, &centres, self.dtype)?;
        timer.lap("global_query");
        // Local context: the nearest grasp point's embedding ⊕ position embedding.
        let total_q: usize = queries.iter().map(QueryVoxels::len).sum();
        let mut nearest = Vec::with_capacity(total_q);
        let mut pos = Vec::with_capacity(total_q * 9);
        let mut seed_offset = 0u32;
        for (b, q) in queries.iter().enumerate() {
            let gp = &s1.grasp_points[b];
            let frame = planes.frames[b];
            anyhow::ensure!(!gp.is_empty(), "cloud {b} has no grasp points");
            let reach = self
                .config
                .cylinder_radius
                .hypot(self.config.cylinder_min.abs().max(self.config.cylinder_max));
            let near = nearest_points(gp, &q.centres, reach + q.voxel_size);
            for (c, &j) in q.centres.iter().zip(&near) {
                let g = &gp[j as usize];
                nearest.push(seed_offset + j);
                let (nc, ng) = (
                    (c - frame.centre) / frame.scale,
                    (g - frame.centre) / frame.scale,
                );
                let d = (c - g) / self.config.cylinder_radius;
                pos.extend_from_slice(&[nc.x, nc.y, nc.z, ng.x, ng.y, ng.z, d.x, d.y, d.z]);
            }
            seed_offset += gp.len() as u32;
        }
        timer.lap("nearest_grasp_point");
        let nearest = Arc::new(nearest);
        let nearest_rows = Tensor::from_slice(&nearest, total_q, &Device::Cpu)?;
        let pos = Tensor::from_vec(pos, (total_q, 9), &Device::Cpu)?.to_dtype(self.dtype)?;
        let position = self
            .position
            .as_ref()
            .context("position MLP missing")?
            .forward(&pos)?;
        let parts = QueryFeatures {
            global: f_global,
            position,
            nearest: nearest_rows,
        };
        // The decoder's first layer on f = f_G ⊕ f_seed ⊕ f_PE, split by
        // blocks: the f_seed block is applied once per grasp point and
        // gathered (one fused add + ReLU), so the C_Q-wide query feature is
        // only ever built for the few rows the shape feature pools; the f_G
        // and f_PE blocks are one fused dense layer on f_G ⊕ f_PE (same
        // function, up to float rounding).
        let decoder = self
            .occupancy
            .as_ref()
            .context("occupancy decoder missing")?;
        let first = &decoder.layers[0];
        let (cg, cp) = (
            self.config.global_channels,
            self.config.backbone.out_channels,
        );
        let w = |start: usize, len: usize| first.weight.narrow(0, start, len);
        let pe = self.config.position_channels;
        let from_seed = s1.grasp_features.matmul(&w(cg, cp)?)?;
        let w_query = Tensor::cat(&[&w(0, cg)?, &w(cg + cp, pe)?], 0)?;
        let f_query = Tensor::cat(&[&parts.global, &parts.position], 1)?;
        let pre = linear(&f_query, &w_query, &first.bias, Activation::Identity)?;
        let hidden = gather_add(&pre, &from_seed, &nearest, true)?;
        let logits = decoder.forward_from(&hidden, 1)?.squeeze(1)?;
        timer.lap("occupancy_decoder");
        Ok((parts, logits, planes))
    }

    /// Shape features `(B·M, C_S + C_Q)` of the grasp regions at `rotations`.
    fn shape_features(
        &self,
        s1: &Stage1,
        rotations: &[Matrix3],
        queries: &[QueryVoxels],
        probability: &[f32],
        f_query: &QueryFeatures,
    ) -> anyhow::Result<Tensor> {
        let cfg = &self.config;
        let mut sel = ShapeSelection::default();
        let (mut row_offset, mut seed_offset) = (0usize, 0usize);
        for (b, q) in queries.iter().enumerate() {
            let gp = &s1.grasp_points[b];
            select_shape_points(
                &mut sel,
                q,
                &probability[row_offset..row_offset + q.len()],
                row_offset as u32,
                gp,
                &rotations[seed_offset..seed_offset + gp.len()],
                &self.cylinder(),
                cfg.occupancy_threshold,
                cfg.shape_points,
                cfg.key_points,
            );
            row_offset += q.len();
            seed_offset += gp.len();
        }
        let regions = seed_offset;
        let encoder = self.shape.as_ref().context("shape encoder missing")?;
        let f_shape = encoder.forward(&sel.local, cfg.shape_points, self.dtype)?;
        let keys = Tensor::from_vec(sel.key_rows, regions * cfg.key_points, &Device::Cpu)?;
        let f_keys = group_max(&f_query.rows(&s1.grasp_features, &keys)?, cfg.key_points)?;
        Ok(Tensor::cat(&[&f_shape, &f_keys], 1)?)
    }

    #[allow(clippy::too_many_arguments)]
    fn occupancy_branch(
        &self,
        clouds: &[&[Point3]],
        s1: &Stage1,
        rotations: &[Matrix3],
        queries: &[QueryVoxels],
        refined_rotations: Option<&[Matrix3]>,
        given_occupancy: Option<&[f32]>,
        timer: &mut StageTimer,
    ) -> anyhow::Result<OccupancyBranch> {
        for (b, q) in queries.iter().enumerate() {
            anyhow::ensure!(!q.is_empty(), "cloud {b} has no query voxel");
        }
        let (f_query, logits, _planes) = self.query_features(clouds, s1, queries, timer)?;
        let probability: Vec<f32> = match given_occupancy {
            Some(given) => {
                anyhow::ensure!(
                    given.len() == logits.dim(0)?,
                    "{} given occupancies for {} query voxels",
                    given.len(),
                    logits.dim(0)?
                );
                given.to_vec()
            }
            None => candle_nn::ops::sigmoid(&logits.detach())?
                .to_dtype(DType::F32)?
                .to_vec1()?,
        };
        let first = self.shape_features(s1, rotations, queries, &probability, &f_query)?;
        timer.lap("shape_feature");
        let mut refined_scores = self
            .refine
            .as_ref()
            .context("refine head missing")?
            .forward(&first)?;
        if self.config.residual_refinement {
            refined_scores = (s1.view_scores.detach() + refined_scores)?;
        }
        let refined = match refined_rotations {
            Some(r) => r.to_vec(),
            None => self.approach_rotations(&refined_scores)?,
        };
        timer.lap("refine_view");
        let feature = self.shape_features(s1, &refined, queries, &probability, &f_query)?;
        timer.lap("shape_feature_refined");
        Ok(OccupancyBranch {
            feature,
            logits,
            refined_scores,
            rotations: refined,
            probability,
        })
    }

    /// Inference on preprocessed clouds (cropped and sampled): the grasps of
    /// each grasp point by the [`Readout`] (unsorted), the occupancy of every
    /// query voxel (full), and per-stage times. Deterministic in (clouds,
    /// seed); each cloud's result is the same alone or in a batch.
    pub fn infer(&self, clouds: &[&[Point3]], seed: u64) -> anyhow::Result<Vec<Inference>> {
        self.infer_with(clouds, seed, None)
    }

    /// [`Self::infer`] with the occupancy of the query voxels given instead
    /// of predicted (full variant): `given(b, centres)` answers 1 (occupied)
    /// or 0 for cloud `b`'s query voxel centres, and both the shape features
    /// and the returned occupancy use it. A diagnostic (`occugrasp eval
    /// --occupancy-input`): how far better occupancy would carry the grasps.
    pub fn infer_given_occupancy(
        &self,
        clouds: &[&[Point3]],
        seed: u64,
        given: GivenOccupancy<'_>,
    ) -> anyhow::Result<Vec<Inference>> {
        anyhow::ensure!(
            self.config.variant == Variant::Full,
            "only the full variant uses occupancy"
        );
        self.infer_with(clouds, seed, Some(given))
    }

    fn infer_with(
        &self,
        clouds: &[&[Point3]],
        seed: u64,
        given: Option<GivenOccupancy<'_>>,
    ) -> anyhow::Result<Vec<Inference>> {
        let mut timer = StageTimer::new();
        let s1 = self.stage1_timed(clouds, seed, Mode::Infer, &mut timer)?;
        let rotations = self.approach_rotations(&s1.view_scores)?;
        let queries: Vec<QueryVoxels> = if self.reads_local_region() {
            s1.grasp_points
                .iter()
                .enumerate()
                .map(|(b, gp)| {
                    let m = gp.len();
                    self.local_region(gp, &rotations[b * m..(b + 1) * m])
                })
                .collect()
        } else {
            Vec::new()
        };
        timer.lap("local_region");
        let given_occupancy: Option<Vec<f32>> = given.map(|f| {
            queries
                .iter()
                .enumerate()
                .flat_map(|(b, q)| f(b, &q.centres))
                .collect()
        });
        let s2 = self.stage2_timed(
            clouds,
            &s1,
            &rotations,
            &queries,
            None,
            given_occupancy.as_deref(),
            &mut timer,
        )?;
        let scores = s2
            .grasp_scores
            .to_dtype(DType::F32)?
            .flatten_from(1)?
            .to_vec2::<f32>()?;
        let widths = s2
            .grasp_widths
            .to_dtype(DType::F32)?
            .flatten_from(1)?
            .to_vec2::<f32>()?;
        let probability = s2.occupancy;
        let k = self.grasps_per_point();
        let mut bins: Vec<usize> = Vec::with_capacity(scores.first().map_or(0, Vec::len));
        let mut out = Vec::with_capacity(clouds.len());
        let (mut seed_row, mut query_row) = (0, 0);
        for (b, gp) in s1.grasp_points.iter().enumerate() {
            let mut grasps = Vec::with_capacity(gp.len() * k);
            for (j, point) in gp.iter().enumerate() {
                let r = seed_row + j;
                let weight = if self.readout.graspness_weighted {
                    s1.grasp_graspness[r].max(0.0)
                } else {
                    1.0
                };
                best_bins(&scores[r], k, &mut bins);
                for &bin in &bins {
                    let mut grasp = self.grasp_at(point, &s2.rotations[r], bin, widths[r][bin]);
                    grasp.score = scores[r][bin] * weight;
                    grasps.push(grasp);
                }
            }
            seed_row += gp.len();
            let occupancy = probability.as_ref().map(|p| {
                let q = &queries[b];
                let o = Occupancy {
                    voxel_size: q.voxel_size,
                    centres: q.centres.clone(),
                    probability: p[query_row..query_row + q.len()].to_vec(),
                };
                query_row += q.len();
                o
            });
            out.push(Inference {
                grasps,
                grasp_points: gp.len(),
                occupancy,
                stage_ms: Vec::new(),
            });
        }
        timer.lap("decode");
        for inf in &mut out {
            inf.stage_ms = timer.stages.clone();
        }
        Ok(out)
    }

    /// The grasp of bin `bin` (angle-major over angles × depths) at a grasp
    /// point with approach rotation `rot` and the bin's raw width (spec §2.7);
    /// the score is the caller's.
    fn grasp_at(&self, point: &Point3, rot: &Matrix3, bin: usize, raw_width: f32) -> Grasp {
        let d_n = self.config.num_depths;
        let (a, d) = (bin / d_n, bin % d_n);
        let angle = a as f32 * std::f32::consts::PI / self.config.num_angles as f32;
        let approach = rot.column(0).into_owned();
        Grasp {
            score: 0.0,
            width: (1.2 * raw_width / 10.0).clamp(0.0, MAX_WIDTH),
            height: GRASP_HEIGHT,
            depth: (d + 1) as f32 * 0.01,
            rotation: rotation_from_approach(&approach, angle),
            translation: point.coords,
            object_id: -1,
        }
    }

    /// Estimated forward FLOPs (multiply-adds × 2) for one cloud of `n_points`
    /// with `queries_per_point` query voxels per grasp point (measured by
    /// [`Inference::queries_per_grasp_point`], else
    /// [`super::flops::ASSUMED_QUERIES_PER_POINT`]). Assumptions (surfaces seen
    /// from one view): finest voxels ≈ 0.75 n at 5 mm, ×¼ per stride level; 9.3
    /// active neighbours per 3×3×3 site (measured on a plane-plus-shells scene,
    /// candle-notes §5), 3.3× that for a 5×5×5 stem.
    pub fn flops_per_cloud(&self, n_points: usize, queries_per_point: f64) -> f64 {
        super::flops::estimate(&self.config, n_points, queries_per_point)
    }
}

/// The `k` highest-scored bins, best first (ties: the lower bin first), into
/// `bins` (reused, so the read-out loop does not allocate).
fn best_bins(scores: &[f32], k: usize, bins: &mut Vec<usize>) {
    bins.clear();
    bins.extend(0..scores.len());
    bins.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
    bins.truncate(k);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn best_bins_are_the_highest_scores_in_order_with_ties_to_the_lower_bin() {
        let scores = [0.1, 0.7, 0.3, 0.7, f32::NEG_INFINITY, 0.5];
        let mut bins = Vec::new();
        best_bins(&scores, 4, &mut bins);
        assert_eq!(bins, [1, 3, 5, 2]);
        best_bins(&scores, 1, &mut bins);
        assert_eq!(bins, [1]);
        best_bins(&scores, 6, &mut bins);
        assert_eq!(bins, [1, 3, 5, 2, 0, 4]);
    }

    #[test]
    fn grasp_point_rule_fills_and_repeats() {
        let points: Vec<Point3> = (0..6).map(|i| Point3::new(i as f32, 0.0, 0.0)).collect();
        let graspness = [0.0, 0.5, 0.2, 0.9, 0.1, 0.3];
        let none = [false; 6];
        // No graspable point: by descending graspness, then repeated.
        assert_eq!(
            select_grasp_points(&points, &none, &graspness, 8, 1),
            vec![3, 1, 5, 2, 4, 0, 3, 1]
        );
        let some = [false, true, false, false, true, false];
        let got = select_grasp_points(&points, &some, &graspness, 4, 1);
        assert_eq!(&got[2..], &[3, 5]);
        assert!(got[..2].contains(&1) && got[..2].contains(&4));
        let all = [true; 6];
        let got = select_grasp_points(&points, &all, &graspness, 3, 9);
        assert_eq!(got.len(), 3);
        assert!(select_grasp_points(&[], &[], &[], 4, 0).is_empty());
    }
}
