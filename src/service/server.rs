//! Startup and graceful shutdown of the whole server.
//!
//! [`start`] validates the configuration, binds every listener (logging the
//! bound addresses), starts the transports with the core NOT ready, then loads
//! and warms up the model on a blocking thread and flips readiness (gRPC
//! health SERVING, `/readyz` 200). Cancelling the shutdown token stops the
//! listeners from accepting; [`Running::wait`] lets the accepted requests
//! finish, then stops the batcher's workers.

use std::net::SocketAddr;
use std::sync::Arc;

use anyhow::Context;
use tokio::net::TcpListener;
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;

use crate::geometry::Point3;
use crate::planner::{GraspModel, PlanInput, PlanOptions, Planner};
use crate::service::config::{Config, parse_addr};
use crate::service::{Service, grpc, http, zenoh};

/// Builds the model (on a blocking thread): load weights or seed them.
pub type ModelLoader = Box<dyn FnOnce() -> anyhow::Result<Arc<dyn GraspModel>> + Send>;

/// The loader for the configured model: seeded untrained cpu-preset weights
/// with `init_seed`, else the weights file.
pub fn model_loader(config: &crate::service::config::ModelConfig) -> ModelLoader {
    let config = config.clone();
    Box::new(move || {
        let model: Arc<dyn GraspModel> = match config.init_seed {
            Some(seed) => Arc::new(crate::planner::ServedGraspNet::seeded(
                crate::model::Config::cpu(),
                seed,
            )?),
            None => Arc::new(crate::planner::ServedGraspNet::load(&config.weights)?),
        };
        Ok(model)
    })
}

