//! The retraining worker: a loop around one testable step, [`Worker::retrain_next`].
//!
//! Who waits for a retrain, and when each falls due, is the worker's schedule (`schedule.rs`),
//! which each step first brings up to the end of the feedback log: a stored event is its
//! user's retrain mark, so feedback written by any process is seen.
//!
//! The loop registers for a wake-up before looking for work, so a notification sent while
//! it looks is not lost; it then sleeps until the next mark falls due or shutdown. Stored
//! feedback notifies it, but a mark that feedback creates falls due a debounce later at the
//! soonest, so a notification only shortens the sleep to half of that, and does not send the
//! loop back to the database at once: under a stream of feedback (2 000 events a second in
//! `perf.sh mixed`) a loop between jobs would otherwise read the log and claim for every
//! event, nearly all of them finding nothing due.
//!
//! The loops (one per training thread, and in a worker-only process one more: see
//! [`loop_count`]) train on `training_threads` dedicated, lower-priority threads (`pool.rs`),
//! so at most that many trainings run at once and request threads never do CPU-heavy work.

mod lease;
mod pool;
mod population;
mod retrain;
mod schedule;
mod settings;

pub use pool::{TRAINING_NICE, TrainingFailed, TrainingPool};
pub use settings::{RetrainTiming, WorkerSettings};

use std::sync::{Arc, Mutex};
use std::time::Duration;

use sha2::{Digest, Sha256};
use tokio::sync::Notify;
use tokio_util::sync::CancellationToken;

use crate::domain::ids::UserId;
use crate::learn::gate::Verdict;
use crate::metrics::Metrics;
use crate::metrics::RetrainOutcome;
use crate::store::database::WorkerLock;
use crate::store::{Store, StoreError};

/// What one step did.
#[derive(Debug, Clone, PartialEq)]
pub enum Step {
    /// A user's gate ran.
    Retrained {
        /// The user.
        user_id: UserId,
        /// The verdict.
        verdict: Verdict,
        /// The candidate's version, if one was trained.
        version: Option<i64>,
        /// Whether it is now served.
        published: bool,
    },
    /// The user was erased while the job ran; nothing was recorded.
    UserGone(UserId),
    /// Training failed or panicked; it will be retried.
    Failed {
        /// The user.
        user_id: UserId,
        /// What happened.
        error: String,
    },
    /// Another worker holds the user's lease, or already covered the events; nothing ran.
    Elsewhere(UserId),
    /// The population model was retrained.
    Population {
        /// Its version.
        version: i64,
        /// Its verdict.
        verdict: Verdict,
    },
    /// Nothing to do; the next mark is due at this time (ms), if any.
    Idle(Option<i64>),
}

impl Step {
    /// What the step counts as in the retrain metrics; `None` when it did nothing.
    fn outcome(&self) -> Option<RetrainOutcome> {
        Some(match self {
            Step::Retrained { verdict, .. } => match verdict {
                Verdict::Collecting => RetrainOutcome::Collecting,
                Verdict::Gated => RetrainOutcome::Gated,
                Verdict::Passed => RetrainOutcome::Passed,
            },
            Step::UserGone(_) => RetrainOutcome::UserGone,
            Step::Failed { .. } => RetrainOutcome::Failed,
            Step::Population { .. } => RetrainOutcome::Population,
            Step::Idle(_) | Step::Elsewhere(_) => return None,
        })
    }
}

/// The worker; shared by its loops.
pub struct Worker {
    store: Arc<dyn Store>,
    settings: WorkerSettings,
    metrics: Arc<Metrics>,
    /// Wakes the loops when feedback arrives.
    pub notify: Arc<Notify>,
    /// Who waits for a retrain; claimed under this lock so two loops never take one user.
    scheduling: tokio::sync::Mutex<retrain::Scheduling>,
    population: Mutex<population::PopulationState>,
    /// Where trainings run, below the request threads' priority.
    pool: TrainingPool,
    /// This worker's name on the leases it holds: one per process.
    owner: String,
}

/// A user's training seed: the base seed mixed with a stable hash of the user id.
pub fn user_seed(base: u64, user: &UserId) -> u64 {
    let digest = Sha256::digest(user.as_str().as_bytes());
    let mut head = [0u8; 8];
    head.copy_from_slice(&digest[..8]);
    base ^ u64::from_be_bytes(head)
}

/// When a loop that planned to wake at `deadline` wakes instead, told at `now` that feedback
/// was stored: half the soonest time a new mark can fall due, so the claim after the sleep
/// computes that mark's due time exactly and the loop sleeps until then.
fn after_feedback(
    now: tokio::time::Instant,
    deadline: tokio::time::Instant,
    timing: &RetrainTiming,
) -> tokio::time::Instant {
    deadline.min(now + timing.soonest_due() / 2)
}

/// A loop per training thread, and with `spare_loop` one more. A retrain is the training and,
/// around it, waits for the database (the log read, the user's data, the commit of its gate
/// record); with a loop per thread the thread idles through those. A spare loop's job waits
/// in the pool's queue while the others train, so no more trainings run at once than there
/// are threads, and one user is still in one job at a time (the schedule's claim). Only a
/// worker-only process has one: there retraining is the process's job (`perf.sh retrain`
/// gains from it); beside decision load the extra retrains would take the decisions' CPU.
fn loop_count(settings: &WorkerSettings) -> usize {
    settings.training_threads.max(1) + usize::from(settings.spare_loop)
}

