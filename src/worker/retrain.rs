//! One user's retrain: claim from the schedule, load, gate and train off the async threads,
//! record, settle.

use std::time::{Duration, Instant};

use super::lease::renewed;
use super::schedule::{Claim, Schedule, Settled};
use super::{Step, TrainingFailed, Worker, user_seed};
use crate::domain::timestamp::Timestamp;
use crate::learn::answer_bias::AnswerCheck;
use crate::learn::gate::{check_promotion, evaluate};
use crate::learn::off_policy::of_model;
use crate::learn::selection::{Prior, select};
use crate::learn::span::{Published, choose_span, recent_start};
use crate::store::StoreError;
use crate::store::feedback::RetrainJob;
use crate::store::leases::{Lease, RetrainClaim, lease_ms};
use crate::store::models::{GateRecord, GateRecorded};

/// Longest back-off between retries of a failing user, ms.
const MAX_BACKOFF_MS: i64 = 300_000;

/// Most of the log one read covers, in seqs: a rebuild after a restart reads a long log in
/// reads this size rather than all at once.
const LOG_READ_SEQS: i64 = 20_000;

/// How often a moved watermark is stored: each store is a commit, and after a restart the
/// schedule rebuilds from the stored one, so a stale one only costs a longer read.
const WATERMARK_EVERY: Duration = Duration::from_secs(1);

/// The schedule and what the worker has stored of its watermark.
#[derive(Debug, Default)]
pub(super) struct Scheduling {
    /// `None` until the first claim reads the stored watermark.
    schedule: Option<Schedule>,
    stored_watermark: i64,
    stored_at: Option<Instant>,
}

impl Worker {
    /// Claims the most overdue user (if any is due) and runs its gate.
    pub(super) async fn retrain_user(&self) -> Result<Step, StoreError> {
        let job = match self.claim().await? {
            Claim::Idle(next) => return Ok(Step::Idle(next)),
            Claim::Job(job) => job,
        };
        let lease = self.settings.lease;
        let claimed = self.store.claim_retrain(&job, &self.owner, lease).await;
        let (result, elsewhere_until) = match claimed {
            Ok(RetrainClaim::Claimed(held)) => {
                let renew = || self.store.renew_retrain(&job, &held, lease);
                let result = renewed(lease, "retrain", renew, self.run_job(&job, &held)).await;
                if let Err(e) = self.store.release_retrain(&job, &held).await {
                    tracing::warn!(user_id = %job.user_id, error = %e.chain(), "cannot release a retrain lease; it runs out");
                }
                // A record refused for a lost lease: the user is another worker's now.
                let lost = Timestamp::unix_ms_now() + lease_ms(lease);
                let until = matches!(result, Ok(Step::Elsewhere(_))).then_some(lost);
                (result, until)
            }
            Ok(RetrainClaim::Held { until_ms }) => {
                (Ok(Step::Elsewhere(job.user_id.clone())), Some(until_ms))
            }
            Ok(RetrainClaim::Trained) => (Ok(Step::Elsewhere(job.user_id.clone())), None),
            Ok(RetrainClaim::Gone) => (Ok(Step::UserGone(job.user_id.clone())), None),
            Err(e) => (Err(e), None),
        };
        let outcome = match (&result, elsewhere_until) {
            (_, Some(retry_at_ms)) => Settled::Elsewhere { retry_at_ms },
            // Another worker's gate run covered the events.
            (Ok(Step::Retrained { .. } | Step::Elsewhere(_)), None) => Settled::Trained,
            (Ok(Step::UserGone(_)), None) => Settled::Gone,
            // A failed training, or a store error before its verdict was recorded.
            _ => Settled::Failed {
                retry_at_ms: Timestamp::unix_ms_now() + backoff_ms(job.attempts),
            },
        };
        if let Some(schedule) = &mut self.scheduling.lock().await.schedule {
            schedule.settle(&job, outcome);
        }
        result
    }