/// A started server.
pub struct Running {
    /// Bound gRPC address (the OS's choice when the port was 0).
    pub grpc_addr: Option<SocketAddr>,
    pub http_addr: Option<SocketAddr>,
    /// The zenoh endpoints the session listens on.
    pub zenoh_listen: Vec<String>,
    pub service: Arc<Service>,
    shutdown: CancellationToken,
    transports: Vec<(&'static str, JoinHandle<anyhow::Result<()>>)>,
    loader: JoinHandle<anyhow::Result<()>>,
}

/// Validates `config`, binds, serves; the model loads in the background.
pub async fn start(
    config: &Config,
    loader: ModelLoader,
    shutdown: CancellationToken,
) -> anyhow::Result<Running> {
    config.validate()?;
    let grpc_listener = match config.grpc.enabled {
        true => Some(bind("grpc", &config.grpc.addr).await?),
        false => None,
    };
    let http_listener = match config.http.enabled {
        true => Some(bind("http", &config.http.addr).await?),
        false => None,
    };
    let zenoh_session = match config.zenoh.enabled {
        true => Some(zenoh::open(&config.zenoh).await?),
        false => None,
    };
    let service = Service::new(config.settings());
    let mut transports = Vec::new();
    let mut running = Running {
        grpc_addr: None,
        http_addr: None,
        zenoh_listen: Vec::new(),
        service: service.clone(),
        shutdown: shutdown.clone(),
        transports: Vec::new(),
        loader: tokio::spawn(async { Ok(()) }),
    };
    let mut health = None;
    if let Some(listener) = grpc_listener {
        let addr = listener.local_addr()?;
        let (reporter, task) = grpc::serve(service.clone(), listener, shutdown.clone()).await?;
        tracing::info!(%addr, "gRPC listening (occugrasp.v1.GraspPlanner, grpc.health.v1, reflection)");
        running.grpc_addr = Some(addr);
        health = Some(reporter);
        transports.push(("grpc", task));
    }
    if let Some(listener) = http_listener {
        let addr = listener.local_addr()?;
        transports.push((
            "http",
            http::serve(service.clone(), listener, shutdown.clone()),
        ));
        tracing::info!(%addr, "HTTP listening (POST /v1/grasps, /healthz, /readyz, /metrics, /v1/model)");
        running.http_addr = Some(addr);
    }
    if let Some(session) = zenoh_session {
        let prefix = config.zenoh.prefix.clone();
        let task = zenoh::serve(service.clone(), session, prefix.clone(), shutdown.clone()).await?;
        running.zenoh_listen = match &config.zenoh.config_file {
            Some(file) => vec![format!("(from {})", file.display())],
            None => config.zenoh.listen.clone(),
        };
        tracing::info!(listen = ?running.zenoh_listen, queryable = %format!("{prefix}/plan"),
            subscriber = %format!("{prefix}/cloud/*"), "zenoh session open");
        transports.push(("zenoh", task));
    }
    running.transports = transports;
    let min_points = config.limits.min_points;
    running.loader = tokio::spawn(load_and_warm_up(
        service, loader, min_points, health, shutdown,
    ));
    Ok(running)
}

async fn bind(name: &str, addr: &str) -> anyhow::Result<TcpListener> {
    let addr = parse_addr(addr).with_context(|| format!("{name}.addr"))?;
    TcpListener::bind(addr)
        .await
        .with_context(|| format!("binding {name} on {addr}"))
}

async fn load_and_warm_up(
    service: Arc<Service>,
    loader: ModelLoader,
    min_points: usize,
    health: Option<grpc::Health>,
    shutdown: CancellationToken,
) -> anyhow::Result<()> {
    let started = std::time::Instant::now();
    let loaded = tokio::task::spawn_blocking(move || -> anyhow::Result<Planner> {
        let planner = Planner::new(loader()?).with_min_points(min_points);
        let warm_up = PlanInput {
            cloud: warm_up_cloud(),
            labels: None,
            options: PlanOptions {
                collision_check: false,
                ..PlanOptions::default()
            },
        };
        planner.plan(&warm_up).context("warming up the model")?;
        Ok(planner)
    })
    .await
    .context("the model loader panicked")
    .and_then(|result| result);
    let planner = match loaded {
        Ok(planner) => planner,
        Err(error) => {
            tracing::error!(error = %format!("{error:#}"), "the model could not be loaded; shutting down");
            shutdown.cancel();
            return Err(error);
        }
    };
    let info = planner.model_info().clone();
    service.install(planner);
    if let Some(health) = health {
        health.set_serving(true).await;
    }
    let load_ms = started.elapsed().as_secs_f64() * 1e3;
    tracing::info!(
        model_id = info.model_id,
        weights = info.weights,
        load_ms,
        "model loaded and warmed up: ready"
    );
    if info.untrained {
        tracing::warn!(
            weights = info.weights,
            "SERVING UNTRAINED SEEDED WEIGHTS (--init-seed): for development and tests only; grasps are not meaningful"
        );
    }
    Ok(())
}

/// A 40 cm table 0.6 m in front of the camera with a 6 cm box on it.
fn warm_up_cloud() -> Vec<Point3> {
    let mut cloud = Vec::with_capacity(2000);
    for i in 0..40 {
        for j in 0..40 {
            cloud.push(Point3::new(
                -0.2 + i as f32 * 0.01,
                -0.2 + j as f32 * 0.01,
                0.6,
            ));
        }
    }
    for i in 0..15 {
        for j in 0..15 {
            cloud.push(Point3::new(i as f32 * 0.004, j as f32 * 0.004, 0.54));
        }
    }
    cloud
}

impl Running {
    /// The token that stops the server.
    pub fn shutdown_token(&self) -> CancellationToken {
        self.shutdown.clone()
    }

    /// Waits for the shutdown token, lets accepted requests finish, stops the
    /// workers. Returns the model loader's error if it failed.
    pub async fn wait(self) -> anyhow::Result<()> {
        let loaded = self.loader.await.context("the model loader task failed");
        for (name, task) in self.transports {
            match task.await {
                Ok(Ok(())) => tracing::info!(transport = name, "stopped"),
                Ok(Err(error)) => {
                    tracing::error!(transport = name, error = %format!("{error:#}"), "transport failed")
                }
                Err(error) => tracing::error!(transport = name, %error, "transport task panicked"),
            }
        }
        self.service.shutdown().await;
        tracing::info!("shut down");
        loaded.and_then(|result| result)
    }
}
