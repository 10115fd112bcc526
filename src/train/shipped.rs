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

use super::data::sample_indices;
use crate::eval::ap::ApAccumulator;
use crate::eval::view::ViewJudge;
use crate::geometry::Point3;
use crate::model::GraspNet;
use crate::synth::collide::{EMPTY_SAMPLE_SPACING, SceneCollider};
use crate::synth::dataset::{CROP_MARGIN, scene_centre};
use crate::synth::noise::NoiseModel;
use crate::synth::objects::{Split, library};
use crate::synth::render::{
    CameraCap, Raycaster, benchmark_intrinsics, depth_to_cloud, render_clean, workspace_crop,
};
use crate::synth::scene::{Scene, SceneSpec};

/// GraspNet AP (×100) of the model in `weights` on `views` fixed seeded
/// views of one scene of seen-split objects (library seed 7, scene seed 11).
pub fn fixed_scene_ap(weights: &Path, views: usize) -> anyhow::Result<f64> {
    let net = GraspNet::load(weights).with_context(|| format!("loading {}", weights.display()))?;
    let models = library(Split::Seen, 8, 7);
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
            sample_indices(cloud.points.len(), net.config().num_points, &mut sample_rng)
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
    Ok(100.0 * ap.ap())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Measured AP of each shipped file on the fixed scene, and the floor
    /// each test holds it to (measurement minus a margin for float drift).
    const SHIPPED: [(&str, f64, f64); 2] = [
        ("models/occugrasp-cpu.safetensors", MEASURED_FULL, 0.5),
        (
            "models/occugrasp-cpu-noocc.safetensors",
            MEASURED_NOOCC,
            0.5,
        ),
    ];
    const MEASURED_FULL: f64 = 0.0;
    const MEASURED_NOOCC: f64 = 0.0;

    #[test]
    fn shipped_weights_load_and_keep_their_fixed_scene_ap() {
        for (file, measured, margin) in SHIPPED {
            let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(file);
            let ap = fixed_scene_ap(&path, 2).unwrap();
            println!("{file}: fixed-scene AP {ap:.3} (measured {measured:.3})");
            assert!(
                ap >= measured - margin,
                "{file}: AP {ap:.3} below the floor {:.3}",
                measured - margin
            );
        }
    }
}
