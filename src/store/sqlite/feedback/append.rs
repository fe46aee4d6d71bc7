//! Appending a run of feedback events in one round trip to SQLite's thread, whatever the
//! run's length: one script opens the batch's transaction, creates the users it names,
//! inserts the events (an event id already stored, or a decision already redeemed, makes its
//! row a no-op), counts them and, when the run ends the batch, commits. A stored event is its
//! user's retrain mark (migration 0004), so nothing else is written. Under load each round
//! trip waits for that thread to be scheduled, and each row or statement result it sends back
//! wakes the writer's thread, so round trips and the pages a commit writes, not the fsync,
//! limit a group commit. Only a run in which some events did not go in (retries and
//! conflicts, rare) takes two more queries, to tell them apart.
//!
//! The outcome is the same as appending the events one after another: a later event in the
//! run sees the earlier ones, because SQLite inserts a multi-row VALUES list row by row.

use std::collections::{HashMap, HashSet};

use sqlx::{Row, SqliteConnection};

use crate::store::append_outcome::{self, Key, Known};
use crate::store::feedback::{NewFeedback, StoredFeedback};
use crate::store::rows;
use crate::store::sqlite::users::{CREATE_USERS_SQL, NewUsers};
use crate::store::{Appended, StoreError};

/// Opens the batch's transaction (unless `begun`: the caller opened it) and appends `run` in
/// order. With `last`, nothing else follows in the batch and the run's script commits.
/// On an error the transaction may be left open: the caller rolls it back. With `last`, an
/// error telling refused events apart comes after the commit: the batch is answered 503 though
/// stored, and a retry of any of its events is a duplicate, not a second copy.
pub async fn append_run(
    conn: &mut SqliteConnection,
    run: &[&NewFeedback],
    last: bool,
    begun: bool,
) -> Result<Vec<Appended<StoredFeedback>>, StoreError> {
    let added = write_run(conn, run, last, begun).await?;
    if added.count == run.len() {
        return Ok(run
            .iter()
            .map(|f| Appended::Created(append_outcome::stored(f)))
            .collect());
    }
    let inserted = added_rows(conn, &added).await?;
    let outcomes = append_outcome::created(run, inserted);
    let undecided = append_outcome::undecided(run, &outcomes);
    let known = if undecided.is_empty() {
        Known::default()
    } else {
        lookup(conn, &undecided).await?
    };
    known.decide(run, outcomes)
}

/// Feedback rows in one multi-row INSERT: 15 values a row, 1 000 rows stay far below
/// SQLite's limit of bound values.
const ROWS_PER_INSERT: usize = 1000;

/// Notes the newest feedback seq before the run's INSERTs, in a table of the writer's
/// connection only (TEMP). `changes()` cannot stand in for it: a row refused by ON CONFLICT
/// still uses up a seq, so the run's rows are not the newest `changes()` seqs.
pub(in crate::store::sqlite) const RUN_START_SQL: &str =
    "CREATE TEMP TABLE IF NOT EXISTS run_start (seq INTEGER NOT NULL);
     DELETE FROM temp.run_start;
     INSERT INTO temp.run_start SELECT COALESCE(MAX(seq), 0) FROM main.feedback;";

/// Counts the rows the run added, those above the seq [`RUN_START_SQL`] noted, and returns
/// that seq too: one result row instead of one per event.
pub(in crate::store::sqlite) const COUNT_ADDED_SQL: &str =
    "SELECT (SELECT seq FROM temp.run_start) AS after_seq,
         COUNT(*) AS added FROM main.feedback WHERE seq > (SELECT seq FROM temp.run_start);";

/// How many of a run's events went in, and the seq they all follow.
struct Added {
    after_seq: i64,
    count: usize,
}

