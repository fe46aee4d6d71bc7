//! Prometheus metrics: requests and latencies by method, route and status (shed requests
//! included; unknown routes and methods are not counted), decisions by policy source,
//! strategy, exploration and constraint with the sum of their propensities, retrains by
//! verdict, trainings running, write batch sizes, feedback stored, and the retrain queue
//! (read at scrape). [`activity`] keeps the last hour of decisions and feedback per minute for
//! the dashboard.

pub mod activity;
mod sharded;

use std::time::Duration;

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;

use sharded::{LatencyHistogram, ShardedCounter, ShardedSum};

use crate::domain::policy_source::PolicySource;
use crate::serving::decide::Decision;
use crate::serving::exploration::Strategy;

// Labels are `&'static str` so that counting a request allocates nothing.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct RequestLabels {
    method: &'static str,
    route: &'static str,
    status: u16,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct SourceLabels {
    source: &'static str,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct DecisionLabels {
    source: &'static str,
    strategy: &'static str,
    explored: &'static str,
    constrained: &'static str,
}

const SOURCES: [PolicySource; 3] = [
    PolicySource::Personal,
    PolicySource::Population,
    PolicySource::Default,
];
const STRATEGIES: [Strategy; 4] = [
    Strategy::Greedy,
    Strategy::Uniform,
    Strategy::Epsilon,
    Strategy::Thompson,
];

/// Decision counters by source, strategy, explored and constrained, resolved once.
type DecisionCounters = [[[[ShardedCounter; 2]; 2]; STRATEGIES.len()]; SOURCES.len()];

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct OutcomeLabels {
    outcome: String,
}

/// Every metric the service exports.
pub struct Metrics {
    registry: Registry,
    /// Latency by method, route and status; its `_count` counts the requests, so one lookup
    /// per request serves both.
    latency: Family<RequestLabels, LatencyHistogram>,
    /// A counter per label set, resolved once: a decision adds to its shard, no lookup.
    decisions: DecisionCounters,
    /// Sum of the decisions' propensities by policy source.
    propensity: [ShardedSum; SOURCES.len()],
    retrains: Family<OutcomeLabels, Counter>,
    /// Trainings running now.
    pub trainings_running: Gauge,
    /// Users waiting for a retrain, set at scrape time.
    pub retrain_queue: Gauge,
    /// 1 while this process's retraining worker runs (it holds the database's worker lock).
    pub worker_active: Gauge,
    write_batch: Histogram,
    /// Feedback events this process stored.
    feedback: Counter,
    /// Decisions and feedback per minute, for the dashboard.
    pub activity: activity::Activity,
}

/// One (method, route, status) latency series, as [`Metrics::request_series`] hands it out.
#[derive(Clone)]
pub struct RequestSeries(LatencyHistogram);

impl RequestSeries {
    /// Counts one request and its latency.
    pub fn observe(&self, elapsed: Duration) {
        self.0.observe(elapsed);
    }
}

impl Default for Metrics {
    fn default() -> Self {
        let mut registry = Registry::with_prefix("tactician");
        let latency = Family::<RequestLabels, LatencyHistogram>::default();
        let decisions = Family::<DecisionLabels, ShardedCounter>::default();
        let propensity = Family::<SourceLabels, ShardedSum>::default();
        let retrains = Family::<OutcomeLabels, Counter>::default();
        let trainings_running = Gauge::default();
        let retrain_queue = Gauge::default();
        let worker_active = Gauge::default();
        let write_batch = Histogram::new(exponential_buckets(1.0, 2.0, 11));
        registry.register(
            "http_request_duration_seconds",
            "HTTP request latency; _count is the number of requests answered",
            latency.clone(),
        );
        registry.register(
            "decisions",
            "Decisions served, by policy source, strategy, whether the strategy's draw chose the arm, and whether the safety envelope forced lane_keep",
            decisions.clone(),
        );
        registry.register(
            "decision_propensity",
            "Sum of the propensities of the decisions served, by policy source; over tactician_decisions_total of that source, their mean",
            propensity.clone(),
        );
        let flag = |b: bool| if b { "true" } else { "false" };
        let decisions = SOURCES.map(|source| {
            STRATEGIES.map(|strategy| {
                [false, true].map(|explored| {
                    [false, true].map(|constrained| {
                        decisions
                            .get_or_create(&DecisionLabels {
                                source: source.as_str(),
                                strategy: strategy.as_str(),
                                explored: flag(explored),
                                constrained: flag(constrained),
                            })
                            .clone()
                    })
                })
            })
        });
        let propensity = SOURCES.map(|source| {
            propensity
                .get_or_create(&SourceLabels {
                    source: source.as_str(),
                })
                .clone()
        });
        registry.register("retrains", "Retrain steps, by outcome", retrains.clone());
        registry.register(
            "trainings_running",
            "Trainings running now",
            trainings_running.clone(),
        );
        registry.register(
            "retrain_queue_depth",
            "Users waiting for a retrain",
            retrain_queue.clone(),
        );
        registry.register(
            "worker_active",
            "1 while this process's retraining worker runs; 0 with --role api, or while another process's worker holds the database",
            worker_active.clone(),
        );
        registry.register(
            "write_batch_size",
            "Write requests committed per transaction",
            write_batch.clone(),
        );
        let feedback = Counter::default();
        registry.register(
            "feedback_stored",
            "Feedback events this process stored (retries of stored events not counted)",
            feedback.clone(),
        );
        Self {
            registry,
            latency,
            decisions,
            propensity,
            retrains,
            trainings_running,
            retrain_queue,
            worker_active,
            write_batch,
            feedback,
            activity: activity::Activity::default(),
        }
    }
}

