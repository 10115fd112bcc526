//! One training step of [`GraspNet`] on one view: the two-stage forward with
//! the targets assembled in between, as GSNet does it (spec §3.3–§3.6) plus
//! the paper's occupancy and refinement terms (spec §6).
//!
//! 1. Stage 1 on the augmented cloud → objectness, graspness, grasp points,
//!    view scores. L_a = CE(objectness) + smooth-L1(graspness on object points).
//! 2. Each grasp point (mapped back to the label frame by Aᵀ) takes the
//!    labels of its nearest label point; its 300 view targets are re-indexed
//!    to the augmented frame's template views. L_v (before refinement).
//! 3. A view per grasp point is sampled from its min-max normalised predicted
//!    scores (GSNet); the labels at that view give the crop rotation (mapped
//!    into the augmented frame) and the 12×4 μ / widths (angles re-indexed
//!    under a mirror).
//! 4. Full variant: the local region at those rotations, at most
//!    `max_queries` of its voxels sampled, their exact occupancy as targets.
//!    Stage 2 crops the refined pass at the same label rotations, so the
//!    grasp head is always trained where its labels are. L_o and the refined
//!    half of L_v.
//! 5. Score / width targets (normalised-log μ, 10·width); L_s and L_w, and
//!    the ranking term L_r on score × graspness when `rank_term` is set.

use std::collections::BTreeMap;

use anyhow::Context;
use candle_core::{DType, Device, Tensor, Var};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::data::TrainSample;
use super::loss::{
    LossParts, bce_with_logits, cross_entropy, grasp_targets, listwise_rank, masked_mean, smooth_l1,
};
use super::trainer::Objective;
use crate::geometry::{Matrix3, Point3, Vector3};
use crate::grasp::MAX_WIDTH;
use crate::grasp::views::template_views;
use crate::model::{GraspNet, Mode, QueryVoxels, Stage1, Variant};
use crate::synth::targets::ViewTargets;

/// The paper's query-voxel sample per scene during training.
pub const PAPER_QUERY_SAMPLE: usize = 15_000;

/// The trainable network and what its loss needs besides the sample.
pub struct GraspObjective {
    pub net: GraspNet,
    /// Query voxels sampled per view (full variant).
    pub max_queries: usize,
    /// Compute the ranking term L_r (only a run that weights it needs it).
    pub rank_term: bool,
    /// The shape features select from the sampled query voxels' true
    /// occupancy, not the predicted one (teacher forcing; a diagnostic run).
    pub teacher_occupancy: bool,
    views: Vec<Vector3>,
}

impl GraspObjective {
    pub fn new(net: GraspNet, max_queries: usize) -> Self {
        let views = template_views().to_vec();
        Self {
            net,
            max_queries,
            rank_term: false,
            teacher_occupancy: false,
            views,
        }
    }

    /// L_r on what the read-out sorts by: score × graspness clamped at 0.
    fn rank_term(
        &self,
        s1: &Stage1,
        grasp_scores: &Tensor,
        targets: &[f32],
    ) -> anyhow::Result<Option<Tensor>> {
        let m = s1.grasp_indices[0].len();
        let indices = Tensor::from_slice(&s1.grasp_indices[0], m, &Device::Cpu)?;
        let point_graspness = s1
            .graspness
            .contiguous()?
            .index_select(&indices, 0)?
            .relu()?;
        let ranked = grasp_scores
            .broadcast_mul(&point_graspness.reshape((m, 1, 1))?)?
            .flatten_all()?;
        Ok(listwise_rank(&ranked, targets)?)
    }
}

/// Index drawn from weights ∝ (s − min)/(max − min + 1e-8) (GSNet's view
/// sampling); the argmax when every weight is zero.
pub fn sample_view(scores: &[f32], rng: &mut impl Rng) -> usize {
    let (lo, hi) = scores
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &s| {
            (lo.min(s), hi.max(s))
        });
    let weights: Vec<f32> = scores
        .iter()
        .map(|&s| (s - lo) / (hi - lo + 1e-8))
        .collect();
    let total: f32 = weights.iter().sum();
    if total.is_nan() || total <= 0.0 {
        return scores
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1).then(b.0.cmp(&a.0)))
            .map_or(0, |(i, _)| i);
    }
    let mut pick = rng.random_range(0.0..total);
    for (i, w) in weights.iter().enumerate() {
        if pick < *w {
            return i;
        }
        pick -= w;
    }
    weights.iter().rposition(|w| *w > 0.0).unwrap_or(0)
}

