//! Users in SQLite: the `users` table (each user's incarnation, so a job for an erased and
//! re-created user is told apart), the list, erasure (foreign keys cascade it to every table)
//! and bulk import.

use async_trait::async_trait;
use sha2::{Digest, Sha256};
use sqlx::{Row, SqliteConnection};

use super::SqliteStore;
use super::group_commit::{Applied, WriteJob};
use crate::domain::ids::UserId;
use crate::domain::timestamp::Timestamp;
use crate::store::error::During;
use crate::store::feedback::NewFeedback;
use crate::store::models::ServedPolicy;
use crate::store::rows;
use crate::store::users::{UserImport, UserPrefix, UserSummaryRow};
use crate::store::{Change, StoreError, Users};

/// Creates the users of a JSON list that do not exist yet, each with the next incarnation:
/// the k-th new user (from 1, in list order) gets the stored counter + k, and the counter
/// moves on to the newest incarnation. Bind [`NewUsers`]' values: creation time, the list.
/// When every user exists already (`changes()` of the first statement is 0), the counter row
/// is left alone: rewriting it unchanged would still dirty its page in the commit. The MAX is
/// a subquery so that it stays one index seek: `MAX(..) FROM users HAVING ..` scans every
/// user.
///
/// A user's `user_state` row is written by its first gate run (or import), not here: for a
/// new user's first event it would be one more random B-tree leaf in every commit. Readers
/// join it with LEFT JOIN.
pub(super) const CREATE_USERS_SQL: &str = "INSERT INTO users (user_id, incarnation, created_at)
         SELECT j.value, COALESCE((SELECT value FROM meta WHERE key = 'incarnation'), 0)
                    + row_number() OVER (ORDER BY j.key), ?
         FROM json_each(?) j WHERE NOT EXISTS (SELECT 1 FROM users u WHERE u.user_id = j.value);
     INSERT INTO meta (key, value)
         SELECT 'incarnation', COALESCE((SELECT MAX(incarnation) FROM users), 0)
         WHERE changes() > 0
         ON CONFLICT (key) DO UPDATE SET value = MAX(value, excluded.value);";

/// The values [`CREATE_USERS_SQL`] binds.
pub(super) struct NewUsers {
    pub(super) created_at: String,
    pub(super) users: String,
}

impl NewUsers {
    /// For `users` (distinct), created at `at` if they do not exist.
    pub(super) fn new(users: &[&str], at: &Timestamp) -> Self {
        Self {
            created_at: at.to_rfc3339(),
            users: rows::to_json(&users),
        }
    }
}

/// Creates the user if it does not exist.
pub(super) async fn ensure_user(
    conn: &mut SqliteConnection,
    user: &UserId,
    now: &Timestamp,
) -> Result<(), StoreError> {
    let new = NewUsers::new(&[user.as_str()], now);
    sqlx::query(CREATE_USERS_SQL)
        .bind(new.created_at)
        .bind(new.users)
        .execute(&mut *conn)
        .await?;
    Ok(())
}

/// What an erasure keeps of a user: the SHA-256 of the id.
fn user_hash(user: &UserId) -> Vec<u8> {
    Sha256::digest(user.as_str().as_bytes()).to_vec()
}

/// Which events of `run` redeem a decision issued before their user was erased, read in the
/// writer's open transaction, so no erasure can commit between the check and the append.
pub(super) async fn erased_since_issue(
    conn: &mut SqliteConnection,
    run: &[&NewFeedback],
) -> Result<Vec<bool>, StoreError> {
    let checks: Vec<(usize, String, i64)> = run
        .iter()
        .enumerate()
        .filter_map(|(i, f)| {
            let issued = f.issued_ms?;
            let hex: String = user_hash(&f.user_id)
                .iter()
                .map(|b| format!("{b:02x}"))
                .collect();
            Some((i, hex, issued))
        })
        .collect();
    let mut refused = vec![false; run.len()];
    let rows: Vec<i64> = sqlx::query_scalar(
        "SELECT json_extract(j.value, '$[0]') FROM json_each(?) j
         WHERE EXISTS (SELECT 1 FROM erasures e
                       WHERE e.user_hash = unhex(json_extract(j.value, '$[1]'))
                         AND e.erased_ms >= json_extract(j.value, '$[2]'))",
    )
    .bind(rows::to_json(&checks))
    .fetch_all(&mut *conn)
    .await?;
    for i in rows {
        if let Some(slot) = usize::try_from(i).ok().and_then(|i| refused.get_mut(i)) {
            *slot = true;
        }
    }
    Ok(refused)
}