impl Worker {
    /// A worker over `store`, with its training threads started (idle until a loop runs).
    pub fn new(
        store: Arc<dyn Store>,
        settings: WorkerSettings,
        metrics: Arc<Metrics>,
    ) -> std::io::Result<Self> {
        let pool = TrainingPool::new(
            settings.training_threads,
            settings.training_nice,
            metrics.trainings_running.clone(),
        )?;
        Ok(Self {
            store,
            settings,
            metrics,
            notify: Arc::new(Notify::new()),
            scheduling: tokio::sync::Mutex::new(retrain::Scheduling::default()),
            population: Mutex::new(population::PopulationState::default()),
            pool,
            owner: format!("worker-{}", uuid::Uuid::now_v7().simple()),
        })
    }

    /// Does one unit of work: the most overdue user, else the population model if due.
    pub async fn retrain_next(&self) -> Result<Step, StoreError> {
        let step = match self.retrain_user().await? {
            Step::Idle(next) => match self.retrain_population().await? {
                population::PopulationCheck::Ran(step) => step,
                population::PopulationCheck::NotDue(due) => {
                    Step::Idle(next.into_iter().chain(due).min())
                }
            },
            step => step,
        };
        if let Some(outcome) = step.outcome() {
            self.metrics.record_retrain(outcome);
        }
        Ok(step)
    }

    /// Runs one loop until `shutdown`; a running training finishes before it returns.
    pub async fn run(self: Arc<Self>, shutdown: CancellationToken) {
        let mut failures = 0u32;
        loop {
            let notified = self.notify.notified();
            tokio::pin!(notified);
            notified.as_mut().enable();
            let wait = match self.retrain_next().await {
                Ok(Step::Idle(next)) => {
                    failures = 0;
                    let now = crate::domain::timestamp::Timestamp::unix_ms_now();
                    let until = next.map_or(self.settings.poll_interval, |due| {
                        Duration::from_millis(u64::try_from(due - now).unwrap_or(0))
                    });
                    until.min(self.settings.poll_interval)
                }
                Ok(_) => {
                    failures = 0;
                    Duration::ZERO
                }
                Err(e) => {
                    failures = failures.saturating_add(1);
                    let backoff = Duration::from_millis(100u64 << failures.min(7));
                    tracing::warn!(error = %e, retry_in_ms = backoff.as_millis() as u64, "worker step failed");
                    backoff
                }
            };
            if shutdown.is_cancelled() {
                return;
            }
            if wait.is_zero() {
                continue;
            }
            let deadline = tokio::time::Instant::now() + wait;
            tokio::select! {
                () = shutdown.cancelled() => return,
                () = &mut notified => {
                    let wake = after_feedback(tokio::time::Instant::now(), deadline, &self.settings.timing);
                    tokio::select! {
                        () = shutdown.cancelled() => return,
                        () = tokio::time::sleep_until(wake) => {}
                    }
                }
                () = tokio::time::sleep_until(deadline) => {}
            }
        }
    }

    /// Starts the worker: once this process holds the database's worker lock (one worker per
    /// database, `store::sqlite::worker_lock`), [`loop_count`] loops, which keep the lock
    /// until the last of them has stopped.
    pub fn spawn(
        self: &Arc<Self>,
        tracker: &tokio_util::task::TaskTracker,
        shutdown: &CancellationToken,
    ) {
        tracker.spawn(Arc::clone(self).run_locked(shutdown.clone()));
    }

    async fn run_locked(self: Arc<Self>, shutdown: CancellationToken) {
        let Some(_lock) = self.wait_for_lock(&shutdown).await else {
            return;
        };
        self.metrics.worker_active.set(1);
        let mut loops = tokio::task::JoinSet::new();
        for _ in 0..loop_count(&self.settings) {
            loops.spawn(Arc::clone(&self).run(shutdown.clone()));
        }
        // A loop ends on shutdown only, unless it panicked: a bug, but while this process holds
        // the lock no other can retrain, so a loop that died is replaced (after a pause, in case
        // it dies again at once).
        while let Some(ended) = loops.join_next().await {
            if shutdown.is_cancelled() {
                continue;
            }
            if let Err(e) = ended {
                tracing::error!(error = %e, "a worker loop died; starting another");
            }
            let (worker, shutdown, pause) = (
                Arc::clone(&self),
                shutdown.clone(),
                self.settings.poll_interval,
            );
            loops.spawn(async move {
                tokio::select! {
                    () = shutdown.cancelled() => {}
                    () = tokio::time::sleep(pause) => worker.run(shutdown).await,
                }
            });
        }
        self.metrics.worker_active.set(0);
    }

    /// Takes the worker lock, trying again every poll interval while another process's worker
    /// holds it (it is free the moment that process ends); `None` on shutdown.
    async fn wait_for_lock(&self, shutdown: &CancellationToken) -> Option<WorkerLock> {
        // What the last attempt found and logged (`None` inside: held elsewhere; `Some`: an
        // error), so a long wait logs its reason once, not every poll.
        let mut told: Option<Option<String>> = None;
        loop {
            let error = match self.store.lock_worker().await {
                Ok(Some(lock)) => {
                    if told.is_some() {
                        tracing::info!("took the database's worker lock: this process retrains");
                    }
                    return Some(lock);
                }
                Ok(None) => None,
                Err(e) => Some(e.to_string()),
            };
            if told.as_ref() != Some(&error) {
                match &error {
                    None => tracing::warn!(
                        "another process's worker retrains on this database; this one waits until it stops"
                    ),
                    Some(e) => {
                        tracing::warn!(error = %e, "cannot take the database's worker lock; trying again")
                    }
                }
                told = Some(error);
            }
            tokio::select! {
                () = shutdown.cancelled() => return None,
                () = tokio::time::sleep(self.settings.poll_interval) => {}
            }
        }
    }
}

#[cfg(test)]
mod tests;
