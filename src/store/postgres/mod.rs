//! The PostgreSQL implementation of [`Store`](crate::store::Store), for deployments that
//! outgrow one machine, organised by capability as the SQLite one is:
//!
//! - [`connection`]: connecting, migrating, readiness, the decision secret, the worker lock.
//! - `feedback`: the feedback log, appended by this process's group-commit writer
//!   (`feedback/writer.rs`).
//! - `models`, `users`, `population`, `demonstrations`, `tokens`, `exploration`: the other
//!   capabilities, each with its SQL.
//!
//! Every other write runs in a transaction of its own through [`PostgresStore::write`],
//! which logs the transaction's changes for the other processes (`changes.rs`) and reports
//! them to the [`ChangeSink`] after the commit, one write at a time, so this process's
//! changes reach its serving cache in commit order.

mod changes;
pub mod connection;
mod demonstrations;
mod exploration;
mod feedback;
mod fleet;
mod leases;
mod models;
mod population;
pub mod tokens;
mod users;

use std::sync::Arc;
use std::time::Duration;

use async_trait::async_trait;
use sqlx::PgConnection;
use sqlx::postgres::PgPool;

pub use connection::migrate;

use crate::store::error::During;
use crate::store::{Change, ChangeSink, StoreError};

/// The transaction-level advisory lock every feedback append and every erasure takes first
/// (`pg_advisory_xact_lock`): appends then draw their seqs in commit order, so the worker's
/// reads of the log above a seq cannot miss an event committed late, and an erasure cannot
/// interleave with an append for the same user. "TACTFDBK".
pub(super) const APPEND_LOCK_KEY: i64 = 0x5441_4354_4644_424b;

/// How to connect.
#[derive(Debug, Clone)]
pub struct PostgresSettings {
    /// `postgres://…` (TLS by the URL's `sslmode`).
    pub url: String,
    /// Connections this process keeps to the server.
    pub pool_size: u32,
    /// Most feedback events appended in one transaction.
    pub max_batch: usize,
    /// The longest a batch waits for more events after the previous commit started.
    pub batch_wait: Duration,
}

/// What a write returns: its output, and the changes the serving path must apply once the
/// transaction has committed.
pub type Applied<T> = (T, Vec<Change>);

/// One write, run in a transaction of its own.
#[async_trait]
pub trait WriteJob: Send + Sync {
    /// What the caller gets once the transaction has committed.
    type Output: Send;
    /// What the write does, for errors: "recording a gate run".
    const OPERATION: &'static str;
    /// Runs the write inside the open transaction.
    async fn apply(&self, conn: &mut PgConnection) -> Result<Applied<Self::Output>, StoreError>;
}

/// PostgreSQL behind the [`Store`](crate::store::Store) interface.
pub struct PostgresStore {
    pool: PgPool,
    sink: Arc<dyn ChangeSink>,
    /// Held from a write's commit until its changes are applied, so they are applied in
    /// commit order.
    applying: tokio::sync::Mutex<()>,
    feedback: feedback::writer::WriterHandle,
    /// Woken when another process may have logged a change.
    changed: Arc<tokio::sync::Notify>,
    /// Ends the change listener when the store closes or is dropped.
    stop_listening: tokio_util::sync::CancellationToken,
}

impl Drop for PostgresStore {
    fn drop(&mut self) {
        self.stop_listening.cancel();
    }
}

impl PostgresStore {
    /// Connects, migrates and starts the feedback writer. Returns the store and the writer
    /// task, which ends once the store is dropped and the queue is committed.
    pub async fn open(
        settings: &PostgresSettings,
        sink: Arc<dyn ChangeSink>,
        on_batch: Arc<dyn Fn(usize) + Send + Sync>,
    ) -> Result<(Self, tokio::task::JoinHandle<()>), StoreError> {
        migrate(&settings.url).await?;
        let pool = connection::pool(&settings.url, settings.pool_size).await?;
        let (feedback, task) = feedback::writer::spawn(
            pool.clone(),
            settings.max_batch.max(1),
            crate::store::commit_window::CommitWindow::new(settings.batch_wait),
            on_batch,
        );
        let changed = Arc::new(tokio::sync::Notify::new());
        let stop_listening = tokio_util::sync::CancellationToken::new();
        changes::listen(pool.clone(), Arc::clone(&changed), stop_listening.clone());
        let store = Self {
            pool,
            sink,
            applying: tokio::sync::Mutex::new(()),
            feedback,
            changed,
            stop_listening,
        };
        Ok((store, task))
    }

    /// Runs `job` in a transaction of its own; its output once committed, after its changes
    /// reached the sink.
    async fn write<J: WriteJob>(&self, job: J) -> Result<J::Output, StoreError> {
        let mut tx = self.pool.begin().await.during(J::OPERATION)?;
        let (output, changes) = job.apply(&mut tx).await.during(J::OPERATION)?;
        changes::log(&mut tx, &changes)
            .await
            .during("logging a change")?;
        let _applying = self.applying.lock().await;
        tx.commit().await.during(J::OPERATION)?;
        for change in &changes {
            self.sink.apply(change);
        }
        Ok(output)
    }
}
