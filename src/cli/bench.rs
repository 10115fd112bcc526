//! `occugrasp bench`: the request path over gRPC, HTTP and zenoh, the model
//! alone, and this machine's arithmetic floor, measured in one process.
//!
//! Server: an in-process one by default (the service's own startup, loopback
//! only, OS-chosen ports, zenoh with scouting off on an explicit
//! `tcp/127.0.0.1:PORT`), or a running one named with `--grpc URL`,
//! `--http URL`, `--zenoh ENDPOINT` (only the named transports are driven).
//! Clouds: seeded synthetic table scenes of `--points` sizes.
//!
//! What runs, in order:
//! 1. the floor: candle's f32 matmul rate on the model's own shapes;
//! 2. latency: every transport × every size at concurrency 1 (batching on);
//! 3. throughput: `--sweep-transport` with `--sweep-points` at every
//!    `--concurrency`, batching on (`--max-batch`) and, in-process, off
//!    (a second server with max_batch 1);
//! 4. `--soak SECONDS`: concurrency 16, RSS sampled every `--soak-interval`;
//! 5. the model alone (`GraspNet::infer`) per size at batch 1 and
//!    `--max-batch`, per stage, against the floor.
//!
//! Each cell stops after `--requests` answers (at least 3 per caller) or
//! `--duration` seconds. CPU time per request is the whole process's (server
//! and, in-process, the load generator); RSS is sampled every 100 ms. The 1-minute load average is
//! printed next to every figure: the machine may be shared.
//!
//! `--json` prints one JSON object on stdout (the table goes to stderr); its
//! keys are documented on [`Report`].

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use serde::Serialize;

use crate::bench::floor::{self, Floor};
use crate::bench::load::{self, Bounds, Cell};
use crate::bench::model::{self as model_bench, ModelRun};
use crate::bench::process;
use crate::bench::server::{self as bench_server, InProcess};
use crate::bench::transport::{Client, HttpBody, Payload, Transport};
use crate::geometry::Point3;
use crate::geometry::workspace::sample_points;
use crate::model::flops::ASSUMED_QUERIES_PER_POINT;
use crate::model::{Config, GraspNet, synthetic};
use crate::service::config::Config as ServerConfig;

/// Where trained weights ship (used when present and no flag names weights).
const SHIPPED_WEIGHTS: &str = "models/occugrasp-cpu.safetensors";
/// Untimed requests per client before each cell (connections, caches).
const WARM_UP_REQUESTS: usize = 2;

/// Arguments of `occugrasp bench`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// gRPC URL of a running server (e.g. http://127.0.0.1:50051).
    #[arg(long)]
    pub grpc: Option<String>,
    /// HTTP URL of a running server (e.g. http://127.0.0.1:8080).
    #[arg(long)]
    pub http: Option<String>,
    /// zenoh endpoint of a running server (e.g. tcp/127.0.0.1:7447).
    #[arg(long)]
    pub zenoh: Option<String>,
    /// zenoh key prefix of the server.
    #[arg(long, default_value = "occugrasp")]
    pub zenoh_prefix: String,
    /// Weights file (default: models/occugrasp-cpu.safetensors when present,
    /// else seeded untrained cpu weights).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Use seeded UNTRAINED cpu-preset weights (speed is the same as trained).
    #[arg(long, conflicts_with = "weights")]
    pub init_seed: Option<u64>,
    /// Synthetic cloud sizes (points), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "5000,20000,50000")]
    pub points: Vec<usize>,
    /// Transports of the latency cells, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "grpc,http,zenoh")]
    pub transports: Vec<Transport>,
    /// Concurrency levels of the throughput sweep, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1,2,4,8,16")]
    pub concurrency: Vec<usize>,
    /// Transport of the throughput sweep and the soak.
    #[arg(long, default_value = "http")]
    pub sweep_transport: Transport,
    /// Cloud size of the throughput sweep and the soak.
    #[arg(long, default_value_t = 20_000)]
    pub sweep_points: usize,
    /// HTTP body: json (packed xyz in base64) or protobuf.
    #[arg(long, default_value = "json")]
    pub http_body: HttpBody,
    /// Answers per cell at most (at least 3 per caller).
    #[arg(long, default_value_t = 20)]
    pub requests: usize,
    /// Seconds per cell at most.
    #[arg(long, default_value_t = 60.0)]
    pub duration: f64,
    /// max_batch of the in-process server (and the batched model figure).
    #[arg(long, default_value_t = 8)]
    pub max_batch: usize,
    /// Batch worker threads of the in-process server (default: the server
    /// default).
    #[arg(long)]
    pub workers: Option<usize>,
    /// Skip the in-process batching-off sweep.
    #[arg(long)]
    pub no_unbatched: bool,
    /// Ask for no collision check (default: the service default, on).
    #[arg(long)]
    pub no_collision: bool,
    /// Deadline each request asks for (ms); the server caps it at its
    /// limits.max_timeout_ms.
    #[arg(long, default_value_t = 60_000)]
    pub timeout_ms: u32,
    /// Soak: seconds at concurrency 16, sampling RSS.
    #[arg(long)]
    pub soak: Option<f64>,
    /// Seconds between RSS samples of the soak.
    #[arg(long, default_value_t = 5.0)]
    pub soak_interval: f64,
    /// Only the floor and the model (no server).
    #[arg(long)]
    pub model_only: bool,
    /// Timed model forwards per size (after one warm-up).
    #[arg(long, default_value_t = 10)]
    pub model_runs: usize,
    /// Milliseconds of repeated products per matmul shape of the floor.
    #[arg(long, default_value_t = 150)]
    pub floor_ms: u64,
    /// Print the report as JSON on stdout (the table goes to stderr).
    #[arg(long)]
    pub json: bool,
}

