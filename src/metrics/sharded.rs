//! Metrics that the request threads update without sharing a lock or a cache line.
//!
//! `prometheus_client`'s histogram takes a mutex for every observation, and its counter is one
//! atomic: on the decision path both request threads update them for every request, and the
//! cache line travels between the cores. Here each thread adds to a shard of its own and a
//! scrape sums the shards: measurably more decisions per second (`benches/load/ab.sh`).

use std::cell::Cell;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::time::Duration;

use prometheus_client::encoding::{EncodeMetric, MetricEncoder, NoLabelSet};
use prometheus_client::metrics::histogram::exponential_buckets;
use prometheus_client::metrics::{MetricType, TypedMetric};

/// Shards per metric: more than the request threads of the machines we run on, so two
/// threads rarely share one.
const SHARDS: usize = 16;

/// The shard of the calling thread, assigned round-robin on its first use.
fn shard_index() -> usize {
    static NEXT: AtomicUsize = AtomicUsize::new(0);
    thread_local! {
        static INDEX: Cell<Option<usize>> = const { Cell::new(None) };
    }
    INDEX.with(|index| {
        index.get().unwrap_or_else(|| {
            let assigned = NEXT.fetch_add(1, Ordering::Relaxed) % SHARDS;
            index.set(Some(assigned));
            assigned
        })
    })
}

/// Upper bounds of a latency histogram's buckets (the last, `+Inf`, is implicit).
pub const LATENCY_BOUNDS: usize = 48;

/// 50 µs to about 2 s in steps of 25 %, fine enough to read a p99 from; the bounds
/// `prometheus_client`'s own histogram had, to the last digit.
fn latency_bounds() -> [f64; LATENCY_BOUNDS] {
    let mut bounds = [f64::INFINITY; LATENCY_BOUNDS];
    for (bound, value) in
        bounds
            .iter_mut()
            .zip(exponential_buckets(0.000_05, 1.25, LATENCY_BOUNDS as u16))
    {
        *bound = value;
    }
    bounds
}

/// One thread's part of a [`LatencyHistogram`], on cache lines of its own.
#[repr(align(128))]
struct HistogramShard {
    count: AtomicU64,
    sum_nanos: AtomicU64,
    /// Observations per bucket (not cumulative); the last is `+Inf`.
    buckets: [AtomicU64; LATENCY_BOUNDS + 1],
}

impl Default for HistogramShard {
    fn default() -> Self {
        Self {
            count: AtomicU64::new(0),
            sum_nanos: AtomicU64::new(0),
            buckets: std::array::from_fn(|_| AtomicU64::new(0)),
        }
    }
}

/// A histogram of durations, in seconds.
#[derive(Clone)]
pub struct LatencyHistogram {
    inner: Arc<HistogramInner>,
}

struct HistogramInner {
    bounds: [f64; LATENCY_BOUNDS],
    shards: [HistogramShard; SHARDS],
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self {
            inner: Arc::new(HistogramInner {
                bounds: latency_bounds(),
                shards: Default::default(),
            }),
        }
    }
}

impl std::fmt::Debug for LatencyHistogram {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (sum, count, _) = self.snapshot();
        f.debug_struct("LatencyHistogram")
            .field("count", &count)
            .field("sum", &sum)
            .finish()
    }
}

impl LatencyHistogram {
    /// Records one duration.
    pub fn observe(&self, elapsed: Duration) {
        let seconds = elapsed.as_secs_f64();
        // The first bucket whose upper bound is at least the value; `+Inf` past the last.
        let bucket = self.inner.bounds.partition_point(|&bound| bound < seconds);
        let shard = &self.inner.shards[shard_index()];
        shard.buckets[bucket].fetch_add(1, Ordering::Relaxed);
        let nanos = u64::try_from(elapsed.as_nanos()).unwrap_or(u64::MAX);
        shard.sum_nanos.fetch_add(nanos, Ordering::Relaxed);
        shard.count.fetch_add(1, Ordering::Relaxed);
    }

    /// Sum in seconds, count, and `(upper bound, observations)` per bucket, `+Inf` last as
    /// `f64::INFINITY` (how `prometheus_client` encodes it).
    fn snapshot(&self) -> (f64, u64, Vec<(f64, u64)>) {
        let shards = &self.inner.shards;
        let count = shards
            .iter()
            .map(|s| s.count.load(Ordering::Relaxed))
            .fold(0, u64::wrapping_add);
        let nanos: u64 = shards
            .iter()
            .map(|s| s.sum_nanos.load(Ordering::Relaxed))
            .fold(0, u64::saturating_add);
        let buckets = self
            .inner
            .bounds
            .iter()
            .copied()
            .chain(std::iter::once(f64::INFINITY))
            .enumerate()
            .map(|(i, bound)| {
                let n = shards.iter().map(|s| s.buckets[i].load(Ordering::Relaxed));
                (bound, n.fold(0, u64::wrapping_add))
            })
            .collect();
        (nanos as f64 / 1e9, count, buckets)
    }
}

impl TypedMetric for LatencyHistogram {
    const TYPE: MetricType = MetricType::Histogram;
}

impl EncodeMetric for LatencyHistogram {
    fn encode(&self, mut encoder: MetricEncoder) -> Result<(), std::fmt::Error> {
        let (sum, count, buckets) = self.snapshot();
        encoder.encode_histogram::<NoLabelSet>(sum, count, &buckets, None)
    }

