//! Dynamic batching, Triton-like: concurrent requests wait in one bounded
//! queue; when a worker is free, a batch takes every request already queued
//! (up to `max_batch`) and, only while it is short, waits up to `max_delay`
//! after its first request for more. The default delay is 0: a lone request
//! never waits, and requests that arrive during a forward form the next
//! batch. Batches run in FIFO order on dedicated worker threads, never on the
//! async runtime.
//!
//! - A full queue refuses at once ([`BatchError::QueueFull`]); nothing waits
//!   unboundedly.
//! - A request whose deadline passes while it waits is answered
//!   [`BatchError::DeadlineExceeded`] at its deadline and is skipped without
//!   compute when its batch forms.
//! - Each output goes back to its caller as soon as the handler delivers it,
//!   not when the whole batch is done: a caller whose cloud finished first
//!   sends its next request while the rest of its batch computes, so the
//!   queue refills and the cores never wait on a batch's slowest member.
//! - A panic in the handler fails the requests of its batch not yet
//!   answered; the worker carries on with the next batch.
//! - [`Batcher::shutdown`] stops accepting, runs what was accepted, and joins
//!   the workers.
//!
//! The batcher knows nothing about grasps: the handler is any function that
//! delivers one output per input of a batch.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, mpsc as std_mpsc};
use std::thread::JoinHandle;
use std::time::Duration;

use tokio::sync::{OwnedSemaphorePermit, Semaphore, mpsc, oneshot};
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

use crate::service::metrics::Histogram;

/// Batching parameters (see the README's "Configuration").
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BatchConfig {
    /// A batch closes when it holds this many requests.
    pub max_batch: usize,
    /// ... or this long after its first request arrived (0: take what is
    /// queued and go).
    pub max_delay: Duration,
    /// Requests waiting for a batch, at most; more are refused.
    pub queue_capacity: usize,
    /// Worker threads running batches in parallel.
    pub workers: usize,
}

impl Default for BatchConfig {
    fn default() -> Self {
        Self {
            max_batch: 8,
            max_delay: Duration::ZERO,
            queue_capacity: 64,
            workers: 1,
        }
    }
}

/// Why a submitted input got no output.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum BatchError {
    #[error("the request queue is full ({capacity} waiting)")]
    QueueFull { capacity: usize },
    #[error("the deadline passed before the request was computed")]
    DeadlineExceeded,
    #[error("the batcher is shutting down")]
    ShuttingDown,
    #[error("the batch failed: {0}")]
    Failed(String),
}

/// An output plus what batching cost it.
#[derive(Clone, Debug)]
pub struct Batched<O> {
    pub output: O,
    /// Time from submission until its batch started (ms).
    pub queue_ms: f64,
    /// How many requests its batch held.
    pub batch_size: usize,
}

/// Hands the output for input `i` of a batch to its caller at once (later
/// deliveries for the same input are ignored).
pub type Deliver<'a, O> = dyn Fn(usize, O) + Sync + 'a;

