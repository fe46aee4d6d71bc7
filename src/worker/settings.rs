//! The worker's settings, checked once at start (`crate::config` builds them from the flags).

use std::time::Duration;

use crate::learn::gate::GateSettings;
use crate::learn::selection::SelectionSettings;

/// The worker's settings.
#[derive(Debug, Clone)]
pub struct WorkerSettings {
    /// The debounce.
    pub timing: RetrainTiming,
    /// Gate thresholds.
    pub gate: GateSettings,
    /// Model selection: the candidate learners, how they are scored, the trainer's settings.
    pub selection: SelectionSettings,
    /// Recent events trained on when a user's tastes changed; 0: always the whole history.
    pub history_window: usize,
    /// Base seed of every training.
    pub seed: u64,
    /// Concurrent trainings.
    pub training_threads: usize,
    /// How much lower than the request threads the training threads run: [`TRAINING_NICE`]
    /// when one process serves requests too, 0 in a worker-only process.
    pub training_nice: i32,
    /// Run a loop beyond the training threads ([`loop_count`]): in a worker-only process.
    pub spare_loop: bool,
    /// Shortest time between population retrains, ms.
    pub population_interval_ms: i64,
    /// Most events in the population model's sample.
    pub population_max_events: usize,
    /// Longest sleep when nothing is due, so feedback stored by another process is seen.
    pub poll_interval: Duration,
    /// How long a claimed retrain is this worker's unless renewed (`store::leases`); it is
    /// renewed every third of it while the training runs.
    pub lease: Duration,
}

/// The retrain debounce: a user is retrained once their feedback has been quiet for
/// `debounce_ms`, and at the latest `max_delay_ms` after their first untrained event.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RetrainTiming {
    /// Quiet time after the last event, ms.
    pub debounce_ms: i64,
    /// Longest wait after the first unprocessed event, ms.
    pub max_delay_ms: i64,
}

impl RetrainTiming {
    /// The soonest a mark written now can fall due: its first and last events are now.
    pub fn soonest_due(&self) -> Duration {
        let ms = self.debounce_ms.min(self.max_delay_ms).max(0);
        Duration::from_millis(u64::try_from(ms).unwrap_or(0))
    }
}
