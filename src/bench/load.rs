//! A closed-loop load generator: `concurrency` callers each send a request,
//! wait for its answer and send the next, until a request count or a duration
//! is reached. Throughput is answers per wall second; latency is per answer,
//! as the caller sees it; the server's own per-stage timings come back in
//! each answer and are summarised alongside.
//!
//! Closed loop (not a fixed arrival rate) is what a robot fleet does: each
//! controller waits for its grasps before it asks again.

use std::collections::BTreeMap;
use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use serde::Serialize;
use tokio::sync::Mutex;

use crate::bench::process;
use crate::bench::stats::{Summary, median};

/// What one answer tells the benchmark.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Reply {
    /// The server's per-stage wall times (ms), as the response carries them.
    pub timings_ms: Vec<(String, f64)>,
    /// Grasps returned.
    pub grasps: usize,
}

/// When a measurement stops: after `requests` answers or `duration`,
/// whichever comes first (requests in flight at the deadline still finish).
#[derive(Clone, Copy, Debug)]
pub struct Bounds {
    pub requests: usize,
    pub duration: Duration,
}

/// One measurement cell.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Cell {
    pub concurrency: usize,
    /// Answers received (errors excluded).
    pub completed: usize,
    pub errors: usize,
    /// The first error's message, if any.
    pub first_error: Option<String>,
    pub wall_s: f64,
    pub throughput_rps: f64,
    /// End-to-end latency as the caller saw it (ms).
    pub latency_ms: Summary,
    /// Median per server stage (ms), stage names sorted.
    pub stage_ms: BTreeMap<String, f64>,
    /// Per answer, the sum of the model's stages (ms; a batched forward
    /// counts whole for each request in it).
    pub model_ms: Summary,
    /// Per answer, latency minus model time (ms): transport, decoding,
    /// queueing, pre- and post-processing.
    pub overhead_ms: Summary,
    /// Per answer, latency minus the planner's compute (preprocess, model,
    /// postprocess; ms): what the transport path costs — the wire, the
    /// codecs, decoding and the batch queue.
    pub transport_ms: Summary,
    /// Per answer, latency minus every stage the server timed (ms): the wire
    /// and the codecs outside the server's clocks.
    pub outside_server_ms: Summary,
    /// Process CPU time (user + system) per answer (ms): the server's plus,
    /// in-process, the load generator's.
    pub cpu_ms_per_request: Option<f64>,
    /// Largest resident set sampled (every 100 ms) during the cell (MiB).
    pub rss_mb_max: Option<f64>,
}

/// How often a cell samples the resident set.
const RSS_INTERVAL: Duration = Duration::from_millis(100);

#[derive(Default)]
struct Tally {
    latencies: Vec<f64>,
    model: Vec<f64>,
    overhead: Vec<f64>,
    transport: Vec<f64>,
    outside: Vec<f64>,
    stages: BTreeMap<String, Vec<f64>>,
    errors: usize,
    first_error: Option<String>,
}

/// The model's share of an answer's timings: the stages named `model.*` when
/// the server prefixes them so, else the stages listed in `model_stages`.
pub fn model_time(timings_ms: &[(String, f64)], model_stages: &[String]) -> f64 {
    let prefixed = timings_ms
        .iter()
        .any(|(stage, _)| stage.starts_with(MODEL_PREFIX));
    timings_ms
        .iter()
        .filter(|(stage, _)| match prefixed {
            true => stage.starts_with(MODEL_PREFIX),
            false => model_stages.contains(stage),
        })
        .map(|(_, ms)| ms)
        .sum()
}

/// The planner's own stages around the model (ms): preprocess + postprocess.
pub fn planner_extra_time(timings_ms: &[(String, f64)]) -> f64 {
    timings_ms
        .iter()
        .filter(|(stage, _)| stage == "preprocess" || stage == "postprocess")
        .map(|(_, ms)| ms)
        .sum()
}

/// The prefix the service gives the model's stages in `timings_ms`.
const MODEL_PREFIX: &str = "model.";

