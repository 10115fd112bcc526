//! `occugrasp serve`: the grasp-planning server.
//!
//! Configuration, lowest to highest precedence: built-in defaults, the TOML
//! file of `--config` (`OCCUGRASP_CONFIG`), environment variables
//! (`OCCUGRASP_*`, one per flag), command-line flags. The merged config is
//! validated before any port is bound. Ctrl-C or SIGTERM shuts down
//! gracefully: stop accepting, finish what was accepted, exit.

use std::path::PathBuf;

use anyhow::Context;
use tokio_util::sync::CancellationToken;

use crate::service::config::Config;
use crate::service::server;

/// Arguments of `occugrasp serve`.
#[derive(Debug, Default, clap::Args)]
pub struct Args {
    /// TOML configuration file (see deploy/occugrasp.toml).
    #[arg(long, env = "OCCUGRASP_CONFIG")]
    pub config: Option<PathBuf>,
    /// gRPC listen address [default: 127.0.0.1:50051].
    #[arg(long, env = "OCCUGRASP_GRPC_ADDR")]
    pub grpc_addr: Option<String>,
    /// HTTP listen address [default: 127.0.0.1:8080].
    #[arg(long, env = "OCCUGRASP_HTTP_ADDR")]
    pub http_addr: Option<String>,
    /// zenoh listen endpoint(s), comma-separated [default: tcp/127.0.0.1:7447].
    #[arg(long, env = "OCCUGRASP_ZENOH_LISTEN", value_delimiter = ',')]
    pub zenoh_listen: Option<Vec<String>>,
    /// zenoh endpoint(s) to connect to (e.g. a zenohd router), comma-separated.
    #[arg(long, env = "OCCUGRASP_ZENOH_CONNECT", value_delimiter = ',')]
    pub zenoh_connect: Option<Vec<String>>,
    /// A standard zenoh json5 config file (replaces listen/connect/scouting).
    #[arg(long, env = "OCCUGRASP_ZENOH_CONFIG")]
    pub zenoh_config: Option<PathBuf>,
    /// zenoh key prefix [default: occugrasp].
    #[arg(long, env = "OCCUGRASP_ZENOH_PREFIX")]
    pub zenoh_prefix: Option<String>,
    /// Do not serve gRPC.
    #[arg(long, env = "OCCUGRASP_NO_GRPC")]
    pub no_grpc: bool,
    /// Do not serve HTTP.
    #[arg(long, env = "OCCUGRASP_NO_HTTP")]
    pub no_http: bool,
    /// Do not serve zenoh.
    #[arg(long, env = "OCCUGRASP_NO_ZENOH")]
    pub no_zenoh: bool,
    /// Model weights [default: models/occugrasp-cpu.safetensors].
    #[arg(long, env = "OCCUGRASP_WEIGHTS")]
    pub weights: Option<PathBuf>,
    /// Serve seeded UNTRAINED weights of the cpu preset (development and tests).
    #[arg(long, env = "OCCUGRASP_INIT_SEED")]
    pub init_seed: Option<u64>,
    /// Requests per batch at most [default: 8].
    #[arg(long, env = "OCCUGRASP_MAX_BATCH")]
    pub max_batch: Option<usize>,
    /// How long a batch waits for more requests after its first (ms) [default: 0].
    #[arg(long, env = "OCCUGRASP_MAX_DELAY_MS")]
    pub max_delay_ms: Option<u64>,
    /// Requests waiting at most; more are refused with 503 / RESOURCE_EXHAUSTED [default: 64].
    #[arg(long, env = "OCCUGRASP_QUEUE_CAPACITY")]
    pub queue_capacity: Option<usize>,
    /// Inference worker threads [default: 1].
    #[arg(long, env = "OCCUGRASP_WORKERS")]
    pub workers: Option<usize>,
    /// Points (or depth pixels) per request at most [default: 921600].
    #[arg(long, env = "OCCUGRASP_MAX_POINTS")]
    pub max_points: Option<usize>,
    /// Largest message / body in bytes [default: 67108864].
    #[arg(long, env = "OCCUGRASP_MAX_MESSAGE_BYTES")]
    pub max_message_bytes: Option<usize>,
    /// Deadline of a request that sets none (ms) [default: 10000].
    #[arg(long, env = "OCCUGRASP_DEFAULT_TIMEOUT_MS")]
    pub default_timeout_ms: Option<u64>,
    /// Log format: text or json [default: text].
    #[arg(long, env = "OCCUGRASP_LOG_FORMAT")]
    pub log_format: Option<String>,
    /// Log filter, e.g. info or occugrasp=debug [default: info; RUST_LOG also works].
    #[arg(long, env = "OCCUGRASP_LOG")]
    pub log: Option<String>,
}