/// The machine the figures were taken on.
#[derive(Debug, Serialize)]
pub struct Machine {
    /// Logical CPUs the OS reports.
    pub cpus: usize,
    /// Threads of the rayon pool the model's kernels use.
    pub rayon_threads: usize,
    /// 1-minute load average at the start and the end of the run.
    pub load_start: Option<f64>,
    pub load_end: Option<f64>,
}

/// One request-path measurement.
#[derive(Debug, Serialize)]
pub struct RunCell {
    pub transport: Transport,
    pub points: usize,
    /// The server's max_batch (1 = batching off); `None` when unknown.
    pub max_batch: Option<usize>,
    /// 1-minute load average when the cell ended.
    pub load: Option<f64>,
    #[serde(flatten)]
    pub cell: Cell,
}

/// The soak's RSS samples and their trend.
#[derive(Debug, Serialize)]
pub struct Soak {
    pub seconds: f64,
    pub concurrency: usize,
    pub completed: usize,
    pub errors: usize,
    pub throughput_rps: f64,
    /// (seconds since start, RSS MiB).
    pub samples: Vec<(f64, f64)>,
    pub rss_mb_first: f64,
    pub rss_mb_last: f64,
    pub rss_mb_max: f64,
    /// Least-squares slope of RSS over the samples after the first fifth
    /// (MiB per minute).
    pub rss_mb_per_min: f64,
}

