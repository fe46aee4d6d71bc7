//! Users' models in SQLite: `model_versions` holds every trained candidate (the newest 50 and
//! the active one are kept), `user_state` the latest gate run, the active version and the seq
//! the user is trained through.

use async_trait::async_trait;
use sqlx::{Row, SqliteConnection};

use super::SqliteStore;
use super::group_commit::{Applied, WriteJob};
use crate::domain::ids::UserId;
use crate::learn::gate::Verdict;
use crate::store::error::During;
use crate::store::models::{
    GateRecord, GateRecorded, GateRun, ServedPolicy, UserModelRow, VersionRow,
};
use crate::store::rows;
use crate::store::{Change, Models, StoreError};

/// Versions kept per user (the active one is kept regardless).
pub(super) const VERSIONS_KEPT: i64 = 50;

/// The columns [`rows::version`] decodes.
const VERSION_COLUMNS: &str = "version, trained_at, published, verdict, reasons, feedback_events, \
     consistency_ratio, policy, report";

/// Records a gate run: the candidate as a new version, published when it passed, and the
/// user's state; nothing when the user was erased (or erased and re-created) meanwhile.
struct RecordGate(GateRecord);

#[async_trait]
impl WriteJob for RecordGate {
    type Output = GateRecorded;
    const OPERATION: &'static str = "recording a gate run";

    async fn apply(
        &self,
        conn: &mut SqliteConnection,
    ) -> Result<Applied<GateRecorded>, StoreError> {
        let r = &self.0;
        let user = r.job.user_id.as_str();
        let state = sqlx::query(
            "SELECT COALESCE(s.latest_version, 0) FROM users u LEFT JOIN user_state s USING (user_id)
             WHERE u.user_id = ? AND u.incarnation = ?",
        )
        .bind(user)
        .bind(r.job.incarnation)
        .fetch_optional(&mut *conn)
        .await?;
        let Some(state) = state else {
            return Ok((GateRecorded::Gone, Vec::new()));
        };
        // After the user: an erasure deletes the lease with the user, so a run it overtook
        // is Gone, not LeaseLost.
        if let Some(lease) = &r.lease
            && !super::leases::holds_retrain(conn, user, lease).await?
        {
            return Ok((GateRecorded::LeaseLost, Vec::new()));
        }

        let latest: i64 = state.try_get(0)?;
        let passed = r.verdict == Verdict::Passed;
        let mut changes = Vec::new();
        let mut version = None;
        if let Some((policy, report)) = &r.candidate {
            let v = latest + 1;
            version = Some(v);
            sqlx::query(
                "INSERT INTO model_versions (user_id, version, trained_at, published, verdict, reasons,
                     feedback_events, consistency_ratio, learner, policy, report)
                 VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            )
            .bind(user)
            .bind(v)
            .bind(r.evaluated_at.to_rfc3339())
            .bind(i64::from(passed))
            .bind(rows::verdict_name(r.verdict))
            .bind(rows::to_json(&r.reasons))
            .bind(r.feedback_events)
            .bind(r.consistency_ratio)
            .bind(policy.learner().as_str())
            .bind(rows::to_json(policy))
            .bind(rows::to_json(report))
            .execute(&mut *conn)
            .await?;
            if passed {
                changes.push(Change::Published {
                    user_id: r.job.user_id.clone(),
                    policy: ServedPolicy {
                        version: v,
                        policy: policy.clone(),
                    },
                });
            }
        }
        let published_version = version.filter(|_| passed);
        // The first gate run creates the state row. A version is the latest + 1, so the larger
        // of the two is the new latest whether or not this run trained a candidate.
        sqlx::query(
            "INSERT INTO user_state (user_id, active_version, latest_version, verdict, reasons,
                 gate_passed, contributes, consistency_ratio, trained_through, evaluated_at, span,
                 step, active_accuracy)
             VALUES (?, ?, COALESCE(?, 0), ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)
             ON CONFLICT (user_id) DO UPDATE SET
                 active_version = COALESCE(excluded.active_version, active_version),
                 active_accuracy = CASE WHEN excluded.active_version IS NULL THEN active_accuracy
                     ELSE excluded.active_accuracy END,
                 latest_version = MAX(latest_version, excluded.latest_version),
                 verdict = excluded.verdict, reasons = excluded.reasons, step = excluded.step,
                 gate_passed = excluded.gate_passed, contributes = excluded.contributes,
                 consistency_ratio = excluded.consistency_ratio,
                 trained_through = excluded.trained_through, evaluated_at = excluded.evaluated_at,
                 span = excluded.span",
        )
        .bind(user)
        .bind(published_version)
        .bind(version)
        .bind(rows::verdict_name(r.verdict))
        .bind(rows::to_json(&r.reasons))
        .bind(i64::from(passed))
        .bind(i64::from(r.contributes))
        .bind(r.consistency_ratio)
        .bind(r.job.covered_seq)
        .bind(r.evaluated_at.to_rfc3339())
        .bind(r.span.as_ref().map(rows::to_json))
        .bind(r.step.as_str())
        .bind(r.published_accuracy())
        .execute(&mut *conn)
        .await?;
        let (train, validation) = r.accuracies();
        // The run numbers are the primary key's range per user: the next one and the
        // trimming below read and delete a range of it.
        sqlx::query(
            "INSERT INTO gate_verdicts (user_id, run, evaluated_at, verdict, step, reasons,
                 feedback_events, consistency_ratio, span, train_accuracy, validation_accuracy,
                 version, published)
             VALUES (?1, (SELECT COALESCE(MAX(run), 0) + 1 FROM gate_verdicts WHERE user_id = ?1),
                 ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12)",
        )
        .bind(user)
        .bind(r.evaluated_at.to_rfc3339())
        .bind(rows::verdict_name(r.verdict))
        .bind(r.step.as_str())
        .bind(rows::to_json(&r.reasons))
        .bind(r.feedback_events)
        .bind(r.consistency_ratio)
        .bind(r.span.as_ref().map(rows::to_json))
        .bind(train)
        .bind(validation)
        .bind(version)
        .bind(i64::from(published_version.is_some()))
        .execute(&mut *conn)
        .await?;
        sqlx::query(
            "DELETE FROM gate_verdicts WHERE user_id = ?1
               AND run <= (SELECT MAX(run) FROM gate_verdicts WHERE user_id = ?1) - ?2",
        )
        .bind(user)
        .bind(crate::store::models::VERDICTS_KEPT)
        .execute(&mut *conn)
        .await?;
        if let Some(v) = version {
            sqlx::query(
                "DELETE FROM model_versions WHERE user_id = ? AND version <= ?
                   AND version IS NOT (SELECT active_version FROM user_state WHERE user_id = ?)",
            )
            .bind(user)
            .bind(v - VERSIONS_KEPT)
            .bind(user)
            .execute(&mut *conn)
            .await?;
        }
        Ok((
            GateRecorded::Recorded {
                version,
                published: published_version.is_some(),
            },
            changes,
        ))
    }
}

