//! Appending a run of feedback events with one INSERT of array parameters (`UNNEST`), in
//! the run's order; an event id already stored, or a decision already redeemed, makes its
//! row a no-op (`ON CONFLICT DO NOTHING`, which also covers a later event of the same run),
//! and `RETURNING` says which rows went in. Only a run in which some events did not go in
//! (retries and conflicts, rare) takes one more query, to tell them apart.

use std::collections::HashMap;

use sqlx::{PgConnection, Row};

use crate::store::append_outcome::{self, Key, Known};
use crate::store::feedback::{NewFeedback, StoredFeedback};
use crate::store::{Appended, StoreError, rows};

/// The run's users that do not exist yet are created first, in the same statement (one round
/// trip less per batch; the foreign key checks at the statement's end see them), sorted by
/// id as the users module's `create_users` does, each created at `$16`. Then the run's
/// columns, one array each, are inserted in the run's order (`ORDER BY n`), so seqs follow
/// it.
const INSERT_SQL: &str = "WITH new_users AS (
         INSERT INTO users (user_id, created_at)
         SELECT DISTINCT u, $16 FROM UNNEST($2::text[]) AS n(u) ORDER BY u
         ON CONFLICT (user_id) DO NOTHING)
     INSERT INTO feedback (event_id, user_id, decision_id, front_gap_m,
         rear_gap_m, rear_speed_kph, action, reward, propensity, logged_propensity,
         policy_source, model_version, occurred_at, received_at, fingerprint)
     SELECT e, u, d, fg, rg, rs, a, r, p, lp, ps, mv, oa, ra, fp
     FROM UNNEST($1::text[], $2::text[], $3::text[], $4::float8[], $5::float8[], $6::float8[],
                 $7::text[], $8::int8[], $9::float8[], $10::float8[], $11::text[], $12::int8[],
                 $13::text[], $14::text[], $15::bytea[])
          WITH ORDINALITY AS t(e, u, d, fg, rg, rs, a, r, p, lp, ps, mv, oa, ra, fp, n)
     ORDER BY n
     ON CONFLICT DO NOTHING
     RETURNING user_id, event_id, fingerprint";

/// Appends `run` inside the caller's transaction, creating its users.
pub async fn append_run(
    conn: &mut PgConnection,
    run: &[&NewFeedback],
) -> Result<Vec<Appended<StoredFeedback>>, StoreError> {
    let column = |f: fn(&NewFeedback) -> String| run.iter().map(|e| f(e)).collect::<Vec<_>>();
    let real = |i: usize| {
        run.iter()
            .map(|e| e.context.values()[i])
            .collect::<Vec<f64>>()
    };
    let inserted = sqlx::query(INSERT_SQL)
        .bind(column(|f| f.event_id.to_string()))
        .bind(column(|f| f.user_id.to_string()))
        .bind(
            run.iter()
                .map(|f| f.decision_id.clone())
                .collect::<Vec<_>>(),
        )
        .bind(real(0))
        .bind(real(1))
        .bind(real(2))
        .bind(column(|f| f.action.as_str().to_string()))
        .bind(run.iter().map(|f| f.reward.as_i64()).collect::<Vec<_>>())
        .bind(run.iter().map(|f| f.propensity).collect::<Vec<_>>())
        // Known only for the decision the event redeems.
        .bind(
            run.iter()
                .map(|f| f.decision_id.as_ref().map(|_| f.propensity))
                .collect::<Vec<_>>(),
        )
        .bind(
            run.iter()
                .map(|f| f.policy_source.map(|s| s.as_str().to_string()))
                .collect::<Vec<_>>(),
        )
        .bind(run.iter().map(|f| f.model_version).collect::<Vec<_>>())
        .bind(column(|f| f.occurred_at.to_rfc3339()))
        .bind(column(|f| f.received_at.to_rfc3339()))
        .bind(
            run.iter()
                .map(|f| f.fingerprint.to_vec())
                .collect::<Vec<_>>(),
        )
        .bind(run.first().map(|f| f.received_at.to_rfc3339()))
        .fetch_all(&mut *conn)
        .await?;
    if inserted.len() == run.len() {
        return Ok(run
            .iter()
            .map(|f| Appended::Created(append_outcome::stored(f)))
            .collect());
    }
    let mut rows_in = HashMap::with_capacity(inserted.len());
    for row in &inserted {
        rows_in.insert(
            (row.try_get("user_id")?, row.try_get("event_id")?),
            row.try_get("fingerprint")?,
        );
    }
    let outcomes = append_outcome::created(run, rows_in);
    let undecided = append_outcome::undecided(run, &outcomes);
    lookup(conn, &undecided).await?.decide(run, outcomes)
}

/// One query for the stored events and redeemed decisions the undecided events name.
async fn lookup(conn: &mut PgConnection, undecided: &[&NewFeedback]) -> Result<Known, StoreError> {
    let users: Vec<&str> = undecided.iter().map(|f| f.user_id.as_str()).collect();
    let events: Vec<&str> = undecided.iter().map(|f| f.event_id.as_str()).collect();
    let (decision_users, decisions): (Vec<&str>, Vec<&str>) = undecided
        .iter()
        .filter_map(|f| f.decision_id.as_deref().map(|d| (f.user_id.as_str(), d)))
        .unzip();
    let mut known = Known::default();
    for row in sqlx::query(
        "SELECT 'event' AS kind, f.event_id, f.user_id, f.decision_id, f.front_gap_m,
                f.rear_gap_m, f.rear_speed_kph, f.action, f.reward, f.propensity,
                f.policy_source, f.model_version, f.occurred_at, f.received_at, f.fingerprint
         FROM UNNEST($1::text[], $2::text[]) AS k(u, e)
         JOIN feedback f ON f.user_id = k.u AND f.event_id = k.e
         UNION ALL
         SELECT 'decision', f.event_id, f.user_id, f.decision_id, NULL, NULL, NULL, NULL, NULL,
                NULL, NULL, NULL, NULL, NULL, NULL
         FROM UNNEST($3::text[], $4::text[]) AS k(u, d)
         JOIN feedback f ON f.user_id = k.u AND f.decision_id = k.d",
    )
    .bind(&users)
    .bind(&events)
    .bind(&decision_users)
    .bind(&decisions)
    .fetch_all(&mut *conn)
    .await?
    {
        let kind: String = row.try_get("kind")?;
        if kind == "event" {
            let key: Key = (row.try_get("user_id")?, row.try_get("event_id")?);
            known.events.insert(
                key,
                (row.try_get("fingerprint")?, rows::stored_feedback(&row)?),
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
