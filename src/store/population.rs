//! The population model: trained on the pooled feedback of every user who passed gate steps
//! 1–2, served to users without a model of their own.

use async_trait::async_trait;

use super::StoreError;
use super::leases::Lease;
use super::models::ServedPolicy;
use crate::domain::ids::UserId;
use crate::domain::timestamp::Timestamp;
use crate::learn::Feedback;
use crate::learn::gate::Verdict;
use crate::learn::model::Model;
use crate::learn::trainer::TrainingReport;

/// The population model's inputs and versions.
#[async_trait]
pub trait PopulationModels: Send + Sync {
    /// Users whose latest gate run passed steps 1–2, with the feedback seq it covered.
    async fn population_inputs(&self) -> Result<Vec<PopulationInput>, StoreError>;
    /// A sample of at most `max` events of the inputs' pooled feedback, in stored order, with
    /// `user_id/event_id` identities: the same events for the same inputs and `seed` on every
    /// run, drawn while reading, so memory is bounded by `max` whatever the fleet's size.
    async fn sampled_feedback(
        &self,
        inputs: &[PopulationInput],
        max: usize,
        seed: u64,
    ) -> Result<Vec<(String, Feedback)>, StoreError>;
    /// Records a population candidate and returns its version; publishes it when it
    /// passed. `None`, and nothing written, when its lease was lost.
    async fn record_population(&self, record: PopulationRecord) -> Result<Option<i64>, StoreError>;
    /// The latest population candidate and the published one.
    async fn population_model(&self) -> Result<PopulationRow, StoreError>;
    /// The published population model alone, as the decision path and the prior use it.
    async fn published_population(&self) -> Result<Option<ServedPolicy>, StoreError>;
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
    pub policy: Model,
    /// How it was trained.
    pub report: TrainingReport,
    /// When.
    pub trained_at: Timestamp,
    /// The population lease it was trained under; `None` records unfenced.
    pub lease: Option<Lease>,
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
    pub policy: Model,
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
