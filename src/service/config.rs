//! Server configuration: built-in defaults, overridden by a TOML file, then by
//! environment variables and command-line flags (see `cli::serve`). The whole
//! configuration is validated before any port is bound.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, bail, ensure};
use serde::{Deserialize, Serialize};

use crate::batch::BatchConfig;
use crate::planner::DEFAULT_MIN_POINTS;
use crate::service::core::Settings;
use crate::service::decode::Limits;

/// Where the trained weights ship.
pub const DEFAULT_WEIGHTS: &str = "models/occugrasp-cpu.safetensors";
/// Points in a 1280 × 720 cloud: the default maximum.
pub const DEFAULT_MAX_POINTS: usize = 1280 * 720;
/// Largest message or body (64 MiB): a 1280 × 720 cloud as packed f32 is
/// 11 MB, as JSON text about 30 MB.
pub const DEFAULT_MAX_MESSAGE_BYTES: usize = 64 << 20;

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    pub grpc: GrpcListener,
    pub http: HttpListener,
    pub zenoh: ZenohConfig,
    pub model: ModelConfig,
    pub batch: BatchSection,
    pub limits: LimitsSection,
    pub log: LogConfig,
}

/// A TCP listener: host:port; port 0 lets the OS choose (the bound address is
/// logged).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GrpcListener {
    pub enabled: bool,
    pub addr: String,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HttpListener {
    pub enabled: bool,
    pub addr: String,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ZenohConfig {
    pub enabled: bool,
    /// Endpoints to listen on (ignored when `config_file` is set).
    pub listen: Vec<String>,
    /// Endpoints to connect to, e.g. a zenohd router (ignored with `config_file`).
    pub connect: Vec<String>,
    /// A standard zenoh json5 configuration (router mode, TLS, access control).
    pub config_file: Option<PathBuf>,
    /// Key prefix: `<prefix>/plan`, `<prefix>/cloud/*`, `<prefix>/grasps/*`.
    pub prefix: String,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelConfig {
    pub weights: PathBuf,
    /// Serve seeded, untrained weights of the cpu preset instead of `weights`
    /// (development and tests only).
    pub init_seed: Option<u64>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BatchSection {
    pub max_batch: usize,
    pub max_delay_ms: u64,
    pub queue_capacity: usize,
    pub workers: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LimitsSection {
    pub min_points: usize,
    pub max_points: usize,
    pub max_message_bytes: usize,
    pub default_timeout_ms: u64,
    pub max_timeout_ms: u64,
    pub retry_after_s: u64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LogConfig {
    /// "text" or "json".
    pub format: String,
    /// A `tracing` filter, e.g. "info" or "occugrasp=debug,info".
    pub filter: String,
}

impl Default for GrpcListener {
    fn default() -> Self {
        Self {
            enabled: true,
            addr: "127.0.0.1:50051".into(),
        }
    }
}

impl Default for HttpListener {
    fn default() -> Self {
        Self {
            enabled: true,
            addr: "127.0.0.1:8080".into(),
        }
    }
}

impl Default for ZenohConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            listen: vec!["tcp/127.0.0.1:7447".into()],
            connect: Vec::new(),
            config_file: None,
            prefix: "occugrasp".into(),
        }
    }
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            weights: DEFAULT_WEIGHTS.into(),
            init_seed: None,
        }
    }
}

impl Default for BatchSection {
    fn default() -> Self {
        let defaults = BatchConfig::default();
        Self {
            max_batch: defaults.max_batch,
            max_delay_ms: defaults.max_delay.as_millis() as u64,
            queue_capacity: defaults.queue_capacity,
            workers: defaults.workers,
        }
    }
}

impl Default for LimitsSection {
    fn default() -> Self {
        Self {
            min_points: DEFAULT_MIN_POINTS,
            max_points: DEFAULT_MAX_POINTS,
            max_message_bytes: DEFAULT_MAX_MESSAGE_BYTES,
            default_timeout_ms: 10_000,
            max_timeout_ms: 60_000,
            retry_after_s: 1,
        }
    }
}

impl Default for LogConfig {
    fn default() -> Self {
        Self {
            format: "text".into(),
            filter: "info".into(),
        }
    }
}

impl Config {
    /// Reads a TOML file; missing keys keep their defaults, unknown keys are errors.
    pub fn from_file(path: &std::path::Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading config {}", path.display()))?;
        toml::from_str(&text).with_context(|| format!("parsing config {}", path.display()))
    }