/// Runs `call` from `concurrency` concurrent callers within `bounds`;
/// `model_stages` names the stages of the answers' timings that are model time.
pub async fn closed_loop<F, Fut>(
    concurrency: usize,
    bounds: Bounds,
    model_stages: &[String],
    call: F,
) -> Cell
where
    F: Fn() -> Fut + Clone + Send + Sync + 'static,
    Fut: Future<Output = anyhow::Result<Reply>> + Send + 'static,
{
    let concurrency = concurrency.max(1);
    let model_stages: Arc<Vec<String>> = Arc::new(model_stages.to_vec());
    let issued = Arc::new(AtomicUsize::new(0));
    let tally = Arc::new(Mutex::new(Tally::default()));
    let cpu_start = process::cpu_seconds();
    let started = Instant::now();
    let deadline = started + bounds.duration;
    let done = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let sampler = {
        let done = done.clone();
        tokio::spawn(async move {
            let mut max: Option<f64> = None;
            loop {
                if let Some(rss) = process::rss_mb() {
                    max = Some(max.map_or(rss, |m: f64| m.max(rss)));
                }
                if done.load(Ordering::Relaxed) {
                    return max;
                }
                tokio::time::sleep(RSS_INTERVAL).await;
            }
        })
    };
    let mut callers = tokio::task::JoinSet::new();
    for _ in 0..concurrency {
        let (issued, tally, call) = (issued.clone(), tally.clone(), call.clone());
        let model_stages = model_stages.clone();
        callers.spawn(async move {
            while Instant::now() < deadline
                && issued.fetch_add(1, Ordering::Relaxed) < bounds.requests
            {
                let sent = Instant::now();
                let result = call().await;
                let ms = sent.elapsed().as_secs_f64() * 1e3;
                let mut t = tally.lock().await;
                match result {
                    Ok(reply) => {
                        let server: f64 = reply.timings_ms.iter().map(|(_, v)| v).sum();
                        let model = model_time(&reply.timings_ms, &model_stages);
                        t.latencies.push(ms);
                        t.model.push(model);
                        t.overhead.push(ms - model);
                        t.transport
                            .push(ms - model - planner_extra_time(&reply.timings_ms));
                        t.outside.push(ms - server);
                        for (stage, v) in reply.timings_ms {
                            t.stages.entry(stage).or_default().push(v);
                        }
                    }
                    Err(error) => {
                        t.errors += 1;
                        t.first_error.get_or_insert_with(|| format!("{error:#}"));
                    }
                }
            }
        });
    }
    while callers.join_next().await.is_some() {}
    let wall_s = started.elapsed().as_secs_f64();
    done.store(true, Ordering::Relaxed);
    let rss_mb_max = sampler.await.ok().flatten();
    let cpu = match (cpu_start, process::cpu_seconds()) {
        (Some(a), Some(b)) => Some(b - a),
        _ => None,
    };
    let t = std::mem::take(&mut *tally.lock().await);
    let completed = t.latencies.len();
    Cell {
        concurrency,
        completed,
        errors: t.errors,
        first_error: t.first_error,
        wall_s,
        throughput_rps: completed as f64 / wall_s.max(1e-9),
        latency_ms: Summary::of(&t.latencies),
        stage_ms: t
            .stages
            .iter()
            .map(|(k, v)| (k.clone(), median(v)))
            .collect(),
        model_ms: Summary::of(&t.model),
        overhead_ms: Summary::of(&t.overhead),
        transport_ms: Summary::of(&t.transport),
        outside_server_ms: Summary::of(&t.outside),
        cpu_ms_per_request: cpu
            .filter(|_| completed > 0)
            .map(|s| s * 1e3 / completed as f64),
        rss_mb_max,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn counts_answers_errors_and_stages() {
        let calls = Arc::new(AtomicUsize::new(0));
        let counter = calls.clone();
        let bounds = Bounds {
            requests: 12,
            duration: Duration::from_secs(30),
        };
        let cell = closed_loop(3, bounds, &["model".to_owned()], move || {
            let n = counter.fetch_add(1, Ordering::Relaxed);
            async move {
                tokio::time::sleep(Duration::from_millis(20)).await;
                if n % 4 == 3 {
                    anyhow::bail!("overloaded {n}");
                }
                let timings_ms = vec![("model".into(), n as f64), ("queue".into(), 1.0)];
                Ok(Reply {
                    timings_ms,
                    grasps: 1,
                })
            }
        })
        .await;
        assert_eq!(calls.load(Ordering::Relaxed), 12);
        assert_eq!((cell.completed, cell.errors, cell.concurrency), (9, 3, 3));
        assert!(
            cell.first_error
                .as_deref()
                .unwrap()
                .starts_with("overloaded")
        );
        assert_eq!(cell.latency_ms.count, 9);
        assert!(cell.latency_ms.p50 >= 20.0);
        // Model stage values were 0,1,2,4,5,6,8,9,10: median 5.
        assert_eq!(cell.stage_ms["model"], 5.0);
        assert_eq!((cell.model_ms.p50, cell.model_ms.max), (5.0, 10.0));
        // Latencies are >= 20 ms and stages <= 11 ms: the differences are positive.
        assert!(cell.overhead_ms.p50 > 0.0 && cell.outside_server_ms.max < cell.overhead_ms.max);
        assert!(cell.throughput_rps > 0.0);
        assert!(cell.rss_mb_max.unwrap() > 0.0);
    }

    #[test]
    fn model_time_prefers_the_model_prefix() {
        let stages = ["backbone".to_owned(), "decode".to_owned()];
        let t = |pairs: &[(&str, f64)]| -> Vec<(String, f64)> {
            pairs.iter().map(|(k, v)| ((*k).to_owned(), *v)).collect()
        };
        let prefixed = t(&[
            ("decode", 1.0),
            ("model.backbone", 10.0),
            ("model.decode", 2.0),
            ("queue", 4.0),
        ]);
        assert_eq!(model_time(&prefixed, &stages), 12.0);
        let plain = t(&[("backbone", 10.0), ("decode", 2.0), ("queue", 4.0)]);
        assert_eq!(model_time(&plain, &stages), 12.0);
        assert_eq!(model_time(&[], &stages), 0.0);
        let served = t(&[
            ("decode", 1.0),
            ("queue", 4.0),
            ("preprocess", 2.0),
            ("model.backbone", 10.0),
            ("postprocess", 3.0),
        ]);
        assert_eq!(planner_extra_time(&served), 5.0);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn the_duration_bound_stops_the_callers() {
        let bounds = Bounds {
            requests: usize::MAX,
            duration: Duration::from_millis(50),
        };
        let cell = closed_loop(2, bounds, &[], || async {
            tokio::time::sleep(Duration::from_millis(5)).await;
            Ok(Reply::default())
        })
        .await;
        assert!(
            cell.completed >= 2 && cell.completed < 60,
            "{}",
            cell.completed
        );
        assert!(cell.wall_s < 2.0);
    }
}
