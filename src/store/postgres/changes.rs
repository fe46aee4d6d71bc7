//! The change log in PostgreSQL (migration 0008). Seqs come from meta's `change_seq`, whose
//! row a transaction holds from its increment to its commit, so they commit in order; each
//! logging transaction also notifies `tactician_changes`, a hint that lets other processes
//! poll at once (`LISTEN`, which a listener task keeps across reconnects).

use std::sync::Arc;
use std::time::Duration;

use async_trait::async_trait;
use sqlx::PgConnection;
use sqlx::postgres::{PgListener, PgPool};
use tokio::sync::Notify;
use tokio_util::sync::CancellationToken;

use super::{Applied, PostgresStore, WriteJob};
use crate::domain::timestamp::Timestamp;
use crate::store::changes::{ChangeFeed, ChangeKind, ChangeRead};
use crate::store::error::During;
use crate::store::{Change, StoreError};

/// The notification channel.
const CHANNEL: &str = "tactician_changes";

/// Logs `changes` in the open transaction, as late in it as possible: the counter's row is
/// held from here to the commit, and every other logging transaction waits for it.
pub(super) async fn log(conn: &mut PgConnection, changes: &[Change]) -> Result<(), sqlx::Error> {
    if changes.is_empty() {
        return Ok(());
    }
    let count = i64::try_from(changes.len()).unwrap_or(i64::MAX);
    let last: i64 = sqlx::query_scalar(
        "UPDATE meta SET value = value + $1 WHERE key = 'change_seq' RETURNING value",
    )
    .bind(count)
    .fetch_one(&mut *conn)
    .await?;
    let now = Timestamp::unix_ms_now();
    for (seq, change) in (last - count + 1..).zip(changes) {
        let logged = ChangeKind::of(change);
        let (kind, user, version) = logged.columns();
        if kind == "erased" {
            // The erased user's id stays in this one row alone.
            sqlx::query("DELETE FROM change_log WHERE user_id = $1")
                .bind(user)
                .execute(&mut *conn)
                .await?;
        }
        sqlx::query(
            "INSERT INTO change_log (seq, kind, user_id, version, at_ms) VALUES ($1, $2, $3, $4, $5)",
        )
        .bind(seq)
        .bind(kind)
        .bind(user)
        .bind(version)
        .bind(now)
        .execute(&mut *conn)
        .await?;
    }
    sqlx::query("SELECT pg_notify($1, '')")
        .bind(CHANNEL)
        .execute(&mut *conn)
        .await?;
    Ok(())
}

/// Listens on the channel until `stop`, waking `notify` on every notification and after
/// every reconnect (notifications sent while disconnected are lost, so the reader polls in
/// full then).
pub(super) fn listen(pool: PgPool, notify: Arc<Notify>, stop: CancellationToken) {
    tokio::spawn(async move {
        let mut listener = loop {
            let connected = async {
                let mut l = PgListener::connect_with(&pool).await?;
                l.listen(CHANNEL).await?;
                Ok::<_, sqlx::Error>(l)
            };
            tokio::select! {
                () = stop.cancelled() => return,
                l = connected => match l {
                    Ok(l) => break l,
                    Err(sqlx::Error::PoolClosed) => return,
                    Err(e) => tracing::warn!(error = %e, "cannot listen for changes; polling only"),
                },
            }
            tokio::select! {
                () = stop.cancelled() => return,
                () = tokio::time::sleep(Duration::from_secs(1)) => {}
            }
        };
        loop {
            tokio::select! {
                () = stop.cancelled() => return,
                received = listener.try_recv() => {
                    match received {
                        // A notification, or a lost connection that the next call re-opens.
                        Ok(_) => notify.notify_one(),
                        Err(sqlx::Error::PoolClosed) => return,
                        Err(e) => {
                            tracing::warn!(error = %e, "listening for changes failed; retrying");
                            notify.notify_one();
                            tokio::select! {
                                () = stop.cancelled() => return,
                                () = tokio::time::sleep(Duration::from_secs(1)) => {}
                            }
                        }
                    }
                }
            }
        }
    });
}

/// Deletes the changes logged before a time.
struct ForgetChanges(i64);

#[async_trait]
impl WriteJob for ForgetChanges {
    type Output = ();
    const OPERATION: &'static str = "forgetting old changes";

    async fn apply(&self, conn: &mut PgConnection) -> Result<Applied<()>, StoreError> {
        sqlx::query("DELETE FROM change_log WHERE at_ms < $1")
            .bind(self.0)
            .execute(&mut *conn)
            .await?;
        Ok(((), Vec::new()))
    }
}

#[async_trait]
impl ChangeFeed for PostgresStore {
    async fn changes_since(&self, after: i64, limit: u32) -> Result<ChangeRead, StoreError> {
        let read = async {
            let mut tx = self.pool.begin().await?;
            sqlx::query("SET TRANSACTION ISOLATION LEVEL REPEATABLE READ, READ ONLY")
                .execute(&mut *tx)
                .await?;
            let bounds = sqlx::query(
                "SELECT (SELECT value FROM meta WHERE key = 'change_seq') AS newest,
                        COALESCE((SELECT MIN(seq) FROM change_log), 0) AS oldest",
            )
            .fetch_one(&mut *tx)
            .await?;
            let rows = sqlx::query(
                "SELECT seq, kind, user_id, version FROM change_log WHERE seq > $1
                 ORDER BY seq LIMIT $2",
            )
            .bind(after)
            .bind(i64::from(limit))
            .fetch_all(&mut *tx)
            .await?;
            tx.commit().await?;
            Ok::<_, sqlx::Error>((bounds, rows))
        };
        let (bounds, rows) = read.await.during("reading the change log")?;
        crate::store::changes::read_of(&bounds, &rows)
    }

    async fn wait_for_changes(&self, timeout: Duration) {
        let _ = tokio::time::timeout(timeout, self.changed.notified()).await;
    }

    async fn forget_changes(&self, before_ms: i64) -> Result<(), StoreError> {
        self.write(ForgetChanges(before_ms)).await
    }
}