/// `occugrasp bench --json`. Keys:
/// - `machine`: cpus, rayon threads, 1-minute load at start and end.
/// - `server`: "in-process" or the URLs; `weights` (`file:<path>` or
///   `seed:<n>`), `untrained`, `preset`, `variant`.
/// - `matmul_gflops`: FLOP-weighted candle f32 matmul rate on the model's
///   shapes (GFLOP/s); `matmul_gflops_1024`: a 1024³ product; `floor_shapes`.
/// - `model_gflop_per_request`: the model's FLOP estimate for one request of
///   `--sweep-points` points, with the query voxels per grasp point measured
///   on that cloud (`queries_per_grasp_point`); `floor_ms`: those FLOPs at
///   `matmul_gflops`.
/// - Headline (`--sweep-transport`, `--sweep-points`, concurrency 1,
///   batching on): `latency_ms_p50`, `latency_ms_p90`, `latency_ms_p99`,
///   `stage_ms` {stage: median ms}, `model_ms` (median sum of the model's
///   stages), `floor_ratio` (`model_ms / floor_ms`).
/// - `throughput_rps` {concurrency: answers/s} batching on;
///   `throughput_rps_no_batching` the same with max_batch 1.
/// - `transport_overhead_ms` {transport: median latency − model time} at
///   `--sweep-points`, concurrency 1.
/// - `transport_only_ms` {transport: median latency − (preprocess + model +
///   postprocess)}, same cells: the wire, codecs, decoding and queueing.
/// - `cpu_ms_per_request`: headline cell, process CPU per answer.
/// - `rss_mb`: largest RSS sampled while serving; `rss_mb_c16` at concurrency 16.
/// - `runs`: every cell (transport, points, max_batch, load, concurrency,
///   completed, errors, wall_s, throughput_rps, latency_ms {count, mean, p50,
///   p90, p99, max}, stage_ms, model_ms, overhead_ms, transport_ms, outside_server_ms,
///   cpu_ms_per_request, rss_mb_max).
/// - `soak`: samples and trend (with `--soak`).
/// - `model`: the model alone per size and batch (`model_ms` per cloud,
///   `stage_ms`, `floor_ms`, `floor_ratio`).
#[derive(Debug, Serialize)]
pub struct Report {
    pub machine: Machine,
    pub server: String,
    pub weights: String,
    pub untrained: bool,
    pub preset: String,
    pub variant: String,
    pub matmul_gflops: f64,
    pub matmul_gflops_1024: f64,
    pub floor_shapes: Vec<floor::MeasuredShape>,
    pub model_gflop_per_request: f64,
    pub queries_per_grasp_point: f64,
    pub floor_ms: f64,
    pub latency_ms_p50: Option<f64>,
    pub latency_ms_p90: Option<f64>,
    pub latency_ms_p99: Option<f64>,
    pub stage_ms: BTreeMap<String, f64>,
    pub model_ms: Option<f64>,
    pub floor_ratio: Option<f64>,
    pub throughput_rps: BTreeMap<usize, f64>,
    pub throughput_rps_no_batching: BTreeMap<usize, f64>,
    pub transport_overhead_ms: BTreeMap<Transport, f64>,
    pub transport_only_ms: BTreeMap<Transport, f64>,
    pub cpu_ms_per_request: Option<f64>,
    pub rss_mb: Option<f64>,
    pub rss_mb_c16: Option<f64>,
    pub runs: Vec<RunCell>,
    pub soak: Option<Soak>,
    pub model: Vec<ModelRun>,
}

/// Writes a line of the table: stdout, or stderr when stdout carries JSON.
struct Table {
    json: bool,
}

impl Table {
    fn say(&self, line: &str) {
        if self.json {
            eprintln!("{line}");
        } else {
            println!("{line}");
        }
    }
}

fn load_note() -> String {
    process::load_average().map_or_else(|| "load ?".to_owned(), |l| format!("load {l:.2}"))
}

/// The network for the floor and the model figures, and its weights' name.
fn load_model(args: &Args) -> anyhow::Result<(GraspNet, String, bool)> {
    match weights_file(args) {
        Some(path) => {
            let net = GraspNet::load(&path)?;
            Ok((net, format!("file:{}", path.display()), false))
        }
        None => {
            let seed = args.init_seed.unwrap_or(0);
            let net = GraspNet::new(Config::cpu(), seed).context("building the cpu preset")?;
            Ok((net, format!("seed:{seed}"), true))
        }
    }
}

fn weights_file(args: &Args) -> Option<PathBuf> {
    let shipped = PathBuf::from(SHIPPED_WEIGHTS);
    match (&args.weights, args.init_seed) {
        (Some(path), _) => Some(path.clone()),
        (None, None) if shipped.is_file() => Some(shipped),
        _ => None,
    }
}

/// Query voxels per grasp point on the benchmark cloud of `points` points:
/// the FLOP estimate's one count that depends on the weights.
fn measured_queries_per_point(net: &GraspNet, points: usize) -> anyhow::Result<f64> {
    let cloud = sample_points(
        &synthetic::table_scene(points, 0),
        net.config().num_points,
        0,
    );
    let out = net.infer(&[cloud.as_slice()], 0)?;
    Ok(out
        .first()
        .and_then(|inf| inf.queries_per_grasp_point())
        .unwrap_or(ASSUMED_QUERIES_PER_POINT))
}

/// The names of the model's stages (from a forward of a tiny network of the
/// same variant: the stage list does not depend on sizes).
fn model_stage_names(variant: crate::model::Variant) -> anyhow::Result<Vec<String>> {
    let cfg = Config::tiny().with_variant(variant);
    let net = GraspNet::new(cfg.clone(), 0)?;
    let cloud = synthetic::table_scene(cfg.num_points, 0);
    let out = net.infer(&[cloud.as_slice()], 0)?;
    Ok(out
        .first()
        .map(|inf| {
            inf.stage_ms
                .iter()
                .map(|(name, _)| (*name).to_owned())
                .collect()
        })
        .unwrap_or_default())
}

