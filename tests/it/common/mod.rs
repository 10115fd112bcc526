//! Fixtures: a real server on loopback (OS-chosen ports; zenoh on a free
//! port with scouting off), clients for the three transports, synthetic
//! table-top clouds, and a gate for holding the model still.

pub mod model;

use std::net::SocketAddr;
use std::sync::{Arc, Condvar, LazyLock, Mutex};
use std::time::Duration;

use occugrasp::geometry::Point3;
use occugrasp::planner::GraspModel;
use occugrasp::service::config::Config;
use occugrasp::service::proto::grasp_planner_client::GraspPlannerClient;
use occugrasp::service::server::{self, ModelLoader};
use occugrasp::service::{Service, proto};
use prost::Message;
use rand::{Rng, SeedableRng};
use tokio_util::sync::CancellationToken;

/// Blocks model calls (or model loading) until released.
#[derive(Default)]
pub struct Gate {
    state: Mutex<(bool, usize)>,
    changed: Condvar,
}

impl Gate {
    pub fn closed() -> Arc<Self> {
        Arc::new(Self {
            state: Mutex::new((true, 0)),
            changed: Condvar::new(),
        })
    }

    /// Called from the model: waits while the gate is closed.
    pub fn pass(&self) {
        let mut state = self.state.lock().unwrap();
        state.1 += 1;
        self.changed.notify_all();
        while state.0 {
            state = self.changed.wait(state).unwrap();
        }
    }

    /// How many calls have reached the gate.
    pub fn arrivals(&self) -> usize {
        self.state.lock().unwrap().1
    }

    pub fn open(&self) {
        self.state.lock().unwrap().0 = false;
        self.changed.notify_all();
    }

    /// Waits (async) until `n` calls have reached the gate.
    pub async fn wait_for_arrivals(&self, n: usize) {
        for _ in 0..2000 {
            if self.arrivals() >= n {
                return;
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        panic!(
            "only {} of {n} model calls reached the gate",
            self.arrivals()
        );
    }
}

/// The real model, passing through a gate first.
pub struct GatedModel {
    pub inner: Arc<dyn GraspModel>,
    pub gate: Arc<Gate>,
}

impl GraspModel for GatedModel {
    fn info(&self) -> occugrasp::planner::ModelInfo {
        self.inner.info()
    }

    fn infer(
        &self,
        clouds: &[&[Point3]],
        seed: u64,
    ) -> anyhow::Result<Vec<occugrasp::model::Inference>> {
        self.gate.pass();
        self.inner.infer(clouds, seed)
    }
}

/// What a test server differs in.
#[derive(Clone)]
pub struct Options {
    pub max_batch: usize,
    pub max_delay_ms: u64,
    pub queue_capacity: usize,
    pub max_points: usize,
    pub max_message_bytes: usize,
    /// Gate every model call (after warm-up).
    pub model_gate: Option<Arc<Gate>>,
    /// Gate model loading (readiness).
    pub load_gate: Option<Arc<Gate>>,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            max_batch: 4,
            max_delay_ms: 2,
            queue_capacity: 32,
            max_points: 50_000,
            max_message_bytes: 1 << 20,
            model_gate: None,
            load_gate: None,
        }
    }
}

pub struct TestServer {
    pub grpc: SocketAddr,
    pub http: SocketAddr,
    pub zenoh_endpoint: String,
    pub service: Arc<Service>,
    pub shutdown: CancellationToken,
    pub done: Option<tokio::task::JoinHandle<anyhow::Result<()>>>,
}

/// A port nobody listens on right now (for zenoh, which cannot report an
/// OS-chosen port through its stable API).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