impl Args {
    /// Defaults ← config file ← env/flags.
    pub fn to_config(&self) -> anyhow::Result<Config> {
        let mut config = match &self.config {
            Some(path) => Config::from_file(path)?,
            None => Config::default(),
        };
        let set = |target: &mut String, value: &Option<String>| {
            if let Some(value) = value {
                target.clone_from(value);
            }
        };
        set(&mut config.grpc.addr, &self.grpc_addr);
        set(&mut config.http.addr, &self.http_addr);
        set(&mut config.zenoh.prefix, &self.zenoh_prefix);
        set(&mut config.log.format, &self.log_format);
        set(&mut config.log.filter, &self.log);
        if let Some(listen) = &self.zenoh_listen {
            config.zenoh.listen.clone_from(listen);
        }
        if let Some(connect) = &self.zenoh_connect {
            config.zenoh.connect.clone_from(connect);
        }
        if self.zenoh_config.is_some() {
            config.zenoh.config_file.clone_from(&self.zenoh_config);
        }
        config.grpc.enabled &= !self.no_grpc;
        config.http.enabled &= !self.no_http;
        config.zenoh.enabled &= !self.no_zenoh;
        if let Some(weights) = &self.weights {
            config.model.weights.clone_from(weights);
        }
        config.model.init_seed = self.init_seed.or(config.model.init_seed);
        let numbers = [
            (&mut config.batch.max_batch, self.max_batch),
            (&mut config.batch.queue_capacity, self.queue_capacity),
            (&mut config.batch.workers, self.workers),
            (&mut config.limits.max_points, self.max_points),
            (&mut config.limits.max_message_bytes, self.max_message_bytes),
        ];
        for (target, value) in numbers {
            if let Some(value) = value {
                *target = value;
            }
        }
        if let Some(ms) = self.max_delay_ms {
            config.batch.max_delay_ms = ms;
        }
        if let Some(ms) = self.default_timeout_ms {
            config.limits.default_timeout_ms = ms;
        }
        Ok(config)
    }
}

/// Installs the tracing subscriber (text or JSON lines on stderr).
pub fn init_logging(config: &Config) -> anyhow::Result<()> {
    let filter = match std::env::var("RUST_LOG") {
        Ok(filter) if !filter.is_empty() => filter,
        _ => config.log.filter.clone(),
    };
    let filter = tracing_subscriber::EnvFilter::try_new(&filter)
        .with_context(|| format!("log filter {filter:?}"))?;
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    let installed = match config.log.format.as_str() {
        "json" => builder.json().try_init(),
        _ => builder.try_init(),
    };
    installed.map_err(|e| anyhow::anyhow!("installing the log subscriber: {e}"))
}

/// Runs `occugrasp serve`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let config = args.to_config()?;
    config.validate()?;
    init_logging(&config)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async move {
        let shutdown = CancellationToken::new();
        let loader = server::model_loader(&config.model);
        let running = server::start(&config, loader, shutdown.clone()).await?;
        tokio::spawn(async move {
            wait_for_signal().await;
            tracing::info!("shutdown requested: no new requests; finishing accepted ones");
            shutdown.cancel();
        });
        running.wait().await
    })
}

async fn wait_for_signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        let mut terminate =
            match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                Ok(signal) => signal,
                Err(_) => {
                    let _ = ctrl_c.await;
                    return;
                }
            };
        tokio::select! {
            _ = ctrl_c => {}
            _ = terminate.recv() => {}
        }
    }
    #[cfg(not(unix))]
    let _ = ctrl_c.await;
}
