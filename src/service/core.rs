//! The service core every transport calls: decode + validate, queue into the
//! batcher, encode the answer. Transports only translate bytes and status
//! codes; limits, defaults, deadlines and errors are decided here.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use crate::batch::{BatchConfig, BatchStats, Batcher, Handler};
use crate::planner::{CollisionStatus, PlanError, PlanInput, PlanOutput, PlanResult, Planner};
use crate::service::decode::{self, Limits};
use crate::service::metrics::Metrics;
use crate::service::{ServiceError, proto};

/// How the core behaves (from the server config).
#[derive(Clone, Copy, Debug)]
pub struct Settings {
    pub limits: Limits,
    pub batch: BatchConfig,
    /// Deadline of a request that names none.
    pub default_timeout: Duration,
    /// What an overloaded or not-ready caller is told to wait.
    pub retry_after: Duration,
}

struct Loaded {
    planner: Arc<Planner>,
    batcher: Batcher<PlanInput, PlanResult>,
    info: proto::ModelInfo,
}

/// The shared core; one per server, behind an `Arc`.
pub struct Service {
    settings: Settings,
    loaded: OnceLock<Loaded>,
    metrics: Metrics,
    idle_batch_stats: BatchStats,
    request_ids: AtomicU64,
    id_prefix: String,
}

impl Service {
    /// A core that answers NOT_READY until [`Service::install`] is called.
    pub fn new(settings: Settings) -> Arc<Self> {
        let started = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .unwrap_or_default();
        Arc::new(Self {
            settings,
            loaded: OnceLock::new(),
            metrics: Metrics::default(),
            idle_batch_stats: BatchStats::default(),
            request_ids: AtomicU64::new(0),
            id_prefix: format!("{:08x}", started.as_millis() as u32),
        })
    }

    pub fn settings(&self) -> &Settings {
        &self.settings
    }

    /// Puts a loaded (and warmed-up) planner into service and starts the
    /// batcher's workers; from now on the core is ready. Must run inside the
    /// tokio runtime.
    pub fn install(&self, planner: Planner) {
        let planner = Arc::new(planner);
        let worker_planner = planner.clone();
        let handler: Handler<PlanInput, PlanResult> =
            Arc::new(move |inputs: Vec<PlanInput>, deliver| {
                worker_planner.plan_batch(&inputs, deliver)
            });
        let batcher = Batcher::start(self.settings.batch, handler);
        let info = model_info(&planner, &self.settings);
        if self
            .loaded
            .set(Loaded {
                planner,
                batcher,
                info,
            })
            .is_err()
        {
            tracing::warn!("a model was already installed; the new one is ignored");
        }
    }

    pub fn is_ready(&self) -> bool {
        self.loaded.get().is_some()
    }

    pub fn metrics(&self) -> &Metrics {
        &self.metrics
    }

    /// A fresh request id (used when the caller sends none).
    pub fn next_request_id(&self) -> String {
        format!(
            "{}-{:06}",
            self.id_prefix,
            self.request_ids.fetch_add(1, Ordering::Relaxed)
        )
    }

    fn loaded(&self) -> Result<&Loaded, ServiceError> {
        self.loaded.get().ok_or(ServiceError::NotReady {
            retry_after: self.settings.retry_after,
        })
    }

    pub fn model_info(&self) -> Result<proto::ModelInfo, ServiceError> {
        Ok(self.loaded()?.info.clone())
    }

    /// Plans one wire request. `transport_deadline` is the caller's own
    /// deadline (gRPC `grpc-timeout`, HTTP `X-Timeout-Ms`); the smaller of it
    /// and the request's `timeout_ms` applies, else the server default.
    pub async fn plan(
        &self,
        transport: &'static str,
        mut request: proto::PlanRequest,
        transport_deadline: Option<Duration>,
    ) -> Result<proto::PlanResponse, ServiceError> {
        if request.request_id.is_empty() {
            request.request_id = self.next_request_id();
        }
        let request_id = request.request_id.clone();
        let started = Instant::now();
        let result = self.plan_inner(request, transport_deadline).await;
        let total_ms = started.elapsed().as_secs_f64() * 1e3;
        match &result {
            Ok(response) => {
                self.metrics.count_request(transport, "ok");
                tracing::info!(
                    request_id,
                    transport,
                    grasps = response.grasps.len(),
                    total_ms,
                    "planned"
                );
            }
            Err(error) => {
                let class = error.class();
                self.metrics.count_request(transport, class.code);
                tracing::warn!(request_id, transport, code = class.code, %error, total_ms, "request failed");
            }
        }
        result
    }