/// Runs the run's script. Placeholders are bound in the order they appear.
async fn write_run(
    conn: &mut SqliteConnection,
    run: &[&NewFeedback],
    commit: bool,
    begun: bool,
) -> Result<Added, StoreError> {
    let Some(first) = run.first() else {
        return Err(StoreError::corrupt("an empty feedback run"));
    };
    let mut seen = HashSet::with_capacity(run.len());
    let users: Vec<&str> = run
        .iter()
        .map(|f| f.user_id.as_str())
        .filter(|u| seen.insert(*u))
        .collect();
    let mut sql = String::from(if begun { "" } else { "BEGIN IMMEDIATE;" });
    sql.push_str(CREATE_USERS_SQL);
    sql.push_str(RUN_START_SQL);
    for chunk in run.chunks(ROWS_PER_INSERT) {
        sql.push_str(
            "INSERT INTO feedback (event_id, user_id, decision_id, front_gap_m, rear_gap_m,
                 rear_speed_kph, action, reward, propensity, logged_propensity, policy_source,
                 model_version, occurred_at, received_at, fingerprint) VALUES ",
        );
        sql.push_str(
            &vec!["(?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)"; chunk.len()].join(", "),
        );
        sql.push_str(" ON CONFLICT DO NOTHING;");
    }
    sql.push_str(COUNT_ADDED_SQL);
    if commit {
        sql.push_str("COMMIT;");
    }

    let new = NewUsers::new(&users, &first.received_at);
    let mut q = sqlx::query(sqlx::AssertSqlSafe(sql))
        .bind(new.created_at)
        .bind(new.users);
    for chunk in run.chunks(ROWS_PER_INSERT) {
        for f in chunk {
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
                // Known only for the decision the event redeems.
                .bind(f.decision_id.as_ref().map(|_| f.propensity))
                .bind(f.policy_source.map(|s| s.as_str()))
                .bind(f.model_version)
                .bind(f.occurred_at.to_rfc3339())
                .bind(f.received_at.to_rfc3339())
                .bind(&f.fingerprint[..]);
        }
    }
    // `fetch_all`, not `fetch_one`: the latter would stop the script after its row, before
    // the COMMIT.
    let rows = q.fetch_all(&mut *conn).await?;
    let Some(row) = rows.last() else {
        return Err(StoreError::corrupt(
            "a feedback run's script returned no count",
        ));
    };
    let count: i64 = row.try_get("added")?;
    Ok(Added {
        after_seq: row.try_get("after_seq")?,
        count: usize::try_from(count).unwrap_or(usize::MAX),
    })
}

/// The rows a run added, by (user, event id), with their fingerprints: the first ones above
/// the seq it noted (another process may have appended more since a committing run).
async fn added_rows(
    conn: &mut SqliteConnection,
    added: &Added,
) -> Result<HashMap<Key, Vec<u8>>, StoreError> {
    let mut inserted = HashMap::with_capacity(added.count);
    for row in sqlx::query(
        "SELECT user_id, event_id, fingerprint FROM feedback WHERE seq > ? ORDER BY seq LIMIT ?",
    )
    .bind(added.after_seq)
    .bind(i64::try_from(added.count).unwrap_or(i64::MAX))
    .fetch_all(&mut *conn)
    .await?
    {
        inserted.insert(
            (row.try_get("user_id")?, row.try_get("event_id")?),
            row.try_get("fingerprint")?,
        );
    }
    Ok(inserted)
}

/// One query for the stored events and redeemed decisions the refused events name.
async fn lookup(
    conn: &mut SqliteConnection,
    refused: &[&NewFeedback],
) -> Result<Known, StoreError> {
    let keys: Vec<(&str, &str)> = refused
        .iter()
        .map(|f| (f.user_id.as_str(), f.event_id.as_str()))
        .collect();
    let decisions: Vec<(&str, &str)> = refused
        .iter()
        .filter_map(|f| f.decision_id.as_deref().map(|d| (f.user_id.as_str(), d)))
        .collect();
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
           ON f.user_id = json_extract(j.value, '$[0]') AND f.decision_id = json_extract(j.value, '$[1]')",
    )
    .bind(rows::to_json(&keys))
    .bind(rows::to_json(&decisions))
    .fetch_all(&mut *conn)
    .await?
    {
        let kind: String = row.try_get("kind")?;
        if kind == "event" {
            let fingerprint: Vec<u8> = row.try_get("fingerprint")?;
            let event = rows::stored_feedback(&row)?;
            known.events.insert(
                (event.user_id.clone(), event.event_id.clone()),
                (fingerprint, event),
            );
        } else {
            known.redeemed.insert(
                (row.try_get("user_id")?, row.try_get("decision_id")?),
                row.try_get("event_id")?,
            );
        }
    }
    Ok(known)
}
