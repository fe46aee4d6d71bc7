//! The feedback log in PostgreSQL: the `feedback` table, whose identity column (`seq`) is
//! the log's order, and the retrain watermark in `meta`. A stored event is its user's
//! retrain mark, as on SQLite: the worker finds untrained events by comparing seqs with each
//! user's `trained_through`.
//!
//! Identity values are drawn when rows are inserted, not when they commit, so two appending
//! transactions could commit their seqs out of order and a read of the log above a seq could
//! pass an event that commits later. Every append takes the append lock first
//! ([`APPEND_LOCK_KEY`](super::APPEND_LOCK_KEY)), which it holds until its commit, so seqs
//! become visible in order: a reader that sees seq n sees every seq below it that committed.

mod append;
pub(super) mod writer;

use async_trait::async_trait;
use sqlx::postgres::PgConnection;

use super::{Applied, PostgresStore, WriteJob};
use crate::domain::ids::{EventId, UserId};
use crate::store::error::During;
use crate::store::feedback::{
    LogRead, NewFeedback, RetrainJob, StoredFeedback, TrainingData, UntrainedEvent,
};
use crate::store::rows::{self, Columns};
use crate::store::{Appended, FeedbackLog, StoreError};

/// The untrained events in a range of the log, see the SQLite store's query of that name.
const UNTRAINED_SQL: &str = "SELECT f.seq, f.user_id, u.incarnation, f.received_at
         FROM feedback f JOIN users u USING (user_id) LEFT JOIN user_state s USING (user_id)
         WHERE f.seq > $1 AND f.seq <= $2 AND f.seq > COALESCE(s.trained_through, 0)
         ORDER BY f.seq";

/// Users with an event above their `trained_through`; only the log above the watermark can
/// hold one.
const PENDING_SQL: &str = "SELECT COUNT(DISTINCT f.user_id)
         FROM feedback f LEFT JOIN user_state s USING (user_id)
         WHERE f.seq > (SELECT value FROM meta WHERE key = 'retrain_watermark')
           AND f.seq > COALESCE(s.trained_through, 0)";

/// Moves the retrain watermark up to a seq, never down.
struct AdvanceWatermark(i64);

#[async_trait]
impl WriteJob for AdvanceWatermark {
    type Output = ();
    const OPERATION: &'static str = "advancing the retrain watermark";

    async fn apply(&self, conn: &mut PgConnection) -> Result<Applied<()>, StoreError> {
        sqlx::query(
            "INSERT INTO meta (key, value) VALUES ('retrain_watermark', $1)
             ON CONFLICT (key) DO UPDATE SET value = GREATEST(meta.value, excluded.value)",
        )
        .bind(self.0)
        .execute(&mut *conn)
        .await?;
        Ok(((), Vec::new()))
    }
}

/// Starts a read-only transaction with one snapshot for all its statements.
async fn snapshot(
    store: &PostgresStore,
) -> Result<sqlx::Transaction<'static, sqlx::Postgres>, sqlx::Error> {
    let mut tx = store.pool.begin().await?;
    sqlx::query("SET TRANSACTION ISOLATION LEVEL REPEATABLE READ, READ ONLY")
        .execute(&mut *tx)
        .await?;
    Ok(tx)
}

#[async_trait]
impl FeedbackLog for PostgresStore {
    async fn append_feedback(
        &self,
        f: NewFeedback,
    ) -> Result<Appended<StoredFeedback>, StoreError> {
        self.feedback.append(f).await
    }

    async fn untrained_feedback(&self, after: i64, span: i64) -> Result<LogRead, StoreError> {
        let read = async {
            let mut tx = snapshot(self).await?;
            let newest: i64 = sqlx::query_scalar("SELECT COALESCE(MAX(seq), 0) FROM feedback")
                .fetch_one(&mut *tx)
                .await?;
            let read_through = newest.min(after.saturating_add(span.max(1)));
            let rows = sqlx::query(UNTRAINED_SQL)
                .bind(after)
                .bind(read_through)
                .fetch_all(&mut *tx)
                .await?;
            tx.commit().await?;
            Ok::<_, sqlx::Error>((newest, read_through, rows))
        };
        let (newest, read_through, rows) = read.await.during("reading the feedback log")?;
        let events = rows
            .iter()
            .map(|row| {
                Ok(UntrainedEvent {
                    seq: row.int("seq")?,
                    user_id: rows::user_id(row, "user_id")?,
                    incarnation: row.int("incarnation")?,
                    received_ms: rows::timestamp(row, "received_at")?.unix_ms(),
                })
            })
            .collect::<Result<_, StoreError>>()?;
        Ok(LogRead {
            events,
            read_through: read_through.max(after),
            more: newest > read_through,
        })
    }

