//! The population model (`docs/gate.md`, "The population model"): trained on the pooled
//! feedback of the users who pass gate steps 1–2, when at least two do, on a seeded sample
//! that the store draws while it reads, judged by gate step 3, and retrained when its
//! contributors or their data change, at most once per interval.

use sha2::{Digest, Sha256};

use super::lease::renewed;
use super::{Step, Worker};
use crate::domain::timestamp::Timestamp;
use crate::learn::gate::judge_candidate;
use crate::learn::selection::select;
use crate::store::StoreError;
use crate::store::leases::{Lease, lease_ms};
use crate::store::population::{PopulationInput, PopulationRecord};

/// Fewest contributors for a population model.
const MIN_CONTRIBUTORS: usize = 2;

/// What the worker remembers between population checks.
#[derive(Debug)]
pub(super) struct PopulationState {
    /// Contributors may have changed since the last check began.
    dirty: bool,
    /// A check is running in one of the worker's loops; the others leave it be.
    running: bool,
    /// When the last population training started, ms.
    last_run_ms: Option<i64>,
    /// Fingerprint of the inputs of the latest candidate.
    fingerprint: Option<Vec<u8>>,
}

impl Default for PopulationState {
    fn default() -> Self {
        Self {
            dirty: true,
            running: false,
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

/// Marks a population check as running, and ends it when dropped. The check takes the dirty
/// flag when it begins, so a contribution that changes while it runs marks the model dirty
/// again; a check that stops before its inputs were dealt with (a store error, a failed
/// training) gives the flag back.
struct Check<'a> {
    state: &'a std::sync::Mutex<PopulationState>,
    dealt_with: bool,
}

impl<'a> Check<'a> {
    /// Begins a check at `now` if the model is dirty, no other check runs and `interval` has
    /// passed since the last training; otherwise what to tell the loop.
    fn begin(
        state: &'a std::sync::Mutex<PopulationState>,
        now: i64,
        interval: i64,
    ) -> Result<Self, PopulationCheck> {
        let mut s = state.lock().unwrap_or_else(|p| p.into_inner());
        if !s.dirty || s.running {
            return Err(PopulationCheck::NotDue(None));
        }
        if let Some(due) = s.last_run_ms.map(|last| last.saturating_add(interval))
            && due > now
        {
            return Err(PopulationCheck::NotDue(Some(due)));
        }
        s.dirty = false;
        s.running = true;
        Ok(Self {
            state,
            dealt_with: false,
        })
    }

    fn state(&self) -> std::sync::MutexGuard<'_, PopulationState> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }
}

impl Drop for Check<'_> {
    fn drop(&mut self) {
        let mut state = self.state();
        state.running = false;
        if !self.dealt_with {
            state.dirty = true;
        }
    }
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
        let mut check =
            match Check::begin(&self.population, now, self.settings.population_interval_ms) {
                Ok(check) => check,
                Err(not_due) => return Ok(not_due),
            };
        let inputs = self.store.population_inputs().await?;
        let print = fingerprint(&inputs);
        let known = check.state().fingerprint.clone();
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
            check.state().fingerprint = known;
            check.dealt_with = true;
            return Ok(PopulationCheck::NotDue(None));
        }
        // One worker at a time trains it; the others find its candidate's fingerprint later.
        let lease = self.settings.lease;
        let Some(held) = self.store.claim_population(&self.owner, lease).await? else {
            return Ok(PopulationCheck::NotDue(Some(
                now.saturating_add(lease_ms(lease)),
            )));
        };
        let renew = || self.store.renew_population(&held, lease);
        let trained = renewed(
            lease,
            "population",
            renew,
            self.train_population(&inputs, print, &mut check, now, &held),
        )
        .await;
        if let Err(e) = self.store.release_population(&held).await {
            tracing::warn!(error = %e.chain(), "cannot release the population lease; it runs out");
        }
        trained
    }

    /// Samples, trains and records the population model under `held`.
    async fn train_population(
        &self,
        inputs: &[PopulationInput],
        print: Vec<u8>,
        check: &mut Check<'_>,
        now: i64,
        held: &Lease,
    ) -> Result<PopulationCheck, StoreError> {
        let events = self
            .store
            .sampled_feedback(
                inputs,
                self.settings.population_max_events,
                self.settings.seed,
            )
            .await?;
        let settings = self.settings.clone();
        let trained = self
            .pool
            .run(move || {
                let result = select(&events, &settings.selection, settings.seed, None);
                (events.len(), judge_candidate(result, &settings.gate))
            })
            .await;
        check.state().last_run_ms = Some(now);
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
            check.state().fingerprint = Some(print);
            check.dealt_with = true;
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
            policy: candidate.model,
            report: candidate.report,
            trained_at: Timestamp::now(),
            lease: Some(held.clone()),
        };
        let Some(version) = self.store.record_population(record).await? else {
            tracing::warn!("population lease lost while training; its candidate is dropped");
            return Ok(PopulationCheck::NotDue(None));
        };
        check.state().fingerprint = Some(print);
        check.dealt_with = true;
        tracing::info!(version, verdict = ?verdict, events, "population model retrained");
        Ok(PopulationCheck::Ran(Step::Population { version, verdict }))
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Mutex;

    use super::*;

    fn not_due(begun: Result<Check<'_>, PopulationCheck>) -> Option<Option<i64>> {
        match begun {
            Err(PopulationCheck::NotDue(due)) => Some(due),
            _ => None,
        }
    }

    #[test]
    fn one_check_at_a_time_and_a_change_while_it_runs_is_kept() {
        let state = Mutex::new(PopulationState::default());
        let mut first = Check::begin(&state, 1_000, 500).ok().unwrap();
        // Another loop finds it running.
        assert_eq!(not_due(Check::begin(&state, 1_000, 500)), Some(None));
        first.state().last_run_ms = Some(1_000);
        // A user's contribution changes while the first check trains.
        state.lock().unwrap().dirty = true;
        first.dealt_with = true;
        drop(first);
        // Dirty again, so the next check runs once the interval has passed.
        assert_eq!(not_due(Check::begin(&state, 1_200, 500)), Some(Some(1_500)));
        let mut next = Check::begin(&state, 1_500, 500).ok().unwrap();
        next.state().last_run_ms = Some(1_500);
        next.dealt_with = true;
        drop(next);
        // Nothing changed during that one: nothing to do.
        assert_eq!(not_due(Check::begin(&state, 9_000, 500)), Some(None));
    }

    #[test]
    fn a_check_that_stops_early_leaves_the_model_dirty() {
        let state = Mutex::new(PopulationState::default());
        // A store error or a failed training: the check is dropped before it dealt with
        // its inputs.
        drop(Check::begin(&state, 0, 500).ok().unwrap());
        assert!(Check::begin(&state, 0, 500).is_ok());
    }
}
