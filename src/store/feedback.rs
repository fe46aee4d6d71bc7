//! The feedback log: every yes/no answer a user gave, in the order it was stored. The worker
//! schedules retrains from its untrained part and trains from a user's events in it.

use async_trait::async_trait;
use serde::Serialize;

use super::{Appended, StoreError};
use crate::domain::action::{Action, Reward};
use crate::domain::context::Context;
use crate::domain::ids::{EventId, UserId};
use crate::domain::policy_source::PolicySource;
use crate::domain::timestamp::Timestamp;
use crate::learn::Feedback;
use crate::learn::model::Model;
use crate::learn::span::TrainingSpan;
use crate::learn::trainer::TrainingReport;

/// Appending to the feedback log and reading it for retraining.
#[async_trait]
pub trait FeedbackLog: Send + Sync {
    /// Appends a feedback event; returns once it is durable. The stored event is the user's
    /// retrain mark: the worker schedules from [`FeedbackLog::untrained_feedback`].
    async fn append_feedback(&self, f: NewFeedback)
    -> Result<Appended<StoredFeedback>, StoreError>;
    /// The feedback events in the `span` seqs after `after` (fewer at the log's end) that no
    /// gate run has covered, in seq order.
    async fn untrained_feedback(&self, after: i64, span: i64) -> Result<LogRead, StoreError>;
    /// The seq at or below which every event has been trained on: where the worker's
    /// schedule starts reading after a restart.
    async fn retrain_watermark(&self) -> Result<i64, StoreError>;
    /// Moves the watermark up to `seq` (never down); durable once it returns.
    async fn advance_retrain_watermark(&self, seq: i64) -> Result<(), StoreError>;
    /// The feedback a job covers, in stored order, with event ids, and the user's published
    /// model, read together; `None` if the user is gone.
    async fn training_data(&self, job: &RetrainJob) -> Result<Option<TrainingData>, StoreError>;
    /// A stored event of the user, with the fingerprint of the fields it was sent with.
    async fn stored_feedback(
        &self,
        user: &UserId,
        event_id: &EventId,
    ) -> Result<Option<(StoredFeedback, Vec<u8>)>, StoreError>;
    /// The user's latest `limit` events, newest first.
    async fn recent_feedback(
        &self,
        user: &UserId,
        limit: u32,
    ) -> Result<Vec<StoredFeedback>, StoreError>;
    /// Users waiting for a retrain: with feedback no gate run has covered.
    async fn pending_retrains(&self) -> Result<i64, StoreError>;
}

/// A feedback event to store.
#[derive(Debug, Clone, PartialEq)]
pub struct NewFeedback {
    /// The user.
    pub user_id: UserId,
    /// Unique per user.
    pub event_id: EventId,
    /// The decision redeemed, if any.
    pub decision_id: Option<String>,
    /// When that decision was issued, ms: the event is refused if the user was erased
    /// since, in the transaction that would store it.
    pub issued_ms: Option<i64>,
    /// Context of the decision.
    pub context: Context,
    /// What the car did.
    pub action: Action,
    /// The user's answer.
    pub reward: Reward,
    /// Probability with which the action was chosen (1 without a decision).
    pub propensity: f64,
    /// Which policy chose the action, when known.
    pub policy_source: Option<PolicySource>,
    /// Its version, when known.
    pub model_version: Option<i64>,
    /// When it happened (the client's, or the receipt time).
    pub occurred_at: Timestamp,
    /// When the server received it.
    pub received_at: Timestamp,
    /// Hash of the fields the client sent, to tell a retry from a conflict.
    pub fingerprint: [u8; 32],
    /// The hashes the same fields had before -0 was stored as 0, one for each signing of
    /// their zeros: a retry of an event stored then is a retry too.
    pub legacy_fingerprints: Vec<[u8; 32]>,
}

impl NewFeedback {
    /// Whether a stored event with `fingerprint` was sent with this event's fields.
    pub fn is_retry_of(&self, fingerprint: &[u8]) -> bool {
        fingerprint == self.fingerprint || self.legacy_fingerprints.iter().any(|l| fingerprint == l)
    }
}

/// A stored feedback event, as the API returns it.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct StoredFeedback {
    /// Unique per user.
    pub event_id: String,
    /// The user.
    pub user_id: String,
    /// The redeemed decision, if any.
    pub decision_id: Option<String>,
    /// Context of the decision.
    pub context: Context,
    /// What the car did.
    pub action: Action,
    /// `1` agrees, `-1` disagrees.
    pub reward: Reward,
    /// Probability with which the action was chosen.
    pub propensity: f64,
    /// Which policy chose the action, when known.
    pub policy_source: Option<PolicySource>,
    /// Its version, when known.
    pub model_version: Option<i64>,
    /// When it happened.
    pub occurred_at: Timestamp,
    /// When the server received it.
    pub received_at: Timestamp,
}

/// A claimed retrain.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RetrainJob {
    /// The user.
    pub user_id: UserId,
    /// Which life of the user the job belongs to.
    pub incarnation: i64,
    /// The highest feedback seq the job covers.
    pub covered_seq: i64,
    /// When the job was claimed, ms.
    pub claimed_ms: i64,
    /// Failed attempts so far.
    pub attempts: i64,
}

/// A stored feedback event the worker has not trained on: the log it schedules retrains
/// from (see migration 0004).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UntrainedEvent {
    /// Its place in the log.
    pub seq: i64,
    /// Whose event it is.
    pub user_id: UserId,
    /// The user's incarnation when it was read.
    pub incarnation: i64,
    /// When it was stored, ms.
    pub received_ms: i64,
}

/// One read of the feedback log, see [`FeedbackLog::untrained_feedback`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogRead {
    /// The untrained events read, in seq order.
    pub events: Vec<UntrainedEvent>,
    /// Every event up to this seq has been read (trained ones are skipped).
    pub read_through: i64,
    /// Whether events above `read_through` were already stored.
    pub more: bool,
}

/// What a retrain reads about a user.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainingData {
    /// The feedback in stored order, with event ids.
    pub events: Vec<(String, Feedback)>,
    /// When each event happened, in the same order.
    pub occurred_at: Vec<Timestamp>,
    /// The published model, if any.
    pub published: Option<PublishedModel>,
    /// The span the latest gate run judged, if it recorded one.
    pub latest_span: Option<TrainingSpan>,
}

/// A user's published model and how it was trained.
#[derive(Debug, Clone, PartialEq)]
pub struct PublishedModel {
    /// Its parameters.
    pub model: Model,
    /// Its training report.
    pub report: TrainingReport,
}
