//! What each event of an appended run of feedback became, for both stores: a run is
//! inserted with `ON CONFLICT DO NOTHING`, the store reports which (user, event id) rows went
//! in with their fingerprints, and looks up what the others collided with; the outcome is
//! the same as appending the events one after another.

use std::collections::HashMap;

use super::Appended;
use super::StoreError;
use super::feedback::{NewFeedback, StoredFeedback};

/// A feedback row's key: (user id, event id), or (user id, decision id).
pub type Key = (String, String);

/// The event as stored, from what was sent.
pub fn stored(f: &NewFeedback) -> StoredFeedback {
    StoredFeedback {
        event_id: f.event_id.to_string(),
        user_id: f.user_id.to_string(),
        decision_id: f.decision_id.clone(),
        context: f.context,
        action: f.action,
        reward: f.reward,
        propensity: f.propensity,
        policy_source: f.policy_source,
        model_version: f.model_version,
        occurred_at: f.occurred_at,
        received_at: f.received_at,
    }
}

/// The run's events that went in, given the rows the run `inserted` with their
/// fingerprints: the row that went in for a key is the first of the run's events with that
/// key and those fields; a later identical event is a duplicate of it. `None` for the
/// events still to tell apart.
pub fn created(
    run: &[&NewFeedback],
    mut inserted: HashMap<Key, Vec<u8>>,
) -> Vec<Option<Appended<StoredFeedback>>> {
    run.iter()
        .map(|f| {
            let key = (f.user_id.to_string(), f.event_id.to_string());
            match inserted.get(&key) {
                Some(fingerprint) if fingerprint[..] == f.fingerprint[..] => {
                    inserted.remove(&key);
                    Some(Appended::Created(stored(f)))
                }
                _ => None,
            }
        })
        .collect()
}

/// The events of `run` that [`created`] left undecided.
pub fn undecided<'a>(
    run: &[&'a NewFeedback],
    outcomes: &[Option<Appended<StoredFeedback>>],
) -> Vec<&'a NewFeedback> {
    run.iter()
        .zip(outcomes)
        .filter(|(_, o)| o.is_none())
        .map(|(f, _)| *f)
        .collect()
}

/// What the undecided events collided with in the database.
#[derive(Default)]
pub struct Known {
    /// Stored events by (user, event id), with their fingerprints.
    pub events: HashMap<Key, (Vec<u8>, StoredFeedback)>,
    /// Redeemed decisions by (user, decision id), with the redeeming event id.
    pub redeemed: HashMap<Key, String>,
}

impl Known {
    /// Why `f` did not go in: its event id is stored (the same fields make it a duplicate,
    /// others a conflict), or its decision was redeemed by another event.
    fn refusal(&self, f: &NewFeedback) -> Result<Appended<StoredFeedback>, StoreError> {
        let key = (f.user_id.to_string(), f.event_id.to_string());
        if let Some((fingerprint, event)) = self.events.get(&key) {
            return Ok(if f.is_retry_of(fingerprint) {
                Appended::Duplicate(event.clone())
            } else {
                Appended::Conflict(format!(
                    "event_id {} was already stored with other fields",
                    f.event_id
                ))
            });
        }
        let redeemer = f
            .decision_id
            .as_ref()
            .and_then(|d| self.redeemed.get(&(f.user_id.to_string(), d.clone())));
        match redeemer {
            Some(by) => Ok(Appended::Conflict(format!(
                "the decision was already redeemed by event {by}"
            ))),
            None => Err(StoreError::corrupt(format!(
                "event {} was neither stored nor refused",
                f.event_id
            ))),
        }
    }

    /// Every outcome of the run, the undecided ones told apart by what they collided with.
    pub fn decide(
        &self,
        run: &[&NewFeedback],
        outcomes: Vec<Option<Appended<StoredFeedback>>>,
    ) -> Result<Vec<Appended<StoredFeedback>>, StoreError> {
        run.iter()
            .zip(outcomes)
            .map(|(f, o)| o.map_or_else(|| self.refusal(f), Ok))
            .collect()
    }
}