/// The function a worker runs on each batch: it delivers one output per
/// input, by index, each as soon as it is ready. An input left undelivered
/// when it returns is answered [`BatchError::Failed`].
pub type Handler<I, O> = Arc<dyn Fn(Vec<I>, &Deliver<'_, O>) + Send + Sync>;

/// Counters and histograms the batcher keeps (rendered by `service::metrics`).
#[derive(Debug)]
pub struct BatchStats {
    pub submitted: AtomicU64,
    pub rejected_full: AtomicU64,
    pub expired: AtomicU64,
    pub batches: AtomicU64,
    pub failed_batches: AtomicU64,
    pub batch_size: Histogram,
    pub queue_wait_seconds: Histogram,
    pub batch_seconds: Histogram,
}

impl Default for BatchStats {
    fn default() -> Self {
        Self {
            submitted: AtomicU64::new(0),
            rejected_full: AtomicU64::new(0),
            expired: AtomicU64::new(0),
            batches: AtomicU64::new(0),
            failed_batches: AtomicU64::new(0),
            batch_size: Histogram::new(&[1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0]),
            queue_wait_seconds: Histogram::new(&[0.001, 0.005, 0.01, 0.05, 0.1, 0.5, 1.0, 5.0]),
            batch_seconds: Histogram::new(&[0.01, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0]),
        }
    }
}

struct Job<I, O> {
    input: I,
    deadline: Instant,
    submitted: Instant,
    reply: oneshot::Sender<Result<Batched<O>, BatchError>>,
}

struct Batch<I, O> {
    jobs: Vec<Job<I, O>>,
    started: Instant,
    _worker_slot: OwnedSemaphorePermit,
}

/// Handle to a running batcher; cheap to share behind an `Arc`.
pub struct Batcher<I, O> {
    queue: mpsc::Sender<Job<I, O>>,
    capacity: usize,
    closed: AtomicBool,
    stop: CancellationToken,
    stats: Arc<BatchStats>,
    collector: Mutex<Option<tokio::task::JoinHandle<()>>>,
    workers: Mutex<Vec<JoinHandle<()>>>,
}

impl<I: Send + 'static, O: Send + 'static> Batcher<I, O> {
    /// Starts the collector task (on the current tokio runtime) and the worker
    /// threads.
    pub fn start(config: BatchConfig, handler: Handler<I, O>) -> Self {
        let config = BatchConfig {
            max_batch: config.max_batch.max(1),
            queue_capacity: config.queue_capacity.max(1),
            workers: config.workers.max(1),
            ..config
        };
        let stats = Arc::new(BatchStats::default());
        let (queue, incoming) = mpsc::channel(config.queue_capacity);
        let (dispatch, batches) = std_mpsc::channel::<Batch<I, O>>();
        let batches = Arc::new(Mutex::new(batches));
        let workers = (0..config.workers)
            .map(|i| {
                let (batches, handler, stats) = (batches.clone(), handler.clone(), stats.clone());
                std::thread::Builder::new()
                    .name(format!("occugrasp-worker-{i}"))
                    .spawn(move || worker_loop(&batches, &handler, &stats))
                    .expect("spawning a worker thread")
            })
            .collect();
        let slots = Arc::new(Semaphore::new(config.workers));
        let stop = CancellationToken::new();
        let collector = tokio::spawn(collect(
            config,
            incoming,
            slots,
            dispatch,
            stats.clone(),
            stop.clone(),
        ));
        Self {
            queue,
            capacity: config.queue_capacity,
            closed: AtomicBool::new(false),
            stop,
            stats,
            collector: Mutex::new(Some(collector)),
            workers: Mutex::new(workers),
        }
    }

    /// Queues one input and waits for its output, until `deadline` at most.
    pub async fn submit(&self, input: I, deadline: Instant) -> Result<Batched<O>, BatchError> {
        if self.closed.load(Ordering::Acquire) {
            return Err(BatchError::ShuttingDown);
        }
        let now = Instant::now();
        if deadline <= now {
            self.stats.expired.fetch_add(1, Ordering::Relaxed);
            return Err(BatchError::DeadlineExceeded);
        }
        let (reply, answer) = oneshot::channel();
        let job = Job {
            input,
            deadline,
            submitted: now,
            reply,
        };
        match self.queue.try_send(job) {
            Ok(()) => {}
            Err(mpsc::error::TrySendError::Full(_)) => {
                self.stats.rejected_full.fetch_add(1, Ordering::Relaxed);
                return Err(BatchError::QueueFull {
                    capacity: self.capacity,
                });
            }
            Err(mpsc::error::TrySendError::Closed(_)) => return Err(BatchError::ShuttingDown),
        }
        self.stats.submitted.fetch_add(1, Ordering::Relaxed);
        match tokio::time::timeout_at(deadline, answer).await {
            Ok(Ok(result)) => result,
            Ok(Err(_dropped)) => Err(BatchError::ShuttingDown),
            Err(_elapsed) => {
                self.stats.expired.fetch_add(1, Ordering::Relaxed);
                Err(BatchError::DeadlineExceeded)
            }
        }
    }

    pub fn stats(&self) -> &Arc<BatchStats> {
        &self.stats
    }

    /// Requests currently waiting for a batch.
    pub fn queued(&self) -> usize {
        self.capacity - self.queue.capacity()
    }

    /// Stops accepting, runs every accepted request, then joins the workers.
    pub async fn shutdown(&self) {
        self.closed.store(true, Ordering::Release);
        self.stop.cancel();
        let collector = self.collector.lock().expect("collector lock").take();
        if let Some(collector) = collector {
            let _ = collector.await;
        }
        // The collector held the only dispatch sender: the workers stop once
        // they have run what it dispatched.
        let workers = std::mem::take(&mut *self.workers.lock().expect("workers lock"));
        let _ = tokio::task::spawn_blocking(move || {
            for worker in workers {
                let _ = worker.join();
            }
        })
        .await;
    }
}

/// Gathers batches from the queue in FIFO order and hands them to workers.
async fn collect<I, O>(
    config: BatchConfig,
    mut incoming: mpsc::Receiver<Job<I, O>>,
    slots: Arc<Semaphore>,
    dispatch: std_mpsc::Sender<Batch<I, O>>,
    stats: Arc<BatchStats>,
    stop: CancellationToken,
) {
    let mut stopping = false;
    loop {
        let Ok(slot) = slots.clone().acquire_owned().await else {
            return;
        };
        let first = loop {
            tokio::select! {
                job = incoming.recv() => break job,
                () = stop.cancelled(), if !stopping => {
                    // No new jobs; the loop drains what is queued, then ends.
                    stopping = true;
                    incoming.close();
                }
            }
        };
        let Some(first) = first else { return };
        let batch_deadline = Instant::now() + config.max_delay;
        let mut jobs = Vec::with_capacity(config.max_batch);
        keep_if_live(first, &mut jobs, &stats);
        // What is queued is taken without a timer: tokio's timers tick in
        // milliseconds, so even an already-passed deadline cost every
        // request ~1 ms of queueing. Only a positive max_delay waits.
        while jobs.len() < config.max_batch {
            let next = match incoming.try_recv() {
                Ok(job) => Some(job),
                Err(mpsc::error::TryRecvError::Empty) if Instant::now() < batch_deadline => {
                    tokio::time::timeout_at(batch_deadline, incoming.recv())
                        .await
                        .ok()
                        .flatten()
                }
                Err(_) => None,
            };
            match next {
                Some(job) => keep_if_live(job, &mut jobs, &stats),
                None => break,
            }
        }
        if jobs.is_empty() {
            continue;
        }
        let batch = Batch {
            jobs,
            started: Instant::now(),
            _worker_slot: slot,
        };
        if dispatch.send(batch).is_err() {
            return;
        }
    }
}

/// Drops a job whose deadline passed or whose caller gave up, answering it
/// without compute.
fn keep_if_live<I, O>(job: Job<I, O>, jobs: &mut Vec<Job<I, O>>, stats: &BatchStats) {
    if job.reply.is_closed() {
        return;
    }
    if job.deadline <= Instant::now() {
        stats.expired.fetch_add(1, Ordering::Relaxed);
        let _ = job.reply.send(Err(BatchError::DeadlineExceeded));
        return;
    }
    jobs.push(job);
}

fn worker_loop<I, O: Send>(
    batches: &Mutex<std_mpsc::Receiver<Batch<I, O>>>,
    handler: &Handler<I, O>,
    stats: &BatchStats,
) {
    loop {
        let next = batches.lock().map(|receiver| receiver.recv());
        let Ok(Ok(batch)) = next else { return };
        run_batch(batch, handler, stats);
    }
}

fn run_batch<I, O: Send>(batch: Batch<I, O>, handler: &Handler<I, O>, stats: &BatchStats) {
    let size = batch.jobs.len();
    stats.batches.fetch_add(1, Ordering::Relaxed);
    stats.batch_size.observe(size as f64);
    let mut inputs = Vec::with_capacity(size);
    let mut replies = Vec::with_capacity(size);
    for job in batch.jobs {
        let waited = batch.started.saturating_duration_since(job.submitted);
        stats.queue_wait_seconds.observe(waited.as_secs_f64());
        inputs.push(job.input);
        replies.push(Mutex::new(Some((job.reply, waited.as_secs_f64() * 1e3))));
    }
    let deliver = |i: usize, output: O| {
        let reply = replies.get(i).and_then(|slot| take_reply(slot));
        if let Some((reply, queue_ms)) = reply {
            let _ = reply.send(Ok(Batched {
                output,
                queue_ms,
                batch_size: size,
            }));
        }
    };
    let outcome = catch_unwind(AssertUnwindSafe(|| handler(inputs, &deliver)));
    stats
        .batch_seconds
        .observe(batch.started.elapsed().as_secs_f64());
    let (panicked, message) = match outcome {
        Ok(()) => (
            false,
            "the batch handler delivered no output for this request".to_owned(),
        ),
        Err(panic) => {
            let message = panic_message(panic.as_ref());
            tracing::error!(batch_size = size, panic = %message, "a batch panicked; its unanswered requests fail, the worker goes on");
            (
                true,
                format!("internal error while computing the batch: {message}"),
            )
        }
    };
    let undelivered: Vec<Reply<O>> = replies.iter().filter_map(take_reply).collect();
    // Counted before the callers hear of it.
    if panicked || !undelivered.is_empty() {
        stats.failed_batches.fetch_add(1, Ordering::Relaxed);
    }
    for (reply, _) in undelivered {
        let _ = reply.send(Err(BatchError::Failed(message.clone())));
    }
}

type Reply<O> = (oneshot::Sender<Result<Batched<O>, BatchError>>, f64);

/// The reply of a request not answered yet (a panic elsewhere in the batch
/// cannot leave the slot unusable).
fn take_reply<O>(slot: &Mutex<Option<Reply<O>>>) -> Option<Reply<O>> {
    slot.lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
        .take()
}

fn panic_message(panic: &(dyn std::any::Any + Send)) -> String {
    match (panic.downcast_ref::<&str>(), panic.downcast_ref::<String>()) {
        (Some(s), _) => (*s).to_owned(),
        (None, Some(s)) => s.clone(),
        (None, None) => "a panic without a message".to_owned(),
    }
}

#[cfg(test)]
mod tests {
    //! The batcher with a counting test double for the handler.

    use std::sync::mpsc as std_mpsc;

    use futures::future::join_all;

    use super::*;

    const LONG: Duration = Duration::from_secs(30);

    fn far_deadline() -> Instant {
        Instant::now() + LONG
    }

    fn deliver_all(inputs: Vec<u32>, deliver: &Deliver<'_, u32>) {
        for (i, x) in inputs.into_iter().enumerate() {
            deliver(i, x * 10);
        }
    }

    /// A handler that multiplies by ten and records each batch it saw.
    type BatchLog = Arc<Mutex<Vec<Vec<u32>>>>;

    fn recording() -> (Handler<u32, u32>, BatchLog) {
        let seen = Arc::new(Mutex::new(Vec::new()));
        let log = seen.clone();
        let handler: Handler<u32, u32> = Arc::new(move |inputs: Vec<u32>, deliver| {
            log.lock().unwrap().push(inputs.clone());
            deliver_all(inputs, deliver);
        });
        (handler, seen)
    }

    /// A handler that blocks until released, announcing each batch it starts.
    fn gated() -> (
        Handler<u32, u32>,
        std_mpsc::Receiver<Vec<u32>>,
        std_mpsc::Sender<()>,
    ) {
        let (started_tx, started_rx) = std_mpsc::channel();
        let (release_tx, release_rx) = std_mpsc::channel::<()>();
        let release_rx = Mutex::new(release_rx);
        let handler: Handler<u32, u32> = Arc::new(move |inputs: Vec<u32>, deliver| {
            started_tx.send(inputs.clone()).unwrap();
            release_rx.lock().unwrap().recv().unwrap();
            deliver_all(inputs, deliver);
        });
        (handler, started_rx, release_tx)
    }

    async fn next_started(started: &std_mpsc::Receiver<Vec<u32>>) -> Vec<u32> {
        loop {
            if let Ok(batch) = started.try_recv() {
                return batch;
            }
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
    }

    fn config(max_batch: usize, max_delay: Duration, queue_capacity: usize) -> BatchConfig {
        BatchConfig {
            max_batch,
            max_delay,
            queue_capacity,
            workers: 1,
        }
    }

    #[tokio::test]
    async fn concurrent_requests_share_batches_and_get_their_own_answers() {
        let (handler, seen) = recording();
        let batcher = Batcher::start(config(4, LONG, 16), handler);
        let answers = join_all((1..=8u32).map(|x| batcher.submit(x, far_deadline()))).await;
        for (x, answer) in (1..=8u32).zip(answers) {
            assert_eq!(answer.unwrap().output, x * 10);
        }
        let batches = seen.lock().unwrap().clone();
        assert_eq!(
            batches,
            vec![vec![1, 2, 3, 4], vec![5, 6, 7, 8]],
            "FIFO, closed at max_batch"
        );
        assert_eq!(batcher.stats().batches.load(Ordering::Relaxed), 2);
        batcher.shutdown().await;
    }

    #[tokio::test]
    async fn a_lone_request_runs_when_max_delay_passes() {
        let (handler, seen) = recording();
        let batcher = Batcher::start(config(8, Duration::from_millis(20), 16), handler);
        let answer = tokio::time::timeout(LONG, batcher.submit(3, far_deadline()))
            .await
            .unwrap()
            .unwrap();
        assert_eq!((answer.output, answer.batch_size), (30, 1));
        assert_eq!(seen.lock().unwrap().len(), 1);
    }

    #[tokio::test]
    async fn with_no_delay_a_lone_request_goes_at_once_and_a_busy_worker_batches_the_queue() {
        let (handler, started, release) = gated();
        let batcher = Arc::new(Batcher::start(config(8, Duration::ZERO, 16), handler));
        let submit = |x: u32| {
            let batcher = batcher.clone();
            tokio::spawn(async move { batcher.submit(x, far_deadline()).await })
        };
        let first = submit(1);
        assert_eq!(next_started(&started).await, vec![1], "no wait for company");
        let queued: Vec<_> = (2..=4).map(submit).collect();
        while batcher.queued() < 3 {
            tokio::task::yield_now().await;
        }
        release.send(()).unwrap();
        assert_eq!(next_started(&started).await, vec![2, 3, 4]);
        release.send(()).unwrap();
        assert_eq!(first.await.unwrap().unwrap().batch_size, 1);
        for (x, task) in (2..=4u32).zip(queued) {
            let answer = task.await.unwrap().unwrap();
            assert_eq!((answer.output, answer.batch_size), (x * 10, 3));
        }
    }

    #[tokio::test]
    async fn a_full_queue_refuses_at_once() {
        let (handler, started, release) = gated();
        let batcher = Arc::new(Batcher::start(config(1, Duration::ZERO, 2), handler));
        let running = tokio::spawn({
            let batcher = batcher.clone();
            async move { batcher.submit(1, far_deadline()).await }
        });
        assert_eq!(next_started(&started).await, vec![1]);
        let queued: Vec<_> = (2..=3u32)
            .map(|x| {
                let batcher = batcher.clone();
                tokio::spawn(async move { batcher.submit(x, far_deadline()).await })
            })
            .collect();
        while batcher.queued() < 2 {
            tokio::task::yield_now().await;
        }
        let refused = batcher.submit(4, far_deadline()).await;
        assert_eq!(refused.unwrap_err(), BatchError::QueueFull { capacity: 2 });
        for _ in 0..3 {
            release.send(()).unwrap();
        }
        assert_eq!(running.await.unwrap().unwrap().output, 10);
        for (x, task) in (2..=3u32).zip(queued) {
            assert_eq!(task.await.unwrap().unwrap().output, x * 10);
        }
        assert_eq!(batcher.stats().rejected_full.load(Ordering::Relaxed), 1);
    }

    #[tokio::test]
    async fn a_deadline_that_passes_in_the_queue_is_answered_without_compute() {
        let (handler, started, release) = gated();
        let batcher = Arc::new(Batcher::start(config(1, Duration::ZERO, 4), handler));
        let running = tokio::spawn({
            let batcher = batcher.clone();
            async move { batcher.submit(1, far_deadline()).await }
        });
        next_started(&started).await;
        let expired = batcher
            .submit(2, Instant::now() + Duration::from_millis(30))
            .await;
        assert_eq!(expired.unwrap_err(), BatchError::DeadlineExceeded);
        let late = tokio::spawn({
            let batcher = batcher.clone();
            async move { batcher.submit(3, far_deadline()).await }
        });
        release.send(()).unwrap();
        assert_eq!(running.await.unwrap().unwrap().output, 10);
        assert_eq!(
            next_started(&started).await,
            vec![3],
            "request 2 never reached the handler"
        );
        release.send(()).unwrap();
        assert_eq!(late.await.unwrap().unwrap().output, 30);
    }

    #[tokio::test]
    async fn a_panic_fails_only_its_batch() {
        let handler: Handler<u32, u32> = Arc::new(|inputs: Vec<u32>, deliver| {
            for (i, &x) in inputs.iter().enumerate() {
                assert!(x != 13, "unlucky input");
                deliver(i, x);
            }
        });
        let batcher = Batcher::start(config(1, Duration::ZERO, 4), handler);
        let failed = batcher.submit(13, far_deadline()).await.unwrap_err();
        assert!(
            matches!(&failed, BatchError::Failed(m) if m.contains("unlucky input")),
            "{failed:?}"
        );
        assert_eq!(batcher.submit(7, far_deadline()).await.unwrap().output, 7);
        assert_eq!(batcher.stats().failed_batches.load(Ordering::Relaxed), 1);
    }

    #[tokio::test]
    async fn a_delivered_output_returns_before_its_batch_ends_and_an_undelivered_one_fails() {
        // Input 0 is delivered at once; the handler then waits for a release
        // and never delivers input 2.
        let (release_tx, release_rx) = std_mpsc::channel::<()>();
        let release_rx = Mutex::new(release_rx);
        let handler: Handler<u32, u32> = Arc::new(move |inputs: Vec<u32>, deliver| {
            deliver(0, inputs[0] * 10);
            release_rx.lock().unwrap().recv().unwrap();
            deliver(1, inputs[1] * 10);
            deliver(1, 0);
        });
        let batcher = Arc::new(Batcher::start(config(3, LONG, 8), handler));
        let tasks: Vec<_> = (1..=3u32)
            .map(|x| {
                let batcher = batcher.clone();
                tokio::spawn(async move { batcher.submit(x, far_deadline()).await })
            })
            .collect();
        let mut tasks = tasks.into_iter();
        let first = tokio::time::timeout(LONG, tasks.next().unwrap())
            .await
            .unwrap()
            .unwrap()
            .unwrap();
        assert_eq!((first.output, first.batch_size), (10, 3));
        assert_eq!(batcher.stats().batches.load(Ordering::Relaxed), 1);
        release_tx.send(()).unwrap();
        let second = tasks.next().unwrap().await.unwrap().unwrap();
        assert_eq!(second.output, 20, "the first delivery counts");
        let third = tasks.next().unwrap().await.unwrap().unwrap_err();
        assert!(
            matches!(&third, BatchError::Failed(m) if m.contains("no output")),
            "{third:?}"
        );
        assert_eq!(batcher.stats().failed_batches.load(Ordering::Relaxed), 1);
    }

    #[tokio::test]
    async fn shutdown_finishes_what_was_accepted_and_refuses_the_rest() {
        let (handler, started, release) = gated();
        let batcher = Arc::new(Batcher::start(config(2, Duration::ZERO, 8), handler));
        let accepted: Vec<_> = (1..=3u32)
            .map(|x| {
                let batcher = batcher.clone();
                tokio::spawn(async move { batcher.submit(x, far_deadline()).await })
            })
            .collect();
        next_started(&started).await;
        while batcher.stats().submitted.load(Ordering::Relaxed) < 3 {
            tokio::task::yield_now().await;
        }
        let stopping = tokio::spawn({
            let batcher = batcher.clone();
            async move { batcher.shutdown().await }
        });
        while !batcher.closed.load(Ordering::Acquire) {
            tokio::task::yield_now().await;
        }
        assert_eq!(
            batcher.submit(9, far_deadline()).await.unwrap_err(),
            BatchError::ShuttingDown
        );
        for _ in 0..3 {
            release.send(()).unwrap();
        }
        for (x, task) in (1..=3u32).zip(accepted) {
            assert_eq!(task.await.unwrap().unwrap().output, x * 10);
        }
        stopping.await.unwrap();
    }
}
