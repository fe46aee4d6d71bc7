//! Leases in PostgreSQL (migration 0008): each claim is a short transaction that locks the
//! lease row with `FOR UPDATE SKIP LOCKED`, so a worker never waits for another's claim (it
//! finds the row locked and tries the user later), and expiry is the server's clock.

use async_trait::async_trait;
use sqlx::{PgConnection, Row};

use super::{Applied, PostgresStore, WriteJob};
use crate::store::StoreError;
use crate::store::feedback::RetrainJob;
use crate::store::leases::{Lease, RetrainClaim};

/// The server's clock, ms.
const NOW_MS: &str = "(extract(epoch FROM clock_timestamp()) * 1000)::bigint";

/// How soon to try a user again whose lease row another claim has locked, ms.
const LOCKED_RETRY_MS: i64 = 1_000;

/// Whether `held` is still the user's lease, in the open transaction, which then holds the
/// row until it commits: a claim meanwhile skips the user.
pub(super) async fn holds_retrain(
    conn: &mut PgConnection,
    user: &str,
    held: &Lease,
) -> Result<bool, sqlx::Error> {
    Ok(sqlx::query(
        "SELECT 1 FROM retrain_leases WHERE user_id = $1 AND owner = $2 AND generation = $3
         FOR SHARE",
    )
    .bind(user)
    .bind(&held.owner)
    .bind(held.generation)
    .fetch_optional(&mut *conn)
    .await?
    .is_some())
}

/// Whether `held` is still the population lease, holding its row until the commit.
pub(super) async fn holds_population(
    conn: &mut PgConnection,
    held: &Lease,
) -> Result<bool, sqlx::Error> {
    Ok(
        sqlx::query(
            "SELECT 1 FROM population_lease WHERE owner = $1 AND generation = $2 FOR SHARE",
        )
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

    async fn apply(&self, conn: &mut PgConnection) -> Result<Applied<RetrainClaim>, StoreError> {
        let user = self.job.user_id.as_str();
        let trained: Option<i64> = sqlx::query_scalar(
            "SELECT COALESCE(s.trained_through, 0) FROM users u LEFT JOIN user_state s USING (user_id)
             WHERE u.user_id = $1 AND u.incarnation = $2",
        )
        .bind(user)
        .bind(self.job.incarnation)
        .fetch_optional(&mut *conn)
        .await?;
        let claim = match trained {
            None => RetrainClaim::Gone,
            Some(t) if t >= self.job.covered_seq => RetrainClaim::Trained,
            Some(_) => {
                sqlx::query(
                    "INSERT INTO retrain_leases (user_id, owner, generation, expires_ms)
                     VALUES ($1, '', 0, 0) ON CONFLICT (user_id) DO NOTHING",
                )
                .bind(user)
                .execute(&mut *conn)
                .await?;
                let row = sqlx::query(sqlx::AssertSqlSafe(format!(
                    "SELECT owner, expires_ms, {NOW_MS} AS now_ms FROM retrain_leases
                     WHERE user_id = $1 FOR UPDATE SKIP LOCKED"
                )))
                .bind(user)
                .fetch_optional(&mut *conn)
                .await?;
                match row {
                    None => {
                        let now: i64 =
                            sqlx::query_scalar(sqlx::AssertSqlSafe(format!("SELECT {NOW_MS}")))
                                .fetch_one(&mut *conn)
                                .await?;
                        RetrainClaim::Held {
                            until_ms: now + LOCKED_RETRY_MS,
                        }
                    }
                    Some(r) => {
                        let owner: String = r.try_get("owner")?;
                        let expires: i64 = r.try_get("expires_ms")?;
                        let now: i64 = r.try_get("now_ms")?;
                        if owner != self.owner && expires > now {
                            RetrainClaim::Held { until_ms: expires }
                        } else {
                            let generation: i64 = sqlx::query_scalar(
                                "UPDATE retrain_leases SET owner = $2, generation = generation + 1,
                                     expires_ms = $3 WHERE user_id = $1 RETURNING generation",
                            )
                            .bind(user)
                            .bind(&self.owner)
                            .bind(now.saturating_add(self.lease_ms))
                            .fetch_one(&mut *conn)
                            .await?;
                            RetrainClaim::Claimed(Lease {
                                owner: self.owner.clone(),
                                generation,
                            })
                        }
                    }
                }
            }
        };
        Ok((claim, Vec::new()))
    }
}

/// Extends (`lease_ms`) or ends (`None`) a held lease of a user or, without a user, the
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

    async fn apply(&self, conn: &mut PgConnection) -> Result<Applied<bool>, StoreError> {
        // With no duration the lease ends now: expiry 0.
        let expires = format!("CASE WHEN $1::bigint IS NULL THEN 0 ELSE {NOW_MS} + $1 END");
        let done = match &self.user {
            Some(user) => {
                sqlx::query(sqlx::AssertSqlSafe(format!(
                    "UPDATE retrain_leases SET expires_ms = {expires}
                     WHERE user_id = $2 AND owner = $3 AND generation = $4"
                )))
                .bind(self.lease_ms)
                .bind(user)
                .bind(&self.held.owner)
                .bind(self.held.generation)
                .execute(&mut *conn)
                .await?
            }
            None => {
                sqlx::query(sqlx::AssertSqlSafe(format!(
                    "UPDATE population_lease SET expires_ms = {expires}
                     WHERE owner = $2 AND generation = $3"
                )))
                .bind(self.lease_ms)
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

    async fn apply(&self, conn: &mut PgConnection) -> Result<Applied<Option<Lease>>, StoreError> {
        let row = sqlx::query(sqlx::AssertSqlSafe(format!(
            "SELECT owner, expires_ms, {NOW_MS} AS now_ms FROM population_lease
             WHERE id = 1 FOR UPDATE SKIP LOCKED"
        )))
        .fetch_optional(&mut *conn)
        .await?;
        let Some(r) = row else {
            return Ok((None, Vec::new()));
        };
        let owner: String = r.try_get("owner")?;
        let expires: i64 = r.try_get("expires_ms")?;
        let now: i64 = r.try_get("now_ms")?;
        if owner != self.owner && expires > now {
            return Ok((None, Vec::new()));
        }
        let generation: i64 = sqlx::query_scalar(
            "UPDATE population_lease SET owner = $1, generation = generation + 1, expires_ms = $2
             WHERE id = 1 RETURNING generation",
        )
        .bind(&self.owner)
        .bind(now.saturating_add(self.lease_ms))
        .fetch_one(&mut *conn)
        .await?;
        let lease = Lease {
            owner: self.owner.clone(),
            generation,
        };
        Ok((Some(lease), Vec::new()))
    }
}

crate::store::leases::leases_by_write_jobs!(PostgresStore);
