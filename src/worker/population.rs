//! The population model (SPEC §3): trained on the pooled feedback of the users who pass gate
//! steps 1–2, when at least two do, on a seeded sample, judged by gate step 3, and retrained
//! when its contributors or their data change, at most once per interval.

use rand::SeedableRng;
use rand::seq::index::sample;
use rand_chacha::ChaCha8Rng;
use sha2::{Digest, Sha256};

use super::{Step, Worker};
use crate::domain::timestamp::Timestamp;
use crate::learn::Feedback;
use crate::learn::gate::judge_candidate;
use crate::learn::split::split_feedback;
use crate::learn::trainer::train;
use crate::store::StoreError;
use crate::store::types::{PopulationInput, PopulationRecord};

/// Fewest contributors for a population model.
const MIN_CONTRIBUTORS: usize = 2;

/// What the worker remembers between population checks.
#[derive(Debug)]
pub(super) struct PopulationState {
    /// Contributors may have changed since the last check.
    dirty: bool,
    /// When the last population training started, ms.
    last_run_ms: Option<i64>,
    /// Fingerprint of the inputs of the latest candidate.
    fingerprint: Option<Vec<u8>>,
}

impl Default for PopulationState {
    fn default() -> Self {
        Self {
            dirty: true,
            last_run_ms: None,
            fingerprint: None,
        }
    }
}

/// What a population check found.
pub(super) enum PopulationCheck {
    /// It trained a candidate.
    Ran(Step),
    /// Nothing to do before this time (ms), if ever.
    NotDue(Option<i64>),
}

fn fingerprint(inputs: &[PopulationInput]) -> Vec<u8> {
    let mut h = Sha256::new();
    for i in inputs {
        h.update(i.user_id.as_str().as_bytes());
        h.update([0]);
        h.update(i.covered_seq.to_be_bytes());
    }
    h.finalize().to_vec()
}

/// At most `max` events, chosen by a seeded sample and kept in stored order.
fn sample_events(
    mut pooled: Vec<(String, Feedback)>,
    max: usize,
    seed: u64,
) -> Vec<(String, Feedback)> {
    if pooled.len() <= max {
        return pooled;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut keep = sample(&mut rng, pooled.len(), max).into_vec();
    keep.sort_unstable();
    let mut out = Vec::with_capacity(max);
    for (i, event) in pooled.drain(..).enumerate() {
        if keep.binary_search(&i).is_ok() {
            out.push(event);
        }
    }
    out
}

impl Worker {
    /// Notes that a user's contribution may have changed.
    pub(super) fn population_dirty(&self) {
        self.population
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .dirty = true;
    }

    /// Retrains the population model if its inputs changed and the interval has passed.
    pub(super) async fn retrain_population(&self) -> Result<PopulationCheck, StoreError> {
        let now = Timestamp::unix_ms_now();
        {
            let state = self.population.lock().unwrap_or_else(|p| p.into_inner());
            if !state.dirty {
                return Ok(PopulationCheck::NotDue(None));
            }
            if let Some(last) = state.last_run_ms {
                let due = last.saturating_add(self.settings.population_interval_ms);
                if due > now {
                    return Ok(PopulationCheck::NotDue(Some(due)));
                }
            }
        }
        let inputs = self.store.population_inputs().await?;
        let print = fingerprint(&inputs);
        let known = {
            let state = self.population.lock().unwrap_or_else(|p| p.into_inner());
            state.fingerprint.clone()
        };
        let known = match known {
            Some(k) => Some(k),
            None => self
                .store
                .population_model()
                .await?
                .latest
                .map(|v| v.fingerprint),
        };
        if inputs.len() < MIN_CONTRIBUTORS || known.as_deref() == Some(&print[..]) {
            let mut state = self.population.lock().unwrap_or_else(|p| p.into_inner());
            state.dirty = false;
            state.fingerprint = known;
            return Ok(PopulationCheck::NotDue(None));
        }
        let pooled = self.store.pooled_feedback(&inputs).await?;
        let settings = self.settings.clone();
        self.metrics.trainings_running.inc();
        let trained = self
            .pool
            .run(move || {
                let events = sample_events(pooled, settings.population_max_events, settings.seed);
                let (training, validation) = split_feedback(&events, settings.validation_fraction);
                let result = train(&training, &validation, &settings.hyperparams, settings.seed);
                (events.len(), judge_candidate(result, &settings.gate))
            })
            .await;
        self.metrics.trainings_running.dec();
        {
            let mut state = self.population.lock().unwrap_or_else(|p| p.into_inner());
            state.last_run_ms = Some(now);
        }
        let (events, (verdict, reason, candidate)) = match trained {
            Ok(done) => done,
            Err(e) => {
                tracing::error!(error = %e, "population training failed");
                return Ok(PopulationCheck::NotDue(Some(
                    now.saturating_add(self.settings.population_interval_ms),
                )));
            }
        };
        let Some(candidate) = candidate else {
            tracing::warn!(reason, "population model not trained");
            let mut state = self.population.lock().unwrap_or_else(|p| p.into_inner());
            state.fingerprint = Some(print);
            state.dirty = false;
            return Ok(PopulationCheck::NotDue(None));
        };
        let record = PopulationRecord {
            contributors: inputs.iter().map(|i| i.user_id.clone()).collect(),
            fingerprint: print.clone(),
            feedback_events: events as i64,
            verdict,
            reasons: vec![
                format!(
                    "{} contributors passing gate steps 1-2, {events} sampled events",
                    inputs.len()
                ),
                reason,
            ],
            policy: candidate.policy,
            report: candidate.report,
            trained_at: Timestamp::now(),
        };
        let version = self.store.record_population(record).await?;
        {
            let mut state = self.population.lock().unwrap_or_else(|p| p.into_inner());
            state.fingerprint = Some(print);
            state.dirty = false;
        }
        tracing::info!(version, verdict = ?verdict, events, "population model retrained");
        Ok(PopulationCheck::Ran(Step::Population { version, verdict }))
    }
}
