//! The change log in SQLite (migration 0008): written by the group-commit writer in the
//! transaction of each job's changes, so its seqs follow commit order (one writer at a time
//! per database file, whichever process).

use std::time::Duration;

use async_trait::async_trait;
use sqlx::SqliteConnection;

use super::SqliteStore;
use super::group_commit::{Applied, WriteJob};
use crate::domain::timestamp::Timestamp;
use crate::store::changes::{ChangeFeed, ChangeKind, ChangeRead};
use crate::store::error::During;
use crate::store::{Change, StoreError};

/// Logs `changes` in the open transaction. An erasure first deletes the user's earlier
/// rows, so the log keeps the id of an erased user in that one row alone.
pub(super) async fn log(
    conn: &mut SqliteConnection,
    changes: &[Change],
) -> Result<(), sqlx::Error> {
    let now = Timestamp::unix_ms_now();
    for change in changes {
        let logged = ChangeKind::of(change);
        let (kind, user, version) = logged.columns();
        if kind == "erased" {
            sqlx::query("DELETE FROM change_log WHERE user_id = ?")
                .bind(user)
                .execute(&mut *conn)
                .await?;
        }
        sqlx::query("INSERT INTO change_log (kind, user_id, version, at_ms) VALUES (?, ?, ?, ?)")
            .bind(kind)
            .bind(user)
            .bind(version)
            .bind(now)
            .execute(&mut *conn)
            .await?;
    }
    Ok(())
}

/// Deletes the changes logged before a time.
struct ForgetChanges(i64);

#[async_trait]
impl WriteJob for ForgetChanges {
    type Output = ();
    const OPERATION: &'static str = "forgetting old changes";

    async fn apply(&self, conn: &mut SqliteConnection) -> Result<Applied<()>, StoreError> {
        sqlx::query("DELETE FROM change_log WHERE at_ms < ?")
            .bind(self.0)
            .execute(&mut *conn)
            .await?;
        Ok(((), Vec::new()))
    }
}

#[async_trait]
impl ChangeFeed for SqliteStore {
    async fn changes_since(&self, after: i64, limit: u32) -> Result<ChangeRead, StoreError> {
        let read = async {
            let mut tx = self.pool.begin().await?;
            let bounds = sqlx::query(
                "SELECT COALESCE((SELECT seq FROM sqlite_sequence WHERE name = 'change_log'), 0)
                        AS newest,
                        COALESCE((SELECT MIN(seq) FROM change_log), 0) AS oldest",
            )
            .fetch_one(&mut *tx)
            .await?;
            let rows = sqlx::query(
                "SELECT seq, kind, user_id, version FROM change_log WHERE seq > ?
                 ORDER BY seq LIMIT ?",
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
        // SQLite has no notifications: the next poll finds the changes.
        tokio::time::sleep(timeout).await;
    }

    async fn forget_changes(&self, before_ms: i64) -> Result<(), StoreError> {
        self.write(ForgetChanges(before_ms)).await
    }
}