impl TestServer {
    /// Starts a server on the current (multi-thread) runtime.
    pub async fn start(options: Options) -> Self {
        let mut config = Config::default();
        config.grpc.addr = "127.0.0.1:0".into();
        config.http.addr = "127.0.0.1:0".into();
        let zenoh_endpoint = format!("tcp/127.0.0.1:{}", free_port());
        config.zenoh.listen = vec![zenoh_endpoint.clone()];
        config.model.init_seed = Some(model::SEED);
        config.batch.max_batch = options.max_batch;
        config.batch.max_delay_ms = options.max_delay_ms;
        config.batch.queue_capacity = options.queue_capacity;
        config.limits.max_points = options.max_points;
        config.limits.max_message_bytes = options.max_message_bytes;
        let (model_gate, load_gate) = (options.model_gate.clone(), options.load_gate.clone());
        let loader: ModelLoader = Box::new(move || {
            if let Some(gate) = load_gate {
                gate.pass();
            }
            let inner = model::shared();
            Ok(match model_gate {
                Some(gate) => {
                    // Warm-up must not wait on the test's gate.
                    let gated: Arc<dyn GraspModel> = Arc::new(GatedModel { inner, gate });
                    Arc::new(WarmUpBypass {
                        gated,
                        calls: Mutex::new(0),
                    })
                }
                None => inner,
            })
        });
        let shutdown = CancellationToken::new();
        let running = server::start(&config, loader, shutdown.clone())
            .await
            .expect("server starts");
        let (grpc, http) = (running.grpc_addr.unwrap(), running.http_addr.unwrap());
        let service = running.service.clone();
        let done = Some(tokio::spawn(running.wait()));
        Self {
            grpc,
            http,
            zenoh_endpoint,
            service,
            shutdown,
            done,
        }
    }

    /// Waits until `/readyz` says ready.
    pub async fn ready(self) -> Self {
        for _ in 0..3000 {
            if self.service.is_ready() {
                return self;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        panic!("the server did not become ready");
    }

    pub fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.http)
    }

    pub async fn grpc_client(&self) -> GraspPlannerClient<tonic::transport::Channel> {
        GraspPlannerClient::connect(format!("http://{}", self.grpc))
            .await
            .expect("gRPC connects")
            .max_decoding_message_size(64 << 20)
            .max_encoding_message_size(64 << 20)
    }

    pub async fn zenoh_client(&self) -> zenoh::Session {
        zenoh_client(&self.zenoh_endpoint).await
    }

    /// Model forward passes so far, from `/metrics`.
    pub async fn metric(&self, name: &str) -> f64 {
        let text = reqwest::get(self.url("/metrics"))
            .await
            .unwrap()
            .text()
            .await
            .unwrap();
        text.lines()
            .find_map(|line| {
                line.strip_prefix(name)
                    .and_then(|rest| rest.strip_prefix(' '))
            })
            .unwrap_or_else(|| panic!("{name} not in /metrics:\n{text}"))
            .parse()
            .unwrap()
    }
}

/// The first model call (the server's warm-up) skips the gate.
struct WarmUpBypass {
    gated: Arc<dyn GraspModel>,
    calls: Mutex<usize>,
}

impl GraspModel for WarmUpBypass {
    fn info(&self) -> occugrasp::planner::ModelInfo {
        self.gated.info()
    }

    fn infer(
        &self,
        clouds: &[&[Point3]],
        seed: u64,
    ) -> anyhow::Result<Vec<occugrasp::model::Inference>> {
        let first = {
            let mut calls = self.calls.lock().unwrap();
            *calls += 1;
            *calls == 1
        };
        if first {
            return model::shared().infer(clouds, seed);
        }
        self.gated.infer(clouds, seed)
    }
}

/// One ready server shared by the tests that do not need their own, on a
/// runtime of its own (each test has its own runtime).
pub fn shared() -> &'static TestServer {
    static SHARED: LazyLock<TestServer> = LazyLock::new(|| {
        let (started, server) = std::sync::mpsc::channel();
        // Its own thread: a test's runtime thread cannot block on another runtime.
        std::thread::spawn(move || {
            let runtime = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(2)
                .enable_all()
                .build()
                .unwrap();
            runtime.block_on(async {
                started
                    .send(TestServer::start(Options::default()).await.ready().await)
                    .unwrap();
                std::future::pending::<()>().await;
            });
        });
        server.recv().expect("the shared server starts")
    });
    &SHARED
}

/// A zenoh client session connected to `endpoint`, scouting off.
pub async fn zenoh_client(endpoint: &str) -> zenoh::Session {
    let mut config = zenoh::Config::default();
    for (key, value) in [
        ("mode", "\"peer\"".to_owned()),
        ("listen/endpoints", "[]".to_owned()),
        ("connect/endpoints", format!("[\"{endpoint}\"]")),
        ("scouting/multicast/enabled", "false".to_owned()),
        ("scouting/gossip/enabled", "false".to_owned()),
    ] {
        config.insert_json5(key, &value).unwrap();
    }
    zenoh::open(config).await.expect("zenoh client opens")
}

