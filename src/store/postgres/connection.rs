//! Connecting to PostgreSQL: the pool, the embedded migrations, and [`Database`] for the
//! store (readiness, the decision secret shared by every process).

use std::str::FromStr;
use std::time::Duration;

use async_trait::async_trait;
use sqlx::postgres::{PgConnectOptions, PgConnection, PgPool, PgPoolOptions};
use sqlx::{ConnectOptions, Connection};

use super::{Applied, PostgresStore, WriteJob};
use crate::store::database::{Readiness, WorkerLock};
use crate::store::error::During;
use crate::store::open::ExistingError;
use crate::store::{Database, StoreError};

/// The migrations, embedded in the binary; numbered as SQLite's.
pub static MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("./migrations/postgres");

/// The settings every connection shares: the URL's, with commits durable before they are
/// acknowledged whatever the server's default (`synchronous_commit`).
pub(super) fn options(url: &str) -> Result<PgConnectOptions, StoreError> {
    Ok(PgConnectOptions::from_str(url)
        .during("reading the database url")?
        .options([("synchronous_commit", "on")])
        .application_name("tactician"))
}

/// The pool of `size` connections the store reads and writes through.
pub(super) async fn pool(url: &str, size: u32) -> Result<PgPool, StoreError> {
    PgPoolOptions::new()
        .max_connections(size.max(2))
        .acquire_timeout(Duration::from_secs(5))
        // sqlx pings every connection it takes back (and closes a broken one), so a ping on
        // every acquire too would only add a round trip to each feedback batch and read.
        .test_before_acquire(false)
        .connect_with(options(url)?)
        .await
        .during("connecting to the database")
}

/// Applies the migrations to the database at `url` and returns the server's version; what
/// `tactician migrate` runs.
pub async fn migrate(url: &str) -> Result<String, StoreError> {
    let mut conn = options(url)?
        .connect()
        .await
        .during("connecting to the database")?;
    // `run_direct` rather than `run`, whose generic connection argument makes the caller's
    // future not provably `Send`. It still takes sqlx's advisory lock around the migrations
    // (the migrator's `locking`), so processes starting together migrate one at a time.
    MIGRATOR
        .run_direct(None, &mut conn, false)
        .await
        .map_err(sqlx::Error::from)
        .during("migrating the database")?;
    let version = server_version(&mut conn).await?;
    conn.close().await.during("closing the connection")?;
    Ok(version)
}

/// Checks that the database at `url` answers and has exactly this binary's migrations, for
/// the commands that work on an existing database; nothing is created or migrated.
pub async fn check_existing(url: &str) -> Result<(), ExistingError> {
    let mut conn = options(url)?
        .connect()
        .await
        .during("connecting to the database")?;
    let applied: Vec<(i64, Vec<u8>)> = sqlx::query_as(
        "SELECT version, checksum FROM _sqlx_migrations WHERE success ORDER BY version",
    )
    .fetch_all(&mut conn)
    .await
    .unwrap_or_default();
    let checked = ExistingError::unless_migrated(url, &MIGRATOR, applied);
    conn.close().await.during("closing the connection")?;
    checked
}

async fn server_version(conn: &mut PgConnection) -> Result<String, StoreError> {
    sqlx::query_scalar("SHOW server_version")
        .fetch_one(conn)
        .await
        .during("reading the server version")
}

/// Creates the decision secret if there is none, and reads the kept one.
struct DecisionSecret(Vec<u8>);

#[async_trait]
impl WriteJob for DecisionSecret {
    type Output = Vec<u8>;
    const OPERATION: &'static str = "keeping the decision secret";

    async fn apply(&self, conn: &mut PgConnection) -> Result<Applied<Vec<u8>>, StoreError> {
        sqlx::query(
            "INSERT INTO secrets (key, value) VALUES ('decision_secret', $1)
             ON CONFLICT (key) DO NOTHING",
        )
        .bind(&self.0)
        .execute(&mut *conn)
        .await?;
        let secret = sqlx::query_scalar("SELECT value FROM secrets WHERE key = 'decision_secret'")
            .fetch_one(&mut *conn)
            .await?;
        Ok((secret, Vec::new()))
    }
}

#[async_trait]
impl Database for PostgresStore {
    async fn close(&self) {
        // The change listener holds a pooled connection until it stops: closing the pool
        // waits for every connection to come back.
        self.stop_listening.cancel();
        self.pool.close().await;
    }

    async fn readiness(&self) -> Result<Readiness, StoreError> {
        let mut conn = self.pool.acquire().await.during("checking readiness")?;
        let version = server_version(&mut conn).await?;
        let applied: i64 =
            sqlx::query_scalar("SELECT COUNT(*) FROM _sqlx_migrations WHERE success")
                .fetch_one(&mut *conn)
                .await
                .during("checking readiness")?;
        Ok(Readiness {
            engine: "postgresql",
            version,
            migrations_applied: applied,
            migrations_expected: MIGRATOR.iter().count() as i64,
        })
    }

    async fn decision_secret(&self) -> Result<Vec<u8>, StoreError> {
        let mut fresh = vec![0u8; 32];
        getrandom::fill(&mut fresh).map_err(StoreError::Randomness)?;
        self.write(DecisionSecret(fresh)).await
    }

    async fn lock_worker(&self) -> Result<Option<WorkerLock>, StoreError> {
        // Any number of workers run on PostgreSQL: they share the users through leases
        // (`leases.rs`), not one lock for the database.
        Ok(Some(WorkerLock::unshared()))
    }
}
