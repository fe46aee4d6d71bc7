//! Durable state behind a narrow interface: the operations the service needs, in its own words.
//!
//! [`Store`] is what the HTTP layer and the worker call; [`sqlite::SqliteStore`] is the
//! embedded implementation. A server database would be a second implementation of the same
//! trait. Committed changes that the serving path must see (a published model, an erased user)
//! are reported in commit order to a [`ChangeSink`].

pub mod sqlite;
pub mod types;

use async_trait::async_trait;

use crate::domain::ids::UserId;
use crate::learn::{Demonstration, Feedback};
use types::UserImport;
use types::{
    Appended, GateRecord, GateRecorded, LogRead, NewDemonstration, NewFeedback, NewToken,
    PopulationInput, PopulationRecord, PopulationRow, Readiness, RetrainJob, ServedPolicy,
    StoredDemonstration, StoredFeedback, TokenRecord, UserModelRow, UserSummaryRow, VersionRow,
    WorkerLock,
};

/// A store failure. Every variant is the server's problem, not the client's.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The database refused or failed a write or read (disk full, I/O error, locked).
    #[error("database unavailable: {0}")]
    Unavailable(String),
    /// Stored data could not be decoded: a bug or a corrupted row.
    #[error("stored data is invalid: {0}")]
    Corrupt(String),
    /// The writer task has stopped (shutdown).
    #[error("the store is shutting down")]
    Closed,
}

impl From<sqlx::Error> for StoreError {
    fn from(e: sqlx::Error) -> Self {
        StoreError::Unavailable(e.to_string())
    }
}

/// Changes that the serving path must apply, reported after their transaction commits.
#[derive(Debug, Clone)]
pub enum Change {
    /// A user's new model version is live.
    Published {
        /// The user.
        user_id: UserId,
        /// The served model.
        policy: ServedPolicy,
    },
    /// A new population model is live.
    PopulationPublished(ServedPolicy),
    /// A user and all their data are gone.
    Erased(UserId),
    /// A user's demonstrations changed (test accuracy must be recomputed).
    DemonstrationsChanged(UserId),
}

/// Receives committed [`Change`]s in commit order.
pub trait ChangeSink: Send + Sync {
    /// Applies one change; must not block.
    fn apply(&self, change: &Change);
}

/// The operations Tactician needs from durable storage.
#[async_trait]
pub trait Store: Send + Sync {
    /// Closes the readers once nothing else will read, and waits until they are closed; the
    /// writer closes when the store is dropped. After a clean stop the database is then one
    /// self-contained file (SQLite folds its write-ahead log in at the last close), safe to
    /// copy or move.
    async fn close(&self);
    /// Database reachable and migrated; what it runs on.
    async fn readiness(&self) -> Result<Readiness, StoreError>;
    /// The secret that authenticates decision ids, created on first use and kept.
    async fn decision_secret(&self) -> Result<Vec<u8>, StoreError>;

    /// Appends a feedback event; returns once it is durable. The stored event is the user's
    /// retrain mark: the worker schedules from [`Store::untrained_feedback`].
    async fn append_feedback(&self, f: NewFeedback)
    -> Result<Appended<StoredFeedback>, StoreError>;
    /// Appends a demonstration (test-set entry); returns once it is durable.
    async fn append_demonstration(
        &self,
        d: NewDemonstration,
    ) -> Result<Appended<StoredDemonstration>, StoreError>;
    /// Erases everything stored for the user; `false` when there was nothing.
    async fn erase_user(&self, user: &UserId) -> Result<bool, StoreError>;

