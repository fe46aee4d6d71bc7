//! The feedback log in SQLite: the `feedback` table, whose rowid (`seq`) is the log's order,
//! and the retrain watermark in `meta`. A stored event is its user's retrain mark
//! (migration 0004): the worker finds untrained events by comparing seqs with each user's
//! `trained_through`.

pub(super) mod append;
#[cfg(test)]
mod tests;

use async_trait::async_trait;
use sqlx::{Row, SqliteConnection};

use super::SqliteStore;
use super::group_commit::{Applied, WriteJob};
use crate::domain::ids::{EventId, UserId};
use crate::store::error::During;
use crate::store::feedback::{
    LogRead, NewFeedback, RetrainJob, StoredFeedback, TrainingData, UntrainedEvent,
};
use crate::store::rows;
use crate::store::{Appended, FeedbackLog, StoreError};

/// The untrained events in a range of the log: a walk of the feedback table's rowids, with
/// one key lookup in `users` and `user_state` for each. An event at or below its user's
/// `trained_through` was covered by a gate run (or an import with a model) and is skipped.
pub(super) const UNTRAINED_SQL: &str = "SELECT f.seq, f.user_id, u.incarnation, f.received_at
         FROM feedback f JOIN users u USING (user_id) LEFT JOIN user_state s USING (user_id)
         WHERE f.seq > ?1 AND f.seq <= ?2 AND f.seq > COALESCE(s.trained_through, 0)
         ORDER BY f.seq";

/// Users with an event above their `trained_through`; only the log above the watermark can
/// hold one. MATERIALIZED keeps SQLite from counting the distinct users by walking the whole
/// `(user_id, event_id)` index.
pub(super) const PENDING_SQL: &str = "WITH untrained(user_id) AS MATERIALIZED (SELECT f.user_id
             FROM feedback f LEFT JOIN user_state s USING (user_id)
             WHERE f.seq > (SELECT value FROM meta WHERE key = 'retrain_watermark')
               AND f.seq > COALESCE(s.trained_through, 0))
         SELECT COUNT(DISTINCT user_id) FROM untrained";

/// Moves the retrain watermark up to a seq, never down.
struct AdvanceWatermark(i64);

#[async_trait]
impl WriteJob for AdvanceWatermark {
    type Output = ();
    const OPERATION: &'static str = "advancing the retrain watermark";

    async fn apply(&self, conn: &mut SqliteConnection) -> Result<Applied<()>, StoreError> {
        sqlx::query(
            "INSERT INTO meta (key, value) VALUES ('retrain_watermark', ?)
             ON CONFLICT (key) DO UPDATE SET value = MAX(value, excluded.value)",
        )
        .bind(self.0)
        .execute(&mut *conn)
        .await?;
        Ok(((), Vec::new()))
    }
}

#[async_trait]
impl FeedbackLog for SqliteStore {
    async fn append_feedback(
        &self,
        f: NewFeedback,
    ) -> Result<Appended<StoredFeedback>, StoreError> {
        self.writer.append_feedback(f).await
    }

    async fn untrained_feedback(&self, after: i64, span: i64) -> Result<LogRead, StoreError> {
        let read = async {
            // One snapshot for the log's end and the range read, so nothing between is missed.
            let mut tx = self.pool.begin().await?;
            let newest: i64 = sqlx::query("SELECT COALESCE(MAX(seq), 0) FROM feedback")
                .fetch_one(&mut *tx)
                .await?
                .try_get(0)?;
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
                    seq: row.try_get("seq")?,
                    user_id: rows::user_id(row, "user_id")?,
                    incarnation: row.try_get("incarnation")?,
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
            let mut tx = self.pool.begin().await?;
            let alive = sqlx::query("SELECT 1 FROM users WHERE user_id = ? AND incarnation = ?")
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
                 FROM feedback WHERE user_id = ? AND seq <= ? ORDER BY seq",
            )
            .bind(job.user_id.as_str())
            .bind(job.covered_seq)
            .fetch_all(&mut *tx)
            .await?;
            let state = sqlx::query(
                "SELECT s.span, v.policy, v.report FROM user_state s
                 LEFT JOIN model_versions v ON v.user_id = s.user_id AND v.version = s.active_version
                 WHERE s.user_id = ?",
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
             FROM feedback WHERE user_id = ? AND event_id = ?",
        )
        .bind(user.as_str())
        .bind(event_id.as_str())
        .fetch_optional(&self.pool)
        .await
        .during("reading a feedback event")?;
        row.map(|r| Ok((rows::stored_feedback(&r)?, r.try_get("fingerprint")?)))
            .transpose()
    }

    async fn recent_feedback(
        &self,
        user: &UserId,
        limit: u32,
    ) -> Result<Vec<StoredFeedback>, StoreError> {
        let query = format!(
            "SELECT {} FROM feedback WHERE user_id = ? ORDER BY seq DESC LIMIT ?",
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