/// Erases a user: their `hmi` tokens are revoked, every row is deleted, and the erasure is
/// noted (the user's hash and the time) so decisions issued before it are refused.
struct EraseUser(UserId);

#[async_trait]
impl WriteJob for EraseUser {
    type Output = bool;
    const OPERATION: &'static str = "erasing a user";

    async fn apply(&self, conn: &mut SqliteConnection) -> Result<Applied<bool>, StoreError> {
        super::tokens::revoke_for_user(conn, &self.0, &Timestamp::now()).await?;
        let deleted = sqlx::query("DELETE FROM users WHERE user_id = ?")
            .bind(self.0.as_str())
            .execute(&mut *conn)
            .await?
            .rows_affected();
        sqlx::query("INSERT INTO erasures (user_hash, erased_ms) VALUES (?, ?)")
            .bind(user_hash(&self.0))
            .bind(Timestamp::unix_ms_now())
            .execute(&mut *conn)
            .await?;
        Ok((deleted > 0, vec![Change::Erased(self.0.clone())]))
    }
}

/// Deletes the erasures noted before a time.
struct ForgetErasures(i64);

#[async_trait]
impl WriteJob for ForgetErasures {
    type Output = u64;
    const OPERATION: &'static str = "forgetting old erasures";

    async fn apply(&self, conn: &mut SqliteConnection) -> Result<Applied<u64>, StoreError> {
        let deleted = sqlx::query("DELETE FROM erasures WHERE erased_ms < ?")
            .bind(self.0)
            .execute(&mut *conn)
            .await?
            .rows_affected();
        Ok((deleted, Vec::new()))
    }
}

/// Writes a user's events and, when given, their model as published version 1.
struct ImportUser(UserImport);

#[async_trait]
impl WriteJob for ImportUser {
    type Output = ();
    const OPERATION: &'static str = "importing a user";

    async fn apply(&self, conn: &mut SqliteConnection) -> Result<Applied<()>, StoreError> {
        let u = &self.0;
        ensure_user(conn, &u.user_id, &u.at).await?;
        let at = u.at.to_rfc3339();
        let mut last_seq = 0i64;
        // One multi-row INSERT per chunk (each row binds 11 values; SQLite allows 32 766).
        for chunk in u.feedback.chunks(500) {
            let mut sql = String::from(
                "INSERT OR IGNORE INTO feedback (event_id, user_id, front_gap_m, rear_gap_m, rear_speed_kph,
                     action, reward, propensity, occurred_at, received_at, fingerprint) VALUES ",
            );
            sql.push_str(&vec!["(?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)"; chunk.len()].join(", "));
            sql.push_str(" RETURNING seq");
            let mut q = sqlx::query(sqlx::AssertSqlSafe(sql));
            for (id, f) in chunk {
                let [front, rear, speed] = f.context.values();
                q = q
                    .bind(id.as_str())
                    .bind(u.user_id.as_str())
                    .bind(front)
                    .bind(rear)
                    .bind(speed)
                    .bind(f.action.as_str())
                    .bind(f.reward.as_i64())
                    .bind(1.0)
                    .bind(at.clone())
                    .bind(at.clone())
                    .bind(&[0u8; 32][..]);
            }
            for row in q.fetch_all(&mut *conn).await? {
                last_seq = last_seq.max(row.try_get(0)?);
            }
        }
        let mut changes = Vec::new();
        if let Some((policy, report)) = &u.model {
            sqlx::query(
                "INSERT OR REPLACE INTO model_versions (user_id, version, trained_at, published, verdict,
                     reasons, feedback_events, consistency_ratio, learner, policy, report)
                 VALUES (?, 1, ?, 1, 'passed', '[\"imported\"]', ?, NULL, ?, ?, ?)",
            )
            .bind(u.user_id.as_str())
            .bind(&at)
            .bind(u.feedback.len() as i64)
            .bind(policy.learner().as_str())
            .bind(rows::to_json(policy))
            .bind(rows::to_json(report))
            .execute(&mut *conn)
            .await?;
            sqlx::query(
                "INSERT INTO user_state (user_id, active_version, latest_version, verdict, reasons,
                     gate_passed, trained_through, evaluated_at, step, active_accuracy)
                 VALUES (?, 1, 1, 'passed', '[\"imported\"]', 1, ?, ?, 'passed', ?)
                 ON CONFLICT (user_id) DO UPDATE SET active_version = 1,
                     latest_version = MAX(latest_version, 1), verdict = 'passed',
                     reasons = '[\"imported\"]', gate_passed = 1, step = 'passed',
                     active_accuracy = excluded.active_accuracy,
                     trained_through = MAX(trained_through, excluded.trained_through),
                     evaluated_at = excluded.evaluated_at",
            )
            .bind(u.user_id.as_str())
            .bind(last_seq)
            .bind(&at)
            .bind(report.validation_accuracy)
            .execute(&mut *conn)
            .await?;
            changes.push(Change::Published {
                user_id: u.user_id.clone(),
                policy: ServedPolicy {
                    version: 1,
                    policy: policy.clone(),
                },
            });
        }
        Ok(((), changes))
    }
}