/// Clients for the transports a server offers.
struct Clients {
    clients: BTreeMap<Transport, Client>,
}

impl Clients {
    async fn connect(
        grpc: Option<&str>,
        http: Option<&str>,
        zenoh: Option<&str>,
        args: &Args,
    ) -> anyhow::Result<Self> {
        let mut clients = BTreeMap::new();
        if let Some(url) = grpc {
            clients.insert(Transport::Grpc, Client::grpc(url).await?);
        }
        if let Some(url) = http {
            clients.insert(Transport::Http, Client::http(url, args.http_body)?);
        }
        if let Some(endpoint) = zenoh {
            clients.insert(
                Transport::Zenoh,
                Client::zenoh(endpoint, &args.zenoh_prefix).await?,
            );
        }
        Ok(Self { clients })
    }
}

/// Everything one server is measured with.
struct Bench<'a> {
    args: &'a Args,
    table: &'a Table,
    payloads: &'a BTreeMap<usize, Arc<Payload>>,
    model_stages: &'a [String],
    bounds: Bounds,
    runs: Vec<RunCell>,
}

impl Bench<'_> {
    async fn cell(
        &mut self,
        clients: &Clients,
        transport: Transport,
        points: usize,
        concurrency: usize,
        max_batch: Option<usize>,
    ) -> anyhow::Result<()> {
        let Some(client) = clients.clients.get(&transport) else {
            return Ok(());
        };
        let payload = self.payloads[&points].clone();
        for _ in 0..WARM_UP_REQUESTS {
            client
                .plan(&payload)
                .await
                .with_context(|| format!("warm-up request over {transport}"))?;
        }
        let client = client.clone();
        // Enough answers for every caller to see a few, whatever --requests says.
        let bounds = Bounds {
            requests: self.bounds.requests.max(3 * concurrency),
            ..self.bounds
        };
        let cell = load::closed_loop(concurrency, bounds, self.model_stages, move || {
            let (client, payload) = (client.clone(), payload.clone());
            async move { client.plan(&payload).await }
        })
        .await;
        let batching = max_batch.map_or_else(|| "server's".to_owned(), |b| b.to_string());
        self.table.say(&format!(
            "{transport:<5} {points:>6} pts  c={concurrency:<2} max_batch {batching:<3} {:>4} ok {:>2} err  \
             p50 {:>7.1} p90 {:>7.1} p99 {:>7.1} ms  {:>6.2} req/s  model {:>6.1} ms  e2e-model {:>5.1} ms  \
             transport {:>5.2} ms  outside server {:>5.2} ms  cpu {:>6.1} ms/req  rss {:>5.0} MiB  [{}]",
            cell.completed,
            cell.errors,
            cell.latency_ms.p50,
            cell.latency_ms.p90,
            cell.latency_ms.p99,
            cell.throughput_rps,
            cell.model_ms.p50,
            cell.overhead_ms.p50,
            cell.transport_ms.p50,
            cell.outside_server_ms.p50,
            cell.cpu_ms_per_request.unwrap_or(f64::NAN),
            cell.rss_mb_max.unwrap_or(f64::NAN),
            load_note()
        ));
        if let Some(error) = &cell.first_error {
            self.table.say(&format!("      first error: {error}"));
        }
        self.runs.push(RunCell {
            transport,
            points,
            max_batch,
            load: process::load_average(),
            cell,
        });
        Ok(())
    }

    /// Latency cells, then the throughput sweep.
    async fn measure(
        &mut self,
        clients: &Clients,
        max_batch: Option<usize>,
        latency: bool,
    ) -> anyhow::Result<()> {
        let args = self.args;
        if latency {
            for &transport in &args.transports {
                for &points in &args.points {
                    self.cell(clients, transport, points, 1, max_batch).await?;
                }
            }
        }
        for &c in &args.concurrency {
            let done = latency
                && c == 1
                && args.transports.contains(&args.sweep_transport)
                && args.points.contains(&args.sweep_points);
            if !done {
                self.cell(
                    clients,
                    args.sweep_transport,
                    args.sweep_points,
                    c,
                    max_batch,
                )
                .await?;
            }
        }
        Ok(())
    }

    async fn soak(&mut self, clients: &Clients, seconds: f64) -> anyhow::Result<Soak> {
        let args = self.args;
        let client = clients
            .clients
            .get(&args.sweep_transport)
            .with_context(|| format!("the soak needs the {} transport", args.sweep_transport))?
            .clone();
        let payload = self.payloads[&args.sweep_points].clone();
        let interval = Duration::from_secs_f64(args.soak_interval.max(0.1));
        let started = Instant::now();
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let sampler = {
            let stop = stop.clone();
            tokio::spawn(async move {
                let mut samples = Vec::new();
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    if let Some(rss) = process::rss_mb() {
                        samples.push((started.elapsed().as_secs_f64(), rss));
                    }
                    tokio::time::sleep(interval).await;
                }
                samples
            })
        };
        let bounds = Bounds {
            requests: usize::MAX,
            duration: Duration::from_secs_f64(seconds),
        };
        let cell = load::closed_loop(16, bounds, self.model_stages, move || {
            let (client, payload) = (client.clone(), payload.clone());
            async move { client.plan(&payload).await }
        })
        .await;
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        let mut samples = sampler.await.unwrap_or_default();
        if let Some(rss) = process::rss_mb() {
            samples.push((started.elapsed().as_secs_f64(), rss));
        }
        let soak = soak_summary(seconds, &cell, samples);
        self.table.say(&format!(
            "soak {:.0} s, {} c=16 {} pts: {} ok {} err, {:.2} req/s; RSS first {:.0} last {:.0} max {:.0} MiB, \
             trend {:+.2} MiB/min  [{}]",
            seconds,
            args.sweep_transport,
            args.sweep_points,
            soak.completed,
            soak.errors,
            soak.throughput_rps,
            soak.rss_mb_first,
            soak.rss_mb_last,
            soak.rss_mb_max,
            soak.rss_mb_per_min,
            load_note()
        ));
        Ok(soak)
    }
}

