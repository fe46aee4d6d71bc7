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
    /// Users sorted by id after `after`, those whose id starts with `prefix`.
    async fn users(
        &self,
        after: Option<&UserId>,
        prefix: &UserPrefix,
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

/// The start of a user id, as the user list filters by it: ids that start with it sort from
/// it, up to but not including [`UserPrefix::end`].
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct UserPrefix(String);

impl UserPrefix {
    /// Every user.
    pub fn any() -> Self {
        Self::default()
    }

    /// A prefix of the user-id alphabet (A-Z a-z 0-9 . _ : -), at most as long as an id.
    pub fn parse(text: &str) -> Result<Self, String> {
        if text.is_empty() {
            return Ok(Self::any());
        }
        UserId::parse_stored(text)
            .map(|_| Self(text.to_string()))
            .map_err(|e| e.detail.replace("user_id", "prefix"))
    }

    /// The prefix itself: the first id it can start.
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// The first text after every id it starts: `~` sorts after every character of the
    /// alphabet, in byte order as both stores compare ids.
    pub fn end(&self) -> String {
        format!("{}~", self.0)
    }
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
