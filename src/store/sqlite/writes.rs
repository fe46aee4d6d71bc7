//! The write operations, each run inside the writer's batch transaction.
//!
//! They run one after another on the same connection, so a later operation in a batch sees
//! the earlier ones (two posts of one event id in one batch are a create and a duplicate).

use sqlx::{Row, SqliteConnection};

use super::rows;
use crate::domain::ids::UserId;
use crate::domain::timestamp::Timestamp;
use crate::store::types::{
    Appended, GateRecord, GateRecorded, NewDemonstration, PopulationRecord, ServedPolicy,
    StoredDemonstration, StoredFeedback,
};
use crate::store::{Change, StoreError};

/// Errors inside a batch: a database failure aborts the whole batch.
pub type WriteResult<T> = Result<T, StoreError>;

/// Versions kept per user (the active one is kept regardless).
const VERSIONS_KEPT: i64 = 50;

/// Creates the users of a JSON list that do not exist yet, each with the next incarnation:
/// the k-th new user (from 1, in list order) gets the stored counter + k, and the counter
/// moves on to the newest incarnation. Bind [`NewUsers`]' values: creation time, the list.
/// When every user exists already (`changes()` of the first statement is 0), the counter row
/// is left alone: rewriting it unchanged would still dirty its page in the commit. The MAX is
/// a subquery so that it stays one index seek: `MAX(..) FROM users HAVING ..` scans every
/// user (measured: feedback beside decision load fell from ≈2 180 to ≈1 750 events/s).
///
/// A user's `user_state` row is written by its first gate run (or import), not here: for a
/// new user's first event it would be one more random B-tree leaf in the commit (measured:
/// +6–8 % feedback events/s without it). Readers join it with LEFT JOIN.
pub const CREATE_USERS_SQL: &str = "INSERT INTO users (user_id, incarnation, created_at)
         SELECT j.value, COALESCE((SELECT value FROM meta WHERE key = 'incarnation'), 0)
                    + row_number() OVER (ORDER BY j.key), ?
         FROM json_each(?) j WHERE NOT EXISTS (SELECT 1 FROM users u WHERE u.user_id = j.value);
     INSERT INTO meta (key, value)
         SELECT 'incarnation', COALESCE((SELECT MAX(incarnation) FROM users), 0)
         WHERE changes() > 0
         ON CONFLICT (key) DO UPDATE SET value = MAX(value, excluded.value);";

/// The values [`CREATE_USERS_SQL`] binds.
pub struct NewUsers {
    pub created_at: String,
    pub users: String,
}

impl NewUsers {
    /// For `users` (distinct), created at `at` if they do not exist.
    pub fn new(users: &[&str], at: &Timestamp) -> Self {
        Self {
            created_at: at.to_rfc3339(),
            users: rows::to_json(&users),
        }
    }
}

/// Creates the user if it does not exist.
async fn ensure_user(
    conn: &mut SqliteConnection,
    user: &UserId,
    now: &Timestamp,
) -> WriteResult<()> {
    let new = NewUsers::new(&[user.as_str()], now);
    sqlx::query(CREATE_USERS_SQL)
        .bind(new.created_at)
        .bind(new.users)
        .execute(&mut *conn)
        .await?;
    Ok(())
}

pub fn stored_feedback(row: &sqlx::sqlite::SqliteRow) -> WriteResult<StoredFeedback> {
    let source: Option<String> = row.try_get("policy_source")?;
    Ok(StoredFeedback {
        event_id: row.try_get("event_id")?,
        user_id: row.try_get("user_id")?,
        decision_id: row.try_get("decision_id")?,
        context: rows::context(row)?,
        action: rows::action(row)?,
        reward: rows::reward(row)?,
        propensity: row.try_get("propensity")?,
        policy_source: source
            .as_deref()
            .and_then(crate::store::types::PolicySource::parse),
        model_version: row.try_get("model_version")?,
        occurred_at: rows::timestamp(row, "occurred_at")?,
        received_at: rows::timestamp(row, "received_at")?,
    })
}

