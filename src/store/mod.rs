//! Durable state behind a narrow interface: the operations the service needs, in its own
//! words, grouped by what they keep.
//!
//! - [`database`]: the database itself (readiness, the decision secret, the worker lock).
//! - [`feedback`]: the feedback log: appends, the untrained reads the worker schedules from,
//!   the retrain watermark, a job's training data.
//! - [`models`]: users' gate records, model versions and published policies.
//! - [`users`]: the user list, erasure and bulk import.
//! - [`fleet`]: aggregates over every user, for the dashboard.
//! - [`population`]: the population model's inputs and versions.
//! - [`demonstrations`]: the users' test sets.
//! - [`tokens`]: API tokens.
//! - [`exploration`]: the fleet-wide exploration switch.
//! - [`changes`]: the change log other processes follow.
//! - [`leases`]: which worker retrains a user, or the population model, now.
//!
//! Each of those modules declares one role trait; [`Store`] is all of them, and is what the
//! HTTP layer and the worker hold. [`sqlite::SqliteStore`] is the embedded implementation,
//! organised the same way. Committed changes that the serving path must see (a published
//! model, an erased user) are reported in commit order to a [`ChangeSink`].

pub(crate) mod append_outcome;
pub mod changes;
pub mod commit_window;
#[cfg(test)]
pub mod conformance;
pub mod database;
pub mod demonstrations;
pub mod error;
pub mod exploration;
pub mod feedback;
pub mod fleet;
pub mod leases;
pub mod models;
pub mod open;
pub mod population;
pub mod postgres;
pub(crate) mod rows;
pub mod sqlite;
pub mod tokens;
pub mod users;

pub use changes::ChangeFeed;
pub use database::Database;
pub use demonstrations::Demonstrations;
pub use error::StoreError;
pub use exploration::ExplorationSwitch;
pub use feedback::FeedbackLog;
pub use fleet::Fleet;
pub use leases::Leases;
pub use models::Models;
pub use population::PopulationModels;
pub use tokens::Tokens;
pub use users::Users;

use crate::domain::ids::UserId;
use models::ServedPolicy;

/// Everything Tactician needs from durable storage: every role trait at once.
pub trait Store:
    Database
    + FeedbackLog
    + Models
    + Users
    + PopulationModels
    + Demonstrations
    + Tokens
    + ExplorationSwitch
    + ChangeFeed
    + Leases
    + Fleet
{
}

impl<T> Store for T where
    T: Database
        + FeedbackLog
        + Models
        + Users
        + PopulationModels
        + Demonstrations
        + Tokens
        + ExplorationSwitch
        + ChangeFeed
        + Leases
        + Fleet
{
}

/// The outcome of an idempotent append (feedback or a demonstration).
#[derive(Debug, Clone, PartialEq)]
pub enum Appended<T> {
    /// Stored now.
    Created(T),
    /// The same event was stored before with the same fields.
    Duplicate(T),
    /// The event id (or decision) was used before with other fields.
    Conflict(String),
    /// The event may not be stored: its decision was issued before the user was erased.
    Refused(String),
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
