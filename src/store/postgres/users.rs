//! Users in PostgreSQL: the `users` table (each user's incarnation, an identity column, so a
//! job for an erased and re-created user is told apart), the list, erasure (foreign keys
//! cascade it to every table) and bulk import.
//!
//! Unlike SQLite's single writer, several transactions write at once here, so the writes
//! that could interleave with an erasure or with a feedback append take the append lock
//! ([`super::APPEND_LOCK_KEY`]) first, and a demonstration holds its user's row
//! ([`ensure_user`]).

use async_trait::async_trait;
use sha2::{Digest, Sha256};
use sqlx::PgConnection;

use super::{Applied, PostgresStore, WriteJob};
use crate::domain::ids::UserId;
use crate::domain::timestamp::Timestamp;
use crate::store::error::During;
use crate::store::feedback::NewFeedback;
use crate::store::models::ServedPolicy;
use crate::store::rows;
use crate::store::users::{UserImport, UserPrefix, UserSummaryRow};
use crate::store::{Change, StoreError, Users};

/// Creates the users of `users` (distinct ids) that do not exist yet, created at `at`.
///
/// The identity column gives each new user its incarnation, so a re-created user gets a new
/// one by itself. `ON CONFLICT` skips the users that exist (each still draws an identity
/// value, which only makes incarnations skip numbers): filtering them out first with
/// `NOT EXISTS` let the planner's generic plan for the array parameter anti-join the whole
/// users table, the slowest statement of a feedback batch. Rows go in sorted by id, so two
/// transactions creating overlapping sets wait for each other in one order and cannot
/// deadlock.
///
/// A user's `user_state` row is written by its first gate run (or import), not here, as on
/// SQLite; readers join it with LEFT JOIN.
pub(super) async fn create_users(
    conn: &mut PgConnection,
    users: &[&str],
    at: &Timestamp,
) -> Result<(), sqlx::Error> {
    sqlx::query(
        "INSERT INTO users (user_id, created_at)
         SELECT n.user_id, $2 FROM UNNEST($1::text[]) AS n(user_id)
         ORDER BY n.user_id
         ON CONFLICT (user_id) DO NOTHING",
    )
    .bind(users)
    .bind(at.to_rfc3339())
    .execute(&mut *conn)
    .await?;
    Ok(())
}

/// How often [`ensure_user`] tries; each try but the last ends only because the user was
/// erased, or created by another transaction, between its two statements.
const ENSURE_TRIES: usize = 4;

/// Creates the user if it does not exist, and holds its row until the transaction ends, for
/// a write that does not take the append lock (a demonstration). Without the hold, an
/// erasure committing between the creation and the caller's own insert would make that
/// insert fail its foreign key; with it (`FOR KEY SHARE`, the lock the foreign key check
/// takes anyway) the erasure waits for the caller instead. A user created here is this
/// transaction's own row until it commits. Should every try lose its race, the caller's
/// insert reports the foreign key violation.
pub(super) async fn ensure_user(
    conn: &mut PgConnection,
    user: &UserId,
    now: &Timestamp,
) -> Result<(), sqlx::Error> {
    for _ in 0..ENSURE_TRIES {
        let held = sqlx::query("SELECT 1 FROM users WHERE user_id = $1 FOR KEY SHARE")
            .bind(user.as_str())
            .fetch_optional(&mut *conn)
            .await?;
        if held.is_some() {
            return Ok(());
        }
        let created = sqlx::query(
            "INSERT INTO users (user_id, created_at) VALUES ($1, $2)
             ON CONFLICT (user_id) DO NOTHING",
        )
        .bind(user.as_str())
        .bind(now.to_rfc3339())
        .execute(&mut *conn)
        .await?
        .rows_affected();
        if created > 0 {
            return Ok(());
        }
    }
    Ok(())
}

/// What an erasure keeps of a user: the SHA-256 of the id.
fn user_hash(user: &UserId) -> Vec<u8> {
    Sha256::digest(user.as_str().as_bytes()).to_vec()
}