/// Per-seed targets of one view in the augmented frame.
struct SeedTargets {
    /// `(M, V)` view graspness.
    view: Vec<f32>,
    /// Crop rotations at the sampled views.
    rotations: Vec<Matrix3>,
    /// `(M, A·D)` μ and widths (m) at the sampled views, augmented angle order.
    mu: Vec<f32>,
    width: Vec<f32>,
}

impl GraspObjective {
    fn seed_targets(
        &self,
        sample: &TrainSample,
        targets: &ViewTargets,
        seeds: &[Point3],
        view_scores: &[Vec<f32>],
        rng: &mut ChaCha8Rng,
    ) -> anyhow::Result<SeedTargets> {
        let cfg = self.net.config();
        let (v_n, a_n, d_n) = (cfg.num_views, cfg.num_angles, cfg.num_depths);
        let aug = &sample.augmentation;
        let original: Vec<Point3> = seeds.iter().map(|p| aug.to_original(p)).collect();
        let assigned = targets.assign_seeds(&original);
        let view_map = aug.view_map(&self.views);
        let angle_map = aug.angle_map(a_n);
        let m = seeds.len();
        let mut out = SeedTargets {
            view: vec![0.0; m * v_n],
            rotations: Vec::with_capacity(m),
            mu: vec![0.0; m * a_n * d_n],
            width: vec![0.0; m * a_n * d_n],
        };
        for (i, label) in assigned.iter().enumerate() {
            let label = label.context("the scene has no label points")?;
            let graspness = targets.view_graspness(&label);
            for (j, &k) in view_map.iter().enumerate() {
                out.view[i * v_n + j] = graspness[k];
            }
            let chosen = sample_view(&view_scores[i], rng);
            let slice = targets.grasp_slice(&label, view_map[chosen]);
            out.rotations.push(aug.rotation(&slice.crop_rotation));
            for (a, &a_label) in angle_map.iter().enumerate() {
                for d in 0..d_n {
                    let row = i * a_n * d_n + a * d_n + d;
                    out.mu[row] = slice.mu[a_label * d_n + d];
                    out.width[row] = slice.width[a_label * d_n + d];
                }
            }
        }
        Ok(out)
    }

    /// At most `max_queries` voxels of the local region, drawn without
    /// replacement.
    fn sample_queries(
        &self,
        seeds: &[Point3],
        rotations: &[Matrix3],
        rng: &mut ChaCha8Rng,
    ) -> QueryVoxels {
        let region = self.net.local_region(seeds, rotations);
        let mut centres = region.centres;
        if centres.len() > self.max_queries {
            let picked = rand::seq::index::sample(rng, centres.len(), self.max_queries);
            centres = picked.iter().map(|i| centres[i]).collect();
        }
        QueryVoxels::from_centres(&centres, self.net.config().query_voxel_size)
    }
}

impl Objective for GraspObjective {
    type Sample = TrainSample;

    fn vars(&self) -> BTreeMap<String, Var> {
        self.net.vars().clone()
    }

