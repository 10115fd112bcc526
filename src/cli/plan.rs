//! `occugrasp plan FILE [--server URL]`: one point-cloud file (PLY, PCD or
//! NPY) in, the grasps as JSON (the HTTP response shape) on stdout. With
//! `--server` the file is posted to a running server's `POST /v1/grasps`;
//! without it the model runs in-process.

use std::path::PathBuf;

use anyhow::{Context, bail};

use crate::planner::{GraspModel, PlanInput, Planner};
use crate::service::config::ModelConfig;
use crate::service::decode::{CloudFile, decode_options};
use crate::service::{core, json, proto, server};

/// Arguments of `occugrasp plan`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Point-cloud file: .ply, .pcd or .npy (an (N, 3) array), camera frame, metres.
    pub file: PathBuf,
    /// A running server, e.g. http://127.0.0.1:8080 (default: plan in-process).
    #[arg(long, env = "OCCUGRASP_SERVER")]
    pub server: Option<String>,
    /// Grasps returned at most (1..=1024).
    #[arg(long, default_value_t = 50)]
    pub max_grasps: i32,
    /// Seeds point sampling and FPS.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Skip the collision check.
    #[arg(long)]
    pub no_collision_check: bool,
    /// Drop grasps scoring below this.
    #[arg(long)]
    pub min_score: Option<f32>,
    /// Drop grasps wider than the gripper opens (m).
    #[arg(long)]
    pub max_opening: Option<f32>,
    /// Open every grasp this much wider than the model's width (m, 0..=0.1)
    /// [default: the service's 0.02].
    #[arg(long)]
    pub width_margin: Option<f32>,
    /// In-process only: model weights [default: models/occugrasp-cpu.safetensors].
    #[arg(long, env = "OCCUGRASP_WEIGHTS")]
    pub weights: Option<PathBuf>,
    /// In-process only: seeded UNTRAINED cpu-preset weights instead of a file.
    #[arg(long)]
    pub init_seed: Option<u64>,
}

/// Runs `occugrasp plan`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let format = CloudFile::from_path(&args.file).with_context(|| {
        format!(
            "{}: the extension must be .ply, .pcd or .npy",
            args.file.display()
        )
    })?;
    let bytes =
        std::fs::read(&args.file).with_context(|| format!("reading {}", args.file.display()))?;
    let answer = match &args.server {
        Some(url) => remote(&args, url, format, bytes)?,
        None => local(&args, format, &bytes)?,
    };
    println!("{}", serde_json::to_string_pretty(&answer)?);
    Ok(())
}

fn remote(
    args: &Args,
    url: &str,
    format: CloudFile,
    bytes: Vec<u8>,
) -> anyhow::Result<serde_json::Value> {
    let mut endpoint = format!(
        "{}/v1/grasps?max_grasps={}&seed={}&collision_check={}",
        url.trim_end_matches('/'),
        args.max_grasps,
        args.seed,
        !args.no_collision_check
    );
    for (name, value) in [
        ("min_score", args.min_score),
        ("max_opening", args.max_opening),
        ("width_margin", args.width_margin),
    ] {
        if let Some(value) = value {
            endpoint.push_str(&format!("&{name}={value}"));
        }
    }
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let response = reqwest::Client::new()
            .post(&endpoint)
            .header("content-type", format.media_type())
            .body(bytes)
            .send()
            .await
            .with_context(|| format!("POST {endpoint}"))?;
        let status = response.status();
        let body: serde_json::Value = response
            .json()
            .await
            .context("reading the server's JSON answer")?;
        if !status.is_success() {
            bail!("the server answered {status}: {body}");
        }
        Ok(body)
    })
}

fn local(args: &Args, format: CloudFile, bytes: &[u8]) -> anyhow::Result<serde_json::Value> {
    let cloud = format.read(bytes)?;
    let mut model_config = ModelConfig {
        init_seed: args.init_seed,
        ..ModelConfig::default()
    };
    if let Some(weights) = &args.weights {
        model_config.weights.clone_from(weights);
    }
    if model_config.init_seed.is_none() && !model_config.weights.is_file() {
        bail!(
            "model weights {} not found: pass --weights PATH, --init-seed N (untrained, for development), \
             or --server URL",
            model_config.weights.display()
        );
    }
    let model: std::sync::Arc<dyn GraspModel> = server::model_loader(&model_config)()?;
    let planner = Planner::new(model);
    // The options go through the service's own checks and defaults.
    let options = decode_options(proto::PlanOptions {
        max_grasps: Some(args.max_grasps),
        min_score: args.min_score,
        collision_check: Some(!args.no_collision_check),
        seed: Some(args.seed),
        max_opening: args.max_opening,
        width_margin: args.width_margin,
        ..Default::default()
    })?;
    let output = planner.plan(&PlanInput {
        cloud,
        labels: None,
        options,
    })?;
    let stages = output.stage_ms.clone();
    let model_id = planner.model_info().model_id.clone();
    let response = core::encode_response(output, stages, &model_id, "local".to_owned());
    Ok(serde_json::to_value(json::PlanResponse::from(response))?)
}