    async fn plan_inner(
        &self,
        request: proto::PlanRequest,
        transport_deadline: Option<Duration>,
    ) -> Result<proto::PlanResponse, ServiceError> {
        let loaded = self.loaded()?;
        let decode_started = Instant::now();
        let decoded = decode::decode_request(request, &self.settings.limits)?;
        let decode_ms = decode_started.elapsed().as_secs_f64() * 1e3;
        // The caller's deadlines (the smaller wins), else the server default.
        let timeout = [decoded.timeout, transport_deadline]
            .into_iter()
            .flatten()
            .min()
            .unwrap_or(self.settings.default_timeout);
        let deadline = tokio::time::Instant::now() + timeout;
        let batched = loaded
            .batcher
            .submit(decoded.input, deadline)
            .await
            .map_err(|e| ServiceError::from_batch(e, self.settings.retry_after))?;
        let output = batched.output.map_err(|error| match error {
            PlanError::Input(message) => ServiceError::InvalidArgument(message),
            PlanError::Model(message) => ServiceError::Internal(message),
        })?;
        let mut stages = vec![
            ("decode".to_owned(), decode_ms),
            ("queue".to_owned(), batched.queue_ms),
        ];
        stages.extend(output.stage_ms.iter().cloned());
        self.metrics
            .observe_stages(stages.iter().map(|(stage, ms)| (stage.as_str(), *ms)));
        Ok(encode_response(
            output,
            stages,
            &loaded.info.model_id,
            decoded.request_id,
        ))
    }

    /// The Prometheus text of `/metrics`.
    pub fn render_metrics(&self) -> String {
        let (stats, queued, forwards) = match self.loaded.get() {
            Some(loaded) => (
                loaded.batcher.stats().as_ref(),
                loaded.batcher.queued(),
                loaded.planner.forward_passes(),
            ),
            None => (&self.idle_batch_stats, 0, 0),
        };
        self.metrics
            .model_forwards
            .store(forwards, Ordering::Relaxed);
        self.metrics.render(stats, queued, self.is_ready())
    }

    /// Runs what was accepted, then stops the workers. Call after the
    /// transports have stopped taking requests.
    pub async fn shutdown(&self) {
        if let Some(loaded) = self.loaded.get() {
            loaded.batcher.shutdown().await;
        }
    }
}

fn model_info(planner: &Planner, settings: &Settings) -> proto::ModelInfo {
    let info = planner.model_info();
    let mut warnings = Vec::new();
    if info.untrained {
        warnings.push(format!(
            "UNTRAINED: seeded random weights ({}) for development and tests; grasps are not meaningful",
            info.weights
        ));
    }
    proto::ModelInfo {
        model_id: info.model_id.clone(),
        preset: info.preset.clone(),
        variant: info.variant.clone(),
        weights: info.weights.clone(),
        untrained: info.untrained,
        num_points: info.num_points as u32,
        min_points: settings.limits.min_points as u32,
        max_points: settings.limits.max_points as u32,
        max_message_bytes: settings.limits.max_message_bytes as u64,
        max_batch: settings.batch.max_batch as u32,
        warnings,
    }
}

fn row_major(m: &crate::geometry::Matrix3) -> Vec<f32> {
    (0..3)
        .flat_map(|r| (0..3).map(move |c| m[(r, c)]))
        .collect()
}

/// The wire response for one planner output.
pub fn encode_response(
    output: PlanOutput,
    stages: Vec<(String, f64)>,
    model_id: &str,
    request_id: String,
) -> proto::PlanResponse {
    let grasps = output
        .grasps
        .iter()
        .map(|planned| {
            let g = &planned.grasp;
            proto::Grasp {
                score: g.score,
                width: g.width,
                height: g.height,
                depth: g.depth,
                rotation: row_major(&g.rotation),
                translation: g.translation.iter().copied().collect(),
                base: planned.base.map(|base| proto::BasePose {
                    rotation: row_major(&base.rotation),
                    translation: base.translation.iter().copied().collect(),
                    pre_grasp_translation: base.pre_grasp_translation.iter().copied().collect(),
                }),
            }
        })
        .collect();
    let occupancy = output.occupancy.map(|occupancy| proto::Occupancy {
        voxel_size: occupancy.voxel_size,
        centres: occupancy
            .centres
            .iter()
            .flat_map(|c| [c.x, c.y, c.z])
            .collect(),
        probabilities: occupancy.probability,
    });
    let removed = output.removed;
    let count = |n: usize| n as u32;
    proto::PlanResponse {
        grasps,
        occupancy,
        timings_ms: stages.into_iter().collect(),
        model_id: model_id.to_owned(),
        request_id,
        collision_check: match output.collision {
            CollisionStatus::NotRequested => proto::CollisionCheck::NotRequested,
            CollisionStatus::Applied => proto::CollisionCheck::Applied,
        }
        .into(),
        removed: Some(proto::Removed {
            candidates: count(removed.candidates),
            nms: count(removed.nms),
            approach_cone: count(removed.approach_cone),
            max_opening: count(removed.max_opening),
            min_score: count(removed.min_score),
            target: count(removed.target),
            collision: count(removed.collision),
            top_k: count(removed.top_k),
        }),
        warnings: output.warnings,
        error: None,
    }
}
