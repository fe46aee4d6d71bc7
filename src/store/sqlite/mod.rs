//! The embedded SQLite implementation of [`Store`](crate::store::Store), one module per
//! capability, as the interface is:
//!
//! - [`connection`]: opening, migrating and backing up the database; [`crate::store::Database`].
//! - `feedback`: the feedback log (its append run in `feedback/append.rs`).
//! - `models`, `users`, `population`, `demonstrations`, [`tokens`]: the other capabilities,
//!   each with its SQL, its write jobs and its tests.
//! - `group_commit`: the single writer that runs every write job (its batches close by
//!   [`crate::store::commit_window`]).
//! - `worker_lock`: one worker per database file.
//!
//! WAL mode so readers never block the writer; `synchronous=FULL` so a commit is on disk
//! before a request is answered; a busy timeout for other processes (backups, the CLI); and
//! foreign keys on so erasure cascades. Reads use a small pool; all writes go through the
//! group-commit writer.

mod changes;
pub mod connection;
mod demonstrations;
mod exploration;
mod feedback;
mod fleet;
mod group_commit;
mod leases;
mod models;
mod population;

#[cfg(test)]
pub mod test_support;
pub mod tokens;
mod users;
mod worker_lock;

use std::sync::Arc;
use std::time::Duration;

use sqlx::ConnectOptions;
use sqlx::sqlite::{SqlitePool, SqlitePoolOptions};

pub use connection::{backup, migrate, open_existing};

use crate::store::{ChangeSink, StoreError};
use group_commit::{WriteJob, WriterHandle};

/// How to open the database.
#[derive(Debug, Clone)]
pub struct SqliteSettings {
    /// `sqlite://path` (created when missing).
    pub url: String,
    /// Most write requests committed in one transaction.
    pub max_batch: usize,
    /// Reader connections.
    pub readers: u32,
    /// The longest a batch waits for more writes after the previous commit started.
    pub batch_wait: Duration,
}

/// SQLite behind the [`Store`](crate::store::Store) interface.
pub struct SqliteStore {
    pool: SqlitePool,
    writer: WriterHandle,
}

impl SqliteStore {
    /// Opens (creating and migrating) the database and starts the writer. Returns the store
    /// and the writer task, which ends once the store is dropped and the queue is committed.
    pub async fn open(
        settings: &SqliteSettings,
        sink: Arc<dyn ChangeSink>,
        on_batch: Arc<dyn Fn(usize) + Send + Sync>,
    ) -> Result<(Self, tokio::task::JoinHandle<()>), StoreError> {
        migrate(&settings.url).await?;
        let opts = connection::options(&settings.url)?;
        let conn = connection::writer_options(opts.clone()).connect().await?;
        let pool = SqlitePoolOptions::new()
            .max_connections(settings.readers.max(1))
            .connect_with(opts)
            .await?;
        let (writer, task) = group_commit::spawn(
            conn,
            sink,
            settings.max_batch.max(1),
            crate::store::commit_window::CommitWindow::new(settings.batch_wait),
            on_batch,
        );
        Ok((Self { pool, writer }, task))
    }

    /// Runs `job` in the writer's next batch; its output once the batch has committed.
    async fn write<J: WriteJob>(&self, job: J) -> Result<J::Output, StoreError> {
        self.writer.submit(job).await
    }
}
