//! The object library of one split with its per-object labels and 8 mm model
//! points, as the [`ObjectSource`] that dataset generation and evaluation use;
//! plus the scene preview.

use crate::geometry::Point3;
use crate::grasp::nms::{NmsConfig, grasp_nms};
use crate::synth::collide::{EMPTY_SAMPLE_SPACING, SceneCollider};
use crate::synth::dataset::{Manifest, ObjectSource, generate_scene};
use crate::synth::labels::{LabelConfig, ObjectLabels, load_or_compute};
use crate::synth::objects::{Library, ObjectModel, Split, library};
use anyhow::Context;
use rayon::prelude::*;
use std::path::Path;
use std::sync::Arc;

/// `--split` on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum SplitArg {
    /// Training families and size ranges.
    Seen,
    /// Training families, proportions outside the training ranges.
    Similar,
    /// Families never used in training.
    Novel,
}

impl SplitArg {
    /// The library split.
    pub fn split(self) -> Split {
        match self {
            SplitArg::Seen => Split::Seen,
            SplitArg::Similar => Split::Similar,
            SplitArg::Novel => Split::Novel,
        }
    }

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        self.split().name()
    }
}

impl std::str::FromStr for SplitArg {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "seen" => Ok(SplitArg::Seen),
            "similar" => Ok(SplitArg::Similar),
            "novel" => Ok(SplitArg::Novel),
            other => Err(format!("unknown split `{other}` (seen, similar, novel)")),
        }
    }
}

/// The first `count` objects of a split of a library, with labels and model points.
pub struct LibrarySource {
    models: Vec<ObjectModel>,
    points: Vec<Vec<Point3>>,
    labels: Vec<Arc<ObjectLabels>>,
}

impl LibrarySource {
    /// Builds the library and computes (or loads from `cache`) every object's labels.
    pub fn new(
        kind: Library,
        split: Split,
        count: usize,
        seed: u64,
        cache: &Path,
    ) -> anyhow::Result<Self> {
        anyhow::ensure!(count >= 1, "the library needs at least one object");
        let models = library(kind, split, count, seed);
        let points = models
            .par_iter()
            .map(|m| m.surface_points(EMPTY_SAMPLE_SPACING))
            .collect();
        std::fs::create_dir_all(cache).with_context(|| format!("creating {}", cache.display()))?;
        let config = LabelConfig::default();
        let labels = models
            .par_iter()
            .map(|m| {
                load_or_compute(m, &config, cache)
                    .map(Arc::new)
                    .with_context(|| format!("labels of {}", m.name))
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        Ok(Self {
            models,
            points,
            labels,
        })
    }

    /// Rebuilds the library the dataset in `dir` (its `manifest`) was made
    /// from, checking the object names match (a different `count` or `seed`
    /// gives other objects).
    pub fn for_dataset(
        dir: &Path,
        manifest: &Manifest,
        count: usize,
        seed: u64,
        cache: &Path,
    ) -> anyhow::Result<Self> {
        let split: Split = manifest.split.parse().map_err(anyhow::Error::msg)?;
        let source = Self::new(manifest.library, split, count, seed, cache)?;
        let names: Vec<String> = (0..source.count()).map(|i| source.name(i)).collect();
        anyhow::ensure!(
            names == manifest.objects,
            "{}: the dataset was made from another object library (check --objects / --library-seed)",
            dir.display()
        );
        Ok(source)
    }
}

impl ObjectSource for LibrarySource {
    fn models(&self) -> &[ObjectModel] {
        &self.models
    }
    fn model_points(&self, index: usize) -> &[Point3] {
        &self.points[index]
    }
    fn labels(&self, index: usize) -> anyhow::Result<Arc<ObjectLabels>> {
        self.labels
            .get(index)
            .cloned()
            .with_context(|| format!("no object {index} in the library"))
    }
}

/// Renders view 0 of scene `scene` and draws `count` oracle label grasps
/// (spread over the objects by NMS) into a PNG at `out`.
pub fn write_preview(
    source: &dyn ObjectSource,
    manifest: &Manifest,
    scene: usize,
    count: usize,
    out: &Path,
) -> anyhow::Result<()> {
    use crate::eval::planners::{GraspSource, Oracle, ViewInput};
    let one_view = Manifest {
        views: 1,
        ..manifest.clone()
    };
    let record = generate_scene(source, &one_view, scene)?;
    let view = &record.views[0];
    let collider = SceneCollider::new(&record.scene, |i| source.model_points(i));
    let input = ViewInput {
        scene_index: scene,
        view_index: 0,
        cloud: &view.cloud,
        table_from_camera: view.table_from_camera,
        scene: &record.scene,
        labels: &record.labels,
        collider: &collider,
        models: source.models(),
    };
    let grasps = Oracle {
        per_object: 50,
        seed: 0,
    }
    .plan(&input)?
    .grasps;
    // Round-robin over objects after NMS, so every object shows a grasp.
    let kept: Vec<_> = grasp_nms(&grasps, &NmsConfig::default())
        .into_iter()
        .map(|i| grasps[i])
        .collect();
    let mut chosen = Vec::new();
    for round in 0.. {
        let before = chosen.len();
        for o in &record.scene.objects {
            if let Some(g) = kept
                .iter()
                .filter(|g| g.object_id == o.id as i32)
                .nth(round)
                && chosen.len() < count
            {
                chosen.push(*g);
            }
        }
        if chosen.len() == before || chosen.len() >= count {
            break;
        }
    }
    let image = crate::synth::preview::preview(view, &manifest.intrinsics, &chosen);
    image.write_png(out)?;
    println!(
        "preview of {} scene {scene}: {} objects, {} cloud points, {} grasps drawn -> {}",
        manifest.split,
        record.scene.objects.len(),
        view.cloud.points.len(),
        chosen.len(),
        out.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::dataset::tests::toy_manifest;

    #[test]
    fn a_dataset_reopens_only_with_the_library_it_was_made_from() {
        let cache = std::env::temp_dir().join(format!("occugrasp-lib-{}", std::process::id()));
        let dir = Path::new("data/some-set");
        let made = LibrarySource::new(Library::Irregular, Split::Seen, 1, 0, &cache).unwrap();
        let manifest = Manifest {
            library: Library::Irregular,
            objects: vec![made.name(0)],
            ..toy_manifest()
        };
        let reopened = LibrarySource::for_dataset(dir, &manifest, 1, 0, &cache).unwrap();
        assert_eq!(reopened.name(0), made.name(0));
        // The same names read as the primitives library: refused.
        let primitives = Manifest {
            library: Library::Primitives,
            ..manifest.clone()
        };
        let Err(err) = LibrarySource::for_dataset(dir, &primitives, 1, 0, &cache) else {
            panic!("a primitives reading of an irregular dataset was accepted");
        };
        assert!(err.to_string().contains("another object library"), "{err}");
        let _ = std::fs::remove_dir_all(&cache);
    }
}