    /// Checks everything that can be checked before binding a port.
    pub fn validate(&self) -> anyhow::Result<()> {
        if self.grpc.enabled {
            parse_addr(&self.grpc.addr).context("grpc.addr")?;
        }
        if self.http.enabled {
            parse_addr(&self.http.addr).context("http.addr")?;
        }
        ensure!(
            self.grpc.enabled || self.http.enabled || self.zenoh.enabled,
            "every transport is disabled"
        );
        if self.grpc.enabled && self.http.enabled {
            let (g, h) = (parse_addr(&self.grpc.addr)?, parse_addr(&self.http.addr)?);
            ensure!(
                g.port() == 0 || g != h,
                "grpc.addr and http.addr are both {g}"
            );
        }
        if self.zenoh.enabled {
            match &self.zenoh.config_file {
                Some(file) => ensure!(
                    file.is_file(),
                    "zenoh.config_file {} does not exist",
                    file.display()
                ),
                None => {
                    ensure!(
                        !self.zenoh.listen.is_empty() || !self.zenoh.connect.is_empty(),
                        "zenoh needs a listen or connect endpoint"
                    );
                    for endpoint in self.zenoh.listen.iter().chain(&self.zenoh.connect) {
                        ensure!(
                            endpoint.starts_with("tcp/"),
                            "zenoh endpoint {endpoint:?}: only tcp/ is built in"
                        );
                    }
                }
            }
            ensure!(
                !self.zenoh.prefix.is_empty() && !self.zenoh.prefix.contains(['*', '$', '?', '#']),
                "zenoh.prefix {:?} must be a plain key expression",
                self.zenoh.prefix
            );
        }
        if self.model.init_seed.is_none() && !self.model.weights.is_file() {
            bail!(
                "model weights {} not found. Train and export them (`occugrasp train`, see the README), point to \
                 a weights file with --weights PATH (or OCCUGRASP_WEIGHTS, or model.weights in the config file), \
                 or serve seeded UNTRAINED weights for development with --init-seed 0",
                self.model.weights.display()
            );
        }
        let b = &self.batch;
        ensure!(
            (1..=256).contains(&b.max_batch),
            "batch.max_batch must be in 1..=256, got {}",
            b.max_batch
        );
        ensure!(
            b.max_delay_ms <= 1000,
            "batch.max_delay_ms must be at most 1000, got {}",
            b.max_delay_ms
        );
        ensure!(
            b.queue_capacity >= 1,
            "batch.queue_capacity must be at least 1"
        );
        ensure!(
            (1..=64).contains(&b.workers),
            "batch.workers must be in 1..=64, got {}",
            b.workers
        );
        let l = &self.limits;
        ensure!(l.min_points >= 1, "limits.min_points must be at least 1");
        ensure!(
            l.max_points >= l.min_points,
            "limits.max_points must be at least limits.min_points"
        );
        ensure!(
            l.max_message_bytes >= 1024,
            "limits.max_message_bytes must be at least 1024"
        );
        ensure!(
            l.default_timeout_ms >= 1,
            "limits.default_timeout_ms must be positive"
        );
        ensure!(
            l.max_timeout_ms >= l.default_timeout_ms,
            "limits.max_timeout_ms must be >= default_timeout_ms"
        );
        ensure!(
            matches!(self.log.format.as_str(), "text" | "json"),
            "log.format must be \"text\" or \"json\""
        );
        tracing_subscriber::EnvFilter::try_new(&self.log.filter)
            .with_context(|| format!("log.filter {:?}", self.log.filter))?;
        Ok(())
    }

    /// The core's settings.
    pub fn settings(&self) -> Settings {
        Settings {
            limits: Limits {
                min_points: self.limits.min_points,
                max_points: self.limits.max_points,
                max_message_bytes: self.limits.max_message_bytes,
                max_timeout: Duration::from_millis(self.limits.max_timeout_ms),
            },
            batch: BatchConfig {
                max_batch: self.batch.max_batch,
                max_delay: Duration::from_millis(self.batch.max_delay_ms),
                queue_capacity: self.batch.queue_capacity,
                workers: self.batch.workers,
            },
            default_timeout: Duration::from_millis(self.limits.default_timeout_ms),
            retry_after: Duration::from_secs(self.limits.retry_after_s),
        }
    }
}

/// Parses a listener address (host:port).
pub fn parse_addr(addr: &str) -> anyhow::Result<SocketAddr> {
    addr.parse()
        .with_context(|| format!("{addr:?} is not an ip:port address"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dev() -> Config {
        let mut config = Config::default();
        config.model.init_seed = Some(0);
        config
    }

    #[test]
    fn defaults_are_loopback_and_valid_with_a_seed() {
        let config = dev();
        config.validate().unwrap();
        assert_eq!(
            parse_addr(&config.grpc.addr).unwrap().to_string(),
            "127.0.0.1:50051"
        );
        assert_eq!(config.zenoh.listen, vec!["tcp/127.0.0.1:7447".to_owned()]);
    }

    #[test]
    fn the_shipped_example_config_is_the_defaults() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy/occugrasp.toml");
        assert_eq!(Config::from_file(&path).unwrap(), Config::default());
    }

    #[test]
    fn missing_weights_say_how_to_get_them() {
        let mut config = Config::default();
        config.model.weights = "/nonexistent/w.safetensors".into();
        let message = config.validate().unwrap_err().to_string();
        assert!(
            message.contains("--weights") && message.contains("--init-seed"),
            "{message}"
        );
    }

    #[test]
    fn files_override_defaults_and_reject_unknown_keys() {
        let config: Config =
            toml::from_str("[batch]\nmax_batch = 4\n[model]\ninit_seed = 3\n").unwrap();
        assert_eq!((config.batch.max_batch, config.batch.max_delay_ms), (4, 0));
        assert!(toml::from_str::<Config>("[batch]\nmax_bacth = 4\n").is_err());
        let mut bad = dev();
        bad.http.addr = "localhost".into();
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("http.addr")
        );
        let mut bad = dev();
        bad.batch.max_batch = 0;
        assert!(bad.validate().is_err());
    }
}
