//! Demonstrations in SQLite: the `demonstrations` table, idempotent by (user, event id) as
//! feedback is.

use async_trait::async_trait;
use sqlx::{Row, SqliteConnection};

use super::SqliteStore;
use super::group_commit::{Applied, WriteJob};
use crate::domain::ids::UserId;
use crate::learn::Demonstration;
use crate::store::demonstrations::{NewDemonstration, StoredDemonstration};
use crate::store::error::During;
use crate::store::rows;
use crate::store::{Appended, Change, Demonstrations, StoreError};

/// The demonstrations of the users in a JSON array, user by user in the order stored.
const DEMONSTRATIONS_SQL: &str = "SELECT user_id, front_gap_m, rear_gap_m, rear_speed_kph, action
     FROM demonstrations WHERE user_id IN (SELECT value FROM json_each(?)) ORDER BY user_id, seq";

/// Appends a demonstration, or tells a retry (the same fields) from a conflict.
struct AppendDemonstration(NewDemonstration);

#[async_trait]
impl WriteJob for AppendDemonstration {
    type Output = Appended<StoredDemonstration>;
    const OPERATION: &'static str = "appending a demonstration";

    async fn apply(
        &self,
        conn: &mut SqliteConnection,
    ) -> Result<Applied<Self::Output>, StoreError> {
        let d = &self.0;
        let existing = sqlx::query(
            "SELECT event_id, user_id, front_gap_m, rear_gap_m, rear_speed_kph, action, occurred_at,
                    received_at, fingerprint
             FROM demonstrations WHERE user_id = ? AND event_id = ?",
        )
        .bind(d.user_id.as_str())
        .bind(d.event_id.as_str())
        .fetch_optional(&mut *conn)
        .await?;
        if let Some(row) = existing {
            let fingerprint: Vec<u8> = row.try_get("fingerprint")?;
            let outcome = if d.is_retry_of(&fingerprint) {
                Appended::Duplicate(StoredDemonstration {
                    event_id: row.try_get("event_id")?,
                    user_id: row.try_get("user_id")?,
                    context: rows::context(&row)?,
                    action: rows::action(&row)?,
                    occurred_at: rows::timestamp(&row, "occurred_at")?,
                    received_at: rows::timestamp(&row, "received_at")?,
                })
            } else {
                Appended::Conflict(format!(
                    "event_id {} was already stored with other fields",
                    d.event_id
                ))
            };
            return Ok((outcome, Vec::new()));
        }
        super::users::ensure_user(conn, &d.user_id, &d.received_at).await?;
        let [front, rear, speed] = d.context.values();
        sqlx::query(
            "INSERT INTO demonstrations (event_id, user_id, front_gap_m, rear_gap_m, rear_speed_kph,
                 action, occurred_at, received_at, fingerprint)
             VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
        )
        .bind(d.event_id.as_str())
        .bind(d.user_id.as_str())
        .bind(front)
        .bind(rear)
        .bind(speed)
        .bind(d.action.as_str())
        .bind(d.occurred_at.to_rfc3339())
        .bind(d.received_at.to_rfc3339())
        .bind(&d.fingerprint[..])
        .execute(&mut *conn)
        .await?;
        let stored = StoredDemonstration {
            event_id: d.event_id.to_string(),
            user_id: d.user_id.to_string(),
            context: d.context,
            action: d.action,
            occurred_at: d.occurred_at,
            received_at: d.received_at,
        };
        Ok((
            Appended::Created(stored),
            vec![Change::DemonstrationsChanged(d.user_id.clone())],
        ))
    }
}

#[async_trait]
impl Demonstrations for SqliteStore {
    async fn append_demonstration(
        &self,
        d: NewDemonstration,
    ) -> Result<Appended<StoredDemonstration>, StoreError> {
        self.write(AppendDemonstration(d)).await
    }

    async fn demonstrations(
        &self,
        users: &[UserId],
    ) -> Result<Vec<(UserId, Vec<Demonstration>)>, StoreError> {
        let ids = rows::to_json(&users.iter().map(UserId::as_str).collect::<Vec<_>>());
        let rows = sqlx::query(DEMONSTRATIONS_SQL)
            .bind(ids)
            .fetch_all(&self.pool)
            .await
            .during("reading demonstrations")?;
        rows::demonstrations_by_user(users, &rows)
    }
    async fn users_with_demonstrations(&self, limit: u32) -> Result<Vec<UserId>, StoreError> {
        let rows =
            sqlx::query("SELECT DISTINCT user_id FROM demonstrations ORDER BY user_id LIMIT ?")
                .bind(i64::from(limit))
                .fetch_all(&self.pool)
                .await
                .during("listing users with demonstrations")?;
        rows.iter().map(|r| rows::user_id(r, "user_id")).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::DEMONSTRATIONS_SQL;
    use crate::store::sqlite::test_support::{query_plan, temp_store};

    /// The evaluation reads 200 users' test sets at once: by index, in its order, no sort.
    #[tokio::test]
    async fn reading_test_sets_seeks_each_user_and_sorts_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let (store, _writer) = temp_store(&dir).await;
        let plan = query_plan(&store, "", DEMONSTRATIONS_SQL).await;
        assert!(
            plan.iter()
                .any(|s| s.starts_with("SEARCH demonstrations USING INDEX demonstrations_by_user")),
            "{plan:#?}"
        );
        assert!(!plan.iter().any(|s| s.contains("TEMP B-TREE")), "{plan:#?}");
    }
}