    async fn retrain_watermark(&self) -> Result<i64, StoreError> {
        let value: Option<i64> =
            sqlx::query_scalar("SELECT value FROM meta WHERE key = 'retrain_watermark'")
                .fetch_optional(&self.pool)
                .await
                .during("reading the retrain watermark")?;
        Ok(value.unwrap_or(0))
    }

    async fn advance_retrain_watermark(&self, seq: i64) -> Result<(), StoreError> {
        self.write(AdvanceWatermark(seq)).await
    }

    async fn training_data(&self, job: &RetrainJob) -> Result<Option<TrainingData>, StoreError> {
        let read = async {
            let mut tx = snapshot(self).await?;
            let alive = sqlx::query("SELECT 1 FROM users WHERE user_id = $1 AND incarnation = $2")
                .bind(job.user_id.as_str())
                .bind(job.incarnation)
                .fetch_optional(&mut *tx)
                .await?
                .is_some();
            if !alive {
                return Ok(None);
            }
            let rows = sqlx::query(
                "SELECT event_id, front_gap_m, rear_gap_m, rear_speed_kph, action, reward,
                        logged_propensity, occurred_at
                 FROM feedback WHERE user_id = $1 AND seq <= $2 ORDER BY seq",
            )
            .bind(job.user_id.as_str())
            .bind(job.covered_seq)
            .fetch_all(&mut *tx)
            .await?;
            let state = sqlx::query(
                "SELECT s.span, v.policy, v.report FROM user_state s
                 LEFT JOIN model_versions v ON v.user_id = s.user_id AND v.version = s.active_version
                 WHERE s.user_id = $1",
            )
            .bind(job.user_id.as_str())
            .fetch_optional(&mut *tx)
            .await?;
            tx.commit().await?;
            Ok::<_, sqlx::Error>(Some((rows, state)))
        };
        let Some((rows, state)) = read.await.during("reading a user's training data")? else {
            return Ok(None);
        };
        rows::training_data(&rows, state.as_ref()).map(Some)
    }

    async fn stored_feedback(
        &self,
        user: &UserId,
        event_id: &EventId,
    ) -> Result<Option<(StoredFeedback, Vec<u8>)>, StoreError> {
        let row = sqlx::query(
            "SELECT event_id, user_id, decision_id, front_gap_m, rear_gap_m, rear_speed_kph,
                    action, reward, propensity, policy_source, model_version, occurred_at,
                    received_at, fingerprint
             FROM feedback WHERE user_id = $1 AND event_id = $2",
        )
        .bind(user.as_str())
        .bind(event_id.as_str())
        .fetch_optional(&self.pool)
        .await
        .during("reading a feedback event")?;
        row.map(|r| Ok((rows::stored_feedback(&r)?, r.bytes("fingerprint")?)))
            .transpose()
    }

    async fn recent_feedback(
        &self,
        user: &UserId,
        limit: u32,
    ) -> Result<Vec<StoredFeedback>, StoreError> {
        let query = format!(
            "SELECT {} FROM feedback WHERE user_id = $1 ORDER BY seq DESC LIMIT $2",
            rows::STORED_FEEDBACK_COLUMNS
        );
        let rows = sqlx::query(sqlx::AssertSqlSafe(query))
            .bind(user.as_str())
            .bind(i64::from(limit))
            .fetch_all(&self.pool)
            .await
            .during("reading a user's feedback")?;
        rows.iter().map(rows::stored_feedback).collect()
    }

    async fn pending_retrains(&self) -> Result<i64, StoreError> {
        sqlx::query_scalar(PENDING_SQL)
            .fetch_one(&self.pool)
            .await
            .during("counting waiting users")
    }
}
