//! The server under test: the service's own startup ([`crate::service::server::start`])
//! in this process, loopback only, gRPC and HTTP on ports the OS picks, zenoh
//! with scouting off on an explicit `tcp/127.0.0.1:PORT` endpoint.

use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use tokio_util::sync::CancellationToken;

use crate::service::config::Config;
use crate::service::server::{self, Running};

/// How long the model may take to load and warm up.
const READY_TIMEOUT: Duration = Duration::from_secs(300);

/// Where the in-process server listens.
#[derive(Clone, Debug)]
pub struct Endpoints {
    pub grpc: String,
    pub http: String,
    pub zenoh: String,
}

/// A started in-process server.
pub struct InProcess {
    pub running: Running,
    pub endpoints: Endpoints,
}

/// A free loopback TCP port (bound, read, released; the server binds it again
/// at once, so another process taking it in between is unlikely).
fn free_port() -> anyhow::Result<u16> {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").context("finding a free port")?;
    Ok(listener.local_addr()?.port())
}

/// The server config: `base` (model and limits) with loopback listeners and
/// `max_batch`.
pub fn config(base: &Config, max_batch: usize) -> anyhow::Result<Config> {
    let mut config = base.clone();
    config.grpc.enabled = true;
    config.grpc.addr = "127.0.0.1:0".into();
    config.http.enabled = true;
    config.http.addr = "127.0.0.1:0".into();
    config.zenoh.enabled = true;
    config.zenoh.config_file = None;
    config.zenoh.connect = Vec::new();
    config.zenoh.listen = vec![format!("tcp/127.0.0.1:{}", free_port()?)];
    config.batch.max_batch = max_batch;
    Ok(config)
}

/// Starts the server and waits until it is ready (model loaded, warmed up).
pub async fn start(config: &Config) -> anyhow::Result<InProcess> {
    let shutdown = CancellationToken::new();
    let running = server::start(
        config,
        server::model_loader(&config.model),
        shutdown.clone(),
    )
    .await?;
    let started = Instant::now();
    while !running.service.is_ready() {
        if shutdown.is_cancelled() {
            // The loader failed and cancelled the server; `wait` returns why.
            return Err(running
                .wait()
                .await
                .err()
                .unwrap_or_else(|| anyhow::anyhow!("the server stopped")))
            .context("starting the in-process server");
        }
        if started.elapsed() > READY_TIMEOUT {
            bail!("the in-process server was not ready after {READY_TIMEOUT:?}");
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let grpc = running.grpc_addr.context("gRPC did not bind")?;
    let http = running.http_addr.context("HTTP did not bind")?;
    let zenoh = running
        .zenoh_listen
        .first()
        .cloned()
        .context("zenoh did not listen")?;
    Ok(InProcess {
        endpoints: Endpoints {
            grpc: format!("http://{grpc}"),
            http: format!("http://{http}"),
            zenoh,
        },
        running,
    })
}

impl InProcess {
    /// Graceful shutdown.
    pub async fn stop(self) -> anyhow::Result<()> {
        self.running.shutdown_token().cancel();
        self.running.wait().await
    }
}
