//! What the conformance cases store and how they read it back: events, demonstrations,
//! models, gate runs and tokens built from a few numbers, and reads through the interface of
//! what the store assigns itself (seqs, incarnations), so that no case depends on the numbers
//! one engine happens to draw.

use sha2::{Digest, Sha256};

use super::Subject;
use crate::domain::action::{Action, Reward};
use crate::domain::context::Context;
use crate::domain::ids::{EventId, UserId};
use crate::domain::policy_source::PolicySource;
use crate::domain::role::Role;
use crate::domain::timestamp::Timestamp;
use crate::learn::gate::{GateStep, Verdict};
use crate::learn::learner::LearnerName;
use crate::learn::model::Model;
use crate::learn::network::Policy;
use crate::learn::selection::SelectionMethod;
use crate::learn::span::{SpanReason, TrainingSpan};
use crate::learn::trainer::{StopReason, TrainingReport};
use crate::store::demonstrations::NewDemonstration;
use crate::store::feedback::{NewFeedback, RetrainJob, UntrainedEvent};
use crate::store::models::GateRecord;
use crate::store::tokens::NewToken;
use crate::store::{Change, Store};

/// The user `id`.
pub fn user(id: &str) -> UserId {
    UserId::parse(id).unwrap()
}

/// A fingerprint that follows `user` and `id`: the same event sent again has the same one.
pub fn fingerprint(user: &str, id: &str) -> [u8; 32] {
    Sha256::digest(format!("{user}/{id}").as_bytes()).into()
}

/// A context that follows `ms`, so that events differ in more than their ids.
pub fn context(ms: i64) -> Context {
    let step = (ms.rem_euclid(40)) as f64;
    Context::new([10.0 + step, 5.0 + step / 2.0, 60.0 + step]).unwrap()
}

/// `user`'s feedback event `id`, without a decision, received (and happened) at `ms`.
pub fn event(user: &str, id: &str, ms: i64) -> NewFeedback {
    NewFeedback {
        user_id: UserId::parse(user).unwrap(),
        event_id: EventId::parse(id).unwrap(),
        decision_id: None,
        issued_ms: None,
        context: context(ms),
        action: if ms % 2 == 0 {
            Action::LaneKeep
        } else {
            Action::LaneChange
        },
        reward: if ms % 3 == 0 {
            Reward::Disagree
        } else {
            Reward::Agree
        },
        propensity: 1.0,
        policy_source: None,
        model_version: None,
        occurred_at: Timestamp::from_unix_ms(ms),
        received_at: Timestamp::from_unix_ms(ms + 5),
        fingerprint: fingerprint(user, id),
        legacy_fingerprints: Vec::new(),
    }
}

/// [`event`] redeeming `decision`, chosen with `propensity` by the user's model version 3.
pub fn redeeming(user: &str, id: &str, ms: i64, decision: &str, propensity: f64) -> NewFeedback {
    NewFeedback {
        decision_id: Some(decision.to_string()),
        propensity,
        policy_source: Some(PolicySource::Personal),
        model_version: Some(3),
        ..event(user, id, ms)
    }
}

/// `user`'s demonstration `id` at `ms`.
pub fn demonstration(user: &str, id: &str, ms: i64) -> NewDemonstration {
    NewDemonstration {
        user_id: UserId::parse(user).unwrap(),
        event_id: EventId::parse(id).unwrap(),
        context: context(ms),
        action: if ms % 2 == 0 {
            Action::LaneChange
        } else {
            Action::LaneKeep
        },
        occurred_at: Timestamp::from_unix_ms(ms),
        received_at: Timestamp::from_unix_ms(ms + 5),
        fingerprint: fingerprint(user, id),
        legacy_fingerprints: Vec::new(),
    }
}

/// The paper's network with every parameter `w` (a value JSON keeps exactly: eighths).
pub fn model(w: f64) -> Model {
    Model::paper(Policy::from_slice(&[w; Policy::PARAMS]).unwrap())
}

/// A training report with `accuracy` as its figures.
pub fn report(accuracy: f64) -> TrainingReport {
    TrainingReport {
        steps: 120,
        stop_reason: StopReason::Converged,
        curve: Vec::new(),
        train_accuracy: accuracy,
        validation_accuracy: accuracy - 0.125,
        objective: 1.5,
        learner: LearnerName::Paper,
        selection: SelectionMethod::Split,
        candidates: Vec::new(),
        prior: None,
        span: None,
        off_policy: None,
    }
}

