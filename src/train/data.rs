//! Training samples from the benchmark files: every view of every scene of
//! the training directories, loaded, cropped and sampled exactly as the
//! service preprocesses a request ([`crate::geometry::workspace::preprocess`],
//! table-plane crop), labelled per point, and augmented (GSNet §2.10).
//!
//! Samples are built on the loader thread; the scene (exact shapes, labels
//! and collision masks) travels with the sample because the seed targets can
//! only be assembled once the network has chosen its grasp points.

use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::Arc;

use anyhow::Context;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::augment::Augmentation;
use crate::geometry::workspace::{CropMode, preprocess};
use crate::geometry::{Isometry3, Point3};
use crate::synth::dataset::{LoadedScene, Manifest, ObjectSource, load_scene, load_view, read_manifest};
use crate::synth::library::{LibrarySource, SplitArg};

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
    pub fn open(dir: &Path, objects: usize, library_seed: u64, cache: &Path) -> anyhow::Result<Self> {
        let manifest = read_manifest(dir)?;
        let split = SplitArg::from_str(&manifest.split).map_err(anyhow::Error::msg)?;
        let source = LibrarySource::new(split.split(), objects, library_seed, cache)?;
        let names: Vec<String> = (0..source.count()).map(|i| source.name(i)).collect();
        anyhow::ensure!(
            names == manifest.objects,
            "{}: made from another object library (check --objects / --library-seed)",
            dir.display()
        );
        Ok(Self { dir: dir.to_path_buf(), manifest, source: Arc::new(source) })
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
        Self { splits, entries, num_points }
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Builds sample `index` with the step's RNG: crop + sample with a seed
    /// from `rng`, then the augmentation drawn from `rng`.
    pub fn prepare(&self, index: usize, rng: &mut ChaCha8Rng, augment: bool) -> anyhow::Result<TrainSample> {
        let &(d, scene_index, view_index) = self.entries.get(index).context("sample index out of range")?;
        let split = &self.splits[d];
        let scene = load_scene(&split.dir, scene_index, split.source.as_ref())?;
        let view = load_view(&split.dir, scene_index, view_index)?;
        let crop_seed: u64 = rng.random();
        let pre = preprocess(&view.cloud.points, CropMode::Table, self.num_points, MIN_POINTS, crop_seed)
            .with_context(|| format!("{} scene {scene_index} view {view_index}", split.dir.display()))?;
        let augmentation = if augment { Augmentation::sample(rng) } else { Augmentation::identity() };
        let points = pre.points.iter().map(|p| augmentation.apply(p)).collect();
        let objectness = pre.source_index.iter().map(|&i| u32::from(view.cloud.ids[i] > 0)).collect();
        let graspness = pre.source_index.iter().map(|&i| view.point_graspness[i]).collect();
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
