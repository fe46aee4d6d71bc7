//! The embedded SQLite implementation of [`Store`].
//!
//! WAL mode so readers never block the writer; `synchronous=FULL` so a commit is on disk
//! before a request is answered; a busy timeout for other processes (backups, the CLI); and
//! foreign keys on so erasure cascades. Reads use a small pool; all writes go through the
//! single group-commit writer (`writer.rs`).

mod feedback_batch;
mod rows;
#[cfg(test)]
pub mod test_support;
pub mod tokens;
mod worker_lock;
mod writer;
mod writes;

use std::str::FromStr;
use std::sync::Arc;
use std::time::Duration;

use async_trait::async_trait;
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous,
};
use sqlx::{ConnectOptions, Connection, Row};

use super::types::UserImport;
use super::types::{
    Appended, GateRecord, GateRecorded, LogRead, NewDemonstration, NewFeedback, NewToken,
    PopulationInput, PopulationRecord, PopulationRow, PopulationVersion, Readiness, RetrainJob,
    ServedPolicy, StoredDemonstration, StoredFeedback, TokenRecord, UntrainedEvent, UserModelRow,
    UserSummaryRow, VersionRow, WorkerLock,
};
use super::{ChangeSink, Store, StoreError};
use crate::domain::ids::UserId;
use crate::learn::{Demonstration, Feedback};
use writer::{Done, Op, WriterHandle};

/// The migrations, embedded in the binary.
pub static MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("./migrations");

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

/// SQLite behind the [`Store`] interface.
pub struct SqliteStore {
    pool: SqlitePool,
    writer: WriterHandle,
}

fn options(url: &str) -> Result<SqliteConnectOptions, StoreError> {
    Ok(SqliteConnectOptions::from_str(url)
        .map_err(|e| StoreError::Unavailable(format!("bad database url {url:?}: {e}")))?
        .create_if_missing(true)
        .journal_mode(SqliteJournalMode::Wal)
        .synchronous(SqliteSynchronous::Full)
        .busy_timeout(Duration::from_secs(5))
        .foreign_keys(true))
}

/// The writer checkpoints the WAL into the database once it holds this many pages (≈40 MiB)
/// instead of SQLite's 1 000. A checkpoint copies each page once however often the WAL holds
/// it, and feedback for many users dirties pages all over the indexes, so fewer, larger
/// checkpoints write less (measured: +15–20 % feedback events/s on 100 000 users).
const WRITER_CHECKPOINT_PAGES: u32 = 10_000;

/// Applies the migrations to the database at `url` (creating it) and returns the SQLite
/// version; what `tactician migrate` runs.
pub async fn migrate(url: &str) -> Result<String, StoreError> {
    let mut conn = options(url)?.connect().await?;
    MIGRATOR
        .run_direct(None, &mut conn, false)
        .await
        .map_err(|e| StoreError::Unavailable(format!("migration failed: {e}")))?;
    let version: String = sqlx::query("SELECT sqlite_version()")
        .fetch_one(&mut conn)
        .await?
        .try_get(0)?;
    // Closed, not dropped: a dropped connection is closed later, on sqlx's own thread, and a
    // process that exits first leaves the WAL behind. The last close folds it into the file.
    conn.close().await?;
    Ok(version)
}

/// A migrated connection of its own, for commands that run beside a live server
/// (`tactician token`, `tactician backup`).
pub async fn direct_connection(url: &str) -> Result<sqlx::SqliteConnection, StoreError> {
    migrate(url).await?;
    Ok(options(url)?.connect().await?)
}

/// A consistent online copy of the database at `target` (`VACUUM INTO`), safe while the
/// service runs; returns the copy's size in bytes.
pub async fn backup(url: &str, target: &std::path::Path) -> Result<u64, StoreError> {
    if target.exists() {
        return Err(StoreError::Unavailable(format!(
            "{} already exists",
            target.display()
        )));
    }
    let mut conn = direct_connection(url).await?;
    let path = target
        .to_str()
        .ok_or_else(|| StoreError::Unavailable("backup path is not UTF-8".into()))?;
    sqlx::query("VACUUM INTO ?")
        .bind(path)
        .execute(&mut conn)
        .await?;
    conn.close().await?;
    let size = std::fs::metadata(target)
        .map(|m| m.len())
        .map_err(|e| StoreError::Unavailable(e.to_string()))?;
    Ok(size)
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
        let opts = options(&settings.url)?;
        let conn = opts
            .clone()
            .pragma("wal_autocheckpoint", WRITER_CHECKPOINT_PAGES.to_string())
            // The feedback run's scratch table (`temp.run_start`) stays in memory.
            .pragma("temp_store", "memory")
            .connect()
            .await?;
        let pool = SqlitePoolOptions::new()
            .max_connections(settings.readers.max(1))
            .connect_with(opts)
            .await?;
        let (writer, task) = writer::spawn(
            conn,
            sink,
            settings.max_batch.max(1),
            writer::CommitWindow::new(settings.batch_wait),
            on_batch,
        );
        Ok((Self { pool, writer }, task))
    }

    async fn write(&self, op: Op) -> Result<Done, StoreError> {
        self.writer.submit(op).await
    }
}

