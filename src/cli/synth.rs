//! `occugrasp synth`: generate a split of the synthetic benchmark, or draw a
//! preview of one scene.

use crate::synth::dataset::{FORMAT, Manifest, ObjectSource, VERSION, generate_all};
use crate::synth::library::{LibrarySource, SplitArg};
use crate::synth::noise::NoiseModel;
use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `occugrasp synth`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Library split the objects come from.
    #[arg(long, value_enum, default_value = "seen")]
    pub split: SplitArg,
    /// Number of scenes.
    #[arg(long, default_value_t = 100)]
    pub scenes: usize,
    /// Views per scene.
    #[arg(long, default_value_t = 4)]
    pub views: usize,
    /// Scene seed (scene i is drawn from split, i and this seed).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output directory (dataset), or the PNG file with --preview.
    #[arg(long)]
    pub out: PathBuf,
    /// Number of library objects the scenes draw from.
    #[arg(long, default_value_t = 24)]
    pub objects: usize,
    /// Seed of the object library.
    #[arg(long, default_value_t = 0)]
    pub library_seed: u64,
    /// Label cache directory (per-object labels, computed once).
    #[arg(long, default_value = "data/cache")]
    pub cache: PathBuf,
    /// Fewest objects per scene.
    #[arg(long, default_value_t = 5)]
    pub min_objects: usize,
    /// Most objects per scene.
    #[arg(long, default_value_t = 10)]
    pub max_objects: usize,
    /// Image downscale factor from the D435's 1280x720 (2 = 640x360).
    #[arg(long, default_value_t = 2)]
    pub downscale: u32,
    /// Draw scene SCENE (view 0) with a few label grasps into the PNG at --out
    /// instead of generating a dataset.
    #[arg(long, value_name = "SCENE")]
    pub preview: Option<usize>,
    /// Label grasps drawn by --preview.
    #[arg(long, default_value_t = 12)]
    pub preview_grasps: usize,
}

impl Args {
    fn manifest(&self, source: &LibrarySource) -> Manifest {
        Manifest {
            format: FORMAT.into(),
            version: VERSION,
            split: self.split.name().into(),
            scenes: self.scenes,
            views: self.views,
            seed: self.seed,
            objects: (0..source.count()).map(|i| source.name(i)).collect(),
            objects_per_scene: (self.min_objects, self.max_objects),
            intrinsics: crate::synth::render::benchmark_intrinsics(self.downscale),
            noise: NoiseModel::default(),
        }
    }
}

/// Runs `occugrasp synth`.
pub fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.downscale >= 1 && args.downscale <= 16,
        "--downscale must be in 1..=16"
    );
    anyhow::ensure!(args.views >= 1, "--views must be at least 1");
    let started = Instant::now();
    let source = LibrarySource::new(
        args.split.split(),
        args.objects,
        args.library_seed,
        &args.cache,
    )?;
    let labels_s = started.elapsed().as_secs_f64();
    let manifest = args.manifest(&source);
    if let Some(scene) = args.preview {
        return crate::synth::library::write_preview(
            &source,
            &manifest,
            scene,
            args.preview_grasps,
            &args.out,
        );
    }
    let bar = ProgressBar::new(args.scenes as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{msg} [{elapsed_precise}] {wide_bar} {pos}/{len} scenes (eta {eta})",
        )
        .context("progress template")?,
    );
    bar.set_message(format!("synth {}", manifest.split));
    let done_before = (0..args.scenes)
        .filter(|&i| crate::synth::dataset::scene_complete(&args.out, i))
        .count();
    bar.inc(done_before as u64);
    let scenes_started = Instant::now();
    let generated = generate_all(&args.out, &source, &manifest, || bar.inc(1))?;
    bar.finish();
    let scenes_s = scenes_started.elapsed().as_secs_f64();
    println!(
        "{} scenes x {} views of split {} in {} ({} generated now, {} already there): labels {:.1} s, scenes {:.1} s ({:.2} s/scene)",
        args.scenes,
        args.views,
        manifest.split,
        args.out.display(),
        generated,
        done_before,
        labels_s,
        scenes_s,
        scenes_s / generated.max(1) as f64
    );
    Ok(())
}
