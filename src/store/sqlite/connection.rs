//! Opening the database: connection settings, the embedded migrations, the connections of
//! one-shot commands, online backup; and [`Database`] for the store.

use std::str::FromStr;
use std::time::Duration;

use async_trait::async_trait;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqliteSynchronous};
use sqlx::{ConnectOptions, Connection, Row, SqliteConnection};

use super::SqliteStore;
use super::group_commit::{Applied, WriteJob};
use super::worker_lock;
use crate::store::database::{Readiness, WorkerLock};
use crate::store::error::During;
use crate::store::open::ExistingError;
use crate::store::{Database, StoreError};

/// The migrations, embedded in the binary.
pub static MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("./migrations/sqlite");

/// The settings every connection shares.
pub(super) fn options(url: &str) -> Result<SqliteConnectOptions, StoreError> {
    Ok(SqliteConnectOptions::from_str(url)
        .during("reading the database url")?
        .create_if_missing(true)
        .journal_mode(SqliteJournalMode::Wal)
        .synchronous(SqliteSynchronous::Full)
        .busy_timeout(Duration::from_secs(5))
        .foreign_keys(true))
}

/// The writer checkpoints the WAL into the database once it holds this many pages (≈40 MiB)
/// instead of SQLite's 1 000. A checkpoint copies each page once however often the WAL holds
/// it, and feedback for many users dirties pages all over the indexes, so fewer, larger
/// checkpoints write less.
const WRITER_CHECKPOINT_PAGES: u32 = 10_000;

/// The group-commit writer's connection settings on top of `options`.
pub(super) fn writer_options(options: SqliteConnectOptions) -> SqliteConnectOptions {
    options
        .pragma("wal_autocheckpoint", WRITER_CHECKPOINT_PAGES.to_string())
        // The feedback run's scratch table (`temp.run_start`) stays in memory.
        .pragma("temp_store", "memory")
}

/// Applies the migrations to the database at `url` (creating it) and returns the SQLite
/// version; what `tactician migrate` runs.
pub async fn migrate(url: &str) -> Result<String, StoreError> {
    let mut conn = options(url)?
        .connect()
        .await
        .during("opening the database")?;
    MIGRATOR
        .run_direct(None, &mut conn, false)
        .await
        .map_err(sqlx::Error::from)
        .during("migrating the database")?;
    let version: String = sqlx::query("SELECT sqlite_version()")
        .fetch_one(&mut conn)
        .await?
        .try_get(0)?;
    // Closed, not dropped: a dropped connection is closed later, on sqlx's own thread, and a
    // process that exits first leaves the WAL behind. The last close folds it into the file.
    conn.close().await.during("closing the database")?;
    Ok(version)
}

/// A connection of its own to the database at `url`, created and migrated if need be.
#[cfg(test)]
pub(super) async fn direct_connection(url: &str) -> Result<SqliteConnection, StoreError> {
    migrate(url).await?;
    options(url)?.connect().await.during("opening the database")
}

/// A connection to the existing database at `url`, whose migrations are exactly this
/// binary's; nothing is created or migrated.
pub async fn open_existing(url: &str) -> Result<SqliteConnection, ExistingError> {
    let options = options(url)?.create_if_missing(false);
    let file = options.get_filename();
    if file.as_os_str().is_empty() || !file.exists() {
        return Err(ExistingError::Missing(url.to_string()));
    }
    let mut conn = options.connect().await.during("opening the database")?;
    let applied: Vec<(i64, Vec<u8>)> = sqlx::query_as(
        "SELECT version, checksum FROM _sqlx_migrations WHERE success = 1 ORDER BY version",
    )
    .fetch_all(&mut conn)
    .await
    .unwrap_or_default();
    if let Err(e) = ExistingError::unless_migrated(url, &MIGRATOR, applied) {
        conn.close().await.during("closing the database")?;
        return Err(e);
    }
    Ok(conn)
}

