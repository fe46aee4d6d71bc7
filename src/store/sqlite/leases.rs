//! Leases in SQLite (migration 0008). SQLite serves one machine, where the worker lock keeps
//! one worker per database (`worker_lock.rs`), so these leases are uncontended there; they
//! run all the same, so the worker has one code path on either engine. Every claim is a
//! write job, which the single writer serialises.

use async_trait::async_trait;
use sqlx::{Row, SqliteConnection};

use super::SqliteStore;
use super::group_commit::{Applied, WriteJob};
use crate::store::StoreError;
use crate::store::feedback::RetrainJob;
use crate::store::leases::{Lease, RetrainClaim};

/// The database's clock, ms.
const NOW_MS: &str = "CAST(unixepoch('subsec') * 1000 AS INTEGER)";

/// Whether `held` is still the user's lease, in the open transaction: what a gate run's
/// record checks before it writes.
pub(super) async fn holds_retrain(
    conn: &mut SqliteConnection,
    user: &str,
    held: &Lease,
) -> Result<bool, sqlx::Error> {
    Ok(sqlx::query(
        "SELECT 1 FROM retrain_leases WHERE user_id = ? AND owner = ? AND generation = ?",
    )
    .bind(user)
    .bind(&held.owner)
    .bind(held.generation)
    .fetch_optional(&mut *conn)
    .await?
    .is_some())
}

/// Whether `held` is still the population lease.
pub(super) async fn holds_population(
    conn: &mut SqliteConnection,
    held: &Lease,
) -> Result<bool, sqlx::Error> {
    Ok(
        sqlx::query("SELECT 1 FROM population_lease WHERE owner = ? AND generation = ?")
            .bind(&held.owner)
            .bind(held.generation)
            .fetch_optional(&mut *conn)
            .await?
            .is_some(),
    )
}

struct ClaimRetrain {
    job: RetrainJob,
    owner: String,
    lease_ms: i64,
}

#[async_trait]
impl WriteJob for ClaimRetrain {
    type Output = RetrainClaim;
    const OPERATION: &'static str = "claiming a retrain";

    async fn apply(
        &self,
        conn: &mut SqliteConnection,
    ) -> Result<Applied<RetrainClaim>, StoreError> {
        let user = self.job.user_id.as_str();
        let trained: Option<i64> = sqlx::query_scalar(
            "SELECT COALESCE(s.trained_through, 0) FROM users u LEFT JOIN user_state s USING (user_id)
             WHERE u.user_id = ? AND u.incarnation = ?",
        )
        .bind(user)
        .bind(self.job.incarnation)
        .fetch_optional(&mut *conn)
        .await?;
        let claim = match trained {
            None => RetrainClaim::Gone,
            Some(t) if t >= self.job.covered_seq => RetrainClaim::Trained,
            Some(_) => {
                let held = sqlx::query(sqlx::AssertSqlSafe(format!(
                    "SELECT expires_ms FROM retrain_leases
                     WHERE user_id = ? AND owner <> ? AND expires_ms > {NOW_MS}"
                )))
                .bind(user)
                .bind(&self.owner)
                .fetch_optional(&mut *conn)
                .await?;
                match held {
                    Some(row) => RetrainClaim::Held {
                        until_ms: row.try_get(0)?,
                    },
                    None => {
                        let generation: i64 = sqlx::query_scalar(sqlx::AssertSqlSafe(format!(
                            "INSERT INTO retrain_leases (user_id, owner, generation, expires_ms)
                             VALUES (?1, ?2, 1, {NOW_MS} + ?3)
                             ON CONFLICT (user_id) DO UPDATE SET owner = excluded.owner,
                                 generation = generation + 1, expires_ms = excluded.expires_ms
                             RETURNING generation"
                        )))
                        .bind(user)
                        .bind(&self.owner)
                        .bind(self.lease_ms)
                        .fetch_one(&mut *conn)
                        .await?;
                        RetrainClaim::Claimed(Lease {
                            owner: self.owner.clone(),
                            generation,
                        })
                    }
                }
            }
        };
        Ok((claim, Vec::new()))
    }
}

/// Extends (`lease_ms` > 0) or ends (`None`) a held lease of a user or, without a user, the
/// population's.
struct Touch {
    user: Option<String>,
    held: Lease,
    lease_ms: Option<i64>,
}

#[async_trait]
impl WriteJob for Touch {
    type Output = bool;
    const OPERATION: &'static str = "renewing a lease";

    async fn apply(&self, conn: &mut SqliteConnection) -> Result<Applied<bool>, StoreError> {
        let expires = match self.lease_ms {
            Some(ms) => format!("{NOW_MS} + {ms}"),
            None => "0".to_string(),
        };
        let done = match &self.user {
            Some(user) => {
                sqlx::query(sqlx::AssertSqlSafe(format!(
                    "UPDATE retrain_leases SET expires_ms = {expires}
                 WHERE user_id = ? AND owner = ? AND generation = ?"
                )))
                .bind(user)
                .bind(&self.held.owner)
                .bind(self.held.generation)
                .execute(&mut *conn)
                .await?
            }
            None => {
                sqlx::query(sqlx::AssertSqlSafe(format!(
                    "UPDATE population_lease SET expires_ms = {expires}
                 WHERE owner = ? AND generation = ?"
                )))
                .bind(&self.held.owner)
                .bind(self.held.generation)
                .execute(&mut *conn)
                .await?
            }
        };
        Ok((done.rows_affected() == 1, Vec::new()))
    }
}

struct ClaimPopulation {
    owner: String,
    lease_ms: i64,
}

#[async_trait]
impl WriteJob for ClaimPopulation {
    type Output = Option<Lease>;
    const OPERATION: &'static str = "claiming the population model";

    async fn apply(
        &self,
        conn: &mut SqliteConnection,
    ) -> Result<Applied<Option<Lease>>, StoreError> {
        let generation: Option<i64> = sqlx::query_scalar(sqlx::AssertSqlSafe(format!(
            "UPDATE population_lease SET owner = ?1, generation = generation + 1,
                 expires_ms = {NOW_MS} + ?2
             WHERE id = 1 AND (expires_ms <= {NOW_MS} OR owner = ?1)
             RETURNING generation"
        )))
        .bind(&self.owner)
        .bind(self.lease_ms)
        .fetch_optional(&mut *conn)
        .await?;
        let lease = generation.map(|generation| Lease {
            owner: self.owner.clone(),
            generation,
        });
        Ok((lease, Vec::new()))
    }
}

crate::store::leases::leases_by_write_jobs!(SqliteStore);