/// Sends a query payload; retries while the server's queryable is not yet
/// visible to this fresh session. Ok = PlanResponse, Err = ErrorReply.
pub async fn zenoh_query(
    session: &zenoh::Session,
    payload: Vec<u8>,
) -> Result<proto::PlanResponse, proto::ErrorReply> {
    for _ in 0..100 {
        let replies = session
            .get("occugrasp/plan")
            .payload(payload.clone())
            .timeout(Duration::from_secs(30))
            .await
            .expect("zenoh get");
        if let Ok(reply) = replies.recv_async().await {
            return match reply.result() {
                Ok(sample) => Ok(proto::PlanResponse::decode(&*sample.payload().to_bytes())
                    .expect("PlanResponse")),
                Err(error) => {
                    Err(proto::ErrorReply::decode(&*error.payload().to_bytes())
                        .expect("ErrorReply"))
                }
            };
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    panic!("no zenoh reply");
}

/// A table 0.6 m below a downward-looking camera with two boxes on it;
/// `variant` moves the boxes so different variants are different scenes.
pub fn scene(variant: u64) -> Vec<Point3> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(variant);
    let mut cloud = Vec::new();
    let table_z = 0.6;
    for i in 0..50 {
        for j in 0..50 {
            let noise = rng.random_range(-0.001..0.001);
            cloud.push(Point3::new(
                -0.25 + i as f32 * 0.01,
                -0.25 + j as f32 * 0.01,
                table_z + noise,
            ));
        }
    }
    let shift = variant as f32 * 0.01;
    let boxes = [
        ([-0.1 + shift, -0.05, 0.06], [0.05, 0.04, 0.05]),
        ([0.08, 0.06 - shift, 0.04], [0.04, 0.06, 0.03]),
    ];
    for (corner, size) in boxes {
        let top = table_z - size[2];
        // Top face and the two faces the camera sees best.
        for a in 0..12 {
            for b in 0..12 {
                let (u, v) = (a as f32 / 11.0, b as f32 / 11.0);
                cloud.push(Point3::new(
                    corner[0] + u * size[0],
                    corner[1] + v * size[1],
                    top,
                ));
                cloud.push(Point3::new(
                    corner[0],
                    corner[1] + u * size[1],
                    top + v * size[2],
                ));
                cloud.push(Point3::new(
                    corner[0] + u * size[0],
                    corner[1],
                    top + v * size[2],
                ));
            }
        }
        let _ = corner[2];
    }
    cloud
}

pub fn packed(points: &[Point3]) -> bytes::Bytes {
    points
        .iter()
        .flat_map(|p| [p.x, p.y, p.z])
        .flat_map(f32::to_le_bytes)
        .collect::<Vec<u8>>()
        .into()
}

/// The HTTP API's `cloud.points`: one `[x, y, z]` per point.
pub fn json_points(points: &[Point3]) -> Vec<[f32; 3]> {
    points.iter().map(|p| [p.x, p.y, p.z]).collect()
}

pub fn cloud_request(points: &[Point3], options: proto::PlanOptions) -> proto::PlanRequest {
    proto::PlanRequest {
        input: Some(proto::plan_request::Input::Cloud(proto::PointCloud {
            xyz: packed(points),
            ..Default::default()
        })),
        options: Some(options),
        request_id: String::new(),
    }
}

pub fn raw_cloud_request(xyz: Vec<u8>) -> proto::PlanRequest {
    proto::PlanRequest {
        input: Some(proto::plan_request::Input::Cloud(proto::PointCloud {
            xyz: xyz.into(),
            ..Default::default()
        })),
        ..Default::default()
    }
}

/// Options most tests use: a fixed seed, no collision check, few grasps.
pub fn options(seed: u64) -> proto::PlanOptions {
    proto::PlanOptions {
        seed: Some(seed),
        max_grasps: Some(20),
        collision_check: Some(false),
        ..Default::default()
    }
}
