//! The users as a whole: the list, erasure of everything stored for one, and bulk import.

use async_trait::async_trait;

use super::StoreError;
use super::models::{GateState, VersionRow};
use crate::domain::ids::{EventId, UserId};
use crate::domain::timestamp::Timestamp;
use crate::learn::model::Model;
use crate::learn::trainer::TrainingReport;

/// Listing, erasing and importing users.
#[async_trait]
pub trait Users: Send + Sync {
    /// Users sorted by id after `after`.
    async fn users(
        &self,
        after: Option<&UserId>,
        limit: u32,
    ) -> Result<Vec<UserSummaryRow>, StoreError>;
    /// Erases everything stored for the user; `false` when there was nothing. What it keeps
    /// is a hash of the user id and the erasure time, so that feedback on a decision issued
    /// before it is refused ([`crate::store::Appended::Refused`]).
    async fn erase_user(&self, user: &UserId) -> Result<bool, StoreError>;
    /// Forgets the erasures before `before_ms`; how many.
    async fn forget_erasures(&self, before_ms: i64) -> Result<u64, StoreError>;
    /// Writes a user's events and published model directly; for benchmark fixtures and bulk
    /// imports. With a model the events count as trained on; without one the worker will
    /// train them. Existing event ids are left as they are.
    async fn import_user(&self, import: UserImport) -> Result<(), StoreError>;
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

/// One user's events and published model, written at once (benchmark fixtures, imports).
#[derive(Debug, Clone, PartialEq)]
pub struct UserImport {
    /// The user.
    pub user_id: UserId,
    /// Feedback events: event id and trial, in order.
    pub feedback: Vec<(EventId, crate::learn::Feedback)>,
    /// The model to publish as version 1, with its report.
    pub model: Option<(Model, TrainingReport)>,
    /// When.
    pub at: Timestamp,
}