fn unexpected() -> StoreError {
    StoreError::Corrupt("writer answered with the wrong result kind".into())
}

/// The untrained events in a range of the log: a walk of the feedback table's rowids, with
/// one key lookup in `users` and `user_state` for each. An event at or below its user's
/// `trained_through` was covered by a gate run (or an import with a model) and is skipped.
const UNTRAINED_SQL: &str = "SELECT f.seq, f.user_id, u.incarnation, f.received_at
         FROM feedback f JOIN users u USING (user_id) LEFT JOIN user_state s USING (user_id)
         WHERE f.seq > ?1 AND f.seq <= ?2 AND f.seq > COALESCE(s.trained_through, 0)
         ORDER BY f.seq";

/// Users with an event above their `trained_through`; only the log above the watermark can
/// hold one. MATERIALIZED keeps SQLite from counting the distinct users by walking the whole
/// `(user_id, event_id)` index.
const PENDING_SQL: &str = "WITH untrained(user_id) AS MATERIALIZED (SELECT f.user_id
             FROM feedback f LEFT JOIN user_state s USING (user_id)
             WHERE f.seq > (SELECT value FROM meta WHERE key = 'retrain_watermark')
               AND f.seq > COALESCE(s.trained_through, 0))
         SELECT COUNT(DISTINCT user_id) FROM untrained";

const VERSION_COLUMNS: &str = "version, trained_at, published, verdict, reasons, feedback_events, \
     consistency_ratio, policy, report";

