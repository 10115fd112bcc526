//! The training schedule (which sample each step reads, with seeded
//! per-epoch shuffling) and a background loader that prepares the samples of
//! the coming steps on its own thread, through a bounded channel, so the
//! model never waits on file IO or preprocessing.
//!
//! Everything a step's sample depends on is derived from (seed, step) alone:
//! the epoch permutation from (seed, epoch) and the sample's own randomness
//! (augmentation, point sampling) from (seed, step). The loader thread can
//! therefore run ahead freely, and a run resumed at step s sees exactly the
//! samples an uninterrupted run would have.
//!
//! A schedule step is one sample. With k samples per optimizer step
//! (gradient accumulation) the trainer's step s reads schedule steps
//! s·k .. s·k + k; with k = 1 the two counts are the same.

use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

/// ChaCha stream ids: per-step sample RNGs use `step`, epoch permutations use
/// this offset + epoch, the trainer's own RNG [`TRAINER_STREAM`].
const EPOCH_STREAM_BASE: u64 = 1 << 62;
/// Stream of the trainer's RNG (view and query-voxel sampling).
pub const TRAINER_STREAM: u64 = u64::MAX;

/// Which sample each step reads: epoch after epoch of seeded permutations of
/// `0..len`.
#[derive(Clone, Debug)]
pub struct Schedule {
    pub seed: u64,
    pub len: usize,
}

impl Schedule {
    pub fn new(seed: u64, len: usize) -> Self {
        Self { seed, len }
    }

    /// The epoch step `step` falls in.
    pub fn epoch(&self, step: u64) -> u64 {
        step / self.len.max(1) as u64
    }

    /// The permutation of epoch `epoch`.
    pub fn permutation(&self, epoch: u64) -> Vec<usize> {
        let mut order: Vec<usize> = (0..self.len).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        rng.set_stream(EPOCH_STREAM_BASE + epoch);
        order.shuffle(&mut rng);
        order
    }

    /// The sample index step `step` reads.
    pub fn sample(&self, step: u64) -> usize {
        let within = (step % self.len.max(1) as u64) as usize;
        self.permutation(self.epoch(step))[within]
    }

    /// The RNG of step `step`'s sample preparation.
    pub fn step_rng(&self, step: u64) -> ChaCha8Rng {
        step_rng(self.seed, step)
    }
}

/// The RNG stream of one step's sample preparation.
pub fn step_rng(seed: u64, step: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(step);
    rng
}

/// A prepared sample (or the error preparing it) for one step.
pub struct Prepared<T> {
    pub step: u64,
    pub sample: usize,
    pub item: anyhow::Result<T>,
}

/// Prepares the samples of steps `start..end` on a background thread, at
/// most `capacity` ahead of the consumer.
pub struct Loader<T> {
    receiver: Receiver<Prepared<T>>,
    handle: Option<JoinHandle<()>>,
}

impl<T: Send + 'static> Loader<T> {
    /// Spawns the loader. `prepare(sample, rng)` builds one item.
    pub fn spawn<F>(
        schedule: Schedule,
        start: u64,
        end: u64,
        capacity: usize,
        prepare: F,
    ) -> anyhow::Result<Self>
    where
        F: Fn(usize, &mut ChaCha8Rng) -> anyhow::Result<T> + Send + 'static,
    {
        anyhow::ensure!(schedule.len > 0, "the training set is empty");
        let (sender, receiver) = sync_channel(capacity.max(1));
        let handle = std::thread::Builder::new()
            .name("train-loader".into())
            .spawn(move || produce(schedule, start, end, sender, prepare))?;
        Ok(Self {
            receiver,
            handle: Some(handle),
        })
    }

    /// The next step's sample; `None` after the last step.
    pub fn next(&self) -> Option<Prepared<T>> {
        self.receiver.recv().ok()
    }
}

fn produce<T, F>(
    schedule: Schedule,
    start: u64,
    end: u64,
    sender: SyncSender<Prepared<T>>,
    prepare: F,
) where
    F: Fn(usize, &mut ChaCha8Rng) -> anyhow::Result<T>,
{
    let mut epoch = u64::MAX;
    let mut order = Vec::new();
    for step in start..end {
        if schedule.epoch(step) != epoch {
            epoch = schedule.epoch(step);
            order = schedule.permutation(epoch);
        }
        let sample = order[(step % schedule.len as u64) as usize];
        let item = prepare(sample, &mut schedule.step_rng(step));
        if sender.send(Prepared { step, sample, item }).is_err() {
            return; // the consumer is gone
        }
    }
}

impl<T> Drop for Loader<T> {
    fn drop(&mut self) {
        // Unblock a producer waiting on a full channel, then wait for it.
        let (_, dead) = sync_channel::<Prepared<T>>(0);
        drop(std::mem::replace(&mut self.receiver, dead));
        if let Some(handle) = self.handle.take() {
            let _ = handle.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn every_epoch_visits_every_sample_once_in_a_seeded_order() {
        let schedule = Schedule::new(5, 7);
        let first: Vec<usize> = (0..7).map(|s| schedule.sample(s)).collect();
        let second: Vec<usize> = (7..14).map(|s| schedule.sample(s)).collect();
        let mut sorted = first.clone();
        sorted.sort();
        assert_eq!(sorted, (0..7).collect::<Vec<_>>());
        assert_ne!(first, second, "epochs are shuffled differently");
        assert_eq!(
            first,
            (0..7)
                .map(|s| Schedule::new(5, 7).sample(s))
                .collect::<Vec<_>>()
        );
        assert_ne!(
            first,
            (0..7)
                .map(|s| Schedule::new(6, 7).sample(s))
                .collect::<Vec<_>>()
        );
    }

    #[test]
    fn loader_delivers_steps_in_order_and_a_resumed_loader_matches() {
        let prepare = |sample: usize, rng: &mut ChaCha8Rng| Ok((sample, rng.random::<u64>()));
        let full = Loader::spawn(Schedule::new(9, 5), 0, 12, 2, prepare).unwrap();
        let mut all = Vec::new();
        while let Some(p) = full.next() {
            all.push((p.step, p.sample, p.item.unwrap()));
        }
        assert_eq!(
            all.iter().map(|a| a.0).collect::<Vec<_>>(),
            (0..12).collect::<Vec<_>>()
        );
        let resumed = Loader::spawn(Schedule::new(9, 5), 7, 12, 2, prepare).unwrap();
        let mut tail = Vec::new();
        while let Some(p) = resumed.next() {
            tail.push((p.step, p.sample, p.item.unwrap()));
        }
        assert_eq!(tail, all[7..]);
    }

    #[test]
    fn dropping_a_loader_mid_run_stops_its_thread() {
        let loader = Loader::spawn(Schedule::new(1, 3), 0, 1_000_000, 1, |s, _| Ok(s)).unwrap();
        assert!(loader.next().is_some());
        drop(loader); // must return (joins the producer)
    }

    #[test]
    fn errors_reach_the_consumer() {
        let loader = Loader::spawn(Schedule::new(1, 2), 0, 2, 1, |s, _| {
            if s == 0 {
                anyhow::bail!("bad file")
            } else {
                Ok(s)
            }
        })
        .unwrap();
        let results: Vec<bool> = std::iter::from_fn(|| loader.next())
            .map(|p| p.item.is_ok())
            .collect();
        assert_eq!(results.len(), 2);
        assert_eq!(results.iter().filter(|ok| !**ok).count(), 1);
    }
}