#[async_trait]
impl Models for SqliteStore {
    async fn record_gate(&self, record: GateRecord) -> Result<GateRecorded, StoreError> {
        self.write(RecordGate(record)).await
    }

    async fn user_model(&self, user: &UserId) -> Result<Option<UserModelRow>, StoreError> {
        let mut tx = self.pool.begin().await.during("reading a user's model")?;
        let state = sqlx::query(
            "SELECT s.active_version, COALESCE(s.latest_version, 0) AS latest_version, s.verdict,
                    s.reasons, s.consistency_ratio, s.evaluated_at, s.span,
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
            .map(rows::demonstration)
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
    async fn gate_history(&self, user: &UserId, limit: u32) -> Result<Vec<GateRun>, StoreError> {
        let query = format!(
            "SELECT * FROM (SELECT {} FROM gate_verdicts WHERE user_id = ?
                 ORDER BY run DESC LIMIT ?) AS recent ORDER BY run",
            rows::GATE_RUN_COLUMNS
        );
        let rows = sqlx::query(sqlx::AssertSqlSafe(query))
            .bind(user.as_str())
            .bind(i64::from(limit))
            .fetch_all(&self.pool)
            .await
            .during("reading gate runs")?;
        rows.iter().map(rows::gate_run).collect()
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
            .await
            .during("reading model versions")?;
        rows.iter().map(rows::version).collect()
    }
    async fn active_policy(&self, user: &UserId) -> Result<Option<ServedPolicy>, StoreError> {
        let row = sqlx::query(
            "SELECT v.version, v.policy FROM user_state s
             JOIN model_versions v ON v.user_id = s.user_id AND v.version = s.active_version
             WHERE s.user_id = ?",
        )
        .bind(user.as_str())
        .fetch_optional(&self.pool)
        .await
        .during("reading a user's published model")?;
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
        .await
        .during("reading published models")?;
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
}