fn soak_summary(seconds: f64, cell: &Cell, samples: Vec<(f64, f64)>) -> Soak {
    let values = || samples.iter().map(|s| s.1);
    let skip = samples.len() / 5;
    Soak {
        seconds,
        concurrency: cell.concurrency,
        completed: cell.completed,
        errors: cell.errors,
        throughput_rps: cell.throughput_rps,
        rss_mb_first: samples.first().map_or(0.0, |s| s.1),
        rss_mb_last: samples.last().map_or(0.0, |s| s.1),
        rss_mb_max: values().fold(0.0, f64::max),
        rss_mb_per_min: slope(&samples[skip..]) * 60.0,
        samples,
    }
}

/// Least-squares slope of y over x (0 with fewer than two distinct x).
fn slope(points: &[(f64, f64)]) -> f64 {
    let n = points.len() as f64;
    if points.len() < 2 {
        return 0.0;
    }
    let (mx, my) = points
        .iter()
        .fold((0.0, 0.0), |(a, b), p| (a + p.0 / n, b + p.1 / n));
    let (sxy, sxx) = points.iter().fold((0.0, 0.0), |(a, b), p| {
        (a + (p.0 - mx) * (p.1 - my), b + (p.0 - mx) * (p.0 - mx))
    });
    if sxx > 0.0 { sxy / sxx } else { 0.0 }
}

/// The in-process server config for the weights of `args`.
fn server_base(args: &Args) -> ServerConfig {
    let mut config = ServerConfig::default();
    match weights_file(args) {
        Some(path) => config.model.weights = path,
        None => config.model.init_seed = Some(args.init_seed.unwrap_or(0)),
    }
    if let Some(workers) = args.workers {
        config.batch.workers = workers;
    }
    config
}

async fn in_process(
    args: &Args,
    max_batch: usize,
    table: &Table,
) -> anyhow::Result<(InProcess, Clients)> {
    let config = bench_server::config(&server_base(args), max_batch)?;
    let server = bench_server::start(&config).await?;
    let e = &server.endpoints;
    table.say(&format!(
        "in-process server, max_batch {max_batch}: gRPC {} HTTP {} zenoh {}",
        e.grpc, e.http, e.zenoh
    ));
    let clients = Clients::connect(Some(&e.grpc), Some(&e.http), Some(&e.zenoh), args).await?;
    Ok((server, clients))
}

struct Served {
    runs: Vec<RunCell>,
    soak: Option<Soak>,
    server: String,
}

