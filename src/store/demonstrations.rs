//! Demonstrations: the user's own choices in given contexts (turn-signal use), kept as the
//! user's test set.

use async_trait::async_trait;
use serde::Serialize;

use super::{Appended, StoreError};
use crate::domain::action::Action;
use crate::domain::context::Context;
use crate::domain::ids::{EventId, UserId};
use crate::domain::timestamp::Timestamp;
use crate::learn::Demonstration;

/// Appending and reading demonstrations.
#[async_trait]
pub trait Demonstrations: Send + Sync {
    /// Appends a demonstration (test-set entry); returns once it is durable.
    async fn append_demonstration(
        &self,
        d: NewDemonstration,
    ) -> Result<Appended<StoredDemonstration>, StoreError>;
    /// Demonstrations of each listed user, in stored order.
    async fn demonstrations(
        &self,
        users: &[UserId],
    ) -> Result<Vec<(UserId, Vec<Demonstration>)>, StoreError>;
    /// Users with at least one demonstration, sorted, at most `limit`.
    async fn users_with_demonstrations(&self, limit: u32) -> Result<Vec<UserId>, StoreError>;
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
    /// As [`crate::store::feedback::NewFeedback::legacy_fingerprints`].
    pub legacy_fingerprints: Vec<[u8; 32]>,
}

impl NewDemonstration {
    /// Whether a stored demonstration with `fingerprint` was sent with these fields.
    pub fn is_retry_of(&self, fingerprint: &[u8]) -> bool {
        fingerprint == self.fingerprint || self.legacy_fingerprints.iter().any(|l| fingerprint == l)
    }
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
