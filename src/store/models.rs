//! Each user's models: the record of every gate run, the trained versions, and the published
//! policy the decision path serves.

use async_trait::async_trait;

use super::StoreError;
use super::feedback::RetrainJob;
use super::leases::Lease;
use crate::domain::ids::UserId;
use crate::domain::timestamp::Timestamp;
use crate::learn::Demonstration;
use crate::learn::gate::{GateStep, Verdict};
use crate::learn::model::Model;
use crate::learn::span::TrainingSpan;
use crate::learn::trainer::TrainingReport;

/// Recording gate runs and reading users' models.
#[async_trait]
pub trait Models: Send + Sync {
    /// Records a gate run atomically: the candidate, the verdict, the publication, and the
    /// seq it covered (`trained_through`), which takes the user's events off the schedule.
    async fn record_gate(&self, record: GateRecord) -> Result<GateRecorded, StoreError>;
    /// Everything the model endpoint shows for a user; `None` for an unknown user.
    async fn user_model(&self, user: &UserId) -> Result<Option<UserModelRow>, StoreError>;
    /// The user's last `limit` gate runs (at most [`VERDICTS_KEPT`] are kept), oldest first.
    async fn gate_history(&self, user: &UserId, limit: u32) -> Result<Vec<GateRun>, StoreError>;
    /// Trained candidates, newest first, with versions below `before`.
    async fn versions(
        &self,
        user: &UserId,
        before: Option<i64>,
        limit: u32,
    ) -> Result<Vec<VersionRow>, StoreError>;
    /// The user's published model, if any.
    async fn active_policy(&self, user: &UserId) -> Result<Option<ServedPolicy>, StoreError>;
    /// Published personal models of users after `after`, by user id, at most `limit`: pages
    /// for warming the serving cache without holding every row at once.
    async fn active_policies(
        &self,
        after: Option<&UserId>,
        limit: u32,
    ) -> Result<Vec<(UserId, ServedPolicy)>, StoreError>;
}

/// A published model as the decision path serves it.
#[derive(Debug, Clone, PartialEq)]
pub struct ServedPolicy {
    /// Model version.
    pub version: i64,
    /// Its parameters.
    pub policy: Model,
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
    /// The step that settled it.
    pub step: GateStep,
    /// Reasons per evaluated step.
    pub reasons: Vec<String>,
    /// The trained candidate, when step 3 ran.
    pub candidate: Option<(Model, TrainingReport)>,
    /// The events it judged.
    pub span: Option<TrainingSpan>,
    /// When the gate ran.
    pub evaluated_at: Timestamp,
    /// The lease the gate run was claimed under: the record is refused once another claim
    /// moved the lease on. `None` records unfenced (one writer, as in tests and imports).
    pub lease: Option<Lease>,
}

impl GateRecord {
    /// The candidate's training and validation accuracy, when one was trained.
    pub fn accuracies(&self) -> (Option<f64>, Option<f64>) {
        self.candidate.as_ref().map_or((None, None), |(_, report)| {
            (
                Some(report.train_accuracy),
                Some(report.validation_accuracy),
            )
        })
    }

    /// The validation accuracy of the candidate this run publishes, if it publishes one.
    pub fn published_accuracy(&self) -> Option<f64> {
        self.accuracies()
            .1
            .filter(|_| self.verdict == Verdict::Passed)
    }
}

/// Gate runs kept per user ([`Models::gate_history`]).
pub const VERDICTS_KEPT: i64 = 100;

/// One recorded gate run, as a user's history shows it.
#[derive(Debug, Clone, PartialEq)]
pub struct GateRun {
    /// Per user, from 1.
    pub run: i64,
    /// When it ran.
    pub evaluated_at: Timestamp,
    /// The verdict.
    pub verdict: Verdict,
    /// The step that settled it.
    pub step: GateStep,
    /// Reasons per evaluated step.
    pub reasons: Vec<String>,
    /// Feedback events it judged.
    pub feedback_events: i64,
    /// Their consistency ratio.
    pub consistency_ratio: Option<f64>,
    /// The events it judged.
    pub span: Option<TrainingSpan>,
    /// The candidate's training accuracy, when one was trained.
    pub train_accuracy: Option<f64>,
    /// The candidate's validation accuracy, when one was trained.
    pub validation_accuracy: Option<f64>,
    /// The candidate's version, when one was trained.
    pub version: Option<i64>,
    /// Whether the run published its candidate.
    pub published: bool,
}

/// What recording a gate run did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GateRecorded {
    /// The user was erased (or erased and re-created) meanwhile; nothing was written.
    Gone,
    /// The lease was lost to another worker's claim; nothing was written.
    LeaseLost,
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
    pub policy: Model,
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
    /// The events it judged; `None` for runs from before spans were recorded.
    pub span: Option<TrainingSpan>,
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
