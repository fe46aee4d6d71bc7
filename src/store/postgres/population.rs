//! The population model in PostgreSQL: `population_versions` (the published one and the
//! newest 50 candidates are kept), and the contributors' pooled feedback.

use async_trait::async_trait;
use futures_util::TryStreamExt;
use sqlx::{PgConnection, Row};

use super::{Applied, PostgresStore, WriteJob};
use crate::domain::ids::UserId;
use crate::learn::Feedback;
use crate::learn::gate::Verdict;
use crate::store::error::During;
use crate::store::models::ServedPolicy;
use crate::store::population::{PopulationInput, PopulationRecord, PopulationRow};
use crate::store::rows;
use crate::store::{Change, PopulationModels, StoreError};

/// Records a population candidate, published when it passed.
struct RecordPopulation(PopulationRecord);

#[async_trait]
impl WriteJob for RecordPopulation {
    type Output = Option<i64>;
    const OPERATION: &'static str = "recording a population model";

    async fn apply(&self, conn: &mut PgConnection) -> Result<Applied<Option<i64>>, StoreError> {
        let r = &self.0;
        if let Some(lease) = &r.lease
            && !super::leases::holds_population(conn, lease).await?
        {
            return Ok((None, Vec::new()));
        }
        let passed = r.verdict == Verdict::Passed;
        let contributors: Vec<&str> = r.contributors.iter().map(UserId::as_str).collect();
        // The next version is MAX + 1, which two concurrent recordings would both take:
        // population writes go one at a time (readers, which take ACCESS SHARE, go on).
        sqlx::query("LOCK TABLE population_versions IN SHARE ROW EXCLUSIVE MODE")
            .execute(&mut *conn)
            .await?;
        let version: i64 = sqlx::query_scalar(
            "INSERT INTO population_versions (version, trained_at, published, verdict, reasons,
                 contributors, fingerprint, feedback_events, learner, policy, report)
             VALUES ((SELECT COALESCE(MAX(version), 0) + 1 FROM population_versions),
                     $1, $2, $3, $4, $5, $6, $7, $8, $9, $10)
             RETURNING version",
        )
        .bind(r.trained_at.to_rfc3339())
        .bind(passed)
        .bind(rows::verdict_name(r.verdict))
        .bind(rows::to_json(&r.reasons))
        .bind(rows::to_json(&contributors))
        .bind(&r.fingerprint[..])
        .bind(r.feedback_events)
        .bind(r.policy.learner().as_str())
        .bind(rows::to_json(&r.policy))
        .bind(rows::to_json(&r.report))
        .fetch_one(&mut *conn)
        .await?;
        // Keep the published version and the newest 50 candidates.
        sqlx::query(
            "DELETE FROM population_versions WHERE version <= $1 AND version IS DISTINCT FROM
                 (SELECT MAX(version) FROM population_versions WHERE published)",
        )
        .bind(version - super::models::VERSIONS_KEPT)
        .execute(&mut *conn)
        .await?;
        let changes = if passed {
            vec![Change::PopulationPublished(ServedPolicy {
                version,
                policy: r.policy.clone(),
            })]
        } else {
            Vec::new()
        };
        Ok((Some(version), changes))
    }
}

#[async_trait]
impl PopulationModels for PostgresStore {
    async fn population_inputs(&self) -> Result<Vec<PopulationInput>, StoreError> {
        // `WHERE contributes` is the predicate of the partial index user_state_contributes.
        let rows = sqlx::query(
            "SELECT user_id, trained_through FROM user_state WHERE contributes ORDER BY user_id",
        )
        .fetch_all(&self.pool)
        .await
        .during("reading the population model's inputs")?;
        rows.iter()
            .map(|r| {
                Ok(PopulationInput {
                    user_id: rows::user_id(r, "user_id")?,
                    covered_seq: r.try_get("trained_through")?,
                })
            })
            .collect()
    }