/// A span of `events` events from `first`.
pub fn span(first: &str, events: u64) -> TrainingSpan {
    TrainingSpan {
        events,
        first_event_id: Some(first.to_string()),
        first_event_at: Some(Timestamp::from_unix_ms(1_000)),
        last_event_at: Some(Timestamp::from_unix_ms(2_000)),
        reason: SpanReason::WholeHistory,
        consistency_ratio: Some(0.875),
        whole_consistency_ratio: Some(0.75),
    }
}

/// A retrain of `user`'s life `incarnation` covering the log through `covered_seq`.
pub fn job(user: &str, incarnation: i64, covered_seq: i64) -> RetrainJob {
    RetrainJob {
        user_id: UserId::parse(user).unwrap(),
        incarnation,
        covered_seq,
        claimed_ms: 1_000,
        attempts: 0,
    }
}

/// A gate run for `job` with `verdict`, and a candidate of parameters `w` when given; it
/// contributes to the population pool unless collecting.
pub fn gate_run(job: RetrainJob, verdict: Verdict, candidate: Option<f64>) -> GateRecord {
    let at = job.covered_seq.clamp(0, 1_000_000);
    let step = match (verdict, candidate) {
        (Verdict::Collecting, _) => GateStep::Data,
        (Verdict::Passed, _) => GateStep::Passed,
        (Verdict::Gated, None) => GateStep::Consistency,
        (Verdict::Gated, Some(_)) => GateStep::Validation,
    };
    GateRecord {
        feedback_events: 20 + at,
        consistency_ratio: Some(0.875),
        contributes: verdict != Verdict::Collecting,
        verdict,
        step,
        reasons: vec![format!("{verdict:?} through {}", job.covered_seq)],
        candidate: candidate.map(|w| (model(w), report(0.875))),
        span: Some(span("e1", 20)),
        evaluated_at: Timestamp::from_unix_ms(10_000 + at),
        lease: None,
        job,
    }
}

/// An API token `id` of `role`, bound to `user` (an `hmi` token), with a secret of `secret`.
pub fn token(id: &str, role: Role, user: Option<&str>, secret: u8) -> NewToken {
    NewToken {
        id: id.to_string(),
        name: format!("{id} token"),
        role,
        user_id: user.map(|u| UserId::parse(u).unwrap()),
        secret_hash: [secret; 32],
        created_at: Timestamp::from_unix_ms(1_000 + i64::from(secret)),
    }
}

/// Every untrained event of the log, read as the worker does: in pieces of a few seqs from
/// the start until the log's end.
pub async fn untrained(store: &dyn Store) -> Vec<UntrainedEvent> {
    let (mut events, mut after) = (Vec::new(), 0);
    loop {
        let read = store.untrained_feedback(after, 3).await.unwrap();
        assert!(read.read_through >= after, "a read never goes back");
        events.extend(read.events);
        if !read.more {
            return events;
        }
        after = read.read_through;
    }
}

/// The seqs of `user`'s untrained events, in log order.
pub async fn seqs(store: &dyn Store, user: &str) -> Vec<i64> {
    untrained(store)
        .await
        .iter()
        .filter(|e| e.user_id.as_str() == user)
        .map(|e| e.seq)
        .collect()
}

/// The incarnation of `user`, read from their untrained events (which must exist).
pub async fn incarnation(store: &dyn Store, user: &str) -> i64 {
    let log = untrained(store).await;
    let mine: Vec<i64> = log
        .iter()
        .filter(|e| e.user_id.as_str() == user)
        .map(|e| e.incarnation)
        .collect();
    assert!(!mine.is_empty(), "{user} has untrained events");
    assert!(mine.windows(2).all(|w| w[0] == w[1]), "one life: {mine:?}");
    mine[0]
}

/// A job covering every event of `user` stored so far (which must have untrained ones).
pub async fn job_for(store: &dyn Store, user: &str) -> RetrainJob {
    let seqs = seqs(store, user).await;
    let covered = *seqs.last().unwrap();
    job(user, incarnation(store, user).await, covered)
}

/// The changes `s`'s store has reported so far.
pub fn changes(s: &Subject) -> Vec<Change> {
    s.changes.0.lock().unwrap().clone()
}

/// The (user, version) of every [`Change::Published`] reported so far, in order.
pub fn published(s: &Subject) -> Vec<(String, i64)> {
    changes(s)
        .into_iter()
        .filter_map(|c| match c {
            Change::Published { user_id, policy } => Some((user_id.to_string(), policy.version)),
            _ => None,
        })
        .collect()
}
