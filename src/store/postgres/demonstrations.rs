//! Demonstrations in PostgreSQL: the `demonstrations` table, idempotent by (user, event id)
//! as feedback is. Appends run in transactions of their own, possibly at the same time as
//! another append of the same event: the insert is `ON CONFLICT DO NOTHING`, and the loser
//! of that race reads the winner's row to tell a retry from a conflict, as if it had come
//! second.

use async_trait::async_trait;
use sqlx::PgConnection;

use super::{Applied, PostgresStore, WriteJob};
use crate::domain::ids::UserId;
use crate::learn::Demonstration;
use crate::store::demonstrations::{NewDemonstration, StoredDemonstration};
use crate::store::error::During;
use crate::store::rows::{self, Columns};
use crate::store::{Appended, Change, Demonstrations, StoreError};

/// The stored demonstration with `d`'s user and event id, as a retry (the same fields) or a
/// conflict; `None` when there is none.
async fn existing(
    conn: &mut PgConnection,
    d: &NewDemonstration,
) -> Result<Option<Appended<StoredDemonstration>>, StoreError> {
    let row = sqlx::query(
        "SELECT event_id, user_id, front_gap_m, rear_gap_m, rear_speed_kph, action, occurred_at,
                received_at, fingerprint
         FROM demonstrations WHERE user_id = $1 AND event_id = $2",
    )
    .bind(d.user_id.as_str())
    .bind(d.event_id.as_str())
    .fetch_optional(&mut *conn)
    .await?;
    let Some(row) = row else {
        return Ok(None);
    };
    Ok(Some(if d.is_retry_of(&row.bytes("fingerprint")?) {
        Appended::Duplicate(StoredDemonstration {
            event_id: row.text("event_id")?,
            user_id: row.text("user_id")?,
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
    }))
}

/// Appends a demonstration, or tells a retry (the same fields) from a conflict.
struct AppendDemonstration(NewDemonstration);

#[async_trait]
impl WriteJob for AppendDemonstration {
    type Output = Appended<StoredDemonstration>;
    const OPERATION: &'static str = "appending a demonstration";

    async fn apply(&self, conn: &mut PgConnection) -> Result<Applied<Self::Output>, StoreError> {
        let d = &self.0;
        if let Some(outcome) = existing(conn, d).await? {
            return Ok((outcome, Vec::new()));
        }
        // Holds the user's row, so an erasure waits for this append instead of failing it.
        super::users::ensure_user(conn, &d.user_id, &d.received_at).await?;
        let [front, rear, speed] = d.context.values();
        let inserted = sqlx::query(
            "INSERT INTO demonstrations (event_id, user_id, front_gap_m, rear_gap_m, rear_speed_kph,
                 action, occurred_at, received_at, fingerprint)
             VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9)
             ON CONFLICT (user_id, event_id) DO NOTHING",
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
        .await?
        .rows_affected();
        if inserted == 0 {
            // Another append of this event committed since the first read (the insert
            // waited for it). The user's row is held, so no erasure can have removed it.
            let outcome = existing(conn, d).await?.ok_or_else(|| {
                StoreError::corrupt("a demonstration that blocked the insert is not stored")
            })?;
            return Ok((outcome, Vec::new()));
        }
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
impl Demonstrations for PostgresStore {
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
        let ids: Vec<&str> = users.iter().map(UserId::as_str).collect();
        let rows = sqlx::query(
            "SELECT user_id, front_gap_m, rear_gap_m, rear_speed_kph, action FROM demonstrations
             WHERE user_id = ANY($1::text[]) ORDER BY user_id, seq",
        )
        .bind(&ids)
        .fetch_all(&self.pool)
        .await
        .during("reading demonstrations")?;
        rows::demonstrations_by_user(users, &rows)
    }

    async fn users_with_demonstrations(&self, limit: u32) -> Result<Vec<UserId>, StoreError> {
        let rows =
            sqlx::query("SELECT DISTINCT user_id FROM demonstrations ORDER BY user_id LIMIT $1")
                .bind(i64::from(limit))
                .fetch_all(&self.pool)
                .await
                .during("listing users with demonstrations")?;
        rows.iter().map(|r| rows::user_id(r, "user_id")).collect()
    }
}
