//! Training samples from the benchmark files: every view of every scene of
//! the training directories, loaded, sampled to the preset's point count,
//! labelled per point, and augmented (GSNet §2.10).
//!
//! The stored cloud is already GSNet's workspace crop (object box + 2 cm,
//! spec §2.1), so sampling is the only preprocessing left: N points without
//! replacement, padded with random duplicates when fewer exist (spec §2.1
//! step 3), with the service's own sampler ([`sample_indices_with`]). The
//! service's table-plane crop (`geometry::workspace`) keeps every object
//! point of such a crop but not every table point: see that module.
//!
//! Samples are built on the loader thread; the scene (exact shapes, labels
//! and collision masks) travels with the sample because the seed targets can
//! only be assembled once the network has chosen its grasp points.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::Context;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::augment::Augmentation;
use crate::geometry::workspace::sample_indices_with;
use crate::geometry::{Isometry3, Point3};
use crate::synth::dataset::{LoadedScene, Manifest, load_scene, load_view, read_manifest};
use crate::synth::library::LibrarySource;

/// Fewest valid points a training view must keep after the crop.
const MIN_POINTS: usize = 100;

/// One dataset directory with its object library.
pub struct SplitData {
    pub dir: PathBuf,
    pub manifest: Manifest,
    pub source: Arc<LibrarySource>,
}

impl SplitData {
    /// Opens `dir` and rebuilds its object library (`objects` objects from
    /// `library_seed`, labels from `cache`), checking it matches the manifest.
    pub fn open(
        dir: &Path,
        objects: usize,
        library_seed: u64,
        cache: &Path,
    ) -> anyhow::Result<Self> {
        let manifest = read_manifest(dir)?;
        let source = LibrarySource::for_dataset(dir, &manifest, objects, library_seed, cache)?;
        Ok(Self {
            dir: dir.to_path_buf(),
            manifest,
            source: Arc::new(source),
        })
    }
}

/// Every (directory, scene, view) of the training set, in a fixed order.
pub struct TrainSet {
    pub splits: Vec<SplitData>,
    pub entries: Vec<(usize, usize, usize)>,
    /// Points per sampled cloud.
    pub num_points: usize,
}

/// One prepared training view.
pub struct TrainSample {
    pub scene: LoadedScene,
    pub table_from_camera: Isometry3,
    /// Sampled, augmented camera-frame points.
    pub points: Vec<Point3>,
    /// Per point: 1 on an object, 0 on the table.
    pub objectness: Vec<u32>,
    /// Per point: the point graspness target (spec §3.4).
    pub graspness: Vec<f32>,
    pub augmentation: Augmentation,
    /// Seed of the network's own sampling for this step (grasp-point FPS).
    pub model_seed: u64,
}

impl TrainSet {
    pub fn new(splits: Vec<SplitData>, num_points: usize) -> Self {
        let mut entries = Vec::new();
        for (d, split) in splits.iter().enumerate() {
            for scene in 0..split.manifest.scenes {
                entries.extend((0..split.manifest.views).map(|view| (d, scene, view)));
            }
        }
        Self {
            splits,
            entries,
            num_points,
        }
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Builds sample `index` with the step's RNG: crop + sample with a seed
    /// from `rng`, then the augmentation drawn from `rng`.
    pub fn prepare(
        &self,
        index: usize,
        rng: &mut ChaCha8Rng,
        augment: bool,
    ) -> anyhow::Result<TrainSample> {
        let &(d, scene_index, view_index) = self
            .entries
            .get(index)
            .context("sample index out of range")?;
        let split = &self.splits[d];
        let scene = load_scene(&split.dir, scene_index, split.source.as_ref())?;
        let view = load_view(&split.dir, scene_index, view_index)?;
        let available = view.cloud.points.len();
        anyhow::ensure!(
            available >= MIN_POINTS,
            "{} scene {scene_index} view {view_index}: {available} points, at least {MIN_POINTS} needed",
            split.dir.display()
        );
        let chosen = sample_indices_with(available, self.num_points, rng);
        let augmentation = if augment {
            Augmentation::sample(rng)
        } else {
            Augmentation::identity()
        };
        let points = chosen
            .iter()
            .map(|&i| augmentation.apply(&view.cloud.points[i]))
            .collect();
        let objectness = chosen
            .iter()
            .map(|&i| u32::from(view.cloud.ids[i] > 0))
            .collect();
        let graspness = chosen.iter().map(|&i| view.point_graspness[i]).collect();
        Ok(TrainSample {
            scene,
            table_from_camera: view.table_from_camera,
            points,
            objectness,
            graspness,
            augmentation,
            model_seed: rng.random(),
        })
    }
}