/// Which events of `run` redeem a decision issued before their user was erased (same order
/// as `run`), read in the caller's open transaction. The caller holds the append lock, which
/// every erasure takes too, so no erasure can commit between the check and the append.
/// Events without a decision are not checked.
pub(super) async fn erased_since_issue(
    conn: &mut PgConnection,
    run: &[&NewFeedback],
) -> Result<Vec<bool>, sqlx::Error> {
    let mut positions = Vec::new();
    let mut hashes = Vec::new();
    let mut issued = Vec::new();
    for (i, f) in run.iter().enumerate() {
        if let (Some(ms), Ok(position)) = (f.issued_ms, i64::try_from(i)) {
            positions.push(position);
            hashes.push(user_hash(&f.user_id));
            issued.push(ms);
        }
    }
    let mut refused = vec![false; run.len()];
    if positions.is_empty() {
        return Ok(refused);
    }
    let erased: Vec<i64> = sqlx::query_scalar(
        "SELECT c.position FROM UNNEST($1::bigint[], $2::bytea[], $3::bigint[])
             AS c(position, user_hash, issued_ms)
         WHERE EXISTS (SELECT 1 FROM erasures e
                       WHERE e.user_hash = c.user_hash AND e.erased_ms >= c.issued_ms)",
    )
    .bind(&positions)
    .bind(&hashes)
    .bind(&issued)
    .fetch_all(&mut *conn)
    .await?;
    for i in erased {
        if let Some(slot) = usize::try_from(i).ok().and_then(|i| refused.get_mut(i)) {
            *slot = true;
        }
    }
    Ok(refused)
}

/// Takes the append lock for the rest of the transaction: see [`super::APPEND_LOCK_KEY`].
async fn take_append_lock(conn: &mut PgConnection) -> Result<(), sqlx::Error> {
    sqlx::query("SELECT pg_advisory_xact_lock($1)")
        .bind(super::APPEND_LOCK_KEY)
        .execute(&mut *conn)
        .await?;
    Ok(())
}

/// Erases a user: their `hmi` tokens are revoked, every row is deleted, and the erasure is
/// noted (the user's hash and the time) so decisions issued before it are refused. It takes
/// the append lock first, so that a feedback append either committed before it (and is
/// deleted with the user) or checks the erasure after it commits.
struct EraseUser(UserId);

#[async_trait]
impl WriteJob for EraseUser {
    type Output = bool;
    const OPERATION: &'static str = "erasing a user";

    async fn apply(&self, conn: &mut PgConnection) -> Result<Applied<bool>, StoreError> {
        take_append_lock(conn).await?;
        super::tokens::revoke_for_user(conn, &self.0, &Timestamp::now()).await?;
        let deleted = sqlx::query("DELETE FROM users WHERE user_id = $1")
            .bind(self.0.as_str())
            .execute(&mut *conn)
            .await?
            .rows_affected();
        sqlx::query("INSERT INTO erasures (user_hash, erased_ms) VALUES ($1, $2)")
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

    async fn apply(&self, conn: &mut PgConnection) -> Result<Applied<u64>, StoreError> {
        let deleted = sqlx::query("DELETE FROM erasures WHERE erased_ms < $1")
            .bind(self.0)
            .execute(&mut *conn)
            .await?
            .rows_affected();
        Ok((deleted, Vec::new()))
    }
}

/// Inserts an import's events in their order (`ORDER BY n`, so seqs follow it), skipping
/// event ids already stored, and answers the highest seq inserted (0 when none was).
const IMPORT_FEEDBACK_SQL: &str = "WITH inserted AS (
         INSERT INTO feedback (event_id, user_id, front_gap_m, rear_gap_m, rear_speed_kph,
             action, reward, propensity, occurred_at, received_at, fingerprint)
         SELECT e, $1, fg, rg, rs, a, r, 1.0, $2, $2, $3
         FROM UNNEST($4::text[], $5::float8[], $6::float8[], $7::float8[], $8::text[],
                     $9::int8[]) WITH ORDINALITY AS t(e, fg, rg, rs, a, r, n)
         ORDER BY n
         ON CONFLICT (user_id, event_id) DO NOTHING
         RETURNING seq)
     SELECT COALESCE(MAX(seq), 0) FROM inserted";