    fn metric_type(&self) -> MetricType {
        Self::TYPE
    }
}

/// One thread's part of a [`ShardedCounter`].
#[repr(align(128))]
#[derive(Default)]
struct CounterShard(AtomicU64);

/// A monotonic counter.
#[derive(Clone, Default)]
pub struct ShardedCounter {
    shards: Arc<[CounterShard; SHARDS]>,
}

impl std::fmt::Debug for ShardedCounter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_tuple("ShardedCounter").field(&self.get()).finish()
    }
}

impl ShardedCounter {
    /// Adds `n`.
    pub fn inc_by(&self, n: u64) {
        self.shards[shard_index()].0.fetch_add(n, Ordering::Relaxed);
    }

    /// The total.
    pub fn get(&self) -> u64 {
        self.shards
            .iter()
            .map(|s| s.0.load(Ordering::Relaxed))
            .fold(0, u64::wrapping_add)
    }
}

impl TypedMetric for ShardedCounter {
    const TYPE: MetricType = MetricType::Counter;
}

impl EncodeMetric for ShardedCounter {
    fn encode(&self, mut encoder: MetricEncoder) -> Result<(), std::fmt::Error> {
        encoder.encode_counter::<NoLabelSet, _, u64>(&self.get(), None)
    }

    fn metric_type(&self) -> MetricType {
        Self::TYPE
    }
}

/// One thread's part of a [`ShardedSum`]: an f64's bits.
#[repr(align(128))]
#[derive(Default)]
struct SumShard(AtomicU64);

/// A monotonic sum of non-negative numbers, exported as a counter.
#[derive(Clone, Default)]
pub struct ShardedSum {
    shards: Arc<[SumShard; SHARDS]>,
}

impl std::fmt::Debug for ShardedSum {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_tuple("ShardedSum").field(&self.get()).finish()
    }
}

impl ShardedSum {
    /// Adds `x`. The shard is the calling thread's, so the exchange almost never retries.
    pub fn add(&self, x: f64) {
        let shard = &self.shards[shard_index()].0;
        let _ = shard.fetch_update(Ordering::Relaxed, Ordering::Relaxed, |bits| {
            Some((f64::from_bits(bits) + x).to_bits())
        });
    }

    /// The total.
    pub fn get(&self) -> f64 {
        self.shards
            .iter()
            .map(|s| f64::from_bits(s.0.load(Ordering::Relaxed)))
            .sum()
    }
}

impl TypedMetric for ShardedSum {
    const TYPE: MetricType = MetricType::Counter;
}

impl EncodeMetric for ShardedSum {
    fn encode(&self, mut encoder: MetricEncoder) -> Result<(), std::fmt::Error> {
        encoder.encode_counter::<NoLabelSet, _, u64>(&self.get(), None)
    }

    fn metric_type(&self) -> MetricType {
        Self::TYPE
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_duration_lands_in_the_first_bucket_whose_bound_holds_it() {
        let h = LatencyHistogram::default();
        h.observe(Duration::from_micros(50)); // exactly the first bound
        h.observe(Duration::from_micros(51)); // the second
        h.observe(Duration::from_secs(60)); // past the last bound: +Inf
        let (sum, count, buckets) = h.snapshot();
        assert_eq!(count, 3);
        assert!((sum - 60.000_101).abs() < 1e-9, "{sum}");
        assert_eq!(buckets.len(), LATENCY_BOUNDS + 1);
        assert_eq!(buckets[0].1, 1);
        assert_eq!(buckets[1].1, 1);
        assert_eq!(buckets[LATENCY_BOUNDS], (f64::INFINITY, 1));
        assert_eq!(buckets.iter().map(|b| b.1).sum::<u64>(), 3);
    }

    #[test]
    fn the_exposition_is_the_one_prometheus_client_writes_for_its_own_types() {
        let mut registry = prometheus_client::registry::Registry::default();
        let h = LatencyHistogram::default();
        let c = ShardedCounter::default();
        registry.register("latency", "help", h.clone());
        registry.register("hits", "help", c.clone());
        h.observe(Duration::from_micros(60));
        c.inc_by(7);
        let mut text = String::new();
        prometheus_client::encoding::text::encode(&mut text, &registry).expect("encodes");
        for line in [
            "# TYPE latency histogram",
            "latency_count 1",
            "latency_bucket{le=\"0.00005\"} 0",
            "latency_bucket{le=\"0.0000625\"} 1",
            "latency_bucket{le=\"+Inf\"} 1",
            "# TYPE hits counter",
            "hits_total 7",
        ] {
            assert!(
                text.lines().any(|l| l == line),
                "{line:?} missing in:\n{text}"
            );
        }
    }

    #[test]
    fn shards_written_from_many_threads_sum_to_every_observation() {
        let h = LatencyHistogram::default();
        let c = ShardedCounter::default();
        std::thread::scope(|scope| {
            for t in 0..(SHARDS + 3) {
                let (h, c) = (&h, &c);
                scope.spawn(move || {
                    for i in 0..1000 {
                        h.observe(Duration::from_micros(40 + (t * 1000 + i) as u64));
                        c.inc_by(2);
                    }
                });
            }
        });
        let (_, count, buckets) = h.snapshot();
        let n = (SHARDS + 3) as u64 * 1000;
        assert_eq!(count, n);
        assert_eq!(buckets.iter().map(|b| b.1).sum::<u64>(), n);
        assert_eq!(c.get(), 2 * n);
    }
}