/// Writes a consistent online copy of the existing database at `url` to `target`
/// (`VACUUM INTO`), safe while the service runs. SQLite refuses a target that exists.
pub async fn backup(url: &str, target: &str) -> Result<(), ExistingError> {
    let mut conn = open_existing(url).await?;
    sqlx::query("VACUUM INTO ?")
        .bind(target)
        .execute(&mut conn)
        .await
        .during("copying the database")?;
    conn.close().await.during("closing the database")?;
    Ok(())
}

/// Creates the decision secret if there is none, and reads the kept one.
struct DecisionSecret(Vec<u8>);

#[async_trait]
impl WriteJob for DecisionSecret {
    type Output = Vec<u8>;
    const OPERATION: &'static str = "keeping the decision secret";

    async fn apply(&self, conn: &mut SqliteConnection) -> Result<Applied<Vec<u8>>, StoreError> {
        sqlx::query(
            "INSERT INTO meta (key, value) VALUES ('decision_secret', ?)
             ON CONFLICT (key) DO NOTHING",
        )
        .bind(&self.0)
        .execute(&mut *conn)
        .await?;
        let row = sqlx::query("SELECT value FROM meta WHERE key = 'decision_secret'")
            .fetch_one(&mut *conn)
            .await?;
        Ok((row.try_get(0)?, Vec::new()))
    }
}

#[async_trait]
impl Database for SqliteStore {
    async fn close(&self) {
        // The writer's connection stays open until the store is dropped, so it closes last,
        // and that last close folds the WAL into the database file.
        self.pool.close().await;
    }

    async fn readiness(&self) -> Result<Readiness, StoreError> {
        let row = sqlx::query(
            "SELECT sqlite_version(), (SELECT COUNT(*) FROM _sqlx_migrations WHERE success = 1)",
        )
        .fetch_one(&self.pool)
        .await
        .during("checking readiness")?;
        Ok(Readiness {
            engine: "sqlite",
            version: row.try_get(0)?,
            migrations_applied: row.try_get(1)?,
            migrations_expected: MIGRATOR.iter().count() as i64,
        })
    }

    async fn decision_secret(&self) -> Result<Vec<u8>, StoreError> {
        let mut fresh = vec![0u8; 32];
        getrandom::fill(&mut fresh).map_err(StoreError::Randomness)?;
        self.write(DecisionSecret(fresh)).await
    }

    async fn lock_worker(&self) -> Result<Option<WorkerLock>, StoreError> {
        // SQLite's own name for the file (absolute, empty in memory), whatever the URL said.
        let file: String =
            sqlx::query_scalar("SELECT file FROM pragma_database_list WHERE name = 'main'")
                .fetch_one(&self.pool)
                .await
                .during("locating the database file")?;
        worker_lock::try_lock(&file)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::sqlite::test_support::{store_at, temp_store};

    /// The worker lock goes by the file SQLite opened, however the URL names it (SQLite
    /// resolves symbolic links): a second store on the same database waits for the first to
    /// let go.
    #[cfg(unix)]
    #[tokio::test]
    async fn two_stores_on_one_database_share_one_worker_lock() {
        let dir = tempfile::tempdir().unwrap();
        let (first, _w1) = temp_store(&dir).await;
        let link = dir.path().join("link.db");
        std::os::unix::fs::symlink(dir.path().join("t.db"), &link).unwrap();
        let (second, _w2) = store_at(&format!("sqlite://{}", link.display())).await;
        let held = first.lock_worker().await.unwrap().expect("free at first");
        assert!(second.lock_worker().await.unwrap().is_none());
        let other_dir = tempfile::tempdir().unwrap();
        let (other, _w3) = temp_store(&other_dir).await;
        assert!(other.lock_worker().await.unwrap().is_some());
        drop(held);
        assert!(second.lock_worker().await.unwrap().is_some());
    }
}
