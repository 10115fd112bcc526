//! `occugrasp synth`: generate a split of the synthetic benchmark, or draw a
//! preview of one scene.

use crate::synth::dataset::{FORMAT, Manifest, ObjectSource, VERSION, generate_all};
use crate::synth::library::{LibrarySource, SplitArg};
use crate::synth::noise::NoiseModel;
use crate::synth::objects::Library;
use crate::synth::render::CameraCap;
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
    /// Object library (`irregular`: half the objects are random lumps).
    #[arg(long, value_enum, default_value = "primitives")]
    pub library: Library,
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
    /// Depth noise σ per squared metre of depth (m⁻¹; `synth::noise`).
    #[arg(long, default_value_t = NoiseModel::default().sigma_per_m2)]
    pub noise_sigma: f32,
    /// Probability of dropping a pixel next to a depth jump.
    #[arg(long, default_value_t = NoiseModel::default().edge_drop)]
    pub noise_edge_drop: f32,
    /// Most missing discs per image (a RealSense's specular and texture holes).
    #[arg(long, default_value_t = NoiseModel::default().max_patches)]
    pub noise_patches: u32,
    /// Largest missing disc's radius in pixels at 640 pixels of width.
    #[arg(long, default_value_t = NoiseModel::default().patch_radius.1)]
    pub noise_patch_radius: f32,
    /// Lowest camera elevation above the table plane (degrees; lower hides
    /// more of each object behind its visible side and its neighbours).
    #[arg(long, default_value_t = CameraCap::default().elevation.0.to_degrees().round())]
    pub elevation_min: f32,
    /// Highest camera elevation above the table plane (degrees).
    #[arg(long, default_value_t = CameraCap::default().elevation.1.to_degrees().round())]
    pub elevation_max: f32,
}

impl Args {
    fn manifest(&self, source: &LibrarySource) -> Manifest {
        Manifest {
            format: FORMAT.into(),
            version: VERSION,
            split: self.split.name().into(),
            library: self.library,
            scenes: self.scenes,
            views: self.views,
            seed: self.seed,
            objects: (0..source.count()).map(|i| source.name(i)).collect(),
            objects_per_scene: (self.min_objects, self.max_objects),
            intrinsics: crate::synth::render::benchmark_intrinsics(self.downscale),
            noise: self.noise(),
            camera: self.camera(),
        }
    }

    /// The default camera cap with the `--elevation-*` range.
    fn camera(&self) -> CameraCap {
        CameraCap {
            elevation: (
                self.elevation_min.to_radians(),
                self.elevation_max.to_radians(),
            ),
            ..CameraCap::default()
        }
    }

    /// The default noise model with the `--noise-*` values.
    fn noise(&self) -> NoiseModel {
        let default = NoiseModel::default();
        NoiseModel {
            sigma_per_m2: self.noise_sigma,
            edge_drop: self.noise_edge_drop,
            max_patches: self.noise_patches,
            patch_radius: (default.patch_radius.0, self.noise_patch_radius),
            ..default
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
    anyhow::ensure!(
        args.noise_sigma >= 0.0 && (0.0..=1.0).contains(&args.noise_edge_drop),
        "--noise-sigma must be ≥ 0 and --noise-edge-drop in 0..=1"
    );
    anyhow::ensure!(
        args.noise_patch_radius >= NoiseModel::default().patch_radius.0,
        "--noise-patch-radius must be at least {} px",
        NoiseModel::default().patch_radius.0
    );
    anyhow::ensure!(
        (5.0..=90.0).contains(&args.elevation_min)
            && (args.elevation_min..=90.0).contains(&args.elevation_max),
        "--elevation-min and --elevation-max must satisfy 5 ≤ min ≤ max ≤ 90 (degrees)"
    );
    let started = Instant::now();
    let source = LibrarySource::new(
        args.library,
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

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(clap::Parser)]
    struct Command {
        #[command(flatten)]
        args: Args,
    }

    fn noise_of(flags: &[&str]) -> NoiseModel {
        let argv = ["synth", "--out", "x"].iter().chain(flags);
        Command::try_parse_from(argv).unwrap().args.noise()
    }

    #[test]
    fn noise_flags_change_only_their_own_constants() {
        assert_eq!(noise_of(&[]), NoiseModel::default());
        let heavy = noise_of(&[
            "--noise-patches",
            "120",
            "--noise-patch-radius",
            "20",
            "--noise-sigma",
            "0.008",
            "--noise-edge-drop",
            "0.9",
        ]);
        let default = NoiseModel::default();
        assert_eq!(
            heavy,
            NoiseModel {
                sigma_per_m2: 0.008,
                edge_drop: 0.9,
                max_patches: 120,
                patch_radius: (default.patch_radius.0, 20.0),
                ..default
            }
        );
    }

    #[test]
    fn out_of_range_noise_is_refused_before_anything_is_written() {
        for flags in [["--noise-patch-radius", "1"], ["--noise-edge-drop", "1.5"]] {
            let argv = ["synth", "--out", "/nonexistent/x"].iter().chain(&flags);
            let args = Command::try_parse_from(argv).unwrap().args;
            let error = run(args).unwrap_err().to_string();
            assert!(error.contains("--noise-"), "{error}");
        }
    }
}