async fn request_path(
    args: &Args,
    table: &Table,
    model_stages: &[String],
) -> anyhow::Result<Served> {
    let mut sizes: Vec<usize> = args.points.clone();
    sizes.push(args.sweep_points);
    sizes.sort_unstable();
    sizes.dedup();
    let mut payloads = BTreeMap::new();
    for &n in &sizes {
        let cloud: Vec<Point3> = synthetic::table_scene(n, 0);
        payloads.insert(
            n,
            Arc::new(Payload::new(&cloud, !args.no_collision, args.timeout_ms)?),
        );
    }
    let mut bench = Bench {
        args,
        table,
        payloads: &payloads,
        model_stages,
        bounds: Bounds {
            requests: args.requests.max(1),
            duration: Duration::from_secs_f64(args.duration.max(0.1)),
        },
        runs: Vec::new(),
    };
    let remote = args.grpc.is_some() || args.http.is_some() || args.zenoh.is_some();
    if remote {
        let clients = Clients::connect(
            args.grpc.as_deref(),
            args.http.as_deref(),
            args.zenoh.as_deref(),
            args,
        )
        .await?;
        bench.measure(&clients, None, true).await?;
        let soak = match args.soak {
            Some(seconds) => Some(bench.soak(&clients, seconds).await?),
            None => None,
        };
        let names: Vec<String> = [
            ("grpc", &args.grpc),
            ("http", &args.http),
            ("zenoh", &args.zenoh),
        ]
        .iter()
        .filter_map(|(t, u)| u.as_ref().map(|u| format!("{t} {u}")))
        .collect();
        return Ok(Served {
            runs: bench.runs,
            soak,
            server: names.join(", "),
        });
    }
    let (server, clients) = in_process(args, args.max_batch, table).await?;
    bench.measure(&clients, Some(args.max_batch), true).await?;
    let soak = match args.soak {
        Some(seconds) => Some(bench.soak(&clients, seconds).await?),
        None => None,
    };
    drop(clients);
    server.stop().await?;
    if !args.no_unbatched && args.max_batch > 1 {
        let (server, clients) = in_process(args, 1, table).await?;
        bench.measure(&clients, Some(1), false).await?;
        drop(clients);
        server.stop().await?;
    }
    Ok(Served {
        runs: bench.runs,
        soak,
        server: "in-process".into(),
    })
}

fn validate(args: &Args) -> anyhow::Result<()> {
    anyhow::ensure!(!args.points.is_empty(), "--points needs at least one size");
    anyhow::ensure!(
        args.points
            .iter()
            .chain([&args.sweep_points])
            .all(|&n| n >= 100),
        "every cloud size must be at least 100 points"
    );
    anyhow::ensure!(
        !args.concurrency.is_empty() && args.concurrency.iter().all(|&c| (1..=1024).contains(&c)),
        "--concurrency: levels in 1..=1024"
    );
    anyhow::ensure!(
        (1..=256).contains(&args.max_batch),
        "--max-batch must be in 1..=256"
    );
    anyhow::ensure!(
        args.duration > 0.0 && args.soak.is_none_or(|s| s > 0.0),
        "--duration and --soak must be positive"
    );
    Ok(())
}