#[async_trait]
impl Store for SqliteStore {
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
        .await?;
        Ok(Readiness {
            sqlite_version: row.try_get(0)?,
            migrations_applied: row.try_get(1)?,
            migrations_expected: MIGRATOR.iter().count() as i64,
        })
    }

    async fn decision_secret(&self) -> Result<Vec<u8>, StoreError> {
        let mut fresh = vec![0u8; 32];
        getrandom::fill(&mut fresh)
            .map_err(|e| StoreError::Unavailable(format!("no randomness for the secret: {e}")))?;
        match self.write(Op::Secret(fresh)).await? {
            Done::Secret(s) => Ok(s),
            _ => Err(unexpected()),
        }
    }

    async fn append_feedback(
        &self,
        f: NewFeedback,
    ) -> Result<Appended<StoredFeedback>, StoreError> {
        match self.write(Op::Feedback(Box::new(f))).await? {
            Done::Feedback(a) => Ok(a),
            _ => Err(unexpected()),
        }
    }

    async fn append_demonstration(
        &self,
        d: NewDemonstration,
    ) -> Result<Appended<StoredDemonstration>, StoreError> {
        match self.write(Op::Demonstration(Box::new(d))).await? {
            Done::Demonstration(a) => Ok(a),
            _ => Err(unexpected()),
        }
    }

    async fn erase_user(&self, user: &UserId) -> Result<bool, StoreError> {
        match self.write(Op::Erase(user.clone())).await? {
            Done::Erased(b) => Ok(b),
            _ => Err(unexpected()),
        }
    }

    async fn untrained_feedback(&self, after: i64, span: i64) -> Result<LogRead, StoreError> {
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

    async fn lock_worker(&self) -> Result<Option<WorkerLock>, StoreError> {
        // SQLite's own name for the file (absolute, empty in memory), whatever the URL said.
        let file: String =
            sqlx::query_scalar("SELECT file FROM pragma_database_list WHERE name = 'main'")
                .fetch_one(&self.pool)
                .await?;
        worker_lock::try_lock(&file)
    }

    async fn retrain_watermark(&self) -> Result<i64, StoreError> {
        let row = sqlx::query("SELECT value FROM meta WHERE key = 'retrain_watermark'")
            .fetch_optional(&self.pool)
            .await?;
        Ok(row.map(|r| r.try_get(0)).transpose()?.unwrap_or(0))
    }

    async fn advance_retrain_watermark(&self, seq: i64) -> Result<(), StoreError> {
        match self.write(Op::Watermark(seq)).await? {
            Done::Unit => Ok(()),
            _ => Err(unexpected()),
        }
    }

    async fn training_data(
        &self,
        job: &RetrainJob,
    ) -> Result<Option<Vec<(String, Feedback)>>, StoreError> {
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
            "SELECT event_id, front_gap_m, rear_gap_m, rear_speed_kph, action, reward
             FROM feedback WHERE user_id = ? AND seq <= ? ORDER BY seq",
        )
        .bind(job.user_id.as_str())
        .bind(job.covered_seq)
        .fetch_all(&mut *tx)
        .await?;
        tx.commit().await?;
        let mut out = Vec::with_capacity(rows.len());
        for row in &rows {
            out.push((
                row.try_get("event_id")?,
                Feedback {
                    context: rows::context(row)?,
                    action: rows::action(row)?,
                    reward: rows::reward(row)?,
                },
            ));
        }
        Ok(Some(out))
    }

    async fn record_gate(&self, record: GateRecord) -> Result<GateRecorded, StoreError> {
        match self.write(Op::Gate(Box::new(record))).await? {
            Done::Gate(g) => Ok(g),
            _ => Err(unexpected()),
        }
    }

    async fn create_token(&self, token: NewToken) -> Result<TokenRecord, StoreError> {
        match self.write(Op::CreateToken(Box::new(token))).await? {
            Done::Token(t) => Ok(t),
            _ => Err(unexpected()),
        }
    }

    async fn revoke_token(&self, id: &str) -> Result<bool, StoreError> {
        match self.write(Op::RevokeToken(id.to_string())).await? {
            Done::Revoked(r) => Ok(r),
            _ => Err(unexpected()),
        }
    }

    async fn list_tokens(&self) -> Result<Vec<TokenRecord>, StoreError> {
        let mut conn = self.pool.acquire().await?;
        tokens::list(&mut conn).await
    }

    async fn tokens_version(&self) -> Result<i64, StoreError> {
        let mut conn = self.pool.acquire().await?;
        tokens::version(&mut conn).await
    }

    async fn import_user(&self, import: UserImport) -> Result<(), StoreError> {
        match self.write(Op::Import(Box::new(import))).await? {
            Done::Unit => Ok(()),
            _ => Err(unexpected()),
        }
    }

    async fn pending_retrains(&self) -> Result<i64, StoreError> {
        let row = sqlx::query(PENDING_SQL).fetch_one(&self.pool).await?;
        Ok(row.try_get(0)?)
    }

    async fn user_model(&self, user: &UserId) -> Result<Option<UserModelRow>, StoreError> {
        let mut tx = self.pool.begin().await?;
        let state = sqlx::query(
            "SELECT s.active_version, COALESCE(s.latest_version, 0) AS latest_version, s.verdict,
                    s.reasons, s.consistency_ratio, s.evaluated_at,
                    (SELECT COUNT(*) FROM feedback f WHERE f.user_id = u.user_id) AS feedback_events,
                    EXISTS (SELECT 1 FROM feedback f WHERE f.user_id = u.user_id
                        AND f.seq > COALESCE(s.trained_through, 0)) AS pending
             FROM users u LEFT JOIN user_state s USING (user_id) WHERE u.user_id = ?",
        )
        .bind(user.as_str())
        .fetch_optional(&mut *tx)
        .await?;
        let Some(state) = state else {
            return Ok(None);
        };
        let active_version: Option<i64> = state.try_get("active_version")?;
        let latest_version: i64 = state.try_get("latest_version")?;
        let version_query = format!(
            "SELECT {VERSION_COLUMNS} FROM model_versions WHERE user_id = ? AND version = ?"
        );
        let mut fetch = async |v: i64| -> Result<Option<VersionRow>, StoreError> {
            let row = sqlx::query(sqlx::AssertSqlSafe(version_query.clone()))
                .bind(user.as_str())
                .bind(v)
                .fetch_optional(&mut *tx)
                .await?;
            row.as_ref().map(rows::version).transpose()
        };
        let active = match active_version {
            Some(v) => fetch(v).await?,
            None => None,
        };
        let latest = if latest_version > 0 {
            fetch(latest_version).await?
        } else {
            None
        };
        let demos = sqlx::query(
            "SELECT front_gap_m, rear_gap_m, rear_speed_kph, action FROM demonstrations
             WHERE user_id = ? ORDER BY seq",
        )
        .bind(user.as_str())
        .fetch_all(&mut *tx)
        .await?;
        tx.commit().await?;
        let demonstrations = demos
            .iter()
            .map(|r| {
                Ok(Demonstration {
                    context: rows::context(r)?,
                    action: rows::action(r)?,
                })
            })
            .collect::<Result<Vec<_>, StoreError>>()?;
        Ok(Some(UserModelRow {
            feedback_events: state.try_get("feedback_events")?,
            demonstrations,
            pending_retrain: state.try_get::<i64, _>("pending")? == 1,
            gate: rows::gate_state(&state)?,
            active,
            latest,
        }))
    }

    async fn versions(
        &self,
        user: &UserId,
        before: Option<i64>,
        limit: u32,
    ) -> Result<Vec<VersionRow>, StoreError> {
        let query = format!(
            "SELECT {VERSION_COLUMNS} FROM model_versions WHERE user_id = ? AND version < ?
             ORDER BY version DESC LIMIT ?"
        );
        let rows = sqlx::query(sqlx::AssertSqlSafe(query))
            .bind(user.as_str())
            .bind(before.unwrap_or(i64::MAX))
            .bind(i64::from(limit))
            .fetch_all(&self.pool)
            .await?;
        rows.iter().map(rows::version).collect()
    }

    async fn users(
        &self,
        after: Option<&UserId>,
        limit: u32,
    ) -> Result<Vec<UserSummaryRow>, StoreError> {
        let rows = sqlx::query(
            "SELECT u.user_id, s.verdict, s.reasons, s.consistency_ratio, s.evaluated_at,
                    (SELECT COUNT(*) FROM feedback f WHERE f.user_id = u.user_id) AS feedback_events,
                    v.version, v.trained_at, v.published, v.verdict AS v_verdict, v.reasons AS v_reasons,
                    v.feedback_events AS v_events, v.consistency_ratio AS v_ratio, v.policy, v.report
             FROM users u LEFT JOIN user_state s USING (user_id)
             LEFT JOIN model_versions v ON v.user_id = u.user_id AND v.version = s.active_version
             WHERE u.user_id > ? ORDER BY u.user_id LIMIT ?",
        )
        .bind(after.map_or("", UserId::as_str))
        .bind(i64::from(limit))
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|row| {
                let active = match row.try_get::<Option<i64>, _>("version")? {
                    None => None,
                    Some(version) => {
                        let verdict: String = row.try_get("v_verdict")?;
                        Some(VersionRow {
                            version,
                            trained_at: rows::timestamp(row, "trained_at")?,
                            published: row.try_get::<i64, _>("published")? == 1,
                            verdict: rows::verdict(&verdict)?,
                            reasons: rows::json(row, "v_reasons")?,
                            feedback_events: row.try_get("v_events")?,
                            consistency_ratio: row.try_get("v_ratio")?,
                            policy: rows::policy(row)?,
                            report: rows::json(row, "report")?,
                        })
                    }
                };
                Ok(UserSummaryRow {
                    user_id: rows::user_id(row, "user_id")?,
                    feedback_events: row.try_get("feedback_events")?,
                    gate: rows::gate_state(row)?,
                    active,
                })
            })
            .collect()
    }

    async fn demonstrations(
        &self,
        users: &[UserId],
    ) -> Result<Vec<(UserId, Vec<Demonstration>)>, StoreError> {
        let ids = rows::to_json(&users.iter().map(UserId::as_str).collect::<Vec<_>>());
        let rows = sqlx::query(
            "SELECT user_id, front_gap_m, rear_gap_m, rear_speed_kph, action FROM demonstrations
             WHERE user_id IN (SELECT value FROM json_each(?)) ORDER BY user_id, seq",
        )
        .bind(ids)
        .fetch_all(&self.pool)
        .await?;
        let mut out: Vec<(UserId, Vec<Demonstration>)> =
            users.iter().map(|u| (u.clone(), Vec::new())).collect();
        for row in &rows {
            let user: String = row.try_get("user_id")?;
            if let Some((_, list)) = out.iter_mut().find(|(u, _)| u.as_str() == user) {
                list.push(Demonstration {
                    context: rows::context(row)?,
                    action: rows::action(row)?,
                });
            }
        }
        Ok(out)
    }

    async fn users_with_demonstrations(&self, limit: u32) -> Result<Vec<UserId>, StoreError> {
        let rows =
            sqlx::query("SELECT DISTINCT user_id FROM demonstrations ORDER BY user_id LIMIT ?")
                .bind(i64::from(limit))
                .fetch_all(&self.pool)
                .await?;
        rows.iter().map(|r| rows::user_id(r, 0)).collect()
    }

    async fn active_policy(&self, user: &UserId) -> Result<Option<ServedPolicy>, StoreError> {
        let row = sqlx::query(
            "SELECT v.version, v.policy FROM user_state s
             JOIN model_versions v ON v.user_id = s.user_id AND v.version = s.active_version
             WHERE s.user_id = ?",
        )
        .bind(user.as_str())
        .fetch_optional(&self.pool)
        .await?;
        row.map(|r| {
            Ok(ServedPolicy {
                version: r.try_get("version")?,
                policy: rows::policy(&r)?,
            })
        })
        .transpose()
    }

    async fn active_policies(
        &self,
        after: Option<&UserId>,
        limit: u32,
    ) -> Result<Vec<(UserId, ServedPolicy)>, StoreError> {
        let rows = sqlx::query(
            "SELECT s.user_id, v.version, v.policy FROM user_state s
             JOIN model_versions v ON v.user_id = s.user_id AND v.version = s.active_version
             WHERE s.user_id > ? ORDER BY s.user_id LIMIT ?",
        )
        .bind(after.map_or("", UserId::as_str))
        .bind(i64::from(limit))
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| {
                Ok((
                    rows::user_id(r, "user_id")?,
                    ServedPolicy {
                        version: r.try_get("version")?,
                        policy: rows::policy(r)?,
                    },
                ))
            })
            .collect()
    }

    async fn population_inputs(&self) -> Result<Vec<PopulationInput>, StoreError> {
        let rows = sqlx::query(
            "SELECT user_id, trained_through FROM user_state WHERE contributes = 1 ORDER BY user_id",
        )
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| {
                Ok(PopulationInput {
                    user_id: rows::user_id(r, 0)?,
                    covered_seq: r.try_get(1)?,
                })
            })
            .collect()
    }

    async fn pooled_feedback(
        &self,
        inputs: &[PopulationInput],
    ) -> Result<Vec<(String, Feedback)>, StoreError> {
        let pairs: Vec<(&str, i64)> = inputs
            .iter()
            .map(|i| (i.user_id.as_str(), i.covered_seq))
            .collect();
        let rows = sqlx::query(
            "SELECT f.user_id, f.event_id, f.front_gap_m, f.rear_gap_m, f.rear_speed_kph, f.action,
                    f.reward
             FROM json_each(?) j
             JOIN feedback f ON f.user_id = json_extract(j.value, '$[0]')
                            AND f.seq <= json_extract(j.value, '$[1]')
             ORDER BY f.seq",
        )
        .bind(rows::to_json(&pairs))
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| {
                let user: String = r.try_get("user_id")?;
                let event: String = r.try_get("event_id")?;
                Ok((
                    format!("{user}/{event}"),
                    Feedback {
                        context: rows::context(r)?,
                        action: rows::action(r)?,
                        reward: rows::reward(r)?,
                    },
                ))
            })
            .collect()
    }

    async fn record_population(&self, record: PopulationRecord) -> Result<i64, StoreError> {
        match self.write(Op::Population(Box::new(record))).await? {
            Done::Population(v) => Ok(v),
            _ => Err(unexpected()),
        }
    }

    async fn population_model(&self) -> Result<PopulationRow, StoreError> {
        let rows = sqlx::query(
            "SELECT version, trained_at, published, verdict, reasons, contributors, fingerprint,
                    feedback_events, policy, report
             FROM population_versions
             WHERE version = (SELECT MAX(version) FROM population_versions)
                OR version = (SELECT MAX(version) FROM population_versions WHERE published = 1)
             ORDER BY version",
        )
        .fetch_all(&self.pool)
        .await?;
        let mut out = PopulationRow::default();
        for r in &rows {
            let verdict: String = r.try_get("verdict")?;
            let v = PopulationVersion {
                version: r.try_get("version")?,
                published: r.try_get::<i64, _>("published")? == 1,
                contributors: rows::json(r, "contributors")?,
                fingerprint: r.try_get("fingerprint")?,
                feedback_events: r.try_get("feedback_events")?,
                verdict: rows::verdict(&verdict)?,
                reasons: rows::json(r, "reasons")?,
                policy: rows::policy(r)?,
                report: rows::json(r, "report")?,
                trained_at: rows::timestamp(r, "trained_at")?,
            };
            if v.published {
                out.active = Some(v.clone());
            }
            out.latest = Some(v);
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::test_support::{event, store_at, temp_store};
    use super::*;
    use crate::domain::timestamp::Timestamp;

    /// The steps of `sql`'s query plan (its parameters unbound, so NULL), on one of the
    /// store's connections after `setup`.
    async fn query_plan(store: &SqliteStore, setup: &str, sql: &str) -> Vec<String> {
        let mut conn = store.pool.acquire().await.unwrap();
        sqlx::raw_sql(sqlx::AssertSqlSafe(setup))
            .execute(&mut *conn)
            .await
            .unwrap();
        sqlx::query(sqlx::AssertSqlSafe(format!("EXPLAIN QUERY PLAN {sql}")))
            .fetch_all(&mut *conn)
            .await
            .unwrap()
            .iter()
            .map(|row| row.get::<String, _>(3))
            .collect()
    }

    fn untrained(read: &LogRead) -> Vec<(i64, String, i64, i64)> {
        read.events
            .iter()
            .map(|e| (e.seq, e.user_id.to_string(), e.incarnation, e.received_ms))
            .collect()
    }

    /// The worker's schedule is built from this read alone: it must return every untrained
    /// event after a seq, in seq order, with its user's incarnation and receipt time, skip
    /// what a gate run covered, and read a long log in bounded pieces without a gap.
    #[tokio::test]
    async fn the_log_read_returns_untrained_events_in_order_in_bounded_pieces() {
        let dir = tempfile::tempdir().unwrap();
        let (store, _writer) = temp_store(&dir).await;
        for (user, id, ms) in [
            ("a", "e1", 10),
            ("b", "e1", 20),
            ("a", "e2", 30),
            ("c", "e1", 40),
        ] {
            store.append_feedback(event(user, id, ms)).await.unwrap();
        }
        // b's only event was covered by a gate run.
        sqlx::query("INSERT INTO user_state (user_id, trained_through) VALUES ('b', 2)")
            .execute(&store.pool)
            .await
            .unwrap();
        let all = store.untrained_feedback(0, 100).await.unwrap();
        let expected = [
            (1, "a".to_string(), 1, 10),
            (3, "a".to_string(), 1, 30),
            (4, "c".to_string(), 3, 40),
        ];
        assert_eq!(untrained(&all), expected);
        assert_eq!((all.read_through, all.more), (4, false));

        let first = store.untrained_feedback(0, 2).await.unwrap();
        assert_eq!(untrained(&first), expected[..1]);
        assert_eq!((first.read_through, first.more), (2, true));
        let rest = store.untrained_feedback(2, 2).await.unwrap();
        assert_eq!(untrained(&rest), expected[1..]);
        assert_eq!((rest.read_through, rest.more), (4, false));
        let none = store.untrained_feedback(4, 2).await.unwrap();
        assert!(none.events.is_empty());
        assert_eq!((none.read_through, none.more), (4, false));

        // Waiting users are those with an untrained event; the model endpoint agrees.
        assert_eq!(store.pending_retrains().await.unwrap(), 2);
        let a = store
            .user_model(&UserId::parse("a").unwrap())
            .await
            .unwrap();
        assert!(a.unwrap().pending_retrain);
        let b = store
            .user_model(&UserId::parse("b").unwrap())
            .await
            .unwrap();
        assert!(!b.unwrap().pending_retrain);
    }

    /// A database migrated from the marks table (before migration 0004) keeps its waiting
    /// users: the watermark starts at the lowest `trained_through` of a marked user, so the
    /// schedule's first read finds every untrained event; without marks it starts at the end.
    #[tokio::test]
    async fn an_older_database_with_retrain_marks_keeps_its_waiting_users() {
        let dir = tempfile::tempdir().unwrap();
        let old = dir.path().join("0003");
        std::fs::create_dir(&old).unwrap();
        let ours = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("migrations");
        for m in MIGRATOR.iter().take(3) {
            let name = format!("{:04}_{}.sql", m.version, m.description.replace(' ', "_"));
            std::fs::copy(ours.join(&name), old.join(&name)).unwrap();
        }
        let old = sqlx::migrate::Migrator::new(old).await.unwrap();
        for (with_marks, watermark) in [(true, 2), (false, 6)] {
            let url = format!(
                "sqlite://{}",
                dir.path().join(format!("{with_marks}.db")).display()
            );
            let mut conn = options(&url).unwrap().connect().await.unwrap();
            old.run_direct(None, &mut conn, false).await.unwrap();
            // Seqs: a1 b1 a2 c1 b2 a3. a is trained through 3, b through 2, c through 4, so
            // b2 (5) and a3 (6) are untrained and a and b are marked.
            let mut sql =
                String::from("INSERT INTO users VALUES ('a', 1, ''), ('b', 2, ''), ('c', 3, '');");
            for user in ["a", "b", "a", "c", "b", "a"] {
                sql.push_str(&format!(
                    "INSERT INTO feedback (user_id, event_id, front_gap_m, rear_gap_m,
                         rear_speed_kph, action, reward, propensity, occurred_at, received_at,
                         fingerprint)
                     VALUES ('{user}', hex(randomblob(8)), 50, 30, 90, 'lane_keep', 1, 1,
                         '1970-01-01T00:00:00.010Z', '1970-01-01T00:00:00.010Z', x'00');"
                ));
            }
            sql.push_str(
                "INSERT INTO user_state (user_id, trained_through)
                     VALUES ('a', 3), ('b', 2), ('c', 4);",
            );
            if with_marks {
                sql.push_str(
                    "INSERT INTO retrain_marks (user_id, first_ms, last_ms, last_seq)
                         VALUES ('a', 10, 10, 6), ('b', 10, 10, 5);",
                );
            }
            sqlx::raw_sql(sqlx::AssertSqlSafe(sql))
                .execute(&mut conn)
                .await
                .unwrap();
            sqlx::Connection::close(conn).await.unwrap();

            let (store, _writer) = store_at(&url).await;
            assert_eq!(store.retrain_watermark().await.unwrap(), watermark);
            let read = store.untrained_feedback(watermark, 100).await.unwrap();
            let expected: &[(i64, String, i64, i64)] = if with_marks {
                &[(5, "b".into(), 2, 10), (6, "a".into(), 1, 10)]
            } else {
                &[]
            };
            assert_eq!(untrained(&read), expected);
            let marks_table: i64 = sqlx::query_scalar(
                "SELECT COUNT(*) FROM sqlite_schema WHERE name LIKE 'retrain_marks%'",
            )
            .fetch_one(&store.pool)
            .await
            .unwrap();
            assert_eq!(marks_table, 0, "the marks table and its indexes are gone");
        }
    }

    /// The watermark starts at 0 in a new database and only moves up.
    #[tokio::test]
    async fn the_retrain_watermark_only_moves_up() {
        let dir = tempfile::tempdir().unwrap();
        let (store, _writer) = temp_store(&dir).await;
        assert_eq!(store.retrain_watermark().await.unwrap(), 0);
        store.advance_retrain_watermark(7).await.unwrap();
        store.advance_retrain_watermark(3).await.unwrap();
        assert_eq!(store.retrain_watermark().await.unwrap(), 7);
    }

    /// The worker reads the log after every retrain and the metrics count the waiting users
    /// on every scrape, so neither may read the whole feedback table: a range of rowids,
    /// key lookups for the rest.
    #[tokio::test]
    async fn reading_the_log_and_counting_waiting_users_read_no_whole_table() {
        let dir = tempfile::tempdir().unwrap();
        let (store, _writer) = temp_store(&dir).await;
        for sql in [UNTRAINED_SQL, PENDING_SQL] {
            let plan = query_plan(&store, "", sql).await;
            assert!(
                plan.iter()
                    .any(|s| s.starts_with("SEARCH f USING INTEGER PRIMARY KEY (rowid>?")),
                "{plan:#?}"
            );
            // The only scan allowed is of the counted users just gathered.
            let mut scans = plan.iter().filter(|s| s.starts_with("SCAN"));
            assert!(scans.all(|s| s == "SCAN untrained"), "{plan:#?}");
        }
    }

    fn outcome(a: &Appended<crate::store::types::StoredFeedback>) -> String {
        match a {
            Appended::Created(f) => format!("created {}/{}", f.user_id, f.event_id),
            Appended::Duplicate(f) => format!("duplicate {}/{}", f.user_id, f.event_id),
            Appended::Conflict(why) => format!("conflict: {why}"),
        }
    }

    async fn stored_events(conn: &mut sqlx::SqliteConnection) -> Vec<String> {
        sqlx::query_as::<_, (String, String)>("SELECT user_id, event_id FROM feedback ORDER BY seq")
            .fetch_all(conn)
            .await
            .unwrap()
            .into_iter()
            .map(|(user, event)| format!("{user}/{event}"))
            .collect()
    }

    /// One run's outcomes are those of appending its events one by one, new users are
    /// numbered after the counter, and only the events that went in are stored.
    #[tokio::test]
    async fn a_feedback_run_appends_as_one_by_one_and_stores_only_new_events() {
        let dir = tempfile::tempdir().unwrap();
        let url = format!("sqlite://{}", dir.path().join("t.db").display());
        let mut conn = direct_connection(&url).await.unwrap();
        let mut other_fields = event("b", "e1", 20);
        other_fields.fingerprint = [9; 32];
        let mut redeems = event("a", "e2", 30);
        redeems.decision_id = Some("d1".into());
        let mut redeems_again = event("a", "e33", 40);
        redeems_again.decision_id = Some("d1".into());
        let run = [
            event("a", "e1", 10),
            event("b", "e1", 20),
            event("a", "e1", 10),
            redeems,
            redeems_again,
            other_fields,
        ];
        let refs: Vec<&NewFeedback> = run.iter().collect();
        let outcomes = feedback_batch::append_run(&mut conn, &refs, true)
            .await
            .unwrap();
        // The last run of a batch committed: no transaction is left to commit.
        assert!(sqlx::query("COMMIT").execute(&mut conn).await.is_err());
        let got: Vec<String> = outcomes.iter().map(outcome).collect();
        assert_eq!(
            got,
            [
                "created a/e1",
                "created b/e1",
                "duplicate a/e1",
                "created a/e2",
                "conflict: the decision was already redeemed by event e2",
                "conflict: event_id e1 was already stored with other fields",
            ]
        );
        let users: Vec<(String, i64)> =
            sqlx::query_as("SELECT user_id, incarnation FROM users ORDER BY user_id")
                .fetch_all(&mut conn)
                .await
                .unwrap();
        assert_eq!(users, [("a".into(), 1), ("b".into(), 2)]);
        assert_eq!(
            stored_events(&mut conn).await,
            ["a/e1", "b/e1", "a/e2"],
            "refused events store nothing"
        );

        // A new user is numbered after the counter; an open run leaves the transaction to
        // the caller.
        // The refused retry between two new events uses up a seq of its own.
        let run = [
            event("c", "e1", 50),
            event("a", "e1", 10),
            event("d", "e1", 60),
        ];
        let refs: Vec<&NewFeedback> = run.iter().collect();
        let outcomes = feedback_batch::append_run(&mut conn, &refs, false)
            .await
            .unwrap();
        sqlx::query("COMMIT").execute(&mut conn).await.unwrap();
        let got: Vec<String> = outcomes.iter().map(outcome).collect();
        assert_eq!(got, ["created c/e1", "duplicate a/e1", "created d/e1"]);
        assert_eq!(
            stored_events(&mut conn).await,
            ["a/e1", "b/e1", "a/e2", "c/e1", "d/e1"]
        );
        let new: Vec<(String, i64)> = sqlx::query_as(
            "SELECT user_id, incarnation FROM users WHERE user_id IN ('c', 'd') ORDER BY user_id",
        )
        .fetch_all(&mut conn)
        .await
        .unwrap();
        assert_eq!(new, [("c".into(), 3), ("d".into(), 4)]);

        // A run whose events all go in is answered from the count alone.
        let run = [event("e", "e1", 70), event("c", "e2", 80)];
        let refs: Vec<&NewFeedback> = run.iter().collect();
        let outcomes = feedback_batch::append_run(&mut conn, &refs, true)
            .await
            .unwrap();
        let got: Vec<String> = outcomes.iter().map(outcome).collect();
        assert_eq!(got, ["created e/e1", "created c/e2"]);
        let stored: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM feedback WHERE seq > 0")
            .fetch_one(&mut conn)
            .await
            .unwrap();
        assert_eq!(stored, 7);
    }

    /// Creating users who all exist already changes no row, the counter included: the
    /// counter's page stays out of a commit that created nobody.
    #[tokio::test]
    async fn creating_only_existing_users_writes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let url = format!("sqlite://{}", dir.path().join("t.db").display());
        let mut conn = direct_connection(&url).await.unwrap();
        let at = Timestamp::from_unix_ms(10);
        let mut create = async |users: &[&str]| -> (i64, i64) {
            let new = writes::NewUsers::new(users, &at);
            sqlx::query(writes::CREATE_USERS_SQL)
                .bind(new.created_at)
                .bind(new.users)
                .execute(&mut conn)
                .await
                .unwrap();
            sqlx::query_as(
                "SELECT total_changes(), (SELECT value FROM meta WHERE key = 'incarnation')",
            )
            .fetch_one(&mut conn)
            .await
            .unwrap()
        };
        let (after_first, counter) = create(&["a", "b"]).await;
        assert_eq!(counter, 2);
        let (after_again, counter) = create(&["b", "a"]).await;
        assert_eq!((after_again, counter), (after_first, 2), "nothing changed");
        let (after_new, counter) = create(&["a", "c"]).await;
        assert_eq!(
            (after_new, counter),
            (after_first + 2, 3),
            "c and the counter"
        );
    }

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

    /// Every feedback batch may advance the counter, so its MAX must stay one index seek.
    #[tokio::test]
    async fn advancing_the_counter_reads_no_whole_table() {
        let dir = tempfile::tempdir().unwrap();
        let (store, _writer) = temp_store(&dir).await;
        let (_, advance) = writes::CREATE_USERS_SQL.split_once(';').unwrap();
        let plan = query_plan(&store, "", advance).await;
        assert!(
            plan.iter().any(|s| s.starts_with("SEARCH users")),
            "{plan:#?}"
        );
        assert!(
            !plan.iter().any(|s| s.starts_with("SCAN users")),
            "{plan:#?}"
        );
    }

    /// Counting a run's rows must read only the rows it just added, not walk an index.
    #[tokio::test]
    async fn counting_a_run_reads_only_the_rows_it_added() {
        let dir = tempfile::tempdir().unwrap();
        let (store, _writer) = temp_store(&dir).await;
        let plan = query_plan(
            &store,
            feedback_batch::RUN_START_SQL,
            feedback_batch::COUNT_ADDED_SQL,
        )
        .await;
        assert!(
            plan.iter()
                .any(|s| s == "SEARCH main.feedback USING INTEGER PRIMARY KEY (rowid>?)"),
            "{plan:#?}"
        );
        assert!(
            !plan.iter().any(|s| s.starts_with("SCAN feedback")),
            "{plan:#?}"
        );
    }

    /// A user's state row comes with its first gate run; before it, the user is listed and
    /// described from the users table alone.
    #[tokio::test]
    async fn a_user_without_a_gate_run_yet_is_listed_and_described() {
        let dir = tempfile::tempdir().unwrap();
        let (store, _writer) = temp_store(&dir).await;
        store.append_feedback(event("u1", "e1", 10)).await.unwrap();
        let user = UserId::parse("u1").unwrap();
        let model = store
            .user_model(&user)
            .await
            .unwrap()
            .expect("the user exists");
        assert_eq!(model.feedback_events, 1);
        assert!(model.pending_retrain);
        assert_eq!(model.gate, None);
        assert_eq!(model.active, None);
        assert_eq!(model.latest, None);
        let listed = store.users(None, 10).await.unwrap();
        assert_eq!(listed.len(), 1);
        assert_eq!(listed[0].user_id, user);
        assert_eq!(listed[0].feedback_events, 1);
        assert_eq!(listed[0].gate, None);
        let unknown = UserId::parse("nobody").unwrap();
        assert!(store.user_model(&unknown).await.unwrap().is_none());
    }
}