    /// Brings the schedule up to the end of the feedback log, stores a moved watermark now and
    /// then, and claims the most overdue user.
    async fn claim(&self) -> Result<Claim, StoreError> {
        let mut state = self.scheduling.lock().await;
        let Scheduling {
            schedule,
            stored_watermark,
            stored_at,
        } = &mut *state;
        let schedule = match schedule {
            Some(s) => s,
            None => {
                let watermark = self.store.retrain_watermark().await?;
                *stored_watermark = watermark;
                schedule.insert(Schedule::new(self.settings.timing, watermark))
            }
        };
        loop {
            let read = self
                .store
                .untrained_feedback(schedule.read_through(), LOG_READ_SEQS)
                .await?;
            schedule.add(&read);
            if !read.more {
                break;
            }
        }
        // The watermark is a walk of every waiting user, so it is looked at once a second,
        // not at every claim.
        if stored_at.is_none_or(|at| at.elapsed() >= WATERMARK_EVERY) {
            *stored_at = Some(Instant::now());
            let watermark = schedule.watermark();
            if watermark > *stored_watermark {
                // Not worth failing a claim for: the next look tries again.
                match self.store.advance_retrain_watermark(watermark).await {
                    Ok(()) => *stored_watermark = watermark,
                    Err(e) => tracing::warn!(error = %e, "cannot store the retrain watermark"),
                }
            }
        }
        Ok(schedule.claim(Timestamp::unix_ms_now()))
    }

    async fn run_job(&self, job: &RetrainJob, lease: &Lease) -> Result<Step, StoreError> {
        let Some(data) = self.store.training_data(job).await? else {
            return Ok(Step::UserGone(job.user_id.clone()));
        };
        let prior = if self.settings.selection.population_prior {
            self.store.published_population().await?.map(|p| Prior {
                model: p.policy,
                version: p.version,
            })
        } else {
            None
        };
        let settings = self.settings.clone();
        let seed = user_seed(settings.seed, &job.user_id);
        let started = std::time::Instant::now();
        let outcome = self
            .pool
            .run(move || {
                let published = data
                    .published
                    .as_ref()
                    .map(|p| Published::of(&p.model, &p.report));
                let choice = choose_span(
                    &data.events,
                    settings.history_window,
                    settings.gate.min_consistency,
                    settings.gate.min_pairs,
                    published,
                    recent_start(data.latest_span.as_ref()),
                );
                let span = &data.events[choice.start..];
                let answers = AnswerCheck::of(span.iter().map(|(_, f)| f));
                let mut outcome = evaluate(
                    span.len() as u64,
                    choice.span,
                    answers,
                    &settings.gate,
                    || select(span, &settings.selection, seed, prior.as_ref()),
                );
                let record = choice.record(&data.events, &data.occurred_at);
                if let Some(c) = &mut outcome.candidate {
                    c.report.span = Some(record.clone());
                    // The model this candidate would replace, on the span's logged decisions
                    // that model was not trained on: on the others its estimate is in-sample
                    // and would favour it over a cross-fitted candidate.
                    if let (Some(report), Some(active)) =
                        (&mut c.report.off_policy, &data.published)
                    {
                        let unseen = active
                            .report
                            .span
                            .as_ref()
                            .and_then(|s| s.end_in(&data.events))
                            .map_or(data.events.len(), |end| end.max(choice.start));
                        report.active =
                            of_model(&active.model, data.events[unseen..].iter().map(|(_, f)| f));
                    }
                }
                check_promotion(&mut outcome, &settings.gate, data.published.is_some());
                (span.len(), choice.span, record, outcome)
            })
            .await;
        let (events, counts, span, outcome) = match outcome {
            Ok(done) => done,
            Err(failed) => {
                let error = match failed {
                    TrainingFailed::Panicked => "training panicked",
                    TrainingFailed::Cancelled => "training was cancelled",
                };
                tracing::error!(user_id = %job.user_id, error, "retrain failed");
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
            step: outcome.step,
            reasons: outcome.reasons,
            candidate: outcome.candidate.map(|c| (c.model, c.report)),
            span: Some(span),
            evaluated_at: Timestamp::now(),
            lease: Some(lease.clone()),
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
            GateRecorded::LeaseLost => {
                tracing::warn!(user_id = %job.user_id, "lease lost while training; another worker retrains the user");
                Step::Elsewhere(job.user_id.clone())
            }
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

/// A failing user's back-off after `attempts` earlier failures: 1 s, doubling, at most 5 min.
fn backoff_ms(attempts: i64) -> i64 {
    (1000i64 << attempts.clamp(0, 20)).min(MAX_BACKOFF_MS)
}