/// Runs `occugrasp bench`.
pub fn run(args: Args) -> anyhow::Result<()> {
    validate(&args)?;
    let table = Table { json: args.json };
    let load_start = process::load_average();
    let (net, weights, untrained) = load_model(&args)?;
    let cfg = net.config().clone();
    table.say(&format!(
        "occugrasp bench: {}/{} model, weights {weights}{}; {} cpus, rayon {} threads  [{}]",
        cfg.preset,
        cfg.variant,
        if untrained {
            " (UNTRAINED, seeded: speed only)"
        } else {
            ""
        },
        std::thread::available_parallelism().map_or(0, |n| n.get()),
        rayon::current_num_threads(),
        load_note()
    ));
    let queries_per_point = measured_queries_per_point(&net, args.sweep_points)?;
    let floor: Floor = floor::measure(
        &floor::model_shapes(&cfg, cfg.num_points, queries_per_point),
        Duration::from_millis(args.floor_ms),
    )
    .context("measuring the matmul floor")?;
    let total_flops = net.flops_per_cloud(cfg.num_points, queries_per_point);
    table.say(&format!(
        "floor: candle f32 matmul {:.1} GFLOP/s on the model's shapes (FLOP-weighted), {:.1} GFLOP/s at 1024^3  [{}]",
        floor.matmul_gflops,
        floor.matmul_gflops_1024,
        load_note()
    ));
    for s in &floor.shapes {
        table.say(&format!(
            "    {:<18} ({:>6} x {:>4}) . ({:>4} x {:>4})  {:>6.1} GFLOP/s  {:>5.1}% of the model's FLOPs",
            s.shape.what,
            s.shape.m,
            s.shape.k,
            s.shape.k,
            s.shape.n,
            s.gflops,
            100.0 * s.shape.model_flops / total_flops
        ));
    }
    let sweep_flops = net.flops_per_cloud(args.sweep_points.min(cfg.num_points), queries_per_point);
    let floor_ms = floor.floor_ms(sweep_flops);
    let model_stages = model_stage_names(cfg.variant)?;

    let served = if args.model_only {
        None
    } else {
        // The server holds its own copy of the model; free this one meanwhile.
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .enable_all()
            .build()?;
        Some(runtime.block_on(request_path(&args, &table, &model_stages))?)
    };

    let mut model_runs = Vec::new();
    for &n in &args.points {
        let cloud = synthetic::table_scene(n, 0);
        let batches = if args.max_batch > 1 {
            vec![1, args.max_batch]
        } else {
            vec![1]
        };
        for batch in batches {
            let r = model_bench::run(&net, &floor, &cloud, batch, args.model_runs)?;
            table.say(&format!(
                "model alone, {n} points ({} to the model), batch {batch}: p50 {:.1} ms per cloud (p90 {:.1}), \
                 {:.3} GFLOP -> floor {:.1} ms, {:.2}x the floor; {} query voxels; RSS {:.0} MiB  [{}]",
                r.model_points,
                r.model_ms.p50,
                r.model_ms.p90,
                r.model_gflop_per_request,
                r.floor_ms,
                r.floor_ratio,
                r.query_voxels,
                r.rss_mb.unwrap_or(f64::NAN),
                load_note()
            ));
            if batch == 1 {
                let stages: Vec<String> = r
                    .stage_ms
                    .iter()
                    .map(|(name, ms)| format!("{name} {ms:.1}"))
                    .collect();
                table.say(&format!("    stages (ms): {}", stages.join(", ")));
            }
            model_runs.push(r);
        }
    }

    let (runs, soak, server) = match served {
        Some(s) => (s.runs, s.soak, s.server),
        None => (Vec::new(), None, "none (--model-only)".to_owned()),
    };
    let batched = |r: &&RunCell| r.max_batch != Some(1);
    let headline: Option<(Transport, usize, Cell)> = runs
        .iter()
        .filter(batched)
        .find(|r| {
            r.transport == args.sweep_transport
                && r.points == args.sweep_points
                && r.cell.concurrency == 1
        })
        .map(|r| (r.transport, r.points, r.cell.clone()));
    let h_cell = headline.as_ref().map(|h| &h.2);
    let throughput = |on: bool| -> BTreeMap<usize, f64> {
        runs.iter()
            .filter(|r| r.transport == args.sweep_transport && r.points == args.sweep_points)
            .filter(|r| (r.max_batch != Some(1)) == on)
            .map(|r| (r.cell.concurrency, r.cell.throughput_rps))
            .collect()
    };
    let per_transport_at_c1 = |figure: fn(&load::Cell) -> f64| -> BTreeMap<Transport, f64> {
        runs.iter()
            .filter(batched)
            .filter(|r| r.points == args.sweep_points && r.cell.concurrency == 1)
            .map(|r| (r.transport, figure(&r.cell)))
            .collect()
    };
    let transport_overhead_ms = per_transport_at_c1(|c| c.overhead_ms.p50);
    let transport_only_ms = per_transport_at_c1(|c| c.transport_ms.p50);
    let max_rss = |filter: &dyn Fn(&RunCell) -> bool| {
        runs.iter()
            .filter(|r| filter(r))
            .filter_map(|r| r.cell.rss_mb_max)
            .fold(None, |m: Option<f64>, v| Some(m.map_or(v, |m| m.max(v))))
    };
    let rss_mb = max_rss(&|_| true).map(|m| soak.as_ref().map_or(m, |s| m.max(s.rss_mb_max)));
    let rss_mb_c16 = max_rss(&|r| r.cell.concurrency == 16);
    let report = Report {
        machine: Machine {
            cpus: std::thread::available_parallelism().map_or(0, |n| n.get()),
            rayon_threads: rayon::current_num_threads(),
            load_start,
            load_end: process::load_average(),
        },
        server,
        weights,
        untrained,
        preset: cfg.preset.clone(),
        variant: cfg.variant.to_string(),
        matmul_gflops: floor.matmul_gflops,
        matmul_gflops_1024: floor.matmul_gflops_1024,
        floor_shapes: floor.shapes.clone(),
        model_gflop_per_request: sweep_flops / 1e9,
        queries_per_grasp_point: queries_per_point,
        floor_ms,
        latency_ms_p50: h_cell.map(|c| c.latency_ms.p50),
        latency_ms_p90: h_cell.map(|c| c.latency_ms.p90),
        latency_ms_p99: h_cell.map(|c| c.latency_ms.p99),
        stage_ms: h_cell.map(|c| c.stage_ms.clone()).unwrap_or_default(),
        model_ms: h_cell.map(|c| c.model_ms.p50),
        floor_ratio: h_cell.map(|c| c.model_ms.p50 / floor_ms),
        throughput_rps: throughput(true),
        throughput_rps_no_batching: throughput(false),
        transport_overhead_ms,
        transport_only_ms,
        cpu_ms_per_request: h_cell.and_then(|c| c.cpu_ms_per_request),
        rss_mb,
        rss_mb_c16,
        runs,
        soak,
        model: model_runs,
    };
    if let Some((transport, points, cell)) = &headline {
        table.say(&format!(
            "headline: {} {} pts c=1: p50 {:.1} ms (p99 {:.1}); model {:.1} ms = {:.2}x the floor ({:.1} ms at {:.1} GFLOP/s for \
             {:.3} GFLOP, {:.1} query voxels per grasp point); stages: {}",
            transport,
            points,
            cell.latency_ms.p50,
            cell.latency_ms.p99,
            cell.model_ms.p50,
            cell.model_ms.p50 / floor_ms,
            floor_ms,
            floor.matmul_gflops,
            sweep_flops / 1e9,
            queries_per_point,
            cell
                .stage_ms
                .iter()
                .map(|(k, v)| format!("{k} {v:.1}"))
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    let fmt_map = |m: &BTreeMap<usize, f64>| {
        m.iter()
            .map(|(c, r)| format!("c={c}: {r:.2}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    if !report.throughput_rps.is_empty() {
        table.say(&format!(
            "throughput (req/s), batching on: {}",
            fmt_map(&report.throughput_rps)
        ));
    }
    if !report.throughput_rps_no_batching.is_empty() {
        table.say(&format!(
            "throughput (req/s), batching off: {}",
            fmt_map(&report.throughput_rps_no_batching)
        ));
    }
    table.say(&format!(
        "peak RSS while serving {:.0} MiB (c=16: {:.0} MiB); process peak {:.0} MiB  [{}]",
        report.rss_mb.unwrap_or(f64::NAN),
        report.rss_mb_c16.unwrap_or(f64::NAN),
        process::peak_rss_mb().unwrap_or(f64::NAN),
        load_note()
    ));
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slope_of_a_line_and_of_noise_free_flat_data() {
        let line: Vec<(f64, f64)> = (0..10).map(|i| (i as f64, 3.0 + 0.5 * i as f64)).collect();
        assert!((slope(&line) - 0.5).abs() < 1e-12);
        assert_eq!(slope(&[(1.0, 5.0)]), 0.0);
        assert_eq!(slope(&[(1.0, 5.0), (1.0, 7.0)]), 0.0);
        let flat: Vec<(f64, f64)> = (0..10).map(|i| (i as f64, 100.0)).collect();
        assert_eq!(slope(&flat), 0.0);
    }

    #[test]
    fn soak_summary_skips_the_warm_up_fifth() {
        // RSS grows during the first two samples (warm-up), then stays flat.
        let samples = vec![
            (0.0, 50.0),
            (5.0, 90.0),
            (10.0, 100.0),
            (15.0, 100.0),
            (20.0, 100.0),
            (25.0, 100.0),
            (30.0, 100.0),
            (35.0, 100.0),
            (40.0, 100.0),
            (45.0, 100.0),
        ];
        let s = soak_summary(45.0, &Cell::default(), samples);
        assert_eq!(
            (s.rss_mb_first, s.rss_mb_last, s.rss_mb_max),
            (50.0, 100.0, 100.0)
        );
        assert_eq!(s.rss_mb_per_min, 0.0);
    }
}
