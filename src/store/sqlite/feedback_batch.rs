//! Appending a run of feedback events with a handful of statements for the whole run rather
//! than several per event: each statement is a round trip to SQLite's thread, and those round
//! trips, not the fsync, are what limit a group commit. The outcome is the same as appending
//! the events one after another: a later event in the run sees the earlier ones.

use std::collections::{HashMap, HashSet};

use sqlx::{Row, SqliteConnection};

use super::rows;
use crate::store::StoreError;
use crate::store::types::{Appended, NewFeedback, StoredFeedback};

type Key = (String, String);

fn stored(f: &NewFeedback) -> StoredFeedback {
    StoredFeedback {
        event_id: f.event_id.to_string(),
        user_id: f.user_id.to_string(),
        decision_id: f.decision_id.clone(),
        context: f.context,
        action: f.action,
        reward: f.reward,
        propensity: f.propensity,
        policy_source: f.policy_source,
        model_version: f.model_version,
        occurred_at: f.occurred_at,
        received_at: f.received_at,
    }
}

/// Appends `run` in order and marks its users for retraining.
pub async fn append_run(
    conn: &mut SqliteConnection,
    run: &[&NewFeedback],
) -> Result<Vec<Appended<StoredFeedback>>, StoreError> {
    // 1. Events already stored under these ids.
    let keys: Vec<(&str, &str)> = run
        .iter()
        .map(|f| (f.user_id.as_str(), f.event_id.as_str()))
        .collect();
    let mut existing: HashMap<Key, (Vec<u8>, StoredFeedback)> = HashMap::new();
    for row in sqlx::query(
        "SELECT f.event_id, f.user_id, f.decision_id, f.front_gap_m, f.rear_gap_m, f.rear_speed_kph,
                f.action, f.reward, f.propensity, f.policy_source, f.model_version, f.occurred_at,
                f.received_at, f.fingerprint
         FROM json_each(?) j JOIN feedback f
           ON f.user_id = json_extract(j.value, '$[0]') AND f.event_id = json_extract(j.value, '$[1]')",
    )
    .bind(rows::to_json(&keys))
    .fetch_all(&mut *conn)
    .await?
    {
        let fingerprint: Vec<u8> = row.try_get("fingerprint")?;
        let event = super::writes::stored_feedback(&row)?;
        existing.insert((event.user_id.clone(), event.event_id.clone()), (fingerprint, event));
    }
    // 2. Decisions already redeemed.
    let decisions: Vec<(&str, &str)> = run
        .iter()
        .filter_map(|f| f.decision_id.as_deref().map(|d| (f.user_id.as_str(), d)))
        .collect();
    let mut redeemed: HashMap<Key, String> = HashMap::new();
    if !decisions.is_empty() {
        for row in sqlx::query(
            "SELECT f.user_id, f.decision_id, f.event_id FROM json_each(?) j JOIN feedback f
               ON f.user_id = json_extract(j.value, '$[0]') AND f.decision_id = json_extract(j.value, '$[1]')",
        )
        .bind(rows::to_json(&decisions))
        .fetch_all(&mut *conn)
        .await?
        {
            redeemed.insert((row.try_get(0)?, row.try_get(1)?), row.try_get(2)?);
        }
    }

    // 3. Decide each event in order, as one-by-one appends would.
    let mut outcomes: Vec<Option<Appended<StoredFeedback>>> = Vec::with_capacity(run.len());
    let mut created: Vec<usize> = Vec::new();
    let mut created_keys: HashMap<Key, usize> = HashMap::new();
    for (i, f) in run.iter().enumerate() {
        let key = (f.user_id.to_string(), f.event_id.to_string());
        let earlier = created_keys
            .get(&key)
            .map(|&j| (run[j].fingerprint.to_vec(), stored(run[j])));
        let outcome = match earlier.or_else(|| existing.get(&key).cloned()) {
            Some((fingerprint, event)) if fingerprint == f.fingerprint => {
                Some(Appended::Duplicate(event))
            }
            Some(_) => Some(Appended::Conflict(format!(
                "event_id {} was already stored with other fields",
                f.event_id
            ))),
            None => f.decision_id.as_ref().and_then(|d| {
                redeemed.get(&(f.user_id.to_string(), d.clone())).map(|by| {
                    Appended::Conflict(format!("the decision was already redeemed by event {by}"))
                })
            }),
        };
        if outcome.is_none() {
            if let Some(d) = &f.decision_id {
                redeemed.insert((f.user_id.to_string(), d.clone()), f.event_id.to_string());
            }
            created_keys.insert(key, i);
            created.push(i);
        }
        outcomes.push(outcome);
    }
    if created.is_empty() {
        return Ok(outcomes.into_iter().flatten().collect());
    }

    // 4. Users seen for the first time.
    let users: Vec<&str> = {
        let mut seen = HashSet::new();
        created
            .iter()
            .map(|&i| run[i].user_id.as_str())
            .filter(|u| seen.insert(*u))
            .collect()
    };
    let mut known = HashSet::new();
    for row in
        sqlx::query("SELECT user_id FROM users WHERE user_id IN (SELECT value FROM json_each(?))")
            .bind(rows::to_json(&users))
            .fetch_all(&mut *conn)
            .await?
    {
        known.insert(row.try_get::<String, _>(0)?);
    }
    let new_users: Vec<&str> = users
        .iter()
        .copied()
        .filter(|u| !known.contains(*u))
        .collect();
    if !new_users.is_empty() {
        let n = new_users.len() as i64;
        let last: i64 = sqlx::query(
            "INSERT INTO meta (key, value) VALUES ('incarnation', ?1)
             ON CONFLICT (key) DO UPDATE SET value = value + ?1 RETURNING value",
        )
        .bind(n)
        .fetch_one(&mut *conn)
        .await?
        .try_get(0)?;
        let now = run[created[0]].received_at.to_rfc3339();
        let rows_json: Vec<(&str, i64)> = new_users
            .iter()
            .enumerate()
            .map(|(k, u)| (*u, last - n + 1 + k as i64))
            .collect();
        sqlx::query(
            "INSERT INTO users (user_id, incarnation, created_at)
             SELECT json_extract(value, '$[0]'), json_extract(value, '$[1]'), ? FROM json_each(?)",
        )
        .bind(&now)
        .bind(rows::to_json(&rows_json))
        .execute(&mut *conn)
        .await?;
        sqlx::query("INSERT INTO user_state (user_id) SELECT value FROM json_each(?)")
            .bind(rows::to_json(&new_users))
            .execute(&mut *conn)
            .await?;
    }

    // 5. One multi-row INSERT (14 values a row; a run is at most the writer's batch).
    let mut seqs: HashMap<Key, i64> = HashMap::new();
    for chunk in created.chunks(1000) {
        let mut sql = String::from(
            "INSERT INTO feedback (event_id, user_id, decision_id, front_gap_m, rear_gap_m,
                 rear_speed_kph, action, reward, propensity, policy_source, model_version,
                 occurred_at, received_at, fingerprint) VALUES ",
        );
        sql.push_str(&vec!["(?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)"; chunk.len()].join(", "));
        sql.push_str(" RETURNING seq, user_id, event_id");
        let mut q = sqlx::query(sqlx::AssertSqlSafe(sql));
        for &i in chunk {
            let f = run[i];
            let [front, rear, speed] = f.context.values();
            q = q
                .bind(f.event_id.as_str())
                .bind(f.user_id.as_str())
                .bind(f.decision_id.as_deref())
                .bind(front)
                .bind(rear)
                .bind(speed)
                .bind(f.action.as_str())
                .bind(f.reward.as_i64())
                .bind(f.propensity)
                .bind(f.policy_source.map(|s| s.as_str()))
                .bind(f.model_version)
                .bind(f.occurred_at.to_rfc3339())
                .bind(f.received_at.to_rfc3339())
                .bind(&f.fingerprint[..]);
        }
        for row in q.fetch_all(&mut *conn).await? {
            seqs.insert((row.try_get(1)?, row.try_get(2)?), row.try_get(0)?);
        }
    }

    // 6. One retrain mark per user, at its newest event.
    // (newest seq, first and last receipt ms) per user.
    let mut marks: HashMap<&str, (i64, i64, i64)> = HashMap::new();
    for &i in &created {
        let f = run[i];
        let seq = seqs
            .get(&(f.user_id.to_string(), f.event_id.to_string()))
            .copied()
            .unwrap_or(0);
        let ms = f.received_at.unix_ms();
        let entry = marks.entry(f.user_id.as_str()).or_insert((0, ms, ms));
        *entry = (entry.0.max(seq), entry.1.min(ms), entry.2.max(ms));
    }
    let marks_json: Vec<(&str, i64, i64, i64)> = marks
        .iter()
        .map(|(u, (seq, first, last))| (*u, *seq, *first, *last))
        .collect();
    sqlx::query(
        "INSERT INTO retrain_marks (user_id, first_ms, last_ms, last_seq)
         SELECT json_extract(value, '$[0]'), json_extract(value, '$[2]'), json_extract(value, '$[3]'),
                json_extract(value, '$[1]') FROM json_each(?) WHERE true
         ON CONFLICT (user_id) DO UPDATE SET last_ms = excluded.last_ms,
             last_seq = MAX(last_seq, excluded.last_seq)",
    )
    .bind(rows::to_json(&marks_json))
    .execute(&mut *conn)
    .await?;

    Ok(outcomes
        .into_iter()
        .enumerate()
        .map(|(i, o)| o.unwrap_or_else(|| Appended::Created(stored(run[i]))))
        .collect())
}
