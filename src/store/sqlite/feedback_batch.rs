//! Appending a run of feedback events in two round trips to SQLite's thread, whatever the
//! run's length: one query reads everything the run could collide with, one script writes
//! it all. Under load each round trip waits for that thread to be scheduled, and those
//! waits, not the fsync, are what limit a group commit (measured: ~0.6 ms a round trip on two
//! busy cores). The outcome is the same as appending the events one after another: a later
//! event in the run sees the earlier ones.

use std::collections::{HashMap, HashSet};

use sqlx::{Row, SqliteConnection};

use super::rows;
use super::writes::{CREATE_USERS_SQL, NewUsers};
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

/// What the run's ids already refer to in the database.
#[derive(Default)]
struct Known {
    /// Stored events by (user, event id), with their fingerprints.
    events: HashMap<Key, (Vec<u8>, StoredFeedback)>,
    /// Redeemed decisions by (user, decision id), with the redeeming event id.
    redeemed: HashMap<Key, String>,
    /// Users that exist.
    users: HashSet<String>,
}

/// One query for the events, decisions and users the run names.
async fn lookup(conn: &mut SqliteConnection, run: &[&NewFeedback]) -> Result<Known, StoreError> {
    let keys: Vec<(&str, &str)> = run
        .iter()
        .map(|f| (f.user_id.as_str(), f.event_id.as_str()))
        .collect();
    let decisions: Vec<(&str, &str)> = run
        .iter()
        .filter_map(|f| f.decision_id.as_deref().map(|d| (f.user_id.as_str(), d)))
        .collect();
    let users: Vec<&str> = run.iter().map(|f| f.user_id.as_str()).collect();
    let mut known = Known::default();
    for row in sqlx::query(
        "SELECT 'event' AS kind, f.event_id, f.user_id, f.decision_id, f.front_gap_m, f.rear_gap_m,
                f.rear_speed_kph, f.action, f.reward, f.propensity, f.policy_source,
                f.model_version, f.occurred_at, f.received_at, f.fingerprint
         FROM json_each(?) j JOIN feedback f
           ON f.user_id = json_extract(j.value, '$[0]') AND f.event_id = json_extract(j.value, '$[1]')
         UNION ALL
         SELECT 'decision', f.event_id, f.user_id, f.decision_id, NULL, NULL, NULL, NULL, NULL,
                NULL, NULL, NULL, NULL, NULL, NULL
         FROM json_each(?) j JOIN feedback f
           ON f.user_id = json_extract(j.value, '$[0]') AND f.decision_id = json_extract(j.value, '$[1]')
         UNION ALL
         SELECT 'user', NULL, user_id, NULL, NULL, NULL, NULL, NULL, NULL, NULL, NULL, NULL, NULL,
                NULL, NULL
         FROM users WHERE user_id IN (SELECT value FROM json_each(?))",
    )
    .bind(rows::to_json(&keys))
    .bind(rows::to_json(&decisions))
    .bind(rows::to_json(&users))
    .fetch_all(&mut *conn)
    .await?
    {
        let kind: String = row.try_get("kind")?;
        match kind.as_str() {
            "event" => {
                let fingerprint: Vec<u8> = row.try_get("fingerprint")?;
                let event = super::writes::stored_feedback(&row)?;
                known.events.insert(
                    (event.user_id.clone(), event.event_id.clone()),
                    (fingerprint, event),
                );
            }
            "decision" => {
                known.redeemed.insert(
                    (row.try_get("user_id")?, row.try_get("decision_id")?),
                    row.try_get("event_id")?,
                );
            }
            _ => {
                known.users.insert(row.try_get("user_id")?);
            }
        }
    }
    Ok(known)
}

/// Appends `run` in order and marks its users for retraining.
pub async fn append_run(
    conn: &mut SqliteConnection,
    run: &[&NewFeedback],
) -> Result<Vec<Appended<StoredFeedback>>, StoreError> {
    let Known {
        events: existing,
        mut redeemed,
        users: known,
    } = lookup(conn, run).await?;

    // Decide each event in order, as one-by-one appends would.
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
    write_created(conn, run, &created, &known).await?;
    Ok(outcomes
        .into_iter()
        .enumerate()
        .map(|(i, o)| o.unwrap_or_else(|| Appended::Created(stored(run[i]))))
        .collect())
}

/// Feedback rows in one multi-row INSERT: 14 values a row, 1 000 rows stay far below
/// SQLite's limit of bound values.
const ROWS_PER_INSERT: usize = 1000;

/// One script for the whole run: new users (with their incarnations and state rows), the
/// events, and one retrain mark per user. Placeholders are bound in the order they appear.
async fn write_created(
    conn: &mut SqliteConnection,
    run: &[&NewFeedback],
    created: &[usize],
    known: &HashSet<String>,
) -> Result<(), StoreError> {
    let mut seen = HashSet::new();
    let new_users: Vec<&str> = created
        .iter()
        .map(|&i| run[i].user_id.as_str())
        .filter(|u| !known.contains(*u) && seen.insert(*u))
        .collect();
    let mut sql = String::new();
    if !new_users.is_empty() {
        sql.push_str(CREATE_USERS_SQL);
    }
    for chunk in created.chunks(ROWS_PER_INSERT) {
        sql.push_str(
            "INSERT INTO feedback (event_id, user_id, decision_id, front_gap_m, rear_gap_m,
                 rear_speed_kph, action, reward, propensity, policy_source, model_version,
                 occurred_at, received_at, fingerprint) VALUES ",
        );
        sql.push_str(&vec!["(?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)"; chunk.len()].join(", "));
        sql.push(';');
    }
    // A mark covers every feedback seq up to the newest stored: a retrain that loads the
    // user's events up to it has seen all of this run's.
    sql.push_str(
        "INSERT INTO retrain_marks (user_id, first_ms, last_ms, last_seq)
             SELECT json_extract(value, '$[0]'), json_extract(value, '$[1]'),
                    json_extract(value, '$[2]'), (SELECT MAX(seq) FROM feedback)
             FROM json_each(?) WHERE true
             ON CONFLICT (user_id) DO UPDATE SET last_ms = excluded.last_ms,
                 last_seq = MAX(last_seq, excluded.last_seq);",
    );

    let mut q = sqlx::query(sqlx::AssertSqlSafe(sql));
    if !new_users.is_empty() {
        let new = NewUsers::new(&new_users, &run[created[0]].received_at);
        q = q
            .bind(new.created_at)
            .bind(new.numbered)
            .bind(new.count)
            .bind(new.users);
    }
    for &i in created {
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
    // (first and last receipt ms) per user, in first-seen order.
    let mut marks: Vec<(&str, i64, i64)> = Vec::new();
    let mut at: HashMap<&str, usize> = HashMap::new();
    for &i in created {
        let f = run[i];
        let ms = f.received_at.unix_ms();
        match at.get(f.user_id.as_str()) {
            Some(&k) => marks[k] = (marks[k].0, marks[k].1.min(ms), marks[k].2.max(ms)),
            None => {
                at.insert(f.user_id.as_str(), marks.len());
                marks.push((f.user_id.as_str(), ms, ms));
            }
        }
    }
    q.bind(rows::to_json(&marks)).execute(&mut *conn).await?;
    Ok(())
}