impl Metrics {
    /// Counts one answered request.
    pub fn record_request(
        &self,
        method: &'static str,
        route: &'static str,
        status: u16,
        elapsed: Duration,
    ) {
        self.request_series(method, route, status).observe(elapsed);
    }

    /// The latency series of requests with these labels, to record into without looking it
    /// up (the family's lookup takes a lock all request threads share).
    pub fn request_series(
        &self,
        method: &'static str,
        route: &'static str,
        status: u16,
    ) -> RequestSeries {
        RequestSeries(
            self.latency
                .get_or_create(&RequestLabels {
                    method,
                    route,
                    status,
                })
                .clone(),
        )
    }

    /// Counts one decision and adds its propensity.
    pub fn record_decision(&self, d: &Decision) {
        let source = d.policy.source as usize;
        // Decision-id codes are the order of STRATEGIES.
        let strategy = usize::from(d.strategy.code());
        self.decisions[source][strategy][usize::from(d.explored)][usize::from(d.constrained)]
            .inc_by(1);
        self.propensity[source].add(d.propensity);
    }

    /// This process's decisions so far, by policy source.
    pub fn decisions_by_source(&self) -> Vec<DecisionTally> {
        SOURCES
            .iter()
            .zip(&self.decisions)
            .zip(&self.propensity)
            .map(|((source, by_strategy), propensity)| {
                let mut tally = DecisionTally {
                    source: *source,
                    decisions: 0,
                    greedy: 0,
                    uniform: 0,
                    epsilon: 0,
                    thompson: 0,
                    explored: 0,
                    constrained: 0,
                    mean_propensity: None,
                };
                for (strategy, by_explored) in STRATEGIES.iter().zip(by_strategy) {
                    for (explored, by_constrained) in by_explored.iter().enumerate() {
                        for (constrained, counter) in by_constrained.iter().enumerate() {
                            let n = counter.get();
                            tally.decisions += n;
                            *match strategy {
                                Strategy::Greedy => &mut tally.greedy,
                                Strategy::Uniform => &mut tally.uniform,
                                Strategy::Epsilon => &mut tally.epsilon,
                                Strategy::Thompson => &mut tally.thompson,
                            } += n;
                            tally.explored += n * explored as u64;
                            tally.constrained += n * constrained as u64;
                        }
                    }
                }
                tally.mean_propensity =
                    (tally.decisions > 0).then(|| propensity.get() / tally.decisions as f64);
                tally
            })
            .collect()
    }

    /// Counts a worker step that did something.
    pub fn record_retrain(&self, outcome: RetrainOutcome) {
        self.retrains
            .get_or_create(&OutcomeLabels {
                outcome: outcome.as_str().to_string(),
            })
            .inc();
    }

    /// Counts a feedback event stored.
    pub fn record_feedback(&self) {
        self.feedback.inc();
    }

    /// Decisions served and feedback stored by this process so far.
    pub fn totals(&self) -> (u64, u64) {
        let decisions = self
            .decisions
            .iter()
            .flatten()
            .flatten()
            .flatten()
            .map(ShardedCounter::get)
            .sum();
        (decisions, self.feedback.get())
    }

    /// Samples the totals into [`Metrics::activity`] at `at_ms`.
    pub fn sample_activity(&self, at_ms: i64) {
        let (decisions, feedback) = self.totals();
        self.activity.sample(at_ms, decisions, feedback);
    }

    /// Records the size of a committed write batch.
    pub fn record_batch(&self, size: usize) {
        self.write_batch.observe(size as f64);
    }

    /// The text exposition format.
    pub fn encode(&self) -> String {
        let mut out = String::new();
        // Writing into a String cannot fail.
        let _ = prometheus_client::encoding::text::encode(&mut out, &self.registry);
        out
    }
}

/// This process's decisions from one policy source since it started.
#[derive(Debug, Clone, PartialEq, serde::Serialize, utoipa::ToSchema)]
pub struct DecisionTally {
    /// `personal`, `population` or `default`.
    pub source: PolicySource,
    /// Decisions served.
    pub decisions: u64,
    /// Of them, chosen greedily (`explore: false`, or exploration switched off).
    pub greedy: u64,
    /// Chosen by the coin.
    pub uniform: u64,
    /// Chosen by ε-greedy.
    pub epsilon: u64,
    /// Chosen by Thompson sampling.
    pub thompson: u64,
    /// Whose arm came from the strategy's draw.
    pub explored: u64,
    /// Forced to `lane_keep` by the safety envelope.
    pub constrained: u64,
    /// Mean propensity; null before any decision.
    pub mean_propensity: Option<f64>,
}

/// What a worker step did, in the retrain counter's words.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RetrainOutcome {
    /// The gate ran and the user is still collecting feedback.
    Collecting,
    /// The gate ran and refused the user's feedback or candidate.
    Gated,
    /// The gate ran and the candidate was published.
    Passed,
    /// The user was erased while the job ran.
    UserGone,
    /// Training failed; it will be retried.
    Failed,
    /// The population model was retrained.
    Population,
}

impl RetrainOutcome {
    /// The `outcome` label.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Collecting => "collecting",
            Self::Gated => "gated",
            Self::Passed => "passed",
            Self::UserGone => "user_gone",
            Self::Failed => "failed",
            Self::Population => "population",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_strategy_code_indexes_its_counters() {
        for (i, strategy) in STRATEGIES.iter().enumerate() {
            assert_eq!(usize::from(strategy.code()), i, "{strategy:?}");
        }
        for (i, source) in SOURCES.iter().enumerate() {
            assert_eq!(*source as usize, i, "{source:?}");
        }
    }
}
