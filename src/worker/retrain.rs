//! One user's retrain: claim, load, gate and train off the async threads, record.

use super::{Step, TrainingFailed, Worker, user_seed};
use crate::domain::timestamp::Timestamp;
use crate::learn::Feedback;
use crate::learn::consistency::consistency;
use crate::learn::gate::evaluate;
use crate::learn::split::split_feedback;
use crate::learn::trainer::train;
use crate::store::StoreError;
use crate::store::types::{Claim, GateRecord, GateRecorded, RetrainJob};

/// Longest back-off between retries of a failing user, ms.
const MAX_BACKOFF_MS: i64 = 300_000;

impl Worker {
    /// Claims the most overdue user (if any is due) and runs its gate.
    pub(super) async fn retrain_user(&self) -> Result<Step, StoreError> {
        let job = {
            let mut busy = self.busy.lock().await;
            let now = Timestamp::unix_ms_now();
            match self
                .store
                .claim_due(now, &self.settings.timing, &busy)
                .await?
            {
                Claim::Idle(next) => return Ok(Step::Idle(next)),
                Claim::Job(job) => {
                    busy.push(job.user_id.clone());
                    job
                }
            }
        };
        let result = self.run_job(&job).await;
        self.busy.lock().await.retain(|u| u != &job.user_id);
        result
    }

    async fn run_job(&self, job: &RetrainJob) -> Result<Step, StoreError> {
        let Some(data) = self.store.training_data(job).await? else {
            return Ok(Step::UserGone(job.user_id.clone()));
        };
        let settings = self.settings.clone();
        let seed = user_seed(settings.seed, &job.user_id);
        let started = std::time::Instant::now();
        self.metrics.trainings_running.inc();
        let outcome = self
            .pool
            .run(move || {
                let feedback: Vec<Feedback> = data.iter().map(|(_, f)| *f).collect();
                let counts = consistency(&feedback);
                let outcome = evaluate(feedback.len() as u64, counts, &settings.gate, || {
                    let (training, validation) =
                        split_feedback(&data, settings.validation_fraction);
                    train(&training, &validation, &settings.hyperparams, seed)
                });
                (feedback.len(), counts, outcome)
            })
            .await;
        self.metrics.trainings_running.dec();
        let (events, counts, outcome) = match outcome {
            Ok(done) => done,
            Err(failed) => {
                let error = match failed {
                    TrainingFailed::Panicked => "training panicked",
                    TrainingFailed::Cancelled => "training was cancelled",
                };
                tracing::error!(user_id = %job.user_id, error, "retrain failed");
                let backoff = (1000i64 << job.attempts.clamp(0, 20)).min(MAX_BACKOFF_MS);
                self.store
                    .record_failure(job, error, Timestamp::unix_ms_now() + backoff)
                    .await?;
                return Ok(Step::Failed {
                    user_id: job.user_id.clone(),
                    error: error.to_string(),
                });
            }
        };
        let verdict = outcome.verdict;
        // Passing steps 1–2 is what lets a user's feedback join the population pool.
        let contributes = outcome.consistent;
        let record = GateRecord {
            job: job.clone(),
            feedback_events: events as i64,
            consistency_ratio: counts.ratio(),
            contributes,
            verdict,
            reasons: outcome.reasons,
            candidate: outcome.candidate.map(|c| (c.policy, c.report)),
            evaluated_at: Timestamp::now(),
        };
        let steps = record.candidate.as_ref().map_or(0, |(_, r)| r.steps);
        let recorded = self.store.record_gate(record).await?;
        tracing::info!(
            user_id = %job.user_id,
            verdict = ?verdict,
            train.steps = steps,
            train.duration_ms = started.elapsed().as_millis() as u64,
            "retrained"
        );
        Ok(match recorded {
            GateRecorded::Gone => Step::UserGone(job.user_id.clone()),
            GateRecorded::Recorded { version, published } => {
                if contributes {
                    self.population_dirty();
                }
                Step::Retrained {
                    user_id: job.user_id.clone(),
                    verdict,
                    version,
                    published,
                }
            }
        })
    }
}
