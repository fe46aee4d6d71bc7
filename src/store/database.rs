//! The database itself: whether it is ready, the secret kept in it, and the lock that lets
//! one retraining worker run on it.

use async_trait::async_trait;
use serde::Serialize;

use super::StoreError;

/// Operations on the database as a whole.
#[async_trait]
pub trait Database: Send + Sync {
    /// Closes the readers once nothing else will read, and waits until they are closed; the
    /// writer closes when the store is dropped. After a clean stop the database is then one
    /// self-contained file (SQLite folds its write-ahead log in at the last close), safe to
    /// copy or move.
    async fn close(&self);
    /// Database reachable and migrated; what it runs on.
    async fn readiness(&self) -> Result<Readiness, StoreError>;
    /// The secret that authenticates decision ids, created on first use and kept.
    async fn decision_secret(&self) -> Result<Vec<u8>, StoreError>;
    /// Takes the database's worker lock, for as long as the returned guard lives: `None`
    /// while another holder (another process, or another store on the same file) has it.
    /// SQLite keeps one worker per database file; on PostgreSQL every worker gets it, and
    /// leases ([`crate::store::leases`]) share the users out.
    async fn lock_worker(&self) -> Result<Option<WorkerLock>, StoreError>;
}

/// What readiness reports.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Readiness {
    /// `sqlite` or `postgresql`.
    pub engine: &'static str,
    /// The SQLite library the driver links, or the PostgreSQL server's version.
    pub version: String,
    /// Migrations applied.
    pub migrations_applied: i64,
    /// Migrations this build embeds.
    pub migrations_expected: i64,
}

/// This process's hold on a database's retraining worker, see [`Database::lock_worker`]:
/// while it lives no other holder's worker runs on the same database. Dropping it (or the
/// process ending) releases it.
pub struct WorkerLock {
    /// What holds the lock (a locked file, a database session); `None` for a database no
    /// other process can open.
    _held: Option<std::sync::Mutex<Box<dyn Send>>>,
}

impl std::fmt::Debug for WorkerLock {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WorkerLock")
            .field("shared", &self._held.is_some())
            .finish()
    }
}

impl WorkerLock {
    /// A lock held by `holder` (a locked file, a session holding an advisory lock), released
    /// when it is dropped.
    pub fn held(holder: impl Send + 'static) -> Self {
        Self {
            _held: Some(std::sync::Mutex::new(Box::new(holder))),
        }
    }

    /// The lock of a database that only this process can open (in memory).
    pub fn unshared() -> Self {
        Self { _held: None }
    }
}