    /// The feedback events in the `span` seqs after `after` (fewer at the log's end) that no
    /// gate run has covered, in seq order.
    async fn untrained_feedback(&self, after: i64, span: i64) -> Result<LogRead, StoreError>;
    /// Takes the database's worker lock, for as long as the returned guard lives: `None`
    /// while another holder (another process, or another store on the same file) has it.
    async fn lock_worker(&self) -> Result<Option<WorkerLock>, StoreError>;
    /// The seq at or below which every event has been trained on: where the worker's
    /// schedule starts reading after a restart.
    async fn retrain_watermark(&self) -> Result<i64, StoreError>;
    /// Moves the watermark up to `seq` (never down); durable once it returns.
    async fn advance_retrain_watermark(&self, seq: i64) -> Result<(), StoreError>;
    /// The feedback a job covers, in stored order, with event ids; `None` if the user is gone.
    async fn training_data(
        &self,
        job: &RetrainJob,
    ) -> Result<Option<Vec<(String, Feedback)>>, StoreError>;
    /// Records a gate run atomically: the candidate, the verdict, the publication, and the
    /// seq it covered (`trained_through`), which takes the user's events off the schedule.
    async fn record_gate(&self, record: GateRecord) -> Result<GateRecorded, StoreError>;
    /// Stores an API token (replacing one with the same id).
    async fn create_token(&self, token: NewToken) -> Result<TokenRecord, StoreError>;
    /// Revokes a token; `false` when no active token has this id.
    async fn revoke_token(&self, id: &str) -> Result<bool, StoreError>;
    /// Every token, revoked ones included.
    async fn list_tokens(&self) -> Result<Vec<TokenRecord>, StoreError>;
    /// Changes with every token change, whichever process made it.
    async fn tokens_version(&self) -> Result<i64, StoreError>;

    /// Writes a user's events and published model directly; for benchmark fixtures and bulk
    /// imports. With a model the events count as trained on; without one the worker will
    /// train them. Existing event ids are left as they are.
    async fn import_user(&self, import: UserImport) -> Result<(), StoreError>;

    /// Users waiting for a retrain: with feedback no gate run has covered.
    async fn pending_retrains(&self) -> Result<i64, StoreError>;

    /// Everything the model endpoint shows for a user; `None` for an unknown user.
    async fn user_model(&self, user: &UserId) -> Result<Option<UserModelRow>, StoreError>;
    /// Trained candidates, newest first, with versions below `before`.
    async fn versions(
        &self,
        user: &UserId,
        before: Option<i64>,
        limit: u32,
    ) -> Result<Vec<VersionRow>, StoreError>;
    /// Users sorted by id after `after`.
    async fn users(
        &self,
        after: Option<&UserId>,
        limit: u32,
    ) -> Result<Vec<UserSummaryRow>, StoreError>;
    /// Demonstrations of each listed user, in stored order.
    async fn demonstrations(
        &self,
        users: &[UserId],
    ) -> Result<Vec<(UserId, Vec<Demonstration>)>, StoreError>;
    /// Users with at least one demonstration, sorted, at most `limit`.
    async fn users_with_demonstrations(&self, limit: u32) -> Result<Vec<UserId>, StoreError>;

    /// The user's published model, if any.
    async fn active_policy(&self, user: &UserId) -> Result<Option<ServedPolicy>, StoreError>;
    /// Published personal models of users after `after`, by user id, at most `limit`: pages
    /// for warming the serving cache without holding every row at once.
    async fn active_policies(
        &self,
        after: Option<&UserId>,
        limit: u32,
    ) -> Result<Vec<(UserId, ServedPolicy)>, StoreError>;

    /// Users whose latest gate run passed steps 1–2, with the feedback seq it covered.
    async fn population_inputs(&self) -> Result<Vec<PopulationInput>, StoreError>;
    /// Pooled feedback of the inputs, in stored order, with `user_id/event_id` identities.
    async fn pooled_feedback(
        &self,
        inputs: &[PopulationInput],
    ) -> Result<Vec<(String, Feedback)>, StoreError>;
    /// Records a population candidate; publishes it when it passed.
    async fn record_population(&self, record: PopulationRecord) -> Result<i64, StoreError>;
    /// The latest population candidate and the published one.
    async fn population_model(&self) -> Result<PopulationRow, StoreError>;
}
