//! The change feed: the [`Change`](super::Change)s every process's serving path must apply,
//! in commit order, whichever process made them. The process that commits a change applies
//! it at once through its [`ChangeSink`](super::ChangeSink); the others find it here
//! (`src/serving/follow.rs`). Each change is logged in its own transaction.

use std::time::Duration;

use async_trait::async_trait;

use super::rows::Columns;
use super::{Change, StoreError};
use crate::domain::ids::UserId;

/// How long logged changes are kept: a process that fell further behind reloads every model.
pub const CHANGES_KEPT: Duration = Duration::from_secs(600);

/// Reading the change log.
#[async_trait]
pub trait ChangeFeed: Send + Sync {
    /// The changes logged after `after`, oldest first, at most `limit`.
    async fn changes_since(&self, after: i64, limit: u32) -> Result<ChangeRead, StoreError>;
    /// Returns once another process may have logged a change, or after `timeout`: a hint
    /// that saves waiting for the next poll, never needed for correctness.
    async fn wait_for_changes(&self, timeout: Duration);
    /// Deletes the changes logged before `before_ms`.
    async fn forget_changes(&self, before_ms: i64) -> Result<(), StoreError>;
}

/// One read of the change log.
#[derive(Debug, Clone, PartialEq)]
pub struct ChangeRead {
    /// The changes read, in commit order.
    pub changes: Vec<LoggedChange>,
    /// The newest change ever logged, kept or deleted (0 for none), read with them.
    pub newest: i64,
    /// The oldest change still kept (0 for none).
    pub oldest: i64,
}

/// A logged change.
#[derive(Debug, Clone, PartialEq)]
pub struct LoggedChange {
    /// Its place in the log.
    pub seq: i64,
    /// What changed.
    pub kind: ChangeKind,
}

/// What a logged change says: enough to read the current state, which the reader then does.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ChangeKind {
    /// A user's model version was published.
    Published {
        /// The user.
        user_id: UserId,
        /// The version.
        version: i64,
    },
    /// A population model version was published.
    Population {
        /// The version.
        version: i64,
    },
    /// A user was erased.
    Erased(UserId),
    /// A user's demonstrations changed.
    Demonstrations(UserId),
}

impl ChangeKind {
    /// What a committed change logs.
    pub fn of(change: &Change) -> Self {
        match change {
            Change::Published { user_id, policy } => Self::Published {
                user_id: user_id.clone(),
                version: policy.version,
            },
            Change::PopulationPublished(policy) => Self::Population {
                version: policy.version,
            },
            Change::Erased(user_id) => Self::Erased(user_id.clone()),
            Change::DemonstrationsChanged(user_id) => Self::Demonstrations(user_id.clone()),
        }
    }

    /// The row's columns: kind, user, version.
    pub fn columns(&self) -> (&'static str, Option<&str>, Option<i64>) {
        match self {
            Self::Published { user_id, version } => {
                ("published", Some(user_id.as_str()), Some(*version))
            }
            Self::Population { version } => ("population", None, Some(*version)),
            Self::Erased(user_id) => ("erased", Some(user_id.as_str()), None),
            Self::Demonstrations(user_id) => ("demonstrations", Some(user_id.as_str()), None),
        }
    }

    /// The change a row says; an error for a row no build wrote.
    pub fn from_columns(
        kind: &str,
        user_id: Option<&str>,
        version: Option<i64>,
    ) -> Result<Self, StoreError> {
        let user = || {
            user_id
                .ok_or_else(|| StoreError::corrupt(format!("a {kind} change without a user")))
                .and_then(|u| UserId::parse_stored(u).map_err(StoreError::corrupt))
        };
        let version = || {
            version.ok_or_else(|| StoreError::corrupt(format!("a {kind} change without a version")))
        };
        Ok(match kind {
            "published" => Self::Published {
                user_id: user()?,
                version: version()?,
            },
            "population" => Self::Population {
                version: version()?,
            },
            "erased" => Self::Erased(user()?),
            "demonstrations" => Self::Demonstrations(user()?),
            other => return Err(StoreError::corrupt(format!("stored change kind {other:?}"))),
        })
    }
}

/// A read of the log from its bounds row and its change rows, on either engine.
pub(crate) fn read_of(
    bounds: &impl Columns,
    rows: &[impl Columns],
) -> Result<ChangeRead, StoreError> {
    let changes = rows
        .iter()
        .map(|r| {
            let kind = ChangeKind::from_columns(
                &r.text("kind")?,
                r.text_or_null("user_id")?.as_deref(),
                r.int_or_null("version")?,
            )?;
            Ok(LoggedChange {
                seq: r.int("seq")?,
                kind,
            })
        })
        .collect::<Result<_, StoreError>>()?;
    Ok(ChangeRead {
        changes,
        newest: bounds.int("newest")?,
        oldest: bounds.int("oldest")?,
    })
}