pub async fn append_demonstration(
    conn: &mut SqliteConnection,
    d: &NewDemonstration,
) -> WriteResult<(Appended<StoredDemonstration>, Vec<Change>)> {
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
        let outcome = if fingerprint == d.fingerprint {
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
    ensure_user(conn, &d.user_id, &d.received_at).await?;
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

pub async fn erase_user(
    conn: &mut SqliteConnection,
    user: &UserId,
) -> WriteResult<(bool, Vec<Change>)> {
    super::tokens::revoke_for_user(conn, user, &Timestamp::now()).await?;
    let deleted = sqlx::query("DELETE FROM users WHERE user_id = ?")
        .bind(user.as_str())
        .execute(&mut *conn)
        .await?
        .rows_affected();
    Ok((deleted > 0, vec![Change::Erased(user.clone())]))
}

pub async fn record_gate(
    conn: &mut SqliteConnection,
    r: &GateRecord,
) -> WriteResult<(GateRecorded, Vec<Change>)> {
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
    let latest: i64 = state.try_get(0)?;
    let passed = r.verdict == crate::learn::gate::Verdict::Passed;
    let mut changes = Vec::new();
    let mut version = None;
    if let Some((policy, report)) = &r.candidate {
        let v = latest + 1;
        version = Some(v);
        sqlx::query(
            "INSERT INTO model_versions (user_id, version, trained_at, published, verdict, reasons,
                 feedback_events, consistency_ratio, policy, report)
             VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
        )
        .bind(user)
        .bind(v)
        .bind(r.evaluated_at.to_rfc3339())
        .bind(i64::from(passed))
        .bind(rows::verdict_name(r.verdict))
        .bind(rows::to_json(&r.reasons))
        .bind(r.feedback_events)
        .bind(r.consistency_ratio)
        .bind(rows::to_json(policy))
        .bind(rows::to_json(report))
        .execute(&mut *conn)
        .await?;
        if passed {
            changes.push(Change::Published {
                user_id: r.job.user_id.clone(),
                policy: ServedPolicy {
                    version: v,
                    policy: *policy,
                },
            });
        }
    }
    let published_version = version.filter(|_| passed);
    // The first gate run creates the state row. A version is the latest + 1, so the larger
    // of the two is the new latest whether or not this run trained a candidate.
    sqlx::query(
        "INSERT INTO user_state (user_id, active_version, latest_version, verdict, reasons,
             gate_passed, contributes, consistency_ratio, trained_through, evaluated_at)
         VALUES (?, ?, COALESCE(?, 0), ?, ?, ?, ?, ?, ?, ?)
         ON CONFLICT (user_id) DO UPDATE SET
             active_version = COALESCE(excluded.active_version, active_version),
             latest_version = MAX(latest_version, excluded.latest_version),
             verdict = excluded.verdict, reasons = excluded.reasons,
             gate_passed = excluded.gate_passed, contributes = excluded.contributes,
             consistency_ratio = excluded.consistency_ratio,
             trained_through = excluded.trained_through, evaluated_at = excluded.evaluated_at",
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

/// Moves the retrain watermark up to `seq`, never down.
pub async fn advance_watermark(conn: &mut SqliteConnection, seq: i64) -> WriteResult<()> {
    sqlx::query(
        "INSERT INTO meta (key, value) VALUES ('retrain_watermark', ?)
         ON CONFLICT (key) DO UPDATE SET value = MAX(value, excluded.value)",
    )
    .bind(seq)
    .execute(&mut *conn)
    .await?;
    Ok(())
}

pub async fn record_population(
    conn: &mut SqliteConnection,
    r: &PopulationRecord,
) -> WriteResult<(i64, Vec<Change>)> {
    let passed = r.verdict == crate::learn::gate::Verdict::Passed;
    let contributors: Vec<&str> = r.contributors.iter().map(UserId::as_str).collect();
    let version: i64 = sqlx::query(
        "INSERT INTO population_versions (version, trained_at, published, verdict, reasons,
             contributors, fingerprint, feedback_events, policy, report)
         VALUES ((SELECT COALESCE(MAX(version), 0) + 1 FROM population_versions),
                 ?, ?, ?, ?, ?, ?, ?, ?, ?)
         RETURNING version",
    )
    .bind(r.trained_at.to_rfc3339())
    .bind(i64::from(passed))
    .bind(rows::verdict_name(r.verdict))
    .bind(rows::to_json(&r.reasons))
    .bind(rows::to_json(&contributors))
    .bind(&r.fingerprint[..])
    .bind(r.feedback_events)
    .bind(rows::to_json(&r.policy))
    .bind(rows::to_json(&r.report))
    .fetch_one(&mut *conn)
    .await?
    .try_get(0)?;
    // Keep the published version and the newest 50 candidates.
    sqlx::query(
        "DELETE FROM population_versions WHERE version <= ? AND version IS NOT
             (SELECT MAX(version) FROM population_versions WHERE published = 1)",
    )
    .bind(version - VERSIONS_KEPT)
    .execute(&mut *conn)
    .await?;
    let changes = if passed {
        vec![Change::PopulationPublished(ServedPolicy {
            version,
            policy: r.policy,
        })]
    } else {
        Vec::new()
    };
    Ok((version, changes))
}

pub async fn decision_secret(conn: &mut SqliteConnection, fresh: &[u8]) -> WriteResult<Vec<u8>> {
    sqlx::query(
        "INSERT INTO meta (key, value) VALUES ('decision_secret', ?) ON CONFLICT (key) DO NOTHING",
    )
    .bind(fresh)
    .execute(&mut *conn)
    .await?;
    let row = sqlx::query("SELECT value FROM meta WHERE key = 'decision_secret'")
        .fetch_one(&mut *conn)
        .await?;
    Ok(row.try_get(0)?)
}

pub async fn import_user(
    conn: &mut SqliteConnection,
    u: &crate::store::types::UserImport,
) -> WriteResult<Vec<Change>> {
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
                 reasons, feedback_events, consistency_ratio, policy, report)
             VALUES (?, 1, ?, 1, 'passed', '[\"imported\"]', ?, NULL, ?, ?)",
        )
        .bind(u.user_id.as_str())
        .bind(&at)
        .bind(u.feedback.len() as i64)
        .bind(rows::to_json(policy))
        .bind(rows::to_json(report))
        .execute(&mut *conn)
        .await?;
        sqlx::query(
            "INSERT INTO user_state (user_id, active_version, latest_version, verdict, reasons,
                 gate_passed, trained_through, evaluated_at)
             VALUES (?, 1, 1, 'passed', '[\"imported\"]', 1, ?, ?)
             ON CONFLICT (user_id) DO UPDATE SET active_version = 1,
                 latest_version = MAX(latest_version, 1), verdict = 'passed',
                 reasons = '[\"imported\"]', gate_passed = 1,
                 trained_through = excluded.trained_through, evaluated_at = excluded.evaluated_at",
        )
        .bind(u.user_id.as_str())
        .bind(last_seq)
        .bind(&at)
        .execute(&mut *conn)
        .await?;
        changes.push(Change::Published {
            user_id: u.user_id.clone(),
            policy: ServedPolicy {
                version: 1,
                policy: *policy,
            },
        });
    }
    Ok(changes)
}
