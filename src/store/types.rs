//! Values that cross the [`Store`](super::Store) interface.

use serde::Serialize;

use crate::domain::action::{Action, Reward};
use crate::domain::context::Context;
use crate::domain::ids::{EventId, UserId};
use crate::domain::timestamp::Timestamp;
use crate::learn::Demonstration;
use crate::learn::gate::Verdict;
use crate::learn::network::Policy;
use crate::learn::trainer::TrainingReport;

/// Where a served decision came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum PolicySource {
    /// The user's own published model.
    Personal,
    /// The population model.
    Population,
    /// No model: `lane_keep`.
    Default,
}

impl PolicySource {
    /// The wire name.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Personal => "personal",
            Self::Population => "population",
            Self::Default => "default",
        }
    }

    /// Parses the wire name.
    pub fn parse(text: &str) -> Option<Self> {
        [Self::Personal, Self::Population, Self::Default]
            .into_iter()
            .find(|s| s.as_str() == text)
    }
}

/// A published model as the decision path serves it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServedPolicy {
    /// Model version.
    pub version: i64,
    /// Its parameters.
    pub policy: Policy,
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

/// A demonstration to store.
#[derive(Debug, Clone, PartialEq)]
pub struct NewDemonstration {
    /// The user.
    pub user_id: UserId,
    /// Unique per user.
    pub event_id: EventId,
    /// The context.
    pub context: Context,
    /// The user's designated action.
    pub action: Action,
    /// When it happened.
    pub occurred_at: Timestamp,
    /// When the server received it.
    pub received_at: Timestamp,
    /// Hash of the fields the client sent.
    pub fingerprint: [u8; 32],
}

/// A stored demonstration, as the API returns it.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct StoredDemonstration {
    /// Unique per user.
    pub event_id: String,
    /// The user.
    pub user_id: String,
    /// The context.
    pub context: Context,
    /// The user's designated action.
    pub action: Action,
    /// When it happened.
    pub occurred_at: Timestamp,
    /// When the server received it.
    pub received_at: Timestamp,
}

/// The outcome of an idempotent append.
#[derive(Debug, Clone, PartialEq)]
pub enum Appended<T> {
    /// Stored now.
    Created(T),
    /// The same event was stored before with the same fields.
    Duplicate(T),
    /// The event id (or decision) was used before with other fields.
    Conflict(String),
}

/// The retrain debounce (SPEC §5).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RetrainTiming {
    /// Quiet time after the last event, ms.
    pub debounce_ms: i64,
    /// Longest wait after the first unprocessed event, ms.
    pub max_delay_ms: i64,
}

impl RetrainTiming {
    /// The soonest a mark written now can fall due: its first and last events are now.
    pub fn soonest_due(&self) -> std::time::Duration {
        let ms = self.debounce_ms.min(self.max_delay_ms).max(0);
        std::time::Duration::from_millis(u64::try_from(ms).unwrap_or(0))
    }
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

/// One read of the feedback log, see [`Store::untrained_feedback`](super::Store::untrained_feedback).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogRead {
    /// The untrained events read, in seq order.
    pub events: Vec<UntrainedEvent>,
    /// Every event up to this seq has been read (trained ones are skipped).
    pub read_through: i64,
    /// Whether events above `read_through` were already stored.
    pub more: bool,
}

/// This process's hold on a database's retraining worker, see
/// [`Store::lock_worker`](super::Store::lock_worker): while it lives no other holder's worker
/// runs on the same database. Dropping it (or the process ending) releases it.
#[derive(Debug)]
pub struct WorkerLock {
    /// The locked file; `None` for a database no other process can open.
    _held: Option<std::fs::File>,
}

impl WorkerLock {
    /// A lock held on `file`, released when the file is closed.
    pub fn held(file: std::fs::File) -> Self {
        Self { _held: Some(file) }
    }

    /// The lock of a database that only this process can open (in memory).
    pub fn unshared() -> Self {
        Self { _held: None }
    }
}

/// A gate run to record.
#[derive(Debug, Clone, PartialEq)]
pub struct GateRecord {
    /// The job it ran for.
    pub job: RetrainJob,
    /// Feedback events it saw.
    pub feedback_events: i64,
    /// Their consistency ratio.
    pub consistency_ratio: Option<f64>,
    /// Whether steps 1–2 passed (the user joins the population pool).
    pub contributes: bool,
    /// The verdict.
    pub verdict: Verdict,
    /// Reasons per evaluated step.
    pub reasons: Vec<String>,
    /// The trained candidate, when step 3 ran.
    pub candidate: Option<(Policy, TrainingReport)>,
    /// When the gate ran.
    pub evaluated_at: Timestamp,
}

/// What recording a gate run did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GateRecorded {
    /// The user was erased (or erased and re-created) meanwhile; nothing was written.
    Gone,
    /// Recorded; the candidate's version and whether it was published.
    Recorded {
        /// The candidate's version, when one was trained.
        version: Option<i64>,
        /// Whether it is now live.
        published: bool,
    },
}

