//! Prometheus metrics, written out by hand in the text exposition format
//! (`GET /metrics`): request counts per transport and outcome, the batcher's
//! batch-size and queue-wait histograms, model forward passes, and per-stage
//! times.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

use crate::batch::BatchStats;

/// A cumulative histogram with fixed upper bounds (plus +Inf).
#[derive(Debug)]
pub struct Histogram {
    bounds: Vec<f64>,
    buckets: Vec<AtomicU64>,
    count: AtomicU64,
    sum_micros: AtomicU64,
}

impl Histogram {
    pub fn new(bounds: &[f64]) -> Self {
        Self {
            bounds: bounds.to_vec(),
            buckets: bounds.iter().map(|_| AtomicU64::new(0)).collect(),
            count: AtomicU64::new(0),
            sum_micros: AtomicU64::new(0),
        }
    }

    pub fn observe(&self, value: f64) {
        for (bound, bucket) in self.bounds.iter().zip(&self.buckets) {
            if value <= *bound {
                bucket.fetch_add(1, Ordering::Relaxed);
            }
        }
        self.count.fetch_add(1, Ordering::Relaxed);
        self.sum_micros
            .fetch_add((value.max(0.0) * 1e6) as u64, Ordering::Relaxed);
    }

    pub fn count(&self) -> u64 {
        self.count.load(Ordering::Relaxed)
    }

    fn render(&self, out: &mut String, name: &str, help: &str) {
        let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} histogram");
        for (bound, bucket) in self.bounds.iter().zip(&self.buckets) {
            let _ = writeln!(
                out,
                "{name}_bucket{{le=\"{bound}\"}} {}",
                bucket.load(Ordering::Relaxed)
            );
        }
        let count = self.count();
        let sum = self.sum_micros.load(Ordering::Relaxed) as f64 / 1e6;
        let _ = writeln!(
            out,
            "{name}_bucket{{le=\"+Inf\"}} {count}\n{name}_sum {sum}\n{name}_count {count}"
        );
    }
}

/// Everything `/metrics` reports, shared by the transports and the planner.
#[derive(Debug, Default)]
pub struct Metrics {
    requests: Mutex<BTreeMap<(&'static str, &'static str), u64>>,
    stage_ms: Mutex<BTreeMap<String, (f64, u64)>>,
    pub model_forwards: AtomicU64,
}

impl Metrics {
    /// Counts one finished request: `outcome` is "ok" or an error code.
    pub fn count_request(&self, transport: &'static str, outcome: &'static str) {
        *self
            .requests
            .lock()
            .expect("metrics lock")
            .entry((transport, outcome))
            .or_default() += 1;
    }

    pub fn observe_stages<'a>(&self, stages: impl IntoIterator<Item = (&'a str, f64)>) {
        let mut map = self.stage_ms.lock().expect("metrics lock");
        for (stage, ms) in stages {
            let entry = map.entry(stage.to_owned()).or_default();
            entry.0 += ms;
            entry.1 += 1;
        }
    }

    /// Requests counted so far for a transport, over every outcome.
    pub fn requests(&self, transport: &str) -> u64 {
        let map = self.requests.lock().expect("metrics lock");
        map.iter()
            .filter(|((t, _), _)| *t == transport)
            .map(|(_, n)| n)
            .sum()
    }

    /// The Prometheus text exposition.
    pub fn render(&self, batch: &BatchStats, queued: usize, ready: bool) -> String {
        let mut out = String::new();
        out.push_str(
            "# HELP occugrasp_requests_total Requests answered, by transport and outcome.\n",
        );
        out.push_str("# TYPE occugrasp_requests_total counter\n");
        for ((transport, outcome), n) in self.requests.lock().expect("metrics lock").iter() {
            let _ = writeln!(
                out,
                "occugrasp_requests_total{{transport=\"{transport}\",outcome=\"{outcome}\"}} {n}"
            );
        }
        let counters = [
            (
                "occugrasp_model_forwards_total",
                "Model forward passes (one per batch and seed).",
                &self.model_forwards,
            ),
            (
                "occugrasp_batches_total",
                "Batches run by the workers.",
                &batch.batches,
            ),
            (
                "occugrasp_batches_failed_total",
                "Batches that panicked or failed.",
                &batch.failed_batches,
            ),
            (
                "occugrasp_queue_submitted_total",
                "Requests accepted into the queue.",
                &batch.submitted,
            ),
            (
                "occugrasp_queue_rejected_total",
                "Requests refused because the queue was full.",
                &batch.rejected_full,
            ),
            (
                "occugrasp_deadline_exceeded_total",
                "Requests whose deadline passed before compute.",
                &batch.expired,
            ),
        ];
        for (name, help, value) in counters {
            let _ = writeln!(
                out,
                "# HELP {name} {help}\n# TYPE {name} counter\n{name} {}",
                value.load(Ordering::Relaxed)
            );
        }
        let _ = writeln!(
            out,
            "# HELP occugrasp_queue_depth Requests waiting for a batch.\n# TYPE occugrasp_queue_depth gauge\noccugrasp_queue_depth {queued}"
        );
        let _ = writeln!(
            out,
            "# HELP occugrasp_ready 1 once the model is loaded and warmed up.\n# TYPE occugrasp_ready gauge\noccugrasp_ready {}",
            u8::from(ready)
        );
        batch
            .batch_size
            .render(&mut out, "occugrasp_batch_size", "Requests per batch.");
        batch.queue_wait_seconds.render(
            &mut out,
            "occugrasp_queue_wait_seconds",
            "Time from arrival to batch start.",
        );
        batch.batch_seconds.render(
            &mut out,
            "occugrasp_batch_seconds",
            "Time to compute one batch.",
        );
        out.push_str("# HELP occugrasp_stage_milliseconds_sum Time spent per stage.\n");
        out.push_str("# TYPE occugrasp_stage_milliseconds_sum counter\n");
        let stages = self.stage_ms.lock().expect("metrics lock");
        for (stage, (sum, _)) in stages.iter() {
            let _ = writeln!(
                out,
                "occugrasp_stage_milliseconds_sum{{stage=\"{stage}\"}} {sum}"
            );
        }
        out.push_str("# HELP occugrasp_stage_milliseconds_count Observations per stage.\n");
        out.push_str("# TYPE occugrasp_stage_milliseconds_count counter\n");
        for (stage, (_, count)) in stages.iter() {
            let _ = writeln!(
                out,
                "occugrasp_stage_milliseconds_count{{stage=\"{stage}\"}} {count}"
            );
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_buckets_are_cumulative() {
        let h = Histogram::new(&[1.0, 2.0]);
        for v in [0.5, 1.5, 3.0] {
            h.observe(v);
        }
        let mut out = String::new();
        h.render(&mut out, "x", "help");
        assert!(out.contains("x_bucket{le=\"1\"} 1\n"), "{out}");
        assert!(out.contains("x_bucket{le=\"2\"} 2\n"), "{out}");
        assert!(out.contains("x_bucket{le=\"+Inf\"} 3\n"), "{out}");
        assert!(out.contains("x_sum 5\n"), "{out}");
    }
}