    fn loss(&mut self, sample: &TrainSample, rng: &mut ChaCha8Rng) -> anyhow::Result<LossParts> {
        let cpu = Device::Cpu;
        let n = sample.points.len();
        let clouds = [sample.points.as_slice()];
        let s1 = self
            .net
            .forward_stage1(&clouds, sample.model_seed, Mode::Train)?;

        let labels = Tensor::from_slice(&sample.objectness, n, &cpu)?;
        let objectness = cross_entropy(&s1.objectness, &labels)?;
        let on_object: Vec<f32> = sample.objectness.iter().map(|&o| o as f32).collect();
        let on_object = Tensor::from_vec(on_object, n, &cpu)?;
        let graspness_target = Tensor::from_slice(&sample.graspness, n, &cpu)?;
        let graspness = masked_mean(
            &smooth_l1(&s1.graspness, &graspness_target, 1.0)?,
            &on_object,
        )?;

        let targets = ViewTargets::new(
            &sample.scene.scene,
            &sample.scene.labels,
            &sample.table_from_camera,
        );
        let seeds = &s1.grasp_points[0];
        let m = seeds.len();
        let scores = s1.view_scores.to_dtype(DType::F32)?.to_vec2::<f32>()?;
        let st = self.seed_targets(sample, &targets, seeds, &scores, rng)?;
        let cfg = self.net.config().clone();
        let view_target = Tensor::from_vec(st.view, (m, cfg.num_views), &cpu)?;
        let view = smooth_l1(&s1.view_scores, &view_target, 1.0)?.mean_all()?;

        // no_occupancy reads the region only for its contact heads, which
        // read the observed points: only the full variant needs targets.
        let queries: Vec<QueryVoxels> = if self.net.reads_local_region() {
            vec![self.sample_queries(seeds, &st.rotations, rng)]
        } else {
            Vec::new()
        };
        let occupied: Vec<f32> = match cfg.variant {
            Variant::Full => queries[0]
                .centres
                .iter()
                .map(|c| f32::from(targets.occupied(&sample.augmentation.to_original(c))))
                .collect(),
            Variant::NoOccupancy => Vec::new(),
        };
        let given = self.teacher_occupancy.then_some(occupied.as_slice());
        let s2 = self.net.forward_stage2(
            &clouds,
            &s1,
            &st.rotations,
            &queries,
            Some(&st.rotations),
            given,
        )?;
        let occupancy = match &s2.occupancy_logits {
            Some(logits) => {
                let target = Tensor::from_slice(&occupied, logits.dims1()?, &cpu)?;
                Some(bce_with_logits(logits, &target)?.mean_all()?)
            }
            None => None,
        };
        let view_refined = match &s2.refined_view_scores {
            Some(refined) => Some(smooth_l1(refined, &view_target, 1.0)?.mean_all()?),
            None => None,
        };
        let gt = grasp_targets(&st.mu, &st.width, MAX_WIDTH);
        let shape = (m, cfg.num_angles, cfg.num_depths);
        let score_target = Tensor::from_slice(&gt.score, shape, &cpu)?;
        let width_target = Tensor::from_vec(gt.width, shape, &cpu)?;
        let width_mask = Tensor::from_vec(gt.width_mask, shape, &cpu)?;
        let score = smooth_l1(&s2.grasp_scores, &score_target, 1.0)?.mean_all()?;
        let rank = if self.rank_term {
            self.rank_term(&s1, &s2.grasp_scores, &gt.score)?
        } else {
            None
        };
        let width = masked_mean(
            &smooth_l1(&s2.grasp_widths, &width_target, 1.0)?,
            &width_mask,
        )?;
        Ok(LossParts {
            occupancy,
            objectness,
            graspness,
            view,
            view_refined,
            score,
            width,
            rank,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Isometry3;
    use crate::model::Config;
    use crate::synth::dataset::{LoadedScene, SceneMeta};
    use crate::synth::labels::{GRASPS_PER_POINT, ObjectLabels};
    use crate::synth::render::look_at;
    use crate::synth::scene::Scene;
    use crate::synth::targets::{ObjectSceneLabels, SceneLabels};
    use crate::train::adam::{Adam, AdamParams};
    use crate::train::augment::Augmentation;
    use crate::train::loss::LossWeights;
    use parry3d::shape::SharedShape;
    use rand::SeedableRng;
    use std::sync::Arc;

    /// A 4 cm cube on the table under a camera 0.5 m above, seen from the
    /// top: table and cube-top points, seeded labels on the cube's top face.
    fn cube_sample(augmentation: Augmentation) -> TrainSample {
        let pose = Isometry3::translation(0.0, 0.0, 0.02);
        let scene = Scene::from_poses(vec![(0, SharedShape::cuboid(0.02, 0.02, 0.02), pose)]);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let label_points: Vec<Point3> = (0..9)
            .map(|i| {
                Point3::new(
                    -0.015 + 0.015 * (i % 3) as f32,
                    -0.015 + 0.015 * (i / 3) as f32,
                    0.02,
                )
            })
            .collect();
        let n = label_points.len() * GRASPS_PER_POINT;
        let mu: Vec<u8> = (0..n)
            .map(|_| {
                if rng.random_bool(0.3) {
                    rng.random_range(1..=10)
                } else {
                    0
                }
            })
            .collect();
        let width = (0..n).map(|_| rng.random_range(0.02..0.06)).collect();
        let normals = vec![Vector3::z(); label_points.len()];
        let labels = Arc::new(ObjectLabels {
            points: label_points,
            normals,
            mu,
            width,
            self_collision: vec![false; n],
        });
        let labels = SceneLabels::new(vec![ObjectSceneLabels {
            labels,
            collision: vec![0u8; n / 8],
        }]);
        let table_from_camera = look_at(&Point3::new(0.05, 0.0, 0.5), &Point3::origin());
        let camera_from_table = table_from_camera.inverse();
        let (mut points, mut objectness, mut graspness) = (Vec::new(), Vec::new(), Vec::new());
        for i in 0..20 {
            for j in 0..20 {
                let (x, y) = (-0.1 + 0.01 * i as f32, -0.1 + 0.01 * j as f32);
                let on_cube = x.abs() < 0.02 && y.abs() < 0.02;
                let p = Point3::new(x, y, if on_cube { 0.04 } else { 0.0 });
                points.push(augmentation.apply(&(camera_from_table * p)));
                objectness.push(u32::from(on_cube));
                graspness.push(if on_cube { 0.8 } else { 0.0 });
            }
        }
        let meta = SceneMeta {
            index: 0,
            objects: Vec::new(),
            cameras: Vec::new(),
        };
        TrainSample {
            scene: LoadedScene {
                meta,
                scene,
                labels,
            },
            table_from_camera,
            points,
            objectness,
            graspness,
            augmentation,
            model_seed: 1,
        }
    }

    fn total(
        objective: &mut GraspObjective,
        sample: &TrainSample,
        rng: &mut ChaCha8Rng,
    ) -> (f32, LossParts) {
        let parts = objective.loss(sample, rng).unwrap();
        let total = parts.total(&LossWeights::default()).unwrap();
        (total.to_scalar::<f32>().unwrap(), parts)
    }

    #[test]
    fn the_ranking_term_is_positive_and_counts_only_when_weighted() {
        for variant in [Variant::Full, Variant::NoOccupancy] {
            let net = GraspNet::new(Config::tiny().with_variant(variant), 3).unwrap();
            let mut objective = GraspObjective::new(net, 500);
            let sample = cube_sample(Augmentation::identity());
            let mut rng = ChaCha8Rng::seed_from_u64(5);
            let (_, parts) = total(&mut objective, &sample, &mut rng);
            assert!(parts.rank.is_none(), "{variant}: L_r computed unasked");
            objective.rank_term = true;
            let mut rng = ChaCha8Rng::seed_from_u64(5);
            let (paper, parts) = total(&mut objective, &sample, &mut rng);
            let rank = parts
                .rank
                .as_ref()
                .expect("the cube has positive score targets")
                .to_scalar::<f32>()
                .unwrap();
            assert!(rank.is_finite() && rank > 0.0, "{variant}: L_r {rank}");
            let weights = LossWeights {
                rank: 0.5,
                ..LossWeights::default()
            };
            let weighted = parts.total(&weights).unwrap().to_scalar::<f32>().unwrap();
            assert!(
                (weighted - paper - 0.5 * rank).abs() <= 1e-4 * weighted,
                "{variant}: {weighted} vs {paper} + 0.5·{rank}"
            );
        }
    }

    #[test]
    fn teacher_forcing_moves_the_grasp_terms_but_not_the_occupancy_loss() {
        let scalar = |t: &Tensor| t.to_scalar::<f32>().unwrap();
        let net = GraspNet::new(Config::tiny(), 3).unwrap();
        let mut objective = GraspObjective::new(net, 500);
        let sample = cube_sample(Augmentation::identity());
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (_, own) = total(&mut objective, &sample, &mut rng);
        objective.teacher_occupancy = true;
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (_, taught) = total(&mut objective, &sample, &mut rng);
        // The same queries and logits: only what the shape features read changed.
        let occupancy = |p: &LossParts| scalar(p.occupancy.as_ref().unwrap());
        assert_eq!(occupancy(&own), occupancy(&taught));
        assert_ne!(scalar(&own.score), scalar(&taught.score));
    }

    #[test]
    fn the_ablations_contact_heads_learn_from_the_grasp_terms() {
        let config = Config {
            contact_features: true,
            contact_profile: true,
            ..Config::tiny().with_variant(Variant::NoOccupancy)
        };
        let mut objective = GraspObjective::new(GraspNet::new(config, 3).unwrap(), 500);
        let sample = cube_sample(Augmentation::identity());
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let parts = objective.loss(&sample, &mut rng).unwrap();
        assert!(parts.occupancy.is_none() && parts.view_refined.is_none());
        let total = parts.total(&LossWeights::default()).unwrap();
        let grads = total.backward().unwrap();
        let vars = objective.vars();
        for name in ["contact.1.weight", "contact_profile.2.weight"] {
            let grad = grads.get(vars[name].as_tensor()).expect(name);
            let size = grad
                .abs()
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            assert!(size > 0.0, "{name}: no gradient");
        }
    }

    #[test]
    fn every_term_is_finite_for_both_variants_with_and_without_a_mirror() {
        for variant in [Variant::Full, Variant::NoOccupancy] {
            let net = GraspNet::new(Config::tiny().with_variant(variant), 3).unwrap();
            let mut objective = GraspObjective::new(net, 500);
            for augmentation in [Augmentation::identity(), Augmentation::new(true, 0.3)] {
                let sample = cube_sample(augmentation);
                let mut rng = ChaCha8Rng::seed_from_u64(5);
                let (total, parts) = total(&mut objective, &sample, &mut rng);
                assert!(total.is_finite() && total > 0.0, "{variant}: total {total}");
                assert_eq!(parts.occupancy.is_some(), variant == Variant::Full);
                assert_eq!(parts.view_refined.is_some(), variant == Variant::Full);
                let values = parts
                    .values(&Tensor::new(total, &Device::Cpu).unwrap())
                    .unwrap();
                assert!(
                    values.to_array().iter().all(|v| v.is_finite()),
                    "{variant}: {values:?}"
                );
            }
        }
    }

    #[test]
    fn a_few_adam_steps_on_one_view_reduce_the_loss() {
        let net = GraspNet::new(Config::tiny(), 3).unwrap();
        let mut objective = GraspObjective::new(net, 500);
        let mut adam = Adam::new(
            &objective.vars(),
            AdamParams {
                lr: 3e-3,
                ..AdamParams::default()
            },
        )
        .unwrap();
        let sample = cube_sample(Augmentation::identity());
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (first, _) = total(&mut objective, &sample, &mut rng);
        for _ in 0..12 {
            let parts = objective.loss(&sample, &mut rng).unwrap();
            let loss = parts.total(&LossWeights::default()).unwrap();
            let updated = adam.step(&loss.backward().unwrap()).unwrap();
            assert!(updated > 10, "only {updated} parameters got a gradient");
        }
        let (last, _) = total(&mut objective, &sample, &mut rng);
        assert!(last < 0.8 * first, "loss {first} -> {last}");
    }

    /// The largest spread, over the views, of the view scores across the
    /// grasp points of `sample`: 0 when the view head outputs one vector for
    /// every grasp point (its hidden units dead).
    fn view_score_spread(net: &GraspNet, sample: &TrainSample) -> f32 {
        let s1 = net
            .forward_stage1(&[&sample.points], 1, crate::model::Mode::Infer)
            .unwrap();
        let scores = s1.view_scores.to_vec2::<f32>().unwrap();
        (0..scores[0].len())
            .map(|v| {
                let column = scores.iter().map(|row| row[v]);
                let (lo, hi) =
                    column.fold((f32::MAX, f32::MIN), |(lo, hi), x| (lo.min(x), hi.max(x)));
                hi - lo
            })
            .fold(0.0, f32::max)
    }

    /// A smoke test of training the live-heads, residual-refinement config:
    /// Adam steps run and the view scores still differ across grasp points.
    /// It does not tell live heads from dead ones on this tiny sample (a ReLU
    /// head passes too); `model::params::tests::
    /// live_heads_pass_gradient_to_units_that_are_off` tests the mechanism.
    #[test]
    fn a_live_heads_model_trains_and_its_view_scores_vary() {
        let config = Config {
            live_heads: true,
            residual_refinement: true,
            ..Config::tiny()
        };
        let mut objective = GraspObjective::new(GraspNet::new(config, 3).unwrap(), 500);
        let mut adam = Adam::new(&objective.vars(), AdamParams::default()).unwrap();
        let sample = cube_sample(Augmentation::identity());
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..40 {
            let parts = objective.loss(&sample, &mut rng).unwrap();
            let loss = parts.total(&LossWeights::default()).unwrap();
            adam.step(&loss.backward().unwrap()).unwrap();
        }
        objective.net.refresh_inference_weights().unwrap();
        let spread = view_score_spread(&objective.net, &sample);
        assert!(
            spread > 1e-3,
            "view scores spread {spread} across grasp points"
        );
    }

    #[test]
    fn view_sampling_follows_the_normalised_scores() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        // Normalised weights 0, 1/3, 1 → picks 1 and 2 in ratio 1:3, never 0.
        let scores = [1.0f32, 2.0, 4.0];
        let mut counts = [0usize; 3];
        for _ in 0..4000 {
            counts[sample_view(&scores, &mut rng)] += 1;
        }
        assert_eq!(counts[0], 0);
        let ratio = counts[2] as f64 / counts[1] as f64;
        assert!((2.6..3.4).contains(&ratio), "{counts:?}");
        assert_eq!(
            sample_view(&[0.5, 0.5], &mut rng),
            0,
            "flat scores fall back to the argmax"
        );
    }
}