    async fn sampled_feedback(
        &self,
        inputs: &[PopulationInput],
        max: usize,
        seed: u64,
    ) -> Result<Vec<(String, Feedback)>, StoreError> {
        let users: Vec<&str> = inputs.iter().map(|i| i.user_id.as_str()).collect();
        let covered: Vec<i64> = inputs.iter().map(|i| i.covered_seq).collect();
        // The draw is SQLite's: a multiplicative hash of the event's seq offset by the seed,
        // below 2^31; its largest product is under 2^63, so BIGINT does not overflow either.
        // The inputs are two parallel arrays unnested into rows, each joined to its user's
        // feedback up to its seq through the index feedback_by_user (user_id, seq). ORDER BY
        // with LIMIT keeps only the `max` lowest draws while it reads (a bounded top-N
        // sort), so the server's memory is bounded by the sample as well.
        let mut stream = sqlx::query(
            "SELECT user_id, event_id, front_gap_m, rear_gap_m, rear_speed_kph, action, reward,
                    logged_propensity
             FROM (SELECT f.seq, f.user_id, f.event_id, f.front_gap_m, f.rear_gap_m,
                          f.rear_speed_kph, f.action, f.reward, f.logged_propensity,
                          (((f.seq % 2147483648) + $3) * 1103515245) % 2147483648 AS draw
                   FROM UNNEST($1::text[], $2::bigint[]) AS j(user_id, covered_seq)
                   JOIN feedback f ON f.user_id = j.user_id AND f.seq <= j.covered_seq
                   ORDER BY draw, f.seq LIMIT $4) AS sample
             ORDER BY seq",
        )
        .bind(users)
        .bind(covered)
        .bind(i64::try_from(seed % (1 << 31)).unwrap_or(0))
        .bind(i64::try_from(max).unwrap_or(i64::MAX))
        .fetch(&self.pool);
        // Row by row: the sample is all that is held, not the driver's rows as well.
        let mut sample = Vec::with_capacity(max.min(1 << 16));
        while let Some(r) = stream.try_next().await.during("reading pooled feedback")? {
            let user: String = r.try_get("user_id")?;
            let event: String = r.try_get("event_id")?;
            sample.push((
                format!("{user}/{event}"),
                Feedback {
                    context: rows::context(&r)?,
                    action: rows::action(&r)?,
                    reward: rows::reward(&r)?,
                    propensity: r.try_get("logged_propensity")?,
                },
            ));
        }
        Ok(sample)
    }

    async fn record_population(&self, record: PopulationRecord) -> Result<Option<i64>, StoreError> {
        self.write(RecordPopulation(record)).await
    }

    async fn published_population(&self) -> Result<Option<ServedPolicy>, StoreError> {
        let row = sqlx::query(
            "SELECT version, policy FROM population_versions WHERE published
             ORDER BY version DESC LIMIT 1",
        )
        .fetch_optional(&self.pool)
        .await
        .during("reading the published population model")?;
        row.map(|r| {
            Ok(ServedPolicy {
                version: r.try_get("version")?,
                policy: rows::policy(&r)?,
            })
        })
        .transpose()
    }

    async fn population_model(&self) -> Result<PopulationRow, StoreError> {
        let rows = sqlx::query(
            "SELECT version, trained_at, published, verdict, reasons, contributors, fingerprint,
                    feedback_events, policy, report
             FROM population_versions
             WHERE version = (SELECT MAX(version) FROM population_versions)
                OR version = (SELECT MAX(version) FROM population_versions WHERE published)
             ORDER BY version",
        )
        .fetch_all(&self.pool)
        .await
        .during("reading the population model")?;
        let mut out = PopulationRow::default();
        for r in &rows {
            let v = rows::population_version(r)?;
            if v.published {
                out.active = Some(v.clone());
            }
            out.latest = Some(v);
        }
        Ok(out)
    }
}