/// Writes a user's events and, when given, their model as published version 1. It takes the
/// append lock first, as a feedback append does: its events draw seqs, which must commit in
/// order with the appends' for the worker's reads of the log, and an erasure must not
/// interleave with it.
struct ImportUser(UserImport);

#[async_trait]
impl WriteJob for ImportUser {
    type Output = ();
    const OPERATION: &'static str = "importing a user";

    async fn apply(&self, conn: &mut PgConnection) -> Result<Applied<()>, StoreError> {
        let u = &self.0;
        take_append_lock(conn).await?;
        create_users(conn, &[u.user_id.as_str()], &u.at).await?;
        let at = u.at.to_rfc3339();
        let real = |i: usize| {
            u.feedback
                .iter()
                .map(|(_, f)| f.context.values()[i])
                .collect::<Vec<f64>>()
        };
        let last_seq: i64 = sqlx::query_scalar(IMPORT_FEEDBACK_SQL)
            .bind(u.user_id.as_str())
            .bind(&at)
            .bind(&[0u8; 32][..])
            .bind(
                u.feedback
                    .iter()
                    .map(|(id, _)| id.as_str())
                    .collect::<Vec<_>>(),
            )
            .bind(real(0))
            .bind(real(1))
            .bind(real(2))
            .bind(
                u.feedback
                    .iter()
                    .map(|(_, f)| f.action.as_str())
                    .collect::<Vec<_>>(),
            )
            .bind(
                u.feedback
                    .iter()
                    .map(|(_, f)| f.reward.as_i64())
                    .collect::<Vec<_>>(),
            )
            .fetch_one(&mut *conn)
            .await?;
        let mut changes = Vec::new();
        if let Some((policy, report)) = &u.model {
            // Every column, as SQLite's INSERT OR REPLACE writes a whole new row.
            sqlx::query(
                "INSERT INTO model_versions (user_id, version, trained_at, published, verdict,
                     reasons, feedback_events, consistency_ratio, learner, policy, report)
                 VALUES ($1, 1, $2, TRUE, 'passed', '[\"imported\"]', $3, NULL, $4, $5, $6)
                 ON CONFLICT (user_id, version) DO UPDATE SET trained_at = excluded.trained_at,
                     published = TRUE, verdict = 'passed', reasons = excluded.reasons,
                     feedback_events = excluded.feedback_events, consistency_ratio = NULL,
                     learner = excluded.learner, policy = excluded.policy,
                     report = excluded.report",
            )
            .bind(u.user_id.as_str())
            .bind(&at)
            .bind(i64::try_from(u.feedback.len()).unwrap_or(i64::MAX))
            .bind(policy.learner().as_str())
            .bind(rows::to_json(policy))
            .bind(rows::to_json(report))
            .execute(&mut *conn)
            .await?;
            sqlx::query(
                "INSERT INTO user_state (user_id, active_version, latest_version, verdict, reasons,
                     gate_passed, trained_through, evaluated_at, step, active_accuracy)
                 VALUES ($1, 1, 1, 'passed', '[\"imported\"]', TRUE, $2, $3, 'passed', $4)
                 ON CONFLICT (user_id) DO UPDATE SET active_version = 1,
                     latest_version = GREATEST(user_state.latest_version, 1), verdict = 'passed',
                     reasons = '[\"imported\"]', gate_passed = TRUE, step = 'passed',
                     active_accuracy = excluded.active_accuracy,
                     trained_through = GREATEST(user_state.trained_through, excluded.trained_through),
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
impl Users for PostgresStore {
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
             WHERE u.user_id > $1 AND u.user_id >= $2 AND u.user_id < $3
             ORDER BY u.user_id LIMIT $4",
        )
        .bind(after.map_or("", UserId::as_str))
        .bind(prefix.as_str())
        .bind(prefix.end())
        .bind(i64::from(limit))
        .fetch_all(&self.pool)
        .await
        .during("listing users")?;
        rows.iter()
            .map(rows::user_summary)
            .collect::<Result<_, StoreError>>()
            .during("listing users")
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
