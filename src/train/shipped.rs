//! Guards on the shipped weight files (`models/*.safetensors`): each loads,
//! and on one fixed seeded scene (built here from the seeded object library,
//! settled and rendered exactly as the benchmark does, no stored data) its
//! GraspNet AP stays above a floor set from the measured value minus a
//! margin. A broken file, a decode regression or a preprocessing change that
//! shifts the inputs away from training shows up as an AP drop.

use std::path::Path;

use anyhow::Context;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::eval::ap::ApAccumulator;
use crate::eval::view::ViewJudge;
use crate::geometry::Point3;
use crate::geometry::workspace::sample_indices_with;
use crate::model::GraspNet;
use crate::synth::collide::{EMPTY_SAMPLE_SPACING, SceneCollider};
use crate::synth::dataset::{CROP_MARGIN, scene_centre};
use crate::synth::noise::NoiseModel;
use crate::synth::objects::{Library, Split, library};
use crate::synth::render::{
    CameraCap, Raycaster, benchmark_intrinsics, depth_to_cloud, render_clean, workspace_crop,
};
use crate::synth::scene::{Scene, SceneSpec};

/// GraspNet AP (in %, as the evaluator reports it) of the model in `weights`
/// on `views` fixed seeded views of one scene of seen-split objects (library
/// seed 7, scene seed 11), with the default [`crate::model::Readout`].
/// Fails when the file does not load or the model fails on a view.
pub fn fixed_scene_ap(weights: &Path, views: usize) -> anyhow::Result<f64> {
    let net = GraspNet::load(weights).with_context(|| format!("loading {}", weights.display()))?;
    let models = library(Library::Primitives, Split::Seen, 8, 7);
    let shapes: Vec<_> = models.iter().map(|m| m.shape.clone()).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let scene = Scene::generate(
        &shapes,
        SceneSpec {
            min_objects: 5,
            max_objects: 5,
        },
        &mut rng,
    )?;
    let model_points: Vec<Vec<Point3>> = models
        .iter()
        .map(|m| m.surface_points(EMPTY_SAMPLE_SPACING))
        .collect();
    let collider = SceneCollider::new(&scene, |i| model_points[i].as_slice());
    let intrinsics = benchmark_intrinsics(2);
    let raycaster = Raycaster::new(&scene);
    let centre = scene_centre(&scene);
    let mut ap = ApAccumulator::default();
    for _ in 0..views {
        let camera = CameraCap::default().sample(&centre, &mut rng);
        let clean = render_clean(&raycaster, &intrinsics, &camera);
        let depth = NoiseModel::default().apply(&clean, &mut rng);
        let cloud = workspace_crop(
            &depth_to_cloud(&intrinsics, &depth, &clean.ids),
            &camera,
            CROP_MARGIN,
        );
        let mut sample_rng = ChaCha8Rng::seed_from_u64(0);
        let points: Vec<Point3> =
            sample_indices_with(cloud.points.len(), net.config().num_points, &mut sample_rng)
                .iter()
                .map(|&i| cloud.points[i])
                .collect();
        let inference = net
            .infer(&[points.as_slice()], 0)?
            .pop()
            .context("no inference")?;
        let judge = ViewJudge {
            scene: &scene,
            collider: &collider,
            models: &models,
            table_from_camera: camera,
        };
        ap.add(&judge.score(&inference.grasps).precision);
    }
    Ok(ap.ap())
}

/// The AP floor a model card states, from its line
/// `fixed-scene AP floor: <number>` (the measured AP minus a margin).
pub fn card_floor(card: &str) -> Option<f64> {
    card.lines().find_map(|line| {
        line.split_once("fixed-scene AP floor:")
            .and_then(|(_, v)| v.trim().trim_matches('*').trim().parse().ok())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn card_floor_reads_the_stated_line() {
        assert_eq!(
            card_floor("# card\n- fixed-scene AP floor: 1.25\n"),
            Some(1.25)
        );
        assert_eq!(card_floor("no floor here"), None);
    }

    /// Each shipped file loads and keeps the fixed-scene AP its model card
    /// states as the floor (measurement minus margin, written by the trainer).
    #[test]
    fn shipped_weights_load_and_keep_their_fixed_scene_ap() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
        for name in ["occugrasp-cpu", "occugrasp-cpu-noocc"] {
            let weights = root.join(format!("{name}.safetensors"));
            let card = std::fs::read_to_string(root.join(format!("{name}.md"))).unwrap();
            let floor = card_floor(&card)
                .unwrap_or_else(|| panic!("{name}.md states no fixed-scene AP floor"));
            let ap = fixed_scene_ap(&weights, 2).unwrap();
            println!("{name}: fixed-scene AP {ap:.3}, floor {floor:.3}");
            assert!(
                ap >= floor,
                "{name}: fixed-scene AP {ap:.3} below the floor {floor:.3}"
            );
        }
    }
}