#[async_trait]
impl Users for SqliteStore {
    async fn users(
        &self,
        after: Option<&UserId>,
        prefix: &UserPrefix,
        limit: u32,
    ) -> Result<Vec<UserSummaryRow>, StoreError> {
        let rows = sqlx::query(
            "SELECT u.user_id, s.verdict, s.reasons, s.consistency_ratio, s.evaluated_at, s.span,
                    (SELECT COUNT(*) FROM feedback f WHERE f.user_id = u.user_id) AS feedback_events,
                    v.version, v.trained_at, v.published, v.verdict AS v_verdict, v.reasons AS v_reasons,
                    v.feedback_events AS v_events, v.consistency_ratio AS v_ratio, v.policy, v.report
             FROM users u LEFT JOIN user_state s USING (user_id)
             LEFT JOIN model_versions v ON v.user_id = u.user_id AND v.version = s.active_version
             WHERE u.user_id > ? AND u.user_id >= ? AND u.user_id < ?
             ORDER BY u.user_id LIMIT ?",
        )
        .bind(after.map_or("", UserId::as_str))
        .bind(prefix.as_str())
        .bind(prefix.end())
        .bind(i64::from(limit))
        .fetch_all(&self.pool)
        .await
        .during("listing users")?;
        rows.iter().map(rows::user_summary).collect()
    }

    async fn erase_user(&self, user: &UserId) -> Result<bool, StoreError> {
        self.write(EraseUser(user.clone())).await
    }

    async fn import_user(&self, import: UserImport) -> Result<(), StoreError> {
        self.write(ImportUser(import)).await
    }

    async fn forget_erasures(&self, before_ms: i64) -> Result<u64, StoreError> {
        self.write(ForgetErasures(before_ms)).await
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::sqlite::connection::direct_connection;
    use crate::store::sqlite::test_support::{query_plan, temp_store};

    /// Creating users who all exist already changes no row, the counter included: the
    /// counter's page stays out of a commit that created nobody.
    #[tokio::test]
    async fn creating_only_existing_users_writes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let url = format!("sqlite://{}", dir.path().join("t.db").display());
        let mut conn = direct_connection(&url).await.unwrap();
        let at = Timestamp::from_unix_ms(10);
        let mut create = async |users: &[&str]| -> (i64, i64) {
            let new = NewUsers::new(users, &at);
            sqlx::query(CREATE_USERS_SQL)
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

    /// Every feedback batch may advance the counter, so its MAX must stay one index seek.
    #[tokio::test]
    async fn advancing_the_counter_reads_no_whole_table() {
        let dir = tempfile::tempdir().unwrap();
        let (store, _writer) = temp_store(&dir).await;
        let (_, advance) = CREATE_USERS_SQL.split_once(';').unwrap();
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
}