/// A trained candidate as stored.
#[derive(Debug, Clone, PartialEq)]
pub struct VersionRow {
    /// Version number (per user, from 1; every trained candidate gets one).
    pub version: i64,
    /// When it was trained.
    pub trained_at: Timestamp,
    /// Whether it was published.
    pub published: bool,
    /// The gate's verdict.
    pub verdict: Verdict,
    /// The gate's reasons.
    pub reasons: Vec<String>,
    /// Feedback events it was trained from.
    pub feedback_events: i64,
    /// Their consistency ratio.
    pub consistency_ratio: Option<f64>,
    /// The parameters.
    pub policy: Policy,
    /// How it was trained.
    pub report: TrainingReport,
}

/// The latest gate verdict of a user.
#[derive(Debug, Clone, PartialEq)]
pub struct GateState {
    /// The verdict.
    pub verdict: Verdict,
    /// Its reasons.
    pub reasons: Vec<String>,
    /// Consistency ratio at that run.
    pub consistency_ratio: Option<f64>,
    /// When it ran.
    pub evaluated_at: Timestamp,
}

/// Everything the model endpoint shows about a user.
#[derive(Debug, Clone, PartialEq)]
pub struct UserModelRow {
    /// Stored feedback events.
    pub feedback_events: i64,
    /// Stored demonstrations.
    pub demonstrations: Vec<Demonstration>,
    /// A retrain mark is waiting.
    pub pending_retrain: bool,
    /// The latest gate run, if any.
    pub gate: Option<GateState>,
    /// The published version, if any.
    pub active: Option<VersionRow>,
    /// The latest candidate, if any.
    pub latest: Option<VersionRow>,
}

/// One line of the user list.
#[derive(Debug, Clone, PartialEq)]
pub struct UserSummaryRow {
    /// The user.
    pub user_id: UserId,
    /// Stored feedback events.
    pub feedback_events: i64,
    /// The latest gate run, if any.
    pub gate: Option<GateState>,
    /// The published version's number and figures, if any.
    pub active: Option<VersionRow>,
}

/// One contributor to the population model.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PopulationInput {
    /// The user.
    pub user_id: UserId,
    /// The feedback seq their latest gate run covered.
    pub covered_seq: i64,
}

/// A population candidate to record.
#[derive(Debug, Clone, PartialEq)]
pub struct PopulationRecord {
    /// Its contributors.
    pub contributors: Vec<UserId>,
    /// Fingerprint of contributors and their data.
    pub fingerprint: Vec<u8>,
    /// Events it was trained on.
    pub feedback_events: i64,
    /// The verdict of gate step 3.
    pub verdict: Verdict,
    /// Reasons.
    pub reasons: Vec<String>,
    /// The candidate.
    pub policy: Policy,
    /// How it was trained.
    pub report: TrainingReport,
    /// When.
    pub trained_at: Timestamp,
}

/// A stored population candidate.
#[derive(Debug, Clone, PartialEq)]
pub struct PopulationVersion {
    /// Version number.
    pub version: i64,
    /// Whether it was published.
    pub published: bool,
    /// Contributors.
    pub contributors: Vec<String>,
    /// Fingerprint of its inputs.
    pub fingerprint: Vec<u8>,
    /// Events used.
    pub feedback_events: i64,
    /// Verdict.
    pub verdict: Verdict,
    /// Reasons.
    pub reasons: Vec<String>,
    /// Parameters.
    pub policy: Policy,
    /// How it was trained.
    pub report: TrainingReport,
    /// When.
    pub trained_at: Timestamp,
}

/// The population model's state.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PopulationRow {
    /// The latest candidate.
    pub latest: Option<PopulationVersion>,
    /// The published one.
    pub active: Option<PopulationVersion>,
}

/// What readiness reports.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Readiness {
    /// The SQLite library version the driver links.
    pub sqlite_version: String,
    /// Migrations applied.
    pub migrations_applied: i64,
    /// Migrations this build embeds.
    pub migrations_expected: i64,
}

/// A stored API token (without its secret).
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct TokenRecord {
    /// Public id.
    pub id: String,
    /// A label for people.
    pub name: String,
    /// Its role.
    pub role: crate::auth::Role,
    /// The user an `hmi` token is bound to.
    pub user_id: Option<UserId>,
    /// SHA-256 of the secret.
    #[serde(skip)]
    pub secret_hash: Vec<u8>,
    /// When it was created.
    pub created_at: Timestamp,
    /// When it was revoked.
    pub revoked_at: Option<Timestamp>,
}

/// A token to store.
#[derive(Debug, Clone, PartialEq)]
pub struct NewToken {
    /// Public id.
    pub id: String,
    /// A label for people.
    pub name: String,
    /// Its role.
    pub role: crate::auth::Role,
    /// The bound user.
    pub user_id: Option<UserId>,
    /// SHA-256 of the secret.
    pub secret_hash: [u8; 32],
    /// When.
    pub created_at: Timestamp,
}

/// One user's events and published model, written at once (benchmark fixtures, imports).
#[derive(Debug, Clone, PartialEq)]
pub struct UserImport {
    /// The user.
    pub user_id: UserId,
    /// Feedback events: event id and trial, in order.
    pub feedback: Vec<(EventId, crate::learn::Feedback)>,
    /// The model to publish as version 1, with its report.
    pub model: Option<(Policy, TrainingReport)>,
    /// When.
    pub at: Timestamp,
}
